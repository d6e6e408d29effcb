"""The believed head in the 3-D view: the poses computed from a head pose (pure functions), the
Viser handles headless, and the live snapshot from the simulated head pose source."""

from __future__ import annotations

import math
import socket
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from backend.config import Settings
from backend.runtime.system import VergenceSystem
from backend.study.store import Store
from backend.types import Vec3
from backend.view3d.live import LiveView
from backend.view3d.scene import Scene3D, gaze_rays_m, head_centre_cm, start_viser
from backend.view3d.snapshot import HALF_IPD_CM, GazeCursor, SceneSnapshot, believed_head


def _yaw(deg: float) -> tuple[float, float, float, float]:
    h = math.radians(deg) / 2
    return (math.cos(h), 0.0, 0.0, math.sin(h))


def test_the_eyes_sit_either_side_of_the_reported_point_along_the_head_x() -> None:
    head = believed_head((0.0, 75.0, 25.0), (1.0, 0.0, 0.0, 0.0))
    assert head is not None
    assert head.left_eye_cm == pytest.approx((HALF_IPD_CM, 75.0, 25.0))  # the left eye on +x
    assert head.right_eye_cm == pytest.approx((-HALF_IPD_CM, 75.0, 25.0))
    assert head_centre_cm(head) == pytest.approx((0.0, 83.0, 25.0))  # behind the eyes, away from the table
    # Turned 90 degrees about z: the head's x is the world's y.
    turned = believed_head((0.0, 75.0, 25.0), _yaw(90.0))
    assert turned is not None
    assert turned.left_eye_cm == pytest.approx((0.0, 75.0 + HALF_IPD_CM, 25.0), abs=1e-9)
    assert head_centre_cm(turned) == pytest.approx((-8.0, 75.0, 25.0), abs=1e-9)
    rays = gaze_rays_m(turned, (0.0, 20.0, 10.0))
    assert rays[0] == [pytest.approx((0.0, 0.75 + HALF_IPD_CM / 100, 0.25)), pytest.approx((0.0, 0.2, 0.1))]
    # A lost pose draws nothing; a quaternion off unit length is normalised.
    assert believed_head((math.nan,) * 3, (math.nan,) * 4) is None
    scaled = believed_head((0.0, 0.0, 0.0), (2.0, 0.0, 0.0, 0.0))
    assert scaled is not None and scaled.orientation_wxyz == (1.0, 0.0, 0.0, 0.0)


@pytest.fixture()
def scene() -> Iterator[Scene3D]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    server = start_viser(host="127.0.0.1", port=port)
    try:
        yield Scene3D(server)
    finally:
        server.stop()


def test_the_scene_shows_the_believed_head_and_its_rays_and_hides_them_without(scene: Scene3D) -> None:
    head = believed_head((1.0, 70.0, 30.0), _yaw(10.0))
    scene.update(SceneSnapshot(head=head, gaze=GazeCursor(Vec3(0.0, 20.0, 5.0), Vec3(0.5, 0.5, 0.5))))
    assert scene.pose_head.visible and all(e.visible for e in scene.pose_eyes) and scene.pose_rays.visible
    assert head is not None
    np.testing.assert_allclose(scene.pose_eyes[0].position, np.array(head.left_eye_cm) / 100, atol=1e-9)
    np.testing.assert_allclose(scene.pose_head.wxyz, head.orientation_wxyz, atol=1e-9)
    scene.update(SceneSnapshot(head=head, gaze=None))
    assert scene.pose_head.visible and not scene.pose_rays.visible
    scene.update(SceneSnapshot(head=None))
    assert not scene.pose_head.visible and not any(e.visible for e in scene.pose_eyes)


def test_the_live_snapshot_takes_the_head_from_the_head_pose_source(tmp_path: Path) -> None:
    settings = Settings(
        data_dir=tmp_path, sim={"arm_model": "builtin", "head_support": "free"}, server={"enable_viser": False}
    )
    store = Store(settings.resolved_database_url)
    system = VergenceSystem(settings, store)
    system.open()
    try:
        view = LiveView(system, None)  # type: ignore[arg-type]  # snapshots only: no Viser scene
        assert view.snapshot().head is None  # no pose yet
        system.step_sim(0.5)
        snap = view.snapshot()
        assert snap.head is not None and system.sim is not None
        true_eyes = system.sim.participant.eye_centres_world_cm
        # The believed eyes (a typical IPD) lie within millimetres of the participant's own.
        assert math.dist(snap.head.left_eye_cm, true_eyes[0]) < 0.6
        assert math.dist(snap.head.right_eye_cm, true_eyes[1]) < 0.6
    finally:
        system.close()
        store.close()
