"""The ``vergence`` command: ``serve`` (the console), ``config``, and the offline tools."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from backend.errors import VergenceError

if TYPE_CHECKING:
    from backend.config import Settings


def version_text() -> str:
    """The installed version (from the git tag it was built at) and the schema revision it expects."""
    from importlib.metadata import PackageNotFoundError, version

    from backend.study.db import schema_head

    try:
        v = version("vergence")
    except PackageNotFoundError:
        v = "unknown (not installed: run `make setup`)"
    return f"vergence {v}\ndatabase schema revision {schema_head()}"


class _VersionAction(argparse.Action):
    def __init__(self, option_strings: list[str], dest: str, **kwargs: object) -> None:
        super().__init__(option_strings, dest, nargs=0, help="print the version and the database schema revision")

    def __call__(self, parser: argparse.ArgumentParser, *args: object, **kwargs: object) -> None:
        print(version_text())
        parser.exit()


def serve_settings(args: argparse.Namespace) -> Settings:
    """The settings ``vergence serve`` runs with: the environment and the file, then its flags
    (a flag left out keeps what they say)."""
    from backend.config import load_settings

    settings = load_settings()
    settings.data_dir = Path(args.data_dir) if args.data_dir else settings.data_dir
    for name in ("host", "port", "viser_port", "eye_viser_port"):
        value = getattr(args, name)
        if value is not None:
            setattr(settings.server, name, value)
    if args.time_scale is not None:
        settings.sim.time_scale = args.time_scale
    if args.no_viser:
        settings.server.enable_viser = False
    if args.hardware:
        settings.backend = "hardware"
    if args.lsl:
        settings.lsl.publish = True
    return settings


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from backend.app import create_app

    settings = serve_settings(args)
    host, port = settings.server.host, settings.server.port
    app = create_app(settings)
    print(f"Vergence console: http://{host}:{port}/  (API docs: http://{host}:{port}/api/v1/docs)")
    print(f"Data directory: {settings.data_dir.resolve()}  backend: {settings.backend}")
    uvicorn.run(app, host=host, port=port, log_level="info")
    return 0


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number: give a whole number 0-65535") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{value} is not a port number: give a whole number 0-65535")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vergence", description="Gaze-controlled assistive robotics console."
    )
    parser.add_argument("--version", action=_VersionAction)
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="the settings file (TOML); default $VERGENCE_CONFIG_FILE, else ./vergence.toml when there is one",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    serve = sub.add_parser("serve", help="run the console (simulated devices and SQLite by default)")
    # No defaults here: a flag left out keeps the environment's or the file's value (see Settings).
    serve.add_argument("--host", default=None, help="address the console listens on (setting server.host, default 127.0.0.1)")
    serve.add_argument(
        "--port", type=_port, default=None, help="port of the console and its REST API (setting server.port, default 8000)"
    )
    serve.add_argument(
        "--viser-port",
        type=_port,
        default=None,
        metavar="PORT",
        help="port of the 3-D view of the arm, embedded in the console pages (setting server.viser_port, default 8080)",
    )
    serve.add_argument(
        "--eye-viser-port",
        type=_port,
        default=None,
        metavar="PORT",
        help="port of the bionic eye's 3-D view (setting server.eye_viser_port, default 8081)",
    )
    serve.add_argument(
        "--data-dir", default=None, help="where the database and recordings live (default ./data)"
    )
    serve.add_argument(
        "--time-scale", type=float, default=None, help="simulated time per wall second (default 1)"
    )
    serve.add_argument("--no-viser", action="store_true", help="do not start the 3-D view")
    serve.add_argument(
        "--hardware",
        action="store_true",
        help="use real devices: choose a driver per role on the Devices page (default: everything simulated)",
    )
    serve.add_argument(
        "--lsl", action="store_true", help="publish the 3-D gaze and events as Lab Streaming Layer outlets"
    )
    serve.set_defaults(func=_serve)
    from backend import config_cli

    config_cli.register(sub)
    from backend.calibration import cli as calibration_cli

    calibration_cli.register(sub)
    from backend.runtime import reach_cli

    reach_cli.register(sub)
    from backend.runtime import eye_cli

    eye_cli.register(sub)
    from backend.gaze import cli as gaze_cli

    gaze_cli.register(sub)
    from backend.auth import cli as users_cli

    users_cli.register(sub)
    from backend.tracking import track_cli

    track_cli.register(sub)
    from backend.gaze import pupil_cli

    pupil_cli.register(sub)
    from backend.runtime import devices_cli

    devices_cli.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic.runtime.plugins").setLevel(logging.WARNING)  # a line per plugin, every start
    args = build_parser().parse_args(argv)
    from backend.config import CONFIG_FILE_ENV

    before = os.environ.get(CONFIG_FILE_ENV)
    if args.config:
        os.environ[CONFIG_FILE_ENV] = args.config  # read wherever the command loads its settings
    try:
        result: int = args.func(args)
    except VergenceError as exc:  # bad settings, bad input: the message says what to change
        print(f"vergence: {exc}", file=sys.stderr)
        return 2
    finally:
        # main() also runs in-process (tests, scripts): --config lasts for this command only.
        if before is None:
            os.environ.pop(CONFIG_FILE_ENV, None)
        else:
            os.environ[CONFIG_FILE_ENV] = before
    return result


if __name__ == "__main__":
    sys.exit(main())
