"""A seeded synthetic drive for the node and initialization tests (and bench/node_latency.py).

The vehicle stands still for ``rest`` seconds (slightly tilted), accelerates smoothly to
``speed``, and drives two smooth turns. The trajectory is made at 10 Hz (analytic speed and
heading, position integrated on a 1 kHz grid in the tangent plane at the start), turned into
the 200 Hz truth and the error-free IMU by :func:`ins_gnss_fusion.data.synth.synthesize_imu`
(splines + :func:`ins_gnss_fusion.core.mechanization.inverse_steps`), and corrupted with the
Ekinox error model (``ekinox_model().simulate`` inside ``synthesize_imu``). GNSS at
5 Hz: the antenna (lever arm) position and velocity from the truth plus white noise of the
stated sigmas, on the IMU stamps.

:func:`messages` turns a drive into ROS messages (Imu in FLU, NavSatFix with a
DIAGONAL_KNOWN ENU covariance, TwistWithCovarianceStamped in ENU), all on nanosecond
stamps; :func:`offline_inputs` turns those same messages back into the arrays and
:mod:`~ins_gnss_fusion.core.measurements` objects the offline run takes, through the
node's own conversions, so the node and the offline run see identical numbers.
"""
import math
from dataclasses import dataclass

import numpy as np

from ins_gnss_fusion.data.turin import ekinox_model

from ins_gnss_fusion import frames
from ins_gnss_fusion.core import earth, measurements
from ins_gnss_fusion.core.attitude import dcm_from_quat
from ins_gnss_fusion.core.imu_model import ImuErrorModel
from ins_gnss_fusion.data.synth import synthesize_imu
from ins_gnss_fusion.data.turin import Reference

T_BASE = 388800.0            # a GPS time of week (s): stamps like the Turin data's
LLH0 = np.array([math.radians(45.0628), math.radians(7.6617), 250.0])
LEVER_ARM = np.array([0.0, 0.0, -0.219])
POS_STD = np.array([0.5, 0.5, 1.0])      # N, E, D (m)
VEL_STD = np.array([0.05, 0.05, 0.05])   # m/s


@dataclass
class Drive:
    t: np.ndarray            # (n,) IMU stamps (s, on whole nanoseconds)
    gyro: np.ndarray         # (n, 3) FRD rad/s
    accel: np.ndarray        # (n, 3) FRD m/s^2
    truth: object            # ins_gnss_fusion.data.synth.Truth
    gnss_idx: np.ndarray     # IMU indices of the GNSS epochs
    gnss_llh: np.ndarray     # (m, 3) antenna llh (rad, m), noisy
    gnss_vel: np.ndarray     # (m, 3) antenna NED velocity, noisy
    rest: float
    move_t: float            # first stamp with speed > 0


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u - np.sin(2.0 * np.pi * u) / (2.0 * np.pi)


