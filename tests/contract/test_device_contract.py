"""The contract every device implementation passes: the simulated twins and every hardware driver.

Each implementation is given as a fixture that yields the device and a function that
lets time pass for it (simulated time for the MuJoCo world; wall time for real ports).
A hardware driver joins a fixture with its catalogue key as a parameter: the fixture enters
``rig()`` of ``tests/contract/rig_<key>.py``, which opens the driver against its device
emulator or loopback server.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Iterator

import pytest

from backend.devices import ArmDevice, Device, GazeSource, HeadPoseSource, MarkerSource
from backend.runtime.registry import Devices
from backend.types import ArmCommand, DeviceHealth, GripperState, Vec3
from sim.panda_sim import PandaArm
from tests.contract.rig import Rig


def _hardware_rig(key: str) -> Iterator[Rig]:
    """The rig of the hardware driver ``key`` (skipped while its rig module does not exist)."""
    module_name = f"tests.contract.rig_{key.replace('-', '_')}"
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        pytest.skip(f"no contract rig for {key} yet")
    with module.rig() as rig:
        yield rig


def _sim_rig(devices: Devices, device: object) -> Rig:
    world = devices.sim_world
    assert world is not None
    return Rig(device, lambda dt: world.advance_to(world.clock.now() + dt), world.clock.now)


@pytest.fixture(params=["sim", "gt3d-cameras", "lsl-gaze", "pupil-labs"])
def gaze_rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    if request.param != "sim":
        yield from _hardware_rig(request.param)
        return
    sim_devices: Devices = request.getfixturevalue("sim_devices")
    assert sim_devices.sim_world is not None
    sim_devices.sim_world.attend_marker()
    yield _sim_rig(sim_devices, sim_devices.gaze)


@pytest.fixture(params=["sim", "natnet-optitrack"])
def marker_rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    if request.param != "sim":
        yield from _hardware_rig(request.param)
        return
    sim_devices: Devices = request.getfixturevalue("sim_devices")
    yield _sim_rig(sim_devices, sim_devices.marker)


@pytest.fixture(params=["sim", "natnet-head"])
def head_pose_rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    if request.param != "sim":
        yield from _hardware_rig(request.param)
        return
    sim_devices: Devices = request.getfixturevalue("sim_devices")
    source = sim_devices.head_pose
    assert source is not None
    source.open()
    yield _sim_rig(sim_devices, source)
    source.close()


@pytest.fixture(params=["sim", "panda", "widowx-armlink", "dynamixel-arm"])
def arm_rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    if request.param not in ("sim", "panda"):
        yield from _hardware_rig(request.param)
        return
    if request.param == "panda":
        # The torque-controlled Panda (builtin model) with the default 1.75 kg forearm on its cuff.
        arm = PandaArm("builtin")
        arm.open()
        yield Rig(arm, lambda dt: arm.advance_to(arm.clock.now() + dt), arm.clock.now)
        arm.close()
        return
    sim_devices: Devices = request.getfixturevalue("sim_devices")
    yield _sim_rig(sim_devices, sim_devices.arm)


def _peak_speed(samples: list[tuple[float, tuple[float, ...]]], window_s: float = 0.05) -> float:
    """The highest speed between two readings at least ``window_s`` apart: a real device's
    readings carry encoder steps and stamp jitter that a 10 ms difference turns into false speed
    peaks; a limit broken for longer than the window still shows."""
    peak = 0.0
    j = 0
    for t, x in samples:
        while j + 1 < len(samples) and samples[j + 1][0] <= t - window_s:
            j += 1
        t0, x0 = samples[j]
        if t - t0 >= window_s:
            peak = max(peak, math.dist(x, x0) / (t - t0))
    return peak


# -- every device -----------------------------------------------------------------------------
def _lifecycle(d: Device) -> None:
    assert d.status().health is DeviceHealth.OK
    d.close()
    d.close()  # closing twice is harmless
    assert d.status().health is not DeviceHealth.OK
    d.open()
    assert d.status().health is DeviceHealth.OK


# -- gaze sources -----------------------------------------------------------------------------
def test_gaze_source_implements_the_protocol(gaze_rig: Rig) -> None:
    assert isinstance(gaze_rig.device, GazeSource)
    _lifecycle(gaze_rig.device)


def test_gaze_source_delivers_at_its_rate_in_strictly_increasing_time(gaze_rig: Rig) -> None:
    source: GazeSource = gaze_rig.device
    source.poll()
    start = gaze_rig.now()
    times: list[float] = []
    for _ in range(20):
        gaze_rig.advance(0.05)
        batch = source.poll()
        times += [s.t_s for s in batch]
        for s in batch:
            for eye in (s.left, s.right):
                assert eye.valid == (math.isfinite(eye.x_px) and math.isfinite(eye.y_px))
                assert 0.0 <= eye.confidence <= 1.0
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    assert len(times) == pytest.approx(
        source.nominal_rate_hz * (gaze_rig.now() - start), rel=gaze_rig.rate_tolerance
    )
    assert times[-1] <= gaze_rig.now() + 1e-9, "no sample from the future"


def test_gaze_source_poll_without_new_data_is_empty(gaze_rig: Rig) -> None:
    source: GazeSource = gaze_rig.device
    gaze_rig.advance(0.1)
    source.poll()
    assert list(source.poll()) == []


# -- marker sources -----------------------------------------------------------------------------
def test_marker_source_implements_the_protocol_and_delivers_finite_positions(marker_rig: Rig) -> None:
    source: MarkerSource = marker_rig.device
    assert isinstance(source, MarkerSource)
    _lifecycle(source)
    source.poll()
    start = marker_rig.now()
    marker_rig.advance(0.5)
    batch = source.poll()
    assert len(batch) == pytest.approx(source.nominal_rate_hz * (marker_rig.now() - start), rel=0.1)
    assert all(m.valid and all(math.isfinite(v) for v in m.xyz_cm) for m in batch)
    assert all(b.t_s > a.t_s for a, b in zip(batch, batch[1:], strict=False))


# -- head pose sources ------------------------------------------------------------------------------
def test_head_pose_source_implements_the_protocol_and_delivers_unit_quaternions(head_pose_rig: Rig) -> None:
    source: HeadPoseSource = head_pose_rig.device
    assert isinstance(source, HeadPoseSource)
    _lifecycle(source)
    source.poll()
    start = head_pose_rig.now()
    times: list[float] = []
    for _ in range(10):
        head_pose_rig.advance(0.05)
        batch = source.poll()
        times += [p.t_s for p in batch]
        for p in batch:
            assert p.valid
            assert all(math.isfinite(v) for v in (*p.position_cm, *p.orientation_wxyz))
            assert sum(v * v for v in p.orientation_wxyz) == pytest.approx(1.0, abs=1e-6)
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    assert len(times) == pytest.approx(
        source.nominal_rate_hz * (head_pose_rig.now() - start), rel=max(head_pose_rig.rate_tolerance, 0.1)
    )
    assert times[-1] <= head_pose_rig.now() + 1e-9, "no sample from the future"


def test_head_pose_source_poll_without_new_data_is_empty(head_pose_rig: Rig) -> None:
    source: HeadPoseSource = head_pose_rig.device
    head_pose_rig.advance(0.1)
    source.poll()
    assert list(source.poll()) == []


# -- arms -----------------------------------------------------------------------------------------
def test_arm_implements_the_protocol(arm_rig: Rig) -> None:
    assert isinstance(arm_rig.device, ArmDevice)
    _lifecycle(arm_rig.device)


def test_arm_send_returns_the_command_actually_sent(arm_rig: Rig) -> None:
    arm: ArmDevice = arm_rig.device
    inside = arm.reach_volume.centre_cm
    sent = arm.send(ArmCommand(arm_rig.now(), inside, None, 5.0))
    assert sent.xyz_cm == pytest.approx(inside)
    assert sent.max_speed_cm_s == 5.0
    far = Vec3(500.0, -500.0, 500.0)
    clamped = arm.send(ArmCommand(arm_rig.now(), far, None, 1e6))
    assert arm.reach_volume.contains(clamped.xyz_cm)
    assert clamped.max_speed_cm_s <= arm.max_speed_cm_s


@pytest.mark.slow
def test_arm_reaches_a_target_without_exceeding_the_speed_limit(arm_rig: Rig) -> None:
    arm: ArmDevice = arm_rig.device
    v = arm.reach_volume
    target = Vec3(v.min_cm.x + 5, v.max_cm.y - 5, v.max_cm.z - 5)
    speed = 8.0
    arm.send(ArmCommand(arm_rig.now(), target, None, speed))
    states = [arm.state()]
    for _ in range(600):  # 6 s
        arm_rig.advance(0.01)
        states.append(arm.state())
    prev = states[-1]
    peak = _peak_speed([(s.t_s, s.ee_xyz_cm) for s in states])
    assert prev.ee_xyz_cm.distance_to(target) < 1.0
    assert not prev.moving
    assert peak <= speed * 1.15, f"measured {peak:.1f} cm/s against a {speed} cm/s limit"


@pytest.mark.slow
def test_arm_stop_holds_and_latches_until_resume(arm_rig: Rig) -> None:
    arm: ArmDevice = arm_rig.device
    v = arm.reach_volume
    arm.send(ArmCommand(arm_rig.now(), Vec3(v.max_cm.x - 3, v.min_cm.y + 3, v.min_cm.z + 3), None, 10.0))
    arm_rig.advance(0.5)
    arm.stop()
    arm_rig.advance(0.3)  # let it brake
    held = arm.state().ee_xyz_cm
    arm.send(ArmCommand(arm_rig.now(), v.centre_cm, None, 10.0))  # ignored while stopped
    arm_rig.advance(1.0)
    s = arm.state()
    assert s.stopped
    assert s.ee_xyz_cm.distance_to(held) < 0.5
    arm.resume()
    arm.send(ArmCommand(arm_rig.now(), v.centre_cm, None, 10.0))
    arm_rig.advance(4.0)
    assert arm.state().ee_xyz_cm.distance_to(v.centre_cm) < 1.0


def test_arm_gripper_closes_and_opens(arm_rig: Rig) -> None:
    arm: ArmDevice = arm_rig.device
    if not arm.has_gripper:
        assert arm.state().gripper is GripperState.ABSENT
        return
    here = arm.state().ee_xyz_cm
    arm.send(ArmCommand(arm_rig.now(), here, True, 5.0))
    arm_rig.advance(1.5)
    assert arm.state().gripper is GripperState.CLOSED
    arm.send(ArmCommand(arm_rig.now(), here, False, 5.0))
    arm_rig.advance(1.5)
    assert arm.state().gripper is GripperState.OPEN


def test_arm_home_is_inside_its_reach(arm_rig: Rig) -> None:
    arm: ArmDevice = arm_rig.device
    assert arm.reach_volume.contains(arm.home_xyz_cm())


# -- plane gaze sources (2-D remote trackers on the workspace plane, paper 001) ------------------
# (imported here to keep this block self-contained at the end of the file)
from backend.devices import PlaneGazeSource  # noqa: E402
from sim.participant import ParticipantParams  # noqa: E402
from sim.remote_tracker import SimRemoteTracker  # noqa: E402


@pytest.fixture(params=["sim-eyex"])
def plane_gaze_rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    tracker = SimRemoteTracker(ParticipantParams.sample(3), 3)  # on its own simulated clock
    clock = tracker.clock
    tracker.look_at_px(tracker.plane_size_px[0] / 3, tracker.plane_size_px[1] / 2)
    tracker.open()
    yield Rig(tracker, lambda dt: tracker.advance_to(clock.now() + dt), clock.now)
    tracker.close()


def test_plane_gaze_source_implements_the_protocol(plane_gaze_rig: Rig) -> None:
    source = plane_gaze_rig.device
    assert isinstance(source, PlaneGazeSource)
    w, h = source.plane_size_px
    assert w > 0 and h > 0
    _lifecycle(source)


def test_plane_gaze_source_delivers_at_its_rate_in_strictly_increasing_time(plane_gaze_rig: Rig) -> None:
    source: PlaneGazeSource = plane_gaze_rig.device
    source.poll()
    start = plane_gaze_rig.now()
    times: list[float] = []
    for _ in range(20):
        plane_gaze_rig.advance(0.05)
        batch = source.poll()
        times += [s.t_s for s in batch]
        for s in batch:
            assert s.valid == (math.isfinite(s.x_px) and math.isfinite(s.y_px))
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    assert len(times) == pytest.approx(source.nominal_rate_hz * (plane_gaze_rig.now() - start), rel=0.05)
    assert times[-1] <= plane_gaze_rig.now() + 1e-9, "no sample from the future"


def test_plane_gaze_source_poll_without_new_data_is_empty(plane_gaze_rig: Rig) -> None:
    source: PlaneGazeSource = plane_gaze_rig.device
    plane_gaze_rig.advance(0.1)
    source.poll()
    assert list(source.poll()) == []


# -- the bionic eye (paper 002): the SPM, its camera and the base's IMU ---------------------------
# (imported here to keep this block self-contained at the end of the file)
from backend.devices import EyeCamera, EyeDevice, ImuSource  # noqa: E402
from backend.tracking import spm  # noqa: E402
from backend.types import EyeAngles, EyeCommand  # noqa: E402
from sim.eye.devices import SimEyeRig, build_sim_eye  # noqa: E402
from sim.eye.world import EyeWorldConfig  # noqa: E402


@pytest.fixture
def eye_rigs() -> Iterator[SimEyeRig]:
    rig = build_sim_eye(EyeWorldConfig(render=False))  # images are tested in tests/sim/test_eye_world.py
    yield rig
    rig.close()


def _eye_rig(rigs: SimEyeRig, device: object) -> Rig:
    world = rigs.world
    return Rig(device, lambda dt: world.advance_to(world.clock.now() + dt), world.clock.now)


@pytest.fixture(params=["sim-eye", "dynamixel-spm-eye"])
def eye_rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    """The SPM mechanism (its ``params`` are the SPM's geometry and limits)."""
    if request.param != "sim-eye":
        yield from _hardware_rig(request.param)
        return
    rigs: SimEyeRig = request.getfixturevalue("eye_rigs")
    yield _eye_rig(rigs, rigs.eye)


def test_eye_devices_implement_their_protocols(eye_rigs: SimEyeRig) -> None:
    assert isinstance(eye_rigs.eye, EyeDevice)
    assert isinstance(eye_rigs.camera, EyeCamera)
    assert isinstance(eye_rigs.imu, ImuSource)
    for d in (eye_rigs.eye, eye_rigs.camera, eye_rigs.imu):
        _lifecycle(d)


def test_eye_implements_its_protocol(eye_rig: Rig) -> None:
    assert isinstance(eye_rig.device, EyeDevice)
    _lifecycle(eye_rig.device)


def test_eye_send_returns_the_command_actually_sent(eye_rig: Rig) -> None:
    rig = eye_rig
    eye: EyeDevice = rig.device
    inside = EyeAngles(0.2, -0.1, 0.05)
    sent = eye.send(EyeCommand(rig.now(), inside, 2.0))
    assert sent.angles == pytest.approx(inside)
    assert sent.max_speed_rad_s == 2.0
    clamped = eye.send(EyeCommand(rig.now(), EyeAngles(3.0, -3.0, 3.0), 1e6))
    assert spm.in_workspace(rig.device.params, clamped.angles)
    assert clamped.max_speed_rad_s <= eye.max_speed_rad_s


def test_eye_reaches_a_target_without_exceeding_the_speed_limit(eye_rig: Rig) -> None:
    rig = eye_rig
    eye: EyeDevice = rig.device
    target = EyeAngles(-0.4, 0.3, 0.1)
    speed = 1.5
    eye.send(EyeCommand(rig.now(), target, speed))
    states = [eye.state()]
    for _ in range(300):  # 0.6 s
        rig.advance(0.002)
        states.append(eye.state())
    peak = _peak_speed([(s.t_s, s.angles) for s in states])
    rig.advance(0.3)  # a real mechanism settles on its own time
    prev = eye.state()
    assert prev.angles == pytest.approx(target, abs=0.005)
    assert not prev.moving
    assert all(math.isfinite(m) for m in prev.motor_rad)
    assert peak <= speed * 1.1, f"measured {peak:.2f} rad/s against a {speed} rad/s limit"


def test_eye_stop_holds_and_latches_until_resume(eye_rig: Rig) -> None:
    rig = eye_rig
    eye: EyeDevice = rig.device
    eye.send(EyeCommand(rig.now(), EyeAngles(0.5, 0.0, 0.0), 1.0))
    rig.advance(0.2)
    eye.stop()
    rig.advance(0.05)  # let it brake
    held = eye.state().angles
    eye.send(EyeCommand(rig.now(), EyeAngles(-0.3, 0.2, 0.0), 6.0))  # ignored while stopped
    rig.advance(0.5)
    s = eye.state()
    assert s.stopped and s.angles == pytest.approx(held, abs=0.01)
    eye.resume()
    eye.send(EyeCommand(rig.now(), EyeAngles(-0.3, 0.2, 0.0), 6.0))
    rig.advance(0.8)
    assert eye.state().angles == pytest.approx((-0.3, 0.2, 0.0), abs=0.005)


@pytest.fixture(params=["sim-eye", "opencv-camera"])
def eye_camera_rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    if request.param != "sim-eye":
        yield from _hardware_rig(request.param)
        return
    rigs: SimEyeRig = request.getfixturevalue("eye_rigs")
    yield _eye_rig(rigs, rigs.camera)


@pytest.fixture(params=["sim-eye", "microstrain-3dm-gx3"])
def imu_rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    if request.param != "sim-eye":
        yield from _hardware_rig(request.param)
        return
    rigs: SimEyeRig = request.getfixturevalue("eye_rigs")
    yield _eye_rig(rigs, rigs.imu)


def test_eye_camera_implements_its_protocol(eye_camera_rig: Rig) -> None:
    assert isinstance(eye_camera_rig.device, EyeCamera)
    _lifecycle(eye_camera_rig.device)


def test_imu_implements_its_protocol(imu_rig: Rig) -> None:
    assert isinstance(imu_rig.device, ImuSource)
    _lifecycle(imu_rig.device)


def test_eye_camera_delivers_frames_at_its_rate_in_strictly_increasing_time(eye_camera_rig: Rig) -> None:
    rig = eye_camera_rig
    camera: EyeCamera = rig.device
    camera.poll()
    start = rig.now()
    frames = []
    for _ in range(20):
        rig.advance(0.05)
        frames += list(camera.poll())
    times = [f.t_s for f in frames]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    rate_hz = getattr(camera, "nominal_rate_hz", None)
    if rate_hz is not None:
        assert len(frames) == pytest.approx(rate_hz * (rig.now() - start), abs=2 + 0.05 * len(frames))
    assert times[-1] <= rig.now() + 1e-9, "no frame from the future"
    for f in frames:
        image = f.image
        assert image.shape == (camera.height_px, camera.width_px, 3) and image.dtype.name == "uint8"  # type: ignore[attr-defined]
    rig.advance(0.1)
    camera.poll()
    assert list(camera.poll()) == []


def test_imu_delivers_at_its_rate_in_strictly_increasing_time(imu_rig: Rig) -> None:
    rig = imu_rig
    imu: ImuSource = rig.device
    imu.poll()
    start = rig.now()
    samples = []
    for _ in range(20):
        rig.advance(0.05)
        samples += list(imu.poll())
    times = [s.t_s for s in samples]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    assert len(samples) == pytest.approx(imu.nominal_rate_hz * (rig.now() - start), rel=0.02)  # type: ignore[attr-defined]
    assert times[-1] <= rig.now() + 1e-9
    assert all(math.isfinite(v) for s in samples for v in (*s.gyro_rad_s, *s.accel_m_s2))
    rig.advance(0.1)
    imu.poll()
    assert list(imu.poll()) == []
