"""The paper's closed-loop 21-state error-state EKF as an :class:`~.estimator.Estimator`.

It owns

* the nominal navigation state, integrated by :func:`mechanization.step` at the IMU rate
  from the raw samples compensated with the total bias estimates and the calibrated scale
  factors;
* the total bias estimates (the calibrated static biases as prior mean, plus the closed-loop
  corrections; their Gauss-Markov parts decay with their correlation times);
* the 21 x 21 error covariance, propagated every ``cov_interval`` seconds (at the IMU
  sample that brings the time since the last propagation within half an interval of it: 10
  samples at 200 Hz for 0.05 s, 5 at 100 Hz, whatever the rate) with the mean rate and
  specific force of those intervals, and always up to the exact time of an update
  (``test/test_filter.py`` shows that propagating every step gives the same solution to well
  below the noise); intervals longer than MAX_COV_STEP are propagated in sub-steps;
* the innovation gate: each kind of measurement is gated by the chi-square quantile of its
  own degrees of freedom. A refused measurement of a kind that has had no applied update
  for ``gate_reset_time`` s (each kind on its own clock: another kind applied meanwhile does
  not count) has the kind's states' covariance inflated by the innovation (``P_ii +=
  z_i^2``; for a position also its rate, the velocity, by ``(z_i / tau)^2`` over the time
  ``tau`` without an update) and is applied with that covariance: the filter re-anchors on the sensor instead
  of drifting away from it for good. So a jump of a sensor that was being applied is refused
  for ``gate_reset_time`` s, while the first fixes after an outage that outlasted it (the
  INS has drifted, its covariance may not show how far) re-anchor at once. A recovery so
  begun lasts ``gate_reset_time`` s, during which each refused measurement of the kind is
  forced in the same way: a single re-anchoring fix leaves the velocity and attitude errors
  of a long drift, and the next fixes would be refused for another ``gate_reset_time``. The outcome says ``forced`` (counted per kind).

The corrections are injected into the nominal state after every update (error reset), as
the paper's closed loop does.
"""
import math
from dataclasses import dataclass

import numpy as np

from . import earth, ekf
from .attitude import dcm_from_quat
from .estimator import KindOutcome, NavState, StepRecord
from .imu_model import ImuErrorModel
from .measurements import Linearization
from .mechanization import step as mech_step
from .state import ATT, BA_GM, BA_RW, BG_GM, BG_RW, N_STATES, POS, VEL

#: longest covariance step (s); longer IMU intervals (gaps) are propagated in sub-steps
MAX_COV_STEP = 0.1
#: a kind that does not re-anchor (``Measurement.reanchor``, a ZUPT) is forced in only by a
#: run of refusals ``gate_reset_time`` long, once (the refusals after it start a new run);
#: a pause longer than this (s) between two refusals starts a new run (a new standstill)
STREAK_GAP = 1.0
#: IMU intervals whose Gauss-Markov decay factors are kept (a steady rate has a few, the
#: stamps' rounding: at 200 Hz on GPS time of week, 0.005 s give or take 3e-11 s)
_DECAY_CACHE = 8
#: the correction of a record without an update (shared, read-only: records add to it)
_NO_CORRECTION = np.zeros(N_STATES)
_NO_CORRECTION.flags.writeable = False


