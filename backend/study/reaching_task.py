"""The guided reaching experiment of paper 001 sec. III-B, as a protocol.

"The lights of the buttons were illuminated sequentially to guide the user through
different reaching patterns, while the switches allowed to record timing and success
rate of the task. Every subject was asked to replicate the same pattern in three
subroutines": (1) without the robot, (2) with the robot supporting the arm and moving
it where the user fixates, (3) the same with the learning buttons, for the "recurrent
sequences" in the lighting schedule.

This module is pure: a ``TargetPanel`` (the lit push-buttons on the workspace plane), a
lighting ``schedule`` with recurring patterns, and ``GuidedReachingRun``, a state machine
fed the time and the hand's position on the plane (the cuff's projection with the robot,
the hand itself without) that lights one target at a time, scores each reach (time to
press, success within the timeout) and totals the subroutine. The runtime drives it and
stores its ``RunResult``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from backend.errors import InputDataError


class Subroutine(enum.IntEnum):
    WITHOUT_ROBOT = 1
    WITH_SUPPORT = 2
    WITH_LEARNING = 3

    @property
    def title(self) -> str:
        return {1: "without robot support", 2: "with robot support", 3: "with support and learning"}[
            self.value
        ]


@dataclass(frozen=True)
class Target:
    name: str
    x_px: float
    y_px: float
    radius_px: float  # the push-button's pressable radius on the plane


@dataclass(frozen=True)
class TargetPanel:
    """The lit push-buttons, in the workspace plane's pixel frame (Sigma_WS)."""

    targets: tuple[Target, ...]
    plane_size_px: tuple[int, int]

    def __post_init__(self) -> None:
        if len(self.targets) < 2:
            raise InputDataError("a target panel needs at least two targets")
        names = [t.name for t in self.targets]
        if len(set(names)) != len(names):
            raise InputDataError(f"target names must be unique, got {names}")
        w, h = self.plane_size_px
        for t in self.targets:
            if not (
                t.radius_px > 0
                and t.radius_px <= t.x_px <= w - t.radius_px
                and t.radius_px <= t.y_px <= h - t.radius_px
            ):
                raise InputDataError(
                    f"target {t.name!r} at ({t.x_px:g}, {t.y_px:g}) px, radius {t.radius_px:g} px, "
                    f"must lie wholly inside the {w} x {h} px workspace"
                )
        for i, a in enumerate(self.targets):
            for b in self.targets[i + 1 :]:
                if math.hypot(a.x_px - b.x_px, a.y_px - b.y_px) < a.radius_px + b.radius_px:
                    raise InputDataError(f"targets {a.name!r} and {b.name!r} overlap: move them apart")

    @staticmethod
    def grid(
        plane_size_px: tuple[int, int], rows: int = 2, cols: int = 3, radius_px: float = 40.0
    ) -> TargetPanel:
        """The paper's panel: push-buttons in a grid over the upper part of the plane (the
        bottom row of the pixel matrix is kept for the L, S and RP gaze buttons)."""
        w, h = plane_size_px
        targets = []
        for r in range(rows):
            for c in range(cols):
                x = w * (c + 1) / (cols + 1)
                y = 0.7 * h * (r + 1) / (rows + 1)
                targets.append(Target(f"T{r * cols + c + 1}", x, y, radius_px))
        return TargetPanel(tuple(targets), plane_size_px)

    def to_dict(self) -> dict[str, object]:
        return {
            "plane_size_px": list(self.plane_size_px),
            "targets": [
                {"name": t.name, "x_px": t.x_px, "y_px": t.y_px, "radius_px": t.radius_px}
                for t in self.targets
            ],
        }

    @staticmethod
    def from_dict(data: dict[str, object]) -> TargetPanel:
        try:
            size = data["plane_size_px"]
            items = data["targets"]
            if not isinstance(size, list | tuple) or len(size) != 2 or not isinstance(items, list):
                raise TypeError("plane_size_px must be [width, height] and targets a list")
            targets = []
            for t in items:
                name, x, y, r = t["name"], float(t["x_px"]), float(t["y_px"]), float(t["radius_px"])
                if not isinstance(name, str) or not name.strip():
                    raise TypeError("every target needs a name")
                if not all(math.isfinite(v) for v in (x, y, r)):
                    raise TypeError(f"target {name!r}: positions and radius must be finite numbers")
                targets.append(Target(name.strip(), x, y, r))
            return TargetPanel(tuple(targets), (int(size[0]), int(size[1])))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputDataError(
                f"a target panel is {{plane_size_px: [w, h], targets: [{{name, x_px, y_px, radius_px}}]}}: {exc}"
            ) from None

    def pattern(self) -> tuple[int, ...]:
        """The default recurring pattern on this panel: every other target, up to three."""
        n = len(self.targets)
        return (0, 2, 4) if n >= 5 else tuple(range(min(n, 3)))

    def index(self, name: str) -> int:
        for i, t in enumerate(self.targets):
            if t.name == name:
                return i
        raise InputDataError(
            f"no target named {name!r}; the panel has {', '.join(t.name for t in self.targets)}"
        )


