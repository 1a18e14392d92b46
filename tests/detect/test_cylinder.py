"""Cylinder model (Eqs. 3-5) and the RANSAC / PSO / DE estimators, on synthetic truth and PCL's mug cloud."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from detect.cylinder import (
    CylinderCriterion,
    CylinderFit,
    DEOptions,
    LocalConsensusOptions,
    PSOOptions,
    RansacOptions,
    cylinder_distances,
    cylinder_pose,
    euclidean_distance,
    fit_cylinder,
    inlier_mask,
    normal_angle,
)
from detect.cylinder._chart import _Chart, _frame_with_first
from detect.cylinder._model import _arccos_fast
from detect.evaluation.pose import axis_errors, make_synthetic_cloud
from detect.geometry import CylinderAxis

# PCL 1.13 on the mug (tests/data/pcl-mug/SOURCE.md): SACMODEL_CYLINDER, threshold 0.05, normal weight 0.1.
PCL_AXIS_POINT = np.array([0.05197066, 0.1726559, 0.834861])
PCL_AXIS = np.array([0.02290129, -0.8367437, -0.5471157])
PCL_RADIUS = 0.03876456
PCL_INLIERS = 11479
MUG = CylinderCriterion(distance_threshold=0.05, normal_weight=0.1, radius_range=(0.0, 0.1))  # PCL's tutorial
# With the local consensus: it competes on PCL's inlier count.
MUG_OPTIONS = {
    "ransac": RansacOptions(local_consensus=LocalConsensusOptions()),
    "pso": PSOOptions(local_consensus=LocalConsensusOptions()),
    "de": DEOptions(local_consensus=LocalConsensusOptions()),
}
SYNTH = CylinderCriterion(distance_threshold=0.005, radius_range=(0.01, 0.1))


MUG_DIR = Path(__file__).resolve().parents[1] / "data" / "pcl-mug"


@pytest.fixture(scope="module")
def mug():
    """The 23843 points + k=50 normals PCL's cylinder RANSAC saw, and PCL's inlier indices."""
    data = np.loadtxt(MUG_DIR / "mug_cylinder_stage_input_full.xyzn")
    inliers = np.loadtxt(MUG_DIR / "mug_pcl_cylinder_inliers_full.txt", dtype=np.int64)
    return data[:, :3], data[:, 3:], inliers


def _angle_deg(a, b) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(a, b)) / np.linalg.norm(a) / np.linalg.norm(b)))))


# ------------------------------------------------------------------------------------------------ distances
def test_euclidean_distance_eq3_is_distance_to_surface():
    # Axis = z through (1, 2, 0), r = 0.5: points at radial distance 0.2, 0.5, 2.0 from the axis.
    P = np.array([[1.2, 2.0, 5.0], [1.0, 2.5, -3.0], [-1.0, 2.0, 0.0]])
    d = euclidean_distance(P, [1.0, 2.0, 7.0], [0.0, 0.0, 3.0], 0.5)  # non-unit c_d: Eq. 3 divides by ||c_d||
    np.testing.assert_allclose(d, [0.3, 0.0, 1.5], atol=1e-12)


def test_normal_angle_eq4_folded_to_half_pi():
    P = np.array([[1.0, 0.0, 0.0]] * 4)
    N = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    ang = normal_angle(P, N, [0, 0, 0], [0, 0, 1])
    # Inward and outward normals are the same line (0); tangent is pi/2; 45 deg stays 45 deg.
    np.testing.assert_allclose(ang, [0.0, 0.0, math.pi / 2, math.pi / 4], atol=1e-7)


def test_eq5_weight_is_on_the_angle_like_pcl():
    P = np.array([[1.1, 0.0, 0.0]])
    N = np.array([[0.0, 1.0, 0.0]])  # tangent: d_N = pi/2
    d = cylinder_distances(P, N, [0, 0, 0], [0, 0, 1], 1.0, normal_weight=0.25)
    np.testing.assert_allclose(d, [0.75 * 0.1 + 0.25 * math.pi / 2])
    assert cylinder_distances(P, None, [0, 0, 0], [0, 0, 1], 1.0)[0] == pytest.approx(0.1)


def test_inlier_criterion_reproduces_pcl_inlier_set_exactly(mug):
    P, N, pcl = mug
    m = inlier_mask(P, N, PCL_AXIS_POINT, PCL_AXIS, PCL_RADIUS, 0.05, 0.1)
    assert np.array_equal(np.flatnonzero(m), np.sort(pcl))


# ------------------------------------------------------------------------------------------------ synthetic
@pytest.mark.parametrize("method", ["ransac", "pso", "de"])
def test_fit_recovers_synthetic_cylinder(method):
    rng = np.random.default_rng(7)
    # Normal noise 1.5 deg per component: w * d_N ~ 0.004 stays inside the 0.01 threshold for most points.
    c = make_synthetic_cloud(rng, n_cylinder=3000, n_plane=1500, n_clutter=300, noise=0.001, normal_noise_deg=1.5)
    crit = CylinderCriterion(distance_threshold=0.01, radius_range=(0.01, 0.1))
    fit = fit_cylinder(c.points, c.normals, method, crit, seed=1, frame="camera")
    e = axis_errors(fit.axis, c.truth)
    # 1 mm point noise on 3000 surface points: the axis is pinned to well under a degree / a few mm.
    assert math.degrees(e.angle) < 1.0
    assert e.offset < 0.003
    assert e.radius < 0.002
    assert fit.reliable and fit.message == "ok"
    # Its inliers are the cylinder's points (the touching floor line adds a few).
    on = np.zeros(len(c.points), bool)
    on[fit.inliers] = True
    assert np.count_nonzero(on & c.on_cylinder) > 0.9 * c.on_cylinder.sum()
    assert np.count_nonzero(on & ~c.on_cylinder) < 0.1 * c.on_cylinder.sum()
    assert fit.fitness == pytest.approx(fit.n_inliers / len(c.points))
    assert abs(np.linalg.norm(fit.axis_dir) - 1) < 1e-12
    assert isinstance(fit.axis, CylinderAxis) and fit.axis.frame == "camera" and fit.axis_point is fit.axis.point
    assert fit.criterion is crit and fit.method == method


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), arc=st.floats(100.0, 300.0), radius=st.floats(0.015, 0.08))
def test_ransac_property_random_poses(seed, arc, radius):
    c = make_synthetic_cloud(
        np.random.default_rng(seed), n_cylinder=2000, n_plane=1000, n_clutter=200, radius=radius, visible_arc_deg=arc
    )
    fit = fit_cylinder(c.points, c.normals, "ransac", SYNTH, seed=seed)
    e = axis_errors(fit.axis, c.truth)
    assert e.success(), e  # the paper-derived success criteria (5 deg, 2 cm, 5 mm)


def test_fit_without_normals_uses_euclidean_distance():
    c = make_synthetic_cloud(np.random.default_rng(3), n_cylinder=3000, n_plane=1000, n_clutter=100)
    fit = fit_cylinder(c.points, None, "ransac", SYNTH, seed=0)
    e = axis_errors(fit.axis, c.truth)
    assert math.degrees(e.angle) < 2.0 and e.offset < 0.005 and e.radius < 0.003  # d_E alone, 1 mm noise
    assert fit.criterion.normal_weight == 0.1  # reported as asked, though without normals d = d_E


def test_nan_rows_are_ignored_and_indices_refer_to_input():
    c = make_synthetic_cloud(np.random.default_rng(4), n_cylinder=2000, n_plane=500, n_clutter=0)
    P = c.points.copy()
    P[::3] = np.nan
    fit = fit_cylinder(P, c.normals, "ransac", SYNTH, seed=0)
    assert np.all(np.isfinite(P[fit.inliers]))
    assert fit.n_points == np.count_nonzero(np.all(np.isfinite(P), axis=1))
    d = cylinder_distances(P[fit.inliers], c.normals[fit.inliers], fit.axis_point, fit.axis_dir, fit.radius)
    assert np.all(d < 0.005)


@pytest.mark.parametrize("method", ["pso", "de"])
def test_pso_de_start_from_initial_model(method):
    c = make_synthetic_cloud(np.random.default_rng(11), n_cylinder=2000, n_plane=1000, n_clutter=200)
    # A mono-like prior: 3 deg, 5 mm and 3 mm (radius) off.
    tilt = np.cross(c.axis_dir, [0, 0, 1.0])
    init_dir = c.axis_dir + math.radians(3) * tilt / np.linalg.norm(tilt)
    init = (c.axis_point + [0.005, 0, 0], init_dir, c.radius + 0.003)
    # No minimal samples: the prior alone starts the search.
    opts = (PSOOptions if method == "pso" else DEOptions)(max_generations=15, sample_fraction=0.0)
    fit = fit_cylinder(c.points, c.normals, method, CylinderCriterion(distance_threshold=0.01), opts, init=init, seed=0)
    e = axis_errors(fit.axis, c.truth)
    assert math.degrees(e.angle) < 1.0 and e.offset < 0.003  # a third of the default budget, from a close start
    # The same prior as a CylinderAxis gives the same fit.
    axis = CylinderAxis(init[0], init[1], init[2], "camera")
    again = fit_cylinder(
        c.points, c.normals, method, CylinderCriterion(distance_threshold=0.01), opts, init=axis, seed=0
    )
    assert np.array_equal(again.inliers, fit.inliers)


def test_chart_round_trip_of_many_models_and_the_fast_arccos_bound():
    """The search's two shortcuts: K models into the chart and back are the same cylinders (the PSO/DE start on
    minimal samples goes through it), and the scoring's arccos stays within its stated 6.7e-5 rad."""
    rng = np.random.default_rng(3)
    d = rng.normal(size=(200, 3))
    a, r = rng.normal(0, 0.2, (200, 3)), rng.uniform(0.005, 0.3, 200)
    chart = _Chart(_frame_with_first(np.array([0.3, -0.2, 0.9])), rng.normal(0, 0.1, 3), log_radius=True)
    a2, d2, r2 = chart.to_model(chart.from_models(a, d, r))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(np.abs(np.sum(d * d2, axis=1)), 1.0, atol=1e-12)  # same line direction
    np.testing.assert_allclose(np.linalg.norm(np.cross(d, a2 - a), axis=1), 0.0, atol=1e-12)  # a2 on the axis
    np.testing.assert_allclose(r2, r, rtol=1e-12)
    np.testing.assert_allclose(chart.from_model(a[0], d[0], r[0]), chart.from_models(a[:1], d[:1], r[:1])[0])
    x = np.linspace(0.0, 1.0, 200_001)
    for dtype in (np.float64, np.float32):
        assert np.max(np.abs(_arccos_fast(x.astype(dtype)) - np.arccos(x))) < 6.8e-5


