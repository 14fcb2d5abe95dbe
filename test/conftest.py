"""Shared pytest set-up.

DDS isolation comes first, before anything can import rclpy: discovery stays on this
machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) and the run gets its own ROS_DOMAIN_ID
unless the caller chose one (derived from the pid, in 1..100, so parallel runs on one
machine rarely meet); each pytest-xdist worker of a run takes the next domain.

Tiers (markers, setup.cfg): ``graph`` for a test that starts a ROS graph (nodes in this
process or in others), ``slow`` for one that runs a whole drive or longer; ``make check``
runs neither, ``make test`` everything. A test that asks for the ``ros`` fixture is marked
``graph`` here.

Fixtures
--------
ros (session)
    Initializes rclpy once for the session (default context) and shuts it down at the end;
    yields the ``rclpy`` module. rclpy is imported inside the fixture, so tests that do not
    ask for it (the core tests) never import rclpy.
walk_bag (module)
    The walk of ``bags/walk_0827`` converted to a bag as the README's ``convert`` line does
    (its RTKLIB .pos, its IMU CSV and the committed column map).

Order
-----
With ``--dist loadfile`` a file runs on one worker, and a worker takes the next file of the
queue when it is nearly done. The queue is put heaviest first (:data:`HEAVIEST_FIRST`, the
files' measured seconds; the others after them in their own order) and pytest-xdist told
not to reorder it by the number of tests: a file of a few long tests (a whole drive, a
replay through the graph) then never comes last, with one worker idle while it runs.
"""
import os
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def _domain_id():
    """This test process's ROS_DOMAIN_ID: the caller's (or one from the pid of the first
    process, the one the caller started), plus the index of a pytest-xdist worker, so that
    the workers of one run never share a domain (they inherit the first process's
    environment: taken as it is, every worker's graph would see the others' messages)."""
    base = os.environ.get("INS_GNSS_FUSION_TEST_DOMAIN")
    if base is None:
        base = os.environ.get("ROS_DOMAIN_ID") or str(1 + os.getpid() % 100)
        os.environ["INS_GNSS_FUSION_TEST_DOMAIN"] = base
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    index = int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0
    # Fast DDS on Linux takes domains 0..232; stay within 1..200
    return str(1 + (int(base) - 1 + index) % 200)


os.environ["ROS_DOMAIN_ID"] = _domain_id()

# every participant of a test process (the in-process graphs, a replay's monitor) with the
# replay's Fast DDS profile, as the replay's own processes have it (ros/fastdds_replay.xml:
# quick repairs, quick discovery); Fast DDS reads it once per process, so it is set first
# (ros.graph imports no rclpy at module level)
from ins_gnss_fusion.ros.graph import FASTDDS_PROFILE, PROFILE_VARIABLES  # noqa: E402

if not any(os.environ.get(k) for k in PROFILE_VARIABLES):
    os.environ.update({k: str(FASTDDS_PROFILE) for k in PROFILE_VARIABLES})

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parent.parent

#: the test files of ten seconds or more, slowest first (seconds of the whole suite on 2
#: cores, measured 2026-12-25 with --durations=0: 74 s for the fault matrix down to 10 s
#: for test_smoother)
HEAVIEST_FIRST = (
    "test_fault_matrix.py", "test_replay_any_bag.py", "test_fusion_node.py",
    "test_alignment.py", "test_batch.py", "test_replay_smooth.py", "test_consumer_car.py",
    "test_bags.py", "test_ukf.py", "test_wheel_bag.py", "test_one_answer.py",
    "test_fusion_run.py", "test_wheel_drive.py", "test_cli.py", "test_realistic_car.py",
    "test_filter.py", "test_tune.py", "test_vehicle_inputs.py", "test_demo.py",
    "test_smoother.py",
)


@pytest.fixture(scope="session")
def ros():
    import rclpy

    if not rclpy.ok():
        rclpy.init()
    try:
        yield rclpy
    finally:
        rclpy.try_shutdown()


@pytest.fixture(scope="module")
def walk_bag(tmp_path_factory):
    from ins_gnss_fusion import cli
    bag = tmp_path_factory.mktemp("walk") / "bag"
    walk = REPO / "bags" / "walk_0827"
    assert cli.main(["convert", "--pos", str(walk / "gnss_1730_sf.pos"),
                     "--imu-csv", str(walk / "imu_1730_sf.csv"),
                     "--imu-columns", str(REPO / "config" / "walk_0827_imu_columns.yaml"),
                     "--out", str(bag)]) == 0
    return bag


def pytest_configure(config):
    # the queue of files is ours (pytest_collection_modifyitems): not by number of tests
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def _weight(item):
    """The sort key of a test's file: its place in HEAVIEST_FIRST, else after them."""
    name = item.path.name if hasattr(item, "path") else ""
    return HEAVIEST_FIRST.index(name) if name in HEAVIEST_FIRST else len(HEAVIEST_FIRST)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "ros" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.graph)
    # stable: the tests of a file keep their order, the lighter files theirs
    items.sort(key=_weight)