def make_drive(duration=60.0, rest=10.0, speed=12.0, heading0=math.radians(40.0), seed=0,
               errors="ekinox", ramp=8.0):
    """The drive (module docstring); ``errors`` 'ekinox' or None (error-free IMU).

    ``ramp``: the seconds from rest to ``speed`` (a cosine: a longer one creeps off).
    """
    fine = np.arange(0.0, duration + 1e-9, 1e-3)
    v = speed * 0.5 * (1.0 - np.cos(np.pi * np.clip((fine - rest) / ramp, 0.0, 1.0)))
    psi = (heading0 + math.radians(90.0) * _smoothstep((fine - (rest + 14.0)) / 8.0)
           - math.radians(60.0) * _smoothstep((fine - (rest + 32.0)) / 6.0))
    vn, ve = v * np.cos(psi), v * np.sin(psi)
    dt = np.diff(fine)
    north = np.concatenate([[0.0], np.cumsum(0.5 * (vn[1:] + vn[:-1]) * dt)])
    east = np.concatenate([[0.0], np.cumsum(0.5 * (ve[1:] + ve[:-1]) * dt)])
    moving = np.clip((fine - rest) / ramp, 0.0, 1.0)
    down = -1.5 * np.sin(2.0 * np.pi * fine / 45.0) * moving
    step = 100                                   # 10 Hz reference epochs
    sel = slice(0, None, step)
    llh = earth.ned_to_llh(np.column_stack([north[sel], east[sel], down[sel]]), LLH0)
    tr = fine[sel]
    roll = -0.02 + 0.01 * np.sin(2.0 * np.pi * tr / 17.0) * moving[sel]
    pitch = 0.03 + 0.008 * np.sin(2.0 * np.pi * tr / 23.0) * moving[sel]
    ref = Reference(t=T_BASE + tr, lat=llh[:, 0], lon=llh[:, 1], h=llh[:, 2],
                    vel_n=np.zeros((tr.size, 3)), roll=roll, pitch=pitch, yaw=psi[sel])
    model = ekinox_model() if errors == "ekinox" else None
    res = synthesize_imu(ref, model, seed=seed)
    truth = res.truth
    # whole-nanosecond stamps, as a message carries them
    t = np.round((truth.t - T_BASE) * 1e9) * 1e-9 + T_BASE
    rng = np.random.default_rng(seed + 1000)
    idx = np.arange(0, t.size, 40)[1:]
    mat_nb = np.swapaxes(dcm_from_quat(truth.quat[idx]), -1, -2)
    g_llh, g_vel = [], []
    for j, k in enumerate(idx):
        la = measurements.antenna_llh(truth.llh[k], mat_nb[j], LEVER_ARM)
        w_in = earth.rate_ie_n(truth.llh[k, 0]) + earth.rate_en_n(truth.llh[k, 0],
                                                                  truth.llh[k, 2], truth.vel_n[k])
        omega_nb = res.gyro_true[k] - mat_nb[j].T @ w_in
        va = measurements.antenna_velocity(truth.vel_n[k], mat_nb[j], omega_nb, LEVER_ARM)
        dn = POS_STD * rng.standard_normal(3)
        m, n = earth.radii(la[0])
        g_llh.append(la + np.array([dn[0] / (m + la[2]), dn[1] / ((n + la[2]) * math.cos(la[0])),
                                    -dn[2]]))
        g_vel.append(va + VEL_STD * rng.standard_normal(3))
    move = np.flatnonzero(np.linalg.norm(truth.vel_n, axis=1) > 1e-3)
    return Drive(t=t, gyro=np.array(res.imu.gyro), accel=np.array(res.imu.accel), truth=truth,
                 gnss_idx=idx, gnss_llh=np.array(g_llh), gnss_vel=np.array(g_vel), rest=rest,
                 move_t=float(t[move[0]]) if move.size else math.inf)


def at_half_rate(drive):
    """The same drive sampled at half the IMU rate: sample ``k`` of the new record is the
    mean of samples ``2k - 1`` and ``2k`` of the old one (a sample is the mean over its
    interval, so the pair's mean is exactly the sample over their joint interval); the
    truth at the kept stamps, the GNSS epochs (all on even indices) kept."""
    import dataclasses
    if np.any(drive.gnss_idx % 2):
        raise ValueError("a GNSS epoch on an odd IMU index")
    keep = np.arange(0, drive.t.size, 2)
    later = np.clip(keep - 1, 0, None)

    def pair(x):
        out = 0.5 * (x[later] + x[keep])
        out[0] = x[0]
        return out
    truth = dataclasses.replace(drive.truth, **{f.name: getattr(drive.truth, f.name)[keep]
                                                for f in dataclasses.fields(drive.truth)})
    return dataclasses.replace(drive, t=drive.t[keep], gyro=pair(drive.gyro),
                               accel=pair(drive.accel), truth=truth,
                               gnss_idx=drive.gnss_idx // 2)


def truth_parameters(drive, k=0):
    """The node parameters that start the filter from the drive's truth at sample ``k``
    (``initial_state.mode`` parameters) with its antenna's lever arm."""
    tr = drive.truth
    return {"initial_state.mode": "parameters",
            "initial_state.lat": math.degrees(tr.llh[k, 0]),
            "initial_state.lon": math.degrees(tr.llh[k, 1]),
            "initial_state.h": float(tr.llh[k, 2]),
            "initial_state.rpy": [float(v) for v in tr.euler[k]],
            "initial_state.vel_ned": [float(v) for v in tr.vel_n[k]],
            "gnss.lever_arm": LEVER_ARM.tolist()}


# ---------------------------------------------------------------------------------- messages
def imu_msg(t, gyro, accel, frame="imu_link"):
    from sensor_msgs.msg import Imu

    from ins_gnss_fusion.ros import conversions as cv
    m = Imu()
    cv.sec_to_stamp(t, m.header.stamp)
    m.header.frame_id = frame
    g, a = frames.flu_frd(gyro), frames.flu_frd(accel)
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in g)
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (
        float(v) for v in a)
    m.orientation_covariance[0] = -1.0
    return m


