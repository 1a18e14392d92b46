"""calib.registration on synthetic data with known truth: the paper's chain, SE(3) averaging and outliers,
the joint stereo board pose, the AX = ZB route, and the refusal of a scattered result."""

from __future__ import annotations

import io

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.board import detect_board
from calib.camera import StereoCalibration
from calib.handeye import Covariance, SpreadLimits, UnusableCalibrationError
from calib.registration import (
    RegistrationOptions,
    SigmaLimits,
    UncertainCalibrationError,
    register_stereo,
    register_stereo_axzb,
    stereo_board_pose,
)
from calib.session import Session, solve_registration_session
from calib.synthetic import DEFAULT_BOARD, default_intrinsics, project_board
from robots.cli import run_operator
from robots.frames import inv_T, make_T, pose_error
from robots.sim.cell import make_lab_cell

T_BASE_STEREO = make_T(Rotation.from_euler("xyz", [-130.0, 2.0, 95.0], degrees=True).as_matrix(), [1.3, 0.05, 0.8])
T_TOOL_CAM = make_T(Rotation.from_euler("z", 3.0, degrees=True).as_matrix(), [0.0, -0.06, 0.035])
T_BASE_BOARD = make_T(np.diag([1.0, -1.0, -1.0]), [0.45, 0.45, 0.0])
DIAGNOSE = RegistrationOptions(spread=SpreadLimits(refuse=False), sigma=SigmaLimits(refuse=False))


def _views(rng, n):
    Tg = np.array(
        [
            make_T(
                Rotation.from_euler(
                    "xyz", [180 + rng.normal(0, 15), rng.normal(0, 15), rng.uniform(-90, 90)], degrees=True
                ).as_matrix(),
                [0.45, 0.45, 0.4] + rng.normal(0, 0.05, 3),
            )
            for _ in range(n)
        ]
    )
    Tc = inv_T(Tg @ T_TOOL_CAM) @ T_BASE_BOARD
    Ts = inv_T(T_BASE_STEREO) @ T_BASE_BOARD
    return Tg, Tc, Ts


def test_chain_is_exact_without_noise():
    Tg, Tc, Ts = _views(np.random.default_rng(0), 5)
    r = register_stereo(Tg, T_TOOL_CAM, Tc, Ts)
    e_t, e_r = pose_error(r.T_base_stereo, T_BASE_STEREO)
    assert e_t < 1e-9 and e_r < 1e-9  # pure composition
    assert r.samples.shape == (5, 4, 4) and r.dev_mm.max() < 1e-6


def test_average_and_spread_with_noise_and_an_outlier():
    rng = np.random.default_rng(1)
    Tg, Tc, Ts = _views(rng, 10)
    Tc = Tc.copy()
    Tc[:, :3, 3] += rng.normal(0, 5e-4, (10, 3))  # 0.5 mm camera noise per axis
    Tc[3, :3, 3] += [0.02, 0.0, 0.0]  # one bad observation, 20 mm off
    r = register_stereo(Tg, T_TOOL_CAM, Tc, Ts)
    assert r.rejected == (3,)
    assert pose_error(r.T_base_stereo, T_BASE_STEREO)[0] < 1e-3  # mean of 9 samples with 0.5 mm noise
    assert np.all(r.std_mm < 1.5) and r.dev_mm[3] > 10.0  # spread reported, the outlier stands out


def test_mismatched_inputs_raise():
    Tg, Tc, Ts = _views(np.random.default_rng(2), 4)
    with pytest.raises(ValueError, match="robot poses"):
        register_stereo(Tg[:3], T_TOOL_CAM, Tc, Ts)
    with pytest.raises(ValueError, match="rotation block"):
        register_stereo(Tg, np.diag([1.0, 1.0, -1.0, 1.0]), Tc, Ts)


