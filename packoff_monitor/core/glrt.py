"""Moving-window GLRT (eq. 7-8), Weibull thresholds (eq. 14), direction tests (eq. 11).

With x(i) ~ N(μ, S) IID, μ̂_1 the mean of the last M samples (eq. 8), the
decision function (eq. 7) collapses to

    g(k) = Σ_i (μ̂_1 - μ_0)ᵀ S⁻¹ (x(i) - (μ̂_1 + μ_0)/2) = (M/2) (μ̂_1 - μ_0)ᵀ S⁻¹ (μ̂_1 - μ_0).

Under H0, M (μ̂_1 - μ_0)ᵀ S⁻¹ (μ̂_1 - μ_0) ~ χ²_r, so **g ~ χ²_r / 2**: the
χ² threshold beside the Weibull one is ``chi2.isf(P_FA, r) / 2`` (the paper's
Table 2 lists ``chi2.isf(1e-6, 4) = 33.4`` without the 1/2).
"""

from dataclasses import dataclass
import math

import numpy as np
from scipy import optimize, stats


def glrt_batch(x, mu0, s_inv, window: int) -> np.ndarray:
    """g(k) of eq. (7-8) for a whole series, with cumulative sums.

    Parameters
    ----------
    x : ndarray, shape (n, r)
        The monitored signal.
    mu0 : ndarray, shape (r,) or (n, r)
        H0 mean (may vary per sample).
    s_inv : ndarray, shape (r, r)
        S⁻¹.
    window : int
        M, samples.

    Returns
    -------
    ndarray, shape (n,)
        g(k); 0 for k < M - 1 (window not yet full).
    """
    x = np.asarray(x, dtype=float)
    n, _ = x.shape
    mu0 = np.broadcast_to(np.asarray(mu0, dtype=float), x.shape)
    g = np.zeros(n)
    if n < window:
        return g
    ref = mu0[0]
    c = np.cumsum(x - ref, axis=0)
    c = np.vstack([np.zeros((1, x.shape[1])), c])
    mean = (c[window:] - c[:-window]) / window + ref
    d = mean - mu0[window - 1:]
    g[window - 1:] = 0.5 * window * np.einsum('ij,jk,ik->i', d, s_inv, d)
    return g


