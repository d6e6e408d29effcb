"""``vergence sim eye``: the bionic eye on its tracked robot over the bumpy lap, in simulated time,
with VOR on and off (paper 002, Sec. 5 and Figs. 7-8).

    vergence sim eye [--seconds S] [--vor on|off|both] [--tracker pf|truth] [--seed N]
                     [--out trace.csv]

Each run builds the scene of ``sim.eye`` for the seed (the same course, IMU noise and target walk
for VOR on and off), lets the closed loop of ``backend.runtime.eye_loop`` track the walking target
for S simulated seconds (default 60) and scores every frame exposed after the first
``SETTLE_S`` seconds (the acquisition) by the target's *true* image error at the frame's exposure:
the true projection of its torso centre minus the principal point. A frame counts as within
30 px when both its x and its y error are under 30 px, as the paper's Figs. 7-8 count them (its
98.37 % covers "tracking errors, including x and y direction difference"). With ``--tracker pf``
the table also gives the share by the tracker's own measurement (what the paper could measure)
and the frames on which the tracker had lost the target.

The table: frames scored, share within 30 px (both axes; and x, y alone), RMS of the error's
length, its 99th percentile and maximum, the base's attitude disturbance (pitch and roll SD, peak
roll/pitch rate), and the run's real-time factor (simulated / wall seconds; the truth tracker
renders no images, the particle filter needs them rendered).

``--out`` writes one row per frame (both runs with ``--vor both``, told apart by the ``vor``
column): ``vor,frame,t_exposure_s,true_ex_px,true_ey_px,meas_ex_px,meas_ey_px,eye_pan_rad,
eye_tilt_rad,eye_roll_rad,base_roll_deg,base_pitch_deg``.

Exit status: 0 done; 2 bad input (message on stderr); 1 the simulation failed.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from backend.errors import VergenceError

if TYPE_CHECKING:  # the loop and the simulator are imported when a run starts (a light CLI)
    from backend.tracking.camera import PinholeCamera
    from backend.tracking.servo import ServoGains
    from backend.tracking.vor import VorParameters

log = logging.getLogger(__name__)

SETTLE_S = 2.0
THRESHOLD_PX = 30.0
PAPER_SHARE_PCT = 98.37
TARGET_SHARE_PCT = 99.0
HEADER = (
    "vor,frame,t_exposure_s,true_ex_px,true_ey_px,meas_ex_px,meas_ey_px,eye_pan_rad,eye_tilt_rad,eye_roll_rad,"
    "base_roll_deg,base_pitch_deg"
)


@dataclass(frozen=True)
class EyeRun:
    """One scored run. ``rows``: one per frame, the CSV's columns after ``vor``."""

    vor: bool
    tracker: str
    seed: int
    sim_s: float
    wall_s: float
    rows: npt.NDArray[np.float64]
    scored: npt.NDArray[np.bool_]
    threshold_px: float
    base_rate_peak_rad_s: float
    lost_frames: int
    # The target's angular speed seen from the eye's centre (world frame) per scored frame [rad/s].
    target_rate_rad_s: npt.NDArray[np.float64]

    @property
    def rtf(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def frames(self) -> int:
        return int(self.scored.sum())

    def _errors(self, measured: bool = False) -> npt.NDArray[np.float64]:
        cols = slice(4, 6) if measured else slice(2, 4)
        return np.asarray(self.rows[self.scored][:, cols], dtype=np.float64)

    def share_within(
        self, threshold_px: float | None = None, *, measured: bool = False, axis: int | None = None
    ) -> float:
        """Share [%] of scored frames with |e_x| and |e_y| below the threshold (or one axis);
        a frame with no target (NaN) counts as outside."""
        thr = self.threshold_px if threshold_px is None else threshold_px
        e = np.abs(self._errors(measured))
        with np.errstate(invalid="ignore"):
            ok = np.asarray((e < thr).all(axis=1) if axis is None else e[:, axis] < thr, dtype=bool)
        return 100.0 * float(ok.mean()) if ok.size else math.nan

    def rms_px(self) -> float:
        e = self._errors()
        return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))

    def percentile_px(self, q: float) -> float:
        return float(np.percentile(np.hypot(*self._errors().T), q))

    def max_px(self) -> float:
        return float(np.max(np.hypot(*self._errors().T)))

    def attitude_sd_deg(self) -> tuple[float, float]:
        r = self.rows[self.scored]
        return float(np.std(r[:, 10])), float(np.std(r[:, 9]))


def sim_camera_model(world: Any) -> PinholeCamera:
    """The simulator's camera as eq. (12) has it: square pixels, principal point at the centre."""
    from backend.tracking.camera import PinholeCamera

    w, h, f = world.width_px, world.height_px, world.fx_px
    return PinholeCamera(f, f, (w - 1) / 2.0, (h - 1) / 2.0, w, h)


