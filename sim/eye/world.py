"""The bionic eye's world: the tracked robot driving its bumpy lap, the IMU, the eye and its
camera, and the person walking ahead, all on one simulated clock.

``advance_to(t)`` steps the physics at the model's timestep (2 ms). Before every step the robot's
driver sets the two tracks' speeds (it follows the lane at ``drive_speed_m_s`` with its own pose
as a localisation system would give it), the target walks on (``TargetWalk``), and the eye's
set-point moves towards the commanded orientation at no more than the commanded speed. After
the step the world samples the IMU at ``imu_rate_hz`` and exposes camera frames at
``frame_rate_hz``, and buffers what the devices hand out on their next ``poll``.

The eye: real closed chains or an equivalent
--------------------------------------------
The SPM's three legs (motor, proximal arc, distal arc, all axes through the centre O) could be
built as closed kinematic chains with MuJoCo equality constraints: one leg as the tree, the other
two closed onto the platform with pairs of ``connect`` constraints along their last axes. All
joint axes meet in O, so each leg's constraints are nearly degenerate (the loop closes on a
sphere about O), MuJoCo's soft constraints then let the platform drift by the constraint
violation, and the stiffness needed to keep that below the camera's pixel makes the model stiff
enough to need a smaller timestep for the whole robot. The eye here keeps the mechanism's
kinematics and drops the links: the camera body turns about O on three hinges in the order of
``backend.types.EyeAngles`` (R = Rz(pan) Ry(tilt) Rx(roll)), each driven by a position servo
(PD on the set-point error, with the set-point's rate fed forward as a servo drive does), with
the motors' reflected inertia as armature and a torque limit. What the mechanism adds is
computed from ``backend.tracking.spm``: commands are clamped to its workspace
(``spm.clamp_to_workspace``) and the three motor angles it reports are
``spm.inverse_kinematics`` of the measured orientation, so everything a controller sees is what
the real SPM would show; only the links' own inertia and compliance are lumped into the eyeball.

Timing
------
MuJoCo computes positions and sensors at the start of a step, so after stepping from t to
t + dt the sensors and the camera's pose describe time t: samples and exposures are stamped at
that observation time. Frames arrive one frame period after their exposure (``frame_latency_s``)
and are stamped on arrival, as a real capture card would stamp them; ``truth(frame_index)`` keeps
the target's true projection at each exposure for scoring and for the ``truth`` tracker.

Rendering is optional (``render=False`` for runs that use the truth tracker only: the frames then
all carry one shared black image) and happens only for frames the camera takes. It uses an EGL
context of its own (software Mesa where there is no GPU), so it works whatever ``MUJOCO_GL`` was
when ``mujoco`` was first imported.
"""

from __future__ import annotations

import logging
import math
import os
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402

from backend.clock import SimClock  # noqa: E402
from backend.errors import DeviceError  # noqa: E402
from backend.tracking import spm  # noqa: E402
from backend.types import EyeAngles, Frame, ImuSample, Vec3  # noqa: E402
from sim.eye.model import (  # noqa: E402
    EYE_ARMATURE_KG_M2,
    EYE_GEOM_GROUP,
    EYE_INERTIA_KG_M2,
    EYE_KP_NM_RAD,
    EYE_KV_NM_S_RAD,
    TARGET_TORSO_HEIGHT_M,
    TRACK_HALF_WIDTH_M,
    WHEEL_RADIUS_M,
    EyeScene,
    EyeSceneParams,
    build_eye_model,
    lane_point,
)

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

# The eye's own speed limit [rad/s] (norm of the angle rates); every command is clamped to it.
EYE_MAX_SPEED_RAD_S = 6.0
# The set-point generator's acceleration limit [rad/s^2] (the motors' torque over the reflected
# inertia leaves margin above it for the servo's own corrections).
EYE_MAX_ACCEL_RAD_S2 = 300.0
# The inertia the servo drive's feed-forward assumes per axis [kg m^2]: the eyeball's and the
# motors' reflected inertia (the exact figure differs per axis and pose, as on a real drive).
EYE_NOMINAL_INERTIA = EYE_INERTIA_KG_M2 + EYE_ARMATURE_KG_M2
# "Moving" while the eye turns faster than this [rad/s].
EYE_MOVING_RAD_S = 0.02
# The robot's driver: start-up, gains of the lane follower, the tracks' effective half width
# (skid steering needs more speed difference than the geometry: the tracks slip sideways).
DRIVE_SETTLE_S = 0.5
DRIVE_RAMP_S = 1.0
DRIVE_K_HEADING = 2.0
DRIVE_K_CROSS = 1.5
DRIVE_K_PROGRESS = 1.0
SKID_FACTOR = 1.6


