"""``vergence sim reach``: one quintic reach of the torque-controlled Panda, headless, in
simulated time, traced at every 1 kHz control step.

    vergence sim reach --to X Y Z [--load-kg M] [--duration-s T] [--hold-s H]
                       [--model auto|builtin|menagerie] --trace OUT.csv

The arm starts at rest in its home posture (cuff at ``sim.panda_model.HOME_CUFF_M``) with the
forearm load on the cuff, after 1 s of settling under that load (not traced: the impedance
takes up the unmodelled weight there). It then follows a rest-to-rest quintic from the held
home point to ``X Y Z`` (metres, the Panda's base frame) in ``T`` seconds (default: the
shortest duration with a peak speed of 0.25 m/s), and holds the goal for ``H`` seconds
(default 0.5). ``--duration-s`` shorter than the speed limit allows is refused.

OUT.csv, one row per control step (t_s = 0 at the start of the reach; each row is what the
controller saw and commanded at that tick): ``t_s,ee_x_m,ee_y_m,ee_z_m,des_x_m,des_y_m,des_z_m,
tau_ratio_max`` with ``tau_ratio_max`` the largest |joint torque| / torque limit before clamping.

Exit status: 0 done; 2 bad input (a target outside the allowed or reachable space, a load or
duration out of range, an output path that cannot be written): the message on stderr says
what is allowed, and no output file is written; 1 the model could not be loaded or the
simulation diverged (no output file either). The file is written to a temporary file in the
target directory and renamed into place only when complete.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from backend.calibration.csvio import atomic_text_writer
from backend.control.quintic import PEAK_SPEED_FACTOR, QuinticPath, rest_to_rest_duration_s
from backend.errors import DeviceError, InputDataError, VergenceError
from sim.panda_model import (
    ALLOWED_SPACE_TEXT,
    DEFAULT_LOAD_KG,
    MAX_LOAD_KG,
    PandaModels,
    PandaSource,
    load_panda,
    reach_check,
)
from sim.panda_sim import MAX_SPEED_M_S, PandaSim

log = logging.getLogger(__name__)

HEADER = "t_s,ee_x_m,ee_y_m,ee_z_m,des_x_m,des_y_m,des_z_m,tau_ratio_max"
SETTLE_S = 1.0
MAX_DURATION_S = 60.0
MAX_HOLD_S = 10.0


@dataclass(frozen=True)
class ReachTrace:
    """One traced reach: (n, 8) rows as in the CSV, and the goal [m]."""

    rows: npt.NDArray[np.float64]
    goal_m: npt.NDArray[np.float64]
    path_duration_s: float
    wall_s: float
    source: str

    @property
    def deviation_m(self) -> npt.NDArray[np.float64]:
        """|cuff - desired| at every tick [m]."""
        return np.asarray(np.linalg.norm(self.rows[:, 1:4] - self.rows[:, 4:7], axis=1), dtype=np.float64)

    @property
    def final_error_m(self) -> float:
        return float(np.linalg.norm(self.rows[-1, 1:4] - self.goal_m))

    @property
    def tau_ratio_max(self) -> float:
        return float(self.rows[:, 7].max())


def run_reach(
    goal_m: npt.ArrayLike,
    *,
    load_kg: float = DEFAULT_LOAD_KG,
    duration_s: float | None = None,
    hold_s: float = 0.5,
    source: PandaSource = "auto",
    models: PandaModels | None = None,
) -> ReachTrace:
    """Simulate one reach and return its trace (no file I/O).

    Raises ``InputDataError`` for a target outside the allowed/reachable space or parameters
    out of range, ``DeviceError`` when the model cannot be loaded or the simulation diverges.
    """
    goal = np.asarray(goal_m, dtype=np.float64)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise InputDataError(
            f"--to {np.asarray(goal_m).tolist()}: expected three finite numbers X Y Z in metres"
        )
    if not (math.isfinite(load_kg) and 0.0 <= load_kg <= MAX_LOAD_KG):
        raise InputDataError(
            f"--load-kg {load_kg}: expected 0 to {MAX_LOAD_KG} kg (1.5-2 kg for an adult forearm)"
        )
    if not (math.isfinite(hold_s) and 0.0 <= hold_s <= MAX_HOLD_S):
        raise InputDataError(f"--hold-s {hold_s}: expected 0 to {MAX_HOLD_S} s")
    if duration_s is not None and not (math.isfinite(duration_s) and 0.0 < duration_s <= MAX_DURATION_S):
        raise InputDataError(
            f"--duration-s {duration_s}: expected more than 0 and at most {MAX_DURATION_S} s"
        )
    models = models if models is not None else load_panda(source, load_kg)
    sim = PandaSim(models=models)
    assert sim.path is not None
    start = sim.path.goal.copy()  # the held home point
    check = reach_check(models, start, goal)
    if not check.ok:
        raise InputDataError(f"--to: {check.reason}; {ALLOWED_SPACE_TEXT}")
    distance = float(np.linalg.norm(goal - start))
    shortest = rest_to_rest_duration_s(distance, MAX_SPEED_M_S)
    if duration_s is not None and PEAK_SPEED_FACTOR * distance / duration_s > MAX_SPEED_M_S * (1 + 1e-9):
        raise InputDataError(
            f"--duration-s {duration_s}: a {distance:.3f} m quintic reach that fast peaks at "
            f"{PEAK_SPEED_FACTOR * distance / duration_s:.2f} m/s, over the {MAX_SPEED_M_S} m/s limit; "
            f"use at least {PEAK_SPEED_FACTOR * distance / MAX_SPEED_M_S:.2f} s"
        )
    duration = shortest if duration_s is None else duration_s

    sim.run_until(SETTLE_S)  # the forearm's weight is taken up at home
    t0 = sim.time_s
    sim.path = QuinticPath.between(t0, duration, start, goal)
    n = int(round((duration + hold_s) / sim.timestep_s)) + 1
    rows = np.empty((n, 8))
    wall0 = time.perf_counter()
    for k in range(n):
        info = sim.step()
        rows[k, 0] = info.t_s - t0
        rows[k, 1:4] = info.cuff_m
        rows[k, 4:7] = info.desired_m
        rows[k, 7] = info.tau_ratio_max
    wall = time.perf_counter() - wall0
    rows[:, 0] = np.arange(n) * sim.timestep_s  # exact tick times (no float drift)
    if sim.diverged() or not np.all(np.isfinite(rows)):
        raise DeviceError("the simulation diverged (non-finite state); no trace written")
    return ReachTrace(rows, goal, duration, wall, models.source)


def _check_output_path(path: str) -> Path:
    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    if not directory.is_dir():
        raise InputDataError(
            f"--trace {path}: the directory {directory} does not exist; create it or choose another path"
        )
    if target.is_dir():
        raise InputDataError(f"--trace {path}: is a directory; give a file name")
    if not os.access(directory, os.W_OK):
        raise InputDataError(f"--trace {path}: the directory {directory} is not writable")
    return target


def write_trace(path: str, trace: ReachTrace) -> None:
    """The CSV, written to a temporary file beside ``path`` and renamed into place."""
    _check_output_path(path)
    with atomic_text_writer(path) as fh:
        fh.write(HEADER + "\n")
        for r in trace.rows:
            fh.write(f"{r[0]:.3f},{r[1]:.6f},{r[2]:.6f},{r[3]:.6f},{r[4]:.6f},{r[5]:.6f},{r[6]:.6f},{r[7]:.4f}\n")


def _cmd_reach(args: argparse.Namespace) -> int:
    try:
        _check_output_path(args.trace)
        trace = run_reach(
            args.to,
            load_kg=args.load_kg,
            duration_s=args.duration_s,
            hold_s=args.hold_s,
            source=args.model,
        )
        write_trace(args.trace, trace)
    except InputDataError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    except VergenceError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 1
    dev = trace.deviation_m
    sim_s = trace.rows.shape[0] * 1e-3
    sys.stdout.write(
        f"reach to ({trace.goal_m[0]:.3f}, {trace.goal_m[1]:.3f}, {trace.goal_m[2]:.3f}) m, {args.load_kg:.2f} kg "
        f"forearm, {trace.source} Panda: quintic {trace.path_duration_s:.2f} s + hold {args.hold_s:.2f} s; "
        f"final error {trace.final_error_m * 1000:.2f} mm, path deviation max {dev.max() * 1000:.2f} mm "
        f"RMS {float(np.sqrt(np.mean(dev**2))) * 1000:.2f} mm, max |tau|/limit {trace.tau_ratio_max:.3f}; "
        f"{trace.rows.shape[0]} steps ({sim_s:.2f} s simulated in {trace.wall_s:.2f} s) -> {args.trace}\n"
    )
    return 0


def _add_reach(sub: Any) -> None:
    reach = sub.add_parser(
        "reach",
        help="one quintic reach of the impedance-controlled Panda, traced per 1 kHz step",
        description=__doc__.split("\n\n", 2)[2] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    reach.add_argument(
        "--to", nargs=3, type=float, required=True, metavar=("X", "Y", "Z"), help="goal [m], base frame"
    )
    reach.add_argument(
        "--load-kg",
        type=float,
        default=DEFAULT_LOAD_KG,
        help=f"forearm mass on the cuff (default {DEFAULT_LOAD_KG})",
    )
    reach.add_argument(
        "--duration-s", type=float, default=None, help="quintic duration (default: 0.25 m/s peak)"
    )
    reach.add_argument(
        "--hold-s", type=float, default=0.5, help="time traced at the goal after the path (default 0.5)"
    )
    reach.add_argument(
        "--model", choices=("auto", "builtin", "menagerie"), default="auto", help="Panda model source"
    )
    reach.add_argument("--trace", required=True, help="OUT.csv to write")
    reach.set_defaults(func=_cmd_reach)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``sim reach`` to the ``vergence`` command's subparsers."""
    sim = subparsers.add_parser("sim", help="headless simulations (the torque-controlled Panda)")
    sub = sim.add_subparsers(dest="sim_command", required=True)
    _add_reach(sub)
    return sim


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(prog="vergence sim", description="Headless simulations.")
    sub = parser.add_subparsers(dest="sim_command", required=True)
    _add_reach(sub)
    args = parser.parse_args(argv)
    status: int = args.func(args)
    return status


if __name__ == "__main__":
    sys.exit(main())
