"""Silhouette stereo on analytic contour lines: exact recovery, covariance that matches the scatter, the mono pose
as its one-view case, degenerate geometry reported, bad input refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detect.fusion import chart_coordinates
from detect.geometry import CylinderAxis, mono_pose, silhouette_lines
from detect.silhouette_stereo import (
    SilhouetteStereoOptions,
    SilhouetteView,
    axis_chart,
    chart_basis,
    epipolar_angle,
    silhouette_stereo,
    without_outlier_line,
)

K = np.array([[630.0, 0.0, 320.0], [0.0, 630.0, 240.0], [0.0, 0.0, 1.0]])
B = 0.1  # m, the lab cell's baseline
T_LEFT = np.eye(4)
T_RIGHT = np.eye(4)
T_RIGHT[0, 3] = -B  # rectified right camera at +B on x
SIGMA = 0.3  # px, edge-point spread
N_POINTS = 12.0


def _project(P, T):
    X = P @ T[:3, :3].T + T[:3, 3]
    x = X @ K.T
    return x[:, :2] / x[:, 2:]


def _view(axis: CylinderAxis, T, rng=None, length=0.4, tilt_px=0.0) -> SilhouetteView:
    """The cylinder's true contour lines in a view, perturbed as a line fit through N_POINTS edge points of
    spread SIGMA would be (offset at the middle and slope over the extent, independently), plus a systematic
    tilt of ``tilt_px`` (1 sigma, px between the ends) the edge points' spread does not show."""
    R, t = T[:3, :3], T[:3, 3]
    lines = silhouette_lines(R @ axis.point + t, R @ axis.direction, axis.radius, K)
    ends = _project(np.array([axis.point - length / 2 * axis.direction, axis.point + length / 2 * axis.direction]), T)
    if rng is not None:
        mid = ends.mean(axis=0)
        span = float(np.linalg.norm(ends[1] - ends[0]))
        for j in range(2):
            off = lines[j, :2] @ mid + lines[j, 2] + rng.normal(0, SIGMA / math.sqrt(N_POINTS))
            th = rng.normal(0, math.hypot(SIGMA * math.sqrt(12 / N_POINTS), tilt_px) / span)
            c, s = math.cos(th), math.sin(th)
            ab = np.array([c * lines[j, 0] - s * lines[j, 1], s * lines[j, 0] + c * lines[j, 1]])
            lines[j] = [ab[0], ab[1], off - ab @ mid]
    return SilhouetteView(lines, K, T, np.stack([ends, ends]), [SIGMA, SIGMA], [N_POINTS, N_POINTS])


def _axis(yaw: float, tilt: float = 0.2, r: float = 0.03) -> CylinderAxis:
    a = np.array([math.cos(yaw), math.sin(yaw), tilt])
    return CylinderAxis([0.05, 0.1, 1.3], a, r, "rect")


def _chart_error(est: CylinderAxis, truth: CylinderAxis) -> np.ndarray:
    """Truth minus estimate in the estimate's chart (the fusion's coordinates)."""
    return chart_coordinates(truth, est)


@pytest.mark.parametrize("yaw_deg", [30.0, 70.0, 120.0])
def test_exact_lines_give_the_exact_cylinder(yaw_deg):
    truth = _axis(math.radians(yaw_deg))
    res = silhouette_stereo([_view(truth, T_LEFT), _view(truth, T_RIGHT)], frame="rect")
    assert res.axis is not None and not res.degenerate, res.message
    assert res.axis.angle_to(truth) < 1e-7
    assert truth.distance_to(res.axis.point) < 1e-7  # m
    assert res.axis.radius == pytest.approx(truth.radius, abs=1e-8)
    assert res.chi2 < 1e-6 and res.dof == 3
    # The closed form alone is already exact on exact planes.
    assert res.closed_form.angle_to(truth) < 1e-7 and truth.distance_to(res.closed_form.point) < 1e-7


