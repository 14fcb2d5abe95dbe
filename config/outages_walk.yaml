# One 15 s GNSS outage in the walk of bags/walk_0827 (README, "Your own vehicle").
time_reference: first_imu
outages:
  - {start: 60.0, duration: 15.0}
