"""Implausible measurements: named, held out, and refused when a channel is mostly bad."""

import numpy as np
from packoff_monitor.errors import DataError
from packoff_monitor.rig import channels, RigSeries
from packoff_monitor.validate import check_series, check_value, screen_series
import pytest


def _series(n=200):
    cols = []
    for c in channels(2):
        if c.key.endswith('_pa'):
            cols.append(np.full(n, 2.0e7))
        elif c.key == 'choke_opening_pct':
            cols.append(np.full(n, 50.0))
        else:
            cols.append(np.full(n, 0.0167))
    return RigSeries(np.arange(n) * 0.1, np.column_stack(cols))


def test_check_value():
    assert check_value('pump_pressure_pa', 2.0e7) is None
    assert check_value('pump_pressure_pa', float('nan')) == 'NaN'
    assert check_value('choke_flow_m3_s', float('inf')) == 'infinite'
    assert 'below' in check_value('annulus_pressure_3_pa', 200.0)   # bar sent for Pa
    assert 'above' in check_value('choke_opening_pct', 150.0)


def test_sporadic_bad_samples_are_masked_and_named():
    s = _series()
    m = s.matrix.copy()
    m[10, 0] = np.nan
    m[20:25, 8] = 250.0          # annulus sensor 1 reporting bar
    s = RigSeries(s.t_s, m)
    lines = []
    out = screen_series(s, 'bag', warn=lines.append)
    assert [r.topic for r in check_series(s)] == ['/rig/pump_pressure',
                                                  '/rig/downhole/annulus_pressure_1']
    assert len(lines) == 2 and 'annulus_pressure_1' in lines[1] and '5 implausible' in lines[1]
    assert np.isnan(out.matrix[20:25, 8]).all() and not np.isnan(out.matrix[25:, 8]).any()
    assert s.matrix[20, 8] == 250.0  # the caller's series is untouched


def test_mostly_bad_channel_is_refused():
    s = _series()
    m = s.matrix.copy()
    m[:, 2] = 2.0e2              # drillstring pressure in bar throughout
    with pytest.raises(DataError, match='/rig/downhole/drillstring_pressure: 100 %'):
        screen_series(RigSeries(s.t_s, m), 'bag')


@pytest.mark.parametrize('bag', ['calibration_sweep', 'paper_packoff'])
def test_bundled_bags_fit_the_paper_well(bag):
    """The paper well's head (248 bar at 2530 m) plus a few bar of friction: accepted."""
    from pathlib import Path

    from packoff_monitor.bag.series import read_rig_series
    from packoff_monitor.validate import check_against_well, check_hydrostatic_head
    from packoff_monitor.well import load_well

    bags = Path(__file__).resolve().parents[1] / 'bags'
    well = load_well(bags / 'paper_well.yaml')
    series = screen_series(read_rig_series(bags / bag, 4), bag)
    check_against_well(series, well, bag)
    sensor, measured, static = check_hydrostatic_head(series, well, bag)
    assert sensor == 1 and 1.0 < measured / static < 1.03
