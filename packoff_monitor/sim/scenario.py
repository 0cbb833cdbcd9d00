"""Scenario files for the well simulator: schedules, noise and incidents.

A scenario is YAML (format in ``docs/simulator.md``). It names a well file
(relative to the scenario file), the run's duration and sample rate, the
noise, the operator's inputs (pump flow, back-pressure pump flow, choke
opening or choke pressure setpoint) and a list of incidents. Field units
(L/min) appear only in keys that say so (``*_l_min``); values are converted
to SI here.
"""

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np

from packoff_monitor.errors import ScenarioError, WellFileError
from packoff_monitor.text import m3_s
from packoff_monitor.well import load_well, load_yaml, Well, well_from_dict, yaml_float

#: Incident types the simulator knows (docs/interface.md incident keys).
INCIDENT_TYPES = ('pack_off', 'lost_circulation', 'drillstring_washout', 'gas_influx',
                  'bit_nozzle_plugging')

#: Magnitude keys allowed for each incident type (one of them is required).
_MAGNITUDE_KEYS = {
    'pack_off': ('pressure_drop_pa', 'open_area_fraction'),
    'lost_circulation': ('loss_flow_l_min',),
    'drillstring_washout': ('leak_flow_l_min',),
    'gas_influx': ('influx_kg_s',),
    'bit_nozzle_plugging': ('plugged_area_fraction',),
}
_OPTIONAL_KEYS = {
    'pack_off': (),
    'lost_circulation': ('formation_pressure_pa',),
    'drillstring_washout': (),
    'gas_influx': ('underbalance_pa',),
    'bit_nozzle_plugging': (),
}
_TIMING_KEYS = ('type', 'start_s', 'ramp_s', 'hold_s', 'release_s', 'depth_m', 'name')


@dataclass(frozen=True)
class Schedule:
    """A piecewise-linear input over time, held constant beyond its ends.

    Attributes
    ----------
    t_s : ndarray, shape (k,)
        Breakpoint times, s, non-decreasing.
    value : ndarray, shape (k,)
        Values at the breakpoints, SI units (m³/s, %, Pa).
    """

    t_s: np.ndarray
    value: np.ndarray

    def __call__(self, t_s):
        """Value at time(s) ``t_s`` (s), linear between breakpoints."""
        return np.interp(t_s, self.t_s, self.value)

    @classmethod
    def constant(cls, value: float) -> 'Schedule':
        """Return a schedule that is ``value`` at all times."""
        return cls(np.array([0.0]), np.array([float(value)]))


