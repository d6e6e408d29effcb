"""Tracking benchmark: paper 002's spatiogram / SKL particle filter against OpenCV's trackers.

One command::

    .venv/bin/python -m benchmarks.bench_tracking ../shared/data/otb_dev/Crossing [MORE_SEQ_DIRS ...]

Without folders it uses every sequence in ``../shared/data/otb_dev`` (beside the repository)
if that exists. Each folder is an OTB sequence (``img/0001.jpg ...`` and ``groundtruth_rect.txt``, ``x y w
h`` per frame, 1-based). Scored as the OTB benchmark's one-pass evaluation (the data's
README): IoU with inclusive pixels, success rate = share of frames with IoU >= 0.5,
precision = share with centre error <= 20 px, frame 1 counted as the ground truth; the
area under the success curve (AUC, thresholds 0, 0.05, ..., 1) is printed too. Frames per
second count the trackers' update calls only (frames are decoded beforehand), on one core
(the process is pinned to one CPU; OpenCV, BLAS and numba use one thread).

In the same run: our tracker (``--seeds`` random seeds, default 5: mean and range; seed 0
is what ``vergence track`` gives), OpenCV's MIL (``cv2.TrackerMIL_create`` from
opencv-python-headless, the project's own OpenCV) and, from the contrib build, CSRT and
KCF. ``opencv-contrib-python-headless`` cannot share a virtual environment with
``opencv-python-headless`` (both install the ``cv2`` module), so the benchmark makes its
own venv (default ``~/.cache/vergence/bench-contrib-venv``, ``--contrib-venv`` to move it;
it holds numpy and opencv-contrib-python-headless only, from the package index, made
once and reused) and runs a small runner script there that reads the same frames and
prints boxes and timings as JSON. If the venv cannot be made (offline) or ``--no-contrib``
is given, the table says CSRT and KCF were not available.

Held-out check, ``--synthetic N`` (default 3, 0 to skip): N seeds of each kind of
``make_sequence`` (9 kinds: plain, scale, occlusion, illumination, fast, distractor, gray,
dim, deform; 100 frames at 320 x 240), scored the same way for every tracker.

Robustness of ours per sequence (``--no-robustness`` to skip): OTB's SRE (the first box
shifted by 10 % in 8 directions and scaled 0.8, 0.9, 1.1, 1.2) and TRE (starts at 0, 1/5
.. 4/5 of the sequence), and the sequence played backwards from its last box.

Speed, always printed: our tracker's update time with ``--particles`` (default 200) at
320 x 240 and at 640 x 480 (synthetic frames, the target a tenth of the frame wide), mean
and 95th percentile, one core.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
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
        frames.append(np.asarray(im, dtype=np.uint8))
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
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.asarray(big, dtype=np.float32).reshape(h, w, channels)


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
        frame: Frame = np.clip(img, 0, 255).astype(np.uint8)
        if kind == "gray":
            frame = np.asarray(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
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


# ---- trackers ----------------------------------------------------------------------

PUBLISHED_SUCCESS = {
    # OTB one-pass success rate at IoU >= 0.5 (../shared/data/README.md)
    "Crossing": {"MIL": 0.983, "Struck": 0.942, "MEEM": 0.958, "CPF": 0.550, "KMS": 0.517, "CSK": 0.317},
}


@dataclass
class Run:
    tracker: str
    boxes: BoxArray  # 1-based
    fps: float
    note: str = ""


def run_ours(seq: Sequence, particles: int = 200, seed: int = 0) -> Run:
    from backend.tracking.particle_filter import SpatiogramTracker, TrackerConfig

    tr = SpatiogramTracker(TrackerConfig(particles=particles, seed=seed))
    x, y, w, h = seq.truth[0]
    tr.init(seq.frames[0], (x - 1, y - 1, w, h))
    boxes = [seq.truth[0].copy()]
    elapsed = 0.0
    for f in seq.frames[1:]:
        t0 = time.perf_counter()
        r = tr.update(f)
        elapsed += time.perf_counter() - t0
        boxes.append(np.array([r.box[0] + 1, r.box[1] + 1, r.box[2], r.box[3]]))
    n = len(seq.frames) - 1
    return Run("ours (spatiogram PF)", np.array(boxes), n / elapsed if elapsed > 0 else math.inf)


def _opencv_box(b: NDArray[np.float64]) -> tuple[int, int, int, int]:
    """A 1-based OTB box as OpenCV's 0-based integer rectangle."""
    return (int(round(b[0] - 1)), int(round(b[1] - 1)), max(1, int(round(b[2]))), max(1, int(round(b[3]))))


