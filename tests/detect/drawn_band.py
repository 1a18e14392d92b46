"""A straight band drawn with supersampled coverage, the drawn pipe of the line-accuracy tests (not a test module).

4 x 4 samples per pixel put each edge where an antialiased edge would be, so a detected line can be checked
against the true one to a fraction of a pixel.
"""

from __future__ import annotations

import math

import numpy as np


def band_coverage(
    size: tuple[int, int], centre: np.ndarray, angle: float, length: float, width: float
) -> tuple[np.ndarray, np.ndarray]:
    """(coverage (H, W) float64 in 0..1, the true edge lines (2, 3) with the band on their positive side) of a
    ``length`` x ``width`` px band centred at ``centre`` (u, v) px along ``angle`` rad; ``size`` is (W, H)."""
    W, H = size
    c = np.asarray(centre, dtype=np.float64)
    d, n = np.array([math.cos(angle), math.sin(angle)]), np.array([-math.sin(angle), math.cos(angle)])
    sub = (np.arange(4) + 0.5) / 4 - 0.5
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    cover = np.zeros((H, W))
    for dy in sub:
        for dx in sub:
            P = np.stack([uu + dx - c[0], vv + dy - c[1]], axis=-1)
            cover += ((np.abs(P @ d) <= length / 2) & (np.abs(P @ n) <= width / 2)) / 16
    truth = np.array([[n[0], n[1], -(n @ c) + width / 2], [-n[0], -n[1], n @ c + width / 2]])
    return cover, truth
