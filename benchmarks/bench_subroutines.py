"""Guided reaching (paper 001) on the simulated rig: subroutine times, and the real-time
factor of the whole rig (1 kHz impedance loop, EyeX, participant, workspace mode) with the
3-D view streaming to a connected client.

    .venv/bin/python -m benchmarks.bench_subroutines [--participants N]

Subroutine times are context, not a target: paper 001 reports about 313 s (subroutine 2)
and 247 s (subroutine 3) for 10 people on its own schedule; ours is a simulated
participant on our default schedule (2 blocks of a 3-target pattern lit 3 times in a row,
3 random targets after each block: 24 reaches).
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import statistics
import threading
import time

import viser
import websockets.sync.client

from backend.control.buttons import ButtonLayout
from backend.runtime.reaching import PATTERN, ReachingSession
from backend.runtime.reaching_rig import ReachingWorld, default_panel
from backend.study.reaching_task import RunResult, Subroutine, schedule
from backend.view3d.live import reaching_snapshot
from backend.view3d.scene import Scene3D, start_viser

PAPER_S = {2: 313.0, 3: 247.0}
VIEW_HZ = 20.0


def _session(seed: int, sub: Subroutine) -> ReachingSession:
    world = ReachingWorld(seed=seed, source="builtin")
    panel = default_panel()
    order = schedule(len(panel.targets), pattern=PATTERN, seed=seed)
    return ReachingSession(
        world, panel, order, sub, ButtonLayout.paper_default(world.board.size_px), pattern=PATTERN
    )


def run_subroutines(participants: int) -> dict[int, list[tuple[RunResult, float]]]:
    out: dict[int, list[tuple[RunResult, float]]] = {1: [], 2: [], 3: []}
    for seed in range(1, participants + 1):
        for sub in Subroutine:
            s = _session(seed, sub)
            t0 = time.perf_counter()
            result = s.run_to_end(1800)
            out[int(sub)].append((result, time.perf_counter() - t0))
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rtf(sim_s: float, with_view: bool) -> tuple[float, float, int]:
    """Real-time factor of a subroutine-2 run for ``sim_s`` of simulated time; with the view:
    a Viser server updated at 20 Hz (wall) and a websocket client receiving the stream.
    Returns (RTF, view updates per wall second, bytes received)."""
    s = _session(1, Subroutine.WITH_SUPPORT)
    stop = threading.Event()
    stats = {"updates": 0, "bytes": 0}
    threads: list[threading.Thread] = []
    server = None
    if with_view:
        server = start_viser("127.0.0.1", _free_port())
        scene = Scene3D(server)

        def draw() -> None:
            while not stop.is_set():
                scene.update(reaching_snapshot(s))
                stats["updates"] += 1
                time.sleep(1.0 / VIEW_HZ)

        def receive() -> None:
            url = f"ws://127.0.0.1:{server.get_port()}"
            with websockets.sync.client.connect(
                url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None
            ) as c:  # type: ignore[list-item]
                while not stop.is_set():
                    try:
                        msg = c.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    except Exception:
                        return
                    stats["bytes"] += len(msg)

        threads = [threading.Thread(target=draw, daemon=True), threading.Thread(target=receive, daemon=True)]
        for t in threads:
            t.start()
        time.sleep(0.5)
    s.start()
    t0 = time.perf_counter()
    sim0 = s.world.clock.now()
    while s.world.clock.now() - sim0 < sim_s and not s.finished:
        s.step()
        if with_view:
            time.sleep(0)  # let the view thread in between control steps (as the paced console loop does)
    wall = time.perf_counter() - t0
    sim = s.world.clock.now() - sim0
    stop.set()
    for t in threads:
        t.join(2.0)
    if server is not None:
        server.stop()
    return sim / wall, stats["updates"] / wall, stats["bytes"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--participants", type=int, default=3, help="simulated participants (seeds), default 3"
    )
    parser.add_argument("--rtf-seconds", type=float, default=30.0, help="simulated seconds per RTF run")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("viser").setLevel(logging.WARNING)
    print(f"load average at start: {' / '.join(f'{x:.2f}' for x in os.getloadavg())} (1/5/15 min, 2 cores)")

    results = run_subroutines(args.participants)
    print(
        f"\nGuided reaching, {args.participants} simulated participants, 24 reaches per subroutine (sim time)"
    )
    print(
        f"{'subroutine':<34}{'total s':>10}{'sd':>7}{'success':>9}{'reach s':>9}{'RTF':>7}   paper 001 (context)"
    )
    for sub in Subroutine:
        rows = results[int(sub)]
        totals = [r.total_s for r, _ in rows]
        reach = [r.mean_reach_s or float("nan") for r, _ in rows]
        succ = statistics.mean(r.success_rate for r, _ in rows)
        rtf_run = sum(totals) / sum(w for _, w in rows)
        sd = statistics.stdev(totals) if len(totals) > 1 else 0.0
        paper = f"~{PAPER_S[int(sub)]:.0f} s" if int(sub) in PAPER_S else "-"
        print(
            f"{int(sub)} {sub.title:<32}{statistics.mean(totals):>10.1f}{sd:>7.1f}{succ:>9.0%}"
            f"{statistics.mean(reach):>9.2f}{rtf_run:>7.1f}   {paper}"
        )
    s2 = statistics.mean(r.total_s for r, _ in results[2])
    s3 = statistics.mean(r.total_s for r, _ in results[3])
    print(
        f"learning saves {100 * (1 - s3 / s2):.0f} % of subroutine 2's time (paper 001: {100 * (1 - 247 / 313):.0f} %)"
    )

    print(
        f"\nReal-time factor of the whole rig (1 kHz impedance loop + EyeX + participant + mode), {args.rtf_seconds:.0f} s sim:"
    )
    bare, _, _ = rtf(args.rtf_seconds, with_view=False)
    viewed, updates, nbytes = rtf(args.rtf_seconds, with_view=True)
    print(f"  without the 3-D view                    RTF {bare:5.1f}")
    print(
        f"  with the 3-D view streaming             RTF {viewed:5.1f}   (scene updated at {updates:.1f} Hz, "
        f"{VIEW_HZ:.0f} Hz asked; {nbytes / 1e6:.1f} MB to the client)"
    )
    print(f"load average at end: {' / '.join(f'{x:.2f}' for x in os.getloadavg())}")
    verdict = "met" if viewed >= 5.0 else "NOT met"
    print(f"\ntarget: 1 kHz control with the 3-D view streaming at RTF >= 5: {viewed:.1f} -> {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
