"""The simulated participant: a binocular eye model seen by two fixed eye cameras.

Geometry (world frame of ``backend.types``, cm; the participant sits at +y facing -y):
the head pose places the two eye rotation centres at +-IPD/2 along the head's x
axis; facing -y, the participant's left eye is on the +x side, the right eye on -x.
Each eye's *visual axis* comes from the oculomotor state (``sim.oculomotor``),
which converges both visual axes on the attended target. The *optical axis* is the
visual axis turned by the participant's angle kappa (fixed in the eye, carried
through Listing's law), and the pupil centre (entrance pupil) is where the optical
axis pierces a sphere of radius ``rotation_centre_to_pupil_mm`` about the rotation
centre. A pinhole camera per eye, fixed in the world in front of and below that
eye (GT3D is not head-mounted), projects the pupil centre into a 320 x 240 image
(origin at the top-left pixel's centre, x right, y down). The pupil diameter in px
is the entrance pupil's diameter foreshortened by the view angle. Each sample also carries
the glint: the LED's reflection off the cornea, a convex spherical mirror, at the point where
the law of reflection sends the LED's light into the camera (``corneal_reflection_point``).

The calibration code only ever sees these pixel observations and the marker: no
gaze angle or ground truth leaves this module except through the methods marked
"for tests".

Artefacts, each switchable in ``NoiseParams``: Gaussian pixel noise, rare outliers
(the corneal glint of the camera's IR LED taken for the pupil; its position is the
glint's real projection), spontaneous blinks and requested winks with partial lid
closure frames, random frame drops and short bursts per eye, slow head drift
(Ornstein-Uhlenbeck, in translation and rotation) relative to the fixed cameras,
and pupillary unrest. Every parameter, its unit and its source are listed in
``sim/PARTICIPANT.md`` and next to each field below.

Not modelled: corneal refraction of the apparent pupil position off-axis, pupil
centre shift with pupil size, blink-related eye movements, camera occlusion of the
view, lid occlusion in extreme downward gaze, torsion beyond Listing's law.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from backend.types import (
    DEFAULT_WORK_VOLUME,
    BinocularSample,
    HeadPoseSample,
    PupilObs,
    Vec3,
    quat_wxyz_from_rotation,
)
from sim.oculomotor import DesiredAngles, Oculomotor, OculomotorParams, RandomStream

logger = logging.getLogger(__name__)

EyeName = Literal["left", "right"]
StrabismusEye = Literal["none", "left", "right"]

_MM_PER_CM = 10.0
_DEG = math.pi / 180.0
_ZERO3 = Vec3(0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class NoiseParams:
    """Measurement noise, artefacts and random behaviour; ``zero()`` switches all of them off."""

    # Ellipse-fit centre noise of a 320x240 pupil detector; 0.3-0.5 px sd is typical of
    # dark-pupil trackers at ~10 px/mm (assumption; 0.4 px = 0.04 mm at the eye).
    pixel_noise_sd_px: float = 0.4
    diameter_noise_sd_px: float = 0.3
    confidence_jitter_sd: float = 0.02
    # Glint taken for the pupil: rare (assumed 0.2 % of frames per eye).
    outlier_prob_per_frame: float = 0.002
    # Centroid noise of the glint: a small saturated spot is located better than the pupil's
    # ellipse, ~0.2-0.3 px at this scale (assumption; Merchant et al. 1974, IEEE TBME 21:309
    # report the reflection as the more stable of the two features).
    glint_noise_sd_px: float = 0.25
    # Frames whose glint the detector misses although it is on the cornea (a lash over it, the
    # lid's edge, a second reflection taken instead): assumed 1 %.
    glint_miss_prob_per_frame: float = 0.01
    # Frames lost per eye (single drops and short bursts, independent eyes); ~1 % is
    # typical of low-cost trackers (assumption; Holmqvist et al. 2011, Eye Tracking, ch. 4
    # on data loss).
    data_loss_fraction: float = 0.01
    data_loss_single_frame_prob: float = 0.6
    data_loss_burst_max_frames: int = 10
    # Multiplies the participant's spontaneous blink rate (0 disables spontaneous blinks;
    # requested blinks and winks still happen).
    blink_rate_scale: float = 1.0
    # Head drift in a chin rest relative to the fixed cameras: OU process, stationary sd per
    # axis. A few tenths of a mm is an assumption (a chin/forehead rest limits but does not
    # stop head motion); STACK-NOTES: 0.2 mm of drift is ~1 deg of pupil-only gaze error.
    head_translation_sd_mm: float = 0.3
    head_rotation_sd_deg: float = 0.1
    head_drift_time_constant_s: float = 30.0
    # Pupillary unrest (hippus): slow diameter fluctuation of a few tenths of a mm
    # (Stark, Campbell & Atwood 1958, Nature 182:857); OU process.
    pupil_unrest_sd_mm: float = 0.1
    pupil_unrest_time_constant_s: float = 1.0
    # Scales every random part of the eye movements (drift, microsaccades, latency jitter,
    # saccade endpoint error, vergence noise); 0 gives deterministic dynamics.
    oculomotor_noise_scale: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not v >= 0:
                raise ValueError(f"NoiseParams.{f.name} must be >= 0, got {v}")
        if self.data_loss_fraction >= 0.5:
            raise ValueError(f"NoiseParams.data_loss_fraction must be < 0.5, got {self.data_loss_fraction}")
        if self.data_loss_burst_max_frames < 2:
            raise ValueError("NoiseParams.data_loss_burst_max_frames must be >= 2")
        if self.head_drift_time_constant_s <= 0 or self.pupil_unrest_time_constant_s <= 0:
            raise ValueError("NoiseParams time constants must be > 0")

    @classmethod
    def zero(cls) -> NoiseParams:
        """No noise, no artefacts, deterministic eye movements (requested blinks/winks still apply)."""
        return cls(
            pixel_noise_sd_px=0.0,
            diameter_noise_sd_px=0.0,
            confidence_jitter_sd=0.0,
            outlier_prob_per_frame=0.0,
            glint_noise_sd_px=0.0,
            glint_miss_prob_per_frame=0.0,
            data_loss_fraction=0.0,
            blink_rate_scale=0.0,
            head_translation_sd_mm=0.0,
            head_rotation_sd_deg=0.0,
            pupil_unrest_sd_mm=0.0,
            oculomotor_noise_scale=0.0,
        )

    def scaled(self, factor: float) -> NoiseParams:
        """Every amplitude and rate times ``factor`` (0 = ``zero()``, 1 = these values)."""
        if factor < 0:
            raise ValueError(f"noise factor must be >= 0, got {factor}")
        return dataclasses.replace(
            self,
            pixel_noise_sd_px=self.pixel_noise_sd_px * factor,
            diameter_noise_sd_px=self.diameter_noise_sd_px * factor,
            confidence_jitter_sd=self.confidence_jitter_sd * factor,
            outlier_prob_per_frame=min(self.outlier_prob_per_frame * factor, 1.0),
            glint_noise_sd_px=self.glint_noise_sd_px * factor,
            glint_miss_prob_per_frame=min(self.glint_miss_prob_per_frame * factor, 1.0),
            data_loss_fraction=min(self.data_loss_fraction * factor, 0.49),
            blink_rate_scale=self.blink_rate_scale * factor,
            head_translation_sd_mm=self.head_translation_sd_mm * factor,
            head_rotation_sd_deg=self.head_rotation_sd_deg * factor,
            pupil_unrest_sd_mm=self.pupil_unrest_sd_mm * factor,
            oculomotor_noise_scale=self.oculomotor_noise_scale * factor,
        )


@dataclass(frozen=True, slots=True)
class ParticipantParams:
    """Everything that defines one simulated participant and their eye-camera setup."""

    # --- anatomy ---
    # Adult mean IPD 63 mm, sd ~3.5-4 mm (Dodgson 2004, Proc SPIE 5291:36).
    interpupillary_distance_mm: float = 63.0
    # Entrance pupil 3.05 mm behind the corneal vertex (Gullstrand exact eye; Atchison &
    # Smith 2000, Optics of the Human Eye, app. A); centre of rotation ~13.5 mm behind the
    # vertex (textbook value; Fry & Hill 1962, Am J Optom 39:581: 13-15 mm) -> 10.5 mm.
    rotation_centre_to_pupil_mm: float = 10.5
    # The cornea as a convex spherical mirror for the LED's glint: anterior radius 7.8 mm (Le
    # Grand's theoretical eye; Atchison & Smith 2000, app. A; Guestrin & Eizenman 2006 use 7.8),
    # its centre 5.3 mm in front of the rotation centre on the optical axis (the vertex then
    # lies 13.1 mm in front of it, within Fry & Hill's 13-15 mm).
    cornea_radius_mm: float = 7.8
    cornea_centre_from_rotation_centre_mm: float = 5.3
    # Half-angle of the corneal cap seen from the corneal centre: a corneal diameter of ~11.5 mm
    # (horizontal visible iris diameter 11.7 +- 0.5 mm; Rüfer et al. 2005, Cornea 24:259) on a
    # 7.8 mm sphere is asin(5.75 / 7.8) = 47 deg. A reflection beyond it falls on the sclera,
    # which is not a mirror: the glint is lost (extreme gaze away from the LED).
    cornea_cap_half_angle_deg: float = 47.0
    # Entrance pupil 3-5 mm under indoor light (Watson & Yellott 2012, J Vis 12(10):12).
    pupil_diameter_mm: float = 4.0
    # Angle kappa (visual vs optical axis): visual axis ~5 deg nasal and ~1.5 deg up of the
    # optical axis (Atchison & Smith 2000, ch. 4; Guestrin & Eizenman 2006, IEEE TBME
    # 53:1124 use 5 and 1.5 deg as typical). Positive nasal / up, per eye.
    kappa_nasal_left_deg: float = 5.0
    kappa_nasal_right_deg: float = 5.0
    kappa_up_left_deg: float = 1.0
    kappa_up_right_deg: float = 1.0
    # Optional manifest strabismus: a fixed deviation of one eye's visual axis from the
    # target (positive nasal = esotropia, positive up = hypertropia). Off by default.
    strabismus_eye: StrabismusEye = "none"
    strabismus_nasal_deg: float = 0.0
    strabismus_up_deg: float = 0.0
    # --- head (cyclopean point = midpoint of the rotation centres), world cm ---
    head_position_cm: Vec3 = Vec3(0.0, 75.0, 25.0)
    # "chin_rest": the head held, only ``NoiseParams``' drift of tenths of a mm. "free": no
    # rest; the drift below, plus voluntary head movements (issue 14): now and then the
    # participant shifts and turns the head to a new resting pose, a minimum-jerk movement
    # (Flash & Hogan 1985, J Neurosci 5:1688). Sizes are assumptions for a seated person
    # at a table (a few cm and degrees); ``head_free_setup`` also widens the cameras' field.
    head_support: Literal["chin_rest", "free"] = "chin_rest"
    head_free_drift_mm: float = 1.5
    head_free_drift_deg: float = 0.5
    head_free_drift_time_constant_s: float = 10.0
    head_move_interval_mean_s: float = 8.0
    head_move_duration_s: float = 0.8
    head_move_range_cm: float = 1.5  # each axis, around the setup pose: uniform in +-range
    head_move_range_deg: float = 4.0  # yaw, pitch and roll: uniform in +-range
    # A head-pose source (motion capture on the head) reports the pose with this noise per
    # sample: ~0.1 mm and 0.05 deg are typical of a small rigid body in OptiTrack / Vicon
    # rooms (issue 14; assumption within the vendors' sub-mm specifications).
    head_pose_noise_mm: float = 0.1
    head_pose_noise_deg: float = 0.05
    # Where the participant looks before the first target (the work volume's centre).
    rest_target_cm: Vec3 = DEFAULT_WORK_VOLUME.centre_cm
    # --- eye cameras (GT3D: two PS3 Eye cameras, 320x240 at 120 Hz; paper 000) ---
    image_width_px: int = 320
    image_height_px: int = 240
    camera_rate_hz: float = 120.0
    # Placement relative to each eye's rotation centre at setup: 6 cm away, 35 deg below
    # the horizontal, straight ahead horizontally (in front of and below the eye; the
    # lowest gaze into the work volume is ~32 deg down). Design choice.
    camera_distance_mm: float = 60.0
    camera_elevation_deg: float = -35.0
    camera_azimuth_temporal_deg: float = 0.0
    # Image scale at the pupil: ~10 px per mm fills the image with the eye region
    # (STACK-NOTES); sets the focal length (~520 px, 34 deg horizontal field of view).
    camera_scale_px_per_mm: float = 10.0
    # At setup the experimenter centres the pupil seen while looking at this point.
    camera_aim_cm: Vec3 = DEFAULT_WORK_VOLUME.centre_cm
    # IR LED beside each camera, 15 mm below the lens (design choice; GT3D's LEDs sit next to
    # the camera). Its corneal reflection is the glint every sample carries, and the outlier
    # source (the glint taken for the pupil).
    led_below_camera_mm: float = 15.0
    # --- blinks ---
    # Spontaneous blink rate ~17/min at rest, lower during visual tasks (Bentivoglio et
    # al. 1997, Mov Disord 12:1028); sampled 10-20/min.
    blink_rate_per_min: float = 15.0
    # Time the pupil is lost in a blink, 100-400 ms (Caffier, Erdmann & Ullsperger 2003,
    # Eur J Appl Physiol 89:319); truncated normal.
    blink_duration_mean_s: float = 0.200
    blink_duration_sd_s: float = 0.050
    blink_duration_min_s: float = 0.100
    blink_duration_max_s: float = 0.400
    blink_min_interval_s: float = 0.500
    # Lid travel across the pupil: the down phase is faster than the up phase (Evinger,
    # Manning & Sibony 1991, Invest Ophthalmol Vis Sci 32:387) -> partial-closure frames,
    # ~2 at 120 Hz closing and ~5 opening. The detector loses the pupil once the lid
    # covers this fraction of it (assumption).
    lid_closing_s: float = 0.017
    lid_opening_s: float = 0.040
    lid_cover_lost_fraction: float = 0.7
    # --- eye movements and noise ---
    oculomotor: OculomotorParams = field(default_factory=OculomotorParams)
    noise: NoiseParams = field(default_factory=NoiseParams)

    def __post_init__(self) -> None:
        if not 40.0 <= self.interpupillary_distance_mm <= 80.0:
            raise ValueError(
                f"interpupillary_distance_mm must be in [40, 80], got {self.interpupillary_distance_mm}"
            )
        if not 5.0 <= self.rotation_centre_to_pupil_mm <= 15.0:
            raise ValueError(
                f"rotation_centre_to_pupil_mm must be in [5, 15], got {self.rotation_centre_to_pupil_mm}"
            )
        if not 1.0 <= self.pupil_diameter_mm <= 9.0:
            raise ValueError(f"pupil_diameter_mm must be in [1, 9], got {self.pupil_diameter_mm}")
        if self.camera_distance_mm <= self.rotation_centre_to_pupil_mm + 5.0:
            raise ValueError("camera_distance_mm must leave at least 5 mm in front of the pupil")
        if self.head_support not in ("chin_rest", "free"):
            raise ValueError(f"head_support must be 'chin_rest' or 'free', got {self.head_support!r}")
        if self.head_move_interval_mean_s <= 0 or self.head_move_duration_s <= 0:
            raise ValueError("head_move_interval_mean_s and head_move_duration_s must be > 0")
        if min(self.head_move_range_cm, self.head_move_range_deg, self.head_pose_noise_mm, self.head_pose_noise_deg) < 0:
            raise ValueError("head movement ranges and head pose noise must be >= 0")
        if self.image_width_px < 2 or self.image_height_px < 2 or self.camera_rate_hz <= 0:
            raise ValueError("image size and camera rate must be positive")
        if not 0.0 < self.lid_cover_lost_fraction <= 1.0:
            raise ValueError("lid_cover_lost_fraction must be in (0, 1]")
        if self.lid_closing_s <= 0 or self.lid_opening_s <= 0:
            raise ValueError("lid_closing_s and lid_opening_s must be > 0")
        if not 0 < self.blink_duration_min_s <= self.blink_duration_max_s:
            raise ValueError("blink duration bounds must satisfy 0 < min <= max")
        if self.blink_rate_per_min < 0 or (
            self.blink_rate_per_min > 0 and 60.0 / self.blink_rate_per_min <= self.blink_min_interval_s
        ):
            raise ValueError("blink_rate_per_min must be >= 0 and leave room for blink_min_interval_s")

    @classmethod
    def sample(cls, seed: int, noise: NoiseParams | None = None) -> ParticipantParams:
        """A plausible individual drawn from literature distributions; the seed fixes it."""
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x9A2E]))

        def trunc(mean: float, sd: float, lo: float, hi: float) -> float:
            return float(min(max(rng.normal(mean, sd), lo), hi))

        kappa_h = trunc(5.0, 1.5, 2.0, 8.0)  # Atchison & Smith 2000: ~5 +- 1.5 deg
        kappa_v = trunc(1.0, 1.0, -2.0, 3.5)  # +-1-2 deg around a small upward mean
        oc_defaults = OculomotorParams()
        oculomotor = dataclasses.replace(
            oc_defaults,
            pursuit_gain=trunc(0.9, 0.04, 0.8, 0.98),  # Meyer et al. 1985
            pursuit_latency_s=trunc(0.100, 0.012, 0.080, 0.130),  # Carl & Gellman 1987
            saccade_latency_mean_s=trunc(0.200, 0.020, 0.160, 0.250),  # Carpenter 1988
            saccade_duration_per_deg_s=trunc(0.0022, 0.0002, 0.0018, 0.0027),
            drift_diffusion_arcmin2_s=trunc(20.0, 6.0, 8.0, 40.0),  # Kuang et al. 2012
            microsaccade_rate_per_s=trunc(1.5, 0.3, 0.8, 2.2),  # Martinez-Conde et al. 2004
        )
        return cls(
            interpupillary_distance_mm=trunc(63.0, 3.5, 56.0, 70.0),  # Dodgson 2004
            rotation_centre_to_pupil_mm=trunc(10.5, 0.5, 9.5, 12.0),
            pupil_diameter_mm=float(rng.uniform(3.0, 5.0)),  # Watson & Yellott 2012
            kappa_nasal_left_deg=kappa_h + trunc(0.0, 0.4, -1.0, 1.0),
            kappa_nasal_right_deg=kappa_h + trunc(0.0, 0.4, -1.0, 1.0),
            kappa_up_left_deg=kappa_v + trunc(0.0, 0.3, -0.8, 0.8),
            kappa_up_right_deg=kappa_v + trunc(0.0, 0.3, -0.8, 0.8),
            blink_rate_per_min=float(rng.uniform(10.0, 20.0)),  # Bentivoglio et al. 1997
            blink_duration_mean_s=trunc(0.200, 0.030, 0.150, 0.280),  # Caffier et al. 2003
            oculomotor=oculomotor,
            noise=noise if noise is not None else NoiseParams(),
        )

    def with_noise(self, noise: NoiseParams) -> ParticipantParams:
        return dataclasses.replace(self, noise=noise)

    def head_free_setup(self) -> ParticipantParams:
        """This participant without a chin rest. The cameras stay fixed in the room, so their
        field must hold the pupils while the head moves by centimetres: the PS3 Eye's 640 x 480
        mode (60 Hz) at 8 px/mm gives an 80 x 60 mm field at the eye, like a remote tracker's.
        (At 320 x 240 the same field leaves 4 px/mm, and the pupils' pixel noise alone then
        costs about 1.1 cm per fixation with a still head: measured, bench_head's docstring.)"""
        return dataclasses.replace(
            self,
            head_support="free",
            image_width_px=640,
            image_height_px=480,
            camera_rate_hz=60.0,
            camera_scale_px_per_mm=8.0,
        )


class PixelXY(NamedTuple):
    """An image position [px], origin at the top-left pixel's centre, x right, y down."""

    x_px: float
    y_px: float


Mat3 = tuple[float, float, float, float, float, float, float, float, float]
_IDENTITY: Mat3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def _rotation_zxy(yaw_deg: float, pitch_deg: float, roll_deg: float) -> Mat3:
    """Rz(yaw) @ Rx(pitch) @ Ry(roll), row-major."""
    if yaw_deg == 0.0 and pitch_deg == 0.0 and roll_deg == 0.0:
        return _IDENTITY
    cy, sy = math.cos(yaw_deg * _DEG), math.sin(yaw_deg * _DEG)
    cp, sp = math.cos(pitch_deg * _DEG), math.sin(pitch_deg * _DEG)
    cr, sr = math.cos(roll_deg * _DEG), math.sin(roll_deg * _DEG)
    # Rx @ Ry
    a = (cr, 0.0, sr, sp * sr, cp, -sp * cr, -cp * sr, sp, cp * cr)
    return (
        cy * a[0] - sy * a[3],
        cy * a[1] - sy * a[4],
        cy * a[2] - sy * a[5],
        sy * a[0] + cy * a[3],
        sy * a[1] + cy * a[4],
        sy * a[2] + cy * a[5],
        a[6],
        a[7],
        a[8],
    )


def _quat_mul(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@dataclass(frozen=True, slots=True)
class HeadPose:
    """Head position (cyclopean point between the eye rotation centres) and orientation.

    ``rotation_head_to_world`` is a row-major 3x3 matrix; identity means the head frame
    is parallel to the world frame (face towards -y, head x towards +x, up +z).
    Positive yaw turns the face towards +x, positive pitch tilts it up.
    """

    position_cm: Vec3
    rotation_head_to_world: Mat3 = _IDENTITY

    @staticmethod
    def from_angles(
        position_cm: Vec3, yaw_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0
    ) -> HeadPose:
        return HeadPose(Vec3(*position_cm), _rotation_zxy(yaw_deg, pitch_deg, roll_deg))

    @staticmethod
    def default(params: ParticipantParams) -> HeadPose:
        return HeadPose(params.head_position_cm, _IDENTITY)

    def eye_centres_world_cm(self, interpupillary_distance_mm: float) -> tuple[Vec3, Vec3]:
        """(left, right) eye rotation centres. The face looks towards -y, so the participant's
        left eye is on the head's +x side and the right eye on its -x side."""
        h = 0.5 * interpupillary_distance_mm / _MM_PER_CM
        r = self.rotation_head_to_world
        p = self.position_cm
        return (
            Vec3(p[0] + h * r[0], p[1] + h * r[3], p[2] + h * r[6]),
            Vec3(p[0] - h * r[0], p[1] - h * r[3], p[2] - h * r[6]),
        )


@dataclass(frozen=True, slots=True)
class CameraModel:
    """A pinhole eye camera fixed in the world.

    ``rotation_world_to_camera`` rows are the camera's x (image right), y (image down)
    and z (viewing direction) axes in world coordinates.
    """

    position_cm: Vec3
    rotation_world_to_camera: Mat3
    focal_px: float
    cx_px: float
    cy_px: float
    width_px: int
    height_px: int

    def project(self, point_world_cm: tuple[float, float, float]) -> tuple[float, float, float]:
        """(x_px, y_px, depth_cm) of a world point."""
        r = self.rotation_world_to_camera
        qx = point_world_cm[0] - self.position_cm[0]
        qy = point_world_cm[1] - self.position_cm[1]
        qz = point_world_cm[2] - self.position_cm[2]
        z = r[6] * qx + r[7] * qy + r[8] * qz
        x = r[0] * qx + r[1] * qy + r[2] * qz
        y = r[3] * qx + r[4] * qy + r[5] * qz
        return self.cx_px + self.focal_px * x / z, self.cy_px + self.focal_px * y / z, z

    def contains(self, x_px: float, y_px: float) -> bool:
        return -0.5 <= x_px <= self.width_px - 0.5 and -0.5 <= y_px <= self.height_px - 0.5


def _direction(az_deg: float, el_deg: float) -> tuple[float, float, float]:
    """Unit vector for Fick angles (az towards +x, el up, 0/0 along -y)."""
    a = az_deg * _DEG
    e = el_deg * _DEG
    ce = math.cos(e)
    return ce * math.sin(a), -ce * math.cos(a), math.sin(e)


def _angles_to(src: tuple[float, float, float], dst: tuple[float, float, float]) -> tuple[float, float]:
    dx = dst[0] - src[0]
    dy = dst[1] - src[1]
    dz = dst[2] - src[2]
    return math.degrees(math.atan2(dx, -dy)), math.degrees(math.atan2(dz, math.hypot(dx, dy)))


@dataclass(frozen=True, slots=True)
class _Eye:
    """Per-eye constants, precomputed once per ParticipantParams."""

    sign: float  # +1 left (head +x), -1 right (head -x): the face looks towards -y
    offset_x_cm: float  # rotation centre along head x
    o0: tuple[float, float, float]  # optical axis in the head frame at primary position
    radius_cm: float
    strab_az_deg: float
    strab_el_deg: float
    camera: CameraModel
    led_cm: Vec3


def _optical_axis_world(
    eye_o0: tuple[float, float, float], r: Mat3, az_deg: float, el_deg: float
) -> tuple[float, float, float]:
    """Optical axis in the world for a visual axis at (az, el), via Listing's law in the head frame.

    The eye's orientation is the rotation from the primary position (head -y) to the
    visual axis about an axis in Listing's plane (perpendicular to the primary
    direction); kappa turns with the eye.
    """
    dx, dy, dz = _direction(az_deg, el_deg)
    # world -> head (transpose)
    hx = r[0] * dx + r[3] * dy + r[6] * dz
    hy = r[1] * dx + r[4] * dy + r[7] * dz
    hz = r[2] * dx + r[5] * dy + r[8] * dz
    # Minimal rotation p -> h with p = (0, -1, 0): w = p x h = (-hz, 0, hx), c = p.h.
    wx = -hz
    wz = hx
    c = -hy
    ox, oy, oz = eye_o0
    # w x o
    ax = -wz * oy
    ay = wz * ox - wx * oz
    az = wx * oy
    # w x (w x o)
    bx = -wz * ay
    by = wz * ax - wx * az
    bz = wx * ay
    k = 1.0 / (1.0 + c)
    gx = ox + ax + bx * k
    gy = oy + ay + by * k
    gz = oz + az + bz * k
    # head -> world
    return (
        r[0] * gx + r[1] * gy + r[2] * gz,
        r[3] * gx + r[4] * gy + r[5] * gz,
        r[6] * gx + r[7] * gy + r[8] * gz,
    )


def _eye_centre(eye: _Eye, pos: tuple[float, float, float], r: Mat3) -> tuple[float, float, float]:
    ox = eye.offset_x_cm
    return pos[0] + r[0] * ox, pos[1] + r[3] * ox, pos[2] + r[6] * ox


def _pupil_world(
    eye: _Eye, pos: tuple[float, float, float], r: Mat3, az_deg: float, el_deg: float
) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]:
    """(rotation centre, optical axis, pupil centre) in the world for a visual axis at (az, el)."""
    c = _eye_centre(eye, pos, r)
    o = _optical_axis_world(eye.o0, r, az_deg, el_deg)
    rad = eye.radius_cm
    return c, o, (c[0] + rad * o[0], c[1] + rad * o[1], c[2] + rad * o[2])


def _image_of_pupil(
    eye: _Eye, pos: tuple[float, float, float], r: Mat3, az_deg: float, el_deg: float
) -> tuple[float, float, float, float]:
    """(x_px, y_px, px_per_cm at the pupil, cos of the view angle) of the pupil centre."""
    _, o, p = _pupil_world(eye, pos, r, az_deg, el_deg)
    cam = eye.camera
    cp = cam.position_cm
    rc = cam.rotation_world_to_camera
    qx = p[0] - cp[0]
    qy = p[1] - cp[1]
    qz = p[2] - cp[2]
    z = rc[6] * qx + rc[7] * qy + rc[8] * qz
    f_over_z = cam.focal_px / z
    x_px = cam.cx_px + f_over_z * (rc[0] * qx + rc[1] * qy + rc[2] * qz)
    y_px = cam.cy_px + f_over_z * (rc[3] * qx + rc[4] * qy + rc[5] * qz)
    # Angle between the optical axis and the ray from the pupil to the camera.
    cos_view = -(o[0] * qx + o[1] * qy + o[2] * qz) / math.sqrt(qx * qx + qy * qy + qz * qz)
    return x_px, y_px, f_over_z, cos_view


def _look_at(position: tuple[float, float, float], target: tuple[float, float, float]) -> Mat3:
    fx, fy, fz = target[0] - position[0], target[1] - position[1], target[2] - position[2]
    n = math.sqrt(fx * fx + fy * fy + fz * fz)
    fx, fy, fz = fx / n, fy / n, fz / n
    # x = f x up (up = +z), y = f x x (image down)
    xx, xy, xz = fy, -fx, 0.0
    n = math.hypot(xx, xy)
    if n < 1e-9:
        raise ValueError("camera must not look straight up or down")
    xx, xy = xx / n, xy / n
    yx = fy * xz - fz * xy
    yy = fz * xx - fx * xz
    yz = fx * xy - fy * xx
    return (xx, xy, xz, yx, yy, yz, fx, fy, fz)


@functools.lru_cache(maxsize=64)
def _eyes_for(params: ParticipantParams) -> tuple[_Eye, _Eye]:
    """Eye constants and the cameras as set up for this participant at the default head pose."""
    head = HeadPose.default(params)
    centres = head.eye_centres_world_cm(params.interpupillary_distance_mm)
    eyes: list[_Eye] = []
    for sign, centre, kappa_n, kappa_u, strab in (
        (
            1.0,
            centres[0],
            params.kappa_nasal_left_deg,
            params.kappa_up_left_deg,
            params.strabismus_eye == "left",
        ),
        (
            -1.0,
            centres[1],
            params.kappa_nasal_right_deg,
            params.kappa_up_right_deg,
            params.strabismus_eye == "right",
        ),
    ):
        # Nasal is towards the midline: -x for the left eye, +x for the right one. The optical
        # axis lies temporal of and below the visual axis by kappa.
        o0 = _direction(sign * kappa_n, -kappa_u)
        strab_az = -sign * params.strabismus_nasal_deg if strab else 0.0
        strab_el = params.strabismus_up_deg if strab else 0.0
        cam_dir = _direction(sign * params.camera_azimuth_temporal_deg, params.camera_elevation_deg)
        d_cm = params.camera_distance_mm / _MM_PER_CM
        cam_pos = Vec3(
            centre[0] + d_cm * cam_dir[0], centre[1] + d_cm * cam_dir[1], centre[2] + d_cm * cam_dir[2]
        )
        proto = _Eye(
            sign,
            sign * 0.5 * params.interpupillary_distance_mm / _MM_PER_CM,
            o0,
            params.rotation_centre_to_pupil_mm / _MM_PER_CM,
            strab_az,
            strab_el,
            CameraModel(cam_pos, _IDENTITY, 1.0, 0.0, 0.0, params.image_width_px, params.image_height_px),
            Vec3(cam_pos[0], cam_pos[1], cam_pos[2] - params.led_below_camera_mm / _MM_PER_CM),
        )
        az, el = _angles_to(centre, params.camera_aim_cm)
        _, _, aim = _pupil_world(
            proto, head.position_cm, head.rotation_head_to_world, az + strab_az, el + strab_el
        )
        rot = _look_at(cam_pos, aim)
        dist_mm = math.dist(cam_pos, aim) * _MM_PER_CM
        camera = CameraModel(
            cam_pos,
            rot,
            params.camera_scale_px_per_mm * dist_mm,
            (params.image_width_px - 1) / 2.0,
            (params.image_height_px - 1) / 2.0,
            params.image_width_px,
            params.image_height_px,
        )
        eyes.append(dataclasses.replace(proto, camera=camera))
    return eyes[0], eyes[1]


def build_cameras(params: ParticipantParams) -> tuple[CameraModel, CameraModel]:
    """The (left, right) eye cameras as placed at setup for this participant."""
    left, right = _eyes_for(params)
    return left.camera, right.camera


def _desired(
    eyes: tuple[_Eye, _Eye], pos: tuple[float, float, float], r: Mat3, target: tuple[float, float, float]
) -> DesiredAngles:
    """Version and vergence [deg] that put both visual axes through the target.

    Horizontal vergence is positive when the eyes converge: the right eye (at -x) turns
    towards +x and the left eye (at +x) towards -x.
    """
    la, le = _angles_to(_eye_centre(eyes[0], pos, r), target)
    ra, re = _angles_to(_eye_centre(eyes[1], pos, r), target)
    return 0.5 * (la + ra), 0.5 * (le + re), ra - la, le - re


def project_pupils(
    params: ParticipantParams, head_pose: HeadPose, gaze_target_world_cm: tuple[float, float, float]
) -> tuple[PixelXY, PixelXY]:
    """Noise-free (left, right) pupil-centre pixels with both visual axes on the target.

    Pure geometry: no dynamics, no noise, kappa and strabismus included, the cameras
    as ``build_cameras(params)`` places them. Points outside the image are returned
    as they are (the caller may test ``CameraModel.contains``).
    """
    eyes = _eyes_for(params)
    pos = head_pose.position_cm
    r = head_pose.rotation_head_to_world
    out = []
    for eye in eyes:
        az, el = _angles_to(_eye_centre(eye, pos, r), gaze_target_world_cm)
        x, y, _, _ = _image_of_pupil(eye, pos, r, az + eye.strab_az_deg, el + eye.strab_el_deg)
        out.append(PixelXY(x, y))
    return out[0], out[1]


def _closest_point(
    p1: tuple[float, float, float],
    u: tuple[float, float, float],
    p2: tuple[float, float, float],
    v: tuple[float, float, float],
) -> Vec3:
    """Midpoint of the shortest segment between two lines (unit directions)."""
    w0 = (p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2])
    b = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    d = u[0] * w0[0] + u[1] * w0[1] + u[2] * w0[2]
    e = v[0] * w0[0] + v[1] * w0[1] + v[2] * w0[2]
    denom = 1.0 - b * b
    if denom < 1e-12:
        # Parallel axes: looking at infinity; report a far point along the mean direction.
        s = t = 1e4
    else:
        s = (b * e - d) / denom
        t = (e - b * d) / denom
    return Vec3(
        0.5 * (p1[0] + s * u[0] + p2[0] + t * v[0]),
        0.5 * (p1[1] + s * u[1] + p2[1] + t * v[1]),
        0.5 * (p1[2] + s * u[2] + p2[2] + t * v[2]),
    )


