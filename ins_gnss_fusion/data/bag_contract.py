"""The bag contract: topics, frames and error of the bags written and read here.

No ROS imports. The topics of a converted bag (docs/interfaces.md), as
:func:`ins_gnss_fusion.data.bag_write.write_bag` writes them:

``/imu/data`` (sensor_msgs/Imu, frame ``base_link``)
    The IMU is the body frame, so its frame is ``base_link``; axes FLU (REP-103/145):
    ``angular_velocity`` the rate w.r.t. inertial space and ``linear_acceleration`` the
    specific force, both ``(x, -y, -z)`` of the core's FRD values. ``orientation_covariance[0]
    = -1`` (no orientation). ``angular_velocity_covariance`` and
    ``linear_acceleration_covariance``: the variance of the white noise of one sample (for
    the dataset ``diag(arw^2 * rate)`` and ``diag(vrw^2 * rate)``, the noise density squared
    over the sample interval), in FLU.
``/gnss/fix_raw`` (sensor_msgs/NavSatFix, frame ``gnss_link``)
    Latitude and longitude in degrees, ``altitude`` the ellipsoidal height (m), the fix's
    status (``STATUS_FIX`` for the dataset), service ``SERVICE_GPS``; ``position_covariance``
    ENU m^2, type ``DIAGONAL_KNOWN`` when diagonal (the dataset: the receiver's one-sigma
    N, E, D on the E, N, U diagonal), else ``KNOWN``. The position is the antenna's (lever
    arm in the custom data).
``/gnss/vel_raw`` (geometry_msgs/TwistWithCovarianceStamped, frame ``gnss_link``)
    ``twist.linear`` is the GNSS velocity resolved on the **ENU world axes** (not on the
    axes of ``gnss_link``: a GNSS receiver measures velocity w.r.t. the Earth in local
    level axes, as ``navsat_transform`` consumers expect); ``angular`` zero. Covariance 6 x 6
    row-major: the ENU velocity covariance in the linear block, :data:`UNMEASURED_VARIANCE`
    on the angular diagonal (not measured).
``/ground_truth/odometry`` (nav_msgs/Odometry, ``map`` -> ``base_link``)
    Pose of base_link in ``map``: the ENU tangent plane at the **datum** (for the dataset the first
    reference point, in the custom data), position from
    :func:`ins_gnss_fusion.core.earth.llh_to_enu`, the orientation of the FLU body resolved on the
    map's axes (the ENU axes *at the datum*: ``R = T N C_b^n D`` with ``N = C_n^n0``, as the fusion
    node publishes it; :mod:`ins_gnss_fusion.frames`). Twist in base_link (FLU): the velocity
    ``C_n^b v_n`` and the rate of base_link w.r.t. the map (finite differences of the orientation).
    Covariances zero (truth).
``/ground_truth/fix`` (sensor_msgs/NavSatFix, frame ``base_link``)
    The true position of base_link; covariance type ``UNKNOWN`` (zeros).
``/wheel/odometry`` (nav_msgs/Odometry, ``odom`` -> ``base_link``), optional
    A wheel odometer, as a robot's base driver publishes it: ``twist.twist.linear.x`` the
    forward speed (m/s) and ``twist.twist.angular.z`` the yaw rate (rad/s, about up), both in
    ``base_link`` (FLU); the pose is not used (identity). ``twist.covariance[0]`` and
    ``[35]`` the variances of that speed and yaw rate, zeros when the odometer gives none (the
    node's ``wheel.speed_std`` and ``wheel.yaw_rate_std`` then apply). The fusion node's
    ``wheel/odometry`` input, fused with ``wheel.enabled``.

Stamps, log times, bytes
------------------------
Header stamps are the data's own time base, GPS time of week for Turin (about 138001 s),
*not* shifted to Unix time (:mod:`ins_gnss_fusion.stamps`). Every message's log time (the
bag's timestamp) is its header stamp in nanoseconds, so the bag's order is the stamp order
(at equal stamps: velocity, fix, IMU, truth odometry, truth fix). Each message is rosbags'
CDR padded with zeros to a multiple of 4 bytes, the form the rmw delivers (a raw
subscription hands back the payload padded so): a bag played and recorded again is then
byte-identical. The bag's ``metadata.yaml`` ``custom_data`` (rosbag2 >= version 6) says how
the bag was made: keys ``ins_gnss_fusion.*`` (``data.bag_write.CUSTOM_KEYS``).

Storage: MCAP with zstd-compressed chunks (rosbags ``CompressionMode.STORAGE``; the
``metadata.yaml`` then reads ``compression_mode: ''`` as ``ros2 bag`` writes it for
storage-level compression), or sqlite3 on request (uncompressed).
"""

__all__ = ["BagError", "TOPIC_IMU", "TOPIC_FIX", "TOPIC_VEL", "TOPIC_TRUTH_ODOM",
           "TOPIC_TRUTH_FIX", "TOPIC_WHEEL", "ODOM_FRAME", "IMU_FRAME", "GNSS_FRAME",
           "MAP_FRAME", "BASE_FRAME",
           "UNMEASURED_VARIANCE"]

TOPIC_IMU = "/imu/data"
TOPIC_FIX = "/gnss/fix_raw"
TOPIC_VEL = "/gnss/vel_raw"
TOPIC_TRUTH_ODOM = "/ground_truth/odometry"
TOPIC_TRUTH_FIX = "/ground_truth/fix"
TOPIC_WHEEL = "/wheel/odometry"

IMU_FRAME = "base_link"
GNSS_FRAME = "gnss_link"
MAP_FRAME = "map"
BASE_FRAME = "base_link"
ODOM_FRAME = "odom"

#: Variance put on the (unmeasured) angular part of the GNSS twist covariance.
UNMEASURED_VARIANCE = 1.0e6


class BagError(ValueError):
    """A bag cannot be written or read as asked; the message is one line."""