def test_cylinder_pose_frame():
    c = make_synthetic_cloud(np.random.default_rng(5), n_cylinder=1500, n_plane=0, n_clutter=0)
    fit = fit_cylinder(c.points, c.normals, criterion=CylinderCriterion(radius_range=(0.01, 0.1)), seed=0)
    T = cylinder_pose(fit)
    np.testing.assert_allclose(T[:3, 2], fit.axis_dir)
    np.testing.assert_allclose(T[:3, 3], fit.axis_point)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


# ------------------------------------------------------------------------------------------------ real data
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ransac_beats_pcl_on_the_mug(mug, seed):
    P, N, _ = mug
    fit = fit_cylinder(P, N, "ransac", MUG, MUG_OPTIONS["ransac"], seed=seed)
    # Target (issue 6): at least PCL's inlier count by PCL's own criterion, axis within 2 deg of PCL's.
    assert fit.n_inliers >= PCL_INLIERS
    assert _angle_deg(fit.axis_dir, PCL_AXIS) < 2.0
    assert abs(fit.radius - PCL_RADIUS) < 0.002  # 2 mm: PCL's tutorial and 1.13 differ by 0.8 mm
    assert np.linalg.norm(np.cross(PCL_AXIS, fit.axis_point - PCL_AXIS_POINT)) < 0.005
    # Inliers reported are exactly those of PCL's criterion for the returned model.
    m = inlier_mask(P, N, fit.axis_point, fit.axis_dir, fit.radius, 0.05, 0.1)
    assert np.array_equal(np.flatnonzero(m), fit.inliers)


