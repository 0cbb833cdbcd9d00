"""Adaptive observer (eq. 3-4): friction parameters θ̂, flow difference Δq̂, states.

There is one observer step, :meth:`AdaptiveObserver.advance`: it takes the
:class:`ObserverState` before a block of n samples and returns the estimates
and the state after it, as ``scipy.signal.lfilter(b, a, x, zi=)`` returns
``zf``. :meth:`AdaptiveObserver.run` (the review's path) calls it on a series
in chunks, :meth:`AdaptiveObserver.update` (the nodes' path) with n = 1. In
the step, what depends on a sample alone is computed for all n samples at
once (element-wise, or one stacked matrix-vector product per sample); the
recursions run sample after sample (:func:`first_order` for θ̂,
:meth:`AdaptiveObserver._scan` for x̂ and Δq̂). No operation mixes samples in
a way that depends on n, so streaming, chunked and one pass agree bit for bit.

Size: about 700 lines, because the paper's departures (garbled matrices,
gains, Δq̂) are written at the lines that make them, and the estimate records
that the detector and the nodes code against live here with the step.
"""

from dataclasses import dataclass, field, replace
import math

import numpy as np
from packoff_monitor.core.hydraulics import HydraulicsModel
from packoff_monitor.core.screen import merged_groups
from packoff_monitor.rig import annulus_channel, channels, RigSample, RigSeries

#: Samples per call of the step in :meth:`AdaptiveObserver.run` (bounds its memory).
_CHUNK = 1 << 15


def estimate_labels(n_annulus: int) -> tuple:
    """Labels of :attr:`Estimate.values`, in their fixed order.

    ``theta_d, theta_b, theta_a, theta_a1..theta_aN`` [-], ``delta_q_m3_s``,
    ``p_p_hat_pa``, ``p_c_hat_pa``, ``q_b_hat_m3_s``, then the inputs
    ``q_p_m3_s``, ``u_c_pct`` (%), ``q_bpp_m3_s`` and ``mpd_setpoint_pa`` (the MPD
    controller's set point, NaN without one), and ``sensors_out``: the annulus sensors
    out of use (bit ``i - 1`` for sensor ``i``, :mod:`packoff_monitor.core.screen`),
    whose segments the estimate merges.
    """
    return (('theta_d', 'theta_b', 'theta_a')
            + tuple(f'theta_a{i + 1}' for i in range(n_annulus))
            + ('delta_q_m3_s', 'p_p_hat_pa', 'p_c_hat_pa', 'q_b_hat_m3_s', 'q_p_m3_s',
               'u_c_pct', 'q_bpp_m3_s', 'mpd_setpoint_pa', 'sensors_out'))


@dataclass(frozen=True)
class ObserverConfig:
    """Tuning of the adaptive observer.

    Attributes
    ----------
    sample_rate_hz : float
        Rate of the samples fed to :meth:`AdaptiveObserver.update`, Hz.
    theta_time_constant_s : float
        Time constant of θ̂_d, θ̂_b, θ̂_a at the nominal flow, s (γ = 1/τ).
    segment_time_constant_s : float
        Time constant of θ̂_a,i at the nominal flow, s.
    state_gain_1_s : float
        K_x of eq. (3a), same for the three states, 1/s.
    flow_time_constant_s : float
        Low-pass time constant of Δq̂, s.
    nominal_flow_m3_s : float
        q_nom, where the time constants hold, m³/s (1000 L/min).
    min_flow_m3_s : float
        Below this pump flow the friction is not observable: adaptation holds
        and estimates are marked invalid, m³/s (100 L/min).
    warmup_s : float
        Estimates are marked invalid for this long after the first good
        sample (start-up transients of the filters), s.
    momentum_gain_1_s : float
        Weight of the lumped momentum balance (the q_b row, eq. 3b first
        term) in the adaptation of θ̂_d, θ̂_b, θ̂_a, 1/s; 0 disables it.
    storage : str
        Compressibility term of Δq̂: ``'well'`` (drillstring and annulus,
        from all pressure sensors) or ``'choke'`` (annulus from p_c only, as
        eq. 1b).
    local_flow : bool
        Evaluate each friction term at the flow through its own part of the
        path: the pump flow less what the mud stores between the pump and
        there (from the pressures, low-passed with ``local_flow_time_constant_s``),
        instead of q_b := q_p everywhere (the paper). Equal to q_p at steady
        flow; during a choke or pump move the upper annulus carries less (or
        more) than the pump delivers for tens of seconds, which q_p read as a
        change of friction.
    max_time_constant_s : float
        The parameter law is never slower than this, s (0: no bound). At the
        gain of ``theta_time_constant_s`` at the nominal flow the time constant
        grows as 1/f̃² below it (about 90 s at 450 L/min on a well whose friction
        goes as q^1.8); bounded here by a fifth of the detector's 90 s hold
        (``settle_s``), so that θ̂ has converged to under 1 % of a change when
        the hold ends (docs/method.md §2).
    local_flow_time_constant_s : float
        Low-pass of the stored volumes whose rate the local flows take, s:
        that of the θ̂ it corrects (``theta_time_constant_s``), so that the
        correction keeps pace with the estimate; a longer one lags a choke
        move's storage and leaves it in θ̂, a shorter one adds the pressures'
        derivative noise (docs/method.md §2).
    """

    sample_rate_hz: float = 10.0
    theta_time_constant_s: float = 5.0
    segment_time_constant_s: float = 5.0
    state_gain_1_s: float = 1.0
    flow_time_constant_s: float = 10.0
    nominal_flow_m3_s: float = 1.0e-3 * 1000.0 / 60.0
    min_flow_m3_s: float = 1.0e-3 * 100.0 / 60.0
    warmup_s: float = 60.0
    momentum_gain_1_s: float = 0.0
    storage: str = 'well'
    local_flow: bool = True
    local_flow_time_constant_s: float = 5.0
    max_time_constant_s: float = 18.0


