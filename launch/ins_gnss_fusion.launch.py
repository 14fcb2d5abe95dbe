"""Launch the SINS/GNSS fusion node, optionally behind the GNSS outage injector (ROS 2 Jazzy).

How to use
----------
On a ROS 2 install, after ``colcon build`` and ``source install/setup.bash``::

    # the fusion node with the installed config/fusion.yaml, on imu/data, gnss/fix, gnss/vel
    ros2 launch ins_gnss_fusion ins_gnss_fusion.launch.py

    # your car: your parameters (imu.* figures, gnss.lever_arm, imu.mount_rpy, ...) and topics
    ros2 launch ins_gnss_fusion ins_gnss_fusion.launch.py params_file:=/path/to/my_car.yaml \\
        imu_topic:=/imu/data_raw fix_topic:=/rtk/fix vel_topic:=/rtk/vel

    # a robot under Nav2: map -> odom from the base's odometry, its wheel speed fused
    ros2 launch ins_gnss_fusion ins_gnss_fusion.launch.py params_file:=/path/to/nav2_style.yaml \\
        odom_topic:=/odometry/wheel wheel_topic:=/odometry/wheel

    # with GNSS outages injected: the injector reads the receiver's topics and feeds the node;
    # without outages_file it uses the installed config/outage_injector.yaml (the paper's
    # seven 60 s outages)
    ros2 launch ins_gnss_fusion ins_gnss_fusion.launch.py use_injector:=true
    ros2 launch ins_gnss_fusion ins_gnss_fusion.launch.py use_injector:=true \\
        outages_file:=/path/to/outages.yaml

    # a bag of this package (topics /imu/data, /gnss/fix_raw, /gnss/vel_raw, and /clock from
    # the bag player), through the injector
    ros2 launch ins_gnss_fusion ins_gnss_fusion.launch.py use_injector:=true use_sim_time:=true
    ros2 run ins_gnss_fusion bag_player --ros-args -p bag:=/path/to/bag

    ros2 launch ins_gnss_fusion ins_gnss_fusion.launch.py --show-args   # every argument

Arguments
---------
``params_file``
    The fusion node's parameters (the ``/**/ins_gnss_fusion: ros__parameters:`` YAML of
    ``config/fusion.yaml``, every key documented there); default the installed
    ``share/ins_gnss_fusion/config/fusion.yaml``.
``use_injector`` (default ``false``)
    Start ``outage_injector`` between the receiver and the node.
``outages_file`` (default empty)
    An outage schedule YAML (as for ``ins-gnss-fusion run --outages``), given to the injector
    as its ``outage_file`` parameter.
``injector_params_file`` (default empty)
    The injector's parameters YAML. Empty: the installed ``config/outage_injector.yaml``
    when no ``outages_file`` is given, none when one is (the injector takes either a schedule
    file or ``outage_starts``/``outage_durations``, not both).
``imu_topic`` (default ``imu/data``)
    sensor_msgs/Imu input, remapped onto the node's ``imu/data`` (and the injector's, which
    reads the IMU stamps for ``time_reference: first_imu``).
``fix_topic``, ``vel_topic`` (default empty)
    The receiver's sensor_msgs/NavSatFix and geometry_msgs/TwistWithCovarianceStamped.
    Without the injector they are remapped onto the node's ``gnss/fix`` and ``gnss/vel``
    (empty: ``gnss/fix``, ``gnss/vel``). With it, onto the injector's ``gnss/fix_raw`` and
    ``gnss/vel_raw`` (empty: ``gnss/fix_raw``, ``gnss/vel_raw``, the bag topics), and the
    injector's ``gnss/fix`` and ``gnss/vel`` feed the node; a receiver topic named
    ``gnss/fix`` or ``gnss/vel`` is refused then (it would loop).
``odom_topic`` (default ``odom``)
    nav_msgs/Odometry of the local odometry (``odom -> base_link``), remapped onto the node's
    ``odom`` input; read with ``publish_tf: map_to_odom`` only.
``wheel_topic`` (default ``wheel/odometry``)
    nav_msgs/Odometry of a wheel odometer (its twist in ``base_link``), remapped onto the
    node's ``wheel/odometry`` input; read with ``wheel.enabled`` only. It may be the same
    topic as ``odom_topic`` (a base driver's odometry gives both).
``use_sim_time`` (default ``false``)
    Both nodes on ``/clock`` (a bag replay). The filter itself uses only message stamps.
``namespace`` (default empty), ``log_level`` (default ``info``)

Outputs (of the node, in its namespace): ``odometry/filtered``, ``fix/filtered``,
``imu/bias/gyro``, ``imu/bias/accel``, ``diagnostics``, TF ``map -> base_link`` (or,
with ``publish_tf: map_to_odom`` in the parameters file, ``map -> odom`` and the
``map_to_odom`` topic, from the node's ``odom`` input); of the
injector, ``gnss/outage``. The node's parameters can be changed at run time with ``ros2
param set /ins_gnss_fusion <name> <value>`` (``config/fusion.yaml`` says which apply at once).

:func:`node_settings` computes the nodes' executables, parameters and remappings from the
argument values without any launch import (the tests call it); :func:`generate_launch_description`
wraps it for ``ros2 launch``. The ``launch`` / ``launch_ros`` imports sit inside the functions
so that the file also loads where they are not installed (the pip wheels have no launch_ros).
"""
import os

