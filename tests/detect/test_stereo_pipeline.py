"""The stereo path on simulator truth: ROI cloud -> fit -> T_stereo_cylinder, the mono cross-check, the evaluation."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from detect.epipolar_search import BandSearchOptions
from detect.evaluation.pose import (
    _assign_components,
    axis_errors,
    evaluate_stereo,
    samples_from_cell,
    samples_from_dataset,
)
from detect.geometry import CylinderAxis, silhouette_lines
from detect.stereo import organized_normals
from detect.stereo_pipeline import CloudOptions, StereoOptions, detect_stereo, matcher_for_depth_range, roi_cloud


@pytest.fixture(scope="module")
def stereo_air(tmp_path_factory):
    """Three pairs of the simulator's stereo-air preset (seed 0): 4 targets, frame 2 seen by the mono detector."""
    from robots.sim.dataset import write_dataset

    root = tmp_path_factory.mktemp("stereo-air")
    write_dataset(root, "stereo-air", frames=3, seed=0, progress=False)
    return root


def _rect_mask(sample, mask):
    return cv2.remap(mask.astype(np.uint8) * 255, *sample.rectification.maps[0], cv2.INTER_NEAREST) > 127


def test_truth_roi_gives_the_true_pose(stereo_air):
    n = 0
    for s in samples_from_dataset(stereo_air):
        for comp, j in _assign_components(s, 1500):
            r = detect_stereo(s.left, s.right, s.rectification, mask=_rect_mask(s, comp))
            assert r.present and r.fit.reliable, r.message
            truth = s.cylinders[j]
            e = axis_errors(r.axis, truth)
            # Simulated stereo at 1-1.5 m: well inside the paper's success box (5 deg, 2 cm, 5 mm).
            assert math.degrees(e.angle) < 2.0 and e.offset < 0.01 and e.radius < 0.005, e
            T = r.T_stereo_cylinder
            assert abs(abs(T[:3, 2] @ truth.direction) - 1) < 1e-3
            assert truth.distance_to(T[:3, 3]) < 0.01
            assert r.axis.frame == "stereo" and r.axis is r.fit.axis
            assert r.mono is None and not r.consistent  # no mono stage ran: nothing to cross-check
            assert set(r.timings_ms) >= {"bm", "reproject", "normals", "select", "subsample", "fit", "total"}
            if n == 0:  # the fit's points: the cloud's valid ones inside the eroded mask with normals, row by row
                L, R = s.rectification.remap(s.left, s.right)
                m = _rect_mask(s, comp)
                P, N, cloud, t = roi_cloud(L, R, s.rectification, r.roi, CloudOptions(), m)
                normals = organized_normals(cloud.points, step=3, smoothing=4)
                x, y = cloud.origin
                h, w = cloud.points.shape[:2]
                inside = cv2.erode(m[y : y + h, x : x + w].astype(np.uint8), np.ones((11, 11), np.uint8)) > 0
                keep = cloud.valid() & np.isfinite(normals).all(axis=-1) & inside
                assert len(P) > 1000 and np.array_equal(P, cloud.points[keep]) and np.array_equal(N, normals[keep])
                assert "select" in t
            n += 1
    assert n == 4