@dataclass(frozen=True)
class EkfConfig:
    """The EKF's settings besides the data.

    Attributes
    ----------
    imu : ImuErrorModel
        Noise densities, Gauss-Markov correlation times and calibrated scale factors. The
        biases of the model are *not* used: the prior bias means come with the initial state.
    cov_interval : seconds between covariance propagations (0: at every IMU sample).
    gate_probability : chi-square gate probability of each kind's innovation; None: no gate.
    gate_reset_time : after this many seconds of consecutive gate rejections the gated
        kinds are applied anyway (re-anchoring after a long outage instead of diverging).
    jump_time : a kind refused because its innovation *stepped* (between two measurements
        of the kind, by more than the state's uncertainty allows: the GNSS jumped, the INS
        cannot have drifted that far in that time) is refused until one fits the gate again,
        for at most this many seconds from the step; then it is re-anchored as above.
        ``jump_min`` (m): a smaller step is not a jump.
    gap_time, gap_accel_std, gap_rate_std : an IMU interval longer than ``gap_time`` (s) is
        a gap: the motion in it was not measured, so the covariance grows by it (velocity
        ``(a dt)^2``, position ``(a dt^2 / 2)^2``, attitude half-angle ``(w dt / 2)^2``),
        beyond the sensor noise (:meth:`ErrorStateEkf._widen`).
    pos_rw : (3,) random walk of the receiver's position error, N, E, D (m/sqrt(s)): white
        noise of PSD ``pos_rw^2`` on the position states (``ekf.discretize``'s ``q_pos``).
    """

    imu: ImuErrorModel
    cov_interval: float = 0.05
    gate_probability: float | None = 0.9999
    gate_reset_time: float = 5.0
    jump_time: float = 10.0
    jump_min: float = 1.0
    gap_time: float = 0.1
    gap_accel_std: float = 2.0
    gap_rate_std: float = 0.2
    pos_rw: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if not (self.cov_interval >= 0.0 and math.isfinite(self.cov_interval)):
            raise ValueError("cov_interval must be a finite number of seconds >= 0")
        if self.gate_probability is not None and not 0.0 < self.gate_probability < 1.0:
            raise ValueError("gate_probability must lie in (0, 1) or be None")
        if not self.gate_reset_time > 0.0:
            raise ValueError("gate_reset_time must be positive (s)")
        if not self.jump_time > 0.0:
            raise ValueError("jump_time must be positive (s)")
        if len(self.pos_rw) != 3 or not all(math.isfinite(v) and v >= 0.0
                                            for v in self.pos_rw):
            raise ValueError("pos_rw must be three finite numbers >= 0 (m/sqrt(s))")


class _Gate:
    """Chi-square thresholds by degrees of freedom, for one probability."""

    def __init__(self, probability):
        self.probability = probability
        self._by_dof = {}

    def threshold(self, dof):
        if self.probability is None:
            return math.inf
        if dof not in self._by_dof:
            from scipy.stats import chi2
            self._by_dof[dof] = float(chi2.ppf(self.probability, dof))
        return self._by_dof[dof]


