"""The node's parameters, declared in one place from :data:`ins_gnss_fusion.config.PARAMETERS`.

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
* :func:`yaml_text` writes the documented parameters file; ``config/fusion.yaml`` and
  ``config/outage_injector.yaml`` are its output, regenerated with
  ``python -m ins_gnss_fusion.ros.params --yaml [fusion|outage_injector] > config/...``
  (a test checks the committed files equal the generated ones).
"""
import argparse
import math
import sys
import textwrap
from pathlib import Path

from .. import config

#: The fusion node's name: the top-level key of config/fusion.yaml.
FUSION_NODE_NAME = "ins_gnss_fusion"
#: The project's config directory.
CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"

_YAML_WORDS = {"y", "n", "yes", "no", "on", "off", "true", "false", "null", "nan", "inf"}
_KIND_TEXT = {"float": "float", "int": "integer", "bool": "bool", "str": "string",
              "vec3": "3 floats", "vec9": "9 floats", "floats": "list of floats"}


class ParameterError(ValueError):
    """An invalid parameter value (the message names the parameter)."""


def describe(p: config.Param):
    """One-line description of a parameter: meaning, unit, kind, default."""
    unit = "" if p.unit == "-" else f" [{p.unit}]"
    return f"{p.doc}{unit}; {_KIND_TEXT.get(p.kind, p.kind)}, default {_yaml_value(p.default)}"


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
        out[p.name] = _plain(p, v)
    return out


def _plain(p, v):
    if v is None and p.kind in ("floats", "vec3", "vec9"):
        return [] if p.kind == "floats" else v
    if isinstance(v, (list, tuple)) or hasattr(v, "tolist"):
        return list(v.tolist() if hasattr(v, "tolist") else v)
    return v


#: parameters every rclpy node has, or that rclpy itself reads
ROS_OWN = ("use_sim_time", "start_type_description_service")


def unknown_overrides(node, table):
    """Names given to ``node`` (a parameters file, ``-p``) that ``table`` does not have: a
    misspelt key would otherwise be dropped without a word and its default used."""
    known = {p.name for p in table}
    given = getattr(node, "_parameter_overrides", {}) or {}
    return sorted(n for n in given if n not in known and n not in ROS_OWN
                  and not n.startswith("qos_overrides."))


def read(node, table=config.PARAMETERS, validator=config.validate):
    """Validated parameters of ``node``; raises :class:`ParameterError` on a bad value or
    a parameter the node does not have."""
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
    """Refuse invalid parameter changes; call ``on_change(validated)`` after a valid one."""
    from rcl_interfaces.msg import SetParametersResult

    by_name = {p.name: p for p in table}

    def check(changes):
        merged = values(node, table)
        for prm in changes:
            if prm.name in by_name:
                merged[prm.name] = _plain(by_name[prm.name], prm.value)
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


# ---------------------------------------------------------------------------------- YAML
def _yaml_float(x):
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write {x!r} to a parameters file")
    s = repr(x)
    if "e" in s and "." not in s.split("e")[0]:
        mant, exp = s.split("e")
        s = f"{mant}.0e{exp}"
    if "e" in s:
        mant, exp = s.split("e")
        if exp[0] not in "+-":
            exp = "+" + exp
        s = f"{mant}e{exp}"
    return s


def _yaml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return _yaml_float(v)
    if isinstance(v, str):
        plain = (v.replace("_", "").replace("/", "").isalnum() and not v[0].isdigit()
                 and v.lower() not in _YAML_WORDS)
        return v if plain else "'" + v.replace("'", "''") + "'"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_yaml_value(float(x)) for x in v) + "]"
    raise TypeError(f"no YAML form for {v!r}")


def yaml_text(node_name, table, header, vals=None):
    """A ROS parameters file for ``node_name``: every key of ``table``, commented.

    Dotted names are nested (``initial_state.mode`` -> ``initial_state: {mode: ...}``), the
    form rcl and :func:`ins_gnss_fusion.config.load_params_file` both read. ``vals``
    overrides the defaults written (the comment still gives the default).
    """
    vals = dict(vals or {})
    lines = [f"# {line}".rstrip() for line in header.strip("\n").splitlines()]
    lines += [f"{node_name}:", "  ros__parameters:"]
    current_group = None
    seen_groups = set()
    for p in table:
        parts = p.name.split(".")
        group, key = (parts[0], parts[1]) if len(parts) == 2 else (None, p.name)
        if len(parts) > 2:
            raise ValueError(f"{p.name}: only one level of nesting is supported")
        if group != current_group:
            if group is not None:
                if group in seen_groups:
                    raise ValueError(f"{p.name}: the parameters of '{group}' are not contiguous")
                seen_groups.add(group)
                lines.append(f"    {group}:")
            current_group = group
        indent = "      " if group else "    "
        unit = "" if p.unit == "-" else f" [{p.unit}]"
        lines += textwrap.wrap(f"{p.doc}{unit}; default {_yaml_value(p.default)}", width=99,
                               initial_indent=indent + "# ", subsequent_indent=indent + "#   ",
                               break_long_words=False, break_on_hyphens=False)
        lines.append(f"{indent}{key}: {_yaml_value(vals.get(p.name, p.default))}")
    return "\n".join(lines) + "\n"


