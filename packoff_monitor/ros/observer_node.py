"""The ``observer`` node: rig topics in, adaptive-observer estimates out.

Subscribes to the docs/interface.md input topics (relative names, so a namespace or a
remapping moves them; N_a from the well file), holds the latest value of
each channel, forms a zero-order-hold sample at every ``1 / sample_rate_hz``
of the node clock (:mod:`packoff_monitor.ros.sampling`: the same samples as
the offline review forms from a bag, also under ``use_sim_time`` with a
replayed ``/clock``), screens it (:mod:`packoff_monitor.core.screen`:
implausible values, spikes and frozen pressures are masked, an annulus sensor
masked for ``out_after_s`` is taken out of use and its two segments merged),
runs :class:`AdaptiveObserver` and publishes ``packoff/estimates``. The
samples due are formed, screened and observed once every ``tick_s`` (1 s by default)
as one block, the array path of the review (``tick_s`` 0: each as it comes
due; :class:`packoff_monitor.ros.sampling.Tick`): the same samples and
estimates, up to a tick later, at a fraction of the cost per sample. Input
health goes to ``/diagnostics``: one status per input topic, naming it and
saying what is wrong with it (no message, stale, implausible, spikes, frozen,
out of use), and one for the observer.

``packoff/estimates`` (std_msgs/Float64MultiArray): ``layout.dim[0].label``
names the elements comma-separated, ``dim[0].size = stride = n``. The
elements are the observer's labels
(:func:`packoff_monitor.core.observer.estimate_labels`) followed by

* ``time_s``: the sample time, s since the first sample of this run
  (the offline review's ``t_s`` when a bag is replayed);
* ``valid``: 1.0 if the estimate is valid, else 0.0;
* ``start_time_s``: ROS time of ``time_s = 0``, s since the epoch.
"""

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from packoff_monitor.bag.codec import decode_float64, decode_fluid_pressure, decode_stamp_ns
from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
from packoff_monitor.core.observer import AdaptiveObserver
from packoff_monitor.core.screen import (FROZEN, IMPLAUSIBLE, InputScreen, merged_groups, OK,
                                         REASONS, sensors_text, SPIKE)
from packoff_monitor.health import (input_status, input_status_name, InputHealth,
                                    OBSERVER_STATUS, observer_status, ObserverHealth, round_time,
                                    Updater)
from packoff_monitor.rig import channels, FLUID_PRESSURE, RigSeries
from packoff_monitor.ros.common import (diagnostic_array, DIAGNOSTICS_QOS, node_status_prefix,
                                        qos_problem, quiet_publisher, quiet_subscription,
                                        run_node, status_from_record, STREAM_QOS)
from packoff_monitor.ros.params import (ConfigError, declare_checked, OBSERVER, observer_config,
                                        screen_config)
from packoff_monitor.ros.sampling import Sampler, StampCheck, Tick
from packoff_monitor.well import load_well
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

NODE_NAME = 'packoff_observer'

#: Messages a subscription callback takes from its queue after the one it was given.
DRAIN_MAX = 1000

#: Extra elements after the observer's labels in ``packoff/estimates``.
EXTRA_LABELS = ('time_s', 'valid', 'start_time_s')


def estimates_message(labels, values, t_s: float, valid: bool,
                      start_time_s: float) -> Float64MultiArray:
    """Build ``packoff/estimates`` from one estimate (see the module docstring)."""
    names = tuple(labels) + EXTRA_LABELS
    msg = Float64MultiArray()
    n = len(names)
    msg.layout.dim = [MultiArrayDimension(label=','.join(names), size=n, stride=n)]
    msg.data = [float(v) for v in values] + [float(t_s), 1.0 if valid else 0.0,
                                             float(start_time_s)]
    return msg


class _Input:
    """Book-keeping of one input topic for /diagnostics."""

    __slots__ = ('topic', 'count', 'bad', 'last_rx_ns', 'last_value', 'masked', 'window',
                 'stamps', 'stamps_seen')

    def __init__(self, topic):
        self.topic = topic
        self.count = 0
        self.bad = 0
        self.last_rx_ns = None
        self.last_value = math.nan
        self.masked = [0] * len(REASONS)     # samples masked, per reason, since start
        self.window = [0] * len(REASONS)     # ... since the last /diagnostics
        self.stamps = StampCheck()           # header stamps (FluidPressure only)
        self.stamps_seen = (0, 0)            # (duplicates, backwards) at the last report


