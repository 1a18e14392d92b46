"""calib.handeye on synthetic data with known truth: Tsai-Lenz vs OpenCV, all methods, units, degenerate sets,
inverted inputs, outliers, eye-to-hand, and the refined accuracy target.

Convention: ``T_bf`` = ``T_base_flange`` (N, 4, 4), ``T_cb`` = ``T_cam_board`` (N, 4, 4).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from calib.handeye import (
    CLOSED_FORM_METHODS,
    METHODS,
    MotionCheckOptions,
    calibrate_eye_to_hand,
    calibrate_hand_eye,
    motion_quality,
    tsai_lenz,
)
from calib.handeye._refine import _corner_jacobian, _exp_se3
from calib.synthetic import run_trials, synthetic_eye_in_hand, synthetic_trial_solver
from robots.frames import inv_T, make_T, pose_error

X_TRUE = make_T(Rotation.from_euler("xyz", [10.0, -5.0, 80.0], degrees=True).as_matrix(), [0.03, -0.05, 0.08])
Y_TRUE = make_T(Rotation.from_euler("xyz", [180.0, 0.0, 30.0], degrees=True).as_matrix(), [0.5, 0.1, 0.02])


def _random_poses(rng, n, spread_rad=0.6, noise=0.0, X=X_TRUE, Y=Y_TRUE, scale=1.0):
    """Robot poses with random rotations (rotvec ~ N(0, spread)), camera poses consistent with X, Y, noise on
    the camera poses (rad and m, per axis); ``scale`` multiplies every length (unit test)."""
    T_bf = np.array(
        [
            make_T(Rotation.from_rotvec(rng.normal(size=3) * spread_rad).as_matrix(), rng.normal(size=3) * 0.2)
            for _ in range(n)
        ]
    )
    T_cb = inv_T(X) @ inv_T(T_bf) @ Y
    if noise:
        dR = Rotation.from_rotvec(rng.normal(size=(n, 3)) * noise).as_matrix()
        T_cb[:, :3, :3] = dR @ T_cb[:, :3, :3]
        T_cb[:, :3, 3] += rng.normal(size=(n, 3)) * noise
    T_bf[:, :3, 3] *= scale
    T_cb[:, :3, 3] *= scale
    return T_bf, T_cb


def _cv_tsai(T_bf, T_cb):
    R, t = cv2.calibrateHandEye(
        T_bf[:, :3, :3], T_bf[:, :3, 3], T_cb[:, :3, :3], T_cb[:, :3, 3], method=cv2.CALIB_HAND_EYE_TSAI
    )
    return make_T(R, t.ravel())


# ------------------------------------------------------------------------------------- Tsai-Lenz vs OpenCV
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("noise", [0.0, 1e-3, 1e-2])
def test_tsai_equals_opencv(seed, noise):
    rng = np.random.default_rng(seed)
    T_bf, T_cb = _random_poses(rng, 12, spread_rad=[0.3, 0.6, 1.0, 2.0][seed], noise=noise)
    # 1e-2 rad and m per pose is beyond what the motion checks accept (motions fit to 2 deg / 5 %): the formula
    # itself is compared there, the checked function everywhere else
    ours = tsai_lenz(T_bf, T_cb, motion=None) if noise >= 1e-2 else tsai_lenz(T_bf, T_cb)
    cv = _cv_tsai(T_bf, T_cb)
    e_t, e_r = pose_error(ours, cv)
    assert e_t < 1e-6 and e_r < 1e-6  # the tolerance (m, rad); same pairs, same equations
    if noise == 0.0:
        e_t, e_r = pose_error(ours, X_TRUE)
        assert e_t < 1e-9 and e_r < 1e-9  # exact up to round-off on noise-free input


def test_tsai_equals_opencv_in_millimetres():
    rng = np.random.default_rng(7)
    T_bf, T_cb = _random_poses(rng, 15, noise=2e-3, scale=1000.0)
    ours, cv = tsai_lenz(T_bf, T_cb), _cv_tsai(T_bf, T_cb)
    assert np.abs(ours[:3, 3] - cv[:3, 3]).max() < 1e-6 * 1000  # 1e-6 m expressed in mm
    assert pose_error(ours, cv)[1] < 1e-6


@settings(deadline=None, max_examples=20)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(4, 25), spread=st.floats(0.25, 2.5))
def test_tsai_equals_opencv_property(seed, n, spread):
    rng = np.random.default_rng(seed)
    T_bf, T_cb = _random_poses(rng, n, spread_rad=spread, noise=5e-3)
    try:
        ours = tsai_lenz(T_bf, T_cb)
    except ValueError:  # fewer than 2 motions in OpenCV's 17-116 deg band: OpenCV fails too (logs, identity)
        return
    e_t, e_r = pose_error(ours, _cv_tsai(T_bf, T_cb))
    assert e_t < 1e-6 and e_r < 1e-6


# ------------------------------------------------------------------------------------------ all methods
@pytest.mark.parametrize("method", METHODS)
def test_every_method_exact_on_noise_free_data(method):
    rng = np.random.default_rng(1)
    T_bf, T_cb = _random_poses(rng, 10)
    r = calibrate_hand_eye(T_bf, T_cb, method)
    e_t, e_r = pose_error(r.T_flange_cam, X_TRUE)
    assert e_t < 1e-6 and e_r < 1e-6  # closed forms are exact without noise; refinement keeps it
    assert pose_error(r.T_base_board, Y_TRUE)[0] < 1e-6
    assert r.residual_rot_deg.shape == (10,) and r.residual_trans_mm.max() < 1e-3
    if method == "auto":  # the held-out winner, named, with every candidate's score
        assert r.method == r.loo.winner and r.method in METHODS and len(r.loo.scores) == 6
    else:
        assert r.method == method


@pytest.mark.parametrize("method", METHODS)
def test_results_do_not_depend_on_length_unit(method):
    """Same data in m and in mm gives the same answer (OpenCV's raw Daniilidis does not: see below)."""
    rng = np.random.default_rng(3)
    T_bf, T_cb = _random_poses(rng, 15, noise=2e-3)
    r_m = calibrate_hand_eye(T_bf, T_cb, method)
    T_bf_mm, T_cb_mm = T_bf.copy(), T_cb.copy()
    T_bf_mm[:, :3, 3] *= 1000.0
    T_cb_mm[:, :3, 3] *= 1000.0
    r_mm = calibrate_hand_eye(T_bf_mm, T_cb_mm, method)
    T = r_mm.T_flange_cam.copy()
    T[:3, 3] /= 1000.0
    e_t, e_r = pose_error(T, r_m.T_flange_cam)
    assert e_t < 1e-7 and e_r < 1e-7  # only round-off differs


def test_opencv_daniilidis_is_unit_dependent_but_ours_is_not():
    """The reason we normalise: on the same noisy data in mm OpenCV's Daniilidis drifts, ours does not."""
    rng = np.random.default_rng(3)
    T_bf, T_cb = _random_poses(rng, 15, noise=2e-3, scale=1000.0)
    R, t = cv2.calibrateHandEye(
        T_bf[:, :3, :3], T_bf[:, :3, 3], T_cb[:, :3, :3], T_cb[:, :3, 3], method=cv2.CALIB_HAND_EYE_DANIILIDIS
    )
    raw_err = np.degrees(pose_error(make_T(R, t.ravel()), X_TRUE)[1])
    ours_err = np.degrees(pose_error(calibrate_hand_eye(T_bf, T_cb, "daniilidis").T_flange_cam, X_TRUE)[1])
    assert ours_err < 0.5  # noise of 2e-3 rad per pose
    assert raw_err > 2 * ours_err


# ------------------------------------------------------------------------------------------- degenerate
def test_fewer_than_three_poses():
    rng = np.random.default_rng(0)
    T_bf, T_cb = _random_poses(rng, 2)
    with pytest.raises(ValueError, match="at least 3 poses"):
        calibrate_hand_eye(T_bf, T_cb)
    with pytest.raises(ValueError, match="pair up"):
        calibrate_hand_eye(T_bf, T_cb[:1])


def test_rotations_about_one_axis_raise_where_opencv_is_silent():
    """10 motions about one axis: OpenCV returns a rotation without complaint; we raise, naming the axis."""
    rng = np.random.default_rng(2)
    axis = np.array([0.0, 0.0, 1.0])
    T_bf = np.array(
        [make_T(Rotation.from_rotvec(axis * a).as_matrix(), rng.normal(size=3) * 0.2) for a in np.linspace(0, 1.5, 11)]
    )
    T_cb = inv_T(X_TRUE) @ inv_T(T_bf) @ Y_TRUE
    dR = Rotation.from_rotvec(rng.normal(size=(11, 3)) * 1e-3).as_matrix()
    T_cb[:, :3, :3] = dR @ T_cb[:, :3, :3]
    cv_err = np.degrees(pose_error(_cv_tsai(T_bf, T_cb), X_TRUE)[1])
    assert cv_err > 1.0  # OpenCV's answer is wrong by more than a degree, silently
    with pytest.raises(ValueError, match="one axis"):
        calibrate_hand_eye(T_bf, T_cb)
    q = motion_quality(T_bf, T_cb)
    assert q.axis_spread < 0.05 and not q.ok


def test_too_small_rotations():
    rng = np.random.default_rng(4)
    T_bf, T_cb = _random_poses(rng, 10, spread_rad=np.radians(1.0))
    with pytest.raises(ValueError, match="rotations too small"):
        calibrate_hand_eye(T_bf, T_cb)


def test_pure_translations():
    rng = np.random.default_rng(5)
    T_bf = np.array([make_T(np.eye(3), rng.normal(size=3) * 0.2) for _ in range(8)])
    T_cb = inv_T(X_TRUE) @ inv_T(T_bf) @ Y_TRUE
    with pytest.raises(ValueError, match="pure translations"):
        calibrate_hand_eye(T_bf, T_cb, "park")


def test_checks_can_be_disabled():
    rng = np.random.default_rng(4)
    T_bf, T_cb = _random_poses(rng, 10, spread_rad=np.radians(1.0))
    r = calibrate_hand_eye(T_bf, T_cb, "park", motion=MotionCheckOptions(raise_on_error=False))
    assert not r.quality.ok  # the report still says what is wrong


@pytest.mark.parametrize("which", ["camera", "robot"])
def test_inverted_poses_are_caught(which):
    rng = np.random.default_rng(6)
    d = synthetic_eye_in_hand(15, rng)
    T_bf, T_cb = d.T_base_flange, d.T_cam_board
    if which == "camera":
        T_cb = inv_T(T_cb)
    else:
        T_bf = inv_T(T_bf)
    q = motion_quality(T_bf, T_cb)
    assert not q.ok and q.fit_deg > 5.0  # a consistent set fits to ~0.1 deg
    with pytest.raises(ValueError, match=f"{which} poses look inverted"):
        calibrate_hand_eye(T_bf, T_cb)


def test_unknown_method_and_missing_corner_inputs():
    rng = np.random.default_rng(0)
    T_bf, T_cb = _random_poses(rng, 6)
    with pytest.raises(ValueError, match="unknown hand-eye method"):
        calibrate_hand_eye(T_bf, T_cb, "magic")
    with pytest.raises(ValueError, match="intrinsics"):
        calibrate_hand_eye(T_bf, T_cb, corners=[np.zeros((4, 2))] * 6)


# ------------------------------------------------------------------------------------ noise and outliers
def test_refined_meets_accuracy_target_on_realistic_noise():
    """20 poses, corner noise 0.2 px, robot repeatability 0.1 mm: within 0.5 mm and 0.05 deg (issue target)."""
    for seed in range(3):
        d = synthetic_eye_in_hand(20, np.random.default_rng(100 + seed), corner_noise_px=0.2, robot_noise_m=1e-4)
        r = calibrate_hand_eye(
            d.T_base_flange, d.T_cam_board, "refined", corners=d.corners, object_points=d.object_points,
            intrinsics=d.intrinsics,
        )  # fmt: skip
        e_t, e_r = pose_error(r.T_flange_cam, d.T_flange_cam)
        assert e_t < 0.5e-3 and np.degrees(e_r) < 0.05
        # 2-D RMS of 0.2 px per axis is 0.28 px; the robot's 0.1 mm adds ~0.1 px
        assert 0.2 < r.rms_px < 0.4
        tsai = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, "tsai")
        assert pose_error(tsai.T_flange_cam, d.T_flange_cam)[0] > e_t * 0.8  # refinement is not worse than Tsai


