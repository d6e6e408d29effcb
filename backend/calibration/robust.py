"""Rejection of training points by residual.

A glint taken for a pupil, a half-closed lid or a look away during the trajectory make
points whose target is far from what the pupils say; least squares (and a GP's marginal
likelihood) bend to fit them (STACK-NOTES: "robust fitting or rejection by residual
helped"). ``inlier_mask`` fits the given design by (weighted) least squares, drops the
points whose Euclidean residual [cm] exceeds ``k`` times the median residual (for a
3-D Gaussian the median of |e| is 1.54 sigma, so k = 3 is about 4.6 sigma) and refits,
a few times.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from backend.calibration.geometry import weighted_lstsq

FloatArray = NDArray[np.float64]


def inlier_mask(
    design: FloatArray,
    targets: FloatArray,
    weights: FloatArray | None = None,
    *,
    k: float = 3.0,
    floor_cm: float = 0.2,
    iterations: int = 3,
) -> NDArray[np.bool_]:
    """Points whose residual under the refitted model stays within ``k`` median residuals
    (never below ``floor_cm``); ``weights`` turn residuals into cm per column."""
    n = targets.shape[0]
    w = np.ones_like(targets) if weights is None else weights
    keep = np.ones(n, dtype=bool)
    for _ in range(iterations):
        if keep.sum() <= design.shape[1] + 2:
            break
        coef = weighted_lstsq(design[keep], targets[keep], w[keep])
        res = np.linalg.norm((targets - design @ coef) * w, axis=1)
        limit = max(k * float(np.median(res[keep])), floor_cm)
        new = res <= limit
        if np.array_equal(new, keep):
            break
        keep = new
    return keep
