# packoff_monitor: parameters of the observer and detector nodes.
#
#   ros2 run packoff_monitor observer --ros-args --params-file packoff_monitor.params.yaml
#   ros2 run packoff_monitor detector --ros-args --params-file packoff_monitor.params.yaml
#
# Installed as share/packoff_monitor/config/packoff_monitor.params.yaml. One file serves
# both nodes ("/**" matches any node name); a node ignores the keys it does not use.
# SI units (docs/interface.md). The defaults below are the ones the offline review uses, so that a
# bag replayed through the nodes and the same bag reviewed offline give the same diagnosis.
# `ros2 param describe /packoff_observer <name>` shows each parameter's unit and range;
# `ros2 run packoff_monitor observer --help` lists them all. `ros2 param set` applies
# stale_timeout_s, baseline_learn_duration_s and estimate_timeout_s at once and refuses the
# others with the reason (they are read at start). A key no node knows is warned at start.
/**:
  ros__parameters:
    # --- both nodes ---------------------------------------------------------------------
    well_file: /etc/packoff_monitor/well.yaml          # required: the well file (docs/interface.md)
    calibration_file: /etc/packoff_monitor/calibration.yaml   # required: from `calibrate`
    sample_rate_hz: 10.0            # Hz, zero-order-hold sampling of the rig topics
    nominal_flow_m3_s: 0.016666666666666666   # m3/s (1000 L/min)
    hardware_id: rig                # hardware_id of the /diagnostics statuses
    diagnostics_period_s: 1.0       # s (wall), /diagnostics and the alarm heartbeat
    tick_s: 1.0                     # s, the samples / estimates due processed as one block
                                    # per tick (0: each as it comes; a verdict up to a tick later)

    # --- observer: adaptive observer tuning (eq. 3) --------------------------------------
    theta_time_constant_s: 5.0      # s, theta_d, theta_b, theta_a at the nominal flow
    segment_time_constant_s: 5.0    # s, theta_a,i
    max_time_constant_s: 18.0       # s, never slower at a low flow (0: no bound)
    state_gain_1_s: 1.0             # 1/s, K_x
    flow_time_constant_s: 10.0      # s, low-pass of the flow difference
    min_flow_m3_s: 0.0016666666666666668   # m3/s (100 L/min): below, estimates are invalid
    warmup_s: 60.0                  # s, estimates invalid after start
    momentum_gain_1_s: 0.0          # 1/s
    # --- observer: inputs ---------------------------------------------------------------
    stale_timeout_s: 1.0            # s, an input older than this is stale on /diagnostics
    input_best_effort: false        # true: best-effort subscriptions (match any publisher);
                                    # /diagnostics names a best-effort publisher this misses
    mpd_setpoint: false             # true: the MPD system publishes its set point on
                                    # rig/mpd/pressure_setpoint (NaN when not in automatic)
    input_queue_depth: 10000        # messages per rig topic subscription
    clock_best_effort: false        # true for `ros2 bag play --clock` (best-effort /clock)
    sim_sample_delay_s: 10.0        # s of sim time, only with use_sim_time (replay)
    sim_silence_s: 10.0             # s of wall time, only with use_sim_time (replay)
    # --- observer: input screening (as the offline review) ----------------------------
    spike_window: 31                # samples, Hampel window of the spike test (odd)
    spike_sigma: 8.0                # robust std (1.4826 MAD) beyond which a value is a spike
    spike_floor_pa: 50000.0         # Pa (0.5 bar), smallest spike threshold of a pressure
    spike_floor_m3_s: 8.333333333333333e-05   # m3/s (5 L/min), ... of a flow
    frozen_s: 10.0                  # s, a pressure repeating exactly this long is frozen
    out_after_s: 5.0                # s masked: an annulus sensor out of use, segments merged
    back_after_s: 30.0              # s of good values: back in use

    # --- detector: GLRT, confirmation, isolation (Sec. 3) --------------------------------
    window_samples: 100             # samples, GLRT window M
    p_fa: 1.0e-06                   # [-], false-alarm probability of the thresholds
    confirm_samples: 100            # samples above threshold before an alarm (10 s)
    strong_factor: 4.0              # [-], g beyond 4 h confirms sooner (0: by count)
    clear_samples: 600              # samples below the clearing level before it clears
    clear_fraction: 0.8             # [-], clearing level / threshold
    detect_on_location: true        # also raise on the location test
    change_lookback_s: 10.0         # s
    flow_change_m3_s: 8.333333333333333e-05    # m3/s (5 L/min): a known flow change
    flow_change_fraction: 0.005     # [-], ... or this fraction of the flow, if more
    choke_change_pct: 2.0           # %, a known choke move (at choke_reference_pct)
    choke_reference_pct: 50.0       # %, a move counts relative to the opening (0: in points)
    setpoint_change_pa: 50000.0     # Pa (0.5 bar), a known MPD set-point move
    pressure_tail_pa: 100000.0      # Pa (1 bar in 10 s): a hold lasts while the well pressurises
    settle_s: 90.0                  # s, confirmation held after a known change
    flow_correction: true
    rereference: calibrated         # mu0 after a change: calibrated | none
    rereference_settle_s: 300.0     # s, mu0 follows until this long after a hold
    rereference_time_constants: 5.0 # [-], or this many time constants of the well pressure
    rereference_spread: 2.0         # [-], bound in calibration spreads
    regime_bound: true              # beyond the sweep: bound by any steady friction law
    raise_explained: true           # raise only a change that fits an incident
    bias_after_s: 300.0             # s, a warning fitting no incident: new reference
    noise_scaling: friction         # noise of theta at a lower flow: friction | none
    threshold: null_law             # h: null_law (g's law under H0) | weibull (paper)
    significance_sigma: 3.0         # [-]
    flow_balance_sigma: 20.0        # [-], a flow-difference shift this many std is h_D (0: off)
    magnitude_time_constant_s: 10.0 # s, low-pass of the pack-off magnitude
    # --- detector: baseline (mu0, S, thresholds) ----------------------------------------
    baseline_file: /var/lib/packoff_monitor/baseline.yaml   # loaded if present, else written
    event_log_file: /var/lib/packoff_monitor/events.jsonl   # durable alarm log ('' = none)
    learn_baseline_on_start: true   # without a baseline file: learn over baseline_learn_s
    baseline_learn_s: [300.0, 2400.0]   # s of the observer's run (review's default)
    baseline_learn_duration_s: 2100.0   # s, learning time of packoff/learn_baseline
    estimate_timeout_s: 2.0         # s (wall), estimates older than this are stale
