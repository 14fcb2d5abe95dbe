"""The fusion parameters: one table, for the offline ``run`` and the node alike.

Every parameter has a name (dotted, as in ``config/fusion.yaml``), a default, a unit and a
meaning; :func:`validate` turns a mapping of values into a checked :class:`FusionParams`,
refusing bad values with a message that names the parameter, and :class:`FusionParams`
hands them out as typed sections (``imu``, ``gnss``, ``filter``, ``init``, ``node``).
``ins_gnss_fusion.ros.params`` declares exactly these parameters on the node;
``load_params_file`` reads the same YAML file (the ROS ``/**/ins_gnss_fusion:
ros__parameters:`` layout, any key rcl would apply to the node, or a flat mapping) offline.

The sensor defaults are a generic consumer-grade MEMS IMU (:data:`GENERIC_MEMS`), chosen
to be on the pessimistic side for that class so that an unconfigured filter is not
over-confident; no calibration (zero biases, zero lever arm) is assumed. Give your IMU's own
figures (``ins-gnss-fusion calibrate`` or its datasheet). The paper's experiment names its
profile explicitly: :func:`ins_gnss_fusion.profiles.turin.turin_parameters` (the Ekinox figures
and the Turin lever arm), which the Turin commands apply.
"""
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .core.aids import AidsConfig
from .core.attitude import mount_matrix
from .core.error_state import ClockStates, FilterConfig
from .core.imu_model import GENERIC_MEMS, ImuErrorModel
from .core.initialization import InitConfig
from .core.odometry import WheelConfig
from .core.sequencer import OrderingConfig
from .core.standstill import StandstillConfig
from .param_yaml import (NODE_NAME, names_node, param_sections, params_yaml,  # noqa: F401
                         section_applies, section_key, yaml_value)

def _generic3(name):
    return [GENERIC_MEMS[name]] * 3


@dataclass(frozen=True)
class Param:
    name: str
    default: object
    unit: str
    doc: str
    kind: str            # 'float', 'int', 'bool', 'str', 'vec3', 'vec9', 'floats'
    check: str = ""      # 'pos', 'nonneg', 'frac' (0, 1], 'ge1', 'prob0', choices 'a|b'


