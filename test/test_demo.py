"""``make demo``'s command on a machine that has no converted bag yet: it converts the
dataset, then replays it through the live graph and writes the report (a fresh clone's
first minute: this branch once crashed while every tree that already held a bag passed)."""
import json

import pytest

from ins_gnss_fusion import cli
from ins_gnss_fusion.app.demo import demo_bag_matches
from ins_gnss_fusion.data.bag_read import read_custom_data

pytestmark = pytest.mark.graph


def test_demo_converts_when_no_bag_is_there_then_replays_and_reports(tmp_path, capsys):
    bag, out = tmp_path / "turin_bag", tmp_path / "results"
    schedule = tmp_path / "outage.yaml"
    schedule.write_text("time_reference: first_imu\noutages:\n"
                        "  - {start: 15.0, duration: 15.0}\n", encoding="utf-8")
    assert not bag.exists()
    code = cli.main(["demo", "--duration", "40", "--bag", str(bag), "--outages", str(schedule),
                     "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "== convert" in err and "reusing" not in err
    custom = read_custom_data(bag)
    assert json.loads(custom["ins_gnss_fusion.span"])["duration_limit_s"] == 40.0
    assert custom["ins_gnss_fusion.seed"] == "0"
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "in the ROS 2 graph" in report and "| E_XYZ" in report
    assert (out / "fig8_exyz_outages.png").is_file() and (out / "solution.csv").is_file()
    counts = json.loads((out / "solution.meta.json").read_text())["counts"]
    assert counts["imu_node"] == counts["imu_in"] == 8000


def test_the_demo_reuses_a_bag_only_of_its_own_seed_and_duration():
    span = json.dumps({"t_start": 0.0, "t_end": 60.0, "duration_limit_s": 60.0})
    custom = {"ins_gnss_fusion.seed": "0", "ins_gnss_fusion.span": span}
    assert demo_bag_matches(custom, 0, 60.0)
    assert not demo_bag_matches(custom, 1, 60.0)
    assert not demo_bag_matches(custom, 0, None)
    whole = dict(custom, **{"ins_gnss_fusion.span": json.dumps({"duration_limit_s": None})})
    assert demo_bag_matches(whole, 0, None) and not demo_bag_matches(whole, 0, 60.0)
