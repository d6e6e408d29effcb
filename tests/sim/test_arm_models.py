"""The simulated arm: both MuJoCo models (our builtin WidowX-class MJCF, the Menagerie WidowX 250 s)
stepped under noise, the IK over the work volume, straight-line moves under the speed limit,
stop, gripper, objects, model loading and fallback.

Everything runs in simulated time and is deterministic (seeded noise, no wall clock). The
Menagerie cases run when an offline copy exists (``../shared/menagerie`` next to the repository,
or ``MENAGERIE_ROOT``); they are skipped elsewhere.
"""

from __future__ import annotations

import logging
import math
import os
import pathlib

import mujoco
import numpy as np
import pytest

from backend.errors import DeviceError, InputDataError
from backend.types import GripperState, Vec3, WorkVolume
from sim.arm_model import (
    DEFAULT_OBJECTS,
    MENAGERIE_ROBOT,
    ArmModel,
    TableObject,
    load_arm_model,
    menagerie_available_offline,
)
from sim.arm_sim import MAX_SPEED_CM_S, ArmSim

REPO = pathlib.Path(__file__).resolve().parents[2]


def _menagerie_root() -> pathlib.Path | None:
    for candidate in (os.environ.get("MENAGERIE_ROOT"), REPO.parent / "shared" / "menagerie"):
        if candidate and (pathlib.Path(candidate) / MENAGERIE_ROBOT).is_dir():
            return pathlib.Path(candidate)
    return None


MENAGERIE_ROOT = _menagerie_root()
SOURCES = [
    "builtin",
    pytest.param(
        "menagerie",
        marks=pytest.mark.skipif(
            MENAGERIE_ROOT is None, reason="no offline Menagerie copy (../shared/menagerie)"
        ),
    ),
]

_MODELS: dict[tuple[str, bool], ArmModel] = {}


def _model(source: str, monkeypatch: pytest.MonkeyPatch, with_objects: bool = False) -> ArmModel:
    """Compile once per source; the Menagerie one with MENAGERIE_ROOT pointing at the offline copy."""
    if source == "menagerie":
        assert MENAGERIE_ROOT is not None
        monkeypatch.setenv("MENAGERIE_ROOT", str(MENAGERIE_ROOT))
    key = (source, with_objects)
    if key not in _MODELS:
        _MODELS[key] = load_arm_model(source, objects=None if with_objects else ())  # type: ignore[arg-type]
        assert _MODELS[key].source == source
    return _MODELS[key]


def _run_until_still(sim: ArmSim, limit_s: float = 20.0) -> None:
    end = sim.time_s + limit_s
    while sim.moving and sim.time_s < end:
        sim.step(10)
    assert not sim.moving, "the arm did not come to rest"


def _corners_and_centre(v: WorkVolume) -> list[Vec3]:
    lo, hi = v.min_cm, v.max_cm
    return [Vec3(x, y, z) for x in (lo.x, hi.x) for y in (lo.y, hi.y) for z in (lo.z, hi.z)] + [v.centre_cm]


# --- the models themselves ---------------------------------------------------------------


def test_builtin_model_matches_the_published_wx250_home_pose(monkeypatch: pytest.MonkeyPatch) -> None:
    """At zero joint angles the marker is where Trossen's product-of-exponentials M puts ee_gripper."""
    arm = _model("builtin", monkeypatch)
    data = mujoco.MjData(arm.model)
    mujoco.mj_forward(arm.model, data)
    # M = [0.458325, 0, 0.36065] m in the arm frame; the arm faces +y in our world.
    np.testing.assert_allclose(data.site_xpos[arm.marker_site_id], [0.0, 0.458325, 0.36065], atol=1e-9)
    assert arm.arm_joint_names == ("waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate")
    assert arm.model.opt.timestep == pytest.approx(0.002)
    assert arm.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


