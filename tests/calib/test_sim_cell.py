"""The bench calibrations on the simulated lab cell, checked against the simulator's hidden truth, and the
scripts' record / crash / resume / solve-only cycle."""

from __future__ import annotations

import json

import numpy as np
import pytest
from script_module import load_script

from calib.handeye import covariance_of_X, view_information
from calib.registration import AXZBResult
from calib.session import Session, handeye_inputs_from_session, solve_handeye_session
from calib.sim_cell import (
    calibrate_sim_cell,
    new_handeye_session,
    record_handeye_sim,
    run_handeye_sim,
    run_registration_sim,
    run_stereo_calibration_sim,
)
from robots.frames import pose_error
from robots.io import load_pose_yaml

pytestmark = pytest.mark.slow

make_lab_cell = pytest.importorskip("robots.sim.cell").make_lab_cell


def test_handeye_on_the_cell_meets_the_target(tmp_path):
    cell = make_lab_cell(seed=1)
    run = run_handeye_sim(cell, 12, rng=np.random.default_rng(5), out_dir=tmp_path)
    assert run.capture.recorded == 12
    assert run.error_mm < 0.5 and run.error_deg < 0.05  # the target (rendered corners, 0.1 mm robot)
    # the views are wide enough for a real arm: the covariance these 12 would give at 1 mm / 0.02 deg of robot noise
    # and 0.2 px (calib.handeye.view_information); the spiral of tilts to 35 deg and rolls to 40 deg gives ~1.6 mm
    data = handeye_inputs_from_session(Session.open(run.session_dir, "handeye"))
    X, Y = run.result.T_flange_cam, run.result.T_base_board
    info = view_information(X, Y, np.asarray(data["T_base_flange"]), data["object_points"][0], data["intrinsics"],
                            1e-3, np.radians(0.02), 0.2, 1.0).sum(axis=0)  # fmt: skip
    at_1mm = covariance_of_X(X, np.linalg.inv(info)[:6, :6], 1.0)
    print(f"12 views at 1 mm: predicted {at_1mm.trans_mm:.3f} mm / {at_1mm.rot_deg:.4f} deg (1 sigma, RMS norm)")
    # (0.88 mm here: the 50 px margin that keeps the board of a cell mounted 5 deg off nominal in the picture pushes the
    # widest views back; 0.78 mm median over cells 0-5)
    assert at_1mm.trans_mm < 0.95 and at_1mm.rot_deg < 0.035
    doc = load_pose_yaml(run.files["yaml"])
    assert doc["parent_frame"] == "tool0" and doc["child_frame"] == "camera" and doc["method"] == "refined"
    assert run.result.model.holds and doc["model_holds"] is True and "model_reason" not in doc  # the model holds
    assert pose_error(doc.T, cell.truth.T_flange_cam)[0] < 0.5e-3
    assert run.files["plot"].stat().st_size > 1000
    # offline re-solve of the recorded session gives the same answer
    again = solve_handeye_session(Session.open(run.session_dir, "handeye"))
    assert pose_error(again.T_flange_cam, run.result.T_flange_cam)[0] < 1e-9


def test_crash_and_resume_gives_the_same_samples(tmp_path):
    """A 6-pose session torn after its 4th sample as a crash would, resumed on a restarted cell (its arm at home):
    the same plan entries as one run of 6 (the arm first returns to the last recorded joints), every move of the
    tour under the joint cap."""
    ref = Session.create(tmp_path / "b", "handeye")
    record_handeye_sim(make_lab_cell(seed=2), ref, 6, plan_seed=9)
    want = [x["plan_index"] for x in ref.samples if x["detected"]]
    s = Session.create(tmp_path / "a", "handeye", {"plan_seed": 9})
    record_handeye_sim(make_lab_cell(seed=2), s, 6, plan_seed=9)
    lines = (tmp_path / "a" / "samples.jsonl").read_text().splitlines(keepends=True)
    kept = [x for x in s.samples[:4]]
    (tmp_path / "a" / "samples.jsonl").write_text("".join(lines[: len(kept)]) + '{"index": 99, "broken')
    cell2 = make_lab_cell(seed=2)
    with pytest.warns(RuntimeWarning, match="line 5 is incomplete"):  # the torn tail is reported once
        resumed = Session.open(tmp_path / "a")
    assert len(resumed.samples) == 4
    record_handeye_sim(cell2, resumed, 6, plan_seed=9)
    got = [x["plan_index"] for x in Session.open(tmp_path / "a").samples if x["detected"]]
    assert sorted(got) == sorted(want) and len(got) == 6
    q = np.array([x["q"] for x in Session.open(tmp_path / "a").samples[3:]])
    assert np.degrees(np.abs(np.diff(q, axis=0)).max()) < 90.0 + 0.1  # the cap; 0.1 deg: tracking noise


