"""The bionic eye live in the console: the simulated eye rig (sim.eye) and its closed loop
(backend.runtime.eye_loop) in a worker thread paced to the wall clock, with snapshots for the
API, the camera view and the 3-D view.

The worker ticks the loop at the IMU's rate in simulated time, as ``vergence sim eye`` does,
sleeping so that simulated time keeps pace with the wall (times ``time_scale``); when the
machine cannot keep up it runs as fast as it can and the snapshot says how fast (the
real-time factor). The emergency stop holds the eye where it is (``EyeDevice.stop``) and
latches until reset; stopping the run closes the rig.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from backend.errors import ConflictError, InputDataError
from backend.types import EyeAngles, Frame

log = logging.getLogger(__name__)

THRESHOLD_PX = 30.0  # paper 002 Figs. 7-8: the share of frames with |x| and |y| error under 30 px
HISTORY_S = 20.0
JPEG_QUALITY = 80


@dataclass(frozen=True)
class EyeSnapshot:
    running: bool
    vor: bool
    tracker: str
    estopped: bool
    t_s: float = 0.0
    frames: int = 0
    # Frames after the first second (the paper's measure starts with the target acquired).
    share_within_px: float | None = None
    rms_px: float | None = None
    error_px: tuple[float, float] | None = None
    box_px: tuple[float, float, float, float] | None = None
    particles_px: tuple[tuple[float, float], ...] = ()
    target_px: tuple[float, float] | None = None
    lost_frames: int = 0
    eye: EyeAngles = EyeAngles(0.0, 0.0, 0.0)
    motor_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    eye_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    eye_rot: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    image_size_px: tuple[int, int] = (320, 240)
    fovy_deg: float = 60.0
    realtime_factor: float | None = None
    # (t_s, ex_px, ey_px) of the last HISTORY_S seconds, oldest first.
    history: tuple[tuple[float, float, float], ...] = field(default=())
    failure: str | None = None


class _TeeCamera:
    """Passes the eye camera's frames to the loop and keeps the newest for the console."""

    def __init__(self, camera: Any) -> None:
        self._camera = camera
        self.last: Frame | None = None
        self.width_px, self.height_px = camera.width_px, camera.height_px
        self.latency_s = getattr(camera, "latency_s", 0.0)

    def poll(self) -> list[Frame]:
        frames = list(self._camera.poll())
        if frames:
            self.last = frames[-1]
        return frames

    def __getattr__(self, name: str) -> Any:
        return getattr(self._camera, name)


