"""The error-state filters' innovation gate: thresholds, GNSS jumps and recoveries.

Each kind of measurement is gated by the chi-square quantile of its own degrees of freedom.
A refused measurement of a kind that has had no applied update for ``gate_reset_time`` s
(each kind on its own clock) is applied with its states' covariance inflated by the
innovation (``P_ii += z_i^2``; for a position also its rate, the velocity, by ``(z_i /
tau)^2`` over the time ``tau`` without an update): the filter re-anchors on the sensor
instead of drifting away from it for good. A recovery so begun lasts ``gate_reset_time`` s,
during which each refused measurement of the kind is forced in the same way. A refused GNSS
position whose innovation *stepped* (the receiver jumped, :meth:`InnovationGate.classify_jumps`)
is refused for up to ``jump_time`` s instead of being forced in; a refused one whose step
agrees with the receiver's own history (the INS drifted, not the receiver) is forced in at
once, its position states inflated by the innovation: a fix is refused only when it
contradicts both the INS and the receiver's own fixes.

Adaptive noise: each kind that ``adapts`` (the GNSS kinds) keeps a running mean of its
normalized innovation squared per degree of freedom, computed with its stated covariance,
over ``adaptive_window`` s of its updates while the filter tracks it (not in the
``gate_reset_time`` after an outage or a recovery, nor in a jump); its covariance is scaled
by that mean, bounded to ``[adaptive_min, adaptive_max]``. This is covariance matching of
the innovations (Mehra 1972; Mohamed and Schwarz 1999): one bounded factor per kind, so a
receiver that states 1 cm and is off by 10 cm is weighted as a 10 cm one instead of being
refused fix after fix, and one whose innovations hold a fraction of its stated variance (an
RTK fix whose error is mostly slow, and which the filter follows) is weighted by that
fraction: its NIS is then about 1. (That is consistency of the innovations only: the slow
error the filter follows is not in its sigmas, with or without the scale; GNSS error
states would model it.) The scale goes below 1 only once the mean holds DOWN_AFTER
samples, and never below ``adaptive_min`` (0.25: half the stated sigma, which may be
under ``gnss.pos_std_min``'s floor), so that a few quiet fixes cannot make the gate tight.
(Sage-Husa's estimate of the whole ``R``
can lose its positive definiteness on a few outliers, and variational Bayes iterates each
update; neither is needed for a factor the diagnostics can show.)

:class:`GateMemory` is what the gate remembers of each kind; it is part of a filter's
snapshot, shared by reference, and copied before an update changes it.
"""
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import earth, ekf

#: a kind that does not re-anchor (``Measurement.reanchor``, a ZUPT) is forced in only by a
#: run of refusals ``gate_reset_time`` long, once (the refusals after it start a new run);
#: a pause longer than this (s) between two refusals starts a new run (a new standstill)
STREAK_GAP = 1.0
#: one innovation's NIS per degree of freedom counts at most this much in the running mean
NIS_CLIP = 100.0
#: a kind's covariance is scaled below its stated one only once its running mean holds this
#: many samples (about 5 s of a 4-5 Hz receiver): a few quiet fixes are no evidence that it
#: states too much, and the scale below 1 tightens the gate
DOWN_AFTER = 20


def chi2_quantile(probability, dof):
    """The ``probability`` quantile of the chi-square distribution of ``dof`` degrees.

    ``scipy.special.chdtri`` (the inverse of the survival function): ``scipy.stats.chi2.ppf``
    to 1e-10 relative, without importing ``scipy.stats``, which
    costs a node 0.7 s of CPU at its first GNSS fix, with the IMU queueing behind it.
    """
    from scipy.special import chdtri
    return float(chdtri(dof, 1.0 - probability))


class ChiSquareGate:
    """Chi-square thresholds by degrees of freedom, for one probability.

    A probability of None: no gate.
    """

    def __init__(self, probability):
        self.probability = probability
        self._by_dof = {}

    def threshold(self, dof):
        """The NIS above which a ``dof``-dimensional innovation is refused."""
        if self.probability is None:
            return math.inf
        if dof not in self._by_dof:
            self._by_dof[dof] = chi2_quantile(self.probability, dof)
        return self._by_dof[dof]