def test_outlier_sample_is_rejected():
    d = synthetic_eye_in_hand(20, np.random.default_rng(11))
    T_cb = d.T_cam_board.copy()
    T_cb[7, :3, :3] = Rotation.from_euler("x", 4.0, degrees=True).as_matrix() @ T_cb[7, :3, :3]  # a bad PnP
    T_cb[7, :3, 3] += [0.01, 0.0, 0.02]
    r = calibrate_hand_eye(d.T_base_flange, T_cb, "refined")
    assert 7 in r.rejected and len(r.rejected) <= 2
    e_t, e_r = pose_error(r.T_flange_cam, d.T_flange_cam)
    assert e_t < 1e-3 and np.degrees(e_r) < 0.1  # as good as without the outlier (pose-only refinement)
    park = calibrate_hand_eye(d.T_base_flange, T_cb, "park")
    assert pose_error(park.T_flange_cam, d.T_flange_cam)[0] > 2 * e_t  # the closed form is dragged by it
    assert r.residual_rot_deg[7] > 2.0  # and the per-sample residual points at it
    auto = calibrate_hand_eye(d.T_base_flange, T_cb)  # held-out scoring sees that the closed forms are dragged
    assert auto.method == "refined" and auto.loo.margin > 2.0


def test_eye_to_hand():
    """Fixed camera, board on the tool: T_base_cam and T_flange_board recovered (noise-free and noisy)."""
    rng = np.random.default_rng(8)
    T_base_cam = make_T(Rotation.from_euler("xyz", [-120.0, 0.0, 90.0], degrees=True).as_matrix(), [1.2, 0.0, 0.8])
    T_flange_board = make_T(Rotation.from_euler("z", 15.0, degrees=True).as_matrix(), [0.0, 0.02, 0.05])
    T_bf = np.array(
        [
            make_T(
                Rotation.from_rotvec(rng.normal(size=3) * 0.5).as_matrix(), [0.5, 0.0, 0.5] + rng.normal(size=3) * 0.1
            )
            for _ in range(15)
        ]
    )
    T_cb = inv_T(T_base_cam) @ T_bf @ T_flange_board
    for method in CLOSED_FORM_METHODS + ("refined",):
        r = calibrate_eye_to_hand(T_bf, T_cb, method)
        assert pose_error(r.T_base_cam, T_base_cam)[0] < 1e-6 and pose_error(r.T_flange_board, T_flange_board)[0] < 1e-6
    Tc_noisy = T_cb.copy()
    Tc_noisy[:, :3, 3] += rng.normal(size=(15, 3)) * 5e-4
    r = calibrate_eye_to_hand(T_bf, Tc_noisy)
    assert pose_error(r.T_base_cam, T_base_cam)[0] < 2e-3  # 0.5 mm camera noise, 15 poses
    with pytest.raises(ValueError, match="look inverted"):  # which stream is ambiguous from motions alone
        calibrate_hand_eye(T_bf, T_cb)  # eye-to-hand data given to the eye-in-hand solver


