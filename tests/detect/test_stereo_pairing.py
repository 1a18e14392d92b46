"""The pair test of candidates seen by both views: a pipe's contours in both views pass it, a contour pair of
another region's disparity fails it, and a shading boundary taken for a contour fails it by the radius."""

from __future__ import annotations

import math

import numpy as np

from detect.geometry import CylinderAxis
from detect.roi import RectangleOptions, ShapeCandidate
from detect.silhouette_stereo import SilhouetteView, contour_lines_in_view
from detect.stereo_pairing import PairingOptions, ViewCandidate, band_polygon_mask, cut_at_caps, pair_candidates

K = np.array([[630.0, 0.0, 319.5], [0.0, 630.0, 239.5], [0.0, 0.0, 1.0]])
T_RIGHT = np.eye(4)
T_RIGHT[0, 3] = -0.1  # the lab cell's 0.1 m baseline
TRUTH = CylinderAxis([0.02, 0.03, 1.3], [0.35, 0.9, 0.25], 0.03, "rect")  # 3 cm pipe at 1.3 m, 25 deg off the rows
D_RANGE = (630.0 * 0.1 / 1.8, 630.0 * 0.1 / 0.8)  # px, depths 0.8-1.8 m


def _ends(lines, T):
    """Each line's extent: the pipe's ends (+-0.2 m along the axis) projected onto it."""
    R, t = T[:3, :3], T[:3, 3]
    P = np.array([TRUTH.point - 0.2 * TRUTH.direction, TRUTH.point + 0.2 * TRUTH.direction]) @ R.T + t
    uv = P @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    return np.stack([uv - (ln @ np.c_[uv, np.ones(2)].T)[:, None] * ln[:2] for ln in lines])


def _candidate(lines, T) -> ViewCandidate:
    view = SilhouetteView(lines, K, T, _ends(lines, T), [0.3, 0.3], [20, 20])
    return ViewCandidate(view, view.ends[0], 1.0, 1.0, True, {})


def _shading_boundary(T):
    """The contour pair with one line replaced by the image of the surface generator facing the camera at the
    pair's middle (fixed on the surface: both views see it at the same place), oriented like the contour."""
    R, t = T[:3, :3], T[:3, 3]
    true = contour_lines_in_view(TRUTH.point, TRUTH.direction, TRUTH.radius, K, T)
    # The generator on the surface towards the left camera (the same 3-D line for both views).
    q = TRUTH.point - (TRUTH.point @ TRUTH.direction) * TRUTH.direction
    g0 = TRUTH.point - TRUTH.radius * q / np.linalg.norm(q)
    x0, x1 = R @ g0 + t, R @ (g0 + TRUTH.direction) + t
    ln = np.cross(K @ x0, K @ x1)
    ln /= np.hypot(ln[0], ln[1])
    if ln[:2] @ true[1, :2] < 0:
        ln = -ln
    return np.stack([true[0], ln])


def test_true_contours_pass_and_give_the_pipe():
    left = _candidate(contour_lines_in_view(TRUTH.point, TRUTH.direction, TRUTH.radius, K, np.eye(4)), np.eye(4))
    right = _candidate(contour_lines_in_view(TRUTH.point, TRUTH.direction, TRUTH.radius, K, T_RIGHT), T_RIGHT)
    (pair,) = pair_candidates([left], [right], D_RANGE, (0.03, 0.001))
    assert pair.row_overlap > 0.99 and pair.chi2_per_dof < 1e-3  # exact lines: one cylinder, no residual
    assert abs(pair.disparity_px - 630.0 * 0.1 / 1.3) < 3.0  # px: f B / Z at the pipe's middle, within its tilt
    assert abs(pair.free_radius - 0.03) < 1e-4
    ax = pair.silhouette.axis
    assert ax.angle_to(TRUTH) < math.radians(0.01) and TRUTH.distance_to(ax.point) < 1e-4
    mask = band_polygon_mask(left.view, (480, 640))
    uv = K @ TRUTH.point
    assert mask[int(uv[1] / uv[2]), int(uv[0] / uv[2])] and 0 < mask.mean() < 0.2


