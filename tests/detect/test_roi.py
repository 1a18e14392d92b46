"""detect.roi: hue quantization, ROI_area, ROI_color, the two K-means variants and the shape test."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from detect.roi import (
    ClusterOptions,
    ColorFeature,
    FeatureOptions,
    Features,
    JoinOptions,
    KMeans,
    ShapeOptions,
    kmeans_histogram,
    kmeans_pixels,
    quantize_hue,
    roi_area,
    roi_color,
    roi_shape,
)


def _background(rng: np.random.Generator, shape: tuple[int, int] = (240, 320)) -> np.ndarray:
    """A noisy greenish seabed: smooth blotches plus sensor noise, BGR uint8."""
    blot = cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), 3) * 25
    img = np.array([60.0, 140.0, 110.0], np.float32) + blot[..., None] + rng.normal(0, 4, (*shape, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def _draw_pipe(
    img: np.ndarray, centre: tuple[float, float], angle: float, length: float, width: float, colour
) -> np.ndarray:
    """A shaded rotated rectangle (a pipe seen from above) and its two long edges' exact lines (2, 3),
    oriented with the pipe on their positive side, pixel centres at integer (u, v)."""
    H, W = img.shape[:2]
    d = np.array([np.cos(angle), np.sin(angle)])
    n = np.array([-d[1], d[0]])
    vv, uu = np.mgrid[0:H, 0:W]
    P = np.stack([uu - centre[0], vv - centre[1]], axis=-1)
    t, o = P @ d, P @ n
    inside = (np.abs(t) <= length / 2) & (np.abs(o) <= width / 2)
    shade = 0.35 + 0.65 * np.sqrt(np.clip(1 - (o / (width / 2)) ** 2, 0, 1))
    out = img.astype(np.float32)
    out[inside] = np.asarray(colour, np.float32) * shade[inside, None]
    c = np.asarray(centre)
    lines = np.array([[n[0], n[1], -(n @ c) + width / 2], [-n[0], -n[1], (n @ c) + width / 2]])
    return np.clip(out, 0, 255).astype(np.uint8), lines


def test_quantize_hue_levels() -> None:
    img = np.zeros((8, 8, 3), np.uint8)
    img[:, :4] = (0, 0, 255)  # red: hue 0
    img[:, 4:] = (255, 0, 0)  # blue: hue 120 (OpenCV 0..179)
    q = quantize_hue(img, 16)
    assert set(np.unique(q[:, :4])) == {0}
    assert set(np.unique(q[:, 4:])) == {120 * 16 // 180}
    with pytest.raises(ValueError, match="levels"):
        quantize_hue(img, 1)


def test_roi_area_keeps_compact_hues_and_drops_the_background() -> None:
    rng = np.random.default_rng(0)
    img = _background(rng)
    img[100:130, 150:200] = (0, 110, 230)  # an orange patch
    levels = quantize_hue(img, 16)
    roi = roi_area(levels, 16, 0.5)
    assert roi[100:130, 150:200].mean() > 0.95  # the patch's hue level is compact: kept
    assert roi.mean() < 0.5  # the background's levels span the image: dropped
    # A level that covers everything is never kept.
    assert not roi_area(np.zeros((50, 50), np.uint8), 16, 0.5).any()


def test_roi_color_selects_pixels_near_the_target_colour() -> None:
    img = np.full((40, 40, 3), (60, 140, 110), np.uint8)
    img[10:20, 10:30] = (5, 112, 228)
    m = roi_color(img, (0, 110, 230), 20.0)
    assert m[10:20, 10:30].all()
    assert m.sum() == 200


def _features_three_blobs() -> Features:
    """Two features, three well separated groups (sizes 60%, 30%, 10%)."""
    F = np.zeros((100, 100, 2), np.uint8)
    F[:, :60] = (20, 5)
    F[:, 60:90] = (90, 30)
    F[:, 90:] = (150, 10)
    rng = np.random.default_rng(1)
    F = np.clip(F.astype(int) + rng.integers(-2, 3, F.shape), 0, 179).astype(np.uint8)
    F[..., 1] = np.minimum(F[..., 1], 63)
    return Features(F, (180, 64), (1.0, 1.0), (True, False), 1)


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    pairs = set(zip(a.ravel().tolist(), b.ravel().tolist(), strict=True))
    return len(pairs) == len(set(a.ravel().tolist())) == len(set(b.ravel().tolist()))


def test_histogram_kmeans_equals_per_pixel_kmeans_on_separated_clusters() -> None:
    feat = _features_three_blobs()
    opt = ClusterOptions(k=3)
    lh, ch = kmeans_histogram(feat, opt)
    lp, cp = kmeans_pixels(feat, opt)
    assert _same_partition(lh, lp)
    truth = np.zeros((100, 100), int)
    truth[:, 60:90], truth[:, 90:] = 1, 2
    assert _same_partition(lh, truth)
    # Same centres (within a feature unit: the histogram works on the same integer features).
    assert np.allclose(np.sort(ch[:, 0]), np.sort(cp[:, 0]), atol=1.0)


def test_histogram_kmeans_wraps_hue() -> None:
    F = np.zeros((20, 20, 2), np.uint8)
    F[:, :10, 0] = 178  # hue 178 and 1 are 3 units apart on the circle
    F[:, 10:, 0] = 1
    F[:10, :, 0] = np.where(F[:10, :, 0] == 1, 91, 88)  # a second group near 90
    feat = Features(F, (180, 64), (1.0, 1.0), (True, False), 1)
    labels, _ = kmeans_histogram(feat, ClusterOptions(k=2))
    assert len(np.unique(labels[10:])) == 1  # 178 and 1 together
    assert labels[0, 0] != labels[15, 0]


def test_roi_shape_finds_a_pipe_and_its_lines() -> None:
    rng = np.random.default_rng(2)
    for colour in ((20, 105, 235), (135, 135, 128)):
        img, truth = _draw_pipe(_background(rng), (160, 120), 0.5, 180, 22, colour)
        res = roi_shape(img)
        assert res.present
        assert res.best is not None and res.best.lines is not None
        c = np.array([160.0, 120.0, 1.0])
        for ln in res.best.lines:
            k = int(np.argmax([ln[:2] @ t[:2] for t in truth]))
            # Lines from the region's contour pixels, which sit up to a pixel inside the true edge, plus the
            # residual blur: within 2.5 px and 2 degrees (the pipeline refines them to sub-pixel).
            assert abs(ln @ c - truth[k] @ c) < 2.5
            assert np.degrees(np.arccos(min(1.0, ln[:2] @ truth[k][:2]))) < 2.0


def test_roi_shape_rejects_blobs_and_plain_backgrounds() -> None:
    rng = np.random.default_rng(3)
    assert not roi_shape(_background(rng)).present
    assert not roi_shape(np.full((240, 320, 3), 100, np.uint8)).present
    img = _background(rng)
    cv2.circle(img, (160, 120), 30, (20, 105, 235), -1)  # round: no parallel pair
    cv2.rectangle(img, (40, 40), (75, 70), (135, 135, 128), -1)  # a box: not elongated
    assert not roi_shape(img).present


def test_roi_shape_joins_a_pipe_cut_by_a_fish_but_not_across_plain_seabed() -> None:
    rng = np.random.default_rng(5)
    bg = _background(rng)
    # 90 px long: each piece beside a 22 px fish is shorter than the length test's 48 px (0.12 x diagonal).
    img, truth = _draw_pipe(bg, (160, 120), 0.4, 90, 16, (20, 105, 235))
    fish = img.copy()
    cv2.ellipse(fish, (160, 120), (11, 34), np.degrees(0.4), 0, 360, (170, 180, 185), -1)
    assert not roi_shape(fish, ShapeOptions(join=None)).present
    res = roi_shape(fish)
    assert res.present and res.best is not None
    length, width = res.best.rect[1]
    assert 80 < length < 100 and 12 < width < 20  # the whole visible body, fish gap included
    c = np.array([160.0, 120.0, 1.0])
    for ln in res.best.lines:
        k = int(np.argmax([ln[:2] @ t[:2] for t in truth]))
        assert abs(ln @ c - truth[k] @ c) < 2.5
    # The same gap left as plain seabed: two short pieces, not one body.
    gap = img.copy()
    band = np.zeros(img.shape[:2], np.uint8)
    cv2.ellipse(band, (160, 120), (11, 34), np.degrees(0.4), 0, 360, 1, -1)
    gap[band > 0] = bg[band > 0]
    assert not roi_shape(gap).present


def test_roi_shape_joins_across_a_long_gap_only_when_an_occluder_fills_it() -> None:
    rng = np.random.default_rng(7)
    bg = _background(rng)
    # A fish swimming along the pipe hides 44 px (2.75 widths) of it: each 43 px piece fails the 48 px length
    # test, and the fish, wider than the pipe, makes pipe and fish together no rectangle.
    img, _ = _draw_pipe(bg, (160, 120), 0.4, 130, 16, (20, 105, 235))
    band = np.zeros(img.shape[:2], np.uint8)
    cv2.ellipse(band, (160, 120), (22, 26), np.degrees(0.4), 0, 360, 1, -1)
    fish = img.copy()
    fish[band > 0] = (170, 180, 185)
    short = ShapeOptions(join=JoinOptions(max_occluded_gap=0.0))  # gaps up to max_gap (2 widths) only
    assert not roi_shape(fish, short).present
    res = roi_shape(fish)
    assert res.present and res.best is not None
    length, width = res.best.rect[1]
    assert 120 < length < 140 and 12 < width < 20  # the whole visible body, the fish's gap included
    gap = img.copy()
    gap[band > 0] = bg[band > 0]  # the same gap as plain seabed: two short pieces, not one body
    assert not roi_shape(gap).present


def test_paper_variant_runs() -> None:
    rng = np.random.default_rng(4)
    img, _ = _draw_pipe(_background(rng), (160, 120), 1.2, 200, 24, (20, 105, 235))
    opt = ShapeOptions(
        features=FeatureOptions(color=ColorFeature.HUE, grad_weight=1.0),
        clustering=ClusterOptions(method=KMeans.PIXELS, k=3, merge_colour=0.0),
    )
    res = roi_shape(img, opt)
    assert res.labels.shape == img.shape[:2]
    assert res.labels.min() >= 0 and res.labels.max() < 3
