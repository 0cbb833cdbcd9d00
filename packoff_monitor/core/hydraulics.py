"""Simplified hydraulics of an MPD well (eq. 1-2) and its calibration.

The friction in each part ``j`` of the flow path is modelled as

    f_j(q) = k_j2 q² + k_j1                                          (eq. 2)

for the terms ``j`` in :func:`FRICTION_TERMS`: the drillstring ``'d'``, the
bit ``'b'``, the whole annulus ``'a'`` and the annulus segments
``'a1'..'aN'`` (segment 1 deepest, docs/interface.md). Each term is measured by a
pressure difference corrected for hydrostatics (eq. 1e-1h):

    y_d  = p_p + ρ g h_1 - p_d                       (= θ_d f_d, eq. 1e)
    y_b  = p_d - p_a,1                               (= θ_b f_b, eq. 1f)
    y_a  = p_a,1 - p_c - ρ g h_1                     (= θ_a f_a, eq. 1g)
    y_ai = p_a,i - p_a,i+1 - ρ g (h_i - h_i+1)       (= θ_ai f_ai, eq. 1h)

with p_a,N+1 = p_c at depth h_N+1 = 0. ``h_1`` is the depth of annulus
sensor 1 (the bit; the paper writes h_TVD, which is the same for the paper's
well). :func:`fit_calibration` fits k_j1, k_j2 by least squares on the
steady levels of a fault-free flow sweep (the paper's Sec. 4 regression) and
the choke characteristic g_c(u_c) of eq. (1b).

Size: about 1080 lines, because the model (about 330), the calibration record
with the well it was made for (about 270) and the fit of the sweep with its
storage factors (about 320) share the friction-term table and are read
together; splitting them would put one equation in two places.
"""

from dataclasses import dataclass, field, replace
import math
from pathlib import Path
from typing import Mapping

import numpy as np
from packoff_monitor.errors import CalibrationError
from packoff_monitor.rig import RigSample, RigSeries, SCALAR_CHANNELS
from packoff_monitor.text import l_min
from packoff_monitor.well import GRAVITY_M_S2, load_yaml, Well, yaml_float
from scipy import signal
import yaml

_COL = {c.key: j for j, c in enumerate(SCALAR_CHANNELS)}
#: Pressure at which the well file's density holds, Pa.
ATMOSPHERIC_PA = 101325.0
_N_SCALAR = len(SCALAR_CHANNELS)
#: Largest elasticity d ln f / d ln q a steady friction law is taken to have (a nozzle's
#: is 2, a turbulent pipe's 1.75-2; a level chord beyond this is noise).
ELASTICITY_MAX = 2.5
#: A friction law at least this steep is turbulent (a pipe's 1.75-2, a nozzle's 2): no
#: regime with a steeper law lies beyond it (:meth:`HydraulicsModel.regime_bound`).
TURBULENT_ELASTICITY = 1.75
#: Steepest chord d ln f / d ln q of a steady friction across a laminar-turbulent
#: transition: from f = 16/Re at Re 2100 to Blasius' 0.079 Re^-0.25 at Re 3000 the
#: friction grows 2.87 times over a flow ratio of 1.43, a chord of 2.95
#: (:meth:`HydraulicsModel.regime_bound`).
TRANSITION_ELASTICITY = 3.0

#: The parts of the path whose V/β the calibration scales (:func:`fit_storage_factors`).
STORAGE_PARTS = ('drillstring', 'annulus')
#: Storage factors outside this range are not taken from a sweep (nor read from a file).
STORAGE_FACTOR_RANGE = (0.5, 2.0)
#: Smoothing of the storage fit's series (the time constant of the observer's Δq̂), s.
STORAGE_FIT_SMOOTHING_S = 10.0


def FRICTION_TERMS(n_annulus: int) -> tuple:  # noqa: N802 - name fixed by the shared API
    """Friction term names for a well with ``n_annulus`` annulus sensors.

    Returns
    -------
    tuple of str
        ``('d', 'b', 'a', 'a1', ..., 'aN')``.
    """
    return ('d', 'b', 'a') + tuple(f'a{i + 1}' for i in range(int(n_annulus)))


@dataclass(frozen=True)
class ChokeCharacteristic:
    """Choke characteristic g_c(u_c) of eq. (1b), as a table.

    The choke flow is q_c = g_c(u_c) sqrt(|p_c - p_c,0|). Between table
    points g_c is interpolated linearly; outside, it is held at the end value.

    Attributes
    ----------
    opening_pct : tuple of float, shape (m,)
        Choke openings u_c, % (0-100), increasing.
    gc_m3_s_sqrt_pa : tuple of float, shape (m,)
        g_c at those openings, m³/s/√Pa.
    """

    opening_pct: tuple = ()
    gc_m3_s_sqrt_pa: tuple = ()

    def gc(self, opening_pct):
        """g_c(u_c), m³/s/√Pa; NaN if the table is empty.

        Parameters
        ----------
        opening_pct : float or ndarray
            Choke opening u_c, %.
        """
        if not self.opening_pct:
            return np.full(np.shape(opening_pct), np.nan) if np.ndim(opening_pct) else math.nan
        out = np.interp(opening_pct, self.opening_pct, self.gc_m3_s_sqrt_pa)
        return float(out) if np.ndim(out) == 0 else out


