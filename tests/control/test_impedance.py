"""Cartesian impedance control (paper 001 eqs. 1-4) and quintic paths.

The pure parts (orientation error, task inertia, double diagonalisation against eq. 4,
null-space projector, torque clamping, quintic boundary conditions) on arrays; the controller
on the real MuJoCo Panda (builtin model; the Menagerie one where an offline copy exists):
Jacobian against finite differences, convergence to a target, stability and torque limits
under the unmodelled forearm load, the posture task. Simulated time, deterministic.
"""

from __future__ import annotations

import math
import os
import pathlib

import mujoco
import numpy as np
import pytest

from backend.control.impedance import (
    ArmSnapshot,
    CartesianImpedance,
    CartesianTarget,
    ImpedanceGains,
    damping_double_diagonalisation,
    damping_factorisation,
    nullspace_projector_t,
    orientation_error,
    task_inertia,
)
from backend.control.quintic import (
    PEAK_ACCEL_FACTOR,
    PEAK_SPEED_FACTOR,
    QuinticPath,
    quintic_rest_to_rest,
    rest_to_rest_duration_s,
)
from sim.panda_model import (
    HOME_CUFF_M,
    MENAGERIE_ROBOT,
    PandaModels,
    cuff_jacobian,
    cuff_pose,
    load_panda,
)
from sim.panda_sim import PandaSim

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


def _random_spd(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + n * np.eye(n))


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def _snapshot(sim: PandaSim) -> ArmSnapshot:
    """The controller's inputs at the plant's current state, from the load-free model."""
    cm, cd = sim.control.model, sim.cdata
    cd.qpos[sim.control.qpos_adr] = sim.data.qpos[sim.plant.qpos_adr]
    cd.qvel[sim.control.dof_adr] = sim.data.qvel[sim.plant.dof_adr]
    mujoco.mj_forward(cm, cd)
    mass = np.zeros((cm.nv, cm.nv))
    mujoco.mj_fullM(cm, cd, mass)
    dof = sim.control.dof_adr
    return ArmSnapshot(
        q=cd.qpos[sim.control.qpos_adr].copy(),
        qd=cd.qvel[dof].copy(),
        x_m=cd.site_xpos[sim.control.cuff_site_id].copy(),
        rot=cd.site_xmat[sim.control.cuff_site_id].reshape(3, 3).copy(),
        jac=cuff_jacobian(sim.control, cd),
        mass=mass[np.ix_(dof, dof)],
        bias_nm=cd.qfrc_bias[dof].copy(),
    )


# --- quintic paths ------------------------------------------------------------------------------


def test_rest_to_rest_quintic_starts_and_ends_at_rest() -> None:
    p0, p1, T = np.array([0.4, 0.05, 0.25]), np.array([0.55, -0.2, 0.1]), 1.7
    for t, want in ((0.0, p0), (T, p1), (-1.0, p0), (T + 1.0, p1)):
        p, v, a = quintic_rest_to_rest(p0, p1, T, t)
        np.testing.assert_allclose(p, want, atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
        np.testing.assert_allclose(a, 0.0, atol=1e-12)
    p, v, _ = quintic_rest_to_rest(p0, p1, T, T / 2)
    np.testing.assert_allclose(p, (p0 + p1) / 2, atol=1e-12)  # symmetric profile
    d = float(np.linalg.norm(p1 - p0))
    assert np.linalg.norm(v) == pytest.approx(PEAK_SPEED_FACTOR * d / T, rel=1e-12)
    t_acc = T * (0.5 - math.sqrt(3) / 6)
    _, _, a = quintic_rest_to_rest(p0, p1, T, t_acc)
    assert np.linalg.norm(a) == pytest.approx(PEAK_ACCEL_FACTOR * d / T**2, rel=1e-9)
    ts = np.linspace(0, T, 2001)
    speeds = [np.linalg.norm(quintic_rest_to_rest(p0, p1, T, t)[1]) for t in ts]
    assert max(speeds) == pytest.approx(PEAK_SPEED_FACTOR * d / T, rel=1e-6)


def test_rest_to_rest_duration_comes_from_the_speed_limit() -> None:
    assert rest_to_rest_duration_s(0.3, 0.25) == pytest.approx(1.875 * 0.3 / 0.25)
    assert rest_to_rest_duration_s(0.0, 0.25) == pytest.approx(0.2)  # the floor
    with pytest.raises(ValueError):
        rest_to_rest_duration_s(0.1, 0.0)
    with pytest.raises(ValueError):
        quintic_rest_to_rest([0, 0, 0], [1, 0, 0], 0.0, 0.0)


def test_general_quintic_meets_its_boundary_conditions_and_derivatives() -> None:
    p0, p1 = np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.1, 0.2])
    v0, a0 = np.array([0.2, -0.1, 0.05]), np.array([1.0, 0.0, -0.5])
    path = QuinticPath.between(2.0, 1.5, p0, p1, v0, a0)
    p, v, a = path.sample(2.0)
    np.testing.assert_allclose(p, p0, atol=1e-12)
    np.testing.assert_allclose(v, v0, atol=1e-12)
    np.testing.assert_allclose(a, a0, atol=1e-12)
    p, v, a = path.sample(3.5 - 1e-12)
    np.testing.assert_allclose(p, p1, atol=1e-9)
    np.testing.assert_allclose(v, 0.0, atol=1e-9)
    np.testing.assert_allclose(a, 0.0, atol=1e-8)
    for t in (2.3, 2.9, 3.3):  # velocity and acceleration are the derivatives of position
        e = 1e-6
        np.testing.assert_allclose(
            (path.sample(t + e)[0] - path.sample(t - e)[0]) / (2 * e), path.sample(t)[1], atol=1e-7
        )
        np.testing.assert_allclose(
            (path.sample(t + e)[1] - path.sample(t - e)[1]) / (2 * e), path.sample(t)[2], atol=1e-6
        )


