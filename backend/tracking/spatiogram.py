"""Second-order spatiograms and their symmetric-KL similarity (paper 002, section 3, eqs. 2-10).

A spatiogram (eq. 2) keeps, for every colour bin ``b``, the share of the region's pixels
in that bin ``n_b``, their mean position ``mu_b`` and the covariance of their positions
``Sigma_b`` (eq. 3). Two spatiograms are compared bin by bin: each bin's positions are a
2-D Gaussian (eq. 4), the two Gaussians of a bin are compared with the closed-form
symmetric Kullback-Leibler divergence (eqs. 5-7; the log-determinant terms cancel),
mapped to a similarity ``psi_b = exp(-SKL_b)`` (eq. 8), and the bins are summed with the
Bhattacharyya weights ``sqrt(n_b n'_b)`` (eq. 9). A spatiogram's similarity to itself is
``sum n_b = 1`` (eq. 10); by Cauchy-Schwarz every similarity lies in [0, 1].

Choices the paper leaves open (and why):

* Positions are relative to the box: ``u = (x - cx) / (w / 2)``, ``v = (y - cy) / (h / 2)``,
  so a box's own pixels span [-1, 1] whatever its size and a candidate at another scale
  is compared with the template in the same frame of reference.
* The region is read on a fixed grid of ``gx x gy`` points (cell centres, about 256 in
  all, spaced in proportion to the box's aspect ratio) scaled to the box, so the cost of
  a spatiogram does not depend on the box's size; a small box is read at (nearly) every
  pixel. Grid points outside the image are skipped but still count in the total, so a
  box that leaves the image loses similarity instead of gaining it.
* Each point has a kernel weight (default ``1 - r^2 / 2`` with ``r^2 = u^2 + v^2``: 1 at
  the centre, 1/2 at the edges' middles, 0 at the corners) so the box's border, where
  the background shows, counts less; ``kernel="flat"`` gives eq. 3's plain counts.
* Covariances are the weighted second moments about the bin's mean plus a floor
  ``cov_floor * I`` (in the box's normalised units). Eq. 3's unbiased ``1 / (N n_b - 1)``
  is undefined for a bin with one pixel and singular for pixels on a line; the floor
  keeps every Gaussian proper, bounds how sharply a bin with few pixels reacts to a
  small shift, and is the same for every bin so eq. 10 still holds exactly.
* Colour bins (``ColourBins``). The tracker's default is a codebook fitted to the first
  frame (``fit_codebook``): k-means (32 centres) in CIE Lab, lightness at half weight,
  over pixels drawn half from the target's box and half from around it, so the bins are
  finest where target and surroundings differ. Fixed bins put a dull target and a dull
  background (a pedestrian in shadow on asphalt: one hue, low saturation) into the same
  one or two bins, and then no similarity can tell them apart. 32 bins leave about 8 grid
  points per bin on average, enough for a mean and a covariance. Fixed alternatives:
  HSV as in the colour particle filter of Perez et al. (2002) (``nh x ns`` hue-saturation
  bins for saturated pixels, ``nv`` value bins for the rest; ``nvc`` > 1 splits the
  chromatic bins by value too), ``rgb`` (``k^3`` bins) and ``gray`` (``k`` intensity
  bins, for single-channel sequences; the tracker uses 32). A pixel's bin comes from a
  table indexed by its colour at 5 bits per channel, so binning costs one look-up at the
  grid's points and nothing for the rest of the frame; a global gain (``Scorer.set_gain``)
  is one more table.

Edges: ``Scorer.edge_spatiogram`` / ``edge_scores`` build the same second-order
spatiogram with an edge class as the bin (``EDGE_BINS`` = 5: gradient below a threshold,
else its orientation in four 45-degree sectors), from central differences of a grey image
over half the grid's spacing (so the cue is the same at every scale), and compare with
eq. 9. The tracker adds it to the colour similarity.

Storage: a spatiogram is a ``(B, 6)`` float64 array, per bin ``n, mu_u, mu_v, S_uu, S_vv,
S_uv`` (covariance already floored). The compiled kernels (numba) score hundreds of
candidate boxes per frame; ``spatiogram_reference`` and ``similarity`` are the plain
NumPy versions the tests hold the kernels to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
ColourSpace = Literal["hsv", "rgb", "gray", "codebook"]
Kernel = Literal["taper", "flat"]

N_FIELDS = 6  # n, mu_u, mu_v, S_uu, S_vv, S_uv
_LEVELS = 32  # colour levels per channel in the look-up table (5 bits)
DEFAULT_SAMPLES = 256
DEFAULT_COV_FLOOR = 0.05


# ---- colour bins ---------------------------------------------------------------------


def _cube_bgr() -> NDArray[np.uint8]:
    """The centre colour of every 5-bit-per-channel colour code, as a (32768, 1, 3) BGR image."""
    q = (np.arange(_LEVELS) * 8 + 4).astype(np.uint8)
    b, g, r = np.meshgrid(q, q, q, indexing="ij")
    return np.stack([b.ravel(), g.ravel(), r.ravel()], axis=1).reshape(-1, 1, 3)


@dataclass(frozen=True, eq=False)
class ColourBins:
    """How a pixel's colour becomes a bin index.

    ``space``:

    * "hsv": ``nh * ns * nvc`` hue x saturation x value bins for pixels with saturation
      >= ``s_min`` and value >= ``v_min`` (both in [0, 1]), then ``nv`` value bins for the
      rest (``nvc = 1`` is Perez et al.'s hue-saturation scheme).
    * "rgb": ``nh`` levels per channel (``nh^3`` bins).
    * "gray": ``nv`` intensity bins (single-channel frames).
    * "codebook": one bin per row of ``centres``, the nearest centre in CIE Lab (3
      columns, for colour frames) or intensity (1 column, for single-channel frames);
      ``fit_codebook`` chooses the centres from the first frame.

    ``lut()`` maps a colour code to a bin: for 3-channel frames the code is
    ``(b >> 3) << 10 | (g >> 3) << 5 | (r >> 3)`` (OpenCV's BGR order), for single-channel
    frames the intensity itself."""

    space: ColourSpace = "hsv"
    nh: int = 8
    ns: int = 4
    nv: int = 8
    nvc: int = 1
    s_min: float = 0.15
    v_min: float = 0.15
    centres: FloatArray | None = None
    weights: tuple[float, ...] | None = None  # codebook: per-channel weights of the distance

    def __post_init__(self) -> None:
        if self.space not in ("hsv", "rgb", "gray", "codebook"):
            raise ValueError(f"colour space must be hsv, rgb, gray or codebook, not {self.space!r}")
        for name in ("nh", "ns", "nv", "nvc"):
            value = getattr(self, name)
            if not 1 <= value <= 64:
                raise ValueError(f"{name} must be in 1..64, not {value}")
        if self.space == "codebook":
            c = self.centres
            if c is None or c.ndim != 2 or c.shape[1] not in (1, 3) or not 1 <= c.shape[0] <= 4096:
                raise ValueError("a codebook needs centres of shape (K, 3) (Lab) or (K, 1) (intensity)")

    @property
    def n_bins(self) -> int:
        if self.space == "hsv":
            return self.nh * self.ns * self.nvc + self.nv
        if self.space == "rgb":
            return self.nh**3
        if self.space == "codebook":
            assert self.centres is not None
            return int(self.centres.shape[0])
        return self.nv

    @property
    def channels(self) -> int:
        if self.space == "codebook":
            assert self.centres is not None
            return 1 if self.centres.shape[1] == 1 else 3
        return 1 if self.space == "gray" else 3

    def lut(self) -> NDArray[np.int32]:
        """The colour-code to bin table (see the class docstring)."""
        if self.space == "gray":
            levels = np.arange(256)
            return np.minimum(levels * self.nv // 256, self.nv - 1).astype(np.int32)
        if self.space == "codebook":
            assert self.centres is not None
            if self.centres.shape[1] == 1:
                pts = np.arange(256, dtype=np.float64)[:, None]
            else:
                pts = cv2.cvtColor(_cube_bgr(), cv2.COLOR_BGR2LAB).reshape(-1, 3).astype(np.float64)
            wts = np.asarray(self.weights if self.weights is not None else (1.0,) * pts.shape[1])
            return _nearest(pts * wts, self.centres * wts)
        bgr = _cube_bgr()
        if self.space == "rgb":
            k = self.nh
            rgb_bins = (bgr.reshape(-1, 3).astype(np.int32) * k) // 256
            bb, gg, rr = rgb_bins[:, 0], rgb_bins[:, 1], rgb_bins[:, 2]
            return ((rr * k + gg) * k + bb).astype(np.int32)
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV_FULL).reshape(-1, 3).astype(np.int32)
        h, s, v = hsv[:, 0], hsv[:, 1], hsv[:, 2]
        s0, v0 = int(self.s_min * 255), int(self.v_min * 255)
        chromatic = (s >= s0) & (v >= v0)
        hb = np.minimum(h * self.nh // 256, self.nh - 1)
        sb = np.minimum((s - s0).clip(0) * self.ns // (256 - s0), self.ns - 1)
        vcb = np.minimum((v - v0).clip(0) * self.nvc // (256 - v0), self.nvc - 1)
        vb = np.minimum(v * self.nv // 256, self.nv - 1)
        chroma_bin = (hb * self.ns + sb) * self.nvc + vcb
        return np.where(chromatic, chroma_bin, self.nh * self.ns * self.nvc + vb).astype(np.int32)


def _nearest(points: FloatArray, centres: FloatArray) -> NDArray[np.int32]:
    d2 = (points * points).sum(1)[:, None] - 2.0 * points @ centres.T + (centres * centres).sum(1)[None, :]
    return np.argmin(d2, axis=1).astype(np.int32)


def fit_codebook(
    frame: NDArray[np.uint8],
    cx: float,
    cy: float,
    w: float,
    h: float,
    k: int = 32,
    seed: int = 0,
    lightness_weight: float = 1.0,
) -> ColourBins:
    """Colour bins fitted to the first frame: k-means (k centres) over pixels drawn half from
    the target's box and half from the area around it (three times the box), in CIE Lab for
    colour frames and in intensity for single-channel ones, so the bins are finest where the
    target and its surroundings differ (a dark target on a dark road included)."""
    rng = np.random.default_rng(seed)
    height, width = frame.shape[:2]
    grey = frame.ndim == 2 or frame.shape[2] == 1
    img: NDArray[np.uint8] = frame.reshape(height, width, -1)
    if not grey:
        img = np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2LAB), dtype=np.uint8)

    def draw(hw: float, hh: float, n: int) -> FloatArray:
        x0, x1 = int(max(0, math.floor(cx - hw))), int(min(width, math.ceil(cx + hw) + 1))
        y0, y1 = int(max(0, math.floor(cy - hh))), int(min(height, math.ceil(cy + hh) + 1))
        region = img[y0:y1, x0:x1].reshape(-1, img.shape[2]).astype(np.float64)
        idx = rng.integers(0, region.shape[0], n)
        return region[idx]

    pts = np.vstack([draw(w / 2, h / 2, 2000), draw(1.5 * w, 1.5 * h, 2000)]).astype(np.float32)
    scale = np.ones(pts.shape[1], dtype=np.float32)
    if not grey:
        scale[0] = lightness_weight
    pts *= scale
    k = int(min(k, len(np.unique(pts, axis=0))))
    cv2.setRNGSeed(seed)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.5)
    _, _, centres = cv2.kmeans(pts, k, None, criteria, 2, cv2.KMEANS_PP_CENTERS)
    return ColourBins(
        space="codebook", centres=np.asarray(centres, dtype=np.float64) / scale, weights=tuple(scale.tolist())
    )


def colour_codes(frame: NDArray[np.uint8]) -> NDArray[np.int32]:
    """Every pixel's look-up-table code (the reference path; the kernels compute it inline)."""
    if frame.ndim == 2 or frame.shape[2] == 1:
        return frame.reshape(frame.shape[0], frame.shape[1]).astype(np.int32)
    f = frame.astype(np.int32) >> 3
    return (f[:, :, 0] << 10) | (f[:, :, 1] << 5) | f[:, :, 2]


def bin_image(frame: NDArray[np.uint8], bins: ColourBins) -> NDArray[np.int32]:
    """Every pixel's bin (for the reference implementation and for inspection)."""
    return bins.lut()[colour_codes(frame)]


# ---- the sampling grid ----------------------------------------------------------------


@dataclass(frozen=True)
class SampleGrid:
    """Fixed points in box-normalised coordinates ([-1, 1] on both axes) with weights."""

    u: FloatArray
    v: FloatArray
    k: FloatArray
    cell_var: float  # the variance of one grid cell (for reference; the floor is separate)
    du: float = 0.0  # half the spacing between grid columns, in normalised units (1 / gx)
    dv: float = 0.0  # half the spacing between grid rows (1 / gy)

    @property
    def size(self) -> int:
        return int(self.u.size)


def make_grid(w: float, h: float, samples: int = DEFAULT_SAMPLES, kernel: Kernel = "taper") -> SampleGrid:
    """About ``samples`` cell-centre points spread over a ``w x h`` box in proportion to its
    aspect ratio, never more than one per pixel along an axis (at least 3)."""
    if not (w > 0 and h > 0):
        raise ValueError(f"box size must be positive, not {w} x {h}")
    gx = int(round(math.sqrt(samples * w / h)))
    gy = int(round(math.sqrt(samples * h / w)))
    gx = max(3, min(gx, int(math.ceil(w)), samples))
    gy = max(3, min(gy, int(math.ceil(h)), samples))
    cu = -1.0 + (2.0 * np.arange(gx) + 1.0) / gx
    cv = -1.0 + (2.0 * np.arange(gy) + 1.0) / gy
    uu, vv = np.meshgrid(cu, cv)
    u = uu.ravel().astype(np.float64)
    v = vv.ravel().astype(np.float64)
    if kernel == "taper":
        k = np.clip(1.0 - 0.5 * (u * u + v * v), 0.0, None)
    elif kernel == "flat":
        k = np.ones_like(u)
    else:
        raise ValueError(f"kernel must be taper or flat, not {kernel!r}")
    keep = k > 0
    cell_var = ((2.0 / gx) ** 2 + (2.0 / gy) ** 2) / 24.0
    return SampleGrid(u[keep].copy(), v[keep].copy(), k[keep].copy(), cell_var, 1.0 / gx, 1.0 / gy)


# ---- reference (NumPy) implementation ------------------------------------------------


def spatiogram_reference(
    bin_img: NDArray[np.int32],
    n_bins: int,
    cx: float,
    cy: float,
    hw: float,
    hh: float,
    grid: SampleGrid,
    cov_floor: float = DEFAULT_COV_FLOOR,
) -> FloatArray:
    """Eqs. 2-3 on the grid points of the box centred at (cx, cy) with half sizes hw, hh
    (pixel-index coordinates: pixel (i, j) is at x = j, y = i)."""
    height, width = bin_img.shape
    xi = np.floor(cx + grid.u * hw + 0.5).astype(np.int64)
    yi = np.floor(cy + grid.v * hh + 0.5).astype(np.int64)
    inside = (xi >= 0) & (xi < width) & (yi >= 0) & (yi < height)
    b = bin_img[yi[inside], xi[inside]]
    k, u, v = grid.k[inside], grid.u[inside], grid.v[inside]
    total = float(grid.k.sum())
    m0 = np.bincount(b, weights=k, minlength=n_bins)
    mu_u = np.bincount(b, weights=k * u, minlength=n_bins)
    mu_v = np.bincount(b, weights=k * v, minlength=n_bins)
    suu = np.bincount(b, weights=k * u * u, minlength=n_bins)
    svv = np.bincount(b, weights=k * v * v, minlength=n_bins)
    suv = np.bincount(b, weights=k * u * v, minlength=n_bins)
    out = np.zeros((n_bins, N_FIELDS))
    nz = m0 > 0
    out[:, 0] = m0 / total
    out[nz, 1] = mu_u[nz] / m0[nz]
    out[nz, 2] = mu_v[nz] / m0[nz]
    out[nz, 3] = suu[nz] / m0[nz] - out[nz, 1] ** 2
    out[nz, 4] = svv[nz] / m0[nz] - out[nz, 2] ** 2
    out[nz, 5] = suv[nz] / m0[nz] - out[nz, 1] * out[nz, 2]
    out[:, 3] = np.maximum(out[:, 3], 0.0) + cov_floor
    out[:, 4] = np.maximum(out[:, 4], 0.0) + cov_floor
    return out


def skl_gaussians(mu_a: FloatArray, cov_a: FloatArray, mu_b: FloatArray, cov_b: FloatArray) -> FloatArray:
    """Eq. 7 for stacks of 2-D Gaussians (``mu`` (..., 2), ``cov`` (..., 2, 2)):
    ``1/4 [tr(B^-1 A) + tr(A^-1 B) - 2d] + 1/4 (mu_a - mu_b)^T (A^-1 + B^-1) (mu_a - mu_b)``."""
    inv_a = np.linalg.inv(cov_a)
    inv_b = np.linalg.inv(cov_b)
    d = mu_a - mu_b
    tr = np.einsum("...ij,...ji->...", inv_b, cov_a) + np.einsum("...ij,...ji->...", inv_a, cov_b)
    maha = np.einsum("...i,...ij,...j->...", d, inv_a + inv_b, d)
    result: FloatArray = 0.25 * (tr - 2 * mu_a.shape[-1]) + 0.25 * maha
    return result


def kl_gaussians(mu_a: FloatArray, cov_a: FloatArray, mu_b: FloatArray, cov_b: FloatArray) -> FloatArray:
    """Eq. 5, KL(f_a || f_b), for stacks of Gaussians (to check eq. 7 against eqs. 5-6)."""
    inv_b = np.linalg.inv(cov_b)
    d = mu_a - mu_b
    k = mu_a.shape[-1]
    logdet = np.log(np.linalg.det(cov_b) / np.linalg.det(cov_a))
    result: FloatArray = 0.5 * (
        logdet
        + np.einsum("...ij,...ji->...", inv_b, cov_a)
        - k
        + np.einsum("...i,...ij,...j->...", d, inv_b, d)
    )
    return result


def _as_gaussians(h: FloatArray) -> tuple[FloatArray, FloatArray]:
    mu = h[:, 1:3]
    cov = np.empty((h.shape[0], 2, 2))
    cov[:, 0, 0] = h[:, 3]
    cov[:, 1, 1] = h[:, 4]
    cov[:, 0, 1] = cov[:, 1, 0] = h[:, 5]
    return mu, cov


def similarity(h: FloatArray, g: FloatArray) -> float:
    """Eq. 9: ``sum_b sqrt(n_b n'_b) exp(-SKL(f_b, f'_b))`` over the bins both spatiograms use."""
    both = (h[:, 0] > 0) & (g[:, 0] > 0)
    if not both.any():
        return 0.0
    mu_h, cov_h = _as_gaussians(h[both])
    mu_g, cov_g = _as_gaussians(g[both])
    psi = np.exp(-skl_gaussians(mu_h, cov_h, mu_g, cov_g))
    return float(np.sum(np.sqrt(h[both, 0] * g[both, 0]) * psi))


def blend(h: FloatArray, g: FloatArray, alpha: float, cov_floor: float = DEFAULT_COV_FLOOR) -> FloatArray:
    """The spatiogram of the mixture ``(1 - alpha) h + alpha g`` (pixels pooled: shares,
    means and covariances combine as the moments of a mixture); for template updates."""
    out = np.zeros_like(h)
    w_h = (1.0 - alpha) * h[:, 0]
    w_g = alpha * g[:, 0]
    n = w_h + w_g
    out[:, 0] = n
    nz = n > 0
    a = np.zeros_like(n)
    a[nz] = w_h[nz] / n[nz]
    b = 1.0 - a
    out[:, 1] = a * h[:, 1] + b * g[:, 1]
    out[:, 2] = a * h[:, 2] + b * g[:, 2]
    # second moments about the origin of each (without the floor), mixed, then re-centred
    for col, (i, j) in zip((3, 4, 5), ((1, 1), (2, 2), (1, 2)), strict=True):
        fl = cov_floor if col < 5 else 0.0
        m_h = h[:, col] - fl + h[:, i] * h[:, j]
        m_g = g[:, col] - fl + g[:, i] * g[:, j]
        out[:, col] = a * m_h + b * m_g - out[:, i] * out[:, j] + fl
    out[~nz, 1:] = 0.0
    out[~nz, 3] = out[~nz, 4] = cov_floor
    return out


# ---- compiled kernels ----------------------------------------------------------------


@njit(cache=True, nogil=True, fastmath=True)
def _code_at(frame: NDArray[np.uint8], yi: int, xi: int) -> np.int64:
    if frame.shape[2] == 1:
        return np.int64(frame[yi, xi, 0])
    return (
        (np.int64(frame[yi, xi, 0]) >> 3) << 10
        | (np.int64(frame[yi, xi, 1]) >> 3) << 5
        | (np.int64(frame[yi, xi, 2]) >> 3)
    )


@njit(cache=True, nogil=True, fastmath=True)
def _accumulate(
    frame: NDArray[np.uint8],
    lut: NDArray[np.int32],
    cx: float,
    cy: float,
    hw: float,
    hh: float,
    gu: FloatArray,
    gv: FloatArray,
    gk: FloatArray,
    acc: FloatArray,
) -> None:
    """Weighted zeroth, first and second moments per bin of the grid points in one box."""
    height = frame.shape[0]
    width = frame.shape[1]
    acc[:, :] = 0.0
    for j in range(gu.size):
        xi = int(math.floor(cx + gu[j] * hw + 0.5))
        yi = int(math.floor(cy + gv[j] * hh + 0.5))
        if xi < 0 or yi < 0 or xi >= width or yi >= height:
            continue
        b = lut[_code_at(frame, yi, xi)]
        k = gk[j]
        u = gu[j]
        v = gv[j]
        acc[b, 0] += k
        acc[b, 1] += k * u
        acc[b, 2] += k * v
        acc[b, 3] += k * u * u
        acc[b, 4] += k * v * v
        acc[b, 5] += k * u * v


EDGE_BINS = 5  # flat, then gradient orientation 0, 45, 90, 135 degrees (unsigned)


@njit(cache=True, nogil=True, fastmath=True)
def _edge_bin(grey: NDArray[np.uint8], yi: int, xi: int, dx: int, dy: int, thresh2: float) -> int:
    """The edge class of a pixel of a grey image: central differences over +-dx, +-dy
    pixels (clipped to the image); 0 when the gradient is below the threshold, else its
    orientation in four 45-degree sectors (1-4). ``thresh2`` is the squared threshold in
    grey levels per pixel."""
    height = grey.shape[0]
    width = grey.shape[1]
    x0 = xi - dx
    x1 = xi + dx
    y0 = yi - dy
    y1 = yi + dy
    if x0 >= 0 and y0 >= 0 and x1 < width and y1 < height:
        # differences over 2 dx and 2 dy pixels, compared in those units (no division)
        ex = np.int64(grey[yi, x1]) - np.int64(grey[yi, x0])
        ey = np.int64(grey[y1, xi]) - np.int64(grey[y0, xi])
        gx = ex * dy
        gy = ey * dx
        if gx * gx + gy * gy < thresh2 * (2 * dx * dy) * (2 * dx * dy):
            return 0
    else:
        x0 = max(x0, 0)
        x1 = min(x1, width - 1)
        y0 = max(y0, 0)
        y1 = min(y1, height - 1)
        if x1 == x0 or y1 == y0:
            return 0
        fx = (np.float64(grey[yi, x1]) - np.float64(grey[yi, x0])) / (x1 - x0)
        fy = (np.float64(grey[y1, xi]) - np.float64(grey[y0, xi])) / (y1 - y0)
        if fx * fx + fy * fy < thresh2:
            return 0
        gx = np.int64(fx * 1024.0)
        gy = np.int64(fy * 1024.0)
    ax = abs(gx)
    ay = abs(gy)
    # tan(22.5 deg) = 0.4142 ~ 106 / 256
    if 256 * ay < 106 * ax:
        return 1
    if 256 * ax < 106 * ay:
        return 3
    return 2 if (gx > 0) == (gy > 0) else 4


@njit(cache=True, nogil=True, fastmath=True)
def _accumulate_edges(
    grey: NDArray[np.uint8],
    cx: float,
    cy: float,
    hw: float,
    hh: float,
    gu: FloatArray,
    gv: FloatArray,
    gk: FloatArray,
    du: float,
    dv: float,
    thresh2: float,
    acc: FloatArray,
) -> None:
    """Like ``_accumulate`` with the edge class as the bin; the difference step is half the
    grid's spacing (at least one pixel), so the cue means the same at every scale."""
    height = grey.shape[0]
    width = grey.shape[1]
    dx = max(1, int(hw * du + 0.5))
    dy = max(1, int(hh * dv + 0.5))
    acc[:, :] = 0.0
    for j in range(gu.size):
        xi = int(math.floor(cx + gu[j] * hw + 0.5))
        yi = int(math.floor(cy + gv[j] * hh + 0.5))
        if xi < 0 or yi < 0 or xi >= width or yi >= height:
            continue
        b = _edge_bin(grey, yi, xi, dx, dy, thresh2)
        k = gk[j]
        u = gu[j]
        v = gv[j]
        acc[b, 0] += k
        acc[b, 1] += k * u
        acc[b, 2] += k * v
        acc[b, 3] += k * u * u
        acc[b, 4] += k * v * v
        acc[b, 5] += k * u * v


@njit(cache=True, nogil=True, fastmath=True)
def _score_edges(
    grey: NDArray[np.uint8],
    cx: FloatArray,
    cy: FloatArray,
    hw: FloatArray,
    hh: FloatArray,
    gu: FloatArray,
    gv: FloatArray,
    gk: FloatArray,
    du: float,
    dv: float,
    thresh2: float,
    ref: FloatArray,
    ref_inv: FloatArray,
    cov_floor: float,
    out: FloatArray,
) -> None:
    acc = np.empty_like(ref)
    total = 0.0
    for j in range(gk.size):
        total += gk[j]
    for p in range(cx.size):
        _accumulate_edges(grey, cx[p], cy[p], hw[p], hh[p], gu, gv, gk, du, dv, thresh2, acc)
        _finish(acc, total, cov_floor)
        out[p] = _similarity_rows(acc, ref, ref_inv)


@njit(cache=True, nogil=True, fastmath=True)
def _edge_spatiogram_at(
    grey: NDArray[np.uint8],
    cx: float,
    cy: float,
    hw: float,
    hh: float,
    gu: FloatArray,
    gv: FloatArray,
    gk: FloatArray,
    du: float,
    dv: float,
    thresh2: float,
    cov_floor: float,
) -> FloatArray:
    acc = np.empty((EDGE_BINS, 6))
    _accumulate_edges(grey, cx, cy, hw, hh, gu, gv, gk, du, dv, thresh2, acc)
    _finish(acc, gk.sum(), cov_floor)
    return acc


@njit(cache=True, nogil=True, fastmath=True)
def _finish(acc: FloatArray, total: float, cov_floor: float) -> None:
    """Moments (in place) -> spatiogram rows ``n, mu_u, mu_v, S_uu, S_vv, S_uv``."""
    for b in range(acc.shape[0]):
        m0 = acc[b, 0]
        if m0 > 0.0:
            mu_u = acc[b, 1] / m0
            mu_v = acc[b, 2] / m0
            acc[b, 3] = max(acc[b, 3] / m0 - mu_u * mu_u, 0.0) + cov_floor
            acc[b, 4] = max(acc[b, 4] / m0 - mu_v * mu_v, 0.0) + cov_floor
            acc[b, 5] = acc[b, 5] / m0 - mu_u * mu_v
            acc[b, 1] = mu_u
            acc[b, 2] = mu_v
            acc[b, 0] = m0 / total
        else:
            acc[b, 0] = 0.0
            acc[b, 1] = 0.0
            acc[b, 2] = 0.0
            acc[b, 3] = cov_floor
            acc[b, 4] = cov_floor
            acc[b, 5] = 0.0


@njit(cache=True, nogil=True, fastmath=True)
def _similarity_rows(h: FloatArray, ref: FloatArray, ref_inv: FloatArray) -> float:
    """Eq. 9 with eq. 7 in closed form for 2 x 2 covariances; ``ref_inv`` holds the
    reference's inverse covariances as ``(i_uu, i_vv, i_uv)`` per bin."""
    rho = 0.0
    for b in range(h.shape[0]):
        n = h[b, 0]
        nr = ref[b, 0]
        if n <= 0.0 or nr <= 0.0:
            continue
        a_uu = h[b, 3]
        a_vv = h[b, 4]
        a_uv = h[b, 5]
        det = a_uu * a_vv - a_uv * a_uv
        ia_uu = a_vv / det
        ia_vv = a_uu / det
        ia_uv = -a_uv / det
        ib_uu = ref_inv[b, 0]
        ib_vv = ref_inv[b, 1]
        ib_uv = ref_inv[b, 2]
        # tr(B^-1 A) + tr(A^-1 B)
        tr = (
            ib_uu * a_uu
            + ib_vv * a_vv
            + 2.0 * ib_uv * a_uv
            + ia_uu * ref[b, 3]
            + ia_vv * ref[b, 4]
            + 2.0 * ia_uv * ref[b, 5]
        )
        du = h[b, 1] - ref[b, 1]
        dv = h[b, 2] - ref[b, 2]
        s_uu = ia_uu + ib_uu
        s_vv = ia_vv + ib_vv
        s_uv = ia_uv + ib_uv
        maha = s_uu * du * du + s_vv * dv * dv + 2.0 * s_uv * du * dv
        skl = 0.25 * (tr - 4.0) + 0.25 * maha
        rho += math.sqrt(n * nr) * math.exp(-max(skl, 0.0))
    return rho


@njit(cache=True, nogil=True, fastmath=True)
def _mean_prob(
    frame: NDArray[np.uint8],
    lut: NDArray[np.int32],
    prob: FloatArray,
    cx: float,
    cy: float,
    hw: float,
    hh: float,
    gu: FloatArray,
    gv: FloatArray,
) -> float:
    """The mean of ``prob[bin]`` over the grid points inside the image (0 if none)."""
    height = frame.shape[0]
    width = frame.shape[1]
    total = 0.0
    count = 0
    for j in range(gu.size):
        xi = int(math.floor(cx + gu[j] * hw + 0.5))
        yi = int(math.floor(cy + gv[j] * hh + 0.5))
        if xi < 0 or yi < 0 or xi >= width or yi >= height:
            continue
        total += prob[lut[_code_at(frame, yi, xi)]]
        count += 1
    return total / count if count > 0 else 0.0


@njit(cache=True, nogil=True, fastmath=True)
def _score_boxes(
    frame: NDArray[np.uint8],
    lut: NDArray[np.int32],
    cx: FloatArray,
    cy: FloatArray,
    hw: FloatArray,
    hh: FloatArray,
    gu: FloatArray,
    gv: FloatArray,
    gk: FloatArray,
    ref: FloatArray,
    ref_inv: FloatArray,
    cov_floor: float,
    out: FloatArray,
    prob: FloatArray,
    ru: FloatArray,
    rv: FloatArray,
    ring_x: float,
    ring_y: float,
    contrast: FloatArray,
) -> None:
    acc = np.empty_like(ref)
    total = 0.0
    for j in range(gk.size):
        total += gk[j]
    for p in range(cx.size):
        _accumulate(frame, lut, cx[p], cy[p], hw[p], hh[p], gu, gv, gk, acc)
        if ru.size > 0:
            # the box's mean object probability (kernel-weighted, from the moments) minus the ring's
            inside = 0.0
            for b in range(acc.shape[0]):
                inside += acc[b, 0] * prob[b]
            inside /= total
            outside = _mean_prob(frame, lut, prob, cx[p], cy[p], hw[p] * ring_x, hh[p] * ring_y, ru, rv)
            contrast[p] = inside - outside
        _finish(acc, total, cov_floor)
        out[p] = _similarity_rows(acc, ref, ref_inv)


@njit(cache=True, nogil=True, fastmath=True)
def _spatiogram_at(
    frame: NDArray[np.uint8],
    lut: NDArray[np.int32],
    cx: float,
    cy: float,
    hw: float,
    hh: float,
    gu: FloatArray,
    gv: FloatArray,
    gk: FloatArray,
    n_bins: int,
    cov_floor: float,
) -> FloatArray:
    acc = np.empty((n_bins, 6))
    _accumulate(frame, lut, cx, cy, hw, hh, gu, gv, gk, acc)
    _finish(acc, gk.sum(), cov_floor)
    return acc


def as_3d(frame: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """A frame as the kernels take it: ``(H, W, C)`` uint8, C-contiguous."""
    if frame.ndim == 2:
        frame = frame[:, :, None]
    if frame.dtype != np.uint8:
        raise ValueError(f"frames must be 8-bit, not {frame.dtype}")
    return np.ascontiguousarray(frame)


def inverse_covariances(ref: FloatArray) -> FloatArray:
    """Per bin ``(i_uu, i_vv, i_uv)`` of the reference's covariance (for ``Scorer``)."""
    det = ref[:, 3] * ref[:, 4] - ref[:, 5] ** 2
    return np.stack([ref[:, 4] / det, ref[:, 3] / det, -ref[:, 5] / det], axis=1)


@dataclass(frozen=True)
class RingGrid:
    """Points on the ring between a box and the box grown by ``margin`` pixels per side for
    a reference size, in the grown box's normalised coordinates; ``scale_x``, ``scale_y``
    turn a box's half sizes into the grown box's (the margin scales with the box)."""

    u: FloatArray
    v: FloatArray
    scale_x: float
    scale_y: float


def make_ring(w: float, h: float, margin: float, samples: int = 128) -> RingGrid:
    """About ``samples`` points spread evenly over the ring of width ``margin`` px around a
    ``w x h`` box."""
    ow, oh = w + 2 * margin, h + 2 * margin
    area_ratio = (ow * oh) / max(ow * oh - w * h, 1e-9)
    dense = make_grid(ow, oh, int(samples * area_ratio), "flat")
    sx, sy = ow / w, oh / h
    keep = (np.abs(dense.u) > 1.0 / sx) | (np.abs(dense.v) > 1.0 / sy)
    return RingGrid(dense.u[keep].copy(), dense.v[keep].copy(), sx, sy)


_NO_RING = RingGrid(np.zeros(0), np.zeros(0), 1.0, 1.0)


class Scorer:
    """Spatiograms and similarities of many boxes in one frame, with the compiled kernels.

    Boxes are given as centres and half sizes in pixel-index coordinates (pixel (i, j)
    at x = j, y = i). With a ``ring``, ``scores`` also gives each box's centre-surround
    contrast: the mean object probability (``prob`` per bin) of the box's grid points
    (kernel-weighted) minus that of its ring's points."""

    def __init__(
        self,
        bins: ColourBins,
        grid: SampleGrid,
        cov_floor: float = DEFAULT_COV_FLOOR,
        ring: RingGrid | None = None,
    ) -> None:
        self.bins = bins
        self.grid = grid
        self.cov_floor = float(cov_floor)
        self.base_lut = bins.lut()
        self.lut = self.base_lut
        self.gain = 1.0
        self._luts: dict[int, NDArray[np.int32]] = {100: self.base_lut}
        self.n_bins = bins.n_bins
        self.ring = ring or _NO_RING

    def set_gain(self, gain: float) -> None:
        """Read every pixel as if its colour were ``gain`` times brighter (clipped at 255),
        by a look-up table for that gain (gains are rounded to 1 %; tables are kept)."""
        key = int(round(gain * 100))
        lut = self._luts.get(key)
        if lut is None:
            g = key / 100.0
            if self.base_lut.size == 256:
                scaled = np.minimum(np.arange(256) * g + 0.5, 255).astype(np.int64)
                lut = self.base_lut[scaled]
            else:
                cube = _cube_bgr().reshape(-1, 3).astype(np.float64)
                q = np.minimum(cube * g, 255).astype(np.int64) >> 3
                lut = self.base_lut[(q[:, 0] << 10) | (q[:, 1] << 5) | q[:, 2]]
            if len(self._luts) > 512:
                self._luts.clear()
            self._luts[key] = lut
        self.lut = lut
        self.gain = key / 100.0

    def spatiogram(self, frame: NDArray[np.uint8], cx: float, cy: float, hw: float, hh: float) -> FloatArray:
        g = self.grid
        result: FloatArray = _spatiogram_at(
            frame,
            self.lut,
            float(cx),
            float(cy),
            float(hw),
            float(hh),
            g.u,
            g.v,
            g.k,
            self.n_bins,
            self.cov_floor,
        )
        return result

    def edge_spatiogram(
        self, grey: NDArray[np.uint8], cx: float, cy: float, hw: float, hh: float, thresh: float
    ) -> FloatArray:
        """The spatiogram of the grid points' edge classes in the 2-D grey image ``grey``
        (``EDGE_BINS``: flat, or the gradient's orientation in four sectors; ``thresh`` in
        grey levels per pixel, divided by the gain)."""
        g = self.grid
        t2 = (thresh / self.gain) ** 2
        result: FloatArray = _edge_spatiogram_at(
            grey, float(cx), float(cy), float(hw), float(hh), g.u, g.v, g.k, g.du, g.dv, t2, self.cov_floor
        )
        return result

    def edge_scores(
        self,
        grey: NDArray[np.uint8],
        ref: FloatArray,
        cx: FloatArray,
        cy: FloatArray,
        hw: FloatArray,
        hh: FloatArray,
        thresh: float,
        ref_inv: FloatArray | None = None,
    ) -> FloatArray:
        """Eq. 9 between the edge spatiogram ``ref`` and every box's (``grey`` 2-D)."""
        g = self.grid
        out = np.empty(cx.shape[0])
        inv = inverse_covariances(ref) if ref_inv is None else ref_inv
        _score_edges(
            grey,
            np.ascontiguousarray(cx, dtype=np.float64),
            np.ascontiguousarray(cy, dtype=np.float64),
            np.ascontiguousarray(hw, dtype=np.float64),
            np.ascontiguousarray(hh, dtype=np.float64),
            g.u,
            g.v,
            g.k,
            g.du,
            g.dv,
            (thresh / self.gain) ** 2,
            ref,
            inv,
            self.cov_floor,
            out,
        )
        return out

    def ring_histogram(
        self, frame: NDArray[np.uint8], cx: float, cy: float, hw: float, hh: float
    ) -> FloatArray:
        """The share of the ring's points (inside the image) in every bin."""
        r = self.ring
        acc = np.empty((self.n_bins, N_FIELDS))
        _accumulate(
            frame,
            self.lut,
            float(cx),
            float(cy),
            hw * r.scale_x,
            hh * r.scale_y,
            r.u,
            r.v,
            np.ones_like(r.u),
            acc,
        )
        counts = acc[:, 0]
        total = counts.sum()
        return counts / total if total > 0 else counts

    def scores(
        self,
        frame: NDArray[np.uint8],
        ref: FloatArray,
        cx: FloatArray,
        cy: FloatArray,
        hw: FloatArray,
        hh: FloatArray,
        ref_inv: FloatArray | None = None,
        prob: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """Eq. 9 between ``ref`` and the spatiogram of every box, and (with ``prob`` and a
        ring) every box's contrast (zeros otherwise)."""
        g = self.grid
        n = cx.shape[0]
        out = np.empty(n)
        contrast = np.zeros(n)
        inv = inverse_covariances(ref) if ref_inv is None else ref_inv
        ring = self.ring if prob is not None else _NO_RING
        _score_boxes(
            frame,
            self.lut,
            np.ascontiguousarray(cx, dtype=np.float64),
            np.ascontiguousarray(cy, dtype=np.float64),
            np.ascontiguousarray(hw, dtype=np.float64),
            np.ascontiguousarray(hh, dtype=np.float64),
            g.u,
            g.v,
            g.k,
            ref,
            inv,
            self.cov_floor,
            out,
            prob if prob is not None else np.zeros(self.n_bins),
            ring.u,
            ring.v,
            ring.scale_x,
            ring.scale_y,
            contrast,
        )
        return out, contrast
