"""The Viser 3-D view of the work space: arm, objects, gaze cursor, calibration path.

Viser runs its own HTTP/WebSocket server on its own port in this process; the
console embeds it in an iframe whose URL comes from ``server.get_port()`` (the
port moves on when the requested one is taken).

``Scene3D.update(snapshot)`` is called about 20 times a second from a runtime
thread. It creates every handle once and afterwards only moves, scales, recolours
or hides them, all inside ``server.atomic()``; shapes are rebuilt only when a
snapshot brings a different arm or a different set of objects.

Units: snapshots are in centimetres (the boundary's unit); the scene is in metres
(Viser's unit). The conversion happens here and nowhere else. The world frame is
the robot base frame of ``backend.types`` (z up), which is Viser's default up axis.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import viser

from backend.types import GripperState, Vec3, WorkVolume
from backend.view3d.snapshot import (
    ArmGeom,
    BelievedHead,
    GazeCursor,
    PlaneItem,
    Rgba,
    SceneObject,
    SceneSnapshot,
    WorkspaceView,
    rotate,
)

__all__ = [
    "CURSOR_MIN_RADIUS_CM",
    "Scene3D",
    "SceneSnapshot",
    "cursor_radii_cm",
    "iframe_url",
    "start_viser",
]

log = logging.getLogger(__name__)

CM = 0.01
"""Metres per centimetre: every snapshot length is multiplied by this once, here."""

CURSOR_MIN_RADIUS_CM = 1.0
"""Smallest drawn semi-axis of the gaze cursor, so a confident cursor stays visible [cm]."""
CURSOR_MAX_RADIUS_CM = 25.0
CURSOR_SIGMAS = 2.0
"""The cursor's semi-axes are this many predictive sd per axis (about a 95 % interval)."""

# A calm palette: neutral table, muted arm, clear signal colours for the cursor.
COLOUR_TABLE = (222, 216, 204)
COLOUR_VOLUME = (90, 110, 140)
COLOUR_CURSOR_OK = (34, 160, 90)
COLOUR_CURSOR_UNCERTAIN = (230, 150, 30)
COLOUR_CURSOR_REFUSED = (205, 55, 55)
COLOUR_EYE_LINE = (70, 90, 200)
COLOUR_PATH = (70, 130, 200)
COLOUR_VALIDATION = (120, 120, 130)
COLOUR_VALIDATION_DONE = (170, 200, 175)
COLOUR_VALIDATION_NOW = (200, 60, 160)
COLOUR_MARKER = (220, 40, 150)
COLOUR_TARGET = (30, 60, 160)
COLOUR_HIGHLIGHT = (34, 160, 90)
COLOUR_GRIPPER = {
    GripperState.OPEN: (60, 140, 220),
    GripperState.CLOSED: (220, 120, 40),
    GripperState.MOVING: (200, 190, 60),
    GripperState.ABSENT: (120, 120, 130),
}

COLOUR_PLANE = (235, 232, 222)
COLOUR_PLANE_EDGE = (90, 110, 140)
COLOUR_ITEM = {
    "learn": (60, 140, 220),
    "stop": (205, 55, 55),
    "rest": (120, 120, 130),
    "custom": (150, 110, 200),
    "target": (200, 200, 190),
}
COLOUR_ITEM_LIT = (250, 200, 40)
COLOUR_GAZE_2D = (34, 160, 90)
COLOUR_FIXATION_GROUP = (70, 90, 200)
COLOUR_LEARNED = (220, 120, 40)

_IDENTITY_WXYZ = (1.0, 0.0, 0.0, 0.0)


