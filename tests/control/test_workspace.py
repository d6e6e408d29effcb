"""The workspace plane (paper 001 sec. II-C, eq. 5): pixels -> Sigma_WS -> robot base, and the corner fit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.control.workspace import (
    WorkspaceFitError,
    WorkspacePlane,
    fit_plane_from_corners,
    kabsch,
)
from backend.errors import CalibrationError, InputDataError

SIZE_PX = (1280, 960)
SIZE_M = (0.40, 0.30)


def _upright_plane() -> WorkspacePlane:
    """A vertical board facing the participant (who sits at +y looking towards -y): its upper
    left corner, as they see it, at (20, 30, 31) cm; right is -x, down is -z."""
    return WorkspacePlane.from_axes((0.20, 0.30, 0.31), (-1, 0, 0), (0, 0, -1), SIZE_M, SIZE_PX)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _random_plane(rng: np.random.Generator) -> WorkspacePlane:
    r = _random_rotation(rng)
    return WorkspacePlane.from_axes(rng.uniform(-0.5, 0.5, 3), r[:, 0], r[:, 1], SIZE_M, SIZE_PX)


def test_the_corners_of_the_pixel_matrix_map_to_the_corners_of_the_plane() -> None:
    plane = _upright_plane()
    corners = plane.corners_base_m()
    expected = [(0.20, 0.30, 0.31), (-0.20, 0.30, 0.31), (-0.20, 0.30, 0.01), (0.20, 0.30, 0.01)]
    assert corners == pytest.approx(np.array(expected), abs=1e-12)
    assert plane.to_base(640, 480) == pytest.approx([0.0, 0.30, 0.16], abs=1e-12)
    assert plane.m_per_px == pytest.approx((0.40 / 1280, 0.30 / 960))


def test_sigma_ws_is_right_handed_with_z_into_the_plane_and_height_towards_the_viewer() -> None:
    plane = _upright_plane()
    r = plane.rotation
    assert np.cross(r[:, 0], r[:, 1]) == pytest.approx(r[:, 2])
    assert np.linalg.det(r) == pytest.approx(1.0)
    assert plane.normal_base == pytest.approx([0.0, 1.0, 0.0])  # towards the participant at +y
    hover = plane.to_base(640, 480, height_m=0.05)
    assert hover == pytest.approx([0.0, 0.35, 0.16], abs=1e-12)
    assert plane.to_base_cm(640, 480, 0.05) == pytest.approx((0.0, 35.0, 16.0))


def test_eq5_is_the_homogeneous_transform_of_the_fixation_group() -> None:
    rng = np.random.default_rng(1)
    plane = _random_plane(rng)
    x_px, y_px = 123.4, 567.8
    fg_ws = np.array([x_px * 0.40 / 1280, y_px * 0.30 / 960, 0.0, 1.0])
    assert plane.to_base(x_px, y_px) == pytest.approx((plane.T_base_ws @ fg_ws)[:3])


def test_to_base_and_from_base_round_trip() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        plane = _random_plane(rng)
        x, y = rng.uniform(0, 1280), rng.uniform(0, 960)
        h = rng.uniform(-0.1, 0.1)
        back = plane.from_base(plane.to_base(x, y, h))
        assert back == pytest.approx((x, y, h), abs=1e-9)
        p = rng.uniform(-1, 1, 3)
        assert plane.to_base(*plane.from_base(p)) == pytest.approx(p, abs=1e-12)


def test_contains_px_covers_the_pixel_matrix_edges_included() -> None:
    plane = _upright_plane()
    assert plane.contains_px(0, 0) and plane.contains_px(1280, 960) and plane.contains_px(640.5, 10)
    assert not plane.contains_px(-0.1, 10) and not plane.contains_px(10, 960.1)


def test_the_fit_recovers_the_plane_from_its_four_or_three_exact_corners() -> None:
    rng = np.random.default_rng(3)
    for n in (4, 3):
        truth = _random_plane(rng)
        fit = fit_plane_from_corners(truth.corners_base_m()[:n], SIZE_PX)
        assert fit.residual_rms_m < 1e-9 and fit.residual_max_m < 1e-9
        assert len(fit.errors_m) == n
        assert fit.plane.T_base_ws == pytest.approx(truth.T_base_ws, abs=1e-9)
        assert fit.plane.size_m == pytest.approx(SIZE_M)


def test_the_fit_from_noisy_touched_corners_maps_the_plane_within_the_touch_noise() -> None:
    rng = np.random.default_rng(4)
    sd_m = 0.001  # 1 mm per axis, a careful touch with a position-controlled arm
    for _ in range(10):
        truth = _random_plane(rng)
        touched = truth.corners_base_m() + rng.normal(0, sd_m, (4, 3))
        fit = fit_plane_from_corners(touched, SIZE_PX, tolerance_m=0.01)
        assert 0.0002 < fit.residual_rms_m < 0.004
        for x, y in ((0, 0), (640, 480), (1280, 960), (100, 900)):
            err = np.linalg.norm(fit.plane.to_base(x, y) - truth.to_base(x, y))
            assert err < 0.004, f"{err * 1000:.1f} mm at ({x}, {y}) px"
        # with the size known, too
        fit_known = fit_plane_from_corners(touched, SIZE_PX, size_m=SIZE_M)
        assert fit_known.plane.size_m == SIZE_M


def test_the_fit_catches_mirrored_corners_when_the_viewer_is_known() -> None:
    plane = _upright_plane()
    eyes = (0.0, 0.75, 0.25)
    corners = plane.corners_base_m()
    assert fit_plane_from_corners(corners, SIZE_PX, viewer_base_m=eyes).residual_max_m < 1e-9
    mirrored = corners[[1, 0, 3, 2]]  # right and left swapped
    with pytest.raises(WorkspaceFitError, match="mirrored"):
        fit_plane_from_corners(mirrored, SIZE_PX, viewer_base_m=eyes)


@pytest.mark.parametrize(
    ("corners", "match"),
    [
        (np.zeros((2, 3)), "3 or 4 touched corners"),
        (np.zeros((5, 3)), "3 or 4 touched corners"),
        (np.zeros((4, 2)), "3 or 4 touched corners"),
        (np.array([[0, 0, 0], [0.4, 0, 0], [0.4, 0.3, 0], [0, np.nan, 0]]), "finite"),
        (np.array([[0, 0, 0], [0.2, 0, 0], [0.4, 0, 0]]), "one line"),
        (np.array([[0, 0, 0], [0.2, 0, 0], [0.4, 0, 0], [0.6, 0, 0]]), "one line"),
        (np.array([[0, 0, 0], [0.4, 0, 0], [0.4, 0, 0], [0, 0.3, 0]]), "same point"),
        # a parallelogram: sides fine, diagonals 8 cm apart
        (np.array([[0, 0, 0], [0.4, 0, 0], [0.45, 0.3, 0], [0.05, 0.3, 0]]), "diagonals"),
        # a trapezoid: top and bottom differ
        (np.array([[0, 0, 0], [0.4, 0, 0], [0.45, 0.3, 0], [-0.05, 0.3, 0]]), "top and bottom"),
        (np.array([[0, 0, 0], [0.4, 0, 0], [0.4, 0.35, 0], [0, 0.3, 0]]), "left and right"),
        # three corners without a right angle at the upper right
        (np.array([[0, 0, 0], [0.4, 0, 0], [0.45, 0.3, 0]]), "right angle"),
        # one corner lifted 5 cm: a twist of 12.5 mm at every corner
        (np.array([[0, 0, 0], [0.4, 0, 0], [0.4, 0.3, 0.05], [0, 0.3, 0]]), "not in one plane"),
    ],
)
def test_degenerate_or_contradictory_corners_raise_a_clear_error(corners: np.ndarray, match: str) -> None:
    with pytest.raises(WorkspaceFitError, match=match) as info:
        fit_plane_from_corners(corners, SIZE_PX)
    assert isinstance(info.value, CalibrationError)


def test_corners_that_contradict_the_configured_size_are_refused() -> None:
    corners = _upright_plane().corners_base_m()
    with pytest.raises(WorkspaceFitError, match="configured width"):
        fit_plane_from_corners(corners, SIZE_PX, size_m=(0.45, 0.30))
    fit_plane_from_corners(corners, SIZE_PX, size_m=(0.405, 0.30))  # within 1 cm


def test_bad_configuration_is_refused() -> None:
    with pytest.raises(InputDataError, match="perpendicular"):
        WorkspacePlane.from_axes((0, 0, 0), (1, 0, 0), (1, 1, 0), SIZE_M, SIZE_PX)
    with pytest.raises(InputDataError, match="non-zero"):
        WorkspacePlane.from_axes((0, 0, 0), (0, 0, 0), (0, 1, 0), SIZE_M, SIZE_PX)
    with pytest.raises(InputDataError, match="size_px"):
        WorkspacePlane.from_axes((0, 0, 0), (1, 0, 0), (0, 1, 0), SIZE_M, (0, 960))
    with pytest.raises(InputDataError, match="size_m"):
        WorkspacePlane.from_axes((0, 0, 0), (1, 0, 0), (0, 1, 0), (0.4, -0.3), SIZE_PX)
    shear = np.eye(4)
    shear[0, 1] = 0.1
    with pytest.raises(InputDataError, match="rigid"):
        WorkspacePlane(SIZE_PX, SIZE_M, shear)
    mirror = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(InputDataError, match="rigid"):
        WorkspacePlane(SIZE_PX, SIZE_M, mirror)
    with pytest.raises(InputDataError, match="finite"):
        _upright_plane().to_base(math.nan, 0)


def test_the_plane_round_trips_through_json() -> None:
    plane = _random_plane(np.random.default_rng(5))
    back = WorkspacePlane.from_json(plane.to_json())
    assert back.size_px == plane.size_px and back.size_m == plane.size_m
    assert back.T_base_ws == pytest.approx(plane.T_base_ws, abs=0)
    with pytest.raises(InputDataError):
        WorkspacePlane.from_json('{"size_px": [1, 2]}')
    with pytest.raises(InputDataError):
        WorkspacePlane.from_json("not json")


def test_kabsch_recovers_a_rigid_transform() -> None:
    rng = np.random.default_rng(6)
    r = _random_rotation(rng)
    t = rng.normal(size=3)
    p = rng.normal(size=(6, 3))
    r_fit, t_fit = kabsch(p, p @ r.T + t)
    assert r_fit == pytest.approx(r, abs=1e-10)
    assert t_fit == pytest.approx(t, abs=1e-10)
