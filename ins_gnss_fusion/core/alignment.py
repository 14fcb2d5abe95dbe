"""The heading from the motion: the IMU's yaw from its specific force, any mount.

The GNSS course gives the heading of a vehicle that moves along its IMU's x axis; an IMU
mounted at an unknown yaw (a handheld device, a sensor turned 90 deg in its box) gets a
heading that is wrong by that yaw, with a confident sigma. The specific force needs no such
assumption. Between two GNSS velocities the horizontal velocity change is the horizontal
specific force integrated in the navigation frame (gravity has no horizontal part; the
Coriolis and transport-rate terms, below 1e-3 m/s^2 at these speeds, and the lever arm's
rate are neglected). In the level frame ``L`` of the still period (roll and pitch known,
yaw not) the gyros carry the body, so

    w_k = v_h(t_{k+1}) - v_h(t_k) = R(psi) u_k,     u_k = int C_b^L f_b dt over [t_k, t_{k+1}]

with one unknown, the yaw ``psi`` of ``L`` in NED. Least squares over the pairs (Wahba's
problem in the plane): ``psi = atan2(sum u x w, sum u . w)``; its sigma from the residuals,
``sqrt(sum |r|^2 / (2 n - 1) / sum |u|^2)``. It needs accelerations (starting, braking,
turning, a walker's steps), not speed.

:class:`MotionHeading` integrates ``C_b^{b0} f_b`` from the first IMU sample's body frame
``b0`` (the caller's gyro-carried rotation) and pairs the integral with the GNSS velocities;
:meth:`MotionHeading.fit` takes the rotation ``C_{b0}^L`` once the level is known. numpy
only, no ROS.
"""
import math
from collections import deque
from typing import NamedTuple

import numpy as np

#: longest interval between two GNSS velocities that make a pair (s)
MAX_PAIR_DT = 1.0
#: pairs older than this before the newest are dropped (s): the gyro-carried frame drifts
WINDOW = 60.0


class HeadingFit(NamedTuple):
    """A heading fit: the yaw, its sigma, the pairs used and the excitation.

    ``psi``: yaw of the level frame in NED (rad); ``std`` its one-sigma (rad);
    ``pairs`` used; ``excitation``: sqrt(sum |u|^2), m/s.
    """

    psi: float
    std: float
    pairs: int
    excitation: float


class MotionHeading:
    """Specific-force integrals paired with GNSS velocity changes (module docstring)."""

    def __init__(self):
        self._s = np.zeros(3)          # int C_b^{b0} f_b dt since the first sample
        self._t = None
        self._pending = deque()        # (t, v_h) not yet reached by the IMU
        self._last = None              # (t, S, v_h) of the latest GNSS velocity
        self._pairs = deque()          # (t, u_b0 (3,), w (2,))

    def push_imu(self, t, c_b0_b, accel):
        """One sample: ``c_b0_b`` = C_{b0}^{b} after it, ``accel`` (3,) compensated, FRD."""
        if self._t is not None:
            self._s += (c_b0_b.T @ np.asarray(accel, dtype=float)) * (t - self._t)
        self._t = t
        while self._pending and self._pending[0][0] <= t:
            tv, vh = self._pending.popleft()
            self._add(tv, vh)

    def push_velocity(self, t, vel_n):
        """A GNSS velocity (NED, m/s) at ``t``; used once the IMU reaches ``t``."""
        vh = np.asarray(vel_n[:2], dtype=float)
        if not np.all(np.isfinite(vh)):
            return
        if self._t is not None and t <= self._t:
            self._add(t, vh)
        else:
            self._pending.append((t, vh))

    def _add(self, t, vh):
        last = self._last
        if last is not None and 0.0 < t - last[0] <= MAX_PAIR_DT:
            self._pairs.append((t, self._s - last[1], vh - last[2]))
            while t - self._pairs[0][0] > WINDOW:
                self._pairs.popleft()
        if last is None or t > last[0]:
            self._last = (t, self._s.copy(), vh)

    def fit(self, c_b0_l):
        """:class:`HeadingFit` with ``c_b0_l`` = C_{b0}^{L} (the level frame), or None.

        None with fewer than 3 pairs or no horizontal specific force at all.
        """
        if len(self._pairs) < 3:
            return None
        u = np.array([p[1] for p in self._pairs]) @ np.asarray(c_b0_l).T
        u = u[:, :2]
        w = np.array([p[2] for p in self._pairs])
        sxx = float(np.sum(u * u))
        if not sxx > 0.0:
            return None
        cross = float(np.sum(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]))
        dot = float(np.sum(u * w))
        psi = math.atan2(cross, dot)
        c, s = math.cos(psi), math.sin(psi)
        r = w - u @ np.array([[c, s], [-s, c]])
        n = len(u)
        var = float(np.sum(r * r)) / max(2 * n - 1, 1)
        return HeadingFit(psi, math.sqrt(var / sxx), n, math.sqrt(sxx))
