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

from backend.calibration.evaluation import SplitEvaluation, evaluate_fixations, evaluate_split
from backend.calibration.glints import GlintHeadCorrection
from backend.calibration.head import HeadCorrection
from backend.calibration.model import (
    CalibrationData,
    FitOptions,
    HeadCorrected,
    fit_calibration,
    fit_points,
    select_points,
    with_correction,
    with_inputs,
)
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
    # What the live collector accepted while recording (the progress display's count), so
    # the report can say how the fit's own selection differs from it.
    accepted_during_run: int | None = None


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


def glint_arrays(samples: Sequence[BinocularSample]) -> tuple[np.ndarray, np.ndarray] | None:
    """(left_cr_px (n, 2), right_cr_px (n, 2)), NaN where that eye had no glint; None when no
    sample has one (a tracker that does not report glints)."""
    n = len(samples)
    left = np.full((n, 2), np.nan)
    right = np.full((n, 2), np.nan)
    for i, s in enumerate(samples):
        if s.left.has_cr:
            left[i] = (s.left.cr_x_px, s.left.cr_y_px)
        if s.right.has_cr:
            right[i] = (s.right.cr_x_px, s.right.cr_y_px)
    if not (np.isfinite(left).any() or np.isfinite(right).any()):
        return None
    return left, right


def head_arrays(samples: Sequence[BinocularSample]) -> tuple[np.ndarray, np.ndarray] | None:
    """(head_xyz_cm (n, 3), head_q_wxyz (n, 4)) paired with the samples, NaN where the head was
    not tracked; None when no sample carries a head pose (no head pose source)."""
    if not any(s.head_pose is not None for s in samples):
        return None
    n = len(samples)
    xyz = np.full((n, 3), np.nan)
    q = np.full((n, 4), np.nan)
    for i, s in enumerate(samples):
        if s.head_pose is not None and s.head_pose.valid:
            xyz[i] = tuple(s.head_pose.position_cm)
            q[i] = s.head_pose.orientation_wxyz
    return xyz, q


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
    glints = glint_arrays(eye)
    keep = (t >= mt[0]) & (t <= mt[-1])
    if keep.sum() < 2:
        raise CalibrationError(
            "the eye and marker recordings do not overlap in time: check both devices' clocks"
        )
    head = head_arrays(eye)
    t, left, right = t[keep], left[keep], right[keep]
    target = np.column_stack([np.interp(t, mt, mx[:, k]) for k in range(3)])
    return CalibrationData(
        t,
        left,
        right,
        target,
        None if glints is None else glints[0][keep],
        None if glints is None else glints[1][keep],
        None if head is None else head[0][keep],
        None if head is None else head[1][keep],
    )


def fit_and_evaluate(
    recording: CalibrationRecording,
    method: str,
    progress: Callable[[FitProgress], None] | None = None,
    seed: int = 0,
    inputs: str = "auto",
) -> FitResult:
    def stage(name: str, lo: float, hi: float) -> Callable[[str, float], None]:
        def report(sub: str, f: float) -> None:
            if progress is not None:
                progress(FitProgress(f"{name}: {sub}", lo + (hi - lo) * f))

        return report

    # With glints, everything below (fit, split, validation, baseline) runs on the pupils with
    # the glint-measured head shift taken out; the stored model applies the same correction.
    data, correction = with_inputs(recording_to_data(recording.eye, recording.marker), inputs)
    model = fit_calibration(
        data, method, progress=stage("fitting the calibration", 0.0, 0.5), rng=np.random.default_rng(seed)
    )
    lag_s = float(model.info.get("lag_s", 0.0))
    options = FitOptions(lag_s=lag_s)
    points, _summary = select_points(data, options)
    report: dict[str, Any] = {"method": method, "lag_s": lag_s, "n_points": len(points)}
    stage("scoring", 0.5, 0.6)("70/30 split", 0.0)
    split = evaluate_split(points, method, np.random.default_rng(seed), options=options)
    report["split"] = _metrics(split.to_dict())
    report["points"] = _point_counts(recording.accepted_during_run, len(points), model.info, split)
    v_t, v_left, v_right = pupil_arrays(recording.validation_eye)
    report["inputs"] = (
        "pupil" if correction is None else "pupil+head" if isinstance(correction, HeadCorrection) else "pupil+cr"
    )
    report["glint_share"] = _glint_share(recording.eye)
    v_head = head_arrays(recording.validation_eye)
    if isinstance(correction, HeadCorrection) and v_head is None:
        raise CalibrationError(
            "the validation fixations have no head pose although the calibration had one: check the head pose source"
        )

    def scored(m: Any) -> Any:
        """The model as validation asks it: behind the head correction where there is one."""
        return HeadCorrected(m, correction) if isinstance(correction, HeadCorrection) else m

    row_inputs = {"head_xyz_cm": v_head[0], "head_q_wxyz": v_head[1]} if v_head is not None and isinstance(correction, HeadCorrection) else None
    # Glints correct the pupils here; with the head pose they stay as measured, and the bound
    # model takes the head's movement out.
    if isinstance(correction, GlintHeadCorrection):
        v_glints = glint_arrays(recording.validation_eye)
        if v_glints is None:
            raise CalibrationError(
                "the validation fixations have no glints although the calibration had them: check the eye cameras' LEDs"
            )
        v_left, v_right = correction.correct(v_t, v_left, v_right, *v_glints)
    windows = list(recording.validation_windows)
    validation = evaluate_fixations(scored(model), v_t, v_left, v_right, windows, row_inputs=row_inputs) if windows else None
    if validation is not None and validation.summary.n == 0:
        raise CalibrationError(
            "no validation fixation had both pupils tracked: check the eye cameras and redo the calibration"
        )
    report["validation"] = _metrics(validation.to_dict()) if validation is not None else None
    if method != "poly":
        stage("baseline", 0.6, 0.9)("polynomial", 0.0)
        baseline = fit_points(points, "poly")
        report["baseline"] = {
            "method": "poly",
            "split": _metrics(
                evaluate_split(points, "poly", np.random.default_rng(seed), options=options).to_dict()
            ),
            "validation": _metrics(evaluate_fixations(scored(baseline), v_t, v_left, v_right, windows, row_inputs=row_inputs).to_dict())
            if windows
            else None,
        }
    else:
        report["baseline"] = None
    if progress is not None:
        progress(FitProgress("saving", 1.0))
    stored = with_correction(model, correction)
    return FitResult(
        model_bytes=stored.to_bytes(),
        report=_json_safe(report),
        n_points=len(points),
        validation_mean_cm=validation.euclid_mean_cm if validation is not None else None,
    )


