"""Every driver Vergence has, by role, and whether it can be used on this machine.

A driver lives in its own module with a fixed shape, so the console and ``vergence devices``
can list, configure and open it without knowing it:

- ``Options``: a pydantic model of its settings (port, rate, address...), each field with a
  default where one makes sense and a ``description`` the console shows next to the input;
- ``create(options: Options, clock: Clock) -> Device``: the device, not yet opened (the
  device manager calls ``open()``, which raises ``DeviceError`` saying what to check);
- optional ``probe() -> str | None``: a reason it cannot be used here beyond missing packages
  (e.g. an SDK that finds no tracker), ``None`` when fine.

Driver modules import their optional packages inside ``create``/``open`` only, so that this
catalogue, and the console, load without them.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Literal

from pydantic import BaseModel

from backend.clock import Clock
from backend.devices import Device

log = logging.getLogger(__name__)

Role = Literal["arm", "gaze", "plane_gaze", "marker", "head_pose", "imu", "eye_camera", "eye"]
ROLES: tuple[Role, ...] = ("arm", "gaze", "plane_gaze", "marker", "head_pose", "imu", "eye_camera", "eye")
ROLE_LABEL: dict[Role, str] = {
    "arm": "Robot arm",
    "gaze": "Binocular gaze (pupils)",
    "plane_gaze": "Gaze on the workspace plane",
    "marker": "Calibration marker",
    "head_pose": "Head pose (motion capture on the head)",
    "imu": "IMU (bionic eye base)",
    "eye_camera": "Bionic eye camera",
    "eye": "Bionic eye mechanism",
}
Transport = Literal["serial", "camera", "network", "sdk"]


@dataclass(frozen=True)
class DriverSpec:
    key: str
    role: Role
    label: str
    summary: str
    module: str  # the driver module (Options, create, optional probe)
    transport: Transport
    # Importable names the driver needs beyond the core dependencies, with the pip package
    # that provides each (the console's "install ..." hint).
    requires: tuple[tuple[str, str], ...] = ()


DRIVERS: tuple[DriverSpec, ...] = (
    DriverSpec(
        "widowx-armlink",
        "arm",
        "WidowX (ArbotiX-M, Arm Link)",
        "Trossen/Interbotix WidowX on an ArbotiX-M controller, Cartesian mode over serial (paper 000).",
        "hardware.widowx.driver",
        "serial",
    ),
    DriverSpec(
        "dynamixel-arm",
        "arm",
        "Dynamixel arm (Protocol 2.0)",
        "Dynamixel X-series Trossen arms (WidowX 250 class) over a U2D2, joint control with our own IK.",
        "hardware.dynamixel.arm",
        "serial",
    ),
    DriverSpec(
        "gt3d-cameras",
        "gaze",
        "GT3D eye cameras",
        "Two USB near-eye IR cameras through OpenCV, with the paper-000 pupil detector.",
        "hardware.gt3d.driver",
        "camera",
    ),
    DriverSpec(
        "lsl-gaze",
        "gaze",
        "Lab Streaming Layer gaze inlet",
        "Any tracker that publishes both eyes' pupil or gaze positions as an LSL stream.",
        "hardware.lsl",
        "network",
        (("pylsl", "pylsl"),),
    ),
    DriverSpec(
        "pupil-labs",
        "gaze",
        "Pupil Labs (Pupil Capture network API)",
        "Pupil Core through Pupil Remote (ZMQ + msgpack): both eyes' 2-D pupil positions.",
        "hardware.pupil_labs",
        "network",
        (("zmq", "pyzmq"), ("msgpack", "msgpack")),
    ),
    DriverSpec(
        "tobii-pro",
        "gaze",
        "Tobii Pro SDK",
        "A Tobii screen-based or Pro tracker through tobii-research: both eyes' gaze on the display area.",
        "hardware.tobii",
        "sdk",
        (("tobii_research", "tobii-research"),),
    ),
    DriverSpec(
        "natnet-optitrack",
        "marker",
        "OptiTrack (NatNet)",
        "Motive's NatNet stream over UDP: the calibration marker's rigid body or labelled marker.",
        "hardware.natnet.client",
        "network",
    ),
    DriverSpec(
        "natnet-head",
        "head_pose",
        "OptiTrack head rigid body (NatNet)",
        "Motive's NatNet stream over UDP: the pose of a rigid body on the participant's head, at a point near the eyes.",
        "hardware.natnet.head",
        "network",
    ),
    DriverSpec(
        "microstrain-3dm-gx3",
        "imu",
        "MicroStrain 3DM-GX3-25",
        "The paper-002 IMU over serial: angular rate, acceleration and orientation, streamed.",
        "hardware.microstrain.driver",
        "serial",
    ),
    DriverSpec(
        "dynamixel-spm-eye",
        "eye",
        "SPM eye on Dynamixel servos",
        "The bionic eye's 3-DOF spherical parallel mechanism driven by three Dynamixel X-series servos.",
        "hardware.dynamixel.spm_eye",
        "serial",
    ),
    DriverSpec(
        "opencv-camera",
        "eye_camera",
        "USB camera (OpenCV)",
        "The bionic eye's camera through OpenCV capture.",
        "hardware.camera_capture",
        "camera",
    ),
)


def spec(key: str) -> DriverSpec:
    for d in DRIVERS:
        if d.key == key:
            return d
    known = ", ".join(d.key for d in DRIVERS)
    raise KeyError(f"unknown driver {key!r}; known drivers: {known}")


def drivers_for(role: Role) -> list[DriverSpec]:
    return [d for d in DRIVERS if d.role == role]


@dataclass(frozen=True)
class Availability:
    usable: bool
    reason: str  # why not, and what to do; "" when usable


def _missing(d: DriverSpec) -> list[str]:
    missing = []
    for import_name, pip_name in d.requires:
        try:
            if importlib.util.find_spec(import_name) is None:
                missing.append(pip_name)
                continue
            importlib.import_module(import_name)  # pylsl, for one, fails here when liblsl is absent
        except Exception as exc:  # an installed package that cannot load is as good as absent
            log.debug("%s: import %s failed: %s", d.key, import_name, exc)
            missing.append(pip_name)
    return missing


def load_module(d: DriverSpec) -> ModuleType:
    return importlib.import_module(d.module)


def availability(
    d: DriverSpec, *, serial_ports: list[str] | None = None, cameras: list[int] | None = None
) -> Availability:
    """Whether ``d`` can be used here: its packages load, its module loads, and (for serial and
    camera drivers) a port or camera is present. ``serial_ports``/``cameras`` are what
    ``hardware.ports`` found (pass them in to avoid probing twice)."""
    missing = _missing(d)
    if missing:
        return Availability(
            False, f"needs the Python package {', '.join(missing)}: pip install {' '.join(missing)}"
        )
    try:
        module = load_module(d)
    except ImportError as exc:
        return Availability(False, f"driver not installed in this build ({exc})")
    probe = getattr(module, "probe", None)
    if probe is not None:
        try:
            reason = probe()
        except Exception as exc:
            reason = f"probe failed: {exc}"
        if reason:
            return Availability(False, reason)
    if d.transport == "serial" and serial_ports is not None and not serial_ports:
        return Availability(
            False, "no serial port found: plug the device's USB cable in (or type a port path)"
        )
    if d.transport == "camera" and cameras is not None and not cameras:
        return Availability(False, "no camera found: plug the camera in")
    return Availability(True, "")


def options_model(d: DriverSpec) -> type[BaseModel]:
    model = load_module(d).Options
    assert isinstance(model, type) and issubclass(model, BaseModel)
    return model


def create_device(d: DriverSpec, options: dict[str, Any], clock: Clock) -> Device:
    """Validate ``options`` against the driver's model (pydantic's errors name the field) and
    build the device, unopened."""
    module = load_module(d)
    opts = module.Options.model_validate(options)
    device: Device = module.create(opts, clock)
    return device


@dataclass(frozen=True)
class DriverReport:
    spec: DriverSpec
    availability: Availability


@dataclass(frozen=True)
class Survey:
    """What this machine offers: every driver with whether it can be used, and what is plugged in."""

    drivers: tuple[DriverReport, ...]
    serial_ports: tuple[Any, ...]  # hardware.ports.SerialPortInfo
    cameras: tuple[Any, ...]  # hardware.ports.CameraInfo

    def for_role(self, role: Role) -> list[DriverReport]:
        return [r for r in self.drivers if r.spec.role == role]


def survey() -> Survey:
    from hardware import ports

    serial_ports = ports.serial_ports()
    cameras = ports.cameras()
    names = [p.device for p in serial_ports]
    indices = [c.index for c in cameras]
    reports = tuple(DriverReport(d, availability(d, serial_ports=names, cameras=indices)) for d in DRIVERS)
    return Survey(reports, tuple(serial_ports), tuple(cameras))
