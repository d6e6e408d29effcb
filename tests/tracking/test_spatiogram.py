"""Spatiograms and their SKL similarity (paper 002 eqs. 2-10): eq. 10 (a spatiogram's
similarity to itself is 1), symmetry, the range [0, 1], monotone decrease with colour and
position change, eq. 7 against eqs. 5-6, and the compiled kernels against NumPy."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from backend.tracking.spatiogram import (
    ColourBins,
    Scorer,
    as_3d,
    bin_image,
    blend,
    fit_codebook,
    kl_gaussians,
    make_grid,
    make_ring,
    similarity,
    skl_gaussians,
    spatiogram_reference,
)

BINS = {
    "hsv": ColourBins(),
    "hsv-v": ColourBins(nvc=3),
    "rgb": ColourBins(space="rgb", nh=4),
    "gray": ColourBins(space="gray", nv=16),
}


def _frame(seed: int, grey: bool = False) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    f = cv2.resize(small, (160, 120), interpolation=cv2.INTER_LINEAR)
    f = np.clip(f.astype(np.int16) + rng.integers(-20, 21, f.shape), 0, 255).astype(np.uint8)
    return cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) if grey else f


def _spatiogram(
    frame: np.ndarray, bins: ColourBins, cx: float, cy: float, hw: float, hh: float
) -> np.ndarray:
    grid = make_grid(2 * hw, 2 * hh)
    return spatiogram_reference(bin_image(frame, bins), bins.n_bins, cx, cy, hw, hh, grid)


@pytest.mark.parametrize("name", sorted(BINS))
def test_eq10_self_similarity_is_one(name: str) -> None:
    bins = BINS[name]
    for seed in range(3):
        f = _frame(seed, grey=bins.space == "gray")
        h = _spatiogram(f, bins, 70.0, 50.0, 15.0, 22.0)
        assert h[:, 0].sum() == pytest.approx(1.0)
        assert similarity(h, h) == pytest.approx(1.0, abs=1e-12)
        scorer = Scorer(bins, make_grid(30, 44))
        rho, _ = scorer.scores(
            as_3d(f), h, np.array([70.0]), np.array([50.0]), np.array([15.0]), np.array([22.0])
        )
        assert rho[0] == pytest.approx(1.0, abs=1e-9)


def test_eq10_holds_for_flat_kernel_and_any_floor() -> None:
    f = _frame(4)
    bins = BINS["hsv"]
    for kernel in ("flat", "taper"):
        for floor in (1e-4, 0.02, 0.5):
            grid = make_grid(20, 20, 100, kernel)  # type: ignore[arg-type]
            h = spatiogram_reference(bin_image(f, bins), bins.n_bins, 40, 40, 10, 10, grid, floor)
            assert similarity(h, h) == pytest.approx(1.0, abs=1e-12)


def test_symmetric_and_in_unit_interval() -> None:
    rng = np.random.default_rng(1)
    for name, bins in BINS.items():
        f = _frame(7, grey=name == "gray")
        for _ in range(20):
            a = _spatiogram(f, bins, *rng.uniform(20, 100, 2), *rng.uniform(5, 20, 2))
            b = _spatiogram(f, bins, *rng.uniform(20, 100, 2), *rng.uniform(5, 20, 2))
            s_ab, s_ba = similarity(a, b), similarity(b, a)
            assert s_ab == pytest.approx(s_ba, abs=1e-12)
            assert 0.0 <= s_ab <= 1.0 + 1e-12


def test_eq7_is_the_mean_of_the_two_kl_divergences() -> None:
    rng = np.random.default_rng(2)
    mu_a, mu_b = rng.normal(size=(50, 2)), rng.normal(size=(50, 2))
    la, lb = rng.normal(size=(50, 2, 2)), rng.normal(size=(50, 2, 2))
    cov_a = la @ la.transpose(0, 2, 1) + 0.1 * np.eye(2)
    cov_b = lb @ lb.transpose(0, 2, 1) + 0.1 * np.eye(2)
    skl = skl_gaussians(mu_a, cov_a, mu_b, cov_b)
    expected = 0.5 * (kl_gaussians(mu_a, cov_a, mu_b, cov_b) + kl_gaussians(mu_b, cov_b, mu_a, cov_a))
    np.testing.assert_allclose(skl, expected, rtol=1e-10, atol=1e-12)
    assert np.all(skl >= -1e-12)
    np.testing.assert_allclose(skl_gaussians(mu_a, cov_a, mu_a, cov_a), 0.0, atol=1e-12)


def _two_colour_patch(shift_hue: float = 0.0, offset: int = 0) -> np.ndarray:
    """A grey frame with a red-over-blue block; the block's hue is shifted or it moves."""
    f = np.full((100, 100, 3), 128, np.uint8)
    top = np.array([[[0, 200, 200]]], np.uint8)
    bottom = np.array([[[120, 200, 200]]], np.uint8)
    top[0, 0, 0] = int((top[0, 0, 0] + shift_hue) % 180)
    bottom[0, 0, 0] = int((bottom[0, 0, 0] + shift_hue) % 180)
    f[30:50, 30 + offset : 60 + offset] = cv2.cvtColor(top, cv2.COLOR_HSV2BGR)[0, 0]
    f[50:70, 30 + offset : 60 + offset] = cv2.cvtColor(bottom, cv2.COLOR_HSV2BGR)[0, 0]
    return f


