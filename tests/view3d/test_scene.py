"""The Viser scene, headless: a real server on a free port, snapshots in, handles checked."""

from __future__ import annotations

import socket
import urllib.request
from collections.abc import Iterator

import numpy as np
import pytest

from backend.types import GripperState, Vec3
from backend.view3d.demo import DEMO_OBJECTS, demo_arm, demo_path, demo_snapshot, demo_validation_points
from backend.view3d.scene import (
    CURSOR_MIN_RADIUS_CM,
    Scene3D,
    capsule_mesh,
    cursor_radii_cm,
    iframe_url,
    start_viser,
)
from backend.view3d.snapshot import GazeCursor, SceneSnapshot, arm_geoms_from_metres


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture()
def scene() -> Iterator[Scene3D]:
    server = start_viser(host="127.0.0.1", port=_free_port())
    try:
        yield Scene3D(server)
    finally:
        server.stop()


def test_server_serves_the_client_on_its_own_port(scene: Scene3D) -> None:
    url = iframe_url(scene._server)
    with urllib.request.urlopen(url, timeout=10) as resp:
        assert resp.status == 200
        assert b'<div id="root">' in resp.read()


def test_arm_geoms_are_created_once_and_then_moved(scene: Scene3D) -> None:
    scene.update(demo_snapshot(0.0))
    handles = scene.arm_handles
    assert {"base", "shoulder", "upper_arm", "forearm", "finger_left", "finger_right"} <= set(handles)
    before = {k: np.array(h.position) for k, h in handles.items()}
    for i in range(1, 6):
        scene.update(demo_snapshot(0.4 * i))
    after = scene.arm_handles
    assert all(after[k] is handles[k] for k in handles), "handles must be reused, not recreated"
    assert not np.allclose(before["forearm"], after["forearm"].position)
    # Base stays put; positions are in metres.
    np.testing.assert_allclose(after["base"].position, (0.0, 0.0, 0.03), atol=1e-9)
    assert scene.updates == 6


def test_gaze_cursor_follows_and_its_size_shows_the_uncertainty(scene: Scene3D) -> None:
    snap = SceneSnapshot(gaze=GazeCursor(Vec3(1.0, 30.0, 10.0), Vec3(0.5, 1.0, 4.0)), max_gaze_sd_cm=3.0)
    scene.update(snap)
    assert scene.cursor.visible
    np.testing.assert_allclose(scene.cursor.position, (0.01, 0.30, 0.10), atol=1e-9)
    assert scene.cursor.scale == pytest.approx((CURSOR_MIN_RADIUS_CM, 2.0, 8.0))
    # sd norm 4.15 cm > 3 cm threshold: drawn as too uncertain (amber), not green.
    uncertain_colour = tuple(scene.cursor.color)
    scene.update(SceneSnapshot(gaze=GazeCursor(Vec3(-5.0, 25.0, 5.0), Vec3(0.3, 0.3, 0.3))))
    np.testing.assert_allclose(scene.cursor.position, (-0.05, 0.25, 0.05), atol=1e-9)
    assert tuple(scene.cursor.color) != uncertain_colour
    assert scene.cursor.scale == pytest.approx((1.0, 1.0, 1.0))
    scene.update(SceneSnapshot(gaze=None))
    assert not scene.cursor.visible


def test_refused_command_is_shown_on_the_cursor(scene: Scene3D) -> None:
    scene.update(
        SceneSnapshot(
            gaze=GazeCursor(Vec3(0, 30, 10), Vec3(0.3, 0.3, 0.3)), refusal_reason="outside work volume"
        )
    )
    assert "outside work volume" in scene.cursor_label.text


def test_calibration_path_validation_points_and_marker(scene: Scene3D) -> None:
    path = demo_path(200)
    points = demo_validation_points()
    scene.update(
        SceneSnapshot(
            calibration_path_cm=path,
            validation_points_cm=points,
            validation_index=1,
            marker_target_cm=points[1],
        )
    )
    assert scene.path.visible
    assert scene.path.points.shape == (199, 2, 3)
    np.testing.assert_allclose(scene.path.points[0, 0], path[0] / 100.0, atol=1e-6)
    assert len(scene.validation_handles) == len(points)
    assert scene.validation_handles[1].scale == pytest.approx(1.6)
    assert scene.marker.visible
    np.testing.assert_allclose(scene.marker.position, np.asarray(points[1]) / 100.0, atol=1e-9)
    first = scene.validation_handles
    scene.update(
        SceneSnapshot(
            calibration_path_cm=path,
            validation_points_cm=points,
            validation_index=2,
            marker_target_cm=points[2],
        )
    )
    assert scene.validation_handles == first
    assert scene.validation_handles[2].scale == pytest.approx(1.6)
    scene.update(SceneSnapshot())
    assert not scene.path.visible and not scene.marker.visible and scene.validation_handles == []


