"""Benchmark of the observer and detector nodes over real DDS.

::

    python bench/bench_nodes.py [--quick]

1. **Latency at 10 Hz** (live time, as on the rig): the bench publishes the rig
   channels of a simulated bag at their recorded pace from 700 s on (a
   pack-off forms at 800 s) to nodes that use a baseline learned offline. It
   reports, from the publication of a sample's last sensor message,

   * to the observer's estimate of that sample (``packoff/estimates``),
   * to the detector's output for it (``packoff/magnitude``, published for
     every sample while a pack-off is reported),
   * to the ``packoff/alarm`` message that confirms the pack-off,

   as p50 / p99 in ms.
2. **Throughput** (sim time): the bag is played with ``play --clock`` at
   25x-100x; the rate at which the detector processes estimates while the
   player is running is what the two nodes sustain; the highest over the
   player rates is reported in samples/s and rig messages/s (7 + N_a topics
   per sample).
"""

import argparse
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import numpy as np


from packoff_monitor.bag.series import read_rig_series
from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
from packoff_monitor.core.pipeline import diagnose
from packoff_monitor.well import load_well
from packoff_testbed import node_harness as harness
from packoff_testbed.bench_support import pct

REPO = harness.REPO
RATES = (25.0, 50.0, 75.0, 100.0)
WELL = REPO / 'bags' / 'paper_well.yaml'
SCENARIO = harness.short_packoff_scenario(WELL)


def tool(*args):
    """Run a packoff_monitor command to completion."""
    proc = subprocess.run([sys.executable, '-m', 'packoff_monitor'] + [str(a) for a in args],
                          cwd=str(REPO), env=harness.node_env(0), capture_output=True,
                          text=True)
    if proc.returncode:
        raise SystemExit(proc.stderr)


def prepare(tmp: Path):
    """Calibration, the bench bag, and its baseline learned offline."""
    cal = tmp / 'cal.yaml'
    tool('calibrate', REPO / 'bags' / 'calibration_sweep', '--well', WELL, '--out', cal)
    (tmp / 'bench.scenario.yaml').write_text(SCENARIO, encoding='utf-8')
    bag = tmp / 'bench'
    tool('simulate', tmp / 'bench.scenario.yaml', '--out', bag)
    well = load_well(WELL)
    series = read_rig_series(bag, well.n_annulus)
    diag = diagnose(series, HydraulicsModel(well, Calibration.load(cal)),
                    baseline_interval_s=(100.0, 700.0))
    baseline = tmp / 'baseline.yaml'
    diag.baseline.save(baseline)
    return cal, bag, baseline, series


def bench_latency(tmp, cal, baseline, series, start_s, end_s, domain=95):
    """Publish the rig channels at 10 Hz in wall time; measure the chain's latency."""
    from packoff_monitor.rig import channels, FLUID_PRESSURE
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float64

    params = harness.write_params(tmp / 'live.yaml', {
        'well_file': str(WELL), 'calibration_file': str(cal), 'baseline_file': str(baseline)})
    w = harness.Watcher(domain)
    w.watch_estimates()
    procs = [harness.start(n, ['--ros-args', '--params-file', params], domain_id=domain,
                           log_path=tmp / f'{n}_live.log') for n in ('observer', 'detector')]
    try:
        chans = [(j, c) for j, c in enumerate(channels(series.n_annulus))
                 if c.key != 'mpd_setpoint_pa']
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        pubs = [w.node.create_publisher(FluidPressure if c.msgtype == FLUID_PRESSURE
                                        else Float64, c.topic, qos) for _, c in chans]
        ok = w.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs)
                          and w.diagnostics, 30.0, procs)
        if not ok:
            raise SystemExit('nodes did not come up')
        k0, k1 = int(start_s * 10), int(end_s * 10)
        sent = []      # wall time of each sample's last message
        t0 = time.monotonic() + 0.2
        for k in range(k0, k1):
            due = t0 + (k - k0) * 0.1
            w.spin_until(lambda: time.monotonic() >= due, 1.0)   # spin while waiting
            row = series.matrix[k]
            for (j, c), p in zip(chans, pubs):
                if c.msgtype == FLUID_PRESSURE:
                    m = FluidPressure(fluid_pressure=float(row[j]))
                    m.header.stamp = w.node.get_clock().now().to_msg()
                else:
                    m = Float64(data=float(row[j]))
                p.publish(m)
            sent.append(time.monotonic())
        w.spin_until(lambda: False, 1.0)
    finally:
        for p in procs:
            harness.stop(p)
    # The live grid is anchored at the first message received: sample k (time_s = k / 10)
    # holds the values received up to t_0 + k / 10, i.e. group k - 1 (group k arrives just
    # after that instant and forms the sample). Latency is counted from the last message of
    # the group a sample first holds, and from the sample instant (group k's arrival).

    def lags(rx_and_k):
        from_msg, from_instant = [], []
        for t_rx, k in rx_and_k:
            if 1 <= k < len(sent):
                from_msg.append(t_rx - sent[k - 1])
                from_instant.append(t_rx - sent[k])
        return from_msg, from_instant
    est = [(t, int(round(m.data[-3] * 10))) for t, m in w.estimates]
    rx = [t for t, _ in est]
    det = []
    for t_rx, _ in w.magnitudes:   # follows the estimate of the same sample, in order
        i = int(np.searchsorted(rx, t_rx)) - 1
        if 0 <= i < len(est):
            det.append((t_rx, est[i][1]))
    alarm = [(t_rx, int(round(float(harness.status_values(s)['time']) * 10)))
             for t_rx, s in w.alarms if s.level == b'\x02'][:1]
    w.close()
    return lags(est), lags(det), lags(alarm)


