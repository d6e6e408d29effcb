"""Head pose taken out of the pupil positions: a pinhole eye camera and a rotating eye per side.

Pupil centres from cameras fixed in the room cannot tell a head movement from an eye rotation
(paper 000, sec. V: "monitor the head, or move with it"). With the head's pose measured
(motion capture on the head, ``backend.devices.HeadPoseSource``), the physics separates them:
each eye turns about a centre fixed in the head, and its camera is fixed in the room. Per eye,
with ``T(t)`` the measured head pose and ``c`` the eye's rotation centre in the head frame,

    centre C(t) = T(t) c,   pupil S(t) = C(t) + r o(t),   image P(t) = pinhole(S(t))

where ``o`` is the optical axis (the visual axis towards the target turned by a fixed angle
kappa, about 5 deg nasal: Atchison & Smith 2000) and ``r`` the distance of the entrance pupil
from the rotation centre (about 10.5 mm: Gullstrand's exact eye, Fry & Hill 1962). The camera
(pose, focal length) and the eye (``c``, ``r``, kappa) are fitted per eye to the calibration's
frames by nonlinear least squares (``fit_eye_geometry``; ``r`` is held near its anatomical
value, which fixes the scale that image distances alone leave open).

The gaze model stays the GP (or polynomial) on pupils. It is fitted, and later asked, on the
pupils *as they would have been seen with the head at its reference pose* (the calibration's
mean): the camera's ray through P meets the eye's pupil sphere about C(t), which gives o; the
same o about the reference centre is projected again. The model then answers for the
reference head, and both eyes' rays are moved to where the eyes are now and intersected.
Because the head enters through this geometry and not as one more input of the GP, the
cursor follows a head that moved after calibration, as far as the geometry holds.

What the geometry can learn depends on the calibration: a head that moves during it (head
free) pins the camera's distance and the eye centres down; a head held in a chin rest leaves
the camera's distance nearly free (its effect is a small perspective change). So the sd grows
with the eye centres' displacement beyond what the calibration saw (``HeadCorrection.excess``),
and the safety gate refuses a confident guess there.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from backend.errors import CalibrationError

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

# Entrance pupil to rotation centre, and how far a fit may move it (Gullstrand's exact eye and
# Fry & Hill 1962 give 10.5 mm; adults vary by about +-1 mm).
PUPIL_RADIUS_CM = 1.05
_PUPIL_RADIUS_SD_CM = 0.05
# Frames used per eye for the geometry fit (a random subset beyond this): 13 parameters.
_FIT_FRAMES = 3000
# The principal point starts at the pupils' median (cameras are set up to centre the eye) and
# may move from it by about this much: it trades off against the camera's rotation.
_PRINCIPAL_SD_PX = 30.0
# The primary position starts at the mean gaze direction in the head and may move by this much.
_PRIMARY_SD_RAD = 0.3
_N_PRIORS = 5  # radius, principal point (2), primary position (2)
GEOMETRY_SIZE = 18
MIN_HEAD_FRAMES = 100
# Eye-centre displacement beyond the calibrated range that doubles nothing yet [cm], and the
# sd it then adds per cm: a design choice that gates off a head far from where it was learnt
# (a chin-rest geometry mis-places a 1 cm move by tens of cm; a head-free one by under 1 cm).
EXCESS_MARGIN_CM = 0.2
SD_PER_EXCESS_CM = 5.0


def rotation_matrix(rotvec: FloatArray) -> FloatArray:
    """Rodrigues' formula: the rotation by |v| radians about v."""
    v = np.asarray(rotvec, dtype=np.float64)
    theta = float(np.linalg.norm(v))
    if theta < 1e-12:
        return np.eye(3)
    k = v / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.asarray(np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * kx @ kx)


