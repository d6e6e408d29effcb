"""The safety supervisor: every intent passes here before it reaches an arm.

Rules (each refusal carries a reason a clinician can act on):
- targets outside the work volume are refused, not clamped: a clamped target is a
  place the participant did not look at (the gaze cursor moves an estimate onto the
  volume's edge only when the estimate's own uncertainty reaches into the volume);
- targets whose GP predictive sd exceeds ``max_sd_cm`` are refused (paper 000 sec. IV:
  outliers coincide with the GP's uncertainty, which is what makes it safe to use);
- speed is capped at ``max_speed_cm_s``;
- the gaze watchdog stops the arm when no valid gaze has arrived for ``watchdog_s``;
- an emergency stop latches until it is explicitly reset.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

from backend.control.intents import MoveTo
from backend.types import Vec3, WorkVolume


@dataclass(frozen=True, slots=True)
class Approved:
    xyz_cm: Vec3
    max_speed_cm_s: float


@dataclass(frozen=True, slots=True)
class Refused:
    code: str  # which rule: "estop", "not_finite", "outside_volume", "uncertain"; repeats are counted by it
    reason: str  # the sentence for the clinician: what was refused and what to do


class SafetySupervisor:
    def __init__(
        self,
        volume: WorkVolume,
        max_sd_cm: float,
        max_speed_cm_s: float,
        watchdog_s: float,
    ) -> None:
        self.volume = volume
        self.max_sd_cm = max_sd_cm
        self.max_speed_cm_s = max_speed_cm_s
        self.watchdog_s = watchdog_s
        self._estop = threading.Event()
        self._stops = 0
        self._last_valid_gaze_s: float | None = None

    # -- emergency stop -------------------------------------------------------------
    def emergency_stop(self) -> None:
        self._stops += 1
        self._estop.set()

    @property
    def stop_count(self) -> int:
        """Emergency stops so far: a plan made before a stop is void after it, even once reset."""
        return self._stops

    def reset_emergency_stop(self) -> None:
        self._estop.clear()

    @property
    def estopped(self) -> bool:
        return self._estop.is_set()

    # -- gaze watchdog ----------------------------------------------------------------
    def gaze_seen(self, t_s: float) -> None:
        self._last_valid_gaze_s = t_s

    def reset_watchdog(self) -> None:
        self._last_valid_gaze_s = None

    def gaze_stale(self, now_s: float) -> bool:
        """True when valid gaze stopped arriving ``watchdog_s`` ago (never before the first)."""
        last = self._last_valid_gaze_s
        return last is not None and now_s - last > self.watchdog_s

    # -- commands ---------------------------------------------------------------------
    def check_move(self, intent: MoveTo) -> Approved | Refused:
        if self.estopped:
            return Refused("estop", "emergency stop is active: reset it before moving the arm")
        p = intent.xyz_cm
        if not all(math.isfinite(v) for v in p):
            return Refused("not_finite", "gaze point is not a number")
        if not self.volume.contains(p):
            return Refused(
                "outside_volume",
                f"target ({p.x:.1f}, {p.y:.1f}, {p.z:.1f}) cm is outside the work volume; "
                "look at a point inside it",
            )
        if intent.sd_cm is not None:
            sd = intent.sd_cm.norm()
            if not math.isfinite(sd) or sd > self.max_sd_cm:
                return Refused(
                    "uncertain",
                    f"gaze uncertainty {sd:.1f} cm is above the {self.max_sd_cm:.1f} cm limit; "
                    "the calibration does not cover this point well: recalibrate or look again",
                )
        return Approved(p, self.max_speed_cm_s)

    def check_gripper(self) -> Refused | None:
        if self.estopped:
            return Refused("estop", "emergency stop is active: reset it before using the gripper")
        return None
