"""Yield-stress drilling muds: Herschel-Bulkley (and Bingham) friction in pipe and annulus.

A drilling mud is not Newtonian: it does not flow below a yield stress and
thins with shear above it. The Herschel-Bulkley law (Herschel & Bulkley
1926; API RP 13D, 2010, sec. 7) is::

    tau = tau_y + K gamma_dot^n        (|tau| > tau_y; no shear below tau_y)

with yield stress tau_y [Pa], consistency K [Pa s^n] and flow index n [-].
Bingham plastic is n = 1, K = mu_p (plastic viscosity); Newtonian is also
tau_y = 0.

**Laminar flow, exact.** For a fluid whose shear rate is gamma_dot(tau),
the mean velocity at wall shear stress tau_w is (Rabinowitsch-Mooney;
Bird, Stewart & Lightfoot, *Transport Phenomena*, 2nd ed., sec. 8.3)::

    pipe, diameter D:   v = (D / 2) / tau_w^3 * integral_0^tau_w tau^2 gamma_dot(tau) dtau
    slot, gap h:        v = (h / 2) / tau_w^2 * integral_0^tau_w tau   gamma_dot(tau) dtau

with the force balance tau_w = (dp/dL) D / 4 (pipe) and tau_w = (dp/dL) h / 2
(slot). For Herschel-Bulkley, with a = 1/n and Delta = tau_w - tau_y > 0,
the integrals are closed form (substitute tau = tau_y + Delta s)::

    pipe: v = (D/2) Delta (Delta/K)^a / tau_w^3
              * (tau_y^2/(a+1) + 2 tau_y Delta/(a+2) + Delta^2/(a+3))
    slot: v = (h/2) Delta (Delta/K)^a / tau_w^2 * (tau_y/(a+1) + Delta/(a+2))

For Bingham these reduce to the Buckingham-Reiner equation (pipe),
v = tau_w D/(8 mu_p) (1 - 4 xi/3 + xi^4/3), and its slot analogue,
v = tau_w h/(6 mu_p) (1 - 3 xi/2 + xi^3/2), xi = tau_y / tau_w. Dropping the
xi^4 and xi^3 terms gives the textbook gradients (Bourgoyne et al., *Applied
Drilling Engineering*, SPE 1986, eqs. 4.59 and 4.66)::

    pipe: dp/dL = 32 mu_p v / D^2 + 16 tau_y / (3 D)
    slot: dp/dL = 12 mu_p v / h^2 + 3 tau_y / h

**Annulus as a slot.** A concentric annulus of hole D_o and pipe D_i is
treated as a slot of gap h = (D_o - D_i) / 2 and width pi (D_o + D_i) / 2
(narrow-slot approximation, API RP 13D; exact to ~1 % for D_i/D_o > 0.3).
Its hydraulic diameter D_h = D_o - D_i = 2 h, so the Newtonian laminar law
is f = 96 / Re (not the 64 / Re that the Newtonian default uses).

**Transition and turbulence.** The laminar wall stress defines the Darcy
factor f_lam = 8 tau_w / (rho v^2) and the generalised (Metzner-Reed)
Reynolds number Re_g = C / f_lam (C = 64 pipe, 96 slot), i.e. rho v D_h /
mu_w with mu_w the apparent viscosity at the wall; for a Newtonian fluid
Re_g is the usual Re. Turbulent: Haaland's formula with Re_g (the
plastic-viscosity Reynolds number approach for yield-stress muds). Between
Re_g = 2000 and 4000 the two are blended with a smoothstep, as for the
Newtonian default.

This module is used only when the well has a ``rheology`` key; without it
the simulator keeps its Newtonian law bit for bit.
"""

from dataclasses import dataclass
import math
from typing import Mapping

import numpy as np
from packoff_monitor.errors import ScenarioError

try:
    # np.interp's compiled kernel: np.interp checks for complex values and a period, then
    # calls it with the same arrays, so the floats are the same; the checks were a quarter
    # of the friction law's cost at every step. Any other numpy: np.interp itself.
    from numpy._core.multiarray import interp as _interp
except ImportError:   # pragma: no cover
    _interp = np.interp

#: Wall-shear-stress excess over the yield stress tabulated for the inversion, Pa.
_DELTA_PA = np.logspace(-5.0, 4.0, 721)
#: Smallest velocity the secant friction is evaluated at, m/s (a gelled mud at rest).
MIN_VELOCITY_M_S = 1.0e-5


