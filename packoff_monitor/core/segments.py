"""Annulus segment topology: merged segments when sensors are out of use, and Θ_I on them.

With annulus sensor i (i ≥ 2) out of use the observer publishes one merged θ̂
for the segments i - 1 and i, repeated for each of them
(:func:`packoff_monitor.core.screen.merged_groups`). This module holds what
the detector needs of that: which segments are one (:class:`SegmentTopology`),
the matrices between Θ_I and the merged Θ_I,r (:func:`group_matrices`), and
the location statistics in use for a set of sensors out
(:func:`location_statistics`).
"""

from dataclasses import dataclass

import numpy as np
from packoff_monitor.core.glrt import chi2_threshold
from packoff_monitor.core.screen import merged_groups


def inv_cov(s) -> np.ndarray:
    """S⁻¹ computed on the correlation matrix (the components' units differ)."""
    s = np.atleast_2d(np.asarray(s, dtype=float))
    sd = np.sqrt(np.maximum(np.diag(s), 1e-300))
    corr = s / np.outer(sd, sd)
    corr = corr + 1e-9 * np.eye(len(sd))
    return np.linalg.inv(corr) / np.outer(sd, sd)


def segment_weights(model, config) -> np.ndarray:
    """Friction of each annulus segment at the nominal flow, Pa (weights of merged θ̂)."""
    return np.asarray(model.friction_pa(config.nominal_flow_m3_s), dtype=float)[3:]


def group_matrices(n_annulus: int, sensors_out: int, weights):
    """Matrices of Θ_I with annulus sensors out of use (:func:`screen.merged_groups`).

    Returns
    -------
    w : ndarray, shape (r, N_a)
        Θ_I,r = w Θ_I: one row per group, the ``weights``-weighted mean of
        its segments' θ̂ (what the observer's merged θ̂ tracks).
    a : ndarray, shape (N_a, r)
        Θ_I = a Θ_I,r: the merged θ̂ repeated for every segment of its group
        (what the observer publishes).
    """
    groups = merged_groups(n_annulus, sensors_out)
    w = np.zeros((len(groups), n_annulus))
    a = np.zeros((n_annulus, len(groups)))
    weights = np.asarray(weights, dtype=float)
    for r, g in enumerate(groups):
        idx = np.array(g) - 1
        w[r, idx] = weights[idx] / weights[idx].sum()
        a[idx, r] = 1.0
    return w, a


@dataclass(frozen=True, slots=True)
class SegmentTopology:
    """The annulus segments as monitored with a set of sensors out of use.

    Attributes
    ----------
    segments : tuple
        The well's segments (``top_m``, ``bottom_m``), deepest first.
    sensors_out : int
        Annulus sensors out of use (bit i - 1 for sensor i).
    groups : tuple of tuple of int
        1-based segments monitored as one, deepest first.
    deepest : ndarray of int, shape (N_a + 1,)
        Segment → the deepest segment of its group (index 0 unused).
    """

    segments: tuple
    sensors_out: int
    groups: tuple
    deepest: np.ndarray

    @classmethod
    def of(cls, segments, sensors_out: int = 0) -> 'SegmentTopology':
        """Topology of ``segments``, sensors in ``sensors_out`` out (sensor 1 never merges)."""
        n_a = len(segments)
        groups = tuple(tuple(g) for g in merged_groups(n_a, int(sensors_out) & ~1))
        deepest = np.arange(n_a + 1)
        for g in groups:
            deepest[list(g)] = g[0]
        return cls(tuple(segments), int(sensors_out), groups, deepest)

    def group_of(self, segment: int) -> tuple:
        """Return the merged segments ``segment`` belongs to (itself when none is merged)."""
        for g in self.groups:
            if segment in g:
                return g
        return (segment,)

    def span(self, segment: int) -> tuple:
        """(top_m, bottom_m, last segment or None) of ``segment``'s group of merged segments."""
        g = self.group_of(segment)
        return (self.segments[g[-1] - 1].top_m, self.segments[g[0] - 1].bottom_m,
                g[-1] if len(g) > 1 else None)


@dataclass(frozen=True, slots=True)
class LocationStatistics:
    """Θ_I statistics in use for a set of sensors out of use.

    Attributes
    ----------
    s_inv : ndarray, shape (N_a, N_a)
        S⁻¹ of Θ_I (S⁺ = a⁺ᵀ S_r⁻¹ a⁺ with sensors out), [-].
    h_i : float
        Threshold of g_I [-].
    proj : ndarray, shape (N_a, N_a) or None
        a w: μ of Θ_I as the observer publishes it merged; None when none is.
    """

    s_inv: np.ndarray
    h_i: float
    proj: object

    def project(self, mu_i) -> np.ndarray:
        """μ of Θ_I as the observer publishes it with sensors out of use (a w μ)."""
        return mu_i if self.proj is None else self.proj @ mu_i


def location_statistics(baseline, sensors_out: int, weights) -> LocationStatistics:
    """S⁻¹, h_I and the projection of Θ_I with the sensors in ``sensors_out`` out of use.

    g_I is computed on Θ_I,r: with the pseudo-inverse S⁺ = a⁺ᵀ S_r⁻¹ a⁺
    the N_a-vector test equals the r-vector one, so the rest of the detector
    is unchanged; μ0 is projected (a w μ0), S_r and h_I are the baseline's
    for this set of sensors (:attr:`Baseline.degraded_i`), or, for a
    baseline without them, w S wᵀ and h_I scaled by the χ² thresholds of the
    two dimensions (approximate). Sensor 1 does not merge.
    """
    n_a = len(baseline.mu0_i)
    merge = int(sensors_out) & ~1
    if merge == 0:
        return LocationStatistics(inv_cov(baseline.s_i), float(baseline.h_i), None)
    w, a = group_matrices(n_a, merge, weights)
    var = (baseline.degraded_i or {}).get(merge)
    if var is not None:
        s_r = np.asarray(var['s_i'], dtype=float)
        h_i = float(var['h_i'])
    else:
        s_r = w @ np.asarray(baseline.s_i) @ w.T
        h_i = float(baseline.h_i * chi2_threshold(baseline.p_fa, len(w))
                    / chi2_threshold(baseline.p_fa, n_a))
    a_pinv = np.linalg.pinv(a)
    return LocationStatistics(a_pinv.T @ inv_cov(s_r) @ a_pinv, h_i, a @ w)
