"""The well file (docs/interface.md): geometry, sensors and fluid, in SI units.

A vertical well is assumed (measured depth = vertical depth). Annulus
sensor 1 is the deepest; segment ``i`` (1-based) lies between annulus sensor
``i`` and sensor ``i + 1``, and the last segment between the shallowest
annulus sensor and the choke pressure sensor at the surface (depth 0 m).
"""

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any, Mapping

from packoff_monitor.errors import WellFileError
import yaml

GRAVITY_M_S2 = 9.81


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
    depth = _number(raw, 'vertical_depth_m', source)
    d_in = _number(raw, 'drillstring.inner_diameter_m', source)
    d_out = _number(raw, 'drillstring.outer_diameter_m', source)
    d_hole = _number(raw, 'hole_diameter_m', source)
    if d_out <= d_in:
        raise WellFileError(f"{source}: key 'drillstring.outer_diameter_m' ({d_out}) must "
                            f'exceed drillstring.inner_diameter_m ({d_in})')
    if d_hole <= d_out:
        raise WellFileError(f"{source}: key 'hole_diameter_m' ({d_hole}) must exceed "
                            f'drillstring.outer_diameter_m ({d_out})')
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
            raise WellFileError(f"{source}: key 'annulus_sensor_depths_m[{i}]' ({s} m) must "
                                f'lie in (0, vertical_depth_m = {depth}]')
        depths.append(float(s))
    if any(b >= a for a, b in zip(depths, depths[1:])):
        raise WellFileError(f"{source}: key 'annulus_sensor_depths_m' must be strictly "
                            f'decreasing (sensor 1 deepest), got {depths}')
    rho = _number(raw, 'fluid.density_kg_m3', source)
    beta = _number(raw, 'fluid.bulk_modulus_pa', source)
    if not 300.0 <= rho <= 3000.0:
        raise WellFileError(f"{source}: key 'fluid.density_kg_m3' ({rho}) is outside "
                            '300-3000 kg/m3')
    p_c0 = _number(raw, 'choke_downstream_pressure_pa', source, positive=False)
    if p_c0 < 0.0:
        raise WellFileError(f"{source}: key 'choke_downstream_pressure_pa' must be >= 0")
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
