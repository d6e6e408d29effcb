"""The export archive against a real store (SQLite) and synthetic recordings in the fixed
format: the documented layout, the streams' data exactly, sidecars, the database's tables,
torn and missing recordings, running sessions, and bounded memory while streaming."""

from __future__ import annotations

import csv
import io
import json
import shutil
import tempfile
import tracemalloc
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest

from backend.errors import InputDataError, NotFoundError
from backend.export import archive as archive_mod
from backend.export import layout
from backend.export.archive import parse_formats, session_archive, study_archive
from tests.export.conftest import unzip
from tests.export.recordings import (
    KINDS_MODALITY,
    Fixture,
    build_study,
    schema_of,
    synth,
    tear,
    write_stream,
)


def _ses(fx: Fixture, suffix: str, ext: str) -> str:
    return layout.session_file(fx.code, fx.session.id, suffix, ext)


def _file(fx: Fixture, stream: str, ext: str) -> str:
    """Where the archive holds a stream of the fixture (its folder by the stream's kind)."""
    name = layout.stream_file(fx.code, fx.session.id, stream, ext)
    return name.replace(f"/{layout.modality(stream)}/", f"/{KINDS_MODALITY[stream]}/")


def _json(files: dict[str, bytes], name: str) -> Any:
    return json.loads(files[name])


def _tsv(data: bytes) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(data.decode()), delimiter="\t", quoting=csv.QUOTE_NONE))


def _read_csv(data: bytes, schema: pa.Schema) -> pa.Table:
    types = {f.name: f.type for f in schema}
    return pcsv.read_csv(
        io.BytesIO(data),
        convert_options=pcsv.ConvertOptions(column_types=types, strings_can_be_null=False),
    )


def _assert_same_rows(got: pa.Table, want: pa.Table) -> None:
    assert got.column_names == want.column_names
    assert got.num_rows == want.num_rows
    for name in want.column_names:
        g, w = got.column(name), want.column(name)
        assert g.type == w.type, name
        if pa.types.is_floating(w.type):
            np.testing.assert_array_equal(g.to_numpy(), w.to_numpy(), err_msg=name)  # exact, NaN == NaN
        else:
            assert g.to_pylist() == w.to_pylist(), name


# -- the layout ------------------------------------------------------------------------------------
def test_a_study_export_has_every_file_of_the_documented_layout_and_nothing_else(fx: Fixture) -> None:
    files = unzip(study_archive(fx.store, fx.data_dir, fx.study_id))
    patterns = [(entry, layout.pattern(entry)) for entry in layout.FILES]
    for name in files:
        assert any(p.match(name) for _, p in patterns), f"{name} is not in the documented layout"
    # The fixture has everything a study can hold: every documented file occurs.
    for entry, p in patterns:
        assert any(p.match(n) for n in files), f"no file for {entry.path}"
    # The always-present files are there for every session, the recorded or not.
    for s in [fx.session, *fx.other_sessions]:
        code = fx.store.get_participant(s.participant_id).code
        for entry in layout.FILES:
            if entry.when == "always" and "<session>" in entry.path:
                name = entry.path.replace("<code>", code).replace("<session>", str(s.id))
                assert name in files, name
    for name in ("dataset_description.json", "participants.tsv", "participants.json"):
        assert name in files


def test_the_archive_names_participants_by_pseudonymous_code_and_never_exports_their_notes(
    fx: Fixture,
) -> None:
    files = unzip(study_archive(fx.store, fx.data_dir, fx.study_id))
    rows = _tsv(files["participants.tsv"])
    assert [r["participant_id"] for r in rows] == ["sub-P07", "sub-Q-2"]
    assert [r["n_sessions"] for r in rows] == ["1", "1"]
    assert set(_json(files, "participants.json")) == {"participant_id", "vergence_id", "n_sessions"}
    assert not any(b"Jane Doe" in data for data in files.values())
    desc = _json(files, "dataset_description.json")
    assert desc["VergenceExportFormat"] == layout.FORMAT_VERSION and desc["DatasetType"] == "raw"
    assert desc["Study"]["name"] == "pilot" and desc["Export"]["scope"] == "study"
    assert desc["Export"]["session_ids"] == [fx.session.id, *(s.id for s in fx.other_sessions)]
    assert desc["GeneratedAt"].endswith("Z") and desc["GeneratedBy"][0]["Name"] == "Vergence"


