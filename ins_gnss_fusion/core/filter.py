"""The closed-loop loosely coupled INS/GNSS filter: mechanization + 21-state EKF.

:class:`InsGnssFilter` is the one object that both the offline ``run`` and the ROS node
drive: ``push_imu`` for every IMU sample, ``push_gnss`` for every fix. It owns

* the nominal navigation state, integrated by :func:`mechanization.step` at the IMU rate;
* the total bias estimates (the calibrated static biases as prior mean, plus the closed-loop
  corrections);
* the 21 x 21 error covariance, propagated every ``cov_steps`` IMU steps with the mean rate
  and specific force of those steps, and always up to the exact time of a fix before it is
  applied (``test/test_filter.py`` shows that propagating every step gives the same
  solution to well below the noise);
* time handling: a fix is applied at its own stamp. If it is ahead of the IMU it waits, and
  the IMU interval that contains its stamp is split there (propagate to the fix, correct,
  go on with the same sample). If it arrives late, the filter rewinds to the stored state
  of that interval, applies it and re-propagates through the kept samples, re-applying any
  later fixes: the result does not depend on the order in which messages arrive.

Input that cannot be used (NaN, a stamp going backwards, a duplicate, a fix older than the
history, a non-positive-definite covariance, an innovation failing the chi-square gate) is
refused with a reason; the counts are in :attr:`InsGnssFilter.stats`.
"""
import bisect
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from . import earth, ekf, measurements
from .attitude import dcm_from_quat, euler_from_quat, quat_from_euler
from .imu_model import ImuErrorModel
from .mechanization import step as mech_step
from .state import ATT, BA_GM, BA_RW, BG_GM, BG_RW, N_STATES, POS, VEL


@dataclass(frozen=True)
class FilterConfig:
    """Everything the filter needs besides the data.

    Attributes
    ----------
    imu : ImuErrorModel
        Noise densities, Gauss-Markov correlation times and calibrated scale factors.
        The biases of the model are *not* used here: the prior bias means are given to
        the filter with the initial state.
    lever_arm_b : (3,) antenna position in the body frame (m, FRD).
    cov_steps : IMU steps per covariance propagation.
    history : seconds of IMU samples kept to apply late fixes.
    max_imu_gap : an IMU interval longer than this (s) is counted as a gap.
    gate_probability : chi-square gate of the position and velocity innovations (each 3
        dof); ``None`` disables gating.
    gate_reset_time : after this many seconds of consecutive gate rejections the next fix
        is applied anyway (re-anchoring after a long outage instead of diverging).
    """

    imu: ImuErrorModel
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))
    cov_steps: int = 10
    history: float = 2.0
    max_imu_gap: float = 0.1
    gate_probability: float | None = 0.9999
    gate_reset_time: float = 5.0

    def __post_init__(self):
        if int(self.cov_steps) < 1:
            raise ValueError("cov_steps must be at least 1")
        if not self.history > 0.0:
            raise ValueError("history must be positive (s)")
        if not self.max_imu_gap > 0.0:
            raise ValueError("max_imu_gap must be positive (s)")
        if self.gate_probability is not None and not 0.0 < self.gate_probability < 1.0:
            raise ValueError("gate_probability must lie in (0, 1) or be None")
        if not self.gate_reset_time > 0.0:
            raise ValueError("gate_reset_time must be positive (s)")
        la = np.asarray(self.lever_arm_b, dtype=float)
        if la.shape != (3,) or not np.all(np.isfinite(la)):
            raise ValueError("lever_arm_b must be 3 finite numbers (m)")
        object.__setattr__(self, "lever_arm_b", la)


@dataclass(frozen=True)
class NavState:
    """Navigation solution: attitude quaternion (C_n^b), llh, NED velocity, total biases."""

    quat: np.ndarray
    llh: np.ndarray
    vel_n: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray

    @property
    def euler(self):
        return euler_from_quat(self.quat)

    @property
    def mat_nb(self):
        return dcm_from_quat(self.quat).T