def schedule(
    n_targets: int,
    *,
    pattern: tuple[int, ...] = (0, 2, 4),
    cycles: int = 3,
    blocks: int = 2,
    random_between: int = 3,
    seed: int = 0,
) -> list[int]:
    """A lighting schedule with a recurring pattern (paper 001: "in the button lightning
    schedule, there were some recurrent sequences"): ``blocks`` times, the pattern lit
    ``cycles`` times in a row and then ``random_between`` random targets (never the same
    twice in a row, never the pattern's first). A user who spots the pattern can teach one
    cycle to the robot and let it replay the rest (subroutine 3)."""
    if n_targets < 2:
        raise InputDataError("need at least two targets")
    if len(pattern) < 2 or any(not 0 <= p < n_targets for p in pattern):
        raise InputDataError(f"pattern {pattern} must name at least two of the targets 0..{n_targets - 1}")
    if any(a == b for a, b in zip(pattern, (*pattern[1:], pattern[0]), strict=True)):
        raise InputDataError(
            "a pattern must not light the same target twice in a row, nor end where it starts"
        )
    if cycles < 1 or blocks < 1 or random_between < 0:
        raise InputDataError("cycles and blocks must be >= 1, random_between >= 0")
    if random_between and n_targets < 3:
        raise InputDataError("random targets between the blocks need at least three targets")
    rng = np.random.default_rng(seed)
    out: list[int] = []
    for _ in range(blocks):
        out.extend(pattern * cycles)
        for _ in range(random_between):
            choices = [i for i in range(n_targets) if i != out[-1] and i != pattern[0]]
            out.append(int(rng.choice(choices)))
    return out


@dataclass(frozen=True)
class ReachResult:
    index: int  # position in the schedule
    target: str
    lit_s: float
    pressed_s: float | None  # None: not reached within the timeout
    success: bool

    @property
    def duration_s(self) -> float | None:
        return None if self.pressed_s is None else self.pressed_s - self.lit_s


@dataclass(frozen=True)
class RunResult:
    subroutine: Subroutine
    reaches: tuple[ReachResult, ...]
    started_s: float
    finished_s: float

    @property
    def total_s(self) -> float:
        return self.finished_s - self.started_s

    @property
    def success_rate(self) -> float:
        return sum(r.success for r in self.reaches) / len(self.reaches) if self.reaches else 0.0

    @property
    def mean_reach_s(self) -> float | None:
        times = [r.duration_s for r in self.reaches if r.duration_s is not None]
        return float(np.mean(times)) if times else None

    def to_dict(self) -> dict[str, object]:
        return {
            "subroutine": int(self.subroutine),
            "title": self.subroutine.title,
            "started_s": self.started_s,
            "finished_s": self.finished_s,
            "total_s": self.total_s,
            "success_rate": self.success_rate,
            "mean_reach_s": self.mean_reach_s,
            "reaches": [
                {
                    "index": r.index,
                    "target": r.target,
                    "lit_s": r.lit_s,
                    "pressed_s": r.pressed_s,
                    "duration_s": r.duration_s,
                    "success": r.success,
                }
                for r in self.reaches
            ],
        }


