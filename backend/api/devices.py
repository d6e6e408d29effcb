from __future__ import annotations

from fastapi import APIRouter

from backend.api.deps import ReachingDep, SystemDep
from backend.api.schemas import DeviceOut

router = APIRouter(tags=["devices"])


@router.get("/devices", response_model=list[DeviceOut])
def list_devices(system: SystemDep, reaching: ReachingDep) -> list[DeviceOut]:
    """The 3-D cursor's rig, then the reaching rig's (Panda, EyeX) once a reaching run has started."""
    return [DeviceOut.of(s) for s in (*system.device_statuses(), *reaching.device_statuses())]


@router.get("/health")
def health() -> dict[str, str]:
    return {"status": "ok"}
