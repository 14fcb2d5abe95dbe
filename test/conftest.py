"""Shared pytest set-up.

DDS isolation comes first, before anything can import rclpy: discovery stays on this
machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) and the run gets its own ROS_DOMAIN_ID
unless the caller chose one (derived from the pid, in 1..100, so parallel runs on one
machine rarely meet).

Fixtures
--------
ros (session)
    Initializes rclpy once for the session (default context) and shuts it down at the end;
    yields the ``rclpy`` module. rclpy is imported inside the fixture, so tests that do not
    ask for it (the core tests) never import rclpy.
"""
import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def ros():
    import rclpy

    if not rclpy.ok():
        rclpy.init()
    try:
        yield rclpy
    finally:
        rclpy.try_shutdown()
