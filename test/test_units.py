"""Units caught: a well file, a choke opening or a calibration that does not fit is refused.

Each case is what a reviewer meets with a well file typed from a rig's papers (feet,
inches), a choke driver that sends a fraction, or a calibration of another well: one
line on stderr naming the file and key (or the topic), exit 1, never a traceback and
never a diagnosis. The inputs are small: a 1200 m well with two annulus sensors and a
6 min simulated flow sweep (600, 900, 1200 L/min), written as a bag.
"""

import copy
from pathlib import Path

import numpy as np
from packoff_monitor.bag.write import write_rig_bag
from packoff_monitor.errors import DataError, WellFileError
from packoff_monitor.rig import RigSeries
from packoff_monitor.well import well_from_dict
from packoff_testbed.tools import run_tool
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
FT = 0.3048
INCH = 0.0254
WELL = {'name': 'units-well', 'vertical_depth_m': 1200.0,
        'drillstring': {'inner_diameter_m': 0.1086, 'outer_diameter_m': 0.127},
        'hole_diameter_m': 0.2159, 'annulus_sensor_depths_m': [1200.0, 600.0],
        'fluid': {'density_kg_m3': 1200.0, 'bulk_modulus_pa': 2.2e9},
        'choke_downstream_pressure_pa': 1.0e5}
UC = 6   # column of the choke opening in RigSeries.matrix (packoff_monitor.rig.channels)


def error_line(proc) -> str:
    """Return the one error line of a failed run; assert exit 1 and no traceback."""
    assert proc.returncode == 1, (proc.returncode, proc.stdout, proc.stderr)
    assert 'Traceback' not in proc.stderr, proc.stderr
    errors = [x for x in proc.stderr.splitlines() if ': error: ' in x]
    assert len(errors) == 1, proc.stderr
    others = [x for x in proc.stderr.splitlines() if x not in errors]
    assert all(': warning: ' in x for x in others), proc.stderr
    return errors[0]


def write_well(path, raw) -> Path:
    """Write a well file; return its path."""
    path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding='utf-8')
    return path


def feet(raw) -> dict:
    """Return a copy of the well with every depth written in feet, keys unchanged."""
    out = copy.deepcopy(raw)
    out['vertical_depth_m'] = raw['vertical_depth_m'] / FT
    out['annulus_sensor_depths_m'] = [d / FT for d in raw['annulus_sensor_depths_m']]
    return out


@pytest.fixture(scope='module')
def sweep_series():
    """Simulate a fault-free 6 min sweep of the 1200 m well; return its series."""
    from packoff_monitor.sim import scenario_from_dict, simulate

    well = well_from_dict(WELL, source='units-well.yaml')
    return simulate(scenario_from_dict({
        'duration_s': 360.0, 'seed': 13, 'noise': {'relative_std': 0.001},
        'pump_flow_l_min': {'steps': [[0, 600], [120, 900], [240, 1200]], 'ramp_s': 10.0},
        'choke': {'opening_pct': 50.0}}, well=well)).series


@pytest.fixture(scope='module')
def sweep(sweep_series, tmp_path_factory):
    """Write the sweep as a bag and the well file; return (bag, well, series)."""
    root = tmp_path_factory.mktemp('units')
    bag = write_rig_bag(root / 'sweep', sweep_series)
    return bag, write_well(root / 'units-well.yaml', WELL), sweep_series


@pytest.fixture(scope='module')
def calibration(sweep, tmp_path_factory):
    """Calibrate the sweep with the right well file; return the calibration file."""
    bag, well, _ = sweep
    out = tmp_path_factory.mktemp('cal') / 'cal.yaml'
    proc = run_tool('calibrate', bag, '--well', well, '--out', out, '--no-plot',
                    '--settle-s', '20')
    assert proc.returncode == 0, proc.stderr
    return out


def review(bag, well, cal, out):
    """Review ``bag`` with a baseline that fits the 6 min sweep."""
    return run_tool('review', bag, '--well', well, '--calibration', cal, '--out', out,
                    '--quiet', '--no-plot', '--no-bag', '--baseline', '20:300')


# ------------------------------------------------------------------------- depths in feet

