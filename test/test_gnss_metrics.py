"""Tests of the evaluation against the GNSS itself (bags without ground truth)."""
import json

import numpy as np
import pytest

from ins_gnss_fusion.analysis import gnss_figures, gnss_report
from ins_gnss_fusion.analysis import gnss_metrics as G
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.attitude import dcm_from_euler
from ins_gnss_fusion.data.outages import OutageSchedule
from ins_gnss_fusion.solution import SOLUTION_COLUMNS

LLH0 = np.array([np.radians(45.06), np.radians(7.66), 250.0])
LEVER = np.array([0.8, -0.3, -1.2])          # antenna in the body frame (FRD), m
T0 = 1000.0
ROLL, PITCH = 0.02, -0.01


# --------------------------------------------------------------------------------------
# helpers: synthetic solutions and the GNSS made from them
# --------------------------------------------------------------------------------------

def _wrap(a):
    return np.pi - (np.pi - np.asarray(a, dtype=float)) % (2.0 * np.pi)


def make_solution(t, enu, vel_ned, yaw):
    """A solution dict with every column of SOLUTION_COLUMNS from an ENU track at LLH0."""
    llh = earth.enu_to_llh(enu, LLH0)
    n = t.size
    sol = {"t": t, "lat": llh[:, 0], "lon": llh[:, 1], "h": llh[:, 2],
           "vn": vel_ned[:, 0], "ve": vel_ned[:, 1], "vd": vel_ned[:, 2],
           "roll": np.full(n, ROLL), "pitch": np.full(n, PITCH), "yaw": _wrap(yaw),
           "gnss_on": np.ones(n, dtype=int)}
    for c in ("bgx", "bgy", "bgz"):
        sol[c] = np.full(n, np.radians(5.0) / 3600.0)
    for c in ("bax", "bay", "baz"):
        sol[c] = np.linspace(0.0, 0.01, n)
    for c in ("lat_std", "lon_std", "h_std"):
        sol[c] = np.full(n, 0.4)
    for c in ("vn_std", "ve_std", "vd_std"):
        sol[c] = np.full(n, 0.05)
    for c in ("roll_std", "pitch_std", "yaw_std"):
        sol[c] = np.full(n, 0.002)
    assert set(sol) == set(SOLUTION_COLUMNS)
    return sol


def circle_solution(duration=80.0, rate=10.0, radius=60.0, speed=10.0):
    """A constant-rate left turn (more than two full turns: the yaw crosses +-pi)."""
    t = T0 + np.arange(0.0, duration + 1e-9, 1.0 / rate)
    ang = speed / radius * (t - T0)
    enu = np.column_stack((radius * np.sin(ang), radius * (1 - np.cos(ang)), np.zeros(t.size)))
    vel = np.column_stack((speed * np.sin(ang), speed * np.cos(ang), np.zeros(t.size)))
    sol = make_solution(t, enu, vel, np.pi / 2 - ang)
    return sol, -speed / radius                       # yaw rate, rad/s


def line_solution(duration=100.0, rate=10.0, speed=12.0, heading=np.radians(30.0)):
    """A straight drive at constant speed and heading."""
    t = T0 + np.arange(0.0, duration + 1e-9, 1.0 / rate)
    d = speed * (t - T0)
    enu = np.column_stack((d * np.sin(heading), d * np.cos(heading), np.zeros(t.size)))
    vel = np.tile([speed * np.cos(heading), speed * np.sin(heading), 0.0], (t.size, 1))
    return make_solution(t, enu, vel, np.full(t.size, heading)), 0.0


def _llh(sol):
    return np.column_stack([sol[c] for c in ("lat", "lon", "h")])


def _euler(sol):
    return np.column_stack([sol[c] for c in ("roll", "pitch", "yaw")])


def offset_llh(llh, ned):
    """The points ``ned`` metres (NED at each point) from ``llh``, exactly (via ECEF)."""
    r = earth.llh_to_ecef(llh) + np.einsum("nji,nj->ni", earth.mat_ne(llh[:, 0], llh[:, 1]),
                                           ned)
    return earth.ecef_to_llh(r)


