"""``review``: offline post-incident review of one or more bags.

::

    python -m packoff_monitor review BAG... --well WELL.yaml --calibration CAL.yaml
           [--baseline START_S:END_S | auto] [--baseline-file FILE] [--baseline-bag BAG]
           [--remap FROM:=TO] [--remap-file FILE] [--jobs N | --dask ADDRESS] --out DIR

Runs the same pipeline as the ``observer`` and ``detector`` nodes, without
DDS, on samples formed from each bag's log times by zero-order hold, and
writes for each bag ``DIR/<output>/``: ``events.jsonl``, ``report.png`` and
``diagnosis.mcap``, and for the review ``DIR/summary.json`` and
``DIR/summary.csv`` (docs/interface.md, "review"). A BAG may be a folder of
bags. One bag is one job (:func:`packoff_monitor.review.job.review_one`): run
here, in ``--jobs`` processes, or on a Dask cluster; a bag that cannot be
reviewed is reported and the others go on, and the exit code is 1 if any failed.
"""

import argparse
from pathlib import Path
import sys
import time

from packoff_monitor.cli.common import add_remap_argument, fail, invocation, load_remaps
from packoff_monitor.errors import PackoffError
from packoff_monitor.review.baselines import parse_interval
from packoff_monitor.review.job import BagResult, review_one, ReviewOptions
from packoff_monitor.review.messages import alarm_messages, health_messages  # noqa: F401

#: The default baseline interval of a bag reviewed on its own (the paper's 5-40 min).
DEFAULT_BASELINE = '300:2400'


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    p = argparse.ArgumentParser(
        prog=invocation('review'),
        description='Post-incident review of rig bags: events, report figure, diagnosis bag, '
                    'summary.')
    p.add_argument('bags', nargs='+', metavar='BAG',
                   help='rosbag2 bags (directories, or .mcap / .db3 files), or folders '
                        'searched for bags')
    p.add_argument('--well', required=True, help='the well file (YAML, docs/interface.md)')
    p.add_argument('--calibration', required=True, help='calibration file from calibrate')
    p.add_argument('--baseline', default=None, metavar='START_S:END_S|auto',
                   help='fault-free interval to learn mu0, S and thresholds from, s since '
                        "the bag's first message (default 300:2400), or auto: the longest "
                        'quiet stretch; with --baseline-bag, the interval of that bag '
                        '(default auto)')
    p.add_argument('--baseline-file', metavar='FILE',
                   help="use the rig detector's persisted baseline (its baseline_file)")
    p.add_argument('--baseline-bag', metavar='BAG',
                   help='learn the baseline from a fault-free bag of the same well')
    p.add_argument('--baseline-check', choices=('refuse', 'warn'), default='refuse',
                   help='a baseline interval that holds a change: refuse the bag (default) '
                        'or use it with a warning')
    p.add_argument('--out', required=True, help='output directory')
    p.add_argument('--sample-rate', type=float, default=10.0, metavar='HZ',
                   help='sampling rate of the pipeline, Hz (default 10)')
    p.add_argument('--jobs', type=int, default=1, metavar='N',
                   help='review N bags at a time in separate processes (default 1)')
    p.add_argument('--dask', metavar='ADDRESS',
                   help='run the bags on the Dask cluster whose scheduler is at ADDRESS '
                        '(tcp://host:8786); workers need the package and must see the bags '
                        'and DIR at the same paths')
    p.add_argument('--no-plot', action='store_true', help='skip report.png')
    p.add_argument('--no-bag', action='store_true', help='skip diagnosis.mcap')
    p.add_argument('--quiet', action='store_true', help='no progress bars')
    add_remap_argument(p)
    return p


def _warn(line: str) -> None:
    print(f'review: warning: {line}', file=sys.stderr)


def given_baseline(args, well, model, opts) -> tuple:
    """Return the ``--baseline-file`` / ``--baseline-bag`` baseline: (Baseline, from, warnings)."""
    from packoff_monitor.core.baseline import Baseline
    from packoff_monitor.core.detector import DetectorConfig
    from packoff_monitor.review.baselines import check_compatible, learn_from
    from packoff_monitor.review.job import read_and_estimate

    config = DetectorConfig(sample_rate_hz=args.sample_rate)
    if args.baseline_file and args.baseline_bag:
        raise PackoffError('--baseline-file and --baseline-bag: give one of them')
    if args.baseline_file:
        path = Path(args.baseline_file)
        if not path.is_file():
            raise PackoffError(f'{path}: baseline file not found (--baseline-file)')
        b = Baseline.load(path)
        check_compatible(b, well.n_annulus, config, str(path))
        return b, f'file:{path}', ()
    if args.baseline_bag:
        warnings = []
        if not Path(args.baseline_bag).exists():
            raise PackoffError(f'{args.baseline_bag}: bag not found (--baseline-bag)')
        e = read_and_estimate(args.baseline_bag, well, model, opts, warnings, 'baseline bag')
        b, verdict, source = learn_from(e.estimates, args.baseline or 'auto', model, config,
                                        args.baseline_bag, opts.baseline_check)
        warnings = [f'{args.baseline_bag}: {w}' for w in verdict.warnings] + warnings
        return b, f'bag:{args.baseline_bag}', tuple(warnings)
    return None, None, ()


