"""Progress of long work: a one-line bar on a terminal, periodic lines elsewhere."""
import sys
import time


class Progress:
    """``progress(fraction)`` prints a bar on stderr.

    A line every 10 % when it is not a tty.
    """

    def __init__(self, label, stream=sys.stderr):
        self.label = label
        self.stream = stream
        self.tty = stream.isatty()
        self._last = -1
        self._t0 = time.perf_counter()

    def __call__(self, fraction):
        pct = int(100 * min(max(fraction, 0.0), 1.0))
        step = 1 if self.tty else 10
        if pct // step == self._last // step and pct != 100:
            return
        if pct == self._last:
            return
        self._last = pct
        elapsed = time.perf_counter() - self._t0
        if self.tty:
            bar = "#" * (pct // 4) + "-" * (25 - pct // 4)
            end = "\n" if pct == 100 else ""
            self.stream.write(f"\r{self.label} [{bar}] {pct:3d}% {elapsed:6.1f} s{end}")
        else:
            self.stream.write(f"{self.label}: {pct:3d}% ({elapsed:.1f} s)\n")
        self.stream.flush()
