"""Scoring a calibration: the paper's 70/30 split and the honest off-trajectory fixations.

Paper 000 sec. III: "70% of the recorded data was used to train the Gaussian Process
Regression. All the analyses were performed over 30% of the data (testing data)";
Table I reports per-axis mean absolute error (x 0.6, y 0.6, z 0.8 cm) with standard
deviations (1.0, 1.1, 1.3 cm) and the 3-D Euclidean error (1.6 cm, sd 1.7 cm); sec. IV:
"outliers of larger than 4cm are very rare" and "coincided with uncertainty reported by
the GP" (outside the 95 % interval or not).

A random split of one continuous trajectory scores interpolation between neighbouring
samples of the same pass, which flatters models that only follow the path (STACK-NOTES).
``evaluate_fixations`` scores static points off the trajectory instead: the participant
fixates each for ~2 s, the first 0.5 s after arrival are dropped (``FixationWindow``),
and the fixation's predicted point is the per-axis median of its clean samples' mean
predictions (median: robust to a glint that slips through the speed rule).

Results are frozen dataclasses with ``to_dict()`` (strict JSON: NaN becomes None) that
keep the per-point arrays the console plots (true, predicted, sd).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.calibration.collection import (
    CalibrationPoints,
    CollectionConfig,
    Reason,
    adaptive_saccade_threshold_px_s,
    classify_samples,
    pupil_speed_px_s,
)
from backend.calibration.trajectory import FixationWindow
from backend.errors import CalibrationError

FloatArray = NDArray[np.float64]

# 95 % of a 3-D Gaussian lies within this squared Mahalanobis distance (chi^2, 3 dof).
CHI2_3DOF_95 = 7.814727903251178
OUTLIER_CM = 4.0


def _rows(a: FloatArray | None) -> list[list[float | None]] | None:
    if a is None:
        return None
    return [
        [float(v) if math.isfinite(float(v)) else None for v in row]
        for row in np.asarray(a, dtype=np.float64)
    ]


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


@dataclass(frozen=True, eq=False)
class ErrorSummary:
    """Per-axis mean absolute error and its sd, Euclidean mean / sd / max [cm]."""

    mae_cm: tuple[float, float, float]
    abs_sd_cm: tuple[float, float, float]
    euclid_mean_cm: float
    euclid_sd_cm: float
    euclid_max_cm: float
    n: int

    @staticmethod
    def of(true_cm: FloatArray, predicted_cm: FloatArray) -> ErrorSummary:
        err = np.asarray(predicted_cm, dtype=np.float64) - np.asarray(true_cm, dtype=np.float64)
        ok = np.all(np.isfinite(err), axis=1)
        e = err[ok]
        if e.shape[0] == 0:
            nan3 = (math.nan, math.nan, math.nan)
            return ErrorSummary(nan3, nan3, math.nan, math.nan, math.nan, 0)
        a = np.abs(e)
        eu = np.linalg.norm(e, axis=1)
        return ErrorSummary(
            (float(a[:, 0].mean()), float(a[:, 1].mean()), float(a[:, 2].mean())),
            (float(a[:, 0].std()), float(a[:, 1].std()), float(a[:, 2].std())),
            float(eu.mean()),
            float(eu.std()),
            float(eu.max()),
            int(e.shape[0]),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "mae_cm": [_num(v) for v in self.mae_cm],
            "abs_sd_cm": [_num(v) for v in self.abs_sd_cm],
            "euclid_mean_cm": _num(self.euclid_mean_cm),
            "euclid_sd_cm": _num(self.euclid_sd_cm),
            "euclid_max_cm": _num(self.euclid_max_cm),
            "n": self.n,
        }


@dataclass(frozen=True, eq=False)
class SplitEvaluation:
    """The paper's evaluation on the test part of a random split of the collected points."""

    method: str
    n_train: int
    n_test: int
    summary: ErrorSummary
    n_over_4cm: int
    n_over_4cm_outside_95: int  # of those, how many the model's 95 % region did not contain
    coverage_95: float  # share of test points inside the 95 % region (NaN without sd)
    true_cm: FloatArray
    predicted_cm: FloatArray
    sd_cm: FloatArray | None

    @property
    def euclid_mean_cm(self) -> float:
        return self.summary.euclid_mean_cm

    @property
    def share_over_4cm(self) -> float:
        return self.n_over_4cm / self.n_test if self.n_test else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "n_train": self.n_train,
            "n_test": self.n_test,
            **self.summary.to_dict(),
            "share_over_4cm": _num(self.share_over_4cm),
            "n_over_4cm": self.n_over_4cm,
            "n_over_4cm_outside_95": self.n_over_4cm_outside_95,
            "coverage_95": _num(self.coverage_95),
            "true_cm": _rows(self.true_cm),
            "predicted_cm": _rows(self.predicted_cm),
            "sd_cm": _rows(self.sd_cm),
        }


