"""Confidence intervals for success rates (no pybullet: usable on stored benchmark records)."""

from __future__ import annotations

import math


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval (95% for the default z) of a success rate; (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    phat = successes / n
    denom = 1 + z * z / n
    centre = (phat + z * z / (2 * n)) / denom
    half = z * math.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n)) / denom
    lo, hi = centre - half, centre + half
    return (0.0 if successes <= 0 else max(0.0, lo)), (1.0 if successes >= n else min(1.0, hi))
