"""ROI_shape (Oleari et al., MARIS, Table II): features, K-means, regions, line pairs and the rectangle test."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from detect.enhance import check_bgr
from detect.roi._features import FeatureOptions, Features, shape_features
from detect.roi._kmeans import ClusterOptions, cluster, cluster_groups
from detect.roi._lines import LinePairOptions, LineSource
from detect.roi._rectangle import (
    RectangleOptions,
    ShapeCandidate,
    clutter_checked,
    outer_contour,
    pad_zeros,
    paste,
    rectangle_test,
)


@dataclass(frozen=True)
class RegionOptions:
    """Options of the regions cut from the clusters (pixels of the image as processed).

    Defaults: ours, tuned on: table2 seed 0 and the 46 EUVP photos (the paper labels the clusters as they are).

    Attributes
    ----------
    open_ksize : int
        px, elliptic opening of each cluster-group mask before connected components, so thin bridges to the
        background do not merge regions (0: none).
    close_ksize : int
        px, elliptic closing before the opening, bridging a pipe's lit and shadowed strips (0: none).
    min_area_fraction, max_area_fraction : float
        Bounds of a region's area as a share of the image.
    """

    open_ksize: int = 3
    close_ksize: int = 0
    min_area_fraction: float = 0.002
    max_area_fraction: float = 0.4


@dataclass(frozen=True)
class JoinOptions:
    """Options of the join of collinear fragments (:func:`join_fragments`; pixels of the image as processed).

    A fish or a weed in front of a pipe cuts its region into pieces that each fail the length test; pieces
    of one cluster group (one colour) that lie on one axis, have one width and leave a gap an occluder can
    fill are joined, and the join is tested as one more region (its visible length judged as one body). Ours
    (the paper tests each region alone); tuned on: table2-hard seed 0, checked on table2 seed 0 and the 46
    EUVP photos.

    Attributes
    ----------
    min_area_fraction : float
        A fragment's area as a share of the image (smaller specks are not pieces of a pipe).
    min_aspect : float
        A fragment's length / width (from its second moments; rounder pieces have no direction).
    max_angle_deg : float
        deg, between each fragment's axis and the line through the two centroids.
    max_offset : float
        The centroids' distance across that line, in mean widths.
    max_width_ratio : float
        Wider / narrower fragment.
    max_gap : float
        The gap between the fragments' ends along the line, in mean widths (a fish is about a pipe wide).
    min_gap_salient : float
        Share of each gap's pixels that stand out from the background (the salient pixels of the residual
        features): an occluder or the pipe's own unclustered pixels fill a real gap, plain seabed does not
        (a faint rail broken by noise). Without salient pixels (the paper's hue features) nothing is joined.
    max_occluded_gap : float
        A longer gap, up to this many mean widths, is joined when it is filled by an occluder: at least
        ``min_occluded_salient`` of it salient (a fish swimming along the pipe, a clump of weeds). Tuned on:
        table2-hard seed 0 (checked on table2 seed 0, the 46 EUVP photos, the tuning split of real-pipes-dev).
    min_occluded_salient : float
        Share of such a long gap that must be salient.
    max_fragments : int
        Fragments per cluster-group window considered (largest first), bounding the pair tests.
    """

    min_area_fraction: float = 0.0006
    min_aspect: float = 1.5
    max_angle_deg: float = 12.0
    max_offset: float = 0.35
    max_width_ratio: float = 1.6
    max_gap: float = 2.0
    min_gap_salient: float = 0.5
    max_occluded_gap: float = 3.5
    min_occluded_salient: float = 0.85
    max_fragments: int = 12


@dataclass(frozen=True)
class ShapeOptions:
    """Options of :func:`roi_shape`, one object per step; ``join`` None: no fragment joining (the paper's)."""

    features: FeatureOptions = FeatureOptions()
    clustering: ClusterOptions = ClusterOptions()
    regions: RegionOptions = RegionOptions()
    lines: LinePairOptions = LinePairOptions()
    rectangle: RectangleOptions = RectangleOptions()
    join: JoinOptions | None = JoinOptions()


@dataclass(frozen=True)
class SkippedRegion:
    """A region whose contour sides :func:`roi_shape` left unmeasured (HYBRID lines, a Hough pair passed
    elsewhere). crop: (h, w) uint8 padded crop, top-left pixel ``origin`` (x0, y0); area: pixels; label: cluster
    group; index: its place in ``ShapeResult.candidates``; contour: its :func:`outer_contour` (found once)."""

    crop: NDArray[np.uint8] = field(repr=False)
    origin: tuple[int, int]
    area: int
    label: int
    index: int
    contour: NDArray[np.int32] | None = field(repr=False, default=None)


@dataclass(frozen=True)
class ShapeResult:
    """Output of :func:`roi_shape`.

    Attributes
    ----------
    present : bool
        A candidate passed: the paper's shape-based decision.
    best : ShapeCandidate or None
        The first of ``ranked``; ``mask`` its (H, W) bool region.
    labels : (H, W) int32
        Cluster per pixel (-1: not clustered; all -1 when no salient region can hold a candidate).
    candidates : tuple of ShapeCandidate
        Every tested region, for diagnostics.
    ranked : tuple of ShapeCandidate
        The passed ones, best first: Hough-confirmed pairs before contour sides, then by score.
    skipped : tuple of SkippedRegion
        HYBRID lines: regions whose contour sides were not measured because a Hough pair passed
        (:func:`measure_skipped_sides` measures them).
    salient : (H, W) bool or None
        The clustered pixels (None: all), for the clutter ring of the skipped regions.
    """

    present: bool
    best: ShapeCandidate | None
    mask: NDArray[np.bool_] | None
    labels: NDArray[np.int32]
    candidates: tuple[ShapeCandidate, ...]
    ranked: tuple[ShapeCandidate, ...] = ()
    skipped: tuple[SkippedRegion, ...] = ()
    salient: NDArray[np.bool_] | None = field(default=None, repr=False)

    @property
    def sides_skipped(self) -> bool:
        """Some regions' contour sides were not measured (see ``skipped``)."""
        return bool(self.skipped)


def roi_shape(
    image_bgr: NDArray[np.uint8],
    options: ShapeOptions | None = None,
    roi: NDArray[np.bool_] | None = None,
    *,
    lab: NDArray[np.uint8] | None = None,
    features: Features | None = None,
) -> ShapeResult:
    """ROI_shape: K-means segmentation, regions, line pairs and the rotated-rectangle test.

    The features (:func:`shape_features`) are clustered (:func:`kmeans_histogram` or :func:`kmeans_pixels`);
    each cluster, each set of clusters of one colour (``merge_colour``) and, with salient-pixel features, all
    salient pixels together form a mask, opened (and closed) and cut into connected regions within the area
    bounds; each distinct region gets its line pair and the rectangle test (:func:`rectangle_test`), then the
    clutter ring. With HYBRID lines the regions without a passing Hough pair get their contour sides only
    when no region passed; otherwise they are returned in ``skipped``.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8
        Normally pre-processed.
    options : ShapeOptions
    roi : (H, W) bool or None
        Restricts the search.
    lab : (H, W, 3) uint8 or None
        CIELAB of the pre-processed image (``enhance_lab``), used by the RESIDUAL features instead of converting
        ``image_bgr``.
    features : Features or None
        ``shape_features(image_bgr, options.features, lab)`` if already computed.

    Returns
    -------
    ShapeResult
    """
    image_bgr = check_bgr(image_bgr)
    opt = options or ShapeOptions()
    reg, rect = opt.regions, opt.rectangle
    feat = shape_features(image_bgr, opt.features, lab) if features is None else features
    h, w = feat.F.shape[:2]
    min_area = reg.min_area_fraction * h * w
    max_area = reg.max_area_fraction * h * w
    min_length = 0.9 * rect.min_length_fraction * float(np.hypot(w, h))  # the cheap length test of rectangle_test
    ok_ = reg.open_ksize
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (ok_, ok_)) if ok_ else None
    ck = reg.close_ksize
    close_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (ck, ck)) if ck else None
    # A window mask with fewer pixels than this holds no region (the opening only removes pixels) and no two
    # fragments to join: its labelling is skipped.
    joins = opt.join is not None and feat.salient is not None
    least = min(min_area, 2 * opt.join.min_area_fraction * h * w) if joins else min_area
    hybrid = opt.lines.source is LineSource.HYBRID
    first_source = LineSource.HOUGH if hybrid else opt.lines.source
    candidates: list[ShapeCandidate] = []
    # Windows to label in: the whole image or, when only salient pixels were clustered, the boxes of the
    # salient regions big enough to hold a candidate (every group's region lies inside one of them).
    windows: list[tuple[int, int, int, int, int]] = [(0, 0, w, h, -1)]
    ccu = None
    if feat.salient is not None:
        pad = 2 + max(reg.open_ksize, ck)
        nu, ccu, su = _components(feat.salient.view(np.uint8))
        windows = []
        # A region lies inside its salient region's box (the opening, the closing and the ROI do not leave it),
        # so boxes whose diagonal is below the length bound hold no candidate.
        big = (su[:, cv2.CC_STAT_AREA] >= min_area) & (
            np.hypot(su[:, cv2.CC_STAT_WIDTH], su[:, cv2.CC_STAT_HEIGHT]) >= min_length
        )
        for i in np.flatnonzero(big):
            if i == 0:
                continue
            x, y, bw, bh = (int(v) for v in su[i, :4])
            windows.append((max(x - pad, 0), max(y - pad, 0), min(x + bw + pad, w), min(y + bh + pad, h), int(i)))
        if not windows:
            return _result([], np.full((h, w), -1, np.int32), (), feat.salient)  # nothing can pass: no clustering
    labels, centres = cluster(feat, opt.clustering)
    groups = cluster_groups(centres[:, : feat.colour_dims], opt.clustering.merge_colour, feat.circular[0])
    if feat.salient is not None and len(centres) > 1:
        groups.append(list(range(len(centres))))  # every salient pixel: a pipe split across clusters
    sizes = np.bincount(labels.ravel() + 1, minlength=len(centres) + 1)[1:]  # pixels per cluster (-1 skipped)
    seen: set[tuple[int, ...]] = set()
    tested: dict[tuple, ShapeCandidate] = {}
    deferred: list[SkippedRegion] = []
    for c, members in enumerate(groups):
        key = tuple(sorted(members))
        if key in seen or sizes[list(members)].sum() < min_area:
            continue  # a duplicate group, or too few pixels for any candidate: skip its labelling
        seen.add(key)
        for wx0, wy0, wx1, wy1, ui in windows:
            sub = labels[wy0:wy1, wx0:wx1]
            if len(members) == len(centres):
                mask = sub >= 0  # every cluster: every clustered pixel (labels are -1 or a cluster)
            else:
                mask = sub == members[0]
                for m in members[1:]:  # np.isin's overhead exceeds a few comparisons
                    mask |= sub == m
            if ccu is not None:
                mask &= ccu[wy0:wy1, wx0:wx1] == ui
            mask = mask.view(np.uint8)
            if roi is not None:
                mask &= roi[wy0:wy1, wx0:wx1].view(np.uint8)
            if close_kernel is not None:
                # Bridge a pipe's lit and shadowed strips: its middle can be as bright as the background.
                mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, close_kernel)
            if cv2.countNonZero(mask) < least:
                continue
            if kernel is not None:
                mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
            n, cc, stats = _components(mask)
            areas = stats[:, cv2.CC_STAT_AREA]
            # A region whose box diagonal is below the length test's bound cannot pass it (its rectangle's sides
            # are at most that diagonal): leave it out before the crop and the contour.
            long_enough = np.hypot(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]) >= min_length
            keep = np.flatnonzero((areas >= min_area) & (areas <= max_area) & long_enough)
            regions = []
            for i in keep[keep > 0]:
                x, y, bw, bh, area = (int(v) for v in stats[i])
                ox, oy = (x - 1 if x else 0), (y - 1 if y else 0)
                crop = (cc[oy : y + bh + 1, ox : x + bw + 1] == i).astype(np.uint8)
                regions.append((crop, ox, oy, area))
            if opt.join is not None and feat.salient is not None:
                sal = feat.salient[wy0:wy1, wx0:wx1]
                regions += join_fragments(cc, stats, sal, opt.join, (h, w), max_area, min_length)
            for crop, ox, oy, area in regions:
                crop = pad_zeros(crop, 1)
                origin = (wx0 + ox - 1, wy0 + oy - 1)
                # The same region often comes from several cluster groups: test it once.
                key = (origin, crop.shape, area, hash(crop.tobytes()))
                if key in tested:
                    candidates.append(replace(tested[key], label=c, component=len(candidates), passed=False))
                    continue  # a duplicate never ranks: the pipeline's few silhouette checks go to other regions
                outline = outer_contour(crop)
                cand = rectangle_test(
                    crop, origin, area, c, len(candidates), first_source, opt.lines, rect, (w, h), outline
                )
                if hybrid and not cand.passed and not (cand.lines is None and cand.aspect > 0):
                    # No passing Hough pair (and not stopped by the cheap tests): the contour sides may pass.
                    deferred.append(SkippedRegion(crop, origin, area, c, len(candidates), outline))
                cand = clutter_checked(cand, feat.salient, crop, origin, rect.max_clutter)
                tested[key] = cand
                candidates.append(cand)
    # Hybrid: a pair confirmed by straight Hough segments ranks before any contour sides (which can include a
    # shadow), so the contour sides of the regions without a Hough pair are measured only when no region has one.
    if deferred and not any(c.passed for c in candidates):
        _measure_sides(candidates, deferred, feat.salient, opt, (w, h))
        deferred = []
    return _result(candidates, labels, tuple(deferred), feat.salient)


