"""Friction model (eq. 2), regressands (eq. 1e-1h) and calibration."""

from dataclasses import replace

import numpy as np
from packoff_monitor.core.hydraulics import (Calibration, fit_calibration, FRICTION_TERMS,
                                             HydraulicsModel)
from packoff_monitor.core.synthetic import (example_calibration, paper_well,
                                            power_law_calibration, synthetic_series)
from packoff_monitor.errors import CalibrationError
from packoff_monitor.rig import channels, RigSeries
import pytest

SEED = 4242
L_MIN = 1.0e-3 / 60.0


def test_friction_terms():
    """Names fixed by the shared API."""
    assert FRICTION_TERMS(4) == ('d', 'b', 'a', 'a1', 'a2', 'a3', 'a4')


def test_regressands_return_theta_f_on_clean_data():
    """y_j of eq. (1e-1h) equals θ_j f_j(q) for data built from eq. (1e-1h)."""
    well = paper_well()
    model = HydraulicsModel(well, example_calibration(well))
    q = 900 * L_MIN
    f = model.friction_pa(q)
    theta = np.array([1.1, 0.9, 0.0, 1.3, 1.0, 1.2, 1.1])
    theta[2] = theta[3:] @ f[3:] / f[2]          # θ_a f_a = Σ θ_ai f_ai (f_a = Σ f_ai)
    s = synthetic_series(model, np.arange(3) * 0.1, q, theta, noise_rel=0.0)
    y = model.measured_friction_pa(s.matrix)
    np.testing.assert_allclose(y, np.tile(theta * model.friction_pa(q), (3, 1)), rtol=1e-9)


def _sweep(model, levels_l_min, hold_s=150.0, seed=SEED, noise_rel=1e-3):
    t = np.arange(0.0, hold_s * len(levels_l_min), 0.1)
    q = np.repeat(np.asarray(levels_l_min) * L_MIN, int(round(hold_s / 0.1)))[:len(t)]
    return synthetic_series(model, t, q, np.ones(len(model.terms)), noise_rel=noise_rel,
                            seed=seed)


def test_fit_calibration_recovers_known_coefficients():
    """Sweep 300-1100 L/min (the paper's range) from known k_j1, k_j2; noise 0.1 %.

    Each level keeps 120 s = 1200 samples after settling: the level mean of
    y_a1 has std ≈ 0.001·250 bar / √1200 ≈ 0.7 kPa; k2 errors of a few % on the
    segments and < 1 % on the large terms follow.
    """
    well = paper_well()
    truth = example_calibration(well)
    model = HydraulicsModel(well, truth)
    series = _sweep(model, [300, 500, 700, 900, 1100])
    cal = fit_calibration(series, well, compressible=False)
    for t in ('d', 'b', 'a'):
        assert cal.k2_pa_s2_m6[t] == pytest.approx(truth.k2_pa_s2_m6[t], rel=0.01)
        assert cal.r_squared[t] > 0.999
    for t in ('a1', 'a2', 'a3', 'a4'):
        assert cal.k2_pa_s2_m6[t] == pytest.approx(truth.k2_pa_s2_m6[t], rel=0.05)
    assert cal.k1_pa['b'] == pytest.approx(truth.k1_pa['b'], rel=0.05)
    assert len(cal.flow_levels_m3_s) == 5
    # choke: g_c = q_c / sqrt(p_c - p_c0) with q_c = q_p varying, p_c fixed: one opening.
    assert len(cal.choke.opening_pct) == 1
    assert cal.choke.opening_pct[0] == pytest.approx(50.0, abs=0.01)


def test_fit_calibration_needs_levels():
    """A constant-flow series is not a sweep."""
    well = paper_well()
    model = HydraulicsModel(well, example_calibration(well))
    with pytest.raises(CalibrationError, match='steady flow level'):
        fit_calibration(_sweep(model, [1000, 1000]), well)


def test_calibration_roundtrip(tmp_path):
    """save() then load() gives the same coefficients."""
    well = paper_well()
    cal = fit_calibration(_sweep(HydraulicsModel(well, example_calibration(well)),
                                 [400, 700, 1000]), well, compressible=False)
    path = tmp_path / 'cal.yaml'
    cal.save(path)
    back = Calibration.load(path)
    assert back.k1_pa == cal.k1_pa and back.k2_pa_s2_m6 == cal.k2_pa_s2_m6
    assert back.choke == cal.choke and back.residual_pa == cal.residual_pa
    assert back.flow_levels_m3_s == cal.flow_levels_m3_s
    assert back.compressible_hydrostatics is False