def run_jobs(bags, names, out, opts, *, jobs: int = 1, dask: str | None = None,
             on_result=None) -> list:
    """Review every bag; return the results in the order of ``bags``.

    One job per bag (:func:`review_one`): here, in ``jobs`` processes
    (``concurrent.futures.ProcessPoolExecutor``) or on the Dask cluster at
    ``dask`` (``distributed.Client``). ``on_result(result)`` is called as each
    finishes.
    """
    results = [None] * len(bags)

    def done(k, r):
        results[k] = r
        if on_result is not None:
            on_result(r)

    if dask:
        try:
            from distributed import as_completed, Client
        except ImportError:
            raise PackoffError('--dask: the distributed package is not installed '
                               '(pip install -r requirements.txt -c constraints.txt)') from None
        try:
            client = Client(dask, timeout=10)
        except (OSError, TimeoutError, ValueError) as exc:
            raise PackoffError(f'--dask {dask}: cannot reach the scheduler ({exc})') from None
        try:
            futures = [client.submit(review_one, str(b), str(out), n, opts, pure=False,
                                     key=f'review-{k}-{n}')
                       for k, (b, n) in enumerate(zip(bags, names))]
            index = {f.key: k for k, f in enumerate(futures)}
            for f in as_completed(futures):
                k = index[f.key]
                try:
                    r = f.result()
                except Exception as exc:  # noqa: B902 (a worker lost is one failed bag)
                    r = BagResult(bag=str(bags[k]), output=names[k],
                                  error=f'{bags[k]}: Dask worker failed ({type(exc).__name__})')
                done(k, r)
        finally:
            client.close()
    elif jobs > 1 and len(bags) > 1:
        from concurrent.futures import as_completed, ProcessPoolExecutor
        with ProcessPoolExecutor(max_workers=min(jobs, len(bags))) as pool:
            futures = {pool.submit(review_one, str(b), str(out), n, opts): k
                       for k, (b, n) in enumerate(zip(bags, names))}
            for f in as_completed(futures):
                done(futures[f], f.result())
    else:
        for k, (b, n) in enumerate(zip(bags, names)):
            done(k, review_one(str(b), str(out), n, opts))
    return results


def main(argv=None) -> int:
    """Run ``review``; return the exit code."""
    args = build_parser().parse_args(argv)
    t0 = time.monotonic()
    try:
        from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
        from packoff_monitor.review.bags import find_bags, output_names
        from packoff_monitor.well import load_well

        spec = args.baseline or DEFAULT_BASELINE
        if spec != 'auto':
            parse_interval(spec)
        if args.jobs < 1:
            raise PackoffError(f'--jobs {args.jobs}: expected 1 or more')
        if args.jobs > 1 and args.dask:
            raise PackoffError('--jobs and --dask: give one of them')
        well = load_well(args.well)
        cal_warnings = []
        model = HydraulicsModel(well, Calibration.load(args.calibration, well=well,
                                                       warn=cal_warnings.append))
        for w in cal_warnings:
            _warn(w)
        remap = load_remaps(args.remap, args.remap_file, well.n_annulus)
        opts = ReviewOptions(
            well_path=str(args.well), calibration_path=str(args.calibration), baseline=spec,
            baseline_check=args.baseline_check, sample_rate_hz=args.sample_rate,
            remap=tuple(remap.items()), plot=not args.no_plot, write_bag=not args.no_bag,
            calibration_warnings=tuple(cal_warnings),
            progress=not args.quiet and args.jobs == 1 and not args.dask)
        b, origin, b_warnings = given_baseline(args, well, model, opts)
        said = set(cal_warnings) | set(b_warnings)     # printed once, here
        if b is not None:
            for w in b_warnings:
                _warn(w)
            opts = ReviewOptions(**{**opts.__dict__, 'given_baseline': b,
                                    'baseline_from': origin, 'baseline_warnings': b_warnings})
        bags, notes = find_bags(args.bags, exclude=args.out)
        for n in notes:
            print(f'review: {n}')
        names = output_names(bags)
        Path(args.out).mkdir(parents=True, exist_ok=True)

        def report(r):
            if r.ok:
                for w in r.warnings:
                    if w not in said:
                        _warn(w)
                print(f'{r.output}: {sum(1 for e in r.events if e["event"] != "review")} '
                      f'event(s), {r.seconds:.1f} s -> {Path(args.out) / r.output}')
            else:
                print(f'review: error: {r.error}', file=sys.stderr)

        results = run_jobs(bags, names, args.out, opts, jobs=args.jobs, dask=args.dask,
                           on_result=report)
    except PackoffError as exc:
        return fail(exc, 'review')
    from packoff_monitor.review.summary import print_summary, write_summary
    js, cs = write_summary(args.out, results, well=args.well, calibration=args.calibration)
    print_summary(results)
    failed = [r for r in results if not r.ok]
    print(f'\n{len(results) - len(failed)} of {len(results)} bag(s) reviewed in '
          f'{time.monotonic() - t0:.1f} s; summary: {js}, {cs}')
    if failed:
        print(f'{len(failed)} failed: ' + '; '.join(f'{r.output} ({r.error})' for r in failed))
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