def test_objects_and_attended_highlight(scene: Scene3D) -> None:
    scene.update(SceneSnapshot(objects=DEMO_OBJECTS, attended_object="blue ball"))
    assert set(scene.object_handles) == {o.name for o in DEMO_OBJECTS}
    assert scene.highlight.visible
    np.testing.assert_allclose(
        scene.highlight.position, np.asarray(DEMO_OBJECTS[2].xyz_cm) / 100.0, atol=1e-9
    )
    moved = DEMO_OBJECTS[0].__class__(
        DEMO_OBJECTS[0].name,
        Vec3(-10.0, 25.0, 4.0),
        DEMO_OBJECTS[0].size_cm,
        DEMO_OBJECTS[0].rgba,
        "cylinder",
    )
    scene.update(SceneSnapshot(objects=(moved,)))
    assert set(scene.object_handles) == {moved.name}
    np.testing.assert_allclose(scene.object_handles[moved.name].position, (-0.10, 0.25, 0.04), atol=1e-9)
    assert not scene.highlight.visible


def test_changed_arm_shape_rebuilds_only_that_geom(scene: Scene3D) -> None:
    scene.update(
        SceneSnapshot(arm_geoms=demo_arm(Vec3(0, 30, 14), GripperState.OPEN), ee_xyz_cm=Vec3(0, 30, 14))
    )
    base = scene.arm_handles["base"]
    geoms = list(demo_arm(Vec3(0, 30, 14)))
    geoms[0] = geoms[0].__class__("base", "cylinder", (7.0, 3.0), geoms[0].rgba, geoms[0].pos_cm)
    scene.update(SceneSnapshot(arm_geoms=tuple(geoms[:-1])))
    assert scene.arm_handles["base"] is not base
    assert "finger_right" not in scene.arm_handles


def test_gripper_label_without_arm_geoms_uses_the_ee_marker(scene: Scene3D) -> None:
    scene.update(SceneSnapshot(ee_xyz_cm=Vec3(0, 30, 10), gripper=GripperState.CLOSED))
    assert scene.ee_marker.visible
    assert scene.ee_label.text.startswith("gripper closed")


def test_update_is_cheap() -> None:
    import time

    server = start_viser(port=_free_port())
    try:
        scene = Scene3D(server)
        scene.update(demo_snapshot(0.0, calibrating=True))
        t0 = time.perf_counter()
        for i in range(100):
            scene.update(demo_snapshot(0.05 * i, calibrating=True))
        per_update_ms = (time.perf_counter() - t0) * 10
    finally:
        server.stop()
    assert per_update_ms < 20.0, f"{per_update_ms:.2f} ms per update"


def test_metre_geoms_convert_to_cm() -> None:
    geoms = arm_geoms_from_metres(
        [
            ("link", "capsule", (0.02, 0.1, 0), (1, 0, 0, 1), (0.1, 0.2, 0.3), (1, 0, 0, 0)),
            ("terrain", "hfield", (1, 1, 1), (1, 1, 1, 1), (0, 0, 0), (1, 0, 0, 0)),
        ]
    )
    assert len(geoms) == 1
    assert geoms[0].size_cm == pytest.approx((2.0, 10.0, 0.0))
    assert geoms[0].pos_cm == pytest.approx((10.0, 20.0, 30.0))


def test_capsule_mesh_is_closed_and_bounded() -> None:
    verts, faces = capsule_mesh(1.0, 2.0)
    assert verts[:, 2].max() == pytest.approx(3.0) and verts[:, 2].min() == pytest.approx(-3.0)
    assert faces.max() < len(verts)
    # Closed surface: every edge is shared by exactly two triangles.
    edges: dict[tuple[int, int], int] = {}
    for a, b, c in faces:
        for e in ((a, b), (b, c), (c, a)):
            k = (int(min(e)), int(max(e)))
            edges[k] = edges.get(k, 0) + 1
    assert set(edges.values()) == {2}


def test_cursor_radius_is_clamped() -> None:
    assert cursor_radii_cm(GazeCursor(Vec3(0, 0, 0), Vec3(0.0, 100.0, float("nan")))) == (
        CURSOR_MIN_RADIUS_CM,
        25.0,
        25.0,
    )