def gnss_from(sol, yaw_rate, every=10, offset_ned=(0.0, 0.0, 0.0), std=(0.5, 0.5, 1.0)):
    """Fixes and velocities of the antenna at every ``every``-th solution row.

    The antenna is IMU + C_b^n LEVER, moving at v + C_b^n (w_b x LEVER) with
    w_b = yaw_rate C_n^b e_z (constant roll and pitch); ``offset_ned`` is added to the fixes.
    """
    idx = np.arange(0, sol["t"].size, every)
    mat_nb = dcm_from_euler(_euler(sol)[idx])
    mat_bn = np.swapaxes(mat_nb, -1, -2)
    ant = offset_llh(_llh(sol)[idx], np.einsum("nij,j->ni", mat_bn, LEVER))
    fix = offset_llh(ant, np.tile(np.asarray(offset_ned, dtype=float), (idx.size, 1)))
    w_b = yaw_rate * mat_nb[:, :, 2]
    vel = (np.column_stack([sol[c][idx] for c in ("vn", "ve", "vd")])
           + np.einsum("nij,nj->ni", mat_bn, np.cross(w_b, LEVER)))
    m = idx.size
    std = np.tile(np.asarray(std, dtype=float), (m, 1))
    return {"t": sol["t"][idx].copy(), "llh": fix, "std_pos_ned": std,
            "pos_cov_ned": np.einsum("ni,ij->nij", std ** 2, np.eye(3)),
            "status": np.zeros(m, dtype=int), "vel_t": sol["t"][idx].copy(), "vel_n": vel,
            "std_vel_ned": np.full((m, 3), 0.1)}


# --------------------------------------------------------------------------------------
# interpolation
# --------------------------------------------------------------------------------------

def test_attitude_interpolates_the_short_way_through_the_yaw_wrap():
    sol = {"t": np.array([0.0, 1.0]), "lat": np.zeros(2) + 0.7, "lon": np.array([np.pi - 1e-7,
                                                                              -np.pi + 1e-7]),
           "h": np.zeros(2), "roll": np.zeros(2), "pitch": np.zeros(2),
           "yaw": np.array([np.pi - 0.1, -np.pi + 0.1])}
    at = G.solution_at(sol, [0.5])
    expected = dcm_from_euler([0.0, 0.0, np.pi]).T
    assert np.allclose(at["mat_bn"][0], expected, atol=1e-12)
    assert np.isclose(abs(at["llh"][0, 1]), np.pi, atol=1e-12)   # longitude across +-pi too
    assert np.allclose(at["rate_b"][0], [0.0, 0.0, 0.2], atol=1e-12)


def test_attitude_between_rows_of_a_turn_is_the_analytic_one():
    sol, yaw_rate = circle_solution(duration=60.0)
    t = T0 + np.arange(0.05, 60.0, 0.37)
    at = G.solution_at(sol, t)
    ang = 10.0 / 60.0 * (t - T0)
    truth = np.swapaxes(dcm_from_euler(np.column_stack(
        (np.full(t.size, ROLL), np.full(t.size, PITCH), np.pi / 2 - ang))), -1, -2)
    assert np.all(at["valid"])
    assert np.max(np.abs(at["mat_bn"] - truth)) < 1e-12
    w_b = yaw_rate * dcm_from_euler([ROLL, PITCH, 0.0])[:, 2]
    assert np.allclose(at["rate_b"], w_b, atol=1e-12)


def test_stamps_outside_the_solution_or_across_a_gap_are_not_used():
    sol, _ = line_solution(duration=20.0)
    keep = (sol["t"] < T0 + 5.0) | (sol["t"] > T0 + 8.0)          # a 3 s gap
    sol = {k: v[keep] for k, v in sol.items()}
    at = G.solution_at(sol, [T0 - 1.0, T0 + 2.0, T0 + 6.5, T0 + 20.0, T0 + 21.0])
    assert at["valid"].tolist() == [False, True, False, True, False]


# --------------------------------------------------------------------------------------
# GNSS-on residuals
# --------------------------------------------------------------------------------------