class EyeService:
    def __init__(self, *, time_scale: float = 1.0, seed: int = 0) -> None:
        self.time_scale = time_scale
        self.seed = seed
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._rig: Any = None
        self._loop: Any = None
        self._tee: _TeeCamera | None = None
        self._snap = EyeSnapshot(running=False, vor=True, tracker="pf", estopped=False)
        self._jpeg: bytes | None = None
        self._jpeg_index = -1
        self._estopped = False

    # -- control --------------------------------------------------------------------------
    def start(self, *, vor: bool = True, tracker: str = "pf") -> EyeSnapshot:
        if tracker not in ("pf", "truth"):
            raise InputDataError(
                f"the tracker is 'pf' (the particle filter) or 'truth' (the simulator's), not {tracker!r}"
            )
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                raise ConflictError("the eye is already running: stop it first")
            if self._estopped:
                raise ConflictError("the eye's emergency stop is engaged: reset it first")
            self._build(vor, tracker)
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="bionic-eye", daemon=True)
            self._thread.start()
        return self.snapshot()

    def stop(self) -> EyeSnapshot:
        thread = self._thread
        self._stop.set()
        if thread is not None:
            thread.join(timeout=10.0)
        return self.snapshot()

    def emergency_stop(self) -> EyeSnapshot:
        """Hold the eye where it is, now, from any thread; latched until ``reset_emergency_stop``."""
        self._estopped = True
        rig = self._rig
        if rig is not None:
            try:
                rig.eye.stop()
            except Exception:  # the stop must not fail because the rig is closing
                log.exception("eye stop")
        self._stop.set()
        return self.snapshot()

    def reset_emergency_stop(self) -> EyeSnapshot:
        if self._thread is not None and self._thread.is_alive():
            raise ConflictError("wait until the eye has come to rest")
        self._estopped = False
        return self.snapshot()

    def close(self) -> None:
        self.stop()

    # -- what the console reads ---------------------------------------------------------------
    def snapshot(self) -> EyeSnapshot:
        snap = self._snap
        running = self._thread is not None and self._thread.is_alive()
        if snap.running != running or snap.estopped != self._estopped:
            return _replace(snap, running=running, estopped=self._estopped)
        return snap

    def frame_jpeg(self) -> bytes | None:
        """The newest camera frame as JPEG (encoded at most once per frame)."""
        tee = self._tee
        frame = tee.last if tee is not None else None
        if frame is None:
            return self._jpeg
        if frame.frame_index != self._jpeg_index:
            ok, buf = cv2.imencode(".jpg", np.asarray(frame.image), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if ok:
                self._jpeg, self._jpeg_index = buf.tobytes(), frame.frame_index
        return self._jpeg

    # -- the worker ---------------------------------------------------------------------------------
    def _build(self, vor: bool, tracker: str) -> None:
        from backend.runtime.eye_cli import sim_camera_model, sim_locator
        from backend.runtime.eye_loop import EyeLoop, ServoVorController
        from sim.eye.devices import build_sim_eye
        from sim.eye.model import EyeSceneParams
        from sim.eye.world import EyeWorldConfig

        rig = build_sim_eye(EyeWorldConfig(scene=EyeSceneParams(seed=self.seed), render=True))
        world = rig.world
        model = sim_camera_model(world)
        tee = _TeeCamera(rig.camera)
        locator = sim_locator(world, tracker, seed=self.seed)
        self._loop = EyeLoop(
            rig.eye,
            tee,
            rig.imu,
            model,
            locator,
            ServoVorController(model, vor=vor),
            frame_latency_s=rig.camera.latency_s,
            keep_records=int(HISTORY_S * 60),
        )
        self._rig, self._tee = rig, tee
        self._snap = EyeSnapshot(
            running=True,
            vor=vor,
            tracker=tracker,
            estopped=False,
            image_size_px=(model.width_px, model.height_px),
            fovy_deg=math.degrees(2 * math.atan(model.height_px / (2 * model.fy_px))),
        )

    def _run(self) -> None:
        rig, loop = self._rig, self._loop
        world = rig.world
        tick_s = 1.0 / rig.imu.nominal_rate_hz
        errors: deque[tuple[float, float, float]] = deque()
        counted = within = 0
        sq = 0.0
        last_index = -1
        wall0, k = time.monotonic(), 0
        failure = None
        try:
            while not self._stop.is_set():
                k += 1
                sim_t = k * tick_s
                world.advance_to(sim_t)
                loop.tick()
                fresh = [r for r in loop.records if r.frame_index > last_index] if loop.records else []
                for rec in fresh:
                    ex, ey = rec.error_px
                    errors.append((rec.arrival_t_s, ex, ey))
                    if rec.arrival_t_s >= 1.0 and math.isfinite(ex):
                        counted += 1
                        within += abs(ex) < THRESHOLD_PX and abs(ey) < THRESHOLD_PX
                        sq += ex * ex + ey * ey
                    last_index = rec.frame_index
                while errors and errors[0][0] < sim_t - HISTORY_S:
                    errors.popleft()
                if k % 8 == 0 or fresh:
                    self._publish(world, loop, errors, counted, within, sq, sim_t, time.monotonic() - wall0)
                # Pace simulated time to the wall clock (times time_scale); never sleep when behind.
                ahead = sim_t / self.time_scale - (time.monotonic() - wall0)
                if ahead > 0:
                    self._stop.wait(ahead)
        except Exception as exc:
            log.exception("the bionic eye's loop failed")
            failure = f"the eye's loop failed: {exc}"
            try:
                rig.eye.stop()
            except Exception:
                log.exception("eye stop after a failure")
        finally:
            warnings = world.warning_counts()
            rig.close()
            self._snap = _replace(
                self._snap,
                running=False,
                failure=failure or (f"MuJoCo warnings: {warnings}" if warnings else None),
            )

    def _publish(
        self,
        world: Any,
        loop: Any,
        errors: deque[tuple[float, float, float]],
        counted: int,
        within: int,
        sq: float,
        sim_t: float,
        wall_s: float,
    ) -> None:
        state = loop.eye.state()
        last = loop.records[-1] if loop.records else None
        est = getattr(loop.locator, "last_box", None)  # the particle filter's; the truth has none
        box = None if est is None else tuple(float(b) for b in est)
        truth = world.truth(last.frame_index) if last is not None else None
        with world.lock:  # the eye camera's pose in the world (MuJoCo: looking along its -z, y up)
            cam = world.scene.camera
            eye_pos = tuple(float(c) for c in world.data.cam_xpos[cam])
            eye_rot = world.data.cam_xmat[cam].reshape(3, 3).tolist()
        self._snap = _replace(
            self._snap,
            running=True,
            t_s=sim_t,
            frames=len(errors),
            share_within_px=(within / counted) if counted else None,
            rms_px=math.sqrt(sq / counted) if counted else None,
            error_px=None if last is None or not math.isfinite(last.error_px[0]) else last.error_px,
            box_px=box,
            particles_px=tuple(loop.locator.particles_px()) if hasattr(loop.locator, "particles_px") else (),
            target_px=None if truth is None or not truth.in_image else truth.target_px,
            lost_frames=getattr(loop.locator, "lost_frames", 0),
            eye=state.angles,
            motor_rad=state.motor_rad,
            base_rpy_rad=world.base_rpy_rad(),
            base_xyz_m=world.base_xyz_m(),
            target_xyz_m=world.target_xyz_m(sim_t),
            eye_xyz_m=tuple(eye_pos),
            eye_rot=tuple(tuple(r) for r in eye_rot),
            realtime_factor=sim_t / wall_s if wall_s > 0 else None,
            history=tuple(errors)[-600:],
        )


def _replace(snap: EyeSnapshot, **changes: Any) -> EyeSnapshot:
    from dataclasses import replace

    return replace(snap, **changes)
