from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from backend.calibration import storage
from backend.calibration.collection import CalibrationPoints
from backend.calibration.model import (
    CalibrationData,
    CalibrationModel,
    FitOptions,
    GPCalibration,
    PolynomialCalibration,
    fit_calibration,
    fit_points,
    load_model,
    select_points,
)
from backend.errors import CalibrationError
from backend.types import BinocularSample, PupilObs

from .synth import SynthRecording


def _sample(left: np.ndarray, right: np.ndarray, t: float = 1.0) -> BinocularSample:
    return BinocularSample(
        t, PupilObs(float(left[0]), float(left[1]), True), PupilObs(float(right[0]), float(right[1]), True)
    )


def test_models_follow_the_protocol(gp_model: GPCalibration, poly_model: PolynomialCalibration) -> None:
    assert isinstance(gp_model, CalibrationModel) and gp_model.method == "gp"
    assert isinstance(poly_model, CalibrationModel) and poly_model.method == "poly"


def test_gp_accuracy_on_off_path_fixations(
    gp_model: GPCalibration, poly_model: PolynomialCalibration, validation
) -> None:  # type: ignore[no-untyped-def]
    from backend.calibration.evaluation import evaluate_fixations

    rec, plan = validation
    ev_gp = evaluate_fixations(gp_model, rec.t_s, rec.left_xy_px, rec.right_xy_px, plan.windows)
    ev_poly = evaluate_fixations(poly_model, rec.t_s, rec.left_xy_px, rec.right_xy_px, plan.windows)
    print("off-path per-fixation error: gp", ev_gp.euclid_mean_cm, "poly", ev_poly.euclid_mean_cm)
    assert ev_gp.n_missing == 0
    assert ev_gp.euclid_mean_cm < 1.0
    assert ev_poly.euclid_mean_cm < 1.5


def test_gp_info_and_lag(gp_model: GPCalibration) -> None:
    info = gp_model.info
    assert 500 <= info["n_points"] <= 1500
    # The synthetic marker is 100 ms late and the eyes 30 ms behind it.
    assert info["lag_s"] == pytest.approx(0.07, abs=0.01)
    json.dumps(info, allow_nan=False)


def test_predict_nan_rows_and_predict_one(gp_model: GPCalibration, recording: SynthRecording) -> None:
    left = recording.left_xy_px[:50].copy()
    right = recording.right_xy_px[:50].copy()
    left[3] = np.nan
    mean, sd = gp_model.predict(left, right)
    assert np.all(np.isnan(mean[3])) and np.all(np.isnan(sd[3]))
    ok = np.all(np.isfinite(left), axis=1) & np.all(np.isfinite(right), axis=1)
    assert np.all(np.isfinite(mean[ok])) and np.all(sd[ok] > 0)
    assert gp_model.predict_one(BinocularSample(0.0, PupilObs.lost(), PupilObs(1.0, 2.0, True))) is None
    lr_mean, lr_sd = gp_model.predict(left, right, exact=False)
    for i in np.flatnonzero(ok)[:10]:
        g = gp_model.predict_one(_sample(left[i], right[i]))
        assert g is not None
        np.testing.assert_allclose(g.xyz_cm, lr_mean[i], atol=1e-9)
        np.testing.assert_allclose(g.sd_cm, lr_sd[i], atol=1e-9)


def test_live_low_rank_path_close_to_exact(gp_model: GPCalibration, validation) -> None:  # type: ignore[no-untyped-def]
    rec, _ = validation
    ok = np.all(np.isfinite(rec.left_xy_px), axis=1) & np.all(np.isfinite(rec.right_xy_px), axis=1)
    exact_m, exact_s = gp_model.predict(rec.left_xy_px[ok], rec.right_xy_px[ok], exact=True)
    lr_m, lr_s = gp_model.predict(rec.left_xy_px[ok], rec.right_xy_px[ok], exact=False)
    dm = np.linalg.norm(exact_m - lr_m, axis=1)
    ds = np.abs(exact_s - lr_s)
    print(
        f"low-rank vs exact off the path: mean diff median {np.median(dm):.4f} p99 {np.percentile(dm, 99):.4f} cm, sd diff p99 {np.percentile(ds, 99):.4f} cm"
    )
    assert np.percentile(dm, 99) < 0.1
    assert np.percentile(ds, 99) < 0.05
    # The default batch path: exact mean, low-rank sd.
    b_m, b_s = gp_model.predict(rec.left_xy_px[ok], rec.right_xy_px[ok])
    np.testing.assert_allclose(b_m, exact_m, atol=1e-9)
    np.testing.assert_allclose(b_s, lr_s, atol=1e-3)  # same sd; its Jacobian uses the exact mean


