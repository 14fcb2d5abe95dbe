"""Time ordering for any estimator: kept history, late measurements, statistics.

:class:`TimeOrderedFilter` drives an :class:`~.estimator.Estimator` with IMU samples and
measurements in any arrival order and gives the result of processing them in stamp order:

* a measurement is applied at its own stamp. Ahead of the IMU it waits, and the IMU interval
  that contains its stamp is split there (predict to the stamp, update, go on with the same
  sample). Measurements of one stamp (of different kinds) are applied together, in one
  stacked update.
* a late measurement rewinds the estimator to the stored state of the interval that contains
  it, applies it and re-predicts through the kept samples, re-applying later measurements
  (and retrying those gated before) and undoing what they did to the statistics first: the
  result does not depend on the order in which messages arrive.
* input that cannot be used (non-finite or implausible samples, stamps going backwards,
  duplicates keyed by (kind, stamp), measurements older than the history or that fail their
  own validation) is refused with a reason and counted in :class:`FilterStats`.

The streams before it (a source's restart, the sort window, missing samples) are
:mod:`~.input_order`'s.
"""
import bisect
import math
from collections import deque
from dataclasses import dataclass, field

from .estimator import RETRACTED, KindOutcome
from .sample_block import DeferredSnapshot, predict_run

#: rejection reasons of the innovation gate: refused, and refused as a jump of the sensor
GATE = "innovation gate"
GATE_JUMP = "innovation gate (jump)"

#: inputs beyond these are refused as implausible (rad/s, m/s^2)
MAX_RATE = 50.0
MAX_SPECIFIC_FORCE = 500.0


@dataclass(frozen=True)
class OrderingConfig:
    """The ordering's settings: the kept history and the IMU gap threshold.

    ``history``: seconds of IMU samples kept to apply late measurements; an IMU interval
    longer than ``max_imu_gap`` (s) is counted as a gap.
    """

    history: float = 2.0
    max_imu_gap: float = 0.1

    def __post_init__(self):
        if not self.history > 0.0:
            raise ValueError("history must be positive (s)")
        if not self.max_imu_gap > 0.0:
            raise ValueError("max_imu_gap must be positive (s)")


@dataclass
class UpdateResult:
    """What happened to one measurement, and its normalized innovation squared.

    The status is 'applied', 'forced', 'gated', 'pending' or 'rejected' (with the reason).
    """

    status: str
    reason: str = ""
    nis: float = float("nan")


def _bump(d, key, n=1):
    d[key] = d.get(key, 0) + n
    if not d[key]:
        del d[key]


@dataclass
class FilterStats:
    """Counts of a filter's input, per measurement kind where it applies."""

    imu_accepted: int = 0
    imu_gaps: int = 0
    imu_rejected: dict = field(default_factory=dict)     # reason -> n
    applied: dict = field(default_factory=dict)          # kind -> n
    forced: dict = field(default_factory=dict)           # kind -> n (also in applied)
    late: dict = field(default_factory=dict)             # kind -> n
    rewound: dict = field(default_factory=dict)          # kind -> n applied by a rewind
    rejected: dict = field(default_factory=dict)         # kind -> {reason -> n}
    last_update_t: float = float("nan")
    last_nis: dict = field(default_factory=dict)         # kind -> NIS of its last update
    last_t: dict = field(default_factory=dict)           # kind -> stamp of its last update

    def count(self, counter, kind, reason=None, n=1):
        """Add ``n`` to ``counter`` ('applied', 'forced', 'late', 'rewound', 'rejected')."""
        table = getattr(self, counter)
        if reason is None:
            _bump(table, kind, n)
        else:
            _bump(table.setdefault(kind, {}), reason, n)
            if not table[kind]:
                del table[kind]

    def merged(self, other: "FilterStats") -> "FilterStats":
        """The counts of both (the last values of ``other``, when it has any)."""
        out = FilterStats(self.imu_accepted + other.imu_accepted,
                          self.imu_gaps + other.imu_gaps)
        for src in (self, other):
            for reason, n in src.imu_rejected.items():
                _bump(out.imu_rejected, reason, n)
            for counter in ("applied", "forced", "late", "rewound"):
                for kind, n in getattr(src, counter).items():
                    out.count(counter, kind, n=n)
            for kind, reasons in src.rejected.items():
                for reason, n in reasons.items():
                    out.count("rejected", kind, reason, n)
        has_other = math.isfinite(other.last_update_t)
        out.last_update_t = other.last_update_t if has_other else self.last_update_t
        out.last_nis = dict(self.last_nis, **other.last_nis)
        out.last_t = dict(self.last_t, **other.last_t)
        return out

    def rejected_total(self, kind=None):
        """Measurements refused (of one kind, or of all)."""
        kinds = [kind] if kind is not None else list(self.rejected)
        return sum(sum(self.rejected.get(k, {}).values()) for k in kinds)


