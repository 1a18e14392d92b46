"""The rotated-rectangle test of one region (the paper's shape decision) and the clutter ring around it."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from detect._reductions import norm as _norm
from detect.roi._contour import contour_sides
from detect.roi._hough import hough_pair
from detect.roi._lines import LinePairOptions, LineSource


@dataclass(frozen=True)
class RectangleOptions:
    """Options of the rectangle test (pixels of the image as processed).

    Defaults: ours, tuned on: table2 seed 0, the lab-cell wrist views and the 46 EUVP photos (no false
    positive); the fill test is the paper's, its threshold ours.

    Attributes
    ----------
    min_width_px : float
        px between the two lines (also the Hough pair's minimum separation).
    min_aspect, max_aspect : float
        Bounds of the rectangle's length / width (a grasp target is a pipe, not a hair-thin edge highlight).
    min_length_fraction : float
        The rectangle's length as a share of the image diagonal (fish fins and coral edges are short).
    min_fill : float
        Share of the rotated rectangle covered by the region (the paper's area test).
    min_inside : float
        Share of the region inside the band of its two lines, widened by ``band_margin_px``.
    band_margin_px : float
        px added on each side of the band (and at the rectangle's ends).
    min_coverage : float
        HOUGH lines: length of the two segments / (2 x the rectangle's length).
    min_side_coverage : float
        CONTOUR lines: the straight share of the weaker side.
    max_clutter : float
        A passed region fails when more than this share of a ring one pipe-width wide around it is salient too
        (a straight-sided piece of coral or of a fish's pattern among many salient pieces; pipes on the
        simulated seabeds stay below 0.4). 1: no clutter test.
    """

    min_width_px: float = 3.0
    min_aspect: float = 2.0
    max_aspect: float = 16.0
    min_length_fraction: float = 0.12
    min_fill: float = 0.75
    min_inside: float = 0.75
    band_margin_px: float = 1.5
    min_coverage: float = 0.5
    min_side_coverage: float = 0.6
    max_clutter: float = 0.45


@dataclass(frozen=True)
class ShapeCandidate:
    """One connected region of one cluster group and its rectangle test (pixels of the image as processed).

    Attributes
    ----------
    label : int
        Cluster group.
    area : int
        Pixels.
    bbox : (x, y, w, h)
        Box of the region's padded crop (``region``).
    lines : (2, 3) float64 or None
        Normalised lines oriented with the region on their positive side.
    segments : (2, 4) float64 or None
        The line pair's segments ``(x1, y1, x2, y2)``.
    rect : ((cu, cv), (length, width), angle_deg) or None
        The rotated rectangle spanned by the two lines.
    fill, inside, aspect, coverage : float
        The test values (:class:`RectangleOptions`).
    passed : bool
        Every test passed.
    score : float
        Ranking among passed candidates (``fill * inside * coverage * pixels in the rectangle``).
    component : int
        Index among the tested regions.
    region : (h, w) bool or None
        The region's crop (passed candidates only).
    lines_from : str
        ``"hough"`` or ``"contour"``: the line source that was tested.
    """

    label: int
    area: int
    bbox: tuple[int, int, int, int]
    lines: NDArray[np.float64] | None
    segments: NDArray[np.float64] | None
    rect: tuple[tuple[float, float], tuple[float, float], float] | None
    fill: float
    inside: float
    aspect: float
    coverage: float
    passed: bool
    score: float
    component: int = field(repr=False, default=0)
    region: NDArray[np.bool_] | None = field(repr=False, default=None)
    lines_from: str = ""


def rectangle_test(
    comp: NDArray[np.uint8],
    offset: tuple[int, int],
    area: int,
    label: int,
    index: int,
    source: LineSource,
    lines_opt: LinePairOptions,
    opt: RectangleOptions,
    image_size: tuple[int, int],
    contour: NDArray[np.int32] | None = None,
) -> ShapeCandidate:
    """The line pair and the rotated-rectangle test of one region.

    Cheap necessary conditions on the minimum-area rectangle of the contour first (most background fragments
    stop there), then the line pair from ``source`` (HOUGH or CONTOUR), the rectangle the two lines span over
    the region's extent along them (the pair's segments for HOUGH, the 1st-99th percentile of the region's
    pixels in the band for CONTOUR), and the tests of :class:`RectangleOptions`.

    Parameters
    ----------
    comp : (h, w) uint8
        The region's crop, padded by one pixel; ``offset`` (x0, y0) its top-left pixel in the image.
    area : int
        The region's pixels; ``label`` its cluster group, ``index`` its index among the tested regions.
    image_size : (W, H)
    contour : (N, 1, 2) int32 or None
        The crop's :func:`outer_contour` when already found (a region tested by both line sources).

    Returns
    -------
    ShapeCandidate
        Lines in image pixels, ``lines_from`` the source; ``region`` unset.
    """
    if source is LineSource.HYBRID:
        raise ValueError("rectangle_test tests one line source, HOUGH or CONTOUR; roi_shape runs the hybrid")
    contour_lines = source is LineSource.CONTOUR
    x0, y0 = offset
    h, w = comp.shape
    bbox = (x0, y0, w, h)

    def fail(**kw: float) -> ShapeCandidate:
        vals = {"fill": 0.0, "inside": 0.0, "aspect": 0.0, "coverage": 0.0} | kw
        return ShapeCandidate(
            label, area, bbox, None, None, None, passed=False, score=0.0, component=index,
            lines_from=source.value, **vals,
        )  # fmt: skip

    if contour is None:
        contour = outer_contour(comp)
    if contour is None:
        return fail()
    (_, _), (rw, rh), _ = cv2.minAreaRect(contour)
    longest, shortest = max(rw, rh), min(rw, rh)
    # Cheap necessary conditions before the line pair: most background fragments stop here.
    too_short = longest < 0.9 * opt.min_length_fraction * float(np.hypot(*image_size))  # the final length test
    if (
        too_short
        or shortest < opt.min_width_px
        or longest < opt.min_aspect * shortest * 0.8
        or area < 0.5 * opt.min_fill * rw * rh
    ):
        return fail(aspect=float(longest / max(shortest, 1e-9)), fill=float(area / max(rw * rh, 1e-9)))
    # The image border is straight: a region cut by it must not get its lines from the cut.
    border = (-x0, -y0, image_size[0] - 1 - x0, image_size[1] - 1 - y0)
    if contour_lines:
        sides = contour_sides(contour, comp, border, lines_opt)
        if sides is None:
            return fail()
        lines, pair, side_cover = sides
    else:
        found = hough_pair(comp, contour, border, longest, opt.min_width_px, lines_opt)
        if found is None:
            return fail()
        lines, pair = found
    dirs = np.array([[lines[i, 1], -lines[i, 0]] for i in range(2)])
    if dirs[0] @ dirs[1] < 0:
        dirs[1] = -dirs[1]
    direction = dirs[0] + dirs[1]
    direction /= _norm(direction)
    normal = np.array([-direction[1], direction[0]])
    mids = (pair[:, :2] + pair[:, 2:]) / 2.0
    offs = sorted(float(normal @ m) for m in mids)
    width = offs[1] - offs[0]
    if width < opt.min_width_px:
        return fail()
    ys, xs = np.nonzero(comp)
    P = np.stack([xs, ys], axis=1).astype(np.float64)
    a_n = P @ normal
    a_d = P @ direction
    m = opt.band_margin_px
    in_band = (a_n >= offs[0] - m) & (a_n <= offs[1] + m)
    if contour_lines and np.count_nonzero(in_band) > 0:
        # The body's extent along the axis from the region itself (1st-99th percentile of its pixels in
        # the band): a noisy contour breaks its sides into pieces shorter than the pipe.
        lo, hi = (float(v) for v in np.percentile(a_d[in_band], [1, 99]))
    else:
        ends = np.concatenate([pair[:, :2], pair[:, 2:]]) @ direction
        lo, hi = float(ends.min()), float(ends.max())
    length = max(hi - lo, 1.0)
    aspect = length / width
    if contour_lines:
        coverage = side_cover
    else:
        pl = np.hypot(*(pair[:, 2:] - pair[:, :2]).T)
        coverage = float(pl.sum() / (2.0 * length))
    # Rotated rectangle spanned by the two lines over that extent; the paper's area test against the region.
    in_rect = in_band & (a_d >= lo - m) & (a_d <= hi + m)
    fill = float(np.count_nonzero(in_rect) / max((width + 1.0) * (length + 1.0), 1.0))
    inside = float(np.count_nonzero(in_band) / len(P))
    # Orient lines so the region lies on their positive side; shift to image coordinates.
    centre_local = (offs[0] + offs[1]) / 2.0 * normal + (lo + hi) / 2.0 * direction
    oriented = []
    for ln in lines:
        if ln @ np.array([*centre_local, 1.0]) < 0:
            ln = -ln
        oriented.append(np.array([ln[0], ln[1], ln[2] - ln[0] * x0 - ln[1] * y0]))
    lines_img = np.array(oriented)
    centre = (float(centre_local[0] + x0), float(centre_local[1] + y0))
    rect = (centre, (float(length), float(width)), float(np.degrees(np.arctan2(direction[1], direction[0]))))
    passed = (
        fill >= opt.min_fill
        and inside >= opt.min_inside
        and opt.min_aspect <= aspect <= opt.max_aspect
        and coverage >= (opt.min_side_coverage if contour_lines else opt.min_coverage)
        and length >= opt.min_length_fraction * float(np.hypot(*image_size))
    )
    seg_img = pair + np.array([x0, y0, x0, y0], dtype=np.float64)
    score = float(fill * inside * coverage * np.count_nonzero(in_rect)) if passed else 0.0
    return ShapeCandidate(
        label, area, bbox, lines_img, seg_img, rect, fill, inside, aspect, coverage, passed, score,
        component=index, lines_from=source.value,
    )  # fmt: skip


def outer_contour(comp: NDArray[np.uint8]) -> NDArray[np.int32] | None:
    """The longest outer contour (N, 1, 2) int32 of a (h, w) uint8 crop (every point, crop pixels), or None for
    an empty crop: the outline :func:`rectangle_test` measures."""
    contours, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return max(contours, key=len) if contours else None


def clutter_checked(
    cand: ShapeCandidate,
    salient: NDArray[np.bool_] | None,
    crop: NDArray[np.uint8],
    origin: tuple[int, int],
    max_clutter: float,
) -> ShapeCandidate:
    """A passed candidate fails when more than ``max_clutter`` of its ring (:func:`clutter`) is salient; one
    that still passes gets its ``region`` (the bool ``crop``)."""
    cluttered = cand.passed and salient is not None and max_clutter < 1.0
    if cluttered and clutter(salient, crop, origin, cand.rect[1][1]) > max_clutter:
        return replace(cand, passed=False, score=0.0)
    return replace(cand, region=crop.astype(bool)) if cand.passed else cand


def clutter(salient: NDArray[np.bool_], crop: NDArray[np.uint8], origin: tuple[int, int], width: float) -> float:
    """Share of salient pixels in a ring one pipe-width wide around a region, 2 px off its outline: the pixels
    within ``r = ceil(max(width, 4)) + 2`` px (Euclidean) of the region and outside its 5 x 5 elliptic dilation.

    A pipe on the seabed stands out from a locally plain background; a straight-sided patch of coral or of a
    fish's pattern is one salient piece among many.

    Parameters
    ----------
    salient : (H, W) bool
    crop : (h, w) uint8
        The region, top-left pixel at ``origin`` (x0, y0) in the image.
    width : float
        px, the ring's width (at least 4).

    Returns
    -------
    float in 0..1 over the part of the ring inside the image (0 for an empty ring).
    """
    H, W = salient.shape
    r = int(np.ceil(max(width, 4.0))) + 2
    x0, y0 = origin[0] - r, origin[1] - r
    big = pad_zeros(crop, r)
    # The ring's outer edge from one Euclidean distance transform, whose cost does not grow with r as a dilation
    # by a (2r + 1) disk does (a wide pipe's ring); r^2 + r / 2 matches the rounding of OpenCV's elliptic kernel
    # best (a few rim pixels of the disk differ).
    dist = cv2.distanceTransform((big == 0).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    inner = cv2.dilate(big, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    ring = (dist * dist <= r * r + 0.5 * r) & (inner == 0)
    win = np.zeros(big.shape, bool)
    paste_from(win, salient, x0, y0)
    inside = np.zeros(big.shape, bool)
    inside[max(-y0, 0) : max(H - y0, 0), max(-x0, 0) : max(W - x0, 0)] = True
    ring &= inside  # only the part of the ring inside the image
    n = int(np.count_nonzero(ring))
    return float(np.count_nonzero(win & ring) / n) if n else 0.0


def pad_zeros(crop: NDArray, r: int) -> NDArray:
    """``np.pad(crop, r)`` of a 2-D array (zeros ``r`` px wide around it), without its per-call overhead (a tenth
    of a millisecond, called per region and per clutter ring)."""
    h, w = crop.shape
    out = np.zeros((h + 2 * r, w + 2 * r), crop.dtype)
    out[r : r + h, r : r + w] = crop
    return out


def paste_from(dst: NDArray[np.bool_], src: NDArray[np.bool_], x0: int, y0: int) -> None:
    """``dst[i, j] = src[y0 + i, x0 + j]`` where that lies inside ``src`` (in place)."""
    h, w = dst.shape
    H, W = src.shape
    sy0, sx0 = max(y0, 0), max(x0, 0)
    sy1, sx1 = min(y0 + h, H), min(x0 + w, W)
    if sy1 > sy0 and sx1 > sx0:
        dst[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = src[sy0:sy1, sx0:sx1]


def paste(dst: NDArray[np.bool_], crop: NDArray[np.bool_], x0: int, y0: int) -> None:
    """OR a crop whose top-left pixel is (x0, y0), possibly outside ``dst``, into ``dst`` (in place)."""
    h, w = dst.shape
    cy0, cx0 = max(0, -y0), max(0, -x0)
    cy1, cx1 = min(crop.shape[0], h - y0), min(crop.shape[1], w - x0)
    if cy1 > cy0 and cx1 > cx0:
        dst[y0 + cy0 : y0 + cy1, x0 + cx0 : x0 + cx1] |= crop[cy0:cy1, cx0:cx1]
