"""The well file (docs/interface.md): geometry, sensors and fluid, in SI units.

A vertical well is assumed (measured depth = vertical depth). Annulus
sensor 1 is the deepest; segment ``i`` (1-based) lies between annulus sensor
``i`` and sensor ``i + 1``, and the last segment between the shallowest
annulus sensor and the choke pressure sensor at the surface (depth 0 m).

Every number is checked against the range a real well can have in SI units
(:data:`SI_RANGES`), so that a file written in field units (feet, inches,
ppg, psi) is refused with a one-line error that names the key and the unit
it looks like, instead of giving a wrong diagnosis. Depths in feet of a
well shallower than 3810 m (12 500 ft) are still plausible metres: those are
caught against the data (:func:`packoff_monitor.validate.check_against_well`).
"""

from dataclasses import dataclass, field
import hashlib
import json
import math
from pathlib import Path
from typing import Any, Mapping

from packoff_monitor.errors import WellFileError
import yaml

GRAVITY_M_S2 = 9.81

#: Plausible (lowest, highest) value of each number of the well file, SI units: what a
#: drilling well can have, not design limits. A value outside is a unit or typing error.
SI_RANGES = {
    # the deepest well drilled (Kola SG-3) is 12 262 m; a vertical well here (MD = TVD)
    'vertical_depth_m': (10.0, 12500.0),
    # drill pipe and collars: 1 in bore .. 20 in; hole: 2 in slim hole .. 60 in conductor
    'drillstring.inner_diameter_m': (0.01, 0.5),
    'drillstring.outer_diameter_m': (0.02, 0.6),
    'hole_diameter_m': (0.05, 1.5),
    # foam/aerated fluids .. the heaviest weighted muds (2.5 SG)
    'fluid.density_kg_m3': (300.0, 3000.0),
    # a gas-cut fluid (0.1 GPa) upwards; the upper bound admits a test's incompressible
    # idealisation (1e13 Pa), no liquid exceeds ~4 GPa
    'fluid.bulk_modulus_pa': (1.0e8, 1.0e14),
    # absolute pressure downstream of the choke: an atmospheric mud-gas separator (1 bar)
    # up to a pressurised one (50 bar)
    'choke_downstream_pressure_pa': (0.5e5, 5.0e6),
}
#: Smallest radial clearance between hole and drillstring, m (slim-hole coring runs
#: about 3.5 mm): less is a pipe that cannot turn or a diameter in the wrong unit.
MIN_RADIAL_CLEARANCE_M = 0.002

#: Units a number of the well file is often written in by mistake: (name, factor to SI).
_UNIT_GUESSES = {
    'm': (('ft', 0.3048),),
    'diameter': (('inches', 0.0254), ('mm', 1.0e-3), ('cm', 1.0e-2)),
    'density': (('SG or g/cm3', 1000.0), ('ppg', 119.826), ('lb/ft3', 16.0185)),
    'modulus': (('GPa', 1.0e9), ('MPa', 1.0e6), ('psi', 6894.76), ('bar', 1.0e5)),
    'pressure': (('bar', 1.0e5), ('psi', 6894.76), ('kPa', 1.0e3), ('MPa', 1.0e6)),
}
_KIND = {'vertical_depth_m': 'm', 'drillstring.inner_diameter_m': 'diameter',
         'drillstring.outer_diameter_m': 'diameter', 'hole_diameter_m': 'diameter',
         'fluid.density_kg_m3': 'density', 'fluid.bulk_modulus_pa': 'modulus',
         'choke_downstream_pressure_pa': 'pressure'}
#: Where a guessed unit must land, where narrower than :data:`SI_RANGES` (real liquids).
_GUESS_RANGES = {'fluid.bulk_modulus_pa': (1.0e8, 1.0e10)}
_SI_UNIT = {'m': 'm', 'diameter': 'm', 'density': 'kg/m3', 'modulus': 'Pa',
            'pressure': 'Pa'}


@dataclass(frozen=True)
class Segment:
    """One annulus segment between two pressure sensors.

    ``index`` is 1-based as in docs/interface.md; depths in m, top shallower than bottom.
    """

    index: int
    top_m: float
    bottom_m: float


