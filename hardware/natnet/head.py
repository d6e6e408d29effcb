"""OptiTrack Motive's NatNet stream as a HeadPoseSource: a rigid body on the participant's head.

The client is ``hardware.natnet.client.NatNetStream`` (the socket, handshake, reader, frame
numbering, clock fit and health are the marker driver's); this turns the chosen rigid body
(Motive's "head" body, ``rigid_body_id``) into a ``HeadPoseSample``.

Frames: Motive sends the body's position (m) and orientation (a quaternion qx, qy, qz, qw:
body -> Motive) in its own frame. ``rotation`` and ``offset_cm`` take Motive's frame to our world
frame exactly as for the marker (``backend.types``: z up, y towards the participant); the
orientation goes through the same rotation: ``R_world = rotation @ R_body @ body_to_head``.

The reported point is not the body's origin (its markers sit on a headband or glasses frame)
but a point near the eyes: ``eye_offset_cm``, measured once in the body's frame (e.g. with a
pointer or a marker held between the eyes, then expressed in the body's frame in Motive), is
added, turned with the body: ``p_world = rotation @ p_m * 100 + offset_cm + R_world_body @ eye_offset_cm``.
``body_to_head`` (row by row, default identity) turns the body's axes into the head frame the
console draws (x along the eyes, towards the participant's left eye), where the body was made
with other axes. Which point and frame does not matter to a calibration, as long as calibration
and live use share them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pydantic import Field, field_validator

from backend.clock import Clock
from backend.types import HeadPoseSample, Vec3, quat_wxyz_from_rotation, rotation_from_quat_wxyz
from hardware.natnet import protocol as nn
from hardware.natnet.client import NatNetStream, StreamOptions, check_rotation, to_world_cm

_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)

Mat3 = tuple[float, float, float, float, float, float, float, float, float]  # row-major


def _det(m: Sequence[float]) -> float:
    return (
        m[0] * (m[4] * m[8] - m[5] * m[7])
        - m[1] * (m[3] * m[8] - m[5] * m[6])
        + m[2] * (m[3] * m[7] - m[4] * m[6])
    )


class Options(StreamOptions):
    rigid_body_id: int = Field(
        2, description="Streaming ID of Motive's rigid body on the participant's head (Assets pane)."
    )
    eye_offset_cm: list[float] = Field(
        default_factory=lambda: [0.0, 0.0, 0.0],
        description="Point between the eyes in the head body's own frame [cm], measured once; the pose "
        "reported is that point's.",
    )
    body_to_head: list[float] = Field(
        default_factory=lambda: list(_IDENTITY),
        description="Head frame -> body frame rotation, 9 numbers row by row, where the body's axes are not "
        "the head's (x along the eyes towards the left eye); default: the same axes.",
    )

    @field_validator("eye_offset_cm")
    @classmethod
    def _eye_offset_ok(cls, v: list[float]) -> list[float]:
        if len(v) != 3 or not all(math.isfinite(x) for x in v):
            raise ValueError("eye_offset_cm needs 3 finite numbers")
        return v

    @field_validator("body_to_head")
    @classmethod
    def _body_to_head_ok(cls, v: list[float]) -> list[float]:
        return check_rotation(v, "body_to_head")

    @field_validator("rotation", "body_to_head")
    @classmethod
    def _proper(cls, v: list[float]) -> list[float]:
        if len(v) == 9 and _det(v) < 0:
            raise ValueError(
                "this matrix mirrors (its determinant is -1): an orientation needs a rotation; "
                "flip the sign of one row"
            )
        return v


def matmul(a: Sequence[float], b: Sequence[float]) -> Mat3:
    return tuple(  # type: ignore[return-value]
        sum(a[3 * i + k] * b[3 * k + j] for k in range(3)) for i in range(3) for j in range(3)
    )


def _wxyz(q_xyzw: Sequence[float]) -> tuple[float, float, float, float]:
    """NatNet's quaternion order (qx, qy, qz, qw) -> ours (w, x, y, z)."""
    x, y, z, w = q_xyzw
    return (w, x, y, z)


def head_pose_world(
    position_m: tuple[float, float, float],
    orientation_xyzw: Sequence[float],
    options: Options,
) -> tuple[Vec3, tuple[float, float, float, float]]:
    """A rigid body's pose in Motive's frame -> the eye point [cm] and the head frame (wxyz) in ours."""
    r_world_body = matmul(options.rotation, rotation_from_quat_wxyz(_wxyz(orientation_xyzw)))
    origin = to_world_cm(position_m, options.rotation, options.offset_cm)
    e = options.eye_offset_cm
    r = r_world_body
    point = Vec3(
        origin.x + r[0] * e[0] + r[1] * e[1] + r[2] * e[2],
        origin.y + r[3] * e[0] + r[4] * e[1] + r[5] * e[2],
        origin.z + r[6] * e[0] + r[7] * e[1] + r[8] * e[2],
    )
    return point, quat_wxyz_from_rotation(matmul(r_world_body, options.body_to_head))


class NatNetHeadPose(NatNetStream[Options, HeadPoseSample]):
    """HeadPoseSource over NatNet: the head rigid body's pose, at the point near the eyes."""

    kind = "head pose (OptiTrack NatNet)"
    untracked_hint = "is the head's rigid body in view of the cameras, and its id the one in Motive's Assets pane?"

    def __init__(self, options: Options, clock: Clock | None = None, name: str = "natnet-head") -> None:
        super().__init__(options, clock, name)

    def _target(self) -> str:
        return f"head rigid body {self.options.rigid_body_id}"

    def _sample(self, frame: nn.FrameOfData, t: float) -> tuple[HeadPoseSample, bool]:
        rb = frame.rigid_body(self.options.rigid_body_id)
        if rb is None or not rb.tracking_valid:
            return HeadPoseSample.lost(t), False
        values = (*rb.position_m, *rb.orientation)
        if not all(math.isfinite(v) for v in values) or sum(v * v for v in rb.orientation) < 1e-12:
            return HeadPoseSample.lost(t), False
        point, q = head_pose_world(rb.position_m, rb.orientation, self.options)
        return HeadPoseSample(t, point, q, True), True


def create(options: Options, clock: Clock) -> NatNetHeadPose:
    return NatNetHeadPose(options, clock)


def probe() -> str | None:
    return None
