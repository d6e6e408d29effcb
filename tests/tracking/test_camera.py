"""The eye camera: pinhole model (paper 002 eq. 12), angle offsets (eqs. 13-14), chessboard calibration."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from backend.errors import InputDataError
from backend.tracking.camera import (
    OPTICAL_FROM_EYE,
    PinholeCamera,
    angle_offsets,
    angle_offsets_exact,
    calibrate_from_chessboards,
    chessboard_object_points,
    eq14_alpha_beta,
)
from backend.tracking.spm import rotation

CAM = PinholeCamera(fx_px=610.0, fy_px=600.0, u0_px=322.5, v0_px=236.0, width_px=640, height_px=480)
CAM_DIST = PinholeCamera(610.0, 600.0, 322.5, 236.0, 640, 480, distortion=(-0.12, 0.05, 0.001, -0.0005, 0.0))


# -- eq. 12 ----------------------------------------------------------------------------------


def test_project_is_eq12() -> None:
    p = np.array([[0.1, -0.2, 2.0], [0.0, 0.0, 1.0], [-0.3, 0.1, 0.5]])
    uv = CAM.project(p)
    np.testing.assert_allclose(uv[:, 0], 610.0 * p[:, 0] / p[:, 2] + 322.5)
    np.testing.assert_allclose(uv[:, 1], 600.0 * p[:, 1] / p[:, 2] + 236.0)
    np.testing.assert_allclose(CAM.project(p[1]), CAM.principal_point_px)
    assert np.all(np.isnan(CAM.project([0.0, 0.0, -1.0])))  # behind the camera


@pytest.mark.parametrize("cam", [CAM, CAM_DIST], ids=["pinhole", "distorted"])
def test_unproject_inverts_project(cam: PinholeCamera) -> None:
    u, v = np.meshgrid(np.linspace(0, 639, 9), np.linspace(0, 479, 7))
    rays = cam.unproject(u.ravel(), v.ravel())
    np.testing.assert_allclose(rays[:, 2], 1.0)
    np.testing.assert_allclose(cam.project(rays * 3.0), np.stack([u.ravel(), v.ravel()], axis=1), atol=1e-6)
    assert cam.unproject(10.0, 20.0).shape == (3,)


def test_eye_and_optical_frames() -> None:
    # straight ahead (eye +x) is the optical axis; the eye's left (+y) is image left (u < u0);
    # up (+z) is image up (v < v0)
    np.testing.assert_allclose(OPTICAL_FROM_EYE @ [1, 0, 0], [0, 0, 1])
    assert CAM.project_eye([1.0, 0.2, 0.0])[0] < CAM.u0_px
    assert CAM.project_eye([1.0, 0.0, 0.2])[1] < CAM.v0_px
    assert np.linalg.det(OPTICAL_FROM_EYE) == pytest.approx(1.0)


def test_from_fovy() -> None:
    cam = PinholeCamera.from_fovy(640, 480, 60.0)
    assert cam.fy_px == pytest.approx(240.0 / math.tan(math.radians(30)))
    assert cam.principal_point_px == cam.image_centre_px == (319.5, 239.5)


def test_camera_is_validated() -> None:
    with pytest.raises(InputDataError, match="focal"):
        PinholeCamera(0.0, 1.0, 0, 0, 10, 10)
    with pytest.raises(InputDataError, match="distortion"):
        PinholeCamera(1.0, 1.0, 0, 0, 10, 10, distortion=(0.1,))


# -- eqs. 13-14 -----------------------------------------------------------------------------


def test_eq14_verbatim() -> None:
    alpha, beta = eq14_alpha_beta(CAM, 400.0, 300.0)
    assert alpha == pytest.approx(math.atan((400.0 - 322.5) / 610.0))
    assert beta == pytest.approx(math.atan(610.0 / 600.0 * math.sqrt(64.0**2 / (610.0**2 + 77.5**2))))
    assert eq14_alpha_beta(CAM, 400.0, 100.0)[1] > 0  # the paper's square root loses the sign


@pytest.mark.parametrize("u,v", [(322.5, 236.0), (500.0, 100.0), (20.0, 470.0), (640.0, 0.0), (100.0, 236.0)])
def test_offsets_bring_the_target_to_the_image_centre(u: float, v: float) -> None:
    for r_now in (np.eye(3), rotation((0.3, -0.2, 0.1))):
        ray_eye = OPTICAL_FROM_EYE.T @ CAM.unproject(u, v)  # the target's direction, camera frame
        target_base = r_now @ ray_eye
        for offsets in (angle_offsets(CAM, u, v), angle_offsets_exact(CAM, u, v)):
            r_new = r_now @ rotation(offsets)
            np.testing.assert_allclose(
                CAM.project_eye(r_new.T @ target_base), CAM.principal_point_px, atol=1e-9
            )


def test_paper_and_exact_offsets() -> None:
    # without distortion eq. 14 is exact everywhere (the Fick angles of the ray) ...
    for u, v in [(0.0, 0.0), (639.0, 479.0), (400.0, 120.0)]:
        np.testing.assert_allclose(angle_offsets(CAM, u, v), angle_offsets_exact(CAM, u, v), atol=1e-12)
    # ... with distortion they agree near the centre and part towards the edges
    near = np.subtract(angle_offsets(CAM_DIST, 332.5, 246.0), angle_offsets_exact(CAM_DIST, 332.5, 246.0))
    far = np.subtract(angle_offsets(CAM_DIST, 630.0, 470.0), angle_offsets_exact(CAM_DIST, 630.0, 470.0))
    assert np.abs(near).max() < 1e-5 and np.abs(far).max() > 1e-2
    # signs in the eye's convention: right of centre -> pan right (negative), below -> tilt down (positive)
    off = angle_offsets(CAM, 500.0, 400.0)
    assert off.pan_rad < 0 and off.tilt_rad > 0 and off.roll_rad == 0.0


# -- calibration from synthetic chessboards --------------------------------------------------

PATTERN = (9, 6)  # inner corners (columns, rows)
SQUARE_MM = 25.0
TRUE = PinholeCamera(fx_px=620.0, fy_px=610.0, u0_px=318.0, v0_px=245.0, width_px=640, height_px=480)


def _board_texture(px_per_square: int = 40, margin_squares: int = 1) -> tuple[np.ndarray, float]:
    """White-bordered board of (cols+1) x (rows+1) squares; returns it and the texture coordinate of
    the first inner corner (pixel-centre coordinates)."""
    cols, rows = PATTERN
    n_x, n_y = cols + 1, rows + 1
    s, m = px_per_square, margin_squares * px_per_square
    tex = np.full((n_y * s + 2 * m, n_x * s + 2 * m), 255, np.uint8)
    for j in range(n_y):
        for i in range(n_x):
            if (i + j) % 2 == 0:
                tex[m + j * s : m + (j + 1) * s, m + i * s : m + (i + 1) * s] = 0
    return tex, m + s - 0.5


def _render(rvec: np.ndarray, tvec: np.ndarray, rng: np.random.Generator, supersample: int = 2) -> np.ndarray:
    tex, first = _board_texture()
    s_px = 40.0
    h_t, w_t = tex.shape
    # the texture's corners in board millimetres (the first inner corner is the board origin)
    tex_corners = np.array([[-0.5, -0.5], [w_t - 0.5, -0.5], [w_t - 0.5, h_t - 0.5], [-0.5, h_t - 0.5]])
    board_mm = np.column_stack([(tex_corners - first) * SQUARE_MM / s_px, np.zeros(4)])
    k = TRUE.matrix.copy()
    k[:2] *= supersample
    k[0, 2] = supersample * TRUE.u0_px + (supersample - 1) / 2.0  # pixel centres of the fine grid
    k[1, 2] = supersample * TRUE.v0_px + (supersample - 1) / 2.0
    img_corners, _ = cv2.projectPoints(board_mm, rvec, tvec, k, np.zeros(5))
    h = cv2.getPerspectiveTransform(
        tex_corners.astype(np.float32), img_corners.reshape(4, 2).astype(np.float32)
    )
    size = (TRUE.width_px * supersample, TRUE.height_px * supersample)
    fine = cv2.warpPerspective(tex, h, size, flags=cv2.INTER_LINEAR, borderValue=(170,))
    img = cv2.resize(fine, (TRUE.width_px, TRUE.height_px), interpolation=cv2.INTER_AREA).astype(np.float64)
    img = cv2.GaussianBlur(img, (0, 0), 0.6) + rng.normal(0.0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _poses() -> list[tuple[np.ndarray, np.ndarray]]:
    cols, rows = PATTERN
    centre = np.array([(cols - 1) * SQUARE_MM / 2, (rows - 1) * SQUARE_MM / 2, 0.0])
    poses = []
    for ax, ay, az, dist, dx, dy in [
        (0.0, 0.0, 0.0, 520, 0, 0),
        (25, 0, 5, 560, 40, -20),
        (-25, 0, -5, 560, -40, 20),
        (0, 28, 10, 580, 30, 30),
        (0, -28, -10, 580, -30, -30),
        (20, 20, 30, 620, 60, -40),
        (-20, 20, -25, 600, -60, 40),
        (15, -25, 90, 650, 0, 0),
        (-18, -15, 170, 540, 20, 10),
        (30, -10, -40, 600, -50, -10),
    ]:
        r, _ = cv2.Rodrigues(np.radians([ax, ay, az]))
        tvec = np.array([dx, dy, dist], np.float64) - r @ centre  # the board's centre at (dx, dy, dist)
        poses.append((cv2.Rodrigues(r)[0].reshape(3), tvec))
    return poses


@pytest.fixture(scope="module")
def board_images() -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    return [_render(rvec, tvec, rng) for rvec, tvec in _poses()]


def test_rendered_corners_are_where_the_camera_puts_them(board_images: list[np.ndarray]) -> None:
    from backend.tracking.camera import detect_chessboard

    rvec, tvec = _poses()[0]
    expected, _ = cv2.projectPoints(
        chessboard_object_points(PATTERN, SQUARE_MM), rvec, tvec, TRUE.matrix, None
    )
    found = detect_chessboard(board_images[0], PATTERN)
    assert found is not None
    expected = expected.reshape(-1, 2)
    if np.linalg.norm(found[0] - expected[0]) > np.linalg.norm(found[0] - expected[-1]):
        found = found[::-1]  # the detector may number the corners from the other end
    assert np.abs(found - expected).max() < 0.3


def test_calibration_recovers_the_intrinsics(board_images: list[np.ndarray]) -> None:
    bgr = [cv2.cvtColor(im, cv2.COLOR_GRAY2BGR) for im in board_images]  # the eye's frames are BGR
    result = calibrate_from_chessboards(bgr, PATTERN, SQUARE_MM)
    cam = result.camera
    assert cam.fx_px == pytest.approx(TRUE.fx_px, rel=0.01)
    assert cam.fy_px == pytest.approx(TRUE.fy_px, rel=0.01)
    assert cam.u0_px == pytest.approx(TRUE.u0_px, rel=0.01)
    assert cam.v0_px == pytest.approx(TRUE.v0_px, rel=0.01)
    assert (cam.width_px, cam.height_px) == (640, 480)
    assert len(cam.distortion) == 5 and abs(cam.distortion[0]) < 0.05 and cam.distortion[4] == 0.0
    assert result.rms_px < 0.5
    assert len(result.images) == len(bgr) == result.used_images
    assert all(im.found and im.rms_px < 0.5 for im in result.images)
    assert all(c is not None and c.shape == (54, 2) for c in result.corners_px)
    assert result.per_image_rms_px == tuple(im.rms_px for im in result.images)
    # the overall RMS is the per-image errors pooled
    pooled = math.sqrt(np.mean(np.square(result.per_image_rms_px)))
    assert result.rms_px == pytest.approx(pooled, rel=1e-3)
    assert result.board() == {"inner_corners": [9, 6], "square_mm": 25.0}
    summary = result.images[0].summary()
    assert summary["found"] is True and len(summary["corners_px"]) == 54


def test_calibration_errors(board_images: list[np.ndarray]) -> None:
    blank = np.full((480, 640), 200, np.uint8)
    with pytest.raises(InputDataError, match="no chessboard corners .* found in image 2"):
        calibrate_from_chessboards(
            [board_images[0], board_images[1], blank, board_images[2]], PATTERN, SQUARE_MM
        )
    skipped = calibrate_from_chessboards(
        [board_images[0], board_images[1], blank, board_images[2]], PATTERN, SQUARE_MM, skip_unusable=True
    )
    assert [im.found for im in skipped.images] == [True, True, False, True]
    assert skipped.images[2].corners_px is None and math.isnan(skipped.images[2].rms_px)
    assert skipped.images[2].summary()["rms_px"] is None
    with pytest.raises(InputDataError, match="fewer than 3 usable images"):
        calibrate_from_chessboards(
            [board_images[0], blank, board_images[1]], PATTERN, SQUARE_MM, skip_unusable=True
        )
    with pytest.raises(InputDataError, match="differ in size"):
        calibrate_from_chessboards([board_images[0], board_images[1][:400]], PATTERN, SQUARE_MM)
    with pytest.raises(InputDataError, match="no images"):
        calibrate_from_chessboards([], PATTERN, SQUARE_MM)
    with pytest.raises(InputDataError, match="uint8"):
        calibrate_from_chessboards([board_images[0].astype(np.float32)], PATTERN, SQUARE_MM)
