"""Logging in and out, API tokens, accounts (admin), participant links and the export log."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Request, Response, status
from pydantic import BaseModel, Field

from backend.api.deps import StoreDep
from backend.api.security import CSRF_COOKIE, SESSION_COOKIE, PrincipalDep
from backend.auth.accounts import ApiToken, ExportLogEntry, Principal, User
from backend.config import Settings

router = APIRouter(tags=["accounts"])


class LoginIn(BaseModel):
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=1024)


class UserOut(BaseModel):
    id: int
    username: str
    role: str
    active: bool
    created_at: dt.datetime

    @staticmethod
    def of(u: User) -> UserOut:
        return UserOut(id=u.id, username=u.username, role=u.role, active=u.active, created_at=u.created_at)


class MeOut(BaseModel):
    name: str
    role: str
    via: str
    user: UserOut | None
    # A participant's login: what their link allows.
    participant_id: int | None = None
    study_id: int | None = None
    purpose: str | None = None
    scope: dict[str, Any] | None = None


class UserIn(BaseModel):
    username: str = Field(min_length=2, max_length=32)
    password: str = Field(min_length=1, max_length=1024)
    role: Literal["admin", "clinician", "analyst"]


class UserPatch(BaseModel):
    role: Literal["admin", "clinician", "analyst"] | None = None
    active: bool | None = None
    password: str | None = Field(None, min_length=1, max_length=1024)


class PasswordIn(BaseModel):
    current_password: str = Field(min_length=1, max_length=1024)
    new_password: str = Field(min_length=1, max_length=1024)


class TokenIn(BaseModel):
    name: str = Field(min_length=1, max_length=64, description="What the token is for, e.g. 'R analysis'")


class TokenOut(BaseModel):
    id: int
    name: str
    created_at: dt.datetime
    last_used_at: dt.datetime | None
    revoked_at: dt.datetime | None

    @staticmethod
    def of(t: ApiToken) -> TokenOut:
        return TokenOut(
            id=t.id,
            name=t.name,
            created_at=t.created_at,
            last_used_at=t.last_used_at,
            revoked_at=t.revoked_at,
        )


class NewTokenOut(TokenOut):
    token: str = Field(description="The secret: shown this once, store it now")


class LinkIn(BaseModel):
    participant_id: int
    study_id: int
    purpose: Literal["tlx"] = "tlx"
    reaching_run_id: int | None = None
    subroutine: int | None = Field(None, ge=1, le=3)
    pairs: bool = Field(False, description="Also ask the 15 pairwise comparisons (the weighted TLX)")
    minutes: float | None = Field(None, ge=1, le=7 * 24 * 60, description="How long the link stays usable")


class LinkOut(BaseModel):
    id: int
    url: str
    path: str
    expires_at: dt.datetime


class ExportLogOut(BaseModel):
    id: int
    username: str
    at: dt.datetime
    what: str
    object_id: int
    formats: str
    via: str

    @staticmethod
    def of(e: ExportLogEntry) -> ExportLogOut:
        return ExportLogOut(
            id=e.id,
            username=e.username,
            at=e.at,
            what=e.what,
            object_id=e.object_id,
            formats=e.formats,
            via=e.via,
        )


class ExportLogPage(BaseModel):
    items: list[ExportLogOut]
    total: int
    offset: int
    limit: int


def _settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def set_login_cookies(
    request: Request, response: Response, token: str, csrf: str, lifetime: dt.timedelta
) -> None:
    secure = _settings(request).auth.secure_cookies
    seconds = int(lifetime.total_seconds())
    response.set_cookie(
        SESSION_COOKIE, token, max_age=seconds, httponly=True, samesite="lax", secure=secure, path="/"
    )
    # Readable by the page's script, which echoes it in X-CSRF-Token.
    response.set_cookie(
        CSRF_COOKIE, csrf, max_age=seconds, httponly=False, samesite="strict", secure=secure, path="/"
    )


def me_of(p: Principal) -> MeOut:
    link = p.link
    return MeOut(
        name=p.name,
        role=p.role,
        via=p.via,
        user=None if p.user is None else UserOut.of(p.user),
        participant_id=None if link is None else link.participant_id,
        study_id=None if link is None else link.study_id,
        purpose=None if link is None else link.purpose,
        scope=None if link is None else link.scope,
    )


@router.post("/auth/login", response_model=MeOut, summary="Log in to the console (sets the session cookie)")
def login(body: LoginIn, request: Request, response: Response, store: StoreDep) -> MeOut:
    user = store.accounts.verify_password(body.username, body.password)
    if user is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "wrong username or password (or the account is disabled): check both, or ask an admin",
        )
    lifetime = dt.timedelta(hours=_settings(request).auth.login_hours)
    token, csrf = store.accounts.open_login(user.id, lifetime)
    set_login_cookies(request, response, token, csrf, lifetime)
    return me_of(Principal(user, "console", csrf))


@router.post("/auth/logout", status_code=204, summary="End this login")
def logout(request: Request, response: Response, store: StoreDep, who: PrincipalDep) -> Response:
    cookie = request.cookies.get(SESSION_COOKIE)
    if cookie:
        store.accounts.close_login(cookie)
    out = Response(status_code=204)
    out.delete_cookie(SESSION_COOKIE, path="/")
    out.delete_cookie(CSRF_COOKIE, path="/")
    return out


@router.get("/auth/me", response_model=MeOut, summary="Who this request is made as")
def me(who: PrincipalDep) -> MeOut:
    return me_of(who)


@router.post("/auth/password", status_code=204, summary="Change your own password (ends your other logins)")
def change_password(body: PasswordIn, request: Request, store: StoreDep, who: PrincipalDep) -> Response:
    assert who.user is not None  # STAFF access
    if store.accounts.verify_password(who.user.username, body.current_password) is None:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "the current password is wrong: nothing was changed")
    store.accounts.update_user(
        who.user.id, password=body.new_password, keep_login=request.cookies.get(SESSION_COOKIE)
    )
    return Response(status_code=204)


# -- API tokens (each account its own) ---------------------------------------------------------
@router.get("/auth/tokens", response_model=list[TokenOut], summary="Your API tokens")
def list_tokens(store: StoreDep, who: PrincipalDep) -> list[TokenOut]:
    assert who.user is not None
    return [TokenOut.of(t) for t in store.accounts.list_tokens(who.user.id)]


@router.post(
    "/auth/tokens", response_model=NewTokenOut, status_code=201, summary="Make an API token for scripts"
)
def create_token(body: TokenIn, store: StoreDep, who: PrincipalDep) -> NewTokenOut:
    assert who.user is not None
    tok, secret = store.accounts.create_token(who.user.id, body.name)
    return NewTokenOut(**TokenOut.of(tok).model_dump(), token=secret)


@router.delete("/auth/tokens/{token_id}", response_model=TokenOut, summary="Revoke one of your API tokens")
def revoke_token(token_id: int, store: StoreDep, who: PrincipalDep) -> TokenOut:
    assert who.user is not None
    return TokenOut.of(store.accounts.revoke_token(who.user.id, token_id))


# -- accounts (admin) ----------------------------------------------------------------------------
@router.get("/users", response_model=list[UserOut], summary="All accounts")
def list_users(store: StoreDep) -> list[UserOut]:
    return [UserOut.of(u) for u in store.accounts.list_users()]


@router.post("/users", response_model=UserOut, status_code=201, summary="Make an account")
def create_user(body: UserIn, store: StoreDep) -> UserOut:
    return UserOut.of(store.accounts.create_user(body.username, body.password, body.role))


@router.patch(
    "/users/{user_id}", response_model=UserOut, summary="Change an account's role, password or state"
)
def update_user(user_id: int, body: UserPatch, store: StoreDep, who: PrincipalDep) -> UserOut:
    assert who.user is not None  # ADMIN access
    return UserOut.of(
        store.accounts.update_user(
            user_id, role=body.role, active=body.active, password=body.password, by=who.user.id
        )
    )


# -- participant links ---------------------------------------------------------------------------
@router.post(
    "/participant-links",
    response_model=LinkOut,
    status_code=201,
    summary="A one-time link that opens the participant's own questionnaire",
)
def create_link(body: LinkIn, request: Request, store: StoreDep, who: PrincipalDep) -> LinkOut:
    assert who.user is not None
    if body.reaching_run_id is not None:
        runs = {r.id: r for r in store.list_reaching_runs(body.study_id, body.participant_id)}
        if body.reaching_run_id not in runs:
            raise HTTPException(
                422, f"reaching run {body.reaching_run_id} is not this participant's in this study"
            )
    minutes = body.minutes if body.minutes is not None else _settings(request).auth.link_minutes
    scope: dict[str, Any] = {
        k: v for k, v in (("reaching_run_id", body.reaching_run_id), ("subroutine", body.subroutine)) if v
    }
    if body.pairs:
        scope["pairs"] = True
    link, secret = store.accounts.create_link(
        who.user.id, body.participant_id, body.study_id, body.purpose, scope, dt.timedelta(minutes=minutes)
    )
    path = f"/p/{secret}"
    return LinkOut(
        id=link.id, url=str(request.base_url).rstrip("/") + path, path=path, expires_at=link.expires_at
    )


# -- the export log -------------------------------------------------------------------------------
@router.get("/exports/log", response_model=ExportLogPage, summary="Who exported what, and when")
def export_log(store: StoreDep, offset: int = 0, limit: int = 100) -> ExportLogPage:
    if offset < 0 or not 1 <= limit <= 500:
        raise HTTPException(422, "offset is 0 or more and limit between 1 and 500")
    items, total = store.accounts.export_log(offset=offset, limit=limit)
    return ExportLogPage(items=[ExportLogOut.of(e) for e in items], total=total, offset=offset, limit=limit)