class ObserverNode(Node):
    """Thin adapter around :class:`AdaptiveObserver` (see the module docstring)."""

    def __init__(self, **kwargs):
        """Declare parameters, build the observer, subscribe and publish."""
        super().__init__(NODE_NAME, **kwargs)
        p = declare_checked(self, OBSERVER)
        self._p = p
        try:
            well = load_well(p['well_file'])
            model = HydraulicsModel(well, Calibration.load(
                p['calibration_file'], well=well, warn=self.get_logger().warning))
            self._observer = AdaptiveObserver(model, observer_config(p))
            self._screen = InputScreen(well.n_annulus, screen_config(p))
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self._well = well
        self._sensor_events = []
        self._hardware_id = p['hardware_id']
        self._rate_hz = p['sample_rate_hz']
        self._channels = channels(well.n_annulus)
        # The MPD set point is subscribed to only on a rig that has one (mpd_setpoint).
        self._absent = [j for j, c in enumerate(self._channels)
                        if c.key == 'mpd_setpoint_pa' and not p['mpd_setpoint']]
        self._sim = bool(self.get_parameter('use_sim_time').value)
        period_ns = int(round(1e9 / p['sample_rate_hz']))
        self._sampler = Sampler(len(self._channels), period_ns, sim=self._sim,
                                delay_ns=int(round(p['sim_sample_delay_s'] * 1e9)),
                                silence_ns=int(round(p['sim_silence_s'] * 1e9)),
                                absent=self._absent)
        self._tick = Tick(p['tick_s'], period_ns)
        self._inputs = [_Input(c.topic) for c in self._channels]
        self._n_samples = 0
        self._n_valid = 0
        self._n_errors = 0
        self._last_error = ''
        self._samples_window = 0
        self._valid_now = False
        self._pub = self.create_publisher(Float64MultiArray, 'packoff/estimates', STREAM_QOS,
                                          event_callbacks=quiet_publisher())
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               DIAGNOSTICS_QOS)
        qos = QoSProfile(depth=p['input_queue_depth'], history=HistoryPolicy.KEEP_LAST,
                         reliability=(ReliabilityPolicy.BEST_EFFORT if p['input_best_effort']
                                      else ReliabilityPolicy.RELIABLE))
        self._input_qos = qos
        self._qos_seen = [''] * len(self._channels)   # QoS problem last logged, per input
        self._t0 = time.monotonic()
        self._updater = Updater(self._hardware_id, node_status_prefix(self))
        for j, ch in enumerate(self._channels):
            if j not in self._absent:
                self._updater.add(input_status_name(ch.topic), self._input_task(j))
        self._updater.add(OBSERVER_STATUS, self._observer_task)
        self._subs = []
        for j, ch in enumerate(self._channels):
            if j in self._absent:
                self._subs.append(None)     # indexed by channel
                continue
            msg_type = FluidPressure if ch.msgtype == FLUID_PRESSURE else Float64
            self._subs.append(self.create_subscription(
                msg_type, ch.topic, self._make_callback(j, ch.msgtype == FLUID_PRESSURE), qos,
                raw=True, event_callbacks=quiet_subscription()))
        if self._sim:
            # Reliable: a lost clock message would move data into the wrong sample.
            # ros2 bag play publishes /clock best effort: set clock_best_effort there.
            clock_qos = QoSProfile(depth=max(10000, p['input_queue_depth']),
                                   reliability=(ReliabilityPolicy.BEST_EFFORT
                                                if p['clock_best_effort']
                                                else ReliabilityPolicy.RELIABLE))
            self._clock_sub = self.create_subscription(
                ClockMsg, '/clock', self._on_clock, clock_qos,
                event_callbacks=quiet_subscription())
            # Samples held back by a silent input are formed on this timer (wall time);
            # so are the last ones of a tick once /clock stopped.
            self._timer = self.create_timer(0.2, self._on_wall_timer,
                                            clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self._timer = self.create_timer((self._tick.tick_ns or period_ns) * 1e-9,
                                            self._on_timer)
        self._diag_timer = self.create_timer(p['diagnostics_period_s'], self._publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'observing {well.name}: {len(self._channels) - len(self._absent)} inputs, '
            f'{p["sample_rate_hz"]:g} Hz, {"sim" if self._sim else "live"} time, '
            f'publishing {self._pub.topic_name} '
            + ('per sample' if self._tick.per_sample else f'every {p["tick_s"]:g} s'))

    # ------------------------------------------------------------------ inputs
    def _make_callback(self, j: int, is_pressure: bool):
        """Subscription callback of channel ``j`` (raw CDR bytes, decoded here: cheap).

        After the message the executor handed over, the callback takes what
        else is already queued on the same subscription (up to
        :data:`DRAIN_MAX`): the executor takes one message per subscription
        per wait, and rebuilding its wait set costs far more than taking a
        message, so at 1 kHz per topic it fell behind. A reliable topic's
        messages still come in order; in sim time each keeps its source
        timestamp, in live time a batch is keyed by the time it is taken.
        """
        decode = decode_fluid_pressure if is_pressure else decode_float64
        inp = self._inputs[j]
        sampler = self._sampler
        sim = self._sim
        clock = self.get_clock()
        stamps = inp.stamps if is_pressure else None
        advance = not sim and self._tick.per_sample   # else the timer (or /clock) forms them
        msg_type = FluidPressure if is_pressure else Float64
        subs = self._subs
        topic = self._channels[j].topic

        def one(raw, info, now_ns):
            value = decode(raw)
            if stamps is not None:
                stamps.push(decode_stamp_ns(raw))
            if sim:
                sampler.push(j, info['source_timestamp'], value, time.monotonic_ns(),
                             seq=info.get('publication_sequence_number'))
                inp.last_rx_ns = sampler.clock_ns
            else:
                sampler.push(j, now_ns, value)
                inp.last_rx_ns = now_ns
            inp.count += 1
            inp.last_value = value
            if value != value or value in (math.inf, -math.inf):
                inp.bad += 1

        def callback(raw, info):
            now_ns = None if sim else clock.now().nanoseconds
            try:
                one(raw, info, now_ns)
            except Exception as exc:  # noqa: B902 - a node never dies of bad data
                self._note_error(f'{topic}: {exc}')
            sub = subs[j]
            for _ in range(DRAIN_MAX):
                try:
                    with sub.handle:
                        taken = sub.handle.take_message(msg_type, True)
                except Exception as exc:  # noqa: B902 - e.g. the node shutting down
                    self._note_error(f'{topic}: {exc}')
                    break
                if taken is None:
                    break
                try:
                    one(taken[0], taken[1], now_ns)
                except Exception as exc:  # noqa: B902
                    self._note_error(f'{topic}: {exc}')
            if advance:
                try:
                    self._advance(now_ns)
                except Exception as exc:  # noqa: B902
                    self._note_error(f'sampling: {exc}')
        return callback

    def _on_clock(self, msg, info):
        """Sim time: a /clock message advances the sampling (at a tick, with ``tick_s``)."""
        try:
            t_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
            last = self._sampler.clock_ns
            if not self._tick.per_sample and last is not None and t_ns < last:
                self._advance(None)    # the samples due of the run that ends, before the reset
            if self._sampler.clock(info['source_timestamp'], t_ns,
                                   seq=info.get('publication_sequence_number'),
                                   wall_ns=time.monotonic_ns()):
                self.get_logger().warning('/clock went backwards: starting a new run')
                self._observer.reset()
                self._screen.reset()
                for inp in self._inputs:
                    inp.stamps.reset()
            if self._tick.due(clock_ns=t_ns):
                self._advance(None)
        except Exception as exc:  # noqa: B902
            self._note_error(f'/clock: {exc}')

    def _on_wall_timer(self):
        """Sim time: form samples that waited for an input that fell silent (or the tick's)."""
        try:
            wall_ns = time.monotonic_ns()
            self._sampler.touch(wall_ns)   # silence counts attended time only
            if self._tick.due(wall_ns=wall_ns):
                self._advance(None)
        except Exception as exc:  # noqa: B902
            self._note_error(f'sampling: {exc}')

    def _on_timer(self):
        """Live time: form the samples that are due."""
        try:
            self._advance(self.get_clock().now().nanoseconds)
        except Exception as exc:  # noqa: B902
            self._note_error(f'sampling: {exc}')

    def _note_sensor_event(self, ev) -> None:
        """Log a sensor becoming frozen, out of use or back (kept for /diagnostics)."""
        topic = self.resolve_topic_name(ev.topic)
        text = ev.text.replace(ev.topic, topic)
        if ev.kind in ('frozen', 'out'):
            self.get_logger().warning(f'{text} (t = {round_time(ev.t_s, self._rate_hz):g} s)')
        else:
            self.get_logger().info(f'{text} (t = {round_time(ev.t_s, self._rate_hz):g} s)')
        self._sensor_events = (self._sensor_events + [(ev.t_s, text)])[-20:]

    def _note_error(self, text: str) -> None:
        self._n_errors += 1
        self._last_error = text
        self.get_logger().error(text, throttle_duration_sec=5.0)

    # ------------------------------------------------------------------ samples
    def _advance(self, now_ns) -> None:
        """Form the due samples, screen them, run the observer, publish the estimates.

        The samples due at one call (those of one tick, ``tick_s``; one with
        ``tick_s`` 0, more when a replay or a busy executor delivered them
        together) go through the screen's and the observer's array path as
        one block: the same floats as one at a time (the state carries over),
        at a fraction of the cost per sample.
        """
        sampler = self._sampler
        wall_ns = time.monotonic_ns()
        due = sampler.ready(now_ns, wall_ns)
        self._tick.formed(sampler.clock_ns if self._sim else now_ns, wall_ns)
        if not due:
            return
        start_ns = sampler.start_ns
        t = np.array([(t_ns - start_ns) * 1e-9 for t_ns, _ in due])  # as the review forms it
        clean, sensors_out, reasons, events = self._screen.run(
            t, np.array([values for _, values in due], dtype=float))
        for j, inp in enumerate(self._inputs):
            for r in reasons[:, j][reasons[:, j] != OK].tolist():
                inp.masked[r] += 1
                inp.window[r] += 1
        for ev in events:
            self._note_sensor_event(ev)
        est = self._observer.run(RigSeries(t, clean, start_ns), sensors_out=sensors_out)
        n = len(t)
        self._n_samples += n
        self._samples_window += n
        self._valid_now = bool(est.valid[-1])
        self._n_valid += int(np.count_nonzero(est.valid))
        labels = self._observer.labels
        for k in range(n):
            self._pub.publish(estimates_message(labels, est.values[k], float(t[k]),
                                                bool(est.valid[k]), start_ns * 1e-9))

    # ------------------------------------------------------------------ health
    def _publish_diagnostics(self) -> None:
        """One status per input topic and one for the observer, on /diagnostics."""
        try:
            now = self.get_clock().now()
            self._now_ns = now.nanoseconds
            out = [status_from_record(rec) for rec in self._updater.run()]
            self._samples_window = 0
            self._diag_pub.publish(diagnostic_array(now.to_msg(), out))
        except Exception as exc:  # noqa: B902
            self._note_error(f'diagnostics: {exc}')

    def _qos_of(self, j: int, topic: str, inp) -> str:
        """Return the QoS problem of an input that delivers nothing ('' for one that does).

        Only a silent input (none received, or stale) is looked up in the ROS
        graph (about 0.8 ms a topic here), so a monitor receiving every input
        pays nothing for the check.
        """
        age_s = None if inp.last_rx_ns is None else (self._now_ns - inp.last_rx_ns) * 1e-9
        if age_s is None or age_s > self._p['stale_timeout_s']:
            return self._check_qos(j, topic)
        if self._qos_seen[j]:
            self.get_logger().info(f'{topic}: receiving now')
            self._qos_seen[j] = ''
        return ''

    def _check_qos(self, j: int, topic: str) -> str:
        """Return the QoS problem of input ``j`` (ROS graph); log it when it appears or ends."""
        problem = qos_problem(topic, self.get_publishers_info_by_topic(topic), self._input_qos,
                              'input_best_effort')
        if problem.startswith('no publisher') and time.monotonic() - self._t0 < 5.0:
            return problem   # discovery takes up to ~3 s: logged only once that has passed
        if problem != self._qos_seen[j]:
            if problem:
                self.get_logger().warning(f'{topic}: {problem}')
            elif self._qos_seen[j]:
                self.get_logger().info(f'{topic}: a compatible publisher is there now')
            self._qos_seen[j] = problem
        return problem

    def _input_task(self, j: int):
        """Return the status task of input ``j`` (:func:`packoff_monitor.health.input_status`)."""
        def task(name):
            inp = self._inputs[j]
            screen = self._screen
            smp = self._sampler
            topic = self.resolve_topic_name(inp.topic)
            n_a = self._well.n_annulus
            i = j - (screen.n_channels - n_a)          # annulus sensor index (0-based) or < 0
            out_of_use = i >= 0 and bool(screen.sensors_out >> i & 1)
            dup = inp.stamps.duplicates - inp.stamps_seen[0]
            back = inp.stamps.backwards - inp.stamps_seen[1]
            h = InputHealth(
                topic=topic, messages=inp.count, bad_values=inp.bad,
                last_value=inp.last_value,
                age_s=(None if inp.last_rx_ns is None
                       else (self._now_ns - inp.last_rx_ns) * 1e-9),
                stale_timeout_s=self._p['stale_timeout_s'],
                masked={REASONS[r]: inp.masked[r] for r in (IMPLAUSIBLE, SPIKE, FROZEN)},
                window={REASONS[r]: inp.window[r] for r in (IMPLAUSIBLE, SPIKE, FROZEN)},
                reason=REASONS[screen.reasons[j]] if screen.reasons[j] != OK else 'ok',
                out_of_use=out_of_use,
                out_what=('diagnosis suspended' if i == 0 else
                          f'annulus segments {i} and {i + 1} monitored as one'),
                frozen_s=screen.config.frozen_s, new_duplicates=dup, new_backwards=back,
                counters=(('held_samples', smp.held[j]), ('late_messages', smp.late[j]),
                          ('lost_messages', smp.lost[j]),
                          ('duplicate_stamps', inp.stamps.duplicates),
                          ('out_of_order_stamps', inp.stamps.backwards)),
                qos_problem=self._qos_of(j, topic, inp))
            inp.window = [0] * len(REASONS)
            rec = input_status(name, self._hardware_id, h)
            if 'header stamp' in rec.message:   # reported: count anew from here
                inp.stamps_seen = (inp.stamps.duplicates, inp.stamps.backwards)
            return rec
        return task

    def _observer_task(self, name):
        """Return the observer's status (:func:`packoff_monitor.health.observer_status`)."""
        smp = self._sampler
        sensors_out = self._screen.sensors_out
        merged = [g for g in merged_groups(self._well.n_annulus, sensors_out) if len(g) > 1]
        late = sum(smp.late)
        errors, self._n_errors = self._n_errors, 0
        h = ObserverHealth(
            samples=self._n_samples, valid_samples=self._n_valid,
            sample_rate_hz=self._samples_window / self._p['diagnostics_period_s'],
            valid_now=self._valid_now, sensors_out_text=sensors_text(sensors_out),
            sensor_1_out=bool(sensors_out & 1),
            merged_text=', '.join(f'{g[0]}-{g[-1]}' for g in merged),
            lost_messages=smp.lost_total, late_messages=late, errors=errors,
            last_error=self._last_error,
            values=(('samples', self._n_samples), ('valid_samples', self._n_valid),
                    ('sample_rate_hz', self._samples_window / self._p['diagnostics_period_s']),
                    ('time_mode', 'sim' if self._sim else 'live'),
                    ('start_time_s', None if smp.start_ns is None else smp.start_ns * 1e-9),
                    ('annulus_sensors_out', sensors_text(sensors_out)),
                    ('held_samples', smp.held_samples), ('late_messages', late),
                    ('lost_messages', smp.lost_total),
                    ('last_sensor_event', self._sensor_events[-1][1] if self._sensor_events
                     else '')))
        return observer_status(name, self._hardware_id, h)


def main(args=None) -> int:
    """Run the observer node (``ros2 run packoff_monitor observer``)."""
    return run_node(ObserverNode, args, 'observer', OBSERVER,
                    'The observer node: subscribes to the rig topics (docs/interface.md), runs '
                    'the adaptive observer\nand publishes packoff/estimates; input health on '
                    '/diagnostics.')
