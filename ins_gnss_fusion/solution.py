"""The solution format shared by every path: its columns and its output clock.

A solution is a mapping of the names in :data:`SOLUTION_COLUMNS` to (n,) arrays (one row
per output epoch). The offline run, the node and the bag rebuilder all emit rows on the IMU
stamps chosen by :class:`OutputClock`, so two paths over the same stamps give the same rows.
This module imports nothing of the package: every layer may use it.
"""
import math

SOLUTION_COLUMNS = ("t", "lat", "lon", "h", "vn", "ve", "vd", "roll", "pitch", "yaw",
                    "bgx", "bgy", "bgz", "bax", "bay", "baz", "lat_std", "lon_std", "h_std",
                    "vn_std", "ve_std", "vd_std", "roll_std", "pitch_std", "yaw_std", "gnss_on")

#: a solution row is GNSS-aided (``gnss_on = 1``) when a fix stamped within this many
#: seconds before it was delivered to the filter; the replay derives the same flag from the
#: recorded ``gnss/fix`` stamps
GNSS_ON_WINDOW = 1.0


class OutputClock:
    """Decides at which IMU stamps a solution is emitted.

    It picks the first stamp at or after each multiple of ``1 / rate``, so any two runs over
    the same stamps emit the same rows.
    """

    def __init__(self, rate):
        self.period = 1.0 / float(rate)
        self._next = None

    def due(self, t):
        if self._next is None:
            self._next = math.floor(t / self.period) * self.period
        if t + 1e-9 >= self._next:
            self._next = (math.floor((t + 1e-9) / self.period) + 1) * self.period
            return True
        return False
