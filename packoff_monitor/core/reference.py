"""μ0 in use: the baseline's mean, moved with the pump flow, re-referenced after a change.

The paper keeps μ0 fixed. θ̂ of the friction terms drifts with the flow
(eq. 2 is only a fit), and a fault-free well shows a flow difference that
depends on the rate, so with ``flow_correction`` μ0 of θ_d, θ_b, θ_a,
θ_a1..θ_aN and Δq̂ follows :meth:`HydraulicsModel.expected_theta` and
:meth:`HydraulicsModel.expected_delta_q` at a low-passed pump flow (time
constant M samples) relative to the baseline's mean flow (departure from the
paper). :class:`FlowReference` is the one implementation, over n samples with
carried state; the detector's streaming path is n = 1.

That prediction is only as good as the calibration sweep: between its levels
it interpolates, beyond them it holds the end level, and on a mud whose
annulus flow turns from laminar to turbulent within the operating range θ̂
moves by several per cent between two levels (tens of the window mean's
fault-free σ). :class:`Settling` re-references μ0 after each known change
(``rereference``, departure from the paper): from the start of a hold until
``rereference_settle_s`` after its end, μ0 follows the estimates by as much as
the calibration could be wrong for that flow move
(:meth:`HydraulicsModel.calibration_spread`, times ``rereference_spread``)
and no further; what remains at the end is kept as an offset. A change larger
than the calibration's uncertainty - an incident during or right after the
operation - stays visible by the part that exceeds it.

About 540 lines: μ0's three parts (the flow-corrected reference, the
settling with its bounds and marginal test, the flow-scaled noise) share
their carried states and are read together; each departure's measurement is
written where it is made.
"""

from dataclasses import dataclass
import math

import numpy as np
from packoff_monitor.core.observer import first_order


@dataclass(slots=True)
class ReferenceState:
    """What :meth:`FlowReference.mu` carries between calls.

    Attributes
    ----------
    q_level_m3_s : float
        Low-passed pump flow, m³/s (NaN before the first sample).
    corr_q_m3_s : float
        Flow level the current correction was computed at, m³/s.
    corr_d, corr_i : ndarray or None
        Correction of μ0 of Θ_D (shape (4,)) and Θ_I (shape (N_a,)).
    offset_d, offset_i : ndarray
        Re-reference offsets (:class:`Settling`).
    """

    q_level_m3_s: float
    corr_q_m3_s: float
    corr_d: object
    corr_i: object
    offset_d: np.ndarray
    offset_i: np.ndarray


