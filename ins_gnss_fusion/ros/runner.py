"""How the package's nodes run: one executor, the Jazzy shutdown form, exit codes."""
import rclpy
from rclpy.executors import ExternalShutdownException

from . import params as rosparams


def make_executor(context=None, events=True):
    """The EventsExecutor when available and asked for, else a SingleThreadedExecutor.

    Both are rclpy's. The EventsExecutor has the higher message throughput for small callbacks (see
    docs/notes/ros.md, "ins_gnss_fusion.ros.runner"). It is experimental in Jazzy: it serves
    the recorder (subscriptions only); the nodes with timers and services use the other.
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


def run_node(factory, name, args=None):
    """Create the node with ``factory()``, spin it until shutdown, clean up.

    Returns the exit status: 0, or 1 when the node refused its parameters or rcl its
    arguments (a parameters file missing or malformed): one error line, no traceback.
    """
    from rclpy._rclpy_pybind11 import RCLError
    try:
        rclpy.init(args=args)
    except RCLError as exc:
        rclpy.logging.get_logger(name).error(f"cannot start: {' '.join(str(exc).split())}")
        return 1
    node = None
    executor = None
    status = 0
    try:
        node = factory()
        executor = make_executor(node.context, events=False)
        executor.add_node(node)
        executor.spin()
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
