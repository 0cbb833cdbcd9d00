"""The whole offline chain: observer, baseline, detector (what ``review`` calls)."""

from dataclasses import dataclass

from packoff_monitor.core.detector import (Baseline, Detector, DetectorConfig, DetectorRun,
                                           learn_baseline)
from packoff_monitor.core.hydraulics import HydraulicsModel
from packoff_monitor.core.observer import AdaptiveObserver, EstimateSeries, ObserverConfig
from packoff_monitor.rig import RigSeries


@dataclass(frozen=True)
class Diagnosis:
    """Result of :func:`diagnose`.

    Attributes
    ----------
    estimates : EstimateSeries
        Observer output, shape (n, n_labels).
    baseline : Baseline
        Learned on the baseline interval.
    run : DetectorRun
        Detector output per sample.
    events : list of DetectorOutput
        Raised / cleared events in time order (``run.events``).
    """

    estimates: EstimateSeries
    baseline: Baseline
    run: DetectorRun
    events: list


def diagnose(series: RigSeries, model: HydraulicsModel,
             observer_config: ObserverConfig = ObserverConfig(),
             detector_config: DetectorConfig = DetectorConfig(),
             baseline_interval_s=(300.0, 2400.0), baseline: Baseline = None) -> Diagnosis:
    """Run observer and detector over a series, learning the baseline from it.

    Parameters
    ----------
    series : RigSeries
        The rig data, shape (n, 7 + N_a).
    model : HydraulicsModel
        Well and calibration.
    observer_config, detector_config
        Tuning.
    baseline_interval_s : tuple of float
        (start, end) of the fault-free interval, s since the first sample
        (the paper's 5-40 min by default).
    baseline : Baseline or None
        Use this baseline instead of learning one.

    Returns
    -------
    Diagnosis

    Raises
    ------
    DataError
        If the baseline interval holds too few valid samples.
    """
    estimates = AdaptiveObserver(model, observer_config).run(series)
    if baseline is None:
        start_s, end_s = baseline_interval_s
        baseline = learn_baseline(estimates, float(start_s), float(end_s), detector_config)
    run = Detector(model, detector_config, baseline).run(estimates)
    return Diagnosis(estimates=estimates, baseline=baseline, run=run, events=run.events)
