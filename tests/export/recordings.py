"""Synthetic recordings in the recording format, and a study database to export.

One Arrow IPC streaming-format file per stream, ``<recording_dir>/<stream>.arrows``, with the
standard streams' schemas of ``backend.recording.streams`` (``t_s`` first, the ``vergence``
metadata); written message by message with ``pyarrow.ipc.new_stream`` so that a test can
leave out the end-of-stream marker or tear the last message as a crash would.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc

from backend.recording import STREAMS
from backend.recording.streams import CLOCK
from backend.study import emg as emg_analysis
from backend.study import tlx
from backend.study.sessions import SessionRecord
from backend.study.store import Store

MUSCLES = ("deltoid", "biceps", "triceps")


def custom_schema(
    stream: str, fields: list[tuple[str, pa.DataType, str, str]], rate_hz: float | None
) -> pa.Schema:
    """A stream that is none of the standard ones (t_s first, the metadata, no ``kind``)."""
    meta = {
        "stream": stream,
        "rate_hz": rate_hz,
        "clock": CLOCK,
        "units": {name: unit for name, _, unit, _ in fields},
        "description": {name: text for name, _, _, text in fields},
        "device": "a thermometer",
    }
    return pa.schema([(name, typ) for name, typ, _, _ in fields], metadata={b"vergence": json.dumps(meta)})


def schema_of(stream: str) -> pa.Schema:
    """The schemas the tests record, by stream name."""
    specs: dict[str, Any] = {
        "gaze_binocular": lambda: STREAMS["gaze_binocular"].schema(
            rate_hz=STREAMS["gaze_binocular"].rate_hz, device="eye cameras (sim)"
        ),
        "gaze_3d": lambda: STREAMS["gaze_3d"].schema(
            rate_hz=STREAMS["gaze_3d"].rate_hz, device="GP calibration 1"
        ),
        "plane_gaze": lambda: STREAMS["plane_gaze"].schema(
            rate_hz=STREAMS["plane_gaze"].rate_hz, device="EyeX (sim)"
        ),
        "robot_state": lambda: STREAMS["robot_state"].schema(
            rate_hz=100.0, joints=3, device="WidowX 250 s (sim)"
        ),
        "events": lambda: STREAMS["events"].schema(),
        "emg": lambda: STREAMS["emg"].schema(rate_hz=2000.0, channels=list(MUSCLES), device="amplifier"),
        # A second EMG stream, named otherwise: its kind puts it in emg/.
        "emg_forearm": lambda: STREAMS["emg"].schema(
            stream="emg_forearm", rate_hz=1000.0, channels=["flexor"], unit="uV", device="amplifier 2"
        ),
        "thermal_camera": lambda: custom_schema(
            "thermal_camera",
            [
                ("t_s", pa.float64(), "s", "session clock"),
                ("temp_c", pa.float64(), "degC", "room temperature"),
            ],
            1.0,
        ),
    }
    schema: pa.Schema = specs[stream]()
    return schema


def rate_of(schema: pa.Schema) -> float:
    rate = json.loads(schema.metadata[b"vergence"])["rate_hz"]
    return 4.0 if rate is None else float(rate)


def synth(schema: pa.Schema, n: int, seed: int = 0) -> pa.Table:
    """``n`` rows for ``schema``: t_s at the stream's rate, noisy floats (positions NaN where not
    valid), flags, and text with quotes, commas and tabs."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_of(schema)
    cols: dict[str, Any] = {}
    valid = rng.random(n) > 0.05
    for f in schema:
        if f.name == "t_s":
            cols[f.name] = t
        elif pa.types.is_boolean(f.type):
            cols[f.name] = valid if f.name.endswith("valid") else rng.random(n) > 0.5
        elif pa.types.is_float32(f.type):
            cols[f.name] = (rng.standard_normal(n) * 0.04).astype(np.float32)
        elif pa.types.is_floating(f.type):
            x = 300 + 50 * np.sin(t / 3) + rng.normal(0, 0.7, n)
            if f.name.endswith(("_x_px", "_y_px")):
                x[~valid] = np.nan
            cols[f.name] = x
        elif f.name == "detail":
            cols[f.name] = [json.dumps({"i": i, "why": "a\tb"}) for i in range(n)]
        else:
            cols[f.name] = [["open", 'say "closed", please', "moving\tfast", ""][i % 4] for i in range(n)]
    return pa.table(cols).cast(schema)


def write_stream(
    path: Path, schema: pa.Schema, table: pa.Table, batch_rows: int, *, close: bool = True
) -> None:
    """Write ``table`` as the recorder would: one message per ``batch_rows`` rows; ``close``
    writes the end-of-stream marker (a crashed or still running recorder has not)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with pa.OSFile(str(path), "wb") as sink:
        writer = ipc.new_stream(sink, schema)
        for batch in table.cast(schema).to_batches(max_chunksize=batch_rows):
            writer.write_batch(batch)
        if close:
            writer.close()


def tear(path: Path, n_bytes: int) -> None:
    """Cut the last ``n_bytes`` of a stream file (a crash in the middle of a write)."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - n_bytes])


