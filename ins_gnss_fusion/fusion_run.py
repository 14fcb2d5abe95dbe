"""The fusion engine's path for a run of IMU samples: plain ones in blocks.

:meth:`~ins_gnss_fusion.fusion.FusionEngine.push_imu_run` (the offline run's path) hands
its samples to :func:`push_imu_run`. While the running filter takes samples plainly (its
timeline going on, nothing held, no re-initialization due, the land-vehicle aids with
nothing to do but take the samples), they go as blocks: checked for the whole block at
once (finite, plausible, not saturated, each after the one before, no gap), turned into
the vehicle's axes, and integrated by the time-ordered filter's ``push_imu_block`` in one
compiled call, up to the next thing the per-sample path does besides (a covariance step,
a measurement, an output, an aid epoch). Any other sample goes through
``FusionEngine.push_imu``. The same solution, counts and outputs as sample by sample
(``test_fusion_run``). Which way costs less depends on the vehicle: each engine times both
(:class:`_Gauge`; docs/notes/core.md, "Blocks of samples").
"""
import math
import time
import weakref

import numpy as np

from .core.sample_block import ROW_SIZE, compile_covariance, integrates
from .core.input_order import IMU
from .core.sequencer import MAX_RATE, MAX_SPECIFIC_FORCE, imu_sample_problem

#: runs shorter than this go sample by sample (a block's set-up costs about as much)
MIN_BLOCK = 4
#: a process's first samples go one by one: the compiled kernels cost a process about
#: 0.7 s to load (numba, the cached machine code), which a block's 10-15 us saved a sample
#: pays back only over some 60 000 samples (5 min at 200 Hz); a process whose engines take
#: fewer (a short record's run, a node) never loads it; one of many runs (batch, tune, the
#: tests) loads it once for all of them
BLOCKS_AFTER = 60_000
#: every PROBE_EVERY-th run goes the other way than the cheaper one, to measure it again
#: (on the Turin drive, a run a fix: 1 in 16 cost 6 % of the samples at about twice the
#: cost each; 1 in 64 is 13 s of a 5 Hz receiver's runs)
PROBE_EVERY = 64


class _Gauge:
    """Which way an engine's runs cost less a sample: in blocks or one by one.

    Blocks cost a set-up each, and where the filter has something to do every few samples
    (a 100 Hz IMU with the aids and the clock states: an event every three) they come out
    short and cost more than they save; on a 200 Hz IMU without aids they save a third.
    Both ways give the same numbers, so the gauge just times them: a running mean of the
    seconds per sample of each way, the cheaper one taken, the other tried again every
    PROBE_EVERY runs (the first run in blocks, which loads the kernels, is not counted).
    """

    __slots__ = ("cost", "runs", "warm", "__weakref__")

    def __init__(self):
        self.cost = [None, None]         # one by one, in blocks (s a sample)
        self.runs, self.warm = 0, False

    def choose(self, n):
        """Whether the next run, of ``n`` samples, goes in blocks.

        None while the process's engines have taken BLOCKS_AFTER samples or fewer (one by
        one, the kernels not loaded), else True or False.
        """
        _TAKEN[0] += n
        if _TAKEN[0] <= BLOCKS_AFTER:
            return None
        if self.cost[1] is None or self.cost[0] is None:
            return self.cost[1] is None
        self.runs += 1
        cheaper = self.cost[1] < self.cost[0]
        return cheaper if self.runs % PROBE_EVERY else not cheaper

    def timed(self, blocks, seconds, n):
        """A run of ``n`` samples took ``seconds`` (``blocks``: in blocks)."""
        if blocks and not self.warm:
            self.warm = True
            return
        c = self.cost[blocks]
        per = seconds / n
        self.cost[blocks] = per if c is None else c + 0.1 * (per - c)


_GAUGES = weakref.WeakKeyDictionary()
#: the samples this process's engines have taken in runs
_TAKEN = [0]


def _gauge(engine):
    g = _GAUGES.get(engine)
    if g is None:
        g = _GAUGES[engine] = _Gauge()
    return g


