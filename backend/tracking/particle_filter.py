"""Paper 002's SKL particle filter: a spatiogram template tracked over position and scale.

State of a particle: the box centre ``(x, y)`` in pixels, its log-scale ``s`` and a log-
aspect term ``a``: the box is ``w0 exp(s + a) x h0 exp(s - a)`` for the first frame's
``w0 x h0`` (``a`` lets a walking person or a turning car change shape; it is held near 0).
One frame:

1. **Predict.** Every particle moves by a random walk of standard deviation
   ``pos_sigma * sqrt(w h)`` (the current box's size, so the spread scales with the
   target), ``scale_sigma`` in log-scale and ``aspect_sigma`` in ``a`` (both small: a
   colour likelihood is flat in scale, and a wider scale walk lets the box collapse onto a
   part of the target; 0.01 per frame still follows a target that grows or shrinks by
   about 1 % a frame); a share
   ``velocity_share`` also moves by the estimate's recent velocity (constant velocity;
   the rest are a pure random walk, so a target that stops or turns is not lost), and a
   share ``wide_share`` takes ``wide_factor`` times the spread (fast motion). With
   ``layers = 2`` the frame is searched twice (annealing): a first pass ``layer_spread``
   times wider, resampled with a flattened likelihood, then the normal pass.
2. **Weight.** Each particle's spatiogram is compared with the template (eq. 9, ``rho``).
   The likelihood is ``exp(-lambda (1 - q))`` with ``q = rho + contrast_weight * c +
   edge_weight * rho_e``: the exponential of the Bhattacharyya-like distance ``1 - rho``
   (the paper gives no likelihood; Perez et al.'s colour filter uses this form), times a
   centre-surround term and an edge term. ``c`` is the mean probability that the box's
   pixels are target-coloured minus the same on a ring around the box (per colour bin,
   the template's share against the ring's around the estimate, updated every confident
   frame). A colour-histogram similarity alone is highest for a box shrunk inside the
   target (no background in it), so scale would collapse; the ring term penalises a box
   whose surroundings still look like the target, and a box that takes in background.
   ``rho_e`` is eq. 9 again, on a second spatiogram whose "colours" are edge classes
   (flat, or the grey-level gradient's orientation in four sectors, from differences
   over half the grid's spacing; ``spatiogram.EDGE_BINS``) on a coarser grid
   (``edge_samples``): the layout of the target's edges, which tells a pedestrian from
   asphalt of the same colour and is most of what a grey sequence has.
3. **Estimate.** The weighted mean (x, y, s, a) of the particles within half a box of the
   best one (a mean over all particles falls between two modes). Taking the best single
   particle instead (``estimate="best"``, when it scores higher than the mean box) follows
   the noise of the similarity: on real video its box jitters and, frame by frame, shrinks
   onto the most distinctive part of the target.
4. **Resample.** Systematic resampling, every frame.
5. **Template update, with a guard.** When the estimate's similarity is at least
   ``update_ratio`` of its running typical value, the template moves a fraction
   ``update_rate`` towards the estimate's spatiogram (pixels pooled, ``spatiogram.blend``)
   and is pulled back towards the first frame's by ``anchor``, so that it cannot drift
   away from the target entirely.
6. **Loss and re-detection.** When the estimate's similarity stays below ``lost_ratio``
   of its typical value (or below ``lost_min``) for ``lost_frames`` frames, the target is
   lost: each frame then also scans the whole frame on a grid of boxes at three scales with
   a coarse spatiogram, re-scores the best few with the full one, and restarts the
   particles on the best box once it scores at least ``found_ratio`` of the typical value;
   meanwhile the particles spread further frame by frame, and the box reported coasts from
   the last confident estimate on its velocity (decaying by 0.8 a frame), as a target
   hidden by an occluder usually goes on moving. The velocity (for prediction and
   coasting) is learnt from confident estimates only.

Colour: by default the bins are a codebook fitted to the first frame (``fit_codebook``:
k-means in CIE Lab with the lightness at half weight, over pixels of the target and its
surroundings), because fixed hue-saturation bins put a dull target and a dull background
(a pedestrian in shadow on asphalt) into the same few bins. A frame whose three channels
are equal (a grey JPEG decoded as colour) or that has one channel is tracked on
``gray_bins`` fixed intensity bins. Each frame is read with a global gain (the first
frame's median intensity over this frame's), so a global change of light or exposure does
not move every pixel to another bin.

Boxes are ``(left, top, w, h)`` in 0-based pixel-index coordinates: the box covers the
pixel columns ``left .. left + w - 1`` (so its centre is ``left + (w - 1) / 2``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from backend.tracking.spatiogram import (
    DEFAULT_COV_FLOOR,
    DEFAULT_SAMPLES,
    ColourBins,
    FloatArray,
    Kernel,
    Scorer,
    as_3d,
    blend,
    fit_codebook,
    inverse_covariances,
    make_grid,
    make_ring,
)

Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class TrackerConfig:
    particles: int = 200
    colour: ColourBins | None = None  # None: a fitted codebook (colour) or gray_bins (grey)
    codebook: int = 32
    lightness_weight: float = 0.5
    gray_bins: int = 32
    samples: int = DEFAULT_SAMPLES
    kernel: Kernel = "taper"
    cov_floor: float = DEFAULT_COV_FLOOR
    lam: float = 30.0
    contrast_weight: float = 0.6
    edge_weight: float = 0.6
    edge_threshold: float = 4.0  # grey levels per pixel for an edge
    edge_samples: int = 128
    ring_margin: float = 0.25  # ring width, times sqrt(w h)
    background_rate: float = 0.2
    pos_sigma: float = 0.15
    scale_sigma: float = 0.01
    aspect_sigma: float = 0.003
    max_aspect: float = 0.35  # |a| limit: the aspect ratio changes at most exp(2 * 0.35) = 2x
    velocity_share: float = 0.6
    velocity_smoothing: float = 0.5
    wide_share: float = 0.15
    wide_factor: float = 3.0
    estimate: str = "mean"  # "mean": the local weighted mean; "best": that or the best particle if better
    layers: int = 1
    layer_spread: float = 2.0
    min_scale: float = 0.2
    max_scale: float = 5.0
    min_size_px: float = 4.0
    update_rate: float = 0.03
    update_ratio: float = 0.85
    anchor: float = 0.02
    lost_ratio: float = 0.5
    lost_min: float = 0.15
    lost_frames: int = 2
    found_ratio: float = 0.7
    scan_candidates: int = 2500
    scan_samples: int = 64
    scan_keep: int = 8
    normalise_light: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.particles <= 1_000_000:
            raise ValueError(f"particles must be in 1..1000000, not {self.particles}")
        if self.layers < 1:
            raise ValueError(f"layers must be at least 1, not {self.layers}")


@dataclass
class TrackResult:
    box: Box
    score: float  # the estimate's similarity to the template (eq. 9)
    lost: bool


@dataclass
class _Particles:
    x: FloatArray
    y: FloatArray
    s: FloatArray
    a: FloatArray

    def take(self, idx: NDArray[np.intp]) -> _Particles:
        return _Particles(self.x[idx], self.y[idx], self.s[idx], self.a[idx])


@dataclass
class _Estimate:
    x: float
    y: float
    s: float
    a: float
    rho: float


def is_gray(frame: NDArray[np.uint8]) -> bool:
    """One channel, or three equal ones (up to JPEG noise on at most 1 % of the pixels)."""
    if frame.ndim == 2 or frame.shape[2] == 1:
        return True
    f = frame[::2, ::2].astype(np.int16)
    spread = np.maximum(np.abs(f[:, :, 0] - f[:, :, 1]), np.abs(f[:, :, 1] - f[:, :, 2]))
    return bool(np.mean(spread > 6) < 0.01)


def _brightness(frame: NDArray[np.uint8]) -> float:
    """The median intensity of the frame (all channels, on a grid of about 5000 pixels)."""
    step = max(2, int(math.sqrt(frame.shape[0] * frame.shape[1] / 5000.0)))
    return float(np.median(frame[step // 2 :: step, step // 2 :: step]))


def grey_window(
    frame: NDArray[np.uint8], x: FloatArray, y: FloatArray, hw: FloatArray, hh: FloatArray, margin: float
) -> tuple[NDArray[np.uint8], int, int]:
    """The grey image of the part of an (H, W, C) frame that holds every box (centres ``x,
    y``, half sizes ``hw, hh``) plus ``margin`` pixels, clipped to the frame, and its
    top-left corner: the edge cue needs grey values only there, so large frames cost no
    more than small ones."""
    height, width = frame.shape[:2]
    x0 = max(0, int(math.floor(float(np.min(x - hw)) - margin)))
    y0 = max(0, int(math.floor(float(np.min(y - hh)) - margin)))
    x1 = min(width, int(math.ceil(float(np.max(x + hw)) + margin)) + 1)
    y1 = min(height, int(math.ceil(float(np.max(y + hh)) + margin)) + 1)
    if x1 <= x0 or y1 <= y0:
        x0, y0, x1, y1 = 0, 0, width, height
    part = frame[y0:y1, x0:x1]
    if part.shape[2] == 1:
        return np.ascontiguousarray(part[:, :, 0]), x0, y0
    return np.asarray(cv2.cvtColor(part, cv2.COLOR_BGR2GRAY), dtype=np.uint8), x0, y0


def systematic_resample(weights: FloatArray, rng: np.random.Generator) -> NDArray[np.intp]:
    """Indices drawn by systematic resampling (one uniform offset, ``n`` evenly spaced points)."""
    n = weights.size
    positions = (rng.random() + np.arange(n)) / n
    cum = np.cumsum(weights)
    cum /= cum[-1]
    idx: NDArray[np.intp] = np.searchsorted(cum, positions, side="right")
    return np.minimum(idx, n - 1)


class SpatiogramTracker:
    """``init(frame, box)`` then ``update(frame)`` once per following frame (BGR or grey
    uint8 frames, all of one size)."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._gray = False
        self._p: _Particles | None = None

    # -- frames ----------------------------------------------------------------------

    def _prepare(self, frame: NDArray[np.uint8]) -> NDArray[np.uint8]:
        if self._gray and frame.ndim == 3 and frame.shape[2] == 3:
            frame = np.asarray(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
        elif not self._gray and (frame.ndim == 2 or frame.shape[2] == 1):
            grey = frame.reshape(frame.shape[0], frame.shape[1])
            frame = np.asarray(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
        return as_3d(frame)

    def _half_sizes(self, s: FloatArray, a: FloatArray) -> tuple[FloatArray, FloatArray]:
        return 0.5 * self.w0 * np.exp(s + a), 0.5 * self.h0 * np.exp(s - a)

    def _size_px(self, s: float) -> float:
        return math.sqrt(self.w0 * self.h0) * math.exp(s)

    def particle_centres(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """The particles' box centres (x, y) [px, 0-based], for display; None before ``init``."""
        if self._p is None:
            return None
        return self._p.x.copy(), self._p.y.copy()

    # -- set-up ----------------------------------------------------------------------

    def init(self, frame: NDArray[np.uint8], box: Box) -> None:
        """Start on ``box`` (left, top, w, h; 0-based pixels) of ``frame``."""
        cfg = self.config
        left, top, w, h = (float(v) for v in box)
        if not (w > 0 and h > 0):
            raise ValueError(f"box size must be positive, not {w} x {h}")
        bins = cfg.colour
        if bins is None:
            self._gray = is_gray(frame)
        else:
            self._gray = bins.channels == 1
        f = self._prepare(frame)
        cx, cy = left + (w - 1) / 2.0, top + (h - 1) / 2.0
        if bins is None:
            if self._gray and cfg.gray_bins > 0:
                bins = ColourBins(space="gray", nv=cfg.gray_bins)
            elif cfg.codebook > 0:
                bins = fit_codebook(f, cx, cy, w, h, cfg.codebook, cfg.seed, cfg.lightness_weight)
            else:
                bins = ColourBins()
        self._frame_hw = (f.shape[0], f.shape[1])
        self.bins = bins
        self.w0, self.h0 = w, h
        ring = make_ring(w, h, cfg.ring_margin * math.sqrt(w * h)) if cfg.contrast_weight > 0 else None
        self.scorer = Scorer(bins, make_grid(w, h, cfg.samples, cfg.kernel), cfg.cov_floor, ring)
        self.scan_scorer = Scorer(bins, make_grid(w, h, cfg.scan_samples, cfg.kernel), cfg.cov_floor)
        self.edge_scorer = Scorer(bins, make_grid(w, h, cfg.edge_samples, cfg.kernel), cfg.cov_floor)
        self.template0 = self.scorer.spatiogram(f, cx, cy, w / 2.0, h / 2.0)
        self.template = self.template0.copy()
        self._ref_inv = inverse_covariances(self.template)
        self.edge_template0 = self._edge_spatiogram(f, cx, cy, w / 2.0, h / 2.0)
        self.edge_template = self.edge_template0.copy()
        self._edge_inv = inverse_covariances(self.edge_template)
        self._background = self.scorer.ring_histogram(f, cx, cy, w / 2.0, h / 2.0)
        self._update_prob()
        self.scan_template0 = self.scan_scorer.spatiogram(f, cx, cy, w / 2.0, h / 2.0)
        self.scan_template = self.scan_template0.copy()
        self._brightness0 = _brightness(f)
        n = cfg.particles
        self._p = _Particles(np.full(n, cx), np.full(n, cy), np.zeros(n), np.zeros(n))
        self.est = self.good = self.coast = _Estimate(cx, cy, 0.0, 0.0, 1.0)
        self.good_frame = 0
        self.vx = self.vy = 0.0
        self.rho_typ = self._typical_similarity(f, cx, cy)
        self.lost = False
        self.lost_for = 0
        self.low_frames = 0
        self.frames = 0

    def _edge_margin(self, hw: FloatArray, hh: FloatArray) -> float:
        g = self.edge_scorer.grid
        return 2.0 + max(float(np.max(hw)) * g.du, float(np.max(hh)) * g.dv)

    def _edge_spatiogram(self, f: NDArray[np.uint8], x: float, y: float, hw: float, hh: float) -> FloatArray:
        a = np.array([hw])
        b = np.array([hh])
        grey, ox, oy = grey_window(f, np.array([x]), np.array([y]), a, b, self._edge_margin(a, b))
        return self.edge_scorer.edge_spatiogram(grey, x - ox, y - oy, hw, hh, self.config.edge_threshold)

    def _typical_similarity(self, f: NDArray[np.uint8], cx: float, cy: float) -> float:
        """The similarity of boxes shifted by a tenth of the box: the level at which the
        tracker is "on target" before any tracking (refined while tracking)."""
        d = 0.1 * math.sqrt(self.w0 * self.h0)
        ox = np.array([d, -d, 0.0, 0.0, d, -d])
        oy = np.array([0.0, 0.0, d, -d, d, -d])
        hw = np.full(6, self.w0 / 2.0)
        hh = np.full(6, self.h0 / 2.0)
        rho, _ = self.scorer.scores(f, self.template, cx + ox, cy + oy, hw, hh, self._ref_inv)
        return float(np.clip(np.mean(rho), 0.3, 1.0))

    # -- one frame -------------------------------------------------------------------

    def update(self, frame: NDArray[np.uint8]) -> TrackResult:
        """Track into ``frame``; returns the box (left, top, w, h; 0-based pixels)."""
        p = self._p
        if p is None:
            raise RuntimeError("call init(frame, box) first")
        cfg = self.config
        f = self._prepare(frame)
        if (f.shape[0], f.shape[1]) != self._frame_hw:
            raise ValueError(f"frame size changed from {self._frame_hw} to {(f.shape[0], f.shape[1])}")
        self.frames += 1
        if cfg.normalise_light:
            gain = float(np.clip(self._brightness0 / max(_brightness(f), 1.0), 1 / 3, 3.0))
            self.scorer.set_gain(gain)
            self.scan_scorer.set_gain(gain)
            self.edge_scorer.set_gain(gain)
        rho = q = np.zeros(0)
        for layer in range(cfg.layers):
            factor = cfg.layer_spread ** (cfg.layers - 1 - layer)
            self._predict(p, factor, layer == 0)
            rho, q = self._score(f, p)
            if layer < cfg.layers - 1:
                p = self._p = p.take(self._resample_idx(q, cfg.lam / factor))
        est = self._estimate(f, p, q, rho)
        found = self._redetect(f, est.rho) if self.lost else None
        if found is not None:
            est = found
        else:
            self._p = p.take(self._resample_idx(q, cfg.lam))
        self._bookkeeping(f, est)
        # while lost, the box coasts from the last confident estimate on the decaying velocity
        out = self.coast if self.lost else est
        w, h = self.w0 * math.exp(out.s + out.a), self.h0 * math.exp(out.s - out.a)
        return TrackResult((out.x - (w - 1) / 2.0, out.y - (h - 1) / 2.0, w, h), est.rho, self.lost)

    def _score(self, f: NDArray[np.uint8], p: _Particles) -> tuple[FloatArray, FloatArray]:
        cfg = self.config
        hw, hh = self._half_sizes(p.s, p.a)
        rho, contrast = self.scorer.scores(f, self.template, p.x, p.y, hw, hh, self._ref_inv, self._prob)
        q = rho + cfg.contrast_weight * contrast
        if cfg.edge_weight > 0:
            grey, ox, oy = grey_window(f, p.x, p.y, hw, hh, self._edge_margin(hw, hh))
            rho_e = self.edge_scorer.edge_scores(
                grey, self.edge_template, p.x - ox, p.y - oy, hw, hh, cfg.edge_threshold, self._edge_inv
            )
            q = q + cfg.edge_weight * rho_e
        return rho, q

    def _predict(self, p: _Particles, factor: float, first: bool) -> None:
        """Move the particles: ``first`` is the frame's motion step (velocity, wide share,
        growth while lost); later layers only diffuse, ``factor`` times the base spread."""
        cfg = self.config
        n = p.x.size
        rng = self._rng
        spread = np.full(n, float(factor))
        dx: FloatArray | float = 0.0
        dy: FloatArray | float = 0.0
        if first:
            if self.lost:
                spread *= min(1.0 + 0.5 * self.lost_for, 4.0)
            spread[rng.random(n) < cfg.wide_share] *= cfg.wide_factor
            moving = rng.random(n) < cfg.velocity_share
            dx = np.where(moving, self.vx, 0.0)
            dy = np.where(moving, self.vy, 0.0)
        sig = np.maximum(cfg.pos_sigma * np.sqrt(self.w0 * self.h0) * np.exp(p.s), 1.0) * spread
        p.x += sig * rng.standard_normal(n) + dx
        p.y += sig * rng.standard_normal(n) + dy
        p.s += cfg.scale_sigma * spread * rng.standard_normal(n)
        p.a += cfg.aspect_sigma * spread * rng.standard_normal(n)
        self._clip(p)

    def _clip(self, p: _Particles) -> None:
        cfg = self.config
        height, width = self._frame_hw
        # never below min_size_px nor above the frame, but the first box's own size is allowed
        lo = min(0.0, max(math.log(cfg.min_scale), math.log(cfg.min_size_px / min(self.w0, self.h0))))
        hi = max(0.0, min(math.log(cfg.max_scale), math.log(max(width / self.w0, height / self.h0))))
        np.clip(p.s, lo, hi, out=p.s)
        np.clip(p.a, -cfg.max_aspect, cfg.max_aspect, out=p.a)
        np.clip(p.x, 0.0, width - 1.0, out=p.x)
        np.clip(p.y, 0.0, height - 1.0, out=p.y)

    def _estimate(self, f: NDArray[np.uint8], p: _Particles, q: FloatArray, rho: FloatArray) -> _Estimate:
        """The estimate and its spatiogram similarity; ``q`` is the particles' score
        (similarity plus the weighted contrast), ``rho`` their similarity alone."""
        cfg = self.config
        best = int(np.argmax(q))
        w = np.exp(cfg.lam * (q - q[best]))
        half = 0.5 * self._size_px(float(p.s[best]))
        near = (np.abs(p.x - p.x[best]) <= half) & (np.abs(p.y - p.y[best]) <= half)
        wn = w * near
        wn /= wn.sum()
        mean = _Particles(
            np.array([wn @ p.x]), np.array([wn @ p.y]), np.array([wn @ p.s]), np.array([wn @ p.a])
        )
        r_mean, q_mean = self._score(f, mean)
        if cfg.estimate == "best" and q[best] > q_mean[0]:
            return _Estimate(
                float(p.x[best]), float(p.y[best]), float(p.s[best]), float(p.a[best]), float(rho[best])
            )
        return _Estimate(
            float(mean.x[0]), float(mean.y[0]), float(mean.s[0]), float(mean.a[0]), float(r_mean[0])
        )

    def _resample_idx(self, q: FloatArray, lam: float) -> NDArray[np.intp]:
        w = np.exp(lam * (q - q.max()))
        return systematic_resample(w / w.sum(), self._rng)

    def _bookkeeping(self, f: NDArray[np.uint8], est: _Estimate) -> None:
        cfg = self.config
        rho = est.rho
        low = rho < max(cfg.lost_ratio * self.rho_typ, cfg.lost_min)
        if self.lost:
            self.lost_for += 1
        else:
            self.low_frames = self.low_frames + 1 if low else 0
            if self.low_frames >= cfg.lost_frames:
                self.lost = True
                self.lost_for = 0
                g = self.good
                n = self.frames - self.good_frame
                self.coast = _Estimate(g.x + n * self.vx, g.y + n * self.vy, g.s, g.a, g.rho)
            elif not low:
                a = cfg.velocity_smoothing
                vmax = 0.5 * self._size_px(est.s)
                n = max(1, self.frames - self.good_frame)
                vx, vy = (est.x - self.good.x) / n, (est.y - self.good.y) / n
                self.vx = float(np.clip(a * self.vx + (1 - a) * vx, -vmax, vmax))
                self.vy = float(np.clip(a * self.vy + (1 - a) * vy, -vmax, vmax))
                self.rho_typ = 0.9 * self.rho_typ + 0.1 * rho
                self._update_background(f, est)
                if rho >= cfg.update_ratio * self.rho_typ:
                    self._update_template(f, est)
                self.good = est
                self.good_frame = self.frames
        if self.lost:
            self.vx *= 0.8
            self.vy *= 0.8
            height, width = self._frame_hw
            c = self.coast
            self.coast = _Estimate(
                min(max(c.x + self.vx, 0.0), width - 1.0),
                min(max(c.y + self.vy, 0.0), height - 1.0),
                c.s,
                c.a,
                c.rho,
            )
        self.est = est

    def _update_template(self, f: NDArray[np.uint8], est: _Estimate) -> None:
        cfg = self.config
        hw, hh = self._half_sizes(np.array([est.s]), np.array([est.a]))
        h = self.scorer.spatiogram(f, est.x, est.y, float(hw[0]), float(hh[0]))
        t = blend(self.template, h, cfg.update_rate, cfg.cov_floor)
        if cfg.anchor > 0:
            t = blend(t, self.template0, cfg.anchor, cfg.cov_floor)
        self.template = t
        self._ref_inv = inverse_covariances(t)
        self._update_prob()
        if cfg.edge_weight > 0:
            he = self._edge_spatiogram(f, est.x, est.y, float(hw[0]), float(hh[0]))
            te = blend(self.edge_template, he, cfg.update_rate, cfg.cov_floor)
            if cfg.anchor > 0:
                te = blend(te, self.edge_template0, cfg.anchor, cfg.cov_floor)
            self.edge_template = te
            self._edge_inv = inverse_covariances(te)
        # the re-detection scan's coarse template follows the same way
        hs = self.scan_scorer.spatiogram(f, est.x, est.y, float(hw[0]), float(hh[0]))
        ts = blend(self.scan_template, hs, cfg.update_rate, cfg.cov_floor)
        if cfg.anchor > 0:
            ts = blend(ts, self.scan_template0, cfg.anchor, cfg.cov_floor)
        self.scan_template = ts

    def _update_background(self, f: NDArray[np.uint8], est: _Estimate) -> None:
        a = self.config.background_rate
        if a <= 0:
            return
        hw, hh = self._half_sizes(np.array([est.s]), np.array([est.a]))
        ring = self.scorer.ring_histogram(f, est.x, est.y, float(hw[0]), float(hh[0]))
        self._background = (1 - a) * self._background + a * ring
        self._update_prob()

    def _update_prob(self) -> None:
        """Per bin, the probability that a pixel of that colour is the target's: the
        template's share against the surrounding ring's (both normalised histograms)."""
        obj = self.template[:, 0]
        self._prob = obj / (obj + self._background + 1e-3)

    def _redetect(self, f: NDArray[np.uint8], rho_pf: float) -> _Estimate | None:
        """While lost: has the filter found the target again, or does a scan of the whole
        frame find it? On a scan hit the particles restart at the found box."""
        cfg = self.config
        if rho_pf >= cfg.found_ratio * self.rho_typ:
            self.lost = False
            self.low_frames = 0
            return None
        height, width = self._frame_hw
        last = self.good
        xs_all: list[FloatArray] = []
        ys_all: list[FloatArray] = []
        ss_all: list[FloatArray] = []
        for ds in (-0.223, 0.0, 0.223):  # 0.8x, 1x, 1.25x
            s = last.s + ds
            w, h = self.w0 * math.exp(s + last.a), self.h0 * math.exp(s - last.a)
            if w > width or h > height:
                continue
            stride = max(2.0, 0.25 * min(w, h))
            nx = (width - w) / stride + 1
            ny = (height - h) / stride + 1
            per_scale = cfg.scan_candidates / 3
            if nx * ny > per_scale:
                stride *= math.sqrt(nx * ny / per_scale)
            xs = np.arange((w - 1) / 2.0, width - (w - 1) / 2.0, stride)
            ys = np.arange((h - 1) / 2.0, height - (h - 1) / 2.0, stride)
            if xs.size == 0 or ys.size == 0:
                continue
            gx, gy = np.meshgrid(xs, ys)
            xs_all.append(gx.ravel())
            ys_all.append(gy.ravel())
            ss_all.append(np.full(gx.size, s))
        if not xs_all:
            return None
        cxs, cys, css = np.concatenate(xs_all), np.concatenate(ys_all), np.concatenate(ss_all)
        cas = np.full(cxs.size, last.a)
        hw, hh = self._half_sizes(css, cas)
        coarse, _ = self.scan_scorer.scores(f, self.scan_template, cxs, cys, hw, hh)
        keep = np.argsort(coarse)[::-1][: cfg.scan_keep]
        fine, _ = self.scorer.scores(
            f, self.template, cxs[keep], cys[keep], hw[keep], hh[keep], self._ref_inv
        )
        i = int(np.argmax(fine))
        if not (fine[i] >= cfg.found_ratio * self.rho_typ and fine[i] > rho_pf):
            return None
        j = int(keep[i])
        found = _Estimate(float(cxs[j]), float(cys[j]), float(css[j]), last.a, float(fine[i]))
        n = cfg.particles
        size = self._size_px(found.s)
        self._p = _Particles(
            found.x + 0.05 * size * self._rng.standard_normal(n),
            found.y + 0.05 * size * self._rng.standard_normal(n),
            np.full(n, found.s),
            np.full(n, found.a),
        )
        self._clip(self._p)
        self.lost = False
        self.low_frames = 0
        self.vx = self.vy = 0.0
        return found
