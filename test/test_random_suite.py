"""The random evaluation suite: reproducible draws that cover issue 12's ranges."""

import math

import numpy as np
from packoff_monitor.sim import scenario_from_dict, simulate
from packoff_monitor.sim.rheology import LaminarLaw, parse_rheology
from packoff_monitor.text import m3_s
from packoff_testbed import random_suite as rs
import pytest

COVER_SEEDS = tuple(range(500, 530))


@pytest.fixture(scope='module')
def wells():
    return [rs.draw_well(rs._rng(s, 0), f'r{s}', s) for s in COVER_SEEDS]


@pytest.fixture(scope='module')
def dev_suite():
    return rs.build_random_suite(rs.DEV_SEEDS)


def test_seed_sets_are_fixed_disjoint_and_large_enough():
    assert len(rs.DEV_SEEDS) >= 6 and len(rs.TEST_SEEDS) >= 6
    assert not set(rs.DEV_SEEDS) & set(rs.TEST_SEEDS)
    assert rs.SEED_SETS == {'dev': rs.DEV_SEEDS, 'test': rs.TEST_SEEDS}
    assert 'never used to choose a design' in rs.__doc__


def test_draws_are_reproducible_from_the_seed():
    a = rs.build_random_suite(rs.DEV_SEEDS[:2], nominal_hours=4.0, incident_runs=1)
    b = rs.build_random_suite(rs.DEV_SEEDS[:2], nominal_hours=4.0, incident_runs=1)
    assert [s.raw for s in a.specs] == [s.raw for s in b.specs]
    assert [w.raw for w in a.wells.values()] == [w.raw for w in b.wells.values()]
    assert a.events == b.events
    # the well does not depend on how many runs are drawn for it
    c = rs.build_random_suite(rs.DEV_SEEDS[:1], nominal_hours=1.0, incident_runs=0)
    assert c.wells['r1201'].raw == a.wells['r1201'].raw
    other = rs.build_random_suite(rs.TEST_SEEDS[:1], nominal_hours=0.0, incident_runs=0)
    assert other.wells['r7301'].raw != a.wells['r1201'].raw


def test_wells_cover_the_ranges(wells):
    depth = [w.raw['vertical_depth_m'] for w in wells]
    assert 1500.0 <= min(depth) < 2200.0 and 4300.0 < max(depth) <= 5000.0
    n_a = {len(w.raw['annulus_sensor_depths_m']) for w in wells}
    assert n_a <= set(range(3, 9)) and {3, 8} <= n_a and len(n_a) >= 5
    holes = {w.raw['hole_diameter_m'] for w in wells}
    assert len(holes) >= 4
    rho = [w.raw['fluid']['density_kg_m3'] for w in wells]
    assert 1000.0 <= min(rho) < 1150.0 and 1650.0 < max(rho) <= 1800.0
    mu = [w.raw['simulator']['fluid_viscosity_pa_s'] for w in wells]
    assert 1e-3 <= min(mu) < 2e-3 and 30e-3 < max(mu) <= 50e-3
    models = {w.raw['rheology']['model'] for w in wells}
    assert models == {'newtonian', 'bingham', 'herschel_bulkley'}
    assert {w.control for w in wells} == {'fixed', 'choke', 'bottom_hole'}
    for w in wells:
        assert w.raw['pipe_wall']['youngs_modulus_pa'] > 0.0
        assert w.raw['casing']['shoe_depth_m'] < w.raw['vertical_depth_m']
        assert w.raw['simulator']['standpipe_volume_m3'] > 0.0
        assert w.raw['simulator']['choke_manifold_volume_m3'] > 0.0
        assert 80.0 <= w.raw['bottom_hole_assembly']['length_m'] <= 300.0
        assert w.nominal['p_p'] < rs.MAX_PUMP_PRESSURE_PA
        d = w.raw['annulus_sensor_depths_m']
        assert d[0] == w.raw['vertical_depth_m'] and np.all(-np.diff(d) >= 150.0)
        w.well   # valid


def test_some_wells_drill_with_laminar_or_transitional_annulus_flow(wells):
    """Re_g (Metzner-Reed, slot) at the lowest drilling rate below 4000 on some wells."""
    low = 0
    for w in wells:
        raw = w.raw
        rh = parse_rheology(raw['rheology'], raw['simulator']['fluid_viscosity_pa_s'], 'x')
        law = LaminarLaw(rh)
        od, hole = raw['drillstring']['outer_diameter_m'], raw['hole_diameter_m']
        area = math.pi / 4 * (hole ** 2 - od ** 2)
        v = m3_s(w.flow_range_l_min[0]) / area
        gap = 0.5 * (hole - od)
        tau = law.wall_stress_pa(np.array([v]), np.array([gap]), np.array([True]))[0]
        re = 96.0 * raw['fluid']['density_kg_m3'] * v * v / (8.0 * tau)
        low += re < 4000.0
    assert low >= 3


def test_the_development_wells_span_the_depths(dev_suite):
    """Shallow and deep wells both in the development set (depths drawn 1500-5000 m)."""
    depths = sorted(rw.raw['vertical_depth_m'] for rw in dev_suite.wells.values())
    assert depths[0] < 2000.0 and depths[-1] > 4500.0
    assert sum(d < 3000.0 for d in depths) >= 3 and sum(d > 3500.0 for d in depths) >= 3


