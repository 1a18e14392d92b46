"""Candidates chosen by both views: the left/right contour pair whose four silhouette planes agree on one cylinder.

The mono stage (:func:`detect.pipeline.detect`) decides on one image: its best region may be half a pipe whose
inner line is the shading boundary (under water a gray pipe's lit and shadowed strips differ more than the
shadowed strip and the seabed), or it may find nothing where another region of a later pass would have been
the pipe. A second calibrated view tells these apart. An occluding contour is view-dependent: each camera sees
the plane through its own centre tangent to the cylinder. The shading boundary (or a painted stripe, or a
cast shadow's edge) is a curve fixed on the surface, which both cameras see at the same place, so two views of
a shading boundary and a true contour make four planes that are not all tangent to one cylinder of the known
radius. The pair test (:func:`pair_candidates`) therefore asks, of every left/right candidate pair:

- **epipolar consistency**: in the rectified pair a pipe's ends lie on the same rows in both images, so the
  rows each line spans overlap (for lines that are not near the epipolar direction);
- **disparity** at the middle row inside the range the pair's depth range allows;
- **one cylinder**: the silhouette stereo of the four lines (:func:`detect.silhouette_stereo.silhouette_stereo`)
  with the known radius as a prior reprojects onto all four lines (chi^2 per degree of freedom), and without
  the prior its own radius is the known one (when the axis is not near the epipolar plane: there the radius
  comes from the width alone and says nothing new);
- **a body in both views**: the band between the lines stands out on both sides
  (:func:`detect.evidence.body_evidence`).

The candidates are the first few regions of every ROI_shape pass (:func:`detect.roi.roi_shape`), their lines
refined on the full-resolution image (:func:`detect.silhouette.refine_silhouette`) and moved to the body's
extent (:func:`detect.body_extent.body_extent_lines`) as the mono stage does (:func:`view_candidates`).

Frames: both views in the rectified left camera's frame ``rect``; the right rectified camera sits at ``+B`` on
x (``T_right_rect``). Pixels ``(u, v)``, lines ``(a, b, c)`` normalised, the target on their positive side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from detect.body_extent import body_extent_lines
from detect.enhance import enhance
from detect.evidence import EvidenceOptions
from detect.pipeline import DetectOptions, downscale, judge_candidate, valid_area_full
from detect.roi import Features, RectangleOptions, ShapeCandidate, ShapeOptions, roi_shape, shape_features
from detect.silhouette_stereo import SilhouetteStereo, SilhouetteStereoOptions, SilhouetteView, silhouette_stereo

__all__ = [
    "CandidatePair",
    "PairingOptions",
    "ViewCandidate",
    "band_polygon_mask",
    "cut_at_caps",
    "match_lines",
    "pair_candidates",
    "view_candidates",
]


@dataclass(frozen=True)
class PairingOptions:
    """Settings of :func:`view_candidates` and :func:`pair_candidates`.

    Attributes
    ----------
    per_pass : int
        Regions per ROI_shape pass and view (best shape score first) refined as candidates; tuned on: the
        cell in air and in coastal water, seed 0 (the pipe is among the first 3 of a pass where it is found).
    min_strength : float
        Body evidence (:attr:`detect.evidence.BodyEvidence.strength`) each view's band needs; the mono stage's
        own ``RankOptions.min_strength`` (set, not tuned).
    min_row_overlap : float
        Share of the shorter row range of a line that the other view's matched line covers (epipolar
        consistency; lines spanning fewer than ``min_rows_px`` rows are not tested); tuned on: the cell in
        coastal water, seed 0 (true pairs 0.8-1.0, a region of the seabed paired with the pipe below 0.5).
    min_rows_px : float
        px: below this row extent a line runs along the epipolar lines and its rows say nothing.
    max_chi2_per_dof : float
        The four-line fit with the radius prior: chi^2 per degree of freedom above this is not one cylinder.
        Its residuals are whitened by the lines' own spread and a 0.6 px bias (about 1 px per line for a
        true pair), so 20 is ~4.5 sigma per residual; tuned on: the cell in coastal water, seed 0.
    radius_tolerance : float
        Relative: the fit without the prior must find the known radius within this share (when the axis is
        at least ``SilhouetteStereoOptions.min_epipolar_angle_deg`` off the epipolar plane). A shading
        boundary taken for a contour makes the body about half as wide and the radius about half; tuned on:
        the cell in coastal water, seed 0.
    disparity_margin_px : float
        px added on each side of the depth range's disparities (a pipe partly outside the range).
    fallback : bool
        In :func:`detect.stereo_pipeline.detect_stereo`: search the pairs only when the mono stage's path gives
        no reliable fused estimate from two views (the search costs a candidate search on both images, about
        150 ms on one core where the mono stage stops at its first clear body); False: always.
    two_view_fallback : bool
        With ``fallback``: search on every unreliable fused estimate of the mono stage's path. False: only when
        it gave none, one from a single view (the right image without the target's contours), or one from both
        views' silhouettes that the cloud contradicts (``FusedAxis.conflicts``: the two may have seen different
        objects) or whose four lines fail this test's ``max_chi2_per_dof`` (not one cylinder); an estimate that
        is merely not precise enough is kept. Tuned on: the cell in air, clear, coastal and turbid water, seeds
        0 and 5, and stereo-air (of 39 unreliable two-view estimates of the cell the search made one succeed,
        one the cloud contradicted, and 8 reliable; on stereo-air one whose lines were not one cylinder; it
        costs ~190 ms on one core each time).
    transfer : int
        In :func:`detect.stereo_pipeline.detect_stereo`: when no pair passes, this many of both views' best
        candidates (shape score x body strength) are moved into the other view by their mono pose's disparity
        and refined there (the other view's region test refused the target), and the pairs tested again; 0:
        off. Set (a view's first two candidates: the pipe and its best rival).
    min_aspect, min_side_coverage : float or None
        The rectangle test of every ROI_shape pass relaxed to these (:class:`detect.roi.RectangleOptions`;
        None: the mono stage's own). One image must not take a stubby region for a pipe (a box, a rock), but
        a region whose two views pass the pair test is one cylinder of the known radius whatever its
        length: a short pipe seen end-on shows a length of 1.5-2.5 widths and straight sides along 40-60 %
        of it (its cap takes the rest), which the mono stage's 2.0 and 0.6 refuse. Tuned on: the cell in air
        and coastal water, seed 0 (two placements of a 8-10 cm pipe, 0.3 m long, found by neither view).
    cut_caps : bool
        A contour-sides region that every relaxed check passes but the side coverage is cut at its cap
        (:func:`cut_at_caps`): its coverage is judged over its two sides' common span, and the candidate spans
        that. Tuned on: the cell in air, clear and coastal water, seed 0 (a 9 cm pipe 44 deg off the optical
        axis, its cap a third of the region).
    """

    per_pass: int = 3
    min_strength: float = 0.25
    min_row_overlap: float = 0.6
    min_rows_px: float = 12.0
    max_chi2_per_dof: float = 20.0
    radius_tolerance: float = 0.35
    disparity_margin_px: float = 8.0
    fallback: bool = True
    two_view_fallback: bool = False
    min_aspect: float | None = 1.5
    transfer: int = 2
    min_side_coverage: float | None = 0.4
    cut_caps: bool = True


@dataclass(frozen=True)
class ViewCandidate:
    """One region of one view with its refined contour lines.

    Attributes
    ----------
    view : SilhouetteView
        The lines (2, 3) with their extent, spread and support, in this view's camera (rectified pixels).
    span : (2, 2) float64
        The region's rectangle ends on its axis, px.
    score : float
        Its ROI_shape rectangle score.
    strength : float
        Body evidence between the lines, 0..1.
    accepted : bool
        The mono stage would accept it (:func:`detect.evidence.accepts`: checks and body evidence).
    quality : dict
        The silhouette checks' values and the body evidence's (as ``Detection.quality``).
    pass_index, rank : int
        Which ROI_shape pass found it, and its place in that pass's ranking.
    """

    view: SilhouetteView
    span: NDArray[np.float64]
    score: float
    strength: float
    accepted: bool
    quality: dict[str, float] = field(repr=False)
    pass_index: int = 0
    rank: int = 0


@dataclass(frozen=True)
class CandidatePair:
    """A left/right candidate pair that passed the pair test, with its silhouette stereo (frame ``rect``).

    ``chi2_per_dof``: of the four-line fit with the radius prior; ``free_radius``: m, the fit without it (nan
    when degenerate or undetermined); ``row_overlap``: the smaller of the two lines' row overlaps (1 when not
    tested); ``disparity_px`` at the middle row; ``rank_value``: how the pairs were ordered (larger first).
    """

    left: ViewCandidate
    right: ViewCandidate
    silhouette: SilhouetteStereo
    chi2_per_dof: float
    free_radius: float
    row_overlap: float
    disparity_px: float
    rank_value: float


def _view(lines: NDArray, span: tuple[NDArray, NDArray], q: dict[str, float], K: NDArray, T: NDArray,
          groups: int) -> SilhouetteView | None:  # fmt: skip
    """The refined lines as a view: each line's extent is the span's ends projected onto it."""
    ends = []
    for ln in lines:
        d = np.array([-ln[1], ln[0]])
        foot = -ln[2] * ln[:2]
        t = np.array([span[0] @ d, span[1] @ d])
        if abs(t[1] - t[0]) < 2.0:
            return None
        ends.append([foot + t.min() * d, foot + t.max() * d])
    sigma = float(q.get("rms_px", math.nan))
    if not (np.isfinite(sigma) and sigma > 0):
        sigma = 0.5
    n = max(3.0, groups * float(q.get("support", 1.0)))
    return SilhouetteView(lines, K, T, np.array(ends), [sigma, sigma], [n, n])


def _relaxed(shape: ShapeOptions, popt: PairingOptions) -> ShapeOptions:
    """``shape`` with its rectangle test relaxed to ``popt.min_aspect`` and ``popt.min_side_coverage``."""
    rect = shape.rectangle
    if popt.min_aspect is not None:
        rect = replace(rect, min_aspect=min(rect.min_aspect, popt.min_aspect))
    if popt.min_side_coverage is not None:
        rect = replace(rect, min_side_coverage=min(rect.min_side_coverage, popt.min_side_coverage))
    return replace(shape, rectangle=rect)


def cut_at_caps(
    cands: tuple[ShapeCandidate, ...], rect: RectangleOptions, image_size: tuple[int, int]
) -> list[ShapeCandidate]:
    """The regions refused by the side coverage alone, cut to their two long sides' common span, that pass it
    there; best score first.

    A short pipe seen obliquely shows its cap at one end: the region's extent along the axis includes it, so
    the share of the extent where the weaker side is straight (``ShapeCandidate.coverage``, measured in bins
    over the whole extent) falls below ``rect.min_side_coverage`` though both sides are straight where both
    exist. Judged over the span the two sides' segments share (``segments`` projected on the axis, length
    ``L_c``), the coverage is ``coverage * length / L_c`` (the weaker side's straight bins over the span's;
    at most 1). A region qualifies when its sides were measured on its contour (``lines_from`` "contour"),
    it passes the fill, inside, aspect and length tests of ``rect``, and fails the coverage there; a region
    that passed every value and still failed (the clutter ring) does not. The cut candidate's rectangle is
    the common span (same axis and width), ``coverage`` the span's, ``score`` as :func:`detect.roi.roi_shape`
    ranks (``fill * inside * coverage * pixels``, the pixels ``fill`` x the cut rectangle's area),
    ``passed`` True. Duplicates of one region (several cluster groups) are kept once.

    Parameters
    ----------
    cands : tuple of ShapeCandidate
        ``ShapeResult.candidates`` of one pass (working-resolution pixels).
    rect : RectangleOptions
        The pass's rectangle test (relaxed, :func:`_relaxed`).
    image_size : (W, H)
        The working image's size.
    """
    diag = float(np.hypot(*image_size))
    out: dict[tuple, ShapeCandidate] = {}
    for c in cands:
        if c.passed or c.lines_from != "contour" or c.lines is None or c.rect is None or c.segments is None:
            continue
        (cu, cv_), (length, width), ang = c.rect
        if not (c.fill >= rect.min_fill and c.inside >= rect.min_inside
                and rect.min_aspect <= c.aspect <= rect.max_aspect
                and length >= rect.min_length_fraction * diag and c.coverage < rect.min_side_coverage):  # fmt: skip
            continue
        d = np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang))])
        t = np.sort(np.stack([c.segments[:, :2] @ d, c.segments[:, 2:] @ d], axis=1), axis=1)
        t0, t1 = float(t[:, 0].max()), float(t[:, 1].min())
        common = t1 - t0
        if common <= 1.0:
            continue
        cover = min(1.0, c.coverage * length / common)
        if cover < rect.min_side_coverage:
            continue
        centre = np.array([cu, cv_]) + (0.5 * (t0 + t1) - float(np.array([cu, cv_]) @ d)) * d
        score = c.fill * c.inside * cover * c.fill * (common + 1.0) * (width + 1.0)
        cut = replace(c, rect=((float(centre[0]), float(centre[1])), (common, width), ang), coverage=cover,
                      aspect=common / max(width, 1e-9), passed=True, score=float(score))  # fmt: skip
        key = (c.bbox, c.area)
        if key not in out or out[key].score < cut.score:
            out[key] = cut
    return sorted(out.values(), key=lambda c: -c.score)


def view_candidates(
    image: NDArray[np.uint8],
    K: NDArray,
    T_cam_ref: NDArray,
    detect_options: DetectOptions | None = None,
    options: PairingOptions | None = None,
) -> list[ViewCandidate]:
    """The first ``per_pass`` regions of every ROI_shape pass of ``detect_options`` (``shape``, then
    ``fallback_shapes``; all passes run, their rectangle test relaxed by ``options``) as candidates with
    refined lines; a pass with fewer passed regions is filled up with its regions cut at their caps
    (:func:`cut_at_caps`, with ``options.cut_caps``).

    As in :func:`detect.pipeline.detect`: the working copy (``work_width``), enhanced; per region the lines
    refined on the full-resolution image, the silhouette checks' values, the body evidence inside the frame's
    valid area, and the lines moved to the body's extent (``body_extent``) for the view. Candidates whose
    refined lines have no extent or whose band shows no body (``min_strength``) are left out; the near
    duplicates of an earlier candidate (both lines within 2 px at the span's middle) too.

    Parameters
    ----------
    image : (H, W, 3) uint8
        BGR, the rectified view.
    K : (3, 3) float64
        Its rectified intrinsics.
    T_cam_ref : (4, 4) float64
        Maps the reference frame (``rect``) into this camera.
    detect_options : DetectOptions or None
        The mono stage's settings (its ``refine`` must not be None).
    options : PairingOptions or None

    Raises
    ------
    ValueError
        ``detect_options.refine`` is None (the pair test needs refined lines).
    """
    dopt = detect_options or DetectOptions()
    popt = options or PairingOptions()
    if dopt.refine is None:
        raise ValueError("detect_options.refine is None: the candidates need refined lines (give RefineOptions)")
    H, W = image.shape[:2]
    work = downscale(image, dopt.work_width)
    s = work.shape[1] / W
    enhanced = enhance(work, dopt.enhance)
    lab = cv2.cvtColor(enhanced, cv2.COLOR_BGR2LAB)  # the residual features' input, shared by every pass
    area = valid_area_full(work, s, (W, H))
    if dopt.evidence is None:
        dopt = replace(dopt, evidence=EvidenceOptions())
    groups = dopt.refine.groups
    out: list[ViewCandidate] = []
    feats: list[Features] = []
    for p, shape_opt in enumerate((dopt.shape, *dopt.fallback_shapes)):
        # As the mono stage shares its passes (DetectOptions.share_passes): a pass with the first pass's
        # background window and blur reuses its residual (the same features).
        feat = shape_features(enhanced, shape_opt.features, lab, residual=feats[0] if feats else None)
        feats.append(feat)
        relaxed = _relaxed(shape_opt, popt)
        shape = roi_shape(enhanced, relaxed, lab=lab, features=feat)
        ranked = list(shape.ranked[: popt.per_pass])
        if popt.cut_caps and len(ranked) < popt.per_pass:
            cut = cut_at_caps(shape.candidates, relaxed.rectangle, (work.shape[1], work.shape[0]))
            ranked += cut[: popt.per_pass - len(ranked)]
        for k, cand in enumerate(ranked):
            judged = judge_candidate(image, cand, s, area, dopt, (p, k, False))
            lines, span, q, ev = judged.lines, judged.span, judged.quality, judged.evidence
            mid = 0.5 * (span[0] + span[1])
            if ev.strength < popt.min_strength:
                continue
            if dopt.body_extent is not None:
                body = body_extent_lines(image, lines, span, dopt.body_extent)
                if body is not None:
                    lines = body
            mid_h = np.array([*mid, 1.0])
            if any(np.all(np.abs(np.sort(c.view.lines @ mid_h) - np.sort(lines @ mid_h)) < 2.0)
                   and abs(c.view.lines[0, :2] @ lines[0, :2]) > 0.99 for c in out):  # fmt: skip
                continue
            view = _view(lines, span, q, K, T_cam_ref, groups)
            if view is None:
                continue
            ok = judged.hand_accepted
            out.append(ViewCandidate(view, np.array(span), float(cand.score), float(ev.strength), ok, q, p, k))
    return out


def _row_range(view: SilhouetteView, j: int) -> tuple[float, float]:
    v = view.ends[j, :, 1]
    return float(v.min()), float(v.max())


def match_lines(a: SilhouetteView, b: SilhouetteView) -> tuple[int, int]:
    """Which line of ``b`` matches each of ``a``'s: the same orientation (target on the same side)."""
    sim = a.lines[:, :2] @ b.lines[:, :2].T
    return (0, 1) if sim[0, 0] + sim[1, 1] >= sim[0, 1] + sim[1, 0] else (1, 0)


def _row_overlap(a: SilhouetteView, b: SilhouetteView, order: tuple[int, int], min_rows: float) -> float:
    """The smaller over the two matched lines of (overlap of their row ranges) / (the shorter range); 1 for a
    line pair spanning fewer than ``min_rows`` rows (along the epipolar lines: rows say nothing)."""
    worst = 1.0
    for j in range(2):
        ra, rb = _row_range(a, j), _row_range(b, order[j])
        short = min(ra[1] - ra[0], rb[1] - rb[0])
        if short < min_rows:
            continue
        inter = min(ra[1], rb[1]) - max(ra[0], rb[0])
        worst = min(worst, max(inter, 0.0) / short)
    return worst


def _disparity(a: SilhouetteView, b: SilhouetteView, order: tuple[int, int]) -> float:
    """Mean u difference (left - right) of the matched lines at the left lines' middle row (nan when a line is
    near the epipolar direction)."""
    v = float(a.ends[..., 1].mean())
    d = []
    for j in range(2):
        la, lb = a.lines[j], b.lines[order[j]]
        if abs(la[0]) < 0.05 or abs(lb[0]) < 0.05:
            return math.nan
        d.append(-(la[1] * v + la[2]) / la[0] + (lb[1] * v + lb[2]) / lb[0])
    return float(np.mean(d))


def pair_candidates(
    left: list[ViewCandidate],
    right: list[ViewCandidate],
    disparity_range: tuple[float, float],
    radius_prior: tuple[float, float],
    options: PairingOptions | None = None,
    silhouette: SilhouetteStereoOptions | None = None,
) -> list[CandidatePair]:
    """Every left/right pair that passes the pair test (module docstring), best first.

    Parameters
    ----------
    left, right : lists of ViewCandidate
        From :func:`view_candidates` on the rectified left and right images (reference frame ``rect``).
    disparity_range : (min, max) px
        The disparities of the depth range (``matcher_for_depth_range``).
    radius_prior : (radius m, sigma m)
        The known radius.
    options : PairingOptions or None
    silhouette : SilhouetteStereoOptions or None

    Returns
    -------
    list of CandidatePair
        Ranked by the product of the two views' shape score x body strength, over ``1 + chi2 / dof / 10``
        (a pair that reprojects better ranks higher at equal evidence); empty when no pair passes.
    """
    opt = options or PairingOptions()
    sopt = silhouette or SilhouetteStereoOptions()
    r0 = float(radius_prior[0])
    out = []
    for a in left:
        for b in right:
            order = match_lines(a.view, b.view)
            if min(a.view.lines[0, :2] @ b.view.lines[order[0], :2],
                   a.view.lines[1, :2] @ b.view.lines[order[1], :2]) < math.cos(math.radians(10.0)):  # fmt: skip
                continue
            d = _disparity(a.view, b.view, order)
            if np.isfinite(d) and not (disparity_range[0] - opt.disparity_margin_px <= d
                                       <= disparity_range[1] + opt.disparity_margin_px):  # fmt: skip
                continue
            overlap = _row_overlap(a.view, b.view, order, opt.min_rows_px)
            if overlap < opt.min_row_overlap:
                continue
            res = silhouette_stereo([a.view, b.view], sopt, radius_prior=radius_prior, frame="rect")
            if res.axis is None or not res.axis.point[2] > 0:
                continue
            chi = res.chi2 / max(res.dof, 1)
            if chi > opt.max_chi2_per_dof:
                continue
            free = math.nan
            if not res.degenerate:
                f = silhouette_stereo([a.view, b.view], sopt, frame="rect")
                if f.axis is not None:
                    free = float(f.axis.radius)
                    if abs(free - r0) > opt.radius_tolerance * r0:
                        continue
            value = a.score * a.strength * b.score * b.strength / (1.0 + chi / 10.0)
            out.append(CandidatePair(a, b, res, float(chi), free, float(overlap), float(d), float(value)))
    out.sort(key=lambda p: -p.rank_value)
    return out


def band_polygon_mask(view: SilhouetteView, shape: tuple[int, int]) -> NDArray[np.bool_]:
    """(H, W) bool: the quadrilateral between a view's two lines over their extents (its ROI for matching)."""
    e0, e1 = view.ends[0], view.ends[1]
    if np.linalg.norm(e0[0] - e1[0]) > np.linalg.norm(e0[0] - e1[1]):
        e1 = e1[::-1]
    poly = np.array([e0[0], e0[1], e1[1], e1[0]], dtype=np.float64)
    m = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(m, np.round(poly).astype(np.int32), 1)
    return m > 0
