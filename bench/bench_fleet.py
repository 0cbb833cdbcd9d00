"""Benchmark: bags per minute of ``review`` over a fleet's bags, three ways, in one run.

Run from the repo root::

    .venv/bin/python bench/bench_fleet.py [--bags 6] [--minutes 30] [--keep DIR]

The bags: ``--bags`` copies of one simulated fault-free run of the paper well
(``--minutes`` long, 10 Hz, 11 topics, written with the project's bag
writer), each in its own folder ``rigN/bag``; the calibration comes from the
bundled ``bags/calibration_sweep``. Each bag is reviewed with the default
baseline and every output (``events.jsonl``, ``report.png``,
``diagnosis.mcap``, the summary) by the same per-bag job
(:func:`packoff_monitor.review.job.review_one`), run

1. in one process, one bag after the other;
2. in ``--jobs 2`` processes (``concurrent.futures.ProcessPoolExecutor``);
3. on a local ``dask.distributed`` cluster of 2 worker processes (one
   thread each), started before the clock runs, as a fleet's reviewer would
   reach an existing cluster with ``--dask ADDRESS``.

All three must give the same events. Figures are wall-clock on whatever
machine runs it; on a 2-core machine the two parallel runs can at most
double the single process.
"""

import argparse
import os
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
WELL = REPO / 'bags' / 'paper_well.yaml'


def make_fleet(root: Path, n: int, minutes: float) -> list:
    """Write ``n`` copies of one fault-free run as ``root/rigK/bag``; return the bags."""
    from packoff_monitor.bag.write import write_rig_bag
    from packoff_monitor.sim import scenario_from_dict, simulate
    from packoff_monitor.well import load_well

    series = simulate(scenario_from_dict({
        'duration_s': 60.0 * minutes, 'seed': 2026, 'sample_rate_hz': 10.0,
        'noise': {'relative_std': 0.001, 'reference_s': [300.0, 1500.0]},
        'pump_flow_l_min': 1000.0, 'choke': {'opening_pct': 50.0}},
        well=load_well(WELL))).series
    first = write_rig_bag(root / 'rig0' / 'bag', series)
    bags = [first]
    for k in range(1, n):
        shutil.copytree(first, root / f'rig{k}' / 'bag')
        bags.append(root / f'rig{k}' / 'bag')
    return bags


def timed(label, bags, names, out, opts, **kw) -> tuple:
    """Review the fleet one way; return (seconds, events per bag)."""
    from packoff_monitor.cli.review import run_jobs

    t0 = time.perf_counter()
    results = run_jobs(bags, names, out, opts, **kw)
    dt = time.perf_counter() - t0
    bad = [r.error for r in results if not r.ok]
    if bad:
        raise SystemExit(f'{label}: {bad[0]}')
    return dt, [[e for e in r.events if e['event'] != 'review'] for r in results]


def main(argv=None) -> int:
    """Run the benchmark and print its table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--bags', type=int, default=6)
    p.add_argument('--minutes', type=float, default=30.0)
    p.add_argument('--keep', metavar='DIR', help='keep the bags and outputs here')
    args = p.parse_args(argv)
    from distributed import LocalCluster
    from packoff_monitor.review.bags import output_names
    from packoff_monitor.review.job import ReviewOptions

    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix='bench_fleet_'))
    root.mkdir(parents=True, exist_ok=True)
    try:
        cal = root / 'cal.yaml'
        subprocess.run([sys.executable, '-m', 'packoff_monitor', 'calibrate',
                        str(REPO / 'bags' / 'calibration_sweep'), '--well', str(WELL),
                        '--out', str(cal), '--no-plot'], check=True, capture_output=True,
                       cwd=str(REPO))
        t0 = time.perf_counter()
        bags = make_fleet(root / 'fleet', args.bags, args.minutes)
        print(f'{args.bags} bags of {args.minutes:g} min (10 Hz, 11 topics) written in '
              f'{time.perf_counter() - t0:.1f} s')
        names = output_names(bags)
        opts = ReviewOptions(well_path=str(WELL), calibration_path=str(cal),
                             baseline='300:1500' if args.minutes < 40 else '300:2400')
        rows = [('1 process', *timed('1 process', bags, names, root / 'out1', opts)),
                ('--jobs 2', *timed('--jobs 2', bags, names, root / 'out2', opts, jobs=2))]
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster:
            rows.append(('Dask, 2 local workers', *timed(
                'dask', bags, names, root / 'out3', opts, dask=cluster.scheduler_address)))
        same = all(r[2] == rows[0][2] for r in rows)
        print(f'{"how":<24}{"wall s":>9}{"bags/min":>10}{"x 1 process":>13}')
        for label, dt, _ in rows:
            print(f'{label:<24}{dt:>9.1f}{60.0 * len(bags) / dt:>10.2f}'
                  f'{rows[0][1] / dt:>13.2f}')
        print(f'same events in all three: {same}; {os.cpu_count()} cores, load average '
              f'{os.getloadavg()[0]:.1f} at the end (other work on the machine slows the '
              'parallel runs)')
        return 0 if same else 1
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == '__main__':
    sys.exit(main())