def start_viser(host: str = "127.0.0.1", port: int = 8080) -> viser.ViserServer:
    """Start the Viser server for the 3-D view, bound to ``host`` only.

    The port moves on to the next free one when ``port`` is taken: build the iframe
    URL from ``server.get_port()`` (see ``iframe_url``). No share link is ever
    requested (that would open a tunnel to the internet).
    """
    banner = io.StringIO()
    with contextlib.redirect_stdout(banner):  # Viser prints a banner table; it goes to the log instead.
        server = viser.ViserServer(host=host, port=port, label="Vergence 3-D view", verbose=False)
    log.debug("viser: %s", banner.getvalue().strip())
    # The client has a message that asks the server for a public share link (a tunnel to
    # the internet). The button is hidden below; this makes the request a logged no-op too.
    server.request_share_url = _refuse_share_url  # type: ignore[method-assign]
    server.gui.configure_theme(
        show_logo=False,
        show_share_button=False,
        brand_color=(44, 110, 170),
    )
    server.gui.main_panel.minimize()  # The scene tree and settings are for developers; keep them out of the way.
    server.scene.set_up_direction("+z")
    # The clinician's view: from the participant's right, above the table, so arm (left),
    # work volume (middle) and participant (right) are all in view.
    server.initial_camera.position = (0.72, 0.62, 0.42)
    server.initial_camera.look_at = (0.0, 0.36, 0.13)
    log.info("Viser 3-D view on http://%s:%d/", host, server.get_port())
    return server


def _refuse_share_url(verbose: bool = True) -> None:
    log.warning("A Viser share link was requested and refused: the 3-D view stays on this machine.")
    return None


def iframe_url(server: viser.ViserServer, host: str = "127.0.0.1") -> str:
    """The URL a browser on this machine uses for the embedded 3-D view."""
    return f"http://{host}:{server.get_port()}/"


def cursor_radii_cm(gaze: GazeCursor) -> tuple[float, float, float]:
    """Semi-axes of the drawn cursor ellipsoid: ``CURSOR_SIGMAS`` sd per axis, clamped [cm]."""
    return tuple(  # type: ignore[return-value]
        min(max(CURSOR_SIGMAS * abs(s), CURSOR_MIN_RADIUS_CM), CURSOR_MAX_RADIUS_CM)
        if math.isfinite(s)
        else CURSOR_MAX_RADIUS_CM
        for s in gaze.sd_cm
    )


def _m(p: Iterable[float]) -> tuple[float, float, float]:
    x, y, z = p
    return (x * CM, y * CM, z * CM)


def _rgb(rgba: Rgba) -> tuple[int, int, int]:
    return (round(255 * rgba[0]), round(255 * rgba[1]), round(255 * rgba[2]))


def _opacity(rgba: Rgba) -> float | None:
    return None if rgba[3] >= 0.999 else max(float(rgba[3]), 0.05)


def _box_edges_m(volume: WorkVolume) -> npt.NDArray[np.float32]:
    """The 12 edges of an axis-aligned box as (12, 2, 3) segment end points [m]."""
    lo = np.asarray(volume.min_cm, dtype=np.float64) * CM
    hi = np.asarray(volume.max_cm, dtype=np.float64) * CM
    corners = np.array([[hi[i] if (k >> i) & 1 else lo[i] for i in range(3)] for k in range(8)])
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return np.array([[corners[a], corners[b]] for a, b in edges], dtype=np.float32)


def capsule_mesh(
    radius: float, half_length: float, segments: int = 20, rings: int = 6
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int32]]:
    """Vertices and triangles of a capsule along local z (MuJoCo's capsule), in the given unit."""
    verts: list[tuple[float, float, float]] = []
    # Latitude rings from the top pole's first ring down to the bottom pole's last ring;
    # the upper hemisphere is shifted up by half_length, the lower one down.
    lats: list[tuple[float, float]] = []
    for i in range(1, rings + 1):
        lats.append((math.pi / 2 - (math.pi / 2) * i / rings, +half_length))
    for i in range(0, rings):
        lats.append((-(math.pi / 2) * i / rings, -half_length))
    verts.append((0.0, 0.0, radius + half_length))
    for phi, dz in lats:
        r = radius * math.cos(phi)
        z = radius * math.sin(phi) + dz
        for j in range(segments):
            th = 2 * math.pi * j / segments
            verts.append((r * math.cos(th), r * math.sin(th), z))
    verts.append((0.0, 0.0, -radius - half_length))
    faces: list[tuple[int, int, int]] = []
    n_rings = len(lats)
    for j in range(segments):  # top cap
        faces.append((0, 1 + j, 1 + (j + 1) % segments))
    for i in range(n_rings - 1):
        a0 = 1 + i * segments
        b0 = 1 + (i + 1) * segments
        for j in range(segments):
            j1 = (j + 1) % segments
            faces.append((a0 + j, b0 + j, b0 + j1))
            faces.append((a0 + j, b0 + j1, a0 + j1))
    bottom = len(verts) - 1
    last = 1 + (n_rings - 1) * segments
    for j in range(segments):
        faces.append((bottom, last + (j + 1) % segments, last + j))
    return np.asarray(verts, dtype=np.float32), np.asarray(faces, dtype=np.int32)