def _mil() -> object:
    factory = getattr(cv2, "TrackerMIL_create")  # noqa: B009 (not in the stubs)
    return factory()


def run_opencv(seq: Sequence, name: str, factory: Callable[[], object]) -> Run:
    tr: object = factory()
    boxes = [seq.truth[0].copy()]
    frames = [f if f.ndim == 3 else cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in seq.frames]
    tr.init(frames[0], _opencv_box(seq.truth[0]))  # type: ignore[attr-defined]
    last = seq.truth[0].copy()
    elapsed = 0.0
    for f in frames[1:]:
        t0 = time.perf_counter()
        ok, b = tr.update(f)  # type: ignore[attr-defined]
        elapsed += time.perf_counter() - t0
        if ok:
            last = np.array([b[0] + 1, b[1] + 1, b[2], b[3]], dtype=np.float64)
        boxes.append(last.copy())
    n = len(frames) - 1
    return Run(name, np.array(boxes), n / elapsed if elapsed > 0 else math.inf)


_CONTRIB_RUNNER = r"""
import json, sys, time
import cv2
cv2.setNumThreads(1)
spec = json.load(sys.stdin)
out = {"version": cv2.__version__, "runs": {}}
for seq in spec["sequences"]:
    frames = [cv2.imread(p, cv2.IMREAD_COLOR) for p in seq["files"]]
    res = {}
    for name in spec["trackers"]:
        make = getattr(cv2, "Tracker%s_create" % name, None) or getattr(cv2.legacy, "Tracker%s_create" % name)
        tr = make()
        tr.init(frames[0], tuple(seq["init"]))
        last = list(seq["init"])
        boxes = [last]
        elapsed = 0.0
        for f in frames[1:]:
            t0 = time.perf_counter()
            ok, b = tr.update(f)
            elapsed += time.perf_counter() - t0
            if ok:
                last = [float(v) for v in b]
            boxes.append(last)
        res[name] = {"boxes": boxes, "fps": (len(frames) - 1) / elapsed if elapsed > 0 else None}
    out["runs"][seq["name"]] = res
json.dump(out, sys.stdout)
"""

CONTRIB_TRACKERS = ("CSRT", "KCF")


def contrib_python(venv: Path) -> tuple[Path | None, str]:
    """The contrib venv's python (made if missing), or None and why not."""
    py = venv / "bin" / "python"
    check = [
        str(py),
        "-c",
        "import cv2; cv2.TrackerCSRT_create(); cv2.TrackerKCF_create(); print(cv2.__version__)",
    ]
    if py.exists() and subprocess.run(check, capture_output=True).returncode == 0:
        return py, ""
    try:
        venv.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, "-m", "venv", "--clear", str(venv)], check=True, capture_output=True)
        subprocess.run(
            [str(py), "-m", "pip", "install", "-q", "numpy", "opencv-contrib-python-headless"],
            check=True,
            capture_output=True,
            timeout=600,
        )
    except (OSError, subprocess.SubprocessError) as exc:
        detail = getattr(exc, "stderr", b"") or b""
        return (
            None,
            f"could not make the contrib venv at {venv}: {exc} {detail.decode(errors='replace')[-300:]}",
        )
    if subprocess.run(check, capture_output=True).returncode != 0:
        return None, f"the contrib venv at {venv} has no CSRT/KCF"
    return py, ""


