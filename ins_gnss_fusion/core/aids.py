"""Land-vehicle aids (ZUPT, ZARU, NHC) as measurement kinds, and when each applies.

Zero velocity (ZUPT), zero angular rate (ZARU) and the non-holonomic constraint (NHC), as
measurement kinds, and :class:`LandVehicleAids`, which decides when each applies.

Kinds (``z`` measured minus predicted, ``H`` w.r.t. the error state of
:mod:`ins_gnss_fusion.core.state`; ``C = Chat_b^n``, the filter's error convention
``C_n^b = (I - 2 [dq x]) Chat_n^b``):

``zupt`` (3 dof)
    at rest the IMU's NED velocity is zero: ``z = -vhat_n``, ``H_v = I``, ``R = zupt_std^2 I``.
``zaru`` (3 dof)
    at rest the vehicle turns with the Earth only. The mean raw rate of the standstill window
    ``wbar`` (vehicle FRD) is modelled as ``(I + S_g) C^T omega_ie^n + b``, so ``z = wbar -
    (I + S_g) C^T omega_ie^n - bhat``, ``H_bg = I`` (both gyro bias states), ``H_att = 2 (I +
    S_g) [(C^T omega_ie^n) x]``, ``R = zaru_std^2 I``. One ZARU per window of fresh samples
    (the same samples never count twice).
``nhc`` (2 dof)
    a wheeled vehicle does not slide sideways nor leave the road: the body velocity ``v_b =
    C^T v_n`` has ``v_y = v_z = 0``. ``v_b = vhat_b + C^T dv + 2 [vhat_b x] dq``, so ``z =
    -vhat_b[1:3]``, ``H`` the rows 1, 2 of ``[2 [vhat_b x], C^T]`` on (attitude, velocity),
    ``R = diag(nhc_std)^2``. It holds at the rear axle; at an IMU a distance ``d`` ahead of it
    a turn at rate ``r`` adds ``r d`` sideways. ``nhc_lever`` (``l``, from the IMU to the point
    that does not slide, in the constraint's frame) moves the constraint there: ``v_b`` becomes
    ``v_b + omega_nb x l_b`` with ``omega_nb = omega_ib - C^T omega_in^n``, which adds ``2 [l_b
    x] [(C^T omega_in^n) x]`` to ``H_att`` and ``[l_b x] (I + S_g)^-1`` to ``H_bg`` (both gyro
    bias states), as for the GNSS antenna's lever arm. It is applied only while the vehicle
    moves faster than ``nhc_min_speed`` and turns slower than ``nhc_max_rate`` (and never at
    rest). It needs the IMU's axes to be the vehicle's: give ``imu.mount_rpy``, and
    ``nhc_mount_rpy`` for what remains.

When (:class:`LandVehicleAids`): the standstill is detected from the IMU
(:class:`~ins_gnss_fusion.core.standstill.StandstillDetector`: block means, robust to engine
vibration) with three witnesses that can only veto: the GNSS speed (``standstill.speed_max``,
while fixes come), the filter's own horizontal speed (``ins_speed_max``, always, so also
in an outage; well above what the INS drifts to there, so that a real stop is not refused)
and the filter's horizontal acceleration (``ins_accel_max``: the window's mean specific
force, less the accelerometer bias estimate, rotated by the filter's attitude; steady
braking keeps the specific force constant, so the IMU alone takes it for rest, and a ZUPT
there stops the INS metres short of the car).
ZUPT and NHC are applied at ``rate`` Hz.

Aids are gated like any kind. The ZARU and the NHC are never forced in by the gate's
recovery. The ZUPT is, once, after ``gate_reset_time`` s of refusals in a row inside one
standstill (both witnesses agreeing on rest all along): at a real stop in a GNSS outage the
INS velocity has drifted, and a gate that refused every ZUPT would let it drift on for the
whole stop. It is never forced at the first refusal of a standstill, which may be the end of
a smooth deceleration that must not be pulled to rest, and the recovery's window of forcing
every refusal that follows does not apply to it.
"""
import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from . import earth
from .attitude import dcm_from_quat, mount_matrix, skew
from .measurements import Measurement, point_velocity_b, register
from .standstill import StandstillConfig, StandstillDetector
from .state import ATT, BG_GM, BG_RW, N_STATES, VEL


