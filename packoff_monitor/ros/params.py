"""ROS parameters of the nodes: one table, declared at once, checked with one-line errors.

Every parameter has a default (the core's own defaults, so that a node and
the offline review are tuned alike), a description that gives its unit, and
for numbers the allowed range, which ``ros2 param describe`` shows. Values
from ``--ros-args --params-file`` are checked before they are declared, so
that an out-of-range or mistyped value is refused with one line naming it.
"""

from dataclasses import dataclass, fields
import math

from packoff_monitor.core.detector import DetectorConfig
from packoff_monitor.core.observer import ObserverConfig
from packoff_monitor.core.screen import ScreenConfig
from packoff_monitor.errors import PackoffError
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter


class ConfigError(PackoffError):
    """A node's parameters are missing, mistyped or out of range (one line)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default (fixes the type), description with unit, range."""

    name: str
    default: object
    description: str
    low: object = None
    high: object = None
    required: bool = False


_OBS = ObserverConfig()
_DET = DetectorConfig()
_SCR = ScreenConfig()

#: Parameters both nodes read.
COMMON = (
    ParamSpec('well_file', '', 'the well file (YAML, docs/interface.md); required', required=True),
    ParamSpec('calibration_file', '', 'calibration file written by calibrate (YAML); required',
              required=True),
    ParamSpec('sample_rate_hz', _OBS.sample_rate_hz,
              'rate of the zero-order-hold samples, Hz', 0.1, 1000.0),
    ParamSpec('nominal_flow_m3_s', _OBS.nominal_flow_m3_s,
              'nominal pump flow where observer time constants hold and the scale of the '
              'flow difference, m3/s', 1.0e-4, 1.0),
    ParamSpec('hardware_id', 'rig', 'hardware_id of the /diagnostics statuses'),
    ParamSpec('diagnostics_period_s', 1.0,
              'period of /diagnostics and of the alarm heartbeat, s (wall time)', 0.05, 60.0),
)

#: Observer parameters (the ObserverConfig fields and the input handling).
OBSERVER = COMMON + (
    ParamSpec('theta_time_constant_s', _OBS.theta_time_constant_s,
              'time constant of theta_d, theta_b, theta_a at the nominal flow, s', 0.1, 3600.0),
    ParamSpec('segment_time_constant_s', _OBS.segment_time_constant_s,
              'time constant of the annulus segment parameters theta_a,i, s', 0.1, 3600.0),
    ParamSpec('state_gain_1_s', _OBS.state_gain_1_s,
              'state gain K_x of eq. (3a), 1/s', 0.0, 100.0),
    ParamSpec('flow_time_constant_s', _OBS.flow_time_constant_s,
              'low-pass time constant of the flow difference, s', 0.1, 3600.0),
    ParamSpec('min_flow_m3_s', _OBS.min_flow_m3_s,
              'below this pump flow adaptation holds and estimates are invalid, m3/s',
              0.0, 1.0),
    ParamSpec('warmup_s', _OBS.warmup_s,
              'estimates are invalid for this long after the first good sample, s',
              0.0, 86400.0),
    ParamSpec('momentum_gain_1_s', _OBS.momentum_gain_1_s,
              'weight of the lumped momentum balance in the adaptation, 1/s', 0.0, 100.0),
    ParamSpec('stale_timeout_s', 1.0,
              'an input older than this is reported stale on /diagnostics, s', 0.01, 3600.0),
    ParamSpec('input_best_effort', False,
              'subscribe to the rig topics best effort (matches any publisher) instead of '
              'reliable'),
    ParamSpec('input_queue_depth', 10000,
              'history depth of each rig topic subscription, messages', 1, 1000000),
    ParamSpec('clock_best_effort', False,
              'with use_sim_time: subscribe to /clock best effort (needed for ros2 bag play, '
              'whose /clock is best effort) instead of reliable'),
    ParamSpec('sim_silence_s', 10.0,
              'with use_sim_time: an input silent this long (attended wall time) no longer '
              'holds samples back '
              '(with sim_sample_delay_s), s of wall time', 0.0, 600.0),
    ParamSpec('sim_sample_delay_s', 10.0,
              'with use_sim_time: a sample at t waits for every input to deliver a newer '
              'message, but at most until /clock passes t + this, s of sim time', 0.0, 600.0),
    # Input screening (core/screen.py), as the offline review does it.
    ParamSpec('spike_window', _SCR.spike_window,
              'Hampel window of the spike test, samples (odd)', 3, 1001),
    ParamSpec('spike_sigma', _SCR.spike_sigma,
              'spike threshold in robust standard deviations (1.4826 MAD)', 1.0, 1.0e6),
    ParamSpec('spike_floor_pa', _SCR.spike_floor_pa,
              'smallest spike threshold of a pressure, Pa', 0.0, 1.0e8),
    ParamSpec('spike_floor_m3_s', _SCR.spike_floor_m3_s,
              'smallest spike threshold of a flow, m3/s', 0.0, 1.0),
    ParamSpec('frozen_s', _SCR.frozen_s,
              'a pressure repeating exactly this long is frozen, s', 0.1, 86400.0),
    ParamSpec('out_after_s', _SCR.out_after_s,
              'an annulus sensor masked this long is taken out of use (segments merged), s',
              0.1, 86400.0),
    ParamSpec('back_after_s', _SCR.back_after_s,
              'an annulus sensor out of use is back after this long of good values, s',
              0.1, 86400.0),
)

