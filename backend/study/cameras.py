"""Stored camera calibrations (the bionic eye's camera, paper 002 eq. 12): intrinsics,
distortion and how well they fit, per named camera, with at most one accepted at a time.

The pictures the wizard drew the detected corners on live beside the database
(``<data_dir>/camera-calibrations/<id>/``); the rows hold the numbers.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import dataclass
from typing import Any

from sqlalchemy import String, Text, select
from sqlalchemy.orm import Mapped, Session, mapped_column, sessionmaker

from backend.errors import ConflictError, InputDataError, NotFoundError
from backend.study.db import Base, utcnow

CAMERA_STATUSES = ("pending", "accepted", "rejected", "superseded")


class CameraCalibrationRow(Base):
    __tablename__ = "camera_calibrations"
    id: Mapped[int] = mapped_column(primary_key=True)
    camera: Mapped[str] = mapped_column(String(64), index=True)
    created_at: Mapped[dt.datetime]
    status: Mapped[str] = mapped_column(String(16))
    width_px: Mapped[int]
    height_px: Mapped[int]
    fx_px: Mapped[float]
    fy_px: Mapped[float]
    u0_px: Mapped[float]
    v0_px: Mapped[float]
    rms_px: Mapped[float]
    # OpenCV's distortion coefficients (k1, k2, p1, p2, k3), the chessboard and every picture's result.
    distortion_json: Mapped[str] = mapped_column(Text)
    board_json: Mapped[str] = mapped_column(Text)
    images_json: Mapped[str] = mapped_column(Text)


@dataclass(frozen=True)
class CameraCalibrationRecord:
    id: int
    camera: str
    created_at: dt.datetime
    status: str
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    u0_px: float
    v0_px: float
    rms_px: float
    distortion: list[float]
    board: dict[str, Any]
    images: list[dict[str, Any]]


class CameraCalibrationStore:
    def __init__(self, session_factory: sessionmaker[Session]) -> None:
        self._session = session_factory

    def add(
        self,
        camera: str,
        *,
        size_px: tuple[int, int],
        intrinsics_px: tuple[float, float, float, float],
        distortion: list[float],
        rms_px: float,
        board: dict[str, Any],
        images: list[dict[str, Any]],
    ) -> CameraCalibrationRecord:
        """Store a fitted calibration as pending (one transaction)."""
        camera = camera.strip()
        if not camera or len(camera) > 64:
            raise InputDataError("a camera needs a name of 1-64 characters")
        values = [*intrinsics_px, rms_px, *distortion]
        if not all(math.isfinite(float(v)) for v in values):
            raise InputDataError(
                "the calibration holds a non-finite number: it did not converge; nothing was stored"
            )
        fx, fy, u0, v0 = (float(v) for v in intrinsics_px)
        with self._session.begin() as s:
            row = CameraCalibrationRow(
                camera=camera,
                created_at=utcnow(),
                status="pending",
                width_px=int(size_px[0]),
                height_px=int(size_px[1]),
                fx_px=fx,
                fy_px=fy,
                u0_px=u0,
                v0_px=v0,
                rms_px=float(rms_px),
                distortion_json=json.dumps([float(d) for d in distortion]),
                board_json=json.dumps(board),
                images_json=json.dumps(images, allow_nan=False),
            )
            s.add(row)
            s.flush()
            return _record(row)

    def get(self, calibration_id: int) -> CameraCalibrationRecord:
        with self._session() as s:
            return _record(_row(s, calibration_id))

    def list(self, camera: str | None = None) -> list[CameraCalibrationRecord]:
        with self._session() as s:
            q = select(CameraCalibrationRow).order_by(CameraCalibrationRow.id)
            if camera is not None:
                q = q.where(CameraCalibrationRow.camera == camera)
            return [_record(r) for r in s.scalars(q)]

    def set_status(self, calibration_id: int, status: str) -> CameraCalibrationRecord:
        """Accept (the camera's previously accepted one becomes superseded) or reject."""
        if status not in ("accepted", "rejected"):
            raise InputDataError("a camera calibration is accepted or rejected")
        with self._session.begin() as s:
            row = _row(s, calibration_id)
            if row.status != "pending" and not (row.status == "accepted" and status == "rejected"):
                raise ConflictError(f"camera calibration {calibration_id} is already {row.status}")
            if status == "accepted":
                for other in s.scalars(
                    select(CameraCalibrationRow).where(
                        CameraCalibrationRow.camera == row.camera, CameraCalibrationRow.status == "accepted"
                    )
                ):
                    other.status = "superseded"
            row.status = status
            return _record(row)

    def accepted(self, camera: str) -> CameraCalibrationRecord | None:
        with self._session() as s:
            row = s.scalars(
                select(CameraCalibrationRow).where(
                    CameraCalibrationRow.camera == camera, CameraCalibrationRow.status == "accepted"
                )
            ).first()
            return None if row is None else _record(row)


def _row(s: Session, calibration_id: int) -> CameraCalibrationRow:
    row = s.get(CameraCalibrationRow, calibration_id)
    if row is None:
        raise NotFoundError(f"camera calibration {calibration_id} does not exist")
    return row


def _record(r: CameraCalibrationRow) -> CameraCalibrationRecord:
    return CameraCalibrationRecord(
        r.id,
        r.camera,
        r.created_at,
        r.status,
        r.width_px,
        r.height_px,
        r.fx_px,
        r.fy_px,
        r.u0_px,
        r.v0_px,
        r.rms_px,
        json.loads(r.distortion_json),
        json.loads(r.board_json),
        json.loads(r.images_json),
    )
