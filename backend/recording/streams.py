"""The standard recording streams: their columns, units, descriptions and nominal rates.

One Arrow IPC stream file per stream (``<stream>.arrows``). Every schema starts with
``t_s`` (float64, seconds on the session's clock, 0 at session start) and carries the
metadata key ``b"vergence"``: JSON with the stream's name, nominal rate, clock, units,
column descriptions and device, so that a file explains itself without this module.

Two streams take parameters when opened: ``robot_state`` its joint count (``joints``),
``emg`` its channel names (``channels``, one float32 column each, named by muscle), unit
(``unit``, default mV) and sampling rate (``rate_hz``, required).

The ``*_row`` helpers turn the samples of ``backend.types`` into rows in column order.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import pyarrow as pa

from backend.errors import InputDataError
from backend.types import ArmState, BinocularSample, GazePoint, HeadPoseSample, PlaneGazeSample, PupilObs

METADATA_KEY = b"vergence"
FORMAT = "vergence-recording"
FORMAT_VERSION = 1
FILE_SUFFIX = ".arrows"
CLOCK = "t_s: seconds on the session's monotonic clock, 0 at session start"

_NAME = re.compile(r"^[a-z][a-z0-9_]{0,63}$")


@dataclass(frozen=True, slots=True)
class Column:
    name: str
    type: pa.DataType
    unit: str
    description: str

    def field(self) -> pa.Field:
        return pa.field(self.name, self.type, nullable=True)


T_S = Column("t_s", pa.float64(), "s", "sample time on the session clock (0 at session start)")


@dataclass(frozen=True)
class StreamSpec:
    """A standard stream. ``columns(**params)`` resolves the parametric ones (joints, EMG channels)."""

    name: str
    description: str
    fixed: tuple[Column, ...]  # after t_s
    rate_hz: float | None  # the nominal rate when the opener gives none
    params: tuple[str, ...] = ()
    extend: Callable[[Mapping[str, Any]], tuple[Column, ...]] | None = None
    rate_required: bool = False

    def columns(self, **params: Any) -> tuple[Column, ...]:
        unknown = sorted(set(params) - set(self.params))
        if unknown:
            allowed = ", ".join(self.params) or "none"
            raise InputDataError(
                f"stream {self.name!r} takes no parameter {', '.join(unknown)} (allowed: {allowed})"
            )
        cols = (T_S, *self.fixed)
        if self.extend is not None:
            cols = (*cols, *self.extend(params))
        names = [c.name for c in cols]
        if len(set(names)) != len(names):
            raise InputDataError(f"stream {self.name!r}: column names must be unique, got {names}")
        return cols

    def schema(
        self,
        *,
        stream: str | None = None,
        rate_hz: float | None = None,
        device: str = "",
        extra: Mapping[str, Any] | None = None,
        **params: Any,
    ) -> pa.Schema:
        """The Arrow schema with the ``vergence`` metadata (``rate_hz`` None: no nominal rate)."""
        cols = self.columns(**params)
        rate = None if rate_hz is None else float(rate_hz)
        if self.rate_required and rate is None:
            raise InputDataError(f"stream {self.name!r} needs its sampling rate (rate_hz)")
        if rate is not None and not (math.isfinite(rate) and rate > 0):
            raise InputDataError(f"rate_hz must be a positive number, got {rate_hz!r}")
        meta: dict[str, Any] = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "stream": stream or self.name,
            "kind": self.name,
            "rate_hz": rate,
            "clock": CLOCK,
            "units": {c.name: c.unit for c in cols},
            "description": {c.name: c.description for c in cols},
            "device": device,
            "stream_description": self.description,
        }
        if extra:
            meta.update({k: v for k, v in extra.items() if k not in meta})
        return pa.schema([c.field() for c in cols], metadata={METADATA_KEY: json.dumps(meta).encode()})


def _eye(side: str) -> tuple[Column, ...]:
    return (
        Column(
            f"{side}_x_px",
            pa.float64(),
            "px",
            f"{side} pupil centre x in the eye image (0 = first pixel's centre, right); NaN when not valid",
        ),
        Column(
            f"{side}_y_px",
            pa.float64(),
            "px",
            f"{side} pupil centre y in the eye image (0 = first pixel's centre, down); NaN when not valid",
        ),
        Column(
            f"{side}_diameter_px",
            pa.float64(),
            "px",
            f"{side} fitted pupil's mean diameter; NaN when unknown",
        ),
        Column(
            f"{side}_valid",
            pa.bool_(),
            "bool",
            f"whether a {side} pupil was found (False: blink, wink, lost track)",
        ),
        Column(f"{side}_confidence", pa.float64(), "1", f"{side} pupil detector's confidence in [0, 1]"),
    )


def _robot_joints(params: Mapping[str, Any]) -> tuple[Column, ...]:
    n = params.get("joints")
    if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= 64:
        raise InputDataError(f"robot_state needs its joint count (joints=0..64), got {n!r}")
    return tuple(Column(f"joint_{k}_rad", pa.float64(), "rad", f"joint {k} position") for k in range(n))


def _emg_channels(params: Mapping[str, Any]) -> tuple[Column, ...]:
    channels = params.get("channels")
    if isinstance(channels, str) or not isinstance(channels, Sequence) or not channels:
        raise InputDataError("emg needs its channel names (channels=[muscle, ...]), one column each")
    unit = params.get("unit", "mV")
    if not isinstance(unit, str) or not unit:
        raise InputDataError(f"emg unit must be a non-empty string, got {unit!r}")
    cols = []
    for ch in channels:
        if not isinstance(ch, str) or not _NAME.match(ch) or ch == "t_s":
            raise InputDataError(
                f"EMG channel name {ch!r} must be lower-case letters, digits and '_' (e.g. 'biceps_left'), not 't_s'"
            )
        cols.append(Column(ch, pa.float32(), unit, f"EMG of {ch.replace('_', ' ')}"))
    return tuple(cols)


STREAMS: dict[str, StreamSpec] = {
    s.name: s
    for s in (
        StreamSpec(
            "gaze_binocular",
            "both eye cameras' pupil observations, one row per frame pair (backend.types.BinocularSample)",
            (*_eye("left"), *_eye("right")),
            120.0,
        ),
        StreamSpec(
            "gaze_3d",
            "calibrated 3-D point of regard in the world (robot base) frame with its predictive sd per axis "
            "(backend.types.GazePoint); rows only while a calibration maps gaze",
            (
                Column("x_cm", pa.float64(), "cm", "gaze point x (the robot's right)"),
                Column("y_cm", pa.float64(), "cm", "gaze point y (towards the participant)"),
                Column("z_cm", pa.float64(), "cm", "gaze point z (up)"),
                Column("sd_x_cm", pa.float64(), "cm", "predictive standard deviation of x"),
                Column("sd_y_cm", pa.float64(), "cm", "predictive standard deviation of y"),
                Column("sd_z_cm", pa.float64(), "cm", "predictive standard deviation of z"),
            ),
            120.0,
        ),
        StreamSpec(
            "head_pose",
            "the participant's head pose in the targets' frame from the head pose source "
            "(backend.types.HeadPoseSample): a point near the eyes and a unit quaternion",
            (
                Column("x_cm", pa.float64(), "cm", "head point x in the world frame"),
                Column("y_cm", pa.float64(), "cm", "head point y in the world frame"),
                Column("z_cm", pa.float64(), "cm", "head point z in the world frame"),
                Column("qw", pa.float64(), "", "orientation quaternion, scalar part"),
                Column("qx", pa.float64(), "", "orientation quaternion, x"),
                Column("qy", pa.float64(), "", "orientation quaternion, y"),
                Column("qz", pa.float64(), "", "orientation quaternion, z"),
                Column("valid", pa.bool_(), "bool", "False: the head was not tracked (pose NaN)"),
            ),
            120.0,
        ),
        StreamSpec(
            "plane_gaze",
            "a 2-D remote eye tracker's point of regard on the workspace plane (backend.types.PlaneGazeSample)",
            (
                Column(
                    "x_px", pa.float64(), "px", "gaze x in the plane's pixel frame (origin upper left, right)"
                ),
                Column("y_px", pa.float64(), "px", "gaze y in the plane's pixel frame (down)"),
                Column("valid", pa.bool_(), "bool", "False: blink or lost track (position NaN)"),
            ),
            60.0,
        ),
        StreamSpec(
            "robot_state",
            "what the arm reports (backend.types.ArmState): end point, gripper, motion flags, joints",
            (
                Column("ee_x_cm", pa.float64(), "cm", "end point x in the world frame"),
                Column("ee_y_cm", pa.float64(), "cm", "end point y in the world frame"),
                Column("ee_z_cm", pa.float64(), "cm", "end point z in the world frame"),
                Column("gripper", pa.string(), "enum", "gripper state: open, closed, moving or absent"),
                Column("moving", pa.bool_(), "bool", "whether the arm is still moving"),
                Column("stopped", pa.bool_(), "bool", "whether the arm is latched stopped (until resume)"),
            ),
            100.0,
            params=("joints",),
            extend=_robot_joints,
        ),
        StreamSpec(
            "events",
            "discrete session events (commands, winks, fixation moves, refusals, operator actions)",
            (
                Column(
                    "kind", pa.string(), "", "event kind, e.g. move, gripper, refused, blink, control_started"
                ),
                Column("detail", pa.string(), "json", "event detail as a JSON object"),
            ),
            None,
        ),
        StreamSpec(
            "emg",
            "surface EMG, one float32 column per channel named by muscle",
            (),
            None,
            params=("channels", "unit"),
            extend=_emg_channels,
            rate_required=True,
        ),
    )
}


def check_stream_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise InputDataError(f"stream name {name!r} must be lower-case letters, digits and '_' (at most 64)")
    return name


def stream_spec(kind: str) -> StreamSpec:
    try:
        return STREAMS[kind]
    except KeyError:
        raise InputDataError(
            f"unknown stream kind {kind!r}; standard streams: {', '.join(STREAMS)}"
        ) from None


# -- rows from the samples of backend.types ------------------------------------------------


def _pupil(p: PupilObs) -> tuple[float, float, float, bool, float]:
    return (p.x_px, p.y_px, p.diameter_px, p.valid, p.confidence)


def binocular_row(sample: BinocularSample, t_s: float) -> tuple[Any, ...]:
    return (t_s, *_pupil(sample.left), *_pupil(sample.right))


def gaze_3d_row(point: GazePoint, t_s: float) -> tuple[float, ...]:
    p, s = point.xyz_cm, point.sd_cm
    return (t_s, p[0], p[1], p[2], s[0], s[1], s[2])


def head_pose_row(sample: HeadPoseSample, t_s: float) -> tuple[Any, ...]:
    p, q = sample.position_cm, sample.orientation_wxyz
    return (t_s, p[0], p[1], p[2], q[0], q[1], q[2], q[3], sample.valid)


def plane_gaze_row(sample: PlaneGazeSample, t_s: float) -> tuple[Any, ...]:
    return (t_s, sample.x_px, sample.y_px, sample.valid)


def robot_state_row(state: ArmState, t_s: float) -> tuple[Any, ...]:
    e = state.ee_xyz_cm
    return (t_s, e[0], e[1], e[2], state.gripper.value, state.moving, state.stopped, *state.joint_pos_rad)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def event_detail_json(detail: Mapping[str, Any] | None) -> str:
    """The detail as compact JSON (non-finite numbers become null, other objects their str)."""
    if detail is None:
        return "{}"
    try:
        return json.dumps(detail, separators=(",", ":"), allow_nan=False, default=str)
    except ValueError:
        return json.dumps(_json_safe(detail), separators=(",", ":"), allow_nan=False, default=str)


def event_row(t_s: float, kind: str, detail: Mapping[str, Any] | None = None) -> tuple[float, str, str]:
    return (t_s, str(kind), event_detail_json(detail))