def corneal_reflection_point(
    centre: tuple[float, float, float],
    radius: float,
    light: tuple[float, float, float],
    camera: tuple[float, float, float],
    iterations: int = 12,
) -> tuple[float, float, float]:
    """The point of a convex spherical mirror (``centre``, ``radius``) where light from ``light``
    is reflected into ``camera``: the surface normal there bisects the directions to the two.

    Every ray the camera receives from the glint passes through this point (the virtual image
    lies on the same ray behind the surface), so its projection is the glint's pixel. Solved by
    fixed-point iteration on the normal, started from the bisector seen from the centre; the
    fix converges by about a factor of ten per iteration at eye-camera distances (12: far below a nanometre).
    """
    cx, cy, cz = centre
    n = (0.0, 0.0, 0.0)
    px, py, pz = cx, cy, cz
    for _ in range(iterations):
        lx, ly, lz = light[0] - px, light[1] - py, light[2] - pz
        kx, ky, kz = camera[0] - px, camera[1] - py, camera[2] - pz
        nl = math.sqrt(lx * lx + ly * ly + lz * lz)
        nk = math.sqrt(kx * kx + ky * ky + kz * kz)
        bx, by, bz = lx / nl + kx / nk, ly / nl + ky / nk, lz / nl + kz / nk
        nb = math.sqrt(bx * bx + by * by + bz * bz)
        n = (bx / nb, by / nb, bz / nb)
        px, py, pz = cx + radius * n[0], cy + radius * n[1], cz + radius * n[2]
    return px, py, pz


