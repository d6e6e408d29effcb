"""When two uncertain 3-D estimates are one place (the gaze cursor and the drift correction)."""

from __future__ import annotations

import math

from scipy.stats import chi2

from backend.types import Vec3


def same_target_radius(confidence: float) -> float:
    """Mahalanobis radius holding ``confidence`` of a 3-D Gaussian estimate (chi-square, 3 dof):
    2.80 sd for 0.95. Two estimates closer than this, in units of their combined sd, are one target."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be between 0 and 1, got {confidence}")
    return float(math.sqrt(chi2.ppf(confidence, df=3)))


def within_uncertainty(a: Vec3, sd_a: Vec3, b: Vec3, sd_b: Vec3, radius: float) -> bool:
    """Whether ``a`` and ``b`` lie within ``radius`` combined sds of each other (per axis, the
    variances add: two independent estimates of one point)."""
    d2 = 0.0
    for da, sa, sb in zip(a - b, sd_a, sd_b, strict=True):
        var = sa * sa + sb * sb
        if var <= 0.0:
            return da == 0.0
        d2 += da * da / var
    return d2 <= radius * radius
