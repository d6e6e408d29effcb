from __future__ import annotations

from fastapi import APIRouter

from backend.api.deps import SystemDep
from backend.api.schemas import DeviceOut

router = APIRouter(tags=["devices"])


@router.get("/devices", response_model=list[DeviceOut])
def list_devices(system: SystemDep) -> list[DeviceOut]:
    return [DeviceOut.of(s) for s in system.device_statuses()]


@router.get("/health")
def health() -> dict[str, str]:
    return {"status": "ok"}
