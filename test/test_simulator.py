"""Well simulator: hand calculations, mass balance, incident signatures, noise, scenarios."""

import math
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
from packoff_monitor.errors import ScenarioError
from packoff_monitor.sim import load_scenario, scenario_from_dict, simulate
from packoff_monitor.sim.physics import open_fraction_for_loss, restriction_loss_coefficient
from packoff_monitor.text import m3_s
from packoff_monitor.well import GRAVITY_M_S2, load_well, well_from_dict
import pytest

REPO = Path(__file__).resolve().parents[1]
PAPER_WELL = REPO / 'bags' / 'paper_well.yaml'
BAR = 1.0e5
SEED = 20261213

# column indices of RigSeries.matrix (packoff_monitor.rig.channels)
PP, PC, PD, QP, QBPP, QC, UC, SP, PA1 = range(9)


def _well(**changes):
    raw = {'name': 'test-well', 'vertical_depth_m': 2530.0,
           'drillstring': {'inner_diameter_m': 0.1086, 'outer_diameter_m': 0.127},
           'hole_diameter_m': 0.2159,
           'annulus_sensor_depths_m': [2530.0, 1980.0, 1230.0, 330.0],
           'fluid': {'density_kg_m3': 1000.0, 'bulk_modulus_pa': 2.2e9},
           'choke_downstream_pressure_pa': 1.0e5}
    raw.update(changes)
    return well_from_dict(raw)


def _run(well=None, **raw):
    base = {'duration_s': 60.0, 'pump_flow_l_min': 1000.0, 'seed': SEED,
            'noise': {'relative_std': 0.0}}
    base.update(raw)
    return simulate(scenario_from_dict(base, well=well or load_well(PAPER_WELL)))


# ------------------------------------------------------------------ hand calculations

def _haaland(re, rel_roughness):
    """Haaland (1983): 1/sqrt(f) = -1.8 log10((e/D/3.7)^1.11 + 6.9/Re)."""
    return (-1.8 * math.log10((rel_roughness / 3.7) ** 1.11 + 6.9 / re)) ** -2


def _colebrook(re, rel_roughness):
    """Colebrook-White, by fixed-point iteration (an independent check of Haaland)."""
    x = 0.02 ** -0.5
    for _ in range(50):
        x = -2.0 * math.log10(rel_roughness / 3.7 + 2.51 * x / re)
    return x ** -2


def test_steady_state_matches_hand_calculation_incompressible():
    """Plain pipe and annulus (no tool joints, no BHA), near-incompressible water.

    Expected: p_c from the choke law, p_a1 = p_c + rho g h + Darcy-Weisbach
    (Haaland) friction, p_d = p_a1 + nozzle loss, p_p = p_d - rho g h + friction.
    """
    well = _well(bottom_hole_assembly={'length_m': 0.0}, tool_joints={'spacing_m': 0.0},
                 bit={'nozzle_area_m2': 2.9e-4, 'discharge_coefficient': 0.95},
                 mpd_choke={'cv_max_m2': 1.0e-3},
                 fluid={'density_kg_m3': 1000.0, 'bulk_modulus_pa': 1.0e13})
    res = _run(well, duration_s=5.0)
    m = res.clean.matrix[-1]
    rho, mu, h, g = 1000.0, 1.0e-3, 2530.0, GRAVITY_M_S2
    q = m3_s(1000.0)
    # choke: q = Cv(50 %) sqrt(dp / rho), Cv(50 %) = 0.5e-3 m^2
    p_c = 1.0e5 + rho * (q / 0.5e-3) ** 2
    # annulus: hydraulic diameter D_h = D_hole - D_pipe, roughness 0.3 mm
    area_a = math.pi / 4 * (0.2159 ** 2 - 0.127 ** 2)
    dh = 0.2159 - 0.127
    v_a = q / area_a
    f_a = _haaland(rho * v_a * dh / mu, 3.0e-4 / dh)
    fric_a = f_a * h / dh * rho * v_a ** 2 / 2
    p_a1 = p_c + rho * g * h + fric_a
    p_d = p_a1 + rho * q ** 2 / (2 * 0.95 ** 2 * 2.9e-4 ** 2)
    area_d = math.pi / 4 * 0.1086 ** 2
    v_d = q / area_d
    f_d = _haaland(rho * v_d * 0.1086 / mu, 4.6e-5 / 0.1086)
    fric_d = f_d * h / 0.1086 * rho * v_d ** 2 / 2
    p_p = p_d - rho * g * h + fric_d
    assert m[PC] == pytest.approx(p_c, abs=300.0)
    assert m[PA1] == pytest.approx(p_a1, abs=500.0)
    assert m[PD] == pytest.approx(p_d, abs=500.0)
    assert m[PP] == pytest.approx(p_p, abs=500.0)
    # Haaland is within 2 % of Colebrook at these Reynolds numbers
    assert f_d == pytest.approx(_colebrook(rho * v_d * 0.1086 / mu, 4.6e-5 / 0.1086), rel=0.02)


