"""The pupil detector: the dark pupil's ellipse in a near-eye infrared image.

Paper 000, section II.b ("GT3D binocular eye-tracker"): "threshold image segmentation in each
video frame. Subsequently, erosion and dilation morphological operations are performed over
the binary image preceding a connecting component labelling and a shape-based filter leading
to pupil classification. An ellipse is fitted to the classified pupil using a least-squares
regression algorithm that allows extraction of the center-of-pupil coordinates. Further zoom
and threshold settings are accessible during the eye-tracker setup."

That pipeline is stage 1 here, made to hold up on other people's near-eye IR cameras (glints,
lashes, mascara, lids over the pupil, uneven light, blur), as the detectors evaluated on the
public LPW / Świrski / ExCuSe sets do:

1. Coarse candidates on a downscaled copy (about 120 px on its shorter side): the paper's
   erosion and dilation (an opening of the dark mask: thin lashes go) and a closing that fills
   the holes glints punch into the pupil (both done once on the grey levels, which is the same
   as doing them on the mask at every threshold), the threshold, connected components (their
   outlines), and the paper's shape filter (size, axis ratio and fill of each blob's moment
   ellipse). With ``threshold=None`` the threshold is automatic: taken at several levels between
   the image's dark end (its 0.5th percentile) and its median, so that neither a dim nor a
   bright pupil needs a fixed grey level; blobs are scored by their darkness (against their
   surroundings and against the image's dark end), fill, roundness and size, and the best few
   go on.
2. Refinement at full resolution: rays from the coarse centre; on each, the first crossing of
   the grey level half-way between the pupil and its surroundings is the pupil's edge
   (sub-pixel, by interpolation), kept only where the profile stays bright beyond it (not the
   edge of a spot inside the pupil). Glints (a white top-hat, dilated over their halo) are
   masked: a glint inside the pupil is passed over, and a ray whose edge touches one is
   dropped, so a glint on the boundary does not dent the fit.
3. Ellipse fit on those edge points, not on the blob's filled area, so a pupil partly under a
   lid or a lash still gives its true centre: where the view is not clear, near-straight runs
   of points (an eyelid's or a mascara line's edge across the pupil) are removed first; then
   RANSAC over 5-point conics (batched in NumPy) and a least-squares fit (OpenCV's
   ``fitEllipse``, the paper's "least-squares regression") on the inliers with residual
   rejection; then a second round of rays from the fitted centre at the grey levels measured
   there.
4. Checks: the ellipse's size and axis ratio within the shape filter's limits, its inside
   darker than its rim by ``min_contrast``, enough rays agreeing; else None (a closed eye, no
   dark ellipse). ``confidence`` in [0, 1] falls with the share of rays that agree with the
   ellipse, the fit's residual and the contrast; below ``min_confidence`` the result is None.

5. The corneal reflection (issue 14): the glint nearest the pupil, the first Purkinje image of
   the camera's IR LED (paper 000, sec. II.b: GT3D lights the eyes with "infrared (IR) light LED
   sources"). It lies on the cornea, within about 1-1.5 iris radii of the pupil's centre, so it
   is searched in a window around the fitted pupil (``_corneal_reflection``): a white top-hat
   (the image less its grey opening by a square a little wider than the largest glint) leaves
   the small bright spots on whatever background; each spot above ``cr_min_contrast`` is grown in
   the image itself at half its height above the background, and a spot whose bright region
   is wider than ``cr_max_diameter_frac`` (a sclera highlight, a reflection off glasses, which
   the top-hat only nibbles at the edges) is no glint. Of the rest the one nearest the pupil's
   centre wins; its centre is the intensity-weighted centroid of its top-hat above a third of
   its peak (sub-pixel; 0-based pixels like the pupil's), its confidence the spot's contrast,
   roundness and how clearly it is nearer than the next spot (halved when another spot is as
   near). NaN and 0 where none is found. About 0.15 ms a 320 x 240 frame (BENCHMARKS.md).

Pure functions on a grey or BGR uint8 image; no state, no I/O. Lengths in ``PupilParams`` are
fractions of the image's shorter side or pixels at a 240 px shorter side, scaled with the image,
so one parameter set serves 320 x 240, 384 x 288 and 640 x 480 cameras. Pixel coordinates are
0-based, the origin at the top-left pixel's centre (``backend.types``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

REFERENCE_SIDE = 240  # kernel sizes in PupilParams are pixels at this shorter side
COARSE_SIDE = 120  # the coarse search runs at about this shorter side

Roi = tuple[int, int, int, int]  # x, y, width, height in full-image pixels


@dataclass(frozen=True, slots=True)
class PupilParams:
    """Settings of ``detect_pupil`` (frozen: build a new one to change; ``replace`` helps)."""

    # Grey level (0-255, full resolution) below which a pixel is pupil; None: automatic, from
    # the image's dark end at each of ``auto_levels`` (fractions of the way from the dark end
    # to the median grey level).
    threshold: int | None = None
    auto_levels: tuple[float, ...] = (0.1, 0.2, 0.34, 0.52)
    # The paper's erosion and dilation (an opening, px at a 240 px shorter side; odd sizes) and
    # the closing that fills glint holes.
    open_kernel_px: int = 3
    close_kernel_px: int = 7
    # Shape filter: the pupil's major axis as a fraction of the image's shorter side, the fitted
    # ellipse's minor/major axis ratio (0.45: a pupil seen 63 degrees off-axis; coarse blobs may
    # be 25 % more elongated, a lid cutting them), and the blob's fill of its moment ellipse.
    min_diameter_frac: float = 0.035
    max_diameter_frac: float = 0.6
    min_axis_ratio: float = 0.45
    min_fill: float = 0.55
    # The pupil must be at least this much darker than its surroundings (grey levels).
    min_contrast: float = 12.0
    # Region of interest (x, y, width, height) in full-image pixels; None: the whole image.
    roi: Roi | None = None
    # Refinement: rays cast from the coarse centre, the share of them that must agree with the
    # fitted ellipse, and the inlier distance (px at a 240 px shorter side).
    rays: int = 36
    min_support: float = 0.25
    inlier_px: float = 0.6
    ransac_iterations: int = 32
    # Below this confidence the fit is no pupil (None).
    min_confidence: float = 0.05
    seed: int = 0  # RANSAC's sampling (deterministic)
    # Corneal reflection (glint): searched within max(cr_search_pupil_radii pupil radii,
    # cr_search_frac of the shorter side) of the pupil's centre (a glint lies within about
    # 1-1.5 iris radii of it; an iris of about 12 mm is 2-6 pupil radii, and near-eye cameras
    # frame it at a fifth to a half of their shorter side); a bright spot wider than
    # cr_max_diameter_frac of the shorter side is no glint; its peak must stand cr_min_contrast
    # grey levels above the background around it. cr_search_frac 0: no glint search.
    cr_search_pupil_radii: float = 3.0
    cr_search_frac: float = 0.3
    cr_max_diameter_frac: float = 0.05
    cr_min_contrast: float = 40.0

    def __post_init__(self) -> None:
        def bad(msg: str) -> None:
            raise ValueError(f"PupilParams: {msg}")

        if self.threshold is not None and not (0 <= int(self.threshold) <= 255):
            bad(f"threshold {self.threshold}: must be a grey level in 0..255, or None for automatic")
        if not self.auto_levels or not all(0.0 < a < 1.0 for a in self.auto_levels):
            bad(f"auto_levels {self.auto_levels}: need at least one fraction, each in (0, 1)")
        for name in ("open_kernel_px", "close_kernel_px"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 0 <= v <= 51):
                bad(f"{name} {v}: must be a whole number of pixels in 0..51 (0 = none)")
        if not (0.0 < self.min_diameter_frac < self.max_diameter_frac <= 1.0):
            bad(
                f"diameter limits {self.min_diameter_frac}..{self.max_diameter_frac}: need "
                "0 < min_diameter_frac < max_diameter_frac <= 1 (fractions of the image's shorter side)"
            )
        if not 0.0 < self.min_axis_ratio <= 1.0:
            bad(f"min_axis_ratio {self.min_axis_ratio}: must be in (0, 1]")
        if not 0.0 <= self.min_fill <= 1.0:
            bad(f"min_fill {self.min_fill}: must be in [0, 1]")
        if not (math.isfinite(self.min_contrast) and 0.0 <= self.min_contrast < 255.0):
            bad(f"min_contrast {self.min_contrast}: must be a grey-level difference in 0..255")
        if self.roi is not None:
            check_roi(self.roi)
        if not 12 <= self.rays <= 360:
            bad(f"rays {self.rays}: must be in 12..360")
        if not 0.0 < self.min_support <= 1.0:
            bad(f"min_support {self.min_support}: must be in (0, 1]")
        if not (0.1 <= self.inlier_px <= 20.0):
            bad(f"inlier_px {self.inlier_px}: must be in 0.1..20")
        if not 0.0 <= self.min_confidence < 1.0:
            bad(f"min_confidence {self.min_confidence}: must be in [0, 1)")
        if not 1 <= self.ransac_iterations <= 1000:
            bad(f"ransac_iterations {self.ransac_iterations}: must be in 1..1000")
        if not (0.0 <= self.cr_search_pupil_radii <= 20.0 and 0.0 <= self.cr_search_frac <= 1.0):
            bad(
                f"glint window {self.cr_search_pupil_radii} pupil radii / {self.cr_search_frac} of the "
                "shorter side: need 0..20 pupil radii and a fraction in 0..1"
            )
        if not 0.005 <= self.cr_max_diameter_frac <= 0.3:
            bad(f"cr_max_diameter_frac {self.cr_max_diameter_frac}: must be in 0.005..0.3 of the shorter side")
        if not (math.isfinite(self.cr_min_contrast) and 1.0 <= self.cr_min_contrast < 255.0):
            bad(f"cr_min_contrast {self.cr_min_contrast}: must be a grey-level difference in 1..255")


def check_roi(roi: Roi) -> Roi:
    if len(roi) != 4 or not all(isinstance(v, (int, np.integer)) for v in roi):
        raise ValueError(f"roi {roi}: give four whole numbers x, y, width, height (pixels)")
    x, y, w, h = (int(v) for v in roi)
    if x < 0 or y < 0 or w < 16 or h < 16:
        raise ValueError(f"roi {roi}: x and y must be >= 0 and the width and height >= 16 px")
    return x, y, w, h


@dataclass(frozen=True, slots=True)
class PupilFit:
    """The fitted pupil: centre (0-based px), full axis lengths (px), the major axis's angle
    (degrees from +x towards +y, image down, in [0, 180)), and the detector's confidence.
    ``cr_x_px, cr_y_px``: the glint nearest the pupil (the corneal reflection of the camera's
    LED), its sub-pixel centre in the same pixels, NaN where none was found; ``cr_confidence`` in
    [0, 1] (0 where none)."""

    x_px: float
    y_px: float
    major_px: float
    minor_px: float
    angle_deg: float
    confidence: float
    # How it was found (for debug views and benchmarks): the grey level taken as the edge, the
    # share of rays that agree with the ellipse, and the edge points it was fitted to.
    threshold: float = math.nan
    support: float = 0.0
    edge_points: NDArray[np.float64] | None = field(default=None, compare=False, repr=False)
    cr_x_px: float = math.nan
    cr_y_px: float = math.nan
    cr_confidence: float = 0.0

    @property
    def has_cr(self) -> bool:
        return math.isfinite(self.cr_x_px) and math.isfinite(self.cr_y_px)

    @property
    def diameter_px(self) -> float:
        return 0.5 * (self.major_px + self.minor_px)


# -- stage 1: coarse candidates ------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class _Candidate:
    cx: float  # full-resolution px
    cy: float
    radius: float  # mean semi-axis, full-resolution px
    pupil_level: float
    surround_level: float
    score: float
    threshold: float


def _median(v: NDArray[np.generic]) -> float:
    """Median (upper median for even sizes) without ``np.median``'s overhead on small arrays."""
    k = v.size // 2
    return float(np.partition(v.ravel(), k)[k])


