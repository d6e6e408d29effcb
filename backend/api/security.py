"""Who may call which route: one policy for the whole API, checked before any handler runs.

Every ``/api/v1`` router is included with :func:`authorize` as a dependency. The access
a route needs is ``ACCESS`` for its method and path, else the default by method:
reading (GET) needs a staff role, changing anything needs admin or clinician. The
route-walk test (tests/api/test_access.py) calls every route with every role and
checks that nothing in this table is stale.

Requests authenticate with an API token (``Authorization: Bearer vgt_…``, for
analysts' scripts) or the console's session cookie; cookie requests that change
something must echo the login's CSRF token in the ``X-CSRF-Token`` header (the page
reads it from the ``vergence_csrf`` cookie), so another site cannot make a logged-in
browser act.
"""

from __future__ import annotations

import enum
import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.routing import APIRoute

from backend.auth.accounts import Principal
from backend.study.store import Store

SESSION_COOKIE = "vergence_session"
CSRF_COOKIE = "vergence_csrf"
CSRF_HEADER = "X-CSRF-Token"
_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


class Access(enum.Enum):
    PUBLIC = "anyone, without logging in"
    ANY = "anyone logged in (an account, or a participant through their link)"
    STAFF = "any account (admin, clinician, analyst)"
    READ = "admin, clinician or analyst"
    WRITE = "admin or clinician"
    ADMIN = "admin"
    # Staff as WRITE, or a participant through their one-time link (the handler checks
    # that the participant only touches their own flow).
    PARTICIPANT = "admin, clinician, or the participant through their link"


_ROLES: dict[Access, frozenset[str]] = {
    Access.ANY: frozenset({"admin", "clinician", "analyst", "participant"}),
    Access.STAFF: frozenset({"admin", "clinician", "analyst"}),
    Access.READ: frozenset({"admin", "clinician", "analyst"}),
    Access.WRITE: frozenset({"admin", "clinician"}),
    Access.ADMIN: frozenset({"admin"}),
    Access.PARTICIPANT: frozenset({"admin", "clinician", "participant"}),
}

API = "/api/v1"
ACCESS: dict[tuple[str, str], Access] = {
    ("GET", f"{API}/health"): Access.PUBLIC,
    ("POST", f"{API}/auth/login"): Access.PUBLIC,
    # A stop must always work, even when the operator's login has lapsed: it can only
    # make the robot safer, so it needs neither a login nor a CSRF token.
    ("POST", f"{API}/control/estop"): Access.PUBLIC,
    ("POST", f"{API}/reaching/estop"): Access.PUBLIC,
    ("POST", f"{API}/eye/estop"): Access.PUBLIC,
    ("GET", f"{API}/auth/me"): Access.ANY,
    ("POST", f"{API}/auth/logout"): Access.ANY,
    ("GET", f"{API}/tlx/scales"): Access.PARTICIPANT,
    ("POST", f"{API}/tlx/responses"): Access.PARTICIPANT,
    # Analysts keep their own tokens.
    ("GET", f"{API}/auth/tokens"): Access.STAFF,
    ("POST", f"{API}/auth/tokens"): Access.STAFF,
    ("DELETE", f"{API}/auth/tokens/{{token_id}}"): Access.STAFF,
    ("POST", f"{API}/auth/password"): Access.STAFF,
    ("GET", f"{API}/users"): Access.ADMIN,
    ("POST", f"{API}/users"): Access.ADMIN,
    ("PATCH", f"{API}/users/{{user_id}}"): Access.ADMIN,
    ("GET", f"{API}/exports/log"): Access.ADMIN,
    ("GET", f"{API}/audit"): Access.ADMIN,
}


def required_access(method: str, path: str) -> Access:
    return ACCESS.get((method, path), Access.READ if method in _SAFE_METHODS else Access.WRITE)


def _store(request: Request) -> Store:
    store: Store = request.app.state.store
    return store


def identify(request: Request) -> Principal | None:
    """The caller, from a bearer token or the session cookie; None when neither is valid."""
    store = _store(request)
    auth = request.headers.get("authorization", "")
    if auth:
        scheme, _, secret = auth.partition(" ")
        if scheme.lower() != "bearer" or not secret.strip():
            return None
        return store.accounts.token_principal(secret.strip())
    cookie = request.cookies.get(SESSION_COOKIE)
    return store.accounts.login(cookie) if cookie else None


def authorize(request: Request) -> None:
    """The API-wide check (a router dependency); puts the caller on ``request.state.principal``."""
    route = request.scope.get("route")
    path = route.path if isinstance(route, APIRoute) else request.url.path
    # An included router's route keeps its own path; every API router is mounted at API.
    if not path.startswith(API):
        path = API + path
    access = required_access(request.method, path)
    principal = None if access is Access.PUBLIC else identify(request)
    request.state.principal = principal
    if access is Access.PUBLIC:
        return
    if principal is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "log in first (the console's login page), or send an API token as 'Authorization: Bearer …'",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if principal.role not in _ROLES[access]:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            f"your role ({principal.role}) cannot do this: it needs {access.value}; ask an admin if you should",
        )
    if principal.via != "token" and request.method not in _SAFE_METHODS:
        sent = request.headers.get(CSRF_HEADER, "")
        if not (principal.csrf_token and hmac.compare_digest(sent, principal.csrf_token)):
            raise HTTPException(
                status.HTTP_403_FORBIDDEN,
                "the request lacks this login's CSRF token: reload the page and try again",
            )


def _principal(request: Request) -> Principal:
    principal: Principal | None = getattr(request.state, "principal", None)
    if principal is None:  # a handler that needs a caller on a public route: a bug, not a 500 for the user
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "log in first")
    return principal


PrincipalDep = Annotated[Principal, Depends(_principal)]