def _components(mask: NDArray[np.uint8]) -> tuple[int, NDArray[np.int32], NDArray[np.int32]]:
    """8-connected regions of a (h, w) uint8 mask: ``(n, labels (h, w) int32, stats (n, 5) int32)`` as
    ``cv2.connectedComponentsWithStats`` (label 0 the background; stats x, y, w, h, area), with the BBDT
    algorithm: the same labels and stats, at ~0.4-0.7x the time of OpenCV's default (Spaghetti) with stats on
    the 256 x 192 masks of ROI_shape (one thread; ``scripts/bench_detect.py``)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_BBDT)
    return n, labels, stats


def measure_skipped_sides(result: ShapeResult, options: ShapeOptions | None = None) -> ShapeResult:
    """The contour sides of the regions :func:`roi_shape` skipped, tested and ranked with the others.

    The step to take when every Hough-confirmed candidate of a HYBRID result fails later checks: the same
    result as if the contour sides had been measured from the start (they rank after every Hough pair).

    Parameters
    ----------
    result : ShapeResult
        From ``roi_shape(image, options)``.
    options : ShapeOptions
        The same options.

    Returns
    -------
    ShapeResult
        ``result`` itself when nothing was skipped; else with the skipped regions tested and ``skipped`` empty.
    """
    if not result.skipped:
        return result
    opt = options or ShapeOptions()
    h, w = result.labels.shape
    candidates = list(result.candidates)
    _measure_sides(candidates, result.skipped, result.salient, opt, (w, h))
    return _result(candidates, result.labels, (), result.salient)


def _measure_sides(
    candidates: list[ShapeCandidate],
    regions: list[SkippedRegion] | tuple[SkippedRegion, ...],
    salient: NDArray[np.bool_] | None,
    opt: ShapeOptions,
    size: tuple[int, int],
) -> None:
    """Replace each region's candidate (in place) by its contour-side test."""
    for r in regions:
        cand = rectangle_test(r.crop, r.origin, r.area, r.label, r.index, LineSource.CONTOUR, opt.lines,
                              opt.rectangle, size, r.contour)  # fmt: skip
        candidates[r.index] = clutter_checked(cand, salient, r.crop, r.origin, opt.rectangle.max_clutter)


