"""What the detector is tuned with and what it reads: config, incidents, estimate columns.

Shared by every part of the detector (:mod:`~packoff_monitor.core.baseline`,
:mod:`~packoff_monitor.core.isolation`, :mod:`~packoff_monitor.core.holds`,
:mod:`~packoff_monitor.core.confirmation`, :mod:`~packoff_monitor.core.detector`).
"""

from dataclasses import dataclass, field

import numpy as np
from packoff_monitor.core.observer import estimate_labels

#: Incidents the type test (eq. 11) chooses among, in the column order of Υ_D.
INCIDENTS = ('lost_circulation', 'drillstring_washout', 'gas_influx', 'bit_nozzle_plugging',
             'pack_off')

#: Rows of Υ_D: the components of Θ_D (eq. 10).
THETA_D_LABELS = ('theta_d', 'theta_b', 'theta_a', 'delta_q_m3_s')

#: Change directions of Θ_D = [θ̂_d, θ̂_b, θ̂_a, Δq̂ / q_nom] per incident (columns of
#: Υ_D, eq. 9), in relative units: θ [-], flow difference as a fraction of the
#: nominal flow. See :class:`DetectorConfig` for where each column comes from.
#:
#: Paper Table 1 / eq. (9) gives sign patterns; these are what each incident
#: does to the estimates on the simulated vertical paper well (docs/method.md,
#: "Isolation directions"), scaled so the defining component is ±1 (±2 for θ_b
#: of a washout, whose bit flow drop ε gives Δθ_b ≈ -2ε):
#:
#: * lost circulation: Δq̂ = -ε (defining); the annulus above the loss zone
#:   carries less flow, θ̂_a ≈ -ε (secondary, depends on the loss depth);
#: * washout: θ̂_b ≈ -2ε (defining, the leak short-circuits the bit), θ̂_d and
#:   θ̂_a drop over the parts below the leak (secondary), Δq̂ = 0;
#: * gas influx: Δq̂ > 0 (defining); θ̂_a *drops* - the gas lightens the
#:   annulus and the hydrostatic correction of y_a assumes liquid, which
#:   outweighs the friction of the faster flow (the paper's Table 1 has +);
#: * bit nozzle plugging: θ̂_b up only; pack-off: θ̂_a up only, Δq̂ = 0.
DEFAULT_DIRECTIONS = {
    'lost_circulation': (0.0, 0.0, -0.45, -1.0),
    'drillstring_washout': (-0.8, -2.0, -0.5, 0.0),
    'gas_influx': (0.0, 0.0, -0.45, 1.0),
    'bit_nozzle_plugging': (0.0, 1.0, 0.0, 0.0),
    'pack_off': (0.0, 0.0, 1.0, 0.0),
}

#: Components of Θ_D whose *sign* an incident does not fix, so the
#: plausibility rule does not test them (their entry in Υ_D still counts in
#: the score). A gas influx changes θ̂_a two ways at once: the added flow
#: raises the annulus friction (the paper's Table 1: +), the lighter column
#: lowers the hydrostatic term that y_a is corrected by (the simulated paper
#: well: -). Which wins depends on the depth, the mud and how far the gas has
#: risen and expanded: on shallow wells θ̂_a rises by 4-6 σ for the first
#: 20-45 s and falls later (docs/evaluation_random.md, "Gas influxes on
#: shallow wells"). Testing its sign ruled gas out in that window and left a
#: pack-off the one plausible type.
DEFAULT_SIGN_FREE = {
    'gas_influx': ('theta_a',),
}


