"""Covariance-weighted fusion of cylinder estimates: agreeing ones averaged, a disagreeing one flagged and left
out, reliability from the predicted errors; covariances carried across frames; a cloud fit's covariance."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from detect.fusion import (
    AxisEstimate,
    _chart_jacobian,
    chart_coordinates,
    cloud_depth,
    cloud_fit_covariance,
    fuse_axes,
    refuted_depth,
    transform_estimate,
)
from detect.geometry import CylinderAxis
from detect.silhouette_stereo import axis_chart, chart_basis

TRUTH = CylinderAxis([0.1, -0.05, 1.2], [0.8, 0.5, 0.3], 0.03, "stereo")
# 1 sigma: 0.5 deg, 3 mm across the axis, 1 mm radius.
COV = np.diag([math.radians(0.5) ** 2] * 2 + [0.003**2] * 2 + [0.001**2])


def _perturbed(x, name, cov=COV, trusted=True) -> AxisEstimate:
    p, a, r = axis_chart(TRUTH, x, chart_basis(TRUTH.direction))
    return AxisEstimate(name, CylinderAxis(p, a, r, "stereo"), cov, trusted)


def test_agreeing_estimates_are_averaged_by_information():
    a = _perturbed([0.004, 0.0, 0.002, 0.0, 0.0005], "silhouette")
    b = _perturbed([-0.004, 0.0, -0.002, 0.0, -0.0005], "cloud")
    f = fuse_axes([a, b])
    assert set(f.used) == {"silhouette", "cloud"} and not f.conflicts
    # Equal covariances: the mean, i.e. the truth; the variance halves.
    assert f.axis.angle_to(TRUTH) < 1e-4 and TRUTH.distance_to(f.axis.point) < 1e-5
    assert f.axis.radius == pytest.approx(TRUTH.radius, abs=1e-6)
    assert f.sigma_offset == pytest.approx(0.003 / math.sqrt(2), rel=0.02)
    assert f.reliable  # 2 sigma: 0.7 deg, 4 mm, 1.4 mm: inside the Fig. 7 box


def test_a_precise_estimate_dominates():
    a = _perturbed(np.zeros(5), "silhouette")
    b = _perturbed([0.0, 0.0, 0.01, 0.0, 0.0], "cloud", cov=COV * 25)  # 1 cm off, 5x the sigma: 2 sigma of b
    f = fuse_axes([a, b])
    assert "cloud" in f.used
    assert TRUTH.distance_to(f.axis.point) == pytest.approx(0.01 / 26, rel=0.05)  # weights 25 : 1


def test_a_disagreeing_fit_is_flagged_and_left_out():
    sil = _perturbed(np.zeros(5), "silhouette")
    cloud = _perturbed([0.0, 0.0, 0.03, 0.0, 0.01], "cloud")  # 3 cm and 1 cm of radius off: 10 sigma
    f = fuse_axes([sil, cloud])
    assert f.used == ("silhouette",) and "cloud" in f.conflicts and f.conflicts["cloud"] > 20.5
    assert "disagreeing" in f.message
    assert f.axis.angle_to(TRUTH) < 1e-9 and TRUTH.distance_to(f.axis.point) < 1e-9


def test_reliability_is_the_predicted_error_and_the_reference_checks():
    loose = _perturbed(np.zeros(5), "silhouette", cov=COV * 100)  # 2 sigma: 10 deg, 6 cm, 2 cm
    f = fuse_axes([loose])
    assert not f.reliable and f.trusted  # merely imprecise: its own checks passed
    untrusted = _perturbed(np.zeros(5), "silhouette", trusted=False)
    f = fuse_axes([untrusted])
    assert not f.reliable and not f.trusted and "failed its own checks" in f.message
    # A trusted estimate is the reference even when an untrusted one is more precise; the untrusted one is
    # never averaged in.
    f = fuse_axes([untrusted, _perturbed([0.0, 0.0, 0.001, 0.0, 0.0], "cloud", cov=COV * 4)])
    assert f.used == ("cloud",) and f.reliable and f.trusted


def test_an_estimate_agreeing_only_by_its_vagueness_is_not_averaged():
    """Silhouettes 8 deg off the cloud's axis, so vague in direction that the Mahalanobis test passes them, but
    with a precise position 1.5 cm off: their position holds along their own direction, not the cloud's, and must
    not move the fused axis (clear water, pair 7 of seed 0: the fused axis went from 13 to 32 mm off)."""
    cloud = _perturbed(np.zeros(5), "cloud")
    vague_cov = np.diag([math.radians(10.0) ** 2] * 2 + [0.004**2] * 2 + [0.001**2])
    sil = _perturbed([math.radians(8.0), 0.0, 0.015, 0.0, 0.0], "silhouette+depth", cov=vague_cov)
    f = fuse_axes([cloud, sil])
    assert f.used == ("cloud",) and not f.conflicts and "more than 5 deg off cloud: silhouette+depth" in f.message
    assert TRUTH.distance_to(f.axis.point) < 1e-9 and f.sigma_offset == pytest.approx(0.003, rel=0.02)
    # Within 5 deg it is averaged in as before: it pulls the position by the weights.
    near = _perturbed([math.radians(3.0), 0.0, 0.015, 0.0, 0.0], "silhouette+depth", cov=vague_cov)
    assert fuse_axes([cloud, near]).used == ("cloud", "silhouette+depth")
    # The reference vague in direction (the smallest covariance by its precise position and radius): the
    # estimate with the precise direction is averaged in and sets it (clear water, pair 4 of seed 0).
    ref_cov = np.diag([math.radians(10.0) ** 2] * 2 + [0.0002**2] * 2 + [0.0001**2])
    sil = _perturbed([math.radians(8.0), 0.0, 0.0, 0.0, 0.0], "silhouette", cov=ref_cov)
    f = fuse_axes([sil, cloud])
    assert f.used == ("silhouette", "cloud") and f.axis.angle_to(TRUTH) < math.radians(0.1)


def test_a_refuted_depth_is_replaced_only_when_the_cloud_fit_confirms_the_slide():
    """The cloud's depth refutes the silhouettes (contours on a cast shadow's edge: right direction, 5 cm deep):
    their slid estimate is kept only when the cloud's own cylinder, precise enough to disagree, agrees with it;
    untrusted either way."""
    sil = _perturbed([0.0, 0.0, 0.05, 0.0, 0.0], "silhouette")
    slid = _perturbed([0.0, 0.0, 0.002, 0.0, 0.0], "silhouette+depth")
    got = refuted_depth(sil, slid, _perturbed([0.0, 0.0, -0.002, 0.0, 0.0], "cloud", trusted=False))
    assert got.name == "silhouette+depth" and not got.trusted and got.axis is slid.axis
    for cloud in (None,
                  _perturbed(np.zeros(5), "cloud", cov=COV * 400),  # 2 sigma 20 deg, 12 cm: agrees with anything
                  _perturbed([0.0, 0.0, 0.03, 0.0, 0.0], "cloud")):  # precise and 2.8 cm from the slide  # fmt: skip
        got = refuted_depth(sil, slid, cloud)
        assert got.name == "silhouette" and not got.trusted and got.axis is sil.axis
    with pytest.raises(ValueError, match="frame"):
        refuted_depth(sil, slid, AxisEstimate("cloud", TRUTH.transformed(np.eye(4), "base_link"), COV))


def test_transform_keeps_the_uncertainty():
    est = _perturbed(np.zeros(5), "silhouette", cov=COV + 1e-7 * np.ones((5, 5)))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, -1.0, 0.5]).as_matrix()
    T[:3, 3] = [0.2, 0.1, -0.4]
    moved = transform_estimate(est, T, "base_link")
    assert moved.axis.frame == "base_link"
    # The covariance carried by the Jacobian of the transformed axis's chart coordinates (CylinderAxis.transformed
    # per difference step), bit for bit: transform_estimate does the same operations on bare arrays.
    En = chart_basis(moved.axis.direction)
    J = _chart_jacobian(est.axis, lambda p, a, r: chart_coordinates(
        CylinderAxis(p, a, r, "stereo").transformed(T, "base_link"), moved.axis, En))  # fmt: skip
    assert np.array_equal(moved.covariance, AxisEstimate("s", moved.axis, J @ est.covariance @ J.T).covariance)
    f0, f1 = fuse_axes([est]), fuse_axes([moved])
    assert f1.sigma_angle == pytest.approx(f0.sigma_angle, rel=1e-4)
    assert f1.sigma_offset == pytest.approx(f0.sigma_offset, rel=1e-4)
    back = transform_estimate(moved, np.linalg.inv(T), "stereo")
    assert np.allclose(back.covariance, est.covariance, rtol=1e-4, atol=1e-12)
    assert np.allclose(chart_coordinates(back.axis, est.axis), 0.0, atol=1e-9)


def test_cloud_fit_covariance_has_the_size_of_the_noise():
    """Points on a half cylinder with 1 mm noise: the predicted radius sigma has the size least squares gives
    (about 1 mm / sqrt(N) times the arc's geometry factor), and block correlation scales it."""
    rng = np.random.default_rng(0)
    E = chart_basis(TRUTH.direction)
    e1, e2 = E
    sig = []
    for _ in range(5):
        phi = rng.uniform(-math.pi / 2, math.pi / 2, 800)
        t = rng.uniform(-0.2, 0.2, 800)
        P = (
            TRUTH.point
            + t[:, None] * TRUTH.direction
            + TRUTH.radius * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
        )
        P += rng.normal(0, 0.001, P.shape)
        C = cloud_fit_covariance(P, TRUTH, np.arange(len(P)))
        sig.append(math.sqrt(C[4, 4]))
    # 1 mm noise on 800 points over a half arc: the radius is known to ~0.1 mm (a few x 1 mm / sqrt(800)).
    assert 0.03e-3 < np.median(sig) < 0.3e-3
    assert cloud_fit_covariance(P[:5], TRUTH, np.arange(5)) is None  # too few inliers
    # Block-matched depths count once per block: the covariance grows by the points per measurement.
    C1 = cloud_fit_covariance(P, TRUTH, np.arange(len(P)))
    C9 = cloud_fit_covariance(P, TRUTH, np.arange(len(P)), points_per_measurement=9.0)
    assert np.allclose(C9[:4, :4], 9 * C1[:4, :4])
    # An even subsample of the inliers, scaled by the count, estimates the same information.
    C_sub = cloud_fit_covariance(P, TRUTH, np.arange(len(P)), max_points=200)
    assert np.allclose(np.sqrt(np.diag(C_sub)), np.sqrt(np.diag(C1)), rtol=0.3)


def test_bad_input():
    with pytest.raises(ValueError, match="empty"):
        fuse_axes([])
    a = _perturbed(np.zeros(5), "a")
    b = AxisEstimate("b", CylinderAxis(TRUTH.point, TRUTH.direction, 0.03, "base_link"), COV)
    with pytest.raises(ValueError, match="frames"):
        fuse_axes([a, b])
    with pytest.raises(ValueError, match="covariance"):
        AxisEstimate("c", TRUTH, np.eye(4))


def _front_surface(axis: CylinderAxis, n: int, rng) -> np.ndarray:
    """(n, 3) points on the half of the cylinder's surface that faces the camera at the origin, m."""
    a, p = axis.direction, axis.point
    q = p - (p @ a) * a
    v = q / np.linalg.norm(q)
    w = np.cross(a, v)
    phi = rng.uniform(-0.45 * math.pi, 0.45 * math.pi, n)  # angle from the line of sight, the visible arc
    s = rng.uniform(-0.2, 0.2, n)
    return p + s[:, None] * a + axis.radius * (-np.cos(phi)[:, None] * v + np.sin(phi)[:, None] * w)


def test_cloud_depth_moves_a_deep_silhouette_estimate_onto_the_surface():
    rng = np.random.default_rng(3)
    # The silhouettes put the axis 3 cm too deep along the line of sight, and say so (15 mm there).
    q = TRUTH.point - (TRUTH.point @ TRUTH.direction) * TRUTH.direction
    v = q / np.linalg.norm(q)
    E = chart_basis(TRUTH.direction)
    x = np.array([0.0, 0.0, 0.03 * (v @ E[0]), 0.03 * (v @ E[1]), 0.0])
    cov = COV + 0.015**2 * np.outer(x / 0.03, x / 0.03)
    est = _perturbed(x, "silhouette", cov)
    P = _front_surface(TRUTH, 2000, rng) + rng.normal(0.0, 0.001, (2000, 3))  # 1 mm matching noise
    P = np.vstack([P, rng.uniform(-0.3, 0.3, (600, 3)) + TRUTH.point])  # 23 % seabed and mismatches
    upd, m2 = cloud_depth(est, P, radius_prior=(TRUTH.radius, 0.001))
    assert upd.name == "silhouette+depth" and upd.trusted
    # Within 2 mm of the truth across the axis (2x the noise), direction and radius kept.
    assert TRUTH.distance_to(upd.axis.point) < 0.002
    assert upd.axis.angle_to(TRUTH) < 1e-3 and abs(upd.axis.radius - TRUTH.radius) < 5e-4
    # The slide (3 cm) against its 15 mm prediction: 2 sigma, chi^2 about 4.
    assert 2.0 < m2 < 6.0
    # The updated covariance is the smaller one along the line of sight.
    assert upd.covariance[2:4, 2:4].trace() < cov[2:4, 2:4].trace()


def test_cloud_depth_without_a_surface_measures_nothing():
    rng = np.random.default_rng(4)
    est = _perturbed(np.zeros(5), "silhouette")
    far = rng.uniform(-0.5, 0.5, (500, 3)) + np.array([0.0, 0.0, 3.0])  # nothing within 10 cm of the pipe
    assert cloud_depth(est, far) is None
    assert cloud_depth(est, _front_surface(TRUTH, 20, rng)) is None  # under min_inliers points


@pytest.mark.slow
def test_silhouettes_the_cloud_refutes_send_the_target_to_both_views():
    """The cell in turbid water, pair 12 of seed 0: both views' mono stages take the pipe's cast shadow's
    outer edge for its lower contour (13 and 16 px off the true contours), so the four lines agree on a
    cylinder ~9 cm from the pipe whose depth the cloud refutes; the fusion says its reference failed its own
    checks (``trusted`` False), which sends the target to the pair search of both views, and its estimate
    meets the Fig. 7 criteria and says so."""
    from detect.evaluation.pose import CellPairs, axis_errors, cell_sample, contour_error_px
    from detect.pipeline import DetectOptions
    from detect.stereo_pipeline import CloudOptions, StereoOptions, detect_stereo

    s = cell_sample(CellPairs(13, seed=0, water="turbid-lake"), 12)
    truth = s.cylinders[0]
    # The mono stage with the strength alone ending its search (stop_p None), as when this pair was found: with
    # the default's verifier-sure stop the left view keeps searching and takes another edge of the same shadow,
    # an estimate 2.4 cm off that the cloud does not refute and the fusion calls too uncertain (a miss, honest).
    opt = StereoOptions(cloud=CloudOptions(block_size=15), radius=truth.radius, detect=DetectOptions(stop_p=None))
    first = detect_stereo(s.left, s.right, s.rectification, replace(opt, pairing=None))
    assert contour_error_px(first.mono, truth, s.rectification, "left") > 5.0  # px: the shadow's edge
    assert first.fused is not None and not first.fused.trusted and not first.fused.reliable
    assert not axis_errors(first.fused.axis, truth).success()
    r = detect_stereo(s.left, s.right, s.rectification, opt)
    assert "chosen by both views" in r.message and r.paired and not first.paired
    assert r.fused is not None and r.fused.reliable and axis_errors(r.fused.axis, truth).success()


def test_silhouettes_far_off_the_cloud_fit_do_not_make_it_reliable():
    """The cell in clear water, pair 7 of seed 0: the left view's mono stage finds nothing; the right view's
    contours (8 px off), moved to the left image, give silhouettes 24 deg off the pipe that the cloud's depth
    slides to a precise but wrong position. Within their vague direction they agree with the cloud fit
    (0.6 deg, 13 mm, its radius 5.8 mm off); averaged in, they had moved it 32 mm off and made it reliable.
    They are left out: the fused estimate is the cloud fit's, which says it is too uncertain."""
    from detect.evaluation.pose import CellPairs, axis_errors, cell_sample
    from detect.stereo_pipeline import CloudOptions, StereoOptions, detect_stereo

    s = cell_sample(CellPairs(8, seed=0, water="clear"), 7)
    truth = s.cylinders[0]
    r = detect_stereo(s.left, s.right, s.rectification, StereoOptions(cloud=CloudOptions(block_size=15),
                                                                      radius=truth.radius))  # fmt: skip
    assert r.fit is not None and r.fit.reliable and r.silhouette is not None
    assert math.degrees(r.silhouette.axis.angle_to(truth)) > 10.0
    assert r.fused is not None and r.fused.used == ("cloud",) and "deg off cloud" in r.fused.message
    assert not r.fused.reliable and not axis_errors(r.fused.axis, truth).success()
