"""What every estimator offers: its interface, navigation state and step record.

The interface, the navigation state, and the record of each step that a smoother can run
backwards over.

An estimator owns the nominal navigation state, the bias estimates and the 21 x 21 error
covariance (:mod:`ins_gnss_fusion.core.state`). It does the filter maths only:

* :meth:`Estimator.predict` integrates one IMU interval ``(t, t_to]`` with the sample that
  covers it;
* :meth:`Estimator.update` applies the measurements of one stamp (equal to the estimator's
  time) in one stacked correction, gating each kind by its own degrees of freedom;
* :meth:`Estimator.snapshot` / :meth:`Estimator.restore` let the caller rewind.

Time ordering (late measurements, the kept history, statistics) is not its job: see
:class:`ins_gnss_fusion.core.sequencer.TimeOrderedFilter`, which drives any estimator that
meets this protocol. :class:`ins_gnss_fusion.core.error_state_ekf.ErrorStateEkf` is the
paper's EKF.
"""
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from .attitude import dcm_from_quat, euler_from_quat, euler_rate_matrix
from .imu_model import ImuErrorModel
from .state import ATT, BA_GM, BA_RW, BG_GM, BG_RW, N_STATES, POS, VEL


@dataclass(frozen=True)
class NavState:
    """Navigation solution: attitude quaternion, llh, NED velocity, total biases.

    The quaternion is that of C_n^b.
    """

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
class Sigmas:
    """One-sigma of position (m NED), velocity (m/s NED) and roll, pitch, yaw (rad)."""

    pos_ned: np.ndarray
    vel_ned: np.ndarray
    euler: np.ndarray


#: the status of a measurement taken back after it was applied
#: (:meth:`~.sequencer.TimeOrderedFilter.retract`): a log of the updates forgets it
RETRACTED = "retracted"


@dataclass
class KindOutcome:
    """What an update did with the measurements of one kind."""

    kind: str
    status: str                 # 'applied', 'gated', 'forced', 'rejected'; RETRACTED
    nis: float = float("nan")
    reason: str = ""
    #: the factor the adaptive gate applied to the kind's measurement covariance
    noise_scale: float = 1.0


@dataclass
class StepRecord:
    """One covariance step of the forward pass, for a smoother.

    ``phi`` and ``qd`` take the error covariance from the previous record's posterior to
    ``p_prior`` at ``t``; ``p_post`` and ``dx`` are the covariance after the updates at
    ``t`` and the correction they injected (equal to ``p_prior`` and zero without one).
    ``nav`` is the nominal state after the correction.

    For a smoother to re-express a gate recovery (:func:`~.smoother.spread_recoveries`):
    ``updates`` lists the ``(H, R)`` of each update applied at ``t`` in order (its stacked
    rows), ``seen`` the kinds of measurement presented at ``t`` (applied or refused), and
    ``recoveries`` the ``(kind, e, states, rate_states)`` of each kind the gate forced in
    at ``t``: ``e`` the (21,) diagonal that recovery added to the prior (it is in ``qd`` and
    ``p_prior``), the slices those of the kind (:class:`~.measurements.Measurement`).
    """

    t: float
    phi: np.ndarray
    qd: np.ndarray
    p_prior: np.ndarray
    p_post: np.ndarray
    nav: NavState
    dx: np.ndarray = field(default_factory=lambda: np.zeros(N_STATES))
    updates: list = field(default_factory=list)
    seen: tuple = ()
    recoveries: list = field(default_factory=list)


class Estimator(Protocol):
    """The interface of an INS/GNSS estimator (module docstring)."""

    #: Time of the current state (s).
    t: float
    #: The covariance steps since construction, or None when not recording.
    record: list | None

    @property
    def nav(self) -> NavState:
        """The current navigation state and total bias estimates."""

    @property
    def covariance(self) -> np.ndarray:
        """The current 21 x 21 error covariance (do not modify)."""

    @property
    def rate(self) -> tuple:
        """The compensated angular rate of the last IMU interval (rad/s, body)."""

    @property
    def time_offset(self) -> float:
        """The estimated lag of the IMU's clock behind GNSS time (s; 0 when not estimated)."""

    @property
    def vel_n(self) -> Sequence[float]:
        """The current NED velocity (m/s), as ``nav.vel_n`` without building the NavState."""

    def predict(self, t_to: float, gyro: Sequence[float], accel: Sequence[float]) -> None:
        """Integrate the raw sample (rad/s, m/s^2, body FRD) from ``t`` to ``t_to``."""

    def update(self, measurements: Sequence) -> list[KindOutcome]:
        """Apply measurements stamped at ``t`` (one stacked correction); one outcome each."""

    def snapshot(self) -> tuple:
        """Everything :meth:`restore` needs to come back to this state."""

    def restore(self, snap: tuple) -> None:
        """Return to a state taken by :meth:`snapshot`."""


