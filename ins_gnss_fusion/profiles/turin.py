"""The paper's experiment as parameter values: the Ekinox IMU of the Turin drive.

The values come with and without the land-vehicle aids. The commands that run the Turin drive
apply these explicitly; a user's own IMU starts from the package's generic defaults
(``config/fusion.yaml``).
"""
import numpy as np

from ..data.turin import EKINOX, TURIN_LEVER_ARM, EkinoxParams, ekinox_model


def turin_parameters(params: EkinoxParams = EKINOX) -> dict:
    """The parameter values of the paper's experiment.

    They are the Ekinox noise figures, calibrated biases and initial alignment error (of
    ``params``, by default the dataset's), and the Turin lever arm. The commands that run the Turin
    drive apply these explicitly; a user's own IMU starts from the package's generic defaults
    (``config/fusion.yaml``).

    The paper's run has no land-vehicle aids (``aids.zupt``, ``aids.zaru`` and ``aids.nhc``
    are off here; ``turin_aids_parameters`` is the profile with them) and no clock states
    (``filter.clock_states`` off: the dataset's IMU and GNSS share one time base).
    """
    m = ekinox_model(params)
    vals = {"imu.gyro_arw": m.arw, "imu.accel_vrw": m.vrw, "imu.gyro_rrw": m.gyro_rrw,
            "imu.accel_rrw": m.accel_rrw, "imu.gyro_gm_std": m.gyro_gm_std,
            "imu.gyro_gm_tau": m.gyro_gm_tau, "imu.accel_gm_std": m.accel_gm_std,
            "imu.accel_gm_tau": m.accel_gm_tau, "imu.gyro_bias": m.gyro_bias,
            "imu.accel_bias": m.accel_bias, "imu.gyro_turn_on_std": m.gyro_turn_on_std,
            "imu.accel_turn_on_std": m.accel_turn_on_std,
            "initial_state.att_std": params.ini_align_err, "gnss.lever_arm": TURIN_LEVER_ARM}
    out = {k: [float(x) for x in np.asarray(v, dtype=float).ravel()] for k, v in vals.items()}
    # the paper's filter: its 21 states, no clock states (the dataset's IMU and GNSS share
    # one time base), the stated GNSS noise (no adaptive scaling), the gate of the earlier
    # runs (a refused fix waits gate_reset_time), no land-vehicle aids
    out.update({"aids.zupt": False, "aids.zaru": False, "aids.nhc": False,
                "filter.clock_states": False, "filter.adaptive_window": 0.0,
                "filter.gate_believes_receiver": False})
    return out


#: The Ekinox's residual misalignment to the car's direction of motion (rad, FRD roll, pitch,
#: yaw of the IMU in the NHC frame; 1.07 deg of yaw, 1.00 deg of pitch) and the point that
#: does not slide (the rear axle, 0.39 m behind the IMU), from ``ins-gnss-fusion nhc-frame``
#: without a truth. How they were measured and what each one is worth: see
#: docs/notes/profiles.md, "ins_gnss_fusion.profiles.turin".
TURIN_NHC_MOUNT_RPY = (0.0, -0.01742, -0.01865)
TURIN_NHC_LEVER = (-0.394, 0.0, 0.0)
#: the NHC sigmas (lateral, vertical, m/s): the lateral one is set above what is left of the
#: lateral velocity in that frame, which varies slowly (side slip; docs/notes/profiles.md);
#: the vertical one stays the default
TURIN_NHC_STD = (0.055, 0.1)


def turin_aids_parameters(params: EkinoxParams = EKINOX) -> dict:
    """:func:`turin_parameters` with the land-vehicle aids on.

    These are the parameters of ``run --aids`` on Turin: ZUPT and ZARU at the stops, NHC while
    driving, at the rear axle (TURIN_NHC_LEVER) in the frame of TURIN_NHC_MOUNT_RPY.
    """
    out = turin_parameters(params)
    out.update({"aids.zupt": True, "aids.zaru": True, "aids.nhc": True,
                "aids.nhc_mount_rpy": list(TURIN_NHC_MOUNT_RPY),
                "aids.nhc_lever": list(TURIN_NHC_LEVER), "aids.nhc_std": list(TURIN_NHC_STD)})
    return out