def test_residuals_vanish_on_a_turning_trajectory_with_a_lever_arm():
    sol, yaw_rate = circle_solution()
    gnss = gnss_from(sol, yaw_rate)
    m = G.evaluate_against_gnss(sol, gnss, lever_arm_b=LEVER)
    p, v = m["position_residuals"], m["velocity_residuals"]
    assert p["n_used"] == gnss["t"].size == 81
    assert p["horizontal_max_m"] < 1e-6 and p["vertical_max_m"] < 1e-6
    assert v["n_used"] == 81
    assert v["horizontal_max_m_s"] < 1e-9 and v["vertical_max_m_s"] < 1e-9
    # without the lever arm the residual is the arm itself
    m0 = G.evaluate_against_gnss(sol, gnss)
    assert np.isclose(m0["position_residuals"]["vertical_rms_m"],
                      abs(dcm_from_euler([ROLL, PITCH, 0.0]).T @ LEVER)[2], atol=1e-6)


def test_residuals_vanish_between_solution_rows_on_a_line():
    sol, _ = line_solution()
    gnss = gnss_from(sol, 0.0)
    # fixes at the true antenna 0.04 s after each row (the solution is interpolated there);
    # the last one is beyond the solution's end
    shifted = dict(gnss, t=gnss["t"] + 0.04)
    shifted["llh"] = offset_llh(np.column_stack([np.interp(shifted["t"], sol["t"], sol[c])
                                                 for c in ("lat", "lon", "h")]),
                                np.tile(dcm_from_euler(_euler(sol)[0]).T @ LEVER,
                                        (shifted["t"].size, 1)))
    p = G.evaluate_against_gnss(sol, shifted, lever_arm_b=LEVER)["position_residuals"]
    assert p["n_used"] == shifted["t"].size - 1 and p["n_outside_solution"] == 1
    assert p["horizontal_max_m"] < 1e-6 and p["vertical_max_m"] < 1e-6


def test_a_constant_offset_of_the_fixes_is_the_residual_rms():
    sol, yaw_rate = circle_solution()
    gnss = gnss_from(sol, yaw_rate, offset_ned=(1.5, -2.0, 0.7))
    p = G.evaluate_against_gnss(sol, gnss, lever_arm_b=LEVER)["position_residuals"]
    for key in ("horizontal_rms_m", "horizontal_p95_m", "horizontal_max_m"):
        assert p[key] == pytest.approx(2.5, abs=1e-5)
    for key in ("vertical_rms_m", "vertical_p95_m", "vertical_max_m"):
        assert p[key] == pytest.approx(0.7, abs=1e-5)
    assert p["north_mean_m"] == pytest.approx(-1.5, abs=1e-5)   # solution minus fix
    assert p["east_mean_m"] == pytest.approx(2.0, abs=1e-5)
    assert p["down_mean_m"] == pytest.approx(-0.7, abs=1e-5)
    assert p["stated_horizontal_sigma_median_m"] == pytest.approx(np.sqrt(0.5))
    assert p["stated_vertical_sigma_median_m"] == pytest.approx(1.0)
    assert p["horizontal_rms_over_stated"] == pytest.approx(2.5 / np.sqrt(0.5), abs=1e-4)
    assert p["vertical_rms_over_stated"] == pytest.approx(0.7, abs=1e-4)


def test_bad_status_and_unaided_fixes_are_left_out():
    sol, yaw_rate = circle_solution()
    gnss = gnss_from(sol, yaw_rate, offset_ned=(3.0, 0.0, 0.0))
    gnss["status"][:5] = -1
    gnss["status"][5:7] = -3                           # no status at all: refused too
    gnss["status"][7:10] = -2                          # STATUS_UNKNOWN: the node uses it
    gnss["llh"][:7] += 1e-3                            # would be far off if used
    sol["gnss_on"][(sol["t"] > T0 + 30.5) & (sol["t"] < T0 + 40.5)] = 0
    p = G.evaluate_against_gnss(sol, gnss, lever_arm_b=LEVER)["position_residuals"]
    assert p["n_bad_status"] == 7 and p["n_not_aided"] == 10
    assert p["n_used"] == 81 - 17
    assert p["horizontal_max_m"] == pytest.approx(3.0, abs=1e-5)


# --------------------------------------------------------------------------------------
# outage drift
# --------------------------------------------------------------------------------------