def fix_msg(t, llh, pos_std=POS_STD, frame="gnss"):
    from sensor_msgs.msg import NavSatFix, NavSatStatus

    from ins_gnss_fusion.ros import conversions as cv
    m = NavSatFix()
    cv.sec_to_stamp(t, m.header.stamp)
    m.header.frame_id = frame
    m.status.status = NavSatStatus.STATUS_FIX
    m.status.service = NavSatStatus.SERVICE_GPS
    m.latitude, m.longitude, m.altitude = cv.degrees_from_llh(llh)
    var_enu = np.square([pos_std[1], pos_std[0], pos_std[2]])
    m.position_covariance = np.diag(var_enu).ravel()
    m.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
    return m


def vel_msg(t, vel_ned, vel_std=VEL_STD, frame="gnss"):
    from geometry_msgs.msg import TwistWithCovarianceStamped

    from ins_gnss_fusion.ros import conversions as cv
    m = TwistWithCovarianceStamped()
    cv.sec_to_stamp(t, m.header.stamp)
    m.header.frame_id = frame
    e, n, u = frames.enu_ned(vel_ned)
    m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z = (
        float(e), float(n), float(u))
    cov = np.zeros((6, 6))
    cov[0:3, 0:3] = np.diag(np.square([vel_std[1], vel_std[0], vel_std[2]]))
    m.twist.covariance = cov.ravel()
    return m


def messages(drive):
    """``(imu_msgs, gnss_msgs)``: the Imu list and (IMU index, NavSatFix, Twist) triples."""
    imu = [imu_msg(drive.t[k], drive.gyro[k], drive.accel[k]) for k in range(drive.t.size)]
    gnss = [(int(k), fix_msg(drive.t[k], drive.gnss_llh[j]), vel_msg(drive.t[k], drive.gnss_vel[j]))
            for j, k in enumerate(drive.gnss_idx)]
    return imu, gnss


def offline_inputs(imu_msgs, gnss_msgs, params):
    """The offline run's inputs from the very messages the node gets (same conversions)."""
    from ins_gnss_fusion.core.measurements import GnssPosition, GnssVelocity
    from ins_gnss_fusion.ros import conversions as cv

    flu = params["imu_convention"] == "flu"
    with_cov = params["gnss_vel_type"] == "twist_with_covariance"
    rows = [cv.imu_sample(m, flu) for m in imu_msgs]
    t = np.array([r[0] for r in rows])
    gyro = np.array([r[1] for r in rows])
    accel = np.array([r[2] for r in rows])
    pos_cov = np.diag(np.square(params["gnss.pos_std"]))
    vel_cov = np.diag(np.square(params["gnss.vel_std"]))
    fixes = []
    for _, fm, vm in gnss_msgs:
        fx, _ = cv.navsatfix_to_fix(fm, pos_cov)
        v, _ = cv.twist_to_velocity(vm, with_cov, vel_cov)
        lever = params.gnss.lever_arm_b
        fixes += [GnssPosition(fx.t, fx.llh, fx.cov_ned, lever),
                  GnssVelocity(v.t, v.vel_ned, v.cov_ned, lever)]
    fixes.sort(key=lambda m: (m.t, m.order))
    return t, gyro, accel, fixes
