"""The pupil detector (paper 000, section II.b: threshold, erosion and dilation, connected
components, shape filter, least-squares ellipse) on synthetic near-eye IR images from
``sim.eye_images`` with known pupil ellipses: centre error, lids over the pupil, glints on its
edge, closed eyes, image sizes, ROI and parameter checks; the glint nearest the pupil (the
camera LED's corneal reflection). And the renderer's own promises, its physical glint too."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from backend.gaze.pupil import PupilFit, PupilParams, detect_pupil, draw_fit
from sim.eye_images import DEFAULT_LED_MM, EyeImageParams, EyeTruth, Glint, render_eye, synthetic_set


def _err(fit: PupilFit, truth: EyeTruth) -> float:
    return math.hypot(fit.x_px - truth.x_px, fit.y_px - truth.y_px)


def _clean(**changes: object) -> EyeImageParams:
    """A plain open eye at 320 x 240: pupil radius 15 px, slightly off-axis gaze."""
    base = EyeImageParams(
        yaw_deg=12.0,
        pitch_deg=-6.0,
        pupil_radius_px=15.0,
        iris_radius_px=45.0,
        upper_lid_y=40.0,
        lower_lid_y=200.0,
        lid_corner_y=120.0,
        noise_sigma=3.0,
        blur_sigma_px=0.8,
        glints=(),
    )
    return replace(base, **changes)  # type: ignore[arg-type]


def _render(p: EyeImageParams, seed: int = 0) -> tuple[np.ndarray, EyeTruth]:
    return render_eye(p, np.random.default_rng(seed))


# -- the renderer ----------------------------------------------------------------------------
def test_renderer_is_deterministic_and_its_truth_is_the_drawn_ellipse() -> None:
    a = synthetic_set(3, seed=7)
    b = synthetic_set(3, seed=7)
    for (ia, ta, _), (ib, tb, _) in zip(a, b, strict=True):
        assert ia.dtype == np.uint8 and ia.shape == (240, 320)
        assert np.array_equal(ia, ib) and ta == tb
    assert not np.array_equal(a[0][0], synthetic_set(1, seed=8)[0][0])
    # a longer set starts with the shorter one
    assert np.array_equal(synthetic_set(4, seed=7)[2][0], a[2][0])
    # the pupil is the dark ellipse at the truth: its inside is dark, a ring outside is not
    img, truth = _render(_clean(noise_sigma=0.0))
    yy, xx = np.mgrid[0:240, 0:320]
    r = np.hypot(xx - truth.x_px, yy - truth.y_px)
    assert img[r < 0.4 * truth.minor_px].mean() < 40
    assert img[(r > 0.6 * truth.major_px) & (r < 0.9 * truth.major_px)].mean() > 80
    assert truth.visible_fraction == pytest.approx(1.0)
    # a frontal gaze images the pupil as a circle; an oblique one foreshortens it
    frontal = _clean(yaw_deg=0.0, pitch_deg=0.0).pupil_ellipse()
    assert frontal[2] == pytest.approx(frontal[3])
    oblique = _clean(yaw_deg=40.0, pitch_deg=0.0).pupil_ellipse()
    assert oblique[3] / oblique[2] == pytest.approx(math.cos(math.radians(40.0)))
    assert oblique[4] == pytest.approx(90.0)  # looking right: the major axis is vertical


def test_renderer_sizes_closed_eyes_and_bad_params() -> None:
    for size, shape in (("640x480", (480, 640)), ((384, 288), (288, 384))):
        img, truth, params = synthetic_set(1, seed=1, size=size)[0]
        assert img.shape == shape and params.width == shape[1]
    img, truth = _render(_clean(closed=True))
    assert truth.closed and math.isnan(truth.x_px) and truth.visible_fraction == 0.0
    with pytest.raises(ValueError, match="size"):
        synthetic_set(1, size="100x100")
    with pytest.raises(ValueError, match="pupil_radius_px"):
        _clean(pupil_radius_px=50.0, iris_radius_px=40.0)
    with pytest.raises(ValueError, match=">= 16"):
        _clean(width=8)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def test_the_rendered_glint_obeys_the_law_of_reflection_on_the_corneal_sphere() -> None:
    for led, yaw, pitch in ((DEFAULT_LED_MM, 12.0, -6.0), ((-20.0, 8.0, 35.0), -20.0, 10.0)):
        p = _clean(led_mm=led, yaw_deg=yaw, pitch_deg=pitch)
        gx, gy = p.corneal_reflection() or (math.nan, math.nan)
        # back to mm on the sphere (the orthographic camera loses z: the visible half's z)
        ppm = p.px_per_mm()
        assert ppm == pytest.approx(p.pupil_sphere_radius_px / 10.5)
        centre = 5.3 * np.array(p.gaze())
        x, y = (gx - p.eye_x) / ppm, (gy - p.eye_y) / ppm
        z = centre[2] + math.sqrt(7.8**2 - (x - centre[0]) ** 2 - (y - centre[1]) ** 2)
        point = np.array([x, y, z])
        normal = _unit(point - centre)
        to_led, to_camera = _unit(np.array(led) - point), np.array([0.0, 0.0, 1.0])
        # the normal bisects the directions to the LED and to the camera
        assert np.allclose(normal, _unit(to_led + to_camera), atol=1e-6)
        img, truth = _render(p)
        assert (truth.cr_x_px, truth.cr_y_px) == pytest.approx((gx, gy))
        assert img[int(round(gy)), int(round(gx))] > 200  # drawn there
    # a far LED on the camera's axis is mirrored where the normal faces the camera: straight in
    # front of the cornea's centre, whichever way the eye looks
    frontal = _clean(led_mm=(0.0, 0.0, 1e6), yaw_deg=20.0, pitch_deg=0.0)
    cr = frontal.corneal_reflection()
    assert cr is not None
    centre_x = frontal.eye_x + 5.3 * frontal.px_per_mm() * math.sin(math.radians(20.0))
    assert cr == pytest.approx((centre_x, frontal.eye_y), abs=1e-4)
    # pupil minus glint grows with the eye's rotation (why glints help)
    still, turned = _clean(led_mm=DEFAULT_LED_MM, yaw_deg=0.0), _clean(led_mm=DEFAULT_LED_MM, yaw_deg=20.0)
    d0 = still.pupil_ellipse()[0] - (still.corneal_reflection() or (math.nan,))[0]
    d1 = turned.pupil_ellipse()[0] - (turned.corneal_reflection() or (math.nan,))[0]
    assert d0 == pytest.approx(0.0, abs=1e-9) and d1 > 10.0
    # no LED, a closed eye, or a reflection beyond the limbus: no glint in the truth
    assert math.isnan(_render(_clean())[1].cr_x_px)
    assert math.isnan(_render(_clean(led_mm=DEFAULT_LED_MM, closed=True))[1].cr_x_px)
    assert _clean(led_mm=(0.0, 60.0, 20.0), iris_radius_px=20.0).corneal_reflection() is None
    with pytest.raises(ValueError, match="led_mm"):
        _clean(led_mm=(0.0, 0.0, 5.0))  # inside the cornea


# -- the detector on the synthetic set ----------------------------------------------------------
def test_centre_error_on_the_synthetic_set() -> None:
    data = synthetic_set(60, seed=11)
    errors, missed, false = [], 0, 0
    for img, truth, _ in data:
        fit = detect_pupil(img)
        if truth.closed:
            false += fit is not None
        elif fit is None:
            missed += 1
        else:
            errors.append(_err(fit, truth))
            assert 0.0 <= fit.confidence <= 1.0
    open_eyes = sum(not t.closed for _, t, _ in data)
    assert float(np.median(errors)) <= 0.5  # issue 7's target
    assert len(errors) >= 0.8 * open_eyes  # lids over half the pupil and slits are in the set
    assert false == 0


def test_a_clean_eye_gives_its_ellipse_to_a_fraction_of_a_pixel() -> None:
    img, truth = _render(_clean())
    fit = detect_pupil(img)
    assert fit is not None
    assert _err(fit, truth) < 0.3
    assert fit.major_px == pytest.approx(truth.major_px, abs=1.0)
    assert fit.minor_px == pytest.approx(truth.minor_px, abs=1.0)
    assert fit.confidence > 0.7
    assert fit.diameter_px == pytest.approx(0.5 * (fit.major_px + fit.minor_px))
    # an oblique pupil: the major axis's angle too
    img, truth = _render(_clean(yaw_deg=35.0, pitch_deg=20.0))
    fit = detect_pupil(img)
    assert fit is not None and _err(fit, truth) < 0.3
    d_angle = abs((fit.angle_deg - truth.angle_deg + 90.0) % 180.0 - 90.0)
    assert d_angle < 5.0
    assert 0.0 <= fit.angle_deg < 180.0


def test_a_lid_over_the_top_of_the_pupil_still_gives_its_centre() -> None:
    # the upper lid's edge 6 px below the top of a 15 px radius pupil; with a mascara line
    p = _clean(yaw_deg=0.0, pitch_deg=0.0, pupil_radius_px=15.0, mascara_px=3.0)
    cx, cy = p.pupil_ellipse()[:2]
    for cover_px, mascara in ((6.0, 0.0), (8.0, 3.0)):
        q = replace(p, upper_lid_y=cy - 15.0 + cover_px, lid_corner_y=cy + 5.0, mascara_px=mascara)
        img, truth = _render(q)
        assert truth.visible_fraction < 0.9
        fit = detect_pupil(img)
        assert fit is not None, f"lid {cover_px} px over the pupil"
        assert _err(fit, truth) < 1.0
        assert fit.major_px == pytest.approx(truth.major_px, abs=2.0)  # the whole pupil, not its visible part
    # the fitted centre is below the visible blob's centroid (which the lid pushes down)
    assert fit.y_px < cy + 0.5


def test_glints_on_the_pupils_edge_and_inside_it_do_not_move_the_centre() -> None:
    p = _clean()
    cx, cy, major, _, _ = p.pupil_ellipse()
    r = major / 2
    glints = (
        Glint(cx + r, cy, 3.0, 250.0),  # on the boundary
        Glint(cx - r * 0.7, cy - r * 0.7, 2.5, 245.0),  # on the boundary
        Glint(cx + 2.0, cy + 3.0, 3.0, 255.0),  # inside
        Glint(cx - 2.5 * r, cy + r, 2.0, 240.0),  # on the iris
    )
    img, truth = _render(replace(p, glints=glints))
    fit = detect_pupil(img)
    assert fit is not None
    assert _err(fit, truth) < 0.5
    assert fit.major_px == pytest.approx(truth.major_px, abs=1.5)


def test_closed_eyes_and_images_without_a_pupil_give_none() -> None:
    for seed in range(6):
        rng = np.random.default_rng(seed)
        p = EyeImageParams.sample(rng, (320, 240), closed=True)
        img, truth = render_eye(p, rng)
        assert truth.closed
        assert detect_pupil(img) is None, f"closed eye {seed}"
    flat = np.full((240, 320), 128, np.uint8)
    assert detect_pupil(flat) is None
    noise = np.random.default_rng(0).integers(0, 256, (240, 320)).astype(np.uint8)
    assert detect_pupil(noise) is None
    # a dark bar (an eyebrow, a lid crease) is dark but no ellipse
    bar = flat.copy()
    bar[100:112, 20:300] = 20
    assert detect_pupil(bar) is None


@pytest.mark.parametrize(("size", "n"), [("640x480", 12), ("384x288", 20)])
def test_other_image_sizes_with_the_same_default_params(size: str, n: int) -> None:
    data = synthetic_set(n, seed=3, size=size)
    errors = [_err(f, t) for img, t, _ in data if not t.closed and (f := detect_pupil(img)) is not None]
    open_eyes = sum(not t.closed for _, t, _ in data)
    assert len(errors) >= 0.75 * open_eyes
    assert float(np.median(errors)) <= 0.5


def test_the_led_glint_is_found_to_a_fraction_of_a_pixel_on_a_seeded_set() -> None:
    # the seeded draw's eyes and LEDs, the random distractor spots left out (the detector
    # reports the spot nearest the pupil: a distractor nearer than the LED's is its answer)
    errors, cases = [], 0
    for _, truth0, p in synthetic_set(80, seed=5):
        if truth0.closed or math.isnan(truth0.cr_x_px):
            continue
        img, truth = _render(replace(p, glints=()), seed=1)
        fit = detect_pupil(img)
        if fit is None:
            continue
        cases += 1
        if fit.has_cr:
            assert 0.0 < fit.cr_confidence <= 1.0
            errors.append(math.hypot(fit.cr_x_px - truth.cr_x_px, fit.cr_y_px - truth.cr_y_px))
        else:
            assert math.isnan(fit.cr_x_px) and fit.cr_confidence == 0.0
    assert cases >= 40
    good = [e for e in errors if e <= 1.0]
    assert len(good) >= 0.85 * cases  # found, within a pixel
    assert float(np.median(good)) <= 0.2  # sub-pixel: intensity-weighted centroid


def test_no_glint_without_one_and_a_highlight_too_large_is_no_glint() -> None:
    img, _ = _render(_clean())
    fit = detect_pupil(img)
    assert fit is not None and not fit.has_cr
    assert math.isnan(fit.cr_x_px) and math.isnan(fit.cr_y_px) and fit.cr_confidence == 0.0
    cx, cy = _clean().pupil_ellipse()[:2]
    # a bright spot 14-34 px across near the pupil (a sclera highlight, a reflection off
    # glasses) is wider than any glint at 320 x 240 (12 px): none
    for radius in (6.0, 9.0, 14.0):
        img, _ = _render(_clean(glints=(Glint(cx + 25.0, cy - 10.0, radius, 245.0),)))
        fit = detect_pupil(img)
        assert fit is not None and not fit.has_cr, f"highlight of radius {radius} px"
    # beside the LED's glint, the glint is still found; and it is the nearest spot that wins
    lit = _clean(led_mm=DEFAULT_LED_MM)
    img, truth = _render(replace(lit, glints=(Glint(cx + 30.0, cy - 15.0, 12.0, 245.0),)))
    fit = detect_pupil(img)
    assert fit is not None and fit.has_cr
    assert math.hypot(fit.cr_x_px - truth.cr_x_px, fit.cr_y_px - truth.cr_y_px) < 0.5
    far = Glint(cx - 40.0, cy + 5.0, 2.0, 250.0)
    img, truth = _render(replace(lit, glints=(far,)))
    fit = detect_pupil(img)
    assert fit is not None and math.hypot(fit.cr_x_px - truth.cr_x_px, fit.cr_y_px - truth.cr_y_px) < 0.5
    near = Glint(cx + 6.0, cy - 4.0, 2.0, 250.0)
    img, truth = _render(replace(lit, glints=(near,)))
    fit = detect_pupil(img)
    assert fit is not None and math.hypot(fit.cr_x_px - near.x, fit.cr_y_px - near.y) < 0.5
    # the glint search can be switched off
    fit = detect_pupil(img, PupilParams(cr_search_frac=0.0, cr_search_pupil_radii=0.0))
    assert fit is not None and not fit.has_cr


def test_bgr_input_roi_and_a_fixed_threshold() -> None:
    img, truth = _render(_clean())
    grey_fit = detect_pupil(img)
    bgr_fit = detect_pupil(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    assert grey_fit is not None and bgr_fit is not None
    assert bgr_fit.x_px == pytest.approx(grey_fit.x_px) and bgr_fit.y_px == pytest.approx(grey_fit.y_px)
    # an ROI around the pupil: full-image coordinates back
    x0, y0 = int(truth.x_px) - 50, int(truth.y_px) - 40
    roi_fit = detect_pupil(img, roi=(x0, y0, 100, 80))
    assert roi_fit is not None and _err(roi_fit, truth) < 0.3
    assert detect_pupil(img, PupilParams(roi=(x0, y0, 100, 80))) == roi_fit
    # an ROI away from the pupil finds nothing there
    far = (0, 0, 60, 60) if truth.x_px > 100 else (250, 170, 60, 60)
    assert detect_pupil(img, roi=far) is None
    # a fixed threshold between the pupil (about 25) and the iris (about 110) works; one below
    # the pupil's grey level finds nothing
    fixed = detect_pupil(img, PupilParams(threshold=60))
    assert fixed is not None and _err(fixed, truth) < 0.3
    assert detect_pupil(img, PupilParams(threshold=5)) is None


def test_confidence_falls_with_a_poorer_view() -> None:
    clean_img, _ = _render(_clean())
    p = _clean(yaw_deg=0.0, pitch_deg=0.0)
    cy = p.pupil_ellipse()[1]
    covered_img, _ = _render(replace(p, upper_lid_y=cy - 3.0, lid_corner_y=cy + 5.0))
    clean = detect_pupil(clean_img)
    covered = detect_pupil(covered_img)
    assert clean is not None and covered is not None
    assert covered.confidence < clean.confidence
    assert covered.support < clean.support


def test_detection_is_deterministic_and_draw_fit_marks_the_image() -> None:
    img, _ = _render(_clean(glints=(Glint(150.0, 110.0, 2.0),)))
    a, b = detect_pupil(img), detect_pupil(img)
    assert a == b and a is not None
    view = draw_fit(img, a, roi=(10, 10, 300, 220))
    assert view.shape == (240, 320, 3) and view.dtype == np.uint8
    assert (view[:, :, 1] > view[:, :, 0]).any()  # the green ellipse
    assert draw_fit(img, None).shape == (240, 320, 3)


def test_bad_params_and_images_are_refused_with_a_reason() -> None:
    with pytest.raises(ValueError, match="threshold"):
        PupilParams(threshold=300)
    with pytest.raises(ValueError, match="open_kernel_px"):
        PupilParams(open_kernel_px=-1)
    with pytest.raises(ValueError, match="diameter"):
        PupilParams(min_diameter_frac=0.5, max_diameter_frac=0.2)
    with pytest.raises(ValueError, match="min_axis_ratio"):
        PupilParams(min_axis_ratio=0.0)
    with pytest.raises(ValueError, match="roi"):
        PupilParams(roi=(0, 0, 4, 4))
    with pytest.raises(ValueError, match="auto_levels"):
        PupilParams(auto_levels=())
    with pytest.raises(ValueError, match="cr_max_diameter_frac"):
        PupilParams(cr_max_diameter_frac=0.0)
    with pytest.raises(ValueError, match="glint window"):
        PupilParams(cr_search_frac=2.0)
    img = np.zeros((240, 320), np.uint8)
    with pytest.raises(ValueError, match="uint8"):
        detect_pupil(img.astype(np.float32))
    with pytest.raises(ValueError, match="shape"):
        detect_pupil(np.zeros((240, 320, 2), np.uint8))
    with pytest.raises(ValueError, match="too small"):
        detect_pupil(np.zeros((8, 8), np.uint8))
    with pytest.raises(ValueError, match="outside"):
        detect_pupil(img, roi=(400, 10, 50, 50))