def _outside_95(true_cm: FloatArray, pred_cm: FloatArray, sd_cm: FloatArray) -> NDArray[np.bool_]:
    with np.errstate(divide="ignore", invalid="ignore"):
        m2 = np.sum(((pred_cm - true_cm) / sd_cm) ** 2, axis=1)
    return ~(m2 <= CHI2_3DOF_95)


def score_split(
    method: str, n_train: int, true_cm: FloatArray, pred_cm: FloatArray, sd_cm: FloatArray | None
) -> SplitEvaluation:
    summary = ErrorSummary.of(true_cm, pred_cm)
    eu = np.linalg.norm(pred_cm - true_cm, axis=1)
    over = eu > OUTLIER_CM
    if sd_cm is not None:
        outside = _outside_95(true_cm, pred_cm, sd_cm)
        n_out = int(np.sum(over & outside))
        ok = np.all(np.isfinite(pred_cm), axis=1)
        coverage = float(np.mean(~outside[ok])) if ok.any() else math.nan
    else:
        n_out, coverage = 0, math.nan
    return SplitEvaluation(
        method,
        n_train,
        int(true_cm.shape[0]),
        summary,
        int(over.sum()),
        n_out,
        coverage,
        true_cm,
        pred_cm,
        sd_cm,
    )


def evaluate_split(
    points: CalibrationPoints,
    method: str = "gp",
    rng: np.random.Generator | None = None,
    *,
    train_fraction: float = 0.7,
    options: Any = None,
    rows: Any = None,
) -> SplitEvaluation:
    """Fit on a random ``train_fraction`` of the points, score on the rest (paper 000).

    ``options`` / ``rows``: as ``model.fit_points`` (``rows`` lets the GP pair its
    coordinates with their own lags; ``options.lag_s`` must then be the points' lag).
    """
    from backend.calibration.model import fit_points  # model imports this module's users

    if not 0 < train_fraction < 1:
        raise CalibrationError(f"train_fraction must be in (0, 1), got {train_fraction}")
    gen = rng if rng is not None else np.random.default_rng(0)
    n = len(points)
    perm = gen.permutation(n)
    n_train = int(round(train_fraction * n))
    if n_train < 2 or n - n_train < 1:
        raise CalibrationError(f"{n} points are too few for a {train_fraction:.0%} split")
    train, test = np.sort(perm[:n_train]), np.sort(perm[n_train:])
    model = fit_points(points.subset(train), method, options=options, rng=gen, rows=rows)
    pred, sd = model.predict(points.left_xy_px[test], points.right_xy_px[test])
    return score_split(method, n_train, points.target_xyz_cm[test], pred, sd)


