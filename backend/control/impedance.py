"""Cartesian impedance control of a torque-controlled arm (paper 001 sec. II-B, eqs. 1-4).

Pure NumPy: every function takes the model-derived quantities (Jacobian, mass matrix, bias
torques, end-effector pose) as arrays, so the same code runs on the MuJoCo Panda
(``sim.panda_sim`` fills them from a load-free copy of the model) and would run on a real
Panda fed by its model library.

The control law, per control step (1 kHz in the simulation):

    tau  = J^T F_c + N^T tau_0 + b(q, qd)                      (paper eq. 2 plus compensation)
    F_c  = K_c (X_d - X_a) + D_c (dX_d - dX_a)                 (eq. 3)
    D_c  = double diagonalisation of K_c and Lambda, zeta 0.7  (eq. 4, Albu-Schaeffer et al. 2003)
    N^T  = I - J^T Lambda J M^-1                               (dynamically consistent null space)
    tau_0 = K_n (q_0 - q) - D_n qd                             (posture task)

- ``X`` stacks position [m] and orientation; the orientation error is the rotation vector of
  ``R_d R_a^T`` (world frame, radians), exact for any angle below pi. ``dX`` stacks linear
  [m/s] and angular [rad/s] velocity, both in the world frame (``J`` rows: linear, then angular).
- ``Lambda = (J M^-1 J^T)^-1`` is the end-effector mass matrix; its inverse is eigen-decomposed and
  eigenvalues below ``singular_threshold`` are damped (variable damping, zero away from
  singularities), which is the damped pseudo-inverse near a singular pose.
- ``b(q, qd)`` is the gravity, Coriolis and centrifugal torque of the controller's model. The
  controller never sees a payload the plant carries (the participant's forearm): the impedance
  holds it, with a static deflection of about load weight / K_z.

Double diagonalisation (Albu-Schaeffer, Ott, Frese, Hirzinger, ICRA 2003, "Cartesian impedance
control of redundant robots: recent results with the DLR-light-weight-arms"): find the basis
``Phi`` with ``Phi^T Lambda Phi = I`` and ``Phi^T K_c Phi = diag(w)`` (the generalised eigenproblem
``K_c v = w Lambda v``); then ``D_c = Phi^-T diag(2 zeta sqrt(w)) Phi^-1``, so each mode of the
linearised closed loop ``Lambda dde + D_c de + K_c e = 0`` has damping ratio exactly ``zeta``.
The paper's eq. 4, ``D_c = Lambda* D_diag K* + K* D_diag Lambda*`` with ``Lambda*^2 = Lambda`` and
``K*^2 = K_c`` (the "factorisation" design of the same reference), is the same matrix whenever
``Lambda`` and ``K_c`` commute; otherwise it only approximates the modal damping.
``damping_factorisation`` implements eq. 4 for comparison (tests check both claims).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# Default stiffness (see sim/PANDA.md "Gains"): horizontal 3000 N/m keeps the cuff compliant
# in the workspace plane; vertical 5000 N/m holds the unmodelled 1.5-2 kg forearm within
# 2.9-3.9 mm of static sag (m g / K_z), inside the 5 mm reach target; 150 Nm/rad holds the
# forearm's 2.1 Nm moment about the cuff (1.75 kg at 12.5 cm) within 0.8 deg.
DEFAULT_K_POS_N_M = (3000.0, 3000.0, 5000.0)
DEFAULT_K_ROT_NM_RAD = (150.0, 150.0, 150.0)
DEFAULT_DAMPING_RATIO = 0.7  # paper 001, eq. 4
DEFAULT_K_NULL_NM_RAD = 10.0
DEFAULT_D_NULL_NMS_RAD = 2.0 * math.sqrt(DEFAULT_K_NULL_NM_RAD)


@dataclass(frozen=True, slots=True)
class ImpedanceGains:
    """Cartesian stiffness (diagonal, world axes), damping ratio and posture task gains.

    ``singular_threshold`` [1/kg, 1/(kg m^2)]: eigenvalues of ``J M^-1 J^T`` below it are damped
    (an apparent end-effector mass above 100 kg or inertia above 100 kg m^2 at the default).
    """

    k_pos_n_m: tuple[float, float, float] = DEFAULT_K_POS_N_M
    k_rot_nm_rad: tuple[float, float, float] = DEFAULT_K_ROT_NM_RAD
    damping_ratio: float = DEFAULT_DAMPING_RATIO
    k_null_nm_rad: float = DEFAULT_K_NULL_NM_RAD
    d_null_nms_rad: float = DEFAULT_D_NULL_NMS_RAD
    singular_threshold: float = 1e-2

    def validate(self) -> None:
        vals = (*self.k_pos_n_m, *self.k_rot_nm_rad)
        if not all(math.isfinite(v) and v > 0.0 for v in vals):
            raise ValueError(f"stiffness {vals} must be finite and > 0")
        if not (math.isfinite(self.damping_ratio) and 0.0 < self.damping_ratio <= 2.0):
            raise ValueError(f"damping ratio {self.damping_ratio} must be in (0, 2]")
        if not (self.k_null_nm_rad >= 0.0 and self.d_null_nms_rad >= 0.0):
            raise ValueError("null-space gains must be >= 0")
        if not self.singular_threshold > 0.0:
            raise ValueError("singular_threshold must be > 0")

    def stiffness(self) -> FloatArray:
        """K_c (6 x 6): diag(k_pos, k_rot)."""
        return np.diag(np.array((*self.k_pos_n_m, *self.k_rot_nm_rad), dtype=np.float64))


@dataclass(frozen=True, slots=True)
class ArmSnapshot:
    """What the controller needs from the model at one instant (n joints).

    ``x_m`` (3,) and ``rot`` (3, 3) the end effector's position and orientation (world);
    ``jac`` (6, n) rows linear then angular velocity; ``mass`` (n, n) joint-space mass matrix;
    ``bias_nm`` (n,) gravity + Coriolis + centrifugal torques of the controller's model.
    """

    q: FloatArray
    qd: FloatArray
    x_m: FloatArray
    rot: FloatArray
    jac: FloatArray
    mass: FloatArray
    bias_nm: FloatArray


@dataclass(frozen=True, slots=True)
class CartesianTarget:
    """Desired pose and twist: X_d, dX_d of eq. 3 (angular velocity zero unless given)."""

    x_m: FloatArray
    v_m_s: FloatArray
    rot: FloatArray
    omega_rad_s: FloatArray | None = None


@dataclass(frozen=True, slots=True)
class ImpedanceResult:
    """``tau_nm`` as computed, ``tau_cmd_nm`` clamped to the torque limits; ``tau_ratio_max`` =
    max |tau| / limit before clamping (> 1 is a violation the clamp hid)."""

    tau_nm: FloatArray
    tau_cmd_nm: FloatArray
    tau_ratio_max: float
    wrench: FloatArray
    error: FloatArray
    task_inertia: FloatArray
    damping: FloatArray


# --- building blocks --------------------------------------------------------------------------


def orientation_error(rot_d: FloatArray, rot_a: FloatArray) -> FloatArray:
    """Rotation vector [rad] (world frame) of ``rot_d rot_a^T``: the rotation that takes the actual
    orientation to the desired one. Exact for angles below pi."""
    r = rot_d @ rot_a.T
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r.tolist()
    v = np.array((0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)))
    sin_t = math.sqrt(float(v @ v))
    cos_t = 0.5 * (r00 + r11 + r22 - 1.0)
    if cos_t > 0.0:
        theta = math.atan2(sin_t, cos_t)
        if sin_t < 1e-9:
            return v
        return v * (theta / sin_t)
    # Beyond 90 deg: the skew part loses precision near pi; take the axis from the symmetric part.
    theta = math.atan2(sin_t, cos_t)
    b = 0.5 * (r + r.T) - cos_t * np.eye(3)  # = (1 - cos) a a^T
    k = int(np.argmax(np.diag(b)))
    axis = b[:, k] / max(float(np.linalg.norm(b[:, k])), 1e-300)
    if float(axis @ v) < 0.0:
        axis = -axis
    return axis * theta


def _damped_inverse_eigs(s: FloatArray, threshold: float) -> FloatArray:
    """1/s where s >= threshold; below it s / (s^2 + eps^2), eps^2 = threshold^2 (1 - (s/threshold)^2):
    continuous, finite at s = 0."""
    s = np.maximum(s, 0.0)
    eps2 = np.where(s < threshold, threshold * threshold * (1.0 - (s / threshold) ** 2), 0.0)
    return np.asarray(s / (s * s + eps2 + 1e-300), dtype=np.float64)


def task_inertia(
    jac: FloatArray, mass_inv: FloatArray, singular_threshold: float = 1e-2
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Lambda = (J M^-1 J^T)^-1 with damping near singularities, as (Lambda, U, lam) where
    Lambda = U diag(lam) U^T (U orthonormal, lam > 0)."""
    lam_inv = jac @ mass_inv @ jac.T
    s, u = np.linalg.eigh(0.5 * (lam_inv + lam_inv.T))
    lam = _damped_inverse_eigs(s, singular_threshold)
    return (u * lam) @ u.T, u, lam


