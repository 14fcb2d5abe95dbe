"""``ins-gnss-fusion batch`` on a local Dask cluster of two workers: four 35 s bags cut from
the Turin sample bag and 60 s of the walk (imported as the README says), times two parameter
sets, plus a truncated bag. The summary holds the numbers of the offline run of each pair
done by hand (the replay's offline solution, scored like replay); the truncated bag's pairs
fail with their error and every other pair is still there; a rerun skips the done pairs and
``--force`` runs them again. No DDS: the batch has no ROS graph."""
import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ins_gnss_fusion import cli, config
from ins_gnss_fusion.app import bag_run, batch, batch_summary
from ins_gnss_fusion.analysis.gnss_metrics import evaluate_against_gnss
from ins_gnss_fusion.analysis.solution_io import read_solution
from ins_gnss_fusion.analysis.truth_scores import truth_scores
from ins_gnss_fusion.data.bag_read import read_bag_arrays, static_mount
from ins_gnss_fusion.data.outages import load_outages
from short_bags import cut_bag

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "bags" / "turin_sample"
WALK = ROOT / "bags" / "walk_0827"
#: (name, from, to): seconds of the sample bag's 90 s
TURIN_CUTS = (("turin_00", 0.0, 35.0), ("turin_18", 18.0, 53.0), ("turin_36", 36.0, 71.0),
              ("turin_54", 54.0, 89.0))
WALK_S = 60.0
PARAMS = {"A": "init:\n  heading_speed: 0.8\n",
          "B": "init:\n  heading_speed: 0.8\ngnss:\n  pos_std_min: [2.0, 2.0, 4.0]\n"}
OUTAGES = "time_reference: first_imu\noutages:\n  - {start: 20.0, duration: 10.0}\n"
#: what solution.csv's number formats keep (analysis/solution_io.py): column -> atol
CSV_TOLERANCE = {"t": 1e-10, "lat": 1e-15, "lon": 1e-15, "h": 1e-9, "vn": 1e-9, "vd": 1e-9,
                 "yaw": 1e-15, "lat_std": 1e-15, "bgz": 1e-17}