FUSION_HEADER = """\
Parameters of the ins_gnss_fusion node (executable fusion_node): every key, its meaning,
unit and default. Generated from ins_gnss_fusion/config.py (PARAMETERS) by
  python -m ins_gnss_fusion.ros.params --yaml fusion > config/fusion.yaml
do not edit by hand (test/test_ros_conversions.py checks it is up to date).
Use: ros2 run ins_gnss_fusion fusion_node --ros-args --params-file config/fusion.yaml
     ins-gnss-fusion run --params config/fusion.yaml   (the offline run reads the same file)
Frames: imu/data in imu_convention axes; the filter works in NED/FRD; outputs are ENU/FLU.
Set at run time (ros2 param set): invalid values are refused with a message. Applied at once:
imu_convention, map_frame, base_frame, publish_tf, output_rate, diagnostics_rate,
sort_window, gnss.pos_std, gnss.vel_std, imu.mount_rpy, imu.time_offset, gnss.time_offset,
gnss.pos_std_min, gnss.vel_std_min; queue_time, gnss_vel_type and gnss.use_velocity at the
next start of the node; the others at the next (re-)initialization of the filter."""


def fusion_yaml():
    """The text of ``config/fusion.yaml``."""
    return yaml_text(FUSION_NODE_NAME, config.PARAMETERS, FUSION_HEADER)


TURIN_HEADER = """\
The fusion node's parameters for the paper's experiment (the Turin drive): the Ekinox IMU's
noise figures, calibrated biases and alignment error (bags/turin/NOTICE.md) and the Turin
antenna lever arm; every other key at its default. Generated from
ins_gnss_fusion/data/turin.py (turin_parameters) by
  python -m ins_gnss_fusion.ros.params --yaml turin > config/turin.yaml
do not edit by hand. run, replay and demo apply these values for the Turin data themselves;
the file is for the node started by hand (ros2 run / ros2 launch) on a Turin bag.
For your own IMU start from config/fusion.yaml (generic consumer-MEMS defaults)."""


def turin_yaml():
    """The text of ``config/turin.yaml``."""
    from ..data.turin import turin_parameters
    return yaml_text(FUSION_NODE_NAME, config.PARAMETERS, TURIN_HEADER, turin_parameters())


TURIN_AIDS_HEADER = """\
The fusion node's parameters for the Turin drive with the land-vehicle aids (run --aids):
config/turin.yaml with ZUPT, ZARU and the NHC on, the NHC at the rear axle in the Ekinox's
measured misalignment (ins_gnss_fusion/data/turin.py, TURIN_NHC_*). Generated from
turin_aids_parameters by
  python -m ins_gnss_fusion.ros.params --yaml turin_aids > config/turin_aids.yaml
do not edit by hand. Give it to replay or demo (--params) or to the node by hand."""


def turin_aids_yaml():
    """The text of ``config/turin_aids.yaml``."""
    from ..data.turin import turin_aids_parameters
    return yaml_text(FUSION_NODE_NAME, config.PARAMETERS, TURIN_AIDS_HEADER,
                     turin_aids_parameters())


def injector_yaml():
    """The text of ``config/outage_injector.yaml`` (the paper's schedule)."""
    from ..data.outages import load_outages
    from .outage_injector import INJECTOR_HEADER, NODE_NAME, PARAMETERS

    sched = load_outages(CONFIG_DIR / "outages_paper.yaml")
    vals = {"outage_starts": [float(s) for s in sched.starts],
            "outage_durations": [float(d) for d in sched.durations],
            "time_reference": sched.time_reference}
    return yaml_text(NODE_NAME, PARAMETERS, INJECTOR_HEADER, vals)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m ins_gnss_fusion.ros.params",
                                 description="print a documented parameters file")
    ap.add_argument("--yaml", nargs="?", const="fusion",
                    choices=("fusion", "turin", "turin_aids", "outage_injector"),
                    required=True, help="which file (default: fusion)")
    args = ap.parse_args(argv)
    text = {"fusion": fusion_yaml, "turin": turin_yaml, "turin_aids": turin_aids_yaml,
            "outage_injector": injector_yaml}
    sys.stdout.write(text[args.yaml]())
    return 0


if __name__ == "__main__":
    sys.exit(main())
