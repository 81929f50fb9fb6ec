"""dynmanip_ros: thin rclpy nodes around :mod:`dynmanip_core` (DESIGN section 8), and the
``dynmanip`` command line (:mod:`dynmanip_ros.cli`).

The nodes (``planner``, ``executor``, ``nsk_driver``) turn messages, parameters and services
into calls of the core and results back into messages; no mechanics lives here.  Importing
this package does not import rclpy: each node module does, so that ``dynmanip simulate`` and
``dynmanip plan`` run without ROS.
"""
