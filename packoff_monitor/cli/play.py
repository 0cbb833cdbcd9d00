r"""``play``: publish a recorded bag's topics (and ``/clock``) for replay through the nodes.

::

    python -m packoff_monitor play BAG [--rate 20] [--clock] [--start S] \\
           [--remap FROM:=TO] [--wait-subscribers N] [--wait-s 10]

The stand-in for ``ros2 bag play --clock`` where rosbag2 is not installed.
Messages go out as their raw CDR bytes through a publisher of the bag's type
(reliable, ``--queue-depth``), in log-time order, paced to ``--rate`` times the
recorded speed. With ``--clock``, a ``rosgraph_msgs/Clock`` equal to a
message's log time is published just before the first message of each log
time, so that nodes run with ``use_sim_time`` see every message at its
recorded time (this is what lets the observer form the offline review's
samples; see :mod:`packoff_monitor.ros.sampling`); after the last message the
clock is moved on by ``--tail-s`` so that the last samples are formed.

Delivery (with ``--clock``): a node that cannot follow the chosen rate falls
behind, and a reliable topic that fell behind is repaired topic by topic, so
one topic may arrive seconds after a later ``/clock``, and its pending
messages are lost if the player exits first. Before it exits the player
therefore waits, at most ``--ack-timeout-s``, until every subscriber has
acknowledged every message (and warns if one did not), so that the observer
gets the whole bag and forms exactly the offline review's samples
(:mod:`packoff_monitor.ros.sampling`). With ``--max-lead-s S`` (> 0) the
player also never publishes a clock more than S s of bag time beyond what
every subscriber has acknowledged, and plays on at the rate from there:
flow control, at the cost of a DDS acknowledgement round (up to a heartbeat
period) every S s of bag time.

With ``--wait-subscribers N``, playing starts only once every rig input topic
of the bag (or each ``--wait-topic``), and ``/clock``, has at least N matched
subscriptions, or fails after ``--wait-s``. Exits 0 at the end of the bag.
"""

import argparse
import importlib
import math
import sys
import time

from packoff_monitor.cli.common import fail, invocation, parse_remaps
from packoff_monitor.errors import BagError, PackoffError
from packoff_monitor.rig import channels

CLOCK_TOPIC = '/clock'


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    p = argparse.ArgumentParser(
        prog=invocation('play'),
        description="Publish a bag's topics (and /clock) at a chosen rate.")
    p.add_argument('bag', metavar='BAG', help='rosbag2 bag directory (or .mcap file)')
    p.add_argument('--rate', type=float, default=1.0,
                   help='speed factor against the recorded time, 0.01-100 (default 1)')
    p.add_argument('--clock', action='store_true',
                   help='publish /clock (rosgraph_msgs/Clock) with the log times')
    p.add_argument('--start', type=float, default=0.0, metavar='S',
                   help="start S seconds after the bag's first message (default 0)")
    p.add_argument('--tail-s', type=float, default=12.0, metavar='S',
                   help='with --clock: move the clock on by S s after the last message, so '
                        'that the observer forms its last samples (default 12)')
    p.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                   help="publish the bag's topic FROM as TO (repeatable)")
    p.add_argument('--wait-subscribers', type=int, default=0, metavar='N',
                   help='wait until each rig topic (and /clock) has N subscribers (default 0)')
    p.add_argument('--wait-topic', action='append', default=[], metavar='TOPIC',
                   help='with --wait-subscribers: wait on this bag topic (repeatable) instead '
                        'of every rig topic')
    p.add_argument('--wait-s', type=float, default=10.0, metavar='S',
                   help='give up waiting for subscribers after S s (default 10)')
    p.add_argument('--queue-depth', type=int, default=10000, metavar='N',
                   help='history depth of each publisher: how far a slow subscriber may lag '
                        'without losing messages (default 10000)')
    p.add_argument('--max-lead-s', type=float, default=0.0, metavar='S',
                   help='with --clock: never publish a clock more than S s of bag time beyond '
                        'what every subscriber acknowledged (default 0: no flow control)')
    p.add_argument('--ack-timeout-s', type=float, default=120.0, metavar='S',
                   help='wait at most S s for subscribers to acknowledge, while playing and '
                        'at the end (default 120)')
    p.add_argument('--quiet', action='store_true', help='no summary line')
    return p


def message_class(msgtype: str):
    """Return the rclpy message class of ``pkg/msg/Name``; BagError if not installed."""
    parts = msgtype.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise BagError(f'message type {msgtype!r} is not of the form pkg/msg/Name')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError):
        raise BagError(f'message type {msgtype} is not installed') from None