@dataclass(frozen=True)
class Rheology:
    """Herschel-Bulkley parameters (SI): tau = tau_y + K gamma_dot^n."""

    yield_stress_pa: float
    consistency_pa_sn: float
    flow_index: float

    @property
    def model(self) -> str:
        """``newtonian``, ``bingham`` or ``herschel_bulkley``."""
        if self.flow_index == 1.0:
            return 'newtonian' if self.yield_stress_pa == 0.0 else 'bingham'
        return 'herschel_bulkley'


def parse_rheology(raw, default_viscosity_pa_s: float, source: str):
    """Return the :class:`Rheology` of a well's ``rheology`` key, or None when absent.

    Forms::

        rheology: {model: newtonian, viscosity_pa_s: 0.012}
        rheology: {model: bingham, yield_point_pa: 7.0, plastic_viscosity_pa_s: 0.02}
        rheology: {model: herschel_bulkley, yield_stress_pa: 4.0,
                   consistency_pa_sn: 0.3, flow_index: 0.7}
    """
    if raw is None:
        return None
    if not isinstance(raw, Mapping):
        raise ScenarioError(f'{source}: well key rheology must be a mapping')
    model = raw.get('model')
    keys = {'newtonian': ('viscosity_pa_s',),
            'bingham': ('yield_point_pa', 'plastic_viscosity_pa_s'),
            'herschel_bulkley': ('yield_stress_pa', 'consistency_pa_sn', 'flow_index')}
    if model not in keys:
        raise ScenarioError(f'{source}: well key rheology.model must be one of '
                            f'{", ".join(keys)}, got {model!r}')
    unknown = set(raw) - {'model', *keys[model]}
    if unknown:
        raise ScenarioError(f'{source}: well key rheology ({model}) has unknown key(s) '
                            f'{sorted(unknown)}')
    vals = {}
    for k in keys[model]:
        if k == 'viscosity_pa_s' and k not in raw:
            vals[k] = float(default_viscosity_pa_s)
            continue
        try:
            v = float(raw[k])
        except (KeyError, TypeError, ValueError):
            raise ScenarioError(f'{source}: well key rheology.{k} must be a number') from None
        if not math.isfinite(v) or v < 0.0 or (k != 'yield_point_pa'
                                               and k != 'yield_stress_pa' and v <= 0.0):
            raise ScenarioError(f'{source}: well key rheology.{k} out of range: {v}')
        vals[k] = v
    if model == 'newtonian':
        return Rheology(0.0, vals['viscosity_pa_s'], 1.0)
    if model == 'bingham':
        return Rheology(vals['yield_point_pa'], vals['plastic_viscosity_pa_s'], 1.0)
    if not 0.1 <= vals['flow_index'] <= 1.5:
        raise ScenarioError(f'{source}: well key rheology.flow_index must be in [0.1, 1.5]')
    return Rheology(vals['yield_stress_pa'], vals['consistency_pa_sn'], vals['flow_index'])


def mean_velocity_pipe(tau_w_pa, rh: Rheology, diameter_m: float):
    """Exact laminar mean velocity in a pipe at wall shear stress ``tau_w_pa``, m/s."""
    tw = np.asarray(tau_w_pa, dtype=float)
    ty, a = rh.yield_stress_pa, 1.0 / rh.flow_index
    d = np.maximum(tw - ty, 0.0)
    core = ty * ty / (a + 1.0) + 2.0 * ty * d / (a + 2.0) + d * d / (a + 3.0)
    with np.errstate(divide='ignore', invalid='ignore'):
        v = 0.5 * diameter_m * d * (d / rh.consistency_pa_sn) ** a * core / tw ** 3
    return np.where(d > 0.0, v, 0.0)


def mean_velocity_slot(tau_w_pa, rh: Rheology, gap_m: float):
    """Exact laminar mean velocity in a slot of gap ``gap_m`` at wall stress ``tau_w_pa``, m/s."""
    tw = np.asarray(tau_w_pa, dtype=float)
    ty, a = rh.yield_stress_pa, 1.0 / rh.flow_index
    d = np.maximum(tw - ty, 0.0)
    with np.errstate(divide='ignore', invalid='ignore'):
        v = (0.5 * gap_m * d * (d / rh.consistency_pa_sn) ** a
             * (ty / (a + 1.0) + d / (a + 2.0)) / tw ** 2)
    return np.where(d > 0.0, v, 0.0)


