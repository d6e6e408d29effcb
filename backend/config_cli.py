"""``vergence config show | doc``: the settings in force and where each came from, and the
reference of every setting (the README's table)."""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

from backend.config import OTHER_ENVIRONMENT, config_file, load_settings, settings_reference, show_rows


def _show(args: argparse.Namespace) -> int:
    settings = load_settings()
    rows = show_rows(settings)
    path = config_file()
    other = {name: os.environ.get(name) for name in OTHER_ENVIRONMENT}
    if args.json:
        print(
            json.dumps(
                {
                    "settings_file": str(path) if path else None,
                    "settings": [{"key": k, "value": v, "source": s} for k, v, s in rows],
                    "environment": other,
                },
                indent=2,
            )
        )
        return 0
    print(f"Settings file: {path.resolve() if path else 'none (defaults and environment only)'}")
    width = max(len(k) for k, _, _ in rows)
    vwidth = min(40, max(len(v) for _, v, _ in rows))
    for key, value, source in rows:
        print(f"  {key:<{width}}  {value:<{vwidth}}  {source}")
    print("Read beside the settings:")
    for name, env_value in other.items():
        print(f"  {name:<{width}}  {env_value if env_value is not None else '(unset)'}")
    return 0


def _doc(args: argparse.Namespace) -> int:
    print(settings_reference(), end="")
    return 0


def register(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "config", help="the settings in force and where each came from (show), or their reference (doc)"
    )
    sub = p.add_subparsers(dest="config_command", required=True)
    show = sub.add_parser("show", help="every setting's value in force and its source; secrets masked")
    show.add_argument("--json", action="store_true", help="machine-readable output")
    show.set_defaults(func=_show)
    doc = sub.add_parser("doc", help="the Markdown reference of every setting")
    doc.set_defaults(func=_doc)
    return p
