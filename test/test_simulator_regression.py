"""The simulator's defaults leave existing scenarios unchanged (to floating-point rounding).

``test/data/sim_reference.npz`` holds the noise-free series (every 5th
sample) of three short runs simulated with the code before the rheology,
pipe-wall, surface-volume and MPD-controller keys were added: the paper
pack-off scenario and the calibration sweep with their times moved into the
first 3 min, and a 4 min run with a choke pressure controller, a
back-pressure pump and all five incidents. New physics must be opt-in: with
none of its keys set, every value must be the same to 1e-9 relative (the
reference was written on a machine with AVX-512; on one without, numpy's
vector paths round differently, about 1e-11 relative; a change of the physics
moves values by orders of magnitude more). The bundled calibration sweep is
also simulated in full and compared with the committed bag (noise included).
"""

import copy
from pathlib import Path

import numpy as np
from packoff_monitor.bag.series import read_rig_series
from packoff_monitor.rig import channels
from packoff_monitor.sim import scenario_from_dict, simulate
from packoff_monitor.well import load_yaml
import pytest

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / 'bags'
REFERENCE = REPO / 'test' / 'data' / 'sim_reference.npz'
#: Same to floating-point rounding: numpy's SIMD paths differ between CPUs by ~1e-11.
RTOL = 1e-9

MIXED = {
    'well': 'paper_well.yaml', 'duration_s': 240.0, 'seed': 3,
    'pump_flow_l_min': {'steps': [[0, 900], [60, 1100]], 'ramp_s': 20},
    'backpressure_pump_flow_l_min': [[0, 0], [100, 0], [110, 200]],
    'choke': {'pressure_setpoint_pa': 15e5},
    'incidents': [
        {'type': 'gas_influx', 'start_s': 30, 'influx_kg_s': 0.02, 'ramp_s': 10},
        {'type': 'drillstring_washout', 'start_s': 50, 'depth_m': 1500,
         'leak_flow_l_min': 50},
        {'type': 'pack_off', 'start_s': 70, 'depth_m': 1600, 'pressure_drop_pa': 2e5,
         'ramp_s': 30},
        {'type': 'lost_circulation', 'start_s': 120, 'loss_flow_l_min': 30},
        {'type': 'bit_nozzle_plugging', 'start_s': 150, 'plugged_area_fraction': 0.2}]}


def _short(name):
    raw = copy.deepcopy(dict(load_yaml(BAGS / f'{name}.scenario.yaml')))
    raw['duration_s'] = 180.0
    raw.setdefault('noise', {})['reference_s'] = [0.0, 60.0]
    for inc in raw.get('incidents', []):
        inc['start_s'] = 60.0
    if name == 'paper_packoff':
        raw['pump_flow_l_min'] = {'steps': [[0.0, 1000.0], [120.0, 1100.0]], 'ramp_s': 30.0}
    return raw


@pytest.mark.parametrize('name', ['paper_packoff', 'calibration_sweep', 'mixed'])
def test_defaults_reproduce_the_reference_series_exactly(name):
    raw = copy.deepcopy(MIXED) if name == 'mixed' else _short(name)
    result = simulate(scenario_from_dict(raw, source=name, base_dir=BAGS))
    expected = np.load(REFERENCE)[f'{name}_clean']
    # The reference predates the MPD set point channel (a command, not physics).
    sp = [c.key for c in channels(4)].index('mpd_setpoint_pa')
    np.testing.assert_allclose(np.delete(result.clean.matrix[::5], sp, axis=1), expected,
                               rtol=RTOL, atol=0.0)


@pytest.mark.slow   # fast lane: test_defaults_reproduce_the_reference_series_exactly
#                     [calibration_sweep] and test_simulator_bag.py (simulate = its bag)
def test_bundled_calibration_sweep_simulates_to_the_committed_bag():
    from packoff_monitor.sim import load_scenario
    result = simulate(load_scenario(BAGS / 'calibration_sweep.scenario.yaml'))
    bag = read_rig_series(BAGS / 'calibration_sweep', 4, sample_rate_hz=10.0)
    assert len(bag) == len(result.series)
    np.testing.assert_allclose(bag.matrix, result.series.matrix, rtol=RTOL, atol=0.0)
