"""The other view's two contour lines, searched along a rectified pair's epipolar band.

A rectified pair shares its rows, so the target's contours in the right image lie on the same rows as in the
left, moved along ``u`` by the disparity. Along one straight 3-D line the disparity ``d = f B / Z`` is an affine
function of the image row (``1 / Z`` is affine along a projected line), so the right view's pair is the left
pair moved by ``d(v) = d_a + (d_b - d_a) (v - v_a) / (v_b - v_a)``: two unknowns, the disparities at the pair's
first and last rows. :func:`search_pair` scores every ``(d_a, d_b)`` of a disparity range by the right image's
own gradient across the moved lines (each line with the polarity it has on the left: the pipe against the same
background), coarse then fine, and keeps the best when each of its lines has its own contrast on the right
image. The search is global over the range, not a refinement from a predicted position: the right lines are the
right image's strongest pair of edges of that shape in the band, not wherever the left pose put them.

Pixels are ``(u, v)`` = (col, row) of the rectified images; lines ``(a, b, c)`` with ``a u + b v + c = 0``,
``a^2 + b^2 = 1``, the target on their positive side (:mod:`detect.pipeline`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["BandSearchOptions", "BandPair", "search_pair"]


@dataclass(frozen=True)
class BandSearchOptions:
    """Settings of :func:`search_pair`.

    ``samples``: rows sampled along each line, between ``end_margin`` (fraction of the span) of each end (a cap,
    a cut-off end). ``coarse_step_px``: disparity step of the first search (the gradient is smoothed over the
    step, so no edge falls between two steps), then each line on its own over every pixel within ``fine_px`` of
    the best. ``min_contrast``: each right line's mean gradient across it, with the left line's polarity, at
    least this fraction of the left line's (its own evidence on the right image), that one measured at its
    edge's peak within ``left_window_px`` across the line (the search follows the peaks; the right lines keep
    the left ones' offsets from them). ``max_abs_b``: lines closer to horizontal than this
    (``|a| < sqrt(1 - max_abs_b^2)``) have no measurable disparity along ``u``: no search. ``refine_px``: the
    first pass half-width (px) of the lines' refinement on the right image by the caller
    (:func:`detect.stereo_pipeline.detect_stereo`): they sit within a few px of their edges already, and the
    mono stage's wide pass (for working-resolution lines) can latch onto a neighbouring edge; None: the mono
    stage's. ``max_chi2_per_dof``: for the caller, the four lines (left and found) must agree as one cylinder (its
    silhouette stereo's chi^2 per dof) for the found ones to be kept.
    """

    samples: int = 24  # set: enough rows for a straight edge, few enough for a few ms
    end_margin: float = 0.1  # fraction of the span; set, not tuned
    coarse_step_px: int = 2  # px; set: the Sobel edge's width
    min_contrast: float = 0.5  # fraction of the left line's; set, not tuned
    max_abs_b: float = 0.98  # |b| of a usable line (within ~11 deg of horizontal: none); set, not tuned
    max_chi2_per_dof: float = 4.0  # set, not tuned: the four lines within 2 sigma of one cylinder
    refine_px: float | None = 6.0  # px; tuned on: the lab pair and the cell in coastal water, seed 0
    fine_px: int = 4  # px, each line's own search around the pair's disparities; set, not tuned
    left_window_px: int = 8  # px across the left line where its edge's peak is sought; set, not tuned


@dataclass(frozen=True)
class BandPair:
    """Result of :func:`search_pair`: the right view's two lines (2, 3) (full-resolution px, oriented as the
    left ones), their ends (2, 2, 2) (each line's first and last sampled row), each line's disparities
    ``(d_a, d_b)`` (2, 2) px at the rows ``(v_a, v_b)``, and each right line's contrast as a fraction of the
    left one's."""

    lines: NDArray[np.float64]
    ends: NDArray[np.float64]
    disparity_px: NDArray[np.float64]
    rows: tuple[float, float]
    contrast: tuple[float, float]


def _gradient(image: NDArray[np.uint8], v0: int, v1: int) -> tuple[NDArray, NDArray]:
    """Sobel gradients (u, v) of the gray image's rows ``v0 .. v1 - 1`` (the rows around them read, so the band's
    are those of the whole image)."""
    H = image.shape[0]
    a, b = max(v0 - 1, 0), min(v1 + 1, H)
    gray = _gray(image, a, b)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)[v0 - a : v0 - a + (v1 - v0)]
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)[v0 - a : v0 - a + (v1 - v0)]
    return gx, gy


