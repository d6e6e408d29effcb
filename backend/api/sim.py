"""The simulated participant's controls (simulated backend only; 404 otherwise)."""

from __future__ import annotations

from fastapi import APIRouter

from backend.api.deps import SystemDep
from backend.api.schemas import SimLookIn, SimObjectOut, SimStateOut, SimWinkIn

router = APIRouter(tags=["simulation"])


def _state(system: SystemDep) -> SimStateOut:
    world = system.require_sim()
    objects = [SimObjectOut(name=n, xyz_cm=tuple(p)) for n, p in world.object_positions_cm().items()]
    return SimStateOut(objects=objects, attending=world.attending)


@router.get("/sim", response_model=SimStateOut)
def sim_state(system: SystemDep) -> SimStateOut:
    return _state(system)


@router.post("/sim/look", response_model=SimStateOut)
def look(body: SimLookIn, system: SystemDep) -> SimStateOut:
    system.require_sim().attend(body.target)
    return _state(system)


@router.post("/sim/reset", response_model=SimStateOut)
def reset_scene(system: SystemDep) -> SimStateOut:
    """Put every object back in its place on the table, upright and at rest. 409 while live
    control or a calibration runs, while the arm moves, or where the arm is in an object's place."""
    system.reset_scene()
    return _state(system)


@router.post("/sim/wink", response_model=SimStateOut)
def wink(body: SimWinkIn, system: SystemDep) -> SimStateOut:
    system.require_sim().wink(body.eye, body.duration_s)
    return _state(system)