@dataclass(frozen=True)
class AidsConfig:
    """The ``aids.*`` and ``standstill.*`` parameters (SI)."""

    zupt: bool = True
    zaru: bool = True
    nhc: bool = False
    rate: float = 5.0                      # Hz, ZUPT and NHC
    zupt_std: float = 0.02                 # m/s
    zaru_std: float = 1e-3                 # rad/s
    nhc_std: tuple = (0.1, 0.1)            # m/s, lateral and vertical
    nhc_min_speed: float = 2.0             # m/s
    nhc_max_rate: float = 0.3              # rad/s
    #: the IMU body's roll, pitch, yaw in the frame of the constraint (FRD, rad; as
    #: attitude.mount_matrix(..., 'frd')): the axes along which the vehicle does not slide
    nhc_mount_rpy: tuple = (0.0, 0.0, 0.0)
    #: from the IMU to the point that does not slide (the rear axle), in that frame (m)
    nhc_lever: tuple = (0.0, 0.0, 0.0)
    #: the filter's own horizontal speed (m/s) above which a standstill the IMU detects is
    #: vetoed: the witness that is always there, GNSS outages included (an IMU without
    #: vibration looks still at a steady speed on a straight road)
    ins_speed_max: float = 2.0
    #: the filter's horizontal kinematic acceleration (m/s^2) above which a standstill the
    #: IMU detects is vetoed (None: no such witness)
    ins_accel_max: float | None = 0.8
    standstill: StandstillConfig = field(default_factory=StandstillConfig)

    @property
    def any(self):
        return self.zupt or self.zaru or self.nhc


def _finite(v, n):
    v = np.asarray(v, dtype=float)
    return v.shape == (n,) and bool(np.all(np.isfinite(v)))


@register
@dataclass(frozen=True)
class ZeroVelocity(Measurement):
    """ZUPT at ``t``: the vehicle is at rest (module docstring)."""

    kind: ClassVar[str] = "zupt"
    dof: ClassVar[int] = 3
    states: ClassVar[slice] = VEL
    recover: ClassVar[bool] = True
    reanchor: ClassVar[bool] = False
    t: float
    std: float

    def validate(self):
        return "" if math.isfinite(self.t) and self.std > 0.0 else "bad zupt"

    def matrices(self, lin):
        H = np.zeros((3, N_STATES))
        H[:, VEL] = np.eye(3)
        return -np.asarray(lin.vel_n, dtype=float), H, np.eye(3) * self.std ** 2


@register
@dataclass(frozen=True)
class ZeroRate(Measurement):
    """ZARU at ``t``: ``rate`` the mean raw rate of the standstill window (rad/s, FRD)."""

    kind: ClassVar[str] = "zaru"
    dof: ClassVar[int] = 3
    states: ClassVar[slice] = BG_RW
    recover: ClassVar[bool] = False
    t: float
    rate: np.ndarray
    std: float

    def validate(self):
        ok = math.isfinite(self.t) and _finite(self.rate, 3) and self.std > 0.0
        return "" if ok else "bad zaru"

    def matrices(self, lin):
        scale = np.linalg.inv(lin.gyro_scale_inv)              # I + S_g
        w_ie_b = lin.mat_nb.T @ earth.rate_ie_n(lin.llh[0])
        z = np.asarray(self.rate, dtype=float) - scale @ w_ie_b - lin.gyro_bias
        H = np.zeros((3, N_STATES))
        H[:, ATT] = 2.0 * scale @ skew(w_ie_b)
        H[:, BG_RW] = np.eye(3)
        H[:, BG_GM] = np.eye(3)
        return z, H, np.eye(3) * self.std ** 2