PARAMETERS = (
    # --- conventions and topics
    Param("imu_convention", "flu", "-", "body axes of imu/data: 'flu' (REP-145) or 'frd'",
          "str", "flu|frd"),
    Param("gnss_vel_type", "twist_with_covariance", "-",
          "message type of gnss/vel: 'twist_with_covariance' or 'twist' (TwistStamped)",
          "str", "twist_with_covariance|twist"),
    Param("queue_time", 1.0, "s", "input queue length in time: the depth of the inputs' QoS is "
          "queue_time x 1000 messages (any IMU rate up to 1 kHz)", "float", "pos"),
    Param("reliable_inputs", False, "-", "subscribe the inputs RELIABLE instead of best effort "
          "(sensor-data QoS): for lossless replays, where the publisher may wait", "bool"),
    Param("map_frame", "map", "-", "frame of the local ENU plane (REP-105 map)", "str"),
    Param("base_frame", "base_link", "-", "body frame: the child of map in odometry/filtered and "
          "of odom_frame in the odom input", "str"),
    Param("publish_tf", "map_to_base_link", "-", "the transform published: 'map_to_odom' "
          "(REP-105: map->odom from the fused pose and the odom input, on TF where tf2_ros "
          "imports and on the map_to_odom topic), 'map_to_base_link' (TF) or 'none'; the "
          "old true/false mean map_to_base_link/none", "str", "map_to_odom|map_to_base_link|none"),
    Param("odom_frame", "odom", "-", "frame of the local odometry (REP-105 odom, the parent of "
          "base_frame in the odom input)", "str"),
    Param("odom_max_age", 1.0, "s", "map_to_odom: a solution newer than the latest odom pose "
          "by at most this uses that pose (held); beyond it no map->odom", "float", "pos"),
    Param("transform_time_offset", 0.0, "s", "added to the stamp of the transforms (TF and "
          "map_to_odom), as robot_localization's: future-dating for TF consumers", "float",
          "nonneg"),
    Param("output_rate", 50.0, "Hz", "rate of odometry/filtered, fix/filtered and bias topics",
          "float", "pos"),
    Param("diagnostics_rate", 1.0, "Hz", "rate of the diagnostics message", "float", "pos"),
    Param("diagnostics_gnss_timeout", 10.0, "s", "diagnostics WARN when no GNSS update was "
          "applied for this long (a receiver or its topic down); a shorter gap is "
          "dead-reckoning, said in an OK report with its horizontal sigma", "float", "pos"),
    Param("diagnostics_max_std", 0.0, "m", "diagnostics WARN when the horizontal position "
          "sigma is above this (too uncertain for the vehicle's use; 0: no bound)", "float",
          "nonneg"),
    Param("sort_window", 0.0, "s",
          "hold inputs this long and process them in stamp order (0: process on arrival; late "
          "fixes are still applied exactly by rewinding)", "float", "nonneg"),
    Param("datum", [], "deg, deg, m",
          "origin of the map frame [lat, lon, h]; empty: the first valid fix", "floats"),
    # --- initialization
    Param("initial_state.mode", "auto", "-",
          "'auto' (position from the first fix, level from the accelerometers at rest, heading "
          "from the GNSS course when moving) or 'parameters' (the values below)",
          "str", "auto|parameters"),
    Param("initial_state.t", 0.0, "s", "stamp of the initial state (mode parameters; 0: the "
          "first IMU sample)", "float"),
    Param("initial_state.lat", 0.0, "deg", "latitude (mode parameters)", "float"),
    Param("initial_state.lon", 0.0, "deg", "longitude (mode parameters)", "float"),
    Param("initial_state.h", 0.0, "m", "ellipsoidal height (mode parameters)", "float"),
    Param("initial_state.vel_ned", [0.0, 0.0, 0.0], "m/s", "NED velocity (mode parameters)",
          "vec3"),
    Param("initial_state.rpy", [0.0, 0.0, 0.0], "rad",
          "roll, pitch, yaw of the FRD body w.r.t. NED, ZYX (mode parameters)", "vec3"),
    Param("initial_state.att_std", [0.05, 0.05, 0.2], "rad",
          "one-sigma of the initial roll, pitch, yaw", "vec3", "pos"),
    Param("initial_state.pos_std", [1.0, 1.0, 3.0], "m", "one-sigma of the initial N, E, D "
          "position", "vec3", "pos"),
    Param("initial_state.vel_std", [0.05, 0.05, 0.05], "m/s", "one-sigma of the initial NED "
          "velocity", "vec3", "pos"),
    Param("init.still_time", 1.0, "s", "auto mode: accelerometer averaging time at rest",
          "float", "pos"),
    Param("init.heading_speed", 3.0, "m/s", "auto mode: GNSS speed above which the course "
          "gives the heading", "float", "pos"),
    Param("init.heading_std", 0.1, "rad", "auto mode: one-sigma given to the course heading",
          "float", "pos"),
    Param("init.heading_source", "auto", "-", "auto mode: where the heading comes from: "
          "'course' (the GNSS course: the IMU's x axis points along the direction of "
          "travel), 'motion' (the specific force against the GNSS velocity changes: any "
          "mount, needs accelerations), 'auto' (the course where the motion agrees, the "
          "motion's where it does not; waits up to 30 s for it)", "str", "auto|course|motion"),
    # --- standstill detection (levelling, ZUPT, ZARU): block means, robust to vibration
    Param("standstill.window", 1.0, "s", "decision window of the standstill detector",
          "float", "pos"),
    Param("standstill.gyro_rate_max", 0.02, "rad/s", "largest 0.2 s block-mean rate (prior "
          "gyro bias removed) counted as still", "float", "pos"),
    Param("standstill.accel_dev_max", 0.2, "m/s^2", "largest deviation of a 0.2 s block-mean "
          "specific force from the window mean counted as still", "float", "pos"),
    Param("standstill.speed_max", 0.2, "m/s", "GNSS speed above which the standstill is "
          "vetoed (the second witness)", "float", "pos"),
    # --- land-vehicle aids
    Param("aids.zupt", True, "-", "zero-velocity update at standstill", "bool"),
    Param("aids.zaru", True, "-", "zero angular-rate update (gyro bias) at standstill", "bool"),
    Param("aids.nhc", False, "-", "non-holonomic constraint: no lateral or vertical body "
          "velocity (wheeled vehicles only; needs imu.mount_rpy)", "bool"),
    Param("aids.rate", 5.0, "Hz", "rate of the ZUPT and NHC updates", "float", "pos"),
    Param("aids.zupt_std", 0.02, "m/s", "one-sigma of the zero velocity", "float", "pos"),
    Param("aids.zaru_std", 1e-3, "rad/s", "one-sigma of a window's mean rate at rest",
          "float", "pos"),
    Param("aids.nhc_std", [0.1, 0.1], "m/s", "one-sigma of the lateral and vertical body "
          "velocity", "floats", "pos"),
    Param("aids.ins_speed_max", 2.0, "m/s", "the filter's horizontal speed above which a "
          "standstill the IMU detects is vetoed (the witness in a GNSS outage, when the GNSS "
          "speed is gone: an IMU without vibration looks still at a steady speed); well above "
          "what the INS drifts to in an outage, or a real stop is refused", "float", "pos"),
    Param("aids.ins_accel_max", 0.8, "m/s^2", "the filter's horizontal acceleration (the "
          "standstill window's mean specific force rotated by its attitude) above which a "
          "standstill the IMU detects is vetoed: steady braking keeps the specific force "
          "constant and looks still to the IMU (three times what a consumer IMU's turn-on "
          "bias and a tilt error of half a degree make at rest); 0 disables it",
          "float", "nonneg"),
    Param("aids.nhc_min_speed", 2.0, "m/s", "NHC only above this speed", "float", "nonneg"),
    Param("aids.nhc_max_rate", 0.3, "rad/s", "NHC only below this yaw rate", "float", "pos"),
    Param("aids.nhc_mount_rpy", [0.0, 0.0, 0.0], "rad", "the IMU's roll, pitch, yaw (FRD) in "
          "the frame of the NHC, whose x axis is the direction the vehicle moves in: a "
          "residual misalignment that imu.mount_rpy does not take out (estimated with "
          "aids.nhc_lever from a GNSS-aided drive by ins-gnss-fusion nhc-frame)", "vec3"),
    Param("aids.nhc_lever", [0.0, 0.0, 0.0], "m", "from the IMU to the point that does not "
          "slide sideways (the rear axle's centre), in the NHC frame (FRD): in a turn an IMU "
          "ahead of the axle moves sideways at the yaw rate times the distance", "vec3"),
    # --- wheel odometry (core/odometry.py)
    Param("wheel.enabled", False, "-", "fuse the forward wheel speed of wheel/odometry, with "
          "its scale factor error as a state", "bool"),
    Param("wheel.speed_std", 0.05, "m/s", "one-sigma of a wheel speed", "float", "pos"),
    Param("wheel.yaw_rate", False, "-", "fuse the odometry's yaw rate too", "bool"),
    Param("wheel.yaw_rate_std", 0.01, "rad/s", "one-sigma of that yaw rate", "float", "pos"),
    Param("wheel.lever", [0.0, 0.0, 0.0], "m", "from the IMU to the odometer's wheel (the "
          "rear axle's centre for a car's mean wheel speed), base_link FRD", "vec3"),
    Param("wheel.time_offset", 0.0, "s", "added to every wheel stamp", "float"),
    Param("wheel.scale", 0.0, "-", "prior mean of the odometer's scale factor error k (it "
          "reads 1 + k times the speed; ins-gnss-fusion calibrate writes it)", "float"),
    Param("wheel.scale_std", 0.02, "-", "prior one-sigma of k", "float", "pos"),
    Param("wheel.scale_rw", 1e-5, "1/sqrt(s)", "random walk of k (tyre wear, pressure, load)",
          "float", "nonneg"),
    # --- sensor error model (FRD body, per axis x, y, z)
    Param("imu.mount_rpy", [0.0, 0.0, 0.0], "rad", "orientation of the IMU frame in base_link "
          "(roll, pitch, yaw, REP-103, in the convention of imu_convention; with flu as in "
          "/tf_static): the IMU data are rotated into the vehicle frame", "vec3"),
    Param("imu.time_offset", 0.0, "s", "added to every IMU stamp (IMU stamps 0.25 s late: "
          "-0.25), at imu.time_epoch", "float"),
    Param("imu.time_drift", 0.0, "s/s", "rate of the IMU clock against GNSS time: a stamp t is "
          "corrected by imu.time_offset + imu.time_drift x (t - imu.time_epoch) (a logger's "
          "clock 250 ppm fast: -2.5e-4)", "float"),
    Param("imu.time_epoch", 0.0, "s", "the stamp at which imu.time_offset holds (0: the first "
          "IMU stamp the filter sees)", "float"),
    Param("imu.stamp_jitter", 0.0, "s", "standard deviation of the IMU stamps' jitter about "
          "the true sample times (a driver stamping on receipt or publish; calibrate "
          "measures it): process noise for the intervals it makes wrong (0: stamps exact)",
          "float", "nonneg"),
    Param("imu.gyro_range", 0.0, "rad/s", "the gyros' full scale (datasheet; 2000 deg/s = "
          "34.9): a sample with an axis at it is saturated, refused and bridged as an IMU "
          "gap; 0: not stated", "float", "nonneg"),
    Param("imu.accel_range", 0.0, "m/s^2", "the accelerometers' full scale (16 g = 156.9), "
          "as imu.gyro_range; 0: not stated", "float", "nonneg"),
    Param("imu.gyro_arw", _generic3("gyro_arw"), "rad/s/sqrt(Hz)", "gyro angle random walk (W_arw)",
          "vec3", "nonneg"),
    Param("imu.accel_vrw", _generic3("accel_vrw"), "m/s^2/sqrt(Hz)", "accelerometer velocity random "
          "walk (W_vrw)", "vec3", "nonneg"),
    Param("imu.gyro_rrw", _generic3("gyro_rrw"), "rad/s/sqrt(s)", "gyro bias random walk (W_rrw)",
          "vec3", "nonneg"),
    Param("imu.accel_rrw", _generic3("accel_rrw"), "m/s^2/sqrt(s)", "accelerometer bias random "
          "walk (W_accrw)", "vec3", "nonneg"),
    Param("imu.gyro_gm_std", _generic3("gyro_gm_std"), "rad/s", "gyro Gauss-Markov bias "
          "stationary sigma (bias instability)", "vec3", "nonneg"),
    Param("imu.gyro_gm_tau", _generic3("gyro_gm_tau"), "s", "gyro Gauss-Markov correlation time",
          "vec3", "pos"),
    Param("imu.accel_gm_std", _generic3("accel_gm_std"), "m/s^2", "accelerometer Gauss-Markov bias "
          "stationary sigma", "vec3", "nonneg"),
    Param("imu.accel_gm_tau", _generic3("accel_gm_tau"), "s", "accelerometer Gauss-Markov "
          "correlation time", "vec3", "pos"),
    Param("imu.gyro_bias", [0.0] * 3, "rad/s", "calibrated static gyro bias: prior "
          "mean of the estimate (FRD)", "vec3"),
    Param("imu.accel_bias", [0.0] * 3, "m/s^2", "calibrated static accelerometer "
          "bias: prior mean of the estimate (FRD)", "vec3"),
    Param("imu.gyro_turn_on_std", _generic3("gyro_turn_on_std"), "rad/s", "one-sigma of the "
          "constant gyro bias about its calibration", "vec3", "nonneg"),
    Param("imu.accel_turn_on_std", _generic3("accel_turn_on_std"), "m/s^2", "one-sigma of the "
          "constant accelerometer bias about its calibration", "vec3", "nonneg"),
    Param("imu.gyro_scale", [0.0] * 9, "-", "calibrated S_g = K_g + G_g, row-major 3x3",
          "vec9"),
    Param("imu.accel_scale", [0.0] * 9, "-", "calibrated S_a = K_a + G_a, row-major 3x3",
          "vec9"),
    # --- GNSS
    Param("gnss.lever_arm", [0.0, 0.0, 0.0], "m", "antenna position in the FRD body frame",
          "vec3"),
    Param("gnss.pos_std", [1.0, 1.0, 3.0], "m", "N, E, D one-sigma used when a fix has no "
          "covariance (COVARIANCE_TYPE_UNKNOWN)", "vec3", "pos"),
    Param("gnss.vel_std", [0.05, 0.05, 0.05], "m/s", "velocity one-sigma used when the twist "
          "has no covariance", "vec3", "pos"),
    Param("gnss.use_velocity", True, "-", "apply the GNSS velocities (each at its own stamp)",
          "bool"),
    Param("gnss.time_offset", 0.0, "s", "added to every GNSS stamp", "float"),
    Param("gnss.vel_time_offset", 0.0, "s", "added to the GNSS velocities' stamps besides "
          "gnss.time_offset: where the receiver's velocity is valid against its position (a "
          "velocity from the backward difference of 4 Hz positions: -0.125)", "float"),
    Param("gnss.pos_std_min", [0.005, 0.005, 0.01], "m", "floor of the N, E, D one-sigma of a "
          "fix: a receiver's stated sigma is raised to it (an RTK receiver's millimetres are "
          "not its accuracy); a sigma stated too small is the adaptive noise's to raise "
          "(filter.adaptive_window)", "vec3", "nonneg"),
    Param("gnss.vel_std_min", [0.02, 0.02, 0.02], "m/s", "floor of the N, E, D one-sigma of a "
          "GNSS velocity", "vec3", "nonneg"),
    Param("gnss.pos_rw", [0.0, 0.0, 0.0], "m/sqrt(s)", "random walk of the receiver's own "
          "position error, N, E, D (its slow wander: multipath, atmosphere, a float solution), "
          "as position process noise: the filter and the smoother follow the receiver's local "
          "fixes instead of averaging them over minutes, and the position sigmas grow by it "
          "in an outage. 0: white fix errors only (the paper). A post-processing setting: "
          "ins-gnss-fusion gnss-drift measures it from a recording's own fixes and "
          "velocities", "vec3", "nonneg"),
    # --- filter
    Param("filter.type", "ekf", "-", "the estimator: 'ekf' (the paper's error-state EKF) or "
          "'ukf' (the error-state sigma-point filter of the same 21 states: cubature points "
          "through the mechanization and the measurement models, core/ukf.py)", "str",
          "ekf|ukf"),
    Param("filter.cov_interval", 0.05, "s", "covariance propagation interval (0: every IMU "
          "sample); 10 samples at 200 Hz, 5 at 100 Hz", "float", "nonneg"),
    Param("filter.history", 2.0, "s", "IMU history kept to apply late fixes", "float", "pos"),
    Param("filter.max_imu_gap", 0.1, "s", "IMU interval counted as a gap", "float", "pos"),
    Param("filter.gap_accel_std", 2.0, "m/s^2", "over an IMU gap (an interval above "
          "max_imu_gap) the motion was not measured: the velocity variance grows by "
          "(this x gap)^2 and the position's by (this x gap^2 / 2)^2 (a car's manoeuvre)",
          "float", "nonneg"),
    Param("filter.gap_rate_std", 0.2, "rad/s", "over an IMU gap the attitude variance grows "
          "by (this x gap)^2 (the turn rate not measured)", "float", "nonneg"),
    Param("filter.reinit_gap", 5.0, "s", "an IMU gap longer than this ends the solution: "
          "the filter is re-initialized from the GNSS (auto-initialization, whatever "
          "initial_state.mode says: the stated state was the start's)", "float", "pos"),
    Param("filter.reinit_inconsistent", 0.0, "s", "a solution the consistency monitor "
          "(ins_gnss_fusion.health) judges an ERROR for this long is ended and the filter "
          "re-initialized from the GNSS (auto-initialization; at most once a minute); 0 "
          "(the default, until it is tried on more drives): never, the diagnostics say so",
          "float", "nonneg"),
    Param("filter.gate_probability", 0.9999, "-", "chi-square gate of each 3-dof innovation; "
          "0 disables the gate", "float", "prob0"),
    Param("filter.gate_reset_time", 5.0, "s", "after this long of consecutive gate rejections "
          "of one kind (GNSS position or velocity, or the ZUPT within one standstill), inflate "
          "its states' covariance by the innovation and apply it (re-anchor; counted as "
          "forced)", "float", "pos"),
    Param("filter.jump_time", 10.0, "s", "a refused GNSS kind whose innovation stepped "
          "between two fixes by more than the INS can drift in that time is a GNSS jump: it "
          "is refused (not forced) until a fix fits again or for at most this long, then "
          "re-anchored as after gate_reset_time", "float", "pos"),
    Param("filter.jump_min", 1.0, "m", "a step of the GNSS position smaller than this is "
          "never a jump (it is a drift, or a noise figure stated too small)", "float",
          "nonneg"),
    Param("filter.adaptive_window", 20.0, "s", "time constant of each GNSS kind's running mean "
          "of its normalized innovation (NIS per degree of freedom, with the stated "
          "covariance); the kind's covariance is scaled by that mean, within adaptive_min "
          "and adaptive_max (covariance matching: a receiver that states 1 cm and is off by "
          "10 cm is weighted as a 10 cm one, not refused); 0: off", "float", "nonneg"),
    Param("filter.adaptive_min", 0.25, "-", "smallest factor the adaptive noise puts on a "
          "measurement covariance (half its sigma): a receiver whose innovations hold less "
          "than its stated variance (an RTK error that is mostly slow, or a sigma stated "
          "too large) is believed that much more, once 20 of its innovations say so; 1: "
          "never below the stated", "float",
          "frac"),
    Param("filter.adaptive_max", 100.0, "-", "largest factor the adaptive noise puts on a "
          "measurement covariance (10x its sigma); at least 1", "float", "ge1"),
    Param("filter.gate_believes_receiver", True, "-", "a GNSS fix the gate refuses whose step "
          "from the receiver's previous fix agrees with the receiver's own velocity (the INS "
          "drifted, not the receiver) is applied at once, its position states inflated by "
          "the innovation; false: only after gate_reset_time of refusals", "bool"),
    Param("filter.clock_states", True, "-", "estimate the IMU clock's time offset against "
          "GNSS time and its drift as two more filter states (beyond the paper): what is left "
          "after imu.time_offset and imu.time_drift, e.g. a driver's latency", "bool"),
    Param("filter.clock_offset_std", 0.1, "s", "prior one-sigma of that offset", "float",
          "pos"),
    Param("filter.clock_drift_std", 3e-4, "s/s", "prior one-sigma of its drift (300 ppm)",
          "float", "pos"),
    Param("filter.clock_offset_rw", 2e-4, "s/sqrt(s)", "random walk of the offset (a "
          "latency that wanders)", "float", "nonneg"),
    Param("filter.clock_drift_rw", 1e-7, "s/s/sqrt(s)", "random walk of its drift", "float",
          "nonneg"),
)

