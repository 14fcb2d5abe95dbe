"""The offline run's IMU path in blocks (ins_gnss_fusion.fusion_run) against sample by sample.

Blocks are integrated by the compiled kernel (core.kernels) and their snapshots made only if
a rewind restores them (core.sample_block). Whatever the input, the run in blocks must give
the solution, the counts and the outputs of the run that takes every sample on its own:
stamps late or early, a gap, bad samples, a mount, the scale factors and the stamps'
jitter, measurements a rewind applies; and the kernel run as the Python it is written in
(NUMBA_DISABLE_JIT) gives the compiled one's solution.
"""
import dataclasses
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from ins_gnss_fusion import config, fusion_run
from ins_gnss_fusion.core.input_order import MissingSamples
from ins_gnss_fusion.core.error_state_ekf import ErrorStateEkf
from ins_gnss_fusion.core.measurements import GnssPosition, GnssVelocity
from ins_gnss_fusion.core.sample_block import SampleBlock
from ins_gnss_fusion.fusion import FusionEngine
from ins_gnss_fusion.app.offline import drive as drive_engine

from synthetic_drive import VEL_STD, LEVER_ARM, make_drive
from test_vehicle_inputs import BASE, _gnss, _start

HERE = os.path.dirname(os.path.abspath(__file__))


@pytest.fixture(scope="module")
def drive():
    return make_drive(duration=40.0, rest=5.0, seed=5)


def _run(d, values, blocks, t=None, gyro=None, accel=None, ms=None, monkeypatch=None,
         start=True, estimator=None):
    """The drive through an engine, in blocks or (``blocks`` False) sample by sample.

    In blocks from the first sample on (the engine's first BLOCKS_AFTER samples go one by
    one otherwise: these drives are shorter). ``start``: the engine started at the first
    sample from the truth (else as its parameters say, every sample fed).
    """
    if not blocks:
        monkeypatch.setattr(fusion_run, "MIN_BLOCK", 10 ** 9)
    after, fusion_run.BLOCKS_AFTER = fusion_run.BLOCKS_AFTER, 0 if blocks else 10 ** 9
    choose = fusion_run._Gauge.choose
    if blocks:                  # (every run in blocks, whichever way costs less here)
        fusion_run._Gauge.choose = lambda gauge, n: True
    params = config.validate({**BASE, **values})
    eng = FusionEngine(params, output_rate=10.0, estimator=estimator)
    t = d.t if t is None else t
    gyro = d.gyro if gyro is None else gyro
    accel = d.accel if accel is None else accel
    if start:
        nav, P0 = _start(d, params)
        eng.start(float(t[0]), nav, P0)
        t, gyro, accel = t[1:], gyro[1:], accel[1:]
    try:
        res = drive_engine(eng, t, gyro, accel, _gnss(d) if ms is None else ms)
    finally:
        fusion_run.BLOCKS_AFTER = after
        fusion_run._Gauge.choose = choose
    if not blocks:
        monkeypatch.undo()
    return res, eng


def _both(d, values, monkeypatch, share=0.6, **kw):
    taken, restored = [0], [0]
    blocks, snapshot = fusion_run._blocks, SampleBlock.snapshot

    def counted_blocks(engine, T, G, A, samples, k, end, effects):
        stop = blocks(engine, T, G, A, samples, k, end, effects)
        taken[0] += stop - k
        return stop

    def counted_snapshot(block, i):
        restored[0] += i != block.start
        return snapshot(block, i)

    monkeypatch.setattr(fusion_run, "_blocks", counted_blocks)
    monkeypatch.setattr(SampleBlock, "snapshot", counted_snapshot)
    a, ea = _run(d, values, True, **kw)
    monkeypatch.undo()
    # most samples went in blocks; the counts of the snapshots a rewind made
    assert taken[0] > share * len(d.t)
    ea.restored = restored[0]
    b, eb = _run(d, values, False, monkeypatch=monkeypatch, **kw)
    return (a, ea), (b, eb)


def _assert_same(a, ea, b, eb):
    assert len(a.solution["t"]) == len(b.solution["t"]) > 100
    for c in a.solution:
        np.testing.assert_allclose(a.solution[c], b.solution[c], rtol=0, atol=1e-9, err_msg=c)
    np.testing.assert_allclose(a.cov_blocks, b.cov_blocks, rtol=1e-9, atol=1e-15)
    assert dataclasses.asdict(ea.stats) == dataclasses.asdict(eb.stats)
    assert ea.counts == eb.counts