def test_table_iv_stds_under_half_a_millimetre():
    """Repeated simulated calibrations (20 poses each): std of x, y, z well under the 0.5 mm target."""
    stats = run_trials(10, synthetic_trial_solver(20), np.random.default_rng(2024), method="refined", n_poses=20)
    assert np.all(stats.std_mm < 0.5)
    assert stats.trans_err.max() < 0.5e-3 and np.degrees(stats.rot_err.max()) < 0.05


def test_bundle_adjustment_jacobian_equals_central_differences():
    """The analytic Jacobian of the corner bundle adjustment against central differences of its forward model
    (each corner through ``inv(X') inv(A_i exp(d_i)) Y'`` and the pinhole with skew), at a point away from zero."""
    rng = np.random.default_rng(5)
    d = synthetic_eye_in_hand(4, rng)
    n, L = 4, 0.4
    K = d.intrinsics.K.copy()
    K[0, 1] = 0.7  # a skewed pinhole exercises every term
    P = np.concatenate([d.object_points] * n)
    sample_of = np.repeat(np.arange(n), len(d.object_points))
    mask = rng.random(len(P)) > 0.2  # some corners dropped, as the clipping does
    keep = np.array([True, True, False, True])  # one sample rejected: its prior rows go
    Ainv = inv_T(d.T_base_flange)
    db = rng.normal(0.0, 1e-3, (n, 6))
    # each correction's whitening, full as the joint model's s_q^2 J J^T gives it (a diagonal one is a special case)
    M = rng.normal(0.0, 3e-4, (n, 6, 6))
    Wp = np.linalg.inv(np.linalg.cholesky(M @ np.swapaxes(M, 1, 2) + 1e-8 * np.eye(6)))

    def residual(p):
        Xp, Yp = d.T_flange_cam @ _exp_se3(p[:6], L), d.T_base_board @ _exp_se3(p[6:12], L)
        dd = db + p[12:].reshape(n, 6)
        T = np.array([inv_T(Xp) @ inv_T(_exp_se3(dd[i], L)) @ Ainv[i] @ Yp for i in range(n)])[sample_of]
        Pc = np.einsum("kij,kj->ki", T[:, :3, :3], P) + T[:, :3, 3]
        uv = (Pc / Pc[:, 2:]) @ K.T
        return np.concatenate([(uv[mask, :2] / 0.3).ravel(), np.einsum("nij,nj->ni", Wp[keep], dd[keep]).ravel()])

    p = rng.normal(0.0, 0.02, 12 + 6 * n)
    J = _corner_jacobian(
        d.T_flange_cam, d.T_base_board, Ainv, db, P, sample_of, mask, keep, K, L, 0.3, Wp
    )(p).toarray()
    h = 1e-6
    J_fd = np.column_stack([(residual(p + h * e) - residual(p - h * e)) / (2 * h) for e in np.eye(len(p))])
    assert J.shape == J_fd.shape
    assert np.max(np.abs(J - J_fd)) < 1e-5 * np.max(np.abs(J_fd))  # central differences' own error is ~h^2
