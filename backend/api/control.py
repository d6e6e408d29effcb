from __future__ import annotations

from fastapi import APIRouter

from backend.api.deps import SystemDep
from backend.api.schemas import ControlStartIn, ControlStateOut

router = APIRouter(tags=["control"])


@router.post("/control/start", response_model=ControlStateOut)
def start(body: ControlStartIn, system: SystemDep) -> ControlStateOut:
    return ControlStateOut.of(system.start_control(body.participant_id))


@router.post("/control/stop", response_model=ControlStateOut)
def stop(system: SystemDep) -> ControlStateOut:
    return ControlStateOut.of(system.stop_control())


@router.post("/control/estop", response_model=ControlStateOut)
def emergency_stop(system: SystemDep) -> ControlStateOut:
    return ControlStateOut.of(system.emergency_stop())


@router.post("/control/estop/reset", response_model=ControlStateOut)
def reset_emergency_stop(system: SystemDep) -> ControlStateOut:
    return ControlStateOut.of(system.reset_emergency_stop())


@router.get("/control/state", response_model=ControlStateOut)
def state(system: SystemDep) -> ControlStateOut:
    return ControlStateOut.of(system.control_state())
