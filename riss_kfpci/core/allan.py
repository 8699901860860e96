"""
Allan deviation of gyro rate segments, the noise terms it shows, and the bias drift between stops.

The overlapping Allan variance of rate samples y_k (interval dt) at tau = m dt, with theta the
integrated angle (theta_0 = 0, theta_k = dt (y_1 + ... + y_k)), is

    AVAR(tau) = sum_k (theta_(k+2m) - 2 theta_(k+m) + theta_k)^2 / (2 tau^2 n_terms)

Several stationary segments are pooled: their terms are summed and counted together, so a
stop too short for a cluster size adds nothing to it. The noise terms of a vertical gyro add
up in AVAR as

    AVAR(tau) = N^2 / tau + (0.664 B)^2 + K^2 tau / 3

(angle random walk N in rad/s/sqrt(Hz), the -1/2 slope, ADEV(1 s) = N; bias instability B, the
flat floor; rate random walk K, the +1/2 slope); ``fit_noise`` fits the three by non-negative
weighted least squares. Stops last seconds to a minute, so a bias that wanders over minutes
shows at most the start of its +1/2 slope within them; ``bias_drift`` fits a first-order
Gauss-Markov bias (std sigma, correlation time T) to the stops' mean rates instead:
E[(m_i - m_j)^2] = 2 sigma^2 (1 - exp(-|t_i - t_j| / T)) + var_i + var_j.
"""

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np
from scipy.optimize import nnls

FLICKER_FLOOR = math.sqrt(2.0 * math.log(2.0) / math.pi)  # 0.664: ADEV floor per unit B
POINTS_PER_DECADE = 10
MIN_CLUSTERS = 4  # a point from fewer independent clusters is too uncertain to show
# Correlation times tried by bias_drift (s): from a short stop's length to hours.
BIAS_CORR_TIMES_S = np.geomspace(10.0, 1.0e5, 81)


class AllanError(ValueError):
    """The data cannot give the statistic (too few or too short segments)."""


@dataclass(frozen=True)
class AllanCurve:
    """ADEV against tau, with the independent clusters behind each point."""

    tau_s: np.ndarray
    adev: np.ndarray
    clusters: np.ndarray

    @property
    def relative_error(self) -> np.ndarray:
        """1-sigma relative error of each ADEV point (about 1 / sqrt(2 (clusters - 1)))."""
        return 1.0 / np.sqrt(2.0 * np.maximum(self.clusters - 1.0, 1.0))


def cluster_sizes(longest: int, per_decade: int = POINTS_PER_DECADE) -> np.ndarray:
    """Cluster sizes m from 1 to longest // 2, spaced evenly on a log scale (no repeats)."""
    top = longest // 2
    if top < 1:
        raise AllanError(f'a segment of {longest} samples has no cluster of two')
    count = max(2, int(math.ceil(math.log10(top) * per_decade)) + 1)
    return np.unique(np.round(np.geomspace(1.0, top, count)).astype(int))


def allan_deviation(segments: Sequence[np.ndarray], dt_s: float,
                    sizes: np.ndarray | None = None, min_clusters: int = MIN_CLUSTERS
                    ) -> AllanCurve:
    """
    Overlapping Allan deviation of rate segments sampled every ``dt_s``, pooled over segments.

    :param sizes: cluster sizes m (default: ``cluster_sizes`` of the longest segment).
    :param min_clusters: sizes with fewer independent clusters (over all segments) are left out.
    :raises AllanError: no segment holds two clusters of the smallest size.
    """
    angles = [np.concatenate(([0.0], np.cumsum(np.asarray(s, dtype=float)) * dt_s))
              for s in segments if len(s) >= 2]
    if not angles:
        raise AllanError('no segment of two samples or more')
    if sizes is None:
        sizes = cluster_sizes(max(len(a) - 1 for a in angles))
    taus, adevs, clusters = [], [], []
    for m in sizes:
        total, terms, independent = 0.0, 0, 0
        for theta in angles:
            n = len(theta) - 1
            if n < 2 * m:
                continue
            second = theta[2 * m:] - 2.0 * theta[m:n + 1 - m] + theta[:n + 1 - 2 * m]
            total += float(second @ second)
            terms += second.size
            independent += n // m
        if terms and independent >= min_clusters:
            tau = m * dt_s
            taus.append(tau)
            adevs.append(math.sqrt(total / (2.0 * tau * tau * terms)))
            clusters.append(independent)
    if not taus:
        raise AllanError('no segment holds two clusters of the smallest size')
    return AllanCurve(np.array(taus), np.array(adevs), np.array(clusters, dtype=float))


