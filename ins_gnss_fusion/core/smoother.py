"""Rauch-Tung-Striebel smoothing over a closed-loop error-state filter's record.

The forward pass keeps one :class:`~.estimator.StepRecord` per covariance step
``k = 0 .. n-1`` (:class:`~.error_state_ekf.ErrorStateEkf` with ``record=True``; record 0 is
the initial state): the transition ``Phi_k`` and the prior ``P-_k`` propagated from the
posterior of step ``k-1``, the posterior ``P+_k`` after the updates at ``t_k``, the correction
``dx_k`` those updates injected and the nominal state ``nav_k`` after it. The algebra of the
passes below, and why they are so: see docs/notes/core.md, "ins_gnss_fusion.core.smoother".

The backward pass
-----------------
Errors are true minus nominal (:mod:`.state`); the closed loop resets the error mean, so the
RTS step over the records is

    A_k   = P+_k Phi_{k+1}^T (P-_{k+1})^-1
    dxs_k = A_k (dxs_{k+1} + dx_{k+1})
    Ps_k  = P+_k + A_k (Ps_{k+1} - P-_{k+1}) A_k^T

started by ``dxs_{n-1} = 0``, ``Ps_{n-1} = P+_{n-1}``. The smoothed state is ``nav_k`` with
``dxs_k`` injected (:func:`inject`, the filter's own correction), its covariance ``Ps_k``; the
smoother never reports a larger variance than the filter.

``A_k^T = (P-_{k+1})^-1 Phi_{k+1} P+_k`` is a linear solve (no inverse) with the prior
equilibrated to unit diagonal first, ``P- = D C D``: the variances span many decades, the
correlation matrix ``C`` does not. The gains depend on the forward pass only, so they are
solved in batches of :data:`CHUNK` steps; the recursion itself is two 21 x 21 products per
step.

A gate recovery
---------------
A measurement the gate forces in after a time without one (:mod:`.gate`) was
computed with the prior inflated by ``e`` (the innovation squared, on the kind's states and
their rates): the record keeps it as process noise of the step that ends at the update, so
the fixes after an outage would not reach back into it. :func:`spread_recoveries` (called by
:func:`rts`) spreads it instead over the time ``tau`` since the kind was last presented to
the filter, when that is longer than :data:`ABSENCE` (an outage), as white noise:

* a kind with rate states (a position, whose rate is the velocity): white noise on the
  rates of PSD ``3 e_pos / tau^3``, the integrated random walk that reaches the inflation
  ``e_pos`` of the position at the end;
* any other kind: white noise on its states of PSD ``e / tau``;

then re-runs the covariance over that span and after it with each record's own
transitions, noise and updates (their ``H``, ``R``) until it agrees with the record again,
and smooths that. Refused measurements count as presented: a recovery after refusals (a
receiver jump held off for a while) is still one step's inflation, as before.

Where a recovery was spread, the smoothed variances stay below those of the re-run forward
pass, not always below what the filter reported over that span.

Between two records the nominal runs on without injection, so the smoothed correction is
continuous: ``dxs_k`` at ``t_k`` (after the update) and ``dxs_{k+1} + dx_{k+1}`` just
before ``t_{k+1}``. :func:`at_times` interpolates it linearly there; at a record's own time
it is exact.
"""
from dataclasses import dataclass, replace

import numpy as np

from . import ekf
from .attitude import quat_mult
from .earth import radii
from .estimator import NavState
from .state import ATT, BA_GM, BA_RW, BG_GM, BG_RW, POS, VEL

#: steps whose gains are solved in one batch (bounds the memory of the stacked matrices)
CHUNK = 256
#: the states whose smoothed covariance is kept in full: [dq, dr, dv]
NAV_BLOCK = slice(0, 9)
#: two times closer than this are the same epoch (s)
SAME_TIME = 1e-9
#: a re-run covariance (:func:`spread_recoveries`) agrees with the record again when no
#: correlation-scaled entry differs by more than this
AGREE = 1e-9
#: a kind forced in after it was absent longer than this (s: an outage, not its rate) has
#: its recovery spread over the absence (:func:`spread_recoveries`)
ABSENCE = 1.0


