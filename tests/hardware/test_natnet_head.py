"""The NatNet head pose driver against the Motive emulator (``tests/hardware/natnet_emulator.py``)
on loopback UDP, and through the device manager into a hardware console's gaze loop."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from pydantic import ValidationError

from backend.clock import MonotonicClock
from backend.config import Settings
from backend.runtime.device_slots import HeadPoseSlot
from backend.runtime.system import VergenceSystem
from backend.study.store import Store
from backend.types import DeviceHealth
from hardware.natnet.head import NatNetHeadPose, Options, create
from tests.hardware.natnet_emulator import MotiveEmulator


def _wait(cond: Callable[[], bool], timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.01)


def _rotate(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> tuple[float, ...]:
    """v turned by the unit quaternion q (wxyz)."""
    w, x, y, z = q
    r = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )
    return tuple(sum(r[i][k] * v[k] for k in range(3)) for i in range(3))


@pytest.fixture
def motive() -> Iterator[MotiveEmulator]:
    m = MotiveEmulator(rate_hz=120.0)
    m.body_id = 2
    yield m
    m.close()


def _device(m: MotiveEmulator, **kw: object) -> NatNetHeadPose:
    opts = Options.model_validate({"server_address": "127.0.0.1", "command_port": m.port, **kw})
    return create(opts, MonotonicClock())


def test_the_pose_is_the_eye_point_and_the_body_frame_in_our_world(motive: MotiveEmulator) -> None:
    # The body 10, 20, 30 cm from Motive's origin, turned 90 degrees about Motive's up axis (y);
    # the eyes 10 cm along the body's own z. NatNet sends (qx, qy, qz, qw).
    motive.position_m = (0.1, 0.2, 0.3)
    motive.orientation_xyzw = (0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4))
    dev = _device(motive, eye_offset_cm=[0.0, 0.0, 10.0], offset_cm=[1.0, 2.0, 3.0])
    dev.open()
    try:
        _wait(lambda: len(dev.poll()) > 0)
        time.sleep(0.05)
        poses = dev.poll()
    finally:
        dev.close()
    assert poses and all(p.valid for p in poses)
    p = poses[-1]
    # Motive y up -> our z up: a Motive point (x, y, z) is ours at (x, -z, y). The body's z turned
    # 90 degrees about Motive's y is Motive's x: the eyes lie 10 cm further along our x.
    assert p.position_cm == pytest.approx((10.0 + 10.0 + 1.0, -30.0 + 2.0, 20.0 + 3.0), abs=1e-4)
    q = p.orientation_wxyz
    assert sum(v * v for v in q) == pytest.approx(1.0) and q[0] >= 0
    # The frame rotation applies to the orientation too: the body's axes, seen in our world.
    assert _rotate(q, (0.0, 0.0, 1.0)) == pytest.approx((1.0, 0.0, 0.0), abs=1e-6)  # body z: Motive x
    assert _rotate(q, (1.0, 0.0, 0.0)) == pytest.approx((0.0, 1.0, 0.0), abs=1e-6)  # body x: Motive -z
    assert _rotate(q, (0.0, 1.0, 0.0)) == pytest.approx((0.0, 0.0, 1.0), abs=1e-6)  # body y: Motive up


def test_body_to_head_turns_the_body_axes_into_the_head_frame(motive: MotiveEmulator) -> None:
    # A body made with its x pointing forward: the head's x (along the eyes) is the body's -z.
    dev = _device(motive, body_to_head=[0, 0, 1, 0, 1, 0, -1, 0, 0])
    dev.open()
    try:
        _wait(lambda: len(dev.poll()) > 0)
        time.sleep(0.03)
        p = dev.poll()[-1]
    finally:
        dev.close()
    # head x -> body (0, 0, -1) -> Motive (0, 0, -1) -> ours (0, 1, 0)
    assert _rotate(p.orientation_wxyz, (1.0, 0.0, 0.0)) == pytest.approx((0.0, 1.0, 0.0), abs=1e-6)


def test_an_untracked_head_gives_lost_poses_and_says_what_to_check(motive: MotiveEmulator) -> None:
    motive.tracked = False
    dev = _device(motive)
    dev.open()
    try:
        _wait(lambda: dev.status().extra.get("untracked", 0) > 3)
        poses = dev.poll()
        status = dev.status()
    finally:
        dev.close()
    assert poses and not any(p.valid for p in poses)
    assert all(math.isnan(v) for v in poses[-1].orientation_wxyz)
    assert status.health is DeviceHealth.OK
    assert "head rigid body 2" in status.detail and "Assets pane" in status.detail


def test_a_mirroring_matrix_is_refused_with_what_to_change() -> None:
    with pytest.raises(ValidationError, match="flip the sign of one row"):
        Options(rotation=[1, 0, 0, 0, 0, 1, 0, 1, 0])
    with pytest.raises(ValidationError, match="body_to_head is not orthonormal"):
        Options(body_to_head=[1, 0, 0, 0, 2, 0, 0, 0, 1])


def test_a_connected_head_body_reaches_the_hardware_console(tmp_path: Path, motive: MotiveEmulator) -> None:
    settings = Settings(data_dir=tmp_path, backend="hardware")
    store = Store(settings.resolved_database_url)
    system = VergenceSystem(settings, store)
    manager = system.device_manager
    assert manager is not None and system.head_pose is None
    try:
        manager.assign(
            "head_pose", "natnet-head", {"server_address": "127.0.0.1", "command_port": motive.port}
        )
        _wait(lambda: manager.view("head_pose").state == "connected")
        assert isinstance(system.head_pose, HeadPoseSlot)
        time.sleep(0.1)
        system.tick_gaze()
        latest = system.head_poses.latest()
        assert latest is not None and latest.valid
        assert system.head_pose_topic.count > 0
        time.sleep(0.3)
        system.tick_gaze()
        head = {d.kind: d for d in system.device_statuses()}["head pose (OptiTrack NatNet)"]
        assert head.rate_hz == pytest.approx(120.0, rel=0.2)
        manager.unassign("head_pose")
        assert system.head_pose is None
    finally:
        system.close()
        store.close()
