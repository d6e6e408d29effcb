"""The head geometry (``backend.calibration.head``) and the head-pose calibration built on it,
against the simulated participant's own geometry (noise-free projections where the claim is
about the geometry, the full noisy participant where it is about the product)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.calibration.head import (
    HeadCorrection,
    fit_eye_geometry,
    quaternions_to_matrices,
    rotation_matrix,
    rotvec_of,
)
from backend.calibration.model import (
    CalibrationData,
    HeadCorrected,
    fit_calibration,
    load_model,
    with_inputs,
)
from backend.errors import CalibrationError
from backend.types import DEFAULT_WORK_VOLUME, BinocularSample, HeadPoseSample, PupilObs, Vec3
from sim.participant import (
    HeadPose,
    ParticipantParams,
    SimParticipant,
    _eyes_for,
    _rotation_zxy,
    project_pupils,
)

PARAMS = ParticipantParams.sample(2).head_free_setup()
# The head frame motion capture reports is not the participant's: its point sits 3 cm behind
# and 2 cm above the eyes, and its axes are turned (as a rigid body's would be).
FRAME_R = np.array(_rotation_zxy(20.0, 10.0, 5.0)).reshape(3, 3)
FRAME_OFFSET_CM = np.array([0.5, 3.0, 2.0])


def _frames(n: int, rng: np.random.Generator, move_cm: float, turn_deg: float, shift=(0.0, 0.0, 0.0), turn=(0.0, 0.0, 0.0)):  # type: ignore[no-untyped-def]
    """n noise-free frames: random targets in the work volume, head poses around the setup pose;
    returns pupils (n, 2) x 2, the reported head position (n, 3) and quaternion (n, 4), targets."""
    lo, hi = np.array(DEFAULT_WORK_VOLUME.min_cm), np.array(DEFAULT_WORK_VOLUME.max_cm)
    targets = lo + rng.uniform(size=(n, 3)) * (hi - lo)
    base = np.array(PARAMS.head_position_cm)
    left, right, hx, hq = [], [], [], []
    for x in targets:
        ang = np.array(turn) + rng.uniform(-turn_deg, turn_deg, 3)
        r = np.array(_rotation_zxy(*ang)).reshape(3, 3)
        cyc = base + np.array(shift) + rng.uniform(-move_cm, move_cm, 3)
        lp, rp = project_pupils(PARAMS, HeadPose(Vec3(*cyc), tuple(r.ravel())), tuple(x))  # type: ignore[arg-type]
        left.append(lp)
        right.append(rp)
        hx.append(cyc + r @ FRAME_OFFSET_CM)
        hq.append(_quat(r @ FRAME_R))
    return np.array(left), np.array(right), np.array(hx), np.array(hq), targets


def _quat(m: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(m).as_quat(scalar_first=True))


def test_rotations_round_trip_and_quaternions_match_scipy() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        v = rng.normal(size=3) * rng.uniform(0.0, 3.0)
        m = rotation_matrix(v)
        assert np.allclose(m @ m.T, np.eye(3), atol=1e-12)
        assert np.allclose(rotation_matrix(rotvec_of(m)), m, atol=1e-9)
        q = _quat(m)
        assert np.allclose(quaternions_to_matrices(q[None, :])[0], m, atol=1e-12)
    # The sim's motion capture speaks the same quaternion convention as the calibration.
    sp = SimParticipant(PARAMS, 1)
    sp.set_head_offset(Vec3(0.0, 0.0, 0.0), Vec3(10.0, -5.0, 3.0))
    sp.step(0.0, None)
    measured = sp.measure_head_pose(0.0)
    truth = np.array(sp.head_pose().rotation_head_to_world).reshape(3, 3)
    got = quaternions_to_matrices(np.array([measured.orientation_wxyz]))[0]
    assert math.degrees(float(np.linalg.norm(rotvec_of(got @ truth.T)))) < 0.3  # its 0.05 deg noise


def test_the_fit_finds_the_camera_and_the_eye_of_a_moving_head_in_any_head_frame() -> None:
    rng = np.random.default_rng(1)
    left, right, hx, hq, x = _frames(800, rng, move_cm=1.0, turn_deg=3.0)
    rot = quaternions_to_matrices(hq)
    for px, eye in zip((left, right), _eyes_for(PARAMS), strict=True):
        g = fit_eye_geometry(px, hx, rot, x, np.random.default_rng(0))
        assert g.rms_px < 0.05, g.rms_px  # Listing's law and a pinhole: the sim's own model
        assert np.linalg.norm(g.camera_cm - np.array(eye.camera.position_cm)) < 0.05  # 0.5 mm
        assert abs(g.focal_px / eye.camera.focal_px - 1.0) < 0.01
        # The eye's rotation centre, in the reported head frame.
        true_centre = FRAME_R.T @ (np.array([eye.offset_x_cm, 0.0, 0.0]) - FRAME_OFFSET_CM)
        assert np.linalg.norm(g.centre_in_head_cm - true_centre) < 0.05
        assert abs(g.pupil_radius_cm - eye.radius_cm) < 0.01


def test_pupils_are_reprojected_to_the_reference_head_and_points_move_with_the_eyes() -> None:
    rng = np.random.default_rng(2)
    left, right, hx, hq, x = _frames(800, rng, move_cm=1.0, turn_deg=3.0)
    head = HeadCorrection.fit(left, right, hx, hq, x, np.random.default_rng(0))
    # The same targets seen with the head elsewhere, and at the reference pose.
    moved = _frames(50, np.random.default_rng(3), move_cm=0.0, turn_deg=0.0, shift=(0.8, -0.5, 0.4), turn=(2.0, -2.0, 1.0))
    lm, rm, hxm, hqm, xm = moved
    rot = quaternions_to_matrices(hqm)
    lr, rr = head.to_reference(lm, rm, hxm, rot)
    ref_rot = np.broadcast_to(head.ref_rot, rot.shape)
    ref_xyz = np.broadcast_to(head.ref_xyz_cm, hxm.shape)
    # What the eyes at the reference pose would see looking the same way: the points moved there.
    x_ref = head.move_point(xm, hxm, rot, to_reference=True)
    # Round trip: moving back gives the targets, to well under a millimetre (the moved rays of
    # the two eyes are skew when the eyes moved differently: each way takes their midpoint).
    assert np.max(np.linalg.norm(head.move_point(x_ref, hxm, rot, to_reference=False) - xm, axis=1)) < 0.1
    cyc_ref = ref_xyz - np.einsum("nij,j->ni", ref_rot @ FRAME_R.T, FRAME_OFFSET_CM)
    r_ref = ref_rot @ FRAME_R.T
    expected = [project_pupils(PARAMS, HeadPose(Vec3(*c), tuple(r.ravel())), tuple(p)) for c, r, p in zip(cyc_ref, r_ref, x_ref, strict=True)]  # type: ignore[arg-type]
    el = np.array([e[0] for e in expected])
    er = np.array([e[1] for e in expected])
    # Without the correction the pupils are tens of pixels off; with it, within a pixel.
    assert np.median(np.linalg.norm(lm - el, axis=1)) > 30.0
    assert np.max(np.linalg.norm(lr - el, axis=1)) < 1.0
    assert np.max(np.linalg.norm(rr - er, axis=1)) < 1.0


def test_the_sd_grows_where_the_eyes_are_beyond_what_the_calibration_saw() -> None:
    rng = np.random.default_rng(4)
    left, right, hx, hq, x = _frames(600, rng, move_cm=0.5, turn_deg=2.0)
    head = HeadCorrection.fit(left, right, hx, hq, x, np.random.default_rng(0))
    t = np.arange(len(x)) / 60.0
    data, correction = with_inputs(CalibrationData(t, left, right, x, None, None, hx, hq), "pupil+head")
    assert isinstance(correction, HeadCorrection)
    model = HeadCorrected(fit_calibration(data, "poly"), correction)
    near = _frames(20, np.random.default_rng(5), move_cm=0.2, turn_deg=0.5)
    far = _frames(20, np.random.default_rng(5), move_cm=0.2, turn_deg=0.5, shift=(3.0, 0.0, 0.0))
    _, sd_near = model.predict(near[0], near[1], head_xyz_cm=near[2], head_q_wxyz=near[3])
    _, sd_far = model.predict(far[0], far[1], head_xyz_cm=far[2], head_q_wxyz=far[3])
    assert sd_near is not None and sd_far is not None
    assert np.all(np.linalg.norm(sd_far, axis=1) > 10.0 * np.median(np.linalg.norm(sd_near, axis=1)))
    assert np.all(head.excess_cm(far[2], quaternions_to_matrices(far[3])) > 2.0)


def test_a_head_pose_model_is_stored_and_answers_live_only_with_a_head_pose(tmp_path) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(6)
    left, right, hx, hq, x = _frames(600, rng, move_cm=0.6, turn_deg=2.0)
    t = np.arange(len(x)) / 60.0
    data, correction = with_inputs(CalibrationData(t, left, right, x, None, None, hx, hq), "auto")
    assert isinstance(correction, HeadCorrection)  # the head moved: auto takes it
    model = HeadCorrected(fit_calibration(data, "poly"), correction)
    loaded = load_model(model.to_bytes())
    assert isinstance(loaded, HeadCorrected)
    m1, _ = model.predict(left[:10], right[:10], head_xyz_cm=hx[:10], head_q_wxyz=hq[:10])
    m2, _ = loaded.predict(left[:10], right[:10], head_xyz_cm=hx[:10], head_q_wxyz=hq[:10])
    assert np.allclose(m1, m2)
    assert np.median(np.linalg.norm(m1 - x[:10], axis=1)) < 1.0
    sample = BinocularSample(1.0, PupilObs(*left[0], True), PupilObs(*right[0], True))
    assert loaded.predict_one(sample) is None  # no head pose: no gaze
    lost = BinocularSample(1.0, sample.left, sample.right, HeadPoseSample.lost(1.0))
    assert loaded.predict_one(lost) is None
    posed = BinocularSample(1.0, sample.left, sample.right, HeadPoseSample(1.0, Vec3(*hx[0]), tuple(hq[0])))  # type: ignore[arg-type]
    point = loaded.predict_one(posed)
    assert point is not None and np.allclose(point.xyz_cm, m1[0])
    with pytest.raises(CalibrationError, match="fitted with the head pose"):
        loaded.predict(left[:3], right[:3])


def test_inputs_choose_the_head_pose_only_where_it_can_be_learnt() -> None:
    rng = np.random.default_rng(7)
    left, right, hx, hq, x = _frames(400, rng, move_cm=0.01, turn_deg=0.02)  # a head held still
    t = np.arange(len(x)) / 60.0
    still = CalibrationData(t, left, right, x, None, None, hx, hq)
    assert with_inputs(still, "auto")[1] is None
    with pytest.raises(CalibrationError, match="head pose was asked for"):
        with_inputs(CalibrationData(t, left, right, x), "pupil+head")
    with pytest.raises(CalibrationError, match="position and its orientation"):
        CalibrationData(t, left, right, x, None, None, hx, None)


def test_the_live_path_on_plain_floats_gives_what_the_arrays_give() -> None:
    """GP calibrations answer live through ``LiveHeadCorrection`` (plain floats); files through
    the arrays. Both, with the sd's growth beyond the calibrated head movements, must agree."""
    rng = np.random.default_rng(8)
    left, right, hx, hq, x = _frames(500, rng, move_cm=0.6, turn_deg=2.0)
    t = np.arange(len(x)) / 60.0
    data, correction = with_inputs(CalibrationData(t, left, right, x, None, None, hx, hq), "pupil+head")
    assert isinstance(correction, HeadCorrection)
    model = HeadCorrected(fit_calibration(data, "gp", rng=np.random.default_rng(0)), correction)
    near = _frames(15, np.random.default_rng(9), move_cm=0.5, turn_deg=1.5)
    far = _frames(15, np.random.default_rng(9), move_cm=0.5, turn_deg=1.5, shift=(1.5, -1.0, 0.5))
    for lp, rp, px, pq, _ in (near, far):
        mean, sd = model.predict(lp, rp, head_xyz_cm=px, head_q_wxyz=pq)
        assert sd is not None
        for i in range(len(lp)):
            pose = HeadPoseSample(float(i), Vec3(*px[i]), tuple(float(v) for v in pq[i]))  # type: ignore[arg-type]
            live = model.predict_one(
                BinocularSample(float(i), PupilObs(float(lp[i, 0]), float(lp[i, 1]), True), PupilObs(float(rp[i, 0]), float(rp[i, 1]), True), pose)
            )
            assert live is not None
            assert np.allclose(live.xyz_cm, mean[i], atol=1e-4), (live.xyz_cm, mean[i])
            assert np.allclose(live.sd_cm, sd[i], rtol=1e-3, atol=1e-4), (live.sd_cm, sd[i])
