"""Input screening: implausible values, spikes, frozen sensors, sensors out of use.

ROS-free. The observer node screens each sample it forms with
:meth:`InputScreen.update`; the offline review screens a whole series with
:meth:`InputScreen.run`, its batch twin (same masks, same events), so that a
bag replayed through the nodes and the same bag reviewed offline see the same
clean samples.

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
  be set points and repeat legitimately: they are not tested.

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
    """Screens sampled rows of ``7 + n_annulus`` channels (see the module docstring)."""

    def __init__(self, n_annulus: int, config: ScreenConfig = ScreenConfig()):
        """Set up the screen for a well with ``n_annulus`` annulus sensors."""
        self.config = config
        self.n_annulus = int(n_annulus)
        self.channels = channels(self.n_annulus)
        n = len(self.channels)
        self.n_channels = n
        lim = [limits(c.key) for c in self.channels]
        self._low = np.array([a for a, _ in lim])
        self._high = np.array([b for _, b in lim])
        pressure = np.array([c.key in _PRESSURES or c.key.startswith('annulus_')
                             for c in self.channels])
        self._frozen_cols = np.flatnonzero(pressure)
        spike = pressure | np.array([c.key in _SPIKE_FLOWS for c in self.channels])
        self._spike_cols = np.flatnonzero(spike)
        self._spike_set = frozenset(self._spike_cols.tolist())
        self._frozen_set = frozenset(self._frozen_cols.tolist())
        self._floor = np.where(pressure, config.spike_floor_pa, config.spike_floor_m3_s)
        if config.spike_window < 3 or config.spike_window % 2 == 0:
            raise ValueError('spike_window must be odd and at least 3')
        self._n_frozen = config.samples(config.frozen_s)
        self._n_out = config.samples(config.out_after_s)
        self._n_back = config.samples(config.back_after_s)
        self.reset()

    def reset(self) -> None:
        """Forget every channel's history."""
        n = self.n_channels
        w = self.config.spike_window
        self._hist = [deque(maxlen=w) for _ in range(n)]
        self._last = [math.nan] * n
        self._spike_last = [math.nan] * n      # the last reading spike-tested
        self._spike_reason = [OK] * n          # ... and its verdict
        self._repeat = [0] * n
        self._bad_run = [0] * n
        self._good_run = [0] * n
        self.sensors_out = 0
        self.reasons = [OK] * n
        self.frozen = [False] * n

    # ----------------------------------------------------------------- streaming
    def update(self, t_s: float, row) -> tuple:
        """Screen one row.

        Returns
        -------
        clean : ndarray, shape (n_channels,)
            ``row`` with masked values set to NaN.
        sensors_out : int
            Annulus sensors out of use (bit i - 1 for sensor i).
        events : list of SensorEvent
            State changes at this sample.
        """
        x = np.array(row, dtype=float)
        events = []
        reasons = self.reasons
        cfg = self.config
        thr_k = cfg.spike_sigma * 1.4826
        half = cfg.spike_window // 2
        spike_cols = self._spike_set
        frozen_cols = self._frozen_set
        for j in range(self.n_channels):
            v = float(x[j])
            if v != v:
                reason = MISSING
            elif not (self._low[j] <= v <= self._high[j]):
                reason = IMPLAUSIBLE
            else:
                reason = OK
                if j in frozen_cols:
                    self._repeat[j] = self._repeat[j] + 1 if v == self._last[j] else 0
                    was = self.frozen[j]
                    now = self._repeat[j] + 1 >= self._n_frozen
                    if now != was:
                        self.frozen[j] = now
                        events.append(self._frozen_event(t_s, j, now, v))
                    if now:
                        reason = FROZEN
                self._last[j] = v
                if reason == OK and j in spike_cols:
                    if v == self._spike_last[j]:
                        reason = self._spike_reason[j]   # the same reading, held
                    else:
                        hist = self._hist[j]
                        if len(hist) == cfg.spike_window:
                            win = np.fromiter(hist, float, len(hist))
                            med = float(np.partition(win, half)[half])
                            mad = float(np.partition(np.abs(win - med), half)[half])
                            if abs(v - med) > max(thr_k * mad, self._floor[j]):
                                reason = SPIKE
                        hist.append(v)
                        self._spike_last[j] = v
                        self._spike_reason[j] = reason
            if reason != OK:
                x[j] = math.nan
            reasons[j] = reason
        for i in range(self.n_annulus):
            j = _N_SCALAR + i
            ev = self._out_state(t_s, i, reasons[j] != OK)
            if ev is not None:
                events.append(ev)
        events.sort(key=lambda e: e.channel)
        return x, self.sensors_out, events

    def _frozen_event(self, t_s, j, frozen, v) -> SensorEvent:
        topic = self.channels[j].topic
        if frozen:
            text = (f'{topic} frozen at {v:.6g} {self.channels[j].unit} for '
                    f'{self.config.frozen_s:g} s')
            return SensorEvent(float(t_s), j, topic, 'frozen', text)
        return SensorEvent(float(t_s), j, topic, 'unfrozen', f'{topic} moving again')

    def _out_state(self, t_s, i, bad) -> SensorEvent:
        """Advance the out-of-use state of annulus sensor ``i + 1``; return its event."""
        j = _N_SCALAR + i
        bit = 1 << i
        if bad:
            self._bad_run[j] += 1
            self._good_run[j] = 0
        else:
            self._good_run[j] += 1
            self._bad_run[j] = 0
        topic = self.channels[j].topic
        if not self.sensors_out & bit and self._bad_run[j] >= self._n_out:
            self.sensors_out |= bit
            text = _out_text(self.n_annulus, i + 1, topic, REASONS[self.reasons[j]])
            return SensorEvent(float(t_s), j, topic, 'out', text)
        if self.sensors_out & bit and self._good_run[j] >= self._n_back:
            self.sensors_out &= ~bit
            return SensorEvent(float(t_s), j, topic, 'in',
                               f'annulus sensor {i + 1} ({topic}) back in use')
        return None

    # ----------------------------------------------------------------- batch
    def run(self, t_s, matrix) -> tuple:
        """Screen many rows (the batch twin of :meth:`update`; continues the state).

        Returns
        -------
        clean : ndarray, shape (n, n_channels)
        sensors_out : ndarray of int64, shape (n,)
        reasons : ndarray of int8, shape (n, n_channels)
        events : list of SensorEvent, in time order
        """
        t_s = np.asarray(t_s, dtype=float)
        m = np.array(matrix, dtype=float)
        n = len(m)
        reasons = np.zeros(m.shape, dtype=np.int8)
        events = []
        with np.errstate(invalid='ignore'):
            missing = np.isnan(m)
            implaus = ~missing & ~((m >= self._low) & (m <= self._high))
        reasons[missing] = MISSING
        reasons[implaus] = IMPLAUSIBLE
        good = ~(missing | implaus)
        for j in range(self.n_channels):
            col = m[:, j]
            gidx = np.flatnonzero(good[:, j])
            if not len(gidx):
                continue
            if j in self._frozen_cols:
                self._frozen_batch(t_s, j, col, gidx, reasons, events)
            if j in self._spike_cols:
                self._spike_batch(j, col, gidx, reasons)
        m[reasons != OK] = np.nan
        out = np.zeros(n, dtype=np.int64)
        entry = self.sensors_out
        a_events = []
        for i in range(self.n_annulus):
            a_events.append(self._out_batch(t_s, i, reasons[:, _N_SCALAR + i] != OK,
                                            reasons[:, _N_SCALAR + i]))
        # The mask per sample, from the transitions of every sensor.
        trans = sorted((ev_k, i, ev) for i, evs in enumerate(a_events) for ev_k, ev in evs)
        state = entry
        prev_k = 0
        for k, i, ev in trans:
            out[prev_k:k] = state
            state = state | (1 << i) if ev.kind == 'out' else state & ~(1 << i)
            prev_k = k
        out[prev_k:] = state
        events.extend(ev for _, _, ev in trans)
        events.sort(key=lambda e: (e.t_s, e.channel))
        if n:
            self.reasons = [int(r) for r in reasons[-1]]
        return m, out, reasons, events

    def _frozen_batch(self, t_s, j, col, gidx, reasons, events) -> None:
        vals = col[gidx]
        prev = np.concatenate([[self._last[j]], vals[:-1]])
        same = vals == prev
        # Run length of repeats ending at each good sample, continuing the state.
        idx = np.arange(len(vals))
        reset_at = np.maximum.accumulate(np.where(~same, idx, -1))
        rep = np.where(reset_at >= 0, idx - reset_at, idx + 1 + self._repeat[j])
        frozen = rep + 1 >= self._n_frozen
        was = np.concatenate([[self.frozen[j]], frozen[:-1]])
        for k in np.flatnonzero(frozen != was).tolist():
            events.append(self._frozen_event(t_s[gidx[k]], j, bool(frozen[k]), float(vals[k])))
        reasons[gidx[frozen], j] = FROZEN
        self._repeat[j] = int(rep[-1])
        self._last[j] = float(vals[-1])
        self.frozen[j] = bool(frozen[-1])

    def _spike_batch(self, j, col, gidx, reasons) -> None:
        cfg = self.config
        w = cfg.spike_window
        half = w // 2
        keep = gidx[reasons[gidx, j] == OK]        # not frozen: tested
        if not len(keep):
            return
        vals = col[keep]
        # A new reading differs from the one before; a repeat is the same reading, held.
        new = vals != np.concatenate([[self._spike_last[j]], vals[:-1]])
        fresh = keep[new]
        hist = np.fromiter(self._hist[j], float, len(self._hist[j]))
        seq = np.concatenate([hist, vals[new]])
        h0 = len(hist)
        thr_k = cfg.spike_sigma * 1.4826
        spike = np.zeros(len(fresh), dtype=bool)
        # Value p = h0 + q of seq is tested against seq[p - w:p] once p >= w.
        first = max(0, w - h0)
        chunk = 1 << 15
        for a in range(first, len(fresh), chunk):
            b = min(len(fresh), a + chunk)
            p = np.arange(a, b) + h0
            win = np.lib.stride_tricks.sliding_window_view(seq[p[0] - w:p[-1]], w)
            med = np.partition(win, half, axis=1)[:, half]
            mad = np.partition(np.abs(win - med[:, None]), half, axis=1)[:, half]
            spike[a:b] = np.abs(seq[p] - med) > np.maximum(thr_k * mad, self._floor[j])
        # Each sample takes the verdict of the reading it holds (before the first new
        # one in this call: the verdict carried over).
        owner = np.cumsum(new) - 1
        verdict = np.where(owner >= 0, spike[np.maximum(owner, 0)],
                           self._spike_reason[j] == SPIKE)
        reasons[keep[verdict], j] = SPIKE
        self._hist[j].extend(seq[-w:].tolist())
        if new.any():
            self._spike_last[j] = float(vals[new][-1])
            self._spike_reason[j] = SPIKE if spike[-1] else OK

    def _out_batch(self, t_s, i, bad, reasons_col) -> list:
        """Transitions (sample index, event) of annulus sensor ``i + 1``; advance its state."""
        j = _N_SCALAR + i
        bit = 1 << i
        out = []
        is_out = bool(self.sensors_out & bit)
        bad_run, good_run = self._bad_run[j], self._good_run[j]
        # Only the change points of ``bad`` matter: walk its runs.
        n = len(bad)
        if n == 0:
            return out
        edges = np.flatnonzero(np.diff(bad.astype(np.int8))) + 1
        starts = np.concatenate([[0], edges])
        ends = np.concatenate([edges, [n]])
        topic = self.channels[j].topic
        for s, e in zip(starts.tolist(), ends.tolist()):
            length = e - s
            if bad[s]:
                if not is_out and bad_run + length >= self._n_out:
                    k = s + self._n_out - bad_run - 1
                    out.append((k, SensorEvent(float(t_s[k]), j, topic, 'out', _out_text(
                        self.n_annulus, i + 1, topic, REASONS[int(reasons_col[k])]))))
                    is_out = True
                bad_run += length
                good_run = 0
            else:
                if is_out and good_run + length >= self._n_back:
                    k = s + self._n_back - good_run - 1
                    out.append((k, SensorEvent(float(t_s[k]), j, topic, 'in',
                                               f'annulus sensor {i + 1} ({topic}) back in use')))
                    is_out = False
                good_run += length
                bad_run = 0
        self._bad_run[j], self._good_run[j] = bad_run, good_run
        self.sensors_out = (self.sensors_out | bit) if is_out else (self.sensors_out & ~bit)
        return out


def _out_text(n_annulus: int, sensor: int, topic: str, reason: str) -> str:
    """One line: annulus sensor out of use, and what the monitor does about it."""
    if sensor == 1:
        return (f'annulus sensor 1 ({topic}) out of use ({reason}): the bit and annulus '
                'segment 1 cannot be told apart; diagnosis suspended until it is back')
    return (f'annulus sensor {sensor} ({topic}) out of use ({reason}): annulus segments '
            f'{sensor - 1} and {sensor} are monitored as one')
