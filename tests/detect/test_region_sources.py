"""The region sources beyond single K-means clusters: unions of touching clusters, pairs of edge segments."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest
from drawn_band import band_coverage

from detect.enhance import enhance
from detect.pipeline import DetectOptions, detect, downscale
from detect.roi import (
    SegmentOptions,
    ShapeOptions,
    UnionOptions,
    cluster_unions,
    measure_skipped_sides,
    roi_shape,
    segment_pairs,
    shape_features,
)
from robots.sim.dataset import _table2_plan
from robots.sim.dataset._table2_hard import hard_frame


def _covered(cand, gt_work: np.ndarray) -> float:
    """Share of the (working-resolution) pipe mask inside a candidate's region."""
    m = np.zeros_like(gt_work)
    x0, y0, w, h = cand.bbox
    m[y0 : y0 + h, x0 : x0 + w] = cand.region[: gt_work.shape[0] - y0, : gt_work.shape[1] - x0]
    return float(np.count_nonzero(m & gt_work) / np.count_nonzero(gt_work))


@pytest.mark.slow
def test_a_pipe_split_across_clusters_and_touching_a_neighbour_is_found_by_the_union_of_its_pieces() -> None:
    # table2-hard seed 0 frame 37, rendered as the dataset writes it: an orange pipe whose pieces fall into
    # different clusters; no ROI_shape pass has a region holding half of it, and the detector without the
    # unions reports nothing.
    h = hard_frame(37, _table2_plan(300, 0)[37], 0)
    ok, buf = cv2.imencode(".jpg", h.image, [cv2.IMWRITE_JPEG_QUALITY, 85])
    image = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    gt = h.mask.astype(bool)
    opt = DetectOptions()
    work = downscale(image, opt.work_width)
    gt_work = cv2.resize(gt.view(np.uint8), (work.shape[1], work.shape[0]), interpolation=cv2.INTER_AREA) > 0
    enhanced = enhance(work, opt.enhance)
    lab = cv2.cvtColor(enhanced, cv2.COLOR_BGR2LAB)
    for shape_opt in (opt.shape, *opt.fallback_shapes):
        shape = measure_skipped_sides(roi_shape(enhanced, shape_opt, lab=lab), shape_opt)
        assert all(_covered(c, gt_work) < 0.5 for c in shape.ranked)
        if shape_opt is opt.shape:
            first = shape
    unions = cluster_unions(first, opt.shape, opt.unions)
    assert max(_covered(c, gt_work) for c in unions) > 0.5  # the K-means regions' bound above

    assert not detect(image, replace(opt, unions=None)).present
    det = detect(image, opt)
    assert det.present
    iou = np.count_nonzero(det.mask & gt) / np.count_nonzero(det.mask | gt)
    assert iou > 0.7  # the whole body, not a piece of it
    # Its axis along the pipe's: the mean direction of the two lines against the rendered silhouettes'.
    true = np.asarray(h.record["target"]["image_lines"])

    def axis_deg(lines: np.ndarray) -> float:
        return float(np.degrees(np.arctan2(-lines[0][0], lines[0][1])) % 180.0)

    err = abs(axis_deg(det.lines) - axis_deg(true)) % 180.0
    assert min(err, 180.0 - err) < 3.0  # the real-data target for the axis error


def test_unions_need_two_clusters_and_valid_options() -> None:
    image = np.full((96, 128, 3), 120, np.uint8)
    shape = roi_shape(image, ShapeOptions())
    assert cluster_unions(shape) == ()  # nothing salient: no fragment, no union
    with pytest.raises(ValueError, match="max_members"):
        UnionOptions(max_members=4)


def test_segment_pairs_find_the_two_sides_of_a_drawn_band() -> None:
    # A band 120 x 14 px at 20 deg on a plain background, drawn with antialiased edges: the best pair's lines lie
    # on its true edges.
    W, H = 256, 192
    cover, truth = band_coverage((W, H), np.array([128.0, 96.0]), math.radians(20.0), 120.0, 14.0)
    rng = np.random.default_rng(0)
    img = np.array([90.0, 120.0, 110.0]) * (1 - cover[..., None]) + np.array([60.0, 140.0, 220.0]) * cover[..., None]
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    lab = cv2.cvtColor(img, cv2.COLOR_BGR2LAB)
    feats = shape_features(img, ShapeOptions().features, lab)
    pairs = segment_pairs(feats.residual, SegmentOptions(), salient=feats.salient)
    assert pairs
    best = pairs[0]
    assert abs(best.rect[1][1] - 14.0) < 1.5  # px, the width within the LSD's sub-pixel accuracy on a blurred edge
    centre = np.array([128.0, 96.0, 1.0])
    for ln in best.lines:
        # Each line lies on one true edge: the same normal (up to sign), offset within 1 px at the band's centre.
        aligned = [t * np.sign(ln[:2] @ t[:2]) for t in truth]
        t = min(aligned, key=lambda t: abs((ln - t) @ centre))
        assert ln[:2] @ t[:2] > math.cos(math.radians(2.0))
        assert abs((ln - t) @ centre) < 1.0
    with pytest.raises(ValueError, match="channels"):
        SegmentOptions(channels=(3,))