def test_mono_roi_and_cross_check(stereo_air):
    s = list(samples_from_dataset(stereo_air))[2]
    truth = s.cylinders[0]
    cfg = StereoOptions(radius=truth.radius, lazy_fit=False)  # the paper's path: the cloud fit on every frame
    r = detect_stereo(s.left, s.right, s.rectification, cfg)
    if r.mono is None or not r.mono.present:
        pytest.skip("the mono detector (detect.pipeline) does not find frame 2's pipe in this build")
    assert r.present and r.fit is not None and r.axis is r.fit.axis
    e = axis_errors(r.axis, truth)
    assert e.success()  # the stereo fit inside the mono ROI is right
    # The cross-check reports the mono pose's disagreement with the stereo fit; since the stereo fit is within
    # mm of the truth, "consistent" must say whether the mono pose is right.
    assert r.mono_axis.frame == "stereo"
    m = axis_errors(r.mono_axis, truth)
    assert r.axis_disagreement_deg == pytest.approx(math.degrees(m.angle), abs=1.0)
    assert r.axis_offset_m == pytest.approx(m.offset, abs=0.01)
    chk = cfg.check
    mono_right = math.degrees(m.angle) < chk.max_axis_disagreement_deg - 1 and m.offset < chk.max_offset_m - 0.01
    mono_wrong = math.degrees(m.angle) > chk.max_axis_disagreement_deg + 1 or m.offset > chk.max_offset_m + 0.01
    if mono_right:
        assert r.consistent and r.message == "ok"
    elif mono_wrong:
        assert not r.consistent and "disagree" in r.message
    assert abs(np.linalg.norm(r.mono_axis.direction) - 1) < 1e-9
    # The default path skips the fit when the silhouettes are reliable; the cross-check is then the fused
    # estimate's, which is as close to the truth.
    lazy = detect_stereo(s.left, s.right, s.rectification, StereoOptions(radius=truth.radius))
    if lazy.fit_skipped:
        assert lazy.present and lazy.fit is None and axis_errors(lazy.axis, truth).success()
        assert lazy.axis_disagreement_deg == pytest.approx(math.degrees(m.angle), abs=1.0)
        assert lazy.axis_offset_m == pytest.approx(m.offset, abs=0.01)


def test_no_target_and_bad_input(stereo_air):
    s = next(samples_from_dataset(stereo_air))
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, s.left.shape, dtype=np.uint8)
    r = detect_stereo(noise, noise, s.rectification)
    assert not r.present and r.fit is None and r.axis is None and r.T_stereo_cylinder is None
    assert "no cylinder" in r.message
    with pytest.raises(ValueError, match="empty"):
        detect_stereo(s.left, s.right, s.rectification, mask=np.zeros(s.mask.shape, bool))
    with pytest.raises(ValueError, match="rectification is for"):
        detect_stereo(s.left[:100], s.right[:100], s.rectification)


def test_matcher_for_depth_range_covers_the_range(stereo_air):
    s = next(samples_from_dataset(stereo_air))
    P2 = s.rectification.P2
    opt = matcher_for_depth_range(P2, (0.5, 2.5))
    fB = -P2[0, 3]
    assert opt.min_disparity <= fB / 2.5 and opt.max_disparity >= fB / 0.5  # d = f B / Z
    assert opt.num_disparities % 16 == 0
    with pytest.raises(ValueError, match="depth_range"):
        matcher_for_depth_range(P2, (2.0, 1.0))


def test_evaluate_stereo_report(stereo_air, tmp_path):
    rep = evaluate_stereo(stereo_air, ["ransac"], tmp_path, progress=False)
    assert rep.n_samples == 3 and rep.n_targets == 4 and len(rep.records) == 4
    assert rep.summary["ransac"]["success_pct"] == 100.0
    assert "| ransac | 4 / 4 | 100.0 |" in rep.markdown
    for name in ("pose_eval.md", "pose_eval.csv", "pose_eval_boxplot.png", "pose_eval_cloud.png"):
        assert (tmp_path / name).stat().st_size > 0
    rows = (tmp_path / "pose_eval.csv").read_text().strip().splitlines()
    assert len(rows) == 5 and rows[0].startswith("sample,target,method")
    with pytest.raises(ValueError, match="roi_source"):
        evaluate_stereo(stereo_air, ["ransac"], roi_source="depth")


def test_underwater_cell_samples_have_truth():
    s = next(samples_from_cell(1, seed=0, water="clear"))
    (comp, j), *_ = _assign_components(s, 1500)
    assert j == 0 and comp.sum() > 1500
    opt = StereoOptions(cloud=CloudOptions(block_size=15))
    r = detect_stereo(s.left, s.right, s.rectification, opt, mask=_rect_mask(s, comp))
    e = axis_errors(r.axis, s.cylinders[0])
    assert math.degrees(e.angle) < 5.0 and e.offset < 0.03  # clear water: blurrier, still a usable axis


