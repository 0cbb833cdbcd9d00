"""Detection, isolation, localization, confirmation and magnitude of incidents.

Consumes observer estimates (:class:`packoff_monitor.core.observer.Estimate`)
one at a time (:meth:`Detector.update`, the node's path) or as a series
(:meth:`Detector.run`, the review's path) and emits one
:class:`DetectorOutput` per sample. Both paths run the same code: the
per-sample features (holds, μ0, g, shifts, isolation, magnitude) come from one
function over n samples with carried state (``update`` is its n = 1 case), and
the alarm state machine is one step function
(:meth:`packoff_monitor.core.confirmation.Confirmation.step`). See
docs/method.md for the derivation and the tuning.

The parts live apart: :mod:`~packoff_monitor.core.detector_config` (tuning,
incidents, estimate columns), :mod:`~packoff_monitor.core.baseline`,
:mod:`~packoff_monitor.core.holds`, :mod:`~packoff_monitor.core.reference`
(flow-corrected μ0), :mod:`~packoff_monitor.core.isolation`,
:mod:`~packoff_monitor.core.segments`,
:mod:`~packoff_monitor.core.confirmation`; :mod:`~packoff_monitor.core.session`
adds what a long-running detector process needs (event log, learning, reset).
The records it returns are :mod:`~packoff_monitor.core.outputs`'.

About 1200 lines: the streaming and the batch path and the features function
they share stay in one module, so that they are read (and kept) as one code.
"""

import copy
from dataclasses import dataclass, field, replace
import math

import numpy as np
from packoff_monitor.core.baseline import Baseline, baseline_from_values, learn_baseline
from packoff_monitor.core.confirmation import Alarm, AT_REST, Confirmation, OnTop, Verdict
from packoff_monitor.core.detector_config import (DEFAULT_DIRECTIONS, DetectorConfig,
                                                  EstimateColumns, INCIDENTS)
from packoff_monitor.core.glrt import g_many, MovingGlrt
from packoff_monitor.core.holds import HoldRule, Holds
from packoff_monitor.core.hydraulics import flow_range_text, HydraulicsModel
from packoff_monitor.core.isolation import Isolator, localize_many
from packoff_monitor.core.magnitude import Magnitude, PeakWatch
from packoff_monitor.core.observer import Estimate, EstimateSeries
from packoff_monitor.core.outputs import DetectorOutput, DetectorRun, idle_output
from packoff_monitor.core.reference import FlowNoise, FlowReference, Settling
from packoff_monitor.core.segments import (inv_cov, location_statistics, segment_weights,
                                           SegmentTopology)
from packoff_monitor.errors import DataError
from packoff_monitor.text import incident_message, l_min

__all__ = ['Baseline', 'DEFAULT_DIRECTIONS', 'Detector', 'DetectorConfig', 'DetectorOutput',
           'DetectorRun', 'idle_output', 'INCIDENTS', 'learn_baseline']

#: Samples per internal chunk of :meth:`Detector.run` (bounds its memory).
_CHUNK = 1 << 15


def _state_copy(x):
    """Return a copy of carried state that shares nothing mutable with ``x``.

    What :func:`copy.deepcopy` gives for the feature state (arrays, the
    states' dataclasses and the GLRT windows, scalars and tuples of them), at
    a fraction of its cost: the nodes' path copies it once per block
    (:meth:`Detector.run`), and deepcopy's memo and dispatch were about a third
    of a one-second block's cost. The attribute names of each class are found
    once (:data:`_FIELDS`); the copy's object is made without ``__init__``.
    """
    if isinstance(x, np.ndarray):
        return x.copy()
    if isinstance(x, _IMMUTABLE):
        return x
    if isinstance(x, tuple):
        return tuple(_state_copy(v) for v in x)
    if isinstance(x, list):
        return [_state_copy(v) for v in x]
    if isinstance(x, dict):
        return {k: _state_copy(v) for k, v in x.items()}
    cls = type(x)
    fields = _FIELDS.get(cls)
    if fields is None:
        fields = _FIELDS[cls] = (
            tuple(dict.fromkeys(n for c in cls.__mro__ for n in getattr(c, '__slots__', ()))),
            hasattr(x, '__dict__'))
    slots, has_dict = fields
    if not slots and not has_dict:
        return copy.copy(x)
    new = object.__new__(cls)
    for name in slots:
        try:
            value = getattr(x, name)
        except AttributeError:          # a slot never set
            continue
        object.__setattr__(new, name, _state_copy(value))
    if has_dict:
        for name, value in x.__dict__.items():
            object.__setattr__(new, name, _state_copy(value))
    return new


#: Values :func:`_state_copy` shares (immutable).
_IMMUTABLE = (float, int, bool, str, bytes, type(None), np.generic)
#: Per class: its slot names (the whole MRO's) and whether it has a ``__dict__``.
_FIELDS = {}


#: Samples whose on-top test is done at once against one anchor (Detector._on_top).
_TOP_BLOCK = 128


def bias_message(duration_s: float, flow_m3_s: float = None, flow_range_m3_s=None) -> str:
    """Return the line of a ``rereferenced`` event: an operating-point bias, the new reference.

    ``flow_range_m3_s``: the calibrated (lowest, highest) flow, named when
    ``flow_m3_s`` lies outside it (:func:`~packoff_monitor.core.hydraulics.flow_range_text`).
    """
    msg = ("Operating-point bias: the estimates moved from the baseline in no incident's "
           f'pattern for {duration_s / 60:.0f} min')
    if flow_m3_s is not None and flow_range_m3_s is not None:
        msg += f' at {l_min(flow_m3_s):.0f} L/min (calibrated {flow_range_text(flow_range_m3_s)})'
    return msg + '; taken as the reference until the next operational change'


@dataclass(frozen=True, slots=True)
class Features:
    """What the state machine needs of n good samples (:meth:`Detector.features`).

    Attributes
    ----------
    g_d, g_i : ndarray, shape (n,)
        Decision functions (0 until the window is full) [-].
    full : ndarray of bool, shape (n,)
        The Θ_D window is full.
    above, low : ndarray of bool, shape (n,)
        Above threshold / both g below the clearing level.
    holds : Holds
        Known-change holds.
    incident : ndarray of int, shape (n,)
        Isolation (index into :data:`INCIDENTS`) where above outside a hold.
    plausible : ndarray of bool, shape (n,)
    segment : ndarray of int, shape (n,)
        Localization (1-based) where above outside a hold.
    magnitude_pa : ndarray, shape (n,)
        F̂_po (eq. 15), low-pass filtered, Pa.
    magnitude_rate_pa_s : ndarray, shape (n,)
        Its rate of growth, Pa/s (:class:`~packoff_monitor.core.magnitude.Magnitude`).
    delta_d, delta_i : ndarray, shape (n, 4) and (n, N_a in use)
        The window means' shift from μ0 of Θ_D and Θ_I (what an anchor holds).
    use_i : ndarray of bool, shape (n,)
        Θ_I takes part in detection (``detect_on_location``, outside its settling).
    noise_d, noise_i : ndarray, shape (n, 4) and (n, 1), or None
        How many times the fault-free noise exceeds the baseline's at each
        sample (:class:`~packoff_monitor.core.reference.FlowNoise`; None: 1).
    settling : ndarray of bool, shape (n,), or None
        μ0 is re-referenced (:class:`~packoff_monitor.core.reference.Settling`;
        None: ``rereference: none``).
    flow_level : ndarray, shape (n,), or None
        The low-passed pump flow μ0 is corrected at, m³/s.
    strength : ndarray, shape (n,), or None
        ln(g / (k h)) of the statistic in use furthest above its threshold
        where that is positive, else 0 (k = :attr:`DetectorConfig.strong_factor`).
    """

    g_d: np.ndarray
    g_i: np.ndarray
    full: np.ndarray
    above: np.ndarray
    low: np.ndarray
    holds: Holds
    incident: np.ndarray
    plausible: np.ndarray
    segment: np.ndarray
    magnitude_pa: np.ndarray
    magnitude_rate_pa_s: np.ndarray
    delta_d: np.ndarray
    delta_i: np.ndarray
    use_i: np.ndarray
    noise_d: np.ndarray = None
    noise_i: np.ndarray = None
    settling: np.ndarray = None
    flow_level: np.ndarray = None
    strength: np.ndarray = None


