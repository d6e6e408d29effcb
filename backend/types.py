"""The samples, poses and commands that flow through Vergence.

Every sample carries ``t_s``: seconds on the one monotonic clock of the process
(``backend.clock``). Devices stamp samples on arrival; simulated devices stamp them
in simulated time, which the live console paces to the wall clock.

Units are in the field names. Lengths at the boundary are centimetres (the paper's
unit for the work volume and the calibration error); image positions are pixels
with the origin at the top-left pixel's centre (0-based), x right, y down.

World frame (the robot base frame, right-handed): origin at the arm's base on the
table top, y from the robot towards the participant, z up, so x points to the robot's
right, which is the participant's left. The participant sits on the +y side looking
towards -y (their left eye has the larger x).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import NamedTuple


class Vec3(NamedTuple):
    """A point or vector in centimetres (world frame unless a name says otherwise)."""

    x: float
    y: float
    z: float

    def __sub__(self, other: tuple[float, ...]) -> Vec3:
        return Vec3(self.x - other[0], self.y - other[1], self.z - other[2])

    def norm(self) -> float:
        return math.sqrt(self.x * self.x + self.y * self.y + self.z * self.z)

    def distance_to(self, other: tuple[float, float, float]) -> float:
        return (self - other).norm()


@dataclass(frozen=True, slots=True)
class PupilObs:
    """One eye camera's pupil observation.

    ``valid`` is False when no pupil was found (blink, wink, lost track); the
    position is then NaN. ``confidence`` in [0, 1] is the detector's own score.
    ``diameter_px`` is the fitted pupil's mean diameter (NaN when unknown); its
    collapse is what a partly closed lid looks like.

    ``cr_x_px, cr_y_px`` is the corneal reflection (glint, the first Purkinje image) of the
    camera's IR LED nearest the pupil, NaN where none was found or the tracker does not
    report one; ``cr_confidence`` in [0, 1] is the detector's score for it. Pupil minus
    glint moves with the eye's rotation but hardly with a small head translation, which is
    what lets a fixed-camera tracker tell the two apart.
    """

    x_px: float
    y_px: float
    valid: bool
    confidence: float = 1.0
    diameter_px: float = math.nan
    cr_x_px: float = math.nan
    cr_y_px: float = math.nan
    cr_confidence: float = 0.0

    @property
    def has_cr(self) -> bool:
        """Whether a glint was found with the pupil."""
        return self.valid and math.isfinite(self.cr_x_px) and math.isfinite(self.cr_y_px)

    @staticmethod
    def lost() -> PupilObs:
        return PupilObs(math.nan, math.nan, False, 0.0, math.nan)


@dataclass(frozen=True, slots=True)
class BinocularSample:
    """Both eye cameras' pupil observations for one frame pair."""

    t_s: float
    left: PupilObs
    right: PupilObs
    # The head pose paired with this frame pair (the newest at or before it), where a head
    # pose source is configured; None otherwise.
    head_pose: HeadPoseSample | None = None

    @property
    def both_valid(self) -> bool:
        return self.left.valid and self.right.valid


@dataclass(frozen=True, slots=True)
class MarkerSample:
    """Position of the calibration marker (the arm's end point, or a motion-capture marker)."""

    t_s: float
    xyz_cm: Vec3
    valid: bool = True


Mat3 = tuple[float, float, float, float, float, float, float, float, float]  # row-major rotation


def rotation_from_quat_wxyz(q: tuple[float, float, float, float]) -> Mat3:
    """A quaternion (w, x, y, z; normalised here) -> row-major rotation matrix."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


def quat_wxyz_from_rotation(m: tuple[float, ...]) -> tuple[float, float, float, float]:
    """A row-major rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    trace = m00 + m11 + m22
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    n = math.sqrt(sum(v * v for v in q))
    sign = -1.0 if q[0] < 0 else 1.0
    w, x, y, z = (sign * v / n for v in q)
    return (w, x, y, z)


@dataclass(frozen=True, slots=True)
class HeadPoseSample:
    """The participant's head pose in the targets' (world) frame, from motion capture or the
    simulated participant.

    ``position_cm`` is a point fixed to the head near the eyes and ``orientation_wxyz`` a unit
    quaternion for a head frame fixed to it; which point and frame does not matter, as long as
    calibration and live use share them (a rigid body's driver applies a once-measured offset).
    ``valid`` False (body not tracked): the pose is NaN.
    """

    t_s: float
    position_cm: Vec3
    orientation_wxyz: tuple[float, float, float, float]
    valid: bool = True

    @staticmethod
    def lost(t_s: float) -> HeadPoseSample:
        nan = math.nan
        return HeadPoseSample(t_s, Vec3(nan, nan, nan), (nan, nan, nan, nan), False)


@dataclass(frozen=True, slots=True)
class PlaneGazeSample:
    """A 2-D remote eye tracker's point of regard on the workspace plane (paper 001).

    In the plane's pixel frame Sigma_WS: origin at the workspace's upper left corner, x to
    the right, y down, as the paper maps gaze. ``valid`` False (blink, lost track): the
    position is NaN.
    """

    t_s: float
    x_px: float
    y_px: float
    valid: bool = True