@pytest.mark.subprocess
def test_feet_depths_refused_by_calibrate(sweep, tmp_path):
    """Today: k1 of hundreds of bar fitted and written, exit 0."""
    bag, _, _ = sweep
    well = write_well(tmp_path / 'feet.yaml', feet(WELL))
    proc = run_tool('calibrate', bag, '--well', well, '--out', tmp_path / 'cal.yaml',
                    '--no-plot', '--settle-s', '20')
    line = error_line(proc)
    assert 'feet.yaml' in line and 'annulus_sensor_depths_m[0]' in line
    assert '/rig/downhole/annulus_pressure_1' in line and 'feet' in line, line
    assert not (tmp_path / 'cal.yaml').exists()


@pytest.mark.subprocess
def test_feet_depths_refused_by_review_with_an_old_calibration(sweep, calibration, tmp_path):
    """Today: a traceback or a false pack-off; an old calibration cannot catch it."""
    bag, _, _ = sweep
    raw = yaml.safe_load(calibration.read_text())
    for key in ('well_fingerprint', 'well_geometry'):
        raw.pop(key, None)
    old = tmp_path / 'old_cal.yaml'
    old.write_text(yaml.safe_dump(raw, sort_keys=False))
    well = write_well(tmp_path / 'feet.yaml', feet(WELL))
    proc = review(bag, well, old, tmp_path / 'o')
    line = error_line(proc)
    assert str(bag) in line and 'feet.yaml' in line and 'feet' in line, line
    assert any('old_cal.yaml' in x and 'well_fingerprint' in x and 'warning' in x
               for x in proc.stderr.splitlines()), proc.stderr
    assert not (tmp_path / 'o' / 'sweep' / 'events.jsonl').exists()


def test_deep_well_in_feet_is_refused_by_the_well_file_alone():
    raw = copy.deepcopy(WELL)
    raw['vertical_depth_m'] = 5000.0 / FT       # 16 404 "m": deeper than any well
    raw['annulus_sensor_depths_m'] = [5000.0, 2500.0]
    with pytest.raises(WellFileError, match=r"^w.yaml: key 'vertical_depth_m' .*in ft\?"):
        well_from_dict(raw, source='w.yaml')


def test_sensor_depths_in_feet_in_a_well_in_metres():
    raw = copy.deepcopy(WELL)
    raw['annulus_sensor_depths_m'] = [1200.0 / FT, 600.0 / FT]
    with pytest.raises(WellFileError, match=r'annulus_sensor_depths_m\[0\].*in ft\?'):
        well_from_dict(raw, source='w.yaml')


# ---------------------------------------------------------------------- diameters in inches

@pytest.mark.parametrize('key', ['drillstring.inner_diameter_m',
                                 'drillstring.outer_diameter_m', 'hole_diameter_m'])
def test_diameters_in_inches(key):
    """Today: 4.276 / 5 / 8.5 "m" accepted (the hole is still wider than the pipe)."""
    raw = copy.deepcopy(WELL)
    raw['drillstring'] = {'inner_diameter_m': 4.276, 'outer_diameter_m': 5.0}
    raw['hole_diameter_m'] = 8.5
    if key != 'drillstring.inner_diameter_m':     # the others in metres, this one in inches
        raw['drillstring']['inner_diameter_m'] = 0.1086
    if key == 'hole_diameter_m':
        raw['drillstring']['outer_diameter_m'] = 0.127
    with pytest.raises(WellFileError) as err:
        well_from_dict(raw, source='w.yaml')
    text = str(err.value)
    assert text.startswith(f"w.yaml: key '{key}'") and 'inches?' in text, text
    assert '\n' not in text


@pytest.mark.subprocess
def test_diameters_in_inches_refused_by_calibrate(sweep, tmp_path):
    bag, _, _ = sweep
    raw = copy.deepcopy(WELL)
    raw['drillstring'] = {'inner_diameter_m': 0.1086 / INCH, 'outer_diameter_m': 0.127 / INCH}
    raw['hole_diameter_m'] = 0.2159 / INCH
    proc = run_tool('calibrate', bag, '--well', write_well(tmp_path / 'in.yaml', raw),
                    '--out', tmp_path / 'cal.yaml', '--no-plot')
    line = error_line(proc)
    assert 'in.yaml' in line and 'drillstring.inner_diameter_m' in line and 'inches' in line


@pytest.mark.parametrize('key, value, unit', [
    ('fluid.density_kg_m3', 10.0, 'ppg'),
    ('fluid.density_kg_m3', 1.2, 'SG'),
    ('fluid.bulk_modulus_pa', 2.2, 'GPa'),
    ('fluid.bulk_modulus_pa', 319_000.0, 'psi'),
    ('choke_downstream_pressure_pa', 1.0, 'bar'),
])
def test_other_numbers_in_field_units(key, value, unit):
    raw = copy.deepcopy(WELL)
    group, _, name = key.rpartition('.')
    (raw[group] if group else raw)[name] = value
    with pytest.raises(WellFileError, match=rf"^w.yaml: key '{key}' .*in {unit}"):
        well_from_dict(raw, source='w.yaml')


