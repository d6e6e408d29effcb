"""Live ingest into a session recording: 1 kHz binocular gaze + 2 kHz x 3 EMG, nothing dropped.

Two producer threads in real time, as the devices deliver: binocular gaze one sample
every millisecond, and EMG in blocks of 20 samples x 3 channels every 10 ms (a USB
amplifier at 2 kHz). They append to one ``backend.recording.Recording`` for
``--minutes`` (default 10, the issue's run); then everything is read back and checked
sample by sample (every value is a function of its index, ``backend.recording.soak``).

Printed: expected vs recorded samples per stream, samples dropped on a full queue,
producer lateness, append latency (what a device loop pays per sample), the writer's
interval between flushes to the OS (the crash-loss window; must stay <= 50 ms), file
sizes and read-back speed, and PASS/FAIL for "no sample dropped".

Run: ``.venv/bin/python -m benchmarks.bench_ingest [--minutes 10]`` (``--minutes 0.5``
for a quick check).
"""

from __future__ import annotations

import argparse
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from backend.recording import Recording, read_stream_report
from backend.recording.soak import (
    EMG_CHANNELS,
    EmgProducer,
    GazeProducer,
    emg_values,
    gaze_columns,
    open_soak_streams,
)

MAX_FLUSH_INTERVAL_MS = 50.0  # a SIGKILL loses at most ~2 intervals' worth


