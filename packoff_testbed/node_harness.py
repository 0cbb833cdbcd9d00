"""Running the nodes as processes and watching their outputs (tests, bench, demos).

Nothing here is used by the nodes themselves. Every wait has a deadline and
is a loop of ``spin_once`` on a private :class:`rclpy.context.Context`, so
that a test never sleeps to synchronise.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64, Float64MultiArray

REPO = Path(__file__).resolve().parents[1]


def claim_domain(start: int = 55, stop: int = 102):
    """Claim a ROS_DOMAIN_ID no other process of this machine holds; return (id, lock).

    Each id is an exclusive ``flock`` on ``$TMPDIR/packoff_monitor_domain_<id>.lock``,
    held until the returned file is closed (or the process ends), so that test
    sessions running at the same time never share a domain. The node processes
    :func:`start` runs on the domain inherit the lock: a node left running by a
    session that died keeps its domain claimed, so a later session does not
    share the domain with it.
    """
    import fcntl
    import tempfile

    for domain_id in range(start, stop):
        path = Path(tempfile.gettempdir()) / f'packoff_monitor_domain_{domain_id}.lock'
        fh = open(path, 'w')
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        _LOCK_OF[domain_id] = fh
        return domain_id, fh
    raise RuntimeError(f'no free ROS_DOMAIN_ID in {start}-{stop - 1}')


_CLAIMED = []
_LOCK_OF = {}       # domain id -> its lock file, for the node processes to inherit


def claim_test_domain() -> int:
    """Claim a ROS_DOMAIN_ID for the running test; :func:`release_test_domains` frees it."""
    domain_id, lock = claim_domain()
    _CLAIMED.append(lock)
    return domain_id


def release_test_domains() -> None:
    """Release every domain claimed by :func:`claim_test_domain`."""
    while _CLAIMED:
        _CLAIMED.pop().close()


def short_packoff_scenario(well) -> str:
    """Return a short scenario: fault-free 100-700 s, a 3 bar pack-off in segment 2 at 800 s."""
    return f"""\
description: one pack-off in segment 2 after a short fault-free interval
well: {well}
duration_s: 1300.0
sample_rate_hz: 10.0
seed: 7
noise: {{relative_std: 0.001, reference_s: [100.0, 700.0]}}
pump_flow_l_min: 1000.0
backpressure_pump_flow_l_min: 0.0
choke: {{opening_pct: 50.0}}
incidents:
  - {{name: pack_off_1, type: pack_off, depth_m: 1600.0, start_s: 800.0, ramp_s: 60.0,
     hold_s: 200.0, release_s: 60.0, pressure_drop_pa: 3.0e+5}}
"""


def node_env(domain_id: int, extra=None) -> dict:
    """Environment of a node process: its own ROS domain, localhost discovery."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)
    env['PYTHONPATH'] = str(REPO) + os.pathsep + env.get('PYTHONPATH', '')
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_COLORIZED_OUTPUT'] = '0'
    if extra:
        env.update(extra)
    return env


def write_params(path, values: dict) -> Path:
    """Write a ``/**: ros__parameters:`` params file with ``values``."""
    import yaml

    path = Path(path)
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': dict(values)}}),
                    encoding='utf-8')
    return path


def start(name: str, args=(), *, domain_id: int, log_path=None, extra_env=None):
    """Start ``python -m packoff_monitor NAME ARGS...``; stdout+stderr to ``log_path``."""
    cmd = [sys.executable, '-m', 'packoff_monitor', name] + [str(a) for a in args]
    out = open(log_path, 'w', encoding='utf-8') if log_path else subprocess.DEVNULL
    lock = _LOCK_OF.get(domain_id)
    keep = (lock.fileno(),) if lock is not None and not lock.closed else ()
    proc = subprocess.Popen(cmd, cwd=str(REPO), env=node_env(domain_id, extra_env),
                            stdout=out, stderr=subprocess.STDOUT, pass_fds=keep)
    proc.log_path = log_path
    return proc


