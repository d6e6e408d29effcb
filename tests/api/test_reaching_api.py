"""The guided-reaching API against the real app: layouts per study, a run on the simulated
Panda rig (fast simulated time), results stored and listed, bad input refused."""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from tests.authn import authorize


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(
        data_dir=tmp_path,
        sim={"arm_model": "builtin", "time_scale": 100.0},
        server={"enable_viser": False},
        reaching={"cycles": 1, "blocks": 1, "random_between": 1},
    )
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield authorize(c)


@pytest.fixture
def long_run_client(tmp_path: Path) -> Iterator[TestClient]:
    """A 24-reach schedule at real time: a run that is surely still going when stopped."""
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}, server={"enable_viser": False})
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield authorize(c)


def test_the_layout_is_the_papers_until_a_study_saves_its_own(client: TestClient) -> None:
    ws = client.get("/api/v1/reaching/workspace").json()
    assert [b["name"] for b in ws["layout"]["buttons"]] == ["L", "S", "RP"]
    assert not ws["stored"] and len(ws["targets"]) == 6
    study = client.post("/api/v1/studies", json={"name": "pilot"}).json()
    layout = ws["layout"]
    layout["buttons"][0]["x_px"] += 20
    layout["buttons"].append(
        {
            "name": "Help",
            "action": "custom",
            "x_px": 10,
            "y_px": 10,
            "width_px": 100,
            "height_px": 60,
            "dwell_s": 1.5,
        }
    )
    saved = client.put(f"/api/v1/reaching/layout?study_id={study['id']}", json=layout)
    assert saved.status_code == 200, saved.text
    again = client.get(f"/api/v1/reaching/workspace?study_id={study['id']}").json()
    assert again["stored"] and again["layout"] == layout
    # The default study still has the paper's layout.
    assert not client.get("/api/v1/reaching/workspace").json()["stored"]


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda b: b.__setitem__("x_px", 5000), "outside"),
        (lambda b: b.__setitem__("dwell_s", 0.05), "dwell"),
        (lambda b: b.__setitem__("action", "explode"), "action"),
        (lambda b: b.__setitem__("width_px", -5), "positive"),
    ],
)
def test_a_bad_layout_is_refused_and_the_stored_one_kept(client: TestClient, change, words: str) -> None:  # type: ignore[no-untyped-def]
    layout = client.get("/api/v1/reaching/workspace").json()["layout"]
    good = client.put("/api/v1/reaching/layout", json=layout)
    assert good.status_code == 200
    change(layout["buttons"][1])
    r = client.put("/api/v1/reaching/layout", json=layout)
    assert r.status_code == 422 and words in r.json()["detail"]
    assert client.get("/api/v1/reaching/workspace").json()["layout"]["buttons"][1]["x_px"] != 5000


@pytest.mark.slow
def test_a_run_reaches_every_target_and_is_stored(client: TestClient) -> None:
    pid = client.post("/api/v1/participants", json={"code": "P01"}).json()["id"]
    assert (
        client.post("/api/v1/reaching/runs", json={"participant_id": 99, "subroutine": 2}).status_code == 404
    )
    assert (
        client.post("/api/v1/reaching/runs", json={"participant_id": pid, "subroutine": 4}).status_code == 422
    )
    r = client.post("/api/v1/reaching/runs", json={"participant_id": pid, "subroutine": 2})
    assert r.status_code == 201, r.text
    assert (
        client.post("/api/v1/reaching/runs", json={"participant_id": pid, "subroutine": 2}).status_code == 409
    )
    deadline = time.monotonic() + 120
    heard: list[str] = []
    while True:
        s = client.get("/api/v1/reaching/state").json()
        heard += [x["name"] for x in s["selections"]]
        if not s["running"]:
            break
        assert time.monotonic() < deadline, "the run did not finish"
        time.sleep(0.2)
    assert s["error"] is None and s["saved_run_id"] is not None
    # Selections stay with the run: each console reads them after its own cursor.
    all_sel = client.get("/api/v1/reaching/state").json()["selections"]
    assert len(all_sel) >= 4 and client.get("/api/v1/reaching/state").json()["selections"] == all_sel
    later = client.get(f"/api/v1/reaching/state?since_s={all_sel[1]['t_s']}").json()["selections"]
    assert later == [x for x in all_sel if x["t_s"] > all_sel[1]["t_s"]] and len(later) < len(all_sel)
    kinds = " ".join(d["kind"] for d in client.get("/api/v1/devices").json())
    assert "Panda" in kinds and "EyeX" in kinds
    assert s["done"] == s["total"] == 4
    assert "target" in heard
    runs = client.get(f"/api/v1/reaching/results?participant_id={pid}").json()
    assert len(runs) == 1 and runs[0]["subroutine"] == 2 and runs[0]["success_rate"] == 1.0
    assert len(runs[0]["reaches"]) == 4 and all(x["duration_s"] > 0 for x in runs[0]["reaches"])


