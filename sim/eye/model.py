"""The MJCF of the bionic-eye scene, built in code from ``EyeSceneParams`` and a seed.

What is in it (MuJoCo's metres, radians and seconds; world z up):

- **Course**: a circular lane of radius ``course_radius_m`` around the world origin on a height
  field (``cell_m`` cells): smooth mounds and dips of a few centimetres (the "oscillatory posture
  changes with lower frequency" of the paper's Sec. 5), a few millimetres of gravel roughness, and
  rigid laths (boxes 2-4.5 cm high) lying across the lane at random angles every 0.8-1.8 m (the
  "rigid bumps and pulse jitter"). The first ``flat_start_m`` of the lane is flat so the robot
  settles before the first bump. Everything but the lane stays flat.
- **Base**: a tracked robot approximated as a skid-steer chassis (16 kg, 0.6 x 0.4 m) on six road
  wheels per side (spheres of 5.5 cm radius, 10.4 cm apart: a track's bogies), each on a sprung
  slide joint (bogie suspension, ~7 Hz) and a hinge driven by a velocity servo; a side's wheels
  get one speed, as a track would. An ``imu`` site on the chassis carries MuJoCo's gyro and
  accelerometer (the device adds noise and bias).
- **Eye**: on a mast, the eye's centre ``O`` 0.39 m above the chassis centre. The 3-DOF SPM is
  modelled by its output kinematics (see ``sim.eye.world`` for why): three hinges through ``O``,
  pan about the base's z, tilt about the panned y, roll about the tilted x, so the eye's
  orientation is R = Rz(pan) Ry(tilt) Rx(roll) (``backend.types.EyeAngles``), each driven by a
  position servo. The camera ``eye_cam`` sits at ``O`` with its optical axis along the eyeball's
  +x, image right along -y and image up along +z; its fovy follows from ``fx_px``. The eye's own
  geoms are in geom group ``EYE_GEOM_GROUP``, hidden from the eye camera.
- **Target**: a person-like mocap figure (checked red and yellow shirt, skin head, dark trousers)
  whose torso centre is the site ``target_centre``; ``sim.eye.world`` walks it ahead of the robot.

Rendering is cheap on purpose: no shadows, no multisampling (software Mesa renders a 320 x 240
frame of this scene in a few milliseconds that way, ~20x slower with MuJoCo's defaults).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

EYE_GEOM_GROUP = 3
# The collision height field is drawn by no renderer: a coarse copy (``VISUAL_CELL_M``) is what
# cameras see (the fine one's triangles cost ~50 ms a frame in software rendering).
COLLISION_GEOM_GROUP = 4
VISUAL_CELL_M = 0.25
# Collision classes: terrain and obstacles collide with the robot's wheels and chassis only.
_TERRAIN_CONTYPE, _TERRAIN_CONAFFINITY = 2, 1
_ROBOT_CONTYPE, _ROBOT_CONAFFINITY = 1, 2

WHEELS_PER_SIDE = 6
WHEEL_RADIUS_M = 0.055
WHEEL_X_SPAN_M = 0.52
TRACK_HALF_WIDTH_M = 0.24
WHEEL_Z_M = -0.05  # wheel centre below the chassis centre (suspension at rest length)
CHASSIS_HALF_M = (0.30, 0.20, 0.06)
CHASSIS_MASS_KG = 16.0
WHEEL_MASS_KG = 0.25
# Bogie suspension: stiffness [N/m] and damping [N s/m] per wheel, travel [m].
SUSPENSION_K_N_M = 4000.0
SUSPENSION_C_N_S_M = 40.0
SUSPENSION_TRAVEL_M = 0.025
# Drive servo per wheel: torque = kv (w_cmd - w), clipped to the motor's torque.
DRIVE_KV_NM_S = 1.5
DRIVE_MAX_TORQUE_NM = 3.0
# Eye centre O relative to the chassis centre [m].
EYE_OFFSET_M = (0.18, 0.0, 0.39)
IMU_OFFSET_M = (0.0, 0.0, CHASSIS_HALF_M[2])
# Eye servos: the moving part (eyeball, camera, upper platform) and the motors' reflected inertia
# (armature) per axis [kg m^2], position gain [N m/rad] and damping [N m s/rad], torque limit [N m].
EYE_MASS_KG = 0.15
EYE_INERTIA_KG_M2 = 1.2e-4
EYE_ARMATURE_KG_M2 = 2.0e-4
EYE_KP_NM_RAD = 1.2
EYE_KV_NM_S_RAD = 0.030
EYE_MAX_TORQUE_NM = 0.6
EYE_JOINTS = ("eye_pan", "eye_tilt", "eye_roll")
# Target figure: torso centre height above the ground under it [m].
TARGET_TORSO_HEIGHT_M = 0.80


@dataclass(frozen=True)
class EyeSceneParams:
    """Everything that shapes the scene. The defaults are the benchmark's course."""

    seed: int = 0
    course_radius_m: float = 7.0
    lane_half_width_m: float = 0.9
    cell_m: float = 0.05
    flat_start_m: float = 1.0
    # Smooth mounds (Gaussian, sigma 0.25-0.6 m) per metre of lane, and their height range [m].
    mounds_per_m: float = 0.8
    mound_height_m: tuple[float, float] = (-0.03, 0.06)
    roughness_m: float = 0.004
    # Rigid laths across the lane: gaps, heights, widths [m] and yaw from the lane's normal [rad].
    lath_gap_m: tuple[float, float] = (0.8, 1.8)
    lath_height_m: tuple[float, float] = (0.02, 0.045)
    lath_width_m: tuple[float, float] = (0.04, 0.08)
    lath_length_m: float = 1.3
    lath_yaw_rad: float = math.radians(35.0)
    timestep_s: float = 0.002
    # The eye's camera.
    width_px: int = 320
    height_px: int = 240
    fx_px: float = 300.0

    @property
    def fovy_deg(self) -> float:
        """MuJoCo's vertical field of view for square pixels of focal length ``fx_px``."""
        return math.degrees(2.0 * math.atan(0.5 * self.height_px / self.fx_px))

    @property
    def half_extent_m(self) -> float:
        return self.course_radius_m + self.lane_half_width_m + 1.0


