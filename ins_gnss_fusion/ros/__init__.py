"""The ROS 2 edge of ins_gnss_fusion: the only package that imports rclpy.

It is the only one that imports rclpy and the ``*_msgs`` packages.

Modules
-------
conversions
    Every frame and unit conversion between the messages (REP-103 ENU world, REP-145 FLU
    body, degrees, ``builtin_interfaces/Time``) and the core's arrays (NED, FRD, radians,
    float seconds), with the validation of the inputs.
params
    Declares the parameters of :data:`ins_gnss_fusion.config.PARAMETERS` on a node, reads
    them into a validated :class:`~ins_gnss_fusion.config.FusionParams`, refuses invalid
    changes at run time, and writes ``config/fusion.yaml``.
outputs, map_odom, diagnostics
    The fusion node's outputs: the solution's messages and TF map -> base_link; REP-105's
    map -> odom from the fused pose and the local odometry; the diagnostics' values.
fusion_node
    The ``ins_gnss_fusion`` node (executable ``fusion_node``): a thin adapter around
    :class:`~ins_gnss_fusion.fusion.FusionEngine`.
outage_injector
    The ``outage_injector`` node: withholds GNSS on a schedule (by message stamps).
bag_player, bag_recorder
    rosbag2 replay and recording (see the project's interface notes).
"""
