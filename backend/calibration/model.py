"""Calibration models (pupils -> 3-D gaze point), fitting from recordings, the file format.

``CalibrationModel`` is what the rest of Vergence uses: ``predict`` for arrays (files,
evaluation), ``predict_one`` for the live path, ``to_bytes`` / ``load_model`` to store
it. Two methods:

* ``"gp"`` (``GPCalibration``): paper 000's GP regression (sec. III: "(1) Linear Mean,
  (2) Matérn covariance, (3) Gaussian Likelihood and (4) Exact Inference"; sec. II-A:
  "we trained 3 independent regressors, one for each 3D coordinate"), built for the
  physics: a parametric mean fitted first (with rejection by residual), then three
  independent GPs on its residual (Matérn 5/2, ARD, hyperparameters by maximum marginal
  likelihood);
* ``"poly"`` (``backend.calibration.baseline.PolynomialCalibration``).

``fit_calibration`` takes full-rate rows (pupils NaN where not detected, targets per row)
and chooses its own points: lag (``sync``), collection rules (``collection``), input
smoothing, then ``fit_points``.

What each choice gave, off the trajectory (per-fixation error on 9 static points, mean
over 7 simulated participants of ``sim/participant.py``; "no drift" = default noise with
head drift off, "drift" = default noise; see ``benchmarks/bench_calibration.py``):

* input smoothing of the chosen points (+-50 ms of clean neighbours: regression dilution
  of the small vergence signal): 1.15 -> 0.44 cm (no drift), 2.26 -> 2.03 cm (drift);
* mean basis: the paper's *linear* mean, even in projective coordinates, left 2.0 cm
  (the cameras look up at the eyes from 35 deg below: each eye's pupil-to-direction map
  is far from linear), a quadratic mean 0.46-0.54 cm: quadratic it is;
* projective outputs (direction tangents and inverse depth from an estimated viewpoint)
  against raw cm with the same quadratic mean: 0.46 vs 0.56 cm where chosen; chosen
  when its fit is >= 1 % better than the raw frame's, else the raw frame (foreign frames);
* the GP on the residual: with free length scales it interpolated along the path and
  made things worse (2.9 vs 2.5 cm, drift); with length scales >= 3 standardised units,
  amplitude <= 1.5x and noise >= 0.2x the residual's sd it is neutral (0.44 vs 0.44 cm
  no drift, 2.03 vs 2.02 cm drift) and gives calibrated-ish sds (95 % coverage ~0.9 on
  the split) for the safety supervisor: kept, as the paper's method and for the sd;
* one lag per projective coordinate (vergence trails version by ~0.1 s): 0.57 -> 0.56 cm;
* head drift removed from the training pupils (``drift``): 2.07 -> 1.91 cm (drift),
  0.38 -> 0.40 cm (no drift); its spread joins the predictive variance (where the head
  is during use is unknown): 95 % coverage on the split 0.41-0.80 -> 0.90-0.91;
* hyperparameters on a 300-point subset, posterior on all points: fit < 2 s for 1500.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from backend.calibration import storage
from backend.calibration.baseline import PolynomialCalibration
from backend.calibration.collection import (
    CalibrationPoints,
    CollectionConfig,
    adaptive_saccade_threshold_px_s,
    collect_points,
    pupil_speed_px_s,
    smooth_pupils,
)
from backend.calibration.drift import estimate_head_drift, pupil_shift_jacobian
from backend.calibration.features import BASIS_NAMES, FeatureMap
from backend.calibration.geometry import (
    OutputTransform,
    Standardizer,
    estimate_viewpoint,
    quadratic_basis,
    weighted_lstsq,
)
from backend.calibration.glints import DEFAULT_TIME_CONSTANT_S, GlintHeadCorrection
from backend.calibration.gp import (
    ExactGP,
    GPHyperparameters,
    HyperPrior,
    LowRankPredictor,
    StackedPredictor,
    cover_points,
    fit_hyperparameters,
)
from backend.calibration.head import (
    GEOMETRY_SIZE,
    SD_PER_EXCESS_CM,
    HeadCorrection,
    LiveHeadCorrection,
    quaternions_to_matrices,
)
from backend.calibration.robust import inlier_mask
from backend.calibration.sync import estimate_column_lags, estimate_lag
from backend.errors import CalibrationError
from backend.types import BinocularSample, GazePoint, PupilObs, Vec3, rotation_from_quat_wxyz

FloatArray = NDArray[np.float64]
ProgressCallback = Callable[[str, float], None]

log = logging.getLogger(__name__)

METHODS = ("gp", "poly")
_IU4 = np.triu_indices(4)
GP_METHOD = "gp"

# Fewer clean rows than this cannot calibrate anything (a 15-term polynomial needs 30 points
# after the rate limit; the lag search needs 50 clean samples).
MIN_VALID_ROWS = 50
MIN_POINTS = {"gp": 50, "poly": 30}


@runtime_checkable
class CalibrationModel(Protocol):
    """A fitted calibration."""

    method: str
    info: dict[str, Any]

    def predict(
        self, left_xy_px: FloatArray, right_xy_px: FloatArray
    ) -> tuple[FloatArray, FloatArray | None]:
        """Mean (n, 3) [cm] and per-axis sd (n, 3) [cm] or None; NaN rows where a pupil is missing."""
        ...

    def predict_one(self, sample: BinocularSample) -> GazePoint | None:
        """The gaze point of one sample; None unless both pupils are valid."""
        ...

    def to_bytes(self) -> bytes: ...


@dataclass(frozen=True, slots=True)
class FitOptions:
    """Choices of ``fit_calibration`` / ``fit_points``; the defaults are what measured best
    off the trajectory (see the benchmark and the module docstrings)."""

    mean_basis: str = "quadratic"
    # Basis of the model whose fit locates the viewpoint: the linear model cannot absorb a
    # wrong viewpoint's distortion, so it pins the viewpoint down (a flexible basis
    # leaves it nearly free: estimates wandered by tens of cm in the simulations).
    viewpoint_basis: str = "quadratic"
    output: str = "auto"  # "auto" (projective when identifiable), "projective", "raw"
    gp_residual: bool = True
    nu: float = 2.5
    # Lower bound on every length scale, in standardised input units (1 = the feature's sd
    # over the calibration): stops the GP from interpolating only along the path.
    min_length_scale: float = 3.0
    max_length_scale: float = 100.0
    # Hyperparameters are fitted on at most this many points (random subset), the posterior
    # uses all points: the marginal likelihood's O(n^3) gradient is the fit's cost.
    n_hyper_points: int = 300
    max_points: int = 2000
    outlier_k: float = 3.0
    reject_outliers: bool = True
    low_rank_max: int = 160
    low_rank_tol: float = 3e-3
    # Lag: None estimates it from the data (``sync.estimate_lag``); a number fixes it [s].
    lag_s: float | None = None
    # None: the saccade threshold comes from the data (``adaptive_saccade_threshold_px_s``).
    collection: CollectionConfig | None = None
    # Input denoising of the chosen points (``collection.smooth_pupils``) [s]; 0: off.
    smooth_half_window_s: float = 0.05
    # Head drift during the calibration (``backend.calibration.drift``): the time scale [s]
    # of the common pupil shift that is estimated and removed (0: off), the refits, and
    # which head position the model predicts for: "mean" (the calibration's average) or
    # "end" (its last seconds; measured worse: the estimate is noisy at the edge, 2.16 vs
    # 1.91 cm off-path with drift).
    head_drift_bandwidth_s: float = 5.0
    drift_iterations: int = 2
    drift_reference: str = "mean"
    # Pair the projective coordinates with one lag each (``sync.estimate_column_lags``).
    per_coordinate_lag: bool = True

    def __post_init__(self) -> None:
        if self.mean_basis not in BASIS_NAMES:
            raise CalibrationError(f"mean_basis must be one of {BASIS_NAMES}, got {self.mean_basis!r}")
        if self.output not in ("auto", "projective", "raw"):
            raise CalibrationError(f"output must be auto, projective or raw, got {self.output!r}")


@dataclass(frozen=True, eq=False)
class CalibrationData:
    """Full-rate rows: pupil centres [px] (NaN where not detected) and the target [cm] per row;
    optionally each eye's glint [px] (NaN where none was found; None: not recorded)."""

    t_s: FloatArray  # (n,)
    left_xy_px: FloatArray  # (n, 2)
    right_xy_px: FloatArray  # (n, 2)
    target_xyz_cm: FloatArray  # (n, 3)
    left_cr_px: FloatArray | None = None  # (n, 2)
    right_cr_px: FloatArray | None = None  # (n, 2)
    # The head's pose per row (``HeadPoseSample``: a point near the eyes [cm] and a unit
    # quaternion w, x, y, z), NaN where not tracked; None: no head pose source.
    head_xyz_cm: FloatArray | None = None  # (n, 3)
    head_q_wxyz: FloatArray | None = None  # (n, 4)

    def __post_init__(self) -> None:
        n = np.asarray(self.t_s).shape[0]
        shapes = {
            "t_s": (np.asarray(self.t_s).shape, (n,)),
            "left_xy_px": (np.asarray(self.left_xy_px).shape, (n, 2)),
            "right_xy_px": (np.asarray(self.right_xy_px).shape, (n, 2)),
            "target_xyz_cm": (np.asarray(self.target_xyz_cm).shape, (n, 3)),
        }
        if (self.left_cr_px is None) != (self.right_cr_px is None):
            raise CalibrationError("glints must be given for both eyes or for neither")
        if self.left_cr_px is not None and self.right_cr_px is not None:
            shapes["left_cr_px"] = (np.asarray(self.left_cr_px).shape, (n, 2))
            shapes["right_cr_px"] = (np.asarray(self.right_cr_px).shape, (n, 2))
        if (self.head_xyz_cm is None) != (self.head_q_wxyz is None):
            raise CalibrationError("a head pose needs both its position and its orientation")
        if self.head_xyz_cm is not None and self.head_q_wxyz is not None:
            shapes["head_xyz_cm"] = (np.asarray(self.head_xyz_cm).shape, (n, 3))
            shapes["head_q_wxyz"] = (np.asarray(self.head_q_wxyz).shape, (n, 4))
        for name, (got, want) in shapes.items():
            if got != want:
                raise CalibrationError(f"{name} has shape {got}, expected {want}")

    def __len__(self) -> int:
        return int(np.asarray(self.t_s).shape[0])


