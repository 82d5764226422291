"""Is one model better than another? Two checks, both pure functions on arrays.

* :func:`paired_differences`: the seeds pair the runs (seed k of model A against seed k of
  model B, trained on the same data in the same order); per column the mean of the per-seed
  differences, their sample standard deviation and whether ``|mean| > 2 sd / sqrt(n)``
  (a paired t statistic above 2; with few seeds a loose criterion, see
  :func:`paired_t_p_value`).
* :func:`vehicle_bootstrap`: the test samples are resampled by vehicle (a cluster bootstrap:
  the samples of one vehicle are correlated, so they are drawn together) and the RMSE
  difference of the two models is recomputed on every resample; the percentile interval
  "excludes 0" when both ends lie on the same side of zero.

Shapes: ``n`` seeds, ``S`` test samples, ``H`` horizons (or any columns).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Floats = NDArray[np.float64]


@dataclass(frozen=True)
class PairedDifference:
    """Per-column statistics of the paired differences ``a - b`` over seeds.

    Attributes:
        differences: (n, H) the per-seed differences.
        mean: (H,) their mean. sd: (H,) their sample standard deviation (ddof 1; NaN for
            one seed).
        seeds: n, the number of pairs.
        exceeds: (H,) bool, ``|mean| > 2 sd / sqrt(n)`` (False where n < 2 or not finite).
    """

    differences: Floats
    mean: Floats
    sd: Floats
    seeds: int
    exceeds: NDArray[np.bool_]


def paired_differences(a: ArrayLike, b: ArrayLike) -> PairedDifference:
    """Paired differences of two models' per-seed figures.

    Args:
        a: (n, H) model A's figures (e.g. RMSE per horizon), one row per seed.
        b: (n, H) model B's, the rows in the same seed order.

    Raises:
        ValueError: shapes that differ or no seed.
    """
    x = np.atleast_2d(np.asarray(a, dtype=np.float64))
    y = np.atleast_2d(np.asarray(b, dtype=np.float64))
    if x.shape != y.shape or x.shape[0] == 0:
        raise ValueError(f"paired figures of shapes {x.shape} and {y.shape}: need equal (n, H)")
    diff = x - y
    n = diff.shape[0]
    mean = diff.mean(axis=0)
    sd = diff.std(axis=0, ddof=1) if n > 1 else np.full(diff.shape[1], np.nan)
    with np.errstate(invalid="ignore"):
        exceeds = (np.abs(mean) > 2.0 * sd / np.sqrt(n)) & np.isfinite(sd) & (n > 1)
    return PairedDifference(diff, mean, sd, n, np.asarray(exceeds, dtype=np.bool_))


def paired_t_p_value(t: float, seeds: int) -> float:
    """Two-sided p-value of a paired t statistic ``t`` with ``seeds - 1`` degrees of freedom
    (what the criterion ``|t| > 2`` means for ``seeds`` pairs: about 0.18 for 3 seeds).

    Raises:
        ValueError: fewer than 2 seeds.
    """
    from scipy.stats import t as student_t

    if seeds < 2:
        raise ValueError("a paired t statistic needs at least 2 seeds")
    return float(2.0 * student_t.sf(abs(t), seeds - 1))


@dataclass(frozen=True)
class BootstrapInterval:
    """The RMSE difference ``RMSE_a - RMSE_b`` per column and its bootstrap interval.

    Attributes:
        difference: (H,) on the whole test set (m).
        low: (H,) lower end of the interval. high: (H,) upper end (m).
        level: the interval's coverage (0.95).
        resamples: the number of bootstrap resamples. clusters: the number of vehicles.
        excludes_zero: (H,) bool, ``low > 0`` or ``high < 0``.
    """

    difference: Floats
    low: Floats
    high: Floats
    level: float
    resamples: int
    clusters: int
    excludes_zero: NDArray[np.bool_]


def _rmse(sq_sums: Floats, counts: Floats) -> Floats:
    """RMSE from summed squared errors and counts, same shapes; NaN where a count is 0."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, np.sqrt(sq_sums / np.maximum(counts, 1.0)), np.nan)