def test_a_session_export_holds_that_session_only(fx: Fixture) -> None:
    archive = session_archive(fx.store, fx.data_dir, fx.session.id)
    assert archive.filename == f"vergence-study-{fx.study_id}-ses-{fx.session.id}.zip"
    files = unzip(archive)
    inside = [n for n in files if "/" in n]
    sessions = {layout.participant_file("P07", "sessions", e) for e in ("tsv", "json")}
    assert all(n in sessions or n.startswith(f"sub-P07/ses-{fx.session.id}/") for n in inside), inside
    # Questionnaires and EMG imports outside the session belong to a study export only.
    assert any("acq-import" in n for n in inside)
    assert _json(files, "dataset_description.json")["Export"]["scope"] == "session"


# -- the streams ------------------------------------------------------------------------------------
def test_csv_and_parquet_of_every_stream_equal_the_recording_exactly(fx: Fixture) -> None:
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    for stream, want in fx.tables.items():
        got_csv = _read_csv(files[_file(fx, stream, "csv")], want.schema)
        _assert_same_rows(got_csv, want)
        got_pq = pq.read_table(io.BytesIO(files[_file(fx, stream, "parquet")]))
        _assert_same_rows(got_pq, want)
        # The Parquet file keeps the recorded types and the stream's metadata.
        assert got_pq.schema.equals(want.schema, check_metadata=False)
        assert got_pq.schema.metadata[b"vergence"] == want.schema.metadata[b"vergence"]
    assert fx.tables["gaze_binocular"].column("left_x_px").null_count == 0
    assert np.isnan(fx.tables["gaze_binocular"].column("left_x_px").to_numpy()).any()  # NaN survived


def test_stream_sidecars_carry_rate_units_descriptions_and_device_from_the_recording(fx: Fixture) -> None:
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    for stream, table in fx.tables.items():
        meta = json.loads(table.schema.metadata[b"vergence"])
        side = _json(files, _file(fx, stream, "json"))
        assert side["Stream"] == stream
        assert side["SamplingFrequency"] == meta["rate_hz"]
        assert side["Units"] == meta["units"] and side["Descriptions"] == meta["description"]
        assert side["Device"] == meta["device"] and side["Clock"] == meta["clock"]
        assert side["Columns"] == table.column_names and side["TimeColumn"] == "t_s"
        assert side["RowCount"] == table.num_rows and side["Truncated"] is False
        t = table.column("t_s").to_numpy()
        assert side["StartTime"] == t[0] and side["EndTime"] == t[-1]
        assert side["Files"] == [_file(fx, stream, e) for e in ("csv", "parquet")]
        assert side["DataTypes"]["t_s"] == "double"
    gaze = _json(files, _file(fx, "gaze_binocular", "json"))
    assert gaze["SamplingFrequency"] == 120.0 and gaze["Units"]["left_x_px"] == "px"
    assert gaze["DataTypes"]["left_valid"] == "bool" and gaze["DataTypes"]["left_diameter_px"] == "double"
    emg = _json(files, _file(fx, "emg_forearm", "json"))
    assert emg["SamplingFrequency"] == 1000.0 and emg["Units"]["flexor"] == "uV"
    assert emg["DataTypes"]["flexor"] == "float" and emg["Device"] == "amplifier 2"
    session = _json(files, _ses(fx, "session", "json"))
    assert session["streams"]["emg"]["rows"] == fx.tables["emg"].num_rows
    assert {k: v["modality"] for k, v in session["streams"].items()} == KINDS_MODALITY


def test_formats_choose_the_data_files(fx: Fixture) -> None:
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id, "parquet"))
    assert not any(n.endswith(".csv") for n in files)
    assert layout.stream_file(fx.code, fx.session.id, "emg", "parquet") in files
    side = _json(files, layout.stream_file(fx.code, fx.session.id, "emg", "json"))
    assert side["Files"] == [layout.stream_file(fx.code, fx.session.id, "emg", "parquet")]
    assert side["StartTime"] == 0.0 and side["RowCount"] == fx.tables["emg"].num_rows
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id, ["csv"]))
    assert not any(n.endswith(".parquet") for n in files)
    assert _tsv(files[_ses(fx, "runs", "tsv")])  # tables whatever the formats


def test_formats_other_than_csv_and_parquet_are_refused_with_a_sentence() -> None:
    assert parse_formats(None) == parse_formats("csv,parquet") == parse_formats(" Parquet , CSV ")
    for bad in ("xlsx", "csv,hdf5", "", " , "):
        with pytest.raises(InputDataError, match="comma-separated list of csv and parquet"):
            parse_formats(bad)


