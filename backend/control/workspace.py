"""The workspace plane of paper 001 and its transform to the robot base.

Paper 001 sec. II-C: "All gaze data are mapped into a 2D coordinate system aligned with
the workspace Sigma_WS. The origin of Sigma_WS is positioned in the upper left corner of
the workspace." A 2-D remote eye tracker (Tobii EyeX there) reports the point of regard
in the plane's pixel matrix: x to the right, y down, both in pixels.

Conventions here:

- Pixel coordinates are continuous with (0, 0) at the workspace's upper left *corner*
  and (width_px, height_px) at its lower right corner; ``px -> m`` is a per-axis scale
  ``size_m / size_px`` (the two axes may differ if the configured pixel matrix is not
  square on the physical area).
- Sigma_WS in metres: x right, y down (the pixel axes scaled), z = x cross y, so the frame
  is right-handed and z points *into* the workspace, away from the participant (like a
  camera's optical axis). A "height above the plane" is measured towards the
  participant, i.e. along -z_WS.
- The robot base frame Sigma_B is the world frame of ``backend.types`` (x right of the
  robot, y towards the participant, z up). Transforms here are in metres; the rest of
  Vergence talks centimetres at its boundaries (``Vec3`` cm), so ``to_base_cm`` converts.

Eq. 5 of paper 001, the fixation group FG_i mapped into the base frame::

    FG_i^B = T_WS^B FG_i^WS

with T_WS^B the homogeneous transform from Sigma_WS to Sigma_B. It is either configured
(origin and orientation of the plane in the base frame, ``WorkspacePlane.from_axes``) or
measured by touching the plane's corners with the arm's end point and fitting a rigid
transform to them (``fit_plane_from_corners``: Kabsch's least-squares fit by SVD).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.errors import CalibrationError, InputDataError
from backend.types import Vec3

CORNER_ORDER = ("upper left", "upper right", "lower right", "lower left")
"""The order in which touched corners are given, as the participant sees the plane."""

_ORTHO_TOL = 1e-6


class WorkspaceFitError(CalibrationError):
    """Touched corners that do not define the workspace rectangle (the message says which and why)."""


def _as_size_px(size_px: Sequence[float]) -> tuple[int, int]:
    if len(size_px) != 2:
        raise InputDataError(f"size_px must be (width, height), got {size_px!r}")
    w, h = size_px
    if not (float(w).is_integer() and float(h).is_integer() and w > 0 and h > 0):
        raise InputDataError(f"size_px must be two positive whole numbers of pixels, got {size_px!r}")
    return int(w), int(h)


def _as_size_m(size_m: Sequence[float]) -> tuple[float, float]:
    if len(size_m) != 2:
        raise InputDataError(f"size_m must be (width, height), got {size_m!r}")
    w, h = float(size_m[0]), float(size_m[1])
    if not (math.isfinite(w) and math.isfinite(h) and w > 0 and h > 0):
        raise InputDataError(f"size_m must be two positive lengths in metres, got {size_m!r}")
    return w, h


def _rigid(rotation: NDArray[np.float64], origin: NDArray[np.float64]) -> NDArray[np.float64]:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = origin
    t.setflags(write=False)
    return t


@dataclass(frozen=True, eq=False)
class WorkspacePlane:
    """The workspace rectangle: its pixel matrix, its size in metres and T_WS^B.

    ``T_base_ws`` is the 4 x 4 homogeneous transform T_WS^B (metres): a point p in
    Sigma_WS maps to ``T_base_ws @ [p, 1]`` in the base frame. Its rotation columns are
    the plane's x (right), y (down) and z (into the plane) axes in the base frame, its
    translation the upper left corner.
    """

    size_px: tuple[int, int]
    size_m: tuple[float, float]
    T_base_ws: NDArray[np.float64]

    def __post_init__(self) -> None:
        object.__setattr__(self, "size_px", _as_size_px(self.size_px))
        object.__setattr__(self, "size_m", _as_size_m(self.size_m))
        t = np.array(self.T_base_ws, dtype=np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise InputDataError("T_base_ws must be a finite 4 x 4 matrix")
        r = t[:3, :3]
        if not np.allclose(t[3], (0.0, 0.0, 0.0, 1.0), atol=_ORTHO_TOL):
            raise InputDataError("T_base_ws must be homogeneous: its last row must be (0, 0, 0, 1)")
        if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise InputDataError(
                "T_base_ws must be a rigid transform: its rotation must be orthonormal with determinant +1"
            )
        t.setflags(write=False)
        object.__setattr__(self, "T_base_ws", t)

    # -- construction -----------------------------------------------------------------------
    @staticmethod
    def from_axes(
        origin_base_m: ArrayLike,
        x_axis_base: ArrayLike,
        y_axis_base: ArrayLike,
        size_m: Sequence[float],
        size_px: Sequence[float],
    ) -> WorkspacePlane:
        """A configured plane: its upper left corner and its right (x) and down (y) directions
        in the base frame. The directions are normalised; they must be perpendicular."""
        o = np.asarray(origin_base_m, dtype=np.float64).reshape(-1)
        x = np.asarray(x_axis_base, dtype=np.float64).reshape(-1)
        y = np.asarray(y_axis_base, dtype=np.float64).reshape(-1)
        if o.shape != (3,) or x.shape != (3,) or y.shape != (3,):
            raise InputDataError("origin and axes must be 3-vectors in the base frame")
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise InputDataError("origin and axes must be finite numbers")
        nx, ny = float(np.linalg.norm(x)), float(np.linalg.norm(y))
        if nx < 1e-12 or ny < 1e-12:
            raise InputDataError("the plane's x and y axes must be non-zero vectors")
        x, y = x / nx, y / ny
        if abs(float(np.dot(x, y))) > 1e-6:
            raise InputDataError(
                f"the plane's x and y axes must be perpendicular (their angle is "
                f"{math.degrees(math.acos(max(-1.0, min(1.0, float(np.dot(x, y)))))):.3f} deg)"
            )
        z = np.cross(x, y)
        return WorkspacePlane(_as_size_px(size_px), _as_size_m(size_m), _rigid(np.column_stack([x, y, z]), o))

    # -- geometry ---------------------------------------------------------------------------
    @property
    def rotation(self) -> NDArray[np.float64]:
        """R_WS^B (3 x 3): the plane's x, y, z axes as columns in the base frame."""
        return self.T_base_ws[:3, :3]

    @property
    def origin_base_m(self) -> NDArray[np.float64]:
        """The upper left corner in the base frame [m]."""
        return self.T_base_ws[:3, 3]

    @property
    def normal_base(self) -> NDArray[np.float64]:
        """Unit normal towards the participant (-z_WS) in the base frame: the hover direction."""
        return -self.T_base_ws[:3, 2]

    @property
    def m_per_px(self) -> tuple[float, float]:
        return self.size_m[0] / self.size_px[0], self.size_m[1] / self.size_px[1]

    def contains_px(self, x_px: float, y_px: float) -> bool:
        """Whether a pixel position lies on the workspace (edges included)."""
        return 0.0 <= x_px <= self.size_px[0] and 0.0 <= y_px <= self.size_px[1]

    def px_to_ws_m(self, x_px: float, y_px: float) -> tuple[float, float]:
        """Pixels to metres in Sigma_WS (x right, y down, from the upper left corner)."""
        sx, sy = self.m_per_px
        return x_px * sx, y_px * sy

    def to_base(self, x_px: float, y_px: float, height_m: float = 0.0) -> NDArray[np.float64]:
        """Eq. 5: the fixation group (x_px, y_px) as a point in the base frame [m],
        ``height_m`` above the plane along its normal towards the participant."""
        if not (math.isfinite(x_px) and math.isfinite(y_px) and math.isfinite(height_m)):
            raise InputDataError(f"plane position must be finite, got ({x_px}, {y_px}) px, {height_m} m")
        x_m, y_m = self.px_to_ws_m(x_px, y_px)
        fg_ws = np.array([x_m, y_m, -height_m, 1.0])  # homogeneous FG_i^WS
        return (self.T_base_ws @ fg_ws)[:3]

    def to_base_cm(self, x_px: float, y_px: float, height_m: float = 0.0) -> Vec3:
        """``to_base`` in centimetres, as ``Vec3`` (the unit of intents and arm commands)."""
        p = self.to_base(x_px, y_px, height_m) * 100.0
        return Vec3(float(p[0]), float(p[1]), float(p[2]))

    def from_base(self, point_base_m: ArrayLike) -> tuple[float, float, float]:
        """The inverse of ``to_base``: (x_px, y_px, height_m) of a base-frame point [m]."""
        p = np.asarray(point_base_m, dtype=np.float64).reshape(-1)
        if p.shape != (3,):
            raise InputDataError("a base-frame point must be a 3-vector")
        q = self.rotation.T @ (p - self.origin_base_m)
        sx, sy = self.m_per_px
        return float(q[0] / sx), float(q[1] / sy), float(-q[2])

    def corners_base_m(self) -> NDArray[np.float64]:
        """The four corners in ``CORNER_ORDER`` in the base frame, (4, 3) [m]."""
        w, h = self.size_px
        return np.array([self.to_base(x, y) for x, y in ((0, 0), (w, 0), (w, h), (0, h))])

    # -- storage ----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "size_px": list(self.size_px),
            "size_m": list(self.size_m),
            "T_base_ws": [list(map(float, row)) for row in self.T_base_ws],
        }

    @staticmethod
    def from_dict(data: dict[str, Any]) -> WorkspacePlane:
        try:
            return WorkspacePlane(
                _as_size_px(data["size_px"]),
                _as_size_m(data["size_m"]),
                np.asarray(data["T_base_ws"], dtype=np.float64),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputDataError(
                f"not a stored workspace plane ({exc}); expected size_px, size_m, T_base_ws"
            ) from exc

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @staticmethod
    def from_json(text: str) -> WorkspacePlane:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputDataError(f"workspace plane JSON is malformed: {exc}") from exc
        if not isinstance(data, dict):
            raise InputDataError("workspace plane JSON must be an object")
        return WorkspacePlane.from_dict(data)


@dataclass(frozen=True, eq=False)
class CornerFit:
    """The plane fitted to touched corners, and how well the corners fit it."""

    plane: WorkspacePlane
    residual_rms_m: float  # root mean square distance of the touched corners from the fitted ones
    residual_max_m: float
    errors_m: tuple[float, ...]  # per corner, in CORNER_ORDER


def kabsch(model: ArrayLike, measured: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares rigid transform (R, t) with ``measured ~ R @ model + t`` (Kabsch 1976,
    Acta Cryst A32:922): SVD of the cross-covariance, with the sign fixed so det R = +1."""
    p = np.asarray(model, dtype=np.float64)
    q = np.asarray(measured, dtype=np.float64)
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    h = (p - pc).T @ (q - qc)
    u, _s, vt = np.linalg.svd(h)
    d = 1.0 if np.linalg.det(vt.T @ u.T) >= 0 else -1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, qc - r @ pc


def fit_plane_from_corners(
    corners_base_m: ArrayLike,
    size_px: Sequence[float],
    *,
    size_m: Sequence[float] | None = None,
    tolerance_m: float = 0.01,
    viewer_base_m: ArrayLike | None = None,
) -> CornerFit:
    """T_WS^B from the workspace's corners touched with the arm's end point.

    ``corners_base_m``: 3 or 4 points in the base frame [m], in ``CORNER_ORDER`` (upper
    left, upper right, lower right[, lower left], as the participant sees the plane). The
    rectangle's size is ``size_m`` when given, else measured from the corners (mean of
    opposite sides). The corners must form a rectangle of that size to within
    ``tolerance_m`` (opposite sides, diagonals, flatness and the fit's largest error);
    degenerate input (wrong count, non-finite, coincident or collinear points) raises
    ``WorkspaceFitError`` saying what to touch again. ``viewer_base_m``, any point on
    the participant's side of the plane (e.g. their eyes), catches corners given in
    mirrored order (which fit just as well, with the plane's normal flipped).
    """
    q = np.asarray(corners_base_m, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3 or q.shape[0] not in (3, 4):
        raise WorkspaceFitError(
            f"give 3 or 4 touched corners as (x, y, z) in metres ({', '.join(CORNER_ORDER)}), got shape {q.shape}"
        )
    if not np.all(np.isfinite(q)):
        raise WorkspaceFitError("touched corners must be finite numbers: touch the corners again")
    if not (math.isfinite(tolerance_m) and tolerance_m > 0):
        raise InputDataError(f"tolerance_m must be a positive length, got {tolerance_m}")
    px = _as_size_px(size_px)
    n = q.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            if np.linalg.norm(q[i] - q[j]) < tolerance_m:
                raise WorkspaceFitError(
                    f"the {CORNER_ORDER[i]} and {CORNER_ORDER[j]} corners are the same point "
                    f"(closer than {tolerance_m * 1000:.0f} mm): touch each corner once, in order"
                )
    s = np.linalg.svd(q - q.mean(axis=0), compute_uv=False)
    if s[1] < 1e-3 * s[0] or s[1] < tolerance_m / 10:
        raise WorkspaceFitError(
            "the touched corners lie on one line: they span no plane; touch the corners of the rectangle"
        )

    ul, ur, lr = q[0], q[1], q[2]
    top = float(np.linalg.norm(ur - ul))
    right = float(np.linalg.norm(lr - ur))
    if n == 4:
        ll = q[3]
        bottom = float(np.linalg.norm(lr - ll))
        left = float(np.linalg.norm(ll - ul))
        _check_close("top and bottom sides", top, bottom, tolerance_m)
        _check_close("left and right sides", left, right, tolerance_m)
        _check_close("diagonals", float(np.linalg.norm(lr - ul)), float(np.linalg.norm(ll - ur)), tolerance_m)
        flatness = float(s[2]) / 2.0  # rms distance of the four points from their best plane
        if flatness > tolerance_m:
            raise WorkspaceFitError(
                f"the four corners are not in one plane ({flatness * 1000:.1f} mm rms out of it, "
                f"tolerance {tolerance_m * 1000:.1f} mm): touch them again"
            )
        measured_w, measured_h = (top + bottom) / 2, (left + right) / 2
    else:
        measured_w, measured_h = top, right
        _check_close(
            "diagonal and the right angle it implies",
            float(np.linalg.norm(lr - ul)),
            math.hypot(top, right),
            tolerance_m,
        )
    if size_m is not None:
        w, h = _as_size_m(size_m)
        _check_close("measured width and the configured width", measured_w, w, tolerance_m)
        _check_close("measured height and the configured height", measured_h, h, tolerance_m)
    else:
        w, h = measured_w, measured_h

    model = np.array([[0.0, 0.0, 0.0], [w, 0.0, 0.0], [w, h, 0.0], [0.0, h, 0.0]])[:n]
    r, t = kabsch(model, q)
    fitted = model @ r.T + t
    errors = np.linalg.norm(fitted - q, axis=1)
    worst = int(np.argmax(errors))
    if errors[worst] > tolerance_m:
        raise WorkspaceFitError(
            f"the corners do not form a {w * 100:.1f} x {h * 100:.1f} cm rectangle: the {CORNER_ORDER[worst]} "
            f"corner is {errors[worst] * 1000:.1f} mm off (tolerance {tolerance_m * 1000:.1f} mm)"
        )
    plane = WorkspacePlane(px, (w, h), _rigid(r, t))
    if viewer_base_m is not None:
        v = np.asarray(viewer_base_m, dtype=np.float64).reshape(-1)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise InputDataError("viewer_base_m must be a finite 3-vector")
        if float(np.dot(v - plane.origin_base_m, plane.normal_base)) <= 0:
            raise WorkspaceFitError(
                "the corners are mirrored (the plane would face away from the participant): touch them "
                f"in the order {', '.join(CORNER_ORDER)} as the participant sees the plane"
            )
    return CornerFit(
        plane,
        float(np.sqrt(np.mean(errors**2))),
        float(errors[worst]),
        tuple(float(e) for e in errors),
    )


def _check_close(what: str, a: float, b: float, tolerance_m: float) -> None:
    if abs(a - b) > tolerance_m:
        raise WorkspaceFitError(
            f"the {what} differ by {abs(a - b) * 1000:.1f} mm ({a * 100:.1f} vs {b * 100:.1f} cm; tolerance "
            f"{tolerance_m * 1000:.1f} mm): the corners contradict a rectangle, touch them again"
        )
