"""Overlapping Allan deviation of IMU rate records and its degrees of freedom.

For a rate record ``y`` (gyro rad/s or accelerometer m/s^2) sampled every ``dt``, each sample
the mean over its interval, the angle (or velocity) is ``theta_j = dt * sum_{i<j} y_i``,
``j = 0..n`` (``N = n + 1`` points), and the overlapping Allan variance at ``tau = m dt`` is::

    AVAR(tau) = 1 / (2 tau^2 (N - 2m))
                * sum_{j=0}^{N-2m-1} (theta_{j+2m} - 2 theta_{j+m} + theta_j)^2

(IEEE Std 952, NIST SP 1065). Computed from one cumulative sum, O(n) per ``tau``, no Python
loop over samples. How the white noise, rate random walk and Gauss-Markov terms of
:mod:`ins_gnss_fusion.core.imu_model` show in the deviation: see docs/notes/analysis.md,
"ins_gnss_fusion.analysis.allan".
"""
import numpy as np

__all__ = ["allan_deviation", "octave_factors", "edf_overlapping", "adev_relative_sigma"]


def octave_factors(n, max_fraction=0.5):
    """Averaging factors ``m = 1, 2, 4, ...`` up to ``max_fraction * n``.

    The result holds at least ``[1]``.
    """
    top = max(1, int(np.floor(max_fraction * n)))
    return 2 ** np.arange(int(np.floor(np.log2(top))) + 1)


def allan_deviation(y, dt, m=None):
    """Overlapping Allan deviation of a uniformly sampled rate record.

    Parameters
    ----------
    y : array_like, shape (n,) or (n, k)
        Samples (each the mean rate over its interval); columns are separate channels.
    dt : float
        Sample interval, s.
    m : array_like of int, optional
        Averaging factors (``tau = m dt``), each ``1 <= m <= n // 2``. Default: octaves
        (:func:`octave_factors`).

    Returns
    -------
    tau : ndarray, shape (len(m),)
        Averaging times, s.
    adev : ndarray, shape (len(m),) or (len(m), k)
        Allan deviation, the unit of ``y``.
    """
    y = np.asarray(y, dtype=float)
    single = y.ndim == 1
    if single:
        y = y[:, None]
    n = y.shape[0]
    if n < 2:
        raise ValueError("allan_deviation needs at least 2 samples")
    m = octave_factors(n) if m is None else np.atleast_1d(np.asarray(m, dtype=int))
    if np.any(m < 1) or np.any(2 * m > n):
        raise ValueError(f"averaging factors must lie in [1, {n // 2}], got {m}")
    # Removing the mean adds a linear trend to theta, which the second difference cancels
    # exactly; it keeps the cumulative sum small (no loss of precision on g-sized records).
    theta = np.zeros((n + 1, y.shape[1]))
    np.cumsum((y - y.mean(axis=0)) * dt, axis=0, out=theta[1:])
    big_n = n + 1
    out = np.empty((m.size, y.shape[1]))
    for i, mi in enumerate(m):
        d = theta[2 * mi:] - 2.0 * theta[mi:big_n - mi] + theta[:big_n - 2 * mi]
        tau = mi * dt
        out[i] = np.sqrt(np.sum(d * d, axis=0) / (2.0 * tau * tau * (big_n - 2 * mi)))
    tau = m * dt
    return tau, (out[:, 0] if single else out)


def edf_overlapping(n, m, noise):
    """Equivalent degrees of freedom of the overlapping Allan variance estimate.

    The simple formulas of NIST SP 1065 (Table 5, after Howe, Allan and Barnes 1981), in
    IMU terms.

    Parameters
    ----------
    n : int
        Number of rate samples (``N = n + 1`` angle points).
    m : int or ndarray
        Averaging factor(s).
    noise : {"white", "random_walk"}
        The dominant noise: white rate noise (angle / velocity random walk, the frequency
        literature's white FM, alpha = 0) or rate random walk (random-walk FM, alpha = -2).

    Returns
    -------
    float or ndarray
        The edf: ``AVAR_hat / AVAR`` is distributed as ``chi2(edf) / edf``.
    """
    big_n = float(n) + 1.0
    m = np.asarray(m, dtype=float)
    if noise == "white":
        return ((3.0 * (big_n - 1.0) / (2.0 * m) - 2.0 * (big_n - 2.0) / big_n)
                * (4.0 * m * m / (4.0 * m * m + 5.0)))
    if noise == "random_walk":
        return ((big_n - 2.0) / (m * (big_n - 3.0) ** 2)
                * ((big_n - 1.0) ** 2 - 3.0 * m * (big_n - 1.0) + 4.0 * m * m))
    raise ValueError(f"noise must be 'white' or 'random_walk', got {noise!r}")


def adev_relative_sigma(n, m, noise):
    """One-sigma relative sampling error of an ADEV estimate, ``1 / sqrt(2 edf)``.

    (The AVAR estimate has relative standard deviation ``sqrt(2 / edf)``; its square root
    half that, to first order.)
    """
    return 1.0 / np.sqrt(2.0 * edf_overlapping(n, m, noise))
