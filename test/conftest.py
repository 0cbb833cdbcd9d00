"""Test-session glue: free the ROS domains a node test claimed once it ends."""

import sys

import pytest


@pytest.fixture(autouse=True)
def _release_ros_domains():
    """Release the ROS_DOMAIN_IDs the test claimed (only node tests claim any)."""
    yield
    harness = sys.modules.get('packoff_testbed.node_harness')
    if harness is not None:
        harness.release_test_domains()