def test_laminar_friction_is_hagen_poiseuille():
    from packoff_monitor.sim.physics import friction_pressure_drop_pa
    mu, d, length = 0.05, 0.1, 100.0
    area = math.pi / 4 * d ** 2
    q = 1.0e-4                     # Re = rho v D / mu ~ 25: laminar
    dp = friction_pressure_drop_pa(q, 1000.0, area, d, length, 4.6e-5, mu)
    assert dp == pytest.approx(128 * mu * length * q / (math.pi * d ** 4), rel=1e-9)


def test_compressible_hydrostatics_at_zero_flow():
    """No flow: dp/dz = rho_0 g (1 + (p - p_atm) / beta).

    So p - p_atm + beta grows as exp(rho_0 g z / beta) from its value at the choke.
    """
    well = _well()
    res = _run(well, duration_s=5.0, pump_flow_l_min=0.0)
    m = res.clean.matrix[-1]
    beta, rho, g = 2.2e9, 1000.0, GRAVITY_M_S2
    for depth, p in zip(well.annulus_sensor_depths_m, m[PA1:]):
        expected = (1.0e5 - 1.0e5 + beta) * math.exp(rho * g * depth / beta) - beta + 1.0e5
        assert p == pytest.approx(expected, abs=20.0)
    # the density gain over 2530 m is worth ~ 1.4 bar against rho_0 g h
    assert m[PA1] - (1.0e5 + rho * g * 2530.0) > 1.0 * BAR
    assert m[PP] == pytest.approx(1.0e5, abs=1.0)


# ------------------------------------------------------------------------ mass balance

def test_mass_balance_steady_state_and_backpressure_pump():
    res = _run(duration_s=30.0, backpressure_pump_flow_l_min=200.0)
    m = res.clean.matrix
    assert np.allclose(m[:, QC], m3_s(1200.0), rtol=1e-9)
    res = _run(duration_s=30.0)
    assert np.allclose(res.clean.matrix[:, QC], res.clean.matrix[:, QP], rtol=1e-9)


def test_mass_balance_with_lost_circulation():
    res = _run(duration_s=600.0, sample_rate_hz=2.0, incidents=[
        {'type': 'lost_circulation', 'start_s': 30.0, 'ramp_s': 10.0, 'loss_flow_l_min': 60.0}])
    m = res.clean.matrix
    loss = res.truth.magnitude['lost_circulation_1']
    # settled: in - out = loss
    assert m[-1, QP] - m[-1, QC] == pytest.approx(loss[-1], rel=1e-3)
    assert loss[-1] > m3_s(30.0)
    # in transit (compressibility) the imbalance differs, but settles within the run
    assert abs(m[-1, QP] - m[-1, QC] - loss[-1]) < 1e-3 * m3_s(60.0)


