"""Compiled numerics of the filter's per-sample path (numba), in one module.

:func:`njit` compiles a function with numba (``cache=True``: the machine code is kept on
disk beside the module, so a process after the first loads it in milliseconds); with
``NUMBA_DISABLE_JIT=1`` in the environment every function here runs as the Python it is
written in, the reference the compiled path is tested against.

:func:`predict_samples` is :meth:`~.error_state.ErrorStateFilter.predict` over a run of
samples in one call: the Gauss-Markov decay, the compensation, the strapdown step
(:func:`~.mechanization.step`, the one mechanization, compiled) and the interval's sums, in
the order and with the operations of the per-sample path, so that both give the same
numbers. It stops where the per-sample path has something else to do: a covariance step,
a measurement, an output, a gap.

:func:`covariance_step` is the EKF's covariance propagation over one interval
(:class:`~.error_state_ekf.JacobianPropagation`): the error dynamics F and G at the nominal
state (:func:`~.ekf._navigation_block`, compiled), their discretization
(:func:`~.ekf.discretize`'s series) and ``Phi P Phi^T + Qd`` over each sub-step.
"""
import math
import types

import numba
import numpy as np

from . import attitude, ekf, mechanization

#: the decorator of the package's kernels (numba.njit, its machine code cached on disk)
njit = numba.njit(cache=True)


def _compiled(func, helpers):
    """``func`` compiled, with the module functions it calls (``helpers``) compiled."""
    scope = dict(func.__globals__)
    scope.update({f.__name__: njit(f) for f in helpers})
    return njit(types.FunctionType(func.__code__, scope, func.__name__, func.__defaults__))


#: :func:`~.mechanization.step`, compiled
mech_step = _compiled(mechanization.step, (mechanization._rotation_quat,
                                           mechanization._gravity))
#: :func:`~.ekf._navigation_block` (F's rows and columns of attitude, position and
#: velocity) and :func:`~.attitude._dcm_entries`, compiled
nav_block = _compiled(ekf._navigation_block, (ekf.rate_jacobians,))
dcm_entries = njit(attitude._dcm_entries)


@njit
def covariance_step(F0, G0, accel_scale_inv, q_psd, q_pos, x, rate, force, T, max_step, P):
    """The covariance after an interval of ``T`` s from ``P``: ``(P, phi, qd, n)``.

    Parameters
    ----------
    F0 (n, n), G0 (n, k) : F and G with the blocks that depend on the state zero (the bias
        dynamics, the optional states'); the attitude, position and velocity block and the
        velocity's rows of the accelerometer bias and noise are written here.
    accel_scale_inv : (3, 3) ``(I + S_a)^-1``.
    q_psd : (k,) the noise PSDs (the stamps' jitter added); q_pos : (3,) the position's.
    x : the nominal state (10 floats); rate, force : the interval's mean compensated rate
        and specific force (3 floats each); tuples of floats (cheaper to pass than arrays;
        an int among them fails numba's typing) or float arrays.
    max_step : the longest sub-step (s); the interval goes in ``n`` equal ones.

    The sub-steps' phi and qd are returned with ``n``; the operations are those of
    :meth:`~.error_state.FilterModel.discrete_step` and :func:`~.ekf.predict`.
    """
    c = dcm_entries(x[0], x[1], x[2], x[3])      # C_n^b; its transpose is C_b^n
    nb = ((c[0][0], c[1][0], c[2][0]), (c[0][1], c[1][1], c[2][1]),
          (c[0][2], c[1][2], c[2][2]))
    nav = nav_block(nb, (x[4], x[5], x[6]), (x[7], x[8], x[9]),
                    (rate[0], rate[1], rate[2]), (force[0], force[1], force[2]))
    F = F0.copy()
    G = G0.copy()
    for i in range(9):
        for j in range(9):
            F[i, j] = nav[9 * i + j]
    # the velocity's rows of the accelerometer bias and noise: -(C_b^n (I + S_a)^-1)
    for i in range(3):
        for j in range(3):
            v = -(nb[i][0] * accel_scale_inv[0, j] + nb[i][1] * accel_scale_inv[1, j]
                  + nb[i][2] * accel_scale_inv[2, j])
            F[6 + i, 15 + j] = v
            F[6 + i, 18 + j] = v
            G[6 + i, 9 + j] = v
    n = 1 if T <= max_step else int(math.ceil(T / max_step))
    dt = T / n
    size, k = F.shape[0], G.shape[1]
    fdt = F * dt
    ff = np.dot(fdt, fdt)
    gq = np.empty((size, k))
    for i in range(size):
        for j in range(k):
            gq[i, j] = G[i, j] * q_psd[j]
    q1 = np.dot(gq, G.T)
    for i in range(3):
        q1[3 + i, 3 + i] += q_pos[i]
    fq = np.dot(F, q1)
    fqf = np.dot(fq, F.T)
    phi = np.empty((size, size))
    qd = np.empty((size, size))
    c2, c3 = 0.5 * dt * dt, dt ** 3 / 3.0
    for i in range(size):
        for j in range(size):
            phi[i, j] = (1.0 if i == j else 0.0) + fdt[i, j] + 0.5 * ff[i, j]
            qd[i, j] = dt * q1[i, j] + c2 * (fq[i, j] + fq[j, i]) + c3 * fqf[i, j]
    for i in range(size):
        for j in range(i):
            qd[i, j] = qd[j, i] = 0.5 * (qd[i, j] + qd[j, i])
    phi_t = phi.T.copy()
    for _ in range(n):
        p = np.dot(np.dot(phi, P), phi_t)
        for i in range(size):
            for j in range(i + 1):
                p[i, j] = p[j, i] = 0.5 * ((p[i, j] + qd[i, j]) + (p[j, i] + qd[j, i]))
        P = p
    return P, phi, qd, n



