"""The bionic eye live (paper 002): start and stop the simulated rig's closed loop, its state,
the newest camera frame, and an emergency stop that always works."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Request
from fastapi.responses import Response
from pydantic import BaseModel, Field

from backend.runtime.eye_service import EyeService, EyeSnapshot

router = APIRouter(tags=["bionic eye"])


def _eye(request: Request) -> EyeService:
    service: EyeService = request.app.state.eye
    return service


EyeDep = Annotated[EyeService, Depends(_eye)]


class EyeStartIn(BaseModel):
    vor: bool = Field(True, description="Feed the base's rotation forward (paper 002 eq. 15)")
    tracker: Literal["pf", "truth"] = Field(
        "pf",
        description="pf: the spatiogram particle filter on the camera image; truth: the simulator's projection",
    )


class EyeStateOut(BaseModel):
    running: bool
    vor: bool
    tracker: str
    estopped: bool
    t_s: float
    frames: int
    share_within_px: float | None = Field(
        description="share of frames with |x| and |y| error < 30 px, after 1 s"
    )
    rms_px: float | None
    error_px: tuple[float, float] | None
    box_px: tuple[float, float, float, float] | None = Field(
        description="the tracker's box: left, top, width, height"
    )
    target_px: tuple[float, float] | None
    particles_px: list[tuple[float, float]] = Field(
        description="up to 100 of the particle filter's particles"
    )
    lost_frames: int
    eye_deg: tuple[float, float, float] = Field(description="pan, tilt, roll")
    motor_deg: tuple[float, float, float]
    base_rpy_deg: tuple[float, float, float]
    image_size_px: tuple[int, int]
    realtime_factor: float | None
    history: list[tuple[float, float, float]] = Field(description="(t_s, ex_px, ey_px), the last 20 s")
    failure: str | None

    @staticmethod
    def of(s: EyeSnapshot) -> EyeStateOut:
        import math

        def deg(v: tuple[float, ...]) -> tuple[float, float, float]:
            a, b, c = (math.degrees(x) for x in v)
            return (a, b, c)

        return EyeStateOut(
            running=s.running,
            vor=s.vor,
            tracker=s.tracker,
            estopped=s.estopped,
            t_s=s.t_s,
            frames=s.frames,
            share_within_px=s.share_within_px,
            rms_px=s.rms_px,
            error_px=s.error_px,
            box_px=s.box_px,
            target_px=s.target_px,
            particles_px=list(s.particles_px),
            lost_frames=s.lost_frames,
            eye_deg=deg(tuple(s.eye)),
            motor_deg=deg(s.motor_rad),
            base_rpy_deg=deg(s.base_rpy_rad),
            image_size_px=s.image_size_px,
            realtime_factor=s.realtime_factor,
            history=[h for h in s.history if all(x == x for x in h)],  # NaN (no target) left out
            failure=s.failure,
        )


@router.get("/eye/state", response_model=EyeStateOut, summary="The bionic eye's loop now")
def state(eye: EyeDep) -> EyeStateOut:
    return EyeStateOut.of(eye.snapshot())


@router.post(
    "/eye/start", response_model=EyeStateOut, summary="Start the eye's tracking loop (simulated rig)"
)
def start(body: EyeStartIn, eye: EyeDep) -> EyeStateOut:
    return EyeStateOut.of(eye.start(vor=body.vor, tracker=body.tracker))


@router.post("/eye/stop", response_model=EyeStateOut, summary="Stop the loop and close the rig")
def stop(eye: EyeDep) -> EyeStateOut:
    return EyeStateOut.of(eye.stop())


@router.post("/eye/estop", response_model=EyeStateOut, summary="Emergency stop: hold the eye now (latched)")
def estop(eye: EyeDep) -> EyeStateOut:
    return EyeStateOut.of(eye.emergency_stop())


@router.post("/eye/estop/reset", response_model=EyeStateOut, summary="Release the eye's emergency stop")
def reset(eye: EyeDep) -> EyeStateOut:
    return EyeStateOut.of(eye.reset_emergency_stop())


@router.get("/eye/frame.jpg", response_class=Response, summary="The eye camera's newest frame")
def frame(eye: EyeDep) -> Response:
    jpeg = eye.frame_jpeg()
    if jpeg is None:
        return Response(status_code=204, headers={"Cache-Control": "no-store"})
    return Response(jpeg, media_type="image/jpeg", headers={"Cache-Control": "no-store"})