@dataclass(slots=True)
class _Anchor:
    """The standing alarm's shift taken as the reference for further changes."""

    delta_d: np.ndarray         # Θ_D shift from μ0 at the anchor
    delta_i: np.ndarray         # Θ_I shift (in the sensors in use then)
    z_d: np.ndarray             # ... in fault-free standard deviations of a window mean
    z_i: np.ndarray
    t_s: float                  # when it was set
    peak_d: float = 0.0         # largest whitened norm of this alarm's anchors (Θ_D)
    peak_i: float = 0.0         # ... (Θ_I)
    grown_s: float = 0.0        # when the shift last moved other than back towards μ0


@dataclass(frozen=True, slots=True)
class _TopBlock:
    """On-top tests of samples ``lo:hi`` of one Features, against one anchor."""

    features: object            # the Features they were computed on
    anchor: _Anchor
    baseline: Baseline
    location: object            # the location statistics in use then
    lo: int
    hi: int
    fields: tuple               # arrays over lo:hi, as Detector._on_top_many returns them

    def holds(self, det: 'Detector', f, j: int) -> bool:
        """Whether this block answers sample ``j`` of ``f`` for ``det`` as it stands now."""
        return (self.features is f and self.anchor is det._anchor
                and self.baseline is det.baseline and self.location is det._location
                and self.lo <= j < self.hi)


@dataclass(slots=True)
class _Learning:
    """Estimates collected since :meth:`Detector.start_learning`."""

    start_s: float
    rows: list = field(default_factory=list)
    alarm_s: object = None      # first time an alarm was active meanwhile


def _scaled(delta, scale, j):
    """``delta`` in units of the noise at sample(s) ``j`` (``scale`` None: unchanged)."""
    return delta if scale is None else delta / scale[j]