@pytest.mark.parametrize("window", [0.0, 0.1])
def test_blocks_give_the_solution_counts_and_outputs_of_sample_by_sample(drive, monkeypatch,
                                                                         window):
    """Straight in, and through a sort window (a bag's run) that releases them later."""
    values = {"sort_window": window, "imu.gyro_scale": [0.01, 0.0, 0.0, 0.0, -0.02, 0.0, 0.0, 0.0, 0.005],
              "imu.accel_scale": [0.002, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.003],
              "imu.stamp_jitter": 0.001}
    (a, ea), (b, eb) = _both(drive, values, monkeypatch)
    _assert_same(a, ea, b, eb)
    assert ea.stats.imu_accepted == len(drive.t) - 1


@pytest.mark.parametrize("window", [0.0, 0.1])
def test_bad_samples_a_gap_and_a_mount_take_the_same_path(drive, monkeypatch, window):
    d = drive
    t, gyro, accel = d.t.copy(), d.gyro.copy(), d.accel.copy()
    gyro[1000] = np.nan                      # non-finite
    gyro[1500], accel[1500] = 0.0, 0.0       # all zero
    accel[2000, 2] = 1e4                     # implausible
    gyro[2500:2504] = gyro[2499]             # repeated
    accel[2500:2504] = accel[2499]
    t[3000] = t[2990]                        # a stamp back in time
    keep = np.ones(len(t), dtype=bool)
    keep[4000:4030] = False                  # a 0.15 s gap
    values = {"sort_window": window, "imu.mount_rpy": [0.0, 0.0, 0.01], "imu.gyro_range": 30.0,
              "imu.accel_range": 150.0}
    (a, ea), (b, eb) = _both(d, values, monkeypatch, t=t[keep], gyro=gyro[keep],
                             accel=accel[keep])
    _assert_same(a, ea, b, eb)
    st = ea.stats
    assert st.imu_gaps == 1 and sum(st.imu_rejected.values()) >= 3
    assert ea.counts.get("imu repeated samples", 0) >= 4


@pytest.mark.parametrize("window", [0.0, 0.1])
def test_a_velocity_stamped_earlier_rewinds_into_blocks_as_into_samples(drive, monkeypatch,
                                                                         window):
    """Velocities stamped 0.12 s before the fixes they come with arrive late: each rewinds
    into the samples a block took, restoring a snapshot the block made when asked."""
    ms = [m if not isinstance(m, GnssVelocity) else
          GnssVelocity(m.t - 0.12, m.vel_n, np.diag(VEL_STD ** 2), LEVER_ARM)
          for m in _gnss(drive)]
    ms.sort(key=lambda m: (m.t, m.order))
    late = [m for m in ms if isinstance(m, GnssVelocity)]
    (a, ea), (b, eb) = _both(drive, {"sort_window": window}, monkeypatch, ms=ms)
    _assert_same(a, ea, b, eb)
    # the offline feed gives each velocity before its own sample: none is late there, so
    # make them late: give each one after the fix it came with
    shifted = sorted(ms, key=lambda m: (m.t + (0.12 if isinstance(m, GnssVelocity) else 0.0),
                                        m.order))
    (a, ea), (b, eb) = _both(drive, {"sort_window": window}, monkeypatch, ms=shifted)
    _assert_same(a, ea, b, eb)
    assert ea.stats.rewound.get("gnss_vel", 0) >= 0.9 * len(late)
    assert ea.restored >= 0.9 * len(late)          # rewinds into a block's samples


@pytest.mark.parametrize("window", [0.0, 0.1])
def test_with_the_aids_a_car_at_rest_then_off_is_the_same(monkeypatch, window):
    """ZUPT and ZARU at rest, the take-back as it moves off, the NHC while it drives: the
    samples at rest go one by one, the others in blocks up to each aid epoch and each of
    the standstill detector's decisions."""
    d = make_drive(duration=40.0, rest=8.0, seed=6, ramp=3.0)
    values = {"sort_window": window, "aids.zupt": True, "aids.zaru": True, "aids.nhc": True}
    (a, ea), (b, eb) = _both(d, values, monkeypatch, share=0.5)
    _assert_same(a, ea, b, eb)
    assert ea.aids.counts == eb.aids.counts
    assert ea.aids.counts["standstills"] >= 1
    assert ea.counts.get("aids taken back as the vehicle moved off", 0) >= 1
    applied = ea.stats.applied
    assert applied.get("zupt", 0) > 10 and applied.get("nhc", 0) > 50


