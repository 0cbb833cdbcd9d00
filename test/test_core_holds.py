"""The known-change hold: a move holds by how far the inputs went, not how fast."""

from dataclasses import replace

import numpy as np
from packoff_monitor.core.detector_config import DetectorConfig
from packoff_monitor.core.holds import HoldRule, known_change_hold
import pytest

CFG = DetectorConfig()
RATE = CFG.sample_rate_hz
Q = 1000.0e-3 / 60.0


def _series(minutes, choke):
    t = np.arange(0.0, minutes * 60.0, 1.0 / RATE)
    rng = np.random.default_rng(5)
    q = Q * (1.0 + 0.001 * rng.standard_normal(len(t)))
    u = choke(t) + 0.02 * rng.standard_normal(len(t))
    return t, q, u


def _ramp(t0, seconds, pct):
    return lambda t: 50.0 + pct * np.clip((t - t0) / seconds, 0.0, 1.0)


@pytest.mark.parametrize('seconds', [1.0, 20.0, 60.0, 120.0])
def test_a_choke_move_holds_whatever_its_speed(seconds):
    t, q, u = _series(10.0, _ramp(120.0, seconds, 4.0))
    hold = known_change_hold(t, q, u, CFG)
    assert not hold[t < 120.0].any()
    # Once held, each further half limit (1 %) of the ramp extends the hold: it lasts
    # settle_s past the ramp's last 1 %, whatever the ramp's speed.
    last_step = 120.0 + seconds * 3.0 / 4.0
    assert hold[(t > 120.0 + seconds) & (t < last_step + CFG.settle_s - 5.0)].all()
    assert not hold[t > 120.0 + seconds + CFG.settle_s + 15.0].any()


def test_a_slow_pump_ramp_holds():
    t = np.arange(0.0, 900.0, 0.1)
    q = Q * (1.0 + 0.2 * np.clip((t - 200.0) / 300.0, 0.0, 1.0))     # +200 L/min over 5 min
    hold = known_change_hold(t, q, np.full(len(t), 50.0), CFG)
    assert hold[(t > 210.0) & (t < 550.0)].all()
    assert not hold[t > 620.0].any()


def test_a_controller_dithering_around_its_level_holds_nothing():
    # An MPD controller holding its set point: ±0.8 % around 50 %, periods of 30-90 s.
    t, q, u = _series(60.0, lambda t: 50.0 + 0.5 * np.sin(t / 5.0) + 0.3 * np.sin(t / 14.0))
    assert not known_change_hold(t, q, u, CFG).any()


def test_a_walk_holds_from_when_it_has_gone_the_limit_until_it_stops():
    # 0.5 % every 30 s for 8 min from 50 %: never 2 % within 10 s, but 2 % after two
    # minutes; then each further 1 % at 50 % (a minute; relative, so a little more as the
    # choke opens) while held extends the hold.
    t, q, u = _series(14.0, lambda t: 50.0 + 0.5 * np.floor(np.minimum(t, 480.0) / 30.0))
    rule = HoldRule(CFG)
    h = rule.apply(t, q, u, rule.new_state())
    starts = t[h.changing]
    assert 110.0 < starts[0] < 160.0
    assert np.all(np.diff(starts) > 50.0) and np.all(np.diff(starts) < 95.0)
    assert h.holding[(t > starts[0]) & (t < 480.0 + CFG.settle_s - 35.0)].all()
    assert not h.holding[t > 480.0 + CFG.settle_s + 15.0].any()


@pytest.mark.parametrize('chunk', [1, 7, 333])
def test_the_rule_in_chunks_equals_one_call(chunk):
    t, q, u = _series(8.0, lambda t: 50.0 + 0.05 * t)        # a slow continuous walk
    rule = HoldRule(CFG)
    whole = rule.apply(t, q, u, rule.new_state())
    state = rule.new_state()
    parts = [rule.apply(t[i:i + chunk], q[i:i + chunk], u[i:i + chunk], state)
             for i in range(0, len(t), chunk)]
    for name in ('changing', 'holding', 'hold_end', 'prev_holding'):
        assert np.array_equal(np.concatenate([getattr(p, name) for p in parts]),
                              getattr(whole, name)), name


def test_the_back_pressure_pump_switched_on_holds():
    t, q, u = _series(10.0, lambda t: np.full(len(t), 50.0))
    bpp = np.where(t >= 200.0, 400.0e-3 / 60.0, 0.0)
    hold = known_change_hold(t, q, u, CFG, bpp)
    assert not hold[t < 200.0].any()
    assert hold[(t > 201.0) & (t < 200.0 + CFG.settle_s - 5.0)].all()
    assert not known_change_hold(t, q, u, CFG).any()


