"""calib.next_view: the proposed view is visible and reduces the predicted uncertainty most; the stop rule."""

from __future__ import annotations

import numpy as np
import pytest

from calib.capture import plan_view_poses, predicted_in_image
from calib.handeye import (
    calibrate_hand_eye,
    covariance_of_X,
    error_bound,
    joint_view_covariances,
    predict_covariance,
    view_information,
)
from calib.next_view import NextViewOptions, choose_views, propose_next_view
from calib.synthetic import RealArmOptions, synthetic_eye_in_hand, synthetic_real_arm
from robots.frames import inv_T
from robots.kinematics import ArmModel


def _start(seed=7, n=6):
    d = synthetic_eye_in_hand(n, np.random.default_rng(seed), corner_noise_px=0.2, robot_noise_m=3e-4)
    r = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, "refined-poses", corners=d.corners,
                           object_points=d.object_points, intrinsics=d.intrinsics, motion=None)  # fmt: skip
    T_base_cam = plan_view_poses(d.T_base_board, d.object_points.mean(axis=0), 40, np.random.default_rng(seed + 1),
                                 max_tilt_deg=45.0, max_roll_deg=60.0)  # fmt: skip
    return d, r, T_base_cam @ inv_T(d.T_flange_cam)


def test_the_proposal_is_visible_and_the_best_of_the_candidates():
    d, r, cands = _start()
    o = NextViewOptions(target_mm=0.01, target_deg=0.001)  # out of reach: always propose
    p = propose_next_view(r, d.T_base_flange, d.T_cam_board, cands, d.object_points, d.intrinsics, o)
    assert p.index >= 0 and not p.reached and 0 < p.visible <= len(cands)
    T_cb = inv_T(r.T_flange_cam) @ inv_T(cands[p.index]) @ r.T_base_board
    assert predicted_in_image(d.intrinsics, T_cb, d.object_points, o.margin_px)
    now, after = predict_covariance(r, d.T_base_flange, d.T_cam_board, cands, d.object_points, d.intrinsics)
    assert p.after.trans_mm < now.trans_mm and p.after.rot_deg <= now.rot_deg  # information only adds
    # no visible candidate does better on the proposal's own score than the one proposed
    score = [max(c.bounds(o.confidence)[0] / o.target_mm, c.bounds(o.confidence)[1] / o.target_deg) for c in after]
    T_cbs = inv_T(r.T_flange_cam) @ inv_T(cands) @ r.T_base_board
    vis = [i for i, T in enumerate(T_cbs) if predicted_in_image(d.intrinsics, T, d.object_points, o.margin_px)]
    assert score[p.index] <= min(score[i] for i in vis) + 1e-9


def test_done_only_with_enough_views_and_a_met_target():
    d, r, cands = _start()
    loose = NextViewOptions(target_mm=100.0, target_deg=10.0)
    assert not propose_next_view(r, d.T_base_flange, d.T_cam_board, cands, d.object_points, d.intrinsics,
                                 loose).reached  # 6 views < min_poses  # fmt: skip
    d, r, cands = _start(n=10)
    assert propose_next_view(r, d.T_base_flange, d.T_cam_board, cands, d.object_points, d.intrinsics, loose).reached


def test_a_chosen_plan_beats_the_spiral_and_random_views_of_the_same_count():
    """1 mm robot noise: the translation of T_flange_cam is seen only through rotations, so the plan that spreads
    them (large rolls, tilts at the cap's edge) is predicted better than the spiral and random picks."""
    d = synthetic_eye_in_hand(4, np.random.default_rng(3))
    X, Y, P, K = d.T_flange_cam, d.T_base_board, d.object_points, d.intrinsics
    centre = P.mean(axis=0)
    cands = plan_view_poses(Y, centre, 120, np.random.default_rng(4), max_tilt_deg=50.0,
                            max_roll_deg=180.0) @ inv_T(X)  # fmt: skip
    noise = (1e-3, np.radians(0.02), 0.2)
    idx = choose_views(cands, 15, X, Y, P, K)

    def trans_mm(T_bf):
        return covariance_of_X(X, np.linalg.inv(view_information(X, Y, T_bf, P, K, *noise, 1.0).sum(0))[:6, :6],
                               1.0).trans_mm  # fmt: skip

    assert len(set(idx.tolist())) == 15
    for k in idx:
        assert predicted_in_image(K, inv_T(X) @ inv_T(cands[k]) @ Y, P, NextViewOptions().margin_px)
    chosen = trans_mm(cands[idx])
    spiral = trans_mm(plan_view_poses(Y, centre, 15, np.random.default_rng(5)) @ inv_T(X))
    rng = np.random.default_rng(6)
    vis = [k for k in range(len(cands)) if predicted_in_image(K, inv_T(X) @ inv_T(cands[k]) @ Y, P, 20.0)]
    randoms = [trans_mm(cands[rng.choice(vis, 15, replace=False)]) for _ in range(5)]
    assert chosen < 0.8 * spiral and chosen < 0.9 * min(randoms)
    assert 0.2 < chosen < 0.7  # 1 mm per axis over 15 views and up to ~1 rad of spread: a few tenths of a mm
    with pytest.raises(ValueError, match="show the whole board"):
        choose_views(cands[:10], 15, X, Y, P, K)
    with pytest.raises(ValueError, match="at least 1"):
        choose_views(cands, 0, X, Y, P, K)