def test_stop_and_emergency_stop(long_run_client: TestClient) -> None:
    client = long_run_client
    pid = client.post("/api/v1/participants", json={"code": "P02"}).json()["id"]
    # Pressed before any run: latched all the same, and the reset clears it.
    assert client.post("/api/v1/reaching/estop").json()["estopped"]
    assert (
        client.post("/api/v1/reaching/runs", json={"participant_id": pid, "subroutine": 2}).status_code == 409
    )
    assert not client.post("/api/v1/reaching/estop/reset").json()["estopped"]
    run = client.post("/api/v1/reaching/runs", json={"participant_id": pid, "subroutine": 2}).json()
    assert run["participant_id"] == pid and run["study_id"] is not None
    time.sleep(0.5)
    s = client.post("/api/v1/reaching/estop").json()
    assert s["estopped"]
    time.sleep(0.3)
    s = client.get("/api/v1/reaching/state").json()
    # A run halted for safety is abandoned: not running, not stored, and it says why.
    assert not s["running"] and s["ended_by"] == "emergency stop" and s["estopped"]
    # No new run while the emergency stop is latched; after the reset, yes.
    r = client.post("/api/v1/reaching/runs", json={"participant_id": pid, "subroutine": 2})
    assert r.status_code == 409 and "emergency stop" in r.json()["detail"]
    s = client.post("/api/v1/reaching/estop/reset").json()
    assert not s["estopped"]
    assert (
        client.post("/api/v1/reaching/runs", json={"participant_id": pid, "subroutine": 2}).status_code == 201
    )
    assert client.get("/api/v1/reaching/state").json()["ended_by"] is None
    assert client.get("/api/v1/reaching/state").json()["running"]
    client.post("/api/v1/reaching/stop")
    time.sleep(0.3)
    s = client.get("/api/v1/reaching/state").json()
    assert not s["running"] and s["ended_by"] == "stopped"
    assert client.get("/api/v1/reaching/results").json() == []  # abandoned runs are not stored


@pytest.mark.slow
def test_the_plane_is_measured_by_touching_its_corners_and_used_by_the_next_run(client: TestClient) -> None:
    from backend.control.workspace import WorkspacePlane
    from backend.runtime.reaching_rig import HOVER_M, plane_in_base

    study = client.post("/api/v1/studies", json={"name": "measured"}).json()
    assert not client.get(f"/api/v1/reaching/workspace?study_id={study['id']}").json()["plane_measured"]
    fit = client.post(f"/api/v1/reaching/plane/measure?study_id={study['id']}")
    assert fit.status_code == 200, fit.text
    f = fit.json()
    assert f["rms_mm"] < 6.0 and len(f["errors_mm"]) == 4
    assert abs(f["size_cm"][0] - 32.0) < 1.0 and abs(f["size_cm"][1] - 24.0) < 1.0
    ws = client.get(f"/api/v1/reaching/workspace?study_id={study['id']}").json()
    assert ws["plane_measured"] and ws["plane_rms_mm"] == pytest.approx(f["rms_mm"])
    # The measured plane maps the board's centre to within a centimetre of the true one.
    store = client.app.state.store  # type: ignore[attr-defined]
    measured = WorkspacePlane.from_dict(store.workspace_plane(study["id"])[0])
    true = plane_in_base()
    err = measured.to_base(512, 384, HOVER_M) - true.to_base(512, 384, HOVER_M)
    assert float((err**2).sum() ** 0.5) < 0.01
    assert client.app.state.reaching.plane(study["id"]) is not None  # type: ignore[attr-defined]


