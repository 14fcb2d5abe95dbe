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
  ``SetParametersResult(successful=False, reason=<the validator's message>)``.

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


def install_validation(node, table=config.PARAMETERS, validator=config.validate,
                       on_change=None):
    """Refuse invalid parameter changes; call ``on_change`` after a valid one.

    ``on_change(validated)`` gets the validated parameters.
    """
    from rcl_interfaces.msg import SetParametersResult

    by_name = {p.name: p for p in table}

    def check(changes):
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