@dataclass(frozen=True)
class Estimate:
    """One observer output: ``values`` in :func:`estimate_labels` order, SI.

    ``valid`` is False when the sample was bad (NaN, pumps off; adaptation
    held) or within the warm-up.
    """

    t_s: float
    values: np.ndarray
    valid: bool


@dataclass(frozen=True)
class EstimateSeries:
    """Observer outputs as arrays: ``values`` shape (n, n_labels) in ``labels`` order.

    ``valid`` (bool, shape (n,)) is all True when not given.
    """

    t_s: np.ndarray
    values: np.ndarray
    labels: tuple
    valid: np.ndarray = field(default=None)

    def __post_init__(self):
        """Set ``valid`` to all True when not given."""
        if self.valid is None:
            object.__setattr__(self, 'valid', np.ones(len(self.t_s), dtype=bool))

    def __len__(self) -> int:
        """Return the number of samples."""
        return len(self.t_s)

    def column(self, label: str) -> np.ndarray:
        """Return the column named ``label``, a view."""
        return self.values[:, self.labels.index(label)]

    def estimate(self, k: int) -> Estimate:
        """Return sample ``k`` as an :class:`Estimate`."""
        return Estimate(float(self.t_s[k]), self.values[k].copy(), bool(self.valid[k]))

    def __iter__(self):
        """Iterate over the samples as :class:`Estimate` records."""
        for k in range(len(self)):
            yield self.estimate(k)

    def between(self, start: int, stop: int) -> 'EstimateSeries':
        """Return samples ``start:stop`` (copies), as :meth:`RigSeries.between`."""
        return EstimateSeries(self.t_s[start:stop].copy(), self.values[start:stop].copy(),
                              self.labels, self.valid[start:stop].copy())


@dataclass(frozen=True)
class ObserverState:
    """Everything the observer carries from one sample to the next (never mutated).

    Attributes
    ----------
    theta : ndarray, shape (n_terms,)
        θ̂ [-]; the segments merged by ``sensors_out`` hold one value.
    x_hat : ndarray, shape (3,)
        p̂_p (Pa), p̂_c (Pa), q̂_b (m³/s); non-finite: restart from the next
        good sample's measurements.
    n_good : int
        Good samples processed (warm-up).
    flow_lp_m3_s : float
        Low-passed q_c - q_bpp - q_p, m³/s (NaN before the first good sample).
    storage_lp_m3 : float
        Low-passed stored volume Σ (V/β) p̄, m³ (up to a constant).
    delta_q_m3_s : float
        Last Δq̂, m³/s.
    path_storage_lp_m3 : ndarray or None
        Low-passed volume stored in the drillstring and in each annulus
        segment, (V/β) p̄, shape (1 + N_a,), m³ (``local_flow``; None before
        the first good sample).
    sensors_out : int
        Annulus sensors out of use (:meth:`AdaptiveObserver.set_sensors_out`).
    """

    theta: np.ndarray
    x_hat: np.ndarray
    n_good: int = 0
    flow_lp_m3_s: float = math.nan
    storage_lp_m3: float = math.nan
    delta_q_m3_s: float = 0.0
    sensors_out: int = 0
    path_storage_lp_m3: object = None


