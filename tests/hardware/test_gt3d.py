"""GT3D binocular eye cameras end to end: two real ``cv2.VideoCapture``s play MJPG files written
from synthetic eye images with known pupils, the detector runs on every frame, the two eyes pair
by arrival time into binocular samples; live tuning takes effect on the next frames; a camera
whose file ends is an unplug, its return a replug. And the pairing on its own."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from backend.clock import MonotonicClock
from backend.errors import DeviceError
from backend.gaze.pupil import PupilParams
from backend.types import BinocularSample, DeviceHealth, PupilObs
from hardware import catalogue
from hardware.gt3d.driver import Gt3dCameras, Options, create
from hardware.gt3d.pairing import FramePairer
from sim.eye_images import DEFAULT_LED_MM, EyeImageParams, EyeTruth, render_eye
from tests.hardware.test_camera_capture import wait_for
from tests.hardware.video_files import write_video

FPS = 100.0


def _eye(seed: int, closed: bool = False, **changes: object) -> tuple[np.ndarray, EyeTruth]:
    p = EyeImageParams(pupil_radius_px=14.0, yaw_deg=8.0 * (seed % 3), glints=(), closed=closed, **changes)  # type: ignore[arg-type]
    return render_eye(p, np.random.default_rng(seed))


def _video(path: Path, img: np.ndarray, n: int = 30) -> Path:
    # the same eye in every frame, with fresh sensor noise (so that MJPG sees different frames)
    rng = np.random.default_rng(len(str(path)))
    frames = [
        np.clip(img.astype(np.int16) + rng.integers(-2, 3, img.shape), 0, 255).astype(np.uint8)
        for _ in range(n)
    ]
    return write_video(path, frames, FPS)


def _device(left: Path, right: Path, **options: object) -> Gt3dCameras:
    opts = {"left_source": str(left), "right_source": str(right), "fps": FPS, **options}
    device = catalogue.create_device(catalogue.spec("gt3d-cameras"), opts, MonotonicClock())
    assert isinstance(device, Gt3dCameras)
    return device


def _collect(device: Gt3dCameras, n: int, timeout_s: float = 5.0) -> list[BinocularSample]:
    got: list[BinocularSample] = []
    assert wait_for(lambda: bool(got.extend(device.poll())) or len(got) >= n, timeout_s), (
        f"{len(got)} < {n} samples"
    )
    return got


# -- pairing (pure) --------------------------------------------------------------------------------
def _obs(x: float) -> PupilObs:
    return PupilObs(x, 1.0, True, 0.9, 20.0)


def test_pairing_by_arrival_time() -> None:
    p = FramePairer(tolerance_s=0.004)
    assert p.push("left", 1.000, _obs(1)) == []
    [s] = p.push("right", 1.003, _obs(2))
    assert s.t_s == 1.003 and s.left.x_px == 1 and s.right.x_px == 2  # stamped at the later arrival
    # a left frame whose right partner never came is dropped, not passed on as a closed eye
    assert p.push("left", 1.010, _obs(3)) == []
    assert p.push("left", 1.020, _obs(4)) == []
    [s2] = p.push("right", 1.021, _obs(5))
    assert (s2.left.x_px, s2.right.x_px) == (4, 5)
    assert p.unpaired == {"left": 1, "right": 0}
    assert p.pairs == 2 and p.skew_s > 0
    # right first works the same: a left frame 9 ms older than the waiting right one is dropped
    assert p.push("right", 1.030, _obs(6)) == []
    assert p.push("left", 1.021, _obs(7)) == []
    [s4] = p.push("left", 1.030, _obs(8))
    assert s4.t_s > s2.t_s and (s4.left.x_px, s4.right.x_px) == (8, 6)
    assert p.unpaired == {"left": 2, "right": 0}
    # equal stamps still give strictly increasing sample times
    p.push("left", 1.030, _obs(1))
    [s5] = p.push("right", 1.030, _obs(1))
    assert s5.t_s > s4.t_s
    # a frame waiting longer than the timeout for its partner is flushed
    p.push("left", 2.0, _obs(9))
    p.flush(2.0 + p.timeout_s + 0.001)
    assert p.unpaired["left"] == 3
    assert p.push("right", 2.001, _obs(10)) == []
    with pytest.raises(ValueError):
        FramePairer(0.0)


# -- the driver, end to end --------------------------------------------------------------------------
def test_both_pupils_arrive_paired_stamped_and_near_the_truth(tmp_path: Path) -> None:
    left_img, left_truth = _eye(1)
    right_img, right_truth = _eye(2)
    device = _device(
        _video(tmp_path / "l.avi", left_img), _video(tmp_path / "r.avi", right_img), loop_files=True
    )
    assert device.status().health is DeviceHealth.DISCONNECTED
    assert device.poll() == []
    t_open = time.monotonic()
    device.open()
    try:
        samples = _collect(device, 20)
        times = [s.t_s for s in samples]
        assert all(b > a for a, b in zip(times, times[1:], strict=False))
        assert t_open <= times[0] and times[-1] <= time.monotonic()
        for s in samples:
            for obs, truth in ((s.left, left_truth), (s.right, right_truth)):
                assert obs.valid
                assert math.hypot(obs.x_px - truth.x_px, obs.y_px - truth.y_px) < 1.0
                assert obs.diameter_px == pytest.approx(0.5 * (truth.major_px + truth.minor_px), abs=1.5)
                assert 0 < obs.confidence <= 1
        status = device.status()
        assert status.health is DeviceHealth.OK
        assert "left" in status.detail and "pupil in" in status.detail
        for key in (
            "left_fps",
            "right_fps",
            "left_found_share",
            "pair_skew_ms",
            "left_detect_ms",
            "left_skipped_frames",
        ):
            assert key in status.extra
        assert status.extra["left_found_share"] > 0.9
        assert device.nominal_rate_hz == FPS
    finally:
        device.close()
    assert device.status().health is DeviceHealth.DISCONNECTED
    assert device.poll() == []
    device.close()
    # no capture or detector thread is left running
    names = [t.name for t in threading.enumerate()]
    assert not [n for n in names if n.startswith("GT3D")], names


def test_each_sample_carries_the_glint_of_an_eye_lit_by_its_led(tmp_path: Path) -> None:
    lit_img, lit_truth = _eye(1, led_mm=DEFAULT_LED_MM)  # the LED's corneal reflection
    dark_img, _ = _eye(2)  # no LED: no glint
    assert math.isfinite(lit_truth.cr_x_px)
    device = _device(
        _video(tmp_path / "l.avi", lit_img), _video(tmp_path / "r.avi", dark_img), loop_files=True
    )
    device.open()
    try:
        samples = _collect(device, 10)
        for s in samples:
            assert s.left.valid and s.left.has_cr
            # through MJPG, as a PS3 camera sends it
            assert math.hypot(s.left.cr_x_px - lit_truth.cr_x_px, s.left.cr_y_px - lit_truth.cr_y_px) < 1.0
            assert 0 < s.left.cr_confidence <= 1
            assert s.right.valid and not s.right.has_cr
            assert math.isnan(s.right.cr_x_px) and s.right.cr_confidence == 0.0
    finally:
        device.close()


def test_a_closed_eye_is_an_invalid_observation_with_nan(tmp_path: Path) -> None:
    open_img, _ = _eye(1)
    closed_img, _ = _eye(3, closed=True)
    device = _device(
        _video(tmp_path / "l.avi", open_img), _video(tmp_path / "r.avi", closed_img), loop_files=True
    )
    device.open()
    try:
        samples = _collect(device, 10)
        assert all(s.left.valid for s in samples)
        for s in samples:
            assert not s.right.valid and math.isnan(s.right.x_px) and math.isnan(s.right.y_px)
            assert s.right.confidence == 0.0 and not s.right.has_cr
        assert not any(s.both_valid for s in samples)
    finally:
        device.close()


def test_live_tuning_takes_effect_and_the_debug_view_shows_the_fit(tmp_path: Path) -> None:
    left_img, left_truth = _eye(1)
    right_img, _ = _eye(2)
    device = _device(
        _video(tmp_path / "l.avi", left_img), _video(tmp_path / "r.avi", right_img), loop_files=True
    )
    assert device.debug_view("left") == (None, None)
    device.open()
    try:
        _collect(device, 3)
        view, fit = device.debug_view("left")
        assert view is not None and view.shape == (240, 320, 3) and view.dtype == np.uint8
        assert fit is not None and math.hypot(fit.x_px - left_truth.x_px, fit.y_px - left_truth.y_px) < 1.0
        assert (view[:, :, 1].astype(int) - view[:, :, 0] > 100).any()  # the green ellipse is drawn
        # a threshold below the pupil's grey level: the left pupil is lost from the next frames on
        assert device.params("left").threshold is None
        device.set_threshold("left", 3)
        assert device.params("left").threshold == 3
        device.poll()
        time.sleep(0.05)
        device.poll()
        later = _collect(device, 5)
        assert not any(s.left.valid for s in later) and all(s.right.valid for s in later)
        assert device.debug_view("left")[1] is None
        # an ROI around the pupil, automatic threshold again: found, and the ROI is drawn
        x, y = int(left_truth.x_px), int(left_truth.y_px)
        device.set_params("left", PupilParams(roi=(x - 40, y - 40, 80, 80)))
        device.poll()
        time.sleep(0.05)
        device.poll()
        again = _collect(device, 5)
        assert all(s.left.valid for s in again)
        view, fit = device.debug_view("left")
        assert view is not None and fit is not None
        assert tuple(view[y - 40, x].tolist()) == (255, 128, 0)  # the ROI's blue outline
        device.set_roi("left", None)
        assert device.params("left").roi is None
        with pytest.raises(ValueError, match="outside"):
            device.set_roi("left", (400, 0, 40, 40))
        with pytest.raises(ValueError, match="left"):
            device.params("middle")  # type: ignore[arg-type]
        with pytest.raises(TypeError):
            device.set_params("right", {"threshold": 3})  # type: ignore[arg-type]
    finally:
        device.close()


def test_a_camera_that_stops_is_an_unplug_and_its_return_a_replug(tmp_path: Path) -> None:
    left_img, _ = _eye(1)
    right_img, _ = _eye(2)
    left = _video(tmp_path / "l.avi", left_img, n=10)  # ends after 0.1 s: unplugged
    right = _video(tmp_path / "r.avi", right_img)
    device = _device(left, right)  # no looping: a file's end is its camera's unplug
    device.open()
    try:
        assert wait_for(lambda: device.status().health is DeviceHealth.DEGRADED)
        status = device.status()
        assert "left camera gives no frames" in status.detail and "USB cable" in status.detail
        # Pairs of frames captured before the unplug may still be on their way on a busy machine:
        # they are real (a valid left eye), never an invented closed left eye ...
        drained = device.poll()
        time.sleep(0.1)
        drained += device.poll()
        assert all(s.left.valid for s in drained)
        # ... and then nothing comes: no pairs without the left camera.
        time.sleep(0.05)
        assert device.poll() == []
        # replugged (a new file at the path), and the right camera's file too
        _video(left, left_img)
        _video(right, right_img)
        assert wait_for(lambda: device.status().health is DeviceHealth.OK)
        assert len(_collect(device, 5)) >= 5
    finally:
        device.close()


def test_open_failures_say_which_camera_and_leave_nothing_running(tmp_path: Path) -> None:
    left_img, _ = _eye(1)
    left = _video(tmp_path / "l.avi", left_img)
    device = _device(left, tmp_path / "missing.avi")
    with pytest.raises(DeviceError, match="missing.avi"):
        device.open()
    assert device.status().health is DeviceHealth.DISCONNECTED
    assert device.poll() == []
    device.close()


def test_options_and_create_follow_the_catalogue_contract() -> None:
    spec = catalogue.spec("gt3d-cameras")
    assert spec.module == "hardware.gt3d.driver"
    assert catalogue.options_model(spec) is Options
    for name, f in Options.model_fields.items():
        assert f.description, name
    o = Options(left_threshold=40, right_roi=(10, 20, 100, 80), min_pupil_diameter=0.05)
    assert o.pupil_params("left").threshold == 40 and o.pupil_params("left").roi is None
    assert o.pupil_params("right").roi == (10, 20, 100, 80)
    assert o.pupil_params("right").min_diameter_frac == 0.05
    with pytest.raises(ValidationError, match="roi"):
        Options(left_roi=(0, 0, 4, 4))
    with pytest.raises(ValidationError):
        Options(left_threshold=300)
    device = create(Options(), MonotonicClock())
    assert device.name and device.nominal_rate_hz == 120.0
    assert device.status().health is DeviceHealth.DISCONNECTED
    device.close()


def test_the_video_helper_writes_what_opencv_reads(tmp_path: Path) -> None:
    img, _ = _eye(1)
    path = _video(tmp_path / "v.avi", img, n=4)
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.grab():
        n += 1
    assert n == 4
