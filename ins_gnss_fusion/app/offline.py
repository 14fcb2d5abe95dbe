"""The offline run: the fusion engine driven from arrays exactly as the node does.

Every offline path comes here: a source becomes :class:`OfflineInputs` (the IMU record,
the measurements in stamp order, the parameters, the initial state when the caller has
one), :func:`run_offline` feeds them to a :class:`~ins_gnss_fusion.fusion.FusionEngine` in
time order (a measurement before the IMU sample of its stamp, as the node's sort window
releases them) and collects the solution at its output rate. The ROS node drives the same
engine, so a lossless replay through the graph gives the same numbers.
"""
import gc
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.estimator import RETRACTED
from ..fusion import FusionEngine, solution_rows
from ..solution import SOLUTION_COLUMNS


@dataclass
class OfflineInputs:
    """What an offline run is made of.

    ``imu_t`` (n,) s, ``imu_gyro`` and ``imu_accel`` (n, 3) raw samples (rad/s, m/s^2, the
    IMU's axes as the node reads them); ``measurements``: in (stamp, kind) order; ``start``:
    ``(t0, nav, P0)`` to start the filter from, or None for the engine to initialize itself
    (``initial_state.mode``: auto from the data, or the stated state at the first sample).
    """

    params: object
    imu_t: np.ndarray
    imu_gyro: np.ndarray
    imu_accel: np.ndarray
    measurements: list
    start: tuple | None = None


@dataclass
class RunResult:
    """A solution and what made it.

    ``cov_blocks`` (n, 9, 9) covariance of [dq, dr, dv] at the rows, the filter statistics,
    the loop's wall time, the IMU samples fed; ``extras``: ``engine_state`` ('running' or what
    an engine still initializing waits for), ``filter_t`` the filter's time of each row (the
    row's ``t`` less the estimated clock lag), with ``wheel.enabled`` the odometer's scale
    factor estimate at the end (``wheel_scale``) and, with ``record``, the step record
    (``record``).
    """

    solution: dict
    cov_blocks: np.ndarray
    stats: object
    wall_time: float
    imu_steps: int
    extras: dict = field(default_factory=dict)


def run_offline(inputs: OfflineInputs, output_rate=10.0, *, record=False, progress=None,
                on_update=None, estimator=None) -> RunResult:
    """The solution of ``inputs`` at ``output_rate`` (Hz).

    ``record``: ``extras['record']`` holds the step record of the filter running at the end
    (for :func:`ins_gnss_fusion.app.smoothing.smooth_run`; a restart begins a new one,
    empty when none runs); ``progress(fraction)`` about every 5 % of the record;
    ``on_update`` and ``estimator``: :class:`~ins_gnss_fusion.fusion.FusionEngine`'s.
    """
    engine = FusionEngine(inputs.params, output_rate=output_rate, record=record,
                          on_update=on_update, estimator=estimator)
    if inputs.start is not None:
        engine.start(*inputs.start)
    result = drive(engine, inputs.imu_t, inputs.imu_gyro, inputs.imu_accel,
                   inputs.measurements, progress)
    if record:
        result.extras["record"] = [] if engine.filter is None else engine.filter.estimator.record
    return result


def drive(engine: FusionEngine, imu_t, imu_gyro, imu_accel, measurements, progress=None):
    """Feed ``engine`` the IMU record and the measurements in time order.

    Returns a :class:`RunResult` of the rows it emitted meanwhile.
    """
    start = time.perf_counter()
    times, navs, blocks, gnss_on, filter_t = [], [], [], [], []

    def on_output(t, _stamp):
        filt = engine.filter
        times.append(t)
        navs.append(filt.nav)
        blocks.append(filt.P[0:9, 0:9].copy())
        gnss_on.append(engine.gnss_on(t))
        filter_t.append(filt.t)

    engine.on_output = on_output
    # the loop makes millions of short-lived tuples and no reference cycles: the cyclic
    # garbage collector would only rescan the kept history over and over
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        _feed(engine, imu_t, imu_gyro, imu_accel, measurements, progress)
        engine.flush(final=True)
    finally:
        engine.on_output = None
        if gc_was_enabled:
            gc.enable()
    cov = np.array(blocks).reshape(len(blocks), 9, 9)
    arr = solution_rows(times, navs, cov, gnss_on)
    wall = time.perf_counter() - start
    sol = {c: arr[:, i] for i, c in enumerate(SOLUTION_COLUMNS)}
    extras = {"engine_state": engine.state, "filter_t": np.array(filter_t),
              "layout": None if engine.filter is None else engine.filter.estimator.layout}
    if engine.params.wheel.enabled and engine.filter is not None:
        extras["wheel_scale"] = engine.filter.estimator.wheel_scale
    return RunResult(sol, cov, engine.stats, wall, len(imu_t), extras)


