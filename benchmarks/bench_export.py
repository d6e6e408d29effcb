"""Export of a one-hour session (issue: exports for analysts), against the target of <= 5 s,
streaming, with memory bounded.

The session is synthesised once in the recording format (backend.recording's schemas for
``gaze_binocular`` and ``emg``, Arrow IPC streaming files) and cached in a folder under /tmp
(default /tmp/vergence-bench-export; pass another with --cache). Messages are 40 ms of data
each, as backend.recording's writer flushes (90,000 messages per stream):

- gaze_binocular: 3600 s x 120 Hz = 432,000 rows (t_s; per eye x, y, diameter, validity,
  confidence; ~3 % invalid samples with NaN positions),
- emg: 3600 s x 2 kHz = 7,200,000 rows of 3 float32 channels (mV),

plus a study database (SQLite) holding the session, two runs with trials and an event log.
Each case runs the full streamed export (``backend.export.archive.session_archive``) in a
fresh subprocess, after a 10 s session's export there (code loaded), and times it from the
call to the last byte. Memory: the growth of the peak anonymous resident memory (RssAnon,
sampled every 5 ms) over its value before the export, and of ru_maxrss, which also counts the
recording's file pages that backend.recording's memory-mapped reader touches (clean page cache,
not memory the export holds); a 6-minute session shows that neither grows with the session's
length. The table gives the median (and best) of --repeat runs, the archive size and the
result against the target; ``uptime`` is printed before and after (2 shared cores: load matters).

Run: ``.venv/bin/python -m benchmarks.bench_export [--repeat 3] [--cache DIR]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

TARGET_S = 5.0
# Memory must not grow with the session: the bound asserted here is far below the data's size
# (the EMG stream alone is 144 MB of Arrow data, its CSV ~390 MB).
MEMORY_BOUND_MB = 128.0
GAZE_HZ, EMG_HZ, SECONDS = 120, 2000, 3600
FLUSH_S = 0.04  # backend.recording.writer's flush interval: one message per stream per 40 ms
MUSCLES = ("deltoid", "biceps", "triceps")
CACHE_VERSION = "3"

REPO = Path(__file__).resolve().parents[1]


# -- the session, synthesised once ---------------------------------------------------------------
def _write(path: Path, schema: Any, rate: int, seconds: int, block: Any) -> None:
    """``seconds`` of a stream at ``rate``, made a minute at a time by ``block(t)`` and written
    as one message per 40 ms."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.ipc as ipc

    per_message = FLUSH_S * rate
    with pa.OSFile(str(path), "wb") as sink, ipc.new_stream(sink, schema) as writer:
        for start in range(0, seconds, 60):
            n = min(60, seconds - start) * rate
            t = (start * rate + np.arange(n)) / rate
            table = pa.table(block(t), schema=schema)
            edges = np.round(np.arange(0, n + per_message, per_message)).astype(int)
            for a, b in zip(edges[:-1], edges[1:], strict=True):
                if b > a:
                    writer.write_batch(table.slice(a, b - a).combine_chunks().to_batches()[0])


def _write_gaze(path: Path, seconds: int) -> None:
    import numpy as np

    from backend.recording import STREAMS

    schema = STREAMS["gaze_binocular"].schema(rate_hz=float(GAZE_HZ), device="eye cameras (synthetic)")
    rng = np.random.default_rng(0)

    def block(t: Any) -> dict[str, Any]:
        n = len(t)
        cols: dict[str, Any] = {"t_s": t}
        for i, eye in enumerate(("left", "right")):
            valid = rng.random(n) > 0.03
            x = 320 + 80 * np.sin(t / 2 + i) + rng.normal(0, 0.7, n)
            y = 240 + 60 * np.cos(t / 3 + i) + rng.normal(0, 0.7, n)
            x[~valid] = np.nan
            y[~valid] = np.nan
            cols[f"{eye}_x_px"] = x
            cols[f"{eye}_y_px"] = y
            cols[f"{eye}_diameter_px"] = 40 + 3 * rng.standard_normal(n)
            cols[f"{eye}_valid"] = valid
            cols[f"{eye}_confidence"] = np.where(valid, rng.uniform(0.8, 1.0, n), 0.0)
        return cols

    _write(path, schema, GAZE_HZ, seconds, block)


def _write_emg(path: Path, seconds: int) -> None:
    import numpy as np

    from backend.recording import STREAMS

    schema = STREAMS["emg"].schema(
        rate_hz=float(EMG_HZ), channels=list(MUSCLES), device="amplifier (synthetic)"
    )
    rng = np.random.default_rng(1)

    def block(t: Any) -> dict[str, Any]:
        burst = 1 + 4 * (np.sin(t / 5) > 0.6)
        cols: dict[str, Any] = {"t_s": t}
        for k, m in enumerate(MUSCLES):
            cols[m] = (rng.standard_normal(len(t)) * 0.04 * burst * (1 + 0.2 * k)).astype(np.float32)
        return cols

    _write(path, schema, EMG_HZ, seconds, block)


