"""``vergence devices [--json]``: every driver by role, whether it can be used here and why not,
the serial ports and cameras this machine sees, and the choice saved for each role."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from hardware import catalogue
from hardware.catalogue import ROLE_LABEL, ROLES


def _saved_choices(data_dir: Path) -> tuple[dict[str, Any], str]:
    path = data_dir / "devices.json"
    if not path.exists():
        return {}, ""
    try:
        roles = json.loads(path.read_text())["roles"]
        return (roles, "") if isinstance(roles, dict) else ({}, f"{path}: 'roles' is not an object")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return {}, f"{path} could not be read ({exc})"


def report(data_dir: Path) -> dict[str, Any]:
    s = catalogue.survey()
    saved, saved_error = _saved_choices(data_dir)
    return {
        "roles": [
            {
                "role": role,
                "label": ROLE_LABEL[role],
                "chosen": saved.get(role),
                "drivers": [
                    {
                        "key": r.spec.key,
                        "label": r.spec.label,
                        "summary": r.spec.summary,
                        "transport": r.spec.transport,
                        "usable": r.availability.usable,
                        "reason": r.availability.reason,
                    }
                    for r in s.for_role(role)
                ],
            }
            for role in ROLES
        ],
        "serial_ports": [
            {"device": p.device, "description": p.description, "hwid": p.hwid} for p in s.serial_ports
        ],
        "cameras": [{"index": c.index, "device": c.device, "name": c.name} for c in s.cameras],
        "saved_config_error": saved_error,
    }


def _print_text(r: dict[str, Any]) -> None:
    for role in r["roles"]:
        chosen = role["chosen"]
        suffix = f"  (chosen: {chosen['driver']})" if chosen else ""
        print(f"{role['label']} [{role['role']}]{suffix}")
        if not role["drivers"]:
            print("  (no driver yet: simulated only)")
        for d in role["drivers"]:
            mark = "yes" if d["usable"] else "no "
            why = f"  - {d['reason']}" if d["reason"] else ""
            print(f"  {mark}  {d['key']:<22} {d['label']}{why}")
    print("Serial ports:" if r["serial_ports"] else "Serial ports: none found")
    for p in r["serial_ports"]:
        print(f"  {p['device']:<16} {p['description']}  {p['hwid']}")
    print("Cameras:" if r["cameras"] else "Cameras: none found")
    for c in r["cameras"]:
        print(f"  {c['index']:<3} {c['device']:<14} {c['name']}")
    if r["saved_config_error"]:
        print(f"Warning: {r['saved_config_error']}")


def _run(args: argparse.Namespace) -> int:
    from backend.config import load_settings

    r = report(Path(args.data_dir) if args.data_dir else load_settings().data_dir)
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        _print_text(r)
    return 0


def register(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "devices",
        help="list every driver by role, whether it can be used here, and the ports and cameras seen",
    )
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument(
        "--data-dir", default=None, help="where the console keeps devices.json (default: the data_dir setting, ./data)"
    )
    p.set_defaults(func=_run)
    return p
