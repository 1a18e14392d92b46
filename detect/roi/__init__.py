"""Regions of interest and the shape-based target decision (Oleari et al., MARIS, Sec. on ROI detection and
shape segmentation; Tables I-II).

Pure functions on (H, W[, 3]) arrays; pixels ``(u, v)`` = (col, row), lines ``(a, b, c)`` with
``a u + b v + c = 0``, ``a^2 + b^2 = 1``.

* :func:`quantize_hue`, :func:`roi_area` (paper): per quantized hue level the convex hull of its (possibly
  disconnected) pixels, kept when it covers less than ``max_fraction`` of the image;
  :func:`roi_color` (paper): pixels within a CIELAB distance of a known target colour.
* :func:`roi_shape`: the features (:func:`shape_features`: the paper's hue or our background residual, and
  optionally the gradient magnitude), K-means (:func:`kmeans_histogram`, ours: on the feature histogram, the
  same minimiser at a cost independent of the image size; :func:`kmeans_pixels`, the paper's per-pixel
  ``cv2.kmeans``), connected regions, a line pair per region (the paper's two parallel Hough segments, or ours:
  the region's two long sides measured on its contour) and the rotated-rectangle test that decides whether a
  target is present. :func:`measure_skipped_sides` is the explicit second step of the hybrid line pair.
* :func:`segment_pairs` (ours): a second region source, pairs of long near-parallel edge segments
  (:func:`edge_segments`) as :class:`ShapeCandidate` bands, for a pipe that no colour cluster holds whole;
  :func:`cluster_unions` (ours): unions of touching fragments of different clusters, rectangle-tested.

Where we differ from the paper on purpose: the residual features cluster only the pixels that stand out from
their local background; clusters of one colour are also tested together; the masks are opened before
labelling so thin bridges to the background do not merge regions; the rectangle test also checks elongation,
that the region stays inside the band of its two lines and that its surroundings are not cluttered, which
removes most of the paper's false positives (rocks, boxes); collinear fragments of one colour whose gap an
occluder fills (a fish or a weed in front of the pipe) are also tested joined (:func:`join_fragments`).
"""

from detect.roi._features import ColorFeature, FeatureOptions, Features, shape_features
from detect.roi._hue import GRAY_BGR, ORANGE_BGR, RoiOptions, quantize_hue, roi_area, roi_color
from detect.roi._kmeans import ClusterOptions, KMeans, cluster_groups, kmeans_histogram, kmeans_pixels
from detect.roi._lines import LinePairOptions, LineSource
from detect.roi._rectangle import RectangleOptions, ShapeCandidate, rectangle_test
from detect.roi._segments import SegmentOptions, edge_segments, segment_pairs
from detect.roi._shape import (
    JoinOptions,
    RegionOptions,
    ShapeOptions,
    ShapeResult,
    SkippedRegion,
    join_fragments,
    measure_skipped_sides,
    roi_shape,
)
from detect.roi._unions import UnionOptions, cluster_unions

__all__ = [
    "ORANGE_BGR",
    "GRAY_BGR",
    "RoiOptions",
    "quantize_hue",
    "roi_area",
    "roi_color",
    "ColorFeature",
    "FeatureOptions",
    "Features",
    "shape_features",
    "KMeans",
    "ClusterOptions",
    "kmeans_histogram",
    "kmeans_pixels",
    "cluster_groups",
    "LineSource",
    "LinePairOptions",
    "RectangleOptions",
    "rectangle_test",
    "RegionOptions",
    "JoinOptions",
    "join_fragments",
    "ShapeOptions",
    "ShapeCandidate",
    "ShapeResult",
    "SkippedRegion",
    "roi_shape",
    "measure_skipped_sides",
    "SegmentOptions",
    "edge_segments",
    "segment_pairs",
    "UnionOptions",
    "cluster_unions",
]