class TimeOrderedFilter:
    """Any estimator, in stamp order (module docstring).

    Parameters
    ----------
    estimator : an :class:`~.estimator.Estimator` at its initial state.
    config : OrderingConfig
    on_step : optional ``callable(t, dt)`` called after each IMU sample covering
        ``(t - dt, t]`` has been processed (not for samples re-processed by a rewind).
    on_update : optional ``callable(t, measurements, outcomes)`` called after each update
        of the estimator (the measurements of one stamp and their
        :class:`~.estimator.KindOutcome`; again for those a rewind re-applies).
    """

    def __init__(self, estimator, config: OrderingConfig = OrderingConfig(), on_step=None,
                 on_update=None):
        self.estimator = estimator
        self.config = config
        self.on_step = on_step
        self.on_update = on_update
        self._history = float(config.history)
        self._hist = deque()       # (snapshot, sample) in time order
        self._pending = []         # measurements ahead of the IMU, by (t, order)
        self._seen = deque()       # (measurements of one stamp, stats effects), in order
        self._arrivals = {}        # id of a measurement in _seen -> its 'late', 'rewound'
        self._effects = None
        self.stats = FilterStats()

    # ------------------------------------------------------------------ state
    @property
    def t(self):
        return self.estimator.t

    @property
    def nav(self):
        return self.estimator.nav

    @property
    def P(self):
        return self.estimator.covariance

    # ------------------------------------------------------------------ inputs
    def push_imu(self, t, gyro, accel):
        """One raw IMU sample (rad/s, m/s^2, body FRD) covering ``(t_prev, t]``.

        ``gyro`` and ``accel`` are kept as given (pass tuples or lists). Returns '' when the
        sample is taken, else the reason it is refused (counted).
        """
        t = float(t)
        est = self.estimator
        reason = imu_sample_problem(t, gyro, accel)
        if not reason and t <= est.t:
            reason = "duplicate stamp" if t == est.t else "stamp went backwards"
        if reason:
            _bump(self.stats.imu_rejected, reason)
            return reason
        dt = t - est.t
        if dt > self.config.max_imu_gap:
            self.stats.imu_gaps += 1
        sample = (t, gyro, accel)
        self._hist.append((est.snapshot(), sample))
        self._trim(t - self._history)
        if self._pending:
            self._process(sample)
        else:
            est.predict(t, gyro, accel)     # (_process without a measurement to apply)
        self.stats.imu_accepted += 1
        if self.on_step is not None:
            self.on_step(t, dt)
        return ""

    def push_imu_block(self, times, gyros, accels, samples, out, start, stop, t_output, acc):
        """Plain samples ``start`` to at most ``stop`` in one call; the index after them.

        The caller checked them as :meth:`push_imu` would (finite, plausible, each after the
        one before and the estimator): arrays, and ``samples`` the ``(t, gyro, accel)`` of
        each for the history; ``out`` the rows of the run. :func:`~.sample_block.predict_run`
        takes them up to a covariance step, a pending measurement, a gap or ``t_output``;
        ``on_step`` is not called (the caller does its part: ``acc``, its 4 sums of rate x
        dt and dt, a list).
        """
        t_pending = self._pending[0].t if self._pending else math.inf
        k, block = predict_run(self.estimator, times, gyros, accels, out, start, stop,
                               self.config.max_imu_gap, t_pending, t_output, acc)
        if block is not None:
            hist = self._hist
            hist.extend((DeferredSnapshot(samples[i - 1][0] if i > start else block.first.t,
                                          block, i), samples[i]) for i in range(start, k))
            self._trim(samples[k - 1][0] - self._history)
            self.stats.imu_accepted += k - start
        return k

    def take_pending(self):
        """The measurements waiting for the IMU to reach them, taken out.

        For a new filter after a re-initialization.
        """
        out, self._pending = self._pending, []
        return out

    def push(self, m, arrived_late=None) -> UpdateResult:
        """One measurement: applied now, held until the IMU reaches it, or refused.

        ``arrived_late``: whether it counts as late when it is older than the estimator
        (default: when it is; the caller that moved it back in time says whether it came
        late before it was moved).
        """
        reason = m.validate()
        if reason:
            return self._reject(m, reason)
        est_t = self.estimator.t
        if m.t > est_t:
            if m.t > est_t + self._history:
                return self._reject(m, "ahead of the IMU by more than the history")
            if any(p.kind == m.kind and p.t == m.t for p in self._pending):
                return self._reject(m, "duplicate stamp")
            keys = [(p.t, p.order) for p in self._pending]
            self._pending.insert(bisect.bisect(keys, (m.t, m.order)), m)
            return UpdateResult("pending")
        if any(p.kind == m.kind and p.t == m.t for g, _ in self._seen for p in g):
            return self._reject(m, "duplicate stamp")
        if m.t == est_t and not (self._seen and self._seen[-1][0][0].t == est_t):
            return self._apply_recorded([m])[0]
        return self._rewind(m, m.t < est_t if arrived_late is None else arrived_late)

    # ------------------------------------------------------------------ internals
    def _trim(self, horizon):
        hist = self._hist
        if hist[0][1][0] >= horizon:
            return
        while hist and hist[0][1][0] < horizon:
            hist.popleft()
        # a rewind restores at the earliest the first kept snapshot: measurements at or
        # before it can no longer be re-applied
        oldest = hist[0][0].t if hist else self.estimator.t
        seen = self._seen
        while seen and seen[0][0][0].t <= oldest:
            for m in seen.popleft()[0]:
                self._arrivals.pop(id(m), None)

    def _rewind(self, m, late=True):
        """A late measurement: back to the interval (t_prev, t_k] that contains it.

        It is counted as late when ``late``.
        """
        j = self._interval_before(m.t)
        if j is None:
            return self._reject(m, "older than the kept IMU history")
        counters = ("late", "rewound") if late else ("rewound",)
        for counter in counters:       # (at the current stamp it joins that stamp's update)
            self.stats.count(counter, m.kind)
        self._arrivals[id(m)] = counters
        return self._replay(j, [m], watch=m) or UpdateResult("applied")

    def retract(self, kinds, since):
        """Take back the measurements of ``kinds`` stamped after ``since`` (s).

        Those applied: the filter goes back to the interval of the first and runs on
        without them, as a rewind does (exact; their counts undone), and ``on_update`` is
        told of each with the outcome status 'retracted' (a log of the updates forgets it);
        those pending are dropped. Only those within the kept history can be taken back:
        older ones stay applied. Returns how many were taken back.
        """
        def drop(p):
            return p.kind in kinds and p.t > since
        n = sum(1 for p in self._pending if drop(p))
        self._pending = [p for p in self._pending if not drop(p)]
        first = next((g[0].t for g, _ in self._seen if any(drop(p) for p in g)), None)
        j = None if first is None else self._interval_before(first)
        if j is None:
            return n
        applied = [p for g, _ in self._seen for p in g if drop(p)]
        for p in applied:              # (its own arrival's counts go with it)
            for counter in self._arrivals.pop(id(p), ()):
                self.stats.count(counter, p.kind, n=-1)
        self._replay(j, [], drop=drop)
        if self.on_update is not None:
            for p in applied:
                self.on_update(p.t, [p], [KindOutcome(p.kind, RETRACTED, reason="taken back")])
        return n + len(applied)

    def _interval_before(self, t):
        """The index of the newest history entry before ``t`` (None: none kept)."""
        hist = self._hist
        for i in range(len(hist) - 1, -1, -1):
            if hist[i][0].t < t:
                return i
        return None

    def _replay(self, j, extra, watch=None, drop=None):
        """Back to history entry ``j``; its samples again, with ``extra`` measurements.

        The measurements applied after it go back to the pending ones (their counts
        undone), less those ``drop`` is true for. Returns the result of ``watch``.
        """
        hist = self._hist
        replay = list(hist)[j:]
        for _ in range(len(hist) - j):
            hist.pop()
        self.estimator.restore(replay[0][0])
        t_from = self.estimator.t
        redo = [(g, eff) for g, eff in self._seen if g[0].t > t_from]
        self._seen = deque((g, eff) for g, eff in self._seen if g[0].t <= t_from)
        for _, eff in reversed(redo):
            self._undo(eff)
        again = [p for g, _ in redo for p in g if drop is None or not drop(p)]
        self._pending = sorted(again + extra + self._pending, key=lambda p: (p.t, p.order))
        result = None
        for _, sample in replay:
            hist.append((self.estimator.snapshot(), sample))
            result = self._process(sample, watch=watch) or result
        return result

    def _process(self, sample, watch=None):
        t, gyro, accel = sample
        result = None
        pending = self._pending
        est = self.estimator
        while pending and pending[0].t <= t:
            stamp = pending[0].t
            group = []
            while pending and pending[0].t == stamp:
                group.append(pending.pop(0))
            if stamp > est.t:
                est.predict(stamp, gyro, accel)
            results = self._apply_recorded(group)
            for m, r in zip(group, results):
                if m is watch:
                    result = r
        if t > est.t:
            est.predict(t, gyro, accel)
        return result

    def _apply_recorded(self, group):
        """Apply the measurements of one stamp; remember them for rewinds.

        They are remembered with their effect on the counts. Returns one UpdateResult per
        measurement, in order.
        """
        self._effects = []
        try:
            # groups leave the pending list in (t, order) order: the estimator's own order
            outcomes = self.estimator.update(group)
            if self.on_update is not None:
                self.on_update(self.estimator.t, group, outcomes)
            results = [self._tally(m, o) for m, o in zip(group, outcomes)]
        finally:
            effects, self._effects = self._effects, None
        self._seen.append((group, effects))
        return results

    def _tally(self, m, outcome):
        st = self.stats
        if outcome.status in ("applied", "forced"):
            self._effect("applied", m.kind)
            if outcome.status == "forced":
                self._effect("forced", m.kind)
            st.last_update_t = m.t
            st.last_nis[m.kind] = outcome.nis
            st.last_t[m.kind] = m.t
            return UpdateResult(outcome.status, "", outcome.nis)
        if outcome.status == "gated":
            reason = GATE_JUMP if outcome.reason == "jump" else GATE
        else:
            reason = outcome.reason
        self._effect("rejected", m.kind, reason)
        return UpdateResult(outcome.status, reason, outcome.nis)

    def _effect(self, counter, kind, reason=None):
        self.stats.count(counter, kind, reason)
        if self._effects is not None:
            self._effects.append((counter, kind, reason))

    def _undo(self, effects):
        for counter, kind, reason in effects:
            self.stats.count(counter, kind, reason, -1)

    def _reject(self, m, reason):
        self._effect("rejected", m.kind, reason)
        return UpdateResult("rejected", reason)


def imu_sample_problem(t, gyro, accel):
    """'' when an IMU sample is finite and plausible, else the reason."""
    if not math.isfinite(t + gyro[0] + gyro[1] + gyro[2] + accel[0] + accel[1] + accel[2]):
        return "non-finite value"
    m, a = MAX_RATE, MAX_SPECIFIC_FORCE
    if not (-m < gyro[0] < m and -m < gyro[1] < m and -m < gyro[2] < m
            and -a < accel[0] < a and -a < accel[1] < a and -a < accel[2] < a):
        return "implausible value"
    if (accel[0] == 0.0 and accel[1] == 0.0 and accel[2] == 0.0 and gyro[0] == 0.0
            and gyro[1] == 0.0 and gyro[2] == 0.0):
        # no real sensor reads exactly zero on six axes (gravity, noise): a driver's empty
        # message or a failed read
        return "all values zero"
    return ""