def rotvec_of(m: FloatArray) -> FloatArray:
    """The rotation vector of a rotation matrix (inverse of ``rotation_matrix``)."""
    c = min(max((float(np.trace(m)) - 1.0) / 2.0, -1.0), 1.0)
    theta = math.acos(c)
    if theta < 1e-9:
        return np.zeros(3)
    w = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    if math.pi - theta < 1e-6:  # half-turn: the axis from the symmetric part
        a = np.sqrt(np.maximum((np.diag(m) + 1.0) / 2.0, 0.0))
        i = int(np.argmax(a))
        axis = m[:, i] + np.eye(3)[i]
        return np.asarray(theta * axis / np.linalg.norm(axis))
    return np.asarray(theta * w / (2.0 * math.sin(theta)))


def quaternions_to_matrices(q_wxyz: FloatArray) -> FloatArray:
    """(n, 4) unit quaternions (w, x, y, z) -> (n, 3, 3) rotation matrices (normalised first)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def _fick(d: FloatArray) -> FloatArray:
    """(n, 3) unit directions -> (n, 2) azimuth, elevation [rad] (0, 0 along -y, the world's
    "towards the robot"; the fit only needs a chart that is regular over the work volume)."""
    return np.column_stack([np.arctan2(d[:, 0], -d[:, 1]), np.arcsin(np.clip(d[:, 2], -1.0, 1.0))])


def _unfick(a: FloatArray) -> FloatArray:
    az, el = a[:, 0], a[:, 1]
    return np.column_stack([np.cos(el) * np.sin(az), -np.cos(el) * np.cos(az), np.sin(el)])


@dataclass(frozen=True)
class EyeGeometry:
    """One eye and its camera, in the targets' frame (cm) and the image (px)."""

    camera_rotvec: FloatArray  # (3,) world -> camera
    camera_cm: FloatArray  # (3,) camera centre
    focal_px: float
    principal_px: FloatArray  # (2,)
    centre_in_head_cm: FloatArray  # (3,) rotation centre in the head frame
    pupil_radius_cm: float
    kappa_rad: FloatArray  # (2,) optical minus visual axis at the primary position (az, el)
    rms_px: float  # fit residual
    primary_rad: FloatArray = field(default_factory=lambda: np.zeros(2))  # (2,) primary gaze in the head (az, el)

    def to_array(self) -> FloatArray:
        return np.concatenate(
            [
                self.camera_rotvec,
                self.camera_cm,
                [self.focal_px],
                self.principal_px,
                self.centre_in_head_cm,
                [self.pupil_radius_cm],
                self.kappa_rad,
                [self.rms_px],
                self.primary_rad,
            ]
        )

    @staticmethod
    def from_array(a: FloatArray) -> EyeGeometry:
        a = np.asarray(a, dtype=np.float64).reshape(-1)
        if a.shape != (GEOMETRY_SIZE,) or not np.all(np.isfinite(a)):
            raise CalibrationError("the calibration's head geometry is damaged; fit a new calibration")
        return EyeGeometry(
            a[0:3], a[3:6], float(a[6]), a[7:9], a[9:12], float(a[12]), a[13:15], float(a[15]), a[16:18]
        )

    def project(self, points_cm: FloatArray) -> FloatArray:
        q = (points_cm - self.camera_cm) @ rotation_matrix(self.camera_rotvec).T
        return np.asarray(self.principal_px + self.focal_px * q[:, :2] / q[:, 2:3])

    def pupils(self, centres_cm: FloatArray, head_rot: FloatArray, targets_cm: FloatArray) -> FloatArray:
        """Image of the pupil of an eye at ``centres_cm`` (n, 3), the head turned by ``head_rot``
        (n, 3, 3), looking at ``targets_cm`` (n, 3). Kappa is fixed in the head: it turns with it."""
        d = targets_cm - centres_cm
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        v = np.einsum("nji,nj->ni", head_rot, d)  # the visual axis in the head
        # Listing's law (Helmholtz 1867; Tweed & Vilis 1990): the eye reaches each gaze from the
        # primary position by the one rotation about an axis perpendicular to the primary
        # direction a, i.e. the shortest rotation taking a to v. The optical axis, kappa off
        # the visual one at the primary position, turns with it.
        a = _unfick(self.primary_rad[None, :])[0]
        o0 = _unfick((self.primary_rad + self.kappa_rad)[None, :])[0]
        k = np.cross(np.broadcast_to(a, v.shape), v)
        s = np.linalg.norm(k, axis=1, keepdims=True)
        c = (v @ a)[:, None]
        k = k / np.maximum(s, 1e-12)
        o = o0 * c + np.cross(k, np.broadcast_to(o0, v.shape)) * s + k * (k @ o0)[:, None] * (1.0 - c)
        o = np.einsum("nij,nj->ni", head_rot, o)
        return self.project(centres_cm + self.pupil_radius_cm * o)

    def optical_axes(self, pupils_px: FloatArray, centres_cm: FloatArray) -> FloatArray:
        """The optical axis (n, 3) that puts the pupil at ``pupils_px`` for an eye centred at
        ``centres_cm``: the camera's ray meets the pupil sphere (the nearer crossing; where the
        ray misses it, the sphere's point nearest the ray)."""
        rc = rotation_matrix(self.camera_rotvec)
        rays = np.column_stack([(pupils_px - self.principal_px) / self.focal_px, np.ones(len(pupils_px))]) @ rc
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        w = self.camera_cm - centres_cm
        b = np.sum(rays * w, axis=1)
        disc = b * b - (np.sum(w * w, axis=1) - self.pupil_radius_cm**2)
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        o = self.camera_cm + t[:, None] * rays - centres_cm
        return np.asarray(o / np.linalg.norm(o, axis=1, keepdims=True))


