"""The SKL particle filter on synthetic sequences with known motion: a textured two-colour
target on a textured background, with scale change, a full occlusion, grey frames and a
jump beyond the particles' reach (re-detection)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.tracking.particle_filter import SpatiogramTracker, TrackerConfig, is_gray, systematic_resample
from benchmarks.bench_tracking import Sequence, centre_error, iou, make_sequence

SIZE = (200, 150)
OBJ = (20, 28)


def _track(seq: Sequence, config: TrackerConfig | None = None) -> tuple[np.ndarray, list[bool]]:
    tr = SpatiogramTracker(config)
    x, y, w, h = seq.truth[0]
    tr.init(seq.frames[0], (x - 1, y - 1, w, h))
    boxes = [seq.truth[0].copy()]
    lost = [False]
    for f in seq.frames[1:]:
        r = tr.update(f)
        boxes.append(np.array([r.box[0] + 1, r.box[1] + 1, r.box[2], r.box[3]]))
        lost.append(r.lost)
    return np.array(boxes), lost


@pytest.mark.parametrize(("kind", "seed"), [("plain", 1), ("scale", 2), ("illumination", 3), ("deform", 4)])
def test_follows_the_target(kind: str, seed: int) -> None:
    seq = make_sequence(kind, seed=seed, n_frames=80, size=SIZE, obj=OBJ)
    boxes, lost = _track(seq)
    err = centre_error(boxes, seq.truth)
    size = np.sqrt(seq.truth[:, 2] * seq.truth[:, 3])
    assert np.median(err / size) < 0.15, np.round(err, 1)
    assert np.mean(iou(boxes, seq.truth) >= 0.5) >= 0.85
    assert not any(lost)


def test_scale_follows_growth_and_shrinking() -> None:
    seq = make_sequence("scale", seed=5, n_frames=90, size=SIZE, obj=OBJ)  # about 1 % per frame
    boxes, _ = _track(seq)
    true_size = np.sqrt(seq.truth[:, 2] * seq.truth[:, 3])
    est_size = np.sqrt(boxes[:, 2] * boxes[:, 3])
    peak = int(np.argmax(true_size))
    # the truth grows 1.6x, then shrinks to half the peak; the filter's slow scale walk
    # (0.01 a frame, against collapse onto a part of the target) follows with a lag
    assert est_size[peak] > 1.15 * est_size[0]
    assert est_size[-1] < 0.85 * est_size[peak]
    assert np.median(np.abs(np.log(est_size / true_size))) < 0.2


def test_recovers_after_a_full_occlusion() -> None:
    seq = make_sequence("occlusion", seed=6, n_frames=80, size=SIZE, obj=OBJ)
    boxes, lost = _track(seq)
    i0 = int(0.45 * 80)
    i1 = i0 + 8  # the occluder covers frames i0 .. i1 - 1
    assert any(lost[i0 : i1 + 2]), "the occlusion should be noticed"
    after = slice(i1 + 5, None)
    assert np.mean(iou(boxes[after], seq.truth[after]) >= 0.5) >= 0.8
    assert not any(lost[i1 + 5 :])


def test_grey_frames() -> None:
    seq = make_sequence("gray", seed=7, n_frames=90, size=SIZE, obj=OBJ)
    assert seq.frames[0].ndim == 2
    boxes, _ = _track(seq)
    assert np.mean(iou(boxes, seq.truth) >= 0.5) >= 0.75
    # the same frames as 3-channel BGR (a grey JPEG decoded as colour) give the same result
    as_bgr = Sequence(seq.name, [np.repeat(f[:, :, None], 3, axis=2) for f in seq.frames], seq.truth)
    boxes_bgr, _ = _track(as_bgr)
    np.testing.assert_allclose(boxes_bgr, boxes)


def test_redetects_after_a_jump_out_of_reach() -> None:
    """The target vanishes from one side of the frame and reappears on the other: the
    filter loses it, the whole-frame scan finds it again."""
    seq = make_sequence("plain", seed=8, n_frames=2, size=SIZE, obj=OBJ)
    rng = np.random.default_rng(0)
    bg = make_sequence("plain", seed=8, n_frames=1, size=SIZE, obj=(4, 4)).frames[0]
    x, y, w, h = (int(v) for v in seq.truth[0])
    patch = seq.frames[0][y - 1 : y - 1 + h, x - 1 : x - 1 + w]
    frames, truth = [], []
    for i in range(40):
        f = bg.copy()
        px, py = (30 + i, 40) if i < 15 else (150 + (i - 15) // 2, 100)
        f[py : py + h, px : px + w] = patch
        noise = rng.integers(-3, 4, f.shape)
        frames.append(np.clip(f.astype(np.int16) + noise, 0, 255).astype(np.uint8))
        truth.append((px + 1, py + 1, w, h))
    jump = Sequence("jump", frames, np.array(truth, float))
    boxes, lost = _track(jump)
    assert np.all(iou(boxes[:15], jump.truth[:15]) >= 0.5)
    assert any(lost[15:22])
    assert np.all(iou(boxes[25:], jump.truth[25:]) >= 0.5), np.round(iou(boxes, jump.truth), 2)


def test_same_seed_same_boxes() -> None:
    seq = make_sequence("plain", seed=9, n_frames=20, size=SIZE, obj=OBJ)
    a, _ = _track(seq, TrackerConfig(seed=3))
    b, _ = _track(seq, TrackerConfig(seed=3))
    np.testing.assert_array_equal(a, b)


def test_systematic_resampling_keeps_proportions() -> None:
    rng = np.random.default_rng(0)
    w = np.array([0.5, 0.25, 0.125, 0.125, 0.0])
    idx = systematic_resample(w, rng)
    counts = np.bincount(idx, minlength=5)
    assert counts.sum() == 5 and counts[4] == 0
    big = np.repeat(w, 200) / 200
    counts = np.bincount(systematic_resample(big, rng) // 200, minlength=5)
    np.testing.assert_allclose(counts / 1000, w, atol=0.002)


def test_is_gray() -> None:
    rng = np.random.default_rng(1)
    g = rng.integers(0, 256, (40, 40), dtype=np.uint8)
    assert is_gray(g)
    assert is_gray(np.repeat(g[:, :, None], 3, axis=2))
    assert not is_gray(rng.integers(0, 256, (40, 40, 3), dtype=np.uint8))


def test_misuse_is_refused() -> None:
    tr = SpatiogramTracker()
    frame = np.zeros((50, 60, 3), np.uint8)
    with pytest.raises(RuntimeError):
        tr.update(frame)
    with pytest.raises(ValueError):
        tr.init(frame, (1, 1, 0, 5))
    tr.init(frame, (10, 10, 10, 10))
    with pytest.raises(ValueError, match="frame size"):
        tr.update(np.zeros((40, 60, 3), np.uint8))
    with pytest.raises(ValueError):
        TrackerConfig(particles=0)


def test_tiny_and_frame_sized_boxes_keep_their_size() -> None:
    """Scale limits never force a box away from its first size (a 2 x 2 target stays small,
    a box as large as the frame stays so)."""
    rng = np.random.default_rng(4)
    frame = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    for box in ((10.0, 10.0, 2.0, 2.0), (0.0, 0.0, 50.0, 40.0)):
        tr = SpatiogramTracker()
        tr.init(frame, box)
        for _ in range(5):
            r = tr.update(frame)
        assert r.box[2] == pytest.approx(box[2], rel=0.2)
        assert r.box[3] == pytest.approx(box[3], rel=0.2)