def push_imu_run(engine, times, gyros, accels):
    """``times`` floats, ``gyros`` and ``accels`` 3-lists, into ``engine`` (above)."""
    n = len(times)
    if engine.filter is None or not integrates(engine.filter.estimator):
        return _one_by_one(engine, times, gyros, accels, 0, n)
    if n < MIN_BLOCK:
        # (a measurement every sample or two: a wheel's, the aids') the covariance steps
        # compiled, once the process has taken enough samples to load the kernels
        _TAKEN[0] += n
        if _TAKEN[0] > BLOCKS_AFTER:
            compile_covariance(engine.filter.estimator)
        return _one_by_one(engine, times, gyros, accels, 0, n)
    gauge = _gauge(engine)
    blocks = gauge.choose(n)
    if blocks is None:
        return _one_by_one(engine, times, gyros, accels, 0, n)
    compile_covariance(engine.filter.estimator)
    start = time.perf_counter()
    if not blocks:
        _one_by_one(engine, times, gyros, accels, 0, n)
    elif engine._window.window > 0.0:
        _through_the_window(engine, times, gyros, accels)
    else:
        _in_blocks(engine, times, gyros, accels)
    gauge.timed(blocks, time.perf_counter() - start, n)


def _in_blocks(engine, times, gyros, accels):
    """The run straight into the engine (no sort window), plain samples in blocks."""
    n = len(times)
    t = [engine._corrected_imu_stamp(v) for v in times] if _shifted(engine) else times
    T = np.array(t, dtype=float)
    G = np.array(gyros, dtype=float).reshape(n, 3)
    A = np.array(accels, dtype=float).reshape(n, 3)
    Gv, Av = _vehicle_axes(engine._mount, G, A)
    plain = _plain(engine, T, G, A, Gv, Av).tolist()
    samples = list(zip(T.tolist(), Gv.tolist(), Av.tolist()))
    raw = np.hstack([G, A])
    repeated = np.zeros(n, dtype=bool)
    repeated[1:] = np.all(raw[1:] == raw[:-1], axis=1)
    if not repeated.any():
        repeated = None
    def block(k, end):
        return _blocks(engine, T, Gv, Av, samples, k, end, lambda i, j: _effects(
            engine, T, samples, repeated, gyros, accels, i, j))

    def one(k):
        before = (engine._epoch, engine._resync)
        _one_by_one(engine, times, gyros, accels, k, k + 1)
        # a restart: the IMU clock's drift is taken from its next stamp on (or the stamps
        # shifted): the rest's stamps are to be corrected again
        return (engine._epoch, engine._resync) == before

    k = _spans(plain, lambda k: _may_start(engine, samples[k][0]), block, one)
    if k < n:
        if engine.filter is None:
            return _one_by_one(engine, times, gyros, accels, k, n)
        compile_covariance(engine.filter.estimator)          # (a restarted filter's)
        return _in_blocks(engine, times[k:], gyros[k:], accels[k:])


def _spans(plain, may_start, block, one):
    """Samples by index: plain ones in blocks where one may start, others one by one.

    ``block(k, end)`` takes samples ``k`` to at most ``end`` (a plain span) and returns the
    index after the last it took; ``one(k)`` takes sample ``k`` and returns whether to go
    on. Returns the index it stopped at (``len(plain)`` when all were taken).
    """
    n, k = len(plain), 0
    while k < n:
        if plain[k] and may_start(k):
            end = k + 1
            while end < n and plain[end]:
                end += 1
            taken = block(k, end)
            if taken > k:
                k = taken
                continue
        go_on = one(k)
        k += 1
        if not go_on:
            break
    return k


def _shifted(engine):
    return bool(engine._imu_offset or engine._imu_drift or engine._resync)


def _may_start(engine, t):
    """Whether a block may start at a plain sample stamped ``t`` (on GNSS time)."""
    filt, restarts, window = engine.filter, engine._restarts, engine._window
    if (filt is None or restarts.newest is None or restarts.held or engine._held_back
            or window.window > 0.0 or len(window) or engine._error_since is not None
            or filt.stats.imu_accepted == 0
            or engine._output_clock._next is None):
        return False
    newest = restarts.newest
    return newest < t <= newest + _gap(engine) and t - filt.t <= engine._reinit_gap


def _gap(engine):
    """The longest step a block may take: within the filter's IMU gap and re-init gap."""
    return min(engine.filter.config.max_imu_gap, engine._reinit_gap)


