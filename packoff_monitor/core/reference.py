"""μ0 in use: the baseline's mean, moved with the pump flow by the calibrated drift.

The paper keeps μ0 fixed. θ̂ of the friction terms drifts with the flow
(eq. 2 is only a fit), so with ``flow_correction`` μ0 of θ_d, θ_b, θ_a and
θ_a1..θ_aN follows :meth:`HydraulicsModel.expected_theta` at a low-passed
pump flow (time constant M samples) relative to the baseline's mean flow
(departure from the paper). :class:`FlowReference` is the one implementation,
over n samples with carried state; the detector's streaming path is n = 1.
"""

from dataclasses import dataclass
import math

import numpy as np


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
        Re-reference offsets (``rereference_after_change``).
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

    def new_state(self) -> ReferenceState:
        """State before the first sample."""
        return ReferenceState(math.nan, math.nan, None, None, np.zeros(len(self.mu0_d)),
                              np.zeros(len(self.mu0_i)))

    def _correction(self, q_level):
        corr = self.model.expected_theta(q_level) - self.theta_ref
        return np.concatenate([corr[:3], [0.0]]), corr[3:]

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
            return base_d, base_i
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
            return base_d + state.corr_d, base_i + location.project(state.corr_i)
        if table[0][0] is None:
            table[0] = table[1]                 # never indexed: the first level computes one
        mu_d = base_d + np.array([c[0] for c in table])[which]
        mu_i = base_i + np.array([location.project(c[1]) for c in table])[which]
        return mu_d, mu_i
