"""The iterative two-sided Grubbs test for outliers (Grubbs 1969; NIST handbook 1.3.5.17).

Each round takes the value farthest from the mean, G = max |x - mean| / s (s with n - 1), and
flags it when G exceeds G_crit = (n - 1) / sqrt(n) * sqrt(t^2 / (n - 2 + t^2)), t the upper
alpha / (2 n) quantile of Student's t with n - 2 degrees of freedom; it stops at the first
round that flags nothing (or when fewer than 3 values remain).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy import stats

__all__ = ["grubbs_critical", "grubbs_outliers"]

log = logging.getLogger(__name__)


def grubbs_critical(n: int, alpha: float = 0.05) -> float:
    """Two-sided critical value of the Grubbs statistic for n values."""
    t = stats.t.ppf(1.0 - alpha / (2.0 * n), n - 2)
    return float((n - 1) / np.sqrt(n) * np.sqrt(t * t / (n - 2 + t * t)))


def grubbs_outliers(values: np.ndarray, alpha: float = 0.05) -> np.ndarray:
    """Mask (n) of the values the iterative two-sided Grubbs test flags as outliers."""
    values = np.asarray(values, dtype=float)
    outlier = np.zeros(len(values), dtype=bool)
    while True:
        keep = np.flatnonzero(~outlier)
        n = len(keep)
        if n < 3:
            break
        x = values[keep]
        s = x.std(ddof=1)
        if not s > 0.0:
            break
        deviation = np.abs(x - x.mean())
        worst = int(np.argmax(deviation))
        if deviation[worst] / s <= grubbs_critical(n, alpha):
            break
        outlier[keep[worst]] = True
    return outlier
