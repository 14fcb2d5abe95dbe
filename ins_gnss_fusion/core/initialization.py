"""Initial state of the filter: live auto-initialization, or from stated values.

:class:`AutoInitializer` is a small state machine fed with the same samples as the filter
(raw IMU in FRD, the GNSS position and velocity measurements of
:mod:`ins_gnss_fusion.core.measurements`, or :class:`GnssEpoch` with both). It is ready once it has

1. **level** -- roll and pitch from the mean specific force over a still period of at least
   ``init.still_time``. A sample is still when the standstill detector
   (:class:`~ins_gnss_fusion.core.standstill.StandstillDetector`, ``standstill.*``: 0.2 s
   block means of rate and specific force, so an idling engine's vibration does not count
   as motion, and a car that drives off straight shows its acceleration) says so *and* the
   latest GNSS speed is below :data:`STILL_SPEED_MAX`; a fix that shows that speed
   during a still run keeps only the part of the run older than :data:`MOTION_MARGIN`
   before it. At rest ``f_b = -C_n^b g^n``, so with ``f = mean(accel) - b_a`` (prior bias
   removed) ``roll = atan2(-f_y, -f_z)``, ``pitch = atan2(f_x, hypot(f_y, f_z))``. The body
   rotation after the still period is integrated from the gyros (prior bias removed; the
   Earth rate, 7e-5 rad/s, is neglected), so roll and pitch are carried to the moment of
   the fix that gives the heading. A newer still period replaces an older one.
2. **a fix** -- the latest valid fix gives the position of the IMU (the antenna position
   minus the lever arm ``C_b^n l_b``), the GNSS velocity the velocity (minus the lever-arm
   rate ``C_b^n (omega x l_b)``). A velocity stamped within :data:`VELOCITY_MATCH` of a
   fix is that fix's velocity, whichever arrives first. A fix without velocity is paired
   with the previous one at least 1 s older: their difference gives the velocity.
3. **heading** -- the GNSS course ``atan2(v_e, v_n)`` once the horizontal speed exceeds
   ``init.heading_speed`` (a car moves along its x axis; side slip is neglected), checked
   against the heading the motion gives (:mod:`~ins_gnss_fusion.core.alignment`: the
   specific force carried by the gyros against the GNSS velocity changes, whatever the
   mount) as ``init.heading_source`` says:

   * ``course``: the course, at once;
   * ``motion``: the motion's heading, once its sigma is below :data:`ALIGN_STD` over at
     least :data:`ALIGN_PAIRS` pairs (no speed needed, accelerations are);
   * ``auto`` (the default): once the motion's sigma is below :data:`CHECK_STD`, the
     course where the motion's heading agrees with it (within 3 sigma of both, at least
     :data:`AGREE_MIN`); where it does not (the IMU does not point along the direction of
     travel: a mount yaw not stated), the motion's once sure. The wait is at most
     :data:`ALIGN_WAIT` s after the course is ready: then the motion's if it disagreed,
     else the course (unchecked, the status says). Without a level (never still), the
     course.

If the vehicle never stood still before it reached the heading speed, roll and pitch are
those of a level start carried by the gyros, with the large one-sigma
:data:`LEVEL_ASSUMED_STD` (0.1 rad: a 10 % slope).

The state is taken at the stamp of the heading fix, ``t0 = fix.t``; IMU samples newer than
``t0`` that were already pushed are kept (:meth:`AutoInitializer.samples_after`) so the
caller can replay them into the filter, which loses nothing when the fix arrives after the
IMU. The initial covariance comes from the same sources:

* roll, pitch: the scatter of the mean specific force (``var(f) / n``, which holds the
  accelerometer white noise and any vibration), the accelerometer bias uncertainty
  (turn-on and Gauss-Markov sigma) over ``g``, and the gyro bias uncertainty times the time
  the gyros carried the level;
* yaw: ``init.heading_std``;
* position and velocity: the fix's own NED covariances (full matrices);
* biases: as :func:`~ins_gnss_fusion.core.estimator.initial_covariance` (turn-on variation for
  the random-walk states, stationary sigma for the Gauss-Markov ones); prior means are the
  calibrated ``imu.gyro_bias`` and ``imu.accel_bias``.

:func:`from_parameters` builds the state of ``initial_state.mode: parameters`` instead.

numpy only, no ROS.
"""
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from . import earth
from .attitude import (dcm_from_quat, euler_from_dcm, quat_from_euler, quat_from_rotvec,
                       quat_mult)
