"""The QoS profiles of dynmanip's topics, one definition for every node and the client.

* :data:`LATCHED`: transient local, reliable, depth 1, for state whose latest value is all a
  late subscriber needs (a plan, its info, a run's result).
* :data:`CONTACT_QOS`: transient local, reliable, depth :data:`CONTACT_DEPTH`, for
  ``/object/contact``.  Its messages are events: a slip that begins and ends within a few
  milliseconds is two messages, and a depth of 1 would keep only the second wherever the
  subscriber's callback runs late (an executor's timer stall is tens of milliseconds), so
  the failure would never be heard of.
* :data:`COMMAND_QOS`: reliable, depth 1000, for the setpoint stream the executor sends
  ahead of the drive's clock.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

CONTACT_DEPTH = 100

LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)
CONTACT_QOS = QoSProfile(depth=CONTACT_DEPTH, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         reliability=ReliabilityPolicy.RELIABLE)
COMMAND_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
