"""Taking every message already delivered to a subscription, from inside a callback.

rclpy's executors hand each subscription one message per wait cycle.  A node whose thread
also runs a busy timer (the driver's servo loop, the executor's stream) then falls behind
a 200-500 Hz topic, and its view of the world ages by the length of the queue.  The nodes
call :func:`take_pending` from their timers to empty such queues first, through the
subscription's handle, exactly as the executor itself takes a message.
"""
from __future__ import annotations


def take_pending(subscription, callback, limit: int = 2000) -> int:
    """Call ``callback(msg)`` for each message waiting on ``subscription`` (at most
    ``limit``); returns how many were taken.  With an rclpy that lacks the handle API it
    takes none and leaves the messages to the executor."""
    n = 0
    for _ in range(limit):
        try:
            with subscription.handle:
                info = subscription.handle.take_message(subscription.msg_type,
                                                        subscription.raw)
        except Exception:
            return n
        if info is None:
            return n
        callback(info[0])
        n += 1
    return n