@pytest.mark.parametrize("tilt_px", [0.0, 0.6])
def test_covariance_matches_the_scatter(tilt_px):
    """Over noisy repetitions the normalised squared chart error averages 5 (its dof) when the covariance is
    right; an over- or under-confident covariance is off by its squared factor. Lines with a systematic tilt
    are covered when ``edge_tilt_px`` says so (the fit and its chi^2 unchanged), and not without it."""
    rng = np.random.default_rng(3)
    truth = _axis(math.radians(60.0))
    # The simulated lines have the line-fit noise and the tilt only.
    told = SilhouetteStereoOptions(edge_bias_px=0.0, edge_tilt_px=tilt_px)
    blind = SilhouetteStereoOptions(edge_bias_px=0.0, edge_tilt_px=0.0)
    m2, m2_blind = [], []
    for _ in range(60):
        views = [_view(truth, T_LEFT, rng, tilt_px=tilt_px), _view(truth, T_RIGHT, rng, tilt_px=tilt_px)]
        res, res_blind = silhouette_stereo(views, told), silhouette_stereo(views, blind)
        assert res.axis.angle_to(res_blind.axis) < 1e-7 and res.chi2 == pytest.approx(res_blind.chi2)
        e = _chart_error(res.axis, truth)
        # Undo the chi2/dof inflation: this test checks the information matrix itself.
        cov = res.covariance / max(1.0, res.chi2 / res.dof)
        cov_blind = res_blind.covariance / max(1.0, res.chi2 / res.dof)
        m2.append(float(e @ np.linalg.solve(cov, e)))
        m2_blind.append(float(e @ np.linalg.solve(cov_blind, e)))
    # Mean of 60 chi2(5) draws: 5 +- 0.41 (1 sigma); 1.5x over- or under-confidence moves it to 2.2 or 11.
    assert 3.5 < np.mean(m2) < 7.0, np.mean(m2)
    if tilt_px > 0:
        assert np.mean(m2_blind) > 8.0, np.mean(m2_blind)  # the tilt unmodelled: over-confident


def test_an_edge_bias_shared_by_both_views_is_expected():
    """Both views see one side's edge 0.9 px inside the pipe (its shading): with the shared-bias model the
    chi^2 stays small and the prediction covers the error, while the same shift in one view only would not
    be a shared bias and raises the chi^2."""
    truth = _axis(math.radians(60.0))
    views = [_view(truth, T) for T in (T_LEFT, T_RIGHT)]

    def shifted(v, dc):
        lines = v.lines.copy()
        k = int(np.argmax(lines[:, 0]))  # the same physical side in both views (the near-identical geometry)
        lines[k, 2] -= dc  # the line moves dc px towards the target (its positive side)
        return SilhouetteView(lines, v.K, v.T_cam_ref, v.ends, v.sigma_px, v.n_points)

    both = silhouette_stereo([shifted(v, 0.9) for v in views])
    one = silhouette_stereo([shifted(views[0], 0.9), views[1]])
    assert both.chi2 < 3.0 < one.chi2
    assert truth.distance_to(both.axis.point) < 2 * both.sigma_offset
    assert abs(both.axis.radius - truth.radius) < 2 * both.sigma_radius


def test_one_view_with_the_radius_is_the_mono_pose():
    truth = _axis(math.radians(40.0))
    v = _view(truth, T_LEFT)
    mono = mono_pose(v.lines, K, truth.radius)
    res = silhouette_stereo([v], radius_prior=(truth.radius, 1e-6))
    assert res.degenerate and not np.isfinite(res.epipolar_angle_deg)
    assert res.axis.angle_to(mono.axis) < 1e-7
    assert mono.axis.distance_to(res.axis.point) < 1e-7
    assert res.sigma_offset > 1e-4  # one view: depth from the width, mm-level at 1.3 m even with exact lines


def test_axis_along_the_baseline_is_degenerate():
    truth = CylinderAxis([0.05, 0.1, 1.3], [1.0, 0.0, 0.0], 0.03, "rect")  # a horizontal pipe in a rectified pair
    assert epipolar_angle(truth.point, truth.direction, np.zeros(3), [B, 0.0, 0.0]) == pytest.approx(0.0)
    views = [_view(truth, T_LEFT), _view(truth, T_RIGHT)]
    opt = SilhouetteStereoOptions(edge_bias_px=0.0)  # the geometry alone: line-fit noise, no edge bias
    res = silhouette_stereo(views, opt)
    assert res.degenerate
    # Without the radius the depth along the baseline is unobserved: no estimate, or one that says so.
    assert res.axis is None or res.sigma_offset > 0.05, res.message
    # A known radius gives depth from the width: a confident estimate again, near the truth.
    res_r = silhouette_stereo(views, opt, radius_prior=(truth.radius, 1e-4))
    assert res_r.degenerate and res_r.axis is not None
    assert truth.distance_to(res_r.axis.point) < 1e-6 and res_r.sigma_offset < 0.01


def test_near_epipolar_axis_is_flagged_and_uncertain():
    far = silhouette_stereo([_view(_axis(math.radians(60.0)), T) for T in (T_LEFT, T_RIGHT)])
    near = silhouette_stereo([_view(_axis(math.radians(4.0), tilt=0.0), T) for T in (T_LEFT, T_RIGHT)])
    assert not far.degenerate and near.degenerate
    assert near.epipolar_angle_deg < 10.0 < far.epipolar_angle_deg
    assert near.sigma_offset > 5 * far.sigma_offset  # depth error ~ 1 / sin(angle to the epipolar plane)


