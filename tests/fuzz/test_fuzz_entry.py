"""Property-based fuzzing of the public entry points: every call either raises a ``ValueError`` (or a typed robot
error) whose message names the argument, or returns a result that passes its own validity checks.

Inputs are hostile but realistic: NaN and inf entries, zero and huge scales, wrong shapes, non-rigid matrices,
degenerate geometry. ``max_examples`` is small (the suite budget); ``scripts/bench_robustness.py`` runs hundreds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from approach.alignment import delta_theta_from_lines
from approach.viewpoint import viewpoint_pose
from calib.handeye import calibrate_hand_eye
from calib.registration import register_stereo
from calib.synthetic import synthetic_eye_in_hand
from detect.cylinder import CylinderCriterion, fit_cylinder
from detect.evaluation.pose import NON_CYLINDERS, make_non_cylinder_cloud, make_synthetic_cloud
from detect.pipeline import DetectOptions, detect
from detect.stereo import MatcherOptions, compute_disparity
from robots.camera import CameraIntrinsics
from robots.check import check_K
from robots.frames import as_T, inv_T, look_at, make_T, transform_points
from robots.kinematics import ArmModel

_ARM = ArmModel.ur5()  # shared, never mutated
FAST = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SPECIAL = st.sampled_from([0.0, -0.0, 1.0, -1.0, 1e-12, 1e12, math.nan, math.inf, -math.inf])
FLOAT = st.one_of(st.floats(-10, 10, allow_nan=False), SPECIAL)


def _rigid_ok(T: np.ndarray) -> None:
    """A result pose: finite, last row [0 0 0 1], a proper rotation (``as_T`` raises otherwise)."""
    as_T(T)


def _names(e: ValueError, *names: str) -> None:
    msg = str(e)
    assert msg and any(n in msg for n in names), f"message does not name {names}: {msg!r}"


def _corrupt(A: np.ndarray, mode: int, rng: np.random.Generator) -> np.ndarray:
    """A copy of the (..., 4, 4) poses broken in one of several ways (0: intact)."""
    B = np.array(A, dtype=np.float64)
    flat = B.reshape(-1, 4, 4)
    k = int(rng.integers(len(flat)))
    if mode == 1:
        flat[k, 0, 0] = np.nan
    elif mode == 2:
        flat[k, :3, :3] *= 2.0  # scaled, not rigid
    elif mode == 3:
        flat[k, 3] = [0, 0, 1, 1]
    elif mode == 4:
        flat[k, :3, 3] = np.inf
    elif mode == 5:
        flat[k, :3, :3] = np.diag([1.0, 1.0, -1.0])  # a reflection
    return B


def _random_T(rng: np.random.Generator) -> np.ndarray:
    return make_T(Rotation.random(random_state=int(rng.integers(2**31))).as_matrix(), rng.normal(0, 1, 3))


# ------------------------------------------------------------------------------------------------ frame helpers
@FAST
@given(st.integers(0, 2**31), st.integers(0, 5))
def test_frame_helpers_refuse_broken_poses(seed, mode):
    rng = np.random.default_rng(seed)
    T = _corrupt(_random_T(rng), mode, rng)
    for fn, args, name in (
        (inv_T, (T,), "T"),
        (transform_points, (T, rng.normal(size=(5, 3))), "T_a_b"),
        (as_T, (T,), "T"),
        (make_T, (T[:3, :3], T[:3, 3]), "R"),
    ):
        try:
            out = fn(*args)
        except ValueError as e:
            assert mode != 0, f"{fn.__name__} refused a rigid pose: {e}"
            _names(e, name, "t must")
            continue
        assert mode == 0 or (fn is make_T and mode == 3), f"{fn.__name__} passed a broken pose (mode {mode})"
        assert np.all(np.isfinite(out))
    if mode == 0:
        np.testing.assert_allclose(inv_T(T) @ T, np.eye(4), atol=1e-9)


@FAST
@given(st.lists(FLOAT, min_size=3, max_size=3), st.lists(FLOAT, min_size=3, max_size=3))
def test_look_at_is_rigid_or_refuses(eye, target):
    try:
        T = look_at(eye, target)
    except ValueError as e:
        _names(e, "eye", "target", "look_at", "up")
        return
    _rigid_ok(T)
    np.testing.assert_allclose(T[:3, 3], eye)


# ------------------------------------------------------------------------------------------------ camera model
@FAST
@given(st.lists(FLOAT, min_size=9, max_size=9), st.integers(-5, 3000), st.integers(0, 9))
def test_intrinsics_are_valid_or_refused(k, width, n_dist):
    K = np.array(k).reshape(3, 3)
    K[2] = [0, 0, 1] if k[0] > -5 else K[2]
    try:
        intr = CameraIntrinsics(K, width, 480, np.zeros(n_dist))
    except ValueError as e:
        _names(e, "K", "width", "dist")
        return
    check_K(intr.K)
    assert intr.width > 0 and intr.dist.size in (0, 4, 5, 8)


# ------------------------------------------------------------------------------------------------ viewpoint, Δθ
@FAST
@given(
    st.lists(FLOAT, min_size=3, max_size=3),
    st.lists(FLOAT, min_size=3, max_size=3),
    st.lists(FLOAT, min_size=3, max_size=3),
    FLOAT,
    st.booleans(),
)
def test_viewpoint_pose_is_rigid_at_standoff_or_refused(point, axis, ray, standoff, with_origin):
    origin = [0.0, 0.0, 0.0] if with_origin else None
    try:
        T = viewpoint_pose(point, axis, ray, standoff, ray_origin=origin)
    except ValueError as e:
        _names(e, "axis_point", "axis_dir", "s_z", "standoff", "ray", "viewing direction", "parallel")
        return
    _rigid_ok(T)
    c = np.asarray(axis) / np.linalg.norm(axis)
    w = T[:3, 3] - np.asarray(point)
    # The standoff from the axis, to float64 rounding of the coordinates (the strategy reaches 1e12 m).
    tol = 1e-14 * (1.0 + float(np.abs(point).max()))
    assert np.linalg.norm(w - (w @ c) * c) == pytest.approx(standoff, rel=1e-6, abs=tol)


@FAST
@given(st.lists(FLOAT, min_size=6, max_size=6), st.booleans())
def test_delta_theta_in_range_or_refused(values, with_K):
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]]) if with_K else None
    try:
        d = delta_theta_from_lines(np.array(values).reshape(2, 3), K)
    except ValueError as e:
        _names(e, "lines", "line", "contour", "axis")
        return
    assert 0.0 <= d <= 90.0


def test_delta_theta_refuses_coincident_and_perpendicular_contours():
    for lines in ([[1, 0, -100], [1, 0, -100]], [[1, 0, -100], [0, 1, -100]]):
        for K in (None, np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])):
            with pytest.raises(ValueError, match="lines"):
                delta_theta_from_lines(lines, K)


# ------------------------------------------------------------------------------------------------ cylinder fit
@FAST
@given(st.integers(0, 2**31), st.sampled_from(NON_CYLINDERS), st.booleans())
@example(106761, "tiny", False)  # a 1 mm blob fitted as a 2 mm "reliable" cylinder at a 5 mm threshold
def test_fit_cylinder_on_non_cylinders_is_never_reliable(seed, shape, with_normals):
    rng = np.random.default_rng(seed)
    P = make_non_cylinder_cloud(rng, shape)
    N = None
    if with_normals:
        N = rng.normal(size=P.shape)
    try:
        fit = fit_cylinder(P, N, criterion=CylinderCriterion(0.005), seed=seed)
    except ValueError as e:
        _names(e, "points", "normals")
        return
    assert not fit.reliable, (shape, fit.message, fit.evidence)
    assert fit.message != "ok"


def test_non_cylinder_clouds_refuse_an_unknown_shape():
    with pytest.raises(ValueError, match="shape must be one of plane, sphere"):
        make_non_cylinder_cloud(np.random.default_rng(0), "torus")


@FAST
@given(st.floats(0.5, 20.0), st.integers(0, 2**31))
def test_fit_cylinder_impossible_radius_range_is_unreliable(lo, seed):

    c = make_synthetic_cloud(np.random.default_rng(seed), n_cylinder=1500, n_plane=500)
    fit = fit_cylinder(c.points, c.normals, criterion=CylinderCriterion(0.005, radius_range=(lo, 2 * lo)), seed=0)
    assert not fit.reliable, fit.message


@FAST
@given(st.lists(st.lists(FLOAT, min_size=3, max_size=3), min_size=0, max_size=12))
def test_fit_cylinder_bad_clouds_raise_naming_points(rows):
    try:
        fit = fit_cylinder(np.array(rows, dtype=np.float64).reshape(-1, 3))
    except ValueError as e:
        _names(e, "points", "finite")
        return
    assert 0.0 <= fit.fitness <= 1.0 and (not fit.reliable or fit.axis is not None)


# ---------------------------------------------------------------------------------------------- hand-eye, registration
@pytest.fixture(scope="module")
def handeye_set():
    return synthetic_eye_in_hand(10, np.random.default_rng(3))


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(0, 2**31), st.integers(0, 5), st.sampled_from(["tsai", "park", "refined"]), st.booleans())
def test_hand_eye_on_damaged_inputs(handeye_set, seed, mode, method, corrupt_camera):
    rng = np.random.default_rng(seed)
    A, B = handeye_set.T_base_flange, handeye_set.T_cam_board
    if corrupt_camera:
        B = _corrupt(B, mode, rng)
    else:
        A = _corrupt(A, mode, rng)
    try:
        res = calibrate_hand_eye(A, B, method, refine=None) if method != "refined" else calibrate_hand_eye(A, B)
    except ValueError as e:
        assert mode != 0, e
        _names(e, "T_base_flange", "T_cam_board")
        return
    assert mode == 0, f"damaged input (mode {mode}) solved silently"
    _rigid_ok(res.T_flange_cam)
    assert np.linalg.norm(res.T_flange_cam[:3, 3] - handeye_set.T_flange_cam[:3, 3]) < 0.01  # 10 mm: 10 poses


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(0, 2**31), st.integers(0, 5), st.integers(0, 2))
def test_registration_on_damaged_inputs(handeye_set, seed, mode, which):
    rng = np.random.default_rng(seed)
    d = handeye_set
    T_base_stereo = make_T(Rotation.from_rotvec([0.1, -2.0, 0.3]).as_matrix(), [1.0, 0.2, 0.8])
    T_stereo_board = np.linalg.inv(T_base_stereo) @ d.T_base_board
    args = [d.T_base_flange, d.T_flange_cam, d.T_cam_board, np.repeat(T_stereo_board[None], len(d.T_cam_board), 0)]
    k = (0, 2, 3)[which]
    args[k] = _corrupt(args[k], mode, rng)
    try:
        res = register_stereo(*args)
    except ValueError as e:
        assert mode != 0, e
        _names(e, "T_base_flange", "T_cam_board", "T_stereo_board")
        return
    assert mode == 0, f"damaged input (mode {mode}) registered silently"
    _rigid_ok(res.T_base_stereo)


# ------------------------------------------------------------------------------------------------ kinematics
@FAST
@given(st.lists(FLOAT, min_size=6, max_size=6))
def test_fk_is_rigid_or_refused(q):
    arm = _ARM
    try:
        T = arm.fk(q)
    except ValueError as e:
        _names(e, "q")
        return
    _rigid_ok(T)


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 5))
def test_ik_reaches_the_pose_or_refuses(seed, mode):
    arm = _ARM
    rng = np.random.default_rng(seed)
    q = rng.uniform(-2.0, 2.0, 6)
    T = _corrupt(arm.fk(q), mode, rng)
    try:
        sol = arm.ik(T, q_near=q + 0.05, rng=np.random.default_rng(0))
    except ValueError as e:
        assert mode != 0, e
        _names(e, "T_base_frame", "T", "reach", "pose")
        return
    assert mode == 0
    np.testing.assert_allclose(arm.fk(sol), T, atol=1e-6)


# ------------------------------------------------------------------------------------------------ detect
@settings(max_examples=10, deadline=None)
@given(
    st.sampled_from([(0, 0, 3), (1, 1, 3), (40, 30, 3), (120, 160, 3), (60, 80), (60, 80, 4), (60, 80, 1)]),
    st.sampled_from([np.uint8, np.float32, np.uint16]),
    st.integers(0, 2**31),
)
def test_detect_on_odd_images(shape, dtype, seed):
    rng = np.random.default_rng(seed)
    img = (rng.random(shape) * 255).astype(dtype)
    try:
        det = detect(img)
    except ValueError as e:
        _names(e, "image")
        return
    assert isinstance(det.present, bool)
    assert not det.present or det.lines is not None


@FAST
@given(FLOAT, st.lists(FLOAT, min_size=9, max_size=9), st.integers(-3, 100))
def test_detect_options_refuse_bad_values(radius, k, work_width):
    K = np.array(k).reshape(3, 3)
    try:
        opts = DetectOptions(radius=radius, K=K, work_width=work_width)
    except ValueError as e:
        _names(e, "radius", "K", "work_width")
        return
    assert opts.radius > 0 and math.isfinite(opts.radius)
    check_K(opts.K)
    assert opts.work_width >= 32


# ------------------------------------------------------------------------------------------------ stereo
@settings(max_examples=15, deadline=None)
@given(
    st.integers(1, 60),
    st.integers(1, 90),
    st.sampled_from([5, 9, 15]),
    st.one_of(st.none(), st.lists(st.one_of(st.integers(-20, 100), st.just(math.nan)), min_size=4, max_size=4)),
    st.integers(0, 2**31),
)
def test_block_matching_on_small_frames_and_odd_rois(h, w, block, roi, seed):
    """Issue 17 found a crop exactly one block high made OpenCV raise: now a disparity map or a ValueError."""
    rng = np.random.default_rng(seed)
    L = (rng.random((h, w)) * 255).astype(np.uint8)
    try:
        res = compute_disparity(L, np.roll(L, -2, axis=1), MatcherOptions(block_size=block), roi=roi)
    except ValueError as e:
        _names(e, "roi", "left_rect", "image")
        return
    assert res.disparity.shape == (h, w)
    ok = np.isfinite(res.disparity)
    assert np.all(res.disparity[ok] >= 0)