def _double_diagonalisation_eig(
    stiffness: FloatArray, u: FloatArray, lam: FloatArray, zeta: float
) -> FloatArray:
    sq = np.sqrt(lam)
    lam_half = (u * sq) @ u.T
    lam_neg_half = (u / sq) @ u.T
    a = lam_neg_half @ stiffness @ lam_neg_half
    w, v = np.linalg.eigh(0.5 * (a + a.T))
    a_half = (v * (2.0 * zeta * np.sqrt(np.maximum(w, 0.0)))) @ v.T
    d = lam_half @ a_half @ lam_half
    return np.asarray(0.5 * (d + d.T), dtype=np.float64)


def damping_double_diagonalisation(
    stiffness: FloatArray, inertia: FloatArray, zeta: float = 0.7
) -> FloatArray:
    """D_c with damping ratio ``zeta`` in every mode of (inertia, stiffness); both SPD.

    Generalised eigenbasis Phi = Lambda^-1/2 V with V the eigenvectors of
    Lambda^-1/2 K Lambda^-1/2 = V diag(w) V^T; then D = Phi^-T diag(2 zeta sqrt(w)) Phi^-1
    = Lambda^1/2 V diag(2 zeta sqrt(w)) V^T Lambda^1/2.
    """
    s, u = np.linalg.eigh(0.5 * (inertia + inertia.T))
    if float(s[0]) <= 0.0:
        raise ValueError("inertia matrix must be positive definite")
    return _double_diagonalisation_eig(stiffness, u, s, zeta)