@dataclass
class _GeomHandle:
    handle: Any
    shape_key: tuple[object, ...]


class Scene3D:
    """Draws ``SceneSnapshot``s into a running Viser server.

    The static scene (table, work volume) and the fixed set of markers are created
    in the constructor; arm geoms and objects when a snapshot first brings them.
    ``update`` is thread-safe and cheap: it only sets positions, orientations,
    scales, colours and visibility on existing handles.
    """

    def __init__(self, server: viser.ViserServer) -> None:
        self._server = server
        self._lock = threading.Lock()
        self._volume: WorkVolume | None = None
        self._arm: dict[str, _GeomHandle] = {}
        self._objects: dict[str, _GeomHandle] = {}
        self._object_labels: dict[str, Any] = {}
        self._validation: list[Any] = []
        self._validation_key: tuple[Vec3, ...] = ()
        self._path_source: object | None = None
        self._skipped: set[str] = set()
        self._ws_key: tuple[object, ...] | None = None
        self._ws_items: dict[str, tuple[Any, Any]] = {}
        self._ws_groups: list[Any] = []
        self._ws_static: list[Any] = []
        self.updates = 0
        sc = server.scene
        with server.atomic():
            self.table = sc.add_box(
                "/table",
                color=COLOUR_TABLE,
                dimensions=(0.9, 0.8, 0.01),
                position=(0.0, 0.24, -0.005),
                cast_shadow=False,
            )
            self.grid = sc.add_grid(
                "/table_grid",
                width=0.9,
                height=0.8,
                cell_size=0.05,
                section_size=0.1,
                cell_color=(200, 195, 185),
                section_color=(170, 165, 155),
                position=(0.0, 0.24, 0.0008),
            )
            self.work_volume = sc.add_line_segments(
                "/work_volume",
                points=np.zeros((12, 2, 3), dtype=np.float32),
                colors=COLOUR_VOLUME,
                thickness=2.0,
                thickness_units="screen",
            )
            self.work_volume_label = sc.add_label(
                "/work_volume/label", "work volume", font_screen_scale=0.8, anchor="bottom-left"
            )
            # Gaze cursor: a unit sphere scaled to the uncertainty ellipsoid, plus a solid centre.
            self.cursor = sc.add_icosphere(
                "/gaze/cursor",
                radius=CM,
                color=COLOUR_CURSOR_OK,
                subdivisions=3,
                opacity=0.35,
                cast_shadow=False,
                receive_shadow=False,
                visible=False,
            )
            self.cursor_centre = sc.add_icosphere(
                "/gaze/centre", radius=0.5 * CM, color=COLOUR_CURSOR_OK, cast_shadow=False, visible=False
            )
            self.cursor_label = sc.add_label(
                "/gaze/label", "gaze", font_screen_scale=0.8, anchor="bottom-left", visible=False
            )
            self.eye_lines = sc.add_line_segments(
                "/gaze/eye_lines",
                points=np.zeros((2, 2, 3), dtype=np.float32),
                colors=COLOUR_EYE_LINE,
                thickness=1.5,
                thickness_units="screen",
                visible=False,
            )
            self.drop_line = sc.add_line_segments(
                "/gaze/drop_line",
                points=np.zeros((1, 2, 3), dtype=np.float32),
                colors=(120, 120, 120),
                thickness=1.0,
                thickness_units="screen",
                visible=False,
            )
            self.drop_shadow = sc.add_cylinder(
                "/gaze/drop_shadow",
                radius=CM,
                height=0.001,
                color=(90, 90, 90),
                opacity=0.35,
                cast_shadow=False,
                visible=False,
            )
            self.eyes = [
                sc.add_icosphere(
                    f"/participant/eye_{side}", radius=1.2 * CM, color=(250, 250, 250), visible=False
                )
                for side in ("left", "right")
            ]
            self.head = sc.add_icosphere(
                "/participant/head", radius=8.0 * CM, color=(215, 190, 165), opacity=0.3, visible=False
            )
            # The head as the head pose source reports it (issue 14): where the system believes
            # the head and eyes are, with each eye's ray to the gaze cursor.
            self.pose_head = sc.add_icosphere(
                "/head_pose/head", radius=9.0 * CM, color=(120, 170, 230), opacity=0.25, visible=False
            )
            self.pose_eyes = [
                sc.add_icosphere(f"/head_pose/eye_{side}", radius=1.0 * CM, color=(40, 90, 200), visible=False)
                for side in ("left", "right")
            ]
            self.pose_rays = sc.add_line_segments(
                "/head_pose/gaze_rays",
                points=np.zeros((2, 2, 3), dtype=np.float32),
                colors=(40, 90, 200),
                thickness=1.5,
                thickness_units="screen",
                visible=False,
            )
            self.path = sc.add_line_segments(
                "/calibration/path",
                points=np.zeros((1, 2, 3), dtype=np.float32),
                colors=COLOUR_PATH,
                thickness=2.0,
                thickness_units="screen",
                visible=False,
            )
            self.marker = sc.add_icosphere(
                "/calibration/marker", radius=1.5 * CM, color=COLOUR_MARKER, cast_shadow=False, visible=False
            )
            self.marker_label = sc.add_label(
                "/calibration/marker/label",
                "marker",
                font_screen_scale=0.8,
                anchor="bottom-left",
                position=(0.015, 0.0, 0.02),
            )
            self.command_target = sc.add_line_segments(
                "/command_target",
                points=np.array(
                    [
                        [[-0.03, 0, 0], [0.03, 0, 0]],
                        [[0, -0.03, 0], [0, 0.03, 0]],
                        [[0, 0, -0.03], [0, 0, 0.03]],
                    ],
                    dtype=np.float32,
                ),
                colors=COLOUR_TARGET,
                thickness=3.0,
                thickness_units="screen",
                visible=False,
            )
            self.ee_marker = sc.add_icosphere(
                "/arm_ee/marker", radius=1.5 * CM, color=COLOUR_GRIPPER[GripperState.OPEN], visible=False
            )
            self.ee_label = sc.add_label(
                "/arm_ee/label", "gripper open", font_screen_scale=0.8, anchor="bottom-left", visible=False
            )
            self.gaze_2d = sc.add_icosphere(
                "/workspace/gaze", radius=1.2 * CM, color=COLOUR_GAZE_2D, cast_shadow=False, visible=False
            )
            self.learned = sc.add_line_segments(
                "/workspace/learned_path",
                points=np.zeros((1, 2, 3), dtype=np.float32),
                colors=COLOUR_LEARNED,
                thickness=4.0,
                thickness_units="screen",
                visible=False,
            )
            self.highlight = sc.add_box(
                "/objects_highlight",
                color=COLOUR_HIGHLIGHT,
                dimensions=(1.0, 1.0, 1.0),
                wireframe=True,
                cast_shadow=False,
                visible=False,
            )

    # ------------------------------------------------------------------ updates

    def update(self, snap: SceneSnapshot) -> None:
        """Show ``snap``. Cheap after the first call with a given arm and object set."""
        with self._lock, self._server.atomic():
            self._update_volume(snap.work_volume)
            self._update_arm(snap)
            self._update_objects(snap)
            self._update_gaze(snap)
            self._update_head_pose(snap)
            self._update_calibration(snap)
            self._update_workspace(snap.workspace)
            self.table.visible = self.grid.visible = snap.show_table
            self.updates += 1

    def _update_volume(self, volume: WorkVolume) -> None:
        if volume == self._volume:
            return
        self._volume = volume
        self.work_volume.points = _box_edges_m(volume)
        self.work_volume_label.position = _m((volume.min_cm.x, volume.max_cm.y, volume.max_cm.z))

    def _update_arm(self, snap: SceneSnapshot) -> None:
        names = {g.name for g in snap.arm_geoms}
        for name in list(self._arm):
            if name not in names:
                self._arm.pop(name).handle.remove()
        for geom in snap.arm_geoms:
            key = geom.shape_key()
            entry = self._arm.get(geom.name)
            if entry is None or entry.shape_key != key:
                if entry is not None:
                    entry.handle.remove()
                handle = self._add_geom(geom)
                if handle is None:
                    if geom.name not in self._skipped:
                        self._skipped.add(geom.name)
                        log.warning(
                            "3-D view: arm geom %r of type %r cannot be drawn; it is left out",
                            geom.name,
                            geom.type,
                        )
                    self._arm.pop(geom.name, None)
                    continue
                entry = _GeomHandle(handle, key)
                self._arm[geom.name] = entry
            entry.handle.position = _m(geom.pos_cm)
            entry.handle.wxyz = geom.quat_wxyz
        ee = snap.ee_xyz_cm
        self.ee_marker.visible = ee is not None and not snap.arm_geoms
        # The gripper's state is labelled only when it is not simply open, to keep the view calm.
        self.ee_label.visible = ee is not None and snap.gripper not in (
            GripperState.OPEN,
            GripperState.ABSENT,
        )
        if ee is not None:
            self.ee_marker.position = _m(ee)
            self.ee_marker.color = COLOUR_GRIPPER[snap.gripper]
            self.ee_label.position = _m((ee.x + 2.0, ee.y, ee.z + 4.0))
            self.ee_label.text = f"gripper {snap.gripper.value}"

    def _add_geom(self, geom: ArmGeom) -> Any | None:
        """A handle for ``geom``, or None for what cannot be drawn (infinite planes, empty meshes)."""
        sc = self._server.scene
        name = f"/arm/{_safe(geom.name)}"
        colour, opacity = _rgb(geom.rgba), _opacity(geom.rgba)
        s = [v * CM for v in geom.size_cm]
        if geom.type == "box":
            return sc.add_box(name, color=colour, dimensions=(2 * s[0], 2 * s[1], 2 * s[2]), opacity=opacity)
        if geom.type == "sphere":
            return sc.add_icosphere(name, radius=s[0], color=colour, opacity=opacity, subdivisions=2)
        if geom.type == "cylinder":
            return sc.add_cylinder(name, radius=s[0], height=2 * s[1], color=colour, opacity=opacity)
        if geom.type == "capsule":
            verts, faces = capsule_mesh(s[0], s[1])
            return sc.add_mesh_simple(name, verts, faces, color=colour, opacity=opacity)
        if geom.type == "ellipsoid" and len(s) >= 3:
            return sc.add_icosphere(
                name, radius=1.0, color=colour, opacity=opacity, subdivisions=2, scale=(s[0], s[1], s[2])
            )
        if geom.type == "plane":
            if len(s) < 2 or s[0] <= 0 or s[1] <= 0:
                return None
            return sc.add_box(name, color=colour, dimensions=(2 * s[0], 2 * s[1], 0.002), opacity=opacity)
        if (
            geom.type != "mesh"
            or geom.mesh_vertices_cm is None
            or geom.mesh_faces is None
            or len(geom.mesh_faces) == 0
        ):
            return None
        verts = (np.asarray(geom.mesh_vertices_cm, dtype=np.float64) * CM).astype(np.float32)
        return sc.add_mesh_simple(
            name, verts, np.asarray(geom.mesh_faces, dtype=np.int32), color=colour, opacity=opacity
        )

    def _update_objects(self, snap: SceneSnapshot) -> None:
        sc = self._server.scene
        names = {o.name for o in snap.objects}
        for name in list(self._objects):
            if name not in names:
                self._objects.pop(name).handle.remove()
                self._object_labels.pop(name).remove()
        attended: SceneObject | None = None
        for obj in snap.objects:
            key = (obj.shape, obj.size_cm, obj.rgba)
            entry = self._objects.get(obj.name)
            if entry is None or entry.shape_key != key:
                if entry is not None:
                    entry.handle.remove()
                    self._object_labels.pop(obj.name).remove()
                entry = _GeomHandle(self._add_object(obj), key)
                self._objects[obj.name] = entry
                self._object_labels[obj.name] = sc.add_label(
                    f"/object_labels/{_safe(obj.name)}",
                    obj.name.replace("_", " "),
                    font_screen_scale=0.9,
                    anchor="bottom-center",
                )
            entry.handle.position = _m(obj.xyz_cm)
            self._object_labels[obj.name].position = _m(
                (obj.xyz_cm.x, obj.xyz_cm.y, obj.xyz_cm.z + obj.size_cm.z / 2 + 2.0)
            )
            if obj.name == snap.attended_object:
                attended = obj
        self.highlight.visible = attended is not None
        if attended is not None:
            self.highlight.position = _m(attended.xyz_cm)
            self.highlight.scale = _m(v + 2.0 for v in attended.size_cm)

    def _add_object(self, obj: SceneObject) -> Any:
        sc = self._server.scene
        name = f"/objects/{_safe(obj.name)}"
        colour, opacity = _rgb(obj.rgba), _opacity(obj.rgba)
        sx, sy, sz = _m(obj.size_cm)
        if obj.shape == "sphere":
            return sc.add_icosphere(name, radius=max(sx, sy, sz) / 2, color=colour, opacity=opacity)
        if obj.shape == "cylinder":
            return sc.add_cylinder(name, radius=max(sx, sy) / 2, height=sz, color=colour, opacity=opacity)
        return sc.add_box(name, color=colour, dimensions=(sx, sy, sz), opacity=opacity)

    def _update_gaze(self, snap: SceneSnapshot) -> None:
        gaze = snap.gaze
        shown = gaze is not None and all(math.isfinite(v) for v in gaze.xyz_cm)
        for h in (self.cursor, self.cursor_centre, self.cursor_label, self.drop_line, self.drop_shadow):
            h.visible = shown
        eyes = snap.eyes_cm
        for h in self.eyes:
            h.visible = eyes is not None
        self.head.visible = eyes is not None
        if eyes is not None:
            for h, eye in zip(self.eyes, eyes, strict=True):
                h.position = _m(eye)
            mid = Vec3(*((a + b) / 2 for a, b in zip(eyes[0], eyes[1], strict=True)))
            # The head's centre sits behind the eyes, on the participant's side (+y).
            self.head.position = _m((mid.x, mid.y + 8.0, mid.z + 1.0))
        self.eye_lines.visible = shown and eyes is not None
        self.command_target.visible = snap.command_target_cm is not None
        if snap.command_target_cm is not None:
            self.command_target.position = _m(snap.command_target_cm)
        if not shown or gaze is None:
            return
        p = _m(gaze.xyz_cm)
        radii = cursor_radii_cm(gaze)
        self.cursor.position = p
        self.cursor.scale = radii
        self.cursor_centre.position = p
        sd_norm = Vec3(*gaze.sd_cm).norm()
        if snap.refusal_reason is not None:
            colour, text = COLOUR_CURSOR_REFUSED, f"refused: {_short(snap.refusal_reason)}"
        elif sd_norm <= snap.max_gaze_sd_cm:
            colour, text = COLOUR_CURSOR_OK, f"gaze ± {sd_norm:.1f} cm"
        else:
            colour, text = COLOUR_CURSOR_UNCERTAIN, f"gaze ± {sd_norm:.1f} cm (too uncertain)"
        self.cursor.color = colour
        self.cursor_centre.color = colour
        self.cursor_label.text = text
        self.cursor_label.position = (p[0] + radii[0] * CM, p[1], p[2] + radii[2] * CM)
        floor = (p[0], p[1], 0.0)
        self.drop_line.points = np.array([[p, floor]], dtype=np.float32)
        self.drop_shadow.position = (p[0], p[1], 0.0006)
        self.drop_shadow.scale = (radii[0], radii[1], 1.0)
        if eyes is not None:
            self.eye_lines.points = np.array([[_m(eyes[0]), p], [_m(eyes[1]), p]], dtype=np.float32)

    def _update_head_pose(self, snap: SceneSnapshot) -> None:
        head = snap.head
        for h in (self.pose_head, *self.pose_eyes):
            h.visible = head is not None
        gaze = snap.gaze
        rays = head is not None and gaze is not None and all(math.isfinite(v) for v in gaze.xyz_cm)
        self.pose_rays.visible = rays
        if head is None:
            return
        # The head's centre about 8 cm behind the eyes (the head frame's -y faces forward, as the
        # participant faces -y), a little flattened sideways.
        self.pose_head.position = _m(head_centre_cm(head))
        self.pose_head.wxyz = head.orientation_wxyz
        self.pose_head.scale = (0.85, 1.0, 1.05)
        self.pose_eyes[0].position = _m(head.left_eye_cm)
        self.pose_eyes[1].position = _m(head.right_eye_cm)
        if rays and gaze is not None:
            self.pose_rays.points = np.array(gaze_rays_m(head, gaze.xyz_cm), dtype=np.float32)

    def _update_calibration(self, snap: SceneSnapshot) -> None:
        path = snap.calibration_path_cm
        if path is None or len(path) < 2:
            self.path.visible = False
            self._path_source = None
        else:
            if path is not self._path_source:
                pts = np.asarray(path, dtype=np.float64)[:, :3] * CM
                self.path.points = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
                self._path_source = path
            self.path.visible = True
        self._update_validation(snap)
        marker = snap.marker_target_cm
        self.marker.visible = marker is not None
        if marker is not None:
            self.marker.position = _m(marker)

    def _update_validation(self, snap: SceneSnapshot) -> None:
        points = snap.validation_points_cm
        if points != self._validation_key:
            for h in self._validation:
                h.remove()
            self._validation = [
                self._server.scene.add_icosphere(
                    f"/calibration/validation/{i}",
                    radius=0.8 * CM,
                    color=COLOUR_VALIDATION,
                    opacity=0.7,
                    subdivisions=2,
                    position=_m(p),
                    cast_shadow=False,
                )
                for i, p in enumerate(points)
            ]
            self._validation_key = points
        k = snap.validation_index
        for i, h in enumerate(self._validation):
            if k is not None and i == k:
                h.color, h.scale = COLOUR_VALIDATION_NOW, 1.6
            elif k is not None and i < k:
                h.color, h.scale = COLOUR_VALIDATION_DONE, 1.0
            else:
                h.color, h.scale = COLOUR_VALIDATION, 1.0

    def _update_workspace(self, ws: WorkspaceView | None) -> None:
        sc = self._server.scene
        key = None if ws is None else (ws.corners_cm, tuple((i.name, i.kind, i.corners_cm) for i in ws.items))
        if key != self._ws_key:
            # Plane or layout changed (rare: the clinician edited the layout): rebuild.
            for h, label in self._ws_items.values():
                h.remove()
                label.remove()
            self._ws_items = {}
            for h in self._ws_static:
                h.remove()
            self._ws_static = []
            if ws is not None:
                plane = sc.add_mesh_simple(
                    "/workspace/plane",
                    vertices=np.array([_m(c) for c in ws.corners_cm], dtype=np.float32),
                    faces=np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]], dtype=np.uint32),
                    color=COLOUR_PLANE,
                    opacity=0.6,
                    cast_shadow=False,
                )
                corners = [_m(c) for c in ws.corners_cm]
                edge = sc.add_line_segments(
                    "/workspace/edge",
                    points=np.array([[corners[i], corners[(i + 1) % 4]] for i in range(4)], dtype=np.float32),
                    colors=COLOUR_PLANE_EDGE,
                    thickness=2.0,
                    thickness_units="screen",
                )
                self._ws_static = [plane, edge]
                for item in ws.items:
                    self._ws_items[item.name] = self._add_plane_item(item)
            self._ws_key = key
        visible = ws is not None
        self.learned.visible = visible and ws is not None and len(ws.learned_path_cm) >= 2
        self.gaze_2d.visible = visible and ws is not None and ws.gaze_cm is not None
        if ws is None:
            for h in self._ws_groups:
                h.visible = False
            return
        for item in ws.items:
            handle, _ = self._ws_items[item.name]
            handle.color = COLOUR_ITEM_LIT if item.lit else COLOUR_ITEM[item.kind]
        if ws.gaze_cm is not None:
            self.gaze_2d.position = _m(ws.gaze_cm)
        if len(ws.learned_path_cm) >= 2:
            pts = np.array([_m(p) for p in ws.learned_path_cm], dtype=np.float32)
            self.learned.points = np.stack([pts[:-1], pts[1:]], axis=1)
        while len(self._ws_groups) < len(ws.fixation_groups_cm):
            self._ws_groups.append(
                sc.add_icosphere(
                    f"/workspace/fixation_groups/{len(self._ws_groups)}",
                    radius=1.0 * CM,
                    color=COLOUR_FIXATION_GROUP,
                    opacity=0.6,
                    cast_shadow=False,
                )
            )
        for i, h in enumerate(self._ws_groups):
            h.visible = i < len(ws.fixation_groups_cm)
            if h.visible:
                h.position = _m(ws.fixation_groups_cm[i])

    def _add_plane_item(self, item: PlaneItem) -> tuple[Any, Any]:
        """A flat quad a few mm above the plane, and its name."""
        sc = self._server.scene
        corners = np.array([_m(c) for c in item.corners_cm], dtype=np.float64)
        normal = np.cross(corners[1] - corners[0], corners[3] - corners[0])
        n = np.linalg.norm(normal)
        lift = (normal / n * 0.003) if n > 0 else np.zeros(3)
        verts = (corners + lift).astype(np.float32)
        handle = sc.add_mesh_simple(
            f"/workspace/items/{_safe(item.name)}",
            vertices=verts,
            faces=np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]], dtype=np.uint32),
            color=COLOUR_ITEM[item.kind],
            cast_shadow=False,
        )
        centre = verts.mean(axis=0)
        label = sc.add_label(
            f"/workspace/items/{_safe(item.name)}_label",
            item.name,
            font_screen_scale=0.8,
            anchor="center-center",
            position=(float(centre[0]), float(centre[1]), float(centre[2]) + 0.005),
        )
        return handle, label

    @property
    def workspace_item_handles(self) -> dict[str, Any]:
        return {k: v[0] for k, v in self._ws_items.items()}

    # ------------------------------------------------------------------ introspection

    @property
    def arm_handles(self) -> dict[str, Any]:
        """The arm geom handles by geom name (for tests and tools)."""
        return {k: v.handle for k, v in self._arm.items()}

    @property
    def object_handles(self) -> dict[str, Any]:
        return {k: v.handle for k, v in self._objects.items()}

    @property
    def validation_handles(self) -> list[Any]:
        return list(self._validation)


def head_centre_cm(head: BelievedHead, behind_cm: float = 8.0) -> Vec3:
    """Where the drawn head's centre is: ``behind_cm`` behind the eyes along the head frame's +y
    (the participant faces the head frame's -y)."""
    d = rotate(head.orientation_wxyz, (0.0, behind_cm, 0.0))
    p = head.position_cm
    return Vec3(p.x + d.x, p.y + d.y, p.z + d.z)


def gaze_rays_m(head: BelievedHead, gaze_cm: Iterable[float]) -> list[list[tuple[float, float, float]]]:
    """Each believed eye's ray to the gaze cursor, as line segments in metres."""
    g = _m(gaze_cm)
    return [[_m(head.left_eye_cm), g], [_m(head.right_eye_cm), g]]


def _short(reason: str, limit: int = 48) -> str:
    """The first clause of a refusal reason, cut to ``limit`` characters for a 3-D label."""
    first = reason.split(";")[0].split(":")[0].strip()
    return first if len(first) <= limit else first[: limit - 1].rstrip() + "…"


def _safe(name: str) -> str:
    """A scene-tree-safe node name (no slashes or spaces)."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "unnamed"
