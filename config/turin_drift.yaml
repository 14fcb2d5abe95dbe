# gnss.pos_rw of bags/turin, measured by ins-gnss-fusion gnss-drift from the receiver's own fixes and velocities
# (no reference). A post-processing setting: give it with --smooth to run or replay (--params).
/**/ins_gnss_fusion:
  ros__parameters:
    gnss:
      pos_rw: [0.294, 0.231, 0.347]
