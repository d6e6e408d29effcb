"""The simulated participant: determinism, geometry, dynamics, artefacts, speed."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from backend.types import DEFAULT_WORK_VOLUME, BinocularSample, Vec3
from sim.oculomotor import OculomotorParams, main_sequence_duration_s
from sim.participant import (
    HeadPose,
    NoiseParams,
    ParticipantParams,
    SimParticipant,
    build_cameras,
    project_pupils,
)

RATE_HZ = 120.0
CENTRE = DEFAULT_WORK_VOLUME.centre_cm
QUIET = NoiseParams.zero()


def run(
    sp: SimParticipant, duration_s: float, target: Callable[[float], Vec3 | None], rate_hz: float = RATE_HZ
) -> list[BinocularSample]:
    return [sp.step(i / rate_hz, target(i / rate_hz)) for i in range(int(round(duration_s * rate_hz)))]


def as_array(samples: list[BinocularSample]) -> np.ndarray:
    """Rows: t, lx, ly, lvalid, lconf, ldiam, rx, ry, rvalid, rconf, rdiam."""
    return np.array(
        [
            (
                s.t_s,
                s.left.x_px,
                s.left.y_px,
                s.left.valid,
                s.left.confidence,
                s.left.diameter_px,
                s.right.x_px,
                s.right.y_px,
                s.right.valid,
                s.right.confidence,
                s.right.diameter_px,
            )
            for s in samples
        ]
    )


def runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True."""
    out = []
    i = 0
    n = len(mask)
    while i < n:
        if mask[i]:
            j = i
            while j < n and mask[j]:
                j += 1
            out.append((i, j - i))
            i = j
        else:
            i += 1
    return out


def only(**kw: Any) -> NoiseParams:
    """Zero noise except the given fields."""
    return dataclasses.replace(QUIET, **kw)


def moving_target(t: float) -> Vec3:
    return Vec3(12.0 * math.sin(0.7 * t), 30.0 + 8.0 * math.sin(0.31 * t), 18.0 + 10.0 * math.cos(0.5 * t))


# ------------------------------------------------------------------ determinism


def test_same_seed_gives_same_participant_and_samples() -> None:
    assert ParticipantParams.sample(5) == ParticipantParams.sample(5)
    assert ParticipantParams.sample(5) != ParticipantParams.sample(6)
    params = ParticipantParams.sample(5)
    a = as_array(run(SimParticipant(params, 11), 5.0, moving_target))
    b = as_array(run(SimParticipant(params, 11), 5.0, moving_target))
    c = as_array(run(SimParticipant(params, 12), 5.0, moving_target))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(np.nan_to_num(a), np.nan_to_num(c))


def test_sampled_participants_are_plausible_and_vary() -> None:
    ps = [ParticipantParams.sample(s) for s in range(60)]
    ipd = np.array([p.interpupillary_distance_mm for p in ps])
    kappa = np.array([p.kappa_nasal_left_deg for p in ps])
    gain = np.array([p.oculomotor.pursuit_gain for p in ps])
    blink = np.array([p.blink_rate_per_min for p in ps])
    assert ipd.min() >= 56.0 and ipd.max() <= 70.0 and ipd.std() > 1.5
    assert 3.5 < kappa.mean() < 6.5 and kappa.std() > 0.5
    assert gain.max() < 1.0 and gain.min() > 0.7 and gain.std() > 0.01
    assert blink.min() >= 10.0 and blink.max() <= 20.0 and blink.std() > 1.0
    pupil = np.array([p.pupil_diameter_mm for p in ps])
    assert pupil.min() >= 3.0 and pupil.max() <= 5.0


# ------------------------------------------------------------------ geometry


def test_nearer_target_decreases_left_minus_right_pupil_x() -> None:
    # The cameras face the participant, so image x runs along world +x (the participant's
    # left): converging eyes move the left pupil to smaller x and the right one to larger x.
    params = ParticipantParams()
    head = HeadPose.default(params)
    for x, z in ((0.0, 18.0), (-15.0, 5.0), (15.0, 30.0)):
        diffs = []
        for y in np.linspace(20.0, 40.0, 11):  # y grows towards the participant
            left, right = project_pupils(params, head, Vec3(x, float(y), z))
            diffs.append(left.x_px - right.x_px)
        assert np.all(np.diff(diffs) < 0.0), diffs
        assert diffs[0] - diffs[-1] > 3.0  # ~3-4 deg of vergence on a 10.5 mm lever at 10 px/mm