BY_NAME = {p.name: p for p in PARAMETERS}


@dataclass(frozen=True)
class GnssConfig:
    """The ``gnss.*`` section.

    The antenna lever arm (m, FRD), the one-sigmas used when a message has no covariance
    (m, m/s, NED), and whether velocities are used.
    """

    lever_arm_b: np.ndarray
    pos_std: np.ndarray
    vel_std: np.ndarray
    use_velocity: bool
    time_offset: float = 0.0
    pos_std_min: np.ndarray = None
    vel_std_min: np.ndarray = None
    vel_time_offset: float = 0.0


@dataclass(frozen=True)
class FilterSection:
    """The ``filter.*`` section: the estimator's settings and the time ordering's."""

    estimator: FilterConfig
    ordering: OrderingConfig


@dataclass(frozen=True)
class NodeConfig:
    """The parameters of the ROS edge (topics, frames, rates, QoS) and the sort window."""

    imu_convention: str
    gnss_vel_type: str
    queue_time: float
    reliable_inputs: bool
    map_frame: str
    base_frame: str
    publish_tf: str
    odom_frame: str
    odom_max_age: float
    transform_time_offset: float
    output_rate: float
    diagnostics_rate: float
    diagnostics_gnss_timeout: float
    diagnostics_max_std: float
    sort_window: float
    datum: tuple