def test_round_trip_bytes(
    gp_model: GPCalibration, poly_model: PolynomialCalibration, recording: SynthRecording
) -> None:
    left, right = recording.left_xy_px[:200], recording.right_xy_px[:200]
    for model in (gp_model, poly_model):
        data = model.to_bytes()
        again = load_model(data)
        assert type(again) is type(model)
        m1, s1 = model.predict(left, right)
        m2, s2 = again.predict(left, right)
        np.testing.assert_allclose(m1, m2, atol=1e-9, equal_nan=True)
        if s1 is None:
            assert s2 is None
        else:
            np.testing.assert_allclose(s1, s2, atol=1e-9, equal_nan=True)
        ok = np.flatnonzero(np.all(np.isfinite(left), axis=1) & np.all(np.isfinite(right), axis=1))[0]
        g1 = model.predict_one(_sample(left[ok], right[ok]))
        g2 = again.predict_one(_sample(left[ok], right[ok]))
        assert g1 is not None and g2 is not None
        np.testing.assert_allclose(g1.xyz_cm, g2.xyz_cm, atol=1e-9)


def test_poly_predict_one_reports_the_residual_sd(
    poly_model: PolynomialCalibration, recording: SynthRecording
) -> None:
    i = int(
        np.flatnonzero(
            np.all(np.isfinite(recording.left_xy_px), axis=1)
            & np.all(np.isfinite(recording.right_xy_px), axis=1)
        )[0]
    )
    g = poly_model.predict_one(_sample(recording.left_xy_px[i], recording.right_xy_px[i]))
    assert g is not None and all(math.isfinite(v) and v > 0 for v in g.sd_cm)
    _, sd = poly_model.predict(recording.left_xy_px[:5], recording.right_xy_px[:5])
    assert sd is None


def _npz(meta: dict, arrays: dict) -> bytes:  # type: ignore[type-arg]
    buf = io.BytesIO()
    blob = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(buf, **{"meta.json": blob}, **arrays)
    return buf.getvalue()


@pytest.mark.parametrize(
    "payload, match",
    [
        (b"", "not a Vergence calibration"),
        (b"hello world", "not a Vergence calibration"),
        (b"PK\x03\x04garbage", "corrupt"),
        ("truncate", "corrupt"),
        ("foreign", "wrong format"),
        ("future", "newer"),
        ("no-meta", "no meta.json"),
        ("missing-array", "lacks the array"),
        ("bad-shape", "shape"),
        ("object-array", "corrupt"),
        ("nan-array", "non-finite"),
        ("unknown-method", "unknown calibration method"),
    ],
)
def test_corrupt_or_foreign_files_raise_calibration_error(
    gp_model: GPCalibration, payload: object, match: str
) -> None:
    good = gp_model.to_bytes()
    meta, arrays = storage.unpack(good)
    if payload == "truncate":
        data = good[: len(good) // 2]
    elif payload == "foreign":
        data = _npz({"format": "something-else"}, {"a": np.zeros(3)})
    elif payload == "future":
        data = _npz({**meta, "version": storage.VERSION + 1}, arrays)
    elif payload == "no-meta":
        buf = io.BytesIO()
        np.savez(buf, a=np.zeros(3))
        data = buf.getvalue()
    elif payload == "missing-array":
        data = _npz(meta, {k: v for k, v in arrays.items() if k != "coef"})
    elif payload == "bad-shape":
        data = _npz(meta, {**arrays, "coef": np.zeros((15, 2))})
    elif payload == "object-array":
        buf = io.BytesIO()
        np.savez(
            buf,
            **{"meta.json": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)},
            **{**arrays, "coef": np.array([{"x": 1}], dtype=object)},
        )
        data = buf.getvalue()
    elif payload == "nan-array":
        bad = arrays["coef"].copy()
        bad[0, 0] = np.nan
        data = _npz(meta, {**arrays, "coef": bad})
    elif payload == "unknown-method":
        data = _npz({**meta, "method": "magic"}, arrays)
    else:
        data = payload  # type: ignore[assignment]
    with pytest.raises(CalibrationError, match=match):
        load_model(data)  # type: ignore[arg-type]