def test_looking_right_and_up_moves_both_pupils_the_same_way() -> None:
    params = ParticipantParams()
    head = HeadPose.default(params)
    xs = [project_pupils(params, head, Vec3(float(x), 30.0, 18.0)) for x in np.linspace(-20, 20, 9)]
    for eye in (0, 1):
        assert np.all(np.diff([p[eye].x_px for p in xs]) > 2.0)
    zs = [project_pupils(params, head, Vec3(0.0, 30.0, float(z))) for z in np.linspace(3, 33, 7)]
    for eye in (0, 1):
        assert np.all(np.diff([p[eye].y_px for p in zs]) < -2.0)  # image y points down


@pytest.mark.parametrize("seed", range(12))
def test_pupils_stay_inside_the_image_over_the_whole_work_volume(seed: int) -> None:
    params = ParticipantParams.sample(seed)
    lo, hi = DEFAULT_WORK_VOLUME.min_cm, DEFAULT_WORK_VOLUME.max_cm
    grid = [
        Vec3(float(x), float(y), float(z))
        for x in np.linspace(lo.x, hi.x, 5)
        for y in np.linspace(lo.y, hi.y, 5)
        for z in np.linspace(lo.z, hi.z, 5)
    ]
    cams = build_cameras(params)
    for dx in (-0.1, 0.0, 0.1):  # +-1 mm of head displacement on top
        head = HeadPose.from_angles(
            Vec3(params.head_position_cm.x + dx, 75.0 - dx, 25.0 + dx), yaw_deg=10 * dx
        )
        for p in grid:
            for cam, px in zip(cams, project_pupils(params, head, p), strict=True):
                assert 10.0 <= px.x_px <= cam.width_px - 11.0, (p, px)
                assert 10.0 <= px.y_px <= cam.height_px - 11.0, (p, px)


def test_cameras_are_fixed_in_front_of_and_below_each_eye() -> None:
    params = ParticipantParams()
    eyes = HeadPose.default(params).eye_centres_world_cm(params.interpupillary_distance_mm)
    for cam, eye in zip(build_cameras(params), eyes, strict=True):
        d = cam.position_cm - eye
        assert 5.0 <= d.norm() <= 7.0
        assert d.y < 0 and d.z < 0  # towards the robot and below
        # The eye's rotation centre projects near the image centre.
        x, y, depth = cam.project(eye)
        assert depth > 0 and abs(x - cam.cx_px) < 60 and abs(y - cam.cy_px) < 80
    # Head motion moves the pupils in the image (the camera does not move with the head).
    sp = SimParticipant(ParticipantParams(noise=QUIET), 0)
    a = sp.step(0.0, CENTRE)
    sp.set_head_offset(Vec3(0.05, 0.0, 0.0))  # 0.5 mm to the right
    b = sp.step(1 / RATE_HZ, None)
    assert 3.0 < b.left.x_px - a.left.x_px < 7.0
    assert 3.0 < b.right.x_px - a.right.x_px < 7.0


def test_kappa_moves_the_pupils_temporally_but_not_the_fixation_point() -> None:
    base = ParticipantParams(noise=QUIET)
    more = dataclasses.replace(base, kappa_nasal_left_deg=7.0, kappa_nasal_right_deg=7.0)
    target = Vec3(5.0, 30.0, 10.0)
    sp0, sp1 = SimParticipant(base, 1), SimParticipant(more, 1)
    sp0.step(0.0, target)
    sp1.step(0.0, target)
    (l0, r0), (l1, r1) = sp0.pupil_centres_world_cm, sp1.pupil_centres_world_cm
    # The optical axis lies temporal of the visual axis: 2 deg more kappa moves each pupil
    # ~0.37 mm temporally (the left eye's temporal side is +x, the right eye's -x).
    lever_cm = base.rotation_centre_to_pupil_mm / 10.0 * math.radians(2.0)
    assert l1.x - l0.x == pytest.approx(lever_cm, rel=0.1)
    assert r0.x - r1.x == pytest.approx(lever_cm, rel=0.1)
    for sp in (sp0, sp1):
        assert sp.true_fixation_point_cm().distance_to(target) < 1e-6


