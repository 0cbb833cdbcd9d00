"""Distributed hydraulics of a circulating well: drillstring, bit, annulus, MPD choke.

The flow path (pump -> drillstring -> bit nozzles -> annulus -> choke) is cut
into tens of cells on a common depth grid whose nodes include every annulus
sensor depth and the top of the bottom hole assembly (BHA). Pressures live
on the nodes, volume flows on the faces between them (a staggered grid).

Per node (mass, as volume balance of a compressible liquid plus free gas)::

    (V_l / beta + V_g / p) dp/dt = sum(q_in) - sum(q_out) + sources

Per face (momentum of the cell between two nodes, length L, area A)::

    (rho L / A) dq/dt = p_up - p_down + rho g dz - R(q)
    R(q) = (f(Re) L / D_h + K) rho q |q| / (2 A^2)

with the Darcy friction factor f = 64/Re (laminar, Re < 2000), Haaland's
turbulent formula (Re > 4000) and a smoothstep blend in between; K sums the
local losses lumped on the face (tool joints every ``spacing_m``, the BHA
contraction/expansion, a pack-off). The bit nozzles are an orifice face,
the choke is q_c = Cv(u_c) sqrt(dp / rho) with Cv(u_c) = Cv_max u_c / 100.
The liquid density follows the pressure, rho = rho_0 (1 + (p - p_atm)/beta),
so hydrostatics is not exactly rho_0 g h. Gas (influx) is advected up the
annulus at mixture velocity plus a slip velocity, expands isothermally
(ideal gas) and lightens the mixture.

Time stepping is linearised backward Euler: friction is linearised about the
previous flow (secant), the face flows are eliminated, and the node
pressures solve a pentadiagonal system (drillstring and annulus nodes
interleaved by depth: a washout or the bit couples neighbours). Stable for
any step; steady states are exact (the linearisation is exact at q = q^n).

Size: about 650 lines, because the cells' mass and momentum balances, their
friction laws and the incidents' physics act on the same staggered grid in one
step; the mud rheology lives apart in :mod:`packoff_monitor.sim.rheology`.
"""

from dataclasses import dataclass
import math
from typing import Mapping

import numpy as np
from packoff_monitor.errors import ScenarioError
from packoff_monitor.sim.rheology import (friction_factor_times_flow_faces, LaminarLaw,
                                          parse_rheology, RheologyFaces)
from packoff_monitor.well import GRAVITY_M_S2, Well
from scipy.linalg.lapack import dgbsv as _dgbsv
from scipy.optimize import brentq

ATMOSPHERIC_PA = 1.0e5
GAS_CONSTANT_J_MOL_K = 8.314

#: Defaults for well-file keys the SPEC leaves optional (see docs/simulator.md).
DEFAULTS = {
    'fluid_viscosity_pa_s': 1.0e-3,
    'roughness_drillstring_m': 4.6e-5,
    'roughness_annulus_m': 3.0e-4,
    'bit_nozzle_area_m2': 2.9e-4,          # 3 x 14/32 in nozzles
    'bit_discharge_coefficient': 0.95,
    'bha_length_m': 150.0,
    'tool_joint_spacing_m': 9.5,
    'choke_cv_max_m2': 1.0e-3,
    'gas_molar_mass_kg_mol': 0.016,        # methane
    'gas_slip_velocity_m_s': 0.5,
    'temperature_k': 330.0,
    'surface_volume_m3': 0.3,
}


def _extra(well: Well, group: str, key: str, default: float, source: str) -> float:
    """Fetch ``well.extra[group][key]`` as a positive float (or its default)."""
    node = well.extra.get(group, {}) if group else well.extra
    if not isinstance(node, Mapping):
        raise ScenarioError(f'{source}: well key {group!r} must be a mapping')
    if key not in node:
        return float(default)
    v = node[key]
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ScenarioError(f'{source}: well key {group}.{key} must be a number') from None
    if not math.isfinite(v) or v < 0.0:
        raise ScenarioError(f'{source}: well key {group}.{key} must be >= 0, got {v}')
    return v


def joint_loss_coefficient(area_ratio: float) -> float:
    """Loss coefficient of one sudden contraction + expansion [-].

    ``area_ratio`` = narrow area / pipe area; the coefficient refers to the
    pipe velocity: K = (0.5 (1 - s) + (1 - s)^2) / s^2 (contraction plus
    Borda-Carnot expansion).
    """
    s = float(area_ratio)
    return (0.5 * (1.0 - s) + (1.0 - s) ** 2) / (s * s)


