"""The 3-D gaze cursor's rules on the real MuJoCo arm and the simulated participant.

The calibration here is the polynomial baseline fitted on noise-free projections of the
participant's own eyes (fast and exact enough to test the control rules, not the fit).
"""

from __future__ import annotations

import numpy as np
import pytest

from backend.calibration.baseline import PolynomialCalibration
from backend.calibration.collection import CalibrationPoints
from backend.control.gaze_cursor import GazeCursor
from backend.control.safety import SafetySupervisor
from backend.runtime.registry import Devices
from backend.types import DEFAULT_WORK_VOLUME, GripperState, Vec3
from sim.participant import HeadPose, NoiseParams, ParticipantParams, SimParticipant, project_pupils


def _exact_calibration(params: ParticipantParams) -> PolynomialCalibration:
    rng = np.random.default_rng(0)
    v = DEFAULT_WORK_VOLUME
    targets = np.array(v.min_cm) + rng.random((400, 3)) * np.array(v.size_cm)
    head = HeadPose.default(params)
    pupils = [project_pupils(params, head, Vec3(*t)) for t in targets]
    left = np.array([[p[0].x_px, p[0].y_px] for p in pupils])
    right = np.array([[p[1].x_px, p[1].y_px] for p in pupils])
    return PolynomialCalibration.fit(CalibrationPoints(np.arange(400.0), left, right, targets))


@pytest.fixture
def rig(sim_devices: Devices):  # type: ignore[no-untyped-def]
    world = sim_devices.sim_world
    assert world is not None
    params = ParticipantParams.sample(3, noise=NoiseParams.zero())
    world.participant = SimParticipant(params, 3)  # a noise-free participant: the rules, not the noise
    supervisor = SafetySupervisor(DEFAULT_WORK_VOLUME, max_sd_cm=3.0, max_speed_cm_s=10.0, watchdog_s=0.5)
    cursor = GazeCursor(_exact_calibration(params), supervisor, sim_devices.arm)

    def run(seconds: float) -> list:  # type: ignore[type-arg]
        issued = []
        for _ in range(int(seconds * 100)):
            world.advance_to(world.clock.now() + 0.01)
            for s in sim_devices.gaze.poll():
                if (cmd := cursor.on_sample(s)) is not None:
                    issued.append(cmd)
            cursor.tick(world.clock.now())
        return issued

    return world, cursor, supervisor, sim_devices.arm, run


def test_a_fixation_moves_the_arm_there_once(rig) -> None:  # type: ignore[no-untyped-def]
    world, cursor, _sup, arm, run = rig
    target = Vec3(-8.0, 30.0, 15.0)
    world.attend(target)
    issued = run(6.0)
    moves = [c for c in issued if c.kind == "move"]
    assert len(moves) == 1, "one fixation, one command, however long the stare"
    assert moves[0].xyz_cm is not None and moves[0].xyz_cm.distance_to(target) < 1.0
    assert arm.state().ee_xyz_cm.distance_to(target) < 1.5


def test_new_targets_are_inhibited_while_the_arm_moves(rig) -> None:  # type: ignore[no-untyped-def]
    world, cursor, _sup, arm, run = rig
    first, second = Vec3(-15.0, 22.0, 5.0), Vec3(15.0, 38.0, 28.0)
    world.attend(first)
    run(0.6)  # the dwell fires: a long move starts
    assert arm.state().moving
    world.attend(second)
    run(0.6)  # a second fixation while the arm is on its way
    kinds = [e.kind for e in cursor.snapshot().events]
    assert "inhibited" in kinds
    assert [e.kind for e in cursor.snapshot().events].count("move") == 1


def test_a_wink_toggles_the_gripper_and_a_blink_does_not(rig) -> None:  # type: ignore[no-untyped-def]
    world, cursor, _sup, arm, run = rig
    target = Vec3(0.0, 30.0, 12.0)
    world.attend(target)
    run(3.0)
    now = world.clock.now()
    world.participant.schedule_blink(now + 0.1, 0.3)
    run(1.5)
    assert arm.state().gripper is GripperState.OPEN
    world.participant.schedule_wink("right", world.clock.now() + 0.1, 0.4)
    issued = run(2.0)
    assert any(c.kind == "gripper" and c.gripper_closed for c in issued)
    assert arm.state().gripper is GripperState.CLOSED
    world.participant.schedule_wink("left", world.clock.now() + 0.1, 0.4)
    run(2.0)
    assert arm.state().gripper is GripperState.OPEN


def test_a_gaze_point_outside_the_volume_is_refused(rig) -> None:  # type: ignore[no-untyped-def]
    world, cursor, _sup, arm, run = rig
    start = arm.state().ee_xyz_cm
    outside = Vec3(35.0, 30.0, 15.0)  # 15 cm to the right of the volume
    world.attend(outside)
    run(2.0)
    snap = cursor.snapshot()
    assert snap.last_refusal is not None and "outside the work volume" in snap.last_refusal.detail
    assert arm.state().ee_xyz_cm.distance_to(start) < 0.5