def test_geoms_that_cannot_be_drawn_are_left_out(scene: Scene3D) -> None:
    from backend.view3d.snapshot import ArmGeom

    geoms = (
        ArmGeom("floor", "plane", (0.0, 0.0, 1.0), (1, 1, 1, 1), Vec3(0, 0, 0)),
        ArmGeom("empty_mesh", "mesh", (), (1, 1, 1, 1), Vec3(0, 0, 0)),
        ArmGeom("pad", "plane", (5.0, 5.0, 0.1), (1, 1, 1, 1), Vec3(0, 0, 0)),
        ArmGeom("blob", "ellipsoid", (1.0, 2.0, 3.0), (1, 0, 0, 1), Vec3(0, 10, 10)),
        ArmGeom(
            "tri",
            "mesh",
            (),
            (0, 1, 0, 1),
            Vec3(0, 0, 5),
            mesh_vertices_cm=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float64),
            mesh_faces=np.array([[0, 1, 2]], dtype=np.int32),
        ),
    )
    scene.update(SceneSnapshot(arm_geoms=geoms))
    scene.update(SceneSnapshot(arm_geoms=geoms))
    assert set(scene.arm_handles) == {"pad", "blob", "tri"}
    np.testing.assert_allclose(scene.arm_handles["blob"].scale, (0.01, 0.02, 0.03))


def test_the_workspace_plane_buttons_gaze_and_learned_path_are_drawn(scene: Scene3D) -> None:
    from backend.view3d.snapshot import PlaneItem, WorkspaceView

    def rect(x0: float, y0: float, w: float, h: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
        return (Vec3(x0, y0, 0.0), Vec3(x0 + w, y0, 0.0), Vec3(x0 + w, y0 + h, 0.0), Vec3(x0, y0 + h, 0.0))

    plane = rect(30.0, -30.0, 40.0, 60.0)
    items = (
        PlaneItem("L", "learn", rect(32.0, -28.0, 6.0, 10.0)),
        PlaneItem("S", "stop", rect(32.0, -14.0, 6.0, 10.0)),
        PlaneItem("T1", "target", rect(50.0, 0.0, 4.0, 4.0), lit=True),
    )
    ws = WorkspaceView(
        plane,
        items,
        gaze_cm=Vec3(52.0, 2.0, 0.0),
        fixation_groups_cm=(Vec3(40.0, 0.0, 0.0), Vec3(52.0, 2.0, 0.0)),
        learned_path_cm=(Vec3(40.0, 0.0, 5.0), Vec3(52.0, 2.0, 5.0), Vec3(60.0, 10.0, 5.0)),
        state="replaying",
    )
    scene.update(SceneSnapshot(workspace=ws, show_table=False))
    handles = scene.workspace_item_handles
    assert set(handles) == {"L", "S", "T1"}
    assert tuple(handles["T1"].color) == (250, 200, 40)  # lit
    assert tuple(handles["L"].color) != tuple(handles["T1"].color)
    assert scene.gaze_2d.visible and np.allclose(scene.gaze_2d.position, (0.52, 0.02, 0.0))
    assert scene.learned.visible and len(scene.learned.points) == 2
    assert not scene.table.visible
    # Same layout again: the handles are kept; the target goes dark.
    dark = WorkspaceView(plane, (items[0], items[1], PlaneItem("T1", "target", items[2].corners_cm, lit=False)))
    scene.update(SceneSnapshot(workspace=dark))
    assert scene.workspace_item_handles["T1"] is handles["T1"]
    assert tuple(handles["T1"].color) == (200, 200, 190)
    assert not scene.learned.visible and not scene.gaze_2d.visible
    scene.update(SceneSnapshot())
    assert scene.workspace_item_handles == {}


def test_the_reaching_rig_is_drawn_from_a_live_session(scene: Scene3D) -> None:
    from backend.control.buttons import ButtonLayout
    from backend.runtime.reaching import ReachingSession
    from backend.runtime.reaching_rig import ReachingWorld, default_panel
    from backend.study.reaching_task import Subroutine, schedule
    from backend.view3d.live import reaching_snapshot

    world = ReachingWorld(seed=2, source="builtin")
    panel = default_panel()
    order = schedule(len(panel.targets), cycles=1, blocks=1, random_between=1)
    session = ReachingSession(world, panel, order, Subroutine.WITH_SUPPORT, ButtonLayout.paper_default(world.board.size_px))
    for _ in range(300):  # 3 s: the first target is lit and fixated
        session.step()
    snap = reaching_snapshot(session)
    assert snap.workspace is not None and not snap.show_table
    names = {i.name for i in snap.workspace.items}
    assert {"L", "S", "RP", "T1"} <= names
    assert [i.name for i in snap.workspace.items if i.lit] == [session.run.lit.name]  # type: ignore[union-attr]
    # The Panda's geoms sit beside the participant, in the world frame (base at x = -48 cm).
    xs = [g.pos_cm.x for g in snap.arm_geoms]
    assert len(snap.arm_geoms) >= 8 and min(xs) > -70 and max(xs) < 10
    scene.update(snap)
    assert scene.workspace_item_handles.keys() >= {"L", "T1"}
    assert len(scene.arm_handles) == len(snap.arm_geoms)
