"""The eye world's devices behind ``backend.devices``: ``SimEyeDevice`` (the SPM), ``SimEyeCamera``
and ``SimImu``. All three are polled, stamped on the world's simulated clock, and share its lock.

Safety lives in ``SimEyeDevice.send``, as it would in a real driver: the orientation is clamped to
the SPM's workspace (``backend.tracking.spm.clamp_to_workspace``: the angle box, intersected with
a minimum conditioning away from singularities) and the speed to the device's limit, and the
command actually sent is returned. ``stop`` holds the eye where it is and ignores commands until
``resume``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from backend.errors import SafetyRefusal
from backend.tracking import spm
from backend.types import EyeAngles, EyeCommand, EyeState, Frame, ImuSample
from sim.devices import SimDeviceBase
from sim.eye.world import EYE_MOVING_RAD_S, EyeWorld, EyeWorldConfig

_SimEyePart = SimDeviceBase[EyeWorld]


class SimEyeDevice(_SimEyePart):
    """The SPM eye in MuJoCo (``sim.eye.world`` explains the kinematic equivalent)."""

    kind = "eye (MuJoCo SPM)"

    def __init__(self, world: EyeWorld) -> None:
        super().__init__(world, "sim-eye")
        self.params: spm.SpmParameters = world.config.spm
        self.max_speed_rad_s = world.config.eye_max_speed_rad_s
        self._stopped = False
        self._held = EyeAngles(0.0, 0.0, 0.0)

    def send(self, cmd: EyeCommand) -> EyeCommand:
        if not all(math.isfinite(a) for a in cmd.angles) or not math.isfinite(cmd.max_speed_rad_s):
            raise ValueError(f"eye command is not finite: {cmd.angles}, speed {cmd.max_speed_rad_s}")
        angles = spm.clamp_to_workspace(self.params, cmd.angles)
        speed = min(max(cmd.max_speed_rad_s, 0.0), self.max_speed_rad_s)
        with self.world.lock:
            if self._stopped:
                return EyeCommand(cmd.t_s, self._held, 0.0)
            self.world.set_eye_goal(angles, speed)
        return EyeCommand(cmd.t_s, angles, speed)

    def stop(self) -> None:
        with self.world.lock:
            self._stopped = True
            self._held = self.world.hold_eye()

    def resume(self) -> None:
        with self.world.lock:
            self._stopped = False

    def state(self) -> EyeState:
        with self.world.lock:
            angles = self.world.eye_angles()
            rates = self.world.eye_rates_rad_s()
            t = self.world.clock.now()
        moving = math.sqrt(sum(r * r for r in rates)) > EYE_MOVING_RAD_S
        return EyeState(t, angles, self.motor_angles_rad(angles), moving, self._stopped)

    def motor_angles_rad(self, angles: EyeAngles) -> tuple[float, float, float]:
        """The SPM's three motor angles for an orientation (NaN where the legs cannot close)."""
        try:
            return spm.inverse_kinematics(self.params, spm.rotation(angles), check_workspace=False)
        except SafetyRefusal:
            return (math.nan, math.nan, math.nan)

    def _detail(self) -> str:
        return "stopped" if self._stopped else f"speed limit {self.max_speed_rad_s:.1f} rad/s"


class SimEyeCamera(_SimEyePart):
    """The eye's camera: ``frame_rate_hz`` frames of ``width_px`` x ``height_px`` (BGR), each
    arriving ``latency_s`` after its exposure and stamped on arrival."""

    kind = "camera (MuJoCo, off-screen)"

    def __init__(self, world: EyeWorld) -> None:
        super().__init__(world, "sim-eye-camera")
        self.width_px = world.width_px
        self.height_px = world.height_px
        self.fx_px = world.fx_px
        self.nominal_rate_hz = world.config.frame_rate_hz
        self.latency_s = world.frame_latency_s

    def poll(self) -> list[Frame]:
        frames = self.world.drain_frames()
        return frames if self._open else []

    def _rate_hz(self) -> float:
        return self.nominal_rate_hz

    def _detail(self) -> str:
        kind = "rendered" if self.world.config.render else "not rendered (truth only)"
        return f"{self.width_px}x{self.height_px} at {self.nominal_rate_hz:.0f} Hz, {kind}, latency {self.latency_s * 1e3:.0f} ms"


class SimImu(_SimEyePart):
    """The IMU on the robot's base: gyro [rad/s] and accelerometer [m/s^2] in the base frame."""

    kind = "imu (MuJoCo sensors + noise)"

    def __init__(self, world: EyeWorld) -> None:
        super().__init__(world, "sim-imu")
        self.nominal_rate_hz = world.config.imu_rate_hz

    def poll(self) -> list[ImuSample]:
        samples = self.world.drain_imu()
        return samples if self._open else []

    def _rate_hz(self) -> float:
        return self.nominal_rate_hz


@dataclass
class SimEyeRig:
    """One eye world and its three devices (opened)."""

    world: EyeWorld
    eye: SimEyeDevice
    camera: SimEyeCamera
    imu: SimImu

    def close(self) -> None:
        for d in (self.eye, self.camera, self.imu):
            d.close()
        self.world.close()


def build_sim_eye(config: EyeWorldConfig | None = None) -> SimEyeRig:
    world = EyeWorld(config)
    rig = SimEyeRig(world, SimEyeDevice(world), SimEyeCamera(world), SimImu(world))
    for d in (rig.eye, rig.camera, rig.imu):
        d.open()
    return rig


__all__ = ["SimEyeCamera", "SimEyeDevice", "SimEyeRig", "SimImu", "build_sim_eye"]
