"""Feature maps from the two pupils' image coordinates to regression inputs.

``FeatureMap`` holds the standardisation learnt on the training points and builds

* ``z``: standardised version/vergence (n, 4) (``geometry.version_vergence``), the GP's
  input (ARD length scales per column);
* the parametric mean's design matrix for a named basis:
  - ``linear``: [1, z] (paper 000 sec. III, "Linear Mean");
  - ``per_eye``: [1, z, the quadratic terms of each eye's own coordinates]: each eye's
    image position maps to that eye's direction of gaze through a smooth nonlinear map
    (the pupil lies on a sphere seen obliquely by its camera); products of one eye's
    coordinates with the other's have no physical meaning and only add variance;
  - ``quadratic``: [1, z, all products of z]: the full second-order polynomial;
  - ``quadratic_hv``: the same without the products involving vertical vergence (the
    two eyes look at the same height; that feature is mostly noise and head roll).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.calibration.geometry import Standardizer, version_vergence
from backend.errors import CalibrationError

FloatArray = NDArray[np.float64]

BASIS_NAMES = ("linear", "per_eye", "quadratic", "quadratic_hv")


def _quad_terms(a: FloatArray) -> FloatArray:
    iu = np.triu_indices(a.shape[1])
    return (a[:, :, None] * a[:, None, :])[:, iu[0], iu[1]]


@dataclass(frozen=True, eq=False)
class FeatureMap:
    vv: Standardizer  # version/vergence (4 columns)
    left: Standardizer  # left pupil x, y
    right: Standardizer  # right pupil x, y

    @staticmethod
    def fit(left_xy_px: FloatArray, right_xy_px: FloatArray) -> FeatureMap:
        return FeatureMap(
            Standardizer.fit(version_vergence(left_xy_px, right_xy_px)),
            Standardizer.fit(left_xy_px),
            Standardizer.fit(right_xy_px),
        )

    def z(self, left_xy_px: FloatArray, right_xy_px: FloatArray) -> FloatArray:
        return self.vv.apply(version_vergence(left_xy_px, right_xy_px))

    def design(
        self, basis: str, left_xy_px: FloatArray, right_xy_px: FloatArray, z: FloatArray | None = None
    ) -> FloatArray:
        zz = self.z(left_xy_px, right_xy_px) if z is None else z
        one = np.ones((zz.shape[0], 1))
        if basis == "linear":
            return np.hstack([one, zz])
        if basis == "per_eye":
            lq = _quad_terms(self.left.apply(left_xy_px))
            rq = _quad_terms(self.right.apply(right_xy_px))
            return np.hstack([one, zz, lq, rq])
        if basis == "quadratic":
            return np.hstack([one, zz, _quad_terms(zz)])
        if basis == "quadratic_hv":
            return np.hstack([one, zz, _quad_terms(zz[:, :3])])
        raise CalibrationError(f"unknown mean basis {basis!r}; use one of {', '.join(BASIS_NAMES)}")

    def to_arrays(self) -> dict[str, FloatArray]:
        return {
            "vv_mean": self.vv.mean,
            "vv_scale": self.vv.scale,
            "left_mean": self.left.mean,
            "left_scale": self.left.scale,
            "right_mean": self.right.mean,
            "right_scale": self.right.scale,
        }

    @staticmethod
    def from_arrays(a: dict[str, FloatArray]) -> FeatureMap:
        return FeatureMap(
            Standardizer(a["vv_mean"], a["vv_scale"]),
            Standardizer(a["left_mean"], a["left_scale"]),
            Standardizer(a["right_mean"], a["right_scale"]),
        )