def _feed(engine, imu_t, imu_gyro, imu_accel, measurements, progress):
    """The IMU in runs up to each measurement, the measurement before its sample.

    A measurement goes before the first sample (after the one the measurement before it
    went before) stamped at or after it; one stamped after the last sample is not given,
    nor any after it.
    """
    times = np.asarray(imu_t, dtype=float)
    gyros = np.asarray(imu_gyro, dtype=float).tolist()
    accels = np.asarray(imu_accel, dtype=float).tolist()
    firsts = _firsts(times, [m.t for m in measurements])
    times = times.tolist()
    n = len(times)
    every = max(1, n // 20)
    push_run, push = engine.push_imu_run, engine.push
    k = 0
    for m, first in zip(measurements, firsts):
        if first > k:
            _run(push_run, times, gyros, accels, k, first, every, progress)
            k = first
        push(m)
    _run(push_run, times, gyros, accels, k, n, every, progress)
    if progress is not None:
        progress(1.0)


def _firsts(times, stamps):
    """The sample index each stamp goes before (:func:`_feed`), while there is one."""
    n = len(times)
    if n and np.all(times[1:] >= times[:-1]):           # (False with a NaN stamp)
        # (a NaN stamp sorts last: it and every stamp after it have no sample)
        firsts = np.maximum.accumulate(np.searchsorted(times, stamps, side="left"))
        return firsts[:np.searchsorted(firsts, n)].tolist()
    out, k = [], 0
    times = times.tolist()
    for s in stamps:
        while k < n and not s <= times[k]:
            k += 1
        if k == n:
            break
        out.append(k)
    return out


def _run(push_run, times, gyros, accels, k, stop, every, progress):
    """Samples ``k`` to ``stop`` into the engine, ``progress`` about every ``every``."""
    while k < stop:
        end = stop if progress is None else min(stop, (k // every + 1) * every)
        push_run(times[k:end], gyros[k:end], accels[k:end])
        if progress is not None and end % every == 0:
            progress(end / len(times))
        k = end


class InnovationLog:
    """The NIS of every update, per measurement kind, for an engine's ``on_update``.

    A measurement re-applied by a rewind keeps its last value (one per kind and stamp); one
    taken back (its outcome RETRACTED) is forgotten.
    """

    def __init__(self):
        self._nis = {}          # (kind, t) -> nis
        self._dof = {}          # kind -> dof
        self._status = {}       # (kind, t) -> 'applied', 'gated', 'forced', 'rejected'

    def __call__(self, t, measurements, outcomes):
        dof = {m.kind: m.dof for m in measurements}
        for o in outcomes:
            if o.status == RETRACTED:       # taken back: as if never presented
                self._status.pop((o.kind, t), None)
                self._nis.pop((o.kind, t), None)
                continue
            self._status[(o.kind, t)] = o.status
            if math.isfinite(o.nis):
                self._nis[(o.kind, t)] = o.nis
                self._dof[o.kind] = dof[o.kind]

    def outcomes(self):
        """kind -> {status: count} of the measurements presented.

        A rewind's re-applied measurement is counted once, with its last status.
        """
        out = {}
        for (kind, _), status in self._status.items():
            counts = out.setdefault(kind, {})
            counts[status] = counts.get(status, 0) + 1
        return out

    def series(self):
        """kind -> {'t', 'values', 'dof'} in stamp order.

        The input of :func:`ins_gnss_fusion.analysis.gnss_metrics.nis_summary`.
        """
        out = {}
        for kind, dof in self._dof.items():
            items = sorted((t, v) for (k, t), v in self._nis.items() if k == kind)
            out[kind] = {"t": np.array([t for t, _ in items]),
                         "values": np.array([v for _, v in items]), "dof": dof}
        for kind, counts in self.outcomes().items():
            if kind in out:
                out[kind]["outcomes"] = counts
        return out