def test_the_watchdog_stops_the_arm_when_gaze_goes_stale(rig) -> None:  # type: ignore[no-untyped-def]
    world, cursor, _sup, arm, run = rig
    world.attend(Vec3(15.0, 38.0, 28.0))
    run(0.6)
    assert arm.state().moving
    # The eye cameras fail: samples keep coming, but no pupil is found.
    world.participant.schedule_blink(world.clock.now(), 5.0)
    run(1.5)
    assert arm.state().stopped
    assert any(e.kind == "watchdog" for e in cursor.snapshot().events)


def test_after_the_watchdog_a_fixated_target_resumes_but_another_stop_is_never_resumed(rig) -> None:  # type: ignore[no-untyped-def]
    world, cursor, _sup, arm, run = rig
    world.attend(Vec3(15.0, 38.0, 28.0))
    run(0.6)
    world.participant.schedule_blink(world.clock.now(), 1.5)
    run(2.0)
    assert arm.state().stopped  # the watchdog's hold
    world.attend(Vec3(-10.0, 25.0, 10.0))
    moves = [c for c in run(2.0) if c.kind == "move"]
    assert len(moves) == 1 and not arm.state().stopped  # the participant's fixation resumed it
    assert any(e.kind == "resumed" for e in cursor.snapshot().events)

    arm.stop()  # a stop the cursor did not make (its driver, a stop button)
    world.attend(Vec3(10.0, 35.0, 20.0))
    assert [c for c in run(3.0) if c.kind == "move"] == []
    assert arm.state().stopped
    snap = cursor.snapshot()
    assert snap.last_refusal is not None and "the arm is stopped" in snap.last_refusal.detail


def test_live_control_waits_while_the_participant_looks_at_the_gripper(rig) -> None:  # type: ignore[no-untyped-def]
    """Start: the participant still watches the marker on the gripper (as after calibration)."""
    world, cursor, _sup, arm, run = rig
    start = arm.state().ee_xyz_cm
    assert cursor.snapshot().phase == "waiting"
    world.attend("marker")
    assert [c for c in run(5.0) if c.kind == "move"] == []
    assert arm.state().ee_xyz_cm.distance_to(start) < 0.2
    assert cursor.snapshot().phase == "waiting"
    world.attend(Vec3(-8.0, 30.0, 15.0))  # a real target: now it moves
    assert len([c for c in run(4.0) if c.kind == "move"]) == 1
    assert cursor.snapshot().phase in ("moving", "at_target")


def _fixate_with_blinks(world, run, seconds: float) -> list:  # type: ignore[no-untyped-def]
    """Hold the gaze, blinking once a second: each blink ends a fixation, as in a real
    participant, so the same stare gives a new fixation every second."""
    issued = []
    for _ in range(int(seconds)):
        world.participant.schedule_blink(world.clock.now() + 0.1, 0.15)
        issued += run(1.0)
    return issued


class _WanderingEstimate:
    """The exact calibration, with the slow wander a real estimate has (a circle of
    ``wander_cm`` in x-y, period 1.3 s) and a stated predictive sd."""

    def __init__(self, inner: PolynomialCalibration, sd_cm: float, wander_cm: float) -> None:
        self.inner, self.sd, self.wander_cm = inner, Vec3(sd_cm, sd_cm, sd_cm), wander_cm

    def predict_one(self, sample):  # type: ignore[no-untyped-def]
        p = self.inner.predict_one(sample)
        if p is None:
            return None
        phase = 2.0 * np.pi * sample.t_s / 1.3
        offset = Vec3(self.wander_cm * np.cos(phase), self.wander_cm * np.sin(phase), 0.0)
        xyz = Vec3(*(a + b for a, b in zip(p.xyz_cm, offset, strict=True)))
        return type(p)(p.t_s, xyz, self.sd)


@pytest.mark.parametrize(("sd_cm", "one_target"), [(0.8, True), (0.15, False)])
def test_wandering_inside_the_gp_sd_is_one_target(rig, sd_cm: float, one_target: bool) -> None:  # type: ignore[no-untyped-def]
    """Issue 13: the arm re-commanded 1-2 cm moves every 0.5-1 s on one object. A new target
    within the estimate's own uncertainty is the same target; how far is set by the sd."""
    world, cursor, _sup, arm, run = rig
    cursor.mapper = _WanderingEstimate(cursor.mapper, sd_cm=sd_cm, wander_cm=1.2)
    world.attend(Vec3(-8.0, 30.0, 15.0))
    moves = [c for c in _fixate_with_blinks(world, run, 10.0) if c.kind == "move"]
    if one_target:
        assert len(moves) == 1
    else:  # a confident estimate that moves 2.4 cm is a new place each time
        assert len(moves) >= 3