@dataclass(frozen=True)
class Calibration:
    """Friction coefficients of eq. (2) per term, the choke characteristic and fit quality.

    Attributes
    ----------
    k1_pa : dict of str to float
        k_j1 per term of :func:`FRICTION_TERMS`, Pa.
    k2_pa_s2_m6 : dict of str to float
        k_j2 per term, Pa s²/m⁶.
    choke : ChokeCharacteristic
        g_c(u_c).
    r_squared : dict of str to float
        Coefficient of determination of the fit per term [-].
    residual_rms_pa : dict of str to float
        RMS of the fit residual over the steady levels per term, Pa.
    flow_levels_m3_s : tuple of float, shape (L,)
        Mean pump flow of each steady level of the sweep, increasing, m³/s.
    residual_pa : dict of str to tuple of float
        Per term, the residual y_j - f_j(q) at each flow level, shape (L,), Pa.
        Eq. (2) is only a fit: this is the part of the real friction it
        misses, used to predict how θ̂ drifts with flow (see
        :meth:`HydraulicsModel.expected_theta`).
    flow_difference_m3_s : tuple of float, shape (L,) or ()
        Mean q_c - q_bpp - q_p at each flow level, m³/s: the flow difference a
        fault-free well shows at that rate (flow meters' rate-dependent
        offsets; the mud expanding from the pump's pressure to the choke's,
        which a volume balance reads as a gain). Empty in calibrations
        written before it was recorded (taken as 0).
    well_name : str
        The well the sweep was run on.
    compressible_hydrostatics : bool
        The hydrostatics the coefficients were fitted with (see
        :class:`HydraulicsModel`); the model uses the same.
    well_fingerprint : str
        :meth:`Well.geometry_fingerprint` of the well it was made for ('' in
        calibrations written before it was recorded).
    well_geometry : dict
        :meth:`Well.geometry` of that well, to say what differs.
    storage_factors : dict of str to float
        ``drillstring`` and ``annulus``: the factors on the well file's V/β
        that the sweep's transients show (:func:`fit_storage_factors`); empty
        in calibrations written before they were fitted (taken as 1).
    storage_rms_m3_s : tuple of float, shape (2,) or ()
        RMS over the sweep of the flow the mass balance leaves unexplained
        with the well file's V/β and with the fitted factors, m³/s.
    """

    k1_pa: dict
    k2_pa_s2_m6: dict
    choke: ChokeCharacteristic = field(default_factory=ChokeCharacteristic)
    r_squared: dict = field(default_factory=dict)
    residual_rms_pa: dict = field(default_factory=dict)
    flow_levels_m3_s: tuple = ()
    residual_pa: dict = field(default_factory=dict)
    flow_difference_m3_s: tuple = ()
    well_name: str = ''
    compressible_hydrostatics: bool = True
    well_fingerprint: str = ''
    well_geometry: dict = field(default_factory=dict)
    storage_factors: dict = field(default_factory=dict)
    storage_rms_m3_s: tuple = ()

    @property
    def terms(self) -> tuple:
        """Term names in :func:`FRICTION_TERMS` order."""
        n = sum(1 for k in self.k1_pa if k.startswith('a') and k != 'a')
        return FRICTION_TERMS(n)

    def for_well(self, well: Well) -> 'Calibration':
        """Return this calibration stamped with ``well``'s name and geometry fingerprint."""
        return replace(self, well_name=well.name,
                       well_fingerprint=well.geometry_fingerprint(),
                       well_geometry=well.geometry())

    def check_well(self, well: Well, source: str = '<memory>', warn=None) -> None:
        """Refuse this calibration for ``well`` unless it was made for it.

        It must have every friction term of the well, name the same well and carry the
        fingerprint of the same geometry (depths, diameters, sensor depths). A
        calibration without the fingerprint (written before it was recorded) is
        accepted, with one line to ``warn``.

        Raises
        ------
        CalibrationError
            One line naming ``source``, the key and what differs.
        """
        missing = [t for t in FRICTION_TERMS(well.n_annulus) if t not in self.k1_pa]
        if missing:
            raise CalibrationError(f'{source}: calibration has no friction term '
                                   f'{missing[0]!r} for well {well.name!r} '
                                   f'({well.n_annulus} annulus sensors)')
        redo = 'run calibrate on a flow sweep of this well'
        if self.well_name and self.well_name != well.name:
            raise CalibrationError(f'{source}: key well_name: made for well '
                                   f'{self.well_name!r}, not for {well.name!r} of '
                                   f'{well.source}; {redo}')
        if not self.well_fingerprint:
            if warn is not None:
                named = f'well {self.well_name!r}' if self.well_name else 'no well'
                warn(f'{source}: no key well_fingerprint (a calibration from before they '
                     f'recorded the well geometry; it names {named}): cannot check it was '
                     f'made for the geometry of {well.source}; recalibrate to make it '
                     'checkable')
            return
        if self.well_fingerprint != well.geometry_fingerprint():
            now = well.geometry()
            diff = [k for k in now if self.well_geometry.get(k) != now[k]]
            what = (f'{diff[0]} {self.well_geometry.get(diff[0])} in the calibration, '
                    f'{now[diff[0]]} in {well.source}') if diff else \
                f'fingerprint {self.well_fingerprint}, {well.source} has ' \
                f'{well.geometry_fingerprint()}'
            raise CalibrationError(f'{source}: key well_fingerprint: made for another '
                                   f'geometry of well {well.name!r} ({what}); {redo}')

    def to_dict(self) -> dict:
        """Plain-type mapping, as written by :meth:`save`."""
        stamp = {}
        if self.well_fingerprint:
            stamp = {'well_fingerprint': self.well_fingerprint,
                     'well_geometry': {k: (list(v) if isinstance(v, (list, tuple)) else v)
                                       for k, v in self.well_geometry.items()}}
        storage = {}
        if self.storage_factors:
            storage = {'storage_factors': {k: float(v) for k, v in self.storage_factors.items()}}
        return {
            'well_name': self.well_name,
            **stamp,
            'compressible_hydrostatics': bool(self.compressible_hydrostatics),
            **storage,
            'k1_pa': {k: float(v) for k, v in self.k1_pa.items()},
            'k2_pa_s2_m6': {k: float(v) for k, v in self.k2_pa_s2_m6.items()},
            'choke': {'opening_pct': [float(v) for v in self.choke.opening_pct],
                      'gc_m3_s_sqrt_pa': [float(v) for v in self.choke.gc_m3_s_sqrt_pa]},
            'fit': {
                'r_squared': {k: float(v) for k, v in self.r_squared.items()},
                'residual_rms_pa': {k: float(v) for k, v in self.residual_rms_pa.items()},
                'flow_levels_m3_s': [float(v) for v in self.flow_levels_m3_s],
                'residual_pa': {k: [float(x) for x in v] for k, v in self.residual_pa.items()},
                'flow_difference_m3_s': [float(v) for v in self.flow_difference_m3_s],
                'storage_rms_m3_s': [float(v) for v in self.storage_rms_m3_s],
            },
        }

    def save(self, path) -> None:
        """Write the calibration as YAML to ``path``."""
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False),
                              encoding='utf-8')

    @classmethod
    def from_dict(cls, raw, source: str = '<memory>') -> 'Calibration':
        """Validate a parsed calibration mapping.

        Raises
        ------
        CalibrationError
            One line naming ``source`` and the offending key.
        """
        if not isinstance(raw, Mapping):
            raise CalibrationError(f'{source}: a calibration file must be a YAML mapping')

        def table(key, node):
            if not isinstance(node, Mapping) or not node:
                raise CalibrationError(f'{source}: missing key {key!r} (a mapping per term)')
            out = {}
            for term, v in node.items():
                v = yaml_float(v)
                if isinstance(v, bool) or not isinstance(v, (int, float)) \
                        or not math.isfinite(v):
                    raise CalibrationError(f'{source}: key {key}.{term} must be a finite '
                                           f'number, got {v!r}')
                out[str(term)] = float(v)
            return out

        k1 = table('k1_pa', raw.get('k1_pa'))
        k2 = table('k2_pa_s2_m6', raw.get('k2_pa_s2_m6'))
        for term in ('d', 'b', 'a'):
            for key, tab in (('k1_pa', k1), ('k2_pa_s2_m6', k2)):
                if term not in tab:
                    raise CalibrationError(f'{source}: missing key {key}.{term}')
        if set(k1) != set(k2):
            raise CalibrationError(f'{source}: keys k1_pa and k2_pa_s2_m6 name different '
                                   f'terms ({sorted(k1)} vs {sorted(k2)})')
        choke_raw = raw.get('choke') or {}
        try:
            u = tuple(float(yaml_float(v)) for v in choke_raw.get('opening_pct', []))
            g = tuple(float(yaml_float(v)) for v in choke_raw.get('gc_m3_s_sqrt_pa', []))
        except (TypeError, ValueError, AttributeError):
            raise CalibrationError(f'{source}: key choke must hold lists opening_pct and '
                                   'gc_m3_s_sqrt_pa of numbers') from None
        if len(u) != len(g) or any(b <= a for a, b in zip(u, u[1:])):
            raise CalibrationError(f'{source}: key choke.opening_pct must increase and match '
                                   'choke.gc_m3_s_sqrt_pa in length')
        fit = raw.get('fit') or {}
        try:
            r2 = {k: float(yaml_float(v)) for k, v in (fit.get('r_squared') or {}).items()}
            rms = {k: float(yaml_float(v))
                   for k, v in (fit.get('residual_rms_pa') or {}).items()}
            levels = tuple(float(yaml_float(v)) for v in fit.get('flow_levels_m3_s') or [])
            resid = {k: tuple(float(yaml_float(x)) for x in v)
                     for k, v in (fit.get('residual_pa') or {}).items()}
            dq = tuple(float(yaml_float(v)) for v in fit.get('flow_difference_m3_s') or [])
            storage_rms = tuple(float(yaml_float(v)) for v in fit.get('storage_rms_m3_s') or [])
        except (TypeError, ValueError, AttributeError):
            raise CalibrationError(f'{source}: key fit holds a value that is not a '
                                   'number') from None
        for k, v in resid.items():
            if len(v) != len(levels):
                raise CalibrationError(f'{source}: key fit.residual_pa.{k} must have one '
                                       'value per fit.flow_levels_m3_s')
        if dq and (len(dq) != len(levels) or not all(math.isfinite(v) for v in dq)):
            raise CalibrationError(f'{source}: key fit.flow_difference_m3_s must have one '
                                   'finite value per fit.flow_levels_m3_s')
        factors = raw.get('storage_factors') or {}
        if not isinstance(factors, Mapping) or set(factors) - set(STORAGE_PARTS):
            raise CalibrationError(f'{source}: key storage_factors must be a mapping with keys '
                                   f'{" and ".join(STORAGE_PARTS)}')
        for part, v in factors.items():
            v = yaml_float(v)
            if isinstance(v, bool) or not isinstance(v, (int, float)) \
                    or not STORAGE_FACTOR_RANGE[0] <= v <= STORAGE_FACTOR_RANGE[1]:
                raise CalibrationError(
                    f'{source}: key storage_factors.{part} must be a number in '
                    f'[{STORAGE_FACTOR_RANGE[0]:g}, {STORAGE_FACTOR_RANGE[1]:g}], got {v!r}')
        factors = {str(k): float(yaml_float(v)) for k, v in factors.items()}
        name = raw.get('well_name', '')
        fingerprint = raw.get('well_fingerprint', '')
        geometry = raw.get('well_geometry', {})
        if not isinstance(name, str) or not isinstance(fingerprint, str):
            raise CalibrationError(f'{source}: keys well_name and well_fingerprint must be '
                                   'strings')
        if not isinstance(geometry, Mapping):
            raise CalibrationError(f'{source}: key well_geometry must be a mapping')
        geometry = {str(k): (list(v) if isinstance(v, (list, tuple)) else v)
                    for k, v in geometry.items()}
        return cls(k1_pa=k1, k2_pa_s2_m6=k2, choke=ChokeCharacteristic(u, g), r_squared=r2,
                   residual_rms_pa=rms, flow_levels_m3_s=levels, residual_pa=resid,
                   flow_difference_m3_s=dq, well_name=name,
                   compressible_hydrostatics=bool(raw.get('compressible_hydrostatics', True)),
                   well_fingerprint=fingerprint, well_geometry=geometry,
                   storage_factors=factors, storage_rms_m3_s=storage_rms)

    @classmethod
    def load(cls, path, well: Well | None = None, warn=None) -> 'Calibration':
        """Read a calibration YAML written by :meth:`save`.

        Parameters
        ----------
        path : path-like
            The file.
        well : Well or None
            If given, the calibration must have been made for it (:meth:`check_well`).
        warn : callable or None
            Called with one line when the file cannot be checked against ``well``.

        Raises
        ------
        CalibrationError
            One line naming the file and the key.
        """
        cal = cls.from_dict(load_yaml(path, CalibrationError), source=str(path))
        if well is not None:
            cal.check_well(well, str(path), warn)
        return cal