@pytest.mark.parametrize("method", ["pso", "de"])
def test_pso_and_de_reach_pcl_fitness_on_the_mug(mug, method):
    P, N, _ = mug
    for seed in (0, 1):
        fit = fit_cylinder(P, N, method, MUG, MUG_OPTIONS[method], seed=seed)
        assert _angle_deg(fit.axis_dir, PCL_AXIS) < 2.0  # global search from scratch lands on the mug
        # Measured over seeds 0-9: PSO and DE reach PCL's count every time (11512-11601), axes <= 1.1 deg off.
        assert fit.n_inliers >= PCL_INLIERS
        # The search's budget: 32 particles (40 members) x 256 points x 45 generations and a re-scoring per stage.
        assert fit.evaluations <= 60 * 40 * 256


# ------------------------------------------------------------------------------------------------ failures
def test_no_cylinder_is_reported_unreliable():
    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.uniform(-0.3, 0.3, (3000, 2)), 0.8 + rng.normal(0, 0.001, 3000)])
    normals = np.tile([0.0, 0.0, -1.0], (3000, 1)) + rng.normal(0, 0.03, (3000, 3))
    for method in ("ransac", "pso"):
        opts = PSOOptions(max_generations=30) if method == "pso" else None
        fit = fit_cylinder(plane, normals, method, SYNTH, opts, seed=0)
        assert not fit.reliable, (method, fit.fitness)
        assert "unreliable" in fit.message or "no valid" in fit.message
    noise = rng.uniform(-0.3, 0.3, (3000, 3))
    fit = fit_cylinder(noise, rng.normal(size=(3000, 3)), criterion=SYNTH, seed=0)
    assert not fit.reliable and fit.fitness < 0.1


