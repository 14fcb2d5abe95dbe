"""The input streams before the time-ordered filter: restarts, order, lost samples.

:class:`RestartDetector` tells an IMU source that restarted (its stamps back in time, and
going on from there) from stray stamps; :class:`SortWindow` holds inputs for a few seconds
of stamps and releases them in stamp order (measurements before IMU samples at equal stamps,
the order of the offline run); :class:`MissingSamples` counts the IMU samples missing in the
stamps' gaps.
"""
import heapq
import math

#: release priorities at equal stamps: measurements first, then the IMU (the offline order)
MEASUREMENT, IMU = 0, 1


#: An IMU stamp this much older than the newest means the source restarted (s), once
#: RESTART_CONFIRM samples in a row go on from it (fewer are stray stamps, refused): the
#: rule of :class:`RestartDetector`, for the fusion engine and the outage injector alike.
RESTART_BACKWARDS = 1.0
RESTART_CONFIRM = 5


class RestartDetector:
    """Tells a source's restart from a stray old stamp.

    A restart: a bag played again, a driver restarted; the stamps go back more than
    ``backwards`` s and go on from there. A stray: one message of another time, a zero stamp.
    A restart is taken once ``confirm`` samples in a row continue the new timeline; until then
    they are held. If the old timeline goes on first, the held ones were strays.

    :meth:`push` returns ``(restarted, release, strays)``: the items to process now (after a
    restart: the held ones, the new loop's first samples) and the items refused as strays.
    :meth:`step` is its common case in one cheap call, for a caller at the IMU rate.
    """

    def __init__(self, backwards=RESTART_BACKWARDS, confirm=RESTART_CONFIRM, max_step=1.0):
        self.backwards = float(backwards)
        self.confirm = int(confirm)
        self.max_step = float(max_step)
        self.reset()

    def reset(self):
        self.newest = None
        self._held = []                 # (t, item) continuing a new timeline

    @property
    def held(self):
        """Samples held as the possible start of a new timeline."""
        return len(self._held)

    def behind(self, t):
        """Whether a stamp ``t`` is of another timeline than this one.

        Of a restart, or a stray: more than ``backwards`` s older than the newest stamp (or
        not a number).
        """
        newest = self.newest
        return newest is not None and not t >= newest - self.backwards

    def step(self, t):
        """:meth:`push` of the common case, cheap.

        The common case: a timeline is under way, nothing is held and ``t`` is not
        :meth:`behind` (the test written out here: this runs for every sample). Then ``t`` is
        taken as :meth:`push` would take it (the newest stamp when ahead) and its step from
        the newest stamp before is returned: > 0 ahead, <= 0 a repeat or a small step back
        (for the filter to refuse). Else None: :meth:`push` decides.
        """
        newest = self.newest
        if newest is None or self._held or not t >= newest - self.backwards:
            return None
        if t > newest:
            self.newest = t
        return t - newest

    def push(self, t, item):
        """The sample stamped ``t``; see the class docstring.

        ``item`` is what to hand back for it.
        """
        if self.step(t) is not None:
            return False, [item], []
        if self.newest is None:
            self.newest = t
            return False, [item], []
        held = self._held
        if not self.behind(t):
            # the old timeline goes on: what was held were strays
            self._held = []
            if t > self.newest:
                self.newest = t
            return False, [item], [i for _, i in held]
        if held and held[-1][0] < t <= held[-1][0] + self.max_step:
            held.append((t, item))
        else:
            strays, self._held = [i for _, i in held], [(t, item)]
            return False, [], strays
        if len(held) < self.confirm:
            return False, [], []
        self._held = []
        self.newest = held[-1][0]
        return True, [i for _, i in held], []