@dataclass(frozen=True)
class Smoothed:
    """The backward pass over ``n`` records.

    Attributes
    ----------
    t : (n,) record times (s).
    dx : (n, 21) smoothed error of each record's nominal ``nav`` (inject it to smooth).
    dx_prior : (n, 21) the same for the nominal just before each record's update
        (``dx + record.dx``): the correction's value at ``t_k`` approached from before.
    var : (n, 21) diagonal of the smoothed covariance (in the record's error coordinates).
    block : (n, b, b) smoothed covariance of the states ``block_states``.
    block_states : slice of the 21 states kept in ``block`` (default [dq, dr, dv]).
    """

    t: np.ndarray
    dx: np.ndarray
    dx_prior: np.ndarray
    var: np.ndarray
    block: np.ndarray
    block_states: slice


def rts(records, block_states=NAV_BLOCK, chunk=CHUNK, spread=True) -> Smoothed:
    """The RTS smoother over a forward record (module docstring).

    Parameters
    ----------
    records : sequence of :class:`~.estimator.StepRecord` in time order (only ``t``,
        ``phi``, ``p_prior``, ``p_post`` and ``dx`` are read; any number of states).
    block_states : slice of the states whose smoothed covariance is returned in full.
    chunk : steps whose gains are solved together.
    spread : re-express the gate's recoveries first (:func:`spread_recoveries`).

    Returns
    -------
    Smoothed
    """
    n = len(records)
    if n == 0:
        raise ValueError("rts: the record is empty (was the filter run with record=True?)")
    if spread:
        records = spread_recoveries(records)
    dim = records[-1].p_post.shape[0]
    nb = len(range(dim)[block_states])
    t = np.array([r.t for r in records], dtype=float)
    if np.any(np.diff(t) <= 0.0):
        raise ValueError("rts: record times must increase")
    dxs = np.zeros((n, dim))
    var = np.empty((n, dim))
    blk = np.empty((n, nb, nb))
    ps = records[-1].p_post
    var[-1] = np.diagonal(ps)
    blk[-1] = ps[block_states, block_states]
    m = np.zeros(dim)
    for hi in range(n - 1, 0, -chunk):
        lo = max(0, hi - chunk)
        gains = _gains(records, lo, hi)
        for k in range(hi - 1, lo - 1, -1):
            nxt = records[k + 1]
            a = gains[k - lo]
            m = a @ (m + nxt.dx)
            ps = records[k].p_post + a @ (ps - nxt.p_prior) @ a.T
            ps = 0.5 * (ps + ps.T)
            dxs[k] = m
            var[k] = np.diagonal(ps)
            blk[k] = ps[block_states, block_states]
    dx_prior = dxs + np.array([r.dx for r in records])
    return Smoothed(t, dxs, dx_prior, var, blk, block_states)


def spread_recoveries(records) -> list:
    """The records with each gate recovery's inflation spread over its kind's absence.

    The absence is the time since the kind was last presented (module docstring, A gate
    recovery).

    A recovery of kind ``K`` at record ``k`` with inflation ``e``: ``j`` is the last record
    before it where ``K`` was presented (the first record when there is none) and
    ``tau = t_k - t_j``. When ``tau > ABSENCE``, each step ``i`` of ``j + 1 .. k`` gets
    ``q (t_i - t_(i-1))`` of noise (``q`` the PSD of the module docstring) instead of step
    ``k`` getting all of ``e``. From the first such ``j`` on, the covariance is re-run in
    one pass, to first order about the record (``P-_i = rec.P-_i + Phi_i dP_(i-1)
    Phi_i^T`` plus that change of noise, ``dP`` the difference of the re-run posterior from
    the record's; exact for the EKF's own propagation), through each record's updates in
    Joseph form; where no span is open and ``dP`` is below :data:`AGREE` in correlation
    units the records are the filter's again, up to the next span. Returns a new list; the
    records changed are copies.
    """
    spans = []                                      # (j, k, e, q)
    for k, rec in enumerate(records):
        for kind, e, states, rate_states in rec.recoveries:
            j = next((i for i in range(k - 1, -1, -1) if kind in records[i].seen), 0)
            tau = records[k].t - records[j].t
            if tau > ABSENCE:
                e = np.asarray(e, dtype=float)
                q = np.zeros(e.size)
                if rate_states is not None:
                    q[rate_states] = 3.0 * e[states] / tau ** 3
                else:
                    q[states] = e[states] / tau
                spans.append((j, k, e, q))
    out = list(records)
    if spans:
        _rerun(out, spans)
    return out


