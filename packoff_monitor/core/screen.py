"""Input screening: implausible values, spikes, frozen sensors, sensors out of use.

ROS-free. The observer node screens each sample it forms with
:meth:`InputScreen.run` on the samples that are due (one, live), the offline
review on a whole series: one implementation, whose state carries over, so
that a bag replayed through the nodes and the same bag reviewed offline see
the same clean samples (:meth:`InputScreen.update` is ``run`` with n = 1).

What a sensor cannot do, per channel of the sampled rows:

* **Implausible**: NaN, ±inf, or outside the physical bounds of
  :mod:`packoff_monitor.validate` (a pressure in bar where Pa is expected is
  far below 0.5 bar). Masked (NaN).
* **Spike** (pressures, pump and choke flow): a Hampel test on the
  ``spike_window`` last accepted values: a value further than
  ``spike_sigma`` × 1.4826 × MAD (at least ``spike_floor``) from their median
  is masked. The window holds *raw* plausible values, spikes included, so a
  real step (a pump start) is accepted once it fills half the window
  (``spike_window // 2`` values = 1.5 s of a 10 Hz topic); a ramp widens the
  MAD and passes. A single-sample spike of a few tens of bar left in would
  move θ̂ by several per cent for seconds and raise a false alarm. The test
  runs at each topic's own rate: a sample that repeats the value before it
  exactly (the zero-order hold of a topic slower than the pipeline, e.g. a
  pressure logged at 1 Hz sampled at 10 Hz) is not a new reading; it takes
  the verdict of the reading it repeats and does not enter the window. The
  window so holds the topic's last ``spike_window`` readings whatever its
  rate; without this, a 1 Hz pressure's window held three readings, its MAD
  was 0 and every ordinary step of its noise was held out as a spike.
* **Frozen** (pressures only): the same value ``frozen_s`` in a row. Every
  pressure transmitter has noise well above its resolution, so an exactly
  repeated value is a stuck transmitter or a topic that stopped (the node's
  zero-order hold repeats the last value). Flows and the choke opening may
  be set points and repeat legitimately: they are not tested, nor is the MPD
  controller's set point (a command, constant between moves).

A masked sample makes the observer hold its adaptation for that sample
(:class:`~packoff_monitor.core.observer.AdaptiveObserver`). An **annulus
sensor** masked for ``out_after_s`` in a row is taken *out of use*: the
observer then merges the two segments it bounds (bit ``i - 1`` of the
``sensors_out`` mask for sensor ``i``) and the detector goes on with the
remaining sensors. It is back in use after ``back_after_s`` of good values.
Sensor 1 (at the bit) bounds the bit and segment 1: there is no annulus
segment to merge it with, so while it is out the estimates are invalid and
the monitor says so.
"""

from bisect import bisect_left, insort
from collections import deque
from dataclasses import dataclass
import math

import numpy as np
from packoff_monitor.rig import channels, SCALAR_CHANNELS
from packoff_monitor.validate import limits

#: Reason codes per channel and sample (``InputScreen.run`` returns them as int8).
OK, MISSING, IMPLAUSIBLE, SPIKE, FROZEN = 0, 1, 2, 3, 4
REASONS = ('ok', 'missing', 'implausible', 'spike', 'frozen')

_N_SCALAR = len(SCALAR_CHANNELS)
_PRESSURES = ('pump_pressure_pa', 'choke_pressure_pa', 'drillstring_pressure_pa')
_SPIKE_FLOWS = ('pump_flow_m3_s', 'choke_flow_m3_s')
_BLOCK = 1 << 14          # rows per block of InputScreen.run (bounds its lists' memory)


@dataclass(frozen=True)
class ScreenConfig:
    """Tuning of the input screening.

    Attributes
    ----------
    sample_rate_hz : float
        Rate of the rows screened, Hz.
    spike_window : int
        Hampel window, samples (odd: the median is one of the values).
    spike_sigma : float
        Hampel threshold in robust standard deviations (1.4826 MAD) [-].
    spike_floor_pa : float
        Smallest spike threshold of a pressure, Pa (a quiet transmitter's
        MAD can be tiny).
    spike_floor_m3_s : float
        Smallest spike threshold of a flow, m³/s (5 L/min).
    frozen_s : float
        A pressure repeating exactly for this long is frozen, s.
    out_after_s : float
        An annulus sensor masked this long in a row is taken out of use, s.
    back_after_s : float
        ... and back in use after this long of good values, s.
    """

    sample_rate_hz: float = 10.0
    spike_window: int = 31
    spike_sigma: float = 8.0
    spike_floor_pa: float = 0.5e5
    spike_floor_m3_s: float = 5.0e-3 / 60.0
    frozen_s: float = 10.0
    out_after_s: float = 5.0
    back_after_s: float = 30.0

    def samples(self, seconds: float) -> int:
        """Convert a duration in s to a number of samples, at least 1."""
        return max(1, int(round(seconds * self.sample_rate_hz)))


