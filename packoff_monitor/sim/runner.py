"""Run a scenario through the well model: noisy and clean series plus ground truth."""

from dataclasses import dataclass
import math

import numpy as np

from packoff_monitor.errors import ScenarioError
from packoff_monitor.rig import channels, RigSeries
from packoff_monitor.sim.physics import (Forcing, open_fraction_for_loss,
                                         restriction_loss_coefficient, WellModel)
from packoff_monitor.sim.scenario import Scenario
from packoff_monitor.sim.sensors import add_noise, reference_mask
from packoff_monitor.sim.truth import MAGNITUDE_UNITS, Truth, TruthIncident
from packoff_monitor.well import GRAVITY_M_S2

#: Default margin of the formation (fracture) pressure below the nominal
#: annulus pressure at a lost-circulation depth, Pa.
LOSS_MARGIN_PA = 10.0e5
#: Default reservoir pressure above the nominal bottom-hole pressure, Pa.
GAS_UNDERBALANCE_PA = 5.0e5
#: Discharge coefficient of a washout hole [-].
WASHOUT_CD = 0.62


@dataclass(frozen=True)
class SimResult:
    """What :func:`simulate` returns.

    Attributes
    ----------
    series : RigSeries
        The measurements with noise (what a rig would record).
    clean : RigSeries
        The same without noise.
    truth : Truth
        Ground truth: incidents and the pack-off pressure drop.
    noise_std : ndarray, shape (8 + N_a,)
        Noise std per channel, SI units.
    scenario : Scenario
    """

    series: RigSeries
    clean: RigSeries
    truth: Truth
    noise_std: np.ndarray
    scenario: Scenario


