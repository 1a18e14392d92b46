"""The single-image pipeline (Oleari et al., MARIS): pre-processing, ROI_area / ROI_color, ROI_shape, sub-pixel
silhouette lines and the mono cylinder pose (Eq. (1)-(2)).

``detect(image_bgr, options)`` works on a (H, W, 3) uint8 BGR frame of any size. It processes a copy resized to
``options.work_width`` pixels wide (:func:`downscale`; the ROI and shape stages need no more), then refines
the two silhouette lines on the full-resolution image with sub-pixel edge localisation
(:mod:`detect.silhouette`, :mod:`detect.body_extent`), so the mono pose (:func:`detect.geometry.mono_pose`)
does not lose accuracy to the reduced resolution. Every output is in full-resolution pixels: ``(u, v)`` =
(col, row), lines ``(a, b, c)`` with ``a u + b v + c = 0``, ``a^2 + b^2 = 1``, oriented so the target lies on
their positive side. A working-resolution pixel centre maps as ``u_w + 0.5 = s (u + 0.5)``, ``s`` the ratio of
the widths.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from detect.body_extent import BodyExtentOptions, band_mask, body_extent_lines
from detect.edge_pair import EdgePairOptions, edge_pair
from detect.enhance import EnhanceOptions, check_bgr, enhance
from detect.evidence import BodyEvidence, EvidenceOptions, RankOptions, accepts, body_evidence, valid_area
from detect.flat_patch import FlatPatchOptions, flat_patch
from detect.geometry import MonoPose, mono_pose
from detect.roi import (
    FeatureOptions,
    Features,
    LinePairOptions,
    RoiOptions,
    SegmentOptions,
    ShapeCandidate,
    ShapeOptions,
    ShapeResult,
    UnionOptions,
    cluster_unions,
    measure_skipped_sides,
    quantize_hue,
    roi_area,
    roi_color,
    roi_shape,
    segment_pairs,
    shape_features,
)
from detect.silhouette import RefineOptions, SilhouetteChecks, passes_checks, refine_silhouette, silhouette_quality
from detect.verifier import Verifier, candidate_features, load_verifier
from robots.check import check_K, check_positive

__all__ = [
    "CHROMA_SHAPE",
    "CLOSE_UP_SHAPE",
    "Candidate",
    "DetectOptions",
    "Detection",
    "candidate_detection",
    "detect",
    "detect_candidates",
    "downscale",
    "draw_detection",
    "judge_candidate",
    "valid_area_full",
]


# Further ROI_shape passes, each run only when the passes before it found no accepted target (tuned on: table2
# seed 0, the lab-cell wrist views and the 46 EUVP photos).
# CLOSE_UP_SHAPE: a wider background window and a stronger residual blur. A pipe seen from close up covers much
# of the default 60 px median window and vanishes from the residual; the blur joins the halves of a gray pipe
# that shading splits. Not the first pass: the blurred region also takes in a pipe's shadow, and its outline
# then misplaces a line.
CLOSE_UP_SHAPE = ShapeOptions(features=FeatureOptions(background_px=100.0, residual_blur_px=2.5))
# CHROMA_SHAPE: saliency and clusters from the chroma residual (a, b) alone, at 2 sigma. Shading splits a gray
# pipe's lightness residual into a lit and a shadowed strip with a terminator between them that matches the
# background, so the first passes often segment half a pipe; its chroma offset from the seabed (in green water:
# less yellow) is weak (~2-3 sigma) but uniform across the whole body. The sides of a whole body that points away
# from the camera converge by up to ~7 deg (perspective), hence 9 deg between them (6 in the other passes, where
# 9 lets straight-sided patches of the real EUVP photos through). Last, because at 2 sigma more of the seabed and
# of a real photo's colour patches is salient; the edge-contrast spread check (SilhouetteChecks.max_contrast_cv)
# sorts those out.
CHROMA_SHAPE = ShapeOptions(
    features=FeatureOptions(lightness_weight=0.0, salient_sigma=2.0), lines=LinePairOptions(angle_tol_deg=9.0)
)


@dataclass(frozen=True)
class DetectOptions:
    """Options of :func:`detect`, one object per step; the defaults work on underwater and in-air frames.

    Attributes
    ----------
    enhance : EnhanceOptions
        Pre-processing (paper's contrast mask + CLAHE).
    roi : RoiOptions
        ROI_area / ROI_color.
    compute_roi : bool
        Also return ROI_area and ROI_color (the paper's Table I): an output the decision does not use (off by
        default: ~7 ms of a frame; :func:`detect.evaluation.detection.evaluate_dataset` computes Table I itself).
    work_width : int or None
        px, processing width (None: full resolution); ours, chosen for speed, the shape thresholds are tuned at
        it (table2 seed 0).
    shape : ShapeOptions
        The first ROI_shape pass.
    fallback_shapes : tuple of ShapeOptions
        Further passes, each run only when the passes before it found no accepted target (empty: one pass);
        :data:`CLOSE_UP_SHAPE` and :data:`CHROMA_SHAPE`.
    max_candidates : int
        Regions per pass (best shape score first) given to the silhouette checks (tuned on: table2 seed 0).
    share_passes : bool
        The passes share their work, with the same result: a pass whose background window and blur are the first
        pass's (:data:`CHROMA_SHAPE`) reuses its residual, and the frame's valid area is found when a candidate
        first needs it. False: every pass computes its own residual, the valid area first (the variant
        ``scripts/bench_detect.py`` compares against).
    refine : RefineOptions or None
        Sub-pixel refinement of the lines on the full-resolution image, then the silhouette checks and the body
        extent; None: the working-resolution lines of the best region, unchecked.
    checks : SilhouetteChecks
        The silhouette checks after refinement; failing them turns a region into "absent".
    evidence : EvidenceOptions or None
        The body between the refined lines (:func:`detect.evidence.body_evidence`): with it every pass's
        candidates are judged by their checks and their body evidence together (``rank``) and the accepted one
        of the largest ``score x strength`` wins, over the passes run; None: the first candidate that passes the
        checks wins (the shape ranking decides, as in the paper). Needs ``refine``.
    rank : RankOptions
        Acceptance and ranking by body evidence (the hand-made rule).
    verifier : Verifier or None
        With ``evidence``: a candidate the hand-made rule accepts must also reach the learned verifier's
        threshold (:mod:`detect.verifier`; its p is reported as ``quality["p"]``). Default: the package's weights
        (:func:`detect.verifier.load_verifier`; tuned on: ``scripts/train_verifier.py``'s cross-validation, which
        it won against the hand-made rule, grouped by image and leaving each source out); None: the hand-made
        rule alone.
    flat_patch : FlatPatchOptions or None
        With ``evidence``: a candidate the hand-made rule accepts is refused when the body between its lines is
        flat and differs from its surroundings mainly in lightness (:func:`detect.flat_patch.flat_patch`: a
        plank, a shadow); None: not tested.
    edge_pair : EdgePairOptions or None
        With ``evidence``: a candidate the hand-made rule accepts is refused when one of its lines is no edge along
        the visible length (:func:`detect.edge_pair.edge_pair`: the edge of one flat surface beside a parallel
        texture line); None: not tested.
    stop_p : float or None
        With ``verifier``: a confident candidate (``RankOptions.confident_strength``) ends the search only when
        its verifier probability reaches ``stop_p`` too; until then the next candidates and passes are judged and
        the accepted one of the largest rank value wins (tuned on: table2-hard seed 0, detections on the pipe,
        against the CPU time on table2: ``scripts/eval_detection.py --causes``); None: the strength alone ends
        it (strength alone is no sign of the pipe: a plank, a rail, a fin is as strong a body).
    segments : SegmentOptions or None
        With ``evidence``: when no ROI_shape pass found a candidate that ends the search (``stop_p``), pairs of
        long near-parallel edge segments (:func:`detect.roi.segment_pairs`) are judged the same way, as one more
        pass (a pipe split across colour clusters or merged with a neighbour is no K-means region); None
        (default): not used.
    unions : UnionOptions or None
        As ``segments``, with the unions of touching fragments of different clusters of the first
        ``unions.passes`` passes (:func:`detect.roi.cluster_unions`) ahead of the segment pairs (default: on;
        tuned on: table2-hard seed 0 and the tuning split of real-pipes-dev); None: not used.
    body_extent : BodyExtentOptions or None
        After the checks, the lines move to the body's extent across them (:func:`body_extent_lines`) and the
        mask becomes the band between them; None: the refined lines are kept.
    clock : callable
        s, the clock of ``Detection.timings_ms``: ``time.perf_counter`` (wall) or ``time.thread_time`` (this
        thread's CPU time: meaningful with one OpenCV thread on a loaded machine).
    radius : float or None
        m, the known cylinder radius; with ``K`` it enables the mono pose.
    K : (3, 3) float64 or None
        Full-resolution intrinsics.

    Raises
    ------
    ValueError
        ``work_width`` under 32 px, only one of ``radius`` and ``K``, or ``K`` not (3, 3).
    """

    enhance: EnhanceOptions = EnhanceOptions()
    roi: RoiOptions = RoiOptions()
    compute_roi: bool = False
    work_width: int | None = 256
    shape: ShapeOptions = ShapeOptions()
    fallback_shapes: tuple[ShapeOptions, ...] = (CLOSE_UP_SHAPE, CHROMA_SHAPE)
    max_candidates: int = 3
    share_passes: bool = True
    refine: RefineOptions | None = RefineOptions()
    checks: SilhouetteChecks = SilhouetteChecks()
    evidence: EvidenceOptions | None = EvidenceOptions()
    rank: RankOptions = RankOptions()
    verifier: Verifier | None = field(default_factory=load_verifier, repr=False)
    flat_patch: FlatPatchOptions | None = FlatPatchOptions()
    edge_pair: EdgePairOptions | None = EdgePairOptions()
    stop_p: float | None = 0.8
    segments: SegmentOptions | None = None
    unions: UnionOptions | None = UnionOptions()
    body_extent: BodyExtentOptions | None = BodyExtentOptions()
    clock: Callable[[], float] = time.perf_counter
    radius: float | None = None
    K: NDArray[np.float64] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        w = self.work_width
        if w is not None and (not isinstance(w, int | np.integer) or isinstance(w, bool) or w < 32):
            raise ValueError(f"work_width must be an integer >= 32 px or None, got {self.work_width!r}")
        if (self.radius is None) != (self.K is None):
            raise ValueError("the mono pose needs both radius (m) and K (3, 3); give both or neither")
        if self.radius is not None:
            object.__setattr__(self, "radius", check_positive(self.radius, "radius", "m"))
        if self.K is not None:
            object.__setattr__(self, "K", check_K(self.K, "K"))
        if not isinstance(self.max_candidates, int | np.integer) or self.max_candidates < 1:
            raise ValueError(f"max_candidates must be an integer >= 1, got {self.max_candidates!r}")
        if self.stop_p is not None and not 0.0 <= self.stop_p <= 1.0:
            raise ValueError(f"stop_p must be a probability in [0, 1] or None, got {self.stop_p!r}")
        if not callable(self.clock):
            raise ValueError(f"clock must be a callable returning seconds (time.perf_counter), got {self.clock!r}")
        if not isinstance(self.fallback_shapes, tuple):
            raise ValueError(f"fallback_shapes must be a tuple of ShapeOptions, got {self.fallback_shapes!r}")


@dataclass(frozen=True)
class Detection:
    """Result of :func:`detect` (full-resolution pixels unless said otherwise).

    Attributes
    ----------
    present : bool
        The shape-based decision, confirmed by the silhouette checks.
    mask : (H, W) bool or None
        The target region.
    lines : (2, 3) float64 or None
        The silhouette lines, normalised, the target on their positive side.
    bbox : (x, y, w, h) or None
        Box of the mask.
    mono : MonoPose or None
        Camera frame, m (needs ``radius`` and ``K``).
    timings_ms : dict
        ms per stage: "enhance", "roi", "shape", "refine", "mono", "total".
    roi_area, roi_color : (h, w) bool or None
        The ROI masks at the working resolution ``work_size`` (w, h) (None unless ``compute_roi``); their shares
        of the image are resolution-independent (Table I).
    segments : (2, 4) float64 or None
        The line pair's segments ``(x1, y1, x2, y2)`` behind the lines.
    score : float
        The winner's rectangle score.
    quality : dict
        The silhouette checks' values (:func:`detect.silhouette.silhouette_quality`), of the winner or else of
        the first candidate checked; "body_moved" 1.0 when the body extent moved a line; with body evidence
        also "strength", "body_step", "body_support", "one_sided" (:class:`detect.evidence.BodyEvidence`) and, when
        the edge-pair test ran, "edge_balance" (:class:`detect.edge_pair.EdgePair`).
    """

    present: bool
    mask: NDArray[np.bool_] | None
    lines: NDArray[np.float64] | None
    bbox: tuple[int, int, int, int] | None
    mono: MonoPose | None
    timings_ms: dict[str, float]
    roi_area: NDArray[np.bool_] | None = field(default=None, repr=False)
    roi_color: NDArray[np.bool_] | None = field(default=None, repr=False)
    work_size: tuple[int, int] = (0, 0)
    segments: NDArray[np.float64] | None = None
    score: float = 0.0
    quality: dict[str, float] = field(default_factory=dict)

    def extent_points(self) -> NDArray[np.float64] | None:
        """(k, 2) pixels bounding the target along its lines: the segments' end points, else the box's corners;
        None with neither."""
        if self.segments is not None:
            return np.asarray(self.segments, dtype=np.float64).reshape(-1, 2)
        if self.bbox is not None:
            x, y, w, h = self.bbox
            return np.array([[x, y], [x + w, y], [x, y + h], [x + w, y + h]], dtype=np.float64)
        return None


def _to_full_line(line: NDArray, s: float) -> NDArray[np.float64]:
    """Working-resolution line -> full resolution (scale ``s``; pixel centres map as ``u_w + 0.5 = s (u + 0.5)``)."""
    a, b, c = line
    off = 0.5 * s - 0.5
    full = np.array([a * s, b * s, a * off + b * off + c])
    # Not detect.geometry.normalize_line: the working lines are float32 (cv2.fitLine) and this normalises in
    # float32; normalize_line works in float64, which moves a line by ~1e-5 px and, through the refinement's
    # discrete edge search, changes the refined lines of some frames.
    return full / np.hypot(full[0], full[1])


def _span(cand: ShapeCandidate, s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The two full-resolution ends of a candidate's rectangle on its axis (working-resolution scale ``s``)."""
    (cu, cv_), (length, _), ang = cand.rect
    dvec = np.array([np.cos(np.radians(ang)), np.sin(np.radians(ang))])
    c_full = (np.array([cu, cv_]) + 0.5) / s - 0.5
    half = 0.5 * length / s * dvec
    return c_full - half, c_full + half


def _first_accepted(
    image: NDArray[np.uint8], cands: tuple[ShapeCandidate, ...], s: float, opt: DetectOptions
) -> tuple[ShapeCandidate | None, NDArray[np.float64] | None, NDArray[np.float64] | None, dict[str, float]]:
    """The first candidate whose refined full-resolution lines pass the silhouette checks: ``(candidate, lines
    (2, 3), its segments, its checks)``, or ``(None, None, None, the first candidate's checks)``."""
    first: dict[str, float] = {}
    for cand in cands:
        cand_lines = np.stack([_to_full_line(ln, s) for ln in cand.lines])
        if opt.refine is None:
            return cand, cand_lines, cand.segments, {}
        span = _span(cand, s)
        fits = refine_silhouette(image, cand_lines, span, s, opt.refine)
        cand_lines = np.stack([f.line for f in fits])
        q = silhouette_quality(fits, 0.5 * (span[0] + span[1]))
        if passes_checks(q, opt.checks):
            return cand, cand_lines, cand.segments, q
        first = first or q
    return None, None, None, first


@dataclass(frozen=True)
class Candidate:
    """One refined candidate of the body-evidence search (:func:`detect_candidates`; full-resolution pixels).

    Attributes
    ----------
    pass_index : int
        The ROI_shape pass (0: ``shape``, then ``fallback_shapes``).
    order : int
        Its place in that pass's ranking.
    skipped : bool
        From the contour sides the pass skipped (:func:`detect.roi.measure_skipped_sides`).
    region : ShapeCandidate
        The ROI_shape region.
    lines : (2, 3) float64
        The refined silhouette lines.
    span : two (2,) float64
        The ends of its rectangle on its axis.
    quality : dict
        Silhouette checks and body evidence (:class:`Detection` ``quality`` keys), with the verifier's "p" when
        one was used.
    evidence : BodyEvidence
    features : (len(detect.verifier.FEATURES),) float64
        :func:`detect.verifier.candidate_features`.
    hand_accepted : bool
        :func:`detect.evidence.accepts` (the hand-made acceptance), then the flat-patch and edge-pair refusals.
    refused : str
        Which of those refusals turned a candidate :func:`detect.evidence.accepts` took away: "flat patch" or
        "edge pair" ("" when none did).
    """

    pass_index: int
    order: int
    skipped: bool
    region: ShapeCandidate = field(repr=False)
    lines: NDArray[np.float64]
    span: tuple[NDArray[np.float64], NDArray[np.float64]] = field(repr=False)
    quality: dict[str, float]
    evidence: BodyEvidence
    features: NDArray[np.float64] = field(repr=False)
    hand_accepted: bool
    refused: str = ""


def judge_candidate(
    image: NDArray[np.uint8],
    cand: ShapeCandidate,
    s: float,
    area: tuple[int, int, int, int],
    opt: DetectOptions,
    where: tuple[int, int, bool],
) -> Candidate:
    """One ROI_shape region judged as :func:`detect` judges it: its lines refined on the full-resolution image
    (:func:`detect.silhouette.refine_silhouette`), its silhouette checks, body evidence and verifier features.

    Parameters
    ----------
    image : (H, W, 3) uint8
        The full-resolution BGR frame.
    cand : ShapeCandidate
        A region of a working-resolution ROI_shape pass.
    s : float
        Working / full width.
    area : (u0, v0, u1, v1) int
        The frame's valid area in full-resolution px (:func:`valid_area_full`).
    opt : DetectOptions
        Its ``refine`` and ``evidence`` must be set.
    where : (int, int, bool)
        (pass index, order in the pass, from the skipped contour sides).

    Raises
    ------
    ValueError
        ``opt.refine`` or ``opt.evidence`` is None.
    """
    if opt.refine is None or opt.evidence is None:
        raise ValueError("judge_candidate needs DetectOptions.refine and DetectOptions.evidence: give both, not None")
    cand_lines = np.stack([_to_full_line(ln, s) for ln in cand.lines])
    span = _span(cand, s)
    fits = refine_silhouette(image, cand_lines, span, s, opt.refine)
    cand_lines = np.stack([f.line for f in fits])
    q = silhouette_quality(fits, 0.5 * (span[0] + span[1]))
    ev = body_evidence(image, cand_lines, span, area, opt.evidence)
    q |= _evidence_values(ev)
    x = candidate_features(q, cand.score, float(np.linalg.norm(span[1] - span[0])), image.shape[1], where[0], where[2])
    hand = accepts(q, ev, opt.checks, opt.rank)
    refused = ""
    if hand and opt.flat_patch is not None and flat_patch(image, cand_lines, span, opt.flat_patch).is_patch:
        # Refined lines can hold one half of a shaded pipe (or the shaded half and its shadow), which is flat and
        # differs in lightness; the body's extent across them joins the other half, whose shading and colour a
        # plank does not have.
        body = None if opt.body_extent is None else body_extent_lines(image, cand_lines, span, opt.body_extent)
        hand = body is not None and not flat_patch(image, body, span, opt.flat_patch).is_patch
        refused = "" if hand else "flat patch"
    if hand and opt.edge_pair is not None:
        pair = edge_pair(image, cand_lines, span, opt.edge_pair)
        q["edge_balance"] = pair.balance
        hand = not pair.one_step
        refused = "" if hand else "edge pair"
    if opt.verifier is not None:
        q["p"] = float(opt.verifier.probability(x)[0])
    return Candidate(where[0], where[1], where[2], cand, cand_lines, span, q, ev, x, hand, refused)


def candidate_detection(cand: Candidate, s: float, size: tuple[int, int]) -> Detection:
    """The detection a judged candidate would make, before the body extent moves its lines: its refined lines and
    its ROI_shape region upsampled to full resolution and clipped to the band between them, as :func:`detect`
    builds the winner's mask (what the on-target rule reads: the mask's centroid and the lines' axis).

    Parameters
    ----------
    cand : Candidate
        From :func:`detect_candidates`.
    s : float
        Working / full width of the frame it was judged on (``downscale(image, work_width).shape[1] / W``).
    size : (W, H) int
        The frame's full-resolution size, px.
    """
    mask = _full_mask(cand.region.region, cand.region.bbox[:2], s, size, cand.lines)
    return Detection(True, mask, cand.lines, None, None, {})


def _accepted(c: Candidate, opt: DetectOptions) -> tuple[bool, float, bool]:
    """``(accepted, rank value, confident)`` of a candidate by the hand-made rule (:func:`detect.evidence.accepts`;
    ranked by shape score x body strength; ``RankOptions.confident_strength``); with ``opt.verifier`` a candidate
    the rule accepts is also refused when its p is below the verifier's threshold."""
    ok = c.hand_accepted and (opt.verifier is None or c.quality["p"] >= opt.verifier.threshold)
    return ok, c.region.score * c.evidence.strength, c.evidence.strength >= opt.rank.confident_strength


def _shape_pass(
    enhanced: NDArray[np.uint8],
    lab: NDArray[np.uint8],
    shape_opt: ShapeOptions,
    opt: DetectOptions,
    earlier: list[Features],
) -> ShapeResult:
    """One ROI_shape pass; with ``opt.share_passes`` on features that reuse the residual of ``earlier`` (this
    frame's features so far, this pass's appended) when it has the same background window and blur."""
    if not opt.share_passes:
        return roi_shape(enhanced, shape_opt, lab=lab)
    feat = shape_features(enhanced, shape_opt.features, lab, residual=earlier[0] if earlier else None)
    earlier.append(feat)
    return roi_shape(enhanced, shape_opt, lab=lab, features=feat)


def _search(
    image_bgr: NDArray[np.uint8],
    enhanced: NDArray[np.uint8],
    lab: NDArray[np.uint8],
    s: float,
    work: NDArray[np.uint8],
    opt: DetectOptions,
    timings: dict[str, float],
    *,
    exhaustive: bool = False,
) -> tuple[list[tuple[float, Candidate]], dict[str, float], list[Candidate]]:
    """The body-evidence search over the ROI_shape passes (``lab``: ``enhanced`` in CIELAB, shared by every pass;
    ``work`` the working copy, whose valid area is found when the first candidate is judged):
    ``(accepted (rank value, candidate), the first candidate's quality, every candidate judged)``. Per pass its
    ranked regions are judged in order, then -- when none was accepted and the pass skipped contour sides --
    those; a confident candidate (with ``stop_p``: one the verifier is sure of too) ends its pass and the search.
    ``exhaustive``: no early end, and the skipped sides are always judged (training data)."""
    pool: list[tuple[float, Candidate]] = []
    judged: list[Candidate] = []
    first: dict[str, float] = {}
    feats: list[Features] = []
    # A frame without candidates never needs the valid area (share_passes False: found first, as before).
    size = (image_bgr.shape[1], image_bgr.shape[0])
    area: tuple[int, int, int, int] | None = None if opt.share_passes else valid_area_full(work, s, size)
    shapes: list[tuple[ShapeResult, ShapeOptions]] = []  # the passes run, for the cluster unions

    def judge(group: Sequence[ShapeCandidate], where: tuple[int, int, bool]) -> tuple[int, bool]:
        """Judge ``group`` in rank order (``where``: its pass, the first one's rank, skipped sides) into ``pool``
        and ``judged``: (how many were accepted, whether one was confident; a confident one ends the group)."""
        nonlocal area, first
        found, confident = 0, False
        t = opt.clock()
        for j, cand in enumerate(group):
            if area is None:
                area = valid_area_full(work, s, size)
            c = judge_candidate(image_bgr, cand, s, area, opt, (where[0], where[1] + j, where[2]))
            judged.append(c)
            first = first or c.quality
            ok, value, sure = _accepted(c, opt)
            # A strong body is not yet the pipe: a plank, a rail or a fin beside it is one too, and a pass
            # that stops there never judges the pipe ranked after it (table2-hard's frames with a detection
            # off the pipe). The search ends on a candidate the verifier is also sure of.
            sure = sure and (opt.stop_p is None or opt.verifier is None or c.quality["p"] >= opt.stop_p)
            if ok:
                pool.append((value, c))
                found += 1
                confident |= sure
                if sure and not exhaustive:
                    break
        timings["refine"] += (opt.clock() - t) * 1e3
        return found, confident

    for i, shape_opt in enumerate((opt.shape, *opt.fallback_shapes)):
        t = opt.clock()
        shape = _shape_pass(enhanced, lab, shape_opt, opt, feats)
        shapes.append((shape, shape_opt))
        timings["shape"] += (opt.clock() - t) * 1e3
        found = 0
        confident = False
        groups = [(shape.ranked[: opt.max_candidates], False, 0)]
        for group, skipped, offset in groups:
            n_ok, sure = judge(group, (i, offset, skipped))
            found += n_ok
            confident |= sure
            if (
                not skipped
                and (exhaustive or not found)
                and shape.sides_skipped
                and len(shape.ranked) < opt.max_candidates
            ):
                t = opt.clock()
                rest = measure_skipped_sides(shape, shape_opt).ranked[len(shape.ranked) : opt.max_candidates]
                timings["shape"] += (opt.clock() - t) * 1e3
                groups.append((rest, True, len(shape.ranked)))
        if confident and not exhaustive:
            break
    if (opt.segments is not None or opt.unions is not None) and (exhaustive or not confident):
        # One more pass from the region sources beyond single clusters, judged like the others, when the passes
        # found nothing they are sure of (a pipe split across clusters loses to a distractor they did accept).
        # Each pass's unions are judged before the next pass's are built (the order of one group of them all): the
        # search ends on the first sure one without building the rest.
        order = 0
        for shape, shape_opt in shapes[: 0 if opt.unions is None else opt.unions.passes]:
            t = opt.clock()
            pairs = cluster_unions(shape, shape_opt, opt.unions)
            timings["shape"] += (opt.clock() - t) * 1e3
            _, sure = judge(pairs, (len(opt.fallback_shapes) + 1, order, False))
            order += len(pairs)
            if sure and not exhaustive:
                return pool, first, judged
        if opt.segments is not None:
            # The first pass's background residual when it has one (a pipe differs from its local background in
            # lightness or in colour), else the pre-processed CIELAB.
            t = opt.clock()
            res = feats[0] if feats and feats[0].residual is not None else None
            planes, salient = (lab, None) if res is None else (res.residual, res.salient)
            pairs = segment_pairs(planes, opt.segments, salient=salient)
            timings["shape"] += (opt.clock() - t) * 1e3
            judge(pairs, (len(opt.fallback_shapes) + 1, order, False))
    return pool, first, judged


def _evidence_values(ev: BodyEvidence) -> dict[str, float]:
    return {"strength": ev.strength, "body_step": ev.step, "body_support": ev.support, "one_sided": ev.one_sided,
            "texture": ev.texture, "across": ev.across}


def _full_mask(
    crop: NDArray[np.bool_],
    origin: tuple[int, int],
    s: float,
    size: tuple[int, int],
    lines: NDArray[np.float64] | None,
) -> NDArray[np.bool_]:
    """A working-resolution region (bool crop whose top-left pixel is ``origin``) -> full-resolution (H, W)
    bool mask, upsampling only its box and, with ``lines``, clipping it to the band between the refined
    silhouette lines (one pixel of slack). Pixel centres map as ``u_w + 0.5 = s (u + 0.5)``."""
    W, H = size
    out = np.zeros((H, W), bool)
    x0, y0 = origin
    ch, cw = crop.shape
    u0, v0 = max(int(np.floor(x0 / s)), 0), max(int(np.floor(y0 / s)), 0)
    u1, v1 = min(int(np.ceil((x0 + cw) / s)), W), min(int(np.ceil((y0 + ch) / s)), H)
    if u1 <= u0 or v1 <= v0:
        return out
    c8 = crop.view(np.uint8) * np.uint8(255)
    uu = ((np.arange(u0, u1) + 0.5) * s - 0.5 - x0).astype(np.float32)
    vv = ((np.arange(v0, v1) + 0.5) * s - 0.5 - y0).astype(np.float32)
    mx, my = np.meshgrid(uu, vv)
    up = cv2.remap(c8, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 127
    if lines is not None:
        vg, ug = np.arange(v0, v1)[:, None], np.arange(u0, u1)[None, :]  # broadcast: the same sums as a grid
        for ln in lines:
            up &= ln[0] * ug + ln[1] * vg + ln[2] >= -1.0
    out[v0:v1, u0:u1] = up
    return out


def downscale(image: NDArray[np.uint8], width: int | None) -> NDArray[np.uint8]:
    """The working-resolution copy of a (H, W[, 3]) uint8 image: ``width`` px wide, aspect kept (at least 8 px
    high), by pixel-area averaging (one ``INTER_AREA`` resize: the ROI_shape thresholds are tuned on this
    image); the image itself when ``width`` is None or not smaller than W.
    """
    H, W = image.shape[:2]
    if width is None or width >= W:
        return image
    return cv2.resize(image, (width, max(int(round(H * width / W)), 8)), interpolation=cv2.INTER_AREA)


def valid_area_full(work: NDArray[np.uint8], s: float, size: tuple[int, int]) -> tuple[int, int, int, int]:
    """The picture's extent (letterbox / pillarbox bars cut, :func:`detect.evidence.valid_area`), found on the
    working copy (scale ``s``), in full-resolution px ``(u0, v0, u1, v1)`` of an image of ``size`` (W, H)."""
    W, H = size
    wa = valid_area(work)
    lo = np.ceil((np.array(wa[:2]) + 0.5) / s - 0.5).astype(int)  # first working pixel inside
    hi = np.floor((np.array(wa[2:]) - 0.5) / s + 0.5).astype(int)  # one past the last
    return int(lo[0]), int(lo[1]), min(int(hi[0]), W), min(int(hi[1]), H)


def detect_candidates(
    image_bgr: NDArray[np.uint8], options: DetectOptions | None = None, *, exhaustive: bool = True
) -> list[Candidate]:
    """Every candidate the body-evidence search of :func:`detect` can judge on one frame, each judged: all
    ROI_shape passes, ``max_candidates`` regions each and the skipped contour sides, with no early end (the
    training data of ``scripts/train_verifier.py``; :func:`detect` judges a prefix of these). ``exhaustive``
    False: the candidates :func:`detect`'s own search judges, in its order.

    Raises
    ------
    ValueError
        As :func:`detect`, and when ``options`` has no ``evidence`` or no ``refine`` (no body-evidence search).
    """
    opt = options or DetectOptions()
    if opt.evidence is None or opt.refine is None:
        raise ValueError("detect_candidates needs DetectOptions with evidence and refine (the body-evidence search)")
    image_bgr = check_bgr(image_bgr)
    H, W = image_bgr.shape[:2]
    work = downscale(image_bgr, opt.work_width)
    s = work.shape[1] / W
    timings = {"shape": 0.0, "refine": 0.0}
    enhanced = enhance(work, opt.enhance)
    lab = cv2.cvtColor(enhanced, cv2.COLOR_BGR2LAB)
    _, _, judged = _search(image_bgr, enhanced, lab, s, work, opt, timings, exhaustive=exhaustive)
    return judged


def detect(image_bgr: NDArray[np.uint8], options: DetectOptions | None = None) -> Detection:
    """Detect a cylindrical target in one frame (module doc for the conventions).

    Steps: :func:`downscale`, :func:`detect.enhance.enhance`, optionally ROI_area / ROI_color, then per
    ROI_shape pass (``shape``, then ``fallback_shapes`` while nothing is accepted -- with ``evidence``: while no
    clear body is found) the ranked regions through :func:`detect.silhouette.refine_silhouette`, the silhouette
    checks and, with ``evidence``, the body between the lines inside the frame's valid area
    (:func:`detect.evidence.valid_area`, :func:`detect.evidence.body_evidence`, :func:`detect.evidence.accepts`;
    when every Hough-confirmed region fails, the contour sides the pass skipped,
    :func:`detect.roi.measure_skipped_sides`); the accepted region (the first one, or with ``evidence`` the one of
    largest shape score x body strength over the passes run) with its mask and lines, moved to the body's extent
    (:func:`detect.body_extent.body_extent_lines`); and, with ``radius`` and ``K``, the mono pose
    (:func:`detect.geometry.mono_pose`, Eq. (1)-(2)).

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8
        BGR frame, any size.
    options : DetectOptions

    Returns
    -------
    Detection

    Raises
    ------
    ValueError
        An empty, non-uint8, grayscale or non-finite image.
    """
    opt = options or DetectOptions()
    clock = opt.clock
    t_start = clock()
    image_bgr = check_bgr(image_bgr)
    H, W = image_bgr.shape[:2]
    timings: dict[str, float] = {}

    t = clock()
    work = downscale(image_bgr, opt.work_width)
    s = work.shape[1] / W
    enhanced = enhance(work, opt.enhance)
    lab = cv2.cvtColor(enhanced, cv2.COLOR_BGR2LAB)  # the residual features' input, shared by every pass
    timings["enhance"] = (clock() - t) * 1e3

    t = clock()
    area = color = None
    if opt.compute_roi:
        roi = opt.roi
        area = roi_area(quantize_hue(enhanced, roi.hue_levels), roi.hue_levels, roi.max_fraction, roi.min_pixels)
        color = roi_color(enhanced, roi.target_colors_bgr, roi.color_threshold)
    timings["roi"] = (clock() - t) * 1e3

    mask = lines = bbox = segments = None
    quality: dict[str, float] = {}
    chosen = None
    timings["shape"] = timings["refine"] = 0.0
    by_evidence = opt.evidence is not None and opt.refine is not None
    if by_evidence:
        pool, quality, _ = _search(image_bgr, enhanced, lab, s, work, opt, timings)
        if pool:
            best = max(pool, key=lambda f: f[0])[1]
            chosen, lines, quality, segments = best.region, best.lines, dict(best.quality), best.region.segments
    feats: list[Features] = []
    for shape_opt in () if by_evidence else (opt.shape, *opt.fallback_shapes):
        t = clock()
        shape = _shape_pass(enhanced, lab, shape_opt, opt, feats)
        timings["shape"] += (clock() - t) * 1e3
        t = clock()
        # The shape test ranks the regions; the full-resolution silhouette checks pick the first real one.
        chosen, lines, segments, q = _first_accepted(image_bgr, shape.ranked[: opt.max_candidates], s, opt)
        timings["refine"] += (clock() - t) * 1e3
        if chosen is None and shape.sides_skipped and len(shape.ranked) < opt.max_candidates:
            # Every Hough-confirmed region failed the silhouette checks: the contour sides of the others, which
            # rank after them, get the remaining tries.
            quality = quality or q
            t = clock()
            rest = measure_skipped_sides(shape, shape_opt).ranked[len(shape.ranked) : opt.max_candidates]
            timings["shape"] += (clock() - t) * 1e3
            t = clock()
            chosen, lines, segments, q = _first_accepted(image_bgr, rest, s, opt)
            timings["refine"] += (clock() - t) * 1e3
        quality = q if chosen is not None else (quality or q)
        if chosen is not None:
            break
    t = clock()
    if chosen is not None:
        refined = opt.refine is not None
        mask = _full_mask(chosen.region, chosen.bbox[:2], s, (W, H), lines if refined else None)
        if refined and opt.body_extent is not None and mask.any():
            body = body_extent_lines(image_bgr, lines, _span(chosen, s), opt.body_extent)
            quality["body_moved"] = 0.0 if body is None else 1.0
            if body is not None:
                lines = body
                mask = band_mask(lines, mask)
        if mask.any():
            x, y, bw, bh = cv2.boundingRect(mask.view(np.uint8))
            bbox = (int(x), int(y), int(bw), int(bh))
    timings["refine"] += (clock() - t) * 1e3

    t = clock()
    pose = None
    if lines is not None and opt.radius is not None and opt.K is not None:
        (cu, cv_), _, _ = chosen.rect
        interior = (np.array([cu, cv_]) + 0.5) / s - 0.5
        try:
            pose = mono_pose(lines, opt.K, opt.radius, interior_uv=interior)
        except ValueError:
            pose = None  # degenerate geometry for this frame: report the detection without a pose
    timings["mono"] = (clock() - t) * 1e3
    timings["total"] = (clock() - t_start) * 1e3
    return Detection(
        present=bool(lines is not None),
        mask=mask,
        lines=lines,
        bbox=bbox,
        mono=pose,
        timings_ms=timings,
        roi_area=area,
        roi_color=color,
        work_size=(work.shape[1], work.shape[0]),
        segments=None if segments is None else (segments + 0.5) / s - 0.5,
        score=float(chosen.score) if chosen is not None else 0.0,
        quality=quality,
    )


def draw_detection(image_bgr: NDArray[np.uint8], det: Detection, *, label: str | None = None) -> NDArray[np.uint8]:
    """Overlay a :class:`Detection` on a copy of a (H, W, 3) uint8 BGR image: mask tint, the two lines,
    bounding box, and a text line (present/absent, distance when a mono pose exists)."""
    out = check_bgr(image_bgr).copy()
    H, W = out.shape[:2]
    if det.mask is not None and det.mask.shape == (H, W):
        tint = out.copy()
        tint[det.mask] = (0, 255, 0)
        out = cv2.addWeighted(out, 0.6, tint, 0.4, 0)
    if det.lines is not None:
        for ln in det.lines:
            _draw_line(out, ln, (0, 0, 255))
    if det.bbox is not None:
        x, y, w, h = det.bbox
        cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), (255, 255, 0), 1)
    text = label or ("present" if det.present else "absent")
    if det.mono is not None:
        text += f"  d={det.mono.distance * 1e3:.0f} mm"
    cv2.putText(out, text, (5, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (5, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _draw_line(img: NDArray[np.uint8], line: ArrayLike, color: tuple[int, int, int]) -> None:
    a, b, c = np.asarray(line, dtype=np.float64)
    H, W = img.shape[:2]
    pts = []
    for u in (0.0, W - 1.0):
        if abs(b) > 1e-9:
            pts.append((u, -(a * u + c) / b))
    for v in (0.0, H - 1.0):
        if abs(a) > 1e-9:
            pts.append((-(b * v + c) / a, v))
    pts = [p for p in pts if -1 <= p[0] <= W and -1 <= p[1] <= H]
    if len(pts) >= 2:
        p, q = pts[0], pts[-1]
        cv2.line(img, (int(round(p[0])), int(round(p[1]))), (int(round(q[0])), int(round(q[1]))), color, 1, cv2.LINE_AA)

