"""Kinematics of the bionic eye's 3-RRR spherical parallel mechanism (SPM), paper 002 sec. 2.3.

The paper gives only the form of the kinematics (eq. 1, ``theta_dot = J(alpha1, alpha2, beta1,
beta2, eta, phi) omega``) and cites the classic 3-RRR SPM of Gosselin and Bonev for it (its ref.
[30]); everything below is derived from first principles and checked in
``tests/tracking/test_spm.py``.

Geometry
--------
All joint axes pass through the rotation centre O (the camera's centre). Frames:

- the *base* frame is the eye's base frame of ``backend.types``: x is the line of sight at the
  home pose, z up, y = z cross x (to the eye's left);
- the *platform* frame is fixed to the camera; its orientation in the base frame is
  ``R = Rz(pan) @ Ry(tilt) @ Rx(roll)`` (``rotation``), all zero = home, looking along +x.

The mechanism's symmetry axis is the line of sight. Every joint axis points *backwards*, into the
half-space behind the sphere-centre plane (x < 0), as the paper's structural requirement (2)
asks: nothing but the eyeball should cross that plane. With ``psi_i = 120 deg * i`` (i = 0, 1, 2,
measured in the y-z plane from +y towards +z):

- base (actuated) joint axes, half-cone ``beta1`` about -x::

      u_i = -cos(beta1) x + sin(beta1) (cos(psi_i) y + sin(psi_i) z)

- platform joint axes, half-cone ``beta2`` about the platform's -x, twisted by ``eta`` (the
  paper's initial torsion angle between platform and base)::

      v_i = R v0_i,   v0_i = -cos(beta2) x + sin(beta2) (cos(psi_i + eta) y + sin(psi_i + eta) z)

- intermediate joint axes: the proximal link (arc ``alpha1``) turns about ``u_i`` by the motor
  angle ``theta_i``, carrying the intermediate axis::

      w_i(theta_i) = cos(alpha1) u_i + sin(alpha1) (cos(theta_i) p_i + sin(theta_i) q_i)

  with (p_i, q_i, u_i) a right-handed orthonormal triad; p_i is chosen so that theta_i = 0 at the
  home pose (``inverse_kinematics(params, I) == (0, 0, 0)``), so the motor angles are offsets
  from home.
- closure of each leg (the distal link is an arc ``alpha2``): ``w_i . v_i = cos(alpha2)``.

Inverse kinematics: for a given R each leg's constraint is ``a cos(theta) + b sin(theta) = c``
with ``a = sin(alpha1) p.v``, ``b = sin(alpha1) q.v``, ``c = cos(alpha2) - cos(alpha1) u.v``, so
``theta = atan2(b, a) -/+ acos(c / hypot(a, b))``. The branch is the *working mode*: the sign of
``(u_i x w_i) . v_i`` (the diagonal of B below), fixed per leg by ``SpmParameters.working_mode``;
with sign s the solution is ``theta = atan2(b, a) - s acos(c / hypot(a, b))``.

Velocity (eq. 1): differentiating the closure with ``w_dot = theta_dot u x w`` and
``v_dot = omega x v`` (omega in the base frame, ``R_dot R^T = [omega]x``) gives::

    B theta_dot = A omega,  A = rows (w_i x v_i)^T,  B = diag((u_i x w_i) . v_i)
    theta_dot = J omega,    J = B^-1 A                                   (eq. 1)

det(A) = 0 is a parallel (platform) singularity: the platform gains a freedom with the motors
locked; det(B) = 0 a serial one: a leg is stretched or folded (u, w, v coplanar) at the edge of
its reach. ``singularity_measures`` reports both, normalised to [0, 1] (1 = isotropic).

Default parameters (``SpmParameters()``): the paper states no values, so the defaults are the
Agile Eye of Gosselin, St-Pierre and Gagne (IEEE Robotics & Automation Magazine, 1996), the
archetypal camera-orienting 3-RRR SPM: alpha1 = alpha2 = 90 deg, the three motor axes mutually
orthogonal and so are the three platform axes (beta1 = beta2 = atan(sqrt 2) = 54.7356 deg), the
platform triad a 120-degree permutation of the base triad at home (eta = 120 deg). At home the
Jacobian is orthogonal (isotropic: every measure 1). The orientation workspace: pan and tilt within +/-40 deg,
roll within +/-20 deg, singularity-free with a wide margin (tested).

Refusals: ``inverse_kinematics`` raises ``backend.errors.SafetyRefusal`` (never returns None)
when the orientation cannot be assembled, is at a serial singularity, or (unless
``check_workspace=False``) lies outside ``in_workspace``; ``forward_kinematics`` raises it when
Newton does not converge in the seed's working mode. ``clamp_to_workspace`` never raises.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.errors import SafetyRefusal
from backend.types import EyeAngles

FloatArray = NDArray[np.float64]

AGILE_EYE_HALF_CONE_DEG = math.degrees(math.atan(math.sqrt(2.0)))
"""54.7356 deg: the half-cone angle of three mutually orthogonal axes about their symmetry axis."""

_LEG_AZIMUTH_RAD = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)
_REACH_EPS = 1e-12


@dataclass(frozen=True, slots=True)
class SpmParameters:
    """Structural parameters of the 3-RRR SPM (paper 002 sec. 2.3) and its orientation workspace.

    ``alpha1_deg``/``alpha2_deg``: arc angles of the proximal (lower) and distal (upper) links.
    ``beta1_deg``: half-cone angle of the base (motor) axes, ``beta2_deg``: of the platform axes.
    (The paper's text names them both ways round; here 1 = base, 2 = platform, as its eq. 1
    discussion reads.) ``eta_deg``: the initial torsion of the platform's joint pattern relative
    to the base's. ``working_mode``: per leg, the sign of ``(u_i x w_i) . v_i`` (the IK branch).

    The workspace is the box |pan| <= pan_limit, |tilt| <= tilt_limit, |roll| <= roll_limit
    intersected with ``singularity_measures(...).worst >= min_conditioning``.
    """

    alpha1_deg: float = 90.0
    alpha2_deg: float = 90.0
    beta1_deg: float = AGILE_EYE_HALF_CONE_DEG
    beta2_deg: float = AGILE_EYE_HALF_CONE_DEG
    eta_deg: float = 120.0
    working_mode: tuple[int, int, int] = (1, 1, 1)
    pan_limit_deg: float = 40.0
    tilt_limit_deg: float = 40.0
    roll_limit_deg: float = 20.0
    min_conditioning: float = 0.1

    def __post_init__(self) -> None:
        for name in ("alpha1_deg", "alpha2_deg", "beta1_deg", "beta2_deg"):
            value = getattr(self, name)
            if not (0.0 < value < 180.0):
                raise ValueError(f"SpmParameters.{name} must lie in (0, 180) degrees, got {value!r}")
        if len(self.working_mode) != 3 or any(m not in (1, -1) for m in self.working_mode):
            raise ValueError(
                f"SpmParameters.working_mode must be three signs (+1/-1), got {self.working_mode!r}"
            )
        for name in ("pan_limit_deg", "tilt_limit_deg", "roll_limit_deg"):
            value = getattr(self, name)
            if not (0.0 < value < 180.0):
                raise ValueError(f"SpmParameters.{name} must lie in (0, 180) degrees, got {value!r}")
        if not (0.0 <= self.min_conditioning < 1.0):
            raise ValueError(
                f"SpmParameters.min_conditioning must lie in [0, 1), got {self.min_conditioning!r}"
            )

    @property
    def limits_rad(self) -> EyeAngles:
        """The workspace box's half-widths (pan, tilt, roll) in radians."""
        return EyeAngles(
            math.radians(self.pan_limit_deg),
            math.radians(self.tilt_limit_deg),
            math.radians(self.roll_limit_deg),
        )


