"""Cost of the diagnosis core per sample (observer + detector), in µs.

Run as ``python bench/bench_core.py``. Data: one hour of the paper well at
10 Hz from the core's synthetic model (no simulator, no bag I/O).
"""

from pathlib import Path
import sys
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from packoff_monitor.core.detector import Detector, learn_baseline  # noqa: E402
from packoff_monitor.core.hydraulics import HydraulicsModel  # noqa: E402
from packoff_monitor.core.observer import AdaptiveObserver  # noqa: E402
from packoff_monitor.core.synthetic import (example_calibration, paper_well,  # noqa: E402
                                            synthetic_series)


def main() -> None:
    """Print µs per sample for the observer, the detector and both, streaming."""
    well = paper_well()
    model = HydraulicsModel(well, example_calibration(well))
    t = np.arange(0.0, 3600.0, 0.1)
    series = synthetic_series(model, t, 1.0e-3 * 1000.0 / 60.0, np.ones(len(model.terms)),
                              seed=1)
    baseline = learn_baseline(AdaptiveObserver(model).run(series.between(0, 12000)),
                              100.0, 1100.0)
    samples = list(series)
    obs = AdaptiveObserver(model)
    det = Detector(model, baseline=baseline)
    t0 = time.perf_counter()
    estimates = [obs.update(s) for s in samples]
    t1 = time.perf_counter()
    for e in estimates:
        det.update(e)
    t2 = time.perf_counter()
    n = len(samples)
    obs_us = (t1 - t0) / n * 1e6
    det_us = (t2 - t1) / n * 1e6
    print(f'observer {obs_us:.1f} us/sample, detector {det_us:.1f} us/sample, '
          f'core {obs_us + det_us:.1f} us/sample ({n} samples, N_a = {well.n_annulus})')


if __name__ == '__main__':
    main()
