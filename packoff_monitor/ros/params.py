"""ROS parameters of the nodes: one table, declared at once, checked with one-line errors.

Every parameter has a default (the core's own defaults, so that a node and
the offline review are tuned alike), a description that gives its unit, and
for numbers the allowed range, which ``ros2 param describe`` shows. Values
from ``--ros-args --params-file`` are checked before they are declared, so
that an out-of-range or mistyped value is refused with one line naming it.

About 510 lines: the table is long because every parameter of both nodes is
in it, once, with its unit and range.
"""

from dataclasses import dataclass, fields
import difflib
import math
import re

from packoff_monitor.alarm import HARDWARE_ID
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
    #: Applied by ``ros2 param set`` at run time; otherwise a set is refused with
    #: :data:`READ_AT_START`.
    runtime: bool = False
    #: The values a string parameter may take (None: any).
    choices: tuple = None


#: Why ``ros2 param set`` refuses a parameter that is not ``runtime``.
READ_AT_START = ("read at start only (it shapes the node's subscriptions, timers or "
                 'models): set it in the params file and restart the node')

#: Parameters every rclpy node has; ``use_sim_time`` is read at start like ours.
ROS_PARAMS = ('use_sim_time', 'start_type_description_service')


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
    ParamSpec('hardware_id', HARDWARE_ID, 'hardware_id of the /diagnostics statuses'),
    ParamSpec('diagnostics_period_s', 1.0,
              'period of /diagnostics and of the alarm heartbeat, s (wall time)', 0.05, 60.0),
    ParamSpec('tick_s', 1.0,
              'the samples (observer) and estimates (detector) due are processed as one block '
              'every tick, a verdict published up to a tick later; up to one sample period: '
              'each as it comes, s', 0.0, 10.0),
)

#: Observer parameters (the ObserverConfig fields and the input handling).
OBSERVER = COMMON + (
    ParamSpec('theta_time_constant_s', _OBS.theta_time_constant_s,
              'time constant of theta_d, theta_b, theta_a at the nominal flow, s', 0.1, 3600.0),
    ParamSpec('segment_time_constant_s', _OBS.segment_time_constant_s,
              'time constant of the annulus segment parameters theta_a,i, s', 0.1, 3600.0),
    ParamSpec('max_time_constant_s', _OBS.max_time_constant_s,
              'the parameter law is never slower than this at a low flow, s (0: no bound)',
              0.0, 3600.0),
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
              'an input older than this is reported stale on /diagnostics, s', 0.01, 3600.0,
              runtime=True),
    ParamSpec('input_best_effort', False,
              'subscribe to the rig topics best effort (matches any publisher) instead of '
              'reliable'),
    ParamSpec('mpd_setpoint', False,
              "subscribe to rig/mpd/pressure_setpoint, the set point of the MPD system's "
              'automatic choke control (NaN while not in automatic): set-point moves then '
              "start the detector's holds and the choke's motion only extends them"),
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
    ParamSpec('strong_factor', _DET.strong_factor,
              'samples with g beyond this many times h count 1 + ln(g / (k h)) towards the '
              'confirmation, which then needs at least half its samples (0: by count) [-]',
              0.0, 1.0e6),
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
    ParamSpec('flow_change_fraction', _DET.flow_change_fraction,
              '... or larger than this fraction of the flow, if more [-]', 0.0, 1.0),
    ParamSpec('choke_change_pct', _DET.choke_change_pct,
              'a choke opening change larger than this is a known operational change, %',
              0.0, 100.0),
    ParamSpec('setpoint_change_pa', _DET.setpoint_change_pa,
              'with an MPD set point: a set-point move larger than this is a known '
              'operational change, Pa', 0.0, 1.0e8),
    ParamSpec('pressure_tail_pa', _DET.pressure_tail_pa,
              'a hold the inputs started goes on while the choke pressure still moves by more '
              'than this within change_lookback_s (the well pressurising); 0: off, Pa',
              0.0, 1.0e8),
    ParamSpec('choke_reference_pct', _DET.choke_reference_pct,
              'choke_change_pct holds at this opening, in proportion to the opening '
              'elsewhere (a relative move); 0: in points at any opening, %', 0.0, 100.0),
    ParamSpec('settle_s', _DET.settle_s,
              'confirmation is held this long after the inputs stop changing, s',
              0.0, 86400.0),
    ParamSpec('flow_correction', _DET.flow_correction,
              'move mu0 of the friction parameters with the pump flow (calibrated drift)'),
    ParamSpec('rereference', _DET.rereference,
              'after an operational change mu0 follows the estimates: calibrated (by as much '
              'as the calibration could be wrong at the flow) or none',
              choices=('calibrated', 'none')),
    ParamSpec('rereference_settle_s', _DET.rereference_settle_s,
              'mu0 follows from the start of a hold until this long after its end, s',
              0.0, 86400.0),
    ParamSpec('rereference_time_constants', _DET.rereference_time_constants,
              'or, if longer, this many time constants of the well pressure (storage times '
              'the choke resistance) at the choke pressure and flow (0: never) [-]',
              0.0, 100.0),
    ParamSpec('rereference_spread', _DET.rereference_spread,
              'the bound of rereference=calibrated in calibration spreads [-]', 0.0, 100.0),
    ParamSpec('regime_bound', _DET.regime_bound,
              'beyond the sweep the bound of each friction parameter is at least how far any '
              'steady friction law could take it there'),
    ParamSpec('bias_after_s', _DET.bias_after_s,
              'a warning that fits no incident for this long is an operating-point bias: '
              'mu0 takes the shift until the next operational change (0: never), s',
              0.0, 86400.0),
    ParamSpec('raise_explained', _DET.raise_explained,
              'from a quiet state raise only a change that half a confirmation isolated '
              'plausibly as one incident; until then it is a warning'),
    ParamSpec('noise_scaling', _DET.noise_scaling,
              'the fault-free noise of the friction parameters follows the flow: friction '
              '(grown by the friction ratio below the baseline flow) or none',
              choices=('friction', 'none')),
    ParamSpec('threshold', _DET.threshold,
              'how the thresholds are learned: null_law (the P_FA quantile of g under H0 '
              'given the covariance of the baseline window means) or weibull (the paper, eq. 14)',
              choices=('null_law', 'weibull')),
    ParamSpec('significance_sigma', _DET.significance_sigma,
              'a mean shift counts as changed beyond this many fault-free std [-]',
              0.0, 1000.0),
    ParamSpec('flow_balance_sigma', _DET.flow_balance_sigma,
              "the flow-balance test: a shift of the flow difference's window mean of this "
              'many of its fault-free window-mean std counts as h_D on its own; 0: off [-]',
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
              'without a baseline file, learn the baseline over baseline_learn_s of the '
              "observer's run (as review --baseline does)"),
    ParamSpec('baseline_learn_s', [300.0, 2400.0],
              "[start, end] of the fault-free interval learned on start, s of the observer's "
              'run (from the first estimate if it came later than start)'),
    ParamSpec('baseline_learn_duration_s', 2100.0,
              'how long packoff/learn_baseline learns from the call on, s of estimate time',
              1.0, 864000.0, runtime=True),
    ParamSpec('estimate_timeout_s', 2.0,
              'estimates older than this are reported stale on /diagnostics, s (wall)',
              0.01, 3600.0, runtime=True),
)

