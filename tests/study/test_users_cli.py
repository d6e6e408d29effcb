"""``vergence users`` on a real data directory: add, list, reset a lost password."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from backend.cli import main
from backend.study.store import Store


def _run(monkeypatch: pytest.MonkeyPatch, data: Path, *argv: str, stdin: str = "") -> int:
    monkeypatch.setattr("sys.stdin", io.StringIO(stdin))
    return main(["users", "--data-dir", str(data), *argv])


def test_add_list_and_reset(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        _run(
            monkeypatch,
            tmp_path,
            "add",
            "Ana",
            "--role",
            "clinician",
            "--password-stdin",
            stdin="a long password 1\n",
        )
        == 0
    )
    assert _run(monkeypatch, tmp_path, "list") == 0
    assert "ana" in capsys.readouterr().out
    store = Store(f"sqlite:///{tmp_path / 'vergence.sqlite3'}")
    assert store.accounts.verify_password("ana", "a long password 1") is not None
    assert (
        _run(monkeypatch, tmp_path, "set-password", "ana", "--password-stdin", stdin="another long one 2\n")
        == 0
    )
    assert store.accounts.verify_password("ana", "a long password 1") is None
    assert store.accounts.verify_password("ana", "another long one 2") is not None
    assert (
        _run(monkeypatch, tmp_path, "set-password", "bo", "--password-stdin", stdin="whatever long 3\n") == 2
    )
    assert "no account 'bo'" in capsys.readouterr().err
    assert (
        _run(monkeypatch, tmp_path, "add", "cy", "--role", "analyst", "--password-stdin", stdin="short\n")
        == 2
    )
    assert "at least" in capsys.readouterr().err