def test_a_refusal_is_logged_once_then_counted_until_the_reason_changes(rig) -> None:  # type: ignore[no-untyped-def]
    world, cursor, _sup, arm, run = rig
    world.attend(Vec3(35.0, 30.0, 15.0))  # outside the volume, fixated for 6 s
    _fixate_with_blinks(world, run, 6.0)
    snap = cursor.snapshot()
    refused = [e for e in snap.events if e.kind == "refused"]
    assert len(refused) == 1 and "outside the work volume" in refused[0].detail
    assert snap.refusal_count >= 4  # every fixation was refused, and counted
    world.attend(Vec3(-8.0, 30.0, 15.0))
    run(3.0)
    events = cursor.snapshot().events
    summary = [e for e in events if e.kind == "refused"][-1]
    assert f"refused {snap.refusal_count - 1} more times" in summary.detail
    kinds = [e.kind for e in events]
    assert kinds.index("move") > kinds.index("refused")
    assert cursor.snapshot().refusal_count == 0


class _OffsetEstimate:
    """The exact calibration, off by a fixed ``offset_cm``, with a stated predictive sd."""

    def __init__(self, inner: PolynomialCalibration, sd_cm: float, offset_cm: Vec3) -> None:
        self.inner, self.sd, self.offset = inner, Vec3(sd_cm, sd_cm, sd_cm), offset_cm

    def predict_one(self, sample):  # type: ignore[no-untyped-def]
        p = self.inner.predict_one(sample)
        if p is None:
            return None
        return type(p)(p.t_s, Vec3(*(a + b for a, b in zip(p.xyz_cm, self.offset, strict=True))), self.sd)


@pytest.mark.parametrize(("sd_cm", "below_cm", "moved"), [(0.6, 1.2, True), (0.1, 6.0, False)])
def test_an_object_on_the_table_seen_just_below_the_volume_is_reached_within_the_sd(
    rig, sd_cm: float, below_cm: float, moved: bool
) -> None:  # type: ignore[no-untyped-def]
    """Issue 13: an object resting on the table, 1.5 cm up, estimated at z = 0.3 cm (below the
    volume's 1 cm floor) could never be reached. Within the estimate's uncertainty, the nearest
    point of the volume is taken; a confident estimate far below the table is still refused."""
    world, cursor, _sup, arm, run = rig
    cursor.mapper = _OffsetEstimate(cursor.mapper, sd_cm=sd_cm, offset_cm=Vec3(0.0, 0.0, -below_cm))
    world.attend(Vec3(-8.0, 30.0, 1.5))
    moves = [c for c in _fixate_with_blinks(world, run, 3.0) if c.kind == "move"]
    if moved:
        assert moves and moves[0].xyz_cm is not None
        assert moves[0].xyz_cm.z == pytest.approx(DEFAULT_WORK_VOLUME.min_cm.z)
        assert "outside the work volume, within its uncertainty" in cursor.snapshot().events[
            -1
        ].detail or any("within its uncertainty" in e.detail for e in cursor.snapshot().events)
    else:
        assert moves == []
        snap = cursor.snapshot()
        assert snap.last_refusal is not None and "outside the work volume" in snap.last_refusal.detail


def test_a_target_the_arm_cannot_reach_is_commanded_once_not_again_on_every_fixation(rig) -> None:  # type: ignore[no-untyped-def]
    """Issue 13's restless arm on a fresh clone: the estimate of a cube sat inside the cube, the
    arm stopped on its top, short of the set-point, and every later fixation of the same cube
    re-commanded it (three moves in 20 s). A blocked target stays the current one."""
    world, cursor, _sup, arm, run = rig
    cube = world.object_positions_cm()["red_cube"]
    target = Vec3(cube.x + 2.5, cube.y, cube.z + 0.5)  # a finger lands on the cube's top
    world.attend(target)
    moves = [c for c in _fixate_with_blinks(world, run, 25.0) if c.kind == "move"]
    assert len(moves) == 1, moves
    assert moves[0].xyz_cm is not None and moves[0].xyz_cm.distance_to(target) < 1.0
    assert arm.state().ee_xyz_cm.distance_to(target) > cursor.arrival_tolerance_cm  # the cube held it off
    short = [e for e in cursor.snapshot().events if e.kind == "arrived"]
    assert short and "short of the target" in short[-1].detail
    assert cursor.snapshot().phase == "at_target"
    world.attend(Vec3(-8.0, 30.0, 15.0))  # a new target still moves it
    assert len([c for c in run(4.0) if c.kind == "move"]) == 1


def test_an_estimate_too_uncertain_to_command_is_refused_with_its_reason_not_dropped(rig) -> None:  # type: ignore[no-untyped-def]
    """A CI walk-through sat for 60 s with no move and no word: fixations with a 10 cm sd lay
    'within their uncertainty' of the arm and were taken for the same place, silently."""
    world, cursor, _sup, arm, run = rig
    cursor.mapper = _OffsetEstimate(cursor.mapper, sd_cm=5.0, offset_cm=Vec3(0.0, 0.0, 0.0))
    here = arm.state().ee_xyz_cm
    world.attend(Vec3(here.x + 4.0, here.y, here.z))  # 4 cm from the gripper: within 5 cm sds of it
    moves = [c for c in _fixate_with_blinks(world, run, 4.0) if c.kind == "move"]
    assert moves == []
    snap = cursor.snapshot()
    assert snap.last_refusal is not None and "gaze uncertainty" in snap.last_refusal.detail
    assert snap.refusal_count >= 2  # every fixation was judged, and counted
