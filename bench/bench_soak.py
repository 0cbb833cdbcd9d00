r"""Soak of the observer and detector nodes: a long fault-free replay at high speed.

Run from the repo root::

    .venv/bin/python bench/bench_soak.py [--hours 24] [--rate 30] [--quick] \\
        [--keep DIR] [--every 5] [--play-arg ARG] [--json OUT] [--bag BAG]

The bag is ``bench_review``'s fault-free paper well (one simulated hour at
1000 L/min, repeated with fresh seeded noise to ``--hours``, 10 Hz, 11
topics); with ``--keep DIR`` it is written once to ``DIR`` and reused. The
baseline is learned offline from its first 40 min (the review's 300-2400 s)
and loaded by the detector; the offline review path over the whole bag gives
the reference events (raised and cleared, incident and segment).

``--bag BAG`` replays a bag of the paper well instead (e.g. the bundled
``bags/paper_packoff``, 95 min, three pack-offs): the same baseline interval,
and the nodes' events are compared with the review's one by one (same
incident and segment, time within 2 s). This was a node test until the
suite had to fit its time: under load the nodes fall behind a 20x player
and its flow control gives up, so it measured the machine, not the code.

Both nodes run as real processes over real DDS with ``use_sim_time``, and the
bag is played with ``python -m packoff_monitor play BAG --clock --rate R``.
Every ``--every`` seconds of wall time the bench reads each node's VmRSS and
VmHWM from ``/proc/PID/status`` against the sim time the detector has
reached (``time_s`` of its ``/diagnostics`` estimates status). It reports the
peak RSS of each node at 1 h and at the end of the bag (and the ratio), the
wall time, the effective replay rate, the estimates the detector processed
against the samples of the bag, the largest lag of the detector behind
the schedule of ``--rate``, and the alarms raised (0 expected on a fault-free bag).

Choose a ``--rate`` the nodes follow on the machine as loaded: a player far
ahead of the nodes fills their input queues (the observer's RSS then grows
with the backlog, not with the hours) and, once it exits, what they had not
taken is lost (fewer estimates than samples). ``--play-arg`` passes options
to ``play`` (e.g. its flow control, where the player has it).
"""

import argparse
import json
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time


from packoff_monitor.bag.series import read_rig_series
from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
from packoff_monitor.core.pipeline import diagnose
from packoff_monitor.well import load_well
from packoff_testbed import node_harness as harness
from packoff_testbed.bench_support import make_bag, proc_status

REPO = harness.REPO
WELL = REPO / 'bags' / 'paper_well.yaml'
QUEUE = 200000          # input and player queue depth, as in bench_nodes
BASELINE_S = (300.0, 2400.0)
HOUR_S = 3600.0


def prepare(work: Path, hours: float, bag=None) -> tuple:
    """Return the bag, calibration, baseline and the offline reference (samples, events)."""
    if bag is not None:
        bag = Path(bag)
    else:
        bag = work / f'nominal_{hours:g}h'
    if not bag.exists():
        t0 = time.perf_counter()
        n = make_bag(bag, hours)
        print(f'wrote {bag} ({n} messages) in {time.perf_counter() - t0:.1f} s', flush=True)
    cal = work / 'cal.yaml'
    if not cal.exists():
        subprocess.run([sys.executable, '-m', 'packoff_monitor', 'calibrate',
                        str(REPO / 'bags' / 'calibration_sweep'), '--well', str(WELL),
                        '--out', str(cal), '--no-plot'], cwd=REPO, check=True,
                       capture_output=True, env=harness.node_env(0))
    well = load_well(WELL)
    series = read_rig_series(bag, well.n_annulus)
    diag = diagnose(series, HydraulicsModel(well, Calibration.load(cal)),
                    baseline_interval_s=BASELINE_S)
    baseline = work / 'baseline.yaml'
    diag.baseline.save(baseline)
    events = [(e.event, float(e.t_s), e.incident, e.segment) for e in diag.events]
    return bag, cal, baseline, len(series), events, well.n_annulus


