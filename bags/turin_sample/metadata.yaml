rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    ins_gnss_fusion.created_by: ins_gnss_fusion 0.1.0 data.bags.convert_dataset
    ins_gnss_fusion.dataset: '{"directory": "bags/turin", "checksums_ok": {"ekinox_gnss.mat":
      true, "ref.mat": true}}'
    ins_gnss_fusion.datum: '{"lat_deg": 45.0636982956, "lon_deg": 7.6559067598, "h_m":
      302.386, "what": "first reference point (ref.mat)"}'
    ins_gnss_fusion.format: '1'
    ins_gnss_fusion.frames: '{"/imu/data": "frame base_link (the IMU is the body frame);
      axes FLU (REP-103/145); angular_velocity rad/s w.r.t. inertial space, linear_acceleration
      = specific force m/s^2; covariances = white-noise variance per sample", "/gnss/fix_raw":
      "frame gnss_link (antenna); lat/lon deg, altitude = ellipsoidal height m; position_covariance
      ENU m^2, DIAGONAL_KNOWN", "/gnss/vel_raw": "frame_id gnss_link, but twist.linear
      is resolved on the ENU world axes (m/s); angular not measured (variance 1e6)",
      "/ground_truth/odometry": "map -> base_link; pose in the ENU tangent plane at
      the datum, orientation on the map axes; twist in base_link FLU (rate w.r.t.
      the map)", "/ground_truth/fix": "frame base_link; true position, covariance
      UNKNOWN", "core": "inside the package: NED navigation frame, FRD body"}'
    ins_gnss_fusion.gnss_std: '{"pos_ned_m": [1.0, 1.0, 3.0], "vel_ned_m_s": [0.05,
      0.05, 0.05]}'
    ins_gnss_fusion.imu_noise: '{"arw_rad_s_sqrt_hz": [0.0001575177769, 0.000160369576,
      0.0001805521527], "vrw_m_s2_sqrt_hz": [0.0001907273207, 0.0001880219407, 0.0001938775439]}'
    ins_gnss_fusion.imu_original: 'false'
    ins_gnss_fusion.imu_rate_hz: '200.0'
    ins_gnss_fusion.imu_sha256: ''
    ins_gnss_fusion.imu_source: 'synthesized: synthesized from ref.mat at 200 Hz with
      the Ekinox error model (NaveGo parameters), seed 0'
    ins_gnss_fusion.imu_synthesized: 'true'
    ins_gnss_fusion.lever_arm: '{"body_frd_m": [0.0, 0.0, -0.219], "body_flu_m": [0.0,
      0.0, 0.219], "what": "GNSS antenna w.r.t. the IMU"}'
    ins_gnss_fusion.outages: 'none: every fix of the dataset is in the bag; GNSS outages
      are injected at replay (outage_injector)'
    ins_gnss_fusion.seed: '0'
    ins_gnss_fusion.span: '{"t_start": 138001.0, "t_end": 138090.995, "duration_limit_s":
      90.0}'
    ins_gnss_fusion.time_base: GPS time of week, s (the dataset's own stamps, 
      not shifted to Unix time)
    ins_gnss_fusion.truth: synthesized truth at 200 Hz (the trajectory the IMU 
      was synthesized from)
  duration:
    nanoseconds: 89995000000
  files:
  - duration:
      nanoseconds: 89995000000
    message_count: 54900
    path: turin_sample.mcap
    starting_time:
      nanoseconds_since_epoch: 138001000000000
  message_count: 54900
  relative_file_paths:
  - turin_sample.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 138001000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 450
    topic_metadata:
      name: /gnss/vel_raw
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/TwistWithCovarianceStamped
      type_description_hash: 
        RIHS01_77b67434531e6529b7a0091357b186b6ebdb17fd9ffd3e0c7ce9d3fb11a44563
  - message_count: 450
    topic_metadata:
      name: /gnss/fix_raw
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/NavSatFix
      type_description_hash: 
        RIHS01_62223ab3fe210a15976021da7afddc9e200dc9ec75231c1b6a557fc598a65404
  - message_count: 18000
    topic_metadata:
      name: /imu/data
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Imu
      type_description_hash: 
        RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b
  - message_count: 18000
    topic_metadata:
      name: /ground_truth/odometry
      offered_qos_profiles: []
      serialization_format: cdr
      type: nav_msgs/msg/Odometry
      type_description_hash: 
        RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
  - message_count: 18000
    topic_metadata:
      name: /ground_truth/fix
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/NavSatFix
      type_description_hash: 
        RIHS01_62223ab3fe210a15976021da7afddc9e200dc9ec75231c1b6a557fc598a65404
  version: 9
