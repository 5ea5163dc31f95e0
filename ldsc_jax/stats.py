"""Summary statistics over seeds, as Agarwal et al. (NeurIPS 2021) and their `rliable` package
define them: the interquartile mean, percentile intervals by stratified bootstrap over runs,
and the probability of improvement.

Scores are arrays of shape [runs] or [runs, tasks]; a bootstrap resample draws the runs of each
task (stratum) independently, with replacement. Non-finite scores (a frozen seed) are left out.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

BOOTSTRAP_REPS = 10_000      # resamples per interval (rliable's default is 50,000; 10,000 moves the
                             # 2.5% and 97.5% quantiles of an 8-seed mean by well under a point)
BOOTSTRAP_SEED = 0           # intervals are reproducible from the same scores


def _finite(values) -> np.ndarray:
    x = np.asarray(values, float).reshape(-1)
    return x[np.isfinite(x)]


def _as_runs_by_tasks(scores) -> np.ndarray:
    x = np.asarray(scores, float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"scores must be [runs] or [runs, tasks], got shape {x.shape}")
    return x[np.isfinite(x).all(axis=1)]


def iqm(scores, axis: int | None = None) -> np.ndarray | float:
    """The interquartile mean: the mean of the scores left after cutting floor(n / 4) of the
    lowest and as many of the highest (scipy's `trim_mean(x, 0.25)`, as rliable computes it),
    over all scores (`axis=None`) or along `axis`."""
    x = np.asarray(scores, float)
    if axis is None:
        x, axis = x.reshape(-1), 0
    x = np.sort(np.moveaxis(x, axis, -1), axis=-1)
    n = x.shape[-1]
    cut = int(0.25 * n)
    return x[..., cut:n - cut].mean(axis=-1)


def _percentile_interval(values: np.ndarray, confidence: float, axis: int | None = None):
    """The central `confidence` interval of bootstrap `values` (percentiles, along `axis`)."""
    alpha = 100 * (1 - confidence) / 2
    return np.percentile(values, [alpha, 100 - alpha], axis=axis)


def _mean_of_tasks(x: np.ndarray, axis: int = -2) -> np.ndarray:
    """The mean over runs of each task, averaged over tasks (rliable's aggregate mean)."""
    return x.mean(axis=axis).mean(axis=-1)


def _iqm_of_runs_by_tasks(x: np.ndarray) -> np.ndarray:
    """The IQM over all runs and tasks of each resample: x [..., runs, tasks]."""
    return iqm(x.reshape(*x.shape[:-2], -1), axis=-1)


def bootstrap_interval(scores, statistic: str = "mean", confidence: float = 0.95,
                       reps: int = BOOTSTRAP_REPS, seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """The percentile interval of `statistic` ("mean" or "iqm") over a stratified bootstrap of
    the runs of `scores` ([runs] or [runs, tasks]). It lies within the scores' range; with one
    run, or all runs equal, it is a point. NaN for no runs."""
    x = _as_runs_by_tasks(scores)
    runs, tasks = x.shape
    if runs == 0:
        return math.nan, math.nan
    reduce: Callable[[np.ndarray], np.ndarray] = {"mean": _mean_of_tasks, "iqm": _iqm_of_runs_by_tasks}[statistic]
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, runs, size=(reps, runs, tasks))
    resampled = np.take_along_axis(np.broadcast_to(x, (reps, runs, tasks)), picks, axis=1)
    low, high = _percentile_interval(reduce(resampled), confidence)
    return float(low), float(high)


def probability_of_improvement(x, y) -> float:
    """P(X > Y) + P(X = Y) / 2 for a run of X and a run of Y of the same task, averaged over
    tasks (the Mann-Whitney U statistic over nx * ny; rliable's `probability_of_improvement`)."""
    x, y = _as_runs_by_tasks(x), _as_runs_by_tasks(y)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x has {x.shape[1]} tasks and y {y.shape[1]}")
    if len(x) == 0 or len(y) == 0:
        return math.nan
    return float(_poi(x, y))


def _poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x [..., nx, tasks], y [..., ny, tasks] -> P(X > Y) + P(X = Y) / 2 averaged over tasks."""
    diff = x[..., :, None, :] - y[..., None, :, :]
    per_task = (diff > 0).mean(axis=(-3, -2)) + 0.5 * (diff == 0).mean(axis=(-3, -2))
    return per_task.mean(axis=-1)


def improvement_interval(x, y, confidence: float = 0.95, reps: int = BOOTSTRAP_REPS,
                         seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """The percentile interval of `probability_of_improvement(x, y)`, the runs of x and of y
    resampled independently within each task (rliable's StratifiedIndependentBootstrap)."""
    x, y = _as_runs_by_tasks(x), _as_runs_by_tasks(y)
    if len(x) == 0 or len(y) == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    resample = lambda s: np.take_along_axis(np.broadcast_to(s, (reps, *s.shape)),
                                            rng.integers(0, len(s), size=(reps, *s.shape)), axis=1)
    low, high = _percentile_interval(_poi(resample(x), resample(y)), confidence)
    return float(low), float(high)


def summarize(values) -> dict[str, float]:
    """Over the finite entries of `values` (one per seed): mean, std (population, as the tables
    print), the 95% stratified-bootstrap interval of the mean (ci_low, ci_high), the IQM and n."""
    x = _finite(values)
    if len(x) == 0:
        return dict(mean=math.nan, std=math.nan, ci_low=math.nan, ci_high=math.nan, iqm=math.nan, n=0)
    low, high = bootstrap_interval(x)
    return dict(mean=float(x.mean()), std=float(x.std()), ci_low=low, ci_high=high, iqm=float(iqm(x)), n=len(x))


def bootstrap_band(curves, confidence: float = 0.95, reps: int = 2_000,
                   seed: int = BOOTSTRAP_SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, low, high) at every point of `curves` [runs, points]: the mean over runs and its
    percentile interval, the runs resampled together (one resample of seeds for all points)."""
    x = np.asarray(curves, float)
    runs = x.shape[0]
    mean = x.mean(axis=0)
    if runs < 2:
        return mean, mean.copy(), mean.copy()
    picks = np.random.default_rng(seed).integers(0, runs, size=(reps, runs))
    low, high = _percentile_interval(x[picks].mean(axis=1), confidence, axis=0)   # over [reps, points]
    return mean, low, high
