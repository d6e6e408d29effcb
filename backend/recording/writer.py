"""Append-only, crash-safe stream files: ``Recording`` and its ``StreamWriter``s.

Appends never touch the disk: they put the row (or block) on one bounded in-memory
queue per ``Recording`` and return. One writer thread per recording drains the queue
at least every ``flush_interval_s`` (40 ms by default), turns each stream's new
samples into one Arrow record batch and hands it to the OS with a single ``write()``
on a file opened ``O_APPEND``. A write that returned survives a SIGKILL of the
process, so a killed server loses at most the samples of the last interval (well
under 100 ms); ``fsync`` runs at most once a second (power loss) and at close.

Files are never rewritten or truncated. A stream file appears only with its schema
complete (written and fsynced under a temporary name, then hard-linked into place,
which fails rather than overwrite), so every ``<stream>.arrows`` starts with a whole
schema and every crash leaves a readable prefix of whole batches plus at most one
torn batch at the end, which the reader drops and reports.

A full queue (the disk stalled for longer than the queue holds) drops the sample,
counts it per stream and logs it; it is never silent.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
import uuid
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa

from backend.errors import ConflictError, InputDataError
from backend.recording.streams import FILE_SUFFIX, StreamSpec, check_stream_name, stream_spec

log = logging.getLogger(__name__)

EOS = b"\xff\xff\xff\xff\x00\x00\x00\x00"  # the Arrow IPC end-of-stream marker

_UNSET: Any = object()
_CLOSE = object()  # queue marker: close this stream after its pending samples


def _write_all(fd: int, data: Any) -> None:
    view = memoryview(data).cast("B")
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover (platforms without directory fds)
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _numpy_dtype(t: pa.DataType) -> Any:
    if pa.types.is_floating(t) or pa.types.is_integer(t) or pa.types.is_boolean(t):
        return t.to_pandas_dtype()
    return None


class StreamWriter:
    """One stream of a ``Recording``. Thread-safe; ``append*`` only enqueue."""

    def __init__(
        self, recording: Recording, name: str, kind: str, path: Path, schema: pa.Schema, fd: int
    ) -> None:
        self.recording = recording
        self.name = name
        self.kind = kind
        self.path = path
        self.schema = schema
        self.columns: tuple[str, ...] = tuple(schema.names)
        self._fields = tuple(schema)
        self._dtypes = tuple(_numpy_dtype(f.type) for f in self._fields)
        self._fd: int | None = fd
        self._closing = False  # no more appends (set under the recording's lock)
        # Counters (samples). appended: accepted onto the queue; written: handed to the OS;
        # dropped: queue full; rejected: values that did not fit the schema; lost: write failed.
        self.appended = 0
        self.written = 0
        self.dropped = 0
        self.rejected = 0
        self.lost = 0
        self.batches = 0
        self.bytes_written = 0
        self._unsynced = False
        self._failed: str | None = None

    # -- producer side --------------------------------------------------------------------
    def append(self, row: Sequence[Any] | Mapping[str, Any]) -> None:
        """One sample: values in column order (``columns``, ``t_s`` first) or a dict by column name."""
        if isinstance(row, Mapping):
            try:
                values = tuple(row[c] for c in self.columns)
            except KeyError as exc:
                raise InputDataError(f"stream {self.name!r}: row lacks column {exc.args[0]!r}") from None
        else:
            values = tuple(row)
            if len(values) != len(self.columns):
                raise InputDataError(
                    f"stream {self.name!r}: a row has {len(self.columns)} values ({', '.join(self.columns)}), got {len(values)}"
                )
        self.recording._enqueue(self, values, 1)

    def append_columns(self, columns: Mapping[str, Any]) -> None:
        """A block of samples: one equal-length array per column (every column, ``t_s`` included)."""
        missing = [c for c in self.columns if c not in columns]
        extra = [c for c in columns if c not in self.columns]
        if missing or extra:
            raise InputDataError(
                f"stream {self.name!r}: a block needs exactly the columns {', '.join(self.columns)}"
                + (f"; missing {', '.join(missing)}" if missing else "")
                + (f"; unknown {', '.join(map(str, extra))}" if extra else "")
            )
        block: dict[str, Any] = {}
        n: int | None = None
        for name, dtype in zip(self.columns, self._dtypes, strict=True):
            value = columns[name]
            try:
                # A copy: the caller may reuse its buffer as soon as we return.
                arr = np.array(value, dtype=dtype, copy=True) if dtype is not None else list(value)
            except (TypeError, ValueError) as exc:
                raise InputDataError(
                    f"stream {self.name!r}: column {name!r} does not fit its type ({exc})"
                ) from None
            if isinstance(arr, np.ndarray) and arr.ndim != 1:
                raise InputDataError(f"stream {self.name!r}: column {name!r} must be one-dimensional")
            if n is None:
                n = len(arr)
            elif len(arr) != n:
                raise InputDataError(f"stream {self.name!r}: columns of a block must have equal lengths")
            block[name] = arr
        if n:
            self.recording._enqueue(self, block, n)

    def close(self) -> None:
        """Write what is queued, then the end-of-stream marker; later appends are refused."""
        self.recording._close_stream(self)

    @property
    def closed(self) -> bool:
        return self._closing

    def stats(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "appended": self.appended,
            "written": self.written,
            "dropped": self.dropped,
            "rejected": self.rejected,
            "lost": self.lost,
            "batches": self.batches,
            "bytes": self.bytes_written,
            "failed": self._failed,
        }

    # -- writer thread side ---------------------------------------------------------------
    def _arrays(self, segments: list[Any]) -> tuple[list[pa.Array] | None, int]:
        """Arrays for the pending segments (lists of rows, column blocks); rejects what does not fit."""
        pieces: list[list[pa.Array]] = [[] for _ in self.columns]
        total = 0
        for seg in segments:
            for arrays, n in self._segment_arrays(seg):
                for k, a in enumerate(arrays):
                    pieces[k].append(a)
                total += n
        if total == 0:
            return None, 0
        return [p[0] if len(p) == 1 else pa.concat_arrays(p) for p in pieces], total

    def _segment_arrays(self, seg: Any) -> list[tuple[list[pa.Array], int]]:
        if isinstance(seg, dict):
            try:
                return [
                    (
                        [
                            pa.array(seg[c], type=f.type)
                            for c, f in zip(self.columns, self._fields, strict=True)
                        ],
                        len(seg["t_s"]),
                    )
                ]
            except (pa.ArrowException, TypeError, ValueError, OverflowError) as exc:
                self._reject(len(seg["t_s"]), exc)
                return []
        try:
            cols = list(zip(*seg, strict=True))
            return [
                ([pa.array(col, type=f.type) for col, f in zip(cols, self._fields, strict=True)], len(seg))
            ]
        except (pa.ArrowException, TypeError, ValueError, OverflowError):
            pass
        good = []  # keep the rows that fit, reject only the others
        for row in seg:
            try:
                good.append(([pa.array([v], type=f.type) for v, f in zip(row, self._fields, strict=True)], 1))
            except (pa.ArrowException, TypeError, ValueError, OverflowError) as exc:
                self._reject(1, exc)
        return good

    def _reject(self, n: int, exc: BaseException) -> None:
        if self.rejected == 0:
            log.error(
                "recording stream %s: %d sample(s) rejected, values do not fit the schema: %s",
                self.name,
                n,
                exc,
            )
        self.rejected += n

    def _write_segments(self, segments: list[Any]) -> None:
        arrays, n = self._arrays(segments)
        if arrays is None:
            return
        if self._fd is None or self._failed is not None:
            self.lost += n
            return
        try:
            batch = pa.RecordBatch.from_arrays(arrays, schema=self.schema)
            data = batch.serialize()
            _write_all(self._fd, data)
        except OSError as exc:
            self._failed = f"{type(exc).__name__}: {exc}"
            self.lost += n
            log.error(
                "recording stream %s: writing %s failed (%s); later samples of this stream are lost",
                self.name,
                self.path,
                exc,
            )
            return
        self.written += n
        self.batches += 1
        self.bytes_written += data.size
        self._unsynced = True

    def _fsync(self) -> None:
        if self._fd is not None and self._unsynced:
            try:
                os.fsync(self._fd)
            except OSError as exc:  # pragma: no cover
                log.warning("recording stream %s: fsync failed: %s", self.name, exc)
            self._unsynced = False

    def _finish(self) -> None:
        if self._fd is None:
            return
        try:
            if self._failed is None:
                _write_all(self._fd, EOS)
                self.bytes_written += len(EOS)
            os.fsync(self._fd)
        except OSError as exc:
            log.error("recording stream %s: closing %s failed: %s", self.name, self.path, exc)
        finally:
            os.close(self._fd)
            self._fd = None


_arrow_warm = False


def _warm_up_arrow() -> None:
    """Convert once before the first flush. Where pandas is installed, pyarrow imports it on its
    first conversion of Python values (1.5 s on our 2-core machine with pandas 3): inside the
    writer thread, that would hold the first flush far past the 100 ms a crash may lose."""
    global _arrow_warm
    if not _arrow_warm:
        pa.array([0.0], type=pa.float64())
        _arrow_warm = True


class Recording:
    """A session's recordings: one ``<stream>.arrows`` per stream in ``directory``.

    ``t0_unix_s``: the wall-clock (Unix) time of the session's t_s = 0, when known, stored
    in every stream's metadata. Use as a context manager or call ``close()``.
    """

    def __init__(
        self,
        directory: Path | str,
        *,
        flush_interval_s: float = 0.04,
        fsync_interval_s: float = 1.0,
        max_pending_samples: int = 1_000_000,
        t0_unix_s: float | None = None,
        device: str = "",
    ) -> None:
        if not 0.001 <= flush_interval_s <= 0.05:
            raise ValueError("flush_interval_s must be between 1 and 50 ms (crash safety needs <= 50 ms)")
        if max_pending_samples < 1:
            raise ValueError("max_pending_samples must be positive")
        _warm_up_arrow()
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.flush_interval_s = flush_interval_s
        self.fsync_interval_s = fsync_interval_s
        self.max_pending_samples = max_pending_samples
        self.t0_unix_s = t0_unix_s
        self.device = device
        self._streams: dict[str, StreamWriter] = {}
        self._lock = threading.Lock()  # queue, counters, stream table
        self._queue: deque[tuple[StreamWriter, Any, int]] = deque()
        self._pending = 0
        self._max_pending_seen = 0
        self._closed = False
        self._drop_logged_s = -1e9
        self._dropped_since_log = 0
        self._cycle_started = 0
        self._cycle_done = 0
        self._cycle_cond = threading.Condition(threading.Lock())
        self._wake = threading.Event()
        # Writer-thread statistics: seconds between consecutive write cycles, and per cycle.
        self.cycle_intervals_s: deque[float] = deque(maxlen=200_000)
        self.cycle_durations_s: deque[float] = deque(maxlen=200_000)
        self.fsyncs = 0
        self._thread = threading.Thread(
            target=self._run, name=f"vergence-recording-{self.directory.name}", daemon=True
        )
        self._thread.start()

    def __enter__(self) -> Recording:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- streams ----------------------------------------------------------------------------
    def open_stream(
        self,
        name: str,
        *,
        kind: str | None = None,
        rate_hz: float | None = _UNSET,
        device: str | None = None,
        **params: Any,
    ) -> StreamWriter:
        """Create ``<name>.arrows`` for a standard stream (``kind``, default ``name``, from ``STREAMS``).

        ``rate_hz``: the nominal rate (default: the spec's; None: irregular). Parametric
        streams take their parameters here (``joints=`` for robot_state, ``channels=`` and
        ``unit=`` for emg). An existing stream file is never overwritten: ``ConflictError``.
        """
        check_stream_name(name)
        spec: StreamSpec = stream_spec(kind or name)
        schema = spec.schema(
            stream=name,
            rate_hz=spec.rate_hz if rate_hz is _UNSET else rate_hz,
            device=self.device if device is None else device,
            extra={"t0_unix_s": self.t0_unix_s},
            **params,
        )
        path = self.directory / f"{name}{FILE_SUFFIX}"
        with self._lock:
            if self._closed:
                raise ConflictError("this recording is closed")
            if name in self._streams:
                raise ConflictError(f"stream {name!r} is already open in this recording")
            fd = _create_stream_file(path, schema)
            writer = StreamWriter(self, name, spec.name, path, schema, fd)
            self._streams[name] = writer
        return writer

    @property
    def streams(self) -> dict[str, StreamWriter]:
        return dict(self._streams)

    def stream(self, name: str) -> StreamWriter:
        try:
            return self._streams[name]
        except KeyError:
            raise InputDataError(f"stream {name!r} is not open in this recording") from None

    @property
    def dropped(self) -> int:
        """Samples dropped because the queue was full (all streams)."""
        return sum(w.dropped for w in list(self._streams.values()))

    @property
    def closed(self) -> bool:
        return self._closed

    def stats(self) -> dict[str, Any]:
        return {
            "directory": str(self.directory),
            "pending": self._pending,
            "max_pending": self._max_pending_seen,
            "dropped": self.dropped,
            "cycles": self._cycle_done,
            "fsyncs": self.fsyncs,
            "streams": {name: w.stats() for name, w in list(self._streams.items())},
        }

    # -- producer side --------------------------------------------------------------------
    def _enqueue(self, writer: StreamWriter, payload: Any, n: int) -> None:
        with self._lock:
            if writer._closing:
                raise ConflictError(f"stream {writer.name!r} is closed: nothing more can be appended")
            if self._pending + n > self.max_pending_samples:
                writer.dropped += n
                self._dropped_since_log += n
                now = time.monotonic()
                if now - self._drop_logged_s < 1.0:
                    return
                self._drop_logged_s = now
                count, self._dropped_since_log = self._dropped_since_log, 0
            else:
                self._queue.append((writer, payload, n))
                self._pending += n
                writer.appended += n
                if self._pending > self._max_pending_seen:
                    self._max_pending_seen = self._pending
                return
        log.error(
            "recording %s: queue full (%d samples pending): dropped %d sample(s) of %s (total dropped %d); the disk is not keeping up",
            self.directory,
            self.max_pending_samples,
            count,
            writer.name,
            self.dropped,
        )

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until everything appended before this call has been handed to the OS."""
        with self._lock:
            target = self._cycle_started + 1
        self._wake.set()
        with self._cycle_cond:
            return self._cycle_cond.wait_for(
                lambda: self._cycle_done >= target or not self._thread.is_alive(), timeout_s
            )

    def _close_stream(self, writer: StreamWriter) -> None:
        with self._lock:
            if writer._closing:
                return
            writer._closing = True
            self._queue.append((writer, _CLOSE, 0))
        self.flush()

    def close(self, timeout_s: float = 10.0) -> None:
        """Write everything queued, end every stream (EOS marker), fsync and close the files."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for w in self._streams.values():
                if not w._closing:
                    w._closing = True
                    self._queue.append((w, _CLOSE, 0))
        self._wake.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.error(
                "recording %s: the writer thread did not finish within %.0f s", self.directory, timeout_s
            )
            return
        _fsync_dir(self.directory)
        if self.dropped:
            log.warning(
                "recording %s closed: %d sample(s) were dropped (queue full)", self.directory, self.dropped
            )

    # -- writer thread ------------------------------------------------------------------------
    def _run(self) -> None:
        last_cycle = time.monotonic()
        last_fsync = last_cycle
        while True:
            delay = last_cycle + self.flush_interval_s - time.monotonic()
            if delay > 0:
                self._wake.wait(delay)
            self._wake.clear()
            start = time.monotonic()
            self.cycle_intervals_s.append(start - last_cycle)
            last_cycle = start
            with self._lock:
                items, self._queue = self._queue, deque()
                self._pending = 0
                self._cycle_started += 1
                closing = self._closed
            try:
                self._write(items)
                if start - last_fsync >= self.fsync_interval_s:
                    last_fsync = start
                    for w in list(self._streams.values()):
                        w._fsync()
                    self.fsyncs += 1
            except Exception:  # the writer thread must not die: log and carry on
                log.exception("recording %s: write cycle failed", self.directory)
            self.cycle_durations_s.append(time.monotonic() - start)
            with self._cycle_cond:
                self._cycle_done += 1
                self._cycle_cond.notify_all()
            if closing:
                with self._lock:
                    if not self._queue:
                        break
        for w in list(self._streams.values()):
            w._finish()

    def _write(self, items: deque[tuple[StreamWriter, Any, int]]) -> None:
        # Per stream, in arrival order: runs of rows become one list, blocks stay blocks.
        pending: dict[StreamWriter, list[Any]] = {}
        to_close: list[StreamWriter] = []
        for writer, payload, _ in items:
            if payload is _CLOSE:
                to_close.append(writer)
                continue
            segments = pending.setdefault(writer, [])
            if isinstance(payload, dict):
                segments.append(payload)
            elif segments and isinstance(segments[-1], list):
                segments[-1].append(payload)
            else:
                segments.append([payload])
        for writer, segments in pending.items():
            writer._write_segments(segments)
        for writer in to_close:
            writer._finish()


def _create_stream_file(path: Path, schema: pa.Schema) -> int:
    """A new stream file holding the whole schema, or ConflictError if the stream exists.

    Written and fsynced under a temporary name, then hard-linked to ``path`` (which fails if
    ``path`` exists, so nothing is ever overwritten): ``path`` never exists without its schema.
    """
    if path.exists():
        raise ConflictError(
            f"{path} exists: a recorded stream is never overwritten; record into a new directory"
        )
    header = schema.serialize()
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(tmp, flags, 0o644)
    try:
        _write_all(fd, header)
        os.fsync(fd)
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise ConflictError(
                f"{path} exists: a recorded stream is never overwritten; record into a new directory"
            ) from None
        except OSError:
            # A file system without hard links: create the name exclusively instead (a crash
            # within the next microseconds could then leave it without a complete schema).
            os.close(fd)
            fd = -1
            try:
                fd = os.open(path, flags, 0o644)
            except FileExistsError:
                raise ConflictError(f"{path} exists: a recorded stream is never overwritten") from None
            _write_all(fd, header)
            os.fsync(fd)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        raise
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    _fsync_dir(path.parent)
    return fd