def test_strabismus_deviates_one_eye_and_moves_the_fixation_point() -> None:
    base = ParticipantParams(noise=QUIET)
    squint = dataclasses.replace(base, strabismus_eye="right", strabismus_nasal_deg=3.0)
    target = Vec3(0.0, 30.0, 18.0)
    sp0, sp1 = SimParticipant(base, 0), SimParticipant(squint, 0)
    sp0.step(0.0, target)
    sp1.step(0.0, target)
    assert sp0.true_fixation_point_cm().distance_to(target) < 1e-6
    # Esotropia: the visual axes cross in front of the target.
    assert sp1.true_fixation_point_cm().y > target.y + 3.0
    (l0, r0), (l1, r1) = sp0.pupil_centres_world_cm, sp1.pupil_centres_world_cm
    assert l1 == l0
    assert r1.x - r0.x == pytest.approx(base.rotation_centre_to_pupil_mm / 10.0 * math.radians(3.0), rel=0.1)
    # The deviated eye's camera was centred on it at setup, the other camera is unchanged.
    assert build_cameras(squint)[0] == build_cameras(base)[0]


# ------------------------------------------------------------------ dynamics


def test_pursuit_gain_is_below_one_and_lags_about_100_ms() -> None:
    params = ParticipantParams(noise=QUIET)
    sp = SimParticipant(params, 0)
    rate = 500.0

    def target(t: float) -> Vec3:
        return Vec3(-15.0 + 8.0 * max(0.0, t - 1.0), 30.0, 18.0)  # 8 cm/s from t = 1 s

    ts, eye_az, tgt_az = [], [], []
    for i in range(int(4.0 * rate)):
        t = i / rate
        sp.step(t, target(t))
        ts.append(t)
        eye_az.append(sp.oculomotor.version_az_deg)
        c = sp.eye_centres_world_cm
        mid = Vec3((c[0].x + c[1].x) / 2, (c[0].y + c[1].y) / 2, (c[0].z + c[1].z) / 2)
        d = target(t) - mid
        tgt_az.append(math.degrees(math.atan2(d.x, -d.y)))
    t_arr = np.array(ts)
    v_eye = np.gradient(np.array(eye_az), t_arr)
    v_tgt = np.gradient(np.array(tgt_az), t_arr)
    in_saccade = np.zeros_like(t_arr, dtype=bool)
    for s in sp.oculomotor.saccades:
        in_saccade |= (t_arr >= s.onset_s - 0.01) & (t_arr <= s.onset_s + s.duration_s + 0.01)
    steady = (t_arr > 1.5) & (t_arr < 3.8) & ~in_saccade
    gain = float(np.median(v_eye[steady] / v_tgt[steady]))
    assert 0.8 < gain < 0.97
    assert gain == pytest.approx(params.oculomotor.pursuit_gain, abs=0.03)
    onset = t_arr[(t_arr > 1.0) & (v_eye > 0.5 * gain * v_tgt[np.searchsorted(t_arr, 1.5)])][0]
    assert 0.08 <= onset - 1.0 <= 0.15
    # The position error is kept bounded by catch-up saccades.
    assert any(s.kind != "micro" for s in sp.oculomotor.saccades if 1.1 < s.onset_s < 3.9)


@pytest.mark.parametrize("jump_deg", [5.0, 10.0, 20.0])
def test_target_jump_triggers_a_main_sequence_saccade_after_a_latency(jump_deg: float) -> None:
    params = ParticipantParams(noise=QUIET)
    sp = SimParticipant(params, 0)
    rate = 2000.0
    dist = 75.0 - 30.0
    x1 = dist * math.tan(math.radians(jump_deg))

    ts, az = [], []
    for i in range(int(2.0 * rate)):
        t = i / rate
        sp.step(t, Vec3(0.0 if t < 1.0 else x1, 30.0, 25.0))
        ts.append(t)
        az.append(sp.oculomotor.version_az_deg)
    t_arr = np.array(ts)
    speed = np.abs(np.gradient(np.array(az), t_arr))
    fast = np.nonzero(speed > 20.0)[0]
    start, end = t_arr[fast[0]], t_arr[fast[-1]]
    latency = start - 1.0
    assert 0.15 <= latency <= 0.25
    amplitude = az[-1] - az[0]
    assert amplitude == pytest.approx(jump_deg, rel=0.05)
    expected = 0.0022 * amplitude + 0.021
    # Above 20 deg/s a minimum-jerk saccade spends ~85-90 % of its duration.
    assert 0.8 * expected <= end - start <= 1.0 * expected
    assert speed.max() == pytest.approx(1.875 * amplitude / expected, rel=0.05)
    assert main_sequence_duration_s(amplitude, params.oculomotor) == pytest.approx(expected)


