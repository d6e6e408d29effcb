"""The bionic eye in 3-D (paper 002): its tracked base, the eye with its camera frustum, the
line of sight and the person it follows, drawn from ``EyeService`` snapshots in a Viser
server of its own (the eye's course is metres wide; the arm's scene is a table top).

Everything is drawn in the base's heading frame (origin under the base, x along its heading), so
the view travels and turns with the robot while its attitude (the bumps' roll and pitch) and the
eye's motion stay visible.
"""

from __future__ import annotations

import logging
import threading

import numpy as np
import viser
import viser.transforms as vtf

from backend.runtime.eye_service import EyeService, EyeSnapshot
from backend.view3d.scene import start_viser

log = logging.getLogger(__name__)

VIEW_HZ = 15.0
# MuJoCo's camera looks along its -z with y up; Viser's frustum along +z with y down (OpenCV).
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])
BASE_SIZE_M = (0.6, 0.45, 0.22)


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


class EyeScene3D:
    def __init__(self, server: viser.ViserServer) -> None:
        self._server = server
        self._lock = threading.Lock()
        self._frustum_key = (60.0, 4 / 3)
        self.updates = 0
        sc = server.scene
        # Behind and above the robot, looking ahead past the eye towards the person.
        server.initial_camera.position = (-2.4, -1.6, 1.7)
        server.initial_camera.look_at = (1.5, 0.0, 0.5)
        with server.atomic():
            sc.add_grid(
                "/ground", width=12.0, height=12.0, cell_size=0.5, section_size=2.0, position=(2.0, 0.0, 0.0)
            )
            self.base = sc.add_box("/base", dimensions=BASE_SIZE_M, color=(70, 80, 92))
            self.eye_ball = sc.add_icosphere("/eye/ball", radius=0.045, color=(236, 236, 236))
            self.frustum = sc.add_camera_frustum(
                "/eye/frustum", fov=np.radians(60.0), aspect=4 / 3, scale=0.35, color=(44, 110, 170)
            )
            self.sight = sc.add_line_segments(
                "/eye/sight", points=np.zeros((1, 2, 3), np.float32), colors=(34, 160, 90), thickness=0.01
            )
            self.target = sc.add_box("/target", dimensions=(0.3, 0.2, 1.7), color=(214, 64, 52))
            self.label = sc.add_label("/eye/label", "bionic eye", position=(0.0, 0.0, 0.6))
        self._set_visible(False)

    def _set_visible(self, on: bool) -> None:
        for h in (self.base, self.eye_ball, self.frustum, self.sight, self.target, self.label):
            h.visible = on

    def update(self, snap: EyeSnapshot) -> None:
        with self._lock, self._server.atomic():
            seen = snap.running or snap.t_s > 0
            self._set_visible(seen)
            if not seen:
                return
            bx, by, _ = snap.base_xyz_m
            roll, pitch, yaw = snap.base_rpy_rad
            heading = _rpy_matrix(0.0, 0.0, yaw).T  # world -> the base's heading frame

            def here(p: tuple[float, float, float]) -> np.ndarray:
                return heading @ (np.asarray(p, dtype=np.float64) - np.array([bx, by, 0.0]))

            self.base.position = tuple(here(snap.base_xyz_m))
            self.base.wxyz = tuple(vtf.SO3.from_matrix(_rpy_matrix(roll, pitch, 0.0)).wxyz)
            w, h = snap.image_size_px
            key = (round(snap.fovy_deg, 2), round(w / h, 4))
            if key != self._frustum_key:  # the camera's field of view is fixed per run: redraw on change
                self._frustum_key = key
                self.frustum.remove()
                self.frustum = self._server.scene.add_camera_frustum(
                    "/eye/frustum", fov=np.radians(key[0]), aspect=key[1], scale=0.35, color=(44, 110, 170)
                )
            eye = here(snap.eye_xyz_m)
            cam = heading @ np.array(snap.eye_rot, dtype=np.float64) @ _MJ_TO_CV
            self.eye_ball.position = tuple(eye)
            self.frustum.position = tuple(eye)
            self.frustum.wxyz = tuple(vtf.SO3.from_matrix(cam).wxyz)
            target = here(snap.target_xyz_m)
            self.target.position = (float(target[0]), float(target[1]), 0.85)
            self.sight.points = np.array([[eye, target]], np.float32)
            self.label.position = tuple(eye + np.array([0.0, 0.0, 0.25]))
            self.updates += 1


class EyeLiveView:
    """A thread that draws the eye service's snapshots while the console runs."""

    def __init__(self, service: EyeService, scene: EyeScene3D) -> None:
        self.service, self.scene = service, scene
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="eye-view", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(1.0 / VIEW_HZ):
            try:
                self.scene.update(self.service.snapshot())
            except Exception:  # the view must never take the console down
                log.exception("eye view update")

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def start_eye_view(service: EyeService, host: str, port: int) -> tuple[viser.ViserServer, EyeLiveView]:
    server = start_viser(host, port)
    view = EyeLiveView(service, EyeScene3D(server))
    view.start()
    return server, view
