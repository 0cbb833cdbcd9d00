"""The well file: validation with one-line errors naming the file and key."""

from pathlib import Path

from packoff_monitor.errors import WellFileError
from packoff_monitor.well import load_well, well_from_dict
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / 'bags' / 'paper_well.yaml'


def _raw():
    return yaml.safe_load(PAPER.read_text())


def test_paper_well_geometry():
    well = load_well(PAPER)
    assert well.n_annulus == 4
    assert [s.index for s in well.segments] == [1, 2, 3, 4]
    assert [(s.bottom_m, s.top_m) for s in well.segments] == [
        (2530.0, 1980.0), (1980.0, 1230.0), (1230.0, 330.0), (330.0, 0.0)]
    # SPEC writes 2.2e9 and 1.0e5, which YAML 1.1 reads as strings: accepted as numbers
    assert well.bulk_modulus_pa == 2.2e9
    assert well.choke_downstream_pressure_pa == 1.0e5
    # hand calculation: pi/4 * 0.1086^2 * 2530 m = 23.435 m3
    assert well.drillstring_volume_m3 == pytest.approx(23.4353, rel=1e-4)
    assert well.segment_of_depth(2000.0) == 1
    assert well.segment_of_depth(1980.0) == 2
    assert well.segment_of_depth(100.0) == 4


@pytest.mark.parametrize('mutate, key', [
    (lambda r: r.pop('vertical_depth_m'), 'vertical_depth_m'),
    (lambda r: r['drillstring'].pop('inner_diameter_m'), 'drillstring.inner_diameter_m'),
    (lambda r: r['fluid'].__setitem__('density_kg_m3', 'heavy'), 'fluid.density_kg_m3'),
    (lambda r: r.__setitem__('hole_diameter_m', 0.1), 'hole_diameter_m'),
    (lambda r: r.__setitem__('annulus_sensor_depths_m', [2600.0, 1000.0]),
     'annulus_sensor_depths_m[0]'),
    (lambda r: r.__setitem__('annulus_sensor_depths_m', [1000.0, 2000.0]),
     'annulus_sensor_depths_m'),
    (lambda r: r.__setitem__('annulus_sensor_depths_m', []), 'annulus_sensor_depths_m'),
    (lambda r: r['fluid'].__setitem__('bulk_modulus_pa', float('nan')),
     'fluid.bulk_modulus_pa'),
    (lambda r: r['fluid'].__setitem__('density_kg_m3', 1.0e5), 'fluid.density_kg_m3'),
])
def test_bad_keys_are_named(mutate, key):
    raw = _raw()
    mutate(raw)
    with pytest.raises(WellFileError) as err:
        well_from_dict(raw, source='w.yaml')
    text = str(err.value)
    assert text.startswith('w.yaml: ') and key in text and '\n' not in text


def test_missing_and_unparsable_file(tmp_path):
    with pytest.raises(WellFileError, match='file not found'):
        load_well(tmp_path / 'absent.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('name: [unclosed\n')
    with pytest.raises(WellFileError, match='not valid YAML'):
        load_well(bad)


def test_field_units_are_named():
    """A number in field units is refused naming the key and the unit it looks like."""
    raw = _raw()
    raw['drillstring']['inner_diameter_m'] = 4.276
    with pytest.raises(WellFileError, match=r"'drillstring.inner_diameter_m' .*inches\?"):
        well_from_dict(raw, source='w.yaml')
    raw = _raw()
    raw['fluid']['density_kg_m3'] = 8.33
    with pytest.raises(WellFileError, match=r"'fluid.density_kg_m3' .*in ppg\? 8.33 ppg = 998"):
        well_from_dict(raw, source='w.yaml')


def test_geometry_fingerprint():
    """Same geometry, same fingerprint; fluid and name do not enter it; a sensor moved does."""
    well = load_well(PAPER)
    raw = _raw()
    raw['name'] = 'renamed'
    raw['fluid']['density_kg_m3'] = 1200.0
    raw['vertical_depth_m'] = 2530.0000001
    same = well_from_dict(raw)
    assert well.geometry_fingerprint() == same.geometry_fingerprint()
    assert well.geometry_fingerprint().startswith('sha256:')
    raw['annulus_sensor_depths_m'] = [2530.0, 1980.0, 1230.0, 331.0]
    assert well_from_dict(raw).geometry_fingerprint() != well.geometry_fingerprint()
