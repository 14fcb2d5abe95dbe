# Column map of bags/walk_0827/imu_1730_sf.csv (ins_gnss_fusion.data.imu_csv.ImuColumns.from_dict;
# bags/walk_0827/NOTICE.md). Columns count from 0; the file has no header line.
#   column 0     stamp, s: the Unix-style count of GPST calendar time, the same base as the
#                RTKLIB .pos file (not shifted: offset 0)
#   columns 1-3  specific force x, y, z of the sensor, in g (times g_value, m/s^2)
#   columns 4-6  angular rate x, y, z of the sensor, rad/s
#   columns 7-10 zeros (unused)
# The values stay in the sensor's own axes (gravity reads +1.01 g on z at rest: z points
# up); the mounting is the parameter imu.mount_rpy (ins-gnss-fusion calibrate).
time: {column: 0, unit: s, offset: 0.0}
gyro: {columns: [4, 5, 6], unit: rad/s}
accel: {columns: [1, 2, 3], unit: g}
g_value: 9.80665
header_lines: 0
delimiter: ","
