"""The device interface: what every real driver and every simulated twin implements.

Devices are polled, never pushed: a worker thread in ``backend.runtime`` calls
``poll()`` at its own rate and receives every sample that arrived since the last
call, oldest first, stamped on the shared clock. A real driver buffers what its
port delivers in between; a simulated device returns what its simulated world
produced up to the world's current time. This keeps real hardware and MuJoCo on
one code path and lets tests run in simulated time, faster than real time.

The contract tests in ``tests/contract/`` run against every implementation.

Attributes are declared as read-only properties: a plain attribute implements them as well as
a property does (the role slots of ``backend.runtime.device_slots`` forward them).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from backend.types import (
    ArmCommand,
    ArmState,
    BinocularSample,
    DeviceStatus,
    EyeCommand,
    EyeState,
    Frame,
    HeadPoseSample,
    ImuSample,
    MarkerSample,
    PlaneGazeSample,
    Vec3,
    WorkVolume,
)


@runtime_checkable
class Device(Protocol):
    """Lifecycle shared by every device. ``open`` may raise ``DeviceError``."""

    @property
    def name(self) -> str: ...

    def open(self) -> None: ...

    def close(self) -> None:
        """Release the device; safe to call twice and on a device that never opened."""
        ...

    def status(self) -> DeviceStatus: ...


@runtime_checkable
class GazeSource(Device, Protocol):
    """Binocular pupil observations (GT3D cameras + pupil detector, or the simulated participant)."""

    @property
    def nominal_rate_hz(self) -> float: ...

    def poll(self) -> Sequence[BinocularSample]:
        """Samples since the last call, oldest first, strictly increasing ``t_s``."""
        ...


@runtime_checkable
class PlaneGazeSource(Device, Protocol):
    """A 2-D remote eye tracker calibrated to the workspace plane (Tobii EyeX in paper 001):
    gaze in the plane's pixel frame, ``plane_size_px`` (width, height) wide."""

    @property
    def nominal_rate_hz(self) -> float: ...
    @property
    def plane_size_px(self) -> tuple[int, int]: ...

    def poll(self) -> Sequence[PlaneGazeSample]:
        """Samples since the last call, oldest first, strictly increasing ``t_s``."""
        ...


@runtime_checkable
class MarkerSource(Device, Protocol):
    """3-D position of the calibration marker (arm end point or motion capture)."""

    @property
    def nominal_rate_hz(self) -> float: ...

    def poll(self) -> Sequence[MarkerSample]:
        """Samples since the last call, oldest first, strictly increasing ``t_s``."""
        ...


@runtime_checkable
class ArmDevice(Device, Protocol):
    """A position-controlled arm with a gripper, commanded by Cartesian set-points.

    ``send`` never blocks on motion: it hands the set-point to the device and returns
    the command actually sent after the device clamped it to what it can reach
    (position) and its own speed limit. ``stop`` halts the arm where it is and holds
    it; it must work from any thread and in any state, including after an error, and
    the arm stays stopped until ``resume``.
    """

    @property
    def reach_volume(self) -> WorkVolume: ...
    @property
    def max_speed_cm_s(self) -> float: ...
    # False for an arm without a gripper (it reports GripperState.ABSENT and ignores
    # gripper_closed in commands).
    @property
    def has_gripper(self) -> bool: ...

    def send(self, cmd: ArmCommand) -> ArmCommand: ...

    def stop(self) -> None: ...

    def resume(self) -> None: ...

    def state(self) -> ArmState: ...

    def home_xyz_cm(self) -> Vec3:
        """A safe resting position of the end point."""
        ...


@runtime_checkable
class EyeCamera(Device, Protocol):
    """The camera inside the bionic eye. ``poll`` returns the frames since the last call
    (a slow consumer may get only the newest: frames are large), oldest first."""

    @property
    def width_px(self) -> int: ...
    @property
    def height_px(self) -> int: ...

    def poll(self) -> Sequence[Frame]: ...


@runtime_checkable
class HeadPoseSource(Device, Protocol):
    """The participant's head pose in the targets' frame (issue 14): a motion-capture rigid body
    on the head, or the simulated participant's head. Eye cameras fixed in the room cannot tell
    a head movement from an eye rotation; this says which it was."""

    @property
    def nominal_rate_hz(self) -> float: ...

    def poll(self) -> Sequence[HeadPoseSample]:
        """Every pose since the last call, oldest first."""
        ...


@runtime_checkable
class ImuSource(Device, Protocol):
    """An inertial unit on the eye's base (gyro and accelerometer), polled like a gaze source."""

    def poll(self) -> Sequence[ImuSample]: ...


@runtime_checkable
class EyeDevice(Device, Protocol):
    """The 3-DOF spherical parallel mechanism that orients the eye's camera (paper 002).

    Same contract as an arm: ``send`` never blocks and returns the command as clamped to the
    mechanism's workspace and speed limit; ``stop`` works from any thread and holds the eye
    until ``resume``."""

    @property
    def max_speed_rad_s(self) -> float: ...

    def send(self, cmd: EyeCommand) -> EyeCommand: ...

    def stop(self) -> None: ...

    def resume(self) -> None: ...

    def state(self) -> EyeState: ...