@dataclass(frozen=True)
class GnssFix:
    """One GNSS epoch: position (and optionally NED velocity) of the antenna at time ``t``.

    ``cov_pos_ned`` is 3 x 3 in m^2 (NED), ``cov_vel_ned`` 3 x 3 in (m/s)^2.
    """

    t: float
    llh: np.ndarray
    cov_pos_ned: np.ndarray
    vel_n: np.ndarray | None = None
    cov_vel_ned: np.ndarray | None = None


@dataclass
class UpdateResult:
    """What happened to one fix."""

    status: str             # 'applied', 'pending', 'rejected'
    reason: str = ""
    nis_pos: float = float("nan")
    nis_vel: float = float("nan")


def initial_covariance(euler, att_std, pos_std_ned, vel_std_ned, imu: ImuErrorModel):
    """Initial 21 x 21 covariance from the stated one-sigma uncertainties.

    ``att_std`` are roll, pitch, yaw standard deviations (rad); they are mapped to the
    body-frame half-angle error ``dq`` through the Euler-rate matrix. The random-walk bias
    states start with the turn-on variation of the constant bias about its calibrated
    value, the Gauss-Markov states with their stationary variance.
    """
    P = np.zeros((N_STATES, N_STATES))
    E = euler_rate_matrix(euler)
    Einv = np.linalg.inv(E)
    P[ATT, ATT] = 0.25 * Einv @ np.diag(np.square(att_std)) @ Einv.T
    P[POS, POS] = np.diag(np.square(pos_std_ned))
    P[VEL, VEL] = np.diag(np.square(vel_std_ned))
    P[BG_RW, BG_RW] = np.diag(np.square(imu.gyro_turn_on_std))
    P[BG_GM, BG_GM] = np.diag(np.square(imu.gyro_gm_std))
    P[BA_RW, BA_RW] = np.diag(np.square(imu.accel_turn_on_std))
    P[BA_GM, BA_GM] = np.diag(np.square(imu.accel_gm_std))
    return P


def euler_rate_matrix(euler):
    """``E`` with ``d[roll, pitch, yaw] = E dphi`` for a small body-frame rotation ``dphi``."""
    r, p = euler[0], euler[1]
    sr, cr, tp, cp = math.sin(r), math.cos(r), math.tan(p), math.cos(p)
    return np.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]])


#: inputs beyond these are refused as implausible (rad/s, m/s^2, m)
MAX_RATE = 50.0
MAX_SPECIFIC_FORCE = 500.0
MAX_HEIGHT = 1e5
#: longest covariance step (s); longer IMU intervals (gaps) are propagated in sub-steps
MAX_COV_STEP = 0.1


def _chi2_3(prob):
    from scipy.stats import chi2
    return float(chi2.ppf(prob, 3))