def test_pump_ramp_reaches_new_steady_flow():
    res = _run(duration_s=120.0, sample_rate_hz=5.0,
               pump_flow_l_min={'steps': [[0, 1000], [20, 1100]], 'ramp_s': 30.0})
    t, m = res.clean.t_s, res.clean.matrix
    assert m[t.searchsorted(35.0), QP] == pytest.approx(m3_s(1050.0), rel=1e-6)
    assert m[-1, QC] == pytest.approx(m3_s(1100.0), rel=1e-4)
    assert m[-1, PP] > m[0, PP] + 1.0 * BAR


# -------------------------------------------------------------------------- pack-off

def test_packoff_raises_pressures_below_not_above_and_hits_target():
    res = _run(duration_s=300.0, sample_rate_hz=2.0, incidents=[
        {'type': 'pack_off', 'depth_m': 1600.0, 'start_s': 50.0, 'ramp_s': 60.0,
         'hold_s': 60.0, 'release_s': 30.0, 'pressure_drop_pa': 2.0e5}])
    t, m = res.clean.t_s, res.clean.matrix
    before, during = m[t.searchsorted(40.0)], m[t.searchsorted(160.0)]
    delta = during - before
    # sensors 1 (2530 m) and 2 (1980 m) are below 1600 m, 3 and 4 above
    assert delta[PA1] == pytest.approx(2.0e5, rel=0.03)
    assert delta[PA1 + 1] == pytest.approx(2.0e5, rel=0.03)
    assert abs(delta[PA1 + 2]) < 0.01 * BAR
    assert abs(delta[PA1 + 3]) < 0.01 * BAR
    assert abs(delta[PC]) < 0.01 * BAR
    assert delta[PP] == pytest.approx(2.0e5, rel=0.03)
    assert delta[PD] == pytest.approx(2.0e5, rel=0.03)
    inc = res.truth.incidents[0]
    assert (inc.segment, inc.start_s, inc.end_s) == (2, 50.0, 200.0)
    assert inc.peak_pressure_drop_pa == pytest.approx(2.0e5, rel=0.02)
    drop = res.truth.packoff_pressure_drop_pa
    assert np.all(drop[t < 50.0] == 0.0) and np.all(np.abs(drop[t > 201.0]) < 1.0)
    # the truth drop is what the annulus sensors across the pack-off see
    assert drop[t.searchsorted(160.0)] == pytest.approx(delta[PA1 + 1], rel=0.01)
    # incipient: the drop grows steadily while the area closes, half-way at mid-ramp
    ramp = drop[(t > 50.0) & (t < 110.0)]
    assert np.all(np.diff(ramp) > 0.0)
    assert drop[t.searchsorted(80.0)] == pytest.approx(1.0e5, rel=0.05)


@settings(max_examples=12, deadline=None, derandomize=True)
@given(depth_m=st.floats(5.0, 2530.0), drop_bar=st.floats(0.5, 5.0))
def test_packoff_of_any_depth_and_size_hits_its_target(depth_m, drop_bar):
    res = _run(duration_s=60.0, sample_rate_hz=2.0, incidents=[
        {'type': 'pack_off', 'depth_m': depth_m, 'start_s': 10.0, 'ramp_s': 10.0,
         'pressure_drop_pa': drop_bar * BAR}])
    well = res.scenario.well
    inc = res.truth.incidents[0]
    assert inc.segment == well.segment_of_depth(depth_m)
    assert inc.peak_pressure_drop_pa == pytest.approx(drop_bar * BAR, rel=2e-3)
    delta = res.clean.matrix[-1] - res.clean.matrix[0]
    for i, sensor_m in enumerate(well.annulus_sensor_depths_m):
        if sensor_m < depth_m - 1e-6:     # above the pack-off: unchanged
            assert abs(delta[PA1 + i]) < 0.01 * BAR
        else:                             # below: raised by the drop
            assert delta[PA1 + i] == pytest.approx(drop_bar * BAR, rel=0.01)


