"""Known operational changes: the rule that holds confirmation after a pump or choke move.

θ̂ moves with the flow even without an incident: eq. (2) is only a fit of a
Reynolds-dependent friction, and the q_b = q_p assumption and the observer
lag make every pump or choke move a transient. Confirmation is held until
``settle_s`` after the inputs stop moving (departure from the paper, which
has no such rule). The inputs count as moving when the 1 s mean of q_p or
u_c, or of the back-pressure pump flow q_bpp (switched on or off before and
after a connection on an MPD rig, or to hold the back-pressure),

* moved by more than ``flow_change_m3_s`` (or ``flow_change_fraction`` of the
  flow, if more) / ``choke_change_pct`` within
  ``change_lookback_s`` (a step or a fast ramp), or
* is further than that from the level where the rule last saw it move (the
  *reference*, set at every such sample): a move counts by how far it went,
  not by how fast, so a choke opened 4 % over a minute, or a controller
  walking the choke in small steps, holds as a step of the same size does.
  Small motion around a level (a controller holding a set point) never
  reaches the limit and holds nothing.

A choke move counts by its relative change of opening (the relative change
of a linear trim's flow area, which is what moves the pressures: the choke
pressure goes as 1/area²): the rule sees u_ref ln(u_c / u_ref), u_ref =
``choke_reference_pct``, so that ``choke_change_pct`` holds at u_ref and in
proportion to the opening elsewhere. At 25 % a move of 1 % changes the area
by 4 %, as 2 % does at 50 %; on a development well's MPD choke at 25-31 %
(65-70 bar) set-point moves of 1.2-1.7 % raised three alarms under a rule in
points.

While a hold stands, the distance rule's limits are halved
(:attr:`HoldRule.HELD_FRACTION`): the rest of a move that began the hold
extends it, so that the hold ends ``settle_s`` after the inputs stop moving,
not after they last crossed the full limit (on a development well an MPD
set-point move walked the choke 2 % over 84 s; the hold triggered 1 % into
it and ended 38 s after the move, while θ̂_a still stood 6 σ off, and a
pack-off was raised).

**With the MPD set point** (the optional input ``rig/mpd/pressure_setpoint``,
the set point of an MPD system's automatic choke control): an MPD controller
moves the choke *because* the well's pressures moved, and an incident moves
them first, so the choke's own motion cannot tell an operation from an
incident. On wells under automatic control the holds are then *started* by
the set point, the pump flow and the back-pressure pump flow (the set point
moved by more than ``setpoint_change_pa``, fast or far as above), and the
choke's motion only *extends* a standing hold: from the first sample a
set-point hold covers, a hold the choke rule gives goes on counting until
the choke rule holds no more. So a controller still walking the choke after
a set-point step or through a pump ramp stays held, and a controller
answering a pack-off at a steady set point does not hide it. At samples
without a set point (NaN: no MPD system, or its controller not in automatic
control) the choke starts holds as before. Measured on the 36 development
wells (docs/evaluation_random.md, "The MPD set point as an input"): without
the set point the choke rule held through the controller's answer to five
abrupt pack-offs on bottom-hole control, which were raised 113-167 s late;
the set point alone, with the choke ignored, raised more false alarms than
today's rule (a controller still walking the choke after the set point
stopped).

**The pressure tail.** A hold the inputs (or the set point) started goes on
while the choke pressure p̂_c still moves by more than ``pressure_tail_pa``
within ``change_lookback_s``, and ``change_lookback_s`` after
(:meth:`HoldRule._with_tail`): behind a fixed choke a well pressurises for
minutes after a restart, long after the pump stopped moving. p̂_c's motion
alone starts no hold.

:class:`HoldRule` is the one implementation: :meth:`HoldRule.apply` takes n
samples and the carried :class:`HoldState` (like ``scipy.signal.lfilter``
with ``zi``), so that the detector's streaming path is its n = 1 case, the
batch path its n > 1 case, and :func:`known_change_hold` (the evaluation's
baselines) a fresh run of it.
"""

from dataclasses import dataclass
import math

import numpy as np

#: Openings below this count as this in the relative choke rule, %: the log of a
#: closing choke would grow without bound (a closed choke stops the flow, which
#: the flow rule holds).
CHOKE_FLOOR_PCT = 1.0


