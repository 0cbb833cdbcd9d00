"""The simulator's opt-in physics against closed forms and hand calculations.

Yield-stress muds (Bingham, Herschel-Bulkley), pipe-wall and casing
compliance, the surface volumes, gas expanding as it rises, and the MPD
choke controller on a surface or bottom-hole set point.
"""

import math
from pathlib import Path

import numpy as np
from packoff_monitor.errors import ScenarioError
from packoff_monitor.sim import scenario_from_dict, simulate
from packoff_monitor.sim.physics import Forcing, WellModel
from packoff_monitor.sim.rheology import (LaminarLaw, mean_velocity_pipe, mean_velocity_slot,
                                          Rheology)
from packoff_monitor.text import m3_s
from packoff_monitor.well import GRAVITY_M_S2, load_well, well_from_dict
import pytest
from scipy.optimize import brentq

REPO = Path(__file__).resolve().parents[1]
PAPER_WELL = REPO / 'bags' / 'paper_well.yaml'
BAR = 1.0e5
PC, PA1, UC = 1, 8, 6


def _well(**extra):
    raw = {'name': 'test-well', 'vertical_depth_m': 2000.0,
           'drillstring': {'inner_diameter_m': 0.1086, 'outer_diameter_m': 0.127},
           'hole_diameter_m': 0.2159,
           'annulus_sensor_depths_m': [2000.0, 1500.0, 1000.0, 500.0],
           'fluid': {'density_kg_m3': 1200.0, 'bulk_modulus_pa': 2.0e9},
           'choke_downstream_pressure_pa': 1.0e5,
           'tool_joints': {'spacing_m': 0.0}, 'bottom_hole_assembly': {'length_m': 0.0}}
    raw.update(extra)
    return well_from_dict(raw)


# ------------------------------------------------------------------------ rheology

BINGHAM = Rheology(yield_stress_pa=8.0, consistency_pa_sn=0.03, flow_index=1.0)


@pytest.mark.parametrize('tau_w', [9.0, 12.0, 30.0, 200.0])
def test_bingham_laminar_laws_are_buckingham_reiner(tau_w):
    xi = 8.0 / tau_w
    d, h = 0.1, 0.04
    pipe = tau_w * d / (8 * 0.03) * (1 - 4 * xi / 3 + xi ** 4 / 3)
    slot = tau_w * h / (6 * 0.03) * (1 - 1.5 * xi + 0.5 * xi ** 3)
    assert mean_velocity_pipe(tau_w, BINGHAM, d) == pytest.approx(pipe, rel=1e-12)
    assert mean_velocity_slot(tau_w, BINGHAM, h) == pytest.approx(slot, rel=1e-12)
    assert mean_velocity_pipe(7.9, BINGHAM, d) == 0.0      # below the yield stress: no flow


def test_herschel_bulkley_without_yield_is_the_power_law():
    """tau_y = 0: v = n R/(3n+1) (tau_w/K)^(1/n) (pipe), n h/(2(2n+1)) (tau_w/K)^(1/n) (slot)."""
    rh = Rheology(0.0, 0.4, 0.6)
    tw, d, h = 15.0, 0.1, 0.04
    assert mean_velocity_pipe(tw, rh, d) == pytest.approx(
        0.6 * 0.05 / 2.8 * (tw / 0.4) ** (1 / 0.6), rel=1e-12)
    assert mean_velocity_slot(tw, rh, h) == pytest.approx(
        0.6 * h / (2 * 2.2) * (tw / 0.4) ** (1 / 0.6), rel=1e-12)


@pytest.mark.parametrize('rh', [BINGHAM, Rheology(4.0, 0.5, 0.65), Rheology(0.0, 0.02, 1.0)])
def test_laminar_law_inverts_the_exact_law(rh):
    law = LaminarLaw(rh)
    v = np.array([1e-3, 0.05, 0.3, 1.0, 3.0])
    for slot, size in ((False, 0.1), (True, 0.044)):
        tau = law.wall_stress_pa(v, np.full(5, size), np.full(5, slot))
        fn = mean_velocity_slot if slot else mean_velocity_pipe
        np.testing.assert_allclose(fn(tau, rh, size), v, rtol=2e-4)