class InsGnssFilter:
    """Closed-loop INS/GNSS EKF (see the module docstring).

    Parameters
    ----------
    config : FilterConfig
    t0 : float, time of the initial state (s); the first IMU sample must be later.
    nav0 : NavState, the initial navigation state and prior bias means.
    P0 : (21, 21) initial error covariance.
    """

    def __init__(self, config: FilterConfig, t0, nav0: NavState, P0):
        self.config = config
        imu = config.imu
        self._q_psd = np.asarray(imu.noise_psd(), dtype=float)
        self._gyro_tau = np.asarray(imu.gyro_gm_tau, dtype=float)
        self._accel_tau = np.asarray(imu.accel_gm_tau, dtype=float)
        self._sg_inv = np.linalg.inv(np.eye(3) + np.asarray(imu.gyro_scale, dtype=float))
        self._sa_inv = np.linalg.inv(np.eye(3) + np.asarray(imu.accel_scale, dtype=float))
        self._scaled = not (np.allclose(imu.gyro_scale, 0.0) and np.allclose(imu.accel_scale, 0.0))
        self._sg_list = self._sg_inv.tolist()
        self._sa_list = self._sa_inv.tolist()
        self._gate = None if config.gate_probability is None else _chi2_3(config.gate_probability)
        self._cov_steps = int(config.cov_steps)
        self._history = float(config.history)
        P0 = np.array(P0, dtype=float)
        if P0.shape != (N_STATES, N_STATES) or not np.all(np.isfinite(P0)):
            raise ValueError("P0 must be a finite 21 x 21 matrix")
        np.linalg.cholesky(0.5 * (P0 + P0.T))  # raises LinAlgError if not positive definite
        self._t = float(t0)
        self._x = tuple(float(v) for v in np.concatenate([nav0.quat, nav0.llh, nav0.vel_n]))
        self._bg = tuple(float(v) for v in nav0.gyro_bias)
        self._ba = tuple(float(v) for v in nav0.accel_bias)
        # the Gauss-Markov parts of the bias estimates (included in _bg, _ba): they decay
        # with their correlation times between corrections, as the model says
        self._bg_gm = (0.0, 0.0, 0.0)
        self._ba_gm = (0.0, 0.0, 0.0)
        self._decay_dt = None
        self._decay = None
        self._P = 0.5 * (P0 + P0.T)
        # accumulators since the last covariance propagation: T, sum w dt, sum f dt, steps
        self._acc = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)
        self._last_w = (0.0, 0.0, 0.0)
        self._hist = deque()       # (snapshot, sample) in time order
        self._pending = []         # fixes ahead of the IMU, sorted by time
        self._seen = deque()       # (fix, stats effects) of fixes applied or gated, in order
        self._effects = None
        self._rejecting_since = None
        self.stats = {
            "imu_accepted": 0, "imu_rejected": {}, "imu_gaps": 0,
            "gnss_applied": 0, "gnss_rejected": {}, "gnss_late": 0, "gnss_forced": 0,
            "last_update_t": float("nan"), "last_nis_pos": float("nan"),
            "last_nis_vel": float("nan"),
        }

    # ------------------------------------------------------------------ state access
    @property
    def t(self):
        """Time of the current state (s)."""
        return self._t

    @property
    def P(self):
        """Current error covariance (do not modify)."""
        return self._P

    @property
    def nav(self) -> NavState:
        x = self._x
        return NavState(np.array(x[0:4]), np.array(x[4:7]), np.array(x[7:10]),
                        np.array(self._bg), np.array(self._ba))

    def state_tuple(self):
        """The ten nominal floats ``(q1..q4, lat, lon, h, vn, ve, vd)`` (cheap)."""
        return self._x

    def bias_tuples(self):
        return self._bg, self._ba

    def last_rate(self):
        """Compensated angular rate of the last IMU step (rad/s, body)."""
        return self._last_w

    def std(self):
        """One-sigma of position (m NED), velocity (m/s NED) and roll/pitch/yaw (rad)."""
        d = np.diag(self._P)
        pos = np.sqrt(d[POS])
        vel = np.sqrt(d[VEL])
        return pos, vel, np.sqrt(np.diag(self.euler_covariance()))

    def euler_covariance(self):
        """3 x 3 covariance of roll, pitch, yaw (rad^2) from the ``dq`` block."""
        E = euler_rate_matrix(euler_from_quat(np.array(self._x[0:4])))
        return 4.0 * E @ self._P[ATT, ATT] @ E.T

    # ------------------------------------------------------------------ inputs
    def push_imu(self, t, gyro, accel):
        """Take one IMU sample (raw rate rad/s and specific force m/s^2, body FRD).

        The sample covers ``(t_prev, t]``; ``gyro`` and ``accel`` are sequences of three
        floats (kept as given in the history, so pass tuples or lists, not views of a
        buffer that changes). Returns ``True`` if used, else the reason string.
        """
        t = float(t)
        if not math.isfinite(t + gyro[0] + gyro[1] + gyro[2] + accel[0] + accel[1] + accel[2]):
            return self._reject_imu("non-finite value")
        m, a = MAX_RATE, MAX_SPECIFIC_FORCE
        if not (-m < gyro[0] < m and -m < gyro[1] < m and -m < gyro[2] < m
                and -a < accel[0] < a and -a < accel[1] < a and -a < accel[2] < a):
            return self._reject_imu("implausible value")
        if t <= self._t:
            return self._reject_imu("duplicate stamp" if t == self._t else "stamp went backwards")
        if t - self._t > self.config.max_imu_gap:
            self.stats["imu_gaps"] += 1
        sample = (t, gyro, accel)
        hist = self._hist
        hist.append((self._snapshot(), sample))
        horizon = t - self._history
        if hist[0][1][0] < horizon:
            while hist and hist[0][1][0] < horizon:
                hist.popleft()
            # a rewind restores at the earliest the first kept snapshot: fixes at or before
            # it can no longer be re-applied
            oldest = hist[0][0][0] if hist else t
            seen = self._seen
            while seen and seen[0][0].t <= oldest:
                seen.popleft()
        self._process(sample)
        self.stats["imu_accepted"] += 1
        return True

    def push_gnss(self, fix: GnssFix) -> UpdateResult:
        """Take one GNSS fix; applied now, held until the IMU reaches it, or refused."""
        reason = _validate_fix(fix)
        if reason:
            return self._reject_gnss(reason)
        if fix.t > self._t:
            if fix.t > self._t + self._history:
                return self._reject_gnss("ahead of the IMU by more than the history")
            times = [f.t for f in self._pending]
            if fix.t in times:
                return self._reject_gnss("duplicate stamp")
            self._pending.insert(bisect.bisect(times, fix.t), fix)
            return UpdateResult("pending")
        if any(f.t == fix.t for f, _ in self._seen):
            return self._reject_gnss("duplicate stamp")
        if fix.t == self._t:
            # at the current state's own stamp: what the in-order path would do next
            return self._apply_recorded(fix)
        # late: rewind to the interval (t_prev, t_k] that contains the fix
        hist = self._hist
        j = None
        for i in range(len(hist) - 1, -1, -1):
            if hist[i][0][0] < fix.t:
                j = i
                break
        if j is None:
            return self._reject_gnss("older than the kept IMU history")
        self.stats["gnss_late"] += 1
        replay = list(hist)[j:]
        for _ in range(len(hist) - j):
            hist.pop()
        self._restore(replay[0][0])
        t_from = self._t
        # every fix after the restored state is applied again (and those gated before are
        # tried again): undo what they did to the counts first
        redo = [(f, eff) for f, eff in self._seen if f.t > t_from]
        self._seen = deque((f, eff) for f, eff in self._seen if f.t <= t_from)
        for _, eff in reversed(redo):
            self._undo(eff)
        self._pending = sorted([f for f, _ in redo] + [fix] + self._pending, key=lambda f: f.t)
        result = None
        for _, sample in replay:
            hist.append((self._snapshot(), sample))
            out = self._process(sample, watch=fix)
            result = out or result
        return result or UpdateResult("applied")

    # ------------------------------------------------------------------ internals
    def _snapshot(self):
        return (self._t, self._x, self._bg, self._ba, self._bg_gm, self._ba_gm, self._P,
                self._acc, self._last_w, self._rejecting_since)

    def _restore(self, snap):
        (self._t, self._x, self._bg, self._ba, self._bg_gm, self._ba_gm, self._P, self._acc,
         self._last_w, self._rejecting_since) = snap

    def _apply_recorded(self, fix):
        """Apply a fix and remember it, with what it did to the counts, for rewinds."""
        self._effects = []
        try:
            out = self._apply(fix)
        finally:
            effects, self._effects = self._effects, None
        if effects:
            self._seen.append((fix, effects))
        return out

    def _effect(self, key, reason=None):
        st = self.stats
        if reason is None:
            st[key] += 1
        else:
            st[key][reason] = st[key].get(reason, 0) + 1
        if self._effects is not None:
            self._effects.append((key, reason))

    def _undo(self, effects):
        st = self.stats
        for key, reason in effects:
            if reason is None:
                st[key] -= 1
            else:
                st[key][reason] -= 1
                if not st[key][reason]:
                    del st[key][reason]

    def _reject_imu(self, reason):
        rej = self.stats["imu_rejected"]
        rej[reason] = rej.get(reason, 0) + 1
        return reason

    def _reject_gnss(self, reason):
        self._effect("gnss_rejected", reason)
        return UpdateResult("rejected", reason)

    def _process(self, sample, watch=None):
        t, gyro, accel = sample
        result = None
        pending = self._pending
        while pending and pending[0].t <= t:
            fix = pending.pop(0)
            if fix.t > self._t:
                self._advance(fix.t, gyro, accel)
            out = self._apply_recorded(fix)
            if fix is watch:
                result = out
        if t > self._t:
            self._advance(t, gyro, accel)
        return result

    def _advance(self, t_to, gyro, accel):
        dt = t_to - self._t
        if self._bg_gm != (0.0, 0.0, 0.0) or self._ba_gm != (0.0, 0.0, 0.0):
            self._decay_gm(dt)
        bg, ba = self._bg, self._ba
        w0, w1, w2 = gyro[0] - bg[0], gyro[1] - bg[1], gyro[2] - bg[2]
        f0, f1, f2 = accel[0] - ba[0], accel[1] - ba[1], accel[2] - ba[2]
        if self._scaled:
            s = self._sg_list
            w0, w1, w2 = (s[0][0] * w0 + s[0][1] * w1 + s[0][2] * w2,
                          s[1][0] * w0 + s[1][1] * w1 + s[1][2] * w2,
                          s[2][0] * w0 + s[2][1] * w1 + s[2][2] * w2)
            s = self._sa_list
            f0, f1, f2 = (s[0][0] * f0 + s[0][1] * f1 + s[0][2] * f2,
                          s[1][0] * f0 + s[1][1] * f1 + s[1][2] * f2,
                          s[2][0] * f0 + s[2][1] * f1 + s[2][2] * f2)
        w = (w0, w1, w2)
        self._x, _ = mech_step(self._x, w, (f0, f1, f2), dt)
        self._t = t_to
        self._last_w = w
        T, sw0, sw1, sw2, sf0, sf1, sf2, n = self._acc
        n += 1
        self._acc = (T + dt, sw0 + w0 * dt, sw1 + w1 * dt, sw2 + w2 * dt,
                     sf0 + f0 * dt, sf1 + f1 * dt, sf2 + f2 * dt, n)
        if n >= self._cov_steps:
            self._propagate_cov()

    def _decay_gm(self, dt):
        """Gauss-Markov parts of the bias estimates: b <- b exp(-dt / tau)."""
        if dt != self._decay_dt:
            self._decay_dt = dt
            self._decay = tuple(math.exp(-dt / tau) for tau in
                                (*self._gyro_tau.tolist(), *self._accel_tau.tolist()))
        e = self._decay
        g, a = self._bg_gm, self._ba_gm
        ng = (g[0] * e[0], g[1] * e[1], g[2] * e[2])
        na = (a[0] * e[3], a[1] * e[4], a[2] * e[5])
        bg, ba = self._bg, self._ba
        self._bg = (bg[0] + ng[0] - g[0], bg[1] + ng[1] - g[1], bg[2] + ng[2] - g[2])
        self._ba = (ba[0] + na[0] - a[0], ba[1] + na[1] - a[1], ba[2] + na[2] - a[2])
        self._bg_gm, self._ba_gm = ng, na

    def _propagate_cov(self):
        T, sw0, sw1, sw2, sf0, sf1, sf2, _ = self._acc
        if T <= 0.0:
            return
        x = self._x
        mat_nb = dcm_from_quat(np.array(x[0:4])).T
        F, G = ekf.error_dynamics(mat_nb, x[4:7], x[7:10],
                                  np.array([sw0, sw1, sw2]) / T, np.array([sf0, sf1, sf2]) / T,
                                  self._gyro_tau, self._accel_tau, self._sg_inv, self._sa_inv)
        n = 1 if T <= MAX_COV_STEP else int(math.ceil(T / MAX_COV_STEP))
        phi, qd = ekf.discretize(F, G, self._q_psd, T / n)
        P = self._P
        for _ in range(n):
            P = ekf.predict(P, phi, qd)
        self._P = P
        self._acc = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)

    def _apply(self, fix: GnssFix) -> UpdateResult:
        self._propagate_cov()
        x = self._x
        llh = np.array(x[4:7])
        vel = np.array(x[7:10])
        quat = np.array(x[0:4])
        mat_nb = dcm_from_quat(quat).T
        la = self.config.lever_arm_b
        z, H, R = measurements.gnss_position(fix.llh, llh, mat_nb, la, fix.cov_pos_ned)
        parts = [("pos", z, H, R)]
        if fix.vel_n is not None:
            w_in = earth.rate_ie_n(llh[0]) + earth.rate_en_n(llh[0], llh[2], vel)
            w_in_b = mat_nb.T @ w_in
            omega_nb = np.array(self._last_w) - w_in_b
            z, H, R = measurements.gnss_velocity(fix.vel_n, vel, mat_nb, omega_nb, la,
                                                 fix.cov_vel_ned, self._sg_inv, w_in_b)
            parts.append(("vel", z, H, R))
        # one innovation covariance for all rows; each part's NIS from its diagonal block
        P = self._P
        H_all = np.vstack([p[2] for p in parts])
        R_all = _block_diag([p[3] for p in parts])
        PHt = P @ H_all.T
        S_all = H_all @ PHt + R_all
        nis = {}
        for i, (name, z, _, _) in enumerate(parts):
            blk = slice(3 * i, 3 * i + 3)
            nis[name] = float(z @ np.linalg.solve(S_all[blk, blk], z))
        kept = parts
        forced = False
        if self._gate is not None:
            kept = [p for p in parts if nis[p[0]] <= self._gate]
            if len(kept) < len(parts):
                if self._rejecting_since is None:
                    self._rejecting_since = fix.t
                if fix.t - self._rejecting_since >= self.config.gate_reset_time:
                    # the receiver has disagreed for too long: trust it again. The gated
                    # blocks of P are inflated by the innovation so that this fix can
                    # actually move the state instead of being gated again.
                    P = P.copy()
                    for name, z, _, _ in parts:
                        if nis[name] > self._gate:
                            blk = POS if name == "pos" else VEL
                            P[blk, blk] += np.diag(z * z)
                    kept, forced = parts, True
                    self._effect("gnss_forced")
                    PHt = S_all = None
            if len(kept) == len(parts):
                self._rejecting_since = None
        result = UpdateResult("applied", nis_pos=nis.get("pos", float("nan")),
                              nis_vel=nis.get("vel", float("nan")))
        if not kept:
            result.status, result.reason = "rejected", "innovation gate"
            self._reject_gnss("innovation gate")
            return result
        if len(kept) < len(parts):
            dropped = [p[0] for p in parts if p not in kept]
            result.reason = "gated: " + ",".join(dropped)
            self._reject_gnss("innovation gate (" + ",".join(dropped) + ")")
            PHt = S_all = None
        elif forced:
            result.reason = "forced after gate rejections"
        z = np.concatenate([p[1] for p in kept])
        if PHt is None:
            H_all = np.vstack([p[2] for p in kept])
            R_all = _block_diag([p[3] for p in kept])
        dx, P_new, _, _ = ekf.correct(P, z, H_all, R_all, PHt, S_all)
        if not (np.all(np.isfinite(dx)) and np.all(np.isfinite(P_new))):
            result.status, result.reason = "rejected", "non-finite correction"
            self._reject_gnss("non-finite correction")
            return result
        self._P = P_new
        self._inject(dx)
        self._effect("gnss_applied")
        st = self.stats
        st["last_update_t"] = fix.t
        st["last_nis_pos"] = result.nis_pos
        st["last_nis_vel"] = result.nis_vel
        return result

    def _inject(self, dx):
        """Closed loop: correct the nominal state with the estimated errors (error resets)."""
        x = self._x
        p1, p2, p3 = (float(v) for v in dx[ATT])
        p4 = math.sqrt(max(1.0 - (p1 * p1 + p2 * p2 + p3 * p3), 0.0))
        q1, q2, q3, q4 = x[0:4]
        # q = dqbar (x) q, the product of attitude.quat_mult written out for one pair
        q = (p4 * q1 + q4 * p1 - (p2 * q3 - p3 * q2), p4 * q2 + q4 * p2 - (p3 * q1 - p1 * q3),
             p4 * q3 + q4 * p3 - (p1 * q2 - p2 * q1), p4 * q4 - (p1 * q1 + p2 * q2 + p3 * q3))
        nq = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        q = [v / nq for v in q]
        lat, lon, h = x[4:7]
        m, n = earth.radii(lat)
        dr = dx[POS]
        lat1 = lat + dr[0] / (m + h)
        lon1 = lon + dr[1] / ((n + h) * math.cos(lat))
        h1 = h - dr[2]
        v = np.array(x[7:10]) + dx[VEL]
        self._x = (float(q[0]), float(q[1]), float(q[2]), float(q[3]),
                   float(lat1), float(lon1), float(h1), float(v[0]), float(v[1]), float(v[2]))
        dbg = dx[BG_RW] + dx[BG_GM]
        dba = dx[BA_RW] + dx[BA_GM]
        self._bg = tuple(float(self._bg[i] + dbg[i]) for i in range(3))
        self._ba = tuple(float(self._ba[i] + dba[i]) for i in range(3))
        self._bg_gm = tuple(float(self._bg_gm[i] + dx[BG_GM][i]) for i in range(3))
        self._ba_gm = tuple(float(self._ba_gm[i] + dx[BA_GM][i]) for i in range(3))


