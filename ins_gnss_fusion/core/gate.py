"""The innovation gate of the error-state filters: thresholds, GNSS jumps and recoveries.

Each kind of measurement is gated by the chi-square quantile of its own degrees of freedom.
A refused measurement of a kind that has had no applied update for ``gate_reset_time`` s
(each kind on its own clock) is applied with its states' covariance inflated by the
innovation (``P_ii += z_i^2``; for a position also its rate, the velocity, by ``(z_i /
tau)^2`` over the time ``tau`` without an update): the filter re-anchors on the sensor
instead of drifting away from it for good. A recovery so begun lasts ``gate_reset_time`` s,
during which each refused measurement of the kind is forced in the same way. A refused GNSS
position whose innovation *stepped* (the receiver jumped, :meth:`InnovationGate.classify_jumps`)
is refused for up to ``jump_time`` s instead of being forced in.

:class:`GateMemory` is what the gate remembers of each kind; it is part of a filter's
snapshot, shared by reference, and copied before an update changes it.
"""
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import earth

#: a kind that does not re-anchor (``Measurement.reanchor``, a ZUPT) is forced in only by a
#: run of refusals ``gate_reset_time`` long, once (the refusals after it start a new run);
#: a pause longer than this (s) between two refusals starts a new run (a new standstill)
STREAK_GAP = 1.0


class ChiSquareGate:
    """Chi-square thresholds by degrees of freedom, for one probability (None: no gate)."""

    def __init__(self, probability):
        self.probability = probability
        self._by_dof = {}

    def threshold(self, dof):
        """The NIS above which a ``dof``-dimensional innovation is refused."""
        if self.probability is None:
            return math.inf
        if dof not in self._by_dof:
            from scipy.stats import chi2
            self._by_dof[dof] = float(chi2.ppf(self.probability, dof))
        return self._by_dof[dof]


@dataclass
class GateMemory:
    """What the gate remembers of each kind (dicts keyed by the kind's name).

    ``last_applied``: stamp of its last applied update; ``forced``: stamp of the force that
    began a recovery; ``residual``: ``(z, R, measurement)`` of its last refused or post-fit
    residual; ``jumped``: stamp of the step that began a GNSS jump; ``refused``: ``(first,
    last)`` stamps of its run of refusals.
    """

    last_applied: dict = field(default_factory=dict)
    forced: dict = field(default_factory=dict)
    residual: dict = field(default_factory=dict)
    jumped: dict = field(default_factory=dict)
    refused: dict = field(default_factory=dict)

    def copy(self):
        """A copy whose dicts can be changed without touching this one's."""
        return GateMemory(dict(self.last_applied), dict(self.forced), dict(self.residual),
                          dict(self.jumped), dict(self.refused))


class Recovery(NamedTuple):
    """A kind the gate forced in: ``e`` the (n,) diagonal added to the covariance, the
    kind's ``states`` and ``rate_states`` slices."""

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

    def classify_jumps(self, memory: GateMemory, t, parts, gated, blocks):
        """Whether a refused GNSS position is a jump of the receiver (held off) rather
        than a drift of the INS (re-anchored); sets ``memory.jumped``.

        ``parts``: the stamp's measurements with ``(z, H, R)`` (``Linearized``), ``gated`` their flags,
        ``blocks`` their innovation covariances. With the kind's ``rate_witness`` (a GNSS
        velocity, of this stamp or within 1 s): the receiver against itself, no INS
        involved -- the fix moved from the previous fix by more than the velocity times
        the interval allows (both fixes' and the velocity's covariances). Without one: the
        innovation stepped from the previous residual by more than the state's uncertainty
        allows. Either way not when the GNSS velocity is refused at the same stamp too
        (position and velocity both off say the INS moved). A step under ``jump_min`` is
        never a jump, nor is the first refusal after ``gate_reset_time`` without an applied
        update of the kind (after an outage the INS has drifted: re-anchor on it)."""
        if sum(1 for (m, *_), g in zip(parts, gated) if g and m.recover) > 1:
            for m, *_ in parts:
                memory.jumped.pop(m.kind, None)      # it was the INS after all
            return
        reset = self.config.gate_reset_time
        for (m, z, _, R), g, S in zip(parts, gated, blocks):
            if not (g and m.can_jump) or m.kind in memory.jumped or \
                    m.kind not in memory.residual:
                continue
            if t - memory.last_applied.get(m.kind, self.t0) >= reset:
                continue        # back after an outage: the INS drifted, re-anchor on it
            step, cov = self._step(memory, m, z, S, parts)
            if float(step @ step) > self.config.jump_min ** 2 and \
                    float(step @ np.linalg.solve(cov, step)) > self.threshold(m.dof):
                memory.jumped[m.kind] = t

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
        and of a held-off jump to reason 'jump'."""
        still = list(gated)
        inflated = None
        grown = []
        n = P.shape[0]
        reset = self.config.gate_reset_time
        for i, ((m, z, _, _), g, o) in enumerate(zip(parts, gated, outcomes)):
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
            if t - since < reset and not (recovering or held_off):
                continue
            if not recovering:
                memory.forced[m.kind] = t
            if inflated is None:
                inflated = P.copy()
            e = np.zeros(n)
            if m.states is not None:
                e[m.states] += z * z
            if m.rate_states is not None:
                # the error grew over the time without an update: its rate is unknown too
                tau = max(t - since, 1e-3)
                e[m.rate_states] += (z / tau) ** 2
            inflated[np.diag_indices(n)] += e
            grown.append(Recovery(m.kind, e, m.states, m.rate_states))
            o.status = "forced"
            still[i] = False
        return (P if inflated is None else inflated), still, grown