#: the values of ``publish_tf``
TF_MODES = ("map_to_odom", "map_to_base_link", "none")


#: ImuErrorModel field -> imu.* parameter name (the scale factors are reshaped apart)
_IMU_FIELDS = {"gyro_bias": "gyro_bias", "accel_bias": "accel_bias", "arw": "gyro_arw",
               "vrw": "accel_vrw", "gyro_rrw": "gyro_rrw", "accel_rrw": "accel_rrw",
               "gyro_gm_std": "gyro_gm_std", "gyro_gm_tau": "gyro_gm_tau",
               "accel_gm_std": "accel_gm_std", "accel_gm_tau": "accel_gm_tau",
               "gyro_turn_on_std": "gyro_turn_on_std", "accel_turn_on_std": "accel_turn_on_std"}


@dataclass(frozen=True)
class FusionParams:
    """Validated parameter values, by name and as typed sections.

    By name (``params['imu.gyro_arw']``) and as typed
    sections (``params.imu``, ``params.gnss``, ``params.filter``, ``params.init``,
    ``params.node``).
    """

    values: dict

    def __getitem__(self, name):
        return self.values[name]

    @property
    def imu(self) -> ImuErrorModel:
        v = self.values
        fields = {f: np.array(v["imu." + name]) for f, name in _IMU_FIELDS.items()}
        return ImuErrorModel(gyro_scale=np.array(v["imu.gyro_scale"]).reshape(3, 3),
                             accel_scale=np.array(v["imu.accel_scale"]).reshape(3, 3), **fields)

    @property
    def gnss(self) -> GnssConfig:
        v = self.values
        return GnssConfig(np.array(v["gnss.lever_arm"]), np.array(v["gnss.pos_std"]),
                          np.array(v["gnss.vel_std"]), v["gnss.use_velocity"],
                          v["gnss.time_offset"], np.array(v["gnss.pos_std_min"]),
                          np.array(v["gnss.vel_std_min"]), v["gnss.vel_time_offset"])

    @property
    def mount(self):
        """``M`` (3 x 3): the IMU's FRD vectors to the vehicle's (``imu.mount_rpy``)."""
        return mount_matrix(self.values["imu.mount_rpy"], self.values["imu_convention"])

    @property
    def standstill(self) -> StandstillConfig:
        v = self.values
        return StandstillConfig(window=v["standstill.window"],
                                gyro_rate_max=v["standstill.gyro_rate_max"],
                                accel_dev_max=v["standstill.accel_dev_max"],
                                speed_max=v["standstill.speed_max"])

    @property
    def aids(self) -> AidsConfig:
        v = self.values
        return AidsConfig(zupt=v["aids.zupt"], zaru=v["aids.zaru"], nhc=v["aids.nhc"],
                          rate=v["aids.rate"], zupt_std=v["aids.zupt_std"],
                          zaru_std=v["aids.zaru_std"], nhc_std=tuple(v["aids.nhc_std"]),
                          nhc_min_speed=v["aids.nhc_min_speed"],
                          nhc_max_rate=v["aids.nhc_max_rate"],
                          nhc_mount_rpy=tuple(v["aids.nhc_mount_rpy"]),
                          nhc_lever=tuple(v["aids.nhc_lever"]),
                          ins_speed_max=v["aids.ins_speed_max"],
                          ins_accel_max=v["aids.ins_accel_max"] or None,
                          standstill=self.standstill)

    @property
    def filter(self) -> FilterSection:
        v = self.values
        gate = v["filter.gate_probability"]
        estimator = FilterConfig(imu=self.imu, cov_interval=v["filter.cov_interval"],
                                 gate_probability=None if gate == 0.0 else gate,
                                 gate_reset_time=v["filter.gate_reset_time"],
                                 jump_time=v["filter.jump_time"], jump_min=v["filter.jump_min"],
                                 gap_time=v["filter.max_imu_gap"],
                                 gap_accel_std=v["filter.gap_accel_std"],
                                 gap_rate_std=v["filter.gap_rate_std"],
                                 pos_rw=tuple(v["gnss.pos_rw"]), clock=self.clock,
                                 wheel_scale=self.wheel.scale_state,
                                 adaptive_window=v["filter.adaptive_window"],
                                 adaptive_min=v["filter.adaptive_min"],
                                 adaptive_max=v["filter.adaptive_max"],
                                 believe_receiver=v["filter.gate_believes_receiver"],
                                 stamp_jitter=v["imu.stamp_jitter"])
        return FilterSection(estimator, OrderingConfig(v["filter.history"],
                                                       v["filter.max_imu_gap"]))

    @property
    def clock(self) -> ClockStates | None:
        """The clock states' settings, or None when ``filter.clock_states`` is off."""
        v = self.values
        if not v["filter.clock_states"]:
            return None
        return ClockStates(offset_std=v["filter.clock_offset_std"],
                           drift_std=v["filter.clock_drift_std"],
                           offset_rw=v["filter.clock_offset_rw"],
                           drift_rw=v["filter.clock_drift_rw"])

    @property
    def wheel(self) -> WheelConfig:
        v = self.values
        return WheelConfig(**{name: (tuple(v["wheel." + name]) if name == "lever" else
                                     v["wheel." + name]) for name in WheelConfig.__annotations__})

    @property
    def init(self) -> InitConfig:
        v = self.values
        t0 = v["initial_state.t"]
        return InitConfig(
            mode=v["initial_state.mode"], still_time=v["init.still_time"],
            standstill=self.standstill, heading_speed=v["init.heading_speed"],
            heading_std=v["init.heading_std"], heading_source=v["init.heading_source"],
            t0=None if t0 == 0.0 else float(t0),
            llh=np.array([math.radians(v["initial_state.lat"]),
                          math.radians(v["initial_state.lon"]), v["initial_state.h"]]),
            vel_ned=np.array(v["initial_state.vel_ned"]), rpy=np.array(v["initial_state.rpy"]),
            att_std=np.array(v["initial_state.att_std"]),
            pos_std=np.array(v["initial_state.pos_std"]),
            vel_std=np.array(v["initial_state.vel_std"]))

    @property
    def node(self) -> NodeConfig:
        v = self.values
        names = NodeConfig.__dataclass_fields__
        return NodeConfig(**{k: (tuple(v[k]) if k == "datum" else v[k]) for k in names})


