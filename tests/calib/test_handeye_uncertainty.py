"""calib.handeye: the noise a session shows, the covariance of T_flange_cam, held-out choice of the method, and
the motion checks of the public Tsai-Lenz; against simulated truth and on the real sets (Tabb, ETH).

Convention: ``T_bf`` = ``T_base_flange`` (N, 4, 4), ``T_cb`` = ``T_cam_board`` (N, 4, 4).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2
from script_module import load_script

from calib.handeye import (
    CLOSED_FORM_METHODS,
    LooOptions,
    NoiseOptions,
    SpreadLimits,
    calibrate_eye_to_hand,
    calibrate_hand_eye,
    tsai_lenz,
)
from calib.handeye._closed_form import data_scale
from calib.handeye._noise import estimate_noise, linearise, pnp_cofactors
from calib.synthetic import RealArmOptions, errors_vs_truth, synthetic_eye_in_hand, synthetic_real_arm
from robots.frames import average_T, inv_T, make_T, pose_error
from robots.kinematics import ArmModel

X_TRUE = make_T(Rotation.from_euler("xyz", [10.0, -5.0, 80.0], degrees=True).as_matrix(), [0.03, -0.05, 0.08])
Y_TRUE = make_T(Rotation.from_euler("xyz", [180.0, 0.0, 30.0], degrees=True).as_matrix(), [0.5, 0.1, 0.02])


def _session(seed, n=20, px=0.2, mm=1.0, deg=0.01):
    d = synthetic_eye_in_hand(
        n, np.random.default_rng(seed), corner_noise_px=px, robot_noise_m=mm / 1000.0, robot_noise_rad=np.radians(deg)
    )
    return d, {"corners": d.corners, "object_points": d.object_points, "intrinsics": d.intrinsics}


# ------------------------------------------------------------------------------------------- noise
def test_noise_is_recovered_from_the_session():
    """Robot 1 mm / 0.01 deg and corners 0.2 px: each estimated from one 20-view session."""
    est = []
    for seed in range(4):
        d, extra = _session(200 + seed)
        n = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, "refined-poses", **extra).noise
        est.append([n.pixel_px, n.robot_trans_mm, n.robot_rot_deg])
    px, mm, deg = np.median(est, axis=0)
    assert abs(px - 0.2) < 0.02  # 2 x 54 x 20 residuals: the pixel noise to a few per cent
    assert abs(mm - 1.0) < 0.25  # 120 robot-pose residual dof: ~10 % scatter per session, 25 % bound
    assert 0.004 < deg < 0.02  # robot rotation is the weakest component (0.01 deg against 0.04 deg of PnP)



# a UR5e whose only error is white joint noise in the joints it reports (0.057 deg = 1e-3 rad per joint, a real arm's
# size), its report the FK of those joints: each view's flange error s^2 J_i J_i^T, anisotropic and view by view
_JOINT_NOISE = RealArmOptions(
    joint_offset_deg=0.0, link_mm=0.0, intrinsics_px=0.0, corner_noise_px=0.2, repeat_m=0.0, repeat_rad=0.0,
    joint_noise_deg=0.057,
)


def test_joint_noise_is_modelled_per_view_when_the_joints_are_given():
    """Eight 12-view joint-noise sessions, "refined-poses" with and without the joints: with them the session's
    estimate picks the joint model every time, recovers the joint noise, its model check holds, and the pooled
    squared error of T_flange_cam falls (it is the right weighting: 1.4-3.3x in blocks of four sessions, 1.75x over
    24; the cell's views reach the Cramer-Rao bound, scripts/bench_next_view.py --bound)."""
    arm = ArmModel.for_robot("ur5e")
    err = {False: [], True: []}
    joint_deg = []
    for s in range(8):
        d, _ = synthetic_real_arm(12, np.random.default_rng([1, s]), _JOINT_NOISE)
        kw = {"corners": list(d.corners), "object_points": d.object_points, "intrinsics": d.intrinsics}
        for with_joints in (False, True):
            joints = {"joints": d.joints, "arm": arm} if with_joints else {}
            r = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, "refined-poses", motion=None, **kw, **joints)
            err[with_joints].append(pose_error(r.T_flange_cam, d.T_flange_cam)[0])
            if with_joints:
                assert r.noise.robot_model == "joint"
                assert r.model.holds, r.model.reason
                joint_deg.append(r.noise.robot_joint_deg)
            else:
                assert r.noise.robot_model == "cartesian" and np.isnan(r.noise.robot_joint_deg)
    assert 0.7 * 0.057 < np.median(joint_deg) < 1.3 * 0.057  # 12 views x 6 residuals: ~10 % scatter of a sigma
    mse_cartesian, mse_joint = np.mean(np.square(err[False])), np.mean(np.square(err[True]))
    assert mse_joint < mse_cartesian / 1.2, (mse_cartesian, mse_joint)


