"""The node's parameters, declared in one place from the parameter table.

The table is :data:`ins_gnss_fusion.config.PARAMETERS`.

* :func:`declare` declares every parameter of a table (``config.PARAMETERS`` for the fusion
  node) with a ``ParameterDescriptor`` whose description gives the meaning, the unit, the
  expected kind and the default. All are declared with ``dynamic_typing=True``: ROS would
  otherwise refuse ``output_rate: 50`` (an integer) for a double, and an empty list default
  (``datum``) has no type at all; the checking is done by the table's validator, which gives
  one message naming the parameter (a params file's ``datum: []`` reaches the node as an
  unset parameter and means the default, the empty list).
* :func:`read` reads the values into the validator (:func:`ins_gnss_fusion.config.validate`
  -> :class:`~ins_gnss_fusion.config.FusionParams`); a bad value raises
  :class:`ParameterError` with that message. The nodes log it as one error line and exit
  with status 1.
* :func:`install_validation` refuses invalid changes at run time: ``set_parameters`` gets
  ``SetParametersResult(successful=False, reason=<the validator's message>)``. It refuses a
  change of a parameter that only takes effect at start-up (:data:`STARTUP_ONLY`: the
  subscriptions are made then), keeps each parameter's kind (an integer ``25`` given to a
  float parameter is set as ``25.0``), and names the changes that take effect only at the
  next (re-)initialization (:func:`at_reinitialization`) for the node to say so.

The documented parameters files (``config/fusion.yaml`` and the others) are written by
:mod:`ins_gnss_fusion.app.param_files` with :func:`ins_gnss_fusion.config.params_yaml`.
"""
from .. import config

_KIND_TEXT = {"float": "float", "int": "integer", "bool": "bool", "str": "string",
              "vec3": "3 floats", "vec9": "9 floats", "floats": "list of floats"}


class ParameterError(ValueError):
    """An invalid parameter value (the message names the parameter)."""


def describe(p: config.Param):
    """One-line description of a parameter: meaning, unit, kind, default."""
    unit = "" if p.unit == "-" else f" [{p.unit}]"
    return f"{p.doc}{unit}; {_KIND_TEXT.get(p.kind, p.kind)}, default {config.yaml_value(p.default)}"


def declare(node, table=config.PARAMETERS):
    """Declare every parameter of ``table`` on ``node`` (defaults from the table)."""
    from rcl_interfaces.msg import ParameterDescriptor

    for p in table:
        node.declare_parameter(p.name, p.default, ParameterDescriptor(
            description=describe(p), dynamic_typing=True))


def values(node, table=config.PARAMETERS):
    """The node's current values of ``table`` as a plain dict (unset lists -> [])."""
    out = {}
    for p in table:
        v = node.get_parameter(p.name).value
        out[p.name] = _as_python(p, v)
    return out


def _as_python(p, v):
    """A ROS parameter's value as the table's kind wants it.

    Arrays as lists, an unset list as [].
    """
    if v is None and p.kind in ("floats", "vec3", "vec9"):
        return [] if p.kind == "floats" else v
    if isinstance(v, (list, tuple)) or hasattr(v, "tolist"):
        return list(v.tolist() if hasattr(v, "tolist") else v)
    return v


#: parameters every rclpy node has, or that rclpy itself reads
ROS_OWN = ("use_sim_time", "start_type_description_service")


def unknown_overrides(node, table):
    """Names given to ``node`` that ``table`` does not have.

    Given in a parameters file or with ``-p``. A misspelt key would otherwise be dropped
    without a word and its default used.
    """
    known = {p.name for p in table}
    given = getattr(node, "_parameter_overrides", {}) or {}
    return sorted(n for n in given if n not in known and n not in ROS_OWN
                  and not n.startswith("qos_overrides."))


def read(node, table=config.PARAMETERS, validator=config.validate):
    """Validated parameters of ``node``.

    Raises :class:`ParameterError` on a bad value or a parameter the node does not have.
    """
    unknown = unknown_overrides(node, table)
    if unknown:
        raise ParameterError(f"unknown parameter(s): {', '.join(unknown)} (not parameters "
                             f"of {node.get_name()}: a misspelt key?)")
    try:
        return validator(values(node, table))
    except ValueError as exc:
        raise ParameterError(str(exc)) from None


#: the fusion node's parameters that take effect only at start-up: refused at run time
STARTUP_ONLY = ("queue_time", "reliable_inputs", "gnss_vel_type", "gnss.use_velocity")
#: prefixes of the parameters the running filter keeps until the next (re-)initialization
_REINIT_PREFIXES = ("imu.", "filter.", "init.", "initial_state.", "aids.", "standstill.")
#: ... except these, which the engine applies at once
_LIVE = ("imu.time_offset", "imu.time_drift", "imu.time_epoch", "imu.gyro_range",
         "imu.accel_range", "imu.mount_rpy", "filter.reinit_gap")


def at_reinitialization(names):
    """The changed parameters the running filter keeps until it restarts.

    Of the parameter ``names`` changed, those the running filter keeps until the next
    (re-)initialization, sorted.
    """
    return sorted(n for n in names if n.startswith(_REINIT_PREFIXES) and n not in _LIVE)


def _kept_kind(p, prm):
    """``prm`` (an rclpy Parameter) with the kind of the parameter table.

    ``prm`` (an rclpy Parameter) with the table's kind: integers of a float, vec3,
    vec9 or floats parameter as floats; anything else as given.
    """
    from rclpy.parameter import Parameter
    v = prm.value
    if p.kind == "float" and isinstance(v, int) and not isinstance(v, bool):
        return Parameter(prm.name, Parameter.Type.DOUBLE, float(v))
    if p.kind in ("vec3", "vec9", "floats") and prm.type_ == Parameter.Type.INTEGER_ARRAY:
        return Parameter(prm.name, Parameter.Type.DOUBLE_ARRAY, [float(x) for x in v])
    return prm


def install_validation(node, table=config.PARAMETERS, validator=config.validate,
                       on_change=None, startup_only=()):
    """Refuse invalid parameter changes; call ``on_change`` after a valid one.

    ``on_change(validated)`` gets the validated parameters; ``startup_only``: names whose
    change is refused (they take effect only at start-up).
    """
    from rcl_interfaces.msg import SetParametersResult

    by_name = {p.name: p for p in table}
    node.add_pre_set_parameters_callback(
        lambda prms: [_kept_kind(by_name[q.name], q) if q.name in by_name else q
                      for q in prms])

    def check(changes):
        fixed = [prm.name for prm in changes if prm.name in startup_only
                 and _as_python(by_name[prm.name], prm.value) != values(node, table)[prm.name]]
        if fixed:
            return SetParametersResult(successful=False, reason=(
                f"{', '.join(fixed)}: takes effect only at start-up (the subscriptions are "
                f"made then): restart the node with it"))
        merged = values(node, table)
        for prm in changes:
            if prm.name in by_name:
                merged[prm.name] = _as_python(by_name[prm.name], prm.value)
        try:
            validator(merged)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(check)
    if on_change is not None:
        def applied(changes):
            if any(prm.name in by_name for prm in changes):
                on_change(validator(values(node, table)))
        node.add_post_set_parameters_callback(applied)
