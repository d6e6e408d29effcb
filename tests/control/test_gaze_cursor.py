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
