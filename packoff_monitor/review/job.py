"""The review of one bag: a picklable job, the same in one process, a pool or a Dask worker.

:func:`review_one` reads the bag, screens its inputs, runs the observer,
chooses and checks the baseline, runs the detector and writes the bag's
outputs (``events.jsonl``, ``report.png``, ``diagnosis.mcap``). It never
raises for a bad bag: its :class:`BagResult` carries either the review or
the one line of why the bag could not be reviewed, so that the rest of a
review goes on. Warnings are collected in the result (a worker's stderr is
not the reviewer's terminal) and printed by the caller.
"""

from dataclasses import dataclass, field
import json
from pathlib import Path
import time

from packoff_monitor.errors import PackoffError

#: What a review cannot tell without each channel a rig may not have.
CANNOT_TELL = {
    'backpressure_pump_flow_m3_s': (
        'back-pressure pump flow taken as 0 (no back-pressure pump): if one runs, its flow '
        'reads as a gain in the flow balance Δq̂ (like a gas influx) and hides a loss of '
        'the same size'),
    'choke_flow_m3_s': (
        'flow out taken from the calibrated choke characteristic (eq. 1b) instead of a '
        'meter: Δq̂ is only as good as that fit, so a small lost circulation or gas influx '
        'shows later or not at all'),
    'mpd_setpoint_pa': (
        "no MPD set point: on a well under automatic choke control, the choke's own moves "
        'start the holds, so an incident the controller answers at once may be held and '
        'raised late'),
    'choke_flow_m3_s/no_table': (
        'no choke flow meter and no choke characteristic in the calibration: flow out '
        'taken as flow in, Δq̂ = 0, so lost circulation and gas influx cannot be told from '
        'the flow balance (pressures only)'),
}


@dataclass(frozen=True)
class ReviewOptions:
    """What every bag of a review is reviewed with (picklable: sent to the workers).

    Attributes
    ----------
    well_path, calibration_path : str
        The well file and the calibration (loaded again in each worker).
    baseline : str
        ``START_S:END_S`` or ``auto`` (ignored when ``given_baseline`` is set).
    given_baseline : Baseline or None
        A baseline from a file or learned from a fault-free bag, used as it is.
    baseline_from : str or None
        Where ``given_baseline`` came from, for the outputs.
    baseline_check : str
        ``refuse``: an interval that holds a change fails the bag; ``warn``:
        it is used, with the warning.
    sample_rate_hz : float
    remap : tuple of (str, str)
        Default topic -> the bag's topic.
    plot, write_bag, progress : bool
    baseline_warnings, calibration_warnings : tuple of str
        What the caller was warned of when it loaded the given baseline and the
        calibration (printed once by the caller; kept in every bag's outputs).
    """

    well_path: str
    calibration_path: str
    baseline: str = '300:2400'
    given_baseline: object = None
    baseline_from: str | None = None
    baseline_check: str = 'refuse'
    baseline_warnings: tuple = ()
    calibration_warnings: tuple = ()
    sample_rate_hz: float = 10.0
    remap: tuple = ()
    plot: bool = True
    write_bag: bool = True
    progress: bool = False


@dataclass(frozen=True)
class BagResult:
    """The review of one bag (``error`` set when it could not be reviewed)."""

    bag: str                 # as given
    output: str              # output folder, relative to DIR
    error: str | None = None
    duration_s: float = float('nan')
    start_ns: int = 0
    samples: int = 0
    events: list = field(default_factory=list)    # events.jsonl records
    warnings: list = field(default_factory=list)  # one line each
    sensor_notes: list = field(default_factory=list)
    inputs: list = field(default_factory=list)    # per channel, see inputs.channel_rows
    absent: list = field(default_factory=list)    # channels the bag went without
    cannot_tell: list = field(default_factory=list)
    baseline: dict = field(default_factory=dict)
    damage: str | None = None
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """Tell whether the bag was reviewed."""
        return self.error is None


def review_one(bag: str, out_dir: str, output: str, opts: ReviewOptions) -> BagResult:
    """Review ``bag`` into ``out_dir/output``; never raise for a bad bag (see module doc)."""
    t0 = time.monotonic()
    try:
        return _review(bag, Path(out_dir), output, opts, t0)
    except PackoffError as exc:
        return BagResult(bag=str(bag), output=output, error=str(exc),
                         seconds=time.monotonic() - t0)
    except Exception as exc:  # noqa: B902 (one bad bag must not end a fleet's review)
        return BagResult(bag=str(bag), output=output,
                         error=f'{bag}: unexpected {type(exc).__name__}: '
                               f'{str(exc).splitlines()[0] if str(exc) else ""}',
                         seconds=time.monotonic() - t0)


