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


@pytest.fixture(scope='module')
def calibration(tmp_path_factory):
    """Fit a calibration on the bundled flow sweep (``calibrate``, as a user runs it)."""
    from packoff_testbed.tools import REPO, run_tool

    out = tmp_path_factory.mktemp('cal') / 'calibration.yaml'
    proc = run_tool('calibrate', REPO / 'bags' / 'calibration_sweep', '--well',
                    REPO / 'bags' / 'paper_well.yaml', '--out', out, '--no-plot', timeout=300)
    assert proc.returncode == 0, proc.stderr
    return out
