"""The fusion engine: the one object the offline run and the ROS node both drive.

:class:`FusionEngine` takes IMU samples and measurements (body FRD, NED, seconds, as the
core wants them) in arrival order and does everything between them and a solution:

* the sort window (:class:`~ins_gnss_fusion.core.input_order.SortWindow`, ``sort_window`` s):
  inputs released in stamp order, measurements before the IMU at equal stamps, the GNSS's at
  their stamp less the IMU clock's offset the clock states estimate (no rewind for them);
* restarts (:class:`~ins_gnss_fusion.core.input_order.RestartDetector`): IMU stamps more than
  RESTART_BACKWARDS s older than the newest, RESTART_CONFIRM of them in a row, mean the
  source restarted (a bag loop); what is held is processed, the filter is reset and
  initializes again. A stray old stamp (the old timeline goes on) is refused as going
  backwards;
* initialization: ``initial_state.mode: auto`` through
  :class:`~ins_gnss_fusion.core.initialization.AutoInitializer` (the IMU samples it kept
  after its stamp are replayed into the filter), ``parameters`` from the stated state, or
  :meth:`FusionEngine.start` with a state the caller has (the paper's run from the truth);
* the filter: :class:`~ins_gnss_fusion.core.sequencer.TimeOrderedFilter` around
  :class:`~ins_gnss_fusion.core.error_state_ekf.ErrorStateEkf`;
* the vehicle's own conventions, before anything else: the IMU time offset
  (``imu.time_offset``, added to the IMU stamps) and mounting (``imu.mount_rpy``: the samples
  rotated into the vehicle frame), the GNSS time offset (``gnss.time_offset``) and the floor of
  the GNSS sigmas (``gnss.pos_std_min``, ``gnss.vel_std_min``: a stated variance below the
  floor is raised to it); repeated IMU samples (every value equal to the previous sample's:
  a logger's sample-and-hold) are counted and used as they are (a zero-order hold); samples
  at the stated full scale (``imu.gyro_range``, ``imu.accel_range``) are saturated, refused
  and so bridged as a gap; samples missing in stamp gaps (dropped by a queue or a driver) are
  counted against the measured interval (:class:`MissingSamples`);
* land-vehicle aids (:mod:`ins_gnss_fusion.core.aids`, ``aids.*``): ZUPT, ZARU and NHC
  measurements generated from the IMU stream (and the GNSS speed as the standstill witness),
  applied at their stamps like any measurement; the wheel odometry
  (:mod:`ins_gnss_fusion.core.odometry`, ``wheel.*``), its stamps moved by ``wheel.time_offset``;
* outputs: ``on_output(t)`` at the IMU stamps :class:`~ins_gnss_fusion.solution.OutputClock`
  chooses, when the filter state is at that stamp; :func:`solution_row` makes the row;
* consistency: :attr:`FusionEngine.health` (:class:`~ins_gnss_fusion.health.Consistency`)
  sees every update of the filter running and judges the last 20 s (new at each start).

Statistics survive resets (:attr:`FusionEngine.stats` folds the filters' counts;
:attr:`FusionEngine.counts` holds the engine's own). No ROS here.
"""
import bisect
import collections
import dataclasses
import math

import numpy as np

from .config import FusionParams
from .fusion_run import push_imu_run
from .core.aids import LandVehicleAids
from .core.attitude import mount_matrix
from .core.error_state_ekf import ErrorStateEkf
from .core.estimator import solution_row, solution_rows  # noqa: F401 (the API)
from .core.initialization import auto_initializer, from_parameters
from .core.measurements import GnssPosition, GnssVelocity
from .core.odometry import WheelSpeed, WheelYawRate, odometry_measurements
from .core.input_order import IMU, MEASUREMENT, MissingSamples, RestartDetector, SortWindow
from .core.sequencer import FilterStats, TimeOrderedFilter
from .core.ukf import ErrorStateUkf
from .health import ERROR, Consistency
from .solution import GNSS_ON_WINDOW, OutputClock

