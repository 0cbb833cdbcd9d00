"""Isolation (eq. 9, 11) and localization (eq. 12-13) of a mean shift, with plausibility.

One implementation over n shifts at a time; a single shift is the n = 1 case.
"""

from dataclasses import dataclass

import numpy as np
from packoff_monitor.core.detector_config import INCIDENTS, THETA_D_LABELS
from packoff_monitor.core.glrt import direction_scores_many
from packoff_monitor.core.segments import inv_cov


@dataclass(frozen=True, slots=True)
class Isolation:
    """Incident of each shift and whether any incident was plausible for it.

    Attributes
    ----------
    index : ndarray of int, shape (n,)
        Index into :data:`INCIDENTS`.
    plausible : ndarray of bool, shape (n,)
        Some incident passed the plausibility rule (else ``index`` is the
        best score among all).
    """

    index: np.ndarray
    plausible: np.ndarray


class Isolator:
    """The whitened direction tests of Θ_D and Θ_I against a baseline.

    Parameters
    ----------
    config : DetectorConfig
        ``directions``, ``nominal_flow_m3_s``, ``significance_sigma``.
    baseline : Baseline
        S of Θ_D and the fault-free standard deviation of its window means.

    Notes
    -----
    The shift μ̂_1 - μ0 of Θ_D (Δq̂ scaled by q_nom) is compared with the
    columns of Υ_D by :func:`packoff_monitor.core.glrt.direction_scores`
    (the GLR of a shift along each column in the noise metric of the window
    mean μ̂_1, where the paper projects on unit directions, eq. 11). That
    metric has S's correlations and the fault-free standard deviations of
    the window mean (``window_sd_d``), not those of S/M. The θ̂ noise is
    slow (a window mean keeps ~0.7 of its sample σ), Δq̂'s is fast, the
    derivative of the storage term (0.09), so S/M weighs a θ̂_a shift about
    eight times too much against a Δq̂ shift (docs/method.md §4). Among the
    incidents that are
    *plausible* (not in the paper): every component the direction relies on
    (|Υ| ≥ half its largest entry) must have moved in that direction by more
    than ``significance_sigma`` fault-free standard deviations of the window
    mean, and no component with a non-zero entry may have moved
    significantly against it, except those the incident's ``sign_free``
    names (θ̂_a of a gas influx). Without a plausible incident the best
    score is taken.
    """

    def __init__(self, config, baseline):
        m = baseline.window_samples
        self.scale_d = np.array([1.0, 1.0, 1.0, 1.0 / config.nominal_flow_m3_s])
        self.directions = np.array([config.directions[name] for name in INCIDENTS],
                                   dtype=float).T                 # (4, 5), scaled units
        self.major = (np.abs(self.directions)
                      >= 0.5 * np.max(np.abs(self.directions), axis=0))
        self.signs = np.sign(self.directions)
        for column, name in enumerate(INCIDENTS):
            for label in config.sign_free.get(name, ()):
                if label not in THETA_D_LABELS:
                    raise ValueError(f'sign_free[{name!r}]: {label!r} is not one of '
                                     f'{", ".join(THETA_D_LABELS)}')
                row = THETA_D_LABELS.index(label)
                if self.major[row, column]:
                    raise ValueError(f'sign_free[{name!r}]: {label!r} defines {name}; '
                                     'its sign must be tested')
                self.signs[row, column] = 0.0
        self.sigma = float(config.significance_sigma)
        self.sd_d = (np.asarray(baseline.window_sd_d) if baseline.window_sd_d is not None
                     else np.sqrt(np.diag(baseline.s_d) / m))
        s_d = np.asarray(baseline.s_d, dtype=float)
        sd = np.sqrt(np.diag(s_d))
        window_s_d = s_d / np.outer(sd, sd) * np.outer(self.sd_d, self.sd_d)
        self.s_inv_scaled = inv_cov(window_s_d * np.outer(self.scale_d, self.scale_d))

    def isolate_many(self, delta_d, sigma: float = None) -> Isolation:
        """Incident of each Θ_D shift, shape (n, 4) in its own units (Δq̂ in m³/s).

        ``sigma``: the significance of the plausibility rule, in fault-free
        standard deviations of a window mean (default ``significance_sigma``).
        """
        delta_d = np.asarray(delta_d, dtype=float)
        z = delta_d / self.sd_d
        scores = direction_scores_many(delta_d * self.scale_d, self.directions,
                                       self.s_inv_scaled)
        moved = z[:, :, None] * self.signs[None, :, :]
        sig = self.sigma if sigma is None else float(sigma)
        plausible = (np.all(~self.major[None] | (moved > sig), axis=1)
                     & np.all((self.signs == 0)[None] | (moved > -sig), axis=1))
        anyp = np.any(plausible, axis=1)
        cand = np.where(anyp[:, None], np.where(plausible, scores, -np.inf), scores)
        return Isolation(np.argmax(cand, axis=1), anyp)

    def isolate(self, delta_d) -> str:
        """Incident type of one Θ_D shift, shape (4,) (the n = 1 case)."""
        return INCIDENTS[int(self.isolate_many(np.asarray(delta_d, dtype=float)[None]).index[0])]


def localize_many(delta_i, s_inv_i, deepest) -> np.ndarray:
    """1-based segment of each Θ_I shift (n, N_a): eq. (11-13) with Υ_I = I, whitened.

    ``deepest`` maps a segment to the deepest of its merged group
    (:attr:`SegmentTopology.deepest`).
    """
    delta_i = np.asarray(delta_i, dtype=float)
    eye = np.eye(delta_i.shape[1])
    return deepest[np.argmax(direction_scores_many(delta_i, eye, s_inv_i), axis=1) + 1]