@pytest.mark.parametrize("sigmas", [(1.0, 1.0, 1.0), (1.0, 0.3, 0.1), (0.2, 0.2, 1.0), (1.0, 0.0, 0.0)])
@pytest.mark.parametrize("p", [0.5, 0.95])
def test_the_error_bound_holds_the_error_with_the_stated_probability(sigmas, p):
    """The bound a target is compared with is the quantile of the error norm: checked against 100 000 Gaussian draws
    of a rotated covariance. The RMS norm times sqrt(chi2_3(p) / 3) was one only for an isotropic error."""
    rng = np.random.default_rng(1)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    cov = R @ np.diag(np.square(sigmas)) @ R.T
    e = rng.normal(size=(100_000, 3)) * sigmas
    want = np.quantile(np.linalg.norm(e, axis=1), p)
    assert error_bound(cov, p) == pytest.approx(want, rel=0.015)  # Box's approximation: < 1 % on these shapes
    # a stack gives each one's bound; four times the covariance, twice the radius
    assert error_bound(np.stack([cov, 4.0 * cov]), p) == pytest.approx([want, 2.0 * want], rel=0.015)
    if sigmas == (1.0, 0.0, 0.0) and p == 0.95:  # one weak axis: the old bound held 89 %, not 95 %
        old = np.sqrt(np.trace(cov)) * np.sqrt(7.8147 / 3.0)
        assert np.mean(np.linalg.norm(e, axis=1) <= old) == pytest.approx(0.893, abs=0.005)
    with pytest.raises(ValueError, match="confidence"):
        error_bound(cov, 1.0)


def test_the_refinement_reaches_the_cramer_rao_bound_the_views_are_chosen_on():
    """The Cramer-Rao bound of the simulator's own noise (1 mm per axis in the base frame, 0.02 deg at the flange,
    0.2 px): over 24 sessions the noise-weighted refinement's squared error is the bound's (it cannot do better,
    so a plan chosen on this information is chosen on what the estimator reaches); a closed form misses it in
    rotation (Park: 1.6x the bound's squared error on these sessions)."""
    noise = (1e-3, np.radians(0.02), 0.2)
    se = {"refined-poses": [], "park": []}
    tr = []
    for s in range(24):
        d = synthetic_eye_in_hand(12, np.random.default_rng(100 + s), corner_noise_px=noise[2], robot_noise_m=noise[0],
                                  robot_noise_rad=noise[1])  # fmt: skip
        X = d.T_flange_cam
        info = view_information(X, d.T_base_board, d.T_base_flange_true, d.object_points, d.intrinsics, *noise, 1.0)
        bound = covariance_of_X(X, np.linalg.inv(info.sum(axis=0))[:6, :6], 1.0)
        tr.append(np.diag(bound.cov))
        for m in se:
            r = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, m, corners=d.corners, object_points=d.object_points,
                                   intrinsics=d.intrinsics, motion=None)  # fmt: skip
            se[m].append(bound.error_of(r.T_flange_cam, X) ** 2)
    t = np.sum(tr, axis=0)
    ratio = {m: (np.sum(e, axis=0)[3:].sum() / t[3:].sum(), np.sum(e, axis=0)[:3].sum() / t[:3].sum())
             for m, e in se.items()}  # fmt: skip
    trans, rot = ratio["refined-poses"]
    assert 0.7 < trans < 1.35 and 0.7 < rot < 1.4  # at the bound (1.02, 1.12 here; 72 squared axes each)
    assert ratio["park"][1] > 1.45  # the test can tell an estimator off its bound


