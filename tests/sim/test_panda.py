"""The torque-controlled Panda models and the ``PandaArm`` device.

Our builtin MJCF against Franka's DH parameters and Gaz et al.'s inertials (and against the
Menagerie model, where an offline copy exists), every model stepped under random torque noise
with any MuJoCo warning failing the test, the Menagerie edit (torque motors, no hand), the
forearm load on the plant only, model selection and fallback, home pose, reach volume and
allowed space, and the device's path handling. Simulated time, seeded noise, deterministic.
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
from backend.types import ArmCommand, GripperState, Vec3
from sim.panda_model import (
    FOREARM_LENGTH_M,
    HOME_CUFF_M,
    JOINT_RANGES_RAD,
    MENAGERIE_ROBOT,
    TORQUE_LIMITS_NM,
    PandaModels,
    cuff_pose,
    forearm_inertia,
    load_panda,
    menagerie_panda_available_offline,
    reach_check,
)
from sim.panda_sim import PANDA_REACH, PandaArm, PandaSim

REPO = pathlib.Path(__file__).resolve().parents[2]


def _menagerie_root() -> pathlib.Path | None:
    for candidate in (os.environ.get("MENAGERIE_ROOT"), REPO.parent / "shared" / "menagerie"):
        if candidate and (pathlib.Path(candidate) / MENAGERIE_ROBOT).is_dir():
            return pathlib.Path(candidate)
    return None


MENAGERIE_ROOT = _menagerie_root()
needs_menagerie = pytest.mark.skipif(
    MENAGERIE_ROOT is None, reason="no offline Menagerie copy (../shared/menagerie)"
)
SOURCES = ["builtin", pytest.param("menagerie", marks=needs_menagerie)]
_MODELS: dict[tuple[str, float], PandaModels] = {}


def _models(source: str, load_kg: float, monkeypatch: pytest.MonkeyPatch) -> PandaModels:
    if source == "menagerie":
        assert MENAGERIE_ROOT is not None
        monkeypatch.setenv("MENAGERIE_ROOT", str(MENAGERIE_ROOT))
    key = (source, load_kg)
    if key not in _MODELS:
        _MODELS[key] = load_panda(source, load_kg)  # type: ignore[arg-type]
        assert _MODELS[key].source == source
    return _MODELS[key]


# Franka's DH table (Craig convention): a_{i-1}, d_i, alpha_{i-1}; the flange is a fixed 8th row.
DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
    (0.0, 0.107, 0.0),
]
# Gaz et al. 2019 masses [kg], links 1-7.
GAZ_MASSES = (4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522)


def _dh_flange(q: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    for (a, d, alpha), theta in zip(DH, [*q, 0.0], strict=True):
        ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
        t = t @ np.array(
            [
                [ct, -st, 0, a],
                [st * ca, ct * ca, -sa, -sa * d],
                [st * sa, ct * sa, ca, ca * d],
                [0, 0, 0, 1],
            ]
        )
    return t


def _warnings(data: mujoco.MjData) -> dict[str, int]:
    return {mujoco.mjtWarning(i).name: int(data.warning[i].number) for i in range(len(data.warning))}


# --- the models ---------------------------------------------------------------------------------


def test_builtin_kinematics_are_franka_dh_parameters(monkeypatch: pytest.MonkeyPatch) -> None:
    """Flange pose (cuff body frame) and cuff site from MuJoCo equal an independent DH chain."""
    pm = _models("builtin", 0.0, monkeypatch).control
    data = mujoco.MjData(pm.model)
    cuff_body = pm.model.body("cuff").id
    rng = np.random.default_rng(11)
    lo, hi = np.array(JOINT_RANGES_RAD).T
    for q in [np.zeros(7), *(rng.uniform(lo, hi) for _ in range(5))]:
        x_site, _ = cuff_pose(pm, data, q)
        t = _dh_flange(q)
        np.testing.assert_allclose(data.xpos[cuff_body], t[:3, 3], atol=1e-9)
        np.testing.assert_allclose(data.xmat[cuff_body].reshape(3, 3), t[:3, :3], atol=1e-9)
        np.testing.assert_allclose(x_site, t[:3, 3] + 0.05 * t[:3, 2], atol=1e-9)
    # Franka's "ready" pose puts the flange at (0.307, 0, 0.590) m (0.487 m at the hand's TCP).
    cuff_pose(pm, data, np.array([0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4]))
    np.testing.assert_allclose(data.xpos[cuff_body], [0.307, 0.0, 0.590], atol=1e-3)


def test_builtin_model_has_the_datasheet_limits_torque_motors_and_gaz_inertials(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pm = _models("builtin", 0.0, monkeypatch).control
    m = pm.model
    assert m.opt.timestep == pytest.approx(0.001)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.nu == 7
    np.testing.assert_allclose(pm.joint_range_rad, JOINT_RANGES_RAD)
    np.testing.assert_allclose(pm.torque_limits_nm, TORQUE_LIMITS_NM)
    for i, a in enumerate(pm.actuator_ids):
        assert m.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED and m.actuator_gainprm[a, 0] == 1.0
        assert m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
        assert m.actuator_gear[a, 0] == 1.0
        np.testing.assert_allclose(m.actuator_ctrlrange[a], [-TORQUE_LIMITS_NM[i], TORQUE_LIMITS_NM[i]])
    masses = [float(m.body_mass[m.body(f"link{i}").id]) for i in range(1, 8)]
    np.testing.assert_allclose(masses, GAZ_MASSES)
    assert float(m.body_mass[m.body("cuff").id]) == pytest.approx(0.3)


@needs_menagerie
def test_menagerie_model_has_torque_motors_and_no_hand(monkeypatch: pytest.MonkeyPatch) -> None:
    models = _models("menagerie", 1.75, monkeypatch)
    for pm in (models.plant, models.control):
        m = pm.model
        assert m.nu == 7 and m.ntendon == 0 and m.neq == 0 and m.nkey == 0
        assert m.njnt == 7  # the finger joints went with the hand
        names = {m.body(i).name for i in range(m.nbody)}
        assert not names & {"hand", "left_finger", "right_finger"}
        assert "cuff" in names
        for a in pm.actuator_ids:
            assert m.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE and m.actuator_gainprm[a, 0] == 1.0
        np.testing.assert_allclose(pm.torque_limits_nm, TORQUE_LIMITS_NM)
        np.testing.assert_allclose(pm.joint_range_rad, JOINT_RANGES_RAD, atol=1e-4)
        assert m.opt.timestep == pytest.approx(0.001)


@needs_menagerie
def test_builtin_and_menagerie_models_agree_on_kinematics_and_dynamics(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Both written from the same published numbers: same cuff pose, mass matrix and bias torques."""
    a = _models("builtin", 0.0, monkeypatch).control
    b = _models("menagerie", 0.0, monkeypatch).control
    da, db = mujoco.MjData(a.model), mujoco.MjData(b.model)
    rng = np.random.default_rng(12)
    lo, hi = np.array(JOINT_RANGES_RAD).T
    for _ in range(5):
        q, qd = rng.uniform(lo, hi), rng.normal(0, 1, 7)
        for pm, d in ((a, da), (b, db)):
            d.qpos[pm.qpos_adr], d.qvel[pm.dof_adr] = q, qd
            mujoco.mj_forward(pm.model, d)
        np.testing.assert_allclose(da.site_xpos[a.cuff_site_id], db.site_xpos[b.cuff_site_id], atol=1e-6)
        ma, mb = np.zeros((7, 7)), np.zeros((7, 7))
        mujoco.mj_fullM(a.model, da, ma)
        mujoco.mj_fullM(b.model, db, mb)
        np.testing.assert_allclose(ma, mb, atol=1e-4)
        np.testing.assert_allclose(da.qfrc_bias[a.dof_adr], db.qfrc_bias[b.dof_adr], atol=1e-3)


