"""From a recorded calibration run to a stored model and its report.

The run records the raw streams (eye at the tracker's rate, marker at its own rate and
lag) and the validation step's eye samples with the static targets' windows. Here the
marker is interpolated onto the eye's timestamps (the same full-rate rows that
``vergence calibration fit`` reads from a file, so the console and the command fit the
same way), the model is fitted, the polynomial baseline beside it, and both are scored
the paper's way (70/30 split) and on the off-trajectory validation points.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.calibration.collection import CalibrationPoints
from backend.calibration.model import CalibrationData, FitOptions, fit_calibration, fit_points, select_points
from backend.calibration.trajectory import FixationWindow
from backend.errors import CalibrationError
from backend.types import BinocularSample, MarkerSample


@dataclass(frozen=True, slots=True)
class FitProgress:
    stage: str
    fraction: float


@dataclass(frozen=True, eq=False)
class CalibrationRecording:
    eye: Sequence[BinocularSample]
    marker: Sequence[MarkerSample]
    validation_eye: Sequence[BinocularSample]
    validation_windows: Sequence[FixationWindow]


@dataclass(frozen=True, eq=False)
class FitResult:
    model_bytes: bytes
    report: dict[str, Any]
    n_points: int
    validation_mean_cm: float | None


def pupil_arrays(samples: Sequence[BinocularSample]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s (n,), left_xy_px (n, 2), right_xy_px (n, 2)); NaN where that eye was not detected."""
    n = len(samples)
    t = np.empty(n)
    left = np.full((n, 2), np.nan)
    right = np.full((n, 2), np.nan)
    for i, s in enumerate(samples):
        t[i] = s.t_s
        if s.left.valid:
            left[i] = (s.left.x_px, s.left.y_px)
        if s.right.valid:
            right[i] = (s.right.x_px, s.right.y_px)
    return t, left, right


def recording_to_data(eye: Sequence[BinocularSample], marker: Sequence[MarkerSample]) -> CalibrationData:
    """Full-rate rows: each eye sample with the marker interpolated at its time stamp.

    Rows outside the marker stream's time span are dropped (no extrapolation); the lag
    between the streams is left for ``fit_calibration`` to estimate.
    """
    markers = [m for m in marker if m.valid and all(math.isfinite(v) for v in m.xyz_cm)]
    if len(markers) < 2:
        raise CalibrationError("no marker positions were recorded: check that the marker source is connected")
    mt = np.array([m.t_s for m in markers])
    mx = np.array([tuple(m.xyz_cm) for m in markers])
    t, left, right = pupil_arrays(eye)
    keep = (t >= mt[0]) & (t <= mt[-1])
    if keep.sum() < 2:
        raise CalibrationError("the eye and marker recordings do not overlap in time: check both devices' clocks")
    t, left, right = t[keep], left[keep], right[keep]
    target = np.column_stack([np.interp(t, mt, mx[:, k]) for k in range(3)])
    return CalibrationData(t, left, right, target)


def fit_and_evaluate(
    recording: CalibrationRecording,
    method: str,
    progress: Callable[[FitProgress], None] | None = None,
    seed: int = 0,
) -> FitResult:
    def stage(name: str, lo: float, hi: float) -> Callable[[str, float], None]:
        def report(sub: str, f: float) -> None:
            if progress is not None:
                progress(FitProgress(f"{name}: {sub}", lo + (hi - lo) * f))

        return report

    data = recording_to_data(recording.eye, recording.marker)
    model = fit_calibration(data, method, progress=stage("fitting the calibration", 0.0, 0.5), rng=np.random.default_rng(seed))
    lag_s = float(model.info.get("lag_s", 0.0))
    options = FitOptions(lag_s=lag_s)
    points, _summary = select_points(data, options)
    report: dict[str, Any] = {"method": method, "lag_s": lag_s, "n_points": len(points)}
    stage("scoring", 0.5, 0.6)("70/30 split", 0.0)
    report["split"] = score_split(points, method, options, seed).to_dict()
    v_t, v_left, v_right = pupil_arrays(recording.validation_eye)
    windows = list(recording.validation_windows)
    validation = score_validation(model, v_t, v_left, v_right, windows) if windows else None
    report["validation"] = validation.to_dict() if validation is not None else None
    if method != "poly":
        stage("baseline", 0.6, 0.9)("polynomial", 0.0)
        baseline = fit_points(points, "poly")
        report["baseline"] = {
            "method": "poly",
            "split": score_split(points, "poly", options, seed).to_dict(),
            "validation": score_validation(baseline, v_t, v_left, v_right, windows).to_dict() if windows else None,
        }
    else:
        report["baseline"] = None
    if progress is not None:
        progress(FitProgress("saving", 1.0))
    return FitResult(
        model_bytes=model.to_bytes(),
        report=_json_safe(report),
        n_points=len(points),
        validation_mean_cm=float(np.mean(validation.euclid_cm)) if validation is not None else None,
    )


