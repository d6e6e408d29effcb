"""The simulated arm: MuJoCo physics under a Cartesian set-point controller, in simulated time.

``ArmSim`` is what a simulated ``ArmDevice`` wraps. It owns one ``MjModel``/``MjData`` and moves
the arm's end point (the ``marker`` site at the gripper centre) the way the real WidowX is
commanded: a Cartesian goal and a speed limit. Every control tick (250 Hz by default):

1. The Cartesian set-point advances along the straight line to the goal (trapezoidal: it
   accelerates and brakes at ``accel_cm_s2``), at ``setpoint_speed_cm_s(limit)``: the limit less
   a margin for tracking. A governor holds the set-point while the measured marker is above
   ``GOVERNOR_FRACTION`` of the limit.
2. A damped-least-squares IK (``DlsIk``) turns it into joint targets: priority 1 the marker
   position, priority 2 (in the null space of 1) the approach axis of a pitch window
   (``DlsIk.pitch_for``: forward and down, level near the table, steeper near the base, less
   steep far and high) and roll joints near zero. Joint limits are respected by pinning the
   joints that would cross them and re-solving with the others (a small active set). The IK
   runs on its own ``MjData``, so solving never disturbs the physics state, and works for any
   serial arm listed by ``ArmModel`` (the 5-DOF builtin, the 6-DOF Menagerie WidowX).
3. Lag equalisation: the joints with quicker servos get their targets through a first-order
   filter, so every joint lags the IK by about the same time and the marker keeps to the line.

Why the margin, the governor and the smoothness rules (measured, see tests/sim): a position
servo lags a moving target, and joints that lag differently, null-space motion that changes
abruptly, and static friction breaking away (0.1 N m per joint) all let the measured marker
briefly outrun the set-point; each rule removes one of these. Residual: a slow move (< 3 cm/s)
that starts where a joint sits at its limit or near both base and table (the work volume's
floor at y = 20 cm) can touch or slightly pass the limit (measured: +0.1 cm/s at 1 cm/s) for some
tens of ms, when a joint breaks away.

Units: centimetres and the world frame of ``backend.types`` at every public method (``*_cm``),
seconds of simulated time (``*_s``), radians for joints (``*_rad``); ``geoms_for_view`` reports
centimetres too. MuJoCo's metres stay inside. Single-threaded by design; the device wrapper adds
the locks. Deterministic: queries never change the physics, and ``step(n)`` equals n x ``step(1)``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from backend.errors import InputDataError
from backend.types import ArmCommand, ArmState, GripperState, Vec3, WorkVolume
from sim.arm_model import ArmModel, load_arm_model
from sim.mj_view import ViewGeom, ViewGeoms

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

# The device's own speed limit for the end point [cm/s]: every command is clamped to it.
MAX_SPEED_CM_S = 20.0
# The set-point travels at no more than this fraction of the commanded limit, and at least
# SPEED_MARGIN_CM_S below it: the margin that keeps the measured marker under the limit
# (see setpoint_speed_cm_s); the governor holds the set-point while the measured speed is
# above GOVERNOR_FRACTION of the limit.
SETPOINT_SPEED_FRACTION = 0.95
SPEED_MARGIN_CM_S = 0.8
GOVERNOR_FRACTION = 0.97
DEFAULT_ACCEL_CM_S2 = 100.0
DEFAULT_CONTROL_HZ = 250.0
# The approach axis' preferred angle below horizontal ("forward and down"): level at the
# work volume's floor (1 cm above the table, where a pitched-down gripper would put its
# fingertips, 1.75 cm beyond the marker, into the table), steeper by 2 deg per cm of height,
# at most 60 deg; lowered further where the wrist would be out of comfortable reach.
DEFAULT_PREFERRED_PITCH_RAD = math.radians(60.0)
PITCH_SLOPE_RAD_PER_M = math.radians(2.0) * 100.0
LEVEL_BELOW_M = 0.01
DEFAULT_HOME_CM = Vec3(0.0, 22.0, 20.0)
# "Moving" while the measured marker is faster than this [cm/s].
MOVING_SPEED_THRESHOLD_CM_S = 0.2
# Finger travel speed [m/s]: the servos' Velocity_Limit (30 rev/min) on the 14 mm horn.
GRIPPER_SPEED_M_S = 0.044
GRIPPER_STILL_M_S = 0.002
# Joint-target rate limit [rad/s]: the servos' Velocity_Limit (30 rev/min = pi rad/s).
MAX_JOINT_SPEED_RAD_S = math.pi
# How the IK's approach axis follows the pitch window (ArmSim._secondary_axis): a lag of
# AXIS_TRACK_TIME_S, turning at most AXIS_TURN_PER_M radians per metre the set-point travels
# (the window's height law asks 3.5 rad/m), or HOLD_AXIS_TURN_RAD_S once the set-point holds.
AXIS_TRACK_TIME_S = 0.05
AXIS_TURN_PER_M = 5.0
HOLD_AXIS_TURN_RAD_S = 0.3
AXIS_SETTLED_RAD = 1e-4
# Width of the smooth minima/maxima that combine the pitch window's bounds [rad].
PITCH_BLEND_RAD = 0.1
# Keep IK solutions this far inside the joint limits so the servos never press on them.
JOINT_LIMIT_MARGIN_RAD = 0.01
# Bounds of the pitch window near the base and the table (DlsIk.pitch_for): 4 deg steeper per
# cm closer to the base than 30 cm (40 deg at the work volume's near edge, y = 20 cm, keeps the
# wrist ~8 cm out from the base's axis); at most 45 deg per cm above the floor (the fingertips,
# 1.75 cm beyond the marker and 0.8 cm below its axis, clear the table up to ~45 deg at 2 cm).
BASE_PITCH_FROM_M = 0.30
BASE_PITCH_RAD_PER_M = math.radians(4.0) * 100.0
TABLE_PITCH_RAD_PER_M = math.radians(45.0) * 100.0
# The preferred pitch gives way (is lowered towards horizontal) where it would need the wrist
# further from the shoulder than this fraction of the arm's shoulder-to-wrist reach.
COMFORT_REACH_FRACTION = 0.85


@dataclass(frozen=True, slots=True)
class IkResult:
    """One IK solve: the joint solution and how well it meets the two tasks."""

    qpos_rad: FloatArray
    position_error_cm: float
    pitch_error_rad: float
    iterations: int
    converged: bool


def setpoint_speed_cm_s(limit_cm_s: float) -> float:
    """The speed the set-point travels at under a limit: the limit less the tracking margin.

    The margin covers what the measured marker adds to the set-point's speed: a fraction for
    servo transients, and a constant for stick-slip when a joint reverses through its static
    friction (0.1 N m on every joint), which releases ~0.5 mm of servo error in ~0.1 s
    whatever the speed. Never below half the limit.
    """
    return max(0.5 * limit_cm_s, min(SETPOINT_SPEED_FRACTION * limit_cm_s, limit_cm_s - SPEED_MARGIN_CM_S))


def _cm(v: FloatArray) -> Vec3:
    return Vec3(float(v[0]) * 100.0, float(v[1]) * 100.0, float(v[2]) * 100.0)


def _m(v: tuple[float, float, float]) -> FloatArray:
    return np.array([v[0], v[1], v[2]], dtype=np.float64) / 100.0


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross product of two 3-vectors (np.cross costs ~30 us of axis handling per call)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]], dtype=np.float64
    )


def _smin(a: float, b: float, width: float) -> float:
    """Smooth minimum: never above ``min(a, b)``, within ``width / 2`` of it, no kink."""
    return 0.5 * (a + b - math.sqrt((a - b) ** 2 + width * width))


def _smax(a: float, b: float, width: float) -> float:
    """Smooth maximum: never below ``max(a, b)``, within ``width / 2`` of it, no kink."""
    return 0.5 * (a + b + math.sqrt((a - b) ** 2 + width * width))


def _turn_towards(a: FloatArray, b: FloatArray, max_angle_rad: float) -> FloatArray:
    """Unit vector ``a`` turned towards unit vector ``b`` by at most ``max_angle_rad``."""
    cos = float(np.clip(np.dot(a, b), -1.0, 1.0))
    angle = math.acos(cos)
    if angle <= max_angle_rad:
        return b
    axis = _cross(a, b)
    norm = float(np.linalg.norm(axis))
    if norm < 1e-12:
        return b  # opposite or equal: no unique turn, let the solver go straight for b
    axis /= norm
    t = max_angle_rad
    # Rodrigues rotation of a about axis (a is perpendicular to axis by construction).
    return a * math.cos(t) + _cross(axis, a) * math.sin(t)


class DlsIk:
    """Damped-least-squares IK for the marker position, with a preferred pitch as secondary task.

    Solving works on a private ``MjData``; only the arm joints' ``qpos`` are written there.
    ``preferred_pitch_rad`` is the approach axis' angle below the horizontal (0 = pointing
    straight out from the base, pi/2 = straight down); the axis is kept in the vertical plane
    through the base and the target.
    """

    def __init__(
        self,
        arm: ArmModel,
        preferred_pitch_rad: float = DEFAULT_PREFERRED_PITCH_RAD,
        damping: float = 0.005,
        secondary_damping: float = 0.03,
        posture_weight: float = 0.1,
        max_step_rad: float = 0.3,
    ) -> None:
        self.arm = arm
        self.preferred_pitch_rad = preferred_pitch_rad
        self.pitch_slope_rad_per_m: float | None = PITCH_SLOPE_RAD_PER_M
        self.level_below_m = LEVEL_BELOW_M
        self._lam2 = damping**2
        self._lam2_2 = secondary_damping**2
        self._w_post = posture_weight
        self._max_step = max_step_rad
        self._data = mujoco.MjData(arm.model)
        self._qadr = np.array(arm.arm_qpos_adr, dtype=np.intp)
        self._dadr = np.array(arm.arm_dof_adr, dtype=np.intp)
        rng = arm.arm_joint_range_rad()
        self.lower_rad = rng[:, 0] + JOINT_LIMIT_MARGIN_RAD
        self.upper_rad = rng[:, 1] - JOINT_LIMIT_MARGIN_RAD
        self._roll = np.array(arm.roll_joint_mask, dtype=np.float64)
        self._jacp = np.zeros((3, arm.model.nv))
        self._jacr = np.zeros((3, arm.model.nv))
        self._reach = self._measure_reach()

    @property
    def n(self) -> int:
        return len(self._qadr)

    def forward_m(self, q_rad: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Marker position [m] and approach axis (unit) for joint angles ``q_rad``."""
        self._fk(q_rad)
        site = self.arm.marker_site_id
        return self._data.site_xpos[site].copy(), self._data.site_xmat[site].reshape(3, 3)[:, 0].copy()

    def preferred_axis(self, target_m: FloatArray) -> FloatArray:
        """The wanted approach axis for a target: radially out from the base, pitched down.

        The pitch is the preferred one unless that would put the wrist beyond
        ``COMFORT_REACH_FRACTION`` of the shoulder-to-wrist reach; then it is lowered just
        enough. Without this, a far, high target with a steep pitch drives the arm into its
        stretched singularity, where the position task converges slowly and the secondary
        task leaks into it.
        """
        r = np.array([target_m[0], target_m[1], 0.0])
        rho = float(np.linalg.norm(r))
        radial = r / rho if rho > 1e-6 else np.array([0.0, 1.0, 0.0])
        p = self.pitch_for(target_m)
        return math.cos(p) * radial + math.sin(p) * np.array([0.0, 0.0, -1.0])

    def pitch_for(self, target_m: FloatArray) -> float:
        """The pitch [rad below horizontal] the secondary task asks for at ``target_m``.

        A window from the geometry, every bound a smooth function of the target with a
        bounded slope, combined with smooth minima and maxima (``_smin``, ``_smax``), so that
        along a path the request, and with it the joint velocities of the IK's null-space
        motion, change gently and without kinks (a kink would be a joint-velocity step that the
        servos track imperfectly, showing as a marker speed transient):

        - preferred: ``preferred_pitch_rad``, but level at ``level_below_m`` and steeper by
          ``pitch_slope_rad_per_m`` with height (near the table a pitched-down gripper would
          put its fingertips into it);
        - lowered to keep the wrist within ``COMFORT_REACH_FRACTION`` of the shoulder-to-wrist
          reach (far and high, a steep pitch would drive the arm into its stretched
          singularity, where the position task converges slowly and the secondary task leaks
          into it);
        - raised near the base (``BASE_PITCH_RAD_PER_M`` per metre closer than
          ``BASE_PITCH_FROM_M``), where a level gripper would put the wrist into the base;
        - but kept below the fingertips' table clearance (``TABLE_PITCH_RAD_PER_M`` per metre
          above ``level_below_m``), which wins close to the table.
        """
        w = PITCH_BLEND_RAD
        z = float(target_m[2])
        p = self.preferred_pitch_rad
        if self.pitch_slope_rad_per_m is not None:
            p = _smin(p, _smax(0.0, (z - self.level_below_m) * self.pitch_slope_rad_per_m, w), w)
        if self._reach is None:
            return p
        shoulder, wrist_reach, hand = self._reach
        rho = math.hypot(float(target_m[0]) - shoulder[0], float(target_m[1]) - shoulder[1])
        # Wrist within comfortable reach: |(rho - hand cos p, h + hand sin p)| <= limit.
        h = z - shoulder[2]
        limit = COMFORT_REACH_FRACTION * wrist_reach
        big_r = math.hypot(rho, h)
        phi = math.atan2(h, rho)
        c = (rho * rho + h * h + hand * hand - limit * limit) / (2.0 * hand)
        if big_r > 1e-9:
            p = _smin(p, -phi + math.acos(min(1.0, max(-1.0, c / big_r))), w)
        p = _smax(p, min(math.pi / 2, max(0.0, (BASE_PITCH_FROM_M - rho) * BASE_PITCH_RAD_PER_M)), w)
        p = _smin(p, max(0.0, (z - self.level_below_m) * TABLE_PITCH_RAD_PER_M), w)
        # Never pointing up: the wrist, behind the marker, would go down into the table.
        return _smax(0.0, p, w)

    def _measure_reach(self) -> tuple[FloatArray, float, float] | None:
        """Shoulder pivot [m], shoulder-to-wrist reach [m] and wrist-to-marker length [m] at qpos0."""
        m, d = self.arm.model, self._data
        ids: dict[str, int] = {}
        for j in self.arm.arm_joint_ids:
            name = (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or "").rsplit("/", 1)[-1]
            ids[name] = j
        if not {"shoulder", "elbow", "wrist_angle"} <= ids.keys():
            return None
        d.qpos[:] = m.qpos0
        mujoco.mj_kinematics(m, d)
        sh, el, wr = (d.xanchor[ids[k]].copy() for k in ("shoulder", "elbow", "wrist_angle"))
        marker = d.site_xpos[self.arm.marker_site_id]
        reach = float(np.linalg.norm(el - sh) + np.linalg.norm(wr - el))
        return sh, reach, float(np.linalg.norm(marker - wr))

    def seed_for(self, target_m: FloatArray) -> FloatArray:
        """A cold-start guess: waist towards the target, elbow bent up, wrist pitched down."""
        q = np.zeros(self.n)
        # Waist = 0 faces the arm along world +y; a positive waist turns it towards -x.
        q[0] = math.atan2(-float(target_m[0]), float(target_m[1]))
        names = self.arm.arm_joint_names
        for i, name in enumerate(names):
            if name.endswith("elbow"):
                q[i] = 0.3
            elif name.endswith("wrist_angle"):
                q[i] = 0.8
        return np.clip(q, self.lower_rad, self.upper_rad)

    def solve(
        self,
        target_m: FloatArray,
        q_seed_rad: FloatArray,
        axis: FloatArray | None = None,
        max_iters: int = 100,
        tol_m: float = 1e-5,
        pitch_tol_rad: float = 1e-3,
    ) -> IkResult:
        """Iterate from ``q_seed_rad`` until the position is within ``tol_m`` and the axis settled.

        ``axis`` is the approach axis the secondary task aims for (unit vector, world); None
        means ``preferred_axis(target_m)``. The control loop passes its own smoothed axis.
        """
        q = np.clip(np.asarray(q_seed_rad, dtype=np.float64).copy(), self.lower_rad, self.upper_rad)
        d_axis = self.preferred_axis(target_m) if axis is None else np.asarray(axis, dtype=np.float64)
        it = 0
        e_p_norm = math.inf
        e_o_norm = math.inf
        for it in range(1, max_iters + 1):
            self._fk(q)
            site = self.arm.marker_site_id
            e_p = target_m - self._data.site_xpos[site]
            a = self._data.site_xmat[site].reshape(3, 3)[:, 0]
            e_o = _cross(a, d_axis)
            e_p_norm = float(np.linalg.norm(e_p))
            e_o_norm = float(np.linalg.norm(e_o))
            if e_p_norm < tol_m and e_o_norm < pitch_tol_rad:
                it -= 1
                break
            dq = self._step(q, e_p, e_o, a)
            peak = float(np.max(np.abs(dq)))
            if peak > self._max_step:
                dq *= self._max_step / peak
            q = np.clip(q + dq, self.lower_rad, self.upper_rad)
            if e_p_norm < tol_m and peak < 1e-7:
                break  # position met; the pitch cannot improve further (limits or reach)
        else:
            self._fk(q)
            site = self.arm.marker_site_id
            e_p_norm = float(np.linalg.norm(target_m - self._data.site_xpos[site]))
            e_o_norm = float(np.linalg.norm(_cross(self._data.site_xmat[site].reshape(3, 3)[:, 0], d_axis)))
        return IkResult(
            qpos_rad=q,
            position_error_cm=e_p_norm * 100.0,
            pitch_error_rad=math.asin(min(1.0, e_o_norm)),
            iterations=it,
            converged=e_p_norm < tol_m,
        )

    def _fk(self, q: FloatArray) -> None:
        self._data.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.arm.model, self._data)
        mujoco.mj_comPos(self.arm.model, self._data)

    def _step(self, q: FloatArray, e_p: FloatArray, e_o: FloatArray, a: FloatArray) -> FloatArray:
        """One prioritised DLS step; joints that would cross a limit are pinned to it and the rest re-solved."""
        mujoco.mj_jacSite(self.arm.model, self._data, self._jacp, self._jacr, self.arm.marker_site_id)
        jp = self._jacp[:, self._dadr]
        # Rotation about the approach axis does not change it: project that component out.
        jo = (np.eye(3) - np.outer(a, a)) @ self._jacr[:, self._dadr]
        n = self.n
        post = self._w_post * np.diag(self._roll)
        e_post = self._w_post * self._roll * (0.0 - q)
        j2_full = np.vstack([jo, post])
        e2_full = np.concatenate([e_o, e_post])
        free = np.ones(n, dtype=bool)
        fixed = np.zeros(n)
        dq = np.zeros(n)
        for _ in range(n + 1):
            mask = free.astype(np.float64)
            j1 = jp * mask
            j2 = j2_full * mask
            e1 = e_p - jp @ fixed
            e2 = e2_full - j2_full @ fixed
            j1_pinv = j1.T @ np.linalg.inv(j1 @ j1.T + self._lam2 * np.eye(3))
            dq1 = j1_pinv @ e1
            null = (np.eye(n) - j1_pinv @ j1) * mask[:, None] * mask[None, :]
            j2n = j2 @ null
            rhs = e2 - j2 @ dq1
            dq2 = j2n.T @ np.linalg.solve(j2n @ j2n.T + self._lam2_2 * np.eye(j2n.shape[0]), rhs)
            dq = fixed + dq1 + null @ dq2
            q_new = q + dq
            over = free & ((q_new < self.lower_rad) | (q_new > self.upper_rad))
            if not over.any():
                break
            fixed[over] = np.clip(q_new, self.lower_rad, self.upper_rad)[over] - q[over]
            free &= ~over
        return dq