def test_restriction_loss_coefficient_inverse():
    for k in (0.5, 10.0, 1000.0, 1e5):
        a = open_fraction_for_loss(k)
        assert 0.0 < a < 1.0
        assert restriction_loss_coefficient(a) == pytest.approx(k, rel=1e-9)
    assert restriction_loss_coefficient(1.0) == pytest.approx(0.0, abs=1e-12)


# ------------------------------------------------------------------ incident signatures

def _apparent(m, rho_g_h):
    """Apparent frictions (eq. 1e-1g with the nominal density) and Delta q from one sample."""
    return np.array([m[PP] + rho_g_h - m[PD],        # F_d ~ theta_d
                     m[PD] - m[PA1],                 # F_b ~ theta_b
                     m[PA1] - m[PC] - rho_g_h,       # F_a ~ theta_a
                     m[QC] - m[QP] - m[QBPP]])       # Delta q


def _sign(delta):
    f_scale = max(np.max(np.abs(delta[:3])), 1.0)
    zero_f = max(0.05 * BAR, 0.02 * f_scale)
    signs = [0 if abs(d) < zero_f else int(np.sign(d)) for d in delta[:3]]
    signs.append(0 if abs(delta[3]) < m3_s(1.0) else int(np.sign(delta[3])))
    return tuple(signs)


#: (incident, magnitude keys, expected signs of (F_d, F_b, F_a, Delta q)); the paper's
#: Table 1 row is in the comment where physics in a vertical well disagrees.
SIGNATURES = [
    ('lost_circulation', {'loss_flow_l_min': 50.0}, (0, 0, -1, -1)),
    ('drillstring_washout', {'depth_m': 1500.0, 'leak_flow_l_min': 100.0}, (-1, -1, -1, 0)),
    # Table 1: (0, 0, +, +); the lighter gas-cut column lowers p_a1 - p_c - rho g h
    ('gas_influx', {'influx_kg_s': 0.01}, (0, 0, -1, 1)),
    ('bit_nozzle_plugging', {'plugged_area_fraction': 0.2}, (0, 1, 0, 0)),
    ('pack_off', {'depth_m': 1600.0, 'pressure_drop_pa': 2.0e5}, (0, 0, 1, 0)),
]


@pytest.mark.parametrize('kind, magnitude, expected', SIGNATURES,
                         ids=[s[0] for s in SIGNATURES])
def test_incident_signature(kind, magnitude, expected):
    duration = 1200.0 if kind == 'gas_influx' else 300.0
    res = _run(duration_s=duration, sample_rate_hz=2.0, numerics={'max_cell_m': 60.0},
               incidents=[dict(type=kind, start_s=50.0, ramp_s=10.0, **magnitude)])
    well = res.scenario.well
    rho_g_h = well.density_kg_m3 * GRAVITY_M_S2 * well.vertical_depth_m
    m = res.clean.matrix
    delta = _apparent(m[-1], rho_g_h) - _apparent(m[res.clean.t_s.searchsorted(45.0)],
                                                  rho_g_h)
    assert _sign(delta) == expected, delta


def test_gas_influx_expands_toward_surface():
    res = _run(duration_s=1500.0, sample_rate_hz=1.0, numerics={'max_cell_m': 60.0},
               incidents=[{'type': 'gas_influx', 'start_s': 10.0, 'ramp_s': 5.0,
                           'influx_kg_s': 0.01}])
    m = res.clean.matrix
    out_gain = m[:, QC] - m[:, QP]
    # gas reaches the upper annulus after ~ 2530 m / (0.7 + 0.5) m/s: outflow then grows
    assert out_gain[-1] > 2.0 * out_gain[300] > 0.0
    assert m[-1, PA1] < m[0, PA1] - 0.1 * BAR      # the lighter column
    assert res.truth.incidents[0].peak_magnitude == pytest.approx(0.01, rel=0.3)


