"""The solution's consistency over a window of stamps: is its sigma true?

A filter whose heading is wrong, or whose sigmas are far too small, still applies most of
its measurements; one refused fix in a tight turn is normal. What tells the two apart is a
rate over a window: :class:`Consistency` is fed every update's outcome (an engine's
``on_update``) and judges, per GNSS kind and the wheel speed, the last :data:`WINDOW` s of stamps:

* the RMS normalized innovation ``r = sqrt(mean(NIS / dof))`` of the updates applied
  (the gate bounds each; the refused and the forced are judged by their own rates, so that
  one receiver jump or one recovery after an outage does not swamp the mean): about 1 when
  the sigmas are right. ``r`` of at least
  :data:`RATIO_ERROR` is an ERROR ("GNSS position innovations 6.1x their sigma over 20 s");
  at least :data:`RATIO_WARN`, a WARN;
* the share the gate refused: at least :data:`REFUSED_ERROR` an ERROR, at least
  :data:`REFUSED_WARN` a WARN (a few refused velocities in turns stay OK);
* the share the gate forced in (refused by the innovation, taken on the receiver's own
  history or as a recovery): at least :data:`FORCED_SHARE_ERROR` an ERROR (a solution that
  keeps leaving the fixes, each forced back at once, is never refused), judged once the
  kind's updates in the window span :data:`FORCED_SPAN` of it: a recovery after an outage
  forces for ``gate_reset_time`` s (5) at most, under half of 15 s of fixes, but all of a
  window that has nothing else yet;
* the recoveries that were divergences: the gate forcing the filter back onto a kind whose
  previous measurement it refused (within :data:`RUN_TIME` s; the forced fix after an
  outage, or one the receiver's own history vouches for among applied ones, is not one),
  counted once per recovery (forced updates less than :data:`RECOVERY_GAP` s apart are
  one). At least :data:`FORCED_ERROR` within :data:`FORCED_WINDOW` s, the last within the
  window, are an ERROR (diverge, forced back, diverge); once the window is clear of them
  the rates above judge alone.

With fewer than :data:`MIN_UPDATES` updates of a kind in the window nothing is judged. A
measurement a rewind applies again keeps its last outcome (one per kind and stamp). Free of
ROS: the node's diagnostics and an offline run use the same monitor.
"""
import math
from collections import deque

#: s of stamps each rate is taken over
WINDOW = 20.0
#: updates of a kind the window needs before it is judged
MIN_UPDATES = 10
#: RMS normalized innovation that is a WARN, an ERROR
RATIO_WARN = 3.0
RATIO_ERROR = 5.0
#: share of a kind refused by the gate that is a WARN, an ERROR
REFUSED_WARN = 0.2
REFUSED_ERROR = 0.5
#: share of a kind forced in by the gate that is an ERROR, over updates that span at least
#: this share of the window
FORCED_SHARE_ERROR = 0.5
FORCED_SPAN = 0.75
#: recoveries of a kind from divergence within FORCED_WINDOW s that are an ERROR
FORCED_ERROR = 2
FORCED_WINDOW = 60.0
#: s: a forced update whose kind's previous measurement, this recent, was refused ends a
#: divergence
RUN_TIME = 5.0
#: s: forced updates closer than this are one recovery
RECOVERY_GAP = 10.0
#: the kinds judged, in words
JUDGED = {"gnss_pos": ("GNSS position", "GNSS positions"),
          "gnss_vel": ("GNSS velocity", "GNSS velocities"),
          "wheel_speed": ("wheel speed", "wheel speeds")}
OK, WARN, ERROR = 0, 1, 2


