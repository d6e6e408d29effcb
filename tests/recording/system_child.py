"""Child process for the SIGKILL test of the real system: the simulated ``VergenceSystem``
with its loops in real time, recording until it is killed.

``python -m tests.recording.system_child RECORDING_DIR DATA_DIR``. Prints JSON lines: first
``{"ready": ...}`` once recording, then every 10 ms the pair (monotonic wall time, session
time), so the parent can tell what session time it killed the child at even if the
simulation fell behind the wall clock for a moment.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from backend.config import Settings
from backend.runtime.system import VergenceSystem
from backend.study.store import Store


def main() -> None:
    recording_dir, data_dir = Path(sys.argv[1]), Path(sys.argv[2])
    data_dir.mkdir(parents=True, exist_ok=True)
    settings = Settings(
        data_dir=data_dir,
        sim={"arm_model": "builtin", "participant_seed": 5},
        server={"enable_viser": False},
    )
    system = VergenceSystem(settings, Store(settings.resolved_database_url))
    system.start_threads()
    time.sleep(0.3)  # let the paced simulation settle
    system.start_recording(recording_dir)
    recorder = system._recorder
    assert recorder is not None
    out = sys.stdout
    out.write(json.dumps({"ready": True, "gaze_hz": system.gaze.nominal_rate_hz}) + "\n")
    out.flush()
    while True:
        out.write(
            json.dumps({"mono": time.monotonic(), "session_t": system.clock.now() - recorder.t0_s}) + "\n"
        )
        out.flush()
        time.sleep(0.01)


if __name__ == "__main__":
    main()