def test_board_poses_are_measured_with_the_sessions_intrinsics(tmp_path):
    """A lab measures board poses with its ESTIMATED intrinsics: the session records them and the capture uses them.
    A focal length 1 % off moves the board poses (and the hand-eye result) away from the true-intrinsics run."""
    from dataclasses import replace

    cell = make_lab_cell(seed=3)
    true = cell.eye_in_hand.intrinsics
    K = true.K.copy()
    K[0, 0] *= 1.01
    K[1, 1] *= 1.01
    off = replace(true, K=K)
    a = new_handeye_session(tmp_path / "a", cell, {"plan_seed": 4}, intrinsics=off)
    assert np.allclose(a.meta["intrinsics"]["K"], K)
    record_handeye_sim(cell, a, 4, plan_seed=4)
    b = new_handeye_session(tmp_path / "b", make_lab_cell(seed=3), {"plan_seed": 4})
    record_handeye_sim(make_lab_cell(seed=3), b, 4, plan_seed=4)
    za = [x["T_cam_board"][2][3] for x in a.samples if x["detected"]]
    zb = [x["T_cam_board"][2][3] for x in b.samples if x["detected"]]
    assert len(za) == len(zb) == 4
    # the board distance scales with the focal length (pinhole): 1 % farther, not the same (exactly so only for a
    # board facing the camera: the plan's 60 deg tilts give 0.9-1.3 %)
    assert np.allclose(np.array(za) / np.array(zb), 1.01, atol=4e-3)


def test_stereo_calibration_and_registration_on_the_cell():
    cell = make_lab_cell(seed=0)
    sr = run_stereo_calibration_sim(cell, 8, np.random.default_rng(2))
    assert sr.stereo.rms < 0.3  # px: rendered corners
    assert sr.baseline_error_mm < 0.5 and sr.rotation_error_deg < 0.1
    assert sr.axzb_error_mm < 3.0 and sr.axzb_error_deg < 0.2  # AX = ZB from the same 8 views
    rr = run_registration_sim(cell, cell.truth.T_flange_cam, sr.stereo, 4, np.random.default_rng(3))
    # the floor board is ~1.3 m from the rig and seen obliquely: a few mm, a tenth of a degree
    assert rr.error_mm < 5.0 and rr.error_deg < 0.2
    assert np.all(rr.result.std_mm < 1.0)


