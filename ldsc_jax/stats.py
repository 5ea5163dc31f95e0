"""Summary statistics over seeds: mean, standard deviation and a 95% confidence interval."""

from __future__ import annotations

import math

import numpy as np

# Two-sided 95% quantiles of Student's t for 1..30 degrees of freedom (then the normal's 1.96).
_T95 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
        2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
        2.045, 2.042)


def t95(dof: int) -> float:
    """The two-sided 95% quantile of Student's t with `dof` degrees of freedom."""
    return _T95[dof - 1] if 1 <= dof <= len(_T95) else 1.96


def summarize(values) -> dict[str, float]:
    """mean, std (population, as the tables print) and ci95 (half-width of the t interval of the
    mean, NaN for a single value) of the finite entries of `values`; n counts them."""
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return dict(mean=math.nan, std=math.nan, ci95=math.nan, n=0)
    half = t95(n - 1) * x.std(ddof=1) / math.sqrt(n) if n > 1 else math.nan
    return dict(mean=float(x.mean()), std=float(x.std()), ci95=float(half), n=n)