def test_saccades_are_yoked_and_seen_in_both_pupils() -> None:
    sp = SimParticipant(ParticipantParams(noise=QUIET), 0)
    a = as_array(run(sp, 2.0, lambda t: Vec3(-10.0 if t < 1.0 else 10.0, 30.0, 18.0)))
    jump_l = np.nonzero(np.abs(np.diff(a[:, 1])) > 2.0)[0]
    jump_r = np.nonzero(np.abs(np.diff(a[:, 6])) > 2.0)[0]
    assert len(jump_l) > 0
    np.testing.assert_array_equal(jump_l, jump_r)
    assert 1.15 <= a[jump_l[0], 0] <= 1.26


def test_fixation_shows_drift_and_microsaccades_at_literature_scale() -> None:
    noise = only(oculomotor_noise_scale=1.0)
    sp = SimParticipant(ParticipantParams(noise=noise), 4)
    target = Vec3(5.0, 30.0, 18.0)
    az = []
    for i in range(int(60 * RATE_HZ)):
        sp.step(i / RATE_HZ, target)
        az.append(sp.oculomotor.version_az_deg)
    micro = [s for s in sp.oculomotor.saccades if s.kind == "micro"]
    rate = len(micro) / 60.0
    assert 1.0 <= rate <= 2.0
    assert max(s.amplitude_deg for s in micro) < 1.0
    assert 0.05 < np.median([s.amplitude_deg for s in micro]) < 0.5
    # Gaze wanders by arcminutes, not degrees.
    sd_arcmin = 60.0 * float(np.std(az))
    assert 2.0 < sd_arcmin < 20.0
    # Without oculomotor noise: no microsaccades at all.
    quiet = SimParticipant(ParticipantParams(noise=QUIET), 4)
    run(quiet, 10.0, lambda t: target)
    assert len(quiet.oculomotor.saccades) == 0


def test_vergence_follows_a_depth_step_after_a_latency() -> None:
    sp = SimParticipant(ParticipantParams(noise=QUIET), 0)
    vh = []
    samples = []
    for i in range(int(3 * RATE_HZ)):
        t = i / RATE_HZ
        samples.append(sp.step(t, Vec3(0.0, 20.0 if t < 1.0 else 40.0, 18.0)))
        vh.append(sp.oculomotor.vergence_h_deg)
    t_arr = np.array([s.t_s for s in samples])
    v = np.array(vh)
    moved = t_arr[np.abs(v - v[0]) > 0.05][0]
    assert 0.13 <= moved - 1.0 <= 0.2
    assert v[-1] - v[0] == pytest.approx(math.degrees(6.3 / 35.0 - 6.3 / 55.0), rel=0.05)
    assert sp.true_fixation_point_cm().distance_to(Vec3(0.0, 40.0, 18.0)) < 0.2


# ------------------------------------------------------------------ artefacts


def test_spontaneous_blinks_invalidate_both_eyes_for_100_to_400_ms() -> None:
    params = ParticipantParams(noise=only(blink_rate_scale=1.0))
    a = as_array(run(SimParticipant(params, 2), 120.0, lambda t: CENTRE))
    left_lost, right_lost = a[:, 3] == 0, a[:, 8] == 0
    np.testing.assert_array_equal(left_lost, right_lost)
    blinks = runs_of(left_lost)
    expected = params.blink_rate_per_min * 2.0
    assert 0.5 * expected <= len(blinks) <= 1.5 * expected
    frame = 1.0 / RATE_HZ
    normal_diam = np.nanmedian(a[:, 5])
    normal_conf = np.nanmedian(a[:, 4])
    for start, n in blinks:
        assert 0.1 - frame <= n * frame <= 0.4 + frame
        if start < 3 or start + n + 3 > len(a):
            continue
        # Partial closure around the blink: a smaller, less sure pupil.
        before, after = a[start - 1], a[start + n]
        for row in (before, after):
            assert row[5] < 0.95 * normal_diam and row[4] < 0.95 * normal_conf
            assert row[10] < 0.95 * normal_diam
        assert a[start + n + 1, 5] < normal_diam  # opening is slower than closing


