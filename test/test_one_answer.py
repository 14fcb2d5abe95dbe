"""One answer on every path: ``run --imu F`` and ``convert --imu F`` then ``replay`` (the live
graph) give the same solution on the same input, from the same first epoch and state."""
import numpy as np
import pytest
import scipy.io

from ins_gnss_fusion import cli
from ins_gnss_fusion.analysis.solution_io import read_solution
from ins_gnss_fusion.core import earth
from ins_gnss_fusion.data.synth import synthesize_imu
from ins_gnss_fusion.data.turin import EKINOX, ekinox_model, load_dataset

pytestmark = pytest.mark.graph

SPAN = 60.0           # s of the drive in the IMU file


def _navego_file(path, seed):
    """A NaveGo-format IMU file (struct ekinox_imu): the first SPAN s of the Turin trajectory
    through the Ekinox error model, drawn with ``seed``."""
    ds = load_dataset("bags/turin")
    s = synthesize_imu(ds.ref, ekinox_model(), seed=seed)
    n = int(SPAN * 200) + 1
    fields = {"t": s.imu.t[:n], "wb": s.imu.gyro[:n], "fb": s.imu.accel[:n], "freq": 200.0}
    fields.update({k: np.asarray(v, dtype=float) for k, v in EKINOX.as_dict().items()})
    scipy.io.savemat(path, {"ekinox_imu": fields})
    return path


@pytest.mark.parametrize("seed", [7])
def test_run_and_replay_of_an_imu_file_agree(tmp_path, seed):
    imu = _navego_file(tmp_path / "imu.mat", seed)
    outages = tmp_path / "o.yaml"
    outages.write_text("time_reference: first_imu\noutages:\n  - {start: 20.0, duration: 20.0}\n")
    # (the figures are tested elsewhere: none here, and the reports all the same)
    assert cli.main(["run", "--imu", str(imu), "--outages", str(outages), "--no-figures",
                     "--out", str(tmp_path / "run")]) == 0
    assert cli.main(["convert", "--imu", str(imu), "--out", str(tmp_path / "bag")]) == 0
    assert cli.main(["replay", str(tmp_path / "bag"), "--outages", str(outages),
                     "--no-figures", "--out", str(tmp_path / "replay")]) == 0
    for out in ("run", "replay"):
        assert (tmp_path / out / "report.md").is_file()
        assert not list((tmp_path / out).glob("*.png"))
    a = read_solution(tmp_path / "run" / "solution.csv")
    b = read_solution(tmp_path / "replay" / "solution.csv")
    assert len(a["t"]) == len(b["t"]) and a["t"][0] == b["t"][0]
    assert np.array_equal(np.round(a["t"], 6), np.round(b["t"], 6))
    la = np.column_stack([a["lat"], a["lon"], a["h"]])
    lb = np.column_stack([b["lat"], b["lon"], b["h"]])
    d = np.linalg.norm(earth.llh_delta_to_ned(la, lb), axis=1)
    assert d.max() < 1e-6, (d.max(), a["t"][np.argmax(d)] - a["t"][0])


def test_an_error_free_imu_file_runs_pure_inertial_and_is_refused_in_one_line(tmp_path,
                                                                             capsys):
    """A NaveGo file whose error fields are all zero (an error-free simulation): --ins-only
    needs no covariance and follows the trajectory (5 cm in 60 s); with GNSS the filter needs
    an initial attitude sigma, and says which field of the file lacks it."""
    import json
    ds = load_dataset("bags/turin")
    s = synthesize_imu(ds.ref, None, seed=0)
    n = 60 * 200 + 1
    fields = {"t": s.imu.t[:n], "wb": s.imu.gyro[:n], "fb": s.imu.accel[:n], "freq": 200.0}
    fields.update({k: np.zeros(3) for k in EKINOX.as_dict()})
    fields.update({"ab_corr": np.full(3, 100.0), "gb_corr": np.full(3, 100.0)})
    imu = tmp_path / "zero.mat"
    scipy.io.savemat(imu, {"ekinox_imu": fields})
    assert cli.main(["run", "--ins-only", "--imu", str(imu), "--out", str(tmp_path / "a")]) == 0
    acc = json.loads((tmp_path / "a" / "metrics.json").read_text())["accuracy"]["whole_run"]
    assert acc["e_xyz_max_m"] < 0.1
    capsys.readouterr()
    assert cli.main(["run", "--imu", str(imu), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "field 'ini_align_err'" in err[0] and "Traceback" not in err[0]
