"""Navigation core of ins_gnss_fusion: numpy and scipy only, no ROS.

Conventions, fixed once for the whole package
---------------------------------------------
Frames (one letter each):
    i  inertial, e  Earth-fixed (ECEF, WGS-84), n  local navigation frame
    north-east-down (NED), b  body of the IMU: x forward, y right, z down (FRD).
    ENU and FLU appear only at the ROS edge (``ins_gnss_fusion.ros``).
Names:
    ``vec_a`` is a vector resolved in frame a (``omega_ib_b``: rate of b w.r.t. i, in b).
    ``mat_ab`` projects a vector from frame b to frame a (``mat_nb`` = C_b^n).
Units:
    SI everywhere: metres, seconds, radians, m/s, m/s^2, rad/s. Latitude and longitude
    are radians, height is ellipsoidal (m). Degrees never appear below this package.
Quaternions (the paper's convention, after Crassidis and Junkins):
    ``q = [q1, q2, q3, q4]``, vector part first, scalar ``q4`` last. ``q`` represents the
    attitude matrix C_n^b (NED to body), ``A(q) = (q4^2 - |q|^2) I + 2 q q^T - 2 q4 [q x]``,
    and the product ``quat_mult(p, q)`` is defined so that ``A(p (x) q) = A(p) A(q)``.
Euler angles:
    roll, pitch, yaw of the body w.r.t. NED in ZYX order (yaw first).
Shapes:
    functions accept one point (``(3,)``, scalars) or n points (``(n, 3)``, ``(n,)``) alike
    where their docstring says so; the last axis holds vector components.
Time:
    float seconds in the data's own time base (GPS time of week for Turin).
"""
