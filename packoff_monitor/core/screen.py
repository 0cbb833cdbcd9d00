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

from dataclasses import dataclass

import numpy as np
from packoff_monitor.rig import channels, SCALAR_CHANNELS
from packoff_monitor.validate import limits

#: Reason codes per channel and sample (``InputScreen.run`` returns them as int8).
OK, MISSING, IMPLAUSIBLE, SPIKE, FROZEN = 0, 1, 2, 3, 4
REASONS = ('ok', 'missing', 'implausible', 'spike', 'frozen')

_N_SCALAR = len(SCALAR_CHANNELS)
_PRESSURES = ('pump_pressure_pa', 'choke_pressure_pa', 'drillstring_pressure_pa')
_SPIKE_FLOWS = ('pump_flow_m3_s', 'choke_flow_m3_s')
_BLOCK = 1 << 14          # rows per block of InputScreen.run (bounds the spike windows' memory)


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
        self._frozen_idx = np.arange(len(self._frozen_cols))
        spike = pressure | np.array([c.key in _SPIKE_FLOWS for c in self.channels])
        self._spike_cols = np.flatnonzero(spike)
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
        k = len(self._spike_cols)
        self._hist = np.full((k, w), np.nan)          # last w accepted values, right-aligned
        self._n_hist = np.zeros(k, dtype=np.int64)
        self._spike_last = np.full(k, np.nan)          # the last reading spike-tested
        self._spike_was = np.zeros(k, dtype=bool)      # ... and whether it was a spike
        self._last = np.full(n, np.nan)                # last plausible value
        self._repeat = np.zeros(n, dtype=np.int64)     # exact repeats ending there
        self._bad_run = np.zeros(self.n_annulus, dtype=np.int64)
        self._good_run = np.zeros(self.n_annulus, dtype=np.int64)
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
        clean, out, _, events = self.run(np.array([t_s], dtype=float),
                                         np.array(row, dtype=float)[None, :])
        return clean[0], int(out[0]), events

    # ----------------------------------------------------------------- screening
    def run(self, t_s, matrix) -> tuple:
        """Screen rows ``matrix`` at times ``t_s``, continuing the state from the last call.

        One implementation for a single row (the node) and a whole series
        (the review): each test is written over a block of rows and all the
        channels it applies to at once, and the block's state after is what
        one row at a time would leave. Long series go through in blocks of
        ``_BLOCK`` rows (the spike windows are gathered per block).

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
        reasons = np.zeros(m.shape, dtype=np.int8)
        out = np.zeros(n, dtype=np.int64)
        events = []
        for a in range(0, n, _BLOCK):
            z = min(n, a + _BLOCK)
            self._block(t_s[a:z], m[a:z], reasons[a:z], out[a:z], events)
        m[reasons != OK] = np.nan
        events.sort(key=lambda e: (e.t_s, e.channel))
        if n:
            self.reasons = reasons[-1].tolist()
        return m, out, reasons, events

    def _block(self, t_s, m, reasons, out, events) -> None:
        """Screen one block: fill ``reasons`` and ``out``, add the events, advance the state."""
        missing = np.isnan(m)                      # (comparisons with NaN are False, silently)
        implaus = ~missing & ~((m >= self._low) & (m <= self._high))
        reasons[missing] = MISSING
        reasons[implaus] = IMPLAUSIBLE
        good = ~(missing | implaus)
        self._frozen_test(t_s, m, good, reasons, events)
        self._spike_test(m, good, reasons)
        self._out_of_use(t_s, reasons, out, events)

    def _frozen_test(self, t_s, m, good, reasons, events) -> None:
        """Pressures repeating exactly ``frozen_s``: FROZEN (runs count plausible values only)."""
        cols = self._frozen_cols
        g, v = good[:, cols], m[:, cols]
        # The previous plausible value of each sample (the carried one before the block).
        prev, last_at = _previous(v, g, self._last[cols])
        same = g & (v == prev)
        # Repeats ending at each plausible sample, continuing the carried count.
        count = g.cumsum(axis=0)
        reset = np.maximum.accumulate(np.where(g & ~same, count, -1), axis=0)
        rep = np.where(reset >= 0, count - reset, count + self._repeat[cols])
        frozen_g = g & (rep + 1 >= self._n_frozen)
        # The frozen state at every sample: that of the last plausible sample.
        state = np.where(last_at >= 0, frozen_g[np.maximum(last_at, 0), self._frozen_idx],
                         self.frozen[cols])
        was = np.empty_like(state)
        was[0] = self.frozen[cols]
        was[1:] = state[:-1]
        flips = g & (state != was)
        for i, c in zip(*np.nonzero(flips)) if flips.any() else ():
            j = int(cols[c])
            events.append(self._frozen_event(t_s[i], j, bool(state[i, c]), float(v[i, c])))
        sub = reasons[:, cols]
        sub[frozen_g] = FROZEN
        reasons[:, cols] = sub
        seen = last_at[-1] >= 0
        k = np.flatnonzero(seen)
        self._last[cols[k]] = v[last_at[-1, k], k]
        self._repeat[cols[k]] = rep[last_at[-1, k], k]
        self.frozen[cols] = state[-1]

    def _spike_test(self, m, good, reasons) -> None:
        """Hampel test of each new reading against its channel's ``spike_window`` last ones.

        A sample repeating the accepted value before it is the same reading,
        held (a topic slower than the pipeline): it takes that reading's
        verdict and does not enter the window.
        """
        cfg = self.config
        cols = self._spike_cols
        w = cfg.spike_window
        half = w // 2
        n, k = len(m), len(cols)
        kk = np.arange(k)
        v = m[:, cols]
        acc = good[:, cols] & (reasons[:, cols] == OK)   # not frozen: they are tested
        prev, _ = _previous(v, acc, self._spike_last)
        new = acc & (v != prev)
        count = new.cumsum(axis=0)
        total = count[-1] if n else np.zeros(k, dtype=np.int64)
        # Each channel's sequence of readings: its last w, then this block's new ones.
        seq = np.full((k, w + n), np.nan)
        seq[:, :w] = self._hist
        ii, cc = np.nonzero(new)
        q = count[ii, cc] - 1                              # place among this block's readings
        seq[cc, w + q] = v[ii, cc]
        spike = np.zeros((k, n + 1), dtype=bool)           # [channel, reading + 1]; 0: carried
        spike[:, 0] = self._spike_was
        test = self._n_hist[cc] + q >= w                   # a full window before it
        tc, tq = cc[test], q[test]
        if len(tq):
            win = seq[tc[:, None], tq[:, None] + np.arange(w)]
            win.partition(half, axis=1)                    # (a fresh array: in place)
            med = win[:, half]
            dev = np.abs(win - med[:, None])
            dev.partition(half, axis=1)
            thr = np.maximum(cfg.spike_sigma * 1.4826 * dev[:, half], self._floor[cols[tc]])
            spike[tc, tq + 1] = np.abs(seq[tc, w + tq] - med) > thr
        # Every accepted sample takes the verdict of the reading it holds.
        ai, ac = np.nonzero(acc)
        held = spike[ac, count[ai, ac]]
        reasons[ai[held], cols[ac[held]]] = SPIKE
        self._hist = seq[kk[:, None], total[:, None] + np.arange(w)]
        self._n_hist = np.minimum(self._n_hist + total, w)
        got = total > 0
        self._spike_last[got] = seq[got, w + total[got] - 1]
        self._spike_was = spike[kk, total]

    def _out_of_use(self, t_s, reasons, out, events) -> None:
        """Set annulus sensors out of use (``out_after_s`` masked) and back (``back_after_s``)."""
        n = len(reasons)
        cols = _N_SCALAR + np.arange(self.n_annulus)
        bad = reasons[:, cols] != OK
        rows = np.arange(n)[:, None]
        last_good = np.maximum.accumulate(np.where(~bad, rows, -1), axis=0)
        last_bad = np.maximum.accumulate(np.where(bad, rows, -1), axis=0)
        bad_run = np.where(last_good >= 0, rows - last_good, rows + 1 + self._bad_run)
        good_run = np.where(last_bad >= 0, rows - last_bad, rows + 1 + self._good_run)
        bad_run[~bad] = 0
        good_run[bad] = 0
        trans = []
        cand = (bad_run == self._n_out) | (good_run == self._n_back)
        for i in np.flatnonzero(cand.any(axis=0)).tolist():
            # Candidates: the run reaching its length; alternate from the state carried in.
            goes = np.flatnonzero(bad_run[:, i] == self._n_out).tolist()
            back = np.flatnonzero(good_run[:, i] == self._n_back).tolist()
            is_out = bool(self.sensors_out >> i & 1)
            for k, kind in sorted([(k, 'out') for k in goes] + [(k, 'in') for k in back]):
                if (kind == 'out') != is_out:
                    trans.append((k, i, self._out_event(t_s[k], i, kind, reasons[k, cols[i]])))
                    is_out = not is_out
        state = self.sensors_out
        prev_k = 0
        for k, i, ev in sorted(trans, key=lambda x: x[:2]):
            out[prev_k:k] = state
            state = state | (1 << i) if ev.kind == 'out' else state & ~(1 << i)
            prev_k = k
            events.append(ev)
        out[prev_k:] = state
        self.sensors_out = state
        if n:
            self._bad_run, self._good_run = bad_run[-1].copy(), good_run[-1].copy()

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


def _previous(v, ok, carried) -> tuple:
    """Per column of ``v``: the value at the last ``ok`` row before each row, and that row.

    Returns ``(prev, last_at)``: ``prev`` is ``carried`` (one per column) before
    the first ``ok`` row of the block; ``last_at`` the last ``ok`` row at or
    before each row (-1 before any).
    """
    rows = np.arange(len(v))[:, None]
    last_at = np.maximum.accumulate(np.where(ok, rows, -1), axis=0)
    prev_at = np.empty_like(last_at)
    prev_at[0] = -1
    prev_at[1:] = last_at[:-1]
    cols = np.arange(v.shape[1])
    return np.where(prev_at >= 0, v[np.maximum(prev_at, 0), cols], carried), last_at


def _out_text(n_annulus: int, sensor: int, topic: str, reason: str) -> str:
    """One line: annulus sensor out of use, and what the monitor does about it."""
    if sensor == 1:
        return (f'annulus sensor 1 ({topic}) out of use ({reason}): the bit and annulus '
                'segment 1 cannot be told apart; diagnosis suspended until it is back')
    return (f'annulus sensor {sensor} ({topic}) out of use ({reason}): annulus segments '
            f'{sensor - 1} and {sensor} are monitored as one')
