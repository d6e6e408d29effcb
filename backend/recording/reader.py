"""Reading recordings back, including those a crash cut short.

A stream file is an Arrow IPC stream: the schema, record batches, and (when the writer
closed it) the end-of-stream marker. A crash can leave one torn batch at the end; the
readers return every complete batch before it and say ``truncated`` instead of
raising. A file that is not a Vergence recording (not Arrow IPC, no ``vergence``
metadata, no leading ``t_s`` column) raises ``InputDataError``.

- ``read_stream(path)``: the table (logs a warning when the tail was torn);
- ``read_stream_report(path)``: the table with its ``truncated``/``closed`` flags;
- ``iter_batches(path)``: batch by batch; the iterator carries the flags once exhausted;
- ``stream_metadata(path)``: the ``vergence`` metadata only (reads the schema message);
- ``list_streams(directory)``, ``describe_recording(directory)``: a session's streams.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.ipc as ipc

from backend.errors import InputDataError, NotFoundError
from backend.recording.streams import FILE_SUFFIX, METADATA_KEY
from backend.recording.writer import EOS

log = logging.getLogger(__name__)

_READ_ERRORS = (pa.ArrowException, OSError, ValueError, EOFError)


def _not_recording(path: Path, why: str) -> InputDataError:
    return InputDataError(f"{path} is not a Vergence recording stream ({why})")


def _parse_metadata(path: Path, schema: pa.Schema) -> dict[str, Any]:
    raw = (schema.metadata or {}).get(METADATA_KEY)
    if raw is None:
        raise _not_recording(path, "an Arrow stream without the 'vergence' schema metadata")
    try:
        meta = json.loads(raw)
    except ValueError:
        raise _not_recording(path, "its 'vergence' metadata is not JSON") from None
    if not isinstance(meta, dict) or "stream" not in meta:
        raise _not_recording(path, "its 'vergence' metadata does not name the stream")
    if len(schema) == 0 or schema.field(0).name != "t_s" or schema.field(0).type != pa.float64():
        raise _not_recording(path, "its first column is not t_s (float64)")
    return meta


class BatchIterator(Iterator[pa.RecordBatch]):
    """The complete record batches of one stream file, oldest first.

    ``schema`` and ``metadata`` are known at once; ``truncated`` (a torn or damaged tail
    was dropped), ``closed`` (the writer ended the stream), ``valid_bytes`` and
    ``problem`` are final once the iterator is exhausted.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise NotFoundError(f"no recording stream at {self.path}")
        self.file_bytes = self.path.stat().st_size
        if self.file_bytes == 0:
            raise _not_recording(self.path, "an empty file; a stream file always begins with its schema")
        self._source = pa.memory_map(str(self.path), "r")
        try:
            self._reader = ipc.MessageReader.open_stream(self._source)
            message = self._reader.read_next_message()
            if message.type != "schema":
                raise _not_recording(self.path, f"its first Arrow message is a {message.type}, not a schema")
            self.schema: pa.Schema = ipc.read_schema(message)
        except InputDataError:
            self._source.close()
            raise
        except (StopIteration, *_READ_ERRORS) as exc:
            self._source.close()
            raise _not_recording(
                self.path, f"not an Arrow IPC stream, or damaged before its first sample: {exc}"
            ) from None
        try:
            self.metadata = _parse_metadata(self.path, self.schema)
        except InputDataError:
            self._source.close()
            raise
        self.valid_bytes = self._source.tell()
        self.batches = 0
        self.rows = 0
        self.truncated = False
        self.closed = False
        self.problem: str | None = None
        self._done = False

    def __iter__(self) -> BatchIterator:
        return self

    def __next__(self) -> pa.RecordBatch:
        if self._done:
            raise StopIteration
        try:
            message = self._reader.read_next_message()
            if message.type != "record batch":
                raise ValueError(f"unexpected {message.type} message")
            batch = ipc.read_record_batch(message, self.schema)
        except StopIteration:
            self._finish(None)
            raise
        except _READ_ERRORS as exc:
            self._finish(f"{type(exc).__name__}: {exc}")
            raise StopIteration from None
        self.valid_bytes = self._source.tell()
        self.batches += 1
        self.rows += batch.num_rows
        return batch

    def _finish(self, problem: str | None) -> None:
        self._done = True
        rest = self.file_bytes - self.valid_bytes
        if rest == len(EOS):
            self._source.seek(self.valid_bytes)
            self.closed = self._source.read(len(EOS)) == EOS
        self.truncated = rest > 0 and not self.closed
        if self.truncated:
            self.problem = problem or f"{rest} byte(s) after the last complete batch"
        self._source.close()

    def close(self) -> None:
        if not self._done:
            self._done = True
            self._source.close()


