"""calib.handeye on real data: Tabb's Dataset 1 (OpenCV's regression data, with Tabb's reference solution) and
the ETH-ASL robot-arm pose streams (methods agree; inverted camera poses are caught).

Convention: ``T_bf`` = ``T_base_flange`` (N, 4, 4), ``T_cb`` = ``T_cam_board`` (N, 4, 4).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.handeye import CLOSED_FORM_METHODS, METHODS, calibrate_hand_eye, motion_quality, tsai_lenz
from calib.real_sets import load_ethz, load_tabb, orthonormal
from robots.frames import inv_T, make_T, pose_error, rotation_angle


@pytest.fixture(scope="module")
def tabb():
    return load_tabb()


def test_tabb_tsai_equals_opencv(tabb):
    T_bf, T_cb, _, _ = tabb
    R, t = cv2.calibrateHandEye(
        T_bf[:, :3, :3], T_bf[:, :3, 3], T_cb[:, :3, :3], T_cb[:, :3, 3], method=cv2.CALIB_HAND_EYE_TSAI
    )
    e_t, e_r = pose_error(tsai_lenz(T_bf, T_cb), make_T(R, t.ravel()))
    assert e_t < 1e-6 * 1000 and e_r < 1e-6  # 1e-6 m in this data's mm


@pytest.mark.parametrize("method", METHODS)
def test_tabb_every_method_against_tabbs_reference(tabb, method):
    """Compared with Tabb's reprojection-error solution (rwhe_AA_RPI), OpenCV's own test tolerance:
    1 deg and 50 mm. The reference is not ground truth; OpenCV's methods are 40-46 mm / 0.3-0.6 deg from it."""
    T_bf, T_cb, X_ref, Y_ref = tabb
    r = calibrate_hand_eye(T_bf, T_cb, method)
    e_t, e_r = pose_error(r.T_flange_cam, X_ref)
    assert e_t < 50.0 and np.degrees(e_r) < 1.0
    e_t, e_r = pose_error(r.T_base_board, Y_ref)
    assert e_t < 50.0 and np.degrees(e_r) < 1.0
    if method == "refined":
        # robust refinement lands nearer Tabb's (reprojection-based) reference than any closed form
        assert e_t < 40.0 and np.degrees(pose_error(r.T_flange_cam, X_ref)[1]) < 0.3
    if method == "auto":
        _assert_never_worse_than_a_closed_form(r)
        # Tabb's 88 views: 5 folds; Andreff and the refinement predict the held-out board poses best (4.4-4.8 vs
        # 6.8-7.9 mm for the others); the covariance prices the result at mm level in this data's mm (2 m away)
        assert r.loo.folds == 5 and r.method in ("andreff", "refined")
        assert 1.0 < r.covariance.trans_mm / 1000.0 < 20.0  # data in mm: trans_mm reads 1000 x mm
        # the pose-level model holds: held-out as good as the fit (1.01x), no consensus to depart from
        assert r.model.holds and r.model.heldout_ratio < 1.5


def _assert_never_worse_than_a_closed_form(r):
    """The issue's target: the default's held-out score is no worse than the best closed form's."""
    best_cf = min(r.loo.score_of(m).score for m in CLOSED_FORM_METHODS if np.isfinite(r.loo.score_of(m).score))
    assert r.loo.score_of(r.method).score <= best_cf
    assert {s.method for s in r.loo.scores} >= {*CLOSED_FORM_METHODS, "refined"}


def test_tabb_quality_report(tabb):
    T_bf, T_cb, _, _ = tabb
    q = motion_quality(T_bf, T_cb)
    assert q.ok and q.axis_spread > 0.3 and q.fit_deg < 1.0  # a good real data set
    q_inv = motion_quality(T_bf, inv_T(T_cb))
    assert not q_inv.ok  # fed the wrong way round: caught


@pytest.fixture(scope="module")
def ethz():
    return load_ethz()


def test_ethz_methods_agree(ethz):
    T_bf, T_board_cam = ethz
    T_cb = inv_T(T_board_cam)
    res = {m: calibrate_hand_eye(T_bf, T_cb, m) for m in METHODS}
    Ts = [r.T_flange_cam for r in res.values()]
    rot = max(np.degrees(rotation_angle(a[:3, :3], b[:3, :3])) for a in Ts for b in Ts)
    trans = max(np.linalg.norm(a[:3, 3] - b[:3, 3]) for a in Ts for b in Ts)
    # deg; the streams are unsynchronised (median angle mismatch ~0.3 deg); the closed forms agree within 0.08 deg,
    # the pose refinement lies 0.57 deg from them (the robust per-component one lay 0.43 deg; "auto" overrules it)
    assert rot < 0.65
    assert trans < 0.015  # m
    np.testing.assert_allclose(res["park"].T_flange_cam[:3, 3], [0.0003, -0.0193, -0.0008], atol=5e-3)  # SOURCE.md
    _assert_never_worse_than_a_closed_form(res["auto"])
    # the refinement lies 0.43 deg from the agreeing Park/Horaud/Daniilidis without predicting the held-out views
    # significantly better (unsynchronised samples break its model): "auto" lands with the closed forms
    assert res["auto"].method in ("park", "horaud", "daniilidis") and res["auto"].loo.consensus
    # the flag's figures do not see it without corners (held-out 1.04x the fit): the consensus rule catches this set
    assert res["auto"].model.holds and res["auto"].model.heldout_ratio < 1.5
    # unsynchronised streams: the session's own noise says a few mm and tenths of a degree per pose
    assert 1.0 < res["auto"].noise.robot_trans_mm < 20.0 and res["auto"].covariance.trans_mm < 10.0


def test_ethz_inverted_camera_poses_are_caught(ethz):
    """The file holds the camera pose in the target frame; using it as target2cam must not be solved silently."""
    T_bf, T_board_cam = ethz
    q = motion_quality(T_bf, T_board_cam)
    assert not q.ok and q.fit_deg > 5.0
    assert q.fit_alternatives_deg["camera inverted"] < 1.0
    with pytest.raises(ValueError, match="camera poses look inverted"):
        calibrate_hand_eye(T_bf, T_board_cam)


@pytest.mark.realdata
def test_tabb_corner_detection_matches_opencv_extrinsics(shared_data):
    """Our detector on two of Tabb's images gives the board poses of OpenCV's cali.txt (to ~1 mm at 2 m)."""
    from calib.board import Checkerboard, board_pose, detect_board
    from robots.camera import CameraIntrinsics

    d = shared_data / "tabb-rwhec-dataset1"
    lines = (d / "opencv_extra_testdata" / "cali.txt").read_text().splitlines()[1:3]
    board = Checkerboard(8, 6, 28.5)  # mm, like the data
    for line in lines:
        name, *vals = line.split()
        v = np.array(vals, dtype=float)
        intr = CameraIntrinsics(v[:9].reshape(3, 3), 640, 480, v[21:26])
        img = cv2.imread(
            str(d / "images" / name.replace("image", "image0") if len(name) == 10 else d / "images" / name)
        )
        det = detect_board(img, board)
        T = board_pose(intr, det.corners, det.object_points)
        T_ref = make_T(orthonormal(v[9:18].reshape(3, 3)), v[18:21])
        # 8x6 is half-turn ambiguous: accept the reference or its half turn about the board centre
        flip = make_T(np.diag([-1.0, -1.0, 1.0]), [7 * 28.5, 5 * 28.5, 0.0])
        e = min(pose_error(T, T_ref)[0], pose_error(T @ flip, T_ref)[0])
        assert e < 5.0  # mm at ~2 m