@dataclass(slots=True)
class RuleState:
    """What one rule of :class:`HoldRule` carries from one call to the next.

    Attributes
    ----------
    raw : ndarray, shape (k, 3)
        The last k = 1 s of (q_p m³/s, u_c as the rule sees it (u_ref
        ln(u_c / u_ref), %, or u_c itself with ``choke_reference_pct`` 0),
        q_bpp m³/s), oldest first.
    raw_sum : ndarray, shape (3,)
        Their running sum.
    n_raw : int
        Samples in ``raw`` so far (≤ k).
    means : ndarray, shape (L, 3)
        The last L = ``change_lookback_s`` of 1 s means, oldest first.
    n_means : int
        Means in ``means`` so far (≤ L).
    hold_until_s : float
        Confirmation is held before this time, s.
    reference : ndarray, shape (3,)
        Where the inputs last moved (1 s means; NaN before the first sample).
    """

    raw: np.ndarray
    raw_sum: np.ndarray
    n_raw: int
    means: np.ndarray
    n_means: int
    hold_until_s: float = -math.inf
    reference: np.ndarray = None


@dataclass(slots=True)
class HoldState:
    """What :meth:`HoldRule.apply` carries from one call to the next.

    Attributes
    ----------
    inputs : RuleState
        The rule over q_p, u_c and q_bpp.
    mpd : RuleState or None
        The rule over q_p, the MPD set point and q_bpp, from the first sample
        with a set point on (None before).
    extend : bool
        The choke rule's hold extends the set-point rule's (the latch of the
        module docstring).
    setpoint_pa : float
        The last finite set point (what a NaN one counts as in the set-point
        rule), Pa.
    holding : bool
        Whether the last sample was held.
    tail : RuleState or None
        The rule over the choke pressure p̂_c (its tail after a change), from
        the first sample with a finite p̂_c (None before, or without the rule).
    tail_extend : bool
        The pressure rule's hold extends the inputs' (its latch).
    pressure_pa : float
        The last finite p̂_c (what a NaN one counts as), Pa.
    """

    inputs: RuleState
    mpd: RuleState = None
    extend: bool = False
    setpoint_pa: float = math.nan
    holding: bool = False
    tail: RuleState = None
    tail_extend: bool = False
    pressure_pa: float = math.nan


@dataclass(frozen=True, slots=True)
class Holds:
    """The hold rule's verdict per sample.

    Attributes
    ----------
    changing : ndarray of bool, shape (n,)
        The inputs moved more than the rule's limits, fast or far (a hold (re)starts).
    holding : ndarray of bool, shape (n,)
        Confirmation is held.
    hold_end : ndarray of bool, shape (n,)
        First sample after a hold.
    prev_holding : ndarray of bool, shape (n,)
        Whether the sample before was held.
    """

    changing: np.ndarray
    holding: np.ndarray
    hold_end: np.ndarray
    prev_holding: np.ndarray