class Soak:
    """The watcher's view of the run: latest /diagnostics, lag, RSS samples."""

    def __init__(self, w, sim_total_s: float):
        """Subscribe to /diagnostics on the watcher's node."""
        from diagnostic_msgs.msg import DiagnosticArray

        self.w = w
        self.sim_total_s = sim_total_s
        self.latest = {}        # status name -> values
        self.max_lag_s = 0.0
        self.samples = []       # (wall s, sim s, {node: {VmRSS, VmHWM}})
        w.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)
        self.t_first = None     # wall time of the first estimate the detector reported
        self.rate = None

    def _on_diagnostics(self, msg):
        """Lag of the detector behind the player's schedule, as its status arrives."""
        for s in msg.status:
            if s.name != 'packoff_monitor/detector/estimates':
                continue
            t = harness.status_values(s).get('time_s')
            if not t:
                continue
            now = time.monotonic()
            start = now - float(t) / self.rate   # the schedule's start if on time now
            self.t_first = start if self.t_first is None else min(self.t_first, start)
            due = min((now - self.t_first) * self.rate, self.sim_total_s)
            self.max_lag_s = max(self.max_lag_s, due - float(t))

    def update(self) -> None:
        """Fold the /diagnostics received since the last call into ``latest``."""
        for s in self.w.diagnostics:
            self.latest[s.name] = harness.status_values(s)
        self.w.diagnostics.clear()

    def value(self, name: str, key: str, default=0.0) -> float:
        """Return a numeric value of the latest status ``name``."""
        v = self.latest.get(name, {}).get(key)
        try:
            return float(v)
        except (TypeError, ValueError):
            return default

    def det_time_s(self) -> float:
        """Return the sim time the detector has reached, s since the first sample."""
        return self.value('packoff_monitor/detector/estimates', 'time_s')

    def det_count(self) -> int:
        """Return the estimates processed by the detector."""
        return int(self.value('packoff_monitor/detector/estimates', 'estimates'))

    def obs_count(self) -> int:
        """Return the samples formed by the observer."""
        return int(self.value('packoff_monitor/observer', 'samples'))

    def record(self, t0: float, procs: dict) -> None:
        """Take one RSS sample of each process against the detector's sim time."""
        self.update()
        sim = self.det_time_s()
        self.samples.append((time.monotonic() - t0, sim,
                             {k: proc_status(p.pid) for k, p in procs.items()}))

    def at(self, sim_s: float):
        """Return the first RSS sample at or after sim time ``sim_s`` (else the last)."""
        for s in self.samples:
            if s[1] >= sim_s:
                return s
        return self.samples[-1]


