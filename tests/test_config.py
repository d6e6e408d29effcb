"""Settings: one reference, sources in order (command line > environment > file > default),
clear refusals of bad values, and ``vergence config show`` naming where each value came from."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

from backend.cli import main, version_text
from backend.config import (
    ConfigError,
    Settings,
    load_settings,
    setting_rows,
    settings_reference,
    show_rows,
)
from backend.study.db import schema_head

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(autouse=True)
def _clean(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """No settings of the developer's own: an empty working directory, no VERGENCE_ variables."""
    import os

    for name in list(os.environ):
        if name.upper().startswith("VERGENCE_"):
            monkeypatch.delenv(name)
    monkeypatch.chdir(tmp_path)


def test_the_readme_lists_every_setting() -> None:
    text = README.read_text()
    m = re.search(r"<!-- settings:begin.*?-->\n(.*?)<!-- settings:end -->", text, re.S)
    assert m, "README.md has no settings table between <!-- settings:begin --> and <!-- settings:end -->"
    assert m.group(1) == settings_reference(), "the README's settings table is stale: paste `vergence config doc`"
    for row in setting_rows():
        assert row.description, f"{row.key} has no description"


def test_sources_in_order(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "vergence.toml").write_text(
        "[control]\nmax_speed_cm_s = 7.5\nmax_gaze_sd_cm = 2.0\n[server]\nport = 9001\n"
    )
    monkeypatch.setenv("VERGENCE_CONTROL__MAX_GAZE_SD_CM", "1.5")
    s = load_settings()
    assert s.control.max_speed_cm_s == 7.5  # file
    assert s.control.max_gaze_sd_cm == 1.5  # environment over file
    assert s.server.port == 9001
    assert s.sim.time_scale == 1.0  # default
    assert Settings(server={"port": 9100}).server.port == 9100  # code (the command line) over both
    sources = {k: src for k, _, src in show_rows(s)}
    assert sources["control.max_speed_cm_s"] == "file vergence.toml"
    assert sources["control.max_gaze_sd_cm"] == "env VERGENCE_CONTROL__MAX_GAZE_SD_CM"
    assert sources["sim.time_scale"] == "default"


def test_named_settings_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "site" / "clinic.toml"
    f.parent.mkdir()
    f.write_text('backend = "hardware"\n[sim]\ntime_scale = 3\n')
    (tmp_path / "vergence.toml").write_text("[sim]\ntime_scale = 9\n")  # not read: the named one wins
    monkeypatch.setenv("VERGENCE_CONFIG_FILE", str(f))
    s = load_settings()
    assert (s.backend, s.sim.time_scale) == ("hardware", 3.0)
    monkeypatch.setenv("VERGENCE_CONFIG_FILE", str(tmp_path / "missing.toml"))
    with pytest.raises(ConfigError, match=r"missing\.toml names no file"):
        load_settings()


@pytest.mark.parametrize(
    ("toml", "env", "match"),
    [
        ("[control]\nmax_sped_cm_s = 5\n", {}, r"file vergence\.toml: 'control\.max_sped_cm_s' is not a setting"),
        ("speed = 5\n", {}, r"'speed' is not a setting"),
        ("[control]\nmax_speed_cm_s = 50\n", {}, r"file vergence\.toml: control\.max_speed_cm_s = 50: .*less than or equal to 30"),
        ("", {"VERGENCE_SIM__TIME_SCALE": "-1"}, r"env VERGENCE_SIM__TIME_SCALE: sim\.time_scale = '-1': .*greater than 0"),
        ("", {"VERGENCE_BACKEND": "robot"}, r"env VERGENCE_BACKEND: backend = 'robot': .*'sim' or 'hardware'"),
        ("[control\nmax_speed_cm_s = 5\n", {}, r"not valid TOML.*line 1"),
    ],
)
def test_bad_settings_are_refused_with_their_source(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, toml: str, env: dict[str, str], match: str
) -> None:
    if toml:
        (tmp_path / "vergence.toml").write_text(toml)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    with pytest.raises(ConfigError, match=match):
        load_settings()


def test_show_masks_secrets(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("VERGENCE_AUTH__ADMIN_PASSWORD", "correct-horse")
    monkeypatch.setenv("VERGENCE_DATABASE_URL", "postgresql+psycopg://lab:s3cr3t-pw@db.example/vergence")
    assert main(["config", "show"]) == 0
    out = capsys.readouterr().out
    assert "correct-horse" not in out and "s3cr3t-pw" not in out
    assert re.search(r"auth\.admin_password\s+\*{8}\s+env VERGENCE_AUTH__ADMIN_PASSWORD", out), out
    assert "postgresql+psycopg://lab:********@db.example/vergence" in out
    assert main(["config", "show", "--json"]) == 0
    shown = {r["key"]: r for r in json.loads(capsys.readouterr().out)["settings"]}
    assert shown["database_url"]["source"] == "env VERGENCE_DATABASE_URL"
    assert len(shown) == len(setting_rows())


def test_config_flag_and_bad_settings_on_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("VERGENCE_CONFIG_FILE", raising=False)
    f = tmp_path / "other.toml"
    f.write_text("[control]\nmax_speed_cm_s = 99\n")
    assert main(["--config", str(f), "config", "show"]) == 2
    err = capsys.readouterr().err
    assert "other.toml: control.max_speed_cm_s = 99" in err and "Traceback" not in err
    assert "VERGENCE_CONFIG_FILE" not in os.environ  # --config is for that one command only


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.strip() == version_text()
    assert re.match(r"vergence \d+\.\d+", out), out
    assert f"database schema revision {schema_head()}" in out
    assert re.fullmatch(r"\d{4}", schema_head())


@pytest.mark.slow  # starts the console and both 3-D views
def test_serve_options_for_the_3d_views(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The 3-D views' ports are `vergence serve` options, and they reach the views it starts."""
    import socket

    from fastapi.testclient import TestClient

    from backend.app import create_app
    from backend.cli import build_parser, serve_settings

    with pytest.raises(SystemExit) as exc:
        main(["serve", "--help"])
    assert exc.value.code == 0
    usage = capsys.readouterr().out
    assert "--viser-port" in usage and "--eye-viser-port" in usage, usage

    # A flag left out keeps the environment's value; one given wins over it.
    monkeypatch.setenv("VERGENCE_SERVER__PORT", "9005")
    monkeypatch.setenv("VERGENCE_SERVER__EYE_VISER_PORT", "9007")
    s = serve_settings(build_parser().parse_args(["serve"]))
    assert (s.server.port, s.server.viser_port, s.server.eye_viser_port) == (9005, 8080, 9007)

    ports = []
    for _ in range(2):
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            ports.append(sock.getsockname()[1])
    args = build_parser().parse_args(
        ["serve", "--data-dir", str(tmp_path / "data"), "--viser-port", str(ports[0]), "--eye-viser-port", str(ports[1])]
    )
    s = serve_settings(args)
    assert (s.server.viser_port, s.server.eye_viser_port) == tuple(ports)
    s.sim.arm_model = "builtin"
    with TestClient(create_app(s, start_threads=False)) as client:
        assert (client.app.state.viser_port, client.app.state.eye_viser_port) == tuple(ports)  # type: ignore[attr-defined]
        for port in ports:  # the views themselves answer there
            with socket.create_connection(("127.0.0.1", port), timeout=10):
                pass

    with pytest.raises(SystemExit):
        main(["serve", "--viser-port", "99999"])
    assert "give a whole number 0-65535" in capsys.readouterr().err