def _plain(engine, T, G, A, Gv, Av):
    """Which samples a block may take: finite, plausible, unsaturated, in order.

    Saturation is of the raw sample (``G``, ``A``), plausibility of the sample in the
    vehicle's axes (``Gv``, ``Av``), as the per-sample path judges them. The first one's
    step from the newest stamp is for :func:`_may_start` to judge.
    """
    with np.errstate(invalid="ignore"):
        ok = (np.isfinite(T) & np.all(np.abs(Gv) < MAX_RATE, axis=1)
              & np.all(np.abs(Av) < MAX_SPECIFIC_FORCE, axis=1)
              & ~(np.all(Gv == 0.0, axis=1) & np.all(Av == 0.0, axis=1)))
        dt = np.diff(T)
        ok[1:] &= (dt > 0.0) & (dt <= _gap(engine))
        if engine._ranges is not None:
            w_max, f_max = engine._ranges
            ok &= (np.max(np.abs(G), axis=1) < w_max) & (np.max(np.abs(A), axis=1) < f_max)
    return ok


def _vehicle_axes(mount, G, A):
    """The samples turned by the mount, entry by entry as ``_in_vehicle_axes`` does."""
    if mount is None:
        return G, A
    m = mount
    out = []
    for X in (G, A):
        x0, x1, x2 = X[:, 0], X[:, 1], X[:, 2]
        out.append(np.stack([m[0][0] * x0 + m[0][1] * x1 + m[0][2] * x2,
                             m[1][0] * x0 + m[1][1] * x1 + m[1][2] * x2,
                             m[2][0] * x0 + m[2][1] * x1 + m[2][2] * x2], axis=1))
    return out[0], out[1]


def _through_the_window(engine, times, gyros, accels):
    """The samples through the sort window, what it releases of them in blocks.

    Each goes into the window as ``push_imu`` puts it there. The IMU samples the window
    releases are gathered while the filter would take them plainly, and go on as blocks
    (:func:`_released`) when anything else comes out or the run ends. The filter then sees
    them later than sample by sample, so nothing may depend on its state meanwhile:
    gathering stops at a sample the timeline may not take plainly (a restart, one held
    back), and the window, which releases a GNSS measurement by the filter's clock offset
    at that moment, is given the offset the filter would have after the gathered samples:
    with the clock states, the offset at the last one's stamp while no update comes
    between (:func:`_clock_steady_until`), else the filter's own once they are taken.
    """
    window = engine._window
    gathered = []
    steady = [math.inf]

    def flush():
        _released(engine, gathered)
        gathered.clear()

    def release(prio, item):
        if prio == IMU and _may_gather(engine, gathered, item):
            if not gathered:
                steady[0] = _clock_steady_until(engine)
            gathered.append(item)
            return
        flush()
        engine._release(prio, item)

    def offset():
        if gathered and gathered[-1][0] < steady[0]:
            return engine.filter.estimator.time_offset_at(gathered[-1][0])
        flush()
        return engine._clock_offset()

    restarts = engine._restarts
    shifted = _shifted(engine)
    own = (window._sink, window._offset)
    window._sink, window._offset = release, offset
    try:
        for i in range(len(times)):
            t = engine._corrected_imu_stamp(times[i]) if shifted else times[i]
            if (restarts.newest is None or not t > restarts.newest or restarts.held
                    or engine._held_back):
                flush()
                window._sink, window._offset = own
                engine.push_imu(times[i], gyros[i], accels[i])
                window._sink, window._offset = release, offset
                continue
            engine.push_imu(times[i], gyros[i], accels[i])
    finally:
        window._sink, window._offset = own
        flush()


def _may_gather(engine, gathered, item):
    """Whether the running filter takes the released ``item`` plainly, after those."""
    filt = engine.filter
    if filt is None or engine._error_since is not None or filt.stats.imu_accepted == 0:
        return False
    t = item[0]
    last = gathered[-1][0] if gathered else filt.t
    return last < t <= last + _gap(engine) and not imu_sample_problem(
        t, item[1], item[2])


def _clock_steady_until(engine):
    """The stamp from which the filter's clock states may change (an update); inf.

    Without clock states never; with them at the first measurement pending, the next aid
    epoch and, at rest, the standstill detector's next decision or the next ZARU.
    """
    filt = engine.filter
    if filt.estimator.config.clock is None:
        return math.inf
    limit = filt._pending[0].t if filt._pending else math.inf
    if engine.aids is not None:
        limit = min(limit, engine.aids.applies_from())
    return limit


