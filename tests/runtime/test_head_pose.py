"""Head poses paired with gaze frames: the real simulated world, eye cameras and head pose
source, stepped in simulated time through the system's own loops."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from backend.config import Settings
from backend.runtime.head_pose import MAX_PAIR_AGE_S, HeadPoseBuffer, quat_angle_deg
from backend.runtime.registry import build_sim_devices
from backend.runtime.system import VergenceSystem
from backend.study.store import Store
from backend.types import BinocularSample, HeadPoseSample, Vec3
from sim.devices import SimHeadPoseSource


@pytest.fixture
def system(tmp_path: Path) -> Iterator[VergenceSystem]:
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin", "participant_seed": 5})
    store = Store(settings.resolved_database_url)
    s = VergenceSystem(settings, store)
    s.open()
    yield s
    s.close()
    store.close()


def test_every_gaze_frame_carries_the_head_pose_of_its_instant(system: VergenceSystem) -> None:
    assert isinstance(system.head_pose, SimHeadPoseSource)
    got: list[BinocularSample] = []
    system.gaze_topic.subscribe(got.append)
    system.step_sim(1.0)
    assert len(got) == pytest.approx(system.gaze.nominal_rate_hz, rel=0.05)
    for s in got:
        pose = s.head_pose
        assert pose is not None and pose.valid
        assert 0.0 <= s.t_s - pose.t_s <= MAX_PAIR_AGE_S
        q = pose.orientation_wxyz
        assert math.isclose(sum(v * v for v in q), 1.0, rel_tol=1e-6)
    # The head pose source runs on the cameras' clock: most frames find the pose of their own frame.
    same = sum(1 for s in got if s.head_pose is not None and s.head_pose.t_s == s.t_s)
    assert same >= 0.9 * len(got)
    # The poses are the participant's head: the cyclopean point, within the source's mm of noise.
    world = system.sim
    assert world is not None
    true = world.participant.head_pose()
    last = got[-1].head_pose
    assert last is not None
    assert math.dist(last.position_cm, true.position_cm) < 0.2
    # The console's measure of the stream: the cameras' rate.
    assert system.head_poses.rate_hz(system.clock.now()) == pytest.approx(system.gaze.nominal_rate_hz, rel=0.05)
    statuses = {d.name: d for d in system.device_statuses()}
    assert statuses["sim-head"].rate_hz == pytest.approx(system.gaze.nominal_rate_hz, rel=0.05)


def test_a_frame_without_a_recent_valid_pose_gets_a_lost_pose() -> None:
    devices = build_sim_devices(Settings(sim={"arm_model": "builtin", "participant_seed": 3}))
    world = devices.sim_world
    assert world is not None and devices.head_pose is not None
    source = devices.head_pose
    source.open()
    buffer = HeadPoseBuffer()
    world.advance_to(world.clock.now() + 0.5)
    poses = list(source.poll())
    buffer.add(poses)
    newest = poses[-1]
    # At or before: a frame just after the newest pose takes it, one before the first pose gets none.
    assert buffer.pair(newest.t_s + 0.05) == newest
    assert buffer.pair(newest.t_s) == newest
    assert buffer.pair(poses[len(poses) // 2].t_s) == poses[len(poses) // 2]
    before = buffer.pair(poses[0].t_s - 1e-3)
    assert not before.valid and before.t_s == poses[0].t_s - 1e-3
    # Older than 0.1 s: the head may have moved since, so the frame is told the pose is lost.
    stale = buffer.pair(newest.t_s + MAX_PAIR_AGE_S + 0.01)
    assert not stale.valid and all(math.isnan(v) for v in stale.position_cm)
    # An untracked body in between is skipped for the newest valid pose before it.
    gap = HeadPoseSample.lost(newest.t_s + 0.01)
    buffer.add([gap])
    assert buffer.pair(newest.t_s + 0.02) == newest
    # Poses out of time order are not kept (the pairing searches back in time order).
    buffer.add([poses[0]])
    assert buffer.latest() == gap
    assert buffer.rate_hz(newest.t_s) == pytest.approx(source.nominal_rate_hz, rel=0.05)
    source.close()


def test_motion_measures_the_spread_of_positions_and_orientations() -> None:
    buffer = HeadPoseBuffer()
    c, s = math.cos(math.radians(5.0)), math.sin(math.radians(5.0))
    buffer.add(
        [
            HeadPoseSample(0.0, Vec3(0.0, 40.0, 30.0), (1.0, 0.0, 0.0, 0.0)),
            HeadPoseSample(1.0, Vec3(0.3, 40.0, 30.0), (c, 0.0, 0.0, s)),
            HeadPoseSample(2.0, Vec3(0.0, 40.4, 30.0), (1.0, 0.0, 0.0, 0.0)),
            HeadPoseSample.lost(2.5),
        ]
    )
    m = buffer.motion(2.5, window_s=3.0)
    assert m is not None and m.samples == 3
    assert m.translation_mm == pytest.approx(5.0)  # (0.3, 0.4) cm apart
    assert m.rotation_deg == pytest.approx(10.0)
    assert quat_angle_deg((1.0, 0.0, 0.0, 0.0), (c, s, 0.0, 0.0)) == pytest.approx(10.0)
    assert buffer.motion(2.5, window_s=1.0) is None  # one valid pose in it (2.0 s) is no motion measure
    assert buffer.motion(10.0, window_s=3.0) is None


def test_a_console_without_a_head_pose_source_pairs_nothing(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, backend="hardware")
    store = Store(settings.resolved_database_url)
    s = VergenceSystem(settings, store)
    try:
        assert s.head_pose is None  # the role is there, but no driver is connected
        s.tick_gaze()
        assert s.head_poses.latest() is None and s.gaze_topic.count == 0
        head = {d.kind: d for d in s.device_statuses()}["head_pose"]
        assert "optional" in head.detail and "Devices page" in head.detail
    finally:
        s.close()
        store.close()


def test_the_head_support_setting_seats_the_simulated_participant_head_free() -> None:
    free = build_sim_devices(Settings(sim={"arm_model": "builtin", "head_support": "free"}))
    rest = build_sim_devices(Settings(sim={"arm_model": "builtin"}))
    assert free.sim_world is not None and rest.sim_world is not None
    p_free, p_rest = free.sim_world.participant.params, rest.sim_world.participant.params
    assert p_free.head_support == "free" and p_rest.head_support == "chin_rest"
    assert p_free == p_rest.head_free_setup()  # the same participant, only the head support differs
    assert free.head_pose is not None
    free.head_pose.open()
    assert "participant free" in free.head_pose.status().detail