#: how the kinds read in a message
_KIND_WORDS = {"float": "a number", "int": "a whole number", "bool": "true or false",
               "str": "text", "vec3": "3 numbers", "vec9": "9 numbers", "floats": "numbers"}


def _invalid(p: Param, value):
    return (f"{p.name}: invalid value {value!r} (expected {_KIND_WORDS.get(p.kind, p.kind)}, "
            f"unit {p.unit})")


def coerce(p: Param, value):
    """One parameter value checked and converted to its kind (else ValueError)."""
    name = p.name
    try:
        if p.kind == "float":
            out = float(value)
            if not math.isfinite(out):
                raise ValueError
        elif p.kind == "int":
            if isinstance(value, bool) or float(value) != int(value):
                raise ValueError
            out = int(value)
        elif p.kind == "bool":
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError
            out = bool(value)
        elif p.kind == "str":
            if not isinstance(value, str):
                raise ValueError
            out = value
        else:
            out = [float(x) for x in value]
            n = {"vec3": 3, "vec9": 9}.get(p.kind)
            if n is not None and len(out) != n:
                raise ValueError(f"{name}: expected {n} numbers, got {len(out)}")
            if not all(math.isfinite(x) for x in out):
                raise ValueError
    except ValueError as exc:
        # our own messages name the parameter; Python's ("could not convert string to
        # float: 'abc'") do not, and are replaced
        own = str(exc).startswith(name + ":")
        raise ValueError(str(exc) if own else _invalid(p, value)) from None
    except TypeError:
        raise ValueError(_invalid(p, value)) from None
    nums = out if isinstance(out, list) else [out] if p.kind in ("float", "int") else []
    if p.check == "pos" and any(x <= 0 for x in nums):
        raise ValueError(f"{name}: must be positive, got {value!r} ({p.unit})")
    if p.check == "nonneg" and any(x < 0 for x in nums):
        raise ValueError(f"{name}: must not be negative, got {value!r} ({p.unit})")
    if p.check == "frac" and not 0.0 < out <= 1.0:
        raise ValueError(f"{name}: must lie in (0, 1], got {value!r}")
    if p.check == "ge1" and not out >= 1.0:
        raise ValueError(f"{name}: must be at least 1, got {value!r}")
    if p.check == "prob0" and not (out == 0.0 or 0.0 < out < 1.0):
        raise ValueError(f"{name}: must be 0 (off) or a probability in (0, 1), got {value!r}")
    if "|" in p.check and out not in p.check.split("|"):
        raise ValueError(f"{name}: unknown value {value!r}; expected one of "
                         f"{', '.join(p.check.split('|'))}")
    return out