def _look_at(camera: FloatArray, target: FloatArray) -> FloatArray:
    """World -> camera rotation of a camera at ``camera`` looking at ``target``, image y down."""
    f = target - camera
    f /= np.linalg.norm(f)
    up = np.array([0.0, 0.0, 1.0]) if abs(f[2]) < 0.95 else np.array([0.0, 1.0, 0.0])
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(f, x), f])


def fit_eye_geometry(
    pupils_px: FloatArray,
    head_xyz_cm: FloatArray,
    head_rot: FloatArray,
    targets_cm: FloatArray,
    rng: np.random.Generator,
) -> EyeGeometry:
    """One eye's camera and eye from frames with a pupil, a head pose and the target looked at.

    Least squares on the pupils' image positions, started from cameras in front of the eye
    (level, 35 deg below, 35 deg above; near and far; upright and upside down): the best end
    point wins.
    """
    n = len(pupils_px)
    if n < MIN_HEAD_FRAMES:
        raise CalibrationError(
            f"only {n} frames with a pupil and a head pose; at least {MIN_HEAD_FRAMES} are needed to learn "
            "the head geometry: check that the head pose source tracked the head during the calibration"
        )
    idx = rng.choice(n, size=min(n, _FIT_FRAMES), replace=False)
    p, hx, hr, x = pupils_px[idx], head_xyz_cm[idx], head_rot[idx], targets_cm[idx]
    principal = np.median(pupils_px, axis=0)
    head_ref = hx.mean(axis=0)
    # Image scale per radian of gaze: sets each start's focal length for its distance.
    d0 = x - head_ref
    ang = _fick(d0 / np.linalg.norm(d0, axis=1, keepdims=True))
    px_per_rad = float(np.std(p) / max(float(np.std(ang)), 1e-3))
    # The mean gaze direction in the head frame: where the primary position starts.
    d_head = np.einsum("nji,nj->ni", hr, d0 / np.linalg.norm(d0, axis=1, keepdims=True)).mean(axis=0)
    primary0 = _fick((d_head / np.linalg.norm(d_head))[None, :])[0]

    def unpack(th: FloatArray) -> EyeGeometry:
        # Log-parameters clipped: a start that runs away must not overflow.
        focal, radius = math.exp(min(th[6], 15.0)), math.exp(min(th[10], 3.0))
        return EyeGeometry(
            th[0:3], th[3:6], focal, principal + th[13:15], th[7:10], radius, th[11:13], 0.0, primary0 + th[15:17]
        )

    def residual(th: FloatArray, p: FloatArray, hx: FloatArray, hr: FloatArray, x: FloatArray) -> FloatArray:
        g = unpack(th)
        centres = hx + np.einsum("nij,j->ni", hr, g.centre_in_head_cm)
        pred = g.pupils(centres, hr, x)
        prior = [
            (g.pupil_radius_cm - PUPIL_RADIUS_CM) / _PUPIL_RADIUS_SD_CM,
            *(th[13:15] / _PRINCIPAL_SD_PX),
            *(th[15:17] / _PRIMARY_SD_RAD),
        ]
        return np.concatenate([(pred - p).ravel(), prior])

    gaze_dir = x.mean(axis=0) - head_ref
    gaze_dir /= np.linalg.norm(gaze_dir)
    starts = []
    for elevation_deg in (-35.0, 0.0, 35.0):
        e = math.radians(elevation_deg)
        u = gaze_dir * math.cos(e) + np.array([0.0, 0.0, 1.0]) * math.sin(e)
        u /= np.linalg.norm(u)
        for distance_cm in (6.0, 60.0):
            cam = head_ref + distance_cm * u
            rc = _look_at(cam, head_ref)
            focal = px_per_rad * distance_cm / PUPIL_RADIUS_CM
            for roll in (0.0, math.pi):
                r0 = rotation_matrix(np.array([0.0, 0.0, roll])) @ rc
                starts.append(
                    np.concatenate(
                        [
                            rotvec_of(r0),
                            cam,
                            [math.log(focal)],
                            np.zeros(3),
                            [math.log(PUPIL_RADIUS_CM)],
                            [0.0, 0.0],  # kappa
                            [0.0, 0.0],  # principal point from the pupils' median
                            [0.0, 0.0],  # primary position from the mean gaze
                        ]
                    )
                )
    # Rough fits on a small subset pick the basin; the best two are refined on all frames.
    small = slice(0, min(len(p), 150))
    rough = []
    for th0 in starts:
        try:
            sol = least_squares(residual, th0, args=(p[small], hx[small], hr[small], x[small]), max_nfev=60)
        except (ValueError, FloatingPointError):
            continue
        if np.isfinite(sol.cost):
            rough.append(sol)
    if not rough:
        raise CalibrationError("the head geometry could not be fitted: no start converged; recalibrate")
    rough.sort(key=lambda s: s.cost)
    best = None
    for sol0 in rough[:2]:
        sol = least_squares(residual, sol0.x, args=(p, hx, hr, x), x_scale="jac", max_nfev=300)
        if best is None or sol.cost < best.cost:
            best = sol
    assert best is not None
    # Frames the model cannot explain (a saccade or a lid edge on the pupil, a glint taken for
    # it, a target not yet caught up with) are dropped once, beyond 3 rms, and the fit redone.
    err = np.linalg.norm(best.fun[:-_N_PRIORS].reshape(-1, 2), axis=1)
    inlier = err <= 3.0 * float(np.sqrt(np.mean(err**2)))
    if MIN_HEAD_FRAMES <= inlier.sum() < len(err):
        best = least_squares(
            residual, best.x, args=(p[inlier], hx[inlier], hr[inlier], x[inlier]), x_scale="jac", max_nfev=300
        )
    g = unpack(best.x)
    rms = float(np.sqrt(np.mean(best.fun[:-_N_PRIORS] ** 2)))
    log.info("eye geometry: camera at %s cm, f %.0f px, rms %.2f px", np.round(g.camera_cm, 1), g.focal_px, rms)
    return EyeGeometry(
        g.camera_rotvec, g.camera_cm, g.focal_px, g.principal_px, g.centre_in_head_cm, g.pupil_radius_cm, g.kappa_rad, rms,
        g.primary_rad,
    )


