"""A simulated vehicle's recording (:mod:`.vehicle_sim`) as a bag of the contract.

:func:`write_profile_bag` writes the sensor-axes IMU (frame ``imu_link``), the fixes and
velocities at their own stamps, the truth, and the mounting ``base_link -> imu_link`` on
``/tf_static``; its custom data say how the recording was made (:data:`PROFILE_KEYS`).
"""
from __future__ import annotations

import json
import math
import os
from typing import Any, Callable

import numpy as np
from scipy.spatial.transform import Rotation

from ..core.attitude import dcm_from_euler
from ..frames import FLU_FRD
from .bag_contract import BASE_FRAME, BagError
from .bag_write import (TOPIC_TF_STATIC, BagWriteResult, FixSeries, ImuSeries,
                        StaticTransform, TruthSeries, VelocitySeries, WheelSeries, write_bag)
from .vehicle_sim import VehicleRecording

#: The IMU's own frame in the bags of this module (child of base_link on /tf_static).
IMU_LINK = "imu_link"

#: custom_data keys written by :func:`write_profile_bag` besides those of
#: :data:`ins_gnss_fusion.data.bag_write.CUSTOM_KEYS` (values are strings; JSON where marked).
PROFILE_KEYS = {
    "ins_gnss_fusion.vehicle_profile": "JSON: the VehicleProfile figures, with their units",
    "ins_gnss_fusion.imu_mount": "JSON: imu_link in base_link (rpy rad and deg, quaternion, "
                                 "convention), as on /tf_static",
    "ins_gnss_fusion.imu_time_offset": "s to add to the /imu/data stamps to get the true time "
                                       "(at the first stamp)",
    "ins_gnss_fusion.imu_time_drift": "s/s: the imu.time_drift of the IMU clock's rate error",
    "ins_gnss_fusion.gnss_vel_valid": "when the velocities are true against their stamps",
    "ins_gnss_fusion.true_imu_biases": "JSON: the turn-on constant biases drawn (sensor axes, "
                                       "FRD, rad/s and m/s^2)",
    "ins_gnss_fusion.parameters": "JSON: the fusion parameters a user would give for this car "
                                  "(when the writer is given them)",
}


def mount_transform(recording: VehicleRecording) -> StaticTransform:
    """The mounting as the static transform ``base_link -> imu_link``.

    Zero translation, the rotation ``R`` (``v_base = R v_imu``, REP-103) of ``imu.mount_rpy``,
    as a Hamilton quaternion ``(x, y, z, w)``.
    """
    mat_r = dcm_from_euler(np.asarray(recording.mount_rpy)).T
    quat = Rotation.from_matrix(mat_r).as_quat()
    quat = quat if quat[3] >= 0 else -quat
    return StaticTransform(parent=BASE_FRAME, child=IMU_LINK, translation=(0.0, 0.0, 0.0),
                           rotation=tuple(float(q) for q in quat))


def _truth_series(recording, truth_rate):
    tr = recording.truth
    keep = np.arange(len(tr))
    if truth_rate is not None:
        if not truth_rate > 0:
            raise BagError(f"truth_rate must be positive, got {truth_rate!r}")
        keep = keep[::max(1, int(round(recording.rate / truth_rate)))]
    return TruthSeries(t=np.asarray(tr.t)[keep], llh=np.asarray(tr.llh)[keep],
                       vel_ned=np.asarray(tr.vel_n)[keep], quat_nb=np.asarray(tr.quat)[keep])


def _time_base(recording) -> str:
    text = (f"GPS time of week, s; /imu/data stamps are {recording.imu_delay:g} s late "
            f"(imu.time_offset {recording.imu_time_offset:g})")
    if recording.imu_time_drift:
        text += (f" at the first, on a clock {recording.profile.imu_clock_drift_ppm:g} ppm "
                 f"fast (imu.time_drift {recording.imu_time_drift:.6g})")
    return text