def validate(values: dict | None = None) -> FusionParams:
    """Defaults overridden by ``values``; unknown names, bad values: ValueError."""
    values = dict(values or {})
    unknown = sorted(set(values) - set(BY_NAME))
    if unknown:
        raise ValueError(f"unknown parameter(s): {', '.join(unknown)}")
    tf_mode = values.get("publish_tf", "none")
    if isinstance(tf_mode, (bool, np.bool_)):       # the old boolean form
        values["publish_tf"] = "map_to_base_link" if tf_mode else "none"
    elif tf_mode not in TF_MODES:
        raise ValueError(f"publish_tf: invalid value {tf_mode!r}; expected one of "
                         f"{', '.join(TF_MODES)} (or true / false, the old form)")
    out = {}
    for p in PARAMETERS:
        out[p.name] = coerce(p, values.get(p.name, p.default))
    if out["publish_tf"] == "map_to_odom" and out["odom_frame"] in (out["map_frame"],
                                                                      out["base_frame"]):
        raise ValueError(f"odom_frame: '{out['odom_frame']}' must differ from map_frame and "
                         f"base_frame (publish_tf: map_to_odom)")
    if len(out["aids.nhc_std"]) != 2:
        raise ValueError("aids.nhc_std: expected 2 numbers (lateral, vertical), got "
                         f"{len(out['aids.nhc_std'])}")
    datum = out["datum"]
    if datum and len(datum) != 3:
        raise ValueError("datum: expected [] or [lat_deg, lon_deg, h_m]")
    for name, lat, lon in (("datum", *(datum[:2] if datum else (0.0, 0.0))),
                           ("initial_state", out["initial_state.lat"],
                            out["initial_state.lon"])):
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ValueError(f"{name}: latitude must lie in [-90, 90] and longitude in "
                             f"[-180, 180] degrees, got {lat}, {lon}")
    return FusionParams(out)