#: Every parameter name a node of this package knows (one params file serves both).
KNOWN = tuple(dict.fromkeys([s.name for s in OBSERVER + DETECTOR] + list(ROS_PARAMS)))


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
    """Raise ConfigError if a value of ``spec`` (override or set) is mistyped or out of range."""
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
    if spec.choices is not None and value not in spec.choices:
        raise ConfigError(f'parameter {spec.name!r} must be one of '
                          f'{", ".join(spec.choices)}, got {value!r}')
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
    """Build the DetectorConfig of a node's parameters (Υ_D and ``sign_free``: the defaults)."""
    names = {f.name for f in fields(DetectorConfig)} - {'directions', 'sign_free'}
    return DetectorConfig(**{k: v for k, v in values.items() if k in names})


# ---------------------------------------------------------------------- what the file says
def params_files(argv) -> list:
    """Return the ``--params-file`` paths of the ``--ros-args`` sections of ``argv``."""
    out = []
    inside = False
    argv = list(argv or ())
    for k, arg in enumerate(argv):
        if arg == '--ros-args':
            inside = True
        elif arg == '--':
            inside = False
        elif inside and arg == '--params-file' and k + 1 < len(argv):
            out.append(argv[k + 1])
    return out


def node_key_matches(key: str, fqn: str) -> bool:
    """Whether a params file's node key (``/**``, ``packoff_observer``, ``/*/x``) names ``fqn``."""
    key = key if key.startswith('/') else '/' + key
    rx = ''
    for tok in key.split('/')[1:]:
        rx += '(?:/[^/]+)*' if tok == '**' else '/' + re.escape(tok).replace(r'\*', '[^/]*')
    return re.fullmatch(rx, fqn) is not None


def file_node_keys(path) -> list:
    """Return the node keys of a ``ros__parameters`` file (empty if it cannot be read)."""
    import yaml

    try:
        with open(path, encoding='utf-8') as fh:
            doc = yaml.safe_load(fh)
    except (OSError, ValueError, yaml.YAMLError):
        return []
    return [str(k) for k in doc] if isinstance(doc, dict) else []


