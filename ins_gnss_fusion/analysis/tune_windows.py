"""The windows a recording's own GNSS is withheld in to tune its filter.

:func:`pick_windows` chooses, from the recording's fixes and velocities alone, up to ``n``
windows of one length between :data:`MIN_LENGTH_S` and :data:`MAX_LENGTH_S`, each wholly
in motion (the GNSS speed at every fix in it at least ``min_speed``), covered by fixes
without a gap, after the filter has had :data:`SETTLE_S` of GNSS, and none overlapping:
between two windows at least ``guard`` seconds of GNSS let the filter re-converge. They
alternate between the window that turns most and the straightest one left (the heading
change over the window, summed), so that both kinds of drift are seen. The length is the
longest of :data:`LENGTHS_S` at which ``n`` windows fit, else the one that fits the most.
:func:`split_windows` keeps every third window (the second, fifth, ...) out of the tuning.
"""
from dataclasses import dataclass

import numpy as np

#: the window lengths tried, longest first (s)
LENGTHS_S = (30.0, 20.0, 15.0, 10.0)
MIN_LENGTH_S, MAX_LENGTH_S = 10.0, 60.0
#: GNSS given to the filter before the first window (s)
SETTLE_S = 20.0
#: the least windows a tune needs: two to tune on and one held out
MIN_WINDOWS = 3
#: a window whose heading changes by at least this much is a turn (deg)
TURN_DEG = 45.0
#: the largest step between fixes inside a window (s)
MAX_FIX_GAP_S = 1.0


class TooShort(ValueError):
    """A recording that cannot hold the windows a tune needs."""


@dataclass(frozen=True)
class Window:
    """One window of withheld GNSS: [start, end) s in the recording's time."""

    start: float
    end: float
    turn_deg: float
    speed: float                # median GNSS speed in it, m/s
    role: str = "tune"          # 'tune' or 'held-out'

    @property
    def kind(self):
        """'turn' or 'straight'."""
        return "turn" if self.turn_deg >= TURN_DEG else "straight"

    @property
    def duration(self):
        return self.end - self.start


def gnss_motion(gnss):
    """(t, speed, course) at the fixes of ``gnss`` (s, m/s, rad).

    The speed and course of the receiver's velocities (interpolated to the fixes), else
    those of the differences of the fixes.
    """
    t = np.asarray(gnss.get("t", ()), dtype=float)
    vel_t = np.asarray(gnss.get("vel_t", ()), dtype=float)
    if vel_t.size >= 2:
        vel = np.asarray(gnss["vel_n"], dtype=float)
        if not t.size:
            t = vel_t
        vn, ve = (np.interp(t, vel_t, vel[:, i]) for i in (0, 1))
    elif t.size >= 2:
        llh = np.asarray(gnss["llh"], dtype=float)
        dt = np.maximum(np.gradient(t), 1e-9)
        vn = np.gradient(llh[:, 0]) / dt * 6.378e6
        ve = np.gradient(llh[:, 1]) / dt * 6.378e6 * np.cos(llh[:, 0])
    else:
        return t, np.zeros(t.size), np.zeros(t.size)
    return t, np.hypot(vn, ve), np.arctan2(ve, vn)


def _candidates(t, speed, course, length, min_speed):
    """Every admissible window of ``length`` on a 1 s grid: (start, turn_deg, speed)."""
    out = []
    if t.size < 2:
        return out
    step = np.diff(t)
    for start in np.arange(t[0] + SETTLE_S, t[-1] - length - 1.0, 1.0):
        sel = (t >= start) & (t < start + length)
        k = np.flatnonzero(sel)
        if k.size < 2 or t[k[0]] - start > MAX_FIX_GAP_S or \
                start + length - t[k[-1]] > MAX_FIX_GAP_S or \
                np.any(step[k[0]:k[-1]] > MAX_FIX_GAP_S) or np.any(speed[k] < min_speed):
            continue
        turn = np.abs(np.angle(np.exp(1j * np.diff(course[k])))).sum()
        out.append((float(start), float(np.degrees(turn)), float(np.median(speed[k]))))
    return out


def _greedy(cands, n, length, guard):
    """Up to ``n`` windows of ``cands``: the most turning, the straightest, in turn."""
    chosen, left = [], list(cands)
    while left and len(chosen) < n:
        turn_next = len(chosen) % 2 == 0
        best = max(left, key=lambda c: c[1]) if turn_next else min(left, key=lambda c: c[1])
        chosen.append(best)
        left = [c for c in left if abs(c[0] - best[0]) >= length + guard]
    return sorted(chosen)


def pick_windows(gnss, n=6, min_speed=0.5, guard=10.0, lengths=LENGTHS_S):
    """Up to ``n`` windows of withheld GNSS in ``gnss``, in time order (module doc).

    ``gnss`` as ``read_bag_arrays`` gives it (``t``, ``llh``, and ``vel_t``, ``vel_n``
    when the bag has velocities). TooShort when fewer than :data:`MIN_WINDOWS` fit at any
    length.
    """
    t, speed, course = gnss_motion(gnss)
    best = []
    for length in lengths:
        if not MIN_LENGTH_S <= length <= MAX_LENGTH_S:
            raise ValueError(f"window length {length} s outside [{MIN_LENGTH_S}, "
                             f"{MAX_LENGTH_S}] s")
        got = [Window(s, s + length, turn, v) for s, turn, v in
               _greedy(_candidates(t, speed, course, length, min_speed), n, length, guard)]
        if len(got) >= n:
            return got
        best = got if len(got) > len(best) else best
    if len(best) < MIN_WINDOWS:
        span = float(t[-1] - t[0]) if t.size else 0.0
        raise TooShort(
            f"the recording holds {len(best)} window(s) of withheld GNSS in motion (at least "
            f"{min_speed:g} m/s, {lengths[-1]:g}-{lengths[0]:g} s long, {guard:g} s of GNSS "
            f"between them, after the first {SETTLE_S:g} s): {span:.0f} s of GNSS is too "
            f"short to tune on; a tune needs at least {MIN_WINDOWS} (2 to tune on, 1 held "
            f"out)")
    return best


def split_windows(windows):
    """The windows, every third (2nd, 5th, ...) marked 'held-out', the rest 'tune'."""
    from dataclasses import replace
    return [replace(w, role="held-out" if i % 3 == 1 else "tune")
            for i, w in enumerate(windows)]