def stop(proc, sig=signal.SIGINT, timeout_s: float = 10.0) -> int:
    """Send ``sig`` to a node process and wait for it (SIGKILL after ``timeout_s``)."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)
    return proc.returncode


def status_values(status) -> dict:
    """Return the KeyValues of a DiagnosticStatus as a dict."""
    return {kv.key: kv.value for kv in status.values}


def compare_events(online, offline, end_s: float, tol_s: float = 2.0) -> list:
    """Return how the nodes' events differ from the review's (empty: the same diagnosis).

    Events are tuples ``(event, t_s, incident, segment, ...)``. The raised and
    the cleared events are compared in order, the review's up to ``end_s`` (where
    the nodes stopped): the same number, incident and segment, times within ``tol_s``.
    """
    out = []
    for kind in ('raised', 'cleared'):
        a = [e for e in online if e[0] == kind]
        b = [e for e in offline if e[0] == kind and e[1] <= end_s]
        if len(a) != len(b):
            out.append(f'{len(a)} {kind} by the nodes, {len(b)} by the review')
        for x, y in zip(a, b):
            if x[2:4] != y[2:4] or abs(x[1] - y[1]) > tol_s:
                out.append(f'{kind}: nodes {x[2]} seg {x[3]} at {x[1]:.1f} s, '
                           f'review {y[2]} seg {y[3]} at {y[1]:.1f} s')
    return out


class Watcher:
    """A node in the test process that records the detector's and observer's outputs.

    Parameters
    ----------
    domain_id : int
        ROS domain of the nodes under test.
    namespace : str
        Where the outputs are (``packoff/...`` is resolved in it).
    """

    def __init__(self, domain_id: int, namespace: str = '/'):
        """Create a fresh context and node and subscribe."""
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('packoff_watcher', namespace=namespace,
                                      context=self.context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        latched = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        stream = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE)
        self.alarms = []        # (wall time, DiagnosticStatus)
        self.locations = []
        self.diagnostics = []   # DiagnosticStatus
        self.estimates = []     # (wall time, Float64MultiArray)
        self.magnitudes = []    # (wall time, float)
        n = self.node
        n.create_subscription(DiagnosticArray, 'packoff/alarm',
                              lambda m: self.alarms.extend((time.monotonic(), s)
                                                           for s in m.status), latched)
        n.create_subscription(DiagnosticArray, 'packoff/location',
                              lambda m: self.locations.extend((time.monotonic(), s)
                                                              for s in m.status), latched)
        n.create_subscription(DiagnosticArray, '/diagnostics',
                              lambda m: self.diagnostics.extend(m.status), 10)
        n.create_subscription(Float64, 'packoff/magnitude',
                              lambda m: self.magnitudes.append((time.monotonic(), m.data)),
                              stream)

    def watch_estimates(self) -> None:
        """Also record ``packoff/estimates``."""
        stream = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(
            Float64MultiArray, 'packoff/estimates',
            lambda m: self.estimates.append((time.monotonic(), m)), stream)

    def spin_until(self, predicate, timeout_s: float, procs=()) -> bool:
        """Spin until ``predicate()`` is true or ``timeout_s`` passes; False on timeout.

        Stops early (False) if one of ``procs`` exits.
        """
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate():
                return True
            if any(p.poll() is not None for p in procs):
                return bool(predicate())
            self.executor.spin_once(timeout_sec=0.05)
        return bool(predicate())

    def call(self, srv_type, name: str, timeout_s: float = 10.0):
        """Call a service (a Trigger, say) and return the response (None on timeout)."""
        client = self.node.create_client(srv_type, name)
        try:
            if not self.spin_until(client.service_is_ready, timeout_s):
                return None
            future = client.call_async(srv_type.Request())
            self.spin_until(future.done, timeout_s)
            return future.result() if future.done() else None
        finally:
            self.node.destroy_client(client)

    def events(self) -> list:
        """Return the raise/clear events seen: (event, t_s, incident, segment, onset_s)."""
        seen = []
        for _, s in self.alarms:
            v = status_values(s)
            if not v.get('last_event'):
                continue
            ev = (v['last_event'], float(v['last_event_time']))
            if seen and seen[-1][:2] == ev:
                continue
            seen.append(ev + (v['incident'], int(v['segment']) if v['segment'] else None,
                              float(v['onset_time']) if v['onset_time'] else None))
        return seen

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
