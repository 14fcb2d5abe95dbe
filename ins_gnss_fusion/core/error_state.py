"""The closed-loop error-state filter with pluggable propagation and linearization.

Its covariance propagation and measurement linearization are parts: the paper's EKF and the
sigma-point filter are this one filter with other parts (:mod:`~.error_state_ekf`, :mod:`~.ukf`).
Each measurement's ``(z, H, R)`` comes from the :class:`Linearization` part: its Jacobian at
the nominal state (EKF), or a statistical linearization over sigma points (UKF).

:class:`ErrorStateFilter` owns

* the nominal navigation state, integrated by :func:`~.mechanization.step` at the IMU rate
  from the raw samples compensated with the total bias estimates and the calibrated scale
  factors;
* the total bias estimates (the calibrated static biases as prior mean, plus the closed-loop
  corrections; their Gauss-Markov parts decay with their correlation times);
* the error covariance, propagated every ``cov_interval`` seconds (at the IMU sample that
  brings the time since the last propagation within half an interval of it: 10 samples at
  200 Hz for 0.05 s, 5 at 100 Hz, whatever the rate) with the mean rate and specific force
  of those intervals, and always up to the exact time of an update; how, is the
  :class:`Propagation`'s job;
* the innovation gate of each kind (:mod:`~.gate`);
* the closed loop: the corrections are injected into the nominal state after every update
  (error reset), as the paper's closed loop does.
"""
import math
from typing import NamedTuple, Protocol

import numpy as np

from . import earth, ekf
from .attitude import dcm_from_quat
from .estimator import KindOutcome, NavState, StepRecord
# (ClockStates and WheelScaleState are FilterConfig's parts, re-exported where they were)
from .filter_config import (ClockStates, FilterConfig, WheelScaleState,  # noqa: F401
                            extend_dynamics, extra_noise_psd, with_extra_priors)
from .gate import GateMemory, InnovationGate
from .measurements import Linearization
from .mechanization import step as mech_step
from .state import (ATT, BA_GM, BA_RW, BG_GM, BG_RW, N_ARW, N_STATES, N_VRW, POS, TIME_DRIFT,
                    TIME_OFFSET, VEL, WHEEL_SCALE)

#: longest covariance step (s); longer IMU intervals (gaps) are propagated in sub-steps
MAX_COV_STEP = 0.1
#: IMU intervals whose Gauss-Markov decay factors are kept (a steady rate has a few, by rounding)
_DECAY_CACHE = 8