def test_bingham_textbook_gradient_when_the_yield_is_small_against_the_wall_stress():
    """Bourgoyne et al. (1986) eqs. 4.59, 4.66 drop the xi^3, xi^4 terms: fine at small xi."""
    law = LaminarLaw(BINGHAM)
    v, d, h = 20.0, 0.1, 0.04        # xi = tau_y / tau_w ~ 0.15 (pipe), 0.25 (slot)
    tau_p = law.wall_stress_pa(np.array([v]), np.array([d]), np.array([False]))[0]
    tau_s = law.wall_stress_pa(np.array([v]), np.array([h]), np.array([True]))[0]
    assert 4 * tau_p / d == pytest.approx(32 * 0.03 * v / d ** 2 + 16 * 8.0 / (3 * d),
                                          rel=0.005)
    assert 2 * tau_s / h == pytest.approx(12 * 0.03 * v / h ** 2 + 3 * 8.0 / h, rel=0.005)


def test_bingham_annulus_pressure_gradient_in_the_simulator_is_the_exact_slot_law():
    """Laminar Bingham mud in the annulus: p_a,i - p_a,i+1 = rho g dz + (2 tau_w / h) dz.

    tau_w from the exact slot law (solved here by root finding), gap h =
    (D_hole - D_pipe)/2; near-incompressible mud so the hydrostatics is rho g dz.
    """
    well = _well(fluid={'density_kg_m3': 1200.0, 'bulk_modulus_pa': 1.0e13},
                 rheology={'model': 'bingham', 'yield_point_pa': 8.0,
                           'plastic_viscosity_pa_s': 0.03})
    q = m3_s(300.0)
    res = simulate(scenario_from_dict({'duration_s': 5.0, 'pump_flow_l_min': 300.0,
                                       'noise': {'relative_std': 0.0}}, well=well))
    m = res.clean.matrix[-1]
    area = math.pi / 4 * (0.2159 ** 2 - 0.127 ** 2)
    gap = (0.2159 - 0.127) / 2
    v = q / area
    tau_w = brentq(lambda t: mean_velocity_slot(t, BINGHAM, gap) - v, 8.0 + 1e-9, 1e4)
    re_g = 96.0 / (8 * tau_w / (1200.0 * v * v))
    assert re_g < 2000.0                                  # laminar: the law applies alone
    grad = 2 * tau_w / gap
    rho = 1200.0 * (1 + (m[PA1] - 1e5) / 1e13)
    for i in range(3):
        dz = well.annulus_sensor_depths_m[i] - well.annulus_sensor_depths_m[i + 1]
        dp = m[PA1 + i] - m[PA1 + i + 1]
        assert dp == pytest.approx(rho * GRAVITY_M_S2 * dz + grad * dz, rel=1e-4)
    # and the yield stress is most of it: a Newtonian mud of the plastic viscosity loses less
    assert grad > 2.0 * 12 * 0.03 * v / gap ** 2


def test_viscous_mud_goes_through_the_laminar_turbulent_transition():
    """Re_g at the annulus wall rises through 2000-4000 between 300 and 2500 L/min."""
    rh = Rheology(2.0, 0.05, 0.75)
    law = LaminarLaw(rh)
    area = math.pi / 4 * (0.2159 ** 2 - 0.127 ** 2)
    gap = (0.2159 - 0.127) / 2
    res = []
    for q in (300.0, 2500.0):
        v = m3_s(q) / area
        tau = law.wall_stress_pa(np.array([v]), np.array([gap]), np.array([True]))[0]
        res.append(96.0 * 1200.0 * v * v / (8 * tau))
    assert res[0] < 2000.0 < 4000.0 < res[1]


# ------------------------------------------------------------------------ compliance