def test_imported_emg_envelopes_are_exported_with_their_sidecar(fx: Fixture) -> None:
    files = unzip(study_archive(fx.store, fx.data_dir, fx.study_id))
    for session_id, import_id in ((fx.session.id, fx.session_emg_id), (None, fx.loose_emg_id)):
        assert import_id is not None
        t, series = fx.store.emg_envelopes(import_id)
        got = pq.read_table(io.BytesIO(files[layout.envelope_file("P07", session_id, import_id, "parquet")]))
        np.testing.assert_array_equal(got.column("t_s").to_numpy(), t)
        for muscle, values in series.items():
            np.testing.assert_array_equal(got.column(muscle).to_numpy().astype(np.float64), values)
        schema = got.schema
        got_csv = _read_csv(files[layout.envelope_file("P07", session_id, import_id, "csv")], schema)
        _assert_same_rows(got_csv, got)
        side = _json(files, layout.envelope_file("P07", session_id, import_id, "json"))
        rec = fx.store.emg_import(import_id)
        assert side["SamplingFrequency"] == pytest.approx(100.0, rel=0.02)
        assert side["OriginalSamplingFrequency"] == rec.rate_hz and side["MVC"] == rec.mvc
        assert side["Columns"] == ["t_s", *rec.muscles, "global"]
        assert side["Units"]["global"] == "fraction of MVC" and side["SessionId"] == session_id


# -- the database's tables -----------------------------------------------------------------------------
def test_runs_trials_events_and_tlx_tables_match_the_store(fx: Fixture) -> None:
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    runs = fx.store.sessions.list_runs(fx.session.id)
    rows = _tsv(files[_ses(fx, "runs", "tsv")])
    assert [(int(r["run_id"]), r["name"], r["kind"], int(r["n_trials"])) for r in rows] == [
        (r.id, r.name, r.kind, r.n_trials) for r in runs
    ]
    assert rows[0]["condition"] == "without robot" and json.loads(rows[0]["summary"]) == runs[0].summary
    assert float(rows[0]["onset"]) == (runs[0].started_at - fx.session.started_at).total_seconds()
    assert float(rows[0]["duration"]) >= 0.0 and rows[1]["reaching_run_id"] == "n/a"
    trials = [(r, t) for r in runs for t in fx.store.sessions.list_trials(r.id)]
    rows = _tsv(files[_ses(fx, "trials", "tsv")])
    assert len(rows) == len(trials) == 4
    for row, (run, t) in zip(rows, trials, strict=True):
        assert int(row["trial_id"]) == t.id and int(row["run_id"]) == run.id and row["run_name"] == run.name
        assert int(row["index"]) == t.index and row["target"] == t.target
        assert row["success"] == ("true" if t.success else "false")
        assert row["started_s"] == ("n/a" if t.started_s is None else repr(t.started_s))
        assert json.loads(row["data"]) == t.data
    events = fx.store.sessions.list_events(fx.session.id).items
    rows = _tsv(files[_ses(fx, "events", "tsv")])
    assert list(rows[0]) == ["onset", "duration", "trial_type", "detail", "event_id", "logged_at"]
    assert [(float(r["onset"]), r["trial_type"], json.loads(r["detail"])) for r in rows] == [
        (e.t_s, e.kind, e.detail) for e in events
    ]
    assert all(r["duration"] == "0.0" for r in rows)
    tlx_rows = _tsv(files[_ses(fx, "tlx", "tsv")])
    assert len(tlx_rows) == 1 and tlx_rows[0]["mental"] == "50" and tlx_rows[0]["weighted"] != "n/a"
    for table in ("runs", "trials", "events", "tlx"):
        side = _json(files, _ses(fx, table, "json"))
        assert list(side) == [c.name for c in layout.TABLES[table]]
        assert all(v["Description"] for v in side.values())
    assert _json(files, _ses(fx, "events", "json"))["onset"]["Units"] == "s"


def test_session_json_and_calibration_describe_the_session(fx: Fixture) -> None:
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    s = _json(files, _ses(fx, "session", "json"))
    assert s["status"] == "ended" and "note" not in s
    assert s["operator"] == "ana" and s["notes"] == "first visit\tpilot"
    assert s["participant_id"] == "sub-P07" and s["devices"] == fx.session.devices
    assert s["started_at"].endswith("Z") and s["duration_s"] == fx.session.duration_s
    assert s["recording"]["recorded"] is True and s["recording"]["missing_streams"] == []
    assert s["recording"]["summary"] == fx.session.recording
    assert set(s["streams"]) == set(fx.tables)
    cal = _json(files, _ses(fx, "calibration", "json"))
    assert cal["calibration_id"] == fx.session.calibration_id == s["calibration_id"]
    assert cal["method"] == "gp" and cal["report"] == {"split": {"mean_cm": 1.2}, "lag_s": 0.03}
    sessions = _tsv(files[layout.participant_file("P07", "sessions", "tsv")])
    assert [r["session_id"] for r in sessions] == [f"ses-{fx.session.id}"] and sessions[0][
        "recorded"
    ] == "true"


