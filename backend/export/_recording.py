"""Reading recorded streams for export (private: replaced by backend.recording once it lands).

The recording format is fixed: one Arrow IPC *streaming-format* file per stream,
``<data_dir>/<recording_dir>/<stream>.arrows``, column ``t_s`` (float64, seconds since the
session started) first, and the schema metadata key ``b"vergence"`` holding JSON
``{"stream", "rate_hz", "clock", "units", "description", "device"}``. A file may end in a
torn message after a crash (or while its session still runs): everything before the first
incomplete message is valid, so reading stops there and says so.

Files are read with ordinary reads (``pyarrow.OSFile``), not memory-mapped, so that reading
a long stream does not leave the whole file resident in the exporting process.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.ipc as ipc

SUFFIX = ".arrows"
METADATA_KEY = b"vergence"


class UnreadableStream(Exception):
    """A stream file whose schema cannot be read (empty, or torn inside its first message)."""


def list_streams(recording_dir: Path) -> list[str]:
    """The streams recorded in a directory (file names without ``.arrows``), sorted."""
    return sorted(p.name[: -len(SUFFIX)] for p in recording_dir.glob(f"*{SUFFIX}") if p.is_file())


def stream_metadata(schema: pa.Schema) -> dict[str, Any]:
    """The stream's ``vergence`` metadata (empty when absent or not JSON)."""
    raw = (schema.metadata or {}).get(METADATA_KEY)
    if raw is None:
        return {}
    try:
        meta = json.loads(raw)
    except ValueError:
        return {}
    return meta if isinstance(meta, dict) else {}


class StreamReader:
    """One stream file, read batch by batch up to its last complete message.

    ``max_batches`` stops after that many batches: a second pass over a file that is still
    being appended to then reads exactly what the first pass read. After iterating,
    ``n_batches``, ``n_rows``, ``truncated`` and ``error`` say what was read.
    """

    def __init__(self, path: Path, max_batches: int | None = None) -> None:
        self.path = path
        self.max_batches = max_batches
        self.n_batches = 0
        self.n_rows = 0
        self.truncated = False
        self.error: str | None = None
        self._file = pa.OSFile(str(path), "rb")
        try:
            self._reader = ipc.open_stream(self._file)
        except (pa.ArrowException, OSError) as exc:
            self._file.close()
            raise UnreadableStream(f"{path.name}: its schema cannot be read ({exc})") from None
        self.schema: pa.Schema = self._reader.schema
        self.metadata = stream_metadata(self.schema)

    def __iter__(self) -> Iterator[pa.RecordBatch]:
        try:
            while self.max_batches is None or self.n_batches < self.max_batches:
                try:
                    batch = self._reader.read_next_batch()
                except StopIteration:
                    break
                except (pa.ArrowException, OSError) as exc:
                    self.truncated, self.error = True, str(exc)
                    break
                self.n_batches += 1
                self.n_rows += batch.num_rows
                yield batch
        finally:
            self.close()

    def close(self) -> None:
        self._file.close()