class FlowReference:
    """μ0 of Θ_D and Θ_I per sample for a baseline and a calibration.

    Parameters
    ----------
    model : HydraulicsModel
        ``expected_theta``.
    config : DetectorConfig
        ``flow_correction``, ``nominal_flow_m3_s``, ``window_samples``.
    baseline : Baseline
        μ0 and the flow it was learned at.
    """

    def __init__(self, model, config, baseline):
        self.model = model
        self.enabled = bool(config.flow_correction)
        self.threshold_m3_s = 1.0e-3 * config.nominal_flow_m3_s
        self.a_q = 1.0 - math.exp(-1.0 / config.window_samples)
        self.mu0_d = np.asarray(baseline.mu0_d, dtype=float)
        self.mu0_i = np.asarray(baseline.mu0_i, dtype=float)
        self.theta_ref = model.expected_theta(baseline.flow_ref_m3_s)
        self.delta_q_ref = model.expected_delta_q(baseline.flow_ref_m3_s)

    def new_state(self) -> ReferenceState:
        """State before the first sample."""
        return ReferenceState(math.nan, math.nan, None, None, np.zeros(len(self.mu0_d)),
                              np.zeros(len(self.mu0_i)))

    def _correction(self, q_level):
        corr = self.model.expected_theta(q_level) - self.theta_ref
        dq = self.model.expected_delta_q(q_level) - self.delta_q_ref
        return np.concatenate([corr[:3], [dq]]), corr[3:]

    def mu(self, q_p_m3_s, state: ReferenceState, location) -> tuple:
        """μ0 of n samples; advances ``state`` as n calls with one sample each would.

        Parameters
        ----------
        q_p_m3_s : ndarray, shape (n,)
            Pump flow, m³/s.
        state : ReferenceState
            Carried state, updated in place.
        location : LocationStatistics
            Projects μ0 of Θ_I onto the merged segments in use.

        Returns
        -------
        mu_d : ndarray, shape (4,) or (n, 4)
        mu_i : ndarray, shape (N_a,) or (n, N_a)
            One row per sample, or one for all when the correction is constant.
        levels : list of float, length n
            The low-passed pump flow at each sample, m³/s.
        """
        ql = state.q_level_m3_s
        if not math.isfinite(ql):
            ql = float(q_p_m3_s[0])
        a_q = self.a_q
        levels = [ql := ql + a_q * (q - ql) for q in q_p_m3_s.tolist()]
        state.q_level_m3_s = ql
        base_d = self.mu0_d + state.offset_d
        base_i = location.project(self.mu0_i + state.offset_i)
        if not self.enabled:
            return base_d, base_i, levels
        thr = self.threshold_m3_s
        table = [(state.corr_d, state.corr_i)]
        which = []
        cq = state.corr_q_m3_s
        for lv in levels:
            if not abs(lv - cq) < thr:
                table.append(self._correction(lv))
                cq = lv
            which.append(len(table) - 1)
        state.corr_q_m3_s = cq
        state.corr_d, state.corr_i = table[-1]
        if len(table) == 1:
            return base_d + state.corr_d, base_i + location.project(state.corr_i), levels
        if table[0][0] is None:
            table[0] = table[1]                 # never indexed: the first level computes one
        mu_d = base_d + np.array([c[0] for c in table])[which]
        mu_i = base_i + np.array([location.project(c[1]) for c in table])[which]
        return mu_d, mu_i, levels


@dataclass(slots=True)
class SettleState:
    """What :class:`Settling` carries between calls.

    Attributes
    ----------
    active : bool
        The last sample was settling.
    last_end_s : float
        Time of the last hold's end, s.
    until_s : float
        Settle at least until this time, s (after an alarm raised while settling
        cleared, :meth:`Settling.clear_alarm`).
    mean : ndarray or None
        The shift from the calibrated μ0, low-passed over the settling so far.
    bound : ndarray or None
        The bound at the last settling sample.
    alarm : bool
        An alarm raised while settling stands: settling goes on until it clears
        (:meth:`Settling.settling`).
    """

    active: bool = False
    last_end_s: float = -math.inf
    until_s: float = -math.inf
    mean: object = None
    bound: object = None
    alarm: bool = False


