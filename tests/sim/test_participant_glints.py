"""The simulated participant's glints (issue 14 part 1): the law of reflection, the corneal cap,
and what makes them worth having: the pupil-glint vector hardly moves with the head."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.types import Vec3
from sim.participant import (
    HeadPose,
    NoiseParams,
    ParticipantParams,
    SimParticipant,
    corneal_reflection_point,
    project_glints,
    project_pupils,
)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


@pytest.mark.parametrize("light", [(1.0, -6.0, -3.0), (-2.0, -5.0, 1.0), (0.0, -8.0, -1.5)])
def test_the_reflection_point_obeys_the_law_of_reflection(light: tuple[float, float, float]) -> None:
    centre, radius, camera = (0.0, 0.0, 0.0), 0.78, (0.3, -6.0, -2.0)
    p = np.array(corneal_reflection_point(centre, radius, light, camera))
    n = _unit(p - np.array(centre))
    assert np.linalg.norm(p - centre) == pytest.approx(radius, abs=1e-12)
    to_light, to_camera = _unit(np.array(light) - p), _unit(np.array(camera) - p)
    # Equal angles on either side of the normal, in one plane with it.
    assert float(n @ to_light) == pytest.approx(float(n @ to_camera), abs=1e-9)
    assert float(np.cross(to_light, to_camera) @ n) == pytest.approx(0.0, abs=1e-9)
    assert float(n @ to_light) > 0  # on the side facing both


def test_every_sample_carries_both_glints_near_and_below_the_pupil() -> None:
    params = ParticipantParams.sample(2, noise=NoiseParams.zero())
    sp = SimParticipant(params, 2)
    s = None
    for k in range(120):
        s = sp.step(k / 120.0, Vec3(0.0, 30.0, 10.0))
    assert s is not None and s.left.has_cr and s.right.has_cr
    for obs in (s.left, s.right):
        # The LED is 15 mm below the camera: its glint sits below the pupil in the image.
        assert 5.0 < obs.cr_y_px - obs.y_px < 60.0
        assert abs(obs.cr_x_px - obs.x_px) < 20.0


def test_a_head_translation_moves_the_pupil_ten_times_more_than_the_pupil_glint_vector() -> None:
    params = ParticipantParams.sample(5)
    h0 = HeadPose.default(params)
    moved = HeadPose(Vec3(h0.position_cm.x + 0.1, h0.position_cm.y, h0.position_cm.z - 0.05))
    for target in [(0.0, 30.0, 10.0), (12.0, 35.0, 5.0), (-10.0, 40.0, 25.0)]:
        p0, p1 = project_pupils(params, h0, target), project_pupils(params, moved, target)
        g0, g1 = project_glints(params, h0, target), project_glints(params, moved, target)
        for a0, a1, b0, b1 in zip(p0, p1, g0, g1, strict=True):
            assert b0 is not None and b1 is not None
            pupil_shift = math.hypot(a1.x_px - a0.x_px, a1.y_px - a0.y_px)
            pccr_shift = math.hypot(
                (a1.x_px - b1.x_px) - (a0.x_px - b0.x_px), (a1.y_px - b1.y_px) - (a0.y_px - b0.y_px)
            )
            assert pupil_shift > 8.0 and pccr_shift < pupil_shift / 8.0, (pupil_shift, pccr_shift)


def test_a_reflection_beyond_the_corneal_cap_is_no_glint() -> None:
    narrow = ParticipantParams(cornea_cap_half_angle_deg=1.0)
    left, right = project_glints(narrow, HeadPose.default(narrow), (0.0, 30.0, 10.0))
    assert left is None and right is None
    wide = ParticipantParams()
    left, right = project_glints(wide, HeadPose.default(wide), (0.0, 30.0, 10.0))
    assert left is not None and right is not None