def _stored_volume_identity(well, q0, q1, steps=400, dt=0.1):
    """Pump q0 -> q1 into the well; return the volumes in - out of the well and of the bore.

    Returns (model, well net volume, bore net volume (pump - bit), node
    pressures before, after).
    """
    model = WellModel(well)
    fc = Forcing(m3_s(q0), 0.0, 50.0, model.params.nozzle_area_m2, np.zeros(model.n), [], [])
    st = model.steady(fc)
    p0 = (st.p_d.copy(), st.p_a.copy())
    fc.pump_m3_s = m3_s(q1)
    net = bore = 0.0
    for _ in range(steps):
        model.step(st, fc, dt)
        net += dt * (fc.pump_m3_s - model.flows.choke_m3_s)
        bore += dt * (fc.pump_m3_s - st.q_b)
    return model, net, bore, p0, (st.p_d, st.p_a)


def test_pipe_wall_compliance_is_the_thin_wall_formula():
    """Bore storage = sum V/beta dp_d + C_w d(p_d - p_a), C_w = V_bore D/(E e).

    Wylie & Streeter (1993): the bore of a thin-walled pipe (diameter D,
    wall e, modulus E) holds dV = V D/(E e) dp more, i.e. the liquid's
    effective bulk modulus is 1/beta_eff = 1/beta + D/(E e), with dp the
    pressure across the wall. The pipe's outer surface moves with the bore
    (thin wall), so the annulus loses what the bore gains and the well as
    a whole stores no more; a casing of diameter D_c, wall e_c adds
    V_c D_c/(E e_c) dp_a to the well. The scheme conserves volume exactly,
    so the pumped-in minus bit (bore) and minus choked-out (well) volumes
    must equal these storages.
    """
    e_pipe, d_in, d_out, d_hole = 2.07e11, 0.1086, 0.127, 0.2159
    wall = 0.5 * (d_out - d_in)
    extra = {'pipe_wall': {'youngs_modulus_pa': e_pipe},
             'casing': {'youngs_modulus_pa': e_pipe, 'wall_thickness_m': 0.012},
             'simulator': {'standpipe_volume_m3': 0.2, 'choke_manifold_volume_m3': 0.7}}
    well = _well(**extra)
    model, net, bore, (pd0, pa0), (pd1, pa1) = _stored_volume_identity(well, 1000.0, 1200.0)
    g = model.grid
    length = np.diff(g.z_m)
    half = np.zeros(len(g.z_m))
    half[:-1] += 0.5 * length
    half[1:] += 0.5 * length
    a_d = math.pi / 4 * d_in ** 2
    a_a = math.pi / 4 * (d_hole ** 2 - d_out ** 2)
    v_d = a_d * half
    v_a = a_a * half
    v_d[0] += 0.2
    v_a[0] += 0.7
    beta = 2.0e9
    c_w = a_d * half * d_in / (e_pipe * wall)
    c_c = math.pi / 4 * d_hole ** 2 * half * d_hole / (e_pipe * 0.012)
    dpd, dpa = pd1 - pd0, pa1 - pa0
    stored_bore = np.sum(v_d / beta * dpd + c_w * (dpd - dpa))
    assert bore == pytest.approx(stored_bore, rel=1e-6)
    assert net == pytest.approx(np.sum(v_d / beta * dpd + v_a / beta * dpa + c_c * dpa),
                                rel=1e-6)
    # beta / beta_eff = 1 + beta D / (E e) = 1.114 for 5" drill pipe in steel and this mud
    ratio = 1.0 + beta * d_in / (e_pipe * wall)
    assert ratio == pytest.approx(1.114, abs=0.002)
    rigid_bore = np.sum(v_d / beta * dpd)
    assert stored_bore / rigid_bore > 1.0 + 0.5 * (ratio - 1.0)
    # and a rigid well stores the rigid amount
    model, net_r, bore_r, (pd0, pa0), (pd1, pa1) = _stored_volume_identity(
        _well(simulator=extra['simulator']), 1000.0, 1200.0)
    assert bore_r == pytest.approx(np.sum(v_d / beta * (pd1 - pd0)), rel=1e-6)
    assert net_r == pytest.approx(np.sum(v_d / beta * (pd1 - pd0) + v_a / beta * (pa1 - pa0)),
                                  rel=1e-6)