def _kernel(size_px: int, scale: float) -> NDArray[Any] | None:
    k = int(round(size_px * scale))
    if k < 2:
        return None
    k |= 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


def _levels(hist: NDArray[Any]) -> tuple[float, float]:
    """The dark end (0.5th percentile) and the median of a 256-bin histogram."""
    c = np.cumsum(hist)
    total = c[-1]
    dark = float(np.searchsorted(c, 0.005 * total))
    median = float(np.searchsorted(c, 0.5 * total))
    return dark, median


def _candidates(small: NDArray[Any], factor: float, params: PupilParams, short_side: int) -> list[_Candidate]:
    """Components of the thresholded coarse image that pass the shape filter, scored."""
    h, w = small.shape
    hist = cv2.calcHist([small], [0], None, [256], [0, 256]).ravel()
    dark, median = _levels(hist)
    if params.threshold is not None:
        thresholds = [float(params.threshold)]
    else:
        span = max(median - dark, 1.0)
        thresholds = sorted({round(dark + a * span) for a in params.auto_levels})
    coarse_scale = short_side / factor / REFERENCE_SIDE
    k_open = _kernel(params.open_kernel_px, coarse_scale)
    k_close = _kernel(params.close_kernel_px, coarse_scale)
    min_d = params.min_diameter_frac * short_side / factor
    max_d = params.max_diameter_frac * short_side / factor
    # a lid over part of the pupil leaves a blob more elongated than the pupil's ellipse
    blob_ratio = 0.75 * params.min_axis_ratio
    min_area = math.pi / 4 * (min_d * blob_ratio) * min_d * 0.5
    max_area = math.pi / 4 * max_d * max_d
    out: list[_Candidate] = []
    # The paper's erosion and dilation of the thresholded (dark) image, then the closing of the
    # glint holes, done once on the grey levels: thresholding commutes with flat morphology, so a
    # grey closing then opening equals opening then closing the dark mask at every threshold.
    morph = small
    if k_open is not None:
        morph = cv2.morphologyEx(morph, cv2.MORPH_CLOSE, k_open)  # dark thin lashes go
    if k_close is not None:
        morph = cv2.morphologyEx(morph, cv2.MORPH_OPEN, k_close)  # bright glints in the pupil go
    for t in thresholds:
        _, binary = cv2.threshold(morph, t, 255, cv2.THRESH_BINARY_INV)
        # the connected components' outlines (external contours: the closing filled glint holes)
        contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for contour in contours:
            x0, y0, bw, bh = cv2.boundingRect(contour)
            side = max(bw, bh)
            # a cheap first cut on the bounding box: size, and how much of its box a blob fills
            # (an ellipse fills pi/4 of its box when axis-aligned, less when tilted)
            if side < 0.7 * min_d or side > 1.1 * max_d + 2 or bw * bh < min_area:
                continue
            m = cv2.moments(contour)
            a = m["m00"]  # the outline polygon through the boundary pixels' centres
            if a <= 0 or a + 0.5 * cv2.arcLength(contour, True) < 0.3 * params.min_fill * bw * bh:
                continue
            mx, my = m["m10"] / a, m["m01"] / a
            cxx, cyy, cxy = m["mu20"] / a, m["mu02"] / a, m["mu11"] / a
            tr, det = cxx + cyy, cxx * cyy - cxy * cxy
            disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
            l1, l2 = tr / 2 + disc, max(tr / 2 - disc, 1e-9)
            # full axes of the moment ellipse; the polygon is half a pixel inside the blob's edge
            major, minor = 4 * math.sqrt(l1) + 1.0, 4 * math.sqrt(l2) + 1.0
            ratio = minor / major
            fill = (a + 0.5 * cv2.arcLength(contour, True)) / (math.pi / 4 * major * minor)
            if ratio < blob_ratio or fill < params.min_fill or not (min_d <= major <= max_d):
                continue
            if math.pi / 4 * major * minor < min_area or math.pi / 4 * major * minor > max_area:
                continue
            pad = max(2, int(0.5 * side))
            xa, ya = max(0, x0 - pad), max(0, y0 - pad)
            xb, yb = min(w, x0 + bw + pad), min(h, y0 + bh + pad)
            box = small[ya:yb, xa:xb]
            comp = np.zeros(box.shape, np.uint8)
            cv2.drawContours(comp, [contour], 0, 1, -1, offset=(-xa, -ya))
            inside_px = box[comp > 0]
            ring = box[comp == 0]
            if ring.size == 0 or inside_px.size == 0:
                continue
            inside = float(inside_px.mean())
            surround = _median(ring)
            contrast = surround - inside
            if contrast < params.min_contrast:
                continue
            # absolute darkness: the pupil is the darkest large thing (an iris darker than the
            # sclera around it has contrast too, but is far from the image's dark end)
            darkness = min(1.0, max(0.0, (median - inside) / max(median - dark, 1.0)))
            touches = x0 == 0 or y0 == 0 or x0 + bw == w or y0 + bh == h
            # darkness against the surroundings, fill and roundness; a mild preference for
            # larger blobs (glint-free lash fragments are small) and against the image border
            score = (
                min(contrast / 40.0, 1.0)
                * darkness**3
                * fill**2
                * math.sqrt(ratio)
                * (1.0 - 0.5 * math.exp(-major / (2.5 * min_d)))
                * (0.5 if touches else 1.0)
            )
            out.append(
                _Candidate(
                    (mx + 0.5) * factor - 0.5,
                    (my + 0.5) * factor - 0.5,
                    0.25 * (major + minor) * factor,
                    inside,
                    surround,
                    score,
                    float(t),
                )
            )
    out.sort(key=lambda c: -c.score)
    return out


