"""``calibrate``'s look at the vehicle: is it wheeled, and its constraints.

A car neither slides sideways nor leaves the road: in the frame of its direction of motion
its body velocity has no lateral or vertical part but for the sideslip of a turn at a
point ahead of the rear axle. :func:`ground_vehicle` runs the filter over the first
:data:`SPAN_S` seconds of the recording with the calibrated parameters (auto-initialized,
GNSS on, no constraint), measures that frame and what is left across it
(:func:`~ins_gnss_fusion.analysis.nhc_frame.estimate_nhc_frame`, as ``nhc-frame`` does), and
calls the vehicle wheeled when both the lateral velocity (lever taken out) and the vertical
one stay below :data:`WHEELED_MAX_MS` RMS: a handheld device or a walking person, whose
body turns against its course, does not. It then gives the NHC on, its frame, lever and a
sigma of twice what is left (at least the default), and ZUPT and ZARU at stops.

:func:`wheel_odometer` gives a bag's wheel odometry (``/wheel/odometry``) its scale factor
and time offset against the GNSS speed
(:func:`~ins_gnss_fusion.analysis.wheel_scale.fit_wheel_scale`) and turns it on: the scale's
prior sigma twice the fit's (at least WHEEL_SCALE_STD_MIN, a tyre's radius changes with
load and pressure).
"""
from dataclasses import dataclass, field

import numpy as np

from .. import config
from ..analysis.nhc_frame import NhcFrame, estimate_nhc_frame
from ..analysis.wheel_scale import fit_wheel_scale
from ..data.outages import OutageSchedule
from .bag_run import node_parameters, rebuild

#: the span of the recording the filter runs over to see the vehicle, s
SPAN_S = 600.0
#: the largest RMS lateral (lever out) and vertical body velocity of a wheeled vehicle, m/s
WHEELED_MAX_MS = 0.25
#: GNSS velocity epochs faster than the NHC's speed a recording needs to be looked at
MOVING_EPOCHS = 100
#: the smallest prior one-sigma of the odometer's scale factor written
WHEEL_SCALE_STD_MIN = 0.001


@dataclass
class GroundVehicle:
    """What :func:`ground_vehicle` found.

    What :func:`ground_vehicle` found: ``wheeled``, the parameter ``values`` to write
    (empty when not wheeled), the ``frame`` measured (or None) and ``note`` (a line).
    """

    wheeled: bool
    values: dict = field(default_factory=dict)
    frame: NhcFrame | None = None
    note: str = ""


def _clipped(arrays, t_end):
    """The IMU and GNSS of ``arrays`` up to ``t_end`` (s)."""
    imu = {k: np.asarray(v)[arrays["imu"]["t"] <= t_end] for k, v in arrays["imu"].items()
           if k in ("t", "gyro", "accel")}
    gnss = dict(arrays["gnss"])
    for stamp, keys in (("t", ("t", "llh", "pos_cov_ned", "std_pos_ned", "status")),
                        ("vel_t", ("vel_t", "vel_n", "vel_cov_ned", "std_vel_ned"))):
        if stamp in gnss:
            keep = np.asarray(gnss[stamp]) <= t_end
            for k in keys:
                if k in gnss:
                    gnss[k] = np.asarray(gnss[k])[keep]
    return {**arrays, "imu": imu, "gnss": gnss, "truth": {}}


def _moving_epochs(gnss, speed):
    vel = gnss.get("vel_n")
    if vel is None or len(vel) == 0:
        return 0
    return int(np.count_nonzero(np.hypot(vel[:, 0], vel[:, 1]) > speed))