def restriction_loss_coefficient(open_fraction):
    """Loss coefficient K [-] of a restriction leaving ``open_fraction`` of the area open.

    K = (1 / (C_c a) - 1)^2 with contraction coefficient C_c = 0.61 + 0.39 a^3
    (vena contracta, then Borda-Carnot expansion); K(1) = 0, K -> inf as a -> 0.
    """
    a = np.asarray(open_fraction, dtype=float)
    cc = 0.61 + 0.39 * a ** 3
    return (1.0 / (cc * a) - 1.0) ** 2


def open_fraction_for_loss(k_loss: float) -> float:
    """Inverse of :func:`restriction_loss_coefficient`: the open fraction giving ``k_loss``."""
    if k_loss <= 0.0:
        return 1.0
    return brentq(lambda a: restriction_loss_coefficient(a) - k_loss, 1e-6, 1.0, xtol=1e-12)


@dataclass(frozen=True)
class Grid:
    """Depth grid and per-face geometry (drillstring and annulus share nodes).

    Attributes
    ----------
    z_m : ndarray, shape (N + 1,)
        Node depths, 0 (surface) to h_TVD, m.
    length_m : ndarray, shape (N,)
        Face (cell) lengths, m.
    area_d_m2, diameter_d_m : ndarray, shape (N,)
        Drillstring flow area, m², and inner diameter, m.
    area_a_m2, diameter_a_m : ndarray, shape (N,)
        Annulus flow area, m², and hydraulic diameter, m.
    k_d, k_a : ndarray, shape (N,)
        Lumped local loss coefficients (tool joints, BHA), [-].
    volume_d_m3, volume_a_m3 : ndarray, shape (N + 1,)
        Node volumes, m³.
    sensor_nodes : ndarray of int, shape (N_a,)
        Node index of each annulus sensor.
    wall_compliance_m3_pa : ndarray, shape (N + 1,) or None
        Pipe-wall compliance per node, dV_bore/d(p_d - p_a), m³/Pa (thin
        wall); None = rigid pipe.
    casing_compliance_m3_pa : ndarray, shape (N + 1,) or None
        Casing compliance per annulus node, dV/dp_a, m³/Pa; None = rigid.
    """

    z_m: np.ndarray
    length_m: np.ndarray
    area_d_m2: np.ndarray
    diameter_d_m: np.ndarray
    area_a_m2: np.ndarray
    diameter_a_m: np.ndarray
    k_d: np.ndarray
    k_a: np.ndarray
    volume_d_m3: np.ndarray
    volume_a_m3: np.ndarray
    sensor_nodes: np.ndarray
    wall_compliance_m3_pa: np.ndarray = None
    casing_compliance_m3_pa: np.ndarray = None

    @property
    def n_faces(self) -> int:
        """N, the number of cells along each of drillstring and annulus."""
        return len(self.length_m)

    def face_of_depth(self, depth_m: float) -> int:
        """Index of the face whose cell holds ``depth_m`` (z_k < depth <= z_k+1)."""
        k = int(np.searchsorted(self.z_m, depth_m, side='left')) - 1
        return min(max(k, 0), self.n_faces - 1)

    def node_of_depth(self, depth_m: float) -> int:
        """Index of the node nearest ``depth_m``."""
        return int(np.argmin(np.abs(self.z_m - depth_m)))


@dataclass(frozen=True)
class Params:
    """Physical parameters of the model (SI)."""

    density_kg_m3: float
    bulk_modulus_pa: float
    viscosity_pa_s: float
    roughness_d_m: float
    roughness_a_m: float
    nozzle_area_m2: float
    nozzle_cd: float
    choke_cv_max_m2: float
    choke_downstream_pa: float
    gas_molar_mass_kg_mol: float
    gas_slip_m_s: float
    temperature_k: float
    rheology: object = None