@pytest.mark.parametrize("source", SOURCES)
def test_model_steps_under_random_control_noise_without_warnings(
    source: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    arm = _model(source, monkeypatch, with_objects=True)
    m = arm.model
    sim = ArmSim(arm)  # a posed, settled starting state
    d = sim.data
    rng = np.random.default_rng(7)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    home = d.ctrl.copy()
    for step in range(4000):
        if step % 50 == 0:  # a new random target every 0.1 s, around home and across the gripper
            d.ctrl[:] = np.clip(home + rng.normal(0.0, 0.3, m.nu), lo, hi)
            d.ctrl[arm.gripper_actuator_id] = rng.uniform(
                lo[arm.gripper_actuator_id], hi[arm.gripper_actuator_id]
            )
        mujoco.mj_step(m, d)
    warnings = {mujoco.mjtWarning(i).name: int(d.warning[i].number) for i in range(len(d.warning))}
    assert all(n == 0 for n in warnings.values()), warnings
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))


@pytest.mark.parametrize("source", SOURCES)
def test_jacobian_matches_finite_differences(source: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The IK's mj_jacSite columns over the arm joints agree with differentiated forward kinematics."""
    sim = ArmSim(_model(source, monkeypatch))
    ik = sim.ik
    q = np.array(sim.joint_positions()) + 0.1
    p0, _ = ik.forward_m(q)
    jacp = np.zeros((3, sim.model.nv))
    mujoco.mj_jacSite(sim.model, ik._data, jacp, None, sim.arm.marker_site_id)
    analytic = jacp[:, list(sim.arm.arm_dof_adr)]
    eps = 1e-6
    numeric = np.zeros_like(analytic)
    for i in range(len(q)):
        dq = np.zeros_like(q)
        dq[i] = eps
        numeric[:, i] = (ik.forward_m(q + dq)[0] - ik.forward_m(q - dq)[0]) / (2 * eps)
    np.testing.assert_allclose(analytic, numeric, atol=1e-7)


# --- IK and motion -------------------------------------------------------------------------


@pytest.mark.parametrize("source", SOURCES)
def test_ik_reaches_every_corner_and_the_centre_of_the_reach_volume(
    source: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    sim = ArmSim(_model(source, monkeypatch))
    lo, hi = sim.ik.lower_rad, sim.ik.upper_rad
    for p in _corners_and_centre(sim.reach_volume):
        sent = sim.set_goal(p, max_speed_cm_s=MAX_SPEED_CM_S)
        assert sent.xyz_cm == p
        _run_until_still(sim)
        sim.advance(0.5)  # settle
        err = sim.marker_xyz_cm().distance_to(p)
        assert err < 0.5, f"{source}: marker {sim.marker_xyz_cm()} is {err:.2f} cm from {p}"
        q = np.array(sim.joint_positions())
        assert np.all(q >= lo - 0.02) and np.all(q <= hi + 0.02), f"joint limits at {p}: {q}"
    assert sum(sim.warning_counts().values()) == 0


def test_builtin_reach_volume_is_the_default_work_volume(monkeypatch: pytest.MonkeyPatch) -> None:
    from backend.types import DEFAULT_WORK_VOLUME

    assert ArmSim(_model("builtin", monkeypatch)).reach_volume == DEFAULT_WORK_VOLUME


LINES = [
    (Vec3(-15.0, 25.0, 8.0), Vec3(15.0, 35.0, 25.0)),
    (Vec3(10.0, 38.0, 28.0), Vec3(-12.0, 22.0, 4.0)),
    (Vec3(-20.0, 20.0, 3.0), Vec3(-20.0, 20.0, 30.0)),
    (Vec3(0.0, 25.0, 3.0), Vec3(0.0, 40.0, 3.0)),
]


@pytest.mark.parametrize("source", SOURCES)
@pytest.mark.parametrize("speed_cm_s", [2.0, 5.0, 20.0])
def test_straight_line_moves_stay_on_the_line_and_under_the_speed_limit(
    source: str, speed_cm_s: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    arm = _model(source, monkeypatch)
    # Slow moves on one line (they take long); it starts away from joint limits, see the report on
    # breakaway at limits in sim/arm_sim.py (setpoint_speed_cm_s).
    lines = LINES if speed_cm_s >= 5.0 else LINES[:1]
    for a, b in lines:
        sim = ArmSim(arm)
        sim.set_goal(a, max_speed_cm_s=MAX_SPEED_CM_S)
        _run_until_still(sim)
        start = np.array(sim.marker_xyz_cm())
        u = (np.array(b) - start) / np.linalg.norm(np.array(b) - start)
        sent = sim.set_goal(b, max_speed_cm_s=speed_cm_s)
        assert sent.max_speed_cm_s == speed_cm_s
        peak = deviation = 0.0
        while sim.moving:
            sim.step(1)
            peak = max(peak, sim.ee_speed_cm_s())
            d = np.array(sim.marker_xyz_cm()) - start
            deviation = max(deviation, float(np.linalg.norm(d - (d @ u) * u)))
        assert peak <= speed_cm_s, f"{source} {a}->{b}: {peak:.3f} cm/s over the {speed_cm_s} cm/s limit"
        assert peak > 0.5 * speed_cm_s, "the move should use a fair part of its speed allowance"
        assert deviation < 0.5, f"{source} {a}->{b}: {deviation:.2f} cm off the straight line"
        assert sim.marker_xyz_cm().distance_to(b) < 0.5


@pytest.mark.parametrize("source", SOURCES)
def test_a_new_goal_mid_move_turns_without_overspeed(source: str, monkeypatch: pytest.MonkeyPatch) -> None:
    sim = ArmSim(_model(source, monkeypatch))
    sim.set_goal(Vec3(-15.0, 25.0, 10.0), max_speed_cm_s=MAX_SPEED_CM_S)
    _run_until_still(sim)
    sim.set_goal(Vec3(15.0, 35.0, 25.0), max_speed_cm_s=10.0)
    peak = 0.0
    for _ in range(500):
        sim.step(1)
        peak = max(peak, sim.ee_speed_cm_s())
    sim.set_goal(Vec3(-5.0, 38.0, 5.0), max_speed_cm_s=10.0)
    while sim.moving:
        sim.step(1)
        peak = max(peak, sim.ee_speed_cm_s())
    assert peak <= 10.0
    assert sim.marker_xyz_cm().distance_to(Vec3(-5.0, 38.0, 5.0)) < 0.5


def test_commands_are_clamped_to_the_reach_volume_and_the_device_speed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    sim = ArmSim(_model("builtin", monkeypatch))
    sent = sim.set_goal(Vec3(50.0, 0.0, -10.0), max_speed_cm_s=100.0)
    assert sent.xyz_cm == sim.reach_volume.clamp(Vec3(50.0, 0.0, -10.0))
    assert sent.max_speed_cm_s == MAX_SPEED_CM_S
    with pytest.raises(InputDataError):
        sim.set_goal(Vec3(math.nan, 30.0, 10.0))
    with pytest.raises(InputDataError):
        sim.set_goal(Vec3(0.0, 30.0, 10.0), max_speed_cm_s=0.0)


@pytest.mark.parametrize("source", SOURCES)
def test_stop_freezes_the_arm_where_it_is_and_holds(source: str, monkeypatch: pytest.MonkeyPatch) -> None:
    sim = ArmSim(_model(source, monkeypatch))
    sim.set_goal(Vec3(15.0, 38.0, 8.0), max_speed_cm_s=MAX_SPEED_CM_S)
    sim.advance(0.6)  # mid-move, at full speed
    assert sim.ee_speed_cm_s() > 15.0
    at_stop = sim.marker_xyz_cm()
    sim.stop()
    assert sim.stopped
    sim.advance(0.5)
    settled = sim.marker_xyz_cm()
    assert settled.distance_to(at_stop) < 1.0, "stopping from 20 cm/s should coast well under 1 cm"
    assert not sim.moving
    for _ in range(6):
        sim.advance(0.5)
        assert sim.ee_speed_cm_s() < 0.05
        assert sim.marker_xyz_cm().distance_to(settled) < 0.1, "a stopped arm must hold still"
    assert sim.goal_xyz_cm().distance_to(at_stop) < 1e-9
    sim.set_goal(Vec3(0.0, 30.0, 15.0))
    assert not sim.stopped


@pytest.mark.parametrize("source", SOURCES)
def test_gripper_closes_and_opens(source: str, monkeypatch: pytest.MonkeyPatch) -> None:
    sim = ArmSim(_model(source, monkeypatch))
    assert sim.gripper_state() is GripperState.OPEN
    assert sim.gripper_opening_cm() == pytest.approx(7.4, abs=0.05)
    sim.set_gripper(True)
    sim.advance(0.05)
    assert sim.gripper_state() is GripperState.MOVING
    sim.advance(1.0)
    assert sim.gripper_state() is GripperState.CLOSED
    assert sim.gripper_opening_cm() == pytest.approx(3.0, abs=0.25)  # the Menagerie's fingers touch at 3.1
    sim.set_goal(sim.marker_xyz_cm(), gripper_closed=False)
    sim.advance(1.0)
    assert sim.gripper_state() is GripperState.OPEN
    assert sim.gripper_opening_cm() == pytest.approx(7.4, abs=0.2)


# --- objects -------------------------------------------------------------------------------


@pytest.mark.parametrize("source", SOURCES)
def test_objects_rest_on_the_table_without_drifting(source: str, monkeypatch: pytest.MonkeyPatch) -> None:
    sim = ArmSim(_model(source, monkeypatch, with_objects=True))
    start = sim.object_positions_cm()
    assert set(start) == {o.name for o in DEFAULT_OBJECTS}
    sim.advance(3.0)
    end = sim.object_positions_cm()
    for o in DEFAULT_OBJECTS:
        assert end[o.name].distance_to(start[o.name]) < 0.1, f"{o.name} drifted"
        assert end[o.name].z == pytest.approx(o.size_cm.z / 2, abs=0.05), (
            f"{o.name} is not resting on the table"
        )
        assert sim.reach_volume.contains(Vec3(end[o.name].x, end[o.name].y, sim.reach_volume.min_cm.z))
    assert sum(sim.warning_counts().values()) == 0


def test_the_object_list_can_be_chosen(monkeypatch: pytest.MonkeyPatch) -> None:
    objs = (
        TableObject("mug", Vec3(5.0, 30.0, 4.0), Vec3(6.0, 6.0, 8.0), (0.9, 0.9, 0.9, 1.0), "cylinder", 0.2),
        TableObject("ball", Vec3(-8.0, 25.0, 2.0), Vec3(4.0, 4.0, 4.0), (1.0, 0.5, 0.0, 1.0), "sphere", 0.05),
    )
    sim = ArmSim(load_arm_model("builtin", objects=objs))
    sim.advance(1.0)
    pos = sim.object_positions_cm()
    assert pos["mug"].distance_to(Vec3(5.0, 30.0, 4.0)) < 0.1
    assert pos["ball"].distance_to(Vec3(-8.0, 25.0, 2.0)) < 0.1
    assert ArmSim(load_arm_model("builtin", objects=())).object_positions_cm() == {}


@pytest.mark.parametrize(
    "bad",
    [
        TableObject("sunk", Vec3(0.0, 30.0, 0.5), Vec3(3.0, 3.0, 3.0)),
        TableObject("flat", Vec3(0.0, 30.0, 1.5), Vec3(0.0, 3.0, 3.0)),
        TableObject("no spaces", Vec3(0.0, 30.0, 1.5)),
    ],
)
def test_bad_objects_are_refused_with_a_reason(bad: TableObject) -> None:
    with pytest.raises(InputDataError):
        load_arm_model("builtin", objects=(bad,))


def test_duplicate_object_names_are_refused() -> None:
    cube = TableObject("cube", Vec3(0.0, 30.0, 1.5))
    with pytest.raises(InputDataError, match="twice"):
        load_arm_model("builtin", objects=(cube, cube))


# --- loading, fallback, view ---------------------------------------------------------------


def test_auto_falls_back_to_builtin_with_a_warning_when_menagerie_is_not_available_offline(
    monkeypatch: pytest.MonkeyPatch, tmp_path: pathlib.Path, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.delenv("MENAGERIE_ROOT", raising=False)
    monkeypatch.setenv("MENAGERIE_CACHE_DIR", str(tmp_path / "cache"))  # empty: nothing cached
    assert not menagerie_available_offline()
    with caplog.at_level(logging.WARNING, logger="sim.arm_model"):
        arm = load_arm_model("auto", objects=())
    assert arm.source == "builtin"
    assert any("builtin" in r.getMessage() for r in caplog.records)


def test_menagerie_source_raises_device_error_when_it_is_missing(
    monkeypatch: pytest.MonkeyPatch, tmp_path: pathlib.Path
) -> None:
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))  # a root without the robot: fails without network
    with pytest.raises(DeviceError, match="MENAGERIE_ROOT"):
        load_arm_model("menagerie", objects=())


@pytest.mark.skipif(MENAGERIE_ROOT is None, reason="no offline Menagerie copy (../shared/menagerie)")
def test_auto_uses_menagerie_when_it_is_available_offline(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MENAGERIE_ROOT", str(MENAGERIE_ROOT))
    arm = load_arm_model("auto", objects=())
    assert arm.source == "menagerie"
    assert len(arm.arm_joint_names) == 6


@pytest.mark.parametrize("source", SOURCES)
def test_view_geoms_follow_the_arm(source: str, monkeypatch: pytest.MonkeyPatch) -> None:
    sim = ArmSim(_model(source, monkeypatch, with_objects=True))
    before = {g.name: g for g in sim.geoms_for_view()}
    assert before and all(g.type in ("box", "capsule", "cylinder", "sphere", "mesh") for g in before.values())
    for g in before.values():
        assert all(math.isfinite(v) for v in g.pos_cm)
        assert abs(np.linalg.norm(g.quat_wxyz) - 1.0) < 1e-9
        if g.type == "mesh":
            assert g.mesh_vertices_cm is not None and g.mesh_faces is not None
            assert g.mesh_faces.max() < len(g.mesh_vertices_cm)
    sim.set_goal(Vec3(15.0, 35.0, 10.0), max_speed_cm_s=MAX_SPEED_CM_S)
    sim.advance(1.0)
    after = {g.name: g for g in sim.geoms_for_view()}
    moved = [n for n in before if before[n].pos_cm.distance_to(after[n].pos_cm) > 1.0]
    assert moved, "the arm's geoms should move with the arm"
    with_objects = sim.geoms_for_view(include_objects=True)
    assert {o.name for o in DEFAULT_OBJECTS} <= {g.name for g in with_objects}


def test_simulation_is_deterministic(monkeypatch: pytest.MonkeyPatch) -> None:
    arm = _model("builtin", monkeypatch, with_objects=True)

    def run() -> tuple[float, ...]:
        sim = ArmSim(arm)
        sim.set_goal(Vec3(10.0, 30.0, 10.0), gripper_closed=True, max_speed_cm_s=10.0)
        sim.advance(1.5)
        return sim.joint_positions() + tuple(sim.marker_xyz_cm())

    assert run() == run()


def test_stepping_in_batches_equals_stepping_one_by_one(monkeypatch: pytest.MonkeyPatch) -> None:
    arm = _model("builtin", monkeypatch)

    def run(batch: int) -> tuple[float, ...]:
        sim = ArmSim(arm)
        sim.set_goal(Vec3(-10.0, 35.0, 20.0), max_speed_cm_s=20.0)
        for _ in range(600 // batch):
            sim.step(batch)
        return sim.joint_positions()

    assert run(1) == run(6) == run(600)