@dataclass
class GateMemory:
    """What the gate remembers of each kind (dicts keyed by the kind's name).

    ``last_applied``: stamp of its last applied update; ``forced``: stamp of the force that
    began a recovery; ``residual``: ``(z, R, measurement)`` of its last refused or post-fit
    residual; ``jumped``: stamp of the step that began a GNSS jump; ``refused``: ``(first,
    last)`` stamps of its run of refusals; ``nis_mean``: ``(running mean of the NIS per dof,
    stamp of its last sample, number of samples)``; ``consistent``: the kinds of the current
    stamp whose refused step agrees with the receiver's own history.
    """

    last_applied: dict = field(default_factory=dict)
    forced: dict = field(default_factory=dict)
    residual: dict = field(default_factory=dict)
    jumped: dict = field(default_factory=dict)
    refused: dict = field(default_factory=dict)
    nis_mean: dict = field(default_factory=dict)
    consistent: set = field(default_factory=set)

    def copy(self):
        """A copy whose dicts can be changed without touching this one's."""
        return GateMemory(dict(self.last_applied), dict(self.forced), dict(self.residual),
                          dict(self.jumped), dict(self.refused), dict(self.nis_mean), set())


class Recovery(NamedTuple):
    """A kind the gate forced in, with what was added to the covariance.

    ``e`` is the (n,) diagonal added to the covariance, then come the kind's ``states`` and
    ``rate_states`` slices.
    """

    kind: str
    e: np.ndarray
    states: slice | None
    rate_states: slice | None


