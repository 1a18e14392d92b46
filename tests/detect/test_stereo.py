"""Stereo: ROI-restricted block matching, reprojection, normals; Middlebury and the PCL mug as real references."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from calib.camera import StereoCalibration, rectify_stereo
from detect import stereo
from detect.cylinder import CylinderCriterion, fit_cylinder
from detect.pcd import read_pcd
from detect.stereo import (
    MatcherOptions,
    compute_disparity,
    estimate_normals_knn,
    evaluate_disparity,
    normals_defined,
    organized_normals,
    reproject_roi,
)
from robots.camera import CameraIntrinsics

MUG = Path(__file__).resolve().parents[1] / "data" / "pcl-mug"


def _ideal_rig(f=500.0, w=320, h=240, baseline=0.1) -> StereoCalibration:
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    intr = CameraIntrinsics(K, w, h)
    T = np.eye(4)
    T[0, 3] = -baseline  # right camera sits +B along x: a left point at x is at x - B for it
    return StereoCalibration(intr, intr, T)


def _texture(rng, h, w) -> np.ndarray:
    img = rng.integers(0, 256, (h // 4 + 1, w // 4 + 1), dtype=np.uint8)
    return cv2.resize(img, (w + 4, h + 4), interpolation=cv2.INTER_NEAREST)[:h, : w + 4]


# ------------------------------------------------------------------------------------------------ synthetic
def test_constant_shift_reprojects_to_the_right_depth():
    rig = _ideal_rig()
    rect = rectify_stereo(rig)
    rng = np.random.default_rng(0)
    tex = _texture(rng, 240, 360)
    d_true = 20
    left = np.ascontiguousarray(tex[:, 20:340])
    right = np.ascontiguousarray(tex[:, 20 + d_true : 340 + d_true])  # x_right = x_left - d
    res = compute_disparity(left, right, MatcherOptions(num_disparities=32, block_size=9), roi=(120, 80, 100, 60))
    d = res.disparity[80:140, 120:220]
    assert np.nanmedian(d) == pytest.approx(d_true, abs=0.1)
    assert np.isnan(res.disparity[:80]).all()  # nothing outside the ROI
    cloud = reproject_roi(res, rect.Q, R1=rect.R1)
    assert cloud.points.shape == (60, 100, 3) and cloud.origin == (120, 80)
    depth = np.nanmedian(cloud.points[..., 2])
    f = rect.P1[0, 0]
    assert depth == pytest.approx(f * 0.1 / d_true, rel=0.01)  # Z = f B / d
    # Pixel (u, v) = (x0 + j, y0 + i) projects back through the rectified camera.
    i, j = 30, 40
    p = cloud.points[i, j]
    uv = rect.P1[:, :3] @ (rect.R1 @ p)
    assert uv[0] / uv[2] == pytest.approx(120 + j, abs=0.01)
    assert uv[1] / uv[2] == pytest.approx(80 + i, abs=0.01)


def test_cloud_is_rotated_into_the_left_camera_frame():
    rig = _ideal_rig()
    T = rig.T_right_left.copy()
    T[:3, :3] = cv2.Rodrigues(np.array([0.0, 0.05, 0.01]))[0]  # toed-in pair: R1 is not identity
    rect = rectify_stereo(StereoCalibration(rig.left, rig.right, T))
    disp = np.full((240, 320), 16.0, dtype=np.float32)
    in_rect = reproject_roi(disp, rect.Q, (100, 100, 20, 20))
    in_left = reproject_roi(disp, rect.Q, (100, 100, 20, 20), R1=rect.R1)
    assert in_rect.frame == "rect" and in_left.frame == "stereo"
    np.testing.assert_allclose(in_left.points.reshape(-1, 3), in_rect.points.reshape(-1, 3) @ rect.R1, atol=1e-9)


def _sphere_cloud(h=120, w=160, f=200.0, centre=(0.0, 0.0, 1.0), r=0.3):
    v, u = np.mgrid[0:h, 0:w].astype(float)
    rays = np.stack([(u - w / 2) / f, (v - h / 2) / f, np.ones_like(u)], axis=-1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    c = np.asarray(centre)
    b = rays @ c
    disc = b**2 - (c @ c - r**2)
    t = b - np.sqrt(np.where(disc > 0, disc, np.nan))
    P = rays * t[..., None]
    N = (P - c) / r
    return P, N


def test_organized_normals_on_a_sphere():
    P, N_true = _sphere_cloud()
    P[60:63, 80:83] = np.nan  # a hole: its neighbours still get normals, the hole stays NaN
    N = organized_normals(P)
    ok = np.all(np.isfinite(N), axis=-1) & np.all(np.isfinite(N_true), axis=-1)
    assert np.isnan(N[61, 81]).all() and np.isfinite(N[59, 79]).all()
    ang = np.degrees(np.arccos(np.clip(np.sum(N[ok] * N_true[ok], axis=-1), -1, 1)))
    # The box mean (radius 2 px) flattens the sphere a little; no noise, so 2 deg covers it.
    assert np.median(ang) < 1.0 and np.percentile(ang, 95) < 2.0
    assert np.all(np.sum(N[ok] * -P[ok], axis=-1) > 0)  # toward the camera
    # Computed in blocks of rows, each with the rows its normals read: blocks of 7 rows give the same normals.
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(stereo, "_NORMAL_BLOCK_PIXELS", 7 * P.shape[1])
        assert np.array_equal(organized_normals(P), N, equal_nan=True)
        assert np.array_equal(
            organized_normals(P, step=3, smoothing=4), stereo._normals_rows(P, 3, 4, np.zeros(3)), equal_nan=True
        )
    # Where a normal is defined, known without computing it: the finite normals exactly, on the sphere with its
    # hole and its rim, for each stencil (smoothing below, at and above the step).
    valid = np.all(np.isfinite(P), axis=-1)
    for step, smoothing in ((2, 2), (3, 4), (3, 1), (2, 0)):
        finite = np.all(np.isfinite(organized_normals(P, step=step, smoothing=smoothing)), axis=-1)
        assert np.array_equal(normals_defined(valid, step=step, smoothing=smoothing), finite), (step, smoothing)
    # An isolated point: the box means either side hold only it, so the differences vanish and so does the normal,
    # which the mask cannot know (its documented exception): the mask is a superset by that point.
    Q = np.full_like(P, np.nan)
    Q[40, 40] = P[40, 40]
    assert normals_defined(np.isfinite(Q[..., 0]), step=2, smoothing=2)[40, 40]
    assert np.isnan(organized_normals(Q)[40, 40]).all()


def test_knn_normals_on_a_sphere():
    P, N_true = _sphere_cloud(60, 80, 100.0)
    flat, nt = P.reshape(-1, 3), N_true.reshape(-1, 3)
    N = estimate_normals_knn(flat, k=12)
    ok = np.all(np.isfinite(nt), axis=1)
    assert np.isnan(N[~ok]).all()
    ang = np.degrees(np.arccos(np.clip(np.sum(N[ok] * nt[ok], axis=1), -1, 1)))
    assert np.median(ang) < 1.0  # 12 neighbours on a smooth sphere: PCA normal is nearly exact
    assert np.all(np.sum(N[ok] * -flat[ok], axis=1) > 0)


# ------------------------------------------------------------------------------------------------ real data
@pytest.fixture(scope="module")
def cones():
    from tests.conftest import SHARED_DATA

    base = SHARED_DATA / "middlebury" / "cones-2003-q"
    if not base.is_dir():
        pytest.skip(f"Middlebury Cones not found at {base}")
    left, right = cv2.imread(str(base / "left.png")), cv2.imread(str(base / "right.png"))
    gt = cv2.imread(str(base / "disp_left_gt.tif"), cv2.IMREAD_UNCHANGED)
    nonocc = cv2.imread(str(base / "nonocc_mask.png"))[..., 0] > 0
    return left, right, gt, nonocc


@pytest.mark.realdata
def test_roi_matching_equals_full_frame_bm(cones):
    left, right, _, _ = cones
    full = compute_disparity(left, right)
    for roi in [(200, 100, 100, 120), (0, 0, 50, 50), (380, 300, 70, 75)]:
        part = compute_disparity(left, right, roi=roi)
        x, y, w, h = part.roi
        a, b = full.disparity[y : y + h, x : x + w], part.disparity[y : y + h, x : x + w]
        assert np.array_equal(np.isnan(a), np.isnan(b))
        np.testing.assert_array_equal(a[np.isfinite(a)], b[np.isfinite(b)])  # BM is local: exactly equal
        assert part.crop[2] * part.crop[3] < 0.5 * left.shape[0] * left.shape[1]


@pytest.mark.realdata
def test_middlebury_cones_bad_pixels_near_opencv_reference(cones):
    left, right, gt, nonocc = cones
    like_opencv = MatcherOptions(pad_left=False)
    bm = evaluate_disparity(compute_disparity(left, right, like_opencv).disparity, gt, nonocc, min_x=64)
    sgbm_opts = MatcherOptions(matcher="sgbm", block_size=5, P1=200, P2=800, pad_left=False)
    sg = evaluate_disparity(compute_disparity(left, right, sgbm_opts).disparity, gt, nonocc, min_x=64)
    # Reference (OpenCV 5.1, SOURCE.md): BM(15) 16.0 / 15.4 %, SGBM 5.5 / 4.6 % (unmatched counted bad, x >= 64).
    # Our BM differs only by uniqueness/texture settings: allow 1.5 points either way.
    assert bm.bad1 == pytest.approx(16.0, abs=1.5) and bm.bad2 == pytest.approx(15.4, abs=1.5)
    assert sg.bad1 == pytest.approx(5.5, abs=1.0) and sg.bad2 == pytest.approx(4.6, abs=1.0)
    assert bm.bad2 <= bm.bad1 and 80 < bm.density < 95
    # Left padding (our default) matches the columns OpenCV leaves empty: over the whole width (x >= 0) it
    # scores like the reference does on x >= 64 (measured 14.3 % vs 21.8 % unpadded).
    padded = evaluate_disparity(compute_disparity(left, right).disparity, gt, nonocc, min_x=0)
    unpadded = evaluate_disparity(compute_disparity(left, right, like_opencv).disparity, gt, nonocc, min_x=0)
    assert padded.bad1 < 16.0 < unpadded.bad1


@pytest.mark.realdata
def test_middlebury_motorcycle_metric_depth(shared_data):
    base = shared_data / "middlebury" / "motorcycle-2014-q"
    left, right = cv2.imread(str(base / "left.png")), cv2.imread(str(base / "right.png"))
    gt = np.load(base / "disp_gt.npz")["arr_0"]
    d = compute_disparity(left, right).disparity
    f, B, doffs = 994.978, 0.193001, 31.086  # px, m, px (SOURCE.md)
    ok = np.isfinite(d) & np.isfinite(gt)
    ok[:, :64] = False
    Z, Zgt = f * B / (d[ok] + doffs), f * B / (gt[ok] + doffs)  # Z = f B / (d + doffs)
    rel = np.abs(Z - Zgt) / Zgt
    # Measured: median 0.25 %, i.e. ~7 mm at 2.7 m; BM's outliers (~8 % of matched pixels) fill the tail.
    assert np.median(rel) < 0.005
    assert np.mean(rel < 0.05) > 0.85


def test_mug_organized_normals_match_pcl_and_fit_the_mug():
    cloud = read_pcd(MUG / "table_scene_mug_stereo_textured.pcd")
    P = cloud.xyz()
    N = organized_normals(P)
    dump = np.loadtxt(MUG / "mug_cylinder_stage_input_full.xyzn")
    flat = P.reshape(-1, 3)
    valid = np.flatnonzero(np.all(np.isfinite(flat), axis=1))
    dist, nn = cKDTree(flat[valid]).query(dump[:, :3])
    assert dist.max() < 1e-6  # the dump's points are the file's points
    ours = N.reshape(-1, 3)[valid[nn]]
    ok = np.all(np.isfinite(ours), axis=1)
    ang = np.degrees(np.arccos(np.clip(np.abs(np.sum(ours[ok] * dump[ok, 3:], axis=1)), 0, 1)))
    assert ok.mean() > 0.99
    assert np.median(ang) < 4.0  # PCL used k = 50 neighbours (~7x7 px); we smooth 5x5 and difference +-2 px
    fit = fit_cylinder(dump[ok, :3], ours[ok], criterion=CylinderCriterion(0.05, 0.1, (0, 0.1)), seed=0)
    pcl_axis = np.array([0.02290129, -0.8367437, -0.5471157])
    assert math.degrees(math.acos(min(1.0, abs(fit.axis_dir @ pcl_axis)))) < 2.0
    assert fit.n_inliers >= 0.97 * 11479  # PCL's count with its own normals


# ------------------------------------------------------------------------------------------------ errors
def test_bad_input_raises():
    with pytest.raises(ValueError, match="multiple of 16"):
        MatcherOptions(num_disparities=50)
    with pytest.raises(ValueError, match="odd"):
        MatcherOptions(block_size=8)
    with pytest.raises(ValueError, match="matcher"):
        MatcherOptions(matcher="census")
    img = np.zeros((100, 120), np.uint8)
    with pytest.raises(ValueError, match="does not overlap"):
        compute_disparity(img, img, roi=(500, 500, 10, 10))
    with pytest.raises(ValueError, match="differ in size"):
        compute_disparity(img, img[:90])
    with pytest.raises(ValueError, match="uint8"):
        compute_disparity(img.astype(np.float32), img.astype(np.float32))
    with pytest.raises(ValueError, match="organized"):
        organized_normals(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="differ in shape"):
        evaluate_disparity(np.zeros((5, 5)), np.zeros((5, 6)))
    with pytest.raises(ValueError, match="no pixel to evaluate"):
        evaluate_disparity(np.zeros((5, 5)), np.zeros((5, 5)))