def test_calibration_load_errors_name_file_and_key(tmp_path):
    """One line naming the file and the key."""
    path = tmp_path / 'bad.yaml'
    path.write_text('k1_pa: {d: 1, b: 2, a: 3}\nk2_pa_s2_m6: {d: 1, b: x, a: 3}\n')
    with pytest.raises(CalibrationError, match=r'bad.yaml.*k2_pa_s2_m6\.b'):
        Calibration.load(path)
    with pytest.raises(CalibrationError, match='file not found'):
        Calibration.load(tmp_path / 'missing.yaml')
    path.write_text('k1_pa: {d: 1, b: 2}\nk2_pa_s2_m6: {d: 1, b: 2}\n')
    with pytest.raises(CalibrationError, match=r'k1_pa\.a'):
        Calibration.load(path)


def test_model_rejects_calibration_without_segments():
    """A calibration for fewer sensors than the well has fails with the term name."""
    well = paper_well()
    cal = example_calibration(well)
    short = Calibration(k1_pa={k: v for k, v in cal.k1_pa.items() if k != 'a4'},
                        k2_pa_s2_m6={k: v for k, v in cal.k2_pa_s2_m6.items() if k != 'a4'})
    with pytest.raises(CalibrationError, match="'a4'"):
        HydraulicsModel(well, short)


def test_expected_theta_is_one_without_residuals():
    """No sweep residuals: θ does not move with flow."""
    well = paper_well()
    model = HydraulicsModel(well, example_calibration(well))
    np.testing.assert_allclose(model.expected_theta(800 * L_MIN), 1.0)
    assert isinstance(RigSeries(np.zeros(1), np.zeros((1, 11))).n_annulus, int)


def _bundled_sweep():
    from pathlib import Path
    from packoff_monitor.bag.series import read_rig_series
    from packoff_monitor.well import load_well
    bags = Path(__file__).resolve().parents[1] / 'bags'
    if not (bags / 'calibration_sweep' / 'metadata.yaml').exists():
        pytest.skip('bags/calibration_sweep not present')
    well = load_well(bags / 'paper_well.yaml')
    return well, read_rig_series(bags / 'calibration_sweep', well.n_annulus)


def test_storage_factors_follow_a_softer_annulus():
    """The sweep's choke steps tell the annulus factor; the pump steps the drillstring's.

    The bundled sweep (the paper well, rigid pipe) gives factors near 1. The same sweep with
    the choke flow a softer annulus would give (q_c less 0.3 x the rate the annulus stores
    at the well file's V/β, i.e. an annulus 1.3 times as compliant) must give an annulus
    factor 0.3 higher and the drillstring's unchanged, and explain the flow better than the
    well file's V/β.
    """
    well, series = _bundled_sweep()
    cal = fit_calibration(series, well)
    assert set(cal.storage_factors) == {'drillstring', 'annulus'}
    assert 0.85 < cal.storage_factors['drillstring'] < 1.15
    assert 0.85 < cal.storage_factors['annulus'] < 1.15
    model = HydraulicsModel(well, replace(cal, storage_factors={}))
    _, w_a = model.storage_weights_m3_pa()
    cols = [f'annulus_pressure_{i + 1}_pa' for i in range(well.n_annulus)] + [
        'choke_pressure_pa']
    s_a = (np.column_stack([series.column(c) for c in cols]) @ w_a.T).sum(axis=1)
    softer = series.matrix.copy()
    j = [c.key for c in channels(well.n_annulus)].index('choke_flow_m3_s')
    softer[:, j] -= 0.3 * np.gradient(s_a, series.t_s)
    soft = fit_calibration(RigSeries(series.t_s, softer, series.start_ns), well)
    assert soft.storage_factors['annulus'] - cal.storage_factors['annulus'] == \
        pytest.approx(0.3, abs=0.03)
    assert soft.storage_factors['drillstring'] == \
        pytest.approx(cal.storage_factors['drillstring'], abs=0.03)
    before, after = soft.storage_rms_m3_s
    assert after < 0.8 * before
    # The model uses them: the annulus compliance is the factor times V_a/β.
    fitted = HydraulicsModel(well, soft)
    assert fitted.annulus_compliance_m3_pa == pytest.approx(
        soft.storage_factors['annulus'] * well.annulus_volume_m3 / well.bulk_modulus_pa)


