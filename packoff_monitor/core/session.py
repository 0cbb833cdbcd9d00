"""A long-running detector: what the detector node does beyond converting messages.

:class:`DetectorSession` owns a :class:`~packoff_monitor.core.detector.Detector`
and what a detector process on a rig needs around it, without ROS:

* the baseline: loaded from ``baseline_file``; or learned on start over an
  interval of the observer's run (:meth:`DetectorSession.learn_origin_s`; then
  the kept estimates are run through the detector, so that its state is the
  offline review's); or learned on
  request (:meth:`DetectorSession.request_learning`, the
  ``packoff/learn_baseline`` service) for ``learn_duration_s``, detection going
  on with the baseline in use, an alarm meanwhile voiding the new one; every
  learned baseline is written to ``baseline_file``;
* the durable event log (``event_log_file``): every raised/cleared event, every
  acknowledge and learn_baseline request; on start the alarm the log shows
  raised and not cleared is restored (the first output already says so);
* a new run of the observer (its start time changed): the detection state is reset;
* the operator's acknowledgement of the alarm in force.

The node (:mod:`packoff_monitor.ros.detector_node`) converts messages, calls
:meth:`DetectorSession.on_estimates` (the estimates of one tick as one block;
:meth:`~DetectorSession.on_estimate` is its one-estimate form),
:meth:`~DetectorSession.acknowledge` and :meth:`~DetectorSession.request_learning`,
and publishes.

About 560 lines: the one-estimate and the block path of the session stay in
one module, so that they are read (and kept) as one code.
"""

from dataclasses import dataclass
import json
import math
from pathlib import Path

import numpy as np
from packoff_monitor.alarm import alarm_key, append_event_log, event_record
from packoff_monitor.core.baseline import Baseline, learn_baseline
from packoff_monitor.core.baseline_check import check_baseline
from packoff_monitor.core.detector import Detector, DetectorOutput, idle_output
from packoff_monitor.core.observer import Estimate, EstimateSeries
from packoff_monitor.errors import DataError, PackoffError

#: The event-log kinds that change the alarm a restart restores.
_ALARM_EVENTS = ('raised', 'reclassified', 'peak', 'cleared')


@dataclass(frozen=True)
class SessionSettings:
    """How a session gets its baseline and where it keeps its records.

    Attributes
    ----------
    learn_on_start : bool
        Without a baseline file, learn over ``learn_interval_s`` (from
        :meth:`DetectorSession.learn_origin_s`).
    learn_interval_s : tuple of float
        (start, end), s of the observer's run (from the first estimate if it came later than
        start).
    learn_duration_s : float
        Learning on request lasts this long, s.
    baseline_file : Path or None
        Loaded at start if it exists; every learned baseline is written to it.
    event_log_file : Path or None
        The durable event log (JSON lines).
    """

    learn_on_start: bool = True
    learn_interval_s: tuple = (300.0, 2400.0)
    learn_duration_s: float = 2100.0
    baseline_file: object = None
    event_log_file: object = None


@dataclass(frozen=True)
class Reply:
    """Answer to an operator's request: accepted or not, and one line saying why."""

    success: bool
    message: str


@dataclass(frozen=True)
class Emitted:
    """An output to publish; ``live`` is False for the catch-up after learning on start."""

    output: DetectorOutput
    live: bool = True


@dataclass(frozen=True)
class BlockOutputs:
    """What :meth:`DetectorSession.on_estimates` gives for a block of n estimates.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        s.
    level, incident : ndarray of str, shape (n,)
        Of the live output at each estimate.
    segment : ndarray of int, shape (n,)
        1-based, 0 where none.
    magnitude_pa : ndarray, shape (n,)
        F̂_po, NaN where not reported (``packoff/magnitude``), Pa.
    emitted : list of Emitted
        The outputs ``packoff/alarm`` changes with, in order: every one with
        an event, or whose (level, incident, segment) or ``learning`` differs
        from the output before it (:func:`changes_alarm`).
    """

    t_s: np.ndarray
    level: np.ndarray
    incident: np.ndarray
    segment: np.ndarray
    magnitude_pa: np.ndarray
    emitted: list


def changes_alarm(out: DetectorOutput, before: DetectorOutput) -> bool:
    """Tell whether ``out`` changes the alarm published after ``before`` (an event, a new key)."""
    return (out.event is not None or alarm_key(out) != alarm_key(before)
            or out.learning != before.learning)


def _quiet(level: str, text: str) -> None:
    """Discard a log line (the default logger)."""