def test_progress_callback_is_monotonic_and_complete(rows: CalibrationData) -> None:
    seen: list[tuple[str, float]] = []
    fit_calibration(rows, "gp", progress=lambda s, f: seen.append((s, f)), rng=np.random.default_rng(1))
    fractions = [f for _, f in seen]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert all(b >= a for a, b in zip(fractions, fractions[1:], strict=False))
    assert {"selecting", "hyperparameters", "posterior"} <= {s for s, _ in seen}


def test_too_few_valid_rows_raise(rows: CalibrationData) -> None:
    left = np.full_like(rows.left_xy_px, np.nan)
    data = CalibrationData(rows.t_s, left, rows.right_xy_px, rows.target_xyz_cm)
    with pytest.raises(CalibrationError, match="both pupils"):
        fit_calibration(data, "gp")
    short = CalibrationData(
        rows.t_s[:300], rows.left_xy_px[:300], rows.right_xy_px[:300], rows.target_xyz_cm[:300]
    )
    with pytest.raises(CalibrationError, match="calibration points"):
        fit_calibration(short, "gp")
    with pytest.raises(CalibrationError, match="unknown calibration method"):
        fit_calibration(rows, "magic")


def test_non_increasing_times_raise(rows: CalibrationData) -> None:
    t = rows.t_s.copy()
    t[10] = t[9]
    with pytest.raises(CalibrationError, match="strictly increasing"):
        fit_calibration(CalibrationData(t, rows.left_xy_px, rows.right_xy_px, rows.target_xyz_cm), "poly")


def test_outliers_are_rejected_by_residual(rows: CalibrationData) -> None:
    points, _ = select_points(rows, FitOptions(lag_s=0.07))
    target = points.target_xyz_cm.copy()
    bad = np.arange(0, len(points), 25)
    target[bad] += 15.0  # gross outliers in the training targets
    corrupted = CalibrationPoints(points.t_s, points.left_xy_px, points.right_xy_px, target)
    robust = fit_points(corrupted, "gp", rng=np.random.default_rng(0))
    plain = fit_points(
        corrupted, "gp", options=FitOptions(reject_outliers=False), rng=np.random.default_rng(0)
    )
    clean = fit_points(points, "gp", rng=np.random.default_rng(0))
    assert robust.info["n_outliers"] >= len(bad)
    probe_l, probe_r = points.left_xy_px[1::25], points.right_xy_px[1::25]
    ref, _ = clean.predict(probe_l, probe_r)
    e_robust = np.linalg.norm(robust.predict(probe_l, probe_r)[0] - ref, axis=1).mean()
    e_plain = np.linalg.norm(plain.predict(probe_l, probe_r)[0] - ref, axis=1).mean()
    assert e_robust < 0.2 < e_plain


def test_exact_gp_path_matches_scikit_learn(gp_model: GPCalibration) -> None:
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    assert gp_model.hyperparameters is not None
    zs = gp_model.gps[0].x[::7] + 0.05
    for gp in gp_model.gps:
        hp = gp.hp
        kern = ConstantKernel(hp.amplitude_sd**2, "fixed") * Matern(
            hp.length_scales, "fixed", nu=hp.nu
        ) + WhiteKernel(hp.noise_sd**2, "fixed")
        sk = GaussianProcessRegressor(kern, alpha=0.0, optimizer=None).fit(gp.x, gp.y)
        m_sk, s_sk = sk.predict(zs, return_std=True)
        m, s = gp.predict(zs)
        scale = float(np.std(gp.y)) or 1.0
        np.testing.assert_allclose(m / scale, m_sk / scale, atol=1e-6)
        np.testing.assert_allclose(s / scale, s_sk / scale, atol=1e-6)


