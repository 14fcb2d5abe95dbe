"""ins_gnss_fusion: loosely coupled SINS/GNSS integration with ROS 2 Jazzy.

An extended Kalman filter after Al Bitar N., Gavrilov A.I., "SINS/SNS integration based on
loosely coupled scheme using extended Kalman filter", Engineering Journal: Science and
Innovation, 2019, no. 4 (doi 10.18698/2308-6033-2019-4-1870): strapdown inertial
mechanization in the local NED frame, GNSS position and velocity differences as
measurements, a 21-state error vector with gyro and accelerometer biases (random walk and
Gauss-Markov parts), closed-loop correction.

Subpackages
-----------
core
    The navigation itself (numpy and scipy only, no ROS). Its docstring fixes the frame,
    naming, unit, quaternion and Euler conventions for the whole package.
data
    Dataset loading (the Turin NaveGo ``.mat`` files), IMU synthesis, bag writing.
ros
    The only place rclpy and the ``*_msgs`` packages are imported: the nodes.
analysis
    Metrics, figures and reports.
cli
    The ``ins-gnss-fusion`` command.
"""

__version__ = "0.1.0"