def test_similarity_decreases_with_colour_change() -> None:
    bins = ColourBins(nh=16)
    ref = _spatiogram(_two_colour_patch(), bins, 44.5, 49.5, 15, 20)
    shifted = [_spatiogram(_two_colour_patch(shift_hue=s), bins, 44.5, 49.5, 15, 20) for s in (0, 6, 12, 24)]
    sims = [similarity(ref, h) for h in shifted]
    assert sims[0] == pytest.approx(1.0)
    assert all(a >= b for a, b in zip(sims, sims[1:], strict=False)), sims  # bins are discrete
    assert sims[-1] < 0.05
    # recolouring a growing part of the block lowers the similarity step by step
    graded = []
    for k in (0, 3, 6, 12, 24):
        f = _two_colour_patch()
        f[30:70, 30 : 30 + k] = (0, 255, 0)
        graded.append(similarity(ref, _spatiogram(f, bins, 44.5, 49.5, 15, 20)))
    assert all(a > b for a, b in zip(graded, graded[1:], strict=False)), graded


def test_similarity_decreases_with_position_change() -> None:
    bins = ColourBins()
    f = _two_colour_patch()
    ref = _spatiogram(f, bins, 44.5, 49.5, 15, 20)
    sims = [similarity(ref, _spatiogram(f, bins, 44.5 + dx, 49.5, 15, 20)) for dx in (0, 2, 5, 10, 20)]
    assert all(a > b for a, b in zip(sims, sims[1:], strict=False)), sims
    # also along y, where the two colours' means move inside the box
    sims_y = [similarity(ref, _spatiogram(f, bins, 44.5, 49.5 + dy, 15, 20)) for dy in (0, 3, 6, 12)]
    assert all(a > b for a, b in zip(sims_y, sims_y[1:], strict=False)), sims_y


def test_spatial_layout_matters_where_a_histogram_cannot_tell() -> None:
    """The same colours in another arrangement (the block turned upside down) have the
    same histogram but a lower spatiogram similarity."""
    bins = ColourBins()
    f = _two_colour_patch()
    flipped = f.copy()
    flipped[30:70] = f[30:70][::-1]
    a = _spatiogram(f, bins, 44.5, 49.5, 15, 20)
    b = _spatiogram(flipped, bins, 44.5, 49.5, 15, 20)
    assert np.sum(np.sqrt(a[:, 0] * b[:, 0])) == pytest.approx(1.0)
    assert similarity(a, b) < 0.5


