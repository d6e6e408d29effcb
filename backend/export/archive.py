"""A session or a whole study as one ZIP archive, yielded in chunks (the layout: backend.export.layout).

Nothing holds the whole archive: :class:`zipfile.ZipFile` writes to a write-only sink that
is drained after every write (entries then carry data descriptors; ZIP64 where needed). Each
recorded stream is read once, batch by batch (``backend.recording.iter_batches``), regrouped
into contiguous pieces of at most :data:`CSV_PIECE_ROWS` rows, which worker threads format as
CSV in order while the pieces are collected into Parquet row groups of at most
:data:`ROW_GROUP_ROWS` rows. ZIP entries cannot interleave, so when both formats are asked for
the stream's Parquet file is encoded into a temporary file beside the CSV entry and copied in
after it (one stream's Parquet, never the archive). Memory is bounded by a few pieces in flight
plus one row group being collected and one being encoded, whatever the session's length.

:func:`session_archive` and :func:`study_archive` check what is asked for (unknown session
or study: NotFoundError; bad formats: InputDataError) before returning, so an HTTP
response can still be an error; the bytes come when the returned archive is iterated.
A session still running is exported with what it has recorded so far (its
``_session.json`` says ``"status": "running"``).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import functools
import importlib.metadata
import json
import logging
import math
import os
import re
import stat
import tempfile
import zipfile
from collections import deque
from collections.abc import Callable, Generator, Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq

from backend.errors import InputDataError, NotFoundError
from backend.export import layout
from backend.recording import iter_batches, list_streams
from backend.study.sessions import MAX_PAGE, SessionRecord
from backend.study.store import EmgImportRecord, Participant, Store, Study, TlxRecord

log = logging.getLogger(__name__)

Chunks = Generator[bytes, None, None]
_A = TypeVar("_A")
_R = TypeVar("_R")

# The archive is handed out in chunks of about this size (fewer, larger writes to the socket).
CHUNK_BYTES = 1 << 20
# Recorded batches (a recorder writes one every 40 ms: ~5 rows of 120 Hz gaze) are regrouped
# into contiguous pieces of at most this many rows (or bytes) ...
CSV_PIECE_ROWS = 65_536
CSV_PIECE_BYTES = 8 << 20
# ... and of at most this many batches: each holds a few KB of bookkeeping outside the Arrow
# pool (~4 KB for gaze_binocular's 11 columns), which would otherwise dominate the memory.
CSV_PIECE_BATCHES = 1024
# ... and pieces into Parquet row groups of at most this many (128 Ki rows of 2 kHz EMG: ~1 min).
ROW_GROUP_ROWS = 131_072
ROW_GROUP_BYTES = 16 << 20
# Metadata files (TSV, JSON) are small and compress well: deflate at zlib's default level.
META_LEVEL = 6
# CSV entries are STORED by default. Measured with benchmarks/bench_export.py on its one-hour
# session (2 shared cores, load ~1-2): stored, the export takes 3.7 s (6.3 s of CPU) and 546 MB;
# with its ~400 MB of CSV deflated at level 1 (zlib 1.2.13, in the thread writing the archive),
# 5.8 s (9.8 s of CPU) and 319 MB -- over the 5 s target. The Parquet copy is the compact one
# (146 MB for both streams). ``csv_deflate=True`` trades the time for the size.
CSV_DEFLATE_LEVEL = 1
# Combining a piece and formatting it as CSV (Arrow, without the GIL) runs in this many threads,
# in order; Parquet row groups are encoded in one more.
CSV_WORKERS = max(1, min(2, os.cpu_count() or 1))
# Parquet: Snappy (what every reader reads); dictionary encoding only for text columns (tried
# on high-cardinality float columns it costs ~8x the write time and falls back anyway).
PARQUET_COMPRESSION = "snappy"


# -- formats -----------------------------------------------------------------------------------
def parse_formats(value: str | Iterable[str] | None) -> frozenset[str]:
    """``"csv,parquet"`` (or an iterable of names) -> the set; None -> both. Anything else is refused."""
    if value is None:
        return frozenset(layout.FORMATS)
    items = value.split(",") if isinstance(value, str) else list(value)
    names = [str(v).strip().lower() for v in items]
    names = [n for n in names if n]
    unknown = [n for n in names if n not in layout.FORMATS]
    if unknown or not names:
        got = ", ".join(repr(n) for n in unknown) if unknown else "nothing"
        raise InputDataError(
            f"formats is a comma-separated list of {' and '.join(layout.FORMATS)} "
            f"(e.g. formats=csv,parquet); got {got}"
        )
    return frozenset(names)


# -- the ZIP writer on a write-only sink --------------------------------------------------------
class _Sink:
    """What ZipFile writes to: no seek, no tell (ZipFile then counts itself and writes data
    descriptors); the written bytes wait here until drained."""

    def __init__(self) -> None:
        self._parts: list[bytes] = []
        self.size = 0

    def write(self, data: Any) -> int:
        part = data if isinstance(data, bytes) else bytes(data)
        if part:
            self._parts.append(part)
            self.size += len(part)
        return len(part)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass

    def take(self) -> bytes:
        parts, self._parts, self.size = self._parts, [], 0
        return parts[0] if len(parts) == 1 else b"".join(parts)


class _EntryFile:
    """A zip entry open for writing, as the file object pyarrow writes Parquet to (it asks
    ``tell()``; closing it is left to the archive)."""

    def __init__(self, entry: Any) -> None:
        self._entry = entry
        self._pos = 0
        self.closed = False

    def write(self, data: Any) -> int:
        n: int = self._entry.write(data)
        self._pos += n
        return n

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def writable(self) -> bool:
        return True

    def close(self) -> None:
        self.closed = True


class _ZipStream:
    def __init__(self, when: dt.datetime, chunk_bytes: int = CHUNK_BYTES) -> None:
        self._sink = _Sink()
        self._zip = zipfile.ZipFile(self._sink, "w", allowZip64=True)
        self._date = when.timetuple()[:6]
        self._chunk = chunk_bytes

    def _info(self, name: str, compress: int, level: int | None) -> zipfile.ZipInfo:
        info = zipfile.ZipInfo(name, self._date)
        info.compress_type = compress
        info.external_attr = (stat.S_IFREG | 0o644) << 16  # a regular file, rw-r--r--
        if level is not None:
            # ZipFile.open takes the level from the ZipInfo (public as compress_level from 3.13).
            info._compresslevel = level  # type: ignore[attr-defined]
        return info

    def add(self, name: str, data: bytes) -> None:
        """A small file, deflated."""
        self._zip.writestr(self._info(name, zipfile.ZIP_DEFLATED, META_LEVEL), data)

    @contextmanager
    def open(self, name: str, *, deflate: int | None = None) -> Iterator[Any]:
        """An entry of unknown length (ZIP64 from the start); stored unless ``deflate`` is a level."""
        compress = zipfile.ZIP_STORED if deflate is None else zipfile.ZIP_DEFLATED
        with self._zip.open(self._info(name, compress, deflate), "w", force_zip64=True) as entry:
            yield entry

    def chunks(self, final: bool = False) -> Chunks:
        if self._sink.size >= self._chunk or (final and self._sink.size):
            yield self._sink.take()

    def close(self) -> Chunks:
        self._zip.close()  # the central directory
        yield from self.chunks(final=True)


# -- values ------------------------------------------------------------------------------------
def _iso(t: dt.datetime | None) -> str | None:
    if t is None:
        return None
    if t.tzinfo is not None:
        t = t.astimezone(dt.UTC).replace(tzinfo=None)
    return t.isoformat() + "Z"


def _plain(v: Any) -> Any:
    if isinstance(v, dt.datetime):
        return _iso(v)
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"{type(v).__name__} is not JSON")


def _json(obj: Any) -> bytes:
    return (json.dumps(obj, indent=2, default=_plain, ensure_ascii=False) + "\n").encode()


_SPACE = re.compile(r"[\t\r\n]+")


def _cell(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else "n/a"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, dt.datetime):
        return str(_iso(v))
    if isinstance(v, dict | list | tuple):
        return json.dumps(v, separators=(",", ":"), default=_plain)
    return _SPACE.sub(" ", str(v))


def _tsv_rows(rows: Iterable[Sequence[Any]]) -> bytes:
    return "".join("\t".join(_cell(v) for v in row) + "\n" for row in rows).encode()


def _tsv_header(columns: Sequence[layout.Column]) -> bytes:
    return ("\t".join(c.name for c in columns) + "\n").encode()


def _software_version() -> str:
    try:
        return importlib.metadata.version("vergence")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


# -- tables of Arrow data ----------------------------------------------------------------------------
def _groups(
    batches: Iterable[pa.RecordBatch], max_rows: int, max_bytes: int, max_batches: int
) -> Iterator[list[pa.RecordBatch]]:
    """Recorded batches regrouped, without copying, into lists of at most ``max_rows`` rows,
    about ``max_bytes`` bytes (the row width taken from the first batch) and ``max_batches``
    batches; a larger batch is sliced."""
    held: list[pa.RecordBatch] = []
    rows = 0
    limit: int | None = None
    for batch in batches:
        n = batch.num_rows
        if limit is None:
            if not n:
                continue
            limit = max(1, min(max_rows, max_bytes // max(1, batch.nbytes // n)))
        if rows + n < limit:
            held.append(batch)
            rows += n
            if len(held) >= max_batches:
                yield held
                held, rows = [], 0
            continue
        start = 0
        while start < n:
            take = min(n - start, limit - rows)
            held.append(batch.slice(start, take) if (start or take < n) else batch)
            start += take
            rows += take
            if rows >= limit:
                yield held
                held, rows = [], 0
    if held:
        yield held


def _prepare(
    schema: pa.Schema, csv_columns: list[str] | None, batches: list[pa.RecordBatch]
) -> tuple[pa.Table, pa.Buffer | None]:
    """A piece made contiguous (one chunk per column: what the writers are fast with) and, when
    asked, its CSV rows. Runs in a worker; Arrow does both without the GIL."""
    table = pa.Table.from_batches(batches, schema)
    if len(batches) > 1:
        table = table.combine_chunks()
    if csv_columns is None:
        return table, None
    return table, _csv_body(table if len(csv_columns) == len(schema) else table.select(csv_columns))


class _RowGroups:
    """Pieces collected into Parquet row groups of at most ROW_GROUP_ROWS rows / ROW_GROUP_BYTES."""

    def __init__(self) -> None:
        self._held: list[pa.Table] = []
        self._rows = self._bytes = 0

    def add(self, table: pa.Table) -> pa.Table | None:
        self._held.append(table)
        self._rows += table.num_rows
        self._bytes += table.nbytes
        if self._rows >= ROW_GROUP_ROWS or self._bytes >= ROW_GROUP_BYTES:
            return self.flush()
        return None

    def flush(self) -> pa.Table | None:
        if not self._held:
            return None
        group = self._held[0] if len(self._held) == 1 else pa.concat_tables(self._held)
        self._held, self._rows, self._bytes = [], 0, 0
        return group


def _parquet_writer(sink: Any, schema: pa.Schema) -> pq.ParquetWriter:
    text = _text_columns(schema)
    return pq.ParquetWriter(
        sink,
        schema,
        compression=PARQUET_COMPRESSION,
        use_dictionary=text if text else False,
        write_statistics=True,
    )


class _ParquetSpool:
    """A stream's Parquet file, made while its CSV entry is written (ZIP entries cannot
    interleave, and reading the recording twice costs more than the copy): row groups are
    encoded in their own thread into a temporary file, copied into the archive after the CSV
    and removed. It holds one stream's Parquet (about a third of its CSV), never the archive."""

    def __init__(self, schema: pa.Schema, executor: ThreadPoolExecutor) -> None:
        fd, name = tempfile.mkstemp(prefix="vergence-export-", suffix=".parquet")
        os.close(fd)
        self.path = Path(name)
        self._executor = executor
        self._file = pa.OSFile(name, "wb")
        self._writer = _parquet_writer(self._file, schema)
        self._groups = _RowGroups()
        self._pending: Future[None] | None = None
        self._open = True

    def _submit(self, group: pa.Table | None) -> None:
        if self._pending is not None:
            self._pending.result()  # one row group in flight: bounded memory, errors surface here
            self._pending = None
        if group is not None:
            self._pending = self._executor.submit(self._writer.write_table, group, group.num_rows)

    def add(self, table: pa.Table) -> None:
        group = self._groups.add(table)
        if group is not None:
            self._submit(group)

    def finish(self) -> None:
        self._submit(self._groups.flush())
        self._submit(None)
        self._close()

    def blocks(self, size: int) -> Iterator[bytes]:
        with open(self.path, "rb") as f:
            while block := f.read(size):
                yield block

    def _close(self) -> None:
        if self._open:
            self._open = False
            try:
                self._writer.close()
            finally:
                self._file.close()

    def remove(self) -> None:
        try:
            if self._pending is not None:
                self._pending.cancel()
                with contextlib.suppress(Exception):
                    self._pending.result()
            with contextlib.suppress(Exception):
                self._close()
        finally:
            self.path.unlink(missing_ok=True)