@dataclass(frozen=True)
class DetectorConfig:
    """Tuning of the detector.

    Attributes
    ----------
    window_samples : int
        M, the GLRT moving window (eq. 7-8), samples.
    p_fa : float
        P_FA of the thresholds (eq. 14) [-].
    confirm_samples : int
        Consecutive samples of g above h before an alarm is raised.
    strong_factor : float
        Samples of a run above threshold where g exceeds this many times h
        count 1 + ln(g / (``strong_factor`` h)) each instead of 1 towards
        ``confirm_samples``, and such a run confirms once that sum reaches
        ``confirm_samples`` after half as many samples, half of them
        plausibly one type (and, for a pack-off, one segment): a change far beyond
        what the operations' transients reach is raised sooner (not in the
        paper; docs/method.md §5, "A change far above threshold is confirmed
        sooner"). 0: by count alone [-].
    clear_samples : int
        Samples of g below ``clear_fraction`` h before an alarm is cleared;
        samples between that level and h pause the count, a sample above h
        restarts it. At 600 (60 s at 10 Hz) a raise/clear/raise within 60 s
        is one alarm by construction.
    clear_fraction : float
        Hysteresis: the clearing level as a fraction of h [-].
    sample_rate_hz : float
        Rate of the estimates, Hz.
    nominal_flow_m3_s : float
        Scale of Δq̂ in the directions of Υ_D, m³/s.
    detect_on_location : bool
        Also raise on g_I > h_I (pack-offs in the upper segments show more
        clearly in Θ_I than in θ̂_a).
    change_lookback_s : float
        Inputs are compared with their value this long ago, s.
    flow_change_m3_s : float
        A known operational change: the 1 s mean pump flow moved by more
        than this within ``change_lookback_s``, m³/s (5 L/min; the 1 s mean
        of q_p has ~0.3 L/min of noise at 0.1 %).
    flow_change_fraction : float
        ... or by this fraction of the flow, if more [-] (a flow meter's noise
        is relative: at 3000 L/min the 1 s means of a 0.1 % meter differ by
        1.6 L/min (1 σ) 10 s apart, and 5 L/min would hold on noise).
    choke_change_pct : float
        ... or the choke opening moved by more than this at
        ``choke_reference_pct``, %.
    setpoint_change_pa : float
        On a well whose MPD system gives its set point: a set-point move of
        more than this starts a hold (and the choke's motion only extends
        one, :mod:`packoff_monitor.core.holds`), Pa (0.5 bar; 1 bar raised
        more false alarms on the development wells).
    pressure_tail_pa : float
        A hold the inputs started goes on while the choke pressure p̂_c still
        moves by more than this within ``change_lookback_s`` after the inputs
        stopped (:meth:`~packoff_monitor.core.holds.HoldRule._with_tail`): the
        well is still pressurising (a restart behind a fixed choke), Pa (1 bar);
        0: off.
    choke_reference_pct : float
        A choke move counts by its relative change of opening, the relative
        change of a linear trim's flow area (what moves the pressures):
        ``choke_change_pct`` at this opening, in proportion to the opening
        elsewhere (1 % at 25 %, 3 % at 75 %); openings below
        :data:`~packoff_monitor.core.holds.CHOKE_FLOOR_PCT` count as that
        (docs/method.md §5, "Holds"). 0: in points at any opening, %.
    settle_s : float
        Confirmation stays held this long after the inputs stop changing, s.
    flow_correction : bool
        Move μ0 of the friction parameters with the pump flow by the
        calibration's predicted drift (:meth:`HydraulicsModel.expected_theta`).
    rereference : str
        After a known change, μ0 (not S, not h) follows the estimates:
        ``'calibrated'``, by as much as the calibration could be wrong at the
        flow (:class:`~packoff_monitor.core.reference.Settling`); ``'none'``,
        never (the paper).
    rereference_settle_s : float
        μ0 follows from the start of a hold until this long after its end, s
        (the mud column of a deep well settles over minutes).
    rereference_time_constants : float
        ... or, if longer, this many time constants of the well's pressure at the
        choke pressure and flow (:meth:`~packoff_monitor.core.reference.Settling.duration_s`);
        0: ``rereference_settle_s`` alone [-].
    rereference_spread : float
        The bound is this many times the calibration's spread [-].
    regime_bound : bool
        Beyond the sweep, the bound of each friction parameter is at least
        how far any steady friction law could take it there
        (:meth:`HydraulicsModel.regime_bound`); False: the spread alone.
    significance_sigma : float
        A component of the mean shift counts as changed when it exceeds this
        many fault-free standard deviations (plausibility of an incident).
    flow_balance_sigma : float
        The flow-balance test: outside settling, a shift of Δq̂'s window mean
        of z of its own fault-free window-mean σ counts towards g_D as
        h_D (z/k)², k this level (:meth:`Detector.features`); 0: off [-].
    magnitude_time_constant_s : float
        Low-pass of F̂_po (eq. 15), s.
    anchor_after_s : float
        A standing alarm's shift is taken as the reference for further
        changes this long after it was raised (after a whole confirmation
        of its run, if ``strong_factor`` raised it sooner), s: a change on top of it
        (another incident, another segment) is then detected with the same
        window, threshold and confirmation as from a quiet state.
    on_top_fraction : float
        A change on top of a standing alarm must also be at least this
        fraction of the standing shift (whitened norm) [-]: the estimates of
        a large lasting shift drift by a few per cent while the observer
        settles, which the threshold alone would raise. The same fraction of
        the largest shift the alarm stood at bounds how far a component
        easing back may swing past μ0 and still count as easing.
    steady_after_s : float
        A standing alarm whose shift has not grown for this long (changes
        back towards μ0 do not count) says that it may be an operating-point
        change the baseline does not know, s.
    bias_after_s : float
        A warning that has stood this long outside holds and settling
        without fitting any incident is an operating-point bias: μ0 takes the
        current shift as its offset (until the next operational change) and
        a ``rereferenced`` event says so, s (0: never; docs/method.md §5).
    covariance : str
        S of eq. (7): ``'sample'`` (the paper: covariance of the estimates)
        or ``'window'`` (M × covariance of the M-sample moving means, i.e.
        the long-run covariance of the autocorrelated estimates).
    threshold : str
        How h is learned: ``'null_law'``, the P_FA quantile of g's law under
        H0 given the covariance of the baseline's window means
        (:class:`~packoff_monitor.core.glrt.NullLaw`); ``'weibull'``, eq. (14)
        (the paper), never below the χ² value.
    raise_explained : bool
        From a quiet state, raise only once half a confirmation of the run's
        samples was plausibly isolated as one type (as a change on top of a
        standing alarm is); until then the change is a warning.
    noise_scaling : str
        How S follows the operating point: ``'friction'`` scales each
        friction parameter's part of S by the square of
        max(1, f_j(q_ref) / f_j(q)) at the low-passed pump flow q (θ̂_j is a
        pressure residual divided by f_j, so its noise grows as the flow and
        the friction drop; never below the baseline's, since pump noise grows
        with the flow), Δq̂'s by that of the annulus; ``'none'``, S is the
        baseline's at every flow (the paper).
    directions : dict of str to tuple of 4 float
        Columns of Υ_D per incident (see :data:`DEFAULT_DIRECTIONS`).
    sign_free : dict of str to tuple of str
        Per incident, the components (:data:`THETA_D_LABELS`) whose sign the
        plausibility rule does not test (see :data:`DEFAULT_SIGN_FREE`).
    """

    window_samples: int = 100
    p_fa: float = 1.0e-6
    confirm_samples: int = 100
    strong_factor: float = 4.0
    clear_samples: int = 600
    clear_fraction: float = 0.8
    sample_rate_hz: float = 10.0
    nominal_flow_m3_s: float = 1.0e-3 * 1000.0 / 60.0
    detect_on_location: bool = True
    change_lookback_s: float = 10.0
    flow_change_m3_s: float = 1.0e-3 * 5.0 / 60.0
    flow_change_fraction: float = 0.005
    choke_change_pct: float = 2.0
    choke_reference_pct: float = 50.0
    setpoint_change_pa: float = 0.5e5
    pressure_tail_pa: float = 1.0e5
    settle_s: float = 90.0
    flow_correction: bool = True
    rereference: str = 'calibrated'
    rereference_settle_s: float = 300.0
    rereference_time_constants: float = 5.0
    regime_bound: bool = True
    rereference_spread: float = 2.0
    significance_sigma: float = 3.0
    flow_balance_sigma: float = 20.0
    magnitude_time_constant_s: float = 10.0
    anchor_after_s: float = 30.0
    on_top_fraction: float = 0.05
    steady_after_s: float = 1800.0
    bias_after_s: float = 300.0
    covariance: str = 'sample'
    threshold: str = 'null_law'
    raise_explained: bool = True
    noise_scaling: str = 'friction'
    directions: dict = field(default_factory=lambda: dict(DEFAULT_DIRECTIONS))
    sign_free: dict = field(default_factory=lambda: dict(DEFAULT_SIGN_FREE))


