"""Sessions, runs, trials and the event log on real storage."""

from __future__ import annotations

import pytest

from backend.errors import ConflictError, InputDataError, NotFoundError
from backend.study.store import Store


@pytest.fixture
def store(db_url: str) -> Store:
    return Store(db_url)


def _session(store: Store, code: str = "P01"):
    p = store.create_participant(code)
    return store.sessions.start_session(store.default_study().id, p.id, operator="ana", notes="first visit")


def test_session_lifecycle_runs_trials_events(store: Store) -> None:
    s = _session(store)
    assert s.status == "running" and s.recording_dir == f"recordings/session-{s.id}" and s.duration_s is None
    run = store.sessions.start_run(s.id, "baseline", kind="condition", condition="no assistance")
    for i, ok in enumerate((True, False, True)):
        t = store.sessions.add_trial(
            run.id, target=f"T{i}", started_s=i * 2.0, ended_s=i * 2.0 + 1.5, success=ok
        )
        assert t.index == i
    store.sessions.log_event(s.id, 2.0, "wink", {"eye": "left"})
    store.sessions.log_event(s.id, 0.5, "note", {"text": "participant ready"})
    ended = store.sessions.end_run(run.id, {"success_rate": 2 / 3})
    assert ended.n_trials == 3 and ended.summary == {"success_rate": 2 / 3}
    done = store.sessions.end_session(s.id, {"streams": {}})
    assert done.status == "ended" and done.duration_s is not None and done.duration_s >= 0
    events = store.sessions.list_events(s.id)
    assert [e.kind for e in events.items] == ["note", "wink"] and events.total == 2  # on the session clock
    assert [t.success for t in store.sessions.list_trials(run.id)] == [True, False, True]
    again = Store(store.engine.url.render_as_string(hide_password=False))
    assert again.sessions.get_session(s.id).recording == {"streams": {}}
    assert again.sessions.list_runs(s.id)[0].n_trials == 3


def test_one_running_session_per_participant_and_closed_sessions_stay_closed(store: Store) -> None:
    s = _session(store)
    with pytest.raises(ConflictError, match="already has session"):
        store.sessions.start_session(s.study_id, s.participant_id)
    store.sessions.end_session(s.id)
    for write in (
        lambda: store.sessions.end_session(s.id),
        lambda: store.sessions.start_run(s.id, "late"),
        lambda: store.sessions.log_event(s.id, 1.0, "late"),
    ):
        with pytest.raises(ConflictError):
            write()
    assert store.sessions.list_events(s.id).total == 0
    nxt = store.sessions.start_session(s.study_id, s.participant_id)
    assert nxt.id != s.id


def test_bad_input_is_refused_and_stores_nothing(store: Store) -> None:
    s = _session(store)
    with pytest.raises(NotFoundError):
        store.sessions.start_session(999, s.participant_id)
    with pytest.raises(NotFoundError):
        store.sessions.start_session(s.study_id, 999)
    with pytest.raises(InputDataError, match="kind"):
        store.sessions.start_run(s.id, "x", kind="dance")
    with pytest.raises(InputDataError, match="empty"):
        store.sessions.start_run(s.id, "  ")
    with pytest.raises(InputDataError, match="t_s"):
        store.sessions.log_event(s.id, float("nan"), "x")
    with pytest.raises(InputDataError, match="JSON"):
        store.sessions.log_event(s.id, 1.0, "x", {"v": float("inf")})
    with pytest.raises(InputDataError, match="limit"):
        store.sessions.list_sessions(limit=0)
    assert store.sessions.list_runs(s.id) == [] and store.sessions.list_events(s.id).total == 0


def test_paging_lists_sessions_in_order(store: Store) -> None:
    study = store.default_study().id
    ids = []
    for i in range(7):
        p = store.create_participant(f"P{i:02d}")
        ids.append(store.sessions.start_session(study, p.id).id)
    first = store.sessions.list_sessions(study_id=study, offset=0, limit=3)
    rest = store.sessions.list_sessions(study_id=study, offset=3, limit=10)
    assert first.total == rest.total == 7
    assert [x.id for x in first.items + rest.items] == ids


def test_a_stored_reaching_result_is_filed_in_the_running_session(store: Store) -> None:
    s = _session(store)
    result = {
        "subroutine": 2,
        "title": "learn and replay",
        "total_s": 40.0,
        "success_rate": 0.5,
        "mean_reach_s": 4.0,
        "reaches": [
            {"index": 0, "target": "A", "lit_s": 0.0, "pressed_s": 4.0, "duration_s": 4.0, "success": True},
            {
                "index": 1,
                "target": "B",
                "lit_s": 5.0,
                "pressed_s": None,
                "duration_s": None,
                "success": False,
            },
        ],
    }
    rec = store.add_reaching_run(s.study_id, s.participant_id, result)
    (run,) = store.sessions.list_runs(s.id)
    assert (run.kind, run.name, run.reaching_run_id, run.n_trials) == ("reaching", "subroutine 2", rec.id, 2)
    assert [t.target for t in store.sessions.list_trials(run.id)] == ["A", "B"]
    # Without a running session the result is stored on its own, as before.
    store.sessions.end_session(s.id)
    store.add_reaching_run(s.study_id, s.participant_id, result)
    assert len(store.sessions.list_runs(s.id)) == 1


def test_questionnaires_join_the_running_session_and_foreign_sessions_are_refused(store: Store) -> None:
    from backend.study.tlx import SUBSCALES, TlxResponse

    ratings = {sc.key: 50 for sc in SUBSCALES}
    s = _session(store)
    other = _session(store, "P02")
    during = store.add_tlx_response(s.study_id, s.participant_id, TlxResponse.build(ratings))
    assert during.session_id == s.id
    with pytest.raises(InputDataError, match="another participant"):
        store.add_tlx_response(s.study_id, s.participant_id, TlxResponse.build(ratings), session_id=other.id)
    assert len(store.list_tlx_responses(s.study_id, s.participant_id)) == 1
    store.sessions.end_session(s.id)
    after = store.add_tlx_response(s.study_id, s.participant_id, TlxResponse.build(ratings))
    named = store.add_tlx_response(s.study_id, s.participant_id, TlxResponse.build(ratings), session_id=s.id)
    assert (after.session_id, named.session_id) == (None, s.id)
