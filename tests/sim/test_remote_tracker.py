"""The simulated remote eye tracker (Tobii EyeX-like): geometry, data quality, artefacts, timing."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from backend.control.workspace import WorkspacePlane
from backend.devices import PlaneGazeSource
from backend.types import DeviceHealth, PlaneGazeSample, Vec3
from sim.participant import NoiseParams, ParticipantParams
from sim.remote_tracker import PlaneGeometry, RemoteTrackerParams, SimRemoteTracker

STILL = NoiseParams.zero()  # an "artificial eye": no drift, microsaccades, blinks or head motion


def _tracker(seed: int = 1, *, still: bool = True, **params: object) -> SimRemoteTracker:
    pp = ParticipantParams.sample(seed, noise=STILL if still else None)
    tr = SimRemoteTracker(pp, seed, params=dataclasses.replace(RemoteTrackerParams(), **params))  # type: ignore[arg-type]
    tr.open()
    return tr


def _fixate(
    tr: SimRemoteTracker, x_px: float, y_px: float, seconds: float, settle_s: float = 1.0
) -> list[PlaneGazeSample]:
    tr.look_at_px(x_px, y_px)
    tr.advance_to(tr.clock.now() + settle_s)
    tr.poll()
    tr.advance_to(tr.clock.now() + seconds)
    return tr.poll()


def _directions(tr: SimRemoteTracker, samples: list[PlaneGazeSample]) -> np.ndarray:
    """Unit gaze directions from the cyclopean eye to each sample's point (NaN rows where invalid)."""
    eye = np.mean(np.array(tr.participant.eye_centres_world_cm), axis=0)
    pts = np.array([tr.plane.px_to_world(s.x_px, s.y_px) if s.valid else (math.nan,) * 3 for s in samples])
    d = pts - eye
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _quality(
    tr: SimRemoteTracker, samples: list[PlaneGazeSample], target_px: tuple[float, float]
) -> tuple[float, float]:
    """(accuracy, precision) in degrees as eye-tracking papers measure them on a fixation:
    the angle from the target to the samples' mean direction, and the RMS of the angles
    between successive valid samples."""
    d = _directions(tr, samples)
    eye = np.mean(np.array(tr.participant.eye_centres_world_cm), axis=0)
    target = np.array(tr.plane.px_to_world(*target_px)) - eye
    target /= np.linalg.norm(target)
    valid = np.isfinite(d[:, 0])
    mean = d[valid].mean(axis=0)
    mean /= np.linalg.norm(mean)
    accuracy = math.degrees(math.acos(min(1.0, float(mean @ target))))
    pairs = valid[1:] & valid[:-1]
    cos = np.clip(np.sum(d[1:][pairs] * d[:-1][pairs], axis=1), -1, 1)
    precision = float(np.degrees(np.sqrt(np.mean(np.arccos(cos) ** 2))))
    return accuracy, precision


def test_it_implements_the_plane_gaze_protocol() -> None:
    tr = _tracker()
    assert isinstance(tr, PlaneGazeSource)
    assert tr.plane_size_px == (1280, 960)
    assert tr.nominal_rate_hz == 55.0


def test_an_ideal_tracker_reports_the_fixated_pixel() -> None:
    pp = ParticipantParams.sample(2, noise=STILL)
    tr = SimRemoteTracker(pp, 2, params=RemoteTrackerParams.ideal())
    tr.open()
    for target in ((300.0, 700.0), (1000.0, 150.0), (640.0, 900.0)):
        samples = _fixate(tr, *target, seconds=0.5)
        assert all(s.valid for s in samples)
        xy = np.array([(s.x_px, s.y_px) for s in samples])
        assert xy.mean(axis=0) == pytest.approx(target, abs=0.5)
        assert xy.std(axis=0).max() < 0.1


def test_accuracy_and_precision_on_a_long_fixation_match_the_configured_values() -> None:
    # accuracy_sd 0: every participant's offset is exactly the configured 0.5 deg
    tr = _tracker(3, accuracy_sd_deg=0.0)
    target = (640.0, 480.0)
    samples = _fixate(tr, *target, seconds=40.0)
    accuracy, precision = _quality(tr, samples, target)
    assert math.hypot(*tr.offset_deg) == pytest.approx(0.5)
    assert accuracy == pytest.approx(0.5, abs=0.03)
    assert precision == pytest.approx(0.25, rel=0.05)


