"""Smoke test of the ROS 2 layer: a real Fast DDS publisher and subscription in one process."""
import os
import time
import uuid

import pytest

pytestmark = pytest.mark.graph


def test_rmw_is_fast_dds(ros):
    assert ros.get_rmw_implementation_identifier() == "rmw_fastrtps_cpp"


def test_dds_isolation_env_is_set():
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 0 <= int(os.environ["ROS_DOMAIN_ID"]) <= 232


def test_string_messages_cross_fast_dds(ros):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    # A topic no other run can share, even on the same domain.
    topic = f"smoke_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    sent = [f"hello {i} {uuid.uuid4().hex}" for i in range(5)]
    received = []

    pub_node = ros.create_node("smoke_publisher")
    sub_node = ros.create_node("smoke_subscriber")
    executor = SingleThreadedExecutor()
    try:
        executor.add_node(pub_node)
        executor.add_node(sub_node)
        publisher = pub_node.create_publisher(String, topic, qos)
        subscription = sub_node.create_subscription(
            String, topic, lambda msg: received.append(msg.data), qos)

        def spin_until(condition, timeout):
            deadline = time.monotonic() + timeout
            while not condition() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            return condition()

        # Both ends must have discovered each other before the first message goes out.
        assert spin_until(lambda: publisher.get_subscription_count() >= 1
                          and subscription.get_publisher_count() >= 1, 10.0), \
            "publisher and subscription did not match within 10 s"

        for data in sent:
            publisher.publish(String(data=data))
        assert spin_until(lambda: len(received) >= len(sent), 10.0), \
            f"received {len(received)} of {len(sent)} messages within 10 s"
        assert received == sent
    finally:
        executor.shutdown()
        pub_node.destroy_node()
        sub_node.destroy_node()
