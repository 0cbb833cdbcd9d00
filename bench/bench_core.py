"""Cost of the diagnosis core per sample (input screen, observer, detector), in µs.

Run as ``python bench/bench_core.py [--hours H] [--stream] [--tick S ...]``.
Data: the paper well at 10 Hz from the core's synthetic model (no simulator,
no bag I/O) with a pack-off and a pump-rate step in it, so that the
detector's state machine has something to do. Prints the batch ``run()``
cost (what the offline review uses) and, with ``--stream``, the per-sample
``update()`` cost (the nodes with ``tick_s`` 0) on the first hour. ``--tick
S`` times the nodes' path at ``tick_s`` = S on the first hour: the screen's
and the observer's ``run()`` and the detector session's ``on_estimates()``
on blocks of round(S x 10 Hz) samples, as the observer and detector nodes
call them once per tick. ``--setpoint``: as on an MPD rig that gives its
set point (a steady 20 bar), so that the hold rule runs its set-point rule
too.
"""

import argparse
from pathlib import Path
import tempfile
import time

import numpy as np
from packoff_monitor.core.baseline import learn_baseline
from packoff_monitor.core.detector import Detector, DetectorConfig
from packoff_monitor.core.hydraulics import HydraulicsModel
from packoff_monitor.core.observer import AdaptiveObserver
from packoff_monitor.core.screen import InputScreen
from packoff_monitor.core.session import DetectorSession, SessionSettings
from packoff_monitor.core.synthetic import (example_calibration, paper_well,
                                            synthetic_series)
from packoff_monitor.rig import RigSeries

L_MIN = 1.0e-3 / 60.0


def _series(model, hours):
    t = np.arange(0.0, 3600.0 * hours, 0.1)
    q = np.where(t < 2400.0, 1000.0, 1050.0) * L_MIN
    theta = np.ones((len(t), len(model.terms)))
    env = np.clip((t - 1500.0) / 60.0, 0, 1) * np.clip((1800.0 - t) / 60.0, 0, 1)
    f = model.friction_pa(1000.0 * L_MIN)
    theta[:, 4] += 2.0e5 * env / f[4]
    theta[:, 2] += 2.0e5 * env / f[2]
    return synthetic_series(model, t, q, theta, seed=1)


def _ticked(model, baseline, part, tick_s: float) -> None:
    """Time the nodes' path on blocks of one tick each; print µs per sample."""
    k = max(1, int(round(tick_s * 10.0)))
    n = len(part)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'baseline.yaml'
        baseline.save(path)
        session = DetectorSession(model, DetectorConfig(), SessionSettings(
            learn_on_start=False, baseline_file=path))
    scr = InputScreen(model.n_annulus)
    obs = AdaptiveObserver(model)
    blocks = [part.between(a, a + k) for a in range(0, n, k)]
    t_scr = t_obs = t_det = 0.0
    events = 0
    for b in blocks:
        t0 = time.perf_counter()
        clean, sensors_out, _, _ = scr.run(b.t_s, b.matrix)
        t1 = time.perf_counter()
        est = obs.run(RigSeries(b.t_s, clean, b.start_ns), sensors_out=sensors_out)
        t2 = time.perf_counter()
        out = session.on_estimates(est, 1.7e9)
        t3 = time.perf_counter()
        t_scr, t_obs, t_det = t_scr + t1 - t0, t_obs + t2 - t1, t_det + t3 - t2
        events += sum(e.output.event is not None for e in out.emitted)
    scr_us, obs_us, det_us = (x / n * 1e6 for x in (t_scr, t_obs, t_det))
    print(f'tick {tick_s:g} s:      observer {obs_us:.1f} us/sample, detector {det_us:.1f} '
          f'us/sample, core {obs_us + det_us:.1f} us/sample; screen {scr_us:.1f} us/sample; '
          f'all {scr_us + obs_us + det_us:.1f} us/sample ({n} samples in blocks of {k}, '
          f'{events} events)')


def main() -> None:
    """Print µs per sample for the observer, the detector and both."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--hours', type=float, default=1.0)
    ap.add_argument('--stream', action='store_true', help='also time update() per sample')
    ap.add_argument('--tick', type=float, action='append', default=[], metavar='S',
                    help="time the nodes' path at tick_s = S (repeatable)")
    ap.add_argument('--setpoint', action='store_true', help='an MPD set point given (20 bar)')
    args = ap.parse_args()
    well = paper_well()
    model = HydraulicsModel(well, example_calibration(well))
    series = _series(model, args.hours)
    if args.setpoint:
        series.column('mpd_setpoint_pa')[:] = 20.0e5
    baseline = learn_baseline(AdaptiveObserver(model).run(series.between(0, 12000)),
                              100.0, 1100.0)
    n = len(series)
    ts = time.perf_counter()
    InputScreen(well.n_annulus).run(series.t_s, series.matrix)
    t0 = time.perf_counter()
    print(f'batch   screen:   {(t0 - ts) / n * 1e6:.1f} us/sample, {t0 - ts:.1f} s for '
          f'{n / 36000:g} h')
    t0 = time.perf_counter()
    est = AdaptiveObserver(model).run(series)
    t1 = time.perf_counter()
    run = Detector(model, baseline=baseline).run(est)
    t2 = time.perf_counter()
    obs_us, det_us = (t1 - t0) / n * 1e6, (t2 - t1) / n * 1e6
    print(f'batch   run():    observer {obs_us:.1f} us/sample, detector {det_us:.1f} '
          f'us/sample, core {obs_us + det_us:.1f} us/sample ({n} samples, '
          f'N_a = {well.n_annulus}, {len(run.events)} events)')
    if args.stream:
        part = series.between(0, min(n, 36000))
        samples = list(part)
        scr = InputScreen(well.n_annulus)
        ts = time.perf_counter()
        for s in samples:
            scr.update(s.t_s, s.as_vector())
        t0 = time.perf_counter()
        print(f'stream screen:    {(t0 - ts) / len(samples) * 1e6:.1f} us/sample')
        obs = AdaptiveObserver(model)
        det = Detector(model, baseline=baseline)
        t0 = time.perf_counter()
        estimates = [obs.update(s) for s in samples]
        t1 = time.perf_counter()
        for e in estimates:
            det.update(e)
        t2 = time.perf_counter()
        k = len(samples)
        obs_us, det_us = (t1 - t0) / k * 1e6, (t2 - t1) / k * 1e6
        print(f'stream update(): observer {obs_us:.1f} us/sample, detector {det_us:.1f} '
              f'us/sample, core {obs_us + det_us:.1f} us/sample ({k} samples)')
    for tick_s in args.tick:
        _ticked(model, baseline, series.between(0, min(n, 36000)), tick_s)


if __name__ == '__main__':
    main()