def missing_section_hint(fqn: str, argv) -> str:
    """Say which node names the params files hold when none of them names ``fqn`` ('' if one does).

    A file keyed ``observer:`` while the node is ``/packoff_observer`` gives the
    node none of its values; this names what the file holds and what to write.
    """
    files = params_files(argv)
    held = {}
    for path in files:
        keys = file_node_keys(path)
        if any(node_key_matches(k, fqn) for k in keys):
            return ''
        held[path] = keys
    if not files:
        return ''
    name = fqn.rsplit('/', 1)[-1]
    listing = '; '.join(f'{path} holds {", ".join(repr(k) for k in keys) or "no node"}'
                        for path, keys in held.items())
    return (f'no parameters for node {fqn} in the params file ({listing}): key them '
            f"'/**:' (every node) or '{name}:'")


def unknown_parameters(names, known=KNOWN) -> list:
    """Return one warning per name that no node of the package knows, naming the nearest known."""
    out = []
    for name in names:
        if name in known or name.startswith('qos_overrides.'):
            continue
        near = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
        hint = f"; did you mean '{near[0]}'?" if near else ''
        out.append(f"unknown parameter '{name}' ignored{hint}")
    return out


def declare_checked(node, specs, argv=None) -> dict:
    """:func:`declare`, and warn of unknown parameters and of a file keyed for other nodes.

    ``argv`` (default ``sys.argv``) is searched for ``--params-file`` to say
    which node names a file holds when none is this node's. A missing
    required parameter then names that cause in its one line.
    """
    import sys

    argv = sys.argv if argv is None else argv
    fqn = node.get_fully_qualified_name()
    hint = missing_section_hint(fqn, argv)
    if hint:
        node.get_logger().warning(hint)
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    for text in unknown_parameters(sorted(overrides)):
        node.get_logger().warning(text)
    try:
        values = declare(node, specs)
    except ConfigError as exc:
        raise ConfigError(f'{exc}; {hint}' if hint else str(exc)) from None
    watch(node, specs, values)
    return values


# ---------------------------------------------------------------------- at run time
def check_set(specs, params) -> str:
    """Return why ``ros2 param set`` of ``params`` is refused, '' if every one may be applied."""
    by_name = {s.name: s for s in specs}
    for prm in params:
        spec = by_name.get(prm.name)
        if spec is None:
            if prm.name in ROS_PARAMS:
                return f'{prm.name}: {READ_AT_START}'
            continue
        if not spec.runtime:
            return f'{prm.name}: {READ_AT_START}'
        try:
            _check_override(spec, prm)
        except ConfigError as exc:
            return str(exc)
    return ''


def watch(node, specs, values: dict) -> None:
    """Apply ``ros2 param set`` of a run-time parameter to ``values``; refuse the others.

    ``values`` is the dict :func:`declare` returned; a node reads its
    run-time parameters from it when it uses them, so a set takes effect at
    once. A parameter read only at start is refused with the reason
    (:data:`READ_AT_START`), so that no set reports success and does nothing.
    """
    from rcl_interfaces.msg import SetParametersResult

    names = {s.name for s in specs}

    def on_set(params):
        reason = check_set(specs, params)
        if reason:
            node.get_logger().warning(f'parameter set refused: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        for prm in params:
            if prm.name in names:
                values[prm.name] = prm.value
                node.get_logger().info(f'parameter {prm.name} = {prm.value!r} applied')
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)


def runtime_names(specs) -> tuple:
    """Names of the parameters ``ros2 param set`` applies at run time."""
    return tuple(s.name for s in specs if s.runtime)


def help_text(specs, usage: str, description: str) -> str:
    """``--help`` of a node: usage, what it does, every parameter with default, unit, range."""
    lines = [f'usage: {usage} [--ros-args [--params-file FILE] [-p NAME:=VALUE ...] '
             '[-r FROM:=TO ...]]', '', description, '',
             'parameters (SI units; the description ends with the unit; '
             '* = applied by ros2 param set at run time, the others are read at start):']
    width = max(len(s.name) for s in specs)
    for s in specs:
        if s.required:
            default = '(required)'
        elif isinstance(s.default, bool):
            default = 'true' if s.default else 'false'
        elif isinstance(s.default, str):
            default = repr(s.default)
        else:
            default = f'{s.default!r}'
        rng = '' if s.low is None or isinstance(s.default, bool) else \
            f' [{s.low:g}, {s.high:g}]'
        mark = '*' if s.runtime else ' '
        lines.append(f' {mark}{s.name:<{width}}  {default}{rng}')
        lines.append(f'   {"":<{width}}  {s.description}')
    lines.append('')
    lines.append('use_sim_time (default false): run on /clock, e.g. for a bag replayed with '
                 '--clock.')
    return '\n'.join(lines)


def wants_help(argv) -> bool:
    """Whether ``-h`` / ``--help`` comes before any ``--ros-args`` in ``argv`` (no argv[0])."""
    for arg in argv:
        if arg == '--ros-args':
            return False
        if arg in ('-h', '--help'):
            return True
    return False
