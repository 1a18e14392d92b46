"""The exact shortcuts of ROI_shape's features, K-means and passes give the results without them bit for bit."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from detect._reductions import median, norm, norms
from detect.enhance import enhance
from detect.pipeline import CHROMA_SHAPE, CLOSE_UP_SHAPE, DetectOptions, detect, downscale
from detect.roi import (
    ShapeOptions,
    UnionOptions,
    _rectangle,
    _shape,
    _unions,
    cluster_unions,
    roi_shape,
    shape_features,
)


@pytest.mark.parametrize("n", [1, 2, 3, 24, 3072, 3073])
def test_median_is_numpys_bit_for_bit(n):
    rng = np.random.default_rng(n)
    for _ in range(10):
        for dtype in (np.float32, np.float64):
            x = (rng.normal(size=n) * rng.uniform(0.1, 50)).astype(dtype)
            x[rng.random(n) < 0.2] = 0.0  # ties: many equal order statistics
            before = x.copy()
            got, want = median(x), np.median(x)
            assert got == want and type(got) is type(want) and np.array_equal(x, before)  # x not partitioned
            X = rng.normal(size=(7, min(n, 64), 3)).astype(dtype)
            for axis in (0, 1, -1):
                got, want = median(X, axis=axis), np.median(X, axis=axis)
                assert got.dtype == want.dtype and np.array_equal(got, want)
            X[3, 0, 1] = np.nan  # numpy: NaN wherever one is taken into the median
            assert np.array_equal(median(X, axis=1), np.median(X, axis=1), equal_nan=True)
            assert np.isnan(median(X))
    with pytest.raises(ValueError, match="float32 or float64"):
        median(np.arange(5))
    with pytest.raises(ValueError, match="empty"):
        median(np.zeros((3, 0)), axis=1)


def test_components_are_opencvs_default_labelling():
    # roi_shape labels with the BBDT algorithm for its speed: the labels and stats of OpenCV's default.
    rng = np.random.default_rng(4)
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(8, 200, 2))
        noise = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), rng.uniform(0.5, 4.0))
        mask = (noise > rng.uniform(0.4, 0.6)).astype(np.uint8)
        n, labels, stats = _shape._components(mask)
        n_cv, labels_cv, stats_cv, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        assert n == n_cv and np.array_equal(labels, labels_cv) and np.array_equal(stats, stats_cv)


def test_norm_is_numpys():
    rng = np.random.default_rng(7)
    for n in (2, 3, 17):
        for _ in range(50):
            x = rng.normal(size=n) * 10.0 ** rng.integers(-3, 4)
            assert norm(x) == np.linalg.norm(x)
    # Many colours' lengths (profiles across a line), float32 and float64, contiguous or not.
    for dtype in (np.float32, np.float64):
        for shape in [(1, 3), (5, 1), (2, 12, 33, 3), (24, 120, 3), (7, 4), (9, 2)]:
            x = (rng.normal(size=shape) * 10.0 ** rng.integers(-3, 4)).astype(dtype)
            for y in (x, x[::2]):
                got = norms(y)
                assert got.dtype == dtype and np.array_equal(got, np.linalg.norm(y, axis=-1))
                assert np.array_equal(got, np.sqrt(np.sum(y**2, axis=-1)))
    with pytest.raises(ValueError, match="last axis"):
        norms(np.zeros((4, 5)))


def test_fragment_covariance_is_numpys():
    rng = np.random.default_rng(6)
    for n in (3, 4, 57, 2000):
        P = np.stack([rng.integers(0, 256, n), rng.integers(0, 192, n)], axis=1).astype(np.float64)
        D = P - P.mean(axis=0)
        assert np.array_equal(_shape._covariance(D), np.cov(D.T))


def test_kmeans_seeding_draw_is_rng_choice():
    # kmeans_histogram draws its k-means++ seeds by the inverse CDF of one uniform number: the same bins as
    # rng.choice(p=...) on the same stream, draw after draw (zero weights included).
    rng = np.random.default_rng(1)
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    for _ in range(200):
        w = rng.random(int(rng.integers(2, 400))) * (rng.random() < 0.9)
        w[rng.random(len(w)) < 0.3] = 0.0
        w[0] += 1e-3  # not all zero
        p = w / w.sum()
        cdf = np.cumsum(p)
        cdf /= cdf[-1]
        assert int(cdf.searchsorted(a.random(), side="right")) == int(b.choice(len(w), p=p))


def _scene(seed: int, band: bool) -> np.ndarray:
    """A 640 x 480 frame of water with uneven light and pixel noise, with a gray band across it when ``band``."""
    rng = np.random.default_rng(seed)
    light = np.linspace(-20.0, 20.0, 480)[:, None, None]
    img = np.array([95.0, 120.0, 80.0]) + light + rng.normal(0, 4, (480, 640, 3))
    if band:
        box = cv2.boxPoints(((330.0, 250.0), (420.0, 46.0), 23.0)).astype(np.int32)
        cover = cv2.fillConvexPoly(np.zeros((480, 640), np.uint8), box, 255, cv2.LINE_AA)[..., None] / 255.0
        img = img * (1 - cover) + (np.array([150.0, 150.0, 145.0]) + rng.normal(0, 3, img.shape)) * cover
    return np.clip(img, 0, 255).astype(np.uint8)


def test_a_pass_reusing_the_residual_gets_the_same_features():
    img = enhance(downscale(_scene(3, True), 256))
    lab = cv2.cvtColor(img, cv2.COLOR_BGR2LAB)
    first = shape_features(img, ShapeOptions().features, lab)
    for opt in (CHROMA_SHAPE.features, CLOSE_UP_SHAPE.features):
        own = shape_features(img, opt, lab)
        shared = shape_features(img, opt, lab, residual=first)
        assert np.array_equal(own.F, shared.F) and np.array_equal(own.salient, shared.salient)
    # CHROMA_SHAPE has the first pass's window and blur: its residual is the first pass's array itself.
    assert shape_features(img, CHROMA_SHAPE.features, lab, residual=first).residual is first.residual
    assert shape_features(img, CLOSE_UP_SHAPE.features, lab, residual=first).residual is not first.residual
    with pytest.raises(ValueError, match="residual"):
        shape_features(img[:100], CHROMA_SHAPE.features, lab[:100], residual=first)


def test_passes_sharing_work_detect_the_same(monkeypatch):
    calls = []
    cluster = _shape.cluster
    monkeypatch.setattr(_shape, "cluster", lambda *a, **k: calls.append(1) or cluster(*a, **k))
    for band in (True, False):
        img = _scene(5, band)
        # A flat grey band differs from the water mainly in lightness: the flat-patch refusal (on by default)
        # would refuse it, and this test is about the passes.
        apart = detect(img, DetectOptions(share_passes=False, flat_patch=None))
        shared = detect(img, DetectOptions(flat_patch=None))
        assert shared.present == apart.present == band
        if band:
            assert np.array_equal(shared.lines, apart.lines) and np.array_equal(shared.mask, apart.mask)
        assert shared.quality == apart.quality
        if not band:
            # Plain water: no salient region can hold a candidate, so no pass clusters.
            assert not calls
        calls[:] = []


def test_roi_shape_clusters_only_salient_regions_that_can_hold_a_candidate(monkeypatch):
    img = enhance(downscale(_scene(5, True), 256))
    feat = shape_features(img, ShapeOptions().features)
    assert roi_shape(img, features=feat).candidates
    # Keep only the salient specks below the regions' area bound: no candidate, and nothing is clustered.
    h, w = feat.salient.shape
    _, cc, stats, _ = cv2.connectedComponentsWithStats(feat.salient.view(np.uint8), connectivity=8)
    specks = np.isin(cc, np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < 0.002 * h * w)) & feat.salient
    assert specks.any()
    monkeypatch.setattr(_shape, "cluster", lambda *a, **k: pytest.fail("clustered"))
    res = roi_shape(img, features=replace(feat, salient=specks))
    assert not res.candidates and not res.present and (res.labels == -1).all()


def _cluttered(seed: int) -> np.ndarray:
    """A 640 x 480 frame of water with many coloured blobs and bars (many salient windows, clusters absent from
    most of them) and one pipe."""
    rng = np.random.default_rng(seed)
    img = _scene(seed, True).astype(np.float64)
    for _ in range(40):
        colour = rng.uniform(30, 230, 3)
        centre, size = rng.uniform((0, 0), (640, 480)), rng.uniform((8, 4), (70, 30))
        box = cv2.boxPoints((tuple(centre), tuple(size), float(rng.uniform(0, 180)))).astype(np.int32)
        cover = cv2.fillConvexPoly(np.zeros((480, 640), np.uint8), box, 1)[..., None].astype(bool)
        img = np.where(cover, colour + rng.normal(0, 3, img.shape), img)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_windows_too_sparse_for_a_region_skip_their_labelling_exactly(monkeypatch):
    img = enhance(downscale(_cluttered(11), 256))
    count = cv2.countNonZero
    h, w = img.shape[:2]
    opt = ShapeOptions()
    least = min(opt.regions.min_area_fraction, 2 * opt.join.min_area_fraction) * h * w
    seen = []
    monkeypatch.setattr(cv2, "countNonZero", lambda m: seen.append(count(m)) or seen[-1])
    skipping = roi_shape(img, opt)
    assert sum(n < least for n in seen) >= 3 and sum(n >= least for n in seen) >= 3  # both kinds of windows
    monkeypatch.setattr(cv2, "countNonZero", lambda m: 1 << 30)  # every window labelled
    every = roi_shape(img, opt)

    def fields(res):  # noqa: ANN001, ANN202
        return [(c.label, c.area, c.bbox, c.passed, c.score, c.fill, c.inside, c.aspect, c.coverage, c.lines_from,
                 None if c.lines is None else c.lines.tobytes()) for c in res.candidates]  # fmt: skip

    assert fields(skipping) == fields(every) and len(every.candidates) >= 5
    assert [c.component for c in skipping.ranked] == [c.component for c in every.ranked]
    assert len(skipping.skipped) == len(every.skipped)


def test_unions_measure_contour_sides_only_while_they_can_rank(monkeypatch):
    # Contour sides rank after every Hough pair: the best k unions are the first k of all of them, and with k Hough
    # pairs passed no contour side is measured.
    img = enhance(downscale(_cluttered(9), 256))
    opt = ShapeOptions()
    res = roi_shape(img, opt)
    sources = []
    test = _rectangle.rectangle_test
    monkeypatch.setattr(_unions, "rectangle_test", lambda *a, **k: sources.append(a[5].value) or test(*a, **k))

    def key(c):  # noqa: ANN001, ANN202
        return c.bbox, c.lines.tobytes(), c.score, c.lines_from

    every = cluster_unions(res, opt, UnionOptions(max_candidates=60))
    n_hough = sum(c.lines_from == "hough" for c in every)
    assert 2 <= n_hough < len(every)  # both kinds passed
    for k in (n_hough, n_hough + 1):
        sources.clear()
        best = cluster_unions(res, opt, UnionOptions(max_candidates=k))
        assert [key(c) for c in best] == [key(c) for c in every[:k]]
        assert ("contour" in sources) == (k > n_hough)


@pytest.mark.parametrize("width", [4.0, 9.0, 23.0, 41.0])
def test_clutter_ring_is_the_elliptic_dilation_ring(width):
    # The distance transform's disk against the ring of OpenCV's elliptic dilations it replaces, on a random blob.
    rng = np.random.default_rng(int(width))
    crop = (cv2.GaussianBlur(rng.random((60, 90)), (0, 0), 6) > 0.5).astype(np.uint8)
    crop[:3], crop[-3:], crop[:, :3], crop[:, -3:] = 0, 0, 0, 0
    salient = cv2.GaussianBlur(rng.random((480, 640)), (0, 0), 4) > 0.5
    r = int(np.ceil(width)) + 2
    big = _rectangle.pad_zeros(crop, r)
    outer = cv2.dilate(big, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0
    inner = cv2.dilate(big, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
    ring = outer & ~inner
    x0, y0 = 300 - r, 200 - r
    window = salient[y0 : y0 + big.shape[0], x0 : x0 + big.shape[1]]
    expected = np.count_nonzero(window & ring) / np.count_nonzero(ring)
    got = _rectangle.clutter(salient, crop, (300, 200), width)
    assert abs(got - expected) < 0.01
    # At the image corner only the part of the ring inside the image counts.
    corner = _rectangle.clutter(salient, crop, (-20, -10), width)
    assert 0.0 < corner < 1.0
