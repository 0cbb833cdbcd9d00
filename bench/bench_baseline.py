r"""Benchmark: false alarms in 24 h of fault-free drilling against the baseline's length.

Run from the repo root (``make bench`` runs every bench)::

    .venv/bin/python bench/bench_baseline.py [--hours 24] [--ends 2400,7500,14700]

The data are the soak's and ``bench_review``'s: one simulated fault-free hour
of the paper well at 1000 L/min, repeated with fresh seeded noise (0.001 x
mean) to ``--hours``. For each baseline interval 300 s to END s it runs the
review's path (input screen, observer, baseline, detector) and reports, over
the samples after the baseline, the thresholds h_D and h_I (P_FA = 1e-6 per
sample) and h over its chi2 value, the fraction of samples with g above h
(what the threshold promised to keep at 1e-6) and the alarms raised. Each
baseline gives two rows: the default ``threshold: null_law`` (the quantile
of g's law given the baseline's window-mean covariance) and the paper's
Weibull thresholds (eq. 14) on the same g.

Why: g of neighbouring samples shares most of its moving window, so a 35 min
baseline holds only about 200 independent windows, and the Weibull's 1e-6
threshold is an extrapolation far into the tail of their fit.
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
    print(f'{"baseline":>14}{"rule":>10}{"h_D":>7}{"/chi2":>7}{"h_I":>7}{"/chi2":>7}'
          f'{"g_D > h_D":>12}{"g_I > h_I":>12}{"alarms":>8}  alarms raised (t, incident)')
    for end in ends:
        d = diagnose(series, model, baseline_interval_s=(START_S, end))
        r, b = d.run, d.baseline
        after = r.t_s > end
        raised = [e for e in d.events if e.event == 'raised']
        hours_after = after.sum() / 10.0 / 3600.0
        # g does not depend on h: the paper's Weibull thresholds (eq. 14, at least the
        # chi2 value) are read on the same g as the default null law's.
        rules = {'null_law': (r.h_d, r.h_i), 'weibull': b.weibull_thresholds()}
        for rule, (h_d, h_i) in rules.items():
            alarms = (f'{len(raised):>8}  '
                      + (', '.join(f'{e.t_s / 3600.0:.2f} h {e.incident}' for e in raised)
                         or '-') + f'  (over {hours_after:.1f} h)'
                      if rule == 'null_law' else f'{"":>8}  (not run)')
            print(f'{f"{START_S:.0f}-{end:.0f} s":>14}{rule:>10}{h_d:>7.0f}{h_d / b.chi2_d:>7.1f}'
                  f'{h_i:>7.0f}{h_i / b.chi2_i:>7.1f}'
                  f'{np.mean(r.g_d[after] > h_d):>12.2e}{np.mean(r.g_i[after] > h_i):>12.2e}'
                  + alarms, flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