def _sqrtm_spd(a: FloatArray) -> FloatArray:
    s, u = np.linalg.eigh(0.5 * (a + a.T))
    return np.asarray((u * np.sqrt(np.maximum(s, 0.0))) @ u.T, dtype=np.float64)


def damping_factorisation(stiffness: FloatArray, inertia: FloatArray, zeta: float = 0.7) -> FloatArray:
    """Paper 001 eq. 4: D_c = Lambda* D_diag K* + K* D_diag Lambda*, D_diag = zeta I,
    Lambda*^2 = Lambda, K*^2 = K_c (matrix square roots)."""
    lam_s = _sqrtm_spd(inertia)
    k_s = _sqrtm_spd(stiffness)
    d_diag = zeta * np.eye(stiffness.shape[0])
    return np.asarray(lam_s @ d_diag @ k_s + k_s @ d_diag @ lam_s, dtype=np.float64)


def nullspace_projector_t(jac: FloatArray, mass_inv: FloatArray, inertia: FloatArray) -> FloatArray:
    """N^T = I - J^T J#^T with the dynamically consistent inverse J# = M^-1 J^T Lambda:
    torques N^T tau_0 produce no end-effector acceleration."""
    n = jac.shape[1]
    return np.asarray(np.eye(n) - jac.T @ inertia @ jac @ mass_inv, dtype=np.float64)


# --- the controller ---------------------------------------------------------------------------


