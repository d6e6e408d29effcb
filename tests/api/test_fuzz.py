"""Fuzzing the whole API from its OpenAPI schema (schemathesis): whatever a client sends that
the schema allows (positive cases) or nearly allows (negative cases), the server answers
without a server error (5xx).

The real app is served by uvicorn (the lifespan builds its store and simulated devices) and
called as an admin through an API token. Two operations are left out because they would end
the fuzzer's own access half-way (revoking its token, disabling its account); the route walk
in test_access.py covers their access rules.
"""

from __future__ import annotations

from collections.abc import Iterator

import hypothesis
import pytest
import schemathesis
from schemathesis import GenerationMode

from backend.app import create_app
from backend.config import Settings
from tests.browser.conftest import ServedApp

pytestmark = pytest.mark.slow  # every route, fuzzed: minutes in all

EXAMPLES = 20
LEFT_OUT = {"DELETE /api/v1/auth/tokens/{token_id}", "PATCH /api/v1/users/{user_id}"}
# The operations as the app documents them (building the app runs no lifespan: cheap).
_SCHEMA = schemathesis.openapi.from_dict(create_app(Settings(server={"enable_viser": False})).openapi())
OPERATIONS = {
    op.label: op for op in (r.ok() for r in _SCHEMA.get_all_operations()) if op.label not in LEFT_OUT
}


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServedApp]:
    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-fuzz"),
        sim={"arm_model": "builtin"},
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    with ServedApp(create_app(settings, start_threads=False)) as s:
        store = s.app.state.store
        pid = store.create_participant("F01").id
        store.sessions.start_session(store.default_study().id, pid, record=False)
        yield s


def test_every_documented_operation_is_fuzzed() -> None:
    assert len(OPERATIONS) + len(LEFT_OUT) == len(list(_SCHEMA.get_all_operations())) >= 60


def _has_input(label: str) -> bool:
    op = OPERATIONS[label]
    return any(len(part) for part in (op.path_parameters, op.query, op.body))


# Invalid requests only where there is an input to get wrong.
CASES = [(label, GenerationMode.POSITIVE) for label in sorted(OPERATIONS)] + [
    (label, GenerationMode.NEGATIVE) for label in sorted(OPERATIONS) if _has_input(label)
]


@pytest.mark.slow
@pytest.mark.parametrize(("label", "mode"), CASES, ids=[f"{m.value}-{label}" for label, m in CASES])
def test_no_request_makes_a_server_error(served: ServedApp, label: str, mode: GenerationMode) -> None:
    headers = {"Authorization": f"Bearer {served.token}"}

    @hypothesis.given(OPERATIONS[label].as_strategy(mode))
    @hypothesis.settings(
        max_examples=EXAMPLES,
        deadline=None,
        derandomize=True,
        suppress_health_check=list(hypothesis.HealthCheck),
    )
    def run(case: schemathesis.Case) -> None:
        response = case.call(base_url=served.url, headers=headers, timeout=30)
        assert response.status_code < 500, (
            f"{case.method} {case.formatted_path} {case.query or ''} -> {response.status_code}: {response.text[:500]}"
        )

    run()