# ------------------------------------------------------------------------------ silhouette stereo and fusion
def _ideal_pair(B: float = 0.1):
    """An ideal rectified pair (no distortion, right camera at +B on x) and its rectification."""
    from calib.camera import StereoCalibration, rectify_stereo
    from robots.camera import CameraIntrinsics

    K = np.array([[630.0, 0.0, 319.5], [0.0, 630.0, 239.5], [0.0, 0.0, 1.0]])
    T_right_left = np.eye(4)
    T_right_left[0, 3] = -B
    return K, rectify_stereo(StereoCalibration(CameraIntrinsics(K, 640, 480), CameraIntrinsics(K, 640, 480),
                                               T_right_left))  # fmt: skip


def _draw_textureless(axis: CylinderAxis, length: float, K, T_cam: np.ndarray, rng) -> np.ndarray:
    """A uniformly coloured pipe (the band between its true contour lines, cut at its projected ends) on a
    smooth seabed, 4x4 supersampled: nothing for block matching to match on the pipe."""
    H, W = 480, 640
    R, t = T_cam[:3, :3], T_cam[:3, 3]
    p, a = R @ axis.point + t, R @ axis.direction
    lines = silhouette_lines(p, a, axis.radius, K)
    ends = np.array([p - length / 2 * a, p + length / 2 * a]) @ K.T
    ends = ends[:, :2] / ends[:, 2:]
    d = (ends[1] - ends[0]) / np.linalg.norm(ends[1] - ends[0])
    sub = (np.arange(4) + 0.5) / 4 - 0.5
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    cover = np.zeros((H, W))
    for dy in sub:
        for dx in sub:
            u, v = uu + dx, vv + dy
            inside = np.ones((H, W), bool)
            for ln in lines:
                inside &= ln[0] * u + ln[1] * v + ln[2] >= 0
            s = (u - ends[0, 0]) * d[0] + (v - ends[0, 1]) * d[1]
            inside &= (s >= 0) & (s <= np.linalg.norm(ends[1] - ends[0]))
            cover += inside / 16
    bg = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 8) * 25
    img = np.array([95.0, 140.0, 150.0]) + bg[..., None]
    img = img * (1 - cover[..., None]) + np.array([20.0, 105.0, 235.0]) * cover[..., None]
    return np.clip(img + rng.normal(0, 1.0, img.shape), 0, 255).astype(np.uint8)


def test_silhouette_stereo_needs_no_texture():
    rng = np.random.default_rng(2)
    K, rect = _ideal_pair()
    truth = CylinderAxis([0.02, 0.05, 1.3], [0.8, 0.45, 0.4], 0.03, "stereo")
    T_left, T_right = np.eye(4), np.eye(4)
    T_right[0, 3] = -0.1
    L = _draw_textureless(truth, 0.5, K, T_left, rng)
    R = _draw_textureless(truth, 0.5, K, T_right, rng)
    r = detect_stereo(L, R, rect, StereoOptions(cloud=CloudOptions(depth_range=(0.8, 1.8))), rectified=True)
    assert r.mono is not None and r.mono.present and r.right is not None and r.right.present
    sil = r.silhouette
    assert sil is not None and sil.axis is not None and not sil.degenerate, r.message
    assert sil.axis.frame == "stereo"
    e = axis_errors(sil.axis, truth)
    # Sharp synthetic edges (~0.3 px): far inside the Fig. 7 box, with the radius unknown to the pipeline.
    assert math.degrees(e.angle) < 1.0 and e.offset < 0.005 and e.radius < 0.001, e
    # The prediction covers the error: within 4 sigma.
    assert math.degrees(e.angle) < 4 * math.degrees(sil.sigma_angle) + 0.05
    assert e.offset < 4 * sil.sigma_offset + 0.001
    # The silhouettes used (with the cloud's depth: "silhouette+depth").
    assert r.fused is not None and r.fused.reliable, r.fused.message
    assert any(u.split("+")[0] == "silhouette" for u in r.fused.used), r.fused.used
    assert axis_errors(r.fused.axis, truth).success()
    assert {"mono_right", "silhouette", "fusion"} <= set(r.timings_ms)
    # lazy_fit (the default): the silhouettes are reliable on their own, so the cloud fit is skipped, and the
    # result says so; the paper's path (lazy_fit False) fits.
    lazy = r
    assert lazy.fit is None and "fit" not in lazy.timings_ms and lazy.fit_skipped and lazy.present
    # Only the fit needs normals: none computed for the skipped one; the paper's path gets them per point.
    assert lazy.normals is None and "normals" not in lazy.timings_ms and len(lazy.points) > 100
    assert lazy.axis is lazy.fused.axis and np.allclose(lazy.T_stereo_cylinder[:3, 2], lazy.fused.axis.direction)
    full = detect_stereo(L, R, rect, StereoOptions(cloud=CloudOptions(depth_range=(0.8, 1.8)), lazy_fit=False),
                         rectified=True)  # fmt: skip
    assert full.fit is not None and "fit" in full.timings_ms and not full.fit_skipped
    assert "normals" in full.timings_ms and full.normals.shape == full.points.shape
    assert np.allclose(np.linalg.norm(full.normals, axis=1), 1.0)