def _absolute(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def _check_args(args) -> None:
    if not (math.isfinite(args.rate) and 0.01 <= args.rate <= 100.0):
        raise PackoffError(f'--rate {args.rate:g}: must lie in 0.01-100')
    if not (math.isfinite(args.start) and args.start >= 0.0):
        raise PackoffError(f'--start {args.start:g}: must be >= 0')
    if not (math.isfinite(args.tail_s) and args.tail_s >= 0.0):
        raise PackoffError(f'--tail-s {args.tail_s:g}: must be >= 0')
    if not 1 <= args.queue_depth <= 10_000_000:
        raise PackoffError('--queue-depth must lie in 1-10000000')
    if args.wait_subscribers < 0:
        raise PackoffError('--wait-subscribers must be >= 0')
    if not (math.isfinite(args.wait_s) and args.wait_s > 0.0):
        raise PackoffError('--wait-s must be > 0')
    if not (math.isfinite(args.max_lead_s) and args.max_lead_s >= 0.0):
        raise PackoffError(f'--max-lead-s {args.max_lead_s:g}: must be >= 0')
    if not (math.isfinite(args.ack_timeout_s) and args.ack_timeout_s > 0.0):
        raise PackoffError(f'--ack-timeout-s {args.ack_timeout_s:g}: must be > 0')


class Player:
    """Publishers of a bag's topics on one node, and the pacing loop."""

    def __init__(self, node, topics: dict, remap: dict, clock: bool, depth: int = 10000):
        """Create one publisher per topic (``topics``: bag topic -> type)."""
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self.node = node
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self.publishers = {}
        for topic, msgtype in topics.items():
            if clock and topic == CLOCK_TOPIC:
                continue   # the bag's own clock is replaced by the log times
            out = remap.get(topic, topic)
            self.publishers[topic] = node.create_publisher(message_class(msgtype), out, qos)
        self.clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, qos) if clock else None
        self._clock_cls = Clock

    def publish_clock(self, t_ns: int) -> None:
        """Publish ``/clock`` = ``t_ns``."""
        msg = self._clock_cls()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self.clock_pub.publish(msg)

    def wait_for_subscribers(self, topics, n: int, deadline_s: float) -> None:
        """Wait until each of ``topics`` (bag names) and /clock has ``n`` subscribers."""
        import rclpy

        pubs = [self.publishers[t] for t in topics if t in self.publishers]
        if self.clock_pub is not None:
            pubs.append(self.clock_pub)
        end = time.monotonic() + deadline_s
        while True:
            missing = [p.topic_name for p in pubs if p.get_subscription_count() < n]
            if not missing:
                return
            if not rclpy.ok():
                raise KeyboardInterrupt   # a signal while waiting: a requested stop
            if time.monotonic() > end:
                raise PackoffError(f'{missing[0]} has fewer than {n} subscriber(s) after '
                                   f'{deadline_s:g} s (--wait-s)')
            time.sleep(0.01)

    def wait_acked(self, timeout_s: float) -> bool:
        """Wait (bounded) until reliable subscribers acknowledged everything sent.

        Returns False if some subscriber had not acknowledged after ``timeout_s``.
        """
        import rclpy
        from rclpy.duration import Duration

        pubs = list(self.publishers.values())
        if self.clock_pub is not None:
            pubs.append(self.clock_pub)
        end = time.monotonic() + timeout_s
        for p in pubs:
            while True:
                left = end - time.monotonic()
                if left <= 0.0:
                    return False
                if p.wait_for_all_acked(Duration(nanoseconds=int(min(left, 0.5) * 1e9))):
                    break
                if not rclpy.ok():
                    raise KeyboardInterrupt
        return True