def test_stereo_board_pose_uses_both_cameras():
    """Joint left+right fit: closer to the truth than left-only PnP in depth (board ~1.2 m away, 0.2 px noise)."""
    intr = default_intrinsics()
    T_right_left = make_T(Rotation.from_euler("y", -1.0, degrees=True).as_matrix(), [-0.1, 0.0, 0.0])
    st = StereoCalibration(intr, intr, T_right_left)
    P = DEFAULT_BOARD.object_points()
    rng = np.random.default_rng(3)
    errs_joint, errs_left = [], []
    for _ in range(15):
        T = make_T(
            Rotation.from_euler("xyz", [150 + rng.normal(0, 5), rng.normal(0, 10), 0], degrees=True).as_matrix(),
            [rng.normal(0, 0.05), rng.normal(0, 0.05), 1.2],
        )
        uvl, _ = project_board(intr, T, P)
        uvr, _ = project_board(intr, T_right_left @ T, P)
        uvl = uvl + rng.normal(0, 0.2, uvl.shape)
        uvr = uvr + rng.normal(0, 0.2, uvr.shape)
        Tj, rms = stereo_board_pose(st, uvl, uvr, P)
        Tl, _ = stereo_board_pose(st, uvl, None, P)
        errs_joint.append(pose_error(Tj, T)[0])
        errs_left.append(pose_error(Tl, T)[0])
        assert 0.15 < rms < 0.45  # 2-D RMS of the 0.2 px per-axis noise is 0.28 px
    assert np.mean(errs_joint) < np.mean(errs_left)
    assert np.mean(errs_joint) < 2e-3  # m
    with pytest.raises(ValueError, match="shape"):
        stereo_board_pose(st, uvl, uvr[:10], P)


@pytest.mark.parametrize("method", ["shah", "li"])
def test_axzb_route(method):
    """Board on the gripper, fixed stereo: exact without noise, and the same answer in mm (unit-free)."""
    rng = np.random.default_rng(4)
    T_flange_board = make_T(np.diag([1.0, -1.0, -1.0]), [-0.12, 0.075, 0.01])
    Tg = np.array(
        [
            make_T(Rotation.from_rotvec(rng.normal(0, 0.4, 3)).as_matrix(), [0.7, 0.05, 0.3] + rng.normal(0, 0.08, 3))
            for _ in range(12)
        ]
    )
    Ts = inv_T(T_BASE_STEREO) @ Tg @ T_flange_board
    r = register_stereo_axzb(Tg, Ts, method)
    assert pose_error(r.T_base_stereo, T_BASE_STEREO)[0] < 1e-6
    assert r.covariance.trans_mm < 1e-3 and r.noise.robot_trans_mm < 1e-3  # exact data: nothing to fear
    assert pose_error(r.T_flange_board, T_flange_board)[0] < 1e-6
    assert r.residual_mm.max() < 1e-3
    Tg_mm, Ts_mm = Tg.copy(), Ts.copy()
    Tg_mm[:, :3, 3] *= 1000
    Ts_mm[:, :3, 3] *= 1000
    r_mm = register_stereo_axzb(Tg_mm, Ts_mm, method)
    assert np.allclose(r_mm.T_base_stereo[:3, 3] / 1000, r.T_base_stereo[:3, 3], atol=1e-6)
    # one board pose 300 mm off (a mis-detected board): the refinement drops it as a blunder, and the refusal
    # judges the samples the solution rests on (the blunder's residual is still reported)
    Ts_noisy = Ts.copy()
    Ts_noisy[:, :3, 3] += rng.normal(0, 0.3e-3, (12, 3))
    Ts_noisy[5, :3, 3] += [0.3, 0.0, 0.0]
    r_b = register_stereo_axzb(Tg, Ts_noisy, method)
    assert 5 in r_b.rejected and 5 not in r_b.used and r_b.residual_mm[5] > 200.0
    assert r_b.spread_mm < 2.0 and pose_error(r_b.T_base_stereo, T_BASE_STEREO)[0] < 2e-3
    with pytest.raises(ValueError, match="shah"):
        register_stereo_axzb(Tg, Ts, "tsai")
    with pytest.raises(ValueError, match=">= 3"):
        register_stereo_axzb(Tg[:2], Ts[:2])


