r"""Benchmark: false alarms in 24 h of fault-free drilling against the baseline's length.

Run from the repo root (``make bench`` runs every bench)::

    .venv/bin/python bench/bench_baseline.py [--hours 24] [--ends 2400,7500,14700]

The data are the soak's and ``bench_review``'s: one simulated fault-free hour
of the paper well at 1000 L/min, repeated with fresh seeded noise (0.001 x
mean) to ``--hours``. For each baseline interval 300 s to END s it runs the
review's path (input screen, observer, baseline, detector) and reports, over
the samples after the baseline, the thresholds h_D and h_I (Weibull, P_FA =
1e-6 per sample), the fraction of samples with g above h (what the Weibull
tail promised to keep at 1e-6) and the alarms raised.

Why: g of neighbouring samples shares most of its moving window, so a 35 min
baseline holds only about 200 independent windows, and the 1e-6 threshold is
an extrapolation far into the tail of their fit; the estimates also wander
more over hours than over 35 min. The longer the baseline, the truer h.
"""

import argparse
from pathlib import Path
import sys
import time


import numpy as np
from packoff_monitor.bag.series import read_rig_series
from packoff_monitor.core.hydraulics import fit_calibration, HydraulicsModel
from packoff_monitor.core.pipeline import diagnose
from packoff_monitor.validate import screen_series
from packoff_monitor.well import load_well
from packoff_testbed.bench_support import make_series, WELL

REPO = Path(__file__).resolve().parents[1]
START_S = 300.0


def main(argv=None) -> int:
    """Run the benchmark; print one row per baseline length."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--hours', type=float, default=24.0, help='length of the data (default 24)')
    ap.add_argument('--ends', default='2400,7500,14700',
                    help='baseline ends, s, comma-separated (the start is 300 s)')
    args = ap.parse_args(argv)
    ends = [float(e) for e in args.ends.split(',')]
    well = load_well(WELL)
    sweep = read_rig_series(REPO / 'bags' / 'calibration_sweep', well.n_annulus)
    cal = fit_calibration(screen_series(sweep, 'calibration_sweep'), well)
    model = HydraulicsModel(well, cal)
    t0 = time.perf_counter()
    series = make_series(args.hours)
    print(f'{args.hours:g} h of fault-free 10 Hz data ({len(series)} samples) in '
          f'{time.perf_counter() - t0:.1f} s')
    print(f'{"baseline":>14}{"h_D":>7}{"h_I":>7}{"g_D > h_D":>12}{"g_I > h_I":>12}'
          f'{"alarms":>8}  alarms raised (t, incident)')
    for end in ends:
        d = diagnose(series, model, baseline_interval_s=(START_S, end))
        r = d.run
        after = r.t_s > end
        raised = [e for e in d.events if e.event == 'raised']
        hours_after = after.sum() / 10.0 / 3600.0
        print(f'{f"{START_S:.0f}-{end:.0f} s":>14}{r.h_d:>7.0f}{r.h_i:>7.0f}'
              f'{np.mean(r.g_d[after] > r.h_d):>12.2e}{np.mean(r.g_i[after] > r.h_i):>12.2e}'
              f'{len(raised):>8}  '
              + (', '.join(f'{e.t_s / 3600.0:.2f} h {e.incident}' for e in raised) or '-')
              + f'  (over {hours_after:.1f} h)', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
