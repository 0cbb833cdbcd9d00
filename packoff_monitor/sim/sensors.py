"""Measurement noise: Gaussian, seeded, std relative to each channel's fault-free mean."""

import numpy as np


def reference_mask(t_s, reference_s, first_incident_s):
    """Boolean mask of the samples whose noise-free mean sets the noise std.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Sample times, s.
    reference_s : tuple of float or None
        (start, end), s; None = from 0 to ``first_incident_s``.
    first_incident_s : float or None
        Start of the first incident, s (None: no incident).

    Notes
    -----
    With no usable interval (an incident at t = 0), the first sample -- the
    steady fault-free state the run starts from -- is used.
    """
    t = np.asarray(t_s)
    if reference_s is not None:
        mask = (t >= reference_s[0]) & (t < reference_s[1])
    elif first_incident_s is not None:
        mask = t < first_incident_s
    else:
        mask = np.ones(len(t), dtype=bool)
    if not mask.any():
        mask = np.zeros(len(t), dtype=bool)
        mask[0] = True
    return mask


def add_noise(clean, mask, relative_std, rng, noisy_columns):
    """Return ``clean`` plus white Gaussian noise (a new array).

    Parameters
    ----------
    clean : ndarray, shape (n, m)
        Noise-free samples, SI units.
    mask : ndarray of bool, shape (n,)
        Samples of the fault-free reference interval.
    relative_std : float
        sigma = relative_std * |mean over the reference| of each column [-].
    rng : numpy.random.Generator
        Source of the noise (seeded by the caller).
    noisy_columns : ndarray of bool, shape (m,)
        Columns that get noise (others are copied).

    Returns
    -------
    noisy : ndarray, shape (n, m)
        ``clean`` plus noise.
    sigma : ndarray, shape (m,)
        The noise std used for each column, SI units.
    """
    clean = np.asarray(clean, dtype=float)
    sigma = relative_std * np.abs(clean[mask].mean(axis=0))
    sigma = np.where(noisy_columns, sigma, 0.0)
    return clean + rng.standard_normal(clean.shape) * sigma, sigma
