"""Layered parameter files: later files override earlier ones, for every command and the node.

A vehicle profile (``tune``'s) over a drive's ``calibrate`` file: the commands' ``--params
a.yaml,b.yaml`` (through :func:`ins_gnss_fusion.app.parameters.load_layered`: run, replay,
batch, evaluate, tune) and the node's repeated ``--params-file`` (rcl's own layering).
"""
import pytest

from ins_gnss_fusion import config
from ins_gnss_fusion.app.parameters import load_layered, params_paths, run_parameters

A = {"imu.gyro_arw": [1e-3, 1e-3, 1e-3], "gnss.pos_std_min": [0.01, 0.01, 0.02],
     "aids.nhc": True}
B = {"imu.gyro_arw": [2e-3, 2e-3, 2e-3], "filter.adaptive_window": 7.5}


@pytest.fixture
def files(tmp_path):
    a = config.write_params_file(tmp_path / "a.yaml", A)
    b = config.write_params_file(tmp_path / "b.yaml", B)
    return str(a), str(b)


def test_later_files_override_earlier_ones(files):
    a, b = files
    values = load_layered(f"{a},{b}")
    assert values["imu.gyro_arw"] == B["imu.gyro_arw"]
    assert values["gnss.pos_std_min"] == A["gnss.pos_std_min"]
    assert values["filter.adaptive_window"] == 7.5 and values["aids.nhc"] is True
    assert load_layered(f"{b},{a}")["imu.gyro_arw"] == A["imu.gyro_arw"]
    assert params_paths(f" {a} , {b} ") == [a, b]
    with pytest.raises(ValueError, match="empty name"):
        params_paths(f"{a},,{b}")


def test_run_takes_a_layered_list(files):
    a, b = files
    params = run_parameters(f"{a},{b}")
    assert params["imu.gyro_arw"] == B["imu.gyro_arw"] and params["aids.nhc"] is True


def test_replay_and_batch_take_a_layered_list(files, tmp_path):
    import numpy as np
    from ins_gnss_fusion.app.bag_run import replay_values
    from ins_gnss_fusion.app.batch import make_pairs
    a, b = files
    arrays = {"imu": {"t": np.array([5.0, 5.01])}, "custom": {}, "truth": {}}
    values = replay_values(arrays, f"{a},{b}", "auto", 10.0)
    assert values["imu.gyro_arw"] == B["imu.gyro_arw"]
    assert values["gnss.pos_std_min"] == A["gnss.pos_std_min"]
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("x: 1\n", encoding="utf-8")
    (pair,) = make_pairs([bag], [f"{a},{b}"], None, tmp_path / "out")
    assert pair.params_name == "b" and pair.params_path == f"{a},{b}"


@pytest.mark.graph
def test_the_node_layers_repeated_params_files(ros, files):
    import rclpy
    from ins_gnss_fusion.ros.fusion_node import FusionNode
    a, b = files
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["--ros-args", "--params-file", a, "--params-file", b])
    try:
        node = FusionNode(context=ctx)
        try:
            assert node.params["imu.gyro_arw"] == B["imu.gyro_arw"]
            assert node.params["gnss.pos_std_min"] == A["gnss.pos_std_min"]
            assert node.params["filter.adaptive_window"] == 7.5
            assert node.params["aids.nhc"] is True
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize("text, want", [
    ("/**/ins_gnss_fusion:\n  ros__parameters:\n    output_rate: 20.0\n", 20.0),
    ("robot:\n  ins_gnss_fusion:\n    ros__parameters:\n      output_rate: 20.0\n", 20.0),
    ("/robot/*:\n  ros__parameters:\n    output_rate: 20.0\n", 20.0),
    ("/**:\n  ros__parameters:\n    output_rate: 5.0\n/robot/ins_gnss_fusion:\n"
     "  ros__parameters:\n    output_rate: 20.0\n", 5.0),       # the root node's section
    ("/r1/ins_gnss_fusion:\n  ros__parameters:\n    output_rate: 20.0\n"
     "/r2/ins_gnss_fusion:\n  ros__parameters:\n    output_rate: 5.0\n", "2 namespaces"),
])
def test_offline_a_file_gives_what_rcl_gives_the_node(text, want, tmp_path):
    """The offline commands read a node's file as rcl does: nested namespaces joined, the
    root node's sections first, a namespaced node's when there are none; a file for the
    node in two namespaces is refused (which one was meant?), not merged."""
    path = tmp_path / "p.yaml"
    path.write_text(text)
    if isinstance(want, str):
        with pytest.raises(ValueError, match=want):
            config.load_params_file(path)
    else:
        assert config.load_params_file(path) == {"output_rate": want}
