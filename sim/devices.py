"""The simulated world's devices, behind the same Protocols as the real ones."""

from __future__ import annotations

import math
from typing import Generic, TypeVar

from backend.types import (
    ArmCommand,
    ArmState,
    BinocularSample,
    DeviceHealth,
    DeviceStatus,
    HeadPoseSample,
    MarkerSample,
    Vec3,
    WorkVolume,
)
from sim.world import SimWorld

W = TypeVar("W")


class SimDeviceBase(Generic[W]):
    """What every simulated device shares: its world, a name, open/close and a status."""

    kind = "sim"

    def __init__(self, world: W, name: str) -> None:
        self.world = world
        self.name = name
        self._open = False

    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        self._open = False

    def status(self) -> DeviceStatus:
        health = DeviceHealth.OK if self._open else DeviceHealth.DISCONNECTED
        return DeviceStatus(self.name, self.kind, health, self._rate_hz(), self._detail())

    def _rate_hz(self) -> float:
        return 0.0

    def _detail(self) -> str:
        return ""


_SimDevice = SimDeviceBase[SimWorld]


class SimGazeSource(_SimDevice):
    """The simulated participant's two 320 x 240 eye cameras with pupil detection."""

    kind = "gaze (simulated participant)"

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world, "sim-eyes")
        self.nominal_rate_hz = world.participant.camera_rate_hz

    def poll(self) -> list[BinocularSample]:
        samples = self.world.drain_gaze()
        return samples if self._open else []

    def _detail(self) -> str:
        target = self.world.attending or "nothing in particular"
        return f"{self.nominal_rate_hz:.0f} Hz binocular, looking at {target}"


class SimMarkerSource(_SimDevice):
    """The calibration marker at the arm's end point, as motion capture would report it."""

    kind = "marker (simulated motion capture)"

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world, "sim-marker")
        self.nominal_rate_hz = world.marker_rate_hz

    def poll(self) -> list[MarkerSample]:
        samples = self.world.drain_markers()
        return samples if self._open else []

    def _detail(self) -> str:
        return f"{self.nominal_rate_hz:.0f} Hz, latency {self.world.marker_latency_s * 1000:.0f} ms"


class SimHeadPoseSource(_SimDevice):
    """The simulated participant's head pose, as a motion-capture rigid body on the head reports
    it (the cyclopean point and the head frame, ~0.1 mm and 0.05 deg of noise)."""

    kind = "head pose (simulated motion capture)"

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world, "sim-head")
        self.nominal_rate_hz = world.participant.camera_rate_hz

    def poll(self) -> list[HeadPoseSample]:
        samples = self.world.drain_head_poses()
        return samples if self._open else []

    def _detail(self) -> str:
        support = self.world.participant.params.head_support.replace("_", " ")
        return f"{self.nominal_rate_hz:.0f} Hz, participant {support}"


class SimArm(_SimDevice):
    """The MuJoCo WidowX-class arm; the end point moves in straight lines at a capped speed."""

    kind = "arm (MuJoCo)"

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world, f"sim-arm ({world.arm.arm.source} model)")
        self.reach_volume: WorkVolume = world.arm.reach_volume
        self.max_speed_cm_s = world.arm.max_speed_cm_s
        self.has_gripper = True
        self._stopped = False

    def send(self, cmd: ArmCommand) -> ArmCommand:
        xyz = self.reach_volume.clamp(cmd.xyz_cm)
        if not all(math.isfinite(v) for v in xyz):
            raise ValueError("arm set-point is not finite")
        speed = min(max(cmd.max_speed_cm_s, 0.0), self.max_speed_cm_s)
        sent = ArmCommand(cmd.t_s, Vec3(*xyz), cmd.gripper_closed, speed)
        with self.world.lock:
            if self._stopped:
                return ArmCommand(cmd.t_s, self.world.arm.marker_xyz_cm(), None, 0.0)
            self.world.arm.set_goal(sent.xyz_cm, sent.gripper_closed, sent.max_speed_cm_s)
        return sent

    def stop(self) -> None:
        with self.world.lock:
            self._stopped = True
            self.world.arm.stop()

    def resume(self) -> None:
        with self.world.lock:
            self._stopped = False

    def state(self) -> ArmState:
        with self.world.lock:
            s = self.world.arm.state()
            # Stamped on the world's clock; stopped is this device's latch (stop until resume).
            return ArmState(
                self.world.clock.now(), s.joint_pos_rad, s.ee_xyz_cm, s.gripper, s.moving, self._stopped
            )

    def home_xyz_cm(self) -> Vec3:
        return self.world.arm.home_xyz_cm()

    def _detail(self) -> str:
        return "stopped" if self._stopped else ""