def test_suite_meets_issue_12_sizes(dev_suite):
    for seeds in (rs.DEV_SEEDS, rs.TEST_SEEDS):
        suite = dev_suite if seeds == rs.DEV_SEEDS else rs.build_random_suite(seeds)
        assert len(suite.wells) >= 6
        nominal = [s for s in suite.specs if s.kind == 'nominal']
        watched_h = sum(s.raw['duration_s'] - 2400.0 for s in nominal) / 3600.0
        assert watched_h >= 48.0
        mpd = [s for s in nominal if 'pressure_setpoint_pa' in s.raw['choke']]
        assert sum(s.raw['duration_s'] - 2400.0 for s in mpd) / 3600.0 >= 12.0
        incidents = [i for s in suite.specs for i in s.raw['incidents']]
        assert len(incidents) >= 200
        assert all(not s.raw['incidents'] for s in nominal)


def test_operations_cover_the_ranges(dev_suite):
    ev = [e for evs in dev_suite.events.values() for e in evs]
    kinds = {e[2] for e in ev}
    assert {'rate_change', 'choke_move', 'setpoint_move', 'connection',
            'backpressure_pump'} <= kinds
    moves = [e[1] - e[0] for e in ev if e[2] == 'choke_move']
    assert min(moves) <= 1.0 and max(moves) >= 60.0 and max(moves) <= 120.0
    sizes = [abs(float(e[3].split(' -> ')[1].split()[0]) - float(e[3].split()[0]))
             for e in ev if e[2] == 'choke_move']
    assert min(sizes) < 3.0 and max(sizes) > 10.0
    ramps = [e[1] - e[0] for e in ev if e[2] == 'rate_change']
    assert min(ramps) < 15.0 and max(ramps) > 150.0
    for s in dev_suite.specs:
        if s.kind != 'nominal':
            continue
        rw = dev_suite.wells[s.well_key]
        q = np.array(s.raw['pump_flow_l_min'])[:, 1]
        assert q.max() <= rs.BEYOND_SWEEP * rw.sweep_l_min[1] + 1e-6
        assert np.any(q == 0.0)                             # connections
    beyond = [s for s in dev_suite.specs if np.max(np.array(s.raw['pump_flow_l_min'])[:, 1])
              > dev_suite.wells[s.well_key].sweep_l_min[1]]
    assert len(beyond) >= 3
    mpd = [s for s in dev_suite.specs if 'pressure_setpoint_pa' in s.raw['choke']]
    assert {s.raw['choke']['controlled_pressure'] for s in mpd} == {'choke', 'bottom_hole'}
    bpp = [s for s in mpd if np.max(np.array(s.raw['backpressure_pump_flow_l_min'])[:, 1]) > 0]
    assert len(bpp) >= 2


def test_incidents_cover_the_ranges(dev_suite):
    inc = [(s, i) for s in dev_suite.specs for i in s.raw['incidents']]
    kinds = {'pack_off', 'lost_circulation', 'drillstring_washout', 'gas_influx',
             'bit_nozzle_plugging'}
    assert {i['type'] for _, i in inc} == kinds
    ramps = [i['ramp_s'] for _, i in inc]
    assert min(ramps) < 5.0 and 600.0 < max(ramps) <= 900.0
    drops = [i['pressure_drop_pa'] for _, i in inc if i['type'] == 'pack_off']
    assert min(drops) < 0.8e5 and max(drops) > 4.0e5
    during = [i for _, i in inc if i['name'].endswith('_during_change')]
    assert len(during) >= 0.15 * len(inc)
    for s, i in inc:
        if i['type'] == 'pack_off':
            well = dev_suite.wells[s.well_key].well
            assert 0.0 < i['depth_m'] < well.vertical_depth_m
            assert np.min(np.abs(np.array(well.annulus_sensor_depths_m) - i['depth_m'])) >= 25.
        assert i['start_s'] >= rs.QUIET_S
    # gas closes its run; every segment of some well gets a pack-off
    for s in dev_suite.specs:
        if s.kind == 'incident':
            assert s.raw['incidents'][-1]['type'] == 'gas_influx'
            assert 'hold_s' not in s.raw['incidents'][-1]
    segs = {(s.well_key, dev_suite.wells[s.well_key].well.segment_of_depth(i['depth_m']))
            for s, i in inc if i['type'] == 'pack_off'}
    assert len(segs) >= 20


def test_runs_validate_and_start_in_steady_state(dev_suite):
    for s in dev_suite.specs:
        scenario_from_dict(s.raw, source=s.name, well=dev_suite.wells[s.well_key].well)
    for rw in dev_suite.wells.values():
        scenario_from_dict(rs.calibration_raw(rw), source=rw.key, well=rw.well)


@pytest.mark.slow   # fast lane: test_runs_validate_and_start_in_steady_state (the drawn runs),
#                     test_simulator_physics.py::test_mpd_holds_the_bottom_hole_* (MPD set point)
def test_a_drawn_mpd_run_simulates_and_holds_its_set_point(dev_suite):
    """The first hour and a quarter of an MPD well's fault-free day: finite, set point held."""
    spec = next(s for s in dev_suite.specs if s.kind == 'nominal'
                and s.raw['choke'].get('controlled_pressure') == 'bottom_hole')
    rw = dev_suite.wells[spec.well_key]
    raw = dict(spec.raw, duration_s=2700.0)
    res = simulate(scenario_from_dict(raw, source=spec.name, well=rw.well))
    m = res.clean.matrix
    assert np.all(np.isfinite(m))
    sp = rw.setpoint_pa
    assert np.max(np.abs(m[:, 8] - sp)) < 0.1e5