@dataclass(frozen=True)
class _Layout:
    """What the annulus sensors out of use change in the step (one per ``sensors_out``).

    ``law_terms[l]``: the terms (θ̂ indices) adapted as one parameter by law
    ``l`` (its first term ``first[l]``, the others as (law, term) in
    ``extra``), ``term_law[j]``: the law of term j; ``need``: the columns a
    good sample must have finite; ``fill``: (column, below, above, weight) of
    each out-of-use sensor's pressure, interpolated by depth.
    """

    sensors_out: int
    law_terms: tuple
    term_law: np.ndarray
    identity: bool
    first: np.ndarray
    extra: tuple
    f_nom: np.ndarray
    gamma_dt: np.ndarray
    need: np.ndarray
    fill: tuple


_all_rows = np.logical_and.reduce


def first_order(c: np.ndarray, d: np.ndarray, y0: np.ndarray) -> np.ndarray:
    """Run y_k = c_k y_(k-1) + d_k column by column from y_(-1) = ``y0``; return y.

    ``c`` and ``d`` have shape (n, k), ``y0`` shape (k,). Each y_k is one
    multiply and one add, in the loop over samples for n ≤ k (numpy rows) and
    over columns otherwise (Python floats): the same IEEE operations, so y_k
    does not depend on n or on where a series is cut (tested).
    """
    n, k = d.shape
    out = np.empty((n, k))
    if n <= k:
        y = y0
        for i in range(n):
            y = out[i] = c[i] * y + d[i]
        return out
    for j in range(k):
        yj = float(y0[j])
        out[:, j] = [yj := cj * yj + dj for cj, dj in zip(c[:, j].tolist(), d[:, j].tolist())]
    return out