def test_joints_need_their_arm_and_must_match_the_poses():
    d, _ = synthetic_real_arm(6, np.random.default_rng([1, 0]), _JOINT_NOISE)
    arm = ArmModel.for_robot("ur5e")
    with pytest.raises(ValueError, match="joints and arm go together"):
        calibrate_hand_eye(d.T_base_flange, d.T_cam_board, "refined-poses", motion=None, joints=d.joints)
    with pytest.raises(ValueError, match=r"joints must be \(6, 6\)"):
        calibrate_hand_eye(d.T_base_flange, d.T_cam_board, "refined-poses", motion=None, joints=d.joints[:5], arm=arm)
    with pytest.raises(ValueError, match="check the arm model"):  # the joints of another view: FK misses the pose
        calibrate_hand_eye(
            d.T_base_flange, d.T_cam_board, "refined-poses", motion=None, joints=d.joints[::-1], arm=arm
        )

def test_a_bad_view_is_down_weighted_not_spread_over_the_noise():
    d, extra = _session(210, mm=0.1, deg=0.002)
    T_cb = d.T_cam_board.copy()
    T_cb[5, :3, 3] += [0.0, 0.0, 0.01]  # a 10 mm PnP blunder
    r = calibrate_hand_eye(d.T_base_flange, T_cb, "refined-poses", **extra)
    assert r.noise.weights[5] < 0.2 and np.sum(r.noise.weights < 0.99) <= 2
    assert r.noise.robot_trans_mm < 0.3  # 0.1 mm true: the blunder did not inflate it
    # weighting with known components (the refinement's held steps, the held-out folds) keeps the robust weights
    L = data_scale(T_cb)
    lin = linearise(r.T_flange_cam, r.T_base_board, d.T_base_flange, T_cb, L)
    cof = pnp_cofactors(T_cb, [d.object_points] * len(T_cb), d.intrinsics.K, L)
    est = estimate_noise(lin, L, camera_cofactors=cof, pixel_px=r.noise.pixel_px)
    held = estimate_noise(lin, L, camera_cofactors=cof, pixel_px=r.noise.pixel_px, fixed=est.theta)
    np.testing.assert_array_equal(held.theta, est.theta)
    assert held.noise.weights[5] < 0.2 and np.sum(held.noise.weights < 0.99) <= 2


# -------------------------------------------------------------------------------------- covariance
def test_covariance_covers_the_truth():
    """Small version of scripts/bench_handeye_coverage.py: 10 sessions at two noise levels, per-axis 95 %
    intervals hold the truth 83-100 % of the time (60 axis checks: 2 sigma of the binomial is +-5.6 %)."""
    inside, ratio, ba_rot = [], [], []
    for seed in range(10):
        mm, deg = (1.0, 0.01) if seed % 2 else (0.1, 0.002)
        d, extra = _session(300 + seed, mm=mm, deg=deg)
        r = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, "refined-poses", motion=None, **extra)
        e = r.covariance.error_of(r.T_flange_cam, d.T_flange_cam)
        sig = np.sqrt(np.diag(r.covariance.cov))
        inside.append(np.abs(e) <= 1.96 * sig)
        ratio.append(np.linalg.norm(e[3:]) / (r.covariance.trans_mm / 1000.0))
        if mm == 1.0:  # the bundle adjustment is described by the same covariance (it weights corners right)
            b = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, "refined", motion=None, **extra)
            eb = b.covariance.error_of(b.T_flange_cam, d.T_flange_cam)
            ba_rot.append(np.linalg.norm(eb[:3]) / np.radians(b.covariance.rot_deg))
    assert 0.83 <= np.mean(inside) <= 1.0
    assert 0.5 < np.sqrt(np.mean(np.square(ratio))) < 1.5  # the predicted size is the true size, not 10x off
    # corners weighted by the starting residuals (the robot error uncorrected) gave 2x the predicted rotation error
    assert np.sqrt(np.mean(np.square(ba_rot))) < 1.5
    assert r.covariance.sigma_trans_mm.shape == (3,) and np.all(r.covariance.sigma_rot_deg > 0)