# ------------------------------------------------------------------------------------------ refusal on spread
def _scattered(rng, n, sigma_m):
    """Registration data whose eye-in-hand board poses carry ``sigma_m`` of translation noise per axis."""
    Tg, Tc, Ts = _views(rng, n)
    Tc = Tc.copy()
    Tc[:, :3, 3] += rng.normal(0, sigma_m, (n, 3))
    return Tg, Tc, Ts


def test_a_scattered_registration_is_refused_with_its_figures():
    """The real-arm case of issue 14 (spread of hundreds of mm): refused, the figures in the error and its text."""
    Tg, Tc, Ts = _scattered(np.random.default_rng(5), 6, 0.2)  # 200 mm per axis
    with pytest.raises(UnusableCalibrationError) as info:
        register_stereo(Tg, T_TOOL_CAM, Tc, Ts)
    e = info.value
    assert isinstance(e, ValueError)  # the scripts' operator-error handling covers it
    assert e.spread_mm > 100.0 and e.n_samples >= 3 and e.limits == SpreadLimits()
    assert e.spread_mm == pytest.approx(e.result.spread_mm) and e.spread_deg == pytest.approx(e.result.spread_deg)
    text = str(e)
    assert f"{e.spread_mm:.2f} mm" in text and "limit 5 mm / 0.5 deg" in text
    assert "more or other poses" in text and "hand-eye" in text and "board size" in text
    # refuse=False: the same result, returned for diagnosis
    r = register_stereo(Tg, T_TOOL_CAM, Tc, Ts, DIAGNOSE)
    np.testing.assert_array_equal(r.T_base_stereo, e.result.T_base_stereo)
    assert r.spread_mm == pytest.approx(e.spread_mm)


def test_an_uncertain_registration_is_refused_on_its_predicted_sigma():
    """Samples that agree well enough for the spread test (5 mm RMS) but are too few to pin the mean down, or a
    hand-eye result too uncertain for any number of samples: refused on the predicted 1 sigma, figures in the text."""
    Tg, Tc, Ts = _scattered(np.random.default_rng(11), 3, 2e-3)  # 3 samples, 2 mm per axis
    with pytest.raises(UncertainCalibrationError) as info:
        register_stereo(Tg, T_TOOL_CAM, Tc, Ts)
    e = info.value
    assert isinstance(e, ValueError) and e.limits == SigmaLimits()
    assert e.result.spread_mm < 5.0  # the spread alone would have let it through
    assert e.sigma_mm == pytest.approx(e.result.covariance.sigma_trans_mm.max()) and e.sigma_mm > 2.0
    text = str(e)
    assert f"{e.sigma_mm:.2f} mm" in text and "limit 2 mm / 0.2 deg" in text and "--max-sigma-mm" in text
    r = register_stereo(Tg, T_TOOL_CAM, Tc, Ts, RegistrationOptions(sigma=SigmaLimits(max_mm=5.0)))
    np.testing.assert_array_equal(r.T_base_stereo, e.result.T_base_stereo)
    # ten good samples (0.1 mm) pass, unless the hand-eye result carried through is 3 mm uncertain
    Tg, Tc, Ts = _scattered(np.random.default_rng(12), 10, 1e-4)
    assert register_stereo(Tg, T_TOOL_CAM, Tc, Ts).covariance.sigma_trans_mm.max() < 0.1
    he = Covariance(np.diag([1e-8] * 3 + [3e-3**2] * 3))
    with pytest.raises(UncertainCalibrationError, match="registration"):
        register_stereo(Tg, T_TOOL_CAM, Tc, Ts, hand_eye_covariance=he)
    with pytest.raises(UncertainCalibrationError, match="0.2 deg"):  # a tighter limit the operator set
        register_stereo(Tg, T_TOOL_CAM, Tc, Ts, RegistrationOptions(sigma=SigmaLimits(max_mm=0.01)))