@dataclass(frozen=True)
class SensorEvent:
    """A change in the state of one input: frozen, out of use, back in use."""

    t_s: float
    channel: int          # column in the rows (channels() order)
    topic: str            # default topic, relative
    kind: str             # 'frozen', 'unfrozen', 'out', 'in'
    text: str             # one line for a person


def merged_groups(n_annulus: int, sensors_out: int) -> list:
    """Annulus segments grouped by the sensors out of use.

    Parameters
    ----------
    n_annulus : int
        N_a.
    sensors_out : int
        Bit ``i - 1`` set when annulus sensor ``i`` is out of use.

    Returns
    -------
    list of list of int
        1-based segment indices, deepest first; sensor ``i`` (i ≥ 2) out
        joins segments ``i - 1`` and ``i``. Sensor 1 joins nothing (it
        bounds the bit).
    """
    groups = [[1]]
    for i in range(2, n_annulus + 1):
        if sensors_out >> (i - 1) & 1:
            groups[-1].append(i)
        else:
            groups.append([i])
    return groups


def sensors_text(sensors_out: int, sep: str = ', ') -> str:
    """Return '3' or '2, 3' for the sensors in ``sensors_out`` (1-based; '' for none)."""
    sensors_out = int(sensors_out)
    return sep.join(str(i + 1) for i in range(sensors_out.bit_length()) if sensors_out >> i & 1)


