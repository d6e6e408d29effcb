from __future__ import annotations

import json

import numpy as np
import pytest

from backend.calibration.evaluation import (
    ErrorSummary,
    FixationEvaluation,
    evaluate_fixations,
    evaluate_split,
    score_split,
)
from backend.calibration.model import FitOptions, select_points
from backend.calibration.trajectory import FixationWindow
from backend.types import Vec3


def test_error_summary_known_values() -> None:
    true = np.zeros((4, 3))
    pred = np.array([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0], [np.nan, 0, 0]])
    s = ErrorSummary.of(true, pred)
    assert s.n == 3
    assert s.mae_cm == pytest.approx((1 / 3, 2 / 3, 1.0))
    assert s.euclid_mean_cm == pytest.approx(2.0)
    assert s.euclid_max_cm == pytest.approx(3.0)


def test_outliers_and_interval_counts() -> None:
    true = np.zeros((4, 3))
    pred = np.array([[5.0, 0, 0], [0, 5.0, 0], [0.1, 0, 0], [0, 0, 0.2]])
    sd = np.array([[0.5, 0.5, 0.5], [4.0, 4.0, 4.0], [0.5, 0.5, 0.5], [0.5, 0.5, 0.5]])
    ev = score_split("gp", 10, true, pred, sd)
    assert ev.n_over_4cm == 2 and ev.share_over_4cm == 0.5
    assert ev.n_over_4cm_outside_95 == 1  # the second one's sd covers it
    assert ev.coverage_95 == pytest.approx(0.75)
    d = ev.to_dict()
    json.dumps(d, allow_nan=False)
    assert len(d["true_cm"]) == 4 and len(d["sd_cm"]) == 4
    no_sd = score_split("poly", 10, true, pred, None).to_dict()
    assert no_sd["sd_cm"] is None and no_sd["coverage_95"] is None
    json.dumps(no_sd, allow_nan=False)


def test_fixations_count_the_large_errors_their_interval_missed() -> None:
    # As the split (issue 13): a fixation off by over 4 cm is outside the 95 % interval
    # unless its predicted sd covers it; a model without sd has no interval at all.
    true = np.zeros((4, 3))
    pred = np.array([[5.0, 0, 0], [0, 5.0, 0], [0.1, 0, 0], [np.nan, np.nan, np.nan]])
    sd = np.array([[0.5, 0.5, 0.5], [4.0, 4.0, 4.0], [0.5, 0.5, 0.5], [np.nan, np.nan, np.nan]])
    err = np.linalg.norm(pred - true, axis=1)
    counts = np.array([200, 200, 200, 0])
    ev = FixationEvaluation("gp", ErrorSummary.of(true, pred), true, pred, sd, counts, err)
    assert ev.n_over_4cm == 2 and ev.n_over_4cm_outside_95 == 1
    d = ev.to_dict()
    assert d["n_over_4cm"] == 2 and d["n_over_4cm_outside_95"] == 1
    json.dumps(d, allow_nan=False)
    poly = FixationEvaluation("poly", ErrorSummary.of(true, pred), true, pred, None, counts, err)
    assert poly.n_over_4cm == 2 and poly.to_dict()["n_over_4cm_outside_95"] is None


def test_split_is_70_30(rows) -> None:  # type: ignore[no-untyped-def]
    points, _ = select_points(rows, FitOptions(lag_s=0.07))
    ev = evaluate_split(points, "poly", np.random.default_rng(0))
    assert ev.n_train == round(0.7 * len(points)) and ev.n_test == len(points) - ev.n_train
    assert ev.summary.euclid_mean_cm < 2.0
    assert ev.sd_cm is None


def test_fixations_scored_per_window(gp_model, validation) -> None:  # type: ignore[no-untyped-def]
    rec, plan = validation
    ev = evaluate_fixations(gp_model, rec.t_s, rec.left_xy_px, rec.right_xy_px, plan.windows)
    assert ev.true_cm.shape == (9, 3) and ev.predicted_cm.shape == (9, 3)
    assert ev.sd_cm is not None and np.all(ev.sd_cm > 0)
    assert np.all(ev.n_samples > 100)  # 1.5 s at 120 Hz minus blinks
    d = ev.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["n_fixations"] == 9 and len(d["error_cm"]) == 9
    # A window where nothing was recorded is reported as missing, not as an error of 0.
    empty = FixationWindow(Vec3(0.0, 30.0, 10.0), 1e6, 1e6 + 1.0)
    ev2 = evaluate_fixations(gp_model, rec.t_s, rec.left_xy_px, rec.right_xy_px, [*plan.windows, empty])
    assert ev2.n_missing == 1 and np.isnan(ev2.error_cm[-1])
    assert ev2.summary.n == 9
    json.dumps(ev2.to_dict(), allow_nan=False)
