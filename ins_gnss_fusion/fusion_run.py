"""The fusion engine's path for a run of IMU samples: plain ones in blocks.

:meth:`~ins_gnss_fusion.fusion.FusionEngine.push_imu_run` (the offline run's path) hands
its samples to :func:`push_imu_run`. While the running filter takes samples plainly (its
timeline going on, nothing held or sorted, no re-initialization due, no land-vehicle aids
to feed at each sample), they go as blocks: checked for the whole block at once (finite,
plausible, not saturated, each after the one before, no gap), turned into the vehicle's
axes, and integrated by the time-ordered filter's ``push_imu_block`` in one compiled call,
up to the next thing the per-sample path does besides (a covariance step, a measurement, an
output). Any other sample goes through ``FusionEngine.push_imu``. The same solution, counts
and outputs as sample by sample (``test_fusion_run``).
"""
import math

import numpy as np

from .core.sample_block import ROW_SIZE
from .core.input_order import IMU
from .core.sequencer import MAX_RATE, MAX_SPECIFIC_FORCE

#: runs shorter than this go sample by sample (a block's set-up costs about as much)
MIN_BLOCK = 4


def push_imu_run(engine, times, gyros, accels):
    """``times`` floats, ``gyros`` and ``accels`` 3-lists, into ``engine`` (above)."""
    n = len(times)
    if n < MIN_BLOCK or engine.aids is not None or engine.filter is None:
        return _one_by_one(engine, times, gyros, accels, 0, n)
    if engine._window.window > 0.0:
        return _through_the_window(engine, times, gyros, accels)
    t = [engine._corrected_imu_stamp(v) for v in times] if _shifted(engine) else times
    T = np.array(t, dtype=float)
    G = np.array(gyros, dtype=float).reshape(n, 3)
    A = np.array(accels, dtype=float).reshape(n, 3)
    plain = _plain(engine, T, G, A).tolist()
    Gv, Av = _vehicle_axes(engine._mount, G, A)
    samples = list(zip(T.tolist(), Gv.tolist(), Av.tolist()))
    raw = np.hstack([G, A])
    repeated = np.zeros(n, dtype=bool)
    repeated[1:] = np.all(raw[1:] == raw[:-1], axis=1)
    k = 0
    while k < n:
        if plain[k] and _may_start(engine, samples[k][0]):
            end = k + 1
            while end < n and plain[end]:
                end += 1
            taken = _blocks(engine, T, Gv, Av, samples, k, end, lambda i, j: _effects(
                engine, T, samples, repeated, gyros, accels, i, j))
            if taken > k:
                k = taken
                continue
        _one_by_one(engine, times, gyros, accels, k, k + 1)
        k += 1


def _shifted(engine):
    return bool(engine._imu_offset or engine._imu_drift or engine._resync)


def _may_start(engine, t):
    """Whether a block may start at a plain sample stamped ``t`` (on GNSS time)."""
    filt, restarts, window = engine.filter, engine._restarts, engine._window
    if (filt is None or restarts.newest is None or restarts.held or engine._held_back
            or window.window > 0.0 or len(window) or engine._error_since is not None
            or engine.aids is not None or filt.stats.imu_accepted == 0
            or engine._output_clock._next is None):
        return False
    newest = restarts.newest
    return newest < t <= newest + filt.config.max_imu_gap and t - filt.t <= engine._reinit_gap


