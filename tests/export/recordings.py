"""Synthetic recordings in the fixed recording format, and a study database to export.

One Arrow IPC streaming-format file per stream, ``<recording_dir>/<stream>.arrows``, ``t_s``
(float64, seconds since the session started) first, schema metadata ``b"vergence"`` holding
JSON {"stream", "rate_hz", "clock", "units", "description", "device"}.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc

from backend.study import emg as emg_analysis
from backend.study import tlx
from backend.study.sessions import SessionRecord
from backend.study.store import Store

CLOCK = "session clock: seconds since the session started (monotonic)"


def stream_schema(
    stream: str, fields: list[tuple[str, pa.DataType, str, str]], rate_hz: float | None, device: Any
) -> pa.Schema:
    meta = {
        "stream": stream,
        "rate_hz": rate_hz,
        "clock": CLOCK,
        "units": {name: unit for name, _, unit, _ in fields},
        "description": {name: text for name, _, _, text in fields},
        "device": device,
    }
    return pa.schema([(name, typ) for name, typ, _, _ in fields], metadata={b"vergence": json.dumps(meta)})


def write_stream(
    path: Path, schema: pa.Schema, table: pa.Table, batch_rows: int, *, close: bool = True
) -> None:
    """Write ``table`` as the recorder would: one message per ``batch_rows`` rows; ``close``
    writes the end-of-stream marker (a crashed recorder never does)."""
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


# -- the streams -------------------------------------------------------------------------------
GAZE_FIELDS: list[tuple[str, pa.DataType, str, str]] = [
    ("t_s", pa.float64(), "s", "seconds since the session started"),
    *(
        item
        for eye in ("left", "right")
        for item in (
            (f"{eye}_x_px", pa.float64(), "px", f"{eye} pupil centre, x in the eye camera image"),
            (f"{eye}_y_px", pa.float64(), "px", f"{eye} pupil centre, y in the eye camera image"),
            (f"{eye}_pupil_mm", pa.float32(), "mm", f"{eye} pupil diameter"),
            (f"{eye}_valid", pa.bool_(), "", f"true when the {eye} eye was tracked"),
        )
    ),
]
GAZE3D_FIELDS = (
    [("t_s", pa.float64(), "s", "seconds since the session started")]
    + [
        (f"{k}_cm", pa.float64(), "cm", f"{k} of the 3-D gaze point in the workspace frame")
        for k in ("x", "y", "z")
    ]
    + [(f"sd_{k}_cm", pa.float64(), "cm", f"predictive sd of {k}") for k in ("x", "y", "z")]
)
MUSCLES = ("deltoid", "biceps", "triceps")
EMG_FIELDS = [("t_s", pa.float64(), "s", "seconds since the session started")] + [
    (m, pa.float32(), "V", f"{m} surface EMG, raw") for m in MUSCLES
]
EVENT_FIELDS = [
    ("t_s", pa.float64(), "s", "seconds since the session started"),
    ("kind", pa.string(), "", "what happened"),
    ("detail", pa.string(), "", "JSON detail"),
]
ROBOT_FIELDS = (
    [("t_s", pa.float64(), "s", "seconds since the session started")]
    + [(f"ee_{k}_m", pa.float64(), "m", f"end-effector {k} in the base frame") for k in ("x", "y", "z")]
    + [("gripper_open", pa.bool_(), "", "true when the gripper is open")]
)


def gaze_table(n: int, rate_hz: float = 120.0, seed: int = 0) -> pa.Table:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz
    cols: dict[str, Any] = {"t_s": t}
    for i, eye in enumerate(("left", "right")):
        valid = rng.random(n) > 0.03
        x = 320 + 80 * np.sin(t / 2 + i) + rng.normal(0, 0.7, n)
        y = 240 + 60 * np.cos(t / 3 + i) + rng.normal(0, 0.7, n)
        x[~valid] = np.nan
        y[~valid] = np.nan
        cols[f"{eye}_x_px"] = x
        cols[f"{eye}_y_px"] = y
        cols[f"{eye}_pupil_mm"] = (3.5 + 0.3 * rng.standard_normal(n)).astype(np.float32)
        cols[f"{eye}_valid"] = valid
    return pa.table(cols)


def emg_table(n: int, rate_hz: float = 2000.0, seed: int = 1) -> pa.Table:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz
    burst = 1 + 4 * (np.sin(t / 5) > 0.6)
    cols: dict[str, Any] = {"t_s": t}
    for k, m in enumerate(MUSCLES):
        cols[m] = (rng.standard_normal(n) * 40e-6 * burst * (1 + 0.2 * k)).astype(np.float32)
    return pa.table(cols)


def gaze3d_table(n: int, rate_hz: float = 60.0, seed: int = 2) -> pa.Table:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz
    cols: dict[str, Any] = {"t_s": t}
    for k in ("x", "y", "z"):
        cols[f"{k}_cm"] = 20 * np.sin(t / 4) + rng.normal(0, 0.5, n)
    for k in ("x", "y", "z"):
        cols[f"sd_{k}_cm"] = np.abs(rng.normal(0.8, 0.2, n))
    return pa.table(cols)


def events_table(times: list[float]) -> pa.Table:
    return pa.table(
        {
            "t_s": times,
            "kind": [f'wink, "{i}"' if i % 2 else "fixation\tstart" for i in range(len(times))],
            "detail": [json.dumps({"i": i, "eye": "left"}) for i in range(len(times))],
        }
    )


def robot_table(n: int, rate_hz: float = 100.0) -> pa.Table:
    t = np.arange(n) / rate_hz
    return pa.table(
        {
            "t_s": t,
            "ee_x_m": 0.3 + 0.05 * np.sin(t),
            "ee_y_m": 0.1 * np.cos(t),
            "ee_z_m": np.full(n, 0.2),
            "gripper_open": (np.arange(n) // 50) % 2 == 0,
        }
    )


GAZE_DEVICE = {"name": "eyetracker", "kind": "binocular eye cameras", "model": "sim"}


def record_session(folder: Path, *, seconds: float = 4.0) -> dict[str, pa.Table]:
    """The streams of a short session in ``folder``; returns what was written, by stream."""
    tables = {
        "gaze_binocular": gaze_table(int(seconds * 120)),
        "gaze_3d": gaze3d_table(int(seconds * 60)),
        "emg": emg_table(int(seconds * 2000)),
        "events": events_table([0.5, 1.25, 2.0, 3.5]),
        "robot_state": robot_table(int(seconds * 100)),
        "thermal_camera": pa.table({"t_s": [0.0, 1.0], "temp_c": [21.5, 21.75]}),
    }
    specs: dict[str, tuple[list[tuple[str, pa.DataType, str, str]], float | None, Any, int]] = {
        "gaze_binocular": (GAZE_FIELDS, 120.0, GAZE_DEVICE, 120),
        "gaze_3d": (GAZE3D_FIELDS, 60.0, {"name": "gaze model"}, 60),
        "emg": (EMG_FIELDS, 2000.0, {"name": "emg amplifier", "channels": list(MUSCLES)}, 2000),
        "events": (EVENT_FIELDS, None, None, 2),
        "robot_state": (ROBOT_FIELDS, 100.0, {"name": "arm", "kind": "WidowX 250 s (sim)"}, 100),
        "thermal_camera": (
            [
                ("t_s", pa.float64(), "s", "session clock"),
                ("temp_c", pa.float64(), "degC", "room temperature"),
            ],
            1.0,
            "thermometer",
            1,
        ),
    }
    for name, table in tables.items():
        fields, rate, device, batch = specs[name]
        schema = stream_schema(name, fields, rate, device)
        write_stream(folder / f"{name}.arrows", schema, table, batch)
        tables[name] = table.cast(schema)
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
        study.id, p.id, operator="ana", notes="first visit\tpilot", devices=[GAZE_DEVICE, {"name": "arm"}]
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


def batches_of(table: pa.Table, n: int) -> Iterator[pa.RecordBatch]:
    yield from table.to_batches(max_chunksize=n)