class SortWindow:
    """Holds inputs for ``window`` seconds of stamps and hands them on in stamp order.

    They go to ``sink(prio, item)``, at equal stamps measurements first, in kind order. The
    window follows the IMU stamps (one measurement with a wild stamp cannot push it ahead);
    ``window = 0`` passes everything through at once.

    Items pushed ``on_clock`` are on another clock than the IMU's: each is released at its
    stamp less ``offset()`` taken at the moment it is next in line (the IMU clock's offset
    as the filter estimates it then), so that it reaches the filter before the IMU samples
    that follow it on the filter's time, not after them (which would need a rewind). An
    offset that is not finite counts as 0: nothing is held back for ever.
    """

    def __init__(self, window, sink, offset=None):
        self.window = float(window)
        self._sink = sink
        self._offset = offset
        self._heap = []
        self._clocked = []             # the on_clock items, by their own stamps
        self._seq = 0
        self._newest = -math.inf

    def __len__(self):
        return len(self._heap) + len(self._clocked)

    def push(self, t, prio, item, on_clock=False):
        if self.window <= 0.0 and not self._heap and not self._clocked:
            self._sink(prio, item)
            return
        self._seq += 1
        # at equal stamps: measurements before the IMU, and measurements in kind order (the
        # offline order), whatever their order of arrival
        kind = item.order if prio == MEASUREMENT else 0
        entry = (t, prio, kind, self._seq, item)
        if on_clock and self._offset is not None:
            heapq.heappush(self._clocked, entry)
        else:
            heapq.heappush(self._heap, entry)
            if prio == IMU and t > self._newest:
                self._newest = t
        self.drain()

    def _next(self):
        """The entry due next (its on_clock stamp moved by the offset) and its heap."""
        heap, clocked = self._heap, self._clocked
        if clocked:
            first = clocked[0]
            offset = self._offset()
            if not math.isfinite(offset):      # (a filter gone non-finite: its own stamp)
                offset = 0.0
            entry = (first[0] - offset,) + first[1:]
            if not heap or entry < heap[0]:
                return entry, clocked
        return (heap[0], heap) if heap else (None, None)

    def drain(self, limit=None):
        """Release what is stamped before ``limit``, in stamp order.

        Default: the newest IMU stamp minus the window; ``math.inf``: everything.
        """
        if limit is None:
            limit = self._newest - self.window
        if not self._clocked:
            heap = self._heap
            while heap and heap[0][0] < limit:
                _, prio, _, _, item = heapq.heappop(heap)
                self._sink(prio, item)
                if self._clocked:          # (the sink may push)
                    break
            else:
                return
        while True:
            entry, heap = self._next()
            if entry is None or not entry[0] < limit:
                return
            heapq.heappop(heap)
            self._sink(entry[1], entry[4])

    def resize(self, window):
        """A new window; what a smaller one no longer holds is released (all at 0)."""
        self.window = float(window)
        self.drain(math.inf if self.window <= 0.0 else None)

    def clear(self):
        self._heap = []
        self._clocked = []
        self._newest = -math.inf


#: An IMU interval above MISSING_FACTOR measured intervals has samples missing (dropped by
#: a queue, a driver or a logger), counted; the measured interval is a running mean of
#: weight MISSING_EWMA. RATE_CHANGE_RUN such gaps in a row, each of the same number of
#: samples, are a lower rate (200 Hz to 100 Hz looks like every other sample lost).
MISSING_FACTOR = 1.5
MISSING_EWMA = 0.01
#: a step shorter than this many intervals after a gap: the two steps are counted together
#: (a late sample's gap and its successor's short step span what they would have)
JITTER_SHORT = 1.0
RATE_CHANGE_RUN = 20
#: the stamps' own jitter widens the gap limit: a step is a gap only above the interval plus
#: JITTER_K mean absolute deviations of the steps (a running mean of weight JITTER_EWMA;
#: a quarter of an interval over the first JITTER_WARMUP steps). A uniform publish jitter
#: of J moves a step by J at most, three of its mean deviations
JITTER_K = 5.0
JITTER_EWMA = 0.05
JITTER_WARMUP = 20