def run_contrib(py: Path, seqs: list[Sequence], workdir: Path) -> tuple[dict[str, list[Run]], str]:
    """CSRT and KCF on every sequence, in the contrib venv (frames written as PNG)."""
    spec: dict[str, object] = {"trackers": list(CONTRIB_TRACKERS), "sequences": []}
    seq_specs: list[dict[str, object]] = []
    for k, seq in enumerate(seqs):
        d = workdir / f"seq{k:03d}"
        d.mkdir(parents=True, exist_ok=True)
        files = []
        for i, f in enumerate(seq.frames):
            p = d / f"{i + 1:05d}.png"
            cv2.imwrite(str(p), f)
            files.append(str(p))
        seq_specs.append({"name": f"{k}", "files": files, "init": list(_opencv_box(seq.truth[0]))})
    spec["sequences"] = seq_specs
    proc = subprocess.run(
        [str(py), "-c", _CONTRIB_RUNNER], input=json.dumps(spec), capture_output=True, text=True
    )
    if proc.returncode != 0:
        return {}, f"the contrib runner failed: {proc.stderr[-400:]}"
    result = json.loads(proc.stdout)
    runs: dict[str, list[Run]] = {}
    for k, seq in enumerate(seqs):
        lst = []
        for name in CONTRIB_TRACKERS:
            r = result["runs"][f"{k}"][name]
            b = np.array(r["boxes"], dtype=np.float64)
            b[:, :2] += 1.0
            b[0] = seq.truth[0]
            lst.append(Run(name, b, float(r["fps"] or math.inf)))
        runs[seq.name] = lst
    return runs, f"opencv-contrib-python-headless {result['version']}"


# ---- reporting ---------------------------------------------------------------------


@dataclass
class Row:
    tracker: str
    scores: list[Score] = field(default_factory=list)
    fps: list[float] = field(default_factory=list)


def _fmt_row(row: Row, published: float | None = None) -> str:
    succ = np.array([s.success for s in row.scores])
    prec = np.array([s.precision for s in row.scores])
    auc = np.array([s.auc for s in row.scores])
    fps = float(np.mean(row.fps))

    def cell(a: NDArray[np.float64]) -> str:
        if a.size > 1 and np.ptp(a) > 0:
            return f"{a.mean():.3f} ({a.min():.3f}-{a.max():.3f})"
        return f"{a.mean():.3f}"

    pub = f"{published:.3f}" if published is not None else ""
    return f"| {row.tracker} | {cell(succ)} | {cell(prec)} | {cell(auc)} | {fps:,.0f} | {pub} |"


_TABLE_HEAD = (
    "| tracker | success (IoU >= 0.5) | precision (<= 20 px) | AUC | frames/s | published success |\n"
    "|---|---|---|---|---|---|"
)


def _perturbed(box: NDArray[np.float64], dx: float, dy: float, scale: float) -> NDArray[np.float64]:
    """OTB's SRE: the box shifted by ``dx, dy`` of its size, or scaled about its centre."""
    x, y, w, h = box
    w2, h2 = w * scale, h * scale
    return np.array([x + (w - w2) / 2 + dx * w, y + (h - h2) / 2 + dy * h, w2, h2])