# ---------------------------------------------------------------- a hole smaller than the pipe

@pytest.mark.subprocess
@pytest.mark.parametrize('hole, words', [
    (0.1, 'is not larger than'),        # smaller than the pipe (refused before, now plainly)
    (0.127, 'is not larger than'),      # equal
    (0.13, 'radial clearance'),         # 1.5 mm around the pipe: no pipe turns in that
])
def test_hole_smaller_than_pipe(sweep, tmp_path, hole, words):
    bag, _, _ = sweep
    raw = dict(copy.deepcopy(WELL), hole_diameter_m=hole)
    proc = run_tool('calibrate', bag, '--well', write_well(tmp_path / 'h.yaml', raw),
                    '--out', tmp_path / 'cal.yaml', '--no-plot')
    line = error_line(proc)
    assert "h.yaml: key 'hole_diameter_m'" in line and words in line, line
    assert 'drillstring.outer_diameter_m' in line


# ------------------------------------------------------------ a choke opening as a fraction

def _fraction_bag(series, path):
    m = series.matrix.copy()
    m[:, UC] /= 100.0                               # 0.5 for 50 %
    return write_rig_bag(path, RigSeries(series.t_s, m, series.start_ns))


@pytest.mark.subprocess
def test_fraction_choke_opening_refused_by_calibrate_and_review(sweep, calibration, tmp_path):
    """Today: accepted; the choke table is fitted at 'openings' 0 and 1 %."""
    _, well, series = sweep
    bag = _fraction_bag(series, tmp_path / 'fraction')
    line = error_line(run_tool('calibrate', bag, '--well', well, '--out',
                               tmp_path / 'cal.yaml', '--no-plot', '--settle-s', '20'))
    assert 'fraction' in line and 'topic /rig/choke_opening' in line, line
    line = error_line(review(bag, well, calibration, tmp_path / 'o'))
    assert str(bag) in line and 'topic /rig/choke_opening' in line and '0.5' in line, line


def test_choke_opening_check_spares_a_shut_choke_and_small_openings():
    from packoff_monitor.validate import check_choke_opening

    n = 600
    m = np.zeros((n, 9))
    m[:, 3] = m[:, 5] = 1000.0 / 60000.0           # circulating 1000 L/min
    m[:, UC] = np.linspace(2.0, 8.0, n)             # a choke nearly shut, in %
    check_choke_opening(RigSeries(np.arange(n) * 0.1, m), 'bag')
    m[:, UC] = 0.05
    with pytest.raises(DataError, match='topic /rig/choke_opening'):
        check_choke_opening(RigSeries(np.arange(n) * 0.1, m), 'bag')
    m[:, 3] = m[:, 5] = 0.0                         # pumps off, choke flow meter says 0
    check_choke_opening(RigSeries(np.arange(n) * 0.1, m), 'bag')


# ----------------------------------------------------------- a calibration from another well

@pytest.mark.subprocess
def test_calibration_names_its_well_and_geometry(calibration):
    raw = yaml.safe_load(calibration.read_text())
    well = well_from_dict(WELL)
    assert raw['well_name'] == 'units-well'
    assert raw['well_fingerprint'] == well.geometry_fingerprint()
    assert raw['well_geometry']['annulus_sensor_depths_m'] == [1200.0, 600.0]


@pytest.mark.subprocess
@pytest.mark.parametrize('change, key, words', [
    ({'name': 'other-well'}, 'well_name', "made for well 'units-well'"),
    ({'annulus_sensor_depths_m': [1200.0, 500.0]}, 'well_fingerprint',
     'annulus_sensor_depths_m [1200.0, 600.0] in the calibration'),
    ({'hole_diameter_m': 0.3112}, 'well_fingerprint', 'hole_diameter_m 0.2159'),
])
def test_calibration_from_another_well_is_refused(sweep, calibration, tmp_path, change, key,
                                                  words):
    """Today: accepted silently (same number of annulus sensors)."""
    bag, _, _ = sweep
    well = write_well(tmp_path / 'other.yaml', dict(copy.deepcopy(WELL), **change))
    line = error_line(review(bag, well, calibration, tmp_path / 'o'))
    assert f'{calibration}: key {key}' in line and words in line and 'other.yaml' in line, line