class _Choke:
    """Choke opening: a schedule, or a PI controller on the choke or a bottom-hole pressure.

    The controller (an MPD system's automatic choke) is a PI law on the
    error e = p_meas - setpoint with anti-windup; p_meas is the choke
    pressure (surface back-pressure control) or the annulus pressure at
    ``control_depth_m`` (bottom-hole pressure control, as from a PWD sensor
    or the MPD system's real-time hydraulics model). An optional actuator
    limit ``max_rate_pct_s`` bounds how fast the choke moves.

    ``law: opening_pi`` (default) is the PI law on the opening,
    u = u_0 + k_p e + k_i int(e). ``law: model_based`` is the feedback
    linearisation MPD systems use (Godhavn et al., SPE 2011; Kaasa et al.,
    SPE Drill. & Compl. 2012): a PI law sets a choke pressure reference,
    p_ref = b - k_p e - k_i int(e) (b = the set point for choke control,
    the measured choke pressure for bottom-hole control; gains
    dimensionless and 1/s), and the choke equation is inverted with the
    flow into the well (pump + back-pressure pump, the feed-forward MPD
    systems use), u = 100 q_in / (Cv_max sqrt((p_ref - p_c,0) / rho)), so the
    loop gain does not change with the flow and the opening. (Inverting with
    the measured choke flow instead closes a second, positive loop through
    the choke and limit-cycles.)
    """

    def __init__(self, sc: Scenario, model: WellModel, steps_t_s: np.ndarray):
        self.sc = sc
        self.model = model
        self.fixed = sc.choke_opening(steps_t_s) if sc.choke_opening is not None else None
        self.integral = 0.0
        self.opening = None
        ctrl = sc.choke_controller
        self.node = None
        if self.fixed is None and ctrl.get('controlled_pressure', 'choke') == 'bottom_hole':
            depth = ctrl.get('control_depth_m') or sc.well.vertical_depth_m
            self.node = model.grid.node_of_depth(depth)
        self.rate = ctrl.get('max_rate_pct_s')
        self.law = ctrl.get('law', 'opening_pi')
        self.state = None        # the model state (model_based law), set by simulate()
        self.steady_fn = None    # (j, opening) -> steady State, set by simulate()

    def measured(self, state) -> float:
        """Return the controlled pressure in ``state``, Pa."""
        return float(state.p_a[0] if self.node is None else state.p_a[self.node])

    def _opening_for_choke_pressure(self, q_out_m3_s: float, p_c: float) -> float:
        p = self.model.params
        dp = p_c - p.choke_downstream_pa
        if dp <= 0.0:
            return 100.0
        cv = q_out_m3_s / math.sqrt(dp / p.density_kg_m3)
        return min(max(100.0 * cv / p.choke_cv_max_m2, 1.0), 100.0)

    def initial(self, q_out_m3_s: float, j: int = 0) -> float:
        """Return the opening at step ``j`` (controller: the one that holds the setpoint)."""
        if self.fixed is not None:
            return float(self.fixed[j])
        if self.law == 'model_based':
            return self._initial_model_based(q_out_m3_s, j)
        ctrl = self.sc.choke_controller
        p = self.model.params
        if self.node is not None:
            sp = float(self.sc.choke_pressure_setpoint(0.0 if j == 0 else
                                                       self._t_steps[j]))
            p_c = sp - p.density_kg_m3 * GRAVITY_M_S2 * float(self.model.grid.z_m[self.node])
            u = self._opening_for_choke_pressure(q_out_m3_s, p_c)
            for _ in range(6):    # friction and compressibility: correct p_c on the steady state
                st = self.steady_fn(j, u)
                p_c += sp - float(st.p_a[self.node])
                u = self._opening_for_choke_pressure(q_out_m3_s, p_c)
            if ctrl['ki_pct_pa_s'] > 0.0:
                self.integral = (u - ctrl['initial_opening_pct']) / ctrl['ki_pct_pa_s']
            self.opening = u
            return u
        dp = float(self.sc.choke_pressure_setpoint(0.0)) - p.choke_downstream_pa
        if dp <= 0.0:
            raise ScenarioError(f"{self.sc.source}: key 'choke.pressure_setpoint_pa' must "
                                "exceed the well's choke_downstream_pressure_pa")
        cv = q_out_m3_s / math.sqrt(dp / p.density_kg_m3)
        u = min(max(100.0 * cv / p.choke_cv_max_m2, 1.0), 100.0)
        if ctrl['ki_pct_pa_s'] > 0.0:
            self.integral = (u - ctrl['initial_opening_pct']) / ctrl['ki_pct_pa_s']
        self.opening = u
        return u

    def _initial_model_based(self, q_out_m3_s: float, j: int) -> float:
        p = self.model.params
        ctrl = self.sc.choke_controller
        sp = float(self.sc.choke_pressure_setpoint(0.0 if j == 0 else self._t_steps[j]))
        if self.node is None:
            p_c = sp
        else:
            p_c = sp - p.density_kg_m3 * GRAVITY_M_S2 * float(
                self.model.grid.z_m[self.node])
        u = self._opening_for_choke_pressure(q_out_m3_s, p_c)
        for _ in range(6 if self.node is not None else 3):
            st = self.steady_fn(j, u)
            if self.node is None:
                p_c += sp - float(st.p_a[0])
            else:
                p_c += sp - float(st.p_a[self.node])
            u = self._opening_for_choke_pressure(q_out_m3_s, p_c)
        # the integral that makes the reference equal the holding choke pressure
        base = sp if self.node is None else p_c
        self.integral = (base - p_c) / ctrl['ki_1_s'] if ctrl['ki_1_s'] > 0.0 else 0.0
        self.opening = u
        return u

    def _at_model_based(self, j: int, t_s: float, measured_pa: float, dt_s: float) -> float:
        ctrl = self.sc.choke_controller
        p = self.model.params
        sp = float(self.sc.choke_pressure_setpoint(t_s))
        err = measured_pa - sp
        p_c = float(self.state.p_a[0])
        base = sp if self.node is None else p_c
        integral = self.integral + err * dt_s
        p_ref = base - ctrl['kp'] * err - ctrl['ki_1_s'] * integral
        q_c = max(float(self.q_in[j]), 0.0)
        dp = max(p_ref - p.choke_downstream_pa, 1.0e4)
        u = 100.0 * q_c / (p.choke_cv_max_m2 * math.sqrt(dp / p.density_kg_m3))
        lo, hi = 1.0, 100.0
        if self.rate is not None:
            lo = max(lo, self.opening - self.rate * dt_s)
            hi = min(hi, self.opening + self.rate * dt_s)
        if lo < u < hi:
            self.integral = integral
        self.opening = min(max(u, lo), hi)
        return self.opening

    def at(self, j: int, t_s: float, choke_pressure_pa: float, dt_s: float) -> float:
        """Return the opening for step ``j`` at ``t_s`` given the latest controlled pressure."""
        if self.fixed is not None:
            return float(self.fixed[j])
        if self.law == 'model_based':
            return self._at_model_based(j, t_s, choke_pressure_pa, dt_s)
        ctrl = self.sc.choke_controller
        err = choke_pressure_pa - float(self.sc.choke_pressure_setpoint(t_s))
        u = ctrl['initial_opening_pct'] + ctrl['kp_pct_pa'] * err \
            + ctrl['ki_pct_pa_s'] * (self.integral + err * dt_s)
        if self.rate is not None:
            lo, hi = self.opening - self.rate * dt_s, self.opening + self.rate * dt_s
            if lo < u < hi and 1.0 < u < 100.0:
                self.integral += err * dt_s
            self.opening = min(max(u, lo, 1.0), hi, 100.0)
            return self.opening
        if 1.0 < u < 100.0:
            self.integral += err * dt_s
        self.opening = min(max(u, 1.0), 100.0)
        return self.opening