@pytest.mark.slow
def test_calibrate_handeye_script_cycle(tmp_path, capsys):
    mod = load_script("calibrate_handeye")
    assert mod.main(["--out", str(tmp_path), "--poses", "8", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "motion quality" in out and "error vs simulator truth" in out
    meta = json.loads((tmp_path / "session" / "session.json").read_text())
    assert meta["cell_seed"] == 3
    assert mod.main(["--resume", str(tmp_path), "--poses", "10"]) == 0
    assert sum(1 for x in Session.open(tmp_path / "session").samples if x["detected"]) == 10
    assert mod.main(["--solve-only", str(tmp_path), "--method", "park", "--out", str(tmp_path / "park")]) == 0
    assert load_pose_yaml(tmp_path / "park" / "handeye.yaml")["method"] == "park"


def test_calibrate_sim_cell_chain_against_truth(tmp_path):
    """The one calibration chain of the simulated cell: hand-eye, wrist intrinsics, stereo, registration."""
    from calib.camera import load_camera_info, load_stereo_camera_info

    cell = make_lab_cell(seed=2)
    q0 = cell.arm.joint_positions()
    r = calibrate_sim_cell(cell, 4, n_handeye_views=10, n_stereo_views=8, n_registration_views=4, out_dir=tmp_path)
    e = r.errors
    # rendered corners, 0.1 mm robot repeatability: the hand-eye target (0.5 mm, 0.05 deg), refined
    assert e.handeye_mm < 0.5 and e.handeye_deg < 0.05
    assert e.handeye_mm == pytest.approx(1e3 * pose_error(r.T_flange_cam, cell.truth.T_flange_cam)[0])
    # the default route: AX = ZB on the pair's own 8 calibration views (the carried board, 0.6-0.85 m), no floor
    # board at the picture's edge 1.3 m away; 2 mm / 0.2 deg (bench_registration --chain: seeds 0-5 at 12 views)
    assert r.registration_route == "axzb" and isinstance(r.registration, AXZBResult)
    assert e.registration_mm < 2.0 and e.registration_deg < 0.2
    assert e.registration_mm == pytest.approx(r.stereo_run.axzb_error_mm)
    assert e.registration_mm == pytest.approx(1e3 * pose_error(r.T_base_stereo, cell.truth.T_base_stereo)[0])
    # Zhang on 10 views of one board: focal length and principal point within 2 px of the truth
    assert e.wrist_focal_px < 2.0 and e.wrist_principal_point_px < 2.0
    np.testing.assert_allclose(cell.arm.joint_positions(), q0, atol=1e-6)  # the arm is back where it started
    assert pose_error(load_pose_yaml(r.files["handeye"]).T, r.T_flange_cam)[0] < 1e-9
    assert pose_error(load_pose_yaml(r.files["registration"]).T, r.T_base_stereo)[0] < 1e-9
    np.testing.assert_allclose(load_camera_info(r.files["wrist_camera_info"]).K, r.wrist.intrinsics.K, atol=1e-6)
    st = load_stereo_camera_info(tmp_path / "stereo")
    np.testing.assert_allclose(st.left.K, r.stereo.left.K, atol=1e-6)
    assert len(Session.open(r.session_dirs["handeye"], "handeye").samples) >= 10
    with pytest.raises(ValueError, match="board"):
        calibrate_sim_cell(make_lab_cell(seed=2, with_board=False), 0)
    with pytest.raises(ValueError, match="registration_route"):
        calibrate_sim_cell(cell, 0, registration_route="floor")


def _calibration_folder(d, cell, focal_scale: float):
    """A calibration folder as the bench scripts write it, holding the cell's true calibrations except the eye-in-hand
    focal length, scaled by ``focal_scale`` (what calibrate_camera might have estimated)."""
    from dataclasses import replace

    from approach.calibration import CalibrationDir, save_stereo_extrinsics
    from calib.camera import StereoCalibration, save_camera_info, save_stereo_camera_info
    from robots.io import save_pose_yaml

    folder = CalibrationDir(d)
    true = cell.eye_in_hand.intrinsics
    K = true.K.copy()
    K[0, 0] *= focal_scale
    K[1, 1] *= focal_scale
    save_camera_info(folder.wrist, replace(true, K=K), "wrist")
    st = StereoCalibration(cell.stereo.left_intrinsics, cell.stereo.right_intrinsics, cell.truth.T_right_left)
    save_stereo_camera_info(folder.stereo, st)
    save_stereo_extrinsics(folder.stereo_extrinsics, st)
    save_pose_yaml(folder.handeye, cell.truth.T_flange_cam, "tool0", "camera")
    return folder, K


def test_the_simulated_chain_measures_with_the_calibration_folders_intrinsics(tmp_path, capsys):
    """Given a calibration folder, the simulated paths use ITS eye-in-hand intrinsics, never the renderer's: a focal
    length 2 % off in DIR/wrist.yaml moves register_stereo's registration, and is what calibrate_handeye measures the
    board with and what approach_grasp's sequence and its sim camera see."""
    cell = make_lab_cell(seed=3)
    reg = load_script("register_stereo")
    runs = {}
    for name, scale in (("true", 1.0), ("off", 1.02)):
        folder, K = _calibration_folder(tmp_path / name, cell, scale)
        # two views pin down no scatter (Student's t with 1 dof: a predicted sigma ~6x theirs), so no sigma refusal
        assert reg.main(["--calibration-dir", str(folder.root), "--seed", "3", "--views", "2",
                         "--max-sigma-mm", "100", "--max-sigma-deg", "10",
                         "--out", str(tmp_path / f"reg-{name}")]) == 0  # fmt: skip
        runs[name] = load_pose_yaml(folder.registration).T
    assert "measured with the intrinsics of" in capsys.readouterr().out
    e_true = 1e3 * pose_error(runs["true"], cell.truth.T_base_stereo)[0]
    moved = 1e3 * pose_error(runs["off"], runs["true"])[0]
    # 2 % of the ~0.35 m board distance is ~7 mm along each view: the registration follows the folder's K
    assert e_true < 5.0 and moved > 3.0, (e_true, moved)

    # calibrate_handeye's simulated path records the folder's K in its session, which measures the board poses with
    # it (test_board_poses_are_measured_with_the_sessions_intrinsics)
    he = load_script("calibrate_handeye")
    path, intr = he._sim_intrinsics(he._parser().parse_args(["--calibration-dir", str(tmp_path / "off")]))
    np.testing.assert_allclose(intr.K, K)

    ag = load_script("approach_grasp")
    args = ag._parser().parse_args(["--calibration-dir", str(tmp_path / "off")])
    cal = ag._calibration_from_args(args)
    np.testing.assert_allclose(cal.K_wrist, K)  # the sequence's K (GraspSequence reads cal.K_wrist only)
    from robots.sim.driven_camera import DrivenSimCamera

    np.testing.assert_allclose(DrivenSimCamera(cell.arm, cell, intrinsics=cal.wrist).intrinsics.K, K)