PACKAGE = "ins_gnss_fusion"
#: (executable, node name) of the two nodes (setup.py console_scripts)
FUSION_NODE = {"executable": "fusion_node", "name": "ins_gnss_fusion"}
INJECTOR_NODE = {"executable": "outage_injector", "name": "outage_injector"}
#: the installed config files used as defaults (share/ins_gnss_fusion/config)
FUSION_PARAMS = ("config", "fusion.yaml")
INJECTOR_PARAMS = ("config", "outage_injector.yaml")

#: name -> (default, description) of the launch arguments
ARGUMENTS = {
    "params_file": (None, "fusion node parameters YAML (default: the installed "
                          "config/fusion.yaml)"),
    "use_injector": ("false", "start outage_injector between the GNSS receiver and the node"),
    "outages_file": ("", "outage schedule YAML for the injector (its outage_file parameter)"),
    "injector_params_file": ("", "injector parameters YAML; empty: the installed "
                                 "config/outage_injector.yaml unless outages_file is given"),
    "imu_topic": ("imu/data", "sensor_msgs/Imu input topic"),
    "fix_topic": ("", "sensor_msgs/NavSatFix input topic; empty: gnss/fix, or gnss/fix_raw "
                      "with the injector"),
    "vel_topic": ("", "geometry_msgs/TwistWithCovarianceStamped input topic; empty: gnss/vel, "
                      "or gnss/vel_raw with the injector"),
    "odom_topic": ("odom", "nav_msgs/Odometry of odom -> base_link (publish_tf: map_to_odom)"),
    "wheel_topic": ("wheel/odometry", "nav_msgs/Odometry of the wheel speed (wheel.enabled)"),
    "use_sim_time": ("false", "use /clock (bag replays)"),
    "namespace": ("", "namespace of both nodes"),
    "log_level": ("info", "log level of both nodes"),
}

_TRUE = ("true", "1", "yes", "on")
_FALSE = ("false", "0", "no", "off")


def _flag(name, value):
    text = str(value).strip().lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise ValueError(f"launch argument {name}:={value!r}: expected true or false")


def _relative(topic):
    return topic.strip().lstrip("/")