def flow_range_text(flow_range_m3_s) -> str:
    """Return a calibrated flow range (lowest, highest, m³/s) in words: ``300-1100 L/min``.

    The one rendering of :attr:`HydraulicsModel.flow_range_m3_s` in messages
    (the flow-range status, the review's note, the operating-point bias).
    """
    lo, hi = flow_range_m3_s
    return f'{l_min(lo):.0f}-{l_min(hi):.0f} L/min'


class HydraulicsModel:
    """The well's hydraulics for the observer: friction (eq. 2), hydrostatics, g_c.

    Parameters
    ----------
    well : Well
        Geometry, sensors, fluid.
    calibration : Calibration
        Friction coefficients for every term of ``FRICTION_TERMS(well.n_annulus)``.

    Raises
    ------
    CalibrationError
        If the calibration lacks a term of this well.

    Notes
    -----
    Eq. (1e-1h) take the hydrostatic head ρ g Δh with a constant density.
    Water is compressible (β = 2.2 GPa): at 250 bar it is 1.1 % denser
    than at the surface, and a choke move of 5 bar changes the head of the
    2530 m column by ~6 kPa - 1 % of the annulus friction, several σ of
    θ̂_a. With ``calibration.compressible_hydrostatics`` (default) each column's head uses
    ρ(p̄) = ρ0 (1 + (p̄ - p_atm)/β) at the mean of its two end pressures, so
    choke moves and flow changes do not show as friction changes. The
    constant part is absorbed in k_j1 by the calibration, which uses the
    same model.
    """

    def __init__(self, well: Well, calibration: Calibration):
        self.well = well
        self.compressible = bool(calibration.compressible_hydrostatics)
        self.calibration = calibration
        self.terms = FRICTION_TERMS(well.n_annulus)
        missing = [t for t in self.terms if t not in calibration.k1_pa]
        if missing:
            raise CalibrationError(f'calibration has no friction term {missing[0]!r} for '
                                   f'well {well.name!r} ({well.n_annulus} annulus sensors)')
        self.k1_pa = np.array([calibration.k1_pa[t] for t in self.terms])
        self.k2_pa_s2_m6 = np.array([calibration.k2_pa_s2_m6[t] for t in self.terms])
        depths = np.array(list(well.annulus_sensor_depths_m) + [0.0])
        self.sensor_depths_m = depths[:-1]
        rho_g = well.density_kg_m3 * GRAVITY_M_S2
        #: Hydrostatic corrections of y_j (eq. 1e-1h), shape (n_terms,), Pa.
        self.hydrostatic_pa = np.concatenate([
            [rho_g * depths[0], 0.0, -rho_g * depths[0]], -rho_g * (depths[:-1] - depths[1:])])
        self.n_annulus = well.n_annulus
        self._y_matrix, self._y_offset_pa = self._regressand_map()
        #: Columns of a row (:func:`packoff_monitor.rig.channels` order) that the model's
        #: linear equations use: all but the MPD set point, a command in no equation and
        #: NaN without one (a zero column in a product would change how it is summed).
        self.linear_columns = np.array([j for j in range(_N_SCALAR + well.n_annulus)
                                        if j != _COL['mpd_setpoint_pa']])
        self._y_matrix_kept = np.ascontiguousarray(self._y_matrix[:, self.linear_columns])
        levels = np.asarray(calibration.flow_levels_m3_s, dtype=float)
        self._levels = levels
        self._resid = np.array([calibration.residual_pa.get(t, np.zeros(len(levels)))
                                for t in self.terms]).reshape(len(self.terms), len(levels))
        dq = np.asarray(calibration.flow_difference_m3_s, dtype=float)
        self._dq = dq if len(dq) == len(levels) else np.zeros(len(levels))
        with np.errstate(divide='ignore', invalid='ignore'):
            f_l = self.friction_pa(levels).reshape(len(levels), len(self.terms))
            #: θ the observer converges to at each sweep level, shape (L, n_terms).
            self._theta_levels = 1.0 + np.where(np.abs(f_l) > 0, self._resid.T / f_l, 0.0)
        at_levels = np.column_stack([self._theta_levels,
                                     self._dq]).reshape(len(levels), len(self.terms) + 1)
        self._spread = _leave_one_out(levels, at_levels)
        self._elasticity_levels = self._steady_elasticity_at_levels()

    def _steady_elasticity_at_levels(self) -> np.ndarray:
        """Return d ln S_j / d ln q of the calibrated steady law at each level, shape (L, n_terms).

        S_j(q) = θ_j(q) f_j(q) = f_j(q) + r_j(q), eq. (2) plus the level residual: the
        friction the sweep measured. At each level the log-log chord between its two
        neighbours (one-sided at the end levels); with fewer than two levels, eq. (2)'s
        own, 2 k_2 q² / f.
        """
        lv = self._levels
        if len(lv) < 2:
            return np.zeros((len(lv), len(self.terms)))
        s = self.friction_pa(lv).reshape(len(lv), len(self.terms)) + self._resid.T
        lo = np.maximum(np.arange(len(lv)) - 1, 0)
        hi = np.minimum(np.arange(len(lv)) + 1, len(lv) - 1)
        with np.errstate(divide='ignore', invalid='ignore'):
            e = np.log(s[hi] / s[lo]) / np.log(lv[hi] / lv[lo])[:, None]
        # A term whose steady friction is not positive at a level has no elasticity
        # there: eq. (2)'s own is kept.
        own = self._equation_elasticity(lv)
        return np.clip(np.where(np.isfinite(e), e, own), 0.0, ELASTICITY_MAX)

    def _equation_elasticity(self, flow_m3_s) -> np.ndarray:
        """Return eq. (2)'s own d ln f_j / d ln q = 2 k_2 q² / f_j(q), shape of friction_pa."""
        q = np.asarray(flow_m3_s, dtype=float)
        with np.errstate(divide='ignore', invalid='ignore'):
            return 2.0 * np.multiply.outer(q * q, self.k2_pa_s2_m6) / self.friction_pa(q)

    def friction_elasticity(self, flow_m3_s) -> np.ndarray:
        """Elasticity d ln S_j / d ln q of the friction the sweep measured, at flow q.

        Departure (docs/method.md §2, "Local flows"): the observer evaluates each
        term at its local flow, which differs from q_p by the few per cent a
        pressure transient stores. How much the friction moves with that
        difference is the slope of the friction the sweep measured, not of eq.
        (2): the two-parameter fit k_2 q² + k_1 does not follow a yield-stress or
        transitional mud's curve locally (on a development well's annulus 0.86
        against the measured 0.55), and the local flow then over-corrected a choke
        move by half again. Linear between the levels (of the chords at them,
        :meth:`_steady_elasticity_at_levels`), held beyond the end levels;
        eq. (2)'s own, 2 k_2 q² / f_j(q), without two levels.

        Parameters
        ----------
        flow_m3_s : float or ndarray, shape (n,)
            Pump flow, m³/s.

        Returns
        -------
        ndarray, shape (n_terms,) or (n, n_terms)
            ε_j [-].
        """
        q = np.asarray(flow_m3_s, dtype=float)
        lv = self._levels
        if len(lv) < 2:
            return self._equation_elasticity(q)
        e = self._elasticity_levels
        k = np.clip(np.searchsorted(lv, q) - 1, 0, len(lv) - 2)
        w = np.clip((q - lv[k]) / (lv[k + 1] - lv[k]), 0.0, 1.0)
        return e[k] + w[..., None] * (e[k + 1] - e[k])

    def _regressand_map(self):
        """Write y = A @ row + c (eq. 1e-1h; compressible heads are linear in p too)."""
        n_a = self.n_annulus
        n_ch = _N_SCALAR + n_a
        a_mat = np.zeros((3 + n_a, n_ch))
        c = np.zeros(3 + n_a)
        k = 1.0 / (2.0 * self.well.bulk_modulus_pa) if self.compressible else 0.0
        scale = (1.0 - ATMOSPHERIC_PA * 2.0 * k)
        pp, pd, pc = (_COL['pump_pressure_pa'], _COL['drillstring_pressure_pa'],
                      _COL['choke_pressure_pa'])
        # y_d = p_p - p_d + H_d (1 + ((p_p + p_d)/2 - p_atm)/β)
        h_d = self.hydrostatic_pa[0]
        a_mat[0, pp] += 1.0 + h_d * k
        a_mat[0, pd] += -1.0 + h_d * k
        c[0] = h_d * scale
        a_mat[1, pd] += 1.0
        a_mat[1, _N_SCALAR] -= 1.0
        for i in range(n_a):
            lo = _N_SCALAR + i
            up = _N_SCALAR + i + 1 if i + 1 < n_a else pc
            h_i = self.hydrostatic_pa[3 + i]
            a_mat[3 + i, lo] += 1.0 + h_i * k
            a_mat[3 + i, up] += -1.0 + h_i * k
            c[3 + i] = h_i * scale
        a_mat[2] = a_mat[3:].sum(axis=0)     # the annulus is the sum of its segments
        c[2] = c[3:].sum()
        return a_mat, c

    @property
    def regressand_map(self) -> tuple:
        """Return ``(A, c)``: y = A @ row + c (eq. 1e-1h), as :meth:`measured_friction_pa`."""
        return self._y_matrix, self._y_offset_pa

    @property
    def drillstring_compliance_m3_pa(self) -> float:
        """k_d V_d / β_d, m³/Pa (k_d: the calibration's storage factor, 1 without one)."""
        return (self.calibration.storage_factors.get('drillstring', 1.0)
                * self.well.drillstring_volume_m3 / self.well.bulk_modulus_pa)

    @property
    def annulus_compliance_m3_pa(self) -> float:
        """k_a V_a / β_a, m³/Pa (k_a: the calibration's storage factor, 1 without one)."""
        return (self.calibration.storage_factors.get('annulus', 1.0)
                * self.well.annulus_volume_m3 / self.well.bulk_modulus_pa)

    def storage_weights_m3_pa(self) -> tuple:
        """Return the weights of the stored volume Σ (V/β) p̄ of each part of the path, m³/Pa.

        ``(drillstring, annulus)``: the drillstring's (V_d/β) p̄_d with p̄_d =
        (p_p + p_d)/2, weights on (p_p, p_d), shape (2,); annulus segment i's
        (between sensor i and the next one up, or the choke) (V_a/β) p̄_a,i,
        weights on (p_a,1 .. p_a,N, p_c), shape (N_a, N_a + 1), each segment a
        share of V_a by its length. The observer's mass balance (Δq̂) and the
        storage-consistent return flow of the synthetic data both use these.
        """
        n_a = self.n_annulus
        depths = np.append(self.sensor_depths_m, 0.0)
        c_d, c_a = self.drillstring_compliance_m3_pa, self.annulus_compliance_m3_pa
        annulus = np.zeros((n_a, n_a + 1))
        for i in range(n_a):
            frac = (depths[i] - depths[i + 1]) / self.well.vertical_depth_m
            annulus[i, i] += 0.5 * c_a * frac
            annulus[i, i + 1] += 0.5 * c_a * frac
        return np.array([0.5 * c_d, 0.5 * c_d]), annulus

    @property
    def integrated_density_kg_m4(self) -> float:
        """M of eq. (1c), kg/m⁴."""
        return self.well.integrated_density_kg_m4

    def friction_pa(self, flow_m3_s):
        """Friction of every term at flow q (eq. 2).

        Parameters
        ----------
        flow_m3_s : float or ndarray, shape (n,)
            Flow q_b, m³/s.

        Returns
        -------
        ndarray, shape (n_terms,) or (n, n_terms)
            f_j(q) = k_j2 q² + k_j1, Pa.
        """
        q = np.asarray(flow_m3_s, dtype=float)
        return np.multiply.outer(q * q, self.k2_pa_s2_m6) + self.k1_pa

    def measured_friction_pa(self, matrix) -> np.ndarray:
        """Compute the regressands y_j of eq. (1e-1h) from measured pressures.

        Parameters
        ----------
        matrix : ndarray, shape (8 + N_a,) or (n, 8 + N_a)
            Samples in :func:`packoff_monitor.rig.channels` order, SI.

        Returns
        -------
        ndarray, shape (n_terms,) or (n, n_terms)
            y_j, Pa.
        """
        m = np.asarray(matrix, dtype=float)[..., self.linear_columns]
        return m @ self._y_matrix_kept.T + self._y_offset_pa

    def choke_flow_m3_s(self, opening_pct, choke_pressure_pa):
        """q_c = g_c(u_c) sqrt(|p_c - p_c,0|) (eq. 1b), m³/s; NaN without a choke table."""
        dp = np.abs(np.asarray(choke_pressure_pa, dtype=float)
                    - self.well.choke_downstream_pressure_pa)
        return self.calibration.choke.gc(opening_pct) * np.sqrt(dp)

    def expected_theta(self, flow_m3_s) -> np.ndarray:
        """θ the observer converges to at steady flow q without any incident.

        Parameters
        ----------
        flow_m3_s : float
            Pump flow, m³/s.

        Returns
        -------
        ndarray, shape (n_terms,)
            1 + r_j(q) / f_j(q) [-], r_j the calibration residual interpolated
            linearly between the sweep's flow levels; beyond its end levels (with
            three levels or more) the least-squares line through the three end
            levels' θ, continued (:func:`_continued`).

        Notes
        -----
        Eq. (2) is a two-parameter fit of a friction that really depends on
        the Reynolds number; the part it misses makes θ̂ drift with flow.
        The detector uses the difference of this function between the
        current and the baseline flow to move μ0 of the friction parameters
        with a known flow change instead of re-learning it.
        """
        if len(self._levels) == 0:
            return np.ones(len(self.terms))
        lv = self._levels
        if len(lv) >= 3 and not lv[0] <= flow_m3_s <= lv[-1]:
            # Beyond the sweep: θ continued along the end levels' line (departure;
            # holding the end level's residual made θ drift back to 1).
            return _continued(float(flow_m3_s), lv, self._theta_levels)
        f = self.friction_pa(flow_m3_s)
        r = np.array([np.interp(flow_m3_s, lv, row) for row in self._resid])
        with np.errstate(divide='ignore', invalid='ignore'):
            out = 1.0 + np.where(np.abs(f) > 0, r / f, 0.0)
        return out

    def expected_delta_q(self, flow_m3_s) -> float:
        """Δq̂ the observer shows at steady flow q without any incident, m³/s.

        The sweep's fault-free flow difference (:attr:`Calibration.flow_difference_m3_s`)
        interpolated linearly between its levels and continued along the line of the
        three end levels beyond them (held with fewer than three levels); 0 without one.
        """
        lv = self._levels
        if len(lv) == 0:
            return 0.0
        if len(lv) >= 3 and not lv[0] <= flow_m3_s <= lv[-1]:
            return float(_continued(float(flow_m3_s), lv, self._dq))
        return float(np.interp(flow_m3_s, lv, self._dq))

    @property
    def flow_range_m3_s(self) -> tuple:
        """Lowest and highest flow level of the calibration sweep, m³/s ((nan, nan): none)."""
        if len(self._levels) == 0:
            return (math.nan, math.nan)
        return (float(self._levels[0]), float(self._levels[-1]))

    #: A flow within this fraction beyond the sweep's end levels counts as calibrated.
    FLOW_RANGE_TOLERANCE = 0.02

    def outside_flow_range(self, flow_m3_s) -> np.ndarray:
        """Tell, per flow (m³/s, any shape), whether it lies outside the calibration sweep.

        Outside means more than :data:`FLOW_RANGE_TOLERANCE` below its lowest
        or above its highest level (non-finite flows are not outside; without
        sweep levels nothing is).
        """
        q = np.asarray(flow_m3_s, dtype=float)
        lo, hi = self.flow_range_m3_s
        if not math.isfinite(lo):
            return np.zeros(q.shape, dtype=bool)
        tol = self.FLOW_RANGE_TOLERANCE
        with np.errstate(invalid='ignore'):
            return (q < lo * (1.0 - tol)) | (q > hi * (1.0 + tol))

    def regime_bound(self, flow_m3_s) -> np.ndarray:
        """How far above the continued law θ may be beyond the sweep, shape (n_terms,).

        Beyond the sweep's end levels the calibrated law continues at its end
        elasticity e (:meth:`_steady_elasticity_at_levels`). A friction's
        elasticity grows with the flow (a yield stress, then laminar, then
        turbulent flow), so there the friction lies *above* that law: beyond
        the top (r = q / q_top > 1) by at most r^(E_t - e) - 1, E_t =
        :data:`TRANSITION_ELASTICITY`, the steepest chord of a laminar annulus
        turning turbulent; a term already at :data:`TURBULENT_ELASTICITY` or more (a
        turbulent pipe, the bit's nozzles) has no regime ahead and gets 0.
        Below the bottom level (r = q / q_low < 1) a flow may turn laminar or
        yield-stress dominated, its friction falling more slowly: at most
        r^-e - 1. Departure (not in the paper): on a development well whose sweep
        ended at 1155 L/min, laminar in the annulus, the annulus friction at
        1320 L/min stood 14-23 % above the continued law (turbulent beyond the
        sweep), where the leave-one-out spread allowed about 2 %. 0 inside the
        sweep and without two levels.
        """
        lv = self._levels
        n_t = len(self.terms)
        if len(lv) < 2:
            return np.zeros(n_t)
        q = float(flow_m3_s)
        if lv[0] <= q <= lv[-1] or not q > 0.0:
            return np.zeros(n_t)
        if q > lv[-1]:
            e = self._elasticity_levels[-1]
            r = q / lv[-1]
            return np.where(e < TURBULENT_ELASTICITY, r ** (TRANSITION_ELASTICITY - e) - 1.0, 0.0)
        e = self._elasticity_levels[0]
        return (q / lv[0]) ** (-e) - 1.0

    def calibration_spread(self, flow_m3_s) -> np.ndarray:
        """How far the calibrated flow dependence may be off at steady flow q.

        Returns
        -------
        ndarray, shape (n_terms + 1,)
            Per θ term [-], then Δq̂ (m³/s): the leave-one-level-out error of
            :meth:`expected_theta` / :meth:`expected_delta_q` (each sweep level
            predicted from its neighbours: interpolated inside, the next
            levels' line continued at the ends), interpolated between the
            levels; beyond the sweep it grows by the end level's error per level
            spacing further out (what continuing the end line would miss). Zeros
            without a sweep.
        """
        lv = self._levels
        n = len(self.terms) + 1
        if len(lv) < 2:
            return np.zeros(n)
        q = float(flow_m3_s)
        out = np.array([np.interp(q, lv, col) for col in self._spread.T])
        if q > lv[-1]:
            out = self._spread[-1] * (1.0 + (q - lv[-1]) / (lv[-1] - lv[-2]))
        elif q < lv[0]:
            out = self._spread[0] * (1.0 + (lv[0] - q) / (lv[1] - lv[0]))
        return out


