"""Stereo: rectification, SAD block matching restricted to an ROI, organized point clouds and normals.

Follows the stereo half of Oleari et al. (MARIS), Sec. "Stereo pose estimation": SAD block matching
(``cv2.StereoBM``; ``cv2.StereoSGBM`` as an option) on the rectified pair, restricted to the region of interest
found by the mono stage, then 3-D reprojection of the ROI only and surface normals.

ROI restriction: block matching for left pixel ``u`` reads right pixels ``u - d_max .. u``, so cropping *both*
rectified images to the ROI rows (plus half a block) and to the columns ``[x0 - d_max - block/2, x1 + block/2]``
gives exactly the full-frame disparities inside the ROI, at a fraction of the cost.

Frames: the rectified left frame ``rect`` (OpenCV's ``R1`` maps left-camera points into it) and the stereo
frame ``stereo`` = the left camera. Clouds are returned in ``stereo`` unless asked otherwise. Pixels ``(u, v)``
= (column, row); disparity ``d = u_left - u_right`` in pixels (NaN where unmatched); metres for points.
See the README's "Conventions" section.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from robots.check import as_gray

__all__ = [
    "DisparityResult",
    "DisparityScore",
    "MatcherOptions",
    "OrganizedCloud",
    "compute_disparity",
    "estimate_normals_knn",
    "evaluate_disparity",
    "normals_defined",
    "organized_normals",
    "rectify_pair",
    "reproject_roi",
]


@dataclass(frozen=True)
class MatcherOptions:
    """Block-matching settings. ``matcher`` "bm" = SAD ``cv2.StereoBM`` (the paper), "sgbm" = ``cv2.StereoSGBM``.

    ``num_disparities`` must be a positive multiple of 16, ``block_size`` odd (5..255 for BM, >= 1 for SGBM).
    ``P1``/``P2`` (SGBM smoothness) default to 8/32 * channels * block_size^2 when None. ``pad_left``: pad the pair
    with black columns so the matcher also covers the first ``max_disparity`` columns (OpenCV leaves them empty).
    """

    matcher: str = "bm"
    num_disparities: int = 64
    min_disparity: int = 0
    block_size: int = 15
    uniqueness_ratio: int = 10
    texture_threshold: int = 10
    speckle_window_size: int = 0
    speckle_range: int = 2
    prefilter_cap: int = 31
    disp12_max_diff: int = -1
    P1: int | None = None
    P2: int | None = None
    pad_left: bool = True

    def __post_init__(self) -> None:
        if self.matcher not in ("bm", "sgbm"):
            raise ValueError(f"matcher must be 'bm' or 'sgbm', got {self.matcher!r}")
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise ValueError(f"num_disparities must be a positive multiple of 16, got {self.num_disparities}")
        if (
            self.block_size % 2 == 0
            or self.block_size < 1
            or (self.matcher == "bm" and not 5 <= self.block_size <= 255)
        ):
            raise ValueError(f"block_size must be odd (5..255 for StereoBM), got {self.block_size}")

    @property
    def max_disparity(self) -> int:
        return self.min_disparity + self.num_disparities


@dataclass(frozen=True)
class DisparityResult:
    """Disparity (H, W) float32 pixels of the full rectified frame, NaN outside ``roi`` and where unmatched.

    ``roi`` = (x, y, w, h) of the region requested (the whole frame when none); ``crop`` = (x, y, w, h) actually
    matched; ``ms`` = time of the matcher call (crop + matching, no rectification).
    """

    disparity: NDArray[np.float32]
    roi: tuple[int, int, int, int]
    crop: tuple[int, int, int, int]
    ms: float


@dataclass(frozen=True)
class OrganizedCloud:
    """Points (h, w, 3) float64 m of the ROI only, NaN where no disparity; pixel (row i, col j) of the arrays is
    rectified pixel (u, v) = (x0 + j, y0 + i) with (x0, y0) = ``origin``. ``frame`` names the frame of ``points``."""

    points: NDArray[np.float64]
    origin: tuple[int, int]
    frame: str = "stereo"
    timings_ms: dict[str, float] = field(default_factory=dict)

    def valid(self) -> NDArray[np.bool_]:
        """(h, w) bool: the pixels whose point is finite."""
        P = self.points
        return np.isfinite(P[..., 0]) & np.isfinite(P[..., 1]) & np.isfinite(P[..., 2])


def rectify_pair(left: NDArray, right: NDArray, rectification) -> tuple[NDArray, NDArray]:
    """Rectify a raw pair with a :class:`calib.camera.Rectification` (from ``rectify_stereo``)."""
    w, h = rectification.size
    for name, im in (("left", left), ("right", right)):
        if im.shape[:2] != (h, w):
            raise ValueError(f"{name} image is {im.shape[1]}x{im.shape[0]}, the rectification is for {w}x{h}")
    return rectification.remap(left, right)


def _matcher(opt: MatcherOptions, channels: int = 1):
    if opt.matcher == "bm":
        m = cv2.StereoBM.create(numDisparities=opt.num_disparities, blockSize=opt.block_size)
        m.setMinDisparity(opt.min_disparity)
        m.setUniquenessRatio(opt.uniqueness_ratio)
        m.setTextureThreshold(opt.texture_threshold)
        m.setSpeckleWindowSize(opt.speckle_window_size)
        m.setSpeckleRange(opt.speckle_range)
        m.setPreFilterCap(opt.prefilter_cap)
        m.setDisp12MaxDiff(opt.disp12_max_diff)
        return m
    bs2 = channels * opt.block_size**2
    return cv2.StereoSGBM.create(
        minDisparity=opt.min_disparity,
        numDisparities=opt.num_disparities,
        blockSize=opt.block_size,
        P1=opt.P1 if opt.P1 is not None else 8 * bs2,
        P2=opt.P2 if opt.P2 is not None else 32 * bs2,
        disp12MaxDiff=opt.disp12_max_diff,
        uniquenessRatio=opt.uniqueness_ratio,
        speckleWindowSize=opt.speckle_window_size,
        speckleRange=opt.speckle_range,
        preFilterCap=opt.prefilter_cap,
    )


def _clip_roi(roi: ArrayLike | None, w: int, h: int) -> tuple[int, int, int, int]:
    if roi is None:
        return (0, 0, w, h)
    r = np.asarray(roi, dtype=np.float64).reshape(-1)
    if r.size != 4 or not np.all(np.isfinite(r)):
        raise ValueError(f"roi must be 4 finite numbers (x, y, w, h) px, got {roi!r}")
    x, y, rw, rh = (int(round(float(v))) for v in r)
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + rw, w), min(y + rh, h)
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"roi {roi} (x, y, w, h) does not overlap the {w}x{h} image")
    return (x0, y0, x1 - x0, y1 - y0)


def compute_disparity(
    left_rect: NDArray,
    right_rect: NDArray,
    options: MatcherOptions | None = None,
    roi: ArrayLike | None = None,
    *,
    clock: Callable[[], float] = time.perf_counter,
) -> DisparityResult:
    """SAD block matching on a rectified pair, optionally restricted to ``roi`` = (x, y, w, h) pixels; ``clock``
    (s) times the matching (``DisparityResult.ms``).

    The crop is the ROI rows +- half a block and the columns ``[x0 - max_disparity - half block, x1 + half block]``
    of both images, so the disparities inside the ROI equal the full-frame ones (up to BM's border handling).
    """
    opt = options or MatcherOptions()
    L, R = as_gray(left_rect), as_gray(right_rect)
    if L.shape != R.shape:
        raise ValueError(f"left and right images differ in size: {L.shape} vs {R.shape}")
    h, w = L.shape
    if h <= opt.block_size:
        raise ValueError(f"left_rect is {w}x{h} px: block matching needs more than {opt.block_size} rows (block_size)")
    x, y, rw, rh = _clip_roi(roi, w, h)
    # Half a block plus BM's pre-filter window (9 px by default) keeps the crop's border effects out of the ROI.
    half = opt.block_size // 2 + 5
    t0 = clock()
    # Left pad (pad_left): OpenCV leaves the first max_disparity columns of its input unmatched; padding the pair
    # with black columns moves that dead band off the image, so targets at the left border still get depth (the
    # black right-image pad never matches texture). Applied the same way to full frames and ROIs.
    cx0 = x - opt.max_disparity - half
    if not opt.pad_left:
        cx0 = max(0, cx0)
    cx1 = min(w, x + rw + half)
    cy0, cy1 = max(0, y - half), min(h, y + rh + half)
    # StereoBM needs the crop wider than numDisparities + block; widen to the left (or right) when it is not.
    need = opt.num_disparities + opt.block_size + 1
    if cx1 - cx0 < need:
        cx0 = min(cx0, cx1 - need) if opt.pad_left else max(0, cx1 - need)
        cx1 = min(w, cx0 + need) if cx0 >= 0 else cx1
    if cy1 - cy0 <= opt.block_size:  # StereoBM refuses a crop exactly one block high
        cy0, cy1 = max(0, cy0 - opt.block_size), min(h, cy1 + opt.block_size)
    pad = max(0, -cx0)
    Lc = np.ascontiguousarray(L[cy0:cy1, max(cx0, 0) : cx1])
    Rc = np.ascontiguousarray(R[cy0:cy1, max(cx0, 0) : cx1])
    if pad:
        Lc = cv2.copyMakeBorder(Lc, 0, 0, pad, 0, cv2.BORDER_CONSTANT, value=0)
        Rc = cv2.copyMakeBorder(Rc, 0, 0, pad, 0, cv2.BORDER_CONSTANT, value=0)
    raw = _matcher(opt).compute(Lc, Rc)
    ms = 1e3 * (clock() - t0)
    dc = raw.astype(np.float32) / 16.0  # fixed point, 4 fractional bits
    dc[raw < opt.min_disparity * 16] = np.nan  # OpenCV marks unmatched pixels (minDisparity - 1) * 16
    if pad:
        # A left pixel u with d > u would match into the pad: not a real correspondence.
        us = np.arange(cx0, cx1, dtype=np.float32)[None, :]
        dc[dc > us] = np.nan
    disp = np.full((h, w), np.nan, dtype=np.float32)
    ys, xs = slice(y - cy0, y - cy0 + rh), slice(x - cx0, x - cx0 + rw)
    disp[y : y + rh, x : x + rw] = dc[ys, xs]
    return DisparityResult(disp, (x, y, rw, rh), (cx0, cy0, cx1 - cx0, cy1 - cy0), ms)


def reproject_roi(
    disparity: DisparityResult | NDArray,
    Q: ArrayLike,
    roi: ArrayLike | None = None,
    *,
    R1: ArrayLike | None = None,
    max_depth: float = np.inf,
    clock: Callable[[], float] = time.perf_counter,
) -> OrganizedCloud:
    """Organized cloud of the ROI only: ``[X Y Z W]^T = Q [u v d 1]^T`` (``cv2.reprojectImageTo3D`` on the crop with
    ``Q`` shifted by the crop origin, float32). With ``R1`` (rectification rotation) points are rotated back into
    the left camera frame ``stereo`` (``P_stereo = R1^T P_rect``, ``cv2.transform`` in float64); else they stay in
    ``rect``. Pixels without a positive disparity, and rectified depths ``Z <= 0`` or beyond ``max_depth`` (m),
    become NaN. ``clock`` (s) times it (``timings_ms["reproject"]``)."""
    t0 = clock()
    if isinstance(disparity, DisparityResult):
        disp, roi = disparity.disparity, roi if roi is not None else disparity.roi
    else:
        disp = np.asarray(disparity, dtype=np.float32)
    Qm = np.asarray(Q, dtype=np.float64)
    if Qm.shape != (4, 4):
        raise ValueError(f"Q must be (4, 4), got {Qm.shape}")
    h, w = disp.shape
    x, y, rw, rh = _clip_roi(roi, w, h)
    crop = disp[y : y + rh, x : x + rw]
    shift = np.eye(4)
    shift[0, 3], shift[1, 3] = x, y  # crop pixel (j, i) is frame pixel (x + j, y + i)
    invalid = ~(crop > 0)  # NaN (unmatched) or not positive
    pts = cv2.reprojectImageTo3D(np.where(invalid, np.float32(1.0), crop).astype(np.float32), Qm @ shift)
    z = pts[..., 2]
    bad = invalid | ~(z > 0) | (z > max_depth)  # the rectified depth
    out = pts.astype(np.float64)
    frame = "rect"
    if R1 is not None:
        out = cv2.transform(out, np.asarray(R1, dtype=np.float64).T)  # R1^T p per pixel, float64
        frame = "stereo"
    out[bad] = np.nan
    return OrganizedCloud(out, (x, y), frame, {"reproject": 1e3 * (clock() - t0)})


def _nan_box_mean(X: list[NDArray], valid: NDArray, radius: int) -> list[NDArray[np.float32]]:
    """Per coordinate plane (h, w) float32 (0 where invalid), the mean of the valid points in each
    (2 radius + 1)^2 window, defined wherever the window holds one (so differences next to small holes still
    exist); NaN where the window is empty."""
    k = (2 * radius + 1, 2 * radius + 1)
    c = cv2.boxFilter(valid.astype(np.float32), -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    empty = c < 0.5
    c[empty] = 1.0
    out = []
    for x in X:
        s = cv2.boxFilter(x, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
        s /= c
        s[empty] = np.nan
        out.append(s)
    return out


def _normals_rows(P: NDArray, step: int, smoothing: int, vp: NDArray) -> NDArray[np.float64]:
    """:func:`organized_normals` of a block of rows (h, w, 3); one coordinate plane (h, w) at a time, so every
    operation runs on contiguous arrays."""
    h, w = P.shape[:2]
    X = [np.ascontiguousarray(P[..., i], dtype=np.float32) for i in range(3)]
    valid = np.isfinite(X[0]) & np.isfinite(X[1]) & np.isfinite(X[2])
    S = _nan_box_mean([np.where(valid, x, np.float32(0.0)) for x in X], valid, smoothing) if smoothing > 0 else X
    s = step
    if not (h > 2 * s and w > 2 * s):
        return np.full((h, w, 3), np.nan)
    du = [x[s:-s, 2 * s :] - x[s:-s, : -2 * s] for x in S]  # S[i, j+s] - S[i, j-s]
    dv = [x[2 * s :, s:-s] - x[: -2 * s, s:-s] for x in S]  # S[i+s, j] - S[i-s, j]
    n = (du[1] * dv[2] - du[2] * dv[1], du[2] * dv[0] - du[0] * dv[2], du[0] * dv[1] - du[1] * dv[0])
    vp32 = vp.astype(np.float32)
    toward = sum(n[i] * (vp32[i] - X[i][s:-s, s:-s]) for i in range(3))  # n . (viewpoint - p)
    norm = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    good = valid[s:-s, s:-s] & (norm > 0)
    scale = np.where(good, np.where(toward < 0, -norm, norm), np.nan)  # oriented toward the viewpoint
    out = np.empty((h, w, 3))
    out[:s], out[-s:], out[:, :s], out[:, -s:] = np.nan, np.nan, np.nan, np.nan
    for i in range(3):
        out[s:-s, s:-s, i] = n[i] / scale
    return out


# Pixels per block of rows of organized_normals: a block's planes stay in the cache. Tuned on: the PCL mug
# (640x480) and a 286x280 px ROI of it, CPU time of blocks of 16-256 rows and of the whole image (whole: 3x slower;
# 40k-120k pixels per block within 10 % of each other).
_NORMAL_BLOCK_PIXELS = 65536


def organized_normals(
    points: NDArray, *, step: int = 2, smoothing: int = 2, viewpoint: ArrayLike = (0.0, 0.0, 0.0)
) -> NDArray[np.float64]:
    """Normals (h, w, 3) of an organized cloud (h, w, 3) from its image neighbourhoods, NaN where undefined.

    ``n = (S[i, j+s] - S[i, j-s]) x (S[i+s, j] - S[i-s, j])`` with ``S`` the cloud smoothed by a NaN-aware box mean
    of radius ``smoothing`` pixels (the idea of PCL's integral-image ``AVERAGE_3D_GRADIENT``), normalized and
    oriented toward ``viewpoint`` (the camera centre: ``n . (viewpoint - p) > 0``). Points that are NaN stay NaN.
    Cost: a few passes over the image (float32), whatever the neighbourhood size, in blocks of rows (each with
    the ``step + smoothing`` rows around it that its normals read, so the blocks give the normals of the whole
    image exactly); ``scripts/bench_pose.py`` compares it with k-NN PCA and PCL.
    """
    P = np.asarray(points)
    if P.ndim != 3 or P.shape[2] != 3:
        raise ValueError(f"points must be an organized (h, w, 3) cloud, got {P.shape}; use estimate_normals_knn")
    vp = np.asarray(viewpoint, dtype=np.float64)
    h, w = P.shape[:2]
    halo = step + max(smoothing, 0)
    rows = max(1, _NORMAL_BLOCK_PIXELS // max(w, 1))
    out = np.empty(P.shape, dtype=np.float64)
    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        a, b = max(0, r0 - halo), min(h, r1 + halo)
        out[r0:r1] = _normals_rows(P[a:b], step, smoothing, vp)[r0 - a : r1 - a]
    return out


def normals_defined(valid: NDArray[np.bool_], *, step: int = 2, smoothing: int = 2) -> NDArray[np.bool_]:
    """Where :func:`organized_normals` of a cloud whose finite points are ``valid`` (h, w) can give a normal,
    without computing it: a valid point at least ``step`` pixels from the border whose four neighbours at
    ``+-step`` along the rows and columns each have a valid point within ``smoothing`` pixels (the box mean
    there exists; with ``smoothing`` 0: are valid). The normal is then finite unless its two differences are
    exactly parallel (a zero cross product), so ``isfinite(organized_normals(P))`` is this mask less those.
    For a caller that needs the points first and the normals only later, or not at all (a skipped fit)."""
    V = np.asarray(valid, dtype=bool)
    if V.ndim != 2:
        raise ValueError(f"valid must be an (h, w) mask, got shape {V.shape}")
    h, w = V.shape
    s = int(step)
    out = np.zeros((h, w), dtype=bool)
    if not (h > 2 * s and w > 2 * s):
        return out
    if smoothing > 0:
        k = (2 * smoothing + 1, 2 * smoothing + 1)
        near = cv2.boxFilter(V.astype(np.float32), -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT) > 0.5
    else:
        near = V
    out[s:-s, s:-s] = (
        V[s:-s, s:-s] & near[s:-s, 2 * s :] & near[s:-s, : -2 * s] & near[2 * s :, s:-s] & near[: -2 * s, s:-s]
    )
    return out


def estimate_normals_knn(points: ArrayLike, k: int = 20, viewpoint: ArrayLike = (0.0, 0.0, 0.0)) -> NDArray[np.float64]:
    """Normals (N, 3) of an unorganized cloud (N, 3) by PCA of the ``k`` nearest neighbours (scipy ``cKDTree``):
    the eigenvector of the smallest eigenvalue of each neighbourhood's covariance, oriented toward ``viewpoint``.
    NaN rows stay NaN."""
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {P.shape}")
    out = np.full_like(P, np.nan)
    valid = np.flatnonzero(np.all(np.isfinite(P), axis=1))
    if valid.size < 3:
        return out
    k = int(min(k, valid.size))
    Q = P[valid]
    _, nn = cKDTree(Q).query(Q, k=k)
    nb = Q[nn]  # (M, k, 3)
    nb = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", nb, nb)
    _, vec = np.linalg.eigh(cov)
    n = vec[:, :, 0]
    flip = np.sum(n * (np.asarray(viewpoint, dtype=np.float64) - Q), axis=1) < 0
    n[flip] *= -1.0
    out[valid] = n
    return out


@dataclass(frozen=True)
class DisparityScore:
    """Middlebury-style scores in %: ``bad1``/``bad2`` count pixels with error > 1/2 px *or no disparity* among the
    evaluated pixels; the ``_valid`` variants ignore unmatched pixels; ``density`` = matched fraction."""

    bad1: float
    bad2: float
    bad1_valid: float
    bad2_valid: float
    density: float
    n_pixels: int


def evaluate_disparity(
    disparity: NDArray, ground_truth: NDArray, mask: NDArray | None = None, *, min_x: int = 0
) -> DisparityScore:
    """Compare a disparity (H, W) px (NaN = none) with ground truth (H, W) (<= 0 or non-finite = unknown) on
    ``mask`` (bool, e.g. non-occluded) and columns ``>= min_x`` (BM leaves the first ``num_disparities`` empty)."""
    d = np.asarray(disparity, dtype=np.float64)
    gt = np.asarray(ground_truth, dtype=np.float64)
    if d.shape != gt.shape:
        raise ValueError(f"disparity {d.shape} and ground truth {gt.shape} differ in shape")
    ev = np.isfinite(gt) & (gt > 0)
    if mask is not None:
        ev &= np.asarray(mask, dtype=bool)
    ev[:, :min_x] = False
    n = int(ev.sum())
    if n == 0:
        raise ValueError("no pixel to evaluate: the ground truth is unknown everywhere in the mask")
    has = ev & np.isfinite(d)
    err = np.abs(d - gt)
    bad = {t: ev & (~np.isfinite(d) | (err > t)) for t in (1.0, 2.0)}
    badv = {t: has & (err > t) for t in (1.0, 2.0)}
    nv = max(int(has.sum()), 1)
    return DisparityScore(
        100.0 * bad[1.0].sum() / n,
        100.0 * bad[2.0].sum() / n,
        100.0 * badv[1.0].sum() / nv,
        100.0 * badv[2.0].sum() / nv,
        100.0 * has.sum() / n,
        n,
    )
