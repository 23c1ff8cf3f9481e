"""Success statistics over training seeds and evaluation scenes.

Every row of an experiment is evaluated on the same scenes for every training seed, so one row's outcomes
form a (seeds, scenes) matrix of 0/1 with seeds and scenes crossed, not nested. Its 95% interval comes from
a two-way bootstrap: each resample draws seeds with replacement and, independently, scenes with replacement,
and takes the mean of the resampled sub-matrix; the interval is the 2.5 and 97.5 percentiles. It therefore
widens with both the seed-to-seed spread and the scene-to-scene spread. With 3 seeds a bootstrap over seeds
sees at most 3 distinct values, so the interval is approximate (it tends to be a little narrow).

A paired difference between two rows uses the same resamples on the matrix of differences, scene by scene
and seed by seed: what one row gains over the other on the very same scenes and seeds.
"""

from __future__ import annotations

import numpy as np

RESAMPLES = 10_000
METHOD = (
    "two-way bootstrap over training seeds and evaluation scenes "
    f"({RESAMPLES} resamples, percentile 95% interval)"
)


def _bootstrap_means(matrix: np.ndarray, resamples: int, seed: int) -> np.ndarray:
    """Means of `resamples` two-way bootstrap resamples of a (seeds, scenes) matrix."""
    rng = np.random.default_rng(seed)
    n_seeds, n_scenes = matrix.shape
    seeds = rng.integers(0, n_seeds, size=(resamples, n_seeds))  # (R, S)
    scenes = rng.integers(0, n_scenes, size=(resamples, n_scenes))  # (R, E)
    # Mean over the resampled sub-matrix = mean over resampled seeds of (mean over resampled scenes).
    per_seed = matrix[:, scenes].mean(axis=2).T  # (S, R, E) -> (R, S)
    return np.take_along_axis(per_seed, seeds, axis=1).mean(axis=1)  # (R,)


def summarize(matrix, resamples: int = RESAMPLES, seed: int = 0) -> dict:
    """Success of one row: mean, per-seed rates, their standard deviation, and the two-way 95% interval.

    matrix: (seeds, scenes) of 0/1 (or differences, for `paired_difference`).
    """
    matrix = np.asarray(matrix, dtype=float)
    if matrix.ndim != 2 or min(matrix.shape) < 1:
        raise ValueError(f"summarize: expected a (seeds, scenes) matrix, got shape {matrix.shape}")
    per_seed = matrix.mean(axis=1)
    low, high = np.percentile(_bootstrap_means(matrix, resamples, seed), [2.5, 97.5])
    return {
        "mean": float(matrix.mean()),
        "per_seed": [float(v) for v in per_seed],
        "std_over_seeds": float(per_seed.std(ddof=1)) if len(per_seed) > 1 else 0.0,
        "ci95": [float(low), float(high)],
        "seeds": int(matrix.shape[0]),
        "scenes": int(matrix.shape[1]),
    }


def paired_difference(first, second, resamples: int = RESAMPLES, seed: int = 0) -> dict:
    """`first` minus `second` on the same (seeds, scenes): mean difference, interval, per-seed values."""
    first, second = np.asarray(first, dtype=float), np.asarray(second, dtype=float)
    if first.shape != second.shape:
        raise ValueError(
            f"paired_difference: the rows were not run on the same seeds and scenes "
            f"({first.shape} vs {second.shape})"
        )
    return summarize(first - second, resamples, seed)


def percent(value: float) -> str:
    """A rate as the tables write it."""
    return f"{100 * value:.1f}"


def interval(summary: dict) -> str:
    """The 95% interval of a `summarize` or `paired_difference` result, as the tables write it."""
    low, high = summary["ci95"]
    return f"[{percent(low)}, {percent(high)}]"