@dataclass(frozen=True)
class SteadyLevel:
    """One steady interval of a flow sweep.

    Attributes
    ----------
    start_s, end_s : float
        The part of the interval used (after settling), s.
    flow_m3_s : float
        Mean pump flow, m³/s.
    friction_pa : ndarray, shape (n_terms,)
        Mean y_j, Pa.
    """

    start_s: float
    end_s: float
    flow_m3_s: float
    friction_pa: np.ndarray


def find_steady_levels(series: RigSeries, *, steady_min_s: float = 60.0,
                       settle_s: float = 30.0, rel_tol: float = 0.01,
                       min_flow_m3_s: float = 1.0e-3, settle_fraction: float = 0.0) -> list:
    """Intervals of constant pump flow in a sweep.

    Parameters
    ----------
    series : RigSeries
        The sweep.
    steady_min_s : float
        Minimum length of a steady interval after settling, s.
    settle_s : float
        Time dropped at the start of each interval (hydraulic transients), s.
        An interval must last ``settle_s + steady_min_s`` to count.
    settle_fraction : float
        ... and at least this share of each interval is dropped [-] (0: only
        ``settle_s``). A deep well with heavy mud settles slowly: on the
        3400 m, 1400 kg/m³ evaluation well, 30 s of a 120 s level left θ̂_b
        0.25 % off at 900 L/min (about one window standard deviation) and 18
        false alarms in 4 h of drilling. Dropping more of short levels costs
        averaging (on the paper well, half of each 120 s level gave a false
        alarm after a flow change); hold the levels longer instead (300 s
        left none on either well).
    rel_tol : float
        Flow counts as constant while within ``rel_tol`` of the interval's
        first (1 s averaged) value [-].
    min_flow_m3_s : float
        Intervals with less flow (pumps off) are ignored, m³/s.

    Returns
    -------
    list of tuple (start_index, stop_index)
        Index ranges (after settling) of the steady intervals.
    """
    t = np.asarray(series.t_s, dtype=float)
    q = np.asarray(series.column('pump_flow_m3_s'), dtype=float)
    n = len(t)
    if n < 2:
        return []
    dt = float(np.median(np.diff(t)))
    k = max(1, int(round(1.0 / dt)))
    qs = np.convolve(np.nan_to_num(q), np.ones(k) / k, mode='same')
    out = []
    start = 0
    for i in range(1, n + 1):
        ref = qs[start]
        if i == n or abs(qs[i] - ref) > rel_tol * max(abs(ref), min_flow_m3_s):
            first = start + int(round(settle_s / dt))
            if ref >= min_flow_m3_s and (i - first) * dt >= steady_min_s:
                first = max(first, start + int(round(settle_fraction * (i - k - start))))
                out.append((first, i - k))
            start = i
    return [(a, b) for a, b in out if b > a]