def drifting_solution(start, duration, rate_ned):
    """A straight drive whose solution drifts by ``rate_ned * (t - start)`` in the window."""
    sol, _ = line_solution()
    gnss = gnss_from(sol, 0.0)
    inside = (sol["t"] >= start) & (sol["t"] < start + duration)
    drift = np.outer(sol["t"][inside] - start, rate_ned)
    moved = offset_llh(_llh(sol)[inside], drift)
    for j, c in enumerate(("lat", "lon", "h")):
        sol[c][inside] = moved[:, j]
    sol["gnss_on"][inside] = 0
    return sol, gnss


@pytest.mark.parametrize("as_schedule", [True, False])
def test_outage_drift_reads_a_known_linear_drift(as_schedule):
    start, duration = T0 + 40.0, 20.0
    sol, gnss = drifting_solution(start, duration, (0.3, 0.0, 0.4))
    schedule = (OutageSchedule.from_params([40.0], [duration], "first_imu") if as_schedule
                else ([start], [start + duration]))
    m = G.evaluate_against_gnss(sol, gnss, schedule, t_first=T0, lever_arm_b=LEVER)
    d = m["outage_drift"]
    assert d["drift_times_s"] == list(G.DRIFT_TIMES_S)
    row = d["outages"][0]
    assert row["n_fixes"] == 20 and row["start_abs"] == start
    h, d3 = row["horizontal_at_m"], row["d3_at_m"]
    assert h[:3] == pytest.approx([1.5, 3.0, 4.5], abs=1e-5)
    assert d3[:3] == pytest.approx([2.5, 5.0, 7.5], abs=1e-5)
    # 20 s is the outage's end: its last withheld fix (19 s); past its length, nothing
    assert h[3] == pytest.approx(0.3 * 19.0, abs=1e-5)
    assert d3[3] == pytest.approx(0.5 * 19.0, abs=1e-5)
    assert h[4:] == [None] * 3 and d3[4:] == [None] * 3
    assert d["mean_horizontal_m"][:3] == pytest.approx([1.5, 3.0, 4.5], abs=1e-5)
    assert d["max_3d_m"][:3] == pytest.approx([2.5, 5.0, 7.5], abs=1e-5)
    assert d["n_outages"] == [1, 1, 1, 1, 0, 0, 0]
    assert row["max_horizontal_m"] == pytest.approx(0.3 * 19.0, abs=1e-5)
    assert row["tau_s"] == pytest.approx(list(np.arange(20.0)))
    # the withheld fixes are out of the GNSS-on residuals, which stay at zero
    p = m["position_residuals"]
    assert p["n_withheld"] == 20 and p["n_used"] == gnss["t"].size - 20
    assert p["horizontal_max_m"] < 1e-6


def test_an_outage_the_data_ends_in_has_no_drift_after_its_last_fix(capsys):
    """The GNSS ends 7.5 s into a 20 s outage: the drift is read up to that last withheld
    fix, not carried to the times after it (their mean would count 7.5 s as 20 s), and the
    command's summary says where it stops."""
    from ins_gnss_fusion.cli.common import _print_drift
    start = T0 + 40.0
    sol, gnss = drifting_solution(start, 20.0, (0.3, 0.0, 0.0))
    keep = gnss["t"] < start + 7.6
    gnss = {k: v[keep] for k, v in gnss.items()}
    d = G.evaluate_against_gnss(sol, gnss, ([start], [start + 20.0]),
                                lever_arm_b=LEVER)["outage_drift"]
    row = d["outages"][0]
    assert row["n_fixes"] == row["n_withheld"] == 8 and row["last_tau_s"] == 7.0
    assert row["horizontal_at_m"][0] == pytest.approx(1.5, abs=1e-5)
    assert row["horizontal_at_m"][1:] == [None] * 6
    assert d["n_outages"] == [1, 0, 0, 0, 0, 0, 0]
    _print_drift(d)
    out, err = capsys.readouterr()
    assert "5 s 1.50 m;" in out and "10 s" not in out
    assert "last withheld fix is 7.0 s in" in err


