"""How the package's nodes run: one executor, the Jazzy shutdown form, exit codes.

Before ROS starts, :func:`run_node` answers ``--help`` (the node's usage, nothing started)
and refuses a ``--params-file`` with no section for the node (a file keyed ``fusion_node:``
for the node ``ins_gnss_fusion`` would otherwise be ignored without a word).
"""
import math
import os
import signal
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions

from . import params as rosparams


#: the environment variable that picks the nodes' executor: ``events`` (the default) or
#: ``single`` (rclpy's SingleThreadedExecutor, if the experimental one misbehaves)
EXECUTOR_VARIABLE = "INS_GNSS_FUSION_EXECUTOR"
#: s a node's spin waits at most before it looks at its context again (a signal's shutdown)
SPIN_SLICE = 0.2


class LogThrottle:
    """A node's repeated warnings, at most one per ``period`` s of wall time per key.

    rclpy's own ``throttle_duration_sec`` looks its caller's frame up on every call, also
    when it then prints nothing: about 1 ms a call on this machine, paid per message by a
    node whose every input repeats a warning (a changed frame_id, a refused odometry).
    """

    def __init__(self, logger, period=10.0):
        self._logger = logger
        self.period = float(period)
        self._last = {}

    def warning(self, key, text):
        """Log ``text`` unless the warning ``key`` was logged less than a period ago."""
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) >= self.period:
            self._last[key] = now
            self._logger.warning(text)


def make_executor(context=None, events=True):
    """The EventsExecutor when available and asked for, else a SingleThreadedExecutor.

    Both are rclpy's. The EventsExecutor has the higher message throughput for small
    callbacks (see docs/notes/ros.md, "ins_gnss_fusion.ros.runner"); it is experimental in
    Jazzy, so :func:`run_node` spins it in slices (:func:`spin`).
    """
    if not events:
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    try:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    except ImportError:            # pragma: no cover - older rclpy
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)


def _ros_args(argv):
    """``(before, ros)``: the arguments before ``--ros-args`` and those after it."""
    argv = list(argv)
    if "--ros-args" not in argv:
        return argv, []
    i = argv.index("--ros-args")
    return argv[:i], argv[i + 1:]


def _resolved_name(ros, name):
    """The node's fully qualified name after the remaps of ``ros`` (rcl's order).

    ``__node`` (or ``__name``) first, then ``__ns``; of each the first rule that applies (no
    ``node:`` prefix, or the node's name: the original one for ``__node``, the remapped
    one for ``__ns``).
    """
    rules = []
    for i, a in enumerate(ros[:-1]):
        if a in ("-r", "--remap"):
            lhs, _, rhs = ros[i + 1].partition(":=")
            target, _, lhs = lhs.rpartition(":")
            rules.append((target, lhs, rhs))

    def first(kinds, own):
        return next((rhs for target, lhs, rhs in rules
                     if lhs in kinds and target in ("", own)), None)
    name = first(("__node", "__name"), name) or name
    namespace = first(("__ns",), name) or "/"
    return namespace.rstrip("/") + "/" + name


def params_file_problem(argv, name):
    """Why a ``--params-file`` of ``argv`` applies nothing to the node ``name``, or ''.

    The node's name is ``name`` and its namespace the root unless remapped (``-r
    __node:=N``, ``-r __ns:=/robot``, either with a ``name:`` prefix); a file section
    applies by rcl's rule (:func:`ins_gnss_fusion.param_yaml.section_applies`), nested
    namespaces joined as rcl joins them. A file keyed by the bare name gives nothing to the
    node in a namespace: said, with the key to use.
    """
    import yaml

    from ..config import param_sections, section_applies, section_key
    _, ros = _ros_args(argv)
    files = [ros[i + 1] for i, a in enumerate(ros[:-1]) if a == "--params-file"]
    fqn = _resolved_name(ros, name)
    name = fqn.rsplit("/", 1)[1]
    for path in files:
        try:
            with open(path, encoding="utf-8") as f:
                doc = yaml.safe_load(f)
        except (OSError, yaml.YAMLError):
            continue                    # rcl says what is wrong with it
        keys = [k for k, _ in param_sections(doc)]
        if not keys or any(section_applies(k, fqn) for k in keys):
            continue                    # (no section at all: rcl refuses the file itself)
        near = [k for k in keys if "*" not in k and k.rsplit("/", 1)[-1] == name]
        why = (f"its section {near[0]} is only for the node {near[0]}, and this node is "
               f"{fqn}" if near else f"its sections: {', '.join(keys)}")
        return (f"params file {path} has no section for the node '{fqn}' ({why}): none of "
                f"it would be applied; key it '{section_key(name)}:' or '/**:'")
    return ""