@pytest.mark.subprocess
def test_right_and_old_calibrations_are_accepted(sweep, calibration, tmp_path):
    """The calibration of this well reviews silently; one without the keys, with a warning."""
    bag, well, _ = sweep
    proc = review(bag, well, calibration, tmp_path / 'a')
    assert proc.returncode == 0, proc.stderr
    assert 'well_fingerprint' not in proc.stderr and 'does not fit' not in proc.stderr
    raw = yaml.safe_load(calibration.read_text())
    for k in ('well_fingerprint', 'well_geometry'):
        raw.pop(k)
    old = tmp_path / 'old.yaml'
    old.write_text(yaml.safe_dump(raw, sort_keys=False))
    proc = review(bag, well, old, tmp_path / 'b')
    assert proc.returncode == 0, proc.stderr
    warned = [x for x in proc.stderr.splitlines() if 'well_fingerprint' in x]
    assert len(warned) == 1 and 'warning' in warned[0] and 'old.yaml' in warned[0], warned


@pytest.mark.subprocess
def test_detector_style_load_checks_the_well(calibration):
    """``Calibration.load(path, well=...)``, as the nodes may call it, refuses too."""
    from packoff_monitor.core.hydraulics import Calibration
    from packoff_monitor.errors import CalibrationError

    assert Calibration.load(calibration, well=well_from_dict(WELL)).well_name == 'units-well'
    with pytest.raises(CalibrationError, match='key well_fingerprint'):
        Calibration.load(calibration, well=well_from_dict(
            dict(copy.deepcopy(WELL), vertical_depth_m=1300.0)))


# ------------------------------------------------------------------- the hydrostatic mismatch

@pytest.mark.subprocess
def test_hydrostatic_mismatch_refused_by_calibrate(sweep, tmp_path):
    """A well file with the density of an earlier, heavier mud (2000 for 1200 kg/m3).

    Today: accepted, and the annulus terms are fitted with a head 67 % too large.
    """
    bag, _, _ = sweep
    raw = copy.deepcopy(WELL)
    raw['fluid']['density_kg_m3'] = 2000.0
    proc = run_tool('calibrate', bag, '--well', write_well(tmp_path / 'heavy.yaml', raw),
                    '--out', tmp_path / 'cal.yaml', '--no-plot', '--settle-s', '20')
    line = error_line(proc)
    assert 'heavy.yaml' in line and 'fluid.density_kg_m3 = 2000' in line, line
    assert '/rig/downhole/annulus_pressure_1 - /rig/choke_pressure' in line


def test_hydrostatic_tolerance(sweep_series):
    """The right file passes with friction inside the margin; the bounds sit where stated."""
    from packoff_monitor.validate import (check_hydrostatic_head, ECD_MARGIN_KG_M3,
                                          HEAD_SHORTFALL)

    series = sweep_series
    sensor, measured, static = check_hydrostatic_head(series, well_from_dict(WELL), 'bag')
    assert sensor == 1 and 1.0 < measured / static < 1.02    # friction: a few bar of 140
    # a lighter fluid than the file says, just inside and just outside the shortfall
    for rho, ok in ((1200.0 * 1.09, True), (1200.0 * 1.16, False)):
        raw = copy.deepcopy(WELL)
        raw['fluid']['density_kg_m3'] = rho
        if ok:
            check_hydrostatic_head(series, well_from_dict(raw), 'bag')
        else:
            with pytest.raises(DataError, match='does not fit the well file'):
                check_hydrostatic_head(series, well_from_dict(raw), 'bag')
    assert HEAD_SHORTFALL == 0.10 and ECD_MARGIN_KG_M3 == 500.0
    # a file of a shallower well (sensor 1 at 700 m for 1200 m): too much head measured
    raw = dict(copy.deepcopy(WELL), vertical_depth_m=700.0,
               annulus_sensor_depths_m=[700.0, 350.0])
    with pytest.raises(DataError, match='depths too small'):
        check_hydrostatic_head(series, well_from_dict(raw), 'bag')


def test_dead_deepest_sensor_uses_the_next_one(sweep_series):
    from packoff_monitor.validate import check_hydrostatic_head

    series = sweep_series
    m = series.matrix.copy()
    m[:, 8] = np.nan
    got = check_hydrostatic_head(RigSeries(series.t_s, m), well_from_dict(WELL), 'bag')
    assert got[0] == 2
