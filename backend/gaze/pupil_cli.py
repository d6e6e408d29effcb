"""``vergence pupil``: the pupil detector on image files.

``vergence pupil IMAGE... --out OUT.csv [--threshold T] [--roi X Y W H] [--min-diameter F]
[--max-diameter F]``

Each IMAGE (any format OpenCV reads: .png, .jpg, .bmp, .tif, .pgm...; grey or colour) gets one
row in OUT.csv, in the order given, under the header
``image,x_px,y_px,major_px,minor_px,angle_deg,confidence,cr_x_px,cr_y_px``: ``image`` is the
path exactly as given; x, y the pupil's centre in 0-based pixels (the top-left pixel's centre is
0, 0); major and minor the fitted ellipse's full axis lengths in pixels; angle the major axis's
direction in degrees from +x towards +y (down), in [0, 180); confidence the detector's own score
in [0, 1]; cr_x_px, cr_y_px the centre of the glint nearest the pupil (the corneal reflection of
the camera's IR LED, issue 14) in the same pixels, empty where none was found. Where no pupil
was found (a closed eye, no dark ellipse) the row has the image and eight empty cells.

The detector is ``backend.gaze.pupil.detect_pupil`` (paper 000's threshold / morphology /
connected components / shape filter / least-squares ellipse, made to hold up on other
cameras' images). ``--threshold`` fixes the grey level below which a pixel is pupil (default:
automatic, from each image's dark end); ``--roi`` limits the search to a rectangle in
0-based pixels (top-left X Y, size W H).

Exit status: 0 done; 2 bad input (a missing or unreadable image, a bad option): the message
names the file or option and OUT.csv is not written (an existing one is left as it was; the
file is written atomically once every image is read).
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.calibration.csvio import atomic_text_writer
from backend.errors import InputDataError

log = logging.getLogger(__name__)

OUTPUT_COLUMNS = (
    "image",
    "x_px",
    "y_px",
    "major_px",
    "minor_px",
    "angle_deg",
    "confidence",
    "cr_x_px",
    "cr_y_px",
)


def _fail(msg: str) -> None:
    sys.stderr.write(f"error: {msg}\n")


def read_image(path: str) -> NDArray[np.uint8]:
    """A grey uint8 image; InputDataError naming the file when it is missing or unreadable."""
    import cv2

    p = Path(path)
    if not p.exists():
        raise InputDataError(f"{path}: does not exist. Check the path")
    if p.is_dir():
        raise InputDataError(
            f"{path}: is a folder, not an image. Give image files (a shell glob such as dir/*.png)"
        )
    try:
        data = np.fromfile(str(p), dtype=np.uint8)
    except OSError as exc:
        raise InputDataError(f"{path}: cannot be read ({exc.strerror})") from exc
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
    if img is None:
        raise InputDataError(f"{path}: is not a readable image. Replace or remove the file")
    if img.shape[0] < 16 or img.shape[1] < 16:
        raise InputDataError(
            f"{path}: is {img.shape[1]} x {img.shape[0]} px; the detector needs at least 16 x 16"
        )
    return np.asarray(img, dtype=np.uint8)


def _fmt(v: float, digits: int = 3) -> str:
    text = f"{v:.{digits}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def run_pupil(
    images: Sequence[str],
    out_path: str,
    *,
    threshold: int | None = None,
    roi: tuple[int, int, int, int] | None = None,
    min_diameter_frac: float | None = None,
    max_diameter_frac: float | None = None,
) -> dict[str, Any]:
    """Detect, then write OUT atomically; returns a summary. Raises InputDataError on bad input
    (before anything is written)."""
    from dataclasses import replace

    from backend.gaze.pupil import PupilParams, detect_pupil

    if not images:
        raise InputDataError("no IMAGE given. Give one or more image files")
    out = Path(out_path)
    if out.is_dir():
        raise InputDataError(f"--out {out_path}: is a folder. Give a file name such as pupils.csv")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InputDataError(
            f"--out {out_path}: the folder {parent} does not exist. Create it or choose another path"
        )
    params = PupilParams()
    changes: dict[str, Any] = {}
    if threshold is not None:
        changes["threshold"] = threshold
    if roi is not None:
        changes["roi"] = tuple(int(v) for v in roi)
    if min_diameter_frac is not None:
        changes["min_diameter_frac"] = min_diameter_frac
    if max_diameter_frac is not None:
        changes["max_diameter_frac"] = max_diameter_frac
    try:
        params = replace(params, **changes)
    except ValueError as exc:
        raise InputDataError(str(exc).replace("PupilParams: ", "")) from exc
    frames = [(path, read_image(path)) for path in images]  # every image read before any output
    rows: list[tuple[str, ...]] = []
    found = 0
    t_detect = 0.0
    for path, img in frames:
        t0 = time.perf_counter()
        try:
            fit = detect_pupil(img, params)
        except ValueError as exc:  # an ROI outside this image
            raise InputDataError(f"{path}: {exc}") from exc
        t_detect += time.perf_counter() - t0
        if fit is None:
            rows.append((path, *("",) * (len(OUTPUT_COLUMNS) - 1)))
            continue
        found += 1
        rows.append(
            (
                path,
                _fmt(fit.x_px),
                _fmt(fit.y_px),
                _fmt(fit.major_px),
                _fmt(fit.minor_px),
                _fmt(fit.angle_deg, 2),
                _fmt(fit.confidence),
                _fmt(fit.cr_x_px) if fit.has_cr else "",
                _fmt(fit.cr_y_px) if fit.has_cr else "",
            )
        )
    try:
        with atomic_text_writer(out_path) as fh:
            wr = csv.writer(fh, lineterminator="\n")
            wr.writerow(OUTPUT_COLUMNS)
            wr.writerows(rows)
    except OSError as exc:
        raise InputDataError(
            f"--out {out_path}: cannot be written ({exc.strerror}). Check the folder's permissions"
        ) from exc
    return {
        "images": len(frames),
        "found": found,
        "ms_per_image": 1000.0 * t_detect / len(frames) if frames else math.nan,
        "out": out_path,
    }


def _cmd_pupil(args: argparse.Namespace) -> int:
    try:
        summary = run_pupil(
            args.images,
            args.out,
            threshold=args.threshold,
            roi=tuple(args.roi) if args.roi else None,
            min_diameter_frac=args.min_diameter,
            max_diameter_frac=args.max_diameter,
        )
    except InputDataError as exc:
        _fail(str(exc))
        return 2
    sys.stdout.write(
        f"pupil found in {summary['found']} of {summary['images']} images "
        f"({summary['ms_per_image']:.1f} ms each) -> {summary['out']}\n"
    )
    return 0


_DESCRIPTION = """\
Find the pupil in each IMAGE (near-eye infrared, dark pupil) and write one row per image to
OUT.csv: image,x_px,y_px,major_px,minor_px,angle_deg,confidence,cr_x_px,cr_y_px.