@dataclass(frozen=True)
class Lath:
    centre_m: tuple[float, float, float]
    yaw_rad: float
    half_size_m: tuple[float, float, float]


@dataclass
class Terrain:
    """The height field's heights [m] on a regular grid: ``heights[row, col]`` at
    ``y = -half + row * cell``, ``x = -half + col * cell`` (MuJoCo's row order)."""

    heights_m: FloatArray
    half_extent_m: float
    cell_m: float
    laths: list[Lath] = field(default_factory=list)

    def height_at(self, x_m: float, y_m: float) -> float:
        """Bilinear height of the field (not the laths) at (x, y), as MuJoCo's triangles give it
        to within the triangulation's diagonal."""
        n = self.heights_m.shape[0]
        fx = (x_m + self.half_extent_m) / self.cell_m
        fy = (y_m + self.half_extent_m) / self.cell_m
        c = min(max(int(math.floor(fx)), 0), n - 2)
        r = min(max(int(math.floor(fy)), 0), n - 2)
        tx = min(max(fx - c, 0.0), 1.0)
        ty = min(max(fy - r, 0.0), 1.0)
        h = self.heights_m
        return float(
            (1 - ty) * ((1 - tx) * h[r, c] + tx * h[r, c + 1])
            + ty * ((1 - tx) * h[r + 1, c] + tx * h[r + 1, c + 1])
        )


def lane_point(radius_m: float, s_m: float) -> tuple[float, float, float]:
    """The lane's centre line at arc length ``s_m`` (counter-clockwise from (R, 0)): x, y, heading."""
    phi = s_m / radius_m
    return radius_m * math.cos(phi), radius_m * math.sin(phi), phi + math.pi / 2.0


