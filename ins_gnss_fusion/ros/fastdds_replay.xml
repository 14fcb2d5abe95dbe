<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the processes of `ins-gnss-fusion replay` (set through
  FASTRTPS_DEFAULT_PROFILES_FILE unless the caller already set one).

  A reliable writer repairs a lost sample when its reader answers a heartbeat, and the reader
  hands samples over in order: with the default heartbeat period (3 s), one sample lost on
  the way (measured: about one replay in ten on this 2-core machine) held the GNSS stream of
  the fusion node for 3 s of wall time, which at 30x real time is 90 s of bag time, far
  beyond the node's sort window. Heartbeats every 20 ms bound that stall to tens of
  milliseconds. ROS QoS (reliability, history, depth, durability) still comes from the code.

  A participant announces itself every 3 s by default. A node started after the replay's
  monitor (or its recorder) was seen by it only at the monitor's next announcement: measured
  here, the fusion node's subscription was seen 3.5 s after its start in 4 runs of 5, against
  0.8-1.0 s (the process's own start-up) with announcements every 250 ms. On localhost that
  is a few small datagrams a second per process.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="ins_gnss_fusion_replay_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>250000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="ins_gnss_fusion_replay_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>20000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
