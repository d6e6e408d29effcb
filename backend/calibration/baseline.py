"""The polynomial-regression baseline: what common 2-D trackers do, taken to 3-D.

A full second-order polynomial of the four raw pupil coordinates (left x, y, right x, y:
1 + 4 + 10 = 15 terms) fitted to x, y, z [cm] by least squares. For a fair comparison it
gets the same points as the GP (same collection rules, same rejection by residual,
``backend.calibration.robust``). It has no predictive uncertainty: ``predict`` returns
sd None; ``predict_one`` reports the training residual's per-axis sd (a constant), so a
safety check on the sd still sees a finite, honest number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.calibration import storage
from backend.calibration.collection import CalibrationPoints
from backend.calibration.geometry import Standardizer, quadratic_basis
from backend.calibration.robust import inlier_mask
from backend.errors import CalibrationError
from backend.types import BinocularSample, GazePoint, Vec3

FloatArray = NDArray[np.float64]

METHOD = "poly"


def _raw4(left_xy_px: FloatArray, right_xy_px: FloatArray) -> FloatArray:
    return np.hstack([np.asarray(left_xy_px, dtype=np.float64), np.asarray(right_xy_px, dtype=np.float64)])


@dataclass(frozen=True, eq=False)
class PolynomialCalibration:
    """x, y, z = quadratic polynomial of (left x, left y, right x, right y)."""

    scaler: Standardizer
    coef: FloatArray  # (15, 3)
    residual_sd_cm: FloatArray  # (3,)
    info: dict[str, Any] = field(default_factory=dict)
    method: str = METHOD

    @staticmethod
    def fit(
        points: CalibrationPoints, *, outlier_k: float = 3.0, reject_outliers: bool = True
    ) -> PolynomialCalibration:
        n = len(points)
        if n < 30:
            raise CalibrationError(
                f"the polynomial needs at least 30 calibration points, got {n}; record a longer trajectory"
            )
        raw = _raw4(points.left_xy_px, points.right_xy_px)
        scaler = Standardizer.fit(raw)
        design = quadratic_basis(scaler.apply(raw))
        target = points.target_xyz_cm
        keep = inlier_mask(design, target, k=outlier_k) if reject_outliers else np.ones(n, dtype=bool)
        # lstsq's stubs widen float64 in to floating[Any] out; astype(copy=False) keeps the array.
        coef = np.linalg.lstsq(design[keep], target[keep], rcond=None)[0].astype(np.float64, copy=False)
        resid = target[keep] - design[keep] @ coef
        sd = np.sqrt(np.mean(resid**2, axis=0))
        info = {
            "n_points": int(n),
            "n_outliers": int(n - keep.sum()),
            "train_rms_cm": float(np.sqrt(np.mean(np.sum(resid**2, axis=1)))),
        }
        return PolynomialCalibration(scaler, coef, sd, info)

    def predict(self, left_xy_px: FloatArray, right_xy_px: FloatArray) -> tuple[FloatArray, None]:
        """Mean (n, 3) [cm], NaN rows where a pupil is missing; sd None (no uncertainty)."""
        raw = _raw4(np.atleast_2d(left_xy_px), np.atleast_2d(right_xy_px))
        out = np.full((raw.shape[0], 3), np.nan)
        ok = np.all(np.isfinite(raw), axis=1)
        if ok.any():
            out[ok] = quadratic_basis(self.scaler.apply(raw[ok])) @ self.coef
        return out, None

    def predict_one(self, sample: BinocularSample) -> GazePoint | None:
        if not sample.both_valid:
            return None
        lx, ly, rx, ry = sample.left.x_px, sample.left.y_px, sample.right.x_px, sample.right.y_px
        if not all(math.isfinite(v) for v in (lx, ly, rx, ry)):
            return None
        mean, _ = self.predict(np.array([[lx, ly]]), np.array([[rx, ry]]))
        m = mean[0]
        s = self.residual_sd_cm
        return GazePoint(
            sample.t_s,
            Vec3(float(m[0]), float(m[1]), float(m[2])),
            Vec3(float(s[0]), float(s[1]), float(s[2])),
        )

    def to_bytes(self) -> bytes:
        arrays = {
            "scaler_mean": self.scaler.mean,
            "scaler_scale": self.scaler.scale,
            "coef": self.coef,
            "residual_sd_cm": self.residual_sd_cm,
        }
        return storage.pack({"method": METHOD, "info": self.info}, arrays)

    @staticmethod
    def from_bytes(data: bytes) -> PolynomialCalibration:
        meta, arrays = storage.unpack(data, (METHOD,))
        return PolynomialCalibration._from_unpacked(meta, arrays)

    @staticmethod
    def _from_unpacked(meta: dict[str, Any], arrays: dict[str, NDArray[Any]]) -> PolynomialCalibration:
        scaler = Standardizer(
            storage.require(arrays, "scaler_mean", (4,)), storage.require(arrays, "scaler_scale", (4,))
        )
        coef = storage.require(arrays, "coef", (15, 3))
        sd = storage.require(arrays, "residual_sd_cm", (3,))
        info = meta.get("info", {})
        return PolynomialCalibration(scaler, coef, sd, info if isinstance(info, dict) else {})
