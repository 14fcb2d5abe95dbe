"""Reader of IMU text files with a column map and units from the user.

The file is delimited text. The map is a small dict (from YAML or the command line), for example
the walk_0827 file::

    {"time": {"column": 0, "unit": "s", "offset": 0.0},
     "gyro": {"columns": [4, 5, 6], "unit": "rad/s"},
     "accel": {"columns": [1, 2, 3], "unit": "g"},
     "header_lines": 0, "delimiter": ","}

Columns count from 0; ``delimiter`` ``" "`` or ``"whitespace"`` splits at any whitespace.
Units: time ``s``, ``ms``, ``us``, ``ns`` (then ``offset``, s, is added);
gyro ``rad/s`` or ``deg/s``; accelerometer ``m/s^2`` or ``g`` (times ``g_value``, default the
standard 9.80665 m/s^2). The result is in SI and in the file's own sensor axes: the mounting
(sensor to body) is a separate step.

Sample quality is reported, nothing is dropped: repeated samples (a logger's sample-and-hold,
a row whose six sensor values equal the previous row's) and stamps that do not increase.
"""
from dataclasses import dataclass, field
from pathlib import Path
from typing import Tuple

import numpy as np

__all__ = ["ImuColumns", "ImuRecord", "SampleReport", "read_imu_csv", "sample_report"]

STANDARD_GRAVITY = 9.80665
_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_GYRO_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0}
_ACCEL_UNITS = ("m/s^2", "g")


@dataclass(frozen=True)
class ImuColumns:
    """Where the IMU's values are in each row, and their units (module docstring)."""

    time: int = 0
    gyro: Tuple[int, int, int] = (1, 2, 3)
    accel: Tuple[int, int, int] = (4, 5, 6)
    time_unit: str = "s"
    time_offset: float = 0.0
    gyro_unit: str = "rad/s"
    accel_unit: str = "m/s^2"
    g_value: float = STANDARD_GRAVITY
    header_lines: int = 0
    delimiter: str = ","

    def __post_init__(self):
        if self.time_unit not in _TIME_UNITS:
            raise ValueError(f"time unit {self.time_unit!r}: one of {sorted(_TIME_UNITS)}")
        if self.gyro_unit not in _GYRO_UNITS:
            raise ValueError(f"gyro unit {self.gyro_unit!r}: one of {sorted(_GYRO_UNITS)}")
        if self.accel_unit not in _ACCEL_UNITS:
            raise ValueError(f"accel unit {self.accel_unit!r}: one of {list(_ACCEL_UNITS)}")
        columns = [self.time, *self.gyro, *self.accel]
        if len(self.gyro) != 3 or len(self.accel) != 3:
            raise ValueError("gyro and accel need 3 columns each")
        if any(not isinstance(c, (int, np.integer)) or c < 0 for c in columns):
            raise ValueError(f"columns must be integers >= 0, got {columns}")
        if len(set(columns)) != len(columns):
            raise ValueError(f"a column is used twice: {columns}")
        if self.header_lines < 0 or not self.g_value > 0.0:
            raise ValueError("header_lines must be >= 0 and g_value > 0")

    @classmethod
    def from_dict(cls, spec):
        """From the dict form of the module docstring; unknown keys are refused."""
        spec = dict(spec)
        known = {"time", "gyro", "accel", "header_lines", "delimiter", "g_value"}
        unknown = set(spec) - known
        if unknown:
            raise ValueError(f"unknown IMU column map keys {sorted(unknown)}; "
                             f"known {sorted(known)}")
        time = dict(spec.get("time", {}))
        gyro = dict(spec.get("gyro", {}))
        accel = dict(spec.get("accel", {}))
        default = cls()
        return cls(time=int(time.get("column", default.time)),
                   time_unit=time.get("unit", default.time_unit),
                   time_offset=float(time.get("offset", 0.0)),
                   gyro=tuple(int(c) for c in gyro.get("columns", default.gyro)),
                   gyro_unit=gyro.get("unit", default.gyro_unit),
                   accel=tuple(int(c) for c in accel.get("columns", default.accel)),
                   accel_unit=accel.get("unit", default.accel_unit),
                   g_value=float(spec.get("g_value", STANDARD_GRAVITY)),
                   header_lines=int(spec.get("header_lines", 0)),
                   delimiter=spec.get("delimiter", ","))

    def to_dict(self):
        """The dict form (inverse of :meth:`ImuColumns.from_dict`)."""
        return {"time": {"column": self.time, "unit": self.time_unit, "offset": self.time_offset},
                "gyro": {"columns": list(self.gyro), "unit": self.gyro_unit},
                "accel": {"columns": list(self.accel), "unit": self.accel_unit},
                "g_value": self.g_value, "header_lines": self.header_lines,
                "delimiter": self.delimiter}