@dataclass(frozen=True)
class StreamReport:
    """One stream file read back: the table and what the reader found."""

    path: Path
    table: pa.Table
    metadata: dict[str, Any]
    batches: int
    truncated: bool  # a torn or damaged tail was dropped (a crash mid-write)
    closed: bool  # the writer ended the stream (end-of-stream marker)
    valid_bytes: int
    file_bytes: int
    problem: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return str(self.metadata.get("stream", self.path.stem))

    @property
    def rows(self) -> int:
        return int(self.table.num_rows)


def iter_batches(path: Path | str) -> BatchIterator:
    return BatchIterator(path)


def read_stream_report(path: Path | str) -> StreamReport:
    it = BatchIterator(path)
    batches = list(it)
    table = pa.Table.from_batches(batches, schema=it.schema)
    return StreamReport(
        it.path,
        table,
        it.metadata,
        it.batches,
        it.truncated,
        it.closed,
        it.valid_bytes,
        it.file_bytes,
        it.problem,
    )


def read_stream(path: Path | str) -> pa.Table:
    """Every complete batch of the stream as one table (``read_stream_report`` for the flags)."""
    report = read_stream_report(path)
    if report.truncated:
        log.warning(
            "%s: torn tail dropped after %d complete batch(es): %s",
            report.path,
            report.batches,
            report.problem,
        )
    return report.table


def stream_metadata(path: Path | str) -> dict[str, Any]:
    it = BatchIterator(path)
    it.close()
    return it.metadata


def list_streams(directory: Path | str) -> dict[str, Path]:
    """The stream files of a recording directory, by stream name (sorted)."""
    d = Path(directory)
    if not d.is_dir():
        raise NotFoundError(f"no recording directory at {d}")
    return {
        p.name[: -len(FILE_SUFFIX)]: p
        for p in sorted(d.iterdir())
        if p.name.endswith(FILE_SUFFIX) and not p.name.startswith(".") and p.is_file()
    }


def _describe_stream(path: Path) -> dict[str, Any]:
    try:
        it = BatchIterator(path)
    except InputDataError as exc:
        return {"error": str(exc), "bytes": path.stat().st_size}
    first = last = math.nan
    previous = -math.inf
    monotonic = True
    for batch in it:
        if batch.num_rows == 0:
            continue
        t = batch.column(0).to_numpy(zero_copy_only=False)
        if math.isnan(first):
            first = float(t[0])
        last = float(t[-1])
        if monotonic and (t[0] < previous or (len(t) > 1 and bool((t[1:] < t[:-1]).any()))):
            monotonic = False
        previous = float(t[-1])
    rows = it.rows
    span = last - first if rows else math.nan
    meta = it.metadata
    return {
        "kind": meta.get("kind"),
        "rows": rows,
        "first_t_s": None if rows == 0 else first,
        "last_t_s": None if rows == 0 else last,
        "duration_s": None if rows == 0 else span,
        "rate_hz": (rows - 1) / span if rows >= 2 and span > 0 else None,
        "nominal_rate_hz": meta.get("rate_hz"),
        "monotonic": monotonic,
        "truncated": it.truncated,
        "closed": it.closed,
        "problem": it.problem,
        "batches": it.batches,
        "bytes": it.file_bytes,
        "columns": list(it.schema.names),
        "units": meta.get("units", {}),
        "device": meta.get("device", ""),
        "error": None,
    }


def describe_recording(directory: Path | str) -> dict[str, Any]:
    """A summary for tools and pages: per stream rows, first/last t_s, effective rate, flags, bytes.

    A file that is not a recording stream is listed with its ``error`` instead of raising.
    """
    d = Path(directory)
    streams = {name: _describe_stream(path) for name, path in list_streams(d).items()}
    return {
        "directory": str(d),
        "streams": streams,
        "total_bytes": sum(s["bytes"] for s in streams.values()),
        "truncated": any(s.get("truncated") for s in streams.values()),
        "errors": sorted(name for name, s in streams.items() if s.get("error")),
    }
