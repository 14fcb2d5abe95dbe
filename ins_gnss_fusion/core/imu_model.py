"""The paper's inertial sensor error model, eqs. (4)-(13): simulate and compensate.

Model
-----
Accelerometers and gyros (body frame FRD, per axis x, y, z)::

    f~ = (I + S_a) f + b_aS + b_accrw + b_ad + W_vrw
    w~ = (I + S_g) w + b_gS + b_rrw   + b_gd + W_arw

* ``S = K + G``: ``K`` diagonal scale-factor errors, ``G`` off-diagonal axis
  non-orthogonality (misalignment), dimensionless, known from calibration. ``(I + S) x`` is
  applied as a matrix product; :meth:`ImuErrorModel.compensate` inverts it.
* ``b_S`` constant bias (``db/dt = 0``). Its calibrated value is :attr:`~ImuErrorModel.gyro_bias`
  / :attr:`~ImuErrorModel.accel_bias`; the value a run actually has differs from it by a
  turn-on (run-to-run) variation of standard deviation ``*_turn_on_std``, drawn once per run.
* ``b_rrw``, ``b_accrw`` random walks, ``db/dt = W``, starting at zero at the first sample.
* ``b_gd``, ``b_ad`` first-order Gauss-Markov, ``db/dt = -b / tau + W`` (the paper's
  ``T_c = -1/tau``), stationary (the first value is drawn from ``N(0, std^2)``).
* ``W_arw``, ``W_vrw`` white noise.

Units: one system, continuous densities
---------------------------------------
Every noise figure is the square root of a continuous-time white-noise intensity ``q``
(``E[w(t) w(s)] = q delta(t - s)``; the "PSD" of Kalman-filter texts, what the filter's
``Q`` is built from). For a sample ``k`` covering ``(t[k-1], t[k]]`` of length ``dt``:

* white noise, ``arw`` (rad/s/sqrt(Hz) = rad/sqrt(s)) and ``vrw`` (m/s^2/sqrt(Hz) =
  m/s/sqrt(s)): the sample is the mean over the interval, ``sigma = density / sqrt(dt)``;
* random walk, ``gyro_rrw`` (rad/s/sqrt(s) = rad/s^2/sqrt(Hz)) and ``accel_rrw``
  (m/s^2/sqrt(s)): increment ``sigma = density * sqrt(dt)``;
* Gauss-Markov, ``*_gm_std`` (rad/s, m/s^2) and ``*_gm_tau`` (s), exact discretization
  ``b_k = e^{-dt/tau} b_{k-1} + std sqrt(1 - e^{-2 dt/tau}) n_k``, ``n_k ~ N(0, 1)``;
* constant, ``*_bias`` (rad/s, m/s^2), plus ``*_turn_on_std * N(0, 1)`` drawn once per run;
* scale, ``*_scale`` (dimensionless, (3, 3)): ``(I + S)`` times the true value.

The random-walk and Gauss-Markov biases are sampled at the end ``t[k]`` of each interval
(they change little within one); the white noise is the mean over the interval.

The filter's continuous process noise (:meth:`ImuErrorModel.noise_psd`) is ``arw^2``,
``vrw^2``, ``gyro_rrw^2``, ``accel_rrw^2`` and, for the Gauss-Markov driving noise,
``2 std^2 / tau`` (:attr:`~ImuErrorModel.gyro_gm_psd`): the stationary variance of
``db/dt = -b/tau + W`` is ``q tau / 2``, which must equal ``std^2``.

Ekinox parameters (NaveGo's ``ekinox_imu`` fields, see ``bags/turin/NOTICE.md``)
-------------------------------------------------------------------------------
:meth:`ImuErrorModel.from_navego` maps them as follows:

* ``gyro_bias = gb_sta``, ``accel_bias = ab_sta`` (the calibrated constant biases);
* ``arw``, ``vrw`` as given (rad/s/sqrt(Hz), m/s^2/sqrt(Hz));
* ``*_gm_std = gb_dyn / ab_dyn`` (bias instability) and ``*_gm_tau = gb_corr / ab_corr``;
  the Gauss-Markov PSD is *derived* as ``2 dyn^2 / corr``. The dataset's ``gb_psd`` /
  ``ab_psd`` fields are not used: they would contradict ``dyn`` and ``corr`` (see
  docs/notes/core.md, "The dataset's Gauss-Markov PSD");
* scale factors and non-orthogonality: the dataset gives none, so ``S_g = S_a = 0``; the
  model supports them (set ``gyro_scale`` / ``accel_scale``);
* rate random walk: not given. Our choice: ``gyro_rrw = gb_dyn / sqrt(3600 s)``,
  ``accel_rrw = ab_dyn / sqrt(3600 s)``, a random walk that reaches the bias-instability
  level in one hour;
* turn-on variation of the constant bias about the calibrated value: not given. Our
  choice: ``gyro_turn_on_std = 5e-5 rad/s`` (about 10 deg/h), ``accel_turn_on_std =
  5e-3 m/s^2`` (about 0.5 mg).

Random streams
--------------
:meth:`ImuErrorModel.simulate` draws each component (turn-on, gyro white, accel white, gyro
random walk, accel random walk, gyro Gauss-Markov, accel Gauss-Markov) from its own child
stream of one ``numpy.random.SeedSequence``: the same seed gives the same output, and
switching one component off does not change the realization of the others.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "ImuErrorModel",
    "ImuErrors",
    "GYRO_TURN_ON_STD",
    "ACCEL_TURN_ON_STD",
    "RRW_HORIZON_S",
]

#: the package's default sensor figures (FRD, per axis): a consumer MEMS IMU, pessimistic for
#: its class (config.py's defaults)
GENERIC_MEMS = {
    "gyro_arw": 3e-4,        # rad/s/sqrt(Hz), 0.017 deg/s/sqrt(Hz)
    "accel_vrw": 2e-3,       # m/s^2/sqrt(Hz), 200 ug/sqrt(Hz)
    "gyro_rrw": 1e-5,        # rad/s/sqrt(s)
    "accel_rrw": 1e-4,       # m/s^2/sqrt(s)
    "gyro_gm_std": 1e-4,     # rad/s, about 20 deg/h bias instability
    "gyro_gm_tau": 100.0,    # s
    "accel_gm_std": 1e-3,    # m/s^2, 100 ug
    "accel_gm_tau": 100.0,   # s
    "gyro_turn_on_std": 5e-3,   # rad/s, 0.3 deg/s of uncalibrated turn-on bias
    "accel_turn_on_std": 0.1,   # m/s^2, 10 mg
}


#: Our choice of the gyro constant-bias turn-on standard deviation, rad/s (about 10 deg/h).
GYRO_TURN_ON_STD = 5e-5
#: Our choice of the accelerometer constant-bias turn-on standard deviation, m/s^2 (~0.5 mg).
ACCEL_TURN_ON_STD = 5e-3
#: Time in which the chosen rate random walk reaches the bias-instability level, s.
RRW_HORIZON_S = 3600.0

_VECTOR_FIELDS = (
    "gyro_bias", "accel_bias", "arw", "vrw", "gyro_rrw", "accel_rrw",
    "gyro_gm_std", "gyro_gm_tau", "accel_gm_std", "accel_gm_tau",
    "gyro_turn_on_std", "accel_turn_on_std",
)
_MATRIX_FIELDS = ("gyro_scale", "accel_scale")
_NONNEGATIVE = ("arw", "vrw", "gyro_rrw", "accel_rrw", "gyro_gm_std", "accel_gm_std",
                "gyro_turn_on_std", "accel_turn_on_std")
_POSITIVE = ("gyro_gm_tau", "accel_gm_tau")
#: Child streams of the seed, in this order.
_STREAMS = ("turn_on", "gyro_white", "accel_white", "gyro_rw", "accel_rw", "gyro_gm",
            "accel_gm")
#: Sample intervals equal to within this relative spread count as constant.
_DT_RTOL = 1e-6


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class ImuErrors:
    """The true error components of one simulated record (n samples).

    For tests and plots.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Sample times, s.
    gyro_const, accel_const : ndarray, shape (n, 3)
        Constant bias actually applied (calibrated value plus the turn-on draw), rad/s and
        m/s^2 (a broadcast read-only view).
    gyro_turn_on, accel_turn_on : ndarray, shape (3,)
        The turn-on draws: ``*_const - model.*_bias``.
    gyro_rw, accel_rw : ndarray, shape (n, 3)
        Random-walk biases ``b_rrw``, ``b_accrw``.
    gyro_gm, accel_gm : ndarray, shape (n, 3)
        Gauss-Markov biases ``b_gd``, ``b_ad``.
    gyro_white, accel_white : ndarray, shape (n, 3)
        White noise ``W_arw``, ``W_vrw`` of each sample (interval means).
    gyro_scale, accel_scale : ndarray, shape (3, 3)
        The ``S`` matrices applied.
    """

    t: np.ndarray
    gyro_const: np.ndarray
    accel_const: np.ndarray
    gyro_turn_on: np.ndarray
    accel_turn_on: np.ndarray
    gyro_rw: np.ndarray
    accel_rw: np.ndarray
    gyro_gm: np.ndarray
    accel_gm: np.ndarray
    gyro_white: np.ndarray
    accel_white: np.ndarray
    gyro_scale: np.ndarray
    accel_scale: np.ndarray

    def total_gyro_bias(self) -> np.ndarray:
        """``b_gS + b_rrw + b_gd`` per sample, shape (n, 3), rad/s.

        White noise excluded.
        """
        return self.gyro_const + self.gyro_rw + self.gyro_gm

    def total_accel_bias(self) -> np.ndarray:
        """``b_aS + b_accrw + b_ad`` per sample, shape (n, 3), m/s^2.

        White noise excluded.
        """
        return self.accel_const + self.accel_rw + self.accel_gm

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class ImuErrorModel:
    """Parameters of the sensor error model (see the module docstring for units).

    Each per-axis field is a read-only float array of shape (3,) (a scalar is broadcast);
    ``gyro_scale`` and ``accel_scale`` are (3, 3) (a (3,) value is taken as the diagonal
    ``K``, a scalar as ``K = value * I``).

    Attributes
    ----------
    gyro_bias, accel_bias : (3,)
        Calibrated constant biases ``b_gS`` (rad/s), ``b_aS`` (m/s^2).
    gyro_scale, accel_scale : (3, 3)
        ``S_g``, ``S_a`` = scale factor (diagonal) + non-orthogonality (off-diagonal).
    arw : (3,)
        Angle random walk, white gyro noise density, rad/s/sqrt(Hz).
    vrw : (3,)
        Velocity random walk, white accelerometer noise density, m/s^2/sqrt(Hz).
    gyro_rrw : (3,)
        Rate random walk: density of ``W_rrw`` driving ``b_rrw``, rad/s/sqrt(s).
    accel_rrw : (3,)
        Density of ``W_accrw`` driving ``b_accrw``, m/s^2/sqrt(s).
    gyro_gm_std, gyro_gm_tau : (3,)
        Gauss-Markov ``b_gd``: stationary standard deviation (rad/s), correlation time (s).
    accel_gm_std, accel_gm_tau : (3,)
        Gauss-Markov ``b_ad``: m/s^2, s.
    gyro_turn_on_std, accel_turn_on_std : (3,)
        Run-to-run variation of the constant bias about its calibrated value, rad/s, m/s^2.
    """

    gyro_bias: Any = 0.0
    accel_bias: Any = 0.0
    gyro_scale: Any = 0.0
    accel_scale: Any = 0.0
    arw: Any = 0.0
    vrw: Any = 0.0
    gyro_rrw: Any = 0.0
    accel_rrw: Any = 0.0
    gyro_gm_std: Any = 0.0
    gyro_gm_tau: Any = 1.0
    accel_gm_std: Any = 0.0
    accel_gm_tau: Any = 1.0
    gyro_turn_on_std: Any = 0.0
    accel_turn_on_std: Any = 0.0

    def __post_init__(self) -> None:
        for name in _VECTOR_FIELDS:
            value = np.array(getattr(self, name), dtype=float)
            if value.ndim == 0:
                value = np.full(3, float(value))
            if value.shape != (3,):
                raise ValueError(f"ImuErrorModel.{name} must have shape (3,), got {value.shape}")
            object.__setattr__(self, name, _readonly(value))
        for name in _MATRIX_FIELDS:
            value = np.array(getattr(self, name), dtype=float)
            if value.ndim == 0:
                value = float(value) * np.eye(3)
            elif value.shape == (3,):
                value = np.diag(value)
            if value.shape != (3, 3):
                raise ValueError(f"ImuErrorModel.{name} must have shape (3, 3), got "
                                 f"{value.shape}")
            if np.linalg.cond(np.eye(3) + value) > 1e6:
                raise ValueError(f"ImuErrorModel.{name}: I + S is singular")
            object.__setattr__(self, name, _readonly(value))
        for name in _VECTOR_FIELDS + _MATRIX_FIELDS:
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"ImuErrorModel.{name} must be finite, got {getattr(self, name)}")
        for name in _NONNEGATIVE:
            if np.any(getattr(self, name) < 0):
                raise ValueError(f"ImuErrorModel.{name} must be >= 0, got {getattr(self, name)}")
        for name in _POSITIVE:
            if np.any(getattr(self, name) <= 0):
                raise ValueError(f"ImuErrorModel.{name} must be > 0, got {getattr(self, name)}")

    # ----------------------------------------------------------------------------------
    # Construction
    # ----------------------------------------------------------------------------------

    @classmethod
    def from_navego(cls, params) -> ImuErrorModel:
        """The model of NaveGo's sensor parameters (mapping in the module docstring).

        Parameters
        ----------
        params : any object with the fields ``gb_sta, ab_sta, arw, vrw, gb_dyn, ab_dyn,
            gb_corr, ab_corr`` (each (3,)), e.g. :data:`ins_gnss_fusion.data.turin.EKINOX`
            (:func:`ins_gnss_fusion.data.turin.ekinox_model` gives that model).
        """
        gb_dyn = np.asarray(params.gb_dyn, dtype=float)
        ab_dyn = np.asarray(params.ab_dyn, dtype=float)
        horizon = np.sqrt(RRW_HORIZON_S)
        return cls(
            gyro_bias=params.gb_sta,
            accel_bias=params.ab_sta,
            gyro_scale=np.zeros((3, 3)),
            accel_scale=np.zeros((3, 3)),
            arw=params.arw,
            vrw=params.vrw,
            gyro_rrw=gb_dyn / horizon,
            accel_rrw=ab_dyn / horizon,
            gyro_gm_std=gb_dyn,
            gyro_gm_tau=params.gb_corr,
            accel_gm_std=ab_dyn,
            accel_gm_tau=params.ab_corr,
            gyro_turn_on_std=GYRO_TURN_ON_STD,
            accel_turn_on_std=ACCEL_TURN_ON_STD,
        )

    @classmethod
    def error_free(cls) -> ImuErrorModel:
        """A perfect IMU: every bias, scale and noise zero.

        ``simulate`` returns the truth.
        """
        return cls()

    def with_(self, **changes: Any) -> ImuErrorModel:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ImuErrorModel):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name))
                   for f in dataclasses.fields(self))

    __hash__ = None  # mutable-looking arrays inside: not hashable

    # ----------------------------------------------------------------------------------
    # Continuous-time noise for the filter
    # ----------------------------------------------------------------------------------

    @property
    def gyro_gm_psd(self) -> np.ndarray:
        """Intensity of the Gauss-Markov driving noise ``W_gd``: ``2 std^2 / tau``.

        In (rad/s)^2/s.
        """
        return 2.0 * self.gyro_gm_std ** 2 / self.gyro_gm_tau

    @property
    def accel_gm_psd(self) -> np.ndarray:
        """Intensity of ``W_ad``: ``2 std^2 / tau``, (m/s^2)^2/s."""
        return 2.0 * self.accel_gm_std ** 2 / self.accel_gm_tau

    def noise_psd(self) -> np.ndarray:
        """Continuous white-noise intensities, shape (18,), in the paper's order of ``W``.

        ``[W_arw (3), W_rrw (3), W_gd (3), W_vrw (3), W_accrw (3), W_ad (3)]`` =
        ``[arw^2, gyro_rrw^2, 2 gyro_gm_std^2 / gyro_gm_tau, vrw^2, accel_rrw^2,
        2 accel_gm_std^2 / accel_gm_tau]``; units (rad/s)^2/Hz, (rad/s^2)^2/Hz,
        (rad/s^2)^2/Hz, (m/s^2)^2/Hz, (m/s^3)^2/Hz, (m/s^3)^2/Hz. The discrete ``Q_k`` of a
        step ``dt`` is ``Gamma diag(noise_psd) Gamma^T dt`` to first order.
        """
        return np.concatenate([self.arw ** 2, self.gyro_rrw ** 2, self.gyro_gm_psd,
                               self.vrw ** 2, self.accel_rrw ** 2, self.accel_gm_psd])

    # ----------------------------------------------------------------------------------
    # Simulation and compensation
    # ----------------------------------------------------------------------------------

    def simulate(self, t, gyro_true, accel_true, seed=None, rng=None):
        """Corrupt true rates and specific forces with this error model.

        Parameters
        ----------
        t : array_like, shape (n,)
            Sample times, s, strictly increasing, n >= 2. Sample ``k`` covers
            ``(t[k-1], t[k]]``; sample 0 is given the interval ``t[1] - t[0]``.
        gyro_true : array_like, shape (n, 3)
            True ``omega_ib_b``, rad/s.
        accel_true : array_like, shape (n, 3)
            True ``f_b``, m/s^2.
        seed : int or numpy.random.SeedSequence, optional
            Seed of the random streams (see the module docstring).
        rng : numpy.random.Generator, optional
            Instead of ``seed``: child streams are spawned from it (which advances it).

        Returns
        -------
        gyro_meas, accel_meas : ndarray, shape (n, 3)
        errors : ImuErrors
            The true components applied.
        """
        t = np.asarray(t, dtype=float)
        gyro_true = np.asarray(gyro_true, dtype=float)
        accel_true = np.asarray(accel_true, dtype=float)
        n = t.size
        if t.ndim != 1 or n < 2:
            raise ValueError("simulate needs t of shape (n,), n >= 2")
        if gyro_true.shape != (n, 3) or accel_true.shape != (n, 3):
            raise ValueError(f"gyro_true and accel_true must have shape ({n}, 3), got "
                             f"{gyro_true.shape} and {accel_true.shape}")
        dt = np.diff(t)
        if np.any(dt <= 0):
            raise ValueError("simulate needs strictly increasing t")
        dt_mean = (t[-1] - t[0]) / (n - 1)
        constant_dt = np.ptp(dt) <= _DT_RTOL * dt_mean
        dt_k = np.concatenate([dt[:1], dt])[:, None]  # interval of each sample, (n, 1)
        streams = dict(zip(_STREAMS, _spawn(seed, rng, len(_STREAMS))))

        draws = streams["turn_on"].standard_normal(6)
        gyro_turn_on = self.gyro_turn_on_std * draws[:3]
        accel_turn_on = self.accel_turn_on_std * draws[3:]
        gyro_const = np.broadcast_to(self.gyro_bias + gyro_turn_on, (n, 3))
        accel_const = np.broadcast_to(self.accel_bias + accel_turn_on, (n, 3))

        gyro_white = _white(streams["gyro_white"], self.arw, dt_k)
        accel_white = _white(streams["accel_white"], self.vrw, dt_k)
        gyro_rw = _random_walk(streams["gyro_rw"], self.gyro_rrw, dt_k)
        accel_rw = _random_walk(streams["accel_rw"], self.accel_rrw, dt_k)
        dt_gm = dt_mean if constant_dt else dt
        gyro_gm = _gauss_markov(streams["gyro_gm"], self.gyro_gm_std, self.gyro_gm_tau, n, dt_gm)
        accel_gm = _gauss_markov(streams["accel_gm"], self.accel_gm_std, self.accel_gm_tau, n,
                                 dt_gm)

        eye = np.eye(3)
        gyro_meas = (gyro_true @ (eye + self.gyro_scale).T + gyro_const + gyro_rw + gyro_gm
                     + gyro_white)
        accel_meas = (accel_true @ (eye + self.accel_scale).T + accel_const + accel_rw
                      + accel_gm + accel_white)
        errors = ImuErrors(
            t=_readonly(t.copy()),
            gyro_const=gyro_const, accel_const=accel_const,
            gyro_turn_on=_readonly(gyro_turn_on), accel_turn_on=_readonly(accel_turn_on),
            gyro_rw=_readonly(gyro_rw), accel_rw=_readonly(accel_rw),
            gyro_gm=_readonly(gyro_gm), accel_gm=_readonly(accel_gm),
            gyro_white=_readonly(gyro_white), accel_white=_readonly(accel_white),
            gyro_scale=self.gyro_scale, accel_scale=self.accel_scale,
        )
        return gyro_meas, accel_meas, errors

    def compensate(self, gyro_meas, accel_meas, gyro_bias_est, accel_bias_est):
        """Remove estimated biases and the calibrated scale: ``(I + S)^-1 (meas - bias)``.

        Parameters
        ----------
        gyro_meas, accel_meas : array_like, shape (3,) or (n, 3)
            Measured rate (rad/s) and specific force (m/s^2).
        gyro_bias_est, accel_bias_est : array_like, shape (3,) or (n, 3)
            The total bias estimates (constant plus random walk plus Gauss-Markov).

        Returns
        -------
        gyro, accel : ndarray, the shape of the measurements
        """
        gyro = np.asarray(gyro_meas, dtype=float) - np.asarray(gyro_bias_est, dtype=float)
        accel = np.asarray(accel_meas, dtype=float) - np.asarray(accel_bias_est, dtype=float)
        return _unscale(self.gyro_scale, gyro), _unscale(self.accel_scale, accel)


# --------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------

def _spawn(seed, rng, count):
    """``count`` independent generators from a seed or from a generator."""
    if rng is not None:
        if seed is not None:
            raise ValueError("give seed or rng, not both")
        return rng.spawn(count)
    seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return [np.random.default_rng(s) for s in seq.spawn(count)]


def _white(gen, density, dt_k):
    """Interval means of white noise of the given density.

    ``sigma = density / sqrt(dt)``.
    """
    n = dt_k.shape[0]
    if not np.any(density):
        return np.zeros((n, 3))
    return gen.standard_normal((n, 3)) * (density / np.sqrt(dt_k))


def _random_walk(gen, density, dt_k):
    """Random walk from 0 at sample 0, increments ``density * sqrt(dt)``."""
    n = dt_k.shape[0]
    out = np.zeros((n, 3))
    if np.any(density) and n > 1:
        steps = gen.standard_normal((n - 1, 3)) * (density * np.sqrt(dt_k[1:]))
        np.cumsum(steps, axis=0, out=out[1:])
    return out


def _gauss_markov(gen, std, tau, n, dt):
    """Stationary first-order Gauss-Markov, exact discretization.

    ``dt`` is a float (constant step: one ``lfilter`` per axis) or the (n-1,) intervals
    (a loop over samples, vectorized over the axes).
    """
    out = np.zeros((n, 3))
    if not np.any(std):
        return out
    noise = gen.standard_normal((n, 3))
    if np.ndim(dt) == 0:
        import scipy.signal    # (here: a node that never simulates need not load it, 1 s)
        a = np.exp(-dt / tau)
        drive = std * np.sqrt(-np.expm1(-2.0 * dt / tau))
        for j in range(3):
            u = noise[:, j] * drive[j]
            u[0] = std[j] * noise[0, j]
            out[:, j] = scipy.signal.lfilter([1.0], [1.0, -a[j]], u)
        return out
    a = np.exp(-dt[:, None] / tau)
    drive = std * np.sqrt(-np.expm1(-2.0 * dt[:, None] / tau))
    out[0] = std * noise[0]
    for k in range(1, n):
        out[k] = a[k - 1] * out[k - 1] + drive[k - 1] * noise[k]
    return out


def _unscale(scale, x):
    if not np.any(scale):
        return x
    return np.linalg.solve(np.eye(3) + scale, x.T).T if x.ndim > 1 else np.linalg.solve(
        np.eye(3) + scale, x)
