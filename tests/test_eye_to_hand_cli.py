"""Eye-to-hand through the command line: a fixed camera, the board on the flange.

``calibrate_eye_to_hand.py --robot ur ... --camera sim --yes`` against the fake UR controller (tests/fake_ur, a CB3 on
a loopback address, its data up to 5 ms late): the sim camera is the simulated cell's stereo left camera, drawing the
cell's board where the flange the real ``URDriver`` reports carries it. The written ``T_base_cam`` is compared with
the cell's truth for that camera (``T_base_stereo``, the left camera). The simulated default (``--robot sim``) runs in
the fast set.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fake_ur import FakeUR, next_host

from calib.board import parse_board
from calib.capture import plan_board_poses
from robots.frames import inv_T, look_at, make_T, pose_error
from robots.io import load_pose_yaml
from robots.kinematics import ArmModel

ROOT = Path(__file__).resolve().parents[1]
SEED = 3
# A 4 Hz robot watchdog: the fake's threads and the scripts share 2 loaded cores (tests/robots/test_ur_driver.py).
WATCHDOG = ["--watchdog-hz", "4"]
FAST = ["--speed-scale", "0.9", "--accel-scale", "0.5", "--settle-s", "0.05"]  # bench defaults are slow on purpose
NOMINAL_EYE, NOMINAL_AIM = (1.35, 0.05, 0.80), (0.48, 0.05, 0.0)  # the cell's nominal stereo pose (the sim default)


def _run(*args: str, timeout: float = 300.0) -> str:
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "calibrate_eye_to_hand.py"), *args],
                       capture_output=True, text=True, timeout=timeout, cwd=ROOT, stdin=subprocess.DEVNULL)  # fmt: skip
    assert p.returncode == 0, f"exited {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    assert "StaleDataError" not in p.stdout + p.stderr
    return p.stdout


def _truth(seed: int):
    from robots.sim.cell import make_lab_cell

    return make_lab_cell(seed).truth.T_base_stereo


def _check(doc, truth, what: str) -> tuple[float, float]:
    e_t, e_r = pose_error(doc.T, truth)
    print(f"{what}: T_base_cam vs truth {1e3 * e_t:.3f} mm, {np.degrees(e_r):.4f} deg")
    assert doc["parent_frame"] == "base_link" and "T_flange_board" in doc
    assert 1e3 * e_t < 1.0 and np.degrees(e_r) < 0.1  # the brief's target for the eye-to-hand route
    return e_t, e_r


@pytest.mark.slow
def test_simulated_default_calibrates_the_cells_fixed_camera(tmp_path: Path) -> None:
    cal = tmp_path / "cal"
    out = _run("--seed", str(SEED), "--poses", "12", "--out", str(tmp_path / "e2h"), "--calibration-dir", str(cal))
    assert "error vs simulator truth" in out
    assert "predicted             1 sigma: translation" in out
    doc = load_pose_yaml(cal / "eye_to_hand.yaml")
    assert doc["child_frame"] == "fixed_camera" and (tmp_path / "e2h" / "eye_to_hand_residuals.png").is_file()
    _check(doc, _truth(SEED), "simulated default")
    # the same session re-solved under a 1 um limit on the predicted 1 sigma: refused in one line, nothing written
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "calibrate_eye_to_hand.py"), "--solve-only",
                        str(tmp_path / "e2h"), "--out", str(tmp_path / "strict"), "--max-sigma-mm", "0.001"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)  # fmt: skip
    assert p.returncode == 2 and len(p.stderr.splitlines()) == 1, p.stderr
    assert "predicted 1 sigma" in p.stderr and "limit 0.001 mm" in p.stderr and not (tmp_path / "strict").exists()


def _hold(model: ArmModel, q_near) -> list[float]:
    """The operator's jog before the run: the board (9x6, 30 mm squares, its face 10 mm off the flange face, the
    script's nominal mounting) facing the camera on its axis 0.725 m away, as the script's simulated arm starts."""
    board = parse_board("9x6", 0.03)
    centre = board.object_points().mean(axis=0)
    R_fb = np.diag([1.0, -1.0, -1.0])
    T_fb = make_T(R_fb, -R_fb @ centre + [0.0, 0.0, 0.01])
    T_bb = plan_board_poses(look_at(NOMINAL_EYE, NOMINAL_AIM), centre, 1, np.random.default_rng(0),
                            distance_m=(0.725, 0.725), max_tilt_deg=0.0, max_roll_deg=0.0)[0]  # fmt: skip
    return [float(v) for v in model.ik(T_bb @ inv_T(T_fb), "flange", q_near=q_near)]


@pytest.mark.serial
@pytest.mark.slow
def test_eye_to_hand_on_the_fake_controller_with_the_sim_camera(tmp_path: Path) -> None:
    cal = tmp_path / "cal"
    host = next_host()
    with FakeUR(host, lifetime=600.0, mode="cb3", jitter_ms=5.0) as fake:
        model = ArmModel.for_robot("ur5")
        fake.control("set_q", q=_hold(model, np.array(fake.state()["q"])))
        out = _run("--robot", "ur", "--robot-ip", host, "--robot-model", "ur5", *WATCHDOG, "--camera", "sim",
                   "--seed", str(SEED), "--poses", "12", "--calibration-dir", str(cal), "--out", str(tmp_path / "e2h"),
                   "--yes", *FAST)  # fmt: skip
    assert "planned moves" in out and "recorded 12 samples" in out
    _check(load_pose_yaml(cal / "eye_to_hand.yaml"), _truth(SEED), "fake UR (CB3, 5 ms jitter)")


@pytest.mark.serial
@pytest.mark.slow
def test_register_stereo_axzb_on_the_fake_controller(tmp_path: Path) -> None:
    """register_stereo --route axzb --robot ur: the same eye-to-hand capture on the pair's left camera, written as
    registration.yaml (T_base_stereo). The pair's intrinsics are the cell's own, saved as a calibration would."""
    from calib.camera import StereoCalibration, save_stereo_camera_info
    from robots.sim.cell import make_lab_cell

    pair = make_lab_cell(SEED).stereo
    cal = tmp_path / "cal"
    truth_pair = StereoCalibration(pair.left_intrinsics, pair.right_intrinsics, pair.truth.T_right_left)
    save_stereo_camera_info(cal / "stereo", truth_pair)
    host = next_host()
    with FakeUR(host, lifetime=600.0, mode="cb3", jitter_ms=5.0) as fake:
        fake.control("set_q", q=_hold(ArmModel.for_robot("ur5"), np.array(fake.state()["q"])))
        p = subprocess.run([sys.executable, str(ROOT / "scripts" / "register_stereo.py"), "--robot", "ur", "--robot-ip",
                            host, "--robot-model", "ur5", *WATCHDOG, "--camera", "sim", "--seed", str(SEED),
                            "--route", "axzb",
                            "--views", "12", "--calibration-dir", str(cal), "--out", str(tmp_path / "reg"), "--yes",
                            *FAST], capture_output=True, text=True, timeout=300, cwd=ROOT,
                           stdin=subprocess.DEVNULL)  # fmt: skip
    assert p.returncode == 0, f"exited {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    doc = load_pose_yaml(cal / "registration.yaml")
    assert doc["child_frame"] == "stereo" and (tmp_path / "reg" / "registration_residuals.png").is_file()
    _check(doc, _truth(SEED), "register_stereo --route axzb on the fake UR")
