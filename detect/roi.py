"""Regions of interest and shape-based target decision (Oleari et al., MARIS, Sec. on ROI detection and
shape segmentation; Tables I-II).

Three stages, each a pure function on (H, W[, 3]) arrays (pixels ``(u, v)`` = (col, row)):

* :func:`quantize_hue` then :func:`roi_area`: per quantized hue level the convex hull of its (possibly
  disconnected) pixels, kept when the hull covers less than ``max_fraction`` of the image -- hues spread over
  the whole background give huge hulls, a compact object's hue a small one;
* :func:`roi_color`: pixels within a CIELAB distance of a known target colour;
* :func:`roi_shape`: K-means on the per-pixel features (hue, Sobel gradient magnitude), connected regions,
  external contours, probabilistic Hough transform per contour, the two longest parallel segments from the
  angle histogram, and the rotated-rectangle area test that decides whether a target is present.

K-means variants (``ShapeOptions.kmeans``):

* ``"pixels"`` -- paper-faithful: ``cv2.kmeans`` on every pixel's feature vector (N x 2 float32);
* ``"histogram"`` (ours, default) -- the features are already quantized (hue to 1 of 180, gradient to
  ``feature_bins`` levels), so K-means is run on the 2-D feature *histogram*: a weighted Lloyd iteration over
  at most a few thousand occupied bins (weights = pixel counts) gives the same minimiser of the same
  within-cluster sum of squares up to the bin quantisation, and the pixel labels are one table lookup.
  Its cost no longer depends on the image size.

Where we differ from the paper on purpose (see ``ShapeOptions``): features of low-saturation pixels use a
neutral hue so the gray target and the water do not scatter over random hues; the component mask is opened
before labelling so thin bridges to the background do not merge regions; and the rectangle test also checks
elongation and that the component stays inside the band of its two lines, which removes most of the
paper's false positives (rocks, boxes). The two lines come, by default, from the paper's Hough pair or, when
it fails, from the region's two long sides measured on its contour (``ShapeOptions.lines``): a pipe whose
outline is broken by texture, shading or a close-up view keeps straight sides even when no single Hough
segment spans them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from detect.enhance import check_bgr

__all__ = [
    "ORANGE_BGR",
    "GRAY_BGR",
    "RoiOptions",
    "ShapeOptions",
    "ShapeCandidate",
    "ShapeResult",
    "quantize_hue",
    "roi_area",
    "roi_color",
    "Features",
    "shape_features",
    "kmeans_histogram",
    "kmeans_pixels",
    "roi_shape",
]

ORANGE_BGR: tuple[int, int, int] = (20, 105, 235)  # the orange target in air (as robots.sim.scene)
GRAY_BGR: tuple[int, int, int] = (135, 135, 128)  # the gray target in air (as robots.sim.scene)


@dataclass(frozen=True)
class RoiOptions:
    """ROI_area / ROI_color parameters.

    hue_levels: hue quantization levels (paper: 16) over OpenCV's 0..179 hue.
    max_fraction: a hue level's convex hull is kept when its area is below this share of the image (paper: 50%).
    min_pixels: hue levels with fewer pixels are ignored (noise).
    color_threshold: CIELAB distance (OpenCV 8-bit scale) under which a pixel is "close" to a target colour.
    target_colors_bgr: the known target colours for ROI_color (union).
    """

    hue_levels: int = 16
    max_fraction: float = 0.5
    min_pixels: int = 20
    color_threshold: float = 12.0
    target_colors_bgr: tuple[tuple[int, int, int], ...] = (ORANGE_BGR, GRAY_BGR)

    def __post_init__(self) -> None:
        if not 2 <= self.hue_levels <= 180:
            raise ValueError(f"hue_levels must be in 2..180, got {self.hue_levels}")
        if not 0 < self.max_fraction <= 1:
            raise ValueError(f"max_fraction must be in (0, 1], got {self.max_fraction}")


@dataclass(frozen=True)
class ShapeOptions:
    """ROI_shape parameters (lengths in pixels of the image as processed: the pipeline's working resolution).

    kmeans: ``"histogram"`` (ours) or ``"pixels"`` (paper-faithful per-pixel ``cv2.kmeans``).
    k: clusters. feature_bins: gradient quantization levels (hue keeps 180). grad_max: Sobel 3x3 magnitude of V
        (0..~1400) at which the gradient feature saturates; grad_weight: its span relative to hue's 180 units
        (shading inside a cylinder must weigh less than the hue difference to the background).
    grad_blur: 3x3 box blur before Sobel.
    hue_shift: added to OpenCV hue (mod 180) so the circular cut falls on magenta, absent underwater.
    min_chroma: pixels whose chroma (max - min of B, G, R) is below it get ``neutral_hue`` (their hue is noise).
    color_feature: ``"hue"`` (paper), ``"hs"`` (ours: the hue-saturation disk, shading-invariant), ``"lab"``
        (CIELAB a, b), ``"residual"`` (ours, default) or ``"floor"`` (ours, experimental: see
        ``_floor_line_features``); color_bins: levels per colour coordinate for "hs", "lab", "residual", "floor".
    lightness_bins, lightness_weight: "hs" only: add the (pre-processed) lightness V as a feature in this many
        levels spanning ``lightness_weight`` x 100 units (0 bins: off). A gray pipe in green water differs from
        the veil mostly in lightness; the colour-only merge of clusters still reunites a pipe's lit and
        shadowed sides.
    background_px, min_residual_sigma, residual_clip: "residual" only (see ``_residual_features``): median
        window of the local background in pixels, floor of the robust spread, clip in sigmas;
        residual_blur: Gaussian sigma (px) applied to the residual before clustering; salient_sigma: only
        pixels whose residual norm exceeds it (robust sigmas) are clustered (0: all).
    chroma_normalize, chroma_spread, max_chroma_gain: "hs" only: re-centre the disk on the scene's median
        chroma and stretch its 90th-percentile radius to ``chroma_spread`` units (gain 1..max_chroma_gain).
    merge_colour: also test the union of clusters whose colour centres lie within this many feature units
        (0: off, as in the paper).
    tol: stop when no centre moves more than this (feature units; a bin is 4-8 units wide).
    max_iter, seed: Lloyd iterations and the seed of the k-means++ initialisation.
    open_ksize: opening of each cluster mask before connected components (0 disables); close_ksize: closing
        before it (0 disables).
    min_area_fraction, max_area_fraction: candidate component area bounds (share of the image).
    hough_threshold, min_segment_fraction, max_line_gap, line_gap_fraction: ``cv2.HoughLinesP`` votes, minimum
        segment length as a share of the component's longest side, gap in pixels: ``line_gap_fraction`` of the
        longest side, at least ``max_line_gap`` and at most 3 times it.
    angle_tol_deg: two segments are parallel within this angle (also the angle-histogram bin width).
    min_width: pixels between the two lines. min_aspect, max_aspect: bounds of rectangle length / width (a
        grasping target is a pipe, not a hair-thin edge highlight).
    min_length_fraction: rectangle length as a share of the image diagonal (a grasp target is not a speck:
        fish fins and coral edges are short).
    min_fill: share of the rotated rectangle covered by the component (the paper's area test).
    min_inside: share of the component inside the band of the two lines (extended by ``band_margin`` px).
    min_coverage: length of the two segments (``extent="region"``: of all segments on the two lines) /
        (2 x rectangle length).
    extent: the rectangle's length from the two Hough segments (``"segments"``, the paper) or from the
        region's pixels between the lines (``"region"``: robust to broken edges). With ``"region"`` and
        ``line_gap_fraction=0.08`` gray-pipe recall on the simulated table2 frames rises by ~10 points, but
        2 of the 46 real EUVP photos then get a false detection; the defaults keep them at none.
    lines: where the two lines come from. ``"hough"``: the paper's pair of Hough segments (with ``extent`` and
        ``min_coverage``). ``"contour"`` (ours): the region's two long sides measured on its contour (see
        ``_contour_sides``; extent from the region, coverage = the straight share of the weaker side, tested
        against ``min_side_coverage``). ``"hybrid"`` (default): the Hough pair on every region and, only when no
        region passes with one, the contour's sides of the regions without a pair (Hough-confirmed candidates
        would rank first anyway; measuring the sides only when needed saves ~10 % of the frame time). On the
        simulator's table2 frames the Hough pair alone finds 46 % of the gray pipes (their salient region's
        outline wiggles by a pixel or two and breaks every long segment) and none of four close-up lab-cell
        wrist views; see tests/test_detect_recall.py.
    side_bin_px, side_tol_px: ``"contour"``: bin length along the axis and the distance (px) within which a
        side's outermost point counts as on its line.
    border_px: ``"contour"``: a side within this many px of the image border, along it, is rejected (it is the
        border's cut or vignetting, not an object's edge).
    max_clutter: a passed region is rejected when more than this share of a ring one pipe-width wide around it
        is salient too (a straight-sided piece of coral or of a fish's pattern among many salient pieces;
        pipes on the simulated seabeds: at most 0.39). 1 disables.
    """

    kmeans: Literal["histogram", "pixels"] = "histogram"
    k: int = 5
    feature_bins: int = 16
    grad_max: float = 600.0
    grad_weight: float = 0.0
    grad_blur: bool = True
    hue_shift: int = 30
    min_chroma: int = 20
    neutral_hue: int = 0
    color_feature: Literal["hue", "hs", "lab", "residual", "floor"] = "residual"
    color_bins: int = 32
    background_px: float = 60.0
    min_residual_sigma: float = 1.5
    residual_blur: float = 1.5
    salient_sigma: float = 3.0
    residual_clip: float = 8.0
    lightness_bins: int = 16
    lightness_weight: float = 1.0
    chroma_normalize: bool = True
    chroma_spread: float = 60.0
    max_chroma_gain: float = 6.0
    merge_colour: float = 20.0
    max_iter: int = 20
    tol: float = 0.5
    seed: int = 0
    open_ksize: int = 3
    close_ksize: int = 0
    min_area_fraction: float = 0.002
    max_area_fraction: float = 0.4
    hough_threshold: int = 10
    min_segment_fraction: float = 0.25
    max_line_gap: int = 4
    line_gap_fraction: float = 0.0
    angle_tol_deg: float = 6.0
    min_width: float = 3.0
    min_aspect: float = 2.0
    max_aspect: float = 16.0
    min_length_fraction: float = 0.12
    min_fill: float = 0.75
    min_inside: float = 0.75
    band_margin: float = 1.5
    min_coverage: float = 0.5
    extent: Literal["segments", "region"] = "segments"
    lines: Literal["hybrid", "contour", "hough"] = "hybrid"
    side_bin_px: float = 1.0
    side_tol_px: float = 1.5
    min_side_coverage: float = 0.6
    border_px: float = 3.0
    max_clutter: float = 0.45

    def __post_init__(self) -> None:
        if self.kmeans not in ("histogram", "pixels"):
            raise ValueError(f"kmeans must be 'histogram' or 'pixels', got {self.kmeans!r}")
        if not 2 <= self.k <= 16:
            raise ValueError(f"k must be in 2..16, got {self.k}")


@dataclass(frozen=True)
class ShapeCandidate:
    """One connected region of one cluster and its rectangle test (working-resolution pixels).

    label: cluster group; area: pixels; bbox: (x, y, w, h) of ``region``, the component's (h, w) bool crop
    (set for passed candidates); lines: (2, 3) normalised lines oriented with the region on their positive
    side, or None; rect: ``((cu, cv), (length, width), angle_deg)``; fill, inside, aspect, coverage: test values;
    passed: all tests passed; score: ranking among passed candidates.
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