def test_another_regions_contours_fail_the_disparity_and_rows():
    left = _candidate(contour_lines_in_view(TRUTH.point, TRUTH.direction, TRUTH.radius, K, np.eye(4)), np.eye(4))
    lines = contour_lines_in_view(TRUTH.point, TRUTH.direction, TRUTH.radius, K, T_RIGHT)
    far = lines.copy()
    far[:, 2] += 150.0 * lines[:, 0]  # the same shape 150 px to the left: a disparity no depth in range gives
    assert pair_candidates([left], [_candidate(far, T_RIGHT)], D_RANGE, (0.03, 0.001)) == []
    low = _candidate(lines, T_RIGHT)
    shifted = SilhouetteView(low.view.lines, K, T_RIGHT, low.view.ends + [0.0, 120.0], [0.3, 0.3], [20, 20])
    off_rows = ViewCandidate(shifted, shifted.ends[0], 1.0, 1.0, True, {})
    assert pair_candidates([left], [off_rows], D_RANGE, (0.03, 0.001)) == []  # the ends on other rows


def test_a_shading_boundary_in_both_views_fails_by_its_radius():
    left = _candidate(_shading_boundary(np.eye(4)), np.eye(4))
    right = _candidate(_shading_boundary(T_RIGHT), T_RIGHT)
    assert pair_candidates([left], [right], D_RANGE, (0.03, 0.001)) == []
    # Each test alone rejects it: with the known radius the four lines do not reproject (chi^2 per dof ~50 at
    # 0.3 px lines with the 0.6 px bias), and without it the fit finds about half the radius (half a body).
    assert pair_candidates([left], [right], D_RANGE, (0.03, 0.001), PairingOptions(radius_tolerance=10.0)) == []
    loose = PairingOptions(radius_tolerance=10.0, max_chi2_per_dof=1e9)
    (pair,) = pair_candidates([left], [right], D_RANGE, (0.03, 0.001), loose)
    assert pair.chi2_per_dof > 20.0 and pair.free_radius < 0.6 * 0.03
    assert pair_candidates([left], [right], D_RANGE, (0.03, 0.001), PairingOptions(max_chi2_per_dof=1e9)) == []


def test_a_region_refused_for_its_cap_is_judged_over_its_sides_common_span():
    # A horizontal region 100 px long and 30 wide: its sides straight over x 10..70 and 5..75 (common 10..70),
    # the rest of its extent a cap; the weaker side straight on 0.3 of the extent: 0.5 of the common span.
    lines = np.array([[0.0, 1.0, -10.0], [0.0, -1.0, 40.0]])
    segments = np.array([[10.0, 10.0, 70.0, 10.0], [5.0, 40.0, 75.0, 40.0]])

    def region(**kw):
        vals = dict(label=0, area=2800, bbox=(0, 8, 101, 34), lines=lines, segments=segments,
                    rect=((50.0, 25.0), (100.0, 30.0), 0.0), fill=0.9, inside=0.95, aspect=100 / 30, coverage=0.3,
                    passed=False, score=0.0, lines_from="contour")  # fmt: skip
        return ShapeCandidate(**(vals | kw))

    rect = RectangleOptions(min_aspect=1.5, min_side_coverage=0.4)
    (cut,) = cut_at_caps((region(), region(label=1)), rect, (320, 240))  # one region from two cluster groups
    assert cut.passed and cut.score > 0
    assert math.isclose(cut.coverage, 0.3 * 100 / 60)
    assert np.allclose(cut.rect[0], (40.0, 25.0)) and np.allclose(cut.rect[1], (60.0, 30.0))
    # Refused by another test, refused over the common span too, or never refused for its coverage: not cut.
    assert cut_at_caps((region(fill=0.6), region(coverage=0.2), region(coverage=0.5),
                        region(lines_from="hough")), rect, (320, 240)) == []  # fmt: skip
