"""Synthetic near-eye infrared images with a known pupil ellipse, for the pupil detector.

Paper 000 (section II.b, "GT3D binocular eye-tracker") films each eye with a PlayStation 3
camera whose filter passes infrared, lit by IR LEDs: 320 x 240 px up to 120 Hz, a dark pupil
against a brighter iris, the LEDs' corneal reflections (glints) as small saturated spots. This
module renders such images with everything that makes real ones hard (the public LPW,
Świrski and ExCuSe/ElSe sets show all of it): upper and lower eyelids that cover part of the
pupil, eyelashes and mascara as dark as the pupil, 1-4 glints (also on the pupil's edge), a
contact lens rim, vignetting and uneven illumination, sensor noise, focus and motion blur, and
closed eyes (no pupil at all).

Geometry: an eyeball seen orthographically; the pupil and iris are circles on it whose normal
is the gaze direction, so they image as ellipses: the major axis (the circle's diameter)
perpendicular to the image direction of the gaze, the minor axis foreshortened by the cosine
of the angle between gaze and the camera's axis. Pixel coordinates are 0-based with the origin
at the top-left pixel's centre, x right, y down (``backend.types``). The pupil is drawn with
exact area coverage at its edge (anti-aliased) so that its true centre is known to far below a
pixel; blur is symmetric (a Gaussian and a centred line kernel), so it does not move it.

The camera's own IR LED and its corneal reflection (issue 14): the first glint is physical, not
drawn at random. The cornea's front surface is a convex mirror, a sphere of radius
``cornea_radius_mm`` = 7.8 mm (Le Grand's theoretical eye, anterior corneal radius 7.8 mm; issue
14: "radius about 7.8 mm") whose centre lies ``cornea_offset_mm`` = 5.3 mm in front of the eye's
rotation centre on the optical axis (issue 14: "its centre about 5.3 mm in front of the eye's
rotation centre"). The LED sits at ``led_mm`` (x right, y down, z towards the camera, mm from the
eye's rotation centre; ``DEFAULT_LED_MM``: 15 mm below the camera's axis, 40 mm in front of the
eye, an assumed GT3D-like mount: paper 000 says only that each PS3 camera is lit by an IR LED).
The glint the camera sees is the point of the sphere where the law of reflection sends the LED's
light into the camera: there the surface normal bisects the unit directions to the LED and to the
camera. The camera is orthographic (below), so the direction to it is +z everywhere; the point is
found by fixed-point iteration (``corneal_reflection``). Millimetres become pixels with the scale
the pupil's geometry implies: the pupil lies ``rotation_to_pupil_mm`` = 10.5 mm from the rotation
centre (a 13.1 mm deep cornea apex, 7.8 + 5.3, less an anterior chamber and cornea of about
2.6 mm), imaged as ``pupil_sphere_radius_px``, so px per mm = pupil_sphere_radius_px / 10.5. No
glint is imaged where the reflection point would lie beyond the limbus (its distance from the
optical axis more than the iris's radius: there the sclera, not the cornea, mirrors the LED),
under a lid, or on a closed eye; ``EyeTruth.cr_x_px, cr_y_px`` is then NaN. ``glints`` are the
other spots (other LEDs, reflections), distractors with random places.

``render_eye(params, rng)`` draws one image (``rng`` only feeds the noise and texture, so the
same params and seed give the same image); ``EyeImageParams.sample(rng, size)`` draws random
params; ``synthetic_set(n, seed, size)`` gives a seeded, deterministic list of both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

# The camera's IR LED (mm from the eye's rotation centre: x right, y down, z towards the camera):
# 15 mm below the camera's axis, 40 mm in front of the eye (an assumption, see the docstring).
DEFAULT_LED_MM: tuple[float, float, float] = (0.0, 15.0, 40.0)
REFERENCE_HEIGHT = 240  # lengths in ``sample`` are drawn at 320 x 240 and scaled with the height
SIZES: dict[str, tuple[int, int]] = {"320x240": (320, 240), "640x480": (640, 480), "384x288": (384, 288)}


@dataclass(frozen=True, slots=True)
class Glint:
    """A corneal reflection: centre (px), radius (px) and peak grey level."""

    x: float
    y: float
    radius: float
    level: float = 250.0


@dataclass(frozen=True, slots=True)
class EyeImageParams:
    width: int = 320
    height: int = 240
    # the eyeball's centre in the image and the radius of the sphere the pupil lies on [px]
    eye_x: float = 160.0
    eye_y: float = 120.0
    pupil_sphere_radius_px: float = 95.0
    # gaze: yaw (positive: the pupil moves right in the image) and pitch (positive: down) [deg]
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    pupil_radius_px: float = 18.0
    iris_radius_px: float = 48.0
    # eyelids: the y of each lid's edge on the vertical through the eye centre, and the half
    # width of the eye opening (the lids meet at eye_x +- half_width) [px]
    upper_lid_y: float = 40.0
    lower_lid_y: float = 200.0
    opening_half_width_px: float = 150.0
    lid_corner_y: float = 120.0  # the y where the lids meet (the eye's corners)
    closed: bool = False
    # grey levels before illumination
    pupil_level: float = 25.0
    iris_level: float = 110.0
    sclera_level: float = 175.0
    skin_level: float = 160.0
    # dark lines along the upper lid's edge (mascara / the lash line) and the eyelashes
    mascara_px: float = 0.0
    lash_count: int = 0
    lash_level: float = 40.0
    lash_length_px: float = 30.0
    # distractor spots (other LEDs, reflections): random places, not the camera LED's reflection
    glints: tuple[Glint, ...] = ()
    # The camera's IR LED [mm from the eye's rotation centre: x right, y down, z towards the
    # camera]; None: no LED reflection (the module docstring has the physics and sources). Its
    # glint's radius [px] and peak grey level as drawn.
    led_mm: tuple[float, float, float] | None = None
    led_glint_radius_px: float = 2.0
    led_glint_level: float = 250.0
    # Le Grand's theoretical eye: anterior corneal radius 7.8 mm; the corneal sphere's centre
    # 5.3 mm in front of the rotation centre (issue 14); the pupil 10.5 mm from it (the scale).
    cornea_radius_mm: float = 7.8
    cornea_offset_mm: float = 5.3
    rotation_to_pupil_mm: float = 10.5
    contact_lens: bool = False
    # illumination: a linear gain gradient across the image (fraction per image width/height),
    # vignetting (gain lost at the corners) and sensor noise / blur
    gradient_x: float = 0.0
    gradient_y: float = 0.0
    vignetting: float = 0.0
    noise_sigma: float = 2.0
    blur_sigma_px: float = 0.8
    motion_blur_px: float = 0.0
    motion_angle_deg: float = 0.0
    texture: float = 1.0  # amount of skin/iris texture (0 = flat)

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ValueError(f"image size {self.width} x {self.height}: both sides must be >= 16 px")
        if self.pupil_radius_px <= 0 or self.iris_radius_px <= self.pupil_radius_px:
            raise ValueError("need 0 < pupil_radius_px < iris_radius_px")
        if abs(self.yaw_deg) >= 80 or abs(self.pitch_deg) >= 80:
            raise ValueError("yaw and pitch must be within +-80 degrees")
        if not (self.cornea_radius_mm > 0 and self.rotation_to_pupil_mm > 0):
            raise ValueError("cornea_radius_mm and rotation_to_pupil_mm must be > 0 (mm)")
        if self.led_mm is not None:
            if len(self.led_mm) != 3 or not all(math.isfinite(v) for v in self.led_mm):
                raise ValueError(f"led_mm {self.led_mm}: give three finite numbers x, y, z (mm)")
            reach = self.cornea_offset_mm + self.cornea_radius_mm
            if math.sqrt(sum(v * v for v in self.led_mm)) <= reach or self.led_mm[2] <= 0:
                raise ValueError(
                    f"led_mm {self.led_mm}: the LED must be in front of the eye (z > 0) and outside "
                    f"the cornea (more than {reach:g} mm from the rotation centre)"
                )

    # -- the pupil's ellipse (ground truth) ---------------------------------------------------
    def gaze(self) -> tuple[float, float, float]:
        """Unit gaze vector (x right, y down, z towards the camera)."""
        yaw, pitch = math.radians(self.yaw_deg), math.radians(self.pitch_deg)
        return (math.sin(yaw) * math.cos(pitch), math.sin(pitch), math.cos(yaw) * math.cos(pitch))

    def pupil_ellipse(self) -> tuple[float, float, float, float, float]:
        """(cx, cy, major, minor, angle_deg): full axis lengths; the angle of the major axis from
        +x towards +y (down), in [0, 180)."""
        return self._ellipse(self.pupil_radius_px)

    def _ellipse(self, radius: float) -> tuple[float, float, float, float, float]:
        gx, gy, gz = self.gaze()
        cx = self.eye_x + self.pupil_sphere_radius_px * gx
        cy = self.eye_y + self.pupil_sphere_radius_px * gy
        minor = 2.0 * radius * abs(gz)
        # the major axis is perpendicular to the gaze's direction in the image
        angle = 0.0 if math.hypot(gx, gy) < 1e-9 else (math.degrees(math.atan2(gy, gx)) + 90.0) % 180.0
        return cx, cy, 2.0 * radius, minor, angle

    # -- the camera LED's corneal reflection (ground truth) ------------------------------------
    def px_per_mm(self) -> float:
        """Image scale [px/mm]: the pupil is ``rotation_to_pupil_mm`` from the rotation centre."""
        return self.pupil_sphere_radius_px / self.rotation_to_pupil_mm

    def corneal_reflection(self) -> tuple[float, float] | None:
        """The LED's glint (the first Purkinje image) in image px, or None: no LED, or the
        reflection point lies beyond the limbus (not on the cornea). Lids are not considered
        here (``render_eye`` does)."""
        if self.led_mm is None:
            return None
        g = np.array(self.gaze())
        centre = self.cornea_offset_mm * g  # the corneal sphere's centre, mm from the rotation centre
        led = np.array(self.led_mm, dtype=np.float64)
        to_camera = np.array([0.0, 0.0, 1.0])  # orthographic: every ray to the camera is along +z
        radius = self.cornea_radius_mm

        def unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.asarray(v / np.linalg.norm(v), np.float64)

        # the law of reflection: the normal bisects the directions to the LED and to the camera;
        # the point moves the direction to the LED only a little (radius / distance), so a
        # fixed-point iteration from the sphere's centre converges fast (12 rounds: < 1e-9 mm)
        normal = unit(unit(led - centre) + to_camera)
        for _ in range(12):
            point = centre + radius * normal
            normal = unit(unit(led - point) + to_camera)
        point = centre + radius * normal
        # beyond the limbus (the iris's edge under the cornea) the sclera mirrors the LED instead
        rel = point - centre
        off_axis = float(np.linalg.norm(rel - float(rel @ g) * g))
        if float(normal @ g) <= 0.0 or off_axis > self.iris_radius_px / self.px_per_mm():
            return None
        ppm = self.px_per_mm()
        return self.eye_x + ppm * float(point[0]), self.eye_y + ppm * float(point[1])

    # -- random draws ---------------------------------------------------------------------------
    @staticmethod
    def sample(
        rng: np.random.Generator, size: tuple[int, int] = (320, 240), closed: bool | None = None
    ) -> EyeImageParams:
        """Random params for an image of ``size`` (width, height); ``closed`` None: 8 % closed."""
        w, h = size
        s = h / REFERENCE_HEIGHT
        u = rng.uniform
        if closed is None:
            closed = bool(rng.random() < 0.08)
        eye_x = w / 2 + u(-0.12, 0.12) * w
        eye_y = h / 2 + u(-0.12, 0.12) * h
        sphere = u(0.35, 0.45) * h
        yaw, pitch = u(-32, 32), u(-25, 25)
        pupil_r = u(7.0, 28.0) * s
        iris_r = max(pupil_r * 1.5, u(40.0, 56.0) * s)
        gx = math.sin(math.radians(yaw)) * math.cos(math.radians(pitch))
        gy = math.sin(math.radians(pitch))
        pcx, pcy = eye_x + sphere * gx, eye_y + sphere * gy
        half_width = u(0.5, 0.75) * w
        # the lids' edges at the pupil's x: the upper near the iris's top, in 30 % of images
        # over part of the pupil; the lower near the iris's bottom, in 15 % of images over the
        # pupil's lower part
        if rng.random() < 0.3:
            upper_at_pupil = pcy - pupil_r * u(0.0, 0.8)
        else:
            upper_at_pupil = min(pcy - pupil_r - 2.0 * s, pcy - iris_r * u(0.5, 1.1))
        if rng.random() < 0.15:
            lower_at_pupil = pcy + pupil_r * u(0.3, 0.9)
        else:
            lower_at_pupil = max(pcy + pupil_r + 2.0 * s, pcy + iris_r * u(0.6, 1.3))
        corner_y = (upper_at_pupil + lower_at_pupil) / 2 + u(-0.2, 0.2) * iris_r
        tp = min(abs(pcx - eye_x) / half_width, 0.8)
        upper = corner_y + (upper_at_pupil - corner_y) / (1 - tp * tp)
        lower = corner_y + (lower_at_pupil - corner_y) / (1 - tp * tp)
        pupil_level = u(8.0, 50.0)
        iris_level = pupil_level + u(45.0, 120.0)
        n_glints = int(rng.integers(1, 5))
        glints = []
        led_glint = (2.0 * s, 250.0)
        for k in range(n_glints):
            r = u(1.2, 3.5) * s
            kind = rng.random() if k else 0.0  # the first glint is on or near the pupil
            if kind < 0.4:  # on the pupil's boundary
                a = u(0, 2 * math.pi)
                d = pupil_r * u(0.85, 1.1)
            elif kind < 0.7:  # inside the pupil
                a = u(0, 2 * math.pi)
                d = pupil_r * u(0.0, 0.7)
            else:  # on the iris
                a = u(0, 2 * math.pi)
                d = pupil_r + (iris_r - pupil_r) * u(0.3, 1.0)
            level = u(220.0, 255.0)
            if k == 0:  # the camera LED's reflection: its place is physics (led_mm, below)
                led_glint = (r, level)
                continue
            glints.append(Glint(pcx + d * math.cos(a), pcy + d * math.sin(a), r, level))
        lashes = int(rng.integers(0, 26)) if rng.random() < 0.6 else 0
        params = EyeImageParams(
            width=w,
            height=h,
            eye_x=eye_x,
            eye_y=eye_y,
            pupil_sphere_radius_px=sphere,
            yaw_deg=yaw,
            pitch_deg=pitch,
            pupil_radius_px=pupil_r,
            iris_radius_px=iris_r,
            upper_lid_y=upper,
            lower_lid_y=lower,
            opening_half_width_px=half_width,
            lid_corner_y=corner_y,
            closed=closed,
            pupil_level=pupil_level,
            iris_level=iris_level,
            sclera_level=min(235.0, iris_level + u(20.0, 80.0)),
            skin_level=u(110.0, 210.0),
            mascara_px=u(1.5, 5.0) * s if rng.random() < 0.3 else 0.0,
            lash_count=lashes,
            lash_level=u(max(5.0, pupil_level - 10.0), pupil_level + 60.0),
            lash_length_px=u(15.0, 45.0) * s,
            glints=tuple(glints),
            contact_lens=bool(rng.random() < 0.2),
            gradient_x=u(-0.5, 0.5),
            gradient_y=u(-0.4, 0.4),
            vignetting=u(0.0, 0.5),
            noise_sigma=u(0.5, 6.0),
            blur_sigma_px=u(0.3, 1.5) * s,
            motion_blur_px=u(2.0, 7.0) * s if rng.random() < 0.2 else 0.0,
            motion_angle_deg=u(0.0, 180.0),
            texture=u(0.3, 1.0),
        )
        # the camera's LED (drawn last, so the rest of the draw is as before glints were
        # physical): 30-60 mm from the eye, 8-30 degrees off the camera's axis, beside or below it
        dist, off, az = u(30.0, 60.0), math.radians(u(8.0, 30.0)), math.radians(u(-30.0, 210.0))
        led = (
            dist * math.sin(off) * math.cos(az),
            dist * math.sin(off) * math.sin(az),
            dist * math.cos(off),
        )
        return replace(params, led_mm=led, led_glint_radius_px=led_glint[0], led_glint_level=led_glint[1])


@dataclass(frozen=True, slots=True)
class EyeTruth:
    """The pupil ellipse as rendered (full axis lengths; angle of the major axis from +x towards
    +y, in [0, 180)); ``visible_fraction`` is the share of the pupil's area not covered by a lid.
    A closed eye has ``closed`` True and NaN geometry. ``cr_x_px, cr_y_px``: the centre of the
    camera LED's corneal reflection as drawn (NaN: none visible: no LED, beyond the limbus,
    under a lid, outside the image or a closed eye)."""

    x_px: float
    y_px: float
    major_px: float
    minor_px: float
    angle_deg: float
    visible_fraction: float
    closed: bool = False
    cr_x_px: float = math.nan
    cr_y_px: float = math.nan
    extra: dict[str, float] = field(default_factory=dict)


def _lid_curves(
    p: EyeImageParams, xs: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The upper and lower lids' edge y at each x: parabolas through the given y at eye_x that
    meet at the eye's corners (eye_x +- half width, at ``lid_corner_y``)."""
    t = np.clip((xs - p.eye_x) / p.opening_half_width_px, -1.0, 1.0)
    corner = p.lid_corner_y
    if p.closed:
        lid = corner + 0.15 * p.iris_radius_px + (1 - t * t) * 0.1 * p.iris_radius_px
        return lid, lid
    up = corner + (p.upper_lid_y - corner) * (1 - t * t)
    low = corner + (p.lower_lid_y - corner) * (1 - t * t)
    return up, np.maximum(low, up)


