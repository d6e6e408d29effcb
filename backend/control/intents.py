"""What an interaction mode asks the arm to do, before safety has had its say."""

from __future__ import annotations

from dataclasses import dataclass

from backend.types import Vec3


@dataclass(frozen=True, slots=True)
class MoveTo:
    """Move the end point to a calibrated gaze point; ``sd_cm`` is the GP's uncertainty there."""

    t_s: float
    xyz_cm: Vec3
    sd_cm: Vec3 | None


@dataclass(frozen=True, slots=True)
class ToggleGripper:
    t_s: float


@dataclass(frozen=True, slots=True)
class Stop:
    t_s: float
    reason: str


Intent = MoveTo | ToggleGripper | Stop
