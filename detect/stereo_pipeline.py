"""The stereo path: ROI from the mono stage -> ROI-limited cloud -> cylinder fit -> ``T_stereo_cylinder``.

Oleari et al. (MARIS), Sec. "Stereo pose estimation": the mono detector's region of interest limits block
matching and reprojection to the target; the cylinder is fitted to that cloud (RANSAC, PSO or DE, Eqs. 3-5 in
:mod:`detect.cylinder`) and the mono pose (from the two silhouette lines and the known radius) is kept as an
independent check. Both estimates are reported.

Where the paper's stereo fails (little texture under water, a thin pipe far away) the contours still show: the right
view's contours are found (with a known radius first by a search along the left target's epipolar band,
:mod:`detect.epipolar_search`, kept when the four lines are one cylinder and the cloud does not contradict them;
else by the mono stage on the rectified right image), and the two views' contour lines give the axis and radius by
silhouette stereo (:mod:`detect.silhouette_stereo`, no texture needed). The cloud fit, the silhouettes (or the mono
pose, when the right view has no contours) are fused by their covariances (:mod:`detect.fusion`) into
``StereoDetection.fused``, whose ``reliable`` flag says whether the predicted errors meet the Fig. 7 criteria and
whose ``conflicts`` name a cloud fit that disagrees with the silhouettes. The silhouettes' weakest coordinate, their
depth, is also measured on the cloud (:func:`detect.fusion.cloud_depth`) before the fusion. With
``StereoOptions.pairing`` the target is chosen by both views (:mod:`detect.stereo_pairing`) instead of by the left
image's mono stage.

Frames: ``stereo`` = the left camera (raw, unrectified), where ``T_stereo_cylinder`` lives; ``rect`` = the
rectified left camera (``p_rect = R1 p_stereo``), where the mono stage runs. ``T_stereo_cylinder``: origin on the
axis at the middle of the visible part, z along the axis (see :func:`detect.cylinder.cylinder_pose`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from detect.body_extent import body_extent_lines
from detect.cylinder import (
    CylinderCriterion,
    CylinderFit,
    DEOptions,
    PSOOptions,
    RansacOptions,
    cylinder_pose,
    fit_cylinder,
)
from detect.enhance import EnhanceOptions, enhance
from detect.epipolar_search import BandSearchOptions, search_pair
from detect.fusion import (
    AxisEstimate,
    FusedAxis,
    FusionOptions,
    cloud_depth,
    cloud_fit_covariance,
    fuse_axes,
    refuted_depth,
    transform_estimate,
)
from detect.geometry import CylinderAxis, MonoPose
from detect.pipeline import Detection, DetectOptions, detect
from detect.silhouette import RefineOptions, passes_checks, refine_silhouette, silhouette_quality
from detect.silhouette_stereo import (
    OutlierLineOptions,
    SilhouetteStereo,
    SilhouetteStereoOptions,
    SilhouetteView,
    silhouette_stereo,
    without_outlier_line,
)
from detect.stereo import (
    MatcherOptions,
    OrganizedCloud,
    compute_disparity,
    normals_defined,
    organized_normals,
    rectify_pair,
    reproject_roi,
)
from detect.stereo_pairing import (
    PairingOptions,
    band_polygon_mask,
    match_lines,
    pair_candidates,
    view_candidates,
)

__all__ = [
    "CloudOptions",
    "CrossCheckOptions",
    "StereoDetection",
    "StereoOptions",
    "detect_stereo",
    "matcher_for_depth_range",
    "roi_cloud",
]


@dataclass(frozen=True)
class CloudOptions:
    """The ROI-limited cloud with normals that the cylinder is fitted to (:func:`roi_cloud`).

    ``matcher``: None = StereoBM with ``block_size``; given: its settings (e.g. SGBM); either way with a
    disparity range covering ``depth_range``. A small
    block biases the radius less on curved surfaces. ``use_mask``: keep only points inside the target mask,
    eroded by ``mask_erode`` (block matching fattens the foreground by up to half a block beyond the
    silhouette; those points sit off the surface and bias the radius). ``normal_step`` and
    ``normal_smoothing``: :func:`detect.stereo.organized_normals`. ``enhance``: match the pre-processed pair
    (:func:`detect.enhance.enhance`, the paper's contrast mask and CLAHE) instead of the raw one; None: raw.
    ``disparity_bias_px``: the fit's covariance for the fusion (:func:`detect.fusion.fuse_axes`).
    """

    depth_range: tuple[float, float] = (0.5, 2.5)  # m (near, far); the stereo-air scenes' depths
    block_size: int = 9  # px, StereoBM block; tuned on: stereo-air (radius bias)
    matcher: MatcherOptions | None = None  # None: BM with block_size; the range always from depth_range
    roi_margin: int = 16  # px added around the ROI; tuned on: stereo-air
    use_mask: bool = True  # keep only the points inside the target mask
    mask_erode: int = 5  # px; tuned on: stereo-air
    normal_step: int = 3  # px; tuned on: stereo-air
    normal_smoothing: int = 4  # px; tuned on: stereo-air
    max_points: int = 20000  # random subsample of the cloud for the fit; tuned on: stereo-air (time)
    enhance: EnhanceOptions | None = None
    # px, 1 sigma of a systematic disparity error of the matched surface (block fattening, sub-pixel locking),
    # in the fusion a position error of Z^2 / (f B) times it; tuned on: the lab cell and the cell in air
    # (cloud-fit axis offsets from the truth: medians 10 and 5 mm).
    disparity_bias_px: float = 0.3


@dataclass(frozen=True)
class CrossCheckOptions:
    """When the stereo fit and the mono pose agree (both in the stereo frame)."""

    max_axis_disagreement_deg: float = 10.0  # deg between the axes; tuned on: stereo-air
    max_offset_m: float = 0.05  # m, stereo axis point from the mono axis line; tuned on: stereo-air


@dataclass(frozen=True)
class StereoOptions:
    """Settings of :func:`detect_stereo` (and of the cloud/fit stage of :func:`detect.evaluation.pose.evaluate_stereo`).

    Attributes
    ----------
    detect : DetectOptions or None
        The mono stage (its ``K`` and ``radius`` are filled in from the rectification and ``radius``); None:
        its defaults.
    radius : float or None
        Known cylinder radius, m: enables the mono pose and bounds the fit to ``(1 -+ radius_tolerance) r``
        (replacing ``criterion.radius_range``).
    radius_tolerance : float
        Relative; tuned on: the lab cell (pipes of known radius).
    cloud : CloudOptions
    method : {"ransac", "pso", "de"}
    criterion : CylinderCriterion
        The fit's inlier test and, without a known radius, its radius range (m).
    fit : RansacOptions, PSOOptions, DEOptions or None
        The method's options; None: its defaults.
    init_from_mono : bool
        Start PSO/DE from the mono pose (needs ``radius``).
    give_up_fit : bool
        The RANSAC fit stops once a hypothesis holding ``criterion.min_fitness`` of the points would have been
        drawn and none was (:class:`detect.cylinder.RansacOptions` ``give_up_below``, unless ``fit`` sets it):
        such a fit is unreliable whatever it finds. Under water, where the cloud holds 1-3 % of inliers, the
        full search runs 4000-10000 hypotheses (16-36 ms) for an unreliable fit. Built and off: the unreliable
        fit's model still tells (:func:`detect.fusion.refuted_depth` asks it whether the cloud's depth holds, the
        pair search starts on its conflicts), and the stopped search's model tells less
        (``bench_pose.py --against give-up``).
    seed : int or None
        Seeds the subsample and the fit.
    check : CrossCheckOptions
    clock : callable
        s, the clock of ``StereoDetection.timings_ms`` (and of the mono stage's): ``time.perf_counter`` (wall) or
        ``time.thread_time`` (this thread's CPU time: meaningful with one OpenCV thread on a loaded machine).
    silhouette : SilhouetteStereoOptions or None
        Silhouette stereo from both views' contour lines; None: off (no ``silhouette``, and ``fused`` from the
        cloud fit alone).
    detect_right : bool
        Find the right contours with the mono stage on the right image (checked against the left ones, and
        replaced by the moved left ones when they do not match); False: with a known radius, move the left
        contours by the disparity of the left mono pose and refine them on the right image (no second mono
        stage: a few ms instead of a full detection).
    band_search : BandSearchOptions or None
        With a known radius, the right contours first searched along the left target's epipolar band over the
        disparities of ``cloud.depth_range`` (:func:`detect.epipolar_search.search_pair`: the right image's
        own strongest pair of edges of the left pair's shape, each with its own contrast), refined and checked
        on the right image as the mono stage does, and kept when the four lines are one cylinder (chi^2 per dof
        within ``band_search.max_chi2_per_dof``) and the cloud does not contradict the estimate (a conflict of an
        unreliable one); else the right view's mono stage (``detect_right``). None (default): the mono stage
        always. Built and off: on 60 pairs of the cell (tuning seed 0) it cost turbid water 5 successes (53 -> 48;
        a band pair whose four lines pass as one cylinder can still be 5-9 deg off) for one in coastal water
        (54 -> 55), and saved 14-19 % of a frame's CPU in air and on the lab pair while costing 14 % in coastal
        water, where its lines fail the one-cylinder test after their refinement.
    radius_sigma : float
        m, 1 sigma of the known ``radius`` as a prior of the silhouette stereo: a pipe of known nominal
        diameter.
    max_silhouette_chi2 : float
        Silhouettes whose chi^2 per degree of freedom exceeds this are not trusted (a view found another
        edge): a loose gate, ~7 sigma per residual (set, not tuned; the covariance is already scaled up by
        chi^2 / dof).
    outlier_line : OutlierLineOptions or None
        Refuse the one contour line of the two views that the other three contradict (a cast shadow's edge
        or a shading terminator in one view: :func:`detect.silhouette_stereo.without_outlier_line`); None: off.
    lazy_fit : bool
        Skip the cloud's cylinder fit when both views' silhouettes, with the cloud's depth
        (``cloud_depth``), are reliable on their own: the fit would only be checked against them. The result
        then says so (``fit`` None, ``fit_skipped`` True; ``present``, ``axis`` and ``T_stereo_cylinder`` are
        the fused estimate's). False: always fit (the paper's path).
    lazy_fit_trusted : bool
        With ``lazy_fit``, skip the fit also when those silhouettes are trusted (their own checks passed, the
        cloud's depth agrees, no conflict) but not reliable (too uncertain): the result then has ``present``
        False, ``fit_skipped`` True and the unreliable fused estimate, so no reliable cloud fit can stand in
        for it (``approach.perception`` uses one). Built and off: on the cell it saves the fit where it costs
        most (under water) but the fit is what makes several of those estimates reliable, and on the
        independent seed it cost a success in air and in coastal water (``bench_pose.py --against trusted``).
    fusion : FusionOptions
    cloud_depth : bool
        The silhouettes' depth also measured on the ROI cloud (:func:`detect.fusion.cloud_depth`: their axis
        slid along the line of sight to the matched surface, combined by the variances, with the known radius):
        with a baseline of a few degrees the silhouettes' depth comes mostly from the apparent width, which a
        contour a pixel off moves by centimetres, where the cloud's surface depth needs no contour. An update
        that disagrees beyond ``max_depth_chi2`` leaves the silhouettes untrusted (at the depth
        :func:`detect.fusion.refuted_depth` keeps). False: the silhouettes as they are.
    max_depth_chi2 : float
        Squared Mahalanobis distance (1 dof) of the cloud's depth from the silhouettes': chi^2(1) at 99.9 %.
    pairing : PairingOptions or None
        Choose the target by both views (:mod:`detect.stereo_pairing`, needs ``radius``): the first few
        candidates of every ROI_shape pass in each image, the left/right pair whose four contour lines agree
        on one cylinder of the known radius gives the silhouettes and the ROI; by default only when the mono
        stage's path gives no two-view fused estimate, or an unreliable one that the cloud contradicts or
        whose lines fail the pair test (``PairingOptions.fallback``, ``PairingOptions.two_view_fallback``).
        None: off (the mono stage's single detection per view).
    """

    detect: DetectOptions | None = None
    radius: float | None = None  # m
    radius_tolerance: float = 0.3  # fraction of radius
    silhouette: SilhouetteStereoOptions | None = SilhouetteStereoOptions()
    detect_right: bool = True
    band_search: BandSearchOptions | None = None
    radius_sigma: float = 0.001  # m
    max_silhouette_chi2: float = 50.0  # per dof
    outlier_line: OutlierLineOptions | None = OutlierLineOptions()
    lazy_fit: bool = True  # tuned on: the cell in air, water and the lab pair, seeds 0 and 5 (same outcomes)
    lazy_fit_trusted: bool = False  # built and off: see the attribute's entry
    fusion: FusionOptions = FusionOptions()
    cloud_depth: bool = True
    max_depth_chi2: float = 10.8
    pairing: PairingOptions | None = PairingOptions()
    cloud: CloudOptions = CloudOptions()
    method: str = "ransac"
    # Radii of 1-25 cm: the pipes of the stereo-air scenes with a margin.
    criterion: CylinderCriterion = CylinderCriterion(radius_range=(0.01, 0.25))
    fit: RansacOptions | PSOOptions | DEOptions | None = None
    init_from_mono: bool = False
    give_up_fit: bool = False  # built and off: see the attribute's entry
    seed: int | None = 0
    check: CrossCheckOptions = CrossCheckOptions()
    clock: Callable[[], float] = time.perf_counter


@dataclass(frozen=True)
class StereoDetection:
    """Result of :func:`detect_stereo`: the stereo fit, its pose and the mono cross-check, with timings (ms).

    Attributes
    ----------
    present : bool
        A reliable estimate of the target exists: the cloud fit's (the paper's path), or, when the fit was
        skipped (``fit_skipped``), the fused silhouettes'.
    message : str
    fit : CylinderFit or None
        None when no fit ran (no ROI, too few points, or skipped: ``fit_skipped``).
    axis : CylinderAxis or None
        The fitted cylinder, frame "stereo" (None without a model); with ``fit_skipped`` the fused estimate's.
    T_stereo_cylinder : (4, 4) float64 or None
        From :func:`detect.cylinder.cylinder_pose` of ``axis``.
    fit_skipped : bool
        The cloud fit did not run because both views' silhouettes with the cloud's depth were reliable
        (``StereoOptions.lazy_fit``).
    paired : bool
        The target was chosen by both views (the pair search, ``StereoOptions.pairing``), not by the left image's
        mono stage (whose detection ``mono`` then is not the estimate's).
    roi : (x, y, w, h) or None
        Rectified left pixels matched (the ROI with its margin).
    mono : Detection or None
        The mono stage's detection (None when the caller gave the ROI).
    mono_axis : CylinderAxis or None
        The mono pose in the stereo frame (None without a known radius or a mono pose).
    axis_disagreement_deg, axis_offset_m : float
        Stereo (``axis``: the fit's, or the fused estimate's with ``fit_skipped``) vs mono: the angle between the
        axes (deg); the distance of the stereo axis point from the mono axis line (m). NaN without both.
    consistent : bool
        Both within ``options.check`` (False when there is nothing to compare).
    cloud, points, normals
        The organized ROI cloud and the (N, 3) points (m) and unit normals given to the fit; ``normals`` None
        when no fit ran (the fit skipped, ``fit_skipped``, or too few points): only the fit needs them.
    silhouette : SilhouetteStereo or None
        Silhouette stereo in the stereo frame (its covariance in the chart of its axis there); with one view
        (the right image without contours) and a known radius it is the mono pose with its covariance.
    right : Detection or None
        The mono stage on the rectified right image (None when it did not run: the band search found the right
        contours, ``StereoOptions.band_search``).
    fused : FusedAxis or None
        The cloud fit and the silhouettes fused by covariance (stereo frame); None when neither exists.
    timings_ms : dict
        "rectify", "mono", "band_search", "mono_right", "silhouette" (with the left view's lines and the move to
        the stereo frame), "candidates", "pairing", "bm", "reproject", "normals", "select" (the points kept for
        the fit), "subsample" (with the mono pose in the stereo frame), "fit", "fusion", "total" (those that ran).
    """

    present: bool
    message: str
    fit: CylinderFit | None = None
    axis: CylinderAxis | None = None
    T_stereo_cylinder: NDArray[np.float64] | None = None
    fit_skipped: bool = False
    roi: tuple[int, int, int, int] | None = None
    mono: Detection | None = field(default=None, repr=False)
    mono_axis: CylinderAxis | None = None
    axis_disagreement_deg: float = math.nan
    axis_offset_m: float = math.nan
    consistent: bool = False
    cloud: OrganizedCloud | None = field(default=None, repr=False)
    points: NDArray[np.float64] | None = field(default=None, repr=False)
    normals: NDArray[np.float64] | None = field(default=None, repr=False)
    silhouette: SilhouetteStereo | None = None
    right: Detection | None = field(default=None, repr=False)
    fused: FusedAxis | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    paired: bool = False


def matcher_for_depth_range(
    P2: NDArray, depth_range: tuple[float, float], block_size: int = 15, template: MatcherOptions | None = None
) -> MatcherOptions:
    """Matcher options whose disparity range covers ``depth_range`` (m): ``d = f B / Z`` with ``f B = -P2[0, 3]``.

    ``template``: the other settings (None: StereoBM with ``block_size``).

    Raises
    ------
    ValueError
        ``depth_range`` not ``0 < near < far``, or ``P2`` not of a horizontal pair with the right camera at +x.
    """
    z0, z1 = depth_range
    if not 0 < z0 < z1:
        raise ValueError(f"depth_range must be (near, far) with 0 < near < far (m), got {depth_range}")
    fB = -float(P2[0, 3])
    if fB <= 0:
        raise ValueError("P2[0, 3] must be -f*B < 0 (a horizontal rectified pair with the right camera at +x)")
    d_min = max(int(math.floor(fB / z1)) - 1, 0)
    d_max = int(math.ceil(fB / z0)) + 1
    num = max(16, int(math.ceil((d_max - d_min) / 16.0)) * 16)
    if template is not None:
        return replace(template, num_disparities=num, min_disparity=d_min)
    return MatcherOptions(num_disparities=num, min_disparity=d_min, block_size=block_size)


def roi_cloud(
    left_rect: NDArray,
    right_rect: NDArray,
    rectification,
    roi: tuple[int, int, int, int] | None,
    options: CloudOptions | None = None,
    mask: NDArray[np.bool_] | None = None,
    *,
    clock: Callable[[], float] = time.perf_counter,
) -> tuple[NDArray, NDArray, OrganizedCloud, dict[str, float]]:
    """ROI-limited cloud with normals in the stereo frame.

    Parameters
    ----------
    left_rect, right_rect : (H, W) or (H, W, 3) uint8
        The rectified pair.
    rectification : calib.camera.Rectification
    roi : (x, y, w, h) or None
        Rectified left pixels; None: the whole frame.
    options : CloudOptions or None
    mask : (H, W) bool or None
        The target in rectified left pixels.
    clock : callable
        s, the clock of the timings (as ``StereoOptions.clock``).

    Returns
    -------
    points (N, 3) m, normals (N, 3) unit (the valid, masked ones with a normal, in row order), the organized
    cloud and the timings (ms) of "bm", "reproject", "normals", "select" (and "enhance").
    """
    opt = options or CloudOptions()
    P, idx, cloud, t = _roi_points(left_rect, right_rect, rectification, roi, opt, mask, clock)
    t0 = clock()
    P, N = _with_normals(P, idx, cloud, opt)
    t["normals"] = 1e3 * (clock() - t0)
    return P, N, cloud, t


def _roi_points(
    left_rect: NDArray,
    right_rect: NDArray,
    rectification,
    roi: tuple[int, int, int, int] | None,
    opt: CloudOptions,
    mask: NDArray[np.bool_] | None,
    clock: Callable[[], float],
) -> tuple[NDArray, NDArray[np.intp], OrganizedCloud, dict[str, float]]:
    """:func:`roi_cloud` without the normals: the points (N, 3) m where a normal is defined
    (:func:`detect.stereo.normals_defined`: a superset of those with a finite one, by the few whose
    differences vanish), their flat indices into the organized cloud, the cloud and the timings ("bm",
    "reproject", "select", and "enhance"). The normals cost a pass over the ROI that only the cloud fit needs."""
    matcher = matcher_for_depth_range(rectification.P2, opt.depth_range, opt.block_size, opt.matcher)
    t: dict[str, float] = {}
    if opt.enhance is not None:
        t0 = clock()
        left_rect, right_rect = enhance(left_rect, opt.enhance), enhance(right_rect, opt.enhance)
        t["enhance"] = 1e3 * (clock() - t0)
    disp = compute_disparity(left_rect, right_rect, matcher, roi, clock=clock)
    t["bm"] = disp.ms
    cloud = reproject_roi(disp, rectification.Q, R1=rectification.R1, max_depth=opt.depth_range[1] * 1.5,
                         clock=clock)
    t["reproject"] = cloud.timings_ms["reproject"]
    t0 = clock()
    keep = normals_defined(cloud.valid(), step=opt.normal_step, smoothing=opt.normal_smoothing)
    if mask is not None and opt.use_mask:
        x, y = cloud.origin
        h, w = keep.shape
        m = mask[y : y + h, x : x + w]
        if opt.mask_erode > 0:
            k = 2 * opt.mask_erode + 1
            m = cv2.erode(m.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
        keep &= m
    idx = np.flatnonzero(keep)
    # By np.take on the flat cloud: the same points, a tenth of boolean indexing's time.
    P = np.take(cloud.points.reshape(-1, 3), idx, axis=0)
    t["select"] = 1e3 * (clock() - t0)
    return P, idx, cloud, t


def _with_normals(
    P: NDArray, idx: NDArray[np.intp], cloud: OrganizedCloud, opt: CloudOptions
) -> tuple[NDArray, NDArray]:
    """The points ``P`` (N, 3) at the flat indices ``idx`` of ``cloud`` with their normals
    (:func:`detect.stereo.organized_normals` of the organized cloud), those whose normal is not finite left out."""
    N = organized_normals(cloud.points, step=opt.normal_step, smoothing=opt.normal_smoothing)
    N = np.take(N.reshape(-1, 3), idx, axis=0)
    ok = np.isfinite(N[:, 0]) & np.isfinite(N[:, 1]) & np.isfinite(N[:, 2])
    if ok.all():
        return P, N
    return np.compress(ok, P, axis=0), np.compress(ok, N, axis=0)


def _mono_in_stereo(mono: MonoPose | None, R1: NDArray) -> CylinderAxis | None:
    """The mono pose (rectified left camera) in the stereo frame: ``p_stereo = R1^T p_rect``."""
    if mono is None:
        return None
    T_stereo_rect = np.eye(4)
    T_stereo_rect[:3, :3] = np.asarray(R1, dtype=np.float64).T
    return mono.axis.transformed(T_stereo_rect, "stereo")


def _contour_view(det: Detection | None, K: NDArray, T_cam_ref: NDArray, groups: int) -> SilhouetteView | None:
    """The detection's two contour lines as a :class:`SilhouetteView` (None without both lines).

    Each line's extent: its segments' end points projected onto it; its edge-point spread: the silhouette
    checks' ``rms_px`` (0.5 px when unrefined) over ``groups x support`` points.
    """
    if det is None or not det.present or det.lines is None:
        return None
    L = np.asarray(det.lines, dtype=np.float64)
    pts = det.extent_points()
    if pts is None:
        return None
    ends = []
    for ln in L:
        d = np.array([-ln[1], ln[0]])
        foot = -ln[2] * ln[:2]  # the line's point nearest the origin
        t = pts @ d
        if t.max() - t.min() < 2.0:
            return None
        ends.append([foot + t.min() * d, foot + t.max() * d])
    q = det.quality
    sigma = float(q.get("rms_px", math.nan))
    if not (np.isfinite(sigma) and sigma > 0):
        sigma = 0.5
    n = max(3.0, groups * float(q.get("support", 1.0)))
    return SilhouetteView(L, K, T_cam_ref, np.array(ends), [sigma, sigma], [n, n])


def _pair_mismatch(left: SilhouetteView, right: SilhouetteView, d_range: tuple[float, float]) -> str | None:
    """Why the right view's contours are not the left's target (None when they plausibly are): their lines
    differ by more than 10 deg, or their disparity at the left contours' middle row is outside ``d_range`` (px)."""
    sim = left.lines[:, :2] @ right.lines[:, :2].T
    order = (0, 1) if sim[0, 0] + sim[1, 1] >= sim[0, 1] + sim[1, 0] else (1, 0)
    worst = min(sim[0, order[0]], sim[1, order[1]])
    if worst < math.cos(math.radians(10.0)):
        return f"right contours {math.degrees(math.acos(min(1.0, worst))):.0f} deg off the left ones"
    v = float(left.ends[..., 1].mean())
    disp = []
    for j in range(2):
        ll, lr = left.lines[j], right.lines[order[j]]
        if abs(ll[0]) < 0.05 or abs(lr[0]) < 0.05:  # near-horizontal contours: disparity unmeasurable here
            return None
        disp.append(-(ll[1] * v + ll[2]) / ll[0] + (lr[1] * v + lr[2]) / lr[0])
    d = float(np.mean(disp))
    if not d_range[0] - 8.0 <= d <= d_range[1] + 8.0:
        return f"right contours at disparity {d:.0f} px, outside {d_range[0]:.0f}-{d_range[1]:.0f} px"
    return None


def _transfer_view(
    src: SilhouetteView, image: NDArray, shift_px: float, K: NDArray, T_cam_ref: NDArray, dopt: DetectOptions
) -> SilhouetteView | None:
    """The source view's contours moved ``shift_px`` along ``u`` (minus the disparity: left to right) and
    refined on the other image (:func:`detect.silhouette.refine_silhouette`, then the body extent as the mono
    stage does, :func:`detect.body_extent.body_extent_lines`); None when the refined lines fail the mono stage's
    silhouette checks. The rectified pair shares its rows, so a contour moves along ``u``;
    its depth change along the pipe is left to the refinement's search window."""
    lines = src.lines.copy()
    lines[:, 2] -= lines[:, 0] * shift_px  # a (u - shift) + b v + c = 0
    return _refined_view(lines, src.ends + np.array([shift_px, 0.0]), image, K, T_cam_ref, dopt)


def _refined_view(
    lines: NDArray,
    ends: NDArray,
    image: NDArray,
    K: NDArray,
    T_cam_ref: NDArray,
    dopt: DetectOptions,
    search_px: float | None = None,
) -> SilhouetteView | None:
    """Contour ``lines`` (2, 3) with ``ends`` (2, 2, 2) refined on ``image`` as the mono stage refines its
    candidates (:func:`detect.silhouette.refine_silhouette`, its silhouette checks, then the body extent,
    :func:`detect.body_extent.body_extent_lines`); None when the refined lines fail the checks. ``search_px``:
    the refinement's first pass half-width (px) instead of ``dopt.refine``'s (lines already within a few px)."""
    e0, e1 = ends[0], ends[1]
    if np.linalg.norm(e0[0] - e1[0]) > np.linalg.norm(e0[0] - e1[1]):  # the lines run opposite ways
        e1 = e1[::-1]
    span = (0.5 * (e0[0] + e1[0]), 0.5 * (e0[1] + e1[1]))
    W = image.shape[1]
    work = min(1.0, dopt.work_width / W) if dopt.work_width else 1.0
    ref = dopt.refine or RefineOptions()
    if search_px is not None:
        ref = replace(ref, search_px=search_px)
    fits = refine_silhouette(image, lines, span, work, ref)
    q = silhouette_quality(fits, 0.5 * (span[0] + span[1]))
    if not passes_checks(q, dopt.checks):
        return None
    refined = np.stack([f.line for f in fits])
    if dopt.body_extent is not None:  # as the mono stage does: off a shaded side or a cast shadow's edge
        body = body_extent_lines(image, refined, span, dopt.body_extent)
        if body is not None:
            refined = body
    groups = dopt.refine.groups if dopt.refine is not None else RefineOptions().groups
    sigma = max(float(q["rms_px"]), 1e-3)
    n = max(3.0, groups * float(q["support"]))
    return SilhouetteView(refined, K, T_cam_ref, ends, [sigma, sigma], [n, n])


def _silhouettes(
    det: Detection,
    L_img: NDArray,
    R_img: NDArray,
    rectification,
    opt: StereoOptions,
    dopt: DetectOptions,
    timings: dict[str, float],
) -> tuple[SilhouetteStereo | None, Detection | None, list[SilhouetteView] | None, bool]:
    """Silhouette stereo of the mono detection and the right image's (stereo frame), or the mono pose with its
    covariance when the right view does not match and the radius is known; the right detection; the two views
    (frame ``rect``) when their four lines disagree (chi^2 per dof from ``outlier_line.min_chi2_per_dof``) and
    no single line is to blame (:func:`_side_by_cloud` may tell), else None; whether the right contours came
    from the band search (``opt.band_search``: kept only when the four lines are one cylinder within its
    ``max_chi2_per_dof``, else the right view's mono stage runs)."""
    P1 = np.asarray(rectification.P1, dtype=np.float64)
    P2 = np.asarray(rectification.P2, dtype=np.float64)
    K1, K2 = P1[:3, :3], P2[:3, :3]
    T_right_rect = np.eye(4)
    T_right_rect[0, 3] = P2[0, 3] / P2[0, 0]  # the right rectified camera sits at +B on x
    groups = dopt.refine.groups if dopt.refine is not None else 12
    t0 = opt.clock()
    left = _contour_view(det, K1, np.eye(4), groups)
    t_left = 1e3 * (opt.clock() - t0)
    if left is None:
        timings["silhouette"] = timings.get("silhouette", 0.0) + t_left
        return None, None, None, False
    prior = None if opt.radius is None else (float(opt.radius), float(opt.radius_sigma))
    right_det = right = None
    by_band = False
    why = "the right contours come from the left ones"
    if opt.band_search is not None and prior is not None:
        # The right contours searched along the left target's epipolar band, judged on the right image: a few
        # ms where the right view's mono stage takes as long as the left's. When they fail, the mono stage.
        t0 = opt.clock()
        m = matcher_for_depth_range(P2, opt.cloud.depth_range, opt.cloud.block_size)
        d_range = (m.min_disparity, m.min_disparity + m.num_disparities)
        found = search_pair(L_img, R_img, left.lines, left.ends, d_range, opt.band_search)
        if found is not None:
            right = _refined_view(found.lines, found.ends, R_img, K2, T_right_rect, dopt,
                                  opt.band_search.refine_px)  # fmt: skip
            if right is not None and _pair_mismatch(left, right, d_range) is None:
                why, by_band = None, True
            else:
                right = None
        timings["band_search"] = 1e3 * (opt.clock() - t0)
    if right is None and (opt.detect_right or prior is None):
        t0 = opt.clock()
        ropt = replace(dopt, K=K2) if dopt.radius is not None else dopt
        right_det = detect(R_img, ropt)
        timings["mono_right"] = 1e3 * (opt.clock() - t0)
        right = _contour_view(right_det, K2, T_right_rect, groups)
        m = matcher_for_depth_range(P2, opt.cloud.depth_range, opt.cloud.block_size)
        why = "no contour lines on the right" if right is None else _pair_mismatch(
            left, right, (m.min_disparity, m.min_disparity + m.num_disparities)
        )  # fmt: skip
    t0 = opt.clock() - 1e-3 * t_left  # the silhouette stage: the left view's lines and the fit below
    if why is not None and prior is not None:
        # The right detection is missing or another object's: move the left contours by the disparity of the
        # left view's mono pose and refine them on the right image.
        mono = silhouette_stereo([left], opt.silhouette, radius_prior=prior, frame="rect")
        if mono.axis is not None and mono.axis.point[2] > 0:
            moved = _transfer_view(left, R_img, P2[0, 3] / mono.axis.point[2], K2, T_right_rect, dopt)
            if moved is not None:
                right, why = moved, None
    views = [left] if why is not None else [left, right]
    if len(views) == 1 and prior is None:
        timings["silhouette"] = 1e3 * (opt.clock() - t0)
        return None, right_det, None, False
    res = silhouette_stereo(views, opt.silhouette, radius_prior=prior, frame="rect")
    one_cylinder = res.dof > 0 and res.chi2 / res.dof <= (opt.band_search.max_chi2_per_dof if opt.band_search else 0)
    if by_band and not one_cylinder:
        # The band's right contours and the left ones are not one cylinder: the right view's mono stage decides,
        # as without the band search (its lines are not worth the outlier search).
        timings["silhouette"] = timings.get("silhouette", 0.0) + 1e3 * (opt.clock() - t0)
        return _silhouettes(det, L_img, R_img, rectification, replace(opt, band_search=None), dopt, timings)
    suspect = None  # the two views, when their four lines disagree and no single line is to blame
    if len(views) == 2 and opt.outlier_line is not None:
        res, dropped = without_outlier_line(views, res, opt.silhouette, opt.outlier_line, radius_prior=prior,
                                            frame="rect")  # fmt: skip
        if dropped is None and res.dof > 0 and res.chi2 / res.dof >= opt.outlier_line.min_chi2_per_dof:
            suspect = views
    res = _to_stereo(res, rectification)
    timings["silhouette"] = timings.get("silhouette", 0.0) + 1e3 * (opt.clock() - t0)
    return res, right_det, suspect, by_band


def _to_stereo(res: SilhouetteStereo, rectification) -> SilhouetteStereo:
    """A rectified-frame silhouette result in the stereo frame (``p_stereo = R1^T p_rect``), covariance carried."""
    if res.axis is None or res.covariance is None:
        return res
    T_stereo_rect = np.eye(4)
    T_stereo_rect[:3, :3] = np.asarray(rectification.R1, dtype=np.float64).T
    est = transform_estimate(AxisEstimate("s", res.axis, res.covariance), T_stereo_rect, "stereo")
    closed = res.closed_form.transformed(T_stereo_rect, "stereo") if res.closed_form is not None else None
    return replace(res, axis=est.axis, covariance=est.covariance, closed_form=closed)


def _from_right(
    L_img: NDArray, R_img: NDArray, rectification, opt: StereoOptions, dopt: DetectOptions, timings: dict[str, float]
) -> tuple[SilhouetteStereo, Detection, tuple[int, int, int, int], NDArray[np.bool_]] | None:
    """When the mono stage misses the target on the left: the right image's detection, its mono pose (known
    radius) giving the disparity, its contours moved to the left and refined there; the silhouette result, the
    right detection, and the left ROI and mask (the right mask moved by the disparity). None when the right
    image has no target either, or no radius is known."""
    if opt.radius is None:
        return None
    P1 = np.asarray(rectification.P1, dtype=np.float64)
    P2 = np.asarray(rectification.P2, dtype=np.float64)
    K1, K2 = P1[:3, :3], P2[:3, :3]
    T_right_rect = np.eye(4)
    T_right_rect[0, 3] = P2[0, 3] / P2[0, 0]
    groups = dopt.refine.groups if dopt.refine is not None else RefineOptions().groups
    t0 = opt.clock()
    right_det = detect(R_img, replace(dopt, K=K2))
    timings["mono_right"] = 1e3 * (opt.clock() - t0)
    t0 = opt.clock()
    right = _contour_view(right_det, K2, T_right_rect, groups)
    if right is None or right_det.mask is None:
        return None
    prior = (float(opt.radius), float(opt.radius_sigma))
    mono = silhouette_stereo([right], opt.silhouette, radius_prior=prior, frame="rect")
    if mono.axis is None or not mono.axis.point[2] > 0:
        return None
    d = -P2[0, 3] / mono.axis.point[2]  # px, > 0: the left image sees the target d px further right
    left = _transfer_view(right, L_img, d, K1, np.eye(4), dopt)
    res = silhouette_stereo([left, right] if left is not None else [right], opt.silhouette, radius_prior=prior,
                            frame="rect")  # fmt: skip
    timings["silhouette"] = 1e3 * (opt.clock() - t0)
    shift = int(round(d))
    mask = np.zeros_like(right_det.mask)
    if shift < mask.shape[1]:
        mask[:, shift:] = right_det.mask[:, : mask.shape[1] - shift]
    if not mask.any():
        return None
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    return _to_stereo(res, rectification), right_det, (int(x), int(y), int(w), int(h)), mask


def _paired(
    L_img: NDArray, R_img: NDArray, rectification, opt: StereoOptions, timings: dict[str, float]
) -> tuple[SilhouetteStereo, tuple[int, int, int, int], NDArray[np.bool_]] | None:
    """The best left/right candidate pair (:func:`detect.stereo_pairing.pair_candidates`): its silhouette
    stereo in the stereo frame, and the left band's box and mask; None when no pair passes."""
    assert opt.radius is not None and opt.pairing is not None
    P1 = np.asarray(rectification.P1, dtype=np.float64)
    P2 = np.asarray(rectification.P2, dtype=np.float64)
    K1, K2 = P1[:3, :3], P2[:3, :3]
    T_right_rect = np.eye(4)
    T_right_rect[0, 3] = P2[0, 3] / P2[0, 0]
    dopt = replace(opt.detect if opt.detect is not None else DetectOptions(), clock=opt.clock)
    t0 = opt.clock()
    left = view_candidates(L_img, K1, np.eye(4), replace(dopt, radius=opt.radius, K=K1), opt.pairing)
    right = view_candidates(R_img, K2, T_right_rect, replace(dopt, radius=opt.radius, K=K2), opt.pairing)
    timings["candidates"] = 1e3 * (opt.clock() - t0)
    t0 = opt.clock()
    m = matcher_for_depth_range(P2, opt.cloud.depth_range, opt.cloud.block_size)
    d_range = (m.min_disparity, m.min_disparity + m.num_disparities)
    prior = (float(opt.radius), float(opt.radius_sigma))
    pairs = pair_candidates(left, right, d_range, prior, opt.pairing, opt.silhouette)
    if not pairs and opt.pairing.transfer > 0:
        # A view's region test refused the target (a stubby outline, a broken side): the other view's best
        # candidates, moved by their mono pose's disparity and refined on this image, stand in for it.
        # The sides of a short pipe pointing at the camera converge beyond the mono stage's 8 deg; the pair test
        # judges the moved lines (set: the pair test's 10 deg between the views' lines, and a margin).
        checks = replace(dopt.checks, max_line_angle_deg=max(dopt.checks.max_line_angle_deg, 12.0))
        ranked = sorted([(c, True) for c in left] + [(c, False) for c in right],
                        key=lambda cv: -cv[0].score * cv[0].strength)[: opt.pairing.transfer]  # fmt: skip
        for c, is_left in ranked:
            mono = silhouette_stereo([c.view], opt.silhouette, radius_prior=prior, frame="rect")
            if mono.axis is None or not mono.axis.point[2] > 0:
                continue
            shift = P2[0, 3] / mono.axis.point[2] * (1.0 if is_left else -1.0)  # px along u, into the other view
            other, K_o, T_o = (R_img, K2, T_right_rect) if is_left else (L_img, K1, np.eye(4))
            moved = _transfer_view(
                c.view, other, shift, K_o, T_o, replace(dopt, radius=opt.radius, K=K_o, checks=checks)
            )
            if moved is None:
                continue
            mc = replace(c, view=moved, span=c.span + np.array([shift, 0.0]), accepted=False)
            pairs += pair_candidates([c] if is_left else [mc], [mc] if is_left else [c], d_range, prior, opt.pairing,
                                     opt.silhouette)  # fmt: skip
        pairs.sort(key=lambda p: -p.rank_value)
    timings["pairing"] = 1e3 * (opt.clock() - t0)
    if not pairs:
        return None
    best = pairs[0]
    mask = band_polygon_mask(best.left.view, L_img.shape[:2])
    if not mask.any():
        return None
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    return _to_stereo(best.silhouette, rectification), (int(x), int(y), int(w), int(h)), mask


def _fuse(
    fit: CylinderFit | None,
    points: NDArray | None,
    sil: SilhouetteStereo | None,
    opt: StereoOptions,
    n_cloud: int,
    fB: float,
    memo: dict | None = None,
) -> FusedAxis | None:
    """The cloud fit (trusted when reliable) and the silhouettes (trusted when their chi^2 is plausible and,
    without a radius prior, the pair is not degenerate) fused by covariance. ``fB``: the rectified pair's focal
    length times baseline (px m, ``-P2[0, 3]``), for the cloud's depth error. ``memo``: a dict kept between the
    calls of one pair: the silhouettes' depth on the cloud (:func:`detect.fusion.cloud_depth`) is measured once
    for the same ``sil`` and ``points`` objects (the lazy fit's test and the fusion after the fit); what is made
    of it is decided in each call."""
    ests = []
    per_block = 1.0
    if points is not None and len(points):
        # One independent depth per matching block; the fit saw a subsample of n_cloud points.
        density = len(points) / max(n_cloud, len(points))
        per_block = max(1.0, opt.cloud.block_size**2 * density)
    if fit is not None and fit.axis is not None and points is not None and len(fit.inliers):
        C = cloud_fit_covariance(points, fit.axis, fit.inliers, points_per_measurement=per_block)
        if C is not None:
            # The matched surface's systematic depth error, Z^2 / (f B) per pixel of disparity.
            z = float(np.linalg.norm(fit.axis.point))
            s2 = (z * z / fB * opt.cloud.disparity_bias_px) ** 2
            C = C + np.diag([0.0, 0.0, s2, s2, 0.0])
        if C is not None and opt.radius is not None:
            # A fit to the visible arc that misses the known radius by b is biased: its axis sits ~b too far
            # along the line of sight (the arc fixes the surface, not the centre). Count b as an error of the
            # radius and of the position across the axis.
            b2 = (float(fit.axis.radius) - float(opt.radius)) ** 2
            C = C + np.diag([0.0, 0.0, b2, b2, b2])
        if C is not None:
            ests.append(AxisEstimate("cloud", fit.axis, C, bool(fit.reliable)))
    if sil is not None and sil.axis is not None and sil.covariance is not None:
        name = "silhouette" if np.isfinite(sil.epipolar_angle_deg) else "mono"
        ok = (sil.dof <= 0 or sil.chi2 / sil.dof <= opt.max_silhouette_chi2) and (
            opt.radius is not None or not sil.degenerate
        )
        est = AxisEstimate(name, sil.axis, sil.covariance, bool(ok))
        if opt.cloud_depth and points is not None and len(points):
            z = float(np.linalg.norm(sil.axis.point))
            prior = None if opt.radius is None else (float(opt.radius), float(opt.radius_sigma))
            if memo and memo["sil"] is sil and memo["points"] is points and memo["n_cloud"] == n_cloud:
                got = memo["got"]  # the same silhouettes on the same cloud: the same depth
            else:
                bias = z * z / fB * opt.cloud.disparity_bias_px
                got = cloud_depth(est, points, points_per_measurement=per_block, depth_bias_m=bias, radius_prior=prior)
                if memo is not None:
                    memo.update(sil=sil, points=points, n_cloud=n_cloud, got=got)
            if got is not None:
                upd, m2 = got
                cloud = ests[0] if ests else None  # the cloud fit's estimate, when it has one
                est = upd if m2 <= opt.max_depth_chi2 else refuted_depth(est, upd, cloud, opt.fusion)
        ests.append(est)
    return fuse_axes(ests, opt.fusion) if ests else None


def detect_stereo(
    left: NDArray,
    right: NDArray,
    rectification,
    options: StereoOptions | None = None,
    *,
    roi: tuple[int, int, int, int] | None = None,
    mask: NDArray[np.bool_] | None = None,
    rectified: bool = False,
) -> StereoDetection:
    """Detect a cylinder in a raw stereo pair and estimate ``T_stereo_cylinder``.

    Parameters
    ----------
    left, right : (H, W, 3) uint8
        BGR, the calibration's size (or already rectified with ``rectified=True``).
    rectification : calib.camera.Rectification
        From ``rectify_stereo``.
    options : StereoOptions or None
    roi : (x, y, w, h) or None
        Rectified left pixels. With ``roi`` and/or ``mask`` the mono stage is skipped (e.g. truth ROIs for
        evaluation), and with it the silhouettes (they need the mono stage's contours).
    mask : (H, W) bool or None
        The target in rectified left pixels.
    rectified : bool
        The pair is already rectified.

    Returns
    -------
    StereoDetection
        ``present=False`` with a message when the mono stage finds nothing (on either image), the ROI holds
        fewer than 30 points or the fit is unreliable: ``present`` and ``message`` are the cloud fit's, as in
        the paper's path, unless the fit was skipped (``fit_skipped``: both views' silhouettes with the cloud's
        depth were reliable, ``StereoOptions.lazy_fit``; then ``present``, ``axis`` and the pose are the fused
        estimate's). ``silhouette`` and ``fused`` are filled whenever they exist, also without a
        reliable fit (a textureless pipe); ``fused.reliable`` is their verdict. When the mono stage misses the
        target on the left but finds it on the right (known radius), the right contours, moved to the left
        image, give the ROI. With ``options.pairing`` (and a known radius, no ``roi``/``mask``) the target
        chosen by both views; with ``pairing.fallback`` only when the mono stage's path gives no fused
        estimate from both views' silhouettes, or an unreliable one that the cloud contradicts or whose four
        lines are not one cylinder by the pair test (with ``pairing.two_view_fallback``: any unreliable one),
        and its result only when it gives a reliable one (or the first gave no fused estimate at all); its
        times then carry the prefix ``"paired_"``.

    Raises
    ------
    ValueError
        Images of another size than the rectification's, or an empty ``mask``.
    """
    opt = options or StereoOptions()
    t_all = opt.clock()
    if rectified:
        L, R = left, right
    else:
        L, R = rectify_pair(left, right, rectification)
    rect_ms = 1e3 * (opt.clock() - t_all)
    by_pair = opt.pairing is not None and opt.radius is not None and opt.silhouette is not None
    if not by_pair or roi is not None or mask is not None:
        return _detect_rectified(L, R, rectification, opt, roi, mask, False, t_all, rect_ms)
    if not opt.pairing.fallback:
        return _detect_rectified(L, R, rectification, opt, roi, mask, True, t_all, rect_ms)
    first = _detect_rectified(L, R, rectification, opt, roi, mask, False, t_all, rect_ms)
    if first.fused is not None and _two_views(first.silhouette) and (
        first.fused.reliable or not (opt.pairing.two_view_fallback or _doubtful(first, opt.pairing))
    ):
        return first
    second = _detect_rectified(L, R, rectification, opt, None, None, True, opt.clock(), 0.0, strict=True)
    if second is None or second.fused is None or not (second.fused.reliable or first.fused is None):
        timings = dict(first.timings_ms)
        if second is not None:
            timings |= {f"paired_{k}": v for k, v in second.timings_ms.items()}
        else:
            timings["paired_total"] = 1e3 * (opt.clock() - t_all) - first.timings_ms["total"]
        timings["total"] = 1e3 * (opt.clock() - t_all)
        return replace(first, timings_ms=timings)
    timings = dict(first.timings_ms) | {f"paired_{k}": v for k, v in second.timings_ms.items()}
    timings["total"] = 1e3 * (opt.clock() - t_all)
    return replace(second, timings_ms=timings, message=second.message + "; the target chosen by both views")


def _cross_check(
    mono: CylinderAxis | None, stereo: CylinderAxis | None, check: CrossCheckOptions
) -> tuple[float, float, bool]:
    """The mono pose against the stereo estimate (one frame): the angle between the axes (deg), the distance of
    the stereo axis point from the mono axis line (m), and whether both are within ``check``; NaN, NaN, False
    without both."""
    if mono is None or stereo is None:
        return math.nan, math.nan, False
    angle = math.degrees(mono.angle_to(stereo))
    offset = mono.distance_to(stereo.point)
    return angle, offset, angle <= check.max_axis_disagreement_deg and offset <= check.max_offset_m


def _cloud_inliers(axis: CylinderAxis, P: NDArray, inlier_m: float) -> int:
    """How many of the points ``P`` (N, 3) lie within ``inlier_m`` of the cylinder's surface."""
    d = np.linalg.norm(np.cross(axis.direction, P - axis.point), axis=1) - axis.radius
    return int(np.count_nonzero(np.abs(d) < inlier_m))


def _side_by_cloud(
    views: list[SilhouetteView], sil: SilhouetteStereo | None, P: NDArray, rectification, opt: StereoOptions
) -> SilhouetteStereo | None:
    """When the two views' four lines disagree and no single line is to blame, the cloud tells which side's
    pair of lines is a cast shadow's edge (a curve on the seabed that both cameras see the same way): each
    side's two lines (one per view) given no weight in turn, the rest fitted with the known radius and slid to
    the cloud's depth (:func:`detect.fusion.cloud_depth`); the side drop whose cylinder holds at least
    ``outlier_line.min_cloud_gain`` times the cloud points of the four-line fit (within
    ``outlier_line.cloud_inlier_m``), and the most, replaces it. Frame ``stereo`` in and out; ``sil`` as it was
    when the cloud does not tell."""
    assert opt.outlier_line is not None and opt.radius is not None and sil is not None and sil.axis is not None
    prior = (float(opt.radius), float(opt.radius_sigma))
    tol = opt.outlier_line.cloud_inlier_m

    def support(res: SilhouetteStereo) -> int:
        if res.axis is None or res.covariance is None:
            return 0
        got = cloud_depth(AxisEstimate("s", res.axis, res.covariance), P, radius_prior=prior, inlier_m=tol)
        return 0 if got is None else _cloud_inliers(got[0].axis, P, tol)

    base = support(sil)
    best, best_n = None, base * opt.outlier_line.min_cloud_gain
    order = match_lines(views[0], views[1])
    for j in range(2):
        vs = []
        for k, v in enumerate(views):
            sig = v.sigma_px.copy()
            sig[j if k == 0 else order[j]] = 1e4  # px: no weight
            vs.append(v.with_spread(sig))
        res = _to_stereo(silhouette_stereo(vs, opt.silhouette, radius_prior=prior, frame="rect"), rectification)
        n = support(res)
        if n > best_n and n > 0:
            best, best_n = res, n
    if best is None:
        return sil
    return replace(best, message=best.message + f"; the cloud refused one side's lines ({base} -> {best_n} points)")


def _doubtful(det: StereoDetection, pairing: PairingOptions) -> bool:
    """The two-view estimate may be of another target: the cloud contradicts it (``fused.conflicts``, or the
    silhouettes' own checks failed: ``fused.trusted`` False, e.g. the cloud's depth refutes them), or its four
    lines fail the pair test's own reprojection limit (``pairing.max_chi2_per_dof``: not one cylinder)."""
    sil = det.silhouette
    chi = sil.chi2 / sil.dof if sil is not None and sil.dof > 0 else 0.0
    doubt = det.fused is not None and (bool(det.fused.conflicts) or not det.fused.trusted)
    return doubt or chi > pairing.max_chi2_per_dof


def _two_views(sil: SilhouetteStereo | None) -> bool:
    """Silhouette stereo of both views (not the mono pose of one): a one-view estimate rests on one image's
    decision, which the other view never confirmed (a cap's rim taken for the sides passes one view's checks)."""
    return sil is not None and bool(np.isfinite(sil.epipolar_angle_deg))


def _detect_rectified(
    L: NDArray,
    R: NDArray,
    rectification,
    opt: StereoOptions,
    roi: tuple[int, int, int, int] | None,
    mask: NDArray[np.bool_] | None,
    paired: bool,
    t_all: float,
    rect_ms: float,
    strict: bool = False,
) -> StereoDetection | None:
    """:func:`detect_stereo` on the rectified pair; ``paired``: the target chosen by both views (when no pair
    passes: the mono stage's path, or None with ``strict``)."""
    timings: dict[str, float] = {"rectify": rect_ms}
    K_rect = np.asarray(rectification.P1, dtype=np.float64)[:3, :3]
    det = None
    sil = right_det = suspect = None
    by_band = chosen = False
    if paired and roi is None and mask is None:
        got = _paired(L, R, rectification, opt, timings)
        if got is not None:
            sil, roi, mask = got
            chosen = True
        elif strict:
            return None
    if roi is None and mask is None:
        dopt = replace(opt.detect if opt.detect is not None else DetectOptions(), clock=opt.clock)
        if opt.radius is not None:
            dopt = replace(dopt, radius=opt.radius, K=K_rect)
        t0 = opt.clock()
        det = detect(L, dopt)
        timings["mono"] = 1e3 * (opt.clock() - t0)
        if not det.present or det.bbox is None:
            rescued = _from_right(L, R, rectification, opt, dopt, timings) if opt.silhouette is not None else None
            if rescued is None:
                timings["total"] = 1e3 * (opt.clock() - t_all)
                return StereoDetection(False, "the mono stage found no cylinder (no ROI)", mono=det,
                                       timings_ms=timings)  # fmt: skip
            sil, right_det, roi, mask = rescued
        else:
            if opt.silhouette is not None:
                sil, right_det, suspect, by_band = _silhouettes(det, L, R, rectification, opt, dopt, timings)
            roi, mask = det.bbox, det.mask
    if roi is None:
        ys, xs = np.nonzero(mask)
        if xs.size == 0:
            raise ValueError("mask is empty: no ROI to match")
        roi = (int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1))
    h, w = L.shape[:2]
    m = opt.cloud.roi_margin
    x0, y0 = max(int(roi[0]) - m, 0), max(int(roi[1]) - m, 0)
    x1, y1 = min(int(roi[0] + roi[2]) + m, w), min(int(roi[1] + roi[3]) + m, h)
    roi_m = (x0, y0, x1 - x0, y1 - y0)
    # The normals wait for the fit: the silhouettes' depth check and a skipped fit need the points alone.
    P, idx, cloud, tc = _roi_points(L, R, rectification, roi_m, opt.cloud, mask, opt.clock)
    timings.update(tc)
    N = None
    t0 = opt.clock()
    mono_axis = _mono_in_stereo(det.mono if det is not None else None, rectification.R1)
    rng = np.random.default_rng(opt.seed)
    n_cloud = len(P)
    if len(P) > opt.cloud.max_points:
        sel = rng.choice(len(P), opt.cloud.max_points, replace=False)
        P, idx = P[sel], idx[sel]
    timings["subsample"] = 1e3 * (opt.clock() - t0)
    if suspect is not None and len(P) >= 30:
        t0 = opt.clock()
        sil = _side_by_cloud(suspect, sil, P, rectification, opt)
        timings["silhouette"] = timings.get("silhouette", 0.0) + 1e3 * (opt.clock() - t0)
    fB = -float(rectification.P2[0, 3])
    lazy = None  # the silhouettes with the cloud's depth, fused (the lazy fit's test)
    memo: dict = {}
    if (opt.lazy_fit or by_band) and len(P) >= 30 and _two_views(sil):
        t0 = opt.clock()
        lazy = _fuse(None, P, sil, opt, n_cloud, fB, memo)
        timings["fusion"] = 1e3 * (opt.clock() - t0)
    if by_band and lazy is not None and lazy.conflicts and not lazy.reliable:
        # The cloud contradicts the estimate from the band search's right contours: the right view's mono stage
        # decides, as without the band search.
        assert det is not None
        sil, right_det, suspect, _ = _silhouettes(det, L, R, rectification, replace(opt, band_search=None), dopt,
                                                  timings)  # fmt: skip
        if suspect is not None and len(P) >= 30:
            t0 = opt.clock()
            sil = _side_by_cloud(suspect, sil, P, rectification, opt)
            timings["silhouette"] = timings.get("silhouette", 0.0) + 1e3 * (opt.clock() - t0)
        lazy = None
        if opt.lazy_fit and len(P) >= 30 and _two_views(sil):
            t0 = opt.clock()
            lazy = _fuse(None, P, sil, opt, n_cloud, fB)
            timings["fusion"] = timings.get("fusion", 0.0) + 1e3 * (opt.clock() - t0)
    extra = {"silhouette": sil, "right": right_det, "paired": chosen}
    if len(P) < 30:
        t0 = opt.clock()
        fused = _fuse(None, None, sil, opt, n_cloud, 1.0)
        timings["fusion"] = 1e3 * (opt.clock() - t0)
        timings["total"] = 1e3 * (opt.clock() - t_all)
        msg = f"only {len(P)} stereo points in the ROI (texture? disparity range?)"
        if fused is not None:
            msg += f"; {fused.message}"
        return StereoDetection(
            False, msg, roi=roi_m, mono=det, mono_axis=mono_axis, cloud=cloud, points=P, normals=N,
            fused=fused, timings_ms=timings, **extra,
        )  # fmt: skip
    if opt.lazy_fit and lazy is not None:
        # The two views' silhouettes with the cloud's depth may already meet the criteria: then the fit (the
        # path's costliest stage after the mono stages) would only be checked against them.
        fused = lazy
        if fused.reliable or (opt.lazy_fit_trusted and fused.trusted and not fused.conflicts):
            why = "reliable: lazy_fit" if fused.reliable else "trusted, not reliable: lazy_fit_trusted"
            timings["total"] = 1e3 * (opt.clock() - t_all)
            angle, offset, consistent = _cross_check(mono_axis, fused.axis, opt.check)
            return StereoDetection(
                fused.reliable, f"no cloud fit (the silhouettes are {why}); {fused.message}", axis=fused.axis,
                T_stereo_cylinder=cylinder_pose(fused.axis), fit_skipped=True, roi=roi_m, mono=det,
                mono_axis=mono_axis, axis_disagreement_deg=angle, axis_offset_m=offset, consistent=consistent,
                cloud=cloud, points=P, normals=N, fused=fused, timings_ms=timings, **extra,
            )  # fmt: skip
    t0 = opt.clock()
    P, N = _with_normals(P, idx, cloud, opt.cloud)
    timings["normals"] = 1e3 * (opt.clock() - t0)
    criterion = opt.criterion
    if opt.radius is not None:
        rr = (opt.radius * (1 - opt.radius_tolerance), opt.radius * (1 + opt.radius_tolerance))
        criterion = replace(criterion, radius_range=rr)
    init = None
    if opt.init_from_mono and mono_axis is not None and opt.method != "ransac" and opt.radius is not None:
        init = (mono_axis.point, mono_axis.direction, opt.radius)
    fit_opt = opt.fit
    if opt.give_up_fit and opt.method == "ransac":
        fit_opt = fit_opt if fit_opt is not None else RansacOptions()
        if fit_opt.give_up_below is None:  # below min_fitness the fit is unreliable: no use searching for one
            fit_opt = replace(fit_opt, give_up_below=criterion.min_fitness)
    t0 = opt.clock()
    fit = fit_cylinder(P, N, opt.method, criterion, fit_opt, seed=rng, init=init, frame="stereo")
    timings["fit"] = 1e3 * (opt.clock() - t0)
    T = cylinder_pose(fit) if fit.axis is not None else None
    angle, offset, consistent = _cross_check(mono_axis, fit.axis, opt.check)
    t0 = opt.clock()
    fused = _fuse(fit, P, sil, opt, n_cloud, fB, memo)
    timings["fusion"] = timings.get("fusion", 0.0) + 1e3 * (opt.clock() - t0)
    timings["total"] = 1e3 * (opt.clock() - t_all)
    msg = fit.message
    if mono_axis is not None and T is not None and not consistent:
        msg += f"; stereo and mono disagree ({angle:.1f} deg, {100 * offset:.1f} cm)"
    return StereoDetection(
        present=fit.reliable,
        message=msg,
        fit=fit,
        axis=fit.axis,
        T_stereo_cylinder=T,
        roi=roi_m,
        mono=det,
        mono_axis=mono_axis,
        axis_disagreement_deg=angle,
        axis_offset_m=offset,
        consistent=consistent,
        cloud=cloud,
        points=P,
        normals=N,
        fused=fused,
        timings_ms=timings,
        **extra,
    )