def usage(name, doc):
    """A node's ``--help`` text: its docstring's summary, how to give parameters."""
    summary = (doc or "").strip().split("\n\n")[0]
    return (f"{name}: {summary}\n\nusage: <executable> --ros-args [--params-file FILE] "
            f"[-p NAME:=VALUE] [-r FROM:=TO]\nparameters: `ros2 param describe {name} <name>`"
            f" on a running node, or the generated config/*.yaml files of the package")


def node_executor():
    """The nodes' executor, ``events`` or ``single``, by EXECUTOR_VARIABLE.

    Any other value is refused (ValueError), before anything starts.
    """
    value = os.environ.get(EXECUTOR_VARIABLE, "events").strip().lower() or "events"
    if value not in ("events", "single"):
        raise ValueError(f"{EXECUTOR_VARIABLE}={value!r}: expected 'events' or 'single'")
    return value


def spin(executor, context, stop=None):
    """Spin ``executor`` in slices until ``context`` is down or ``stop[0]`` is set.

    The EventsExecutor waits in C++: its own ``spin()`` never returned on SIGINT or SIGTERM,
    so each slice returns to Python, where a signal's handler has run, and the loop looks
    again; the SingleThreadedExecutor is spun the same way.
    """
    while context.ok() and not (stop and stop[0]):
        executor.spin_once(timeout_sec=SPIN_SLICE)


def _stop_on_signals():
    """``[False]``, set True by SIGINT or SIGTERM (the handlers of :func:`run_node`).

    rclpy's own handlers would shut the context down at the signal, before the node is
    destroyed: the node could then publish nothing more (the fusion node flushes its sort
    window then). So the node's process takes the two signals itself and shuts down after;
    a second signal while it does interrupts it (KeyboardInterrupt).
    """
    stop = [False]

    def handler(signum, frame):
        if stop[0]:
            raise KeyboardInterrupt
        stop[0] = True

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def run_node(factory, name, args=None):
    """Create the node with ``factory()``, spin it until shutdown, clean up.

    Returns the exit status: 0 (also after ``--help``), or 1 when the node refused its
    parameters or rcl its arguments (a parameters file missing, malformed or with no
    section for the node): one error line, no traceback.
    """
    from rclpy._rclpy_pybind11 import RCLError
    argv = sys.argv if args is None else list(args)
    before, _ = _ros_args(argv[1:] if args is None else argv)
    if "-h" in before or "--help" in before:
        print(usage(name, sys.modules[factory.__module__].__doc__))
        return 0
    problem = params_file_problem(argv, name)
    try:
        node_executor()
    except ValueError as exc:
        problem = str(exc)
    if problem:
        rclpy.logging.get_logger(name).error(f"cannot start: {problem}")
        return 1
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as exc:
        rclpy.logging.get_logger(name).error(f"cannot start: {' '.join(str(exc).split())}")
        return 1
    node = None
    executor = None
    status = 0
    stop = _stop_on_signals()
    try:
        node = factory()
        events = node_executor() == "events"
        executor = make_executor(node.context, events=events)
        if events and hasattr(node, "drain_batch"):
            node.drain_batch = 0
        executor.add_node(node)
        spin(executor, node.context, stop)
    except rosparams.ParameterError as exc:
        rclpy.logging.get_logger(name).error(f"invalid parameter: {exc}")
        status = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status
