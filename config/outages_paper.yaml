# The GNSS outages of the paper's experiment (Al Bitar & Gavrilov 2019, Fig. 7 and 8 and the
# table of a(x) at T_OFF = 10 ... 60 s): seven simulated outages of 60 s each, one every
# 150 s from 200 s after the first IMU sample; GNSS is on for 90 s between two outages.
#
# time_reference: what the starts count from.
#   first_imu  seconds after the first IMU sample (as here)
#   absolute   the data's own time base (GPS time of week for Turin), like the message stamps
# Each outage withholds GNSS over [start, start + duration); outages must not overlap.
# Loaded by ins_gnss_fusion.data.outages.load_outages; the outage injector takes the same
# schedule as parameters outage_starts, outage_durations and time_reference.
time_reference: first_imu
outages:                        # start and duration in seconds
  - {start: 200.0, duration: 60.0}     # 1: 200 .. 260 s
  - {start: 350.0, duration: 60.0}     # 2: 350 .. 410 s
  - {start: 500.0, duration: 60.0}     # 3: 500 .. 560 s
  - {start: 650.0, duration: 60.0}     # 4: 650 .. 710 s
  - {start: 800.0, duration: 60.0}     # 5: 800 .. 860 s
  - {start: 950.0, duration: 60.0}     # 6: 950 .. 1010 s
  - {start: 1100.0, duration: 60.0}    # 7: 1100 .. 1160 s (the drive lasts about 1259 s)