class Detector:
    """GLRT detection with isolation, localization, confirmation and magnitude.

    Parameters
    ----------
    model : HydraulicsModel
        For segment depths, f_a (eq. 15) and the flow dependence of θ.
    config : DetectorConfig
        Tuning.
    baseline : Baseline or None
        Without one, the detector reports ``ok`` / ``none`` until
        :meth:`start_learning` / :meth:`stop_learning` provide one.

    Notes
    -----
    *Detection (eq. 7-8).* g_D on Θ_D = [θ̂_d, θ̂_b, θ̂_a, Δq̂] and g_I on
    Θ_I = [θ̂_a1..θ̂_aN], each a moving window of M samples kept as a running
    sum (:class:`MovingGlrt`), against the Weibull thresholds of the baseline
    (eq. 14). A sample is *above* when g_D > h_D (or g_I > h_I with
    ``detect_on_location``).

    *Isolation (eq. 9, 11) and localization (eq. 12-13):*
    :mod:`packoff_monitor.core.isolation`. *Confirmation, clearing, revision:*
    :mod:`packoff_monitor.core.confirmation`. *Known operational changes:*
    :mod:`packoff_monitor.core.holds` (no new alarm during a hold; an active
    one stays) and :mod:`packoff_monitor.core.reference` (μ0 follows the
    calibrated flow dependence).

    *Magnitude (eq. 15).* F̂_po = (θ̂_a - μ_a,0) f_a(q_p), low-pass filtered
    with ``magnitude_time_constant_s``. The paper writes q̂_b²; f_a(q) is the
    friction of eq. (2) that θ_a scales, so it is used (they differ by k_a1).

    *Re-reference after a change (``rereference``; not in the paper).* From
    the start of a hold until ``rereference_settle_s`` after its end, μ0
    (never S or h) follows the estimates by as much as the calibration could
    be wrong for the flow move, no further
    (:class:`~packoff_monitor.core.reference.Settling`): an operating point
    the sweep did not predict is absorbed, an incident larger than that
    uncertainty stays visible by the rest.

    *Sensors out of use.* With annulus sensors out the observer merges their
    segments (:mod:`packoff_monitor.core.segments`); g_I is computed on the
    merged Θ_I, its window restarts, and g_I neither raises nor holds an
    alarm for ``settle_s`` (the θ̂ of a segment back in use re-converge).
    """

    def __init__(self, model: HydraulicsModel, config: DetectorConfig = DetectorConfig(),
                 baseline: Baseline = None):
        self.model = model
        self.config = config
        self.columns = EstimateColumns.of(model.n_annulus)
        self._weights = segment_weights(model, config)
        self._hold_rule = HoldRule(config)
        self._magnitude = Magnitude(config.magnitude_time_constant_s, config.sample_rate_hz)
        self._k1_a = float(model.k1_pa[2])
        self._k2_a = float(model.k2_pa_s2_m6[2])
        self._learning = None
        self.baseline = None
        self.set_baseline(baseline)

    # ----------------------------------------------------------------- baseline
    def set_baseline(self, baseline) -> None:
        """Use ``baseline`` (or None) from now on; resets the detection state."""
        self.baseline = b = baseline
        cfg = self.config
        self._confirm = Confirmation(cfg.confirm_samples, cfg.clear_samples,
                                     cfg.raise_explained, cfg.settle_s)
        self._holds = self._hold_rule.new_state()
        self._topology = SegmentTopology.of(self.model.well.segments)
        self._mag_state = self._magnitude.new_state()
        self._peak = PeakWatch()
        self._anchor = None
        self._anchor_due = None
        self._top = None            # on-top tests of a block of samples (_on_top)
        self._last = None
        #: (level, incident, segment) of the last output :meth:`run` kept for publishing.
        self._published_key = ('ok', 'none', None)
        self._i_hold_until = -math.inf
        self._balance_k = 0.0
        if b is None:
            return
        if cfg.flow_balance_sigma > 0.0 and b.window_sd_d is not None:
            # Δq̂'s window-mean σ (_flow_balance); a baseline without it: the test is off.
            self._balance_k = float(cfg.flow_balance_sigma)
            self._balance_sd = float(np.asarray(b.window_sd_d, dtype=float)[3])
        self._location = location_statistics(b, 0, self._weights)
        self._isolator = Isolator(cfg, b)
        # Θ_I per component in fault-free standard deviations of a window mean (anchors).
        self._sd_i = (np.asarray(b.window_sd_i, dtype=float) if b.window_sd_i is not None
                      else np.sqrt(np.diag(b.s_i) / b.window_samples))
        self._reference = FlowReference(self.model, cfg, b)
        self._ref_state = self._reference.new_state()
        self._glrt_d = MovingGlrt(inv_cov(b.s_d), b.window_samples, b.mu0_d)
        self._glrt_i = MovingGlrt(self._location.s_inv, b.window_samples, b.mu0_i)
        self._settling = Settling(self.model, cfg, b)
        self._noise = FlowNoise(self.model, cfg, b)
        self._settle_state = self._settling.new_state()

    def _apply_sensors_out(self, sensors_out: int, t_s: float) -> None:
        """Monitor with the annulus sensors in ``sensors_out`` out of use, from ``t_s`` on.

        The location window restarts, g_I neither raises nor holds an alarm
        for ``settle_s``, and the location of an active pack-off moves to its
        group. Sensor 1 does not merge (the observer's estimates are invalid
        while it is out).
        """
        b = self.baseline
        self._topology = SegmentTopology.of(self.model.well.segments, sensors_out)
        self._location = location_statistics(b, sensors_out, self._weights)
        self._glrt_i = MovingGlrt(self._location.s_inv, b.window_samples,
                                  self._location.project(b.mu0_i))
        self._i_hold_until = float(t_s) + self.config.settle_s
        self._confirm.relocate(self._topology.deepest)
        if self._anchor is not None:
            # Θ_I has other components now: anchor again once the location settled.
            self._drop_anchor()
            self._anchor_due = self._i_hold_until

    def restore(self, incident: str, segment=None, onset_s=None) -> None:
        """Resume an alarm that was active when a previous detector process stopped.

        See :meth:`packoff_monitor.core.confirmation.Confirmation.restore`: a
        ``warn`` until the first full window outside a hold, then re-raised
        at once (g above h) or cleared.
        """
        if incident not in INCIDENTS:
            raise ValueError(f'cannot restore unknown incident {incident!r}')
        self._confirm.restore(Alarm(incident, segment if incident == 'pack_off' else None,
                                    onset_s))

    @property
    def restoring(self) -> bool:
        """Tell whether a restored alarm waits for the first full window."""
        return self._confirm.restore_pending is not None

    def restored_output(self, t_s: float = math.nan) -> DetectorOutput:
        """Return the warning of the restored alarm, before any estimate (None if none)."""
        res = self._confirm.restore_pending
        if res is None:
            return None
        return self._output(t_s, Verdict('warn', res.incident, res.segment, res.onset_s,
                                         restored=True), None, 0)

    @property
    def alarm_active(self) -> bool:
        """Tell whether an alarm is confirmed and not cleared."""
        return self._confirm.active is not None

    def start_learning(self, t_s: float) -> None:
        """Start collecting fault-free estimates from ``t_s`` on (the learn_baseline service).

        With a baseline in use, detection goes on with it while the new one
        is learned (so that a long learning interval leaves the well
        watched); an alarm active at any time meanwhile (raised before or
        while learning) voids the new baseline (:meth:`stop_learning`).
        Without one, the detector reports ``ok`` / ``none`` with
        ``learning`` set.
        """
        self._learning = _Learning(float(t_s), alarm_s=float(t_s) if self.alarm_active
                                   else None)

    @property
    def learning(self) -> bool:
        """Tell whether learning runs (from start_learning to stop_learning)."""
        return self._learning is not None

    def stop_learning(self) -> Baseline:
        """Stop collecting, learn the baseline (as :func:`learn_baseline`) and use it.

        Raises
        ------
        DataError
            If too few valid samples were collected, or an alarm was active
            while learning; learning then stops and the previous baseline
            stays.
        """
        if self._learning is None:
            raise DataError('stop_learning called without start_learning')
        mask = self.columns.sensors_out
        rows = [r for r in self._learning.rows if r[1][mask] == 0]
        alarm_s = self._learning.alarm_s
        self._learning = None
        if alarm_s is not None:
            raise DataError(f'baseline not fault-free: an alarm was active at t = {alarm_s:.1f} s '
                            'while learning; the baseline in use stays')
        m = self.config.window_samples
        if len(rows) < 5 * m:
            raise DataError(f'baseline learning collected {len(rows)} valid samples, needs '
                            f'at least {5 * m}')
        t = np.array([r[0] for r in rows])
        vals = np.array([r[1] for r in rows])
        base = baseline_from_values(vals, self.columns, self.config, float(t[0]), float(t[-1]),
                                    self._weights)
        self.set_baseline(base)
        return base

    def learning_estimates(self) -> EstimateSeries:
        """Return the estimates collected since :meth:`start_learning` with all sensors in use."""
        if self._learning is None:
            raise DataError('no baseline learning in progress')
        mask = self.columns.sensors_out
        rows = [r for r in self._learning.rows if r[1][mask] == 0]
        n = len(rows)
        vals = (np.array([r[1] for r in rows]) if n
                else np.zeros((0, len(self.columns.labels))))
        return EstimateSeries(np.array([r[0] for r in rows], dtype=float), vals,
                              self.columns.labels, np.ones(n, dtype=bool))

    @property
    def learning_alarm_s(self):
        """First time an alarm was active while learning (None: none, or not learning)."""
        return None if self._learning is None else self._learning.alarm_s

    def cancel_learning(self) -> None:
        """Stop collecting without learning; the baseline in use stays."""
        self._learning = None

    def _note_learning_alarm(self, t_s: float) -> None:
        """Remember the first alarm active while learning (it voids the new baseline)."""
        if self._learning is not None and self._learning.alarm_s is None:
            self._learning.alarm_s = float(t_s)

    # ----------------------------------------------------------------- the rules
    def isolate(self, delta_d) -> str:
        """Incident type of a Θ_D shift (eq. 9, 11, whitened; plausibility rule).

        Parameters
        ----------
        delta_d : ndarray, shape (4,)
            μ̂_1 - μ0 of Θ_D in its own units (Δq̂ in m³/s).
        """
        return self._isolator.isolate(delta_d)

    def localize(self, delta_i) -> int:
        """1-based segment of a Θ_I shift (eq. 11-13, Υ_I = I, whitened)."""
        return int(localize_many(np.asarray(delta_i, dtype=float)[None], self._location.s_inv,
                                 self._topology.deepest)[0])

    def _pieces(self, settling, n: int) -> list:
        """Index ranges processed with one μ0 offset: settling ends start a piece."""
        if settling is None:
            return [(0, n)]
        cuts = sorted({0, n} | set(Settling.cuts(settling, self._settle_state)))
        return list(zip(cuts[:-1], cuts[1:]))

    def _flow_balance(self, near_q, scale) -> np.ndarray:
        """Return the flow-balance test's share of g_D for Δq̂'s window-mean shifts.

        ``near_q``: the shifts from the nearer reference (:meth:`_nearer_q`).
        z = the shift in units of Δq̂'s fault-free window-mean σ (the
        baseline's ``window_sd_d``, times the flow-scaled noise), read as
        h_D (z / k)², k = ``flow_balance_sigma``: at k σ the test reaches h_D
        on its own. The detector applies it outside settling only.

        Departure (not in the paper). In the GLRT's S, the sample covariance,
        Δq̂ weighs about 1/60 of its weight by its window-mean variance (Δq̂
        is the slowest of Θ_D: its 10 s means are nearly as spread as its
        samples). On a development well (r1234) two lost circulations of
        33-50 L/min at about 1000 L/min under back-pressure control stood at
        50 σ of Δq̂'s window mean, yet g_D stayed under 0.4 h_D: never
        raised. The window covariance for all of Θ_D in S instead raised
        8 false alarms on 24 development wells; Δq̂ alone is tested here by
        its own σ.

        k = 20, chosen on the 48 development wells: at k = 6 gas influxes
        were raised far sooner (median 277 -> 138 s), but a lost
        circulation's end left Δq̂ 4 L/min (15 σ, 6 % of the 66 L/min loss)
        above μ0 for more than 400 s, decaying slowly, and that alarm never
        cleared (r1216). At k = 20 every alarm clears as without the test,
        the fault-free false alarms are the same, and the two losses above
        are raised (116 and 341 s); gas influxes are raised no sooner.

        The shift is taken from the nearer of two references: μ0 in use
        (with the offset the last settling kept) and μ0 without that offset
        (the calibration's prediction). An incident that began during a
        change is partly in the offset kept; when it ends, Δq̂ returns
        towards the calibration's μ0, which is no gain.
        """
        z = (near_q / self._balance_sd if scale is None
             else near_q / (scale * self._balance_sd))
        return self.baseline.h_d * (z / self._balance_k) ** 2

    def _nearer_q(self, shift_q) -> np.ndarray:
        """Return Δq̂'s shift from the nearer of μ0 in use and the calibration's μ0.

        The offset the last settling kept, o, lies between them: a shift that
        takes Δq̂ back inside [min(o, 0), max(o, 0)] is none, one beyond
        counts from the edge it passed. Used outside settling by the
        flow-balance test (:meth:`_flow_balance`) and by the isolation: on a
        development well (r1213) a lost circulation begun during a change left
        o at -4.3 L/min; once it ended Δq̂ stood +5 L/min from μ0 in use, and
        a pack-off that came next (θ̂_a up, with that Δq̂ up) was isolated as a
        gas influx. Measured from the nearer reference its Δq̂ is 0.7 L/min.
        """
        o = float(self._ref_state.offset_d[3])
        e = shift_q + o                          # from the calibration's μ0
        return e - np.clip(e, min(o, 0.0), max(o, 0.0))

    def features(self, t_s, values) -> Features:
        """Per-sample features of n good samples; advances the carried state.

        The one implementation of the holds, the flow-corrected μ0, the GLRT,
        the shifts, isolation, localization and the magnitude: :meth:`update`
        calls it with n = 1, :meth:`run` with chunks. All samples must have
        the same sensors out of use.

        Parameters
        ----------
        t_s : ndarray, shape (n,)
            Times, s.
        values : ndarray, shape (n, n_labels)
            Estimates in :func:`estimate_labels` order, valid and finite up to ``q_p_m3_s``.
        """
        cfg = self.config
        b = self.baseline
        cols = self.columns
        n = len(t_s)
        x_d, x_i = values[:, cols.theta_d], values[:, cols.theta_i]
        q_p = values[:, cols.q_p]
        u_c = values[:, cols.u_c]
        u_c = np.where(np.isfinite(u_c), u_c, 0.0)
        q_bpp = values[:, cols.q_bpp]
        q_bpp = np.where(np.isfinite(q_bpp), q_bpp, 0.0)
        holds = self._hold_rule.apply(t_s, q_p, u_c, self._holds, q_bpp,
                                      values[:, cols.setpoint], values[:, cols.p_c])
        gl_d, gl_i = self._glrt_d, self._glrt_i
        m = gl_d.window
        settle, st = self._settling, self._settle_state
        settling = settle.settling(t_s, holds, st, values[:, cols.p_c], q_p + q_bpp) \
            if settle.enabled else None
        rs = self._ref_state
        parts = []
        for a, z in self._pieces(settling, n):
            if settle.enabled and st.active and not settling[a]:
                settle.keep(st, rs)
            mu_d, mu_i, levels = self._reference.mu(q_p[a:z], self._ref_state,
                                                    self._location)
            sc_d, sc_i = self._noise.scales(levels)
            sums_d, counts_d = gl_d.push_many(x_d[a:z])
            sums_i, counts_i = gl_i.push_many(x_i[a:z])
            full = counts_d >= m
            delta_d = sums_d / counts_d[:, None] + gl_d.ref - mu_d
            delta_i = sums_i / counts_i[:, None] + gl_i.ref - mu_i
            adjusted = settle.adjust(settling[a:z], full, delta_d, delta_i, rs, levels,
                                     values[a:z, cols.p_c], st) if settle.enabled else None
            beyond = None
            if adjusted is not None:
                adj, beyond = adjusted
                if adj.any():
                    mu_d = mu_d + adj[:, :4]
                    mu_i = mu_i + adj[:, 4:]
                    delta_d = delta_d - adj[:, :4]
                    delta_i = delta_i - adj[:, 4:]
            g_d = np.where(full, g_many(sums_d, m, gl_d.ref, mu_d, gl_d.s_inv, sc_d), 0.0)
            g_i = np.where(counts_i >= m,
                           g_many(sums_i, m, gl_i.ref, mu_i, gl_i.s_inv, sc_i), 0.0)
            if beyond is not None:
                # Settling: the components within their bound are unknown (Settling).
                part = settling[a:z] & full
                if part.any():
                    j = np.flatnonzero(part)
                    g_d[j] = settle.marginal_g(_scaled(delta_d[j], sc_d, j), beyond[j, :4],
                                               gl_d.s_inv, m)
                    g_i[j] = np.where(counts_i[j] >= m, settle.marginal_g(
                        _scaled(delta_i[j], sc_i, j), beyond[j, 4:], gl_i.s_inv, m), 0.0)
            # Δq̂ from the nearer reference outside settling (_nearer_q).
            quiet = full if settling is None else full & ~settling[a:z]
            near_q = delta_d[:, 3]
            if quiet.any():
                near_q = np.where(quiet, self._nearer_q(near_q), near_q)
                if self._balance_k > 0.0:
                    g_d = np.maximum(g_d, np.where(quiet, self._flow_balance(
                        near_q, None if sc_d is None else sc_d[:, 3]), 0.0))
            mu_a = mu_d[..., 2]
            parts.append((g_d, g_i, full, delta_d, delta_i,
                          np.full(z - a, mu_a) if np.ndim(mu_a) == 0 else mu_a, sc_d, sc_i,
                          np.asarray(levels, dtype=float), near_q))
        if len(parts) == 1:
            g_d, g_i, full, delta_d, delta_i, mu_a, sc_d, sc_i, flow_level, near_q = parts[0]
        else:
            g_d, g_i, full, delta_d, delta_i, mu_a, sc_d, sc_i, flow_level, near_q = (
                None if x[0] is None else np.concatenate(x) for x in zip(*parts))
        # Magnitude (eq. 15).
        f_a = self._k2_a * q_p * q_p + self._k1_a
        mags, rates = self._magnitude.smooth(((x_d[:, 2] - mu_a) * f_a).tolist(),
                                             self._mag_state)
        # Thresholds.
        h_i = self._location.h_i
        above = g_d > b.h_d
        low = g_d < cfg.clear_fraction * b.h_d
        ratio = g_d / b.h_d
        use_i = np.zeros(n, dtype=bool)
        if cfg.detect_on_location:
            use_i = t_s >= self._i_hold_until
            above |= use_i & (g_i > h_i)
            low &= ~use_i | (g_i < cfg.clear_fraction * h_i)
            ratio = np.maximum(ratio, np.where(use_i, g_i / h_i, 0.0))
        strength = np.zeros(n)
        if cfg.strong_factor > 0.0:
            strength = np.log(np.where(above, np.maximum(ratio / cfg.strong_factor, 1.0), 1.0))
        # Isolation and localization of every sample above threshold outside a hold.
        iso = np.zeros(n, dtype=np.intp)
        plaus = np.zeros(n, dtype=bool)
        loc = np.zeros(n, dtype=np.intp)
        cand = above & ~holds.holding
        if cand.any():
            shifts = delta_d[cand].copy()
            shifts[:, 3] = near_q[cand]
            isolation = self._isolator.isolate_many(shifts)
            iso[cand], plaus[cand] = isolation.index, isolation.plausible
            loc[cand] = localize_many(delta_i[cand], self._location.s_inv,
                                      self._topology.deepest)
        return Features(g_d, g_i, full, above, low, holds, iso, plaus, loc, np.array(mags),
                        np.array(rates), delta_d, delta_i, use_i, sc_d, sc_i, settling,
                        flow_level, strength)

    def _step(self, t_s: float, f: Features, j: int) -> Verdict:
        """Step the state machine on sample ``j`` of ``f``; keep the standing alarm's anchor."""
        holds = f.holds
        conf = self._confirm
        holding = bool(holds.holding[j])
        top = None
        if conf.anchored and f.full[j]:
            top = self._on_top(f, j)
        verdict = conf.step(t_s, bool(f.above[j]), bool(f.low[j]), holding,
                            bool(holds.changing[j]), bool(holds.hold_end[j]), bool(f.full[j]),
                            INCIDENTS[f.incident[j]], bool(f.plausible[j]), int(f.segment[j]),
                            top, float(f.strength[j]))
        if verdict.anchor:
            self._set_anchor(f, j, t_s, easing_only=verdict.anchor == 'easing')
        elif verdict.event == 'raised':
            # anchor_after_s after a whole confirmation of the run at the least: a run
            # confirmed sooner (strong_factor) leaves its shift as long to settle
            # before it becomes the reference as one confirmed by count.
            cfg = self.config
            full_s = t_s if verdict.onset_s is None else (
                float(verdict.onset_s) + (cfg.confirm_samples - 1) / cfg.sample_rate_hz)
            self._anchor_due = max(t_s, full_s) + cfg.anchor_after_s
        elif conf.active is None:
            self._drop_anchor()
        if (self._anchor_due is not None and conf.active is not None and t_s >= self._anchor_due
                and f.full[j] and not holding):
            self._set_anchor(f, j, t_s)
        verdict = self._watch_peak(verdict, f, j)
        if self._bias_due(verdict, f, j, t_s):
            # An operating-point bias (bias_after_s): the run's shift becomes μ0's offset
            # from the next sample (_follow_alarm), and the warning ends.
            conf.drop_run()
            return Verdict('ok', 'none', None, verdict.onset_s, 'rereferenced')
        return verdict

    def _bias_due(self, verdict: Verdict, f: Features, j: int, t_s: float) -> bool:
        """Tell whether a warning has stood ``bias_after_s`` without fitting any incident.

        Only outside holds and settling (there μ0 is re-referenced by the
        calibration's rule), with no alarm standing (a standing alarm's
        shift is its incident's; ``steady_after_s`` says when it stops
        growing) and never for a restored alarm being re-checked.
        """
        after = self.config.bias_after_s
        return bool(after > 0 and verdict.level == 'warn' and verdict.event is None
                    and not verdict.restored and self._confirm.active is None
                    and verdict.onset_s is not None and t_s - verdict.onset_s >= after
                    and not f.holds.holding[j]
                    and (f.settling is None or not f.settling[j]))

    def _magnitude_of(self, verdict: Verdict, f: Features, j: int) -> float:
        """F̂_po a pack-off verdict reports: the sample's, or at a ``peak`` event the peak."""
        if verdict.event == 'peak':
            return float(self._peak.peak_pa)
        return float(f.magnitude_pa[j])

    def _watch_peak(self, verdict: Verdict, f: Features, j: int) -> Verdict:
        """Follow a standing pack-off's magnitude; a ``peak`` event when its growth stops."""
        w = self._peak
        if verdict.level != 'error' or verdict.incident != 'pack_off' or verdict.restored:
            if w.call is not None:
                w.reset()
            return verdict
        mag, rate = float(f.magnitude_pa[j]), float(f.magnitude_rate_pa_s[j])
        call = (verdict.segment, verdict.onset_s)
        if verdict.event is not None or call != w.call:
            w.start(call, mag, rate)
            return verdict
        return replace(verdict, event='peak') if w.step(mag, rate) else verdict

    def _set_anchor(self, f: Features, j: int, t_s: float, easing_only: bool = False) -> None:
        """Take sample ``j``'s shift as the reference for changes on top of the alarm.

        ``easing_only``: move only the components going back towards μ0
        (:meth:`_back`), keep the others where they were.
        """
        dd, di = f.delta_d[j].copy(), f.delta_i[j].copy()
        anc = self._anchor
        if easing_only and anc is not None:
            back_d, back_i = self._back((dd - anc.delta_d) / self._isolator.sd_d,
                                        (di - anc.delta_i) / self._sd_i)
            dd = np.where(back_d, dd, anc.delta_d)
            di = np.where(back_i, di, anc.delta_i)
        z_d, z_i = dd / self._isolator.sd_d, di / self._sd_i
        peak_d, peak_i = math.hypot(*z_d), math.hypot(*z_i)
        grown_s = float(t_s)
        if anc is not None:
            peak_d, peak_i = max(peak_d, anc.peak_d), max(peak_i, anc.peak_i)
            if easing_only:
                grown_s = anc.grown_s
        self._anchor = _Anchor(dd, di, z_d, z_i, float(t_s), peak_d, peak_i, grown_s)
        self._anchor_due = None
        self._confirm.anchored = True

    def _back(self, z_d, z_i) -> tuple:
        """Components of a shift since the anchor (in window-mean σ) going back towards μ0.

        Back by no more than the anchor plus an overshoot allowance: the
        larger of ``significance_sigma`` and ``on_top_fraction`` of the
        largest shift the alarm has stood at (:attr:`_Anchor.peak_d`). When a
        large shift ends abruptly the observer's estimates swing past μ0 for
        some 20 s by a few per cent of it (4.4 σ after a washout of 118 σ on
        the hand-made suite), also when the anchor has meanwhile followed the
        easing down to a few σ; read against that anchor alone, the swing
        past μ0 was raised as the opposite incident (a washout's end as a
        plugged nozzle, a plugged nozzle's end as a washout).
        """
        anc = self._anchor
        cfg = self.config
        sig = cfg.significance_sigma
        over_d = max(sig, cfg.on_top_fraction * anc.peak_d)
        over_i = max(sig, cfg.on_top_fraction * anc.peak_i)
        return ((z_d * anc.z_d < 0) & (np.abs(z_d) <= np.abs(anc.z_d) + over_d),
                (z_i * anc.z_i < 0) & (np.abs(z_i) <= np.abs(anc.z_i) + over_i))

    def _drop_anchor(self) -> None:
        self._anchor = None
        self._anchor_due = None
        self._confirm.anchored = False

    def _on_top(self, f: Features, j: int) -> OnTop:
        """Return the on-top test of sample ``j`` (:meth:`_on_top_many`), done by blocks.

        The anchor moves rarely while an alarm stands (on the development
        wells about 300 times in 214 000 on-top tests), so the test is done
        for the next :data:`_TOP_BLOCK` samples of the chunk at once against
        the anchor of the moment and kept until the anchor, the features, the
        baseline or the location statistics change. A streamed sample (n = 1)
        is a block of one.
        """
        c = self._top
        if c is None or not c.holds(self, f, j):
            hi = min(len(f.g_d), j + _TOP_BLOCK)
            c = self._top = _TopBlock(f, self._anchor, self.baseline, self._location, j, hi,
                                      self._on_top_many(f, np.arange(j, hi)))
        above, incident, plausible, segment, easing, size = (x[j - c.lo] for x in c.fields)
        return OnTop(bool(above), INCIDENTS[incident] if incident >= 0 else 'none',
                     bool(plausible), int(segment) if segment else None, bool(easing),
                     float(size))

    def _on_top_many(self, f: Features, js) -> tuple:
        """Test samples ``js`` of ``f`` on top of the anchor: the shift since it, tested, isolated.

        Returns arrays over ``js``: (above, incident index, plausible,
        segment (0: none), easing, size), the fields of :class:`OnTop`; size
        is the norm of the further change (Θ_D and Θ_I in use, in fault-free
        standard deviations of a window mean; 0 where not above).

        Only while the sample is above threshold itself (the standing shift is
        still there; once it has eased below h the alarm is clearing). The
        shift since the anchor is split per component, in fault-free standard
        deviations of a window mean: a component going back towards μ0 (against
        the anchor's sign, by no more than the anchor plus the allowance of :meth:`_back`)
        is the standing cause easing or settling (the Δq̂ of a pressure ramp
        returns when the ramp ends; a pack-off releases); the rest is a new
        change. The new change must be above h and at least ``on_top_fraction``
        of the standing shift (the estimates of a large lasting shift drift by a
        few per cent while the observer settles); it is isolated and localized
        as a shift from a quiet state is, with twice its significance. A shift
        that is only easing moves the anchor (``easing``).
        """
        anc = self._anchor
        m = self.baseline.window_samples
        cfg = self.config
        k = len(js)
        top = np.zeros(k, dtype=bool)
        incident = np.full(k, -1, dtype=np.intp)      # -1: none
        plausible = np.zeros(k, dtype=bool)
        segment = np.zeros(k, dtype=np.intp)
        easing_out = np.zeros(k, dtype=bool)
        size = np.zeros(k)
        out = (top, incident, plausible, segment, easing_out, size)
        rows = np.flatnonzero(f.above[js])
        if not len(rows):
            return out
        jj = js[rows]
        dd = f.delta_d[jj] - anc.delta_d
        di = f.delta_i[jj] - anc.delta_i
        sd_d, sd_i = self._isolator.sd_d, self._sd_i
        z_d, z_i = dd / sd_d, di / sd_i
        back_d, back_i = self._back(z_d, z_i)
        new_d, new_i = np.where(back_d, 0.0, dd), np.where(back_i, 0.0, di)
        use_i = f.use_i[jj]
        frac_d = cfg.on_top_fraction * math.hypot(*anc.z_d)
        frac_i = cfg.on_top_fraction * math.hypot(*anc.z_i)
        h_d, h_i = self.baseline.h_d, self._location.h_i
        s_d, s_i = self._glrt_d.s_inv, self._location.s_inv

        def norm(x):
            return np.sqrt(np.einsum('ij,ij->i', x, x))

        def above(x_d, x_i, size_d, size_i):
            # size_d, size_i: the norms of x_d, x_i in window-mean σ.
            w_d, w_i = _scaled(x_d, f.noise_d, jj), _scaled(x_i, f.noise_i, jj)
            g_d = 0.5 * m * np.einsum('ij,ij->i', w_d @ s_d, w_d)
            g_i = 0.5 * m * np.einsum('ij,ij->i', w_i @ s_i, w_i)
            return (((g_d > h_d) & (size_d > frac_d))
                    | (use_i & (g_i > h_i) & (size_i > frac_i)))

        # Twice the significance of a quiet state: after a large change the
        # estimates leave the fault-free noise model (θ̂_b moves by 3-7 σ while a
        # pack-off near the bit builds up or releases, on the paper bag).
        sig_top = 2.0 * cfg.significance_sigma
        easing = ((norm(np.where(back_d, z_d, 0.0)) > max(sig_top, frac_d))
                  | (norm(np.where(back_i, z_i, 0.0)) > max(sig_top, frac_i)))
        new_size_d, new_size_i = norm(new_d / sd_d), norm(new_i / sd_i)
        new = ~easing & above(new_d, new_i, new_size_d, new_size_i)
        size[rows] = np.sqrt(new_size_d ** 2 + np.where(use_i, new_size_i ** 2, 0.0))
        # The standing cause easing (or settling) significantly: what else moves
        # meanwhile is its cross-talk; judged once the easing stops.
        settle = ~new
        eased = (settle & (easing | back_d.any(axis=1) | back_i.any(axis=1))
                 & above(dd, di, norm(z_d), norm(z_i)))
        top[rows[eased]] = True
        easing_out[rows[eased]] = True
        if new.any():
            sel = np.flatnonzero(new)
            iso = self._isolator.isolate_many(new_d[sel], sigma=sig_top)
            seg = localize_many(new_i[sel], s_i, self._topology.deepest)
            plaus = iso.plausible.copy()
            # ... and a pack-off on top has moved its own segment's θ̂ as much.
            po = iso.index == INCIDENTS.index('pack_off')
            own = new_i[sel, seg - 1] / sd_i[seg - 1] > sig_top
            plaus[po] &= own[po]
            r = rows[sel]
            top[r] = True
            incident[r] = iso.index
            plausible[r] = plaus
            segment[r] = seg
        return out

    def _output(self, t_s, verdict: Verdict, f, j: int) -> DetectorOutput:
        """Build the DetectorOutput of ``verdict`` at sample ``j`` of ``f`` (None: before any)."""
        b = self.baseline
        incident, segment = verdict.incident, verdict.segment
        top = bottom = last = None
        if segment is not None:
            top, bottom, last = self._topology.span(segment)
        mag = None
        if incident == 'pack_off' and f is not None:
            mag = self._magnitude_of(verdict, f, j)
        if verdict.event == 'rereferenced':
            q = float(f.flow_level[j])
            outside = math.isfinite(q) and bool(self.model.outside_flow_range(q))
            msg = bias_message(float(t_s) - float(verdict.onset_s), q if outside else None,
                               self.model.flow_range_m3_s if outside else None)
        elif verdict.event == 'cleared':
            msg = 'Cleared: ' + incident_message(incident, confirmed=True, segment=segment,
                                                 top_m=top, bottom_m=bottom, last_segment=last)
        else:
            msg = incident_message(incident, confirmed=verdict.level == 'error'
                                   or verdict.restored, detected=verdict.level == 'warn',
                                   segment=segment, top_m=top, bottom_m=bottom,
                                   magnitude_pa=mag, last_segment=last)
            growing = (mag is not None and verdict.level == 'error' and self._peak.growing
                       and self._peak.call == (segment, verdict.onset_s))
            if verdict.restored:
                msg += '; active before the detector restarted, re-checking'
            elif verdict.event == 'reclassified':
                msg += '; reclassified' + ('; still growing' if growing else '')
            elif verdict.event == 'peak':
                msg += '; its peak: no longer growing'
            elif growing:
                msg += '; still growing'
            elif verdict.level == 'error' and self._anchor is not None:
                # An easing is no growth: the observer settling moves a few components
                # back a little for minutes after a shift stops growing.
                steady = float(t_s) - self._anchor.grown_s
                if steady >= self.config.steady_after_s:
                    msg += (f'; steady for {steady / 60:.0f} min: a lasting incident or an '
                            'operating point the baseline does not know; check the well, '
                            're-learn the baseline if it is sound')
        holding = bool(f.holds.holding[j]) if f is not None else False
        return DetectorOutput(
            t_s=float(t_s), level=verdict.level, incident=incident, segment=segment,
            segment_top_m=top, segment_bottom_m=bottom, magnitude_pa=mag,
            g_d=float(f.g_d[j]) if f is not None else 0.0,
            h_d=float(b.h_d) if b else math.nan,
            g_i=float(f.g_i[j]) if f is not None else 0.0,
            h_i=self._location.h_i if b else math.nan, onset_s=verdict.onset_s,
            event=verdict.event, message=msg, learning=self._learning is not None,
            holding=holding, sensors_out=self._topology.sensors_out)

    def _good(self, valid, values):
        """Return the samples taken: valid, finite up to q_p (others repeat the last verdict)."""
        with np.errstate(invalid='ignore'):
            return valid & np.all(np.isfinite(values[:, :self.columns.q_p + 1]), axis=1)

    # ----------------------------------------------------------------- update / run
    def update(self, estimate: Estimate) -> DetectorOutput:
        """Process one estimate (the n = 1 case of :meth:`run`).

        Parameters
        ----------
        estimate : Estimate
            Observer output, values in :func:`estimate_labels` order.

        Returns
        -------
        DetectorOutput
            Never raises on bad data: an invalid or non-finite estimate
            repeats the previous verdict without advancing the state.
        """
        t = float(estimate.t_s)
        v = np.asarray(estimate.values, dtype=float)
        if v.shape != (len(self.columns.labels),) or not self._good(
                np.array([bool(estimate.valid)]), v[None])[0]:
            if self._last is not None:
                return replace(self._last, t_s=t, event=None,
                               learning=self._learning is not None)
            return self._output(t, AT_REST, None, 0) if self.baseline else idle_output(
                'No incident', t, self._learning is not None)
        if self._learning is not None:
            self._learning.rows.append((t, v.copy()))
        if self.baseline is None:
            return idle_output('No incident', t, self._learning is not None)
        mask = int(v[self.columns.sensors_out])
        if mask != self._topology.sensors_out:
            self._apply_sensors_out(mask, t)
        f = self.features(np.array([t]), v[None])
        verdict = self._step(t, f, 0)
        self._follow_alarm(verdict, f, 0, t)
        out = self._output(t, verdict, f, 0)
        self._last = out
        self._published_key = (out.level, out.incident, out.segment)   # run() goes on from it
        if out.event == 'raised':
            self._note_learning_alarm(t)
        return out

    def run(self, estimates: EstimateSeries, heartbeat_samples: int = 0) -> DetectorRun:
        """Process a whole series (the batch form of :meth:`update`; continues the state).

        The features are computed in chunks (:meth:`features`); the state
        machine steps through every sample except those where it is at rest
        and the sample is not above threshold outside a hold (nothing can
        happen there). The result equals a loop of :meth:`update`, and the
        detector is left in the same state.

        Parameters
        ----------
        estimates : EstimateSeries
            Observer outputs, shape (n, n_labels).
        heartbeat_samples : int
            When > 0, also keep in :attr:`DetectorRun.outputs` the outputs a
            node publishes: at every change of (level, incident, segment) and
            at every sample whose index is a multiple of this (its heartbeat).

        Returns
        -------
        DetectorRun
        """
        n = len(estimates)
        t = np.asarray(estimates.t_s, dtype=float)
        vals = np.asarray(estimates.values, dtype=float)
        valid = np.asarray(estimates.valid, dtype=bool)
        b = self.baseline
        if vals.shape != (n, len(self.columns.labels)) or valid.shape != (n,):
            return self._run_loop(estimates)
        ok = self._good(valid, vals)
        kidx = np.flatnonzero(ok)
        nk = len(kidx)
        # Row 0: what a bad sample repeats before any good one; row k + 1: good sample k.
        lev = np.full(nk + 1, 'ok', dtype=object)
        inc = np.full(nk + 1, 'none', dtype=object)
        seg = np.zeros(nk + 1, dtype=int)
        mag = np.full(nk + 1, np.nan)
        gd = np.zeros(nk + 1)
        gi = np.zeros(nk + 1)
        hold = np.zeros(nk + 1, dtype=bool)
        last = self._last
        if last is not None:
            lev[0], inc[0], seg[0] = last.level, last.incident, last.segment or 0
            if last.magnitude_pa is not None:
                mag[0] = last.magnitude_pa
            gd[0], gi[0], hold[0] = last.g_d, last.g_i, last.holding
        if self._learning is not None:
            self._learning.rows.extend(zip(t[kidx].tolist(), vals[kidx]))
        events = []
        # Heartbeat samples, as indices of good samples (a bad one repeats the last good).
        beats = np.arange(0, n, heartbeat_samples) if heartbeat_samples > 0 else np.zeros(0, int)
        beat_good = np.cumsum(ok)[beats] - 1 if len(beats) else beats
        want = np.zeros(nk, dtype=bool)
        want[beat_good[beat_good >= 0]] = True
        published = {}
        if b is not None and nk:
            masks = vals[kidx, self.columns.sensors_out]
            cuts = set(range(0, nk, _CHUNK)) | set((np.flatnonzero(np.diff(masks)) + 1).tolist())
            cuts = sorted(cuts) + [nk]
            for a, z in zip(cuts[:-1], cuts[1:]):
                while a < z:
                    if int(masks[a]) != self._topology.sensors_out:
                        self._apply_sensors_out(int(masks[a]), t[kidx[a]])
                    tc = t[kidx[a:z]]
                    saved = self._feature_state()
                    f = self.features(tc, vals[kidx[a:z]])
                    r = slice(a + 1, z + 1)
                    end, change = self._step_chunk(
                        tc, f, (lev[r], inc[r], seg[r], mag[r]), events,
                        want[a:z] if heartbeat_samples > 0 else None, published, a)
                    r = slice(a + 1, a + end + 2)
                    gd[r], gi[r] = f.g_d[:end + 1], f.g_i[:end + 1]
                    hold[r] = f.holds.holding[:end + 1]
                    if change is not None:
                        # The settling changed after sample `end` (_follow_alarm): the
                        # features from there on are computed again, with the change.
                        self._set_feature_state(saved)
                        self.features(tc[:end + 1], vals[kidx[a:a + end + 1]])
                        self._apply_follow(change)
                    a += end + 1
            for ev in events:
                if ev.event == 'raised':
                    self._note_learning_alarm(ev.t_s)
                    break
        pos = np.cumsum(ok) if b is not None else np.where(ok, 1, 0)
        outputs = self._heartbeats(t, kidx, ok, beats, beat_good, published, last) \
            if heartbeat_samples > 0 else []
        return DetectorRun(t.copy(), gd[pos], gi[pos], b.h_d if b else math.nan,
                           b.h_i if b else math.nan, lev[pos].astype(str),
                           inc[pos].astype(str), seg[pos], mag[pos], hold[pos], events,
                           outputs)

    def _heartbeats(self, t, kidx, ok, beats, beat_good, published, last=None) -> list:
        """Order the published outputs by sample; a bad heartbeat sample repeats the last good.

        ``published`` maps good-sample indices to the outputs :meth:`_step_chunk`
        built there: every change of (level, incident, segment), every good
        heartbeat sample, and the last good sample before each bad heartbeat
        sample, which (as in :meth:`update`) repeats that output with its own
        time and no event; before any good sample of the series, ``last`` (the
        output before the series) is repeated.
        """
        learning = self._learning is not None
        rows = {int(kidx[g]): o for g, o in published.items()}
        for k, g in zip(beats.tolist(), beat_good.tolist()):
            if ok[k]:
                continue
            if g >= 0:
                rows[k] = replace(published[g], t_s=float(t[k]), event=None, learning=learning)
            elif last is not None:
                rows[k] = replace(last, t_s=float(t[k]), event=None, learning=learning)
            elif self.baseline is None:
                rows[k] = idle_output('No incident', float(t[k]), learning)
            else:
                rows[k] = self._output(float(t[k]), AT_REST, None, 0)
        beat_set = set(beats.tolist())
        out, last = [], None
        for k in sorted(rows):
            o = rows[k]
            key = (o.level, o.incident, o.segment)
            if k in beat_set or key != last:
                out.append(o)
            last = key
        return out

    def _step_chunk(self, t, f: Features, outs, events, want=None, published=None,
                    offset: int = 0) -> tuple:
        """Step the state machine through a chunk, skipping where it is at rest.

        With ``want`` (bool per sample of the chunk), the outputs of the wanted
        samples and of every change of (level, incident, segment) go into
        ``published`` under their index (plus ``offset``): at a sample skipped
        at rest the output is :meth:`update`'s there, that of the verdict at rest.
        Returns ``(end, change)``: the index of the last sample stepped (the
        chunk's last, or the one after which the settling changed, where the
        features of the rest no longer hold) and that change
        (:meth:`_follow_alarm`; None when the chunk ran to its end).
        """
        lev, inc, seg, mag = outs
        n = len(t)
        conf = self._confirm
        cand = np.flatnonzero(f.above & ~f.holds.holding).tolist()
        t_l = t.tolist()
        ci = 0
        j = 0
        verdict = AT_REST
        change = None
        last_j = -1
        stepped = set()
        rest_key = (AT_REST.level, AT_REST.incident, AT_REST.segment)
        while j < n:
            if conf.at_rest:
                if want is not None and self._published_key != rest_key:
                    # The first sample at rest after a change (a clear) is a change too.
                    published[offset + j] = self._output(t_l[j], AT_REST, f, j)
                    self._published_key = rest_key
                    stepped.add(j)
                while ci < len(cand) and cand[ci] < j:
                    ci += 1
                if ci == len(cand):
                    break
                j = cand[ci]
            verdict = self._step(t_l[j], f, j)
            last_j = j
            if want is not None:
                key = (verdict.level, verdict.incident, verdict.segment)
                stepped.add(j)
                if key != self._published_key or want[j]:
                    published[offset + j] = self._output(t_l[j], verdict, f, j)
                    self._published_key = key
            if verdict.level != 'ok' or verdict.event is not None:
                lev[j], inc[j], seg[j] = verdict.level, verdict.incident, verdict.segment or 0
                if verdict.incident == 'pack_off':
                    mag[j] = self._magnitude_of(verdict, f, j)
            if verdict.event is not None:
                events.append(self._output(t_l[j], verdict, f, j))
            change = self._follow_alarm(verdict, f, j, t_l[j])
            if change is not None and j < n - 1:
                n = j + 1
                break
            change = None
            j += 1
        end = n - 1
        self._last = self._output(t_l[end], verdict if last_j == end else AT_REST, f, end)
        if want is not None:
            for j in np.flatnonzero(want[:n]).tolist():
                if j not in stepped:
                    published[offset + j] = self._output(t_l[j], AT_REST, f, j)
        return end, change

    def _follow_alarm(self, verdict: Verdict, f: Features, j: int, t_s: float):
        """Feed back what the state machine decided into the features' state.

        An operating-point bias (a ``rereferenced`` verdict) moves μ0's
        offsets by the sample's shift. Settling goes on while an alarm raised
        on a settling sample stands; when that alarm clears, settling goes on
        for :attr:`Settling.after_alarm_s` more with the low-pass of the shift
        started afresh, so that what μ0 keeps is the well after the incident,
        not a 30 s low-pass still holding part of it
        (:meth:`Settling.clear_alarm`). The change takes effect from the next
        sample, in :meth:`update` and :meth:`run` alike. Returns the change
        made (``('raised' | 'cleared', t_s)`` or ``('bias', t_s, shift of
        Θ_D, shift of Θ_I)``, for :meth:`_apply_follow`), or None.
        """
        st = self._settle_state
        change = None
        if verdict.event == 'raised' and not st.alarm and f.settling is not None \
                and f.settling[j]:
            change = ('raised', float(t_s))
        elif verdict.event == 'cleared' and st.alarm:
            change = ('cleared', float(t_s))
        elif verdict.event == 'rereferenced':
            change = ('bias', float(t_s), f.delta_d[j].copy(), f.delta_i[j].copy())
        if change is not None:
            self._apply_follow(change)
        return change

    def _apply_follow(self, change) -> None:
        """Apply a change of :meth:`_follow_alarm` to the feature state.

        ``raised``: set the settling's alarm flag; ``cleared``: clear it
        (:meth:`Settling.clear_alarm`); ``bias``: add the shift of Θ_D and
        Θ_I at the sample to μ0's offsets (Θ_I's back to all segments by the
        pseudo-inverse of the merging, with sensors out of use).
        """
        kind = change[0]
        if kind == 'raised':
            self._settle_state.alarm = True
        elif kind == 'cleared':
            self._settling.clear_alarm(self._settle_state, change[1])
        else:
            rs = self._ref_state
            d_i = change[3]
            proj = self._location.proj
            if proj is not None:
                d_i = np.linalg.pinv(np.asarray(proj, dtype=float)) @ d_i
            rs.offset_d = rs.offset_d + change[2]
            rs.offset_i = rs.offset_i + d_i

    def _feature_state(self) -> tuple:
        """Copy what :meth:`features` advances (holds, μ0, settling, windows, magnitude)."""
        return _state_copy((self._holds, self._ref_state, self._settle_state, self._glrt_d,
                            self._glrt_i, self._mag_state))

    def _set_feature_state(self, saved: tuple) -> None:
        """Put back a copy from :meth:`_feature_state`."""
        (self._holds, self._ref_state, self._settle_state, self._glrt_d, self._glrt_i,
         self._mag_state) = saved

    def _run_loop(self, estimates: EstimateSeries) -> DetectorRun:
        """Run :meth:`update` per sample (for series of an unexpected shape)."""
        n = len(estimates)
        g_d, g_i = np.zeros(n), np.zeros(n)
        level = np.empty(n, dtype=object)
        incident = np.empty(n, dtype=object)
        segment = np.zeros(n, dtype=int)
        mag = np.full(n, np.nan)
        holding = np.zeros(n, dtype=bool)
        events = []
        vals = estimates.values
        valid = estimates.valid
        for k in range(n):
            o = self.update(Estimate(float(estimates.t_s[k]), vals[k], bool(valid[k])))
            g_d[k], g_i[k] = o.g_d, o.g_i
            level[k], incident[k] = o.level, o.incident
            segment[k] = o.segment or 0
            if o.magnitude_pa is not None:
                mag[k] = o.magnitude_pa
            holding[k] = o.holding
            if o.event is not None:
                events.append(o)
        b = self.baseline
        return DetectorRun(np.asarray(estimates.t_s, dtype=float).copy(), g_d, g_i,
                           b.h_d if b else math.nan, b.h_i if b else math.nan,
                           level.astype(str), incident.astype(str), segment, mag, holding,
                           events)