@dataclass(frozen=True, slots=True)
class GazePoint:
    """Calibrated 3-D point of regard with its predictive standard deviation per axis."""

    t_s: float
    xyz_cm: Vec3
    sd_cm: Vec3

    @property
    def sd_norm_cm(self) -> float:
        """Radius of the 1-sigma uncertainty (root of the summed variances) [cm]."""
        return self.sd_cm.norm()


@dataclass(frozen=True, slots=True)
class WorkVolume:
    """Axis-aligned box in the world frame [cm]; paper 000: 40 x 30 x 20 cm (w x h x d)."""

    min_cm: Vec3
    max_cm: Vec3

    def contains(self, p: tuple[float, float, float], margin_cm: float = 0.0) -> bool:
        return all(
            lo - margin_cm <= v <= hi + margin_cm
            for v, lo, hi in zip(p, self.min_cm, self.max_cm, strict=True)
        )

    def clamp(self, p: tuple[float, float, float]) -> Vec3:
        return Vec3(*(min(max(v, lo), hi) for v, lo, hi in zip(p, self.min_cm, self.max_cm, strict=True)))

    @property
    def centre_cm(self) -> Vec3:
        return Vec3(*((lo + hi) / 2 for lo, hi in zip(self.min_cm, self.max_cm, strict=True)))

    @property
    def size_cm(self) -> Vec3:
        return Vec3(*(hi - lo for lo, hi in zip(self.min_cm, self.max_cm, strict=True)))


# The default work volume of paper 000 (40 cm wide in x, 20 cm deep in y, 30 cm high
# in z), in front of the arm base, from 1 cm above the table top so that objects on the
# table (centres 1.5-3 cm up) are inside it.
DEFAULT_WORK_VOLUME = WorkVolume(min_cm=Vec3(-20.0, 20.0, 1.0), max_cm=Vec3(20.0, 40.0, 31.0))


class GripperState(enum.Enum):
    OPEN = "open"
    CLOSED = "closed"
    MOVING = "moving"
    ABSENT = "absent"  # an arm without a gripper (the Panda with a wrist cuff, paper 001)


@dataclass(frozen=True, slots=True)
class ArmCommand:
    """A Cartesian set-point for the arm's end point (the marker / gripper centre).

    ``gripper_closed`` None leaves the gripper as it is. ``max_speed_cm_s`` is the
    speed limit the device must not exceed on its way there.
    """

    t_s: float
    xyz_cm: Vec3
    gripper_closed: bool | None = None
    max_speed_cm_s: float = 10.0


@dataclass(frozen=True, slots=True)
class ArmState:
    """What the arm reports: joints, end point, gripper, and whether it is still moving."""

    t_s: float
    joint_pos_rad: tuple[float, ...]
    ee_xyz_cm: Vec3
    gripper: GripperState
    moving: bool
    stopped: bool = False
    # Seconds by which ``t_s`` may misstate when the state was true (serial feedback is
    # jittery: paper 000 measured > 300 ms); 0 for simulated devices.
    timing_uncertainty_s: float = 0.0


class DeviceHealth(enum.Enum):
    DISCONNECTED = "disconnected"
    CONNECTING = "connecting"
    OK = "ok"
    DEGRADED = "degraded"
    FAULT = "fault"


@dataclass(frozen=True, slots=True)
class DeviceStatus:
    name: str
    kind: str
    health: DeviceHealth
    rate_hz: float = 0.0
    detail: str = ""
    extra: dict[str, float] = field(default_factory=dict)


# -- the bionic eye (paper 002) ------------------------------------------------------------
# The eye's orientation is a rotation of its camera about the SPM's centre O, as the angles
# (rad) about the camera-fixed axes of the paper's Fig. 3 / eq. (13): ``pan`` about the
# vertical z-axis (left/right), ``tilt`` about the transverse y-axis (up/down), ``roll`` about
# the optical x-axis (torsion). R = Rz(pan) @ Ry(tilt) @ Rx(roll); all zero looks straight ahead
# along the base's +x axis.


class EyeAngles(NamedTuple):
    pan_rad: float
    tilt_rad: float
    roll_rad: float


@dataclass(frozen=True, slots=True)
class ImuSample:
    """An IMU on the eye's (mobile) base: angular velocity and specific force, in the base frame."""

    t_s: float
    gyro_rad_s: Vec3
    accel_m_s2: Vec3


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One camera image: ``image`` is H x W x 3 uint8 in BGR order (OpenCV's), never written to."""

    t_s: float
    image: object  # numpy.ndarray; typed loosely so that backend.types needs no NumPy import
    frame_index: int = 0


@dataclass(frozen=True, slots=True)
class EyeCommand:
    """A set-point for the eye: the camera orientation relative to the base, with a speed limit.

    ``send`` returns the command actually sent, clamped to the SPM's reachable, non-singular
    workspace and its speed limit."""

    t_s: float
    angles: EyeAngles
    max_speed_rad_s: float = 6.0


@dataclass(frozen=True, slots=True)
class EyeState:
    """What the eye reports: its orientation (from the motors through the SPM's forward
    kinematics), the three motor angles, and whether it is moving or stopped."""

    t_s: float
    angles: EyeAngles
    motor_rad: tuple[float, float, float]
    moving: bool
    stopped: bool = False