def test_spread_limits_in_mm_and_deg_each_refuse():
    rng = np.random.default_rng(6)
    Tg, Tc, Ts = _scattered(rng, 8, 0.5e-3)  # 0.5 mm per axis: ~0.9 mm RMS deviation
    r = register_stereo(Tg, T_TOOL_CAM, Tc, Ts)  # well under the 5 mm default
    assert 0.3 < r.spread_mm < 2.0 and r.spread_deg < 1e-9  # translation noise only
    with pytest.raises(UnusableCalibrationError, match="limit 0.2 mm"):
        register_stereo(Tg, T_TOOL_CAM, Tc, Ts, RegistrationOptions(spread=SpreadLimits(max_mm=0.2)))
    # rotation noise only: 1 deg per sample is beyond 0.5 deg, whatever the translations do
    Tg, Tc, Ts = _views(rng, 8)
    Tc = Tc @ np.array([make_T(Rotation.from_rotvec(rng.normal(0, 0.02, 3)).as_matrix(), np.zeros(3)) for _ in Tc])
    Tc[:, :3, 3] = (inv_T(Tg @ T_TOOL_CAM) @ T_BASE_BOARD)[:, :3, 3]  # board origin unmoved: deviation in rotation
    with pytest.raises(UnusableCalibrationError) as info:
        register_stereo(Tg, T_TOOL_CAM, Tc, Ts, RegistrationOptions(spread=SpreadLimits(max_mm=1e3)))
    assert info.value.spread_deg > 0.5


def test_spread_is_judged_on_the_samples_kept():
    """A far outlier is dropped first; the rest agree, so the result stands."""
    rng = np.random.default_rng(7)
    Tg, Tc, Ts = _scattered(rng, 10, 0.3e-3)
    Tc[2, :3, 3] += [0.3, 0.0, 0.0]  # 300 mm off
    r = register_stereo(Tg, T_TOOL_CAM, Tc, Ts)
    assert r.rejected == (2,) and r.dev_mm[2] > 200.0 and r.spread_mm < 1.0


def test_a_scattered_axzb_registration_is_refused():
    rng = np.random.default_rng(8)
    T_flange_board = make_T(np.diag([1.0, -1.0, -1.0]), [-0.12, 0.075, 0.01])
    Tg = np.array(
        [
            make_T(Rotation.from_rotvec(rng.normal(0, 0.4, 3)).as_matrix(), [0.7, 0.05, 0.3] + rng.normal(0, 0.08, 3))
            for _ in range(12)
        ]
    )
    Ts = inv_T(T_BASE_STEREO) @ Tg @ T_flange_board
    Ts[:, :3, 3] += rng.normal(0, 0.02, (12, 3))  # 20 mm per axis: a board slipping on the gripper
    with pytest.raises(UnusableCalibrationError, match="AX=ZB") as info:
        register_stereo_axzb(Tg, Ts)
    assert info.value.spread_mm > 5.0
    r = register_stereo_axzb(Tg, Ts, spread=SpreadLimits(refuse=False))
    assert r.spread_mm == pytest.approx(info.value.spread_mm)
    assert r.spread_mm == pytest.approx(np.sqrt(np.mean(r.residual_mm[list(r.used)] ** 2)))  # the blunders aside
    # the session's own noise (without corners the board-pose translation shows as the robot's) and the covariance
    # of the eye-to-hand pose model: 20 mm per axis seen, the truth inside 3 sigma on every axis
    assert 12.0 < np.hypot(r.noise.robot_trans_mm, r.noise.camera_trans_mm) < 30.0
    e = r.covariance.error_of(r.T_base_stereo, T_BASE_STEREO)
    assert np.all(np.abs(e) <= 3.0 * np.sqrt(np.diag(r.covariance.cov))) and r.covariance.trans_mm > 5.0
    with pytest.raises(UncertainCalibrationError, match="AX=ZB"):  # refused on its predicted sigma when asked
        register_stereo_axzb(Tg, Ts, spread=SpreadLimits(refuse=False), sigma=SigmaLimits())


