"""Gaze events that interaction modes consume. Times on the shared clock [s]."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Eye = Literal["left", "right"]


@dataclass(frozen=True, slots=True)
class Fixation:
    """A dwell long enough to count as a command (paper 000: spread <= 15 px for >= 250 ms).

    ``left_px``/``right_px`` are the pupil-centre centroids over the dwell window, the
    input from which the calibrated 3-D fixation point is predicted.
    """

    t_start_s: float
    t_end_s: float
    left_px: tuple[float, float]
    right_px: tuple[float, float]
    dispersion_px: float

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s


@dataclass(frozen=True, slots=True)
class Wink:
    """One eye closed while the other stayed open, reported when the eye reopens."""

    eye: Eye
    t_start_s: float
    t_end_s: float

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s


@dataclass(frozen=True, slots=True)
class Blink:
    """Both eyes closed (or lost) together: natural, never a command."""

    t_start_s: float
    t_end_s: float


GazeEvent = Fixation | Wink | Blink
