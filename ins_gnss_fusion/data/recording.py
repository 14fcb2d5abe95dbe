"""A real recording (RTKLIB ``.pos`` + IMU CSV) into a bag of the contract.

:func:`import_recording` reads an RTKLIB ``.pos`` file (:func:`.rtklib.read_pos`) and an IMU
CSV with a column map (:func:`.imu_csv.read_imu_csv`, the map from a dict or a YAML/JSON
file, :func:`load_columns`) and writes a bag of the contract (:mod:`.bag_contract`:
``/imu/data``, ``/gnss/fix_raw``, ``/gnss/vel_raw``, no truth) with
:func:`.bag_write.write_bag`.

Axes of the IMU messages
------------------------
A real driver publishes the sensor's own axes, unrotated, and so does the import: the
sensor's x, y, z are the message's x, y, z. ``ImuSeries`` takes FRD arrays and writes
``D v`` (``D = diag(1, -1, -1)``), so it is handed ``D v_sensor``. The mounting of the
sensor in the vehicle is a parameter, ``imu.mount_rpy`` (``ins-gnss-fusion calibrate``
estimates it). The IMU messages carry the frame id ``imu_link``, and the bag's custom data
(``ins_gnss_fusion.frames``) says that their axes are the sensor's.

Stamps
------
Both files keep their own time bases, not shifted: RTKLIB's calendar time as a Unix-style
count (``rtklib`` module docstring) and the CSV's time column in its unit plus the map's
``offset``. For walk_0827 they are one base (``bags/walk_0827/NOTICE.md``); a residual
offset between them is what ``calibrate`` estimates as ``imu.time_offset``.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from ..frames import FLU_FRD
from .bag_contract import TOPIC_FIX, TOPIC_IMU, TOPIC_VEL, BagError
from .bag_write import (BagWriteResult, FixSeries, ImuSeries, VelocitySeries, WheelSeries,
                        write_bag)
from .imu_csv import ImuColumns, read_imu_csv
from .rtklib import read_pos
from .wheel_csv import read_wheel_csv

#: RTKLIB Q -> sensor_msgs/NavSatStatus status: fix, float and DGPS are ground-based
#: augmentation (GBAS_FIX 2), SBAS is SBAS_FIX (1), single and PPP a plain FIX (0); any other
#: Q is NO_FIX (-1, ignored by the node).
NAVSAT_STATUS_FROM_Q = {1: 2, 2: 2, 3: 1, 4: 2, 5: 0, 6: 0}
_RTKLIB_Q = {1: "fix", 2: "float", 3: "sbas", 4: "dgps", 5: "single", 6: "ppp"}


def load_columns(path_or_dict) -> ImuColumns:
    """The IMU column map (:mod:`ins_gnss_fusion.data.imu_csv`) from a dict or a file.

    Parameters
    ----------
    path_or_dict : dict, ImuColumns, str or Path
        The map itself, or a YAML (``.yaml``, ``.yml``) or JSON (``.json``) file holding it.

    Returns
    -------
    ImuColumns

    Raises
    ------
    ValueError
        One line: the file cannot be read, or the map is malformed (names the problem).
    """
    if isinstance(path_or_dict, ImuColumns):
        return path_or_dict
    source = "IMU column map"
    spec = path_or_dict
    if isinstance(path_or_dict, (str, os.PathLike)):
        source = f"{path_or_dict}"
        spec = _read_mapping_file(Path(path_or_dict))
    if not isinstance(spec, dict):
        raise ValueError(f"{source}: malformed IMU column map: expected a mapping, got "
                         f"{type(spec).__name__}")
    try:
        return ImuColumns.from_dict(spec)
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        reason = " ".join(str(exc).split()) or exc.__class__.__name__
        raise ValueError(f"{source}: malformed IMU column map: {reason}") from None


def _read_mapping_file(path: Path):
    """The document of a YAML or JSON file.

    ValueError (one line) when it cannot be read.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the IMU column map ({exc.strerror})") from None
    try:
        return json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
    except (ValueError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: not valid {'JSON' if path.suffix == '.json' else 'YAML'} "
                         f"({exc.__class__.__name__})") from None