@dataclass(frozen=True, slots=True)
class EstimateColumns:
    """Where the detector's inputs are in an estimate row, found by label.

    Attributes
    ----------
    labels : tuple of str
        :func:`packoff_monitor.core.observer.estimate_labels` of the well.
    theta_d : ndarray of int, shape (4,)
        Columns of Θ_D (:data:`THETA_D_LABELS`).
    theta_i : ndarray of int, shape (N_a,)
        Columns of Θ_I (``theta_a1..theta_aN``).
    q_p, u_c, q_bpp, setpoint, sensors_out : int
        Columns of the pump flow (m³/s), the choke opening (%), the
        back-pressure pump flow (m³/s), the MPD set point (Pa, NaN without
        one) and the mask of annulus sensors out of use.
    p_c : int
        Column of the observer's choke pressure p̂_c (Pa).
    """

    labels: tuple
    theta_d: np.ndarray
    theta_i: np.ndarray
    q_p: int
    u_c: int
    q_bpp: int
    setpoint: int
    sensors_out: int
    p_c: int

    @classmethod
    def of(cls, n_annulus: int) -> 'EstimateColumns':
        """Columns of the estimates of a well with ``n_annulus`` annulus sensors."""
        labels = estimate_labels(n_annulus)
        return cls(labels=labels,
                   theta_d=np.array([labels.index(x) for x in THETA_D_LABELS]),
                   theta_i=np.array([labels.index(f'theta_a{i + 1}')
                                     for i in range(n_annulus)]),
                   q_p=labels.index('q_p_m3_s'), u_c=labels.index('u_c_pct'),
                   q_bpp=labels.index('q_bpp_m3_s'),
                   setpoint=labels.index('mpd_setpoint_pa'),
                   sensors_out=labels.index('sensors_out'),
                   p_c=labels.index('p_c_hat_pa'))

    def finite_rows(self, values) -> np.ndarray:
        """Return which rows of ``values`` (n, n_labels) are finite but for the set point.

        The MPD set point is NaN on a rig without one (or while its controller
        is not in automatic control): that does not make an estimate unusable.
        """
        finite = np.isfinite(values)
        finite[:, self.setpoint] = True
        return finite.all(axis=1)

    @classmethod
    def from_labels(cls, labels) -> 'EstimateColumns':
        """Columns of estimates carrying ``labels``; ValueError if they are not the observer's."""
        n_annulus = sum(1 for x in labels if x.startswith('theta_a') and x != 'theta_a')
        cols = cls.of(n_annulus)
        if tuple(labels) != cols.labels:
            raise ValueError('estimates do not carry the observer labels')
        return cols
