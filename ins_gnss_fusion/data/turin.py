"""Loader of the Turin dataset (SBG Ekinox drive) in NaveGo's ``.mat`` format.

The dataset (``bags/turin/``, see its ``NOTICE.md``) holds two MATLAB files, and a third may be
given:

``ekinox_gnss.mat``
    struct ``ekinox_gnss``: the real 5 Hz GNSS fixes (:class:`GnssData`).
``ref.mat``
    struct ``ref``: the 1 Hz post-processed reference trajectory (:class:`Reference`).
``ekinox_imu.mat`` (not bundled)
    struct ``ekinox_imu``: the raw 200 Hz IMU and the sensor parameters (:class:`ImuData`,
    :class:`EkinoxParams`). Without it, callers synthesize an IMU from ``ref`` with the
    parameters :data:`EKINOX`; :attr:`ImuData.synthesized` says which of the two was used.

Every loader validates what it reads and raises :class:`DatasetError` (a ``ValueError``) with
one line naming the file and what is wrong: missing or unreadable file, not a MAT file,
truncated, missing struct or field, inconsistent shapes, non-finite values, latitude or
longitude out of range (degrees instead of radians), implausible height, time not strictly
increasing, implausible IMU rates, non-positive frequency.

Units are SI and angles radians throughout (see :mod:`ins_gnss_fusion.core`); the body
frame of the IMU is x forward, y right, z down (FRD). Arrays in the returned objects are
read-only.
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import scipy.io

__all__ = [
    "DatasetError",
    "GnssData",
    "Reference",
    "ImuData",
    "EkinoxParams",
    "EKINOX",
    "TurinDataset",
    "GNSS_FILE",
    "REF_FILE",
    "IMU_FILE",
    "GNSS_SHA256",
    "REF_SHA256",
    "ORIGINAL_IMU_SHA256",
    "load_gnss",
    "load_reference",
    "load_imu",
    "load_imu_and_params",
    "load_dataset",
    "sha256_file",
]

#: File names inside the dataset directory.
GNSS_FILE = "ekinox_gnss.mat"
REF_FILE = "ref.mat"
IMU_FILE = "ekinox_imu.mat"

#: SHA-256 of the files as published in NaveGo (commit 550d906), from NOTICE.md.
GNSS_SHA256 = "13f8a2611ad6df24cb875593dac00702b31cb9125e69eb6ebd9b2c276a9bcd9c"
REF_SHA256 = "a1e68052b4126c1af2f93deb44a4301ab54ef0693310d59e523a37a2732dbfab"
ORIGINAL_IMU_SHA256 = "b49466ed36c5b7de343e555ecd5822ce0cc47896911224d23ee6226f0ef526c5"

#: Plausibility limits applied by the loaders.
HEIGHT_LIMITS_M = (-1000.0, 10000.0)
MAX_GYRO_RAD_S = 50.0
MAX_ACCEL_M_S2 = 500.0
#: Euler angles beyond this magnitude (rad) are taken as degrees or garbage.
MAX_EULER_RAD = 2.0 * np.pi + 1e-6


class DatasetError(ValueError):
    """A dataset file is missing, unreadable or does not hold what it should.

    The message is one line: the file name and what is wrong with it.
    """


# --------------------------------------------------------------------------------------
# Data containers
# --------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class GnssData:
    """GNSS fixes (struct ``ekinox_gnss``), n epochs.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Time of each fix, s (GPS time of week), strictly increasing.
    lat, lon : ndarray, shape (n,)
        Geodetic latitude and longitude, rad.
    h : ndarray, shape (n,)
        Ellipsoidal height, m.
    vel_n : ndarray, shape (n, 3)
        Velocity in NED, m/s.
    std_pos_ned : ndarray, shape (3,)
        One-sigma position error north, east, down, m (NaveGo's ``stdm``).
    std_vel_ned : ndarray, shape (3,)
        One-sigma velocity error north, east, down, m/s (``stdv``).
    lever_arm_b : ndarray, shape (3,)
        Antenna position relative to the IMU in the body frame (FRD), m (``larm``).
    freq : float
        Nominal fix rate, Hz.
    """

    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    vel_n: np.ndarray
    std_pos_ned: np.ndarray
    std_vel_ned: np.ndarray
    lever_arm_b: np.ndarray
    freq: float

    @property
    def llh(self) -> np.ndarray:
        """Latitude (rad), longitude (rad), height (m) stacked, shape (n, 3)."""
        return np.column_stack((self.lat, self.lon, self.h))

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class Reference:
    """Reference trajectory (struct ``ref``), n epochs.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Time, s (GPS time of week), strictly increasing.
    lat, lon : ndarray, shape (n,)
        Geodetic latitude and longitude, rad.
    h : ndarray, shape (n,)
        Ellipsoidal height, m.
    vel_n : ndarray, shape (n, 3)
        Velocity in NED, m/s. (Not the derivative of the positions: see NOTICE.md.)
    roll, pitch, yaw : ndarray, shape (n,)
        Attitude of the body (FRD) w.r.t. NED, ZYX order, rad.
    """

    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    vel_n: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray

    @property
    def euler(self) -> np.ndarray:
        """Roll, pitch, yaw stacked, rad, shape (n, 3)."""
        return np.column_stack((self.roll, self.pitch, self.yaw))

    @property
    def llh(self) -> np.ndarray:
        """Latitude (rad), longitude (rad), height (m) stacked, shape (n, 3)."""
        return np.column_stack((self.lat, self.lon, self.h))

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True, eq=False)
class ImuData:
    """Inertial measurements, n samples, real (from a file) or synthesized.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Sample times, s (same time base as the GNSS), strictly increasing.
    gyro : ndarray, shape (n, 3)
        Angular rate of the body w.r.t. inertial space in the body frame (FRD), rad/s.
    accel : ndarray, shape (n, 3)
        Specific force in the body frame (FRD), m/s^2.
    freq : float
        Nominal sample rate, Hz.
    synthesized : bool
        True when made from the reference trajectory, False when read from a file.
    source : str
        The file path, or a description of how the data were synthesized.
    sha256 : str or None
        SHA-256 of the source file (None when synthesized).
    original : bool or None
        Whether the file is NaveGo's original ``ekinox_imu.mat``
        (``sha256 == ORIGINAL_IMU_SHA256``); None when synthesized.
    """

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    freq: float
    synthesized: bool
    source: str
    sha256: str | None = None
    original: bool | None = None

    def __len__(self) -> int:
        return len(self.t)


_PARAM_FIELDS = (
    "ini_align", "ini_align_err", "ab_sta", "gb_sta", "ab_dyn", "gb_dyn",
    "ab_corr", "gb_corr", "ab_psd", "gb_psd", "arw", "vrw",
)
#: Fields that must be >= 0 (standard deviations, PSDs), and > 0 (correlation times).
_NONNEGATIVE_PARAMS = ("ini_align_err", "ab_dyn", "gb_dyn", "ab_psd", "gb_psd", "arw", "vrw")
_POSITIVE_PARAMS = ("ab_corr", "gb_corr")


@dataclass(frozen=True, eq=False)
class EkinoxParams:
    """Sensor parameters of the Ekinox IMU as NaveGo stores them.

    Each has shape (3,), for x, y, z.

    Attributes
    ----------
    ini_align : ndarray
        Initial roll, pitch, yaw, rad.
    ini_align_err : ndarray
        One-sigma error of the initial roll, pitch, yaw, rad.
    ab_sta : ndarray
        Accelerometer static (constant) bias, m/s^2.
    gb_sta : ndarray
        Gyro static (constant) bias, rad/s.
    ab_dyn : ndarray
        Accelerometer bias instability (Gauss-Markov standard deviation), m/s^2.
    gb_dyn : ndarray
        Gyro bias instability (Gauss-Markov standard deviation), rad/s.
    ab_corr : ndarray
        Accelerometer bias correlation time, s.
    gb_corr : ndarray
        Gyro bias correlation time, s.
    ab_psd : ndarray
        NaveGo's accelerometer bias-driving noise, m/s^2/sqrt(Hz). Note: equals
        10 * ab_dyn * sqrt(ab_corr) in the Turin files, not sqrt(2 * ab_dyn^2 / ab_corr).
    gb_psd : ndarray
        NaveGo's gyro bias-driving noise, rad/s/sqrt(Hz) (same caveat).
    arw : ndarray
        Angle random walk, rad/s/sqrt(Hz).
    vrw : ndarray
        Velocity random walk, m/s^2/sqrt(Hz).
    """

    ini_align: np.ndarray
    ini_align_err: np.ndarray
    ab_sta: np.ndarray
    gb_sta: np.ndarray
    ab_dyn: np.ndarray
    gb_dyn: np.ndarray
    ab_corr: np.ndarray
    gb_corr: np.ndarray
    ab_psd: np.ndarray
    gb_psd: np.ndarray
    arw: np.ndarray
    vrw: np.ndarray

    def __post_init__(self) -> None:
        for name in _PARAM_FIELDS:
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != (3,):
                raise ValueError(f"EkinoxParams.{name} must have shape (3,), got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"EkinoxParams.{name} must be finite, got {value}")
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        for name in _NONNEGATIVE_PARAMS:
            if np.any(getattr(self, name) < 0):
                raise ValueError(f"EkinoxParams.{name} must be >= 0, got {getattr(self, name)}")
        for name in _POSITIVE_PARAMS:
            if np.any(getattr(self, name) <= 0):
                raise ValueError(f"EkinoxParams.{name} must be > 0, got {getattr(self, name)}")

    def as_dict(self) -> dict[str, np.ndarray]:
        """The parameters by NaveGo field name."""
        return {name: getattr(self, name) for name in _PARAM_FIELDS}

    def replace(self, **changes: Any) -> EkinoxParams:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


#: The Ekinox parameters of NaveGo's ``ekinox_imu.mat``, exactly as written in NOTICE.md.
EKINOX = EkinoxParams(
    ini_align=[0.006840084965, -0.04178758052, 1.223425086],
    ini_align_err=[0.00872664626, 0.00872664626, 0.01745329252],
    ab_sta=[0.0001610829102, -0.02400545846, 0.003793076128],
    gb_sta=[-0.0002451067395, 0.0001230132793, -2.216165166e-05],
    ab_dyn=[8.372563992e-05, 6.734755839e-05, 7.37884321e-05],
    gb_dyn=[8.098801409e-06, 7.102175582e-06, 9.847034547e-06],
    ab_corr=[0.5, 2, 1],
    gb_corr=[10, 10, 10],
    ab_psd=[0.0005920296775, 0.0009524383047, 0.000737884321],
    gb_psd=[0.0002561065877, 0.0002245905118, 0.0003113905737],
    arw=[0.0001575177769, 0.000160369576, 0.0001805521527],
    vrw=[0.0001907273207, 0.0001880219407, 0.0001938775439],
)


@dataclass(frozen=True, eq=False)
class TurinDataset:
    """The loaded dataset.

    Attributes
    ----------
    gnss : GnssData
        The real GNSS fixes.
    ref : Reference
        The reference trajectory.
    imu : ImuData or None
        The IMU read from ``imu_path`` when one was given, else None (synthesize it).
    params : EkinoxParams
        Sensor parameters: from the IMU file's fields where present, else :data:`EKINOX`.
    directory : Path
        The dataset directory.
    """

    gnss: GnssData
    ref: Reference
    imu: ImuData | None
    params: EkinoxParams
    directory: Path

    def checksums(self) -> dict[str, bool]:
        """Whether each bundled file matches its published SHA-256 (read now).

        Returns ``{"ekinox_gnss.mat": bool, "ref.mat": bool}`` plus ``"ekinox_imu.mat"``
        when an IMU file was loaded. Informational: nothing else depends on it.
        """
        result = {
            GNSS_FILE: _sha256_or_none(self.directory / GNSS_FILE) == GNSS_SHA256,
            REF_FILE: _sha256_or_none(self.directory / REF_FILE) == REF_SHA256,
        }
        if self.imu is not None and not self.imu.synthesized:
            result[IMU_FILE] = bool(self.imu.original)
        return result

    def checksums_ok(self) -> bool:
        """True when ``ekinox_gnss.mat`` and ``ref.mat`` are the published files."""
        sums = self.checksums()
        return sums[GNSS_FILE] and sums[REF_FILE]


# --------------------------------------------------------------------------------------
# Public loaders
# --------------------------------------------------------------------------------------

def sha256_file(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes as a lower-case hex string."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_gnss(path: str | os.PathLike) -> GnssData:
    """Load and validate the GNSS fixes of ``ekinox_gnss.mat``.

    Parameters
    ----------
    path : path-like
        A MAT file holding struct ``ekinox_gnss`` with fields ``t, lat, lon, h, vel, stdm,
        stdv, larm, freq``.

    Returns
    -------
    GnssData

    Raises
    ------
    DatasetError
        When the file cannot be read or does not hold valid fixes.
    """
    mat, _ = _read_mat(path)
    where = _Where(path, "ekinox_gnss")
    struct = _struct(mat, where)
    t = _time(struct, "t", where)
    n = t.size
    lat, lon, h = _position(struct, n, where)
    vel = _array(struct, "vel", where, (n, 3))
    std_pos = _array(struct, "stdm", where, (3,))
    std_vel = _array(struct, "stdv", where, (3,))
    for name, value in (("stdm", std_pos), ("stdv", std_vel)):
        if np.any(value <= 0):
            raise where.error(f"field '{name}' must be positive, got {value.tolist()}")
    larm = _array(struct, "larm", where, (3,))
    freq = _freq(struct, where)
    return GnssData(t=t, lat=lat, lon=lon, h=h, vel_n=vel, std_pos_ned=std_pos,
                    std_vel_ned=std_vel, lever_arm_b=larm, freq=freq)


def load_reference(path: str | os.PathLike) -> Reference:
    """Load and validate the reference trajectory of ``ref.mat``.

    Parameters
    ----------
    path : path-like
        A MAT file holding struct ``ref`` with fields ``t, lat, lon, h, vel, roll, pitch,
        yaw`` (others are ignored).

    Returns
    -------
    Reference

    Raises
    ------
    DatasetError
        When the file cannot be read or does not hold a valid trajectory.
    """
    mat, _ = _read_mat(path)
    where = _Where(path, "ref")
    struct = _struct(mat, where)
    t = _time(struct, "t", where)
    n = t.size
    lat, lon, h = _position(struct, n, where)
    vel = _array(struct, "vel", where, (n, 3))
    angles = {}
    for name in ("roll", "pitch", "yaw"):
        value = _array(struct, name, where, (n,))
        if np.any(np.abs(value) > MAX_EULER_RAD):
            raise where.error(f"field '{name}' exceeds 2*pi in magnitude "
                              f"(max {np.max(np.abs(value)):.6g}); expected radians, "
                              f"not degrees")
        angles[name] = value
    return Reference(t=t, lat=lat, lon=lon, h=h, vel_n=vel, **angles)


def load_imu(path: str | os.PathLike) -> ImuData:
    """Load and validate a NaveGo-format IMU file (struct ``ekinox_imu``).

    Parameters
    ----------
    path : path-like
        A MAT file holding struct ``ekinox_imu`` with fields ``t`` (n,), ``wb`` (n, 3) rad/s,
        ``fb`` (n, 3) m/s^2 in the body frame FRD, and ``freq``.

    Returns
    -------
    ImuData
        With ``synthesized=False``, ``source`` the path, its ``sha256`` and ``original``
        telling whether it is NaveGo's original file.

    Raises
    ------
    DatasetError
        When the file cannot be read or does not hold valid measurements.

    See Also
    --------
    load_imu_and_params : the same, with the sensor parameters stored in the file.
    """
    return load_imu_and_params(path)[0]


def load_imu_and_params(path: str | os.PathLike) -> tuple[ImuData, EkinoxParams]:
    """Load a NaveGo-format IMU file and the sensor parameters it holds.

    Each parameter of :class:`EkinoxParams` comes from the struct field of the same name
    when present, else from :data:`EKINOX`.

    Returns
    -------
    imu : ImuData
    params : EkinoxParams

    Raises
    ------
    DatasetError
        When the file cannot be read or holds invalid measurements or parameters.
    """
    mat, digest = _read_mat(path)
    where = _Where(path, "ekinox_imu")
    struct = _struct(mat, where)
    t = _time(struct, "t", where)
    n = t.size
    gyro = _array(struct, "wb", where, (n, 3))
    accel = _array(struct, "fb", where, (n, 3))
    for name, value, limit, unit in (("wb", gyro, MAX_GYRO_RAD_S, "rad/s"),
                                     ("fb", accel, MAX_ACCEL_M_S2, "m/s^2")):
        peak = float(np.max(np.abs(value))) if value.size else 0.0
        if peak >= limit:
            raise where.error(f"field '{name}' reaches {peak:.6g} {unit}, beyond the "
                              f"plausible {limit:g} {unit}")
    freq = _freq(struct, where)
    imu = ImuData(t=t, gyro=gyro, accel=accel, freq=freq, synthesized=False,
                  source=os.fspath(path), sha256=digest,
                  original=digest == ORIGINAL_IMU_SHA256)

    values = {}
    for name in _PARAM_FIELDS:
        if _has_field(struct, name):
            values[name] = _array(struct, name, where, (3,))
    try:
        params = EKINOX.replace(**values)
    except ValueError as exc:
        raise where.error(str(exc)) from None
    return imu, params


def load_dataset(directory: str | os.PathLike = "bags/turin",
                 imu_path: str | os.PathLike | None = None) -> TurinDataset:
    """Load the Turin dataset from a directory.

    Parameters
    ----------
    directory : path-like
        Holds ``ekinox_gnss.mat`` and ``ref.mat``.
    imu_path : path-like, optional
        A NaveGo-format ``ekinox_imu.mat``. Without it, ``imu`` is None and ``params`` is
        :data:`EKINOX` (the caller synthesizes the IMU). It is never looked up implicitly.

    Returns
    -------
    TurinDataset

    Raises
    ------
    DatasetError
        When the directory or a file is missing or invalid.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise DatasetError(f"{os.fspath(directory)}: dataset directory not found")
    gnss = load_gnss(directory / GNSS_FILE)
    ref = load_reference(directory / REF_FILE)
    if imu_path is None:
        imu, params = None, EKINOX
    else:
        imu, params = load_imu_and_params(imu_path)
    return TurinDataset(gnss=gnss, ref=ref, imu=imu, params=params, directory=directory)


# --------------------------------------------------------------------------------------
# Reading and validation helpers
# --------------------------------------------------------------------------------------

class _Where:
    """The file and struct being read, to word error messages."""

    def __init__(self, path: str | os.PathLike, struct: str) -> None:
        self.path = os.fspath(path)
        self.struct = struct

    def error(self, what: str) -> DatasetError:
        return DatasetError(f"{self.path}: struct '{self.struct}': {what}")


def _sha256_or_none(path: Path) -> str | None:
    try:
        return sha256_file(path)
    except OSError:
        return None


def _read_mat(path: str | os.PathLike) -> tuple[dict, str]:
    """Read a MAT file; return its variables and the SHA-256 of its bytes."""
    name = os.fspath(path)
    if not os.path.exists(name):
        raise DatasetError(f"{name}: file not found")
    if not os.path.isfile(name):
        raise DatasetError(f"{name}: not a regular file")
    try:
        with open(name, "rb") as stream:
            data = stream.read()
    except OSError as exc:
        raise DatasetError(f"{name}: cannot read: {exc.strerror or exc}") from None
    if not data:
        raise DatasetError(f"{name}: empty file, not a MAT file")
    digest = hashlib.sha256(data).hexdigest()
    if data[:8] == b"\x89HDF\r\n\x1a\n" or data[512:520] == b"\x89HDF\r\n\x1a\n":
        raise DatasetError(f"{name}: MATLAB v7.3 (HDF5) file, not supported; "
                           f"save it with -v7")
    try:
        mat = scipy.io.loadmat(io.BytesIO(data), squeeze_me=True, struct_as_record=False)
    except NotImplementedError:
        raise DatasetError(f"{name}: MATLAB v7.3 (HDF5) file, not supported; "
                           f"save it with -v7") from None
    except Exception as exc:  # scipy raises many types on bad input: wrap them all
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DatasetError(f"{name}: not a readable MAT file (truncated or corrupt?): "
                           f"{detail}") from None
    return mat, digest


def _struct(mat: Mapping[str, Any], where: _Where) -> Any:
    if where.struct not in mat:
        found = sorted(k for k in mat if not k.startswith("__"))
        raise DatasetError(f"{where.path}: struct '{where.struct}' not found "
                           f"(variables: {', '.join(found) or 'none'})")
    struct = mat[where.struct]
    if not hasattr(struct, "_fieldnames"):
        raise DatasetError(f"{where.path}: variable '{where.struct}' is not a struct")
    return struct


def _has_field(struct: Any, name: str) -> bool:
    return name in getattr(struct, "_fieldnames", ())


def _array(struct: Any, name: str, where: _Where, shape: tuple[int, ...]) -> np.ndarray:
    """A finite float field of the given shape, read-only."""
    if not _has_field(struct, name):
        raise where.error(f"missing field '{name}'")
    try:
        value = np.array(getattr(struct, name), dtype=float)
    except (TypeError, ValueError):
        raise where.error(f"field '{name}' is not numeric") from None
    if value.shape != shape and value.size == int(np.prod(shape)) and value.ndim <= 1:
        value = value.reshape(shape)  # squeeze_me turns 1 x 3 into (3,) and 1 x 1 into ()
    if value.shape != shape:
        raise where.error(f"field '{name}' has shape {value.shape}, expected {shape}")
    if not np.all(np.isfinite(value)):
        bad = int(np.count_nonzero(~np.isfinite(value)))
        raise where.error(f"field '{name}' has {bad} non-finite value(s) (NaN or Inf)")
    value.flags.writeable = False
    return value


def _time(struct: Any, name: str, where: _Where) -> np.ndarray:
    if not _has_field(struct, name):
        raise where.error(f"missing field '{name}'")
    raw = np.atleast_1d(np.asarray(getattr(struct, name)))
    if raw.ndim != 1:
        raise where.error(f"field '{name}' has shape {raw.shape}, expected (n,)")
    if raw.size == 0:
        raise where.error(f"field '{name}' is empty")
    t = _array(struct, name, where, (raw.size,))
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise where.error(f"field '{name}' is not strictly increasing "
                          f"(t[{i}] = {t[i]!r}, t[{i + 1}] = {t[i + 1]!r})")
    return t


def _position(struct: Any, n: int, where: _Where) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lat = _array(struct, "lat", where, (n,))
    lon = _array(struct, "lon", where, (n,))
    h = _array(struct, "h", where, (n,))
    if np.any(np.abs(lat) > np.pi / 2):
        raise where.error(f"field 'lat' exceeds pi/2 in magnitude (max "
                          f"{np.max(np.abs(lat)):.6g}); expected radians, not degrees")
    if np.any(np.abs(lon) > np.pi):
        raise where.error(f"field 'lon' exceeds pi in magnitude (max "
                          f"{np.max(np.abs(lon)):.6g}); expected radians in [-pi, pi], "
                          f"not degrees")
    lo, hi = HEIGHT_LIMITS_M
    if np.any((h < lo) | (h > hi)):
        raise where.error(f"field 'h' outside [{lo:g}, {hi:g}] m (min {h.min():.6g}, "
                          f"max {h.max():.6g})")
    return lat, lon, h


def _freq(struct: Any, where: _Where) -> float:
    freq = float(_array(struct, "freq", where, ()))
    if freq <= 0:
        raise where.error(f"field 'freq' must be positive, got {freq!r}")
    return freq


def ekinox_model(params: EkinoxParams = EKINOX):
    """The filter's error model of the Ekinox (or of another NaveGo parameter set)."""
    from ..core.imu_model import ImuErrorModel
    return ImuErrorModel.from_navego(params)


#: the antenna lever arm of the Turin car in the IMU body frame (m, FRD): ``larm`` of gnss.mat
TURIN_LEVER_ARM = (0.0, 0.0, -0.219)