def bench_throughput(tmp, cal, bag, domain=96, rate=100.0, window_s=10.0):
    """Play at ``rate`` with /clock and measure the nodes' processing rate."""
    params = harness.write_params(tmp / 'sim.yaml', {
        'well_file': str(WELL), 'calibration_file': str(cal), 'use_sim_time': True,
        'baseline_learn_s': [100.0, 700.0], 'input_queue_depth': 200000})
    w = harness.Watcher(domain)
    procs = [harness.start(n, ['--ros-args', '--params-file', params], domain_id=domain,
                           log_path=tmp / f'{n}_sim.log') for n in ('observer', 'detector')]
    play = None
    try:
        if not w.spin_until(lambda: len({s.name for s in w.diagnostics}) >= 13, 30.0, procs):
            raise SystemExit('nodes did not come up')
        play = harness.start('play', [bag, '--rate', rate, '--clock', '--wait-subscribers', 1,
                                      '--queue-depth', 200000], domain_id=domain,
                             log_path=tmp / 'play.log')

        def det_time():
            for s in reversed(w.diagnostics):
                if s.name == 'packoff_monitor/detector/estimates':
                    v = harness.status_values(s).get('time_s')
                    return float(v) if v else 0.0
            return 0.0
        w.spin_until(lambda: det_time() > 50.0, 60.0)
        a_t, a_s = time.monotonic(), det_time()
        w.spin_until(lambda: time.monotonic() - a_t > window_s, window_s + 5)
        b_t, b_s = time.monotonic(), det_time()
        play_done = play.poll() is not None
    finally:
        if play is not None:
            harness.stop(play)
        for p in procs:
            harness.stop(p)
        w.close()
    speed = (b_s - a_s) / (b_t - a_t)
    return speed, play_done


def main(argv=None) -> int:
    """Run the benchmark and print the figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true', help='30 s of live data instead of 130 s')
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        print('preparing calibration, bag and baseline ...', flush=True)
        cal, bag, baseline, series = prepare(tmp)
        end = 760.0 if args.quick else 830.0
        print(f'latency: live 10 Hz, bag 700-{end:.0f} s at 1x ...', flush=True)
        est, det, alarm = bench_latency(tmp, cal, baseline, series, 700.0, end)
        rows = (('estimate', est), ('detector output', det), ('confirming alarm', alarm))
        for name, (from_msg, from_instant) in rows:
            print(f'  sensor message -> {name:17s} {pct(from_msg)}')
            print(f'  sample instant -> {name:17s} {pct(from_instant)}')
        n_topics = 7 + series.n_annulus
        best = 0.0
        for i, rate in enumerate(RATES):
            speed, done = bench_throughput(tmp, cal, bag, domain=96 - i, rate=rate)
            best = max(best, speed)
            print(f'throughput: play --clock at {rate:.0f}x: the nodes process {speed:.1f}x '
                  f'real time = {speed * 10:.0f} samples/s = {speed * 10 * n_topics:.0f} rig '
                  f'messages/s' + (' [player finished inside the window]' if done else ''),
                  flush=True)
        print(f'  highest sustained: {best * 10:.0f} samples/s = '
              f'{best * 10 * n_topics:.0f} rig messages/s ({best:.0f}x real time at 10 Hz, '
              f'{n_topics} topics)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