def _report(progress: ProgressCallback | None, stage: str, fraction: float) -> None:
    if progress is not None:
        progress(stage, float(min(max(fraction, 0.0), 1.0)))


def _valid_rows(left: FloatArray, right: FloatArray) -> NDArray[np.bool_]:
    return np.all(np.isfinite(left), axis=1) & np.all(np.isfinite(right), axis=1)


# -- the GP model -----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _GPParts:
    features: FeatureMap
    basis: str
    transform: OutputTransform
    coef: FloatArray  # (p, 3) parametric mean in model coordinates
    z_train: FloatArray  # (n, 4)
    residual: FloatArray  # (n, 3) model-coordinate residual of the mean (the GP targets)
    hps: tuple[GPHyperparameters, ...] | None  # None: no GP, the mean only
    resid_sd: FloatArray  # (3,) model-coordinate rms residual, the sd when there is no GP
    cover: FloatArray | None = None  # (c, 4) inputs where the live path must match the exact one
    input_offset_px: FloatArray | None = None  # (2,) subtracted from both pupils (head drift reference)
    # (3,) model-coordinate variance the head drift adds (where the head will be is unknown)
    drift_var: FloatArray | None = None


class GPCalibration:
    """Paper 000's GP calibration built for the physics (see the module docstring)."""

    method = GP_METHOD

    def __init__(
        self, parts: _GPParts, info: dict[str, Any], *, low_rank_max: int = 256, low_rank_tol: float = 1e-3
    ) -> None:
        self._p = parts
        self.info = info
        self._low_rank_max = low_rank_max
        self._low_rank_tol = low_rank_tol
        self.gps: tuple[ExactGP, ...] = ()
        self.low_rank: tuple[LowRankPredictor, ...] = ()
        self._stacked: StackedPredictor | None = None
        if parts.hps is not None:
            with _blas_single_thread():
                self.gps = tuple(ExactGP(parts.z_train, parts.residual[:, j], parts.hps[j]) for j in range(3))
                cover = parts.cover if parts.cover is not None else cover_points(parts.z_train)
                self.low_rank = tuple(
                    LowRankPredictor.from_exact(g, low_rank_max, low_rank_tol, cover) for g in self.gps
                )
            self._stacked = StackedPredictor(list(self.low_rank))
        # The live path's constants, flattened for a few small NumPy calls per sample.
        f = parts.features
        self._vv_mean = f.vv.mean.copy()
        self._vv_inv = 1.0 / f.vv.scale
        self._l_mean, self._l_inv = f.left.mean.copy(), 1.0 / f.left.scale
        self._r_mean, self._r_inv = f.right.mean.copy(), 1.0 / f.right.scale
        self._coef_t = np.ascontiguousarray(parts.coef.T)
        self._offset = (
            np.zeros(2)
            if parts.input_offset_px is None
            else np.asarray(parts.input_offset_px, dtype=np.float64)
        )
        self._offset_xy = (float(self._offset[0]), float(self._offset[1]))
        self._drift_var = None if parts.drift_var is None else np.asarray(parts.drift_var, dtype=np.float64)
        self._box_lo, self._box_hi, self._extrap_cm = _extrapolation_box(parts)
        # The live path's copy as (lo, hi) float pairs per input: a few comparisons per sample.
        self._box_pairs = tuple((float(a), float(b)) for a, b in zip(self._box_lo, self._box_hi, strict=True))

    # -- read-only views -------------------------------------------------------------------
    @property
    def transform(self) -> OutputTransform:
        return self._p.transform

    @property
    def features(self) -> FeatureMap:
        return self._p.features

    @property
    def hyperparameters(self) -> tuple[GPHyperparameters, ...] | None:
        return self._p.hps

    def z(self, left_xy_px: FloatArray, right_xy_px: FloatArray) -> FloatArray:
        """The GP's standardised version/vergence inputs for these pupils."""
        return self._p.features.z(left_xy_px, right_xy_px)

    def mean_function(self, left_xy_px: FloatArray, right_xy_px: FloatArray) -> FloatArray:
        """The parametric mean in model coordinates (n, 3)."""
        return self._p.features.design(self._p.basis, left_xy_px, right_xy_px) @ self._p.coef

    # -- prediction ------------------------------------------------------------------------
    def predict(
        self, left_xy_px: FloatArray, right_xy_px: FloatArray, *, exact: bool | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Mean and sd (n, 3) [cm]; NaN rows where a pupil is missing.

        ``exact=None`` (files, evaluation): the exact posterior mean (O(n) per row) with the
        low-rank sd (O(m^2) per row; the exact sd costs O(n^2) per row, minutes for a long
        file, and differs by < 0.01 cm at the 99th percentile in the benchmark).
        ``exact=True``: exact mean and sd. ``exact=False``: the live path's low-rank mean
        and sd (what ``predict_one`` returns).
        """
        left = np.atleast_2d(np.asarray(left_xy_px, dtype=np.float64)) - self._offset
        right = np.atleast_2d(np.asarray(right_xy_px, dtype=np.float64)) - self._offset
        n = left.shape[0]
        mean = np.full((n, 3), np.nan)
        sd = np.full((n, 3), np.nan)
        ok = _valid_rows(left, right)
        if not ok.any():
            return mean, sd
        lo, ro = left[ok], right[ok]
        z = self._p.features.z(lo, ro)
        t = self._p.features.design(self._p.basis, lo, ro, z) @ self._p.coef
        sd_t = np.broadcast_to(self._p.resid_sd, t.shape).copy()
        if self.gps:
            for j in range(3):
                if exact is True:
                    m, s = self.gps[j].predict(z)
                elif exact is None:
                    m = self.gps[j].predict_mean(z)
                    _, s = self.low_rank[j].predict(z)
                else:
                    m, s = self.low_rank[j].predict(z)
                t[:, j] += m
                sd_t[:, j] = s
        if self._drift_var is not None:
            sd_t = np.sqrt(sd_t**2 + self._drift_var)
        mean[ok] = self._p.transform.inverse(t)
        sd_xyz = self._p.transform.inverse_sd(t, sd_t)
        beyond = _beyond_box(z, self._box_lo, self._box_hi)
        if np.any(beyond > 0):
            sd_xyz = np.sqrt(sd_xyz**2 + (beyond[:, None] * self._extrap_cm[None, :]) ** 2)
        sd[ok] = sd_xyz
        return mean, sd

    def predict_one(self, sample: BinocularSample) -> GazePoint | None:
        """Live path: the low-rank posterior, tens of microseconds per sample."""
        if not sample.both_valid:
            return None
        return self.predict_xy(
            sample.t_s, sample.left.x_px, sample.left.y_px, sample.right.x_px, sample.right.y_px
        )

    def predict_xy(self, t_s: float, left_x: float, left_y: float, right_x: float, right_y: float) -> GazePoint | None:
        """``predict_one`` on plain pupil coordinates [px] (None where one is not finite)."""
        ox, oy = self._offset_xy
        lx, ly = left_x - ox, left_y - oy
        rx, ry = right_x - ox, right_y - oy
        if not (math.isfinite(lx) and math.isfinite(ly) and math.isfinite(rx) and math.isfinite(ry)):
            return None
        # Plain floats for the tiny feature vector: cheaper than a dozen NumPy calls.
        vm, vi = self._vv_mean, self._vv_inv
        z0 = ((lx + rx) * 0.5 - vm[0]) * vi[0]
        z1 = ((ly + ry) * 0.5 - vm[1]) * vi[1]
        z2 = ((lx - rx) - vm[2]) * vi[2]
        z3 = ((ly - ry) - vm[3]) * vi[3]
        basis = self._p.basis
        if basis == "linear":
            row = [1.0, z0, z1, z2, z3]
        elif basis == "quadratic_hv":
            row = [1.0, z0, z1, z2, z3, z0 * z0, z0 * z1, z0 * z2, z1 * z1, z1 * z2, z2 * z2]
        elif basis == "quadratic":
            row = [
                1.0,
                z0,
                z1,
                z2,
                z3,
                z0 * z0,
                z0 * z1,
                z0 * z2,
                z0 * z3,
                z1 * z1,
                z1 * z2,
                z1 * z3,
                z2 * z2,
                z2 * z3,
                z3 * z3,
            ]
        else:
            a0 = (lx - self._l_mean[0]) * self._l_inv[0]
            a1 = (ly - self._l_mean[1]) * self._l_inv[1]
            b0 = (rx - self._r_mean[0]) * self._r_inv[0]
            b1 = (ry - self._r_mean[1]) * self._r_inv[1]
            row = [1.0, z0, z1, z2, z3, a0 * a0, a0 * a1, a1 * a1, b0 * b0, b0 * b1, b1 * b1]
        t = self._coef_t @ np.array(row)
        if self._stacked is not None:
            m, sd_t = self._stacked.predict_one(np.array((z0, z1, z2, z3)))
            t = t + m
        else:
            sd_t = self._p.resid_sd
        if self._drift_var is not None:
            sd_t = np.sqrt(sd_t * sd_t + self._drift_var)
        tr = self._p.transform
        if tr.kind == "raw":
            xyz = t
            sd = sd_t
        else:
            d = 1.0 / t[2]
            b1, b2, ax = tr.axes
            ray = ax + t[0] * b1 + t[1] * b2
            xyz = tr.eye_cm + d * ray
            # Delta method, as OutputTransform.inverse_sd.
            var = (d * sd_t[0] * b1) ** 2 + (d * sd_t[1] * b2) ** 2 + (d * d * sd_t[2] * ray) ** 2
            sd = np.sqrt(var)
        d2 = 0.0
        for zi, (a, b) in zip((z0, z1, z2, z3), self._box_pairs, strict=True):
            e = a - zi if zi < a else zi - b if zi > b else 0.0
            d2 += e * e
        if d2 > 0.0:  # beyond what the calibration saw: the uncertainty grows with the distance
            d = math.sqrt(d2)
            sd = np.sqrt(sd * sd + (d * self._extrap_cm) ** 2)
        return GazePoint(
            t_s,
            Vec3(float(xyz[0]), float(xyz[1]), float(xyz[2])),
            Vec3(float(sd[0]), float(sd[1]), float(sd[2])),
        )

    # -- storage ---------------------------------------------------------------------------
    def to_bytes(self) -> bytes:
        p = self._p
        arrays: dict[str, NDArray[Any]] = {
            **p.features.to_arrays(),
            "coef": p.coef,
            "z_train": p.z_train,
            "residual": p.residual,
            "resid_sd": p.resid_sd,
            "eye_cm": p.transform.eye_cm,
            "axes": p.transform.axes,
        }
        if p.cover is not None:
            arrays["cover"] = p.cover
        if p.input_offset_px is not None:
            arrays["input_offset_px"] = p.input_offset_px
        if p.drift_var is not None:
            arrays["drift_var"] = p.drift_var
        meta = {
            "method": GP_METHOD,
            "basis": p.basis,
            "transform": p.transform.kind,
            "hyperparameters": [h.to_dict() for h in p.hps] if p.hps is not None else None,
            "low_rank": {"max_rank": self._low_rank_max, "tol": self._low_rank_tol},
            "info": self.info,
        }
        return storage.pack(meta, arrays)

    @staticmethod
    def from_bytes(data: bytes) -> GPCalibration:
        meta, arrays = storage.unpack(data, (GP_METHOD,))
        return GPCalibration._from_unpacked(meta, arrays)

    @staticmethod
    def _from_unpacked(meta: dict[str, Any], arrays: dict[str, NDArray[Any]]) -> GPCalibration:
        try:
            basis = str(meta["basis"])
            kind = str(meta["transform"])
            features = FeatureMap.from_arrays(
                {
                    k: storage.require(arrays, k, (4,) if k.startswith("vv") else (2,))
                    for k in ("vv_mean", "vv_scale", "left_mean", "left_scale", "right_mean", "right_scale")
                }
            )
            if basis not in BASIS_NAMES or kind not in ("raw", "projective"):
                raise CalibrationError(
                    f"unknown basis {basis!r} or transform {kind!r} in the calibration file"
                )
            coef = storage.require(arrays, "coef", (None, 3))
            z_train = storage.require(arrays, "z_train", (None, 4))
            residual = storage.require(arrays, "residual", (z_train.shape[0], 3))
            resid_sd = storage.require(arrays, "resid_sd", (3,))
            transform = OutputTransform(
                kind, storage.require(arrays, "eye_cm", (3,)), storage.require(arrays, "axes", (3, 3))
            )
            hp_meta = meta.get("hyperparameters")
            hps = None if hp_meta is None else tuple(GPHyperparameters.from_dict(h) for h in hp_meta)
            if hps is not None and (len(hps) != 3 or any(h.length_scales.shape != (4,) for h in hps)):
                raise CalibrationError("the calibration file's GP hyperparameters have the wrong shape")
            lr = meta.get("low_rank", {})
            info = meta.get("info", {})
            cover = storage.require(arrays, "cover", (None, 4)) if "cover" in arrays else None
            offset = storage.require(arrays, "input_offset_px", (2,)) if "input_offset_px" in arrays else None
            dvar = storage.require(arrays, "drift_var", (3,)) if "drift_var" in arrays else None
            parts = _GPParts(
                features, basis, transform, coef, z_train, residual, hps, resid_sd, cover, offset, dvar
            )
            expected_cols = features.design(basis, np.zeros((1, 2)), np.zeros((1, 2))).shape[1]
            if coef.shape[0] != expected_cols:
                raise CalibrationError("the calibration file's mean coefficients do not match its basis")
            return GPCalibration(
                parts,
                info if isinstance(info, dict) else {},
                low_rank_max=int(lr.get("max_rank", 256)),
                low_rank_tol=float(lr.get("tol", 1e-3)),
            )
        except CalibrationError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise CalibrationError(
                f"the calibration file's metadata is incomplete or corrupt ({exc!r}); fit a new one"
            ) from exc


# The calibrated box of GP inputs is widened by this share of its size per side before a
# prediction counts as an extrapolation (the training points are a path, not a filled box).
_BOX_MARGIN = 0.05
# Growth of the sd beyond the box, per standardised input unit, when it cannot be measured
# from the training points (the per-eye basis needs the pupils, which are not stored) [cm]:
# the order of the work volume's size (~40 cm) over the inputs' spread (~4 sd).
_DEFAULT_EXTRAPOLATION_CM = 10.0


def _extrapolation_box(parts: _GPParts) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The calibrated box of GP inputs (widened) and how fast the sd grows beyond it [cm per
    standardised input unit, per output axis].

    Paper 000's GP says how well the data cover a point only through its kernel, whose
    predictive sd saturates at the prior level far from the data while the parametric mean
    keeps extrapolating: depth from near-parallel vergence blew up to 215 cm with a 31 cm sd,
    and 6.8 cm off with a 0.5 cm sd (issue 14). Outside the box the sd therefore also grows
    linearly with the distance, at the calibration's own rate: the span of its targets per
    span of its inputs. That rate is the mean function's typical slope, so an estimate
    extrapolated by d input units may be off by about d times it.
    """
    z = np.asarray(parts.z_train, dtype=np.float64)
    lo, hi = z.min(axis=0), z.max(axis=0)
    width = np.maximum(hi - lo, 1e-9)
    pad = _BOX_MARGIN * width
    rate = np.full(3, _DEFAULT_EXTRAPOLATION_CM)
    if parts.basis != "per_eye" and z.shape[0] >= 2:
        dummy = np.zeros((z.shape[0], 2))
        t = parts.features.design(parts.basis, dummy, dummy, z) @ parts.coef + parts.residual
        xyz = parts.transform.inverse(t)
        span = np.nanmax(xyz, axis=0) - np.nanmin(xyz, axis=0)
        if np.all(np.isfinite(span)) and np.all(span > 0):
            rate = span / float(np.mean(width))
    return lo - pad, hi + pad, np.asarray(rate, dtype=np.float64)


def _beyond_box(z: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Euclidean distance of each row of ``z`` from the box [lo, hi] (0 inside)."""
    excess = np.maximum(lo - z, 0.0) + np.maximum(z - hi, 0.0)
    return np.asarray(np.sqrt(np.sum(excess * excess, axis=1)), dtype=np.float64)


class Recentred:
    """A calibration with a head-drift correction: both pupils shifted by ``offset_px``.

    Pupil-only tracking cannot tell a head translation from an eye rotation: a translation
    of 0.1 mm moves *both* pupils by about 1 px in the image, which the calibration reads
    as 0.5 deg of gaze (STACK-NOTES; ``sim/PARTICIPANT.md``). A fixation on a known point
    (the arm holds the marker or gripper still; the system knows where) measures the
    common shift; ``estimate_pupil_offset`` finds it and this wrapper subtracts it.
    """

    def __init__(self, model: GPCalibration | PolynomialCalibration, offset_px: FloatArray) -> None:
        self.model = model
        self.offset_px = np.asarray(offset_px, dtype=np.float64).reshape(2)
        self.method = model.method
        self.info = {**model.info, "recentre_offset_px": [float(v) for v in self.offset_px]}

    def predict(
        self, left_xy_px: FloatArray, right_xy_px: FloatArray
    ) -> tuple[FloatArray, FloatArray | None]:
        return self.model.predict(
            np.asarray(left_xy_px) - self.offset_px, np.asarray(right_xy_px) - self.offset_px
        )

    def predict_one(self, sample: BinocularSample) -> GazePoint | None:
        dx, dy = float(self.offset_px[0]), float(self.offset_px[1])
        left = PupilObs(
            sample.left.x_px - dx,
            sample.left.y_px - dy,
            sample.left.valid,
            sample.left.confidence,
            sample.left.diameter_px,
        )
        right = PupilObs(
            sample.right.x_px - dx,
            sample.right.y_px - dy,
            sample.right.valid,
            sample.right.confidence,
            sample.right.diameter_px,
        )
        return self.model.predict_one(BinocularSample(sample.t_s, left, right))

    def to_bytes(self) -> bytes:
        raise CalibrationError(
            "a re-centred calibration is a session state, not a stored calibration; store the base model"
        )


def estimate_pupil_offset(
    model: GPCalibration | PolynomialCalibration,
    left_xy_px: FloatArray,
    right_xy_px: FloatArray,
    target_xyz_cm: FloatArray,
    *,
    iterations: int = 5,
) -> FloatArray:
    """The common pupil shift [px] (x, y) that best explains fixations on known targets:
    Gauss-Newton on the median prediction error of each target's samples."""
    left = np.asarray(left_xy_px, dtype=np.float64)
    right = np.asarray(right_xy_px, dtype=np.float64)
    target = np.atleast_2d(np.asarray(target_xyz_cm, dtype=np.float64))
    ok = _valid_rows(left, right)
    if target.shape[0] == 1:
        target = np.repeat(target, left.shape[0], axis=0)
    if ok.sum() < 5:
        raise CalibrationError("need at least 5 samples with both pupils to re-centre")
    left, right, target = left[ok], right[ok], target[ok]
    delta = np.zeros(2)

    def err(d: FloatArray) -> FloatArray:
        m, _ = model.predict(left - d, right - d)
        return np.asarray(np.median(m - target, axis=0))

    h = 0.1
    for _ in range(iterations):
        e0 = err(delta)
        jac = np.column_stack([(err(delta + h * np.eye(2)[k]) - e0) / h for k in range(2)])
        step, *_ = np.linalg.lstsq(jac, -e0, rcond=None)
        delta = delta + step
        if np.linalg.norm(step) < 1e-3:
            break
    return delta


# What a calibration takes as input: the pupil centres alone, with each eye's glint, or with
# the head's pose (``backend.calibration.head``).
INPUT_KINDS = ("pupil", "pupil+cr", "pupil+head")
# Share of the rows with both pupils that must also have both glints for "auto" to use them.
_AUTO_GLINT_SHARE = 0.5


class GlintCorrected:
    """A calibration fitted on pupils with the glint-measured head shift taken out
    (``backend.calibration.glints``). The base model is an ordinary pupil calibration; this
    wrapper applies the same correction before it, in files and live."""

    inputs = "pupil+cr"

    def __init__(self, model: GPCalibration | PolynomialCalibration, correction: GlintHeadCorrection) -> None:
        self.model = model
        self.correction = correction
        self.method = model.method
        self.info = model.info
        self.info["inputs"] = self.inputs
        self._live = correction.live()

    def predict(
        self,
        left_xy_px: FloatArray,
        right_xy_px: FloatArray,
        *,
        t_s: FloatArray | None = None,
        left_cr_px: FloatArray | None = None,
        right_cr_px: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray | None]:
        """Mean and sd (n, 3) [cm] for rows in time order with both eyes' glints."""
        if t_s is None or left_cr_px is None or right_cr_px is None:
            raise CalibrationError(
                "this calibration was fitted with glints: give each eye's glint "
                "(left_cr_x_px, left_cr_y_px, right_cr_x_px, right_cr_y_px) and the time stamps"
            )
        left, right = self.correction.correct(t_s, left_xy_px, right_xy_px, left_cr_px, right_cr_px)
        return self.model.predict(left, right)

    def predict_one(self, sample: BinocularSample) -> GazePoint | None:
        t = sample.t_s
        left, right = sample.left, sample.right
        # Each eye's head estimate takes every frame of that eye, as in files, whether or not
        # the other eye was seen in it.
        lhx, lhy = self._live.shift(0, t, left.x_px, left.y_px, left.cr_x_px, left.cr_y_px)
        rhx, rhy = self._live.shift(1, t, right.x_px, right.y_px, right.cr_x_px, right.cr_y_px)
        if not sample.both_valid:
            return None
        if isinstance(self.model, GPCalibration):  # plain floats: no objects on the hot path
            return self.model.predict_xy(t, left.x_px - lhx, left.y_px - lhy, right.x_px - rhx, right.y_px - rhy)
        return self.model.predict_one(
            BinocularSample(
                t, PupilObs(left.x_px - lhx, left.y_px - lhy, True), PupilObs(right.x_px - rhx, right.y_px - rhy, True)
            )
        )

    @property
    def head_shift_px(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The live head-shift estimate per eye [px]."""
        return self._live.head_shift_px

    def to_bytes(self) -> bytes:
        meta, arrays = storage.unpack(self.model.to_bytes())
        meta["inputs"] = self.inputs
        meta["cr_time_constant_s"] = self.correction.time_constant_s
        return storage.pack(meta, {**arrays, **self.correction.to_arrays()})


class HeadCorrected:
    """A calibration fitted on pupils as seen with the head at its reference pose, the measured
    head pose taken out by each eye's camera geometry (``backend.calibration.head``); its answer
    is moved back with the eyes to where the head is, and its sd grows where the eyes are beyond
    what the calibration saw."""

    inputs = "pupil+head"

    def __init__(self, model: GPCalibration | PolynomialCalibration, correction: HeadCorrection) -> None:
        self.model = model
        self.correction = correction
        self.method = model.method
        self.info = model.info
        self.info["inputs"] = self.inputs
        self.info["head_geometry_rms_px"] = [correction.left.rms_px, correction.right.rms_px]
        self._live = LiveHeadCorrection(correction)

    def predict(
        self,
        left_xy_px: FloatArray,
        right_xy_px: FloatArray,
        *,
        head_xyz_cm: FloatArray | None = None,
        head_q_wxyz: FloatArray | None = None,
        **_: Any,
    ) -> tuple[FloatArray, FloatArray | None]:
        """Mean and sd (n, 3) [cm]; NaN rows where a pupil or the head pose is missing."""
        if head_xyz_cm is None or head_q_wxyz is None:
            raise CalibrationError(
                "this calibration was fitted with the head pose: give it "
                "(head_x_cm, head_y_cm, head_z_cm, head_qw, head_qx, head_qy, head_qz)"
            )
        left = np.asarray(left_xy_px, dtype=np.float64)
        right = np.asarray(right_xy_px, dtype=np.float64)
        hx = np.asarray(head_xyz_cm, dtype=np.float64)
        hq = np.asarray(head_q_wxyz, dtype=np.float64)
        n = left.shape[0]
        mean = np.full((n, 3), np.nan)
        sd = np.full((n, 3), np.nan)
        ok = _valid_rows(left, right) & np.all(np.isfinite(hx), axis=1) & np.all(np.isfinite(hq), axis=1)
        if not ok.any():
            return mean, sd
        rot = quaternions_to_matrices(hq[ok])
        lr, rr = self.correction.to_reference(left[ok], right[ok], hx[ok], rot)
        m0, s0 = self.model.predict(lr, rr)
        good = np.all(np.isfinite(m0), axis=1)
        moved = np.full_like(m0, np.nan)
        moved[good] = self.correction.move_point(m0[good], hx[ok][good], rot[good], to_reference=False)
        mean[ok] = moved
        base_sd = s0 if s0 is not None else np.zeros_like(m0)
        extra = SD_PER_EXCESS_CM * self.correction.excess_cm(hx[ok], rot)
        sd[ok] = np.sqrt(base_sd**2 + extra[:, None] ** 2)
        return mean, sd

    def predict_one(self, sample: BinocularSample) -> GazePoint | None:
        pose = sample.head_pose
        if not sample.both_valid or pose is None or not pose.valid:
            return None
        if isinstance(self.model, GPCalibration):  # plain floats on the hot path, as ``predict``
            live = self._live
            centres = live.centres(pose.position_cm, rotation_from_quat_wxyz(pose.orientation_wxyz))
            lx, ly = live.to_reference(0, sample.left.x_px, sample.left.y_px, centres[0])
            rx, ry = live.to_reference(1, sample.right.x_px, sample.right.y_px, centres[1])
            g = self.model.predict_xy(sample.t_s, lx, ly, rx, ry)
            if g is None:
                return None
            extra = SD_PER_EXCESS_CM * live.excess_cm(centres)
            sd = g.sd_cm if extra == 0.0 else Vec3(*(math.sqrt(v * v + extra * extra) for v in g.sd_cm))
            return GazePoint(g.t_s, Vec3(*live.move_point(g.xyz_cm, centres)), sd)
        m, s = self.predict(
            np.array([[sample.left.x_px, sample.left.y_px]]),
            np.array([[sample.right.x_px, sample.right.y_px]]),
            head_xyz_cm=np.array([pose.position_cm], dtype=np.float64),
            head_q_wxyz=np.array([pose.orientation_wxyz], dtype=np.float64),
        )
        if not np.all(np.isfinite(m[0])):
            return None
        assert s is not None
        return GazePoint(sample.t_s, Vec3(*(float(v) for v in m[0])), Vec3(*(float(v) for v in s[0])))

    def to_bytes(self) -> bytes:
        meta, arrays = storage.unpack(self.model.to_bytes())
        meta["inputs"] = self.inputs
        return storage.pack(meta, {**arrays, **self.correction.to_arrays()})


InputCorrection = GlintHeadCorrection | HeadCorrection


# The head geometry (``backend.calibration.head``) is learnt from the head's own movement during
# the calibration: a head held in a chin rest (tenths of a mm) leaves the camera's distance and
# the eye centres nearly free, and a head that then moves by a centimetre is mis-placed by tens
# of cm (bench_head). "auto" uses the head pose only when the head's position spanned this much
# (5th to 95th percentile, on its widest axis).
HEAD_SPAN_TO_LEARN_CM = 0.5


def head_span_cm(head_xyz_cm: FloatArray) -> float:
    """How far the head's position ranged [cm]: 5th to 95th percentile on its widest axis."""
    lo, hi = np.percentile(head_xyz_cm, [5.0, 95.0], axis=0)
    return float(np.max(hi - lo))


def _marker_lag_s(t: FloatArray, left: FloatArray, right: FloatArray, target: FloatArray) -> float:
    """The target stream's lag behind the pupils [s] (0 where it cannot be told)."""
    try:
        est = estimate_lag(t, left, right, t, target)
    except CalibrationError as exc:
        log.info("head geometry: lag not estimated (%s)", exc)
        return 0.0
    return float(est.lag_s) if est.reliable else 0.0


def _shifted(t: FloatArray, target: FloatArray, lag_s: float) -> FloatArray:
    """The target stream read ``lag_s`` later (NaN beyond its end)."""
    return np.column_stack([np.interp(t + lag_s, t, target[:, k], left=np.nan, right=np.nan) for k in range(3)])


def _fit_head(data: CalibrationData, hx: FloatArray, hq: FloatArray) -> tuple[HeadCorrection, FloatArray]:
    """The head geometry and each row's target where the eyes looked at that moment.

    The geometry pairs a pupil with the head pose and the target of one instant, so the marker
    stream's lag (0.3 s of motion-capture latency along a moving path would bend the fit) is
    taken out first. With a free head the lag found on raw pupils is poor (the head's movement
    hides the pursuit), so it is found again on the pupils the first geometry corrected, and
    the geometry refitted on the better alignment."""
    t = np.asarray(data.t_s, dtype=np.float64)
    left, right = np.asarray(data.left_xy_px), np.asarray(data.right_xy_px)
    target = np.asarray(data.target_xyz_cm, dtype=np.float64)
    lag = _marker_lag_s(t, left, right, target)
    shifted = _shifted(t, target, lag)
    head = HeadCorrection.fit(left, right, hx, hq, shifted)
    ok = _valid_rows(left, right) & np.all(np.isfinite(hx), axis=1) & np.all(np.isfinite(hq), axis=1)
    cl = np.full_like(left, np.nan)
    cr = np.full_like(right, np.nan)
    cl[ok], cr[ok] = head.to_reference(left[ok], right[ok], hx[ok], quaternions_to_matrices(hq[ok]))
    more = _marker_lag_s(t, cl, cr, np.where(np.isfinite(shifted), shifted, target))
    if abs(more) > 0.005:
        lag += more
        shifted = _shifted(t, target, lag)
        head = HeadCorrection.fit(left, right, hx, hq, shifted)
    log.info("head geometry fitted with the target %.0f ms later", lag * 1000)
    return head, shifted


def _head_rows(
    data: CalibrationData, hx: FloatArray, hq: FloatArray, tracked: NDArray[np.bool_]
) -> tuple[CalibrationData, HeadCorrection]:
    """The rows of a head-pose calibration: pupils re-projected to the reference head and each
    target moved there with the eyes. Rows are kept where the target is known (the shifted marker
    stream ends early); pupils count only with a head pose, and the target moves with the pose
    interpolated over short tracking gaps (the marker stream must stay continuous for the lag
    and point selection that follow)."""
    head, target = _fit_head(data, hx, hq)
    left, right = np.asarray(data.left_xy_px), np.asarray(data.right_xy_px)
    keep = np.all(np.isfinite(target), axis=1)
    t = np.asarray(data.t_s, dtype=np.float64)
    posed = np.all(np.isfinite(hx), axis=1) & np.all(np.isfinite(hq), axis=1)
    fx = np.column_stack([np.interp(t, t[posed], hx[posed, k]) for k in range(3)])
    fq = np.column_stack([np.interp(t, t[posed], hq[posed, k]) for k in range(4)])
    rot = quaternions_to_matrices(fq[keep])
    ref_target = head.move_point(target[keep], fx[keep], rot, to_reference=True)
    cl = np.full((int(keep.sum()), 2), np.nan)
    cr = np.full((int(keep.sum()), 2), np.nan)
    rows = tracked[keep]
    cl[rows], cr[rows] = head.to_reference(left[keep][rows], right[keep][rows], fx[keep][rows], rot[rows])
    return CalibrationData(t[keep], cl, cr, ref_target), head


def with_inputs(
    data: CalibrationData, inputs: str = "auto"
) -> tuple[CalibrationData, InputCorrection | None]:
    """The rows a pupil model is fitted on, and the correction that made them (None for pupils
    alone). ``inputs``: "pupil", "pupil+cr", "pupil+head", or "auto": the head pose where at
    least half of the rows with both pupils have one and the head moved enough to learn its
    geometry from (``HEAD_SPAN_TO_LEARN_CM``), else glints where half the rows have both,
    else pupils alone."""
    if inputs not in (*INPUT_KINDS, "auto"):
        raise CalibrationError(f"inputs must be one of {', '.join((*INPUT_KINDS, 'auto'))}, got {inputs!r}")
    if inputs == "pupil":
        return data, None
    left, right = np.asarray(data.left_xy_px), np.asarray(data.right_xy_px)
    pupils = _valid_rows(left, right)
    enough = _AUTO_GLINT_SHARE * max(int(pupils.sum()), 1)
    if inputs in ("pupil+head", "auto") and (data.head_xyz_cm is None or data.head_q_wxyz is None):
        if inputs == "pupil+head":
            raise CalibrationError(
                "the head pose was asked for, but the recording has none: choose a head pose source "
                "on the Devices page and calibrate again, or calibrate without it"
            )
    elif inputs in ("pupil+head", "auto"):
        hx, hq = np.asarray(data.head_xyz_cm, dtype=np.float64), np.asarray(data.head_q_wxyz, dtype=np.float64)
        tracked = pupils & np.all(np.isfinite(hx), axis=1) & np.all(np.isfinite(hq), axis=1)
        span_cm = head_span_cm(hx[tracked]) if tracked.any() else 0.0
        if inputs == "pupil+head" or (tracked.sum() >= enough and span_cm >= HEAD_SPAN_TO_LEARN_CM):
            return _head_rows(data, hx, hq, tracked)
        if tracked.sum() >= enough:
            log.info(
                "head pose: the head moved only %.2f cm during the calibration, too little to learn its "
                "geometry from (%.1f cm needed); not used", span_cm, HEAD_SPAN_TO_LEARN_CM
            )
        else:
            log.info("head pose in %d of %d rows with both pupils: not used", tracked.sum(), pupils.sum())
    has = data.left_cr_px is not None and data.right_cr_px is not None
    if not has:
        if inputs == "pupil+cr":
            raise CalibrationError("glints were asked for, but the recording has none: calibrate on pupils alone")
        return data, None
    assert data.left_cr_px is not None and data.right_cr_px is not None
    lcr, rcr = np.asarray(data.left_cr_px), np.asarray(data.right_cr_px)
    glints = pupils & _valid_rows(lcr, rcr)
    if inputs == "auto" and glints.sum() < enough:
        log.info("glints in %d of %d rows with both pupils: calibrating on pupils alone", glints.sum(), pupils.sum())
        return data, None
    correction = GlintHeadCorrection.fit(left, right, lcr, rcr)
    gl, gr = correction.correct(np.asarray(data.t_s), left, right, lcr, rcr)
    return CalibrationData(data.t_s, gl, gr, data.target_xyz_cm), correction


def with_correction(
    model: GPCalibration | PolynomialCalibration, correction: InputCorrection | None
) -> GPCalibration | PolynomialCalibration | GlintCorrected | HeadCorrected:
    """The model to store and use: the fitted pupil model behind the correction its rows had."""
    if correction is None:
        return model
    if isinstance(correction, HeadCorrection):
        return HeadCorrected(model, correction)
    return GlintCorrected(model, correction)


def load_model(data: bytes) -> GPCalibration | PolynomialCalibration | GlintCorrected | HeadCorrected:
    """A model from ``to_bytes`` output; ``CalibrationError`` on a corrupt or foreign file."""
    meta, arrays = storage.unpack(data, METHODS)
    base: GPCalibration | PolynomialCalibration = (
        GPCalibration._from_unpacked(meta, arrays)
        if meta["method"] == GP_METHOD
        else PolynomialCalibration._from_unpacked(meta, arrays)
    )
    inputs = meta.get("inputs", "pupil")
    if inputs == "pupil":
        return base
    if inputs == "pupil+head":
        return HeadCorrected(
            base,
            HeadCorrection.from_arrays(
                storage.require(arrays, "head_eye_left", (GEOMETRY_SIZE,)),
                storage.require(arrays, "head_eye_right", (GEOMETRY_SIZE,)),
                storage.require(arrays, "head_ref_xyz", (3,)),
                storage.require(arrays, "head_ref_rot", (3, 3)),
                storage.require(arrays, "head_seen", (2, 2, 3)),
            ),
        )
    if inputs != "pupil+cr":
        raise CalibrationError(f"the calibration file's inputs {inputs!r} are not known to this version; fit a new one")
    correction = GlintHeadCorrection(
        storage.require(arrays, "cr_coef_left", (6, 2)),
        storage.require(arrays, "cr_coef_right", (6, 2)),
        storage.require(arrays, "cr_box_left", (2, 2)),
        storage.require(arrays, "cr_box_right", (2, 2)),
        float(meta.get("cr_time_constant_s", DEFAULT_TIME_CONSTANT_S)),
    )
    return GlintCorrected(base, correction)


# -- fitting ----------------------------------------------------------------------------------


def manifold_cover(
    z: FloatArray, target_cm: FloatArray, per_axis: int = 6, margin: float = 0.1
) -> FloatArray:
    """GP inputs for a grid of targets over the calibration's bounding box (widened by
    ``margin``), through a quadratic inverse map target -> z fitted on the points: the
    inputs a participant can produce lie on a 3-D manifold of the 4-D input space, and
    that is where the live path's low-rank posterior must follow the exact one."""
    lo, hi = target_cm.min(axis=0), target_cm.max(axis=0)
    pad = margin * (hi - lo)
    axes = [np.linspace(a - p, b + p, per_axis) for a, b, p in zip(lo, hi, pad, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    scaler = Standardizer.fit(target_cm)
    coef, *_ = np.linalg.lstsq(quadratic_basis(scaler.apply(target_cm)), z, rcond=None)
    return quadratic_basis(scaler.apply(grid)) @ coef


def _column_lag_targets(
    rows: CalibrationData, points: CalibrationPoints, transform: OutputTransform, lag_s: float
) -> tuple[FloatArray, list[float]] | None:
    """Model-coordinate targets of the points with one lag per coordinate (direction
    tangents u, v: version; inverse depth q: vergence), or None when a lag is unreliable."""
    target = np.asarray(rows.target_xyz_cm, dtype=np.float64)
    rel = (target - transform.eye_cm) @ transform.axes.T
    if np.any(rel[:, 2] <= 0):
        return None
    t_rows = transform.forward(target)
    try:
        ests = estimate_column_lags(rows.t_s, rows.left_xy_px, rows.right_xy_px, rows.t_s, t_rows, lag_s)
    except CalibrationError as exc:
        log.debug("per-coordinate lags not estimated (%s)", exc)
        return None
    if not all(e.reliable for e in ests):
        return None
    lags = [float(e.lag_s) for e in ests]
    tm, tv = np.asarray(rows.t_s, dtype=np.float64), t_rows
    out = np.column_stack([np.interp(points.t_s + lags[j], tm, tv[:, j]) for j in range(3)])
    return out, lags


def _head_drift(
    t_s: FloatArray,
    left: FloatArray,
    right: FloatArray,
    t_model: FloatArray,
    w: FloatArray,
    keep: NDArray[np.bool_],
    transform: OutputTransform,
    options: FitOptions,
) -> FloatArray:
    """The common pupil shift h(t) (n, 2) [px] of every point (``backend.calibration.drift``),
    alternating with refits of the parametric mean on the corrected pupils."""
    target_cm = transform.inverse(t_model)
    total = np.zeros((left.shape[0], 2))
    tk = t_s[keep]
    for _ in range(options.drift_iterations):
        lc, rc = left - total, right - total
        fm = FeatureMap.fit(lc[keep], rc[keep])
        coef = weighted_lstsq(fm.design(options.mean_basis, lc[keep], rc[keep]), t_model[keep], w[keep])

        def predict_cm(
            a: FloatArray, b: FloatArray, fm: FeatureMap = fm, coef: FloatArray = coef
        ) -> FloatArray:
            return transform.inverse(fm.design(options.mean_basis, a, b) @ coef)

        res = predict_cm(lc[keep], rc[keep]) - target_cm[keep]
        jac = pupil_shift_jacobian(predict_cm, lc[keep], rc[keep])
        hk = estimate_head_drift(tk, jac, res, bandwidth_s=options.head_drift_bandwidth_s)
        total += np.column_stack([np.interp(t_s, tk, hk[:, j]) for j in range(2)])
    return total - total[keep].mean(axis=0)


def _fit_gp_points(
    points: CalibrationPoints,
    options: FitOptions,
    rng: np.random.Generator,
    progress: ProgressCallback | None,
    rows: CalibrationData | None = None,
    lag_s: float = 0.0,
) -> GPCalibration:
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    n_all = len(points)
    if n_all > options.max_points:
        idx = np.sort(rng.choice(n_all, options.max_points, replace=False))
        points = points.subset(idx)
    left, right, target = points.left_xy_px, points.right_xy_px, points.target_xyz_cm
    features = FeatureMap.fit(left, right)
    z = features.z(left, right)
    design = features.design(options.mean_basis, left, right, z)
    _report(progress, "cleaning", 0.0)
    keep = (
        inlier_mask(design, target, k=options.outlier_k)
        if options.reject_outliers
        else np.ones(len(points), dtype=bool)
    )
    timings["cleaning_s"] = time.perf_counter() - t0
    _report(progress, "geometry", 0.1)
    viewpoint = None
    if options.output == "raw":
        transform = OutputTransform.raw()
    else:
        vdesign = features.design(options.viewpoint_basis, left, right, z)
        viewpoint = estimate_viewpoint(
            z[keep],
            vdesign[keep],
            target[keep],
            rng=rng,
            min_gain=-math.inf if options.output == "projective" else 0.01,
        )
        transform = viewpoint.transform
        if transform.kind == "projective":
            depth = (target - transform.eye_cm) @ transform.axes[2]
            if not np.all(depth > 0.2 * np.median(depth)):
                log.debug("some targets lie (nearly) behind the viewpoint; using the raw frame")
                transform = OutputTransform.raw()
    t_model = transform.forward(target)
    column_lags = None
    if rows is not None and options.per_coordinate_lag and transform.kind == "projective":
        got = _column_lag_targets(rows, points, transform, lag_s)
        if got is not None:
            t_model, column_lags = got
    timings["geometry_s"] = time.perf_counter() - t0 - sum(timings.values())
    w = transform.cm_weights(t_model)
    if options.reject_outliers:
        keep &= inlier_mask(design, t_model, w, k=options.outlier_k)
    offset_ref = np.zeros(2)
    drift_rms = None
    drift_var: FloatArray | None = None
    span = float(points.t_s[-1] - points.t_s[0]) if len(points) else 0.0
    if options.head_drift_bandwidth_s > 0 and span > 4 * options.head_drift_bandwidth_s:
        _report(progress, "head drift", 0.15)
        h = _head_drift(points.t_s, left, right, t_model, w, keep, transform, options)
        # The drift's spread, seen through the mean model, is the uncertainty about where
        # the head is when the model is used: it joins the predictive variance.
        fm0 = FeatureMap.fit(left[keep], right[keep])
        c0 = weighted_lstsq(fm0.design(options.mean_basis, left[keep], right[keep]), t_model[keep], w[keep])
        shifted = fm0.design(options.mean_basis, left[keep] - h[keep], right[keep] - h[keep]) @ c0
        plain = fm0.design(options.mean_basis, left[keep], right[keep]) @ c0
        drift_var = np.mean((shifted - plain) ** 2, axis=0)
        left, right = left - h, right - h
        features = FeatureMap.fit(left[keep], right[keep])
        z = features.z(left, right)
        design = features.design(options.mean_basis, left, right, z)
        drift_rms = float(np.sqrt(np.mean(np.sum(h**2, axis=1))))
        if options.drift_reference == "end":
            recent = points.t_s >= points.t_s[-1] - options.head_drift_bandwidth_s
            offset_ref = h[recent].mean(axis=0)
    timings["drift_s"] = time.perf_counter() - t0 - sum(timings.values())
    z, design, t_model, w = z[keep], design[keep], t_model[keep], w[keep]
    coef = weighted_lstsq(design, t_model, w)
    residual = t_model - design @ coef
    resid_sd = np.sqrt(np.mean(residual**2, axis=0))
    hps: tuple[GPHyperparameters, ...] | None = None
    if options.gp_residual:
        n = z.shape[0]
        sub = np.sort(rng.choice(n, min(n, options.n_hyper_points), replace=False))
        prior = HyperPrior.for_residual(options.min_length_scale, options.max_length_scale)
        fitted = []
        for j in range(3):
            _report(progress, "hyperparameters", 0.2 + 0.2 * j)
            fitted.append(
                fit_hyperparameters(
                    z[sub], residual[sub, j], nu=options.nu, prior=prior, rng=rng, n_restarts=0
                )
            )
        hps = tuple(fitted)
    timings["hyperparameters_s"] = time.perf_counter() - t0 - sum(timings.values())
    _report(progress, "posterior", 0.85)
    info: dict[str, Any] = {
        "n_points": int(n_all),
        "n_used": int(keep.sum()),
        "n_outliers": int((~keep).sum()),
        "basis": options.mean_basis,
        "transform": transform.kind,
        "viewpoint_cm": [float(v) for v in transform.eye_cm] if transform.kind == "projective" else None,
        "viewpoint_rms_cm": viewpoint.rms_cm if viewpoint is not None else None,
        "raw_rms_cm": viewpoint.raw_rms_cm if viewpoint is not None else None,
        "column_lags_s": column_lags,
        "head_drift_rms_px": drift_rms,
        "input_offset_px": [float(v) for v in offset_ref],
        "mean_rms_cm": float(np.sqrt(np.mean(np.sum((residual * w) ** 2, axis=1)))),
        "hyperparameters": [h.to_dict() for h in hps] if hps is not None else None,
    }
    cover = manifold_cover(z, target[keep])
    parts = _GPParts(
        features,
        options.mean_basis,
        transform,
        coef,
        z,
        residual,
        hps,
        resid_sd,
        cover,
        offset_ref,
        drift_var,
    )
    model = GPCalibration(parts, info, low_rank_max=options.low_rank_max, low_rank_tol=options.low_rank_tol)
    timings["posterior_s"] = time.perf_counter() - t0 - sum(timings.values())
    model.info["timings"] = timings
    model.info["low_rank_sizes"] = [int(p.z.shape[0]) for p in model.low_rank]
    _report(progress, "done", 1.0)
    return model


def _blas_single_thread() -> contextlib.AbstractContextManager[object]:
    """BLAS limited to one thread while fitting: the fit's matrices are small (<= 2000),
    where a second thread gains little on an idle machine, and on a busy one (the
    console's device loops, other processes) OpenBLAS threads spinning for a core made
    the test suite 14x slower (312 s vs 22 s at load 8 on 2 cores). The thread count is
    all it changes (not OPENBLAS_CORETYPE), and only for the duration of the fit."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - scikit-learn brings it
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def fit_points(
    points: CalibrationPoints,
    method: str = "gp",
    *,
    options: FitOptions | None = None,
    rng: np.random.Generator | None = None,
    progress: ProgressCallback | None = None,
    rows: CalibrationData | None = None,
) -> GPCalibration | PolynomialCalibration:
    """Fit a model to chosen calibration points (see ``fit_calibration`` for raw rows).

    ``rows``: the full-rate rows the points came from (with ``options.lag_s`` the lag they
    were paired with); the GP then pairs its projective coordinates with one lag each.
    """
    opts = options if options is not None else FitOptions()
    gen = rng if rng is not None else np.random.default_rng(0)
    if method not in METHODS:
        raise CalibrationError(f"unknown calibration method {method!r}; use one of {', '.join(METHODS)}")
    n = len(points)
    if n < MIN_POINTS[method]:
        raise CalibrationError(
            f"only {n} calibration points; the {method} calibration needs at least {MIN_POINTS[method]}: "
            "record a longer trajectory or check that both pupils are tracked"
        )
    finite = np.all(np.isfinite(points.target_xyz_cm), axis=1) & _valid_rows(
        points.left_xy_px, points.right_xy_px
    )
    if not finite.all():
        raise CalibrationError("calibration points must have both pupils and a finite target")
    with _blas_single_thread():
        return _fit_points(points, method, opts, gen, progress, rows)


def _fit_points(
    points: CalibrationPoints,
    method: str,
    opts: FitOptions,
    gen: np.random.Generator,
    progress: ProgressCallback | None,
    rows: CalibrationData | None,
) -> GPCalibration | PolynomialCalibration:
    if method == "poly":
        _report(progress, "fitting", 0.0)
        model = PolynomialCalibration.fit(
            points, outlier_k=opts.outlier_k, reject_outliers=opts.reject_outliers
        )
        _report(progress, "done", 1.0)
        return model
    return _fit_gp_points(points, opts, gen, progress, rows, float(opts.lag_s or 0.0))


def select_points(
    data: CalibrationData, options: FitOptions | None = None, progress: ProgressCallback | None = None
) -> tuple[CalibrationPoints, dict[str, Any]]:
    """Choose calibration points from full-rate rows: lag, collection rules. Returns the
    points and a JSON-able summary (lag, thresholds, counts per rejection reason)."""
    opts = options if options is not None else FitOptions()
    t = np.asarray(data.t_s, dtype=np.float64)
    left = np.asarray(data.left_xy_px, dtype=np.float64)
    right = np.asarray(data.right_xy_px, dtype=np.float64)
    target = np.asarray(data.target_xyz_cm, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise CalibrationError("t_s must be finite on every row")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise CalibrationError("t_s must be strictly increasing (rows in time order, no repeated times)")
    valid = _valid_rows(left, right)
    if valid.sum() < MIN_VALID_ROWS:
        raise CalibrationError(
            f"only {int(valid.sum())} rows have both pupils; a calibration needs at least {MIN_VALID_ROWS} "
            "(check the pupil detection and record again)"
        )
    _report(progress, "selecting", 0.0)
    if opts.collection is None:
        thr = adaptive_saccade_threshold_px_s(pupil_speed_px_s(t, left, right))
        config = CollectionConfig(saccade_speed_px_s=thr)
    else:
        config = opts.collection
    summary: dict[str, Any] = {"saccade_speed_px_s": config.saccade_speed_px_s}
    lag = 0.0
    if opts.lag_s is None:
        try:
            est = estimate_lag(t, left, right, t, target, config=config)
            summary["lag_r2"] = est.r2
            summary["lag_reliable"] = est.reliable
            if est.reliable:
                lag = est.lag_s
        except CalibrationError as exc:
            log.warning("lag not estimated (%s); using 0", exc)
            summary["lag_reliable"] = False
    else:
        lag = float(opts.lag_s)
    summary["lag_s"] = lag
    _report(progress, "selecting", 0.5)
    result = collect_points(t, left, right, t, target, config, lag)
    if opts.smooth_half_window_s > 0:
        sl, sr = smooth_pupils(t, left, right, result.reasons, opts.smooth_half_window_s)
        p = result.points
        result = replace(result, points=CalibrationPoints(p.t_s, sl, sr, p.target_xyz_cm))
    summary["collection"] = {
        "n_seen": result.progress.n_seen,
        "n_accepted": result.progress.n_accepted,
        **result.progress.rejected,
    }
    _report(progress, "selecting", 1.0)
    return result.points, summary


def fit_calibration(
    data: CalibrationData,
    method: str = "gp",
    progress: ProgressCallback | None = None,
    rng: np.random.Generator | None = None,
    options: FitOptions | None = None,
) -> GPCalibration | PolynomialCalibration:
    """Fit a calibration to full-rate rows (``CalibrationData``); progress as (stage, fraction).

    The selection (lag and collection rules) takes the first 20 % of the progress bar,
    the fit the rest.
    """
    opts = options if options is not None else FitOptions()
    if method not in METHODS:
        raise CalibrationError(f"unknown calibration method {method!r}; use one of {', '.join(METHODS)}")

    def sub(offset: float, scale: float) -> ProgressCallback | None:
        if progress is None:
            return None
        return lambda stage, f: progress(stage, offset + scale * f)

    with _blas_single_thread():
        points, summary = select_points(data, opts, sub(0.0, 0.2))
    if len(points) < MIN_POINTS[method]:
        counts = summary["collection"]
        raise CalibrationError(
            f"only {len(points)} calibration points passed the collection rules (need {MIN_POINTS[method]}; "
            f"rejected: {', '.join(f'{k} {v}' for k, v in counts.items() if k not in ('n_seen', 'n_accepted'))}); "
            "record a longer trajectory with the pupils tracked"
        )
    model = fit_points(
        points,
        method,
        options=replace(opts, lag_s=summary["lag_s"]),
        rng=rng,
        progress=sub(0.2, 0.8),
        rows=data,
    )
    model.info["selection"] = summary
    model.info["lag_s"] = summary["lag_s"]
    return model


def options_dict(options: FitOptions) -> dict[str, Any]:
    d = asdict(options)
    return {k: v for k, v in d.items() if k != "collection"}


__all__ = [
    "CalibrationData",
    "CalibrationModel",
    "FitOptions",
    "GPCalibration",
    "GlintCorrected",
    "PolynomialCalibration",
    "Recentred",
    "estimate_pupil_offset",
    "fit_calibration",
    "fit_points",
    "load_model",
    "select_points",
    "HEAD_SPAN_TO_LEARN_CM",
    "head_span_cm",
    "with_correction",
    "with_inputs",
    "HeadCorrected",
]