@pytest.mark.parametrize("aids", [False, True])
def test_with_the_clock_states_through_a_window_as_a_bag_runs(drive, monkeypatch, aids):
    """A bag's run: the clock states on, the IMU stamps shifted, a sort window that
    releases each fix by the filter's clock offset at that moment (the blocks give it the
    offset the filter would have), the aids' updates moving the clock states."""
    values = {"sort_window": 0.5, "filter.clock_states": True, "imu.time_offset": 0.02,
              "aids.zupt": aids, "aids.zaru": aids, "aids.nhc": aids}
    (a, ea), (b, eb) = _both(drive, values, monkeypatch, share=0.5)
    _assert_same(a, ea, b, eb)
    assert abs(ea.filter.estimator.time_offset) > 1e-4     # the clock states moved


@pytest.mark.parametrize("values", [{}, {
    "filter.clock_states": True, "wheel.enabled": True, "gnss.pos_rw": [0.01, 0.02, 0.03],
    "imu.gyro_scale": [0.01, 0.0, 0.0, 0.0, -0.02, 0.0, 0.0, 0.0, 0.005],
    "imu.accel_scale": [0.002, 0.001, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.003]}])
def test_the_compiled_covariance_step_is_the_numpy_one(drive, monkeypatch, values):
    """The kernel's F, G, discretization and sub-steps against the model's numpy ones at a
    filter's state: one step and a gap's three sub-steps, with the optional states, the
    scale factors, the receiver's random walk and the stamps' jitter noise."""
    from ins_gnss_fusion.core import kernels
    _, eng = _run(drive, values, blocks=False, monkeypatch=monkeypatch)
    filt = eng.filter.estimator
    model = filt.model
    assert model.size == (24 if values else 21) and not model.compiled
    x, P = filt.nominal.x, filt.covariance
    jitter = np.array([1e-7, 2e-7, 3e-7, 1e-4, 2e-4, 3e-4]) if values else None
    for T in (0.05, 0.25):
        model._kernel = None
        a = model.propagate(x, (0.01, -0.02, 0.3), (0.4, -0.3, -9.6), T, jitter, P)
        model.use_kernels(kernels)
        b = model.propagate(x, (0.01, -0.02, 0.3), (0.4, -0.3, -9.6), T, jitter, P)
        assert a[3] == b[3] == (1 if T < 0.1 else 3)
        for u, v in zip(a[:3], b[:3]):
            assert u.shape == v.shape == (model.size, model.size)
            np.testing.assert_allclose(v, u, rtol=1e-12, atol=1e-15 * np.abs(u).max())
        assert not np.allclose(a[0], P)          # (it moved)


def test_runs_of_a_sample_or_two_step_the_covariance_compiled(drive, monkeypatch):
    """A velocity every second sample (a wheel's or the aids' rate against the IMU's) leaves
    runs under MIN_BLOCK, which go one by one: their covariance steps are the compiled ones
    all the same (once the kernels are loaded), with the numpy steps' solution."""
    d = drive
    fixes = set(d.gnss_idx.tolist())
    dense = [GnssVelocity(float(d.t[k]), d.truth.vel_n[k], np.diag(VEL_STD ** 2), LEVER_ARM)
             for k in range(1, len(d.t), 2) if k not in fixes]
    ms = sorted(_gnss(d) + dense, key=lambda m: (m.t, m.order))
    compile_covariance, calls = fusion_run.compile_covariance, [0]

    def counted(filt):
        calls[0] += 1
        compile_covariance(filt)

    monkeypatch.setattr(fusion_run, "compile_covariance", counted)
    (a, ea) = _run(d, {}, True, ms=ms)
    monkeypatch.undo()
    assert calls[0] > 0.4 * len(d.t) and ea.filter.estimator.model.compiled
    (b, eb) = _run(d, {}, False, ms=ms, monkeypatch=monkeypatch)
    assert not eb.filter.estimator.model.compiled
    assert eb.stats.applied["gnss_vel"] > 0.45 * len(d.t)
    _assert_same(a, ea, b, eb)