def test_eye_to_hand_has_noise_and_covariance():
    rng = np.random.default_rng(8)
    T_base_cam = make_T(Rotation.from_euler("xyz", [-120.0, 0.0, 90.0], degrees=True).as_matrix(), [1.2, 0.0, 0.8])
    T_flange_board = make_T(np.eye(3), [0.0, 0.0, 0.05])
    R = Rotation.from_rotvec(rng.normal(size=(15, 3)) * 0.4).as_matrix()
    T_bf = np.array([make_T(Ri, [0.5, 0.0, 0.4] + rng.normal(size=3) * 0.1) for Ri in R])
    T_cb = inv_T(T_base_cam) @ T_bf @ T_flange_board
    T_cb[:, :3, 3] += rng.normal(size=(15, 3)) * 1e-3  # 1 mm board-pose noise
    r = calibrate_eye_to_hand(T_bf, T_cb)
    e = r.covariance.error_of(r.T_base_cam, T_base_cam)
    assert np.all(np.abs(e) <= 4.0 * np.sqrt(np.diag(r.covariance.cov)))  # inside 4 sigma on every axis
    # poses only: the 1 mm shows up, as robot or board-pose translation (they look alike without corners)
    assert 0.5 < np.hypot(r.noise.robot_trans_mm, r.noise.camera_trans_mm) < 2.0
    # coverage, small (scripts/bench_eye_to_hand_coverage.py, its hardest row: 12 poses, 0.1 mm / 0.01 deg robot,
    # 0.5 mm / 0.05 deg board): 16 sessions, 96 axis checks (2 sigma of the binomial +-4.5 %); the board-pose
    # rotation about the camera centre with refine_pose's estimate held 79 % of the axes and 62 % of the sessions
    bench = load_script("bench_eye_to_hand_coverage")
    rng = np.random.default_rng([7, 0])
    inside, ell = [], []
    for _ in range(16):
        T_bf, T_cb = bench._session(rng, 12, 0.1, 0.01, 0.5, 0.05)
        r = calibrate_eye_to_hand(T_bf, T_cb, "refined", motion=None, spread=SpreadLimits(refuse=False))
        e = r.covariance.error_of(r.T_base_cam, bench.T_BASE_CAM)
        inside.append(np.abs(e) <= 1.96 * np.sqrt(np.diag(r.covariance.cov)))
        ell.append(e @ np.linalg.solve(r.covariance.cov, e) <= chi2.ppf(0.95, 6))
    assert np.mean(inside) >= 0.86 and np.mean(ell) >= 0.8


# ------------------------------------------------------------------------------------- held-out choice
def test_auto_reports_every_candidate_and_never_loses_to_a_closed_form():
    d, extra = _session(400, n=8, mm=0.1, deg=0.002)
    r = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, **extra)
    rep = r.loo
    assert {s.method for s in rep.scores} == {*CLOSED_FORM_METHODS, "refined", "refined-poses"}
    assert rep.folds == 5 and rep.n_samples == 8 and rep.metric == "corner px"  # 5-fold
    best_cf = min(rep.score_of(m).score for m in CLOSED_FORM_METHODS)
    assert rep.score_of(r.method).score <= best_cf and rep.margin >= 1.0
    assert rep.winner in ("refined", "refined-poses")  # at 0.1 mm the refinement predicts best
    assert 0.2 < rep.score_of(rep.winner).px < 0.5  # held-out corners: the pixel noise plus the robot's
    assert "wins" in rep.format()


def test_auto_keeps_the_refinement_when_a_closed_form_only_draws():
    """1 mm robot noise: Tsai-Lenz predicts the held-out corners a little better by chance (each view's own robot
    error dominates every method's score) and its rotation is 3.7 sigma off on one axis of the covariance;
    "auto" keeps the refinement, whose covariance holds the truth, and says it was a draw."""
    d, extra = _session([0, 4, 20, 100], mm=1.0, deg=0.01)
    cands = ("tsai", "park", "horaud", "refined-poses")
    r = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, motion=None, loo=LooOptions(candidates=cands), **extra)
    assert r.method == "refined-poses" and r.loo.draw == "tsai" and r.loo.margin < 1.0 and "draw" in r.loo.format()
    e = r.covariance.error_of(r.T_flange_cam, d.T_flange_cam)
    assert np.all(np.abs(e) <= 2.5 * np.sqrt(np.diag(r.covariance.cov)))
    lowest = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, motion=None,
                                loo=LooOptions(candidates=cands, model_z=0.0), **extra)  # fmt: skip
    assert lowest.method == "tsai" and not lowest.loo.draw


