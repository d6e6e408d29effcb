"""The guided reaching protocol (paper 001 sec. III-B): panel, schedule, scoring."""

from __future__ import annotations

import math

import pytest

from backend.errors import InputDataError
from backend.study.reaching_task import (
    GuidedReachingRun,
    RunPhase,
    Subroutine,
    Target,
    TargetPanel,
    schedule,
)

PLANE = (1200, 800)


def test_the_default_panel_keeps_the_bottom_row_free_for_the_gaze_buttons() -> None:
    panel = TargetPanel.grid(PLANE)
    assert len(panel.targets) == 6
    assert all(t.y_px + t.radius_px < 0.75 * PLANE[1] for t in panel.targets)
    assert panel.index("T3") == 2
    with pytest.raises(InputDataError, match="no target"):
        panel.index("T9")


def test_bad_panels_are_refused() -> None:
    with pytest.raises(InputDataError, match="inside"):
        TargetPanel((Target("a", 10, 10, 40), Target("b", 500, 500, 40)), PLANE)
    with pytest.raises(InputDataError, match="overlap"):
        TargetPanel((Target("a", 100, 100, 40), Target("b", 150, 100, 40)), PLANE)
    with pytest.raises(InputDataError, match="unique"):
        TargetPanel((Target("a", 100, 100, 40), Target("a", 500, 100, 40)), PLANE)


def test_the_schedule_repeats_its_pattern_in_blocks_with_random_targets_between() -> None:
    order = schedule(6, pattern=(0, 2, 4), cycles=3, blocks=2, random_between=2, seed=1)
    assert len(order) == 2 * (9 + 2)
    for block in (0, 11):
        assert order[block : block + 9] == [0, 2, 4] * 3
        assert 0 not in order[block + 9 : block + 11]
    assert all(a != b for a, b in zip(order, order[1:], strict=False))
    assert order == schedule(6, pattern=(0, 2, 4), cycles=3, blocks=2, random_between=2, seed=1)
    with pytest.raises(InputDataError):
        schedule(6, pattern=(0, 0, 1))
    with pytest.raises(InputDataError):
        schedule(6, pattern=(0, 1, 0))
    with pytest.raises(InputDataError):
        schedule(3, pattern=(0, 5))


def _hand_path(
    run: GuidedReachingRun, t0: float, reach_s: float, dt: float = 0.01, skip: set[int] | None = None
) -> float:
    """A hand that goes straight to each lit target in ``reach_s`` (or stays put for the
    reaches in ``skip``), fed to the run until it is done; returns the end time."""
    t = t0
    x, y = 600.0, 790.0
    while run.phase is not RunPhase.DONE:
        target = run.lit
        done, total = run.progress
        if target is not None and done not in (skip or set()):
            step = dt / reach_s
            dx, dy = target.x_px - x, target.y_px - y
            d = math.hypot(dx, dy)
            move = min(d, step * 600.0)
            if d > 0:
                x, y = x + dx / d * move, y + dy / d * move
        run.update(t, x, y)
        t += dt
        assert t < t0 + 1000, "the run never ended"
    return t


def test_a_run_scores_each_reach_and_totals_the_subroutine() -> None:
    panel = TargetPanel.grid(PLANE)
    order = schedule(6, cycles=1, blocks=2, random_between=1, seed=2)
    run = GuidedReachingRun(panel, order, Subroutine.WITH_SUPPORT, timeout_s=5.0, press_s=0.3, gap_s=0.5)
    run.start(0.0)
    assert run.lit is not None and run.lit.name == panel.targets[order[0]].name
    _hand_path(run, 0.0, reach_s=1.0, skip={3})
    result = run.result()
    assert len(result.reaches) == len(order)
    assert [r.success for r in result.reaches] == [i != 3 for i in range(len(order))]
    failed = result.reaches[3]
    assert failed.pressed_s is None and failed.duration_s is None
    times = [r.duration_s for r in result.reaches if r.duration_s is not None]
    assert all(0.3 <= d < 5.0 for d in times)
    assert result.success_rate == pytest.approx(7 / 8)
    assert result.total_s > sum(times) + 5.0  # the timed-out reach and the dark gaps count
    d = result.to_dict()
    assert d["subroutine"] == 2 and len(d["reaches"]) == len(order)  # type: ignore[arg-type]


def test_passing_through_a_target_is_not_a_press() -> None:
    panel = TargetPanel.grid(PLANE)
    run = GuidedReachingRun(panel, [0, 1], Subroutine.WITHOUT_ROBOT, timeout_s=2.0, press_s=0.3)
    run.start(0.0)
    t0 = panel.targets[0]
    # 0.2 s inside, out, 0.2 s inside again: never 0.3 s at once.
    for k in range(100):
        t = k * 0.01
        inside = (k // 20) % 2 == 0
        run.update(t, t0.x_px if inside else 0.0, t0.y_px)
    assert run.progress == (0, 2)
    with pytest.raises(RuntimeError):
        run.result()
