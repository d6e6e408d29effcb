"""Tracking benchmark: paper 002's spatiogram particle filter against OpenCV's trackers.

Placeholder while the pieces are written (synthetic sequences, OTB reader, metrics).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

Frame = NDArray[np.uint8]
BoxArray = NDArray[np.float64]  # (n, 4) x, y, w, h, 1-based pixels (OTB convention)


# ---- sequences ----------------------------------------------------------------------


@dataclass
class Sequence:
    name: str
    frames: list[Frame]
    truth: BoxArray  # 1-based x, y, w, h per frame (NaN rows: not annotated)
    attrs: str = ""


def _numbered(path: Path) -> int:
    digits = re.findall(r"\d+", path.stem)
    return int(digits[-1]) if digits else -1


def load_otb(folder: str | Path, limit: int | None = None) -> Sequence:
    """An OTB sequence folder: ``img/*.jpg`` and ``groundtruth_rect.txt`` (x y w h, 1-based,
    separated by tabs, commas or spaces)."""
    root = Path(folder)
    img_dir = root / "img" if (root / "img").is_dir() else root
    files = sorted(
        (p for p in img_dir.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".bmp")), key=_numbered
    )
    if limit:
        files = files[:limit]
    frames = []
    for p in files:
        im = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if im is None:
            raise OSError(f"{p}: cannot be read as an image")
        frames.append(im)
    rows = []
    for line in (root / "groundtruth_rect.txt").read_text().splitlines():
        cells = [c for c in re.split(r"[\s,;]+", line.strip()) if c]
        if len(cells) >= 4:
            rows.append([float(c) for c in cells[:4]])
    truth = np.full((len(frames), 4), np.nan)
    m = min(len(rows), len(frames))
    truth[:m] = np.asarray(rows[:m])
    attrs_file = root / "attrs.txt"
    attrs = attrs_file.read_text().strip() if attrs_file.exists() else ""
    return Sequence(root.name, frames, truth, attrs)


def _smooth_noise(
    rng: np.random.Generator, h: int, w: int, cell: int, channels: int = 3
) -> NDArray[np.float32]:
    small = rng.random((max(2, h // cell), max(2, w // cell), channels)).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC).reshape(h, w, channels)


def _texture(rng: np.random.Generator, h: int, w: int) -> NDArray[np.float32]:
    """A muted background, values in [0, 255]: multi-scale luminance noise, a faint colour
    cast that varies across the frame, and a few flat muted rectangles (walls, road
    markings, signs) with edges."""
    lum = (
        0.5 * _smooth_noise(rng, h, w, 40, 1)
        + 0.3 * _smooth_noise(rng, h, w, 12, 1)
        + 0.2 * _smooth_noise(rng, h, w, 4, 1)
    )
    lum = (lum - lum.min()) / (lum.max() - lum.min() + 1e-6)
    cast = _smooth_noise(rng, h, w, 80) - 0.5
    img = 255.0 * (0.15 + 0.7 * lum) * (1.0 + 0.6 * cast)
    for _ in range(int(rng.integers(3, 8))):
        rw, rh = int(rng.uniform(0.1, 0.4) * w), int(rng.uniform(0.05, 0.3) * h)
        x0, y0 = int(rng.uniform(0, w - rw)), int(rng.uniform(0, h - rh))
        grey = rng.uniform(30, 220)
        tint = rng.uniform(-25, 25, 3)
        img[y0 : y0 + rh, x0 : x0 + rw] = 0.3 * img[y0 : y0 + rh, x0 : x0 + rw] + 0.7 * (grey + tint)
    return np.clip(img, 0, 255).astype(np.float32)


SYNTHETIC_KINDS = (
    "plain",
    "scale",
    "occlusion",
    "illumination",
    "fast",
    "distractor",
    "gray",
    "dim",
    "deform",
)


def make_sequence(
    kind: str = "plain",
    seed: int = 0,
    n_frames: int = 80,
    size: tuple[int, int] = (320, 240),
    obj: tuple[int, int] = (28, 40),
) -> Sequence:
    """A synthetic sequence with a known box per frame.

    A two-coloured textured target (a top and a bottom part of random hues, an ellipse)
    moves on a smooth path over a textured colour background with sensor noise. ``kind``:
    "plain" (smooth motion), "scale" (the target grows to 1.6x then shrinks to 0.8x),
    "occlusion" (a background-textured panel hides the target fully for about a tenth of
    the frames, in the middle), "illumination" (the light dims to 60 % and back while a soft shadow edge, half as bright, sweeps across the frame), "fast"
    (steps of up to 0.6 of the target's size per frame), "distractor" (a second target with
    the same colours wanders elsewhere) and "gray" (single-channel frames, with scale
    change), "dim" (a dull, dark scene: background and target of one faint tint, the target
    darker than its surroundings and textured, as a pedestrian in shadow) and "deform" (the
    target bends, changes its aspect ratio by up to 25 % and its colours drift). Every
    target is a little non-rigid: the boundary between its parts moves and a limb of a
    third colour swings. Boxes are 1-based ``x, y, w, h`` of the drawn target (ellipse's bounding box).
    """
    if kind not in SYNTHETIC_KINDS:
        raise ValueError(f"kind must be one of {SYNTHETIC_KINDS}")
    rng = np.random.default_rng(seed)
    width, height = size
    bg = _texture(rng, height, width)
    hue = rng.uniform(0, 180, 2)
    if abs(hue[0] - hue[1]) < 30:
        hue[1] = (hue[0] + 90) % 180
    sat = rng.uniform(60, 220, 2)
    val = rng.uniform(60, 240, 2)
    if kind == "dim":
        tint = rng.uniform(0, 180)
        bg_hsv = np.dstack(
            [np.full_like(bg[:, :, 0], tint), 30 + 40 * bg[:, :, 1] / 255, 60 + 50 * bg[:, :, 0] / 255]
        )
        bg = cv2.cvtColor(bg_hsv.astype(np.uint8), cv2.COLOR_HSV2BGR).astype(np.float32)
        hue[:] = tint + rng.uniform(-8, 8, 2)
        sat = rng.uniform(30, 70, 2)
        val = np.array([rng.uniform(25, 45), rng.uniform(45, 70)])
    parts = []
    for i in range(2):
        hsv = np.array([[[hue[i], sat[i], val[i]]]], dtype=np.uint8)
        parts.append(cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32))
    ow, oh = obj
    t = np.arange(n_frames) / max(n_frames - 1, 1)
    # path: smooth sums of sines, keeping the target in the frame
    ph = rng.uniform(0, 2 * np.pi, 4)
    ax, ay = 0.32 * width, 0.28 * height
    cx = width / 2 + ax * (
        0.7 * np.sin(2 * np.pi * 0.8 * t + ph[0]) + 0.3 * np.sin(2 * np.pi * 1.7 * t + ph[1])
    )
    cy = height / 2 + ay * (
        0.7 * np.sin(2 * np.pi * 0.6 * t + ph[2]) + 0.3 * np.sin(2 * np.pi * 1.3 * t + ph[3])
    )
    scale = np.ones(n_frames)
    if kind in ("scale", "gray"):
        scale = np.interp(t, [0, 0.45, 1.0], [1.0, 1.6, 0.8])
    if kind == "fast":
        steps = rng.uniform(-0.6, 0.6, (n_frames, 2)) * np.array([ow, oh])
        steps[0] = 0
        cx = np.cumsum(steps[:, 0]) + width / 2
        cy = np.cumsum(steps[:, 1]) + height / 2
        # reflect into the frame
        for arr, lim, half in ((cx, width, ow), (cy, height, oh)):
            lo, hi = half, lim - half
            span = hi - lo
            r = np.mod(arr - lo, 2 * span)
            arr[:] = lo + np.where(r > span, 2 * span - r, r)
    light = np.ones(n_frames)
    shadow_x = None
    if kind == "illumination":
        light = np.interp(t, [0, 0.3, 0.6, 1.0], [1.0, 0.6, 0.6, 1.0])
        shadow_x = np.interp(t, [0, 1], [-0.3 * width, 1.3 * width])
    occ = None
    if kind == "occlusion":
        i0 = int(0.45 * n_frames)
        occ = (i0, i0 + max(3, n_frames // 10))
    other = None
    if kind == "distractor":
        other = (width - cx[::-1] * 0.8, height - cy[::-1] * 0.8)
    grain = rng.random((int(oh * 2), int(ow * 2))).astype(np.float32)
    frames: list[Frame] = []
    truth = np.zeros((n_frames, 4))
    occluder_tex = _texture(rng, height, width)

    # every target is a little non-rigid (its parts' boundary and a limb swing, its
    # shape breathes); "deform" much more so, with the colours drifting too
    wobble = 1.0 if kind == "deform" else 0.3
    limb_colour = 0.5 * (parts[0] + parts[1])[::-1].copy()
    drift = rng.uniform(-1, 1, 3).astype(np.float32) * (40.0 if kind == "deform" else 0.0)

    def draw(
        img: NDArray[np.float32], x0: float, y0: float, s: float, phase: float, fade: float
    ) -> tuple[int, int, int, int]:
        aspect = 1.0 + 0.25 * wobble * math.sin(0.7 * phase)
        w = max(4, int(round(ow * s * aspect)))
        h = max(4, int(round(oh * s / aspect)))
        left = int(round(x0 - w / 2))
        top = int(round(y0 - h / 2))
        yy, xx = np.mgrid[0:h, 0:w]
        un = (xx + 0.5 - w / 2) / (w / 2)
        vn = (yy + 0.5 - h / 2) / (h / 2)
        inside = un**2 + vn**2 <= 1.0
        split = h * (0.45 + 0.15 * wobble * math.sin(phase))
        colour = np.where((yy < split)[:, :, None], parts[0] + fade * drift, parts[1] - fade * drift)
        angle = 0.6 * wobble * math.sin(1.3 * phase)
        limb = (np.abs(un * math.cos(angle) - (vn - 0.3) * math.sin(angle) - 0.35) < 0.18) & (vn > -0.2)
        colour = np.where(limb[:, :, None], limb_colour, colour)
        g = cv2.resize(grain, (w, h))[:, :, None]
        patch = colour * (0.75 + 0.5 * g)
        x_a, y_a = max(left, 0), max(top, 0)
        x_b, y_b = min(left + w, width), min(top + h, height)
        if x_b > x_a and y_b > y_a:
            sub = inside[y_a - top : y_b - top, x_a - left : x_b - left]
            region = img[y_a:y_b, x_a:x_b]
            region[sub] = patch[y_a - top : y_b - top, x_a - left : x_b - left][sub]
        return left, top, w, h

    for i in range(n_frames):
        img = bg.copy()
        if other is not None:
            draw(img, float(other[0][i]), float(other[1][i]), 1.0, 0.4 * i + 1.0, 0.0)
        left, top, w, h = draw(img, float(cx[i]), float(cy[i]), float(scale[i]), 0.4 * i, float(t[i]))
        truth[i] = (left + 1, top + 1, w, h)
        if occ is not None and occ[0] <= i < occ[1]:
            pw, phh = int(w * 2.2), int(h * 1.8)
            x0 = int(np.clip(cx[i] - pw / 2, 0, width - pw))
            y0 = int(np.clip(cy[i] - phh / 2, 0, height - phh))
            img[y0 : y0 + phh, x0 : x0 + pw] = occluder_tex[y0 : y0 + phh, x0 : x0 + pw]
        gain = np.float32(light[i])
        if shadow_x is not None:
            # a soft shadow edge sweeping across the frame: half the light on its left
            xs = np.arange(width, dtype=np.float32)
            edge = 1.0 / (1.0 + np.exp(-(xs - shadow_x[i]) / (0.05 * width)))
            gain = gain * (0.5 + 0.5 * edge)[None, :, None]
        img = img * gain + rng.normal(0, 4.0, img.shape).astype(np.float32)
        frame = np.clip(img, 0, 255).astype(np.uint8)
        if kind == "gray":
            frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        frames.append(frame)
    return Sequence(f"synthetic-{kind}-{seed}", frames, truth, kind)


# ---- metrics (OTB one-pass evaluation) -----------------------------------------------


def iou(a: BoxArray, b: BoxArray) -> NDArray[np.float64]:
    """IoU of 1-based boxes with inclusive pixels (right = x + w - 1), row by row."""
    ax2, ay2 = a[:, 0] + a[:, 2] - 1, a[:, 1] + a[:, 3] - 1
    bx2, by2 = b[:, 0] + b[:, 2] - 1, b[:, 1] + b[:, 3] - 1
    iw = np.minimum(ax2, bx2) - np.maximum(a[:, 0], b[:, 0]) + 1
    ih = np.minimum(ay2, by2) - np.maximum(a[:, 1], b[:, 1]) + 1
    inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    out: NDArray[np.float64] = np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)
    return out


def centre_error(a: BoxArray, b: BoxArray) -> NDArray[np.float64]:
    ca = a[:, :2] + (a[:, 2:] - 1) / 2
    cb = b[:, :2] + (b[:, 2:] - 1) / 2
    out: NDArray[np.float64] = np.hypot(*(ca - cb).T)
    return out


@dataclass
class Score:
    success: float  # share of frames with IoU >= 0.5
    precision: float  # share of frames with centre error <= 20 px
    auc: float  # area under the success curve (mean over IoU thresholds 0..1)
    frames: int


def score(boxes: BoxArray, truth: BoxArray) -> Score:
    ok = np.all(np.isfinite(truth), axis=1) & (truth[:, 2] > 0) & (truth[:, 3] > 0)
    b = np.nan_to_num(boxes[ok], nan=0.0)
    t = truth[ok]
    ov = iou(b, t)
    ce = centre_error(b, t)
    ce[~np.isfinite(ce)] = np.inf
    thresholds = np.linspace(0, 1, 21)
    auc = float(np.mean([np.mean(ov > th) for th in thresholds]))
    return Score(float(np.mean(ov >= 0.5)), float(np.mean(ce <= 20)), auc, int(ok.sum()))


_ = math