def node_settings(values, share_dir):
    """The nodes to start: a list of dicts with ``package``, ``executable``, ``name``,
    ``namespace``, ``parameters`` (files and dicts, in order), ``remappings`` and
    ``log_level``.

    ``values``: the launch arguments as strings (missing ones take their defaults);
    ``share_dir``: the package's share directory (for the default config files).
    """
    v = {k: d for k, (d, _) in ARGUMENTS.items()}
    v.update({k: val for k, val in values.items() if val is not None})
    unknown = sorted(set(v) - set(ARGUMENTS))
    if unknown:
        raise ValueError(f"unknown launch argument(s): {', '.join(unknown)}")
    use_injector = _flag("use_injector", v["use_injector"])
    sim_time = {"use_sim_time": _flag("use_sim_time", v["use_sim_time"])}
    params_file = v["params_file"] or os.path.join(share_dir, *FUSION_PARAMS)
    imu_topic = v["imu_topic"] or "imu/data"
    common = {"package": PACKAGE, "namespace": v["namespace"], "log_level": v["log_level"]}
    nodes = []
    if use_injector:
        fix_topic = v["fix_topic"] or "gnss/fix_raw"
        vel_topic = v["vel_topic"] or "gnss/vel_raw"
        for arg, topic, out in (("fix_topic", fix_topic, "gnss/fix"),
                                ("vel_topic", vel_topic, "gnss/vel")):
            if _relative(topic) == out:
                raise ValueError(f"launch argument {arg}:={topic}: with use_injector the "
                                 f"injector publishes {out} for the node; give the receiver's "
                                 f"own topic (default {out}_raw)")
        injector_params = []
        if v["injector_params_file"]:
            injector_params.append(v["injector_params_file"])
        elif not v["outages_file"]:
            injector_params.append(os.path.join(share_dir, *INJECTOR_PARAMS))
        if v["outages_file"]:
            injector_params.append({"outage_file": v["outages_file"]})
        injector_params.append(sim_time)
        nodes.append(dict(common, **INJECTOR_NODE, parameters=injector_params,
                          remappings=[("imu/data", imu_topic), ("gnss/fix_raw", fix_topic),
                                      ("gnss/vel_raw", vel_topic)]))
        node_fix, node_vel = "gnss/fix", "gnss/vel"
    else:
        if v["outages_file"] or v["injector_params_file"]:
            raise ValueError("outages_file and injector_params_file need use_injector:=true")
        node_fix = v["fix_topic"] or "gnss/fix"
        node_vel = v["vel_topic"] or "gnss/vel"
    nodes.append(dict(common, **FUSION_NODE, parameters=[params_file, sim_time],
                      remappings=[("imu/data", imu_topic), ("gnss/fix", node_fix),
                                  ("gnss/vel", node_vel),
                                  ("odom", v["odom_topic"] or "odom"),
                                  ("wheel/odometry", v["wheel_topic"] or "wheel/odometry")]))
    return nodes


def _launch_nodes(context, *args, **kwargs):
    """OpaqueFunction body: resolve the arguments, then one launch_ros Node per setting."""
    from ament_index_python.packages import get_package_share_directory
    from launch_ros.actions import Node
    from launch.substitutions import LaunchConfiguration

    values = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    nodes = []
    for spec in node_settings(values, get_package_share_directory(PACKAGE)):
        nodes.append(Node(package=spec["package"], executable=spec["executable"],
                          name=spec["name"], namespace=spec["namespace"],
                          parameters=spec["parameters"], remappings=spec["remappings"],
                          ros_arguments=["--log-level", spec["log_level"]], output="screen"))
    return nodes


def generate_launch_description():
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.substitutions import PathJoinSubstitution
    from launch_ros.substitutions import FindPackageShare

    declared = []
    for name, (default, description) in ARGUMENTS.items():
        if default is None:          # params_file: the installed config/fusion.yaml
            default = PathJoinSubstitution([FindPackageShare(PACKAGE), *FUSION_PARAMS])
        declared.append(DeclareLaunchArgument(name, default_value=default,
                                              description=description))
    return LaunchDescription(declared + [OpaqueFunction(function=_launch_nodes)])