x, y: the fitted ellipse's centre in 0-based pixels (the top-left pixel's centre is 0, 0);
major, minor: its full axis lengths in pixels; angle: the major axis in degrees from +x
towards +y (down), 0..180; confidence: 0..1; cr_x, cr_y: the centre of the glint nearest the
pupil (the IR LED's corneal reflection), empty where none was found. Empty cells where no
pupil was found. The image column is each path as given."""

_EPILOG = """\
exit status: 0 done; 2 bad input (a missing or unreadable image, a bad option: the message
names it, and OUT.csv is not written; an existing one is left as it was)."""


def _grey_level(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= v <= 255:
        raise argparse.ArgumentTypeError(f"{v} is not a grey level in 0..255")
    return v


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < v <= 1.0:
        raise argparse.ArgumentTypeError(f"{v} is not a fraction in (0, 1]")
    return v


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", nargs="+", metavar="IMAGE", help="near-eye IR image files")
    p.add_argument("--out", required=True, metavar="OUT.csv", help="where to write the pupils")
    p.add_argument(
        "--threshold",
        type=_grey_level,
        default=None,
        metavar="T",
        help="grey level (0-255) below which a pixel is pupil (default: automatic per image)",
    )
    p.add_argument(
        "--roi",
        nargs=4,
        type=int,
        default=None,
        metavar=("X", "Y", "W", "H"),
        help="search only this rectangle (0-based pixels: top-left X Y, size W H)",
    )
    p.add_argument(
        "--min-diameter",
        type=_fraction,
        default=None,
        metavar="F",
        help="smallest pupil, as a fraction of the image's shorter side (default 0.035)",
    )
    p.add_argument(
        "--max-diameter",
        type=_fraction,
        default=None,
        metavar="F",
        help="largest pupil, as a fraction of the image's shorter side (default 0.6)",
    )
    p.set_defaults(func=_cmd_pupil)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``pupil`` to the ``vergence`` command's subparsers."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "pupil",
        help="find the pupil ellipse in near-eye infrared images (paper 000's detector)",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(
        prog="vergence pupil",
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