def _rerun(out, spans):
    """:func:`spread_recoveries`' pass, in place on ``out``.

    For each span ``(j, k, e, q)`` the inflation ``e`` goes out of step ``k`` and the white
    noise of PSD ``q`` into the steps ``j + 1 .. k``.
    """
    dim = out[0].p_post.shape[0]
    starts = sorted(j for j, *_ in spans)
    dP = None
    i = starts[0] + 1
    while i < len(out):
        r = out[i]
        change = np.zeros(dim)
        open_span = False
        for j, k, e, q in spans:
            if j < i <= k:
                change += q * (r.t - out[i - 1].t)
                open_span = True
            if i == k:
                change -= e
        if dP is None and not open_span:         # between spans: the record as it is
            later = [j for j in starts if j >= i]
            if not later:
                return
            i = later[0] + 1
            continue
        added = np.diag(change)
        prior = r.p_prior + added
        if dP is not None:
            prior += r.phi @ dP @ r.phi.T
        prior = 0.5 * (prior + prior.T)
        post = prior
        for H, R in r.updates:
            post = ekf.correct(post, np.zeros(H.shape[0]), H, R)[1]
        dP = post - r.p_post
        out[i] = replace(r, qd=r.qd + added, p_prior=prior, p_post=post)
        if not open_span:
            d = np.sqrt(np.diagonal(r.p_post))
            if np.all(np.abs(dP) <= AGREE * np.outer(d, d)):
                dP = None
        i += 1


def _gains(records, lo, hi):
    """``A_k`` for ``k = lo .. hi-1``, shape (hi - lo, 21, 21).

    One batched solve of the equilibrated priors of the steps ``k + 1``.
    """
    post = np.array([records[k].p_post for k in range(lo, hi)])
    phi = np.array([records[k].phi for k in range(lo + 1, hi + 1)])
    prior = np.array([records[k].p_prior for k in range(lo + 1, hi + 1)])
    d = np.sqrt(np.einsum("kii->ki", prior))
    if not np.all(d > 0.0):
        k = lo + 1 + int(np.flatnonzero(~np.all(d > 0.0, axis=1))[0])
        raise ValueError(f"rts: the prior covariance at t = {records[k].t!r} has a state "
                         f"without variance")
    corr = prior / (d[:, :, None] * d[:, None, :])
    rhs = (phi @ post) / d[:, :, None]
    try:
        at = np.linalg.solve(corr, rhs)
    except np.linalg.LinAlgError:        # a singular prior: the least-squares gain
        at = np.array([np.linalg.lstsq(c, r, rcond=None)[0] for c, r in zip(corr, rhs)])
    return np.swapaxes(at / d[:, :, None], 1, 2)


def llh_plus_ned(llh, dr):
    """``llh`` (rad, rad, m) moved by the NED metres ``dr``, radii at its own latitude.

    The filter's small-difference map (the inverse of
    :func:`~ins_gnss_fusion.core.earth.llh_delta_to_ned`); one point or n alike.
    """
    llh = np.array(llh, dtype=float)
    dr = np.asarray(dr, dtype=float)
    lat, h = llh[..., 0], llh[..., 2]
    m, n = radii(lat)
    return np.stack([lat + dr[..., 0] / (m + h),
                     llh[..., 1] + dr[..., 1] / ((n + h) * np.cos(lat)),
                     h - dr[..., 2]], axis=-1)


