from __future__ import annotations

import numpy as np

from backend.calibration.features import FeatureMap
from backend.calibration.geometry import OutputTransform, estimate_viewpoint, version_vergence

from .synth import SynthParams, project_pupils


def _targets(n: int = 400, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.array([-20.0, 20.0, 3.0]) + rng.random((n, 3)) * np.array([40.0, 20.0, 30.0])


def test_projective_round_trip() -> None:
    x = _targets()
    tr = OutputTransform.projective(np.array([0.0, 75.0, 25.0]), x)
    np.testing.assert_allclose(tr.inverse(tr.forward(x)), x, atol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(tr.axes, axis=1), 1.0)
    np.testing.assert_allclose(tr.axes @ tr.axes.T, np.eye(3), atol=1e-12)
    raw = OutputTransform.raw()
    np.testing.assert_array_equal(raw.inverse(raw.forward(x)), x)


def test_inverse_sd_matches_the_jacobian() -> None:
    x = _targets(5)
    tr = OutputTransform.projective(np.array([1.0, 70.0, 20.0]), x)
    t = tr.forward(x)
    sd_t = np.array([[0.01, 0.02, 0.0005]] * 5)
    sd = tr.inverse_sd(t, sd_t)
    for i in range(5):
        jac = np.empty((3, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1e-7
            jac[:, k] = (tr.inverse((t[i] + e)[None])[0] - tr.inverse((t[i] - e)[None])[0]) / 2e-7
        cov = jac @ np.diag(sd_t[i] ** 2) @ jac.T
        np.testing.assert_allclose(sd[i], np.sqrt(np.diag(cov)), rtol=1e-5)


def test_viewpoint_found_for_ideal_eyes_and_not_for_linear_data() -> None:
    # Ideal geometry: pupils linear in the direction tangents of each eye (no camera
    # obliquity); the cyclopean point must come out near the head.
    x = _targets(600)
    head = np.array([0.0, 75.0, 25.0])
    ipd = 6.3
    pupils = []
    for sign in (-1.0, 1.0):
        eye = head + np.array([sign * ipd / 2, 0.0, 0.0])
        rel = x - eye
        d = -rel[:, 1]
        pupils.append(np.column_stack([100 + 200 * rel[:, 0] / d, 100 - 200 * rel[:, 2] / d]))
    fm = FeatureMap.fit(pupils[0], pupils[1])
    z = fm.z(pupils[0], pupils[1])
    vp = estimate_viewpoint(z, fm.design("linear", pupils[0], pupils[1], z), x)
    assert vp.identifiable
    # Only the viewpoint's depth is identifiable: sliding it sideways or up adds to the
    # direction tangents a multiple of the inverse depth, which the linear model absorbs.
    assert abs(vp.transform.eye_cm[1] - head[1]) < 0.5
    assert vp.rms_cm < 0.05 < vp.raw_rms_cm
    # Targets exactly linear in the pupils: the raw frame is as good; no viewpoint.
    lin = z @ np.array([[5.0, 0, 0], [0, 0, 4.0], [0, 3.0, 0], [0.1, 0.1, 0.1]]) + 10.0
    vp2 = estimate_viewpoint(z, fm.design("linear", pupils[0], pupils[1], z), lin)
    assert not vp2.identifiable and vp2.transform.kind == "raw"


def test_version_vergence_features() -> None:
    left = np.array([[10.0, 20.0]])
    right = np.array([[14.0, 18.0]])
    np.testing.assert_array_equal(version_vergence(left, right), [[12.0, 19.0, -4.0, 2.0]])


def test_synthetic_pupils_respond_to_depth() -> None:
    l1, r1 = project_pupils(SynthParams(), np.array([[0.0, 20.0, 18.0]]))
    l2, r2 = project_pupils(SynthParams(), np.array([[0.0, 40.0, 18.0]]))
    # Nearer target (larger y): the eyes converge, the pupils move towards each other.
    assert (l2 - r2)[0, 0] != (l1 - r1)[0, 0]
