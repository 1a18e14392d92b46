"""Hardware in the loop: the whole bench chain through the command line against the fake UR controller.

The fake controller (tests/fake_ur, a separate process on a loopback address) is a UR5 CB3 (125 Hz) whose data
packages leave up to 5 ms late; the cameras are ``sim``: the simulated cell of ``--seed`` rendered from the flange
pose the real ``URDriver`` reports. Only the scripts' command lines are used, in the order a lab runs them, all
sharing one ``--calibration-dir``:

calibrate_camera --target stereo (the fixed pair, from a board the simulated cell's own arm carries) ->
calibrate_camera --robot ur (the wrist camera's intrinsics from views of the floor board the fake arm moves it
through) -> calibrate_handeye --robot ur -> register_stereo --robot ur -> approach_grasp --robot ur --out RUN ->
replay_trials --replay RUN.

The fake has no physics and its tool-I/O gripper reports an object whenever it is closed, so approach_grasp's
SUCCESS says that the sequence ran to the end; that the fingers closed around the pipe is checked here, from the
recorded joint states, against the simulated pipe.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fake_ur import FakeUR, next_host

from approach.grasp import GraspOptions
from calib.camera import load_camera_info
from robots.frames import pose_error
from robots.io import load_pose_yaml
from robots.kinematics import ArmModel

ROOT = Path(__file__).resolve().parents[1]
SEED = 3
FAST = ["--speed-scale", "0.9", "--accel-scale", "0.5", "--settle-s", "0.05"]  # bench defaults are slow on purpose


def _run(script: str, *args: str, timeout: float = 240.0) -> str:
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], capture_output=True, text=True,
                       timeout=timeout, cwd=ROOT)  # fmt: skip
    assert p.returncode == 0, f"{script} exited {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    assert "StaleDataError" not in p.stdout + p.stderr
    return p.stdout


@pytest.mark.serial
@pytest.mark.slow
@pytest.mark.parametrize(("mode", "model"), [("cb3", "ur5"), ("eseries", "ur5e")])
def test_bench_chain_against_the_fake_controller(tmp_path: Path, mode: str, model: str) -> None:
    from approach.trials import LAB_AIR
    from robots.sim.cell import make_lab_cell

    cal, run = tmp_path / "cal", tmp_path / "run"
    truth_cell = make_lab_cell(SEED, water=LAB_AIR, radius=0.03)
    board_center = truth_cell.board.T_base_board @ np.r_[truth_cell.board.board.object_points().mean(axis=0), 1.0]
    center = [f"{v:.4f}" for v in board_center[:3]]  # what a lab measures with --board-center-here

    t0 = time.monotonic()
    _run("calibrate_camera.py", "--target", "stereo", "--calibration-dir", str(cal), "--seed", str(SEED))
    assert (cal / "stereo" / "extrinsics.yaml").is_file()
    ext = load_pose_yaml(cal / "stereo" / "extrinsics.yaml")
    assert (ext["parent_frame"], ext["child_frame"]) == ("right", "left")  # T_right_left

    host = next_host()
    with FakeUR(host, lifetime=600.0, mode=mode, jitter_ms=5.0):
        # a 4 Hz robot watchdog: the fake's threads and the scripts share 2 loaded cores (see test_ur_driver.py)
        robot = ["--robot", "ur", "--robot-ip", host, "--robot-model", model, "--seed", str(SEED)]
        robot += ["--watchdog-hz", "4"]
        out = _run("calibrate_camera.py", *robot, "--camera", "sim", "--calibration-dir", str(cal), "--yes",
                   "--board-center", *center, "--views", "10", "--out", str(tmp_path / "camera"), *FAST)  # fmt: skip
        assert "planning with a nominal pinhole: 640x480 px, f 554.3 px (60.0 deg across)" in out  # not the truth
        n_images = len(list((tmp_path / "camera" / "session" / "images").glob("*_camera.png")))
        assert n_images >= 10  # every view recorded as taken, 10 with the board
        K, Kt = load_camera_info(cal / "wrist.yaml").K, truth_cell.eye_in_hand.intrinsics.K
        f_pct = 100.0 * abs(K[0, 0] - Kt[0, 0]) / Kt[0, 0]
        c_px = float(np.hypot(K[0, 2] - Kt[0, 2], K[1, 2] - Kt[1, 2]))
        print(f"wrist intrinsics vs truth: focal {f_pct:.3f} %, principal point {c_px:.3f} px")
        # 10 tilted views of noise-free renders: the simulated cell's own intrinsics run (15 views) gets 0.08 % /
        # 0.23 px; 5x that
        assert f_pct < 0.4 and c_px < 1.2, out

        out = _run("calibrate_handeye.py", *robot, "--camera", "sim", "--calibration-dir", str(cal), "--yes",
                   "--board-center", *center, "--poses", "10", "--out", str(tmp_path / "handeye"), *FAST)  # fmt: skip
        he = load_pose_yaml(cal / "handeye.yaml")
        e_t, e_r = pose_error(he.T, truth_cell.truth.T_flange_cam)
        print(f"hand-eye vs truth: {1e3 * e_t:.3f} mm, {np.degrees(e_r):.4f} deg")
        assert 1e3 * e_t < 0.5 and np.degrees(e_r) < 0.05, out  # the contract

        _run("register_stereo.py", *robot, "--camera", "sim", "--calibration-dir", str(cal), "--yes",
             "--board-center", *center, "--out", str(tmp_path / "registration"), *FAST)  # fmt: skip
        reg = load_pose_yaml(cal / "registration.yaml")
        r_t, r_r = pose_error(reg.T, truth_cell.truth.T_base_stereo)
        print(f"registration vs truth: {1e3 * r_t:.3f} mm, {np.degrees(r_r):.4f} deg")
        assert 1e3 * r_t < 5.0 and np.degrees(r_r) < 0.5  # the spread refusal threshold (stereo depth at 1.2 m)

        out = _run("approach_grasp.py", *robot, "--gripper", "tool-io", "--camera", "sim", "--calibration-dir",
                   str(cal), "--out", str(run), "--yes")  # fmt: skip
        assert "SUCCESS" in out
        # the plan shown before the first move: the stereo-guided viewpoint, its whole trajectory workspace-checked
        lines = out.splitlines()
        shown = lines[lines.index("  wrist view 1 (stereo-guided viewpoint):") + 1]
        assert "workspace ok" in shown and "known only after the first image of the wrist camera:" in out
        tcp_shown_mm = np.array([float(v) for v in shown.split("mm")[0].split()])

    rows = [json.loads(line) for line in (run / "trials.jsonl").read_text().splitlines() if line.strip()]
    assert len(rows) == 1 and rows[0]["success"] and rows[0]["robot"] == "ur" and not rows[0]["faults"]
    rec = rows[0]
    assert [s["state"] for s in rec["states"]][-3:] == ["grasp", "lift", "verify"]
    # the fingers closed around the simulated pipe: the TCP at the end of the approach (the trajectory before the
    # lift) lies on the true axis, its closing direction across it
    arm = ArmModel.for_robot(model)
    # the first move made is the one shown (the TCP printed to 0.1 mm)
    q_view = np.asarray(rec["trajectories"][0]["q_end"])
    tcp_view_mm = 1e3 * (arm.fk(q_view, arm.flange_frame) @ GraspOptions().T_flange_tcp)[:3, 3]
    np.testing.assert_allclose(tcp_view_mm, tcp_shown_mm, atol=0.1)
    q_grasp = np.asarray(rec["trajectories"][-2]["q_end"])
    T_base_tcp = arm.fk(q_grasp, arm.flange_frame) @ GraspOptions().T_flange_tcp
    cyl = truth_cell.truth.cylinder
    d = T_base_tcp[:3, 3] - cyl.axis_point
    off = d - np.dot(d, cyl.axis_dir) * cyl.axis_dir  # TCP to the true axis, across it
    depth_mm = 1e3 * abs(np.dot(off, T_base_tcp[:3, 2]))  # along the approach (the fingers' length)
    lateral_mm = 1e3 * np.linalg.norm(off - np.dot(off, T_base_tcp[:3, 2]) * T_base_tcp[:3, 2])  # across the fingers
    along_mm = 1e3 * abs(np.dot(d, cyl.axis_dir))
    tilt_deg = np.degrees(np.arcsin(min(1.0, abs(np.dot(T_base_tcp[:3, 2], cyl.axis_dir)))))
    print(f"grasp: TCP {lateral_mm:.1f} mm across and {depth_mm:.1f} mm along the approach off the true axis, "
          f"{along_mm:.0f} mm along the pipe; approach {tilt_deg:.2f} deg off perpendicular")  # fmt: skip
    assert lateral_mm < 10.0  # a third of the 30 mm radius: the 85 mm fingers close around the pipe
    assert depth_mm < 15.0  # half the radius: the pipe sits between the finger pads
    assert along_mm < 0.5e3 * cyl.length  # on the pipe
    assert tilt_deg < 3.0

    out = _run("replay_trials.py", "--replay", str(run))
    assert "1/1 detected" in out
    print(f"chain wall time {time.monotonic() - t0:.0f} s")