# -- damaged, missing and running recordings ------------------------------------------------------------
def test_a_torn_last_message_exports_the_complete_prefix_and_says_so(fx: Fixture) -> None:
    assert fx.session.recording_dir is not None
    path = fx.data_dir / fx.session.recording_dir / "gaze_binocular.arrows"
    schema = schema_of("gaze_binocular")
    table = synth(schema, 1000, seed=5)
    write_stream(path, schema, table, 100, close=False)  # a crash: no end-of-stream marker ...
    tear(path, 200)  # ... and the last message half written
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    want = table.cast(schema).slice(0, 900)
    _assert_same_rows(
        _read_csv(files[layout.stream_file("P07", fx.session.id, "gaze_binocular", "csv")], schema), want
    )
    got = pq.read_table(
        io.BytesIO(files[layout.stream_file("P07", fx.session.id, "gaze_binocular", "parquet")])
    )
    _assert_same_rows(got, want)
    side = _json(files, layout.stream_file("P07", fx.session.id, "gaze_binocular", "json"))
    assert side["Truncated"] is True and side["RowCount"] == 900 and "900 rows" in side["Note"]
    info = _json(files, _ses(fx, "session", "json"))["streams"]["gaze_binocular"]
    assert info["truncated"] is True and info["rows"] == 900 and "incomplete message" in info["note"]
    assert _json(files, _ses(fx, "session", "json"))["streams"]["emg"]["truncated"] is False


def test_a_stream_whose_schema_is_torn_is_noted_and_the_rest_exported(fx: Fixture) -> None:
    assert fx.session.recording_dir is not None
    (fx.data_dir / fx.session.recording_dir / "gaze_3d.arrows").write_bytes(b"\xff\xff\xff\xff\x10")
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    info = _json(files, _ses(fx, "session", "json"))["streams"]["gaze_3d"]
    assert info["rows"] == 0 and info["truncated"] is True and "not exported" in info["note"]
    assert info["files"] == [] and not any("gaze_3d" in n for n in files)
    assert layout.stream_file("P07", fx.session.id, "emg", "csv") in files


def test_a_missing_stream_file_is_noted(fx: Fixture) -> None:
    assert fx.session.recording_dir is not None
    (fx.data_dir / fx.session.recording_dir / "robot_state.arrows").unlink()
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    s = _json(files, _ses(fx, "session", "json"))
    assert s["recording"]["missing_streams"] == ["robot_state"] and "robot_state" in s["recording"]["note"]
    assert "robot_state" not in s["streams"] and not any("robot_state" in n for n in files)
    assert set(s["streams"]) == set(fx.tables) - {"robot_state"}


def test_a_missing_recording_directory_gives_an_archive_without_streams(fx: Fixture) -> None:
    assert fx.session.recording_dir is not None
    shutil.rmtree(fx.data_dir / fx.session.recording_dir)
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    s = _json(files, _ses(fx, "session", "json"))
    assert s["streams"] == {} and "was not found" in s["recording"]["note"]
    assert sorted(s["recording"]["missing_streams"]) == sorted(fx.tables)
    assert not any(f"/{m}/" in n for n in files for m in ("eyetrack", "motion", "beh", "misc"))
    assert _tsv(files[_ses(fx, "events", "tsv")])  # the database's tables are still there


def test_a_session_that_recorded_nothing_is_exported_without_streams(fx: Fixture) -> None:
    other = fx.other_sessions[0]
    assert other.recording_dir is None
    files = unzip(session_archive(fx.store, fx.data_dir, other.id))
    s = _json(files, layout.session_file("Q-2", other.id, "session", "json"))
    assert s["recording"]["recorded"] is False and "without recording" in s["recording"]["note"]
    assert s["streams"] == {} and s["calibration_id"] is None
    assert layout.session_file("Q-2", other.id, "calibration", "json") not in files
    assert _tsv(files[layout.session_file("Q-2", other.id, "runs", "tsv")]) == []
    assert files[layout.session_file("Q-2", other.id, "runs", "tsv")].startswith(b"run_id\tname\t")


