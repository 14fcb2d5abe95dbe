"""A run of IMU samples integrated in one call; the snapshot before each on demand.

:func:`predict_run` is :meth:`~.error_state.ErrorStateFilter.predict` of each sample of a
run, in one call of the compiled :func:`~.kernels.predict_samples`: the same numbers, the
filter's state after it as the per-sample path leaves it. It stops where that path has more
to do (a covariance step, which it then runs; a measurement due; an output; a gap).

The time-ordered filter keeps a snapshot before every sample, for its rewinds. Those of a
run are :class:`DeferredSnapshot`: the kernel's row of the sample before, made a
:class:`~.error_state.FilterSnapshot` only if a rewind restores it.
"""
import weakref
from typing import NamedTuple

import numpy as np

from . import error_state

#: the columns of a row the kernel (:func:`~.kernels.predict_samples`) writes: the state
#: after the sample
ROW_X, ROW_BG, ROW_BA, ROW_BG_GM, ROW_BA_GM, ROW_RATE, ROW_SUMS, ROW_STEPS = (
    0, 10, 13, 16, 19, 22, 25, 32)
ROW_JIT_LAST, ROW_JIT_SUMS, ROW_JIT_HAS_LAST, ROW_SIZE = 33, 39, 45, 46


class SampleBlock:
    """The rows :func:`predict_run` wrote, and what its samples' snapshots share."""

    __slots__ = ("first", "times", "rows", "start", "shared")

    def __init__(self, first, times, rows, start, shared):
        self.first = first          # the snapshot before sample ``start``
        self.times = times
        self.rows = rows
        self.start = start
        # (P, interval_start, gate memory, n_record, clock, wheel scale, jitter kept)
        self.shared = shared

    def snapshot(self, i) -> "error_state.FilterSnapshot":
        """The filter's snapshot before sample ``i`` (an index of the run)."""
        if i == self.start:
            return self.first
        r = self.rows[i - 1].tolist()
        P, interval_start, memory, n_record, clock, wheel, jitter_on = self.shared
        nominal = error_state.NominalState(tuple(r[0:10]), tuple(r[10:13]), tuple(r[13:16]),
                                           tuple(r[16:19]), tuple(r[19:22]), clock, wheel)
        return error_state.FilterSnapshot(float(self.times[i - 1]), nominal, P,
                                          _interval(r), tuple(r[22:25]), interval_start,
                                          memory, n_record, _jitter(r) if jitter_on else None)


class DeferredSnapshot(NamedTuple):
    """The snapshot before sample ``i`` of a :class:`SampleBlock`, made when asked for."""

    t: float
    block: SampleBlock
    i: int

    def snapshot(self):
        return self.block.snapshot(self.i)


def integrates(estimator):
    """Whether :func:`predict_run` stands for the estimator's own ``predict``."""
    return (isinstance(estimator, error_state.ErrorStateFilter)
            and type(estimator).predict is error_state.ErrorStateFilter.predict)


def predict_run(filt, times, gyros, accels, out, start, stop, gap, t_pending, t_output,
                acc):
    """Samples ``start`` to at most ``stop`` into the filter; the block or None.

    Parameters
    ----------
    filt : ErrorStateFilter
    times (n,), gyros (n, 3), accels (n, 3) : arrays of raw samples (as :meth:`predict`
        takes them), checked by the caller: finite, plausible, in stamp order after
        ``filt.t``.
    out : (n, ROW_SIZE) array, the kernel's rows (one array for the run's blocks).
    gap : a longer interval (s) ends the run before it, as the filter's ``gap_time`` does.
    t_pending, t_output : as :func:`~.kernels.predict_samples` takes them.
    acc : list of the caller's 4 running sums (rate x dt, dt), updated.

    Returns
    -------
    The index after the last sample taken, and the :class:`SampleBlock` of those taken
    (None when none was). A covariance step due at the last one has been run.
    """
    kernels = _kernels()
    jit = filt._jitter
    if jit is None:
        jitter = _NO_JITTER
    else:
        last, changes = jit
        jitter = (1.0, 0.0) + (0.0,) * 6 if last is None else (1.0, 1.0) + last[0] + last[1]
        jitter += changes
    io = np.array((filt.t,) + filt._x + filt._bg + filt._ba + filt._bg_gm + filt._ba_gm
                  + filt._interval + jitter + tuple(acc))
    k, due = kernels.predict_samples(_params(filt), io, times, gyros, accels, out, start,
                                     stop, min(filt.config.gap_time, gap), t_pending,
                                     t_output)
    if k == start:
        return start, None
    shared = (filt._P, filt._interval_start, filt._memory,
              None if filt.record is None else len(filt.record), filt._clock,
              filt._wheel_scale, jit is not None)
    block = SampleBlock(filt.snapshot(), times, out, start, shared)
    r = out[k - 1].tolist()
    filt.t = float(times[k - 1])
    filt._x = tuple(r[0:10])
    filt._bg, filt._ba = tuple(r[10:13]), tuple(r[13:16])
    filt._bg_gm, filt._ba_gm = tuple(r[16:19]), tuple(r[19:22])
    filt._rate = tuple(r[22:25])
    filt._interval = _interval(r)
    if jit is not None:
        filt._jitter = _jitter(r)
    acc[:] = io[kernels.IO_ACC:kernels.IO_ACC + 4].tolist()
    if due:
        filt.propagate_covariance()
    return k, block


def compile_covariance(filt):
    """The filter's covariance propagation compiled from now on (its model's, once).

    Nothing for an estimator :func:`predict_run` does not stand for.
    """
    if integrates(filt) and not filt.model.compiled:
        filt.model.use_kernels(_kernels())


def _kernels():
    """:mod:`~.kernels`, imported at the first run (a node never loads numba)."""
    global _KERNELS
    if _KERNELS is None:
        from . import kernels
        _KERNELS = kernels
    return _KERNELS


_KERNELS = None
_NO_JITTER = (0.0,) * 14
#: each filter's kernel constants (params), made at its first run
_PARAMS = weakref.WeakKeyDictionary()


def _params(filt):
    p = _PARAMS.get(filt)
    if p is None:
        m = filt.model
        p = _PARAMS[filt] = np.concatenate([
            [filt._cov_interval, 1.0 if filt._scaled else 0.0], m.gm_tau,
            np.asarray(m.gyro_scale_inv, dtype=float).ravel(),
            np.asarray(m.accel_scale_inv, dtype=float).ravel()])
    return p


def _interval(r):
    return error_state.IntervalSums(*r[ROW_SUMS:ROW_SUMS + 7], int(r[ROW_STEPS]))


def _jitter(r):
    c, s = ROW_JIT_LAST, ROW_JIT_SUMS
    last = (tuple(r[c:c + 3]), tuple(r[c + 3:c + 6])) if r[ROW_JIT_HAS_LAST] else None
    return last, tuple(r[s:s + 6])