def sim_locator(world: Any, tracker: str, *, seed: int = 0, tracker_config: Any = None) -> Any:
    """The target locator for the simulated rig: the particle filter, started on the target's
    projected box once it is in view (the operator's selection, in the simulator), or the
    simulator's true projection (``truth``, a perfect tracker)."""
    from backend.runtime.eye_loop import ParticleFilterLocator, TruthLocator

    if tracker == "pf":

        def initial_box(frame: Any) -> tuple[float, float, float, float] | None:
            truth = world.truth(frame.frame_index)
            if truth is None or not truth.in_image or not all(math.isfinite(b) for b in truth.target_box_px):
                return None
            return truth.target_box_px

        return ParticleFilterLocator(initial_box, config=tracker_config, seed=seed)

    def truth_px(index: int) -> tuple[float, float] | None:
        truth = world.truth(index)
        return truth.target_px if truth is not None and truth.in_image else None

    return TruthLocator(truth_px)


def run_sim_eye(
    seconds: float,
    *,
    vor: bool,
    tracker: str = "truth",
    seed: int = 0,
    render: bool | None = None,
    tracker_config: Any = None,
    servo_gains: ServoGains | None = None,
    vor_params: VorParameters | None = None,
    world_config: Any = None,
    threshold_px: float = THRESHOLD_PX,
    settle_s: float = SETTLE_S,
) -> EyeRun:
    """One closed-loop run in simulated time (see the module docstring). ``tracker_config``: a
    ``TrackerConfig`` for the particle filter (default: ``ParticleFilterLocator``'s)."""
    from backend.runtime.eye_loop import (
        EyeLoop,
        ServoVorController,
    )
    from sim.eye.devices import build_sim_eye
    from sim.eye.model import EyeSceneParams
    from sim.eye.world import EyeWorldConfig

    if tracker not in ("truth", "pf"):
        raise ValueError(f"tracker must be 'truth' or 'pf', not {tracker!r}")
    if not (0.0 < seconds <= 3600.0):
        raise ValueError(f"--seconds must be in (0, 3600], not {seconds}")
    if world_config is None:
        world_config = EyeWorldConfig(
            scene=EyeSceneParams(seed=seed), render=tracker == "pf" if render is None else render
        )
    rig = build_sim_eye(world_config)
    world = rig.world
    camera_model = sim_camera_model(world)
    locator = sim_locator(world, tracker, seed=seed, tracker_config=tracker_config)
    loop = EyeLoop(
        rig.eye,
        rig.camera,
        rig.imu,
        camera_model,
        locator,
        ServoVorController(camera_model, vor=vor, servo_gains=servo_gains, vor_params=vor_params),
        frame_latency_s=rig.camera.latency_s,
    )
    tick_s = 1.0 / rig.imu.nominal_rate_hz
    n_ticks = int(round(seconds / tick_s))
    peak_rate = 0.0
    wall0 = time.perf_counter()
    try:
        for k in range(1, n_ticks + 1):
            world.advance_to(k * tick_s)
            loop.tick()
            w = world.base_angular_velocity_rad_s()
            peak_rate = max(peak_rate, math.hypot(w.x, w.y))
    finally:
        wall = time.perf_counter() - wall0
        warnings = world.warning_counts()
        rig.close()
    if warnings:
        raise VergenceError(f"MuJoCo warnings during the eye run: {warnings}")
    u0, v0 = camera_model.principal_point_px
    rows = []
    directions = []
    for rec in loop.records:
        truth = world.truth(rec.frame_index)
        if truth is None:
            continue
        tu, tv = truth.target_px
        directions.append(truth.target_dir_world)
        rows.append(
            (
                float(rec.frame_index),
                truth.exposure_t_s,
                tu - u0,
                tv - v0,
                rec.error_px[0],
                rec.error_px[1],
                *truth.eye,
                math.degrees(truth.base_rpy_rad[0]),
                math.degrees(truth.base_rpy_rad[1]),
            )
        )
    arr = np.array(rows, dtype=np.float64).reshape(-1, 11)
    # True errors of a target behind the camera are NaN: count them as far outside.
    arr[:, 2:4] = np.where(np.isfinite(arr[:, 2:4]), arr[:, 2:4], 1e6)
    scored = arr[:, 1] >= settle_s
    dirs = np.array(directions, dtype=np.float64).reshape(-1, 3)
    cos = np.clip(np.sum(dirs[1:] * dirs[:-1], axis=1), -1.0, 1.0)
    rate = np.concatenate([[0.0], np.arccos(cos) / np.maximum(np.diff(arr[:, 1]), 1e-6)])
    return EyeRun(
        vor=vor,
        tracker=tracker,
        seed=seed,
        sim_s=n_ticks * tick_s,
        wall_s=wall,
        rows=arr,
        scored=scored,
        threshold_px=threshold_px,
        base_rate_peak_rad_s=peak_rate,
        lost_frames=getattr(locator, "lost_frames", 0),
        target_rate_rad_s=rate[scored],
    )