def _model(opts, warn):
    from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
    from packoff_monitor.well import load_well

    well = load_well(opts.well_path)
    return well, HydraulicsModel(well, Calibration.load(opts.calibration_path, well=well,
                                                        warn=warn))


@dataclass(frozen=True)
class Estimated:
    """A bag read, screened and run through the observer (before any baseline)."""

    read: object          # BagSeries
    series: object        # the screened RigSeries
    estimates: object     # EstimateSeries
    reasons: object
    sensor_events: list
    absent: list          # channel keys the bag lacks
    cannot_tell: list     # one line per absent channel


def outside_flow_note(model, q_p_m3_s, outside, rate_hz: float) -> str:
    """One line when the pump flow left the calibrated range during the bag, else ''.

    ``outside`` (bool per sample): ``model.outside_flow_range(q_p_m3_s)``, the
    samples the detector node counts on its flow-range status (computed once
    by the caller, who also writes that status).
    """
    from packoff_monitor.core.hydraulics import flow_range_text
    from packoff_monitor.text import l_min
    if not outside.any():
        return ''
    far = q_p_m3_s[outside]
    return (f'pump flow outside the calibrated range {flow_range_text(model.flow_range_m3_s)} for '
            f'{outside.sum() / rate_hz:.0f} s ({l_min(far.min()):.0f}-{l_min(far.max()):.0f} '
            'L/min): the friction is extrapolated there (not an incident by itself); calibrate '
            'over these rates')


def read_and_estimate(bag, well, model, opts: ReviewOptions, warnings: list,
                      label: str = '') -> Estimated:
    """Read ``bag``, screen its inputs, check it against the well, run the observer.

    Warnings (how the bag was opened, topics that start late or are absent,
    implausible values, damage) are appended to ``warnings``.
    """
    from packoff_monitor.bag.series import OPTIONAL_KEYS, read_rig_series
    from packoff_monitor.cli.common import Progress
    from packoff_monitor.core.observer import ObserverConfig
    from packoff_monitor.core.pipeline import screen_and_estimate
    from packoff_monitor.review.inputs import late_starts
    from packoff_monitor.validate import check_against_well, screen_series

    bag = Path(bag)
    rate = opts.sample_rate_hz
    read = read_rig_series(bag, well.n_annulus, sample_rate_hz=rate, remap=dict(opts.remap),
                           stop_on_damage=True, optional=OPTIONAL_KEYS,
                           progress=Progress(f'{label or bag.name}: reading',
                                             enabled=opts.progress))
    if read.note:
        warnings.append(read.note)
    starts = {c.key: c.first_s for c in read.channels}
    warnings.extend(late_starts(read.channels, bag))
    series = screen_series(read.series, str(bag), warn=warnings.append, starts_s=starts)
    if read.damage:
        warnings.append(f'{read.damage}; reviewing the {series.t_s[-1]:.0f} s before it')
    check_against_well(series, well, str(bag))
    absent = list(read.absent)
    cannot = []
    for key in absent:
        if key == 'choke_flow_m3_s' and not _has_choke_table(model):
            cannot.append(CANNOT_TELL['choke_flow_m3_s/no_table'])
        else:
            cannot.append(CANNOT_TELL[key])
    for c, why in zip((c for c in read.channels if c.absent), cannot):
        warnings.append(f'{bag}: no topic {c.topic}: reviewed without it; {why}')
    estimates, reasons, sensor_events = screen_and_estimate(
        series, model, ObserverConfig(sample_rate_hz=rate))
    return Estimated(read, series, estimates, reasons, sensor_events, absent, cannot)