def _result(
    candidates: list[ShapeCandidate],
    labels: NDArray[np.int32],
    skipped: tuple[SkippedRegion, ...],
    salient: NDArray[np.bool_] | None,
) -> ShapeResult:
    ranked = tuple(sorted((c for c in candidates if c.passed), key=lambda c: (c.lines_from == "contour", -c.score)))
    best = ranked[0] if ranked else None
    mask = None
    if best is not None:
        mask = np.zeros(labels.shape, bool)
        x0, y0, _, _ = best.bbox
        paste(mask, best.region, x0, y0)
    return ShapeResult(best is not None, best, mask, labels, tuple(candidates), ranked, skipped, salient)


def join_fragments(
    cc: NDArray[np.int32],
    stats: NDArray[np.int32],
    salient: NDArray[np.bool_],
    opt: JoinOptions,
    image_hw: tuple[int, int],
    max_area: float,
    min_length: float,
) -> list[tuple[NDArray[np.uint8], int, int, int]]:
    """Collinear fragments of one cluster-group mask joined into regions (:class:`JoinOptions`).

    Each fragment's centroid, axis, length and width come from its second moments (a uniform band of length
    L has variance L^2 / 12 along it). Two fragments join when each axis lies within ``max_angle_deg`` of the
    line through their centroids, the centroids are within ``max_offset`` mean widths across it, the widths
    agree within ``max_width_ratio`` and the gap between their ends is at most ``max_occluded_gap`` mean widths;
    joined pairs chain. A chain's region is its fragments with each gap between neighbours along the line
    filled by the convex hull of the two neighbours (the occluder's place), kept when at least
    ``min_gap_salient`` of every gap is salient (``min_occluded_salient`` of a gap longer than ``max_gap``
    widths), it spans at least ``min_length`` px and has at most ``max_area`` pixels.

    Parameters
    ----------
    cc, stats : (h, w) int32 and (n, 5) int32
        ``cv2.connectedComponentsWithStats`` of the mask (label 0 the background).
    salient : (h, w) bool
        The salient pixels of the same window.
    image_hw : (H, W)
        The image's size (for ``min_area_fraction``).

    Returns
    -------
    list of (crop (h', w') uint8, x0, y0, area)
        Each joined region's crop with a one-pixel margin where the mask allows, its top-left pixel in ``cc``.
    """
    areas = stats[:, cv2.CC_STAT_AREA]
    ids = np.flatnonzero(areas >= opt.min_area_fraction * image_hw[0] * image_hw[1])
    ids = ids[ids > 0]
    if len(ids) < 2:
        return []
    ids = ids[np.argsort(-areas[ids], kind="stable")][: opt.max_fragments]
    # Second moments of the fragments, from their boxes only.
    frags = []
    for i in ids:
        x, y, bw, bh, _ = (int(v) for v in stats[i])
        vs, us = np.nonzero(cc[y : y + bh, x : x + bw] == i)
        P = np.stack([us + x, vs + y], axis=1).astype(np.float64)
        c = P.mean(axis=0)
        evals, evecs = np.linalg.eigh(_covariance(P - c) if len(P) > 2 else np.eye(2))
        length, width = np.sqrt(12.0 * max(evals[1], 0.0)), np.sqrt(12.0 * max(evals[0], 0.0))
        if width < 1.0 or length < opt.min_aspect * width:
            continue
        frags.append((int(i), c, evecs[:, 1], length, width))
    if len(frags) < 2:
        return []
    cos_tol = np.cos(np.radians(opt.max_angle_deg))
    longest = max(opt.max_gap, opt.max_occluded_gap)
    parent = list(range(len(frags)))

    def root(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for a in range(len(frags)):
        _, ca, da, la, wa = frags[a]
        for b in range(a + 1, len(frags)):
            _, cb, db, lb, wb = frags[b]
            v = cb - ca
            dist = float(np.hypot(*v))
            if dist < 1e-9 or max(wa, wb) > opt.max_width_ratio * min(wa, wb):
                continue
            d = v / dist
            wm = 0.5 * (wa + wb)
            gap = dist - 0.5 * (la + lb)
            if abs(d @ da) < cos_tol or abs(d @ db) < cos_tol or gap > longest * wm:
                continue
            # Across the line through the centroids: each fragment's far end must stay on it too.
            n = np.array([-d[1], d[0]])
            off = max(abs(n @ da) * 0.5 * la, abs(n @ db) * 0.5 * lb)
            if off > opt.max_offset * wm:
                continue
            parent[root(b)] = root(a)
    chains: dict[int, list[int]] = {}
    for k in range(len(frags)):
        chains.setdefault(root(k), []).append(k)
    out = []
    H, W = cc.shape
    for members in chains.values():
        if len(members) < 2:
            continue
        labels_ = [frags[k][0] for k in members]
        x0 = min(int(stats[i, 0]) for i in labels_)
        y0 = min(int(stats[i, 1]) for i in labels_)
        x1 = max(int(stats[i, 0] + stats[i, 2]) for i in labels_)
        y1 = max(int(stats[i, 1] + stats[i, 3]) for i in labels_)
        if np.hypot(x1 - x0, y1 - y0) < min_length:
            continue  # the chain's box cannot hold a rectangle long enough
        ox, oy = max(x0 - 1, 0), max(y0 - 1, 0)
        sub = cc[oy : min(y1 + 1, H), ox : min(x1 + 1, W)]
        crop = sub == labels_[0]
        for i in labels_[1:]:  # np.isin's overhead exceeds a few comparisons
            crop |= sub == i
        crop = crop.view(np.uint8)
        # Neighbours along the chain's direction (its largest fragment's axis): fill the gap between each two.
        axis = frags[members[0]][2]
        order = sorted(members, key=lambda k: float(frags[k][1] @ axis))
        sal = salient[oy : oy + sub.shape[0], ox : ox + sub.shape[1]]
        bridged = True
        for k0, k1 in zip(order[:-1], order[1:], strict=True):
            pts = np.argwhere((sub == frags[k0][0]) | (sub == frags[k1][0]))[:, ::-1].astype(np.int32)
            hull = np.zeros_like(crop)
            cv2.fillConvexPoly(hull, cv2.convexHull(pts), 1)
            gap = (hull > 0) & (crop == 0)
            n_gap = int(np.count_nonzero(gap))
            (_, c0, _, l0, w0), (_, c1, _, l1, w1) = frags[k0], frags[k1]
            long_gap = float(np.hypot(*(c1 - c0))) - 0.5 * (l0 + l1) > opt.max_gap * 0.5 * (w0 + w1)
            need = opt.min_occluded_salient if long_gap else opt.min_gap_salient
            if n_gap and np.count_nonzero(gap & sal) < need * n_gap:
                bridged = False  # plain background between the pieces: not one body behind an occluder
                break
            crop |= hull
        area = int(np.count_nonzero(crop))
        if bridged and area <= max_area:
            out.append((crop, ox, oy, area))
    return out


def _covariance(D: NDArray[np.float64]) -> NDArray[np.float64]:
    """``np.cov(D.T)`` of points D (N, 2), N >= 2: numpy's own steps (a copy, its mean taken off again, the
    product, divided by N - 1), the same bits without its argument handling (~20 us per fragment)."""
    X = np.array(D.T, ndmin=2, dtype=np.float64)
    X -= X.mean(axis=1)[:, None]
    c = np.dot(X, X.T)
    c *= np.true_divide(1, X.shape[1] - 1)
    return c