class MovingGlrt:
    """Streaming g(k) of eq. (7-8), O(1) per sample (a running sum over a ring buffer).

    Parameters
    ----------
    s_inv : ndarray, shape (r, r)
        S⁻¹.
    window : int
        M, samples.
    ref : ndarray, shape (r,)
        Offset subtracted before summing (the baseline μ0), for accuracy.

    Notes
    -----
    The sum is recomputed from the buffer every ``window`` samples, so that
    rounding does not accumulate over a long watch; the result equals
    :func:`glrt_batch` to ~1e-12 relative.
    """

    def __init__(self, s_inv, window: int, ref):
        self.s_inv = np.asarray(s_inv, dtype=float)
        self.window = int(window)
        self.ref = np.asarray(ref, dtype=float).copy()
        self.reset()

    def reset(self) -> None:
        """Empty the window."""
        r = len(self.ref)
        self._buf = np.zeros((self.window, r))
        self._sum = np.zeros(r)
        self._n = 0
        self._i = 0

    @property
    def full(self) -> bool:
        """Tell whether M samples are in the window."""
        return self._n >= self.window

    def push(self, x) -> None:
        """Add one sample (shape (r,))."""
        v = np.asarray(x, dtype=float) - self.ref
        self._sum += v - self._buf[self._i]
        self._buf[self._i] = v
        self._i += 1
        if self._i == self.window:
            self._i = 0
            self._sum = self._buf.sum(axis=0)
        self._n = min(self._n + 1, self.window)

    def push_many(self, x):
        """Add samples (shape (n, r)) as n calls of :meth:`push`; return what each left.

        Returns
        -------
        sums : ndarray, shape (n, r)
            The running sum (of x - ref) after each sample, as :meth:`push`
            leaves it: the same additions in the same order, and the same
            re-summation of the ring every ``window`` samples, so the result
            is bit for bit that of the loop.
        counts : ndarray of int, shape (n,)
            Samples in the window after each sample.
        """
        if len(x) == 1:
            # The definition itself (one push), without the set-up of the blocks below.
            self.push(x[0])
            return self._sum[None].copy(), np.array([self._n])
        v = np.asarray(x, dtype=float) - self.ref
        n, r = v.shape
        w = self.window
        counts = np.minimum(self._n + np.arange(1, n + 1), w)
        if n == 0:
            return np.zeros((0, r)), counts
        i0 = self._i
        buf = self._buf
        old = np.concatenate([buf[i0:], buf[:i0], v[:max(0, n - w)]])[:n]
        # Positions in periods of `window` slots; the sum is re-computed from
        # the ring after the last slot of each period.
        total = i0 + n
        periods = -(-total // w)
        ext = np.empty((periods * w, r))
        ext[:i0] = buf[:i0]
        ext[i0:total] = v
        inc = np.zeros((periods * w, r))
        inc[i0:total] = v - old
        complete = total // w
        resum = [ext[p * w:(p + 1) * w].sum(axis=0) for p in range(complete)]
        start = np.empty((periods, 1, r))
        start[0, 0] = self._sum
        for p in range(1, periods):
            start[p, 0] = resum[p - 1]
        acc = np.cumsum(np.concatenate([start, inc.reshape(periods, w, r)], axis=1),
                        axis=1)[:, 1:, :]
        if complete:
            acc[:complete, w - 1, :] = np.array(resum)
        sums = acc.reshape(periods * w, r)[i0:total]
        js = np.arange(max(0, n - w), n)
        buf[(i0 + js) % w] = v[js]
        self._i = total % w
        self._n = int(counts[-1])
        self._sum = sums[-1].copy()
        return sums, counts

    def mean(self) -> np.ndarray:
        """μ̂_1 (eq. 8) of the current window, shape (r,)."""
        if self._n == 0:
            return self.ref.copy()
        return self._sum / self._n + self.ref

    def g(self, mu0) -> float:
        """Evaluate the decision function at ``mu0`` (shape (r,)); 0 until the window is full."""
        if not self.full:
            return 0.0
        d = self._sum / self.window + self.ref - mu0
        return float(0.5 * self.window * d @ self.s_inv @ d)


@dataclass(frozen=True)
class WeibullFit:
    """Weibull fit of g under H0.

    Attributes
    ----------
    shape : float
        α_0 [-].
    scale : float
        β_0, same unit as g [-].
    """

    shape: float
    scale: float

    def threshold(self, p_fa: float) -> float:
        """Return the threshold h = β_0 (-ln P_FA)^(1/α_0) (eq. 14)."""
        return float(self.scale * (-math.log(p_fa)) ** (1.0 / self.shape))


def fit_weibull(g) -> WeibullFit:
    """Maximum-likelihood Weibull fit with location 0 (eq. 14's α_0, β_0).

    Parameters
    ----------
    g : ndarray, shape (n,)
        Decision function under H0; non-positive and non-finite values are dropped.
    """
    g = np.asarray(g, dtype=float)
    g = g[np.isfinite(g) & (g > 0)]
    if len(g) < 10:
        raise ValueError('too few samples of g to fit a Weibull distribution')
    shape, _, scale = stats.weibull_min.fit(g, floc=0.0)
    return WeibullFit(float(shape), float(scale))


@dataclass(frozen=True)
class NullLaw:
    """The law of g under H0 for autocorrelated Gaussian estimates (departure from eq. 14).

    With d = μ̂_1 - μ_0 ~ N(0, C) (C: the covariance of an M-sample moving
    mean, which autocorrelation makes far larger than S/M), g = (M/2) dᵀ S⁻¹ d
    is half a sum of independent χ²_1 weighted by the eigenvalues λ_k of
    M S⁻¹ C: ``g ~ ½ Σ λ_k χ²_1``. With IID estimates every λ_k is 1 and g
    is χ²_r / 2. The tail is evaluated with the Lugannani-Rice saddlepoint
    approximation: its quantiles are within 1 % of the exact χ² law's for
    unit weights and within 2 % of 10⁶ Monte Carlo draws at 10⁻³ and 10⁻⁴
    for unequal ones (tests). Below the mean, where no threshold lies, a
    χ² law of the same mean stands in.

    Attributes
    ----------
    weights : tuple of float
        λ_k [-], largest first.
    """

    weights: tuple

    @classmethod
    def of(cls, s, c_window, window: int) -> 'NullLaw':
        """Return the law of g with covariance ``s`` and window-mean covariance ``c_window``."""
        s = np.atleast_2d(np.asarray(s, dtype=float))
        c = np.atleast_2d(np.asarray(c_window, dtype=float))
        # λ = eig(M S⁻¹ C) through the symmetric R S⁻¹ R, R = C^½ (C may be singular).
        ev, vec = np.linalg.eigh(0.5 * (c + c.T))
        root = (vec * np.sqrt(np.clip(ev, 0.0, None))) @ vec.T
        lam = np.linalg.eigvalsh(window * root @ np.linalg.solve(s, root))
        return cls(tuple(float(x) for x in sorted(np.clip(lam, 0.0, None), reverse=True)))

    def _positive(self) -> np.ndarray:
        lam = np.asarray(self.weights, dtype=float)
        lam = lam[lam > 1e-12 * max(lam.max(initial=0.0), 1e-300)]
        if len(lam) == 0:
            raise ValueError('the null law of g has no positive weight')
        return lam

    def sf(self, g: float) -> float:
        """P(g > ``g``) under H0 (saddlepoint)."""
        lam = self._positive()
        x = 2.0 * float(g)
        if x <= lam.sum():
            return float(stats.chi2.sf(x / lam.mean(), len(lam)))

        def k1(s):
            return float(np.sum(lam / (1.0 - 2.0 * lam * s)))

        # K'(ŝ) = x on (0, 1/(2 λ_max)): K' rises from Σλ to infinity.
        s_hat = optimize.brentq(lambda s: k1(s) - x, 0.0, 0.5 / lam.max() * (1.0 - 1e-15))
        k0 = -0.5 * float(np.sum(np.log1p(-2.0 * lam * s_hat)))
        k2 = float(np.sum(2.0 * lam ** 2 / (1.0 - 2.0 * lam * s_hat) ** 2))
        w = math.sqrt(2.0 * (s_hat * x - k0))
        u = s_hat * math.sqrt(k2)
        return float(stats.norm.sf(w) + stats.norm.pdf(w) * (1.0 / u - 1.0 / w))

    def threshold(self, p_fa: float) -> float:
        """Return h with P(g > h) = P_FA under H0."""
        lam = self._positive()
        lo = 0.5 * lam.sum() * 1.0001
        hi = 0.5 * (lam.max() * stats.chi2.isf(p_fa, len(lam)) + lam.sum())
        if self.sf(lo) <= p_fa:
            return float(lo)
        while self.sf(hi) > p_fa:       # a bound for the exact law; the approximation may
            hi *= 2.0                   # put its quantile a little beyond it
        return float(optimize.brentq(lambda h: math.log(self.sf(h)) - math.log(p_fa), lo, hi))


def g_many(sums, window: int, ref, mu0, s_inv, scale=None) -> np.ndarray:
    """:meth:`MovingGlrt.g` for many samples: sums (n, r) from :meth:`MovingGlrt.push_many`.

    ``mu0`` shape (r,) or (n, r). ``scale`` (n, r), if given: the standard
    deviations of S are this many times larger at each sample (the shift is
    divided by it). Returns g, shape (n,) (the caller zeroes the samples whose
    window is not full).
    """
    d = np.asarray(sums) / window + ref - mu0
    if scale is not None:
        d = d / scale
    if len(d) == 1:
        # One row: MovingGlrt.g's 1-D products (what the stacked ones equal row by row).
        d0 = d[0]
        return np.array([0.5 * window * d0 @ s_inv @ d0])
    # Stacked (1, r) @ (r, r) and (1, r) @ (r, 1) products take, row by row, the
    # same path as the 1-D products of MovingGlrt.g: bit for bit its result.
    wd = np.matmul((0.5 * window * d)[:, None, :], np.asarray(s_inv, dtype=float))
    return np.matmul(wd, d[:, :, None])[:, 0, 0]


def direction_scores_many(delta, directions, s_inv) -> np.ndarray:
    """:func:`direction_scores` for many shifts: delta (n, r) → scores (n, m)."""
    d = np.asarray(directions, dtype=float)
    w = s_inv @ d
    c = np.matmul(np.asarray(delta, dtype=float)[:, None, :], w)[:, 0, :]
    norm = np.einsum('ij,ij->j', d, w)
    return np.sign(c) * c * c / norm


def chi2_threshold(p_fa: float, r: int) -> float:
    """χ² threshold on g = χ²_r / 2: ``chi2.isf(P_FA, r) / 2``."""
    return float(stats.chi2.isf(p_fa, r) / 2.0)


def direction_scores(delta, directions, s_inv) -> np.ndarray:
    """Whitened direction test: how well a mean shift fits each incident direction.

    Parameters
    ----------
    delta : ndarray, shape (r,)
        μ̂_1 - μ_0.
    directions : ndarray, shape (r, m)
        Columns Υ_i (eq. 9 or 12), in the units of ``delta``.
    s_inv : ndarray, shape (r, r)
        S⁻¹.

    Returns
    -------
    ndarray, shape (m,)
        ν_i = sign(c_i) c_i² / (D_iᵀ S⁻¹ D_i), c_i = D_iᵀ S⁻¹ delta: the
        log-likelihood gain (×2/M) of a shift of unknown size along D_i,
        negative when the shift points against D_i.

    Notes
    -----
    Eq. (11) projects the raw shift on unit directions. The estimates have
    different units and noise levels (θ [-] and Δq̂ in m³/s), so this
    uses the GLR of a shift along D_i in the noise metric S instead; with
    S = I it ranks like the paper's (11) squared.
    """
    d = np.asarray(directions, dtype=float)
    w = s_inv @ d
    c = np.asarray(delta, dtype=float) @ w
    norm = np.einsum('ij,ij->j', d, w)
    return np.sign(c) * c * c / norm