class InputScreen:
    """Screens sampled rows of ``8 + n_annulus`` channels (see the module docstring)."""

    def __init__(self, n_annulus: int, config: ScreenConfig = ScreenConfig()):
        """Set up the screen for a well with ``n_annulus`` annulus sensors."""
        self.config = config
        self.n_annulus = int(n_annulus)
        self.channels = channels(self.n_annulus)
        n = len(self.channels)
        self.n_channels = n
        lim = [limits(c.key) for c in self.channels]
        self._low = [float(a) for a, _ in lim]
        self._high = [float(b) for _, b in lim]
        pressure = np.array([c.key in _PRESSURES or c.key.startswith('annulus_')
                             for c in self.channels])
        spike = pressure | np.array([c.key in _SPIKE_FLOWS for c in self.channels])
        # Column lists, not index arrays: the recursions below run over Python lists.
        self._frozen_cols = np.flatnonzero(pressure).tolist()
        self._spike_cols = np.flatnonzero(spike).tolist()
        floor = np.where(pressure, config.spike_floor_pa, config.spike_floor_m3_s)
        self._spike_floor = floor[self._spike_cols].tolist()   # per spike-tested channel
        if config.spike_window < 3 or config.spike_window % 2 == 0:
            raise ValueError('spike_window must be odd and at least 3')
        self._mad_k = config.spike_sigma * 1.4826          # threshold per MAD [-]
        self._n_frozen = config.samples(config.frozen_s)
        self._n_out = config.samples(config.out_after_s)
        self._n_back = config.samples(config.back_after_s)
        self.reset()

    def reset(self) -> None:
        """Forget every channel's history."""
        n = self.n_channels
        k = len(self._spike_cols)
        # Each spike-tested channel's last w readings, in arrival order and sorted.
        self._arrived = [deque() for _ in range(k)]
        self._sorted = [[] for _ in range(k)]
        self._spike_last = [math.nan] * k           # the last reading spike-tested
        self._spike_was = [False] * k               # ... and whether it was a spike
        self._last = [math.nan] * n                 # last plausible value
        self._repeat = [0] * n                      # exact repeats ending there
        self._bad_run = [0] * self.n_annulus
        self._good_run = [0] * self.n_annulus
        self.sensors_out = 0
        self.reasons = [OK] * n
        self.frozen = np.zeros(n, dtype=bool)

    # ----------------------------------------------------------------- streaming
    def update(self, t_s: float, row) -> tuple:
        """Screen one row: :meth:`run` with n = 1 (the observer node's path).

        Returns
        -------
        clean : ndarray, shape (n_channels,)
            ``row`` with masked values set to NaN.
        sensors_out : int
            Annulus sensors out of use (bit i - 1 for sensor i).
        events : list of SensorEvent
            State changes at this sample.
        """
        clean, out, _, events = self.run((t_s,), (row,))
        return clean[0], int(out[0]), events

    # ----------------------------------------------------------------- screening
    def run(self, t_s, matrix) -> tuple:
        """Screen rows ``matrix`` at times ``t_s``, continuing the state from the last call.

        One implementation for a single row (the node) and a whole series
        (the review): each test goes sample after sample over each channel's
        values, as Python floats, continuing the state carried in (the last
        value and its run of repeats, the spike window, the run of masked
        values); the same code runs for any number of rows. Array operations
        are kept to the conversions in and out, a fixed few per call whatever
        n: on one row, numpy's cost per call (a few µs each) and not the
        tests dominated, and a test written over the block's rows as arrays
        (cumulative sums and maxima, gathered windows) took some hundred of
        them. Long series go through in blocks of ``_BLOCK`` rows (bounds the
        lists' memory).

        Returns
        -------
        clean : ndarray, shape (n, n_channels)
        sensors_out : ndarray of int64, shape (n,)
        reasons : ndarray of int8, shape (n, n_channels)
        events : list of SensorEvent, in time order
        """
        t_s = np.asarray(t_s, dtype=float)
        m = np.array(matrix, dtype=float)
        if m.ndim != 2 or m.shape[1] != self.n_channels or len(t_s) != len(m):
            raise ValueError(f'rows must have shape (n, {self.n_channels}) with n times')
        n = len(m)
        reasons = np.empty(m.shape, dtype=np.int8)
        out = np.empty(n, dtype=np.int64)
        events = []
        for a in range(0, n, _BLOCK):
            z = min(n, a + _BLOCK)
            codes = self._block(t_s[a:z].tolist(), m[a:z].T.tolist(), out[a:z], events)
            reasons[a:z] = np.array(codes, dtype=np.int8).T
        m[reasons != OK] = np.nan
        if len(events) > 1:
            events.sort(key=lambda e: (e.t_s, e.channel))
        if n:
            self.reasons = reasons[-1].tolist()
        return m, out, reasons, events

    def _block(self, t_s, v, out, events) -> list:
        """Screen one block (``v``: values per channel); fill ``out``, return the reasons.

        Each test masks a value by setting its reason; the next test sees what
        the one before kept (OK, 0).
        """
        # Value alone: NaN missing, outside the bounds implausible (NaN compares False).
        codes = [[OK if low <= x <= high else MISSING if x != x else IMPLAUSIBLE for x in vj]
                 for vj, low, high in zip(v, self._low, self._high)]
        self._frozen_test(t_s, v, codes, events)
        self._spike_test(v, codes)
        self._out_of_use(t_s, codes, out, events)
        return codes

    def _frozen_test(self, t_s, v, codes, events) -> None:
        """Pressures repeating exactly ``frozen_s``: FROZEN (runs count plausible values only)."""
        n_frozen = self._n_frozen
        for j in self._frozen_cols:
            vj, cj = v[j], codes[j]
            last, rep, state = self._last[j], self._repeat[j], bool(self.frozen[j])
            for i, x in enumerate(vj):
                if cj[i]:                       # not plausible
                    continue
                # A repeat of the previous plausible value (the one carried before the block).
                rep = rep + 1 if x == last else 0
                last = x
                frozen = rep + 1 >= n_frozen
                if frozen:
                    cj[i] = FROZEN
                if frozen != state:
                    state = frozen
                    events.append(self._frozen_event(t_s[i], j, frozen, x))
            self._last[j], self._repeat[j], self.frozen[j] = last, rep, state

    def _spike_test(self, v, codes) -> None:
        """Hampel test of each new reading against its channel's ``spike_window`` last ones.

        A sample repeating the accepted value before it is the same reading,
        held (a topic slower than the pipeline): it takes that reading's
        verdict and does not enter the window. Each channel's window is kept
        in arrival order and sorted (a reading in, the oldest out, by
        bisection), so that the median is an element and the MAD a selection
        between the deviations below and above it (:func:`_mad`): the values
        a partition of the window gives, without an array per reading.
        """
        w = self.config.spike_window
        half = w // 2
        mad_k = self._mad_k
        for c, j in enumerate(self._spike_cols):
            vj, cj = v[j], codes[j]
            last, was = self._spike_last[c], self._spike_was[c]
            arrived, window = self._arrived[c], self._sorted[c]
            floor = self._spike_floor[c]
            for i, x in enumerate(vj):
                if cj[i]:                       # not plausible, or frozen
                    continue
                if x != last:                   # a new reading
                    last = x
                    if len(arrived) == w:       # a full window before it
                        # |x - med| > max(k MAD, floor), the MAD only when the floor is
                        # passed (most readings are within it: no selection for them).
                        d = abs(x - window[half])
                        was = d > floor and d > mad_k * _mad(window, half)
                        del window[bisect_left(window, arrived.popleft())]
                    else:
                        was = False
                    insort(window, x)
                    arrived.append(x)
                if was:                         # the verdict of the reading it holds
                    cj[i] = SPIKE
            self._spike_last[c], self._spike_was[c] = last, was

    def _out_of_use(self, t_s, codes, out, events) -> None:
        """Set annulus sensors out of use (``out_after_s`` masked) and back (``back_after_s``)."""
        n_out, n_back = self._n_out, self._n_back
        trans = []
        for i in range(self.n_annulus):
            bad_run, good_run = self._bad_run[i], self._good_run[i]
            is_out = bool(self.sensors_out >> i & 1)
            for k, code in enumerate(codes[_N_SCALAR + i]):
                if code == OK:
                    good_run += 1
                    bad_run = 0
                    if is_out and good_run == n_back:
                        trans.append((k, i))
                        is_out = False
                else:
                    bad_run += 1
                    good_run = 0
                    if not is_out and bad_run == n_out:
                        trans.append((k, i))
                        is_out = True
            self._bad_run[i], self._good_run[i] = bad_run, good_run
        state = self.sensors_out
        prev_k = 0
        for k, i in sorted(trans):
            out[prev_k:k] = state
            state ^= 1 << i
            kind = 'out' if state >> i & 1 else 'in'
            events.append(self._out_event(t_s[k], i, kind, codes[_N_SCALAR + i][k]))
            prev_k = k
        out[prev_k:] = state
        self.sensors_out = state

    def _frozen_event(self, t_s, j, frozen, v) -> SensorEvent:
        topic = self.channels[j].topic
        if frozen:
            text = (f'{topic} frozen at {v:.6g} {self.channels[j].unit} for '
                    f'{self.config.frozen_s:g} s')
            return SensorEvent(float(t_s), j, topic, 'frozen', text)
        return SensorEvent(float(t_s), j, topic, 'unfrozen', f'{topic} moving again')

    def _out_event(self, t_s, i, kind, reason) -> SensorEvent:
        """Return the event of annulus sensor ``i + 1`` going out of use or coming back."""
        j = _N_SCALAR + i
        topic = self.channels[j].topic
        if kind == 'out':
            return SensorEvent(float(t_s), j, topic, 'out',
                               _out_text(self.n_annulus, i + 1, topic, REASONS[int(reason)]))
        return SensorEvent(float(t_s), j, topic, 'in',
                           f'annulus sensor {i + 1} ({topic}) back in use')