def test_planned_quintics_stay_under_the_speed_limit_from_rest_and_mid_motion() -> None:
    p0, p1 = np.array([0.4, 0.05, 0.25]), np.array([0.35, 0.2, 0.3])
    rest = QuinticPath.plan(0.0, p0, p1, 0.08)
    assert rest.duration_s == pytest.approx(1.875 * np.linalg.norm(p1 - p0) / 0.08)
    assert rest.peak_speed(2000) == pytest.approx(0.08, rel=1e-4)
    # Mid-motion, heading the other way at 0.06 m/s: the new path starts from that state.
    v0, a0 = np.array([0.0, -0.06, 0.0]), np.array([0.0, 0.1, 0.0])
    turn = QuinticPath.plan(1.0, p0, p1, 0.08, v0, a0)
    np.testing.assert_allclose(turn.sample(1.0)[1], v0, atol=1e-12)
    assert turn.peak_speed(4000) <= 0.08 * 1.001
    assert turn.peak_speed(4000) > 0.08 * 0.9  # and not needlessly slow


def test_plan_drops_the_initial_acceleration_when_keeping_it_would_overshoot_the_limit() -> None:
    p0 = np.array([0.45, 0.0, 0.2])
    v0, a0 = np.array([0.19, 0.0, 0.0]), np.array([0.5, 0.0, 0.0])  # near the limit and speeding up
    path = QuinticPath.plan(0.0, p0, p0 + [-0.2, 0.1, 0.0], 0.2, v0, a0)
    p, v, a = path.sample(0.0)
    np.testing.assert_allclose(p, p0, atol=1e-12)
    np.testing.assert_allclose(v, v0, atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)  # C1 start: the acceleration steps
    assert path.peak_speed(4000) <= 0.2 * 1.0002


# --- orientation error, task inertia, damping ------------------------------------------------


def test_orientation_error_is_the_rotation_vector_for_angles_up_to_nearly_pi() -> None:
    rng = np.random.default_rng(1)
    for angle in (0.0, 1e-6, 0.01, 0.5, 1.5, 2.5, 3.1):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        rot_a = _rot(rng.normal(size=3), rng.uniform(0, 3))
        rot_d = _rot(axis, angle) @ rot_a  # desired = actual turned by angle about axis (world)
        np.testing.assert_allclose(orientation_error(rot_d, rot_a), axis * angle, atol=1e-9)


def test_double_diagonalisation_damps_every_mode_with_the_ratio_zeta() -> None:
    rng = np.random.default_rng(2)
    k = np.diag([3000.0, 3000.0, 5000.0, 150.0, 150.0, 150.0])
    for _ in range(20):
        lam = _random_spd(rng, 6, rng.uniform(0.05, 2.0))
        d = damping_double_diagonalisation(k, lam, 0.7)
        np.testing.assert_allclose(d, d.T, atol=1e-9 * np.abs(d).max())
        assert np.linalg.eigvalsh(d).min() > 0.0  # symmetric positive definite
        # Generalised eigenbasis of (K, Lambda): Phi^T Lambda Phi = I, Phi^T K Phi = diag(w).
        c = np.linalg.cholesky(lam)
        w, y = np.linalg.eigh(np.linalg.solve(c, np.linalg.solve(c, k).T))
        phi = np.linalg.solve(c.T, y)
        np.testing.assert_allclose(phi.T @ lam @ phi, np.eye(6), atol=1e-9)
        np.testing.assert_allclose(phi.T @ k @ phi, np.diag(w), rtol=1e-9, atol=1e-6)
        # ... and D is diagonal there with 2 zeta sqrt(w): every mode has damping ratio 0.7.
        np.testing.assert_allclose(phi.T @ d @ phi, np.diag(2 * 0.7 * np.sqrt(w)), rtol=1e-8, atol=1e-6)