def make_terrain(p: EyeSceneParams) -> Terrain:
    """Heights of the course and its laths, from ``p.seed`` (same seed, same course)."""
    rng = np.random.default_rng(np.random.SeedSequence([p.seed, 2002]))
    half = p.half_extent_m
    n = int(round(2.0 * half / p.cell_m)) + 1
    axis = np.linspace(-half, half, n)
    xx, yy = np.meshgrid(axis, axis)  # xx[row, col] = x of col, yy[row, col] = y of row
    rr = np.hypot(xx, yy)
    phi = np.mod(np.arctan2(yy, xx), 2.0 * math.pi)
    s = phi * p.course_radius_m  # arc length of each cell's nearest lane point
    lane = np.abs(rr - p.course_radius_m) <= p.lane_half_width_m + 0.3
    circumference = 2.0 * math.pi * p.course_radius_m
    # Fade everything in after the flat start and out before the lap closes.
    ramp = np.clip((s - p.flat_start_m) / 0.5, 0.0, 1.0) * np.clip((circumference - 0.3 - s) / 0.3, 0.0, 1.0)
    radial = np.clip((p.lane_half_width_m + 0.3 - np.abs(rr - p.course_radius_m)) / 0.3, 0.0, 1.0)
    h = np.zeros((n, n))
    n_mounds = int(round(p.mounds_per_m * (circumference - p.flat_start_m)))
    for _ in range(n_mounds):
        ms = rng.uniform(p.flat_start_m, circumference)
        mr = p.course_radius_m + rng.uniform(-p.lane_half_width_m, p.lane_half_width_m)
        mx, my = mr * math.cos(ms / p.course_radius_m), mr * math.sin(ms / p.course_radius_m)
        sigma = rng.uniform(0.25, 0.6)
        amp = rng.uniform(*p.mound_height_m)
        box = (np.abs(xx - mx) < 3 * sigma) & (np.abs(yy - my) < 3 * sigma)
        h[box] += amp * np.exp(-((xx[box] - mx) ** 2 + (yy[box] - my) ** 2) / (2 * sigma**2))
    rough = rng.uniform(-p.roughness_m, p.roughness_m, size=(n, n))
    h += rough
    h *= ramp * radial * lane
    laths: list[Lath] = []
    s_at = p.flat_start_m + rng.uniform(0.2, 0.8)
    while s_at < circumference - p.lath_gap_m[0]:
        off = rng.uniform(-0.15, 0.15)
        lx, ly, heading = lane_point(
            p.course_radius_m + off, s_at * (p.course_radius_m + off) / p.course_radius_m
        )
        yaw = heading + math.pi / 2.0 + rng.uniform(-p.lath_yaw_rad, p.lath_yaw_rad)  # across the lane
        height = rng.uniform(*p.lath_height_m)
        width = rng.uniform(*p.lath_width_m)
        laths.append(Lath((lx, ly, height), yaw, (p.lath_length_m / 2.0, width / 2.0, height)))
        s_at += rng.uniform(*p.lath_gap_m)
    terrain = Terrain(h, half, p.cell_m)
    # Seat each lath: its top ``height`` above the ground at its centre, its bottom 1 cm below the
    # lowest ground along it (no gap to drop a wheel into).
    seated: list[Lath] = []
    for lath in laths:
        cx, cy, height = lath.centre_m
        ux, uy = math.cos(lath.yaw_rad), math.sin(lath.yaw_rad)
        along = np.linspace(-lath.half_size_m[0], lath.half_size_m[0], 9)
        ground = [terrain.height_at(cx + a * ux, cy + a * uy) for a in along]
        top = terrain.height_at(cx, cy) + height
        bottom = min(ground) - 0.01
        half_h = (top - bottom) / 2.0
        seated.append(
            Lath((cx, cy, bottom + half_h), lath.yaw_rad, (lath.half_size_m[0], lath.half_size_m[1], half_h))
        )
    terrain.laths = seated
    return terrain


def _wheels_xml() -> str:
    out = []
    xs = np.linspace(-WHEEL_X_SPAN_M / 2.0, WHEEL_X_SPAN_M / 2.0, WHEELS_PER_SIDE)
    for side, y in (("L", TRACK_HALF_WIDTH_M), ("R", -TRACK_HALF_WIDTH_M)):
        for i, x in enumerate(xs):
            out.append(
                f"""
      <body name="wheel_{side}{i}" pos="{x:.4f} {y:.4f} {WHEEL_Z_M}">
        <joint name="susp_{side}{i}" type="slide" axis="0 0 1" stiffness="{SUSPENSION_K_N_M}"
               damping="{SUSPENSION_C_N_S_M}" range="{-SUSPENSION_TRAVEL_M} {SUSPENSION_TRAVEL_M}" limited="true"
               springref="0"/>
        <joint name="spin_{side}{i}" type="hinge" axis="0 1 0" damping="0.01"/>
        <geom name="wheel_{side}{i}" type="sphere" size="{WHEEL_RADIUS_M}" mass="{WHEEL_MASS_KG}"
              material="rubber" contype="{_ROBOT_CONTYPE}" conaffinity="{_ROBOT_CONAFFINITY}"/>
      </body>"""
            )
    return "".join(out)