class FilterModel:
    """What a filter's parts need of its configuration, worked out once.

    The noise PSDs, Gauss-Markov correlation times, scale-factor compensations, error dynamics.
    """

    def __init__(self, config: FilterConfig):
        imu = config.imu
        self.config = config
        self.q_psd = np.asarray(imu.noise_psd(), dtype=float)
        q_pos = np.square(np.asarray(config.pos_rw, dtype=float))
        self.q_pos = q_pos if q_pos.any() else None
        self.gyro_tau = np.asarray(imu.gyro_gm_tau, dtype=float)
        self.accel_tau = np.asarray(imu.accel_gm_tau, dtype=float)
        self.gm_tau = np.concatenate([self.gyro_tau, self.accel_tau])
        self.gyro_scale_inv = np.linalg.inv(np.eye(3) + np.asarray(imu.gyro_scale, dtype=float))
        self.accel_scale_inv = np.linalg.inv(np.eye(3) + np.asarray(imu.accel_scale,
                                                                     dtype=float))
        self.scaled = not (np.allclose(imu.gyro_scale, 0.0)
                           and np.allclose(imu.accel_scale, 0.0))
        self.dynamics = ekf.ErrorDynamics(self.gyro_tau, self.accel_tau, self.gyro_scale_inv,
                                          self.accel_scale_inv)
        self.layout = config.layout
        self.size = self.layout.size
        self._kernel = None               # the compiled propagation (use_kernels)
        if self.size > N_STATES:
            # the optional states, each driven by a random walk of its own
            self.q_psd = np.concatenate([self.q_psd, extra_noise_psd(config)])

    def matrices(self, x, mean_rate, mean_force):
        """``F`` (n x n) and ``G`` (n x noises) at the nominal state ``x``.

        With the mean compensated rate and specific force: the paper's blocks, and the clock's.
        """
        F, G = self.dynamics.matrices(dcm_from_quat(x[0:4]).T, x[4:7], x[7:10], mean_rate,
                                      mean_force)
        if self.size == N_STATES:
            return F, G
        return extend_dynamics(F, G, self.layout)

    def discrete_step(self, x, mean_rate, mean_force, T, jitter=None):
        """``(phi, qd, n)``: the transition and noise of one of ``n`` sub-steps over ``T``.

        The sub-steps are at most MAX_COV_STEP each, with F and G at the nominal state ``x``
        and the interval's mean compensated rate and specific force. ``jitter``: None, or the
        (6,) PSD the stamps' jitter adds to the angle and velocity random walks
        (:meth:`ErrorStateFilter.jitter_psd`).
        """
        F, G = self.matrices(x, mean_rate, mean_force)
        n = 1 if T <= MAX_COV_STEP else int(math.ceil(T / MAX_COV_STEP))
        phi, qd = ekf.discretize(F, G, self._noise_psd(jitter), T / n, self.q_pos)
        return phi, qd, n

    def _noise_psd(self, jitter):
        """The noise PSDs, the stamps' jitter (None, or its (6,) PSD) added."""
        if jitter is None:
            return self.q_psd
        q_psd = self.q_psd.copy()
        q_psd[N_ARW] += jitter[0:3]
        q_psd[N_VRW] += jitter[3:6]
        return q_psd

    def use_kernels(self, kernels):
        """Propagate with the compiled :func:`~.kernels.covariance_step` from now on.

        ``kernels`` is :mod:`~.kernels` (imported by the caller: a node never loads numba).
        """
        F0, G0 = self.dynamics.constant_parts()
        if self.size > N_STATES:
            F0, G0 = extend_dynamics(F0, G0, self.layout)
        self._kernel = (kernels.covariance_step, F0, G0,
                        np.ascontiguousarray(self.accel_scale_inv),
                        np.zeros(3) if self.q_pos is None else self.q_pos)

    @property
    def compiled(self):
        """Whether :meth:`use_kernels` was called."""
        return self._kernel is not None

    def propagate(self, x, mean_rate, mean_force, T, jitter, P):
        """``(P, phi, qd, n)``: ``P`` over ``T`` in :meth:`discrete_step`'s sub-steps.

        ``P`` after the ``n`` sub-steps, each ``phi P phi^T + qd``; compiled once
        :meth:`use_kernels` was called, the same numbers to rounding.
        """
        if self._kernel is None:
            phi, qd, n = self.discrete_step(x, mean_rate, mean_force, T, jitter)
            for _ in range(n):
                P = ekf.predict(P, phi, qd)
            return P, phi, qd, n
        step, F0, G0, sa_inv, q_pos = self._kernel
        return step(F0, G0, sa_inv, self._noise_psd(jitter), q_pos, x, mean_rate, mean_force,
                    T, MAX_COV_STEP, P)

    def process_noise(self, x, mean_rate, mean_force, T, jitter=None):
        """The process noise over ``T``: :meth:`discrete_step`'s sub-steps compounded."""
        phi, qd, n = self.discrete_step(x, mean_rate, mean_force, T, jitter)
        qd_all = qd
        for _ in range(n - 1):
            qd_all = phi @ qd_all @ phi.T + qd
        return qd_all


class IntervalSums(NamedTuple):
    """What the IMU samples since the last covariance propagation add up to.

    Their time, the sums of compensated rate x dt and specific force x dt (body), their number.
    """

    time: float
    rate_x: float
    rate_y: float
    rate_z: float
    force_x: float
    force_y: float
    force_z: float
    steps: int

    def means(self):
        """Mean compensated rate and specific force over the interval (two 3-tuples)."""
        T = self.time
        return ((self.rate_x / T, self.rate_y / T, self.rate_z / T),
                (self.force_x / T, self.force_y / T, self.force_z / T))


NO_INTERVAL = IntervalSums(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)


class NominalState(NamedTuple):
    """The nominal state as the filter keeps it (Python floats, immutable).

    ``x`` = (q1, q2, q3, q4, lat, lon, h, vn, ve, vd), the total gyro and accelerometer bias
    estimates and their Gauss-Markov parts (3-tuples), the clock: ``(offset at t_ref, drift,
    t_ref)`` (the offset at ``t`` is ``offset + drift (t - t_ref)``; zeros without clock states),
    and the odometer's scale factor estimate (its prior mean without the state).
    """

    x: tuple
    gyro_bias: tuple
    accel_bias: tuple
    gyro_gm: tuple
    accel_gm: tuple
    clock: tuple = (0.0, 0.0, 0.0)
    wheel_scale: float = 0.0