#: :func:`predict_samples`' ``params``: the covariance interval, whether the scale factors
#: are compensated, the six Gauss-Markov correlation times, the two (3, 3) compensations
PAR_COV, PAR_SCALED, PAR_TAU, PAR_SG, PAR_SA, PAR_SIZE = 0, 1, 2, 8, 17, 26
#: its ``io``: the time, the state, the 12 biases, the interval's 8 sums, the jitter's 14
#: values, the caller's 4 sums
IO_T, IO_X, IO_BIAS, IO_SUMS, IO_JIT, IO_ACC, IO_SIZE = 0, 1, 11, 23, 31, 45, 49


@njit
def predict_samples(params, io, times, gyro, accel, out, start, stop, gap, t_pending,
                    t_output):
    """Samples ``start`` to at most ``stop`` of a run, integrated (module docstring).

    Parameters
    ----------
    params : (PAR_SIZE,) the filter's constants (``PAR_*``).
    io : (IO_SIZE,) the state before the run (``IO_*``): the time (s), the nominal state,
        the total gyro and accelerometer biases and their Gauss-Markov parts, the interval's
        sums as IntervalSums orders them (its number of samples last), the stamps' jitter
        state (whether it is kept (1.0), whether the last rate and force are, those six
        values, the interval's six sums of squared changes), the caller's running sums of
        rate x dt and dt. The jitter and the caller's sums are updated in place.
    times (n,), gyro (n, 3), accel (n, 3) : the raw samples (s, rad/s, m/s^2, body FRD).
    out : (n, 46) the state after each sample taken, in its row (the columns
        :data:`~.sample_block.ROW_X` and after).
    gap : an interval longer (s) is not taken (the per-sample path widens the covariance).
    t_pending : a sample at or after this stamp is not taken (a measurement is due there).
    t_output : the sample at or after this stamp (less 1e-9 s) is the last one taken.

    Returns
    -------
    The index after the last sample taken, and whether the covariance step is due there.
    The sample that brings the interval within half a step of the covariance interval is
    the last one taken.
    """
    cov_interval, scaled = params[PAR_COV], params[PAR_SCALED] != 0.0
    gm_tau = params[PAR_TAU:PAR_TAU + 6]
    scale_g = params[PAR_SG:PAR_SG + 9].reshape(3, 3)
    scale_a = params[PAR_SA:PAR_SA + 9].reshape(3, 3)
    jitter = io[IO_JIT:IO_JIT + 14]
    acc = io[IO_ACC:IO_ACC + 4]
    t = io[IO_T]
    x = io[IO_X:IO_X + 10]
    bias = io[IO_BIAS:IO_BIAS + 12]
    sums = io[IO_SUMS:IO_SUMS + 8]
    bg0, bg1, bg2, ba0, ba1, ba2 = bias[0], bias[1], bias[2], bias[3], bias[4], bias[5]
    g0, g1, g2, a0, a1, a2 = bias[6], bias[7], bias[8], bias[9], bias[10], bias[11]
    T, sw0, sw1, sw2, sf0, sf1, sf2 = sums[0], sums[1], sums[2], sums[3], sums[4], sums[5], \
        sums[6]
    steps = int(sums[7])
    state = (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9])
    k = start
    due = False
    while k < stop:
        tk = times[k]
        if tk >= t_pending:
            break
        dt = tk - t
        if not dt > 0.0 or dt > gap:
            break
        if g0 != 0.0 or g1 != 0.0 or g2 != 0.0 or a0 != 0.0 or a1 != 0.0 or a2 != 0.0:
            e0, e1, e2 = (math.exp(-dt / gm_tau[0]), math.exp(-dt / gm_tau[1]),
                          math.exp(-dt / gm_tau[2]))
            e3, e4, e5 = (math.exp(-dt / gm_tau[3]), math.exp(-dt / gm_tau[4]),
                          math.exp(-dt / gm_tau[5]))
            n0, n1, n2 = g0 * e0, g1 * e1, g2 * e2
            m0, m1, m2 = a0 * e3, a1 * e4, a2 * e5
            bg0, bg1, bg2 = bg0 + n0 - g0, bg1 + n1 - g1, bg2 + n2 - g2
            ba0, ba1, ba2 = ba0 + m0 - a0, ba1 + m1 - a1, ba2 + m2 - a2
            g0, g1, g2, a0, a1, a2 = n0, n1, n2, m0, m1, m2
        w0, w1, w2 = gyro[k, 0] - bg0, gyro[k, 1] - bg1, gyro[k, 2] - bg2
        f0, f1, f2 = accel[k, 0] - ba0, accel[k, 1] - ba1, accel[k, 2] - ba2
        if scaled:
            s = scale_g
            w0, w1, w2 = (s[0, 0] * w0 + s[0, 1] * w1 + s[0, 2] * w2,
                          s[1, 0] * w0 + s[1, 1] * w1 + s[1, 2] * w2,
                          s[2, 0] * w0 + s[2, 1] * w1 + s[2, 2] * w2)
            s = scale_a
            f0, f1, f2 = (s[0, 0] * f0 + s[0, 1] * f1 + s[0, 2] * f2,
                          s[1, 0] * f0 + s[1, 1] * f1 + s[1, 2] * f2,
                          s[2, 0] * f0 + s[2, 1] * f1 + s[2, 2] * f2)
        state, _ = mech_step(state, (w0, w1, w2), (f0, f1, f2), dt)
        t = tk
        T_before = T
        T, sw0, sw1, sw2 = T + dt, sw0 + w0 * dt, sw1 + w1 * dt, sw2 + w2 * dt
        sf0, sf1, sf2 = sf0 + f0 * dt, sf1 + f1 * dt, sf2 + f2 * dt
        steps += 1
        if jitter[0] != 0.0:
            # the squared changes from the sample before, then this sample as the last
            values = (w0, w1, w2, f0, f1, f2)
            for i in range(6):
                if jitter[1] != 0.0:
                    d = values[i] - jitter[2 + i]
                    jitter[8 + i] += d * d
                jitter[2 + i] = values[i]
            jitter[1] = 1.0
        acc[0], acc[1], acc[2], acc[3] = (acc[0] + w0 * dt, acc[1] + w1 * dt,
                                          acc[2] + w2 * dt, acc[3] + dt)
        row = out[k]
        for i in range(10):
            row[i] = state[i]
        row[10], row[11], row[12], row[13], row[14], row[15] = bg0, bg1, bg2, ba0, ba1, ba2
        row[16], row[17], row[18], row[19], row[20], row[21] = g0, g1, g2, a0, a1, a2
        row[22], row[23], row[24] = w0, w1, w2
        row[25], row[26], row[27], row[28] = T, sw0, sw1, sw2
        row[29], row[30], row[31], row[32] = sf0, sf1, sf2, steps
        for i in range(12):
            row[33 + i] = jitter[2 + i]
        row[45] = jitter[1]
        k += 1
        if T_before + dt >= cov_interval - 0.5 * dt:
            due = True
            break
        if tk + 1e-9 >= t_output:
            break
    return k, due