def test_scheduled_blink_invalidates_both_eyes_for_its_duration() -> None:
    sp = SimParticipant(ParticipantParams(noise=QUIET), 0)
    sp.schedule_blink(1.0, 0.25)
    a = as_array(run(sp, 2.0, moving_target))
    t = a[:, 0]
    inside = (t >= 1.0) & (t < 1.25)
    np.testing.assert_array_equal(a[:, 3] == 0, inside)
    np.testing.assert_array_equal(a[:, 8] == 0, inside)


@pytest.mark.parametrize("eye", ["left", "right"])
def test_wink_invalidates_only_the_requested_eye_and_the_other_keeps_tracking(eye: str) -> None:
    params = ParticipantParams(noise=QUIET)
    winking = SimParticipant(params, 0)
    winking.schedule_wink(eye, 1.0, 0.5)  # type: ignore[arg-type]
    a = as_array(run(winking, 2.0, moving_target))
    b = as_array(run(SimParticipant(params, 0), 2.0, moving_target))
    t = a[:, 0]
    inside = (t >= 1.0) & (t < 1.5)
    wink_col, other_cols = (3, slice(6, 11)) if eye == "left" else (8, slice(1, 6))
    other_valid = 8 if eye == "left" else 3
    np.testing.assert_array_equal(a[:, wink_col] == 0, inside)
    assert np.all(a[:, other_valid] == 1)
    # The open eye is exactly as it would be without the wink, and it moves meanwhile.
    np.testing.assert_array_equal(a[:, other_cols], b[:, other_cols])
    x_col = 6 if eye == "left" else 1
    assert np.ptp(a[inside, x_col]) > 2.0


@pytest.mark.parametrize("fraction", [0.01, 0.04])
def test_data_loss_rate_is_near_the_configured_one(fraction: float) -> None:
    params = ParticipantParams(noise=only(data_loss_fraction=fraction, pixel_noise_sd_px=0.4))
    a = as_array(run(SimParticipant(params, 9), 240.0, lambda t: CENTRE))
    left, right = a[:, 3] == 0, a[:, 8] == 0
    for lost in (left, right):
        assert lost.mean() == pytest.approx(fraction, rel=0.3)
        lengths = [n for _, n in runs_of(lost)]
        assert 1 in lengths and max(lengths) > 1  # single drops and bursts
        assert max(lengths) <= 2 * params.noise.data_loss_burst_max_frames  # two may touch
    # The two eyes drop independently.
    assert (left & right).mean() < 3 * fraction * fraction + 0.002


def test_outliers_are_rare_glint_detections_with_a_large_offset() -> None:
    params = ParticipantParams(noise=only(outlier_prob_per_frame=0.02))
    sp = SimParticipant(params, 3)
    a = as_array(run(sp, 60.0, lambda t: Vec3(15.0, 25.0, 5.0)))
    clean = project_pupils(params, HeadPose.default(params), Vec3(15.0, 25.0, 5.0))
    off_l = np.hypot(a[:, 1] - clean[0].x_px, a[:, 2] - clean[0].y_px)
    outliers = off_l > 1e-6
    assert outliers.mean() == pytest.approx(0.02, rel=0.35)
    assert np.all(off_l[outliers] > 5.0)  # the glint is millimetres away from the pupil centre
    assert np.all(a[outliers, 5] < 0.5 * np.nanmedian(a[:, 5]))  # and small
    assert np.all(a[outliers, 3] == 1)  # the detector does not know


def test_pixel_noise_has_the_configured_spread() -> None:
    params = ParticipantParams(noise=only(pixel_noise_sd_px=0.4))
    a = as_array(run(SimParticipant(params, 1), 30.0, lambda t: CENTRE))
    clean = project_pupils(params, HeadPose.default(params), CENTRE)
    assert np.std(a[:, 1] - clean[0].x_px) == pytest.approx(0.4, rel=0.1)
    assert np.std(a[:, 7] - clean[1].y_px) == pytest.approx(0.4, rel=0.1)
    assert abs(np.mean(a[:, 1] - clean[0].x_px)) < 0.05


