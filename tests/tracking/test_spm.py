"""The bionic eye's 3-RRR SPM kinematics (paper 002 sec. 2.3, eq. 1)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from backend.errors import SafetyRefusal
from backend.tracking.spm import (
    DEFAULT_SPM,
    SpmParameters,
    angles_of,
    clamp_to_workspace,
    forward_kinematics,
    in_workspace,
    intermediate_axes,
    inverse_kinematics,
    jacobian,
    joint_axes,
    rotation,
    rotation_about,
    singularity_measures,
)
from backend.types import EyeAngles

P = DEFAULT_SPM


def _grid(n_pan: int = 9, n_tilt: int = 9, n_roll: int = 5, params: SpmParameters = P) -> list[EyeAngles]:
    lim = params.limits_rad
    return [
        EyeAngles(float(a), float(b), float(c))
        for a in np.linspace(-lim.pan_rad, lim.pan_rad, n_pan)
        for b in np.linspace(-lim.tilt_rad, lim.tilt_rad, n_tilt)
        for c in np.linspace(-lim.roll_rad, lim.roll_rad, n_roll)
    ]


def _rz(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def _ry(a: float) -> np.ndarray:
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _rx(a: float) -> np.ndarray:
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


# -- the orientation convention of backend.types ---------------------------------------------


def test_rotation_is_rz_ry_rx_and_zero_looks_along_x() -> None:
    np.testing.assert_allclose(rotation(EyeAngles(0, 0, 0)), np.eye(3))
    pan, tilt, roll = 0.3, -0.2, 0.1
    np.testing.assert_allclose(rotation((pan, tilt, roll)), _rz(pan) @ _ry(tilt) @ _rx(roll), atol=1e-15)
    # positive pan turns the line of sight (+x) towards +y (left), about the vertical z-axis
    sight = rotation((0.2, 0.0, 0.0)) @ np.array([1.0, 0, 0])
    assert sight[1] > 0 and abs(sight[2]) < 1e-15


def test_angles_of_inverts_rotation() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        a = EyeAngles(rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3))
        np.testing.assert_allclose(angles_of(rotation(a)), a, atol=1e-9)
    # gimbal lock: the rotation is still reproduced
    r = rotation((0.4, math.pi / 2, 0.1))
    np.testing.assert_allclose(rotation(angles_of(r)), r, atol=1e-9)


def test_rotation_about_is_rodrigues() -> None:
    np.testing.assert_allclose(rotation_about([0, 0, 0.7]), _rz(0.7), atol=1e-15)
    np.testing.assert_allclose(rotation_about([0.5, 0, 0]), _rx(0.5), atol=1e-15)


# -- geometry -------------------------------------------------------------------------------


def test_default_is_the_agile_eye_isotropic_at_home() -> None:
    u, v = joint_axes(P, np.eye(3))
    w = intermediate_axes(P, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(u @ u.T, np.eye(3), atol=1e-12)  # motor axes mutually orthogonal
    np.testing.assert_allclose(v @ v.T, np.eye(3), atol=1e-12)  # so are the platform axes
    for i in range(3):  # each leg's u, w, v an orthonormal triad: alpha1 = alpha2 = 90 deg
        assert abs(u[i] @ w[i]) < 1e-12 and abs(w[i] @ v[i]) < 1e-12
    # every joint axis points behind the sphere-centre plane (paper 002's structural requirement 2)
    assert np.all(u[:, 0] < 0) and np.all(v[:, 0] < 0) and np.all(w[:, 0] < 0)
    assert inverse_kinematics(P, np.eye(3)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    m = singularity_measures(P, np.eye(3))
    assert (
        m.parallel == pytest.approx(1.0)
        and m.serial == pytest.approx(1.0)
        and m.jacobian == pytest.approx(1.0)
    )
    j = jacobian(P, np.eye(3))
    np.testing.assert_allclose(j @ j.T, np.eye(3), atol=1e-12)


def test_closure_holds_at_the_ik_solution() -> None:
    for params in (P, SpmParameters(alpha1_deg=75, alpha2_deg=80, beta1_deg=50, beta2_deg=60)):
        for ang in _grid(5, 5, 3, params):
            r = rotation(ang)
            theta = inverse_kinematics(params, r, check_workspace=False)
            w = intermediate_axes(params, theta)
            u, v = joint_axes(params, r)
            np.testing.assert_allclose(
                np.einsum("ij,ij->i", w, v), math.cos(math.radians(params.alpha2_deg)), atol=1e-12
            )
            np.testing.assert_allclose(
                np.einsum("ij,ij->i", u, w), math.cos(math.radians(params.alpha1_deg)), atol=1e-12
            )
            # the working mode: sign of (u_i x w_i) . v_i
            np.testing.assert_array_equal(
                np.sign(np.einsum("ij,ij->i", np.cross(u, w), v)), params.working_mode
            )


# -- round trips ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "params",
    [P, SpmParameters(alpha1_deg=75, alpha2_deg=80, beta1_deg=50, beta2_deg=60)],
    ids=["agile-eye", "general"],
)
def test_fk_of_ik_round_trips_over_the_workspace(params: SpmParameters) -> None:
    for ang in _grid(params=params):
        r = rotation(ang)
        theta = inverse_kinematics(params, r, check_workspace=False)
        np.testing.assert_allclose(forward_kinematics(params, theta), r, atol=1e-9)  # seeded at home
        near = rotation(EyeAngles(ang.pan_rad + 0.02, ang.tilt_rad - 0.02, ang.roll_rad + 0.01))
        np.testing.assert_allclose(forward_kinematics(params, theta, near), r, atol=1e-9)


def test_ik_of_fk_round_trips_over_motor_angles() -> None:
    for theta in itertools.product(np.linspace(-0.4, 0.4, 7), repeat=3):
        r = forward_kinematics(P, theta)
        np.testing.assert_allclose(inverse_kinematics(P, r, check_workspace=False), theta, atol=1e-9)


def test_fk_tracks_a_trajectory_from_the_previous_pose() -> None:
    seed = np.eye(3)
    for t in np.linspace(0, 2 * math.pi, 60):
        ang = EyeAngles(0.6 * math.sin(t), 0.6 * math.sin(2 * t), 0.3 * math.cos(t))
        theta = inverse_kinematics(P, rotation(ang))
        seed = forward_kinematics(P, theta, seed)
        np.testing.assert_allclose(angles_of(seed), ang, atol=1e-9)


def test_fk_refuses_motor_angles_that_leave_the_working_mode() -> None:
    with pytest.raises(SafetyRefusal, match="working mode|did not converge"):
        forward_kinematics(P, (3.0, 0.0, 0.0))


# -- eq. 1: the Jacobian ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "params",
    [P, SpmParameters(alpha1_deg=75, alpha2_deg=80, beta1_deg=50, beta2_deg=60)],
    ids=["agile-eye", "general"],
)
def test_jacobian_matches_finite_differences_of_ik(params: SpmParameters) -> None:
    h = 1e-6
    rng = np.random.default_rng(7)
    for ang in _grid(3, 3, 3, params):
        r = rotation(ang)
        theta = np.array(inverse_kinematics(params, r, check_workspace=False))
        j = jacobian(params, r, theta)
        np.testing.assert_allclose(j, jacobian(params, r), atol=1e-12)  # theta defaults to IK
        for _ in range(3):
            omega = rng.normal(size=3)  # base-frame angular velocity: R(t) = exp([omega t]x) R
            plus = np.array(inverse_kinematics(params, rotation_about(h * omega) @ r, check_workspace=False))
            minus = np.array(
                inverse_kinematics(params, rotation_about(-h * omega) @ r, check_workspace=False)
            )
            np.testing.assert_allclose((plus - minus) / (2 * h), j @ omega, atol=1e-6)


def test_jacobian_inverse_matches_finite_differences_of_fk() -> None:
    h = 1e-6
    r = rotation((0.3, -0.25, 0.1))
    theta = np.array(inverse_kinematics(P, r))
    j = jacobian(P, r, theta)
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        rp, rm = forward_kinematics(P, theta + d, r), forward_kinematics(P, theta - d, r)
        dr = (rp - rm) / (2 * h) @ r.T  # [omega]x per unit motor angle
        omega = np.array([dr[2, 1], dr[0, 2], dr[1, 0]])
        np.testing.assert_allclose(omega, np.linalg.solve(j, d / h), atol=1e-6)


# -- singularities and the workspace --------------------------------------------------------


def test_default_workspace_is_singularity_free() -> None:
    signs = set()
    worst = 1.0
    for ang in _grid(17, 17, 9):
        assert in_workspace(P, ang), ang
        m = singularity_measures(P, rotation(ang))
        worst = min(worst, m.worst)
        signs.add((np.sign(m.det_a), np.sign(m.det_b)))
    assert len(signs) == 1  # neither determinant changes sign: no singularity crossed
    assert worst > 2 * P.min_conditioning  # with margin (0.238 at the box's corners)


def test_serial_singularity_detected() -> None:
    u, v = joint_axes(P, np.eye(3))
    # turn the platform so that leg 1's platform axis lines up with its motor axis (v_1 = u_1): the
    # leg's two links then fold onto one great circle and its motor angle is undetermined (det B = 0)
    axis = np.cross(v[0], u[0])
    angle = math.acos(float(v[0] @ u[0]))
    axis *= angle / np.linalg.norm(axis)
    serial = [singularity_measures(P, rotation_about(s * axis)).serial for s in (0.0, 0.5, 0.9, 0.99)]
    assert serial == sorted(serial, reverse=True) and serial[-1] < 0.05
    r = rotation_about(axis)
    np.testing.assert_allclose(r @ joint_axes(P, np.eye(3))[1][0], u[0], atol=1e-12)
    assert singularity_measures(P, r).serial < 1e-6
    with pytest.raises(SafetyRefusal):
        inverse_kinematics(P, r, check_workspace=False)
    assert not in_workspace(P, angles_of(r))


def test_parallel_singularity_detected() -> None:
    # For the Agile Eye in this working mode the platform singularities coincide with serial ones
    # (parallel <= ~0.35 serial everywhere), so use a general SPM: det A changes sign under pure
    # tilt near 87 deg while every leg is still well inside its reach.
    params = SpmParameters(alpha1_deg=75, alpha2_deg=80, beta1_deg=50, beta2_deg=60, tilt_limit_deg=179.0)
    tilts = np.radians(np.linspace(60, 92, 321))
    det_a = [singularity_measures(params, rotation((0, t, 0))).det_a for t in tilts]
    k = int(np.flatnonzero(np.diff(np.sign(det_a)))[0])
    lo, hi = tilts[k], tilts[k + 1]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        d = singularity_measures(params, rotation((0, mid, 0))).det_a
        lo, hi = (mid, hi) if np.sign(d) == np.sign(det_a[0]) else (lo, mid)
    m = singularity_measures(params, rotation((0, lo, 0)))
    assert abs(m.det_a) < 1e-9 and m.parallel < 1e-8 and m.jacobian < 1e-8
    assert m.serial > 0.2  # a platform singularity, not a leg at the edge of its reach
    assert not in_workspace(params, (0, lo, 0))
    with pytest.raises(SafetyRefusal, match="singularity"):
        inverse_kinematics(params, rotation((0, lo, 0)))


def test_ik_refuses_outside_the_workspace() -> None:
    with pytest.raises(SafetyRefusal, match="tilt"):
        inverse_kinematics(P, rotation((0.0, math.radians(45), 0.0)))
    theta = inverse_kinematics(P, rotation((0.0, math.radians(45), 0.0)), check_workspace=False)
    assert all(math.isfinite(t) for t in theta)
    assert not in_workspace(P, (0.0, math.radians(45), 0.0))
    assert not in_workspace(P, (math.nan, 0.0, 0.0))


def test_clamp_to_workspace() -> None:
    inside = EyeAngles(0.2, -0.3, 0.1)
    assert clamp_to_workspace(P, inside) == inside
    lim = P.limits_rad
    assert clamp_to_workspace(P, (2.0, -2.0, 1.0)) == pytest.approx(
        (lim.pan_rad, -lim.tilt_rad, lim.roll_rad)
    )
    assert clamp_to_workspace(P, (math.nan, 0.1, 0.0)) == (0.0, 0.1, 0.0)
    # with a box that reaches the platform singularity, the clamp pulls back to a conditioned pose
    wide = SpmParameters(tilt_limit_deg=179.0, min_conditioning=0.2)
    c = clamp_to_workspace(wide, (0.0, math.radians(100), 0.0))
    assert in_workspace(wide, c) and 0.5 < c.tilt_rad < math.radians(100)
    assert singularity_measures(wide, rotation(c)).worst == pytest.approx(0.2, abs=1e-3)


def test_parameters_are_validated() -> None:
    with pytest.raises(ValueError, match="alpha1"):
        SpmParameters(alpha1_deg=0.0)
    with pytest.raises(ValueError, match="working_mode"):
        SpmParameters(working_mode=(1, 0, 1))
    with pytest.raises(ValueError, match="min_conditioning"):
        SpmParameters(min_conditioning=1.5)
    with pytest.raises(ValueError, match="assemble"):
        inverse_kinematics(SpmParameters(alpha1_deg=10, alpha2_deg=10, beta1_deg=80, beta2_deg=80), np.eye(3))
    with pytest.raises(ValueError, match="rotation"):
        inverse_kinematics(P, np.diag([1.0, 1.0, -1.0]))
