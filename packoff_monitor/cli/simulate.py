"""``simulate SCENARIO.yaml --out BAG``: write a bag of a simulated well and its truth.

Writes the rosbag2 (MCAP) directory ``BAG`` with the SPEC rig topics and the
ground truth on ``/sim/truth/*``, and the JSON sidecar ``BAG.truth.json``
beside it; prints a short summary. Errors: one line on stderr, exit code 1.
"""

import argparse
from pathlib import Path
import shutil
import sys
import time

import numpy as np

from packoff_monitor.cli.common import invocation
from packoff_monitor.errors import PackoffError
from packoff_monitor.text import bar, l_min

#: Ground-truth topics written beside the rig topics (absolute names).
TRUTH_TOPICS = {
    '/sim/truth/packoff_pressure_drop_pa': 'std_msgs/msg/Float64',
    '/sim/truth/segment': 'std_msgs/msg/Float64',
    '/sim/truth/incident': 'std_msgs/msg/String',
}
#: Rate of the truth topics and of the sidecar's series, Hz.
TRUTH_RATE_HZ = 1.0


def truth_writer(result):
    """Return a ``bag.write.write_rig_bag`` ``extra`` hook that writes the truth topics.

    At :data:`TRUTH_RATE_HZ`: ``/sim/truth/packoff_pressure_drop_pa``
    (Float64, Pa, sum over active pack-offs), ``/sim/truth/segment``
    (Float64, 1-based segment of the active pack-off, 0 = none) and
    ``/sim/truth/incident`` (String, SPEC incident key or ``none``).
    """
    from packoff_monitor.bag.codec import encode_values
    from packoff_monitor.bag.typestore import TYPESTORE

    truth = result.truth
    series = result.series
    every = max(int(round(result.scenario.sample_rate_hz / TRUTH_RATE_HZ)), 1)
    idx = np.arange(0, len(series), every)
    stamp_ns = series.start_ns + np.round(series.t_s[idx] * 1e9).astype(np.int64)
    segments = np.zeros(len(idx))
    names = []
    for n, k in enumerate(idx):
        active = truth.active(float(truth.t_s[k]))
        names.append(active[0].type if active else 'none')
        seg = truth.packoff_segment(float(truth.t_s[k]))
        segments[n] = 0.0 if seg is None else float(seg)
    drops = truth.packoff_pressure_drop_pa[idx]
    string_cls = TYPESTORE.types['std_msgs/msg/String']

    def extra(bag):
        for topic, msgtype in TRUTH_TOPICS.items():
            bag.add_connection(topic, msgtype)
        f64 = 'std_msgs/msg/Float64'
        for topic, values in (('/sim/truth/packoff_pressure_drop_pa', drops),
                              ('/sim/truth/segment', segments)):
            raws = encode_values(f64, stamp_ns, values)
            for t_ns, raw in zip(stamp_ns.tolist(), raws):
                bag.write_raw(topic, t_ns, raw)
        for t_ns, name in zip(stamp_ns.tolist(), names):
            bag.write('/sim/truth/incident', t_ns, string_cls(data=name))

    return extra, every


def _remove_old(out: Path, sidecar: Path) -> None:
    if out.is_dir() and (out / 'metadata.yaml').exists():
        shutil.rmtree(out)
    elif out.exists():
        raise PackoffError(f'{out}: exists and is not a bag directory; not overwriting')
    if sidecar.exists():
        sidecar.unlink()


def summary(result, out: Path, sidecar: Path, elapsed_s: float) -> str:
    """Describe in a few lines for a person what the bag holds."""
    from packoff_monitor.bag.write import written_columns
    sc = result.scenario
    s = result.series
    pump = result.clean.column('pump_flow_m3_s')
    lines = [f'{out}: {len(s)} samples at {sc.sample_rate_hz:g} Hz, '
             f'{sc.duration_s / 60.0:.1f} min of well {sc.well.name!r} '
             f'({len(written_columns(s))} rig topics + '
             f'{len(TRUTH_TOPICS)} truth topics), '
             f'simulated in {elapsed_s:.1f} s',
             f'  pump flow {l_min(pump.min()):.0f}-{l_min(pump.max()):.0f} L/min, '
             f'pump pressure {bar(result.clean.column("pump_pressure_pa").mean()):.1f} bar '
             f'mean, noise {sc.relative_noise_std:g} x mean, seed {sc.seed}']
    if not result.truth.incidents:
        lines.append('  no incidents (fault-free)')
    for inc in result.truth.incidents:
        where = f' in segment {inc.segment}' if inc.segment is not None else ''
        if inc.magnitude_unit == 'Pa':
            mag = f'peak {bar(inc.peak_magnitude):.2f} bar'
        elif inc.magnitude_unit == 'm3/s':
            mag = f'peak {l_min(inc.peak_magnitude):.0f} L/min'
        else:
            mag = f'peak {inc.peak_magnitude:.4g} kg/s'
        lines.append(f'  {inc.name}: {inc.type} at {inc.depth_m:.0f} m{where}, '
                     f'{inc.start_s:.0f}-{inc.end_s:.0f} s, {mag}')
    lines.append(f'  truth: {sidecar}')
    return '\n'.join(lines)


def main(argv=None) -> int:
    """Run the ``simulate`` command; return the exit code."""
    parser = argparse.ArgumentParser(
        prog=invocation('simulate'),
        description='Simulate a well from a scenario file and write a '
        'rosbag2 (MCAP) bag plus its ground truth BAG.truth.json.')
    parser.add_argument('scenario', help='scenario YAML file (docs/simulator.md)')
    parser.add_argument('--out', required=True, help='output bag directory (rosbag2, MCAP)')
    parser.add_argument('--force', action='store_true',
                        help='replace an existing output bag and sidecar')
    parser.add_argument('--no-compress', action='store_true',
                        help='write the bag uncompressed (default: zstd chunks)')
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        from packoff_monitor.bag.write import write_rig_bag
        from packoff_monitor.sim import load_scenario, simulate
        from packoff_monitor.sim.truth import truth_path, write_truth

        out = Path(args.out.rstrip('/'))
        sidecar = truth_path(out)
        if args.force:
            _remove_old(out, sidecar)
        elif out.exists():
            raise PackoffError(f'{out}: output bag already exists (use --force to replace)')
        scenario = load_scenario(args.scenario)
        t0 = time.perf_counter()
        result = simulate(scenario)
        elapsed = time.perf_counter() - t0
        extra, every = truth_writer(result)
        write_rig_bag(out, result.series, extra=extra, compress=not args.no_compress)
        meta = {'scenario': str(args.scenario), 'well': scenario.well_path,
                'duration_s': scenario.duration_s,
                'sample_rate_hz': scenario.sample_rate_hz, 'seed': scenario.seed,
                'start_ns': scenario.start_ns, 'noise_std': result.noise_std.tolist(),
                'series_rate_hz': scenario.sample_rate_hz / every}
        write_truth(out, result.truth, every=every, meta=meta)
    except PackoffError as exc:
        print(f'simulate: {exc}', file=sys.stderr)
        return 1
    except OSError as exc:
        print(f'simulate: {exc.filename or args.out}: {exc.strerror}', file=sys.stderr)
        return 1
    print(summary(result, out, sidecar, elapsed))
    return 0


if __name__ == '__main__':
    sys.exit(main())