def _released(engine, items):
    """IMU samples ``(t, gyro, accel, stamp)`` the window released, in blocks."""
    n = len(items)
    if engine.filter is not None:           # (a filter restarted in the window's run)
        compile_covariance(engine.filter.estimator)
    if n < MIN_BLOCK or engine.filter is None:
        for item in items:
            engine._process_imu(*item)
        return
    T = np.array([it[0] for it in items], dtype=float)
    G = np.array([it[1] for it in items], dtype=float).reshape(n, 3)
    A = np.array([it[2] for it in items], dtype=float).reshape(n, 3)
    samples = [it[0:3] for it in items]

    def effects(i, j):
        engine._stamp = items[j - 1][3]
        engine._sample = samples[j - 1][1:]

    def one(k):
        engine._process_imu(*items[k])
        return True

    # (every one sound and in order: _may_gather judged each as it was gathered)
    _spans([True] * n, lambda k: _may_release(engine, samples[k][0]),
           lambda k, end: _blocks(engine, T, G, A, samples, k, end, effects), one)


def _may_release(engine, t):
    """Whether the running filter may take a block from a sound sample stamped ``t``."""
    filt = engine.filter
    if (filt is None or engine._error_since is not None
            or filt.stats.imu_accepted == 0 or engine._output_clock._next is None):
        return False
    return filt.t < t <= filt.t + _gap(engine)


def _blocks(engine, T, G, A, samples, k, end, effects):
    """Samples ``k`` to at most ``end`` as blocks; the index after the last taken.

    ``effects(i, j)``: what the per-sample path does besides, for samples ``i`` to ``j``.
    """
    filt = engine.filter
    clock = engine._output_clock
    aids = engine.aids
    if aids is not None and aids.quiet_until(samples[k][0]) is None:
        return k
    out = None
    while k < end and engine.filter is filt and engine._error_since is None:
        t_stop = clock._next
        if aids is not None:
            quiet = aids.quiet_until(samples[k][0])
            if quiet is None:
                break
            t_stop = min(t_stop, quiet)
        if out is None:
            out = np.empty((len(T), ROW_SIZE))
        stop = filt.push_imu_block(T, G, A, samples, out, k, end, t_stop, engine._rate_sum)
        if stop == k:
            break
        effects(k, stop)
        if aids is not None:
            push = aids.push_imu
            for t, g, a in samples[k:stop - 1]:
                push(t, g, a)
            engine._aid_step(samples[stop - 1][0])
        engine._output_if_due(samples[stop - 1][0])
        k = stop
    return k


def _effects(engine, T, samples, repeated, gyros, accels, k, stop):
    """What the per-sample path does besides the filter, for samples ``k`` to ``stop``."""
    n_rep = int(np.count_nonzero(repeated[k + 1:stop])) if repeated is not None else 0
    if tuple(gyros[k]) + tuple(accels[k]) == engine._last_sample:
        n_rep += 1
    if n_rep:
        engine._count("imu repeated samples", n_rep)
    engine._last_sample = tuple(gyros[stop - 1]) + tuple(accels[stop - 1])
    restarts = engine._restarts
    stamps = T[k:stop].tolist()
    engine._missing.push_steps([b - a for a, b in zip([restarts.newest] + stamps, stamps)])
    restarts.newest = stamps[-1]
    engine._stamp = None
    engine._sample = samples[stop - 1][1:]


def _one_by_one(engine, times, gyros, accels, k, n):
    """Samples ``k`` to ``n`` one by one, each with the checks and effects of push_imu.

    A sample the running filter takes plainly goes by a shortcut of ``push_imu`` (the
    vehicle's axes by the same ``_in_vehicle_axes``); any other through ``push_imu``.
    """
    push_imu = engine.push_imu
    shifted = _shifted(engine)
    window = engine._window
    for i in range(k, n):
        t = times[i]
        gyro, accel = gyros[i], accels[i]
        if shifted:
            t = engine._corrected_imu_stamp(times[i])
        filt = engine.filter
        restarts = engine._restarts
        newest = restarts.newest
        if (filt is None or newest is None or restarts.held or engine._held_back
                or not t >= newest - restarts.backwards or window.window > 0.0
                or len(window) or engine._error_since is not None
                or t - filt.t > engine._reinit_gap
                or (t == filt.t and filt.stats.imu_accepted == 0)):
            push_imu(times[i], gyro, accel)
            continue
        sample = engine._in_vehicle_axes(gyro, accel)
        if sample is None:
            continue
        gyro, accel = sample
        if t > newest:
            restarts.newest = t
            engine._missing.push(t - newest)
        engine._stamp = None
        engine._sample = (gyro, accel)
        filt.push_imu(t, gyro, accel)