class MissingSamples:
    """The IMU samples missing in the stamp gaps, against the measured interval.

    :meth:`push` takes each step of the newest IMU stamp. A step above MISSING_FACTOR
    measured intervals is a gap that holds ``k = round(step / interval) - 1`` missing
    samples (stamp jitter below a quarter of an interval changes neither). The interval is a
    running mean of weight MISSING_EWMA, to which a gap adds the mean interval of its
    ``k + 1``, so that a burst of losses does not stretch the interval the next one is
    measured against. A gap followed by a step shorter than JITTER_SHORT intervals may be a
    late sample (stamps taken on publish): the two steps are counted together,
    ``round((gap + step) / interval) - 2``, when that is less.
    RATE_CHANGE_RUN gaps in a row of the same ``k`` are a new, lower rate:
    their mean becomes the interval and they count nothing. So a run of gaps is counted
    (``report(n)``, n > 0) when it ends: at a step that is not a gap or is a gap of another
    size, or at :meth:`settle`. A higher rate is learnt by the running mean (samples lost
    meanwhile, within about a hundred samples, are not counted).

    Stamps taken on publish jitter by up to several milliseconds, as much as the interval
    of a 150 Hz IMU: a step is a gap only when it is also above the interval plus JITTER_K
    mean deviations of the steps. A loss shorter than the jitter cannot be told from it.
    """

    def __init__(self, report):
        self.report = report
        self.interval = None            # the measured interval (s)
        self._run = 0                   # gaps in a row, each of _run_missing samples
        self._run_missing = 0
        self._run_time = 0.0            # their total length (s)
        self._last_dt = 0.0             # the last gap's step (s)
        self._correction = 0            # of the run's count: the last gap was jitter
        self._dev = 0.0                 # mean absolute deviation of the steps (s)
        self._steps = 0                 # steps taken into it

    def push(self, dt):
        """A step of ``dt`` > 0 s from the newest stamp to the next."""
        interval = self.interval
        if interval is None:
            self.interval = dt
            return
        dev = self._dev if self._steps >= JITTER_WARMUP else max(self._dev, 0.25 * interval)
        if dt <= max(MISSING_FACTOR * interval, interval + JITTER_K * dev):
            self._dev += JITTER_EWMA * (abs(dt - interval) - self._dev)
            self._steps += 1
            if self._run:
                if dt < JITTER_SHORT * interval:
                    # the gap's sample was late, its successor on time: the two steps
                    # span what they would have without the delay (stamps taken on
                    # publish jitter; no sample was lost in them)
                    k2 = max(round((self._last_dt + dt) / interval) - 2, 0)
                    self._correction = max(self._run_missing - k2, 0)
                self.settle()
            self.interval = interval + MISSING_EWMA * (dt - interval)
            return
        k = round(dt / interval) - 1
        if self._run and k != self._run_missing:
            self.settle()
        self._run += 1
        self._run_missing = k
        self._run_time += dt
        self._last_dt = dt
        if self._run == RATE_CHANGE_RUN:
            self.interval = self._run_time / RATE_CHANGE_RUN
            self._run, self._run_time = 0, 0.0
            return
        self.interval = interval + MISSING_EWMA * (dt / (k + 1) - interval)

    def push_steps(self, dts):
        """:meth:`push` of each step of ``dts`` in turn: its arithmetic, without its calls."""
        interval = self.interval
        if interval is None or self._run:
            for dt in dts:
                self.push(dt)
            return
        dev, steps = self._dev, self._steps
        for i, dt in enumerate(dts):
            d = dev if steps >= JITTER_WARMUP else max(dev, 0.25 * interval)
            if not dt <= max(MISSING_FACTOR * interval, interval + JITTER_K * d):
                # a gap: the rest step by step
                self.interval, self._dev, self._steps = interval, dev, steps
                for rest in dts[i:]:
                    self.push(rest)
                return
            dev += JITTER_EWMA * (abs(dt - interval) - dev)
            steps += 1
            interval = interval + MISSING_EWMA * (dt - interval)
        self.interval, self._dev, self._steps = interval, dev, steps

    @property
    def pending(self):
        """Whether a run of gaps is under way, not yet counted (:meth:`settle` counts it)."""
        return self._run > 0

    def settle(self):
        """Count the gaps of the run under way as losses."""
        n = self._run * self._run_missing - self._correction
        self._run, self._run_time, self._correction = 0, 0.0, 0
        if n > 0:
            self.report(n)
