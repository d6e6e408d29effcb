"""Feeds the running system's state to the Viser scene, 20 times a second.

Reads only snapshots (device state, cursor snapshot, calibration progress); never
commands anything. The calibration path array is built once per run and passed
unchanged so the scene does not resend it.
"""

from __future__ import annotations

import logging

import numpy as np
import numpy.typing as npt
import viser

from backend.runtime.system import VergenceSystem
from backend.types import Vec3
from backend.view3d.scene import Scene3D, start_viser
from backend.view3d.snapshot import ArmGeom, GazeCursor, SceneObject, SceneSnapshot

log = logging.getLogger(__name__)

VIEW_HZ = 20.0


class LiveView:
    def __init__(self, system: VergenceSystem, scene: Scene3D) -> None:
        self.system = system
        self.scene = scene
        self._path_for: object | None = None
        self._path_cm: npt.NDArray[np.float64] | None = None

    def snapshot(self) -> SceneSnapshot:
        system = self.system
        arm_state = system.arm.state()
        control = system.control_state()
        cursor = control.cursor
        run = system.calibration_run
        progress = system.calibration_progress()
        geoms: tuple[ArmGeom, ...] = ()
        objects: tuple[SceneObject, ...] = ()
        eyes: tuple[Vec3, Vec3] | None = None
        attending = None
        world = system.sim
        if world is not None:
            with world.lock:
                geoms = tuple(
                    ArmGeom(
                        g.name,
                        g.type,  # type: ignore[arg-type]
                        g.size_cm,
                        g.rgba,
                        g.pos_cm,
                        g.quat_wxyz,
                        g.mesh_vertices_cm,
                        g.mesh_faces,
                    )
                    for g in world.arm.geoms_for_view()
                )
                positions = world.arm.object_positions_cm()
                objects = tuple(
                    SceneObject(o.name, positions[o.name], o.size_cm, o.rgba, o.shape)
                    for o in world.arm.arm.objects
                )
                eyes = world.participant.eye_centres_world_cm
                attending = world.attending
        calibrating = (
            run is not None and run.active and progress.state in ("preparing", "trajectory", "validation")
        )
        if run is not None and run is not self._path_for:
            self._path_for = run
            self._path_cm = run.trajectory.sample(0.1).xyz_cm
        validation_points: tuple[Vec3, ...] = ()
        if calibrating and run is not None and run.validation is not None:
            validation_points = tuple(w.target_xyz_cm for w in run.validation.windows)
        gaze = cursor.gaze if cursor is not None else None
        last = cursor.last_command if cursor is not None else None
        refusal = cursor.last_refusal if cursor is not None else None
        return SceneSnapshot(
            t_s=arm_state.t_s,
            work_volume=system.volume,
            arm_geoms=geoms,
            ee_xyz_cm=arm_state.ee_xyz_cm,
            gripper=arm_state.gripper,
            arm_moving=arm_state.moving,
            objects=objects,
            attended_object=attending if attending != "marker" else None,
            gaze=GazeCursor(gaze.xyz_cm, gaze.sd_cm) if gaze is not None else None,
            max_gaze_sd_cm=system.settings.control.max_gaze_sd_cm,
            eyes_cm=eyes,
            command_target_cm=last.xyz_cm if last is not None and last.kind == "move" else None,
            refusal_reason=refusal.detail
            if refusal is not None and (last is None or refusal.t_s > last.t_s)
            else None,
            calibration_path_cm=self._path_cm if calibrating else None,
            validation_points_cm=validation_points,
            validation_index=progress.validation_index - 1 if progress.state == "validation" else None,
            marker_target_cm=Vec3(*progress.target_xyz_cm)
            if calibrating and progress.target_xyz_cm
            else None,
        )

    def tick(self) -> None:
        self.scene.update(self.snapshot())


def start_live_view(system: VergenceSystem, host: str, port: int) -> viser.ViserServer:
    server = start_viser(host, port)
    view = LiveView(system, Scene3D(server))
    system.add_view_loop(view.tick, VIEW_HZ)
    log.info("3-D view on http://%s:%d/", host, server.get_port())
    return server