class AdaptiveObserver:
    """Adaptive observer of eq. (3) for the hydraulics of eq. (1).

    ``model`` (:class:`HydraulicsModel`) gives friction, hydrostatics and
    volumes, ``config`` the tuning. Where and why the step departs from the
    paper is written at the lines that do it, in :meth:`advance` and the
    methods it calls; docs/method.md §2 has the reasons at length. In short:
    the output-error law of eq. (3b) is a normalised gradient whose gain is a
    time constant (the paper's Λ = 5e-5 acts on unscaled Pa); x̂ follows
    eq. (3a, 4a) by forward Euler with q_b := q_p; Δq̂ uses the measured choke
    flow and the storage of the whole well, not eq. (1b)'s p_c alone. τ = 5 s
    (not longer): the GLRT window (10 s) does the averaging; longer time
    constants make the estimates strongly autocorrelated, so μ0 learned over a
    baseline has few independent samples and g under H0 grows heavy tails.

    A sample with a non-finite needed value, or with pump flow below
    ``min_flow_m3_s``, holds all states and parameters; its estimate repeats
    the last values with ``valid = False``. update() never raises on data.
    """

    def __init__(self, model: HydraulicsModel, config: ObserverConfig = ObserverConfig()):
        self.model = model
        self.config = config
        self.labels = estimate_labels(model.n_annulus)
        n_a = model.n_annulus
        self._col = {c.key: j for j, c in enumerate(channels(n_a))}
        self._width = len(self._col)
        lab = {name: j for j, name in enumerate(self.labels)}
        self._lab = lab
        n_terms = len(model.terms)
        self._n_terms = n_terms
        # (estimate column, sample column) of the inputs the estimate repeats.
        self._inputs = ((lab['q_p_m3_s'], self._col['pump_flow_m3_s']),
                        (lab['u_c_pct'], self._col['choke_opening_pct']),
                        (lab['q_bpp_m3_s'], self._col['backpressure_pump_flow_m3_s']),
                        (lab['mpd_setpoint_pa'], self._col['mpd_setpoint_pa']))
        # Columns of θ̂, Δq̂, x̂ in the estimate: what a bad sample holds.
        self._held_cols = np.array([lab[name] for name in self.labels[:n_terms]]
                                   + [lab['delta_q_m3_s'], lab['p_p_hat_pa'],
                                      lab['p_c_hat_pa'], lab['q_b_hat_m3_s']])
        self._dt = 1.0 / config.sample_rate_hz
        self._f_nom = np.asarray(model.friction_pa(config.nominal_flow_m3_s), dtype=float)
        if np.any(self._f_nom <= 0):
            bad = model.terms[int(np.argmin(self._f_nom))]
            raise ValueError(f'friction term {bad!r} is not positive at the nominal flow; '
                             'check the calibration')
        tau = np.full(n_terms, config.theta_time_constant_s, dtype=float)
        tau[3:] = config.segment_time_constant_s
        self._gamma_dt = self._dt / tau
        # The slowest gain the law may take (max_time_constant_s; 0: none).
        self._a_min = (self._dt / config.max_time_constant_s
                       if config.max_time_constant_s > 0 else 0.0)
        self._a_lp = 1.0 - math.exp(-self._dt / config.flow_time_constant_s)
        self._a_local = 1.0 - math.exp(-self._dt / config.local_flow_time_constant_s)
        self._ca = model.annulus_compliance_m3_pa
        self._cd = model.drillstring_compliance_m3_pa
        self._m = model.integrated_density_kg_m4
        self._annulus = [self._col[annulus_channel(i + 1).key] for i in range(n_a)]
        self._depths = np.append(model.sensor_depths_m, 0.0)
        # Stored volume of each part of the path, (V/β) p̄: the drillstring, then
        # annulus segment i between sensor i and the next one up (or the choke);
        # the whole path's Σ (V/β) p̄ is their sum.
        w_d, w_a = model.storage_weights_m3_pa()
        along = self._annulus + [self._col['choke_pressure_pa']]
        parts = np.zeros((1 + n_a, self._width))
        parts[0, [self._col['pump_pressure_pa'], self._col['drillstring_pressure_pa']]] = w_d
        parts[1:, along] = w_a
        self._w_parts = parts
        self._w_store = parts.sum(axis=0)
        # Flow through each friction term as the pump flow less the storage rate of
        # the parts upstream of it: term d at mid-drillstring, b at the bit, a at
        # mid-annulus, a_i at mid-segment i (segment 1 deepest), shape (n_terms, 1 + N_a).
        up = np.zeros((self._n_terms, 1 + n_a))
        up[0, 0] = 0.5
        up[1, 0] = 1.0
        up[2, 0], up[2, 1:] = 1.0, 0.5
        for i in range(n_a):
            up[3 + i, 0] = 1.0
            up[3 + i, 1:1 + i] = 1.0
            up[3 + i, 1 + i] = 0.5
        self._upstream = up
        # The linear part leaves out what no equation uses (the MPD set point).
        self._lin_cols = model.linear_columns
        self._lin, self._lin_offset = self._linear_rows()
        self._layouts = {}
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything: θ̂ = 1, states from the next good sample, all sensors in use."""
        self._state = ObserverState(np.ones(self._n_terms), np.full(3, np.nan))

    def state(self) -> ObserverState:
        """Return the current :class:`ObserverState` (immutable: never written into)."""
        return self._state

    @classmethod
    def from_state(cls, model: HydraulicsModel, config: ObserverConfig,
                   state: ObserverState) -> 'AdaptiveObserver':
        """Return an observer continuing from ``state``."""
        obs = cls(model, config)
        obs._state = replace(state, theta=np.array(state.theta, dtype=float),
                             x_hat=np.array(state.x_hat, dtype=float),
                             sensors_out=int(state.sensors_out),
                             path_storage_lp_m3=(None if state.path_storage_lp_m3 is None
                                                 else np.array(state.path_storage_lp_m3,
                                                               dtype=float)))
        return obs

    @property
    def sensors_out(self) -> int:
        """Annulus sensors out of use (bit i - 1: sensor i)."""
        return self._state.sensors_out

    def set_sensors_out(self, sensors_out: int) -> None:
        """Take the annulus sensors in ``sensors_out`` out of use (bit i - 1: sensor i).

        Not in the paper. Sensor i ≥ 2 out merges segments i - 1 and i: their
        θ̂ become one parameter, the regression of the sum of their
        regressands on the sum of their frictions, started from the
        nominal-friction-weighted mean of their θ̂. The merged θ̂ is reported
        for every segment of the group. Sensor 1 stays needed: while it is
        out, the estimates are invalid. Back in use, each segment starts from
        the merged θ̂ and converges on its own.
        """
        sensors_out = int(sensors_out)
        if sensors_out == self._state.sensors_out:
            return
        layout = self._layout_for(sensors_out)
        theta = self._state.theta.copy()
        for terms in layout.law_terms:
            if len(terms) > 1:
                w = self._f_nom[terms]
                theta[terms] = float(w @ theta[terms] / w.sum())
        self._state = replace(self._state, theta=theta, sensors_out=sensors_out)

    def _layout_for(self, sensors_out: int) -> _Layout:
        if sensors_out in self._layouts:
            return self._layouts[sensors_out]
        n_a = self.model.n_annulus
        nt = self._n_terms
        out = [i for i in range(1, n_a) if sensors_out >> i & 1]     # 0-based, not sensor 1
        groups = [[3 + s - 1 for s in g] for g in merged_groups(n_a, sensors_out)]
        law_terms = tuple(np.array(g) for g in [[0], [1], [2]] + groups)
        term_law = np.empty(nt, dtype=int)
        for k, terms in enumerate(law_terms):
            term_law[terms] = k
        first = [int(t[0]) for t in law_terms]
        f_nom = np.array([sum(float(self._f_nom[j]) for j in t) for t in law_terms])
        need = [self._col[key] for key in ('pump_pressure_pa', 'choke_pressure_pa',
                                           'pump_flow_m3_s', 'drillstring_pressure_pa')]
        need += [c for i, c in enumerate(self._annulus) if i not in out]
        # An out-of-use sensor's pressure, interpolated by depth between the nearest
        # sensors in use (or p_c at the surface): it enters only the compressible-head
        # terms of the regressands (≈ 2e-5 of the value) and the storage term.
        fill = []
        live = [i for i in range(n_a) if i not in out]
        for i in out:
            below = max(k for k in live if k < i)
            above = [k for k in live if k > i]
            col_a = self._annulus[above[0]] if above else self._col['choke_pressure_pa']
            d_a = self._depths[above[0]] if above else 0.0
            d_b, d_i = self._depths[below], self._depths[i]
            fill.append((self._annulus[i], self._annulus[below], col_a,
                         (d_b - d_i) / (d_b - d_a)))
        extra = tuple((k, int(j)) for k, t in enumerate(law_terms) for j in t[1:])
        layout = _Layout(sensors_out, law_terms, term_law, not extra, np.array(first), extra,
                         f_nom, self._gamma_dt[first], np.array(need), tuple(fill))
        self._layouts[sensors_out] = layout
        return layout

    # ------------------------------------------------------------------- step
    def advance(self, state: ObserverState, m: np.ndarray):
        """Process samples ``m`` (shape (n, 8 + N_a)) from ``state``: the observer step.

        A pure function of ``state`` (whose ``sensors_out`` says which annulus
        sensors are in use) and ``m``; returns ``(state_after, values, valid)``,
        values shape (n, n_labels). Bad samples are dropped (they hold every
        state and repeat the last values), the good ones advance the filters.
        Calling it on a series in pieces, carrying the state, gives the same
        floats as one call.
        """
        cfg, col = self.config, self._col
        lay = self._layout_for(state.sensors_out)
        n = len(m)
        values = np.empty((n, len(self.labels)))
        for lab_j, col_j in self._inputs:
            values[:, lab_j] = m[:, col_j]
        # A back-pressure pump flow not measured is 0 in the step: the value used.
        bpp = values[:, self._lab['q_bpp_m3_s']]
        bpp[~np.isfinite(bpp)] = 0.0
        values[:, self._lab['sensors_out']] = lay.sensors_out
        finite = np.isfinite(m)
        # (ufunc reductions and array methods, not the np.* wrappers: this runs per sample)
        good = (_all_rows(finite[:, lay.need], axis=1)
                & (m[:, col['pump_flow_m3_s']] >= cfg.min_flow_m3_s))
        n_good = good.cumsum()
        n_good += state.n_good
        valid = good & (n_good * self._dt > cfg.warmup_s)
        if n > 1 and cfg.momentum_gain_1_s > 0.0:
            # The q_b row couples θ̂ and x̂ within a sample: one sample at a time.
            for i in range(n):
                state, values[i:i + 1], valid[i:i + 1] = self.advance(state, m[i:i + 1])
            return state, values, valid
        if _all_rows(good):
            with np.errstate(all='ignore'):   # a non-finite θ̂ or x̂ is handled, not raised
                state, values[:, self._held_cols] = self._advance_good(state, lay, m, finite)
            return state, values, valid
        held = np.concatenate([state.theta, [state.delta_q_m3_s], state.x_hat])
        if not good.any():
            values[:, self._held_cols] = held
            return state, values, valid
        with np.errstate(all='ignore'):
            state, block = self._advance_good(state, lay, m[good], finite[good])
        values[:, self._held_cols] = np.vstack([held[None, :], block])[np.cumsum(good)]
        return state, values, valid

    def _advance_good(self, state: ObserverState, lay: _Layout, g: np.ndarray,
                      finite: np.ndarray):
        """Advance over good samples ``g``; return the state after and (θ̂, Δq̂, x̂) per sample.

        What depends on the sample alone is computed for all samples at once
        (element-wise, and one stacked matrix-vector product per sample, so
        that a sample's values do not depend on how many are stacked); the
        recursions then run in :meth:`_scan`, sample after sample.
        """
        model, col, nt = self.model, self._col, self._n_terms
        # Missing optional channels (choke flow, back-pressure pump flow) are 0 in the
        # regressands and the storage term (0 x NaN would be NaN); out-of-use sensors
        # are interpolated.
        clean = np.where(finite, g, 0.0)
        for c, below, above, w in lay.fill:
            clean[:, c] = clean[:, below] + w * (clean[:, above] - clean[:, below])
        q_p = clean[:, col['pump_flow_m3_s']]
        if not _all_rows(finite[:, col['choke_flow_m3_s']]):
            # Choke flow not measured: the choke characteristic g_c(u_c) √|p_c - p_c,0| of
            # eq. (1b); without a choke table, q_p + q_bpp (no flow difference).
            miss = ~finite[:, col['choke_flow_m3_s']]
            alt = np.asarray(model.choke_flow_m3_s(g[miss, col['choke_opening_pct']],
                                                   clean[miss, col['choke_pressure_pa']]))
            clean[miss, col['choke_flow_m3_s']] = np.where(
                np.isfinite(alt), alt,
                q_p[miss] + clean[miss, col['backpressure_pump_flow_m3_s']])
        # Linear in the sample: the regressands y_j (eq. 1e-1h), q_c - q_bpp - q_p, the
        # stored volume Σ (V/β) p̄, the measured parts u_p, u_c, u_q of eq. (3a), and
        # p_p, p_c, q_p (where x̂ restarts).
        lin = np.matmul(self._lin, clean.take(self._lin_cols, axis=1)[:, :, None])[:, :, 0]
        lin += self._lin_offset
        # Friction at q_b := q_p (the paper's assumption: the bit flow is not measured) ...
        f = (q_p * q_p)[:, None] * model.k2_pa_s2_m6
        f += model.k1_pa
        if self.config.local_flow:
            # ... departure (``local_flow``): friction at the flow through each term, the
            # pump flow less d/dt LP((V/β) p̄) of the parts upstream of it (the bit flow
            # is not measured; q_b := q_p of the paper holds only at steady flow).
            stored = lin[:, nt + 8:]
            lp0 = state.path_storage_lp_m3
            if lp0 is None:
                lp0 = stored[0]
            a_lp = self._a_local
            lp = first_order(np.full_like(stored, 1.0 - a_lp), a_lp * stored,
                             np.asarray(lp0, dtype=float))
            rate = np.diff(np.vstack([np.asarray(lp0, dtype=float)[None], lp]), axis=0)
            rate /= self._dt
            stored_rate = np.matmul(self._upstream, rate[:, :, None])[:, :, 0]
            # The friction at q_p moved along the slope of the friction the sweep
            # measured (not eq. 2's, HydraulicsModel.friction_elasticity):
            # f_j(q_p) (q_j / q_p)^ε_j(q_p), the flow ratio within [1/2, 2] (a storage
            # rate of half the pump flow is noise or a fault, not a transient to follow;
            # the power keeps the friction positive, as f_j(q_j) of eq. 2 was).
            ratio = 1.0 - stored_rate / q_p[:, None]
            np.clip(ratio, 0.5, 2.0, out=ratio)
            f *= ratio ** model.friction_elasticity(q_p)
            path_lp = lp[-1].copy()
            lin = lin[:, :nt + 8]
        else:
            path_lp = None
        # Parameter law (eq. 3b-3c), departure: each friction term is a scalar linear
        # regression y_j = θ_j f_j(q_b) (eq. 1e-1h), and the output-error law
        # -Λ λᵀ (ẑ - z) of eq. (3b), ẑ_j = θ̂_j f_j, is the discrete normalised gradient
        # θ̂_j ← θ̂_j + γ_j Δt f̃_j (y_j - θ̂_j f_j) / f_j,nom, f̃_j = f_j / f_j,nom,
        # f_j,nom = f_j(q_nom): a first-order filter θ̂ ← (1 - a) θ̂ + a y/f of y_j / f_j
        # with a = γ_j Δt f̃_j², time constant ``theta_time_constant_s`` at the nominal
        # flow, stable for 0 < a < 2; a is capped at 1 (dead-beat) so that it is stable
        # at any flow. The paper's Λ = 5e-5 acts on unscaled Pa and means nothing on
        # another well; scaling by f_nom makes the gain a time constant. Segments merged
        # by set_sensors_out are one law on the sums of their f and y.
        fl, yl = (f, lin[:, :nt]) if lay.identity else (f[:, lay.first], lin[:, lay.first])
        for law, term in lay.extra:           # sums over merged terms, in a fixed order
            fl[:, law] += f[:, term]
            yl[:, law] += lin[:, term]
        ft = fl / lay.f_nom
        a = lay.gamma_dt * ft * ft
        # Bounded below (never slower than max_time_constant_s, departure: at a low
        # flow the normalised gradient's time constant grows as 1/f̃²) and above
        # (dead-beat).
        np.maximum(a, self._a_min, out=a)
        np.minimum(a, 1.0, out=a)
        theta = first_order(1.0 - a, a * yl / fl,
                            state.theta if lay.identity else state.theta[lay.first])
        if not lay.identity:
            theta = theta[:, lay.term_law]
        ff = theta[:, :3] * f[:, :3]
        fric = ff[:, 0] + ff[:, 1] + ff[:, 2]           # F(θ̂, q_p) of eq. (1d)
        xdq, x_hat, flow_lp, storage_lp, x_q_prev = self._scan(state, fric, lin[:, nt:])
        if self.config.momentum_gain_1_s > 0.0:
            # Eq. (3b) first term, -Γ βᵀ (x̂ - x): β (4b) is non-zero only in the q_b
            # row, so it is the q_b error, scaled to a pressure imbalance
            # M K_x (q̂_b - q_p), with q̂_b before this sample's state update (one
            # sample per call, see advance()).
            cfg = self.config
            imbalance_pa = self._m * cfg.state_gain_1_s * (x_q_prev - q_p)
            theta = theta.copy()
            theta[:, :3] += (cfg.momentum_gain_1_s * self._dt * (f[:, :3] / self._f_nom[:3])
                             * imbalance_pa[:, None] / float(np.sum(self._f_nom[:3])))
        after = ObserverState(theta[-1].copy(), x_hat, state.n_good + len(g), flow_lp,
                              storage_lp, float(xdq[-1, 0]), state.sensors_out, path_lp)
        return after, np.concatenate([theta, xdq], axis=1)

    def _scan(self, state: ObserverState, fric: np.ndarray, lin: np.ndarray):
        """Run x̂ and the Δq̂ low-passes over the samples, in Python floats.

        Returns (Δq̂, p̂_p, p̂_c, q̂_b) per sample, shape (n, 4), then x̂ and the
        two low-passes after the last sample, and q̂_b before it.

        *States (eq. 3a, 4a).* x̂ = [p̂_p, p̂_c, q̂_b] by forward Euler at Δt,
        with K_x = ``state_gain_1_s`` on each state (the paper's
        diag(1, 1, 1)), as x̂ ← (1 - Δt K_x) x̂ + Δt (α + βθ̂ + K_x x):

        * p̂_p row: (q_p - q̂_b) / (V_d/β_d). Departure: α (4a) is evaluated at
          the observer's q̂_b; at the measured x with q_b := q_p it would vanish.
        * p̂_c row: (q̂_b + q_bpp - q_c) / (V_a/β_a), with the choke outflow
          q_c of eq. (1b) (the extracted eq. 4a lacks it: garbled).
        * q̂_b row: (p_p - p_c - F(θ̂, q_p)) / M, F of eq. (1d) with this
          sample's θ̂; (ρ_a - ρ_d) g h of eq. (1c) is 0: one fluid density.

        x̂ starts from the measurements (p_p, p_c, q_p) at the first good
        sample and again after a non-finite x̂ (from a non-finite θ̂).

        *Flow difference*, departure: Δq̂ := q̂_c - q̂_p uses the *measured*
        choke flow and the mass balance of the whole circulation path (eq. 1a
        + 1b with the pressures averaged along the path, not lumped at p_p and
        p_c): q_c - q_bpp - q_p + (V_d/β) dp̄_d/dt + (V_a/β) dp̄_a/dt
        = q_influx - q_loss, so Δq̂ = LP(q_c - q_bpp - q_p) + d/dt LP(Σ V p̄/β),
        LP a first-order low-pass of ``flow_time_constant_s`` that starts at
        the first good sample's values. The storage terms keep pressure
        transients from showing as a flow difference: a pack-off at 800 m
        compresses the annulus below it without moving p_c, a washout
        decompresses the drillstring; with eq. (1b)'s p_c alone
        (``storage='choke'``) both showed as tens of σ of Δq̂ on the simulator.

        Each sample's arithmetic is the same whatever the number of samples,
        so chunks and single samples give the floats of one pass.
        """
        dt, inv_m = self._dt, 1.0 / self._m
        c_x = 1.0 - dt * self.config.state_gain_1_s
        k_p, k_c = -1.0 / self._cd, 1.0 / self._ca         # q̂_b in the p̂_p, p̂_c rows
        a_lp = self._a_lp
        c_lp = 1.0 - a_lp
        x0, x1, x2 = state.x_hat.tolist()
        fl, sl = state.flow_lp_m3_s, state.storage_lp_m3
        if not math.isfinite(fl + sl):
            fl, sl = float(lin[0, 0]), float(lin[0, 1])
        isfinite = math.isfinite
        rows = []
        x_q = x2
        for fr, (raw, stored, u_p, u_c, u_q, p_p, p_c, q_p) in zip(
                fric.tolist(), lin.tolist()):
            if not isfinite(x0 + x1 + x2):
                x0, x1, x2 = p_p, p_c, q_p
            x_q = x2
            x2 = c_x * x2 + dt * (u_q - fr * inv_m)
            x0 = c_x * x0 + dt * (u_p + x_q * k_p)
            x1 = c_x * x1 + dt * (u_c + x_q * k_c)
            fl = c_lp * fl + a_lp * raw
            s_prev, sl = sl, c_lp * sl + a_lp * stored
            rows.append((fl + (sl - s_prev) / dt, x0, x1, x2))
        return np.array(rows), np.array([x0, x1, x2]), fl, sl, x_q

    def _linear_rows(self):
        """Return (A, c): the linear part of a sample is A row + c (see _advance_good)."""
        col, cfg, k = self._col, self.config, self.config.state_gain_1_s
        y_matrix, y_offset = self.model.regressand_map
        rows = np.zeros((8, self._width))
        pp, pc, qp, qbpp, qc = (col[key] for key in (
            'pump_pressure_pa', 'choke_pressure_pa', 'pump_flow_m3_s',
            'backpressure_pump_flow_m3_s', 'choke_flow_m3_s'))
        rows[0, [qc, qbpp, qp]] = 1.0, -1.0, -1.0
        if cfg.storage == 'choke':
            rows[1, pc] = self._ca
        else:
            rows[1] = self._w_store
        rows[2, [qp, pp]] = 1.0 / self._cd, k
        rows[3, [qbpp, qc, pc]] = 1.0 / self._ca, -1.0 / self._ca, k
        rows[4, [pp, pc, qp]] = 1.0 / self._m, -1.0 / self._m, k
        rows[5, pp] = rows[6, pc] = rows[7, qp] = 1.0
        keep = self._lin_cols
        if not cfg.local_flow:
            return (np.vstack([y_matrix, rows])[:, keep],
                    np.concatenate([y_offset, np.zeros(8)]))
        return (np.vstack([y_matrix, rows, self._w_parts])[:, keep],
                np.concatenate([y_offset, np.zeros(8 + len(self._w_parts))]))

    # ---------------------------------------------------------------- callers
    def update(self, sample: RigSample, sensors_out: int = 0) -> Estimate:
        """Process one sample: :meth:`advance` with n = 1 (the nodes' path).

        ``sensors_out``: annulus sensors out of use at this sample
        (:meth:`set_sensors_out`). Returns values in :attr:`labels` order;
        ``valid`` False for a bad sample or a malformed one (never raises).
        """
        self.set_sensors_out(sensors_out)
        try:
            t_s = float(sample.t_s)
            row = np.asarray(sample.as_vector(), dtype=float)
        except (AttributeError, TypeError, ValueError):
            t_s, row = float(getattr(sample, 't_s', math.nan)), None
        if row is None or row.shape != (self._width,):
            row = np.full(self._width, math.nan)
        self._state, values, valid = self.advance(self._state, row[None, :])
        return Estimate(t_s, values[0], bool(valid[0]))

    def run(self, series: RigSeries, sensors_out=None) -> EstimateSeries:
        """Process a whole series: :meth:`advance` on chunks (the review's path).

        Continues from the current state, so that running chunks one after
        another equals one pass and equals a loop of :meth:`update`, bit for
        bit. ``sensors_out`` (int array, shape (n,), or None: as now) gives the
        annulus sensors out of use per sample (:meth:`set_sensors_out`); the
        series is cut where it changes. Returns values shape (n, n_labels).
        """
        m = np.asarray(series.matrix, dtype=float)
        t = np.asarray(series.t_s, dtype=float).copy()
        if m.ndim != 2 or m.shape[1] != self._width:
            raise ValueError(f'series has shape {m.shape}; this well needs '
                             f'(n, {self._width})')
        n = len(m)
        if sensors_out is None:
            mask = np.full(n, self.sensors_out, dtype=np.int64)
        else:
            mask = np.asarray(sensors_out, dtype=np.int64)
            if mask.shape != (n,):
                raise ValueError('sensors_out must have one entry per sample')
        values = np.empty((n, len(self.labels)))
        valid = np.empty(n, dtype=bool)
        edges = np.concatenate([[0], np.flatnonzero(np.diff(mask)) + 1, [n]]).tolist()
        for a, b in zip(edges[:-1], edges[1:]):
            self.set_sensors_out(int(mask[a]))
            for c in range(a, b, _CHUNK):
                e = min(b, c + _CHUNK)
                self._state, values[c:e], valid[c:e] = self.advance(self._state, m[c:e])
        return EstimateSeries(t, values, self.labels, valid)