@register
@dataclass(frozen=True)
class NonHolonomic(Measurement):
    """NHC at ``t``: no lateral and no vertical velocity in the vehicle frame.

    See the module docstring. ``mat_vb`` takes body FRD vectors to that frame (identity: the
    body's), ``lever`` is ``nhc_lever`` in that frame (m).
    """

    kind: ClassVar[str] = "nhc"
    dof: ClassVar[int] = 2
    recover: ClassVar[bool] = False
    t: float
    std: tuple
    mat_vb: np.ndarray = field(default_factory=lambda: np.eye(3))
    lever: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def validate(self):
        ok = (math.isfinite(self.t) and len(self.std) == 2 and min(self.std) > 0.0
              and _finite(self.lever, 3))
        return "" if ok else "bad nhc"

    def matrices(self, lin):
        m = self.mat_vb
        v_b, H = point_velocity_b(lin, m.T @ np.asarray(self.lever, dtype=float))
        H = m @ H
        return -(m @ v_b)[1:3], H[1:3], np.diag(np.square(np.asarray(self.std, dtype=float)))


class LandVehicleAids:
    """Decides, sample by sample, which aids apply (module docstring).

    Feed it the raw IMU samples (vehicle FRD) with :meth:`push_imu` and the GNSS speeds with
    :meth:`push_speed`; :meth:`due` returns the aid measurements stamped ``t``.
    ``counts`` holds 'standstills' (periods detected) and 'standstill s' (their time), and
    'standstills vetoed by the filter speed' (periods the IMU saw as still while the filter
    moved faster than ``ins_speed_max``: not standstills, counted apart) and 'standstills
    vetoed by the filter acceleration' (``ins_accel_max``).
    """

    def __init__(self, config: AidsConfig, gyro_bias=(0.0, 0.0, 0.0)):
        self.config = config
        self.detector = StandstillDetector(config.standstill, gyro_bias)
        self._period = 1.0 / config.rate
        self._next = -math.inf
        self._still = False
        self._still_since = None
        self._zaru_sums = [0.0, 0.0, 0.0, 0]
        self._zaru_from = None
        self._nhc_frame = mount_matrix(config.nhc_mount_rpy, "frd")
        self._nhc_lever = np.asarray(config.nhc_lever, dtype=float)
        self._ins_speed2 = config.ins_speed_max ** 2
        self._vetoed = False
        self._ended = None                      # the end of a standstill, until taken back
        self._accel_decision = (-1, False)      # (detector decision, vetoed)
        self.counts = {"standstills": 0, "standstill s": 0.0,
                       "standstills vetoed by the filter speed": 0,
                       "standstills vetoed by the filter acceleration": 0}

    def push_speed(self, t, speed):
        """A GNSS horizontal speed (m/s) stamped ``t``: the standstill witness."""
        self.detector.update_speed(t, speed)

    def push_imu(self, t, gyro, accel, vel_n=None, estimator=None):
        """One raw sample, with the filter's NED velocity after it; whether at rest.

        ``vel_n`` is the second witness (None: none), ``estimator`` (its nominal attitude and
        accelerometer bias) the third; returns whether the vehicle is at rest.
        """
        still = self.detector.update(t, gyro, accel)
        if still and estimator is not None and self.config.ins_accel_max is not None:
            still = not self._accelerating(estimator)
        if still and vel_n is not None and \
                vel_n[0] * vel_n[0] + vel_n[1] * vel_n[1] > self._ins_speed2:
            still = False
            if not self._vetoed:
                self._vetoed = True
                self.counts["standstills vetoed by the filter speed"] += 1
        elif self._vetoed:
            self._vetoed = False
        if still != self._still:
            self._still = still
            if still:
                self.counts["standstills"] += 1
                self._still_since = t
                self._zaru_sums = [0.0, 0.0, 0.0, 0]
                self._zaru_from = t
            else:
                self.counts["standstill s"] += t - self._still_since
                self._ended = t
        if still:
            s = self._zaru_sums
            s[0] += gyro[0]
            s[1] += gyro[1]
            s[2] += gyro[2]
            s[3] += 1
        return still

    def _accelerating(self, estimator):
        """Whether the filter's horizontal acceleration exceeds ``ins_accel_max``.

        Over the detector's last still window; decided once per detector decision.
        """
        decision = self.detector.decisions
        if decision != self._accel_decision[0]:
            nominal = estimator.nominal
            f = np.asarray(self.detector.window_force) - np.asarray(nominal.accel_bias)
            f_n = dcm_from_quat(np.asarray(nominal.x[0:4])).T @ f
            vetoed = math.hypot(f_n[0], f_n[1]) > self.config.ins_accel_max
            if vetoed and not self._accel_decision[1]:
                self.counts["standstills vetoed by the filter acceleration"] += 1
            self._accel_decision = (decision, vetoed)
        return self._accel_decision[1]

    @property
    def still(self):
        return self._still

    #: the margin (s) by which :meth:`quiet_until` and :meth:`applies_from` come early: the
    #: sample that changes a decision (found by floor() or a comparison) is never before them
    MARGIN = 1e-6

    def quiet_until(self, t0):
        """Until when (s) :meth:`push_imu` only takes the samples from ``t0``; None: now.

        While the vehicle moves and the detector's last decision said so (or the GNSS speed
        witness vetoes it), a sample only adds to the detector's block until its next
        decision, the next aid epoch or a change of the witness: the samples before any of
        these need none of the filter's state (its velocity, attitude) and are given no aid.
        At rest every sample is the filter's business (ZUPT, ZARU, its vetoes, a take-back).
        """
        det = self.detector
        decision = det.next_decision()
        if self._still or decision is None:
            return None
        until = min(self._next, decision) - self.MARGIN
        if det.imu_still:
            vetoed = det.witness_vetoes_until(t0)
            if vetoed is None:
                return None
            until = min(until, vetoed - self.MARGIN)
        return until

    def applies_from(self):
        """The stamp (s) from which :meth:`due` may give an aid; -inf: at once.

        The next epoch; at rest the next ZARU or detector decision too (a take-back, when
        the standstill ends there).
        """
        limit = self._next
        if self._still:
            decision = self.detector.next_decision()
            if decision is None:
                return -math.inf
            limit = min(limit, decision, self._zaru_from + self.config.standstill.window)
        return limit - self.MARGIN

    def take_back(self):
        """``(kinds, since)`` once, when a standstill has just ended; else None.

        The detector sees the motion only once a whole block shows it, and a car creeping
        off stays under its thresholds a while: the ZUPTs and ZARUs of the standstill's last
        ``standstill.window`` s may have been applied in motion. The filter takes them back
        (:meth:`~.sequencer.TimeOrderedFilter.retract`) and has the IMU alone over that
        time, which follows the start (without it, the INS is held back by the distance
        crept: 0.2 m at the end of a 30 s outage that ends as the car moves off).
        """
        t, self._ended = self._ended, None
        if t is None:
            return None
        return (ZeroVelocity.kind, ZeroRate.kind), t - self.config.standstill.window

    def due(self, t, estimator):
        """The aids stamped ``t`` (a list, often empty).

        ``estimator`` (its velocity ``vel_n`` and compensated ``rate``) decides the NHC
        conditions.
        """
        cfg = self.config
        out = []
        if self._still and cfg.zaru and t - self._zaru_from >= cfg.standstill.window:
            s = self._zaru_sums
            if s[3] > 0:
                out.append(ZeroRate(t, np.array(s[0:3]) / s[3], cfg.zaru_std))
            self._zaru_sums = [0.0, 0.0, 0.0, 0]
            self._zaru_from = t
        if t < self._next:
            return out
        self._next = t + self._period
        if self._still:
            if cfg.zupt:
                out.append(ZeroVelocity(t, cfg.zupt_std))
        elif cfg.nhc:
            vel_n = estimator.vel_n
            speed = math.sqrt(vel_n[0] ** 2 + vel_n[1] ** 2 + vel_n[2] ** 2)
            if speed > cfg.nhc_min_speed and abs(estimator.rate[2]) < cfg.nhc_max_rate:
                out.append(NonHolonomic(t, tuple(cfg.nhc_std), self._nhc_frame,
                                        self._nhc_lever))
        return out