def test_meter_noise_at_a_high_rate_holds_nothing():
    # 3000 L/min with 0.2 % noise: 1 s means 10 s apart differ by 2.7 L/min (1 σ).
    t = np.arange(0.0, 3600.0, 0.1)
    q = 3.0 * Q * (1.0 + 0.002 * np.random.default_rng(9).standard_normal(len(t)))
    assert not known_change_hold(t, q, np.full(len(t), 50.0), CFG).any()


@pytest.mark.parametrize('level, pct, holds', [
    (25.0, 1.2, True), (50.0, 1.2, False), (50.0, 2.4, True), (80.0, 2.4, False),
    (80.0, 4.0, True)])
def test_a_choke_move_counts_by_its_relative_change_of_opening(level, pct, holds):
    # 2 % at 50 % changes a linear trim's area by 4 %; so does 1 % at 25 % and 3.2 % at 80 %.
    t, q, u = _series(6.0, lambda t: level + pct * np.clip((t - 120.0) / 20.0, 0.0, 1.0))
    hold = known_change_hold(t, q, u, CFG)
    assert not hold[t < 120.0].any()
    assert hold[t > 145.0].any() == holds


def test_in_points_the_choke_rule_ignores_the_opening():
    cfg = replace(CFG, choke_reference_pct=0.0)
    for level, pct, holds in ((25.0, 1.2, False), (80.0, 2.4, True)):
        t, q, u = _series(6.0, lambda t: level + pct * np.clip((t - 120.0) / 20.0, 0.0, 1.0))
        assert known_change_hold(t, q, u, cfg)[t > 145.0].any() == holds


def test_a_choke_closing_to_nothing_is_held_and_does_not_overflow():
    t, q, u = _series(6.0, lambda t: np.where(t < 120.0, 5.0, 0.0))
    with np.errstate(divide='raise', invalid='raise', over='raise'):   # log(0), inf - inf
        hold = known_change_hold(t, q, u, CFG)
    assert hold[(t > 121.0) & (t < 200.0)].all()


# --- with the MPD set point (core/holds.py, "With the MPD set point") ----------------------

def _mpd(minutes=12.0, sp_step_at=None, choke_move_at=None, choke_pct=4.0):
    """Return an MPD well at 60 bar: a set-point step of +2 bar and/or a choke walk of 4 %."""
    t, q, _ = _series(minutes, lambda t: 0.0 * t)
    sp = np.full(len(t), 60e5)
    u = np.full(len(t), 30.0)
    if sp_step_at is not None:
        sp[t >= sp_step_at] += 2e5
    if choke_move_at is not None:
        # The controller walks the choke over 60 s, and on for as long again.
        u += choke_pct * np.clip((t - choke_move_at) / 120.0, 0.0, 1.0)
    return t, q, u, sp


def test_with_a_set_point_the_choke_alone_starts_no_hold():
    # A controller answering an incident at a steady set point: the incident's alarm must
    # not be held (without the set point the same choke motion holds).
    t, q, u, sp = _mpd(choke_move_at=120.0)
    assert known_change_hold(t, q, u, CFG)[t > 130.0].any()
    assert not known_change_hold(t, q, u, CFG, setpoint_pa=sp).any()


def test_a_set_point_move_holds_and_the_choke_walking_after_it_extends_the_hold():
    t, q, u, sp = _mpd(sp_step_at=120.0, choke_move_at=121.0)
    hold = known_change_hold(t, q, u, CFG, setpoint_pa=sp)
    assert not hold[t < 120.0].any()
    # The set point alone would release settle_s after its step (210 s); the choke is
    # still walking until 241 s and holds on to its own settle_s after that.
    assert hold[(t > 120.5) & (t < 300.0)].all()
    assert not hold[t > 241.0 + CFG.settle_s + 15.0].any()
    alone = known_change_hold(t, q, np.full(len(t), 30.0), CFG, setpoint_pa=sp)
    assert not alone[t > 120.0 + CFG.settle_s + 15.0].any()


def test_a_pump_step_still_holds_with_a_set_point():
    t, q, u, sp = _mpd()
    q = np.where(t >= 200.0, 1.1 * q, q)
    hold = known_change_hold(t, q, u, CFG, setpoint_pa=sp)
    assert hold[(t > 201.0) & (t < 280.0)].all()