def test_accuracy_varies_per_participant_around_the_configured_value() -> None:
    offsets = [math.hypot(*_tracker(seed).offset_deg) for seed in range(40)]
    assert np.mean(offsets) == pytest.approx(0.5, abs=0.05)
    assert 0.05 < np.std(offsets) < 0.15
    angles = [math.atan2(*_tracker(seed).offset_deg[::-1]) for seed in range(8)]
    assert np.ptp(angles) > 1.0, "the offset's direction differs between participants"


def test_with_a_live_participant_the_eye_movements_add_little() -> None:
    tr = _tracker(4, still=False, accuracy_sd_deg=0.0)
    target = (400.0, 300.0)
    samples = _fixate(tr, *target, seconds=40.0)
    accuracy, precision = _quality(tr, samples, target)
    # Drift and microsaccades (the participant model) move the eye by a few tenths of a degree.
    assert accuracy == pytest.approx(0.5, abs=0.15)
    assert precision == pytest.approx(0.25, rel=0.15)


def test_blinks_give_invalid_samples_and_winks_do_not() -> None:
    tr = _tracker(5, data_loss_fraction=0.0)
    tr.look_at_px(640, 480)
    tr.advance_to(1.0)
    tr.participant.schedule_blink(start_s=2.0, duration_s=0.3)
    tr.participant.schedule_wink("left", start_s=3.0, duration_s=0.4)
    tr.advance_to(4.0)
    samples = tr.poll()
    lat = tr.params.latency_s
    in_blink = [s for s in samples if 2.0 <= s.t_s - lat < 2.3]
    around = [s for s in samples if not (1.98 <= s.t_s - lat < 2.35)]
    assert len(in_blink) >= 15
    assert not any(s.valid for s in in_blink)
    assert all(math.isnan(s.x_px) and math.isnan(s.y_px) for s in in_blink)
    assert all(s.valid for s in around), "a wink leaves one eye for the tracker to follow"


def test_data_loss_runs_at_the_configured_fraction_in_bursts() -> None:
    tr = _tracker(6, data_loss_fraction=0.05)
    samples = _fixate(tr, 640, 480, seconds=120.0, settle_s=0.1)
    lost = np.array([not s.valid for s in samples])
    assert lost.mean() == pytest.approx(0.05, abs=0.015)
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], lost.astype(int), [0]]))))[::2]
    assert runs.max() >= 3, "some losses come in bursts"
    assert runs.max() <= tr.params.data_loss_burst_max_frames


def test_samples_are_stamped_on_arrival_at_the_nominal_rate() -> None:
    tr = _tracker(7)
    tr.advance_to(0.5)
    first = tr.poll()
    assert first[0].t_s == pytest.approx(tr.params.latency_s), (
        "the first frame, captured at 0, arrives after the latency"
    )
    times = [s.t_s for s in first]
    for _ in range(100):
        tr.advance_to(tr.clock.now() + 0.1)
        batch = tr.poll()
        assert all(s.t_s <= tr.clock.now() + 1e-12 for s in batch), "no sample from the future"
        times += [s.t_s for s in batch]
    dt = np.diff(times)
    assert dt.min() > 0
    assert 1.0 / dt.mean() == pytest.approx(55.0, rel=0.01)
    assert 0.001 < dt.std() < 0.003  # the 2 ms jitter
    assert tr.poll() == []


def test_the_same_seed_gives_the_same_samples() -> None:
    def run(seed: int) -> list[PlaneGazeSample]:
        tr = _tracker(seed, still=False)
        out = _fixate(tr, 300, 300, seconds=2.0)
        tr.look_at_px(900, 600)
        tr.advance_to(tr.clock.now() + 2.0)
        return out + tr.poll()

    def table(samples: list[PlaneGazeSample]) -> np.ndarray:
        return np.array([(s.t_s, s.x_px, s.y_px, s.valid) for s in samples])

    a, b, c = table(run(8)), table(run(8)), table(run(9))
    np.testing.assert_array_equal(a, b)  # NaN where lost, in the same places
    assert a.shape != c.shape or not np.array_equal(a, c, equal_nan=True)


