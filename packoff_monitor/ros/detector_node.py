"""The ``detector`` node: estimates in; alarm, location and magnitude out.

Subscribes to ``packoff/estimates`` (see :mod:`packoff_monitor.ros.observer_node`
for its layout), runs :class:`packoff_monitor.core.detector.Detector` on each
estimate and publishes

* ``packoff/alarm`` (diagnostic_msgs/DiagnosticArray, reliable + transient
  local, depth 1): one status ``packoff_monitor/incident``, on every change
  and every ``diagnostics_period_s``;
* ``packoff/location`` (same QoS): the pack-off segment, its depths, g and h
  of the location test;
* ``packoff/magnitude`` (std_msgs/Float64): F̂_po (eq. 15), Pa, at each
  estimate while a pack-off is reported;
* ``/diagnostics``: baseline state, estimate rate and freshness.

Baseline (μ0, S, thresholds). At start ``baseline_file`` is loaded if it
exists. Otherwise, with ``learn_baseline_on_start``, the estimates from the
first one on are kept, and once their time passes
``first + baseline_learn_s[1]`` the baseline is learned over
``[first + baseline_learn_s[0], first + baseline_learn_s[1]]`` exactly as
``review --baseline`` learns it, written to ``baseline_file`` (if set), and
the kept estimates are run through the detector so that its state is the
offline review's. ``packoff/learn_baseline`` (std_srvs/Trigger) starts
learning from the latest estimate on, for ``baseline_learn_duration_s``
(detection goes on with the baseline in use meanwhile; an alarm active at any
time while learning voids the new baseline and the old one stays);
``packoff/acknowledge`` acknowledges the active alarm.
"""

from dataclasses import replace
import json
import math
from pathlib import Path
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from packoff_monitor.alarm import (alarm_key, append_event_log, event_record, incident_status,
                                   location_status)
from packoff_monitor.core.detector import (Baseline, Detector, DetectorOutput,
                                           learn_baseline)
from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
from packoff_monitor.core.observer import Estimate, estimate_labels, EstimateSeries
from packoff_monitor.core.screen import merged_groups, sensors_text
from packoff_monitor.errors import PackoffError
from packoff_monitor.ros.common import (diagnostic_array, DIAGNOSTICS_QOS, LATCHED_QOS,
                                        node_status_prefix, quiet_publisher,
                                        quiet_subscription, run_node, status,
                                        status_from_record, STREAM_QOS)
from packoff_monitor.ros.observer_node import EXTRA_LABELS
from packoff_monitor.ros.params import ConfigError, declare_checked, DETECTOR, detector_config
from packoff_monitor.well import load_well
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

NODE_NAME = 'packoff_detector'


def parse_estimates(msg, labels) -> Estimate:
    """Turn ``packoff/estimates`` into an Estimate and its start time (s since the epoch).

    Raises
    ------
    ValueError
        If the layout does not carry ``labels`` followed by the extra elements.
    """
    if not msg.layout.dim:
        raise ValueError('packoff/estimates without layout.dim[0]')
    names = tuple(msg.layout.dim[0].label.split(','))
    expected = tuple(labels) + EXTRA_LABELS
    if names != expected:
        raise ValueError(f'packoff/estimates labels {",".join(names)!r} differ from this '
                         f'well\'s {",".join(expected)!r}')
    data = np.asarray(msg.data, dtype=float)
    if data.shape != (len(expected),):
        raise ValueError(f'packoff/estimates has {data.size} elements, expected {len(expected)}')
    n = len(labels)
    return Estimate(float(data[n]), data[:n].copy(), bool(data[n + 1] > 0.5)), float(data[n + 2])


def idle_output(message: str, learning: bool = False) -> DetectorOutput:
    """Return an OK output for times without a verdict (no estimate yet, learning)."""
    return DetectorOutput(t_s=math.nan, level='ok', incident='none', segment=None,
                          segment_top_m=None, segment_bottom_m=None, magnitude_pa=None,
                          g_d=0.0, h_d=math.nan, g_i=0.0, h_i=math.nan, onset_s=None,
                          event=None, message=message, learning=learning)