def _profile_custom_data(recording, stamps, tf_static, parameters):
    try:
        from ins_gnss_fusion import __version__ as version
    except ImportError:          # pragma: no cover
        version = "unknown"
    p = recording.profile
    datum = recording.datum
    lever = np.asarray(recording.lever_arm_b, dtype=float)
    tf = mount_transform(recording)
    seed = recording.seed
    seed_text = str(int(seed)) if isinstance(seed, (int, np.integer)) else repr(seed)
    present = [np.asarray(t) for t in stamps if len(t)]
    frames = {
        "/imu/data": f"frame {IMU_LINK} (the IMU's own axes, FLU REP-103/145, not base_link); "
                     f"its mounting base_link -> {IMU_LINK} "
                     + ("on /tf_static and " if tf_static else "")
                     + "in ins_gnss_fusion.imu_mount; angular_velocity rad/s w.r.t. inertial "
                       "space, linear_acceleration = specific force m/s^2; covariances = "
                       "white-noise variance per sample (sensor axes)",
        "/gnss/fix_raw": "frame gnss_link (antenna); lat/lon deg, altitude = ellipsoidal "
                         "height m; position_covariance ENU m^2, DIAGONAL_KNOWN (stated "
                         "sigma)",
        "/gnss/vel_raw": "frame_id gnss_link, twist.linear on the ENU world axes (m/s), "
                         f"stamped {p.gnss_vel_lead_s} s before its fix, true at its stamp; "
                         "angular not measured (variance 1e6)",
        "/ground_truth/odometry": "map -> base_link; pose in the ENU tangent plane at the "
                                  "datum; twist in base_link FLU",
        "/ground_truth/fix": "frame base_link; true position, covariance UNKNOWN",
        "core": "inside the package: NED navigation frame, FRD body",
    }
    if tf_static:
        frames[TOPIC_TF_STATIC] = (f"one tf2_msgs/TFMessage: {BASE_FRAME} -> {IMU_LINK}, "
                                   "zero translation, the mounting rotation; offered QoS "
                                   "reliable, transient local")
    custom = {
        "ins_gnss_fusion.format": "1",
        "ins_gnss_fusion.created_by": f"ins_gnss_fusion {version} "
                                      f"data.vehicle_bag.write_profile_bag",
        "ins_gnss_fusion.dataset": json.dumps({"directory": "", "what": "the Turin reference "
                                               "trajectory (ref.mat) drives the simulation"}),
        "ins_gnss_fusion.imu_source": f"synthesized: vehicle profile {p.name!r} along ref.mat "
                                      f"at {p.imu_rate_hz:g} Hz, seed {seed_text}",
        "ins_gnss_fusion.imu_synthesized": "true",
        "ins_gnss_fusion.imu_sha256": "",
        "ins_gnss_fusion.imu_original": "false",
        "ins_gnss_fusion.imu_rate_hz": repr(float(p.imu_rate_hz)),
        "ins_gnss_fusion.imu_noise": json.dumps({
            "arw_rad_s_sqrt_hz": p.gyro_arw.tolist(), "vrw_m_s2_sqrt_hz": p.accel_vrw.tolist(),
            "axes": f"{IMU_LINK} (sensor), FRD order x, y, z"}),
        "ins_gnss_fusion.seed": seed_text,
        "ins_gnss_fusion.frames": json.dumps(frames),
        "ins_gnss_fusion.time_base": _time_base(recording),
        "ins_gnss_fusion.datum": json.dumps({"lat_deg": math.degrees(datum[0]),
                                             "lon_deg": math.degrees(datum[1]),
                                             "h_m": float(datum[2]),
                                             "what": "base_link at the first true sample"}),
        "ins_gnss_fusion.lever_arm": json.dumps({"body_frd_m": lever.tolist(),
                                                 "body_flu_m": (lever @ FLU_FRD).tolist(),
                                                 "what": "GNSS antenna w.r.t. base_link (the "
                                                         "IMU's origin), base_link axes"}),
        "ins_gnss_fusion.gnss_std": json.dumps({
            "pos_ned_m": recording.fix_std_ned.tolist(),
            "vel_ned_m_s": recording.vel_std_ned.tolist(),
            "pos_error_model": f"Gauss-Markov tau {p.gnss_pos_gm_tau_s:g} s, "
                               f"{p.gnss_pos_gm_share:g} of the sigma, plus white noise"}),
        "ins_gnss_fusion.outages": "none: every fix is in the bag; GNSS outages are injected at "
                                   "replay (outage_injector)",
        "ins_gnss_fusion.truth": f"the reference interpolated at {p.imu_rate_hz:g} Hz "
                                 f"(data.synth.truth_from_reference), stamped at true time",
        "ins_gnss_fusion.span": json.dumps({"t_start": float(min(t.min() for t in present)),
                                            "t_end": float(max(t.max() for t in present)),
                                            "duration_limit_s": None}),
        "ins_gnss_fusion.vehicle_profile": json.dumps(p.as_dict()),
        "ins_gnss_fusion.imu_mount": json.dumps({
            "parent": BASE_FRAME, "child": IMU_LINK, "convention": "flu",
            "rpy_rad": recording.mount_rpy.tolist(),
            "rpy_deg": np.degrees(recording.mount_rpy).tolist(),
            "quaternion_xyzw": list(tf.rotation),
            "what": "v_base = R v_imu, R = Rz(yaw) Ry(pitch) Rx(roll) (REP-103)"}),
        "ins_gnss_fusion.imu_time_offset": repr(recording.imu_time_offset),
        "ins_gnss_fusion.imu_time_drift": repr(recording.imu_time_drift),
        "ins_gnss_fusion.gnss_vel_valid": (
            "at their stamps" if p.gnss_vel_model == "true" else
            "half an epoch before their stamps: the backward difference of the fixes"),
        "ins_gnss_fusion.true_imu_biases": json.dumps({
            "gyro_rad_s": recording.gyro_bias.tolist(),
            "accel_m_s2": recording.accel_bias.tolist(),
            "axes": f"{IMU_LINK} (sensor), FRD"}),
    }
    if parameters is not None:
        custom["ins_gnss_fusion.parameters"] = json.dumps(parameters)
    return custom


