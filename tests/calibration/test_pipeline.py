from __future__ import annotations

import json

import numpy as np

from backend.calibration.pipeline import CalibrationRecording, FitProgress, fit_and_evaluate
from backend.calibration.report_plots import render_plot
from backend.types import BinocularSample, MarkerSample, PupilObs, Vec3


def _samples(t, left, right):  # type: ignore[no-untyped-def]
    out = []
    for i in range(len(t)):
        lo = PupilObs(*left[i], True) if np.all(np.isfinite(left[i])) else PupilObs.lost()
        ro = PupilObs(*right[i], True) if np.all(np.isfinite(right[i])) else PupilObs.lost()
        out.append(BinocularSample(float(t[i]), lo, ro))
    return out


def test_fit_and_evaluate_report_is_strict_json_and_plots_render(recording, validation) -> None:  # type: ignore[no-untyped-def]
    rec, plan = validation
    order = np.argsort(recording.marker_t_s)
    markers = [
        MarkerSample(float(recording.marker_t_s[i]), Vec3(*map(float, recording.marker_xyz_cm[i])))
        for i in order
    ]
    rec_all = CalibrationRecording(
        eye=_samples(recording.t_s, recording.left_xy_px, recording.right_xy_px),
        marker=markers,
        validation_eye=_samples(rec.t_s, rec.left_xy_px, rec.right_xy_px),
        validation_windows=plan.windows,
    )
    seen: list[FitProgress] = []
    result = fit_and_evaluate(rec_all, "gp", progress=seen.append, seed=0)
    text = json.dumps(result.report, allow_nan=False)
    assert len(text) > 1000
    assert result.validation_mean_cm is not None and result.validation_mean_cm < 1.5
    assert result.report["baseline"]["method"] == "poly"
    assert seen[-1].fraction == 1.0
    for name in ("true_vs_predicted", "histogram"):
        png = render_plot(result.report, name)  # type: ignore[arg-type]
        assert png.startswith(b"\x89PNG")
