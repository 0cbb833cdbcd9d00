"""The pack-off magnitude (eq. 15), whether it is still growing, and the peak to report.

The paper gives F̂_po = (θ̂_a - μ_a,0) f_a(q_p) and the operator reads it in
the raised event. That value comes early: a pack-off is confirmed some 10 s
after its onset, while θ̂_a is still converging and while a slow one is still
building up, so the raised magnitude can be far below the drop the pack-off
reaches (on the development wells' pack-offs: 30-70 % below for abrupt ones,
several times for build-ups of minutes). The paper says nothing of this;
here (departure from the paper):

- :class:`Magnitude` low-passes F̂_po twice, with the detector's
  ``magnitude_time_constant_s`` τ and with 3 τ. On a ramp of slope s both lag
  by s × their time constant, so (fast - slow) / 2 τ estimates the rate of
  growth; on a plateau it goes to 0. The same recursion over n samples with
  carried state: the detector's streaming path is n = 1.
- :class:`PeakWatch` follows a standing pack-off alarm: at its raise it says
  whether the magnitude is *growing* (at that rate it would gain more than
  :data:`GROWING_FRACTION` of itself within :data:`GROWTH_HORIZON_S`); the
  alarm's messages say so while it is. When a growth stops (the rate falls
  below :data:`STOPPED_FRACTION`), a ``peak`` event reports the largest
  magnitude since the raise. A new growth of a standing alarm (more than
  :data:`GROWING_FRACTION` above the last reported value) is watched again.
"""

from dataclasses import dataclass
import math

#: A magnitude that would gain this fraction of itself within the horizon is growing.
GROWING_FRACTION = 0.10
#: ... and has stopped growing once it would gain less than this fraction.
STOPPED_FRACTION = 0.03
#: The horizon of the growth test, s.
GROWTH_HORIZON_S = 60.0
#: The slow low-pass's time constant, in multiples of the fast one's.
SLOW_FACTOR = 3.0


@dataclass(slots=True)
class MagnitudeState:
    """The two low-passes' values, Pa."""

    fast: float = 0.0
    slow: float = 0.0


class Magnitude:
    """F̂_po of eq. (15), low-pass filtered, and its rate of growth.

    Parameters
    ----------
    time_constant_s : float
        τ of the reported magnitude, s (``magnitude_time_constant_s``).
    sample_rate_hz : float
    """

    def __init__(self, time_constant_s: float, sample_rate_hz: float):
        dt = 1.0 / sample_rate_hz
        self.a_fast = 1.0 - math.exp(-dt / time_constant_s)
        self.a_slow = 1.0 - math.exp(-dt / (SLOW_FACTOR * time_constant_s))
        self.rate_scale = 1.0 / ((SLOW_FACTOR - 1.0) * time_constant_s)

    @staticmethod
    def new_state() -> MagnitudeState:
        """State before the first sample."""
        return MagnitudeState()

    def smooth(self, raw_pa, state: MagnitudeState) -> tuple:
        """Return (magnitude, rate) lists of n raw F̂_po values; advances ``state``.

        ``raw_pa``: a list of (θ̂_a - μ_a) f_a(q_p), Pa. ``rate`` in Pa/s.
        """
        f, s = state.fast, state.slow
        a_f, a_s, k = self.a_fast, self.a_slow, self.rate_scale
        mags, rates = [], []
        for u in raw_pa:
            f += a_f * (u - f)
            s += a_s * (u - s)
            mags.append(f)
            rates.append((f - s) * k)
        state.fast, state.slow = f, s
        return mags, rates


def grows(magnitude_pa: float, rate_pa_s: float, fraction: float) -> bool:
    """Tell whether ``magnitude_pa`` gains more than ``fraction`` of itself in the horizon."""
    return magnitude_pa > 0.0 and rate_pa_s * GROWTH_HORIZON_S > fraction * magnitude_pa


class PeakWatch:
    """Whether a standing pack-off alarm's magnitude grows, and when to report its peak."""

    __slots__ = ('call', 'growing', 'peak_pa', 'reported_pa')

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        """No pack-off alarm stands."""
        self.call = None
        self.growing = False
        self.peak_pa = math.nan
        self.reported_pa = math.nan

    def start(self, call, magnitude_pa: float, rate_pa_s: float) -> None:
        """Watch a pack-off alarm raised (or its call changed) with this magnitude."""
        self.call = call
        self.peak_pa = self.reported_pa = magnitude_pa
        self.growing = grows(magnitude_pa, rate_pa_s, GROWING_FRACTION)

    def step(self, magnitude_pa: float, rate_pa_s: float) -> bool:
        """Follow one more sample of the same alarm; return True where a peak is to be reported."""
        self.peak_pa = max(self.peak_pa, magnitude_pa)
        if self.growing:
            if not grows(self.peak_pa, rate_pa_s, STOPPED_FRACTION):
                self.growing = False
                self.reported_pa = self.peak_pa
                return True
        elif (magnitude_pa > (1.0 + GROWING_FRACTION) * self.reported_pa
              and grows(magnitude_pa, rate_pa_s, GROWING_FRACTION)):
            self.growing = True
        return False