def soak(work: Path, bag: Path, cal: Path, baseline: Path, n_expected: int, rate: float,
         every_s: float, domain: int, play_args=()) -> dict:
    """Play ``bag`` through both nodes; return the measured figures."""
    events = work / 'events.jsonl'
    events.unlink(missing_ok=True)
    params = harness.write_params(work / 'soak.params.yaml', {
        'well_file': str(WELL), 'calibration_file': str(cal), 'use_sim_time': True,
        'baseline_file': str(baseline), 'event_log_file': str(events),
        'input_queue_depth': QUEUE})
    sim_total = n_expected / 10.0
    w = harness.Watcher(domain)
    sk = Soak(w, sim_total)
    sk.rate = rate
    nodes = {n: harness.start(n, ['--ros-args', '--params-file', params], domain_id=domain,
                              log_path=work / f'{n}.log') for n in ('observer', 'detector')}
    play = None
    try:
        if not w.spin_until(lambda: len({s.name for s in w.diagnostics}) >= 13, 60.0,
                            list(nodes.values())):
            raise SystemExit('nodes did not come up')
        sk.update()
        t0 = time.monotonic()
        play = harness.start('play', [bag, '--rate', rate, '--clock', '--wait-subscribers', 1,
                                      '--wait-s', 30, '--queue-depth', QUEUE, '--start', 0]
                             + list(play_args),
                             domain_id=domain, log_path=work / 'play.log')
        procs = dict(nodes, play=play)
        deadline = t0 + 3.0 * sim_total / rate + 300.0
        next_t = t0
        last_count, still_since = -1, None
        while time.monotonic() < deadline:
            next_t += every_s
            w.spin_until(lambda: time.monotonic() >= next_t, every_s + 1.0)
            if not w.context.ok():
                raise SystemExit('interrupted')   # SIGINT shut the watcher's context down
            sk.record(t0, procs)
            if any(p.poll() is not None for p in nodes.values()):
                raise SystemExit('a node exited during the soak')
            if play.poll() is not None:
                if play.returncode:
                    raise SystemExit(f'play exited with {play.returncode}')
                count = sk.det_count()
                if count >= sk.obs_count() > 0 and count == last_count:
                    break
                if count != last_count:
                    last_count, still_since = count, time.monotonic()
                elif time.monotonic() - still_since > 30.0:
                    break   # the detector stopped short of the observer: reported below
            if len(sk.samples) % max(1, int(60 / every_s)) == 0:
                wall, sim, rss = sk.samples[-1]
                print(f'  wall {wall:7.0f} s  sim {sim / HOUR_S:6.2f} h  '
                      f'observer {rss["observer"].get("VmRSS", 0):6.1f} MiB  '
                      f'detector {rss["detector"].get("VmRSS", 0):6.1f} MiB', flush=True)
        else:
            raise SystemExit('the soak did not finish before its deadline')
        final = sk.det_time_s()
        done = next(s for s in sk.samples if s[1] >= final)
        first = next(s for s in sk.samples if s[1] > 0)
        speed = (done[1] - first[1]) / (done[0] - first[0]) if done[0] > first[0] else None
    finally:
        if play is not None:
            harness.stop(play)
        for p in nodes.values():
            harness.stop(p)
        w.close()
    log = (work / 'play.log').read_text(encoding='utf-8')
    m = re.search(r'play: (\d+) messages, ([\d.]+) s of the bag in ([\d.]+) s \(([\d.]+)x\), '
                  r'at most ([\d.]+) s behind', log)
    online = []
    if events.exists():
        for line in events.read_text(encoding='utf-8').splitlines():
            if line.strip():
                r = json.loads(line)
                if r.get('event') in ('raised', 'cleared', 'reclassified'):
                    online.append((r['event'], float(r['t_s']), r.get('incident'),
                                   r.get('segment')))
    raised = sum(1 for e in online if e[0] == 'raised')
    one_h, end = sk.at(min(HOUR_S, sim_total)), sk.samples[-1]
    i_1h = sk.samples.index(one_h)

    def peak(node, upto):
        # VmHWM is updated lazily by the kernel: the peak is also at least every VmRSS seen.
        return max(max(s[2][node].get('VmRSS', 0.0), s[2][node].get('VmHWM', 0.0))
                   for s in sk.samples[:upto + 1])
    rss = {}
    for node in ('observer', 'detector'):
        p1, p_end = peak(node, i_1h), peak(node, len(sk.samples) - 1)
        rss[node] = {'rss_1h_mib': one_h[2][node].get('VmRSS'), 'peak_1h_mib': p1,
                     'rss_end_mib': end[2][node].get('VmRSS'), 'peak_end_mib': p_end,
                     'peak_ratio': p_end / p1}
    return {
        'rate': rate, 'wall_s': done[0], 'sim_s': final, 'speed': speed,
        'play_messages': int(m.group(1)) if m else None,
        'play_wall_s': float(m.group(3)) if m else None,
        'play_speed': float(m.group(4)) if m else None,
        'play_behind_s': float(m.group(5)) if m else None,
        'samples_expected': n_expected, 'samples_formed': sk.obs_count(),
        'estimates_processed': sk.det_count(), 'max_lag_s': sk.max_lag_s,
        'alarms_raised': raised, 'events': online, 'rss': rss, 'one_h_sample': one_h[:2],
        'trace': [(round(s[0], 1), round(s[1], 1),
                   {k: v.get('VmRSS') for k, v in s[2].items()}) for s in sk.samples],
    }