@dataclass(frozen=True)
class Incident:
    """One incident of a scenario, SI units.

    The incident's strength s(t) in [0, 1] (its *envelope*) is 0 before
    ``start_s``, rises linearly over ``ramp_s``, stays 1 for ``hold_s``,
    falls linearly over ``release_s`` and is 0 after ``end_s``. A short ramp
    makes an abrupt incident, a long one an incipient incident. ``hold_s =
    None`` holds it to the end of the run.

    Attributes
    ----------
    type : str
        One of :data:`INCIDENT_TYPES`.
    start_s, ramp_s, release_s : float
        s.
    hold_s : float or None
        s; None = until the end of the run.
    depth_m : float
        Where it happens, m (bit nozzle plugging and gas influx: the bit).
    magnitude : dict
        The magnitude keys of the type (SI; see ``docs/simulator.md``).
    name : str
        A label for people, default ``<type>_<k>``.
    """

    type: str  # noqa: A003 (the SPEC word)
    start_s: float
    ramp_s: float
    hold_s: Optional[float]
    release_s: float
    depth_m: float
    magnitude: Mapping[str, float]
    name: str

    def end_s(self, duration_s: float) -> float:
        """Time the incident is over (envelope back to 0), s."""
        if self.hold_s is None:
            return float(duration_s)
        return min(float(duration_s),
                   self.start_s + self.ramp_s + self.hold_s + self.release_s)

    def envelope(self, t_s):
        """Return the strength s(t) in [0, 1] at time(s) ``t_s`` (s)."""
        t = np.asarray(t_s, dtype=float)
        up = np.clip((t - self.start_s) / max(self.ramp_s, 1e-9), 0.0, 1.0)
        if self.hold_s is None:
            return up
        t_down = self.start_s + self.ramp_s + self.hold_s
        down = np.clip(1.0 - (t - t_down) / max(self.release_s, 1e-9), 0.0, 1.0)
        return np.minimum(up, down)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario.

    Attributes
    ----------
    well : Well
        The well (its ``extra`` merged with the scenario's ``well_extra``).
    duration_s, sample_rate_hz : float
        Length of the run, s; output sample rate, Hz.
    seed : int
        Seed of the measurement noise.
    relative_noise_std : float
        Noise std as a fraction of each channel's fault-free mean [-].
    noise_reference_s : tuple of float or None
        Interval (start, end), s, whose noise-free mean sets each channel's
        noise std; None = from 0 to the first incident's start.
    choke_opening_noise : bool
        Whether the choke opening (a command) gets noise too.
    pump_flow : Schedule
        m³/s.
    backpressure_pump_flow : Schedule
        m³/s.
    choke_opening : Schedule or None
        %, when the choke is set by opening.
    choke_pressure_setpoint : Schedule or None
        Pa, when a PI controller holds the choke pressure.
    choke_controller : dict
        ``kp_pct_pa``, ``ki_pct_pa_s``, ``initial_opening_pct``.
    incidents : tuple of Incident
    max_cell_m : float
        Largest cell length of the grid, m.
    substeps : int
        Time steps per output sample.
    start_ns : int
        Absolute time of t = 0, ns since the epoch.
    source : str
        The scenario file, for messages.
    """

    well: Well
    duration_s: float
    sample_rate_hz: float
    seed: int
    relative_noise_std: float
    noise_reference_s: Optional[tuple]
    choke_opening_noise: bool
    pump_flow: Schedule
    backpressure_pump_flow: Schedule
    choke_opening: Optional[Schedule]
    choke_pressure_setpoint: Optional[Schedule]
    choke_controller: Mapping[str, float]
    incidents: tuple
    max_cell_m: float = 50.0
    substeps: int = 1
    start_ns: int = 1_700_000_000_000_000_000
    source: str = '<memory>'
    well_path: str = ''
    extra: Mapping[str, Any] = field(default_factory=dict)


def _num(raw: Mapping, key: str, source: str, *, default: Any = ..., low: float = -math.inf,
         high: float = math.inf, low_open: bool = False, where: str = '') -> Any:
    """Fetch a finite number ``raw[key]`` within bounds, or raise ScenarioError."""
    name = f'{where}{key}'
    if key not in raw or raw[key] is None:
        if default is ...:
            raise ScenarioError(f'{source}: missing key {name!r}')
        return default
    value = yaml_float(raw[key])
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f'{source}: key {name!r} must be a number, got {raw[key]!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(f'{source}: key {name!r} must be finite, got {value}')
    if value < low or (low_open and value <= low) or value > high:
        lo = '(' if low_open else '['
        raise ScenarioError(f'{source}: key {name!r} = {value} is outside '
                            f'{lo}{low}, {high}]')
    return value


def parse_schedule(raw: Any, key: str, source: str, *, scale: float = 1.0,
                   low: float = 0.0, high: float = math.inf) -> Schedule:
    """Parse a schedule in one of three forms (see ``docs/simulator.md``).

    * a number: constant;
    * a list of ``[t_s, value]``: piecewise linear between the points;
    * ``{steps: [[t_s, value], ...], ramp_s: r}``: held steps, each change
      ramped linearly over ``r`` s starting at its time.

    ``scale`` converts values to SI (e.g. L/min -> m³/s).
    """
    num = yaml_float(raw)
    if isinstance(num, (int, float)) and not isinstance(num, bool):
        v = _num({key: num}, key, source, low=low, high=high)
        return Schedule.constant(v * scale)
    ramp_s = 0.0
    points = raw
    if isinstance(raw, Mapping):
        unknown = set(raw) - {'steps', 'ramp_s'}
        if unknown:
            raise ScenarioError(f'{source}: key {key!r} has unknown key(s) {sorted(unknown)}'
                                " (expected 'steps', 'ramp_s')")
        if 'steps' not in raw:
            raise ScenarioError(f"{source}: missing key '{key}.steps'")
        ramp_s = _num(raw, 'ramp_s', source, default=0.0, low=0.0, where=f'{key}.')
        points = raw['steps']
    if not isinstance(points, (list, tuple)) or not points:
        raise ScenarioError(f'{source}: key {key!r} must be a number, a list of [t_s, value] '
                            'or {steps: [[t_s, value], ...], ramp_s: s}')
    ts, vs = [], []
    for i, p in enumerate(points):
        if not isinstance(p, (list, tuple)) or len(p) != 2:
            raise ScenarioError(f'{source}: key {key}[{i}] must be a pair [t_s, value], '
                                f'got {p!r}')
        t = _num({'t': p[0]}, 't', source, low=0.0, where=f'{key}[{i}].')
        v = _num({'v': p[1]}, 'v', source, low=low, high=high, where=f'{key}[{i}].')
        if ts and t < ts[-1]:
            raise ScenarioError(f'{source}: key {key}[{i}] time {t} s is before the '
                                f'previous point ({ts[-1]} s)')
        ts.append(t)
        vs.append(v * scale)
    if isinstance(raw, Mapping):
        st, sv = [ts[0]], [vs[0]]
        for t, v in zip(ts[1:], vs[1:]):
            st += [t, t + ramp_s]
            sv += [sv[-1], v]
        ts, vs = st, sv
    return Schedule(np.array(ts), np.array(vs))


def _parse_incident(raw: Any, i: int, source: str, well: Well, duration_s: float) -> Incident:
    where = f'incidents[{i}].'
    if not isinstance(raw, Mapping):
        raise ScenarioError(f'{source}: key incidents[{i}] must be a mapping')
    kind = raw.get('type')
    if kind not in INCIDENT_TYPES:
        raise ScenarioError(f"{source}: key '{where}type' must be one of "
                            f'{", ".join(INCIDENT_TYPES)}, got {kind!r}')
    allowed = set(_TIMING_KEYS) | set(_MAGNITUDE_KEYS[kind]) | set(_OPTIONAL_KEYS[kind])
    unknown = set(raw) - allowed
    if unknown:
        raise ScenarioError(f'{source}: key {where[:-1]!r} ({kind}) has unknown key(s) '
                            f'{sorted(unknown)}; allowed: {sorted(allowed)}')
    start = _num(raw, 'start_s', source, low=0.0, high=duration_s, where=where)
    ramp = _num(raw, 'ramp_s', source, default=1.0, low=0.0, where=where)
    hold = _num(raw, 'hold_s', source, default=None, low=0.0, where=where)
    release = _num(raw, 'release_s', source, default=ramp, low=0.0, where=where)
    h = well.vertical_depth_m
    if kind in ('gas_influx', 'bit_nozzle_plugging'):
        depth = _num(raw, 'depth_m', source, default=h, low=h, high=h, where=where)
    else:
        depth = _num(raw, 'depth_m', source, default=h if kind == 'lost_circulation' else ...,
                     low=0.0, high=h, low_open=True, where=where)
    given = [k for k in _MAGNITUDE_KEYS[kind] if k in raw]
    if len(given) != 1:
        raise ScenarioError(f"{source}: key '{where[:-1]}' ({kind}) needs exactly one of "
                            f'{", ".join(_MAGNITUDE_KEYS[kind])}')
    mag = {}
    for k in given + [k for k in _OPTIONAL_KEYS[kind] if k in raw]:
        if k.endswith('_fraction'):
            lo, hi, lo_open = 0.0, 1.0, True
            if k == 'plugged_area_fraction':
                hi = 0.99
        else:
            lo, hi, lo_open = 0.0, math.inf, True
        mag[k] = _num(raw, k, source, low=lo, high=hi, low_open=lo_open, where=where)
        if k.endswith('_l_min'):
            mag[k.replace('_l_min', '_m3_s')] = m3_s(mag.pop(k))
    if kind == 'pack_off' and mag.get('open_area_fraction', 0.5) >= 1.0:
        raise ScenarioError(f"{source}: key '{where}open_area_fraction' must be < 1")
    name = raw.get('name', f'{kind}_{i + 1}')
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: key '{where}name' must be a non-empty string")
    return Incident(type=kind, start_s=start, ramp_s=ramp, hold_s=hold, release_s=release,
                    depth_m=depth, magnitude=mag, name=name)


_TOP_KEYS = {'well', 'duration_s', 'sample_rate_hz', 'seed', 'noise', 'pump_flow_l_min',
             'backpressure_pump_flow_l_min', 'choke', 'incidents', 'numerics', 'start_time_ns',
             'well_extra', 'description'}


def scenario_from_dict(raw: Any, source: str = '<memory>', base_dir: Any = '.',
                       well: Optional[Well] = None) -> Scenario:
    """Validate a parsed scenario and return a :class:`Scenario`.

    Parameters
    ----------
    raw : mapping
        The parsed YAML.
    source : str
        Name used in error messages.
    base_dir : path-like
        Directory the ``well`` path is relative to.
    well : Well, optional
        Use this well instead of loading ``raw['well']``.

    Raises
    ------
    ScenarioError
        One line naming ``source`` and the offending key.
    """
    if not isinstance(raw, Mapping):
        raise ScenarioError(f'{source}: a scenario file must be a YAML mapping')
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise ScenarioError(f'{source}: unknown key(s) {sorted(unknown)}')
    well_path = ''
    if well is None:
        if not isinstance(raw.get('well'), str):
            raise ScenarioError(f"{source}: missing key 'well' (path of a well file, relative "
                                'to the scenario file)')
        well_path = str(Path(base_dir) / raw['well'])
        try:
            well = load_well(well_path)
        except WellFileError as exc:
            raise ScenarioError(f"{source}: key 'well': {exc}") from None
    extra = raw.get('well_extra', {}) or {}
    if not isinstance(extra, Mapping):
        raise ScenarioError(f"{source}: key 'well_extra' must be a mapping")
    if extra:
        merged = dict(well.extra)
        merged.update(extra)
        well = well_from_dict({**_well_raw(well), **merged}, source=well.source)
    duration = _num(raw, 'duration_s', source, low=0.0, low_open=True)
    rate = _num(raw, 'sample_rate_hz', source, default=10.0, low=0.0, high=1000.0,
                low_open=True)
    seed = raw.get('seed', 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{source}: key 'seed' must be a non-negative integer, "
                            f'got {seed!r}')
    noise = raw.get('noise', {}) or {}
    if not isinstance(noise, Mapping):
        raise ScenarioError(f"{source}: key 'noise' must be a mapping")
    bad = set(noise) - {'relative_std', 'reference_s', 'choke_opening'}
    if bad:
        raise ScenarioError(f"{source}: key 'noise' has unknown key(s) {sorted(bad)}")
    rel = _num(noise, 'relative_std', source, default=0.001, low=0.0, high=1.0,
               where='noise.')
    ref = noise.get('reference_s')
    if ref is not None:
        if (not isinstance(ref, (list, tuple)) or len(ref) != 2):
            raise ScenarioError(f"{source}: key 'noise.reference_s' must be [start_s, end_s]")
        r0 = _num({'a': ref[0]}, 'a', source, low=0.0, where='noise.reference_s[0].')
        r1 = _num({'a': ref[1]}, 'a', source, low=0.0, high=duration,
                  where='noise.reference_s[1].')
        if r1 <= r0:
            raise ScenarioError(f"{source}: key 'noise.reference_s' end must exceed start")
        ref = (r0, r1)
    choke_noise = noise.get('choke_opening', False)
    if not isinstance(choke_noise, bool):
        raise ScenarioError(f"{source}: key 'noise.choke_opening' must be true or false")
    if 'pump_flow_l_min' not in raw:
        raise ScenarioError(f"{source}: missing key 'pump_flow_l_min'")
    pump = parse_schedule(raw['pump_flow_l_min'], 'pump_flow_l_min', source,
                          scale=m3_s(1.0), high=20000.0)
    bpp = parse_schedule(raw.get('backpressure_pump_flow_l_min', 0.0),
                         'backpressure_pump_flow_l_min', source, scale=m3_s(1.0),
                         high=20000.0)
    choke = raw.get('choke', {'opening_pct': 50.0})
    if not isinstance(choke, Mapping):
        raise ScenarioError(f"{source}: key 'choke' must be a mapping")
    bad = set(choke) - {'opening_pct', 'pressure_setpoint_pa', 'kp_pct_pa', 'ki_pct_pa_s',
                        'initial_opening_pct', 'controlled_pressure', 'control_depth_m',
                        'max_rate_pct_s', 'law', 'kp', 'ki_1_s'}
    if bad:
        raise ScenarioError(f"{source}: key 'choke' has unknown key(s) {sorted(bad)}")
    has_open = 'opening_pct' in choke
    has_sp = 'pressure_setpoint_pa' in choke
    if has_open == has_sp:
        raise ScenarioError(f"{source}: key 'choke' needs exactly one of 'opening_pct', "
                            "'pressure_setpoint_pa'")
    opening = sp = None
    if has_open:
        opening = parse_schedule(choke['opening_pct'], 'choke.opening_pct', source,
                                 high=100.0)
        if np.any(opening.value <= 0.0):
            raise ScenarioError(f"{source}: key 'choke.opening_pct' must stay > 0 "
                                '(a closed choke with a running pump has no steady state)')
    else:
        sp = parse_schedule(choke['pressure_setpoint_pa'], 'choke.pressure_setpoint_pa',
                            source, high=1e8)
    ctrl = {'kp_pct_pa': _num(choke, 'kp_pct_pa', source, default=2e-5, low=0.0,
                              where='choke.'),
            'ki_pct_pa_s': _num(choke, 'ki_pct_pa_s', source, default=2e-6, low=0.0,
                                where='choke.'),
            'initial_opening_pct': _num(choke, 'initial_opening_pct', source, default=50.0,
                                        low=0.0, high=100.0, low_open=True,
                                        where='choke.')}
    if 'controlled_pressure' in choke:
        if has_open or choke['controlled_pressure'] not in ('choke', 'bottom_hole'):
            raise ScenarioError(f"{source}: key 'choke.controlled_pressure' must be 'choke' "
                                "or 'bottom_hole', with 'pressure_setpoint_pa'")
        ctrl['controlled_pressure'] = choke['controlled_pressure']
    if 'control_depth_m' in choke:
        ctrl['control_depth_m'] = _num(choke, 'control_depth_m', source, low=0.0,
                                       high=well.vertical_depth_m, low_open=True,
                                       where='choke.')
    if 'law' in choke:
        if has_open or choke['law'] not in ('opening_pi', 'model_based'):
            raise ScenarioError(f"{source}: key 'choke.law' must be 'opening_pi' or "
                                "'model_based', with 'pressure_setpoint_pa'")
        ctrl['law'] = choke['law']
    ctrl['kp'] = _num(choke, 'kp', source, default=0.4, low=0.0, where='choke.')
    ctrl['ki_1_s'] = _num(choke, 'ki_1_s', source, default=0.05, low=0.0, where='choke.')
    if 'max_rate_pct_s' in choke:
        ctrl['max_rate_pct_s'] = _num(choke, 'max_rate_pct_s', source, low=0.0,
                                      low_open=True, where='choke.')
    numerics = raw.get('numerics', {}) or {}
    if not isinstance(numerics, Mapping) or set(numerics) - {'max_cell_m', 'substeps'}:
        raise ScenarioError(f"{source}: key 'numerics' may hold only 'max_cell_m', "
                            "'substeps'")
    max_cell = _num(numerics, 'max_cell_m', source, default=50.0, low=1.0,
                    where='numerics.')
    substeps = numerics.get('substeps', 1)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= 100:
        raise ScenarioError(f"{source}: key 'numerics.substeps' must be an integer 1-100")
    start_ns = raw.get('start_time_ns', 1_700_000_000_000_000_000)
    if isinstance(start_ns, bool) or not isinstance(start_ns, int) or start_ns < 0:
        raise ScenarioError(f"{source}: key 'start_time_ns' must be a non-negative integer")
    incidents = raw.get('incidents', []) or []
    if not isinstance(incidents, list):
        raise ScenarioError(f"{source}: key 'incidents' must be a list")
    inc = tuple(_parse_incident(r, i, source, well, duration) for i, r in enumerate(incidents))
    return Scenario(well=well, duration_s=duration, sample_rate_hz=rate, seed=seed,
                    relative_noise_std=rel, noise_reference_s=ref,
                    choke_opening_noise=choke_noise, pump_flow=pump,
                    backpressure_pump_flow=bpp, choke_opening=opening,
                    choke_pressure_setpoint=sp, choke_controller=ctrl, incidents=inc,
                    max_cell_m=max_cell, substeps=substeps, start_ns=start_ns,
                    source=source, well_path=well_path, extra=dict(raw))


def _well_raw(well: Well) -> dict:
    """Return the SPEC keys of ``well`` as a well-file mapping."""
    return {'name': well.name, 'vertical_depth_m': well.vertical_depth_m,
            'drillstring': {'inner_diameter_m': well.drillstring_inner_diameter_m,
                            'outer_diameter_m': well.drillstring_outer_diameter_m},
            'hole_diameter_m': well.hole_diameter_m,
            'annulus_sensor_depths_m': list(well.annulus_sensor_depths_m),
            'fluid': {'density_kg_m3': well.density_kg_m3,
                      'bulk_modulus_pa': well.bulk_modulus_pa},
            'choke_downstream_pressure_pa': well.choke_downstream_pressure_pa}


def load_scenario(path) -> Scenario:
    """Load and validate a scenario file; the well path is relative to it.

    Raises
    ------
    ScenarioError
        One line naming the file and key.
    """
    p = Path(path)
    raw = load_yaml(p, error_cls=ScenarioError)
    return scenario_from_dict(raw, source=str(p), base_dir=p.parent)