class DetectorNode(Node):
    """Thin adapter around :class:`Detector` (see the module docstring)."""

    def __init__(self, **kwargs):
        """Declare parameters, load the baseline, subscribe, publish, offer the services."""
        super().__init__(NODE_NAME, **kwargs)
        p = declare_checked(self, DETECTOR)
        self._p = p
        self._config = detector_config(p)
        well = load_well(p['well_file'])
        self._model = HydraulicsModel(well, Calibration.load(p['calibration_file']))
        self._well = well
        self._sensors_out = 0
        self._labels = estimate_labels(well.n_annulus)
        self._hardware_id = p['hardware_id']
        interval = list(p['baseline_learn_s'])
        if len(interval) != 2 or not 0.0 <= interval[0] < interval[1]:
            raise ConfigError(f"parameter 'baseline_learn_s' must be [start, end] with "
                              f'0 <= start < end, got {interval}')
        self._learn_interval = (float(interval[0]), float(interval[1]))
        self._baseline_path = Path(p['baseline_file']) if p['baseline_file'] else None
        self._event_log = Path(p['event_log_file']) if p['event_log_file'] else None
        baseline = None
        self._baseline_source = 'none'
        if self._baseline_path is not None and self._baseline_path.exists():
            baseline = Baseline.load(self._baseline_path)
            if len(baseline.mu0_i) != well.n_annulus:
                raise ConfigError(f'{self._baseline_path}: baseline has {len(baseline.mu0_i)} '
                                  f'annulus segments, the well {well.n_annulus}')
            self._baseline_source = f'loaded from {self._baseline_path}'
        self._detector = self._new_detector(baseline)
        self._restore_start = None
        self._restore_noted = False
        if baseline is not None and self._event_log is not None:
            self._restore_from_log()
        # Learning on start: estimates kept until the interval has passed.
        self._auto = baseline is None and p['learn_baseline_on_start']
        self._kept = []
        self._learn_start = math.nan  # service learning: start time, s
        self._learn_until = None      # service learning: end time, s
        self._learn_pending = False   # service called before any estimate
        self._baseline_error = ''
        # Stream state.
        self._start_time_s = None
        self._first_t = None
        self._last_t = None
        self._last_rx = None
        self._count = 0
        self._count_window = 0
        self._invalid = 0
        self._errors = 0
        self._last_error = ''
        self._acknowledged = False
        self._last_event = ('', None)
        self._out = idle_output('No estimates received yet')
        self._key = None
        self._loc_key = None
        # Interfaces.
        self._alarm_pub = self.create_publisher(DiagnosticArray, 'packoff/alarm', LATCHED_QOS)
        self._loc_pub = self.create_publisher(DiagnosticArray, 'packoff/location', LATCHED_QOS)
        self._mag_pub = self.create_publisher(Float64, 'packoff/magnitude', STREAM_QOS,
                                              event_callbacks=quiet_publisher())
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self._sub = self.create_subscription(Float64MultiArray, 'packoff/estimates',
                                             self._on_estimates, STREAM_QOS,
                                             event_callbacks=quiet_subscription())
        self._learn_srv = self.create_service(Trigger, 'packoff/learn_baseline',
                                              self._on_learn_baseline)
        self._ack_srv = self.create_service(Trigger, 'packoff/acknowledge', self._on_acknowledge)
        self._timer = self.create_timer(p['diagnostics_period_s'], self._on_timer,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._publish_state(force=True)
        self.get_logger().info(f'detecting on {well.name}; baseline: {self._baseline_text()}')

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
                        self.get_logger().warning(f'{self._event_log}: line {n} unreadable, '
                                                  'skipped')
                        continue
                    if isinstance(rec, dict) and rec.get('event') in ('raised', 'cleared'):
                        last = rec
        except FileNotFoundError:
            return
        except OSError as exc:
            self.get_logger().error(f'{self._event_log}: cannot read ({exc.strerror})')
            return
        if last is None or last['event'] != 'raised':
            return
        try:
            self._detector.restore(last['incident'], last.get('segment'), last.get('onset_s'))
        except ValueError as exc:
            self.get_logger().error(f'{self._event_log}: {exc}')
            return
        self._restore_start = last.get('start_time_s')
        self.get_logger().warning(
            f'{self._event_log}: {last.get("incident_message", last["incident"])} was active '
            f'at t = {last["t_s"]:.1f} s when this detector last stopped; re-checking it on '
            'the first full window')

    def _new_detector(self, baseline) -> Detector:
        return Detector(self._model, self._config, baseline)

    def _baseline_text(self) -> str:
        if self._detector.baseline is not None:
            if self._detector.learning and self._learn_until is not None:
                return (f'{self._baseline_source}; learning a new one until '
                        f't = {self._learn_until:.0f} s (packoff/learn_baseline)')
            return self._baseline_source
        if self._auto:
            a, b = self._learn_interval
            return f'learning over {a:g}-{b:g} s after the first estimate'
        if self._detector.learning or self._learn_pending:
            return 'learning (packoff/learn_baseline)'
        return 'none: call packoff/learn_baseline'

    # ------------------------------------------------------------------ estimates
    def _on_estimates(self, msg) -> None:
        try:
            est, start_time_s = parse_estimates(msg, self._labels)
        except Exception as exc:  # noqa: B902 - a node never dies of bad data
            self._note_error(str(exc))
            return
        try:
            self._process(est, start_time_s)
        except Exception as exc:  # noqa: B902
            self._note_error(f'detector: {exc}')

    def _process(self, est: Estimate, start_time_s: float) -> None:
        if self._start_time_s is not None and start_time_s != self._start_time_s:
            self.get_logger().warning('the observer started a new run: detector state reset')
            self._detector = self._new_detector(self._detector.baseline)
            self._first_t = None
            self._kept = []
        if (self._start_time_s is None and self._detector.restoring
                and self._restore_start is not None
                and abs(start_time_s - self._restore_start) > 1e-3):
            self.get_logger().info('the observer runs a new run: the alarm of the event log '
                                   'is not resumed')
            self._detector = self._new_detector(self._detector.baseline)
        self._start_time_s = start_time_s
        if self._detector.restoring and not self._restore_noted:
            self._restore_noted = True
            self.get_logger().info(f'first estimate after the restart at t = {est.t_s:.1f} s: '
                                   're-checking the alarm of the event log')
        self._last_rx = time.monotonic()
        self._count += 1
        self._count_window += 1
        if not est.valid:
            self._invalid += 1
        if self._first_t is None:
            self._first_t = est.t_s
        self._last_t = est.t_s
        mask = est.values[-1]
        self._sensors_out = int(mask) if mask == mask else 0
        if self._learn_pending:
            self._learn_pending = False
            self._start_service_learning(est.t_s)
        if self._learn_until is not None and est.t_s > self._learn_until:
            self._finish_service_learning()
        if self._auto:
            out = self._auto_step(est)
        else:
            out = self._detector.update(est)
        if out is None:
            return
        self._emit(out)

    def _auto_step(self, est: Estimate):
        """Learning on start: keep estimates; at the end learn, catch up, continue."""
        a, b = self._learn_interval
        end = self._first_t + b
        if est.t_s <= end:
            self._kept.append(est)
            return replace(idle_output(f'Learning the fault-free baseline until '
                                       f't = {end:.0f} s', learning=True), t_s=est.t_s)
        self._auto = False
        kept, self._kept = self._kept, []
        series = EstimateSeries(np.array([e.t_s for e in kept]),
                                np.array([e.values for e in kept]), self._labels,
                                np.array([e.valid for e in kept], dtype=bool))
        try:
            baseline = learn_baseline(series, self._first_t + a, end, self._config,
                                      model=self._model)
        except PackoffError as exc:
            self._baseline_error = str(exc)
            self.get_logger().error(f'baseline not learned: {exc}')
            return self._detector.update(est)
        self._use_baseline(baseline, f'learned over {a:g}-{b:g} s after the first estimate')
        # Catch up: the state the offline review has at this time.
        for old in kept:
            out = self._detector.update(old)
            if out.event is not None:
                self._emit(out, publish_magnitude=False)
        return self._detector.update(est)

    def _use_baseline(self, baseline: Baseline, source: str) -> None:
        self._detector = self._new_detector(baseline)
        self._baseline_source = source
        self._baseline_error = ''
        if self._baseline_path is not None:
            try:
                self._baseline_path.parent.mkdir(parents=True, exist_ok=True)
                baseline.save(self._baseline_path)
                self._baseline_source += f', saved to {self._baseline_path}'
            except OSError as exc:
                self._baseline_error = f'{self._baseline_path}: cannot write ({exc.strerror})'
        self.get_logger().info(f'baseline {self._baseline_source}: h_D = {baseline.h_d:.1f}, '
                               f'h_I = {baseline.h_i:.1f}, {baseline.n_samples} samples')

    def _start_service_learning(self, t_s: float) -> None:
        self._auto = False
        self._baseline_error = ''
        self._kept = []
        self._detector.start_learning(t_s)
        self._learn_start = t_s
        self._learn_until = t_s + self._p['baseline_learn_duration_s']

    def _finish_service_learning(self) -> None:
        self._learn_until = None
        start = self._learn_start
        try:
            baseline = self._detector.stop_learning()
        except PackoffError as exc:
            self._baseline_error = str(exc)
            self.get_logger().error(f'baseline not learned: {exc}')
            return
        self._use_baseline(baseline, f'learned from t = {start:.0f} s (packoff/learn_baseline)')

    # ------------------------------------------------------------------ outputs
    def _emit(self, out: DetectorOutput, publish_magnitude: bool = True) -> None:
        key = alarm_key(out)
        if self._key is not None and key != self._key:
            self._acknowledged = False
        if out.event is not None:
            self._last_event = (out.event, out.t_s)
            self.get_logger().info(f'{out.event} at t = {out.t_s:.1f} s: {out.message}')
            self._log_event(out)
        changed = out.event is not None or key != self._key or out.learning != self._out.learning
        self._out = out
        self._publish_state(force=changed)
        if (publish_magnitude and out.magnitude_pa is not None
                and math.isfinite(out.magnitude_pa)):
            self._mag_pub.publish(Float64(data=float(out.magnitude_pa)))

    def _log_event(self, out: DetectorOutput) -> None:
        """Append the event to ``event_log_file`` (durable: synced before returning)."""
        if self._event_log is None:
            return
        record = event_record(out)
        record['incident_message'] = out.message
        record['start_time_s'] = self._start_time_s
        record['logged_ros_time_s'] = self.get_clock().now().nanoseconds * 1e-9
        try:
            self._event_log.parent.mkdir(parents=True, exist_ok=True)
            append_event_log(self._event_log, record)
        except OSError as exc:
            self._note_error(f'{self._event_log}: cannot append event ({exc.strerror})')

    def _publish_state(self, force: bool) -> None:
        """Publish alarm and location if ``force`` or their content changed."""
        out = self._out
        key = alarm_key(out)
        if force or key != self._key:
            self._key = key
            self._publish_alarm()
        loc_key = (out.segment, out.level)
        if force or loc_key != self._loc_key:
            self._loc_key = loc_key
            self._publish_location()

    def _publish_alarm(self) -> None:
        out = self._out
        rec = incident_status(out, acknowledged=self._acknowledged)
        extra = [('last_event', self._last_event[0]), ('last_event_time', self._last_event[1]),
                 ('start_time', self._start_time_s)]
        stamp = self.get_clock().now().to_msg()
        self._alarm_pub.publish(diagnostic_array(stamp, [status_from_record(rec, extra)]))

    def _publish_location(self) -> None:
        rec = location_status(self._out)
        stamp = self.get_clock().now().to_msg()
        self._loc_pub.publish(diagnostic_array(stamp, [status_from_record(rec)]))

    # ------------------------------------------------------------------ services
    def _on_learn_baseline(self, request, response):
        try:
            if self._last_t is None:
                self._learn_pending = True
                self._auto = False
                response.message = ('learning starts with the first estimate, for '
                                    f'{self._p["baseline_learn_duration_s"]:g} s')
            else:
                self._start_service_learning(self._last_t)
                response.message = (f'learning from t = {self._last_t:.1f} s for '
                                    f'{self._p["baseline_learn_duration_s"]:g} s')
            if self._detector.baseline is not None:
                response.message += ('; detection goes on with the baseline in use, and an '
                                     'alarm active meanwhile voids the new one')
            response.success = True
            self.get_logger().info(response.message)
        except Exception as exc:  # noqa: B902
            response.success = False
            response.message = f'cannot start learning: {exc}'
        return response

    def _on_acknowledge(self, request, response):
        out = self._out
        if out.level in ('warn', 'error'):
            self._acknowledged = True
            response.success = True
            response.message = f'acknowledged: {out.message}'
            self._publish_alarm()
        else:
            response.success = False
            response.message = 'no active alarm'
        return response

    # ------------------------------------------------------------------ health
    def _note_error(self, text: str) -> None:
        self._errors += 1
        self._last_error = text
        self.get_logger().error(text, throttle_duration_sec=5.0)

    def _on_timer(self) -> None:
        try:
            self._publish_alarm()
            self._publish_location()
            self._publish_diagnostics()
        except Exception as exc:  # noqa: B902
            self._note_error(f'heartbeat: {exc}')

    def _publish_diagnostics(self) -> None:
        period = self._p['diagnostics_period_s']
        hw = self._hardware_id
        det = self._detector
        b = det.baseline
        if b is not None:
            level, text = 'ok', f'baseline {self._baseline_text()}'
        elif self._auto or det.learning or self._learn_pending:
            level, text = 'warn', f'baseline: {self._baseline_text()}'
        else:
            level, text = 'error', f'no baseline: {self._baseline_text()}'
        if self._baseline_error and b is not None:
            # Detection goes on with the baseline in use: degraded, not failed.
            level, text = 'warn', f'{text}; {self._baseline_error}'
        elif self._baseline_error:
            level, text = 'error', self._baseline_error
        base = status('packoff_monitor/detector/baseline', level, text, hw, [
            ('h_d', None if b is None else float(b.h_d)),
            ('h_i', None if b is None else float(b.h_i)),
            ('samples', None if b is None else int(b.n_samples)),
            ('interval_s', None if b is None else f'{b.start_s:g}-{b.end_s:g}'),
            ('learning', det.learning or self._auto),
            ('baseline_file', '' if self._baseline_path is None else str(self._baseline_path))])
        rate = self._count_window / period
        self._count_window = 0
        if self._last_rx is None:
            level, text = 'error', 'no estimates received'
            age = None
        else:
            age = time.monotonic() - self._last_rx
            if age > self._p['estimate_timeout_s']:
                level, text = 'stale', f'no estimate for {age:.1f} s'
            else:
                level, text = 'ok', 'receiving estimates'
        if self._errors:
            level, text = 'error', f'{self._errors} bad estimate(s), last: {self._last_error}'
            self._errors = 0
        out_mask = self._sensors_out
        if out_mask & 1:
            s_level, s_text = 'error', ('annulus sensor 1 out of use: diagnosis suspended '
                                        "(the observer's estimates are invalid)")
        elif out_mask:
            groups = [g for g in merged_groups(self._well.n_annulus, out_mask) if len(g) > 1]
            segs = self._well.segments
            s_level = 'warn'
            s_text = (f'annulus sensor(s) {sensors_text(out_mask)} out of use: monitoring '
                      + ', '.join(f'segments {g[0]}-{g[-1]} ({segs[g[0] - 1].bottom_m:.0f}-'
                                  f'{segs[g[-1] - 1].top_m:.0f} m)' for g in groups)
                      + ' as one')
        else:
            s_level, s_text = 'ok', 'all annulus sensors in use'
        sensors = status('packoff_monitor/detector/sensors', s_level, s_text, hw, [
            ('annulus_sensors_out', sensors_text(out_mask))])
        inputs = status('packoff_monitor/detector/estimates', level, text, hw, [
            ('rate_hz', rate), ('expected_rate_hz', self._p['sample_rate_hz']),
            ('age_s', age), ('estimates', self._count), ('invalid', self._invalid),
            ('time_s', self._last_t)])
        stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(diagnostic_array(stamp, [base, inputs, sensors],
                                                node_status_prefix(self)))


def main(args=None) -> int:
    """Run the detector node (``ros2 run packoff_monitor detector``)."""
    return run_node(DetectorNode, args, 'detector', DETECTOR,
                    'The detector node: GLRT detection, isolation, location and magnitude on '
                    'packoff/estimates;\npublishes packoff/alarm, packoff/location, '
                    'packoff/magnitude; services packoff/learn_baseline, packoff/acknowledge.')