def _pct(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_ingest", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--gaze-hz", type=float, default=1000.0)
    p.add_argument("--emg-hz", type=float, default=2000.0)
    p.add_argument("--emg-block", type=int, default=20)
    p.add_argument(
        "--dir", type=Path, default=None, help="record here (default: a temporary directory, removed)"
    )
    args = p.parse_args(argv)
    duration_s = args.minutes * 60.0
    tmp = None
    if args.dir is None:
        tmp = Path(tempfile.mkdtemp(prefix="vergence-bench-ingest-"))
        directory = tmp / "session-bench"
    else:
        directory = args.dir
    print(
        f"ingest: {args.gaze_hz:.0f} Hz binocular gaze + {args.emg_hz:.0f} Hz x {len(EMG_CHANNELS)} EMG "
        f"(blocks of {args.emg_block}) for {duration_s:.0f} s into {directory}",
        flush=True,
    )
    try:
        return _run(args, directory, duration_s)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _run(args: argparse.Namespace, directory: Path, duration_s: float) -> int:
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    wall0 = time.monotonic()
    rec = Recording(directory, t0_unix_s=time.time())
    gaze_w, emg_w = open_soak_streams(rec, args.gaze_hz, args.emg_hz, EMG_CHANNELS)
    origin = time.monotonic()
    gaze = GazeProducer(gaze_w, args.gaze_hz, origin, duration_s)
    emg = EmgProducer(emg_w, args.emg_hz, args.emg_block, EMG_CHANNELS, origin, duration_s)
    gaze.start()
    emg.start()
    next_report = 60.0
    while gaze.is_alive() or emg.is_alive():
        gaze.join(0.5)
        elapsed = time.monotonic() - origin
        if elapsed >= next_report:
            next_report += 60.0
            s = rec.stats()
            print(
                f"  {elapsed:6.0f} s: gaze {gaze.samples}, emg {emg.samples}, dropped {s['dropped']}, "
                f"max pending {s['max_pending']}",
                flush=True,
            )
    emg.join()
    t_close = time.monotonic()
    rec.close()
    close_s = time.monotonic() - t_close
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu_s = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    run_wall_s = time.monotonic() - wall0
    for prod in (gaze, emg):
        if prod.error is not None:
            print(f"producer {prod.name} failed: {prod.error!r}")
            return 1

    # -- read back and check every sample -------------------------------------------------
    t_read = time.monotonic()
    g = read_stream_report(directory / "gaze_binocular.arrows")
    e = read_stream_report(directory / "emg.arrows")
    read_s = time.monotonic() - t_read
    gaze_ok = g.rows == gaze.samples and all(
        np.array_equal(g.table.column(c).to_numpy(zero_copy_only=False), v)
        for c, v in gaze_columns(g.rows).items()
    )
    gaze_ok = gaze_ok and bool(np.all(np.diff(g.table.column("t_s").to_numpy()) > 0))
    emg_ok = e.rows == emg.samples and np.array_equal(
        e.table.column("t_s").to_numpy(), np.arange(e.rows) / args.emg_hz
    )
    emg_ok = emg_ok and all(
        np.array_equal(e.table.column(c).to_numpy(), emg_values(0, e.rows, k))
        for k, c in enumerate(EMG_CHANNELS)
    )

    expected_gaze = round(duration_s * args.gaze_hz)
    expected_emg = round(duration_s * args.emg_hz / args.emg_block) * args.emg_block
    stats = rec.stats()["streams"]
    intervals_ms = np.asarray(rec.cycle_intervals_s)[1:] * 1e3
    durations_ms = np.asarray(rec.cycle_durations_s) * 1e3
    gaze_lat = np.frombuffer(gaze.append_ns, dtype=np.int64) / 1e3
    emg_lat = np.frombuffer(emg.append_ns, dtype=np.int64) / 1e3
    dropped = rec.dropped
    total_bytes = sum(p.stat().st_size for p in directory.glob("*.arrows"))

    print()
    print(
        "| stream | expected | recorded | dropped (queue full) | rejected | verified | batches | file size |"
    )
    print("|---|---:|---:|---:|---:|---|---:|---:|")
    for name, exp, report, ok in (
        ("gaze_binocular (1 kHz)", expected_gaze, g, gaze_ok),
        (f"emg ({args.emg_hz / 1e3:.0f} kHz x {len(EMG_CHANNELS)})", expected_emg, e, emg_ok),
    ):
        s = stats[report.name]
        print(
            f"| {name} | {exp} | {report.rows} | {s['dropped']} | {s['rejected']} | "
            f"{'yes' if ok else 'NO'} | {report.batches} | {report.file_bytes / 1e6:.1f} MB |"
        )
    print()
    print("| measure | value |")
    print("|---|---:|")
    print(f"| run (wall) | {run_wall_s:.1f} s |")
    print(
        f"| producer lateness, max (gaze / emg) | {gaze.max_lateness_s * 1e3:.2f} / {emg.max_lateness_s * 1e3:.2f} ms |"
    )
    print(
        f"| append latency p50 / p99 / max, gaze row | {_pct(gaze_lat, 50):.1f} / {_pct(gaze_lat, 99):.1f} / {gaze_lat.max():.0f} us |"
    )
    print(
        f"| append latency p50 / p99 / max, emg block (20 x 3) | {_pct(emg_lat, 50):.1f} / {_pct(emg_lat, 99):.1f} / {emg_lat.max():.0f} us |"
    )
    print(
        f"| writer flush interval p50 / p99 / max | {_pct(intervals_ms, 50):.1f} / {_pct(intervals_ms, 99):.1f} / {intervals_ms.max():.1f} ms |"
    )
    print(
        f"| writer cycle (build + write) p99 / max | {_pct(durations_ms, 99):.2f} / {durations_ms.max():.2f} ms |"
    )
    print(f"| queue high-water mark | {rec.stats()['max_pending']} samples |")
    print(f"| fsyncs | {rec.stats()['fsyncs']} |")
    print(f"| close (flush + fsync) | {close_s * 1e3:.0f} ms |")
    print(f"| CPU (process, all threads) | {cpu_s:.1f} s = {100 * cpu_s / run_wall_s:.1f} % of one core |")
    print(f"| files | {total_bytes / 1e6:.1f} MB ({total_bytes / 1e6 / (duration_s / 60):.1f} MB/min) |")
    rows = g.rows + e.rows
    print(
        f"| read back (both streams) | {read_s * 1e3:.0f} ms = {rows / read_s / 1e6:.1f} M samples/s, {total_bytes / read_s / 1e6:.0f} MB/s |"
    )
    print()
    no_drop = (
        dropped == 0
        and gaze_ok
        and emg_ok
        and g.rows == expected_gaze
        and e.rows == expected_emg
        and not g.truncated
        and not e.truncated
    )
    over = int(np.sum(intervals_ms > MAX_FLUSH_INTERVAL_MS))
    print(f"no sample dropped: {'PASS' if no_drop else 'FAIL'}")
    print(
        f"writer flush interval p99 {_pct(intervals_ms, 99):.1f} ms "
        f"({'within' if _pct(intervals_ms, 99) <= MAX_FLUSH_INTERVAL_MS else 'OVER'} the {MAX_FLUSH_INTERVAL_MS:.0f} ms "
        f"crash window; {over} of {len(intervals_ms)} intervals over it)"
    )
    return 0 if no_drop else 1


if __name__ == "__main__":
    sys.exit(main())