class CartesianImpedance:
    """The control law above for an arm with ``len(torque_limits_nm)`` joints.

    ``q_null`` is the posture the null-space task pulls towards (the home posture). Stateless
    between calls apart from its parameters: one ``torque`` call per control step.
    """

    def __init__(
        self,
        torque_limits_nm: npt.ArrayLike,
        q_null: npt.ArrayLike,
        gains: ImpedanceGains | None = None,
        *,
        model_update_every: int = 1,
    ) -> None:
        """``model_update_every``: refresh M^-1, Lambda and D_c every this many steps and reuse
        them in between (the torque law itself, with the current J, errors and bias, runs every
        step). They depend on the configuration only, which moves < 1.25 mm in 5 ms at the
        0.25 m/s speed cap: 5 at 1 kHz halves the controller's cost for no measurable change
        in tracking (tests/control/test_impedance.py). 1: exact every step."""
        if model_update_every < 1:
            raise ValueError("model_update_every must be >= 1")
        self.model_update_every = model_update_every
        self._model: tuple[FloatArray, FloatArray, FloatArray] | None = None
        self._steps = 0
        self.gains = gains or ImpedanceGains()
        self.gains.validate()
        self.torque_limits_nm = np.asarray(torque_limits_nm, dtype=np.float64)
        if not np.all(self.torque_limits_nm > 0.0):
            raise ValueError("torque limits must be > 0")
        self.q_null = np.asarray(q_null, dtype=np.float64).copy()
        if self.q_null.shape != self.torque_limits_nm.shape:
            raise ValueError("q_null and torque limits must have one entry per joint")
        self.stiffness = self.gains.stiffness()
        self._k_diag = np.diag(self.stiffness).copy()

    def reset(self) -> None:
        """Forget the cached model quantities (a new start: they are recomputed next step)."""
        self._model = None
        self._steps = 0

    def torque(self, arm: ArmSnapshot, target: CartesianTarget) -> ImpedanceResult:
        """Joint torques for one control step (the law in the module docstring).

        Written for speed (about 1 kHz in Python with room to spare): the same quantities as
        ``task_inertia``, ``damping_double_diagonalisation`` and ``nullspace_projector_t``, with
        one eigen-decomposition of Lambda^-1 reused for Lambda, Lambda^1/2 and Lambda^-1/2.
        """
        g = self.gains
        jac = arm.jac
        if self._model is None or self._steps % self.model_update_every == 0:
            mass_inv: FloatArray = np.asarray(np.linalg.inv(arm.mass), dtype=np.float64)
            s, u = np.linalg.eigh(jac @ mass_inv @ jac.T)  # Lambda^-1 = U diag(s) U^T (lower triangle read)
            thr = g.singular_threshold
            lam_eigs = 1.0 / s if s[0] >= thr else _damped_inverse_eigs(s, thr)
            sq = np.sqrt(lam_eigs)
            inertia = (u * lam_eigs) @ u.T
            lam_half = (u * sq) @ u.T
            lam_neg_half = (u / sq) @ u.T
            w, v = np.linalg.eigh((lam_neg_half * self._k_diag) @ lam_neg_half)
            np.maximum(w, 0.0, out=w)
            damping = lam_half @ ((v * (2.0 * g.damping_ratio * np.sqrt(w))) @ v.T) @ lam_half
            self._model = (mass_inv, inertia, damping)
        else:
            mass_inv, inertia, damping = self._model
        self._steps += 1
        jm = jac @ mass_inv

        error = np.empty(6)
        np.subtract(target.x_m, arm.x_m, out=error[:3])
        error[3:] = orientation_error(target.rot, arm.rot)
        d_twist = -(jac @ arm.qd)
        d_twist[:3] += target.v_m_s
        if target.omega_rad_s is not None:
            d_twist[3:] += target.omega_rad_s
        wrench = self._k_diag * error + damping @ d_twist

        tau0 = g.k_null_nm_rad * (self.q_null - arm.q) - g.d_null_nms_rad * arm.qd
        # N^T tau0 = tau0 - J^T Lambda J M^-1 tau0
        tau = jac.T @ (wrench - inertia @ (jm @ tau0)) + tau0 + arm.bias_nm
        lim = self.torque_limits_nm
        ratio = float((np.abs(tau) / lim).max())
        tau_cmd = np.minimum(np.maximum(tau, -lim), lim) if ratio > 1.0 else tau.copy()
        return ImpedanceResult(tau, tau_cmd, ratio, wrench, error, inertia, damping)
