"""Test-session glue: free the ROS domains a node test claimed; data several modules share."""

from pathlib import Path
import sys

import pytest

BAGS = Path(__file__).resolve().parent.parent / 'bags'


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


# The fixtures below are computed once per session and shared by the core test modules;
# the tests only read them (they copy a series before changing it).

@pytest.fixture(scope='session')
def sweep_model():
    """Return the paper well calibrated on the bundled sweep (or its scenario, simulated)."""
    from packoff_monitor.core.hydraulics import fit_calibration, HydraulicsModel
    from packoff_monitor.well import load_well

    well = load_well(BAGS / 'paper_well.yaml')
    if (BAGS / 'calibration_sweep' / 'metadata.yaml').exists():
        from packoff_monitor.bag.series import read_rig_series
        series = read_rig_series(BAGS / 'calibration_sweep', well.n_annulus)
    else:
        from packoff_monitor.sim import load_scenario, simulate
        series = simulate(load_scenario(BAGS / 'calibration_sweep.scenario.yaml')).series
    return HydraulicsModel(well, fit_calibration(series, well))


@pytest.fixture(scope='session')
def paper_series():
    """Read the bundled three-pack-off bag (segments 1, 2, 3 at 2700, 3600, 4800 s)."""
    from packoff_monitor.bag.series import read_rig_series

    path = BAGS / 'paper_packoff'
    if not (path / 'metadata.yaml').exists():
        pytest.skip(f'{path} not present')
    return read_rig_series(path, 4)


@pytest.fixture(scope='session')
def paper_diagnosis(sweep_model, paper_series):
    """Diagnose the paper bag with the default tuning, baseline 300-2400 s (the review's)."""
    from packoff_monitor.core.pipeline import diagnose

    return diagnose(paper_series, sweep_model, baseline_interval_s=(300.0, 2400.0))