def _smooth_field(rng: np.random.Generator, w: int, h: int, cells: int) -> NDArray[Any]:
    small = rng.standard_normal((max(2, h * cells // w), cells)).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def _ellipse_coverage(
    xs: NDArray[np.float64], ys: NDArray[np.float64], ellipse: tuple[float, float, float, float, float]
) -> NDArray[np.float64]:
    """Share of each pixel inside the ellipse: 1 inside, 0 outside, linear across the edge over
    one pixel of signed distance (a first-order distance from the implicit function)."""
    cx, cy, major, minor, angle = ellipse
    a, b = major / 2.0, max(minor / 2.0, 1e-3)
    th = math.radians(angle)
    c, s = math.cos(th), math.sin(th)
    dx, dy = xs - cx, ys - cy
    u = dx * c + dy * s
    v = -dx * s + dy * c
    q = np.sqrt((u / a) ** 2 + (v / b) ** 2)
    grad = np.sqrt((u / (a * a)) ** 2 + (v / (b * b)) ** 2) / np.maximum(q, 1e-9)
    dist = (q - 1.0) / np.maximum(grad, 1e-9)
    return np.clip(0.5 - dist, 0.0, 1.0)


def render_eye(params: EyeImageParams, rng: np.random.Generator) -> tuple[NDArray[np.uint8], EyeTruth]:
    """One grey image (H x W uint8) and its truth. Deterministic in (params, rng's state)."""
    p = params
    w, h = p.width, p.height
    s = h / REFERENCE_HEIGHT
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    x_row = np.arange(w, dtype=np.float64)
    up, low = _lid_curves(p, x_row)
    # the eye opening, anti-aliased along the lids' edges
    opening = np.clip(ys - up[None, :] + 0.5, 0.0, 1.0) * np.clip(low[None, :] - ys + 0.5, 0.0, 1.0)
    opening *= (np.abs(xs - p.eye_x) < p.opening_half_width_px).astype(np.float64)

    tex = p.texture
    skin = p.skin_level * (1.0 + 0.06 * tex * _smooth_field(rng, w, h, 6)) + 4.0 * tex * _smooth_field(
        rng, w, h, 40
    )
    # sclera: darker towards the corners of the eye
    sclera = p.sclera_level * (1.0 - 0.25 * ((xs - p.eye_x) / max(p.opening_half_width_px, 1.0)) ** 2)
    eye = sclera.copy()
    pupil_e = p.pupil_ellipse()
    iris_e = p._ellipse(p.iris_radius_px)
    iris_cov = _ellipse_coverage(xs, ys, iris_e)
    # iris: radial streaks and a darker limbus ring
    ang = np.arctan2(ys - pupil_e[1], xs - pupil_e[0])
    streaks = np.sin(ang * 37.0 + 3.0 * np.sin(ang * 5.0)) + 0.5 * np.sin(ang * 91.0)
    rad = np.hypot(xs - pupil_e[0], ys - pupil_e[1]) / max(p.iris_radius_px, 1.0)
    iris = p.iris_level * (1.0 + 0.05 * tex * streaks) * (1.0 - 0.25 * np.clip(rad - 0.75, 0.0, 1.0) * 4.0)
    eye = eye * (1 - iris_cov) + iris * iris_cov
    pupil_cov = _ellipse_coverage(xs, ys, pupil_e)
    eye = eye * (1 - pupil_cov) + p.pupil_level * pupil_cov
    if p.contact_lens:
        lens_e = p._ellipse(p.iris_radius_px * 1.25)
        ring = _ellipse_coverage(xs, ys, lens_e) - _ellipse_coverage(
            xs, ys, (lens_e[0], lens_e[1], lens_e[2] - 3 * s, lens_e[3] - 3 * s, lens_e[4])
        )
        eye = eye * (1 - 0.15 * ring)
    cr = None if p.closed else p.corneal_reflection()
    if cr is not None:
        # hidden under a lid or off the image: not drawn, no truth
        i = int(np.clip(round(cr[0]), 0, w - 1))
        inside = 0 <= cr[0] <= w - 1 and 0 <= cr[1] <= h - 1
        in_opening = up[i] + 0.5 < cr[1] < low[i] - 0.5 and abs(cr[0] - p.eye_x) < p.opening_half_width_px
        if not (inside and in_opening):
            cr = None
    spots = list(p.glints)
    if cr is not None:
        spots.insert(0, Glint(cr[0], cr[1], p.led_glint_radius_px, p.led_glint_level))
    for g in spots:
        d2 = (xs - g.x) ** 2 + (ys - g.y) ** 2
        spot = np.clip(1.2 - np.sqrt(d2) / max(g.radius, 0.5), 0.0, 1.0)
        spot = np.minimum(spot * 3.0, 1.0)
        eye = eye * (1 - spot) + g.level * spot
    img = skin * (1 - opening) + eye * opening

    # mascara / lash line along the upper lid's edge, then the lashes hanging from it
    lines = np.zeros((h, w), np.uint8)
    margin = [
        (int(round(x * 16)), int(round(y * 16)))
        for x, y in zip(x_row[:: max(1, w // 64)], up[:: max(1, w // 64)], strict=True)
        if abs(x - p.eye_x) < p.opening_half_width_px
    ]
    if p.closed:
        cv2.polylines(
            lines, [np.array(margin, np.int32)], False, 255, max(1, int(round(2.5 * s))), cv2.LINE_AA, 4
        )
    elif p.mascara_px > 0 and len(margin) >= 2:
        cv2.polylines(
            lines, [np.array(margin, np.int32)], False, 255, max(1, int(round(p.mascara_px))), cv2.LINE_AA, 4
        )
    lash_lines = np.zeros((h, w), np.uint8)
    for _ in range(p.lash_count):
        x0 = p.eye_x + rng.uniform(-0.8, 0.8) * p.opening_half_width_px
        i0 = int(np.clip(round(x0), 0, w - 1))
        y0 = up[i0]
        out = (x0 - p.eye_x) / p.opening_half_width_px
        a = math.radians(90.0 + 50.0 * out + rng.uniform(-20.0, 20.0))  # hanging down and outwards
        length = p.lash_length_px * rng.uniform(0.6, 1.2)
        pts = []
        for k in range(6):  # a gentle curve
            f = k / 5
            bend = 0.25 * length * f * f * (1 if out >= 0 else -1)
            pts.append(
                (
                    int(round((x0 + math.cos(a) * length * f + bend) * 16)),
                    int(round((y0 + math.sin(a) * length * f) * 16)),
                )
            )
        thick = max(1, int(round(rng.uniform(0.8, 1.8) * s)))
        cv2.polylines(lash_lines, [np.array(pts, np.int32)], False, 255, thick, cv2.LINE_AA, 4)
    lm = lines.astype(np.float64) / 255.0
    img = img * (1 - lm) + min(p.lash_level, p.pupil_level + 15.0) * lm
    la = lash_lines.astype(np.float64) / 255.0 * 0.85
    img = img * (1 - la) + p.lash_level * la

    # illumination: gain gradient and vignetting
    nx, ny = xs / w - 0.5, ys / h - 0.5
    gain = (1.0 + p.gradient_x * nx + p.gradient_y * ny) * (1.0 - p.vignetting * 2.0 * (nx * nx + ny * ny))
    img = img * np.clip(gain, 0.05, None)
    img32 = img.astype(np.float32)
    if p.blur_sigma_px > 0:
        img32 = cv2.GaussianBlur(img32, (0, 0), p.blur_sigma_px)
    if p.motion_blur_px >= 1.0:
        n = int(round(p.motion_blur_px)) | 1
        line = np.zeros((n, n), np.float32)
        line[n // 2, :] = 1.0
        rot = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), p.motion_angle_deg, 1.0)
        kernel = np.asarray(cv2.warpAffine(line, rot, (n, n)), np.float32)
        kernel /= max(float(kernel.sum()), 1e-6)
        img32 = cv2.filter2D(img32, -1, kernel, borderType=cv2.BORDER_REFLECT)
    img32 += rng.normal(0.0, p.noise_sigma, (h, w)).astype(np.float32)
    image = np.clip(np.rint(img32), 0, 255).astype(np.uint8)

    if p.closed:
        nan = math.nan
        return image, EyeTruth(nan, nan, nan, nan, nan, 0.0, True)
    visible = float((pupil_cov * opening).sum() / max(pupil_cov.sum(), 1e-9))
    cx, cy, major, minor, angle = pupil_e
    crx, cry = cr if cr is not None else (math.nan, math.nan)
    return image, EyeTruth(cx, cy, major, minor, angle, visible, visible <= 0.0, crx, cry)


def synthetic_set(
    n: int, seed: int = 0, size: tuple[int, int] | str = (320, 240)
) -> list[tuple[NDArray[np.uint8], EyeTruth, EyeImageParams]]:
    """``n`` seeded images of ``size`` ((width, height) or "640x480"): (image, truth, params).
    Image k depends only on (seed, k, size), so a longer set starts with the shorter one."""
    if isinstance(size, str):
        if size not in SIZES:
            raise ValueError(f"size {size!r}: use one of {', '.join(SIZES)} or a (width, height) pair")
        size = SIZES[size]
    out = []
    for k in range(n):
        rng = np.random.default_rng([seed, k, size[0], size[1]])
        params = EyeImageParams.sample(rng, size)
        image, truth = render_eye(params, rng)
        out.append((image, truth, params))
    return out