def fit_calibration(series: RigSeries, well: Well, *, steady_min_s: float = 60.0,
                    settle_s: float = 30.0, rel_tol: float = 0.01,
                    min_levels: int = 3, compressible: bool = True,
                    settle_fraction: float = 0.0) -> Calibration:
    """Fit eq. (2) per friction term, and g_c, on the steady levels of a flow sweep.

    Parameters
    ----------
    series : RigSeries
        A fault-free sweep of the pump flow over the operating range (the
        paper: 300-1100 L/min), each level held at least
        ``steady_min_s + settle_s``.
    well : Well
        The well.
    steady_min_s, settle_s, rel_tol, settle_fraction : float
        See :func:`find_steady_levels`.
    min_levels : int
        Minimum number of distinct steady flow levels.
    compressible : bool
        Fit with compressible hydrostatics (:class:`HydraulicsModel`, Notes).

    Returns
    -------
    Calibration
        With R² and the RMS residual (Pa) per term over the levels.

    Raises
    ------
    CalibrationError
        Too few steady levels, or non-finite data.

    Notes
    -----
    For each term j, k_j1 and k_j2 minimise Σ_l (ȳ_j,l - k_j2 q̄_l² - k_j1)²
    over the level means (ȳ, q̄) - the paper's "regression of the pressure
    drop adjusted for hydrostatic pressure" (Sec. 4). Level means rather
    than raw samples weigh each flow equally and average the noise. The
    choke characteristic is g_c = q_c / sqrt(|p_c - p_c,0|), averaged per
    distinct choke opening (1 % bins).
    """
    levels = find_steady_levels(series, steady_min_s=steady_min_s, settle_s=settle_s,
                                rel_tol=rel_tol, settle_fraction=settle_fraction)
    m = np.asarray(series.matrix, dtype=float)
    model_terms = FRICTION_TERMS(well.n_annulus)
    dummy = Calibration(k1_pa=dict.fromkeys(model_terms, 0.0),
                        k2_pa_s2_m6=dict.fromkeys(model_terms, 0.0),
                        compressible_hydrostatics=compressible)
    model = HydraulicsModel(well, dummy)
    rows_q, rows_y, rows = [], [], []
    for a, b in levels:
        block = m[a:b]
        finite = np.isfinite(block[:, model.linear_columns])   # the set point may be NaN
        if not finite.all():
            block = block[finite.all(axis=1)]
            if len(block) == 0:
                continue
        rows_q.append(float(block[:, _COL['pump_flow_m3_s']].mean()))
        rows_y.append(np.append(model.measured_friction_pa(block).mean(axis=0),
                                _flow_difference(block)))
        rows.append(block)
    # Merge levels at the same flow (a sweep up and down visits each twice).
    order = np.argsort(rows_q)
    q_l, y_l = [], []
    for i in order:
        if q_l and abs(rows_q[i] - q_l[-1][-1]) <= rel_tol * rows_q[i]:
            q_l[-1].append(rows_q[i])
            y_l[-1].append(rows_y[i])
        else:
            q_l.append([rows_q[i]])
            y_l.append([rows_y[i]])
    if len(q_l) < min_levels:
        raise CalibrationError(f'calibration sweep has {len(q_l)} steady flow level(s), '
                               f'needs {min_levels} (each held >= {steady_min_s + settle_s:.0f}'
                               ' s)')
    q = np.array([np.mean(v) for v in q_l])
    y = np.array([np.mean(v, axis=0) for v in y_l])
    y, dq = y[:, :-1], y[:, -1]
    a_mat = np.column_stack([q * q, np.ones_like(q)])
    coef, *_ = np.linalg.lstsq(a_mat, y, rcond=None)
    fit = a_mat @ coef
    resid = y - fit
    ss_res = np.sum(resid ** 2, axis=0)
    ss_tot = np.sum((y - y.mean(axis=0)) ** 2, axis=0)
    with np.errstate(divide='ignore', invalid='ignore'):
        r2 = np.where(ss_tot > 0, 1.0 - ss_res / ss_tot, 1.0)
    rms = np.sqrt(ss_res / len(q))
    # Choke characteristic per distinct opening.
    allrows = np.concatenate(rows)
    u_raw = allrows[:, _COL['choke_opening_pct']]
    u = np.round(u_raw)
    dp = np.abs(allrows[:, _COL['choke_pressure_pa']] - well.choke_downstream_pressure_pa)
    ok = dp > 1.0e3
    gc = np.full(len(u), np.nan)
    gc[ok] = allrows[ok, _COL['choke_flow_m3_s']] / np.sqrt(dp[ok])
    openings, values = [], []
    for uu in np.unique(u[ok]):
        sel = ok & (u == uu)
        openings.append(float(np.mean(u_raw[sel])))
        values.append(float(np.mean(gc[sel])))
    cal = Calibration(
        k1_pa={t: float(coef[1, j]) for j, t in enumerate(model_terms)},
        k2_pa_s2_m6={t: float(coef[0, j]) for j, t in enumerate(model_terms)},
        choke=ChokeCharacteristic(tuple(openings), tuple(values)),
        r_squared={t: float(r2[j]) for j, t in enumerate(model_terms)},
        residual_rms_pa={t: float(rms[j]) for j, t in enumerate(model_terms)},
        flow_levels_m3_s=tuple(float(v) for v in q),
        residual_pa={t: tuple(float(v) for v in resid[:, j]) for j, t in enumerate(model_terms)},
        flow_difference_m3_s=tuple(float(v) for v in dq), well_name=well.name,
        compressible_hydrostatics=compressible)
    factors, rms = fit_storage_factors(series, HydraulicsModel(well, cal))
    return replace(cal, storage_factors=factors, storage_rms_m3_s=rms)