class RunPhase(enum.Enum):
    READY = "ready"
    LIT = "lit"
    DONE = "done"


@dataclass
class GuidedReachingRun:
    """Lights the schedule's targets one at a time. A target is pressed when the hand stays
    within its radius for ``press_s`` (the push-button's switch); after ``timeout_s``
    without a press it counts as failed and the next one lights. ``gap_s`` of darkness
    between targets."""

    panel: TargetPanel
    order: list[int]
    subroutine: Subroutine
    timeout_s: float = 20.0
    press_s: float = 0.3
    gap_s: float = 0.5
    phase: RunPhase = field(default=RunPhase.READY, init=False)
    _i: int = field(default=0, init=False)
    _lit_s: float = field(default=0.0, init=False)
    _inside_since: float | None = field(default=None, init=False)
    _dark_until: float = field(default=0.0, init=False)
    _started_s: float | None = field(default=None, init=False)
    _finished_s: float = field(default=0.0, init=False)
    _results: list[ReachResult] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        if not self.order:
            raise InputDataError("the schedule is empty")
        if any(not 0 <= i < len(self.panel.targets) for i in self.order):
            raise InputDataError("the schedule names a target the panel does not have")
        if not (self.timeout_s > 0 and self.press_s >= 0 and self.gap_s >= 0):
            raise InputDataError("timeout_s must be positive, press_s and gap_s non-negative")

    @property
    def lit(self) -> Target | None:
        return self.panel.targets[self.order[self._i]] if self.phase is RunPhase.LIT else None

    @property
    def results(self) -> tuple[ReachResult, ...]:
        """The reaches scored so far."""
        return tuple(self._results)

    @property
    def progress(self) -> tuple[int, int]:
        return len(self._results), len(self.order)

    def start(self, t_s: float) -> None:
        if self._started_s is not None:
            raise RuntimeError("the run has already started")
        self._started_s = t_s
        self._light(t_s)

    def _light(self, t_s: float) -> None:
        self.phase = RunPhase.LIT
        self._lit_s = t_s
        self._inside_since = None

    def update(self, t_s: float, hand_x_px: float, hand_y_px: float) -> ReachResult | None:
        """Feed the time and the hand's position on the plane (NaN when unknown)."""
        if self.phase is RunPhase.DONE or self._started_s is None:
            return None
        if self.phase is RunPhase.READY:
            if t_s >= self._dark_until:
                self._light(t_s)
            return None
        target = self.panel.targets[self.order[self._i]]
        inside = math.hypot(hand_x_px - target.x_px, hand_y_px - target.y_px) <= target.radius_px
        if inside:
            if self._inside_since is None:
                self._inside_since = t_s
            if t_s - self._inside_since >= self.press_s:
                return self._finish(t_s, True)
        else:
            self._inside_since = None
        if t_s - self._lit_s >= self.timeout_s:
            return self._finish(t_s, False)
        return None

    def _finish(self, t_s: float, success: bool) -> ReachResult:
        target = self.panel.targets[self.order[self._i]]
        result = ReachResult(self._i, target.name, self._lit_s, t_s if success else None, success)
        self._results.append(result)
        self._i += 1
        if self._i == len(self.order):
            self.phase = RunPhase.DONE
            self._finished_s = t_s
        else:
            self.phase = RunPhase.READY
            self._dark_until = t_s + self.gap_s
        return result

    def result(self) -> RunResult:
        if self.phase is not RunPhase.DONE or self._started_s is None:
            raise RuntimeError("the run is not finished")
        return RunResult(self.subroutine, tuple(self._results), self._started_s, self._finished_s)