def _plain(engine, T, G, A):
    """Which samples a block may take: finite, plausible, unsaturated, in order.

    The first one's step from the newest stamp is for :func:`_may_start` to judge.
    """
    ok = _sound(engine, T, G, A)
    if engine._ranges is not None:
        w_max, f_max = engine._ranges
        with np.errstate(invalid="ignore"):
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

    Each goes into the window as ``push_imu`` puts it there; the IMU samples the window
    releases are gathered and go on as blocks (:func:`_released`) when a measurement comes
    out or the run ends. The filter is then later to see them than sample by sample, so
    that nothing may depend on its state meanwhile: gathering stops at a sample the
    timeline may not take plainly (a restart, one held back) and while the window holds
    measurements on the GNSS's clock whose release depends on the filter's clock offset
    (with the clock states on: without them the offset is 0 whatever the filter's state).
    """
    window = engine._window
    gathered = []
    fixed = engine.filter.estimator.config.clock is None

    def release(prio, item):
        if prio == IMU and (fixed or not window._clocked):
            gathered.append(item)
            return
        _released(engine, gathered)
        gathered.clear()
        engine._release(prio, item)

    restarts = engine._restarts
    shifted = _shifted(engine)
    window._sink = release
    try:
        for i in range(len(times)):
            t = engine._corrected_imu_stamp(times[i]) if shifted else times[i]
            if (restarts.newest is None or not t > restarts.newest or restarts.held
                    or engine._held_back or (window._clocked and not fixed)
                    or engine.aids is not None or engine.filter is None
                    or (engine.filter.estimator.config.clock is None) != fixed):
                _released(engine, gathered)
                gathered.clear()
                window._sink = engine._release
                engine.push_imu(times[i], gyros[i], accels[i])
                window._sink = release
                continue
            engine.push_imu(times[i], gyros[i], accels[i])
    finally:
        window._sink = engine._release
        _released(engine, gathered)


def _released(engine, items):
    """IMU samples ``(t, gyro, accel, stamp)`` the window released, in blocks."""
    n = len(items)
    if n < MIN_BLOCK or engine.filter is None or engine.aids is not None:
        for item in items:
            engine._process_imu(*item)
        return
    T = np.array([it[0] for it in items], dtype=float)
    G = np.array([it[1] for it in items], dtype=float).reshape(n, 3)
    A = np.array([it[2] for it in items], dtype=float).reshape(n, 3)
    plain = _sound(engine, T, G, A).tolist()
    samples = [it[0:3] for it in items]

    def effects(i, j):
        engine._stamp = items[j - 1][3]
        engine._sample = samples[j - 1][1:]

    k = 0
    while k < n:
        if plain[k] and _may_release(engine, samples[k][0]):
            end = k + 1
            while end < n and plain[end]:
                end += 1
            taken = _blocks(engine, T, G, A, samples, k, end, effects)
            if taken > k:
                k = taken
                continue
        engine._process_imu(*items[k])
        k += 1


def _may_release(engine, t):
    """Whether the running filter may take a block from a sound sample stamped ``t``."""
    filt = engine.filter
    if (filt is None or engine._error_since is not None or engine.aids is not None
            or filt.stats.imu_accepted == 0 or engine._output_clock._next is None):
        return False
    return filt.t < t <= filt.t + filt.config.max_imu_gap


def _sound(engine, T, G, A):
    """The samples the filter takes plainly: finite, plausible, in stamp order."""
    with np.errstate(invalid="ignore"):
        ok = (np.isfinite(T) & np.all(np.abs(G) < MAX_RATE, axis=1)
              & np.all(np.abs(A) < MAX_SPECIFIC_FORCE, axis=1)
              & ~(np.all(G == 0.0, axis=1) & np.all(A == 0.0, axis=1)))
        dt = np.diff(T)
        ok[1:] &= (dt > 0.0) & (dt <= engine.filter.config.max_imu_gap)
    return ok


def _blocks(engine, T, G, A, samples, k, end, effects):
    """Samples ``k`` to at most ``end`` as blocks; the index after the last taken.

    ``effects(i, j)``: what the per-sample path does besides, for samples ``i`` to ``j``.
    """
    filt = engine.filter
    clock = engine._output_clock
    out = np.empty((len(T), ROW_SIZE))
    while k < end and engine.filter is filt:
        stop = filt.push_imu_block(T, G, A, samples, out, k, end, clock._next,
                                   engine._rate_sum)
        if stop == k:
            break
        effects(k, stop)
        engine._output_if_due(samples[stop - 1][0])
        k = stop
    return k


def _effects(engine, T, samples, repeated, gyros, accels, k, stop):
    """What the per-sample path does besides the filter, for samples ``k`` to ``stop``."""
    n_rep = int(np.count_nonzero(repeated[k + 1:stop]))
    if tuple(gyros[k]) + tuple(accels[k]) == engine._last_sample:
        n_rep += 1
    if n_rep:
        engine._count("imu repeated samples", n_rep)
    engine._last_sample = tuple(gyros[stop - 1]) + tuple(accels[stop - 1])
    restarts = engine._restarts
    push = engine._missing.push
    newest = restarts.newest
    for t in T[k:stop].tolist():
        push(t - newest)
        newest = t
    restarts.newest = newest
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