@dataclass(frozen=True)
class SampleReport:
    """Sample quality of an IMU record of ``n`` samples.

    Attributes
    ----------
    repeated : ndarray of bool, shape (n,)
        True where all six sensor values equal the previous sample's (sample-and-hold).
    non_monotonic : ndarray of bool, shape (n,)
        True where the stamp is not later than the previous one.
    dt_median, dt_max : float
        Median and largest positive stamp interval, s (nan below 2 samples).
    rate : float
        Mean rate over the record, Hz: ``(n - 1) / (t[-1] - t[0])``.
    gaps : int
        Intervals longer than 1.5 ``dt_median``.
    """

    repeated: np.ndarray
    non_monotonic: np.ndarray
    dt_median: float
    dt_max: float
    rate: float
    gaps: int

    @property
    def n_repeated(self):
        return int(np.count_nonzero(self.repeated))

    @property
    def n_non_monotonic(self):
        return int(np.count_nonzero(self.non_monotonic))

    def summary(self):
        """One line for logs and reports."""
        return (f"{self.repeated.size} samples, {self.rate:.2f} Hz mean, dt median "
                f"{self.dt_median * 1e3:.2f} ms, max {self.dt_max * 1e3:.2f} ms, {self.gaps} "
                f"gaps > 1.5 dt, {self.n_repeated} repeated, {self.n_non_monotonic} "
                "non-increasing stamps")


@dataclass(frozen=True)
class ImuRecord:
    """IMU samples in SI, sensor axes, and their :class:`SampleReport`.

    ``t`` (n,) s, ``gyro`` (n, 3) rad/s, ``accel`` (n, 3) m/s^2 (specific force).
    """

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    report: SampleReport = field(repr=False)


def sample_report(t, gyro, accel):
    """Repeated samples, non-increasing stamps, rate and gaps of a record.

    Parameters
    ----------
    t : array_like, shape (n,)
        Stamps, s.
    gyro, accel : array_like, shape (n, 3)
        Sensor values (any unit: only equality is used).

    Returns
    -------
    SampleReport
    """
    t = np.asarray(t, dtype=float)
    values = np.hstack([np.asarray(gyro, dtype=float), np.asarray(accel, dtype=float)])
    repeated = np.zeros(t.size, dtype=bool)
    non_monotonic = np.zeros(t.size, dtype=bool)
    dt_median = dt_max = rate = np.nan
    gaps = 0
    if t.size >= 2:
        repeated[1:] = np.all(values[1:] == values[:-1], axis=1)
        dt = np.diff(t)
        non_monotonic[1:] = dt <= 0.0
        positive = dt[dt > 0.0]
        if positive.size:
            dt_median, dt_max = float(np.median(positive)), float(positive.max())
            gaps = int(np.count_nonzero(positive > 1.5 * dt_median))
        if t[-1] > t[0]:
            rate = (t.size - 1) / (t[-1] - t[0])
    return SampleReport(repeated=repeated, non_monotonic=non_monotonic, dt_median=dt_median,
                        dt_max=dt_max, rate=float(rate), gaps=gaps)


def read_imu_csv(path, columns):
    """Read an IMU text file with a column map.

    Parameters
    ----------
    path : str or Path
    columns : ImuColumns or dict
        The column map (dict form: module docstring).

    Returns
    -------
    ImuRecord

    Raises
    ------
    ValueError
        A row with too few fields or a field that is not a number (naming line and column),
        or no data rows.
    """
    if not isinstance(columns, ImuColumns):
        columns = ImuColumns.from_dict(columns)
    path = Path(path)
    use = [columns.time, *columns.gyro, *columns.accel]
    try:
        data = np.loadtxt(path, delimiter=_delimiter(columns), skiprows=columns.header_lines,
                          usecols=use, ndmin=2, comments="#")
    except (ValueError, IndexError):
        data = _parse_slowly(path, columns, use)    # to name the line and column at fault
    if data.shape[0] == 0:
        raise ValueError(f"{path}: no data rows after {columns.header_lines} header lines")
    t = data[:, 0] * _TIME_UNITS[columns.time_unit] + columns.time_offset
    gyro = data[:, 1:4] * _GYRO_UNITS[columns.gyro_unit]
    accel = data[:, 4:7] * (columns.g_value if columns.accel_unit == "g" else 1.0)
    return ImuRecord(t=t, gyro=gyro, accel=accel, report=sample_report(t, gyro, accel))


def _delimiter(columns):
    """The field separator; ``None`` (any whitespace) for ``" "`` or ``"whitespace"``."""
    return None if columns.delimiter.strip() in ("", "whitespace") else columns.delimiter


def _parse_slowly(path, columns, use):
    """Line-by-line parse of the used columns, shape (rows, 7).

    Raises at the first bad field.
    """
    names = ["time", "gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z"]
    rows = []
    with Path(path).open("r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            text = line.split("#", 1)[0].strip()
            if lineno <= columns.header_lines or not text:
                continue
            fields = [s.strip() for s in text.split(_delimiter(columns))]
            row = []
            for name, col in zip(names, use):
                if col >= len(fields):
                    raise ValueError(f"{path}:{lineno}: {len(fields)} fields, column {col} "
                                     f"({name}) is missing")
                try:
                    row.append(float(fields[col]))
                except ValueError:
                    raise ValueError(f"{path}:{lineno}: column {col} ({name}): cannot read "
                                     f"{fields[col]!r} as a number") from None
            rows.append(row)
    return np.asarray(rows, dtype=float).reshape(-1, 7)
