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
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="ins_gnss_fusion_replay_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>20000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
