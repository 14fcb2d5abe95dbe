"""What a tune may change: the settings a recording can tell, and their ranges.

Each :class:`Knob` is one search dimension: a factor on a setting's starting value (the
noise figures, the sigmas and floors: each vector scaled as a whole, so ratios between its
axes stay those of the starting file) or a value of its own (the adaptive gate's window and
miss probability, a timing offset). :func:`search_space` chooses them from the starting
parameters: the IMU's white noise (ARW, VRW) and bias instability (Gauss-Markov sigmas) of
gyros and accelerometers, the GNSS sigma floors, the adaptive noise's window and the gate's
probability, the NHC's sigma when the NHC is on, the wheel speed's when the wheel is, and
the IMU time offset and the velocity's validity time where the starting files leave them
unset (``calibrate`` writes them only when it determined them). A starting value of 0 (a
floor or an aid's sigma off) cannot be scaled and is left out.
"""
from dataclasses import dataclass

import numpy as np

from .. import config

#: the IMU noise and bias-instability figures, scaled
IMU_KNOBS = (("imu.gyro_arw", 0.1, 10.0), ("imu.accel_vrw", 0.1, 10.0),
             ("imu.gyro_gm_std", 0.1, 10.0), ("imu.accel_gm_std", 0.1, 10.0))
#: the GNSS sigma floors, scaled
FLOOR_KNOBS = (("gnss.pos_std_min", 0.2, 20.0), ("gnss.vel_std_min", 0.2, 20.0))
#: a timing offset tuned where the starting files do not set it: (name, low, high) s
TIMING_KNOBS = (("imu.time_offset", -0.5, 0.5), ("gnss.vel_time_offset", -0.3, 0.1))


@dataclass(frozen=True)
class Knob:
    """One search dimension: a factor on a parameter's ``base`` or its value."""

    name: str
    low: float
    high: float
    base: object                # the starting value (the factor 1, or the value)
    scale: bool = True
    log: bool = True

    @property
    def label(self):
        """The trial parameter's name (``imu.gyro_arw x``, ``filter.adaptive_window``)."""
        return f"{self.name} x" if self.scale else self.name

    @property
    def start(self):
        """The search value of the starting setting."""
        if not self.scale:
            return float(self.base)
        return 1.0

    def value(self, x):
        """The parameter's value for the search value ``x``."""
        if not self.scale:
            return float(x)
        if np.ndim(self.base):
            return [float(v) * float(x) for v in self.base]
        return float(self.base) * float(x)


class GateMiss(Knob):
    """The gate's probability, searched as its miss probability 1 - p on a log scale."""

    @property
    def start(self):
        return 1.0 - float(self.base)

    def value(self, x):
        return 1.0 - float(x)

    @property
    def label(self):
        return "filter.gate_probability (1 - p)"


def _positive(v):
    return bool(np.all(np.asarray(v, dtype=float) > 0))


def search_space(values, user_keys=()):
    """The knobs for the starting node parameters ``values``.

    ``user_keys``: the names the starting files set (a timing offset not among them is
    tuned).
    """
    params = config.validate(values)
    knobs = []
    for name, low, high in IMU_KNOBS + FLOOR_KNOBS:
        if _positive(params[name]):
            knobs.append(Knob(name, low, high, list(params[name])))
    window = float(params["filter.adaptive_window"])
    knobs.append(Knob("filter.adaptive_window", 2.0, 100.0, window if window > 0 else 20.0,
                      scale=False))
    gate = float(params["filter.gate_probability"])
    if gate > 0:
        knobs.append(GateMiss("filter.gate_probability", 1e-6, 1e-2, gate, scale=False))
    if params["aids.nhc"] and _positive(params["aids.nhc_std"]):
        knobs.append(Knob("aids.nhc_std", 0.2, 5.0, list(params["aids.nhc_std"])))
    if params["wheel.enabled"]:
        knobs.append(Knob("wheel.speed_std", 0.2, 5.0, float(params["wheel.speed_std"])))
    for name, low, high in TIMING_KNOBS:
        if name not in user_keys:
            knobs.append(Knob(name, low, high, float(params[name]), scale=False, log=False))
    return knobs


def start_point(knobs):
    """The search values of the starting settings (the first trial), by label."""
    return {k.label: min(max(k.start, k.low), k.high) for k in knobs}


def suggest(trial, knobs):
    """The parameter values of an optuna ``trial`` over ``knobs`` (name -> value)."""
    return {k.name: k.value(trial.suggest_float(k.label, k.low, k.high, log=k.log))
            for k in knobs}


def overrides_of(point, knobs):
    """The parameter values of a search ``point`` (label -> search value)."""
    return {k.name: k.value(point[k.label]) for k in knobs}