def fit_storage_factors(series: RigSeries, model: 'HydraulicsModel') -> tuple:
    """Fit the factors k_d, k_a on the well file's V_d/β and V_a/β to a sweep's transients.

    Departure (not in the paper): the observer's mass balance (Δq̂ and the
    local flows of docs/method.md §2) stores (V/β) dp̄/dt in each part of the
    path, with V and β from the well file. A rig's path is softer: the pipe
    wall and the casing swell with pressure, and the standpipe and the choke
    manifold hold mud the well file does not know. On the development wells
    the well file's V/β left 1.5-12 L/min rms of unexplained flow over the
    sweep (2.5-16 over its choke steps), and the factors (1.0-1.2 each) cut
    it to 0.7-10 L/min. A drillstring and an annulus factor are
    separable because the sweep's pump steps move mostly the standpipe
    pressure and its choke steps every pressure alike.

    Fitted by least squares on the sweep's samples (after the first 60 s):
    LP(q_c - q_bpp - q_p - Δq_cal(q_p)) + k_d d/dt LP(S_d) + k_a d/dt LP(S_a)
    + b = 0, S the stored volumes of :meth:`HydraulicsModel.storage_weights_m3_pa`
    at unit factors, Δq_cal the sweep's fault-free flow difference at the
    level, LP a first-order low-pass of the Δq̂ time constant (10 s; every term
    is filtered alike, so its exact form hardly moves the factors), b a constant.

    Returns
    -------
    (factors, rms)
        ``{'drillstring': k_d, 'annulus': k_a}`` and the RMS of the
        unexplained flow with unit factors and with these (m³/s); ``({}, ())``
        without a choke flow meter, and ``({}, (rms, rms))`` if either factor
        falls outside :data:`STORAGE_FACTOR_RANGE` (the sweep does not
        determine them: the well file's V/β are kept).
    """
    m = np.asarray(series.matrix, dtype=float)
    t = np.asarray(series.t_s, dtype=float)
    n_a = model.n_annulus
    pc = _COL['choke_pressure_pa']
    cols = ([_COL['pump_flow_m3_s'], _COL['choke_flow_m3_s'], _COL['pump_pressure_pa'],
             _COL['drillstring_pressure_pa']] + [_N_SCALAR + i for i in range(n_a)] + [pc])
    x = m[:, cols]
    ok = np.isfinite(x).all(axis=1)
    if len(t) < 2 or ok.sum() < 2:
        return {}, ()
    # Gaps (a dropped sample, a sensor out) are bridged linearly.
    x = np.column_stack([np.interp(t, t[ok], x[ok, j]) for j in range(x.shape[1])])
    q_bpp = np.nan_to_num(m[:, _COL['backpressure_pump_flow_m3_s']])
    q_p, q_c = x[:, 0], x[:, 1]
    cal = model.calibration
    unit = HydraulicsModel(model.well, replace(cal, storage_factors={}))
    w_d, w_a = unit.storage_weights_m3_pa()
    s_d = x[:, 2:4] @ w_d
    s_a = (x[:, 4:] @ w_a.T).sum(axis=1)
    levels = np.asarray(cal.flow_levels_m3_s, dtype=float)
    dq_cal = (np.interp(q_p, levels, np.asarray(cal.flow_difference_m3_s, dtype=float))
              if len(cal.flow_difference_m3_s) == len(levels) and len(levels) else 0.0)
    dt = float(np.median(np.diff(t)))
    a = min(1.0, dt / STORAGE_FIT_SMOOTHING_S)

    def low_pass(v):
        # a first-order recursion, y <- (1 - a) y + a v, started at the first value
        return signal.lfilter([a], [1.0, a - 1.0], v, zi=[(1.0 - a) * v[0]])[0]

    y = low_pass(q_c - q_bpp - q_p - dq_cal)[1:]
    rates = np.column_stack([np.diff(low_pass(s)) / dt for s in (s_d, s_a)])
    use = t[1:] >= t[0] + 60.0
    if use.sum() < 10:
        return {}, ()
    y, rates = y[use], rates[use]
    base = y + rates.sum(axis=1)
    before = float(np.std(base))
    design = np.column_stack([rates, np.ones(len(y))])
    coef, *_ = np.linalg.lstsq(design, -y, rcond=None)
    lo, hi = STORAGE_FACTOR_RANGE
    if not all(math.isfinite(c) and lo <= c <= hi for c in coef[:2]):
        return {}, (before, before)
    after = float(np.std(y + design @ coef))
    return dict(zip(STORAGE_PARTS, (float(coef[0]), float(coef[1])))), (before, after)