class Settling:
    """Re-reference μ0 after a known change, within what the calibration could be wrong.

    Parameters
    ----------
    model : HydraulicsModel
        ``calibration_spread`` and the sweep's levels.
    config : DetectorConfig
        ``rereference`` (``'none'`` or ``'calibrated'``), ``rereference_settle_s``,
        ``rereference_spread``, ``sample_rate_hz``.
    baseline : Baseline
        The flow μ0 was learned at.
    n_d : int
        Components of Θ_D in a row (the rest are Θ_I).

    Notes
    -----
    A sample is *settling* while confirmation is held and for
    ``rereference_settle_s`` after the hold's end. There, with e the shift
    of the window mean from μ0 as the calibration predicts it (the baseline's
    μ0 moved by the calibrated drift, without any offset), μ0 moves by
    clip(e, -b, b) per component, b = ``rereference_spread`` × the larger
    calibration spread at the baseline's flow and at the current one, scaled
    by how far the flow is from the baseline's in sweep level spacings (at
    most 1): at the baseline's flow the calibration is exact by construction,
    so nothing is absorbed there. To the bound of each friction term (not of
    Δq̂) adds |p̂_c - p̂_c,ref| / β, p̂_c,ref the baseline's choke pressure and
    β the well file's bulk modulus (departure). The mud is denser by Δp/β at
    a higher back-pressure, and each friction term moves with the density by
    up to that share, up or down with the flow regime: at a fixed volume
    flow a turbulent friction grows about as ρ, at a fixed mass flow it
    falls as 1/ρ. The calibration sweep, run at one back-pressure, does not
    see it; a +100 bar choke step on a development well (β 2.1 GPa, Δp/β
    0.47 %) moved θ̂_d by +0.5 %, 7 σ of its window mean, for as long as the
    pressure stayed. The components within their bound are then
    unknown, not zero: the detector tests the others with their marginal
    covariance (:func:`marginal_g`), since testing a shift of θ̂_d alone
    against an S in which it moves with θ̂_a would read 3 σ as g of several
    hundred. When settling ends, clip(m, -b, b) stays as μ0's offset until
    the next change, m the shift low-passed over the settling samples (time
    constant :data:`FOLLOW_TIME_CONSTANT_S`), so that one window's noise is
    not kept. The offset is always taken against the baseline's μ0, never
    added to the previous one, so the noise of many changes does not
    accumulate. Element-wise in the samples (the low-pass a first-order
    recursion per component): the same floats for any n.
    """

    #: Time constant of the low-pass of the shift kept when settling ends, s.
    FOLLOW_TIME_CONSTANT_S = 30.0

    def __init__(self, model, config, baseline, n_d: int = 4):
        self.mode = config.rereference
        if self.mode not in ('none', 'calibrated'):
            raise ValueError(f"rereference must be 'none' or 'calibrated', got {self.mode!r}")
        self.model = model
        self.settle_s = float(config.rereference_settle_s)
        self.kappa = float(config.rereference_spread)
        self.regime = bool(config.regime_bound)
        self.n_d = int(n_d)
        self.a_follow = 1.0 - math.exp(
            -1.0 / (config.sample_rate_hz * self.FOLLOW_TIME_CONSTANT_S))
        lo, hi = model.flow_range_m3_s
        n_lv = len(model.calibration.flow_levels_m3_s)
        self.spacing = (hi - lo) / (n_lv - 1) if n_lv > 1 else math.nan
        self.q_ref = float(baseline.flow_ref_m3_s)
        self.spread_ref = model.calibration_spread(self.q_ref)
        p_ref = baseline.choke_pressure_ref_pa
        self.p_ref = math.nan if p_ref is None else float(p_ref)
        self.inv_beta = 1.0 / float(model.well.bulk_modulus_pa)
        self.k_tau = float(config.rereference_time_constants)
        self.c_total = model.drillstring_compliance_m3_pa + model.annulus_compliance_m3_pa
        self.p_c0 = float(model.well.choke_downstream_pressure_pa)
        self._cache = {}
        self._marginal = {}

    #: Settling after an alarm raised while settling has cleared, s: three time
    #: constants of the shift's low-pass, started afresh at the clear.
    after_alarm_s = 3.0 * FOLLOW_TIME_CONSTANT_S

    def clear_alarm(self, state: SettleState, t_s: float) -> None:
        """Settle :attr:`after_alarm_s` more: the alarm raised while settling cleared at ``t_s``.

        The low-pass of the shift starts again at the next settling sample, so
        that the offset kept is the level after the incident.
        """
        state.alarm = False
        state.until_s = max(state.until_s, float(t_s) + self.after_alarm_s)
        state.mean = None

    @property
    def enabled(self) -> bool:
        """Tell whether μ0 is re-referenced at all."""
        return self.mode != 'none'

    def new_state(self) -> SettleState:
        """State before the first sample."""
        return SettleState()

    def duration_s(self, p_c_pa, flow_m3_s) -> np.ndarray:
        """How long μ0 follows after a hold's end at choke pressure p̂_c and flow q, s.

        ``rereference_settle_s``, or ``rereference_time_constants`` time
        constants τ = C R of the well's pressure if longer: C = k_d V_d/β +
        k_a V_a/β the storage the pressures fill (all move with p_c at a fixed
        flow), R = dp_c/dq_c = 2 (p_c - p_c,0)/q the choke's incremental
        resistance (q_c = g_c sqrt(p_c - p_c,0)), q the flow through the choke
        (pump and back-pressure pump). Until the well has settled the local
        annulus flows are short of the pump flow, and beyond the sweep, where
        a friction may be far steeper than the calibrated law, θ̂ moves with
        them. Departure (not in the paper): on a development well (8.5" hole,
        heavy mud, a fixed choke at 20 %, p_c 275 bar at 1335 L/min) τ was
        about 100 s; 300 s after a flow step the choke flow was still 5 L/min
        short of the pump's, and the annulus terms, 25-30 % above the
        continued law, drifted on by about 1 % after the settling ended
        (pack-offs raised). Element-wise in the samples.
        """
        q = np.asarray(flow_m3_s, dtype=float)
        if self.k_tau <= 0.0:
            return np.full(q.shape, self.settle_s)
        dp = np.maximum(np.asarray(p_c_pa, dtype=float) - self.p_c0, 0.0)
        # No τ at a flow below MIN_FLOW_M3_S; a NaN p̂_c or flow gives NaN, which fmax drops.
        tau = np.where(q > self.MIN_FLOW_M3_S,
                       (2.0 * self.c_total) * dp / np.maximum(q, self.MIN_FLOW_M3_S), 0.0)
        return np.fmax(self.settle_s, self.k_tau * tau)

    #: Below this flow through the choke no time constant is taken, m³/s (50 L/min).
    MIN_FLOW_M3_S = 50.0e-3 / 60.0

    def settling(self, t_s, holds, state: SettleState, p_c_pa=math.nan,
                 flow_m3_s=math.nan) -> np.ndarray:
        """Which of n samples settle; advances ``state.last_end_s``.

        A sample settles while held, and after the last hold's end for
        :meth:`duration_s` at its own p̂_c and flow (``rereference_settle_s``
        where they are NaN).

        While ``state.alarm`` (an alarm raised during a settling stands; the
        detector sets and clears it, :meth:`Detector._follow_alarm`) every
        sample settles: an incident that began during the change is in the
        shift μ0 follows within its bound, and keeping that as the offset when
        the settling ended would leave its opposite standing once the incident
        is over (the alarm would never clear). Settling on until the alarm
        clears keeps the offset to what remains when the incident has gone.
        """
        t = np.asarray(t_s, dtype=float)
        ends = np.where(holds.hold_end, t, -math.inf)
        last = np.maximum.accumulate(np.concatenate(([state.last_end_s], ends)))[1:]
        state.last_end_s = float(last[-1])
        out = (holds.holding | (t < last + self.duration_s(p_c_pa, flow_m3_s))
               | (t < state.until_s))
        if state.alarm:
            out[:] = True
        return out

    @staticmethod
    def cuts(settling, state: SettleState) -> list:
        """Sample indices where settling ends (the offset changes there)."""
        prev = np.concatenate(([state.active], settling[:-1]))
        return np.flatnonzero(prev & ~settling).tolist()

    def keep(self, state: SettleState, ref_state: ReferenceState) -> None:
        """Settling has ended: its last adjustment becomes μ0's offset."""
        if state.mean is not None:
            o = np.clip(state.mean, state.bound[0], state.bound[1])
            ref_state.offset_d = o[:self.n_d].copy()
            ref_state.offset_i = o[self.n_d:].copy()
        state.active, state.mean, state.bound = False, None, None

    #: The bound is computed at the flow level rounded to this, m³/s (1 L/min): finer
    #: than the spread changes, coarse enough that a steady flow reuses it.
    BOUND_RESOLUTION_M3_S = 1.0e-3 / 60.0
    #: ... and at the choke pressure rounded to this, Pa (0.5 bar: 3·10⁻⁵ of the
    #: density at β = 1.5 GPa, a twentieth of θ̂_d's fault-free window sd).
    BOUND_RESOLUTION_PA = 0.5e5

    def bounds(self, q_m3_s: float, r: int, p_c_pa: float = math.nan) -> np.ndarray:
        """Return (lo, hi) at flow level q and choke pressure p_c, shape (2, r).

        -b and b, what the calibration could be wrong by there (the class's
        Notes; a NaN p_c, or a baseline without its choke pressure, adds no
        density share), hi raised beyond the sweep to the regime bound
        (:meth:`HydraulicsModel.regime_bound`).
        """
        step = self.BOUND_RESOLUTION_M3_S
        dp = abs(float(p_c_pa) - self.p_ref)
        dp_key = int(round(dp / self.BOUND_RESOLUTION_PA)) if math.isfinite(dp) else 0
        key = (int(round(float(q_m3_s) / step)), dp_key, r)
        b = self._cache.get(key)
        if b is not None:
            return b
        q_m3_s = key[0] * step
        model = self.model
        n_t = len(model.terms)
        s = np.maximum(self.spread_ref, model.calibration_spread(q_m3_s))
        moved = (min(1.0, abs(q_m3_s - self.q_ref) / self.spacing) if self.spacing > 0
                 else 0.0)
        b = np.empty(r)
        # Θ_D = [θ_d, θ_b, θ_a, Δq̂], Θ_I = θ_a1..θ_aN (terms 3..).
        b[:self.n_d] = (s[0], s[1], s[2], s[n_t])
        b[self.n_d:] = s[3:n_t][:r - self.n_d]
        b *= self.kappa * moved
        density = dp_key * self.BOUND_RESOLUTION_PA * self.inv_beta
        b[:self.n_d - 1] += density
        b[self.n_d:] += density
        out = np.stack([-b, b])
        if self.regime:
            # Beyond the sweep θ may stand above the continued law by a flow regime's change.
            g = model.regime_bound(q_m3_s) * moved
            reg = np.zeros(r)
            reg[:self.n_d - 1] = g[:3]
            reg[self.n_d:] = g[3:n_t][:r - self.n_d]
            out[1] = np.maximum(b, reg)
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[key] = out
        return out

    def adjust(self, settling, full, shifts_d, shifts_i, ref_state: ReferenceState, levels,
               p_c_pa, state: SettleState):
        """Return the adjustment of μ0 of n samples (all with one offset), and where it is short.

        ``settling``, ``full`` (bool, (n,)); ``shifts_d`` (n, 4), ``shifts_i``
        (n, r - 4): the samples' shifts from μ0 in use, which holds the offset
        of ``ref_state``; ``levels`` (n,): the low-passed pump flow; ``p_c_pa``
        (n,): the choke pressure p̂_c. Returns
        None when no sample settles (nothing to adjust, nothing is done), else
        ``(adj, beyond)``: what to add to μ0 in use (and to take from the
        shifts), shape (n, r), and the components whose shift exceeds the
        bound (bool (n, r); none outside settling). Advances ``state``.
        """
        if not settling.any():
            state.active = False
            return None
        shifts = np.hstack([shifts_d, shifts_i])
        offset = np.concatenate([ref_state.offset_d, ref_state.offset_i])
        n, r = shifts.shape
        adj = np.zeros((n, r))
        beyond = np.zeros((n, r), dtype=bool)
        use = settling & full
        if use.any():
            idx = np.flatnonzero(use)
            e = shifts[idx] + offset
            b = np.array([self.bounds(q, r, p) for q, p in
                          zip(np.asarray(levels)[idx].tolist(),
                              np.asarray(p_c_pa, dtype=float)[idx].tolist())])
            lo, hi = b[:, 0], b[:, 1]
            adj[idx] = np.clip(e, lo, hi) - offset
            beyond[idx] = (e < lo) | (e > hi)
            m0 = state.mean if state.mean is not None else e[0]
            m = first_order(np.full_like(e, 1.0 - self.a_follow), self.a_follow * e,
                            np.asarray(m0, dtype=float))
            state.mean, state.bound = m[-1].copy(), b[-1].copy()
        state.active = bool(settling[-1])
        return adj, beyond

    def marginal_g(self, delta, beyond, s_inv, window: int) -> np.ndarray:
        """Return :func:`marginal_g`, its matrices cached in this object (per S⁻¹ and mask)."""
        return marginal_g(delta, beyond, s_inv, window, self._marginal)