# -- stage 2: edge points along rays -------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class _Rays:
    points: NDArray[np.float64]  # (k, 2) edge points, window px
    inside: float  # median grey level between the centre and 70 % of the way to the edges
    outside: float  # median grey level just beyond the edges
    cast: int


def _edge_points(
    grey: NDArray[Any],
    glint: NDArray[Any],
    cx: float,
    cy: float,
    r_min: float,
    r_max: float,
    mid: float,
    rays: int,
    phase: float,
    rim_px: float,
    step: float,
) -> _Rays:
    """The first crossing of ``mid`` going out along each ray from (cx, cy), sampled every
    ``step`` px from ``r_min`` (inside the pupil) to ``r_max``, and the grey levels inside and just
    outside the crossings (glint samples left out)."""
    n = max(8, int((r_max - r_min) / step))
    radii = r_min + np.arange(1, n + 1, dtype=np.float32) * step
    ang = (np.arange(rays, dtype=np.float32) + phase) * (2 * np.pi / rays)
    dx, dy = np.cos(ang)[:, None], np.sin(ang)[:, None]
    map_x = cx + dx * radii[None, :]
    map_y = cy + dy * radii[None, :]
    # ``grey`` is float32; ``glint`` marks glints and the window's border pixels (a dark corner
    # cut by the border is no edge), and everything outside
    prof = cv2.remap(grey, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=255.0)
    gl = cv2.remap(glint, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=1)
    bad = gl > 0
    bright = (prof >= mid) & ~bad
    first = np.argmax(bright, axis=1)
    rows = np.arange(rays)
    found = bright[rows, first] & (first > 0)
    empty = _Rays(np.empty((0, 2)), math.nan, math.nan, rays)
    idx = np.nonzero(found)[0]
    if idx.size == 0:
        return empty
    i1 = first[idx]
    i0 = i1 - 1
    # a ray whose crossing touches a glint is out (a glint inside the pupil is passed over: its
    # samples are neither dark nor bright), and so is one that does not stay bright beyond the
    # crossing (the edge of a dark lash or of an unmasked spot inside the pupil)
    ahead = max(2, int(round(0.5 * rim_px / step)))
    cols = np.minimum(i1[:, None] + np.arange(ahead)[None, :], n - 1)
    stays = (prof[idx[:, None], cols] >= mid).mean(axis=1) >= 0.75
    ok = ~bad[idx, i0] & stays
    idx, i0, i1 = idx[ok], i0[ok], i1[ok]
    if idx.size == 0:
        return empty
    p0, p1 = prof[idx, i0], prof[idx, i1]
    frac = np.clip((mid - p0) / np.maximum(p1 - p0, 1e-6), 0.0, 1.0)
    r = (radii[i0] + frac * step).astype(np.float64)
    pts = np.stack([cx + np.cos(ang[idx]) * r, cy + np.sin(ang[idx]) * r], axis=1)
    # levels: samples inside (r < 0.7 r_edge) and on a rim just beyond the edge
    re = r[:, None]
    sub, subbad = prof[idx], bad[idx]
    rr = radii[None, :]
    vin = sub[(rr < 0.7 * re) & ~subbad]
    vout = sub[(rr > re + 1.0) & (rr < re + 1.0 + rim_px) & ~subbad]
    inside = _median(vin) if vin.size >= 3 else math.nan
    outside = _median(vout) if vout.size >= 3 else math.nan
    return _Rays(pts, inside, outside, rays)


