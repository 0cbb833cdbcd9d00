"""The evaluation's cache of simulated runs returns what the simulator returns."""

import numpy as np
from packoff_monitor.core.synthetic import paper_well
from packoff_monitor.sim import scenario_from_dict, simulate
from packoff_testbed import sim_cache

RAW = {'duration_s': 60.0, 'sample_rate_hz': 10.0, 'seed': 7,
       'noise': {'relative_std': 0.001}, 'pump_flow_l_min': 1000.0,
       'backpressure_pump_flow_l_min': 0.0, 'choke': {'opening_pct': 50.0},
       'incidents': [{'type': 'pack_off', 'name': 'p', 'start_s': 20.0, 'ramp_s': 10.0,
                      'hold_s': 10.0, 'release_s': 10.0, 'depth_m': 1600.0,
                      'pressure_drop_pa': 2.0e5}]}


def _same(a, b):
    np.testing.assert_array_equal(a.series.t_s, b.series.t_s)
    np.testing.assert_array_equal(a.series.matrix, b.series.matrix)
    np.testing.assert_array_equal(a.truth.packoff_pressure_drop_pa,
                                  b.truth.packoff_pressure_drop_pa)


def test_a_cached_run_is_the_simulated_one_and_a_changed_scenario_is_not(tmp_path):
    well = paper_well()
    direct = simulate(scenario_from_dict(RAW, source='r', well=well))
    first = sim_cache.simulate_cached(RAW, 'r', well, tmp_path)
    files = list(tmp_path.glob('*.pkl'))
    assert len(files) == 1 and not list(tmp_path.glob('*.tmp'))
    _same(first, direct)
    _same(sim_cache.simulate_cached(RAW, 'r', well, tmp_path), direct)   # read back
    other = dict(RAW, seed=8)
    assert sim_cache.run_key(other, 'r', well) != sim_cache.run_key(RAW, 'r', well)
    changed = sim_cache.simulate_cached(other, 'r', well, tmp_path)
    assert len(list(tmp_path.glob('*.pkl'))) == 2
    assert not np.array_equal(changed.series.matrix, direct.series.matrix)


def test_an_unreadable_cache_file_is_simulated_again(tmp_path):
    well = paper_well()
    path = tmp_path / f'{sim_cache.run_key(RAW, "r", well)}.pkl'
    path.write_bytes(b'cut short')
    got = sim_cache.simulate_cached(RAW, 'r', well, tmp_path)
    _same(got, simulate(scenario_from_dict(RAW, source='r', well=well)))
    assert path.stat().st_size > 100


def test_without_a_directory_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.delenv(sim_cache.CACHE_ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    sim_cache.simulate_cached(RAW, 'r', paper_well())
    assert not list(tmp_path.iterdir())