def _csv_body(table: pa.Table) -> pa.Buffer:
    out = pa.BufferOutputStream()
    pcsv.write_csv(table, out, pcsv.WriteOptions(include_header=False))
    return out.getvalue()


def _csv_header(schema: pa.Schema) -> pa.Buffer:
    out = pa.BufferOutputStream()
    pcsv.write_csv(schema.empty_table(), out)
    return out.getvalue()


def _csv_columns(schema: pa.Schema) -> list[str]:
    """Columns CSV can hold (nested ones cannot: they stay in the Parquet file)."""
    return [f.name for f in schema if not pa.types.is_nested(f.type)]


def _text_columns(schema: pa.Schema) -> list[str]:
    return [
        f.name
        for f in schema
        if pa.types.is_string(f.type)
        or pa.types.is_large_string(f.type)
        or pa.types.is_binary(f.type)
        or pa.types.is_dictionary(f.type)
    ]


def _ordered_map(
    pool: ThreadPoolExecutor, fn: Callable[[_A], _R], items: Iterable[_A], in_flight: int
) -> Iterator[_R]:
    """``map`` in order with at most ``in_flight`` items submitted (bounded memory)."""
    pending: deque[Future[_R]] = deque()
    try:
        for item in items:
            pending.append(pool.submit(fn, item))
            if len(pending) >= in_flight:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    finally:
        for f in pending:
            f.cancel()