class DetectorSession:
    """The detector of one process, its baseline, event log and operator requests.

    Parameters
    ----------
    model : HydraulicsModel
        Well and calibration.
    config : DetectorConfig
        Tuning.
    settings : SessionSettings
        Baseline and event log.
    log : callable or None
        ``log(level, text)`` with level ``'info'``, ``'warning'`` or ``'error'``.
    clock : callable or None
        Wall or ROS time, s since the epoch, written with each logged record.

    Raises
    ------
    DataError
        If ``baseline_file`` exists and is unreadable or for another well.
    """

    def __init__(self, model, config, settings: SessionSettings = SessionSettings(),
                 log=None, clock=None):
        self.model = model
        self.config = config
        self.settings = settings
        self._log = log or _quiet
        self._clock = clock
        a, b = settings.learn_interval_s
        if not 0.0 <= a < b:
            raise ValueError(f'learn_interval_s must be (start, end) with 0 <= start < end, '
                             f'got {settings.learn_interval_s}')
        self._baseline_path = (Path(settings.baseline_file) if settings.baseline_file
                               else None)
        self._event_log = (Path(settings.event_log_file) if settings.event_log_file
                           else None)
        baseline = None
        self.baseline_source = 'none'
        if self._baseline_path is not None and self._baseline_path.exists():
            baseline = Baseline.load(self._baseline_path)
            if len(baseline.mu0_i) != model.n_annulus:
                raise DataError(f'{self._baseline_path}: baseline has {len(baseline.mu0_i)} '
                                f'annulus segments, the well {model.n_annulus}')
            self.baseline_source = f'loaded from {self._baseline_path}'
        self.detector = Detector(model, config, baseline)
        self._restore_start = None
        self._restore_noted = False
        if baseline is not None and self._event_log is not None:
            self._restore_from_log()
        self._auto = baseline is None and settings.learn_on_start
        self._kept = []
        self._learn_start = math.nan
        self.learn_until_s = None      # learning on request: end time, s
        self._learn_pending = False    # requested before any estimate
        self.baseline_error = ''
        self.start_time_s = None
        self.first_t_s = None
        self.last_t_s = None
        self.acknowledged = False
        self.last_event = ('', None)
        self.output = self.detector.restored_output() or idle_output('No estimates received yet')

    # ------------------------------------------------------------------ restart
    def _restore_from_log(self) -> None:
        """Resume the alarm the event log shows raised and not cleared (a restart)."""
        last = None
        try:
            with open(self._event_log, encoding='utf-8') as fh:
                for n, line in enumerate(fh, 1):
                    try:
                        rec = json.loads(line)
                    except ValueError:
                        # A line cut by a crash while it was written: skip it, say so.
                        self._log('warning', f'{self._event_log}: line {n} unreadable, skipped')
                        continue
                    if isinstance(rec, dict) and rec.get('event') in _ALARM_EVENTS:
                        last = rec
        except FileNotFoundError:
            return
        except OSError as exc:
            self._log('error', f'{self._event_log}: cannot read ({exc.strerror})')
            return
        if last is None or last['event'] == 'cleared':
            return
        try:
            self.detector.restore(last['incident'], last.get('segment'), last.get('onset_s'))
        except ValueError as exc:
            self._log('error', f'{self._event_log}: {exc}')
            return
        self._restore_start = last.get('start_time_s')
        self._log('warning',
                  f'{self._event_log}: {last.get("incident_message", last["incident"])} was '
                  f'active at t = {last["t_s"]:.1f} s when this detector last stopped; '
                  're-checking it on the first full window')

    def _reset(self) -> None:
        """Start a new run: fresh detection state with the baseline in use."""
        self.detector = Detector(self.model, self.config, self.detector.baseline)
        self.first_t_s = None
        self._kept = []

    # ------------------------------------------------------------------ estimates
    def on_estimate(self, estimate: Estimate, start_time_s: float) -> list:
        """Process one estimate of the observer run that started at ``start_time_s``.

        Returns
        -------
        list of Emitted
            The outputs to publish in order (more than one after learning on
            start); :attr:`output` is the last.
        """
        if self.start_time_s is not None and start_time_s != self.start_time_s:
            self._log('warning', 'the observer started a new run: detector state reset')
            self._reset()
        if (self.start_time_s is None and self.detector.restoring
                and self._restore_start is not None
                and abs(start_time_s - self._restore_start) > 1e-3):
            self._log('info', 'the observer runs a new run: the alarm of the event log is not '
                      'resumed')
            self._reset()
        self.start_time_s = start_time_s
        if self.detector.restoring and not self._restore_noted:
            self._restore_noted = True
            self._log('info', f'first estimate after the restart at t = {estimate.t_s:.1f} s: '
                      're-checking the alarm of the event log')
        if self.first_t_s is None:
            self.first_t_s = estimate.t_s
            if estimate.t_s > 0.0:
                self._log('info', f"first estimate at t = {estimate.t_s:.1f} s of the observer's "
                          'run (the earlier ones were not received)')
        self.last_t_s = estimate.t_s
        if self._learn_pending:
            self._learn_pending = False
            self._start_learning(estimate.t_s)
        if self.learn_until_s is not None and estimate.t_s > self.learn_until_s:
            self._finish_learning()
        if self._auto:
            emitted = self._auto_step(estimate)
        else:
            emitted = [Emitted(self.detector.update(estimate))]
        for e in emitted:
            self._note(e.output)
        return emitted

    def on_estimates(self, estimates: EstimateSeries, start_time_s: float,
                     emit=None) -> BlockOutputs:
        """Process a block of estimates of the observer run that started at ``start_time_s``.

        The outputs, events and event-log records are a loop of
        :meth:`on_estimate`'s over the block. The spans where the session
        only detects go through :meth:`Detector.run` (the array path; its
        heartbeat outputs give the alarm's changes); the estimates where the
        session itself acts - a new run, learning on start, the start or end
        of learning, a restored alarm's re-check, times out of order - go one
        at a time through :meth:`on_estimate`.

        Parameters
        ----------
        estimates : EstimateSeries
            The block, in time order.
        start_time_s : float
            Start of the observer run, s since the epoch.
        emit : callable or None
            ``emit(Emitted)`` for each output of :attr:`BlockOutputs.emitted`,
            called once the session noted it: :attr:`output`,
            :attr:`acknowledged` and :attr:`last_event` are then what the loop
            of :meth:`on_estimate` leaves at that estimate (after all the
            outputs of that estimate).

        Returns
        -------
        BlockOutputs
        """
        n = len(estimates)
        t = np.asarray(estimates.t_s, dtype=float)
        rows = (np.empty(n, dtype=object), np.empty(n, dtype=object), np.zeros(n, dtype=int),
                np.full(n, np.nan))
        emitted = []
        emit = emit or (lambda e: None)
        labels = self.detector.columns.labels
        arrays = (np.shape(estimates.values) == (n, len(labels))
                  and np.shape(estimates.valid) == (n,)
                  and (n < 2 or bool(np.all(np.diff(t) > 0))))
        k = 0
        while k < n:
            end = self._detecting_until(t, k, start_time_s) if arrays else k
            if end > k:
                self._detect(estimates.between(k, end), k, rows, emitted, emit)
                k = end
                continue
            before = self.output
            outs = self.on_estimate(estimates.estimate(k), start_time_s)
            for e in outs:
                if changes_alarm(e.output, before):
                    emitted.append(e)
                    emit(e)
                before = e.output
            rows[0][k], rows[1][k], rows[2][k] = before.level, before.incident, before.segment or 0
            rows[3][k] = math.nan if before.magnitude_pa is None else before.magnitude_pa
            k += 1
        level, incident, segment, mag = rows
        return BlockOutputs(t.copy(), level.astype(str), incident.astype(str), segment, mag,
                            emitted)

    def _detecting_until(self, t, k: int, start_time_s: float) -> int:
        """End of the span from estimate ``k`` on where the session only detects (k: none)."""
        det = self.detector
        if (start_time_s != self.start_time_s or self._auto or self._learn_pending
                or det.baseline is None or det.restoring):
            return k
        if self.learn_until_s is None:
            return len(t)
        # on_estimate ends learning at the first estimate after learn_until_s.
        return k + int(np.searchsorted(t[k:], self.learn_until_s, side='right'))

    def _detect(self, span: EstimateSeries, k0: int, rows, emitted: list, emit) -> None:
        """Run ``span`` (estimates ``k0``...) through the detector's array path."""
        m = len(span)
        run = self.detector.run(span, heartbeat_samples=max(m - 1, 1))
        rows[0][k0:k0 + m] = run.level
        rows[1][k0:k0 + m] = run.incident
        rows[2][k0:k0 + m] = run.segment
        rows[3][k0:k0 + m] = run.magnitude_pa
        # The heartbeats at the first and the last estimate, every change, every event.
        at = {}
        for out in list(run.outputs) + list(run.events):
            at[int(np.searchsorted(span.t_s, out.t_s))] = out
        before = self.output
        for j in sorted(at):
            out = at[j]
            if changes_alarm(out, before):
                self._note(out)
                e = Emitted(out)
                emitted.append(e)
                emit(e)
            elif j == m - 1:
                self._note(out)       # the last: the session's output, as after the loop
            before = out
        self.last_t_s = float(span.t_s[-1])

    def _note(self, out: DetectorOutput) -> None:
        if alarm_key(out) != alarm_key(self.output):
            self.acknowledged = False
        if out.event is not None:
            self.last_event = (out.event, out.t_s)
            self._log('info', f'{out.event} at t = {out.t_s:.1f} s: {out.message}')
            record = event_record(out)
            record['incident_message'] = out.message
            self._append(record)
        self.output = out

    def _append(self, record: dict) -> None:
        """Append ``record`` to the event log (durable: synced before returning)."""
        if self._event_log is None:
            return
        record['start_time_s'] = self.start_time_s
        record['logged_ros_time_s'] = None if self._clock is None else float(self._clock())
        try:
            self._event_log.parent.mkdir(parents=True, exist_ok=True)
            append_event_log(self._event_log, record)
        except OSError as exc:
            self._log('error', f'{self._event_log}: cannot append event ({exc.strerror})')

    # ------------------------------------------------------------------ baseline
    def learn_origin_s(self) -> float:
        """Return the time learning on start counts ``learn_interval_s`` from, s of the run.

        The run's start (t = 0 of the observer's run, as the review counts from
        a bag's first sample) when the first estimate received came before the
        interval's start: a detector that missed the run's first estimates
        (its subscription matched a moment after the observer began, a few
        seconds of a replay at 20x) still learns over the review's interval. A
        detector that joins a run later counts from its first estimate.
        """
        a = self.settings.learn_interval_s[0]
        return 0.0 if 0.0 <= self.first_t_s <= a else self.first_t_s

    def _auto_step(self, est: Estimate) -> list:
        """Learning on start: keep estimates; at the end learn, catch up, continue."""
        a, b = self.settings.learn_interval_s
        origin = self.learn_origin_s()
        end = origin + b
        if est.t_s <= end:
            self._kept.append(est)
            return [Emitted(idle_output(f'Learning the fault-free baseline until '
                                        f't = {end:.0f} s', t_s=est.t_s, learning=True))]
        self._auto = False
        kept, self._kept = self._kept, []
        series = EstimateSeries(np.array([e.t_s for e in kept]),
                                np.array([e.values for e in kept]), self.detector.columns.labels,
                                np.array([e.valid for e in kept], dtype=bool))
        try:
            self._check(series, origin + a, end)
            baseline = learn_baseline(series, origin + a, end, self.config, model=self.model)
        except PackoffError as exc:
            self.baseline_error = str(exc)
            self._log('error', f'baseline not learned: {exc}')
            return [Emitted(self.detector.update(est))]
        since = 'of the run' if origin == 0.0 else 'after the first estimate'
        self._use_baseline(baseline, f'learned over {a:g}-{b:g} s {since}')
        # Catch up: the state the offline review has at this time, as the review gets it
        # (Detector.run, the batch form of a loop of update: 2400 s of estimates in well
        # under a second, where a loop took some 10 s in one callback of the node).
        emitted = [Emitted(out, live=False) for out in self.detector.run(series).events]
        return emitted + [Emitted(self.detector.update(est))]

    def _use_baseline(self, baseline: Baseline, source: str) -> None:
        self.detector = Detector(self.model, self.config, baseline)
        self.baseline_source = source
        self.baseline_error = ''
        if self._baseline_path is not None:
            try:
                self._baseline_path.parent.mkdir(parents=True, exist_ok=True)
                baseline.save(self._baseline_path)
                self.baseline_source += f', saved to {self._baseline_path}'
            except OSError as exc:
                self.baseline_error = f'{self._baseline_path}: cannot write ({exc.strerror})'
        self._log('info', f'baseline {self.baseline_source}: h_D = {baseline.h_d:.1f}, '
                  f'h_I = {baseline.h_i:.1f}, {baseline.n_samples} samples')

    def _start_learning(self, t_s: float) -> None:
        self._auto = False
        self.baseline_error = ''
        self._kept = []
        self.detector.start_learning(t_s)
        self._learn_start = t_s
        self.learn_until_s = t_s + self.settings.learn_duration_s

    def _finish_learning(self) -> None:
        self.learn_until_s = None
        start = self._learn_start
        try:
            if self.detector.learning_alarm_s is None:   # else stop_learning says why
                self._check(self.detector.learning_estimates(), start, math.inf)
            baseline = self.detector.stop_learning()
        except PackoffError as exc:
            self.detector.cancel_learning()
            self.baseline_error = str(exc)
            self._log('error', f'baseline not learned: {exc}')
            return
        self._use_baseline(baseline, f'learned from t = {start:.0f} s (packoff/learn_baseline)')

    def _check(self, estimates, start_s: float, end_s: float) -> None:
        """Check an interval learned on the rig as the review does; DataError if refused.

        :func:`packoff_monitor.core.baseline_check.check_baseline` (each half's
        statistics on the other half stay quiet) guards learning on start and
        ``packoff/learn_baseline`` as it guards ``review``. An interval too
        short for two halves of five windows each is not checked (the
        detector's own minimum still applies); a warning is logged and kept
        for the health report.
        """
        m = self.config.window_samples
        valid = int(np.count_nonzero(estimates.valid))
        if valid < 10 * m:
            return
        verdict = check_baseline(estimates, start_s, end_s, self.config, min_s=0.0)
        if not verdict.usable:
            raise DataError(f'baseline refused: {verdict.reason}; the baseline in use stays')
        if verdict.level == 'warn':
            self._log('warning', f'baseline: {verdict.reason}')

    @property
    def learning(self) -> bool:
        """Tell whether a baseline is being learned (on start, on request, or pending)."""
        return self._auto or self.detector.learning or self._learn_pending

    def baseline_text(self) -> str:
        """One line on the baseline in use and any learning."""
        det = self.detector
        if det.baseline is not None:
            if det.learning and self.learn_until_s is not None:
                return (f'{self.baseline_source}; learning a new one until '
                        f't = {self.learn_until_s:.0f} s (packoff/learn_baseline)')
            return self.baseline_source
        if self._auto:
            a, b = self.settings.learn_interval_s
            if self.first_t_s is None:
                return f'learning over {a:g}-{b:g} s of the run'
            origin = self.learn_origin_s()
            return f'learning over {origin + a:g}-{origin + b:g} s of the run'
        if det.learning or self._learn_pending:
            return 'learning (packoff/learn_baseline)'
        return 'none: call packoff/learn_baseline'

    def baseline_status(self) -> tuple:
        """(level, one line) of the baseline for the node's health report."""
        b = self.detector.baseline
        if b is not None:
            level, text = 'ok', f'baseline {self.baseline_text()}'
        elif self.learning:
            level, text = 'warn', f'baseline: {self.baseline_text()}'
        else:
            level, text = 'error', f'no baseline: {self.baseline_text()}'
        if self.baseline_error and b is not None:
            # Detection goes on with the baseline in use: degraded, not failed.
            level, text = 'warn', f'{text}; {self.baseline_error}'
        elif self.baseline_error:
            level, text = 'error', self.baseline_error
        return level, text

    # ------------------------------------------------------------------ requests
    def request_learning(self) -> Reply:
        """Learn a new baseline from the latest estimate on (``packoff/learn_baseline``)."""
        duration = self.settings.learn_duration_s
        if self.last_t_s is None:
            self._learn_pending = True
            self._auto = False
            message = f'learning starts with the first estimate, for {duration:g} s'
        else:
            self._start_learning(self.last_t_s)
            message = f'learning from t = {self.last_t_s:.1f} s for {duration:g} s'
        if self.detector.baseline is not None:
            message += ('; detection goes on with the baseline in use, and an alarm active '
                        'meanwhile voids the new one')
        self._log('info', message)
        self._append({'event': 'learn_baseline', 't_s': self.last_t_s, 'accepted': True,
                      'message': message})
        return Reply(True, message)

    def acknowledge(self) -> Reply:
        """Acknowledge the warning or alarm in force (``packoff/acknowledge``)."""
        out = self.output
        if out.level in ('warn', 'error'):
            self.acknowledged = True
            reply = Reply(True, f'acknowledged: {out.message}')
        else:
            reply = Reply(False, 'no active alarm')
        self._append({'event': 'acknowledged', 't_s': self.last_t_s, 'accepted': reply.success,
                      'incident': out.incident, 'segment': out.segment,
                      'incident_message': out.message})
        return reply