def build_grid(well: Well, max_cell_m: float = 50.0) -> tuple:
    """Build the :class:`Grid` and :class:`Params` of ``well``.

    Optional well-file keys (``bottom_hole_assembly``, ``tool_joints``,
    ``bit``, ``mpd_choke``, ``simulator``) override :data:`DEFAULTS`.
    """
    src = well.source
    h = well.vertical_depth_m
    d_in, d_out, d_hole = (well.drillstring_inner_diameter_m,
                           well.drillstring_outer_diameter_m, well.hole_diameter_m)
    bha_len = min(_extra(well, 'bottom_hole_assembly', 'length_m', DEFAULTS['bha_length_m'],
                         src), 0.5 * h)
    bha_od = _extra(well, 'bottom_hole_assembly', 'outer_diameter_m',
                    d_out + 0.5 * (d_hole - d_out), src)
    bha_id = _extra(well, 'bottom_hole_assembly', 'inner_diameter_m', 0.65 * d_in, src)
    tj_spacing = _extra(well, 'tool_joints', 'spacing_m', DEFAULTS['tool_joint_spacing_m'],
                        src)
    tj_od = _extra(well, 'tool_joints', 'outer_diameter_m', d_out + 0.4 * (d_hole - d_out),
                   src)
    tj_id = _extra(well, 'tool_joints', 'inner_diameter_m', 0.8 * d_in, src)
    if not d_out <= bha_od < d_hole or not 0.0 < bha_id < bha_od:
        raise ScenarioError(f'{src}: well key bottom_hole_assembly: need inner < outer '
                            f'diameter < hole_diameter_m ({d_hole})')
    if not d_out <= tj_od < d_hole or not 0.0 < tj_id <= d_in:
        raise ScenarioError(f'{src}: well key tool_joints: need inner <= pipe inner '
                            'diameter and pipe outer <= outer < hole diameter')
    bounds = {0.0, h, *well.annulus_sensor_depths_m}
    if bha_len > 0.0:
        bounds.add(h - bha_len)
    bounds = sorted(bounds)
    z = [0.0]
    for top, bottom in zip(bounds[:-1], bounds[1:]):
        n = max(1, int(math.ceil((bottom - top) / max_cell_m - 1e-9)))
        z.extend(np.linspace(top, bottom, n + 1)[1:])
    z = np.array(z)
    length = np.diff(z)
    mid = 0.5 * (z[:-1] + z[1:])
    in_bha = mid > h - bha_len
    quarter_pi = math.pi / 4.0
    a_pipe_d = quarter_pi * d_in ** 2
    a_pipe_a = quarter_pi * (d_hole ** 2 - d_out ** 2)
    a_bha_d = quarter_pi * bha_id ** 2
    a_bha_a = quarter_pi * (d_hole ** 2 - bha_od ** 2)
    area_d = np.where(in_bha, a_bha_d, a_pipe_d)
    diam_d = np.where(in_bha, bha_id, d_in)
    area_a = np.where(in_bha, a_bha_a, a_pipe_a)
    diam_a = np.where(in_bha, d_hole - bha_od, d_hole - d_out)
    k_d = np.zeros_like(length)
    k_a = np.zeros_like(length)
    if tj_spacing > 0.0:
        n_joints = np.where(in_bha, 0.0, length / tj_spacing)
        k_d += n_joints * joint_loss_coefficient(quarter_pi * tj_id ** 2 / a_pipe_d)
        k_a += n_joints * joint_loss_coefficient(
            quarter_pi * (d_hole ** 2 - tj_od ** 2) / a_pipe_a)
    if bha_len > 0.0 and np.any(in_bha):
        first = int(np.argmax(in_bha))
        # drillstring: contraction into the BHA bore (referred to BHA velocity)
        k_d[first] += 0.5 * (1.0 - a_bha_d / a_pipe_d)
        # annulus: expansion from the BHA annulus into the pipe annulus
        k_a[first] += (1.0 - a_bha_a / a_pipe_a) ** 2
    vol_d = np.zeros(len(z))
    vol_a = np.zeros(len(z))
    vol_d[:-1] += 0.5 * area_d * length
    vol_d[1:] += 0.5 * area_d * length
    vol_a[:-1] += 0.5 * area_a * length
    vol_a[1:] += 0.5 * area_a * length
    surface = _extra(well, 'simulator', 'surface_volume_m3', DEFAULTS['surface_volume_m3'],
                     src)
    vol_d[0] += _extra(well, 'simulator', 'standpipe_volume_m3', surface, src)
    vol_a[0] += _extra(well, 'simulator', 'choke_manifold_volume_m3', surface, src)
    sensor_nodes = np.array([int(np.argmin(np.abs(z - d)))
                             for d in well.annulus_sensor_depths_m])
    cw = cc = None
    e_pipe = _extra(well, 'pipe_wall', 'youngs_modulus_pa', 0.0, src)
    if e_pipe > 0.0:
        # thin wall (Wylie & Streeter 1993, eq. 1.8.4 with c1 = 1): a bore of
        # diameter D and wall e strains by dA/A = D dp / (E e); the outer
        # surface moves with it (thin wall), so the annulus gains what the bore loses
        th = _extra(well, 'pipe_wall', 'thickness_m', 0.5 * (d_out - d_in), src)
        th_bha = 0.5 * (bha_od - bha_id)
        if th <= 0.0:
            raise ScenarioError(f'{src}: well key pipe_wall.thickness_m must be > 0')
        face_c = area_d * length * diam_d / (e_pipe * np.where(in_bha, th_bha, th))
        cw = np.zeros(len(z))
        cw[:-1] += 0.5 * face_c
        cw[1:] += 0.5 * face_c
    e_cas = _extra(well, 'casing', 'youngs_modulus_pa', 0.0, src)
    if e_cas > 0.0:
        th_c = _extra(well, 'casing', 'wall_thickness_m', 0.012, src)
        shoe = _extra(well, 'casing', 'shoe_depth_m', h, src)
        if th_c <= 0.0:
            raise ScenarioError(f'{src}: well key casing.wall_thickness_m must be > 0')
        cased = np.clip((np.minimum(z[1:], shoe) - z[:-1]) / length, 0.0, 1.0)
        face_c = cased * quarter_pi * d_hole ** 2 * length * d_hole / (e_cas * th_c)
        cc = np.zeros(len(z))
        cc[:-1] += 0.5 * face_c
        cc[1:] += 0.5 * face_c
    grid = Grid(z_m=z, length_m=length, area_d_m2=area_d, diameter_d_m=diam_d,
                area_a_m2=area_a, diameter_a_m=diam_a, k_d=k_d, k_a=k_a,
                volume_d_m3=vol_d, volume_a_m3=vol_a, sensor_nodes=sensor_nodes,
                wall_compliance_m3_pa=cw, casing_compliance_m3_pa=cc)
    viscosity = _extra(well, 'simulator', 'fluid_viscosity_pa_s',
                       DEFAULTS['fluid_viscosity_pa_s'], src)
    params = Params(
        density_kg_m3=well.density_kg_m3, bulk_modulus_pa=well.bulk_modulus_pa,
        viscosity_pa_s=viscosity,
        roughness_d_m=_extra(well, 'simulator', 'roughness_drillstring_m',
                             DEFAULTS['roughness_drillstring_m'], src),
        roughness_a_m=_extra(well, 'simulator', 'roughness_annulus_m',
                             DEFAULTS['roughness_annulus_m'], src),
        nozzle_area_m2=_extra(well, 'bit', 'nozzle_area_m2', DEFAULTS['bit_nozzle_area_m2'],
                              src),
        nozzle_cd=_extra(well, 'bit', 'discharge_coefficient',
                         DEFAULTS['bit_discharge_coefficient'], src),
        choke_cv_max_m2=_extra(well, 'mpd_choke', 'cv_max_m2', DEFAULTS['choke_cv_max_m2'],
                               src),
        choke_downstream_pa=well.choke_downstream_pressure_pa,
        gas_molar_mass_kg_mol=_extra(well, 'simulator', 'gas_molar_mass_kg_mol',
                                     DEFAULTS['gas_molar_mass_kg_mol'], src),
        gas_slip_m_s=_extra(well, 'simulator', 'gas_slip_velocity_m_s',
                            DEFAULTS['gas_slip_velocity_m_s'], src),
        temperature_k=_extra(well, 'simulator', 'temperature_k', DEFAULTS['temperature_k'],
                             src),
        rheology=parse_rheology(well.extra.get('rheology'), viscosity, src))
    if params.nozzle_area_m2 <= 0.0 or params.choke_cv_max_m2 <= 0.0:
        raise ScenarioError(f'{src}: well keys bit.nozzle_area_m2 and mpd_choke.cv_max_m2 '
                            'must be > 0')
    return grid, params


