"""Live drift correction (issue 14 part 5) on the real MuJoCo arm and the simulated participant.

After a calibration the simulated head moves by 0.5 mm (x +0.5, z -0.3 mm): about 5 px of
common pupil shift, 2-3 cm of error on every fixation. A confirmed grasp (the participant
looks at the arrived gripper and winks it closed) or pursuit of the moving gripper measure
the shift; ambiguous moments change nothing; the correction stays within its bound.

The calibration is the polynomial fitted on noise-free projections (as in
test_gaze_cursor.py), stating a predictive sd of 0.8 cm per axis, what a real GP states:
the exact fit's own 0.14 cm would make every fixation of the gripper a new target.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from backend.calibration.baseline import PolynomialCalibration
from backend.control.drift_correction import DriftEstimator, DriftParams, TrackedSample
from backend.control.gaze_cursor import GazeCursor
from backend.control.safety import SafetySupervisor
from backend.runtime.registry import Devices
from backend.types import DEFAULT_WORK_VOLUME, BinocularSample, GripperState, PupilObs, Vec3
from sim.participant import HeadPose, NoiseParams, ParticipantParams, SimParticipant, project_pupils
from tests.control.test_gaze_cursor import _exact_calibration

HEAD_SHIFT = Vec3(0.05, 0.0, -0.03)  # 0.5 mm right, 0.3 mm down [cm]
TARGETS = (Vec3(-8.0, 30.0, 15.0), Vec3(10.0, 35.0, 20.0), Vec3(0.0, 28.0, 8.0))


def _calibration(params: ParticipantParams) -> PolynomialCalibration:
    return dataclasses.replace(_exact_calibration(params), residual_sd_cm=np.full(3, 0.8))


@pytest.fixture
def params() -> ParticipantParams:
    return ParticipantParams.sample(3, noise=NoiseParams.zero())


def _rig(sim_devices: Devices, params: ParticipantParams, drift_on: bool):  # type: ignore[no-untyped-def]
    world = sim_devices.sim_world
    assert world is not None
    world.participant = SimParticipant(params, 3)
    supervisor = SafetySupervisor(DEFAULT_WORK_VOLUME, max_sd_cm=3.0, max_speed_cm_s=10.0, watchdog_s=0.5)
    model = _calibration(params)
    drift = DriftEstimator(model) if drift_on else None
    cursor = GazeCursor(model, supervisor, sim_devices.arm, drift=drift)
    errors: list[float] = []

    def run(seconds: float, truth: Vec3 | None = None) -> None:
        """Step; with ``truth``, keep the error of each per-sample estimate against it."""
        for _ in range(int(seconds * 100)):
            world.advance_to(world.clock.now() + 0.01)
            for s in sim_devices.gaze.poll():
                cursor.on_sample(s)
                g = cursor.snapshot().gaze if truth is not None else None
                if g is not None and truth is not None and g.t_s == s.t_s:
                    errors.append(g.xyz_cm.distance_to(truth))
            cursor.tick(world.clock.now())

    def fixation_error(target: Vec3) -> float:
        """The median error of a 1.5 s look at ``target`` (the last second of it)."""
        world.attend(target)
        run(0.5)
        errors.clear()
        run(1.0, target)
        return float(np.median(errors))

    def grasp_at(target: Vec3) -> None:
        """Fixate ``target``, let the arm arrive, look at the gripper, wink it closed."""
        world.attend(target)
        run(6.0)
        assert not sim_devices.arm.state().moving
        world.attend("marker")
        run(1.5)
        world.participant.schedule_wink("right", world.clock.now() + 0.05, 0.4)
        run(1.5)
        assert sim_devices.arm.state().gripper is GripperState.CLOSED
        world.participant.schedule_wink("left", world.clock.now() + 0.05, 0.4)  # open again
        run(1.5)

    return world, cursor, run, fixation_error, grasp_at


def _drift_events(cursor: GazeCursor) -> list[str]:
    return [e.detail for e in cursor.snapshot().events if e.kind == "drift"]


def test_after_a_confirmed_grasp_fixation_errors_fall_back(sim_devices: Devices, params) -> None:  # type: ignore[no-untyped-def]
    world, cursor, run, fixation_error, grasp_at = _rig(sim_devices, params, drift_on=True)
    before = [fixation_error(t) for t in TARGETS]
    assert max(before) < 0.5  # calibrated: the exact fit
    world.participant.set_head_offset(HEAD_SHIFT)
    drifted = [fixation_error(t) for t in TARGETS]
    assert min(drifted) > 1.5, drifted  # 0.5 mm of head drift: 2-3 cm everywhere
    grasp_at(Vec3(-5.0, 30.0, 12.0))
    learnt = [d for d in _drift_events(cursor) if d.startswith("pupil shift")]
    assert learnt, "\n".join(f"{e.t_s:.2f} {e.kind} {e.detail}" for e in cursor.snapshot().events)
    assert "from a confirmed grasp" in learnt[0] and " cm at the gaze point" in learnt[0]
    after = [fixation_error(t) for t in TARGETS]
    # One grasp takes it half the way (blend 0.5); a second takes it most of the rest.
    assert all(a < 0.6 * d for a, d in zip(after, drifted, strict=True)), (drifted, after)
    grasp_at(Vec3(6.0, 34.0, 16.0))
    again = [fixation_error(t) for t in TARGETS]
    # Blend 0.5: a quarter of the shift is left after two grasps.
    assert all(a < 0.4 * d for a, d in zip(again, drifted, strict=True)), (drifted, again)
    state = cursor.snapshot().drift
    assert state.on and state.updates >= 2 and state.updated_t_s is not None
    assert 1.0 < state.correction_cm < 4.0
    assert 3.0 < float(np.hypot(*state.offset_px)) < 8.0  # about 5 px for 0.5 mm


def test_with_the_correction_off_the_errors_stay(sim_devices: Devices, params) -> None:  # type: ignore[no-untyped-def]
    world, cursor, run, fixation_error, grasp_at = _rig(sim_devices, params, drift_on=False)
    world.participant.set_head_offset(HEAD_SHIFT)
    drifted = [fixation_error(t) for t in TARGETS]
    grasp_at(Vec3(-5.0, 30.0, 12.0))
    after = [fixation_error(t) for t in TARGETS]
    assert min(after) > 0.8 * min(drifted), (drifted, after)
    assert _drift_events(cursor) == []
    state = cursor.snapshot().drift
    assert not state.on and state.updated_t_s is None


def test_pursuit_of_the_moving_gripper_corrects_the_drift(sim_devices: Devices, params) -> None:  # type: ignore[no-untyped-def]
    world, cursor, run, fixation_error, _grasp = _rig(sim_devices, params, drift_on=True)
    world.participant.set_head_offset(HEAD_SHIFT)
    drifted = [fixation_error(t) for t in TARGETS]
    for target in (Vec3(15.0, 38.0, 25.0), Vec3(-15.0, 24.0, 6.0), Vec3(12.0, 30.0, 10.0)):
        world.attend(target)
        run(0.6)  # the dwell fires: the arm sets off
        world.attend("marker")  # and the participant watches it go
        run(5.0)
    learnt = [d for d in _drift_events(cursor) if "pursuit" in d]
    assert learnt, [(e.t_s, e.kind, e.detail) for e in cursor.snapshot().events]
    after = [fixation_error(t) for t in TARGETS]
    assert all(a < 0.6 * d for a, d in zip(after, drifted, strict=True)), (drifted, after)


def test_ambiguous_moments_change_nothing(sim_devices: Devices, params) -> None:  # type: ignore[no-untyped-def]
    world, cursor, run, fixation_error, _grasp = _rig(sim_devices, params, drift_on=True)
    assert cursor.drift is not None
    world.participant.set_head_offset(HEAD_SHIFT)
    # The arm still moving: a wink closes the gripper on the way, while the eye is on the gripper.
    world.attend(Vec3(15.0, 38.0, 28.0))
    run(0.6)
    world.attend("marker")
    run(0.3)
    assert sim_devices.arm.state().moving
    world.participant.schedule_wink("right", world.clock.now() + 0.02, 0.3)
    run(0.6)
    # Eyes left on the target while the arm moves there: not pursuit.
    world.attend(Vec3(15.0, 38.0, 28.0))
    run(6.0)
    assert not sim_devices.arm.state().moving
    world.participant.schedule_wink("left", world.clock.now() + 0.05, 0.4)  # open again
    run(1.5)
    # At the arrived gripper, but the participant looks 12 cm away (outside the volume: refused,
    # so the arm stays) when winking it closed: off target.
    world.attend(Vec3(27.0, 38.0, 28.0))
    run(1.5)
    world.participant.schedule_wink("right", world.clock.now() + 0.05, 0.4)
    run(1.5)
    events = _drift_events(cursor)
    assert any("had not arrived" in e for e in events), events
    assert any("outside its uncertainty" in e for e in events), events
    assert not any(e.startswith("pupil shift") for e in events), events
    assert cursor.drift.offset_px == (0.0, 0.0) and cursor.drift.updated_t_s is None


def _window(params: ParticipantParams, head: HeadPose, target: Vec3, n: int, t0: float) -> list[TrackedSample]:
    left, right = project_pupils(params, head, target)
    out = []
    for i in range(n):
        s = BinocularSample(t0 + i / 120.0, PupilObs(left.x_px, left.y_px, True), PupilObs(right.x_px, right.y_px, True))
        out.append(TrackedSample(s.t_s, s, None, target, False))
    return out


def _with_gaze(estimator: DriftEstimator, window: list[TrackedSample]) -> list[TrackedSample]:
    return [dataclasses.replace(s, gaze=estimator.predict_one(s.sample)) for s in window]


def test_the_correction_never_exceeds_its_bound(params) -> None:  # type: ignore[no-untyped-def]
    """A head moved by 1.5 mm (about 16 px) with a wide target: each update is at most half the
    way, and the total is clipped at max_shift_px."""
    model = _calibration(params)
    estimator = DriftEstimator(model, DriftParams(max_shift_px=6.0, target_sd_cm=5.0))
    p = HeadPose.default(params).position_cm
    moved = HeadPose(Vec3(p.x + 0.15, p.y, p.z - 0.05))
    target = Vec3(0.0, 30.0, 12.0)
    results = []
    for k in range(5):
        window = _with_gaze(estimator, _window(params, moved, target, 40, 10.0 * k))
        results.append(estimator.from_grasp(window, 10.0 * k + 1.0))
    norms = [float(np.hypot(*r.offset_px)) for r in results if hasattr(r, "offset_px")]
    assert norms and max(norms) <= 6.0 + 1e-9
    assert norms[-1] == pytest.approx(6.0)
    assert any(getattr(r, "bounded", False) for r in results)


def test_a_window_with_a_blink_or_too_few_samples_is_not_learnt(params) -> None:  # type: ignore[no-untyped-def]
    estimator = DriftEstimator(_calibration(params))
    target = Vec3(0.0, 30.0, 12.0)
    window = _with_gaze(estimator, _window(params, HeadPose.default(params), target, 40, 0.0))
    lost = [dataclasses.replace(s, sample=dataclasses.replace(s.sample, left=PupilObs(0.0, 0.0, False))) for s in window[10:22]]
    blink = estimator.from_grasp([*window[:10], *lost, *window[22:]], 1.0)  # 0.1 s without a pupil
    short = estimator.from_grasp(window[:10], 1.0)
    moving = estimator.from_grasp([dataclasses.replace(s, arm_moving=True) for s in window], 1.0)
    assert [getattr(r, "code", None) for r in (blink, short, moving)] == ["blink", "too_few", "arm_moving"]
    assert estimator.offset_px == (0.0, 0.0)