def closest_points(p1: FloatArray, u: FloatArray, p2: FloatArray, v: FloatArray) -> FloatArray:
    """Midpoints of the shortest segments between lines p1 + s u and p2 + t v (unit u, v), (n, 3)."""
    w0 = p1 - p2
    b = np.sum(u * v, axis=1)
    d = np.sum(u * w0, axis=1)
    e = np.sum(v * w0, axis=1)
    den = np.maximum(1.0 - b * b, 1e-12)
    s = (b * e - d) / den
    t = (e - b * d) / den
    return np.asarray(0.5 * (p1 + s[:, None] * u + p2 + t[:, None] * v))


@dataclass(frozen=True)
class HeadCorrection:
    """Both eyes' geometry and the reference head pose the gaze model answers for."""

    left: EyeGeometry
    right: EyeGeometry
    ref_xyz_cm: FloatArray  # (3,)
    ref_rot: FloatArray  # (3, 3) head -> targets' frame
    # (2, 2, 3): per eye, the lowest and highest eye-centre displacement the calibration saw.
    seen_cm: FloatArray

    @staticmethod
    def fit(
        left_px: FloatArray,
        right_px: FloatArray,
        head_xyz_cm: FloatArray,
        head_q_wxyz: FloatArray,
        targets_cm: FloatArray,
        rng: np.random.Generator | None = None,
    ) -> HeadCorrection:
        rng = rng if rng is not None else np.random.default_rng(0)
        rot = quaternions_to_matrices(head_q_wxyz)
        pose_ok = np.all(np.isfinite(head_xyz_cm), axis=1) & np.all(np.isfinite(head_q_wxyz), axis=1)
        ref_xyz = head_xyz_cm[pose_ok].mean(axis=0)
        qm = np.asarray(head_q_wxyz, dtype=np.float64)[pose_ok]
        qm = qm * np.sign(qm @ qm[0])[:, None]  # one hemisphere before averaging
        ref_rot = quaternions_to_matrices(qm.mean(axis=0, keepdims=True))[0]
        eyes = []
        for px in (left_px, right_px):
            ok = pose_ok & np.all(np.isfinite(px), axis=1) & np.all(np.isfinite(targets_cm), axis=1)
            eyes.append(fit_eye_geometry(px[ok], head_xyz_cm[ok], rot[ok], targets_cm[ok], rng))
        partial = HeadCorrection(eyes[0], eyes[1], ref_xyz, ref_rot, np.zeros((2, 2, 3)))
        disp = partial.displacements(head_xyz_cm[pose_ok], rot[pose_ok])
        seen = np.stack([np.stack([d.min(axis=0), d.max(axis=0)]) for d in disp])
        return HeadCorrection(eyes[0], eyes[1], ref_xyz, ref_rot, seen)

    def centres(self, head_xyz_cm: FloatArray, head_rot: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Both eyes' rotation centres (n, 3) for head poses (n, 3) and (n, 3, 3)."""
        return (
            head_xyz_cm + np.einsum("nij,j->ni", head_rot, self.left.centre_in_head_cm),
            head_xyz_cm + np.einsum("nij,j->ni", head_rot, self.right.centre_in_head_cm),
        )

    def reference_centres(self) -> tuple[FloatArray, FloatArray]:
        return (
            self.ref_xyz_cm + self.ref_rot @ self.left.centre_in_head_cm,
            self.ref_xyz_cm + self.ref_rot @ self.right.centre_in_head_cm,
        )

    def displacements(self, head_xyz_cm: FloatArray, head_rot: FloatArray) -> tuple[FloatArray, FloatArray]:
        cl, cr = self.centres(head_xyz_cm, head_rot)
        rl, rr = self.reference_centres()
        return cl - rl, cr - rr

    def excess_cm(self, head_xyz_cm: FloatArray, head_rot: FloatArray) -> FloatArray:
        """(n,) how far the eye centres lie beyond the calibrated range (the larger of the two)."""
        out = np.zeros(len(head_xyz_cm))
        for e, d in enumerate(self.displacements(head_xyz_cm, head_rot)):
            lo, hi = self.seen_cm[e, 0] - EXCESS_MARGIN_CM, self.seen_cm[e, 1] + EXCESS_MARGIN_CM
            ex = np.maximum(lo - d, 0.0) + np.maximum(d - hi, 0.0)
            out = np.maximum(out, np.sqrt(np.sum(ex * ex, axis=1)))
        return out

    def to_reference(
        self, left_px: FloatArray, right_px: FloatArray, head_xyz_cm: FloatArray, head_rot: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """The pupils (n, 2) each as it would be seen with the head at the reference pose."""
        out = []
        for g, px, c, c0 in zip(
            (self.left, self.right),
            (left_px, right_px),
            self.centres(head_xyz_cm, head_rot),
            self.reference_centres(),
            strict=True,
        ):
            o = g.optical_axes(px, c)
            out.append(g.project(c0 + g.pupil_radius_cm * o))
        return out[0], out[1]

    def move_point(
        self, points_cm: FloatArray, head_xyz_cm: FloatArray, head_rot: FloatArray, *, to_reference: bool
    ) -> FloatArray:
        """A fixation point seen from the eyes at the reference pose, moved with the eyes to the
        given pose (or back, ``to_reference``): both rays keep their directions, their origins
        move with the eye centres, and the new point is where they come closest."""
        cl, cr = self.centres(head_xyz_cm, head_rot)
        rl, rr = (np.broadcast_to(c, cl.shape) for c in self.reference_centres())
        (fl, fr), (tl, tr) = ((cl, cr), (rl, rr)) if to_reference else ((rl, rr), (cl, cr))
        u = points_cm - fl
        u = u / np.linalg.norm(u, axis=1, keepdims=True)
        v = points_cm - fr
        v = v / np.linalg.norm(v, axis=1, keepdims=True)
        return closest_points(tl, u, tr, v)

    def to_arrays(self) -> dict[str, FloatArray]:
        return {
            "head_eye_left": self.left.to_array(),
            "head_eye_right": self.right.to_array(),
            "head_ref_xyz": np.asarray(self.ref_xyz_cm, dtype=np.float64),
            "head_ref_rot": np.asarray(self.ref_rot, dtype=np.float64),
            "head_seen": np.asarray(self.seen_cm, dtype=np.float64),
        }

    @staticmethod
    def from_arrays(left: FloatArray, right: FloatArray, ref_xyz: FloatArray, ref_rot: FloatArray, seen: FloatArray) -> HeadCorrection:
        return HeadCorrection(
            EyeGeometry.from_array(left),
            EyeGeometry.from_array(right),
            np.asarray(ref_xyz, dtype=np.float64).reshape(3),
            np.asarray(ref_rot, dtype=np.float64).reshape(3, 3),
            np.asarray(seen, dtype=np.float64).reshape(2, 2, 3),
        )


Vec = tuple[float, float, float]


def _t3(a: FloatArray) -> Vec:
    return (float(a[0]), float(a[1]), float(a[2]))


class LiveHeadCorrection:
    """``HeadCorrection`` for one sample at a time, on plain floats: the live path's dozen NumPy
    calls on arrays of one cost more than the arithmetic (tests check it against the arrays)."""

    def __init__(self, head: HeadCorrection) -> None:
        self._eyes = []
        for g, c0 in zip((head.left, head.right), head.reference_centres(), strict=True):
            rc = rotation_matrix(g.camera_rotvec)
            self._eyes.append(
                (
                    tuple(float(v) for v in rc.ravel()),
                    _t3(g.camera_cm),
                    float(g.focal_px),
                    (float(g.principal_px[0]), float(g.principal_px[1])),
                    _t3(g.centre_in_head_cm),
                    float(g.pupil_radius_cm),
                    _t3(c0),
                )
            )
        self._seen = [
            (tuple(float(v) - EXCESS_MARGIN_CM for v in head.seen_cm[e, 0]), tuple(float(v) + EXCESS_MARGIN_CM for v in head.seen_cm[e, 1]))
            for e in range(2)
        ]

    def centres(self, p: Vec, r: tuple[float, ...]) -> tuple[Vec, Vec]:
        out = []
        for eye in self._eyes:
            c = eye[4]
            out.append(
                (
                    p[0] + r[0] * c[0] + r[1] * c[1] + r[2] * c[2],
                    p[1] + r[3] * c[0] + r[4] * c[1] + r[5] * c[2],
                    p[2] + r[6] * c[0] + r[7] * c[1] + r[8] * c[2],
                )
            )
        return out[0], out[1]

    def to_reference(self, e: int, x_px: float, y_px: float, centre: Vec) -> tuple[float, float]:
        """One eye's pupil as seen with the head at the reference pose (``HeadCorrection.to_reference``)."""
        rc, cam, f, (px, py), _, rad, c0 = self._eyes[e]
        a, b = (x_px - px) / f, (y_px - py) / f
        # The camera's ray in the world: rc^T (a, b, 1).
        dx = rc[0] * a + rc[3] * b + rc[6]
        dy = rc[1] * a + rc[4] * b + rc[7]
        dz = rc[2] * a + rc[5] * b + rc[8]
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / n, dy / n, dz / n
        wx, wy, wz = cam[0] - centre[0], cam[1] - centre[1], cam[2] - centre[2]
        bb = dx * wx + dy * wy + dz * wz
        disc = bb * bb - (wx * wx + wy * wy + wz * wz - rad * rad)
        t = -bb - math.sqrt(disc if disc > 0.0 else 0.0)
        ox, oy, oz = wx + t * dx, wy + t * dy, wz + t * dz
        n = math.sqrt(ox * ox + oy * oy + oz * oz)
        sx = c0[0] + rad * ox / n - cam[0]
        sy = c0[1] + rad * oy / n - cam[1]
        sz = c0[2] + rad * oz / n - cam[2]
        qx = rc[0] * sx + rc[1] * sy + rc[2] * sz
        qy = rc[3] * sx + rc[4] * sy + rc[5] * sz
        qz = rc[6] * sx + rc[7] * sy + rc[8] * sz
        return px + f * qx / qz, py + f * qy / qz

    def excess_cm(self, centres: tuple[Vec, Vec]) -> float:
        worst = 0.0
        for e, c in enumerate(centres):
            lo, hi = self._seen[e]
            c0 = self._eyes[e][6]
            total = 0.0
            for k in range(3):
                d = c[k] - c0[k]
                ex = lo[k] - d if d < lo[k] else d - hi[k] if d > hi[k] else 0.0
                total += ex * ex
            worst = max(worst, math.sqrt(total))
        return worst

    def move_point(self, x: Vec, centres: tuple[Vec, Vec]) -> Vec:
        """A point seen from the reference eyes, moved with them to ``centres``."""
        (l0, r0), (l1, r1) = (self._eyes[0][6], self._eyes[1][6]), centres
        u = (x[0] - l0[0], x[1] - l0[1], x[2] - l0[2])
        nu = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
        u = (u[0] / nu, u[1] / nu, u[2] / nu)
        v = (x[0] - r0[0], x[1] - r0[1], x[2] - r0[2])
        nv = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        v = (v[0] / nv, v[1] / nv, v[2] / nv)
        w0 = (l1[0] - r1[0], l1[1] - r1[1], l1[2] - r1[2])
        b = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
        d = u[0] * w0[0] + u[1] * w0[1] + u[2] * w0[2]
        e = v[0] * w0[0] + v[1] * w0[1] + v[2] * w0[2]
        den = max(1.0 - b * b, 1e-12)
        s, t = (b * e - d) / den, (e - b * d) / den
        return (
            0.5 * (l1[0] + s * u[0] + r1[0] + t * v[0]),
            0.5 * (l1[1] + s * u[1] + r1[1] + t * v[1]),
            0.5 * (l1[2] + s * u[2] + r1[2] + t * v[2]),
        )
