"""The bionic eye's closed loop (backend.runtime.eye_loop) and ``vergence sim eye``: the loop's
pieces against fakes, then the whole loop on the simulated bumpy lap with VOR on and off."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from backend.cli import build_parser
from backend.runtime import eye_cli
from backend.runtime.eye_loop import EyeLoop, ServoVorController, TruthLocator
from backend.tracking import spm
from backend.tracking.camera import PinholeCamera
from backend.types import DeviceHealth, DeviceStatus, EyeAngles, EyeCommand, EyeState, Frame, ImuSample, Vec3

CAMERA = PinholeCamera(300.0, 300.0, 159.5, 119.5, 320, 240)


# -- the controller on its own ------------------------------------------------------------------------
def _imu(t: float, wx: float = 0.0, wy: float = 0.0, wz: float = 0.0) -> ImuSample:
    return ImuSample(t, Vec3(wx, wy, wz), Vec3(0.0, 0.0, 9.81))


def test_vor_counter_rotates_the_eye_against_the_base() -> None:
    ctl = ServoVorController(CAMERA, vor=True)
    rest = EyeAngles(0.0, 0.0, 0.0)
    for k in range(76):  # 0.3 s of the base pitching (about +y) at 0.5 rad/s, at 250 Hz
        ctl.on_imu(_imu(k * 0.004, wy=0.5), rest)
    cmd = ctl.command(0.3)
    # The eye tilts the other way by about the base's 0.15 rad (eq. 15's high-pass takes a little).
    assert cmd.tilt_rad == pytest.approx(-0.15, rel=0.15)
    assert abs(cmd.pan_rad) < 1e-6 and abs(cmd.roll_rad) < 1e-6
    for k in range(76):  # rolling and yawing counter-rotate roll and pan
        ctl.on_imu(_imu(0.3 + k * 0.004, wx=0.4, wz=-0.4), rest)
    cmd = ctl.command(0.6)
    assert cmd.roll_rad < -0.08 and cmd.pan_rad > 0.08


def test_without_vor_the_imu_is_ignored() -> None:
    ctl = ServoVorController(CAMERA, vor=False)
    for k in range(100):
        ctl.on_imu(_imu(k * 0.004, wx=1.0, wy=1.0, wz=1.0), EyeAngles(0.0, 0.0, 0.0))
    assert ctl.command(0.4) == (0.0, 0.0, 0.0)


def test_the_servo_turns_the_eye_towards_the_target_and_holds_when_it_is_lost() -> None:
    ctl = ServoVorController(CAMERA, vor=False)
    eye = EyeAngles(0.0, 0.0, 0.0)
    target = np.array([3.0, 0.6, 0.3])  # fixed in the base frame: left of and above the line of sight
    for k in range(45):
        u, v = CAMERA.project_eye(spm.rotation(eye).T @ target)
        ctl.on_frame(k / 30.0, (u - CAMERA.u0_px, v - CAMERA.v0_px), eye)
        eye = ctl.command(k / 30.0)  # a perfect eye: where it was told at the next frame
    # Pan left (+), tilt up (-), onto the target.
    assert eye.pan_rad == pytest.approx(math.atan2(0.6, 3.0), abs=0.005)
    assert eye.tilt_rad == pytest.approx(-math.atan2(0.3, math.hypot(3.0, 0.6)), abs=0.005)
    ctl.on_frame(1.5, None, eye)
    assert ctl.command(1.6) == pytest.approx(eye, abs=1e-9)


# -- the loop against fake devices -------------------------------------------------------------------
class _Fake:
    def __init__(self, name: str) -> None:
        self.name = name

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def status(self) -> DeviceStatus:
        return DeviceStatus(self.name, "fake", DeviceHealth.OK)


class _FakeEye(_Fake):
    """An eye panning at a constant 1 rad/s, whatever it is told."""

    max_speed_rad_s = 6.0

    def __init__(self) -> None:
        super().__init__("fake-eye")
        self.t = 0.0
        self.sent: list[EyeCommand] = []

    def state(self) -> EyeState:
        return EyeState(self.t, EyeAngles(self.t, 0.0, 0.0), (0.0, 0.0, 0.0), True)

    def send(self, cmd: EyeCommand) -> EyeCommand:
        self.sent.append(cmd)
        return cmd

    def stop(self) -> None:
        pass

    def resume(self) -> None:
        pass


class _FakeCamera(_Fake):
    width_px, height_px = 320, 240

    def __init__(self) -> None:
        super().__init__("fake-camera")
        self.queue: list[Frame] = []

    def poll(self) -> Sequence[Frame]:
        out, self.queue = self.queue, []
        return out


class _FakeImu(_Fake):
    def poll(self) -> Sequence[ImuSample]:
        return []


class _RecordingController:
    vor = False

    def __init__(self) -> None:
        self.frames: list[tuple[float, tuple[float, float] | None, EyeAngles]] = []

    def on_imu(self, sample: ImuSample, eye_now: EyeAngles) -> None:
        pass

    def on_frame(
        self, exposure_t_s: float, error_px: tuple[float, float] | None, eye_at_exposure: EyeAngles
    ) -> None:
        self.frames.append((exposure_t_s, error_px, eye_at_exposure))

    def command(self, t_s: float) -> EyeAngles:
        return EyeAngles(0.1, 0.0, 0.0)


def test_the_loop_gives_the_controller_the_eye_as_it_was_at_exposure() -> None:
    eye, camera = _FakeEye(), _FakeCamera()
    ctl = _RecordingController()
    truth = {7: (200.0, 100.0), 8: None}
    loop = EyeLoop(eye, camera, _FakeImu("imu"), CAMERA, TruthLocator(truth.get), ctl, frame_latency_s=0.033)
    for k in range(50):  # 0.2 s of ticks at 250 Hz
        eye.t = k * 0.004
        if k == 40:  # arrives at 0.16 s, exposed at 0.127 s
            camera.queue = [Frame(0.16, None, 7), Frame(0.16, None, 8)]
        sent = loop.tick()
    assert sent.angles == (0.1, 0.0, 0.0)
    (t1, err1, eye1), (_, err2, _) = ctl.frames
    assert t1 == pytest.approx(0.127)
    assert eye1.pan_rad == pytest.approx(0.127, abs=1e-9)  # interpolated between ticks
    assert err1 == pytest.approx((200.0 - 159.5, 100.0 - 119.5))  # eq. 11
    assert err2 is None
    assert [r.frame_index for r in loop.records] == [7, 8]
    assert math.isnan(loop.records[1].error_px[0])


# -- the closed loop on the bumpy lap -----------------------------------------------------------------
@pytest.mark.slow
def test_closed_loop_keeps_the_error_small_with_vor_and_is_worse_without() -> None:
    on = eye_cli.run_sim_eye(16.0, vor=True, tracker="truth", seed=0)
    off = eye_cli.run_sim_eye(16.0, vor=False, tracker="truth", seed=0)
    assert on.frames == off.frames == pytest.approx(14 * 30, abs=2)
    # The base really shakes: degrees of pitch, jolts over 1 rad/s.
    assert on.attitude_sd_deg()[0] > 1.5 and on.base_rate_peak_rad_s > 1.0
    assert on.share_within() >= 99.0
    assert on.rms_px() < 8.0
    assert off.rms_px() > 1.5 * on.rms_px()
    assert off.max_px() > 1.5 * on.max_px()
    assert off.share_within(15.0) < on.share_within(15.0)


def test_particle_filter_tracks_the_rendered_target_in_the_loop() -> None:
    pytest.importorskip("backend.tracking.particle_filter")
    run = eye_cli.run_sim_eye(5.0, vor=True, tracker="pf", seed=1)
    assert run.lost_frames == 0
    assert run.share_within() == 100.0
    assert run.share_within(measured=True) == 100.0
    assert run.rms_px() < 12.0


def test_vergence_sim_eye_prints_the_table_and_writes_the_trace(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "trace.csv"
    args = build_parser().parse_args(
        ["sim", "eye", "--seconds", "3", "--vor", "both", "--seed", "2", "--out", str(out)]
    )
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "within 30 px = both |x| and |y| error below 30 px" in text
    assert "\non   truth" in text and "\noff  truth" in text
    lines = out.read_text().splitlines()
    assert lines[0] == eye_cli.HEADER
    assert {line.split(",")[0] for line in lines[1:]} == {"on", "off"}
    assert len(lines) - 1 == pytest.approx(2 * 3 * 30, abs=4)


@pytest.mark.parametrize(
    "argv", [["--seconds", "0"], ["--seconds", "1.5"], ["--seconds", "5", "--out", "/no/such/dir/trace.csv"]]
)
def test_vergence_sim_eye_refuses_bad_input(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert eye_cli.main(["eye", *argv]) == 2
    assert capsys.readouterr().err
