"""Ground truth of a simulated run, and its JSON sidecar ``<bag>.truth.json``."""

from dataclasses import asdict, dataclass
import json
import math
from pathlib import Path
from typing import Optional

import numpy as np

from packoff_monitor.errors import ScenarioError

#: Version of the sidecar layout.
TRUTH_FORMAT = 1

#: Unit of each incident type's magnitude series.
MAGNITUDE_UNITS = {
    'pack_off': 'Pa',                 # local pressure drop over the restriction
    'lost_circulation': 'm3/s',       # flow lost to the formation
    'drillstring_washout': 'm3/s',    # leak flow drillstring -> annulus
    'gas_influx': 'kg/s',             # gas mass flow in from the reservoir
    'bit_nozzle_plugging': 'Pa',      # extra bit pressure drop over the unplugged bit
}


@dataclass(frozen=True)
class TruthIncident:
    """One incident as it happened in the simulator.

    Attributes
    ----------
    type : str
        SPEC incident key, e.g. ``pack_off``.
    name : str
    start_s, end_s : float
        s since the first sample; the incident acts on ``[start_s, end_s)``.
    depth_m : float
        m.
    segment : int or None
        1-based annulus segment (docs/interface.md) holding ``depth_m``; None for bit
        nozzle plugging (inside the drillstring).
    peak_pressure_drop_pa : float or None
        Pack-off: largest noise-free local pressure drop, Pa; bit nozzle
        plugging: largest extra bit pressure drop, Pa; otherwise None.
    peak_magnitude : float
        Largest value of the magnitude series, in ``magnitude_unit``.
    magnitude_unit : str
        See :data:`MAGNITUDE_UNITS`.
    parameters : dict
        The scenario's magnitude keys (SI).
    """

    type: str  # noqa: A003 (the SPEC word)
    name: str
    start_s: float
    end_s: float
    depth_m: float
    segment: Optional[int]
    peak_pressure_drop_pa: Optional[float]
    peak_magnitude: float
    magnitude_unit: str
    parameters: dict


@dataclass(frozen=True)
class Truth:
    """Ground truth of one run.

    Attributes
    ----------
    incidents : tuple of TruthIncident
    t_s : ndarray, shape (n,)
        Sample times of the series, s.
    packoff_pressure_drop_pa : ndarray, shape (n,)
        Noise-free pressure drop over all pack-offs, Pa (paper Fig. 8, red).
    magnitude : dict of str -> ndarray, shape (n,)
        Each incident's magnitude series by incident name (units per type).
    """

    incidents: tuple
    t_s: np.ndarray
    packoff_pressure_drop_pa: np.ndarray
    magnitude: dict

    def active(self, t_s: float) -> tuple:
        """Return the incidents acting at time ``t_s`` (s)."""
        return tuple(i for i in self.incidents if i.start_s <= t_s < i.end_s)

    def packoff_segment(self, t_s: float) -> Optional[int]:
        """Return the segment of the pack-off acting at ``t_s`` (s), or None."""
        for inc in self.active(t_s):
            if inc.type == 'pack_off':
                return inc.segment
        return None

    def to_json_dict(self, *, every: int = 1, meta: Optional[dict] = None) -> dict:
        """Return the sidecar's content; the series are decimated by ``every``."""
        sl = slice(None, None, max(int(every), 1))
        return {
            'format': TRUTH_FORMAT,
            **(meta or {}),
            'incidents': [asdict(i) for i in self.incidents],
            'series': {
                't_s': [round(float(v), 3) for v in self.t_s[sl]],
                'packoff_pressure_drop_pa': [round(float(v), 1)
                                             for v in self.packoff_pressure_drop_pa[sl]],
                'magnitude': {k: [float(f'{x:.6g}') for x in v[sl]]
                              for k, v in self.magnitude.items()},
            },
        }


def truth_path(bag_path) -> Path:
    """Return the sidecar path of ``bag_path``: ``<bag>.truth.json`` beside the bag."""
    p = Path(str(bag_path).rstrip('/'))
    return p.with_name(p.name + '.truth.json')


def write_truth(bag_path, truth: Truth, *, every: int = 1, meta: Optional[dict] = None) -> Path:
    """Write the sidecar of ``bag_path``; return its path."""
    path = truth_path(bag_path)
    path.write_text(json.dumps(truth.to_json_dict(every=every, meta=meta), indent=1) + '\n',
                    encoding='utf-8')
    return path


def _opt(v):
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else v


def load_truth(bag_path) -> Truth:
    """Load the ground truth of a simulated bag from ``<bag>.truth.json``.

    Parameters
    ----------
    bag_path : path-like
        The bag (directory or file) or the sidecar itself.

    Raises
    ------
    ScenarioError
        The sidecar is missing or malformed (one line naming the file).
    """
    p = Path(str(bag_path).rstrip('/'))
    path = p if p.name.endswith('.truth.json') else truth_path(p)
    try:
        raw = json.loads(path.read_text(encoding='utf-8'))
    except FileNotFoundError:
        raise ScenarioError(f'{path}: truth sidecar not found') from None
    except (OSError, ValueError) as exc:
        raise ScenarioError(f'{path}: unreadable truth sidecar ({exc})') from None
    try:
        incidents = tuple(TruthIncident(
            type=i['type'], name=i['name'], start_s=float(i['start_s']),
            end_s=float(i['end_s']), depth_m=float(i['depth_m']), segment=_opt(i['segment']),
            peak_pressure_drop_pa=_opt(i['peak_pressure_drop_pa']),
            peak_magnitude=float(i['peak_magnitude']), magnitude_unit=i['magnitude_unit'],
            parameters=dict(i.get('parameters', {}))) for i in raw['incidents'])
        series = raw['series']
        t_s = np.asarray(series['t_s'], dtype=float)
        drop = np.asarray(series['packoff_pressure_drop_pa'], dtype=float)
        mag = {k: np.asarray(v, dtype=float) for k, v in series.get('magnitude', {}).items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise ScenarioError(f'{path}: malformed truth sidecar (key {exc})') from None
    return Truth(incidents=incidents, t_s=t_s, packoff_pressure_drop_pa=drop, magnitude=mag)