def test_storage_factors_roundtrip_and_bad_values(tmp_path):
    """Written and read back; a factor outside [0.5, 2] is refused naming the key."""
    well, series = _bundled_sweep()
    cal = fit_calibration(series, well).for_well(well)
    path = tmp_path / 'cal.yaml'
    cal.save(path)
    back = Calibration.load(path, well)
    assert back.storage_factors == cal.storage_factors
    assert back.storage_rms_m3_s == pytest.approx(cal.storage_rms_m3_s)
    text = path.read_text()
    path.write_text(text.replace(f"annulus: {cal.storage_factors['annulus']!r}",
                                 'annulus: 7.0'))
    with pytest.raises(CalibrationError, match=r'cal.yaml.*storage_factors\.annulus'):
        Calibration.load(path)
    # A calibration from before the factors: the well file's V/β.
    old = Calibration.from_dict({k: v for k, v in cal.to_dict().items()
                                 if k != 'storage_factors'})
    assert old.storage_factors == {}
    assert HydraulicsModel(well, old).annulus_compliance_m3_pa == pytest.approx(
        well.annulus_volume_m3 / well.bulk_modulus_pa)


def test_storage_factors_need_a_choke_flow_and_bridge_gaps():
    """Without a choke flow meter nothing is fitted; a dropped sample changes little."""
    from packoff_monitor.core.hydraulics import fit_storage_factors
    well, series = _bundled_sweep()
    model = HydraulicsModel(well, fit_calibration(series, well))
    j = [c.key for c in channels(well.n_annulus)].index('choke_flow_m3_s')
    blind = series.matrix.copy()
    blind[:, j] = np.nan
    assert fit_storage_factors(RigSeries(series.t_s, blind, series.start_ns), model) == ({}, ())
    gappy = series.matrix.copy()
    gappy[5000:5010, j] = np.nan                    # 1 s of choke flow lost mid-sweep
    factors, rms = fit_storage_factors(RigSeries(series.t_s, gappy, series.start_ns), model)
    for part, k in model.calibration.storage_factors.items():
        assert factors[part] == pytest.approx(k, abs=0.02)
    assert len(rms) == 2 and rms[1] <= rms[0]


def test_friction_elasticity_is_the_slope_the_sweep_measured():
    """A yield-stress annulus: eq. (2)'s slope is not the friction's; the sweep's is.

    The true friction of every term goes as c q^n (n 1.2 in the drillstring, 2
    at the bit, 0.5 in the annulus, as a plug-like laminar flow); eq. (2) fitted
    to the sweep's levels has a slope d ln f / d ln q far from 0.5 near the
    sweep's top (0.84 at 1150 L/min), the calibrated steady law f + r (its
    residuals) the true one.
    """
    well = paper_well()
    cal = example_calibration(well)
    levels = np.arange(400.0, 1300.0, 100.0) * L_MIN
    exps = {t: (1.2 if t == 'd' else 2.0 if t == 'b' else 0.5) for t in cal.k1_pa}
    fitted = power_law_calibration(cal, levels, exps)
    model = HydraulicsModel(well, fitted)
    a = model.terms.index('a')
    q = 1150 * L_MIN                  # near the sweep's top, where a well is often drilled
    eq2 = 2.0 * q * q * model.k2_pa_s2_m6 / model.friction_pa(q)
    assert eq2[a] > 0.8
    e = model.friction_elasticity(q)
    np.testing.assert_allclose(e, [exps[t] for t in model.terms], rtol=0.03)
    # One value per flow and term for a series; held beyond the sweep, continuous within.
    np.testing.assert_allclose(model.friction_elasticity(np.array([q, q]))[1], e)
    np.testing.assert_allclose(model.friction_elasticity(2000 * L_MIN),
                               model.friction_elasticity(levels[-1]))
    np.testing.assert_allclose(model.friction_elasticity(levels[3] * (1 + 1e-9)),
                               model.friction_elasticity(levels[3] * (1 - 1e-9)), atol=1e-6)
    # Without a sweep: eq. (2)'s own slope.
    bare = HydraulicsModel(well, replace(fitted, flow_levels_m3_s=(), residual_pa={}))
    np.testing.assert_allclose(bare.friction_elasticity(q), eq2)