def _flow_difference(block) -> float:
    """Mean q_c - q_bpp - q_p of a steady level's rows, m³/s (0 without a choke flow meter)."""
    q_c = block[:, _COL['choke_flow_m3_s']]
    if not np.isfinite(q_c).any():
        return 0.0
    q_b = np.nan_to_num(block[:, _COL['backpressure_pump_flow_m3_s']])
    d = q_c - q_b - block[:, _COL['pump_flow_m3_s']]
    return float(np.nanmean(d))


def _continued(q: float, levels, values) -> np.ndarray:
    """Continue ``values`` (shape (L,) or (L, k)) beyond the levels along the end slope.

    From the end level nearest q, with the slope of the least-squares line
    through the three levels there (the two there are, with only two): two
    levels' slope would carry one noisy level's error far beyond the sweep.
    The line itself does not pass through the end level, and evaluating it
    at q put a step into μ0's flow correction where the flow crossed the
    sweep's end (on a development well 6-8 σ of the window means at once,
    raised as a lost circulation 10 s later); continuing from the end level
    keeps it continuous.
    """
    values = np.asarray(values, dtype=float)
    levels = np.asarray(levels, dtype=float)
    k = min(3, len(levels))
    low = q < levels[0]
    sel = slice(0, k) if low else slice(len(levels) - k, len(levels))
    x, y = levels[sel], values[sel]
    dx = x - x.mean()
    slope = np.tensordot(dx, y - y.mean(axis=0), axes=(0, 0)) / float(dx @ dx)
    end = 0 if low else -1
    return y[end] + slope * (q - x[end])


def _leave_one_out(levels, values) -> np.ndarray:
    """Error of predicting each level's values from its neighbours, shape of ``values``.

    Inside: linear interpolation between the two neighbours; at the ends: the
    line of the next (up to three) levels continued (what
    :meth:`HydraulicsModel.expected_theta` does beyond the sweep), or the
    neighbour's value held with two levels.
    """
    n = len(levels)
    err = np.zeros_like(values)
    if n < 2:
        return err
    if n >= 3:
        err[0] = np.abs(values[0] - _continued(levels[0], levels[1:], values[1:]))
        err[-1] = np.abs(values[-1] - _continued(levels[-1], levels[:-1], values[:-1]))
    else:
        err[0] = np.abs(values[0] - values[1])
        err[-1] = np.abs(values[-1] - values[-2])
    for k in range(1, n - 1):
        w = (levels[k] - levels[k - 1]) / (levels[k + 1] - levels[k - 1])
        err[k] = np.abs(values[k] - (values[k - 1] + w * (values[k + 1] - values[k - 1])))
    return err


def sample_matrix(sample: RigSample) -> np.ndarray:
    """Return a :class:`RigSample` as one row, shape (8 + N_a,), channels order."""
    return sample.as_vector()
