"""Adaptive observer (eq. 3-4): friction parameters θ̂, flow difference Δq̂, states.

Streaming (:meth:`AdaptiveObserver.update`) and batch (:meth:`AdaptiveObserver.run`)
share one step function, so that they agree exactly and chunked processing
equals one pass.
"""

from dataclasses import dataclass, field, replace
import math

import numpy as np

from packoff_monitor.core.hydraulics import HydraulicsModel
from packoff_monitor.rig import RigSample, RigSeries, SCALAR_CHANNELS

_COL = {c.key: j for j, c in enumerate(SCALAR_CHANNELS)}
_PP = _COL['pump_pressure_pa']
_PC = _COL['choke_pressure_pa']
_QP = _COL['pump_flow_m3_s']
_QBPP = _COL['backpressure_pump_flow_m3_s']
_QC = _COL['choke_flow_m3_s']
_UC = _COL['choke_opening_pct']

#: Samples per internal chunk of the batch paths (bounds their memory).
_CHUNK = 1 << 15


def estimate_labels(n_annulus: int) -> tuple:
    """Labels of :attr:`Estimate.values`, in their fixed order.

    ``theta_d, theta_b, theta_a, theta_a1..theta_aN`` [-], ``delta_q_m3_s``,
    ``p_p_hat_pa``, ``p_c_hat_pa``, ``q_b_hat_m3_s``, then the inputs
    ``q_p_m3_s`` and ``u_c_pct`` (%), and ``sensors_out``: the annulus sensors
    out of use (bit ``i - 1`` for sensor ``i``, :mod:`packoff_monitor.core.screen`),
    whose segments the estimate merges.
    """
    return (('theta_d', 'theta_b', 'theta_a')
            + tuple(f'theta_a{i + 1}' for i in range(n_annulus))
            + ('delta_q_m3_s', 'p_p_hat_pa', 'p_c_hat_pa', 'q_b_hat_m3_s', 'q_p_m3_s',
               'u_c_pct', 'sensors_out'))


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


@dataclass(frozen=True)
class Estimate:
    """One observer output.

    Attributes
    ----------
    t_s : float
        Sample time, s.
    values : ndarray, shape (n_labels,)
        In :func:`estimate_labels` order, SI units.
    valid : bool
        False when the sample was bad (NaN, pumps off): adaptation held.
    """

    t_s: float
    values: np.ndarray
    valid: bool


