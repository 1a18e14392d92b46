"""calib.camera on OpenCV's own stereo chessboard samples (reproduce OpenCV's numbers) and synthetic views; the
wrist camera's calibration on the arm (scripts/calibrate_camera.py --robot ur) at the command line against the fake
UR controller: operator errors, the dry run's plan, nothing moved without --yes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from fake_ur import FakeUR, next_host

from calib.board import BoardOptions, Checkerboard, detect_board
from calib.camera import (
    CalibrationOptions,
    StereoCalibration,
    calibrate_camera,
    calibrate_stereo,
    load_camera_info,
    load_intrinsics_filestorage,
    read_camera_info,
    rectify_stereo,
    save_camera_info,
    save_stereo_camera_info,
)
from robots.camera import CameraIntrinsics
from robots.io import read_filestorage

BOARD = Checkerboard(9, 6, 1.0)  # OpenCV's sample uses square = 1 (unknown size)


@pytest.fixture(scope="module")
def opencv_views(request):
    d = Path(request.config.rootpath) / "tests" / "data" / "opencv-stereo-chessboard"
    names = read_filestorage(d / "stereo_calib.xml")["imagelist"]
    left = [cv2.imread(str(d / n), cv2.IMREAD_GRAYSCALE) for n in names[0::2]]
    right = [cv2.imread(str(d / n), cv2.IMREAD_GRAYSCALE) for n in names[1::2]]
    as_opencv = BoardOptions(adaptive_window=False)  # OpenCV's sample: cornerSubPix window 11 x 11
    dl = [detect_board(im, BOARD, as_opencv) for im in left]
    dr = [detect_board(im, BOARD, as_opencv) for im in right]
    return dl, dr, left, right


def test_filestorage_image_list():
    d = Path(__file__).resolve().parents[1] / "data" / "opencv-stereo-chessboard"
    names = read_filestorage(d / "stereo_calib.xml")["imagelist"]
    assert len(names) == 26 and names[0] == "left01.jpg" and names[-1] == "right14.jpg"


def test_mono_reproduces_opencv_rms(opencv_views):
    """OpenCV 5.1 on all 13 views: RMS 0.408 px (left), 0.458 px (right), fx ~ 536 (SOURCE.md)."""
    dl, dr, _, _ = opencv_views
    no_reject = CalibrationOptions(reject_outliers=False)
    cl = calibrate_camera([d.corners for d in dl], [d.object_points for d in dl], (640, 480), no_reject)
    cr = calibrate_camera([d.corners for d in dr], [d.object_points for d in dr], (640, 480), no_reject)
    assert cl.rms == pytest.approx(0.408, abs=0.01)  # same detector and model as OpenCV's sample
    assert cr.rms == pytest.approx(0.458, abs=0.01)
    assert cl.intrinsics.K[0, 0] == pytest.approx(536.0, abs=3.0)
    assert cl.per_view_rms.shape == (13,)
    # per-view RMS combine to the global RMS (same number of corners per view)
    assert np.sqrt(np.mean(cl.per_view_rms**2)) == pytest.approx(cl.rms, rel=1e-3)


def test_mono_rejects_outlier_view(opencv_views):
    """left02 has a 1.2 px per-view error, > 3x the median (0.19 px): it is rejected and the RMS drops."""
    dl, _, _, _ = opencv_views
    cal = calibrate_camera([d.corners for d in dl], [d.object_points for d in dl], (640, 480))
    assert 1 in cal.rejected
    assert cal.rms < 0.3
    assert cal.per_view_rms[1] > 3 * np.median(cal.per_view_rms)


def test_adaptive_subpix_window_removes_the_outlier(opencv_views):
    """Our default caps the cornerSubPix window by the corner spacing: left02's 1.2 px error was the 11 px window
    pulling corners towards neighbours; with the cap every view is below 0.5 px and the RMS drops to ~0.25 px."""
    _, _, left, _ = opencv_views
    dets = [detect_board(im, BOARD) for im in left]
    cal = calibrate_camera([d.corners for d in dets], [d.object_points for d in dets], (640, 480))
    assert cal.rejected == ()
    assert cal.rms < 0.3 and cal.per_view_rms.max() < 0.5


def test_stereo_reproduces_opencv(opencv_views):
    """stereoCalibrate with fixed intrinsics: RMS 0.447 px, T = [-3.344, 0.042, 0.053] squares (SOURCE.md)."""
    dl, dr, _, _ = opencv_views
    res = calibrate_stereo(
        [d.corners for d in dl],
        [d.corners for d in dr],
        [d.object_points for d in dl],
        (640, 480),
        options=CalibrationOptions(reject_outliers=False),
    )
    st = res.stereo
    assert st.rms == pytest.approx(0.447, abs=0.01)
    np.testing.assert_allclose(st.T_right_left[:3, 3], [-3.344, 0.042, 0.053], atol=0.02)
    assert st.baseline == pytest.approx(3.345, abs=0.02)
    rect = rectify_stereo(st)
    # after rectification, corresponding corners lie on the same row (to the calibration accuracy)
    dy = []
    for a, b in zip(dl, dr, strict=True):
        pl = cv2.undistortPoints(a.corners.reshape(-1, 1, 2), st.left.K, st.left.dist, R=rect.R1, P=rect.P1)
        pr = cv2.undistortPoints(b.corners.reshape(-1, 1, 2), st.right.K, st.right.dist, R=rect.R2, P=rect.P2)
        dy.append(np.abs(pl[:, 0, 1] - pr[:, 0, 1]))
    assert np.median(np.concatenate(dy)) < 0.5  # px, about the stereo RMS
    assert rect.P2[0, 3] < 0 and rect.maps[0][0].shape == (480, 640)


def test_camera_info_roundtrip(tmp_path):
    K = np.array([[500.0, 0.0, 320.0], [0.0, 501.0, 240.0], [0.0, 0.0, 1.0]])
    intr = CameraIntrinsics(K, 640, 480, np.array([0.1, -0.2, 0.001, 0.002, 0.03]))
    p = save_camera_info(tmp_path / "cam.yaml", intr, "eye_in_hand")
    back = load_camera_info(p)
    np.testing.assert_allclose(back.K, K)
    np.testing.assert_allclose(back.dist, intr.dist)
    assert (back.width, back.height) == (640, 480)
    info = read_camera_info(p)
    assert info.name == "eye_in_hand"
    np.testing.assert_allclose(info.P[:, :3], K)
    with pytest.raises(ValueError, match="camera_info"):
        (tmp_path / "bad.yaml").write_text("foo: 1\n")
        load_camera_info(tmp_path / "bad.yaml")


def test_stereo_camera_info_has_rectification(tmp_path):
    K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
    intr = CameraIntrinsics(K, 640, 480)
    T = np.eye(4)
    T[0, 3] = -0.1  # right camera 0.1 m to the right of the left one
    st = StereoCalibration(intr, intr, T)
    pl, pr = save_stereo_camera_info(tmp_path, st)
    right = read_camera_info(pr)
    assert right.P[0, 3] == pytest.approx(-600.0 * 0.1, rel=1e-6)  # P2[0, 3] = -f B
    assert read_camera_info(pl).P[0, 3] == 0.0


def test_load_intrinsics_from_opencv_yaml(tmp_path):
    p = tmp_path / "intrinsics.yml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    K = np.array([[700.0, 0.0, 300.0], [0.0, 700.0, 200.0], [0.0, 0.0, 1.0]])
    fs.write("M1", K)
    fs.write("D1", np.array([[0.01, 0.0, 0.0, 0.0, 0.0]]))
    fs.write("image_width", 600)
    fs.write("image_height", 400)
    fs.release()
    intr = load_intrinsics_filestorage(p)
    np.testing.assert_allclose(intr.K, K)
    assert intr.size == (600, 400)
    with pytest.raises(ValueError, match="no such file"):
        load_intrinsics_filestorage(tmp_path / "missing.yml")


def test_too_few_views_raise():
    P = BOARD.object_points()
    uv = P[:, :2] * 20 + 100
    with pytest.raises(ValueError, match="at least"):
        calibrate_camera([uv, uv], [P, P], (640, 480))
    with pytest.raises(ValueError, match="image points"):
        calibrate_camera([uv[:10]] * 5, [P] * 5, (640, 480))


# ------------------------------------------------------------------------------- on the arm, at the command line
ROOT = Path(__file__).resolve().parents[2]
NOWHERE = "127.0.0.254"  # loopback, nothing listens: the connection is refused at once


def _script(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "calibrate_camera.py"), *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd, env=env, stdin=subprocess.DEVNULL)  # fmt: skip


def _one_line_exit_2(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, f"exit code {r.returncode}; stderr: {r.stderr[-1500:]}"
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-1500:]
    return lines[0]


def test_arm_calibration_operator_errors_are_one_line(tmp_path: Path) -> None:
    ur = ["--robot", "ur", "--robot-ip", NOWHERE, "--camera", "0", "--out", "cam", "--calibration-dir", "cal"]
    assert "--board-center" in _one_line_exit_2(_script(*ur, cwd=tmp_path))
    assert "--hfov-deg" in _one_line_exit_2(_script(*ur, "--board-center-here", "--hfov-deg", "0", cwd=tmp_path))
    assert "--robot-ip" in _one_line_exit_2(_script(*ur, "--board-center-here", cwd=tmp_path))  # nobody there
    assert not any(tmp_path.iterdir())  # no folder left behind


@pytest.mark.slow
@pytest.mark.serial
def test_arm_calibration_dry_run_plans_tilted_views_and_moves_nothing(tmp_path: Path) -> None:
    """--dry-run: the plan (from a 60 deg nominal pinhole over the sim camera's 640x480, or --intrinsics-guess
    without opening the camera) is printed and nothing moves; without --yes a non-interactive run refuses."""
    guess = save_camera_info(tmp_path / "guess.yaml", CameraIntrinsics(np.array(
        [[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]]), 640, 480), "guess")  # fmt: skip
    with FakeUR(next_host(), mode="eseries", model="ur5e", lifetime=60.0) as fake:
        q_before = np.array(fake.state()["q"])
        ur = ["--robot", "ur", "--robot-ip", fake.host, "--robot-model", "ur5e", "--seed", "3", "--views", "8",
              "--board-center", "0.45", "0.45", "0.0", "--out", "cam", "--calibration-dir", "cal"]  # fmt: skip
        r = _script(*ur, "--camera", "sim", "--dry-run", cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-2000:]
        # f = (640 / 2) / tan(30 deg) = 554.3 px, the picture size asked of the camera
        assert "planning with a nominal pinhole: 640x480 px, f 554.3 px (60.0 deg across)" in r.stdout
        assert "24 view directions" in r.stdout and "nothing moved" in r.stdout
        tilts = _planned_tilts_deg(r.stdout)
        assert len(tilts) >= 8 and max(tilts) > 25.0  # tilted views: what separates the focal length from distance
        r = _script(*ur, "--camera", "/dev/no-such-camera", "--intrinsics-guess", str(guess), "--dry-run", cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-2000:]  # the camera was not opened
        assert "f 600.0 px" in r.stdout and "nothing moved" in r.stdout
        r = _script(*ur, "--camera", "sim", cwd=tmp_path)
        assert "--yes" in _one_line_exit_2(r)
        np.testing.assert_allclose(np.array(fake.state()["q"]), q_before, atol=1e-9)
        assert not {"1", "9", "11"} & set(fake.state()["commands_seen"])  # no movej, speedj, servoj
    assert sorted(p.name for p in tmp_path.iterdir()) == ["guess.yaml"]  # no folder left behind


def _planned_tilts_deg(stdout: str) -> list[float]:
    """The planned tool0 poses' tilts from straight down, deg, from the printed plan (rotation vector, deg)."""
    from scipy.spatial.transform import Rotation

    tilts = []
    for line in stdout.splitlines():
        if "largest joint change" in line and " mm " in line:
            rv = np.radians([float(v) for v in line.split(" mm ")[1].split("deg")[0].split()])
            z = Rotation.from_rotvec(rv).as_matrix()[:, 2]
            tilts.append(float(np.degrees(np.arccos(np.clip(-z[2], -1.0, 1.0)))))
    return tilts
