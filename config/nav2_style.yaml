# The ins_gnss_fusion node on a Nav2 robot with wheel odometry: the node is the global
# localizer of REP-105. The wheel odometry (or a local robot_localization instance fusing it
# with the IMU, world_frame: odom) keeps odom -> base_link; this node publishes map -> odom,
# as robot_localization's global instance does (its world_frame: map). Laid out like
# robot_localization's params/ekf.yaml and Nav2's nav2_params.yaml: one section for the node
# in any namespace (/**/ins_gnss_fusion), each key with its meaning, unit and default. Every key is also in
# config/fusion.yaml (all of them, generated); what is not here keeps its default there.
#
# Use (topics relative, so remap them like any node's):
#   ros2 run ins_gnss_fusion fusion_node --ros-args --params-file config/nav2_style.yaml \
#     -r odom:=/odom -r imu/data:=/imu/data -r gnss/fix:=/gps/fix -r gnss/vel:=/gps/vel
# In a launch file: parameters=[".../nav2_style.yaml"], remappings=[("odom", "/odom"), ...].
# Nav2's own odom_topic (bt_navigator, controller_server, velocity_smoother) stays the
# wheel / local odometry: odometry/filtered of this node is in map, not in odom.
/**/ins_gnss_fusion:
  ros__parameters:
    # Stamps come from the messages; set it true when the graph runs on /clock (Gazebo, a
    # bag). Default false.
    use_sim_time: false

    # --- REP-105 frames (robot_localization: map_frame, odom_frame, base_link_frame;
    # Nav2: global_frame / odom_frame / robot_base_frame)
    # frame of the local ENU plane at the datum; default map
    map_frame: map
    # frame of the local odometry: the parent of base_frame in the odom input; default odom
    odom_frame: odom
    # the robot's body frame (REP-103 x forward, y left, z up); default base_link
    base_frame: base_link

    # --- the transform
    # map_to_odom: map -> odom = fused map -> base_link (x) (odom -> base_link)^-1, on TF
    # (where tf2_ros imports) and on the map_to_odom topic; map_to_base_link: TF map ->
    # base_link (no odometry on the robot); none. Default map_to_base_link.
    publish_tf: map_to_odom
    # s added to the transform's stamp (robot_localization's transform_time_offset; Nav2's
    # AMCL post-dates its map -> odom by transform_tolerance for the same reason: TF lookups
    # at "now" succeed between two solutions). Default 0.0.
    transform_time_offset: 0.1
    # s: a solution newer than the latest odom pose by at most this holds that pose (as
    # robot_localization takes the latest odom -> base_link); beyond it, no map -> odom and
    # the diagnostics WARN. Default 1.0.
    odom_max_age: 0.5

    # --- rates (robot_localization: frequency, default 30 Hz)
    # Hz of odometry/filtered, fix/filtered, the bias topics and the transform; default 50.0
    output_rate: 30.0
    # Hz of the diagnostics message; default 1.0
    diagnostics_rate: 1.0

    # --- inputs: sensor-data QoS (best effort, depth queue_time x 1000), the
    # robot_localization inputs' QoS (rclcpp::SensorDataQoS)
    # body axes of imu/data: flu (REP-145) or frd; default flu
    imu_convention: flu
    # gnss/vel type: twist_with_covariance or twist (TwistStamped); default
    # twist_with_covariance
    gnss_vel_type: twist_with_covariance

    # --- the vehicle (measure yours; ins-gnss-fusion calibrate estimates the IMU figures)
    imu:
      # rad, roll, pitch, yaw of the IMU frame in base_link (as in /tf_static); default
      # [0.0, 0.0, 0.0]
      mount_rpy: [0.0, 0.0, 0.0]
    gnss:
      # m, antenna position in the FRD body frame (x forward, y right, z down): here 0.3 m
      # above base_link; default [0.0, 0.0, 0.0]
      lever_arm: [0.0, 0.0, -0.3]
    aids:
      # zero-velocity and zero angular-rate updates at standstill; default true
      zupt: true
      zaru: true
      # non-holonomic constraint (no lateral or vertical body velocity): a wheeled robot
      # that does not slide; needs imu.mount_rpy. Default false.
      nhc: true
