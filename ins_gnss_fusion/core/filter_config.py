"""The error-state filter's settings, and the optional states' part of its model.

:class:`FilterConfig` is what an :class:`~.error_state.ErrorStateFilter` is made with; the
optional states after the paper's 21 (:mod:`~.state`) are set by its ``clock`` (the IMU
clock's offset and drift, :class:`ClockStates`) and ``wheel_scale`` (the odometer's scale
factor error, :class:`WheelScaleState`). The functions here give those states' share of the
dynamics, the process noise and the prior covariance, in the layout's order.
"""
import math
from dataclasses import dataclass

import numpy as np

from .imu_model import ImuErrorModel
from .state import N_STATES, TIME_DRIFT, TIME_OFFSET, WHEEL_SCALE, StateLayout


@dataclass(frozen=True)
class ClockStates:
    """The IMU clock's offset to GNSS time and its drift, as two more error states.

    The residual offset is what is left to add to the IMU stamps (after ``imu.time_offset``)
    to put them on GNSS time: the true time of an IMU sample is its stamp plus both; the drift
    is the offset's rate (s/s). A GNSS measurement of GNSS time ``t`` is applied at the filter
    (IMU) time ``t - offset`` (the engine moves it there with the current estimate), and an
    output of filter time ``T`` is of GNSS time ``T + offset`` (the innovations an offset error
    makes: see docs/notes/core.md, "The clock states").

    Attributes
    ----------
    offset_std : prior one-sigma of the offset (s) about ``offset``.
    drift_std : prior one-sigma of the drift (s/s) about ``drift``.
    offset_rw : random walk of the offset (s/sqrt(s)): a latency that wanders.
    drift_rw : random walk of the drift (s/s/sqrt(s)).
    offset, drift : the prior means (s, s/s).
    """

    offset_std: float = 0.1
    drift_std: float = 3e-4
    offset_rw: float = 2e-4
    drift_rw: float = 1e-7
    offset: float = 0.0
    drift: float = 0.0

    def __post_init__(self):
        for name in ("offset_std", "drift_std"):
            if not (getattr(self, name) > 0.0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be a positive number")
        for name in ("offset_rw", "drift_rw", "offset", "drift"):
            value = getattr(self, name)
            if not math.isfinite(value) or (name.endswith("_rw") and value < 0.0):
                raise ValueError(f"{name} must be a finite number (>= 0 for a random walk)")


@dataclass(frozen=True)
class WheelScaleState:
    """The odometer's scale factor error ``k`` as one more error state.

    The odometer reads ``(1 + k)`` times the forward speed of its wheel
    (:mod:`~.odometry`); ``k`` is a random constant (a tyre's radius) that may wander slowly
    (wear, pressure, load).

    Attributes
    ----------
    scale : the prior mean of ``k`` (-; ``calibrate`` writes it).
    scale_std : its prior one-sigma (-).
    scale_rw : its random walk (1/sqrt(s)).
    """

    scale: float = 0.0
    scale_std: float = 0.02
    scale_rw: float = 1e-5

    def __post_init__(self):
        if not (self.scale_std > 0.0 and math.isfinite(self.scale_std)):
            raise ValueError("scale_std must be a positive number")
        if not (math.isfinite(self.scale) and abs(self.scale) < 0.5):
            raise ValueError("scale must be a finite number below 0.5 in size")
        if not (self.scale_rw >= 0.0 and math.isfinite(self.scale_rw)):
            raise ValueError("scale_rw must be a finite number >= 0 (1/sqrt(s))")


@dataclass(frozen=True)
class FilterConfig:
    """The error-state filter's settings besides the data.

    Attributes
    ----------
    imu : ImuErrorModel
        Noise densities, Gauss-Markov correlation times and calibrated scale factors. The
        biases of the model are *not* used: the prior bias means come with the initial state.
    cov_interval : seconds between covariance propagations (0: at every IMU sample).
    gate_probability : chi-square gate probability of each kind's innovation; None: no gate.
    gate_reset_time : after this many seconds of consecutive gate rejections the gated
        kinds are applied anyway (re-anchoring after a long outage instead of diverging).
    jump_time : a kind refused because its innovation *stepped* (the GNSS jumped) is
        refused until one fits the gate again, for at most this many seconds from the step;
        then it is re-anchored as above. ``jump_min`` (m): a smaller step is not a jump.
    gap_time, gap_accel_std, gap_rate_std : an IMU interval longer than ``gap_time`` (s) is
        a gap: the motion in it was not measured, so the covariance grows by it (velocity
        ``(a dt)^2``, position ``(a dt^2 / 2)^2``, attitude half-angle ``(w dt / 2)^2``).
    pos_rw : (3,) random walk of the receiver's position error, N, E, D (m/sqrt(s)): white
        noise of PSD ``pos_rw^2`` on the position states (``ekf.discretize``'s ``q_pos``).
    clock : ClockStates or None, the IMU clock's offset and drift as states.
    wheel_scale : WheelScaleState or None, the odometer's scale factor error as a state.
    adaptive_window : s, the time constant of each kind's running mean of its normalized
        innovation (NIS per degree of freedom); 0 turns the adaptive noise off.
    adaptive_min, adaptive_max : the smallest and the largest factor the adaptive noise puts
        on a measurement covariance (``0 < adaptive_min <= 1 <= adaptive_max``).
    believe_receiver : a refused GNSS fix whose step agrees with the receiver's own history
        is forced in at once (:mod:`~.gate`); False: only after ``gate_reset_time``.
    stamp_jitter : s, the standard deviation of the IMU stamps' jitter about the true sample
        times (stamps taken on receipt or publish; 0: exact). Each sample's interval is then
        wrong by the difference of two jitters, and the rate and specific force the
        mechanization integrates with it: process noise of PSD ``stamp_jitter^2`` times the
        interval's sum of squared sample-to-sample changes over its length, per axis, added
        to the angle and velocity random walks (:meth:`ErrorStateFilter.jitter_psd`).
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
    clock: ClockStates | None = None
    wheel_scale: WheelScaleState | None = None
    adaptive_window: float = 0.0
    adaptive_min: float = 0.25
    adaptive_max: float = 100.0
    believe_receiver: bool = True
    stamp_jitter: float = 0.0

    @property
    def layout(self) -> StateLayout:
        """The error state: the paper's 21, the clock's two with ``clock``, then the scale."""
        extras = (TIME_OFFSET, TIME_DRIFT) if self.clock is not None else ()
        return StateLayout(extras + ((WHEEL_SCALE,) if self.wheel_scale is not None else ()))

    def __post_init__(self):
        if not (self.cov_interval >= 0.0 and math.isfinite(self.cov_interval)):
            raise ValueError("cov_interval must be a finite number of seconds >= 0")
        if self.gate_probability is not None and not 0.0 < self.gate_probability < 1.0:
            raise ValueError("gate_probability must lie in (0, 1) or be None")
        if not self.gate_reset_time > 0.0:
            raise ValueError("gate_reset_time must be positive (s)")
        if not self.jump_time > 0.0:
            raise ValueError("jump_time must be positive (s)")
        if not (self.adaptive_window >= 0.0 and math.isfinite(self.adaptive_window)):
            raise ValueError("adaptive_window must be a finite number of seconds >= 0")
        if not (self.stamp_jitter >= 0.0 and math.isfinite(self.stamp_jitter)):
            raise ValueError("stamp_jitter must be a finite number of seconds >= 0")
        if not self.adaptive_max >= 1.0:
            raise ValueError("adaptive_max must be at least 1")
        if not 0.0 < self.adaptive_min <= 1.0:
            raise ValueError("adaptive_min must lie in (0, 1]")
        if len(self.pos_rw) != 3 or not all(math.isfinite(v) and v >= 0.0
                                            for v in self.pos_rw):
            raise ValueError("pos_rw must be three finite numbers >= 0 (m/sqrt(s))")


def extra_noise_psd(config: FilterConfig):
    """The PSDs of the optional states' driving noises, in the layout's order."""
    out = []
    if config.clock is not None:
        out += [config.clock.offset_rw ** 2, config.clock.drift_rw ** 2]
    if config.wheel_scale is not None:
        out.append(config.wheel_scale.scale_rw ** 2)
    return np.array(out, dtype=float)


def extend_dynamics(F, G, layout: StateLayout):
    """``F`` and ``G`` of the paper's states grown to the whole layout.

    Each optional state is driven by a noise of its own (one more column of ``G`` each, in
    the layout's order); the clock's offset integrates its drift, the scale is a random walk.
    """
    n, k = layout.size, G.shape[1]
    F_all = np.zeros((n, n))
    F_all[:N_STATES, :N_STATES] = F
    G_all = np.zeros((n, k + n - N_STATES))
    G_all[:N_STATES, :k] = G
    for j in range(N_STATES, n):
        G_all[j, k + j - N_STATES] = 1.0
    offset, drift = layout.index(TIME_OFFSET), layout.index(TIME_DRIFT)
    if offset is not None:
        F_all[offset, drift] = 1.0
    return F_all, G_all


def with_extra_priors(P0, config: FilterConfig):
    """``P0`` of the 21 states, with the optional states' prior variances after.

    The optional states start uncorrelated; a covariance of the whole layout is kept as it is.
    """
    layout = config.layout
    n = layout.size
    if n == N_STATES or P0.shape != (N_STATES, N_STATES):
        return P0
    out = np.zeros((n, n))
    out[:N_STATES, :N_STATES] = P0
    if config.clock is not None:
        out[layout.index(TIME_OFFSET), layout.index(TIME_OFFSET)] = config.clock.offset_std ** 2
        out[layout.index(TIME_DRIFT), layout.index(TIME_DRIFT)] = config.clock.drift_std ** 2
    if config.wheel_scale is not None:
        i = layout.index(WHEEL_SCALE)
        out[i, i] = config.wheel_scale.scale_std ** 2
    return out
