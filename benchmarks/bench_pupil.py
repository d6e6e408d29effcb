"""The pupil detector (issue 7, part 3): centre error and speed against the issue's targets.

On a seeded synthetic set from ``sim.eye_images`` (default 500 images per size; 320 x 240, plus
640 x 480 and 384 x 288): the centre error (px) of detected pupils, median / p90 / p99, over all
open eyes and over those with at least 80 % of the pupil uncovered; the detection rate on open
eyes; false detections on closed eyes; and the per-frame time of ``detect_pupil`` on one core
(``cv2.setNumThreads(1)``, the process pinned to one CPU), p50 / p99 over frames, each frame
timed three times and its fastest run kept (the machine is shared: the fastest run is the
detector's cost, the others add other people's load).

``--real DIR``: the same on real images, DIR holding the images and ``truth.csv`` with a header
and at least ``image,x_px,y_px`` (paths relative to DIR; 0-based pixel centres; empty x_px / y_px
for an image without a visible pupil) -- the layout ``vergence pupil`` writes, so a hand-checked
output file serves as ground truth. (LPW, Świrski and ExCuSe ship their own formats: convert
them to this one; note ExCuSe's centres are 1-based.)

The glint (issue 14): the camera LED's corneal reflection, rendered by the law of reflection
(``sim.eye_images``), against the glint ``detect_pupil`` reports on images where the pupil was
found: found within 2 px of the LED's reflection, reported elsewhere (another spot: the set's
random distractor glints, often nearer the pupil than the LED's, or a bright gap), or none;
the centre error (median / p95 px) of those within 2 px; the same share on the images where the
LED's reflection is the spot nearest the pupil's centre (what the detector is asked to return);
and glints reported where none of the LED's is visible (most are distractors). ``truth.csv``
of ``--real`` may add ``cr_x_px,cr_y_px`` (empty: none visible).

``--stress N`` (default 150): the same at 320 x 240 under harder conditions, one at a time (low
contrast, noise, uneven light, defocus, motion blur, dark lashes and mascara, JPEG): where the
detector stands on images unlike our own.

Targets: centre error <= 0.5 px median on the synthetic set; <= 2 ms per 320 x 240 frame on
one core.

Run: ``.venv/bin/python -m benchmarks.bench_pupil [--n 500] [--seed 0] [--sizes 320x240,...]
[--real DIR]``
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from backend.gaze.pupil import PupilParams, detect_pupil
from sim.eye_images import SIZES, EyeImageParams, EyeTruth, render_eye, synthetic_set

TARGET_MEDIAN_PX = 0.5
TARGET_MS = 2.0
CR_OK_PX = 2.0  # a reported glint this near the LED's reflection is it


@dataclass(frozen=True)
class Case:
    image: NDArray[np.uint8]
    x: float  # NaN: no pupil
    y: float
    visible: float  # share of the pupil not under a lid (1 for real images with a pupil)
    cr_x: float = math.nan  # the LED's glint (NaN: none visible)
    cr_y: float = math.nan
    cr_nearest: bool = False  # the LED's glint is the spot nearest the pupil's centre


@dataclass(frozen=True)
class Result:
    name: str
    n_open: int
    n_closed: int
    found: int
    false: int
    errors: NDArray[np.float64]
    clear_errors: NDArray[np.float64]
    clear_open: int
    clear_found: int
    ms: NDArray[np.float64]
    cr_cases: int = 0  # the pupil found and the LED's glint visible
    cr_ok: int = 0  # a glint reported within CR_OK_PX of it
    cr_elsewhere: int = 0
    cr_errors: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    cr_nearest_cases: int = 0
    cr_nearest_ok: int = 0
    cr_absent: int = 0  # the pupil found, no LED glint visible
    cr_reported_absent: int = 0


def _pin_one_core() -> str:
    cv2.setNumThreads(1)
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:
        pass
    if hasattr(os, "sched_setaffinity"):
        cpu = sorted(os.sched_getaffinity(0))[-1]
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    return "not pinned"


def _load() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "uptime not available"


def _case(img: NDArray[np.uint8], t: EyeTruth, p: EyeImageParams) -> Case:
    d_cr = math.hypot(t.cr_x_px - t.x_px, t.cr_y_px - t.y_px)
    nearest = math.isfinite(d_cr) and all(math.hypot(g.x - t.x_px, g.y - t.y_px) > d_cr for g in p.glints)
    return Case(img, t.x_px, t.y_px, t.visible_fraction if not t.closed else 0.0, t.cr_x_px, t.cr_y_px, nearest)


def synthetic_cases(n: int, seed: int, size: tuple[int, int]) -> list[Case]:
    return [_case(img, t, p) for img, t, p in synthetic_set(n, seed, size)]


# Harder conditions than the default draw, each on top of it: what other people's cameras show
# (LPW outdoors: low contrast; cheap sensors: noise; ExCuSe: blur and make-up).
STRESS: dict[str, Callable[[EyeImageParams, np.random.Generator], EyeImageParams]] = {
    "low contrast (iris 20-35 above the pupil)": lambda p, r: replace(
        p, iris_level=p.pupil_level + r.uniform(20, 35), sclera_level=p.pupil_level + r.uniform(60, 100)
    ),
    "sensor noise sigma 8-12": lambda p, r: replace(p, noise_sigma=r.uniform(8, 12)),
    "strong light gradient, vignetting": lambda p, r: replace(
        p, gradient_x=float(r.choice([-1.0, 1.0])) * r.uniform(0.7, 1.0), vignetting=r.uniform(0.5, 0.8)
    ),
    "defocus blur sigma 1.5-3 px": lambda p, r: replace(p, blur_sigma_px=r.uniform(1.5, 3.0)),
    "motion blur 6-10 px": lambda p, r: replace(p, motion_blur_px=r.uniform(6.0, 10.0)),
    "20-40 lashes as dark as the pupil, mascara": lambda p, r: replace(
        p, lash_count=int(r.integers(20, 40)), lash_level=p.pupil_level, mascara_px=r.uniform(3.0, 6.0)
    ),
    "JPEG quality 30": lambda p, r: p,  # compressed after rendering (below)
}


def stress_cases(kind: str, n: int, seed: int) -> list[Case]:
    out = []
    for k in range(n):
        rng = np.random.default_rng([seed, 7919, k])
        p = STRESS[kind](EyeImageParams.sample(rng, (320, 240)), rng)
        img, t = render_eye(p, rng)
        if kind.startswith("JPEG"):
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 30])
            img = np.asarray(cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE), np.uint8)
        out.append(_case(img, t, p))
    return out


def real_cases(folder: str) -> list[Case]:
    root = Path(folder)
    truth = root / "truth.csv"
    if not truth.is_file():
        raise SystemExit(
            f"--real {folder}: no truth.csv there (header image,x_px,y_px; see the module docstring)"
        )
    cases = []
    with truth.open(newline="") as fh:
        for row in csv.DictReader(fh):
            raw = cv2.imread(str(root / row["image"]), cv2.IMREAD_GRAYSCALE)
            if raw is None:
                raise SystemExit(f"--real: {root / row['image']} is not a readable image")
            img = np.asarray(raw, np.uint8)
            x, y = row.get("x_px", ""), row.get("y_px", "")
            gx, gy = (row.get("cr_x_px") or "").strip(), (row.get("cr_y_px") or "").strip()
            cr = (float(gx), float(gy)) if gx and gy else (math.nan, math.nan)
            if x.strip() and y.strip():
                cases.append(Case(img, float(x), float(y), 1.0, *cr, math.isfinite(cr[0])))
            else:
                cases.append(Case(img, math.nan, math.nan, 0.0))
    if not cases:
        raise SystemExit(f"--real {folder}: truth.csv lists no images")
    return cases


def evaluate(name: str, cases: Sequence[Case], params: PupilParams, repeats: int = 3) -> Result:
    errors, clear_errors, ms = [], [], []
    n_open = n_closed = found = false = clear_open = clear_found = 0
    cr = {"cases": 0, "ok": 0, "elsewhere": 0, "nearest_cases": 0, "nearest_ok": 0, "absent": 0, "rep": 0}
    cr_errors = []
    for c in cases:
        best = math.inf
        fit = None
        for _ in range(repeats):
            t0 = time.perf_counter()
            fit = detect_pupil(c.image, params)
            best = min(best, time.perf_counter() - t0)
        ms.append(1000.0 * best)
        if math.isnan(c.x):
            n_closed += 1
            false += fit is not None
            continue
        n_open += 1
        clear = c.visible >= 0.8
        clear_open += clear
        if fit is None:
            continue
        found += 1
        if math.isfinite(c.cr_x):
            cr["cases"] += 1
            cr["nearest_cases"] += c.cr_nearest
            if fit.has_cr:
                e_cr = math.hypot(fit.cr_x_px - c.cr_x, fit.cr_y_px - c.cr_y)
                if e_cr <= CR_OK_PX:
                    cr["ok"] += 1
                    cr["nearest_ok"] += c.cr_nearest
                    cr_errors.append(e_cr)
                else:
                    cr["elsewhere"] += 1
        else:
            cr["absent"] += 1
            cr["rep"] += fit.has_cr
        e = math.hypot(fit.x_px - c.x, fit.y_px - c.y)
        errors.append(e)
        if clear:
            clear_found += 1
            clear_errors.append(e)
    return Result(
        name,
        n_open,
        n_closed,
        found,
        false,
        np.array(errors),
        np.array(clear_errors),
        clear_open,
        clear_found,
        np.array(ms),
        cr["cases"],
        cr["ok"],
        cr["elsewhere"],
        np.array(cr_errors),
        cr["nearest_cases"],
        cr["nearest_ok"],
        cr["absent"],
        cr["rep"],
    )


def _q(a: NDArray[np.float64], q: float) -> str:
    return f"{np.percentile(a, q):.2f}" if a.size else "n/a"


HEAD = (
    "| set | open eyes | found | error median / p90 / p99 px | >= 80 % visible: found, median / p90 px "
    "| closed eyes: false | ms p50 / p99 |\n|---|---|---|---|---|---|---|"
)


def row(r: Result) -> str:
    found = f"{r.found} ({100 * r.found / r.n_open:.1f} %)" if r.n_open else "n/a"
    clear = (
        f"{100 * r.clear_found / r.clear_open:.1f} %, {_q(r.clear_errors, 50)} / {_q(r.clear_errors, 90)}"
        if r.clear_open
        else "n/a"
    )
    false = f"{r.false} of {r.n_closed}" if r.n_closed else "n/a"
    return (
        f"| {r.name} | {r.n_open} | {found} | {_q(r.errors, 50)} / {_q(r.errors, 90)} / {_q(r.errors, 99)} "
        f"| {clear} | {false} | {_q(r.ms, 50)} / {_q(r.ms, 99)} |"
    )


CR_HEAD = (
    "| set | pupil found, LED glint visible | glint within 2 px | elsewhere | none "
    "| error median / p95 px | LED glint nearest the pupil: within 2 px | no LED glint: one reported |"
    "\n|---|---|---|---|---|---|---|---|"
)


def cr_row(r: Result) -> str:
    def share(k: int, n: int) -> str:
        return f"{k} ({100 * k / n:.1f} %)" if n else "n/a"

    none = r.cr_cases - r.cr_ok - r.cr_elsewhere
    return (
        f"| {r.name} | {r.cr_cases} | {share(r.cr_ok, r.cr_cases)} | {share(r.cr_elsewhere, r.cr_cases)} "
        f"| {share(none, r.cr_cases)} | {_q(r.cr_errors, 50)} / {_q(r.cr_errors, 95)} "
        f"| {share(r.cr_nearest_ok, r.cr_nearest_cases)} of {r.cr_nearest_cases} "
        f"| {share(r.cr_reported_absent, r.cr_absent)} of {r.cr_absent} |"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=500, help="synthetic images per size (default 500)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--sizes", default="320x240,640x480,384x288", help="comma-separated, of " + ", ".join(SIZES)
    )
    ap.add_argument(
        "--stress", type=int, default=150, help="images per harder condition at 320x240 (0: none)"
    )
    ap.add_argument("--real", default=None, metavar="DIR", help="a folder of real images with truth.csv")
    args = ap.parse_args(argv)
    pinned = _pin_one_core()
    print("# Pupil detector benchmark (paper 000's GT3D detector, issue 7 part 3)\n")
    print(f"command: {' '.join([Path(sys.executable).name, '-m', 'benchmarks.bench_pupil', *sys.argv[1:]])}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, {pinned}; load: {_load()}")
    print(f"python {platform.python_version()}, numpy {np.__version__}, opencv {cv2.__version__}\n")
    params = PupilParams()
    results = []
    for size_name in [s.strip() for s in args.sizes.split(",") if s.strip()]:
        if size_name not in SIZES:
            raise SystemExit(f"--sizes: {size_name!r} is not one of {', '.join(SIZES)}")
        t0 = time.perf_counter()
        cases = synthetic_cases(args.n, args.seed, SIZES[size_name])
        print(f"rendered {len(cases)} synthetic {size_name} images in {time.perf_counter() - t0:.1f} s")
        results.append(evaluate(f"synthetic {size_name} (seed {args.seed})", cases, params))
    stress = []
    if args.stress > 0:
        t0 = time.perf_counter()
        for kind in STRESS:
            stress.append(evaluate(f"320x240, {kind}", stress_cases(kind, args.stress, args.seed), params, 1))
        print(
            f"ran {len(STRESS)} harder conditions x {args.stress} images in {time.perf_counter() - t0:.1f} s"
        )
    if args.real:
        results.append(evaluate(f"real: {args.real}", real_cases(args.real), params))
    print()
    print(HEAD)
    for r in results:
        print(row(r))
    print("\nGlint (the camera LED's corneal reflection; on images where the pupil was found):\n")
    print(CR_HEAD)
    for r in results:
        print(cr_row(r))
    if stress:
        print("\nHarder conditions (same draw, one thing made worse; timed once per frame):\n")
        print(HEAD)
        for r in stress:
            print(row(r))
    print()
    first = results[0] if results else None
    if first is not None and first.errors.size:
        med = float(np.median(first.errors))
        ok = "meets" if med <= TARGET_MEDIAN_PX else "misses"
        print(
            f"target: centre error <= {TARGET_MEDIAN_PX} px median on the synthetic set: {med:.3f} px ({ok})"
        )
    t320 = next((r for r in results if "320x240" in r.name), None)
    if t320 is not None:
        p50 = float(np.median(t320.ms))
        ok = "meets" if p50 <= TARGET_MS else "misses"
        print(
            f"target: <= {TARGET_MS} ms per 320 x 240 frame on one core: p50 {p50:.2f} ms, "
            f"p99 {np.percentile(t320.ms, 99):.2f} ms ({ok} at the median)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