class ErrorStateEkf:
    """Closed-loop INS/GNSS error-state EKF (module docstring).

    Parameters
    ----------
    config : EkfConfig
    t0 : float, time of the initial state (s).
    nav0 : NavState, the initial navigation state and prior bias means.
    P0 : (21, 21) initial error covariance, positive definite.
    record : keep a :class:`~.estimator.StepRecord` of every covariance step (for a smoother,
        :mod:`~.smoother`): the first is the initial state (``phi = I``, ``qd = 0``), so that
        updates at ``t0`` are kept too; a gate recovery's inflation of the covariance is
        recorded as process noise of the step that ends at the update (``qd`` and
        ``p_prior``), the model the correction was computed with. A rewind truncates it.
    """

    def __init__(self, config: EkfConfig, t0, nav0: NavState, P0, record=False):
        self.config = config
        imu = config.imu
        self._q_psd = np.asarray(imu.noise_psd(), dtype=float)
        q_pos = np.square(np.asarray(config.pos_rw, dtype=float))
        self._q_pos = q_pos if q_pos.any() else None
        self._gyro_tau = np.asarray(imu.gyro_gm_tau, dtype=float)
        self._accel_tau = np.asarray(imu.accel_gm_tau, dtype=float)
        self._sg_inv = np.linalg.inv(np.eye(3) + np.asarray(imu.gyro_scale, dtype=float))
        self._sa_inv = np.linalg.inv(np.eye(3) + np.asarray(imu.accel_scale, dtype=float))
        self._scaled = not (np.allclose(imu.gyro_scale, 0.0) and np.allclose(imu.accel_scale, 0.0))
        self._sg_list = self._sg_inv.tolist()
        self._sa_list = self._sa_inv.tolist()
        self._dynamics = ekf.ErrorDynamics(self._gyro_tau, self._accel_tau, self._sg_inv,
                                           self._sa_inv)
        self._gate = _Gate(config.gate_probability)
        self._cov_interval = float(config.cov_interval)
        P0 = np.array(P0, dtype=float)
        if P0.shape != (N_STATES, N_STATES) or not np.all(np.isfinite(P0)):
            raise ValueError("P0 must be a finite 21 x 21 matrix")
        try:
            np.linalg.cholesky(0.5 * (P0 + P0.T))
        except np.linalg.LinAlgError:
            raise ValueError("P0 is not positive definite: every state needs a positive "
                             "initial variance (check the *_std and imu.* figures)") from None
        self.t = float(t0)
        self._t0 = self.t
        self._x = tuple(float(v) for v in np.concatenate([nav0.quat, nav0.llh, nav0.vel_n]))
        self._bg = tuple(float(v) for v in nav0.gyro_bias)
        self._ba = tuple(float(v) for v in nav0.accel_bias)
        # the Gauss-Markov parts of the bias estimates (included in _bg, _ba)
        self._bg_gm = (0.0, 0.0, 0.0)
        self._ba_gm = (0.0, 0.0, 0.0)
        self._gm_taus = (*self._gyro_tau.tolist(), *self._accel_tau.tolist())
        self._decay = {}                    # IMU interval -> the six exp(-dt / tau)
        self._P = 0.5 * (P0 + P0.T)
        # since the last covariance propagation: time, sum of rate * dt, of force * dt, steps
        self._acc = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)
        self._rate = (0.0, 0.0, 0.0)
        # the gate's memory of each kind; snapshots share these dicts, so an update copies
        # them before it changes them (:meth:`_own_gate_memory`)
        self._last_applied = {}             # kind -> stamp of its last applied update
        self._forced = {}                   # kind -> stamp of the force that began a recovery
        self._residual = {}                 # kind -> its last residual (post-fit if applied)
        self._jumped = {}                   # kind -> stamp of the step that began a GNSS jump
        self._refused = {}                  # kind -> (first, last) stamp of its run of refusals
        self.record = None
        if record:
            self.record = [StepRecord(self.t, np.eye(N_STATES), np.zeros((N_STATES, N_STATES)),
                                      self._P, self._P, self.nav, _NO_CORRECTION)]

    # ------------------------------------------------------------------ state access
    @property
    def nav(self) -> NavState:
        x = self._x
        return NavState(np.array(x[0:4]), np.array(x[4:7]), np.array(x[7:10]),
                        np.array(self._bg), np.array(self._ba))

    @property
    def covariance(self):
        return self._P

    @property
    def rate(self):
        return self._rate

    @property
    def vel_n(self):
        """The current NED velocity (m/s), three floats: ``nav.vel_n`` without building the
        whole NavState (the land-vehicle aids read it at every aid epoch)."""
        return self._x[7:10]

    def snapshot(self):
        # taken at every IMU sample (the sequencer's history): references only. The state
        # is immutable tuples, and the covariance and the gate's dicts are replaced, never
        # changed in place (an update copies the dicts first, :meth:`_own_gate_memory`)
        n_rec = None if self.record is None else len(self.record)
        return (self.t, self._x, self._bg, self._ba, self._bg_gm, self._ba_gm, self._P,
                self._acc, self._rate,
                (self._last_applied, self._forced, self._residual, self._jumped,
                 self._refused), n_rec)

    def restore(self, snap):
        (self.t, self._x, self._bg, self._ba, self._bg_gm, self._ba_gm, self._P, self._acc,
         self._rate, (self._last_applied, self._forced, self._residual, self._jumped,
                      self._refused), n_rec) = snap
        if n_rec is not None:
            del self.record[n_rec:]

    def _own_gate_memory(self):
        """Copies of the gate's dicts, which snapshots may share, before an update changes
        them."""
        self._last_applied = dict(self._last_applied)
        self._forced = dict(self._forced)
        self._residual = dict(self._residual)
        self._jumped = dict(self._jumped)
        self._refused = dict(self._refused)

    # ------------------------------------------------------------------ prediction
    def predict(self, t_to, gyro, accel):
        dt = t_to - self.t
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
        self.t = t_to
        self._rate = w
        T, sw0, sw1, sw2, sf0, sf1, sf2, n = self._acc
        n += 1
        self._acc = (T + dt, sw0 + w0 * dt, sw1 + w1 * dt, sw2 + w2 * dt,
                     sf0 + f0 * dt, sf1 + f1 * dt, sf2 + f2 * dt, n)
        if T + dt >= self._cov_interval - 0.5 * dt:
            self._propagate_cov()
        if dt > self.config.gap_time:
            self._widen(dt)

    def _widen(self, dt):
        """The covariance after an IMU gap of ``dt`` s (EkfConfig): the unmeasured motion
        as process noise of the step that ends here (recorded as such)."""
        self._propagate_cov()
        a, w = self.config.gap_accel_std, self.config.gap_rate_std
        q = np.zeros(N_STATES)
        q[ATT] = (0.5 * w * dt) ** 2
        q[VEL] = (a * dt) ** 2
        q[POS] = (0.5 * a * dt * dt) ** 2
        extra = np.diag(q)
        self._P = self._P + extra
        if self.record is not None and self.record[-1].t == self.t:
            last = self.record[-1]
            last.qd = last.qd + extra
            last.p_prior = last.p_prior + extra
            last.p_post = self._P

    def _decay_gm(self, dt):
        """Gauss-Markov parts of the bias estimates: b <- b exp(-dt / tau)."""
        e = self._decay.get(dt)
        if e is None:
            if len(self._decay) >= _DECAY_CACHE:
                self._decay.clear()
            e = self._decay[dt] = tuple(math.exp(-dt / tau) for tau in self._gm_taus)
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
        F, G = self._dynamics.matrices(dcm_from_quat(x[0:4]).T, x[4:7], x[7:10],
                                       (sw0 / T, sw1 / T, sw2 / T), (sf0 / T, sf1 / T, sf2 / T))
        n = 1 if T <= MAX_COV_STEP else int(math.ceil(T / MAX_COV_STEP))
        phi, qd = ekf.discretize(F, G, self._q_psd, T / n, self._q_pos)
        P = self._P
        for _ in range(n):
            P = ekf.predict(P, phi, qd)
        if self.record is not None:
            self.record.append(self._step_record(phi, qd, n, P))
        self._P = P
        self._acc = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)

    def _step_record(self, phi, qd, n, p_prior):
        phi_all, qd_all = phi, qd
        for _ in range(n - 1):
            phi_all = phi @ phi_all
            qd_all = phi @ qd_all @ phi.T + qd
        return StepRecord(self.t, phi_all, qd_all, p_prior, p_prior, self.nav, _NO_CORRECTION)

    def _record_update(self, p_used, p_new, dx, H, R, grown):
        """The update at :attr:`t` into the last record, which is at :attr:`t` (the update
        propagated the covariance to it first; record 0 is the initial state). A covariance
        inflated by a gate recovery (``p_used`` is not the posterior so far) is process noise
        of that step; ``grown`` says by how much for each kind forced in."""
        last = self.record[-1]
        extra = None if p_used is last.p_post else p_used - last.p_post
        if extra is not None and np.any(extra):
            last.qd = last.qd + extra
            last.p_prior = last.p_prior + extra
        last.p_post, last.nav, last.dx = p_new, self.nav, last.dx + dx
        last.updates.append((H, R))
        last.recoveries.extend(grown)

    # ------------------------------------------------------------------ update
    def linearization(self) -> Linearization:
        x = self._x
        return Linearization(dcm_from_quat(x[0:4]).T, np.array(x[4:7]),
                             np.array(x[7:10]), np.array(self._rate), self._sg_inv,
                             np.array(self._bg))

    def update(self, measurements):
        """Apply measurements stamped at :attr:`t` in one stacked correction (module doc)."""
        self._propagate_cov()
        self._own_gate_memory()
        ms = sorted(measurements, key=lambda m: m.order)
        lin = self.linearization()
        parts = [(m, *m.matrices(lin)) for m in ms]
        P = self._P
        H_all = np.concatenate([p[2] for p in parts])
        R_all = _block_diag([p[3] for p in parts])
        PHt = P @ H_all.T
        S_all = H_all @ PHt + R_all
        nis, blocks, row = [], [], 0
        for m, z, _, _ in parts:
            blk = slice(row, row + m.dof)
            blocks.append(S_all[blk, blk])
            nis.append(ekf.nis(blocks[-1], z))
            row += m.dof
        gated = [nis[i] > self._gate.threshold(m.dof) for i, m in enumerate(ms)]
        outcomes = [KindOutcome(m.kind, "gated" if g else "applied", nis[i])
                    for i, (m, g) in enumerate(zip(ms, gated))]
        if self.record is not None:
            last = self.record[-1]
            last.seen = last.seen + tuple(m.kind for m in ms)
        grown = ()
        if any(gated):
            self._classify_jumps(parts, gated, blocks)
            P, gated, grown = self._gate_recovery(P, parts, gated, outcomes)
            PHt = S_all = None
        applied = self._last_applied
        for (m, z, _, R), g in zip(parts, gated):
            if not g:
                applied[m.kind] = self.t
                self._jumped.pop(m.kind, None)
            elif m.recover:
                self._residual[m.kind] = (z, R, m)
        kept = [p for p, g in zip(parts, gated) if not g]
        if not kept:
            return outcomes
        if PHt is None:             # some were gated: the gain of what is kept (or forced)
            H_all = np.concatenate([p[2] for p in kept])
            R_all = _block_diag([p[3] for p in kept])
        z = np.concatenate([p[1] for p in kept])
        dx, P_new, _, _ = ekf.correct(P, z, H_all, R_all, PHt, S_all)
        if not (np.isfinite(dx).all() and np.isfinite(P_new).all()):
            for o, g in zip(outcomes, gated):
                if not g:
                    o.status, o.reason = "rejected", "non-finite correction"
            return outcomes
        self._P = P_new
        self._inject(dx)
        for m, z, H, R in kept:
            if m.recover:
                self._residual[m.kind] = (z - H @ dx, R, m)
        if self.record is not None:
            self._record_update(P, P_new, dx, H_all, R_all, grown)
        return outcomes

    def _classify_jumps(self, parts, gated, blocks):
        """Whether a refused GNSS position is a jump of the receiver (held off) rather than
        a drift of the INS (re-anchored).

        With the kind's ``rate_witness`` (a GNSS velocity, of this stamp or within 1 s; by
        kind, so the sigma-point filter's views of the measurements find it too): the
        receiver against itself,
        no INS involved -- the fix moved from the previous fix by more than the velocity
        times the interval allows (both fixes' and the velocity's covariances). Without
        one: the innovation stepped from the previous residual by more than the state's
        uncertainty allows. Either way not when the GNSS velocity is refused at the same
        stamp too: position and velocity both off say the INS moved (bad IMU samples). A
        step under ``jump_min`` is never a jump (a noise figure stated too small), nor is
        the first refusal after ``gate_reset_time`` without an applied update of the kind
        (after an outage the INS has drifted: the recovery re-anchors it)."""
        if sum(1 for (m, *_), g in zip(parts, gated) if g and m.recover) > 1:
            for m, *_ in parts:
                self._jumped.pop(m.kind, None)      # it was the INS after all
            return
        threshold = self._gate.threshold
        reset = self.config.gate_reset_time
        for (m, z, _, R), g, S in zip(parts, gated, blocks):
            if not (g and m.can_jump) or m.kind in self._jumped or m.kind not in self._residual:
                continue
            if self.t - self._last_applied.get(m.kind, self._t0) >= reset:
                continue        # back after an outage: the INS drifted, re-anchor on it
            z_prev, R_prev, m_prev = self._residual[m.kind]
            dt = m.t - m_prev.t
            witness = m.rate_witness
            vel = next((p for p, *_ in parts if p.kind == witness), None)
            if vel is None and witness in self._residual:
                vel = self._residual[witness][2]
            if vel is not None and abs(vel.t - m.t) <= 1.0 and 0.0 < dt <= 2.0:
                step = earth.llh_delta_to_ned(m.llh, m_prev.llh) - vel.vel_n * dt
                cov = m.cov_ned + m_prev.cov_ned + vel.cov_ned * dt * dt
            else:
                step, cov = z - z_prev, S + R_prev
            if float(step @ step) > self.config.jump_min ** 2 and \
                    float(step @ np.linalg.solve(cov, step)) > threshold(m.dof):
                self._jumped[m.kind] = self.t

    def _gate_recovery(self, P, parts, gated, outcomes):
        """Gated kinds: a kind that has gone ``gate_reset_time`` s without an applied update
        (refused that long, or back after an outage; for a kind that does not ``reanchor``,
        only refused that long in a run with no pause above STREAK_GAP) has its states'
        covariance inflated by its innovation and is applied ('forced'), and so (except for
        a kind that does not ``reanchor``: once per run) is each refused one of that kind for
        ``gate_reset_time`` s after (the recovery). Returns the covariance to use, the
        flags of what stays gated and the ``(kind, e, states, rate_states)`` of each kind
        forced in (``e`` the (21,) diagonal added to the covariance, the slices the kind's).

        A kind in a GNSS jump (:meth:`_classify_jumps`) is refused, reason 'jump', for
        ``jump_time`` s from its step instead: the state is not moved onto the jumped fixes,
        and the good ones after it still fit."""
        t = self.t
        applied = self._last_applied
        still = list(gated)
        inflated = None
        grown = []
        for i, ((m, z, _, _), g, o) in enumerate(zip(parts, gated, outcomes)):
            if not g or not m.recover:
                continue
            since = applied.setdefault(m.kind, self._t0)
            reset = self.config.gate_reset_time
            if not m.reanchor:
                # only a run of refusals this long forces it in, never the first one of a run
                first, last = self._refused.get(m.kind, (t, t))
                if t - last > STREAK_GAP or first <= since:
                    first = t
                self._refused[m.kind] = (first, t)
                since = max(since, first)
            # (a kind that does not re-anchor is forced once per run: no recovery window)
            recovering = m.reanchor and t - self._forced.get(m.kind, -math.inf) < reset
            jumped = self._jumped.get(m.kind)
            held_off = False
            if jumped is not None and not recovering:
                if t - jumped < self.config.jump_time:
                    o.reason = "jump"
                    continue
                del self._jumped[m.kind]
                held_off = True                 # refused long enough: re-anchor now
            if t - since < reset and not (recovering or held_off):
                continue
            if not recovering:
                self._forced[m.kind] = t
            if inflated is None:
                inflated = P.copy()
            e = np.zeros(N_STATES)
            if m.states is not None:
                e[m.states] += z * z
            if m.rate_states is not None:
                # the error grew over the time without an update: its rate is unknown too
                tau = max(t - since, 1e-3)
                e[m.rate_states] += (z / tau) ** 2
            inflated[np.diag_indices(N_STATES)] += e
            grown.append((m.kind, e, m.states, m.rate_states))
            o.status = "forced"
            still[i] = False
        return (P if inflated is None else inflated), still, grown

    def _inject(self, dx):
        """Closed loop: correct the nominal state with the estimated errors (error reset)."""
        x = self._x
        dx = np.asarray(dx, dtype=float).tolist()       # (the state is Python floats)
        p1, p2, p3 = dx[ATT]
        p4 = math.sqrt(max(1.0 - (p1 * p1 + p2 * p2 + p3 * p3), 0.0))
        q1, q2, q3, q4 = x[0:4]
        # q = dqbar (x) q, the product of attitude.quat_mult written out for one pair
        q = (p4 * q1 + q4 * p1 - (p2 * q3 - p3 * q2), p4 * q2 + q4 * p2 - (p3 * q1 - p1 * q3),
             p4 * q3 + q4 * p3 - (p1 * q2 - p2 * q1), p4 * q4 - (p1 * q1 + p2 * q2 + p3 * q3))
        nq = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        q = [v / nq for v in q]
        lat, lon, h = x[4:7]
        m, n = earth.radii(lat)
        dr_n, dr_e, dr_d = dx[POS]
        lat1 = lat + dr_n / (m + h)
        lon1 = lon + dr_e / ((n + h) * math.cos(lat))
        h1 = h - dr_d
        v = [a + b for a, b in zip(x[7:10], dx[VEL])]
        self._x = (q[0], q[1], q[2], q[3], float(lat1), float(lon1), float(h1), v[0], v[1], v[2])
        self._bg = tuple(b + (rw + gm) for b, rw, gm in zip(self._bg, dx[BG_RW], dx[BG_GM]))
        self._ba = tuple(b + (rw + gm) for b, rw, gm in zip(self._ba, dx[BA_RW], dx[BA_GM]))
        self._bg_gm = tuple(b + gm for b, gm in zip(self._bg_gm, dx[BG_GM]))
        self._ba_gm = tuple(b + gm for b, gm in zip(self._ba_gm, dx[BA_GM]))


def _block_diag(mats):
    n = sum(m.shape[0] for m in mats)
    out = np.zeros((n, n))
    i = 0
    for m in mats:
        k = m.shape[0]
        out[i:i + k, i:i + k] = m
        i += k
    return out