def friction_factor_times_flow(flow_m3_s, density_kg_m3, area_m2, diameter_m, roughness_m,
                               viscosity_pa_s):
    """Darcy friction factor times |q|, f(Re) |q| in m³/s (finite as q -> 0).

    f = 64/Re for Re < 2000, Haaland for Re > 4000,
    1/sqrt(f) = -1.8 log10((eps/D/3.7)^1.11 + 6.9/Re), and a smoothstep
    blend of the two in between.
    """
    aq = np.abs(flow_m3_s)
    re = density_kg_m3 * aq * diameter_m / (area_m2 * viscosity_pa_s)
    lam = 64.0 * viscosity_pa_s * area_m2 / (density_kg_m3 * diameter_m)
    rec = np.maximum(re, 1.0)
    turb = (-1.8 * np.log10((roughness_m / diameter_m / 3.7) ** 1.11 + 6.9 / rec)) ** -2.0
    w = np.minimum(np.maximum((re - 2000.0) / 2000.0, 0.0), 1.0)
    w = w * w * (3.0 - 2.0 * w)
    return (1.0 - w) * lam + w * turb * aq


def friction_pressure_drop_pa(flow_m3_s, density_kg_m3, area_m2, diameter_m, length_m,
                              roughness_m, viscosity_pa_s, k_local=0.0):
    """Friction plus local loss of a cell at ``flow_m3_s``, Pa (sign of the flow)."""
    fq = friction_factor_times_flow(flow_m3_s, density_kg_m3, area_m2, diameter_m,
                                    roughness_m, viscosity_pa_s)
    return (density_kg_m3 / (2.0 * area_m2 ** 2)
            * (fq * length_m / diameter_m + k_local * np.abs(flow_m3_s)) * flow_m3_s)


