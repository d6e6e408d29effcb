"""Devices: live status, the driver catalogue, what is plugged in, and the choice of driver per role."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel, Field

from backend.api.deps import ReachingDep, SystemDep
from backend.api.schemas import DeviceOut
from backend.errors import ConflictError
from backend.runtime.device_manager import DeviceManager, RoleView
from backend.runtime.system import VergenceSystem
from hardware import catalogue
from hardware.catalogue import ROLE_LABEL, ROLES, Role

router = APIRouter(tags=["devices"])


@router.get("/devices", response_model=list[DeviceOut])
def list_devices(system: SystemDep, reaching: ReachingDep) -> list[DeviceOut]:
    """The 3-D cursor's rig, then the reaching rig's (Panda, EyeX) once a reaching run has started."""
    return [DeviceOut.of(s) for s in (*system.device_statuses(), *reaching.device_statuses())]


@router.get("/health")
def health() -> dict[str, str]:
    return {"status": "ok"}


class DriverOut(BaseModel):
    key: str
    role: str
    label: str
    summary: str
    transport: str
    usable: bool
    reason: str = Field(description="why it cannot be used here, and what to do; empty when usable")
    options_schema: dict[str, Any] | None = Field(description="JSON schema of the driver's options")


class SerialPortOut(BaseModel):
    device: str
    description: str
    hwid: str


class CameraOut(BaseModel):
    index: int
    device: str
    name: str


class CatalogueOut(BaseModel):
    backend: str = Field(description="'sim': everything simulated; 'hardware': a driver per role")
    editable: bool = Field(description="whether drivers can be chosen (hardware backend only)")
    drivers: list[DriverOut]
    serial_ports: list[SerialPortOut]
    cameras: list[CameraOut]
    config_error: str = ""


class RoleOut(BaseModel):
    role: str
    label: str
    driver: str | None
    driver_label: str
    options: dict[str, Any]
    state: str = Field(description="unassigned, connecting, connected, failed or disconnected")
    error: str
    device: DeviceOut

    @classmethod
    def of(cls, v: RoleView) -> RoleOut:
        return cls(
            role=v.role,
            label=v.label,
            driver=v.driver,
            driver_label=v.driver_label,
            options=v.options,
            state=v.state,
            error=v.error,
            device=DeviceOut.of(v.status),
        )


class RoleChoiceIn(BaseModel):
    driver: str = Field(min_length=1, max_length=64, description="a driver key from /devices/catalogue")
    options: dict[str, Any] = Field(
        default_factory=dict, description="the driver's options (its options_schema)"
    )
    connect: bool = True


def _schema(spec: catalogue.DriverSpec, usable: bool) -> dict[str, Any] | None:
    if not usable:
        return None
    try:
        return catalogue.options_model(spec).model_json_schema()
    except ImportError:
        return None


@router.get("/devices/catalogue", response_model=CatalogueOut)
def device_catalogue(system: SystemDep) -> CatalogueOut:
    """Every driver with whether it can be used on this computer (and why not), and the serial
    ports and cameras plugged in now."""
    s = catalogue.survey()
    manager = system.device_manager
    return CatalogueOut(
        backend=system.settings.backend,
        editable=manager is not None,
        drivers=[
            DriverOut(
                key=r.spec.key,
                role=r.spec.role,
                label=r.spec.label,
                summary=r.spec.summary,
                transport=r.spec.transport,
                usable=r.availability.usable,
                reason=r.availability.reason,
                options_schema=_schema(
                    r.spec, r.availability.usable or r.spec.transport in ("serial", "camera")
                ),
            )
            for r in s.drivers
        ],
        serial_ports=[
            SerialPortOut(device=p.device, description=p.description, hwid=p.hwid) for p in s.serial_ports
        ],
        cameras=[CameraOut(index=c.index, device=c.device, name=c.name) for c in s.cameras],
        config_error=manager.config_error if manager is not None else "",
    )


def _manager(system: VergenceSystem) -> DeviceManager:
    manager = system.device_manager
    if manager is None:
        raise ConflictError(
            "The console runs on simulated devices. To use real hardware, restart it with "
            "`vergence serve --hardware` (or VERGENCE_BACKEND=hardware), then choose a driver per role here."
        )
    return manager


def _sim_roles(system: VergenceSystem) -> list[RoleOut]:
    by_role = {"gaze": system.gaze, "marker": system.marker, "head_pose": system.head_pose, "arm": system.arm}
    out = []
    for role in ROLES:
        device = by_role.get(role)
        if device is None:
            continue
        status = device.status()
        out.append(
            RoleOut(
                role=role,
                label=ROLE_LABEL[role],
                driver="sim",
                driver_label="Simulated (MuJoCo)",
                options={},
                state="connected",
                error="",
                device=DeviceOut.of(status),
            )
        )
    return out


@router.get("/devices/roles", response_model=list[RoleOut])
def list_roles(system: SystemDep) -> list[RoleOut]:
    """Each role with its chosen driver, connection state and live status."""
    manager = system.device_manager
    if manager is None:
        return _sim_roles(system)
    return [RoleOut.of(v) for v in manager.views()]


@router.put("/devices/roles/{role}", response_model=RoleOut)
def choose_driver(role: Role, body: RoleChoiceIn, system: SystemDep) -> RoleOut:
    """Choose the driver and options for a role; saved, and connected unless ``connect`` is false.
    The device it replaces is stopped and closed first."""
    manager = _manager(system)
    _refuse_while_running(system, role)
    return RoleOut.of(manager.assign(role, body.driver, body.options, connect=body.connect))


@router.delete("/devices/roles/{role}", response_model=RoleOut)
def clear_driver(role: Role, system: SystemDep) -> RoleOut:
    manager = _manager(system)
    _refuse_while_running(system, role)
    return RoleOut.of(manager.unassign(role))


@router.post("/devices/roles/{role}/connect", response_model=RoleOut)
def connect_role(role: Role, system: SystemDep) -> RoleOut:
    return RoleOut.of(_manager(system).connect(role))


@router.post("/devices/roles/{role}/disconnect", response_model=RoleOut)
def disconnect_role(role: Role, system: SystemDep) -> RoleOut:
    manager = _manager(system)
    _refuse_while_running(system, role)
    return RoleOut.of(manager.disconnect(role))


def _refuse_while_running(system: VergenceSystem, role: str) -> None:
    """Swapping a device under a running calibration or live control would change what the
    participant is driving mid-task: stop that first."""
    if role not in ("gaze", "marker", "head_pose", "arm"):
        return
    run = system.calibration_run
    if run is not None and run.active:
        raise ConflictError("a calibration is running: finish or cancel it before changing its devices")
    if system.control_state().running:
        raise ConflictError("live control is running: stop it before changing its devices")
