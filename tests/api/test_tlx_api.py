"""The NASA-TLX API against the real app: scales, responses stored with raw and weighted scores,
per-subroutine means, and bad submissions refused with a sentence (nothing stored)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from tests.authn import authorize

RATINGS = {"mental": 70, "physical": 20, "temporal": 45, "performance": 30, "effort": 60, "frustration": 10}
PREFERENCE = ["mental", "effort", "temporal", "performance", "frustration", "physical"]


def choices(pairs: list[list[str]], order: list[str] = PREFERENCE) -> list[list[str]]:
    rank = {k: i for i, k in enumerate(order)}
    return [[a, b, a if rank[a] < rank[b] else b] for a, b in pairs]


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}, server={"enable_viser": False})
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield authorize(c)


def _post(client: TestClient, body: dict[str, Any]) -> Any:
    return client.post("/api/v1/tlx/responses", json=body)


def test_scales_list_the_six_subscales_and_the_15_pairs(client: TestClient) -> None:
    s = client.get("/api/v1/tlx/scales").json()
    assert [x["key"] for x in s["subscales"]] == [
        "mental",
        "physical",
        "temporal",
        "performance",
        "effort",
        "frustration",
    ]
    perf = next(x for x in s["subscales"] if x["key"] == "performance")
    assert (perf["low"], perf["high"]) == ("Perfect", "Failure")
    assert len(s["pairs"]) == 15 and s["step"] == 5 and s["max"] == 100


def test_responses_are_scored_stored_and_summarised_per_subroutine(client: TestClient) -> None:
    pid = client.post("/api/v1/participants", json={"code": "T01"}).json()["id"]
    pairs = client.get("/api/v1/tlx/scales").json()["pairs"]
    r = _post(
        client, {"participant_id": pid, "subroutine": 2, "ratings": RATINGS, "pairwise": choices(pairs)}
    )
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["raw"] == pytest.approx(235 / 6) and body["weighted"] == pytest.approx(53.0)
    assert body["weights"] == {
        "mental": 5,
        "physical": 0,
        "temporal": 3,
        "performance": 2,
        "effort": 4,
        "frustration": 1,
    }
    r2 = _post(client, {"participant_id": pid, "subroutine": 2, "ratings": dict.fromkeys(RATINGS, 50)})
    assert r2.status_code == 201 and r2.json()["weighted"] is None
    r3 = _post(client, {"participant_id": pid, "subroutine": 3, "ratings": dict.fromkeys(RATINGS, 20)})
    assert r3.status_code == 201

    listed = client.get(f"/api/v1/tlx/responses?participant_id={pid}").json()
    assert [x["id"] for x in listed] == [body["id"], r2.json()["id"], r3.json()["id"]]
    summary = client.get(f"/api/v1/tlx/summary?participant_id={pid}").json()
    g2, g3 = summary["groups"]
    assert (g2["subroutine"], g2["n"], g2["n_weighted"]) == (2, 2, 1)
    assert g2["means"]["mental"] == pytest.approx(60.0)  # (70 + 50) / 2
    assert g2["raw"] == pytest.approx((235 / 6 + 50) / 2) and g2["weighted"] == pytest.approx(53.0)
    assert (g3["subroutine"], g3["raw"], g3["weighted"]) == (3, 20.0, None)


def test_a_response_after_a_reaching_run_takes_its_subroutine(client: TestClient, tmp_path: Path) -> None:
    pid = client.post("/api/v1/participants", json={"code": "T02"}).json()["id"]
    store = client.app.state.store  # type: ignore[attr-defined]
    study = store.default_study().id
    run = store.add_reaching_run(study, pid, {"subroutine": 3, "total_s": 247.0, "success_rate": 1.0})
    r = _post(client, {"participant_id": pid, "reaching_run_id": run.id, "ratings": RATINGS})
    assert r.status_code == 201, r.text
    assert (r.json()["subroutine"], r.json()["reaching_run_id"], r.json()["study_id"]) == (3, run.id, study)


@pytest.mark.parametrize(
    ("change", "status", "words"),
    [
        ({"ratings": {**RATINGS, "effort": 42}}, 422, "Effort rating must be in steps of 5"),
        ({"ratings": {**RATINGS, "mental": 105}}, 422, "from 0 to 100"),
        ({"ratings": {k: v for k, v in RATINGS.items() if k != "frustration"}}, 422, "lack Frustration"),
        ({"pairwise": [["mental", "physical", "mental"]]}, 422, "15 pairs, got 1"),
        ({"subroutine": 7}, 422, "1, 2 or 3"),
        ({"participant_id": 999}, 404, "participant 999"),
        ({"study_id": 999}, 404, "study 999"),
        ({"reaching_run_id": 999}, 404, "reaching run 999"),
    ],
)
def test_bad_submissions_are_refused_with_a_sentence_and_not_stored(
    client: TestClient, change: dict[str, Any], status: int, words: str
) -> None:
    pid = client.post("/api/v1/participants", json={"code": "T03"}).json()["id"]
    r = _post(client, {"participant_id": pid, "ratings": RATINGS, **change})
    assert r.status_code == status, r.text
    assert words in r.json()["detail"]
    assert client.get("/api/v1/tlx/responses").json() == []


def test_a_wrong_chosen_member_is_refused(client: TestClient) -> None:
    pid = client.post("/api/v1/participants", json={"code": "T04"}).json()["id"]
    pairs = client.get("/api/v1/tlx/scales").json()["pairs"]
    answers = choices(pairs)
    answers[4] = [answers[4][0], answers[4][1], "frustration"]  # mental/performance
    r = _post(client, {"participant_id": pid, "ratings": RATINGS, "pairwise": answers})
    assert r.status_code == 422 and "neither of the two" in r.json()["detail"]
    assert client.get("/api/v1/tlx/summary").json()["groups"] == []
