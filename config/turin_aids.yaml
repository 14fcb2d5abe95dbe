# The fusion node's parameters for the Turin drive with the land-vehicle aids (run --aids):
# config/turin.yaml with ZUPT, ZARU and the NHC on, the NHC at the rear axle in the Ekinox's
# measured misalignment (ins_gnss_fusion/profiles/turin.py, TURIN_NHC_*). Generated from
# turin_aids_parameters by
#   python -m ins_gnss_fusion.app.param_files --yaml turin_aids > config/turin_aids.yaml
# do not edit by hand. Give it to replay or demo (--params) or to the node by hand.
/**/ins_gnss_fusion:
  ros__parameters:
    # body axes of imu/data: 'flu' (REP-145) or 'frd'; default flu
    imu_convention: flu
    # message type of gnss/vel: 'twist_with_covariance' or 'twist' (TwistStamped); default
    #   twist_with_covariance
    gnss_vel_type: twist_with_covariance
    # input queue length in time: the depth of the inputs' QoS is queue_time x 1000 messages (any
    #   IMU rate up to 1 kHz) [s]; default 1.0
    queue_time: 1.0
    # subscribe the inputs RELIABLE instead of best effort (sensor-data QoS): for lossless replays,
    #   where the publisher may wait; default false
    reliable_inputs: false
    # frame of the local ENU plane (REP-105 map); default map
    map_frame: map
    # body frame: the child of map in odometry/filtered and of odom_frame in the odom input;
    #   default base_link
    base_frame: base_link
    # the transform published: 'map_to_odom' (REP-105: map->odom from the fused pose and the odom
    #   input, on TF where tf2_ros imports and on the map_to_odom topic), 'map_to_base_link' (TF)
    #   or 'none'; the old true/false mean map_to_base_link/none; default map_to_base_link
    publish_tf: map_to_base_link
    # frame of the local odometry (REP-105 odom, the parent of base_frame in the odom input);
    #   default odom
    odom_frame: odom
    # map_to_odom: a solution newer than the latest odom pose by at most this uses that pose
    #   (held); beyond it no map->odom [s]; default 1.0
    odom_max_age: 1.0
    # added to the stamp of the transforms (TF and map_to_odom), as robot_localization's:
    #   future-dating for TF consumers [s]; default 0.0
    transform_time_offset: 0.0
    # rate of odometry/filtered, fix/filtered and bias topics [Hz]; default 50.0
    output_rate: 50.0
    # rate of the diagnostics message [Hz]; default 1.0
    diagnostics_rate: 1.0
    # diagnostics WARN when no GNSS update was applied for this long (a receiver or its topic
    #   down); a shorter gap is dead-reckoning, said in an OK report with its horizontal sigma [s];
    #   default 10.0
    diagnostics_gnss_timeout: 10.0
    # diagnostics WARN when the horizontal position sigma is above this (too uncertain for the
    #   vehicle's use; 0: no bound) [m]; default 0.0
    diagnostics_max_std: 0.0
    # hold inputs this long and process them in stamp order (0: process on arrival; late fixes are
    #   still applied exactly by rewinding) [s]; default 0.0
    sort_window: 0.0
    # origin of the map frame [lat, lon, h]; empty: the first valid fix [deg, deg, m]; default []
    datum: []
    initial_state:
      # 'auto' (position from the first fix, level from the accelerometers at rest, heading from
      #   the GNSS course when moving) or 'parameters' (the values below); default auto
      mode: auto
      # stamp of the initial state (mode parameters; 0: the first IMU sample) [s]; default 0.0
      t: 0.0
      # latitude (mode parameters) [deg]; default 0.0
      lat: 0.0
      # longitude (mode parameters) [deg]; default 0.0
      lon: 0.0
      # ellipsoidal height (mode parameters) [m]; default 0.0
      h: 0.0
      # NED velocity (mode parameters) [m/s]; default [0.0, 0.0, 0.0]
      vel_ned: [0.0, 0.0, 0.0]
      # roll, pitch, yaw of the FRD body w.r.t. NED, ZYX (mode parameters) [rad]; default [0.0,
      #   0.0, 0.0]
      rpy: [0.0, 0.0, 0.0]
      # one-sigma of the initial roll, pitch, yaw [rad]; default [0.05, 0.05, 0.2]
      att_std: [0.00872664626, 0.00872664626, 0.01745329252]
      # one-sigma of the initial N, E, D position [m]; default [1.0, 1.0, 3.0]
      pos_std: [1.0, 1.0, 3.0]
      # one-sigma of the initial NED velocity [m/s]; default [0.05, 0.05, 0.05]
      vel_std: [0.05, 0.05, 0.05]
    init:
      # auto mode: accelerometer averaging time at rest [s]; default 1.0
      still_time: 1.0
      # auto mode: GNSS speed above which the course gives the heading [m/s]; default 3.0
      heading_speed: 3.0
      # auto mode: one-sigma given to the course heading [rad]; default 0.1
      heading_std: 0.1
      # auto mode: where the heading comes from: 'course' (the GNSS course: the IMU's x axis points
      #   along the direction of travel), 'motion' (the specific force against the GNSS velocity
      #   changes: any mount, needs accelerations), 'auto' (the course where the motion agrees, the
      #   motion's where it does not; waits up to 30 s for it); default auto
      heading_source: auto
    standstill:
      # decision window of the standstill detector [s]; default 1.0
      window: 1.0
      # largest 0.2 s block-mean rate (prior gyro bias removed) counted as still [rad/s]; default
      #   0.02
      gyro_rate_max: 0.02
      # largest deviation of a 0.2 s block-mean specific force from the window mean counted as
      #   still [m/s^2]; default 0.2
      accel_dev_max: 0.2
      # GNSS speed above which the standstill is vetoed (the second witness) [m/s]; default 0.2
      speed_max: 0.2
    aids:
      # zero-velocity update at standstill; default true
      zupt: true
      # zero angular-rate update (gyro bias) at standstill; default true
      zaru: true
      # non-holonomic constraint: no lateral or vertical body velocity (wheeled vehicles only;
      #   needs imu.mount_rpy); default false
      nhc: true
      # rate of the ZUPT and NHC updates [Hz]; default 5.0
      rate: 5.0
      # one-sigma of the zero velocity [m/s]; default 0.02
      zupt_std: 0.02
      # one-sigma of a window's mean rate at rest [rad/s]; default 0.001
      zaru_std: 0.001
      # one-sigma of the lateral and vertical body velocity [m/s]; default [0.1, 0.1]
      nhc_std: [0.055, 0.1]
      # the filter's horizontal speed above which a standstill the IMU detects is vetoed (the
      #   witness in a GNSS outage, when the GNSS speed is gone: an IMU without vibration looks
      #   still at a steady speed); well above what the INS drifts to in an outage, or a real stop
      #   is refused [m/s]; default 2.0
      ins_speed_max: 2.0
      # the filter's horizontal acceleration (the standstill window's mean specific force rotated
      #   by its attitude) above which a standstill the IMU detects is vetoed: steady braking keeps
      #   the specific force constant and looks still to the IMU (three times what a consumer IMU's
      #   turn-on bias and a tilt error of half a degree make at rest); 0 disables it [m/s^2];
      #   default 0.8
      ins_accel_max: 0.8
      # NHC only above this speed [m/s]; default 2.0
      nhc_min_speed: 2.0
      # NHC only below this yaw rate [rad/s]; default 0.3
      nhc_max_rate: 0.3
      # the IMU's roll, pitch, yaw (FRD) in the frame of the NHC, whose x axis is the direction the
      #   vehicle moves in: a residual misalignment that imu.mount_rpy does not take out (estimated
      #   with aids.nhc_lever from a GNSS-aided drive by ins-gnss-fusion nhc-frame) [rad]; default
      #   [0.0, 0.0, 0.0]
      nhc_mount_rpy: [0.0, -0.01742, -0.01865]
      # from the IMU to the point that does not slide sideways (the rear axle's centre), in the NHC
      #   frame (FRD): in a turn an IMU ahead of the axle moves sideways at the yaw rate times the
      #   distance [m]; default [0.0, 0.0, 0.0]
      nhc_lever: [-0.394, 0.0, 0.0]
    wheel:
      # fuse the forward wheel speed of wheel/odometry, with its scale factor error as a state;
      #   default false
      enabled: false
      # one-sigma of a wheel speed [m/s]; default 0.05
      speed_std: 0.05
      # fuse the odometry's yaw rate too; default false
      yaw_rate: false
      # one-sigma of that yaw rate [rad/s]; default 0.01
      yaw_rate_std: 0.01
      # from the IMU to the odometer's wheel (the rear axle's centre for a car's mean wheel speed),
      #   base_link FRD [m]; default [0.0, 0.0, 0.0]
      lever: [0.0, 0.0, 0.0]
      # added to every wheel stamp [s]; default 0.0
      time_offset: 0.0
      # prior mean of the odometer's scale factor error k (it reads 1 + k times the speed;
      #   ins-gnss-fusion calibrate writes it); default 0.0
      scale: 0.0
      # prior one-sigma of k; default 0.02
      scale_std: 0.02
      # random walk of k (tyre wear, pressure, load) [1/sqrt(s)]; default 1.0e-05
      scale_rw: 1.0e-05
    imu:
      # orientation of the IMU frame in base_link (roll, pitch, yaw, REP-103, in the convention of
      #   imu_convention; with flu as in /tf_static): the IMU data are rotated into the vehicle
      #   frame [rad]; default [0.0, 0.0, 0.0]
      mount_rpy: [0.0, 0.0, 0.0]
      # added to every IMU stamp (IMU stamps 0.25 s late: -0.25), at imu.time_epoch [s]; default
      #   0.0
      time_offset: 0.0
      # rate of the IMU clock against GNSS time: a stamp t is corrected by imu.time_offset +
      #   imu.time_drift x (t - imu.time_epoch) (a logger's clock 250 ppm fast: -2.5e-4) [s/s];
      #   default 0.0
      time_drift: 0.0
      # the stamp at which imu.time_offset holds (0: the first IMU stamp the filter sees) [s];
      #   default 0.0
      time_epoch: 0.0
      # standard deviation of the IMU stamps' jitter about the true sample times (a driver stamping
      #   on receipt or publish; calibrate measures it): process noise for the intervals it makes
      #   wrong (0: stamps exact) [s]; default 0.0
      stamp_jitter: 0.0
      # the gyros' full scale (datasheet; 2000 deg/s = 34.9): a sample with an axis at it is
      #   saturated, refused and bridged as an IMU gap; 0: not stated [rad/s]; default 0.0
      gyro_range: 0.0
      # the accelerometers' full scale (16 g = 156.9), as imu.gyro_range; 0: not stated [m/s^2];
      #   default 0.0
      accel_range: 0.0
      # gyro angle random walk (W_arw) [rad/s/sqrt(Hz)]; default [0.0003, 0.0003, 0.0003]
      gyro_arw: [0.0001575177769, 0.000160369576, 0.0001805521527]
      # accelerometer velocity random walk (W_vrw) [m/s^2/sqrt(Hz)]; default [0.002, 0.002, 0.002]
      accel_vrw: [0.0001907273207, 0.0001880219407, 0.0001938775439]
      # gyro bias random walk (W_rrw) [rad/s/sqrt(s)]; default [1.0e-05, 1.0e-05, 1.0e-05]
      gyro_rrw: [1.3498002348333332e-07, 1.1836959303333334e-07, 1.6411724245e-07]
      # accelerometer bias random walk (W_accrw) [m/s^2/sqrt(s)]; default [0.0001, 0.0001, 0.0001]
      accel_rrw: [1.3954273319999998e-06, 1.1224593065e-06, 1.2298072016666668e-06]
      # gyro Gauss-Markov bias stationary sigma (bias instability) [rad/s]; default [0.0001,
      #   0.0001, 0.0001]
      gyro_gm_std: [8.098801409e-06, 7.102175582e-06, 9.847034547e-06]
      # gyro Gauss-Markov correlation time [s]; default [100.0, 100.0, 100.0]
      gyro_gm_tau: [10.0, 10.0, 10.0]
      # accelerometer Gauss-Markov bias stationary sigma [m/s^2]; default [0.001, 0.001, 0.001]
      accel_gm_std: [8.372563992e-05, 6.734755839e-05, 7.37884321e-05]
      # accelerometer Gauss-Markov correlation time [s]; default [100.0, 100.0, 100.0]
      accel_gm_tau: [0.5, 2.0, 1.0]
      # calibrated static gyro bias: prior mean of the estimate (FRD) [rad/s]; default [0.0, 0.0,
      #   0.0]
      gyro_bias: [-0.0002451067395, 0.0001230132793, -2.216165166e-05]
      # calibrated static accelerometer bias: prior mean of the estimate (FRD) [m/s^2]; default
      #   [0.0, 0.0, 0.0]
      accel_bias: [0.0001610829102, -0.02400545846, 0.003793076128]
      # one-sigma of the constant gyro bias about its calibration [rad/s]; default [0.005, 0.005,
      #   0.005]
      gyro_turn_on_std: [5.0e-05, 5.0e-05, 5.0e-05]
      # one-sigma of the constant accelerometer bias about its calibration [m/s^2]; default [0.1,
      #   0.1, 0.1]
      accel_turn_on_std: [0.005, 0.005, 0.005]
      # calibrated S_g = K_g + G_g, row-major 3x3; default [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
      #   0.0]
      gyro_scale: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
      # calibrated S_a = K_a + G_a, row-major 3x3; default [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
      #   0.0]
      accel_scale: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    gnss:
      # antenna position in the FRD body frame [m]; default [0.0, 0.0, 0.0]
      lever_arm: [0.0, 0.0, -0.219]
      # N, E, D one-sigma used when a fix has no covariance (COVARIANCE_TYPE_UNKNOWN) [m]; default
      #   [1.0, 1.0, 3.0]
      pos_std: [1.0, 1.0, 3.0]
      # velocity one-sigma used when the twist has no covariance [m/s]; default [0.05, 0.05, 0.05]
      vel_std: [0.05, 0.05, 0.05]
      # apply the GNSS velocities (each at its own stamp); default true
      use_velocity: true
      # added to every GNSS stamp [s]; default 0.0
      time_offset: 0.0
      # added to the GNSS velocities' stamps besides gnss.time_offset: where the receiver's
      #   velocity is valid against its position (a velocity from the backward difference of 4 Hz
      #   positions: -0.125) [s]; default 0.0
      vel_time_offset: 0.0
      # floor of the N, E, D one-sigma of a fix: a receiver's stated sigma is raised to it (an RTK
      #   receiver's millimetres are not its accuracy); a sigma stated too small is the adaptive
      #   noise's to raise (filter.adaptive_window) [m]; default [0.005, 0.005, 0.01]
      pos_std_min: [0.005, 0.005, 0.01]
      # floor of the N, E, D one-sigma of a GNSS velocity [m/s]; default [0.02, 0.02, 0.02]
      vel_std_min: [0.02, 0.02, 0.02]
      # random walk of the receiver's own position error, N, E, D (its slow wander: multipath,
      #   atmosphere, a float solution), as position process noise: the filter and the smoother
      #   follow the receiver's local fixes instead of averaging them over minutes, and the
      #   position sigmas grow by it in an outage. 0: white fix errors only (the paper). A
      #   post-processing setting: ins-gnss-fusion gnss-drift measures it from a recording's own
      #   fixes and velocities [m/sqrt(s)]; default [0.0, 0.0, 0.0]
      pos_rw: [0.0, 0.0, 0.0]
    filter:
      # the estimator: 'ekf' (the paper's error-state EKF) or 'ukf' (the error-state sigma-point
      #   filter of the same 21 states: cubature points through the mechanization and the
      #   measurement models, core/ukf.py); default ekf
      type: ekf
      # covariance propagation interval (0: every IMU sample); 10 samples at 200 Hz, 5 at 100 Hz
      #   [s]; default 0.05
      cov_interval: 0.05
      # IMU history kept to apply late fixes [s]; default 2.0
      history: 2.0
      # IMU interval counted as a gap [s]; default 0.1
      max_imu_gap: 0.1
      # over an IMU gap (an interval above max_imu_gap) the motion was not measured: the velocity
      #   variance grows by (this x gap)^2 and the position's by (this x gap^2 / 2)^2 (a car's
      #   manoeuvre) [m/s^2]; default 2.0
      gap_accel_std: 2.0
      # over an IMU gap the attitude variance grows by (this x gap)^2 (the turn rate not measured)
      #   [rad/s]; default 0.2
      gap_rate_std: 0.2
      # an IMU gap longer than this ends the solution: the filter is re-initialized from the GNSS
      #   (auto-initialization, whatever initial_state.mode says: the stated state was the start's)
      #   [s]; default 5.0
      reinit_gap: 5.0
      # a solution the consistency monitor (ins_gnss_fusion.health) judges an ERROR for this long
      #   is ended and the filter re-initialized from the GNSS (auto-initialization; at most once a
      #   minute); 0 (the default, until it is tried on more drives): never, the diagnostics say so
      #   [s]; default 0.0
      reinit_inconsistent: 0.0
      # chi-square gate of each 3-dof innovation; 0 disables the gate; default 0.9999
      gate_probability: 0.9999
      # after this long of consecutive gate rejections of one kind (GNSS position or velocity, or
      #   the ZUPT within one standstill), inflate its states' covariance by the innovation and
      #   apply it (re-anchor; counted as forced) [s]; default 5.0
      gate_reset_time: 5.0
      # a refused GNSS kind whose innovation stepped between two fixes by more than the INS can
      #   drift in that time is a GNSS jump: it is refused (not forced) until a fix fits again or
      #   for at most this long, then re-anchored as after gate_reset_time [s]; default 10.0
      jump_time: 10.0
      # a step of the GNSS position smaller than this is never a jump (it is a drift, or a noise
      #   figure stated too small) [m]; default 1.0
      jump_min: 1.0
      # time constant of each GNSS kind's running mean of its normalized innovation (NIS per degree
      #   of freedom, with the stated covariance); the kind's covariance is scaled by that mean,
      #   within adaptive_min and adaptive_max (covariance matching: a receiver that states 1 cm
      #   and is off by 10 cm is weighted as a 10 cm one, not refused); 0: off [s]; default 20.0
      adaptive_window: 0.0
      # smallest factor the adaptive noise puts on a measurement covariance (half its sigma): a
      #   receiver whose innovations hold less than its stated variance (an RTK error that is
      #   mostly slow, or a sigma stated too large) is believed that much more, once 20 of its
      #   innovations say so; 1: never below the stated; default 0.25
      adaptive_min: 0.25
      # largest factor the adaptive noise puts on a measurement covariance (10x its sigma); at
      #   least 1; default 100.0
      adaptive_max: 100.0
      # a GNSS fix the gate refuses whose step from the receiver's previous fix agrees with the
      #   receiver's own velocity (the INS drifted, not the receiver) is applied at once, its
      #   position states inflated by the innovation; false: only after gate_reset_time of
      #   refusals; default true
      gate_believes_receiver: false
      # estimate the IMU clock's time offset against GNSS time and its drift as two more filter
      #   states (beyond the paper): what is left after imu.time_offset and imu.time_drift, e.g. a
      #   driver's latency; default true
      clock_states: false
      # prior one-sigma of that offset [s]; default 0.1
      clock_offset_std: 0.1
      # prior one-sigma of its drift (300 ppm) [s/s]; default 0.0003
      clock_drift_std: 0.0003
      # random walk of the offset (a latency that wanders) [s/sqrt(s)]; default 0.0002
      clock_offset_rw: 0.0002
      # random walk of its drift [s/s/sqrt(s)]; default 1.0e-07
      clock_drift_rw: 1.0e-07