def test_the_target_panel_is_configurable_per_study(client: TestClient) -> None:
    study = client.post("/api/v1/studies", json={"name": "targets"}).json()
    url = f"/api/v1/reaching/targets?study_id={study['id']}"
    panel = {
        "plane_size_px": [1024, 768],
        "targets": [
            {"name": "A", "x_px": 200, "y_px": 200, "radius_px": 50},
            {"name": "B", "x_px": 500, "y_px": 250, "radius_px": 50},
            {"name": "C", "x_px": 800, "y_px": 200, "radius_px": 50},
        ],
    }
    r = client.put(url, json=panel)
    assert r.status_code == 200, r.text
    assert [t["name"] for t in r.json()["targets"]] == ["A", "B", "C"]
    # Refused, and the stored panel kept: on the L button, overlapping, too few, malformed.
    on_button = {
        **panel,
        "targets": [*panel["targets"][:2], {"name": "C", "x_px": 170, "y_px": 700, "radius_px": 40}],
    }
    assert "gaze button" in client.put(url, json=on_button).json()["detail"]
    overlap = {
        **panel,
        "targets": [*panel["targets"][:2], {"name": "C", "x_px": 520, "y_px": 250, "radius_px": 50}],
    }
    assert "overlap" in client.put(url, json=overlap).json()["detail"]
    assert "three" in client.put(url, json={**panel, "targets": panel["targets"][:2]}).json()["detail"]
    assert client.put(url, json={"targets": "x"}).status_code == 422
    ws = client.get(f"/api/v1/reaching/workspace?study_id={study['id']}").json()
    assert [t["name"] for t in ws["targets"]] == ["A", "B", "C"]


def _table(data: bytes, delimiter: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(data.decode()), delimiter=delimiter))


