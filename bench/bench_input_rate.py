r"""Benchmark: every rig input topic at 1 kHz into the observer and detector, live.

Run from the repo root::

    .venv/bin/python bench/bench_input_rate.py [--seconds 60] [--rate-hz 1000] \\
        [--publishers 1] [--json OUT]

A rig whose sensors publish far faster than the observer samples (10 Hz):
``--publishers`` processes share the 7 + N_a input topics of the paper well
(11 for its four annulus sensors; no MPD set point) and publish each of them at ``--rate-hz``
in live time (no sim time) for ``--seconds``, the values being a fault-free
simulated series held for a 10 Hz period. The observer (``sample_rate_hz``
10) and the detector (a baseline learned offline) run as real processes over
real DDS. The bench reports

* the messages/s the publishers achieved, against ``(7 + N_a) x rate``;
* the messages the observer received (the ``messages`` count of its
  ``/diagnostics`` input statuses), in total and per second;
* the samples the observer formed per second (10 expected), and the
  estimates the detector processed;
* latency from the last message published before a sample instant, and from
  the sample instant, to the estimate's arrival (p50 / p99);
* the CPU share of each process (``utime + stime`` of ``/proc/PID/stat``
  over the measuring window; 1.0 = one core) and the nodes' RSS.

The first 5 s are a run-in and not measured.
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time


import numpy as np
from packoff_monitor.bag.series import read_rig_series
from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
from packoff_monitor.core.pipeline import diagnose
from packoff_monitor.rig import channels
from packoff_monitor.well import load_well
from packoff_testbed import node_harness as harness
from packoff_testbed.bench_support import make_bag, pct, proc_status

REPO = harness.REPO
WELL = REPO / 'bags' / 'paper_well.yaml'
RUN_IN_S = 5.0
START_S = 700.0       # rows published from here on (after the baseline interval)
TICK = os.sysconf('SC_CLK_TCK')


def cpu_s(pid: int) -> float:
    """Return utime + stime of ``pid`` in seconds."""
    with open(f'/proc/{pid}/stat', encoding='ascii') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


# ---------------------------------------------------------------- publisher process
def publish_worker(args) -> int:
    """Publish ``args.topics`` (column indices) at ``args.rate_hz`` from ``args.t0``."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float64

    from packoff_monitor.rig import channels, FLUID_PRESSURE

    rows = np.load(args.rows)
    cols = [int(c) for c in args.topics.split(',')]
    chans = channels(rows.shape[1] - 8)
    rclpy.init(args=[])
    node = rclpy.create_node(f'packoff_rig_{cols[0]}', start_parameter_services=False)
    qos = QoSProfile(depth=1000, reliability=(ReliabilityPolicy.BEST_EFFORT if args.best_effort
                                              else ReliabilityPolicy.RELIABLE))
    pubs, msgs, pressure = [], [], []
    for j in cols:
        is_p = chans[j].msgtype == FLUID_PRESSURE
        pubs.append(node.create_publisher(FluidPressure if is_p else Float64,
                                          chans[j].topic, qos))
        msgs.append(FluidPressure() if is_p else Float64())
        pressure.append(is_p)
    while any(p.get_subscription_count() < 1 for p in pubs):
        if time.monotonic() > args.t0:
            print(json.dumps({'error': 'no subscriber before the start'}), flush=True)
            return 1
        time.sleep(0.01)
    n_ticks = int(round(args.seconds * args.rate_hz))
    hold = max(1, int(round(args.rate_hz / 10.0)))
    ticks = np.zeros(n_ticks)
    period = 1.0 / args.rate_hz
    sent = 0
    late = 0
    while time.monotonic() < args.t0:
        time.sleep(0.001)
    c0, w0 = cpu_s(os.getpid()), time.monotonic()
    for k in range(n_ticks):
        due = args.t0 + k * period
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        elif now - due > period:
            late += 1
        row = rows[(k // hold) % len(rows)]
        for j, p, m, is_p in zip(cols, pubs, msgs, pressure):
            if is_p:
                m.fluid_pressure = float(row[j])
            else:
                m.data = float(row[j])
            p.publish(m)
        sent += len(pubs)
        ticks[k] = time.monotonic()
    wall = time.monotonic() - w0
    cpu = cpu_s(os.getpid()) - c0
    np.save(args.out, ticks)
    time.sleep(1.0)
    print(json.dumps({'sent': sent, 'wall_s': wall, 'cpu_s': cpu, 'late_ticks': late,
                      'topics': len(pubs)}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# ---------------------------------------------------------------- the bench
def prepare(tmp: Path, seconds: float) -> tuple:
    """Return calibration, baseline and the rows to publish (a fault-free series)."""
    cal = tmp / 'cal.yaml'
    subprocess.run([sys.executable, '-m', 'packoff_monitor', 'calibrate',
                    str(REPO / 'bags' / 'calibration_sweep'), '--well', str(WELL),
                    '--out', str(cal), '--no-plot'], cwd=REPO, check=True,
                   capture_output=True, env=harness.node_env(0))
    bag = tmp / 'nominal'
    make_bag(bag, (START_S + seconds + 60.0) / 3600.0)
    well = load_well(WELL)
    series = read_rig_series(bag, well.n_annulus)
    diag = diagnose(series, HydraulicsModel(well, Calibration.load(cal)),
                    baseline_interval_s=(100.0, START_S))
    baseline = tmp / 'baseline.yaml'
    diag.baseline.save(baseline)
    rows = tmp / 'rows.npy'
    np.save(rows, series.matrix[int(START_S * 10):])
    return cal, baseline, rows, well.n_annulus


def run(tmp: Path, seconds: float, rate_hz: float, n_pub: int, domain: int,
        best_effort: bool = False) -> dict:
    """Start the nodes and the publishers; measure; return the figures."""
    cal, baseline, rows, n_a = prepare(tmp, seconds)
    # Every rig input but the MPD set point (the paper well has no MPD system).
    inputs = [j for j, c in enumerate(channels(n_a)) if c.key != 'mpd_setpoint_pa']
    n_topics = len(inputs)
    params = harness.write_params(tmp / 'live.yaml', {
        'well_file': str(WELL), 'calibration_file': str(cal), 'baseline_file': str(baseline),
        'event_log_file': '', 'input_best_effort': best_effort})
    w = harness.Watcher(domain)
    w.watch_estimates()
    nodes = {n: harness.start(n, ['--ros-args', '--params-file', params], domain_id=domain,
                              log_path=tmp / f'{n}.log') for n in ('observer', 'detector')}
    pubs = []
    obs_trace, det_trace = [], []   # (arrival, messages, samples), (arrival, estimates)

    def on_diagnostics(msg):
        now = time.monotonic()
        vals = {st.name: harness.status_values(st) for st in msg.status}
        if 'packoff_monitor/observer' in vals:
            n = sum(int(v['messages']) for k, v in vals.items()
                    if k.startswith('packoff_monitor/observer/input'))
            obs_trace.append((now, n, int(vals['packoff_monitor/observer']['samples'])))
        if 'packoff_monitor/detector/estimates' in vals:
            det_trace.append((now, int(vals['packoff_monitor/detector/estimates']['estimates'])))

    from diagnostic_msgs.msg import DiagnosticArray
    w.node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)

    def counters():
        w.diagnostics.clear()
        return {'t': time.monotonic(), 'cpu': {k: cpu_s(p.pid) for k, p in nodes.items()}}

    def fresh(trace, n=1):
        k = len(trace)
        w.spin_until(lambda: len(trace) >= k + n, 3.0)

    try:
        if not w.spin_until(lambda: len({s.name for s in w.diagnostics}) >= n_topics + 2,
                            60.0, list(nodes.values())):
            raise SystemExit('nodes did not come up')
        t0 = time.monotonic() + 10.0
        groups = [inputs[i::n_pub] for i in range(n_pub)]
        for i, g in enumerate(groups):
            cmd = [sys.executable, str(Path(__file__).resolve()), '--publish-worker',
                   '--rows', rows, '--topics', ','.join(map(str, g)), '--rate-hz', rate_hz,
                   '--seconds', seconds, '--t0', t0, '--out', tmp / f'ticks_{i}.npy']
            cmd += ['--best-effort'] if best_effort else []
            pubs.append(subprocess.Popen([str(c) for c in cmd], cwd=str(REPO),
                                         env=harness.node_env(domain), stdout=subprocess.PIPE,
                                         stderr=open(tmp / f'pub_{i}.log', 'w'), text=True))
        w.spin_until(lambda: time.monotonic() >= t0 + RUN_IN_S, t0 + RUN_IN_S + 5.0
                     - time.monotonic())
        a = counters()
        pub_cpu_a = [cpu_s(p.pid) for p in pubs]
        t_end = t0 + seconds
        w.spin_until(lambda: time.monotonic() >= t_end - 0.5, t_end - time.monotonic() + 5)
        b = counters()
        pub_cpu_b = [cpu_s(p.pid) for p in pubs if p.poll() is None]
        rss = {k: proc_status(p.pid) for k, p in nodes.items()}
        w.spin_until(lambda: all(p.poll() is not None for p in pubs), 30.0)
        # The observer may still hold a backlog: count until it stops growing.
        drained = None
        fresh(obs_trace)
        while time.monotonic() - t_end < 60.0:
            last = obs_trace[-1][1]
            fresh(obs_trace)
            if obs_trace[-1][1] == last:
                break
            drained = obs_trace[-1][0] - t_end
        fresh(det_trace, 2)
    finally:
        for p in pubs:
            if p.poll() is None:
                p.kill()
        for p in nodes.values():
            harness.stop(p)
    reports = []
    for p in pubs:
        out = p.stdout.read().strip().splitlines()
        reports.append(json.loads(out[-1]) if out else {'error': 'no report'})
    if any('error' in r for r in reports):
        w.close()
        raise SystemExit(f'publisher failed: {reports}')
    ticks = np.maximum.reduce([np.load(tmp / f'ticks_{i}.npy') for i in range(n_pub)])
    # Latency: sample instant (ROS time = system time in live mode) on the monotonic clock.
    off = time.time() - time.monotonic()
    from_msg, from_instant = [], []
    for t_rx, m in w.estimates:
        if not a['t'] <= t_rx <= b['t']:
            continue
        t_inst = m.data[-1] + m.data[-3] - off
        i = int(np.searchsorted(ticks, t_inst)) - 1
        if i >= 0:
            from_msg.append(t_rx - ticks[i])
            from_instant.append(t_rx - t_inst)
    w.close()
    dt = b['t'] - a['t']

    def rate(trace, col):
        inside = [e for e in trace if a['t'] <= e[0] <= b['t']]
        if len(inside) < 2:
            return float('nan')
        return (inside[-1][col] - inside[0][col]) / (inside[-1][0] - inside[0][0])
    sent = sum(r['sent'] for r in reports)
    pub_wall = max(r['wall_s'] for r in reports)
    return {
        'seconds': seconds, 'rate_hz': rate_hz, 'publishers': n_pub, 'topics': n_topics,
        'target_msgs_s': n_topics * rate_hz,
        'published': sent, 'published_msgs_s': sent / pub_wall,
        'late_ticks': sum(r['late_ticks'] for r in reports),
        'received': obs_trace[-1][1], 'received_fraction': obs_trace[-1][1] / sent,
        'received_msgs_s': rate(obs_trace, 1), 'samples_s': rate(obs_trace, 2),
        'estimates_s': rate(det_trace, 1), 'estimates': det_trace[-1][1],
        'samples': obs_trace[-1][2],
        'received_trace': [(round(e[0] - t0, 2), e[1]) for e in obs_trace],
        'latency_from_msg_s': from_msg, 'latency_from_instant_s': from_instant,
        'cpu_share': {k: (b['cpu'][k] - a['cpu'][k]) / dt for k in nodes},
        'publisher_cpu_share': [(y - x) / dt for x, y in zip(pub_cpu_a, pub_cpu_b)],
        'publisher_cpu_per_wall': [r['cpu_s'] / r['wall_s'] for r in reports],
        'rss': rss, 'window_s': dt, 'backlog_drained_s': drained,
    }


def main(argv=None) -> int:
    """Run the benchmark and print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=60.0, help='publishing time (default 60)')
    ap.add_argument('--rate-hz', type=float, default=1000.0,
                    help='rate of every input topic (default 1000)')
    ap.add_argument('--publishers', type=int, default=1,
                    help='publisher processes sharing the topics (default 1)')
    ap.add_argument('--best-effort', action='store_true',
                    help='best-effort inputs (publishers, and input_best_effort of the observer)')
    ap.add_argument('--domain', type=int, default=None, help='ROS_DOMAIN_ID (default: claim one)')
    ap.add_argument('--json', metavar='OUT', help='also write the figures here')
    ap.add_argument('--publish-worker', action='store_true', help=argparse.SUPPRESS)
    ap.add_argument('--rows', help=argparse.SUPPRESS)
    ap.add_argument('--topics', help=argparse.SUPPRESS)
    ap.add_argument('--t0', type=float, help=argparse.SUPPRESS)
    ap.add_argument('--out', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.publish_worker:
        return publish_worker(args)
    if args.seconds < 2 * RUN_IN_S:
        ap.error(f'--seconds must be at least {2 * RUN_IN_S:g}')
    domain = args.domain
    if domain is None:
        domain, _lock = harness.claim_domain()
    with tempfile.TemporaryDirectory(prefix='packoff_rate_') as d:
        print(f'preparing; then {args.publishers} publisher process(es), every input topic at '
              f'{args.rate_hz:g} Hz for {args.seconds:g} s (ROS domain {domain}) ...',
              flush=True)
        r = run(Path(d), args.seconds, args.rate_hz, args.publishers, domain, args.best_effort)
    r['best_effort'] = args.best_effort
    print(f'inputs: {r["topics"]} topics x {r["rate_hz"]:g} Hz = {r["target_msgs_s"]:.0f} '
          f'messages/s asked, {"best effort" if r["best_effort"] else "reliable"}; measured '
          f'over {r["window_s"]:.1f} s after a {RUN_IN_S:g} s run-in')
    print(f'  publishers ({r["publishers"]}): {r["published_msgs_s"]:.0f} messages/s '
          f'({r["published"]} sent, {r["late_ticks"]} ticks more than a period late), CPU '
          + ', '.join(f'{c:.2f}' for c in r['publisher_cpu_per_wall']) + ' core')
    print(f'  observer received: {r["received_msgs_s"]:.0f} messages/s; in all {r["received"]} '
          f'of {r["published"]} ({100 * r["received_fraction"]:.1f} %)')
    if r['backlog_drained_s'] is not None:
        print(f'  the observer still took in messages {r["backlog_drained_s"]:.1f} s after the '
              f'publishers stopped (its input queues held a backlog)')
    print(f'  samples formed: {r["samples_s"]:.2f} /s (10 expected); detector processed '
          f'{r["estimates_s"]:.2f} estimates/s')
    print(f'  last message before a sample -> estimate: {pct(r["latency_from_msg_s"])}')
    print(f'  sample instant -> estimate:               {pct(r["latency_from_instant_s"])}')
    for k in ('observer', 'detector'):
        print(f'  {k}: CPU {r["cpu_share"][k]:.2f} core, RSS {r["rss"][k]["VmRSS"]:.1f} MiB '
              f'(peak {r["rss"][k]["VmHWM"]:.1f} MiB)')
    if args.json:
        out = dict(r)
        for key in ('latency_from_msg_s', 'latency_from_instant_s'):
            v = np.asarray(r[key]) * 1e3
            out[key] = ({'p50_ms': float(np.percentile(v, 50)),
                         'p99_ms': float(np.percentile(v, 99)), 'n': len(v)} if len(v) else None)
        Path(args.json).write_text(json.dumps(out, indent=1), encoding='utf-8')
    return 0


if __name__ == '__main__':
    sys.exit(main())
