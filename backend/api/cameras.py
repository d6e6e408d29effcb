"""The camera-calibration wizard's API (paper 002 eq. 12): upload pictures of a chessboard,
get the intrinsics, distortion and reprojection error with the detected corners drawn on
each picture, then accept or reject. A refused upload stores nothing."""

from __future__ import annotations

import datetime as dt
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Annotated, Any

import cv2
import numpy as np
from fastapi import APIRouter, File, Form, UploadFile
from fastapi.responses import Response
from pydantic import BaseModel

from backend.api.deps import DataDirDep, StoreDep
from backend.errors import InputDataError, NotFoundError
from backend.study.cameras import CameraCalibrationRecord
from backend.tracking.camera import calibrate_from_chessboards

router = APIRouter(tags=["cameras"])

MAX_PICTURES = 60
MAX_PICTURE_BYTES = 20 * 1024 * 1024
# What the wizard calls a good fit [px]: below GOOD the intrinsics are sound; above FAIR, redo.
GOOD_RMS_PX, FAIR_RMS_PX = 0.5, 1.0


class PictureOut(BaseModel):
    index: int
    name: str
    found: bool
    rms_px: float | None
    url: str


class CameraCalibrationOut(BaseModel):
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
    distortion: list[float]
    rms_px: float
    verdict: str
    board: dict[str, Any]
    pictures: list[PictureOut]

    @staticmethod
    def of(r: CameraCalibrationRecord) -> CameraCalibrationOut:
        verdict = "good" if r.rms_px < GOOD_RMS_PX else "fair" if r.rms_px < FAIR_RMS_PX else "poor"
        return CameraCalibrationOut(
            id=r.id,
            camera=r.camera,
            created_at=r.created_at,
            status=r.status,
            width_px=r.width_px,
            height_px=r.height_px,
            fx_px=r.fx_px,
            fy_px=r.fy_px,
            u0_px=r.u0_px,
            v0_px=r.v0_px,
            distortion=r.distortion,
            rms_px=r.rms_px,
            verdict=verdict,
            board=r.board,
            pictures=[
                PictureOut(
                    index=p["index"],
                    name=p["name"],
                    found=p["found"],
                    rms_px=p["rms_px"],
                    url=f"/api/v1/camera-calibrations/{r.id}/pictures/{p['index']}.jpg",
                )
                for p in r.images
            ],
        )


def _pictures_dir(data_dir: Path, calibration_id: int) -> Path:
    return data_dir / "camera-calibrations" / str(calibration_id)


def _decode(raw: bytes, name: str) -> np.ndarray:
    if not raw:
        raise InputDataError(f"picture {name!r} is empty: choose the picture files again")
    image = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise InputDataError(f"picture {name!r} is not an image OpenCV can read (use PNG or JPEG)")
    if min(image.shape[:2]) < 32:
        raise InputDataError(
            f"picture {name!r} is {image.shape[1]} x {image.shape[0]} px: too small to show a chessboard"
        )
    return np.asarray(image)