def test_fused_estimate_on_the_lab_pair():
    """One pair of the lab cell (3 cm pipe at ~1.3 m, 0.1 m baseline): the fused estimate meets the Fig. 7
    criteria and says so; the approach's stereo perception returns it."""
    from approach.perception import detector_stereo_perception
    from approach.trials import LAB_AIR
    from calib.camera import StereoCalibration
    from robots.camera import Frame, StereoFrame
    from robots.sim.cell import make_lab_cell

    cell = make_lab_cell(3, water=LAB_AIR, with_board=False)
    s = next(samples_from_cell(1, seed=3, cell=cell, radius_range=(0.03, 0.03), length_range=(0.5, 0.5)))
    truth = s.cylinders[0]
    opt = StereoOptions(cloud=CloudOptions(depth_range=(0.8, 1.8)), radius=truth.radius)
    band = replace(opt, band_search=BandSearchOptions())
    r = detect_stereo(s.left, s.right, s.rectification, band)
    assert r.fused is not None, r.message
    assert axis_errors(r.fused.axis, truth).success(), (axis_errors(r.fused.axis, truth), r.fused.message)
    assert r.fused.reliable
    assert r.silhouette is not None and r.silhouette.axis is not None
    # With the band search the right contours came from it (kept: reliable): the right view's mono stage never ran.
    assert "band_search" in r.timings_ms and "mono_right" not in r.timings_ms and r.right is None
    cam = cell.stereo
    calib = StereoCalibration(cam.left_intrinsics, cam.right_intrinsics, cell.truth.T_right_left)
    perceive = detector_stereo_perception(calib, options=opt)
    est = perceive(StereoFrame(Frame(s.left, 0.0), Frame(s.right, 0.0), 0.0))
    assert "silhouette" in est.source and est.axis.frame == "stereo"
    assert axis_errors(est.axis, truth).success()
    assert est.sigma_offset_m < 0.01  # 2 sigma inside the 2 cm criterion: why it was returned


def test_contours_moved_to_the_other_view_land_on_its_edges():
    """The left contours moved by a disparity 3 px off and refined on the right image find the right contours
    (the repair of a right view whose detection is missing or another object's)."""
    from detect.pipeline import DetectOptions
    from detect.silhouette_stereo import SilhouetteView
    from detect.stereo_pipeline import _transfer_view

    rng = np.random.default_rng(4)
    K, _ = _ideal_pair()
    truth = CylinderAxis([-0.03, 0.04, 1.25], [0.7, 0.6, 0.3], 0.03, "stereo")
    T_right = np.eye(4)
    T_right[0, 3] = -0.1
    R = _draw_textureless(truth, 0.5, K, T_right, rng)
    lines_left = silhouette_lines(truth.point, truth.direction, truth.radius, K)
    lines_right = silhouette_lines(T_right[:3, :3] @ truth.point + T_right[:3, 3], truth.direction, truth.radius, K)
    ends = np.array([truth.point - 0.2 * truth.direction, truth.point + 0.2 * truth.direction]) @ K.T
    ends = ends[:, :2] / ends[:, 2:]
    left = SilhouetteView(lines_left, K, np.eye(4), np.stack([ends, ends]), [0.3, 0.3], [12, 12])
    disparity = 630.0 * 0.1 / truth.point[2]
    moved = _transfer_view(left, R, -(disparity + 3.0), K, T_right, DetectOptions())
    assert moved is not None
    mid = moved.ends.mean(axis=(0, 1))
    for ln in moved.lines:
        k = int(np.argmax(lines_right[:, :2] @ ln[:2]))
        on = mid - (ln @ [*mid, 1.0]) * ln[:2]  # the refined line's point nearest the middle
        assert abs(lines_right[k] @ [*on, 1.0]) < 0.5  # px: on the drawn (sharp) edge, not the moved guess