@pytest.mark.parametrize('law', ['opening_pi', 'model_based'])
def test_gas_influx_after_a_rate_change_under_back_pressure_control_comes_in(law):
    # The well's pressure at the influx's start is the one at the flow then: a choke
    # controller holding 20 bar through a step 1000 -> 700 L/min closes the choke, and
    # the influx, 5 bar underbalanced there, comes in at the rate asked.
    res = _run(duration_s=400.0, sample_rate_hz=1.0, numerics={'max_cell_m': 60.0},
               choke={'pressure_setpoint_pa': 20.0e5, 'law': law, 'max_rate_pct_s': 2.0},
               pump_flow_l_min={'steps': [[0, 1000], [30, 700]], 'ramp_s': 30.0},
               incidents=[{'type': 'gas_influx', 'start_s': 300.0, 'ramp_s': 5.0,
                           'influx_kg_s': 0.01}])
    assert res.clean.matrix[-1, PC] == pytest.approx(20.0e5, abs=0.2 * BAR)
    assert res.truth.incidents[0].peak_magnitude == pytest.approx(0.01, rel=0.3)


def test_choke_pressure_controller_holds_setpoint():
    res = _run(duration_s=300.0, sample_rate_hz=2.0,
               choke={'pressure_setpoint_pa': 20.0e5},
               pump_flow_l_min={'steps': [[0, 1000], [30, 1100]], 'ramp_s': 30.0})
    m = res.clean.matrix
    assert m[0, PC] == pytest.approx(20.0e5, abs=0.05 * BAR)
    assert m[-1, PC] == pytest.approx(20.0e5, abs=0.05 * BAR)
    assert m[-1, UC] > m[0, UC]


# ------------------------------------------------------------------------------ noise

def test_noise_statistics_and_seed():
    res = _run(duration_s=400.0, noise={'relative_std': 0.001}, incidents=[
        {'type': 'pack_off', 'depth_m': 1600.0, 'start_s': 300.0, 'pressure_drop_pa': 1e5}])
    ref = res.clean.t_s < 300.0
    clean, noisy = res.clean.matrix, res.series.matrix
    err = (noisy - clean)[ref]
    mean = np.abs(clean[ref].mean(axis=0))
    for j in range(clean.shape[1]):
        if j == SP:                             # a fixed choke: no MPD set point
            assert np.isnan(clean[:, j]).all() and np.isnan(noisy[:, j]).all()
            continue
        if j in (UC, QBPP):
            assert np.all(err[:, j] == 0.0)     # a command / a zero channel: no noise
            continue
        assert err[:, j].std() == pytest.approx(0.001 * mean[j], rel=0.05)
        assert abs(err[:, j].mean()) < 4 * 0.001 * mean[j] / math.sqrt(len(err))
    np.testing.assert_allclose(res.noise_std[PP], 0.001 * mean[PP], rtol=1e-12)
    again = _run(duration_s=400.0, noise={'relative_std': 0.001}, incidents=[
        {'type': 'pack_off', 'depth_m': 1600.0, 'start_s': 300.0, 'pressure_drop_pa': 1e5}])
    np.testing.assert_array_equal(again.series.matrix, noisy)
    other = _run(duration_s=60.0, seed=SEED + 1, noise={'relative_std': 0.001})
    n = len(other.series)                   # another seed: other noise from the first sample
    assert n > 500 and not np.array_equal(other.series.matrix[:, PP], noisy[:n, PP])


def test_noise_on_choke_opening_when_asked():
    res = _run(duration_s=50.0, noise={'relative_std': 0.01, 'choke_opening': True})
    err = res.series.matrix[:, UC] - res.clean.matrix[:, UC]
    assert err.std() == pytest.approx(0.5, rel=0.2)


# ------------------------------------------------------------------ scenario validation

