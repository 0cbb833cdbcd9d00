"""The ``detector`` node: estimates in; alarm, location and magnitude out.

Subscribes to ``packoff/estimates`` (see :mod:`packoff_monitor.ros.observer_node`
for its layout), runs :class:`packoff_monitor.core.detector.Detector` on the
estimates and publishes

* ``packoff/alarm`` (diagnostic_msgs/DiagnosticArray, reliable + transient
  local, depth 1): one status ``packoff_monitor/incident``, on every change
  and every ``diagnostics_period_s``;
* ``packoff/location`` (same QoS): the pack-off segment, its depths, g and h
  of the location test;
* ``packoff/magnitude`` (std_msgs/Float64): F̂_po (eq. 15), Pa, at each
  estimate while a pack-off is reported;
* ``/diagnostics``: baseline state, estimate rate and freshness.

What the detector does beyond converting messages - the baseline (loading,
learning, persisting), the durable event log, restoring the alarm it shows
open, the new-run reset, acknowledgement - is
:class:`packoff_monitor.core.session.DetectorSession`'s; this node converts
messages, calls the session and publishes. The subscription only parses and
queues; every ``tick_s`` (1 s by default, wall time) the estimates queued go through
:meth:`~packoff_monitor.core.session.DetectorSession.on_estimates` as one
block (what a loop of ``on_estimate`` gives, at a fraction of the cost), and
before the heartbeat, ``/diagnostics`` and the services read the state;
``tick_s`` 0: each estimate as it comes.

Baseline (μ0, S, thresholds). At start ``baseline_file`` is loaded if it
exists. Otherwise, with ``learn_baseline_on_start``, the estimates from the
first one on are kept, and once their time passes ``origin +
baseline_learn_s[1]`` the baseline is learned over ``[origin +
baseline_learn_s[0], origin + baseline_learn_s[1]]`` exactly as ``review
--baseline`` learns it (origin: t = 0 of the observer's run if the first
estimate received came before the interval's start, else that estimate's time;
``DetectorSession.learn_origin_s``), written to ``baseline_file`` (if set), and
the kept estimates are run through the detector so that its state is the
offline review's. ``packoff/learn_baseline`` (std_srvs/Trigger) starts
learning from the latest estimate on, for ``baseline_learn_duration_s``
(detection goes on with the baseline in use meanwhile; an alarm active at any
time while learning voids the new baseline and the old one stays);
``packoff/acknowledge`` acknowledges the active alarm. Every raised and
cleared event, every acknowledge and learn_baseline request goes to
``event_log_file``; a restarted detector whose log shows an alarm raised and
not cleared says so (WARN) from its first heartbeat on, and re-checks it on
its first full window.
"""

from dataclasses import replace
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from packoff_monitor.alarm import alarm_key, incident_status, location_status
from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
from packoff_monitor.core.observer import Estimate, estimate_labels, EstimateSeries
from packoff_monitor.core.sampling import period_ns
from packoff_monitor.core.session import DetectorSession, SessionSettings
from packoff_monitor.health import (baseline_status, DETECTOR_BASELINE_STATUS,
                                    DETECTOR_ESTIMATES_STATUS, DETECTOR_FLOW_STATUS,
                                    DETECTOR_SENSORS_STATUS, estimates_status,
                                    flow_range_status, sensors_status)
from packoff_monitor.ros.common import (diagnostic_array, DIAGNOSTICS_QOS, LATCHED_QOS,
                                        node_status_prefix, quiet_publisher,
                                        quiet_subscription, run_node, status_from_record,
                                        STREAM_QOS)
from packoff_monitor.ros.observer_node import EXTRA_LABELS
from packoff_monitor.ros.params import ConfigError, declare_checked, DETECTOR, detector_config
from packoff_monitor.ros.sampling import Tick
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