def ground_vehicle(arrays, values, log=lambda m: None) -> GroundVehicle:
    """Whether the vehicle is wheeled, and its constraints (module docstring).

    Parameters
    ----------
    arrays : dict
        ``read_bag_arrays`` of the recording.
    values : dict
        The calibrated parameters (mount, timing, noise); the rest keep their defaults.
    log : callable
        Progress lines.
    """
    speed = float(config.BY_NAME["aids.nhc_min_speed"].default)
    if _moving_epochs(arrays["gnss"], speed) < MOVING_EPOCHS:
        return GroundVehicle(False, note=f"aids.nhc: fewer than {MOVING_EPOCHS} GNSS "
                                         f"velocities faster than {speed:g} m/s: not looked for")
    t_first = float(arrays["imu"]["t"][0])
    part = _clipped(arrays, t_first + SPAN_S)
    run_values = node_parameters(None, t_first, {**values, "aids.nhc": False}, 10.0)
    log(f"calibrate: the filter over the first {min(SPAN_S, part['imu']['t'][-1] - t_first):.0f}"
        f" s to see the vehicle")
    try:
        sol = rebuild(part, run_values, OutageSchedule.none(), t_first, 10.0).solution
    except ValueError as exc:
        return GroundVehicle(False, note=f"aids.nhc: the filter did not run ({exc})")
    frame = estimate_nhc_frame(sol, min_speed=speed)
    if frame is None:
        return GroundVehicle(False, note=f"aids.nhc: fewer than 100 GNSS-aided rows driving "
                                         f"straight faster than {speed:g} m/s")
    what = (f"lateral {frame.lateral_rms_lever:.3f} m/s RMS (lever {frame.lever[0]:+.2f} m "
            f"taken out), vertical {frame.vertical_rms:.3f} m/s, over {frame.samples} rows at "
            f"{frame.median_speed:.1f} m/s median")
    if not (frame.lateral_rms_lever <= WHEELED_MAX_MS and frame.vertical_rms <= WHEELED_MAX_MS):
        return GroundVehicle(False, frame=frame, note=f"aids.nhc: not a wheeled vehicle "
                                                      f"({what}; a car's stay below "
                                                      f"{WHEELED_MAX_MS:g} m/s)")
    floor = config.BY_NAME["aids.nhc_std"].default
    std = [round(max(floor[0], 2.0 * frame.lateral_rms_lever), 3),
           round(max(floor[1], 2.0 * frame.vertical_rms), 3)]
    out = {"aids.nhc": True, "aids.zupt": True, "aids.zaru": True,
           "aids.nhc_mount_rpy": [round(float(x), 5) for x in frame.rpy],
           "aids.nhc_lever": [round(float(x), 3) for x in frame.lever],
           "aids.nhc_std": std}
    return GroundVehicle(True, out, frame, f"aids.nhc on: a wheeled ground vehicle ({what}); "
                                           f"frame and lever as nhc-frame measures them, "
                                           f"sigma twice what is left")


def wheel_odometer(arrays, values):
    """``(values, note)`` of a bag's wheel odometry: on, its scale and time offset.

    ``values`` the parameters calibrated so far (``gnss.vel_time_offset``). No values when
    the bag has no wheel odometry, no GNSS velocity or the scale is not determined; the note
    says why ('' without odometry).
    """
    wheel, gnss = arrays.get("wheel") or {}, arrays.get("gnss") or {}
    if not wheel:
        return {}, ""
    if not len(gnss.get("vel_t", ())):
        return {}, "wheel.scale: not determined (the bag has no GNSS velocity)"
    fit = fit_wheel_scale(wheel["t"], wheel["speed"], gnss["vel_t"], gnss["vel_n"],
                          vel_time_offset=float(values.get("gnss.vel_time_offset", 0.0)))
    if not fit.determined:
        return {}, fit.note
    out = {"wheel.enabled": True, "wheel.scale": round(fit.scale, 6),
           "wheel.scale_std": round(max(2.0 * fit.scale_std, WHEEL_SCALE_STD_MIN), 6)}
    if fit.time_offset_std is not None:
        out["wheel.time_offset"] = round(fit.time_offset, 4)
    return out, "wheel.enabled: " + fit.note
