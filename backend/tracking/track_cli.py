"""``vergence track``: follow one target through a folder of numbered frames.

``vergence track FRAMES_DIR --init X Y W H --out BOXES.csv [--particles N] [--seed S]``

FRAMES_DIR holds the frames as image files (.jpg, .jpeg, .png, .bmp, .tif, .tiff, .pgm,
.ppm, .webp) numbered in their names (``0001.jpg``, ``frame_12.png``: the last run of
digits in the name is the number); they are taken in numeric order and frame ``k`` is the
k-th of them (1-based), whatever the numbers themselves are. Other files are ignored. A
folder with no images but an ``img/`` subfolder that has them (the OTB layout) is read
from there. Colour and grey images are both accepted (all frames must have one size).

``--init X Y W H`` is the target's box in the first frame in 1-based pixels: X, Y is the
top-left pixel, W x H the size (the OTB convention: the box covers columns X .. X + W - 1).
BOXES.csv gets the header ``frame,x,y,w,h`` and one row per frame in the same convention;
row 1 is the given box. The tracker is paper 002's spatiogram / SKL particle filter
(``backend.tracking.particle_filter``); ``--particles`` (default 200) trades speed for
robustness, ``--seed`` fixes its random numbers (the same seed gives the same boxes).

Exit status: 0 done; 2 bad input (a missing or empty folder, a file that is not a readable
image, frames of different sizes, a box of non-positive size or mostly outside the first
frame, a bad option): the message names the file or argument, and no BOXES.csv is written
(an existing one is left as it was; the file is written atomically at the end); 1 the
tracker failed on readable input.
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.calibration.csvio import atomic_text_writer
from backend.errors import InputDataError, VergenceError

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")
OUTPUT_COLUMNS = ("frame", "x", "y", "w", "h")
MAX_PARTICLES = 100_000
MIN_INSIDE = 0.5  # at least this share of the initial box must lie inside the first frame


def _out(msg: str) -> None:
    sys.stdout.write(msg + "\n")


def _fail(msg: str) -> None:
    sys.stderr.write(f"error: {msg}\n")


def _note(msg: str) -> None:
    sys.stderr.write(f"note: {msg}\n")


def frame_number(path: Path) -> int | None:
    digits = re.findall(r"\d+", path.stem)
    return int(digits[-1]) if digits else None


def list_frames(frames_dir: str) -> list[Path]:
    """The image files of FRAMES_DIR in numeric order (see the module docstring)."""
    root = Path(frames_dir)
    if not root.exists():
        raise InputDataError(
            f"FRAMES_DIR {frames_dir}: does not exist. Give the folder that holds the frames"
        )
    if not root.is_dir():
        raise InputDataError(
            f"FRAMES_DIR {frames_dir}: is not a folder. Give the folder that holds the frames"
        )

    def images(d: Path) -> list[Path]:
        try:
            entries = list(d.iterdir())
        except OSError as exc:
            raise InputDataError(f"FRAMES_DIR {d}: cannot be listed ({exc.strerror})") from exc
        return [p for p in entries if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")]

    files = images(root)
    if not files and (root / "img").is_dir():
        files = images(root / "img")
        if files:
            _note(f"{frames_dir} has no images; reading its img/ folder")
    if not files:
        raise InputDataError(
            f"FRAMES_DIR {frames_dir}: has no image files ({', '.join(IMAGE_SUFFIXES)}). "
            "Give the folder that holds the numbered frames"
        )
    numbered: dict[int, Path] = {}
    for p in files:
        if p.is_dir():
            continue
        n = frame_number(p)
        if n is None:
            raise InputDataError(
                f"{p}: has no frame number in its name. Name the frames with numbers (0001.jpg, 0002.jpg, ...)"
            )
        if n in numbered:
            a, b = sorted((numbered[n].name, p.name))
            raise InputDataError(f"{p.parent}: {a} and {b} have the same frame number {n}. Keep one of them")
        numbered[n] = p
    if not numbered:
        raise InputDataError(f"FRAMES_DIR {frames_dir}: has no image files")
    return [numbered[k] for k in sorted(numbered)]


def read_frame(path: Path, grey: bool = False) -> NDArray[np.uint8]:
    import cv2

    flags = cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError as exc:
        raise InputDataError(f"{path}: cannot be read ({exc.strerror})") from exc
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise InputDataError(f"{path}: is not a readable image. Replace or remove the file")
    return np.asarray(img, dtype=np.uint8)


def check_box_size(box: tuple[float, float, float, float]) -> None:
    x, y, w, h = box
    if not all(math.isfinite(v) for v in box):
        raise InputDataError(f"--init {x:g} {y:g} {w:g} {h:g}: the numbers must be finite")
    if w <= 0 or h <= 0:
        raise InputDataError(f"--init: the box's width and height must be positive, not W={w:g} H={h:g}")


def check_box(box: tuple[float, float, float, float], width: int, height: int, first: Path) -> None:
    check_box_size(box)
    x, y, w, h = box
    # inclusive 1-based pixels: the box covers x .. x + w - 1, the image 1 .. width
    ix = max(0.0, min(x + w - 1, width) - max(x, 1.0) + 1)
    iy = max(0.0, min(y + h - 1, height) - max(y, 1.0) + 1)
    if ix * iy < MIN_INSIDE * w * h:
        raise InputDataError(
            f"--init {x:g} {y:g} {w:g} {h:g}: the box lies outside the first frame {first.name} "
            f"({width} x {height} px; pixels are 1-based, so X is in 1..{width} and Y in 1..{height}). "
            "Give the target's box in the first frame"
        )


def _fmt(v: float) -> str:
    text = f"{v:.2f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def run_track(
    frames_dir: str,
    init: tuple[float, float, float, float],
    out_path: str,
    *,
    particles: int = 200,
    seed: int = 0,
) -> dict[str, Any]:
    """Track, then write OUT atomically; returns a summary. Raises InputDataError on bad input."""
    from backend.tracking.particle_filter import SpatiogramTracker, TrackerConfig

    if not 1 <= particles <= MAX_PARTICLES:
        raise InputDataError(f"--particles {particles}: must be in 1..{MAX_PARTICLES}")
    check_box_size(init)
    out = Path(out_path)
    if out.is_dir():
        raise InputDataError(f"--out {out_path}: is a folder. Give a file name such as boxes.csv")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InputDataError(
            f"--out {out_path}: the folder {parent} does not exist. Create it or choose another path"
        )
    files = list_frames(frames_dir)
    first = read_frame(files[0])
    height, width = first.shape[:2]
    check_box(init, width, height, files[0])
    tracker = SpatiogramTracker(TrackerConfig(particles=particles, seed=seed))
    x, y, w, h = init
    tracker.init(first, (x - 1.0, y - 1.0, w, h))
    grey = tracker.bins.channels == 1
    rows: list[tuple[str, ...]] = [("1", _fmt(x), _fmt(y), _fmt(w), _fmt(h))]
    lost = 0
    t_track = 0.0
    for k, path in enumerate(files[1:], start=2):
        frame = read_frame(path, grey)
        if frame.shape[:2] != (height, width):
            raise InputDataError(
                f"{path}: is {frame.shape[1]} x {frame.shape[0]} px but {files[0].name} is {width} x {height}. "
                "All frames must have one size"
            )
        t0 = time.perf_counter()
        try:
            result = tracker.update(frame)
        except (ValueError, FloatingPointError) as exc:
            raise VergenceError(
                f"{path}: the tracker failed ({exc}); please report it with the frames"
            ) from exc
        t_track += time.perf_counter() - t0
        bx, by, bw, bh = result.box
        if not all(math.isfinite(v) for v in result.box):
            raise VergenceError(f"{path}: the tracker produced no box; please report it with the frames")
        rows.append((str(k), _fmt(bx + 1.0), _fmt(by + 1.0), _fmt(bw), _fmt(bh)))
        lost += int(result.lost)
    try:
        with atomic_text_writer(out_path) as fh:
            wr = csv.writer(fh, lineterminator="\n")
            wr.writerow(OUTPUT_COLUMNS)
            wr.writerows(rows)
    except OSError as exc:
        raise InputDataError(
            f"--out {out_path}: cannot be written ({exc.strerror}). Check the folder's permissions"
        ) from exc
    n_updates = len(files) - 1
    return {
        "frames": len(files),
        "size": (width, height),
        "grey": grey,
        "lost_frames": lost,
        "fps": n_updates / t_track if t_track > 0 else math.inf,
        "out": out_path,
        "dir": str(files[0].parent),
    }


def format_summary(s: dict[str, Any]) -> str:
    kind = "grey" if s["grey"] else "colour"
    fps = "n/a" if not math.isfinite(s["fps"]) else f"{s['fps']:.0f}"
    return (
        f"tracked {s['frames']} frames of {s['dir']} ({s['size'][0]} x {s['size'][1]} px, {kind}) "
        f"at {fps} frames/s (tracking only); target lost in {s['lost_frames']} -> {s['out']}"
    )


def _cmd_track(args: argparse.Namespace) -> int:
    try:
        summary = run_track(
            args.frames_dir, tuple(args.init), args.out, particles=args.particles, seed=args.seed
        )
    except InputDataError as exc:
        _fail(str(exc))
        return 2
    except VergenceError as exc:
        _fail(str(exc))
        return 1
    _out(format_summary(summary))
    return 0


_DESCRIPTION = """\
Follow one target through the numbered frames of FRAMES_DIR with paper 002's spatiogram /
symmetric-KL particle filter and write its box in every frame to BOXES.csv.

