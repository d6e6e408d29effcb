"""Input features and output coordinates that make the calibration close to linear.

Paper 000 sec. II-A feeds the GP the four raw pupil coordinates and asks for x, y, z.
The physics says more (STACK-NOTES, "3-D gaze calibration"): each pupil's image position
is a smooth, nearly linear function of that eye's direction of gaze; the 3-D point is
where the two lines of sight meet, and depth goes as 1 / disparity. So

* inputs are **version and vergence**: the mean and the difference of the two pupils'
  coordinates (``version_vergence``). For a linear model this is only a change of
  basis; for the GP's ARD kernel it lets vergence (depth) have its own length scale;
* outputs are **projective coordinates relative to the cyclopean eye** E: with d the
  depth along the main viewing axis a, u = (X - E).b1 / d, v = (X - E).b2 / d (the
  tangents of the direction) and q = 1 / d. Direction tangents are nearly linear in
  version; 1/d is nearly linear in vergence. The targets come in whatever frame the data
  uses, so E and a are estimated from the data (``estimate_viewpoint``): E by nonlinear
  least squares of a linear model in these coordinates (variable projection: the linear
  coefficients are solved for each E), a as the direction from E to the targets'
  centroid. When E is not identifiable (the fit is no better than the affine limit,
  E at infinity, which is the raw frame) the raw frame is used.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from backend.errors import CalibrationError

FloatArray = NDArray[np.float64]

log = logging.getLogger(__name__)


def version_vergence(left_xy_px: FloatArray, right_xy_px: FloatArray) -> FloatArray:
    """(n, 4): version x, y (mean of the pupils) and vergence x, y (left minus right) [px]."""
    left = np.asarray(left_xy_px, dtype=np.float64)
    right = np.asarray(right_xy_px, dtype=np.float64)
    return np.hstack([(left + right) * 0.5, left - right])


@dataclass(frozen=True, eq=False)
class Standardizer:
    """z = (x - mean) / scale per column."""

    mean: FloatArray
    scale: FloatArray

    @staticmethod
    def fit(x: FloatArray) -> Standardizer:
        x = np.asarray(x, dtype=np.float64)
        return Standardizer(x.mean(axis=0), np.maximum(x.std(axis=0), 1e-9))

    def apply(self, x: FloatArray) -> FloatArray:
        return (np.asarray(x, dtype=np.float64) - self.mean) / self.scale


def linear_basis(z: FloatArray) -> FloatArray:
    """[1, z] (n, 1 + d): the paper's linear mean function."""
    return np.hstack([np.ones((z.shape[0], 1)), z])


def quadratic_basis(z: FloatArray) -> FloatArray:
    """[1, z, z_i z_j (i <= j)] (n, 1 + d + d(d+1)/2)."""
    iu = np.triu_indices(z.shape[1])
    quad = (z[:, :, None] * z[:, None, :])[:, iu[0], iu[1]]
    return np.hstack([np.ones((z.shape[0], 1)), z, quad])


BASES = {"linear": linear_basis, "quadratic": quadratic_basis}


