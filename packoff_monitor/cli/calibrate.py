"""``calibrate``: fit the friction coefficients (eq. 2) and the choke from a flow sweep.

::

    python -m packoff_monitor calibrate CAL_BAG --well WELL.yaml --out CAL.yaml

Reads a fault-free flow-sweep bag, finds its steady flow levels, fits
``f_j(q) = k_j2 q² + k_j1`` per friction term by regression of the
hydrostatic-corrected pressure drops (the paper's Sec. 4), prints the fit
quality (R², RMS residual in bar) and writes CAL.yaml, with a plot of the
fits beside it (``CAL.png``).

Before fitting, the bag is checked against the well file (the hydrostatic
head its depths and density imply, the choke opening's unit:
:func:`packoff_monitor.validate.check_against_well`). CAL.yaml names the well
and carries a fingerprint of its geometry, so that ``review`` refuses it for
another well.
"""

import argparse
from pathlib import Path
import sys

from packoff_monitor.cli.common import add_remap_argument, fail, invocation, parse_remaps
from packoff_monitor.errors import PackoffError
from packoff_monitor.text import bar, l_min
from packoff_monitor.validate import check_against_well, screen_series

TERM_NAMES = {'d': 'drillstring', 'b': 'bit', 'a': 'annulus (whole)'}


def term_name(term: str) -> str:
    """Return a person's name for friction term ``term``."""
    if term in TERM_NAMES:
        return TERM_NAMES[term]
    return f'annulus segment {term[1:]}'


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    p = argparse.ArgumentParser(
        prog=invocation('calibrate'),
        description='Fit friction coefficients (eq. 2) and the choke characteristic from a '
                    'fault-free flow-sweep bag.')
    p.add_argument('bag', help='the flow-sweep bag (rosbag2 directory)')
    p.add_argument('--well', required=True, help='the well file (YAML, docs/interface.md)')
    p.add_argument('--out', required=True, help='calibration file to write (YAML)')
    p.add_argument('--sample-rate', type=float, default=10.0, metavar='HZ',
                   help='sampling rate of the pipeline, Hz (default 10)')
    p.add_argument('--steady-min-s', type=float, default=60.0,
                   help='shortest steady level used, s after settling (default 60)')
    p.add_argument('--settle-s', type=float, default=30.0,
                   help='time dropped at the start of each level, s (default 30; a deep '
                        'well with heavy mud needs more, or longer levels)')
    p.add_argument('--no-plot', action='store_true', help='do not write the fit plot')
    add_remap_argument(p)
    return p


def storage_line(cal) -> str:
    """One line on the storage factors the sweep gave (docs/method.md §2)."""
    rms = cal.storage_rms_m3_s
    if not rms:
        return 'storage: V/beta of the well file (no choke flow in the sweep to fit them on)'
    if not cal.storage_factors:
        return ('storage: V/beta of the well file (the sweep does not determine the factors; '
                f'unexplained flow {l_min(rms[0]):.2f} L/min rms)')
    f = cal.storage_factors
    return (f'storage: drillstring {f["drillstring"]:.3f} x V/beta, annulus '
            f'{f["annulus"]:.3f} x V/beta (unexplained flow {l_min(rms[0]):.2f} -> '
            f'{l_min(rms[1]):.2f} L/min rms)')


def main(argv=None) -> int:
    """Run ``calibrate``; return the exit code."""
    args = build_parser().parse_args(argv)
    try:
        from packoff_monitor.bag.series import read_rig_series
        from packoff_monitor.core.hydraulics import fit_calibration
        from packoff_monitor.well import load_well

        well = load_well(args.well)
        series = read_rig_series(args.bag, well.n_annulus, sample_rate_hz=args.sample_rate,
                                 remap=parse_remaps(args.remap))
        series = screen_series(series, str(args.bag), warn=lambda line: print(
            f'calibrate: warning: {line}', file=sys.stderr))
        check_against_well(series, well, str(args.bag))
        cal = fit_calibration(series, well, steady_min_s=args.steady_min_s,
                              settle_s=args.settle_s).for_well(well)
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        cal.save(out)
    except PackoffError as exc:
        return fail(exc)
    print(f'Calibration of {well.name} from {args.bag}: '
          f'{len(cal.flow_levels_m3_s)} steady flow levels, '
          f'{l_min(min(cal.flow_levels_m3_s)):.0f}-{l_min(max(cal.flow_levels_m3_s)):.0f} '
          'L/min')
    print(f'{"term":<22}{"k1 [bar]":>10}{"k2 [bar/(L/min)^2]":>20}{"R2":>9}'
          f'{"resid [bar]":>13}')
    for t in cal.terms:
        k2_bar_per_lmin2 = bar(cal.k2_pa_s2_m6[t]) / l_min(1.0) ** 2
        print(f'{term_name(t):<22}{bar(cal.k1_pa[t]):>10.3f}{k2_bar_per_lmin2:>20.3e}'
              f'{cal.r_squared.get(t, float("nan")):>9.4f}'
              f'{bar(cal.residual_rms_pa.get(t, float("nan"))):>13.4f}')
    print(f'choke characteristic: {len(cal.choke.opening_pct)} opening(s)')
    print(storage_line(cal))
    print(f'wrote {out} (for well {well.name}, geometry {cal.well_fingerprint})')
    if not args.no_plot:
        png = out.with_suffix('.png')
        plot_fits(series, well, cal, png)
        print(f'wrote {png}')
    return 0


def plot_fits(series, well, cal, path) -> None:
    """Plot measured friction against flow with each term's fitted eq. (2)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    from packoff_monitor.core.hydraulics import HydraulicsModel

    model = HydraulicsModel(well, cal)
    y = model.measured_friction_pa(series.matrix)
    q = series.column('pump_flow_m3_s')
    terms = cal.terms
    cols = 3
    rows = (len(terms) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    qq = np.linspace(0.0, np.nanmax(q) * 1.05, 200)
    for ax, (j, t) in zip(axes.ravel(), enumerate(terms)):
        step = max(1, len(q) // 4000)
        ax.plot(l_min(q[::step]), bar(y[::step, j]), '.', ms=1.5, alpha=0.3,
                color='0.5', label='samples')
        lv = np.asarray(cal.flow_levels_m3_s)
        fit_lv = cal.k2_pa_s2_m6[t] * lv ** 2 + cal.k1_pa[t]
        resid = np.asarray(cal.residual_pa.get(t, np.zeros(len(lv))))
        ax.plot(l_min(lv), bar(fit_lv + resid), 'o', color='C0', label='steady levels')
        ax.plot(l_min(qq), bar(cal.k2_pa_s2_m6[t] * qq ** 2 + cal.k1_pa[t]), '-',
                color='C3', label='eq. (2) fit')
        ax.set_title(f'{term_name(t)}: R²={cal.r_squared.get(t, float("nan")):.4f}',
                     fontsize=9)
        ax.set_xlabel('pump flow [L/min]')
        ax.set_ylabel('friction [bar]')
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(terms):]:
        ax.axis('off')
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f'Friction calibration, {well.name}')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == '__main__':
    sys.exit(main())