def _orifice(dp_pa: float, delta_pa: float = 100.0):
    """phi(dp) = dp / sqrt(|dp| + delta) (~ sign(dp) sqrt|dp|) and its derivative (scalars)."""
    dp_pa = float(dp_pa)
    a = abs(dp_pa) + delta_pa
    return dp_pa / math.sqrt(a), (0.5 * abs(dp_pa) + delta_pa) / a ** 1.5


def _annulus_diagonal(comp_a, cwt, cct):
    """Annulus nodes' storage on the band's diagonal: liquid (and gas), pipe wall, casing.

    One order of the additions (the floats of a run depend on it), for the step with gas
    and the per-dt band without; ``cwt``/``cct`` None when the well has no such compliance.
    """
    diag = comp_a if cwt is None else comp_a + cwt
    return diag if cct is None else diag + cct


@dataclass
class State:
    """Mutable state of the well model (SI)."""

    p_d: np.ndarray      # drillstring node pressures, Pa, (N+1,)
    p_a: np.ndarray      # annulus node pressures, Pa, (N+1,)
    q_d: np.ndarray      # drillstring face flows (down), m³/s, (N,)
    q_a: np.ndarray      # annulus face flows (up), m³/s, (N,)
    q_b: float           # bit flow, m³/s
    m_g: np.ndarray      # free gas mass per annulus node, kg, (N+1,)

    def copy(self) -> 'State':
        """Return a deep copy."""
        return State(self.p_d.copy(), self.p_a.copy(), self.q_d.copy(), self.q_a.copy(),
                     float(self.q_b), self.m_g.copy())


@dataclass
class Forcing:
    """Inputs and incident effects during one step (SI).

    ``k_pack`` (N,) adds pack-off loss coefficients on annulus faces;
    ``washouts`` is a list of (node, orifice area m²); ``losses`` of
    (node, coefficient m³/(s Pa), formation pressure Pa); ``gas`` is None or
    (productivity kg/(s Pa), reservoir pressure Pa).
    """

    pump_m3_s: float
    bpp_m3_s: float
    choke_pct: float
    nozzle_area_m2: float
    k_pack: np.ndarray
    washouts: list
    losses: list
    gas: tuple = None


@dataclass
class Flows:
    """Side and boundary flows of the last step, m³/s (gas: kg/s)."""

    choke_m3_s: float = 0.0
    washout_m3_s: float = 0.0
    loss_m3_s: float = 0.0
    gas_influx_kg_s: float = 0.0


