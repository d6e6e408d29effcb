"""The issue's test at full scale: the console server itself (``vergence serve``, simulated
devices) is killed with SIGKILL mid-session. Every stream stays readable, the last gaze
sample is at most 100 ms older than the kill, and a restarted server shows the session
and its recording and can end it."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from backend.recording import read_stream_report
from backend.study.store import Store
from tests.authn import api_token

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[2]
MAX_LOSS_S = 0.100


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Server:
    def __init__(self, data: Path, token: str) -> None:
        self.port = _free_port()
        self.base = f"http://127.0.0.1:{self.port}/api/v1"
        self.token = token
        self.log = open(data / f"server-{self.port}.log", "w")  # noqa: SIM115 (closed in kill/stop)
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "backend.cli",
                "serve",
                "--data-dir",
                str(data),
                "--port",
                str(self.port),
                "--no-viser",
            ],
            cwd=REPO,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "VERGENCE_SIM__ARM_MODEL": "builtin"},
        )
        deadline = time.monotonic() + 90
        while True:
            try:
                self.call("GET", "/health")
                return
            except OSError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    self.proc.kill()
                    pytest.fail(
                        f"the server did not start: {(data / f'server-{self.port}.log').read_text()[-3000:]}"
                    )
                time.sleep(0.2)

    def call(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        req = urllib.request.Request(
            self.base + path,
            data=None if body is None else json.dumps(body).encode(),
            headers={"Content-Type": "application/json", "Authorization": f"Bearer {self.token}"},
            method=method,
        )
        with urllib.request.urlopen(req, timeout=10) as resp:
            return json.loads(resp.read() or b"null")

    def kill(self) -> float:
        assert self.proc.poll() is None, "the server died before the kill"
        at = time.monotonic()
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        self.log.close()
        assert self.proc.returncode == -signal.SIGKILL
        return at

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


def test_sigkill_of_the_console_server_mid_session(tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    store = Store(f"sqlite:///{data / 'vergence.sqlite3'}")
    token = api_token(store, "clinician")
    pid = store.create_participant("K01").id
    store.close()

    server = _Server(data, token)
    session = server.call("POST", "/sessions", {"participant_id": pid})
    time.sleep(1.5)
    # An event's session time, and when its answer arrived here, place the kill on the session clock
    # (the answer's travel time only makes the estimate later, so the check is conservative).
    event = server.call(
        "POST", f"/sessions/{session['id']}/events", {"kind": "note", "detail": {"text": "about to crash"}}
    )
    answered = time.monotonic()
    time.sleep(0.3)  # the event is older than the 100 ms a kill may take
    kill_session_s = event["t_s"] + (server.kill() - answered)

    directory = data / "recordings" / f"session-{session['id']}"
    gaze = read_stream_report(directory / "gaze_binocular.arrows")
    t = gaze.table.column("t_s").to_numpy()
    assert gaze.rows >= 100 and not gaze.closed  # 120 Hz for ~1.5 s, cut off by the kill
    assert t[0] >= 0 and np.all(np.diff(t) > 0)
    assert kill_session_s - t[-1] <= MAX_LOSS_S, (
        f"last gaze sample {1000 * (kill_session_s - t[-1]):.0f} ms before the kill"
    )
    events = read_stream_report(directory / "events.arrows").table.column("kind").to_pylist()
    assert "note" in events  # the API's event, 300 ms before the kill, is in the recording

    again = _Server(data, token)
    try:
        shown = again.call("GET", f"/sessions/{session['id']}")
        assert shown["status"] == "running"  # nobody ended it: it is still there to end
        on_disk = again.call("GET", f"/sessions/{session['id']}/recording")["streams"]["gaze_binocular"]
        assert on_disk["rows"] == gaze.rows
        ended = again.call("POST", f"/sessions/{session['id']}/end")
        assert ended["status"] == "ended"
        logged = again.call("GET", f"/sessions/{session['id']}/events")["items"]
        assert [e["kind"] for e in logged] == ["note"]
    finally:
        again.stop()