#: Detector parameters (the DetectorConfig fields, the baseline and the services).
DETECTOR = COMMON + (
    ParamSpec('window_samples', _DET.window_samples,
              'GLRT moving window M (eq. 7-8), samples', 2, 1000000),
    ParamSpec('p_fa', _DET.p_fa, 'probability of false alarm of the thresholds (eq. 14) [-]',
              1.0e-15, 0.5),
    ParamSpec('confirm_samples', _DET.confirm_samples,
              'consecutive samples above threshold before an alarm is raised, samples',
              1, 1000000),
    ParamSpec('clear_samples', _DET.clear_samples,
              'samples below the clearing level before an alarm is cleared, samples',
              1, 10000000),
    ParamSpec('clear_fraction', _DET.clear_fraction,
              'clearing level as a fraction of the threshold [-]', 0.0, 1.0),
    ParamSpec('detect_on_location', _DET.detect_on_location,
              'also raise on the location test g_I > h_I'),
    ParamSpec('change_lookback_s', _DET.change_lookback_s,
              'inputs are compared with their value this long ago, s', 0.1, 3600.0),
    ParamSpec('flow_change_m3_s', _DET.flow_change_m3_s,
              'a pump flow change larger than this is a known operational change, m3/s',
              0.0, 1.0),
    ParamSpec('choke_change_pct', _DET.choke_change_pct,
              'a choke opening change larger than this is a known operational change, %',
              0.0, 100.0),
    ParamSpec('settle_s', _DET.settle_s,
              'confirmation is held this long after the inputs stop changing, s',
              0.0, 86400.0),
    ParamSpec('flow_correction', _DET.flow_correction,
              'move mu0 of the friction parameters with the pump flow (calibrated drift)'),
    ParamSpec('rereference_after_change', _DET.rereference_after_change,
              're-reference mu0 at the end of a hold after an operational change'),
    ParamSpec('significance_sigma', _DET.significance_sigma,
              'a mean shift counts as changed beyond this many fault-free std [-]',
              0.0, 1000.0),
    ParamSpec('magnitude_time_constant_s', _DET.magnitude_time_constant_s,
              'low-pass time constant of the pack-off magnitude (eq. 15), s', 0.0, 3600.0),
    ParamSpec('baseline_file', '',
              'fault-free statistics: loaded at start if it exists, written when a baseline '
              'is learned; empty = not persisted'),
    ParamSpec('event_log_file', '',
              'raised and cleared alarms are appended here as JSON lines as they happen '
              '(flushed to disk each time); empty = no log'),
    ParamSpec('learn_baseline_on_start', True,
              'without a baseline file, learn the baseline over baseline_learn_s from the '
              'first estimate (as review --baseline does)'),
    ParamSpec('baseline_learn_s', [300.0, 2400.0],
              '[start, end] of the fault-free interval learned on start, s after the first '
              'estimate'),
    ParamSpec('baseline_learn_duration_s', 2100.0,
              'how long packoff/learn_baseline learns from the call on, s of estimate time',
              1.0, 864000.0),
    ParamSpec('estimate_timeout_s', 2.0,
              'estimates older than this are reported stale on /diagnostics, s (wall)',
              0.01, 3600.0),
)


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """Build the ParameterDescriptor of a spec (description and range)."""
    desc = ParameterDescriptor(name=spec.name, description=spec.description)
    if spec.low is not None:
        if isinstance(spec.default, bool):
            pass
        elif isinstance(spec.default, int):
            desc.integer_range = [IntegerRange(from_value=int(spec.low),
                                               to_value=int(spec.high), step=1)]
        else:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
    return desc


