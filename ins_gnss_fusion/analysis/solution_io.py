"""The solution file ``solution.csv`` and its sidecar ``solution.meta.json``.

``solution.csv``, the navigation solution, is the one output format of the package (see
docs/interfaces.md): a header row, comma separated, SI units, radians, one row per output epoch,
``t`` strictly increasing. Its columns are :data:`COLUMNS`:

- ``t``: s, the dataset's own time base (GPS time of week for Turin);
- ``lat, lon, h``: rad, rad, m (ellipsoidal);
- ``vn, ve, vd``: m/s, NED;
- ``roll, pitch, yaw``: rad, body (x fwd, y right, z down) w.r.t. NED, ZYX order;
- ``bgx, bgy, bgz``: rad/s, total estimated gyro bias, body frame;
- ``bax, bay, baz``: m/s^2, total estimated accelerometer bias, body frame;
- ``lat_std, lon_std, h_std``: m, one sigma north, east, height;
- ``vn_std, ve_std, vd_std``: m/s, one sigma;
- ``roll_std, pitch_std, yaw_std``: rad, one sigma;
- ``gnss_on``: 1 when GNSS was being applied, 0 in an outage.

A solution in memory is a ``dict[str, ndarray]`` with those keys, each of shape ``(n,)``.

Number formats: ``t`` ``%.10f`` (0.1 ns), ``lat``/``lon`` ``%.16e`` (a round trip is exact to
below 1e-15 rad, 1e-8 m), ``h`` and velocities ``%.9f`` (1 nm, 1 nm/s), angles, biases and
standard deviations ``%.12e``, ``gnss_on`` ``%d``.

The sidecar ``solution.meta.json`` (:func:`write_meta`, :func:`read_meta`) says how the
solution was made. The report (:mod:`ins_gnss_fusion.analysis.report`) reads these keys,
all optional:

``imu``
    dict: ``synthesized`` (bool); for a synthesized IMU ``seed`` (int), ``errors``
    (``'ekinox'`` or ``'none'``), ``freq`` (Hz), ``source`` (e.g. ``'ref.mat'``); for a file
    ``path``, ``sha256``, ``original`` (bool: the SHA-256 is NaveGo's published one).
``outages``
    :meth:`ins_gnss_fusion.data.outages.OutageSchedule.to_dict` of the schedule applied
    (``time_reference``, ``starts``, ``durations``), or None.
``t_first_imu``
    s, the time of the first IMU sample (what ``first_imu`` schedules count from).
``filter``
    ``'ekf'`` or ``'ukf'``; ``ins_only`` (bool) when no GNSS update was applied.
``mode``
    ``'offline'`` (``ins-gnss-fusion run``) or ``'replay'`` (the ROS graph).
``run_time_s``
    wall-clock processing time, s; ``data_duration_s`` the span of data processed, s (their
    ratio is the real-time factor).
``dataset``, ``command``, ``created``, ``version``, ``params``
    free text / JSON for the record.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shutil
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = [
    "COLUMNS",
    "STD_COLUMNS",
    "META_FILE",
    "SolutionError",
    "write_solution",
    "read_solution",
    "write_meta",
    "read_meta",
    "to_jsonable",
]

#: The columns of ``solution.csv``, in order.
COLUMNS = (
    "t", "lat", "lon", "h", "vn", "ve", "vd", "roll", "pitch", "yaw",
    "bgx", "bgy", "bgz", "bax", "bay", "baz",
    "lat_std", "lon_std", "h_std", "vn_std", "ve_std", "vd_std",
    "roll_std", "pitch_std", "yaw_std", "gnss_on",
)

#: The one-sigma columns.
STD_COLUMNS = tuple(c for c in COLUMNS if c.endswith("_std"))

#: The sidecar metadata file name, beside ``solution.csv``.
META_FILE = "solution.meta.json"

_FORMATS = {"t": "%.10f", "lat": "%.16e", "lon": "%.16e", "gnss_on": "%d"}
for _c in ("h", "vn", "ve", "vd"):
    _FORMATS[_c] = "%.9f"
_FMT = [_FORMATS.get(c, "%.12e") for c in COLUMNS]


class SolutionError(ValueError):
    """A solution (in memory or in a file) is malformed; the message is one line."""


def _validate(sol: Mapping[str, Any], where: str,
              line_numbers: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Check a solution; ``line_numbers`` words the errors for files.

    ``line_numbers`` holds the file line of each row.
    """

    def row(i: int) -> str:
        return f"line {int(line_numbers[i])}" if line_numbers is not None else f"row {i}"

    missing = [c for c in COLUMNS if c not in sol]
    if missing:
        raise SolutionError(f"{where}: missing column(s) {', '.join(missing)}")
    out = {}
    n = None
    for c in COLUMNS:
        try:
            arr = np.asarray(sol[c], dtype=float)
        except (TypeError, ValueError):
            raise SolutionError(f"{where}: column '{c}' is not numeric") from None
        if arr.ndim != 1:
            raise SolutionError(f"{where}: column '{c}' has shape {arr.shape}, expected (n,)")
        if n is None:
            n = arr.size
        elif arr.size != n:
            raise SolutionError(f"{where}: column '{c}' has {arr.size} rows, 't' has {n}")
        bad = ~np.isfinite(arr)
        if np.any(bad):
            i = int(np.argmax(bad))
            at = row(i) + (f" (t = {float(out['t'][i])!r})" if "t" in out else "")
            raise SolutionError(f"{where}: column '{c}' has {int(bad.sum())} non-finite "
                                f"value(s), first at {at}")
        out[c] = arr
    if n == 0:
        raise SolutionError(f"{where}: the solution has no rows")
    steps = np.diff(out["t"])
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise SolutionError(f"{where}: 't' is not strictly increasing ({row(i)}: "
                            f"{float(out['t'][i])!r}, {row(i + 1)}: {float(out['t'][i + 1])!r})")
    on = out["gnss_on"]
    if np.any((on != 0) & (on != 1)):
        i = int(np.argmax((on != 0) & (on != 1)))
        raise SolutionError(f"{where}: 'gnss_on' must be 0 or 1, got {float(on[i])!r} "
                            f"at {row(i)}")
    for c in STD_COLUMNS:
        if np.any(out[c] < 0):
            i = int(np.argmax(out[c] < 0))
            raise SolutionError(f"{where}: '{c}' must be >= 0, got {float(out[c][i])!r} "
                                f"at {row(i)}")
    out["gnss_on"] = on.astype(np.int8)
    return out


