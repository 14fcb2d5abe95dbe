<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ins_gnss_fusion</name>
  <version>0.1.0</version>
  <description>
    Loosely coupled SINS/GNSS integration: an error-state extended Kalman filter after
    Al Bitar and Gavrilov (2019), with ROS 2 nodes (fusion node, GNSS outage injector,
    rosbag2 player and recorder) and an offline command line, evaluated on the Turin
    (Ekinox) dataset.
  </description>
  <maintainer email="maintainers@users.noreply.insgnssfusion.example">ins_gnss_fusion maintainers</maintainer>
  <!-- The code is Apache-2.0. The Turin dataset under bags/turin/ is Copyright (C) 2014
       Rodrigo Gonzalez and distributed under LGPL-3.0-only; see bags/turin/NOTICE.md and
       bags/turin/LICENSE-LGPL-3.0.txt. -->
  <license>Apache-2.0</license>

  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
