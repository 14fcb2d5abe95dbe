"""The node's wheel odometry input: ``nav_msgs/Odometry`` to wheel-speed samples.

With ``wheel.enabled`` the node subscribes ``wheel/odometry`` (remappable, the inputs' QoS)
and hands each sample to the engine as the measurement kinds of
:mod:`ins_gnss_fusion.core.odometry` (``wheel_speed``, and ``wheel_yaw_rate`` with
``wheel.yaw_rate``). A message is refused, with a reason counted as ``wheel_speed rejected:
<reason>``, when its ``child_frame_id`` is not ``base_frame`` (the twist must be base_link's:
``wheel.lever`` says where on it the odometer is), its speed or used yaw rate is not finite
(:func:`ins_gnss_fusion.ros.conversions.odometry_wheel`), or its stamp is not after the
previous accepted one ('stamp went backwards', 'duplicate stamp'); RESTART_AFTER such stamps
in a row are a source that restarted (a bag looped) and start its timeline afresh (counted
in ``restarts``).
"""
from .conversions import odometry_wheel

#: stamps going back (or repeated) in a row after which the source counts as restarted
RESTART_AFTER = 5


class WheelOdometryInput:
    """The edge checks of one wheel odometry topic (module docstring).

    ``topic``: its resolved name (for the node's words).
    """

    def __init__(self, topic):
        self.topic = topic
        self.restarts = 0
        self._last_t = None
        self._back_in_a_row = 0

    def take(self, msg, base_frame, wheel):
        """``(WheelInput or None, reason)`` of one message; ``wheel`` a ``WheelConfig``."""
        sample, reason = odometry_wheel(msg, base_frame, wheel.yaw_rate, wheel.speed_std,
                                        wheel.yaw_rate_std)
        if sample is None:
            return None, reason
        reason = self._in_order(sample.t)
        return (None, reason) if reason else (sample, "")

    def _in_order(self, t):
        """'' when ``t`` follows the last accepted stamp (or starts a new timeline)."""
        last = self._last_t
        if last is not None and t <= last:
            self._back_in_a_row += 1
            if self._back_in_a_row < RESTART_AFTER:
                return "duplicate stamp" if t == last else "stamp went backwards"
            self.restarts += 1
        self._back_in_a_row = 0
        self._last_t = t
        return ""
