"""The paper's line pair: two parallel probabilistic-Hough segments on a region's contour."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from detect.roi._lines import LinePairOptions, angle_diff_deg, line_through


def hough_pair(
    comp: NDArray[np.uint8],
    contour: NDArray,
    border: tuple[int, int, int, int],
    longest: float,
    min_width_px: float,
    opt: LinePairOptions,
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The paper's pair of parallel segments of a region.

    Probabilistic Hough on the contour (contour pixels on the image border left out: the border's cut is
    straight), the dominant direction of the length-weighted angle histogram, its longest segment and the
    longest parallel one at least ``min_width_px`` away, each line refined by least squares on the contour
    points near it (Hough is quantized to 1 px and 1 deg).

    Parameters
    ----------
    comp : (h, w) uint8
        The region's crop; ``contour`` (N, 1, 2) its outer contour, crop pixels.
    border : (x0, y0, x1, y1)
        The image border in crop pixels.
    longest : float
        px, the long side of the region's minimum-area rectangle.

    Returns
    -------
    ``(lines (2, 3), pair (2, 4))``: the two normalised lines and their segments ``(x1, y1, x2, y2)``, crop
    pixels; None when no parallel pair exists.
    """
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
    min_len = max(opt.min_segment_fraction * longest, 2.0 * min_width_px)
    # Gaps scale with the region: a long pipe's edge is broken by snow and stones more often.
    gap = int(round(min(max(opt.max_line_gap_px, opt.line_gap_fraction * longest), 3 * opt.max_line_gap_px)))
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
    smooth = hist + np.concatenate((hist[-1:], hist[:-1])) + np.concatenate((hist[1:], hist[:1]))  # np.roll +1, -1
    peak = int(np.argmax(smooth))
    peak_angle = (peak + 0.5) * 180.0 / nbins

    near = np.flatnonzero(angle_diff_deg(angles, peak_angle) <= 1.5 * opt.angle_tol_deg)
    if len(near) < 2:
        return None
    order = near[np.argsort(-lengths[near])]
    s1 = order[0]
    d1 = vec[s1] / lengths[s1]
    line1 = line_through(segs[s1, :2], d1)
    s2 = None
    for j in order[1:]:
        mid = (segs[j, :2] + segs[j, 2:]) / 2.0
        parallel = angle_diff_deg(angles[j], angles[s1]) <= opt.angle_tol_deg
        if abs(line1 @ np.array([*mid, 1.0])) >= min_width_px and parallel:
            s2 = j
            break
    if s2 is None:
        return None
    pts = contour.reshape(-1, 2).astype(np.float64)
    lines = []
    for s in (s1, s2):
        d = vec[s] / lengths[s]
        ln = line_through(segs[s, :2], d)
        along = (pts - segs[s, :2]) @ d
        sel = (np.abs(pts @ ln[:2] + ln[2]) <= 1.5) & (along >= -1) & (along <= lengths[s] + 1)
        if sel.sum() >= 5:
            vx, vy, px, py = cv2.fitLine(pts[sel].astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
            ln = line_through(np.array([px, py]), np.array([vx, vy]))
        lines.append(ln)
    return np.array(lines), segs[[s1, s2]]