def test_chart_round_trip():
    a = _axis(1.0)
    E = chart_basis(a.direction)
    assert np.allclose(E @ E.T, np.eye(2)) and np.allclose(E @ a.direction, 0.0)
    p, d, r = axis_chart(a, np.zeros(5), E)
    assert np.allclose(p, a.point) and np.allclose(d, a.direction) and r == a.radius


def test_bad_input():
    truth = _axis(1.0)
    v = _view(truth, T_LEFT)
    with pytest.raises(ValueError, match="empty"):
        silhouette_stereo([])
    with pytest.raises(ValueError, match="radius_prior"):
        silhouette_stereo([v])
    with pytest.raises(ValueError, match="radius_prior"):
        silhouette_stereo([v], radius_prior=(-0.03, 0.001))
    with pytest.raises(ValueError, match="ends"):
        SilhouetteView(v.lines, K, T_LEFT, np.zeros((2, 2)), [0.3, 0.3], [12, 12])
    with pytest.raises(ValueError, match="sigma_px"):
        SilhouetteView(v.lines, K, T_LEFT, v.ends, [0.0, 0.3], [12, 12])
    with pytest.raises(ValueError, match="shape"):
        SilhouetteView(np.zeros((3, 3)), K, T_LEFT, v.ends, [0.3, 0.3], [12, 12])


def test_without_outlier_line_refuses_a_shadow_edge_and_keeps_a_true_pair():
    """A cast shadow's edge taken for one contour (the line moved 8 px off the body and tilted 3 deg, as on the
    cell in coastal water) is the one line the other three contradict: refused, the axis back within the Fig. 7
    criteria; with four true lines nothing is refused."""
    truth = _axis(math.radians(30.0), r=0.06)
    rng = np.random.default_rng(3)
    left, right = _view(truth, T_LEFT, rng), _view(truth, T_RIGHT, rng)
    prior = (truth.radius, 0.001)
    clean = silhouette_stereo([left, right], radius_prior=prior, frame="rect")
    same, dropped = without_outlier_line([left, right], clean, radius_prior=prior, frame="rect")
    assert dropped is None and same is clean
    L = left.lines.copy()
    mid = left.ends[1].mean(axis=0)
    th = math.radians(3.0)
    c, s = math.cos(th), math.sin(th)
    ab = np.array([c * L[1, 0] - s * L[1, 1], s * L[1, 0] + c * L[1, 1]])
    L[1] = [ab[0], ab[1], (L[1, :2] @ mid + L[1, 2] + 8.0) - ab @ mid]  # 8 px outward at its middle, tilted
    shadowed = SilhouetteView(L, K, T_LEFT, left.ends, left.sigma_px, left.n_points)
    full = silhouette_stereo([shadowed, right], radius_prior=prior, frame="rect")
    assert math.degrees(full.axis.angle_to(truth)) > 5.0 or full.axis.distance_to(truth.point) > 0.02
    got, dropped = without_outlier_line([shadowed, right], full, radius_prior=prior, frame="rect")
    assert dropped == (0, 1)
    assert math.degrees(got.axis.angle_to(truth)) < 2.0
    assert got.axis.distance_to(truth.point) < 0.02
    assert abs(got.axis.radius - truth.radius) < 0.002


def test_a_view_with_other_spreads_fits_as_a_view_built_with_them():
    """``SilhouetteView.with_spread`` (no second check of the geometry) gives the fit of a view built afresh with
    those spreads; bad spreads are refused as by the constructor."""
    truth = _axis(math.radians(50.0))
    left, right = _view(truth, T_LEFT, np.random.default_rng(4)), _view(truth, T_RIGHT, np.random.default_rng(5))
    sig = [0.8, 2.5]
    built = SilhouetteView(right.lines, K, T_RIGHT, right.ends, sig, right.n_points, 0.4)
    moved = right.with_spread(sig, 0.4)
    a = silhouette_stereo([left, built], frame="rect")
    b = silhouette_stereo([left, moved], frame="rect")
    assert a.axis is not None and b.axis is not None
    assert b.axis.angle_to(a.axis) < 1e-9 and np.linalg.norm(b.axis.point - a.axis.point) < 1e-9
    # The constructor projects the extents onto the lines again (a change in the last bits), which the forward
    # differences of the covariance's Jacobian see at ~1e-8.
    assert np.allclose(b.covariance, a.covariance, rtol=1e-6, atol=0) and b.chi2 == pytest.approx(a.chi2, rel=1e-6)
    assert np.array_equal(moved.sigma_px, sig) and moved.bias_px == 0.4 and right.bias_px == 0.0
    with pytest.raises(ValueError, match="sigma_px"):
        right.with_spread([0.5, 0.0])
    with pytest.raises(ValueError, match="bias_px"):
        right.with_spread([0.5, 0.5], -1.0)