# -- stage 3: robust ellipse fit -----------------------------------------------------------------
def _lid_lines(pts: NDArray[np.float64], radius: float, tol: float) -> NDArray[np.bool_]:
    """Points to keep after removing up to two straight runs: an eyelid's edge (or a mascara
    line) across the pupil reaches the rays first there, and its points lie on a near-straight
    line, unlike the pupil's arc. A run counts when at least 5 points (and 12 % of them) lie
    within ``tol`` of one line and span a chord of at least 0.6 pupil radii. Removing a short
    stretch of a whole pupil's arc by mistake costs only precision."""
    keep = np.ones(len(pts), bool)
    for _ in range(2):
        idx = np.nonzero(keep)[0]
        n = idx.size
        if n < 12:
            break
        q = pts[idx]
        # lines through pairs of points a few rays apart (the points are in ray order)
        offsets = np.array([k for k in (3, 5, 8, 12) if k < n // 2])
        i = np.repeat(np.arange(n), offsets.size)
        j = (i + np.tile(offsets, n)) % n
        d = q[j] - q[i]
        length = np.hypot(d[:, 0], d[:, 1])
        good = length >= 0.6 * radius
        if not good.any():
            break
        i, j, d, length = i[good], j[good], d[good], length[good]
        nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) / length[:, None]
        dist = np.abs(nrm @ q.T - (nrm * q[i]).sum(axis=1)[:, None])  # lines x points
        inl = dist < tol
        counts = inl.sum(axis=1)
        best = int(np.argmax(counts))
        if counts[best] < max(5, 0.12 * len(pts)):
            break
        members = idx[inl[best]]
        span = pts[members]
        chord = float(np.hypot(*(span.max(axis=0) - span.min(axis=0))))
        if chord < 0.6 * radius or len(members) > 0.6 * n:
            break
        keep[members] = False
    return keep


def _conics_from_samples(pts: NDArray[np.float64], samples: NDArray[np.intp]) -> NDArray[np.float64]:
    """Conics a x^2 + b xy + c y^2 + d x + e y = 1 through each 5-point sample (K, 5)."""
    p = pts[samples]  # K x 5 x 2
    x, y = p[..., 0], p[..., 1]
    m = np.stack([x * x, x * y, y * y, x, y], axis=-1)
    rhs = np.ones(m.shape[:2])
    try:
        sol: NDArray[Any] = np.linalg.solve(m, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:  # a degenerate sample (collinear points): solve one by one
        sol = np.full((m.shape[0], 5), np.nan)
        for k in range(m.shape[0]):
            try:
                sol[k] = np.linalg.solve(m[k], rhs[k])
            except np.linalg.LinAlgError:
                continue
    return sol


def _sampson(conics: NDArray[np.float64], pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Approximate distance |F| / |grad F| of each point to each conic (K x N)."""
    a, b, c, d, e = (conics[:, k : k + 1] for k in range(5))
    x, y = pts[None, :, 0], pts[None, :, 1]
    f = a * x * x + b * x * y + c * y * y + d * x + e * y - 1.0
    gx = 2 * a * x + b * y + d
    gy = b * x + 2 * c * y + e
    return np.abs(f) / np.maximum(np.sqrt(gx * gx + gy * gy), 1e-12)


def _ellipse_distance(
    ellipse: tuple[tuple[float, float], tuple[float, float], float], pts: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Approximate geometric distance of points to an OpenCV ellipse ((cx, cy), (w, h), angle)."""
    (cx, cy), (ew, eh), ang = ellipse
    a, b = max(ew / 2, 1e-6), max(eh / 2, 1e-6)
    th = math.radians(ang)
    c, s = math.cos(th), math.sin(th)
    dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
    u = dx * c + dy * s
    v = -dx * s + dy * c
    q = np.sqrt((u / a) ** 2 + (v / b) ** 2)
    grad = np.sqrt((u / (a * a)) ** 2 + (v / (b * b)) ** 2) / np.maximum(q, 1e-9)
    return np.abs(q - 1.0) / np.maximum(grad, 1e-9)


Ellipse = tuple[tuple[float, float], tuple[float, float], float]  # OpenCV's ((cx, cy), (w, h), deg)


def _robust_fit(
    pts: NDArray[np.float64],
    inlier_px: float,
    iterations: int,
    rng: np.random.Generator,
    prior: Ellipse | None = None,
) -> tuple[Ellipse, NDArray[np.bool_]] | None:
    """RANSAC over 5-point conics, then least squares on the inliers with residual rejection.
    With ``prior`` (the previous round's ellipse) its inliers seed the least squares instead,
    unless fewer than half the points agree with it."""
    n = len(pts)
    if n < 6:
        return None
    if prior is not None:
        mask = _ellipse_distance(prior, pts) < 2.0 * inlier_px
        if mask.sum() >= max(6, n // 2):
            return _least_squares(pts, mask, inlier_px)
    origin = pts.mean(axis=0)
    scale = max(float(np.abs(pts - origin).max()), 1e-6)
    q = (pts - origin) / scale  # conditioned: the conic solve in units of the point spread
    samples = np.argsort(rng.random((iterations, n)), axis=1)[:, :5]
    conics = _conics_from_samples(q, samples)
    a, b, c = conics[:, 0], conics[:, 1], conics[:, 2]
    valid = np.isfinite(a) & (b * b - 4 * a * c < 0) & (a > 0)
    if valid.any():
        conics = conics[valid]
        dist = _sampson(conics, q) * scale
        inl = dist < inlier_px
        best = int(np.argmax(inl.sum(axis=1)))
        mask = inl[best]
    else:
        mask = np.ones(n, bool)
    if mask.sum() < 6:
        mask = np.ones(n, bool)
    return _least_squares(pts, mask, inlier_px)


def _least_squares(
    pts: NDArray[np.float64], mask: NDArray[np.bool_], inlier_px: float
) -> tuple[Ellipse, NDArray[np.bool_]] | None:
    ellipse = None
    for _ in range(2):  # least squares on the inliers, then residual rejection
        sel = pts[mask].astype(np.float32)
        if len(sel) < 6:
            return None
        (fx, fy), (fw, fh), fa = cv2.fitEllipse(sel)
        ellipse = ((float(fx), float(fy)), (float(fw), float(fh)), float(fa))
        if not all(math.isfinite(v) for v in (fx, fy, fw, fh, fa)):
            return None
        d = _ellipse_distance(ellipse, pts)
        new = d < max(inlier_px, 3.0 * 1.4826 * _median(d[mask]))
        if new.sum() < 6 or np.array_equal(new, mask):
            break
        mask = new
    assert ellipse is not None
    return ellipse, mask


# -- the detector -----------------------------------------------------------------------------------
def to_grey(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ValueError(f"image: expected uint8 pixels, got {arr.dtype}")
    if arr.ndim == 2:
        return arr
    if arr.ndim == 3 and arr.shape[2] == 3:
        return np.asarray(cv2.cvtColor(arr, cv2.COLOR_BGR2GRAY), np.uint8)
    if arr.ndim == 3 and arr.shape[2] == 1:
        return arr[:, :, 0]
    if arr.ndim == 3 and arr.shape[2] == 4:
        return np.asarray(cv2.cvtColor(arr, cv2.COLOR_BGRA2GRAY), np.uint8)
    raise ValueError(f"image: expected H x W grey or H x W x 3 BGR, got shape {arr.shape}")


def detect_pupil(
    image: NDArray[np.uint8], params: PupilParams | None = None, roi: Roi | None = None
) -> PupilFit | None:
    """The pupil's ellipse in ``image`` (grey or BGR uint8), or None when there is none.

    ``roi`` (x, y, width, height), or else ``params.roi``, limits the search; coordinates in
    the result are always full-image pixels."""
    params = params or PupilParams()
    grey_full = to_grey(image)
    full_h, full_w = grey_full.shape
    if full_h < 16 or full_w < 16:
        raise ValueError(f"image: {full_w} x {full_h} px is too small (need >= 16 x 16)")
    short_side = min(full_h, full_w)
    roi = roi if roi is not None else params.roi
    ox = oy = 0
    grey = grey_full
    if roi is not None:
        x, y, w, h = check_roi(roi)
        if x >= full_w or y >= full_h:
            raise ValueError(f"roi {roi}: starts outside the {full_w} x {full_h} image")
        grey = grey_full[y : min(full_h, y + h), x : min(full_w, x + w)]
        ox, oy = x, y
        if grey.shape[0] < 16 or grey.shape[1] < 16:
            raise ValueError(f"roi {roi}: less than 16 x 16 px of it lies inside the image")
    gh, gw = grey.shape
    factor = max(1, int(round(short_side / COARSE_SIDE)))
    if factor > 1:
        small = cv2.resize(grey, (gw // factor, gh // factor), interpolation=cv2.INTER_AREA)
    else:
        small = grey
    small = cv2.GaussianBlur(small, (3, 3), 0)
    candidates = _candidates(small, float(factor), params, short_side)
    if not candidates:
        return None
    scale = short_side / REFERENCE_SIDE
    rng = np.random.default_rng(params.seed)
    best: PupilFit | None = None
    for cand in candidates[:3]:
        fit = _refine(grey, cand, params, short_side, scale, rng)
        if fit is not None and (best is None or fit.confidence > best.confidence):
            best = fit
        if best is not None and best.confidence > 0.3:
            break
    if best is None or best.confidence < params.min_confidence:
        return None
    if ox or oy:
        pts = best.edge_points
        best = PupilFit(
            best.x_px + ox,
            best.y_px + oy,
            best.major_px,
            best.minor_px,
            best.angle_deg,
            best.confidence,
            best.threshold,
            best.support,
            None if pts is None else pts + np.array([ox, oy], dtype=np.float64),
        )
    if params.cr_search_frac > 0 or params.cr_search_pupil_radii > 0:
        # the glint's window is anchored on the pupil, so it may reach beyond the ROI
        cr = _corneal_reflection(grey_full, best, params, short_side)
        if cr is not None:
            best = replace(best, cr_x_px=cr[0], cr_y_px=cr[1], cr_confidence=cr[2])
    return best


def _refine(
    grey: NDArray[Any],
    cand: _Candidate,
    params: PupilParams,
    short_side: int,
    scale: float,
    rng: np.random.Generator,
) -> PupilFit | None:
    gh, gw = grey.shape
    # work in a window around the candidate only
    r_search = max(3.0 * cand.radius, 6.0 * scale)
    x0 = max(0, int(cand.cx - r_search) - 2)
    y0 = max(0, int(cand.cy - r_search) - 2)
    x1 = min(gw, int(cand.cx + r_search) + 3)
    y1 = min(gh, int(cand.cy + r_search) + 3)
    raw = grey[y0:y1, x0:x1]
    win = cv2.GaussianBlur(raw, (0, 0), max(0.6, 0.5 * scale))
    # glints: small spots far brighter than what surrounds them (a white top-hat finds them on
    # the dark pupil and on the iris alike), dilated over their blurred halo
    gk = max(5, int(round(5 * scale)) | 1)
    spot = cv2.morphologyEx(raw, cv2.MORPH_TOPHAT, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (gk, gk)))
    spot_level = max(25.0, 0.4 * (cand.surround_level - cand.pupil_level))
    glint: NDArray[Any] = (spot >= spot_level).astype(np.uint8)
    if glint.any():
        k = max(3, int(round(1.5 * scale)) * 2 + 1)
        glint = cv2.dilate(glint, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    glint[0, :] = glint[-1, :] = 1
    glint[:, 0] = glint[:, -1] = 1
    win = win.astype(np.float32)
    mid = 0.5 * (cand.pupil_level + cand.surround_level)
    cx, cy = cand.cx - x0, cand.cy - y0
    inlier_px = params.inlier_px * max(1.0, scale)
    rim_px = max(3.0 * scale, 0.3 * cand.radius)
    ellipse: Ellipse | None = None
    mask = None
    rays = _Rays(np.empty((0, 2)), math.nan, math.nan, params.rays)
    step = 0.5 * max(1.0, scale)
    r_min, r_max = 0.0, min(2.5 * cand.radius + 4 * scale, r_search)
    lines_seen = False
    for round_ in range(2):
        rays = _edge_points(win, glint, cx, cy, r_min, r_max, mid, params.rays, 0.5 * round_, rim_px, step)
        if len(rays.points) < max(6, params.min_support * params.rays * 0.8):
            return None
        r_est = cand.radius if ellipse is None else 0.25 * (ellipse[1][0] + ellipse[1][1])
        res = None
        keep = np.ones(len(rays.points), bool)
        if not lines_seen:  # a clear view (almost every ray agrees) needs no search for lids
            res = _robust_fit(rays.points, inlier_px, params.ransac_iterations, rng, ellipse)
            if res is not None and (
                res[1].sum() < 0.92 * len(rays.points) or len(rays.points) < 0.75 * params.rays
            ):
                res = None
        if res is None:
            keep = _lid_lines(rays.points, r_est, 0.5 * max(1.0, scale))
            lines_seen = lines_seen or not keep.all()
            res = _robust_fit(rays.points[keep], inlier_px, params.ransac_iterations, rng, ellipse)
        if res is None:
            return None
        ellipse, kept_mask = res
        mask = np.zeros(len(keep), bool)
        mask[np.nonzero(keep)[0][kept_mask]] = True
        (ex, ey), (ew, eh), _ = ellipse
        if not (0 <= ex < win.shape[1] and 0 <= ey < win.shape[0]):
            return None
        if round_ == 0:
            # the second round casts rays from the fitted centre, at the levels measured there
            cx, cy = ex, ey
            rim_px = max(3.0 * scale, 0.15 * (ew + eh))
            r_min = 0.2 * min(ew, eh)
            r_max = min(0.75 * max(ew, eh) + 3.0 * scale, r_search)
            if math.isfinite(rays.inside) and math.isfinite(rays.outside) and rays.outside > rays.inside:
                mid = 0.5 * (rays.inside + rays.outside)
    assert ellipse is not None and mask is not None
    pts = rays.points
    (ex, ey), (ew, eh), ang = ellipse
    major, minor = max(ew, eh), min(ew, eh)
    angle = (ang if ew >= eh else ang + 90.0) % 180.0
    if minor <= 0 or minor / major < params.min_axis_ratio:
        return None
    if not (params.min_diameter_frac * short_side <= major <= params.max_diameter_frac * short_side):
        return None
    contrast = rays.outside - rays.inside
    if not contrast >= params.min_contrast:  # NaN too
        return None
    support = float(mask.sum()) / params.rays
    if support < params.min_support:
        return None
    d = _ellipse_distance(ellipse, pts[mask])
    rms = float(np.sqrt(np.mean(d * d))) / max(1.0, scale)
    confidence = (
        min(1.0, support / 0.8) ** 1.5
        * math.exp(-((rms / 0.8) ** 2))
        * min(1.0, contrast / (2.0 * params.min_contrast + 10.0))
    )
    return PupilFit(
        float(ex + x0),
        float(ey + y0),
        float(major),
        float(minor),
        float(angle),
        float(min(max(confidence, 0.0), 1.0)),
        float(mid),
        support,
        pts[mask] + np.array([x0, y0], dtype=np.float64),
    )


# -- stage 5: the corneal reflection ---------------------------------------------------------------
def _corneal_reflection(
    grey: NDArray[Any], fit: PupilFit, params: PupilParams, short_side: int
) -> tuple[float, float, float] | None:
    """The glint nearest the pupil's centre: (x, y, confidence) in full-image px, or None."""
    gh, gw = grey.shape
    r_pupil = 0.25 * (fit.major_px + fit.minor_px)
    reach = max(params.cr_search_pupil_radii * r_pupil, params.cr_search_frac * short_side)
    x0, y0 = max(0, int(fit.x_px - reach)), max(0, int(fit.y_px - reach))
    x1, y1 = min(gw, int(fit.x_px + reach) + 2), min(gh, int(fit.y_px + reach) + 2)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    win = grey[y0:y1, x0:x1]
    max_d = max(2.0, params.cr_max_diameter_frac * short_side)
    # the top-hat's square is a little wider than the widest glint, so a glint passes whole (a
    # square, not a disc: several times faster, and what it lets through of a larger highlight's
    # rim is caught below, in the image itself)
    k = int(math.ceil(max_d)) + 2 | 1
    tophat = cv2.morphologyEx(win, cv2.MORPH_TOPHAT, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))
    _, mask = cv2.threshold(tophat, params.cr_min_contrast - 0.5, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return None
    cx, cy = fit.x_px - x0, fit.y_px - y0
    boxes = [cv2.boundingRect(c) for c in contours]
    dist = [math.hypot(bx + 0.5 * (bw - 1) - cx, by + 0.5 * (bh - 1) - cy) for bx, by, bw, bh in boxes]
    found: tuple[float, float, float] | None = None  # x, y, score
    d_found = d_next = math.inf
    for i in sorted(range(len(boxes)), key=dist.__getitem__):
        if dist[i] > reach:
            break
        bx, by, bw, bh = boxes[i]
        if max(bw, bh) > max_d or bw * bh == 1:  # a lone pixel is noise: optics spread a glint
            continue
        if found is not None:
            # the next spot (its box's centre: it is not grown, which would cost a frame's time)
            d_next = dist[i]
            break
        found = _glint_spot(win, tophat, bx, by, bw, bh, max_d)
        if found is not None:  # else part of a larger bright region: a highlight, not a glint
            d_found = math.hypot(found[0] - cx, found[1] - cy)
    if found is None:
        return None
    sx, sy, score = found
    # how clearly it is the nearest: a second spot about as near makes the choice a guess
    margin = min(1.0, max(0.0, d_next - d_found) / max(r_pupil, 1.0))
    confidence = score * (0.5 + 0.5 * margin)
    return sx + x0, sy + y0, float(min(max(confidence, 0.0), 1.0))


def _glint_spot(
    win: NDArray[Any], tophat: NDArray[Any], bx: int, by: int, bw: int, bh: int, max_d: float
) -> tuple[float, float, float] | None:
    """A top-hat spot's centroid (window px) and score in [0, 1]; None when the bright region it
    belongs to in the image is wider than ``max_d`` (a highlight the top-hat only nibbled)."""
    wh, ww = win.shape
    pad = int(math.ceil(max_d))
    xa, ya = max(0, bx - pad), max(0, by - pad)
    xb, yb = min(ww, bx + bw + pad), min(wh, by + bh + pad)
    raw = win[ya:yb, xa:xb]
    th = tophat[ya:yb, xa:xb]
    _, t_peak, _, (px, py) = cv2.minMaxLoc(th[by - ya : by - ya + bh, bx - xa : bx - xa + bw])
    px, py = px + bx - xa, py + by - ya
    # the bright region in the image itself, at half the spot's height above its background
    half = float(raw[py, px]) - 0.5 * t_peak
    _, region = cv2.threshold(raw, half - 0.5, 1, cv2.THRESH_BINARY)
    _, lab, st, _ = cv2.connectedComponentsWithStatsWithAlgorithm(region, 8, cv2.CV_32S, cv2.CCL_GRANA)
    rx, ry, rw, rh, area = (int(v) for v in st[lab[py, px]])
    if (rx == 0 and xa > 0) or (ry == 0 and ya > 0) or (rx + rw == raw.shape[1] and xb < ww) or (
        ry + rh == raw.shape[0] and yb < wh
    ):
        return None  # it runs on beyond max_d of the spot
    width = max(rw, rh)
    if width > max_d or area > math.pi / 4 * max_d * max_d:
        return None
    # intensity-weighted centroid of the top-hat above a third of its peak
    # within the half-height region's box grown by a pixel (a neighbouring spot adds nothing)
    ca, cb = max(0, rx - 1), max(0, ry - 1)
    box = th[cb : ry + rh + 1, ca : rx + rw + 1].astype(np.float32) - np.float32(t_peak / 3.0)
    m = cv2.moments(np.maximum(box, 0.0))
    if m["m00"] <= 0.0:
        return None
    sx = m["m10"] / m["m00"] + ca + xa
    sy = m["m01"] / m["m00"] + cb + ya
    # score: contrast (a glint is near saturation on a dark pupil or iris), roundness, fill
    ratio = min(rw, rh) / width
    fill = area / max(1.0, math.pi / 4 * width * width)
    score = min(1.0, t_peak / 100.0) * math.sqrt(ratio) * min(1.0, fill / 0.6)
    return sx, sy, score


def draw_fit(
    image: NDArray[np.uint8], fit: PupilFit | None, roi: Roi | None = None, points: bool = True
) -> NDArray[np.uint8]:
    """A BGR copy of ``image`` with the ROI (blue), the fitted ellipse (green), its centre and the
    edge points it was fitted to (yellow) drawn on; the console's tuning view."""
    arr = np.asarray(image)
    out: NDArray[np.uint8] = np.asarray(
        cv2.cvtColor(arr, cv2.COLOR_GRAY2BGR) if arr.ndim == 2 else arr.copy(), np.uint8
    )
    if roi is not None:
        x, y, w, h = roi
        cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), (255, 128, 0), 1)
    if fit is not None:
        if points and fit.edge_points is not None:
            for px, py in fit.edge_points:
                cv2.circle(out, (int(round(px)), int(round(py))), 1, (0, 220, 255), -1)
        cv2.ellipse(
            out,
            ((fit.x_px, fit.y_px), (fit.major_px, fit.minor_px), fit.angle_deg),
            (0, 255, 0),
            1,
            cv2.LINE_AA,
        )
        c = (int(round(fit.x_px)), int(round(fit.y_px)))
        cv2.drawMarker(out, c, (0, 0, 255), cv2.MARKER_CROSS, 7, 1)
    return out