def test_head_drift_is_estimated_and_removed(trajectory, params) -> None:  # type: ignore[no-untyped-def]
    from backend.calibration.drift import estimate_head_drift, pupil_shift_jacobian

    from .synth import as_rows, project_pupils, simulate

    rec = simulate(params, trajectory.positions_at, trajectory.duration_s, np.random.default_rng(21))
    # A slow common pupil shift, as a head translation in front of fixed cameras.
    shift = np.column_stack(
        [2.0 * np.sin(2 * np.pi * rec.t_s / 60.0), 1.5 * np.cos(2 * np.pi * rec.t_s / 45.0)]
    )
    drifted = SynthRecording(
        rec.t_s,
        rec.left_xy_px + shift,
        rec.right_xy_px + shift,
        rec.gaze_target_cm,
        rec.marker_t_s,
        rec.marker_xyz_cm,
    )
    rows = as_rows(drifted)
    with_fix = fit_calibration(rows, "gp", rng=np.random.default_rng(0))
    without = fit_calibration(
        rows, "gp", rng=np.random.default_rng(0), options=FitOptions(head_drift_bandwidth_s=0.0)
    )
    true_rms = float(np.sqrt(np.mean(np.sum((shift - shift.mean(axis=0)) ** 2, axis=1))))
    assert with_fix.info["head_drift_rms_px"] == pytest.approx(true_rms, rel=0.5)
    # Noise-free pupils at the calibration's mean head position, over the volume: removing
    # the drift must not cost accuracy (here the passes average it out either way).
    probe = np.array(
        [[-15.0, 25.0, 8.0], [-10.0, 35.0, 25.0], [12.0, 28.0, 15.0], [15.0, 22.0, 28.0], [0.0, 30.0, 18.0]]
    )
    lp, rp = project_pupils(params, probe)
    ms = shift.mean(axis=0)
    e_fix = np.linalg.norm(with_fix.predict(lp + ms, rp + ms)[0] - probe, axis=1).mean()
    e_no = np.linalg.norm(without.predict(lp + ms, rp + ms)[0] - probe, axis=1).mean()
    print("drift removed:", e_fix, "not removed:", e_no, "rms", with_fix.info["head_drift_rms_px"], true_rms)
    assert e_fix < e_no + 0.05
    # Without drift the estimate stays small.
    clean = fit_calibration(as_rows(rec), "gp", rng=np.random.default_rng(0))
    assert clean.info["head_drift_rms_px"] < 0.3 * true_rms
    # The estimator on its own: a constant Jacobian and residuals made by a known shift.
    t = np.linspace(0, 100, 400)
    jac = np.tile(np.array([[0.5, 0.0], [0.0, 0.1], [0.0, 0.45]]), (400, 1, 1))
    h_true = np.column_stack([np.sin(t / 10), np.cos(t / 15)])
    h = estimate_head_drift(t, jac, np.einsum("nki,ni->nk", jac, h_true), bandwidth_s=2.0)
    np.testing.assert_allclose(h[20:-20], (h_true - h_true.mean(axis=0))[20:-20], atol=0.05)
    jj = pupil_shift_jacobian(
        lambda a, b: np.column_stack([a[:, 0] + b[:, 0], a[:, 1], b[:, 1]]),
        np.zeros((2, 2)),
        np.zeros((2, 2)),
    )
    np.testing.assert_allclose(jj[0], [[2.0, 0.0], [0.0, 1.0], [0.0, 1.0]])


def test_recentred_model_shifts_both_pupils(gp_model: GPCalibration, recording: SynthRecording) -> None:
    from backend.calibration.model import Recentred, estimate_pupil_offset

    ok = np.all(np.isfinite(recording.left_xy_px), axis=1) & np.all(
        np.isfinite(recording.right_xy_px), axis=1
    )
    left, right = recording.left_xy_px[ok][:300], recording.right_xy_px[ok][:300]
    target, _ = gp_model.predict(left, right)
    off = estimate_pupil_offset(gp_model, left + (1.5, -1.0), right + (1.5, -1.0), target)
    np.testing.assert_allclose(off, [1.5, -1.0], atol=0.1)
    rc = Recentred(gp_model, off)
    m, _ = rc.predict(left + off, right + off)
    assert np.median(np.linalg.norm(m - target, axis=1)) < 0.05
    g = rc.predict_one(_sample(left[0] + off, right[0] + off))
    assert g is not None and np.linalg.norm(np.array(g.xyz_cm) - target[0]) < 0.3
    with pytest.raises(CalibrationError):
        rc.to_bytes()