def test_evaluate_full_path_scores_every_estimate(tmp_path):
    from detect.evaluation.pose import FULL_PATH_METHODS, evaluate_full_path

    samples = list(samples_from_cell(1, seed=1, water="clear"))
    rep = evaluate_full_path(samples, StereoOptions(cloud=CloudOptions(block_size=15)), tmp_path, progress=False)
    assert set(rep.summary) == set(FULL_PATH_METHODS) and rep.n_samples == 1
    assert len(rep.records) == len(FULL_PATH_METHODS)
    by = {r.method: r for r in rep.records}
    # Success is the Fig. 7 box on the recorded errors.
    for m, r in by.items():
        assert r.success == (r.angle_deg <= 5.0 and r.offset_mm <= 20.0 and r.radius_mm <= 5.0), m
    assert np.isfinite(by["fused"].sigma_offset_mm) and np.isnan(by["cloud"].sigma_offset_mm)
    if np.isfinite(by["mono"].offset_mm):
        assert by["mono"].radius_mm == pytest.approx(0.0, abs=1e-9)  # the known radius, given to the mono pose
    else:  # no mono fit ran: no error distribution (not inf - inf)
        assert rep.summary["mono"]["fits"] == 0 and np.isnan(rep.summary["mono"]["offset_mm_p95"])
    assert (tmp_path / "pose_eval.md").read_text().startswith("**full stereo path")
    assert (tmp_path / "pose_eval.csv").read_text().count("\n") == 1 + len(FULL_PATH_METHODS)


@pytest.mark.slow
def test_full_path_on_workers_gives_the_records_of_one_process(tmp_path):
    """Every pair made from its own seeds: two worker processes (each rendering one pair, the second without the
    first before it) score the records this process scores (the times aside)."""
    from dataclasses import replace as dc_replace

    from detect.evaluation.pose import CellPairs, evaluate_full_path
    from robots.parallel import BatchOptions

    spec = CellPairs(2, seed=1, water="clear")
    opt = StereoOptions(cloud=CloudOptions(block_size=15))
    here = evaluate_full_path(spec, opt, tmp_path / "one", progress=False)
    there = evaluate_full_path(spec, opt, tmp_path / "two", progress=False,
                               batch=BatchOptions(workers=2, start_here=False))  # fmt: skip
    assert len(here.records) == 8 and {r.sample for r in here.records} == {"clear-0000", "clear-0001"}
    # repr: the records hold nan (no estimate's sigma), which == never matches.
    assert [repr(dc_replace(r, ms=0.0)) for r in here.records] == [repr(dc_replace(r, ms=0.0)) for r in there.records]
    assert (tmp_path / "two" / "pose_eval.csv").read_text().count("\n") == 9


@pytest.mark.slow
def test_a_stubby_pipe_neither_view_finds_alone_is_found_by_both():
    """The cell in air, pair 15 of seed 0: an 8 cm pipe 0.3 m long standing towards the camera (length under 2
    widths in the image, its cap taking half the outline): the mono stage refuses it in both views, the
    pair search with the relaxed rectangle test finds it in both, and the fused estimate meets the Fig. 7
    criteria and says so."""
    from dataclasses import replace as dc_replace

    from detect.evaluation.pose import CellPairs, cell_sample
    from detect.pipeline import DetectOptions, detect

    s = cell_sample(CellPairs(16, seed=0, water="air"), 15)
    truth = s.cylinders[0]
    L, R = s.rectification.remap(s.left, s.right)
    assert not detect(L, DetectOptions()).present and not detect(R, DetectOptions()).present
    opt = StereoOptions(cloud=CloudOptions(block_size=15), radius=truth.radius)
    r = detect_stereo(s.left, s.right, s.rectification, opt)
    assert r.fused is not None and "chosen by both views" in r.message and r.paired, r.message
    assert axis_errors(r.fused.axis, truth).success(), (axis_errors(r.fused.axis, truth), r.fused.message)
    assert r.fused.reliable
    strict = dc_replace(opt, pairing=dc_replace(opt.pairing, min_aspect=None, min_side_coverage=None, cut_caps=False))
    r0 = detect_stereo(s.left, s.right, s.rectification, strict)
    assert r0.fused is None or not r0.fused.reliable  # the mono stage's rectangle test: nothing trusted


