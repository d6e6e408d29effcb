"""Gaze buttons on the workspace plane (paper 001 sec. III-A) and their validated layout.

"Three buttons are mapped at the bottom of the pixel matrix of the workspace":

- **Learning (L)**: "When selected the first time, it triggers the recording of an array of
  gaze poses. To interrupt the learning phase, it is necessary to linger again on this
  button. Once learned the desired positions the robot automatically moves through the
  sequence."
- **Stop (S)**: "Puts an end to the loop recorded by means of the L button."
- **Resting Position (RP)**: "brings the arm in a more comfortable position".

Users may add their own buttons (``ButtonAction.CUSTOM``): the workspace mode reports
their selection and does nothing else with them; what they mean is the console's business.

A button is a rectangle in the plane's pixel frame (Sigma_WS: origin at the upper left
corner, x right, y down) with its own dwell time: a fixation group on it selects it once
it has lasted that long (``backend.control.workspace_mode``).
"""

from __future__ import annotations

import enum
import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from backend.errors import InputDataError

DWELL_MIN_S = 0.2
DWELL_MAX_S = 5.0
# Dwell for the paper's buttons: paper 001 gives none. Dwell times of about 0.5-1 s are
# common in gaze interaction, the longer ones for novices (Majaranta & Raiha 2002, ETRA,
# "Twenty years of eye typing"); 1 s errs on the side of no accidental activation.
DEFAULT_DWELL_S = 1.0


class ButtonAction(enum.Enum):
    LEARN = "learn"  # L
    STOP = "stop"  # S
    REST = "rest"  # RP
    CUSTOM = "custom"  # user-defined: reported, no built-in effect


_BUILT_IN = (ButtonAction.LEARN, ButtonAction.STOP, ButtonAction.REST)


@dataclass(frozen=True, slots=True)
class GazeButton:
    """A rectangle ``x_px <= x < x_px + width_px``, ``y_px <= y < y_px + height_px`` on the plane."""

    name: str
    action: ButtonAction
    x_px: float
    y_px: float
    width_px: float
    height_px: float
    dwell_s: float = DEFAULT_DWELL_S

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputDataError("a gaze button needs a non-empty name")
        if not isinstance(self.action, ButtonAction):
            raise InputDataError(f"button {self.name!r}: action must be a ButtonAction, got {self.action!r}")
        for field in ("x_px", "y_px", "width_px", "height_px", "dwell_s"):
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InputDataError(f"button {self.name!r}: {field} must be a finite number, got {v!r}")
        if self.width_px <= 0 or self.height_px <= 0:
            raise InputDataError(
                f"button {self.name!r}: size must be positive, got {self.width_px} x {self.height_px} px"
            )
        if not DWELL_MIN_S <= self.dwell_s <= DWELL_MAX_S:
            raise InputDataError(
                f"button {self.name!r}: dwell time must be {DWELL_MIN_S}-{DWELL_MAX_S} s, got {self.dwell_s} s "
                "(shorter invites the Midas touch, longer tires the eyes)"
            )

    @property
    def centre_px(self) -> tuple[float, float]:
        return self.x_px + self.width_px / 2, self.y_px + self.height_px / 2

    def contains(self, x_px: float, y_px: float) -> bool:
        return (
            self.x_px <= x_px < self.x_px + self.width_px and self.y_px <= y_px < self.y_px + self.height_px
        )

    def overlaps(self, other: GazeButton) -> bool:
        """Whether the two rectangles share area (touching edges do not count)."""
        return (
            self.x_px < other.x_px + other.width_px
            and other.x_px < self.x_px + self.width_px
            and self.y_px < other.y_px + other.height_px
            and other.y_px < self.y_px + self.height_px
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "action": self.action.value,
            "x_px": self.x_px,
            "y_px": self.y_px,
            "width_px": self.width_px,
            "height_px": self.height_px,
            "dwell_s": self.dwell_s,
        }

    @staticmethod
    def from_dict(data: dict[str, Any]) -> GazeButton:
        try:
            action = ButtonAction(data["action"])
        except (KeyError, ValueError) as exc:
            choices = ", ".join(a.value for a in ButtonAction)
            raise InputDataError(
                f"button action must be one of {choices}, got {data.get('action')!r}"
            ) from exc
        try:
            return GazeButton(
                data["name"],
                action,
                data["x_px"],
                data["y_px"],
                data["width_px"],
                data["height_px"],
                data.get("dwell_s", DEFAULT_DWELL_S),
            )
        except KeyError as exc:
            raise InputDataError(f"button {data.get('name')!r} lacks {exc.args[0]!r}") from exc