class InnovationGate:
    """The gate's decisions for one filter (module docstring).

    Parameters
    ----------
    config : the filter's configuration (``gate_probability``, ``gate_reset_time``,
        ``jump_time``, ``jump_min``).
    t0 : time of the filter's initial state (the clock of a kind never applied).
    """

    def __init__(self, config, t0):
        self.config = config
        self.chi2 = ChiSquareGate(config.gate_probability)
        self.t0 = float(t0)

    def threshold(self, dof):
        return self.chi2.threshold(dof)

    def noise_scale(self, memory: GateMemory, kind):
        """The factor on the covariance of ``kind`` (1 when it does not adapt)."""
        if self.config.adaptive_window <= 0.0 or kind not in memory.nis_mean:
            return 1.0
        cfg = self.config
        mean, _, count = memory.nis_mean[kind]
        low = cfg.adaptive_min if count >= DOWN_AFTER else 1.0
        return min(max(mean, low), cfg.adaptive_max)

    def learn(self, memory: GateMemory, t, parts, nis, raw_S, scales):
        """Each adapting kind's running mean of its NIS per dof with its stated covariance.

        ``raw_S``: the innovation covariances without the scale, None where it is 1.
        """
        tau = self.config.adaptive_window
        if tau <= 0.0:
            return
        reset = self.config.gate_reset_time
        for p, value, S in zip(parts, nis, raw_S):
            m = p.m
            last = memory.last_applied.get(m.kind)
            if (not m.adapts or m.kind in memory.jumped or last is None or t - last > reset
                    or t - memory.forced.get(m.kind, -math.inf) < reset):
                continue        # not tracking the sensor: what it shows is the INS's drift
            if S is not None:
                value = ekf.nis(S, p.z)
            sample = min(value / m.dof, NIS_CLIP)
            mean, t_prev, count = memory.nis_mean.get(m.kind, (1.0, t, 0))
            # a running mean of the samples until the window has filled, then exponential
            w = max(1.0 - math.exp(-max(t - t_prev, 0.0) / tau), 1.0 / (count + 1))
            memory.nis_mean[m.kind] = (mean + w * (sample - mean), t, count + 1)

    def classify_jumps(self, memory: GateMemory, t, parts, gated, blocks):
        """Whether a refused GNSS position is a jump of the receiver or a drift of the INS.

        A jump is held off, a drift re-anchored; sets ``memory.jumped``.

        ``parts``: the stamp's measurements with ``(z, H, R)`` (``Linearized``), ``gated``
        their flags, ``blocks`` their innovation covariances. With the kind's ``rate_witness``
        (a GNSS velocity, of this stamp or within 1 s): the receiver against itself, no INS
        involved -- the fix moved from the previous fix by more than the velocity times the
        interval allows (both fixes' and the velocity's covariances). Without one: the
        innovation stepped from the previous residual by more than the state's uncertainty
        allows. Either way not when the GNSS velocity is refused at the same stamp too
        (position and velocity both off say the INS moved). A step under ``jump_min`` is never
        a jump, nor is the first refusal after ``gate_reset_time`` without an applied update of
        the kind (after an outage the INS has drifted: re-anchor on it).
        """
        memory.consistent = set()
        if sum(1 for (m, *_), g in zip(parts, gated) if g and m.recover) > 1:
            for m, *_ in parts:
                memory.jumped.pop(m.kind, None)      # it was the INS after all
                if m.can_jump and m.kind in memory.residual:
                    memory.consistent.add(m.kind)
            return
        reset = self.config.gate_reset_time
        for (m, z, _, R, _), g, S in zip(parts, gated, blocks):
            if not (g and m.can_jump) or m.kind in memory.jumped or \
                    m.kind not in memory.residual:
                continue
            if t - memory.last_applied.get(m.kind, self.t0) >= reset:
                continue        # back after an outage: the INS drifted, re-anchor on it
            step, cov = self._step(memory, m, z, S, parts)
            if float(step @ step) > self.config.jump_min ** 2 and \
                    float(step @ np.linalg.solve(cov, step)) > self.threshold(m.dof):
                memory.jumped[m.kind] = t
            else:
                memory.consistent.add(m.kind)        # the receiver agrees with itself

    @staticmethod
    def _step(memory, m, z, S, parts):
        """The step of a position kind since its last residual, and its covariance."""
        z_prev, R_prev, m_prev = memory.residual[m.kind]
        dt = m.t - m_prev.t
        witness = m.rate_witness
        vel = next((p for p, *_ in parts if p.kind == witness), None)
        if vel is None and witness in memory.residual:
            vel = memory.residual[witness][2]
        if vel is not None and abs(vel.t - m.t) <= 1.0 and 0.0 < dt <= 2.0:
            step = earth.llh_delta_to_ned(m.llh, m_prev.llh) - vel.vel_n * dt
            return step, m.cov_ned + m_prev.cov_ned + vel.cov_ned * dt * dt
        return z - z_prev, S + R_prev

    def recover(self, memory: GateMemory, t, P, parts, gated, outcomes):
        """The gated kinds that are forced in (module docstring).

        Returns the covariance to use, the flags of what stays gated and a
        :class:`Recovery` of each kind forced in; sets the outcomes of those to 'forced'
        and of a held-off jump to reason 'jump'.
        """
        still = list(gated)
        inflated = None
        grown = []
        n = P.shape[0]
        reset = self.config.gate_reset_time
        for i, ((m, z, *_), g, o) in enumerate(zip(parts, gated, outcomes)):
            if not g or not m.recover:
                continue
            since = memory.last_applied.setdefault(m.kind, self.t0)
            if not m.reanchor:
                # only a run of refusals this long forces it in, never the first one of a run
                first, last = memory.refused.get(m.kind, (t, t))
                if t - last > STREAK_GAP or first <= since:
                    first = t
                memory.refused[m.kind] = (first, t)
                since = max(since, first)
            # (a kind that does not re-anchor is forced once per run: no recovery window)
            recovering = m.reanchor and t - memory.forced.get(m.kind, -math.inf) < reset
            jumped = memory.jumped.get(m.kind)
            held_off = False
            if jumped is not None and not recovering:
                if t - jumped < self.config.jump_time:
                    o.reason = "jump"
                    continue
                del memory.jumped[m.kind]
                held_off = True                 # refused long enough: re-anchor now
            believed = self.config.believe_receiver and m.kind in memory.consistent
            if t - since < reset and not (recovering or held_off or believed):
                continue
            if not (recovering or believed):
                memory.forced[m.kind] = t
            if inflated is None:
                inflated = P.copy()
            e = np.zeros(n)
            if m.states is not None:
                e[m.states] += z * z
            if m.rate_states is not None and not (believed and t - since < reset):
                # the error grew over the time without an update: its rate is unknown too
                tau = max(t - since, 1e-3)
                e[m.rate_states] += (z / tau) ** 2
            inflated[np.diag_indices(n)] += e
            grown.append(Recovery(m.kind, e, m.states, m.rate_states))
            o.status = "forced"
            still[i] = False
        return (P if inflated is None else inflated), still, grown