@router.post(
    "/camera-calibrations", response_model=CameraCalibrationOut, status_code=201, summary="Calibrate a camera"
)
async def calibrate(
    store: StoreDep,
    data_dir: DataDirDep,
    pictures: Annotated[
        list[UploadFile], File(description="3 or more pictures of the chessboard, PNG or JPEG")
    ],
    columns: Annotated[int, Form(ge=2, le=50, description="inner corners along the board's width")] = 9,
    rows: Annotated[int, Form(ge=2, le=50, description="inner corners along the board's height")] = 6,
    square_mm: Annotated[float, Form(gt=0, le=1000, description="the side of one square")] = 25.0,
    camera: Annotated[str, Form(min_length=1, max_length=64)] = "eye camera",
) -> CameraCalibrationOut:
    if len(pictures) > MAX_PICTURES:
        raise InputDataError(f"at most {MAX_PICTURES} pictures at a time; 10-20 at varied angles are plenty")
    names: list[str] = []
    images: list[np.ndarray] = []
    for up in pictures:
        raw = await up.read(MAX_PICTURE_BYTES + 1)
        name = up.filename or f"picture {len(names) + 1}"
        if len(raw) > MAX_PICTURE_BYTES:
            raise InputDataError(f"picture {name!r} is larger than {MAX_PICTURE_BYTES // 2**20} MiB")
        names.append(name)
        images.append(_decode(raw, name))
    try:
        result = calibrate_from_chessboards(images, (columns, rows), square_mm, skip_unusable=True)
    except InputDataError as exc:
        # The library counts pictures from 0; the clinician chose them by name.
        text = str(exc)
        for i, name in enumerate(names):
            text = text.replace(f"image {i}:", f"{name!r}:").replace(f"image {i} ", f"{name!r} ")
        raise InputDataError(text) from None
    summaries = []
    for im, name in zip(result.images, names, strict=True):
        s = im.summary()
        summaries.append({"index": s["index"], "name": name, "found": s["found"], "rms_px": s["rms_px"]})
    cam = result.camera
    # The pictures with their corners drawn are written first, into a temporary folder that is
    # renamed into place once the row exists: a failure leaves neither half.
    staging = Path(tempfile.mkdtemp(prefix=".camera-", dir=_ensure(data_dir / "camera-calibrations")))
    try:
        for im, image in zip(result.images, images, strict=True):
            drawn = image.copy()
            if im.corners_px is not None:
                corners = im.corners_px.reshape(-1, 1, 2).astype(np.float32)
                cv2.drawChessboardCorners(drawn, (columns, rows), corners, True)
            ok, jpeg = cv2.imencode(".jpg", drawn, [cv2.IMWRITE_JPEG_QUALITY, 85])
            if not ok:
                raise InputDataError("a picture could not be encoded for display")
            (staging / f"{im.index}.jpg").write_bytes(jpeg.tobytes())
        record = store.cameras.add(
            camera,
            size_px=(cam.width_px, cam.height_px),
            intrinsics_px=(cam.fx_px, cam.fy_px, cam.u0_px, cam.v0_px),
            distortion=list(cam.distortion),
            rms_px=result.rms_px,
            board={**result.board(), "columns": columns, "rows": rows},
            images=summaries,
        )
        os.replace(staging, _pictures_dir(data_dir, record.id))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return CameraCalibrationOut.of(record)


def _ensure(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


@router.get(
    "/camera-calibrations", response_model=list[CameraCalibrationOut], summary="Stored camera calibrations"
)
def list_calibrations(store: StoreDep, camera: str | None = None) -> list[CameraCalibrationOut]:
    return [CameraCalibrationOut.of(r) for r in store.cameras.list(camera)]


@router.get("/camera-calibrations/{calibration_id}", response_model=CameraCalibrationOut)
def get_calibration(calibration_id: int, store: StoreDep) -> CameraCalibrationOut:
    return CameraCalibrationOut.of(store.cameras.get(calibration_id))


@router.get(
    "/camera-calibrations/{calibration_id}/pictures/{index}.jpg",
    response_class=Response,
    summary="A picture with the detected corners drawn on it",
)
def picture(calibration_id: int, index: int, store: StoreDep, data_dir: DataDirDep) -> Response:
    record = store.cameras.get(calibration_id)
    path = _pictures_dir(data_dir, record.id) / f"{index}.jpg"
    if index < 0 or not path.is_file():
        raise NotFoundError(f"camera calibration {calibration_id} has no picture {index}")
    return Response(path.read_bytes(), media_type="image/jpeg", headers={"Cache-Control": "max-age=3600"})


@router.post("/camera-calibrations/{calibration_id}/accept", response_model=CameraCalibrationOut)
def accept(calibration_id: int, store: StoreDep) -> CameraCalibrationOut:
    record = store.cameras.get(calibration_id)
    if not math.isfinite(record.rms_px) or record.rms_px >= 5.0:
        raise InputDataError(
            f"an RMS reprojection error of {record.rms_px:.2f} px is too large to use: take new pictures"
        )
    return CameraCalibrationOut.of(store.cameras.set_status(calibration_id, "accepted"))


@router.post("/camera-calibrations/{calibration_id}/reject", response_model=CameraCalibrationOut)
def reject(calibration_id: int, store: StoreDep) -> CameraCalibrationOut:
    return CameraCalibrationOut.of(store.cameras.set_status(calibration_id, "rejected"))