def main(argv=None) -> int:
    """Run the soak and print its table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--hours', type=float, default=24.0, help='length of the bag (default 24)')
    ap.add_argument('--rate', type=float, default=30.0,
                    help='replay speed factor of play (default 30; the nodes sustain 25-43)')
    ap.add_argument('--quick', action='store_true', help='a 2 h bag instead of --hours')
    ap.add_argument('--keep', metavar='DIR', help='directory to keep (and reuse) the bag in')
    ap.add_argument('--every', type=float, default=5.0, metavar='S',
                    help='RSS sampling period, s of wall time (default 5)')
    ap.add_argument('--play-arg', action='append', default=[], metavar='ARG',
                    help='extra argument of play (repeatable), e.g. --play-arg=--quiet')
    ap.add_argument('--domain', type=int, default=None, help='ROS_DOMAIN_ID (default: claim one)')
    ap.add_argument('--json', metavar='OUT', help='also write the figures (and trace) here')
    ap.add_argument('--bag', metavar='BAG', help='replay this bag of the paper well instead '
                    '(e.g. bags/paper_packoff) and compare its events with those of review')
    args = ap.parse_args(argv)
    if args.bag and not Path(args.bag).exists():
        ap.error(f'--bag {args.bag}: no such bag')
    hours = 2.0 if args.quick else args.hours
    if args.keep:
        work = Path(args.keep)
        work.mkdir(parents=True, exist_ok=True)
        tmp = None
    else:
        tmp = tempfile.TemporaryDirectory(prefix='packoff_soak_')
        work = Path(tmp.name)
    try:
        print(f'preparing {args.bag or f"a {hours:g} h bag"}, calibration, baseline ...',
              flush=True)
        bag, cal, baseline, n_expected, ref_events, n_a = prepare(work, hours, args.bag)
        hours = n_expected / 10.0 / HOUR_S
        if args.domain is None:
            domain, _lock = harness.claim_domain()
        else:
            domain = args.domain
        print(f'soak: {hours:g} h at {args.rate:g}x (~{hours * HOUR_S / args.rate / 60:.0f} '
              f'min), ROS domain {domain} ...', flush=True)
        r = soak(work, bag, cal, baseline, n_expected, args.rate, args.every, domain,
                 args.play_arg)
    finally:
        if tmp is not None:
            tmp.cleanup()
    r['hours'] = hours
    ref_raised = sum(1 for e in ref_events if e[0] == 'raised')
    r['review_alarms_raised'] = ref_raised
    r['review_events'] = ref_events
    r['differences'] = harness.compare_events(r['events'], ref_events, r['sim_s'])
    r['topics'] = 7 + n_a
    one_h_sim = r['one_h_sample'][1] / HOUR_S
    print(f'\nbag: {hours:g} h at 10 Hz, {r["topics"]} topics, {n_expected} samples; '
          f'play --clock --rate {args.rate:g}')
    print(f'{"node":<10}{"peak RSS @1 h":>15}{"peak RSS @end":>15}{"ratio":>8}'
          f'{"RSS @end":>12}')
    for node, v in r['rss'].items():
        print(f'{node:<10}{v["peak_1h_mib"]:>11.1f} MiB{v["peak_end_mib"]:>11.1f} MiB'
              f'{v["peak_ratio"]:>8.3f}{v["rss_end_mib"]:>8.1f} MiB')
    print(f'  (@1 h = up to the first RSS sample at sim {one_h_sim:.2f} h; peak = the largest '
          f'VmHWM or VmRSS read)')
    print(f'wall time {r["wall_s"] / 60:.1f} min (play start to the last estimate) for '
          f'{r["sim_s"] / HOUR_S:.2f} h of sim time: detector at {r["speed"] or 0:.1f}x '
          f'(player: {r["play_speed"]}x, at most '
          f'{r["play_behind_s"]} s behind its schedule)')
    print(f'samples: {n_expected} in the bag, {r["samples_formed"]} formed by the observer, '
          f'{r["estimates_processed"]} processed by the detector; detector at most '
          f'{r["max_lag_s"]:.0f} s of sim time behind the schedule of --rate')
    print(f'alarms raised: {r["alarms_raised"]} (offline review path on the same bag: '
          f'{ref_raised})')
    for e in r['events']:
        print(f'  nodes: {e[0]} {e[2]} segment {e[3]} at {e[1]:.1f} s')
    print('events as in the review (incident, segment, within 2 s): '
          + ('yes' if not r['differences'] else 'NO\n  ' + '\n  '.join(r['differences'])))
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1), encoding='utf-8')
    return 0


if __name__ == '__main__':
    sys.exit(main())