def robustness(seq: Sequence, particles: int) -> str:
    """OTB's spatial (SRE: 8 shifts of 10 %, 4 scales 0.8-1.2 of the first box) and temporal
    (TRE: starts at 0, 1/5 .. 4/5 of the sequence) robustness, and the sequence played
    backwards from its last box; success rates and AUC averaged over the runs."""
    sre = []
    shifts = [(dx, dy) for dx in (-0.1, 0.0, 0.1) for dy in (-0.1, 0.0, 0.1) if (dx, dy) != (0.0, 0.0)]
    for dx, dy in shifts:
        sre.append(_run_from(seq, _perturbed(seq.truth[0], dx, dy, 1.0), particles))
    for sc in (0.8, 0.9, 1.1, 1.2):
        sre.append(_run_from(seq, _perturbed(seq.truth[0], 0.0, 0.0, sc), particles))
    n = len(seq.frames)
    tre = [
        _run_from(Sequence(seq.name, seq.frames[k:], seq.truth[k:]), None, particles)
        for k in (0, n // 5, 2 * n // 5, 3 * n // 5, 4 * n // 5)
    ]
    back = _run_from(Sequence(seq.name, seq.frames[::-1], seq.truth[::-1]), None, particles)

    def fmt(runs: list[Score]) -> str:
        return f"{np.mean([r.success for r in runs]):.3f} / {np.mean([r.auc for r in runs]):.3f}"

    return f"SRE (12 runs) {fmt(sre)}; TRE (5 starts) {fmt(tre)}; backwards {fmt([back])}"


def _run_from(seq: Sequence, init: NDArray[np.float64] | None, particles: int) -> Score:
    """Our tracker started on ``init`` (1-based; default the first true box), scored
    against the truth (frame 1 counted as the truth, as in OPE)."""
    if init is not None:
        truth0 = seq.truth.copy()
        started = Sequence(seq.name, seq.frames, truth0.copy())
        started.truth[0] = init
        r = run_ours(started, particles, 0)
        boxes = r.boxes.copy()
        boxes[0] = truth0[0]
        return score(boxes, truth0)
    return score(run_ours(seq, particles, 0).boxes, seq.truth)


def _pin_one_core() -> str:
    cv2.setNumThreads(1)
    try:
        import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):
        pass
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:
        pass
    if hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
        return f"pinned to CPU {cpus[-1]} of {len(cpus)}"
    return "not pinned (no sched_setaffinity)"


def _load() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "uptime not available"