@dataclass(frozen=True, eq=False)
class OutputTransform:
    """Cartesian targets [cm] <-> model coordinates.

    ``kind == "raw"``: the identity. ``kind == "projective"``: (u, v, q) relative to the
    viewpoint ``eye_cm`` with orthonormal ``axes`` rows (b1, b2, a), a the viewing axis.
    """

    kind: str
    eye_cm: FloatArray  # (3,)
    axes: FloatArray  # (3, 3)

    @staticmethod
    def raw() -> OutputTransform:
        return OutputTransform("raw", np.zeros(3), np.eye(3))

    @staticmethod
    def projective(eye_cm: FloatArray, targets_cm: FloatArray) -> OutputTransform:
        eye = np.asarray(eye_cm, dtype=np.float64)
        rel = np.asarray(targets_cm, dtype=np.float64) - eye
        a = rel.mean(axis=0)
        a /= np.linalg.norm(a)
        # b1, b2: principal directions of the targets across the viewing axis.
        perp = rel - np.outer(rel @ a, a)
        _, _, vt = np.linalg.svd(perp - perp.mean(axis=0), full_matrices=True)
        b1 = vt[0] - (vt[0] @ a) * a
        b1 /= np.linalg.norm(b1)
        b2 = np.cross(a, b1)
        return OutputTransform("projective", eye, np.vstack([b1, b2, a]))

    def forward(self, xyz_cm: FloatArray) -> FloatArray:
        x = np.asarray(xyz_cm, dtype=np.float64)
        if self.kind == "raw":
            return x.copy()
        rel = (x - self.eye_cm) @ self.axes.T
        d = rel[:, 2]
        if np.any(d <= 0):
            raise CalibrationError("a target lies behind the estimated viewpoint")
        return np.stack([rel[:, 0] / d, rel[:, 1] / d, 1.0 / d], axis=1)

    def inverse(self, t: FloatArray) -> FloatArray:
        t = np.asarray(t, dtype=np.float64)
        if self.kind == "raw":
            return t.copy()
        d = 1.0 / t[:, 2]
        rel = np.stack([t[:, 0] * d, t[:, 1] * d, d], axis=1)
        return rel @ self.axes + self.eye_cm

    def inverse_sd(self, t: FloatArray, sd_t: FloatArray) -> FloatArray:
        """Per-axis Cartesian sd from independent model-coordinate sds (delta method:
        cov_X = J diag(sd_t^2) J^T with J = dX/dt)."""
        t = np.asarray(t, dtype=np.float64)
        sd_t = np.asarray(sd_t, dtype=np.float64)
        if self.kind == "raw":
            return sd_t.copy()
        d = 1.0 / t[:, 2]
        # dX/du = d b1, dX/dv = d b2, dX/dq = -d^2 (a + u b1 + v b2).
        b1, b2, a = self.axes
        j_u = d[:, None] * b1
        j_v = d[:, None] * b2
        j_q = -(d * d)[:, None] * (a + t[:, 0:1] * b1 + t[:, 1:2] * b2)
        var = (j_u * sd_t[:, 0:1]) ** 2 + (j_v * sd_t[:, 1:2]) ** 2 + (j_q * sd_t[:, 2:3]) ** 2
        return np.sqrt(var)

    def cm_weights(self, t: FloatArray) -> FloatArray:
        """(n, 3) factors that turn model-coordinate residuals into approximate cm."""
        if self.kind == "raw":
            return np.ones_like(t)
        d = 1.0 / t[:, 2]
        return np.stack([d, d, d * d], axis=1)


def weighted_lstsq(basis: FloatArray, t: FloatArray, w: FloatArray) -> FloatArray:
    """Per-output weighted least squares: coef (p, k) minimising sum (w (t - B coef))^2."""
    coef = np.empty((basis.shape[1], t.shape[1]))
    for j in range(t.shape[1]):
        coef[:, j], *_ = np.linalg.lstsq(basis * w[:, j : j + 1], t[:, j] * w[:, j], rcond=None)
    return coef


@dataclass(frozen=True, eq=False)
class ViewpointFit:
    transform: OutputTransform
    rms_cm: float  # rms Euclidean residual of the linear model in the chosen coordinates
    raw_rms_cm: float  # same for the raw frame
    identifiable: bool
    distance_cm: float  # from the viewpoint to the targets' centroid (inf for raw)


def _projective_residual_cm(eye: FloatArray, q_basis: FloatArray, targets: FloatArray) -> FloatArray:
    """Residuals [~cm] of the least-squares fit of the projective coordinates by the basis
    (orthonormal columns ``q_basis``), scaled to cm by the depth (``cm_weights``)."""
    tr = OutputTransform.projective(eye, targets)
    rel = (targets - eye) @ tr.axes.T
    if np.any(rel[:, 2] <= 1e-3):
        return np.full(targets.size, 1e3)
    t = tr.forward(targets)
    res = (t - q_basis @ (q_basis.T @ t)) * tr.cm_weights(t)
    return res.ravel()