def test_auto_says_when_the_refinement_model_does_not_hold():
    """Corners from a camera whose intrinsics are 3 % off: the refinement's model is wrong; the report says so
    or a closed form wins."""
    d, extra = _session(401, n=8, mm=0.1, deg=0.002)
    K = d.intrinsics.K.copy()
    K[0, 0] *= 1.03
    extra["intrinsics"] = type(d.intrinsics)(K, d.intrinsics.width, d.intrinsics.height, d.intrinsics.dist)
    cands = ("tsai", "park", "refined", "refined-poses")
    r = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, loo=LooOptions(max_folds=3, candidates=cands), **extra)
    assert r.loo.folds == 3
    best_cf = min(r.loo.score_of(m).score for m in ("tsai", "park"))
    assert r.loo.score_of(r.method).score <= best_cf
    assert r.method in ("tsai", "park") or r.loo.margin >= 1.0


def test_auto_lands_with_agreeing_closed_forms_on_a_rehearsed_real_arm():
    """Issue 16's independent set rehearsed: 8 views by a UR5e whose DH table is off (~1 mm, systematic), a published
    camera matrix a few px off, no corners. Park, Horaud and Daniilidis agree; the old pose refinement landed 2 mm /
    0.23 deg from them, the noise-weighted one lands with them; "auto" returns a closed form with them and says
    why."""
    d, err = synthetic_real_arm(8, np.random.default_rng([0, 6]))
    assert 0.3 < 1000 * np.median(err[:, 0]) < 3.0  # the arm's absolute error: of the order of a millimetre
    r = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, motion=None)
    cons = average_T(np.array([calibrate_hand_eye(d.T_base_flange, d.T_cam_board, m, motion=None).T_flange_cam
                               for m in ("park", "horaud", "daniilidis")]))  # fmt: skip
    t, rot = pose_error(r.T_flange_cam, cons)
    assert r.method in CLOSED_FORM_METHODS and t < 1e-3 and np.degrees(rot) < 0.1  # the 1 mm / 0.1 deg
    # the held-out winner, departing from the consensus unproven, is overruled (the pose refinement did win here; the
    # noise-weighted one predicts 5 % worse than Andreff, which wins and is overruled)
    assert r.loo.consensus and r.loo.winner in ("park", "horaud", "daniilidis")
    # without corners the check cannot see it (the robot's rotation noise is not told from the board poses'; the
    # held-out prediction is as good as the fit): the consensus rule is what catches this set
    assert r.model.holds and r.model.heldout_ratio < 2.5 and np.isnan(r.model.robot_rot_deg)
    refined = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, "refined", motion=None)
    # the noise-weighted refinement (board-pose rotation about the camera centre, chosen by likelihood: a camera
    # matrix a few px off turns the views so) now lands with the consensus (was 2 mm / 0.23 deg from it)
    t_ref, r_ref = pose_error(refined.T_flange_cam, cons)
    assert t_ref < 1e-3 and np.degrees(r_ref) < 0.1
    # against the truth all are ~0.4 deg off through the wrong camera matrix (auto 0.37, refined 0.39 deg)
    assert errors_vs_truth(r, d.T_flange_cam)[1] < 0.45 and errors_vs_truth(refined, d.T_flange_cam)[1] < 0.45