def _glint_share(samples: Sequence[BinocularSample]) -> float | None:
    """Share of the frames with both pupils that also had both glints (None: no such frame)."""
    both = [s for s in samples if s.both_valid]
    if not both:
        return None
    return sum(1 for s in both if s.left.has_cr and s.right.has_cr) / len(both)


def _point_counts(
    accepted_during_run: int | None, n_selected: int, info: dict[str, Any], split: SplitEvaluation
) -> dict[str, Any]:
    """Each count of calibration points the console shows, and how one leads to the next.

    ``accepted_during_run``: the live count (no lag correction, the default fast-movement
    threshold); ``selected``: the fit's own choice from the same samples, with the measured
    marker lag and this recording's fast-movement threshold; ``used``: the model's training
    points, after the residual outliers were removed (``robust.inlier_mask``); ``split_*``:
    the 70/30 split of the selected points.
    """
    n_fitted = int(info.get("n_points", n_selected))
    n_outliers = int(info.get("n_outliers", 0))
    used = int(info.get("n_used", n_fitted - n_outliers))
    return {
        "accepted_during_run": accepted_during_run,
        "selected": n_selected,
        # The GP fits at most FitOptions.max_points of them (a random subset).
        "fitted": min(n_fitted, used + n_outliers),
        "outliers": n_outliers,
        "used": used,
        "split_train": split.n_train,
        "split_test": split.n_test,
    }


def _metrics(scored: dict[str, Any]) -> dict[str, Any]:
    """The console's metrics layout from an evaluation's ``to_dict`` (split or fixations).

    Paper 000 Table I: per-axis mean absolute error and its sd, Euclidean mean and sd;
    sec. IV: the share of errors above 4 cm and how many of those the 95 % interval missed.
    """
    errors = scored.get("error_cm")
    n_over = int(scored["n_over_4cm"])
    if errors is not None:  # fixations: scored are those with a prediction
        n_points = sum(1 for v in errors if v is not None)
        share = float(n_over / n_points) if n_points else None
    else:
        n_points = int(scored["n_test"])
        share = scored["share_over_4cm"]
    # None only where the method gives no interval (the polynomial), never for a GP.
    outside = scored["n_over_4cm_outside_95"] if scored.get("sd_cm") is not None else None
    return {
        "n_points": n_points,
        "mae_cm": scored["mae_cm"],
        "sd_cm": scored["abs_sd_cm"],
        "euclid_mean_cm": scored["euclid_mean_cm"],
        "euclid_sd_cm": scored["euclid_sd_cm"],
        "share_over_4cm": share,
        "n_over_4cm": n_over,
        "n_over_4cm_outside_95": outside,
        "true_cm": scored["true_cm"],
        "predicted_cm": scored["predicted_cm"],
        "sd_cm_points": scored["sd_cm"],
    }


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


__all__ = [
    "CalibrationRecording",
    "FitProgress",
    "FitResult",
    "fit_and_evaluate",
    "recording_to_data",
]