@dataclass(frozen=True)
class Well:
    """A validated well file.

    Attributes
    ----------
    name : str
    vertical_depth_m : float
        h_TVD, m.
    drillstring_inner_diameter_m, drillstring_outer_diameter_m : float
        m.
    hole_diameter_m : float
        m.
    annulus_sensor_depths_m : tuple of float
        Depths of annulus sensors 1..N_a, deepest first, m.
    density_kg_m3 : float
        Drilling fluid density, kg/m³.
    bulk_modulus_pa : float
        Fluid bulk modulus, Pa.
    choke_downstream_pressure_pa : float
        p_c,0, Pa.
    extra : dict
        Any further keys of the file, untouched (simulator details etc.).
    source : str
        The file it was read from, for error messages.
    """

    name: str
    vertical_depth_m: float
    drillstring_inner_diameter_m: float
    drillstring_outer_diameter_m: float
    hole_diameter_m: float
    annulus_sensor_depths_m: tuple
    density_kg_m3: float
    bulk_modulus_pa: float
    choke_downstream_pressure_pa: float
    extra: Mapping[str, Any] = field(default_factory=dict)
    source: str = '<memory>'

    @property
    def n_annulus(self) -> int:
        """N_a, the number of annulus pressure sensors (= segments)."""
        return len(self.annulus_sensor_depths_m)

    @property
    def drillstring_area_m2(self) -> float:
        """Inner flow area of the drillstring, m²."""
        return math.pi / 4.0 * self.drillstring_inner_diameter_m ** 2

    @property
    def annulus_area_m2(self) -> float:
        """Flow area of the annulus between hole and drillstring, m²."""
        return math.pi / 4.0 * (self.hole_diameter_m ** 2
                                - self.drillstring_outer_diameter_m ** 2)

    @property
    def drillstring_volume_m3(self) -> float:
        """V_d, m³."""
        return self.drillstring_area_m2 * self.vertical_depth_m

    @property
    def annulus_volume_m3(self) -> float:
        """V_a, m³."""
        return self.annulus_area_m2 * self.vertical_depth_m

    @property
    def integrated_density_kg_m4(self) -> float:
        """M of eq. (1c): integrated density per cross section, kg/m⁴."""
        h = self.vertical_depth_m
        return self.density_kg_m3 * (h / self.drillstring_area_m2
                                     + h / self.annulus_area_m2)

    @property
    def segments(self) -> tuple:
        """Return the N_a annulus segments, segment 1 (deepest) first."""
        depths = list(self.annulus_sensor_depths_m) + [0.0]
        return tuple(Segment(index=i + 1, top_m=depths[i + 1], bottom_m=depths[i])
                     for i in range(self.n_annulus))

    def geometry(self) -> dict:
        """Return the geometry a calibration depends on, as plain numbers (m).

        Depths rounded to 1 cm and diameters to 0.01 mm, so that the same well
        written twice gives the same record.
        """
        return {
            'vertical_depth_m': round(self.vertical_depth_m, 2),
            'drillstring_inner_diameter_m': round(self.drillstring_inner_diameter_m, 5),
            'drillstring_outer_diameter_m': round(self.drillstring_outer_diameter_m, 5),
            'hole_diameter_m': round(self.hole_diameter_m, 5),
            'annulus_sensor_depths_m': [round(d, 2) for d in self.annulus_sensor_depths_m],
        }

    def geometry_fingerprint(self) -> str:
        """Return a short hash of :meth:`geometry`: ``'sha256:'`` and 16 hex digits."""
        text = json.dumps(self.geometry(), sort_keys=True)
        return 'sha256:' + hashlib.sha256(text.encode('utf-8')).hexdigest()[:16]

    def segment_of_depth(self, depth_m: float) -> int:
        """Return the 1-based segment that contains ``depth_m``.

        A depth exactly on a sensor belongs to the segment above it; depths
        below the deepest sensor belong to segment 1.
        """
        for seg in reversed(self.segments):
            if depth_m <= seg.bottom_m:
                return seg.index
        return 1


def yaml_float(value: Any) -> Any:
    """Return ``value`` as float if it is a number written as YAML 1.1 leaves it.

    PyYAML follows YAML 1.1, which reads ``2.2e9`` (no sign in the exponent)
    as a string; docs/interface.md writes numbers that way, so such strings are
    converted. Anything else is returned unchanged.
    """
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _number(raw: Mapping, key: str, source: str, *, positive: bool = True) -> float:
    """Fetch ``raw[key]`` as a finite float, raising WellFileError otherwise."""
    name = key
    node: Any = raw
    for part in key.split('.'):
        if not isinstance(node, Mapping) or part not in node:
            raise WellFileError(f'{source}: missing key {name!r}')
        node = node[part]
    node = yaml_float(node)
    if isinstance(node, bool) or not isinstance(node, (int, float)):
        raise WellFileError(f'{source}: key {name!r} must be a number, got {node!r}')
    value = float(node)
    if not math.isfinite(value):
        raise WellFileError(f'{source}: key {name!r} must be finite, got {value}')
    if positive and value <= 0.0:
        raise WellFileError(f'{source}: key {name!r} must be > 0, got {value}')
    return value


def unit_guess(key: str, value: float) -> str:
    """Return ``' (in UNIT? V UNIT = X SI)'`` if ``value`` is plausible in another unit, else ''.

    ``key`` is a key of :data:`SI_RANGES`; the first unit of the key's kind that
    turns ``value`` into a value within the range is named.
    """
    kind = _KIND[key]
    low, high = _GUESS_RANGES.get(key, SI_RANGES[key])
    for unit, factor in _UNIT_GUESSES[kind]:
        if low <= value * factor <= high:
            return f' (in {unit}? {value:g} {unit} = {value * factor:.4g} {_SI_UNIT[kind]})'
    return ''


