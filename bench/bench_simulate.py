"""Benchmark: 2 h of 10 Hz output of the paper well with a pack-off (target: <= 60 s).

Run: ``python bench/bench_simulate.py [--hours H]``; prints the wall time,
the time per output sample and the real-time factor.
"""

import argparse
from pathlib import Path
import time


from packoff_monitor.sim import scenario_from_dict, simulate
from packoff_monitor.well import load_well

REPO = Path(__file__).resolve().parents[1]

WELL = REPO / 'bags' / 'paper_well.yaml'
BUDGET_S = 60.0


def main(argv=None) -> int:
    """Simulate and print the figures; exit 1 when over budget."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--hours', type=float, default=2.0)
    args = parser.parse_args(argv)
    duration_s = args.hours * 3600.0
    raw = {'duration_s': duration_s, 'sample_rate_hz': 10.0, 'seed': 1,
           'pump_flow_l_min': {'steps': [[0, 1000], [0.6 * duration_s, 1100]], 'ramp_s': 30},
           'choke': {'opening_pct': 50.0},
           'incidents': [{'type': 'pack_off', 'depth_m': 1600.0, 'start_s': 0.4 * duration_s,
                          'ramp_s': 120.0, 'hold_s': 300.0, 'release_s': 60.0,
                          'pressure_drop_pa': 3.0e5}]}
    scenario = scenario_from_dict(raw, well=load_well(WELL))
    t0 = time.perf_counter()
    result = simulate(scenario)
    wall_s = time.perf_counter() - t0
    n = len(result.series)
    print(f'simulate: {args.hours:g} h at 10 Hz = {n} samples, '
          f'{result.scenario.substeps} step(s) per sample, paper well: '
          f'{wall_s:.1f} s wall ({1e3 * wall_s / n:.3f} ms/sample, '
          f'{duration_s / wall_s:.0f}x real time); budget {BUDGET_S * args.hours / 2:.0f} s')
    return 0 if wall_s <= BUDGET_S * args.hours / 2.0 else 1


if __name__ == '__main__':
    raise SystemExit(main())
