"""Gaze event detection against human coders (issue 3), and its speed.

Every detector of ``backend.gaze.detection`` labels the Lund 2013 recordings (500 Hz,
labelled sample by sample by two coders; Andersson et al. 2017, Behav Res 49:616), scored
as the paper scored its ten algorithms (``benchmarks.lund``): per event type, recordings
of one stimulus type pooled, Cohen's kappa against both coders. The paper's published
rows are printed beside ours, and the coders' kappa against each other on this data as
a check of the scoring. Then offline throughput (``label_samples`` on a >= 2 M sample
trace, best of 3) and online latency (``StreamingDetector.push``, every sample of every
recording), against the issue's targets.

The data are not in the repository: pass their folder (default
``../shared/data/lund2013_dev`` from the repository root).

Run: ``.venv/bin/python -m benchmarks.bench_events [PATH]``
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from backend.gaze.detection import (
    BestParams,
    DetectorConfig,
    DwellParams,
    IdtParams,
    IvtParams,
    Method,
    Params,
    StreamingDetector,
    label_samples,
)
from benchmarks.lund import (
    EVENT_TYPES,
    PUBLISHED,
    RATE_HZ,
    STIMULI,
    UNITS,
    Recording,
    read_corpus,
    score,
    score_coders,
)

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "lund2013_dev"

# Issue 3 targets.
TARGET_FIX_IMG = 0.674  # best published classic algorithm on img fixations (I-HMM)
TARGET_SAC_IMG = 0.807  # LNS, the best published saccade kappa on img
SAC_CLOSE = 0.05  # "close to LNS": within this much below it (our reading of "close")
CLASSIC_FIX = {"dots": 0.031, "video": 0.137}  # best classic fixation kappa (I-KF) there
FAR_ABOVE = 0.2  # "far above": at least this much higher, absolute (our reading)
TARGET_P99_US = 50.0
TARGET_RATE = 1_000_000.0
OFFLINE_SAMPLES = 2_000_000


@dataclass(frozen=True)
class Row:
    name: str
    config: DetectorConfig


def rows() -> list[Row]:
    def cfg(method: Method, params: Params | None = None) -> DetectorConfig:
        return DetectorConfig(method, RATE_HZ, UNITS, params)

    return [
        Row("best", cfg("best")),
        Row("best adaptive (NH 2010)", cfg("best", BestParams(adaptive=True))),
        Row("ivt 100/300 deg/s", cfg("ivt")),
        Row("ivt 45 deg/s", cfg("ivt", IvtParams(fixation_below_deg_s=45, saccade_above_deg_s=45))),
        Row("idt 1 deg, 100 ms", cfg("idt")),
        Row("idt 2.7 deg, 55 ms", cfg("idt", IdtParams(2.7, 55))),
        Row("dwell 1 deg, 250 ms", cfg("dwell", DwellParams(spread=1.0))),
    ]


def fmt(v: float | None, width: int = 9) -> str:
    if v is None or not math.isfinite(v):
        return f"{'-':>{width}}"
    return f"{round(v, 3) + 0.0:>{width}.3f}"  # + 0.0: no "-0.000"


def load_text() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} / {five:.2f} / {fifteen:.2f} (1/5/15 min, {os.cpu_count()} cores)"


def label_all(config: DetectorConfig, recordings: Sequence[Recording]) -> list[NDArray[np.int8]]:
    return [label_samples(config, r.t_s, r.x_px, r.y_px, r.valid) for r in recordings]


def print_table(stimulus: str, recordings: Sequence[Recording], ours: dict[str, dict[int, float]]) -> None:
    n = sum(len(r) for r in recordings)
    n_ref = sum(int(r.in_ref.sum()) for r in recordings)
    s = STIMULI.index(stimulus)
    head = "".join(f"{name:>9}" for _, name in EVENT_TYPES)
    print(f"\n{stimulus}: {len(recordings)} recordings, {n} samples, {n_ref} in_ref; kappa against both coders")
    print(f"{'':<34}{head}")
    for name, kappas in ours.items():
        print(f"{'ours ' + name:<34}" + "".join(fmt(kappas[code]) for code, _ in EVENT_TYPES))
    coders = score_coders(recordings)
    print(f"{'coders MN vs RA, this data':<34}" + "".join(fmt(coders[code]) for code, _ in EVENT_TYPES))
    for name, fix, sac in PUBLISHED:
        cells = [fix[s] if fix else None, sac[s] if sac else None, None, None, None]
        print(f"{'paper ' + name:<34}" + "".join(fmt(v) for v in cells))


Trace = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]


def long_trace(recordings: Sequence[Recording], n_min: int) -> Trace:
    """Every recording end to end (times continued at 500 Hz across the joins), repeated
    until the trace holds at least ``n_min`` samples."""
    ts, xs, ys, vs = [], [], [], []
    t0 = 0.0
    n = 0
    while n < n_min:
        for r in recordings:
            ts.append(r.t_s + t0)
            xs.append(r.x_px)
            ys.append(r.y_px)
            vs.append(r.valid)
            t0 += float(r.t_s[-1]) + 1.0 / RATE_HZ
            n += len(r)
    return np.concatenate(ts), np.concatenate(xs), np.concatenate(ys), np.concatenate(vs)


def offline_rate(config: DetectorConfig, trace: Trace) -> float:
    t, x, y, v = trace
    label_samples(config, t[:5000], x[:5000], y[:5000], v[:5000])  # warm up (numba cache load)
    best = math.inf
    for _ in range(3):
        t_start = time.perf_counter()
        label_samples(config, t, x, y, v)
        best = min(best, time.perf_counter() - t_start)
    return len(t) / best


def online_latency(config: DetectorConfig, recordings: Sequence[Recording]) -> tuple[NDArray[np.int64], NDArray[np.int64], bool]:
    """Nanoseconds per ``push`` over every sample of every recording (a fresh detector per
    recording, as a live session would start one); each label's delay in samples (pushes
    between a sample's own push and the push that made its label final; labels released
    by ``finish`` not counted); and whether the online labels equal the offline ones."""
    warm = StreamingDetector(config)
    r0 = recordings[0]
    for t, x, y, v in zip(r0.t_s.tolist()[:3000], r0.x_px.tolist(), r0.y_px.tolist(), r0.valid.tolist(), strict=False):
        warm.push(t, x, y, v)
    warm.finish()
    clock = time.perf_counter_ns
    chunks: list[NDArray[np.int64]] = []
    delays: list[int] = []
    same = True
    for r in recordings:
        det = StreamingDetector(config)
        push = det.push
        ns = np.empty(len(r), dtype=np.int64)
        got: list[tuple[int, int]] = []
        for i, (t, x, y, v) in enumerate(zip(r.t_s.tolist(), r.x_px.tolist(), r.y_px.tolist(), r.valid.tolist(), strict=True)):
            a = clock()
            done = push(t, x, y, v)
            ns[i] = clock() - a
            if done:
                got.extend(done)
                delays.extend(i - j for j, _ in done)
        got.extend(det.finish())
        online = np.array([label for _, label in got], dtype=np.int8)
        offline = label_samples(config, r.t_s, r.x_px, r.y_px, r.valid)
        same = same and [i for i, _ in got] == list(range(len(r))) and np.array_equal(online, offline)
        chunks.append(ns)
    return np.concatenate(chunks), np.array(delays, dtype=np.int64), same


def timer_overhead_ns() -> float:
    clock = time.perf_counter_ns
    ns = np.empty(20_000, dtype=np.int64)
    for i in range(len(ns)):
        a = clock()
        ns[i] = clock() - a
    return float(np.median(ns))


def verdict(label: str, measured: str, met: bool, note: str = "") -> None:
    print(f"  {label:<58} {measured:<34} {'met' if met else 'NOT MET'}{'  ' + note if note else ''}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", nargs="?", default=str(DEFAULT_DATA), help=f"the lund2013_dev folder (default {DEFAULT_DATA})")
    parser.add_argument("--offline-samples", type=int, default=OFFLINE_SAMPLES, help="length of the throughput trace")
    args = parser.parse_args(argv)
    root = Path(args.path)
    if not root.is_dir():
        print(
            f"bench_events: no Lund 2013 data at {root}: pass the lund2013_dev folder "
            "(see ../shared/data/README.md), e.g. python -m benchmarks.bench_events /path/to/lund2013_dev",
            file=sys.stderr,
        )
        return 2
    corpus = read_corpus(root)
    if not corpus:
        print(f"bench_events: {root} has no {'/, '.join(STIMULI)}/ folders of CSV files", file=sys.stderr)
        return 2
    print(f"Lund 2013 dev data: {root}")
    print(f"load average at start: {load_text()}")
    detectors = rows()

    # ---- agreement with the coders ---------------------------------------------------
    results: dict[str, dict[str, dict[int, float]]] = {}
    for stimulus, recordings in corpus.items():
        results[stimulus] = {row.name: score(recordings, label_all(row.config, recordings)) for row in detectors}
        print_table(stimulus, recordings, results[stimulus])
    print(
        "\n  ours: kappa of the detector against both coders at once (benchmarks.lund.kappa_vs_coders), "
        "in_ref samples,\n  recordings of one stimulus pooled; paper: over all the paper's recordings "
        "(this folder is a part of them);\n  '-': not published, or undefined (no sample of that type anywhere)."
    )

    # ---- targets ---------------------------------------------------------------------
    print("\nTargets (issue 3), detector 'best' at its defaults:")
    best = {s: results[s]["best"] for s in results}
    if "img" in best:
        fix, sac = best["img"][1], best["img"][2]
        verdict("fixation kappa on img >= .674 (I-HMM, best classic)", f"{fix:.3f}", fix >= TARGET_FIX_IMG)
        verdict(
            f"saccade kappa on img close to LNS .807 (within {SAC_CLOSE:.2f})",
            f"{sac:.3f} ({sac - TARGET_SAC_IMG:+.3f})",
            sac >= TARGET_SAC_IMG - SAC_CLOSE,
        )
    for stimulus in ("dots", "video"):
        if stimulus in best:
            fix = best[stimulus][1]
            classic = CLASSIC_FIX[stimulus]
            verdict(
                f"fixation kappa on {stimulus} far above classic {classic:.3f} (+{FAR_ABOVE:.1f})",
                f"{fix:.3f} (pursuit {best[stimulus][4]:.3f})",
                fix >= classic + FAR_ABOVE,
            )
    if "ivt 45 deg/s" in results.get("img", {}):
        ours_ivt = results["img"]["ivt 45 deg/s"]
        print(
            f"  scoring check: our ivt 45 deg/s on img, fixation {ours_ivt[1]:.3f} saccade {ours_ivt[2]:.3f} "
            f"against the paper's I-VT .667 / .750"
        )

    # ---- speed -----------------------------------------------------------------------
    all_recordings = [r for s in corpus.values() for r in s]
    trace = long_trace(all_recordings, args.offline_samples)
    print(f"\nOffline label_samples on a {len(trace[0]) / 1e6:.2f} M sample trace (every recording, repeated), best of 3;")
    print(f"online StreamingDetector.push on every sample of the {len(all_recordings)} recordings "
          f"({sum(len(r) for r in all_recordings)} pushes), a fresh detector per recording.")
    print(f"load average before timing: {load_text()}; perf_counter_ns pair costs {timer_overhead_ns():.0f} ns (not subtracted)")
    print(f"{'':<24}{'offline [M/s]':>14}{'mean [us]':>11}{'p50 [us]':>10}{'p99 [us]':>10}{'max [us]':>10}{'delay p50/max [ms]':>20}  online == offline")
    speed: dict[str, tuple[float, NDArray[np.float64]]] = {}
    for row in detectors:
        rate = offline_rate(row.config, trace)
        ns, delay, same = online_latency(row.config, all_recordings)
        us = ns / 1e3
        delay_ms = delay * 1e3 / RATE_HZ
        speed[row.name] = (rate, us)
        print(
            f"{row.name:<24}{rate / 1e6:>14.2f}{us.mean():>11.2f}{np.percentile(us, 50):>10.2f}"
            f"{np.percentile(us, 99):>10.2f}{us.max():>10.1f}"
            f"{f'{np.median(delay_ms):.0f} / {delay_ms.max():.0f}':>20}  {'yes' if same else 'NO'}"
        )
    print(f"load average after timing: {load_text()}")
    rate, best_us = speed["best"]
    p99 = float(np.percentile(best_us, 99))
    worst_p99 = max(float(np.percentile(u, 99)) for _, u in speed.values())
    slowest = min(r for r, _ in speed.values())
    print("\nTargets (issue 3), speed:")
    verdict("online push p99 <= 50 us ('best')", f"{p99:.1f} us (worst detector {worst_p99:.1f})", p99 <= TARGET_P99_US)
    verdict("offline >= 1 M samples/s ('best')", f"{rate / 1e6:.2f} M/s (slowest {slowest / 1e6:.2f})", rate >= TARGET_RATE)
    return 0


if __name__ == "__main__":
    sys.exit(main())