def test_a_filter_restarted_inside_a_windows_run_steps_compiled(drive, monkeypatch):
    """The stamps jump back (the record fed twice, in one run through the sort window) and
    the filter restarts: the new filter's covariance steps are the compiled ones before the
    run ends, not only from the next run on."""
    from ins_gnss_fusion.core.error_state import FilterModel
    d = drive
    tr = d.truth
    values = {"initial_state.mode": "parameters", "sort_window": 0.05, "imu.time_drift": 1e-3,
              "initial_state.lat": float(np.degrees(tr.llh[0][0])),
              "initial_state.lon": float(np.degrees(tr.llh[0][1])),
              "initial_state.h": float(tr.llh[0][2]),
              "initial_state.vel_ned": tr.vel_n[0].tolist(),
              "initial_state.rpy": tr.euler[0].tolist()}
    twice = [np.concatenate([x, x]) for x in (d.t, d.gyro, d.accel)]
    steps, propagate = [], FilterModel.propagate

    def recorded(model, *args):
        steps.append((id(model), model.compiled))
        return propagate(model, *args)

    monkeypatch.setattr(FilterModel, "propagate", recorded)
    monkeypatch.setattr(fusion_run, "BLOCKS_AFTER", 0)
    monkeypatch.setattr(fusion_run._Gauge, "choose", lambda gauge, n: True)
    eng = FusionEngine(config.validate({**BASE, **values}), output_rate=10.0)
    # (the first fix ends the run the filter starts in: the rest is one run, in the window)
    drive_engine(eng, *twice, _gnss(d)[:2])
    assert eng.counts.get("source restarts") == 1
    last = id(eng.filter.estimator.model)
    mine = [c for m, c in steps if m == last]
    assert len(mine) > 100 and sum(mine) > 0.9 * len(mine), (len(mine), sum(mine))


def test_the_kernels_as_python_give_the_compiled_solution(drive, tmp_path):
    """NUMBA_DISABLE_JIT=1: every kernel runs as written; the same solution to 1e-9 m."""
    script = tmp_path / "run.py"
    script.write_text(
        "import json, sys\n"
        f"sys.path.insert(0, {HERE!r})\n"
        "import numpy as np\n"
        "from synthetic_drive import make_drive\n"
        "from test_fusion_run import _run\n"
        "from ins_gnss_fusion.core import kernels\n"
        "d = make_drive(duration=15.0, rest=5.0, seed=5)\n"
        "res, _ = _run(d, {'imu.stamp_jitter': 0.001}, True)\n"
        "print(json.dumps({'python': not hasattr(kernels.predict_samples, 'py_func'),\n"
        "                  'sol': {c: v.tolist() for c, v in res.solution.items()}}))\n")
    out = {}
    for flag in ("0", "1"):
        env = dict(os.environ, NUMBA_DISABLE_JIT=flag)
        run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                             env=env, timeout=300, check=True)
        out[flag] = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["1"]["python"] and not out["0"]["python"]
    a, b = out["0"]["sol"], out["1"]["sol"]
    assert len(a["t"]) == len(b["t"]) > 100
    for c in ("lat", "lon"):
        assert np.max(np.abs(np.subtract(a[c], b[c]))) * 6.4e6 < 1e-9, c
    assert np.max(np.abs(np.subtract(a["h"], b["h"]))) < 1e-9


@pytest.mark.parametrize("window", [0.0, 0.1])
def test_a_sample_implausible_only_in_the_vehicles_axes_is_refused_as_one_by_one(
        drive, monkeypatch, window):
    """Each raw axis under MAX_RATE (50 rad/s), 56.6 rad/s on one after a 45 deg mount."""
    gyro = drive.gyro.copy()
    gyro[2013] = [40.0, 40.0, 0.0]
    values = {"imu.mount_rpy": [0.0, 0.0, math.pi / 4], "sort_window": window}
    (a, ea), (b, eb) = _both(drive, values, monkeypatch, gyro=gyro)
    _assert_same(a, ea, b, eb)
    assert ea.stats.imu_rejected == {"implausible value": 1}


def test_a_restart_in_a_run_takes_the_clock_drift_from_its_next_stamp(drive, monkeypatch):
    """The record played twice in one run (a bag's loop), ``imu.time_drift`` on: the
    restart re-anchors the drift at the first stamp after it, for the blocks too."""
    tr = drive.truth
    values = {"initial_state.mode": "parameters",
              "initial_state.lat": float(np.degrees(tr.llh[0][0])),
              "initial_state.lon": float(np.degrees(tr.llh[0][1])),
              "initial_state.h": float(tr.llh[0][2]),
              "initial_state.vel_ned": tr.vel_n[0].tolist(),
              "initial_state.rpy": tr.euler[0].tolist(), "imu.time_drift": 1e-3}
    twice = [np.concatenate([x, x]) for x in (drive.t, drive.gyro, drive.accel)]
    # one fix after the 10th sample: everything after it is one run
    ms = [GnssPosition(float(drive.t[10]) + 1e-4, np.array([1.0, 1.0, 0.0]), np.eye(3) * 1e6,
                       np.zeros(3))]
    (a, ea), (b, eb) = _both(drive, values, monkeypatch, t=twice[0], gyro=twice[1],
                             accel=twice[2], ms=ms, start=False)
    _assert_same(a, ea, b, eb)
    assert ea.counts.get("source restarts", 0) >= 1


