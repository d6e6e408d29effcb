"""Gaze sample to robot command, in process (target: p99 <= 1 ms).

A simulated participant calibrates (the console's own calibration run, simulated time),
then looks from object to object. Every gaze sample is pushed through the live path:
GP prediction, wink and dwell detectors, safety supervisor, the arm's ``send``. The
timer covers ``GazeCursor.on_sample`` for every sample, and separately the samples
that issued a command (the full chain to ``ArmDevice.send``).

Run: ``.venv/bin/python -m benchmarks.bench_live_latency``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from backend.calibration.model import load_model
from backend.config import Settings
from backend.control.gaze_cursor import GazeCursor
from backend.runtime.system import VergenceSystem
from backend.study.store import Store


def calibrated_system(seed: int, duration_s: float) -> tuple[VergenceSystem, int]:
    tmp = Path(tempfile.mkdtemp(prefix="vergence-bench-"))
    settings = Settings(
        data_dir=tmp,
        sim={"arm_model": "builtin", "participant_seed": seed},
        calibration={"duration_s": duration_s, "countdown_s": 1.0, "validation_points": 5},
        server={"enable_viser": False},
    )
    store = Store(settings.resolved_database_url)
    system = VergenceSystem(settings, store)
    system.open()
    participant = store.create_participant(f"B{seed}")
    system.start_calibration(participant.id, "gp")
    while system.calibration_progress().state not in ("fitting", "done", "failed"):
        system.step_sim(0.5)
    run = system.calibration_run
    assert run is not None
    run.join()
    progress = system.calibration_progress()
    if progress.state != "done" or progress.calibration_id is None:
        raise SystemExit(f"calibration failed: {progress.message}")
    store.set_calibration_status(progress.calibration_id, "accepted")
    return system, participant.id


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--calibration-s", type=float, default=60.0)
    parser.add_argument("--task-s", type=float, default=60.0)
    args = parser.parse_args()

    system, participant_id = calibrated_system(args.seed, args.calibration_s)
    world = system.sim
    assert world is not None
    record = system.store.accepted_calibration(participant_id)
    model = load_model(system.store.calibration_model(record.id))
    c = system.settings.control
    cursor = GazeCursor(
        model,
        system.supervisor,
        system.arm,
        fixation_dispersion_px=c.fixation_dispersion_px,
        fixation_min_duration_s=c.fixation_min_duration_s,
    )
    world.set_table()  # calibration took the objects off the table
    objects = sorted(world.object_positions_cm())
    all_ns: list[int] = []
    command_ns: list[int] = []
    t_end = world.clock.now() + args.task_s
    k = 0
    while world.clock.now() < t_end:
        world.attend(objects[k % len(objects)] if k % 4 else None)
        k += 1
        for _ in range(300):  # 3 s per target
            world.advance_to(world.clock.now() + 0.01)
            for sample in system.gaze.poll():
                t0 = time.perf_counter_ns()
                issued = cursor.on_sample(sample)
                dt = time.perf_counter_ns() - t0
                all_ns.append(dt)
                if issued is not None:
                    command_ns.append(dt)
            cursor.tick(world.clock.now())
    system.close()
    a = np.array(all_ns) / 1000.0
    cmd = np.array(command_ns) / 1000.0
    print("Gaze sample -> robot command, in process (GazeCursor.on_sample) [us]")
    print(f"{'path':<34}{'n':>8}{'mean':>10}{'p50':>10}{'p99':>10}{'max':>10}   target p99")
    print(f"{'every sample':<34}{len(a):>8}{a.mean():>10.1f}{np.percentile(a, 50):>10.1f}{np.percentile(a, 99):>10.1f}{a.max():>10.1f}   <= 1000")
    if len(cmd):
        print(
            f"{'samples that issued a command':<34}{len(cmd):>8}{cmd.mean():>10.1f}{np.percentile(cmd, 50):>10.1f}"
            f"{np.percentile(cmd, 99):>10.1f}{cmd.max():>10.1f}   <= 1000"
        )
    else:
        print("no command was issued (check the calibration)")


if __name__ == "__main__":
    main()