@dataclass(frozen=True)
class EstimateSeries:
    """Observer outputs as arrays.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        s.
    values : ndarray, shape (n, n_labels)
        In ``labels`` order.
    labels : tuple of str
        :func:`estimate_labels`.
    valid : ndarray of bool, shape (n,)
        Validity per sample.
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
    """Everything the observer remembers, for :meth:`AdaptiveObserver.from_state`.

    Attributes
    ----------
    theta : ndarray, shape (n_terms,)
        θ̂ [-].
    x_hat : ndarray, shape (3,)
        p̂_p (Pa), p̂_c (Pa), q̂_b (m³/s).
    n_good : int
        Good samples processed (warm-up).
    flow_lp_m3_s : float
        Low-passed q_c - q_bpp - q_p, m³/s (NaN before the first sample).
    choke_lp_pa : float
        Low-passed p_c, Pa.
    delta_q_m3_s : float
        Last Δq̂, m³/s.
    """

    theta: np.ndarray
    x_hat: np.ndarray
    n_good: int = 0
    flow_lp_m3_s: float = math.nan
    choke_lp_pa: float = math.nan
    delta_q_m3_s: float = 0.0


class AdaptiveObserver:
    """Adaptive observer of eq. (3) for the hydraulics of eq. (1).

    Parameters
    ----------
    model : HydraulicsModel
        Friction, hydrostatics, volumes.
    config : ObserverConfig
        Tuning.

    Notes
    -----
    *Parameters (eq. 3b-3c).* Each friction term is a scalar linear
    regression y_j = θ_j f_j(q_b) (eq. 1e-1h, y_j from
    :meth:`HydraulicsModel.measured_friction_pa`). The output-error law
    -Λ λᵀ (ẑ - z) of eq. (3b), with ẑ_j = θ̂_j f_j, is implemented as the
    discrete normalised gradient

        θ̂_j ← θ̂_j + γ_j Δt f̃_j (y_j - θ̂_j f_j) / f_j,nom,   f̃_j = f_j / f_j,nom,

    with f_j,nom = f_j(q_nom). It is a first-order filter of y_j / f_j with
    time constant 1 / (γ_j f̃_j²), i.e. ``theta_time_constant_s`` at the
    nominal flow, and stable for 0 < γ_j Δt f̃_j² < 2; the step is capped at
    γ Δt f̃² = 1 (dead-beat) so it stays stable at any flow. The paper's
    Λ = 5e-5 acts on unscaled Pa and has no meaning elsewhere; scaling
    by f_nom makes the gain a time constant in seconds.

    *Momentum balance (eq. 3a, 4a, 4b).* The states x̂ = [p̂_p, p̂_c, q̂_b]
    follow eq. (3a) with q_b := q_p (the paper's assumption, bit flow is
    not measured) and K_x = ``state_gain_1_s``. The q_b row couples the
    parameters through the lumped momentum balance; since
    y_d + y_b + y_a = p_p - p_c exactly when all downhole sensors are
    present, that row adds no information beyond the per-term laws and its
    weight ``momentum_gain_1_s`` is 0 by default.

    *Flow difference.* Δq̂ := q̂_c - q̂_p uses the *measured* choke flow and
    the mass balance of the whole circulation path (eq. 1a + 1b, with the
    pressures averaged along the path rather than lumped at p_p and p_c):

        q_c - q_bpp - q_p + (V_d/β) dp̄_d/dt + (V_a/β) dp̄_a/dt = q_influx - q_loss,

    p̄_d = (p_p + p_d)/2 and p̄_a the length-weighted trapezoid mean of
    p_a,1..p_a,N and p_c. Δq̂ = LP(q_c - q_bpp - q_p) + d/dt LP(Σ V p̄ / β),
    LP a first-order low-pass of ``flow_time_constant_s``. The storage terms
    keep pressure transients from appearing as a flow difference: a
    pack-off at 800 m compresses the annulus below it without moving p_c,
    a washout decompresses the drillstring; with eq. (1b)'s p_c alone
    (``storage='choke'``) both showed as tens of σ of Δq̂ on the simulator.
    The choke characteristic g_c is used only where the choke flow is not
    measured (NaN), in the p̂_c row.

    *Gains.* τ = 5 s (not longer): the GLRT window (10 s) does the
    averaging; longer observer time constants make the estimates strongly
    autocorrelated, so μ0 learned over a baseline has few independent
    samples and g under H0 grows heavy tails (false alarms).

    *Bad samples.* A sample with a non-finite value, or with pump flow below
    ``min_flow_m3_s``, holds all states and parameters; its estimate
    repeats the last values with ``valid = False``. update() never raises on
    data.
    """

    def __init__(self, model: HydraulicsModel, config: ObserverConfig = ObserverConfig()):
        self.model = model
        self.config = config
        self.labels = estimate_labels(model.n_annulus)
        n_terms = len(model.terms)
        self._n_terms = n_terms
        self._dt = 1.0 / config.sample_rate_hz
        self._f_nom = np.asarray(model.friction_pa(config.nominal_flow_m3_s), dtype=float)
        if np.any(self._f_nom <= 0):
            bad = model.terms[int(np.argmin(self._f_nom))]
            raise ValueError(f'friction term {bad!r} is not positive at the nominal flow; '
                             'check the calibration')
        tau = np.full(n_terms, config.theta_time_constant_s, dtype=float)
        tau[3:] = config.segment_time_constant_s
        self._gamma_dt = self._dt / tau
        self._a_lp = 1.0 - math.exp(-self._dt / config.flow_time_constant_s)
        self._ca = model.annulus_compliance_m3_pa
        self._cd = model.drillstring_compliance_m3_pa
        self._m = model.integrated_density_kg_m4
        self._f_nom_total = float(np.sum(self._f_nom[:3]))
        # Weights of the stored volume Σ (V/β) p̄ (trapezoid over the sensors).
        depths = np.append(model.sensor_depths_m, 0.0)
        h = model.well.vertical_depth_m
        w = np.zeros(len(SCALAR_CHANNELS) + model.n_annulus)
        w[_PP] += 0.5 * self._cd
        w[_COL['drillstring_pressure_pa']] += 0.5 * self._cd
        cols = list(range(len(SCALAR_CHANNELS), len(w))) + [_PC]
        for i in range(model.n_annulus):
            frac = (depths[i] - depths[i + 1]) / h
            w[cols[i]] += 0.5 * self._ca * frac
            w[cols[i + 1]] += 0.5 * self._ca * frac
        self._w_store = w
        self._y_matrix = model._y_matrix
        self._y_offset = model._y_offset_pa
        self._need = np.concatenate([[_PP, _PC, _QP, _COL['drillstring_pressure_pa']],
                                     np.arange(len(SCALAR_CHANNELS), len(w))]).astype(int)
        self._out_buf = np.empty(n_terms + 7)
        self._need_all = self._need
        self._depths = depths
        self.sensors_out = 0
        self._groups = []
        self._fill = []
        self.reset()

    def set_sensors_out(self, sensors_out: int) -> None:
        """Take the annulus sensors in ``sensors_out`` out of use (bit i - 1: sensor i).

        Sensor i ≥ 2 out merges segments i - 1 and i: their θ̂ become one
        parameter, the regression of the sum of their regressands on the sum
        of their frictions, started from the nominal-friction-weighted mean
        of their θ̂ (see :meth:`_merge`). The merged θ̂ is reported for every
        segment of the group. Sensor 1 stays needed: while it is out, the
        estimates are invalid. Back in use, each segment starts from the
        merged θ̂ and converges on its own.
        """
        sensors_out = int(sensors_out)
        if sensors_out == self.sensors_out:
            return
        from packoff_monitor.core.screen import merged_groups

        self.sensors_out = sensors_out
        n_a = self.model.n_annulus
        groups = [np.array([3 + s - 1 for s in g]) for g in merged_groups(n_a, sensors_out)]
        self._groups = [g for g in groups if len(g) > 1]
        for g in self._groups:
            w = self._f_nom[g]
            self._theta[g] = float(w @ self._theta[g] / w.sum())
        out_cols = [len(SCALAR_CHANNELS) + i for i in range(1, n_a) if sensors_out >> i & 1]
        self._need = np.array([c for c in self._need_all if c not in out_cols], dtype=int)
        # Interpolation (by depth) of an out-of-use sensor's pressure between the nearest
        # sensors in use: it enters only the compressible-head terms (≈ 2e-5 of the value).
        self._fill = []
        live = [i for i in range(n_a) if not (i >= 1 and sensors_out >> i & 1)]
        for i in range(1, n_a):
            if not sensors_out >> i & 1:
                continue
            below = max(k for k in live if k < i)
            above = [k for k in live if k > i]
            col_b = len(SCALAR_CHANNELS) + below
            if above:
                col_a, d_a = len(SCALAR_CHANNELS) + above[0], self._depths[above[0]]
            else:
                col_a, d_a = _PC, 0.0
            d_b, d_i = self._depths[below], self._depths[i]
            self._fill.append((len(SCALAR_CHANNELS) + i, col_b, col_a,
                               (d_b - d_i) / (d_b - d_a)))

    def _filled(self, clean) -> np.ndarray:
        """``clean`` with the pressures of out-of-use sensors interpolated (a copy)."""
        clean = np.array(clean, dtype=float)
        for col, col_b, col_a, w in self._fill:
            clean[col] = clean[col_b] + w * (clean[col_a] - clean[col_b])
        return clean

    def _merge(self, theta_prev, y, f) -> None:
        """Parameter law of the merged segments (one θ̂ per group), after the per-term law."""
        theta = self._theta
        for g in self._groups:
            th = float(theta_prev[g[0]])
            fg = float(f[g].sum())
            ag = min(float(self._gamma_dt[g[0]]) * (fg / float(self._f_nom[g].sum())) ** 2, 1.0)
            theta[g] = th + ag * (float(y[g].sum()) - th * fg) / fg

    def reset(self) -> None:
        """Forget everything: θ̂ = 1, states from the next sample."""
        self._theta = np.ones(self._n_terms)
        self._x = np.full(3, np.nan)
        self._flow_lp = math.nan
        self._pc_lp = math.nan
        self._dq = 0.0
        self._n_good = 0

    def state(self) -> ObserverState:
        """Return a copy of the internal state."""
        return ObserverState(self._theta.copy(), self._x.copy(), self._n_good, self._flow_lp,
                             self._pc_lp, self._dq)

    @classmethod
    def from_state(cls, model: HydraulicsModel, config: ObserverConfig,
                   state: ObserverState) -> 'AdaptiveObserver':
        """Return an observer continuing from ``state``."""
        obs = cls(model, config)
        obs._theta = np.array(state.theta, dtype=float)
        obs._x = np.array(state.x_hat, dtype=float)
        obs._flow_lp = float(state.flow_lp_m3_s)
        obs._pc_lp = float(state.choke_lp_pa)
        obs._dq = float(state.delta_q_m3_s)
        obs._n_good = int(state.n_good)
        return obs

    def with_theta(self, theta) -> 'AdaptiveObserver':
        """Set θ̂ (shape (n_terms,)) and return self (for warm starts and tests)."""
        self._theta = np.array(theta, dtype=float)
        return self

    def _step(self, row: np.ndarray):
        """Advance one sample; return (values, valid)."""
        cfg = self.config
        q_p = float(row[_QP])
        u_c = float(row[_UC])
        if not math.isfinite(float(row.sum())):
            # Tolerate a missing choke flow or back-pressure pump flow only; they must not
            # reach the regressands or the storage term (0 x NaN is NaN).
            if not math.isfinite(float(row[self._need].sum())):
                return self._output(q_p, u_c), False
            clean = np.where(np.isfinite(row), row, 0.0)
        else:
            clean = row
        if self._fill:
            clean = self._filled(clean)
        if not q_p >= cfg.min_flow_m3_s:
            return self._output(q_p, u_c), False
        dt = self._dt
        model = self.model
        p_p, p_c = float(row[_PP]), float(row[_PC])
        q_bpp = float(row[_QBPP])
        if not math.isfinite(q_bpp):
            q_bpp = 0.0
        q_c = float(row[_QC])
        if not math.isfinite(q_c):
            q_c = float(model.choke_flow_m3_s(u_c, p_c))
            if not math.isfinite(q_c):
                q_c = q_p + q_bpp
        # Parameter law (eq. 3b-3c), normalised gradient, q_b := q_p.
        f = model.k2_pa_s2_m6 * (q_p * q_p) + model.k1_pa
        y = self._y_matrix @ clean + self._y_offset
        ft = f / self._f_nom
        a = self._gamma_dt * ft * ft
        np.minimum(a, 1.0, out=a)
        theta = self._theta
        theta_prev = theta.copy() if self._groups else None
        theta += a * (y - theta * f) / f
        if self._groups:
            self._merge(theta_prev, y, f)
        # States (eq. 3a, 4a).
        x = self._x
        if not math.isfinite(x[0] + x[1] + x[2]):
            x[:] = (p_p, p_c, q_p)
        x0, x1, x2 = float(x[0]), float(x[1]), float(x[2])
        k = cfg.state_gain_1_s
        fric = float(theta[0] * f[0] + theta[1] * f[1] + theta[2] * f[2])
        x[0] = x0 + dt * ((q_p - x2) / self._cd - k * (x0 - p_p))
        x[1] = x1 + dt * ((x2 + q_bpp - q_c) / self._ca - k * (x1 - p_c))
        x[2] = x2 + dt * ((p_p - p_c - fric) / self._m - k * (x2 - q_p))
        if cfg.momentum_gain_1_s > 0.0:
            # -Γ βᵀ (x̂ - x): the q_b row, scaled to a pressure imbalance.
            imbalance_pa = self._m * k * (x2 - q_p)
            theta[:3] += (cfg.momentum_gain_1_s * dt * ft[:3] * imbalance_pa
                          / self._f_nom_total)
        # Flow difference with the storage of the whole well.
        raw = q_c - q_bpp - q_p
        stored = self._stored(clean)
        if not math.isfinite(self._flow_lp):
            self._flow_lp = raw
            self._pc_lp = stored
            self._dq = raw
        else:
            self._flow_lp += self._a_lp * (raw - self._flow_lp)
            pc_prev = self._pc_lp
            self._pc_lp += self._a_lp * (stored - self._pc_lp)
            self._dq = self._flow_lp + (self._pc_lp - pc_prev) / dt
        self._n_good += 1
        return self._output(q_p, u_c), self._n_good * dt > cfg.warmup_s

    def _stored(self, row) -> float:
        """Σ (V/β) p̄ over drillstring and annulus, m³ (up to a constant)."""
        if self.config.storage == 'choke':
            return self._ca * row[_PC]
        return float(self._w_store @ row)

    def _output(self, q_p, u_c) -> np.ndarray:
        out = self._out_buf
        n = self._n_terms
        out[:n] = self._theta
        out[n] = self._dq
        out[n + 1:n + 4] = self._x
        out[n + 4] = q_p
        out[n + 5] = u_c
        out[n + 6] = self.sensors_out
        return out.copy()

    def update(self, sample: RigSample, sensors_out: int = 0) -> Estimate:
        """Process one sample.

        Parameters
        ----------
        sample : RigSample
            Measurements at ``sample.t_s``.
        sensors_out : int
            Annulus sensors out of use at this sample (:meth:`set_sensors_out`).

        Returns
        -------
        Estimate
            Values in :attr:`labels` order; ``valid`` False for a bad sample.
        """
        self.set_sensors_out(sensors_out)
        try:
            row = np.asarray(sample.as_vector(), dtype=float)
        except (TypeError, ValueError):
            return Estimate(float(getattr(sample, 't_s', math.nan)),
                            self._output(math.nan, math.nan), False)
        if row.shape != (len(SCALAR_CHANNELS) + self.model.n_annulus,):
            return Estimate(float(sample.t_s), self._output(math.nan, math.nan), False)
        values, valid = self._step(row)
        return Estimate(float(sample.t_s), values, valid)

    def run(self, series: RigSeries, sensors_out=None) -> EstimateSeries:
        """Process a whole series (the batch twin of :meth:`update`).

        Continues from the current state, so that running chunks one after
        another equals one pass exactly. The bad samples are dropped (they
        hold every state), the per-sample quantities are computed for all
        samples at once and only the recursions run as lean scalar loops;
        the result equals a loop of :meth:`update` bit for bit.

        Parameters
        ----------
        series : RigSeries
            Samples, shape (n, 7 + N_a).
        sensors_out : ndarray of int, shape (n,), or None
            Annulus sensors out of use per sample (:meth:`set_sensors_out`);
            None: all in use.

        Returns
        -------
        EstimateSeries
            ``values`` shape (n, n_labels).
        """
        m = np.asarray(series.matrix, dtype=float)
        t = np.asarray(series.t_s, dtype=float).copy()
        if sensors_out is not None:
            mask = np.asarray(sensors_out, dtype=np.int64)
            if mask.shape != (len(m),):
                raise ValueError('sensors_out must have one entry per sample')
            if mask.any() or self.sensors_out:
                return self._run_masked(t, m, mask)
        if m.ndim != 2 or len(m) <= _CHUNK:
            out, valid = self._run_matrix(m)
            return EstimateSeries(t, out, self.labels, valid)
        # In chunks (exactly one pass) to bound the memory of the intermediates.
        out = np.empty((len(m), len(self.labels)))
        valid = np.empty(len(m), dtype=bool)
        for a in range(0, len(m), _CHUNK):
            out[a:a + _CHUNK], valid[a:a + _CHUNK] = self._run_matrix(m[a:a + _CHUNK])
        return EstimateSeries(t, out, self.labels, valid)

    def _run_masked(self, t, m, mask) -> EstimateSeries:
        """Run stretches of constant ``sensors_out``: batch where all are in use."""
        out = np.empty((len(m), len(self.labels)))
        valid = np.empty(len(m), dtype=bool)
        edges = np.concatenate([[0], np.flatnonzero(np.diff(mask)) + 1, [len(m)]])
        for a, b in zip(edges[:-1].tolist(), edges[1:].tolist()):
            self.set_sensors_out(int(mask[a]))
            if mask[a] == 0:
                for c in range(a, b, _CHUNK):
                    e = min(b, c + _CHUNK)
                    out[c:e], valid[c:e] = self._run_matrix(m[c:e])
            else:
                out[a:b], valid[a:b] = self._run_loop(m[a:b])
        return EstimateSeries(t, out, self.labels, valid)

    def _run_loop(self, m):
        """Run the reference, :meth:`_step` per sample."""
        n = len(m)
        out = np.empty((n, len(self.labels)))
        valid = np.empty(n, dtype=bool)
        for i in range(n):
            out[i], valid[i] = self._step(m[i])
        return out, valid

    def _run_matrix(self, m):
        """Batch twin of :meth:`_run_loop` (same results, chunk by chunk)."""
        cfg = self.config
        n = len(m)
        nt = self._n_terms
        width = len(SCALAR_CHANNELS) + self.model.n_annulus
        if n == 0 or m.ndim != 2 or m.shape[1] != width or cfg.momentum_gain_1_s > 0.0:
            return self._run_loop(m)
        with np.errstate(invalid='ignore', over='ignore'):
            data_ok = np.isfinite(m.sum(axis=1))
            data_ok |= np.isfinite(m[:, self._need].sum(axis=1))
            good = data_ok & (m[:, _QP] >= cfg.min_flow_m3_s)
        idx = np.flatnonzero(good)
        ng = len(idx)
        init = np.empty(nt + 4)
        init[:nt] = self._theta
        init[nt] = self._dq
        init[nt + 1:] = self._x
        out = np.empty((n, len(self.labels)))
        out[:, nt + 4] = m[:, _QP]
        out[:, nt + 5] = m[:, _UC]
        out[:, nt + 6] = self.sensors_out
        if ng == 0:
            out[:, :nt + 4] = init
            return out, np.zeros(n, dtype=bool)
        with np.errstate(invalid='ignore', over='ignore'):
            res = self._batch_good(m[idx])
        # Bad samples repeat the last values (or the state before the run).
        pos = np.cumsum(good)                  # 0: before the first good sample
        table = np.vstack([init[None, :], res])
        out[:, :nt + 4] = table[pos]
        n_good = self._n_good + np.arange(1, ng + 1)
        valid = np.zeros(n, dtype=bool)
        valid[idx] = n_good * self._dt > cfg.warmup_s
        self._n_good = int(n_good[-1])
        return out, valid

    def _batch_good(self, g):
        """Advance over good samples only (rows ``g``).

        The per-sample quantities are vectorised; the recursions (θ̂ per term,
        the states, the flow filters) are scalar loops with the operations of
        :meth:`_step`, so the result is bit for bit that of :meth:`_step` and
        does not depend on where a series is cut.
        Returns the (ng, n_terms + 4) block θ̂, Δq̂, x̂ after each sample and
        leaves the state after the last one.
        """
        cfg = self.config
        model = self.model
        nt = self._n_terms
        ng = len(g)
        q_p = g[:, _QP]
        p_p, p_c = g[:, _PP], g[:, _PC]
        q_bpp = g[:, _QBPP]
        q_bpp = np.where(np.isfinite(q_bpp), q_bpp, 0.0)
        q_c = g[:, _QC]
        miss = ~np.isfinite(q_c)
        if miss.any():
            q_c = q_c.copy()
            alt = np.asarray(model.choke_flow_m3_s(g[miss, _UC], p_c[miss]), dtype=float)
            q_c[miss] = np.where(np.isfinite(alt), alt, q_p[miss] + q_bpp[miss])
        f = np.multiply.outer(q_p * q_p, model.k2_pa_s2_m6) + model.k1_pa
        # Stacked matrix-vector products take, row by row, the path of the 1-D
        # products in _step: bit for bit the same regressands and storage.
        # Missing optional channels (choke flow, back-pressure pump flow) as 0 in the
        # regressands and the storage term, as in _step.
        clean = g if np.isfinite(g).all() else np.where(np.isfinite(g), g, 0.0)
        y = np.matmul(self._y_matrix, clean[:, :, None])[:, :, 0] + self._y_offset
        ft = f / self._f_nom
        a = self._gamma_dt * ft * ft
        np.minimum(a, 1.0, out=a)
        # Parameter law: one scalar recursion per term.
        res = np.empty((ng, nt + 4))
        for j in range(nt):
            th = float(self._theta[j])
            res[:, j] = [th := th + aj * (yj - th * fj) / fj
                         for aj, yj, fj in zip(a[:, j].tolist(), y[:, j].tolist(),
                                               f[:, j].tolist())]
        self._theta = res[-1, :nt].copy()
        # States (eq. 3a, 4a).
        fric = res[:, 0] * f[:, 0] + res[:, 1] * f[:, 1] + res[:, 2] * f[:, 2]
        res[:, nt + 1:] = self._states(p_p, p_c, q_p, q_bpp, q_c, fric)
        # Flow difference with the storage of the whole well.
        raw = q_c - q_bpp - q_p
        if cfg.storage == 'choke':
            stored = self._ca * g[:, _PC]
        else:
            stored = np.matmul(clean[:, None, :], self._w_store)[:, 0]
        res[:, nt] = self._flow_difference(raw, stored)
        return res

    def _states(self, p_p, p_c, q_p, q_bpp, q_c, fric):
        """x̂ after each good sample, shape (ng, 3); leaves the last in the state."""
        dt = self._dt
        k = self.config.state_gain_1_s
        cd, ca, mm = self._cd, self._ca, self._m
        x0, x1, x2 = (float(v) for v in self._x)
        out = np.empty((len(q_p), 3))
        if not math.isfinite(x0 + x1 + x2):
            x0, x1, x2 = float(p_p[0]), float(p_c[0]), float(q_p[0])
        if np.all(np.isfinite(fric)):
            # x̂ stays finite: x̂_q first, then the pressures from its previous values.
            x2_start = x2
            x2s = [x2 := x2 + dt * ((pp - pc - fr) / mm - k * (x2 - qp))
                   for pp, pc, qp, fr in zip(p_p.tolist(), p_c.tolist(), q_p.tolist(),
                                             fric.tolist())]
            x2o = [x2_start] + x2s[:-1]
            out[:, 0] = [x0 := x0 + dt * ((qp - xo) / cd - k * (x0 - pp))
                         for qp, xo, pp in zip(q_p.tolist(), x2o, p_p.tolist())]
            out[:, 1] = [x1 := x1 + dt * ((xo + qb - qc) / ca - k * (x1 - pc))
                         for xo, qb, qc, pc in zip(x2o, q_bpp.tolist(), q_c.tolist(),
                                                   p_c.tolist())]
            out[:, 2] = x2s
        else:
            # A non-finite θ̂: the states re-start from the measurements each sample.
            isfinite = math.isfinite
            for i, (pp, pc, qp, qb, qc, fr) in enumerate(zip(
                    p_p.tolist(), p_c.tolist(), q_p.tolist(), q_bpp.tolist(),
                    q_c.tolist(), fric.tolist())):
                if not isfinite(x0 + x1 + x2):
                    x0, x1, x2 = pp, pc, qp
                x0, x1, x2 = (x0 + dt * ((qp - x2) / cd - k * (x0 - pp)),
                              x1 + dt * ((x2 + qb - qc) / ca - k * (x1 - pc)),
                              x2 + dt * ((pp - pc - fr) / mm - k * (x2 - qp)))
                out[i] = (x0, x1, x2)
        self._x = out[-1].copy()
        return out

    def _flow_difference(self, raw, stored):
        """Δq̂ after each good sample, shape (ng,); leaves the filters in the state."""
        dt = self._dt
        al = self._a_lp
        fl, pcl = self._flow_lp, self._pc_lp
        dq = np.empty(len(raw))
        s0 = 0
        if not math.isfinite(fl):
            fl, pcl = float(raw[0]), float(stored[0])
            dq[0] = fl
            s0 = 1
        if s0 < len(raw):
            pc0 = pcl
            fls = np.array([fl := fl + al * (rw - fl) for rw in raw[s0:].tolist()])
            pcs = np.array([pcl := pcl + al * (st - pcl) for st in stored[s0:].tolist()])
            prev = np.empty(len(pcs))
            prev[0] = pc0
            prev[1:] = pcs[:-1]
            dq[s0:] = fls + (pcs - prev) / dt
        self._flow_lp, self._pc_lp, self._dq = float(fl), float(pcl), float(dq[-1])
        return dq


def replace_config(config: ObserverConfig, **changes) -> ObserverConfig:
    """``dataclasses.replace`` for :class:`ObserverConfig` (convenience)."""
    return replace(config, **changes)
