"""Settings, nested per component; read once, in the entry point.

Where a value comes from, highest first:

1. the command line (``vergence serve --port ...``), where a flag exists;
2. an environment variable: ``VERGENCE_`` then the setting's path in capitals with ``__``
   between levels, e.g. ``VERGENCE_SIM__TIME_SCALE=5``;
3. the settings file, TOML with one table per component (``[sim]``, ``[control]``, ...): the
   file named by ``VERGENCE_CONFIG_FILE``, else ``vergence.toml`` in the working directory when
   there is one;
4. the default below.

Every setting's meaning is its ``description``; ``vergence config doc`` turns them into the
table in the README, and ``vergence config show`` prints the values in force and where each came
from. A misspelt key in the file, or a value out of range anywhere, is refused with the key, the
source and the allowed range (:func:`load_settings`).
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, ValidationError
from pydantic.fields import FieldInfo
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from backend.errors import VergenceError

ENV_PREFIX = "VERGENCE_"
CONFIG_FILE_ENV = "VERGENCE_CONFIG_FILE"
DEFAULT_CONFIG_FILE = Path("vergence.toml")


class ConfigError(VergenceError):
    """The settings cannot be read: the message names the key, its source and what to change."""


class _Section(BaseModel):
    # A misspelt key is an error, never a silently ignored line.
    model_config = ConfigDict(extra="forbid")


class SimSettings(_Section):
    time_scale: float = Field(
        1.0, gt=0.0, le=100.0, description="Simulated seconds per wall-clock second; > 1 runs faster (demos, tests)."
    )
    participant_seed: int = Field(7, description="Seed of the simulated participant (eyes, head drift, noise).")
    arm_model: Literal["auto", "builtin", "menagerie"] = Field(
        "auto",
        description="Simulated arm: the Menagerie WidowX 250 s when it loads offline ('auto'), or our own model ('builtin').",
    )
    marker_rate_hz: float = Field(120.0, gt=0.0, description="Rate of the simulated calibration marker stream [Hz].")
    marker_latency_s: float = Field(
        0.0, ge=0.0, le=1.0, description="Delay of the marker stream behind the eye stream, as networked motion capture adds [s]."
    )
    head_support: Literal["chin_rest", "free"] = Field(
        "chin_rest",
        description="How the simulated participant's head is held: on a chin rest (sub-millimetre drift), or "
        "'free' (centimetres of drift and voluntary head movements; the eye cameras zoomed out to keep the "
        "pupils in view). The simulated head pose source reports either.",
    )


class CalibrationSettings(_Section):
    # Paper 000: 500-1500 points; at most 2.5 minutes of trajectory.
    duration_s: float = Field(
        120.0,
        gt=5.0,
        le=150.0,
        description="Length of the calibration path [s] (paper 000: at most 2.5 min); the countdown, the "
        "validation points and the fit come on top (GET /api/v1/calibration/plan says how long in all).",
    )
    countdown_s: float = Field(3.0, ge=0.0, le=30.0, description="Countdown shown before the marker starts [s].")
    validation_points: int = Field(9, ge=0, le=27, description="Fixation targets after the trajectory, for validation.")
    validation_hold_s: float = Field(2.0, gt=0.5, le=10.0, description="Time the marker holds at each validation point [s].")
    method: Literal["gp", "poly"] = Field(
        "gp", description="Calibration model: Gaussian Process ('gp', paper 000) or the quadratic polynomial baseline."
    )
    seed: int = Field(0, description="Seed of the trajectory and the model fit.")
    inputs: Literal["auto", "pupil", "pupil+cr", "pupil+head"] = Field(
        "auto",
        description="What the calibration maps: the pupils alone, with each eye's glint (corneal reflection), "
        "which measures head drift, or with the head pose from a head pose source, which follows a head that "
        "moves by centimetres; 'auto' uses the head pose when the head moved at least 0.5 cm during the "
        "calibration, else glints when at least half the frames have them.",
    )


class ControlSettings(_Section):
    # Paper 000 sec. III: fixation = pupil-centre spread <= 15 px for >= 250 ms.
    fixation_dispersion_px: float = Field(
        15.0, gt=0.0, description="Pupil-centre spread a fixation stays within [px] (paper 000 sec. III: 15 px)."
    )
    fixation_min_duration_s: float = Field(
        0.25, gt=0.0, description="Shortest fixation that sends the arm [s] (paper 000 sec. III: 250 ms)."
    )
    wink_min_s: float = Field(0.2, gt=0.0, description="Shortest one-eye closure taken as a wink [s].")
    wink_max_s: float = Field(0.8, gt=0.0, description="Longest one-eye closure taken as a wink [s].")
    max_gaze_sd_cm: float = Field(
        3.0, gt=0.0, description="Commands are refused while the GP's predictive sd (root of summed variances) exceeds this [cm]."
    )
    max_speed_cm_s: float = Field(10.0, gt=0.0, le=30.0, description="Speed limit of the arm's set-points [cm/s].")
    gaze_watchdog_s: float = Field(0.5, gt=0.0, description="The arm stops when no valid gaze has arrived for this long [s].")
    min_move_cm: float = Field(
        1.0,
        ge=0.0,
        description="A target closer than this to the arm's goal or position is never a new command [cm] (a floor under the GP-sd test).",
    )
    same_target_confidence: float = Field(
        0.95,
        gt=0.5,
        lt=1.0,
        description="A fixation inside this share of the GP's uncertainty ellipsoid around the arm's goal or position is the same target, not a new move (0.95: 2.8 sd).",
    )
    arrival_tolerance_cm: float = Field(1.0, gt=0.0, description="Distance from the goal at which a move counts as arrived [cm].")
    drift_correction: bool = Field(
        True,
        description="Correct head drift live for a pupils-only calibration, learnt from confirmed grasps and pursuit of the moving gripper (bounded; not needed with glints).",
    )
    drift_max_shift_px: float = Field(
        8.0, ge=0.0, le=20.0, description="Largest drift correction [px] of common pupil shift (~0.1 mm of head drift per px; 8 px ~ 0.75 mm)."
    )


class ServerSettings(_Section):
    host: str = Field("127.0.0.1", description="Address the console and its 3-D views listen on; also `vergence serve --host`.")
    port: int = Field(8000, ge=0, le=65535, description="Port of the console and its REST API; also `vergence serve --port`.")
    viser_port: int = Field(
        8080,
        ge=0,
        le=65535,
        description="Port of the arm's 3-D view (Viser), embedded in the console pages; also `vergence serve --viser-port`. Move it when another program holds 8080.",
    )
    eye_viser_port: int = Field(
        8081,
        ge=0,
        le=65535,
        description="Port of the bionic eye's 3-D view (its own Viser server: a course of metres); also `vergence serve --eye-viser-port`.",
    )
    enable_viser: bool = Field(True, description="Start the 3-D views; `vergence serve --no-viser` turns them off.")


class ReachingSettings(_Section):
    """The guided reaching experiment (paper 001 sec. III-B) on the simulated rig."""

    cycles: int = Field(3, ge=1, le=10, description="Times the recurring target pattern is lit in a row, per block.")
    blocks: int = Field(2, ge=1, le=10, description="Blocks of the recurring pattern per run.")
    random_between: int = Field(3, ge=0, le=10, description="Random targets lit after each block.")
    timeout_s: float = Field(30.0, gt=1.0, le=300.0, description="A lit target not pressed within this long counts as failed [s].")
    participant_seed: int = Field(7, description="Seed of the simulated reaching participant.")


class AuthSettings(_Section):
    login_hours: float = Field(12.0, gt=0.0, le=24.0 * 30, description="How long a console login lasts [h].")
    link_minutes: float = Field(
        60.0, ge=1.0, le=7 * 24 * 60, description="How long a participant's one-time link stays usable, unless the clinician sets it [min]."
    )
    secure_cookies: bool = Field(
        False, description="Send cookies over HTTPS only: turn on wherever the console is served over HTTPS."
    )
    admin_password: SecretStr | None = Field(
        None,
        description="The first admin's password when the database has no account yet; unset: a random one is written to <data_dir>/initial-admin-password.txt.",
    )


class LslSettings(_Section):
    publish: bool = Field(
        False,
        description="Publish the 3-D gaze (Vergence-Gaze3D) and events (Vergence-Events) as Lab Streaming Layer outlets; off by default, as LSL streams are visible to the whole local network.",
    )
    source_id: str = Field("vergence", min_length=1, max_length=64, description="LSL source id of those outlets.")


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, env_nested_delimiter="__", extra="forbid")

    data_dir: Path = Field(Path("data"), description="Where the SQLite database, recordings and exports live.")
    backend: Literal["sim", "hardware"] = Field(
        "sim",
        description="'sim': every device simulated in MuJoCo (no hardware needed); 'hardware': the driver chosen per role on the Devices page (kept in <data_dir>/devices.json).",
    )
    database_url: str | None = Field(
        None, description="SQLAlchemy URL of the database, e.g. postgresql+psycopg://user:pw@host/db; unset: SQLite in data_dir."
    )
    sim: SimSettings = SimSettings()
    calibration: CalibrationSettings = CalibrationSettings()
    control: ControlSettings = ControlSettings()
    server: ServerSettings = ServerSettings()
    reaching: ReachingSettings = ReachingSettings()
    auth: AuthSettings = AuthSettings()
    lsl: LslSettings = LslSettings()

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        path = config_file()
        if path is None:
            return (init_settings, env_settings)
        return (init_settings, env_settings, TomlConfigSettingsSource(settings_cls, toml_file=path))

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{(self.data_dir / 'vergence.sqlite3').resolve()}"


def config_file() -> Path | None:
    """The settings file in force: ``$VERGENCE_CONFIG_FILE`` (which must exist), else
    ``./vergence.toml`` when there is one, else none."""
    named = os.environ.get(CONFIG_FILE_ENV, "").strip()
    if named:
        path = Path(named).expanduser()
        if not path.is_file():
            raise ConfigError(
                f"{CONFIG_FILE_ENV}={named} names no file: create it, or unset {CONFIG_FILE_ENV} to use the defaults"
            )
        return path
    return DEFAULT_CONFIG_FILE if DEFAULT_CONFIG_FILE.is_file() else None


def load_settings() -> Settings:
    """The settings from the environment and the settings file, or a ConfigError that says, for
    each bad value, which key, where it came from and what is allowed."""
    path = config_file()
    if path is not None:
        _read_toml(path)  # a syntax error is reported with its line before pydantic sees the file
    try:
        return Settings()
    except ValidationError as exc:
        origins = _origins(path)
        problems = []
        for err in exc.errors():
            key = ".".join(str(p) for p in err["loc"])
            where = origins.get(key) or _section_origin(key, origins) or "the settings"
            if err["type"] == "extra_forbidden":
                problems.append(f"{where}: '{key}' is not a setting (see `vergence config doc` for the list)")
            else:
                problems.append(f"{where}: {key} = {err.get('input')!r}: {err['msg']}")
        raise ConfigError("the settings are not valid:\n  " + "\n  ".join(problems)) from None


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"settings file {path} is not valid TOML: {exc}; fix that line") from None
    except OSError as exc:
        raise ConfigError(f"settings file {path} cannot be read: {exc.strerror}") from None


# ---------------------------------------------------------------------------------------------
# What is in force, and from where (``vergence config show``), and the reference (``config doc``)


@dataclass(frozen=True)
class SettingRow:
    key: str  # dotted path, e.g. "control.max_speed_cm_s"
    env_var: str
    type_name: str
    default: str
    description: str
    secret: bool


def setting_rows() -> list[SettingRow]:
    """Every setting, in declaration order."""
    return list(_rows(Settings.model_fields, ()))


def _rows(fields: Mapping[str, FieldInfo], prefix: tuple[str, ...]) -> Iterator[SettingRow]:
    for name, info in fields.items():
        path = (*prefix, name)
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _rows(ann.model_fields, path)
            continue
        yield SettingRow(
            key=".".join(path),
            env_var=ENV_PREFIX + "__".join(path).upper(),
            type_name=_type_name(ann),
            default=_display(info.default),
            description=info.description or "",
            secret="SecretStr" in repr(ann),
        )


def _type_name(ann: Any) -> str:
    text = repr(ann)
    if isinstance(ann, type):
        text = ann.__name__
    text = text.replace("typing.", "").replace("pydantic.types.", "").replace("pathlib.", "")
    return re.sub(r"<class '(\w+)'>", r"\1", text)


_URL_PASSWORD = re.compile(r"(://[^:/@\s]+:)[^@\s]+@")


def _display(value: Any, secret: bool = False) -> str:
    if value is None:
        return "(unset)"
    if secret or isinstance(value, SecretStr):
        return "********"
    if isinstance(value, bool):
        return str(value).lower()
    text = str(value)
    return _URL_PASSWORD.sub(r"\1********@", text)  # a password inside a URL


def _flatten(d: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            yield from _flatten(v, key + ".")
        else:
            yield key, v


def _origins(path: Path | None) -> dict[str, str]:
    """For each key given anywhere but the defaults, the source that wins (environment over file)."""
    out: dict[str, str] = {}
    if path is not None:
        for key, _ in _flatten(_read_toml(path)):
            out[key] = f"file {path}"
    env = {k.upper(): k for k in os.environ}
    for row in setting_rows():
        parts = row.key.split(".")
        # A whole section may come as JSON (VERGENCE_SIM='{"time_scale": 2}'); the leaf wins over it.
        for depth in range(1, len(parts) + 1):
            var = ENV_PREFIX + "__".join(parts[:depth]).upper()
            if var in env:
                out[row.key] = f"env {env[var]}"
    return out


def _section_origin(key: str, origins: Mapping[str, str]) -> str | None:
    for k, v in origins.items():
        if k.startswith(key + ".") or key.startswith(k + "."):
            return v
    return None


def _value_at(settings: Settings, key: str) -> Any:
    value: Any = settings
    for part in key.split("."):
        value = getattr(value, part)
    return value


# Read by libraries beneath Vergence, not by Settings: shown beside the settings.
OTHER_ENVIRONMENT = {
    CONFIG_FILE_ENV: "The settings file (TOML); unset: ./vergence.toml when there is one.",
    "MENAGERIE_ROOT": "An offline copy of MuJoCo Menagerie (e.g. ../shared/menagerie) for the Menagerie arm models.",
    "MUJOCO_GL": "MuJoCo's rendering back end for the bionic eye's camera (default egl; osmesa without a GPU driver).",
}


def show_rows(settings: Settings) -> list[tuple[str, str, str]]:
    """(key, value, origin) for every setting in force, secrets masked."""
    origins = _origins(config_file())
    rows = []
    for row in setting_rows():
        value = _value_at(settings, row.key)
        rows.append((row.key, _display(value, row.secret), origins.get(row.key, "default")))
    return rows


def settings_reference() -> str:
    """The Markdown reference of every setting (the README's table is this text)."""
    lines = [
        "| setting (file key) | environment variable | default | meaning |",
        "|---|---|---|---|",
    ]
    for row in setting_rows():
        desc = row.description.replace("|", "\\|")
        lines.append(f"| `{row.key}` | `{row.env_var}` | `{row.default}` | {desc} |")
    lines += ["", "Read beside them (not settings of Vergence's own):", ""]
    lines += [f"- `{name}`: {text}" for name, text in OTHER_ENVIRONMENT.items()]
    return "\n".join(lines) + "\n"
