"""Simulated GNSS fixes from a known trajectory, for seeded consistency tests.

The receiver is ideal but for white noise of known standard deviation: antenna position
(the IMU position plus ``C_b^n l_b``) and antenna NED velocity, sampled at ``rate`` with an
offset, so fixes fall between IMU samples as they do in the Turin data.
"""
import numpy as np

from ..core import earth
from ..core.attitude import dcm_from_quat
from ..core.measurements import antenna_llh, antenna_velocity
from .turin import GnssData


def simulate_gnss(truth, gyro_true, std_pos_ned, std_vel_ned, lever_arm_b, rate=5.0,
                  offset=0.005, seed=0, duration=None):
    """GnssData sampled from ``truth`` (a :class:`~ins_gnss_fusion.data.synth.Truth`).

    ``gyro_true`` (n, 3) is the error-free rate (for the lever-arm velocity). Fix times are
    ``truth.t[0] + offset + k / rate``; values are interpolated linearly between the truth
    samples (exact to well below the noise at 200 Hz).
    """
    t_end = truth.t[-1] if duration is None else min(truth.t[-1], truth.t[0] + duration)
    t = np.arange(truth.t[0] + offset, t_end, 1.0 / rate)
    k = np.clip(np.searchsorted(truth.t, t), 1, len(truth.t) - 1)
    w = ((t - truth.t[k - 1]) / (truth.t[k] - truth.t[k - 1]))[:, None]
    llh = truth.llh[k - 1] * (1 - w) + truth.llh[k] * w
    vel = truth.vel_n[k - 1] * (1 - w) + truth.vel_n[k] * w
    lever = np.asarray(lever_arm_b, dtype=float)
    rng = np.random.default_rng(seed)
    lat = np.empty(len(t))
    lon = np.empty(len(t))
    h = np.empty(len(t))
    vel_out = np.empty((len(t), 3))
    sp = np.asarray(std_pos_ned, dtype=float)
    sv = np.asarray(std_vel_ned, dtype=float)
    for i in range(len(t)):
        mat_nb = dcm_from_quat(truth.quat[k[i]]).T
        w_in = earth.rate_ie_n(llh[i, 0]) + earth.rate_en_n(llh[i, 0], llh[i, 2], vel[i])
        omega_nb = gyro_true[k[i]] - mat_nb.T @ w_in
        ant = antenna_llh(llh[i], mat_nb, lever)
        noisy = earth.ned_to_llh(rng.normal(size=3) * sp, ant)
        lat[i], lon[i], h[i] = noisy
        vel_out[i] = antenna_velocity(vel[i], mat_nb, omega_nb, lever) + rng.normal(size=3) * sv
    return GnssData(t=t, lat=lat, lon=lon, h=h, vel_n=vel_out, std_pos_ned=sp.copy(),
                    std_vel_ned=sv.copy(), lever_arm_b=lever.copy(), freq=float(rate))