def test_double_diagonalisation_equals_eq4_when_stiffness_and_inertia_commute() -> None:
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    cases = [
        (
            np.diag([3000.0, 2000, 5000, 150, 120, 100]),
            np.diag([3.0, 4.0, 2.5, 0.2, 0.3, 0.1]),
        ),  # both diagonal
        (
            q @ np.diag([900.0, 800, 700, 60, 50, 40]) @ q.T,
            q @ np.diag([2.0, 3, 4, 0.1, 0.2, 0.3]) @ q.T,
        ),  # shared basis
    ]
    for k, lam in cases:
        np.testing.assert_allclose(k @ lam, lam @ k, atol=1e-9)
        ours = damping_double_diagonalisation(k, lam, 0.7)
        eq4 = damping_factorisation(k, lam, 0.7)
        np.testing.assert_allclose(ours, eq4, rtol=1e-9, atol=1e-9)
        # and both are 2 zeta sqrt(K Lambda) there
        s, u = np.linalg.eigh(k @ lam)
        np.testing.assert_allclose(ours, (u * (1.4 * np.sqrt(s))) @ u.T, rtol=1e-8, atol=1e-8)


def test_eq4_is_still_symmetric_positive_definite_on_the_panda_where_they_do_not_commute(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    sim = PandaSim(models=_models("builtin", 0.0, monkeypatch))
    snap = _snapshot(sim)
    lam, _, _ = task_inertia(snap.jac, np.linalg.inv(snap.mass))
    k = ImpedanceGains().stiffness()
    assert np.abs(k @ lam - lam @ k).max() > 1.0  # the Panda's Lambda is far from diagonal
    ours = damping_double_diagonalisation(k, lam, 0.7)
    eq4 = damping_factorisation(k, lam, 0.7)
    for d in (ours, eq4):
        np.testing.assert_allclose(d, d.T, atol=1e-9 * np.abs(d).max())
        assert np.linalg.eigvalsh(d).min() > 0.0
    # Close on the diagonal blocks, not equal: eq. 4 only approximates the modal damping here.
    rel = np.abs(ours - eq4).max() / np.abs(ours).max()
    assert 1e-6 < rel < 0.5


def test_controller_uses_the_reference_task_inertia_damping_and_projector(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    models = _models("builtin", 0.0, monkeypatch)
    sim = PandaSim(models=models)
    sim.data.qpos[sim.plant.qpos_adr] += np.array([0.1, -0.2, 0.15, 0.1, -0.1, 0.2, 0.3])
    sim.data.qvel[sim.plant.dof_adr] = np.array([0.2, -0.1, 0.3, 0.1, -0.2, 0.1, 0.05])
    snap = _snapshot(sim)
    ctl = CartesianImpedance(models.plant.torque_limits_nm, models.q_home)
    target = CartesianTarget(snap.x_m + [0.01, -0.02, 0.005], np.array([0.05, 0.0, -0.02]), models.home_rot)
    res = ctl.torque(snap, target)
    m_inv = np.linalg.inv(snap.mass)
    lam, _, _ = task_inertia(snap.jac, m_inv)
    np.testing.assert_allclose(res.task_inertia, lam, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.task_inertia, np.linalg.inv(snap.jac @ m_inv @ snap.jac.T), rtol=1e-8)
    d = damping_double_diagonalisation(ctl.stiffness, lam, 0.7)
    np.testing.assert_allclose(res.damping, d, rtol=1e-8, atol=1e-9)
    # tau = J^T F_c + N^T tau_0 + b, term by term (eqs. 2-3)
    e = np.concatenate([target.x_m - snap.x_m, orientation_error(target.rot, snap.rot)])
    de = np.concatenate([target.v_m_s, np.zeros(3)]) - snap.jac @ snap.qd
    f = ctl.stiffness @ e + d @ de
    np.testing.assert_allclose(res.wrench, f, rtol=1e-9, atol=1e-9)
    g = ctl.gains
    tau0 = g.k_null_nm_rad * (models.q_home - snap.q) - g.d_null_nms_rad * snap.qd
    want = snap.jac.T @ f + nullspace_projector_t(snap.jac, m_inv, lam) @ tau0 + snap.bias_nm
    np.testing.assert_allclose(res.tau_nm, want, rtol=1e-9, atol=1e-9)


def test_nullspace_torques_do_not_accelerate_the_cuff(monkeypatch: pytest.MonkeyPatch) -> None:
    sim = PandaSim(models=_models("builtin", 0.0, monkeypatch))
    snap = _snapshot(sim)
    m_inv = np.linalg.inv(snap.mass)
    lam, _, _ = task_inertia(snap.jac, m_inv)
    n_t = nullspace_projector_t(snap.jac, m_inv, lam)
    tau0 = np.random.default_rng(4).normal(size=7)
    assert np.linalg.norm(snap.jac @ m_inv @ n_t @ tau0) < 1e-9 * np.linalg.norm(tau0)
    assert np.linalg.norm(n_t @ tau0) > 1e-3 * np.linalg.norm(tau0)  # but it does something


def test_task_inertia_is_damped_and_finite_at_a_singular_pose(monkeypatch: pytest.MonkeyPatch) -> None:
    models = _models("builtin", 0.0, monkeypatch)
    data = mujoco.MjData(models.control.model)
    cuff_pose(models.control, data, np.zeros(7))  # arm straight up: singular
    jac = cuff_jacobian(models.control, data)
    mujoco.mj_forward(models.control.model, data)
    mass = np.zeros((7, 7))
    mujoco.mj_fullM(models.control.model, data, mass)
    m_inv = np.linalg.inv(mass)
    s = np.linalg.eigvalsh(jac @ m_inv @ jac.T)
    assert s[0] < 1e-6  # really singular
    lam, _, lam_eigs = task_inertia(jac, m_inv, 1e-2)
    assert np.all(np.isfinite(lam)) and lam_eigs.max() < 1e3
    # Away from the threshold it is the plain inverse.
    np.testing.assert_allclose(lam_eigs[s > 1e-2], 1 / s[s > 1e-2], rtol=1e-12)


def test_torques_are_clamped_to_the_limits_and_the_ratio_is_taken_before_clamping(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    models = _models("builtin", 0.0, monkeypatch)
    sim = PandaSim(models=models)
    snap = _snapshot(sim)
    ctl = CartesianImpedance(models.plant.torque_limits_nm, models.q_home)
    far = CartesianTarget(snap.x_m + [0.3, -0.3, 0.2], np.zeros(3), models.home_rot)  # a 47 cm jump
    res = ctl.torque(snap, far)
    lim = models.plant.torque_limits_nm
    assert res.tau_ratio_max == pytest.approx(float(np.max(np.abs(res.tau_nm) / lim)))
    assert res.tau_ratio_max > 1.0
    assert np.all(np.abs(res.tau_cmd_nm) <= lim + 1e-12)
    np.testing.assert_array_equal(res.tau_cmd_nm, np.clip(res.tau_nm, -lim, lim))


# --- on the MuJoCo Panda -----------------------------------------------------------------------


@pytest.mark.parametrize("source", SOURCES)
def test_cuff_jacobian_matches_finite_differences(source: str, monkeypatch: pytest.MonkeyPatch) -> None:
    models = _models(source, 0.0, monkeypatch)
    pm = models.control
    data = mujoco.MjData(pm.model)
    rng = np.random.default_rng(5)
    for _ in range(3):
        q = models.q_home + rng.uniform(-0.3, 0.3, 7)
        cuff_pose(pm, data, q)
        jac = cuff_jacobian(pm, data)
        eps = 1e-6
        numeric = np.zeros((6, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = eps
            xp, rp = cuff_pose(pm, data, q + dq)
            xm, rm = cuff_pose(pm, data, q - dq)
            numeric[:3, i] = (xp - xm) / (2 * eps)
            numeric[3:, i] = orientation_error(rp, rm) / (2 * eps)  # angular velocity, world frame
        np.testing.assert_allclose(jac, numeric, atol=1e-7)


@pytest.mark.parametrize("load_kg", [0.0, 1.75])
def test_controller_converges_to_a_target_within_5_mm(
    load_kg: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    sim = PandaSim(models=_models("builtin", load_kg, monkeypatch))
    sim.run_until(0.5)
    goal = np.array(HOME_CUFF_M) + [0.08, -0.06, -0.05]
    path = sim.plan_to(goal)
    sim.run_until(path.t_end_s + 0.5)
    err = float(np.linalg.norm(sim.cuff_m() - goal))
    assert err < 0.005, f"{load_kg} kg: {err * 1000:.2f} mm from the target"
    if load_kg == 0.0:
        assert err < 0.0005  # without the unmodelled load there is no static deflection
    assert float(np.linalg.norm(orientation_error(sim.models.home_rot, sim.cuff_rot()))) < 0.03
    assert sim.max_ratio <= 1.0


def test_controller_is_stable_under_the_forearm_load(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the 1.75 kg forearm the controller never models: the cuff sags by about m g / K_z, the
    joint velocities stay bounded and die out, and it still holds after a push."""
    sim = PandaSim(models=_models("builtin", 1.75, monkeypatch))
    held = sim.cuff_m()
    peak_qd = 0.0
    for _ in range(1500):
        sim.step()
        peak_qd = max(peak_qd, float(np.abs(sim.data.qvel).max()))
    assert peak_qd < 0.5
    sag = held[2] - sim.cuff_m()[2]
    k_z = ImpedanceGains().k_pos_n_m[2]
    assert sag == pytest.approx(1.75 * 9.81 / k_z, rel=0.15)  # the impedance holds the unmodelled weight
    # A 0.1 s push of 10 Nm on joint 2 and 2 Nm on joint 6, then let go.
    sim.data.qfrc_applied[sim.plant.dof_adr[[1, 5]]] = [10.0, 2.0]
    sim.run_until(sim.time_s + 0.1)
    sim.data.qfrc_applied[:] = 0.0
    speeds = []
    for _ in range(2000):
        sim.step()
        speeds.append(float(np.abs(sim.data.qvel).max()))
    assert max(speeds) < 2.0
    assert max(speeds[-200:]) < 1e-3  # settled again
    assert float(np.linalg.norm(sim.cuff_m() - held)) < 0.005
    assert sim.max_ratio <= 1.0


def test_no_torque_limit_is_violated_on_reaches_across_the_volume_under_load(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    sim = PandaSim(models=_models("builtin", 2.0, monkeypatch))  # the heavy end of the forearm range
    sim.run_until(0.3)
    for goal in ([0.58, -0.23, 0.07], [0.32, 0.23, 0.33], [0.58, 0.23, 0.33]):
        path = sim.plan_to(goal)
        while sim.time_s < path.t_end_s + 0.2:
            info = sim.step()
            assert info.tau_ratio_max <= 1.0, (
                f"torque limit exceeded at t={info.t_s:.3f} on the way to {goal}"
            )
        assert float(np.linalg.norm(sim.cuff_m() - goal)) < 0.005
    assert 0.1 < sim.max_ratio <= 1.0


def test_posture_task_moves_the_elbow_but_not_the_cuff(monkeypatch: pytest.MonkeyPatch) -> None:
    models = _models("builtin", 0.0, monkeypatch)
    sim = PandaSim(models=models)
    held = sim.cuff_m()
    q_start = sim.q
    sim.controller.q_null = models.q_home + np.array([0.4, 0.0, -0.4, 0.0, 0.0, 0.0, 0.0])  # swing the elbow
    worst = 0.0
    for _ in range(3000):
        sim.step()
        worst = max(worst, float(np.linalg.norm(sim.cuff_m() - held)))
    assert np.abs(sim.q - q_start).max() > 0.05  # the redundancy moved
    assert worst < 0.002  # the cuff barely did


def test_refreshing_the_model_every_5_steps_tracks_as_well_as_every_step(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Lambda, D_c and M^-1 at 200 Hz (the torque law at 1 kHz) give the same reach as the
    exact controller to a fraction of a millimetre, under the unmodelled forearm."""
    traces = []
    for every in (1, 5):
        sim = PandaSim(models=_models("builtin", 1.75, monkeypatch))
        sim.controller.model_update_every = every
        sim.controller.reset()
        sim.run_until(0.3)
        path = sim.plan_to(np.array(HOME_CUFF_M) + [0.15, -0.15, -0.1])
        dev = []
        while sim.time_s < path.t_end_s + 0.3:
            sim.step()
            dev.append(float(np.linalg.norm(sim.cuff_m() - sim.desired()[0])))
        traces.append((np.array(dev), sim.cuff_m(), sim.max_ratio))
    (d1, end1, r1), (d5, end5, r5) = traces
    assert abs(float(np.sqrt(np.mean(d5**2))) - float(np.sqrt(np.mean(d1**2)))) < 2e-4
    assert float(np.max(np.abs(d5 - d1))) < 5e-4
    assert float(np.linalg.norm(end5 - end1)) < 2e-4
    assert r5 <= 1.0 and abs(r5 - r1) < 0.02
