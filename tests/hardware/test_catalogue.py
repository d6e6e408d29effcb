"""The driver catalogue: every driver follows the module contract, says why it cannot be used,
and the console runs with the optional packages absent."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from pydantic import BaseModel

from hardware import catalogue

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("spec", catalogue.DRIVERS, ids=lambda d: d.key)
def test_every_driver_module_follows_the_contract(spec: catalogue.DriverSpec) -> None:
    if not catalogue.availability(spec).usable and spec.requires:
        pytest.skip(f"{spec.key}: optional package absent here")
    module = catalogue.load_module(spec)
    assert isinstance(module.Options, type) and issubclass(module.Options, BaseModel)
    assert callable(module.create)
    for name, field in module.Options.model_fields.items():
        assert field.description, f"{spec.key}: option {name!r} has no description for the console"
    schema = module.Options.model_json_schema()
    assert schema["type"] == "object"


def test_availability_names_what_is_missing() -> None:
    serial = catalogue.spec("widowx-armlink")
    assert catalogue.availability(serial, serial_ports=[]).reason.startswith("no serial port found")
    assert catalogue.availability(serial, serial_ports=["/dev/ttyUSB0"]).usable
    camera = catalogue.spec("gt3d-cameras")
    if catalogue.availability(camera).usable:
        assert "no camera found" in catalogue.availability(camera, cameras=[]).reason
    tobii = catalogue.spec("tobii-pro")
    assert (
        catalogue.availability(tobii).reason
        == "needs the Python package tobii-research: pip install tobii-research"
    )
    with pytest.raises(KeyError, match="known drivers: widowx-armlink"):
        catalogue.spec("kinect")


@pytest.mark.slow
def test_the_console_works_without_the_optional_packages(tmp_path: Path) -> None:
    """In a fresh interpreter where pylsl, pyzmq and msgpack cannot be imported: those drivers are
    listed as unusable with the reason, and the console serves its device API and pages."""
    script = textwrap.dedent(
        f"""
        import importlib.abc, json, sys
        BLOCKED = {{"pylsl", "zmq", "msgpack", "tobii_research"}}

        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in BLOCKED:
                    raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
                return None

        sys.meta_path.insert(0, Block())
        from fastapi.testclient import TestClient
        from backend.app import create_app
        from backend.config import Settings
        from tests.authn import authorize

        settings = Settings(data_dir={str(tmp_path)!r}, backend="hardware", server={{"enable_viser": False}})
        with TestClient(create_app(settings, start_threads=False)) as c:
            authorize(c)
            cat = c.get("/api/v1/devices/catalogue").json()
            roles = c.get("/api/v1/devices/roles").json()
            page = c.get("/").status_code
            refused = c.put("/api/v1/devices/roles/gaze", json={{"driver": "lsl-gaze", "options": {{}}}})
        print(json.dumps({{"drivers": {{d["key"]: d for d in cat["drivers"]}}, "roles": len(roles), "page": page,
                          "refused": [refused.status_code, refused.json()["detail"]]}}))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120, check=False
    )
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    drivers = result["drivers"]
    assert not drivers["lsl-gaze"]["usable"] and "pip install pylsl" in drivers["lsl-gaze"]["reason"]
    assert not drivers["pupil-labs"]["usable"] and "pyzmq" in drivers["pupil-labs"]["reason"]
    assert drivers["natnet-optitrack"]["usable"]  # needs nothing optional
    assert result["roles"] == len(catalogue.ROLES) and result["page"] == 200
    assert result["refused"][0] == 422 and "pip install pylsl" in result["refused"][1]