class LaminarLaw:
    """Laminar wall shear stress tau_w(v) of one rheology, pipe and slot, by table inversion.

    The mean velocity scales with the size (v = D F_pipe(tau_w), v = h
    F_slot(tau_w)), so one table of F per shape serves every face; the
    inversion interpolates log(tau_w - tau_y) against log(v / size), which
    is linear at both ends (power laws), so the error is below 1e-4.
    """

    def __init__(self, rh: Rheology):
        self.rheology = rh
        tw = rh.yield_stress_pa + _DELTA_PA
        self._log_delta = np.log(_DELTA_PA)
        self._log_f_pipe = np.log(mean_velocity_pipe(tw, rh, 1.0))
        self._log_f_slot = np.log(mean_velocity_slot(tw, rh, 1.0))

    def wall_stress_pa(self, velocity_m_s, size_m, slot):
        """tau_w at mean velocity ``velocity_m_s`` (> 0) for pipe diameters / slot gaps, Pa.

        ``slot`` is a boolean array (True: slot of gap ``size_m``).
        """
        x = np.log(np.maximum(velocity_m_s, MIN_VELOCITY_M_S) / size_m)
        lp, ls = self.log_excess(x, False), self.log_excess(x, True)
        return self.rheology.yield_stress_pa + np.exp(np.where(slot, ls, lp))

    def log_excess(self, x, slot: bool):
        """log(tau_w - tau_y) at x = log(v / size) of pipes (or slots), by the table.

        Beyond the table's upper end the last power law is extended.
        """
        log_f = self._log_f_slot if slot else self._log_f_pipe
        inside = _interp(x, log_f, self._log_delta)
        beyond = self._log_delta[-1] + self.rheology.flow_index * (x - log_f[-1])
        return np.where(x > log_f[-1], beyond, inside)


class RheologyFaces:
    """What :func:`friction_factor_times_flow_faces` needs of the faces that never changes.

    Faces ``:n_pipe`` are pipes, the rest slots (the simulator's drillstring
    faces, then its annulus faces); computed once per well instead of at
    every step (the same floats).
    """

    def __init__(self, area_m2, diameter_h_m, roughness_m, n_pipe: int):
        self.area_m2 = np.asarray(area_m2, dtype=float)
        self.n_pipe = int(n_pipe)
        d = np.asarray(diameter_h_m, dtype=float)
        slot = np.arange(len(self.area_m2)) >= self.n_pipe
        self.size_m = np.where(slot, 0.5 * d, d)
        self.re_constant = np.where(slot, 96.0, 64.0)
        self.rough_term = (np.asarray(roughness_m, dtype=float) / d / 3.7) ** 1.11


def friction_factor_times_flow_faces(flow_m3_s, density_kg_m3, faces: RheologyFaces,
                                     law: LaminarLaw):
    """Darcy factor times |q| (m³/s) for a yield-stress mud, laminar to turbulent.

    The faces' hydraulic diameter is D for a pipe, D_o - D_i = 2 h for an
    annulus (a slot of gap h). f_lam = 8 tau_w / (rho v^2) from the exact laminar law,
    Re_g = C / f_lam (C = 64 pipe, 96 slot), turbulent Haaland at Re_g,
    smoothstep blend over 2000 < Re_g < 4000. As q -> 0 the laminar term
    tends to 8 tau_y A / (rho v): the gelled mud resists with its yield
    stress, regularised at :data:`MIN_VELOCITY_M_S`.
    """
    area = faces.area_m2
    aq = np.abs(flow_m3_s)
    v = np.maximum(aq / area, MIN_VELOCITY_M_S)
    k = faces.n_pipe
    x = np.log(v / faces.size_m)
    lg = np.concatenate([law.log_excess(x[:k], False), law.log_excess(x[k:], True)])
    tau = law.rheology.yield_stress_pa + np.exp(lg)
    f_lam = 8.0 * tau / (density_kg_m3 * v * v)
    re = faces.re_constant / f_lam
    rec = np.maximum(re, 1.0)
    turb = (-1.8 * np.log10(faces.rough_term + 6.9 / rec)) ** -2.0
    w = np.minimum(np.maximum((re - 2000.0) / 2000.0, 0.0), 1.0)
    w = w * w * (3.0 - 2.0 * w)
    return ((1.0 - w) * f_lam + w * turb) * v * area