from .alignment import MotionHeading
from .estimator import NavState, initial_covariance
from .imu_model import ImuErrorModel
from .measurements import GnssPosition, GnssVelocity, antenna_llh
from .standstill import StandstillConfig, StandstillDetector
from .state import POS, VEL

#: gravity at mid latitudes (m/s^2), only to tell a working accelerometer from a broken one
NOMINAL_G = 9.81
#: One-sigma of roll and pitch when the vehicle was never still before moving (rad).
LEVEL_ASSUMED_STD = 0.1
#: A GNSS velocity stamped at most this far from a fix is that fix's velocity (s).
VELOCITY_MATCH = 0.25
#: Shortest baseline (s) of two fixes whose difference gives the velocity of a fix without one.
POSITION_DIFFERENCE_BASELINE = 1.0
#: No sample is still while the latest GNSS speed is at least this (m/s) ...
STILL_SPEED_MAX = 0.5
#: ... and a still run that such a fix ends keeps only its part older than this before the
#: fix (s): the vehicle started to move some time before the GNSS saw the speed.
MOTION_MARGIN = 2.0
#: the motion's heading is sure below this one-sigma (rad) over at least ALIGN_PAIRS pairs
ALIGN_STD = 0.1
ALIGN_PAIRS = 8
#: 'auto': the motion's heading checks the course once its one-sigma is below this (rad)
CHECK_STD = 0.15
#: 'auto': the course and the motion's heading agree within 3 sigma, at least this (rad)
AGREE_MIN = math.radians(15.0)
#: 'auto': the longest wait for the motion's heading after the course is ready (s)
ALIGN_WAIT = 30.0
#: the motion's heading is given this many times its fit's sigma, at least ALIGN_STD_MIN
ALIGN_STD_FACTOR = 2.0
ALIGN_STD_MIN = 0.02
#: the heading sources of init.heading_source
HEADING_SOURCES = ("auto", "course", "motion")


@dataclass(frozen=True)
class GnssEpoch:
    """One GNSS epoch as the initializer uses it: antenna position, optional velocity."""

    t: float
    llh: np.ndarray
    cov_pos_ned: np.ndarray
    vel_n: np.ndarray | None = None
    cov_vel_ned: np.ndarray | None = None
    vel_t: float | None = None          # stamp of the velocity (None: the fix's own)


@dataclass(frozen=True)
class InitConfig:
    """The ``init.*`` and ``initial_state.*`` parameters (SI: rad, m, s)."""

    mode: str = "auto"
    still_time: float = 1.0
    standstill: StandstillConfig = field(default_factory=StandstillConfig)
    heading_speed: float = 3.0
    heading_std: float = 0.1
    heading_source: str = "auto"
    t0: float | None = None
    llh: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vel_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rpy: np.ndarray = field(default_factory=lambda: np.zeros(3))
    att_std: np.ndarray = field(default_factory=lambda: np.full(3, 0.1))
    pos_std: np.ndarray = field(default_factory=lambda: np.array([1.0, 1.0, 3.0]))
    vel_std: np.ndarray = field(default_factory=lambda: np.full(3, 0.05))


