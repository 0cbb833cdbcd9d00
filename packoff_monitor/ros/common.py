"""What both nodes share: the main() pattern, QoS profiles, diagnostics helpers."""

import math
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from packoff_monitor.errors import PackoffError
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


def fmt(value) -> str:
    """Format a value for a KeyValue: numbers plain, None and NaN empty."""
    if value is None:
        return ''
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return '' if math.isnan(value) else repr(value)
    return str(value)


def status(name: str, level, message: str, hardware_id: str, values=()) -> DiagnosticStatus:
    """One DiagnosticStatus; ``values`` are (key, value) pairs, formatted by :func:`fmt`."""
    return DiagnosticStatus(level=level_byte(level), name=name, message=message,
                            hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=fmt(v)) for k, v in values])


def status_from_record(rec, extra=()) -> DiagnosticStatus:
    """Build a DiagnosticStatus from a :class:`packoff_monitor.alarm.Status` (+ extra pairs)."""
    values = [KeyValue(key=k, value=v) for k, v in rec.values]
    values += [KeyValue(key=k, value=fmt(v)) for k, v in extra]
    return DiagnosticStatus(level=level_byte(rec.level), name=rec.name, message=rec.message,
                            hardware_id=rec.hardware_id, values=values)


def diagnostic_array(stamp, statuses) -> DiagnosticArray:
    """Build a DiagnosticArray stamped ``stamp`` (builtin_interfaces/Time)."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = list(statuses)
    return msg


def run_node(factory, args=None, prog: str = 'packoff_monitor') -> int:
    """Run the node that ``factory()`` builds until SIGINT/SIGTERM; return the exit code.

    A node that refuses its configuration (:class:`PackoffError`) prints one
    line on stderr and the code is 2; a signal ends the node with 0 and no
    traceback.
    """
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