def test_drift_between_fixes_is_interpolated_and_summarized_over_outages():
    sol, gnss = drifting_solution(T0 + 40.0, 20.0, (0.3, 0.0, 0.0))
    keep = np.abs(gnss["t"] - (T0 + 45.0)) > 1e-6        # no fix at 5 s: read between 4 and 6
    gnss = {k: v[keep] for k, v in gnss.items()}
    windows = ([T0 + 40.0, T0 + 70.0], [T0 + 60.0, T0 + 95.0])
    d = G.evaluate_against_gnss(sol, gnss, windows, lever_arm_b=LEVER)["outage_drift"]
    assert d["outages"][0]["horizontal_at_m"][0] == pytest.approx(1.5, abs=1e-5)
    assert d["outages"][1]["horizontal_at_m"][:3] == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    assert d["outages"][1]["horizontal_at_m"][3] == pytest.approx(0.0, abs=1e-6)  # 20 s < 25 s
    assert d["mean_horizontal_m"][1] == pytest.approx(1.5, abs=1e-5)
    assert d["max_horizontal_m"][1] == pytest.approx(3.0, abs=1e-5)
    # the 20 s outage's end (its last fix, 19 s) stands in its 20 s column; the 25 s one has
    # no 30 s column
    assert d["mean_horizontal_m"][3] == pytest.approx(0.5 * 0.3 * 19.0, abs=1e-5)
    assert d["n_outages"][:5] == [2, 2, 2, 2, 0]


def test_a_30_s_outage_of_4_hz_fixes_reaches_its_30_s_column():
    """Its last withheld fix is at 29.75 s: the table's 30 s reads it, not NaN."""
    sol, gnss = drifting_solution(T0 + 10.0, 30.0, (0.2, 0.0, 0.0))
    four_hz = {k: np.asarray(v) for k, v in gnss.items()}
    t = np.arange(four_hz["t"][0], four_hz["t"][-1] + 1e-9, 0.25)
    dense = {"t": t, "status": np.zeros(t.size, dtype=int)}
    for k in ("llh", "pos_cov_ned", "std_pos_ned"):
        if k in four_hz:
            src = four_hz[k].reshape(len(four_hz["t"]), -1)
            dense[k] = np.column_stack([np.interp(t, four_hz["t"], c) for c in src.T]
                                       ).reshape((t.size,) + four_hz[k].shape[1:])
    d = G.evaluate_against_gnss(sol, dense, ([T0 + 10.0], [T0 + 40.0]),
                                lever_arm_b=LEVER)["outage_drift"]
    row = d["outages"][0]
    assert row["last_tau_s"] == pytest.approx(29.75)
    at = dict(zip(d["drift_times_s"], row["horizontal_at_m"]))
    assert at[30.0] == pytest.approx(row["last_horizontal_m"], abs=1e-9)
    assert at[30.0] > at[20.0] > 0.0
    assert at[45.0] is None


def test_sigma_coverage_counts_outage_ends_inside_each_region():
    # chi-square(2) radii squared of 1, 2, 3 sigma: 2.30, 6.18, 11.83
    rows = [{"end_horizontal_nees": x} for x in (0.5, 2.0, 3.0, 7.0, 20.0, float("nan"))]
    c = G.sigma_coverage(rows)
    assert c["n"] == 5 and c["levels"] == [1, 2, 3]
    assert c["share"] == pytest.approx([0.4, 0.6, 0.8])
    assert c["expected"] == pytest.approx([0.6827, 0.9545, 0.9973], abs=1e-4)


# --------------------------------------------------------------------------------------
# partial GNSS, NIS, JSON, figures and the report
# --------------------------------------------------------------------------------------

def test_velocity_only_and_position_only_sources():
    sol, yaw_rate = circle_solution()
    full = gnss_from(sol, yaw_rate)
    vel_only = {k: full[k] for k in ("vel_t", "vel_n", "std_vel_ned")}
    m = G.evaluate_against_gnss(sol, vel_only, ([T0 + 10.0], [T0 + 20.0]), lever_arm_b=LEVER)
    assert m["position_residuals"] is None and m["outage_drift"] is None
    assert m["velocity_residuals"]["n_used"] == 81 - 10
    assert m["velocity_residuals"]["stated_horizontal_sigma_median_m_s"] == pytest.approx(
        np.hypot(0.1, 0.1))
    pos_only = {k: full[k] for k in ("t", "llh", "pos_cov_ned", "status")}   # no std: from cov
    m = G.evaluate_against_gnss(sol, pos_only, lever_arm_b=LEVER)
    assert m["velocity_residuals"] is None
    assert m["position_residuals"]["stated_vertical_sigma_median_m"] == pytest.approx(1.0)
    assert m["gnss"] == {"has_position": True, "has_velocity": False, "n_fixes": 81,
                         "n_velocities": 0}
    assert G.evaluate_against_gnss(sol, {})["position_residuals"] is None