#: GNSS measurements refused in a row as ahead of the IMU by more than the history, all by
#: the same lead (within RESYNC_SPREAD s: the IMU went on at their pace, it did not stall),
#: that re-synchronize the IMU's clock to the GNSS (a driver restarted on another clock)
RESYNC_RUN = 20
RESYNC_SPREAD = 0.3
#: a source that restarts within this many s of where the parameters' initial state was
#: taken (``init.t0`` or the first IMU stamp) starts from it again (a bag played in a loop);
#: elsewhere (a driver restarted mid-drive) it is auto-initialized
RESTART_AT_T0 = 1.0
#: s of stamps between two re-initializations for an inconsistent solution, at least
INCONSISTENT_REINIT_EVERY = 60.0
#: measurements held before the first IMU sample of a filter started from the parameters
#: (the oldest beyond refused as before the initial state)
HOLD_BEFORE_IMU = 64
#: the count of :class:`MissingSamples` in :attr:`FusionEngine.counts`
MISSING_KEY = "imu missing samples (stamp gaps)"


class FusionEngine:
    """Sort window, initialization, filter and output clock (module docstring).

    Parameters
    ----------
    params : FusionParams
    on_output : ``callable(t, stamp)`` called for each solution epoch (read :attr:`filter`);
        ``stamp`` is what was given with that IMU sample (None when nothing was).
    on_restart : ``callable(why)`` called when the source restarted or the filter is
        re-initialized (after a long IMU gap).
    on_initialized : ``callable(t0, status)`` called when the auto-initializer is ready.
    output_rate : Hz of the outputs (default: the ``output_rate`` parameter).
    record : let the estimator keep its step record (for a smoother).
    on_update : ``callable(t, measurements, outcomes)`` called after every update of every
        filter this engine runs (:class:`~ins_gnss_fusion.core.sequencer.TimeOrderedFilter`).
    estimator : ``callable(config, t0, nav, P0, record)`` that makes the estimator (default:
        the class of ``filter.type``, :func:`estimator_class`).
    """

    def __init__(self, params: FusionParams, on_output=None, output_rate=None, record=False,
                 on_restart=None, on_initialized=None, on_update=None, estimator=None):
        self.on_output = on_output
        self.on_restart = on_restart
        self.on_initialized = on_initialized
        self.on_update = on_update
        self.estimator = estimator
        self._stamp = None
        self.record = record
        self.counts = {}
        self._folded = FilterStats()
        self._inconsistent_reinit_t = -math.inf
        self._resync = 0.0              # s added to the IMU stamps by clock re-synchronizations
        self._param_t0 = None           # where the parameters' initial state was first taken
        self._leads = collections.deque(maxlen=RESYNC_RUN)   # GNSS - newest IMU, when taken
        self._window = SortWindow(params.node.sort_window, self._release, self._clock_offset)
        self.configure(params, output_rate)
        self._forget_inputs()
        self.reset()

    # ------------------------------------------------------------------ set-up
    def configure(self, params: FusionParams, output_rate=None):
        """New parameters: the window and the output rate at once, the rest later.

        The rest at the next (re-)initialization.
        """
        self.params = params
        self._gnss = params.gnss
        self._imu_offset = float(params["imu.time_offset"])
        self._imu_drift = float(params["imu.time_drift"])
        self._imu_epoch = float(params["imu.time_epoch"]) or None
        self._reinit_gap = float(params["filter.reinit_gap"])
        self._reinit_inconsistent = float(params["filter.reinit_inconsistent"])
        w_max, f_max = float(params["imu.gyro_range"]), float(params["imu.accel_range"])
        self._ranges = None if not (w_max or f_max) else (w_max or math.inf, f_max or math.inf)
        self._history = params.filter.ordering.history
        mount = params.mount
        self._mount = None if np.allclose(mount, np.eye(3), rtol=0.0, atol=1e-15) \
            else mount.tolist()
        self._wheel = params.wheel
        self._wheel_frame = mount_matrix(params.aids.nhc_mount_rpy, "frd")
        self._floors = {GnssPosition: np.square(self._gnss.pos_std_min),
                        GnssVelocity: np.square(self._gnss.vel_std_min)}
        rate = float(output_rate or params.node.output_rate)
        if getattr(self, "_output_clock", None) is not None and rate != self._output_rate:
            self._output_clock = OutputClock(rate)
        self._output_rate = rate
        if params.node.sort_window != self._window.window:
            self._window.resize(params.node.sort_window)

    def reset(self, auto=None):
        """Forget the filter; the next inputs initialize it again.

        As at start-up; ``auto`` True: by auto-initialization whatever the mode.
        """
        if getattr(self, "filter", None) is not None:
            self._folded = self._folded.merged(self.filter.stats)
        self.filter = None
        self.health = Consistency()
        self._error_since = None       # stamp since which the health says ERROR
        self._ahead = (0, 0.0)         # GNSS refused in a row as ahead of the IMU, and by
        self._ahead_run = []           # their leads over the newest IMU stamp (s)
        self._output_clock = None
        self.aids = None
        self._rate_sum = [0.0, 0.0, 0.0, 0.0]
        init = self.params.init
        self._auto = init.mode == "auto" if auto is None else auto
        self.initializer = None
        if self._auto:
            self.initializer = auto_initializer(init, self.params.imu, self._gnss.lever_arm_b,
                                                keep=self.params.filter.ordering.history)
        elif init.t0 is not None:
            _, nav, P0 = from_parameters(init, self.params.imu)
            self._param_t0 = init.t0
            self.start(init.t0, nav, P0)

    def start(self, t0, nav, P0):
        """Start the filter at ``t0`` from ``nav`` (NavState) and ``P0`` (21 x 21)."""
        self.health = Consistency()
        self._error_since = None
        self.filter = new_filter(self.params, t0, nav, P0, self.record, self._on_step,
                                 self._on_update, self.estimator)
        aids = self.params.aids
        self.aids = LandVehicleAids(aids, nav.gyro_bias) if aids.any else None
        self.initializer = None
        self._output_clock = OutputClock(self._output_rate)
        self._rate_sum = [0.0, 0.0, 0.0, 0.0]

    def _on_update(self, t, measurements, outcomes):
        self.health(t, measurements, outcomes)
        if self._reinit_inconsistent:
            if self.health.verdict()[0] != ERROR:
                self._error_since = None
            elif self._error_since is None:
                self._error_since = t
        if self.on_update is not None:
            self.on_update(t, measurements, outcomes)

    # ------------------------------------------------------------------ inputs
    def push_imu(self, t, gyro, accel, stamp=None):
        """One raw sample (rad/s, m/s^2, FRD), ``gyro`` and ``accel`` as tuples or lists.

        ``stamp`` (any value, e.g. the message's own (sec, nanosec)) is handed back with the
        output at this sample (None is given back when ``imu.time_offset`` moves the stamp).
        """
        if self._imu_offset or self._imu_drift or self._resync:
            t = self._corrected_imu_stamp(t)
            stamp = None
        if not math.isfinite(t):
            # never a timeline's newest stamp, nor the end of a gap (+inf would make every
            # stamp after it a restart, and the filter re-initialize)
            self._count("imu rejected: non-finite stamp")
            return
        sample = self._in_vehicle_axes(gyro, accel)
        if sample is None:
            return
        gyro, accel = sample
        restarts = self._restarts
        step = restarts.step(t)
        if step is not None:
            # the common case: the timeline goes on (or a small step back, which the filter
            # refuses and counts)
            if step > 0.0:
                self._missing.push(step)
            if self._held_back:
                self._release_held_back()
            self._accept_imu(t, gyro, accel, stamp)
            return
        newest = restarts.newest
        restarted, release, strays = restarts.push(t, (t, gyro, accel, stamp))
        if strays:
            self._count("imu rejected: stamp went backwards", len(strays))
        if restarted:
            held_back, self._held_back = self._held_back, []
            # the parameters' initial state again only where it was given for: a bag played
            # again from its start; a driver restarted mid-drive initializes itself
            t0 = self._param_t0
            again = t0 is not None and abs(release[0][0] - t0) <= RESTART_AT_T0
            self.restart(f"IMU stamp went back {newest - release[0][0]:.3f} s: source "
                         "restarted", auto=None if again else True)
            self._restarts.newest = release[-1][0]
            self._held_back = held_back
            self._release_held_back()
        elif release and newest is not None and t > newest:
            self._missing.push(t - newest)
        for item in release:
            self._accept_imu(*item)
        if newest is None and release and self._held_back:
            self._release_held_back()       # (those that waited for this first sample)

    def _in_vehicle_axes(self, gyro, accel):
        """``(gyro, accel)`` rotated by the mount, or None when saturated (counted).

        A sample equal to the one before on every axis is counted as repeated.
        """
        g0, g1, g2 = gyro
        a0, a1, a2 = accel
        if self._ranges is not None:
            w_max, f_max = self._ranges
            if (max(abs(g0), abs(g1), abs(g2)) >= w_max
                    or max(abs(a0), abs(a1), abs(a2)) >= f_max):
                self._count("imu rejected: saturated (at imu.*_range)")
                return None
        m = self._mount
        if m is not None:
            gyro = (m[0][0] * g0 + m[0][1] * g1 + m[0][2] * g2,
                    m[1][0] * g0 + m[1][1] * g1 + m[1][2] * g2,
                    m[2][0] * g0 + m[2][1] * g1 + m[2][2] * g2)
            accel = (m[0][0] * a0 + m[0][1] * a1 + m[0][2] * a2,
                     m[1][0] * a0 + m[1][1] * a1 + m[1][2] * a2,
                     m[2][0] * a0 + m[2][1] * a1 + m[2][2] * a2)
        values = (g0, g1, g2, a0, a1, a2)
        if values == self._last_sample:
            self._count("imu repeated samples")
        self._last_sample = values
        return gyro, accel

    def push_imu_run(self, times, gyros, accels):
        """Samples in stamp order, no stamps of their own: :meth:`push_imu` of each.

        The offline run's path: ``times`` floats, ``gyros`` and ``accels`` sequences of
        3-lists. Plain samples go as blocks (:mod:`~ins_gnss_fusion.fusion_run`): the same
        solution, counts and outputs, in fewer calls.
        """
        push_imu_run(self, times, gyros, accels)

    def _resync_imu_clock(self):
        """The IMU's clock onto the GNSS's, after a run of GNSS all ahead of it alike.

        The last RESYNC_RUN GNSS measurements were refused as ahead of the IMU by more than
        the history. With their leads within RESYNC_SPREAD s of each other the IMU went on
        at their pace on another clock (a driver restarted): its stamps are shifted by the
        lead, less the usual lead of the GNSS when it was taken, and the filter starts
        again on the one timeline, auto-initialized (mid-drive, whatever the mode). A lead
        that grows is an IMU that stalled: no shift.
        """
        run = self._ahead_run[-RESYNC_RUN:]
        if max(run) - min(run) > RESYNC_SPREAD:
            return
        usual = float(np.median(self._leads)) if self._leads else 0.0
        shift = float(np.median(run)) - usual
        self._resync += shift
        self._count("imu clock re-synchronized to the GNSS")
        self.restart(f"the GNSS {np.median(run):.3f} s ahead of the IMU for "
                     f"{len(run)} measurements: IMU clock re-synchronized to the GNSS "
                     f"(its stamps {shift:+.3f} s)", auto=True)
        self._leads.clear()

    def _corrected_imu_stamp(self, t):
        """An IMU stamp on GNSS time.

        Plus ``imu.time_offset``, the clock's drift since ``imu.time_epoch`` (the first
        stamp seen when 0) and the shift of any clock re-synchronization.
        """
        offset = self._imu_offset + self._resync
        if not self._imu_drift:
            return t + offset
        if self._epoch is None and math.isfinite(t):
            self._epoch = self._imu_epoch if self._imu_epoch is not None else t
        return t + offset + self._imu_drift * (t - (self._epoch or 0.0))

    def _release_held_back(self):
        """The measurements held while a restart was undecided, into the sort window.

        On the new timeline after a restart; else refused there as too old, and counted.
        """
        held, self._held_back = self._held_back, []
        for m in held:
            self._window.push(m.t, MEASUREMENT, m, on_clock=_on_gnss_time(m))

    def _accept_imu(self, t, gyro, accel, stamp):
        window = self._window
        if window.window <= 0.0 and not window:     # nothing held: straight through (cheap)
            self._process_imu(t, gyro, accel, stamp)
        else:
            window.push(t, IMU, (t, gyro, accel, stamp))

    def push(self, m):
        """One measurement (a kind of :mod:`ins_gnss_fusion.core.measurements`).

        One stamped more than the IMU history ahead of the newest IMU sample (a clock from the
        future) is refused at once. Before the first IMU sample of a filter started from the
        parameters (a GNSS driver a moment ahead), held until it comes.
        """
        if isinstance(m, (GnssPosition, GnssVelocity)):
            shift = self._gnss.time_offset
            if isinstance(m, GnssVelocity):
                shift += self._gnss.vel_time_offset
            if shift:
                m = dataclasses.replace(m, t=m.t + shift)
            m = _floored(m, self._floors[type(m)])
        elif isinstance(m, (WheelSpeed, WheelYawRate)):
            if not self._wheel.enabled:
                self._count("wheel odometry not used (wheel.enabled false)")
                return
            if self._wheel.time_offset:
                m = dataclasses.replace(m, t=m.t + self._wheel.time_offset)
        restarts = self._restarts
        newest = restarts.newest
        if newest is not None and m.t > newest + self._history:
            self._count(f"{m.kind} rejected: ahead of the IMU by more than the history")
            self._ahead = (self._ahead[0] + 1, m.t - newest)
            self._ahead_run.append(m.t - newest)
            if len(self._ahead_run) >= RESYNC_RUN:
                self._resync_imu_clock()
            return
        if newest is not None:
            self._leads.append(m.t - newest)
        self._ahead, self._ahead_run = (0, 0.0), []
        if self._before_first_imu():
            (held := self._held_back).append(m)     # (the first IMU sample starts the filter)
            if len(held) > HOLD_BEFORE_IMU:
                self._count(f"{held.pop(0).kind} rejected: before the initial state")
            return
        if restarts.behind(m.t):
            # of a new timeline (the source restarting, its first fix before its IMU), or
            # simply too old: decided with the IMU samples that follow
            self._held_back.append(m)
            return
        self._window.push(m.t, MEASUREMENT, m, on_clock=_on_gnss_time(m))

    def _clock_offset(self):
        """The IMU clock's offset as the running filter estimates it (s; 0 without one)."""
        return 0.0 if self.filter is None else self.filter.estimator.time_offset

    def gnss_position(self, t, llh, cov_ned):
        """A GNSS position measurement of this vehicle's antenna.

        llh in rad, m; cov in m^2, NED.
        """
        return GnssPosition(t, llh, cov_ned, self._gnss.lever_arm_b)

    def gnss_velocity(self, t, vel_n, cov_ned):
        """A GNSS velocity measurement of this vehicle's antenna (m/s NED; (m/s)^2)."""
        return GnssVelocity(t, vel_n, cov_ned, self._gnss.lever_arm_b)

    def wheel_measurements(self, t, speed, yaw_rate=None, speed_std=None, yaw_rate_std=None):
        """The measurements of one odometry sample, as a list.

        Its forward speed (m/s), and its yaw rate (rad/s, about the vehicle's down axis)
        with ``wheel.yaw_rate`` when given. The sigmas: the sample's own, or (None) the
        configured ``wheel.*_std``.
        """
        return odometry_measurements(self._wheel, self._wheel_frame, t, speed, yaw_rate,
                                     speed_std, yaw_rate_std)

    def flush(self, final=False):
        """Process everything the sort window holds.

        And count the missing samples of gaps that might yet have been a new rate. What
        waits for the first IMU sample (:meth:`push`) waits on, unless ``final`` (the end
        of the input: then refused and counted).
        """
        self._missing.settle()
        if self._held_back and (final or not self._before_first_imu()):
            self._release_held_back()
        self._window.drain(math.inf)

    def _before_first_imu(self):
        """Whether measurements wait for the first IMU sample to start the filter."""
        return self._restarts.newest is None and self.filter is None and not self._auto

    def restart(self, why="restart", auto=None):
        """The source restarted: finish what is held, reset, initialize again.

        ``auto`` as :meth:`reset`'s (True: auto-initialization whatever the mode).
        """
        self.flush()
        self._count("source restarts")
        if self.on_restart is not None:
            self.on_restart(why)
        self._window.clear()
        self._forget_inputs()
        self.reset(auto)

    def _forget_inputs(self):
        """What the engine knows of the input streams.

        At start-up and after a restart.
        """
        self._restarts = RestartDetector()
        self._held_back = []            # measurements older than the IMU timeline, undecided
        self._gnss_stamps = []          # stamps of the latest GNSS measurements pushed, sorted
        self._last_sample = None        # the previous raw sample, for repeated ones
        self._sample = None             # the sample being processed, for the aids
        self._missing = MissingSamples(lambda n: self._count(MISSING_KEY, n))
        self._epoch = None              # the first IMU stamp, for imu.time_drift
        self._last_output = -math.inf   # the time of the last output

    @property
    def held(self):
        """Inputs waiting in the sort window."""
        return len(self._window)

    @property
    def unsettled(self):
        """Sort window, held-back measurements or an uncounted gap: :meth:`flush`'s work."""
        return bool(len(self._window) or self._missing.pending
                    or (self._held_back and not self._before_first_imu()))

    # ------------------------------------------------------------------ processing
    def _release(self, prio, item):
        if prio == IMU:
            self._process_imu(*item)
        else:
            self._process_measurement(item)

    def _process_imu(self, t, gyro, accel, stamp=None):
        self._stamp = stamp
        filt = self.filter
        if filt is None:
            if self._auto:
                reason = self.initializer.push_imu(t, gyro, accel)
                if reason:
                    self._count("imu rejected: " + reason)
                elif self.initializer.result() is not None:
                    self._start_from_initializer()
                return
            # mode parameters, t0 = the first IMU stamp: this sample only fixes the time
            _, nav, P0 = from_parameters(self.params.init, self.params.imu)
            if self._param_t0 is None:
                self._param_t0 = t
            self.start(t, nav, P0)
            self._output_if_due(t)
            return
        filt_t = filt.t
        if t - filt_t > self._reinit_gap:
            self._reinitialize(t, f"IMU gap of {t - filt_t:.1f} s")
            self._process_imu(t, gyro, accel, stamp)
            return
        if t == filt_t and filt.stats.imu_accepted == 0:
            # the sample at the initial state's own stamp only fixes the time
            self._output_if_due(t)
            return
        since = self._error_since
        if (since is not None and t - since >= self._reinit_inconsistent
                and t - self._inconsistent_reinit_t >= INCONSISTENT_REINIT_EVERY):
            self._inconsistent_reinit_t = t
            self._reinitialize(t, "inconsistent: " + self.health.verdict()[1],
                               "re-initialized: inconsistent")
            self._process_imu(t, gyro, accel, stamp)
            return
        self._sample = (gyro, accel)
        filt.push_imu(t, gyro, accel)

    def _reinitialize(self, t, why, count="re-initialized after an IMU gap"):
        """A new filter after an IMU gap or an inconsistent solution.

        A new filter after an IMU gap too long for the INS to bridge (or a solution
        inconsistent for ``filter.reinit_inconsistent`` s: ``count`` says which).

        The gap runs up to the sample at ``t``; the new filter is auto-initialized from the
        GNSS that follows. The measurements the old one held for the IMU, stamped inside the
        gap, have no IMU to go with: refused, counted; any stamped from ``t`` on go to the
        initializer.
        """
        pending = self.filter.take_pending()
        self._count(count)
        if self.on_restart is not None:
            self.on_restart(why)
        self.reset(auto=True)
        for m in pending:
            if m.t < t:
                self._count(f"{m.kind} rejected: inside an IMU gap")
            else:
                self._process_measurement(m)

    def _process_measurement(self, m):
        if isinstance(m, GnssVelocity) and not self._gnss.use_velocity:
            self._count("velocities not used (gnss.use_velocity false)")
            return
        if self.aids is not None and isinstance(m, GnssVelocity):
            self.aids.push_speed(m.t, math.hypot(m.vel_n[0], m.vel_n[1]))
        if self.filter is None:
            if self.initializer is None:
                self._count(f"{m.kind} rejected: before the initial state")
                return
            self.initializer.push(m)
            if self.initializer.result() is not None:
                self._start_from_initializer()
            return
        arrived_late = None
        if _on_gnss_time(m):
            stamps = self._gnss_stamps          # on GNSS time, as the outputs
            bisect.insort(stamps, m.t)
            if len(stamps) > 64:
                del stamps[:32]
            # onto the filter's (IMU) time with the clock offset estimated now: when the sort
            # window releases it (at its stamp less that offset, before the IMU samples after
            # it on the filter's time), so that the node and the offline run agree
            offset = self._clock_offset()
            if offset:
                arrived_late = m.t < self.filter.t
                m = dataclasses.replace(m, t=m.t - offset)
        if arrived_late is None:
            self.filter.push(m)
        else:
            self.filter.push(m, arrived_late=arrived_late)

    def _start_from_initializer(self):
        init = self.initializer
        t0, nav, P0 = init.result()
        self.start(t0, nav, P0)
        if self.on_initialized is not None:
            self.on_initialized(t0, init.status)
        filt = self.filter
        self._stamp = None
        for t, g, a in init.samples_after(t0):
            self._sample = (g, a)
            filt.push_imu(t, g, a)
            if self.filter is not filt:       # reset by the output (non-finite state)
                return

    def _on_step(self, t, dt):
        if self.aids is not None:
            self._aid_step(t)
        w = self.filter.estimator.rate
        acc = self._rate_sum
        acc[0], acc[1], acc[2], acc[3] = (acc[0] + w[0] * dt, acc[1] + w[1] * dt,
                                          acc[2] + w[2] * dt, acc[3] + dt)
        self._output_if_due(t)

    def _aid_step(self, t):
        """The aids after the sample at ``t`` (``_sample``): take it, take back, apply."""
        aids = self.aids
        est = self.filter.estimator
        g, a = self._sample
        aids.push_imu(t, g, a, est.vel_n, est)
        if (back := aids.take_back()) is not None and self.filter.retract(*back):
            self._count("aids taken back as the vehicle moved off")
        for m in aids.due(t, est):
            self.filter.push(m)

    def _output_if_due(self, t):
        if self._output_clock.due(t) and self.filter.t == t and self.on_output is not None:
            offset = self.filter.estimator.time_offset
            t_out = t + offset
            if t_out <= self._last_output:     # the offset estimate stepped back past a row
                self._count("outputs skipped: clock offset estimate stepped back")
                return
            self._last_output = t_out
            self.on_output(t_out, self._stamp if offset == 0.0 else None)

    # ------------------------------------------------------------------ results
    def mean_rate(self):
        """Mean compensated rate (rad/s, FRD) and its averaging time since the last call."""
        acc = self._rate_sum
        self._rate_sum = [0.0, 0.0, 0.0, 0.0]
        if acc[3] > 0.0:
            return np.array(acc[0:3]) / acc[3], acc[3]
        return np.array(self.filter.estimator.rate), 0.0

    def gnss_on(self, t):
        """Whether the filter was given a GNSS measurement stamped just before ``t``.

        Stamped within GNSS_ON_WINDOW before ``t`` (GNSS time, an output's).
        """
        stamps = self._gnss_stamps
        i = bisect.bisect_right(stamps, t)       # (a measurement may be ahead of the IMU)
        return i > 0 and t - stamps[i - 1] <= GNSS_ON_WINDOW

    @property
    def stats(self) -> FilterStats:
        """The filter statistics of every filter this engine has run."""
        return self._folded if self.filter is None else self._folded.merged(self.filter.stats)

    @property
    def state(self):
        """'running', or 'initializing: <what the initializer waits for>'."""
        if self.filter is not None:
            return "running"
        n, lead = self._ahead
        ahead = ("" if n == 0 else f"; refusing the GNSS: {n} measurements in a row stamped "
                 f"{lead:.1f} s ahead of the IMU (not on one clock: a driver restarted on "
                 f"another? imu.time_offset)")
        if self.initializer is not None:
            return "initializing: " + self.initializer.status + ahead
        return "initializing: waiting for the first IMU sample"

    def _count(self, key, n=1):
        self.counts[key] = self.counts.get(key, 0) + n