def play(args) -> dict:
    """Play ``args.bag``; return a summary (messages, sim and wall seconds)."""
    from packoff_monitor.bag.read import bag_start_ns, bag_topics, iter_raw
    import rclpy

    topics = bag_topics(args.bag)
    remap = {_absolute(k): v for k, v in parse_remaps(args.remap).items()}
    for src in remap:
        if src not in topics:
            raise PackoffError(f'--remap: topic {src} is not in {args.bag}')
    start_ns = bag_start_ns(args.bag)
    first_ns = start_ns + int(round(args.start * 1e9))
    rig_topics = [t for t in (_absolute(c.topic) for c in channels(64)) if t in topics]
    node = rclpy.create_node('packoff_play', start_parameter_services=False)
    try:
        player = Player(node, topics, remap, args.clock, args.queue_depth)
        if args.wait_subscribers:
            wait_on = [_absolute(t) for t in args.wait_topic] or rig_topics
            for t in wait_on:
                if t not in topics:
                    raise PackoffError(f'--wait-topic: topic {t} is not in {args.bag}')
            player.wait_for_subscribers(wait_on, args.wait_subscribers, args.wait_s)
        rate = args.rate
        n = 0
        last_clock = None
        last_ns = first_ns
        wall0 = None
        behind_s = 0.0
        waited_s = 0.0
        ack_timeouts = 0
        lead_ns = int(round(args.max_lead_s * 1e9)) if player.clock_pub is not None else 0
        acked_ns = None   # every message logged at or before this was acknowledged
        pubs = player.publishers
        for topic, _, t_ns, raw in iter_raw(args.bag):
            if t_ns < first_ns or topic not in pubs:
                continue
            if wall0 is None:
                wall0 = time.monotonic()
            due = wall0 + (t_ns - first_ns) * 1e-9 / rate
            now = time.monotonic()
            if due > now:
                time.sleep(due - now)
            else:
                behind_s = max(behind_s, now - due)
            if not rclpy.ok():
                raise KeyboardInterrupt
            if player.clock_pub is not None and (last_clock is None or t_ns > last_clock):
                if not rclpy.ok():
                    raise KeyboardInterrupt
                if lead_ns and last_clock is not None and t_ns - (acked_ns or first_ns) > lead_ns:
                    # Flow control: the subscribers have everything up to last_clock first.
                    t_wait = time.monotonic()
                    if not player.wait_acked(args.ack_timeout_s):
                        ack_timeouts += 1
                    acked_ns = last_clock
                    dt = time.monotonic() - t_wait
                    waited_s += dt
                    wall0 += dt   # play on at the rate from here, no catching up
                player.publish_clock(t_ns)
                last_clock = t_ns
            try:
                pubs[topic].publish(raw)
            except Exception:  # noqa: B902 - RCLError once a signal shut the context down
                if not rclpy.ok():
                    raise KeyboardInterrupt from None
                raise
            n += 1
            last_ns = t_ns
        wall = 0.0 if wall0 is None else time.monotonic() - wall0 + waited_s
        if player.clock_pub is not None and args.tail_s > 0:
            if not player.wait_acked(args.ack_timeout_s):
                ack_timeouts += 1
            steps = max(1, int(math.ceil(args.tail_s * 10)))
            for i in range(1, steps + 1):
                time.sleep(0.1 / rate)
                player.publish_clock(last_ns + int(round(args.tail_s * 1e9 * i / steps)))
        if not player.wait_acked(args.ack_timeout_s):
            ack_timeouts += 1
        return {'messages': n, 'sim_s': (last_ns - first_ns) * 1e-9, 'wall_s': wall,
                'behind_s': behind_s, 'waited_s': waited_s, 'ack_timeouts': ack_timeouts}
    finally:
        node.destroy_node()


def _stopped(args) -> int:
    """Say that a signal stopped the replay; return exit code 0."""
    if not args.quiet:
        print('play: stopped by a signal', file=sys.stderr)
    return 0


def main(argv=None) -> int:
    """Run ``play``; return the exit code."""
    args = build_parser().parse_args(argv)
    try:
        _check_args(args)
        parse_remaps(args.remap)
        import rclpy
        from rclpy.executors import ExternalShutdownException
    except PackoffError as exc:
        return fail(exc, 'play')
    rclpy.init(args=[])
    try:
        summary = play(args)
    except PackoffError as exc:
        return fail(exc, 'play')
    except (KeyboardInterrupt, ExternalShutdownException):
        # Ctrl-C or SIGTERM (systemd, a launch file): a requested stop, not a failure.
        return _stopped(args)
    except Exception:  # noqa: B902 - see below
        # A signal shuts the context down; an rcl call in flight then raises RCLError
        # ("context is invalid"). That is the same requested stop; anything else is not.
        if rclpy.ok():
            raise
        return _stopped(args)
    finally:
        rclpy.try_shutdown()
    if not args.quiet:
        speed = summary['sim_s'] / summary['wall_s'] if summary['wall_s'] > 0 else math.nan
        print(f'play: {summary["messages"]} messages, {summary["sim_s"]:.1f} s of the bag in '
              f'{summary["wall_s"]:.1f} s ({speed:.1f}x), at most '
              f'{summary["behind_s"]:.2f} s behind, {summary["waited_s"]:.1f} s waiting for '
              f'subscribers', file=sys.stderr)
    if summary['ack_timeouts']:
        print(f'play: warning: {summary["ack_timeouts"]} time(s) a subscriber did not '
              f'acknowledge within --ack-timeout-s {args.ack_timeout_s:g}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