class AutoInitializer:
    """Auto-initialization from the IMU at rest and the GNSS course (module docstring).

    Parameters
    ----------
    still_time, heading_speed, heading_std : the ``init.*`` parameters (s, m/s, rad).
    heading_source : ``init.heading_source`` ('auto', 'course' or 'motion').
    standstill : StandstillConfig of the still test.
    imu : ImuErrorModel, for the bias statistics of the covariance.
    gyro_bias, accel_bias : (3,) prior bias means (FRD).
    lever_arm_b : (3,) antenna position in the body frame (m, FRD).
    keep : seconds of IMU samples kept for :meth:`samples_after`.
    """

    def __init__(self, still_time, standstill, heading_speed, heading_std,
                 imu: ImuErrorModel, gyro_bias, accel_bias, lever_arm_b, keep=2.0,
                 heading_source="course"):
        if heading_source not in HEADING_SOURCES:
            raise ValueError(f"heading_source must be one of {HEADING_SOURCES}")
        self.heading_source = heading_source
        self._motion = MotionHeading()
        self._waited_since = None      # stamp of the first course the motion did not check
        self.heading_from = None       # 'course', 'motion' or 'course (unchecked)'
        self._last_fit = None          # the motion's last HeadingFit
        self.still_time = float(still_time)
        self._detector = StandstillDetector(standstill)
        self.heading_speed = float(heading_speed)
        self.heading_std = float(heading_std)
        self.imu = imu
        self._bg = tuple(float(v) for v in gyro_bias)
        self._ba = tuple(float(v) for v in accel_bias)
        self.lever_arm_b = np.asarray(lever_arm_b, dtype=float)
        self._keep = max(float(keep), MOTION_MARGIN + 1.0)
        self._t = None                 # stamp of the last IMU sample
        self._t_first = None           # stamp of the first IMU sample
        self._win = None               # open still run: [t_start, n, s0, s1, s2, q0, q1, q2]
        self._win_hist = deque()       # (t, window sums after t, rel) of the open run
        self._level = None             # committed: (roll, pitch, var_rp, t_end, rel_end)
        self._rel = (0.0, 0.0, 0.0, 1.0)   # C_{b(first sample)}^{b(now)}, Shuster quaternion
        self._omega = (0.0, 0.0, 0.0)  # last compensated rate (FRD)
        self._samples = deque()        # (t, gyro, accel, rel after t, omega)
        self._fixes = deque()          # valid fixes of the last few seconds
        self._speed = None             # horizontal GNSS speed of the latest fix (m/s)
        self._candidate = None         # (fix, vel_n, cov_vel) ready for heading
        self._velocity = None          # the latest GNSS velocity measurement
        self._result = None
        self.level_assumed = False
        self._accel_bias_var = float(np.max(np.square(imu.accel_turn_on_std)
                                            + np.square(imu.accel_gm_std)))
        self._gyro_bias_var = float(np.max(np.square(imu.gyro_turn_on_std)
                                           + np.square(imu.gyro_gm_std)))

    # ------------------------------------------------------------------ inputs
    def push_imu(self, t, gyro, accel):
        """One raw IMU sample (rad/s, m/s^2, FRD) covering ``(t_prev, t]``.

        Returns '' when used, else the reason ('non-finite value', 'stamp went backwards',
        'duplicate stamp').
        """
        t = float(t)
        g0, g1, g2 = gyro[0] - self._bg[0], gyro[1] - self._bg[1], gyro[2] - self._bg[2]
        a0, a1, a2 = accel[0] - self._ba[0], accel[1] - self._ba[1], accel[2] - self._ba[2]
        if not math.isfinite(t + g0 + g1 + g2 + a0 + a1 + a2):
            return "non-finite value"
        if self._t is not None and t <= self._t:
            return "duplicate stamp" if t == self._t else "stamp went backwards"
        if self._t is None:
            self._t_first = t
        else:
            dt = t - self._t
            # the body's rotation since the first sample, from the gyro
            rel = quat_mult(quat_from_rotvec(np.array([g0 * dt, g1 * dt, g2 * dt])),
                            np.array(self._rel))
            self._rel = tuple((rel / np.linalg.norm(rel)).tolist())
        if self.heading_source != "course" and self._result is None:
            self._motion.push_imu(t, dcm_from_quat(np.array(self._rel)), (a0, a1, a2))
        self._t = t
        self._omega = (g0, g1, g2)
        w = self._win
        still = (self._detector.update(t, (g0, g1, g2), (a0, a1, a2))
                 and (self._speed is None or self._speed < STILL_SPEED_MAX))
        if still:
            if w is None:
                w = self._win = [t, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            w[1] += 1
            w[2] += a0
            w[3] += a1
            w[4] += a2
            w[5] += a0 * a0
            w[6] += a1 * a1
            w[7] += a2 * a2
            hist = self._win_hist
            hist.append((t, tuple(w), self._rel))
            while t - hist[0][0] > MOTION_MARGIN + 1.0:
                hist.popleft()
        elif w is not None:
            self._close_window(None)
        self._samples.append((t, tuple(gyro), tuple(accel), self._rel, self._omega))
        horizon = t - self._keep
        while self._samples[0][0] < horizon:
            self._samples.popleft()
        if self._candidate is not None and self._result is None and t >= self._candidate[0].t:
            self._finish(*self._candidate)
        return ""

    def push(self, m):
        """One GNSS position or velocity measurement (other kinds are ignored)."""
        if isinstance(m, GnssPosition):
            v = self._velocity
            paired = v is not None and abs(v.t - m.t) <= VELOCITY_MATCH
            self.push_gnss(GnssEpoch(m.t, m.llh, m.cov_ned, v.vel_n if paired else None,
                                     v.cov_ned if paired else None,
                                     v.t if paired else None))
        elif isinstance(m, GnssVelocity):
            self._velocity = m
            last = self._fixes[-1] if self._fixes else None
            if last is None or abs(m.t - last.t) > VELOCITY_MATCH:
                return
            # the latest fix takes the velocity nearest to it, whichever arrived first
            used_t = last.t if last.vel_t is None else last.vel_t
            if last.vel_n is None or abs(m.t - last.t) < abs(used_t - last.t):
                self._fixes.pop()
                self.push_gnss(GnssEpoch(last.t, last.llh, last.cov_pos_ned, m.vel_n,
                                         m.cov_ned, m.t))

    def push_gnss(self, fix):
        """One :class:`GnssEpoch` (antenna position; velocity optional)."""
        if self._result is not None:
            return
        llh = np.asarray(fix.llh, dtype=float)
        if llh.shape != (3,) or not np.all(np.isfinite(llh)):
            return
        if self._fixes and fix.t <= self._fixes[-1].t:
            return
        vel, cov_v = fix.vel_n, fix.cov_vel_ned
        if vel is None:
            base = None
            for old in reversed(self._fixes):
                if fix.t - old.t >= POSITION_DIFFERENCE_BASELINE:
                    base = old
                    break
            if base is not None:
                dt = fix.t - base.t
                vel = earth.llh_delta_to_ned(llh, np.asarray(base.llh, dtype=float)) / dt
                cov_v = (np.asarray(fix.cov_pos_ned) + np.asarray(base.cov_pos_ned)) / dt ** 2
        if fix.vel_n is not None and self.heading_source != "course":
            self._motion.push_velocity(fix.t if fix.vel_t is None else fix.vel_t, fix.vel_n)
        self._fixes.append(fix)
        while fix.t - self._fixes[0].t > 3.0 * POSITION_DIFFERENCE_BASELINE:
            self._fixes.popleft()
        self._speed = None if vel is None else math.hypot(vel[0], vel[1])
        if self._speed is not None and self._speed >= STILL_SPEED_MAX and self._win is not None:
            # moving: the open still run ends some time before this fix; keep what is
            # older than MOTION_MARGIN before it
            self._close_window(fix.t - MOTION_MARGIN)
        if vel is not None and (self._speed > self.heading_speed
                                or (self.heading_source == "motion"
                                    and self._speed >= STILL_SPEED_MAX)):
            self._candidate = (fix, np.asarray(vel, dtype=float), np.asarray(cov_v, dtype=float))
            if self._t is not None and self._t >= fix.t:
                self._finish(*self._candidate)

    # ------------------------------------------------------------------ results
    def result(self):
        """``(t0, NavState, P0)`` when ready, else None (see :attr:`status`)."""
        return self._result

    def samples_after(self, t0):
        """The pushed IMU samples newer than ``t0``: a list of ``(t, gyro, accel)``."""
        return [(s[0], s[1], s[2]) for s in self._samples if s[0] > t0]

    @property
    def levelled(self):
        """True once a still period has given roll and pitch."""
        return self._level is not None

    # ------------------------------------------------------------------ internals
    def _close_window(self, t_cut):
        """End the open still run; commit it as the level if it lasted ``still_time``.

        The run ends at its last sample, or at its last sample <= ``t_cut``.
        """
        hist = self._win_hist
        snap = None
        for item in reversed(hist):
            if t_cut is None or item[0] <= t_cut:
                snap = item
                break
        if snap is not None:
            t_end, sums, rel_end = snap
            if t_end - sums[0] >= self.still_time and sums[1] >= 2:
                self._set_level(sums, t_end, rel_end)
        self._win = None
        hist.clear()

    def _set_level(self, w, t_end, rel_end):
        n = w[1]
        f = [w[2] / n, w[3] / n, w[4] / n]
        var = [max(w[5 + i] / n - f[i] * f[i], 0.0) / n for i in range(3)]
        roll = math.atan2(-f[1], -f[2])
        pitch = math.atan2(f[0], math.hypot(f[1], f[2]))
        g = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        if not 0.5 * NOMINAL_G < g < 1.5 * NOMINAL_G:
            # a "still" accelerometer that does not feel gravity is broken: no level from it
            return
        var_rp = (max(var) + self._accel_bias_var) / (g * g)
        self._level = (roll, pitch, var_rp, t_end, rel_end)

    def _attitude_at(self, t):
        """(rel quaternion, omega) of the last kept sample at or before ``t``."""
        for s in reversed(self._samples):
            if s[0] <= t:
                return s[3], s[4]
        return self._rel, self._omega

    def _finish(self, fix, vel_ant, cov_v):
        if self._win is not None:
            self._close_window(fix.t - MOTION_MARGIN)
        rel, omega = self._attitude_at(fix.t)
        if self._level is not None:
            roll0, pitch0, var_rp, t_level, rel_end = self._level
        else:
            roll0, pitch0, var_rp = 0.0, 0.0, LEVEL_ASSUMED_STD ** 2
            t_level, rel_end = self._t_first, (0.0, 0.0, 0.0, 1.0)
        # C_n^b(t0) = C_{b_level}^{b(t0)} C(roll0, pitch0, yaw_level); the unknown yaw of the
        # level period only adds to the yaw (right-multiplied rotation about down), so the
        # roll and pitch of that product with yaw_level = 0 are those at t0, whatever it was
        carry = dcm_from_quat(np.array(rel)) @ dcm_from_quat(np.array(rel_end)).T
        level = dcm_from_quat(quat_from_euler(np.array([roll0, pitch0, 0.0])))
        m = carry @ level
        e = euler_from_dcm(m)
        heading = self._heading(fix.t, math.atan2(vel_ant[1], vel_ant[0]), e[2],
                                dcm_from_quat(np.array(rel_end)).T @ level)
        if heading is None:
            self._candidate = None         # wait for the next fix
            return
        yaw, yaw_std = heading
        euler = np.array([e[0], e[1], yaw])
        quat = quat_from_euler(euler)
        mat_nb = dcm_from_quat(quat).T
        la = self.lever_arm_b
        llh = antenna_llh(np.asarray(fix.llh, dtype=float), mat_nb, -la)
        vel = vel_ant - mat_nb @ np.cross(np.asarray(omega), la)
        carried = 0.0 if t_level is None else max(fix.t - t_level, 0.0)
        rp_std = math.sqrt(var_rp + self._gyro_bias_var * carried * carried)
        att_std = np.array([rp_std, rp_std, yaw_std])
        P0 = initial_covariance(euler, att_std, np.ones(3), np.ones(3), self.imu)
        P0[POS, POS] = _sym(fix.cov_pos_ned)
        P0[VEL, VEL] = _sym(cov_v)
        nav = NavState(quat, llh, vel, np.array(self._bg), np.array(self._ba))
        self.level_assumed = self._level is None
        self._result = (float(fix.t), nav, P0)

    def _heading(self, t, course, yaw_level, c_l_b0):
        """``(yaw, sigma)`` at ``t`` by ``heading_source``, or None to wait.

        ``yaw_level``: the yaw of the level frame's body at ``t`` (the gyros' carry);
        ``c_l_b0``: C_L^{b0}, the level frame in the first sample's body frame.
        """
        if self.heading_source == "motion" and self._level is None:
            return None                    # the motion's heading needs the level
        if self.heading_source == "course" or self._level is None:
            self.heading_from = "course"
            return course, self.heading_std
        fit = self._motion.fit(c_l_b0.T)
        self._last_fit = fit
        if fit is None or fit.pairs < ALIGN_PAIRS:
            fit_std = math.inf
        else:
            fit_std = fit.std
        yaw = None if fit is None else _wrap(yaw_level + fit.psi)
        motion = (yaw, max(ALIGN_STD_FACTOR * fit_std, ALIGN_STD_MIN))
        if self.heading_source == "motion":
            if fit_std > ALIGN_STD:
                return None
            self.heading_from = "motion"
            return motion
        if self._waited_since is None:
            self._waited_since = t
        waited = t - self._waited_since >= ALIGN_WAIT
        if fit_std <= CHECK_STD:
            apart = abs(_wrap(yaw - course))
            if apart <= max(3.0 * math.hypot(fit_std, self.heading_std), AGREE_MIN):
                self.heading_from = "course"
                return course, self.heading_std
            if fit_std <= ALIGN_STD or waited:
                # the IMU does not point along the direction of travel
                self.heading_from = "motion"
                return motion
            return None
        if not waited:
            return None
        self.heading_from = "course (unchecked)"
        return course, self.heading_std

    @property
    def status(self):
        """What the initializer waits for, in words.

        Human-readable, e.g. 'levelling: 0.4/1.0 s still'.
        """
        if self._result is not None:
            extra = " (level assumed: never still before moving)" if self.level_assumed else ""
            return f"ready (heading from the {self.heading_from})" + extra
        parts = []
        if not self._fixes:
            parts.append("waiting for a fix")
        if self._t is None:
            parts.append("waiting for IMU")
        else:
            held = 0.0 if self._win is None else self._t - self._win[0]
            if self._level is None and held < self.still_time:
                parts.append(f"levelling: {held:.1f}/{self.still_time:.1f} s still")
        speed = self._speed
        now = "" if speed is None else f" (now {speed:.1f} m/s)"
        if self._waited_since is not None or self.heading_source == "motion":
            fit = self._last_fit
            got = ("" if fit is None else
                   f": sigma {math.degrees(fit.std):.0f} deg over {fit.pairs} GNSS epochs")
            parts.append(f"waiting for accelerations to align the heading{got} (needs "
                         f"{math.degrees(ALIGN_STD):.0f} deg; the course is not trusted "
                         f"alone: the mount's yaw may be another)")
        else:
            parts.append(f"waiting for speed > {self.heading_speed:g} m/s for heading{now}")
        return "; ".join(parts)


def _wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


def _sym(c):
    c = np.asarray(c, dtype=float)
    return 0.5 * (c + c.T)


def auto_initializer(init: InitConfig, imu: ImuErrorModel, lever_arm_b, keep=2.0):
    """An :class:`AutoInitializer` from the ``init`` section, IMU model and lever arm.

    From the typed ``init`` section, the IMU model (its biases are the prior means) and the
    antenna lever arm.
    """
    return AutoInitializer(init.still_time, init.standstill, init.heading_speed,
                           init.heading_std, imu, imu.gyro_bias, imu.accel_bias, lever_arm_b,
                           keep=keep, heading_source=init.heading_source)


def from_parameters(init: InitConfig, imu: ImuErrorModel):
    """Initial state of ``initial_state.mode: parameters``.

    Returns ``(t0 or None, NavState, P0)``.

    The state is ``init.llh`` (rad, m), ``init.vel_ned`` (m/s), ``init.rpy`` (rad, FRD w.r.t.
    NED, ZYX); the covariance is :func:`~ins_gnss_fusion.core.estimator.initial_covariance`
    of ``att_std``, ``pos_std``, ``vel_std`` and the bias statistics; the prior bias means
    are the IMU model's calibrated biases. ``t0`` is ``init.t0`` (None: the caller takes the
    first IMU stamp).
    """
    euler = np.asarray(init.rpy, dtype=float)
    nav = NavState(quat_from_euler(euler), np.asarray(init.llh, dtype=float),
                   np.asarray(init.vel_ned, dtype=float), np.asarray(imu.gyro_bias, dtype=float),
                   np.asarray(imu.accel_bias, dtype=float))
    P0 = initial_covariance(euler, init.att_std, init.pos_std, init.vel_std, imu)
    return init.t0, nav, P0