def inject(nav: NavState, dx) -> NavState:
    """``nav`` corrected by the error estimate ``dx``, as the filter does its nominal.

    One state (``(4,)`` quaternion, ``(21,)`` ``dx``) or n states (``(n, 4)``, ``(n, 21)``)
    alike: attitude ``q <- dqbar (x) q`` with ``dqbar = [dq, sqrt(1 - |dq|^2)]``; latitude,
    longitude and height from the NED metres ``dr`` (radii at the uncorrected latitude);
    ``v <- v + dv``; each total bias plus its random-walk and Gauss-Markov errors.
    """
    dx = np.asarray(dx, dtype=float)
    dq = dx[..., ATT]
    scalar = np.sqrt(np.maximum(1.0 - np.sum(dq * dq, axis=-1, keepdims=True), 0.0))
    q = quat_mult(np.concatenate([dq, scalar], axis=-1), nav.quat)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    out_llh = llh_plus_ned(nav.llh, dx[..., POS])
    return NavState(q, out_llh, np.asarray(nav.vel_n) + dx[..., VEL],
                    np.asarray(nav.gyro_bias) + dx[..., BG_RW] + dx[..., BG_GM],
                    np.asarray(nav.accel_bias) + dx[..., BA_RW] + dx[..., BA_GM])


def smoothed_states(records, smoothed: Smoothed) -> NavState:
    """The smoothed states at the record times, a NavState of (n, .) arrays.

    Each record's ``nav`` with its ``dxs`` injected.
    """
    navs = NavState(*(np.array([getattr(r.nav, f) for r in records])
                      for f in ("quat", "llh", "vel_n", "gyro_bias", "accel_bias")))
    return inject(navs, smoothed.dx)


@dataclass(frozen=True)
class AtTimes:
    """The smoothed correction at given times (:func:`at_times`).

    Attributes
    ----------
    dx : (m, 21) corrections to inject into the forward nominal at each time.
    block : (m, b, b) smoothed covariance of ``block_states`` of the record at or before
        each time (NaN where not covered).
    covered : (m,) False before the first record and after the last one, where ``dx`` is
        zero: no later data, the forward state and covariance stand.
    record : (m,) index of the record at that time, -1 between records or outside.
    """

    dx: np.ndarray
    block: np.ndarray
    covered: np.ndarray
    record: np.ndarray


def at_times(smoothed: Smoothed, t) -> AtTimes:
    """The smoothed correction and covariance block at the times ``t`` (m,).

    At a record's time (within SAME_TIME) its own ``dx`` and ``block``. Between records
    ``k`` and ``k + 1`` the linear interpolation in time of ``dx_k`` and ``dx_prior_{k+1}``
    (the correction is continuous there: no injection in between), and the block of record
    ``k``: the covariance a forward filter reports between its covariance steps is that of
    the last one (:class:`~.error_state_ekf.ErrorStateEkf` propagates it at the steps
    only), so a smoothed row pairs with the same step's smoothed covariance.
    """
    t = np.asarray(t, dtype=float)
    ts = smoothed.t
    n = len(ts)
    k = np.searchsorted(ts, t + SAME_TIME, side="right") - 1
    on = (k >= 0) & (np.abs(t - ts[np.clip(k, 0, n - 1)]) <= SAME_TIME)
    between = (k >= 0) & (k < n - 1) & ~on
    dx = np.zeros((t.size, smoothed.dx.shape[1]))
    nb = smoothed.block.shape[-1]
    block = np.full((t.size, nb, nb), np.nan)
    dx[on] = smoothed.dx[k[on]]
    block[on] = smoothed.block[k[on]]
    kb = k[between]
    w = ((t[between] - ts[kb]) / (ts[kb + 1] - ts[kb]))[:, None]
    dx[between] = (1.0 - w) * smoothed.dx[kb] + w * smoothed.dx_prior[kb + 1]
    block[between] = smoothed.block[kb]
    return AtTimes(dx, block, on | between, np.where(on, k, -1))