# -- what is exported ---------------------------------------------------------------------------------
@dataclass
class _Plan:
    scope: str  # "study" or "session"
    study: Study
    root: str
    sessions: list[SessionRecord]
    participants: dict[int, Participant]
    tlx: list[TlxRecord]
    emg: list[EmgImportRecord]


@dataclass
class ExportArchive:
    """A checked export: iterate it (once) for the ZIP archive's bytes."""

    filename: str
    scope: str
    study_id: int
    session_ids: list[int]
    _chunks: Iterator[bytes] = field(repr=False)

    def __iter__(self) -> Iterator[bytes]:
        return self._chunks


def session_archive(
    store: Store,
    data_dir: Path,
    session_id: int,
    formats: str | Iterable[str] | None = None,
    *,
    csv_deflate: bool = False,
) -> ExportArchive:
    """One session (its participant, streams, runs, trials, events, questionnaires, EMG imports)."""
    fmts = parse_formats(formats)
    session = store.sessions.get_session(session_id)
    study = store.get_study(session.study_id)
    participant = store.get_participant(session.participant_id)
    tlx = [r for r in store.list_tlx_responses(study.id, participant.id) if r.session_id == session.id]
    emg = [r for r in store.list_emg_imports(study.id, participant.id) if r.session_id == session.id]
    plan = _Plan(
        "session",
        study,
        layout.root_name(study.id, session.id),
        [session],
        {participant.id: participant},
        tlx,
        emg,
    )
    return _archive(store, Path(data_dir), plan, fmts, csv_deflate)


