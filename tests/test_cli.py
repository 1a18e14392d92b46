"""The bench scripts at the command line: operator errors are one line and exit code 2 with nothing left in --out,
the robot flags are validated, the plan is capped, previewed and confirmed, and --dry-run moves nothing.

The script runs go through ``subprocess`` (what an operator sees, stderr and exit code included). The dry run talks
to the loopback fake controller of ``tests/fake_ur`` and is marked ``serial``.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fake_ur import FakeUR, next_host

from calib.camera import save_camera_info
from calib.capture import limit_joint_moves
from robots.camera import CameraError, CameraIntrinsics
from robots.cli import (
    ROBOTIQ_MODEL_NAMES,
    OperatorError,
    OperatorParser,
    OutputFolder,
    add_gripper_arguments,
    add_robot_arguments,
    board_center_from_tcp,
    confirm,
    format_plan,
    make_gripper,
    operator_message,
    preview_moves,
    robot_settings,
    run_operator,
)
from robots.driver import RobotConnectionError, StaleDataError
from robots.kinematics import HOME_Q, ArmModel
from robots.ur import ROBOTIQ_PORT, RobotiqGripper, ToolIOGripper
from robots.ur._robotiq import ROBOTIQ_MODELS

ROOT = Path(__file__).resolve().parents[1]
NOWHERE = "127.0.0.254"  # loopback, nothing listens: the connection is refused at once


def _run(script: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd, env=env, stdin=subprocess.DEVNULL)  # fmt: skip


def _assert_operator_error(r: subprocess.CompletedProcess, cwd: Path, before: set[str]) -> None:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, f"exit code {r.returncode}; stderr: {r.stderr[-1500:]}"
    assert len(lines) == 1, f"expected one line on stderr, got: {r.stderr[-1500:]}"
    assert "Traceback" not in r.stderr and "error" in lines[0]
    assert {p.name for p in cwd.iterdir()} == before, "the run left a folder behind"


@pytest.fixture
def camera_info(tmp_path: Path) -> Path:
    K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
    return save_camera_info(tmp_path / "camera.yaml", CameraIntrinsics(K, 640, 480), "camera")


def _cases(camera_info: Path, blocker: Path) -> list[tuple[str, list[str]]]:
    ur = ["--robot", "ur", "--robot-ip", NOWHERE]
    he = ["--intrinsics", str(camera_info), "--board-center", "0.45", "0.1", "0.0", "--out", "he"]
    return [
        ("calibrate_handeye.py", [*ur, *he]),  # no robot at that address
        ("calibrate_handeye.py", [*ur, *he, "--speed-scale", "5"]),
        ("calibrate_handeye.py", [*ur, "--intrinsics", "missing.yaml", "--board-center", "0", "0", "0"]),
        ("calibrate_handeye.py", [*ur, *he[:-2], "--out", str(blocker / "he")]),  # --out under a file
        ("calibrate_handeye.py", [*ur, *he, "--workspace-min", "0", "0", "0", "--workspace-max", "0", "1", "1"]),
        ("calibrate_handeye.py", [*ur, *he, "--calibration-file", "kin.yaml"]),  # needs --robot-model
        ("register_stereo.py", [*ur, "--out", "reg"]),  # inputs missing
        ("register_stereo.py", [*ur, "--route", "axzb", "--out", "reg"]),
        ("register_stereo.py", ["--out", str(blocker / "reg")]),
        ("calibrate_eye_to_hand.py", [*ur, "--camera", "0", "--intrinsics", str(camera_info), "--camera-guess", "1.3",
                                      "0", "0.8", "--out", "e2h"]),  # no robot at that address # fmt: skip
        ("calibrate_eye_to_hand.py", [*ur, "--camera", "0", "--out", "e2h"]),  # no intrinsics
        ("calibrate_eye_to_hand.py", [*ur, "--out", "e2h"]),  # no camera
        ("calibrate_eye_to_hand.py", ["--camera", "0", "--out", "e2h"]),  # the simulated arm, a real camera
        ("calibrate_eye_to_hand.py", ["--poses", "2", "--out", "e2h"]),
        ("approach_grasp.py", [*ur, "--gripper", "tool-io", "--handeye", "missing.yaml", "--registration", "r.yaml",
                               "--wrist-camera-info", "w.yaml", "--stereo-dir", "st"]),  # fmt: skip
        ("approach_grasp.py", [*ur, "--accel-scale", "0"]),
        ("approach_grasp.py", [*ur, "--gripper", "tool-io", "--gripper-close-pin", "3"]),
        ("calibrate_camera.py", ["--images", "nothing-*.png", "--out", "cam"]),
        ("calibrate_camera.py", ["--camera", "/dev/no-such-camera", "--frames", "1", "--out", "cam"]),
        ("calibrate_camera.py", ["--views", "0", "--out", "cam"]),
        ("replay_trials.py", ["--replay", "no-such-recording"]),
        ("replay_trials.py", ["-n", "1", "--out", str(blocker / "t")]),
        ("replay_trials.py", ["-n", "1", "--radius-m", "-1", "--out", "t"]),
        ("replay_trials.py", ["-n", "1", "--calibration-dir", "no-such-dir", "--out", "t"]),
    ]


_N_CASES = len(_cases(Path("camera.yaml"), Path("a-file")))


@pytest.mark.slow
@pytest.mark.parametrize("case", range(_N_CASES), ids=lambda i: f"{i}-{_cases(Path('c'), Path('b'))[i][0][:-3]}")
def test_operator_errors_are_one_line_exit_2_and_leave_no_folder(tmp_path: Path, camera_info: Path, case: int) -> None:
    # One case per test (a subprocess of ~2 s of imports each): pytest-xdist spreads them over the cores.
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    blocker = cwd / "a-file"
    blocker.write_text("not a folder")
    before = {p.name for p in cwd.iterdir()}
    script, args = _cases(camera_info, blocker)[case]
    r = _run(script, *args, cwd=cwd)
    try:
        _assert_operator_error(r, cwd, before)
    except AssertionError as e:
        raise AssertionError(f"{script} {' '.join(args)}: {e}") from None


# ------------------------------------------------------------------------------------------------ the pieces
def test_operator_message_is_one_line_with_what_to_do() -> None:
    msg = operator_message(RobotConnectionError("nothing at 10.0.0.1:30004\n(connection refused)"))
    assert "\n" not in msg and msg.startswith("error: nothing at") and "--robot-ip" in msg
    assert "--stale-ms" in operator_message(StaleDataError("stale for 0.3 s"))
    assert "--camera" in operator_message(CameraError("cannot open camera 3"))
    err = io.StringIO()

    def boom() -> int:
        raise FileNotFoundError(2, "No such file or directory", "x.yaml")

    assert run_operator(boom, stderr=err) == 2
    assert err.getvalue().count("\n") == 1 and "x.yaml" in err.getvalue()

    def bug() -> int:
        raise KeyError("a bug keeps its traceback")

    with pytest.raises(KeyError):
        run_operator(bug, stderr=err)


def test_output_folder_is_checked_and_removed_when_left_empty(tmp_path: Path) -> None:
    f = OutputFolder(tmp_path / "a" / "b")
    assert f.check_writable() == tmp_path / "a" / "b" and not (tmp_path / "a").exists()  # creates nothing
    with pytest.raises(OperatorError, match="is a file"):
        (tmp_path / "file").write_text("")
        OutputFolder(tmp_path / "file" / "out").check_writable()
    with pytest.raises(RuntimeError), OutputFolder(tmp_path / "run") as run:
        (run.path / "session" / "images").mkdir(parents=True)
        (run.path / "session" / "session.json").write_text("{}")  # a header without samples is not a result
        raise RuntimeError("the robot was not there")
    assert not (tmp_path / "run").exists()
    with pytest.raises(RuntimeError), OutputFolder(tmp_path / "kept") as run:
        (run.path / "session").mkdir(parents=True)
        (run.path / "session" / "samples.jsonl").write_text("{}\n")
        raise RuntimeError("failed after a sample")
    assert (tmp_path / "kept" / "session" / "samples.jsonl").is_file()
    (tmp_path / "existed").mkdir()
    with pytest.raises(RuntimeError), OutputFolder(tmp_path / "existed"):
        raise RuntimeError("a folder that was there stays")
    assert (tmp_path / "existed").is_dir()


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_confirm_needs_a_terminal_or_yes() -> None:
    confirm("move?", yes=True, stdin=io.StringIO(""))
    with pytest.raises(OperatorError, match="--yes"):
        confirm("move?", yes=False, stdin=io.StringIO("y\n"))  # not a terminal: nobody can answer
    out = io.StringIO()
    confirm("move?", yes=False, stdin=_Tty("y\n"), stdout=out)
    assert "move? [y/N]" in out.getvalue()
    with pytest.raises(OperatorError, match="nothing moved"):
        confirm("move?", yes=False, stdin=_Tty("\n"), stdout=out)


def test_joint_moves_are_unwound_by_whole_turns_then_capped() -> None:
    arm = ArmModel.ur5()
    q0 = HOME_Q.copy()
    same_pose = q0 + np.array([0, 0, 0, 0, 0, 2 * np.pi]) + 0.1  # wrist 3 a turn away: re-planned, not refused
    far = q0 + np.array([2.0, 0, 0, 0, 0, 0])  # 109 deg at the base from the kept target: refused
    wound = same_pose + np.array([0, 0, 0, 0, 0, 1.5])
    notes: dict[int, str] = {}
    out = limit_joint_moves([(0, same_pose), (1, far), (2, None), (3, wound)], q0, arm.limits,
                            max_joint_step_rad=np.radians(90), why=notes.__setitem__)  # fmt: skip
    np.testing.assert_allclose(out[0][1], q0 + 0.1, atol=1e-12)  # the nearest equivalent angle
    np.testing.assert_allclose(arm.fk(out[0][1]), arm.fk(same_pose), atol=1e-9)  # the same pose
    assert out[1][1] is None and "joint 1 would turn 108.9 deg" in notes[1]  # from the kept q0 + 0.1
    assert out[2][1] is None and 2 not in notes
    np.testing.assert_allclose(out[3][1], q0 + 0.1 + np.array([0, 0, 0, 0, 0, 1.5]), atol=1e-12)
    # no joint may end more than one revolution from where it started, however small each step
    q0 = np.r_[HOME_Q[:5], -3.0]
    steps = [(k, q0 + np.array([0, 0, 0, 0, 0, 1.5 * (k + 1)])) for k in range(5)]  # the last at 4.5 rad, in limits
    out = limit_joint_moves(steps, q0, arm.limits, max_joint_step_rad=np.radians(90), why=notes.__setitem__)
    assert [q is not None for _, q in out] == [True, True, True, True, False]  # 6.0 rad ok, 7.5 rad > 2 pi
    assert "from where it started" in notes[4]


def test_plan_preview_prints_poses_in_mm_and_deg_and_the_largest_joint_change() -> None:
    arm = ArmModel.ur5()
    q1 = HOME_Q + np.array([0, 0, 0, 0, 0, np.radians(30)])
    moves = preview_moves(arm, HOME_Q, [(0, q1), (1, None)], notes={1: "unreachable"})
    assert moves[0].joint == 5 and np.isclose(moves[0].max_step_rad, np.radians(30))
    text = format_plan(moves, "tool0")
    p = 1e3 * arm.fk(q1)[:3, 3]
    assert f"{p[0]:+8.1f}" in text and "30.0 deg (wrist 3)" in text and "1: skipped (unreachable)" in text
    assert "negated" in text  # the pendant note


def test_board_center_from_tcp_is_the_standoff_along_the_tool_z() -> None:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # tool pointing straight down
    T[:3, 3] = [0.4, 0.1, 0.3]
    np.testing.assert_allclose(board_center_from_tcp(T, 0.25), [0.4, 0.1, 0.05])
    with pytest.raises(OperatorError):
        board_center_from_tcp(T, -0.1)


def _gripper_settings(*flags: str):
    p = OperatorParser(prog="t")
    add_robot_arguments(p)
    add_gripper_arguments(p)
    return robot_settings(p.parse_args(list(flags)))


def test_gripper_flags_build_the_gripper() -> None:
    assert set(ROBOTIQ_MODEL_NAMES) == set(ROBOTIQ_MODELS)  # the flag's choices are the driver's models
    assert make_gripper("10.0.0.1", _gripper_settings()) is None
    io_grip = make_gripper("10.0.0.1", _gripper_settings("--gripper", "tool-io", "--gripper-close-pin", "1"))
    assert isinstance(io_grip, ToolIOGripper)
    g = make_gripper("10.0.0.1", _gripper_settings("--gripper", "robotiq", "--gripper-model", "2f-140",
                                                   "--gripper-speed", "100", "--gripper-force", "0"))  # fmt: skip
    assert isinstance(g, RobotiqGripper) and g.host == "10.0.0.1"  # constructing connects nothing
    o = g.options
    assert (o.stroke_m, o.speed, o.force, o.port) == (0.140, 100, 0, ROBOTIQ_PORT)
    d = make_gripper("h", _gripper_settings("--gripper", "robotiq")).options  # the 2F-85 and the driver's counts
    assert (d.stroke_m, d.speed, d.force) == (0.085, 255, 128)
    for bad in (["--gripper-speed", "256"], ["--gripper-force", "-1"], ["--gripper-model", "3f"]):
        with pytest.raises(SystemExit) as e:
            _gripper_settings("--gripper", "robotiq", *bad)
        assert e.value.code == 2


# ------------------------------------------------------------------------------------------------ on the fake
@pytest.mark.serial
def test_robotiq_from_the_flags_drives_the_fake_urcap() -> None:
    with FakeUR(next_host(), lifetime=30.0) as fake:
        g = make_gripper(fake.host, _gripper_settings("--gripper", "robotiq", "--gripper-speed", "255"))
        assert isinstance(g, RobotiqGripper)
        with g:
            assert g.close() is False and g.width() == pytest.approx(0.0)  # a full stroke on nothing
            g.open()
            assert g.width() == pytest.approx(0.085)


@pytest.mark.slow
@pytest.mark.serial
def test_dry_run_prints_the_plan_and_the_arm_does_not_move(tmp_path: Path, camera_info: Path) -> None:
    with FakeUR(next_host(), mode="eseries", model="ur5e", lifetime=60.0) as fake:
        q_before = np.array(fake.state()["q"])
        motion = {"1", "9", "11"}  # the control script's movej, speedj, servoj (connect and close send others)
        r = _run("calibrate_handeye.py", "--robot", "ur", "--robot-ip", fake.host, "--robot-model", "ur5e",
                 "--intrinsics", str(camera_info), "--board-center", "0.45", "0.1", "0.0", "--poses", "6",
                 "--dry-run", "--out", "he", cwd=tmp_path)  # fmt: skip
        assert r.returncode == 0, r.stderr[-2000:]
        assert "planned moves" in r.stdout and "largest joint change" in r.stdout and "nothing moved" in r.stdout
        assert " mm " in r.stdout and " deg " in r.stdout
        np.testing.assert_allclose(np.array(fake.state()["q"]), q_before, atol=1e-9)
        assert not motion & set(fake.state()["commands_seen"])
        assert not (tmp_path / "he").exists()
        # without --dry-run and --yes, a run whose stdin is not a terminal refuses before moving
        r = _run("calibrate_handeye.py", "--robot", "ur", "--robot-ip", fake.host, "--robot-model", "ur5e",
                 "--intrinsics", str(camera_info), "--board-center", "0.45", "0.1", "0.0", "--poses", "6",
                 "--out", "he", cwd=tmp_path)  # fmt: skip
        assert r.returncode == 2 and "--yes" in r.stderr and len(r.stderr.strip().splitlines()) == 1
        np.testing.assert_allclose(np.array(fake.state()["q"]), q_before, atol=1e-9)
        assert not (tmp_path / "he").exists()


@pytest.mark.slow
def test_damaged_or_busy_sessions_are_refused_at_the_command_line_and_left_as_they_were(tmp_path: Path) -> None:
    """--solve-only on a session with a garbage line, --resume with a contradicting --water, --resume of a session
    another process records: one line, exit 2, the files untouched (trials.jsonl: tests/fuzz/test_damage.py)."""
    from calib.session import Session

    cwd = tmp_path / "cwd"
    cwd.mkdir()
    meta = {"robot": "sim", "cell_seed": 0, "plan_seed": 1, "water": "air", "poses": 8}
    for name in ("damaged", "ok"):
        s = Session.create(cwd / name, "handeye", meta)
        for k in range(3):
            s.append({"detected": False, "k": k})
        s.close()
    samples = cwd / "damaged" / "samples.jsonl"
    lines = samples.read_bytes().splitlines(keepends=True)
    samples.write_bytes(b"".join([lines[0], b"garbage\n", *lines[1:]]))

    def files() -> dict[str, bytes]:
        return {str(p): p.read_bytes() for p in sorted(cwd.rglob("*")) if p.is_file() and p.name != "session.lock"}

    before, names = files(), {p.name for p in cwd.iterdir()}
    holder = Session.open(cwd / "ok", "handeye", record=True)  # "another process" for the subprocess
    try:
        cases = [
            ("calibrate_handeye.py", ["--solve-only", "damaged"], "line 2"),
            ("calibrate_handeye.py", ["--resume", "ok", "--water", "coastal"], "another process"),
        ]
        for script, args, needle in cases:
            r = _run(script, *args, cwd=cwd)
            _assert_operator_error(r, cwd, names)
            assert needle in r.stderr, f"{script} {args}: {r.stderr}"
    finally:
        holder.close()
    r = _run("calibrate_handeye.py", "--resume", "ok", "--water", "coastal", cwd=cwd)
    _assert_operator_error(r, cwd, names)
    assert "contradicts" in r.stderr and "water 'air'" in r.stderr
    assert files() == before, "a refused command modified its input"
