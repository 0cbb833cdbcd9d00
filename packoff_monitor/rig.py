"""The rig's measurement channels: names, default topics, types and records.

This module is ROS-free. It is the single place that says which topic
carries which quantity (docs/interface.md, "Input topics"); the bag layer and the
rclpy layer both use it.

Two records carry measurements into the core:

* :class:`RigSample` — one sample at one time (streaming, ``update``);
* :class:`RigSeries` — many samples as arrays (batch, bags).
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

FLUID_PRESSURE = 'sensor_msgs/msg/FluidPressure'
FLOAT64 = 'std_msgs/msg/Float64'


class Channel(NamedTuple):
    """One scalar input channel."""

    key: str          # attribute name in RigSample / RigSeries
    topic: str        # default topic, relative (docs/interface.md)
    msgtype: str      # ROS 2 message type name
    unit: str         # SI unit of the value


#: Channels common to every well, in the fixed order used by arrays.
SCALAR_CHANNELS = (
    Channel('pump_pressure_pa', 'rig/pump_pressure', FLUID_PRESSURE, 'Pa'),
    Channel('choke_pressure_pa', 'rig/choke_pressure', FLUID_PRESSURE, 'Pa'),
    Channel('drillstring_pressure_pa', 'rig/downhole/drillstring_pressure',
            FLUID_PRESSURE, 'Pa'),
    Channel('pump_flow_m3_s', 'rig/pump_flow', FLOAT64, 'm3/s'),
    Channel('backpressure_pump_flow_m3_s', 'rig/backpressure_pump_flow', FLOAT64, 'm3/s'),
    Channel('choke_flow_m3_s', 'rig/choke_flow', FLOAT64, 'm3/s'),
    Channel('choke_opening_pct', 'rig/choke_opening', FLOAT64, '%'),
    Channel('mpd_setpoint_pa', 'rig/mpd/pressure_setpoint', FLUID_PRESSURE, 'Pa'),
)

#: Channels a rig may not have (docs/interface.md, "Channels a rig may not have"): the
#: back-pressure pump flow (no back-pressure pump), the choke flow (no meter) and the
#: set point of an MPD system's automatic choke control (no MPD system; NaN while the
#: controller is not in automatic control).
OPTIONAL_KEYS = ('backpressure_pump_flow_m3_s', 'choke_flow_m3_s', 'mpd_setpoint_pa')


def annulus_channel(i: int) -> Channel:
    """Channel of annulus pressure sensor ``i`` (1-based, 1 = deepest)."""
    return Channel(f'annulus_pressure_{i}_pa', f'rig/downhole/annulus_pressure_{i}',
                   FLUID_PRESSURE, 'Pa')


def channels(n_annulus: int) -> tuple:
    """All input channels for a well with ``n_annulus`` annulus sensors.

    Order: the eight scalar channels, then annulus sensors 1..N_a. This is
    the column order of :attr:`RigSeries.matrix`.
    """
    return SCALAR_CHANNELS + tuple(annulus_channel(i + 1) for i in range(n_annulus))


@dataclass(frozen=True)
class RigSample:
    """One zero-order-hold sample of every channel at time ``t_s``.

    Pressures in Pa, flows in m³/s, choke opening in % (0-100).
    ``mpd_setpoint_pa`` is the MPD choke controller's set point (Pa; NaN
    without one, or while it is not in automatic control).
    ``annulus_pressure_pa`` has shape (N_a,), sensor 1 (deepest) first.
    """

    t_s: float
    pump_pressure_pa: float
    choke_pressure_pa: float
    drillstring_pressure_pa: float
    pump_flow_m3_s: float
    backpressure_pump_flow_m3_s: float
    choke_flow_m3_s: float
    choke_opening_pct: float
    mpd_setpoint_pa: float
    annulus_pressure_pa: np.ndarray

    def as_vector(self) -> np.ndarray:
        """Values in :func:`channels` order, shape (8 + N_a,)."""
        return np.concatenate([[getattr(self, c.key) for c in SCALAR_CHANNELS],
                               np.asarray(self.annulus_pressure_pa, dtype=float)])

    @classmethod
    def from_vector(cls, t_s: float, values) -> 'RigSample':
        """Inverse of :meth:`as_vector`."""
        v = np.asarray(values, dtype=float)
        kw = {c.key: float(v[j]) for j, c in enumerate(SCALAR_CHANNELS)}
        return cls(t_s=float(t_s), annulus_pressure_pa=v[len(SCALAR_CHANNELS):].copy(), **kw)


@dataclass(frozen=True)
class RigSeries:
    """Samples on a regular grid, as arrays.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        Sample times, s since the bag's first message.
    matrix : ndarray, shape (n, 8 + N_a)
        Values in :func:`channels` order, SI units.
    start_ns : int
        Absolute time (ns since the epoch) of ``t_s = 0``.
    """

    t_s: np.ndarray
    matrix: np.ndarray
    start_ns: int = 0

    @property
    def n_annulus(self) -> int:
        """N_a."""
        return self.matrix.shape[1] - len(SCALAR_CHANNELS)

    def __len__(self) -> int:
        """Return the number of samples."""
        return len(self.t_s)

    def column(self, key: str) -> np.ndarray:
        """Return the column of channel ``key`` (a :class:`Channel` key), a view."""
        for j, c in enumerate(channels(self.n_annulus)):
            if c.key == key:
                return self.matrix[:, j]
        raise KeyError(key)

    @property
    def annulus_pressure_pa(self) -> np.ndarray:
        """Annulus pressures, shape (n, N_a), sensor 1 first."""
        return self.matrix[:, len(SCALAR_CHANNELS):]

    def sample(self, k: int) -> RigSample:
        """Return sample ``k`` as a :class:`RigSample`."""
        return RigSample.from_vector(self.t_s[k], self.matrix[k])

    def __iter__(self):
        """Iterate over samples as :class:`RigSample`."""
        for k in range(len(self)):
            yield self.sample(k)

    def between(self, start: int, stop: int) -> 'RigSeries':
        """Return samples ``start:stop`` (copies)."""
        return RigSeries(self.t_s[start:stop].copy(), self.matrix[start:stop].copy(),
                         self.start_ns)