def test_a_saccade_between_two_points_lands_within_the_accuracy() -> None:
    tr = _tracker(10, still=False, accuracy_sd_deg=0.0)
    _fixate(tr, 200, 200, seconds=0.5)
    tr.look_at_px(1000, 700)
    tr.advance_to(tr.clock.now() + 1.0)
    samples = [s for s in tr.poll() if s.valid]
    xs = np.array([s.x_px for s in samples])
    # 1 deg is about 25 px on this plane at 45-50 cm; the saccade starts after ~0.2 s latency
    assert xs[:5].mean() == pytest.approx(200, abs=30)
    assert xs[-10:].mean() == pytest.approx(1000, abs=40)
    assert np.sum((xs > 300) & (xs < 900)) <= 3, (
        "a saccade takes a few tens of ms: one or two samples in flight"
    )


def test_the_tracker_follows_a_moving_target_by_pursuit() -> None:
    tr = _tracker(11, still=False)
    start = tr.clock.now()
    tr.look_at_px(200, 480)
    tr.advance_to(start + 1.0)
    tr.poll()
    t0 = tr.clock.now()
    tr.follow(lambda t: tr.plane.px_to_world(200 + 200 * (t - t0), 480))  # 200 px/s, about 8 deg/s
    tr.advance_to(t0 + 3.0)
    samples = [s for s in tr.poll() if s.valid and s.t_s > t0 + 1.0]
    err = [s.x_px - (200 + 200 * (s.t_s - tr.params.latency_s - t0)) for s in samples]
    assert abs(float(np.median(err))) < 40  # within about 1.5 deg of the target while it moves


def test_a_participant_outside_the_operating_distance_is_not_tracked() -> None:
    tr = _tracker(12)
    _fixate(tr, 640, 480, seconds=0.2)
    assert tr.status().health is DeviceHealth.OK
    tr.participant.set_head_offset(Vec3(0.0, 60.0, 0.0))  # leaning back: > 100 cm from the tracker
    samples = _fixate(tr, 640, 480, seconds=0.5, settle_s=0.1)
    assert samples and not any(s.valid for s in samples)
    assert tr.status().health is DeviceHealth.DEGRADED
    assert "operating distance" in tr.status().detail


def test_a_closed_tracker_hands_out_nothing() -> None:
    tr = _tracker(13)
    tr.close()
    tr.advance_to(1.0)
    assert tr.poll() == []
    assert tr.status().health is DeviceHealth.DISCONNECTED
    tr.open()
    tr.advance_to(1.5)
    assert len(tr.poll()) == pytest.approx(0.5 * 55, abs=2)


def test_the_plane_geometry_agrees_with_the_workspace_plane() -> None:
    g = PlaneGeometry.default()
    ws = WorkspacePlane.from_axes(
        np.array(g.corner_cm) / 100, g.right, g.down, (g.size_cm[0] / 100, g.size_cm[1] / 100), g.size_px
    )
    for x, y in ((0, 0), (1280, 960), (123.0, 456.0)):
        assert ws.to_base_cm(x, y) == pytest.approx(g.px_to_world(x, y), abs=1e-9)
        assert g.world_to_px(g.px_to_world(x, y)) == pytest.approx((x, y))
    assert np.array(g.normal) == pytest.approx(-ws.normal_base)
    assert g.tracker_position_cm == pytest.approx((0.0, 30.0, 1.0))
    with pytest.raises(ValueError, match="perpendicular"):
        PlaneGeometry(Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(math.sqrt(0.5), math.sqrt(0.5), 0), (1, 1), (1, 1))


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="nominal_rate_hz"):
        RemoteTrackerParams(nominal_rate_hz=5.0)
    with pytest.raises(ValueError, match="precision"):
        RemoteTrackerParams(precision_rms_deg=-0.1)
    with pytest.raises(ValueError, match="data_loss_fraction"):
        RemoteTrackerParams(data_loss_fraction=0.6)