@dataclass(frozen=True)
class ImuNoise:
    """A MEMS IMU of the 3DM-GX class: white noise per axis (density per sqrt(Hz), so the sample
    sd is density * sqrt(rate)), a turn-on bias drawn once per run, and a slow bias random walk."""

    gyro_density_rad_s_rthz: float = math.radians(0.05)
    gyro_bias_sd_rad_s: float = math.radians(0.2)
    gyro_bias_walk_rad_s2_rthz: float = math.radians(0.002)
    accel_density_m_s2_rthz: float = 100e-6 * 9.81
    accel_bias_sd_m_s2: float = 0.02

    @staticmethod
    def none() -> ImuNoise:
        return ImuNoise(0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class TargetWalk:
    """How the person walks ahead of the robot along the lane: ``ahead_m`` of arc in front of the
    robot's nominal position (swinging by ``ahead_swing_m``), weaving across the lane (two
    sinusoids), the torso bobbing with the gait. Phases come from the scene's seed."""

    ahead_m: float = 3.0
    ahead_swing_m: float = 0.5
    ahead_hz: float = 0.05
    weave_m: tuple[float, float] = (0.6, 0.15)
    weave_hz: tuple[float, float] = (0.17, 0.43)
    bob_m: float = 0.02
    bob_hz: float = 1.8


@dataclass(frozen=True)
class EyeWorldConfig:
    scene: EyeSceneParams = field(default_factory=EyeSceneParams)
    drive_speed_m_s: float = 0.5
    imu_rate_hz: float = 250.0
    frame_rate_hz: float = 30.0
    # Frame transport latency [s]; None: one frame period.
    frame_latency_s: float | None = None
    render: bool = True
    imu_noise: ImuNoise = field(default_factory=ImuNoise)
    target: TargetWalk = field(default_factory=TargetWalk)
    eye_max_speed_rad_s: float = EYE_MAX_SPEED_RAD_S
    spm: spm.SpmParameters = spm.DEFAULT_SPM


@dataclass(frozen=True, slots=True)
class FrameTruth:
    """What was true when a frame was exposed."""

    frame_index: int
    exposure_t_s: float
    arrival_t_s: float
    # The target's torso centre projected into the image [px, origin at the top-left pixel's
    # centre]; NaN when it is behind the camera.
    target_px: tuple[float, float]
    in_image: bool
    # The bounding box (left, top, w, h) [px] of the target's projected torso (its shirt's front).
    target_box_px: tuple[float, float, float, float]
    eye: EyeAngles
    base_rpy_rad: tuple[float, float, float]
    # The unit vector from the eye's centre to the target's torso centre, in the world frame.
    target_dir_world: tuple[float, float, float]


def rpy_of(xmat: FloatArray) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] of a rotation matrix, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r = xmat.reshape(3, 3)
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    return math.atan2(float(r[2, 1]), float(r[2, 2])), pitch, math.atan2(float(r[1, 0]), float(r[0, 0]))


