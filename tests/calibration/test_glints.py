"""Issue 14 part 1 and 3: the glint-measured head shift taken out of the pupils.

On the real simulated participant (``sim/participant.py``, physics glints): a head that moved
half a millimetre after the calibration costs a pupil-only calibration centimetres, and the
glint-corrected one keeps its accuracy; the live path and the file path agree; the stored
model keeps the correction and refuses rows without glints.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from backend.calibration.evaluation import evaluate_fixations
from backend.calibration.glints import GlintHeadCorrection
from backend.calibration.model import (
    CalibrationData,
    GlintCorrected,
    fit_calibration,
    load_model,
    with_inputs,
)
from backend.calibration.trajectory import calibration_trajectory, validation_plan, validation_points
from backend.errors import CalibrationError
from backend.types import DEFAULT_WORK_VOLUME, BinocularSample, PupilObs, Vec3
from sim.participant import NoiseParams, ParticipantParams, SimParticipant

pytestmark = pytest.mark.slow

# Measurement noise as documented, no drift: the head moves only where the test moves it.
NOISE = dataclasses.replace(NoiseParams(), head_translation_sd_mm=0.0, head_rotation_sd_deg=0.0)


def _xy(o: PupilObs) -> tuple[float, float]:
    return (o.x_px, o.y_px) if o.valid else (math.nan, math.nan)


def _cr(o: PupilObs) -> tuple[float, float]:
    return (o.cr_x_px, o.cr_y_px) if o.has_cr else (math.nan, math.nan)


def _arrays(samples: list[BinocularSample]) -> tuple[np.ndarray, ...]:
    return (
        np.array([s.t_s for s in samples]),
        np.array([_xy(s.left) for s in samples]),
        np.array([_xy(s.right) for s in samples]),
        np.array([_cr(s.left) for s in samples]),
        np.array([_cr(s.right) for s in samples]),
    )


@pytest.fixture(scope="module")
def session():  # type: ignore[no-untyped-def]
    """A 60-s calibration path (the marker seen without lag), then 6 validation fixations after
    the head has moved by 0.5 mm sideways and 0.3 mm down."""
    params = ParticipantParams.sample(4, noise=NOISE)
    sp = SimParticipant(params, 4)
    rate = sp.camera_rate_hz
    rng = np.random.default_rng(3)
    traj = calibration_trajectory(DEFAULT_WORK_VOLUME, rng, target_duration_s=60.0)
    t = np.arange(int((1.0 + traj.duration_s) * rate)) / rate
    target = traj.positions_at(t - 1.0)
    cal = [sp.step(float(tt), Vec3(*p)) for tt, p in zip(t, target, strict=True)]
    tc, lc, rc, lcr, rcr = _arrays(cal)
    data = CalibrationData(tc, lc, rc, target, lcr, rcr)
    sp.set_head_offset(Vec3(0.05, 0.0, -0.03))
    points = validation_points(DEFAULT_WORK_VOLUME, 6, rng, trajectory=traj)
    t0 = float(t[-1]) + 1.0 / rate
    plan = validation_plan(points, tuple(target[-1]), t0_s=t0)
    tv = t0 + np.arange(int(plan.trajectory.duration_s * rate)) / rate
    val = [sp.step(float(tt), Vec3(*p)) for tt, p in zip(tv, plan.trajectory.positions_at(tv - t0), strict=True)]
    return data, val, plan.windows


def test_a_head_that_moved_half_a_millimetre_costs_pupils_centimetres_and_glints_little(session) -> None:  # type: ignore[no-untyped-def]
    data, val, windows = session
    tv, lv, rv, lcrv, rcrv = _arrays(val)
    pupil_model = fit_calibration(data, "gp", rng=np.random.default_rng(0))
    pupil_err = evaluate_fixations(pupil_model, tv, lv, rv, windows).euclid_mean_cm
    corrected, correction = with_inputs(data, "pupil+cr")
    assert correction is not None
    glint_model = fit_calibration(corrected, "gp", rng=np.random.default_rng(0))
    lv2, rv2 = correction.correct(tv, lv, rv, lcrv, rcrv)
    glint_err = evaluate_fixations(glint_model, tv, lv2, rv2, windows).euclid_mean_cm
    # 0.5 mm of head moves both pupils by ~5 px: centimetres of gaze for pupils alone.
    assert pupil_err > 2.0, pupil_err
    assert glint_err < 0.5 * pupil_err and glint_err < 1.5, (glint_err, pupil_err)


def test_the_live_path_applies_the_same_correction_as_the_file_path(session) -> None:  # type: ignore[no-untyped-def]
    data, val, _windows = session
    corrected, correction = with_inputs(data, "pupil+cr")
    assert correction is not None
    model = GlintCorrected(fit_calibration(corrected, "poly"), correction)
    tv, lv, rv, lcrv, rcrv = _arrays(val)
    batch, _ = model.predict(lv, rv, t_s=tv, left_cr_px=lcrv, right_cr_px=rcrv)
    live = np.full_like(batch, np.nan)
    for i, s in enumerate(val):
        p = model.predict_one(s)
        if p is not None:
            live[i] = tuple(p.xyz_cm)
    both = np.all(np.isfinite(live), axis=1) & np.all(np.isfinite(batch), axis=1)
    assert both.sum() > 0.9 * len(val)
    np.testing.assert_allclose(live[both], batch[both], atol=1e-6)
    # A frame without a glint (a fixation's centroid) keeps the head estimate it had.
    last = val[-1]
    bare = BinocularSample(
        last.t_s, PupilObs(last.left.x_px, last.left.y_px, True), PupilObs(last.right.x_px, last.right.y_px, True)
    )
    p = model.predict_one(bare)
    assert p is not None and np.allclose(tuple(p.xyz_cm), live[-1], atol=0.05)


def test_a_stored_glint_calibration_keeps_its_correction_and_refuses_rows_without_glints(session) -> None:  # type: ignore[no-untyped-def]
    data, val, _windows = session
    corrected, correction = with_inputs(data, "auto")
    assert correction is not None  # the simulated tracker sees a glint in ~99 % of frames
    model = GlintCorrected(fit_calibration(corrected, "poly"), correction)
    loaded = load_model(model.to_bytes())
    assert isinstance(loaded, GlintCorrected) and loaded.info["inputs"] == "pupil+cr"
    tv, lv, rv, lcrv, rcrv = _arrays(val)
    a, _ = model.predict(lv, rv, t_s=tv, left_cr_px=lcrv, right_cr_px=rcrv)
    b, _ = loaded.predict(lv, rv, t_s=tv, left_cr_px=lcrv, right_cr_px=rcrv)
    np.testing.assert_array_equal(a, b)
    with pytest.raises(CalibrationError, match="left_cr_x_px"):
        loaded.predict(lv, rv)
    # Out of time order, the causal correction has no meaning: refused.
    with pytest.raises(CalibrationError, match="time order"):
        loaded.predict(lv[::-1], rv[::-1], t_s=tv[::-1], left_cr_px=lcrv[::-1], right_cr_px=rcrv[::-1])


def test_inputs_auto_uses_glints_only_where_the_tracker_has_them(session) -> None:  # type: ignore[no-untyped-def]
    data, _val, _windows = session
    bare = CalibrationData(data.t_s, data.left_xy_px, data.right_xy_px, data.target_xyz_cm)
    assert with_inputs(bare, "auto")[1] is None
    with pytest.raises(CalibrationError, match="has none"):
        with_inputs(bare, "pupil+cr")
    # Glints in only a fifth of the frames: auto calibrates on the pupils.
    sparse_l = data.left_cr_px.copy()
    sparse_l[np.arange(len(sparse_l)) % 5 != 0] = np.nan
    sparse = CalibrationData(data.t_s, data.left_xy_px, data.right_xy_px, data.target_xyz_cm, sparse_l, data.right_cr_px)
    assert with_inputs(sparse, "auto")[1] is None
    with pytest.raises(CalibrationError, match="one of"):
        with_inputs(data, "glints please")
    with pytest.raises(CalibrationError, match="both eyes"):
        CalibrationData(data.t_s, data.left_xy_px, data.right_xy_px, data.target_xyz_cm, data.left_cr_px, None)


def test_a_correction_with_too_few_glint_frames_says_which_eye() -> None:
    rng = np.random.default_rng(0)
    p = rng.normal(160.0, 10.0, (200, 2))
    g = p + rng.normal(0.0, 1.0, (200, 2))
    none = np.full_like(g, np.nan)
    with pytest.raises(CalibrationError, match="right eye camera"):
        GlintHeadCorrection.fit(p, p, g, none)


def test_a_frame_beyond_the_calibrated_range_does_not_move_the_head_estimate(session) -> None:  # type: ignore[no-untyped-def]
    data, val, _windows = session
    _corrected, correction = with_inputs(data, "pupil+cr")
    assert correction is not None
    live = correction.live()
    s = val[len(val) // 2]
    before = live.shift(0, s.t_s, s.left.x_px, s.left.y_px, s.left.cr_x_px, s.left.cr_y_px)
    # A glint 40 px from where any calibration frame had it: the quadratic would extrapolate.
    after = live.shift(0, s.t_s + 0.01, s.left.x_px, s.left.y_px, s.left.cr_x_px + 40.0, s.left.cr_y_px)
    assert after == before
    far = np.array([[s.left.x_px, s.left.y_px]]), np.array([[s.left.cr_x_px + 40.0, s.left.cr_y_px]])
    assert np.all(np.isnan(correction.head_shift_px(0, *far)))


def test_inputs_beyond_what_the_calibration_saw_get_an_sd_the_safety_gate_refuses(session) -> None:  # type: ignore[no-untyped-def]
    """Issue 14 part 6: outside the calibrated inputs the GP's own sd saturates while its mean
    extrapolates; the sd now grows with the distance, live and in files alike."""
    data, val, _windows = session
    model = fit_calibration(data, "gp", rng=np.random.default_rng(0))
    _t, lv, rv, _lc, _rc = _arrays(val)
    ok = np.all(np.isfinite(lv), axis=1) & np.all(np.isfinite(rv), axis=1)
    _m, sd_in = model.predict(lv[ok], rv[ok])
    assert np.median(np.linalg.norm(sd_in, axis=1)) < 3.0  # inside: usable
    # Vergence far beyond the calibration: the eyes 25 px further apart than at the nearest target.
    far_l, far_r = lv[ok][:50] + [12.5, 0.0], rv[ok][:50] - [12.5, 0.0]
    _m, sd_far = model.predict(far_l, far_r)
    assert np.all(np.linalg.norm(sd_far, axis=1) > 3.0), np.linalg.norm(sd_far, axis=1)
    s = val[np.flatnonzero(ok)[0]]
    live = model.predict_one(
        BinocularSample(
            s.t_s,
            PupilObs(s.left.x_px + 12.5, s.left.y_px, True),
            PupilObs(s.right.x_px - 12.5, s.right.y_px, True),
        )
    )
    batch_m, batch_sd = model.predict(
        np.array([[s.left.x_px + 12.5, s.left.y_px]]), np.array([[s.right.x_px - 12.5, s.right.y_px]]), exact=False
    )
    assert live is not None and live.sd_norm_cm > 3.0
    np.testing.assert_allclose(tuple(live.sd_cm), batch_sd[0], rtol=1e-6)
    np.testing.assert_allclose(tuple(live.xyz_cm), batch_m[0], atol=1e-6)