def write_solution(path: str | os.PathLike, sol: Mapping[str, Any]) -> Path:
    """Write a solution to ``solution.csv`` format.

    Parameters
    ----------
    path : path-like
        The file to write (its directory must exist). Written to a temporary file first
        and renamed, so a failed write leaves no partial file.
    sol : mapping str -> array_like, shape (n,)
        Every column of :data:`COLUMNS` (extra keys are ignored).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    SolutionError
        (a ``ValueError``) when a column is missing, of the wrong shape or length, not
        finite, ``t`` not strictly increasing, ``gnss_on`` not 0/1 or a std negative.
    """
    path = Path(path)
    cols = _validate(sol, "solution")
    table = np.column_stack([cols[c] for c in COLUMNS])
    tmp = path.with_name(path.name + ".part")
    try:
        np.savetxt(tmp, table, fmt=_FMT, delimiter=",", header=",".join(COLUMNS),
                   comments="")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def read_solution(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and validate a ``solution.csv``.

    Columns may come in any order and extra columns are ignored; every column of
    :data:`COLUMNS` must be present.

    Returns
    -------
    dict str -> ndarray, shape (n,)
        Float arrays; ``gnss_on`` as int8 (0 or 1).

    Raises
    ------
    SolutionError
        (a ``ValueError``) with one line naming the file and the problem: missing file,
        empty file, missing or duplicated column, a row of the wrong length, a non-numeric
        or non-finite cell (with its line number), ``t`` not strictly increasing.
    """
    name = os.fspath(path)
    try:
        with open(name, "r", encoding="utf-8", newline="") as stream:
            text = stream.read()
    except FileNotFoundError:
        raise SolutionError(f"{name}: solution file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SolutionError(f"{name}: cannot read: {exc}") from None
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise SolutionError(f"{name}: empty file (expected a header row)")
    header = [h.strip() for h in next(csv.reader([lines[0]]))]
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise SolutionError(f"{name}: duplicated column(s) {', '.join(dup)}")
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise SolutionError(f"{name}: missing column(s) {', '.join(missing)}")
    body = [(i + 1, ln) for i, ln in enumerate(lines) if i > 0 and ln.strip()]
    if not body:
        raise SolutionError(f"{name}: no data rows")
    ncol = len(header)
    try:
        table = np.loadtxt([ln for _, ln in body], delimiter=",", dtype=float, ndmin=2)
        if table.shape[1] != ncol:
            raise ValueError
    except ValueError:
        table = _parse_slowly(name, body, header)
    index = {h: j for j, h in enumerate(header)}
    sol = {c: np.ascontiguousarray(table[:, index[c]]) for c in COLUMNS}
    return _validate(sol, name, np.array([ln for ln, _ in body]))


def _parse_slowly(name: str, body: list[tuple[int, str]], header: list[str]) -> np.ndarray:
    """Parse row by row to say where a malformed cell is."""
    rows = []
    for lineno, line in body:
        cells = next(csv.reader([line]))
        if len(cells) != len(header):
            raise SolutionError(f"{name}: line {lineno} has {len(cells)} fields, the header "
                                f"has {len(header)}")
        row = []
        for h, cell in zip(header, cells):
            try:
                row.append(float(cell))
            except ValueError:
                raise SolutionError(f"{name}: line {lineno}, column '{h}': not a number: "
                                    f"{cell.strip()!r}") from None
        rows.append(row)
    return np.array(rows, dtype=float)


# --------------------------------------------------------------------------------------
# Sidecar metadata
# --------------------------------------------------------------------------------------

def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars and arrays, tuples, paths and NaN to JSON-ready values.

    Non-finite floats become None (JSON has no NaN).
    """
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if obj is None or isinstance(obj, str):
        return obj
    raise TypeError(f"not JSON-serializable: {type(obj).__name__}")


def write_meta(directory: str | os.PathLike, meta: Mapping[str, Any]) -> Path:
    """Write ``directory/solution.meta.json`` (keys in the module docstring).

    numpy values are converted (:func:`to_jsonable`). Returns the file's path.

    Raises
    ------
    SolutionError
        When ``meta`` is not a mapping or holds something that cannot be written as JSON.
    """
    if not isinstance(meta, Mapping):
        raise SolutionError(f"metadata must be a mapping, got {type(meta).__name__}")
    try:
        doc = to_jsonable(meta)
    except TypeError as exc:
        raise SolutionError(f"metadata: {exc}") from None
    path = Path(directory) / META_FILE
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def read_meta(directory: str | os.PathLike, missing_ok: bool = False) -> dict[str, Any] | None:
    """Read ``directory/solution.meta.json``.

    Parameters
    ----------
    directory : path-like
        The directory holding the solution (a path to ``solution.csv`` itself is accepted:
        its directory is used).
    missing_ok : bool
        Return None instead of raising when the file does not exist.

    Raises
    ------
    SolutionError
        When the file is missing (unless ``missing_ok``), not valid JSON or not an object.
    """
    directory = Path(directory)
    if directory.is_file():
        directory = directory.parent
    path = directory / META_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        if missing_ok:
            return None
        raise SolutionError(f"{path}: metadata file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SolutionError(f"{path}: cannot read: {exc}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SolutionError(f"{path}: invalid JSON (line {exc.lineno}): {exc.msg}") from None
    if not isinstance(doc, dict):
        raise SolutionError(f"{path}: expected a JSON object, got {type(doc).__name__}")
    return doc


#: what run, evaluate, replay and batch write into an output folder; --force replaces these
#: and nothing else
OUTPUT_FILES = ("solution.csv", "solution.meta.json", "report.md", "metrics.json", "*.png",
                "fusion_node.params.yaml", "solution_smoothed.csv")
OUTPUT_DIRS = ("output_bag", "logs")


def clear_outputs(out: Path) -> None:
    """Remove the tool's own outputs from the folder ``out``.

    The outputs are those of OUTPUT_FILES and OUTPUT_DIRS.
    """
    for pattern in OUTPUT_FILES:
        for p in out.glob(pattern):
            p.unlink()
    for name in OUTPUT_DIRS:
        if (out / name).is_dir():
            shutil.rmtree(out / name)


def stats_json(stats: Any) -> dict:
    """A run's statistics (a dataclass such as ``FilterStats``) as plain JSON values."""
    return json.loads(json.dumps(dataclasses.asdict(stats), default=float))
