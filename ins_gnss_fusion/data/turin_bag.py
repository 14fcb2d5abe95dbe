"""The Turin dataset as a bag of the contract: :func:`convert_dataset`.

:func:`convert_dataset` is ``ins-gnss-fusion convert``; it writes the dataset's custom data
(:data:`~.bag_write.CUSTOM_KEYS`).
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..core.attitude import quat_from_euler
from ..core.imu_model import ImuErrorModel
from ..frames import FLU_FRD
from .bag_contract import (TOPIC_FIX, TOPIC_IMU, TOPIC_TRUTH_FIX, TOPIC_TRUTH_ODOM, TOPIC_VEL,
                           BagError)
from .bag_write import (BagWriteResult, FixSeries, ImuSeries, TruthSeries, VelocitySeries,
                        check_output, storage_plugin, write_bag)

#: GNSS and truth are written up to this long after the last IMU sample (s): an IMU file
#: shorter than the drive makes a bag of its own span (a replay has nothing to do after it)
IMU_SPAN_MARGIN = 1.0


def _span_selector(t0, duration, t_end=np.inf):
    """Indices of the stamps before ``t0 + duration`` and at most ``t_end``.

    A ``duration`` of None sets no bound.
    """
    t_stop = np.inf if duration is None else t0 + duration - 1e-9
    if t_stop == np.inf and t_end == np.inf:
        return lambda t: np.arange(len(t))
    return lambda t: np.flatnonzero((np.asarray(t) < t_stop) & (np.asarray(t) <= t_end))


def _dataset_truth(dataset, truth, in_span, truth_rate):
    """The truth to write (synthesized, else the reference), decimated; and its text."""
    ref = dataset.ref
    if truth is not None:
        t, llh = np.asarray(truth.t), np.asarray(truth.llh)
        vel, quat = np.asarray(truth.vel_n), np.asarray(truth.quat)
        text = (f"synthesized truth at {1.0 / np.median(np.diff(t)):.6g} Hz "
                f"(the trajectory the IMU was synthesized from)")
    else:
        t, llh = np.asarray(ref.t), np.asarray(ref.llh)
        vel, quat = np.asarray(ref.vel_n), quat_from_euler(ref.euler)
        text = "ref.mat reference at 1 Hz (post-processed), velocity ref.vel"
    keep = in_span(t)
    if truth_rate is not None and len(keep) > 1:
        step = max(1, int(round(1.0 / (truth_rate * np.median(np.diff(t))))))
        keep = keep[::step]
        text += f", decimated by {step}"
    return TruthSeries(t=t[keep], llh=llh[keep], vel_ned=vel[keep], quat_nb=quat[keep]), text


def convert_dataset(dataset, imu, truth=None, out_path="bags/turin_bag", *, storage="mcap",
                    imu_model: ImuErrorModel | None = None, seed: int | None = None,
                    duration: float | None = None, truth_rate: float | None = None,
                    progress: Callable[[float], Any] | None = None,
                    force: bool = False) -> BagWriteResult:
    """Write the dataset to a rosbag2 with :func:`write_bag`.

    Parameters
    ----------
    dataset : TurinDataset
        ``gnss`` (the fixes), ``ref`` (the reference), ``directory``, ``params``.
    imu : ImuData
        The IMU to write (from the file, or ``synthesize_imu(...).imu``).
    truth : Truth or None
        The synthesized truth at the IMU rate (``synthesize_imu(...).truth``); None: the
        ground truth comes from the 1 Hz reference ``dataset.ref``.
    out_path : path-like
        The bag directory to create.
    storage : {'mcap', 'sqlite3'}
        MCAP with zstd chunks (default) or sqlite3.
    imu_model : ImuErrorModel, optional
        Gives ``arw`` and ``vrw`` for the IMU covariances, ``diag(arw^2 * rate)`` and
        ``diag(vrw^2 * rate)``; default ``ImuErrorModel.from_navego(dataset.params)``.
    seed : int, optional
        The synthesis seed, recorded in the custom data.
    duration : float, optional
        Keep only the first ``duration`` seconds (from the first IMU or GNSS stamp).
    truth_rate : float, optional
        Decimate the ground truth to about this rate (Hz); default: every truth sample.
    progress : callable, optional
        ``progress(fraction)`` about every 5 % of the messages written (and at 1.0).
    force : bool
        Replace the bag files of an existing bag at ``out_path``.

    Returns
    -------
    BagWriteResult
        ``wall_time`` covers the whole conversion.

    Raises
    ------
    BagError
        Output exists (without ``force``), bad storage or duration, empty selection.
    """
    start_wall = time.perf_counter()
    storage_plugin(storage)
    check_output(Path(out_path), force)
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise BagError(f"duration must be a positive number of seconds, got {duration!r}")
    if truth_rate is not None and not (truth_rate > 0):
        raise BagError(f"truth_rate must be positive, got {truth_rate!r}")
    if imu_model is None:
        imu_model = ImuErrorModel.from_navego(dataset.params)
    gnss, ref = dataset.gnss, dataset.ref
    t0 = float(min(imu.t[0], gnss.t[0]))
    in_span = _span_selector(t0, duration, float(imu.t[-1]) + IMU_SPAN_MARGIN)
    k_imu, k_gnss = in_span(imu.t), in_span(gnss.t)
    if len(k_imu) == 0:
        raise BagError("no IMU sample in the selected span")
    rate = float(imu.freq)
    imu_series = ImuSeries(
        t=np.asarray(imu.t)[k_imu], gyro=np.asarray(imu.gyro)[k_imu],
        accel=np.asarray(imu.accel)[k_imu],
        gyro_cov=np.diag(np.square(np.asarray(imu_model.arw, dtype=float)) * rate),
        accel_cov=np.diag(np.square(np.asarray(imu_model.vrw, dtype=float)) * rate))
    fix_t = np.asarray(gnss.t)[k_gnss]
    fixes = FixSeries(t=fix_t, llh=np.column_stack([gnss.lat, gnss.lon, gnss.h])[k_gnss],
                      cov_ned=np.diag(np.square(np.asarray(gnss.std_pos_ned, dtype=float))))
    velocities = VelocitySeries(
        t=fix_t, vel_ned=np.asarray(gnss.vel_n)[k_gnss],
        cov_ned=np.diag(np.square(np.asarray(gnss.std_vel_ned, dtype=float))))
    truth_series, truth_text = _dataset_truth(dataset, truth, in_span, truth_rate)
    datum = np.array([ref.lat[0], ref.lon[0], ref.h[0]], dtype=float)
    custom = _custom_data(dataset, imu, imu_model, seed, datum, truth_text, duration,
                          [imu_series.t, fix_t, truth_series.t])
    result = write_bag(out_path, imu_series, fixes, velocities, truth_series, datum=datum,
                       custom_data=custom, storage=storage, progress=progress, force=force)
    return replace(result, wall_time=time.perf_counter() - start_wall)


def _frames_text():
    return {
        TOPIC_IMU: "frame base_link (the IMU is the body frame); axes FLU (REP-103/145); "
                   "angular_velocity rad/s w.r.t. inertial space, linear_acceleration = "
                   "specific force m/s^2; covariances = white-noise variance per sample",
        TOPIC_FIX: "frame gnss_link (antenna); lat/lon deg, altitude = ellipsoidal height m; "
                   "position_covariance ENU m^2, DIAGONAL_KNOWN",
        TOPIC_VEL: "frame_id gnss_link, but twist.linear is resolved on the ENU world axes "
                   "(m/s); angular not measured (variance 1e6)",
        TOPIC_TRUTH_ODOM: "map -> base_link; pose in the ENU tangent plane at the datum, "
                          "orientation on the map axes; twist in base_link FLU (rate "
                          "w.r.t. the map)",
        TOPIC_TRUTH_FIX: "frame base_link; true position, covariance UNKNOWN",
        "core": "inside the package: NED navigation frame, FRD body",
    }


def _span_text(stamps, duration):
    """JSON of the first and last stamp of the written series and the duration limit."""
    present = [np.asarray(t) for t in stamps if len(t)]
    return json.dumps({"t_start": float(min(t.min() for t in present)),
                       "t_end": float(max(t.max() for t in present)),
                       "duration_limit_s": None if duration is None else float(duration)})


def _custom_data(dataset, imu, imu_model, seed, datum, truth_text, duration, stamps):
    """The custom data of ``CUSTOM_KEYS``, in that order.

    The keys are :data:`ins_gnss_fusion.data.bag_write.CUSTOM_KEYS`; ``stamps``: the written
    IMU, GNSS and truth stamps.
    """
    try:
        from ins_gnss_fusion import __version__ as version
    except ImportError:          # pragma: no cover
        version = "unknown"
    try:
        sums = dataset.checksums()
    except Exception:            # informational only
        sums = {}
    lever = np.asarray(dataset.gnss.lever_arm_b, dtype=float)
    if imu.synthesized:
        source = f"synthesized: {imu.source}"
    else:
        source = f"file {imu.source} (sha256 {imu.sha256})"
    return {
        "ins_gnss_fusion.format": "1",
        # the name the format has carried since version 1 (bags stay byte-identical)
        "ins_gnss_fusion.created_by": f"ins_gnss_fusion {version} data.bag_write.convert_dataset",
        "ins_gnss_fusion.dataset": json.dumps({"directory": os.fspath(dataset.directory),
                                               "checksums_ok": {k: bool(v)
                                                                for k, v in sums.items()}}),
        "ins_gnss_fusion.imu_source": source,
        "ins_gnss_fusion.imu_synthesized": "true" if imu.synthesized else "false",
        "ins_gnss_fusion.imu_sha256": imu.sha256 or "",
        "ins_gnss_fusion.imu_original": "true" if imu.original else "false",
        "ins_gnss_fusion.imu_rate_hz": repr(float(imu.freq)),
        "ins_gnss_fusion.imu_noise": json.dumps({
            "arw_rad_s_sqrt_hz": np.asarray(imu_model.arw, dtype=float).tolist(),
            "vrw_m_s2_sqrt_hz": np.asarray(imu_model.vrw, dtype=float).tolist()}),
        "ins_gnss_fusion.seed": "" if seed is None else str(int(seed)),
        "ins_gnss_fusion.frames": json.dumps(_frames_text()),
        "ins_gnss_fusion.time_base": "GPS time of week, s (the dataset's own stamps, not "
                                     "shifted to Unix time)",
        "ins_gnss_fusion.datum": json.dumps({"lat_deg": math.degrees(datum[0]),
                                             "lon_deg": math.degrees(datum[1]),
                                             "h_m": float(datum[2]),
                                             "what": "first reference point (ref.mat)"}),
        "ins_gnss_fusion.lever_arm": json.dumps({"body_frd_m": lever.tolist(),
                                                 "body_flu_m": (lever @ FLU_FRD).tolist(),
                                                 "what": "GNSS antenna w.r.t. the IMU"}),
        "ins_gnss_fusion.gnss_std": json.dumps({
            "pos_ned_m": np.asarray(dataset.gnss.std_pos_ned, dtype=float).tolist(),
            "vel_ned_m_s": np.asarray(dataset.gnss.std_vel_ned, dtype=float).tolist()}),
        "ins_gnss_fusion.outages": "none: every fix of the dataset is in the bag; GNSS "
                                   "outages are injected at replay (outage_injector)",
        "ins_gnss_fusion.truth": truth_text,
        "ins_gnss_fusion.span": _span_text(stamps, duration),
    }