@dataclass(frozen=True, slots=True)
class ButtonLayout:
    """The buttons on a plane of ``plane_size_px`` (width, height), validated on creation:
    every button inside the plane, none overlapping another, unique names, at most one
    L, S and RP each, and an S wherever there is an L (a learned loop must be stoppable)."""

    plane_size_px: tuple[int, int]
    buttons: tuple[GazeButton, ...]

    def __post_init__(self) -> None:
        size = tuple(self.plane_size_px)
        if len(size) != 2 or not all(isinstance(v, int | float) and v > 0 for v in size):
            raise InputDataError(f"plane_size_px must be (width, height) > 0, got {self.plane_size_px!r}")
        object.__setattr__(self, "plane_size_px", (int(size[0]), int(size[1])))
        buttons = tuple(self.buttons)
        object.__setattr__(self, "buttons", buttons)
        w, h = self.plane_size_px
        names: set[str] = set()
        for b in buttons:
            if not isinstance(b, GazeButton):
                raise InputDataError(f"a layout holds GazeButtons, got {b!r}")
            if b.name in names:
                raise InputDataError(f"two buttons are called {b.name!r}: names must be unique")
            names.add(b.name)
            if b.x_px < 0 or b.y_px < 0 or b.x_px + b.width_px > w or b.y_px + b.height_px > h:
                raise InputDataError(
                    f"button {b.name!r} ({b.x_px:g}, {b.y_px:g}) + {b.width_px:g} x {b.height_px:g} px "
                    f"reaches outside the {w} x {h} px plane"
                )
        for i, a in enumerate(buttons):
            for b in buttons[i + 1 :]:
                if a.overlaps(b):
                    raise InputDataError(f"buttons {a.name!r} and {b.name!r} overlap: move one of them")
        for action in _BUILT_IN:
            found = [b.name for b in buttons if b.action is action]
            if len(found) > 1:
                raise InputDataError(f"at most one {action.value} button, got {', '.join(found)}")
        if self.by_action(ButtonAction.LEARN) is not None and self.by_action(ButtonAction.STOP) is None:
            raise InputDataError(
                "a layout with a learning button needs a stop button to end the learned loop"
            )

    # -- queries ----------------------------------------------------------------------------
    def button_at(self, x_px: float, y_px: float) -> GazeButton | None:
        for b in self.buttons:
            if b.contains(x_px, y_px):
                return b
        return None

    def by_action(self, action: ButtonAction) -> GazeButton | None:
        for b in self.buttons:
            if b.action is action:
                return b
        return None

    def __getitem__(self, name: str) -> GazeButton:
        for b in self.buttons:
            if b.name == name:
                return b
        raise KeyError(name)

    def __iter__(self) -> Iterator[GazeButton]:
        return iter(self.buttons)

    def __len__(self) -> int:
        return len(self.buttons)

    @property
    def dwell_times_s(self) -> tuple[float, ...]:
        return tuple(sorted({b.dwell_s for b in self.buttons}))

    def with_buttons(self, *extra: GazeButton) -> ButtonLayout:
        """This layout plus ``extra`` buttons (validated together)."""
        return ButtonLayout(self.plane_size_px, (*self.buttons, *extra))

    def without(self, name: str) -> ButtonLayout:
        self[name]  # KeyError when absent
        return ButtonLayout(self.plane_size_px, tuple(b for b in self.buttons if b.name != name))

    # -- the paper's layout -------------------------------------------------------------------
    @staticmethod
    def paper_default(plane_size_px: Sequence[int], dwell_s: float = DEFAULT_DWELL_S) -> ButtonLayout:
        """L, S and RP along the bottom of the pixel matrix (paper 001, Fig. 1): each a
        sixth of the width and an eighth of the height, L on the left, S in the middle,
        RP on the right (the resting position is on the right of the workspace)."""
        w, h = int(plane_size_px[0]), int(plane_size_px[1])
        bw, bh = round(w / 6), round(h / 8)
        margin_x, margin_y = round(w / 12), round(h / 48)
        y = h - margin_y - bh
        return ButtonLayout(
            (w, h),
            (
                GazeButton("L", ButtonAction.LEARN, margin_x, y, bw, bh, dwell_s),
                GazeButton("S", ButtonAction.STOP, round((w - bw) / 2), y, bw, bh, dwell_s),
                GazeButton("RP", ButtonAction.REST, w - margin_x - bw, y, bw, bh, dwell_s),
            ),
        )

    # -- storage ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"plane_size_px": list(self.plane_size_px), "buttons": [b.to_dict() for b in self.buttons]}

    @staticmethod
    def from_dict(data: dict[str, Any]) -> ButtonLayout:
        if not isinstance(data, dict) or "plane_size_px" not in data or "buttons" not in data:
            raise InputDataError("a stored button layout has plane_size_px and buttons")
        size = data["plane_size_px"]
        if not isinstance(size, list | tuple) or len(size) != 2:
            raise InputDataError(f"plane_size_px must be [width, height], got {size!r}")
        if not isinstance(data["buttons"], list):
            raise InputDataError("buttons must be a list")
        return ButtonLayout((size[0], size[1]), tuple(GazeButton.from_dict(b) for b in data["buttons"]))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @staticmethod
    def from_json(text: str) -> ButtonLayout:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputDataError(f"button layout JSON is malformed: {exc}") from exc
        return ButtonLayout.from_dict(data)
