"""The wheel, built from the sdist and installed with the locked dependencies into a clean venv
outside the checkout, serves the console and runs the offline tools.

Everything the console needs at run time must be inside the wheel: templates, static files,
the Alembic migrations, the MJCF models. The venv's commands run in a directory of their own,
with nothing of the checkout on ``sys.path``, so a file the wheel lacks fails here.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest

from backend.calibration import cli as calibration_cli
from backend.study.db import schema_head
from hardware import catalogue
from tests.browser.conftest import free_port
from tests.calibration.synth import write_input_csv, write_train_csv

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]


def _uv() -> str:
    found = shutil.which("uv") or str(REPO / ".tools" / "bin" / "uv")
    if not Path(found).exists():
        pytest.fail("uv is not installed: run `make setup` (it installs the pinned uv into .tools/)")
    return found


def _run(*cmd: str | Path, cwd: Path, env: dict[str, str] | None = None, timeout: float = 600) -> str:
    r = subprocess.run(
        [str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False
    )
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}"
    return r.stdout


@dataclass(frozen=True)
class Installed:
    wheel: Path
    sdist: Path
    bin: Path
    home: Path  # an empty working directory outside the checkout
    env: dict[str, str]

    def vergence(self, *args: str | Path, timeout: float = 300) -> str:
        return _run(self.bin / "vergence", *args, cwd=self.home, env=self.env, timeout=timeout)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    root = tmp_path_factory.mktemp("wheel")
    dist = root / "dist"
    # `python -m build` makes the sdist, then the wheel from the unpacked sdist: a file missing
    # from the sdist is missing from the wheel too. Without isolation: the build tools are locked.
    _run(sys.executable, "-m", "build", "--no-isolation", "--outdir", dist, REPO, cwd=root)
    wheels, sdists = sorted(dist.glob("vergence-*.whl")), sorted(dist.glob("vergence-*.tar.gz"))
    assert len(wheels) == 1 and len(sdists) == 1, sorted(p.name for p in dist.iterdir())

    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("VERGENCE_", "VIRTUAL_ENV", "PYTHON", "UV_PROJECT"))
    }
    env["UV_PYTHON_DOWNLOADS"] = "never"
    venv = root / "venv"
    uv = _uv()
    base_python = getattr(sys, "_base_executable", sys.executable)
    _run(uv, "venv", "--python", base_python, venv, cwd=root, env=env)
    python = venv / "bin" / "python"
    # The locked dependencies of the wheel (no extras), with their hashes, then the wheel alone.
    requirements = root / "requirements.txt"
    _run(
        uv, "export", "--frozen", "--no-emit-project", "--no-dev", "--format", "requirements-txt",
        "--output-file", requirements, cwd=REPO, env=env,
    )  # fmt: skip
    _run(uv, "pip", "install", "--python", python, "--require-hashes", "-r", requirements, cwd=root, env=env)
    _run(uv, "pip", "install", "--python", python, "--no-deps", wheels[0], cwd=root, env=env)
    _run(uv, "pip", "check", "--python", python, cwd=root, env=env)

    home = root / "home"
    home.mkdir()
    env = {**env, "PATH": f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}", "VIRTUAL_ENV": str(venv)}
    return Installed(wheels[0], sdists[0], venv / "bin", home, env)


def test_imports_come_from_the_venv_not_the_checkout(installed: Installed) -> None:
    out = _run(
        installed.bin / "python", "-c",
        "import backend, frontend, hardware, sim; print(backend.__file__); print(frontend.__file__)",
        cwd=installed.home, env=installed.env,
    )  # fmt: skip
    for line in out.splitlines():
        assert "site-packages" in line and str(REPO) not in line, line


def test_version_names_the_wheel_and_the_schema_revision(installed: Installed) -> None:
    out = installed.vergence("--version")
    wheel_version = installed.wheel.name.split("-")[1]
    assert re.search(rf"^vergence {re.escape(wheel_version)}$", out, re.M), out
    assert f"database schema revision {schema_head()}" in out
    assert installed.sdist.name == f"vergence-{wheel_version}.tar.gz"


def test_devices_lists_every_driver(installed: Installed) -> None:
    report = json.loads(installed.vergence("devices", "--json", "--data-dir", installed.home / "data"))
    keys = {d["key"] for role in report["roles"] for d in role["drivers"]}
    assert keys == {spec.key for spec in catalogue.DRIVERS}


def test_config_show_names_each_source(installed: Installed) -> None:
    (installed.home / "vergence.toml").write_text("[control]\nmax_speed_cm_s = 7.5\n")
    try:
        env = {**installed.env, "VERGENCE_SERVER__PORT": "8123", "VERGENCE_AUTH__ADMIN_PASSWORD": "hunter2-secret"}
        out = _run(installed.bin / "vergence", "config", "show", "--json", cwd=installed.home, env=env)
    finally:
        (installed.home / "vergence.toml").unlink()
    shown = {row["key"]: row for row in json.loads(out)["settings"]}
    assert shown["control.max_speed_cm_s"]["value"] == "7.5"
    assert shown["control.max_speed_cm_s"]["source"] == "file vergence.toml"
    assert shown["server.port"]["source"] == "env VERGENCE_SERVER__PORT"
    assert shown["auth.admin_password"]["value"] == "********" and "hunter2" not in out
    assert shown["sim.time_scale"]["source"] == "default"


def test_calibration_round_trip_matches_the_checkout(installed: Installed, rows, validation) -> None:  # type: ignore[no-untyped-def]
    rec, _ = validation
    d = installed.home / "calibration"
    d.mkdir()
    write_train_csv(d / "train.csv", rows)
    write_input_csv(d / "input.csv", rec.t_s, rec.left_xy_px, rec.right_xy_px)
    installed.vergence("calibration", "fit", d / "train.csv", "--method", "gp", "--out", d / "wheel.model")
    installed.vergence("calibration", "predict", d / "wheel.model", d / "input.csv", "--out", d / "wheel.csv")

    # The same fit and prediction by the checkout's code: the same numbers.
    calibration_cli.run_fit(str(d / "train.csv"), str(d / "here.model"), "gp", quiet=True)
    calibration_cli.run_predict(str(d / "here.model"), str(d / "input.csv"), str(d / "here.csv"), quiet=True)

    def table(p: Path) -> np.ndarray:
        with open(p, newline="") as fh:
            body = list(csv.reader(fh))[1:]
        return np.array([[float(c) if c else np.nan for c in r] for r in body])

    wheel, here = table(d / "wheel.csv"), table(d / "here.csv")
    assert wheel.shape == (len(rec.t_s), 7)
    np.testing.assert_allclose(wheel, here, rtol=1e-6, atol=1e-6)
    ok = np.all(np.isfinite(wheel[:, 1:4]), axis=1)
    err_cm = np.linalg.norm(wheel[ok, 1:4] - rec.gaze_target_cm[ok], axis=1)
    assert ok.mean() > 0.8 and np.median(err_cm) < 2.0, (ok.mean(), np.median(err_cm))


@pytest.fixture()
def served(installed: Installed) -> Iterator[str]:
    port, viser_port, eye_port = free_port(), free_port(), free_port()
    env = {
        **installed.env,
        "VERGENCE_AUTH__ADMIN_PASSWORD": "wheel-smoke-test-pw",
        "VERGENCE_SERVER__VISER_PORT": str(viser_port),
        "VERGENCE_SERVER__EYE_VISER_PORT": str(eye_port),
        "VERGENCE_SIM__ARM_MODEL": "builtin",  # our own MJCF, which must be inside the wheel
    }
    log = installed.home / "serve.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [installed.bin / "vergence", "serve", "--port", str(port), "--data-dir", installed.home / "data"],
            cwd=installed.home, env=env, stdout=out, stderr=subprocess.STDOUT,
        )  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            assert proc.poll() is None, f"vergence serve exited {proc.returncode}:\n{log.read_text()}"
            try:
                if httpx.get(f"{base}/api/v1/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, f"vergence serve did not answer in 120 s:\n{log.read_text()}"
            time.sleep(0.3)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_the_wheel_serves_the_console(served: str) -> None:
    with httpx.Client(base_url=served, timeout=30) as client:
        login_page = client.get("/login")
        assert login_page.status_code == 200 and "<form" in login_page.text  # templates
        css = client.get("/static/style.css")
        assert css.status_code == 200 and len(css.text) > 1000  # static files
        r = client.post("/api/v1/auth/login", json={"username": "admin", "password": "wheel-smoke-test-pw"})
        assert r.status_code == 200, r.text  # the database, made by the packaged migrations
        index = client.get("/")
        assert index.status_code == 200 and "Vergence" in index.text
        deadline = time.monotonic() + 60
        while True:  # the simulated rig, on the packaged MJCF model, comes up
            devices = client.get("/api/v1/devices").json()
            if devices and all(d["health"] == "ok" for d in devices):
                break
            assert time.monotonic() < deadline, devices
            time.sleep(0.5)