@dataclass(frozen=True)
class NoiseFit:
    """The noise terms fitted to an Allan curve (rad/s based, see the module docstring)."""

    white_radps: float    # N: angle random walk, rad/s/sqrt(Hz) = rad/sqrt(s)
    flicker_radps: float  # B: bias instability, rad/s
    random_walk: float    # K: rate random walk, rad/s^2/sqrt(Hz)
    tau_min_s: float      # where the measured curve is lowest
    adev_min_radps: float

    def adev(self, tau_s: np.ndarray) -> np.ndarray:
        """The fitted curve at ``tau_s``."""
        tau = np.asarray(tau_s, dtype=float)
        return np.sqrt(self.white_radps ** 2 / tau + (FLICKER_FLOOR * self.flicker_radps) ** 2
                       + self.random_walk ** 2 * tau / 3.0)

    @property
    def instability_bound_radps(self) -> float:
        """
        The classic read of B, the curve's minimum / 0.664.

        B itself where the floor shows, an upper bound while white noise still dominates at
        the longest tau.
        """
        return self.adev_min_radps / FLICKER_FLOOR


def fit_noise(curve: AllanCurve) -> NoiseFit:
    """N, B and K by non-negative least squares on AVAR, each point weighted by its error."""
    tau = curve.tau_s
    avar = curve.adev ** 2
    sigma = 2.0 * curve.relative_error * avar  # AVAR's relative error is twice ADEV's
    design = np.column_stack([1.0 / tau, np.ones_like(tau), tau / 3.0]) / sigma[:, None]
    (white2, floor2, walk2), _ = nnls(design, avar / sigma)
    lowest = int(np.argmin(curve.adev))
    return NoiseFit(white_radps=math.sqrt(white2),
                    flicker_radps=math.sqrt(floor2) / FLICKER_FLOOR,
                    random_walk=math.sqrt(walk2),
                    tau_min_s=float(tau[lowest]), adev_min_radps=float(curve.adev[lowest]))


@dataclass(frozen=True)
class BiasDrift:
    """A Gauss-Markov bias fitted to the mean rates of stops."""

    std_radps: float
    corr_time_s: float
    stops: int
    span_s: float
    corr_time_resolved: bool  # False: the best T is at an end of the grid (T unknown)
    corr_time_at_top: bool    # the best T is the grid's longest: a drift linear in time

    @property
    def rate(self) -> float:
        """The drift rate q = 2 sigma^2 / T ((rad/s)^2/s), known without T when linear."""
        return 2.0 * self.std_radps ** 2 / self.corr_time_s


def bias_drift(times_s: np.ndarray, means_radps: np.ndarray, mean_variances: np.ndarray,
               corr_times_s: np.ndarray = BIAS_CORR_TIMES_S) -> BiasDrift:
    """
    The std and correlation time of a Gauss-Markov bias from stop mean rates at ``times_s``.

    Every pair of stops gives D_ij = (m_i - m_j)^2 - var_i - var_j (``mean_variances``: the
    white noise of each mean); for each T of the grid sigma^2 is the least-squares fit of
    D_ij = 2 sigma^2 g_ij, g_ij = 1 - exp(-dt_ij / T), and the T of the smallest residual wins.

    :raises AllanError: fewer than three stops.
    """
    t = np.asarray(times_s, dtype=float)
    m = np.asarray(means_radps, dtype=float)
    v = np.asarray(mean_variances, dtype=float)
    if t.size < 3:
        raise AllanError(f'{t.size} stop(s): at least three are needed for the bias drift')
    i, j = np.triu_indices(t.size, k=1)
    separation = np.abs(t[i] - t[j])
    excess = (m[i] - m[j]) ** 2 - v[i] - v[j]
    best = (math.inf, 0.0, float(corr_times_s[0]), 0)
    for index, corr_time in enumerate(corr_times_s):
        g = 1.0 - np.exp(-separation / corr_time)
        variance = max(float(g @ excess) / (2.0 * float(g @ g)), 0.0)
        residual = float(np.sum((excess - 2.0 * variance * g) ** 2))
        if residual < best[0]:
            best = (residual, variance, float(corr_time), index)
    _, variance, corr_time, index = best
    return BiasDrift(std_radps=math.sqrt(variance), corr_time_s=corr_time, stops=int(t.size),
                     span_s=float(t.max() - t.min()),
                     corr_time_resolved=0 < index < len(corr_times_s) - 1,
                     corr_time_at_top=index == len(corr_times_s) - 1)