def write_profile_bag(recording: VehicleRecording, out, *, storage: str = "mcap",
                      force: bool = False, tf_static: bool = True,
                      truth_rate: float | None = None,
                      progress: Callable[[float], Any] | None = None,
                      parameters: dict | None = None, wheel=None) -> BagWriteResult:
    """Write ``recording`` as a bag of the contract with :func:`bag_write.write_bag`.

    Topics: ``/imu/data`` (the sensor-axes data as stamped, frame ``imu_link``, covariances
    the white-noise variance of one sample), ``/gnss/fix_raw`` (stated covariance),
    ``/gnss/vel_raw`` (at its own stamps), ``/ground_truth/odometry`` and
    ``/ground_truth/fix`` (base_link, true time; decimated to about ``truth_rate`` Hz when
    given), and with ``tf_static`` one ``/tf_static`` message ``base_link -> imu_link``
    (:func:`mount_transform`) at the first stamp, offered transient local; with ``wheel`` (a
    :class:`~ins_gnss_fusion.data.wheel_sim.WheelRecording`) ``/wheel/odometry`` with its
    noise figures as the covariance. The custom data are
    those of :data:`bag_write.CUSTOM_KEYS` plus :data:`PROFILE_KEYS`.

    Parameters
    ----------
    recording : VehicleRecording
    out : path-like
        The bag directory to create.
    storage : {'mcap', 'sqlite3'}
    force : bool
        Replace the bag files of an existing bag at ``out``.
    tf_static : bool
        Write the mounting on ``/tf_static``.
    truth_rate : float, optional
        Decimate the truth topics to about this rate (Hz); default every IMU-rate sample.
    progress : callable, optional
        ``progress(fraction)``, as for :func:`write_bag`.
    parameters : dict, optional
        The fusion parameters a user would give for this car
        (:func:`ins_gnss_fusion.profiles.consumer_car.profile_parameters`), kept in the
        custom data.

    Returns
    -------
    BagWriteResult
    """
    p = recording.profile
    rate = recording.rate
    imu = ImuSeries(t=np.asarray(recording.t), gyro=np.asarray(recording.gyro),
                    accel=np.asarray(recording.accel),
                    gyro_cov=np.diag(p.gyro_arw ** 2 * rate),
                    accel_cov=np.diag(p.accel_vrw ** 2 * rate), frame_id=IMU_LINK)
    fixes = FixSeries(t=np.asarray(recording.fix_t), llh=np.asarray(recording.fix_llh),
                      cov_ned=np.diag(np.asarray(recording.fix_std_ned) ** 2))
    velocities = VelocitySeries(t=np.asarray(recording.vel_t),
                                vel_ned=np.asarray(recording.vel_ned),
                                cov_ned=np.diag(np.asarray(recording.vel_std_ned) ** 2))
    truth = _truth_series(recording, truth_rate)
    odometer = None if wheel is None else WheelSeries(
        t=np.asarray(wheel.t), speed=np.asarray(wheel.speed), yaw_rate=np.asarray(wheel.yaw_rate),
        speed_std=wheel.profile.noise_std_ms, yaw_rate_std=wheel.profile.yaw_rate_std_rads)
    custom = _profile_custom_data(recording, [imu.t, fixes.t, velocities.t, truth.t],
                                  tf_static, parameters)
    return write_bag(os.fspath(out), imu, fixes, velocities, truth, datum=recording.datum,
                     custom_data=custom, storage=storage, progress=progress, force=force,
                     static_transforms=[mount_transform(recording)] if tf_static else None,
                     wheel=odometer)