def _in_range(key: str, value: float, source: str) -> float:
    """Return ``value`` if it lies in :data:`SI_RANGES` ``[key]``; raise WellFileError if not."""
    low, high = SI_RANGES[key]
    if not low <= value <= high:
        unit = _SI_UNIT[_KIND[key]]
        raise WellFileError(f'{source}: key {key!r} ({value:g}) is outside the plausible '
                            f'{low:g}-{high:g} {unit}{unit_guess(key, value)}; the well '
                            'file is in SI units')
    return value


def well_from_dict(raw: Mapping, source: str = '<memory>') -> Well:
    """Validate a parsed well file and return a :class:`Well`.

    Raises
    ------
    WellFileError
        One line naming ``source`` and the offending key.
    """
    if not isinstance(raw, Mapping):
        raise WellFileError(f'{source}: a well file must be a YAML mapping')
    name = raw.get('name')
    if not isinstance(name, str) or not name.strip():
        raise WellFileError(f"{source}: missing key 'name' (a non-empty string)")
    depth = _in_range('vertical_depth_m', _number(raw, 'vertical_depth_m', source), source)
    d_in, d_out, d_hole = (_in_range(k, _number(raw, k, source), source)
                           for k in ('drillstring.inner_diameter_m',
                                     'drillstring.outer_diameter_m', 'hole_diameter_m'))
    if d_out <= d_in:
        raise WellFileError(f"{source}: key 'drillstring.outer_diameter_m' ({d_out}) must "
                            f'exceed drillstring.inner_diameter_m ({d_in})')
    if d_hole <= d_out:
        raise WellFileError(f"{source}: key 'hole_diameter_m' ({d_hole} m) is not larger than "
                            f'drillstring.outer_diameter_m ({d_out} m): the hole must be '
                            'wider than the pipe in it')
    if (d_hole - d_out) / 2.0 < MIN_RADIAL_CLEARANCE_M:
        raise WellFileError(f"{source}: key 'hole_diameter_m' ({d_hole} m) leaves "
                            f'{1000 * (d_hole - d_out) / 2:.1f} mm radial clearance around '
                            f'drillstring.outer_diameter_m ({d_out} m), less than '
                            f'{1000 * MIN_RADIAL_CLEARANCE_M:g} mm')
    sensors = raw.get('annulus_sensor_depths_m')
    if not isinstance(sensors, (list, tuple)) or not sensors:
        raise WellFileError(f"{source}: missing key 'annulus_sensor_depths_m' "
                            '(a list of depths, deepest first)')
    depths = []
    for i, s in enumerate(sensors):
        s = yaml_float(s)
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not math.isfinite(s):
            raise WellFileError(f"{source}: key 'annulus_sensor_depths_m[{i}]' must be a "
                                f'number, got {s!r}')
        if not 0.0 < s <= depth:
            hint = ' (in ft?)' if 0.0 < s * 0.3048 <= depth * 1.001 else ''
            raise WellFileError(f"{source}: key 'annulus_sensor_depths_m[{i}]' ({s} m) must "
                                f'lie in (0, vertical_depth_m = {depth}]{hint}: a sensor '
                                'within the well')
        depths.append(float(s))
    if any(b >= a for a, b in zip(depths, depths[1:])):
        raise WellFileError(f"{source}: key 'annulus_sensor_depths_m' must be strictly "
                            f'decreasing (sensor 1 deepest), got {depths}')
    rho = _in_range('fluid.density_kg_m3', _number(raw, 'fluid.density_kg_m3', source),
                    source)
    beta = _in_range('fluid.bulk_modulus_pa', _number(raw, 'fluid.bulk_modulus_pa', source),
                     source)
    p_c0 = _in_range('choke_downstream_pressure_pa',
                     _number(raw, 'choke_downstream_pressure_pa', source, positive=False),
                     source)
    known = {'name', 'vertical_depth_m', 'drillstring', 'hole_diameter_m',
             'annulus_sensor_depths_m', 'fluid', 'choke_downstream_pressure_pa'}
    extra = {k: v for k, v in raw.items() if k not in known}
    return Well(name=name, vertical_depth_m=depth, drillstring_inner_diameter_m=d_in,
                drillstring_outer_diameter_m=d_out, hole_diameter_m=d_hole,
                annulus_sensor_depths_m=tuple(depths), density_kg_m3=rho,
                bulk_modulus_pa=beta, choke_downstream_pressure_pa=p_c0, extra=extra,
                source=source)


def load_yaml(path, error_cls=WellFileError) -> Any:
    """Read a YAML file, turning every failure into a one-line ``error_cls``."""
    p = Path(path)
    try:
        text = p.read_text(encoding='utf-8')
    except FileNotFoundError:
        raise error_cls(f'{p}: file not found') from None
    except OSError as exc:
        raise error_cls(f'{p}: cannot read ({exc.strerror})') from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        raise error_cls(f'{p}: not valid YAML{where}') from None


def load_well(path) -> Well:
    """Load and validate a well file (docs/interface.md)."""
    return well_from_dict(load_yaml(path), source=str(path))