def study_archive(
    store: Store,
    data_dir: Path,
    study_id: int,
    formats: str | Iterable[str] | None = None,
    *,
    csv_deflate: bool = False,
) -> ExportArchive:
    """Every session of a study, and its participants' questionnaires and EMG imports outside sessions."""
    fmts = parse_formats(formats)
    study = store.get_study(study_id)
    sessions: list[SessionRecord] = []
    while True:
        page = store.sessions.list_sessions(study_id=study.id, offset=len(sessions), limit=MAX_PAGE)
        sessions += page.items
        if not page.items or len(sessions) >= page.total:
            break
    tlx = store.list_tlx_responses(study.id)
    emg = store.list_emg_imports(study.id)
    ids = sorted(
        {s.participant_id for s in sessions}
        | {r.participant_id for r in tlx}
        | {r.participant_id for r in emg}
    )
    participants = {pid: store.get_participant(pid) for pid in ids}
    plan = _Plan("study", study, layout.root_name(study.id), sessions, participants, tlx, emg)
    return _archive(store, Path(data_dir), plan, fmts, csv_deflate)


def _archive(
    store: Store, data_dir: Path, plan: _Plan, formats: frozenset[str], csv_deflate: bool
) -> ExportArchive:
    writer = _ArchiveWriter(store, data_dir, plan, formats, csv_deflate)
    return ExportArchive(
        f"{plan.root}.zip", plan.scope, plan.study.id, [s.id for s in plan.sessions], writer.generate()
    )