class HoldRule:
    """The known-change hold of :mod:`packoff_monitor.core.holds` at a sample rate.

    Parameters
    ----------
    config : DetectorConfig
        ``flow_change_m3_s``, ``choke_change_pct``, ``choke_reference_pct``,
        ``change_lookback_s``, ``settle_s`` and ``sample_rate_hz``.
    """

    def __init__(self, config):
        dt = 1.0 / config.sample_rate_hz
        self.mean_samples = max(1, int(round(1.0 / dt)))
        self.lookback_samples = max(1, int(round(config.change_lookback_s / dt)))
        self.limits = np.array([config.flow_change_m3_s, config.choke_change_pct,
                                config.flow_change_m3_s], dtype=float)
        # The set-point rule: the choke's column is the MPD set point, Pa.
        self.mpd_limits = np.array([config.flow_change_m3_s, config.setpoint_change_pa,
                                    config.flow_change_m3_s], dtype=float)
        # The flow limits grow with the flow: the noise of a flow meter is relative.
        self.relative = np.array([config.flow_change_fraction, 0.0,
                                  config.flow_change_fraction], dtype=float)
        self.settle_s = float(config.settle_s)
        self.choke_reference_pct = float(config.choke_reference_pct)
        # The pressure tail: the choke's column is p̂_c; the flow columns never move.
        self.tail_pa = float(config.pressure_tail_pa)
        self.tail_limits = np.array([math.inf, self.tail_pa, math.inf])
        self.tail_hold_s = float(config.change_lookback_s)

    def _new_rule_state(self) -> RuleState:
        return RuleState(np.zeros((self.mean_samples, 3)), np.zeros(3), 0,
                         np.zeros((self.lookback_samples, 3)), 0,
                         reference=np.full(3, math.nan))

    def new_state(self) -> HoldState:
        """State before the first sample."""
        return HoldState(self._new_rule_state())

    #: While a hold stands, the distance rule's limits shrink to this share: the
    #: rest of a slow move after the sample that began the hold (a ramp, an MPD
    #: set-point move) extends it, so that it ends ``settle_s`` after the inputs
    #: stop moving, not after they last crossed the full limit. Motion within this
    #: share of the last trigger's level does not extend it.
    HELD_FRACTION = 0.5

    def _far(self, now: np.ndarray, state: RuleState, lim: np.ndarray, t: np.ndarray,
             until: np.ndarray) -> np.ndarray:
        """Find the samples whose 10 s means are further than the limits from the reference.

        The reference moves to each such sample's means (a recursion, run
        from one such sample to the next: a search per move, not a loop
        over samples). Where a hold stands (t before ``until``, the fast
        rule's hold per sample, or a hold this search started) the limits are
        :attr:`HELD_FRACTION` of ``lim``. Advances ``state.reference``.
        """
        n = len(now)
        far = np.zeros(n, dtype=bool)
        ref = state.reference
        i = 0
        if n and not np.isfinite(ref).all():
            ref = now[0].copy()
            i = 1
        held_until = -math.inf
        while i < n:
            # Look a little ahead first: during a ramp the next move is close.
            step = 16
            hit = -1
            while i < n:
                z = min(n, i + step)
                held = (t[i:z] < np.maximum(until[i:z], held_until))[:, None]
                limit = np.where(held, self.HELD_FRACTION * lim[i:z], lim[i:z])
                out = (np.abs(now[i:z] - ref) > limit).any(axis=1)
                if out.any():
                    hit = i + int(out.argmax())
                    break
                i, step = z, step * 4
            if hit < 0:
                break
            far[hit] = True
            held_until = t[hit] + self.settle_s
            ref = now[hit].copy()
            i = hit + 1
        state.reference = ref
        return far

    def _rule(self, t, x, state: RuleState, limits, hold_s: float = None,
              distance: bool = True) -> tuple:
        """Return (changing, holding) of one rule over inputs ``x`` (shape (n, 3)).

        The fast and (with ``distance``) the distance rule of the module
        docstring on the 1 s means of x's columns, with ``limits`` (and the
        relative flow limits); a hold lasts ``hold_s`` (``settle_s`` if None)
        after the last sample that moved. Advances ``state`` as n calls with
        one sample each would.
        """
        hold_s = self.settle_s if hold_s is None else hold_s
        n = len(x)
        k, lb = self.mean_samples, self.lookback_samples
        # 1 s running means: the same additions, in the same order, for any n (the
        # branches depend on the carried state only, never on n).
        ext = np.concatenate((state.raw, x))
        if state.n_raw >= k:
            inc = x - ext[:n]
            count = k
        else:
            steps = np.arange(n)
            inc = np.where((state.n_raw + steps >= k)[:, None], x - ext[:n], x)
            count = np.minimum(state.n_raw + steps + 1, k)[:, None]
        sums = np.cumsum(np.concatenate((state.raw_sum[None], inc)), axis=0)[1:]
        now = sums / count
        # Compared with the mean change_lookback_s before.
        mext = np.concatenate((state.means, now))
        moved = np.abs(now - mext[:n])
        if state.n_means + n <= lb:
            moved[:] = 0.0
        elif state.n_means < lb:
            moved[:lb - state.n_means] = 0.0
        far = np.zeros(n, dtype=bool)
        lim = np.maximum(limits, self.relative * np.abs(now))
        fast = (moved > lim).any(axis=1)
        if distance:
            # The distance rule compares a 10 s mean (ten 1 s means a second apart, summed
            # in a fixed order: the same floats for any n) with the reference: the noise
            # of a 1 s mean would walk a reference reset at every trigger (at 3000 L/min
            # and 0.1 % noise it is 1 L/min, a fifth of the limit). Until the means
            # reach that far back, there is no distance test.
            terms = max(1, min(10, lb // k))
            # One gather of the ten means per sample; the sum over them runs in their order
            # (axis 1 is not the contiguous one: no pairwise summation), as a loop would.
            avg = mext[(lb + np.arange(n))[:, None] - k * np.arange(terms)].sum(axis=1)
            avg /= terms
            ready = max(0, min(n, (terms - 1) * k - state.n_means))
            # The hold the fast rule and the carried state give at each sample.
            last_fast = np.maximum.accumulate(np.where(fast, np.arange(n), -1))
            until = np.maximum(state.hold_until_s,
                               np.where(last_fast >= 0,
                                        t[np.maximum(last_fast, 0)] + self.settle_s, -math.inf))
            far[ready:] = self._far(avg[ready:], state, lim[ready:], t[ready:], until[ready:])
        state.raw = ext[-k:]
        state.raw_sum = sums[-1]
        state.n_raw = min(state.n_raw + n, k)
        state.means = mext[-lb:]
        state.n_means = min(state.n_means + n, lb)
        changing = fast | far
        if changing.any():
            last = np.maximum.accumulate(np.where(changing, np.arange(n), -1))
            until = np.where(last >= 0, t[np.maximum(last, 0)] + hold_s,
                             state.hold_until_s)
            holding = t < until
            state.hold_until_s = float(until[-1])
        else:
            holding = t < state.hold_until_s
        return changing, holding

    def apply(self, t_s, q_p_m3_s, u_c_pct, state: HoldState, q_bpp_m3_s=0.0,
              setpoint_pa=None, p_c_pa=None) -> Holds:
        """Return the holds of n samples; advance ``state`` as n calls with one sample each would.

        Parameters
        ----------
        t_s, q_p_m3_s, u_c_pct : ndarray, shape (n,)
            Times (s), pump flow (m³/s) and choke opening (%, finite).
        state : HoldState
            Carried state, updated in place.
        q_bpp_m3_s : ndarray, shape (n,), or float
            Back-pressure pump flow (m³/s, finite; 0 on a rig without one).
        setpoint_pa : ndarray, shape (n,), or None
            The MPD set point, Pa (NaN where there is none; None: none at all).
        p_c_pa : ndarray, shape (n,), or None
            The choke pressure p̂_c, Pa, for the pressure tail (None: no tail rule).
        """
        t = np.asarray(t_s, dtype=float)
        n = len(t)
        x = np.empty((n, 3))
        x[:, 0] = q_p_m3_s
        u_ref = self.choke_reference_pct
        if u_ref > 0.0:
            # Relative move of the opening, in points at u_ref (module docstring).
            x[:, 1] = u_ref * np.log(np.maximum(u_c_pct, CHOKE_FLOOR_PCT) / u_ref)
        else:
            x[:, 1] = u_c_pct
        x[:, 2] = q_bpp_m3_s
        changing, holding = self._rule(t, x, state.inputs, self.limits)
        if n and (state.mpd is not None or setpoint_pa is not None):
            changing, holding = self._with_setpoint(t, x, setpoint_pa, state, changing, holding)
        if n and self.tail_pa > 0.0 and (state.tail is not None or p_c_pa is not None):
            holding = self._with_tail(t, p_c_pa, state, holding)
        prev = np.concatenate(((state.holding,), holding[:-1]))
        if n:
            state.holding = bool(holding[-1])
        return Holds(changing, holding, prev & ~holding, prev)

    def _with_tail(self, t, p_c_pa, state: HoldState, holding) -> np.ndarray:
        """Extend the holds of the other rules while p̂_c still moves (the pressure tail).

        The fast rule of this module on p̂_c alone: p̂_c's 1 s mean moved by
        more than ``pressure_tail_pa`` within ``change_lookback_s``, holding
        for ``change_lookback_s`` after (while it moves, not ``settle_s`` on:
        the slow tail is what it covers, and no distance rule, so the creep
        that follows holds nothing). Its hold only extends one the inputs (or
        the set point) started - a latch set where they hold, reset where
        neither holds, as the choke's under MPD control - so p̂_c's own
        motion (an incident's) starts none.
        Departure (not in the paper): behind a fixed choke at 20 % a
        development well (r1239, 1020 L/min after a connection) took minutes
        to pressurise, p̂_c rising 0.4 bar/s when the hold ended 90 s after
        the pump had stopped moving; θ̂ stood beyond what μ0 may follow and a
        pack-off was raised; g_D fell under h_D once the rise had slowed to
        0.24 bar/s. The default, 1 bar in 10 s (0.1 bar/s), is some 100 times
        the noise of p̂_c's 1 s mean there; on that restart it holds some
        150 s longer.
        """
        fill = self._filled(p_c_pa, len(t), state.tail, state.pressure_pa)
        if fill is None:
            return holding
        f, pc, state.tail, _ = fill
        xp = np.zeros((len(pc), 3))
        xp[:, 1] = pc
        state.pressure_pa = float(pc[-1])
        _, p_holding = self._rule(t[f:], xp, state.tail, self.tail_limits,
                                  hold_s=self.tail_hold_s, distance=False)
        o_holding = holding[f:]
        extend = _latch(o_holding, p_holding, state.tail_extend)
        state.tail_extend = bool(extend[-1])
        holding = holding.copy()
        holding[f:] = o_holding | (extend & p_holding)
        return holding

    def _filled(self, values, n: int, rule: RuleState, carried: float):
        """Return an optional input of a rule from its first finite value on, NaN filled.

        ``values``: shape (n,), or None (none at all). A rule starts (a fresh
        ``rule`` state) at the first finite value; from there a NaN counts as
        the last finite one (``carried`` before this call's first), so the
        rule's means stay continuous. Returns None while no value has been
        finite yet, else ``(f, filled values from f on, the rule state,
        which of them were finite)``.
        """
        v = (np.full(n, math.nan) if values is None
             else np.broadcast_to(np.asarray(values, dtype=float), (n,)))
        have = np.isfinite(v)
        f = 0
        if rule is None:
            if not have.any():
                return None
            f = int(have.argmax())
            rule = self._new_rule_state()
        steps = np.arange(n - f)
        last = np.maximum.accumulate(np.where(have[f:], steps, -1))
        return f, np.where(last >= 0, v[f:][np.maximum(last, 0)], carried), rule, have[f:]

    def _with_setpoint(self, t, x, setpoint_pa, state: HoldState, changing, holding) -> tuple:
        """Combine the choke rule's verdict with the set-point rule's (module docstring)."""
        fill = self._filled(setpoint_pa, len(t), state.mpd, state.setpoint_pa)
        if fill is None:
            return changing, holding
        f, sp, state.mpd, have = fill
        xm = x[f:].copy()
        xm[:, 1] = sp
        state.setpoint_pa = float(sp[-1])
        m_changing, m_holding = self._rule(t[f:], xm, state.mpd, self.mpd_limits)
        # The latch: set where the set-point rule holds, reset where neither rule holds.
        c_holding = holding[f:]
        extend = _latch(m_holding, c_holding, state.extend)
        state.extend = bool(extend[-1])
        held = m_holding | (extend & c_holding)
        moved = m_changing | (changing[f:] & held)
        holding, changing = holding.copy(), changing.copy()
        holding[f:] = np.where(have, held, c_holding)
        changing[f:] = np.where(have, moved, changing[f:])
        return changing, holding


def _latch(setting, other, carried: bool) -> np.ndarray:
    """Return a latch per sample: set where ``setting`` holds, reset where neither holds.

    Before the first set or reset of this call it is ``carried``.
    """
    steps = np.arange(len(setting))
    last_set = np.maximum.accumulate(np.where(setting, steps, -1))
    last_reset = np.maximum.accumulate(np.where(~setting & ~other, steps, -1))
    return np.where((last_set < 0) & (last_reset < 0), carried, last_set > last_reset)


def known_change_hold(t_s, q_p_m3_s, u_c_pct, config, q_bpp_m3_s=None,
                      setpoint_pa=None) -> np.ndarray:
    """Return where the detector's hold rule holds confirmation on a whole series.

    Parameters
    ----------
    t_s, q_p_m3_s, u_c_pct : ndarray, shape (n,)
        Times (s) at ``config.sample_rate_hz``, pump flow (m³/s) and choke
        opening (%); NaN counts as 0, as in the detector.
    q_bpp_m3_s : ndarray, shape (n,), or None
        Back-pressure pump flow (m³/s; None or NaN: 0).
    setpoint_pa : ndarray, shape (n,), or None
        The MPD set point (Pa; None or NaN: none).
    config : DetectorConfig
        The detector's tuning (its sample rate may be that of the series,
        e.g. 1 Hz for 1 s means).

    Returns
    -------
    ndarray of bool, shape (n,)
    """
    rule = HoldRule(config)
    q = np.nan_to_num(np.asarray(q_p_m3_s, dtype=float))
    u = np.nan_to_num(np.asarray(u_c_pct, dtype=float))
    if len(q) == 0:
        return np.zeros(0, dtype=bool)
    b = 0.0 if q_bpp_m3_s is None else np.nan_to_num(np.asarray(q_bpp_m3_s, dtype=float))
    return rule.apply(t_s, q, u, rule.new_state(), b, setpoint_pa).holding
