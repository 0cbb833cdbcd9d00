"""What both nodes share: the main() pattern, QoS profiles, diagnostics helpers."""

import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from packoff_monitor.errors import PackoffError
from packoff_monitor.health import fmt, status_prefix
import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: diagnostic_msgs levels by name; the message constants are bytes in Python.
LEVEL = {
    'ok': DiagnosticStatus.OK,
    'warn': DiagnosticStatus.WARN,
    'error': DiagnosticStatus.ERROR,
    'stale': DiagnosticStatus.STALE,
}

#: ``packoff/alarm`` and ``packoff/location``: a late subscriber gets the current state.
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: ``/diagnostics`` as diagnostic_updater publishes it.
DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

#: ``packoff/estimates`` and ``packoff/magnitude``: every sample; deep enough that a detector
#: running behind a fast replay (up to 10^5 samples, ~3 h at 10 Hz) loses none.
STREAM_QOS = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE)


def quiet_publisher() -> PublisherEventCallbacks:
    """No QoS event handlers: each one is polled on every executor wait (high-rate topics)."""
    return PublisherEventCallbacks(use_default_callbacks=False)


def quiet_subscription() -> SubscriptionEventCallbacks:
    """No QoS event handlers on a subscription (see :func:`quiet_publisher`)."""
    return SubscriptionEventCallbacks(use_default_callbacks=False)


def level_byte(level) -> bytes:
    """Return a DiagnosticStatus level as the message wants it (bytes), from a name or int."""
    if isinstance(level, bytes):
        return level
    if isinstance(level, str):
        return LEVEL[level]
    return bytes([int(level)])


def node_status_prefix(node) -> str:
    """Prefix of a node's status names: its namespace (``well7/``), '' at the root."""
    return status_prefix(node.get_namespace())


# ---------------------------------------------------------------------- QoS of the inputs
def _policy_name(policy) -> str:
    return getattr(policy, 'name', str(policy)).lower().replace('_', ' ')


def qos_problem(topic: str, publishers, subscription_qos, parameter: str) -> str:
    """Why no publisher of ``topic`` can deliver to a subscription of ``subscription_qos``.

    ``publishers`` is what ``Node.get_publishers_info_by_topic`` returns.
    Returns '' when at least one publisher is compatible; else a text naming
    the publishers' QoS and ``parameter``, the setting that fixes it. Checked
    from the ROS graph (cheap, at the /diagnostics period) rather than with
    QoS event handlers, which the executor polls on every wait.
    """
    if not publishers:
        return 'no publisher (check the topic name, a remapping or the namespace)'
    bad = []
    for info in publishers:
        q = info.qos_profile
        why = []
        if (subscription_qos.reliability == ReliabilityPolicy.RELIABLE
                and q.reliability == ReliabilityPolicy.BEST_EFFORT):
            why.append(f'best effort, this subscription reliable: set {parameter}: true')
        if (subscription_qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
                and q.durability == DurabilityPolicy.VOLATILE):
            why.append('volatile, this subscription transient local')
        if not why:
            return ''
        who = f'{info.node_namespace.rstrip("/")}/{info.node_name}'.lstrip('/') or '?'
        bad.append(f'publisher /{who} ({_policy_name(q.reliability)}, '
                   f'{_policy_name(q.durability)}) is incompatible: ' + '; '.join(why))
    return f'{len(bad)} incompatible QoS publisher(s): ' + ' | '.join(bad)


#: KeyValues that hold a time in s: shown rounded to the microsecond, so that a sample time
#: formed as ``(t_ns - start_ns) * 1e-9`` reads ``2400.1``, not ``2400.1000000000004``.
TIME_KEYS = frozenset({'time', 'onset_time', 'last_event_time', 'time_s', 'start_time',
                       'start_time_s'})


def _kv(key: str, text: str) -> KeyValue:
    """One KeyValue; a time (:data:`TIME_KEYS`) rounded to the microsecond."""
    if key in TIME_KEYS and text:
        try:
            text = repr(round(float(text), 6))
        except ValueError:
            pass
    return KeyValue(key=key, value=text)


def status(name: str, level, message: str, hardware_id: str, values=()) -> DiagnosticStatus:
    """One DiagnosticStatus; ``values`` are (key, value) pairs, formatted by :func:`fmt`."""
    return DiagnosticStatus(level=level_byte(level), name=name, message=message,
                            hardware_id=hardware_id,
                            values=[_kv(k, fmt(v)) for k, v in values])


def status_from_record(rec, extra=()) -> DiagnosticStatus:
    """Build a DiagnosticStatus from a :class:`packoff_monitor.alarm.Status` (+ extra pairs)."""
    values = [_kv(k, v) for k, v in rec.values]
    values += [_kv(k, fmt(v)) for k, v in extra]
    return DiagnosticStatus(level=level_byte(rec.level), name=rec.name, message=rec.message,
                            hardware_id=rec.hardware_id, values=values)


def diagnostic_array(stamp, statuses, prefix: str = '') -> DiagnosticArray:
    """Build a DiagnosticArray stamped ``stamp`` (builtin_interfaces/Time).

    ``prefix`` (:func:`node_status_prefix`) is put before each status name.
    """
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = list(statuses)
    if prefix:
        for st in msg.status:
            st.name = prefix + st.name
    return msg


def run_node(factory, args=None, prog: str = 'packoff_monitor', specs=None,
             description: str = '') -> int:
    """Run the node that ``factory()`` builds until SIGINT/SIGTERM; return the exit code.

    A node that refuses its configuration (:class:`PackoffError`) prints one
    line on stderr and the code is 2; a signal ends the node with 0 and no
    traceback. ``-h`` / ``--help`` (before ``--ros-args``) prints the
    parameters of ``specs`` with defaults, units and ranges, and returns 0.
    """
    from packoff_monitor.cli.common import invocation
    from packoff_monitor.ros.params import help_text, wants_help

    argv = sys.argv[1:] if args is None else list(args)
    if specs is not None and wants_help(argv):
        print(help_text(specs, invocation(prog), description))
        return 0
    try:
        rclpy.init(args=args)
    except Exception as exc:  # noqa: B902 - rcl argument errors have several types
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        print(f'{prog}: error: bad ROS arguments ({first})', file=sys.stderr)
        return 2
    node = None
    code = 0
    try:
        node = factory()
        rclpy.spin(node)
    except PackoffError as exc:
        print(f'{prog}: error: {exc}', file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: B902 - see below
        # SIGINT/SIGTERM shut the context down; if that lands while the executor builds
        # its wait set, rclpy raises RCLError ("context is not valid") instead of
        # ExternalShutdownException. That is the same clean stop; anything else is not.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