class FilterSnapshot(NamedTuple):
    """What :meth:`ErrorStateFilter.restore` needs, time first; unchanging references."""

    t: float
    nominal: NominalState
    P: np.ndarray
    interval: IntervalSums
    rate: tuple
    interval_start: tuple
    gate: GateMemory
    n_record: int | None
    #: the stamps' jitter: the last compensated (rate, force) and the interval's sums of
    #: squared changes (None when ``stamp_jitter`` is 0)
    jitter: tuple | None = None


class Linearized(NamedTuple):
    """A measurement with its ``(z, H, R)`` at the filter's state, from its model.

    ``stated``: the part of ``R`` the measurement states (its covariance), which the
    adaptive noise scales; ``R`` itself unless the model adds to it (the sigma-point
    filter's linearization error).
    """

    m: object
    z: np.ndarray
    H: np.ndarray
    R: np.ndarray
    stated: np.ndarray


class CovarianceStep(NamedTuple):
    """A propagation's result: the prior covariance at the step's end, phi and qd.

    For the record, the transition and noise that took the posterior there (None unless asked).
    """

    P: np.ndarray
    phi: np.ndarray | None
    qd: np.ndarray | None


class Propagation(Protocol):
    """How the error covariance goes over a covariance interval."""

    def propagate(self, filt: "ErrorStateFilter", interval: IntervalSums,
                  transition: bool) -> CovarianceStep:
        """The covariance at ``filt.t`` from ``filt.covariance`` at the interval's start.

        ``filt.interval_start`` is the nominal state there; ``transition``: give phi, qd.
        """


class MeasurementModel(Protocol):
    """How a measurement's ``(z, H, R)`` is formed at the filter's state."""

    def begin(self, filt: "ErrorStateFilter") -> None:
        """An update starts (a linearization may keep what its measurements share)."""

    def matrices(self, filt: "ErrorStateFilter", m, lin: Linearization):
        """``(z, H, R)`` of measurement ``m`` at the nominal state ``lin``.

        Or ``(z, H, R, stated)`` when ``R`` holds more than the measurement's own covariance
        ``stated`` (:class:`Linearized`).
        """

    def end(self, filt: "ErrorStateFilter") -> None:
        """The update is over."""


