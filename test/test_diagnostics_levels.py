"""The diagnostics' level and message: a GNSS gap is dead-reckoning until it is too long.

:func:`ins_gnss_fusion.ros.diagnostics.level_and_message` on the report's values: a gap
shorter than ``diagnostics_gnss_timeout`` is said at OK with its horizontal sigma, a longer
one or a sigma above ``diagnostics_max_std`` is a WARN naming the parameter; the time since
the last GNSS update counts the GNSS's own updates, not the aids'.
"""
import math

import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.core.measurements import GnssPosition
from ins_gnss_fusion.fusion import FusionEngine

DiagnosticStatus = pytest.importorskip("diagnostic_msgs.msg").DiagnosticStatus
from ins_gnss_fusion.ros import diagnostics as diag  # noqa: E402  (needs the ROS wheels)


def _kv(since, sig_h=0.5):
    return [("state", "running"), ("time since last gnss update [s]", since),
            ("position sigma horizontal [m]", sig_h), ("inputs without a publisher", "")]


@pytest.mark.parametrize("since, timeout, max_std, level, words", [
    (0.2, 10.0, 0.0, DiagnosticStatus.OK, "running"),
    (3.2, 10.0, 0.0, DiagnosticStatus.OK, "dead-reckoning: no GNSS update for 3.2 s, "
                                          "horizontal sigma 0.50 m"),
    (10.5, 10.0, 0.0, DiagnosticStatus.WARN, "over diagnostics_gnss_timeout, 10 s"),
    (3.2, 2.0, 0.0, DiagnosticStatus.WARN, "no GNSS update for 3.2 s"),
    (3.2, 10.0, 0.4, DiagnosticStatus.WARN, "over diagnostics_max_std (0.4 m)"),
    (3.2, 10.0, 0.6, DiagnosticStatus.OK, "dead-reckoning"),
    (math.nan, 10.0, 0.0, DiagnosticStatus.WARN, "no GNSS update yet"),
])
def test_a_gnss_gap_is_ok_until_the_timeout_or_the_sigma_bound(since, timeout, max_std,
                                                               level, words):
    got, message = diag.level_and_message(_kv(since), 0, gnss_timeout=timeout,
                                          max_std=max_std)
    assert got == level and words in message, message


def test_the_time_since_the_last_gnss_update_does_not_count_the_aids():
    from ins_gnss_fusion.core.estimator import NavState, initial_covariance
    params = config.validate({"filter.clock_states": False})
    eng = FusionEngine(params, output_rate=10.0)
    llh = np.array([0.8, 0.1, 200.0])
    nav = NavState(np.array([0.0, 0.0, 0.0, 1.0]), llh, np.zeros(3), np.zeros(3), np.zeros(3))
    eng.start(0.0, nav, initial_covariance(np.zeros(3), np.full(3, 0.01), np.ones(3),
                                           np.full(3, 0.1), params.imu))
    g = [0.0, 0.0, 1e-5]
    a = [0.0, 0.0, -9.80]
    eng.push(GnssPosition(0.5, llh, np.eye(3), np.zeros(3)))
    for k in range(1, 601):                  # 3 s at 200 Hz, standing: the ZUPT applies
        eng.push_imu(k * 0.005, g, a)
    values = dict(diag._filter_values(eng))
    assert eng.stats.applied.get("zupt", 0) > 0          # the aids updated meanwhile ...
    assert values["time since last gnss update [s]"] == pytest.approx(2.5, abs=1e-9)


def test_the_replay_counts_reports_that_say_the_same_thing_as_one():
    from ins_gnss_fusion.ros.graph import message_pattern
    a = message_pattern("no GNSS update for 52.8 s (over diagnostics_gnss_timeout, 10 s): "
                        "dead-reckoning, horizontal sigma 7.25 m")
    b = message_pattern("no GNSS update for 27.3 s (over diagnostics_gnss_timeout, 10 s): "
                        "dead-reckoning, horizontal sigma 3.10 m")
    assert a == b == ("no GNSS update for N s (over diagnostics_gnss_timeout, N s): "
                      "dead-reckoning, horizontal sigma N m")
    assert message_pattern("no publisher on /imu_2 (2 s)") == "no publisher on /imu_2 (N s)"
    assert message_pattern("no GNSS update yet") == "no GNSS update yet"
    assert message_pattern("no publisher on /2d_pose") == "no publisher on /2d_pose"
