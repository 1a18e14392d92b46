"""The exact shortcuts of ROI_shape's features, K-means and passes give the results without them bit for bit."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from detect.enhance import enhance
from detect.pipeline import CHROMA_SHAPE, CLOSE_UP_SHAPE, DetectOptions, detect, downscale
from detect.roi import ShapeOptions, _shape, roi_shape, shape_features
from detect.roi._features import _median


@pytest.mark.parametrize("n", [1, 2, 3, 3072, 3073])
def test_median_is_numpys_bit_for_bit(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        x = (rng.normal(size=n) * rng.uniform(0.1, 50)).astype(np.float32)
        x[rng.random(n) < 0.2] = 0.0  # ties: many equal order statistics
        assert _median(x.copy()) == float(np.median(x))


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
