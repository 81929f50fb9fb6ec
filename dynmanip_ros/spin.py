"""The one ``main()`` of every dynmanip node (the Jazzy shape of ros2/demos' talker)."""
from __future__ import annotations

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor


def spin_node(node_class, args=None):
    """Init rclpy, spin one ``node_class()`` until Ctrl-C or an external shutdown, then stop
    the executor before destroying the node and shutting rclpy down (the clean order)."""
    rclpy.init(args=args)
    node = None
    executor = SingleThreadedExecutor()
    try:
        node = node_class()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