def estimate_viewpoint(
    z: FloatArray,
    design: FloatArray,
    targets_cm: FloatArray,
    *,
    min_gain: float = 0.05,
    max_points: int = 300,
    rng: np.random.Generator | None = None,
) -> ViewpointFit:
    """The viewpoint that makes the targets best fitted by ``design`` (n, p) columns.

    Starts along the line through the targets' centroid in the direction the targets
    move when only horizontal vergence (``z[:, 2]``) changes (lines of sight converge on
    the eyes), tries both sides at several distances, refines the best two with
    ``scipy.optimize.least_squares`` on at most ``max_points`` points (the coefficients
    are the plain least-squares fit in projective coordinates, as the mean is fitted
    later; the residual is scaled to cm so that viewpoints compare). Falls back to the
    raw frame unless the projective fit's rms residual is at least ``min_gain`` (5 %)
    below the raw frame's and the viewpoint lies within 10 m of the targets.
    """
    targets = np.asarray(targets_cm, dtype=np.float64)
    b = np.asarray(design, dtype=np.float64)
    zz = np.asarray(z, dtype=np.float64)
    n = targets.shape[0]
    if n > max_points:
        gen = rng if rng is not None else np.random.default_rng(0)
        sub = np.sort(gen.choice(n, max_points, replace=False))
        targets, b, zz = targets[sub], b[sub], zz[sub]
        n = max_points
    q_basis, _ = np.linalg.qr(b)
    raw_res = targets - q_basis @ (q_basis.T @ targets)
    raw_rms = float(np.sqrt(np.mean(np.sum(raw_res**2, axis=1))))
    centroid = targets.mean(axis=0)
    raw_fallback = ViewpointFit(OutputTransform.raw(), raw_rms, raw_rms, False, math.inf)
    # Direction of pure depth change: the linear map's response to horizontal vergence.
    lin, *_ = np.linalg.lstsq(linear_basis(zz), targets, rcond=None)
    axis = lin[1 + 2]
    if not np.linalg.norm(axis) > 0:
        return raw_fallback
    axis = axis / np.linalg.norm(axis)
    spread = float(np.sqrt(np.mean(np.sum((targets - centroid) ** 2, axis=1))))
    candidates = []
    for sign in (1.0, -1.0):
        for dist in (1.0, 1.5, 2.0, 3.0, 5.0, 8.0):
            e = centroid + sign * dist * max(spread, 1.0) * axis
            r = _projective_residual_cm(e, q_basis, targets)
            candidates.append((float(r @ r), e))
    candidates.sort(key=lambda c: c[0])
    best: tuple[float, FloatArray] | None = None
    for _, e0 in candidates[:1]:
        try:
            sol = least_squares(
                _projective_residual_cm, e0, args=(q_basis, targets), x_scale=spread, max_nfev=80
            )
        except (ValueError, np.linalg.LinAlgError):
            continue
        cost = float(sol.fun @ sol.fun)
        if best is None or cost < best[0]:
            best = (cost, sol.x)
    if best is None:
        return raw_fallback
    rms = math.sqrt(best[0] / n)
    dist_cm = float(np.linalg.norm(best[1] - centroid))
    ok = rms <= (1.0 - min_gain) * raw_rms and dist_cm < 1000.0
    log.debug(
        "viewpoint %s at %.1f cm: rms %.3f cm vs raw %.3f cm -> %s",
        np.round(best[1], 1),
        dist_cm,
        rms,
        raw_rms,
        "projective" if ok else "raw",
    )
    if not ok:
        return ViewpointFit(OutputTransform.raw(), raw_rms, raw_rms, False, dist_cm)
    return ViewpointFit(
        OutputTransform.projective(best[1], np.asarray(targets_cm)), rms, raw_rms, True, dist_cm
    )
