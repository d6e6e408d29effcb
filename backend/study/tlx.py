"""NASA Task Load Index (paper 001, section III-C; Hart & Staveland 1988, the NASA TLX manual).

Six subscales, each rated on a 21-tick scale from 0 to 100 in steps of 5. The raw TLX is the
mean of the six ratings. The optional weighting: the participant is shown the 15 unordered
pairs of subscales and picks, in each, the one that contributed more to the workload; a
subscale's weight is how many times it was picked (0-5, the weights sum to 15), and the
weighted TLX is sum(rating x weight) / 15.

Every scale runs from low workload (0) to high workload (100). On Performance this means 0 is
"Perfect" and 100 is "Failure": a low number is good, as on the other five. (Paper 001 words
its Fig. 4 as if a high Performance value meant success; we keep the standard direction.)

Pure: no I/O. Bad input raises ``InputDataError`` with a sentence naming the problem.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from backend.errors import InputDataError

STEP = 5
MAX_RATING = 100
N_PAIRS = 15


@dataclass(frozen=True)
class Subscale:
    key: str
    abbrev: str  # as in the paper's Fig. 4 (MD, PD, TD, P, E, F)
    title: str
    question: str
    low: str  # the anchor at 0
    high: str  # the anchor at 100
    description: str  # the manual's rating-scale definition

    def to_dict(self) -> dict[str, str]:
        return {
            "key": self.key,
            "abbrev": self.abbrev,
            "title": self.title,
            "question": self.question,
            "low": self.low,
            "high": self.high,
            "description": self.description,
        }


SUBSCALES: tuple[Subscale, ...] = (
    Subscale(
        "mental",
        "MD",
        "Mental Demand",
        "How mentally demanding was the task?",
        "Very Low",
        "Very High",
        "How much mental and perceptual activity was required (thinking, deciding, calculating, "
        "remembering, looking, searching)? Was the task easy or demanding, simple or complex?",
    ),
    Subscale(
        "physical",
        "PD",
        "Physical Demand",
        "How physically demanding was the task?",
        "Very Low",
        "Very High",
        "How much physical activity was required (pushing, pulling, turning, controlling, "
        "activating)? Was the task easy or demanding, slow or brisk, slack or strenuous?",
    ),
    Subscale(
        "temporal",
        "TD",
        "Temporal Demand",
        "How hurried or rushed was the pace of the task?",
        "Very Low",
        "Very High",
        "How much time pressure did you feel due to the rate or pace at which the task "
        "elements occurred? Was the pace slow and leisurely or rapid and frantic?",
    ),
    Subscale(
        "performance",
        "P",
        "Performance",
        "How successful were you in accomplishing what you were asked to do?",
        "Perfect",
        "Failure",
        "How successful do you think you were in accomplishing the goals of the task? How "
        "satisfied were you with your performance in accomplishing these goals?",
    ),
    Subscale(
        "effort",
        "E",
        "Effort",
        "How hard did you have to work to accomplish your level of performance?",
        "Very Low",
        "Very High",
        "How hard did you have to work (mentally and physically) to accomplish your level of performance?",
    ),
    Subscale(
        "frustration",
        "F",
        "Frustration",
        "How insecure, discouraged, irritated, stressed, and annoyed were you?",
        "Very Low",
        "Very High",
        "How insecure, discouraged, irritated, stressed and annoyed versus secure, gratified, "
        "content, relaxed and complacent did you feel during the task?",
    ),
)
KEYS: tuple[str, ...] = tuple(s.key for s in SUBSCALES)
_BY_KEY = {s.key: s for s in SUBSCALES}

# The 15 pairs in a fixed order: no subscale appears in two consecutive pairs, and each one
# is shown first (left) two or three times.
_PAIRS: tuple[tuple[str, str], ...] = (
    ("mental", "physical"),
    ("temporal", "performance"),
    ("mental", "effort"),
    ("physical", "temporal"),
    ("mental", "performance"),
    ("physical", "effort"),
    ("frustration", "mental"),
    ("physical", "performance"),
    ("temporal", "frustration"),
    ("performance", "effort"),
    ("frustration", "physical"),
    ("effort", "temporal"),
    ("performance", "frustration"),
    ("temporal", "mental"),
    ("effort", "frustration"),
)


def subscale(key: str) -> Subscale:
    try:
        return _BY_KEY[key]
    except KeyError:
        raise InputDataError(
            f"{key!r} is not a NASA-TLX subscale (expected one of {', '.join(KEYS)})"
        ) from None


def pairs() -> list[tuple[str, str]]:
    """The 15 pairwise comparisons, in the order they are shown."""
    return list(_PAIRS)


def _rating(key: str, value: Any) -> int:
    title = _BY_KEY[key].title
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputDataError(f"the {title} rating must be a number from 0 to 100, got {value!r}")
    if isinstance(value, float) and not value.is_integer():
        raise InputDataError(f"the {title} rating must be a whole number in steps of 5, got {value}")
    v = int(value)
    if not 0 <= v <= MAX_RATING:
        raise InputDataError(f"the {title} rating must be from 0 to 100, got {v}")
    if v % STEP:
        raise InputDataError(f"the {title} rating must be in steps of 5 (0, 5, ..., 100), got {v}")
    return v


def validate_ratings(ratings: Mapping[str, Any]) -> dict[str, int]:
    """All six subscales, each 0-100 in steps of 5; returns them as ints in the standard order."""
    if not isinstance(ratings, Mapping):
        raise InputDataError("the ratings must be an object of subscale: value")
    unknown = [k for k in ratings if k not in _BY_KEY]
    if unknown:
        raise InputDataError(
            f"unknown subscale {', '.join(map(repr, unknown))} in the ratings (expected {', '.join(KEYS)})"
        )
    missing = [_BY_KEY[k].title for k in KEYS if k not in ratings]
    if missing:
        raise InputDataError(f"the ratings lack {', '.join(missing)}: all six subscales must be rated")
    return {k: _rating(k, ratings[k]) for k in KEYS}


def raw_tlx(ratings: Mapping[str, Any]) -> float:
    """The raw (unweighted) TLX: the mean of the six ratings."""
    r = validate_ratings(ratings)
    return sum(r.values()) / len(KEYS)


def validate_choices(choices: Sequence[Sequence[Any]]) -> list[tuple[str, str, str]]:
    """Exactly the 15 unordered pairs, each once, each answered with one of its two members."""
    if isinstance(choices, str | bytes) or not isinstance(choices, Sequence):
        raise InputDataError("the pairwise answers must be a list of [a, b, chosen]")
    if len(choices) != N_PAIRS:
        raise InputDataError(f"the pairwise comparison has 15 pairs, got {len(choices)} answers")
    seen: set[frozenset[str]] = set()
    out: list[tuple[str, str, str]] = []
    for i, item in enumerate(choices, start=1):
        if isinstance(item, str | bytes) or not isinstance(item, Sequence) or len(item) != 3:
            raise InputDataError(f"pairwise answer {i} must be [a, b, chosen], got {item!r}")
        a, b, chosen = item
        for name in (a, b):
            if not isinstance(name, str) or name not in _BY_KEY:
                raise InputDataError(
                    f"pairwise answer {i} names {name!r}, which is not a subscale (expected one of {', '.join(KEYS)})"
                )
        if a == b:
            raise InputDataError(f"pairwise answer {i} pairs {a!r} with itself")
        pair = frozenset((a, b))
        if pair in seen:
            raise InputDataError(f"the pair {a}/{b} is answered twice (answer {i})")
        seen.add(pair)
        if chosen not in (a, b):
            raise InputDataError(
                f"pairwise answer {i} ({a} or {b}) chose {chosen!r}, which is neither of the two"
            )
        out.append((a, b, chosen))
    return out


def weights_from_choices(choices: Sequence[Sequence[Any]]) -> dict[str, int]:
    """How many of the 15 comparisons chose each subscale (0-5 each, 15 in all)."""
    w = dict.fromkeys(KEYS, 0)
    for _a, _b, chosen in validate_choices(choices):
        w[chosen] += 1
    return w


def weighted_tlx(ratings: Mapping[str, Any], weights: Mapping[str, int]) -> float:
    """sum(rating x weight) / 15."""
    r = validate_ratings(ratings)
    if (
        set(weights) != set(KEYS)
        or sum(weights.values()) != N_PAIRS
        or any(not 0 <= weights[k] <= len(KEYS) - 1 for k in KEYS)
    ):
        raise InputDataError(
            f"the weights must give each of the six subscales 0-5, 15 in all, got {dict(weights)}"
        )
    return sum(r[k] * weights[k] for k in KEYS) / N_PAIRS


@dataclass(frozen=True)
class TlxResponse:
    """One completed questionnaire: validated ratings, the optional pairwise answers, the scores."""

    ratings: dict[str, int]
    raw: float
    choices: list[tuple[str, str, str]] | None = None
    weights: dict[str, int] | None = None
    weighted: float | None = None

    @classmethod
    def build(cls, ratings: Mapping[str, Any], choices: Sequence[Sequence[Any]] | None = None) -> TlxResponse:
        r = validate_ratings(ratings)
        if choices is None:
            return cls(r, raw_tlx(r))
        c = validate_choices(choices)
        w = weights_from_choices(c)
        return cls(r, raw_tlx(r), c, w, weighted_tlx(r, w))