def test_an_estimator_with_its_own_predict_goes_one_by_one(drive, monkeypatch):
    """A subclass's predict (here: only the clock moves) is not replaced by the kernel."""
    class ClockOnly(ErrorStateEkf):
        def predict(self, t_to, gyro, accel):
            self.t = t_to
            self._rate = tuple(gyro)

    a, ea = _run(drive, {}, True, estimator=ClockOnly)
    b, eb = _run(drive, {}, False, monkeypatch=monkeypatch, estimator=ClockOnly)
    _assert_same(a, ea, b, eb)


def test_missing_samples_push_steps_is_push_of_each():
    """The blocks count lost samples by push_steps: the state and the reports of push."""
    rng = np.random.default_rng(3)
    dts = np.full(3000, 0.005) + rng.uniform(-0.001, 0.001, 3000)
    dts[500] = 0.02                        # three lost
    dts[900:930] = 0.01                    # a lower rate
    dts[1500] = 0.0061                     # a late sample, its successor early
    dts[1501] = 0.0039
    dts = dts.tolist()
    one, many = [], []
    a, b = MissingSamples(one.append), MissingSamples(many.append)
    for dt in dts:
        a.push(dt)
    for i in range(0, len(dts), 7):
        b.push_steps(dts[i:i + 7])
    assert one == many and sum(one) >= 3
    assert (a.interval, a._dev, a._steps, a._run) == (b.interval, b._dev, b._steps, b._run)


def test_a_short_record_never_loads_the_compiled_kernels(tmp_path):
    """Under BLOCKS_AFTER samples the run goes one by one, without numba (0.7 s to load);
    the gate's chi-square thresholds do not load ``scipy.stats`` (0.7 s: a live node took
    it at its first fix, with the IMU queueing behind it)."""
    script = tmp_path / "short.py"
    script.write_text(
        "import sys\n"
        f"sys.path.insert(0, {HERE!r})\n"
        "from synthetic_drive import make_drive\n"
        "from ins_gnss_fusion import config, fusion_run\n"
        "from ins_gnss_fusion.fusion import FusionEngine\n"
        "from ins_gnss_fusion.app.offline import drive\n"
        "from test_vehicle_inputs import BASE, _gnss, _start\n"
        "d = make_drive(duration=20.0, rest=5.0, seed=5)\n"
        "params = config.validate(BASE)\n"
        "eng = FusionEngine(params, output_rate=10.0)\n"
        "eng.start(float(d.t[0]), *_start(d, params))\n"
        "gnss = _gnss(d)\n"
        "# (the drive's simulation loaded scipy.signal, with scipy.stats: forgotten)\n"
        "for name in [m for m in sys.modules if m.startswith('scipy.stats')]:\n"
        "    del sys.modules[name]\n"
        "res = drive(eng, d.t[1:], d.gyro[1:], d.accel[1:], gnss)\n"
        "assert len(d.t) < fusion_run.BLOCKS_AFTER and len(res.solution['t']) > 100\n"
        "assert eng.filter.stats.applied['gnss_pos'] > 10\n"
        "print('numba' in sys.modules, 'scipy.stats' in sys.modules)\n")
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=300, check=True)
    assert run.stdout.strip().splitlines()[-1] == "False False"


def test_the_gauge_takes_the_cheaper_way_and_measures_the_other_again(monkeypatch):
    monkeypatch.setattr(fusion_run, "_TAKEN", [0])      # a process that has taken none
    g = fusion_run._Gauge()
    assert g.choose(fusion_run.BLOCKS_AFTER) is None     # its first samples one by one
    assert fusion_run._Gauge().choose(1) is not None     # any engine's, after them
    g.timed(False, 40e-6 * 40, 40)
    assert g.choose(40)                                  # then blocks, to measure them
    g.timed(True, 0.7, 40)                               # (loading the kernels: not counted)
    assert g.choose(40)
    g.timed(True, 20e-6 * 40, 40)
    ways = [g.choose(40) for _ in range(2 * fusion_run.PROBE_EVERY)]
    assert ways.count(True) == 2 * fusion_run.PROBE_EVERY - 2     # blocks, two probes
    for _ in range(40):                                  # blocks grow dearer than samples
        g.timed(True, 60e-6 * 40, 40)
    assert not g.choose(40)