Frames: image files (.jpg, .png, .bmp, .tif, .pgm, .ppm, .webp) whose names carry a frame
number (0001.jpg, frame_12.png); they are taken in numeric order, frame k being the k-th.
Colour or grey, all of one size. A folder with an img/ subfolder (the OTB layout) works too.

Boxes: 1-based pixels, X Y the top-left pixel, W H the size (OTB convention). BOXES.csv
has the header frame,x,y,w,h and one row per frame; row 1 is the --init box."""

_EPILOG = """\
exit status: 0 done; 2 bad input (the message names the file or argument; no BOXES.csv
is written and an existing one is left as it was); 1 the tracker failed."""


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("frames_dir", metavar="FRAMES_DIR", help="the folder of numbered frames")
    p.add_argument(
        "--init",
        nargs=4,
        type=float,
        required=True,
        metavar=("X", "Y", "W", "H"),
        help="the target's box in the first frame (1-based pixels: top-left X Y, size W H)",
    )
    p.add_argument(
        "--out", required=True, metavar="BOXES.csv", help="where to write the boxes (frame,x,y,w,h)"
    )
    p.add_argument(
        "--particles", type=int, default=200, metavar="N", help="particles of the filter (default 200)"
    )
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    p.set_defaults(func=_cmd_track)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``track`` to the ``vergence`` command's subparsers."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "track",
        help="track a target through a folder of numbered frames (paper 002's spatiogram particle filter)",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(
        prog="vergence track",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_arguments(parser)
    args = parser.parse_args(argv)
    status: int = args.func(args)
    return status


if __name__ == "__main__":
    sys.exit(main())
