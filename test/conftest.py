"""Session-wide test set-up.

Runs before any test module is imported, hence before anything imports rclpy:

- ``ROS_DOMAIN_ID`` is set to a value derived from this process's id, in 1..101 (0, the
  default domain, is avoided), so concurrent test runs and any live ROS graph on the machine
  do not see each other's nodes; ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` keeps discovery
  on this host.  Subprocesses started by tests inherit both.
- the ``slow`` marker is registered (deselect with ``-m "not slow"``).

The default per-test timeout (pytest-timeout) is set in pytest.ini.
"""
import os

ROS_DOMAIN_ID = 1 + os.getpid() % 101
os.environ["ROS_DOMAIN_ID"] = str(ROS_DOMAIN_ID)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes more than a few seconds; deselect with "
                                       "-m 'not slow'")


def pytest_report_header(config):
    return (f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}")