def glint_image_px(
    params: ParticipantParams, eye: _Eye, pos: tuple[float, float, float], rot: Mat3, az: float, el: float
) -> tuple[float, float] | None:
    """(x_px, y_px) of the camera LED's glint for a visual axis at (az, el), noise-free; None
    where the reflection point lies outside the corneal cap (it would be on the sclera)."""
    c, o, _ = _pupil_world(eye, pos, rot, az, el)
    cc = params.cornea_centre_from_rotation_centre_mm / _MM_PER_CM
    centre = (c[0] + cc * o[0], c[1] + cc * o[1], c[2] + cc * o[2])
    radius = params.cornea_radius_mm / _MM_PER_CM
    cam = eye.camera
    p = corneal_reflection_point(centre, radius, eye.led_cm, cam.position_cm)
    # The normal at the reflection point against the optical axis: inside the cap or not.
    cos_off_axis = ((p[0] - centre[0]) * o[0] + (p[1] - centre[1]) * o[1] + (p[2] - centre[2]) * o[2]) / radius
    if cos_off_axis < math.cos(params.cornea_cap_half_angle_deg * _DEG):
        return None
    x, y, _ = cam.project(p)
    return x, y


def project_glints(
    params: ParticipantParams, head_pose: HeadPose, gaze_target_world_cm: tuple[float, float, float]
) -> tuple[PixelXY | None, PixelXY | None]:
    """Noise-free (left, right) glint pixels with both visual axes on the target (as
    ``project_pupils``); None for an eye whose reflection falls off its cornea."""
    eyes = _eyes_for(params)
    pos = head_pose.position_cm
    r = head_pose.rotation_head_to_world
    out: list[PixelXY | None] = []
    for eye in eyes:
        az, el = _angles_to(_eye_centre(eye, pos, r), gaze_target_world_cm)
        g = glint_image_px(params, eye, pos, r, az + eye.strab_az_deg, el + eye.strab_el_deg)
        out.append(None if g is None else PixelXY(*g))
    return out[0], out[1]