@pytest.mark.parametrize("source", SOURCES)
def test_every_panda_model_steps_under_random_torque_noise_without_warnings(
    source: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Impedance hold with random joint torque disturbances, then raw random motor torques."""
    models = _models(source, 1.75, monkeypatch)
    sim = PandaSim(models=models)
    rng = np.random.default_rng(13)
    lim = models.plant.torque_limits_nm
    dof = models.plant.dof_adr
    for step in range(2000):
        if step % 50 == 0:
            sim.data.qfrc_applied[dof] = rng.normal(0.0, 0.15, 7) * lim
        sim.step()
    sim.data.qfrc_applied[:] = 0.0
    m, d = sim.model, sim.data
    for step in range(2000):  # no controller: the arm flails, hits its limits and the table
        if step % 50 == 0:
            d.ctrl[models.plant.actuator_ids] = rng.uniform(-lim, lim)
        mujoco.mj_step(m, d)
    assert all(n == 0 for n in _warnings(d).values()), _warnings(d)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))


def test_the_forearm_load_is_on_the_plant_only(monkeypatch: pytest.MonkeyPatch) -> None:
    models = _models("builtin", 1.75, monkeypatch)
    plant, control = models.plant.model, models.control.model
    assert models.plant.load_body_id >= 0 and models.control.load_body_id == -1
    assert float(plant.body_subtreemass[0] - control.body_subtreemass[0]) == pytest.approx(1.75)
    b = models.plant.load_body_id
    np.testing.assert_allclose(plant.body_inertia[b], forearm_inertia(1.75), rtol=1e-9)
    assert control.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    # At home the forearm lies horizontal towards the participant (+y), one end at the cuff.
    d = mujoco.MjData(plant)
    d.qpos[models.plant.qpos_adr] = models.q_home
    mujoco.mj_forward(plant, d)
    com = d.xipos[b] - d.site_xpos[models.plant.cuff_site_id]
    np.testing.assert_allclose(com, [0.0, FOREARM_LENGTH_M / 2, 0.0], atol=1e-6)
    # The plant's bias differs from the controller's by exactly the forearm's weight at the cuff.
    dc = mujoco.MjData(control)
    dc.qpos[models.control.qpos_adr] = models.q_home
    mujoco.mj_forward(control, dc)
    jacp = np.zeros((3, plant.nv))
    mujoco.mj_jac(plant, d, jacp, None, d.xipos[b], b)
    weight = jacp.T @ np.array([0.0, 0.0, 1.75 * 9.81])
    np.testing.assert_allclose(d.qfrc_bias - dc.qfrc_bias, weight, atol=1e-9)


def test_load_outside_the_range_is_refused() -> None:
    for bad in (-0.1, 3.5, math.nan):
        with pytest.raises(InputDataError, match="forearm load"):
            load_panda("builtin", bad)


def test_auto_falls_back_to_builtin_with_a_warning_when_menagerie_is_not_available_offline(
    monkeypatch: pytest.MonkeyPatch, tmp_path: pathlib.Path, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.delenv("MENAGERIE_ROOT", raising=False)
    monkeypatch.setenv("MENAGERIE_CACHE_DIR", str(tmp_path / "cache"))
    assert not menagerie_panda_available_offline()
    with caplog.at_level(logging.WARNING, logger="sim.panda_model"):
        models = load_panda("auto", 0.0)
    assert models.source == "builtin"
    assert any("builtin Panda" in r.getMessage() for r in caplog.records)


def test_menagerie_source_raises_device_error_when_it_is_missing(
    monkeypatch: pytest.MonkeyPatch, tmp_path: pathlib.Path
) -> None:
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    with pytest.raises(DeviceError, match="MENAGERIE_ROOT"):
        load_panda("menagerie", 0.0)


@needs_menagerie
def test_auto_uses_menagerie_when_it_is_available_offline(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MENAGERIE_ROOT", str(MENAGERIE_ROOT))
    assert load_panda("auto", 0.0).source == "menagerie"


# --- home, reach volume, allowed space ----------------------------------------------------------


@pytest.mark.parametrize("source", SOURCES)
def test_home_pose_puts_the_cuff_level_at_home_inside_the_reach_volume(
    source: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    models = _models(source, 0.0, monkeypatch)
    x, r = cuff_pose(models.control, mujoco.MjData(models.control.model), models.q_home)
    np.testing.assert_allclose(x, HOME_CUFF_M, atol=1e-4)
    np.testing.assert_allclose(r, np.diag([1.0, -1.0, -1.0]), atol=1e-3)
    lo, hi = models.control.joint_range_rad.T
    assert np.all(models.q_home > lo + 0.04) and np.all(models.q_home < hi - 0.04)
    assert PANDA_REACH.contains(tuple(v * 100 for v in HOME_CUFF_M))


def test_every_corner_and_the_centre_of_the_reach_volume_passes_the_reach_check(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    models = _models("builtin", 0.0, monkeypatch)
    lo, hi = PANDA_REACH.min_cm, PANDA_REACH.max_cm
    points = [Vec3(x, y, z) for x in (lo.x, hi.x) for y in (lo.y, hi.y) for z in (lo.z, hi.z)]
    for p in [*points, PANDA_REACH.centre_cm]:
        check = reach_check(models, np.array(HOME_CUFF_M), np.array(p) / 100.0)
        assert check.ok, f"{p}: {check.reason}"


@pytest.mark.parametrize(
    ("target", "why"),
    [
        ((0.05, 0.0, 0.3), "behind or beside the base"),
        ((0.22, 0.05, 0.3), "base's axis"),
        ((0.5, 0.0, 0.01), "outside z"),
        ((0.5, 0.0, 0.9), "outside z"),
        ((0.9, 0.3, 0.5), "reach from the shoulder"),
        ((0.8, 0.0, 0.3), "cannot be reached with the cuff level"),
    ],
)
def test_reach_check_refuses_points_outside_the_allowed_space(
    target: tuple[float, float, float], why: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    check = reach_check(_models("builtin", 0.0, monkeypatch), np.array(HOME_CUFF_M), np.array(target))
    assert not check.ok
    assert why in check.reason


# --- the device -----------------------------------------------------------------------------------


def _arm(monkeypatch: pytest.MonkeyPatch) -> PandaArm:
    arm = PandaArm(models=_models("builtin", 1.75, monkeypatch))
    arm.open()
    return arm


def test_arm_has_no_gripper_and_reports_absent(monkeypatch: pytest.MonkeyPatch) -> None:
    arm = _arm(monkeypatch)
    assert not arm.has_gripper
    s = arm.state()
    assert s.gripper is GripperState.ABSENT and len(s.joint_pos_rad) == 7
    sent = arm.send(ArmCommand(0.0, arm.home_xyz_cm(), True, 5.0))  # a gripper request is dropped
    assert sent.gripper_closed is None


def test_resending_the_goal_being_travelled_to_keeps_the_path(monkeypatch: pytest.MonkeyPatch) -> None:
    arm = _arm(monkeypatch)
    goal = Vec3(45.0, -5.0, 20.0)
    arm.send(ArmCommand(0.0, goal, None, 10.0))
    first = arm.sim.path
    for _ in range(20):  # a worker re-sending the newest set-point every 10 ms
        arm.advance_to(arm.clock.now() + 0.01)
        arm.send(ArmCommand(arm.clock.now(), goal, None, 10.0))
    assert arm.sim.path is first
    arm.advance_to(arm.clock.now() + 2.0)
    assert arm.state().ee_xyz_cm.distance_to(goal) < 0.5


def test_a_new_goal_mid_move_keeps_the_desired_path_smooth(monkeypatch: pytest.MonkeyPatch) -> None:
    arm = _arm(monkeypatch)
    arm.send(ArmCommand(0.0, Vec3(55.0, 15.0, 25.0), None, 20.0))
    arm.advance_to(0.4)
    before = arm.sim.path.sample(arm.sim.time_s)  # type: ignore[union-attr]
    arm.send(ArmCommand(0.4, Vec3(35.0, -15.0, 15.0), None, 20.0))
    after = arm.sim.path.sample(arm.sim.time_s)  # type: ignore[union-attr]
    for b, a in zip(before[:2], after[:2], strict=True):  # position and velocity continuous
        np.testing.assert_allclose(a, b, atol=1e-12)
    assert arm.sim.path.peak_speed(2000) <= 0.20 * 1.001  # type: ignore[union-attr]
    arm.advance_to(5.0)
    assert arm.state().ee_xyz_cm.distance_to(Vec3(35.0, -15.0, 15.0)) < 0.5
    assert arm.sim.max_ratio <= 1.0


def test_stop_holds_the_loaded_cuff_without_dropping_it(monkeypatch: pytest.MonkeyPatch) -> None:
    arm = _arm(monkeypatch)
    arm.advance_to(0.5)
    arm.send(ArmCommand(0.5, Vec3(55.0, -20.0, 10.0), None, 25.0))
    arm.advance_to(1.0)  # at full speed
    arm.stop()
    at_stop = arm.state().ee_xyz_cm
    arm.advance_to(1.3)
    held = arm.state().ee_xyz_cm
    assert held.distance_to(at_stop) < 1.0  # brakes within a centimetre at 25 cm/s
    arm.advance_to(3.3)
    s = arm.state()
    assert s.stopped and not s.moving
    assert s.ee_xyz_cm.distance_to(held) < 0.1
    assert s.ee_xyz_cm.z > at_stop.z - 0.5  # no drop under the forearm's weight


def test_panda_arm_is_deterministic(monkeypatch: pytest.MonkeyPatch) -> None:
    def run() -> tuple[float, ...]:
        arm = _arm(monkeypatch)
        arm.send(ArmCommand(0.0, Vec3(50.0, 10.0, 12.0), None, 15.0))
        arm.advance_to(0.8)
        s = arm.state()
        return s.joint_pos_rad + tuple(s.ee_xyz_cm)

    assert run() == run()
