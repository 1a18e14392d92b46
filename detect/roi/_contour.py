"""Ours: a region's two long sides measured on its contour, the line pair where Hough segments break."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from detect._reductions import median
from detect._reductions import norm as _norm
from detect.roi._lines import LinePairOptions, line_through

_COS_1DEG = np.cos(np.radians(1.0))


def contour_sides(
    contour: NDArray,
    comp: NDArray[np.uint8],
    border: tuple[int, int, int, int],
    opt: LinePairOptions,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float] | None:
    """The two long sides of a region measured on its contour (ours, ``LineSource.CONTOUR``).

    The axis direction starts from the region's second moments. Along it, in bins of ``side_bin_px``, the
    outermost contour point on each side of the axis is that side's silhouette point; a robust line fit
    (Huber, then the points within ``side_tol_px``) gives each side's line, and the share of bins whose
    point lies on the line is that side's coverage. The direction is then re-taken from the two lines and
    the measurement repeated once. Unlike Hough segments on a wiggly working-resolution contour, the
    coverage adds up every straight piece of a side, so a pipe whose edge is broken by sand texture or
    shading keeps a coverage near 1 while a stone's curved outline stays low.

    The sides are also rejected when fewer than a quarter of the bins (at least 4) hold a point off the border,
    when a side runs within ``border_px`` of the image border, or when they are more than ``angle_tol_deg``
    apart.

    Parameters
    ----------
    contour : (N, 1, 2) int
        The region's outer contour, crop pixels.
    comp : (h, w) uint8
        The region's crop.
    border : (x0, y0, x1, y1)
        The image border in crop pixels: silhouette points on it are a cut, not an edge; their bins are left
        out of the fit but count in the coverage.

    Returns
    -------
    ``(lines (2, 3), pair (2, 4), coverage)``: the normalised lines, the inlier extent of each as a segment
    ``(x1, y1, x2, y2)``, and the smaller side's coverage (0..1); None when the sides are not found.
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
        rel = pts - centroid
        a_d = rel @ direction
        a_n = rel @ normal
        lo, hi = float(a_d.min()), float(a_d.max())
        nb = max(int((hi - lo) / opt.side_bin_px), 4)
        b = np.minimum(((a_d - lo) / max(hi - lo, 1e-9) * nb).astype(int), nb - 1)
        fits = []
        for sign in (-1.0, 1.0):
            out = sign * a_n
            side = np.flatnonzero(out > 0)
            if len(side) < 4:
                return None
            # Outermost point of this side per bin: the last of its bin sorted by (bin, out), ties in index order
            # (a stable sort of this side's points alone).
            order = side[np.lexsort((out[side], b[side]))]
            bo = b[order]
            last = np.empty(len(bo), bool)
            np.not_equal(bo[1:], bo[:-1], out=last[:-1])
            last[-1] = True
            sel = order[last]
            n_bins = len(sel)  # a side along the image border is cut, not straight: its bins still count
            sel = sel[~cut[sel]]
            if len(sel) < max(4, nb // 4):
                return None
            q = pts[sel]
            off = out[sel]
            med = float(median(off))
            near = np.abs(off - med) <= max(opt.side_tol_px * 2.0, 0.15 * med)
            if np.count_nonzero(near) < 3:
                return None
            vx, vy, px, py = cv2.fitLine(q[near].astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
            ln = line_through(np.array([px, py]), np.array([vx, vy]))
            res = np.abs(q @ ln[:2] + ln[2])
            inl = res <= opt.side_tol_px
            if np.count_nonzero(inl) >= 3:
                vx, vy, px, py = cv2.fitLine(q[inl].astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
                ln = line_through(np.array([px, py]), np.array([vx, vy]))
                inl = np.abs(q @ ln[:2] + ln[2]) <= opt.side_tol_px
            n_inl = np.count_nonzero(inl)
            cover = float(n_inl / n_bins)
            on = q[inl] if n_inl else q
            along = on @ direction
            dl = np.array([ln[1], -ln[0]])
            if dl @ direction < 0:
                dl = -dl
            foot = on[0]
            foot = foot - (foot @ ln[:2] + ln[2]) * ln[:2]
            at = foot @ direction
            a0 = float(along.min() - at)
            a1 = float(along.max() - at)
            m = max(dl @ direction, 1e-9)
            seg = np.concatenate((foot + a0 * dl / m, foot + a1 * dl / m))
            # A side running along the image border is the border's line (vignetting, a blurred residual), not
            # an object's edge (tested as soon as the side is found: the other side is not needed then).
            x_a, y_a, x_b, y_b = seg.tolist()  # Python floats: the same differences, without numpy scalars
            for lo_b, hi_b, c_a, c_b in ((bx0, bx1, x_a, x_b), (by0, by1, y_a, y_b)):
                if (
                    max(abs(c_a - lo_b), abs(c_b - lo_b)) <= opt.border_px
                    or max(abs(c_a - hi_b), abs(c_b - hi_b)) <= opt.border_px
                ):
                    return None
            fits.append((ln, seg, cover, dl))
        d0, d1 = fits[0][3], fits[1][3]
        if float(np.degrees(np.arccos(min(max(d0 @ d1, -1.0), 1.0)))) > opt.angle_tol_deg:
            return None
        result = (np.array([f[0] for f in fits]), np.array([f[1] for f in fits]), min(f[2] for f in fits))
        new_dir = (d0 + d1) / _norm(d0 + d1)
        if abs(float(new_dir @ direction)) > _COS_1DEG:
            break  # the moments' axis was already the sides' direction: a second pass changes nothing
        direction = new_dir
    return result
