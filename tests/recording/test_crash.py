"""The issue's test: SIGKILL a recording process mid-session; at most the last 100 ms are lost.

Two children: the soak producer (1 kHz binocular gaze + 2 kHz x 3 EMG in blocks, every
value a function of its index, so the content can be checked), and the simulated
``VergenceSystem`` running its loops in real time. Both are killed ~1.5 s in; every
stream must read back without error, contiguous from the first sample, and its last
sample no more than 100 ms before the kill.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from backend.recording import describe_recording, read_stream_report
from backend.recording.soak import EMG_CHANNELS, emg_values, gaze_columns

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
MAX_LOSS_S = 0.100


class _Child:
    """A child process whose JSON stdout lines are collected by a thread as they arrive."""

    def __init__(self, args: list[str]) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            [sys.executable, *args],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
            text=True,
        )
        self.lines: list[dict[str, Any]] = []
        self._ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(json.loads(line))
            self._ready.set()

    def wait_ready(self, timeout_s: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while not self._ready.wait(0.05) and time.monotonic() < deadline and self.proc.poll() is None:
            pass
        if not self._ready.is_set():
            self.proc.kill()
            _, err = self.proc.communicate()
            pytest.fail(f"child did not start (exit {self.proc.returncode}): {err[-2000:]}")
        return self.lines[0]

    def kill(self) -> float:
        """SIGKILL now; returns the kill instant on the monotonic clock."""
        if self.proc.poll() is not None:
            _, err = self.proc.communicate()
            pytest.fail(f"child exited early ({self.proc.returncode}): {err[-2000:]}")
        kill_at = time.monotonic()
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        assert self.proc.returncode == -signal.SIGKILL
        self._reader.join(5)
        return kill_at


def test_sigkill_of_a_recording_process_loses_at_most_the_last_100_ms(tmp_path: Path) -> None:
    directory = tmp_path / "recordings" / "session-1"
    child = _Child(["-m", "backend.recording.soak", str(directory)])
    origin = child.wait_ready(20.0)["origin_monotonic_s"]
    time.sleep(1.5)
    kill_s = child.kill() - origin  # on the child's t_s axis

    summary = describe_recording(directory)
    assert summary["errors"] == [] and set(summary["streams"]) == {"gaze_binocular", "emg"}

    gaze = read_stream_report(directory / "gaze_binocular.arrows")
    assert not gaze.closed  # killed: no end-of-stream marker
    n = gaze.rows
    assert n >= 1000, f"only {n} gaze samples in ~1.5 s"
    expected = gaze_columns(n)
    for name, values in expected.items():  # contiguous from index 0, every value right
        np.testing.assert_array_equal(
            gaze.table.column(name).to_numpy(zero_copy_only=False), values, err_msg=name
        )
    t = gaze.table.column("t_s").to_numpy()
    assert np.all(np.diff(t) > 0)
    assert t[-1] <= kill_s
    assert kill_s - t[-1] <= MAX_LOSS_S, f"last gaze sample {1000 * (kill_s - t[-1]):.0f} ms before the kill"

    emg = read_stream_report(directory / "emg.arrows")
    m = emg.rows
    assert m >= 2000 and m % 20 == 0, m  # whole blocks only
    np.testing.assert_array_equal(emg.table.column("t_s").to_numpy(), np.arange(m) / 2000.0)
    for c, name in enumerate(EMG_CHANNELS):
        np.testing.assert_array_equal(emg.table.column(name).to_numpy(), emg_values(0, m, c), err_msg=name)
    last = (m - 1) / 2000.0
    assert kill_s - last <= MAX_LOSS_S, f"last EMG sample {1000 * (kill_s - last):.0f} ms before the kill"


def test_sigkill_of_the_running_system_leaves_a_readable_recording(tmp_path: Path) -> None:
    directory = tmp_path / "recordings" / "session-7"
    child = _Child(["-m", "tests.recording.system_child", str(directory), str(tmp_path / "data")])
    ready = child.wait_ready(30.0)
    assert ready["ready"]
    time.sleep(1.5)
    kill_at = child.kill()
    # The child's last (wall, session time) pair maps the kill instant onto the session clock.
    mapping = [line for line in child.lines if "mono" in line and line["mono"] <= kill_at][-1]
    kill_session_s = mapping["session_t"] + (kill_at - mapping["mono"])

    summary = describe_recording(directory)
    assert summary["errors"] == []
    assert {"gaze_binocular", "gaze_3d", "robot_state", "events"} <= set(summary["streams"])
    gaze = read_stream_report(directory / "gaze_binocular.arrows")
    t = gaze.table.column("t_s").to_numpy()
    assert gaze.rows >= 100, gaze.rows  # 120 Hz for ~1.5 s
    assert t[0] >= 0 and np.all(np.diff(t) > 0)
    assert kill_session_s - t[-1] <= MAX_LOSS_S, (
        f"last gaze sample {1000 * (kill_session_s - t[-1]):.0f} ms before the kill"
    )
    robot = read_stream_report(directory / "robot_state.arrows")
    assert robot.rows > 0 and np.all(np.diff(robot.table.column("t_s").to_numpy()) > 0)
    events = read_stream_report(directory / "events.arrows").table
    assert "recording_started" in events.column("kind").to_pylist()