def test_ransac_gives_up_where_no_reliable_model_can_be():
    """give_up_below: on clutter no hypothesis holds 10 % of the points, so after the hypotheses that would have
    drawn such a model with probability 0.999 (log(0.001) / log(1 - 0.1^2) = 688, six batches of 128) the
    search stops, where it otherwise runs to max_iterations; on a cloud that holds a cylinder it changes nothing."""
    rng = np.random.default_rng(2)
    noise = rng.uniform(-0.3, 0.3, (3000, 3))
    normals = rng.normal(size=(3000, 3))
    full = fit_cylinder(noise, normals, criterion=SYNTH, seed=0)
    quick = fit_cylinder(noise, normals, options=RansacOptions(give_up_below=0.1), criterion=SYNTH, seed=0)
    assert full.iterations == RansacOptions().max_iterations and quick.iterations == 6 * 128
    assert not full.reliable and not quick.reliable and quick.fitness < 0.1
    # 2000 of 4500 points on the cylinder, of which the visible arc within the threshold holds 12 %: above 10 %.
    c = make_synthetic_cloud(np.random.default_rng(4), n_cylinder=2000, n_plane=1000, n_clutter=1500)
    a = fit_cylinder(c.points, c.normals, criterion=SYNTH, seed=3)
    b = fit_cylinder(c.points, c.normals, options=RansacOptions(give_up_below=0.1), criterion=SYNTH, seed=3)
    assert a.reliable and b.iterations == a.iterations and np.array_equal(b.axis_dir, a.axis_dir)
    assert axis_errors(b.axis, c.truth).success()


@pytest.mark.parametrize("method", ["ransac", "pso", "de"])
def test_a_plane_and_a_sphere_are_no_cylinder_for_any_method(method):
    """Issue 17: each method fitted a plane (r 0.36-0.42 m) and a sphere as reliable; the model comparison (the
    least-squares plane or sphere explains the inliers as well) now says there is no cylinder."""
    rng = np.random.default_rng(1)
    plane = np.column_stack([rng.uniform(-0.3, 0.3, (3000, 2)), 0.8 + rng.normal(0, 0.001, 3000)])
    v = rng.normal(size=(4000, 3))
    sphere = 0.15 * v / np.linalg.norm(v, axis=1, keepdims=True)
    sphere = sphere[sphere[:, 2] < 0] + rng.normal(0, 0.0005, (np.sum(sphere[:, 2] < 0), 3))
    opts = {"ransac": None, "pso": PSOOptions(max_generations=30), "de": DEOptions(max_generations=30)}[method]
    for cloud in (plane, sphere):
        fit = fit_cylinder(cloud, None, method, options=opts, seed=0)
        assert not fit.reliable and "no cylinder" in fit.message, (fit.message, fit.evidence)
        assert fit.evidence is not None and fit.evidence.residual_ratio > SYNTH.max_residual_ratio


def test_a_noisy_line_is_no_pipe():
    """A thin line of points fits a cylinder of the noise's radius: the cross-section is not measured."""
    rng = np.random.default_rng(0)
    line = np.outer(rng.uniform(-0.3, 0.3, 1500), [1.0, 0.5, 0.2]) + rng.normal(0, 1e-4, (1500, 3))
    fit = fit_cylinder(line, None, criterion=CylinderCriterion(0.005), seed=0)
    assert not fit.reliable and "no cylinder" in fit.message, fit.message


def test_an_impossible_radius_range_is_unreliable():
    """Issue 17: radius_range=(5, 10) m on a 4 cm pipe gave r 5.47 m, "reliable"."""
    c = make_synthetic_cloud(np.random.default_rng(2))
    fit = fit_cylinder(c.points, c.normals, criterion=CylinderCriterion(0.005, radius_range=(5.0, 10.0)), seed=0)
    assert not fit.reliable and ("no cylinder" in fit.message or "radius_range" in fit.message), fit.message