DEFAULT_SPM = SpmParameters()


@dataclass(frozen=True, slots=True)
class SingularityMeasures:
    """How far a pose is from the SPM's singularities; every measure is in [0, 1], 1 = isotropic.

    ``parallel``: inverse condition number of A with its rows normalised (0 at det(A) = 0).
    ``serial``: min_i |B_ii| / (sin alpha1 sin alpha2) (0 at det(B) = 0, a leg stretched/folded).
    ``jacobian``: inverse condition number of J = B^-1 A (how evenly motor speed maps to eye speed).
    ``det_a``, ``det_b``: the raw determinants (the signs give the assembly and working modes).
    """

    parallel: float
    serial: float
    jacobian: float
    det_a: float
    det_b: float

    @property
    def worst(self) -> float:
        """The smaller of the parallel and serial measures: what the workspace check thresholds."""
        return min(self.parallel, self.serial)


@dataclass(frozen=True)
class _Geometry:
    u: FloatArray  # (3, 3) rows u_i, base frame
    p: FloatArray  # (3, 3) rows p_i (theta_i = 0 direction), base frame
    q: FloatArray  # (3, 3) rows q_i = u_i x p_i
    v0: FloatArray  # (3, 3) rows v_i at home, platform frame
    ca1: float
    sa1: float
    ca2: float
    sa2: float
    mode: FloatArray  # (3,) working-mode signs


