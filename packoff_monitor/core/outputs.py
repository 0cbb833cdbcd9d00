"""What the detector says: one verdict per sample, or a whole series of them as arrays."""

from dataclasses import dataclass
import math

import numpy as np


@dataclass(frozen=True)
class DetectorOutput:
    """The detector's verdict at one sample.

    Attributes
    ----------
    t_s : float
        s.
    level : str
        ``'ok'``, ``'warn'`` (change detected, not confirmed) or ``'error'`` (confirmed).
    incident : str
        One of ``'none'`` and :data:`INCIDENTS`. A warning names no incident
        (``'none'``) until the change is plausible as one.
    segment : int or None
        1-based annulus segment of a pack-off.
    segment_top_m, segment_bottom_m : float or None
        Depths of the segment's upper and lower sensor, m.
    magnitude_pa : float or None
        F̂_po of eq. (15), low-pass filtered, Pa (pack-off only).
    g_d, h_d : float
        g of Θ_D and its threshold [-].
    g_i, h_i : float
        g of Θ_I and its threshold [-].
    onset_s : float or None
        First sample of the run above threshold behind the current state, s.
    event : str or None
        ``'raised'``, ``'reclassified'``, ``'peak'``, ``'cleared'`` or ``'rereferenced'``
        (an operating-point bias taken as the new reference) on the sample where that happens.
    message : str
        One line for the driller (:func:`packoff_monitor.text.incident_message`).
    learning : bool
        True while a baseline is being learned.
    holding : bool
        True while confirmation is held after a known operational change.
    sensors_out : int
        Annulus sensors out of use (bit i - 1 for sensor i): their segments
        are monitored merged, ``segment`` is the deepest of the merged ones.
    """

    t_s: float
    level: str
    incident: str
    segment: object
    segment_top_m: object
    segment_bottom_m: object
    magnitude_pa: object
    g_d: float
    h_d: float
    g_i: float
    h_i: float
    onset_s: object
    event: object
    message: str
    learning: bool
    holding: bool = False
    sensors_out: int = 0


def idle_output(message: str, t_s: float = math.nan, learning: bool = False) -> DetectorOutput:
    """Return an OK output for times without a verdict (no estimate yet, learning)."""
    return DetectorOutput(t_s=t_s, level='ok', incident='none', segment=None,
                          segment_top_m=None, segment_bottom_m=None, magnitude_pa=None,
                          g_d=0.0, h_d=math.nan, g_i=0.0, h_i=math.nan, onset_s=None,
                          event=None, message=message, learning=learning)


@dataclass(frozen=True)
class DetectorRun:
    """Detector outputs of a whole series, as arrays.

    Attributes
    ----------
    t_s, g_d, g_i : ndarray, shape (n,)
        Time (s) and decision functions [-].
    h_d, h_i : float
        Thresholds [-] (NaN without a baseline).
    level, incident : ndarray of str, shape (n,)
    segment : ndarray of int, shape (n,)
        1-based segment, 0 where none.
    magnitude_pa : ndarray, shape (n,)
        F̂_po, NaN where not reported, Pa.
    holding : ndarray of bool, shape (n,)
    events : list of DetectorOutput
        The outputs whose ``event`` is not None, in time order.
    outputs : list of DetectorOutput
        With ``heartbeat_samples`` given to :meth:`Detector.run`: the outputs a
        detector node publishes on ``packoff/alarm`` - at every change of
        level, incident or segment and every ``heartbeat_samples`` samples -
        the very objects :meth:`Detector.update` returns at those samples.
        Empty otherwise.
    """

    t_s: np.ndarray
    g_d: np.ndarray
    g_i: np.ndarray
    h_d: float
    h_i: float
    level: np.ndarray
    incident: np.ndarray
    segment: np.ndarray
    magnitude_pa: np.ndarray
    holding: np.ndarray
    events: list
    outputs: list = ()