class ErrorStateFilter:
    """Closed-loop INS/GNSS error-state filter (module docstring).

    Parameters
    ----------
    config : FilterConfig
    t0 : float, time of the initial state (s).
    nav0 : NavState, the initial navigation state and prior bias means.
    P0 : (21, 21) initial error covariance of the paper's states, positive definite (or the
        whole layout's, n x n); the clock states start from their prior sigmas.
    propagation : Propagation, measurement_model : MeasurementModel.
    record : keep a :class:`~.estimator.StepRecord` of every covariance step (for a smoother,
        :mod:`~.smoother`): the first is the initial state (``phi = I``, ``qd = 0``), so that
        updates at ``t0`` are kept too; a gate recovery's inflation of the covariance is
        recorded as process noise of the step that ends at the update (``qd`` and
        ``p_prior``), the model the correction was computed with. A rewind truncates it.
    """

    def __init__(self, config: FilterConfig, t0, nav0: NavState, P0, propagation,
                 measurement_model, record=False):
        self.config = config
        self.model = FilterModel(config)
        self.propagation = propagation
        self.measurement_model = measurement_model
        self._sg_list = self.model.gyro_scale_inv.tolist()
        self._sa_list = self.model.accel_scale_inv.tolist()
        self._scaled = self.model.scaled
        self._gm_taus = tuple(self.model.gm_tau.tolist())
        self._cov_interval = float(config.cov_interval)
        self.layout = self.model.layout
        n = self.layout.size
        P0 = with_extra_priors(np.array(P0, dtype=float), config)
        if P0.shape != (n, n) or not np.all(np.isfinite(P0)):
            raise ValueError(f"P0 must be a finite {N_STATES} x {N_STATES} (or {n} x {n}) "
                             f"matrix")
        try:
            np.linalg.cholesky(0.5 * (P0 + P0.T))
        except np.linalg.LinAlgError:
            raise ValueError("P0 is not positive definite: every state needs a positive "
                             "initial variance (check the *_std and imu.* figures)") from None
        self.t = float(t0)
        self.gate = InnovationGate(config, self.t)
        self._x = tuple(float(v) for v in np.concatenate([nav0.quat, nav0.llh, nav0.vel_n]))
        self._bg = tuple(float(v) for v in nav0.gyro_bias)
        self._ba = tuple(float(v) for v in nav0.accel_bias)
        # the Gauss-Markov parts of the bias estimates (included in _bg, _ba)
        self._bg_gm = (0.0, 0.0, 0.0)
        self._ba_gm = (0.0, 0.0, 0.0)
        clock = config.clock
        self._clock = (0.0, 0.0, self.t) if clock is None else \
            (float(clock.offset), float(clock.drift), self.t)
        wheel = config.wheel_scale
        self._wheel_scale = 0.0 if wheel is None else float(wheel.scale)
        self._clocked = self.layout.index(TIME_OFFSET) is not None
        self._no_correction = np.zeros(n)
        self._no_correction.flags.writeable = False
        self._force = (0.0, 0.0, 0.0)       # mean compensated specific force of the interval
        self._decay = {}                    # IMU interval -> the six exp(-dt / tau)
        self._P = 0.5 * (P0 + P0.T)
        self._interval = NO_INTERVAL
        self._interval_start = self._x      # the nominal state where the interval began
        self._rate = (0.0, 0.0, 0.0)
        self._jitter_var = float(config.stamp_jitter) ** 2
        # (last compensated rate and force or None, the interval's 6 sums of squared changes)
        self._jitter = (None, NO_CHANGES) if self._jitter_var else None
        # shared with the snapshots: an update works on a copy (GateMemory.copy)
        self._memory = GateMemory()
        self.record = None
        if record:
            self.record = [StepRecord(self.t, np.eye(n), np.zeros((n, n)), self._P, self._P,
                                      self.nav, self._no_correction)]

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
        """The compensated angular rate of the last IMU interval (rad/s, body)."""
        return self._rate

    @property
    def vel_n(self):
        """The NED velocity (m/s), three floats: ``nav.vel_n`` without building a NavState.

        The land-vehicle aids read the current velocity at every aid epoch.
        """
        return self._x[7:10]

    @property
    def nominal(self) -> NominalState:
        """The nominal state and bias estimates as the filter keeps them."""
        return NominalState(self._x, self._bg, self._ba, self._bg_gm, self._ba_gm, self._clock,
                            self._wheel_scale)

    @property
    def time_offset(self):
        """The estimated residual IMU time offset at :attr:`t` (s; 0 without clock states)."""
        offset, drift, t_ref = self._clock
        return offset + drift * (self.t - t_ref)

    def time_offset_at(self, t):
        """:attr:`time_offset` once the filter is at ``t`` with no update meanwhile (s)."""
        offset, drift, t_ref = self._clock
        return offset + drift * (t - t_ref)

    @property
    def clock_drift(self):
        """The estimated drift of that offset (s/s)."""
        return self._clock[1]

    @property
    def wheel_scale(self):
        """The odometer's estimated scale factor error (its prior without the state)."""
        return self._wheel_scale

    @property
    def interval_start(self):
        """The nominal ``x`` (10 floats) where the current covariance interval began."""
        return self._interval_start

    @property
    def gate_memory(self) -> GateMemory:
        return self._memory

    def snapshot(self) -> FilterSnapshot:
        # taken at every IMU sample (the sequencer's history): references only
        n_rec = None if self.record is None else len(self.record)
        return FilterSnapshot(self.t, self.nominal,
                              self._P, self._interval, self._rate, self._interval_start,
                              self._memory, n_rec, self._jitter)

    def restore(self, snap: FilterSnapshot):
        if type(snap) is not FilterSnapshot:        # a run's (sample_block.DeferredSnapshot)
            snap = snap.snapshot()
        self.t = snap.t
        (self._x, self._bg, self._ba, self._bg_gm, self._ba_gm, self._clock,
         self._wheel_scale) = snap.nominal
        self._P = snap.P
        self._interval = snap.interval
        self._rate = snap.rate
        self._interval_start = snap.interval_start
        self._memory = snap.gate
        self._jitter = snap.jitter
        if snap.n_record is not None:
            del self.record[snap.n_record:]

    # ------------------------------------------------------------------ prediction
    def predict(self, t_to, gyro, accel):
        """Integrate the raw sample (rad/s, m/s^2, body FRD) from ``t`` to ``t_to``."""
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
        T, sw0, sw1, sw2, sf0, sf1, sf2, n = self._interval
        self._interval = IntervalSums(T + dt, sw0 + w0 * dt, sw1 + w1 * dt, sw2 + w2 * dt,
                                      sf0 + f0 * dt, sf1 + f1 * dt, sf2 + f2 * dt, n + 1)
        if self._jitter is not None:
            self._jitter = _jitter_changes(self._jitter, w, (f0, f1, f2),
                                           dt <= self.config.gap_time)
        if T + dt >= self._cov_interval - 0.5 * dt:
            self.propagate_covariance()
        if dt > self.config.gap_time:
            self._widen(dt)

    def propagate_covariance(self):
        """The covariance up to :attr:`t` (the :class:`Propagation`'s job), recorded."""
        interval = self._interval
        if interval.time <= 0.0:
            return
        self._force = interval.means()[1]
        step = self.propagation.propagate(self, interval, self.record is not None)
        if self._jitter is not None:
            self._jitter = (self._jitter[0], NO_CHANGES)
        if self.record is not None:
            self.record.append(StepRecord(self.t, step.phi, step.qd, step.P, step.P,
                                          self.nav, self._no_correction))
        self._P = step.P
        self._interval = NO_INTERVAL
        self._interval_start = self._x

    def jitter_psd(self):
        """The (6,) PSD the stamps' jitter adds over the current interval, or None.

        ``stamp_jitter^2`` times the interval's sum of squared sample-to-sample changes of
        the compensated rate (3, rad^2/s) and specific force (3, (m/s^2)^2 s) over its
        length: the error of ``sum x_k (d_k - d_(k-1))``, the samples integrated with
        intervals wrong by the difference of two jitters ``d``, is
        ``-sum d_k (x_(k+1) - x_k)`` to its ends (FilterConfig).
        """
        T = self._interval.time
        if self._jitter is None or not T > 0.0:
            return None
        return np.array(self._jitter[1]) * (self._jitter_var / T)

    def _widen(self, dt):
        """The covariance after an IMU gap of ``dt`` s (FilterConfig).

        The unmeasured motion is process noise of the step that ends here, recorded as such.
        """
        self.propagate_covariance()
        a, w = self.config.gap_accel_std, self.config.gap_rate_std
        q = np.zeros(self.layout.size)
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

    # ------------------------------------------------------------------ update
    def linearization(self) -> Linearization:
        """The nominal state as the measurement models see it.

        Its ``accel_n`` is zero without the clock states (only their columns use it).
        """
        x = self._x
        mat_nb = dcm_from_quat(x[0:4]).T
        llh, vel = np.array(x[4:7]), np.array(x[7:10])
        accel = (earth.kinematic_acceleration(mat_nb @ self._force, llh, vel)
                 if self._clocked else np.zeros(3))
        return Linearization(mat_nb, llh, vel, np.array(self._rate), self.model.gyro_scale_inv,
                             np.array(self._bg), accel, self._wheel_scale)

    def update(self, measurements):
        """Apply measurements stamped at :attr:`t` in one stacked correction.

        Returns one :class:`~.estimator.KindOutcome` each, in the kinds' stacking order.
        """
        self.propagate_covariance()
        self._memory = memory = self._memory.copy()
        ms = sorted(measurements, key=lambda m: m.order)
        lin = self.linearization()
        model = self.measurement_model
        model.begin(self)
        try:
            parts = [self._linearized(m, model.matrices(self, m, lin), lin) for m in ms]
        finally:
            model.end(self)
        gate = self.gate
        scales = [gate.noise_scale(memory, p.m.kind) for p in parts]
        raw_S = [None] * len(parts)
        if any(k != 1.0 for k in scales):
            raw_S = [p.H @ self._P @ p.H.T + p.R for p in parts]
            parts = [p._replace(R=p.R * k if p.stated is p.R else p.R + (k - 1.0) * p.stated)
                     for p, k in zip(parts, scales)]
        P = self._P
        H_all = np.concatenate([p.H for p in parts])
        R_all = _block_diag([p.R for p in parts])
        PHt = P @ H_all.T
        S_all = H_all @ PHt + R_all
        nis, blocks, row = [], [], 0
        for m, z, *_ in parts:
            blk = slice(row, row + m.dof)
            blocks.append(S_all[blk, blk])
            nis.append(ekf.nis(blocks[-1], z))
            row += m.dof
        gated = [nis[i] > gate.threshold(m.dof) for i, m in enumerate(ms)]
        outcomes = [KindOutcome(m.kind, "gated" if g else "applied", nis[i], "", k)
                    for i, (m, g, k) in enumerate(zip(ms, gated, scales))]
        if self.record is not None:
            last = self.record[-1]
            last.seen = last.seen + tuple(m.kind for m in ms)
        grown = ()
        if any(gated):
            gate.classify_jumps(memory, self.t, parts, gated, blocks)
        gate.learn(memory, self.t, parts, nis, raw_S, scales)
        if any(gated):
            P, gated, grown = gate.recover(memory, self.t, P, parts, gated, outcomes)
            PHt = S_all = None
        for (m, z, _, R, _), g in zip(parts, gated):
            if not g:
                memory.last_applied[m.kind] = self.t
                memory.jumped.pop(m.kind, None)
            elif m.recover:
                memory.residual[m.kind] = (z, R, m)
        kept = [p for p, g in zip(parts, gated) if not g]
        if not kept:
            return outcomes
        if PHt is None:             # some were gated: the gain of what is kept (or forced)
            H_all = np.concatenate([p.H for p in kept])
            R_all = _block_diag([p.R for p in kept])
        z = np.concatenate([p.z for p in kept])
        dx, P_new, _, _ = ekf.correct(P, z, H_all, R_all, PHt, S_all)
        if not math.isfinite(dx.sum() + P_new.sum()):     # (a NaN or an inf in either)
            for o, g in zip(outcomes, gated):
                if not g:
                    o.status, o.reason = "rejected", "non-finite correction"
            return outcomes
        self._P = P_new
        self._inject(dx)
        self._interval_start = self._x      # the next interval starts after the correction
        for m, z, H, R, _ in kept:
            if m.recover:
                memory.residual[m.kind] = (z - H @ dx, R, m)
        if self.record is not None:
            self._record_update(P, P_new, dx, H_all, R_all, grown)
        return outcomes

    def _linearized(self, m, matrices, lin):
        """``(z, H, R)`` of ``m`` with ``H`` over the whole layout.

        The optional states' columns (:meth:`~.measurements.Measurement.extra_columns`) go last.
        """
        z, H, R, *stated = matrices
        n = self.layout.size
        if H.shape[1] < n:
            full = np.zeros((H.shape[0], n))
            full[:, :H.shape[1]] = H
            for name, column in m.extra_columns(lin).items():
                i = self.layout.index(name)
                if i is not None:
                    full[:, i] = column
            H = full
        return Linearized(m, z, H, R, stated[0] if stated else R)

    def _record_update(self, p_used, p_new, dx, H, R, grown):
        """The update at :attr:`t` into the last record, which is at :attr:`t`.

        The update propagated the covariance to it first; record 0 is the initial state. A
        covariance inflated by a gate recovery (``p_used`` is not the posterior so far) is
        process noise of that step; ``grown`` says by how much for each kind forced in.
        """
        last = self.record[-1]
        extra = None if p_used is last.p_post else p_used - last.p_post
        if extra is not None and np.any(extra):
            last.qd = last.qd + extra
            last.p_prior = last.p_prior + extra
        last.p_post, last.nav, last.dx = p_new, self.nav, last.dx + dx
        last.updates.append((H, R))
        last.recoveries.extend(grown)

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
        offset_i = self.layout.index(TIME_OFFSET)
        if offset_i is not None:
            drift_i = self.layout.index(TIME_DRIFT)
            self._clock = (self.time_offset + dx[offset_i], self._clock[1] + dx[drift_i],
                           self.t)
        scale_i = self.layout.index(WHEEL_SCALE)
        if scale_i is not None:
            self._wheel_scale += dx[scale_i]


#: the sums of squared changes of an interval without any
NO_CHANGES = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _jitter_changes(jitter, w, f, counted):
    """The jitter state after a sample of compensated rate ``w`` and force ``f``.

    Its squared changes from the sample before added (``counted``: not across a gap).
    """
    last, s = jitter
    if last is None or not counted:
        return (w, f), s
    (lw, lf) = last
    a, b, c = w[0] - lw[0], w[1] - lw[1], w[2] - lw[2]
    d, e, g = f[0] - lf[0], f[1] - lf[1], f[2] - lf[2]
    return (w, f), (s[0] + a * a, s[1] + b * b, s[2] + c * c,
                    s[3] + d * d, s[4] + e * e, s[5] + g * g)


def _block_diag(mats):
    n = sum(m.shape[0] for m in mats)
    out = np.zeros((n, n))
    i = 0
    for m in mats:
        k = m.shape[0]
        out[i:i + k, i:i + k] = m
        i += k
    return out