BAD = [
    ({'duration_s': None}, 'duration_s'),
    ({'duration_s': -1.0}, 'duration_s'),
    ({'pump_flow_l_min': 'lots'}, 'pump_flow_l_min'),
    ({'pump_flow_l_min': [[10, 1000], [5, 900]]}, 'pump_flow_l_min[1]'),
    ({'pump_flow_l_min': {'steps': [[0, 1000]], 'ramp': 3}}, 'pump_flow_l_min'),
    ({'seed': -3}, 'seed'),
    ({'noise': {'relative_std': 2.0}}, 'noise.relative_std'),
    ({'noise': {'reference_s': [100, 50]}}, 'noise.reference_s'),
    ({'choke': {'opening_pct': 50, 'pressure_setpoint_pa': 1e6}}, 'choke'),
    ({'choke': {'opening_pct': 0.0}}, 'choke.opening_pct'),
    ({'colour': 'red'}, 'colour'),
    ({'incidents': [{'type': 'kick', 'start_s': 1}]}, 'incidents[0].type'),
    ({'incidents': [{'type': 'pack_off', 'start_s': 1, 'pressure_drop_pa': 1e5}]},
     'incidents[0].depth_m'),
    ({'incidents': [{'type': 'pack_off', 'start_s': 1, 'depth_m': 9000,
                     'pressure_drop_pa': 1e5}]}, 'incidents[0].depth_m'),
    ({'incidents': [{'type': 'pack_off', 'start_s': 1, 'depth_m': 900}]}, 'incidents[0]'),
    ({'incidents': [{'type': 'pack_off', 'start_s': 1, 'depth_m': 900, 'ramp_s': -5,
                     'pressure_drop_pa': 1e5}]}, 'incidents[0].ramp_s'),
    ({'incidents': [{'type': 'gas_influx', 'start_s': 1, 'influx_kg_s': 0.1,
                     'leak_flow_l_min': 3}]}, 'incidents[0]'),
    ({'incidents': [{'type': 'bit_nozzle_plugging', 'start_s': 1,
                     'plugged_area_fraction': 1.0}]}, 'incidents[0].plugged_area_fraction'),
]


@pytest.mark.parametrize('change, key', BAD, ids=[k for _, k in BAD])
def test_scenario_errors_name_file_and_key(change, key):
    raw = {'duration_s': 100.0, 'pump_flow_l_min': 1000.0}
    raw.update(change)
    raw = {k: v for k, v in raw.items() if v is not None}
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(raw, source='bad.yaml', well=load_well(PAPER_WELL))
    text = str(err.value)
    assert text.startswith('bad.yaml: ') and key in text and '\n' not in text


def test_scenario_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match='file not found'):
        load_scenario(tmp_path / 'none.yaml')
    (tmp_path / 's.yaml').write_text('well: missing_well.yaml\nduration_s: 10\n'
                                     'pump_flow_l_min: 1000\n')
    with pytest.raises(ScenarioError, match=r"s\.yaml: key 'well'.*missing_well"):
        load_scenario(tmp_path / 's.yaml')
    (tmp_path / 'y.yaml').write_text('duration_s: [1,\n')
    with pytest.raises(ScenarioError, match='not valid YAML'):
        load_scenario(tmp_path / 'y.yaml')


def test_bundled_scenarios_load():
    for name in ('paper_packoff', 'calibration_sweep'):
        sc = load_scenario(REPO / 'bags' / f'{name}.scenario.yaml')
        assert sc.well.name == 'paper-well'
    sc = load_scenario(REPO / 'bags' / 'paper_packoff.scenario.yaml')
    assert [load_well(PAPER_WELL).segment_of_depth(i.depth_m) for i in sc.incidents] == [1, 2, 3]
    assert min(i.start_s for i in sc.incidents) >= 2400.0


@pytest.mark.subprocess
def test_sim_imports_no_ros():
    import subprocess
    import sys
    code = ('import sys, packoff_monitor.sim; '
            'assert not [m for m in sys.modules if m.startswith(("rclpy", "rosbags"))]')
    subprocess.run([sys.executable, '-c', code], check=True, cwd=REPO)
