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

from backend.runtime.reaching import ReachingService, ReachingSession
from backend.runtime.system import VergenceSystem
from backend.types import GripperState, Vec3, WorkVolume
from backend.view3d.scene import Scene3D, start_viser
from backend.view3d.snapshot import (
    ArmGeom,
    GazeCursor,
    PlaneItem,
    SceneObject,
    SceneSnapshot,
    WorkspaceView,
    believed_head,
)

log = logging.getLogger(__name__)

VIEW_HZ = 20.0
# A head pose older than this is not drawn: the head may be elsewhere by now [s].
HEAD_MAX_AGE_S = 0.5


class LiveView:
    def __init__(
        self, system: VergenceSystem, scene: Scene3D, reaching: ReachingService | None = None
    ) -> None:
        self.system = system
        self.scene = scene
        self.reaching = reaching
        self._path_for: object | None = None
        self._path_cm: npt.NDArray[np.float64] | None = None

    def snapshot(self) -> SceneSnapshot:
        system = self.system
        control = system.control_state()
        cursor = control.cursor
        run = system.calibration_run
        reaching = self.reaching
        if reaching is not None and reaching.session is not None:
            # The reaching rig while it runs, and afterwards until the 3-D cursor's rig is in use.
            cursor_rig_busy = cursor is not None or (run is not None and run.active)
            if reaching.running or not cursor_rig_busy:
                return reaching_snapshot(reaching.session)
        arm_state = system.arm.state()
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
        head = None
        if system.head_pose is not None:
            pose = system.head_poses.latest_valid()
            # A pose older than the pairing allows is not where the head is now: hidden.
            if pose is not None and system.clock.now() - pose.t_s <= HEAD_MAX_AGE_S:
                head = believed_head(pose.position_cm, pose.orientation_wxyz)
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
            head=head,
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


def reaching_snapshot(session: ReachingSession) -> SceneSnapshot:
    """The gaze-assisted reaching rig (paper 001) in the world frame: the Panda with its
    cuff, the board with its gaze buttons and targets (the lit one highlighted), the gaze
    point, the reach targets chosen so far and the learned sequence."""
    world = session.world
    board = world.board
    st = session.state()
    w, h = board.size_px
    corners = (board.px_to_world(0, 0), board.px_to_world(w, 0), board.px_to_world(w, h), board.px_to_world(0, h))

    def rect(x0: float, y0: float, x1: float, y1: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
        return (
            board.px_to_world(x0, y0),
            board.px_to_world(x1, y0),
            board.px_to_world(x1, y1),
            board.px_to_world(x0, y1),
        )

    items = [
        PlaneItem(b.name, b.action.value, rect(b.x_px, b.y_px, b.x_px + b.width_px, b.y_px + b.height_px))
        for b in session.layout.buttons
    ]
    items += [
        PlaneItem(
            t.name,
            "target",
            rect(t.x_px - t.radius_px, t.y_px - t.radius_px, t.x_px + t.radius_px, t.y_px + t.radius_px),
            lit=st.lit == t.name,
        )
        for t in session.run.panel.targets
    ]
    mode = session.mode.snapshot()
    learned = mode.sequence or mode.recording
    arm = world.arm.state()
    v = world.arm.reach_volume
    volume = WorkVolume(world.base_to_world(v.min_cm), world.base_to_world(v.max_cm))
    geoms = tuple(
        ArmGeom(g.name, g.type, g.size_cm, g.rgba, g.pos_cm, g.quat_wxyz, g.mesh_vertices_cm, g.mesh_faces)  # type: ignore[arg-type]
        for g in world.view_geoms()
    )
    return SceneSnapshot(
        t_s=st.t_s,
        work_volume=volume,
        arm_geoms=geoms,
        ee_xyz_cm=world.base_to_world(arm.ee_xyz_cm),
        gripper=GripperState.ABSENT,
        arm_moving=arm.moving,
        eyes_cm=world.tracker.participant.eye_centres_world_cm,
        command_target_cm=world.base_to_world(mode.goal_cm) if mode.goal_cm is not None else None,
        workspace=WorkspaceView(
            corners,
            tuple(items),
            gaze_cm=board.px_to_world(*st.gaze_px) if st.gaze_px is not None else None,
            fixation_groups_cm=tuple(world.base_to_world(p) for p in mode.recording),
            learned_path_cm=tuple(world.base_to_world(p) for p in learned),
            state=st.mode,
        ),
        show_table=False,
    )


def start_live_view(
    system: VergenceSystem, host: str, port: int, reaching: ReachingService | None = None
) -> viser.ViserServer:
    server = start_viser(host, port)
    view = LiveView(system, Scene3D(server), reaching)
    system.add_view_loop(view.tick, VIEW_HZ)
    log.info("3-D view on http://%s:%d/", host, server.get_port())
    return server
