"""Live drift correction over a 10-minute session (issue 14 part 5): ``python -m benchmarks.bench_drift``.

Per participant (default simulated participant, chin-rest drift at today's default: 0.3 mm sd,
30 s): a calibration on the pursued calibration trajectory (the quadratic polynomial on the
four pupil coordinates, pupils alone), then 10 minutes of live use on the MuJoCo arm through
the gaze cursor: fixate a known random target in the work volume (2 s), watch the gripper go
there (pursuit, 4 s), wink it closed and open again. The score is the error of each fixation on
its known target (median of its per-sample estimates from 0.5 to 1.5 s), averaged per minute,
with the drift correction off and on (the same participant, the same head drift).
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from backend.calibration.baseline import PolynomialCalibration
from backend.calibration.collection import CalibrationPoints
from backend.calibration.trajectory import calibration_trajectory
from backend.config import Settings
from backend.control.drift_correction import DriftEstimator
from backend.control.gaze_cursor import GazeCursor
from backend.control.safety import SafetySupervisor
from backend.runtime.registry import build_sim_devices
from backend.types import DEFAULT_WORK_VOLUME, GazePoint, Vec3
from sim.participant import ParticipantParams, SimParticipant

TARGET_CM = 1.2  # issue 14: every minute with correction


def run_session(seed: int, correction: bool, minutes: float) -> list[float]:
    """Mean fixation error [cm] per minute of live use."""
    devices = build_sim_devices(Settings(sim={"arm_model": "builtin", "participant_seed": seed}))
    for d in (devices.gaze, devices.marker, devices.arm):
        d.open()
    world = devices.sim_world
    assert world is not None
    params = ParticipantParams.sample(seed)
    world.participant = SimParticipant(params, seed)
    rng = np.random.default_rng(500 + seed)

    # Calibration: the participant pursues the calibration trajectory.
    traj = calibration_trajectory(DEFAULT_WORK_VOLUME, np.random.default_rng(seed))
    t0 = world.clock.now()
    rows: list[tuple[float, float, float, float, tuple[float, float, float]]] = []
    while (t := world.clock.now() - t0) < traj.duration_s:
        p = traj.positions_at(np.array([t]))[0]
        world.attend(Vec3(*p))
        world.advance_to(world.clock.now() + 0.01)
        for s in devices.gaze.poll():
            if s.both_valid:
                rows.append((s.left.x_px, s.left.y_px, s.right.x_px, s.right.y_px, tuple(p)))
    a = np.array([r[:4] for r in rows])
    model = PolynomialCalibration.fit(
        CalibrationPoints(np.arange(len(rows), dtype=float), a[:, :2], a[:, 2:], np.array([r[4] for r in rows]))
    )

    supervisor = SafetySupervisor(DEFAULT_WORK_VOLUME, max_sd_cm=3.0, max_speed_cm_s=10.0, watchdog_s=0.5)
    drift = DriftEstimator(model) if correction else None
    cursor = GazeCursor(model, supervisor, devices.arm, drift=drift)
    points: list[GazePoint] = []
    cursor.point_listeners.append(points.append)
    start = world.clock.now()

    def run(seconds: float) -> None:
        for _ in range(int(round(seconds * 100))):
            world.advance_to(world.clock.now() + 0.01)
            for s in devices.gaze.poll():
                cursor.on_sample(s)
            cursor.tick(world.clock.now())

    v = DEFAULT_WORK_VOLUME
    lo = np.array(v.min_cm) + np.array([3.0, 3.0, 3.0])
    hi = np.array(v.max_cm) - np.array([3.0, 3.0, 3.0])
    per_minute: list[list[float]] = [[] for _ in range(int(minutes))]
    while (elapsed := world.clock.now() - start) < minutes * 60.0:
        target = Vec3(*(lo + rng.random(3) * (hi - lo)))
        world.attend(target)
        t_fix = world.clock.now()
        run(2.0)
        est = [g.xyz_cm for g in points if t_fix + 0.5 <= g.t_s <= t_fix + 1.5]
        if est:
            err = float(np.linalg.norm(np.median(np.array(est), axis=0) - np.array(target)))
            per_minute[min(int(elapsed // 60), len(per_minute) - 1)].append(err)
        points.clear()
        world.attend("marker")
        run(4.0)
        world.participant.schedule_wink("right", world.clock.now() + 0.05, 0.4)
        run(1.2)
        world.participant.schedule_wink("left", world.clock.now() + 0.05, 0.4)
        run(1.2)
    for d in (devices.gaze, devices.marker, devices.arm):
        d.close()
    if drift is not None:
        kinds = [e.detail for e in cursor.snapshot().events if e.kind == "drift"]
        learnt = sum(d.startswith("pupil shift") for d in kinds)
        logging.getLogger(__name__).info("seed %d: %d updates, %d skipped (last 200 events)", seed, learnt, len(kinds) - learnt)
    return [float(np.mean(m)) if m else float("nan") for m in per_minute]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--participants", type=int, default=2)
    ap.add_argument("--minutes", type=float, default=10.0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    t_start = time.perf_counter()
    seeds = list(range(1, args.participants + 1))
    off = np.array([run_session(s, False, args.minutes) for s in seeds])
    on = np.array([run_session(s, True, args.minutes) for s in seeds])
    print(f"Live drift correction: {len(seeds)} participants, chin-rest drift 0.3 mm sd / 30 s, poly calibration")
    print("minute | off mean [cm] | on mean [cm] | on worst participant [cm]")
    print("---|---|---|---")
    for m in range(off.shape[1]):
        print(f"{m + 1} | {np.nanmean(off[:, m]):.2f} | {np.nanmean(on[:, m]):.2f} | {np.nanmax(on[:, m]):.2f}")
    worst = float(np.nanmax(np.nanmean(on, axis=0)))
    verdict = "met" if worst <= TARGET_CM else "NOT met"
    print(f"worst minute with correction (mean over participants): {worst:.2f} cm; target <= {TARGET_CM} cm: {verdict}")
    print(f"({time.perf_counter() - t_start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