def _marginal_matrix(p: np.ndarray, u: np.ndarray, cache: dict) -> np.ndarray:
    """(S_UU)⁻¹ from P = S⁻¹: the Schur complement, cached in ``cache`` per (P, U)."""
    key = (p.tobytes(), u.tobytes())
    k = cache.get(key)
    if k is None:
        k = p[np.ix_(u, u)]
        if not u.all():
            k = k - p[np.ix_(u, ~u)] @ np.linalg.pinv(p[np.ix_(~u, ~u)]) @ p[np.ix_(~u, u)]
        if len(cache) > 4096:
            cache.clear()
        cache[key] = k
    return k


def marginal_g(delta, beyond, s_inv, window: int, cache=None) -> np.ndarray:
    """Return g of n shifts (n, r) over only their ``beyond`` components, the others free.

    With the components A within their bound unknown, the GLR of the rest U
    is (M/2) d_Uᵀ (S_UU)⁻¹ d_U, (S_UU)⁻¹ = P_UU - P_UA P_AA⁻¹ P_AU the Schur
    complement of P = S⁻¹ (the quadratic form minimised over d_A); 0 when
    every component is within its bound. ``cache`` (a dict) keeps the
    matrices between calls (:meth:`Settling.marginal_g` passes its own).
    """
    cache = {} if cache is None else cache
    p = np.asarray(s_inv, dtype=float)
    n, r = delta.shape
    g = np.zeros(n)
    if n == 0:
        return g
    codes = beyond.astype(np.int64) @ (1 << np.arange(r, dtype=np.int64))
    for code in np.unique(codes).tolist():
        if code == 0:
            continue
        rows = np.flatnonzero(codes == code)
        u = np.array([(code >> j) & 1 for j in range(r)], dtype=bool)
        k = _marginal_matrix(p, u, cache)
        d = delta[rows][:, u]
        g[rows] = 0.5 * window * np.einsum('ij,jk,ik->i', d, k, d)
    return g


