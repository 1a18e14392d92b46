"""Region proposals from unions of touching fragments of different K-means clusters (ours).

A pipe's lit top, shaded underside and printed band fall into different colour clusters; each piece alone is a
wedge or a strip without two parallel sides, and ROI_shape's union of every salient pixel also takes in whatever
touches the pipe (a banana beside a can, a fish on a pipe). The union of two or three *touching* pieces of
different clusters is local: it joins the halves of one body without its neighbours, which are other pieces. Each
union is tested exactly as a ROI_shape region (:func:`detect.roi.rectangle_test`, the clutter ring).

Pixels of the image as processed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from detect.roi._lines import LineSource
from detect.roi._rectangle import ShapeCandidate, clutter_checked, outer_contour, pad_zeros, rectangle_test
from detect.roi._shape import ShapeOptions, ShapeResult, _components

__all__ = ["UnionOptions", "cluster_unions"]


@dataclass(frozen=True)
class UnionOptions:
    """Options of :func:`cluster_unions` (pixels of the image as processed).

    Defaults: ours, tuned on: table2-hard seed 0's frames that the K-means passes leave empty and the tuning split
    of real-pipes-dev (checked on the 46 EUVP photos); ``min_fragment_fraction`` is ROI_shape's minimum region
    area (:class:`detect.roi.RegionOptions`).

    Attributes
    ----------
    min_fragment_fraction : float
        A fragment's area as a share of the image (smaller specks are not a piece of a body).
    touch_px : int
        px, two fragments touch when one dilated by this much overlaps the other.
    close_ksize : int
        px, elliptic closing of a union (the thin seam between a lit and a shaded strip; 0: none).
    max_members : int
        2 or 3: pairs of touching fragments, and with 3 also chains of three.
    max_unions : int
        Unions tested per frame, largest first (bounds the cost on cluttered frames).
    max_candidates : int
        Passed unions returned, best first.
    min_member_span : float
        Every fragment of a union spans at least this share of its rectangle's length (the lit and the shaded
        strip of one body run along all of it; a blob beside a straight object does not); 0: not tested.
    passes : int
        In :func:`detect.pipeline.detect`: the clusterings of this many ROI_shape passes (first first) are joined
        (each pass clusters on other features, so a pipe's pieces touch in one clustering and not in another;
        tuned on: table2-hard seed 0, with the tuning split of real-pipes-dev and EUVP checked).
    """

    min_fragment_fraction: float = 0.002
    touch_px: int = 1
    close_ksize: int = 3
    max_members: int = 3
    max_unions: int = 60
    max_candidates: int = 3
    min_member_span: float = 0.0
    passes: int = 3

    def __post_init__(self) -> None:
        if self.max_members not in (2, 3):
            raise ValueError(f"max_members must be 2 or 3, got {self.max_members!r}")
        if self.max_unions < 1 or self.max_candidates < 1 or self.passes < 1:
            raise ValueError("max_unions, max_candidates and passes must be >= 1")


def cluster_unions(
    result: ShapeResult, shape: ShapeOptions | None = None, options: UnionOptions | None = None
) -> tuple[ShapeCandidate, ...]:
    """Unions of touching fragments of different clusters that pass the rectangle test, best first.

    Each cluster of ``result.labels`` is opened (``shape.regions.open_ksize``) and cut into connected fragments
    of at least ``min_fragment_fraction`` of the image; fragments of different clusters touch when one dilated by
    ``touch_px`` overlaps the other. Every touching pair, and with ``max_members`` 3 every chain of three, is
    joined (closed by ``close_ksize``) and, when its box can hold a long enough rectangle and its area is within
    ``shape.regions``' bounds, tested by :func:`detect.roi.rectangle_test` (Hough pair, else contour sides) and
    the clutter ring; at most ``max_unions`` unions, largest first. Contour sides rank after every Hough pair, so
    they are measured only when fewer than ``max_candidates`` unions passed with a Hough pair.

    Parameters
    ----------
    result : ShapeResult
        A :func:`detect.roi.roi_shape` pass (its ``labels`` and ``salient``).
    shape : ShapeOptions
        That pass's options.
    options : UnionOptions

    Returns
    -------
    tuple of ShapeCandidate
        Passed, ``label`` -2, ``lines_from`` the line source that passed, by score.
    """
    sopt = shape or ShapeOptions()
    opt = options or UnionOptions()
    labels = result.labels
    h, w = labels.shape
    reg, rect = sopt.regions, sopt.rectangle
    min_area, max_area = reg.min_area_fraction * h * w, reg.max_area_fraction * h * w
    min_length = 0.9 * rect.min_length_fraction * float(np.hypot(w, h))
    k = int(labels.max()) + 1
    if k < 2:
        return ()
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (reg.open_ksize,) * 2) if reg.open_ksize else None
    frag = np.zeros((h, w), np.int32)
    boxes: list[tuple[int, int, int, int]] = []
    areas: list[int] = []
    for c in range(k):
        m = (labels == c).view(np.uint8)
        if kernel is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, kernel)
        n, cc, st = _components(m)  # BBDT: the same labels and stats, ~half the time
        keep = np.flatnonzero(st[:, cv2.CC_STAT_AREA] >= opt.min_fragment_fraction * h * w)
        keep = keep[keep > 0]
        if not len(keep):
            continue  # specks only
        lut = np.zeros(n, np.int32)
        lut[keep] = np.arange(len(boxes) + 1, len(boxes) + 1 + len(keep))
        np.add(frag, lut[cc], out=frag)  # the clusters are disjoint: frag is 0 under this cluster's fragments
        for i in keep:
            x, y, bw, bh, a = (int(v) for v in st[i])
            boxes.append((x, y, x + bw, y + bh))
            areas.append(a)
    if len(boxes) < 2:
        return ()
    # Touching fragments: the labels under each fragment's dilation.
    big = cv2.dilate(frag.astype(np.float32), np.ones((2 * opt.touch_px + 1,) * 2, np.uint8))  # max label nearby
    small = -cv2.dilate(-np.where(frag > 0, frag, 1 << 20).astype(np.float32), np.ones((2 * opt.touch_px + 1,) * 2))
    lo_hi = []
    for a_img in (big, small):
        a_lab = a_img.astype(np.int32)  # exact: labels below 2^20 are whole numbers in float32
        sel = (frag > 0) & (a_lab > 0) & (a_lab < (1 << 20)) & (a_lab != frag)
        p, q = frag[sel], a_lab[sel]
        lo_hi.append((np.minimum(p, q), np.maximum(p, q)))
    lo, hi = (np.concatenate(v) for v in zip(*lo_hi, strict=True))
    # Each touching pair once, added in the order of its first pixel (a set's order depends on the order of
    # insertion: the same set as adding every pixel's pair in turn, and so the same unions and ties).
    _, first = np.unique((lo.astype(np.int64) << 21) | hi, return_index=True)
    pairs = set()
    for i in np.sort(first).tolist():
        pairs.add((int(lo[i]), int(hi[i])))
    groups = {tuple(p) for p in pairs}
    if opt.max_members == 3:
        nbrs: dict[int, set[int]] = {}
        for p, q in pairs:
            nbrs.setdefault(p, set()).add(q)
            nbrs.setdefault(q, set()).add(p)
        for b, ns in nbrs.items():
            for a in ns:
                for c in ns:
                    if a < c:
                        groups.add(tuple(sorted((a, b, c))))

    def box(g: tuple[int, ...]) -> tuple[int, int, int, int]:
        bs = [boxes[i - 1] for i in g]
        return min(b[0] for b in bs), min(b[1] for b in bs), max(b[2] for b in bs), max(b[3] for b in bs)

    todo = []
    for g in groups:
        x0, y0, x1, y1 = box(g)
        area = sum(areas[i - 1] for i in g)
        if np.hypot(x1 - x0, y1 - y0) >= min_length and min_area <= area <= max_area:
            todo.append((area, g))
    todo.sort(key=lambda t: -t[0])
    close = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (opt.close_ksize,) * 2) if opt.close_ksize else None
    out: list[ShapeCandidate] = []
    unmeasured = []  # unions whose Hough pair failed after the cheap tests passed: their contour sides may pass
    for _, g in todo[: opt.max_unions]:
        x0, y0, x1, y1 = box(g)
        ox, oy = max(x0 - 2, 0), max(y0 - 2, 0)
        sub = frag[oy : min(y1 + 2, h), ox : min(x1 + 2, w)]
        inside = sub == g[0]
        for i in g[1:]:  # np.isin's overhead exceeds a few comparisons
            inside |= sub == i
        crop = inside.view(np.uint8)
        if close is not None:
            crop = cv2.morphologyEx(crop, cv2.MORPH_CLOSE, close)
        crop = pad_zeros(crop, 1)
        origin = (ox - 1, oy - 1)
        n_px = int(np.count_nonzero(crop))
        outline = outer_contour(crop)  # found once for both line sources
        cand = rectangle_test(crop, origin, n_px, -2, len(out), LineSource.HOUGH, sopt.lines, rect, (w, h), outline)
        if cand.passed:
            _keep(out, cand, result.salient, crop, origin, sub, g, opt, rect.max_clutter)
        elif not (cand.lines is None and cand.aspect > 0):  # the cheap tests, the same for both sources, passed
            unmeasured.append((crop, origin, n_px, outline, sub, g))
    # Contour sides rank after every Hough pair: with max_candidates Hough-confirmed unions none of them is returned.
    if len(out) < opt.max_candidates:
        for crop, origin, n_px, outline, sub, g in unmeasured:
            cand = rectangle_test(
                crop, origin, n_px, -2, len(out), LineSource.CONTOUR, sopt.lines, rect, (w, h), outline
            )
            if cand.passed:
                _keep(out, cand, result.salient, crop, origin, sub, g, opt, rect.max_clutter)
    out.sort(key=lambda c: (c.lines_from == "contour", -c.score))
    return tuple(replace(c, component=i) for i, c in enumerate(out[: opt.max_candidates]))


def _keep(
    out: list[ShapeCandidate],
    cand: ShapeCandidate,
    salient: NDArray[np.bool_] | None,
    crop: NDArray[np.uint8],
    origin: tuple[int, int],
    sub: NDArray[np.int32],
    group: tuple[int, ...],
    opt: UnionOptions,
    max_clutter: float,
) -> None:
    """Append a union whose rectangle test passed to ``out`` when it also passes the clutter ring and the
    member-span test."""
    cand = clutter_checked(cand, salient, crop, origin, max_clutter)
    sub_origin = (origin[0] + 1, origin[1] + 1)  # the crop was padded by one pixel
    if cand.passed and (opt.min_member_span <= 0 or _spans(sub, group, sub_origin, cand) >= opt.min_member_span):
        out.append(cand)


def _spans(sub: NDArray[np.int32], group: tuple[int, ...], origin: tuple[int, int], cand: ShapeCandidate) -> float:
    """The smallest share of the candidate's rectangle length that one fragment of ``group`` spans along its axis
    (``sub``: the fragment labels of the crop whose top-left pixel is ``origin``; 1st-99th percentile)."""
    (cu, cv_), (length, _), ang = cand.rect
    d = np.array([np.cos(np.radians(ang)), np.sin(np.radians(ang))])
    worst = 1.0
    for i in group:
        vs, us = np.nonzero(sub == i)
        a = (us + origin[0] - cu) * d[0] + (vs + origin[1] - cv_) * d[1]
        lo, hi = np.percentile(a, [1, 99])
        worst = min(worst, float((hi - lo) / max(length, 1.0)))
    return worst
