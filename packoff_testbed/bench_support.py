"""Helpers the benchmarks share: the benchmark bag, percentiles, a process's memory."""

from pathlib import Path

import numpy as np
from packoff_monitor.bag.write import write_rig_bag
from packoff_monitor.rig import RigSeries

REPO = Path(__file__).resolve().parents[1]
WELL = REPO / 'bags' / 'paper_well.yaml'
SEED = 24


def make_series(hours: float) -> RigSeries:
    """Return the benchmark bag's samples (one fault-free hour repeated with fresh noise)."""
    from packoff_monitor.sim import scenario_from_dict, simulate

    hour = simulate(scenario_from_dict({
        'well': str(WELL), 'duration_s': 3600.0, 'sample_rate_hz': 10.0, 'seed': SEED,
        'noise': {'relative_std': 0.0},
        'pump_flow_l_min': 1000.0, 'backpressure_pump_flow_l_min': 0.0,
        'choke': {'opening_pct': 50.0}, 'incidents': []}, source='bench')).clean
    reps = int(np.ceil(hours))
    n_hour = len(hour)
    rng = np.random.default_rng(SEED)
    std = 0.001 * np.abs(hour.matrix.mean(axis=0))
    mats = [hour.matrix + rng.normal(size=hour.matrix.shape) * std for _ in range(reps)]
    n_total = int(round(hours * n_hour))
    matrix = np.concatenate(mats)[:n_total]
    return RigSeries(t_s=np.arange(n_total) / 10.0, matrix=matrix,
                     start_ns=1_765_000_000_000_000_000)


def make_bag(path: Path, hours: float) -> int:
    """Write the benchmark bag; return its number of messages."""
    series = make_series(hours)
    write_rig_bag(path, series)
    return series.matrix.size


def pct(values) -> str:
    """p50 / p99 in ms."""
    if len(values) == 0:
        return 'n/a'
    v = np.asarray(values) * 1e3
    return f'p50 {np.percentile(v, 50):.2f} ms, p99 {np.percentile(v, 99):.2f} ms (n={len(v)})'


def proc_status(pid: int) -> dict:
    """Return VmRSS and VmHWM of ``pid`` in MiB (empty once the process is gone)."""
    out = {}
    try:
        with open(f'/proc/{pid}/status', encoding='ascii') as fh:
            for line in fh:
                if line.startswith(('VmRSS:', 'VmHWM:')):
                    key, value = line.split(':', 1)
                    out[key] = int(value.split()[0]) / 1024.0
    except OSError:
        pass
    return out