def test_a_running_session_is_exported_with_its_data_so_far(tmp_path: Path) -> None:
    fx = build_study(tmp_path, end=False)
    assert fx.session.status == "running" and fx.session.recording_dir is not None
    path = fx.data_dir / fx.session.recording_dir / "emg.arrows"
    schema = schema_of("emg")
    table = synth(schema, 10_000)
    write_stream(path, schema, table, 2000, close=False)  # the recorder is still writing
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    s = _json(files, _ses(fx, "session", "json"))
    assert s["status"] == "running" and s["ended_at"] is None and "still running" in s["note"]
    assert s["streams"]["emg"]["rows"] == 10_000 and s["streams"]["emg"]["truncated"] is False
    tear(path, 50)  # a message half written at the moment of the export
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    info = _json(files, _ses(fx, "session", "json"))["streams"]["emg"]
    assert info["rows"] == 8000 and info["truncated"] is True and "still running" in info["note"]
    sessions = _tsv(files[layout.participant_file("P07", "sessions", "tsv")])
    assert sessions[0]["status"] == "running" and sessions[0]["ended_at"] == "n/a"
    fx.store.close()


# -- checks up front, and memory ---------------------------------------------------------------------------
def test_unknown_sessions_and_studies_are_refused_before_any_byte(fx: Fixture) -> None:
    with pytest.raises(NotFoundError, match="session 999"):
        session_archive(fx.store, fx.data_dir, 999)
    with pytest.raises(NotFoundError, match="study 999"):
        study_archive(fx.store, fx.data_dir, 999)
    with pytest.raises(InputDataError):
        session_archive(fx.store, fx.data_dir, fx.session.id, "xml")


def test_the_archive_streams_with_memory_bounded_far_below_the_stream(
    fx: Fixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Small pieces and row groups, so that a stream of a few MB is far larger than the bound.
    monkeypatch.setattr(archive_mod, "CSV_PIECE_ROWS", 4096)
    monkeypatch.setattr(archive_mod, "ROW_GROUP_ROWS", 16_384)
    assert fx.session.recording_dir is not None
    folder = fx.data_dir / fx.session.recording_dir
    for p in folder.iterdir():
        p.unlink()
    n = 2_000_000  # 40 MB of Arrow data, ~110 MB of CSV
    schema = schema_of("emg")
    big = synth(schema, n)
    write_stream(folder / "emg.arrows", schema, big, 2000)
    del big
    bound = 12 * 2**20
    total = 0
    arrow_live: list[int] = []
    tracemalloc.start()
    try:
        for chunk in session_archive(fx.store, fx.data_dir, fx.session.id):
            total += len(chunk)
            arrow_live.append(pa.total_allocated_bytes())
            assert len(chunk) < 4 * archive_mod.CHUNK_BYTES
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert total > 100 * 2**20 > 8 * bound  # the archive is far larger than the bound ...
    assert peak < bound, f"Python memory peaked at {peak / 2**20:.1f} MiB"  # ... and was never held
    assert max(arrow_live) < bound, f"Arrow held {max(arrow_live) / 2**20:.1f} MiB"


def test_a_file_that_is_not_named_like_a_stream_is_skipped_and_noted(fx: Fixture) -> None:
    assert fx.session.recording_dir is not None
    folder = fx.data_dir / fx.session.recording_dir
    shutil.copy(folder / "events.arrows", folder / "events-copy.arrows")
    files = unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    s = _json(files, _ses(fx, "session", "json"))
    assert list(s["recording"]["skipped_files"]) == ["events-copy.arrows"]
    assert "events-copy" not in s["streams"] and not any("events-copy" in n for n in files)


def test_the_parquet_spool_is_removed_after_an_export_and_when_one_is_abandoned(
    fx: Fixture, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    spool_dir = tmp_path / "spool"
    spool_dir.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(spool_dir))
    assert fx.session.recording_dir is not None
    schema = schema_of("emg")
    write_stream(fx.data_dir / fx.session.recording_dir / "emg.arrows", schema, synth(schema, 400_000), 80)
    unzip(session_archive(fx.store, fx.data_dir, fx.session.id))
    assert list(spool_dir.iterdir()) == []
    chunks = iter(session_archive(fx.store, fx.data_dir, fx.session.id))
    seen = False
    for _ in chunks:
        if list(spool_dir.iterdir()):
            seen = True  # inside the EMG stream's CSV entry, its Parquet being spooled
            break
    assert seen
    chunks.close()  # type: ignore[attr-defined]  # the client went away
    assert list(spool_dir.iterdir()) == []


def test_entries_are_regular_files_stored_or_deflated_as_documented(fx: Fixture) -> None:
    data = b"".join(session_archive(fx.store, fx.data_dir, fx.session.id))
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        for info in z.infolist():
            assert info.external_attr >> 16 == 0o100644, info.filename
            stored = info.filename.endswith((".csv", ".parquet"))
            assert info.compress_type == (zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED), (
                info.filename
            )
