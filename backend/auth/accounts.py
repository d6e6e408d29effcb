"""Accounts, roles, console logins, API tokens, participant links and the export log.

Roles (the issue's three, plus the participant's own narrow flow):

* ``admin``: everything, including accounts.
* ``clinician``: runs studies: reads and changes study data, drives the devices, exports.
* ``analyst``: reads study data and exports it; changes nothing.
* ``participant``: not an account. A one-time link opens a login limited to that
  participant's own questionnaire.

Secrets are never stored: passwords as Argon2id hashes (argon2-cffi, the OWASP
recommendation), random tokens (256 bits) as their SHA-256, which needs no slow hash
because a token cannot be guessed from a dictionary.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import re
import secrets
from dataclasses import dataclass
from typing import Any, Literal

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import ForeignKey, String, Text, select
from sqlalchemy.orm import Mapped, Session, mapped_column, sessionmaker

from backend.errors import ConflictError, InputDataError, NotFoundError
from backend.study.audit import add_audit
from backend.study.db import Base, utcnow

Role = Literal["admin", "clinician", "analyst"]
ROLES: tuple[str, ...] = ("admin", "clinician", "analyst")
LinkPurpose = Literal["tlx"]
LINK_PURPOSES: tuple[str, ...] = ("tlx",)
_USERNAME_RE = re.compile(r"^[a-z0-9][a-z0-9_.-]{1,31}$")
MIN_PASSWORD_LEN = 10
_hasher = PasswordHasher()
# Verifying against this when a username is unknown costs the same time as a real check,
# so response times do not tell which usernames exist.
_DUMMY_HASH = _hasher.hash("not a password of anyone")


class UserRow(Base):
    __tablename__ = "users"
    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(32), unique=True)
    role: Mapped[str] = mapped_column(String(16))
    password_hash: Mapped[str] = mapped_column(String(255))
    active: Mapped[bool] = mapped_column(default=True)
    created_at: Mapped[dt.datetime]


class LoginRow(Base):
    """A console login (the session cookie) with its CSRF token; also a participant's link login."""

    __tablename__ = "logins"
    id: Mapped[int] = mapped_column(primary_key=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    csrf_token: Mapped[str] = mapped_column(String(64))
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id"), default=None, index=True)
    # A participant's login: only their own flow (the link's scope).
    link_id: Mapped[int | None] = mapped_column(ForeignKey("participant_links.id"), default=None)
    created_at: Mapped[dt.datetime]
    expires_at: Mapped[dt.datetime]


class ApiTokenRow(Base):
    __tablename__ = "api_tokens"
    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id"), index=True)
    name: Mapped[str] = mapped_column(String(64))
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[dt.datetime]
    last_used_at: Mapped[dt.datetime | None] = mapped_column(default=None)
    revoked_at: Mapped[dt.datetime | None] = mapped_column(default=None)


class ParticipantLinkRow(Base):
    __tablename__ = "participant_links"
    id: Mapped[int] = mapped_column(primary_key=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"))
    purpose: Mapped[str] = mapped_column(String(16))
    # What the flow is about (e.g. {"reaching_run_id": 4}), passed to the participant's page.
    scope_json: Mapped[str] = mapped_column(Text, default="{}")
    created_by: Mapped[int] = mapped_column(ForeignKey("users.id"))
    created_at: Mapped[dt.datetime]
    expires_at: Mapped[dt.datetime]
    used_at: Mapped[dt.datetime | None] = mapped_column(default=None)


class ExportLogRow(Base):
    __tablename__ = "export_log"
    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id"), index=True)
    at: Mapped[dt.datetime]
    what: Mapped[str] = mapped_column(String(16))  # "session" | "study"
    object_id: Mapped[int]
    formats: Mapped[str] = mapped_column(String(64))
    via: Mapped[str] = mapped_column(String(16))  # "console" | "token"


@dataclass(frozen=True)
class User:
    id: int
    username: str
    role: str
    active: bool
    created_at: dt.datetime


@dataclass(frozen=True)
class ParticipantLink:
    id: int
    participant_id: int
    study_id: int
    purpose: str
    scope: dict[str, Any]
    created_at: dt.datetime
    expires_at: dt.datetime
    used_at: dt.datetime | None


@dataclass(frozen=True)
class Principal:
    """Who makes a request: a staff account, or a participant through their link."""

    user: User | None
    via: Literal["console", "token", "link"]
    csrf_token: str | None = None
    link: ParticipantLink | None = None

    @property
    def role(self) -> str:
        return self.user.role if self.user is not None else "participant"

    @property
    def name(self) -> str:
        if self.user is not None:
            return self.user.username
        assert self.link is not None
        return f"participant {self.link.participant_id}"


@dataclass(frozen=True)
class ApiToken:
    id: int
    name: str
    created_at: dt.datetime
    last_used_at: dt.datetime | None
    revoked_at: dt.datetime | None


@dataclass(frozen=True)
class ExportLogEntry:
    id: int
    username: str
    at: dt.datetime
    what: str
    object_id: int
    formats: str
    via: str


def _sha(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def check_password_strength(password: str) -> None:
    if len(password) < MIN_PASSWORD_LEN:
        raise InputDataError(f"a password needs at least {MIN_PASSWORD_LEN} characters")
    if password.strip() != password or not password.strip():
        raise InputDataError("a password must not begin or end with spaces")


class AccountStore:
    """Accounts and their secrets; built by backend.study.store.Store on its engine."""

    def __init__(self, session_factory: sessionmaker[Session]) -> None:
        self._session = session_factory

    # -- users --------------------------------------------------------------------------
    def create_user(self, username: str, password: str, role: str) -> User:
        username = username.strip().lower()
        if not _USERNAME_RE.match(username):
            raise InputDataError(
                "a username is 2-32 characters: lower-case letters, digits, '.', '_' or '-', starting with a letter or digit"
            )
        if role not in ROLES:
            raise InputDataError(f"a role is one of {', '.join(ROLES)}; got {role!r}")
        check_password_strength(password)
        digest = _hasher.hash(password)
        with self._session.begin() as s:
            if s.scalars(select(UserRow).where(UserRow.username == username)).first() is not None:
                raise ConflictError(f"the username {username!r} is taken: choose another")
            row = UserRow(
                username=username, role=role, password_hash=digest, active=True, created_at=utcnow()
            )
            s.add(row)
            s.flush()
            return _user(row)

    def count_users(self) -> int:
        with self._session() as s:
            return len(s.scalars(select(UserRow.id)).all())

    def list_users(self) -> list[User]:
        with self._session() as s:
            return [_user(r) for r in s.scalars(select(UserRow).order_by(UserRow.id))]

    def get_user(self, user_id: int) -> User:
        with self._session() as s:
            return _user(_get_user(s, user_id))

    def update_user(
        self,
        user_id: int,
        *,
        role: str | None = None,
        active: bool | None = None,
        password: str | None = None,
        keep_login: str | None = None,
        by: int | None = None,
    ) -> User:
        """Change an account. Disabling it or setting its password ends its logins (all but
        ``keep_login``, the cookie token of the login that changes its own password).

        ``by`` is the admin making the change: nobody disables or demotes themselves (another
        admin does it), and the last active admin is never disabled or demoted, so someone
        can always manage the accounts."""
        if role is not None and role not in ROLES:
            raise InputDataError(f"a role is one of {', '.join(ROLES)}; got {role!r}")
        if password is not None:
            check_password_strength(password)
        with self._session.begin() as s:
            row = _get_user(s, user_id)
            if by == user_id and active is False:
                raise ConflictError(
                    "you cannot disable your own account: ask another admin to do it"
                )
            if by == user_id and role not in (None, row.role):
                raise ConflictError(
                    "you cannot change your own role: ask another admin to do it"
                )
            if (role not in (None, "admin") or active is False) and row.role == "admin" and row.active:
                # Locked, so two admins disabling each other at once cannot both succeed (PostgreSQL).
                admins = s.scalars(
                    select(UserRow.id).where(UserRow.role == "admin", UserRow.active).with_for_update()
                ).all()
                if not set(admins) - {user_id}:
                    raise ConflictError("this is the last active admin: make another admin first")
            if by is not None:  # an admin's change: into the audit trail with it
                if role is not None and role != row.role:
                    add_audit(s, by, "user.role", "user", row.id, f"{row.username}: {row.role} -> {role}")
                if active is not None and active != row.active:
                    add_audit(s, by, "user.enable" if active else "user.disable", "user", row.id, row.username)
                if password is not None and by != user_id:
                    add_audit(s, by, "user.password_reset", "user", row.id, row.username)
            if role is not None:
                row.role = role
            if active is not None:
                row.active = active
            if password is not None:
                row.password_hash = _hasher.hash(password)
            if active is False or password is not None:
                # Logging out everywhere: a disabled account or a changed password ends its logins.
                kept = None if keep_login is None or active is False else _sha(keep_login)
                for login in s.scalars(select(LoginRow).where(LoginRow.user_id == user_id)):
                    if login.token_sha256 != kept:
                        s.delete(login)
            if active is False:
                for tok in s.scalars(
                    select(ApiTokenRow).where(
                        ApiTokenRow.user_id == user_id, ApiTokenRow.revoked_at.is_(None)
                    )
                ):
                    tok.revoked_at = utcnow()
            return _user(row)

    def verify_password(self, username: str, password: str) -> User | None:
        """The active user with this password, else None (in about constant time)."""
        with self._session.begin() as s:
            row = s.scalars(select(UserRow).where(UserRow.username == username.strip().lower())).first()
            try:
                _hasher.verify(row.password_hash if row is not None else _DUMMY_HASH, password)
            except (VerificationError, InvalidHashError):
                return None
            if row is None or not row.active:
                return None
            if _hasher.check_needs_rehash(row.password_hash):
                row.password_hash = _hasher.hash(password)
            return _user(row)

    # -- console logins -----------------------------------------------------------------
    def open_login(
        self, user_id: int | None, lifetime: dt.timedelta, link_id: int | None = None
    ) -> tuple[str, str]:
        """A new login: (cookie token, CSRF token). Expired logins are swept on the way."""
        token, csrf = secrets.token_urlsafe(32), secrets.token_urlsafe(32)
        now = utcnow()
        with self._session.begin() as s:
            for old in s.scalars(select(LoginRow).where(LoginRow.expires_at < now)):
                s.delete(old)
            s.add(
                LoginRow(
                    token_sha256=_sha(token),
                    csrf_token=csrf,
                    user_id=user_id,
                    link_id=link_id,
                    created_at=now,
                    expires_at=now + lifetime,
                )
            )
        return token, csrf

    def login(self, token: str) -> Principal | None:
        with self._session() as s:
            row = s.scalars(select(LoginRow).where(LoginRow.token_sha256 == _sha(token))).first()
            if row is None or row.expires_at <= utcnow():
                return None
            if row.user_id is not None:
                user = s.get(UserRow, row.user_id)
                if user is None or not user.active:
                    return None
                return Principal(_user(user), "console", row.csrf_token)
            link = s.get(ParticipantLinkRow, row.link_id) if row.link_id is not None else None
            if link is None:
                return None
            return Principal(None, "link", row.csrf_token, _link(link))

    def close_login(self, token: str) -> None:
        with self._session.begin() as s:
            row = s.scalars(select(LoginRow).where(LoginRow.token_sha256 == _sha(token))).first()
            if row is not None:
                s.delete(row)

    # -- API tokens ----------------------------------------------------------------------
    def create_token(self, user_id: int, name: str) -> tuple[ApiToken, str]:
        """A new token for scripts; the secret is returned once and never again."""
        name = name.strip()
        if not name or len(name) > 64:
            raise InputDataError(
                "a token needs a name of 1-64 characters (what it is for, e.g. 'R analysis')"
            )
        secret = "vgt_" + secrets.token_urlsafe(32)
        with self._session.begin() as s:
            if not _get_user(s, user_id).active:
                raise ConflictError("a disabled account cannot have tokens")
            row = ApiTokenRow(user_id=user_id, name=name, token_sha256=_sha(secret), created_at=utcnow())
            s.add(row)
            s.flush()
            return _token(row), secret

    def list_tokens(self, user_id: int) -> list[ApiToken]:
        with self._session() as s:
            q = select(ApiTokenRow).where(ApiTokenRow.user_id == user_id).order_by(ApiTokenRow.id)
            return [_token(r) for r in s.scalars(q)]

    def revoke_token(self, user_id: int, token_id: int) -> ApiToken:
        with self._session.begin() as s:
            row = s.get(ApiTokenRow, token_id)
            if row is None or row.user_id != user_id:
                raise NotFoundError(f"you have no token {token_id}")
            if row.revoked_at is None:
                row.revoked_at = utcnow()
            return _token(row)

    def token_principal(self, secret: str) -> Principal | None:
        with self._session.begin() as s:
            row = s.scalars(select(ApiTokenRow).where(ApiTokenRow.token_sha256 == _sha(secret))).first()
            if row is None or row.revoked_at is not None:
                return None
            user = s.get(UserRow, row.user_id)
            if user is None or not user.active:
                return None
            row.last_used_at = utcnow()
            return Principal(_user(user), "token")

    # -- participant links ----------------------------------------------------------------
    def create_link(
        self,
        created_by: int,
        participant_id: int,
        study_id: int,
        purpose: str,
        scope: dict[str, Any],
        lifetime: dt.timedelta,
    ) -> tuple[ParticipantLink, str]:
        from backend.study.store import _ParticipantRow, _StudyRow

        if purpose not in LINK_PURPOSES:
            raise InputDataError(
                f"a participant link is for one of {', '.join(LINK_PURPOSES)}; got {purpose!r}"
            )
        if not dt.timedelta(minutes=1) <= lifetime <= dt.timedelta(days=7):
            raise InputDataError("a participant link lasts between 1 minute and 7 days")
        secret = secrets.token_urlsafe(32)
        now = utcnow()
        with self._session.begin() as s:
            if s.get(_ParticipantRow, participant_id) is None:
                raise NotFoundError(f"participant {participant_id} does not exist")
            if s.get(_StudyRow, study_id) is None:
                raise NotFoundError(f"study {study_id} does not exist")
            row = ParticipantLinkRow(
                token_sha256=_sha(secret),
                participant_id=participant_id,
                study_id=study_id,
                purpose=purpose,
                scope_json=json.dumps(scope),
                created_by=created_by,
                created_at=now,
                expires_at=now + lifetime,
            )
            s.add(row)
            s.flush()
            return _link(row), secret

    def redeem_link(self, secret: str) -> ParticipantLink:
        """Use a link once: it is spent even if the page is never finished (a new link is one click)."""
        with self._session.begin() as s:
            row = s.scalars(
                select(ParticipantLinkRow).where(ParticipantLinkRow.token_sha256 == _sha(secret))
            ).first()
            if row is None:
                raise NotFoundError("this link is not valid: ask the study team for a new one")
            if row.used_at is not None:
                raise ConflictError("this link has already been used: ask the study team for a new one")
            if row.expires_at <= utcnow():
                raise ConflictError("this link has expired: ask the study team for a new one")
            row.used_at = utcnow()
            return _link(row)

    # -- the export log -------------------------------------------------------------------
    def log_export(self, user_id: int, what: str, object_id: int, formats: str, via: str) -> None:
        with self._session.begin() as s:
            s.add(
                ExportLogRow(
                    user_id=user_id, at=utcnow(), what=what, object_id=object_id, formats=formats, via=via
                )
            )

    def export_log(self, *, offset: int = 0, limit: int = 100) -> tuple[list[ExportLogEntry], int]:
        with self._session() as s:
            total = len(s.scalars(select(ExportLogRow.id)).all())
            rows = s.execute(
                select(ExportLogRow, UserRow.username)
                .join(UserRow, UserRow.id == ExportLogRow.user_id)
                .order_by(ExportLogRow.id.desc())
                .offset(offset)
                .limit(limit)
            ).all()
            return [
                ExportLogEntry(r.id, name, r.at, r.what, r.object_id, r.formats, r.via) for r, name in rows
            ], total


def _get_user(s: Session, user_id: int) -> UserRow:
    row = s.get(UserRow, user_id)
    if row is None:
        raise NotFoundError(f"user {user_id} does not exist")
    return row


def _user(r: UserRow) -> User:
    return User(r.id, r.username, r.role, r.active, r.created_at)


def _token(r: ApiTokenRow) -> ApiToken:
    return ApiToken(r.id, r.name, r.created_at, r.last_used_at, r.revoked_at)


def _link(r: ParticipantLinkRow) -> ParticipantLink:
    return ParticipantLink(
        r.id,
        r.participant_id,
        r.study_id,
        r.purpose,
        json.loads(r.scope_json),
        r.created_at,
        r.expires_at,
        r.used_at,
    )