@pytest.mark.parametrize("name", sorted(BINS))
def test_kernels_match_reference(name: str) -> None:
    bins = BINS[name]
    f = _frame(11, grey=bins.space == "gray")
    grid = make_grid(24, 36)
    scorer = Scorer(bins, grid)
    f3 = as_3d(f)
    ref = spatiogram_reference(bin_image(f, bins), bins.n_bins, 60, 60, 12, 18, grid)
    np.testing.assert_allclose(scorer.spatiogram(f3, 60, 60, 12, 18), ref, atol=1e-12)
    rng = np.random.default_rng(0)
    cx, cy = rng.uniform(-10, 170, 40), rng.uniform(-10, 130, 40)  # some boxes leave the frame
    hw, hh = rng.uniform(6, 20, 40), rng.uniform(6, 30, 40)
    rho, _ = scorer.scores(f3, ref, cx, cy, hw, hh)
    img = bin_image(f, bins)
    expected = [
        similarity(ref, spatiogram_reference(img, bins.n_bins, x, y, a, b, grid))
        for x, y, a, b in zip(cx, cy, hw, hh, strict=True)
    ]
    np.testing.assert_allclose(rho, expected, atol=1e-9)


def test_box_leaving_the_image_loses_similarity() -> None:
    bins = BINS["hsv"]
    f = np.full((60, 60, 3), (0, 0, 200), np.uint8)  # all one colour
    ref = _spatiogram(f, bins, 30, 30, 10, 10)
    half_out = _spatiogram(f, bins, 0, 30, 10, 10)
    assert half_out[:, 0].sum() < 0.8
    assert similarity(ref, half_out) < 0.8


def test_blend_is_the_pooled_mixture() -> None:
    bins = BINS["hsv"]
    f = _frame(3)
    a = _spatiogram(f, bins, 50, 50, 12, 12)
    b = _spatiogram(f, bins, 90, 60, 12, 12)
    np.testing.assert_allclose(blend(a, b, 0.0), a, atol=1e-12)
    np.testing.assert_allclose(blend(a, b, 1.0), b, atol=1e-12)
    np.testing.assert_allclose(blend(a, a, 0.3), a, atol=1e-12)
    # pooling the pixels of two boxes: the mixture's moments are those of the union
    grid = make_grid(24, 24)
    img = bin_image(f, bins)
    h1 = spatiogram_reference(img, bins.n_bins, 50, 50, 12, 12, grid, 0.0)
    h2 = spatiogram_reference(img, bins.n_bins, 50, 53, 12, 12, grid, 0.0)
    m = blend(h1, h2, 0.5, 0.0)
    assert m[:, 0].sum() == pytest.approx(1.0)
    both = (h1[:, 0] > 0) & (h2[:, 0] > 0)
    mean_u = (h1[both, 0] * h1[both, 1] + h2[both, 0] * h2[both, 1]) / (h1[both, 0] + h2[both, 0])
    np.testing.assert_allclose(m[both, 1], mean_u, atol=1e-12)
    assert np.all(m[:, 3] >= -1e-12) and np.all(m[:, 4] >= -1e-12)


def test_codebook_fits_the_scene_and_maps_its_colours() -> None:
    f = np.zeros((80, 80, 3), np.uint8)
    f[:] = (60, 70, 80)  # dull background
    f[30:50, 30:45] = (40, 45, 50)  # a slightly darker target: one HSV bin for both
    bins_hsv = ColourBins()
    lut = bins_hsv.lut()
    assert (
        lut[(60 >> 3) << 10 | (70 >> 3) << 5 | (80 >> 3)] == lut[(40 >> 3) << 10 | (45 >> 3) << 5 | (50 >> 3)]
    )
    cb = fit_codebook(f, 37, 39.5, 15, 20, k=8)
    img = bin_image(f, cb)
    assert img[40, 37] != img[5, 5]
    assert cb.n_bins <= 8


