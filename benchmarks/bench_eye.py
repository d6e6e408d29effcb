"""The bionic eye on the bumpy lap (paper 002, Sec. 5): share of frames within 30 px, VOR on and off,
and the simulation's real-time factor.

Each condition is ``backend.runtime.eye_cli.run_sim_eye`` (what ``vergence sim eye`` runs): the
tracked robot drives its lap of rigid laths and mounds at 0.5 m/s while the person-like target
walks and weaves 2.5-3.5 m ahead; the eye's closed loop (``VisualServo`` + ``VorFilter``
feed-forward, one frame of camera latency, 30 fps, 320 x 240) keeps it in view. VOR on and off run
the same course, IMU noise and target walk for a seed. Frames exposed after the first 2 s are
scored by the target's true image error at exposure; a frame is within 30 px when both |e_x| and
|e_y| are below 30 px (as the paper counts "x and y direction difference", Figs. 7-8). At
320 x 240 with fx = 300 px, 30 px is 5.7 deg; the paper's camera ran at 640 x 480, where the same
lens makes 30 px half that angle, so the 15 px column is the closer comparison.

- truth tracker (the target's true projection, a perfect tracker): ``--seeds`` courses, no images
  rendered;
- particle filter (paper 002's SKL spatiogram tracker) on the rendered frames: the first seed,
  with ``ParticleFilterLocator``'s two changes to the tracker's defaults (no light normalisation,
  fixed HSV bins; see there why), and once more with VOR on and the defaults unchanged.

Reference: the paper's 98.37 % within 30 px with VOR; the target here: >= 99 % with VOR and a
measured improvement over VOR off (share and RMS). Real-time factor: simulated / wall seconds of
the whole run (physics at 500 Hz, the loop at 250 Hz, rendering and tracking where used).

Run: ``.venv/bin/python -m benchmarks.bench_eye [--seconds 60] [--seeds 0 1 2]``.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import math
import os

import numpy as np

from backend.runtime.eye_cli import PAPER_SHARE_PCT, TARGET_SHARE_PCT, EyeRun, run_sim_eye
from backend.runtime.eye_loop import TRACKER_OVERRIDES


def _row(r: EyeRun) -> str:
    pitch_sd, roll_sd = r.attitude_sd_deg()
    meas = f"{r.share_within(measured=True):6.2f}%" if r.tracker == "pf" else "      -"
    return (
        f"{r.seed:>4} {'on' if r.vor else 'off':<4} {r.tracker:<6} {r.frames:>6} {r.share_within():>8.2f}% "
        f"{r.share_within(15.0):>7.2f}% {meas} {r.rms_px():>6.1f} {r.percentile_px(99):>6.1f} {r.max_px():>6.1f} "
        f"{pitch_sd:>6.2f} {roll_sd:>6.2f} {r.base_rate_peak_rad_s:>6.2f} "
        f"{math.degrees(float(np.percentile(r.target_rate_rad_s, 95))):>6.1f} {r.rtf:>5.1f}"
    )


HEAD = (
    f"{'seed':>4} {'VOR':<4} {'track':<6} {'frames':>6} {'<30 px':>9} {'<15 px':>8} {'<30 px':>7} "
    f"{'RMS':>6} {'p99':>6} {'max':>6} {'pitch':>6} {'roll':>6} {'peak':>6} {'target':>6} {'RTF':>5}\n"
    f"{'':>4} {'':<4} {'':<6} {'':>6} {'true':>9} {'true':>8} {'meas.':>7} "
    f"{'px':>6} {'px':>6} {'px':>6} {'sd deg':>6} {'sd deg':>6} {'rad/s':>6} {'p95':>6} {'':>5}\n"
    f"{'':>4} {'':<4} {'':<6} {'':>6} {'':>9} {'':>8} {'':>7} {'':>6} {'':>6} {'':>6} {'':>6} {'':>6} "
    f"{'':>6} {'deg/s':>6} {'':>5}"
)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per run (default 60)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="courses (default 0 1 2)")
    parser.add_argument("--no-pf", action="store_true", help="leave out the particle-filter run")
    args = parser.parse_args()
    la0 = os.getloadavg()
    print(f"date {datetime.date.today().isoformat()}, {os.cpu_count()} cores")
    print(f"load average before timing: {la0[0]:.2f} / {la0[1]:.2f} / {la0[2]:.2f} (1/5/15 min)")
    print(
        f"{args.seconds:g} s per run, frames after 2 s scored by the true error at exposure; "
        "within N px = both |x| and |y| below N px"
    )
    runs: list[EyeRun] = []
    print(HEAD)
    for seed in args.seeds:
        for vor in (True, False):
            r = run_sim_eye(args.seconds, vor=vor, tracker="truth", seed=seed)
            runs.append(r)
            print(_row(r), flush=True)
    pf_runs: list[EyeRun] = []
    if not args.no_pf and importlib.util.find_spec("backend.tracking.particle_filter") is None:
        print("(no backend.tracking.particle_filter here: the particle-filter rows are left out)")
    elif not args.no_pf:
        for vor in (True, False):
            r = run_sim_eye(args.seconds, vor=vor, tracker="pf", seed=args.seeds[0])
            pf_runs.append(r)
            print(_row(r), flush=True)
            if r.lost_frames:
                print(
                    f"     particle filter lost the target on {r.lost_frames} of the run's {len(r.rows)} frames"
                )
        # The same run with the tracker's own defaults (ParticleFilterLocator changes two of them).
        from backend.tracking.particle_filter import TrackerConfig

        d = run_sim_eye(
            args.seconds, vor=True, tracker="pf", seed=args.seeds[0], tracker_config=TrackerConfig()
        )
        print(
            f"     with TrackerConfig() unchanged (not {TRACKER_OVERRIDES}): VOR on {d.share_within():.2f} % within "
            f"30 px, target lost on {d.lost_frames} of the run's {len(d.rows)} frames, RMS {d.rms_px():.1f} px"
        )

    def pooled(sel: list[EyeRun]) -> tuple[float, float, float]:
        within = sum(r.share_within() * r.frames for r in sel) / sum(r.frames for r in sel)
        within15 = sum(r.share_within(15.0) * r.frames for r in sel) / sum(r.frames for r in sel)
        rms = math.sqrt(sum(r.rms_px() ** 2 * r.frames for r in sel) / sum(r.frames for r in sel))
        return within, within15, rms

    status = 0
    print()
    for label, sel in (("truth tracker, all seeds", runs), ("particle filter", pf_runs)):
        if not sel:
            continue
        on, off = [r for r in sel if r.vor], [r for r in sel if not r.vor]
        w_on, w15_on, rms_on = pooled(on)
        w_off, w15_off, rms_off = pooled(off)
        ok = w_on >= TARGET_SHARE_PCT and rms_on < rms_off and w15_on >= w15_off
        status |= 0 if ok else 1
        print(
            f"{label}: within 30 px {w_on:.2f} % with VOR, {w_off:.2f} % without (paper {PAPER_SHARE_PCT} % with "
            f"VOR; target >= {TARGET_SHARE_PCT:g} %); within 15 px {w15_on:.2f} % vs {w15_off:.2f} %; "
            f"RMS {rms_on:.1f} px vs {rms_off:.1f} px -> {'PASS' if ok else 'FAIL'}"
        )
    truth_rtf = sum(r.sim_s for r in runs) / sum(r.wall_s for r in runs)
    print(f"real-time factor: {truth_rtf:.1f} with the truth tracker (no rendering)", end="")
    if pf_runs:
        pf_rtf = sum(r.sim_s for r in pf_runs) / sum(r.wall_s for r in pf_runs)
        print(f", {pf_rtf:.1f} with rendering (320 x 240, 30 fps) and the particle filter")
    else:
        print()
    la1 = os.getloadavg()
    print(f"load average after: {la1[0]:.2f} / {la1[1]:.2f} / {la1[2]:.2f}")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