def _review(bag, out_root: Path, output: str, opts: ReviewOptions, t0: float) -> BagResult:
    from packoff_monitor.core.detector import Detector, DetectorConfig
    from packoff_monitor.core.pipeline import Diagnosis
    from packoff_monitor.review.baselines import choose_baseline
    from packoff_monitor.review.inputs import channel_rows
    from packoff_monitor.review.summary import event_records

    warnings = list(opts.calibration_warnings)
    well, model = _model(opts, lambda line: None)      # the caller has warned of these
    bag = Path(bag)
    rate = opts.sample_rate_hz
    e = read_and_estimate(bag, well, model, opts, warnings, output)
    series = e.series
    dcfg = DetectorConfig(sample_rate_hz=rate)
    choice = choose_baseline(e.estimates, series, model, dcfg, opts, bag)
    warnings.extend(choice.warnings)
    heartbeat = max(1, int(round(rate)))
    run = Detector(model, dcfg, choice.baseline).run(e.estimates, heartbeat_samples=heartbeat)
    diag = Diagnosis(estimates=e.estimates, baseline=choice.baseline, run=run,
                     events=run.events, sensor_events=e.sensor_events, reasons=e.reasons)
    notes = sensor_notes(diag, series, bag)
    q_p = e.estimates.column('q_p_m3_s')
    outside = model.outside_flow_range(q_p)
    flow_note = outside_flow_note(model, q_p, outside, rate)
    if flow_note:
        warnings.append(flow_note)
    out = out_root / output
    out.mkdir(parents=True, exist_ok=True)
    absent = [c.topic for c in e.read.channels if c.absent]
    records = event_records(diag, series.start_ns, choice.record(), absent, e.cannot_tell,
                            warnings + notes)
    with open(out / 'events.jsonl', 'w', encoding='utf-8') as fh:
        for rec in records:
            fh.write(json.dumps(rec) + '\n')
    if opts.plot:
        from packoff_monitor.review.figure import write_report
        write_report(out / 'report.png', output, well, series, diag, _truth(bag), choice,
                     records, warnings, model=model)
    if opts.write_bag:
        write_bag(out / 'diagnosis.mcap', series, diag, well, model, rate, choice.source_text,
                  outside)
    read = e.read
    return BagResult(
        bag=str(bag), output=output, duration_s=float(series.t_s[-1]),
        start_ns=int(series.start_ns), samples=len(series), events=records,
        warnings=warnings + notes, sensor_notes=notes,
        inputs=channel_rows(read.channels, e.reasons, series.t_s),
        absent=absent, cannot_tell=e.cannot_tell,
        baseline=choice.record(), damage=read.damage, seconds=time.monotonic() - t0)


def _has_choke_table(model) -> bool:
    import math
    try:
        return math.isfinite(float(model.choke_flow_m3_s(50.0, 20e5)))
    except (TypeError, ValueError):
        return False


def _truth(bag):
    """Return the simulator's ground truth for ``bag``, or None when it has none."""
    try:
        from packoff_monitor.sim import load_truth
    except ImportError:
        return None
    try:
        return load_truth(bag)
    except (OSError, ValueError, KeyError, PackoffError):
        return None


def sensor_notes(diag, series, bag) -> list:
    """One line per screening finding: spikes and frozen values per topic, sensors out.

    Implausible values are reported before, by the bag check (``screen_series``).
    """
    import numpy as np
    from packoff_monitor.core.screen import FROZEN, SPIKE
    from packoff_monitor.rig import channels

    lines = []
    if diag.reasons is not None:
        for j, ch in enumerate(channels(series.n_annulus)):
            col = diag.reasons[:, j]
            for code, what in ((SPIKE, 'spike(s)'), (FROZEN, 'frozen sample(s)')):
                idx = np.flatnonzero(col == code)
                if len(idx):
                    lines.append(f'{bag}: topic /{ch.topic}: {len(idx)} {what} held out '
                                 f'(first at {series.t_s[idx[0]]:.1f} s)')
    for ev in diag.sensor_events:
        if ev.kind in ('out', 'in'):
            lines.append(f'{bag}: at {ev.t_s:.1f} s: {ev.text.replace(ev.topic, "/" + ev.topic)}')
    return lines


def write_bag(path, series, diag, well, model, sample_rate_hz, baseline_from=None,
              outside=None) -> None:
    """Write ``diagnosis.mcap`` (one MCAP file): the output topics of the nodes.

    ``outside``: the samples whose pump flow is outside the calibrated range
    (:func:`outside_flow_note`'s; computed here when not given).
    """
    import numpy as np
    from packoff_monitor.bag.write import write_diagnosis_bag
    from packoff_monitor.review.messages import alarm_messages, health_messages

    run = diag.run
    alarms, locations = alarm_messages(run)
    mag = np.asarray(run.magnitude_pa, dtype=float)
    has = np.isfinite(mag)
    write_diagnosis_bag(
        path, start_ns=series.start_ns, t_s=diag.estimates.t_s, labels=diag.estimates.labels,
        values=diag.estimates.values, magnitude=(run.t_s[has], mag[has]), alarms=alarms,
        locations=locations,
        diagnostics=health_messages(diag, series, sample_rate_hz, well, model, baseline_from,
                                    outside),
        single_file=True)