def _block_diag(mats):
    n = sum(m.shape[0] for m in mats)
    out = np.zeros((n, n))
    i = 0
    for m in mats:
        k = m.shape[0]
        out[i:i + k, i:i + k] = m
        i += k
    return out


def _validate_fix(fix: GnssFix):
    if not math.isfinite(fix.t):
        return "non-finite stamp"
    llh = np.asarray(fix.llh, dtype=float)
    if llh.shape != (3,) or not np.all(np.isfinite(llh)):
        return "non-finite position"
    if abs(llh[0]) > math.pi / 2 or abs(llh[1]) > math.pi:
        return "latitude or longitude out of range"
    if abs(llh[2]) > MAX_HEIGHT:
        return "height out of range"
    if not _is_pd(fix.cov_pos_ned):
        return "position covariance not positive definite"
    if fix.vel_n is not None:
        v = np.asarray(fix.vel_n, dtype=float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            return "non-finite velocity"
        if not _is_pd(fix.cov_vel_ned):
            return "velocity covariance not positive definite"
    return ""


def _is_pd(c):
    if c is None:
        return False
    c = np.asarray(c, dtype=float)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        return False
    try:
        np.linalg.cholesky(0.5 * (c + c.T))
    except np.linalg.LinAlgError:
        return False
    return True


def nav_from_reference(lat, lon, h, vel_n, euler, gyro_bias, accel_bias):
    """Convenience constructor of a :class:`NavState` from plain values."""
    return NavState(quat_from_euler(np.asarray(euler, dtype=float)),
                    np.array([lat, lon, h], dtype=float), np.asarray(vel_n, dtype=float),
                    np.asarray(gyro_bias, dtype=float), np.asarray(accel_bias, dtype=float))