def test_the_cloud_refuses_a_shadow_edge_both_views_see():
    """A cast shadow's edge beside one side of the pipe (a 3-D line on the seabed, so both views see it where a
    line of the world projects, not where that side's tangent plane does) taken for that side's contour in both
    views: no single line is to blame, and the cloud (the visible surface and the seabed) tells which side's
    pair to refuse; the estimate without it meets the Fig. 7 criteria, the four-line one does not."""
    from detect.silhouette_stereo import SilhouetteView, silhouette_stereo, without_outlier_line
    from detect.stereo_pipeline import _side_by_cloud, _to_stereo

    rng = np.random.default_rng(5)
    K, rect = _ideal_pair()
    truth = CylinderAxis([0.02, 0.08, 1.2], [0.85, 0.4, 0.35], 0.07, "stereo")
    a, p, r = truth.direction, truth.point, truth.radius
    T_right = np.eye(4)
    T_right[0, 3] = -0.1
    down = np.cross(a, np.cross([0.0, 1.0, 0.0], a))
    down /= np.linalg.norm(down)
    shadow = p + 1.5 * r * down  # the shadow's edge: a line along the pipe, 0.5 r beyond its lower side
    views = []
    for T in (np.eye(4), T_right):
        R, t = T[:3, :3], T[:3, 3]
        lines = silhouette_lines(R @ p + t, R @ a, r, K)
        X = np.array([shadow - 0.2 * a, shadow + 0.2 * a]) @ R.T + t
        x = X @ K.T
        u = x[:, :2] / x[:, 2:]
        ln = np.cross([*u[0], 1.0], [*u[1], 1.0])
        ln /= np.hypot(ln[0], ln[1])
        mid = 0.5 * (u[0] + u[1])
        j = int(np.argmin(np.abs(lines @ [*mid, 1.0])))  # the side next to the shadow
        centre = (np.array([p]) @ R.T + t) @ K.T
        inside = centre[0, :2] / centre[0, 2]
        lines[j] = ln if ln @ [*inside, 1.0] > 0 else -ln
        ends = np.array([p - 0.2 * a, p + 0.2 * a]) @ R.T + t
        ends = ends @ K.T
        ends = ends[:, :2] / ends[:, 2:]
        views.append(SilhouetteView(lines, K, T, np.stack([ends, ends]), [0.3, 0.3], [12, 12]))
    prior = (r, 0.001)
    opt = StereoOptions(radius=r)
    full = silhouette_stereo(views, opt.silhouette, radius_prior=prior, frame="rect")
    assert full.chi2 / full.dof >= opt.outlier_line.min_chi2_per_dof
    assert without_outlier_line(views, full, opt.silhouette, opt.outlier_line, radius_prior=prior)[1] is None
    silhouette_stereo_fit = _to_stereo(full, rect)
    assert not axis_errors(silhouette_stereo_fit.axis, truth).success()
    # The cloud: the half of the surface facing the camera, and the seabed 1.3 r below the axis, 2 mm noise.
    E = np.stack([down, np.cross(a, down)])
    th = rng.uniform(0, 2 * math.pi, 4000)
    s = rng.uniform(-0.2, 0.2, 4000)
    surf = p + s[:, None] * a + r * (np.cos(th)[:, None] * E[0] + np.sin(th)[:, None] * E[1])
    surf = surf[np.einsum("ij,ij->i", surf - p, -surf) > 0]  # facing the camera at the origin
    ground = p + 1.3 * r * down + rng.uniform(-0.25, 0.25, (2000, 1)) * a + rng.uniform(-0.2, 0.2, (2000, 1)) \
        * np.cross(a, down)  # fmt: skip
    P = np.vstack([surf, ground]) + rng.normal(0, 0.002, (len(surf) + len(ground), 3))
    got = _side_by_cloud(views, silhouette_stereo_fit, P, rect, opt)
    assert got is not silhouette_stereo_fit and "the cloud refused one side" in got.message
    assert axis_errors(got.axis, truth).success(), axis_errors(got.axis, truth)