def test_head_drift_is_slow_sub_millimetre_and_can_be_switched_off() -> None:
    drift = only(head_translation_sd_mm=0.3, head_rotation_sd_deg=0.1)
    sp = SimParticipant(ParticipantParams(noise=drift), 5)
    pos = []
    for i in range(int(300 * RATE_HZ)):
        sp.step(i / RATE_HZ, CENTRE)
        if i % 12 == 0:
            pos.append(sp.head_pose().position_cm)
    offs_mm = (np.array(pos) - np.array(ParticipantParams().head_position_cm)) * 10.0
    assert 0.05 < np.abs(offs_mm).max() < 1.5
    assert 0.08 < offs_mm.std() < 0.6
    # Slow: steps over 0.1 s are small compared with the spread.
    assert np.diff(offs_mm, axis=0).std() < 0.2 * offs_mm.std()
    still = SimParticipant(ParticipantParams(noise=QUIET), 5)
    run(still, 10.0, lambda t: CENTRE)
    assert still.head_pose() == HeadPose.default(ParticipantParams())


# ------------------------------------------------------------------ zero noise, API


def test_zero_noise_is_noiseless_and_the_same_for_every_seed() -> None:
    params = ParticipantParams.sample(3, noise=NoiseParams.zero())
    a = as_array(run(SimParticipant(params, 1), 20.0, moving_target))
    b = as_array(run(SimParticipant(params, 2), 20.0, moving_target))
    np.testing.assert_array_equal(a, b)
    assert np.all(a[:, 3] == 1) and np.all(a[:, 8] == 1)
    # On a still target the signal is exactly the geometry.
    target = Vec3(-8.0, 36.0, 7.0)
    c = as_array(run(SimParticipant(params, 1), 5.0, lambda t: target))
    clean = project_pupils(params, HeadPose.default(params), target)
    np.testing.assert_allclose(c[:, 1], clean[0].x_px, atol=1e-9)
    np.testing.assert_allclose(c[:, 7], clean[1].y_px, atol=1e-9)
    assert np.ptp(c[:, 5]) == 0.0 and np.ptp(c[:, 4]) == 0.0
    # Scaling by zero is the same as zero().
    assert NoiseParams().scaled(0.0) == NoiseParams.zero()


def test_target_none_keeps_the_last_target_and_time_must_increase() -> None:
    sp = SimParticipant(ParticipantParams(noise=QUIET), 0)
    sp.step(0.0, Vec3(10.0, 30.0, 10.0))
    for i in range(1, 120):
        sp.step(i / RATE_HZ, None)
    assert sp.target_cm == Vec3(10.0, 30.0, 10.0)
    assert sp.true_fixation_point_cm().distance_to(Vec3(10.0, 30.0, 10.0)) < 1e-6
    with pytest.raises(ValueError):
        sp.step(119 / RATE_HZ, None)
    with pytest.raises(ValueError):
        sp.schedule_wink("both", 1.0, 0.2)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        sp.schedule_blink(1.0, 0.0)
    with pytest.raises(ValueError):
        ParticipantParams(interpupillary_distance_mm=20.0)
    with pytest.raises(ValueError):
        NoiseParams(pixel_noise_sd_px=-1.0)
    with pytest.raises(ValueError):
        OculomotorParams(pursuit_latency_s=0.0)


def test_state_for_the_3d_view() -> None:
    params = ParticipantParams()
    sp = SimParticipant(params, 0)
    sp.step(0.0, CENTRE)
    left, right = sp.eye_centres_world_cm
    assert right.x < 0 < left.x  # facing -y, the left eye is on the +x side
    assert left.distance_to(right) == pytest.approx(params.interpupillary_distance_mm / 10.0, abs=1e-3)
    pl, pr = sp.pupil_centres_world_cm
    assert pl.distance_to(left) == pytest.approx(params.rotation_centre_to_pupil_mm / 10.0)
    assert pl.y < left.y and pr.y < right.y  # pupils face the robot
    assert sp.cameras == build_cameras(params)


def test_one_step_is_fast() -> None:
    sp = SimParticipant(ParticipantParams.sample(0), 0)
    run(sp, 1.0, moving_target)
    n = 6000
    t0 = time.perf_counter()
    for i in range(n):
        t = 1.0 + i / RATE_HZ
        sp.step(t, moving_target(t))
    per_step_s = (time.perf_counter() - t0) / n
    # Measured ~25 us here; the bound leaves room for a loaded CI machine.
    assert per_step_s < 200e-6