# Rows of each stream in a 4 s session, and the rows per message (a recorder flushing every 40 ms
# writes ~5 gaze rows a message; some messages here are small, some large).
SESSION_ROWS = {
    "gaze_binocular": (480, 5),
    "gaze_3d": (480, 48),
    "plane_gaze": (240, 60),
    "robot_state": (400, 100),
    "events": (6, 2),
    "emg": (8000, 80),
    "emg_forearm": (4000, 1000),
    "thermal_camera": (4, 1),
}
KINDS_MODALITY = {
    "gaze_binocular": "eyetrack",
    "gaze_3d": "eyetrack",
    "plane_gaze": "eyetrack",
    "robot_state": "motion",
    "events": "beh",
    "emg": "emg",
    "emg_forearm": "emg",
    "thermal_camera": "misc",
}


def record_session(folder: Path) -> dict[str, pa.Table]:
    """The streams of a short session in ``folder``; returns what was written, by stream."""
    tables = {}
    for k, (name, (rows, batch)) in enumerate(SESSION_ROWS.items()):
        schema = schema_of(name)
        tables[name] = synth(schema, rows, seed=k)
        write_stream(folder / f"{name}.arrows", schema, tables[name], batch)
    return tables


# -- a study to export -------------------------------------------------------------------------
RATINGS = {"mental": 70, "physical": 20, "temporal": 45, "performance": 30, "effort": 60, "frustration": 10}
PREFERENCE = ["mental", "effort", "temporal", "performance", "frustration", "physical"]


def tlx_response(ratings: dict[str, int] = RATINGS) -> tlx.TlxResponse:
    rank = {k: i for i, k in enumerate(PREFERENCE)}
    choices = [[a, b, a if rank[a] < rank[b] else b] for a, b in tlx.pairs()]
    return tlx.TlxResponse.build(ratings, choices)


def emg_import_analysis(seconds: float = 6.0) -> emg_analysis.EmgAnalysis:
    fs = 2000.0
    t = np.arange(int(seconds * fs)) / fs
    base = np.sin(2 * np.pi * 100 * t) * np.where(t < seconds / 2, 1.0, 0.3)
    rec = emg_analysis.EmgRecording(
        t_s=t,
        channels={"deltoid": base, "biceps brachii": 2 * base, "triceps brachii": 0.5 * base},
        rate_hz=fs,
    )
    return emg_analysis.analyse(rec, runs=[("sub1", 0.5, 2.5), ("sub2", 3.5, 5.5)])


@dataclass
class Fixture:
    store: Store
    data_dir: Path
    study_id: int
    participant_id: int
    code: str
    session: SessionRecord
    tables: dict[str, pa.Table]
    other_sessions: list[SessionRecord] = field(default_factory=list)
    loose_tlx_id: int | None = None
    loose_emg_id: int | None = None
    session_emg_id: int | None = None


def build_study(data_dir: Path, *, end: bool = True) -> Fixture:
    """A study with one fully recorded session of participant P07 (calibration, two runs with
    trials, an event log, a questionnaire and an EMG import in the session), a questionnaire and
    an EMG import outside any session, and a second participant's session that recorded nothing."""
    store = Store(f"sqlite:///{data_dir / 'vergence.sqlite3'}")
    study = store.create_study("pilot")
    p = store.create_participant("P07", notes="Jane Doe, call before visit")  # notes are never exported
    cal = store.add_calibration(p.id, "gp", b"model", {"split": {"mean_cm": 1.2}, "lag_s": 0.03}, 600, 1.4)
    store.set_calibration_status(cal.id, "accepted")
    loose = store.add_tlx_response(study.id, p.id, tlx_response())  # before any session: no session
    loose_emg = store.add_emg_import(
        study.id, p.id, emg_import_analysis(), source_name="mvc.csv", n_samples=12000
    )
    s = store.sessions.start_session(
        study.id,
        p.id,
        operator="ana",
        notes="first visit\tpilot",
        devices=[{"name": "eye cameras", "kind": "gaze"}, {"name": "arm"}],
    )
    assert s.recording_dir is not None
    tables = record_session(data_dir / s.recording_dir)
    run1 = store.sessions.start_run(s.id, "subroutine 1", "reaching", "without robot")
    for i in range(3):
        store.sessions.add_trial(
            run1.id, target=f"B{i}", started_s=i * 2.0, ended_s=i * 2.0 + 1.5, success=i != 1, data={"i": i}
        )
    store.sessions.end_run(run1.id, {"success_rate": 2 / 3})
    run2 = store.sessions.start_run(s.id, "calibration check", "calibration")
    store.sessions.add_trial(run2.id, success=True)
    for k, t in enumerate([0.1, 1.0, 2.5, 3.9]):
        store.sessions.log_event(
            s.id, t, ["run started", "wink", "emergency stop", "note"][k], {"k": k, "text": "a\tb\nc"}
        )
    in_session = store.add_tlx_response(study.id, p.id, tlx_response({**RATINGS, "mental": 50}))
    session_emg = store.add_emg_import(
        study.id, p.id, emg_import_analysis(4.0), source_name="run.edf", n_samples=8000
    )
    assert in_session.session_id == s.id and session_emg.session_id == s.id and loose.session_id is None
    if end:
        s = store.sessions.end_session(s.id, {"streams": {name: {} for name in tables}})
    q = store.create_participant("Q-2")
    other = store.sessions.start_session(study.id, q.id, record=False)
    other = store.sessions.end_session(other.id)
    return Fixture(
        store, data_dir, study.id, p.id, p.code, s, tables, [other], loose.id, loose_emg.id, session_emg.id
    )
