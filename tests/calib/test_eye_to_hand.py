"""Eye-to-hand: a fixed camera watching a board carried by the flange. Planning the board poses, the capture
loop on the simulated cell through a session and its solver, the written ``T_base_cam``, and the refusal of a
scattered result."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.board import board_to_dict
from calib.capture import capture, measure_board_pose, plan_board_poses, plan_joint_targets
from calib.handeye import SpreadLimits, UnusableCalibrationError, calibrate_eye_to_hand
from calib.outputs import write_eye_to_hand_outputs
from calib.registration import SigmaLimits, UncertainCalibrationError, check_sigma
from calib.session import Session, solve_eye_to_hand_session
from robots.camera import CameraIntrinsics, Frame
from robots.frames import inv_T, look_at, make_T, pose_error
from robots.io import intrinsics_to_dict, load_pose_yaml, pose_from_dict
from robots.sim.cell import NOMINAL_STEREO_AIM, NOMINAL_STEREO_EYE, make_lab_cell
from robots.sim.driven_camera import DrivenSimStereoCamera

T_BASE_CAM = look_at([1.3, 0.1, 0.9], [0.5, 0.0, 0.3])


def test_planned_board_poses_face_the_camera_on_its_axis():
    centre = np.array([0.12, 0.075, 0.0])
    T_bb = plan_board_poses(T_BASE_CAM, centre, 20, np.random.default_rng(0), distance_m=(0.5, 0.8))
    assert T_bb.shape == (20, 4, 4)
    T_cb = inv_T(T_BASE_CAM) @ T_bb
    c_cam = T_cb[:, :3, :3] @ centre + T_cb[:, :3, 3]  # board centre in the camera
    np.testing.assert_allclose(c_cam[:, :2], 0.0, atol=1e-12)  # on the optical axis
    assert np.all((c_cam[:, 2] >= 0.5) & (c_cam[:, 2] <= 0.8))
    # the printed side (-z of the board) towards the camera: the board's z along the line of sight (the
    # camera's z, the centre being on the axis), within the 30 deg tilt
    cos_tilt = T_cb[:, 2, 2]
    assert np.all(cos_tilt >= np.cos(np.radians(30.0)) - 1e-12)


def _carried_board_views(rng, n):
    T_flange_board = make_T(Rotation.from_euler("z", 15.0, degrees=True).as_matrix(), [0.0, 0.02, 0.05])
    T_bf = np.array(
        [
            make_T(
                Rotation.from_rotvec(rng.normal(size=3) * 0.5).as_matrix(), [0.5, 0.0, 0.5] + rng.normal(size=3) * 0.1
            )
            for _ in range(n)
        ]
    )
    return T_bf, inv_T(T_BASE_CAM) @ T_bf @ T_flange_board


def test_a_scattered_eye_to_hand_result_is_refused():
    """A board slipping on the flange (10 mm per axis per pose): refused with its figures, or returned on request."""
    rng = np.random.default_rng(1)
    T_bf, T_cb = _carried_board_views(rng, 15)
    T_cb[:, :3, 3] += rng.normal(0, 0.01, (15, 3))
    with pytest.raises(UnusableCalibrationError, match="eye-to-hand") as info:
        calibrate_eye_to_hand(T_bf, T_cb)
    e = info.value
    assert isinstance(e, ValueError) and e.spread_mm > 5.0
    assert "more or other poses" in str(e) and "board size" in str(e) and f"{e.spread_mm:.2f} mm" in str(e)
    r = calibrate_eye_to_hand(T_bf, T_cb, spread=SpreadLimits(refuse=False))
    assert r.rms_trans_mm == pytest.approx(e.spread_mm) and r.rms_rot_deg == pytest.approx(e.spread_deg)
    np.testing.assert_array_equal(r.T_base_cam, e.result.T_base_cam)
    # the same data with the board rigid again is accepted
    T_bf, T_cb = _carried_board_views(rng, 15)
    assert calibrate_eye_to_hand(T_bf, T_cb).rms_trans_mm < 1e-6


def test_an_uncertain_eye_to_hand_result_is_refused_on_its_predicted_sigma():
    """Six poses, the board 3 mm off per axis each time: the residual spread (~4.5 mm) passes the 5 mm limit, the
    predicted 1 sigma (~3 mm per axis) does not pass the 2 mm default; the truth is where the covariance says."""
    rng = np.random.default_rng(2)
    T_bf, T_cb = _carried_board_views(rng, 6)
    T_cb[:, :3, 3] += rng.normal(0, 3e-3, (6, 3))
    r = calibrate_eye_to_hand(T_bf, T_cb)  # the spread test passes
    assert r.rms_trans_mm < 5.0 and r.covariance is not None
    e = r.covariance.error_of(r.T_base_cam, T_BASE_CAM)
    assert np.all(np.abs(e) <= 3.0 * np.sqrt(np.diag(r.covariance.cov)))  # 3 sigma per axis
    with pytest.raises(UncertainCalibrationError, match="eye-to-hand") as info:
        check_sigma("eye-to-hand calibration", r.covariance, SigmaLimits(), r)
    assert info.value.sigma_mm == pytest.approx(r.covariance.sigma_trans_mm.max()) and info.value.sigma_mm > 2.0
    check_sigma("eye-to-hand calibration", r.covariance, SigmaLimits(max_mm=5.0), r)  # the operator's own limit


# ------------------------------------------------------------------------------------- on the simulated cell
class _LeftOf:
    """The left camera of a stereo pair as a fixed ``robots.camera.Camera``."""

    def __init__(self, pair) -> None:
        self.pair = pair

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.pair.left_intrinsics

    def grab(self) -> Frame:
        return self.pair.grab().left

    def close(self) -> None:
        pass


@pytest.mark.slow
def test_eye_to_hand_on_the_cell_through_the_capture_loop(tmp_path):
    """The cell's board on the flange, seen by the stereo pair's left camera: T_base_cam is the rig's T_base_stereo."""
    cell = make_lab_cell(seed=5)
    board = cell.board.board
    centre = board.object_points().mean(axis=0)
    R_fb = np.diag([1.0, -1.0, -1.0])  # board z = -flange z: the printed face looks out along the flange z
    T_flange_board = make_T(R_fb, -R_fb @ centre + [0.0, 0.0, 0.01])
    arm = cell.arm
    camera = _LeftOf(DrivenSimStereoCamera(arm, cell, T_flange_board=T_flange_board))

    # plan with what a user knows: the rig's nominal pose and the nominal board mounting
    T_base_cam_nominal = look_at(NOMINAL_STEREO_EYE, NOMINAL_STEREO_AIM)
    T_bb = plan_board_poses(T_base_cam_nominal, centre, 36, np.random.default_rng(5), distance_m=(0.6, 0.85))

    def ok(q):
        try:
            arm.limits.check_position(q, "q")
            arm.workspace.check(arm.model.fk(q, arm.tool_frame)[:3, 3], "tool")
        except ValueError:
            return False
        return True

    targets = plan_joint_targets(arm.model, T_bb @ inv_T(T_flange_board), arm.joint_positions(), check=ok)
    meta = {"robot": "sim", "board": board_to_dict(board), "intrinsics": intrinsics_to_dict(camera.intrinsics)}
    session = Session.create(tmp_path / "session", "eye_to_hand", meta)
    stats = capture(arm, {"fixed": camera}, measure_board_pose(board, camera.intrinsics, "fixed"), targets, session,
                    n_wanted=12)  # fmt: skip
    assert stats.recorded == 12
    assert all("T_base_flange" in s and "T_cam_board" in s for s in stats.samples)

    res = solve_eye_to_hand_session(Session.open(tmp_path / "session", "eye_to_hand"))
    e_t, e_r = pose_error(res.T_base_cam, cell.truth.T_base_stereo)
    assert e_t < 1e-3 and np.degrees(e_r) < 0.1  # the brief's target; seeds 0, 1, 2, 5 give 0.15-0.34 mm, < 0.03 deg
    assert pose_error(res.T_flange_board, T_flange_board)[0] < 1e-3  # the mounting, found too
    assert res.rms_trans_mm < 1.0  # far below the 5 mm refusal

    files = write_eye_to_hand_outputs(res, tmp_path, child="stereo_left_optical", extra={"robot": "sim"})
    doc = load_pose_yaml(files["yaml"])
    assert files["yaml"].name == "eye_to_hand.yaml" and files["plot"].stat().st_size > 1000
    assert doc["parent_frame"] == "base_link" and doc["child_frame"] == "stereo_left_optical"
    assert doc["robot"] == "sim" and doc["method"] == "refined"
    assert pose_error(doc.T, res.T_base_cam)[0] < 1e-9
    assert pose_error(pose_from_dict(doc["T_flange_board"]), res.T_flange_board)[0] < 1e-9