def nest(values: dict) -> dict:
    """Dotted names to nested mappings (the params-file layout)."""
    nested = {}
    for key, val in values.items():
        d = nested
        parts = key.split(".")
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = val
    return nested


def _flatten(d, prefix=""):
    flat = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            flat.update(_flatten(v, key + "."))
        else:
            flat[key] = v
    return flat


def load_params_file(path) -> dict:
    """Parameter values from a YAML file (params-file layout or flat), unvalidated."""
    try:
        with open(path, encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read parameters file ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc.__class__.__name__})") from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: expected a mapping of parameters")
    # the sections rcl gives the node in the root namespace, in the file's order; else
    # those for it in one other namespace (a file for the node in /robot); a file with
    # none: the node's bare mapping, or the flat layout
    sections = param_sections(doc)
    chosen = [p for k, p in sections if section_applies(k, "/" + NODE_NAME)]
    if not chosen:
        named = [(k, p) for k, p in sections if names_node(k, NODE_NAME)]
        spaces = sorted({k.rsplit("/", 1)[0] or "/" for k, _ in named})
        if len(spaces) > 1:
            raise ValueError(f"{path}: sections for the node in {len(spaces)} namespaces "
                             f"({', '.join(spaces)}): give the one file of the one meant")
        chosen = [p for _, p in named]
    if not chosen and isinstance(doc.get(NODE_NAME), dict):
        chosen = [doc[NODE_NAME]]
    if not chosen:
        return _flatten(doc)
    flat = {}
    for section in chosen:
        flat.update(_flatten(section))
    return flat


# ---------------------------------------------------------------------------------- files
def write_params_file(path, values, header=()):
    """A fusion-node parameters file of ``values``; returns the Path.

    Validated first (nothing is written when they fail), under the comment lines
    ``header``.
    """
    validate(values)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(params_yaml(values, header), encoding="utf-8")
    return path
