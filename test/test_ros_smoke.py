"""The middleware works: one std_msgs/String goes from a publisher to a subscriber in this
process over rclpy (Fast DDS from the PyPI wheels), and everything shuts down cleanly."""
import os
import threading
import time

import pytest

import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String


def test_conftest_isolated_the_session():
    assert 1 <= int(os.environ["ROS_DOMAIN_ID"]) <= 101
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


@pytest.mark.timeout(60)
def test_publish_subscribe_round_trip():
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    node = rclpy.create_node("dynmanip_smoke", context=context)
    try:
        assert node.get_namespace() == "/"
        received = []
        arrived = threading.Event()

        def chatter_callback(msg):
            received.append(msg.data)
            arrived.set()

        # A topic of this process only, in case another test run shares the domain id.
        topic = f"smoke_chatter_{os.getpid()}"
        node.create_subscription(String, topic, chatter_callback, 10)
        publisher = node.create_publisher(String, topic, 10)
        executor.add_node(node)
        spinner.start()

        # Discovery between the publisher and the subscription takes a moment: publish until
        # the first message arrives (or the deadline passes).
        deadline = time.monotonic() + 20.0
        while not arrived.is_set() and time.monotonic() < deadline:
            publisher.publish(String(data="dynmanip smoke"))
            arrived.wait(0.1)
        assert received and received[0] == "dynmanip smoke"
        assert publisher.get_subscription_count() == 1
    finally:
        executor.shutdown()
        if spinner.is_alive():
            spinner.join(timeout=5.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert not spinner.is_alive()
    assert not context.ok()