class WellModel:
    """The distributed model of one well: grid, parameters and the time step.

    Parameters
    ----------
    well : Well
    max_cell_m : float
        Largest cell length, m.
    """

    def __init__(self, well: Well, max_cell_m: float = 50.0):
        self.well = well
        self.grid, self.params = build_grid(well, max_cell_m)
        g = self.grid
        n = g.n_faces
        self.n = n
        p = self.params
        self._rt_m = GAS_CONSTANT_J_MOL_K * p.temperature_k / p.gas_molar_mass_kg_mol
        self._rhs = np.zeros(2 * (n + 1))
        # LAPACK's band storage: rows 0-1 are dgbsv's fill-in (need not be set), rows 2-6
        # the matrix; the step assembles into rows 2-6 in place (``self._ab``)
        self._abx = np.zeros((7, 2 * (n + 1)))
        self._ab = self._abx[2:]
        self._per_dt = {}
        # drillstring faces then annulus faces, for one vectorised friction call
        self._area = np.concatenate([g.area_d_m2, g.area_a_m2])
        self._diam = np.concatenate([g.diameter_d_m, g.diameter_a_m])
        self._rough = np.concatenate([np.full(n, p.roughness_d_m), np.full(n, p.roughness_a_m)])
        self._k_loc = np.concatenate([g.k_d, g.k_a])
        length = np.concatenate([g.length_m, g.length_m])
        self._l_over_d = length / self._diam
        self._l_over_a = length / self._area
        self._half_inv_a2 = 0.5 / self._area ** 2
        self._grav_l = GRAVITY_M_S2 * np.concatenate([g.length_m, -g.length_m])
        self._rf = np.zeros(2 * n)
        self._q = np.zeros(2 * n)
        self.nozzle_length_m = 0.05
        self.flows = Flows()
        self._law = LaminarLaw(p.rheology) if p.rheology is not None else None
        self._faces = RheologyFaces(self._area, self._diam, self._rough, n)
        cw, cc = g.wall_compliance_m3_pa, g.casing_compliance_m3_pa
        self._cw = cw
        self._cc = cc
        self._slip = g.area_a_m2 * p.gas_slip_m_s
        self._rho0_beta = p.density_kg_m3 / p.bulk_modulus_pa

    def _step_constants(self, dt_s: float):
        """Return what :meth:`step` needs of ``dt_s`` that does not change between steps.

        Returns (comp_d, comp_a, cwt, cct, band): the storage of the liquid per node, the
        pipe wall's and the casing's compliance over dt (None without), and the band
        matrix's part from them alone. Each is computed with the same operations in the
        same order as the step computed it every time before, so the floats are the same
        (a run's results do not change); computed once per time step length.
        """
        got = self._per_dt.get(dt_s)
        if got is not None:
            return got
        g, p = self.grid, self.params
        comp_d = g.volume_d_m3 / p.bulk_modulus_pa / dt_s
        comp_a = g.volume_a_m3 / p.bulk_modulus_pa / dt_s
        cwt = None if self._cw is None else self._cw / dt_s
        cct = None if self._cc is None else self._cc / dt_s
        band = np.zeros_like(self._ab)
        band[2, 0::2] = comp_d if cwt is None else comp_d + cwt
        band[2, 1::2] = _annulus_diagonal(comp_a, cwt, cct)
        if cwt is not None:
            band[1, 1::2] -= cwt
            band[3, 0::2] -= cwt
        got = (comp_d, comp_a, cwt, cct, band)
        self._per_dt[dt_s] = got
        return got

    # ----------------------------------------------------------------- helpers
    def choke_cv_m2(self, opening_pct: float) -> float:
        """Choke characteristic Cv(u_c) = Cv_max u_c / 100, m² (linear trim)."""
        return self.params.choke_cv_max_m2 * min(max(opening_pct, 0.0), 100.0) / 100.0

    def liquid_density(self, pressure_pa):
        """rho(p) = rho_0 (1 + (p - p_atm) / beta), kg/m³."""
        p = self.params
        return p.density_kg_m3 * (1.0 + (np.asarray(pressure_pa) - ATMOSPHERIC_PA)
                                  / p.bulk_modulus_pa)

    def gas_fraction(self, state: State) -> np.ndarray:
        """Gas volume fraction per annulus node [-] (capped at 0.9)."""
        pg = np.maximum(state.p_a, 1.0e4)
        vg = state.m_g * self._rt_m / pg
        return np.clip(vg / self.grid.volume_a_m3, 0.0, 0.9)

    def initial_state(self, pump_m3_s: float) -> State:
        """Return a hydrostatic guess with the pump flow everywhere (see :meth:`steady`)."""
        rho = self.params.density_kg_m3
        z = self.grid.z_m
        p0 = self.params.choke_downstream_pa + 1e5
        p = p0 + rho * GRAVITY_M_S2 * z
        return State(p.copy(), p.copy(), np.full(self.n, pump_m3_s),
                     np.full(self.n, pump_m3_s), pump_m3_s, np.zeros(self.n + 1))

    def steady(self, forcing: Forcing, state: State = None, *, tol_pa: float = 1e-3,
               max_iter: int = 500) -> State:
        """Return the steady state for constant ``forcing`` (no gas), by large implicit steps."""
        st = self.initial_state(forcing.pump_m3_s) if state is None else state.copy()
        st.m_g[:] = 0.0
        for _ in range(max_iter):
            old = np.concatenate([st.p_d, st.p_a])
            self.step(st, forcing, 1.0e4)
            if np.max(np.abs(np.concatenate([st.p_d, st.p_a]) - old)) < tol_pa:
                break
        return st

    # -------------------------------------------------------------------- step
    def step(self, st: State, fc: Forcing, dt_s: float) -> State:
        """Advance ``st`` in place by one linearised backward Euler step of ``dt_s`` s."""
        g, p = self.grid, self.params
        n = self.n
        rho0_beta = self._rho0_beta
        rho_d = p.density_kg_m3 + rho0_beta * (st.p_d - ATMOSPHERIC_PA)
        rho_la = p.density_kg_m3 + rho0_beta * (st.p_a - ATMOSPHERIC_PA)
        # count_nonzero: ndarray.any's Python-level dispatch cost more than the test
        gas = fc.gas is not None or np.count_nonzero(st.m_g) > 0
        if gas:
            pg = np.maximum(st.p_a, 1.0e4)
            rho_g = pg / self._rt_m
            vg = st.m_g / rho_g
            alpha = np.minimum(vg / g.volume_a_m3, 0.9)
            rho_a = (1.0 - alpha) * rho_la + alpha * rho_g
        else:
            rho_a = rho_la
        rf = self._rf
        rf[:n] = rho_d[:-1]
        rf[:n] += rho_d[1:]
        rf[n:] = rho_a[:-1]
        rf[n:] += rho_a[1:]
        rf *= 0.5
        q = self._q
        q[:n] = st.q_d
        q[n:] = st.q_a
        aq = np.abs(q)
        # secant friction coefficients (Darcy-Weisbach + local losses), Pa s/m³
        if self._law is None:
            fq = friction_factor_times_flow(q, rf, self._area, self._diam, self._rough,
                                            p.viscosity_pa_s)
        else:
            fq = friction_factor_times_flow_faces(q, rf, self._faces, self._law)
        k_loc = self._k_loc.copy()
        k_loc[n:] += fc.k_pack
        c = rf * self._half_inv_a2 * (fq * self._l_over_d + k_loc * (aq + 1e-7))
        m = rf * self._l_over_a / dt_s
        b = 1.0 / (m + c)
        a = b * (m * q + rf * self._grav_l)
        b_d, b_a = b[:n], b[n:]
        a_d, a_a = a[:n], a[n:]
        rho_bit = 0.5 * (rho_d[-1] + rho_a[-1])
        an = fc.nozzle_area_m2
        c_b = rho_bit * (abs(st.q_b) + 1e-7) / (2.0 * p.nozzle_cd ** 2 * an ** 2)
        m_b = rho_bit * self.nozzle_length_m / an / dt_s
        b_b = 1.0 / (m_b + c_b)
        a_b = b_b * m_b * st.q_b
        comp_d, comp_a, cwt, cct, band = self._step_constants(dt_s)
        slip = self._slip
        ab = self._ab
        ab[:] = band
        if gas:
            # gas expansion into the downstream (shallower) node of each annulus face
            up_gas = (st.q_a + slip) > 0.0
            ratio = np.where(up_gas, pg[1:] / pg[:-1], 1.0)
            alpha_up = np.where(up_gas, alpha[1:], 0.0)
            cexp = 1.0 + alpha_up * (ratio - 1.0)
            slip_src = alpha_up * slip * (ratio - 1.0)
            comp_a = (g.volume_a_m3 * (1.0 - alpha) / p.bulk_modulus_pa + vg / pg) / dt_s
            ab[2, 1::2] = _annulus_diagonal(comp_a, cwt, cct)
        else:
            cexp = 1.0
            slip_src = 0.0
        rhs = self._rhs
        rhs[0::2] = comp_d * st.p_d
        rhs[1::2] = comp_a * st.p_a
        if cwt is not None:
            # pipe wall: (C_w/dt) d(p_d - p_a) leaves the bore and enters the annulus
            # (its band entries are in ``band``)
            dpw = cwt * (st.p_d - st.p_a)
            rhs[0::2] += dpw
            rhs[1::2] -= dpw
        if cct is not None:
            rhs[1::2] += cct * st.p_a
        # drillstring faces k: node 2k -> 2k+2
        ab[2, 0:2 * n:2] += b_d
        ab[2, 2:2 * n + 2:2] += b_d
        ab[0, 2:2 * n + 2:2] -= b_d
        ab[4, 0:2 * n:2] -= b_d
        rhs[0:2 * n:2] -= a_d
        rhs[2:2 * n + 2:2] += a_d
        # annulus faces k: node 2k+3 (deeper) -> 2k+1
        ab[2, 3:2 * n + 2:2] += b_a
        ab[2, 1:2 * n:2] += cexp * b_a
        ab[4, 1:2 * n:2] -= b_a
        ab[0, 3:2 * n + 2:2] -= cexp * b_a
        rhs[3:2 * n + 2:2] -= a_a
        rhs[1:2 * n:2] += cexp * a_a + slip_src
        # bit: 2N -> 2N+1
        i_d, i_a = 2 * n, 2 * n + 1
        ab[2, i_d] += b_b
        ab[2, i_a] += b_b
        ab[1, i_a] -= b_b
        ab[3, i_d] -= b_b
        rhs[i_d] -= a_b
        rhs[i_a] += a_b
        # washouts: string node k -> annulus node k, orifice
        wash_lin = []
        for node, area in fc.washouts:
            if area <= 0.0:
                continue
            rho_w = 0.5 * (rho_d[node] + rho_a[node])
            coef = 0.62 * area * math.sqrt(2.0 / rho_w)
            dp0 = st.p_d[node] - st.p_a[node]
            phi, dphi = _orifice(dp0)
            w1 = coef * dphi
            w0 = coef * phi - w1 * dp0
            u, w = 2 * node, 2 * node + 1
            ab[2, u] += w1
            ab[2, w] += w1
            ab[1, w] -= w1
            ab[3, u] -= w1
            rhs[u] -= w0
            rhs[w] += w0
            wash_lin.append((node, w0, w1))
        # pump and back-pressure pump
        rhs[0] += fc.pump_m3_s
        rhs[1] += fc.bpp_m3_s
        # choke at annulus node 0
        cv = self.choke_cv_m2(fc.choke_pct)
        dpc = st.p_a[0] - p.choke_downstream_pa
        phi, dphi = _orifice(dpc)
        kc = cv / math.sqrt(rho_a[0])
        qc1 = kc * dphi
        qc0 = kc * phi
        ab[2, 1] += qc1
        rhs[1] += -qc0 + qc1 * st.p_a[0]
        # losses to the formation
        loss_lin = []
        for node, coef, p_form in fc.losses:
            if coef > 0.0 and st.p_a[node] > p_form:
                i = 2 * node + 1
                ab[2, i] += coef
                rhs[i] += coef * p_form
                loss_lin.append((node, coef, p_form))
        # gas influx at the bottom annulus node
        gas_kv = 0.0
        if gas and fc.gas is not None and fc.gas[0] > 0.0 and st.p_a[-1] < fc.gas[1]:
            gas_kv = fc.gas[0] * self._rt_m / pg[-1]
            ab[2, i_a] += gas_kv
            rhs[i_a] += gas_kv * fc.gas[1]
        _, _, x, info = _dgbsv(2, 2, self._abx, rhs, overwrite_ab=1, overwrite_b=0)
        if info != 0:
            raise FloatingPointError(f'singular hydraulic system (dgbsv info {info})')
        p_d_new = x[0::2]
        p_a_new = x[1::2]
        st.q_d = a_d + b_d * (p_d_new[:-1] - p_d_new[1:])
        st.q_a = a_a + b_a * (p_a_new[1:] - p_a_new[:-1])
        st.q_b = float(a_b + b_b * (p_d_new[-1] - p_a_new[-1]))
        fl = self.flows
        fl.choke_m3_s = float(qc0 + qc1 * (p_a_new[0] - st.p_a[0]))
        fl.washout_m3_s = sum(w0 + w1 * (p_d_new[k] - p_a_new[k]) for k, w0, w1 in wash_lin) \
            if wash_lin else 0
        q_loss_nodes = [(k, c * (p_a_new[k] - pf)) for k, c, pf in loss_lin]
        fl.loss_m3_s = float(sum(q for _, q in q_loss_nodes)) if q_loss_nodes else 0.0
        # gas mass transport (explicit upwind, with the new face flows)
        if gas:
            vflux = st.q_a + slip
            src = np.where(vflux > 0.0, rho_g[1:] * alpha[1:], rho_g[:-1] * alpha[:-1]) * vflux
            dm = np.zeros(n + 1)
            dm[:-1] += src
            dm[1:] -= src
            dm[0] -= rho_g[0] * alpha[0] * max(fl.choke_m3_s, 0.0)
            for k, q in q_loss_nodes:
                dm[k] -= rho_g[k] * alpha[k] * max(q, 0.0)
            influx = gas_kv * (fc.gas[1] - p_a_new[-1]) / self._rt_m * pg[-1] \
                if gas_kv > 0.0 else 0.0
            fl.gas_influx_kg_s = float(max(influx, 0.0))
            dm[-1] += fl.gas_influx_kg_s
            st.m_g = np.maximum(st.m_g + dt_s * dm, 0.0)
        else:
            fl.gas_influx_kg_s = 0.0
        st.p_d = p_d_new.copy()
        st.p_a = p_a_new.copy()
        return st

    def packoff_drop_pa(self, st: State, face: int, k_loss: float) -> float:
        """Local pressure drop K rho q|q| / (2 A²) of a pack-off on annulus ``face``, Pa."""
        g = self.grid
        rho = float(self.liquid_density(0.5 * (st.p_a[face] + st.p_a[face + 1])))
        q = st.q_a[face]
        return k_loss * rho * q * abs(q) / (2.0 * g.area_a_m2[face] ** 2)