@dataclass(frozen=True)
class ShapeResult:
    """ROI_shape output. present: a candidate passed; best: that candidate; mask: its (H, W) bool region;
    labels: (H, W) int32 cluster per pixel (-1: not clustered); candidates: every tested region (for
    diagnostics); ranked: the passed ones, best first; sides_skipped: hybrid lines only, the contour sides of
    some regions were not measured because a Hough pair passed (``roi_shape(..., all_sides=True)`` measures
    them: they rank after every Hough-confirmed candidate)."""

    present: bool
    best: ShapeCandidate | None
    mask: NDArray[np.bool_] | None
    labels: NDArray[np.int32]
    candidates: tuple[ShapeCandidate, ...]
    ranked: tuple[ShapeCandidate, ...] = ()
    sides_skipped: bool = False


# --------------------------------------------------------------------------------------------- ROI_area/color


def quantize_hue(image_bgr: NDArray[np.uint8], levels: int = 16) -> NDArray[np.uint8]:
    """Quantize OpenCV's HSV hue (0..179) of a (H, W, 3) uint8 BGR image to ``levels`` levels; (H, W) uint8."""
    if not 2 <= levels <= 180:
        raise ValueError(f"levels must be in 2..180, got {levels}")
    hue = cv2.cvtColor(check_bgr(image_bgr), cv2.COLOR_BGR2HSV)[:, :, 0]
    return ((hue.astype(np.uint16) * levels) // 180).astype(np.uint8)


def roi_area(
    hue_levels: NDArray[np.uint8], levels: int = 16, max_fraction: float = 0.5, min_pixels: int = 20
) -> NDArray[np.bool_]:
    """ROI_area: union of the per-hue-level convex hulls smaller than ``max_fraction`` of the image.

    hue_levels: (H, W) uint8 output of :func:`quantize_hue`. Returns (H, W) bool.
    """
    h, w = hue_levels.shape
    out = np.zeros((h, w), np.uint8)
    counts = np.bincount(hue_levels.ravel(), minlength=levels)
    limit = max_fraction * h * w
    for level in np.flatnonzero(counts >= min_pixels):
        pts = cv2.findNonZero((hue_levels == level).view(np.uint8))
        hull = cv2.convexHull(pts)
        if cv2.contourArea(hull) < limit:
            cv2.fillConvexPoly(out, hull, 1)
    return out.astype(bool)


def roi_color(
    image_bgr: NDArray[np.uint8], target_bgr: tuple[int, int, int] | NDArray, threshold: float = 40.0
) -> NDArray[np.bool_]:
    """ROI_color: pixels whose CIELAB colour (OpenCV 8-bit scale) is within ``threshold`` of ``target_bgr``.

    image_bgr: (H, W, 3) uint8; target_bgr: (3,) or (M, 3) colours (union). Returns (H, W) bool.
    """
    lab = cv2.cvtColor(check_bgr(image_bgr), cv2.COLOR_BGR2LAB).astype(np.float32)
    targets = np.asarray(target_bgr, dtype=np.uint8).reshape(-1, 1, 3)
    targets_lab = cv2.cvtColor(targets, cv2.COLOR_BGR2LAB).reshape(-1, 3).astype(np.float32)
    out = np.zeros(lab.shape[:2], bool)
    for t in targets_lab:
        out |= np.sum((lab - t) ** 2, axis=2) < threshold * threshold
    return out


# ---------------------------------------------------------------------------------------------- features, k-means


@dataclass(frozen=True)
class Features:
    """Quantized per-pixel features for ROI_shape.

    F: (H, W, D) uint8 level per feature; levels: (D,) number of levels; scale: (D,) feature units per
    level (K-means distances are in feature units); circular: (D,) whether a feature wraps (hue);
    colour_dims: how many leading features are colour (the rest: gradient).
    salient: (H, W) bool pixels to cluster (None = all): for "residual", those far from the background.
    """

    F: NDArray[np.uint8]
    levels: tuple[int, ...]
    scale: tuple[float, ...]
    circular: tuple[bool, ...]
    colour_dims: int
    salient: NDArray[np.bool_] | None = None


def shape_features(
    image_bgr: NDArray[np.uint8], options: ShapeOptions | None = None, lab: NDArray[np.uint8] | None = None
) -> Features:
    """Per-pixel features for ROI_shape: colour, then quantized Sobel gradient magnitude of V.

    ``color_feature="hue"`` (paper): shifted HSV hue 0..179 (1 unit per level), low-chroma pixels set to
    ``neutral_hue``. ``"hs"`` (ours): ``(S cos h, S sin h)`` in ``color_bins`` levels each over -256..256:
    shading-invariant like hue, continuous through gray (where hue is undefined), and it separates a
    saturated orange from a yellowish sand that hue alone puts a few units apart. ``"lab"``: CIELAB a, b
    (not shading-invariant: a pipe's shadowed side leaves its cluster). ``"residual"`` (ours, default): see
    ``_residual_features``. Gradient: ``feature_bins`` levels spanning ``grad_weight`` x 180 (hue) or x 100
    (hs, lab) feature units, saturating at ``grad_max``; left out when ``grad_weight`` is 0.
    """
    opt = options or ShapeOptions()
    if opt.color_feature == "floor":
        return _floor_line_features(image_bgr, opt)
    if opt.color_feature == "residual" and opt.grad_weight <= 0:
        return _residual_features(image_bgr, None, opt, lab)  # no gradient feature: skip HSV and Sobel
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
    # A 3x3 blur first: pre-processing sharpens sensor noise, which would otherwise look like edges.
    gray = cv2.blur(hsv[:, :, 2], (3, 3)) if opt.grad_blur else hsv[:, :, 2]
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    mag = cv2.magnitude(gx, gy)
    nb = opt.feature_bins
    grad = np.minimum(mag * ((nb - 1) / opt.grad_max), nb - 1).astype(np.uint8)
    if opt.color_feature == "hue":
        hue = hsv[:, :, 0].astype(np.int16)
        hue = ((hue + opt.hue_shift) % 180).astype(np.uint8)
        if opt.min_chroma > 0:
            # Chroma (max - min of B, G, R) = S V / 255: dark pixels have a noisy hue whatever their saturation.
            chroma = hsv[:, :, 1].astype(np.uint16) * hsv[:, :, 2] // 255
            hue[chroma < opt.min_chroma] = opt.neutral_hue
        F = np.dstack([hue, grad])
        return Features(F, (180, nb), (1.0, opt.grad_weight * 180.0 / (nb - 1)), (True, False), 1)
    gs = opt.grad_weight * 100.0 / (nb - 1)
    if opt.color_feature == "residual":
        return _residual_features(image_bgr, grad, opt, lab)
    if opt.color_feature == "lab":
        lab = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2LAB)
        q = 256 // opt.color_bins
        F = np.dstack([lab[:, :, 1] // q, lab[:, :, 2] // q, grad])
        return Features(F, (opt.color_bins, opt.color_bins, nb), (float(q), float(q), gs), (False, False, False), 2)
    # "hs": the chromaticity disk (S cos h, S sin h). Hue and saturation do not change when shading scales
    # the colour, so the lit and the shadowed side of a pipe fall together; gray is the centre, where hue
    # is undefined but the disk is continuous.
    ang = hsv[:, :, 0].astype(np.float32) * np.float32(np.pi / 90.0)
    sat = hsv[:, :, 1].astype(np.float32)
    if opt.min_chroma > 0:
        # Dark pixels: S is noise-dominated; shrink them towards gray.
        sat *= np.minimum(hsv[:, :, 2].astype(np.float32) / np.float32(opt.min_chroma * 2), 1.0)
    cx, cy = sat * np.cos(ang), sat * np.sin(ang)
    if opt.chroma_normalize:
        # Water compresses every colour towards its own cast: re-centre the disk on the scene's median
        # chroma and stretch it so the scene's spread (90th percentile radius) spans ``chroma_spread``
        # (gain limited to 1..max_chroma_gain, so in air nothing is compressed and noise is not blown up).
        sub = (slice(None, None, 4), slice(None, None, 4))
        mx, my = float(np.median(cx[sub])), float(np.median(cy[sub]))
        r90 = float(np.percentile(np.hypot(cx[sub] - mx, cy[sub] - my), 90))
        gain = float(np.clip(opt.chroma_spread / max(r90, 1e-6), 1.0, opt.max_chroma_gain))
        cx, cy = (cx - mx) * gain, (cy - my) * gain
    nc = opt.color_bins
    q = 512.0 / nc
    x = np.clip((cx + 256.0) / q, 0, nc - 1).astype(np.uint8)
    y = np.clip((cy + 256.0) / q, 0, nc - 1).astype(np.uint8)
    if opt.lightness_bins > 0:
        nl = opt.lightness_bins
        light = (hsv[:, :, 2].astype(np.uint16) * nl // 256).astype(np.uint8)
        ls = opt.lightness_weight * 100.0 / max(nl - 1, 1)
        F = np.dstack([x, y, light, grad])
        return Features(F, (nc, nc, nl, nb), (q, q, ls, gs), (False, False, False, False), 2)
    F = np.dstack([x, y, grad])
    return Features(F, (nc, nc, nb), (q, q, gs), (False, False, False), 2)


def _residual_features(
    image_bgr: NDArray[np.uint8],
    grad: NDArray[np.uint8] | None,
    opt: ShapeOptions,
    lab: NDArray[np.uint8] | None = None,
) -> Features:
    """CIELAB (L, a, b) minus the local background, in robust z-scores (ours, ``color_feature="residual"``).

    The background is a median over ``background_px`` (computed on a copy shrunk 4x): it follows the water
    veil, the range-dependent colour cast and the uneven artificial light, which dominate turbid frames, so
    that what remains is what differs from its surroundings -- a pipe's colour or lightness offset --
    while the seabed's texture is zero-mean noise. Each channel is divided by its robust spread (1.4826 MAD,
    floored at ``min_residual_sigma``) and clipped to +-``residual_clip`` sigmas. ``lab``: the image in
    CIELAB if already computed.
    """
    if lab is None:
        lab = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2LAB)
    h, w = lab.shape[:2]
    small = cv2.resize(lab, (max(w // 4, 4), max(h // 4, 4)), interpolation=cv2.INTER_AREA)
    k = max(3, int(opt.background_px / 4) | 1)
    bg = cv2.resize(cv2.medianBlur(small, min(k, 255)), (w, h), interpolation=cv2.INTER_LINEAR)
    res = cv2.subtract(lab, bg, dtype=cv2.CV_32F)  # exact: integer differences
    if opt.residual_blur > 0:
        # Sensor noise, JPEG blocks and marine snow are pixel-scale; a pipe is tens of pixels wide.
        res = cv2.GaussianBlur(res, (0, 0), opt.residual_blur)
    nc = opt.color_bins
    chans = []
    sal2 = np.zeros((h, w), np.float32)
    for c in range(3):
        sub = res[::4, ::4, c]
        med = float(np.median(sub))
        sigma = max(1.4826 * float(np.median(np.abs(sub - med))), opt.min_residual_sigma)
        z = res[:, :, c] - med  # a contiguous float32 copy, then worked on in place
        z /= sigma
        weight = opt.lightness_weight**2 if c == 0 else 1.0
        if weight:
            sq = z * z
            if weight != 1.0:
                sq *= weight
            sal2 += sq
        z += opt.residual_clip
        z *= nc / (2 * opt.residual_clip)
        chans.append(np.clip(z, 0, nc - 1, out=z).astype(np.uint8))
    salient = sal2 > opt.salient_sigma**2 if opt.salient_sigma > 0 else None
    q = 2 * opt.residual_clip / nc  # sigmas per level
    wl = opt.lightness_weight  # lightness relative to the two chroma residuals
    if opt.grad_weight > 0 and grad is not None:
        gs = opt.grad_weight * 2 * opt.residual_clip / (opt.feature_bins - 1)
        F = np.dstack([chans[1], chans[2], chans[0], grad])
        return Features(F, (nc, nc, nc, opt.feature_bins), (q, q, q * wl, gs), (False,) * 4, 3, salient)
    F = np.dstack([chans[1], chans[2], chans[0]])
    return Features(F, (nc, nc, nc), (q, q, q * wl), (False,) * 3, 3, salient)


def _floor_line_features(image_bgr: NDArray[np.uint8], opt: ShapeOptions) -> Features:
    """Colour residual across the floor's own colour line, in robust z-scores (ours, ``color_feature="floor"``).

    Image formation under water (Akkaynak-Treibitz; in air with no veil): a pixel is ``V + s A``, ``V`` the
    backscatter veil at that range, ``A`` the albedo times the direct transmission, ``s`` the illumination.
    Over a neighbourhood the veil is one colour, so every floor pixel -- lit, textured or in a cast shadow --
    lies on the line ``V + s A_floor``: the seabed's dominant colour variation. The residual from the local
    background (median over ``background_px``, as ``"residual"``) is projected onto the plane orthogonal to
    that line's direction (the residuals' first principal axis): what remains is zero-mean noise on the floor
    and in shadows, and ``s (A_pipe)_perp`` on a pipe, one direction for its lit and its shadowed side alike.
    The two plane coordinates, each divided by its robust spread (1.4826 MAD, floored at
    ``min_residual_sigma``) and clipped to +-``residual_clip``, are the features; pixels whose norm exceeds
    ``salient_sigma`` are salient. Linear in the image: give it the frame before pre-processing, whose
    lightness remapping bends the line. image_bgr: (H, W, 3) uint8.

    Not a default pass, measured on the simulator: on table2 (turbid lake, hard floor shadows) it segments the
    whole pipe without its cast shadow where the "residual" pass takes the shadowed half and the shadow (mean
    mask IoU 0.71 as the first pass, 0.64 for the default; as a second opinion on every detection 0.705), but
    its lines give no better mono distance (median error 20-30 % either way), and with one global colour line
    it fails on floors of several colours (the in-air rocking sequence's algae patches: IoU 0.85 -> 0.54) and
    let two real EUVP photos through when first.
    """
    h, w = image_bgr.shape[:2]
    small = cv2.resize(image_bgr, (max(w // 4, 4), max(h // 4, 4)), interpolation=cv2.INTER_AREA)
    k = max(3, int(opt.background_px / 4) | 1)
    bg = cv2.resize(cv2.medianBlur(small, min(k, 255)), (w, h), interpolation=cv2.INTER_LINEAR)
    res = cv2.subtract(image_bgr, bg, dtype=cv2.CV_32F)
    if opt.residual_blur > 0:
        res = cv2.GaussianBlur(res, (0, 0), opt.residual_blur)
    sub = res[::4, ::4].reshape(-1, 3).astype(np.float64)
    _, vecs = np.linalg.eigh(sub.T @ sub / max(len(sub), 1))  # ascending: the last is the floor's colour line
    nc = opt.color_bins
    chans = []
    sal2 = np.zeros((h, w), np.float32)
    for axis in (vecs[:, 1], vecs[:, 0]):
        z = res @ axis.astype(np.float32)
        zs = z[::4, ::4]
        med = float(np.median(zs))
        sigma = max(1.4826 * float(np.median(np.abs(zs - med))), opt.min_residual_sigma)
        z -= med
        z /= sigma
        sal2 += z * z
        z += opt.residual_clip
        z *= nc / (2 * opt.residual_clip)
        chans.append(np.clip(z, 0, nc - 1, out=z).astype(np.uint8))
    salient = sal2 > opt.salient_sigma**2 if opt.salient_sigma > 0 else None
    q = 2 * opt.residual_clip / nc
    return Features(np.dstack(chans), (nc, nc), (q, q), (False, False), 2, salient)


def _codes(feat: Features) -> NDArray[np.int32]:
    code = np.zeros(feat.F.shape[:2], np.int32)
    for d, n in enumerate(feat.levels):
        code = code * n + feat.F[:, :, d]
    return code


def _centres_to_units(feat: Features, X: NDArray) -> NDArray:
    return X * np.asarray(feat.scale)


def kmeans_histogram(feat: Features, options: ShapeOptions | None = None) -> tuple[NDArray[np.int32], NDArray]:
    """K-means on the feature histogram, labels mapped back by table lookup (ours).

    Minimises the same pixel-weighted within-cluster sum of squares as per-pixel K-means over the quantized
    features: Lloyd's algorithm on the occupied bins with the bin counts as weights, k-means++ seeding from
    ``np.random.default_rng(options.seed)``; hue distances wrap at 180. Returns ``(labels (H, W) int32,
    centres (k, D) in feature units)``.
    """
    opt = options or ShapeOptions()
    code = _codes(feat)
    total_bins = int(np.prod(feat.levels))
    sel = code.ravel() if feat.salient is None else code[feat.salient]
    counts = np.bincount(sel, minlength=total_bins)
    if not counts.any():
        return np.full(code.shape, -1, np.int32), np.zeros((1, len(feat.levels)))
    occupied = np.flatnonzero(counts)
    weights = counts[occupied].astype(np.float64)
    X = np.stack(np.unravel_index(occupied, feat.levels), axis=1).astype(np.float64) * np.asarray(feat.scale)
    spec = zip(feat.levels, feat.scale, feat.circular, strict=True)
    period = np.array([lv * sc if c else np.inf for lv, sc, c in spec])
    circ = np.isfinite(period)

    def sqdist(c: NDArray) -> NDArray:
        """Squared distances (N, m) from every bin to each of the m centres ``c`` (m, D)."""
        diff = np.abs(X[:, None, :] - c[None, :, :])
        if circ.any():
            diff[..., circ] = np.minimum(diff[..., circ], period[circ] - diff[..., circ])
        return np.einsum("nmd,nmd->nm", diff, diff)

    k = min(opt.k, len(occupied))
    rng = np.random.default_rng(opt.seed)
    D = X.shape[1]
    centres = np.empty((k, D))
    centres[0] = X[np.argmax(weights)]  # start at the most common feature (the background)
    d2 = sqdist(centres[:1])[:, 0]
    for j in range(1, k):  # k-means++ seeding, pixel-weighted
        p = weights * d2
        tot = p.sum()
        idx = rng.choice(len(X), p=p / tot) if tot > 0 else j % len(X)
        centres[j] = X[idx]
        d2 = np.minimum(d2, sqdist(centres[j : j + 1])[:, 0])
    assign = np.full(len(X), -1, np.int64)
    for _ in range(opt.max_iter):
        new = np.argmin(sqdist(centres), axis=1)
        if np.array_equal(new, assign):
            break
        assign = new
        previous = centres.copy()
        mass = np.bincount(assign, weights=weights, minlength=k)
        ok = mass > 0
        for dim in range(D):
            if circ[dim]:
                # Circular mean for hue: average unit vectors (the wrap at 180 must not pull centres to 90).
                ang = X[:, dim] * (2 * np.pi / period[dim])
                sn = np.bincount(assign, weights=weights * np.sin(ang), minlength=k)
                cs = np.bincount(assign, weights=weights * np.cos(ang), minlength=k)
                centres[ok, dim] = (np.arctan2(sn[ok], cs[ok]) % (2 * np.pi)) * period[dim] / (2 * np.pi)
            else:
                sums = np.bincount(assign, weights=weights * X[:, dim], minlength=k)
                centres[ok, dim] = sums[ok] / mass[ok]
        if np.max(np.abs(centres - previous)) < opt.tol:
            assign = np.argmin(sqdist(centres), axis=1)
            break
    lut = np.zeros(total_bins, np.int32)
    lut[occupied] = assign
    if feat.salient is None:
        return lut[code], centres
    labels = np.full(code.shape, -1, np.int32)
    labels[feat.salient] = lut[sel]  # only the salient pixels were clustered
    return labels, centres


def kmeans_pixels(feat: Features, options: ShapeOptions | None = None) -> tuple[NDArray[np.int32], NDArray]:
    """Paper-faithful K-means: ``cv2.kmeans`` on every pixel's feature vector (N x D float32, Euclidean: hue
    treated as linear, as a generic K-means does).

    ``cv2.kmeans`` draws its k-means++ seeds from OpenCV's global RNG; it is reseeded with ``options.seed``
    here so that results are reproducible (this touches OpenCV's global RNG state, which nothing else of
    ours uses). Returns ``(labels (H, W) int32, centres (k, D))`` in feature units.
    """
    opt = options or ShapeOptions()
    H, W, D = feat.F.shape
    X = (feat.F.reshape(-1, D).astype(np.float32)) * np.asarray(feat.scale, np.float32)
    cv2.setRNGSeed(opt.seed)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, opt.max_iter, 0.1)
    if feat.salient is None:
        _, labels, centres = cv2.kmeans(X, opt.k, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
        return labels.reshape(H, W).astype(np.int32), centres.astype(np.float64)
    keep = feat.salient.ravel()
    out = np.full(H * W, -1, np.int32)
    if keep.sum() < opt.k:
        return out.reshape(H, W), np.zeros((1, D))
    _, lab, centres = cv2.kmeans(X[keep], opt.k, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
    out[keep] = lab.ravel()
    return out.reshape(H, W), centres.astype(np.float64)


# ------------------------------------------------------------------------------------------------ shape test


def _line_through(p: NDArray, direction: NDArray) -> NDArray[np.float64]:
    n = np.array([-direction[1], direction[0]])
    n /= np.linalg.norm(n)
    return np.array([n[0], n[1], -(n @ p)])


def _hough_pair(
    comp: NDArray[np.uint8],
    contour: NDArray,
    border: tuple[int, int, int, int],
    longest: float,
    opt: ShapeOptions,
    ang_diff,
) -> tuple | None:
    """The paper's line pair: probabilistic Hough on the contour, the dominant direction of the length-weighted
    angle histogram, the longest segment and the longest parallel one at least ``min_width`` away, each
    refined by least squares on the contour points near it. Returns ``(lines (2, 3), pair (2, 4), segs (N, 4),
    lengths (N,), angles (N,) deg)`` in crop pixels, or None."""
    bx0, by0, bx1, by1 = border
    h, w = comp.shape
    edge = np.zeros_like(comp)
    cv2.drawContours(edge, [contour], -1, 255, 1)
    if bx0 >= 0:
        edge[:, : bx0 + 2] = 0
    if by0 >= 0:
        edge[: by0 + 2, :] = 0
    if bx1 < w:
        edge[:, max(bx1 - 1, 0) :] = 0
    if by1 < h:
        edge[max(by1 - 1, 0) :, :] = 0
    min_len = max(opt.min_segment_fraction * longest, 2.0 * opt.min_width)
    # Gaps scale with the region: a long pipe's edge is broken by snow and stones more often.
    gap = int(round(min(max(opt.max_line_gap, opt.line_gap_fraction * longest), 3 * opt.max_line_gap)))
    segs = cv2.HoughLinesP(edge, 1.0, np.pi / 180.0, opt.hough_threshold, minLineLength=min_len, maxLineGap=gap)
    if segs is None or len(segs) < 2:
        return None
    segs = segs.reshape(-1, 4).astype(np.float64)
    vec = segs[:, 2:] - segs[:, :2]
    lengths = np.hypot(vec[:, 0], vec[:, 1])
    angles = np.degrees(np.arctan2(vec[:, 1], vec[:, 0])) % 180.0
    # Angle histogram (length-weighted, circular over 180 deg): the dominant direction of the contour.
    nbins = max(int(round(180.0 / opt.angle_tol_deg)), 1)
    bins = (angles / (180.0 / nbins)).astype(int) % nbins
    hist = np.bincount(bins, weights=lengths, minlength=nbins)
    smooth = hist + np.roll(hist, 1) + np.roll(hist, -1)
    peak = int(np.argmax(smooth))
    peak_angle = (peak + 0.5) * 180.0 / nbins

    near = np.flatnonzero(ang_diff(angles, peak_angle) <= 1.5 * opt.angle_tol_deg)
    if len(near) < 2:
        return None
    order = near[np.argsort(-lengths[near])]
    s1 = order[0]
    d1 = vec[s1] / lengths[s1]
    line1 = _line_through(segs[s1, :2], d1)
    s2 = None
    for j in order[1:]:
        mid = (segs[j, :2] + segs[j, 2:]) / 2.0
        if abs(line1 @ np.array([*mid, 1.0])) >= opt.min_width and ang_diff(angles[j], angles[s1]) <= opt.angle_tol_deg:
            s2 = j
            break
    if s2 is None:
        return None
    # Refine each line by least squares on the contour points near it (Hough is quantized to 1 px / 1 deg).
    pts = contour.reshape(-1, 2).astype(np.float64)
    lines = []
    for s in (s1, s2):
        d = vec[s] / lengths[s]
        ln = _line_through(segs[s, :2], d)
        along = (pts - segs[s, :2]) @ d
        sel = (np.abs(pts @ ln[:2] + ln[2]) <= 1.5) & (along >= -1) & (along <= lengths[s] + 1)
        if sel.sum() >= 5:
            vx, vy, px, py = cv2.fitLine(pts[sel].astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
            ln = _line_through(np.array([px, py]), np.array([vx, vy]))
        lines.append(ln)
    return np.array(lines), segs[[s1, s2]], segs, lengths, angles


def _contour_sides(
    contour: NDArray,
    comp: NDArray[np.uint8],
    border: tuple[int, int, int, int],
    opt: ShapeOptions,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float] | None:
    """The two long sides of a region measured on its contour (ours, ``lines="contour"``).

    The axis direction starts from the region's second moments. Along it, in bins of ``side_bin_px``, the
    outermost contour point on each side of the axis is that side's silhouette point; a robust line fit
    (Huber, then the points within ``side_tol_px``) gives each side's line, and the share of bins whose
    point lies on the line is that side's coverage. The direction is then re-taken from the two lines and
    the measurement repeated once. Unlike Hough segments on a wiggly working-resolution contour, the
    coverage adds up every straight piece of a side, so a pipe whose edge is broken by sand texture or
    shading keeps a coverage near 1 while a stone's curved outline stays low.

    contour: (N, 1, 2) crop pixels; comp: the (h, w) uint8 crop; border: the image border in crop pixels
    (x0, y0, x1, y1): silhouette points on it are a cut, not an edge, and their bins are left out.
    Returns ``(lines (2, 3), pair (2, 4) inlier extents of the two lines, coverage = the smaller side's)``
    or None.
    """
    bx0, by0, bx1, by1 = border
    pts = contour.reshape(-1, 2).astype(np.float64)
    cut = (pts[:, 0] <= bx0 + 1) | (pts[:, 1] <= by0 + 1) | (pts[:, 0] >= bx1 - 1) | (pts[:, 1] >= by1 - 1)
    mo = cv2.moments(comp, binaryImage=True)
    if mo["m00"] <= 0:
        return None
    theta = 0.5 * np.arctan2(2.0 * mo["mu11"], mo["mu20"] - mo["mu02"])
    direction = np.array([np.cos(theta), np.sin(theta)])
    centroid = np.array([mo["m10"], mo["m01"]]) / mo["m00"]
    result = None
    for _ in range(2):
        normal = np.array([-direction[1], direction[0]])
        a_d = (pts - centroid) @ direction
        a_n = (pts - centroid) @ normal
        lo, hi = float(a_d.min()), float(a_d.max())
        nb = max(int((hi - lo) / opt.side_bin_px), 4)
        b = np.minimum(((a_d - lo) / max(hi - lo, 1e-9) * nb).astype(int), nb - 1)
        fits = []
        for sign in (-1.0, 1.0):
            side = sign * a_n > 0
            if np.count_nonzero(side) < 4:
                return None
            # Outermost point of this side per bin (index of the max of sign * a_n).
            order = np.lexsort((sign * a_n, b))
            order = order[side[order]]
            ends = np.r_[np.flatnonzero(np.diff(b[order]) != 0), len(order) - 1]
            sel = order[ends]
            n_bins = len(sel)  # a side along the image border is cut, not straight: its bins still count
            sel = sel[~cut[sel]]
            if len(sel) < max(4, nb // 4):
                return None
            q = pts[sel]
            off = sign * a_n[sel]
            med = float(np.median(off))
            near = np.abs(off - med) <= max(opt.side_tol_px * 2.0, 0.15 * med)
            if np.count_nonzero(near) < 3:
                return None
            vx, vy, px, py = cv2.fitLine(q[near].astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
            ln = _line_through(np.array([px, py]), np.array([vx, vy]))
            res = np.abs(q @ ln[:2] + ln[2])
            inl = res <= opt.side_tol_px
            if np.count_nonzero(inl) >= 3:
                vx, vy, px, py = cv2.fitLine(q[inl].astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
                ln = _line_through(np.array([px, py]), np.array([vx, vy]))
                inl = np.abs(q @ ln[:2] + ln[2]) <= opt.side_tol_px
            cover = float(np.count_nonzero(inl) / n_bins)
            along = q[inl] @ direction if np.any(inl) else q @ direction
            dl = np.array([ln[1], -ln[0]])
            if dl @ direction < 0:
                dl = -dl
            foot = q[inl][0] if np.any(inl) else q[0]
            foot = foot - (foot @ ln[:2] + ln[2]) * ln[:2]
            a0 = float(along.min() - foot @ direction)
            a1 = float(along.max() - foot @ direction)
            seg = np.r_[foot + a0 * dl / max(dl @ direction, 1e-9), foot + a1 * dl / max(dl @ direction, 1e-9)]
            fits.append((ln, seg, cover, dl))
        # A side running along the image border is the border's line (vignetting, a blurred residual), not
        # an object's edge.
        for f in fits:
            x_a, y_a, x_b, y_b = f[1]
            for lo_b, hi_b, c_a, c_b in ((bx0, bx1, x_a, x_b), (by0, by1, y_a, y_b)):
                if (
                    max(abs(c_a - lo_b), abs(c_b - lo_b)) <= opt.border_px
                    or max(abs(c_a - hi_b), abs(c_b - hi_b)) <= opt.border_px
                ):
                    return None
        d0, d1 = fits[0][3], fits[1][3]
        if float(np.degrees(np.arccos(np.clip(d0 @ d1, -1.0, 1.0)))) > opt.angle_tol_deg:
            return None
        result = (np.array([f[0] for f in fits]), np.array([f[1] for f in fits]), min(f[2] for f in fits))
        new_dir = (d0 + d1) / np.linalg.norm(d0 + d1)
        if abs(float(new_dir @ direction)) > np.cos(np.radians(1.0)):
            break  # the moments' axis was already the sides' direction: a second pass changes nothing
        direction = new_dir
    return result


def _test_component(
    comp: NDArray[np.uint8],
    offset: tuple[int, int],
    area: int,
    label: int,
    index: int,
    opt: ShapeOptions,
    image_size: tuple[int, int],
) -> ShapeCandidate:
    """The rectangle test of one component with ``opt.lines`` (``"hough"`` or ``"contour"``); :func:`roi_shape`
    runs ``"hybrid"``: the Hough pair on every region (its lines sit on straight edge pieces: the silhouette
    rather than a shadow's outline merged with it), the contour's sides only when no region has a pair."""
    if opt.lines == "hybrid":
        raise ValueError("_test_component tests one line source, 'hough' or 'contour'; roi_shape runs the hybrid")
    return replace(_test_lines(comp, offset, area, label, index, opt, image_size), lines_from=opt.lines)


def _clutter_checked(
    cand: ShapeCandidate,
    salient: NDArray[np.bool_] | None,
    crop: NDArray[np.uint8],
    origin: tuple[int, int],
    opt: ShapeOptions,
) -> ShapeCandidate:
    """A passed candidate fails when its surroundings are cluttered (``max_clutter``); a passed one keeps its
    region."""
    cluttered = cand.passed and salient is not None and opt.max_clutter < 1.0
    if cluttered and _clutter(salient, crop, origin, cand.rect[1][1]) > opt.max_clutter:
        return replace(cand, passed=False, score=0.0)
    return replace(cand, region=crop.astype(bool)) if cand.passed else cand


@functools.lru_cache(maxsize=16)
def _with_lines(opt: ShapeOptions, lines: str) -> ShapeOptions:
    return replace(opt, lines=lines)


def _test_lines(
    comp: NDArray[np.uint8],
    offset: tuple[int, int],
    area: int,
    label: int,
    index: int,
    opt: ShapeOptions,
    image_size: tuple[int, int],
) -> ShapeCandidate:
    """Hough + parallel pair + rotated-rectangle test of one component (``comp`` a padded (h, w) uint8 crop)."""
    x0, y0 = offset
    h, w = comp.shape
    bbox = (x0, y0, w, h)

    def fail(**kw: float) -> ShapeCandidate:
        vals = {"fill": 0.0, "inside": 0.0, "aspect": 0.0, "coverage": 0.0} | kw
        return ShapeCandidate(label, area, bbox, None, None, None, passed=False, score=0.0, component=index, **vals)

    contours, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return fail()
    contour = max(contours, key=len)
    (_, _), (rw, rh), _ = cv2.minAreaRect(contour)
    longest, shortest = max(rw, rh), min(rw, rh)
    # Cheap necessary conditions before the Hough transform: most background fragments stop here.
    too_short = longest < 0.9 * opt.min_length_fraction * float(np.hypot(*image_size))  # the final length test
    if (
        too_short
        or shortest < opt.min_width
        or longest < opt.min_aspect * shortest * 0.8
        or area < 0.5 * opt.min_fill * rw * rh
    ):
        return fail(aspect=float(longest / max(shortest, 1e-9)), fill=float(area / max(rw * rh, 1e-9)))
    # The image border is straight: a region cut by it must not get its lines from the cut.
    bx0, by0 = -x0, -y0
    bx1, by1 = image_size[0] - 1 - x0, image_size[1] - 1 - y0

    def ang_diff(a: NDArray | float, b: float) -> NDArray:
        d = np.abs(np.asarray(a) - b) % 180.0
        return np.minimum(d, 180.0 - d)

    if opt.lines == "contour":
        sides = _contour_sides(contour, comp, (bx0, by0, bx1, by1), opt)
        if sides is None:
            return fail()
        lines, pair, side_cover = sides
    else:
        found = _hough_pair(comp, contour, (bx0, by0, bx1, by1), longest, opt, ang_diff)
        if found is None:
            return fail()
        lines, pair, segs, lengths, angles = found
    dirs = np.array([[lines[i, 1], -lines[i, 0]] for i in range(2)])
    if dirs[0] @ dirs[1] < 0:
        dirs[1] = -dirs[1]
    direction = dirs[0] + dirs[1]
    direction /= np.linalg.norm(direction)
    normal = np.array([-direction[1], direction[0]])
    mids = (pair[:, :2] + pair[:, 2:]) / 2.0
    offs = sorted(float(normal @ m) for m in mids)
    width = offs[1] - offs[0]
    if width < opt.min_width:
        return fail()
    ys, xs = np.nonzero(comp)
    P = np.stack([xs, ys], axis=1).astype(np.float64)
    a_n = P @ normal
    a_d = P @ direction
    m = opt.band_margin
    in_band = (a_n >= offs[0] - m) & (a_n <= offs[1] + m)
    region_extent = opt.extent == "region" or opt.lines == "contour"
    if region_extent and np.count_nonzero(in_band) > 0:
        # The body's extent along the axis from the region itself (1st-99th percentile of its pixels in
        # the band): a noisy contour breaks the Hough segments into pieces shorter than the pipe.
        lo, hi = (float(v) for v in np.percentile(a_d[in_band], [1, 99]))
    else:
        ends = np.concatenate([pair[:, :2], pair[:, 2:]]) @ direction
        lo, hi = float(ends.min()), float(ends.max())
    length = max(hi - lo, 1.0)
    aspect = length / width
    if opt.lines == "contour":
        coverage = side_cover
    elif opt.extent == "region":
        # Coverage: every segment parallel to and on one of the two lines counts (broken edges add up).
        mids = (segs[:, :2] + segs[:, 2:]) / 2.0
        cover = 0.0
        for ln in lines:
            on = (np.abs(mids @ ln[:2] + ln[2]) <= 2.0) & (
                ang_diff(angles, float(np.degrees(np.arctan2(-lines[0, 0], lines[0, 1])) % 180.0)) <= opt.angle_tol_deg
            )
            cover += min(float(lengths[on].sum()), length)
        coverage = cover / (2.0 * length)
    else:
        pl = np.hypot(*(pair[:, 2:] - pair[:, :2]).T)
        coverage = float(pl.sum() / (2.0 * length))
    # Rotated rectangle spanned by the two lines over that extent; area test against the component.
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
        and coverage >= (opt.min_side_coverage if opt.lines == "contour" else opt.min_coverage)
        and length >= opt.min_length_fraction * float(np.hypot(*image_size))
    )
    seg_img = pair + np.array([x0, y0, x0, y0], dtype=np.float64)
    score = float(fill * inside * coverage * np.count_nonzero(in_rect)) if passed else 0.0
    return ShapeCandidate(
        label, area, bbox, lines_img, seg_img, rect, fill, inside, aspect, coverage, passed, score, component=index
    )


def _cluster_groups(centres: NDArray[np.float64], merge: float, circular: bool) -> list[list[int]]:
    """The clusters themselves, then each set of clusters whose colour centres (k, C) chain within ``merge``
    feature units (hue circular over 180): shading splits a cylinder into several gradient levels of one
    colour, which K-means separates; their union is the object."""
    k = len(centres)
    groups = [[c] for c in range(k)]
    if merge <= 0 or k < 2:
        return groups
    parent = list(range(k))

    def find(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(k):
        for j in range(i + 1, k):
            diff = np.abs(centres[i] - centres[j])
            if circular:
                diff = np.minimum(diff % 180.0, 180.0 - diff % 180.0)
            if float(np.linalg.norm(diff)) <= merge:
                parent[find(i)] = find(j)
    merged: dict[int, list[int]] = {}
    for i in range(k):
        merged.setdefault(find(i), []).append(i)
    groups += [m for m in merged.values() if len(m) > 1]
    return groups


def roi_shape(
    image_bgr: NDArray[np.uint8],
    options: ShapeOptions | None = None,
    roi: NDArray[np.bool_] | None = None,
    *,
    lab: NDArray[np.uint8] | None = None,
    all_sides: bool = False,
) -> ShapeResult:
    """ROI_shape: K-means segmentation, regions, Hough lines and the rectangle test (module doc).

    image_bgr: (H, W, 3) uint8, normally pre-processed; roi: optional (H, W) bool restricting the search;
    lab: optional CIELAB of the pre-processed image (``enhance_lab``): the "residual" features then use it
    instead of converting ``image_bgr``. all_sides: with hybrid lines, measure the contour sides of the
    regions without a Hough pair even when another region has one (see ``ShapeResult.sides_skipped``).
    Returns a :class:`ShapeResult`; ``present`` is the paper's shape-based decision.
    """
    image_bgr = check_bgr(image_bgr)
    opt = options or ShapeOptions()
    feat = shape_features(image_bgr, opt, lab)
    cluster = kmeans_histogram if opt.kmeans == "histogram" else kmeans_pixels
    labels, centres = cluster(feat, opt)
    h, w = labels.shape
    groups = _cluster_groups(centres[:, : feat.colour_dims], opt.merge_colour, feat.circular[0])
    if feat.salient is not None and len(centres) > 1:
        groups.append(list(range(len(centres))))  # every salient pixel: a pipe split across clusters
    min_area = opt.min_area_fraction * h * w
    max_area = opt.max_area_fraction * h * w
    min_length = 0.9 * opt.min_length_fraction * float(np.hypot(w, h))  # the cheap length test of _test_lines
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (opt.open_ksize, opt.open_ksize)) if opt.open_ksize else None
    ck = opt.close_ksize
    close_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (ck, ck)) if ck else None
    candidates: list[ShapeCandidate] = []
    sizes = np.bincount(labels.ravel() + 1, minlength=len(centres) + 1)[1:]  # pixels per cluster (-1 skipped)
    # Windows to label in: the whole image or, when only salient pixels were clustered, the boxes of the
    # salient regions big enough to hold a candidate (every group's region lies inside one of them).
    windows: list[tuple[int, int, int, int, int]] = [(0, 0, w, h, -1)]
    ccu = None
    if feat.salient is not None:
        pad = 2 + max(opt.open_ksize, ck)
        nu, ccu, su, _ = cv2.connectedComponentsWithStats(feat.salient.view(np.uint8), connectivity=8)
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
    seen: set[tuple[int, ...]] = set()
    tested: dict[tuple, ShapeCandidate] = {}
    deferred: list[tuple[NDArray[np.uint8], tuple[int, int], int, int, tuple, int]] = []
    for c, members in enumerate(groups):
        key = tuple(sorted(members))
        if key in seen or sizes[list(members)].sum() < min_area:
            continue  # a duplicate group, or too few pixels for any candidate: skip its labelling
        seen.add(key)
        for wx0, wy0, wx1, wy1, ui in windows:
            sub = labels[wy0:wy1, wx0:wx1]
            mask = np.isin(sub, members) if len(members) > 1 else sub == members[0]
            if ccu is not None:
                mask &= ccu[wy0:wy1, wx0:wx1] == ui
            mask = mask.view(np.uint8)
            if roi is not None:
                mask &= roi[wy0:wy1, wx0:wx1].view(np.uint8)
            if close_kernel is not None:
                # Bridge a pipe's lit and shadowed strips: its middle can be as bright as the background.
                mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, close_kernel)
            if kernel is not None:
                mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
            n, cc, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
            areas = stats[:, cv2.CC_STAT_AREA]
            # A region whose box diagonal is below the length test's bound cannot pass it (its rectangle's sides
            # are at most that diagonal): leave it out before the crop and the contour.
            long_enough = np.hypot(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]) >= min_length
            keep = np.flatnonzero((areas >= min_area) & (areas <= max_area) & long_enough)
            for i in keep[keep > 0]:
                x, y, bw, bh, area = (int(v) for v in stats[i])
                ox, oy = (x - 1 if x else 0), (y - 1 if y else 0)
                crop = (cc[oy : y + bh + 1, ox : x + bw + 1] == i).astype(np.uint8)
                crop = np.pad(crop, 1)
                origin = (wx0 + ox - 1, wy0 + oy - 1)
                # The same region often comes from several cluster groups: test it once.
                key = (origin, crop.shape, area, hash(crop.tobytes()))
                if key in tested:
                    candidates.append(replace(tested[key], label=c, component=len(candidates), passed=False))
                    continue  # a duplicate never ranks: the pipeline's few silhouette checks go to other regions
                if opt.lines == "hybrid":
                    cand = _test_component(crop, origin, area, c, len(candidates), _with_lines(opt, "hough"), (w, h))
                    if not cand.passed and not (cand.lines is None and cand.aspect > 0):
                        deferred.append((crop, origin, area, c, key, len(candidates)))
                else:
                    cand = _test_component(crop, origin, area, c, len(candidates), opt, (w, h))
                cand = _clutter_checked(cand, feat.salient, crop, origin, opt)
                tested[key] = cand
                candidates.append(cand)
    # Hybrid: a pair confirmed by straight Hough segments ranks before any contour sides (which can include a
    # shadow), so the contour sides of the regions without a Hough pair are measured only when no region has one.
    skipped = bool(deferred) and not all_sides and any(c.passed for c in candidates)
    if deferred and not skipped:
        for crop, origin, area, c, key, index in deferred:
            cand = _test_component(crop, origin, area, c, index, _with_lines(opt, "contour"), (w, h))
            candidates[index] = tested[key] = _clutter_checked(cand, feat.salient, crop, origin, opt)
    ranked = tuple(sorted((c for c in candidates if c.passed), key=lambda c: (c.lines_from == "contour", -c.score)))
    best = ranked[0] if ranked else None
    mask = None
    if best is not None:
        mask = np.zeros((h, w), bool)
        x0, y0, bw, bh = best.bbox
        _paste(mask, best.region, x0, y0)
    return ShapeResult(best is not None, best, mask, labels, tuple(candidates), ranked, skipped)


def _clutter(salient: NDArray[np.bool_], crop: NDArray[np.uint8], origin: tuple[int, int], width: float) -> float:
    """Share of salient pixels in a ring one pipe-width wide around a region (2 px off its outline).

    A pipe on the seabed stands out from a locally plain background; a straight-sided patch of coral or of a
    fish's pattern is one salient piece among many. salient: (H, W) bool; crop: the region's (h, w) uint8
    crop whose top-left pixel is ``origin``; width: px."""
    H, W = salient.shape
    r = int(np.ceil(max(width, 4.0))) + 2
    x0, y0 = origin[0] - r, origin[1] - r
    big = np.pad(crop, r)
    outer = cv2.dilate(big, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    inner = cv2.dilate(big, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    ring = (outer > 0) & (inner == 0)
    win = np.zeros(big.shape, bool)
    _paste_from(win, salient, x0, y0)
    inside = np.zeros(big.shape, bool)
    _paste_from(inside, np.ones((H, W), bool), x0, y0)
    ring &= inside  # only the part of the ring inside the image
    n = int(np.count_nonzero(ring))
    return float(np.count_nonzero(win & ring) / n) if n else 0.0


def _paste_from(dst: NDArray[np.bool_], src: NDArray[np.bool_], x0: int, y0: int) -> None:
    """dst[i, j] = src[y0 + i, x0 + j] where that lies inside src."""
    h, w = dst.shape
    H, W = src.shape
    sy0, sx0 = max(y0, 0), max(x0, 0)
    sy1, sx1 = min(y0 + h, H), min(x0 + w, W)
    if sy1 > sy0 and sx1 > sx0:
        dst[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = src[sy0:sy1, sx0:sx1]


def _paste(dst: NDArray[np.bool_], crop: NDArray[np.bool_], x0: int, y0: int) -> None:
    """OR a crop whose top-left pixel is (x0, y0) (possibly outside) into dst."""
    h, w = dst.shape
    cy0, cx0 = max(0, -y0), max(0, -x0)
    cy1, cx1 = min(crop.shape[0], h - y0), min(crop.shape[1], w - x0)
    if cy1 > cy0 and cx1 > cx0:
        dst[y0 + cy0 : y0 + cy1, x0 + cx0 : x0 + cx1] |= crop[cy0:cy1, cx0:cx1]