def test_the_result_says_when_the_model_does_not_hold():
    """With corners the rehearsed arm (DH off: ~0.04 deg of true rotation error, systematic; the camera matrix 3 px
    off) shows a robot rotation noise far beyond its true error: the per-view corrections absorb what the model
    lacks, and the result says so. A healthy session of the same size (1 mm / 0.01 deg white robot noise, 0.2 px)
    holds: its estimate is near its truth."""
    d, err = synthetic_real_arm(8, np.random.default_rng([0, 2]))
    extra = {"corners": d.corners, "object_points": d.object_points, "intrinsics": d.intrinsics}
    r = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, motion=None, **extra)
    assert np.degrees(np.sqrt(np.mean(err[:, 1] ** 2) / 3)) < 0.05  # the arm's true error per axis: inside the bound
    assert not r.model.holds and r.model.robot_rot_deg > 2 * 0.05 and "rotation noise" in r.model.reason
    assert r.method in CLOSED_FORM_METHODS  # the draw goes to the closed form (the refinement's covariance is wrong)
    h, extra = _session([1, 0], n=8, mm=1.0, deg=0.01)
    ok = calibrate_hand_eye(h.T_base_flange, h.T_cam_board, motion=None, **extra)
    assert ok.model.holds and ok.model.reason == "" and ok.model.robot_rot_deg < 0.05
    assert 1.0 < ok.model.heldout_ratio < 2.5 and abs(ok.model.pixel_px - 0.2) < 0.03
    assert errors_vs_truth(ok, h.T_flange_cam)[0] < 1.0  # mm: the result it vouches for is near the truth


# --------------------------------------------------------------------------- public Tsai-Lenz checks
def _poses(rng, n=12, spread=0.6):
    T_bf = np.array(
        [
            make_T(Rotation.from_rotvec(rng.normal(size=3) * spread).as_matrix(), rng.normal(size=3) * 0.2)
            for _ in range(n)
        ]
    )
    return T_bf, inv_T(X_TRUE) @ inv_T(T_bf) @ Y_TRUE


def test_tsai_lenz_refuses_one_axis_motions():
    rng = np.random.default_rng(2)
    T_bf = np.array(
        [make_T(Rotation.from_rotvec([0, 0, a]).as_matrix(), rng.normal(size=3) * 0.2) for a in np.linspace(0, 1.5, 11)]
    )
    with pytest.raises(ValueError, match="one axis"):
        tsai_lenz(T_bf, inv_T(X_TRUE) @ inv_T(T_bf) @ Y_TRUE)


def test_tsai_lenz_refuses_inverted_camera_poses():
    T_bf, T_cb = _poses(np.random.default_rng(3))
    with pytest.raises(ValueError, match="camera poses look inverted"):
        tsai_lenz(T_bf, inv_T(T_cb))


def test_tsai_lenz_refuses_pairs_shifted_by_one():
    T_bf, T_cb = _poses(np.random.default_rng(4))
    with pytest.raises(ValueError, match="do not fit one hand-eye transform"):
        tsai_lenz(T_bf[1:], T_cb[:-1])
    assert np.allclose(tsai_lenz(T_bf, T_cb), X_TRUE, atol=1e-9)  # the same poses, paired: exact


def test_noise_components_the_data_cannot_tell_apart_stay_bounded():
    """Eye-to-hand on 12 poses (scripts/bench_eye_to_hand_coverage.py, lowest noise level, its 24th session): the
    old pose refinement's per-component outlier test kept 8 of these 12 healthy samples, on which the robot's and
    the board poses' rotation noise traded places until the robot's sat at its ceiling and the result said its
    model did not hold. The noise-weighted steps keep every sample: sane noise, the model holds, and the truth lies
    within the predicted 95 % ellipsoid; the closed form on the same samples agrees."""
    bench = load_script("bench_eye_to_hand_coverage")
    rng = np.random.default_rng([12, 100, 10, 500, 50])
    for _ in range(24):
        T_bf, T_cb = bench._session(rng, 12, 0.1, 0.01, 0.5, 0.05)
    free = SpreadLimits(refuse=False)
    r = calibrate_eye_to_hand(T_bf, T_cb, "refined", motion=None, spread=free)
    assert r.rejected == () and r.noise.at_bound == () and r.model.holds
    # the robot's and the board's rotation noise trade places on 12 poses; their sum is what the data show
    assert r.noise.robot_rot_rad < 0.5 * NoiseOptions().ceiling
    assert 0.03 < np.hypot(r.noise.robot_rot_deg, r.noise.camera_rot_deg) < 0.1  # 0.051 deg true
    e = r.covariance.error_of(r.T_base_cam, bench.T_BASE_CAM)
    assert e @ np.linalg.solve(r.covariance.cov, e) < chi2.ppf(0.95, 6)
    tsai = calibrate_eye_to_hand(T_bf, T_cb, "tsai", motion=None, spread=free)
    assert tsai.noise.at_bound == () and tsai.model.holds and tsai.noise.robot_rot_deg < 0.1  # 0.01 deg true
    assert pose_error(tsai.T_base_cam, bench.T_BASE_CAM)[0] < 3e-3  # m: within 3 sigma of its covariance
