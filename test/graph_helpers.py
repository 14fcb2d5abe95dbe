"""The two ends of a node test over a real rclpy graph (test_fusion_node, test_fault_matrix,
test_outage_injector): :class:`NodeGraph`, the node under test and a tester node in one
executor, and its spin-until-condition loop (a deadline, never a sleep)."""
import time


class NodeGraph:
    """``node`` (the node under test, made by the caller) and a ``tester`` node (for the
    publishers of its inputs and the recorders of its outputs) in ``node``'s namespace, in
    one executor ``ex``: a SingleThreadedExecutor, or with :attr:`EVENTS` the nodes' own
    default, rclpy's EventsExecutor (messages taken in their order of arrival, the node's
    drain off as ``run_node`` sets it; about a quarter cheaper a message)."""

    #: the EventsExecutor instead of the SingleThreadedExecutor
    EVENTS = False

    def __init__(self, node):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.node = node
        self.tester = rclpy.create_node("tester", namespace=node.get_namespace())
        if self.EVENTS:
            from rclpy.experimental import EventsExecutor
            self.ex = EventsExecutor()
            if hasattr(node, "drain_batch"):
                node.drain_batch = 0
        else:
            self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.ex.add_node(self.tester)

    def spin_until(self, cond, timeout=10.0):
        """Spin until ``cond()`` holds (True) or ``timeout`` s have passed (False)."""
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                return False
            self.ex.spin_once(timeout_sec=0.01)
        return True

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        self.tester.destroy_node()