def _on_gnss_time(m):
    """Whether the measurement is stamped on GNSS time, which the clock states move."""
    return isinstance(m, (GnssPosition, GnssVelocity))


def _floored(m, floor_var):
    """``m`` with its covariance's diagonal raised to ``floor_var`` where below it."""
    cov = np.asarray(m.cov_ned, dtype=float)
    d = np.diagonal(cov) if cov.shape == (3, 3) else None
    if d is None or not (d < floor_var).any():
        return m
    raise_by = np.maximum(floor_var - d, 0.0)
    if not np.all(np.isfinite(raise_by)):
        return m                    # the measurement's own validation will refuse it
    return dataclasses.replace(m, cov_ned=cov + np.diag(raise_by))


def estimator_class(params: FusionParams):
    """The estimator of ``filter.type``: the paper's EKF, or the sigma-point filter."""
    return ErrorStateUkf if params["filter.type"] == "ukf" else ErrorStateEkf


def new_filter(params: FusionParams, t0, nav, P0, record=False, on_step=None, on_update=None,
               estimator=None):
    """The estimator at ``t0``, in stamp order.

    Made by ``estimator`` (default :func:`estimator_class`) from the NavState ``nav`` and
    the covariance ``P0``.
    """
    f = params.filter
    make = estimator or estimator_class(params)
    return TimeOrderedFilter(make(f.estimator, t0, nav, P0, record=record), f.ordering,
                             on_step=on_step, on_update=on_update)
