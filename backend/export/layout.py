"""The export archive's layout, modelled on BIDS: names, table columns and a description.

A study export is a folder ``vergence-study-<study>/`` (a session export
``vergence-study-<study>-ses-<session>/``, the same layout holding one session). It has BIDS'
top-level files (``dataset_description.json``, ``participants.tsv``), one folder per
participant (``sub-<code>``, the pseudonymous code, never a name) and one per session
(``ses-<session id>``). Recorded streams go to one folder per modality (``eyetrack/``,
``motion/``, ``emg/``, ``beh/``; ``misc/`` for a stream this version does not know), each as
CSV and/or Parquet with a JSON sidecar. Every TSV file has a JSON sidecar describing its
columns. Missing values in TSV files are ``n/a``; times are UTC, ISO 8601 with ``Z``.

Deviations from BIDS, on purpose: file names keep Vergence's stream names
(``..._gaze_binocular.csv``), streams are CSV/Parquet instead of ``.tsv.gz``, and a participant
code keeps the ``-``, ``_`` or ``.`` it may contain (BIDS labels are letters and digits only:
use such codes for BIDS tools).

The description (:data:`FILES`, :func:`describe`, :func:`tree`) is what the README shows and
``GET /api/v1/export-format`` returns; the archive writer uses the name functions below, and
the tests check every exported file against :func:`pattern`.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from typing import Any

FORMAT_VERSION = "1.0"
FORMATS: tuple[str, ...] = ("csv", "parquet")

# Which folder a recorded stream goes to (BIDS modality names where one fits).
MODALITIES: dict[str, str] = {
    "gaze_binocular": "eyetrack",
    "gaze_3d": "eyetrack",
    "plane_gaze": "eyetrack",
    "head_pose": "motion",
    "robot_state": "motion",
    "emg": "emg",
    "events": "beh",
}
OTHER_MODALITY = "misc"

# A stream's name (its recording's file name): letters, digits and underscores.
STREAM_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_]*$")

ROOT = "vergence-study-<study>/"
SESSION_ROOT = "vergence-study-<study>-ses-<session>/"


# -- names -----------------------------------------------------------------------------------
def root_name(study_id: int, session_id: int | None = None) -> str:
    """The archive's top folder (without the slash); also the download's file name stem."""
    return f"vergence-study-{study_id}" + ("" if session_id is None else f"-ses-{session_id}")


def sub_label(code: str) -> str:
    return f"sub-{code}"


def ses_label(session_id: int) -> str:
    return f"ses-{session_id}"


def modality(stream: str, kind: str | None = None) -> str:
    """The folder of a stream: by its kind (the recording's standard stream it is), else its name."""
    return MODALITIES.get(kind or stream, MODALITIES.get(stream, OTHER_MODALITY))


def participant_file(code: str, suffix: str, ext: str) -> str:
    return f"sub-{code}/sub-{code}_{suffix}.{ext}"


def session_dir(code: str, session_id: int) -> str:
    return f"sub-{code}/ses-{session_id}"


def session_file(code: str, session_id: int, suffix: str, ext: str) -> str:
    return f"{session_dir(code, session_id)}/sub-{code}_ses-{session_id}_{suffix}.{ext}"


def stream_file(code: str, session_id: int, stream: str, ext: str, kind: str | None = None) -> str:
    folder = modality(stream, kind)
    return f"{session_dir(code, session_id)}/{folder}/sub-{code}_ses-{session_id}_{stream}.{ext}"


def envelope_file(code: str, session_id: int | None, import_id: int, ext: str) -> str:
    """An imported EMG recording's envelopes: in its session's ``emg/``, else the participant's."""
    entity = f"acq-import{import_id}_desc-envelope_emg.{ext}"
    if session_id is None:
        return f"sub-{code}/emg/sub-{code}_{entity}"
    return f"{session_dir(code, session_id)}/emg/sub-{code}_ses-{session_id}_{entity}"


# -- tables: columns, descriptions, units ---------------------------------------------------------
@dataclass(frozen=True)
class Column:
    name: str
    description: str
    units: str | None = None


PARTICIPANTS: tuple[Column, ...] = (
    Column("participant_id", "sub-<code>: the participant's pseudonymous code (never a name)"),
    Column("vergence_id", "the participant's id in Vergence's database"),
    Column("n_sessions", "sessions of this participant in the export"),
)
SESSIONS: tuple[Column, ...] = (
    Column("session_id", "ses-<id>: the session's id in Vergence's database"),
    Column("acq_time", "when the session started (UTC)"),
    Column("ended_at", "when the session ended (UTC); n/a while it runs"),
    Column("duration_s", "how long the session lasted; n/a while it runs", "s"),
    Column("status", "running or ended (a running session is exported with its data up to the export)"),
    Column("operator", "who ran the session"),
    Column("calibration_id", "the gaze calibration in force (see the session's _calibration.json)"),
    Column("recorded", "true when the session recorded streams"),
)
RUNS: tuple[Column, ...] = (
    Column("run_id", "the run's id in Vergence's database"),
    Column("name", "the run's name (e.g. subroutine 2)"),
    Column("kind", "reaching, calibration, task or condition"),
    Column("condition", "the experimental condition, if any"),
    Column("onset", "start of the run on the session clock (seconds since the session started)", "s"),
    Column("duration", "how long the run lasted; n/a when it never ended", "s"),
    Column("started_at", "when the run started (UTC)"),
    Column("ended_at", "when the run ended (UTC)"),
    Column("n_trials", "trials in the run (see _trials.tsv)"),
    Column("reaching_run_id", "the guided-reaching result this run holds, if it is one"),
    Column("summary", "the run's summary (JSON)"),
)
TRIALS: tuple[Column, ...] = (
    Column("trial_id", "the trial's id in Vergence's database"),
    Column("run_id", "the run it belongs to (see _runs.tsv)"),
    Column("run_name", "that run's name"),
    Column("index", "position of the trial in its run, from 0"),
    Column("target", "the target of the trial (e.g. a lit button), if any"),
    Column("started_s", "when the trial started, on the run's clock; n/a if it never started", "s"),
    Column("ended_s", "when the trial ended, on the run's clock; n/a if it never ended", "s"),
    Column("success", "true when the trial succeeded"),
    Column("data", "the trial's data (JSON)"),
)
EVENTS: tuple[Column, ...] = (
    Column("onset", "when the event happened on the session clock (seconds since the session started)", "s"),
    Column("duration", "0: the session's event log holds instants", "s"),
    Column("trial_type", "the event's kind (run started, emergency stop, wink, note, ...)"),
    Column("detail", "the event's detail (JSON)"),
    Column("event_id", "the event's id in Vergence's database"),
    Column("logged_at", "when the event was logged (UTC)"),
)
TLX_SUBSCALES: tuple[str, ...] = ("mental", "physical", "temporal", "performance", "effort", "frustration")
TLX: tuple[Column, ...] = (
    Column("tlx_id", "the questionnaire's id in Vergence's database"),
    Column("created_at", "when it was answered (UTC)"),
    Column("session_id", "the session it was given in; n/a outside any session"),
    Column("reaching_run_id", "the guided-reaching run it followed, if any"),
    Column("subroutine", "that run's subroutine (1, 2 or 3), if any"),
    *(Column(k, f"NASA-TLX {k} rating (0-100, steps of 5)") for k in TLX_SUBSCALES),
    Column("raw", "raw TLX: the mean of the six ratings"),
    Column("weighted", "weighted TLX from the 15 pairwise comparisons; n/a without them"),
    Column("pairwise", "the 15 pairwise choices [a, b, chosen] (JSON); n/a without them"),
)

TABLES: dict[str, tuple[Column, ...]] = {
    "participants": PARTICIPANTS,
    "sessions": SESSIONS,
    "runs": RUNS,
    "trials": TRIALS,
    "events": EVENTS,
    "tlx": TLX,
}


def sidecar(columns: tuple[Column, ...]) -> dict[str, Any]:
    """A TSV file's JSON sidecar, BIDS style: {column: {"Description": ..., "Units": ...}}."""
    return {
        c.name: {"Description": c.description, **({"Units": c.units} if c.units else {})} for c in columns
    }


STREAM_SIDECAR: dict[str, str] = {
    "Stream": "the stream's name (the recording's file name)",
    "SamplingFrequency": "nominal sampling rate [Hz] from the recording; null when it has none",
    "StartTime": "t_s of the first row: seconds since the session started; null when empty",
    "EndTime": "t_s of the last row; null when empty",
    "RowCount": "rows exported (the same in the CSV and the Parquet file)",
    "TimeColumn": "the column holding the session clock (t_s)",
    "Columns": "the columns, in order",
    "Units": "{column: unit}",
    "Descriptions": "{column: description}",
    "DataTypes": "{column: Arrow type} as recorded (the Parquet file keeps them)",
    "Device": "the device that produced the stream",
    "Clock": "how t_s was measured",
    "Truncated": "true when the recording ended in an incomplete message (a crash, or a session "
    "still running): the rows are the complete prefix",
    "Note": "what happened to the stream, in words, when anything did",
    "Files": "the data files of this stream in the archive",
    "Source": "the recording file it came from, relative to the data directory",
}
ENVELOPE_COLUMNS_NOTE = (
    "t_s (seconds, session clock) and one column per muscle plus 'global' (the mean over muscles): "
    "RMS envelopes normalised to the MVC level (1.0 = the MVC)"
)


# -- the description ---------------------------------------------------------------------------
@dataclass(frozen=True)
class FileEntry:
    path: str  # relative to the archive's top folder; <placeholders>
    description: str
    when: str = "always"
    format: str | None = None  # the export format the file belongs to ("csv", "parquet"), if any


_D = "sub-<code>/ses-<session>"
_S = f"{_D}/sub-<code>_ses-<session>"
_WHEN_STREAM = "per recorded stream"
_WHEN_SES_EMG = "per EMG import of the session"
_WHEN_SUB_EMG = "study exports: per EMG import outside any session"

FILES: tuple[FileEntry, ...] = (
    FileEntry(
        "dataset_description.json",
        "name, export format version, generated_at, software version, the study, what was exported",
    ),
    FileEntry("participants.tsv", "one row per participant: participant_id = sub-<code>"),
    FileEntry("participants.json", "participants.tsv's columns"),
    FileEntry("sub-<code>/sub-<code>_sessions.tsv", "the participant's sessions in the export"),
    FileEntry("sub-<code>/sub-<code>_sessions.json", "its columns"),
    FileEntry(
        "sub-<code>/sub-<code>_tlx.tsv",
        "NASA-TLX questionnaires answered outside any session",
        "study exports, when there are any",
    ),
    FileEntry("sub-<code>/sub-<code>_tlx.json", "its columns", "with the TSV"),
    FileEntry(
        "sub-<code>/emg/sub-<code>_acq-import<import>_desc-envelope_emg.csv",
        "an EMG import outside any session: normalised envelopes (~100 Hz)",
        _WHEN_SUB_EMG,
        "csv",
    ),
    FileEntry(
        "sub-<code>/emg/sub-<code>_acq-import<import>_desc-envelope_emg.parquet",
        "the same as Parquet",
        _WHEN_SUB_EMG,
        "parquet",
    ),
    FileEntry(
        "sub-<code>/emg/sub-<code>_acq-import<import>_desc-envelope_emg.json",
        "its sidecar: rate, source file, muscles, MVC levels, run windows and means",
        _WHEN_SUB_EMG,
    ),
    FileEntry(
        f"{_S}_session.json",
        "operator, status (running/ended), started/ended, devices, calibration id, notes, the recording's "
        "summary and what was exported of each stream (rows, truncated, missing)",
    ),
    FileEntry(
        f"{_S}_runs.tsv", "the session's runs (subroutines, calibrations, tasks) with onset and duration"
    ),
    FileEntry(f"{_S}_runs.json", "its columns"),
    FileEntry(f"{_S}_trials.tsv", "every trial of every run"),
    FileEntry(f"{_S}_trials.json", "its columns"),
    FileEntry(
        f"{_S}_events.tsv", "the session's event log, BIDS events: onset, duration, trial_type, detail"
    ),
    FileEntry(f"{_S}_events.json", "its columns"),
    FileEntry(f"{_S}_tlx.tsv", "NASA-TLX questionnaires given in the session"),
    FileEntry(f"{_S}_tlx.json", "its columns"),
    FileEntry(
        f"{_S}_calibration.json",
        "the gaze calibration in force: method, status, points, validation and its full report",
        "when the session has a calibration",
    ),
    FileEntry(
        f"{_D}/<modality>/sub-<code>_ses-<session>_<stream>.csv",
        "one recorded stream, t_s first (seconds since the session started)",
        _WHEN_STREAM,
        "csv",
    ),
    FileEntry(
        f"{_D}/<modality>/sub-<code>_ses-<session>_<stream>.parquet",
        "the same rows as Parquet, with the recorded types and the stream's metadata",
        _WHEN_STREAM,
        "parquet",
    ),
    FileEntry(
        f"{_D}/<modality>/sub-<code>_ses-<session>_<stream>.json",
        "its sidecar: SamplingFrequency, StartTime, Columns, Units, Descriptions, Device, Clock, Truncated",
        _WHEN_STREAM,
    ),
    FileEntry(
        f"{_D}/emg/sub-<code>_ses-<session>_acq-import<import>_desc-envelope_emg.csv",
        "an EMG import of the session: normalised envelopes (~100 Hz)",
        _WHEN_SES_EMG,
        "csv",
    ),
    FileEntry(
        f"{_D}/emg/sub-<code>_ses-<session>_acq-import<import>_desc-envelope_emg.parquet",
        "the same as Parquet",
        _WHEN_SES_EMG,
        "parquet",
    ),
    FileEntry(
        f"{_D}/emg/sub-<code>_ses-<session>_acq-import<import>_desc-envelope_emg.json",
        "its sidecar",
        _WHEN_SES_EMG,
    ),
)

CONVENTIONS: tuple[str, ...] = (
    "A study export is vergence-study-<study>/ with every session of the study; a session export is "
    "vergence-study-<study>-ses-<session>/ with the same layout holding that one session.",
    "<code> is the participant's pseudonymous code; <session> and <import> are Vergence's ids; "
    "<stream> is the recording's stream name (letters, digits, underscores); <modality> follows the "
    "stream's kind (the standard stream it is, from its metadata; else its name): eyetrack (gaze_binocular, "
    "gaze_3d, plane_gaze), motion (robot_state, head_pose), emg (emg), beh (events) or misc (any other stream).",
    "Formats: ?formats=csv,parquet (the default) picks which data files a stream or EMG import gets; "
    "TSV and JSON files are always there.",
    "Times: t_s and onset are seconds since the session started (the recordings' clock); "
    "timestamps are UTC, ISO 8601 with Z. Missing values in TSV files are n/a.",
    "CSV: a header row, comma-separated, strings quoted, booleans true/false, floats in the shortest "
    "form that reads back to the same value (NaN as nan), empty for a missing value.",
    "A stream that ends in an incomplete message (a crash, or a session still running) is exported "
    "up to its last complete message; its sidecar and the session's _session.json say so.",
    "Participant notes are never exported; session notes are (write no names in them).",
)


def describe() -> dict[str, Any]:
    """The layout as JSON (``GET /api/v1/export-format``)."""
    return {
        "format_version": FORMAT_VERSION,
        "root": ROOT,
        "session_root": SESSION_ROOT,
        "formats": list(FORMATS),
        "modalities": dict(MODALITIES) | {"<any other stream>": OTHER_MODALITY},
        "files": [asdict(f) for f in FILES],
        "tables": {name: sidecar(cols) for name, cols in TABLES.items()},
        "stream_sidecar": dict(STREAM_SIDECAR),
        "envelope_columns": ENVELOPE_COLUMNS_NOTE,
        "conventions": list(CONVENTIONS),
        "tree": tree(),
    }


def tree() -> str:
    """The layout as an indented tree, one line per file, with what each file holds."""
    lines = [ROOT]
    seen: set[str] = set()
    rows: list[tuple[str, str]] = []
    for f in FILES:
        parts = f.path.split("/")
        for depth in range(1, len(parts)):
            folder = "/".join(parts[:depth])
            if folder not in seen:
                seen.add(folder)
                rows.append(("  " * depth + parts[depth - 1] + "/", ""))
        note = f.description if f.when == "always" else f"{f.description} [{f.when}]"
        rows.append(("  " * len(parts) + parts[-1], note))
    width = max(len(r[0]) for r in rows) + 2
    lines += [f"{name:<{width}}{note}".rstrip() for name, note in rows]
    return "\n".join(lines)


_PLACEHOLDERS = {
    "<study>": r"\d+",
    "<session>": r"\d+",
    "<import>": r"\d+",
    "<code>": r"[A-Za-z0-9][A-Za-z0-9_.-]*",
    "<modality>": "(?:" + "|".join(sorted({*MODALITIES.values(), OTHER_MODALITY})) + ")",
    "<stream>": STREAM_NAME.pattern.strip("^$"),
}


def pattern(entry: FileEntry) -> re.Pattern[str]:
    """A regular expression matching the archive paths (below the top folder) of ``entry``."""
    text = re.escape(entry.path)
    for placeholder, regex in _PLACEHOLDERS.items():
        text = text.replace(re.escape(placeholder), regex)
    return re.compile(text + r"\Z")