#: Friction terms whose ratio scales each component of Θ_D (θ_d, θ_b, θ_a, and θ_a's for Δq̂).
_THETA_D_TERMS = np.array([0, 1, 2, 2])


class FlowNoise:
    """How many times the fault-free noise of Θ_D and Θ_I at a flow exceeds the baseline's.

    Parameters
    ----------
    model : HydraulicsModel
        ``friction_pa`` of every term.
    config : DetectorConfig
        ``noise_scaling`` (``'friction'`` or ``'none'``).
    baseline : Baseline
        The flow S was learned at.

    Notes
    -----
    θ̂_j is a pressure residual divided by the friction f_j(q) it scales
    (eq. 1-2), so with the noise of the pressures unchanged its noise grows
    as f_j(q_ref) / f_j(q) when the pump slows (departure from the paper,
    whose S is fixed). Measured on the development wells, the noise of
    10 s means at 1120 L/min against a baseline at 1430 L/min was 1.2-1.4 ×
    (the friction ratio: 1.6 ×), and the baseline's S read that noise as
    g above h on a tenth of the samples for half an hour. The scale is never
    below 1: at flows above the baseline's the pump's own noise grows, and
    on one development well the noise rose 1.3-1.6 × at higher flows where
    the friction predicted 0.7-0.9 ×. Δq̂, estimated from the same pressures
    through the annulus balance, takes the annulus scale; Θ_I, whose
    components may be merged segments, the largest of its segments'.
    Element-wise in the samples: the same floats for any n.
    """

    def __init__(self, model, config, baseline):
        mode = config.noise_scaling
        if mode not in ('none', 'friction'):
            raise ValueError(f"noise_scaling must be 'none' or 'friction', got {mode!r}")
        self.enabled = mode == 'friction'
        self.model = model
        self.f_ref = np.asarray(model.friction_pa(float(baseline.flow_ref_m3_s)), dtype=float)
        self._floor = 1.0e-3 * np.abs(self.f_ref)

    def scales(self, levels) -> tuple:
        """Return the scales of n samples at low-passed pump flows ``levels`` (m³/s).

        Returns
        -------
        scale_d : ndarray, shape (n, 4), or None
            Per component of Θ_D (None when disabled: 1 everywhere).
        scale_i : ndarray, shape (n, 1), or None
            For every component of Θ_I.
        """
        if not self.enabled:
            return None, None
        f = self.model.friction_pa(np.asarray(levels, dtype=float))
        f_ref = self.f_ref
        # Pump off: the friction vanishes; the ratio is capped (the sample is held then).
        r = np.maximum(1.0, f_ref / np.maximum(f, self._floor))
        return r[:, _THETA_D_TERMS], r[:, 3:].max(axis=1, keepdims=True)
