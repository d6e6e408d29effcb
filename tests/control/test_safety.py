from __future__ import annotations

from backend.control.intents import MoveTo
from backend.control.safety import Approved, Refused, SafetySupervisor
from backend.types import DEFAULT_WORK_VOLUME, Vec3


def _supervisor() -> SafetySupervisor:
    return SafetySupervisor(DEFAULT_WORK_VOLUME, max_sd_cm=3.0, max_speed_cm_s=10.0, watchdog_s=0.5)


def test_a_confident_target_inside_the_volume_is_approved_at_the_speed_limit() -> None:
    verdict = _supervisor().check_move(MoveTo(0.0, DEFAULT_WORK_VOLUME.centre_cm, Vec3(0.5, 0.5, 0.8)))
    assert isinstance(verdict, Approved)
    assert verdict.max_speed_cm_s == 10.0


def test_targets_outside_the_volume_are_refused_with_a_reason() -> None:
    verdict = _supervisor().check_move(MoveTo(0.0, Vec3(0.0, 30.0, 60.0), Vec3(0.1, 0.1, 0.1)))
    assert isinstance(verdict, Refused) and "outside the work volume" in verdict.reason


def test_uncertain_gaze_is_refused() -> None:
    verdict = _supervisor().check_move(MoveTo(0.0, DEFAULT_WORK_VOLUME.centre_cm, Vec3(2.0, 2.0, 2.0)))
    assert isinstance(verdict, Refused) and "uncertainty" in verdict.reason


def test_nan_targets_are_refused() -> None:
    verdict = _supervisor().check_move(MoveTo(0.0, Vec3(float("nan"), 30.0, 10.0), None))
    assert isinstance(verdict, Refused)


def test_emergency_stop_latches_until_reset() -> None:
    s = _supervisor()
    s.emergency_stop()
    assert isinstance(s.check_move(MoveTo(0.0, DEFAULT_WORK_VOLUME.centre_cm, None)), Refused)
    assert s.check_gripper() is not None
    s.reset_emergency_stop()
    assert isinstance(s.check_move(MoveTo(0.0, DEFAULT_WORK_VOLUME.centre_cm, None)), Approved)


def test_watchdog_trips_only_after_gaze_goes_stale() -> None:
    s = _supervisor()
    assert not s.gaze_stale(100.0), "no gaze yet is not stale gaze"
    s.gaze_seen(10.0)
    assert not s.gaze_stale(10.4)
    assert s.gaze_stale(10.6)