class DetectorNode(Node):
    """Plumbing around :class:`DetectorSession` (see the module docstring)."""

    def __init__(self, **kwargs):
        """Declare parameters, start the session, subscribe, publish, offer the services."""
        super().__init__(NODE_NAME, **kwargs)
        p = declare_checked(self, DETECTOR)
        self._p = p
        well = load_well(p['well_file'])
        self._well = well
        self._labels = estimate_labels(well.n_annulus)
        self._hardware_id = p['hardware_id']
        interval = list(p['baseline_learn_s'])
        if len(interval) != 2 or not 0.0 <= interval[0] < interval[1]:
            raise ConfigError(f"parameter 'baseline_learn_s' must be [start, end] with "
                              f'0 <= start < end, got {interval}')
        settings = SessionSettings(
            learn_on_start=bool(p['learn_baseline_on_start']),
            learn_interval_s=(float(interval[0]), float(interval[1])),
            learn_duration_s=float(p['baseline_learn_duration_s']),
            baseline_file=p['baseline_file'] or None, event_log_file=p['event_log_file'] or None)
        self._session = DetectorSession(
            HydraulicsModel(well, Calibration.load(p['calibration_file'], well=well,
                                                   warn=self.get_logger().warning)),
            detector_config(p),
            settings, log=self._log, clock=lambda: self.get_clock().now().nanoseconds * 1e-9)
        self._baseline_path = p['baseline_file']
        # Health of the input stream.
        self._sensors_out = 0
        self._flow_m3_s = None          # the last estimate's pump flow
        self._outside_n = 0             # estimates with the flow outside the calibrated range
        self._q_col = self._labels.index('q_p_m3_s')
        self._last_rx = None
        self._count = 0
        self._count_window = 0
        self._invalid = 0
        self._errors = 0
        self._last_error = ''
        self._key = None
        self._loc_key = None
        self._learning_shown = False
        # The estimates of one tick, processed as one block (tick_s; None: each as it comes).
        tick = Tick(p['tick_s'], period_ns(p['sample_rate_hz']))
        self._queue = None if tick.per_sample else []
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
        if self._queue is not None:
            self._tick_timer = self.create_timer(p['tick_s'], self._drain,
                                                 clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._publish_state(force=True)
        self.get_logger().info(f'detecting on {well.name}, estimates '
                               + ('as they come' if self._queue is None
                                  else f'every {p["tick_s"]:g} s')
                               + f'; baseline: {self._session.baseline_text()}')

    def _log(self, level: str, text: str) -> None:
        # One call site per severity: rclpy refuses a severity change at one call site.
        logger = self.get_logger()
        if level == 'error':
            logger.error(text)
        elif level == 'warning':
            logger.warning(text)
        else:
            logger.info(text)

    # ------------------------------------------------------------------ estimates
    def _on_estimates(self, msg) -> None:
        """Parse an estimate; process it now, or queue it for the tick (``tick_s``)."""
        try:
            est, start_time_s = parse_estimates(msg, self._labels)
        except Exception as exc:  # noqa: B902 - a node never dies of bad data
            self._note_error(str(exc))
            return
        self._last_rx = time.monotonic()
        self._count += 1
        self._count_window += 1
        if self._queue is not None:
            self._queue.append((est, start_time_s))
            return
        self._note_inputs(est.values[None], np.array([est.valid]))
        try:
            emitted = self._session.on_estimate(est, start_time_s)
        except Exception as exc:  # noqa: B902
            self._note_error(f'detector: {exc}')
            return
        for e in emitted:
            self._emit(e.output, publish_magnitude=e.live)

    def _drain(self) -> None:
        """Process the queued estimates, one block per observer run (the tick's timer)."""
        queue = self._queue
        if not queue:
            return
        self._queue = []
        labels = self._labels
        k = 0
        while k < len(queue):
            start_time_s = queue[k][1]
            z = k + 1
            while z < len(queue) and queue[z][1] == start_time_s:
                z += 1
            block = queue[k:z]
            k = z
            series = EstimateSeries(np.array([e.t_s for e, _ in block]),
                                    np.array([e.values for e, _ in block]), labels,
                                    np.array([e.valid for e, _ in block], dtype=bool))
            self._note_inputs(series.values, series.valid)
            try:
                out = self._session.on_estimates(
                    series, start_time_s, emit=lambda e: self._emit(e.output, False))
            except Exception as exc:  # noqa: B902
                self._note_error(f'detector: {exc}')
                continue
            for m in out.magnitude_pa[np.isfinite(out.magnitude_pa)].tolist():
                self._mag_pub.publish(Float64(data=m))

    def _note_inputs(self, values, valid) -> None:
        """Count what the estimates say of the inputs (sensors out, pump flow) for /diagnostics."""
        self._invalid += int(np.count_nonzero(~valid))
        mask = values[-1, -1]
        self._sensors_out = int(mask) if mask == mask else 0
        q = values[:, self._q_col]
        q = q[q == q]
        if len(q):
            self._flow_m3_s = float(q[-1])
            self._outside_n += int(np.count_nonzero(self._session.model.outside_flow_range(q)))

    # ------------------------------------------------------------------ outputs
    def _emit(self, out, publish_magnitude: bool = True) -> None:
        """Publish the alarm and location ``out`` changes, and its magnitude if asked."""
        changed = (out.event is not None or alarm_key(out) != self._key
                   or out.learning != self._learning_shown)
        self._publish_state(force=changed)
        if (publish_magnitude and out.magnitude_pa is not None
                and math.isfinite(out.magnitude_pa)):
            self._mag_pub.publish(Float64(data=float(out.magnitude_pa)))

    def _publish_state(self, force: bool) -> None:
        """Publish alarm and location if ``force`` or their content changed."""
        out = self._session.output
        key = alarm_key(out)
        if force or key != self._key:
            self._key = key
            self._learning_shown = out.learning
            self._publish_alarm()
        loc_key = (out.segment, out.level)
        if force or loc_key != self._loc_key:
            self._loc_key = loc_key
            self._publish_location()

    def _publish_alarm(self) -> None:
        s = self._session
        rec = incident_status(s.output, acknowledged=s.acknowledged,
                              hardware_id=self._hardware_id, last_event=s.last_event,
                              start_time_s=s.start_time_s)
        stamp = self.get_clock().now().to_msg()
        self._alarm_pub.publish(diagnostic_array(stamp, [status_from_record(rec)]))

    def _publish_location(self) -> None:
        rec = location_status(self._session.output, hardware_id=self._hardware_id)
        stamp = self.get_clock().now().to_msg()
        self._loc_pub.publish(diagnostic_array(stamp, [status_from_record(rec)]))

    # ------------------------------------------------------------------ services
    def _on_learn_baseline(self, request, response):
        self._drain()    # learning starts from the latest estimate received
        try:
            # baseline_learn_duration_s may have been set at run time: read it now.
            self._session.settings = replace(
                self._session.settings,
                learn_duration_s=float(self._p['baseline_learn_duration_s']))
            reply = self._session.request_learning()
            response.success, response.message = reply.success, reply.message
        except Exception as exc:  # noqa: B902
            response.success = False
            response.message = f'cannot start learning: {exc}'
        return response

    def _on_acknowledge(self, request, response):
        self._drain()    # the alarm in force now
        reply = self._session.acknowledge()
        response.success, response.message = reply.success, reply.message
        if reply.success:
            self._publish_alarm()
        return response

    # ------------------------------------------------------------------ health
    def _note_error(self, text: str) -> None:
        self._errors += 1
        self._last_error = text
        self.get_logger().error(text, throttle_duration_sec=5.0)

    def _on_timer(self) -> None:
        try:
            self._drain()   # the heartbeat and /diagnostics say the current state
            self._publish_alarm()
            self._publish_location()
            self._publish_diagnostics()
        except Exception as exc:  # noqa: B902
            self._note_error(f'heartbeat: {exc}')

    def _baseline_diagnostic(self):
        s = self._session
        level, text = s.baseline_status()
        return status_from_record(baseline_status(
            DETECTOR_BASELINE_STATUS, self._hardware_id, level, text, s.detector.baseline,
            s.detector.learning or s.learning, self._baseline_path or ''))

    def _estimates_diagnostic(self, period: float):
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
        return status_from_record(estimates_status(
            DETECTOR_ESTIMATES_STATUS, self._hardware_id, level, text, rate_hz=rate,
            expected_rate_hz=self._p['sample_rate_hz'], age_s=age, estimates=self._count,
            invalid=self._invalid, time_s=self._session.last_t_s))

    def _sensors_diagnostic(self):
        return status_from_record(sensors_status(DETECTOR_SENSORS_STATUS, self._hardware_id,
                                                 self._well, self._sensors_out))

    def _flow_diagnostic(self):
        return status_from_record(flow_range_status(
            DETECTOR_FLOW_STATUS, self._hardware_id, self._session.model, self._flow_m3_s,
            self._outside_n / self._p['sample_rate_hz']))

    def _publish_diagnostics(self) -> None:
        statuses = [self._baseline_diagnostic(),
                    self._estimates_diagnostic(self._p['diagnostics_period_s']),
                    self._sensors_diagnostic(), self._flow_diagnostic()]
        stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(diagnostic_array(stamp, statuses, node_status_prefix(self)))


def main(args=None) -> int:
    """Run the detector node (``ros2 run packoff_monitor detector``)."""
    return run_node(DetectorNode, args, 'detector', DETECTOR,
                    'The detector node: GLRT detection, isolation, location and magnitude on '
                    'packoff/estimates;\npublishes packoff/alarm, packoff/location, '
                    'packoff/magnitude; services packoff/learn_baseline, packoff/acknowledge.')