def _drive_actuators_xml() -> str:
    out = []
    for side in ("L", "R"):
        for i in range(WHEELS_PER_SIDE):
            out.append(
                f'    <velocity name="drive_{side}{i}" joint="spin_{side}{i}" kv="{DRIVE_KV_NM_S}" '
                f'forcerange="{-DRIVE_MAX_TORQUE_NM} {DRIVE_MAX_TORQUE_NM}" forcelimited="true"/>\n'
            )
    return "".join(out)


def _laths_xml(terrain: Terrain) -> str:
    out = []
    for i, lath in enumerate(terrain.laths):
        x, y, z = lath.centre_m
        hx, hy, hz = lath.half_size_m
        out.append(
            f'    <geom name="lath{i}" type="box" pos="{x:.4f} {y:.4f} {z:.4f}" size="{hx:.4f} {hy:.4f} {hz:.4f}" '
            f'euler="0 0 {lath.yaw_rad:.5f}" material="wood" contype="{_TERRAIN_CONTYPE}" '
            f'conaffinity="{_TERRAIN_CONAFFINITY}"/>\n'
        )
    return "".join(out)


def eye_scene_xml(p: EyeSceneParams, terrain: Terrain) -> str:
    """The scene's MJCF; the height field's heights are filled in after compiling (``build_eye_model``)."""
    half = terrain.half_extent_m
    hmin = float(terrain.heights_m.min())
    elev = max(float(terrain.heights_m.max()) - hmin, 1e-3)
    n = terrain.heights_m.shape[0]
    nv = _visual_rows(p)
    g = EYE_GEOM_GROUP
    ex, ey, ez = EYE_OFFSET_M
    eye_i = EYE_INERTIA_KG_M2
    x0, y0, heading0 = lane_point(p.course_radius_m, 0.0)
    start_z = WHEEL_RADIUS_M - WHEEL_Z_M + 0.02
    qw, qz = math.cos(heading0 / 2.0), math.sin(heading0 / 2.0)
    return f"""
<mujoco model="bionic_eye_course">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{p.timestep_s}" integrator="implicitfast"/>
  <visual>
    <global offwidth="{max(p.width_px, 640)}" offheight="{max(p.height_px, 480)}"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.05 0.05 0.05"/>
    <map znear="0.002" zfar="10"/>
  </visual>
  <statistic extent="{2 * half:.3f}" center="0 0 0"/>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.68 0.85" rgb2="0.92 0.94 0.97"
             width="128" height="128"/>
    <texture name="ground" type="2d" builtin="checker" mark="random" random="0.25" rgb1="0.46 0.42 0.35"
             rgb2="0.40 0.37 0.31" markrgb="0.30 0.27 0.22" width="256" height="256"/>
    <material name="ground" texture="ground" texrepeat="{2 * half / 2.0:.1f} {2 * half / 2.0:.1f}"/>
    <material name="wood" rgba="0.55 0.38 0.2 1"/>
    <material name="rubber" rgba="0.12 0.12 0.12 1"/>
    <material name="chassis" rgba="0.25 0.35 0.3 1"/>
    <texture name="shirt" type="cube" builtin="checker" rgb1="0.85 0.12 0.1" rgb2="0.95 0.78 0.12"
             width="64" height="64"/>
    <material name="shirt" texture="shirt" texrepeat="3 3"/>
    <material name="skin" rgba="0.87 0.67 0.53 1"/>
    <material name="trousers" rgba="0.12 0.15 0.35 1"/>
    <material name="eye_white" rgba="0.92 0.92 0.9 1"/>
    <hfield name="terrain" nrow="{n}" ncol="{n}" size="{half:.4f} {half:.4f} {elev:.5f} 0.1"/>
    <hfield name="terrain_visual" nrow="{nv}" ncol="{nv}" size="{half:.4f} {half:.4f} {elev:.5f} 0.1"/>
  </asset>
  <default>
    <geom friction="1.0 0.01 0.001"/>
  </default>
  <worldbody>
    <light directional="true" dir="-0.3 0.2 -1" diffuse="0.6 0.6 0.58" specular="0.1 0.1 0.1" castshadow="false"/>
    <geom name="terrain" type="hfield" hfield="terrain" pos="0 0 {hmin:.5f}" material="ground"
          contype="{_TERRAIN_CONTYPE}" conaffinity="{_TERRAIN_CONAFFINITY}" group="{COLLISION_GEOM_GROUP}"/>
    <geom name="terrain_visual" type="hfield" hfield="terrain_visual" pos="0 0 {hmin:.5f}" material="ground"
          contype="0" conaffinity="0"/>
    <geom name="far_ground" type="plane" size="60 60 5" pos="0 0 -0.003" material="ground" contype="0"
          conaffinity="0"/>
{_laths_xml(terrain)}
    <body name="base" pos="{x0:.4f} {y0:.4f} {start_z:.4f}" quat="{qw:.6f} 0 0 {qz:.6f}">
      <freejoint name="base"/>
      <geom name="chassis" type="box" size="{CHASSIS_HALF_M[0]} {CHASSIS_HALF_M[1]} {CHASSIS_HALF_M[2]}"
            mass="{CHASSIS_MASS_KG}" material="chassis" contype="{_ROBOT_CONTYPE}" conaffinity="{_ROBOT_CONAFFINITY}"/>
      <site name="imu" pos="{IMU_OFFSET_M[0]} {IMU_OFFSET_M[1]} {IMU_OFFSET_M[2]}" size="0.01"/>
      <geom name="mast" type="cylinder" fromto="{ex} {ey} {CHASSIS_HALF_M[2]} {ex} {ey} {ez - 0.04}" size="0.012"
            mass="0.4" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0" group="{g}"/>
      <body name="eye_socket" pos="{ex} {ey} {ez}">
        <geom name="eye_frame" type="box" size="0.02 0.035 0.005" pos="-0.01 0 -0.035" mass="0.05"
              rgba="0.4 0.4 0.45 1" contype="0" conaffinity="0" group="{g}"/>
        <body name="eye_pan">
          <joint name="eye_pan" type="hinge" axis="0 0 1" armature="{EYE_ARMATURE_KG_M2}" damping="0.0005"/>
          <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
          <body name="eye_tilt">
            <joint name="eye_tilt" type="hinge" axis="0 1 0" armature="{EYE_ARMATURE_KG_M2}" damping="0.0005"/>
            <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
            <body name="eyeball">
              <joint name="eye_roll" type="hinge" axis="1 0 0" armature="{EYE_ARMATURE_KG_M2}" damping="0.0005"/>
              <inertial pos="0 0 0" mass="{EYE_MASS_KG}" diaginertia="{eye_i} {eye_i} {eye_i}"/>
              <geom name="eyeball" type="sphere" size="0.03" material="eye_white" contype="0" conaffinity="0"
                    group="{g}" mass="0"/>
              <geom name="iris" type="cylinder" size="0.012 0.002" pos="0.029 0 0" euler="0 1.5708 0"
                    rgba="0.15 0.3 0.5 1" contype="0" conaffinity="0" group="{g}" mass="0"/>
              <site name="eye_centre" size="0.005"/>
              <camera name="eye_cam" pos="0 0 0" xyaxes="0 -1 0 0 0 1" fovy="{p.fovy_deg:.6f}"/>
            </body>
          </body>
        </body>
      </body>
{_wheels_xml()}
    </body>
    <body name="target" mocap="true" pos="{x0:.3f} {y0 + 3:.3f} {TARGET_TORSO_HEIGHT_M}">
      <site name="target_centre" size="0.01"/>
      <geom name="torso" type="box" size="0.10 0.17 0.24" material="shirt" contype="0" conaffinity="0"/>
      <geom name="head" type="sphere" size="0.10" pos="0 0 0.37" material="skin" contype="0" conaffinity="0"/>
      <geom name="arm_l" type="capsule" fromto="0 0.21 0.2 0 0.23 -0.18" size="0.04" material="shirt"
            contype="0" conaffinity="0"/>
      <geom name="arm_r" type="capsule" fromto="0 -0.21 0.2 0 -0.23 -0.18" size="0.04" material="shirt"
            contype="0" conaffinity="0"/>
      <geom name="leg_l" type="capsule" fromto="0 0.08 -0.26 0 0.09 -0.74" size="0.055" material="trousers"
            contype="0" conaffinity="0"/>
      <geom name="leg_r" type="capsule" fromto="0 -0.08 -0.26 0 -0.09 -0.74" size="0.055" material="trousers"
            contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
{_drive_actuators_xml()}
    <position name="eye_pan" joint="eye_pan" kp="{EYE_KP_NM_RAD}" kv="{EYE_KV_NM_S_RAD}"
              forcerange="{-EYE_MAX_TORQUE_NM} {EYE_MAX_TORQUE_NM}" forcelimited="true"/>
    <position name="eye_tilt" joint="eye_tilt" kp="{EYE_KP_NM_RAD}" kv="{EYE_KV_NM_S_RAD}"
              forcerange="{-EYE_MAX_TORQUE_NM} {EYE_MAX_TORQUE_NM}" forcelimited="true"/>
    <position name="eye_roll" joint="eye_roll" kp="{EYE_KP_NM_RAD}" kv="{EYE_KV_NM_S_RAD}"
              forcerange="{-EYE_MAX_TORQUE_NM} {EYE_MAX_TORQUE_NM}" forcelimited="true"/>
  </actuator>
  <sensor>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_accel" site="imu"/>
  </sensor>
</mujoco>
"""