def format_table(runs: list[EyeRun]) -> str:
    lines = []
    thr = runs[0].threshold_px if runs else THRESHOLD_PX
    head = (
        f"{'VOR':<4} {'tracker':<7} {'frames':>6} {'<' + format(thr, 'g') + ' px (x and y)':>18} "
        f"{'x':>7} {'y':>7} {'RMS px':>7} {'p99 px':>7} {'max px':>7} {'pitch sd':>8} {'roll sd':>7} "
        f"{'peak rate':>9} {'RTF':>6}"
    )
    lines.append(head)
    for r in runs:
        pitch_sd, roll_sd = r.attitude_sd_deg()
        lines.append(
            f"{'on' if r.vor else 'off':<4} {r.tracker:<7} {r.frames:>6} {r.share_within():>17.2f}% "
            f"{r.share_within(axis=0):>6.2f}% {r.share_within(axis=1):>6.2f}% {r.rms_px():>7.1f} "
            f"{r.percentile_px(99):>7.1f} {r.max_px():>7.1f} {pitch_sd:>7.2f}\N{DEGREE SIGN} {roll_sd:>6.2f}\N{DEGREE SIGN} "
            f"{r.base_rate_peak_rad_s:>5.2f} r/s {r.rtf:>6.1f}"
        )
        if r.tracker == "pf":
            lines.append(
                f"     by the tracker's own measurement: {r.share_within(measured=True):.2f}% within "
                f"{thr:g} px; target lost on {r.lost_frames} of the run's {len(r.rows)} frames"
            )
    return "\n".join(lines)


def write_trace(path: Path, runs: list[EyeRun]) -> None:
    from backend.calibration.csvio import atomic_text_writer

    with atomic_text_writer(str(path)) as fh:
        fh.write(HEADER + "\n")
        for r in runs:
            for row in r.rows:
                fh.write(
                    f"{'on' if r.vor else 'off'},{int(row[0])},{row[1]:.4f},"
                    + ",".join(f"{v:.3f}" if math.isfinite(v) else "nan" for v in row[2:6])
                    + ","
                    + ",".join(f"{v:.5f}" for v in row[6:9])
                    + f",{row[9]:.3f},{row[10]:.3f}\n"
                )


def _out(text: str) -> None:
    sys.stdout.write(text + "\n")


def _err(text: str) -> None:
    sys.stderr.write(text + "\n")


def _cmd_eye(args: argparse.Namespace) -> int:
    if not (0.0 < args.seconds <= 3600.0):
        _err(f"--seconds must be in (0, 3600], not {args.seconds}")
        return 2
    if args.seconds <= SETTLE_S:
        _err(f"--seconds must be longer than the {SETTLE_S:g} s of acquisition that is not scored")
        return 2
    out = Path(args.out) if args.out else None
    if out is not None and not out.parent.exists():
        _err(f"cannot write {out}: the folder {out.parent} does not exist")
        return 2
    modes = {"on": [True], "off": [False], "both": [True, False]}[args.vor]
    runs = []
    try:
        for vor in modes:
            runs.append(run_sim_eye(args.seconds, vor=vor, tracker=args.tracker, seed=args.seed))
    except VergenceError as exc:
        _err(f"the eye simulation failed: {exc}")
        return 1
    _out(
        f"bionic eye (paper 002) on the tracked robot, bumpy lap, seed {args.seed}: {args.seconds:g} s simulated, "
        f"frames after the first {SETTLE_S:g} s scored by the true error at exposure"
    )
    _out(format_table(runs))
    _out(
        f"within {THRESHOLD_PX:g} px = both |x| and |y| error below {THRESHOLD_PX:g} px "
        f"(paper 002: {PAPER_SHARE_PCT} % with VOR; target >= {TARGET_SHARE_PCT:g} %)"
    )
    if out is not None:
        try:
            write_trace(out, runs)
        except OSError as exc:
            _err(f"cannot write {out}: {exc}")
            return 2
        _out(f"trace: {out}")
    return 0


def _add_eye(sub: Any) -> None:
    eye = sub.add_parser(
        "eye",
        help="the bionic eye on the tracked robot over bumps: share of frames within 30 px, VOR on/off",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    eye.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per run (default 60)")
    eye.add_argument(
        "--vor", choices=("on", "off", "both"), default="both", help="VOR feed-forward (default both)"
    )
    eye.add_argument(
        "--tracker",
        choices=("pf", "truth"),
        default="truth",
        help="particle filter on rendered frames, or truth",
    )
    eye.add_argument("--seed", type=int, default=0, help="course, noise and target walk (default 0)")
    eye.add_argument("--out", default=None, help="trace.csv to write (one row per frame)")
    eye.set_defaults(func=_cmd_eye)


def register(subparsers: Any) -> None:
    """Add ``eye`` to ``vergence sim`` (``reach_cli.register`` must have added ``sim``)."""
    sim = subparsers.choices.get("sim")
    if sim is None:
        raise RuntimeError("register the 'sim' command (backend.runtime.reach_cli) before the eye")
    for action in sim._actions:
        if isinstance(action, argparse._SubParsersAction):
            _add_eye(action)
            return
    raise RuntimeError("'vergence sim' has no subcommands to add 'eye' to")


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(prog="vergence sim", description="Headless simulations.")
    sub = parser.add_subparsers(dest="sim_command", required=True)
    _add_eye(sub)
    args = parser.parse_args(argv)
    status: int = args.func(args)
    return status


if __name__ == "__main__":
    sys.exit(main())