def _mad(window: list, half: int) -> float:
    """Return the median absolute deviation of sorted ``window`` (2 half + 1 values).

    The deviations below the median, ``lo[t] = med - window[half - 1 - t]``,
    and above it, ``hi[t] = window[half + 1 + t] - med``, each rise; the
    median's own 0 is the smallest of all, so the MAD is the ``half``-th
    smallest of ``lo`` and ``hi`` together, found by bisection on how many of
    them come from below. The values are those of ``|window - med|``
    (a - b is -(b - a) exactly in IEEE arithmetic).
    """
    med = window[half]
    top = 2 * half
    a, b = 0, half
    while a < b:
        i = (a + b) // 2
        if med - window[half - 1 - i] < window[top - i] - med:     # lo[i] < hi[half - 1 - i]
            a = i + 1
        else:
            b = i
    if a == 0:                          # all from above: hi[half - 1]
        return window[top] - med
    if a == half:                       # all from below: lo[half - 1]
        return med - window[0]
    return max(med - window[half - a], window[top - a] - med)


def _out_text(n_annulus: int, sensor: int, topic: str, reason: str) -> str:
    """One line: annulus sensor out of use, and what the monitor does about it."""
    if sensor == 1:
        return (f'annulus sensor 1 ({topic}) out of use ({reason}): the bit and annulus '
                'segment 1 cannot be told apart; diagnosis suspended until it is back')
    return (f'annulus sensor {sensor} ({topic}) out of use ({reason}): annulus segments '
            f'{sensor - 1} and {sensor} are monitored as one')
