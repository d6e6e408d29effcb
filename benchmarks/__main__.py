"""Run every benchmark in turn: ``python -m benchmarks`` (``make bench``)."""

from __future__ import annotations

import subprocess
import sys

BENCHMARKS = (
    "benchmarks.bench_calibration",
    "benchmarks.bench_drift",
    "benchmarks.bench_wizard",
    "benchmarks.bench_live_latency",
    "benchmarks.bench_events",
    "benchmarks.bench_events_generalise",
    "benchmarks.bench_reaching",
    "benchmarks.bench_subroutines",
    "benchmarks.bench_ingest",
    "benchmarks.bench_export",
    "benchmarks.bench_eye",
    "benchmarks.bench_tracking",
    "benchmarks.bench_serial",
    "benchmarks.bench_streams",
    "benchmarks.bench_pupil",
)


def main() -> int:
    status = 0
    for module in BENCHMARKS:
        print(f"\n=== {module} ===", flush=True)
        status |= subprocess.call([sys.executable, "-m", module])
    return status


if __name__ == "__main__":
    sys.exit(main())