def test_without_a_set_point_at_some_samples_the_choke_rule_holds_there():
    # The controller leaves automatic control (NaN) at 60 s: then the choke starts holds.
    t, q, u, sp = _mpd(choke_move_at=120.0)
    sp[t >= 60.0] = np.nan
    hold = known_change_hold(t, q, u, CFG, setpoint_pa=sp)
    np.testing.assert_array_equal(hold, known_change_hold(t, q, u, CFG))


def test_the_set_point_rule_in_pieces_equals_one_pass():
    # The streaming path (n = 1) and chunks carry the latch and the set-point rule's state.
    t, q, u, sp = _mpd(sp_step_at=120.0, choke_move_at=121.0)
    sp[:50] = np.nan                      # the set point arrives after 5 s
    rule = HoldRule(CFG)
    whole = rule.apply(t, q, u, rule.new_state(), 0.0, sp)
    state = rule.new_state()
    cuts = [0, 1, 2, 49, 50, 51, 777, 1200, 1210, 3000, len(t)]
    parts = [rule.apply(t[a:b], q[a:b], u[a:b], state, 0.0, sp[a:b])
             for a, b in zip(cuts[:-1], cuts[1:])]
    for name in ('changing', 'holding', 'hold_end', 'prev_holding'):
        np.testing.assert_array_equal(np.concatenate([getattr(p, name) for p in parts]),
                                      getattr(whole, name), err_msg=name)
    assert whole.holding.any() and whole.hold_end.any()


def _restart(p_rise_bar=150.0, tau_s=60.0):
    """Return a pump restart at 100 s (0 -> 1000 L/min in 10 s) behind a fixed choke.

    p̂_c rises towards ``p_rise_bar`` with time constant ``tau_s`` after the pump.
    """
    t = np.arange(0.0, 900.0, 0.1)
    q = Q * np.clip((t - 100.0) / 10.0, 0.0, 1.0)
    p = 1.0e5 + p_rise_bar * 1.0e5 * (1.0 - np.exp(-np.maximum(t - 110.0, 0.0) / tau_s))
    return t, q, np.full(len(t), 20.0), p


def test_a_hold_goes_on_while_the_well_still_pressurises():
    t, q, u, p = _restart()
    rule = HoldRule(CFG)
    plain = rule.apply(t, q, u, rule.new_state()).holding
    tail = rule.apply(t, q, u, rule.new_state(), p_c_pa=p).holding
    # Without p̂_c the hold ends settle_s after the pump stopped moving (its 10 s means).
    assert not plain[t > 110.0 + CFG.settle_s + 15.0].any()
    # With it, until the rise slows under 1 bar in 10 s (150/60 e^(-t/60) = 0.1 bar/s:
    # 193 s after the pump), then change_lookback_s more; never before that.
    ends = 110.0 + 60.0 * np.log(150.0 / 60.0 / 0.1)
    assert tail[(t > 101.0) & (t < ends - 5.0)].all()
    assert not tail[t > ends + 2.0 * CFG.change_lookback_s].any()
    # Off: the inputs' rule alone.
    off = HoldRule(replace(CFG, pressure_tail_pa=0.0))
    np.testing.assert_array_equal(off.apply(t, q, u, off.new_state(), p_c_pa=p).holding, plain)


def test_the_choke_pressure_alone_starts_no_hold():
    # A pressure rise at steady inputs (an incident's) is not an operation.
    t = np.arange(0.0, 600.0, 0.1)
    p = 50.0e5 + 20.0e5 * np.clip((t - 300.0) / 20.0, 0.0, 1.0)
    rule = HoldRule(CFG)
    h = rule.apply(t, np.full(len(t), Q), np.full(len(t), 30.0), rule.new_state(), p_c_pa=p)
    assert not h.holding.any()


@pytest.mark.parametrize('chunk', [1, 7, 1000])
def test_the_pressure_tail_in_pieces_equals_one_pass(chunk):
    t, q, u, p = _restart()
    p = p.copy()
    p[4000:4050] = np.nan                     # p̂_c missing for 5 s: the last one counts
    rule = HoldRule(CFG)
    whole = rule.apply(t, q, u, rule.new_state(), p_c_pa=p).holding
    state = rule.new_state()
    parts = [rule.apply(t[a:a + chunk], q[a:a + chunk], u[a:a + chunk], state,
                        p_c_pa=p[a:a + chunk]).holding for a in range(0, len(t), chunk)]
    np.testing.assert_array_equal(np.concatenate(parts), whole)
