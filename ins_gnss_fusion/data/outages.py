"""GNSS outage schedules: the simulated outages of the paper's experiment.

The paper's outages are those of its Fig. 7, 8 and table. A schedule is a list of outages, each a
start and a duration in seconds, and a time reference saying what the starts count from:

``first_imu``
    seconds after the first IMU sample (the paper's "200 s after the start");
``absolute``
    the data's own time base (GPS time of week for Turin), like the message stamps.

An outage covers the half-open interval ``[start, start + duration)``: GNSS is withheld
from its start up to, not including, its end. Outages are kept sorted by start; they may
touch but not overlap.

The file format (YAML, e.g. ``config/outages_paper.yaml``)::

    time_reference: first_imu   # or: absolute
    outages:                    # start and duration in seconds
      - {start: 200.0, duration: 60.0}
      - {start: 350.0, duration: 60.0}

``outages: []`` is a valid schedule with no outage. The ROS outage injector takes the same
schedule as parameters (``outage_starts``, ``outage_durations``, ``time_reference``) and
builds it with :meth:`OutageSchedule.from_params`.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import yaml

from ..config import Param, coerce

__all__ = ["OutageError", "OutageSchedule", "TIME_REFERENCES", "load_outages"]

#: The accepted values of ``time_reference``.
TIME_REFERENCES = ("first_imu", "absolute")


class OutageError(ValueError):
    """An outage schedule (file or parameters) is malformed; the message is one line."""


@dataclass(frozen=True, eq=False)
class OutageSchedule:
    """A validated, sorted schedule of GNSS outages.

    Attributes
    ----------
    time_reference : str
        ``'first_imu'`` (starts count from the first IMU sample) or ``'absolute'`` (starts
        are in the data's own time base).
    starts : ndarray, shape (n,)
        Outage starts, s, strictly increasing, read-only.
    durations : ndarray, shape (n,)
        Outage durations, s, positive, read-only.

    Raises
    ------
    OutageError
        (a ``ValueError``) on an unknown time reference, shapes that differ, non-finite
        values, a non-positive duration, a negative start relative to the first IMU
        sample, or overlapping outages.
    """

    time_reference: str
    starts: np.ndarray
    durations: np.ndarray

    def __post_init__(self) -> None:
        if self.time_reference not in TIME_REFERENCES:
            raise OutageError(f"unknown time_reference {self.time_reference!r}; expected one "
                              f"of {', '.join(TIME_REFERENCES)}")
        starts = _float_vector(self.starts, "starts")
        durations = _float_vector(self.durations, "durations")
        if starts.shape != durations.shape:
            raise OutageError(f"{starts.size} outage start(s) but {durations.size} "
                              f"duration(s); they must pair up")
        for i, (s, d) in enumerate(zip(starts, durations)):
            if d <= 0.0:
                raise OutageError(f"outage {i} (start {s:g} s): duration must be positive, "
                                  f"got {d:g} s")
            if self.time_reference == "first_imu" and s < 0.0:
                raise OutageError(f"outage {i}: start {s:g} s is before the first IMU sample "
                                  f"(time_reference first_imu needs start >= 0)")
        order = np.argsort(starts, kind="stable")
        starts, durations = starts[order], durations[order]
        ends = starts + durations
        for i in range(starts.size - 1):
            if starts[i + 1] < ends[i]:
                raise OutageError(
                    f"outages overlap: [{starts[i]:g}, {ends[i]:g}) s and "
                    f"[{starts[i + 1]:g}, {ends[i + 1]:g}) s")
        starts.flags.writeable = False
        durations.flags.writeable = False
        object.__setattr__(self, "starts", starts)
        object.__setattr__(self, "durations", durations)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def none(cls, time_reference: str = "first_imu") -> OutageSchedule:
        """The empty schedule: GNSS always on."""
        return cls(time_reference, np.empty(0), np.empty(0))

    @classmethod
    def from_params(cls, starts: Sequence[float], durations: Sequence[float],
                    time_reference: str = "first_imu") -> OutageSchedule:
        """Build a schedule from the outage injector's parameters.

        Parameters
        ----------
        starts, durations : sequence of float
            The ``outage_starts`` and ``outage_durations`` double arrays, s. Empty arrays
            mean no outage.
        time_reference : str
            ``'first_imu'`` or ``'absolute'``.
        """
        return cls(str(time_reference), starts, durations)

    # ------------------------------------------------------------------ queries
    @property
    def ends(self) -> np.ndarray:
        """Outage ends ``starts + durations``, s, in the schedule's time reference."""
        return self.starts + self.durations

    def __len__(self) -> int:
        return int(self.starts.size)

    def offset(self, t_first_imu: float | None) -> float:
        """What to add to the schedule's times to get absolute times (s).

        ``t_first_imu`` for ``first_imu``; 0 for ``absolute`` (``t_first_imu`` is then
        ignored and may be None).
        """
        if self.time_reference == "absolute":
            return 0.0
        if t_first_imu is None or not np.isfinite(t_first_imu):
            raise ValueError("time_reference is first_imu: the time of the first IMU sample "
                             "is needed")
        return float(t_first_imu)

    def absolute(self, t_first_imu: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Outage starts and ends in the data's time base.

        Parameters
        ----------
        t_first_imu : float or None
            Time of the first IMU sample, s (needed for ``first_imu`` only).

        Returns
        -------
        starts_abs, ends_abs : ndarray, shape (n,)
        """
        off = self.offset(t_first_imu)
        return self.starts + off, self.ends + off

    def in_outage(self, t: Any, t_first_imu: float | None) -> np.ndarray:
        """Whether each time lies inside an outage, ``start <= t < end``.

        Parameters
        ----------
        t : float or array_like, shape (m,)
            Times in the data's time base, s.
        t_first_imu : float or None
            Time of the first IMU sample, s (needed for ``first_imu`` only).

        Returns
        -------
        ndarray of bool, same shape as ``t``
        """
        t = np.asarray(t, dtype=float)
        starts, ends = self.absolute(t_first_imu)
        if starts.size == 0:
            return np.zeros(t.shape, dtype=bool)
        # the last start at or before t; since outages do not overlap it is the only
        # candidate
        i = np.searchsorted(starts, t, side="right") - 1
        valid = i >= 0
        ic = np.clip(i, 0, None)
        return valid & (t < ends[ic])

    def to_dict(self) -> dict[str, Any]:
        """A JSON/YAML-ready description: ``time_reference``, ``starts``, ``durations``."""
        return {"time_reference": self.time_reference,
                "starts": [float(s) for s in self.starts],
                "durations": [float(d) for d in self.durations]}

    def __repr__(self) -> str:
        pairs = ", ".join(f"{s:g}+{d:g}" for s, d in zip(self.starts, self.durations))
        return f"OutageSchedule({self.time_reference}: [{pairs}])"


def load_outages(path: str | os.PathLike) -> OutageSchedule:
    """Read an outage schedule from a YAML file (format in the module docstring).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    OutageSchedule

    Raises
    ------
    OutageError
        (a ``ValueError``) with one line naming the file and the problem: missing or
        unreadable file, invalid YAML, not a mapping, unknown or missing keys, an outage
        that is not ``{start, duration}`` numbers, negative or zero durations, overlapping
        outages, unknown ``time_reference``.
    """
    name = os.fspath(path)
    try:
        with open(name, "r", encoding="utf-8") as stream:
            text = stream.read()
    except FileNotFoundError:
        raise OutageError(f"{name}: outage file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise OutageError(f"{name}: cannot read the outage file: {exc}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise OutageError(f"{name}: invalid YAML{where}: {first}") from None
    try:
        return _from_document(doc)
    except OutageError as exc:
        raise OutageError(f"{name}: {exc}") from None


def _from_document(doc: Any) -> OutageSchedule:
    if not isinstance(doc, dict):
        kind = "empty" if doc is None else f"a {type(doc).__name__}"
        raise OutageError(f"expected a mapping with keys time_reference and outages, "
                          f"got {kind}")
    unknown = sorted(str(k) for k in doc if k not in ("time_reference", "outages"))
    if unknown:
        raise OutageError(f"unknown key(s) {', '.join(unknown)}; expected time_reference "
                          f"and outages")
    for key in ("time_reference", "outages"):
        if key not in doc:
            raise OutageError(f"missing key '{key}'")
    reference = doc["time_reference"]
    if not isinstance(reference, str):
        raise OutageError(f"time_reference must be one of {', '.join(TIME_REFERENCES)}, "
                          f"got {reference!r}")
    items = doc["outages"]
    if items is None:
        items = []
    if not isinstance(items, list):
        raise OutageError(f"'outages' must be a list of {{start, duration}}, got "
                          f"{type(items).__name__}")
    starts, durations = [], []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise OutageError(f"outage {i}: expected a mapping {{start, duration}}, got "
                              f"{item!r}")
        keys = set(item)
        if keys != {"start", "duration"}:
            missing = sorted({"start", "duration"} - keys)
            extra = sorted(str(k) for k in keys - {"start", "duration"})
            what = "; ".join(filter(None, [
                f"missing {', '.join(missing)}" if missing else "",
                f"unknown {', '.join(extra)}" if extra else ""]))
            raise OutageError(f"outage {i}: {what} (expected exactly start and duration)")
        starts.append(_number(item["start"], f"outage {i}: start"))
        durations.append(_number(item["duration"], f"outage {i}: duration"))
    return OutageSchedule(reference, np.array(starts, dtype=float),
                          np.array(durations, dtype=float))


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise OutageError(f"{what} must be a number of seconds, got {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise OutageError(f"{what} must be finite, got {value!r}")
    return value


def _float_vector(value: Any, what: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).reshape(-1) if np.ndim(value) <= 1 else None
    except (TypeError, ValueError):
        raise OutageError(f"{what} must be numbers, got {value!r}") from None
    if arr is None:
        raise OutageError(f"{what} must be a flat list of numbers, got shape "
                          f"{np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise OutageError(f"{what} must be finite, got {arr.tolist()}")
    return arr


# ---------------------------------------------------------------------------------- the node
#: the outage_injector node's name and parameters (ins_gnss_fusion.ros.outage_injector)
INJECTOR_NODE_NAME = "outage_injector"

INJECTOR_PARAMETERS = (
    Param("outage_starts", [], "s", "outage starts, in the time_reference", "floats"),
    Param("outage_durations", [], "s", "outage durations, one per start", "floats"),
    Param("time_reference", "first_imu", "-",
          "what the starts count from: 'first_imu' (the first stamp on imu/data, or the "
          "first GNSS stamp if GNSS comes first) or 'absolute' (the message stamps' "
          "time base)", "str", "first_imu|absolute"),
    Param("outage_file", "", "-",
          "outage schedule YAML (as for `ins-gnss-fusion run --outages`); set it or "
          "the three parameters above, not both", "str"),
    Param("gnss_vel_type", "twist_with_covariance", "-",
          "message type of gnss/vel_raw and gnss/vel: 'twist_with_covariance' or "
          "'twist' (TwistStamped)", "str", "twist_with_covariance|twist"),
    Param("queue_size", 200, "messages", "depth of the input and output queues", "int",
          "pos"),
    Param("reliable_inputs", False, "-", "subscribe the inputs RELIABLE instead of best "
          "effort (for lossless replays)", "bool"),
)


def validate_injector(values):
    """Checked injector parameters: a dict with the values and ``'schedule'``."""
    out = {}
    by_name = {p.name: p for p in INJECTOR_PARAMETERS}
    unknown = sorted(set(values) - set(by_name))
    if unknown:
        raise ValueError(f"unknown parameter(s): {', '.join(unknown)}")
    for p in INJECTOR_PARAMETERS:
        out[p.name] = coerce(p, values.get(p.name, p.default))
    if out["outage_file"]:
        if out["outage_starts"] or out["outage_durations"]:
            raise ValueError("outage_file: set either outage_file or outage_starts and "
                             "outage_durations, not both")
        out["schedule"] = load_outages(out["outage_file"])
    else:
        try:
            out["schedule"] = OutageSchedule.from_params(
                out["outage_starts"], out["outage_durations"], out["time_reference"])
        except ValueError as exc:
            raise ValueError(f"outage_starts/outage_durations: {exc}") from None
    return out