@dataclass(frozen=True, eq=False)
class Scores:
    """Errors of predicted against true positions, as paper 000 Table I reports them.

    Per axis: mean absolute error and the sd of the error; Euclidean: mean and sd; the
    share of points with a Euclidean error above 4 cm and, of those, how many have the
    true position outside the predicted 95 % interval on some axis (paper 000 sec. IV:
    the outliers "coincided with uncertainty reported by the GP"). The per-point arrays
    are kept for the plots.
    """

    true_cm: np.ndarray  # (n, 3)
    predicted_cm: np.ndarray  # (n, 3)
    sd_cm: np.ndarray | None  # (n, 3)

    @property
    def error_cm(self) -> np.ndarray:
        return self.predicted_cm - self.true_cm

    @property
    def euclid_cm(self) -> np.ndarray:
        return np.linalg.norm(self.error_cm, axis=1)

    def to_dict(self) -> dict[str, Any]:
        err = self.error_cm
        euclid = self.euclid_cm
        over = euclid > OUTLIER_CM
        outside = None
        if self.sd_cm is not None:
            outside = int(np.sum(over & np.any(np.abs(err) > 1.96 * self.sd_cm, axis=1)))
        return {
            "n_points": int(len(euclid)),
            "mae_cm": np.mean(np.abs(err), axis=0).tolist(),
            "sd_cm": np.std(err, axis=0).tolist(),
            "euclid_mean_cm": float(np.mean(euclid)),
            "euclid_sd_cm": float(np.std(euclid)),
            "share_over_4cm": float(np.mean(over)),
            "n_over_4cm": int(np.sum(over)),
            "n_over_4cm_outside_95": outside,
            "true_cm": self.true_cm.tolist(),
            "predicted_cm": self.predicted_cm.tolist(),
            "sd_cm_points": None if self.sd_cm is None else self.sd_cm.tolist(),
        }


OUTLIER_CM = 4.0
SPLIT_TRAIN_FRACTION = 0.7  # paper 000 sec. III: "70% of the recorded data was used to train"


def score_split(points: CalibrationPoints, method: str, options: FitOptions, seed: int) -> Scores:
    """Paper 000's evaluation: fit on a random 70 %, score the other 30 %.

    Flattering on one continuous trajectory (every test point lies between training
    neighbours); ``score_validation`` is the honest one.
    """
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(points))
    n_train = int(round(SPLIT_TRAIN_FRACTION * len(points)))
    train, test = points.subset(np.sort(order[:n_train])), points.subset(np.sort(order[n_train:]))
    model = fit_points(train, method, options=options, rng=rng)
    mean, sd = model.predict(test.left_xy_px, test.right_xy_px)
    return Scores(test.target_xyz_cm, mean, sd)


def score_validation(
    model: Any, t_s: np.ndarray, left_xy_px: np.ndarray, right_xy_px: np.ndarray, windows: Sequence[FixationWindow]
) -> Scores:
    """Per static validation point: the mean prediction over its fixation window against the target.

    A window without a single sample with both pupils is left out (``n_points`` shows
    it); with none at all the calibration cannot be judged and is an error.
    """
    mean, sd = model.predict(left_xy_px, right_xy_px)
    true, pred, sds = [], [], []
    for w in windows:
        inside = (t_s >= w.start_s) & (t_s <= w.end_s) & np.all(np.isfinite(mean), axis=1)
        if not inside.any():
            continue
        true.append(tuple(w.target_xyz_cm))
        pred.append(np.mean(mean[inside], axis=0))
        sds.append(np.mean(sd[inside], axis=0) if sd is not None else np.full(3, np.nan))
    if not true:
        raise CalibrationError(
            "no validation fixation had both pupils tracked: check the eye cameras and redo the calibration"
        )
    return Scores(np.array(true), np.array(pred), np.array(sds) if sd is not None else None)


def _json_safe(value: Any) -> Any:
    """NaN and infinities become None (strict JSON), arrays become lists."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


__all__ = ["CalibrationPoints", "CalibrationRecording", "FitProgress", "FitResult", "fit_and_evaluate", "recording_to_data"]