class _EglRenderer:
    """Off-screen rendering of one camera into a BGR uint8 array, on an EGL context of its own."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        try:
            from mujoco.egl import GLContext
        except Exception as exc:  # noqa: BLE001 - any import failure means no EGL here
            raise DeviceError(f"off-screen rendering needs EGL (libEGL and PyOpenGL): {exc}") from exc
        self.width, self.height = width, height
        self._ctx: Any = GLContext(width, height)
        self._ctx.make_current()
        self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[EYE_GEOM_GROUP] = 0
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._viewport = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)

    def render(self, model: mujoco.MjModel, data: mujoco.MjData, camera_id: int) -> npt.NDArray[np.uint8]:
        self._ctx.make_current()
        self._cam.fixedcamid = camera_id
        mujoco.mjv_updateScene(
            model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        mujoco.mjr_render(self._viewport, self._scene, self._mjr)
        mujoco.mjr_readPixels(self._rgb, None, self._viewport, self._mjr)
        bgr = np.ascontiguousarray(self._rgb[::-1, :, ::-1])
        bgr.flags.writeable = False
        return bgr

    def close(self) -> None:
        if self._ctx is not None:
            self._mjr.free()
            self._ctx.free()
            self._ctx = None


class EyeWorld:
    """The scene stepped in simulated time. Single owner of ``model``/``data``; every public
    method takes ``lock`` (the devices call from their own threads)."""

    def __init__(self, config: EyeWorldConfig | None = None, *, clock: SimClock | None = None) -> None:
        self.config = config or EyeWorldConfig()
        cfg = self.config
        self.scene: EyeScene = build_eye_model(cfg.scene)
        self.model = self.scene.model
        self.data = mujoco.MjData(self.model)
        self.clock = clock or SimClock()
        self.lock = threading.RLock()
        self.timestep_s = float(self.model.opt.timestep)
        self.width_px = cfg.scene.width_px
        self.height_px = cfg.scene.height_px
        self.fx_px = cfg.scene.fx_px
        self.frame_period_s = 1.0 / cfg.frame_rate_hz
        self.frame_latency_s = self.frame_period_s if cfg.frame_latency_s is None else cfg.frame_latency_s
        self.imu_period_s = 1.0 / cfg.imu_rate_hz
        self._rng = np.random.default_rng(np.random.SeedSequence([cfg.scene.seed, 7]))
        n = cfg.imu_noise
        self._gyro_bias = self._rng.normal(0.0, n.gyro_bias_sd_rad_s, 3)
        self._accel_bias = self._rng.normal(0.0, n.accel_bias_sd_m_s2, 3)
        walk_rng = np.random.default_rng(np.random.SeedSequence([cfg.scene.seed, 11]))
        self._target_phase = walk_rng.uniform(0.0, 2.0 * math.pi, 4)
        self._t0 = self.clock.now()
        self._t = self._t0  # simulated time of data.time, on the clock
        self._steps = 0  # physics steps since _t0: _t = _t0 + steps * dt, never a drifting sum
        self._phi = 0.0  # the robot's unwrapped angle around the course [rad]
        self._eye_goal = np.zeros(3)
        self._eye_sp = np.zeros(3)
        self._eye_sp_rate = np.zeros(3)
        self._eye_speed = cfg.eye_max_speed_rad_s
        self._next_imu = self._t0
        self._next_frame = self._t0
        self._frame_index = 0
        self._imu_out: deque[ImuSample] = deque(maxlen=100_000)
        self._frames_in_flight: deque[Frame] = deque()
        self._frames_out: deque[Frame] = deque(maxlen=8)
        self._truth: dict[int, FrameTruth] = {}
        self._truth_order: deque[int] = deque()
        self._renderer: _EglRenderer | None = None
        self._blank = np.zeros((self.height_px, self.width_px, 3), dtype=np.uint8)
        self._blank.flags.writeable = False
        self.frames_rendered = 0
        self._place_target(self._t0)
        mujoco.mj_forward(self.model, self.data)

    # -- geometry -----------------------------------------------------------------------------
    @property
    def course_radius_m(self) -> float:
        return self.config.scene.course_radius_m

    def nominal_arc_m(self, t_s: float) -> float:
        """Where the robot should be along the lane at time ``t_s`` (settle, ramp up, cruise)."""
        v = self.config.drive_speed_m_s
        tau = t_s - self._t0 - DRIVE_SETTLE_S
        if tau <= 0.0:
            return 0.0
        if tau < DRIVE_RAMP_S:
            return 0.5 * v * tau * tau / DRIVE_RAMP_S
        return v * (tau - 0.5 * DRIVE_RAMP_S)

    def target_xyz_m(self, t_s: float) -> tuple[float, float, float]:
        """The target's torso centre in the world at time ``t_s`` [m]."""
        w = self.config.target
        tau = t_s - self._t0
        ph = self._target_phase
        ahead = w.ahead_m + w.ahead_swing_m * math.sin(2 * math.pi * w.ahead_hz * tau + ph[0])
        weave = w.weave_m[0] * math.sin(2 * math.pi * w.weave_hz[0] * tau + ph[1]) + w.weave_m[1] * math.sin(
            2 * math.pi * w.weave_hz[1] * tau + ph[2]
        )
        s = self.nominal_arc_m(t_s) + ahead
        r = self.course_radius_m + weave
        x, y, _ = lane_point(r, s * r / self.course_radius_m)
        ground = self.scene.terrain.height_at(x, y)
        bob = w.bob_m * math.sin(2 * math.pi * w.bob_hz * tau + ph[3])
        return x, y, ground + TARGET_TORSO_HEIGHT_M + bob

    def _place_target(self, t_s: float) -> None:
        x, y, z = self.target_xyz_m(t_s)
        mid = self.scene.target_mocap
        self.data.mocap_pos[mid] = (x, y, z)
        heading = math.atan2(y, x) + math.pi / 2.0  # walking along the lane, back to the robot
        self.data.mocap_quat[mid] = (math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2))

    # -- the robot's driver ---------------------------------------------------------------------
    def _drive(self, t_s: float) -> None:
        sc, d = self.scene, self.data
        pos = d.xpos[sc.base_body]
        xmat = d.xmat[sc.base_body].reshape(3, 3)
        yaw = math.atan2(float(xmat[1, 0]), float(xmat[0, 0]))
        phi = math.atan2(float(pos[1]), float(pos[0]))
        self._phi += (phi - self._phi + math.pi) % (2 * math.pi) - math.pi
        radius = self.course_radius_m
        cross = math.hypot(float(pos[0]), float(pos[1])) - radius  # > 0: outside the lane's centre
        heading_err = (yaw - (phi + math.pi / 2.0) + math.pi) % (2 * math.pi) - math.pi
        s_nom = self.nominal_arc_m(t_s)
        v_nom = self.config.drive_speed_m_s if s_nom > 0.0 else 0.0
        if t_s - self._t0 - DRIVE_SETTLE_S < DRIVE_RAMP_S:
            v_nom *= max(0.0, t_s - self._t0 - DRIVE_SETTLE_S) / DRIVE_RAMP_S
        v = max(
            0.0,
            min(1.6 * self.config.drive_speed_m_s, v_nom + DRIVE_K_PROGRESS * (s_nom - self._phi * radius)),
        )
        if s_nom <= 0.0:
            v = 0.0
        omega = v / radius - DRIVE_K_HEADING * heading_err + DRIVE_K_CROSS * cross
        omega = max(-1.0, min(1.0, omega)) if v > 0.0 else 0.0
        half = TRACK_HALF_WIDTH_M * SKID_FACTOR
        left = (v - omega * half) / WHEEL_RADIUS_M
        right = (v + omega * half) / WHEEL_RADIUS_M
        d.ctrl[list(sc.drive_left)] = left
        d.ctrl[list(sc.drive_right)] = right

    # -- the eye's servos ---------------------------------------------------------------------------
    def set_eye_goal(self, angles: EyeAngles, max_speed_rad_s: float) -> None:
        """Command the eye (angles already clamped to the workspace by the device)."""
        with self.lock:
            self._eye_goal = np.array(angles, dtype=np.float64)
            self._eye_speed = max(0.0, min(max_speed_rad_s, self.config.eye_max_speed_rad_s))

    def hold_eye(self) -> EyeAngles:
        """Hold the eye where it is now (the set-point jumps to the measured orientation)."""
        with self.lock:
            here = self.eye_angles()
            self._eye_goal = np.array(here)
            self._eye_sp = np.array(here)
            self._eye_sp_rate[:] = 0.0
            return here

    def _servo(self) -> None:
        """One step of the set-point generator and the servos' command.

        The set-point heads for the goal (a straight line in angle space) as fast as the speed
        limit and ``EYE_MAX_ACCEL_RAD_S2`` allow, braking in time to stop on it; the servos get it
        with its rate (see ``ctrl`` below)."""
        dt = self.timestep_s
        a_max = EYE_MAX_ACCEL_RAD_S2
        delta = self._eye_goal - self._eye_sp
        dist = float(np.linalg.norm(delta))
        v = self._eye_sp_rate
        if dist <= a_max * dt * dt and float(np.linalg.norm(v)) <= a_max * dt:
            self._eye_sp = self._eye_goal.copy()
            self._eye_sp_rate = np.zeros(3)
            acc = -v / dt
        else:
            # The fastest speed from which a constant a_max still stops on the goal (discrete time).
            brake = a_max * dt * (math.sqrt(0.25 + 2.0 * dist / (a_max * dt * dt)) - 0.5)
            want = delta * (min(self._eye_speed, brake) / dist) if dist > 0.0 else np.zeros(3)
            dv = want - v
            dv_norm = float(np.linalg.norm(dv))
            if dv_norm > a_max * dt:
                dv *= a_max * dt / dv_norm
            self._eye_sp_rate = v + dv
            self._eye_sp = self._eye_sp + self._eye_sp_rate * dt
            acc = dv / dt
        # A servo drive's PD on the set-point error with rate and inertia feed-forward:
        # u = kp (sp - q) + kv (sp_rate - q_rate) + I_nominal sp_acc. MuJoCo's position actuator
        # gives kp (ctrl - q) - kv q_rate, so the feed-forwards go in as ctrl's lead.
        self.data.ctrl[list(self.scene.eye_actuators)] = (
            self._eye_sp
            + (EYE_KV_NM_S_RAD / EYE_KP_NM_RAD) * self._eye_sp_rate
            + (EYE_NOMINAL_INERTIA / EYE_KP_NM_RAD) * acc
        )

    def eye_angles(self) -> EyeAngles:
        with self.lock:
            q = self.data.qpos[list(self.scene.eye_qpos_adr)]
            return EyeAngles(float(q[0]), float(q[1]), float(q[2]))

    def eye_rates_rad_s(self) -> tuple[float, float, float]:
        with self.lock:
            w = self.data.qvel[list(self.scene.eye_dof_adr)]
            return float(w[0]), float(w[1]), float(w[2])

    def eye_setpoint(self) -> EyeAngles:
        with self.lock:
            return EyeAngles(*(float(a) for a in self._eye_sp))

    # -- observations --------------------------------------------------------------------------------
    def base_angular_velocity_rad_s(self) -> Vec3:
        """The base's true angular velocity in its own frame (what a perfect gyro reads) [rad/s]."""
        with self.lock:
            w = self.data.qvel[self.scene.base_dof_adr + 3 : self.scene.base_dof_adr + 6]
            return Vec3(float(w[0]), float(w[1]), float(w[2]))

    def base_rpy_rad(self) -> tuple[float, float, float]:
        with self.lock:
            return rpy_of(self.data.xmat[self.scene.base_body])

    def base_xyz_m(self) -> tuple[float, float, float]:
        with self.lock:
            p = self.data.xpos[self.scene.base_body]
            return float(p[0]), float(p[1]), float(p[2])

    def project_target_px(self) -> tuple[float, float, bool]:
        """The target's torso centre in the eye camera's image now: (u, v, in front of the camera)."""
        with self.lock:
            return self._project(self.data.site_xpos[self.scene.target_site])

    def _project(self, point: FloatArray) -> tuple[float, float, bool]:
        cam = self.scene.camera
        pos = self.data.cam_xpos[cam]
        rot = self.data.cam_xmat[cam].reshape(3, 3)
        xc, yc, zc = rot.T @ (np.asarray(point) - pos)
        depth = -float(zc)
        if depth <= 1e-6:
            return math.nan, math.nan, False
        u = (self.width_px - 1) / 2.0 + self.fx_px * float(xc) / depth
        v = (self.height_px - 1) / 2.0 - self.fx_px * float(yc) / depth
        return u, v, True

    def _target_direction(self) -> tuple[float, float, float]:
        d = self.data.site_xpos[self.scene.target_site] - self.data.site_xpos[self.scene.eye_site]
        d = d / float(np.linalg.norm(d))
        return float(d[0]), float(d[1]), float(d[2])

    def _torso_box_px(self) -> tuple[float, float, float, float]:
        g = self.scene.torso_geom
        pos, rot = self.data.geom_xpos[g], self.data.geom_xmat[g].reshape(3, 3)
        half = self.model.geom_size[g]
        corners = [
            pos + rot @ (half * np.array([sx, sy, sz])) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)
        ]
        pts = [self._project(c) for c in corners]
        us = [p[0] for p in pts if p[2]]
        vs = [p[1] for p in pts if p[2]]
        if len(us) < 8:
            return (math.nan, math.nan, math.nan, math.nan)
        return (min(us), min(vs), max(us) - min(us), max(vs) - min(vs))

    def truth(self, frame_index: int) -> FrameTruth | None:
        """The truth at a frame's exposure (kept for the last 10 000 frames)."""
        with self.lock:
            return self._truth.get(frame_index)

    def warning_counts(self) -> dict[str, int]:
        """MuJoCo's warning counters (all zero in a healthy run), by warning name."""
        with self.lock:
            return {
                mujoco.mjtWarning(w).name: int(self.data.warning[w].number)
                for w in range(len(self.data.warning))
                if int(self.data.warning[w].number) > 0
            }

    # -- time -------------------------------------------------------------------------------------------
    def advance_to(self, t_s: float) -> None:
        """Step the world to simulated time ``t_s`` (whole physics steps; never backwards)."""
        with self.lock:
            dt = self.timestep_s
            while self._steps < math.floor((t_s - self._t0) / dt + 1e-6):
                self._drive(self._t)
                self._place_target(self._t)
                self._servo()
                mujoco.mj_step(self.model, self.data)
                t_obs = self._t
                self._steps += 1
                self._t = self._t0 + self._steps * dt
                self.clock.advance_to(self._t)
                if not np.isfinite(self.data.qacc).all():
                    raise DeviceError(
                        f"the eye scene diverged at t = {t_obs:.3f} s (non-finite accelerations)"
                    )
                while self._next_imu <= t_obs + 1e-9:
                    self._imu_out.append(self._sample_imu(t_obs))
                    self._next_imu += self.imu_period_s
                while self._next_frame <= t_obs + 1e-9:
                    self._expose(t_obs)
                    self._next_frame += self.frame_period_s
                while self._frames_in_flight and self._frames_in_flight[0].t_s <= self._t + 1e-9:
                    self._frames_out.append(self._frames_in_flight.popleft())

    def now(self) -> float:
        with self.lock:
            return self._t

    def _sample_imu(self, t_obs: float) -> ImuSample:
        n, sc, d = self.config.imu_noise, self.scene, self.data
        rate = 1.0 / self.imu_period_s
        if n.gyro_bias_walk_rad_s2_rthz > 0.0:
            self._gyro_bias += self._rng.normal(
                0.0, n.gyro_bias_walk_rad_s2_rthz * math.sqrt(self.imu_period_s), 3
            )
        gyro = d.sensordata[sc.gyro_adr : sc.gyro_adr + 3] + self._gyro_bias
        gyro = gyro + self._rng.normal(0.0, n.gyro_density_rad_s_rthz * math.sqrt(rate), 3)
        acc = d.sensordata[sc.accel_adr : sc.accel_adr + 3] + self._accel_bias
        acc = acc + self._rng.normal(0.0, n.accel_density_m_s2_rthz * math.sqrt(rate), 3)
        return ImuSample(t_obs, Vec3(*(float(g) for g in gyro)), Vec3(*(float(a) for a in acc)))

    def _expose(self, t_obs: float) -> None:
        index = self._frame_index
        self._frame_index += 1
        u, v, front = self._project(self.data.site_xpos[self.scene.target_site])
        inside = front and -0.5 <= u <= self.width_px - 0.5 and -0.5 <= v <= self.height_px - 0.5
        q = self.data.qpos[list(self.scene.eye_qpos_adr)]
        arrival = t_obs + self.frame_latency_s
        self._truth[index] = FrameTruth(
            index,
            t_obs,
            arrival,
            (u, v),
            inside,
            self._torso_box_px(),
            EyeAngles(float(q[0]), float(q[1]), float(q[2])),
            rpy_of(self.data.xmat[self.scene.base_body]),
            self._target_direction(),
        )
        self._truth_order.append(index)
        while len(self._truth_order) > 10_000:
            self._truth.pop(self._truth_order.popleft(), None)
        image: npt.NDArray[np.uint8] = self._blank
        if self.config.render:
            if self._renderer is None:
                self._renderer = _EglRenderer(self.model, self.width_px, self.height_px)
            image = self._renderer.render(self.model, self.data, self.scene.camera)
            self.frames_rendered += 1
        self._frames_in_flight.append(Frame(arrival, image, index))

    def drain_imu(self) -> list[ImuSample]:
        with self.lock:
            out = list(self._imu_out)
            self._imu_out.clear()
            return out

    def drain_frames(self) -> list[Frame]:
        with self.lock:
            out = list(self._frames_out)
            self._frames_out.clear()
            return out

    def close(self) -> None:
        with self.lock:
            if self._renderer is not None:
                self._renderer.close()
                self._renderer = None
