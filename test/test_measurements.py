"""Measurements as objects: a kind added by the test suite alone (one class, one
registration line) goes through the filter's time ordering, stacking, gating by its own
degrees of freedom and per-kind statistics with no change to the core."""
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.core.attitude import quat_from_euler
from ins_gnss_fusion.core.estimator import NavState, initial_covariance
from ins_gnss_fusion.core.measurements import KINDS, GnssPosition, Measurement, register
from ins_gnss_fusion.core.state import N_STATES, POS
from ins_gnss_fusion.fusion import new_filter


@dataclass(frozen=True)
class Height(Measurement):
    """A barometric height (m, ellipsoidal) with variance ``var`` (m^2): one degree of freedom."""

    kind: ClassVar[str] = "test_height"
    dof: ClassVar[int] = 1
    t: float
    h: float
    var: float

    def validate(self):
        return "" if math.isfinite(self.h) and self.var > 0 else "bad height"

    def matrices(self, lin):
        H = np.zeros((1, N_STATES))
        H[0, POS.start + 2] = -1.0          # dr is north, east, DOWN: h = -down
        return np.array([self.h - lin.llh[2]]), H, np.array([[self.var]])


@pytest.fixture
def height_kind():
    register(Height)                         # the one registration line
    yield Height
    del KINDS[Height.kind]


LLH = np.array([0.7877, 0.1334, 250.0])


def _still_filter(gate=0.0, kind="ekf"):
    params = config.validate({"filter.gate_probability": gate, "filter.history": 5.0,
                              "filter.type": kind})
    euler = np.array([0.0, 0.0, 0.3])
    nav = NavState(quat_from_euler(euler), LLH.copy(), np.zeros(3), np.zeros(3), np.zeros(3))
    P0 = initial_covariance(euler, [0.01, 0.01, 0.05], [10, 10, 10], [0.1] * 3, params.imu)
    still = ((0.0, 0.0, 0.0), (0.0, 0.0, -float(earth.gravity(LLH[0], LLH[2]))))
    return new_filter(params, 0.0, nav, P0), still


def _run(filt, still, pushes, n=400):
    """IMU at rest for n samples; ``pushes[k]`` are pushed before sample k."""
    results = []
    for k in range(1, n + 1):
        for m in pushes.get(k, []):
            results.append(filt.push(m))
        filt.push_imu(k * 0.005, *still)
    return results


def test_a_new_kind_is_applied_stacked_and_counted_by_its_own_name(height_kind):
    filt, still = _still_filter()
    # a height 4 m above, and a GNSS fix at the same stamp: both kinds accepted at one stamp
    pos = GnssPosition(1.0, LLH, np.eye(3) * 100.0)
    hgt = height_kind(1.0, LLH[2] + 4.0, 0.01)
    results = _run(filt, still, {100: [pos, hgt], 150: [height_kind(1.0, LLH[2], 0.01)]})
    assert [r.status for r in results[:2]] == ["pending", "pending"]
    assert results[2].status == "rejected" and results[2].reason == "duplicate stamp"
    assert filt.stats.applied == {"gnss_pos": 1, "test_height": 1}
    assert filt.stats.rejected == {"test_height": {"duplicate stamp": 1}}
    # 10 m sigma prior, 0.1 m measurement: the height moved (almost) all the way
    assert filt.nav.llh[2] - LLH[2] == pytest.approx(4.0, abs=0.05)
    assert math.isfinite(filt.stats.last_nis["test_height"])


def test_a_new_kind_updates_the_sigma_point_filter_as_the_ekf(height_kind):
    # the UKF evaluates the kind at its sigma points through Measurement.innovations, which
    # the test kind does not define (the base class asks its matrices at each point); the
    # kind is linear in the state, so the update is the EKF's
    llh = {}
    for kind in ("ekf", "ukf"):
        filt, still = _still_filter(kind=kind)
        results = _run(filt, still, {100: [height_kind(1.0, LLH[2] + 4.0, 0.01)]})
        assert [r.status for r in results] == ["pending"]
        assert filt.stats.applied == {"test_height": 1}
        llh[kind] = filt.nav.llh
    assert llh["ukf"][2] - LLH[2] == pytest.approx(4.0, abs=0.05)
    np.testing.assert_allclose(llh["ukf"], llh["ekf"], rtol=0, atol=1e-6)


def test_the_same_epoch_in_any_order_gives_one_answer(height_kind):
    states = []
    for order in ("in time", "late"):
        filt, still = _still_filter()
        pos = GnssPosition(1.0, earth.ned_to_llh([3.0, 0.0, 0.0], LLH), np.eye(3))
        hgt = height_kind(1.0, LLH[2] + 2.0, 0.25)
        pushes = {100: [pos, hgt]} if order == "in time" else {250: [hgt], 280: [pos]}
        _run(filt, still, pushes)
        states.append(np.concatenate([filt.nav.llh, filt.nav.vel_n]))
        if order == "late":
            assert filt.stats.late == {"test_height": 1, "gnss_pos": 1}
    np.testing.assert_allclose(states[1], states[0], rtol=0, atol=1e-12)


def test_the_gate_uses_the_kinds_own_degrees_of_freedom(height_kind):
    from scipy.stats import chi2
    filt, still = _still_filter(gate=0.99)
    sigma = math.sqrt(filt.P[POS.start + 2, POS.start + 2] + 0.01)
    # an innovation between the 1-dof and the 3-dof quantile: only a 1-dof gate refuses it
    z = math.sqrt(0.5 * (chi2.ppf(0.99, 1) + chi2.ppf(0.99, 3))) * sigma
    r = filt.push(height_kind(0.0, LLH[2] + z, 0.01))
    assert r.status == "gated" and r.nis == pytest.approx(z * z / sigma ** 2, rel=1e-9)
    assert chi2.ppf(0.99, 1) < r.nis < chi2.ppf(0.99, 3)
    assert filt.stats.rejected == {"test_height": {"innovation gate": 1}}


def test_an_invalid_measurement_is_refused_by_its_own_validation(height_kind):
    filt, _ = _still_filter()
    r = filt.push(height_kind(0.0, math.nan, 0.01))
    assert r.status == "rejected" and r.reason == "bad height"


def test_the_covariance_check_refuses_what_a_cholesky_factorization_refuses():
    # covariance_problem calls LAPACK's Cholesky factorization itself (every measurement is
    # validated); it decides as np.linalg.cholesky of the symmetric part does
    from ins_gnss_fusion.core.measurements import covariance_problem
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    cases = [np.eye(3), np.diag([1e-12, 1.0, 4.0]), A @ A.T, A @ A.T + np.eye(3),
             np.zeros((3, 3)), -np.eye(3), np.diag([1.0, -1e-12, 1.0]),
             np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]),     # rank one
             np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),   # indefinite
             np.array([[1.0, 5.0, 0.0], [-5.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),  # skew part only
             np.array([[2.0]]), np.array([[0.0]])]
    cases += [rng.normal(size=(3, 3)) for _ in range(50)]
    for c in cases:
        try:
            np.linalg.cholesky(0.5 * (c + c.T))
            want = ""
        except np.linalg.LinAlgError:
            want = "position covariance not positive definite"
        assert covariance_problem(c, c.shape[0], "position") == want, c
    for bad in (None, np.eye(2), np.full((3, 3), np.nan), [[1.0, 0, 0], [0, np.inf, 0], [0, 0, 1]]):
        assert covariance_problem(bad, 3, "velocity") == "velocity covariance not positive definite"