def test_gain_reads_a_darker_frame_as_the_bright_one() -> None:
    bins = BINS["hsv-v"]
    f = (_frame(5) // 2 * 2).astype(np.uint8)
    dark = (f // 2).astype(np.uint8)
    scorer = Scorer(bins, make_grid(30, 30))
    ref = scorer.spatiogram(as_3d(f), 60, 60, 15, 15)
    plain, _ = scorer.scores(
        as_3d(dark), ref, np.array([60.0]), np.array([60.0]), np.array([15.0]), np.array([15.0])
    )
    scorer.set_gain(2.0)
    fixed, _ = scorer.scores(
        as_3d(dark), ref, np.array([60.0]), np.array([60.0]), np.array([15.0]), np.array([15.0])
    )
    assert fixed[0] > 0.8  # the 5-bit colour codes of the dark frame lose a bit
    assert fixed[0] > plain[0] + 0.3


def test_contrast_is_high_on_the_target_and_low_when_shrunk_or_grown() -> None:
    bins = ColourBins()
    f = np.full((120, 120, 3), 128, np.uint8)
    f[40:80, 50:70] = (0, 0, 220)
    cx, cy, hw, hh = 59.5, 59.5, 10.0, 20.0
    scorer = Scorer(bins, make_grid(20, 40), ring=make_ring(20, 40, 0.25 * math.sqrt(800)))
    ref = scorer.spatiogram(as_3d(f), cx, cy, hw, hh)
    background = scorer.ring_histogram(as_3d(f), cx, cy, hw, hh)
    prob = ref[:, 0] / (ref[:, 0] + background + 1e-3)
    scales = np.array([0.6, 1.0, 1.6])
    _, contrast = scorer.scores(
        as_3d(f), ref, np.full(3, cx), np.full(3, cy), hw * scales, hh * scales, prob=prob
    )
    assert contrast[1] > contrast[0] and contrast[1] > contrast[2]
    assert contrast[1] > 0.6


def _stripes(direction: str) -> np.ndarray:
    yy, xx = np.mgrid[0:80, 0:80]
    coord = {"vertical": xx, "horizontal": yy, "diagonal": xx + yy, "anti": xx - yy}[direction]
    return np.where((coord // 4) % 2 == 0, 60, 200).astype(np.uint8)


def test_edge_spatiogram_classes_and_self_similarity() -> None:
    scorer = Scorer(ColourBins(space="gray"), make_grid(30, 30))
    flat = np.full((80, 80), 120, np.uint8)
    h = scorer.edge_spatiogram(flat, 40, 40, 15, 15, 4.0)
    assert h[0, 0] == pytest.approx(1.0)  # no edges: everything in the flat class
    classes = {}
    for direction in ("vertical", "horizontal", "diagonal", "anti"):
        h = scorer.edge_spatiogram(_stripes(direction), 40, 40, 15, 15, 4.0)
        assert h[:, 0].sum() == pytest.approx(1.0)
        assert similarity(h, h) == pytest.approx(1.0, abs=1e-12)
        classes[direction] = int(np.argmax(h[1:, 0])) + 1
        rho = scorer.edge_scores(
            _stripes(direction), h, *(np.array([v]) for v in (40.0, 40.0, 15.0, 15.0)), 4.0
        )
        assert rho[0] == pytest.approx(1.0, abs=1e-9)
    # stripes across x have a horizontal gradient, and so on: four different classes
    assert len(set(classes.values())) == 4
    assert classes["vertical"] == 1 and classes["horizontal"] == 3


def test_edge_threshold_follows_the_gain() -> None:
    scorer = Scorer(ColourBins(space="gray"), make_grid(30, 30))
    weak = (_stripes("vertical") // 40 + 100).astype(np.uint8)  # steps of 3 grey levels
    assert scorer.edge_spatiogram(weak, 40, 40, 15, 15, 4.0)[0, 0] == pytest.approx(1.0)
    scorer.set_gain(3.0)  # read as three times brighter: the steps count as edges
    assert scorer.edge_spatiogram(weak, 40, 40, 15, 15, 4.0)[0, 0] < 0.5


def test_grey_window_gives_the_same_edge_scores() -> None:
    from backend.tracking.particle_filter import grey_window

    f = _frame(12)
    grey = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)
    scorer = Scorer(ColourBins(), make_grid(20, 30, 128))
    ref = scorer.edge_spatiogram(grey, 70, 60, 10, 15, 4.0)
    rng = np.random.default_rng(3)
    cx, cy = rng.uniform(0, 160, 30), rng.uniform(0, 120, 30)
    hw, hh = rng.uniform(5, 15, 30), rng.uniform(5, 20, 30)
    full = scorer.edge_scores(grey, ref, cx, cy, hw, hh, 4.0)
    g = scorer.grid
    win, ox, oy = grey_window(as_3d(f), cx, cy, hw, hh, 2.0 + max(hw.max() * g.du, hh.max() * g.dv))
    part = scorer.edge_scores(win, ref, cx - ox, cy - oy, hw, hh, 4.0)
    np.testing.assert_allclose(part, full, atol=1e-12)
