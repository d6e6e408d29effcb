"""``vergence users``: accounts from the command line, for the machine's administrator
(e.g. when the only admin's password is lost). It opens the same database as the console."""

from __future__ import annotations

import argparse
import getpass
import sys
from typing import Any

from backend.errors import VergenceError


def _store(args: argparse.Namespace) -> Any:
    from pathlib import Path

    from backend.config import load_settings
    from backend.study.store import Store

    settings = load_settings()
    if args.data_dir:
        settings.data_dir = Path(args.data_dir)
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    return Store(settings.resolved_database_url)


def _password(args: argparse.Namespace) -> str:
    if args.password_stdin:
        return sys.stdin.readline().rstrip("\n")
    first = getpass.getpass("New password: ")
    if getpass.getpass("Again: ") != first:
        raise VergenceError("the two passwords differ: nothing was changed")
    return first


def _list(args: argparse.Namespace) -> int:
    for u in _store(args).accounts.list_users():
        print(f"{u.id:4d}  {u.username:32s}  {u.role:10s}  {'active' if u.active else 'disabled'}")
    return 0


def _add(args: argparse.Namespace) -> int:
    user = _store(args).accounts.create_user(args.username, _password(args), args.role)
    print(f"made {user.role} {user.username!r}")
    return 0


def _set_password(args: argparse.Namespace) -> int:
    store = _store(args)
    match = [u for u in store.accounts.list_users() if u.username == args.username.strip().lower()]
    if not match:
        raise VergenceError(f"there is no account {args.username!r}: `vergence users list` shows them")
    store.accounts.update_user(match[0].id, password=_password(args), active=True)
    print(
        f"the password of {match[0].username!r} is changed and the account is active; its logins have ended"
    )
    return 0


def _run(func: Any) -> Any:
    def wrapped(args: argparse.Namespace) -> int:
        try:
            result: int = func(args)
            return result
        except VergenceError as exc:
            print(f"vergence users: {exc}", file=sys.stderr)
            return 2

    return wrapped


def register(sub: Any) -> None:
    users = sub.add_parser("users", help="list, add or reset accounts of the console")
    users.add_argument("--data-dir", default=None, help="where the database lives (default ./data)")
    verbs = users.add_subparsers(dest="verb", required=True)
    verbs.add_parser("list", help="all accounts").set_defaults(func=_run(_list))
    add = verbs.add_parser("add", help="make an account")
    add.add_argument("username")
    add.add_argument("--role", choices=["admin", "clinician", "analyst"], required=True)
    add.add_argument("--password-stdin", action="store_true", help="read the password from standard input")
    add.set_defaults(func=_run(_add))
    reset = verbs.add_parser("set-password", help="set an account's password (and enable it)")
    reset.add_argument("username")
    reset.add_argument("--password-stdin", action="store_true", help="read the password from standard input")
    reset.set_defaults(func=_run(_set_password))