def simulate(scenario: Scenario) -> SimResult:
    """Simulate ``scenario``; return noisy and clean series and the ground truth.

    Parameters
    ----------
    scenario : Scenario
        From :func:`packoff_monitor.sim.load_scenario`.

    Returns
    -------
    SimResult

    Notes
    -----
    The run starts from the fault-free steady state of the inputs at t = 0.
    Samples are at t_k = k / sample_rate_hz, k = 0 .. duration * rate - 1;
    each sample is the model state after the step(s) that end at t_k.
    """
    sc = scenario
    well = sc.well
    model = WellModel(well, sc.max_cell_m)
    grid, par = model.grid, model.params
    n_samples = max(int(round(sc.duration_s * sc.sample_rate_hz)), 1)
    dt_s = 1.0 / sc.sample_rate_hz / sc.substeps
    t_samples = np.arange(n_samples) / sc.sample_rate_hz
    n_steps = (n_samples - 1) * sc.substeps
    t_steps = np.arange(1, n_steps + 1) * dt_s
    t_all = np.concatenate([[0.0], t_steps])
    pump = sc.pump_flow(t_all)
    bpp = sc.backpressure_pump_flow(t_all)
    choke = _Choke(sc, model, t_all)
    choke._t_steps = t_all
    zero_k = np.zeros(grid.n_faces)

    def base(j, u_pct):
        return Forcing(float(pump[j]), float(bpp[j]), u_pct, par.nozzle_area_m2,
                       zero_k.copy(), [], [])

    choke.steady_fn = lambda j, u_pct: model.steady(base(j, u_pct))

    # fault-free steady state at t = 0
    u0 = choke.initial(float(pump[0] + bpp[0]))
    state = model.steady(base(0, u0))
    if choke.fixed is None:
        for _ in range(3):   # the opening from rho_0 is close; settle the controller
            state = model.steady(base(0, choke.opening), state)
    # incidents: per-step effect
    effects = []
    for inc in sc.incidents:
        env = inc.envelope(t_all)
        j0 = int(np.searchsorted(t_all, inc.start_s))
        j0 = min(j0, len(t_all) - 1)
        mag = inc.magnitude
        eff = {'inc': inc, 'env': env}
        nominal = None
        if inc.type != 'bit_nozzle_plugging':
            if choke.fixed is not None:
                u_nom = float(choke.fixed[j0])
            else:
                # The opening that holds the set point at the incident's start, at the flow
                # and set point there (the surface back-pressure case took the opening of
                # t = 0, at the first pump rate: on a rate since changed the well's
                # pressure was not the one the incident was sized at, and a gas influx
                # 5 bar underbalanced there stood overbalanced and never came in).
                u_nom = choke.initial(float(pump[j0] + bpp[j0]), j0)
            nominal = model.steady(base(j0, u_nom), state)
        if inc.type == 'pack_off':
            face = grid.face_of_depth(inc.depth_m)
            if 'pressure_drop_pa' in mag:
                q_nom = max(abs(float(nominal.q_a[face])), 1e-6)
                rho = float(model.liquid_density(0.5 * (nominal.p_a[face]
                                                        + nominal.p_a[face + 1])))
                k_max = (2.0 * mag['pressure_drop_pa'] * grid.area_a_m2[face] ** 2
                         / (rho * q_nom ** 2))
                a_min = open_fraction_for_loss(k_max)
            else:
                a_min = mag['open_area_fraction']
                k_max = float(restriction_loss_coefficient(a_min))
            # the loss coefficient (so the drop at constant flow) follows the envelope;
            # the open area closes as open_fraction_for_loss(env * k_max)
            eff.update(face=face, k=env * k_max, open_area_fraction=a_min)
        elif inc.type == 'bit_nozzle_plugging':
            eff['area'] = par.nozzle_area_m2 * (1.0 - env * mag['plugged_area_fraction'])
        else:
            node = grid.node_of_depth(inc.depth_m)
            eff['node'] = node
            if inc.type == 'lost_circulation':
                p_nom = float(nominal.p_a[node])
                p_form = mag.get('formation_pressure_pa', p_nom - LOSS_MARGIN_PA)
                if p_form >= p_nom:
                    raise ScenarioError(
                        f"{sc.source}: key 'incidents' ({inc.name}): formation_pressure_pa "
                        f'({p_form:.0f} Pa) must be below the annulus pressure at '
                        f'{inc.depth_m} m ({p_nom:.0f} Pa)')
                eff.update(coef=mag['loss_flow_m3_s'] / (p_nom - p_form), p_form=p_form)
            elif inc.type == 'drillstring_washout':
                dp = float(nominal.p_d[node] - nominal.p_a[node])
                if dp <= 0.0:
                    raise ScenarioError(f"{sc.source}: key 'incidents' ({inc.name}): no "
                                        f'pressure difference at {inc.depth_m} m to drive a '
                                        'washout (try a deeper depth_m)')
                eff['area'] = mag['leak_flow_m3_s'] / (
                    WASHOUT_CD * math.sqrt(2.0 * dp / par.density_kg_m3))
            elif inc.type == 'gas_influx':
                ub = mag.get('underbalance_pa', GAS_UNDERBALANCE_PA)
                eff.update(p_res=float(nominal.p_a[-1]) + ub, j=mag['influx_kg_s'] / ub)
        effects.append(eff)
    if choke.fixed is None:   # undo the nominal runs' initialisation
        choke.initial(float(pump[0] + bpp[0]))

    # The physics' channels: every rig channel but the MPD set point (a command, added
    # after the noise, which so stays the same draw with or without it).
    n_ch = len(channels(well.n_annulus)) - 1
    clean = np.empty((n_samples, n_ch))
    mags = np.zeros((len(effects), n_samples))
    sensor_nodes = grid.sensor_nodes

    def record(k, u_pct, fc, q_c):
        clean[k, 0] = state.p_d[0]
        clean[k, 1] = state.p_a[0]
        clean[k, 2] = state.p_d[-1]
        clean[k, 3] = fc.pump_m3_s
        clean[k, 4] = fc.bpp_m3_s
        clean[k, 5] = q_c
        clean[k, 6] = u_pct
        clean[k, 7:] = state.p_a[sensor_nodes]
        fl = model.flows
        for e_i, eff in enumerate(effects):
            kind = eff['inc'].type
            if kind == 'pack_off':
                mags[e_i, k] = model.packoff_drop_pa(state, eff['face'], eff['cur_k'])
            elif kind == 'lost_circulation':
                mags[e_i, k] = fl.loss_m3_s
            elif kind == 'drillstring_washout':
                mags[e_i, k] = fl.washout_m3_s
            elif kind == 'gas_influx':
                mags[e_i, k] = fl.gas_influx_kg_s
            else:
                rho = float(model.liquid_density(state.p_d[-1]))
                q = state.q_b
                c = rho * q * abs(q) / (2.0 * par.nozzle_cd ** 2)
                mags[e_i, k] = c * (1.0 / eff['cur_area'] ** 2 - 1.0 / par.nozzle_area_m2 ** 2)

    def forcing(j, u_pct):
        fc = base(j, u_pct)
        for eff in effects:
            kind = eff['inc'].type
            if kind == 'pack_off':
                eff['cur_k'] = float(eff['k'][j])
                fc.k_pack[eff['face']] += eff['cur_k']
            elif kind == 'bit_nozzle_plugging':
                eff['cur_area'] = float(eff['area'][j])
                fc.nozzle_area_m2 = min(fc.nozzle_area_m2, eff['cur_area'])
            elif kind == 'lost_circulation':
                fc.losses.append((eff['node'], eff['coef'] * eff['env'][j], eff['p_form']))
            elif kind == 'drillstring_washout':
                fc.washouts.append((eff['node'], eff['area'] * eff['env'][j]))
            else:
                fc.gas = (eff['j'] * eff['env'][j], eff['p_res'])
        return fc

    choke.state = state
    choke.q_in = pump + bpp
    u = choke.at(0, 0.0, choke.measured(state), dt_s) if choke.fixed is None \
        else choke.fixed[0]
    fc = forcing(0, float(u))
    model.step(state, fc, 1e-3)   # fills the side flows; state stays steady
    record(0, float(u), fc, model.flows.choke_m3_s)
    j = 0
    for k in range(1, n_samples):
        for _ in range(sc.substeps):
            j += 1
            u = choke.at(j, t_all[j], choke.measured(state), dt_s)
            fc = forcing(j, u)
            model.step(state, fc, dt_s)
        record(k, u, fc, model.flows.choke_m3_s)
    if not np.all(np.isfinite(clean)):
        raise ScenarioError(f'{sc.source}: the simulation diverged (non-finite values)')

    first = min((i.start_s for i in sc.incidents), default=None)
    mask = reference_mask(t_samples, sc.noise_reference_s, first)
    noisy_cols = np.ones(n_ch, dtype=bool)
    noisy_cols[6] = sc.choke_opening_noise
    rng = np.random.default_rng(sc.seed)
    noisy, sigma = add_noise(clean, mask, sc.relative_noise_std, rng, noisy_cols)
    setpoint = (np.asarray(sc.choke_pressure_setpoint(t_samples), dtype=float)
                if choke.fixed is None else np.full(n_samples, np.nan))
    col = [c.key for c in channels(well.n_annulus)].index('mpd_setpoint_pa')
    clean, noisy = (np.insert(x, col, setpoint, axis=1) for x in (clean, noisy))
    sigma = np.insert(sigma, col, 0.0)

    incidents = []
    drop = np.zeros(n_samples)
    magnitude = {}
    for e_i, eff in enumerate(effects):
        inc = eff['inc']
        series = mags[e_i]
        magnitude[inc.name] = series
        peak = float(np.max(np.abs(series))) if len(series) else 0.0
        if inc.type == 'pack_off':
            drop += series
        params = dict(inc.magnitude)
        if 'open_area_fraction' in eff:
            params['open_area_fraction'] = float(eff['open_area_fraction'])
        incidents.append(TruthIncident(
            type=inc.type, name=inc.name, start_s=inc.start_s, end_s=inc.end_s(sc.duration_s),
            depth_m=inc.depth_m,
            segment=None if inc.type == 'bit_nozzle_plugging'
            else well.segment_of_depth(inc.depth_m),
            peak_pressure_drop_pa=peak if MAGNITUDE_UNITS[inc.type] == 'Pa' else None,
            peak_magnitude=peak, magnitude_unit=MAGNITUDE_UNITS[inc.type], parameters=params))
    truth = Truth(incidents=tuple(incidents), t_s=t_samples, packoff_pressure_drop_pa=drop,
                  magnitude=magnitude)
    assert clean.shape[1] == len(channels(well.n_annulus))
    return SimResult(series=RigSeries(t_samples, noisy, sc.start_ns),
                     clean=RigSeries(t_samples.copy(), clean, sc.start_ns), truth=truth,
                     noise_std=sigma, scenario=sc)