def test_surface_volumes_sit_on_the_standpipe_and_choke_nodes():
    g = WellModel(_well(simulator={'standpipe_volume_m3': 0.2,
                                   'choke_manifold_volume_m3': 0.7})).grid
    g0 = WellModel(_well(simulator={'surface_volume_m3': 0.0})).grid
    assert g.volume_d_m3[0] - g0.volume_d_m3[0] == pytest.approx(0.2)
    assert g.volume_a_m3[0] - g0.volume_a_m3[0] == pytest.approx(0.7)
    np.testing.assert_array_equal(g.volume_d_m3[1:], g0.volume_d_m3[1:])


# ------------------------------------------------------------------------------- gas

# Slow (20 min of slug rise, step by step). Fast lane: the same physics, coarser (the influx
# grows toward the surface), test_simulator.py::test_gas_influx_expands_toward_surface
@pytest.mark.slow
def test_gas_slug_rises_at_its_drift_velocity_and_expands_as_the_ideal_gas_law():
    """A 20 s gas influx rises at mixture + slip velocity, conserves its mass, V ∝ 1/p.

    Ideal gas: V_g = m R T / (M p). As the slug climbs from ~1900 m to ~900 m
    its volume must grow by the ratio of the pressures at its centre of mass.
    """
    well = _well()
    model = WellModel(well, max_cell_m=25.0)
    g, par = model.grid, model.params
    fc = Forcing(m3_s(1000.0), 0.0, 50.0, par.nozzle_area_m2, np.zeros(model.n), [], [])
    st = model.steady(fc)
    fc.gas = (0.05 / 5e5, st.p_a[-1] + 5e5)
    dt, mass_in = 0.1, 0.0
    for _ in range(200):
        model.step(st, fc, dt)
        mass_in += dt * model.flows.gas_influx_kg_s
    fc.gas = None
    rt_m = 8.314 * par.temperature_k / par.gas_molar_mass_kg_mol

    def slug():
        m = st.m_g
        z = float(np.sum(m * g.z_m) / np.sum(m))
        vol = float(np.sum(m * rt_m / st.p_a))
        p_c = float(np.interp(z, g.z_m, st.p_a))
        return z, vol, p_c, float(np.sum(m))

    z1, v1, p1, m1 = slug()
    t_rise = 0.0
    while slug()[0] > 900.0:
        model.step(st, fc, dt)
        t_rise += dt
    z2, v2, p2, m2 = slug()
    # upwind advection smears the front a little: a trace reaches the choke
    assert m1 == pytest.approx(mass_in, rel=1e-9) and m2 == pytest.approx(m1, rel=1e-5)
    v_mix = m3_s(1000.0) / g.area_a_m2[0]
    assert (z1 - z2) / t_rise == pytest.approx(v_mix + par.gas_slip_m_s, rel=0.1)
    assert v2 / v1 == pytest.approx(p1 / p2, rel=0.05)
    assert v2 / v1 > 1.8


# ------------------------------------------------------------------------------ MPD

def _mpd(choke, pump, bpp=0.0, duration=900.0):
    raw = {'duration_s': duration, 'sample_rate_hz': 10.0, 'pump_flow_l_min': pump,
           'backpressure_pump_flow_l_min': bpp, 'noise': {'relative_std': 0.0},
           'choke': choke}
    return simulate(scenario_from_dict(raw, well=load_well(PAPER_WELL)))


def test_mpd_holds_the_bottom_hole_set_point_through_a_rate_change():
    """Model-based law on p_a,1: within 1.5 bar through 1000 -> 1200 L/min in 60 s."""
    sp = 275.0e5
    res = _mpd({'pressure_setpoint_pa': sp, 'controlled_pressure': 'bottom_hole',
                'law': 'model_based', 'max_rate_pct_s': 2.0},
               {'steps': [[0, 1000], [100, 1200]], 'ramp_s': 60.0}, duration=500.0)
    m, t = res.clean.matrix, res.clean.t_s
    err = m[:, PA1] - sp
    assert abs(err[0]) < 0.01 * BAR
    assert np.max(np.abs(err)) < 1.5 * BAR
    assert np.max(np.abs(err[t > 350.0])) < 0.1 * BAR
    assert m[-1, PC] < m[0, PC] - 1.0 * BAR        # more friction: less back-pressure
    assert np.max(np.abs(np.diff(m[:, UC]))) <= 2.0 * 0.1 + 1e-9     # actuator limit