def test_nis_summary_of_chi_square_samples():
    rng = np.random.default_rng(7)
    t = np.arange(4000.0)
    nis = {"gnss_pos": (t, rng.chisquare(3, t.size), 3),
           "gnss_vel": {"t": t, "values": rng.chisquare(2, t.size), "dof": 2}}
    s = G.nis_summary(nis)
    for kind, dof in (("gnss_pos", 3), ("gnss_vel", 2)):
        assert s[kind]["n"] == 4000 and s[kind]["dof"] == dof
        assert s[kind]["mean_over_dof"] == pytest.approx(1.0, abs=0.05)
        assert s[kind]["fraction_in_sample_band"] == pytest.approx(0.95, abs=0.015)
    assert G.nis_summary(None) == {}
    # with the outcomes: the shares refused and forced in, and the report's row says both
    vel = dict(nis["gnss_vel"], outcomes={"applied": 6, "forced": 3, "gated": 1})
    s = G.nis_summary({"gnss_vel": vel})["gnss_vel"]
    assert s["refused_share"] == pytest.approx(0.1) and s["forced_share"] == pytest.approx(0.3)
    row = [line for line in gnss_report._nis_section({"gnss_vel": s})
           if line.startswith("| gnss_vel |")]
    assert row and row[0].endswith("| 10.00 % | 30.00 % |"), row


@pytest.mark.slow
def test_figures_report_and_metrics_json(tmp_path):
    start = T0 + 40.0
    sol, gnss = drifting_solution(start, 20.0, (0.3, 0.0, 0.4))
    rng = np.random.default_rng(1)
    nis = {"gnss_pos": (gnss["t"], rng.chisquare(3, gnss["t"].size), 3)}
    m = G.evaluate_against_gnss(sol, gnss, ([start], [start + 20.0]), lever_arm_b=LEVER,
                                nis=nis)
    json.dumps(m, allow_nan=False)                          # strictly JSON-serializable
    figs = gnss_figures.gnss_figures(tmp_path / "out", sol, gnss, m, nis=nis)
    assert {p.name for p in figs} == set(gnss_figures.FIGURE_FILES.values())
    assert all(p.is_file() and p.stat().st_size > 1000 for p in figs)
    path = gnss_report.write_gnss_report(tmp_path / "out", m, figs,
                                         {"bag": "my_bag", "command": "x"})
    text = path.read_text(encoding="utf-8")
    assert "receiver's own solution" in text and "## Drift in the outages" in text
    assert "| RMS / stated sigma |" in text and "![" in text and "`my_bag`" in text
    assert "| **mean** |  |  |  | 1.50 | 3.00 | 4.50 | 5.70 | n/a |" in text
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text(encoding="utf-8"))
    assert doc["schema"] == G.SCHEMA and doc["meta"]["bag"] == "my_bag"
    assert doc["figures"]["gnss_outage_drift"] == "gnss_outage_drift.png"
    lines = gnss_report.gnss_report_section(m)
    assert lines[0].startswith("## ") and any(line.startswith("| gnss_pos | 3 |")
                                              for line in lines)


def test_figures_of_a_velocity_only_source(tmp_path):
    sol, yaw_rate = circle_solution(duration=30.0)
    full = gnss_from(sol, yaw_rate)
    gnss = {k: full[k] for k in ("vel_t", "vel_n", "std_vel_ned")}
    m = G.evaluate_against_gnss(sol, gnss, lever_arm_b=LEVER)
    figs = gnss_figures.gnss_figures(tmp_path, sol, gnss, m)
    assert sorted(p.name for p in figs) == ["gnss_biases.png", "gnss_sigmas.png",
                                            "gnss_velocity_residuals.png"]
    path = gnss_report.write_gnss_report(tmp_path, m, figs, None)
    assert "No GNSS positions in the data." in path.read_text(encoding="utf-8")