def _type_name(default) -> str:
    """How a parameter's type is written in a params file."""
    if isinstance(default, bool):
        return 'a boolean (true/false)'
    if isinstance(default, int):
        return 'an integer'
    if isinstance(default, float):
        return 'a floating-point number (write 1.0, not 1)'
    if isinstance(default, list):
        return 'a list of floating-point numbers'
    return 'a string'


def _check_override(spec: ParamSpec, param: Parameter) -> None:
    """Raise ConfigError if an override of ``spec`` has the wrong type or is out of range."""
    value = param.value
    d = spec.default
    if isinstance(d, bool):
        ok = isinstance(value, bool)
    elif isinstance(d, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(d, float):
        ok = isinstance(value, float)
    elif isinstance(d, list):
        ok = param.type_ == Parameter.Type.DOUBLE_ARRAY
    else:
        ok = isinstance(value, str)
    if not ok:
        raise ConfigError(f'parameter {spec.name!r} must be {_type_name(d)}, got {value!r}')
    if spec.low is not None and not isinstance(d, bool):
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f'parameter {spec.name!r} must be finite, got {value!r}')
        if not spec.low <= value <= spec.high:
            raise ConfigError(f'parameter {spec.name!r} = {value!r} is out of range '
                              f'[{spec.low:g}, {spec.high:g}] ({spec.description})')


def declare(node, specs) -> dict:
    """Declare ``specs`` on ``node`` at once and return their values by name.

    Raises
    ------
    ConfigError
        One line naming the parameter that is mistyped, out of range, or
        required and missing.
    """
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    for spec in specs:
        if spec.name in overrides:
            _check_override(spec, overrides[spec.name])
    node.declare_parameters('', [(s.name, s.default, _descriptor(s)) for s in specs])
    values = {s.name: node.get_parameter(s.name).value for s in specs}
    for spec in specs:
        if spec.required and not values[spec.name]:
            raise ConfigError(f'parameter {spec.name!r} is required ({spec.description})')
    return values


def observer_config(values: dict) -> ObserverConfig:
    """Build the ObserverConfig of a node's parameter values."""
    names = {f.name for f in fields(ObserverConfig)}
    return ObserverConfig(**{k: v for k, v in values.items() if k in names})


def screen_config(values: dict) -> ScreenConfig:
    """Build the ScreenConfig of a node's parameter values."""
    names = {f.name for f in fields(ScreenConfig)}
    return ScreenConfig(**{k: v for k, v in values.items() if k in names})


def detector_config(values: dict) -> DetectorConfig:
    """Build the DetectorConfig of a node's parameter values (Υ_D stays the default)."""
    names = {f.name for f in fields(DetectorConfig)} - {'directions'}
    return DetectorConfig(**{k: v for k, v in values.items() if k in names})
