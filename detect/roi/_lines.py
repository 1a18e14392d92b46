"""Where ROI_shape's two lines come from: the options of the two line-pair sources and their shared helpers."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detect._reductions import norm as _norm


class LineSource(enum.Enum):
    """The line pair of a region.

    HOUGH: the paper's pair of parallel probabilistic-Hough segments on the region's contour.
    CONTOUR: ours, the region's two long sides measured on its contour (robust to outlines that wiggle by a
    pixel or two and break every long Hough segment: texture, shading, close-up views).
    HYBRID: ours, the Hough pair on every region, then the contour sides of the regions without a passing pair
    only when no region passed (a Hough-confirmed pair ranks first; the skipped regions can still be measured
    with :func:`detect.roi.measure_skipped_sides`).
    """

    HOUGH = "hough"
    CONTOUR = "contour"
    HYBRID = "hybrid"


@dataclass(frozen=True)
class LinePairOptions:
    """Options of the two line-pair sources (pixels of the image as processed).

    Defaults: ours, tuned on: table2 seed 0, the lab-cell wrist views and the 46 EUVP photos; the Hough knobs
    are the paper's method with our values.

    Attributes
    ----------
    source : LineSource
    angle_tol_deg : float
        Two segments (sides) are parallel within this angle; also the width of the angle-histogram bins.
    hough_threshold : int
        ``cv2.HoughLinesP`` votes.
    min_segment_fraction : float
        Minimum Hough segment length as a share of the region's longest side.
    max_line_gap_px : int
        Hough gap, px; the gap is ``line_gap_fraction`` of the longest side, clamped to 1..3 times this.
    line_gap_fraction : float
        Share of the region's longest side (0: the gap is ``max_line_gap_px``).
    side_bin_px : float
        CONTOUR: bin length along the axis.
    side_tol_px : float
        CONTOUR: distance within which a side's outermost point counts as on its line.
    border_px : float
        CONTOUR: a side within this distance of the image border along its length is rejected (the border's cut
        or vignetting, not an object's edge).
    """

    source: LineSource = LineSource.HYBRID
    angle_tol_deg: float = 6.0
    hough_threshold: int = 10
    min_segment_fraction: float = 0.25
    max_line_gap_px: int = 4
    line_gap_fraction: float = 0.0
    side_bin_px: float = 1.0
    side_tol_px: float = 1.5
    border_px: float = 3.0


def line_through(p: NDArray, direction: NDArray) -> NDArray[np.float64]:
    """The normalised line (3,) through the (2,) pixel ``p`` along the (2,) ``direction``."""
    n = np.array([-direction[1], direction[0]])
    n /= _norm(n)
    return np.array([n[0], n[1], -(n @ p)])


def angle_diff_deg(a: NDArray | float, b: float) -> NDArray:
    """Difference of undirected angles (deg, period 180) in 0..90."""
    d = np.abs(np.asarray(a) - b) % 180.0
    return np.minimum(d, 180.0 - d)