def _gray(image: NDArray[np.uint8], v0: int, v1: int) -> NDArray[np.float32]:
    """Rows ``v0 .. v1 - 1`` of the image in gray, float32 (only the rows the gradients read)."""
    rows = image[v0:v1]
    g = cv2.cvtColor(rows, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else rows
    return g.astype(np.float32)


def search_pair(
    left_image: NDArray[np.uint8],
    right_image: NDArray[np.uint8],
    lines: NDArray[np.float64],
    ends: NDArray[np.float64],
    d_range: tuple[float, float],
    options: BandSearchOptions | None = None,
) -> BandPair | None:
    """The right view's contour pair of the left view's ``lines`` (2, 3) with ``ends`` (2, 2, 2) (each line's two
    end points, px), searched over the disparities ``d_range`` (px, (low, high)) of the rectified pair.

    Score of a candidate ``(d_a, d_b)``, shared by both lines (one pipe's two sides lie at one depth on each
    row): per line ``j`` the mean over its sampled rows of ``s_j (a_j g_u + b_j g_v)`` at ``(u_j(v) - d(v), v)``
    on the right image, ``g`` its Sobel gradient, ``u_j`` the left line moved onto its edge's peak (the
    strongest mean gradient within ``left_window_px`` across it), ``s_j`` the sign of that left mean (the target
    on the positive side: brighter or darker than its background); divided by the left mean, capped at 1 and
    counted where the right edge peaks across the line, summed over both lines. Then each line alone over
    ``fine_px`` around the best, and the found lines moved back by their left offsets.

    Returns
    -------
    BandPair or None
        None when a line is near-horizontal, the lines' rows do not overlap the image, a left line has no
        contrast, or a right line's contrast at the best candidate is below ``min_contrast`` of its left line's.

    Raises
    ------
    ValueError
        ``lines`` not (2, 3), ``ends`` not (2, 2, 2), or ``d_range`` not low <= high.
    """
    opt = options or BandSearchOptions()
    L = np.asarray(lines, dtype=np.float64)
    E = np.asarray(ends, dtype=np.float64)
    if L.shape != (2, 3) or E.shape != (2, 2, 2):
        raise ValueError(f"lines must be (2, 3) and ends (2, 2, 2), got {L.shape} and {E.shape}")
    d_lo, d_hi = float(d_range[0]), float(d_range[1])
    if not d_lo <= d_hi:
        raise ValueError(f"d_range must be (low, high) px with low <= high, got {d_range}")
    if np.any(np.abs(L[:, 1]) > opt.max_abs_b) or np.any(np.abs(L[:, 0]) < 1e-6):
        return None
    H, W = right_image.shape[:2]
    # Rows sampled on each line, inside its own extent, the end margins left out.
    rows = []
    for j in range(2):
        va, vb = np.sort(E[j, :, 1])
        m = opt.end_margin * (vb - va)
        rows.append(np.linspace(va + m, vb - m, opt.samples))
    V = np.clip(np.rint(np.stack(rows)), 0, H - 1).astype(np.intp)  # (2, K)
    if np.ptp(V) < 2:
        return None
    v0, v1 = int(V.min()), int(V.max()) + 1
    U_left = -(L[:, 1:2] * V + L[:, 2:3]) / L[:, 0:1]  # (2, K) the left lines' u on those rows
    # Polarity and contrast of each line on the left image: the strongest mean gradient across it within
    # ``left_window_px`` along the rows (a refined line sits at the body's extent, not always on the edge's peak).
    w = int(opt.left_window_px)
    lo, hi = max(v0 - w, 0), min(v1 + w, H)
    glx, gly = _gradient(left_image, lo, hi)
    mean_left = np.zeros(2)
    offset = np.zeros(2)  # px along each line's normal from the line to its edge's peak
    for k in range(-w, w + 1):
        ul = np.clip(np.rint(U_left + k * L[:, :1]), 0, W - 1).astype(np.intp)
        vl = np.clip(np.rint(V + k * L[:, 1:2]), lo, hi - 1).astype(np.intp) - lo
        g = (L[:, :1] * glx[vl, ul] + L[:, 1:2] * gly[vl, ul]).mean(axis=1)
        better = np.abs(g) > np.abs(mean_left)
        mean_left = np.where(better, g, mean_left)
        offset = np.where(better, float(k), offset)
    if np.any(np.abs(mean_left) < 1e-3):
        return None
    sign = np.sign(mean_left)
    # The search follows the edges' peaks (the left lines moved onto them); the right lines found are moved
    # back by the same offsets, so they sit where the left ones sit relative to their edges.
    L_peak = L.copy()
    L_peak[:, 2] -= offset
    U_left = -(L_peak[:, 1:2] * V + L_peak[:, 2:3]) / L_peak[:, 0:1]
    # The right image's gradient across each line (its polarity), smoothed along u over the coarse step.
    grx, gry = _gradient(right_image, v0, v1)
    step = max(int(opt.coarse_step_px), 1)
    prof = []
    for j in range(2):
        g = sign[j] * (L[j, 0] * grx + L[j, 1] * gry)
        if step > 1:
            g = cv2.blur(g, (2 * (step // 2) + 1, 1))
        # One zero column either side: a candidate off the image reads 0 (index clipped to -1 .. W, shifted by 1).
        prof.append(np.pad(g, ((0, 0), (1, 1))).ravel())
    va_all, vb_all = float(V.min()), float(V.max())
    T = (V - va_all) / max(vb_all - va_all, 1.0)  # (2, K) in 0..1

    def scores(da: NDArray, db: NDArray) -> NDArray:
        """Mean signed gradient of each candidate (da[i], db[i]) per line: (2, n)."""
        D = da[None, None, :] + (db - da)[None, None, :] * T[:, :, None]  # (2, K, n)
        U = np.rint(U_left[:, :, None] - D)
        np.clip(U, -1, W, out=U)
        idx = U.astype(np.intp) + ((V - v0) * (W + 2) + 1)[:, :, None]  # into the padded rows, flattened
        out = np.empty((2, da.size))
        for j in range(2):
            out[j] = prof[j].take(idx[j]).mean(axis=0, dtype=np.float64)
        return out

    G = np.abs(mean_left)

    # Coarse: every (d_a, d_b) of the grid. A line counts where its right edge peaks across the line (the grid's
    # neighbours one step either way along the shift of both ends score less: not the flank of a stronger edge),
    # with its contrast relative to the left's capped at 1 (a stronger parallel edge near one line must not
    # outvote the other line's absence); ties go to contrasts nearest the left's.
    grid = np.arange(np.floor(d_lo) - step, np.ceil(d_hi) + 1.0 + 2 * step, step)
    n = grid.size
    da, db = (x.ravel() for x in np.meshgrid(grid, grid, indexing="ij"))
    r = (scores(da, db) / G[:, None]).reshape(2, n, n)
    inner = r[:, 1:-1, 1:-1]
    peak = (inner >= r[:, :-2, :-2]) & (inner >= r[:, 2:, 2:]) & (inner > 0)
    closeness = np.abs(np.log(np.maximum(inner, 1e-3))).sum(axis=0)
    value = np.where(peak, np.minimum(inner, 1.0), 0.0).sum(axis=0) - 1e-3 * closeness
    i, j = np.unravel_index(int(np.argmax(value)), value.shape)
    # Fine: each line on its own, every pixel within ``fine_px`` of the pair's disparities, its strongest edge
    # there (the two sides of a pipe seen at a slant sit at slightly different depths on one row).
    w = max(int(opt.fine_px), step)
    fine = np.arange(-w, w + 1, 1.0)
    fa, fb = (x.ravel() for x in np.meshgrid(grid[i + 1] + fine, grid[j + 1] + fine, indexing="ij"))
    sc = scores(fa, fb)
    k = np.argmax(sc, axis=1)
    disp = np.array([[fa[k[0]], fb[k[0]]], [fa[k[1]], fb[k[1]]]])
    contrast = sc[[0, 1], k] / G
    if np.any(contrast < opt.min_contrast):
        return None
    out_lines = np.empty((2, 3))
    out_ends = np.empty((2, 2, 2))
    for j in range(2):
        vj = np.array([rows[j][0], rows[j][-1]])
        dj = disp[j, 0] + (disp[j, 1] - disp[j, 0]) * (vj - va_all) / max(vb_all - va_all, 1.0)
        uj = -(L_peak[j, 1] * vj + L_peak[j, 2]) / L_peak[j, 0] - dj
        p, q = np.array([uj[0], vj[0]]), np.array([uj[1], vj[1]])
        t = (q - p) / max(np.linalg.norm(q - p), 1e-9)
        n = np.array([-t[1], t[0]])
        if n @ L[j, :2] < 0:  # the left line's orientation: the target on the positive side
            n = -n
        out_lines[j] = [n[0], n[1], -n @ p + offset[j]]
        out_ends[j] = [p, q]
    return BandPair(out_lines, out_ends, disp, (va_all, vb_all), (float(contrast[0]), float(contrast[1])))