def speed(particles: int, n_frames: int = 200) -> list[str]:
    from backend.tracking.particle_filter import SpatiogramTracker, TrackerConfig

    lines = []
    for size, obj in (((320, 240), (32, 44)), ((640, 480), (64, 88))):
        seq = make_sequence("plain", seed=1, n_frames=n_frames, size=size, obj=obj)
        tr = SpatiogramTracker(TrackerConfig(particles=particles))
        x, y, w, h = seq.truth[0]
        tr.init(seq.frames[0], (x - 1, y - 1, w, h))
        tr.update(seq.frames[1])  # compiled kernels warm
        times = []
        for f in seq.frames[2:]:
            t0 = time.perf_counter()
            tr.update(f)
            times.append(time.perf_counter() - t0)
        ms = np.array(times) * 1e3
        lines.append(
            f"| {size[0]} x {size[1]} | {particles} | {ms.mean():.2f} | {np.percentile(ms, 95):.2f} | "
            f"{1e3 / ms.mean():,.0f} |"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sequences", nargs="*", help="OTB sequence folders (img/ and groundtruth_rect.txt)")
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--seeds", type=int, default=5, help="seeds of our tracker per sequence (default 5)")
    ap.add_argument("--synthetic", type=int, default=3, help="seeds per synthetic kind (default 3; 0: none)")
    ap.add_argument("--no-contrib", action="store_true", help="skip CSRT and KCF (no contrib venv)")
    ap.add_argument(
        "--no-robustness",
        dest="robustness",
        action="store_false",
        help="skip our SRE / TRE runs per sequence",
    )
    ap.add_argument(
        "--contrib-venv",
        default=str(Path.home() / ".cache" / "vergence" / "bench-contrib-venv"),
        help="where the opencv-contrib venv lives (made if missing)",
    )
    args = ap.parse_args(argv)
    pinned = _pin_one_core()
    print("# Tracking benchmark (paper 002's spatiogram / SKL particle filter)\n")
    print(
        f"command: {' '.join([Path(sys.executable).name, '-m', 'benchmarks.bench_tracking', *sys.argv[1:]])}"
    )
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, {pinned}; load: {_load()}")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, opencv-python-headless {cv2.__version__}"
    )

    paths = list(args.sequences)
    if not paths:
        default = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "otb_dev"
        if default.is_dir():
            paths = sorted(str(p) for p in default.iterdir() if (p / "groundtruth_rect.txt").exists())
            print(f"no sequence folders given: using {default} ({len(paths)} sequences)")
    seqs = [load_otb(p) for p in paths]
    synth = [
        make_sequence(kind, seed=1000 + s, n_frames=100)
        for kind in SYNTHETIC_KINDS
        for s in range(max(0, args.synthetic))
    ]
    contrib: dict[str, list[Run]] = {}
    contrib_note = "CSRT and KCF: not run (--no-contrib)"
    if not args.no_contrib and (seqs or synth):
        py, why = contrib_python(Path(args.contrib_venv))
        if py is None:
            contrib_note = f"CSRT and KCF: not available ({why})"
        else:
            with tempfile.TemporaryDirectory(prefix="bench-tracking-") as tmp:
                contrib, msg = run_contrib(py, seqs + synth, Path(tmp))
            contrib_note = f"CSRT and KCF: {msg}" if contrib else f"CSRT and KCF: not available ({msg})"
    print(contrib_note)

    for seq in seqs:
        h, w = seq.frames[0].shape[:2]
        print(f"\n## {seq.name} ({len(seq.frames)} frames, {w} x {h}; {seq.attrs or 'no attributes'})\n")
        print(_TABLE_HEAD)
        published = PUBLISHED_SUCCESS.get(seq.name, {})
        ours = Row(f"ours, {args.particles} particles, {args.seeds} seeds")
        seed0: Score | None = None
        for sd in range(max(1, args.seeds)):
            r = run_ours(seq, args.particles, sd)
            sc = score(r.boxes, seq.truth)
            seed0 = seed0 or sc
            ours.scores.append(sc)
            ours.fps.append(r.fps)
        print(_fmt_row(ours))
        if seed0 is not None:
            print(_fmt_row(Row("ours, seed 0 (= vergence track)", [seed0], ours.fps[:1])))
        mil = run_opencv(seq, "MIL", _mil)
        print(_fmt_row(Row("OpenCV MIL", [score(mil.boxes, seq.truth)], [mil.fps]), published.get("MIL")))
        for r in contrib.get(seq.name, []):
            print(_fmt_row(Row(f"OpenCV {r.tracker}", [score(r.boxes, seq.truth)], [r.fps])))
        for name in ("CPF", "KMS", "CSK", "Struck", "MEEM"):
            if name in published:
                print(f"| {name} (published) | | | | | {published[name]:.3f} |")
        if args.robustness:
            print(f"\nrobustness of ours (seed 0; success / AUC): {robustness(seq, args.particles)}")

    if synth:
        print(
            f"\n## Synthetic held-out set ({args.synthetic} seeds x {len(SYNTHETIC_KINDS)} kinds, 100 frames, 320 x 240)\n"
        )
        names = ["ours", "MIL", *([t for t in CONTRIB_TRACKERS] if contrib else [])]
        per: dict[str, dict[str, list[Score]]] = {n: {} for n in names}
        fps: dict[str, list[float]] = {n: [] for n in names}
        for seq in synth:
            runs = [run_ours(seq, args.particles, 0), run_opencv(seq, "MIL", _mil)]
            runs += contrib.get(seq.name, [])
            for n, r in zip(names, runs, strict=True):
                per[n].setdefault(seq.attrs, []).append(score(r.boxes, seq.truth))
                fps[n].append(r.fps)
        print("success rate (IoU >= 0.5) per kind, mean over seeds; the last columns over all sequences\n")
        print("| tracker | " + " | ".join(SYNTHETIC_KINDS) + " | success | precision | AUC | frames/s |")
        print("|---" * (len(SYNTHETIC_KINDS) + 5) + "|")
        for n in names:
            cells = [f"{np.mean([s.success for s in per[n][k]]):.2f}" for k in SYNTHETIC_KINDS]
            every = [s for k in SYNTHETIC_KINDS for s in per[n][k]]
            print(
                f"| {n} | " + " | ".join(cells) + f" | {np.mean([s.success for s in every]):.3f} | "
                f"{np.mean([s.precision for s in every]):.3f} | {np.mean([s.auc for s in every]):.3f} | "
                f"{np.mean(fps[n]):,.0f} |"
            )

    print(f"\n## Speed of our tracker, one core ({args.particles} particles; update only)\n")
    print("| frame | particles | mean ms/frame | p95 ms | frames/s |\n|---|---|---|---|---|")
    for line in speed(args.particles):
        print(line)
    print(f"\nload after: {_load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
