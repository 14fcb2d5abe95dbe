"""Wheel odometry as measurement kinds: the forward speed and the yaw rate.

Kinds (``z`` measured minus predicted, ``H`` w.r.t. the error state of :mod:`~.state`;
``C = Chat_b^n``, the filter's convention ``C_n^b = (I - 2 [dq x]) Chat_n^b``, ``M`` the
vehicle frame's ``C_b^v``, the NHC's, :class:`~.aids.NonHolonomic`):

``wheel_speed`` (1 dof)
    the odometer reads the forward speed of its wheel, scaled by ``1 + k``:
    ``v_odo = (1 + k) [M (C^T v_n + omega_nb^b x l_odo)]_x``, ``l_odo`` the odometer's lever
    arm from the IMU (body FRD, m), ``omega_nb^b = omega_ib^b - C^T omega_in^n``. The point's
    body velocity and its Jacobian are :func:`~.measurements.point_velocity_b` (the NHC's too):
    ``H = (1 + khat) [M H_b]_x`` on attitude, velocity and the gyro biases, and
    ``vhat_odo / (1 + khat)`` on the scale state ``wheel_scale`` when the layout has it
    (:class:`~.filter_config.WheelScaleState`); ``R = speed_std^2``.
``wheel_yaw_rate`` (1 dof)
    the rate about the vehicle's down axis against the ground, from the wheels (a
    differential odometer's): ``r = [M omega_nb^b]_z``, ``H_att = -2 [M [(C^T omega_in^n) x]]_z``,
    ``H_bg = -[M (I + S_g)^-1]_z`` (both gyro bias states); ``R = yaw_rate_std^2``.

The wheel stamps have a time offset of their own (``wheel.time_offset``, added to them like
``imu.time_offset`` to the IMU's); the engine applies it. Neither kind is forced in by the
gate's recovery: a wheel that slips is refused, not believed.
"""
import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from . import aids  # noqa: F401 (the aids' kinds are registered, so stacked, before these)
from .attitude import skew
from .filter_config import WheelScaleState
from .measurements import (Measurement, omega_in_b, point_velocity, point_velocity_b,
                           register)
from .state import ATT, BG_GM, BG_RW, N_STATES, WHEEL_SCALE

#: wheel speeds beyond this are refused as implausible (m/s)
MAX_WHEEL_SPEED = 100.0


@dataclass(frozen=True)
class WheelConfig:
    """The ``wheel.*`` parameters (SI; the names are the parameters' after ``wheel.``)."""

    enabled: bool = False
    speed_std: float = 0.05                 # m/s
    yaw_rate: bool = False
    yaw_rate_std: float = 0.01              # rad/s
    lever: tuple = (0.0, 0.0, 0.0)          # m, body FRD, from the IMU to the odometer
    time_offset: float = 0.0                # s, added to the wheel stamps
    scale: float = 0.0                      # -, prior mean of the scale factor error
    scale_std: float = 0.02                 # -, its prior one-sigma
    scale_rw: float = 1e-5                  # 1/sqrt(s)

    @property
    def scale_state(self) -> WheelScaleState | None:
        """The scale factor error state, or None when the wheel speed is not used."""
        if not self.enabled:
            return None
        return WheelScaleState(self.scale, self.scale_std, self.scale_rw)


@register
@dataclass(frozen=True)
class WheelSpeed(Measurement):
    """The odometer's forward speed ``speed`` (m/s) at ``t`` (module docstring).

    ``mat_vb`` takes body FRD vectors to the vehicle frame, ``lever_b`` is the odometer's
    lever arm (body FRD, m), ``std`` the speed's one-sigma (m/s).
    """

    kind: ClassVar[str] = "wheel_speed"
    dof: ClassVar[int] = 1
    recover: ClassVar[bool] = False
    reanchor: ClassVar[bool] = False
    t: float
    speed: float
    std: float
    mat_vb: np.ndarray = field(default_factory=lambda: np.eye(3))
    lever_b: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def validate(self):
        if not math.isfinite(self.t):
            return "non-finite stamp"
        if not math.isfinite(self.speed):
            return "non-finite speed"
        if abs(self.speed) > MAX_WHEEL_SPEED:
            return "speed out of range"
        return "" if self.std > 0.0 and math.isfinite(self.std) else "bad speed sigma"

    def _forward(self, lin):
        v_b, H_b = point_velocity_b(lin, np.asarray(self.lever_b, dtype=float))
        m = np.asarray(self.mat_vb, dtype=float)
        return float(m[0] @ v_b), m[0] @ H_b

    def matrices(self, lin):
        forward, h = self._forward(lin)
        scale = 1.0 + lin.wheel_scale
        z = np.array([self.speed - scale * forward])
        return z, scale * h[None, :], np.array([[self.std ** 2]])

    def extra_columns(self, lin):
        # the forward speed alone: matrices() built the Jacobian already
        v_b = point_velocity(lin, np.asarray(self.lever_b, dtype=float))
        return {WHEEL_SCALE: np.array([float(np.asarray(self.mat_vb, dtype=float)[0] @ v_b)])}


@register
@dataclass(frozen=True)
class WheelYawRate(Measurement):
    """The wheels' yaw rate ``rate`` (rad/s, about the vehicle's down axis) at ``t``."""

    kind: ClassVar[str] = "wheel_yaw_rate"
    dof: ClassVar[int] = 1
    recover: ClassVar[bool] = False
    reanchor: ClassVar[bool] = False
    t: float
    rate: float
    std: float
    mat_vb: np.ndarray = field(default_factory=lambda: np.eye(3))

    def validate(self):
        if not (math.isfinite(self.t) and math.isfinite(self.rate)):
            return "non-finite stamp or rate"
        return "" if self.std > 0.0 and math.isfinite(self.std) else "bad yaw-rate sigma"

    def matrices(self, lin):
        m = np.asarray(self.mat_vb, dtype=float)
        w_in_b = omega_in_b(lin)
        omega_nb = np.asarray(lin.omega_ib_b, dtype=float) - w_in_b
        H = np.zeros((1, N_STATES))
        H[0, ATT] = -2.0 * m[2] @ skew(w_in_b)
        H[0, BG_RW] = H[0, BG_GM] = -(m[2] @ lin.gyro_scale_inv)
        return (np.array([self.rate - m[2] @ omega_nb]), H,
                np.array([[self.std ** 2]]))


def odometry_measurements(config: WheelConfig, mat_vb, t, speed, yaw_rate=None,
                          speed_std=None, yaw_rate_std=None):
    """The measurements of one odometry sample stamped ``t``: a list.

    Its forward speed (m/s), and its yaw rate (rad/s) when ``config.yaw_rate`` and given
    (finite or not: a NaN is refused, counted, by its validation). ``speed_std`` (m/s),
    ``yaw_rate_std`` (rad/s): the sample's own sigmas (a message's covariance); None, the
    configured ones.
    """
    speed_std = config.speed_std if speed_std is None else speed_std
    out = [WheelSpeed(t, speed, speed_std, mat_vb, np.asarray(config.lever, dtype=float))]
    if config.yaw_rate and yaw_rate is not None:
        rate_std = config.yaw_rate_std if yaw_rate_std is None else yaw_rate_std
        out.append(WheelYawRate(t, yaw_rate, rate_std, mat_vb))
    return out