def _visual_rows(p: EyeSceneParams) -> int:
    return int(round(2.0 * p.half_extent_m / VISUAL_CELL_M)) + 1


def _coarse_heights(terrain: Terrain, rows: int) -> FloatArray:
    axis = np.linspace(-terrain.half_extent_m, terrain.half_extent_m, rows)
    return np.array([[terrain.height_at(float(x), float(y)) for x in axis] for y in axis])


@dataclass
class EyeScene:
    """A compiled scene: the model, its terrain and the ids the world needs."""

    model: mujoco.MjModel
    terrain: Terrain
    params: EyeSceneParams
    base_body: int
    base_qpos_adr: int
    base_dof_adr: int
    eye_qpos_adr: tuple[int, int, int]
    eye_dof_adr: tuple[int, int, int]
    eye_actuators: tuple[int, int, int]
    drive_left: tuple[int, ...]
    drive_right: tuple[int, ...]
    target_mocap: int
    target_site: int
    torso_geom: int
    eye_site: int
    imu_site: int
    camera: int
    gyro_adr: int
    accel_adr: int


def build_eye_model(p: EyeSceneParams | None = None) -> EyeScene:
    """Compile the scene for ``p`` (defaults: the benchmark course) with its height field filled in."""
    p = p or EyeSceneParams()
    terrain = make_terrain(p)
    model = mujoco.MjModel.from_xml_string(eye_scene_xml(p, terrain))
    hmin = float(terrain.heights_m.min())
    elev = float(model.hfield_size[0, 2])
    fine = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, "terrain"))
    coarse = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, "terrain_visual"))
    for hf, heights in ((fine, terrain.heights_m), (coarse, _coarse_heights(terrain, _visual_rows(p)))):
        adr, rows, cols = int(model.hfield_adr[hf]), int(model.hfield_nrow[hf]), int(model.hfield_ncol[hf])
        model.hfield_data[adr : adr + rows * cols] = ((heights - hmin) / elev).astype(np.float32).ravel()

    def jid(name: str) -> int:
        return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name))

    def aid(name: str) -> int:
        return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name))

    def sid(name: str) -> int:
        return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name))

    def sensor_adr(name: str) -> int:
        return int(model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)])

    base_joint = jid("base")
    target_body = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "target"))
    return EyeScene(
        model=model,
        terrain=terrain,
        params=p,
        base_body=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")),
        base_qpos_adr=int(model.jnt_qposadr[base_joint]),
        base_dof_adr=int(model.jnt_dofadr[base_joint]),
        eye_qpos_adr=tuple(int(model.jnt_qposadr[jid(j)]) for j in EYE_JOINTS),  # type: ignore[arg-type]
        eye_dof_adr=tuple(int(model.jnt_dofadr[jid(j)]) for j in EYE_JOINTS),  # type: ignore[arg-type]
        eye_actuators=tuple(aid(j) for j in EYE_JOINTS),  # type: ignore[arg-type]
        drive_left=tuple(aid(f"drive_L{i}") for i in range(WHEELS_PER_SIDE)),
        drive_right=tuple(aid(f"drive_R{i}") for i in range(WHEELS_PER_SIDE)),
        target_mocap=int(model.body_mocapid[target_body]),
        target_site=sid("target_centre"),
        torso_geom=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "torso")),
        eye_site=sid("eye_centre"),
        imu_site=sid("imu"),
        camera=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "eye_cam")),
        gyro_adr=sensor_adr("imu_gyro"),
        accel_adr=sensor_adr("imu_accel"),
    )
