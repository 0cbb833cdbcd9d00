"""The whole offline chain: observer, baseline, detector (what ``review`` calls)."""

from dataclasses import dataclass

from packoff_monitor.core.baseline import Baseline, learn_baseline
from packoff_monitor.core.detector import Detector, DetectorConfig, DetectorRun
from packoff_monitor.core.hydraulics import HydraulicsModel
from packoff_monitor.core.observer import AdaptiveObserver, EstimateSeries, ObserverConfig
from packoff_monitor.core.screen import InputScreen, ScreenConfig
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
    sensor_events : list of SensorEvent
        Inputs frozen, out of use and back (:mod:`packoff_monitor.core.screen`).
    reasons : ndarray of int8, shape (n, 8 + N_a) or None
        Why each masked value was masked (:data:`screen.REASONS`).
    """

    estimates: EstimateSeries
    baseline: Baseline
    run: DetectorRun
    events: list
    sensor_events: list = ()
    reasons: object = None


def screen_and_estimate(series: RigSeries, model: HydraulicsModel,
                        observer_config: ObserverConfig = ObserverConfig(),
                        screen_config: ScreenConfig = None) -> tuple:
    """Screen the inputs and run the observer on what the screen kept (the product's front end).

    Returns
    -------
    tuple
        ``(estimates, reasons, sensor_events)``: the observer's
        :class:`EstimateSeries`, and the screen's reasons and sensor events
        (:meth:`InputScreen.run`).
    """
    if screen_config is None:
        screen_config = ScreenConfig(sample_rate_hz=observer_config.sample_rate_hz)
    clean, sensors_out, reasons, sensor_events = InputScreen(
        model.n_annulus, screen_config).run(series.t_s, series.matrix)
    estimates = AdaptiveObserver(model, observer_config).run(
        RigSeries(series.t_s, clean, series.start_ns), sensors_out=sensors_out)
    return estimates, reasons, sensor_events


def diagnose(series: RigSeries, model: HydraulicsModel,
             observer_config: ObserverConfig = ObserverConfig(),
             detector_config: DetectorConfig = DetectorConfig(),
             baseline_interval_s=(300.0, 2400.0), baseline: Baseline = None,
             screen_config: ScreenConfig = None, heartbeat_samples: int = 0) -> Diagnosis:
    """Screen the inputs, run observer and detector, learning the baseline from the series.

    Parameters
    ----------
    series : RigSeries
        The rig data, shape (n, 8 + N_a).
    model : HydraulicsModel
        Well and calibration.
    observer_config, detector_config
        Tuning.
    baseline_interval_s : tuple of float
        (start, end) of the fault-free interval, s since the first sample
        (the paper's 5-40 min by default).
    baseline : Baseline or None
        Use this baseline instead of learning one.
    screen_config : ScreenConfig or None
        Input screening (:mod:`packoff_monitor.core.screen`), as the
        observer node does it; default at the observer's sample rate.
    heartbeat_samples : int
        When > 0, the run keeps the outputs a detector node publishes (every
        change and every ``heartbeat_samples`` samples) in ``run.outputs``.

    Returns
    -------
    Diagnosis

    Raises
    ------
    DataError
        If the baseline interval holds too few valid samples.
    """
    estimates, reasons, sensor_events = screen_and_estimate(series, model, observer_config,
                                                            screen_config)
    if baseline is None:
        start_s, end_s = baseline_interval_s
        baseline = learn_baseline(estimates, float(start_s), float(end_s), detector_config,
                                  model=model)
    run = Detector(model, detector_config, baseline).run(estimates,
                                                         heartbeat_samples=heartbeat_samples)
    return Diagnosis(estimates=estimates, baseline=baseline, run=run, events=run.events,
                     sensor_events=sensor_events, reasons=reasons)
