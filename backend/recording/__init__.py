"""Session recordings: every stream of a session, append-only and crash-safe.

A session's recordings live in one directory, one Arrow IPC stream file per stream
(``<stream>.arrows``); see ``streams`` for the standard streams and their metadata,
``writer`` for the crash-safety guarantees and ``reader`` for reading them back.
"""

from backend.recording.reader import (
    BatchIterator,
    StreamReport,
    describe_recording,
    iter_batches,
    list_streams,
    read_stream,
    read_stream_report,
    stream_metadata,
)
from backend.recording.streams import STREAMS, Column, StreamSpec
from backend.recording.writer import Recording, StreamWriter

__all__ = [
    "STREAMS",
    "BatchIterator",
    "Column",
    "Recording",
    "StreamReport",
    "StreamSpec",
    "StreamWriter",
    "describe_recording",
    "iter_batches",
    "list_streams",
    "read_stream",
    "read_stream_report",
    "stream_metadata",
]
