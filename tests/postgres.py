"""A real PostgreSQL server for the tests, and a fresh database on it per test.

``VERGENCE_TEST_POSTGRES_URL`` set (a role that may CREATE DATABASE): that server is used.
Otherwise a throwaway cluster is made once per test session in a temporary directory (initdb +
pg_ctl from the Debian packages' ``/usr/lib/postgresql/<version>/bin``, or from PATH), listening
only on a unix socket in that directory, with durability off (fast; nothing there outlives the
session); it is stopped and removed at the end. As root the server runs as the ``postgres``
user (PostgreSQL refuses to run as root).

Binaries missing: the PostgreSQL cases skip with the reason, unless ``VERGENCE_REQUIRE_POSTGRES=1``
(CI), then they fail. A server that is there but does not start is always a failure.
"""

from __future__ import annotations

import atexit
import os
import pwd
import re
import shlex
import shutil
import subprocess
import tempfile
import uuid
from pathlib import Path
from typing import NoReturn

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import URL, make_url

URL_ENV = "VERGENCE_TEST_POSTGRES_URL"
REQUIRE_ENV = "VERGENCE_REQUIRE_POSTGRES"
_DRIVER = "postgresql+psycopg"
_PORT = 5432  # only names the socket file in the private directory: never collides


class PostgresUnavailable(Exception):
    """No PostgreSQL binaries here (skips the PostgreSQL cases, or fails them when required)."""


def required() -> bool:
    return os.environ.get(REQUIRE_ENV, "") == "1"


def skip_or_fail(reason: str) -> NoReturn:
    if required():
        pytest.fail(f"{reason}; {REQUIRE_ENV}=1 requires the PostgreSQL cases to run", pytrace=False)
    pytest.skip(f"{reason} (install PostgreSQL, or set {URL_ENV})")


def find_bindir() -> Path | None:
    """The newest PostgreSQL server binaries: Debian's /usr/lib/postgresql/*/bin, then PATH."""

    def version(p: Path) -> tuple[int, ...]:
        return tuple(int(x) for x in re.findall(r"\d+", p.parent.name)) or (0,)

    candidates = sorted(Path("/usr/lib/postgresql").glob("*/bin"), key=version, reverse=True)
    on_path = shutil.which("pg_ctl")
    if on_path:
        candidates.append(Path(on_path).resolve().parent)
    candidates.append(Path("/usr/local/pgsql/bin"))
    for d in candidates:
        if all(os.access(d / exe, os.X_OK) for exe in ("initdb", "pg_ctl", "postgres")):
            return d
    return None


class PostgresServer:
    """A server reachable through ``admin_url``, handing out one fresh database per test."""

    def __init__(self, admin_url: URL, cluster: _Cluster | None = None) -> None:
        self.admin_url = admin_url
        self._cluster = cluster
        self._admin = create_engine(admin_url, isolation_level="AUTOCOMMIT")

    def create_database(self) -> tuple[str, str]:
        """A new empty database: (its URL with the password, its name)."""
        name = f"vergence_test_{uuid.uuid4().hex[:12]}"
        with self._admin.connect() as c:
            c.exec_driver_sql(f'CREATE DATABASE "{name}"')
        return self.admin_url.set(database=name).render_as_string(hide_password=False), name

    def drop_database(self, name: str) -> None:
        with self._admin.connect() as c:
            # Stores a test did not close still hold connections: end them first.
            c.execute(
                text(
                    "SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :n AND pid <> pg_backend_pid()"
                ),
                {"n": name},
            )
            c.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}"')

    def stop(self) -> None:
        self._admin.dispose()
        if self._cluster is not None:
            self._cluster.stop()
            self._cluster = None


def start_server() -> PostgresServer:
    """The server of VERGENCE_TEST_POSTGRES_URL, else a throwaway local cluster."""
    given = os.environ.get(URL_ENV, "").strip()
    if given:
        url = make_url(given)
        if url.drivername in ("postgresql", "postgres"):
            url = url.set(drivername=_DRIVER)
        server = PostgresServer(url)
        try:
            with server._admin.connect() as c:
                c.exec_driver_sql("SELECT 1")
        except Exception as exc:
            server.stop()
            raise RuntimeError(f"{URL_ENV}={url.render_as_string()} does not answer: {exc}") from exc
        return server
    bindir = find_bindir()
    if bindir is None:
        raise PostgresUnavailable(
            "no PostgreSQL server binaries (initdb, pg_ctl) in /usr/lib/postgresql/*/bin or PATH"
        )
    cluster = _Cluster(bindir)
    try:
        cluster.start()
    except BaseException:
        cluster.stop()
        raise
    return PostgresServer(cluster.admin_url(), cluster)


class _Cluster:
    def __init__(self, bindir: Path) -> None:
        self.bindir = bindir
        self._as_postgres = os.geteuid() == 0
        self.dir: Path | None = None
        self._running = False

    def admin_url(self) -> URL:
        assert self.dir is not None
        return URL.create(
            _DRIVER,
            username="postgres",
            database="postgres",
            query={"host": str(self.dir), "port": str(_PORT)},
        )

    def _run(self, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
        cmd = list(args)
        if self._as_postgres:
            cmd = ["runuser", "-u", "postgres", "--", *cmd]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)

    def start(self) -> None:
        owner = None
        if self._as_postgres:
            try:
                owner = pwd.getpwnam("postgres")
            except KeyError:
                raise PostgresUnavailable(
                    "running as root and there is no 'postgres' user to run the server as"
                ) from None
            if shutil.which("runuser") is None:
                raise PostgresUnavailable("running as root and runuser (util-linux) is missing")
        self.dir = Path(tempfile.mkdtemp(prefix="vergence-pg-", dir=self._base_dir()))
        atexit.register(self.stop)
        if owner is not None:
            os.chown(self.dir, owner.pw_uid, owner.pw_gid)
        data, log = self.dir / "data", self.dir / "server.log"
        init = self._run(
            str(self.bindir / "initdb"), "-D", str(data), "-U", "postgres", "-A", "trust",
            "-E", "UTF8", "--no-locale", "--no-sync",
        )  # fmt: skip
        if init.returncode != 0:
            raise RuntimeError(f"initdb failed ({self.bindir}):\n{init.stdout}{init.stderr}")
        options = " ".join(
            shlex.quote(o)
            for o in (
                "-k", str(self.dir), "-p", str(_PORT), "-c", "listen_addresses=",
                "-c", "fsync=off", "-c", "synchronous_commit=off", "-c", "full_page_writes=off",
            )
        )  # fmt: skip
        started = self._run(
            str(self.bindir / "pg_ctl"),
            "-D",
            str(data),
            "-l",
            str(log),
            "-w",
            "-t",
            "60",
            "-o",
            options,
            "start",
        )
        if started.returncode != 0:
            tail = log.read_text(errors="replace")[-3000:] if log.exists() else ""
            raise RuntimeError(f"pg_ctl start failed:\n{started.stdout}{started.stderr}\n{tail}")
        self._running = True

    def _base_dir(self) -> str:
        # The server user must reach the directory, and a unix socket path is at most 107 bytes.
        base = tempfile.gettempdir()
        if len(base) > 60 or (
            self._as_postgres and self._run("test", "-x", base, "-a", "-w", base).returncode
        ):
            base = "/tmp"
        return base

    def stop(self) -> None:
        if self.dir is None:
            return
        if self._running:
            self._run(
                str(self.bindir / "pg_ctl"), "-D", str(self.dir / "data"), "-m", "immediate", "-w", "stop"
            )
            self._running = False
        shutil.rmtree(self.dir, ignore_errors=True)
        self.dir = None
