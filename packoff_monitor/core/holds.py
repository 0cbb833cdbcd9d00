"""Known operational changes: the rule that holds confirmation after a pump or choke move.

θ̂ moves with the flow even without an incident: eq. (2) is only a fit of a
Reynolds-dependent friction, and the q_b = q_p assumption and the observer
lag make every pump or choke move a transient. When the 1 s mean of q_p or
u_c moved by more than ``flow_change_m3_s`` / ``choke_change_pct`` within
``change_lookback_s``, confirmation is held until ``settle_s`` after the
inputs stop moving (departure from the paper, which has no such rule).

:class:`HoldRule` is the one implementation: :meth:`HoldRule.apply` takes n
samples and the carried :class:`HoldState` (like ``scipy.signal.lfilter``
with ``zi``), so that the detector's streaming path is its n = 1 case, the
batch path its n > 1 case, and :func:`known_change_hold` (the evaluation's
baselines) a fresh run of it.
"""

from dataclasses import dataclass
import math

import numpy as np


@dataclass(slots=True)
class HoldState:
    """What :meth:`HoldRule.apply` carries from one call to the next.

    Attributes
    ----------
    raw : ndarray, shape (k, 2)
        The last k = 1 s of (q_p m³/s, u_c %), oldest first.
    raw_sum : ndarray, shape (2,)
        Their running sum.
    n_raw : int
        Samples in ``raw`` so far (≤ k).
    means : ndarray, shape (L, 2)
        The last L = ``change_lookback_s`` of 1 s means, oldest first.
    n_means : int
        Means in ``means`` so far (≤ L).
    hold_until_s : float
        Confirmation is held before this time, s.
    holding : bool
        Whether the last sample was held.
    """

    raw: np.ndarray
    raw_sum: np.ndarray
    n_raw: int
    means: np.ndarray
    n_means: int
    hold_until_s: float = -math.inf
    holding: bool = False


@dataclass(frozen=True, slots=True)
class Holds:
    """The hold rule's verdict per sample.

    Attributes
    ----------
    changing : ndarray of bool, shape (n,)
        The inputs moved more than the rule's limits (a hold (re)starts).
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
        ``flow_change_m3_s``, ``choke_change_pct``, ``change_lookback_s``,
        ``settle_s`` and ``sample_rate_hz``.
    """

    def __init__(self, config):
        dt = 1.0 / config.sample_rate_hz
        self.mean_samples = max(1, int(round(1.0 / dt)))
        self.lookback_samples = max(1, int(round(config.change_lookback_s / dt)))
        self.limits = np.array([config.flow_change_m3_s, config.choke_change_pct], dtype=float)
        self.settle_s = float(config.settle_s)

    def new_state(self) -> HoldState:
        """State before the first sample."""
        return HoldState(np.zeros((self.mean_samples, 2)), np.zeros(2), 0,
                         np.zeros((self.lookback_samples, 2)), 0)

    def apply(self, t_s, q_p_m3_s, u_c_pct, state: HoldState) -> Holds:
        """Return the holds of n samples; advance ``state`` as n calls with one sample each would.

        Parameters
        ----------
        t_s, q_p_m3_s, u_c_pct : ndarray, shape (n,)
            Times (s), pump flow (m³/s) and choke opening (%, finite).
        state : HoldState
            Carried state, updated in place.
        """
        n = len(q_p_m3_s)
        x = np.empty((n, 2))
        x[:, 0] = q_p_m3_s
        x[:, 1] = u_c_pct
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
        state.raw = ext[-k:]
        state.raw_sum = sums[-1]
        state.n_raw = min(state.n_raw + n, k)
        state.means = mext[-lb:]
        state.n_means = min(state.n_means + n, lb)
        changing = (moved > self.limits).any(axis=1)
        t = np.asarray(t_s, dtype=float)
        if changing.any():
            last = np.maximum.accumulate(np.where(changing, np.arange(n), -1))
            until = np.where(last >= 0, t[np.maximum(last, 0)] + self.settle_s,
                             state.hold_until_s)
            holding = t < until
            state.hold_until_s = float(until[-1])
        else:
            holding = t < state.hold_until_s
        prev = np.concatenate(((state.holding,), holding[:-1]))
        state.holding = bool(holding[-1])
        return Holds(changing, holding, prev & ~holding, prev)


def known_change_hold(t_s, q_p_m3_s, u_c_pct, config) -> np.ndarray:
    """Return where the detector's hold rule holds confirmation on a whole series.

    Parameters
    ----------
    t_s, q_p_m3_s, u_c_pct : ndarray, shape (n,)
        Times (s) at ``config.sample_rate_hz``, pump flow (m³/s) and choke
        opening (%); NaN counts as 0, as in the detector.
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
    return rule.apply(t_s, q, u, rule.new_state()).holding