def test_mpd_holds_the_surface_back_pressure_through_a_connection():
    """Back-pressure pump on, pump ramps off and on (60 s), SBP within 1 bar of 15 bar."""
    sp = 15.0e5
    pump = [[0, 1000], [120, 1000], [180, 0], [420, 0], [480, 1000]]
    bpp = [[0, 0], [60, 0], [75, 400], [560, 400], [575, 0]]
    res = _mpd({'pressure_setpoint_pa': sp, 'law': 'model_based', 'max_rate_pct_s': 2.0},
               pump, bpp)
    m, t = res.clean.matrix, res.clean.t_s
    assert np.max(np.abs(m[:, PC] - sp)) < 1.0 * BAR
    off = (t > 250.0) & (t < 420.0)
    assert np.all(m[off, UC] < 0.5 * m[0, UC])        # the choke closes on the smaller flow
    assert abs(m[-1, PC] - sp) < 0.05 * BAR


# Slow. Fast lane: the bottom-hole set point held through a rate change and the surface
# back-pressure held through the same connection (the two tests above).
@pytest.mark.slow
def test_mpd_holds_the_bottom_hole_pressure_through_a_connection_within_a_band():
    """Pump off for 4 min: the choke makes up the lost annulus friction, p_a,1 within 5 bar."""
    sp = 275.0e5
    pump = [[0, 1000], [120, 1000], [180, 0], [420, 0], [480, 1000]]
    bpp = [[0, 0], [60, 0], [75, 400], [560, 400], [575, 0]]
    res = _mpd({'pressure_setpoint_pa': sp, 'controlled_pressure': 'bottom_hole',
                'law': 'model_based', 'max_rate_pct_s': 2.0}, pump, bpp)
    m, t = res.clean.matrix, res.clean.t_s
    assert np.max(np.abs(m[:, PA1] - sp)) < 5.0 * BAR
    off = (t > 300.0) & (t < 420.0)
    assert np.all(m[off, PC] > m[0, PC] + 2.0 * BAR)  # back-pressure up while the pump is off


@pytest.mark.parametrize('extra, key', [
    ({'rheology': {'model': 'casson'}}, 'rheology.model'),
    ({'rheology': {'model': 'bingham', 'yield_point_pa': 5}}, 'rheology.plastic_viscosity'),
    ({'rheology': {'model': 'herschel_bulkley', 'yield_stress_pa': 1, 'consistency_pa_sn': 0.1,
                   'flow_index': 3.0}}, 'rheology.flow_index'),
    ({'pipe_wall': {'youngs_modulus_pa': 2e11, 'thickness_m': 0.0}}, 'pipe_wall.thickness_m'),
])
def test_bad_physics_keys_name_the_key(extra, key):
    raw = {'duration_s': 10.0, 'pump_flow_l_min': 1000.0, 'well_extra': extra}
    with pytest.raises(ScenarioError, match=key.replace('.', r'\.')):
        simulate(scenario_from_dict(raw, source='bad.yaml', well=load_well(PAPER_WELL)))


@pytest.mark.parametrize('choke, key', [
    ({'opening_pct': 50, 'controlled_pressure': 'bottom_hole'}, 'choke.controlled_pressure'),
    ({'pressure_setpoint_pa': 1e6, 'law': 'fuzzy'}, 'choke.law'),
    ({'pressure_setpoint_pa': 1e6, 'max_rate_pct_s': 0.0}, 'choke.max_rate_pct_s'),
    ({'pressure_setpoint_pa': 1e6, 'control_depth_m': 9000.0}, 'choke.control_depth_m'),
])
def test_bad_controller_keys_name_the_key(choke, key):
    raw = {'duration_s': 10.0, 'pump_flow_l_min': 1000.0, 'choke': choke}
    with pytest.raises(ScenarioError, match=key.replace('.', r'\.')):
        scenario_from_dict(raw, source='bad.yaml', well=load_well(PAPER_WELL))