@pytest.mark.slow
def test_a_run_in_a_recorded_session_is_exported_with_its_duration_streams_and_boundaries(
    client: TestClient,
) -> None:
    """Issue 13: runs.tsv gave a 98 s run a duration of 0.0 and no plane gaze or Panda state
    was recorded. Now the run's streams are in the session's recording on the session clock,
    from its start to its end, with both boundaries in the events."""
    from backend.export import layout
    from tests.export.conftest import unzip

    system = client.app.state.system  # type: ignore[attr-defined]
    pid = client.post("/api/v1/participants", json={"code": "P13"}).json()["id"]
    session = client.post("/api/v1/sessions", json={"participant_id": pid}).json()
    sid = session["id"]
    system.step_sim(1.5)  # the run starts 1.5 s into the session (on the session clock)
    assert (
        client.post("/api/v1/reaching/runs", json={"participant_id": pid, "subroutine": 2}).status_code == 201
    )
    deadline = time.monotonic() + 120
    while client.get("/api/v1/reaching/state").json()["running"]:
        assert time.monotonic() < deadline, "the run did not finish"
        time.sleep(0.2)
    stored = client.get(f"/api/v1/reaching/results?participant_id={pid}").json()
    assert len(stored) == 1
    total_s = stored[0]["total_s"]
    assert total_s > 5.0
    assert client.post(f"/api/v1/sessions/{sid}/end").status_code == 200

    files = unzip([client.get(f"/api/v1/sessions/{sid}/export", params={"formats": "csv"}).content])

    def table(suffix: str) -> list[dict[str, str]]:
        return _table(files[layout.session_file("P13", sid, suffix, "tsv")], "\t")

    runs = table("runs")
    assert len(runs) == 1 and runs[0]["kind"] == "reaching"
    assert runs[0]["reaching_run_id"] == str(stored[0]["id"])
    onset, duration = float(runs[0]["onset"]), float(runs[0]["duration"])
    assert duration == pytest.approx(total_s, abs=1e-3)
    assert onset == pytest.approx(1.5, abs=0.01)
    end = onset + duration

    # Both boundaries in the session's event log, at the run's start and end, with how it ended.
    events = {e["trial_type"]: e for e in table("events")}
    assert float(events["reaching_run_started"]["onset"]) == pytest.approx(onset, abs=0.01)
    ended = events["reaching_run_ended"]
    assert float(ended["onset"]) == pytest.approx(end, abs=0.05)
    detail = json.loads(ended["detail"])
    assert detail["ended_by"] == "finished" and detail["reaching_run_id"] == stored[0]["id"]

    # The run's streams, each spanning the run.
    gaze = _table(files[layout.stream_file("P13", sid, "plane_gaze", "csv", "plane_gaze")], ",")
    panda = _table(files[layout.stream_file("P13", sid, "panda_state", "csv", "robot_state")], ",")
    for rows, rate_hz in ((gaze, 55.0), (panda, 100.0)):
        t = [float(r["t_s"]) for r in rows]
        assert t == sorted(t)
        assert t[0] == pytest.approx(onset, abs=0.1) and t[-1] == pytest.approx(end, abs=0.1)
        assert len(rows) == pytest.approx(rate_hz * duration, rel=0.1)
    assert len([c for c in panda[0] if c.startswith("joint_")]) == 7
    assert {"x_px", "y_px", "valid"} <= set(gaze[0])
    # The recording's events stream has the boundaries and the gaze-button selections.
    recorded = _table(files[layout.stream_file("P13", sid, "events", "csv", "events")], ",")
    kinds = [r["kind"] for r in recorded]
    assert "reaching_run_started" in kinds and "reaching_run_ended" in kinds
    assert "reaching_selection" in kinds
    started = next(r for r in recorded if r["kind"] == "reaching_run_started")
    assert float(started["t_s"]) == pytest.approx(onset, abs=0.01)


def test_a_stopped_or_emergency_stopped_run_logs_how_it_ended(long_run_client: TestClient) -> None:
    client = long_run_client
    pid = client.post("/api/v1/participants", json={"code": "P14"}).json()["id"]
    sid = client.post("/api/v1/sessions", json={"participant_id": pid}).json()["id"]
    for stop in ("/api/v1/reaching/estop", "/api/v1/reaching/stop"):
        assert (
            client.post("/api/v1/reaching/runs", json={"participant_id": pid, "subroutine": 2}).status_code
            == 201
        )
        time.sleep(0.5)
        client.post(stop)
        deadline = time.monotonic() + 30
        while client.get("/api/v1/reaching/state").json()["running"]:
            assert time.monotonic() < deadline, "the run did not stop"
            time.sleep(0.1)
        client.post("/api/v1/reaching/estop/reset")
    events = client.get(f"/api/v1/sessions/{sid}/events").json()["items"]
    ends = [e["detail"] for e in events if e["kind"] == "reaching_run_ended"]
    # Each run logged how it ended. Not in order: without the app's threads the session clock
    # stands still, so both runs start at the same session time and the log's order by time
    # depends on how long each ran (it flipped once in CI).
    assert sorted(e["ended_by"] for e in ends) == ["emergency stop", "stopped"]
    assert all(e["duration_s"] > 0 and "reaching_run_id" not in e for e in ends)
    assert [e["kind"] for e in events].count("reaching_run_started") == 2
    # Abandoned runs are no results, but what they recorded is in the session's streams.
    streams = client.get(f"/api/v1/sessions/{sid}/recording").json()["streams"]
    assert streams["plane_gaze"]["rows"] > 0 and streams["panda_state"]["rows"] > 0
    assert client.get(f"/api/v1/sessions/{sid}/runs").json() == []
