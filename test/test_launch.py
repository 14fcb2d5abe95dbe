"""launch/ins_gnss_fusion.launch.py: it parses, names only executables and config files that
setup.py installs, is installed itself, and wires the topics as documented. ``ros2 launch``
is not available here (the pip wheels have no launch_ros): the description itself is built
only where launch_ros imports."""
import ast
import importlib.util
import os
import runpy
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "ins_gnss_fusion.launch.py"
SHARE = "share/ins_gnss_fusion"


@pytest.fixture(scope="module")
def setup_kwargs():
    """The keyword arguments setup.py passes to setuptools.setup (run from the repo root)."""
    import setuptools
    captured = {}
    saved, cwd = setuptools.setup, os.getcwd()
    setuptools.setup = lambda **kwargs: captured.update(kwargs)
    try:
        os.chdir(ROOT)
        runpy.run_path(str(ROOT / "setup.py"), run_name="__main__")
    finally:
        setuptools.setup = saved
        os.chdir(cwd)
    return captured


@pytest.fixture(scope="module")
def launch_module():
    """The launch file as a module (its launch imports are inside its functions)."""
    spec = importlib.util.spec_from_file_location("ins_gnss_fusion_launch", LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _installed(setup_kwargs, where):
    return [f for d, files in setup_kwargs["data_files"] if d == where for f in files]


def _console_scripts(setup_kwargs):
    return {line.split("=")[0].strip() for line in setup_kwargs["entry_points"]["console_scripts"]}


def test_the_launch_file_parses_and_has_its_docstring():
    tree = ast.parse(LAUNCH.read_text(encoding="utf-8"))
    doc = ast.get_docstring(tree)
    assert doc and "How to use" in doc and "ros2 launch ins_gnss_fusion" in doc
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in names


def test_the_launch_file_is_installed(setup_kwargs):
    assert "launch/ins_gnss_fusion.launch.py" in _installed(setup_kwargs, SHARE + "/launch")


def test_every_executable_named_exists(setup_kwargs):
    tree = ast.parse(LAUNCH.read_text(encoding="utf-8"))
    named = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "executable":
                    assert isinstance(value, ast.Constant), "executables are literal names"
                    named.add(value.value)
    assert named == {"fusion_node", "outage_injector"}
    assert named <= _console_scripts(setup_kwargs)


def test_every_config_file_named_exists_and_is_installed(setup_kwargs):
    tree = ast.parse(LAUNCH.read_text(encoding="utf-8"))
    yamls = {n.value for n in ast.walk(tree)
             if isinstance(n, ast.Constant) and isinstance(n.value, str)
             and n.value.endswith(".yaml") and " " not in n.value}
    assert yamls == {"fusion.yaml", "outage_injector.yaml"}
    installed = _installed(setup_kwargs, SHARE + "/config")
    for name in yamls:
        assert (ROOT / "config" / name).is_file(), name
        assert f"config/{name}" in installed, name


def test_the_node_topics_and_parameters(launch_module, setup_kwargs):
    node_settings = launch_module.node_settings
    share = "/opt/share/ins_gnss_fusion"
    # default: the fusion node alone, the installed parameters, the node's own topic names
    (fusion,) = node_settings({}, share)
    assert fusion["executable"] == "fusion_node" and fusion["name"] == "ins_gnss_fusion"
    assert fusion["parameters"] == [f"{share}/config/fusion.yaml", {"use_sim_time": False}]
    assert fusion["remappings"] == [("imu/data", "imu/data"), ("gnss/fix", "gnss/fix"),
                                    ("gnss/vel", "gnss/vel"), ("odom", "odom"),
                                    ("wheel/odometry", "wheel/odometry")]
    # a user's car
    (fusion,) = node_settings({"params_file": "/my/car.yaml", "imu_topic": "/imu/raw",
                               "fix_topic": "/rtk/fix", "vel_topic": "/rtk/vel",
                               "use_sim_time": "true"}, share)
    assert fusion["parameters"] == ["/my/car.yaml", {"use_sim_time": True}]
    assert fusion["remappings"][:3] == [("imu/data", "/imu/raw"), ("gnss/fix", "/rtk/fix"),
                                        ("gnss/vel", "/rtk/vel")]
    # a robot: its base's odometry as the odom input and the wheel speed
    (fusion,) = node_settings({"odom_topic": "/odometry/wheel",
                               "wheel_topic": "/odometry/wheel"}, share)
    assert fusion["remappings"][3:] == [("odom", "/odometry/wheel"),
                                        ("wheel/odometry", "/odometry/wheel")]
    # the injector between the receiver (default: the bag's raw topics) and the node
    injector, fusion = node_settings({"use_injector": "true"}, share)
    assert injector["executable"] == "outage_injector" and injector["name"] == "outage_injector"
    assert injector["parameters"] == [f"{share}/config/outage_injector.yaml",
                                      {"use_sim_time": False}]
    assert injector["remappings"] == [("imu/data", "imu/data"), ("gnss/fix_raw", "gnss/fix_raw"),
                                      ("gnss/vel_raw", "gnss/vel_raw")]
    assert fusion["remappings"][:3] == [("imu/data", "imu/data"), ("gnss/fix", "gnss/fix"),
                                        ("gnss/vel", "gnss/vel")]
    # an outage file replaces the installed schedule (the injector refuses both)
    injector, _ = node_settings({"use_injector": "True", "outages_file": "/o.yaml"}, share)
    assert injector["parameters"] == [{"outage_file": "/o.yaml"}, {"use_sim_time": False}]
    injector, _ = node_settings({"use_injector": "1", "injector_params_file": "/i.yaml",
                                 "fix_topic": "/rx/fix"}, share)
    assert injector["parameters"][0] == "/i.yaml"
    assert ("gnss/fix_raw", "/rx/fix") in injector["remappings"]
    # refused: a loop through the injector, injector options without it, bad flags
    with pytest.raises(ValueError, match="loop|publishes gnss/fix"):
        node_settings({"use_injector": "true", "fix_topic": "/gnss/fix"}, share)
    with pytest.raises(ValueError, match="use_injector"):
        node_settings({"outages_file": "/o.yaml"}, share)
    with pytest.raises(ValueError, match="true or false"):
        node_settings({"use_injector": "maybe"}, share)
    with pytest.raises(ValueError, match="unknown"):
        node_settings({"imu": "x"}, share)
    # every executable the settings name is a console script
    scripts = _console_scripts(setup_kwargs)
    for spec in node_settings({"use_injector": "true"}, share):
        assert spec["executable"] in scripts and spec["package"] == "ins_gnss_fusion"


def test_the_topics_exist_in_the_nodes():
    # the names remapped are the nodes' own (ros/fusion_node.py, ros/outage_injector.py)
    fusion = (ROOT / "ins_gnss_fusion" / "ros" / "fusion_node.py").read_text(encoding="utf-8")
    injector = (ROOT / "ins_gnss_fusion" / "ros" / "outage_injector.py").read_text(
        encoding="utf-8")
    for topic in ("imu/data", "gnss/fix", "gnss/vel", "odom", "wheel/odometry"):
        assert f'"{topic}"' in fusion, topic
    for topic in ("imu/data", "gnss/fix_raw", "gnss/vel_raw", "gnss/fix", "gnss/vel"):
        assert f'"{topic}"' in injector, topic
    for name in ("ins_gnss_fusion", "outage_injector"):
        text = (ROOT / "config" / ("fusion.yaml" if name == "ins_gnss_fusion"
                                   else "outage_injector.yaml")).read_text(encoding="utf-8")
        assert f"\n/**/{name}:\n  ros__parameters:" in text


def test_the_description_builds_where_launch_ros_is_installed(launch_module):
    pytest.importorskip("launch_ros")
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument

    description = launch_module.generate_launch_description()
    assert isinstance(description, LaunchDescription)
    declared = {e.name for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    assert declared == set(launch_module.ARGUMENTS)
    assert sys.modules.get("launch_ros") is not None


def test_the_description_with_stand_ins_for_launch(launch_module, monkeypatch):
    """Without launch_ros: the two launch functions run against minimal stand-ins of the
    launch API they call (names and keywords as in Jazzy), which catches a typo there."""
    if importlib.util.find_spec("launch_ros") is not None:
        pytest.skip("launch_ros is installed: the real description is built above")
    import types

    calls = []

    def recorder(kind):
        def make(*args, **kwargs):
            calls.append((kind, args, kwargs))
            return types.SimpleNamespace(kind=kind, args=args, kwargs=kwargs)
        return make

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    modules = {
        "launch": {"LaunchDescription": recorder("LaunchDescription")},
        "launch.actions": {"DeclareLaunchArgument": recorder("DeclareLaunchArgument"),
                           "OpaqueFunction": recorder("OpaqueFunction")},
        "launch.substitutions": {"PathJoinSubstitution": recorder("PathJoinSubstitution"),
                                 "LaunchConfiguration": LaunchConfiguration},
        "launch_ros": {},
        "launch_ros.actions": {"Node": recorder("Node")},
        "launch_ros.substitutions": {"FindPackageShare": recorder("FindPackageShare")},
        "ament_index_python": {},
        "ament_index_python.packages": {
            "get_package_share_directory": lambda name: f"/opt/share/{name}"},
    }
    for name, attrs in modules.items():
        monkeypatch.setitem(sys.modules, name, types.SimpleNamespace(**attrs))
    launch_module.generate_launch_description()
    declared = [c for c in calls if c[0] == "DeclareLaunchArgument"]
    assert [c[1][0] for c in declared] == list(launch_module.ARGUMENTS)
    (opaque,) = [c for c in calls if c[0] == "OpaqueFunction"]
    context = {name: (d if d is not None else "/opt/share/ins_gnss_fusion/config/fusion.yaml")
               for name, (d, _) in launch_module.ARGUMENTS.items()}
    context["use_injector"] = "true"
    nodes = opaque[2]["function"](context)
    assert [n.kwargs["executable"] for n in nodes] == ["outage_injector", "fusion_node"]
    assert nodes[1].kwargs["parameters"][0] == "/opt/share/ins_gnss_fusion/config/fusion.yaml"
    assert nodes[0].kwargs["ros_arguments"] == ["--log-level", "info"]