def test_band_search_finds_the_right_contours_at_their_own_disparity():
    """The left contours of a pipe receding in depth (disparity 44 -> 56 px along it) searched over the whole
    disparity range of the cell land on the right image's drawn contours; a right image without the pipe gives
    nothing (each right line needs its own contrast)."""
    from detect.epipolar_search import search_pair

    rng = np.random.default_rng(5)
    K, _ = _ideal_pair()
    truth = CylinderAxis([0.02, 0.03, 1.3], [0.75, 0.55, 0.37], 0.04, "stereo")
    T_right = np.eye(4)
    T_right[0, 3] = -0.1
    L = _draw_textureless(truth, 0.5, K, np.eye(4), rng)
    R = _draw_textureless(truth, 0.5, K, T_right, rng)
    lines_left = silhouette_lines(truth.point, truth.direction, truth.radius, K)
    lines_right = silhouette_lines(T_right[:3, :3] @ truth.point + T_right[:3, 3], truth.direction, truth.radius, K)
    ends = np.array([truth.point - 0.2 * truth.direction, truth.point + 0.2 * truth.direction]) @ K.T
    ends = ends[:, :2] / ends[:, 2:]
    found = search_pair(L, R, lines_left, np.stack([ends, ends]), (20.0, 140.0))
    assert found is not None
    assert np.all(np.asarray(found.contrast) > 0.8)  # the same drawn edges: as strong as on the left
    for ln, e in zip(found.lines, found.ends, strict=True):
        k = int(np.argmax(lines_right[:, :2] @ ln[:2]))
        for p in e:  # both ends of the found line on the drawn contour
            assert abs(lines_right[k] @ [*p, 1.0]) < 1.0, (found.disparity_px, lines_right[k] @ [*p, 1.0])
    flat = cv2.GaussianBlur(R, (0, 0), 25)  # the seabed without the pipe's edges
    assert search_pair(L, flat, lines_left, np.stack([ends, ends]), (20.0, 140.0)) is None
    with pytest.raises(ValueError, match="d_range"):
        search_pair(L, R, lines_left, np.stack([ends, ends]), (140.0, 20.0))


def test_trusted_silhouettes_skip_the_fit_only_when_asked():
    """Coastal water, cell pair 51 of seed 0: both views' silhouettes with the cloud's depth are trusted but too
    uncertain on their own; the default path fits the cloud, and the fit makes the fused estimate reliable.
    With lazy_fit_trusted the fit is skipped: the same silhouettes, within the Fig. 7 criteria, but the result is
    not present and its fusion not reliable (no cloud fit to stand in for it)."""
    from detect.evaluation.pose import CellPairs, cell_sample

    s = cell_sample(CellPairs(52, 0, "coastal"), 51)
    truth = s.cylinders[0]
    cfg = StereoOptions(cloud=CloudOptions(block_size=15), radius=truth.radius)
    fit = detect_stereo(s.left, s.right, s.rectification, cfg)
    assert fit.present and fit.fit is not None and not fit.fit_skipped and "fit" in fit.timings_ms
    assert fit.fused.reliable and "cloud" in fit.fused.used, fit.fused.message
    assert axis_errors(fit.fused.axis, truth).success()
    skip = detect_stereo(s.left, s.right, s.rectification, replace(cfg, lazy_fit_trusted=True))
    assert skip.fit is None and skip.fit_skipped and not skip.present and "fit" not in skip.timings_ms
    assert skip.fused.trusted and not skip.fused.reliable and skip.fused.used == ("silhouette+depth",)
    assert axis_errors(skip.fused.axis, truth).success()
    assert skip.normals is None and skip.axis is skip.fused.axis