def initial_covariance(euler, att_std, pos_std_ned, vel_std_ned, imu: ImuErrorModel):
    """Initial 21 x 21 covariance from the stated one-sigma uncertainties.

    ``att_std`` are roll, pitch, yaw standard deviations (rad); they are mapped to the
    body-frame half-angle error ``dq`` through the Euler-rate matrix. The random-walk bias
    states start with the turn-on variation of the constant bias about its calibrated
    value, the Gauss-Markov states with their stationary variance.
    """
    P = np.zeros((N_STATES, N_STATES))
    e_inv = np.linalg.inv(euler_rate_matrix(euler))
    P[ATT, ATT] = 0.25 * e_inv @ np.diag(np.square(att_std)) @ e_inv.T
    P[POS, POS] = np.diag(np.square(pos_std_ned))
    P[VEL, VEL] = np.diag(np.square(vel_std_ned))
    P[BG_RW, BG_RW] = np.diag(np.square(imu.gyro_turn_on_std))
    P[BG_GM, BG_GM] = np.diag(np.square(imu.gyro_gm_std))
    P[BA_RW, BA_RW] = np.diag(np.square(imu.accel_turn_on_std))
    P[BA_GM, BA_GM] = np.diag(np.square(imu.accel_gm_std))
    return P


def euler_covariance(quat, P, euler=None):
    """3 x 3 covariance of roll, pitch, yaw (rad^2) from the ``dq`` block of ``P``.

    ``euler``: the roll, pitch, yaw of ``quat``, when the caller has them already. Stacked
    states alike: ``quat`` (n, 4), ``P`` (n, k, k) give (n, 3, 3).
    """
    if euler is None:
        euler = euler_from_quat(np.asarray(quat, dtype=float))
    e = euler_rate_matrix(euler)
    return 4.0 * e @ P[..., ATT, ATT] @ np.swapaxes(e, -1, -2)


def sigmas(quat, P) -> Sigmas:
    """The one-sigma figures of a state with attitude ``quat`` and covariance ``P``."""
    d = np.diag(P)
    return Sigmas(np.sqrt(d[POS]), np.sqrt(d[VEL]), np.sqrt(np.diag(euler_covariance(quat, P))))


def solution_row(filt, gnss_on, t=None):
    """One solution.csv row of ``filt``'s current state, at time ``t``.

    A tuple of floats in SOLUTION_COLUMNS order; ``t`` defaults to the filter's (the output
    time when the clock offset is estimated). :func:`solution_rows` of the one state.
    """
    rows = solution_rows([filt.t if t is None else t], [filt.nav],
                         filt.P[None, 0:9, 0:9], [gnss_on])
    return tuple(rows[0].tolist())


def solution_rows(times, navs, blocks, gnss_on):
    """The solution.csv rows (n, len(SOLUTION_COLUMNS)) of ``n`` states at once.

    ``times`` (n,) s; ``navs`` their NavStates; ``blocks`` (n, 9, 9) the covariance of
    [dq, dr, dv] of each; ``gnss_on`` (n,) booleans. The Euler angles and their sigmas are
    computed for all rows together (an offline run's rows are collected first).
    """
    n = len(navs)
    quat = np.array([v.quat for v in navs]).reshape(n, 4)
    euler = euler_from_quat(quat).reshape(n, 3)
    att = euler_covariance(quat, blocks, euler).reshape(n, 3, 3)
    d = np.diagonal(blocks, axis1=1, axis2=2)
    return np.column_stack([
        np.asarray(times, dtype=float), np.array([v.llh for v in navs]).reshape(n, 3),
        np.array([v.vel_n for v in navs]).reshape(n, 3), euler,
        np.array([v.gyro_bias for v in navs]).reshape(n, 3),
        np.array([v.accel_bias for v in navs]).reshape(n, 3),
        np.sqrt(d[:, POS]), np.sqrt(d[:, VEL]), np.sqrt(np.diagonal(att, axis1=1, axis2=2)),
        np.asarray(gnss_on, dtype=float)])
