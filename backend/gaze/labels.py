"""Per-sample eye-movement labels.

The numbering is that of the Lund 2013 hand-coded corpus (Andersson et al. 2017,
Behav Res 49:616), so our output and a human coder's can be compared code for code.
"""

from __future__ import annotations

from enum import IntEnum


class EventLabel(IntEnum):
    FIXATION = 1
    SACCADE = 2
    PSO = 3  # post-saccadic oscillation (glissade)
    PURSUIT = 4
    BLINK = 5
    UNKNOWN = 6  # data loss too short for a blink, edges where no velocity exists

    @property
    def text(self) -> str:
        """The name the ``vergence events`` command writes."""
        return self.name.lower()


LABEL_TEXT: dict[int, str] = {label.value: label.text for label in EventLabel}