def rmse_columns(squared_errors: ArrayLike) -> Floats:
    """(H,) RMSE (m) per column of (S, H) squared errors (m^2), NaN entries (no ground
    truth) left out; the benchmark's pooled RMSE."""
    sq = np.atleast_2d(np.asarray(squared_errors, dtype=np.float64))
    known = np.isfinite(sq)
    return _rmse(np.where(known, sq, 0.0).sum(axis=0), known.sum(axis=0).astype(np.float64))


def vehicle_bootstrap(
    squared_a: ArrayLike,
    squared_b: ArrayLike,
    clusters: ArrayLike,
    *,
    resamples: int = 1000,
    seed: int = 0,
    level: float = 0.95,
    with_average: bool = False,
) -> BootstrapInterval:
    """Cluster bootstrap over vehicles of the RMSE difference of two models.

    Each resample draws as many vehicles as there are, with replacement; every sample of a
    drawn vehicle enters once per draw. The RMSE per column is recomputed from the pooled
    squared errors of the resample (entries without ground truth left out) and the
    interval is the percentile interval of ``RMSE_a - RMSE_b``.

    Args:
        squared_a: (S, H) model A's squared errors (m^2) per sample and horizon, NaN where
            the sample has no ground truth at that horizon.
        squared_b: (S, H) model B's on the same samples (NaN at the same entries).
        clusters: (S,) the vehicle of each sample (any labels; equal labels = one vehicle).
        resamples: the number of bootstrap resamples.
        seed: the seed of the resampling (the same seed, the same interval).
        level: the interval's coverage.
        with_average: add a last column, the difference of the mean over the H columns of
            the RMSEs (the paper's AVG).

    Returns:
        The difference on the whole test set and its interval; (H,) or (H + 1,) columns.

    Raises:
        ValueError: shapes that do not match, no sample, resamples < 1 or a level not in (0, 1).
    """
    a = np.atleast_2d(np.asarray(squared_a, dtype=np.float64))
    b = np.atleast_2d(np.asarray(squared_b, dtype=np.float64))
    labels = np.asarray(clusters)
    if a.shape != b.shape or labels.shape != (a.shape[0],) or a.shape[0] == 0:
        raise ValueError(
            f"squared errors {a.shape} and {b.shape} with clusters {labels.shape}: need "
            "(S, H), (S, H) and (S,) with S > 0"
        )
    if resamples < 1 or not 0.0 < level < 1.0:
        raise ValueError(f"resamples {resamples} must be >= 1 and level {level} in (0, 1)")
    known = np.isfinite(a) & np.isfinite(b)
    _, inverse = np.unique(labels, return_inverse=True)
    inverse = inverse.reshape(-1)
    count = int(inverse.max()) + 1
    # per-vehicle sums: (C, H)
    sums_a = np.zeros((count, a.shape[1]))
    sums_b = np.zeros((count, a.shape[1]))
    counts = np.zeros((count, a.shape[1]))
    np.add.at(sums_a, inverse, np.where(known, a, 0.0))
    np.add.at(sums_b, inverse, np.where(known, b, 0.0))
    np.add.at(counts, inverse, known.astype(np.float64))

    def difference(weights: Floats) -> Floats:
        """(R, H[+1]) RMSE differences for (R, C) vehicle weights (draw counts)."""
        n = weights @ counts
        d = _rmse(weights @ sums_a, n) - _rmse(weights @ sums_b, n)
        if with_average:
            avg = _rmse(weights @ sums_a, n).mean(axis=1) - _rmse(weights @ sums_b, n).mean(axis=1)
            d = np.concatenate([d, avg[:, None]], axis=1)
        return np.asarray(d, dtype=np.float64)

    whole = difference(np.ones((1, count)))[0]
    rng = np.random.default_rng(seed)
    weights = rng.multinomial(count, np.full(count, 1.0 / count), size=resamples).astype(np.float64)
    boot = difference(weights)
    tail = 100.0 * (1.0 - level) / 2.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a column without ground truth: NaN
        low, high = np.nanpercentile(boot, [tail, 100.0 - tail], axis=0)
    excludes = (low > 0.0) | (high < 0.0)
    return BootstrapInterval(
        difference=whole,
        low=np.asarray(low, dtype=np.float64),
        high=np.asarray(high, dtype=np.float64),
        level=float(level),
        resamples=int(resamples),
        clusters=count,
        excludes_zero=np.asarray(excludes, dtype=np.bool_),
    )