def test_a_real_cylinder_keeps_its_evidence():
    """The same checks pass a pipe seen over 90 deg and over 180 deg (stereo-air fits: ratio <= 0.38, coverage >=
    90 deg)."""
    for arc in (90.0, 180.0):
        c = make_synthetic_cloud(np.random.default_rng(3), visible_arc_deg=arc)
        fit = fit_cylinder(c.points, c.normals, criterion=SYNTH, seed=0)
        assert fit.reliable and fit.message == "ok", fit.message
        assert fit.evidence.residual_ratio < 0.3 and arc - 30 <= fit.evidence.coverage_deg <= arc + 40
        assert abs(fit.radius - c.truth.radius) < 0.002  # 2x the 1 mm point noise


def test_a_large_cloud_without_normals_is_subsampled_and_stays_accurate():
    """Issue 17: 50k points without normals gave a 41 % radius error; the search now runs on max_points random
    points (the inliers over all of them). Timing: scripts/bench_robustness.py's report (1M points 0.46 s)."""
    n = 60_000
    c = make_synthetic_cloud(np.random.default_rng(4), n_cylinder=int(0.66 * n), n_plane=int(0.3 * n),
                             n_clutter=int(0.04 * n), noise=0.002)  # fmt: skip
    fit = fit_cylinder(c.points, None, criterion=SYNTH, seed=0)
    assert fit.subsampled == 5000 and fit.n_points == len(c.points)
    assert fit.reliable
    assert abs(fit.radius - c.truth.radius) / c.truth.radius < 0.05  # measured <= 3.6 % over 6 clouds
    assert _angle_deg(fit.axis_dir, c.truth.direction) < 1.5  # measured <= 0.83 deg
    on = np.flatnonzero(c.on_cylinder)
    assert np.isin(fit.inliers, on).mean() > 0.9  # the inliers over all points are the pipe's


def test_a_fit_without_model_has_no_axis_and_no_pose():
    # Two points with parallel normals: RANSAC draws no hypothesis at all.
    P = np.array([[0.0, 0.0, 0.0], [0.0, 0.05, 0.0]])
    N = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    fit = fit_cylinder(P, N, "ransac", SYNTH, RansacOptions(max_iterations=256), seed=0)
    assert isinstance(fit, CylinderFit) and fit.axis is None and not fit.reliable
    assert "no valid hypothesis" in fit.message and fit.n_inliers == 0
    assert np.all(np.isnan(fit.axis_point)) and np.all(np.isnan(fit.axis_dir)) and math.isnan(fit.radius)
    assert axis_errors(fit.axis, CylinderAxis([0, 0, 0], [0, 0, 1], 0.04, "cloud")).success() is False
    with pytest.raises(ValueError, match="no model"):
        cylinder_pose(fit)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(points=np.zeros((1, 3)), normals=np.ones((1, 3))), "at least 2"),
        (dict(points=np.full((100, 3), np.nan)), "no finite points"),
        (dict(points=np.zeros((100, 3)), normals=np.zeros((99, 3))), "normals must have the shape"),
        (dict(points=np.zeros((100, 2))), r"shape \(N, 3\)"),
        (dict(points=np.random.default_rng(0).normal(size=(100, 3)), method="icp"), "method must be one of"),
        (dict(points=np.random.default_rng(0).normal(size=(100, 3)), method="pso", options=RansacOptions()),
         "options for method"),
        (dict(points=np.random.default_rng(0).normal(size=(100, 3)), method="pso", init=([0, 0, 0], [0, 0, 1], np.nan)),
         "positive radius"),
    ],
)  # fmt: skip
def test_bad_input_raises_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        fit_cylinder(**kwargs)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: CylinderCriterion(radius_range=(0.2, 0.1)), "radius_range"),
        (lambda: CylinderCriterion(radius_range=(-1, 0.1)), "radius_range"),
        (lambda: CylinderCriterion(distance_threshold=0.0), "distance_threshold"),
        (lambda: CylinderCriterion(normal_weight=1.0), "normal_weight"),
        (lambda: CylinderCriterion(radius_range=(0.1, 0.2, 0.3)), "radius_range"),
        (lambda: CylinderCriterion(min_coverage_deg=float("nan")), "min_coverage_deg"),
        (lambda: CylinderCriterion(min_inliers=-1), "min_inliers"),
        (lambda: PSOOptions(topology="star"), "topology"),
        (lambda: DEOptions(search_scales=(2.0, 1.0)), "one entry per stage"),
        (lambda: PSOOptions(sample_fraction=1.5), "sample_fraction"),
    ],
)
def test_bad_options_raise_value_error(make, match):
    with pytest.raises(ValueError, match=match):
        make()