def params_free(params: ParticipantParams) -> bool:
    return params.head_support == "free"


class SimParticipant:
    """A simulated participant in front of two fixed eye cameras, stepped in simulated time.

    ``ParticipantParams`` fixes who the participant is; ``seed`` fixes the noise
    realisation (independent streams for eye movements, measurement noise, artefacts
    and head drift, so switching one off leaves the others' draws unchanged).
    """

    def __init__(self, params: ParticipantParams, seed: int) -> None:
        self.params = params
        self.camera_rate_hz: float = params.camera_rate_hz
        self._eyes = _eyes_for(params)
        # Children are derived by index: adding a stream leaves the earlier ones' draws as they were.
        s_oc, s_meas, s_art, s_head, s_glint, s_pose = np.random.SeedSequence([seed, 0x51A7]).spawn(6)
        self._pose_draws = RandomStream(np.random.default_rng(s_pose))
        self._glint_draws = RandomStream(np.random.default_rng(s_glint))
        self._meas = RandomStream(np.random.default_rng(s_meas))
        self._art = RandomStream(np.random.default_rng(s_art))
        self._head_draws = RandomStream(np.random.default_rng(s_head))
        noise = params.noise
        self.oculomotor = Oculomotor(
            params.oculomotor, noise.oculomotor_noise_scale, RandomStream(np.random.default_rng(s_oc))
        )
        self._t_s: float | None = None
        rest = params.rest_target_cm
        self._target: tuple[float, float, float] = (rest[0], rest[1], rest[2])
        # Head drift state: translation [cm] and rotation [deg] (yaw, pitch, roll), plus a user offset.
        self._drift_cm = [0.0, 0.0, 0.0]
        self._drift_deg = [0.0, 0.0, 0.0]
        self._offset_cm = (0.0, 0.0, 0.0)
        self._offset_deg = (0.0, 0.0, 0.0)
        head = params.head_position_cm
        self._head_pos: tuple[float, float, float] = (head[0], head[1], head[2])
        self._head_rot: Mat3 = _IDENTITY
        # Voluntary head movement (head-free only): from pose a to pose b over [start, end].
        self._move_from: tuple[float, ...] = (0.0,) * 6
        self._move_to: tuple[float, ...] = (0.0,) * 6
        self._move_start_s = self._move_end_s = -math.inf
        self._next_move_s = math.inf
        self._pupil_dev_mm = 0.0
        # Lid events per eye: (lost_start_s, lost_end_s); the lid is moving just before and after.
        self._lids: tuple[list[tuple[float, float]], list[tuple[float, float]]] = ([], [])
        rate_per_s = params.blink_rate_per_min * noise.blink_rate_scale / 60.0
        self._blink_rate_per_s = rate_per_s
        self._next_blink_onset_s = math.inf
        # Data loss: a Markov chain of single drops and bursts; the start probability gives the
        # configured stationary fraction f = pL / (1 + pL) for mean burst length L.
        mean_len = (
            noise.data_loss_single_frame_prob
            + (1.0 - noise.data_loss_single_frame_prob) * (2 + noise.data_loss_burst_max_frames) / 2.0
        )
        f = noise.data_loss_fraction
        self._p_loss_start = f / (mean_len * (1.0 - f)) if f > 0 else 0.0
        self._loss_frames_left = [0, 0]
        logger.debug("participant ready: IPD %.1f mm, seed %d", params.interpupillary_distance_mm, seed)

    # ----------------------------------------------------------------- requests
    def schedule_blink(self, start_s: float, duration_s: float) -> None:
        """Both pupils lost on [start_s, start_s + duration_s); lid moving just before and after."""
        if not duration_s > 0:
            raise ValueError(f"blink duration must be > 0 s, got {duration_s}")
        for events in self._lids:
            events.append((start_s, start_s + duration_s))

    def schedule_wink(self, eye: EyeName, start_s: float, duration_s: float) -> None:
        """One pupil lost on [start_s, start_s + duration_s); the other eye keeps tracking."""
        if eye not in ("left", "right"):
            raise ValueError(f"eye must be 'left' or 'right', got {eye!r}")
        if not duration_s > 0:
            raise ValueError(f"wink duration must be > 0 s, got {duration_s}")
        self._lids[0 if eye == "left" else 1].append((start_s, start_s + duration_s))
        # A deliberate wink holds off the spontaneous blinks (both lids under voluntary control):
        # a blink due during it, or just around it, comes after it instead.
        p = self.params
        guard_s = p.lid_closing_s + p.blink_duration_max_s
        if (
            self._blink_rate_per_s > 0
            and start_s - guard_s <= self._next_blink_onset_s <= start_s + duration_s + guard_s
        ):
            self._next_blink_onset_s = start_s + duration_s + guard_s
        logger.debug("wink of the %s eye scheduled at %.3f s for %.3f s", eye, start_s, duration_s)

    def set_head_offset(self, translation_cm: Vec3, rotation_deg: Vec3 = _ZERO3) -> None:
        """A fixed head displacement (added to the drift): translation and (yaw, pitch, roll)."""
        self._offset_cm = (float(translation_cm[0]), float(translation_cm[1]), float(translation_cm[2]))
        self._offset_deg = (float(rotation_deg[0]), float(rotation_deg[1]), float(rotation_deg[2]))
        self._update_head_pose()

    # ----------------------------------------------------------------- stepping
    def step(self, t_s: float, target_world_cm: Vec3 | None) -> BinocularSample:
        """Advance to ``t_s`` (increasing) looking at ``target_world_cm`` (None: keep the last) and observe."""
        if target_world_cm is not None:
            self._target = (float(target_world_cm[0]), float(target_world_cm[1]), float(target_world_cm[2]))
        if self._t_s is None:
            self._t_s = t_s
            self._update_head_pose()
            self.oculomotor.start(t_s, _desired(self._eyes, self._head_pos, self._head_rot, self._target))
            if self._blink_rate_per_s > 0:
                self._next_blink_onset_s = t_s + self._art.exponential(1.0 / self._blink_rate_per_s)
            if params_free(self.params):
                self._next_move_s = t_s + self._head_draws.exponential(self.params.head_move_interval_mean_s)
        else:
            dt = t_s - self._t_s
            if not dt > 0:
                raise ValueError(f"step times must increase: {t_s} after {self._t_s}")
            self._t_s = t_s
            before = _desired(self._eyes, self._head_pos, self._head_rot, self._target)
            self._drift(dt)
            after = _desired(self._eyes, self._head_pos, self._head_rot, self._target)
            self.oculomotor.counter_rotate(
                (after[0] - before[0], after[1] - before[1], after[2] - before[2], after[3] - before[3])
            )
            self.oculomotor.step(t_s, after)
        self._spontaneous_blinks(t_s)
        la, le, ra, re = self._eye_angles()
        left = self._observe(0, t_s, la, le)
        right = self._observe(1, t_s, ra, re)
        return BinocularSample(t_s, left, right)

    def _drift(self, dt: float) -> None:
        p = self.params
        noise = p.noise
        g = self._head_draws
        free = params_free(p)
        # Head free: a larger, faster drift (no rest holds it), scaled with the noise like the
        # chin-rest drift (NoiseParams.zero() stills it as well).
        scale = noise.head_translation_sd_mm / 0.3 if free else 1.0
        sd_mm = p.head_free_drift_mm * scale if free else noise.head_translation_sd_mm
        sd_deg = p.head_free_drift_deg * scale if free else noise.head_rotation_sd_deg
        tau = p.head_free_drift_time_constant_s if free else noise.head_drift_time_constant_s
        if free:
            self._voluntary_head_move(self._t_s if self._t_s is not None else 0.0)
        if sd_mm > 0 or sd_deg > 0:
            a = math.exp(-dt / tau)
            q = math.sqrt(1.0 - a * a)
            st = q * sd_mm / _MM_PER_CM
            sr = q * sd_deg
            d, w = self._drift_cm, self._drift_deg
            for i in range(3):
                d[i] = a * d[i] + st * g.normal()
                w[i] = a * w[i] + sr * g.normal()
            self._update_head_pose()
        elif free:
            self._update_head_pose()
        if noise.pupil_unrest_sd_mm > 0:
            a = math.exp(-dt / noise.pupil_unrest_time_constant_s)
            self._pupil_dev_mm = (
                a * self._pupil_dev_mm + math.sqrt(1.0 - a * a) * noise.pupil_unrest_sd_mm * g.normal()
            )

    def _voluntary_head_move(self, t_s: float) -> None:
        """Start a new head movement when one is due: to a pose drawn uniformly in the ranges."""
        p = self.params
        if t_s < self._next_move_s:
            return
        g = self._head_draws
        now = self._voluntary_pose(t_s)
        r_cm, r_deg = p.head_move_range_cm, p.head_move_range_deg
        self._move_from = now
        self._move_to = tuple(r * (2.0 * g.uniform() - 1.0) for r in (r_cm, r_cm, r_cm, r_deg, r_deg, r_deg))
        self._move_start_s = t_s
        self._move_end_s = t_s + p.head_move_duration_s
        self._next_move_s = self._move_end_s + g.exponential(p.head_move_interval_mean_s)

    def _voluntary_pose(self, t_s: float) -> tuple[float, ...]:
        """The voluntary part of the head pose now: (x, y, z) cm and (yaw, pitch, roll) deg."""
        if t_s >= self._move_end_s:
            return self._move_to
        u = (t_s - self._move_start_s) / (self._move_end_s - self._move_start_s)
        s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)  # minimum jerk, 0 -> 1
        return tuple(a + s * (b - a) for a, b in zip(self._move_from, self._move_to, strict=True))

    def _update_head_pose(self) -> None:
        base = self.params.head_position_cm
        d, o = self._drift_cm, self._offset_cm
        v = self._voluntary_pose(self._t_s) if self._t_s is not None and params_free(self.params) else (0.0,) * 6
        self._head_pos = (
            base[0] + d[0] + o[0] + v[0],
            base[1] + d[1] + o[1] + v[1],
            base[2] + d[2] + o[2] + v[2],
        )
        w, ow = self._drift_deg, self._offset_deg
        self._head_rot = _rotation_zxy(w[0] + ow[0] + v[3], w[1] + ow[1] + v[4], w[2] + ow[2] + v[5])

    def _spontaneous_blinks(self, t_s: float) -> None:
        p = self.params
        while t_s >= self._next_blink_onset_s:
            onset = self._next_blink_onset_s
            dur = p.blink_duration_mean_s + p.blink_duration_sd_s * self._art.normal()
            dur = min(max(dur, p.blink_duration_min_s), p.blink_duration_max_s)
            start = onset + p.lid_closing_s
            self.schedule_blink(start, dur)
            gap = max(1.0 / self._blink_rate_per_s - p.blink_min_interval_s, 1e-3)
            self._next_blink_onset_s = onset + p.blink_min_interval_s + self._art.exponential(gap)

    def _eye_angles(self) -> tuple[float, float, float, float]:
        """(left az, left el, right az, right el) of the visual axes [deg], strabismus included."""
        oc = self.oculomotor
        hv, vv = 0.5 * oc.vergence_h_deg, 0.5 * oc.vergence_v_deg
        le, re = self._eyes
        return (
            oc.version_az_deg - hv + le.strab_az_deg,
            oc.version_el_deg + vv + le.strab_el_deg,
            oc.version_az_deg + hv + re.strab_az_deg,
            oc.version_el_deg - vv + re.strab_el_deg,
        )

    def _lid_cover(self, i: int, t_s: float) -> float:
        """Fraction of the pupil covered by the lid: 1 while closed, at most the lost fraction otherwise."""
        events = self._lids[i]
        if not events:
            return 0.0
        p = self.params
        close, open_, lost = p.lid_closing_s, p.lid_opening_s, p.lid_cover_lost_fraction
        k = 0.0
        keep = []
        for s, e in events:
            if t_s >= e + open_:
                continue
            keep.append((s, e))
            if t_s < s - close:
                continue
            if t_s < s:
                k = max(k, lost * (t_s - (s - close)) / close)
            elif t_s < e:
                k = 1.0
            else:
                k = max(k, lost * (1.0 - (t_s - e) / open_))
        if len(keep) != len(events):
            events[:] = keep
        return k

    def _observe(self, i: int, t_s: float, az: float, el: float) -> PupilObs:
        p = self.params
        noise = p.noise
        eye = self._eyes[i]
        art = self._art
        # Data loss runs on its own clock of frames, whatever else happens.
        lost_frame = False
        if self._loss_frames_left[i] > 0:
            self._loss_frames_left[i] -= 1
            lost_frame = True
        elif self._p_loss_start > 0 and art.uniform() < self._p_loss_start:
            if art.uniform() < noise.data_loss_single_frame_prob:
                n = 1
            else:
                n = 2 + int(art.uniform() * (noise.data_loss_burst_max_frames - 1))
            self._loss_frames_left[i] = n - 1
            lost_frame = True
        outlier = noise.outlier_prob_per_frame > 0 and art.uniform() < noise.outlier_prob_per_frame
        k = self._lid_cover(i, t_s)
        if lost_frame or k >= 1.0:
            return PupilObs.lost()
        pos, rot = self._head_pos, self._head_rot
        x, y, px_per_cm, cos_view = _image_of_pupil(eye, pos, rot, az, el)
        cam = eye.camera
        if not cam.contains(x, y):
            return PupilObs.lost()
        meas = self._meas
        sd = noise.pixel_noise_sd_px
        glint = self._glint_px(eye, pos, rot, az, el)
        if glint is not None and not cam.contains(*glint):
            glint = None
        if outlier and glint is not None:
            gx, gy = glint
            if sd > 0:
                gx += sd * meas.normal()
                gy += sd * meas.normal()
            # A glint is a small bright blob: small "pupil", unsure detector, and no glint beside it.
            return PupilObs(gx, gy, True, 0.3 + 0.3 * art.uniform(), 0.05 * px_per_cm)
        # The glint has its own random stream: the pupil's noise and artefacts draw as before.
        g = self._glint_draws
        if glint is not None and noise.glint_miss_prob_per_frame > 0 and g.uniform() < noise.glint_miss_prob_per_frame:
            glint = None
        diameter_px = (
            (p.pupil_diameter_mm + self._pupil_dev_mm) / _MM_PER_CM * px_per_cm * 0.5 * (1.0 + cos_view)
        )
        confidence = 0.9 + 0.08 * cos_view
        if k > 0.0:
            # The upper lid hides the top k of the pupil: the fit sees the lower part only.
            width = 1.0 if k <= 0.5 else math.sqrt(max(0.0, 1.0 - (2.0 * k - 1.0) ** 2))
            y += 0.5 * k * diameter_px
            diameter_px *= 0.5 * ((1.0 - k) + width)
            confidence *= 1.0 - k
        if sd > 0:
            x += sd * meas.normal()
            y += sd * meas.normal()
        if noise.diameter_noise_sd_px > 0:
            diameter_px = max(diameter_px + noise.diameter_noise_sd_px * meas.normal(), 0.5)
        if noise.confidence_jitter_sd > 0:
            confidence += noise.confidence_jitter_sd * meas.normal()
        cr_x = cr_y = math.nan
        cr_conf = 0.0
        if glint is not None and k < p.lid_cover_lost_fraction:
            cr_x, cr_y = glint
            if noise.glint_noise_sd_px > 0:
                cr_x += noise.glint_noise_sd_px * g.normal()
                cr_y += noise.glint_noise_sd_px * g.normal()
            cr_conf = 0.95
        return PupilObs(
            x, y, True, min(max(confidence, 0.0), 1.0), diameter_px, cr_x, cr_y, cr_conf
        )

    def _glint_px(
        self, eye: _Eye, pos: tuple[float, float, float], rot: Mat3, az: float, el: float
    ) -> tuple[float, float] | None:
        """Image of the LED's corneal reflection, None where it falls off the corneal cap."""
        return glint_image_px(self.params, eye, pos, rot, az, el)

    # ----------------------------------------------------------------- state (3-D view, tests)
    @property
    def t_s(self) -> float | None:
        """Time of the last step, None before the first."""
        return self._t_s

    @property
    def target_cm(self) -> Vec3:
        """The target the participant currently attends to."""
        return Vec3(*self._target)

    def head_pose(self) -> HeadPose:
        """The current head pose (drift and offset included)."""
        return HeadPose(Vec3(*self._head_pos), self._head_rot)

    def measure_head_pose(self, t_s: float) -> HeadPoseSample:
        """The head pose as a head-mounted motion-capture body reports it: the cyclopean point
        and the head frame, with ``head_pose_noise_mm`` / ``_deg`` of noise (own random stream)."""
        p, g = self.params, self._pose_draws
        sd_cm, sd_rad = p.head_pose_noise_mm / _MM_PER_CM, p.head_pose_noise_deg * _DEG
        pos = tuple(v + sd_cm * g.normal() for v in self._head_pos)
        q = quat_wxyz_from_rotation(self._head_rot)
        # A small random rotation (rotation vector of sd_rad per axis) composed with the true one.
        rx, ry, rz = (sd_rad * g.normal() for _ in range(3))
        n = math.sqrt(rx * rx + ry * ry + rz * rz)
        if n > 0:
            sn = math.sin(n / 2) / n
            q = _quat_mul((math.cos(n / 2), rx * sn, ry * sn, rz * sn), q)
        return HeadPoseSample(t_s, Vec3(*pos), q)

    @property
    def eye_centres_world_cm(self) -> tuple[Vec3, Vec3]:
        """(left, right) eye rotation centres now."""
        c = [_eye_centre(e, self._head_pos, self._head_rot) for e in self._eyes]
        return Vec3(*c[0]), Vec3(*c[1])

    @property
    def cameras(self) -> tuple[CameraModel, CameraModel]:
        """(left, right) eye cameras, fixed in the world."""
        return self._eyes[0].camera, self._eyes[1].camera

    def _current_angles(self) -> tuple[float, float, float, float]:
        if self._t_s is None:
            d = _desired(self._eyes, self._head_pos, self._head_rot, self._target)
            le, re = self._eyes
            return (
                d[0] + 0.5 * d[2] + le.strab_az_deg,
                d[1] + 0.5 * d[3] + le.strab_el_deg,
                d[0] - 0.5 * d[2] + re.strab_az_deg,
                d[1] - 0.5 * d[3] + re.strab_el_deg,
            )
        return self._eye_angles()

    @property
    def pupil_centres_world_cm(self) -> tuple[Vec3, Vec3]:
        """(left, right) entrance-pupil centres now."""
        la, le, ra, re = self._current_angles()
        lp = _pupil_world(self._eyes[0], self._head_pos, self._head_rot, la, le)[2]
        rp = _pupil_world(self._eyes[1], self._head_pos, self._head_rot, ra, re)[2]
        return Vec3(*lp), Vec3(*rp)

    def visual_axes_world(self) -> tuple[Vec3, Vec3]:
        """(left, right) unit visual-axis directions now (for tests and the 3-D view)."""
        la, le, ra, re = self._current_angles()
        return Vec3(*_direction(la, le)), Vec3(*_direction(ra, re))

    def true_fixation_point_cm(self) -> Vec3:
        """Where the two visual axes come closest (for tests only: calibration must not use it)."""
        lc, rc = self.eye_centres_world_cm
        lu, ru = self.visual_axes_world()
        return _closest_point(lc, lu, rc, ru)