class ArmSim:
    """A simulated WidowX-class arm on a table, driven by Cartesian goals in simulated time.

    ``set_goal`` starts a straight-line move of the marker; ``step``/``advance`` run the physics
    (2 ms steps) and the set-point controller (every ``1 / control_hz`` s). Queries read the
    measured state. Goals are clamped to ``reach_volume`` and speeds to ``max_speed_cm_s``.
    """

    def __init__(
        self,
        arm: ArmModel | None = None,
        *,
        home_xyz_cm: Vec3 = DEFAULT_HOME_CM,
        reach_volume: WorkVolume | None = None,
        max_speed_cm_s: float = MAX_SPEED_CM_S,
        accel_cm_s2: float = DEFAULT_ACCEL_CM_S2,
        control_hz: float = DEFAULT_CONTROL_HZ,
        preferred_pitch_rad: float = DEFAULT_PREFERRED_PITCH_RAD,
    ) -> None:
        self.arm = arm if arm is not None else load_arm_model("auto")
        self.model = self.arm.model
        self.data = mujoco.MjData(self.model)
        self.reach_volume = reach_volume if reach_volume is not None else self.arm.reach_volume
        self.max_speed_cm_s = float(max_speed_cm_s)
        self.accel_cm_s2 = float(accel_cm_s2)
        self.timestep_s = float(self.model.opt.timestep)
        self.control_period_steps = max(1, round(1.0 / (control_hz * self.timestep_s)))
        self.control_period_s = self.control_period_steps * self.timestep_s
        self.ik = DlsIk(self.arm, preferred_pitch_rad=preferred_pitch_rad)
        self._qadr = np.array(self.arm.arm_qpos_adr, dtype=np.intp)
        self._dadr = np.array(self.arm.arm_dof_adr, dtype=np.intp)
        self._act = np.array(self.arm.arm_actuator_ids, dtype=np.intp)
        self._grip_qadr = int(self.model.jnt_qposadr[self.arm.gripper_joint_id])
        self._grip_dadr = int(self.model.jnt_dofadr[self.arm.gripper_joint_id])
        self._home_cm = home_xyz_cm
        kp = self.model.actuator_gainprm[self._act, 0]
        kv = -self.model.actuator_biasprm[self._act, 2]
        lag_s = np.where(kp > 0, kv / np.where(kp > 0, kp, 1.0), 0.0)
        extra_s = float(np.max(lag_s)) - lag_s
        self._lag_alpha = self.control_period_s / (extra_s + self.control_period_s)
        self._vel6 = np.zeros(6)
        self._view = ViewGeoms(self.model)
        self._warned = [0] * len(self.data.warning)
        self.last_ik: IkResult | None = None
        self.reset()

    # --- lifecycle ------------------------------------------------------------------------

    def reset(self) -> None:
        """Back to time 0: arm at home (gripper open), objects where the model placed them."""
        mujoco.mj_resetData(self.model, self.data)
        home_m = _m(self.reach_volume.clamp(self._home_cm))
        res = self.ik.solve(home_m, self.ik.seed_for(home_m), max_iters=500)
        if not res.converged:
            log.warning("home %s is %.2f cm out of the IK's reach", self._home_cm, res.position_error_cm)
        self.last_ik = res
        q = res.qpos_rad
        self.data.qpos[self._qadr] = q
        self.data.ctrl[self._act] = q
        self._q_target = q.copy()
        self._ctrl_filtered = q.copy()
        self._lag_pending = False
        self._set_fingers(self.arm.gripper_open_ctrl)
        self._grip_goal = self.arm.gripper_open_ctrl
        self._grip_ctrl = self.arm.gripper_open_ctrl
        self._gripper_closed_cmd = False
        self.data.ctrl[self.arm.gripper_actuator_id] = self._grip_ctrl
        mujoco.mj_forward(self.model, self.data)
        self._fresh = True
        sp = self.data.site_xpos[self.arm.marker_site_id].copy()
        self._sp_m = sp
        self._goal_m = sp.copy()
        self._speed_m_s = 0.0
        self._dir = np.zeros(3)
        self._limit_m_s = setpoint_speed_cm_s(self.max_speed_cm_s) / 100.0
        self._speed_limit_cm_s = self.max_speed_cm_s
        self.governor_holds = 0
        self._ik_pending = False
        self._stopped = False
        self._steps = 0

    def _set_fingers(self, left_m: float) -> None:
        """Place both fingers (the right one mirrors the left, as the equality constraint does)."""
        self.data.qpos[self._grip_qadr] = left_m
        for j in range(self.model.njnt):
            name = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, j) or ""
            if name.endswith("right_finger"):
                self.data.qpos[self.model.jnt_qposadr[j]] = -left_m

    # --- time -----------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulated time since ``reset`` [s]."""
        return float(self.data.time)

    def step(self, n: int = 1) -> None:
        """Run ``n`` physics steps (2 ms each), with a control tick every ``control_period_steps``."""
        for _ in range(n):
            if self._steps % self.control_period_steps == 0:
                self._control_tick()
            mujoco.mj_step(self.model, self.data)
            self._steps += 1
            self._fresh = False
        if n > 0:
            self._check_warnings()

    def advance(self, dt_s: float) -> None:
        """Run the simulation ``dt_s`` seconds forward (rounded to whole physics steps)."""
        if not math.isfinite(dt_s) or dt_s < 0:
            raise InputDataError(
                f"advance: dt_s must be a finite, non-negative number of seconds, got {dt_s}"
            )
        self.step(round(dt_s / self.timestep_s))

    # --- commands -------------------------------------------------------------------------

    def set_goal(
        self,
        xyz_cm: tuple[float, float, float],
        gripper_closed: bool | None = None,
        max_speed_cm_s: float = 10.0,
    ) -> ArmCommand:
        """Start a straight-line move of the marker to ``xyz_cm`` at no more than ``max_speed_cm_s``.

        Returns the command actually taken: the goal clamped to ``reach_volume`` and the speed
        to ``self.max_speed_cm_s``. A move in progress turns towards the new goal from the
        current set-point, keeping only the part of its speed that points there.
        """
        if not all(math.isfinite(v) for v in xyz_cm):
            raise InputDataError(f"set_goal: xyz_cm {tuple(xyz_cm)} is not finite")
        if not math.isfinite(max_speed_cm_s) or max_speed_cm_s <= 0:
            raise InputDataError(f"set_goal: max_speed_cm_s must be positive, got {max_speed_cm_s}")
        goal_cm = self.reach_volume.clamp(xyz_cm)
        speed_cm_s = min(float(max_speed_cm_s), self.max_speed_cm_s)
        self._goal_m = _m(goal_cm)
        self._limit_m_s = setpoint_speed_cm_s(speed_cm_s) / 100.0
        self._speed_limit_cm_s = speed_cm_s
        delta = self._goal_m - self._sp_m
        dist = float(np.linalg.norm(delta))
        new_dir = delta / dist if dist > 1e-12 else np.zeros(3)
        self._speed_m_s = max(0.0, self._speed_m_s * float(np.dot(self._dir, new_dir)))
        self._dir = new_dir
        self._ik_pending = True
        self._stopped = False
        if gripper_closed is not None:
            self.set_gripper(gripper_closed)
        return ArmCommand(self.time_s, goal_cm, gripper_closed, speed_cm_s)

    def set_gripper(self, closed: bool) -> None:
        """Close (to the fingers' stop, or until they grip something) or open the gripper."""
        self._gripper_closed_cmd = bool(closed)
        self._grip_goal = self.arm.gripper_closed_ctrl if closed else self.arm.gripper_open_ctrl

    def stop(self) -> None:
        """Freeze where the arm is now and hold: servo targets = measured joints, goal = measured marker.

        The gripper keeps its command, so a held object is not dropped.
        """
        self._refresh()
        q = self.data.qpos[self._qadr].copy()
        self._q_target = q
        self._ctrl_filtered = q.copy()
        self._lag_pending = False
        self.data.ctrl[self._act] = q
        self._sp_m = self.data.site_xpos[self.arm.marker_site_id].copy()
        self._goal_m = self._sp_m.copy()
        self._speed_m_s = 0.0
        self._dir = np.zeros(3)
        self._ik_pending = False
        self._stopped = True

    # --- control --------------------------------------------------------------------------

    def _control_tick(self) -> None:
        dt = self.control_period_s
        # Speed governor, the last line of the speed limit: while the measured marker is at
        # GOVERNOR_FRACTION of the limit, the set-point waits (stick-slip in the joints' static
        # friction releases stored servo error in bursts that the margin alone does not cover).
        if self._speed_m_s == 0.0 or self.ee_speed_cm_s() < GOVERNOR_FRACTION * self._speed_limit_cm_s:
            self._advance_setpoint(dt)
        else:
            self.governor_holds += 1
        if self._ik_pending:
            axis = self._secondary_axis(dt)
            res = self.ik.solve(self._sp_m, self._q_target, axis=axis, max_iters=8)
            self.last_ik = res
            step_max = MAX_JOINT_SPEED_RAD_S * dt
            change = res.qpos_rad - self._q_target
            self._q_target = self._q_target + np.clip(change, -step_max, step_max)
            at_goal = self._speed_m_s == 0.0 and bool(np.array_equal(self._sp_m, self._goal_m))
            settled = res.converged and float(np.max(np.abs(change))) < 1e-7
            self._ik_pending = not (at_goal and settled)
            self._lag_pending = True
        if self._lag_pending:
            # Lag equalisation: the joints with quicker servos get their targets through a
            # first-order filter that makes up the difference to the slowest one, so all joints
            # lag the IK by about the same time and the marker stays on the line, under the
            # speed limit, through transients.
            ctrl = self._ctrl_filtered + self._lag_alpha * (self._q_target - self._ctrl_filtered)
            if float(np.max(np.abs(ctrl - self._q_target))) < 1e-9:
                ctrl = self._q_target.copy()
                self._lag_pending = False
            self._ctrl_filtered = ctrl
            self.data.ctrl[self._act] = ctrl
        g = self._grip_ctrl
        step = GRIPPER_SPEED_M_S * dt
        self._grip_ctrl = g + float(np.clip(self._grip_goal - g, -step, step))
        self.data.ctrl[self.arm.gripper_actuator_id] = self._grip_ctrl

    def _secondary_axis(self, dt: float) -> FloatArray:
        """The approach axis the IK aims for this tick: the current one turned towards the window.

        The turn rate is ``cap x tanh(angle / (cap x AXIS_TRACK_TIME_S))``: a first-order lag
        of ``AXIS_TRACK_TIME_S`` where the window changes gently, saturating smoothly at
        ``cap``: ``AXIS_TURN_PER_M`` radians per metre the set-point travels while it moves,
        ``HOLD_AXIS_TURN_RAD_S`` once it holds. Null-space motion, which the servos track
        imperfectly, thus stays in proportion to the marker's own speed and changes without
        steps, so it does not show as marker speed. Where the window changes faster than that
        (close to both the base and the table) the gripper lags it and catches up on arrival.
        """
        _, axis_now = self.ik.forward_m(self._q_target)
        want = self.ik.preferred_axis(self._sp_m)
        angle = math.acos(float(np.clip(np.dot(axis_now, want), -1.0, 1.0)))
        if angle < AXIS_SETTLED_RAD:
            return want
        holding = self._speed_m_s == 0.0 and bool(np.array_equal(self._sp_m, self._goal_m))
        cap = HOLD_AXIS_TURN_RAD_S if holding else max(1e-3, AXIS_TURN_PER_M * self._speed_m_s)
        rate = cap * math.tanh(angle / (cap * AXIS_TRACK_TIME_S))
        return _turn_towards(axis_now, want, rate * dt)

    def _advance_setpoint(self, dt: float) -> float:
        """Move the set-point one tick along the line to the goal (trapezoidal speed profile).

        Returns the distance travelled [m].
        """
        delta = self._goal_m - self._sp_m
        remaining = float(np.linalg.norm(delta))
        if remaining < 1e-9:
            self._sp_m = self._goal_m.copy()
            self._speed_m_s = 0.0
            return remaining
        accel = self.accel_cm_s2 / 100.0
        brake = math.sqrt(2.0 * accel * remaining)
        speed = min(self._limit_m_s, self._speed_m_s + accel * dt, brake)
        travel = speed * dt
        if travel >= remaining:
            self._sp_m = self._goal_m.copy()
            self._speed_m_s = 0.0
            return remaining
        self._sp_m = self._sp_m + delta / remaining * travel
        self._speed_m_s = speed
        return travel

    # --- measurements ---------------------------------------------------------------------

    def _refresh(self) -> None:
        """Bring positions and velocities up to the current state (``mj_step`` leaves them one step old).

        Only derived quantities are recomputed, never the state, so results do not depend on
        whether or how often anyone asks.
        """
        if not self._fresh:
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_comPos(self.model, self.data)
            mujoco.mj_comVel(self.model, self.data)
            self._fresh = True

    def marker_xyz_cm(self) -> Vec3:
        """Measured position of the marker (gripper centre) [cm, world]."""
        self._refresh()
        return _cm(self.data.site_xpos[self.arm.marker_site_id])

    def setpoint_xyz_cm(self) -> Vec3:
        """Where the controller wants the marker now [cm]."""
        return _cm(self._sp_m)

    def goal_xyz_cm(self) -> Vec3:
        """The current goal (after clamping) [cm]."""
        return _cm(self._goal_m)

    def approach_axis(self) -> Vec3:
        """Unit vector along which the gripper points (the marker site's x axis), world frame."""
        self._refresh()
        a = self.data.site_xmat[self.arm.marker_site_id].reshape(3, 3)[:, 0]
        return Vec3(float(a[0]), float(a[1]), float(a[2]))

    def joint_positions(self) -> tuple[float, ...]:
        """Measured arm joint angles [rad], in ``arm.arm_joint_names`` order (gripper excluded)."""
        return tuple(float(v) for v in self.data.qpos[self._qadr])

    def ee_speed_cm_s(self) -> float:
        """Measured speed of the marker [cm/s]."""
        self._refresh()
        mujoco.mj_objectVelocity(
            self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self.arm.marker_site_id, self._vel6, 0
        )
        return float(np.linalg.norm(self._vel6[3:])) * 100.0

    def gripper_opening_cm(self) -> float:
        """Finger travel as the gripper's nominal opening (2 x finger travel) [cm]: 3 closed .. 7.4 open."""
        return 2.0 * float(self.data.qpos[self._grip_qadr]) * 100.0

    def gripper_state(self) -> GripperState:
        """CLOSED once closing has stopped (at the stop or on an object), OPEN once fully open."""
        still = abs(float(self.data.qvel[self._grip_dadr])) < GRIPPER_STILL_M_S
        ramp_done = self._grip_ctrl == self._grip_goal
        if not (still and ramp_done):
            return GripperState.MOVING
        if self._gripper_closed_cmd:
            return GripperState.CLOSED
        at_open = float(self.data.qpos[self._grip_qadr]) >= self.arm.gripper_open_ctrl - 0.001
        return GripperState.OPEN if at_open else GripperState.MOVING

    @property
    def moving(self) -> bool:
        """True while the set-point has not reached the goal or the marker moves measurably."""
        if self._speed_m_s > 0.0 or not np.array_equal(self._sp_m, self._goal_m):
            return True
        return self.ee_speed_cm_s() > MOVING_SPEED_THRESHOLD_CM_S

    @property
    def stopped(self) -> bool:
        """True after ``stop()`` until the next ``set_goal``."""
        return self._stopped

    def home_xyz_cm(self) -> Vec3:
        """The resting position the arm starts at (clamped into ``reach_volume``)."""
        return self.reach_volume.clamp(self._home_cm)

    def state(self) -> ArmState:
        """Everything an ``ArmDevice.state()`` reports, stamped in simulated time."""
        return ArmState(
            t_s=self.time_s,
            joint_pos_rad=self.joint_positions(),
            ee_xyz_cm=self.marker_xyz_cm(),
            gripper=self.gripper_state(),
            moving=self.moving,
            stopped=self._stopped,
        )

    def object_positions_cm(self) -> dict[str, Vec3]:
        """Centre of every graspable object [cm, world], by object name."""
        self._refresh()
        return {name: _cm(self.data.xpos[b]) for name, b in self.arm.object_body_ids.items()}

    def warning_counts(self) -> dict[str, int]:
        """MuJoCo's warning counters since ``reset`` (all zero in a healthy run), by warning name."""
        out: dict[str, int] = {}
        for w in range(len(self.data.warning)):
            out[mujoco.mjtWarning(w).name] = int(self.data.warning[w].number)
        return out

    def _check_warnings(self) -> None:
        for w in range(len(self.data.warning)):
            n = int(self.data.warning[w].number)
            if n > self._warned[w]:
                log.warning("MuJoCo %s at t=%.3f s (count %d)", mujoco.mjtWarning(w).name, self.time_s, n)
                self._warned[w] = n

    # --- view -----------------------------------------------------------------------------

    def geoms_for_view(
        self, include_objects: bool = False, include_table: bool = False
    ) -> tuple[ViewGeom, ...]:
        """Every visual geom of the arm (and optionally objects and table) with its current pose [cm]."""
        self._refresh()
        object_bodies = set(self.arm.object_body_ids.values())

        def keep(body: int) -> bool:
            return (body != 0 or include_table) and (body not in object_bodies or include_objects)

        return self._view.geoms(self.data, keep)
