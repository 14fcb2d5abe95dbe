# The walk of bags/walk_0827: `ins-gnss-fusion calibrate` of its imported bag, as written
# (it sets init.heading_speed 0.8 m/s itself: a walk never reaches the default 3 m/s at which
# the GNSS course gives the heading). Commands: README, 'Your own vehicle'.
# ins_gnss_fusion parameters calibrated from /tmp/walk/bag
# (ins-gnss-fusion calibrate); SI units, vehicle FRD, angles rad.
# determined: imu.mount_rpy, imu.gyro_bias, imu.accel_bias, imu.gyro_arw, imu.accel_vrw, imu.gyro_turn_on_std, imu.accel_turn_on_std, init.heading_speed, gnss.vel_time_offset
# not determined:
#   imu.mount_rpy yaw: mounting yaw: the specific force follows the GNSS accelerations 0.53 for one (fit 0.64): the IMU does not move with the course, not used; roll and pitch from the level at rest, yaw that of the gravity axis (a right-angle rotation)
#   imu.accel_bias horizontal: accelerometer bias: at one attitude only |f| - g along the vertical is observable (bias and scale factor alike); the horizontal components are indistinguishable from the level
#   imu.gyro_gm_std, imu.gyro_gm_tau: the Allan deviation still falls at the longest tau (4.9 s) on xyz; upper bounds (0.0089, 0.0066, 0.0019) deg/s (IMU axes); defaults kept
#   imu.accel_gm_std, imu.accel_gm_tau: the Allan deviation still falls at the longest tau (4.9 s) on xyz; upper bounds (124, 85, 344) ug (IMU axes); defaults kept
#   imu.gyro_rrw, imu.accel_rrw: bias random walk: not estimated (the recording's standstills are too short); defaults kept
#   imu.gyro_scale, imu.accel_scale: scale factors: not estimated (needs several attitudes or rates); defaults kept
#   gnss.lever_arm: antenna lever arm: not estimated; default kept
#   imu.time_offset: estimate -0.136 s (heading increments against the GNSS course) not written: it assumes the IMU turns with the course, and the mounting yaw was not determined; check it with a replay
# note: gyro bias: the horizontal Earth rate (OMEGA_IE cos(lat)) stays in it; its direction in the sensor frame needs the heading
# note: turn-on sigmas: residual after calibration over 28.9 s at rest (white noise of the mean, bias change between standstills, Earth rate left in the gyro bias, gravity model); horizontal accelerometer: the generic default 0.1 m/s^2 (not observable at one attitude); valid for this recording's power-on
# note: init.heading_speed 0.8 m/s: the GNSS speed stays below the default 3 m/s (at most 1.8 m/s); 10 times the receiver's velocity sigma (0.071 m/s)
# note: aids.nhc: fewer than 100 GNSS velocities faster than 2 m/s: not looked for
# note: gnss.vel_time_offset -0.133 s: the receiver's velocity against its positions' differences, RMS 0.162 m/s at its stamp, 0.093 m/s 0.133 s earlier (406 moving epochs)
/**/ins_gnss_fusion:
  ros__parameters:
    imu_convention: flu
    imu:
      gyro_bias: [0.0013336084693070008, 0.0023533359128485947, -0.003196921376005465]
      accel_bias: [0.0, 0.0, -0.1170114251434011]
      gyro_arw: [0.00023836591114935482, 0.0003212257765506976, 7.595781421535131e-05]
      accel_vrw: [0.0018876017073685928, 0.002614110296695127, 0.0025868889837276235]
      mount_rpy: [-0.029230323216974486, -0.001689351872517119, 2.4691914614775044e-05]
      gyro_turn_on_std: [0.0005268921207615839, 0.0003446119697766379, 0.0005405748570840608]
      accel_turn_on_std: [0.1, 0.1, 0.010940195210869927]
    gnss:
      vel_time_offset: -0.1332
    init:
      heading_speed: 0.8
