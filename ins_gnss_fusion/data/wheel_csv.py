"""Reader of wheel odometer text files (speed, yaw rate) with a user's column map.

The file is delimited text, one sample a row. The map is a small dict (YAML or JSON), e.g.::

    {"time": {"column": 0, "unit": "s", "offset": 0.0},
     "speed": {"column": 1, "unit": "m/s"},
     "yaw_rate": {"column": 2, "unit": "deg/s", "about": "up"},
     "header_lines": 1, "delimiter": ","}

Columns count from 0. Units: time ``s``, ``ms``, ``us``, ``ns`` (then ``offset``, s, added),
as for the IMU (:mod:`.imu_csv`); speed ``m/s``, ``km/h`` or ``mph`` (forward, negative when
reversing); yaw rate ``rad/s`` or ``deg/s``, ``about`` ``up`` (REP-103, a base driver's
``angular.z``) or ``down``. ``yaw_rate`` is optional. The result is in SI, the yaw rate about
down (the core's FRD sign), as :class:`~.bag_write.WheelSeries` takes it.
"""
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .imu_csv import _TIME_UNITS

__all__ = ["WheelColumns", "read_wheel_csv", "load_wheel_columns"]

_SPEED_UNITS = {"m/s": 1.0, "km/h": 1.0 / 3.6, "mph": 0.44704}
_RATE_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0}


@dataclass(frozen=True)
class WheelColumns:
    """Where the odometer's values are in each row, and their units (module docstring)."""

    time: int = 0
    speed: int = 1
    yaw_rate: int | None = None
    time_unit: str = "s"
    time_offset: float = 0.0
    speed_unit: str = "m/s"
    yaw_rate_unit: str = "rad/s"
    yaw_rate_about: str = "up"
    header_lines: int = 0
    delimiter: str = ","

    def __post_init__(self):
        for name, value, units in (("time", self.time_unit, _TIME_UNITS),
                                   ("speed", self.speed_unit, _SPEED_UNITS),
                                   ("yaw_rate", self.yaw_rate_unit, _RATE_UNITS)):
            if value not in units:
                raise ValueError(f"{name} unit {value!r}: one of {sorted(units)}")
        if self.yaw_rate_about not in ("up", "down"):
            raise ValueError(f"yaw_rate about {self.yaw_rate_about!r}: 'up' or 'down'")
        columns = [self.time, self.speed] + ([] if self.yaw_rate is None else [self.yaw_rate])
        if any(not isinstance(c, (int, np.integer)) or isinstance(c, bool) or c < 0
               for c in columns):
            raise ValueError(f"columns must be integers >= 0, got {columns}")
        if len(set(columns)) != len(columns):
            raise ValueError(f"a column is given twice: {columns}")

    @classmethod
    def from_dict(cls, spec):
        """The map from its dict form (module docstring); ValueError names what is wrong."""
        if not isinstance(spec, dict):
            raise ValueError("the wheel column map must be a mapping")
        unknown = sorted(set(spec) - {"time", "speed", "yaw_rate", "header_lines",
                                      "delimiter"})
        if unknown:
            raise ValueError(f"wheel column map: unknown key(s) {', '.join(unknown)}")
        try:
            time, speed = dict(spec.get("time", {})), dict(spec["speed"])
            rate = spec.get("yaw_rate")
            rate = None if rate is None else dict(rate)
            return cls(time=time.get("column", 0), speed=speed["column"],
                       yaw_rate=None if rate is None else rate["column"],
                       time_unit=time.get("unit", "s"),
                       time_offset=float(time.get("offset", 0.0)),
                       speed_unit=speed.get("unit", "m/s"),
                       yaw_rate_unit=(rate or {}).get("unit", "rad/s"),
                       yaw_rate_about=(rate or {}).get("about", "up"),
                       header_lines=int(spec.get("header_lines", 0)),
                       delimiter=str(spec.get("delimiter", ",")))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"wheel column map: {exc} missing or malformed "
                             f"(speed needs a column)") from None


def load_wheel_columns(path_or_dict) -> WheelColumns:
    """The map from a dict, a WheelColumns, or a YAML / JSON file holding it."""
    if isinstance(path_or_dict, WheelColumns):
        return path_or_dict
    if isinstance(path_or_dict, dict):
        return WheelColumns.from_dict(path_or_dict)
    import json
    import yaml
    path = Path(path_or_dict)
    if not path.is_file():
        raise ValueError(f"{path}: no such wheel column map")
    text = path.read_text(encoding="utf-8")
    spec = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    return WheelColumns.from_dict(spec)


def read_wheel_csv(path, columns) -> dict:
    """The odometer's samples: ``t`` s, ``speed`` m/s, ``yaw_rate`` rad/s about down.

    ``yaw_rate`` is None without its column. ValueError for a missing file, a row that is
    not numbers (its line), no rows, or stamps that do not increase.
    """
    cols = load_wheel_columns(columns)
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such wheel odometry file")
    use = [cols.time, cols.speed] + ([] if cols.yaw_rate is None else [cols.yaw_rate])
    delimiter = None if cols.delimiter.strip() in ("", "whitespace") else cols.delimiter
    try:
        data = np.loadtxt(path, delimiter=delimiter, skiprows=cols.header_lines,
                          usecols=use, ndmin=2, comments="#")
    except (ValueError, IndexError) as exc:
        raise ValueError(f"{path}: not a table of numbers in columns {use} after "
                         f"{cols.header_lines} header lines ({exc})") from None
    if data.shape[0] == 0:
        raise ValueError(f"{path}: no data rows after {cols.header_lines} header lines")
    t = data[:, 0] * _TIME_UNITS[cols.time_unit] + cols.time_offset
    back = np.flatnonzero(np.diff(t) <= 0.0)
    if back.size:
        raise ValueError(f"{path}: the stamps do not increase at row {int(back[0]) + 2} of "
                         f"the data ({back.size} such rows)")
    speed = data[:, 1] * _SPEED_UNITS[cols.speed_unit]
    rate = None
    if cols.yaw_rate is not None:
        rate = data[:, 2] * _RATE_UNITS[cols.yaw_rate_unit]
        if cols.yaw_rate_about == "up":
            rate = -rate
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(speed))):
        raise ValueError(f"{path}: a stamp or a speed is not finite")
    return {"t": t, "speed": speed, "yaw_rate": rate}
