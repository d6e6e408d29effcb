"""The EMG API against the real app: a CSV and an EDF+ upload analysed and stored, listed,
plotted; a paired comparison over participants; bad files refused with 422 and nothing stored."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import edfio
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from tests.authn import authorize

FS = 1000.0
MAPPING = {"deltoid": "EMG1", "biceps brachii": "EMG2", "triceps brachii": "EMG3"}
RUNS = [["sub1", 10.5, 13.5], ["sub2", 14.5, 17.5]]  # session clock (offset 10 s)


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}, server={"enable_viser": False})
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield authorize(c)


def _signals(with_gain: float, seed: int) -> tuple[np.ndarray, list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    t = np.arange(int(8 * FS)) / FS
    gain = np.where(t < 4, 1.0, with_gain)
    return t, [k * gain * np.sin(2 * np.pi * 80 * t + rng.uniform(0, 6)) for k in (1.0, 2.0, 0.5)]


def _csv(with_gain: float = 0.4, seed: int = 0) -> bytes:
    t, sig = _signals(with_gain, seed)
    lines = ["t_s,EMG1,EMG2,EMG3"] + [
        f"{t[i]:.4f},{sig[0][i]:.5f},{sig[1][i]:.5f},{sig[2][i]:.5f}" for i in range(len(t))
    ]
    return ("\n".join(lines) + "\n").encode()


def _post(client: TestClient, pid: int, data: bytes, name: str = "p.csv", **form: str) -> httpx.Response:
    fields = {
        "participant_id": str(pid),
        "mapping": json.dumps(MAPPING),
        "runs": json.dumps(RUNS),
        "offset_s": "10",
    }
    fields.update(form)
    return client.post("/api/v1/emg/imports", files={"file": (name, data)}, data=fields)


def _participant(client: TestClient, code: str) -> int:
    return int(client.post("/api/v1/participants", json={"code": code}).json()["id"])


def test_a_csv_upload_is_analysed_stored_listed_and_plotted(client: TestClient) -> None:
    pid = _participant(client, "E01")
    r = _post(client, pid, _csv())
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["muscles"] == ["deltoid", "biceps brachii", "triceps brachii"] and out[
        "rate_hz"
    ] == pytest.approx(FS)
    # Normalised to the experiment maximum (a ripple peak of the RMS envelope): a little under 1.
    sub1, sub2 = out["summary"]["sub1"]["global"], out["summary"]["sub2"]["global"]
    assert sub1 == pytest.approx(1.0, rel=0.06) and sub2 / sub1 == pytest.approx(0.4, rel=0.03)
    assert out["runs"][0] == {"name": "sub1", "start_s": 10.5, "end_s": 13.5}
    listed = client.get(f"/api/v1/emg/imports?participant_id={pid}").json()
    assert [x["id"] for x in listed] == [out["id"]]
    png = client.get(f"/api/v1/emg/imports/{out['id']}/plot.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert png.content[:8] == b"\x89PNG\r\n\x1a\n"
    assert client.get("/api/v1/emg/imports/999/plot.png").status_code == 404


def test_an_edf_plus_upload_aligned_by_its_sync_event(client: TestClient) -> None:
    pid = _participant(client, "E02")
    t, sig = _signals(0.5, 1)
    signals = [
        edfio.EdfSignal(s, FS, label=f"EMG{i + 1}", physical_dimension="uV", physical_range=(-3, 3))
        for i, s in enumerate(sig)
    ]
    signals.append(edfio.EdfSignal(np.zeros(800), 100.0, label="ACC", physical_range=(-1, 1)))
    raw = edfio.Edf(signals, annotations=[edfio.EdfAnnotation(1.0, None, "sync")]).to_bytes()
    r = _post(client, pid, raw, name="p.edf", offset_s="", sync_event="sync", sync_session_s="11")
    assert r.status_code == 201, r.text
    summary = r.json()["summary"]
    assert summary["sub2"]["global"] / summary["sub1"]["global"] == pytest.approx(0.5, rel=0.03)


def test_the_paired_comparison_over_participants(client: TestClient) -> None:
    for i, gain in enumerate([0.3, 0.4, 0.5, 0.35]):
        assert _post(client, _participant(client, f"C{i}"), _csv(gain, i)).status_code == 201
    res = client.get("/api/v1/emg/compare?run_a=sub1&run_b=sub2")
    assert res.status_code == 200, res.text
    body = res.json()
    assert body["test"] == "paired t" and body["n"] == 4 and body["p_value"] < 0.05
    assert body["mean_difference"] == pytest.approx(-0.6125, abs=0.06)
    assert client.get("/api/v1/emg/compare?run_a=sub1&run_b=nope").status_code == 422


def test_bad_files_are_refused_with_the_readers_sentence_and_nothing_stored(client: TestClient) -> None:
    pid = _participant(client, "E03")
    bad = _csv().decode().splitlines()
    bad[7] = "0.0060,oops,0.1,0.1"
    r = _post(client, pid, "\n".join(bad).encode())
    assert r.status_code == 422 and "line 8, column 'EMG1': 'oops' is not a number" in r.json()["detail"]
    r = _post(client, pid, _csv(), mapping=json.dumps({"deltoid": "EMG7"}))
    assert r.status_code == 422 and "no channel 'EMG7'" in r.json()["detail"]
    r = _post(client, pid, _csv(), runs="[[1,2]]")
    assert r.status_code == 422 and "run windows" in r.json()["detail"]
    r = _post(client, pid, _csv(), runs=json.dumps([["late", 100, 110]]))
    assert r.status_code == 422 and "no EMG samples" in r.json()["detail"]
    r = _post(client, pid, b"0       " + b"x" * 300, name="t.edf")
    assert r.status_code == 422 and "EDF" in r.json()["detail"]
    assert _post(client, 999, _csv()).status_code == 404
    assert client.get("/api/v1/emg/imports").json() == []


def test_normalised_to_an_uploaded_mvc_recording(client: TestClient) -> None:
    pid = _participant(client, "E03")
    # The MVC recording: the same muscles contracting twice as hard as at the experiment's loudest.
    t, sig = _signals(1.0, 5)
    lines = ["t_s,EMG1,EMG2,EMG3"] + [
        f"{t[i]:.4f},{2 * sig[0][i]:.5f},{2 * sig[1][i]:.5f},{2 * sig[2][i]:.5f}" for i in range(len(t))
    ]
    mvc = ("\n".join(lines) + "\n").encode()
    r = client.post(
        "/api/v1/emg/imports",
        files={"file": ("p.csv", _csv()), "mvc_file": ("mvc.csv", mvc)},
        data={
            "participant_id": str(pid),
            "mapping": json.dumps(MAPPING),
            "runs": json.dumps(RUNS),
            "offset_s": "10",
        },
    )
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["mvc_source"] == "mvc recording"
    # Half of maximum effort: half the level the same file reaches normalised to its own maximum
    # (within the few per cent by which the two envelopes' peak ripples differ).
    own_max = _post(client, pid, _csv()).json()
    assert out["summary"]["sub1"]["global"] / own_max["summary"]["sub1"]["global"] == pytest.approx(
        0.5, rel=0.05
    )
    broken = client.post(
        "/api/v1/emg/imports",
        files={"file": ("p.csv", _csv()), "mvc_file": ("mvc.csv", b"t_s,EMG1\n0,oops\n")},
        data={"participant_id": str(pid), "mapping": json.dumps(MAPPING), "offset_s": "10"},
    )
    assert broken.status_code == 422 and "mvc.csv" in broken.json()["detail"]
    assert len(client.get(f"/api/v1/emg/imports?participant_id={pid}").json()) == 2


def test_aligned_to_a_sync_event_logged_in_the_session(client: TestClient) -> None:
    pid = _participant(client, "E04")
    session = client.post("/api/v1/sessions", json={"participant_id": pid, "record": False}).json()
    event = client.post(
        f"/api/v1/sessions/{session['id']}/events", json={"kind": "sync", "detail": {}}
    ).json()
    t, sig = _signals(0.5, 1)
    signals = [
        edfio.EdfSignal(s, FS, label=f"EMG{i + 1}", physical_dimension="uV", physical_range=(-3, 3))
        for i, s in enumerate(sig)
    ]
    raw = edfio.Edf(signals, annotations=[edfio.EdfAnnotation(1.0, None, "sync")]).to_bytes()
    offset = event["t_s"] - 1.0  # the pulse is at 1 s in the file and at the event's time in the session
    runs = [["sub1", offset + 0.5, offset + 3.5], ["sub2", offset + 4.5, offset + 7.5]]
    r = _post(
        client,
        pid,
        raw,
        name="p.edf",
        offset_s="",
        runs=json.dumps(runs),
        sync_event="sync",
        session_id=str(session["id"]),
        sync_session_event_id=str(event["id"]),
    )
    assert r.status_code == 201, r.text
    assert r.json()["session_id"] == session["id"]
    summary = r.json()["summary"]
    assert summary["sub2"]["global"] / summary["sub1"]["global"] == pytest.approx(0.5, rel=0.03)
    wrong = _post(
        client, pid, raw, name="p.edf", offset_s="", sync_event="sync", sync_session_event_id=str(event["id"])
    )
    assert wrong.status_code == 422 and "session" in wrong.json()["detail"]
