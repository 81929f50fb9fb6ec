"""Session-wide test set-up.

Runs before any test module is imported, hence before anything imports rclpy:

- ``ROS_DOMAIN_ID`` is set to a value derived from this process's id, in 1..101 (0, the
  default domain, is avoided), so concurrent test runs and any live ROS graph on the machine
  do not see each other's nodes; ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` keeps discovery
  on this host.  Subprocesses started by tests inherit both.
- the ``slow`` marker is registered (deselect with ``-m "not slow"``).
- before each ROS test module (``test_ros_*``), the heap the earlier tests left is
  collected and frozen (``gc.freeze``): those modules run the nodes in this process, and a
  full garbage collection over it (133 ms after half the suite, and growing with it) stops
  the drive's servo loop with everything else. The drive logged stalls of 0.5 to 0.7 s in
  3 of about 15 full runs; one made the tracking watchdog stop a run that a test was about
  to pre-empt. Whether every stall was a collection is not shown.

The default per-test timeout (pytest-timeout) is set in pytest.ini.
"""
import gc
import os

import pytest

ROS_DOMAIN_ID = 1 + os.getpid() % 101
os.environ["ROS_DOMAIN_ID"] = str(ROS_DOMAIN_ID)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes more than a few seconds; deselect with "
                                       "-m 'not slow'")


def pytest_report_header(config):
    return (f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}")


@pytest.fixture(autouse=True, scope="module")
def _frozen_heap(request):
    """Collect and freeze the heap before a ROS test module (see the module docstring)."""
    if request.module.__name__.startswith("test_ros_"):
        gc.collect()
        gc.freeze()
    yield


@pytest.fixture(scope="module")
def library():
    """The shipped library (config/), loaded once per test module (a module may define its
    own)."""
    from dynmanip_core.config import load_library
    return load_library()


@pytest.fixture(scope="module")
def carry(library):
    """The shipped carry's plan."""
    from dynmanip_core.planner import plan
    p = plan(library, "carry")
    assert p.success, p.message
    return p