def test_under_the_joint_model_the_prediction_is_the_refinements_covariance():
    """A UR5e whose only error is 0.057 deg of white noise per joint: solved with its joints, the prediction for the
    views taken, and for the last view as a candidate on the session without it, is the refinement's solved
    covariance per axis (within 20 %: its Student widening is the few per cent left); the Cartesian prediction the
    session's noise once gave is 30-70 % too wide on the same views."""
    opt = RealArmOptions(joint_offset_deg=0.0, link_mm=0.0, intrinsics_px=0.0, corner_noise_px=0.2, repeat_m=0.0,
                         repeat_rad=0.0, joint_noise_deg=0.057)  # fmt: skip
    arm = ArmModel.for_robot("ur5e")
    d, _ = synthetic_real_arm(12, np.random.default_rng([5, 1]), opt)
    A, B, q, P, K = d.T_base_flange, d.T_cam_board, d.joints, d.object_points, d.intrinsics

    def solve(n):
        return calibrate_hand_eye(A[:n], B[:n], "refined-poses", corners=list(d.corners[:n]), object_points=P,
                                  intrinsics=K, motion=None, joints=q[:n], arm=arm)  # fmt: skip

    def sigmas(c):
        return np.r_[c.sigma_trans_mm, 1000.0 * c.sigma_rot_deg]

    r, r11 = solve(12), solve(11)
    assert r.noise.robot_model == r11.noise.robot_model == "joint"
    solved = sigmas(r.covariance)
    now, _ = predict_covariance(r, A, B, [], P, K, joints=q, arm=arm)
    _, (after,) = predict_covariance(r11, A[:11], B[:11], A[11:], P, K, joints=q[:11], candidate_joints=q[11:], arm=arm)
    cartesian, _ = predict_covariance(r, A, B, [], P, K)
    for pred in (now, after):
        np.testing.assert_array_less(np.abs(sigmas(pred) / solved - 1.0), 0.2)
    assert np.max(sigmas(cartesian) / solved) > 1.3  # the test tells the old prediction from the refinement's
    with pytest.raises(ValueError, match="candidate_joints"):
        predict_covariance(r, A, B, A[:2], P, K, joints=q, arm=arm)


def test_a_plan_for_the_joint_noise_is_the_better_plan_under_it_and_only_under_it():
    """60 candidate views of a UR5e (tilts to 60 deg, rolls to 90 deg): 10 chosen for 0.1 deg of noise per joint
    (through each view's Jacobian) score better under that noise than 10 chosen for 1 mm / 0.02 deg per axis, and
    worse under the Cartesian noise: the score is each plan's own (the larger 95 % bound over its target), computed
    from the true geometry. The margins here are 9 % and 3 % (2-9 % over seeds 0-3)."""
    opt = RealArmOptions(joint_offset_deg=0.0, link_mm=0.0, intrinsics_px=0.0, corner_noise_px=0.2, repeat_m=0.0,
                         repeat_rad=0.0, joint_noise_deg=0.1, max_tilt_deg=60.0, max_roll_deg=90.0)  # fmt: skip
    arm = ArmModel.for_robot("ur5e")
    d, _ = synthetic_real_arm(60, np.random.default_rng([3, 2]), opt)
    A, q, P, K, X, Y = d.T_base_flange, d.joints, d.object_points, d.intrinsics, d.T_flange_cam, d.T_base_board
    s_q = np.radians(0.1)
    S = joint_view_covariances(A, q, arm, s_q, 0.0, 1.0)

    def score(idx, joint_truth):
        info = view_information(X, Y, A[idx], P, K, 1e-3, np.radians(0.02), 0.2, 1.0,
                                robot_cov=S[idx] if joint_truth else None).sum(axis=0)  # fmt: skip
        mm, deg = covariance_of_X(X, np.linalg.inv(info)[:6, :6], 1.0).bounds(0.95)
        return max(mm / 0.5, deg / 0.05)

    o = NextViewOptions(margin_px=0.0)
    cartesian = choose_views(A, 10, X, Y, P, K, options=o)
    joint = choose_views(A, 10, X, Y, P, K, options=o, candidate_joints=q, arm=arm, joint_sigma_rad=s_q)
    assert score(joint, True) < score(cartesian, True)
    assert score(cartesian, False) < score(joint, False)
    with pytest.raises(ValueError, match="arm"):
        choose_views(A, 10, X, Y, P, K, options=o, candidate_joints=q)
