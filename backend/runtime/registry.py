"""The one place where device implementations are chosen, keyed by ``settings.backend``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from backend.clock import Clock, MonotonicClock
from backend.config import Settings
from backend.devices import ArmDevice, GazeSource, HeadPoseSource, MarkerSource
from backend.types import DEFAULT_WORK_VOLUME, WorkVolume

if TYPE_CHECKING:
    from backend.runtime.device_manager import DeviceManager
    from sim.world import SimWorld


@dataclass
class Devices:
    clock: Clock
    gaze: GazeSource
    marker: MarkerSource
    arm: ArmDevice
    work_volume: WorkVolume
    sim_world: SimWorld | None = None
    # The head pose (motion capture on the head), optional: None where the rig has none.
    head_pose: HeadPoseSource | None = None
    # The hardware backend's per-role driver choice (None when everything is simulated).
    manager: DeviceManager | None = None


def build_devices(settings: Settings) -> Devices:
    if settings.backend == "sim":
        return build_sim_devices(settings)
    if settings.backend == "hardware":
        return build_hardware_devices(settings)
    raise ValueError(f"unknown device backend {settings.backend!r}")  # pragma: no cover (Literal-checked)


def build_hardware_devices(settings: Settings) -> Devices:
    """Role slots on the host's monotonic clock; the device manager attaches the chosen drivers."""
    from backend.runtime.device_manager import DeviceManager
    from backend.runtime.device_slots import ArmSlot, GazeSlot, HeadPoseSlot, MarkerSlot

    clock = MonotonicClock()
    arm = ArmSlot(clock)
    gaze, marker, head_pose = GazeSlot(), MarkerSlot(arm), HeadPoseSlot()
    manager = DeviceManager(
        settings.data_dir / "devices.json",
        clock,
        {"gaze": gaze, "marker": marker, "head_pose": head_pose, "arm": arm},
    )
    return Devices(
        clock=clock,
        gaze=gaze,
        marker=marker,
        arm=arm,
        work_volume=DEFAULT_WORK_VOLUME,
        manager=manager,
        head_pose=head_pose,
    )


def build_sim_devices(settings: Settings) -> Devices:
    from sim.arm_model import load_arm_model
    from sim.arm_sim import ArmSim
    from sim.devices import SimArm, SimGazeSource, SimHeadPoseSource, SimMarkerSource
    from sim.participant import ParticipantParams, SimParticipant
    from sim.world import SimWorld

    s = settings.sim
    arm = ArmSim(load_arm_model(s.arm_model))
    params = ParticipantParams.sample(s.participant_seed)
    if s.head_support == "free":
        params = params.head_free_setup()
    participant = SimParticipant(params, s.participant_seed)
    world = SimWorld(arm, participant, marker_rate_hz=s.marker_rate_hz, marker_latency_s=s.marker_latency_s)
    return Devices(
        clock=world.clock,
        gaze=SimGazeSource(world),
        marker=SimMarkerSource(world),
        arm=SimArm(world),
        work_volume=DEFAULT_WORK_VOLUME,
        sim_world=world,
        head_pose=SimHeadPoseSource(world),
    )
