"""The simulated world: the MuJoCo arm and the simulated participant on one simulated clock.

``advance_to(t)`` steps the physics at the model's timestep, the participant's eye
cameras at their frame rate (120 Hz) and the marker stream at its rate, and buffers
the samples each device will hand out on its next ``poll``. The participant looks at
what ``attend`` says: the calibration marker (the arm's end point), one of the objects
on the table, or nothing in particular (a point beyond the table).

Samples are stamped on arrival: the marker stream can be given a transport latency
(motion capture over a network) so calibration has a real lag to find.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from typing import Literal

import mujoco

from backend.clock import SimClock
from backend.errors import ConflictError, NotFoundError
from backend.types import BinocularSample, HeadPoseSample, MarkerSample, Vec3
from sim.arm_sim import ArmSim
from sim.participant import SimParticipant

# Where the participant rests their eyes when told to look at nothing [cm, world]:
# straight ahead across the table, beyond the work volume.
REST_GAZE_CM = Vec3(0.0, 0.0, 20.0)


class SimWorld:
    def __init__(
        self,
        arm: ArmSim,
        participant: SimParticipant,
        *,
        marker_rate_hz: float = 120.0,
        marker_latency_s: float = 0.0,
        clock: SimClock | None = None,
    ) -> None:
        self.arm = arm
        self.participant = participant
        self.clock = clock or SimClock()
        self.lock = threading.RLock()
        self.marker_rate_hz = marker_rate_hz
        self.marker_latency_s = marker_latency_s
        self._camera_period_s = 1.0 / participant.camera_rate_hz
        self._marker_period_s = 1.0 / marker_rate_hz
        # Simulated time is counted in whole physics steps from here, never summed: a float sum
        # drifts off the step grid and ``advance_to`` then stalls a step short of its target.
        self._t0_s = self.clock.now()
        self._steps = 0
        self._next_frame_s = self.clock.now()
        self._next_marker_s = self.clock.now()
        self._gaze_out: deque[BinocularSample] = deque(maxlen=100_000)
        # Marker samples wait here until their arrival time (measurement + latency).
        self._marker_in_flight: deque[MarkerSample] = deque()
        self._marker_out: deque[MarkerSample] = deque(maxlen=100_000)
        # The head pose as motion capture on the head would report it, with each camera frame.
        self._head_out: deque[HeadPoseSample] = deque(maxlen=100_000)
        self._attending: str | None = None
        self._point: Vec3 | None = None
        self._table_set = True

    # -- what the participant looks at ----------------------------------------------------
    @property
    def attending(self) -> str | None:
        return self._attending

    def attend(self, target: str | Vec3 | None) -> None:
        """``"marker"``, an object's name, a fixed point [cm], or None (look at nothing in particular)."""
        with self.lock:
            if isinstance(target, Vec3):
                self._attending = None
                self._point = target
                return
            self._point = None
            if target is not None and target != "marker" and target not in self.arm.object_positions_cm():
                names = ", ".join(sorted(self.arm.object_positions_cm()))
                raise NotFoundError(f"no object called {target!r} in the simulated scene; choose one of: {names}")
            self._attending = target

    def attend_marker(self) -> None:
        self.attend("marker")

    def wink(self, eye: Literal["left", "right"], duration_s: float = 0.4) -> None:
        with self.lock:
            self.participant.schedule_wink(eye, self.clock.now() + 0.05, duration_s)

    def object_positions_cm(self) -> dict[str, Vec3]:
        with self.lock:
            return self.arm.object_positions_cm()

    # -- the table --------------------------------------------------------------------------
    def clear_table(self) -> None:
        """Take the objects off the work volume (calibration sweeps all of it, as in a clinic
        where the objects are put on the table only after calibration)."""
        with self.lock:
            for i, obj in enumerate(self.arm.arm.objects):
                self._place(obj.name, Vec3(-30.0 + 12.0 * i, -25.0, obj.size_cm.z / 2.0))
            self._table_set = False

    def set_table(self) -> None:
        """Put every object back where the scene places it, upright and at rest."""
        with self.lock:
            for obj in self.arm.arm.objects:
                self._place(obj.name, obj.xyz_cm)
            self._table_set = True

    def reset_scene(self) -> None:
        """``set_table`` for the console's *Reset scene*, refused (``ConflictError``, nothing moved)
        where the arm is in the way: an object put back into the gripper or under it would start
        inside the arm, and the physics would throw it."""
        with self.lock:
            model, data = self.arm.model, self.arm.data
            qpos, qvel = data.qpos.copy(), data.qvel.copy()
            self.set_table()
            blocked = self._objects_touching_the_arm()
            if blocked:
                data.qpos[:], data.qvel[:] = qpos, qvel
                mujoco.mj_forward(model, data)
                names = ", ".join(n.replace("_", " ") for n in blocked)
                raise ConflictError(
                    f"the arm is where the {names} goes: open the gripper or move the arm away "
                    "(live control), stop live control, then reset the scene"
                )

    def _objects_touching_the_arm(self) -> list[str]:
        """Objects whose geoms penetrate an arm geom (a body that is neither an object nor the world)."""
        model, data = self.arm.model, self.arm.data
        by_body = {b: n for n, b in self.arm.arm.object_body_ids.items()}
        out: set[str] = set()
        for c in data.contact[: data.ncon]:
            b1, b2 = int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])
            for obj, other in ((b1, b2), (b2, b1)):
                if obj in by_body and other != 0 and other not in by_body and c.dist < -1e-4:
                    out.add(by_body[obj])
        return sorted(out)

    @property
    def table_set(self) -> bool:
        return self._table_set

    def _place(self, name: str, xyz_cm: Vec3) -> None:
        model, data = self.arm.model, self.arm.data
        body = self.arm.arm.object_body_ids[name]
        joint = int(model.body_jntadr[body])
        qadr, dadr = int(model.jnt_qposadr[joint]), int(model.jnt_dofadr[joint])
        data.qpos[qadr : qadr + 7] = (xyz_cm.x / 100.0, xyz_cm.y / 100.0, xyz_cm.z / 100.0, 1.0, 0.0, 0.0, 0.0)
        data.qvel[dadr : dadr + 6] = 0.0
        mujoco.mj_forward(model, data)

    def _gaze_target_cm(self) -> Vec3:
        if self._point is not None:
            return self._point
        if self._attending is None:
            return REST_GAZE_CM
        if self._attending == "marker":
            return self.arm.marker_xyz_cm()
        return self.arm.object_positions_cm()[self._attending]

    # -- time -----------------------------------------------------------------------------
    def advance_to(self, t_s: float) -> None:
        with self.lock:
            dt = self.arm.timestep_s
            # The steps that end at or before t_s (a millionth of a step of slack for rounding).
            target_steps = math.floor((t_s - self._t0_s) / dt + 1e-6)
            while self._steps < target_steps:
                self._steps += 1
                now = self._t0_s + self._steps * dt
                self.arm.advance(dt)
                self.clock.advance_to(now)
                while self._next_frame_s <= now + 1e-12:
                    self._gaze_out.append(self.participant.step(self._next_frame_s, self._gaze_target_cm()))
                    self._head_out.append(self.participant.measure_head_pose(self._next_frame_s))
                    self._next_frame_s += self._camera_period_s
                while self._next_marker_s <= now + 1e-12:
                    self._marker_in_flight.append(
                        MarkerSample(self._next_marker_s + self.marker_latency_s, self.arm.marker_xyz_cm())
                    )
                    self._next_marker_s += self._marker_period_s
                while self._marker_in_flight and self._marker_in_flight[0].t_s <= now + 1e-12:
                    self._marker_out.append(self._marker_in_flight.popleft())

    def drain_gaze(self) -> list[BinocularSample]:
        with self.lock:
            out = list(self._gaze_out)
            self._gaze_out.clear()
            return out

    def drain_head_poses(self) -> list[HeadPoseSample]:
        with self.lock:
            out = list(self._head_out)
            self._head_out.clear()
            return out

    def drain_markers(self) -> list[MarkerSample]:
        with self.lock:
            out = list(self._marker_out)
            self._marker_out.clear()
            return out
