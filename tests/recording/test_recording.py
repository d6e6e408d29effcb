"""The recording format: round trips, appends from blocks, rows and threads, refusals, torn tails."""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pytest

from backend.errors import ConflictError, InputDataError
from backend.recording import (
    STREAMS,
    Recording,
    describe_recording,
    iter_batches,
    list_streams,
    read_stream,
    read_stream_report,
    stream_metadata,
)
from backend.recording.streams import (
    METADATA_KEY,
    binocular_row,
    event_row,
    gaze_3d_row,
    head_pose_row,
    plane_gaze_row,
    robot_state_row,
)
from backend.types import (
    ArmState,
    BinocularSample,
    GazePoint,
    GripperState,
    HeadPoseSample,
    PlaneGazeSample,
    PupilObs,
    Vec3,
)

EMG = ["biceps_left", "triceps_left", "deltoid_anterior"]


def _open_all(rec: Recording) -> dict[str, object]:
    return {
        "gaze_binocular": rec.open_stream("gaze_binocular", rate_hz=1000.0, device="test cameras"),
        "gaze_3d": rec.open_stream("gaze_3d"),
        "head_pose": rec.open_stream("head_pose", device="test motion capture"),
        "plane_gaze": rec.open_stream("plane_gaze", rate_hz=None),
        "robot_state": rec.open_stream("robot_state", joints=3),
        "events": rec.open_stream("events"),
        "emg": rec.open_stream("emg", rate_hz=2000.0, channels=EMG, unit="uV", device="test amplifier"),
    }


def test_every_standard_stream_round_trips_with_its_units_and_metadata(tmp_path: Path) -> None:
    left = PupilObs(101.5, 80.25, True, 0.75, 12.5)
    right = PupilObs.lost()
    arm = ArmState(0.0, (0.1, -0.2, 0.3), Vec3(1.0, 25.0, 10.0), GripperState.CLOSED, True, False)
    with Recording(tmp_path / "s", t0_unix_s=1.7e9) as rec:
        w = _open_all(rec)
        for i in range(5):
            t = i * 0.01
            w["gaze_binocular"].append(binocular_row(BinocularSample(99.0, left, right), t))  # type: ignore[attr-defined]
            w["gaze_3d"].append(gaze_3d_row(GazePoint(99.0, Vec3(1, 2, 3), Vec3(0.1, 0.2, 0.3)), t))  # type: ignore[attr-defined]
            w["head_pose"].append(head_pose_row(HeadPoseSample(99.0, Vec3(1.0, 75.0, 25.0), (1.0, 0.0, 0.0, 0.0), i != 3), t))  # type: ignore[attr-defined]
            w["plane_gaze"].append(plane_gaze_row(PlaneGazeSample(99.0, 640.0, 360.0, i % 2 == 0), t))  # type: ignore[attr-defined]
            w["robot_state"].append(robot_state_row(arm, t))  # type: ignore[attr-defined]
            w["events"].append(event_row(t, "move", {"to": [1, 2, 3], "sd": math.nan}))  # type: ignore[attr-defined]
        w["emg"].append_columns(  # type: ignore[attr-defined]
            {"t_s": np.arange(5) * 0.01, **{c: np.full(5, k + 0.5) for k, c in enumerate(EMG)}}
        )

    assert sorted(list_streams(tmp_path / "s")) == sorted(STREAMS)
    for name in STREAMS:
        path = tmp_path / "s" / f"{name}.arrows"
        report = read_stream_report(path)
        assert report.rows == 5 and report.closed and not report.truncated, name
        table = report.table
        meta = report.metadata
        assert table.schema.names[0] == "t_s" and table.schema.field(0).type == pa.float64()
        assert meta["stream"] == name and meta["kind"] == name
        assert meta["clock"].startswith("t_s: seconds on the session's monotonic clock")
        assert set(meta["units"]) == set(table.schema.names) and meta["units"]["t_s"] == "s"
        assert set(meta["description"]) == set(table.schema.names)
        assert meta["t0_unix_s"] == 1.7e9
        assert stream_metadata(path) == meta
        assert table.column("t_s").to_pylist() == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04])

    g = read_stream(tmp_path / "s" / "gaze_binocular.arrows").to_pylist()[0]
    assert g["left_x_px"] == 101.5 and g["left_y_px"] == 80.25 and g["left_diameter_px"] == 12.5
    assert g["left_valid"] is True and g["left_confidence"] == 0.75
    assert math.isnan(g["right_x_px"]) and g["right_valid"] is False
    meta = stream_metadata(tmp_path / "s" / "gaze_binocular.arrows")
    assert (
        meta["rate_hz"] == 1000.0 and meta["device"] == "test cameras" and meta["units"]["left_x_px"] == "px"
    )
    assert stream_metadata(tmp_path / "s" / "plane_gaze.arrows")["rate_hz"] is None
    assert stream_metadata(tmp_path / "s" / "gaze_3d.arrows")["units"]["sd_z_cm"] == "cm"
    h = read_stream(tmp_path / "s" / "head_pose.arrows").to_pylist()
    assert h[0]["y_cm"] == 75.0 and h[0]["qw"] == 1.0 and h[0]["valid"] is True and h[3]["valid"] is False

    r = read_stream(tmp_path / "s" / "robot_state.arrows")
    assert r.schema.names == [
        "t_s", "ee_x_cm", "ee_y_cm", "ee_z_cm", "gripper", "moving", "stopped",
        "joint_0_rad", "joint_1_rad", "joint_2_rad",
    ]  # fmt: skip
    row = r.to_pylist()[0]
    assert row["gripper"] == "closed" and row["moving"] is True and row["joint_1_rad"] == -0.2

    e = read_stream(tmp_path / "s" / "events.arrows").to_pylist()[0]
    assert e["kind"] == "move" and json.loads(e["detail"]) == {"to": [1, 2, 3], "sd": None}

    emg = read_stream_report(tmp_path / "s" / "emg.arrows")
    assert emg.table.schema.names == ["t_s", *EMG]
    assert all(emg.table.schema.field(c).type == pa.float32() for c in EMG)
    assert emg.metadata["units"]["biceps_left"] == "uV" and emg.metadata["rate_hz"] == 2000.0
    assert emg.table.column("deltoid_anterior").to_pylist() == [2.5] * 5