def _cone_axis(half_cone_rad: float, azimuth_rad: float) -> FloatArray:
    return np.array(
        [
            -math.cos(half_cone_rad),
            math.sin(half_cone_rad) * math.cos(azimuth_rad),
            math.sin(half_cone_rad) * math.sin(azimuth_rad),
        ]
    )


def _solve_legs(g: _Geometry, v: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per leg: the motor angle on the working-mode branch, hypot(a, b) and c (NaN if unreachable)."""
    a = g.sa1 * np.einsum("ij,ij->i", g.p, v)
    b = g.sa1 * np.einsum("ij,ij->i", g.q, v)
    c = g.ca2 - g.ca1 * np.einsum("ij,ij->i", g.u, v)
    r = np.hypot(a, b)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = c / r
    reachable = (r > _REACH_EPS) & (np.abs(ratio) <= 1.0 + 1e-12)
    delta = np.arccos(np.clip(np.where(reachable, ratio, 0.0), -1.0, 1.0))
    theta = np.arctan2(b, a) - g.mode * delta
    theta = np.where(reachable, theta, np.nan)
    return _wrap(theta), r, c


def _wrap(angle: FloatArray) -> FloatArray:
    return np.asarray((angle + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


@lru_cache(maxsize=64)
def _geometry(params: SpmParameters) -> _Geometry:
    a1, a2 = math.radians(params.alpha1_deg), math.radians(params.alpha2_deg)
    b1, b2 = math.radians(params.beta1_deg), math.radians(params.beta2_deg)
    eta = math.radians(params.eta_deg)
    u = np.array([_cone_axis(b1, psi) for psi in _LEG_AZIMUTH_RAD])
    v0 = np.array([_cone_axis(b2, psi + eta) for psi in _LEG_AZIMUTH_RAD])
    x = np.array([1.0, 0.0, 0.0])
    p_raw = x - (u @ x)[:, None] * u  # beta1 in (0, 180) so u is never parallel to x
    p_raw /= np.linalg.norm(p_raw, axis=1, keepdims=True)
    q_raw = np.cross(u, p_raw)
    raw = _Geometry(
        u=u,
        p=p_raw,
        q=q_raw,
        v0=v0,
        ca1=math.cos(a1),
        sa1=math.sin(a1),
        ca2=math.cos(a2),
        sa2=math.sin(a2),
        mode=np.array(params.working_mode, dtype=np.float64),
    )
    theta_home, _, _ = _solve_legs(raw, v0)
    if not np.all(np.isfinite(theta_home)):
        raise ValueError(
            f"SpmParameters {params!r} do not assemble at the home orientation (a leg cannot reach its "
            "platform joint); check the link angles alpha1/alpha2 against the cone angles beta1/beta2 and eta"
        )
    ct, st = np.cos(theta_home)[:, None], np.sin(theta_home)[:, None]
    p = ct * p_raw + st * q_raw
    q = np.cross(u, p)
    return _Geometry(u=u, p=p, q=q, v0=v0, ca1=raw.ca1, sa1=raw.sa1, ca2=raw.ca2, sa2=raw.sa2, mode=raw.mode)


# -- orientation convention (backend.types) ------------------------------------------------


def rotation(angles: EyeAngles | tuple[float, float, float]) -> FloatArray:
    """The camera's orientation in the base frame: R = Rz(pan) @ Ry(tilt) @ Rx(roll) (paper eq. 13)."""
    pan, tilt, roll = (float(a) for a in angles)
    cz, sz = math.cos(pan), math.sin(pan)
    cy, sy = math.cos(tilt), math.sin(tilt)
    cx, sx = math.cos(roll), math.sin(roll)
    return np.array(
        [
            [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
            [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
            [-sy, cy * sx, cy * cx],
        ]
    )


def angles_of(rot: ArrayLike) -> EyeAngles:
    """Inverse of ``rotation``: (pan, tilt, roll) with tilt in [-pi/2, pi/2] (roll = 0 at gimbal lock)."""
    m = np.asarray(rot, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f"a rotation matrix must be 3 x 3, got shape {m.shape}")
    tilt = math.asin(max(-1.0, min(1.0, -m[2, 0])))
    if math.hypot(m[0, 0], m[1, 0]) < 1e-12:  # gimbal lock: pan and roll share one axis
        return EyeAngles(math.atan2(-m[0, 1], m[1, 1]), tilt, 0.0)
    return EyeAngles(math.atan2(m[1, 0], m[0, 0]), tilt, math.atan2(m[2, 1], m[2, 2]))


def rotation_about(axis_angle: ArrayLike) -> FloatArray:
    """exp([phi]x): the rotation by |phi| about phi/|phi| (Rodrigues)."""
    phi = np.asarray(axis_angle, dtype=np.float64).reshape(3)
    angle = float(np.linalg.norm(phi))
    if angle < 1e-15:
        return np.eye(3)
    k = phi / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


# -- kinematics ----------------------------------------------------------------------------


def _as_rotation(rot: ArrayLike) -> FloatArray:
    m = np.asarray(rot, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError(f"a rotation matrix must be a finite 3 x 3 array, got shape {m.shape}")
    if np.abs(m @ m.T - np.eye(3)).max() > 1e-6 or np.linalg.det(m) < 0.0:
        raise ValueError(
            "the matrix given as the eye's orientation is not a rotation (R R^T != I or det < 0)"
        )
    return m


def _platform_axes(g: _Geometry, rot: FloatArray) -> FloatArray:
    return np.asarray(g.v0 @ rot.T, dtype=np.float64)  # rows v_i = R v0_i


def _intermediate_axes(g: _Geometry, theta: FloatArray) -> FloatArray:
    ct, st = np.cos(theta)[:, None], np.sin(theta)[:, None]
    return np.asarray(g.ca1 * g.u + g.sa1 * (ct * g.p + st * g.q), dtype=np.float64)


def _a_b(g: _Geometry, w: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    a = np.cross(w, v)
    b = np.einsum("ij,ij->i", np.cross(g.u, w), v)
    return a, b


def intermediate_axes(params: SpmParameters, theta_rad: ArrayLike) -> FloatArray:
    """The three intermediate joint axes w_i (rows, base frame) for the motor angles (for drawing)."""
    return _intermediate_axes(_geometry(params), np.asarray(theta_rad, dtype=np.float64).reshape(3))


def joint_axes(params: SpmParameters, rot: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """The base axes u_i and the platform axes v_i = R v0_i (rows, base frame) at orientation R."""
    g = _geometry(params)
    return g.u.copy(), _platform_axes(g, _as_rotation(rot))


def inverse_kinematics(
    params: SpmParameters, rot: ArrayLike, *, check_workspace: bool = True
) -> tuple[float, float, float]:
    """The motor angles (theta1, theta2, theta3) [rad, offsets from home] that give orientation R.

    Closed form per leg on the working-mode branch (module docstring). Raises ``SafetyRefusal``
    (never returns None) if a leg cannot reach (no real solution) or sits at a serial singularity,
    and, with ``check_workspace`` (the default), if R is outside ``in_workspace``.
    """
    m = _as_rotation(rot)
    g = _geometry(params)
    v = _platform_axes(g, m)
    theta, _, _ = _solve_legs(g, v)
    angles = angles_of(m)
    if not np.all(np.isfinite(theta)):
        legs = [i + 1 for i in range(3) if not math.isfinite(float(theta[i]))]
        raise SafetyRefusal(
            f"the eye cannot reach orientation {_fmt(angles)}: leg(s) {legs} of the SPM cannot close; "
            "command an orientation inside the workspace (clamp_to_workspace)"
        )
    if check_workspace:
        reason = _outside_reason(params, angles, m, theta)
        if reason:
            raise SafetyRefusal(
                f"eye orientation {_fmt(angles)} is outside the SPM's workspace ({reason}); "
                "use clamp_to_workspace first"
            )
    return (float(theta[0]), float(theta[1]), float(theta[2]))


def forward_kinematics(
    params: SpmParameters,
    theta_rad: ArrayLike,
    seed_rot: ArrayLike | None = None,
    *,
    tol: float = 1e-12,
    max_iter: int = 50,
) -> FloatArray:
    """The orientation R reached with motor angles theta, by Newton from ``seed_rot`` (default home).

    Newton on the three closure constraints f_i(R) = w_i . R v0_i - cos(alpha2), with R updated as
    exp([delta]x) R; df/ddelta = -A, so delta = A^-1 f. Converges to the assembly nearest the
    seed: pass the previous pose. Raises ``SafetyRefusal`` if it does not converge (a singular
    pose or motor angles that do not close the mechanism), or lands in another working mode.
    """
    g = _geometry(params)
    theta = np.asarray(theta_rad, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(theta)):
        raise ValueError(f"motor angles must be finite, got {theta.tolist()}")
    m = np.eye(3) if seed_rot is None else _as_rotation(seed_rot).copy()
    w = _intermediate_axes(g, theta)
    converged = False
    for _ in range(max_iter):
        v = _platform_axes(g, m)
        f = np.einsum("ij,ij->i", w, v) - g.ca2
        if float(np.abs(f).max()) < tol:
            converged = True
            break
        a = np.cross(w, v)
        try:
            delta = np.linalg.solve(a, f)
        except np.linalg.LinAlgError:
            break
        step = float(np.linalg.norm(delta))
        if step > 0.3:  # damp big steps far from the solution
            delta *= 0.3 / step
        m = rotation_about(delta) @ m
    if not converged:
        raise SafetyRefusal(
            f"the SPM's forward kinematics did not converge for motor angles {np.round(theta, 4).tolist()} rad "
            "(a singular pose, or angles that do not close the mechanism near the seed); stop the eye"
        )
    u_m, s_m, vt_m = np.linalg.svd(m)  # re-orthonormalise away accumulated rounding
    m = u_m @ vt_m
    _, bdiag = _a_b(g, w, _platform_axes(g, m))
    if np.any(np.sign(bdiag) != g.mode):
        raise SafetyRefusal(
            f"the SPM's forward kinematics for motor angles {np.round(theta, 4).tolist()} rad landed in another "
            "working mode (a leg crossed a serial singularity); stop the eye"
        )
    return np.asarray(m, dtype=np.float64)


def jacobian(params: SpmParameters, rot: ArrayLike, theta_rad: ArrayLike | None = None) -> FloatArray:
    """J of eq. 1: theta_dot = J omega, omega the camera's angular velocity in the base frame [rad/s].

    J = B^-1 A with A = rows (w_i x v_i)^T and B = diag((u_i x w_i) . v_i). ``theta_rad`` defaults
    to the inverse kinematics of R. Raises ``SafetyRefusal`` at a serial singularity (B singular).
    """
    g = _geometry(params)
    m = _as_rotation(rot)
    theta = (
        np.asarray(inverse_kinematics(params, m, check_workspace=False))
        if theta_rad is None
        else np.asarray(theta_rad, dtype=np.float64).reshape(3)
    )
    a, b = _a_b(g, _intermediate_axes(g, theta), _platform_axes(g, m))
    if float(np.abs(b).min()) < 1e-12:
        raise SafetyRefusal("the SPM is at a serial singularity (det B = 0): the Jacobian is undefined")
    return np.asarray(a / b[:, None], dtype=np.float64)


def singularity_measures(
    params: SpmParameters, rot: ArrayLike, theta_rad: ArrayLike | None = None
) -> SingularityMeasures:
    """The distances of pose R (motor angles by IK unless given) from parallel and serial singularities.

    An orientation no leg can reach reports all measures 0 (it is past the serial boundary).
    """
    g = _geometry(params)
    m = _as_rotation(rot)
    if theta_rad is None:
        theta, _, _ = _solve_legs(g, _platform_axes(g, m))
        if not np.all(np.isfinite(theta)):
            return SingularityMeasures(0.0, 0.0, 0.0, 0.0, 0.0)
    else:
        theta = np.asarray(theta_rad, dtype=np.float64).reshape(3)
    return _measures(g, theta, m)


def _measures(g: _Geometry, theta: FloatArray, m: FloatArray) -> SingularityMeasures:
    a, b = _a_b(g, _intermediate_axes(g, theta), _platform_axes(g, m))
    sv_a = np.linalg.svd(a / g.sa2, compute_uv=False)
    parallel = float(sv_a[-1] / sv_a[0]) if sv_a[0] > 0 else 0.0
    serial = float(np.abs(b).min() / (g.sa1 * g.sa2))
    if float(np.abs(b).min()) > 1e-15:
        sv_j = np.linalg.svd(a / b[:, None], compute_uv=False)
        jac = float(sv_j[-1] / sv_j[0]) if sv_j[0] > 0 else 0.0
    else:
        jac = 0.0
    return SingularityMeasures(
        parallel=parallel,
        serial=min(serial, 1.0),
        jacobian=jac,
        det_a=float(np.linalg.det(a)),
        det_b=float(np.prod(b)),
    )


def _within_limits(params: SpmParameters, angles: EyeAngles) -> str:
    lim = params.limits_rad
    for name, value, limit in zip(("pan", "tilt", "roll"), angles, lim, strict=True):
        if abs(value) > limit + 1e-12:
            return f"|{name}| {math.degrees(abs(value)):.1f} deg > {math.degrees(limit):.1f} deg"
    return ""


def _outside_reason(params: SpmParameters, angles: EyeAngles, m: FloatArray, theta: FloatArray) -> str:
    reason = _within_limits(params, angles)
    if reason:
        return reason
    measures = _measures(_geometry(params), theta, m)
    if measures.worst < params.min_conditioning:
        return (
            f"too close to a singularity: parallel {measures.parallel:.3f}, serial {measures.serial:.3f} "
            f"< {params.min_conditioning}"
        )
    return ""


def in_workspace(params: SpmParameters, angles: EyeAngles | tuple[float, float, float]) -> bool:
    """True if the orientation is within the angle limits, reachable and well-conditioned."""
    ang = EyeAngles(*(float(a) for a in angles))
    if not all(math.isfinite(a) for a in ang) or _within_limits(params, ang):
        return False
    g = _geometry(params)
    m = rotation(ang)
    theta, _, _ = _solve_legs(g, _platform_axes(g, m))
    if not np.all(np.isfinite(theta)):
        return False
    return _measures(g, theta, m).worst >= params.min_conditioning


def clamp_to_workspace(
    params: SpmParameters, angles: EyeAngles | tuple[float, float, float], *, iterations: int = 30
) -> EyeAngles:
    """The orientation nearest ``angles`` in the workspace: clipped to the limits, then (only if that is
    still badly conditioned) pulled back towards home along the straight line in angle space by
    bisection. NaN angles are treated as 0 (home)."""
    lim = params.limits_rad
    clipped = EyeAngles(
        *(
            0.0 if not math.isfinite(float(a)) else max(-limit, min(limit, float(a)))
            for a, limit in zip(angles, lim, strict=True)
        )
    )
    if in_workspace(params, clipped):
        return clipped
    lo, hi = 0.0, 1.0  # home (0) is in the workspace for any assembling parameters checked in tests
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if in_workspace(params, EyeAngles(*(mid * a for a in clipped))):
            lo = mid
        else:
            hi = mid
    return EyeAngles(*(lo * a for a in clipped))


def _fmt(angles: EyeAngles) -> str:
    return "(pan {:.1f}, tilt {:.1f}, roll {:.1f}) deg".format(*(math.degrees(a) for a in angles))