@dataclass(frozen=True, eq=False)
class FixationEvaluation:
    """Per-fixation error on static validation points (one row per window)."""

    method: str
    summary: ErrorSummary
    true_cm: FloatArray  # (k, 3)
    predicted_cm: FloatArray  # (k, 3), NaN where a window had no clean sample
    sd_cm: FloatArray | None  # (k, 3) median predicted sd of the window's samples
    n_samples: NDArray[np.int64]  # (k,) clean samples per window
    error_cm: FloatArray  # (k,) Euclidean error, NaN where missing

    @property
    def euclid_mean_cm(self) -> float:
        return self.summary.euclid_mean_cm

    @property
    def worst_cm(self) -> float:
        """The largest fixation error (NaN when none was scored): reported beside every mean."""
        ok = np.isfinite(self.error_cm)
        return float(np.max(self.error_cm[ok])) if ok.any() else math.nan

    @property
    def n_missing(self) -> int:
        return int(np.sum(self.n_samples == 0))

    def n_over_cm(self, limit_cm: float) -> int:
        return int(np.sum(self.error_cm > limit_cm))

    @property
    def n_over_4cm(self) -> int:
        return int(np.sum(self.error_cm > OUTLIER_CM))

    @property
    def n_over_4cm_outside_95(self) -> int | None:
        """Of the fixations off by more than 4 cm, how many the model's 95 % region (from the
        window's median predicted sd) did not contain; None for a model without sd."""
        if self.sd_cm is None:
            return None
        over = self.error_cm > OUTLIER_CM
        return int(np.sum(over & _outside_95(self.true_cm, self.predicted_cm, self.sd_cm)))

    @property
    def coverage_95(self) -> float:
        """Share of the scored fixations inside the model's 95 % region (NaN without sd)."""
        if self.sd_cm is None:
            return math.nan
        ok = np.isfinite(self.error_cm)
        if not ok.any():
            return math.nan
        return float(np.mean(~_outside_95(self.true_cm[ok], self.predicted_cm[ok], self.sd_cm[ok])))

    def n_unflagged_over(self, limit_cm: float) -> int | None:
        """Fixations off by more than ``limit_cm`` whose 95 % region does not reach the target:
        the confident wrong answers the safety gate cannot catch (issue 14: none over 3 cm)."""
        if self.sd_cm is None:
            return None
        over = self.error_cm > limit_cm
        return int(np.sum(over & _outside_95(self.true_cm, self.predicted_cm, self.sd_cm)))

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            **self.summary.to_dict(),
            "coverage_95": _num(self.coverage_95),
            "n_fixations": int(self.true_cm.shape[0]),
            "n_missing": self.n_missing,
            "n_over_4cm": self.n_over_4cm,
            "n_over_4cm_outside_95": self.n_over_4cm_outside_95,
            "true_cm": _rows(self.true_cm),
            "predicted_cm": _rows(self.predicted_cm),
            "sd_cm": _rows(self.sd_cm),
            "n_samples": [int(v) for v in self.n_samples],
            "error_cm": [_num(float(v)) for v in self.error_cm],
        }