def test_block_and_row_appends_interleave_in_order(tmp_path: Path) -> None:
    with Recording(tmp_path / "s") as rec:
        emg = rec.open_stream("emg", rate_hz=2000.0, channels=["a", "b"])
        n = 0
        for k in range(30):
            if k % 3 == 0:
                emg.append((n / 2000.0, float(n), -float(n)))
                emg.append({"t_s": (n + 1) / 2000.0, "a": float(n + 1), "b": -float(n + 1)})
                n += 2
            else:
                idx = np.arange(n, n + 7)
                emg.append_columns({"t_s": idx / 2000.0, "a": idx.astype(float), "b": -idx.astype(float)})
                n += 7
            if k % 10 == 0:
                rec.flush()
    table = read_stream(tmp_path / "s" / "emg.arrows")
    assert table.num_rows == n
    assert table.column("a").to_pylist() == [float(i) for i in range(n)]
    assert table.column("b").to_pylist() == [-float(i) for i in range(n)]
    assert np.all(np.diff(table.column("t_s").to_numpy()) > 0)


def test_appends_from_several_threads_are_all_written(tmp_path: Path) -> None:
    n_threads, per_thread = 6, 2000
    with Recording(tmp_path / "s") as rec:
        events = rec.open_stream("events")
        emg = rec.open_stream("emg", rate_hz=1000.0, channels=["ch"])
        start = threading.Barrier(n_threads)

        def work(k: int) -> None:
            start.wait()
            for i in range(per_thread):
                events.append((float(i), f"thread{k}", json.dumps({"i": i})))
                if i % 100 == 0:
                    emg.append_columns({"t_s": np.full(10, float(k)), "ch": np.full(10, float(i))})

        threads = [threading.Thread(target=work, args=(k,)) for k in range(n_threads)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    table = read_stream(tmp_path / "s" / "events.arrows")
    assert table.num_rows == n_threads * per_thread
    for k in range(n_threads):
        mine = [
            json.loads(d)["i"]
            for d, kind in zip(table["detail"].to_pylist(), table["kind"].to_pylist(), strict=True)
            if kind == f"thread{k}"
        ]
        assert mine == list(range(per_thread))  # each thread's samples in its own order
    assert read_stream(tmp_path / "s" / "emg.arrows").num_rows == n_threads * (per_thread // 100) * 10
    assert rec.dropped == 0


def test_an_existing_stream_is_never_reopened_or_overwritten(tmp_path: Path) -> None:
    d = tmp_path / "s"
    with Recording(d) as rec:
        w = rec.open_stream("events")
        w.append((0.0, "a", "{}"))
        with pytest.raises(ConflictError):
            rec.open_stream("events")
    before = (d / "events.arrows").read_bytes()
    with Recording(d) as again, pytest.raises(ConflictError, match="never overwritten"):
        again.open_stream("events")
    assert (d / "events.arrows").read_bytes() == before
    assert [p.name for p in d.iterdir()] == ["events.arrows"]  # no temporary files left behind


def test_appends_after_close_are_refused_and_bad_rows_are_explained(tmp_path: Path) -> None:
    with Recording(tmp_path / "s") as rec:
        w = rec.open_stream("plane_gaze")
        with pytest.raises(InputDataError, match="4 values"):
            w.append((0.0, 1.0))
        with pytest.raises(InputDataError, match="lacks column 'valid'"):
            w.append({"t_s": 0.0, "x_px": 1.0, "y_px": 2.0})
        with pytest.raises(InputDataError, match="exactly the columns"):
            w.append_columns({"t_s": [0.0]})
        with pytest.raises(InputDataError, match="equal lengths"):
            w.append_columns({"t_s": [0.0, 1.0], "x_px": [1.0], "y_px": [1.0], "valid": [True]})
        with pytest.raises(InputDataError, match="joint count"):
            rec.open_stream("robot_state")
        with pytest.raises(InputDataError, match="channel names"):
            rec.open_stream("emg", rate_hz=100.0)
        with pytest.raises(InputDataError, match="sampling rate"):
            rec.open_stream("emg", channels=["a"])
        with pytest.raises(InputDataError, match="unknown stream kind"):
            rec.open_stream("eeg")
        with pytest.raises(InputDataError, match="no parameter"):
            rec.open_stream("gaze_3d", joints=3)
        w.close()
        with pytest.raises(ConflictError):
            w.append((0.0, 1.0, 2.0, True))
    with pytest.raises(ConflictError):
        rec.open_stream("events")
    assert read_stream_report(tmp_path / "s" / "plane_gaze.arrows").closed


def test_values_that_do_not_fit_are_rejected_and_counted_not_the_whole_batch(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.ERROR)
    with Recording(tmp_path / "s") as rec:
        w = rec.open_stream("plane_gaze")
        w.append((0.0, 1.0, 2.0, True))
        w.append((0.01, "not a number", 2.0, True))
        w.append((0.02, 3.0, 4.0, False))
    assert w.rejected == 1 and w.written == 2
    assert read_stream(tmp_path / "s" / "plane_gaze.arrows").column("x_px").to_pylist() == [1.0, 3.0]
    assert "rejected" in caplog.text


def test_a_full_queue_drops_are_counted_and_logged(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.ERROR)
    with Recording(tmp_path / "s", max_pending_samples=50) as rec:
        w = rec.open_stream("events")
        for i in range(500):  # far faster than one 40 ms write cycle
            w.append((float(i), "x", "{}"))
    written = read_stream(tmp_path / "s" / "events.arrows").num_rows
    assert w.dropped > 0 and rec.dropped == w.dropped
    assert w.appended == written and written + w.dropped == 500
    assert "queue full" in caplog.text


def test_samples_reach_the_file_within_the_flush_interval_without_close(tmp_path: Path) -> None:
    rec = Recording(tmp_path / "s")
    try:
        w = rec.open_stream("events")
        w.append((0.0, "a", "{}"))
        deadline = time.monotonic() + 2.0
        rows = 0
        while time.monotonic() < deadline and rows == 0:
            time.sleep(0.01)
            rows = read_stream_report(tmp_path / "s" / "events.arrows").rows
        assert rows == 1
        report = read_stream_report(tmp_path / "s" / "events.arrows")
        assert not report.closed and not report.truncated  # live: no end marker yet, nothing torn
        time.sleep(0.3)
        intervals = list(rec.cycle_intervals_s)[1:]
        assert intervals and max(intervals) < 0.5
    finally:
        rec.close()


def _batched_file(path: Path) -> Path:
    with Recording(path.parent / "src") as rec:
        w = rec.open_stream("emg", rate_hz=100.0, channels=["a"])
        i = 0
        for k in range(6):
            n = k + 1
            w.append_columns({"t_s": np.arange(i, i + n) / 100.0, "a": np.arange(i, i + n)})
            i += n
            rec.flush()  # one batch each
    return path.parent / "src" / "emg.arrows"


def test_a_file_cut_at_any_offset_reads_as_a_prefix_of_whole_batches(tmp_path: Path) -> None:
    src = _batched_file(tmp_path / "x")
    data = src.read_bytes()
    it = iter_batches(src)
    boundaries = [it.valid_bytes]  # the end of the schema
    rows = [0]
    for batch in it:
        boundaries.append(it.valid_bytes)
        rows.append(rows[-1] + batch.num_rows)
    assert it.closed and len(boundaries) == 7 and boundaries[-1] == len(data) - 8
    full = read_stream(src).column("a").to_pylist()
    cut = tmp_path / "cut.arrows"
    for offset in range(boundaries[0], len(data) + 1):
        cut.write_bytes(data[:offset])
        report = read_stream_report(cut)  # never raises
        complete = max(k for k, b in enumerate(boundaries) if b <= offset)
        assert report.batches == complete, offset
        assert report.table.column("a").to_pylist() == full[: rows[complete]], offset
        at_boundary = offset in boundaries or offset == len(data)
        assert report.truncated == (not at_boundary), offset
        assert report.closed == (offset == len(data)), offset
        assert report.valid_bytes == boundaries[complete]
    # describe_recording says it too
    cut.write_bytes(data[: boundaries[3] + 5])
    d = describe_recording(tmp_path)
    assert d["streams"]["cut"]["truncated"] and d["streams"]["cut"]["rows"] == rows[3] and d["truncated"]
    # Cut inside the schema: the writer never leaves such a file (the schema is in place
    # before the name exists), so it is damage, reported as such.
    for offset in (1, 4, 8, boundaries[0] - 1):
        cut.write_bytes(data[:offset])
        with pytest.raises(InputDataError, match="damaged before its first sample|not an Arrow"):
            read_stream(cut)


def test_files_that_are_not_recordings_raise_input_data_error(tmp_path: Path) -> None:
    cases = {
        "empty.arrows": b"",
        "text.arrows": b"t_s,x\n0.0,1.0\n",
        "zeros.arrows": bytes(64),
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
    plain = pa.schema([("t_s", pa.float64())])
    with ipc.new_stream(tmp_path / "foreign.arrows", plain) as w:
        w.write_batch(pa.record_batch([pa.array([0.0])], schema=plain))
    no_t = pa.schema([("x", pa.float64())], metadata={METADATA_KEY: json.dumps({"stream": "x"}).encode()})
    with ipc.new_stream(tmp_path / "no_t.arrows", no_t) as w:
        w.write_batch(pa.record_batch([pa.array([0.0])], schema=no_t))
    for name in [*cases, "foreign.arrows", "no_t.arrows"]:
        with pytest.raises(InputDataError, match="not a Vergence recording"):
            read_stream(tmp_path / name)
        with pytest.raises(InputDataError):
            stream_metadata(tmp_path / name)
    d = describe_recording(tmp_path)
    assert sorted(d["errors"]) == sorted(
        n.removesuffix(".arrows") for n in [*cases, "foreign.arrows", "no_t.arrows"]
    )


def test_describe_recording_summarises_every_stream(tmp_path: Path) -> None:
    d = tmp_path / "session-1"
    with Recording(d) as rec:
        g = rec.open_stream("gaze_binocular", rate_hz=100.0)
        rec.open_stream("gaze_3d")  # opened, never written: an empty stream
        for i in range(101):
            g.append(
                binocular_row(
                    BinocularSample(0.0, PupilObs(1, 2, True), PupilObs(3, 4, True)), 0.5 + i * 0.01
                )
            )
    (d / "notes.txt").write_text("not a stream")
    out = describe_recording(d)
    assert set(out["streams"]) == {"gaze_binocular", "gaze_3d"}
    s = out["streams"]["gaze_binocular"]
    assert s["rows"] == 101 and s["first_t_s"] == 0.5 and s["last_t_s"] == pytest.approx(1.5)
    assert s["rate_hz"] == pytest.approx(100.0) and s["nominal_rate_hz"] == 100.0
    assert (
        s["closed"]
        and not s["truncated"]
        and s["monotonic"]
        and s["bytes"] == (d / "gaze_binocular.arrows").stat().st_size
    )
    empty = out["streams"]["gaze_3d"]
    assert empty["rows"] == 0 and empty["first_t_s"] is None and empty["rate_hz"] is None and empty["closed"]
    assert out["total_bytes"] == s["bytes"] + empty["bytes"] and not out["truncated"] and out["errors"] == []
    json.dumps(out, allow_nan=False)  # tool-facing: plain JSON