def _session(store: Any, study_id: int, participant_id: int, data_dir: Path, seconds: int) -> int:
    s = store.sessions.start_session(
        study_id, participant_id, operator="bench", devices=[{"name": "eyetracker"}]
    )
    assert s.recording_dir is not None
    folder = data_dir / s.recording_dir
    folder.mkdir(parents=True, exist_ok=True)
    _write_gaze(folder / "gaze_binocular.arrows", seconds)
    _write_emg(folder / "emg.arrows", seconds)
    for name in ("subroutine 1", "subroutine 2"):
        run = store.sessions.start_run(s.id, name, "reaching")
        for i in range(20):
            store.sessions.add_trial(
                run.id, target=f"B{i % 5}", started_s=i * 10.0, ended_s=i * 10.0 + 4.0, success=True
            )
        store.sessions.end_run(run.id)
    for k in range(600):
        store.sessions.log_event(s.id, k * seconds / 600, "fixation" if k % 3 else "wink", {"k": k})
    store.sessions.end_session(s.id, {"streams": {"gaze_binocular": {}, "emg": {}}})
    return int(s.id)


def prepare(cache: Path) -> tuple[Path, dict[str, int]]:
    """The cached data directory and the ids of its sessions: "hour" (the one-hour session),
    "tenth" (6 minutes) and "warm_up" (10 s); synthesised on the first run."""
    data_dir = cache / "data"
    stamp = cache / "sessions.json"
    if stamp.exists():
        info = json.loads(stamp.read_text())
        if info.get("version") == CACHE_VERSION:
            return data_dir, {k: int(v) for k, v in info["sessions"].items()}
    import shutil

    from backend.study.store import Store

    t0 = time.perf_counter()
    if data_dir.exists():
        shutil.rmtree(data_dir)
    data_dir.mkdir(parents=True)
    store = Store(f"sqlite:///{data_dir / 'vergence.sqlite3'}")
    study = store.create_study("bench")
    sessions = {}
    for code, key, seconds in (
        ("W01", "warm_up", 10),
        ("T01", "tenth", SECONDS // 10),
        ("B01", "hour", SECONDS),
    ):
        sessions[key] = _session(store, study.id, store.create_participant(code).id, data_dir, seconds)
    store.close()
    stamp.write_text(json.dumps({"version": CACHE_VERSION, "sessions": sessions}))
    print(f"synthesised the sessions in {time.perf_counter() - t0:.1f} s into {data_dir}", flush=True)
    return data_dir, sessions


# -- one export, in a subprocess ------------------------------------------------------------------
def _rss_anon_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("RssAnon:"):
                return int(line.split()[1])
    return 0


class _AnonPeak:
    """The peak of RssAnon, sampled every 5 ms in a thread while the export runs."""

    def __init__(self) -> None:
        self.peak_kb = _rss_anon_kb()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(0.005):
            self.peak_kb = max(self.peak_kb, _rss_anon_kb())

    def __enter__(self) -> _AnonPeak:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.peak_kb = max(self.peak_kb, _rss_anon_kb())


def _child(data_dir: str, session_id: int, warm_up_id: int, formats: str, out: str, deflate: bool) -> None:
    import resource

    import pyarrow as pa

    from backend.export.archive import session_archive
    from backend.study.store import Store

    store = Store(f"sqlite:///{Path(data_dir) / 'vergence.sqlite3'}")
    # A 10 s session first, so that the code (libarrow, libparquet, ...) is loaded and the
    # peaks below are what the export's data costs.
    for _ in session_archive(store, Path(data_dir), warm_up_id, formats, csv_deflate=deflate):
        pass
    base_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    anon_base_kb = _rss_anon_kb()
    size = chunks = biggest = 0
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    with _AnonPeak() as anon:
        t0 = time.perf_counter()
        archive = session_archive(store, Path(data_dir), session_id, formats, csv_deflate=deflate)
        with open(out, "wb") as sink:
            for chunk in archive:
                sink.write(chunk)
                size += len(chunk)
                chunks += 1
                biggest = max(biggest, len(chunk))
        seconds = time.perf_counter() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    peak_kb = cpu1.ru_maxrss
    cpu_s = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    print(
        json.dumps(
            {
                "seconds": seconds,
                "cpu_s": cpu_s,
                "bytes": size,
                "chunks": chunks,
                "biggest_chunk": biggest,
                "rss_base_mb": base_kb / 1024,
                "maxrss_growth_mb": (peak_kb - base_kb) / 1024,
                "anon_growth_mb": (anon.peak_kb - anon_base_kb) / 1024,
                "arrow_peak_mb": pa.default_memory_pool().max_memory() / 2**20,
                "arrow_pool": pa.default_memory_pool().backend_name,
            }
        )
    )


def run_case(
    data_dir: Path, ids: dict[str, int], session: str, formats: str, out: str, deflate: bool
) -> dict[str, Any]:
    args = [str(data_dir), str(ids[session]), str(ids["warm_up"]), formats, out]
    cmd = [sys.executable, "-m", "benchmarks.bench_export", "--child", *args]
    if deflate:
        cmd.append("--deflate")
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"the export failed:\n{done.stderr}")
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def check_archive(path: Path) -> str:
    """Open the written archive: every entry listed, the Parquet row counts as synthesised."""
    import zipfile

    import pyarrow.parquet as pq

    with zipfile.ZipFile(path) as z:
        names = z.namelist()
        rows = {}
        for name in names:
            stem = name.rsplit("/", 1)[-1]
            if stem.endswith(".parquet") and "desc-envelope" not in stem:
                stream = stem.split("_", 2)[2].removesuffix(".parquet")  # sub-<code>_ses-<id>_<stream>
                with z.open(name) as f:
                    rows[stream] = pq.ParquetFile(f).metadata.num_rows
    expect = {"gaze_binocular": GAZE_HZ * SECONDS, "emg": EMG_HZ * SECONDS}
    verdict = "as synthesised" if rows == expect else f"!= {expect}"
    return f"{len(names)} entries; Parquet rows {rows} {verdict}"


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return f"load average {os.getloadavg()}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per target case (median reported)")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/vergence-bench-export"))
    ap.add_argument("--child", nargs=5, help=argparse.SUPPRESS)
    ap.add_argument("--deflate", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        data_dir, session_id, warm_up_id, formats, out = args.child
        _child(data_dir, int(session_id), int(warm_up_id), formats, out, args.deflate)
        return 0

    data_dir, ids = prepare(args.cache)
    file_out = args.cache / "export.zip"
    print(f"load before: {uptime()}", flush=True)
    # (label, session, formats, sink, CSV deflated, runs, judged against the target)
    cases: list[tuple[str, str, str, str, bool, int, bool]] = [
        ("1 h, csv+parquet", "hour", "csv,parquet", os.devnull, False, args.repeat, True),
        ("1 h, csv+parquet, to a file", "hour", "csv,parquet", str(file_out), False, args.repeat, True),
        ("1 h, csv only", "hour", "csv", os.devnull, False, 1, False),
        ("1 h, parquet only", "hour", "parquet", os.devnull, False, 1, False),
        ("1 h, csv+parquet, CSV deflated (level 1)", "hour", "csv,parquet", os.devnull, True, 1, False),
        ("6 min, csv+parquet (memory vs length)", "tenth", "csv,parquet", os.devnull, False, 1, False),
    ]
    rows = []
    failed = False
    pool = ""
    for label, session, formats, out, deflate, n, judged in cases:
        runs = [run_case(data_dir, ids, session, formats, out, deflate) for _ in range(max(1, n))]
        pool = runs[0]["arrow_pool"]
        secs = [r["seconds"] for r in runs]
        med = statistics.median(secs)
        anon = max(r["anon_growth_mb"] for r in runs)
        verdict = "-"
        if judged:
            ok = med <= TARGET_S and anon <= MEMORY_BOUND_MB
            failed |= not ok
            verdict = "PASS" if ok else "FAIL"
        rows.append(
            (
                label,
                "/dev/null" if out == os.devnull else "file",
                f"{med:.2f}" + (f" (best {min(secs):.2f}, n={len(secs)})" if len(secs) > 1 else ""),
                f"{statistics.median(r['cpu_s'] for r in runs):.1f}",
                f"{runs[0]['bytes'] / 1e6:.0f}",
                f"{anon:.0f}",
                f"{max(r['maxrss_growth_mb'] for r in runs):.0f}",
                f"{max(r['arrow_peak_mb'] for r in runs):.0f}",
                verdict,
            )
        )
        print(
            f"  {label}: {', '.join(f'{x:.2f}' for x in secs)} s, {runs[0]['bytes'] / 1e6:.0f} MB", flush=True
        )
    print(f"load after: {uptime()}")
    print(f"written archive: {check_archive(file_out)}")
    print()
    print(
        f"One-hour session: {GAZE_HZ * SECONDS:,} binocular gaze rows at {GAZE_HZ} Hz and "
        f"{EMG_HZ * SECONDS:,} EMG rows at {EMG_HZ} Hz ({len(MUSCLES)} channels), one message per "
        f"{FLUSH_S * 1000:.0f} ms; target <= {TARGET_S:.0f} s with peak anonymous memory growth "
        f"<= {MEMORY_BOUND_MB:.0f} MB. Arrow memory pool: {pool}."
    )
    print()
    header = (
        "case",
        "sink",
        "time [s]",
        "CPU [s]",
        "archive [MB]",
        "peak RssAnon growth [MB]",
        "ru_maxrss growth [MB]",
        "Arrow pool peak [MB]",
        "target",
    )
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