def _input_file(path, what) -> Path:
    """``path`` as a Path when it is a readable file; ValueError (one line) otherwise."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: {what} not found" if not p.exists() else
                         f"{p}: {what} is not a file")
    if not os.access(p, os.R_OK):
        raise ValueError(f"{p}: {what} is not readable")
    return p


def _file_info(path: Path) -> dict:
    """Path, size (bytes) and SHA-256 of a file."""
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return {"path": os.fspath(path.resolve()), "bytes": path.stat().st_size,
            "sha256": digest.hexdigest()}


def _navsat_status(quality):
    """NavSatStatus values (n,) of RTKLIB Q values (:data:`NAVSAT_STATUS_FROM_Q`)."""
    return np.array([NAVSAT_STATUS_FROM_Q.get(int(q), -1) for q in quality], dtype=int)


def import_recording(pos_path, imu_csv_path, columns, out, *, storage="mcap",
                     progress: Callable[[float], Any] | None = None,
                     force=False, wheel_csv=None, wheel_columns=None) -> BagWriteResult:
    """Write an RTKLIB ``.pos`` file and an IMU CSV to a bag of the contract.

    Parameters
    ----------
    pos_path : path-like
        RTKLIB solution (llh or xyz, velocities used when present): ``/gnss/fix_raw`` (antenna
        position, the file's NED covariance, status from Q: :data:`NAVSAT_STATUS_FROM_Q`) and
        ``/gnss/vel_raw`` (NED velocity and covariance; zero covariance, "unknown", when the
        file has no velocity sigmas).
    imu_csv_path : path-like
        IMU samples: ``/imu/data`` in the sensor's own axes (module docstring), rate rad/s,
        specific force m/s^2; covariances zero ("unknown": the noise comes from the
        parameters).
    columns : dict, ImuColumns or path-like
        The column map (:func:`load_columns`).
    out : path-like
        The bag directory to create.
    storage : {'mcap', 'sqlite3'}
    progress : callable, optional
        ``progress(fraction)`` while writing.
    force : bool
        Replace an existing bag at ``out``.
    wheel_csv, wheel_columns : path-like, optional
        A wheel odometer's text file and its column map (:mod:`.wheel_csv`):
        ``/wheel/odometry``, covariance zeros (the parameters' ``wheel.*_std`` apply).

    Returns
    -------
    BagWriteResult
        With the custom data written (source files and their SHA-256, the column map, the
        IMU sample report, the time base, the GNSS quality counts).

    Raises
    ------
    ValueError
        One line: a missing or malformed input file or column map (BagError for the output).
    """
    cols = load_columns(columns)
    pos_file = _input_file(pos_path, "RTKLIB .pos file")
    imu_file = _input_file(imu_csv_path, "IMU CSV file")
    _refuse_existing(Path(out), force)
    pos = read_pos(pos_file)
    rec = read_imu_csv(imu_file, cols)
    _check_overlap(rec.t, pos.t, imu_file, pos_file)
    zero = np.zeros((3, 3))
    imu = ImuSeries(t=rec.t, gyro=rec.gyro @ FLU_FRD, accel=rec.accel @ FLU_FRD,
                    gyro_cov=zero, accel_cov=zero, frame_id="imu_link")
    fixes = FixSeries(t=pos.t, llh=pos.llh, cov_ned=pos.cov_ned,
                      status=_navsat_status(pos.quality))
    velocities = None
    if pos.vel_ned is not None:
        velocities = VelocitySeries(t=pos.t, vel_ned=pos.vel_ned,
                                    cov_ned=zero if pos.vel_cov_ned is None else pos.vel_cov_ned)
    wheel = None
    if wheel_csv is not None or wheel_columns is not None:
        if not (wheel_csv and wheel_columns):
            raise ValueError("a wheel odometry file needs both --wheel-csv and --wheel-columns")
        odo = read_wheel_csv(wheel_csv, wheel_columns)
        _check_overlap(odo["t"], pos.t, Path(wheel_csv), pos_file)
        wheel = WheelSeries(t=odo["t"], speed=odo["speed"], yaw_rate=odo["yaw_rate"])
    custom = _custom_data(pos, rec, cols, _file_info(pos_file), _file_info(imu_file))
    return write_bag(out, imu, fixes, velocities, None, custom_data=custom, storage=storage,
                     progress=progress, force=force, wheel=wheel)


def _check_overlap(imu_t, gnss_t, imu_file, pos_file):
    """ValueError when the IMU and the GNSS stamps share no second.

    That is the column map's time base or offset given wrong: a bag of both would never fuse.
    """
    if len(imu_t) and len(gnss_t) and (imu_t[-1] < gnss_t[0] or gnss_t[-1] < imu_t[0]):
        raise ValueError(f"{imu_file} ({imu_t[0]:.3f}-{imu_t[-1]:.3f} s) and {pos_file} "
                         f"({gnss_t[0]:.3f}-{gnss_t[-1]:.3f} s) do not overlap in time: check "
                         f"the column map's time (unit, offset, time base)")


def _refuse_existing(out: Path, force: bool):
    """Fail before reading the inputs when ``write_bag`` would refuse ``out``."""
    if out.exists() and not force and (not out.is_dir() or any(out.iterdir())):
        raise BagError(f"{out}: a bag (or other files) already exists there; refusing to "
                       "overwrite without force")


def _custom_data(pos, rec, cols, pos_info, imu_info) -> dict:
    """The bag's custom data (str -> str, JSON where structured)."""
    from .. import __version__
    report = rec.report
    q_counts = {_RTKLIB_Q.get(int(q), f"Q{int(q)}"): int(n)
                for q, n in zip(*np.unique(pos.quality, return_counts=True))}
    t_all = np.concatenate([rec.t, pos.t])
    return {
        "ins_gnss_fusion.format": "1",
        "ins_gnss_fusion.created_by": f"ins_gnss_fusion {__version__} "
                                      "recording.import_recording",
        "ins_gnss_fusion.source_files": json.dumps({"gnss_pos": pos_info, "imu_csv": imu_info}),
        "ins_gnss_fusion.imu_source": f"file {imu_info['path']} (sha256 {imu_info['sha256']})",
        "ins_gnss_fusion.imu_synthesized": "false",
        "ins_gnss_fusion.imu_sha256": imu_info["sha256"],
        "ins_gnss_fusion.imu_columns": json.dumps(cols.to_dict()),
        "ins_gnss_fusion.imu_rate_hz": repr(float(report.rate)),
        "ins_gnss_fusion.imu_samples": json.dumps({
            "samples": int(rec.t.size), "rate_hz": float(report.rate),
            "dt_median_s": float(report.dt_median), "dt_max_s": float(report.dt_max),
            "gaps": int(report.gaps), "repeated": report.n_repeated,
            "non_monotonic": report.n_non_monotonic, "summary": report.summary()}),
        "ins_gnss_fusion.frames": json.dumps(_frames_text()),
        "ins_gnss_fusion.time_base": (
            f"{pos.time_system} calendar time as a Unix-style count, s (RTKLIB .pos, "
            f"rtklib.read_pos); IMU stamps: the CSV's column {cols.time} in {cols.time_unit} "
            f"plus {cols.time_offset} s; neither shifted (imu.time_offset corrects the IMU)"),
        "ins_gnss_fusion.gnss_quality": json.dumps({
            "rtklib_q_counts": q_counts,
            "navsat_status_from_q": {str(k): v for k, v in NAVSAT_STATUS_FROM_Q.items()},
            "other_q": -1}),
        "ins_gnss_fusion.outages": "none: every epoch of the .pos file is in the bag; GNSS "
                                   "outages are injected at replay (outage_injector)",
        "ins_gnss_fusion.truth": "none (a real recording)",
        "ins_gnss_fusion.span": json.dumps({"t_start": float(t_all.min()),
                                            "t_end": float(t_all.max())}),
    }


def _frames_text() -> dict:
    return {
        TOPIC_IMU: "the sensor's own axes, unrotated (as its driver publishes them; frame_id "
                   "imu_link): angular_velocity rad/s, linear_acceleration "
                   "specific force m/s^2; the mounting is the parameter imu.mount_rpy; "
                   "covariances zero (unknown)",
        TOPIC_FIX: "frame gnss_link (antenna); lat/lon deg, altitude ellipsoidal m; "
                   "position_covariance ENU m^2 from the .pos sigmas",
        TOPIC_VEL: "twist.linear on the ENU world axes, m/s, from the .pos velocities",
    }
