"""The first account: a fresh database gets one admin, so that someone can log in at all."""

from __future__ import annotations

import logging
import os
import secrets

from backend.config import Settings
from backend.study.store import Store

log = logging.getLogger(__name__)
FIRST_ADMIN = "admin"
PASSWORD_FILE = "initial-admin-password.txt"


def ensure_first_admin(store: Store, settings: Settings) -> None:
    """With no account yet: make ``admin`` with the configured password, else a random one
    written (readable by this user only) to ``<data_dir>/initial-admin-password.txt``."""
    if store.accounts.count_users():
        return
    configured = settings.auth.admin_password
    password = configured.get_secret_value() if configured is not None else secrets.token_urlsafe(12)
    store.accounts.create_user(FIRST_ADMIN, password, "admin")
    if configured is not None:
        log.warning("made the first account: %r, with the configured password", FIRST_ADMIN)
        return
    path = settings.data_dir / PASSWORD_FILE
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(f"username: {FIRST_ADMIN}\npassword: {password}\n")
    log.warning(
        "made the first account %r; its password is in %s: log in, then change it (and delete the file)",
        FIRST_ADMIN,
        path.resolve(),
    )