PAIR_FILES = ("solution.csv", "solution.meta.json", "report.md", "metrics.json", "done.json")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("batch")
    bags = d / "bags"
    bags.mkdir()
    for name, t_from, t_to in TURIN_CUTS:
        cut_bag(SAMPLE, bags / name, t_from, t_to)
    walk = d / "walk_full"
    assert cli.main(["convert", "--pos", str(WALK / "gnss_1730_sf.pos"),
                     "--imu-csv", str(WALK / "imu_1730_sf.csv"),
                     "--imu-columns", str(ROOT / "config" / "walk_0827_imu_columns.yaml"),
                     "--out", str(walk)]) == 0
    cut_bag(walk, bags / "walk", 0.0, WALK_S)
    # a bag whose file was cut short (a copy interrupted): it cannot be read
    shutil.copytree(bags / "turin_00", bags / "truncated")
    mcap = next((bags / "truncated").glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:mcap.stat().st_size // 2])
    params = []
    for name, text in PARAMS.items():
        (d / f"{name}.yaml").write_text(text)
        params.append(str(d / f"{name}.yaml"))
    (d / "outages.yaml").write_text(OUTAGES)
    return {"dir": d, "bags": bags, "params": params, "outages": str(d / "outages.yaml")}


@pytest.fixture(scope="module")
def cluster():
    with batch.local_cluster(2) as c:
        yield c


def _rows(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return {r["pair"]: r for r in csv.DictReader(fh)}


def _argv(inputs, out, *extra, bags=None):
    return ["batch", *(bags or [str(inputs["bags"])]), "--params", *inputs["params"],
            "--outages", inputs["outages"], "--out", str(out), *extra]


@pytest.fixture(scope="module")
def first_run(inputs, cluster):
    out = inputs["dir"] / "out"
    code = cli.main(_argv(inputs, out, "--scheduler", cluster.scheduler_address))
    return code, out, _rows(out / "summary.csv")



def test_bags_of_one_folder_name_are_named_by_their_parents_in_any_order():
    """Each drive converted into its own ``bag``: the pairs' folders are named by the parents
    that tell the bags apart (found by review: ``bag`` and ``bag-2`` by the order given, so a
    second batch with the bags in another order put each bag's results in the other's
    folder)."""
    from pathlib import Path
    from ins_gnss_fusion.app.batch import _bag_names
    bags = [Path("/d/walk/bag"), Path("/d/half/bag"), Path("/e/car_1730")]
    assert _bag_names(bags) == ["walk_bag", "half_bag", "car_1730"]
    assert _bag_names(bags[::-1]) == ["car_1730", "half_bag", "walk_bag"]
    assert _bag_names([Path("/a/x/bag"), Path("/b/x/bag")]) == ["a_x_bag", "b_x_bag"]

def test_the_local_cluster_is_two_single_thread_workers_on_loopback(cluster):
    from dask.distributed import Client
    assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
    with Client(cluster) as client:
        workers = client.scheduler_info()["workers"]
    assert len(workers) == 2
    assert all(a.startswith("tcp://127.0.0.1:") and w["nthreads"] == 1
               for a, w in workers.items())


def test_every_pair_is_reported_and_the_truncated_bag_fails_alone(first_run):
    code, out, rows = first_run
    assert code == 1                        # a pair failed
    names = [n for n, _, _ in TURIN_CUTS] + ["walk", "truncated"]
    assert set(rows) == {f"{b}__{p}" for b in names for p in PARAMS}
    for pair, r in rows.items():
        if pair.startswith("truncated__"):
            assert r["status"] == "error" and "BagError" in r["error"]
            assert "cannot open the bag" in r["error"]
            assert (out / pair / "error.txt").is_file()
            assert not (out / pair / "done.json").exists()
        else:
            assert r["status"] == "ok" and r["error"] == ""
            assert all((out / pair / f).is_file() for f in PAIR_FILES)
    md = (out / "summary.md").read_text()
    assert "## Failed pairs" in md and "`truncated__A`: BagError" in md
    assert md.count("| ok |") == 10
    assert (out / "summary.png").stat().st_size > 10_000


def _by_hand(bag, arrays, params_file, schedule):
    """The replay's offline solution of the pair (GNSS off inside the outages, as in run)
    and the node's parameters."""
    tf = static_mount(bag)
    values = bag_run.replay_values(arrays, params_file, "truth" if arrays["truth"] else "auto",
                                   10.0, None if tf is None else tf[0])
    t_first = float(arrays["imu"]["t"][0])
    sol = bag_run.rebuild(arrays, values, schedule, t_first, 10.0).solution
    return sol, values, t_first


def _close(summary_value, expected):
    if expected is None or not np.isfinite(expected):
        return summary_value == ""
    return float(summary_value) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_the_summary_is_the_offline_run_of_each_pair_by_hand(first_run, inputs):
    _, out, rows = first_run
    schedule = load_outages(inputs["outages"])
    bags = {}
    for pair, r in rows.items():
        if r["status"] != "ok":
            continue
        bag = inputs["bags"] / r["bag"]
        assert Path(r["bag_path"]) == bag.resolve()      # (the summary says which bag)
        if bag not in bags:                 # (read once for both parameter sets)
            bags[bag] = read_bag_arrays(bag)
        arrays = bags[bag]
        params_file = next(p for p in inputs["params"] if Path(p).stem == r["params"])
        sol, values, t_first = _by_hand(bag, arrays, params_file, schedule)
        written = read_solution(out / pair / "solution.csv")
        assert np.array_equal(written["gnss_on"], sol["gnss_on"])
        for c, atol in CSV_TOLERANCE.items():
            np.testing.assert_allclose(written[c], sol[c], rtol=1e-11, atol=atol, err_msg=pair)
        lever = config.validate(values).gnss.lever_arm_b
        m = evaluate_against_gnss(sol, arrays["gnss"], schedule, t_first, lever)
        res = m["position_residuals"]
        assert _close(r["gnss_h_rms_m"], res["horizontal_rms_m"]), pair
        assert _close(r["gnss_v_rms_m"], res["vertical_rms_m"]), pair
        ends = [o["last_horizontal_m"] for o in m["outage_drift"]["outages"]]
        assert _close(r["gnss_drift_end_m"], float(np.mean(ends))), pair
        if not arrays["truth"]:
            assert r["truth_h_rms_m"] == "" and r["exyz_a10s_m"] == "" and r["bag"] == "walk"
            continue
        truth = truth_scores(sol, arrays["truth"], schedule, t_first)
        assert _close(r["truth_h_rms_m"], truth["gnss_on"]["horizontal_rms_m"]), pair
        assert _close(r["truth_v_rms_m"], truth["gnss_on"]["vertical_rms_m"]), pair
        for t_off, a in zip(truth["outages"]["t_offs"], truth["outages"]["a"]["E_XYZ"]):
            assert _close(r[f"exyz_a{t_off:g}s_m"], a), (pair, t_off)


def test_the_nis_covers_every_gnss_update_the_filter_computed(first_run):
    _, out, rows = first_run
    for pair, r in rows.items():
        if r["status"] != "ok":
            continue
        m = json.loads((out / pair / "metrics.json").read_text())
        stats = m["meta"]["stats"]
        for short, kind in batch.NIS_KINDS:
            gated = sum(n for reason, n in stats["rejected"].get(kind, {}).items()
                        if reason.startswith("innovation gate"))
            nis = m["nis"][kind]
            # every update applied (forced ones among them) or refused by the gate
            assert nis["n"] == stats["applied"][kind] + gated > 50, (pair, kind)
            assert float(r[f"nis_{short}_mean_dof"]) == pytest.approx(nis["mean_over_dof"])
        assert int(r["gnss_gated"]) == sum(
            n for k, reasons in stats["rejected"].items() if k.startswith("gnss")
            for reason, n in reasons.items() if reason.startswith("innovation gate"))
    # a looser GNSS floor (B) gives smaller position innovations on the Turin bags
    for name, _, _ in TURIN_CUTS:
        assert float(rows[f"{name}__B"]["nis_pos_mean_dof"]) < \
            float(rows[f"{name}__A"]["nis_pos_mean_dof"])


def test_a_rerun_skips_the_pairs_already_done(first_run, inputs, capsys):
    _, out, rows = first_run
    bags = [str(inputs["bags"] / n) for n, _, _ in TURIN_CUTS] + [str(inputs["bags"] / "walk")]
    stamps = {p: (out / p / "done.json").stat().st_mtime_ns for p in rows
              if rows[p]["status"] == "ok"}
    capsys.readouterr()
    assert cli.main(_argv(inputs, out, bags=bags)) == 0        # no cluster needed
    assert "10 pairs (5 bags x 2 parameter sets), 0 to run, 10 done before" in \
        capsys.readouterr().err
    again = _rows(out / "summary.csv")
    assert set(again) == set(stamps)
    for p, stamp in stamps.items():
        assert (out / p / "done.json").stat().st_mtime_ns == stamp
        assert again[p]["reused"] == "yes"
        assert {k: v for k, v in again[p].items() if k != "reused"} == \
            {k: v for k, v in rows[p].items() if k != "reused"}


def test_force_runs_the_done_pairs_again_on_a_local_cluster_of_its_own(first_run, inputs,
                                                                         capsys):
    _, out, rows = first_run
    bag = str(inputs["bags"] / "turin_18")
    before = {p: (out / p / "done.json").stat().st_mtime_ns for p in ("turin_18__A",
                                                                      "turin_18__B")}
    capsys.readouterr()
    assert cli.main(_argv(inputs, out, "--force", "--workers", "1", bags=[bag])) == 0
    err = capsys.readouterr().err
    assert "2 to run, 0 done before" in err and "local cluster of 1 worker process " in err
    assert "[2/2]" in err
    again = _rows(out / "summary.csv")
    assert set(again) == set(before)
    for p, stamp in before.items():
        assert (out / p / "done.json").stat().st_mtime_ns > stamp
        assert again[p]["reused"] == ""
        for c in batch_summary.COLUMNS[3:-2]:       # the same numbers (run and CPU time aside)
            assert again[p][c] == rows[p][c], (p, c)


def test_changed_inputs_are_not_taken_as_done(first_run, inputs, tmp_path):
    _, out, _ = first_run
    bags = [inputs["bags"] / "turin_00"]
    pairs = batch.make_pairs(bags, inputs["params"], inputs["outages"], out)
    assert all(batch.done_row(p) is not None for p in pairs)
    edited = tmp_path / "A.yaml"              # same name, other values: not the same set
    edited.write_text(PARAMS["A"] + "aids:\n  zupt: false\n")
    changed = batch.make_pairs(bags, [str(edited)], inputs["outages"], out)
    assert changed[0].name == "turin_00__A" and batch.done_row(changed[0]) is None
    moved = batch.make_pairs(bags, inputs["params"], None, out)       # no outages now
    assert all(batch.done_row(p) is None for p in moved)


def test_bags_are_found_in_directories_and_globs(inputs):
    bags = inputs["bags"]
    every = batch.find_bags([str(bags)])
    assert [b.name for b in every] == sorted([n for n, _, _ in TURIN_CUTS] +
                                             ["truncated", "walk"])
    assert batch.find_bags([str(bags / "turin_*"), str(bags / "turin_00")]) == \
        [bags.resolve() / n for n, _, _ in TURIN_CUTS]
    with pytest.raises(ValueError, match="no bag there"):
        batch.find_bags([str(bags / "nothing_*")])


def test_bad_arguments_exit_2_and_write_nothing(inputs, tmp_path):
    out = tmp_path / "o"
    assert cli.main(["batch", str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert cli.main(["batch", str(inputs["bags"] / "walk"), "--params",
                     str(tmp_path / "none.yaml"), "--out", str(out)]) == 2
    assert cli.main(["batch", str(inputs["bags"] / "walk"), "--workers", "0",
                     "--out", str(out)]) == 2
    assert not out.exists()
