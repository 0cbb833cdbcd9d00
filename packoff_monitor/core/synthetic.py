"""Synthetic rig data generated from the core's own model (eq. 1e-1h, 2), for tests.

Not a simulator of the well (that is :mod:`packoff_monitor.sim`): pressures
are the steady relations of eq. (1e-1h) with friction ``θ_j f_j(q)``, plus
Gaussian noise, so that the observer's fixed point is known exactly.
"""

from dataclasses import replace

import numpy as np

from packoff_monitor.core.hydraulics import Calibration, FRICTION_TERMS, HydraulicsModel
from packoff_monitor.rig import RigSeries, SCALAR_CHANNELS
from packoff_monitor.well import Well, well_from_dict

#: The paper's well (Sec. 4), as in bags/paper_well.yaml.
PAPER_WELL = {
    'name': 'paper-well', 'vertical_depth_m': 2530.0,
    'drillstring': {'inner_diameter_m': 0.1086, 'outer_diameter_m': 0.127},
    'hole_diameter_m': 0.2159, 'annulus_sensor_depths_m': [2530.0, 1980.0, 1230.0, 330.0],
    'fluid': {'density_kg_m3': 1000.0, 'bulk_modulus_pa': 2.2e9},
    'choke_downstream_pressure_pa': 1.0e5,
}


def paper_well() -> Well:
    """Return the paper's 2530 m vertical well with four annulus sensors."""
    return well_from_dict(PAPER_WELL, source='<paper well>')


def example_calibration(well: Well) -> Calibration:
    """Plausible friction coefficients for ``well`` (turbulent water, ~1000 L/min).

    Drillstring ~6 bar, bit ~40 bar, annulus ~1.5 bar at 1000 L/min, the annulus
    split over the segments in proportion to their length. k_j1 is a small
    offset (10 % of the friction at 1000 L/min). Incompressible hydrostatics,
    as :func:`synthetic_series` generates.
    """
    q = 1.0e-3 * 1000.0 / 60.0
    f_nom = {'d': 6.0e5, 'b': 40.0e5, 'a': 1.5e5}
    depths = list(well.annulus_sensor_depths_m) + [0.0]
    h1 = depths[0]
    for i in range(well.n_annulus):
        f_nom[f'a{i + 1}'] = 1.5e5 * (depths[i] - depths[i + 1]) / h1
    k1 = {t: 0.1 * f for t, f in f_nom.items()}
    k2 = {t: 0.9 * f / q ** 2 for t, f in f_nom.items()}
    terms = FRICTION_TERMS(well.n_annulus)
    return Calibration(k1_pa={t: k1[t] for t in terms}, k2_pa_s2_m6={t: k2[t] for t in terms},
                       compressible_hydrostatics=False)


def power_law_calibration(calibration: Calibration, levels_m3_s, exponents: dict,
                          friction_pa: float = 3.0e6, flow_ref_m3_s: float = 1.0e-3 * 1000.0 / 60.0
                          ) -> Calibration:
    """Return ``calibration`` fitted to frictions c q^n at a sweep's levels (their residuals kept).

    Each term j's true friction is ``friction_pa`` (q / ``flow_ref_m3_s``)^n_j,
    n_j = ``exponents[j]``; eq. (2) is fitted to it at ``levels_m3_s`` by least
    squares and the level residuals are kept, so that the calibrated steady law
    is the true one at the levels (a yield-stress annulus, a laminar or a
    turbulent one, whatever eq. (2)'s own slope).
    """
    levels = np.asarray(levels_m3_s, dtype=float)
    a = np.column_stack([levels ** 2, np.ones(len(levels))])
    k1, k2, resid = {}, {}, {}
    for t, n in exponents.items():
        true = friction_pa * (levels / flow_ref_m3_s) ** n
        (k2[t], k1[t]), *_ = np.linalg.lstsq(a, true, rcond=None)
        resid[t] = list(true - a @ np.array([k2[t], k1[t]]))
    return replace(calibration, k1_pa=k1, k2_pa_s2_m6=k2, flow_levels_m3_s=tuple(levels),
                   residual_pa=resid)


def synthetic_series(model: HydraulicsModel, t_s, flow_m3_s, theta, *, noise_rel=1.0e-3,
                     choke_pressure_pa=10.0e5, choke_opening_pct=50.0, delta_q_m3_s=0.0,
                     seed=0) -> RigSeries:
    """Pressures and flows of eq. (1e-1h) with ``θ`` and the path's mass balance, plus noise.

    Parameters
    ----------
    model : HydraulicsModel
        Well and calibration.
    t_s : ndarray, shape (n,)
        s.
    flow_m3_s : float or ndarray, shape (n,)
        Pump flow = bit flow, m³/s.
    theta : ndarray, shape (n_terms,) or (n, n_terms)
        True θ per term [-]; the annulus total θ_a f_a should equal the sum
        of the segments' for consistency (not enforced).
    noise_rel : float
        Noise standard deviation as a fraction of each channel's mean (the
        paper: 0.001) [-].
    choke_pressure_pa, choke_opening_pct, delta_q_m3_s : float or ndarray
        p_c (Pa), u_c (%), q_c - q_p (m³/s).
    seed : int
        For ``np.random.default_rng``.

    Returns
    -------
    RigSeries
    """
    t = np.asarray(t_s, dtype=float)
    n = len(t)
    q = np.broadcast_to(np.asarray(flow_m3_s, dtype=float), (n,))
    th = np.broadcast_to(np.asarray(theta, dtype=float), (n, len(model.terms)))
    fr = th * model.friction_pa(q)
    rho_g = model.hydrostatic_pa[0] / model.sensor_depths_m[0]
    p_c = np.broadcast_to(np.asarray(choke_pressure_pa, dtype=float), (n,))
    n_a = model.n_annulus
    depths = np.append(model.sensor_depths_m, 0.0)
    p_a = np.empty((n, n_a))
    upper = p_c
    for i in reversed(range(n_a)):
        p_a[:, i] = upper + fr[:, 3 + i] + rho_g * (depths[i] - depths[i + 1])
        upper = p_a[:, i]
    p_d = p_a[:, 0] + fr[:, 1]
    p_p = p_d + fr[:, 0] - rho_g * depths[0]
    m = np.zeros((n, len(SCALAR_CHANNELS) + n_a))
    m[:, 0], m[:, 1], m[:, 2] = p_p, p_c, p_d
    m[:, 3] = q
    m[:, 4] = 0.0
    # Mass balance of the path: the return flow is the pump flow plus Δq less the
    # rate at which the pressures store mud (HydraulicsModel.storage_weights_m3_pa).
    # Without it a pressure ramp (a pack-off building up) showed as a flow gain.
    w_d, w_a = model.storage_weights_m3_pa()
    stored = (np.column_stack([p_p, p_d]) @ w_d
              + np.column_stack([p_a, p_c]) @ w_a.sum(axis=0))
    rate = np.gradient(stored, t) if n > 1 else np.zeros(n)
    m[:, 5] = q + delta_q_m3_s - rate
    m[:, 6] = choke_opening_pct
    m[:, 7] = np.nan                      # no MPD set point
    m[:, 8:] = p_a
    rng = np.random.default_rng(seed)
    scale = noise_rel * np.abs(m.mean(axis=0))
    m = m + rng.standard_normal(m.shape) * scale
    return RigSeries(t, m)
