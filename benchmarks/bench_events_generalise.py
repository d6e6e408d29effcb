"""Gaze event detection on recordings it was never tuned on (issue 15): the measurement.

For each development dataset (``benchmarks.events_dev``: GazeCom 250 Hz, Hollywood2EM
500 Hz, lookAtPoint_EL 1000 Hz, Lund 2013 dev 500 Hz), the detector ``vergence events``
runs by default (method ``best``, ``BestParams()``, exactly as shipped, untuned) and
REMoDNaV (Dar, Wagner & Hanke 2021; PyPI ``remodnav``, its defaults) label every
recording; the scores are those of the held-out folds of a leave-one-participant-out
protocol (``benchmarks.event_scores.run_folds``; lookAtPoint_EL has one recording per
participant, so there it is leave-one-recording-out). Neither detector is fitted to
anything here, so the folds only fix the protocol later tuning must follow.

Per dataset and event type: sample-level Cohen's kappa against every coder at once
(the fold mean, the lowest fold, and all folds pooled), event-level F1 (IoU >= 0.5) and
the median absolute onset / offset error of matched events [ms]; the coders against each
other where a set has two. Then our detector's kappa against added white noise and
against decimation on lookAtPoint_EL (1000 Hz, the only native 1000 Hz set).

Run: ``.venv/bin/python -m benchmarks.bench_events_generalise [--quick]``
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import math
import sys
import time
import warnings
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from backend.gaze.detection import DetectorConfig, Units, label_samples
from benchmarks.event_scores import FoldScores, Labeller, coder_kappa, grouped_folds, run_folds
from benchmarks.events_dev import (
    BLINK,
    DEFAULT_ROOTS,
    FIX,
    PSO,
    PUR,
    SAC,
    UNDEF,
    EventRecording,
    read_dataset,
)

DATASETS = ("gazecom", "hollywood2em", "lookatpoint_el", "lund2013")
CODES: tuple[tuple[int, str], ...] = ((FIX, "fixation"), (SAC, "saccade"), (PSO, "pso"), (PUR, "pursuit"))
NOISE_DEG = (0.0, 0.1, 0.2, 0.3, 0.5)  # sd of Gaussian white noise added to x and to y
DECIMATE_HZ = (500.0, 250.0, 120.0, 60.0)
CURVE_DATASET = "lookatpoint_el"
SEED = 15

REMODNAV_LABELS = {
    "FIXA": FIX,
    "PURS": PUR,
    "SACC": SAC,
    "ISAC": SAC,
    "HPSO": PSO,
    "IHPS": PSO,
    "LPSO": PSO,
    "ILPS": PSO,
}


# ---- detectors -------------------------------------------------------------------------


def ours(rec: EventRecording) -> NDArray[np.int8]:
    """``vergence events`` by default: method ``best`` at its defaults, x/y in degrees."""
    return label_samples(DetectorConfig("best", rec.rate_hz, Units.degrees()), rec.t_s, rec.x_deg, rec.y_deg, rec.valid)


def fit_ours(train: Sequence[EventRecording]) -> Labeller:
    return ours  # shipped defaults: nothing is learnt from ``train``


def remodnav_available() -> bool:
    return importlib.util.find_spec("remodnav") is not None


def remodnav_savgol_s(rate_hz: float) -> float:
    """REMoDNaV's Savitzky-Golay span (default 19 ms) as an odd sample count >= 3: its
    ``preproc`` refuses an even count, which 19 ms gives at 250 Hz (4 samples); the only
    departure from its defaults, made so that it runs at all."""
    n = int(0.019 * rate_hz)
    n = max(3, n if n % 2 == 1 else n + 1)
    return (n + 0.5) / rate_hz


def remodnav(rec: EventRecording) -> NDArray[np.int8]:
    """REMoDNaV's events as per-sample codes: positions in degrees (``px2deg`` 1), lost
    samples as NaN, its defaults otherwise; samples no event covers are undefined, and
    lost ones blink where it left them out (it has no blink class)."""
    from remodnav.clf import EyegazeClassifier

    n = len(rec)
    out = np.full(n, UNDEF, dtype=np.int8)
    # Current scipy's savgol_filter fits the edge windows by least squares and refuses NaN
    # there (the scipy REMoDNaV was written against let it through): REMoDNaV gets the
    # recording from the first to the last run of ``m`` valid samples.
    m = int(0.07 * rec.rate_hz) + 3
    runs = np.flatnonzero(np.convolve(rec.valid.astype(np.int64), np.ones(m, dtype=np.int64), "valid") == m)
    if runs.size:
        a, b = int(runs[0]), int(runs[-1]) + m
        data = np.rec.fromarrays(
            [np.where(rec.valid, rec.x_deg, np.nan)[a:b], np.where(rec.valid, rec.y_deg, np.nan)[a:b]], names="x,y"
        )
        clf = EyegazeClassifier(px2deg=1.0, sampling_rate=rec.rate_hz)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pp = clf.preproc(data, savgol_length=remodnav_savgol_s(rec.rate_hz))
            events = clf(pp, classify_isp=True, sort_events=True)
        for e in events:
            code = REMODNAV_LABELS.get(str(e["label"]))
            if code is None:
                continue
            s = a + max(0, int(round(float(e["start_time"]) * rec.rate_hz)))
            t = a + min(b - a, int(round(float(e["end_time"]) * rec.rate_hz)))
            out[s:t] = code
    out[(out == UNDEF) & ~rec.valid] = BLINK
    return out


def fit_remodnav(train: Sequence[EventRecording]) -> Labeller:
    return remodnav


# ---- noise and decimation ----------------------------------------------------------------


def with_noise(rec: EventRecording, sd_deg: float, rng: np.random.Generator) -> EventRecording:
    if sd_deg == 0:
        return rec
    return EventRecording(
        rec.dataset,
        rec.name,
        rec.group,
        rec.rate_hz,
        rec.t_s,
        rec.x_deg + rng.normal(0.0, sd_deg, len(rec)),
        rec.y_deg + rng.normal(0.0, sd_deg, len(rec)),
        rec.valid,
        rec.scored,
        rec.coders,
    )


def decimated(rec: EventRecording, rate_hz: float) -> EventRecording:
    """A tracker sampling at ``rate_hz``: the sample nearest each tick of a ``rate_hz``
    clock, with its labels (no anti-alias filter: the EyeLink's own filter already ran)."""
    if rate_hz >= rec.rate_hz:
        return rec
    ticks = np.arange(0.0, float(rec.t_s[-1]), 1.0 / rate_hz)
    idx = np.unique(np.clip(np.searchsorted(rec.t_s, ticks), 0, len(rec) - 1))
    return EventRecording(
        rec.dataset,
        rec.name,
        rec.group,
        rate_hz,
        rec.t_s[idx],
        rec.x_deg[idx],
        rec.y_deg[idx],
        rec.valid[idx],
        rec.scored[idx],
        {k: v[idx] for k, v in rec.coders.items()},
    )


# ---- printing ----------------------------------------------------------------------------


def fmt(v: float, width: int = 8, digits: int = 3) -> str:
    if not math.isfinite(v):
        return f"{'-':>{width}}"
    return f"{round(v, digits) + 0.0:>{width}.{digits}f}"


def print_dataset(name: str, recs: Sequence[EventRecording], scores: dict[str, FoldScores]) -> None:
    folds = grouped_folds(recs)
    n = sum(len(r) for r in recs)
    coders = ", ".join(recs[0].coders)
    rates = sorted({r.rate_hz for r in recs})
    print(
        f"\n{name}: {len(recs)} recordings, {n} samples at {'/'.join(f'{h:g}' for h in rates)} Hz, "
        f"{len(folds)} held-out folds by participant; coders: {coders}"
    )
    print(
        f"{'detector':<10}{'type':<10}{'kappa':>8}{'min fold':>9}{'pooled':>8}{'ev F1':>8}"
        f"{'onset ms':>9}{'offset ms':>10}{'matched':>8}{'coder ev':>9}"
    )
    for det, sc in scores.items():
        for code, label in CODES:
            kf = [k for k in sc.kappa_folds[code] if math.isfinite(k)]
            ev = sc.events[code]
            if ev.tp + ev.fn == 0:
                continue  # no coder uses this type here
            print(
                f"{det:<10}{label:<10}{fmt(float(np.mean(kf)) if kf else math.nan)}"
                f"{fmt(min(kf) if kf else math.nan, 9)}{fmt(sc.kappa_all[code])}{fmt(ev.f1)}"
                f"{fmt(ev.onset_median_abs_ms, 9, 1)}{fmt(ev.offset_median_abs_ms, 10, 1)}"
                f"{ev.tp:>8}{ev.tp + ev.fn:>9}"
            )
    if len(recs[0].coders) == 2:
        a, b = recs[0].coders
        print(f"{'coders':<10}{a + ' vs ' + b + ', kappa pooled: '}" + ", ".join(
            f"{label} {fmt(coder_kappa(recs, code), 0)}" for code, label in CODES if math.isfinite(coder_kappa(recs, code))
        ))


def curve(recs: Sequence[EventRecording]) -> None:
    codes = [(c, lbl) for c, lbl in CODES if any(np.any(v == c) for r in recs for v in r.coders.values())]
    head = "".join(f"{lbl:>10}" for _, lbl in codes)
    print(f"\nOur detector (best, shipped defaults) on {CURVE_DATASET}, {len(recs)} recordings pooled, kappa vs the coder:")
    print(f"{'white noise sd [deg], native rate':<40}{head}")
    from benchmarks.event_scores import pooled_kappa

    rng = np.random.default_rng(SEED)
    for sd in NOISE_DEG:
        noisy = [with_noise(r, sd, rng) for r in recs]
        labels = [ours(r) for r in noisy]
        print(f"{f'{sd:.1f}':<40}" + "".join(fmt(pooled_kappa(noisy, labels, c), 10) for c, _ in codes))
    print(f"{'decimated to [Hz], no added noise':<40}{head}")
    native = recs[0].rate_hz
    for hz in (native, *DECIMATE_HZ):
        dec = [decimated(r, hz) for r in recs]
        labels = [ours(r) for r in dec]
        print(f"{f'{hz:g}' + (' (native)' if hz == native else ''):<40}" + "".join(
            fmt(pooled_kappa(dec, labels, c), 10) for c, _ in codes
        ))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one recording per participant only")
    parser.add_argument("--datasets", nargs="*", default=list(DATASETS), choices=DATASETS)
    parser.add_argument("--no-remodnav", action="store_true", help="our detector only")
    for name in DATASETS:
        parser.add_argument(f"--{name.replace('_', '-')}", type=Path, default=DEFAULT_ROOTS[name], help=f"its folder (default {DEFAULT_ROOTS[name]})")
    args = parser.parse_args(argv)
    logging.getLogger("remodnav").setLevel(logging.ERROR)
    use_remodnav = not args.no_remodnav and remodnav_available()
    print(f"bench_events_generalise, {datetime.now(UTC):%Y-%m-%d %H:%M} UTC{' (--quick)' if args.quick else ''}")
    if not args.no_remodnav and not use_remodnav:
        print("REMoDNaV is not installed (it is in the dev extras: make setup): our detector only")
    status = 0
    for name in args.datasets:
        root = getattr(args, name)
        if not root.is_dir():
            print(f"\n{name}: no data at {root} (see ../shared/data/README.md): skipped", file=sys.stderr)
            status = 2
            continue
        t0 = time.perf_counter()
        recs = read_dataset(name, root)
        if args.quick:
            recs = [recs[idx[0]] for _, idx in grouped_folds(recs)]
        if name == "lund2013":
            by_stimulus: dict[str, list[EventRecording]] = {}
            for r in recs:
                by_stimulus.setdefault(r.dataset, []).append(r)
            groups = list(by_stimulus.items())
        else:
            groups = [(name, recs)]
        for label, part in groups:
            scores = {"ours": run_folds(part, fit_ours, [c for c, _ in CODES])}
            if use_remodnav:
                scores["REMoDNaV"] = run_folds(part, fit_remodnav, [c for c, _ in CODES])
            print_dataset(label, part, scores)
        print(f"  ({time.perf_counter() - t0:.0f} s)")
        if name == CURVE_DATASET:
            curve(recs)
    print(
        "\nkappa: Cohen's kappa against every coder at once (benchmarks.event_scores), pooled over one held-out "
        "fold's\nrecordings: the mean over folds, the lowest fold, and every fold pooled; ev F1: events matched "
        "one to one\nat IoU >= 0.5 per coder, counts summed; onset/offset: median |algorithm - coder| of matched "
        "events.\nNothing was tuned on these data; '-': undefined (no such event in a fold or no match)."
    )
    return status


if __name__ == "__main__":
    sys.exit(main())
