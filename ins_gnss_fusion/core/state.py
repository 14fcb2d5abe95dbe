"""Named slices of the paper's 21-state error and 18-element process noise vectors.

Error state ``dx = [dq, dr, dv, b_rrw, b_gd, b_accrw, b_ad]`` (the paper's eq. (14)):

``ATT``
    ``dq``, the vector part of the multiplicative quaternion error ``dqbar = q (x) qhat^-1``
    (true attitude times the inverse of the estimate). With ``q`` representing C_n^b this is
    a small rotation of the body frame: ``C_n^b = (I - 2 [dq x]) Chat_n^b``; ``2 dq`` is the
    body-frame rotation-angle error (rad). Dimensionless (half-angle).
``POS``
    position error ``P - Phat`` expressed in metres north, east, down. The paper's
    ``dP = [dlat, dlon, dh]`` maps to it by the diagonal scaling
    ``dr = T dP, T = diag(M + h, (N + h) cos(lat), -1)``: a change of coordinates of the
    state, so the filter is the same filter (``F_r = T F_P T^-1 + dT/dt T^-1``,
    ``H_r = H_P T^-1``, ``P_r = T P_P T^T``). Metres keep the covariance well conditioned
    (position variances in rad^2 would be about 1e-14).
``VEL``
    NED velocity error ``v - vhat`` (m/s).
``BG_RW``, ``BG_GM``
    gyro bias errors: random walk ``b_rrw`` and Gauss-Markov ``b_gd`` (rad/s).
``BA_RW``, ``BA_GM``
    accelerometer bias errors: random walk ``b_accrw`` and Gauss-Markov ``b_ad`` (m/s^2).

As in the paper, the four bias states are the errors of the estimated constant drifts: the
total gyro bias error is ``b_rrw + b_gd``, the accelerometer one ``b_accrw + b_ad``. After a
correction both are added to the total bias estimates and the error state resets to zero.

Noise ``W = [W_arw, W_rrw, W_gd, W_vrw, W_accrw, W_ad]`` (18): the slices ``N_*``.
"""

ATT = slice(0, 3)
POS = slice(3, 6)
VEL = slice(6, 9)
BG_RW = slice(9, 12)
BG_GM = slice(12, 15)
BA_RW = slice(15, 18)
BA_GM = slice(18, 21)
N_STATES = 21

N_ARW = slice(0, 3)
N_RRW = slice(3, 6)
N_GD = slice(6, 9)
N_VRW = slice(9, 12)
N_ACCRW = slice(12, 15)
N_AD = slice(15, 18)
N_NOISE = 18

#: names of the 21 states, in order, for reports and diagnostics
STATE_NAMES = tuple(
    f"{block}_{axis}"
    for block, axes in (("dq", "xyz"), ("dr", "ned"), ("dv", "ned"), ("bg_rw", "xyz"),
                        ("bg_gm", "xyz"), ("ba_rw", "xyz"), ("ba_gm", "xyz"))
    for axis in axes
)


# ---------------------------------------------------------------------------------- beyond
#: Optional states after the paper's 21, by name, in this order when present:
#: ``time_offset`` (s), the error of the estimated lag of the IMU's clock behind the GNSS
#: time (the true time of an IMU sample is its stamp plus ``imu.time_offset`` plus this
#: lag), ``time_drift`` (s/s), the error of that lag's rate (the IMU clock's drift), and
#: ``wheel_scale`` (-), the error of the odometer's estimated scale factor (it reads ``1 + k``
#: times the true speed; :mod:`~.odometry`).
TIME_OFFSET = "time_offset"
TIME_DRIFT = "time_drift"
WHEEL_SCALE = "wheel_scale"
EXTRA_STATES = (TIME_OFFSET, TIME_DRIFT, WHEEL_SCALE)


class StateLayout:
    """The error state of one filter: the paper's 21 states, then the optional ones.

    The optional ones are named in ``extras`` (a subsequence of :data:`EXTRA_STATES`).
    """

    def __init__(self, extras=()):
        extras = tuple(extras)
        order = [EXTRA_STATES.index(e) for e in extras if e in EXTRA_STATES]
        if len(order) != len(extras) or order != sorted(set(order)):
            raise ValueError(f"extra states {extras} must be distinct names of "
                             f"{EXTRA_STATES}, in that order")
        self.extras = extras
        self.size = N_STATES + len(extras)
        self._index = {name: N_STATES + i for i, name in enumerate(extras)}
        self.names = STATE_NAMES + extras

    def index(self, name):
        """The index of the optional state ``name``, or None when this layout has none."""
        return self._index.get(name)

    def __eq__(self, other):
        return isinstance(other, StateLayout) and other.extras == self.extras

    def __hash__(self):
        return hash(self.extras)

    def __repr__(self):
        return f"StateLayout({self.extras!r})"


#: the paper's layout: the 21 states, nothing else
PAPER_LAYOUT = StateLayout()
