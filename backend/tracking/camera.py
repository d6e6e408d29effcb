"""The bionic eye's camera: the pinhole model (paper 002 eq. 12), the target's angle offsets
(eqs. 13-14) and chessboard calibration with OpenCV.

Frames. ``project``/``unproject`` work in the camera's *optical* frame, OpenCV's: x right, y down,
z along the optical axis (the paper's eq. 13 puts the target on the optical axis at
``(0, 0, z_T)``). The eye's platform frame (``backend.tracking.spm``, ``backend.types``) has x
along the line of sight, y left, z up; ``OPTICAL_FROM_EYE`` maps one to the other. Pixels follow
``backend.types``: origin at the top-left pixel's centre, u (x) right, v (y) down, as OpenCV's.

Angle offsets. Eq. 13 writes the target's direction as ``Rz(alpha) Ry(beta) Rx(gamma) (0, 0, z_T)``
and eq. 14 solves it as::

    alpha = arctan(u/fx - u0/fx)
    beta  = arctan(fx/fy * sqrt((v - v0)^2 / (fx^2 + (u - u0)^2)))

With ``x = (u - u0)/fx`` and ``y = (v - v0)/fy`` this is ``alpha = atan(x)`` (the turn about the
camera's vertical axis) and ``beta = atan(|y| / sqrt(1 + x^2))`` (the elevation of the ray after
that turn): exactly the pan-then-tilt (Fick) angles of the undistorted ray, except that the square
root drops the sign of ``v - v0``. ``angle_offsets`` keeps the paper's formulas, restores that sign
and maps them onto the eye's convention (pan about the platform's z = up, positive to the left;
tilt about its y, positive down)::

    offset = EyeAngles(pan = -alpha, tilt = sign(v - v0) * beta, roll = 0)

``angle_offsets_exact`` does the same from the ray unprojected *through the lens distortion* by
atan2; the two agree exactly without distortion and near the centre with it. Either offset is a
rotation in the camera's own frame: the eye looks at the target after
``R_new = R @ spm.rotation(offset)`` (``Rz(pan) @ Ry(tilt)``: pan first, as eq. 13 composes them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.errors import InputDataError
from backend.types import EyeAngles

FloatArray = NDArray[np.float64]

OPTICAL_FROM_EYE = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""Maps a vector in the eye's platform frame (x sight, y left, z up) to the optical frame (x right,
y down, z sight): ``p_optical = OPTICAL_FROM_EYE @ p_eye``. Its transpose maps back."""

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@dataclass(frozen=True, slots=True)
class PinholeCamera:
    """Intrinsics of eq. 12 in pixels, the image size, and OpenCV's distortion coefficients
    ``(k1, k2, p1, p2[, k3[, ...]])`` (empty: none)."""

    fx_px: float
    fy_px: float
    u0_px: float
    v0_px: float
    width_px: int
    height_px: int
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not (
            self.fx_px > 0 and self.fy_px > 0 and math.isfinite(self.fx_px) and math.isfinite(self.fy_px)
        ):
            raise InputDataError(
                f"focal lengths must be positive pixels, got fx={self.fx_px!r}, fy={self.fy_px!r}"
            )
        if not (math.isfinite(self.u0_px) and math.isfinite(self.v0_px)):
            raise InputDataError("the principal point must be finite")
        if self.width_px <= 0 or self.height_px <= 0:
            raise InputDataError(f"the image size must be positive, got {self.width_px} x {self.height_px}")
        if len(self.distortion) not in (0, 4, 5, 8, 12, 14):
            raise InputDataError(
                f"OpenCV takes 4, 5, 8, 12 or 14 distortion coefficients, got {len(self.distortion)}"
            )

    @staticmethod
    def from_fovy(width_px: int, height_px: int, fovy_deg: float) -> PinholeCamera:
        """Square pixels, principal point at the image centre, vertical field of view ``fovy_deg``
        (MuJoCo's camera model)."""
        f = (height_px / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)
        return PinholeCamera(f, f, (width_px - 1) / 2.0, (height_px - 1) / 2.0, width_px, height_px)

    @property
    def matrix(self) -> FloatArray:
        """K of eq. 12."""
        return np.array([[self.fx_px, 0.0, self.u0_px], [0.0, self.fy_px, self.v0_px], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> FloatArray:
        return np.asarray(self.distortion, dtype=np.float64)

    @property
    def principal_point_px(self) -> tuple[float, float]:
        """Where the optical axis meets the image: s* of eq. 11 (the target on the optical axis)."""
        return (self.u0_px, self.v0_px)

    @property
    def image_centre_px(self) -> tuple[float, float]:
        """The geometric centre of the image ((W-1)/2, (H-1)/2) in pixel-centre coordinates."""
        return ((self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0)

    @property
    def has_distortion(self) -> bool:
        return any(d != 0.0 for d in self.distortion)

    def project(self, points_optical: ArrayLike) -> FloatArray:
        """Pixels (N, 2) of points (N, 3) or one point (3,) in the optical frame (eq. 12, then the
        lens distortion). Points at or behind the camera (z <= 0) give NaN."""
        p = np.asarray(points_optical, dtype=np.float64)
        single = p.ndim == 1
        p = p.reshape(-1, 3)
        out = np.full((len(p), 2), np.nan)
        front = p[:, 2] > 1e-12
        if np.any(front):
            q = p[front]
            if self.has_distortion:
                uv, _ = cv2.projectPoints(q, np.zeros(3), np.zeros(3), self.matrix, self.dist_coeffs)
                out[front] = uv.reshape(-1, 2)
            else:  # eq. 12
                out[front, 0] = self.fx_px * q[:, 0] / q[:, 2] + self.u0_px
                out[front, 1] = self.fy_px * q[:, 1] / q[:, 2] + self.v0_px
        return out[0] if single else out

    def unproject(self, u_px: ArrayLike, v_px: ArrayLike) -> FloatArray:
        """Rays (N, 3) = (x, y, 1) in the optical frame through pixels (u, v), undistorted (scalars
        give one ray (3,)). The inverse of ``project`` up to the depth."""
        u = np.asarray(u_px, dtype=np.float64)
        v = np.asarray(v_px, dtype=np.float64)
        single = u.ndim == 0 and v.ndim == 0
        u, v = np.broadcast_arrays(u.reshape(-1), v.reshape(-1))
        xy: FloatArray
        if self.has_distortion:
            pts = np.stack([u, v], axis=1).reshape(-1, 1, 2)
            # OpenCV's stubs type its result as Any: say the dtype it returns (float64 for float64 points).
            xy = np.asarray(
                cv2.undistortPoints(pts, self.matrix, self.dist_coeffs, criteria=_UNDISTORT_CRITERIA),
                dtype=np.float64,
            ).reshape(-1, 2)
        else:
            xy = np.stack([(u - self.u0_px) / self.fx_px, (v - self.v0_px) / self.fy_px], axis=1)
        rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        return rays[0] if single else rays

    def project_eye(self, points_eye: ArrayLike) -> FloatArray:
        """``project`` of points given in the eye's platform frame (x sight, y left, z up)."""
        p = np.asarray(points_eye, dtype=np.float64)
        return self.project(p @ OPTICAL_FROM_EYE.T)


def eq14_alpha_beta(camera: PinholeCamera, u_px: float, v_px: float) -> tuple[float, float]:
    """The paper's eq. 14 verbatim: (alpha, beta) [rad]; beta >= 0 (the square root drops its sign)."""
    fx, fy = camera.fx_px, camera.fy_px
    du, dv = u_px - camera.u0_px, v_px - camera.v0_px
    alpha = math.atan(u_px / fx - camera.u0_px / fx)
    beta = math.atan(fx / fy * math.sqrt(dv * dv / (fx * fx + du * du)))
    return alpha, beta


def angle_offsets(camera: PinholeCamera, u_px: float, v_px: float) -> EyeAngles:
    """The turn (pan, tilt, 0) of the eye, in its own frame, that brings pixel (u, v) to the optical
    axis, by the paper's eq. 14 (lens distortion ignored; the tilt's sign restored)."""
    alpha, beta = eq14_alpha_beta(camera, u_px, v_px)
    return EyeAngles(-alpha, math.copysign(beta, v_px - camera.v0_px), 0.0)


def angle_offsets_exact(camera: PinholeCamera, u_px: float, v_px: float) -> EyeAngles:
    """As ``angle_offsets`` but from the ray unprojected through the distortion, by atan2."""
    x, y, z = (float(c) for c in camera.unproject(u_px, v_px))
    return EyeAngles(-math.atan2(x, z), math.atan2(y, math.hypot(x, z)), 0.0)


# -- calibration ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImageCalibration:
    """One picture's part in a calibration: ``corners_px`` (N, 2) as detected and refined (None if
    the board was not found), its reprojection RMS and the board's pose (OpenCV rvec/tvec, mm)."""

    index: int
    found: bool
    corners_px: FloatArray | None
    rms_px: float = math.nan
    rvec: tuple[float, float, float] | None = None
    tvec_mm: tuple[float, float, float] | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-able (NaN as None), for ``backend.study.cameras``' ``images``."""
        return {
            "index": self.index,
            "found": self.found,
            "rms_px": None if not math.isfinite(self.rms_px) else float(self.rms_px),
            "corners_px": None if self.corners_px is None else np.round(self.corners_px, 3).tolist(),
        }


@dataclass(frozen=True)
class CalibrationResult:
    """A fitted camera (intrinsics and OpenCV's 5 distortion coefficients k1, k2, p1, p2, k3), the
    overall RMS reprojection error and every picture's own result, in input order."""

    camera: PinholeCamera
    rms_px: float
    images: tuple[ImageCalibration, ...]
    pattern_size: tuple[int, int]
    square_mm: float
    flags: int = field(default=0)

    @property
    def per_image_rms_px(self) -> tuple[float, ...]:
        return tuple(im.rms_px for im in self.images)

    @property
    def corners_px(self) -> tuple[FloatArray | None, ...]:
        return tuple(im.corners_px for im in self.images)

    @property
    def used_images(self) -> int:
        return sum(im.found for im in self.images)

    def board(self) -> dict[str, Any]:
        """The chessboard, JSON-able, for ``backend.study.cameras``' ``board``."""
        return {"inner_corners": list(self.pattern_size), "square_mm": self.square_mm}


def chessboard_object_points(pattern_size: tuple[int, int], square_mm: float) -> FloatArray:
    """The inner corners (N, 3) in the board's frame [mm], row by row as OpenCV detects them."""
    cols, rows = pattern_size
    grid = np.zeros((rows * cols, 3), np.float64)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_mm
    return grid


def _vec3(a: ArrayLike) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in np.asarray(a, dtype=np.float64).reshape(3))
    return (x, y, z)


def _gray(image: ArrayLike, index: int) -> NDArray[np.uint8]:
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise InputDataError(f"image {index} must be 8-bit (uint8), got {a.dtype}")
    if a.ndim == 2:
        return a
    if a.ndim == 3 and a.shape[2] == 3:
        return np.asarray(cv2.cvtColor(a, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
    if a.ndim == 3 and a.shape[2] == 1:
        return a[:, :, 0]
    raise InputDataError(f"image {index} must be H x W (gray) or H x W x 3 (BGR), got shape {a.shape}")


def detect_chessboard(gray: NDArray[np.uint8], pattern_size: tuple[int, int]) -> FloatArray | None:
    """The inner corners (N, 2) refined to sub-pixel, or None if the whole board was not found."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    try:
        found, corners = cv2.findChessboardCorners(gray, pattern_size, flags=flags)
    except cv2.error:  # e.g. a picture too small for the detector's thresholds: no board in it
        return None
    if not found or corners is None:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 60, 1e-4)
    # the search window scales with the board's spacing in the picture (at most 11 x 11)
    c = corners.reshape(-1, 2)
    spacing = float(np.min(np.linalg.norm(np.diff(c[: pattern_size[0]], axis=0), axis=1)))
    half = int(max(2, min(5, spacing / 4)))
    refined = cv2.cornerSubPix(gray, corners.astype(np.float32), (half, half), (-1, -1), criteria)
    return np.asarray(refined, dtype=np.float64).reshape(-1, 2)


def calibrate_from_chessboards(
    images: Sequence[ArrayLike],
    pattern_size: tuple[int, int],
    square_mm: float,
    *,
    skip_unusable: bool = False,
    fix_k3: bool = True,
    min_images: int = 3,
) -> CalibrationResult:
    """Fit the camera from pictures of a chessboard with ``pattern_size`` = (columns, rows) of inner
    corners and squares ``square_mm`` wide (``findChessboardCorners``, ``cornerSubPix``,
    ``calibrateCamera``).

    Raises ``InputDataError`` for mixed image sizes, for a picture where the board was not found
    (unless ``skip_unusable``: that picture is then reported with ``found=False``), and for fewer
    than ``min_images`` usable pictures. ``fix_k3`` keeps k3 = 0 (for ordinary, non-fisheye lenses:
    k3 is poorly determined by a few views and otherwise over-fits).
    """
    cols, rows = (int(n) for n in pattern_size)
    if cols < 2 or rows < 2:
        raise InputDataError(f"a chessboard needs at least 2 x 2 inner corners, got {pattern_size!r}")
    if not (square_mm > 0 and math.isfinite(square_mm)):
        raise InputDataError(f"the chessboard's square size must be a positive length, got {square_mm!r} mm")
    if len(images) == 0:
        raise InputDataError("no images given: take at least 3 pictures of the chessboard")
    grays = [_gray(im, i) for i, im in enumerate(images)]
    sizes = {g.shape for g in grays}
    if len(sizes) > 1:
        listed = ", ".join(f"image {i}: {g.shape[1]} x {g.shape[0]}" for i, g in enumerate(grays))
        raise InputDataError(
            f"the images differ in size ({listed}); take every picture with one camera setting"
        )
    height, width = grays[0].shape
    detections = [detect_chessboard(g, (cols, rows)) for g in grays]
    missing = [i for i, d in enumerate(detections) if d is None]
    if missing and not skip_unusable:
        which = ", ".join(str(i) for i in missing)
        raise InputDataError(
            f"no chessboard corners ({cols} x {rows} inner corners) found in image {which}: show the whole "
            "board, flat, sharp and well lit, or drop that picture"
        )
    usable = [i for i, d in enumerate(detections) if d is not None]
    if len(usable) < min_images:
        raise InputDataError(
            f"only {len(usable)} of {len(grays)} images show the whole chessboard; fewer than {min_images} "
            "usable images cannot fit the camera: take more pictures at varied angles"
        )
    obj = chessboard_object_points((cols, rows), square_mm).astype(np.float32)
    object_points = [obj for _ in usable]
    image_points = [np.asarray(detections[i], dtype=np.float32).reshape(-1, 1, 2) for i in usable]
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(
        object_points, image_points, (width, height), None, None, flags=flags, criteria=criteria
    )
    if not (math.isfinite(rms) and np.all(np.isfinite(k)) and np.all(np.isfinite(dist))):
        raise InputDataError(
            "the calibration did not converge: take more pictures at varied angles and distances"
        )
    dist5 = np.zeros(5)
    flat = np.asarray(dist, dtype=np.float64).reshape(-1)
    dist5[: min(5, len(flat))] = flat[:5]
    camera = PinholeCamera(
        fx_px=float(k[0, 0]),
        fy_px=float(k[1, 1]),
        u0_px=float(k[0, 2]),
        v0_px=float(k[1, 2]),
        width_px=int(width),
        height_px=int(height),
        distortion=tuple(float(d) for d in dist5),
    )
    results: list[ImageCalibration] = []
    pose = {i: (rvecs[n], tvecs[n]) for n, i in enumerate(usable)}
    for i, det in enumerate(detections):
        if det is None:
            results.append(ImageCalibration(index=i, found=False, corners_px=None))
            continue
        rvec, tvec = pose[i]
        proj, _ = cv2.projectPoints(obj.astype(np.float64), rvec, tvec, k, dist)
        err = proj.reshape(-1, 2) - det
        results.append(
            ImageCalibration(
                index=i,
                found=True,
                corners_px=det,
                rms_px=float(np.sqrt(np.mean(np.sum(err * err, axis=1)))),
                rvec=_vec3(rvec),
                tvec_mm=_vec3(tvec),
            )
        )
    return CalibrationResult(
        camera=camera,
        rms_px=float(rms),
        images=tuple(results),
        pattern_size=(cols, rows),
        square_mm=float(square_mm),
        flags=int(flags),
    )
