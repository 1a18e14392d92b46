"""Region proposals from pairs of long near-parallel edge segments: a second ROI_shape source (ours).

ROI_shape's regions are connected pieces of K-means colour clusters; a pipe whose body is split across clusters
(a lit top, a shaded underside, print, weeds, fish) or merged with a neighbour never becomes one region. Its two
silhouettes are still long straight edges. This source finds the image's straight edge segments (the Line
Segment Detector of von Gioi et al., ``cv2.createLineSegmentDetector``) on the lightness and on the chroma of the
pre-processed image, joins collinear pieces an occluder broke apart, and pairs segments that are parallel,
overlap along their length and lie a plausible pipe width apart. Each pair becomes a :class:`ShapeCandidate` whose
region is the band between its lines over their overlap, so the pipeline judges it exactly as a K-means region
(refined lines, body evidence, flat-patch test, verifier): the pair only proposes, the body's evidence decides.

Pixels of the image as processed: ``(u, v)`` = (col, row), lines ``(a, b, c)`` with ``a u + b v + c = 0``,
``a^2 + b^2 = 1``, oriented with the band on their positive side.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from detect.roi._lines import angle_diff_deg, line_through
from detect.roi._rectangle import ShapeCandidate, clutter

__all__ = ["SegmentOptions", "edge_segments", "segment_pairs"]


@dataclass(frozen=True)
class SegmentOptions:
    """Options of the segment-pair proposals (:func:`segment_pairs`; pixels of the image as processed).

    Defaults: ours, tuned on: table2-hard seed 0 and the tuning split of real-pipes-dev (checked on table2
    seed 0 and the 46 EUVP photos).

    Attributes
    ----------
    channels : tuple of int
        CIELAB channels searched for segments (0 lightness, 1 a, 2 b): a pipe's side can differ from its
        surroundings in lightness (shading) or in colour only.
    blur_px : float
        px, Gaussian sigma applied to each channel before LSD (0: none): the pre-processing's CLAHE noise breaks
        a soft silhouette into short pieces.
    stretch : bool
        Each channel's 1st-99th percentile is stretched to 0-255 before LSD (its gradient threshold is absolute;
        chroma spans a few levels under water).
    min_segment_fraction : float
        A segment's length as a share of the image diagonal, after collinear pieces are joined.
    join_angle_deg, join_offset_px, join_gap_fraction : float
        Two pieces join when their directions agree within ``join_angle_deg``, each one's ends lie within
        ``join_offset_px`` of the other's line and the gap between them is at most ``join_gap_fraction`` of the
        image diagonal (a fish or a weed across the silhouette).
    border_px : float
        px, a segment with both ends this close to one image border is dropped.
    max_segments : int
        The longest segments kept for pairing (bounds the pair tests).
    angle_tol_deg : float
        Two segments of a pair are parallel within this angle (perspective makes a receding pipe's sides
        converge by a few degrees).
    min_width_px : float
        px between the two segments.
    min_aspect, max_aspect : float
        Bounds of the overlap length / width.
    min_length_fraction : float
        The overlap's length as a share of the image diagonal (the rectangle test's length bound).
    min_overlap : float
        The overlap along the axis as a share of the longer segment.
    max_width_fraction : float
        Width as a share of the image's shorter side.
    min_body_salient : float
        With ``salient`` pixels: the band's salient share, at least this.
    min_salient_step : float
        With ``salient`` pixels: the band's salient share minus that of the more salient of the two strips
        half a width wide beside it (a pipe stands out from its surroundings; grout lines, plank seams and
        ripples do not), at least this; the pairs rank by it too.
    max_clutter : float
        With ``salient`` pixels: a pair fails when more than this share of the ring around its band is salient
        (:func:`detect.roi._rectangle.clutter`, the rectangle test's ring and threshold).
    max_pairs : int
        Pairs returned, best first (each one costs a full-resolution refinement and the body evidence).
    """

    channels: tuple[int, ...] = (0, 1, 2)
    blur_px: float = 0.0
    stretch: bool = True
    magnitude: bool = True
    min_segment_fraction: float = 0.06
    join_angle_deg: float = 3.0
    join_offset_px: float = 1.5
    join_gap_fraction: float = 0.08
    border_px: float = 3.0
    max_segments: int = 40
    angle_tol_deg: float = 6.0
    min_width_px: float = 3.0
    min_aspect: float = 2.0
    max_aspect: float = 16.0
    min_length_fraction: float = 0.12
    min_overlap: float = 0.6
    max_width_fraction: float = 0.35
    min_body_salient: float = 0.0
    min_salient_step: float = 0.3
    max_clutter: float = 0.45
    max_pairs: int = 3

    def __post_init__(self) -> None:
        if (not self.channels and not self.magnitude) or any(c not in (0, 1, 2) for c in self.channels):
            raise ValueError(f"channels must be CIELAB channel indices 0, 1 or 2, got {self.channels!r}")
        if not isinstance(self.max_pairs, int | np.integer) or self.max_pairs < 1:
            raise ValueError(f"max_pairs must be an integer >= 1, got {self.max_pairs!r}")
        if not 0.0 < self.angle_tol_deg < 45.0:
            raise ValueError(f"angle_tol_deg must be in (0, 45) deg, got {self.angle_tol_deg!r}")


def edge_segments(lab: NDArray[np.uint8], options: SegmentOptions | None = None) -> NDArray[np.float64]:
    """The long straight edge segments of a CIELAB image, collinear pieces joined.

    LSD on each channel of ``options.channels``; pieces that lie on one line (within ``join_angle_deg`` and
    ``join_offset_px``) with a gap of at most ``join_gap_fraction`` of the diagonal are joined greedily, longest
    first, into the segment spanning them; segments shorter than ``min_segment_fraction`` of the diagonal are
    dropped.

    Parameters
    ----------
    lab : (H, W, 3) uint8
        CIELAB of the pre-processed image.

    Returns
    -------
    (N, 5) float64
        ``(x1, y1, x2, y2, support)`` per segment, longest first; ``support`` the summed length of its pieces.

    Raises
    ------
    ValueError
        ``lab`` not (H, W, 3) uint8.
    """
    opt = options or SegmentOptions()
    lab = np.asarray(lab)
    if lab.ndim != 3 or lab.shape[2] < 3:
        raise ValueError(f"lab must be an (H, W, C) image with channels {opt.channels}, got shape {lab.shape}")
    H, W = lab.shape[:2]
    diag = float(np.hypot(W, H))
    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
    planes = [lab[:, :, ch].astype(np.float32) for ch in opt.channels]
    if opt.magnitude:
        # Each channel's offset from its median in units of its 90th-percentile offset, then their norm.
        z = [lab[:, :, ch].astype(np.float32) for ch in range(3)]
        z = [(p - np.median(p)) / max(float(np.percentile(np.abs(p - np.median(p)), 90)), 1e-6) for p in z]
        planes.append(np.sqrt(z[0] ** 2 + z[1] ** 2 + z[2] ** 2))
    found = []
    for img in planes:
        if opt.stretch:
            lo_, hi_ = np.percentile(img, [1, 99])
            img = (img - lo_) * (255.0 / max(float(hi_ - lo_), 1e-6))
        img = np.clip(img, 0, 255).astype(np.uint8)
        if opt.blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), opt.blur_px)
        segs = lsd.detect(img)[0]
        if segs is not None:
            found.append(segs.reshape(-1, 4).astype(np.float64))
    if not found:
        return np.zeros((0, 5))
    S = np.concatenate(found)
    lengths = np.hypot(S[:, 2] - S[:, 0], S[:, 3] - S[:, 1])
    # Pieces shorter than half the kept length are mostly noise (the stretched planes are noisy) and cost the joins.
    keep = lengths >= 0.5 * opt.min_segment_fraction * diag
    order = np.flatnonzero(keep)[np.argsort(-lengths[keep], kind="stable")][: 5 * opt.max_segments]
    S, lengths = S[order], lengths[order]
    used = np.zeros(len(S), bool)
    out = []
    cos_tol = np.cos(np.radians(opt.join_angle_deg))
    max_gap = opt.join_gap_fraction * diag
    for i in range(len(S)):
        if used[i]:
            continue
        used[i] = True
        p, q = S[i, :2], S[i, 2:4]
        d = (q - p) / max(lengths[i], 1e-9)
        n = np.array([-d[1], d[0]])
        c = n @ p
        lo, hi = 0.0, float(lengths[i])
        support = float(lengths[i])
        rest = np.flatnonzero(~used)
        if len(rest):
            R = S[rest]
            dr = (R[:, 2:4] - R[:, :2]) / np.maximum(lengths[rest, None], 1e-9)
            near = (
                (np.abs(dr @ d) >= cos_tol)
                & (np.abs(R[:, :2] @ n - c) <= opt.join_offset_px)
                & (np.abs(R[:, 2:4] @ n - c) <= opt.join_offset_px)
            )
            for k in rest[near]:  # longest first: the joined extent grows outward
                a, b = sorted((float((S[k, :2] - p) @ d), float((S[k, 2:4] - p) @ d)))
                if a - hi <= max_gap and lo - b <= max_gap:
                    lo, hi = min(lo, a), max(hi, b)
                    support += float(lengths[k])
                    used[k] = True
        if hi - lo >= opt.min_segment_fraction * diag:
            out.append([*(p + lo * d), *(p + hi * d), min(support, hi - lo)])
    if not out:
        return np.zeros((0, 5))
    E = np.array(out)
    # The image border and a cut along it are straight: a segment with both ends on one border is no silhouette.
    b = opt.border_px
    on_border = (
        ((E[:, 0] < b) & (E[:, 2] < b))
        | ((E[:, 1] < b) & (E[:, 3] < b))
        | ((E[:, 0] > W - 1 - b) & (E[:, 2] > W - 1 - b))
        | ((E[:, 1] > H - 1 - b) & (E[:, 3] > H - 1 - b))
    )
    E = E[~on_border]
    return E[np.argsort(-np.hypot(E[:, 2] - E[:, 0], E[:, 3] - E[:, 1]), kind="stable")][: opt.max_segments]


def segment_pairs(
    lab: NDArray[np.uint8],
    options: SegmentOptions | None = None,
    *,
    salient: NDArray[np.bool_] | None = None,
    segments: NDArray[np.float64] | None = None,
) -> tuple[ShapeCandidate, ...]:
    """Pairs of long near-parallel edge segments as ROI_shape candidates, best first.

    Two segments (:func:`edge_segments`) pair when their directions agree within ``angle_tol_deg``, their
    extents along the mean direction overlap by at least ``min_overlap`` of the shorter one, and the overlap,
    ``length``, and their distance across it, ``width``, make a plausible pipe: ``width >= min_width_px``, at
    most ``max_width_fraction`` of the shorter image side, ``min_aspect <= length / width <= max_aspect`` and
    ``length >= min_length_fraction`` x diagonal. A pair ranks by ``coverage x length`` (``coverage``: the two
    segments' support inside the overlap over ``2 length``); a pair whose band holds most of a better pair's
    band is left out (nested and shifted copies of one body). Up to ``max_pairs`` are returned.

    Parameters
    ----------
    lab : (H, W, 3) uint8
        CIELAB of the pre-processed image.
    options : SegmentOptions
    segments : (N, 5) float64 or None
        :func:`edge_segments` of ``lab`` if already found.

    Returns
    -------
    tuple of ShapeCandidate
        Each passed, ``lines_from`` ``"segments"``, ``label`` -1, ``region`` the band between its lines over the
        overlap (a filled rotated rectangle: ``fill`` and ``inside`` 1), ``score`` ``coverage x`` its pixels.

    Raises
    ------
    ValueError
        ``lab`` not (H, W, 3) uint8.
    """
    opt = options or SegmentOptions()
    E = edge_segments(lab, opt) if segments is None else np.asarray(segments, dtype=np.float64)
    H, W = lab.shape[:2]
    diag = float(np.hypot(W, H))
    if len(E) < 2:
        return ()
    L = np.hypot(E[:, 2] - E[:, 0], E[:, 3] - E[:, 1])
    ang = np.degrees(np.arctan2(E[:, 3] - E[:, 1], E[:, 2] - E[:, 0])) % 180.0
    max_width = opt.max_width_fraction * min(W, H)
    found = []
    close = np.triu(angle_diff_deg(ang[:, None], ang[None, :]) <= opt.angle_tol_deg, 1)
    for i, j in zip(*np.nonzero(close), strict=True):
        di = (E[i, 2:4] - E[i, :2]) / L[i]
        dj = (E[j, 2:4] - E[j, :2]) / L[j]
        if di @ dj < 0:
            dj = -dj
        d = (di * L[i] + dj * L[j]) / np.linalg.norm(di * L[i] + dj * L[j])
        n = np.array([-d[1], d[0]])
        oi = float(n @ (E[i, :2] + E[i, 2:4])) / 2.0
        oj = float(n @ (E[j, :2] + E[j, 2:4])) / 2.0
        width = abs(oi - oj)
        if width < opt.min_width_px or width > max_width:
            continue
        ai = sorted((float(E[i, :2] @ d), float(E[i, 2:4] @ d)))
        aj = sorted((float(E[j, :2] @ d), float(E[j, 2:4] @ d)))
        lo, hi = max(ai[0], aj[0]), min(ai[1], aj[1])
        length = hi - lo
        if length < opt.min_overlap * max(L[i], L[j]) or length < opt.min_length_fraction * diag:
            continue  # a pipe's two sides end together; a wedge's or a tile's edges do not
        if not opt.min_aspect <= length / width <= opt.max_aspect:
            continue
        # Support inside the overlap: each segment's joined pieces cover support / length of it.
        cover = sum(min(E[k, 4] / L[k], 1.0) * length for k in (i, j)) / (2.0 * length)
        o0, o1 = min(oi, oj), max(oi, oj)
        rank = cover * length
        if salient is not None:
            body = _salient_share(salient, d, n, o0, o1, lo, hi)
            # The plainer side: a pipe lying against a neighbour (a banana beside the can) stands out from one.
            sides = min(_salient_share(salient, d, n, o0 - width / 2, o0, lo, hi),
                        _salient_share(salient, d, n, o1, o1 + width / 2, lo, hi))  # fmt: skip
            if body < opt.min_body_salient or body - sides < opt.min_salient_step:
                continue
            # A rope or a rail runs on past the pair: the salient band's extent, not the pair's overlap, is
            # the body's length.
            extent = _salient_extent(salient, d, n, o0, o1, lo, hi)
            if extent / width > opt.max_aspect:
                continue
            rank *= body - sides
        found.append((rank, i, j, d, n, o0, o1, lo, hi, cover))
    found.sort(key=lambda f: -f[0])
    out: list[ShapeCandidate] = []
    kept: list[tuple] = []
    for _, i, j, d, n, o0, o1, lo, hi, cover in found:
        if any(_nested((d, o0, o1, lo, hi), k) for k in kept):
            continue
        cand = _candidate(E[[i, j], :4], d, n, o0, o1, lo, hi, cover, len(out), (W, H))
        ring = 0.0 if salient is None else clutter(salient, cand.region.view(np.uint8), cand.bbox[:2], o1 - o0)
        if ring > opt.max_clutter:
            continue  # a straight-sided piece among many salient ones (the rectangle test's clutter ring)
        kept.append((d, o0, o1, lo, hi))
        out.append(cand)
        if len(out) >= opt.max_pairs:
            break
    return tuple(out)


def _salient_share(
    salient: NDArray[np.bool_], d: NDArray, n: NDArray, o0: float, o1: float, lo: float, hi: float
) -> float:
    """Share of salient pixels on a grid over the band ``o0 <= n.p <= o1``, ``lo <= d.p <= hi`` (outside the image:
    not counted)."""
    H, W = salient.shape
    a = np.linspace(lo, hi, 24)
    o = np.linspace(o0, o1, 6)[1:-1] if o1 - o0 >= 3 else np.array([0.5 * (o0 + o1)])
    P = a[:, None, None] * d + o[None, :, None] * n
    u, v = np.round(P[..., 0]).astype(int).ravel(), np.round(P[..., 1]).astype(int).ravel()
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    return float(salient[v[ok], u[ok]].mean()) if ok.any() else 0.0


def _salient_extent(
    salient: NDArray[np.bool_], d: NDArray, n: NDArray, o0: float, o1: float, lo: float, hi: float
) -> float:
    """px, the band's length along ``d`` over which its cross-sections stay mostly (half) salient, grown from the
    overlap ``lo..hi`` outward in steps of one width (at most ``2 x max_aspect`` widths)."""
    width = max(o1 - o0, 1.0)
    a0, a1 = lo, hi
    for sign in (-1.0, 1.0):
        for _ in range(32):
            a = (a0 - width) if sign < 0 else a1
            if _salient_share(salient, d, n, o0, o1, a, a + width) < 0.5:
                break
            if sign < 0:
                a0 -= width
            else:
                a1 += width
    return a1 - a0


def _nested(a: tuple, b: tuple) -> bool:
    """Band ``a`` lies mostly (70 %) inside band ``b``: similar direction and most of its area shared."""
    da, a0, a1, alo, ahi = a
    db, b0, b1, blo, bhi = b
    if abs(float(da @ db)) < np.cos(np.radians(10.0)):
        return False
    if da @ db < 0:  # the same band seen with the opposite direction: flip it
        a0, a1, alo, ahi = -a1, -a0, -ahi, -alo
    across = max(0.0, min(a1, b1) - max(a0, b0)) / max(a1 - a0, 1e-9)
    along = max(0.0, min(ahi, bhi) - max(alo, blo)) / max(ahi - alo, 1e-9)
    return across * along >= 0.7


def _candidate(
    pair: NDArray[np.float64],
    d: NDArray[np.float64],
    n: NDArray[np.float64],
    o0: float,
    o1: float,
    lo: float,
    hi: float,
    cover: float,
    index: int,
    size: tuple[int, int],
) -> ShapeCandidate:
    """The ShapeCandidate of one pair: its band's rectangle, region crop and oriented lines."""
    W, H = size
    corners = np.array([o * n + a * d for o in (o0, o1) for a in (lo, hi)])[[0, 1, 3, 2]]
    x0 = max(int(np.floor(corners[:, 0].min())) - 1, 0)
    y0 = max(int(np.floor(corners[:, 1].min())) - 1, 0)
    x1 = min(int(np.ceil(corners[:, 0].max())) + 2, W)
    y1 = min(int(np.ceil(corners[:, 1].max())) + 2, H)
    crop = np.zeros((max(y1 - y0, 1), max(x1 - x0, 1)), np.uint8)
    cv2.fillConvexPoly(crop, np.round(corners - [x0, y0]).astype(np.int32), 1)
    centre = 0.5 * (o0 + o1) * n + 0.5 * (lo + hi) * d
    lines = []
    for o in (o0, o1):
        ln = line_through(o * n, d)
        if ln @ np.array([*centre, 1.0]) < 0:
            ln = -ln
        lines.append(ln)
    width, length = o1 - o0, hi - lo
    angle_deg = float(np.degrees(np.arctan2(d[1], d[0])))
    rect = ((float(centre[0]), float(centre[1])), (float(length), float(width)), angle_deg)
    area = int(np.count_nonzero(crop))
    return ShapeCandidate(
        label=-1, area=area, bbox=(x0, y0, crop.shape[1], crop.shape[0]), lines=np.array(lines), segments=pair.copy(),
        rect=rect, fill=1.0, inside=1.0, aspect=float(length / width), coverage=float(cover), passed=True,
        score=float(cover * area), component=index, region=crop.astype(bool), lines_from="segments",
    )  # fmt: skip