def test_the_refusal_is_an_operator_error_at_the_cli():
    """robots.cli.run_operator: one line on stderr, exit code 2, no traceback."""
    Tg, Tc, Ts = _scattered(np.random.default_rng(5), 6, 0.2)

    def main() -> int:
        register_stereo(Tg, T_TOOL_CAM, Tc, Ts)
        return 0

    err = io.StringIO()
    assert run_operator(main, stderr=err) == 2
    lines = err.getvalue().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: registration (T_base_stereo) refused")


def test_solve_registration_session_passes_the_options(tmp_path):
    Tg, Tc, Ts = _scattered(np.random.default_rng(5), 6, 0.2)
    s = Session.create(tmp_path / "s", "registration", {"T_flange_cam": T_TOOL_CAM})
    for k in range(len(Tg)):
        s.append({"detected": True, "T_base_flange": Tg[k], "T_cam_board": Tc[k], "T_stereo_board": Ts})
    with pytest.raises(UnusableCalibrationError):
        solve_registration_session(Session.open(s.directory, "registration"))
    r = solve_registration_session(s, DIAGNOSE)
    assert r.spread_mm > 100.0


def test_stereo_board_pose_on_the_cell_is_exact_with_the_rendered_corners():
    """On the simulated cell, the rendered (exact, distorted) corners and the true calibration give the true
    ``T_stereo_board`` from both views and from the left view alone: ``stereo`` is the left camera's raw
    optical frame (not the rectified one), the corner order has no half-turn, distortion is applied once.
    The registration's residual bias on the cell is therefore the corner detection and the stereo
    calibration seen through the 1.4 m lever arm, not the frames."""
    cell = make_lab_cell(4)
    truth = cell.truth
    stereo = StereoCalibration(cell.stereo.left_intrinsics, cell.stereo.right_intrinsics, truth.T_right_left)
    frame = cell.stereo.grab()
    seen = cell.stereo.truth
    board = cell.board.board
    dl, dr = detect_board(frame.left.image, board), detect_board(frame.right.image, board)
    _, il, ir = np.intersect1d(dl.ids, dr.ids, return_indices=True)
    cl, cr = seen.left.board_corners[dl.ids[il]], seen.right.board_corners[dr.ids[ir]]
    T_true = inv_T(truth.T_base_stereo) @ cell.board.T_base_board
    P = dl.object_points[il]
    for T, _ in (stereo_board_pose(stereo, cl, cr, P), stereo_board_pose(stereo, cl, None, P)):
        e_t, e_r = pose_error(T, T_true)
        assert e_t < 1e-6 and e_r < 1e-6  # exact corners: only the solver's tolerance remains


def test_registration_covariance_covers_the_truth_and_carries_the_hand_eye_error():
    """The mean's covariance from the samples' scatter holds the truth (36 trials, 6 axes, per-axis 95 %), and a
    hand-eye covariance adds its own, common error (it does not average out)."""
    inside = []
    for seed in range(36):
        rng = np.random.default_rng(900 + seed)
        Tg, Tc, Ts = _views(rng, 8)
        Tc = Tc.copy()
        Tc[:, :3, 3] += rng.normal(0, 1e-3, (8, 3))  # 1 mm board-pose noise per axis
        dR = Rotation.from_rotvec(rng.normal(0, 1e-3, (8, 3))).as_matrix()
        Tc[:, :3, :3] = dR @ Tc[:, :3, :3]  # 1 mrad
        r = register_stereo(Tg, T_TOOL_CAM, Tc, Ts)
        e = r.covariance.error_of(r.T_base_stereo, T_BASE_STEREO)
        inside.append(np.abs(e) <= 1.96 * np.sqrt(np.diag(r.covariance.cov)))
    assert 0.85 <= np.mean(inside) <= 1.0
    he = Covariance(np.diag([1e-6] * 3 + [1e-6] * 3))  # 1 mrad, 1 mm per axis
    r2 = register_stereo(Tg, T_TOOL_CAM, Tc, Ts, hand_eye_covariance=he)
    assert r2.covariance.trans_mm > r.covariance.trans_mm + 1.0  # at least the hand-eye's 1.7 mm RMS norm
