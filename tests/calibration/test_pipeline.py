from __future__ import annotations

import json

import matplotlib.pyplot as plt
import numpy as np
import pytest

from backend.calibration.pipeline import CalibrationRecording, FitProgress, fit_and_evaluate
from backend.calibration.report_plots import plot_figure, render_plot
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
        accepted_during_run=1234,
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

    # Issue 13: the GP gives an interval on the still points too (the polynomial gives none),
    for part in ("split", "validation"):
        assert isinstance(result.report[part]["n_over_4cm_outside_95"], int), part
        assert result.report["baseline"][part]["n_over_4cm_outside_95"] is None, part
    # every count of points says what it counts, and each follows from the one before,
    points = result.report["points"]
    assert points["accepted_during_run"] == 1234  # the progress display's count, kept as it was
    assert points["selected"] == result.n_points == result.report["n_points"]
    assert points["fitted"] == points["selected"]  # under FitOptions.max_points: all of them
    assert points["used"] + points["outliers"] == points["fitted"]
    assert points["split_train"] + points["split_test"] == points["selected"]
    assert points["split_test"] == result.report["split"]["n_points"]
    # and the histogram's bars are shares of each set's points: they add up to 1.
    fig = plot_figure(result.report, "histogram")
    try:
        ax = fig.axes[0]
        assert "share" in ax.get_ylabel() and "density" not in ax.get_ylabel()
        sets = [c for c in ax.containers if len(c.patches) > 1]
        assert len(sets) == 2  # the split's test points and the still points
        for bars in sets:
            heights = [b.get_height() for b in bars.patches]
            assert sum(heights) == pytest.approx(1.0)
            assert max(heights) <= 1.0
    finally:
        plt.close(fig)