def evaluate_fixations(
    model: Any,
    t_s: FloatArray,
    left_xy_px: FloatArray,
    right_xy_px: FloatArray,
    windows: Sequence[FixationWindow],
    *,
    config: CollectionConfig | None = None,
    row_inputs: Mapping[str, FloatArray] | None = None,
) -> FixationEvaluation:
    """Score ``model`` on static fixations: eye samples (full rate, NaN where a pupil is
    missing) and the windows [start_s, end_s] in which each target was fixated.
    ``row_inputs``: further per-row inputs the model's ``predict`` takes by keyword (the head
    pose of a ``HeadCorrected`` model), selected with the pupils."""
    t = np.asarray(t_s, dtype=np.float64)
    left = np.asarray(left_xy_px, dtype=np.float64)
    right = np.asarray(right_xy_px, dtype=np.float64)
    if t.ndim != 1 or left.shape != (t.size, 2) or right.shape != (t.size, 2):
        raise CalibrationError("validation arrays must be t_s (n,), left_xy_px (n, 2), right_xy_px (n, 2)")
    if config is None:
        config = CollectionConfig(
            saccade_speed_px_s=adaptive_saccade_threshold_px_s(pupil_speed_px_s(t, left, right))
        )
    # The collection rules without a marker (a fake, always-present marker) mark clean samples.
    fake_t = np.array([t.min() - 1.0, t.max() + 1.0]) if t.size else np.array([0.0, 1.0])
    reasons, _ = (
        classify_samples(
            t,
            left,
            right,
            fake_t,
            np.zeros((2, 3)),
            CollectionConfig(
                min_interval_s=0.0,
                blink_margin_s=config.blink_margin_s,
                saccade_speed_px_s=config.saccade_speed_px_s,
                max_marker_gap_s=math.inf,
            ),
            0.0,
        )
        if t.size
        else (np.zeros(0, dtype=np.int8), None)
    )
    clean = reasons == Reason.ACCEPTED
    k = len(windows)
    true = np.array([tuple(w.target_xyz_cm) for w in windows], dtype=np.float64).reshape(k, 3)
    pred = np.full((k, 3), np.nan)
    sdw = np.full((k, 3), np.nan)
    counts = np.zeros(k, dtype=np.int64)
    have_sd = False
    for i, w in enumerate(windows):
        sel = clean & (t >= w.start_s) & (t <= w.end_s)
        if not sel.any():
            continue
        extra = {k: np.asarray(v)[sel] for k, v in (row_inputs or {}).items()}
        m, s = model.predict(left[sel], right[sel], **extra)
        ok = np.all(np.isfinite(m), axis=1)
        counts[i] = int(ok.sum())
        if counts[i] == 0:
            continue
        pred[i] = np.median(m[ok], axis=0)
        if s is not None:
            have_sd = True
            sdw[i] = np.median(s[ok], axis=0)
    err = np.linalg.norm(pred - true, axis=1)
    return FixationEvaluation(
        str(getattr(model, "method", "?")),
        ErrorSummary.of(true, pred),
        true,
        pred,
        sdw if have_sd else None,
        counts,
        err,
    )


def evaluate_fixations_recentred(
    model: Any,
    t_s: FloatArray,
    left_xy_px: FloatArray,
    right_xy_px: FloatArray,
    windows: Sequence[FixationWindow],
    *,
    config: CollectionConfig | None = None,
) -> FixationEvaluation:
    """Like ``evaluate_fixations``, but each fixation is predicted after re-centring the
    model on the *previous* fixation (its known target and clean samples; ``model.
    Recentred``): a drift check as the arm's known positions allow it. The first
    fixation has no predecessor and is reported as missing."""
    from backend.calibration.model import Recentred, estimate_pupil_offset

    t = np.asarray(t_s, dtype=np.float64)
    left = np.asarray(left_xy_px, dtype=np.float64)
    right = np.asarray(right_xy_px, dtype=np.float64)
    rows = []
    for i in range(1, len(windows)):
        prev = windows[i - 1]
        sel = (t >= prev.start_s) & (t <= prev.end_s)
        try:
            off = estimate_pupil_offset(model, left[sel], right[sel], np.array(prev.target_xyz_cm))
        except CalibrationError:
            off = np.zeros(2)
        rows.append(evaluate_fixations(Recentred(model, off), t, left, right, [windows[i]], config=config))
    k = len(windows)
    true = np.array([tuple(w.target_xyz_cm) for w in windows], dtype=np.float64).reshape(k, 3)
    pred = np.full((k, 3), np.nan)
    counts = np.zeros(k, dtype=np.int64)
    sdw = np.full((k, 3), np.nan)
    have_sd = False
    for i, r in enumerate(rows, start=1):
        pred[i] = r.predicted_cm[0]
        counts[i] = r.n_samples[0]
        if r.sd_cm is not None:
            have_sd = True
            sdw[i] = r.sd_cm[0]
    err = np.linalg.norm(pred - true, axis=1)
    return FixationEvaluation(
        str(getattr(model, "method", "?")),
        ErrorSummary.of(true, pred),
        true,
        pred,
        sdw if have_sd else None,
        counts,
        err,
    )


# The name the console's fit pipeline uses.
evaluate_validation = evaluate_fixations
