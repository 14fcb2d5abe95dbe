"""A ROS 2 parameters file's text: the one writer, for every command and the node.

:func:`params_yaml` writes values (or a whole table of parameters with their meanings) under
the node's key in the ``ros__parameters`` layout; :func:`yaml_value` writes one value so
that rcl and :func:`ins_gnss_fusion.config.load_params_file` read it back alike. Re-exported
by :mod:`ins_gnss_fusion.config`, where the parameters are.

The key written is ``/**/<node name>``: rcl applies a section keyed by the bare name
(``ins_gnss_fusion:``) only to a node of that name in the root namespace, so a file keyed so
is dropped without a word by a node started in a namespace (``-r __ns:=/robot``, a launch
file's ``namespace``). :func:`section_applies` is rcl's rule, for the checks.
"""
import math
import textwrap

import numpy as np

#: the fusion node's name (its section in a parameters file: :func:`section_key`)
NODE_NAME = "ins_gnss_fusion"
_YAML_WORDS = {"y", "n", "yes", "no", "on", "off", "true", "false", "null", "nan", "inf"}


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


def yaml_value(v):
    """One value as YAML text that rcl and :func:`load_params_file` read back alike.

    Floats to their last digit, strings quoted where YAML would read another type.
    """
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return _yaml_float(v)
    if isinstance(v, str):
        plain = (v.replace("_", "").replace("/", "").isalnum() and not v[0].isdigit()
                 and v.lower() not in _YAML_WORDS)
        return v if plain else "'" + v.replace("'", "''") + "'"
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(yaml_value(float(x)) for x in v) + "]"
    raise TypeError(f"no YAML form for {v!r}")


def section_key(node_name=NODE_NAME):
    """The key of a parameters file's section for ``node_name`` in any namespace."""
    return f"/**/{node_name}"


def section_applies(key, fqn):
    """Whether rcl applies a parameters file's section ``key`` to the node ``fqn``.

    ``fqn``: the node's fully qualified name (``/robot/ins_gnss_fusion``). A key without a
    leading ``/`` is taken from the root; ``*`` stands for one name, ``**`` for any number
    of them (none included).
    """
    want, have = _names(key), _names(fqn)

    def match(i, j):
        if i == len(want):
            return j == len(have)
        if want[i] == "**":
            return any(match(i + 1, k) for k in range(j, len(have) + 1))
        return j < len(have) and want[i] in ("*", have[j]) and match(i + 1, j + 1)
    return bool(want) and match(0, 0)


def param_sections(doc):
    """``(key, parameters)`` of each section of a parameters file's mapping, in order.

    A section is a mapping that holds ``ros__parameters``; its key joins the keys above
    it with ``/``, as rcl reads nested namespaces (``robot: {ins_gnss_fusion: ...}`` is
    ``robot/ins_gnss_fusion``).
    """
    def walk(node, path):
        for key, value in node.items():
            if not isinstance(value, dict):
                continue
            here = path + [str(key).strip("/")]
            if "ros__parameters" in value:
                yield "/" + "/".join(p for p in here if p), value["ros__parameters"] or {}
            else:
                yield from walk(value, here)
    return list(walk(doc, [])) if isinstance(doc, dict) else []


def names_node(key, node_name):
    """Whether the section ``key`` is for the node ``node_name`` in some namespace."""
    names = _names(key)
    return bool(names) and names[-1] in (node_name, "*", "**")


def _names(key):
    """The names of a section key or node name, between its ``/``."""
    return [t for t in str(key).split("/") if t]


def params_yaml(values, header=(), node_name=NODE_NAME, table=None):
    """The text of a ROS parameters file for ``node_name`` (the one writer).

    Without ``table``: the ``values`` given (dotted names nested: ``imu.gyro_arw`` ->
    ``imu: gyro_arw: [...]``) under the comment lines ``header``. With ``table`` (a tuple
    of :class:`Param`): every parameter of it, each with its meaning, unit and default as
    a comment, ``values`` overriding the defaults written.
    """
    lines = [f"# {line}".rstrip() if not line.startswith("#") else line for line in header]
    lines += [f"{section_key(node_name)}:", "  ros__parameters:"]
    if table is None:
        entries = [(name, None, value) for name, value in values.items()]
    else:
        entries = [(p.name, p, values.get(p.name, p.default)) for p in table]
    groups, order = {}, []
    for name, p, value in entries:
        parts = name.split(".")
        if len(parts) > 2:
            raise ValueError(f"{name}: only one level of nesting is supported")
        group, key = (parts[0], parts[1]) if len(parts) == 2 else (None, name)
        if not order or order[-1] != group:
            if group in groups and table is not None:
                raise ValueError(f"{name}: the parameters of '{group}' are not contiguous")
            order.append(group)
        groups.setdefault(group, []).append((key, p, value))
    for group in dict.fromkeys(order):
        items = groups[group]
        if group is not None:
            lines.append(f"    {group}:")
        indent = "      " if group else "    "
        for key, p, value in items:
            if p is not None:
                unit = "" if p.unit == "-" else f" [{p.unit}]"
                lines += textwrap.wrap(f"{p.doc}{unit}; default {yaml_value(p.default)}",
                                       width=99, initial_indent=indent + "# ",
                                       subsequent_indent=indent + "#   ",
                                       break_long_words=False, break_on_hyphens=False)
            lines.append(f"{indent}{key}: {yaml_value(value)}")
    return "\n".join(lines) + "\n"