class _ArchiveWriter:
    def __init__(
        self, store: Store, data_dir: Path, plan: _Plan, formats: frozenset[str], csv_deflate: bool
    ) -> None:
        self.store = store
        self.data_dir = data_dir
        self.plan = plan
        self.formats = [f for f in layout.FORMATS if f in formats]  # fixed order: csv, then parquet
        self.csv_level = CSV_DEFLATE_LEVEL if csv_deflate else None
        self.generated_at = dt.datetime.now(dt.UTC).replace(tzinfo=None)
        self.zs = _ZipStream(self.generated_at)
        self._pool: ThreadPoolExecutor | None = None
        self._parquet_pool: ThreadPoolExecutor | None = None

    def _path(self, relative: str) -> str:
        return f"{self.plan.root}/{relative}"

    @property
    def pool(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(CSV_WORKERS, thread_name_prefix="vergence-export")
        return self._pool

    @property
    def parquet_pool(self) -> ThreadPoolExecutor:
        if self._parquet_pool is None:
            self._parquet_pool = ThreadPoolExecutor(1, thread_name_prefix="vergence-export-parquet")
        return self._parquet_pool

    # -- the whole archive --------------------------------------------------------------------------
    def generate(self) -> Chunks:
        try:
            yield from self._dataset_files()
            for pid, participant in self.plan.participants.items():
                yield from self._participant(
                    participant, [s for s in self.plan.sessions if s.participant_id == pid]
                )
            yield from self.zs.close()
        except GeneratorExit:
            raise
        except Exception:
            log.exception("export %s failed part-way: the archive is incomplete", self.plan.root)
            raise
        finally:
            for pool in (self._pool, self._parquet_pool):
                if pool is not None:
                    pool.shutdown(wait=True, cancel_futures=True)

    def _dataset_files(self) -> Chunks:
        p, st = self.plan, self.plan.study
        description = {
            "Name": f"Vergence study {st.name!r}"
            + ("" if p.scope == "study" else f", session {p.sessions[0].id}"),
            "DatasetType": "raw",
            "VergenceExportFormat": layout.FORMAT_VERSION,
            "GeneratedAt": _iso(self.generated_at),
            "GeneratedBy": [
                {
                    "Name": "Vergence",
                    "Version": _software_version(),
                    "Description": "operator console for gaze-controlled assistive robotics",
                }
            ],
            "Study": {"id": st.id, "name": st.name, "created_at": st.created_at},
            "Export": {
                "scope": p.scope,
                "session_ids": [s.id for s in p.sessions],
                "participants": len(p.participants),
                "formats": self.formats,
                "csv_compression": "stored" if self.csv_level is None else f"deflate level {self.csv_level}",
            },
            "Layout": "modelled on BIDS; described by GET /api/v1/export-format and the README (Exports)",
        }
        self.zs.add(self._path("dataset_description.json"), _json(description))
        rows = [
            (layout.sub_label(pt.code), pt.id, sum(1 for s in p.sessions if s.participant_id == pid))
            for pid, pt in p.participants.items()
        ]
        self.zs.add(self._path("participants.tsv"), _tsv_header(layout.PARTICIPANTS) + _tsv_rows(rows))
        self.zs.add(self._path("participants.json"), _json(layout.sidecar(layout.PARTICIPANTS)))
        yield from self.zs.chunks()

    # -- a participant --------------------------------------------------------------------------------
    def _participant(self, pt: Participant, sessions: list[SessionRecord]) -> Chunks:
        code = pt.code
        rows = [
            (
                layout.ses_label(s.id),
                s.started_at,
                s.ended_at,
                s.duration_s,
                s.status,
                s.operator,
                s.calibration_id,
                s.recording_dir is not None,
            )
            for s in sessions
        ]
        self.zs.add(
            self._path(layout.participant_file(code, "sessions", "tsv")),
            _tsv_header(layout.SESSIONS) + _tsv_rows(rows),
        )
        self.zs.add(
            self._path(layout.participant_file(code, "sessions", "json")),
            _json(layout.sidecar(layout.SESSIONS)),
        )
        if self.plan.scope == "study":
            loose_tlx = [r for r in self.plan.tlx if r.participant_id == pt.id and r.session_id is None]
            if loose_tlx:
                self._tlx(
                    layout.participant_file(code, "tlx", "tsv"),
                    layout.participant_file(code, "tlx", "json"),
                    loose_tlx,
                )
            for imp in self.plan.emg:
                if imp.participant_id == pt.id and imp.session_id is None:
                    yield from self._envelopes(code, None, imp)
        yield from self.zs.chunks()
        for s in sessions:
            yield from self._session(pt, s)

    # -- a session ------------------------------------------------------------------------------------
    def _session(self, pt: Participant, s: SessionRecord) -> Chunks:
        code = pt.code
        recording, streams = yield from self._streams(code, s)
        for imp in self.plan.emg:
            if imp.session_id == s.id:
                yield from self._envelopes(code, s.id, imp)
        runs = self.store.sessions.list_runs(s.id)
        run_rows = []
        for r in runs:
            onset = (r.started_at - s.started_at).total_seconds()
            duration = None if r.ended_at is None else (r.ended_at - r.started_at).total_seconds()
            run_rows.append(
                (
                    r.id,
                    r.name,
                    r.kind,
                    r.condition,
                    onset,
                    duration,
                    r.started_at,
                    r.ended_at,
                    r.n_trials,
                    r.reaching_run_id,
                    r.summary,
                )
            )
        self._table(code, s.id, "runs", layout.RUNS, _tsv_rows(run_rows))
        yield from self._trials(code, s.id, runs)
        yield from self._events(code, s.id)
        self._tlx(
            layout.session_file(code, s.id, "tlx", "tsv"),
            layout.session_file(code, s.id, "tlx", "json"),
            [r for r in self.plan.tlx if r.session_id == s.id],
        )
        calibration = self._calibration(code, s)
        info: dict[str, Any] = {
            "session_id": s.id,
            "study_id": s.study_id,
            "participant_id": layout.sub_label(code),
            "status": s.status,
            "started_at": s.started_at,
            "ended_at": s.ended_at,
            "duration_s": s.duration_s,
            "operator": s.operator,
            "notes": s.notes,
            "calibration_id": s.calibration_id,
            "calibration": calibration,
            "devices": s.devices,
            "recording": recording,
            "streams": streams,
            "exported_at": _iso(self.generated_at),
        }
        if s.status == "running":
            info["note"] = (
                "the session was still running when exported: streams, runs, trials and events hold "
                "what had been recorded up to exported_at"
            )
        self.zs.add(self._path(layout.session_file(code, s.id, "session", "json")), _json(info))
        yield from self.zs.chunks()

    def _table(
        self, code: str, session_id: int, suffix: str, columns: tuple[layout.Column, ...], body: bytes
    ) -> None:
        self.zs.add(
            self._path(layout.session_file(code, session_id, suffix, "tsv")), _tsv_header(columns) + body
        )
        self.zs.add(
            self._path(layout.session_file(code, session_id, suffix, "json")), _json(layout.sidecar(columns))
        )

    def _trials(self, code: str, session_id: int, runs: list[Any]) -> Chunks:
        with self.zs.open(
            self._path(layout.session_file(code, session_id, "trials", "tsv")), deflate=META_LEVEL
        ) as f:
            f.write(_tsv_header(layout.TRIALS))
            for r in runs:
                trials = self.store.sessions.list_trials(r.id)
                f.write(
                    _tsv_rows(
                        (t.id, r.id, r.name, t.index, t.target, t.started_s, t.ended_s, t.success, t.data)
                        for t in trials
                    )
                )
                yield from self.zs.chunks()
        self.zs.add(
            self._path(layout.session_file(code, session_id, "trials", "json")),
            _json(layout.sidecar(layout.TRIALS)),
        )

    def _events(self, code: str, session_id: int) -> Chunks:
        with self.zs.open(
            self._path(layout.session_file(code, session_id, "events", "tsv")), deflate=META_LEVEL
        ) as f:
            f.write(_tsv_header(layout.EVENTS))
            offset = 0
            while True:
                page = self.store.sessions.list_events(session_id, offset=offset, limit=MAX_PAGE)
                f.write(_tsv_rows((e.t_s, 0.0, e.kind, e.detail, e.id, e.logged_at) for e in page.items))
                offset += len(page.items)
                yield from self.zs.chunks()
                if not page.items or offset >= page.total:
                    break
        self.zs.add(
            self._path(layout.session_file(code, session_id, "events", "json")),
            _json(layout.sidecar(layout.EVENTS)),
        )

    def _tlx(self, tsv: str, sidecar: str, records: list[TlxRecord]) -> None:
        rows = [
            (
                r.id,
                r.created_at,
                r.session_id,
                r.reaching_run_id,
                r.subroutine,
                *(r.ratings.get(k) for k in layout.TLX_SUBSCALES),
                r.raw,
                r.weighted,
                r.pairwise,
            )
            for r in records
        ]
        self.zs.add(self._path(tsv), _tsv_header(layout.TLX) + _tsv_rows(rows))
        self.zs.add(self._path(sidecar), _json(layout.sidecar(layout.TLX)))

    def _calibration(self, code: str, s: SessionRecord) -> dict[str, Any] | None:
        """Write ``_calibration.json``; what session.json says about it."""
        if s.calibration_id is None:
            return None
        name = layout.session_file(code, s.id, "calibration", "json")
        try:
            record = self.store.get_calibration(s.calibration_id)
            report = self.store.calibration_report(s.calibration_id)
        except NotFoundError:
            return {"file": None, "note": f"calibration {s.calibration_id} is no longer stored"}
        self.zs.add(
            self._path(name),
            _json(
                {
                    "calibration_id": record.id,
                    "method": record.method,
                    "status": record.status,
                    "created_at": record.created_at,
                    "n_points": record.n_points,
                    "validation_mean_cm": record.validation_mean_cm,
                    "report": report,
                }
            ),
        )
        return {"file": name, "method": record.method, "status": record.status}

    # -- recorded streams -------------------------------------------------------------------------------
    def _streams(
        self, code: str, s: SessionRecord
    ) -> Generator[bytes, None, tuple[dict[str, Any], dict[str, Any]]]:
        recording: dict[str, Any] = {
            "recorded": s.recording_dir is not None,
            "directory": s.recording_dir,
            "summary": s.recording,
        }
        streams: dict[str, Any] = {}
        if s.recording_dir is None:
            recording["note"] = "the session was started without recording: the archive has no streams"
            return recording, streams
        folder = self.data_dir / s.recording_dir
        if ".." in Path(s.recording_dir).parts or not folder.is_dir():
            recording["note"] = (
                f"the recording directory {s.recording_dir} was not found in the data directory: "
                "the archive has no streams"
            )
            recording["missing_streams"] = _expected_streams(s.recording)
            return recording, streams
        found = list_streams(folder)
        names = [n for n in found if layout.STREAM_NAME.match(n)]
        missing = [n for n in _expected_streams(s.recording) if n not in found]
        recording["missing_streams"] = missing
        if len(names) < len(found):
            recording["skipped_files"] = {
                found[n].name: "not a stream name (letters, digits, underscores): not exported"
                for n in found
                if n not in names
            }
        if missing:
            recording["note"] = (
                f"stream files not found (named in the recording's summary): {', '.join(missing)}"
            )
        for name in names:
            streams[name] = yield from self._stream(code, s, name, found[name])
        return recording, streams

    def _stream(
        self, code: str, s: SessionRecord, name: str, path: Path
    ) -> Generator[bytes, None, dict[str, Any]]:
        """One pass over the recording: each piece goes to the CSV entry and to the Parquet
        row groups (spooled when both formats are asked for, see _ParquetSpool)."""
        source = f"{s.recording_dir}/{path.name}"
        info: dict[str, Any] = {"source": source}
        try:
            it = iter_batches(path)
        except (InputDataError, NotFoundError) as exc:
            info.update(modality=layout.modality(name), rows=0, truncated=True, files=[])
            info["note"] = f"not exported: {exc}"
            return info
        schema, meta = it.schema, it.metadata
        kind = meta.get("kind") if isinstance(meta.get("kind"), str) else None
        info["modality"] = layout.modality(name, kind)
        files = [layout.stream_file(code, s.id, name, fmt, kind) for fmt in self.formats]
        csv_columns = _csv_columns(schema) if "csv" in self.formats else None
        omitted = [c for c in schema.names if csv_columns is not None and c not in csv_columns]
        span: list[float] = []
        prepare = functools.partial(_prepare, schema, csv_columns)
        pieces = _ordered_map(
            self.pool,
            prepare,
            _groups(it, CSV_PIECE_ROWS, CSV_PIECE_BYTES, CSV_PIECE_BATCHES),
            CSV_WORKERS + 1,
        )
        try:
            if csv_columns is None:  # Parquet only: straight into its entry
                yield from self._write_parquet(files[0], schema, (t for t, _ in _observe(pieces, span)))
            else:
                yield from self._csv_and_parquet(files, schema, csv_columns, _observe(pieces, span))
        finally:
            it.close()
        note = None
        if it.truncated:
            note = (
                f"the recording ends in an incomplete message ({it.problem}): exported the "
                f"{it.rows} rows before it"
            )
            if s.status == "running":
                note += " (the session was still running)"
        sidecar = {
            "Stream": name,
            "SamplingFrequency": meta.get("rate_hz"),
            "StartTime": span[0] if span else None,
            "EndTime": span[1] if span else None,
            "RowCount": it.rows,
            "TimeColumn": schema.names[0],
            "Columns": schema.names,
            "Units": meta.get("units", {}),
            "Descriptions": meta.get("description", {}),
            "DataTypes": {f.name: str(f.type) for f in schema},
            "Device": meta.get("device"),
            "Clock": meta.get("clock"),
            "Truncated": it.truncated,
            "Note": note,
            "Files": files,
            "Source": source,
            "RecordingMetadata": meta,
        }
        if omitted:
            sidecar["CsvOmittedColumns"] = omitted
        sidecar_name = layout.stream_file(code, s.id, name, "json", kind)
        self.zs.add(self._path(sidecar_name), _json(sidecar))
        yield from self.zs.chunks()
        info.update(rows=it.rows, truncated=it.truncated, files=[*files, sidecar_name])
        if note:
            info["note"] = note
        return info

    def _csv_and_parquet(
        self,
        files: list[str],
        schema: pa.Schema,
        csv_columns: list[str],
        pieces: Iterable[tuple[pa.Table, pa.Buffer | None]],
    ) -> Chunks:
        spool = _ParquetSpool(schema, self.parquet_pool) if len(files) > 1 else None
        try:
            with self.zs.open(self._path(files[0]), deflate=self.csv_level) as f:
                f.write(_csv_header(pa.schema([schema.field(c) for c in csv_columns])))
                for table, body in pieces:
                    f.write(body)
                    if spool is not None:
                        spool.add(table)
                    yield from self.zs.chunks()
            yield from self.zs.chunks()
            if spool is not None:
                spool.finish()
                with self.zs.open(self._path(files[1])) as f:  # stored: Parquet pages are compressed
                    for block in spool.blocks(CHUNK_BYTES):
                        f.write(block)
                        yield from self.zs.chunks()
                yield from self.zs.chunks()
        finally:
            if spool is not None:
                spool.remove()

    def _write_csv(self, rel: str, table: pa.Table) -> Chunks:
        """A small table (an EMG import's envelopes) as CSV."""
        with self.zs.open(self._path(rel), deflate=self.csv_level) as f:
            f.write(_csv_header(table.schema))
            f.write(_csv_body(table))
        yield from self.zs.chunks()

    def _write_parquet(self, rel: str, schema: pa.Schema, tables: Iterable[pa.Table]) -> Chunks:
        with self.zs.open(self._path(rel)) as f:  # stored: Parquet pages are compressed already
            out = pa.BufferedOutputStream(pa.PythonFile(_EntryFile(f), mode="w"), buffer_size=CHUNK_BYTES)
            writer = _parquet_writer(out, schema)
            groups = _RowGroups()
            try:
                for table in tables:
                    group = groups.add(table)
                    if group is not None:
                        writer.write_table(group, row_group_size=group.num_rows)
                        yield from self.zs.chunks()
                group = groups.flush()
                if group is not None:
                    writer.write_table(group, row_group_size=group.num_rows)
            finally:
                writer.close()
                out.close()
        yield from self.zs.chunks()

    # -- imported EMG ---------------------------------------------------------------------------------
    def _envelopes(self, code: str, session_id: int | None, imp: EmgImportRecord) -> Chunks:
        t, series = self.store.emg_envelopes(imp.id)
        order = [m for m in imp.muscles if m in series] + sorted(m for m in series if m not in imp.muscles)
        arrays: dict[str, Any] = {"t_s": pa.array(t, pa.float64())}
        for m in order:
            v = np.asarray(series[m], dtype=np.float64)
            v32 = v.astype(np.float32)
            # Stored as float32: written as float32 when that is exact (shorter CSV).
            arrays[m] = (
                pa.array(v32) if np.array_equal(v32.astype(np.float64), v, equal_nan=True) else pa.array(v)
            )
        units = {"t_s": "s", **dict.fromkeys(order, "fraction of MVC")}
        descriptions = {
            "t_s": "seconds since the session started (the EMG recording aligned to the session clock)",
            **{m: f"{m}: RMS envelope normalised to its MVC level" for m in order if m != "global"},
        }
        if "global" in order:
            descriptions["global"] = "global activity: the mean over muscles of the normalised envelopes"
        table = pa.table(arrays)
        files: list[str] = []
        for fmt in self.formats:
            rel = layout.envelope_file(code, session_id, imp.id, fmt)
            files.append(rel)
            if fmt == "csv":
                yield from self._write_csv(rel, table)
            else:
                yield from self._write_parquet(rel, table.schema, [table])
        rate = None
        if len(t) >= 2:
            step = float(np.median(np.diff(t)))
            rate = round(1.0 / step, 6) if step > 0 else None
        sidecar = {
            "ImportId": imp.id,
            "SessionId": imp.session_id,
            "ImportedAt": imp.created_at,
            "SourceFile": imp.source_name,
            "SamplingFrequency": rate,
            "OriginalSamplingFrequency": imp.rate_hz,
            "OriginalSampleCount": imp.n_samples,
            "StartTime": float(t[0]) if len(t) else None,
            "RowCount": int(len(t)),
            "Columns": table.schema.names,
            "Units": units,
            "Descriptions": descriptions,
            "Muscles": imp.muscles,
            "MVC": imp.mvc,
            "MVCSource": imp.mvc_source,
            "RunWindows": [{"name": n, "start_s": a, "end_s": b} for n, a, b in imp.runs],
            "RunMeans": imp.summary,
            "Files": files,
        }
        self.zs.add(self._path(layout.envelope_file(code, session_id, imp.id, "json")), _json(sidecar))
        yield from self.zs.chunks()


def _observe(
    pieces: Iterable[tuple[pa.Table, pa.Buffer | None]], span: list[float]
) -> Iterator[tuple[pa.Table, pa.Buffer | None]]:
    """Pass pieces on, keeping the first and last t_s seen in ``span``."""
    for table, body in pieces:
        if table.num_rows:
            t = table.column(0)
            span[:] = [span[0] if span else t[0].as_py(), t[-1].as_py()]
        yield table, body


def _expected_streams(summary: dict[str, Any] | None) -> list[str]:
    """Stream names the recording's summary lists (``{"streams": {name: ...}}`` or a list)."""
    streams = (summary or {}).get("streams")
    if isinstance(streams, dict):
        return sorted(str(k) for k in streams)
    if isinstance(streams, list):
        names = [
            s if isinstance(s, str) else s.get("stream") or s.get("name")
            for s in streams
            if isinstance(s, str | dict)
        ]
        return sorted(str(n) for n in names if n)
    return []
