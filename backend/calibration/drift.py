"""Head drift during the calibration: a slowly varying shift common to both pupils.

The eye cameras are fixed (GT3D is not head-mounted) and track the pupil without a corneal
reflection, so a head translation of 0.1 mm moves *both* pupil images by about 1 px, which
a calibration reads as 0.5 deg of gaze (STACK-NOTES: "0.2 mm of head drift moves the gaze
estimate by about a degree"; ``sim/PARTICIPANT.md``: "the shift is the same in both
eyes"). During a two-minute calibration the head drifts while the marker sweeps the
volume, so every region is learnt with whatever offset the head had when the marker was
there: the mapping comes out distorted region by region, and no re-centring afterwards
repairs that (measured in the simulator: 1.5 cm off-path error from training-time drift
alone, against 0.44 cm without drift).

``estimate_head_drift`` models the observed pupils as p_obs(t) = p_true + h(t) with one
2-D shift h(t) for both eyes, smooth in time: it linearises a fitted mean model,
``residual_i = J_i h(t_i)`` (J_i: the prediction's response to shifting both pupils by
1 px), and solves for h at every sample's time by weighted least squares over its
neighbours in time (Gaussian weights of width ``bandwidth_s``). h is defined up to a
constant (a constant shift is the mapping's own offset); it is returned with zero mean.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
PredictFn = Callable[[FloatArray, FloatArray], FloatArray]


def pupil_shift_jacobian(
    predict: PredictFn, left_xy_px: FloatArray, right_xy_px: FloatArray, step_px: float = 0.5
) -> FloatArray:
    """(n, 3, 2): d prediction [cm] / d common pupil shift [px] (central differences)."""
    cols = []
    for k in range(2):
        e = np.zeros(2)
        e[k] = step_px
        plus = predict(left_xy_px + e, right_xy_px + e)
        minus = predict(left_xy_px - e, right_xy_px - e)
        cols.append((plus - minus) / (2 * step_px))
    return np.stack(cols, axis=2)


def estimate_head_drift(
    t_s: FloatArray,
    jacobian: FloatArray,
    residual_cm: FloatArray,
    *,
    bandwidth_s: float = 5.0,
    ridge: float = 1e-3,
) -> FloatArray:
    """h(t_i) (n, 2) [px], zero-mean: the common pupil shift explaining the residuals
    (prediction - target, (n, 3)) of the points around each time."""
    t = np.asarray(t_s, dtype=np.float64)
    jac = np.asarray(jacobian, dtype=np.float64)
    res = np.asarray(residual_cm, dtype=np.float64)
    # Per-point normal equations J^T J (2x2) and J^T r (2), then Gaussian pooling in time.
    jtj = np.einsum("nki,nkj->nij", jac, jac)
    jtr = np.einsum("nki,nk->ni", jac, res)
    w = np.exp(-0.5 * ((t[:, None] - t[None, :]) / bandwidth_s) ** 2)  # (n, n)
    a = np.einsum("mn,nij->mij", w, jtj)
    b = w @ jtr
    scale = np.trace(a, axis1=1, axis2=2)[:, None, None] / 2.0
    a = a + ridge * scale * np.eye(2)[None]
    h = np.linalg.solve(a, b[:, :, None])[:, :, 0]
    return h - h.mean(axis=0)
