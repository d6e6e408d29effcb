"""NASA-TLX scoring (backend.study.tlx): the standard scales, raw and weighted scores by hand, bad input."""

from __future__ import annotations

import itertools
from typing import Any

import pytest

from backend.errors import InputDataError
from backend.study import tlx

# A worked example in the manual's style: ratings and, for the 15 pairs, which one was chosen.
RATINGS = {"mental": 70, "physical": 20, "temporal": 45, "performance": 30, "effort": 60, "frustration": 10}
# Weights: mental 5, effort 4, temporal 3, performance 2, frustration 1, physical 0 (sum 15).
PREFERENCE = ["mental", "effort", "temporal", "performance", "frustration", "physical"]


def choices_by_preference(order: list[str] = PREFERENCE) -> list[list[str]]:
    rank = {k: i for i, k in enumerate(order)}
    return [[a, b, a if rank[a] < rank[b] else b] for a, b in tlx.pairs()]


def test_the_six_standard_subscales_with_their_anchors() -> None:
    assert tlx.KEYS == ("mental", "physical", "temporal", "performance", "effort", "frustration")
    assert [s.title for s in tlx.SUBSCALES] == [
        "Mental Demand",
        "Physical Demand",
        "Temporal Demand",
        "Performance",
        "Effort",
        "Frustration",
    ]
    assert [s.abbrev for s in tlx.SUBSCALES] == ["MD", "PD", "TD", "P", "E", "F"]
    perf = tlx.subscale("performance")
    assert (perf.low, perf.high) == ("Perfect", "Failure")
    assert perf.question == "How successful were you in accomplishing what you were asked to do?"
    assert all((s.low, s.high) == ("Very Low", "Very High") for s in tlx.SUBSCALES if s.key != "performance")
    assert tlx.subscale("temporal").question == "How hurried or rushed was the pace of the task?"


def test_the_15_pairs_are_all_unordered_pairs_in_a_balanced_order() -> None:
    ps = tlx.pairs()
    assert len(ps) == 15
    assert {frozenset(p) for p in ps} == {frozenset(p) for p in itertools.combinations(tlx.KEYS, 2)}
    for prev, cur in itertools.pairwise(ps):
        assert not set(prev) & set(cur), f"{prev} and {cur} share a subscale"
    left = {k: sum(1 for a, _ in ps if a == k) for k in tlx.KEYS}
    assert all(v in (2, 3) for v in left.values()), left
    assert ps == tlx.pairs()  # fixed


def test_raw_tlx_is_the_mean_of_the_six() -> None:
    # (70 + 20 + 45 + 30 + 60 + 10) / 6 = 235 / 6
    assert tlx.raw_tlx(RATINGS) == pytest.approx(235 / 6)
    assert tlx.raw_tlx(dict.fromkeys(tlx.KEYS, 0)) == 0
    assert tlx.raw_tlx(dict.fromkeys(tlx.KEYS, 100)) == 100


def test_weights_count_the_choices_and_the_weighted_score_divides_by_15() -> None:
    w = tlx.weights_from_choices(choices_by_preference())
    assert w == {"mental": 5, "effort": 4, "temporal": 3, "performance": 2, "frustration": 1, "physical": 0}
    # 70*5 + 60*4 + 45*3 + 30*2 + 10*1 + 20*0 = 350 + 240 + 135 + 60 + 10 = 795; / 15 = 53
    assert tlx.weighted_tlx(RATINGS, w) == pytest.approx(53.0)
    resp = tlx.TlxResponse.build(RATINGS, choices_by_preference())
    assert resp.weighted == pytest.approx(53.0) and resp.raw == pytest.approx(235 / 6)
    assert resp.weights == w and resp.choices is not None and len(resp.choices) == 15
    plain = tlx.TlxResponse.build(RATINGS)
    assert plain.weighted is None and plain.weights is None and plain.choices is None


def test_pair_order_inside_an_answer_does_not_matter() -> None:
    flipped = [[b, a, c] for a, b, c in choices_by_preference()]
    assert tlx.weights_from_choices(flipped) == tlx.weights_from_choices(choices_by_preference())


def test_whole_floats_are_accepted_and_stored_as_ints() -> None:
    r = tlx.validate_ratings({k: float(v) for k, v in RATINGS.items()})
    assert r == RATINGS and all(type(v) is int for v in r.values())


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"mental": 101}, "Mental Demand rating must be from 0 to 100"),
        ({"mental": -5}, "from 0 to 100"),
        ({"physical": 42}, "Physical Demand rating must be in steps of 5"),
        ({"effort": 12.5}, "whole number"),
        ({"temporal": "50"}, "must be a number"),
        ({"frustration": True}, "must be a number"),
        ({"frustration": None}, "must be a number"),
        ({"workload": 50}, "unknown subscale 'workload'"),
    ],
)
def test_bad_ratings_name_the_problem(change: dict[str, Any], words: str) -> None:
    with pytest.raises(InputDataError, match=words):
        tlx.validate_ratings({**RATINGS, **change})


def test_missing_subscales_are_named() -> None:
    partial = {k: v for k, v in RATINGS.items() if k not in ("effort", "performance")}
    with pytest.raises(InputDataError, match="lack Performance, Effort"):
        tlx.raw_tlx(partial)


def test_bad_pairwise_answers_name_the_problem() -> None:
    good = choices_by_preference()
    with pytest.raises(InputDataError, match="15 pairs, got 14"):
        tlx.weights_from_choices(good[:-1])
    dup = [*good[:-1], good[0]]
    with pytest.raises(InputDataError, match="answered twice"):
        tlx.weights_from_choices(dup)
    wrong = [*good[:-1], [good[-1][0], good[-1][1], "mental"]]  # last pair is effort/frustration
    with pytest.raises(InputDataError, match="neither of the two"):
        tlx.weights_from_choices(wrong)
    with pytest.raises(InputDataError, match="with itself"):
        tlx.weights_from_choices([["mental", "mental", "mental"], *good[1:]])
    with pytest.raises(InputDataError, match="not a subscale"):
        tlx.weights_from_choices([["mental", "boredom", "mental"], *good[1:]])
    with pytest.raises(InputDataError, match=r"must be \[a, b, chosen\]"):
        tlx.weights_from_choices([["mental", "physical"], *good[1:]])
    with pytest.raises(InputDataError, match="list of"):
        tlx.weights_from_choices("mental")


def test_weights_that_do_not_sum_to_15_are_refused() -> None:
    with pytest.raises(InputDataError, match="15 in all"):
        tlx.weighted_tlx(RATINGS, dict.fromkeys(tlx.KEYS, 2))