class Consistency:
    """Windowed innovation statistics per anchoring kind, and a verdict."""

    def __init__(self, window=WINDOW):
        self.window = float(window)
        self._seen = {}          # (kind, t) -> (nis / dof or nan, status)
        self._order = deque()    # the keys of _seen in arrival order
        self._forced = {}        # (kind, t) of the recoveries that were divergences
        self._last_forced = {}   # kind -> stamp of its last forced update
        self.t = -math.inf

    def __call__(self, t, measurements, outcomes):
        dof = {m.kind: m.dof for m in measurements}
        for o in outcomes:
            if o.kind in JUDGED and o.status == "retracted":     # taken back: forgotten
                self._seen.pop((o.kind, t), None)
            if o.kind not in JUDGED or o.status not in ("applied", "gated", "forced"):
                continue
            nis = o.nis / dof[o.kind] if math.isfinite(o.nis) else math.nan
            if o.status == "forced":
                self._forced_at(o.kind, t)
            key = (o.kind, t)
            if key not in self._seen:
                self._order.append(key)
            self._seen[key] = (nis, o.status)
        self.t = max(self.t, t)
        self._prune()

    def _forced_at(self, kind, t):
        last = self._last_forced.get(kind, -math.inf)
        self._last_forced[kind] = max(last, t)
        if abs(t - last) < RECOVERY_GAP:
            return                                  # the same recovery (or a rewind of it)
        before = [(tk, st) for (k, tk), (_, st) in self._seen.items()
                  if k == kind and t - RUN_TIME <= tk < t]
        if before and max(before)[1] == "gated":
            self._forced[(kind, t)] = True

    def _prune(self):
        old = self.t - self.window
        order = self._order
        while order and order[0][1] < old:     # (arrival order is about stamp order)
            self._seen.pop(order.popleft(), None)
        if self._forced:
            old = self.t - FORCED_WINDOW
            for key in [k for k in self._forced if k[1] < old]:
                del self._forced[key]

    def summary(self):
        """Per judged kind: its window's counts, rates and recoveries, a dict.

        kind -> {'updates', 'ratio', 'refused_share', 'forced_share', 'span' (s of stamps
        the updates span), 'recoveries', 'last_recovery'} (the stamp of the last recovery).
        """
        out = {}
        for kind in JUDGED:
            mine = [(tk, v) for (k, tk), v in self._seen.items() if k == kind]
            stamps = [tk for tk, _ in mine]
            rows = [v for _, v in mine]
            nis = [v for v, s in rows if s == "applied" and math.isfinite(v)]
            refused = sum(1 for _, s in rows if s == "gated")
            forced = sum(1 for _, s in rows if s == "forced")
            out[kind] = {"updates": len(rows),
                         "ratio": math.sqrt(sum(nis) / len(nis)) if nis else math.nan,
                         "refused_share": refused / len(rows) if rows else math.nan,
                         "forced_share": forced / len(rows) if rows else math.nan,
                         "span": max(stamps) - min(stamps) if stamps else 0.0,
                         "recoveries": sum(1 for k, _ in self._forced if k == kind),
                         "last_recovery": max((tk for k, tk in self._forced if k == kind),
                                              default=-math.inf)}
        return out

    def verdict(self):
        """``(level, message)``: OK, WARN or ERROR and the cause in words ('' when OK)."""
        worst, causes = OK, []
        for kind, s in self.summary().items():
            one, many = JUDGED[kind]
            found = []
            if (s["recoveries"] >= FORCED_ERROR
                    and self.t - s["last_recovery"] <= self.window):
                found.append((ERROR, f"forced back onto the {many} it refused "
                                     f"{s['recoveries']} times in {FORCED_WINDOW:.0f} s: the "
                                     f"solution diverges from them"))
            if s["updates"] >= MIN_UPDATES:
                r, share = s["ratio"], s["refused_share"]
                r = 0.0 if math.isnan(r) else r
                level = ERROR if r >= RATIO_ERROR else WARN if r >= RATIO_WARN else OK
                if level:
                    found.append((level, f"{one} innovations {r:.1f}x their sigma over "
                                         f"{self.window:.0f} s"))
                level = (ERROR if share >= REFUSED_ERROR else
                         WARN if share >= REFUSED_WARN else OK)
                if level:
                    found.append((level, f"{share:.0%} of the {many} refused by the gate over "
                                         f"{self.window:.0f} s"))
                if (s["forced_share"] >= FORCED_SHARE_ERROR
                        and s["span"] >= FORCED_SPAN * self.window):
                    found.append((ERROR, f"{s['forced_share']:.0%} of the {many} forced in "
                                         f"over {self.window:.0f} s: the solution keeps "
                                         f"leaving them"))
            for level, text in found:
                worst = max(worst, level)
                causes.append((level, text))
        causes.sort(key=lambda c: -c[0])
        return worst, "; ".join(text for _, text in causes)

    def values(self):
        """The summary as (key, value) pairs for diagnostics."""
        kv = []
        for kind, s in self.summary().items():
            kv += [(f"{kind} window updates", s["updates"]),
                   (f"{kind} window innovation / sigma", s["ratio"]),
                   (f"{kind} window refused share", s["refused_share"]),
                   (f"{kind} window forced share", s["forced_share"]),
                   (f"{kind} recoveries in {FORCED_WINDOW:.0f} s", s["recoveries"])]
        return kv
