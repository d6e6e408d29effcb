"""Role slots: what the running system holds when devices are real hardware.

The loops in ``backend.runtime.system`` hold one object per role for their whole life, but a
clinician connects, swaps and reconnects drivers while the console runs. A slot implements
the role's protocol and forwards to whatever device the device manager has attached, or
behaves as "nothing connected": no samples, a status that says what to do, and an arm that
refuses motion (and whose stop always works).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Generic, TypeVar

from backend.clock import Clock
from backend.devices import ArmDevice, Device, GazeSource, HeadPoseSource, MarkerSource
from backend.errors import DeviceError
from backend.types import (
    DEFAULT_WORK_VOLUME,
    ArmCommand,
    ArmState,
    BinocularSample,
    DeviceHealth,
    DeviceStatus,
    GripperState,
    HeadPoseSample,
    MarkerSample,
    Vec3,
    WorkVolume,
)

D = TypeVar("D", bound=Device)


class DeviceSlot(Generic[D]):
    def __init__(self, role: str, what: str) -> None:
        self.role = role
        self._what = what  # "gaze source", "arm": for messages
        self._device: D | None = None
        self._lock = threading.Lock()

    @property
    def name(self) -> str:
        d = self._device
        return d.name if d is not None else f"{self.role} (none)"

    @property
    def device(self) -> D | None:
        return self._device

    def attach(self, device: D) -> None:
        with self._lock:
            self._device = device

    def detach(self) -> D | None:
        with self._lock:
            device, self._device = self._device, None
        return device

    # The device manager opens and closes devices; the system's open/close of a slot is a no-op.
    def open(self) -> None:
        return None

    def close(self) -> None:
        return None

    def status(self) -> DeviceStatus:
        d = self._device
        if d is not None:
            return d.status()
        return DeviceStatus(
            self.name,
            self.role,
            DeviceHealth.DISCONNECTED,
            detail=f"No {self._what} is connected: choose a driver for it on the Devices page and press Connect.",
        )


class GazeSlot(DeviceSlot[GazeSource]):
    def __init__(self) -> None:
        super().__init__("gaze", "gaze source")

    @property
    def nominal_rate_hz(self) -> float:
        d = self._device
        return d.nominal_rate_hz if d is not None else 0.0

    def poll(self) -> Sequence[BinocularSample]:
        d = self._device
        return d.poll() if d is not None else ()


class HeadPoseSlot(DeviceSlot[HeadPoseSource]):
    """The head pose (motion capture on the head). Optional: without one the system works from
    the eyes alone, and gaze samples carry no head pose."""

    def __init__(self) -> None:
        super().__init__("head_pose", "head pose source")

    @property
    def nominal_rate_hz(self) -> float:
        d = self._device
        return d.nominal_rate_hz if d is not None else 0.0

    def poll(self) -> Sequence[HeadPoseSample]:
        d = self._device
        return d.poll() if d is not None else ()

    def status(self) -> DeviceStatus:
        if self._device is not None:
            return super().status()
        return DeviceStatus(
            self.name,
            self.role,
            DeviceHealth.DISCONNECTED,
            detail="No head pose source (optional): gaze is calibrated from the eyes alone. To track the head, "
            "choose a driver for it on the Devices page and press Connect.",
        )


class MarkerSlot(DeviceSlot[MarkerSource]):
    """The calibration marker: motion capture when connected, else the arm's own reported end
    point (paper 000 calibrated on the arm's positions; serial feedback is late and jittery,
    so the arm's ``timing_uncertainty_s`` is shown and motion capture preferred)."""

    # How often the end point is read from the arm when it stands in for the marker [Hz].
    ARM_MARKER_RATE_HZ = 50.0

    def __init__(self, arm: ArmSlot | None = None) -> None:
        super().__init__("marker", "marker source")
        self._arm = arm
        self._last_arm_t_s = -float("inf")

    def _arm_stand_in(self) -> ArmDevice | None:
        return self._arm.device if self._arm is not None and self._device is None else None

    @property
    def nominal_rate_hz(self) -> float:
        d = self._device
        if d is not None:
            return d.nominal_rate_hz
        return self.ARM_MARKER_RATE_HZ if self._arm_stand_in() is not None else 0.0

    def poll(self) -> Sequence[MarkerSample]:
        d = self._device
        if d is not None:
            return d.poll()
        arm = self._arm_stand_in()
        if arm is None:
            return ()
        s = arm.state()
        if s.t_s < self._last_arm_t_s + 1.0 / self.ARM_MARKER_RATE_HZ:
            return ()
        self._last_arm_t_s = s.t_s
        return (MarkerSample(s.t_s, s.ee_xyz_cm),)

    def status(self) -> DeviceStatus:
        arm = self._arm_stand_in()
        if arm is None:
            return super().status()
        arm_status = arm.status()
        uncertainty_ms = 1000.0 * arm.state().timing_uncertainty_s
        return DeviceStatus(
            f"{arm.name} end point",
            "marker (arm)",
            arm_status.health,
            self.ARM_MARKER_RATE_HZ,
            f"No motion capture connected: the marker is the arm's reported end point, its timing uncertain by "
            f"about {uncertainty_ms:.0f} ms. Connect motion capture for a better calibration.",
        )


class ArmSlot(DeviceSlot[ArmDevice]):
    """Forwards to the connected arm. Without one: ``send`` raises DeviceError, ``stop`` and
    ``resume`` are harmless, and ``state`` reports a stopped arm at the base."""

    def __init__(self, clock: Clock) -> None:
        super().__init__("arm", "arm")
        self._clock = clock

    @property
    def reach_volume(self) -> WorkVolume:
        d = self._device
        return d.reach_volume if d is not None else DEFAULT_WORK_VOLUME

    @property
    def max_speed_cm_s(self) -> float:
        d = self._device
        return d.max_speed_cm_s if d is not None else 0.0

    @property
    def has_gripper(self) -> bool:
        d = self._device
        return d.has_gripper if d is not None else False

    def _require(self) -> ArmDevice:
        d = self._device
        if d is None:
            raise DeviceError(
                "No arm is connected: choose the arm's driver on the Devices page and press Connect."
            )
        return d

    def send(self, cmd: ArmCommand) -> ArmCommand:
        return self._require().send(cmd)

    def stop(self) -> None:
        d = self._device
        if d is not None:
            d.stop()

    def resume(self) -> None:
        d = self._device
        if d is not None:
            d.resume()

    def state(self) -> ArmState:
        d = self._device
        if d is not None:
            return d.state()
        return ArmState(
            self._clock.now(), (), Vec3(0.0, 0.0, 0.0), GripperState.ABSENT, moving=False, stopped=True
        )

    def home_xyz_cm(self) -> Vec3:
        return self._require().home_xyz_cm()
