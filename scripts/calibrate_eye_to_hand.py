#!/usr/bin/env python
"""Eye-to-hand calibration at the bench: find T_base_link_camera of a FIXED camera, with the board on the flange.

The board is mounted on the flange (its printed face looking out along the flange's z axis, its centre near the
flange axis, --board-offset-m in front of the flange face). The arm carries it through a spread of poses in front of
the camera (calib.capture.plan_board_poses around a rough camera pose: --camera-guess X Y Z with --camera-aim, or
--camera-guess-here), grabs a picture at each, finds the board, and appends every sample (image PNG + one JSON line)
to the session directory as it is taken. The solver (AX = XB on the fixed camera, refined over the corner pixels)
finds T_base_cam and the board's mounting T_flange_board; a result whose residual spread exceeds 5 mm / 0.5 deg, or
whose predicted 1 sigma (its covariance, largest axis) exceeds --max-sigma-mm / --max-sigma-deg (default 2 mm / 0.2
deg: calib.registration.SigmaLimits), is refused with its figures (exit code 2).
Outputs in the output directory: eye_to_hand.yaml (parent base_link, child
--child-frame; translation m, quaternion x y z w, method, residuals, T_flange_board) and eye_to_hand_residuals.png.
With --calibration-dir DIR the camera's intrinsics default to DIR/stereo/left.yaml (the fixed camera most cells have
is the stereo pair's left; give --intrinsics for any other) and eye_to_hand.yaml is also written to
DIR/eye_to_hand.yaml.

Cameras (--camera): a device index, a path or URL, module:Class (a lab's own driver), or sim: the simulated cell's
stereo pair's left camera (--seed), drawing the cell's board where the flange the robot REPORTS carries it, so
--robot ur runs end to end against the fake controller of tests/fake_ur. Without --intrinsics the sim camera reports
its own (true) intrinsics; its rough pose defaults to the cell's nominal one.

Examples
--------
  python scripts/calibrate_eye_to_hand.py                      # simulated cell, 15 poses -> runs/eye-to-hand-<date>/
  python scripts/calibrate_eye_to_hand.py --solve-only runs/eye-to-hand-20261218-090000 --method park
  python scripts/calibrate_eye_to_hand.py --robot ur --robot-ip 192.168.1.10 --robot-model ur5e --camera 2 \\
      --intrinsics fixed.yaml --camera-guess 1.35 0.05 0.8 --camera-aim 0.5 0.05 0.0 --dry-run
  python scripts/calibrate_eye_to_hand.py --robot ur --robot-ip 127.0.0.2 --robot-model ur5 --camera sim --seed 3 \\
      --yes                                                    # against tests/fake_ur/server.py --host 127.0.0.2

On the real arm (--robot ur) the plan is printed first (poses in mm and deg, the largest joint change of each move)
and must be confirmed at the terminal before the first move (--yes skips the prompt; --dry-run stops after the
plan). Exit code 0 when solved, 2 on an operator error or a refused result (one line on stderr saying what to do).
"""

from __future__ import annotations

import argparse
import datetime as dt
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from calib.board import Board, board_to_dict, parse_board
from calib.camera import load_camera_info
from calib.capture import capture, limit_joint_moves, measure_board_pose, plan_board_poses, plan_joint_targets
from calib.handeye import METHODS
from calib.outputs import write_eye_to_hand_outputs
from calib.registration import SigmaLimits, check_sigma
from calib.session import Session, solve_eye_to_hand_session
from robots.camera import Camera, CameraIntrinsics, Frame, StereoCamera
from robots.cli import (
    OperatorError,
    OperatorParser,
    OutputFolder,
    ScaledDriver,
    add_camera_arguments,
    add_plan_arguments,
    add_robot_arguments,
    connect_ur,
    open_cli_camera,
    positive_float,
    positive_int,
    review_plan,
    robot_settings,
    run_operator,
)
from robots.frames import look_at, make_T, pose_error, translation_quat_xyzw
from robots.io import intrinsics_to_dict

NOMINAL_EYE = (1.35, 0.05, 0.80)  # the simulated cell's stereo pair (robots.sim.cell.NOMINAL_STEREO_EYE), m
NOMINAL_AIM = (0.48, 0.05, 0.0)  # where it looks (robots.sim.cell.NOMINAL_STEREO_AIM), m
SIM = "sim"


def _parser() -> argparse.ArgumentParser:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", choices=["sim", "ur"], default="sim", help="simulated cell (default) or a UR arm")
    p.add_argument("--robot-ip", help="UR controller address (with --robot ur)")
    p.add_argument("--intrinsics", type=Path,
                   help="ROS camera_info YAML of the fixed camera (default DIR/stereo/left.yaml of --calibration-dir; "
                   "the sim camera's own without either)")  # fmt: skip
    p.add_argument("--calibration-dir", type=Path, metavar="DIR",
                   help="the shared calibration folder: reads DIR/stereo/left.yaml, writes DIR/eye_to_hand.yaml")
    p.add_argument("--board", default="9x6", help="board: COLSxROWS inner corners, or charuco:SXxSY (default 9x6)")
    p.add_argument("--square-m", type=float, default=0.03, help="board square side in metres (default 0.03)")
    p.add_argument("--board-offset-m", type=float, default=0.01,
                   help="the board's face in front of the flange face along the flange z, m, for planning only (the "
                   "mounting is estimated; default 0.01)")  # fmt: skip
    p.add_argument("--poses", type=positive_int, default=15, help="samples with the board to record (default 15)")
    p.add_argument("--distance-m", type=float, nargs=2, default=[0.6, 0.85], metavar=("MIN", "MAX"),
                   help="camera to board centre, m (default 0.6 0.85: a 9x6 board of 30 mm squares fills a third of "
                   "a 640 px picture at f = 600 px)")  # fmt: skip
    p.add_argument("--camera-guess", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="rough camera position in base_link, m, for planning (the pendant's Base view shows x and y "
                   "negated: enter -X, -Y, Z of what it shows); default with --camera sim: the cell's "
                   "nominal")  # fmt: skip
    p.add_argument("--camera-aim", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="a point on the camera's optical axis in base_link, m (with --camera-guess; default "
                   f"{' '.join(map(str, NOMINAL_AIM))})")  # fmt: skip
    p.add_argument("--camera-guess-here", action="store_true",
                   help="take the rough camera pose from the arm as it stands: jog it so that the board faces the "
                   "camera, centred in its picture, --camera-standoff-m away")  # fmt: skip
    p.add_argument("--camera-standoff-m", type=float, default=0.7,
                   help="with --camera-guess-here: board centre to camera, m (default 0.7)")
    p.add_argument("--method", default="refined", choices=METHODS,
                   help="tsai, park, horaud, andreff, daniilidis or refined")  # fmt: skip
    p.add_argument("--no-corners", action="store_true", help="refine over board poses only, not corner pixels")
    add_sigma_arguments(p)
    p.add_argument("--child-frame", default="fixed_camera",
                   help="the fixed camera's frame name in eye_to_hand.yaml (default fixed_camera)")
    p.add_argument("--out", type=Path, help="output directory (default runs/eye-to-hand-<date>)")
    p.add_argument("--solve-only", type=Path, metavar="DIR", help="re-solve the session recorded in DIR")
    p.add_argument("--seed", type=int, default=0, help="simulated cell and pose-plan seed (default 0)")
    p.add_argument("--water", default="air", help="simulated water preset: air, clear, coastal, turbid-lake")
    add_camera_arguments(p, default=None, help_extra=": the FIXED camera; default sim with --robot sim")
    add_robot_arguments(p)
    add_plan_arguments(p)
    return p


# ------------------------------------------------------------------------------------------------ the pieces
def add_sigma_arguments(p: argparse.ArgumentParser) -> None:
    """``--max-sigma-mm`` / ``--max-sigma-deg``: the refusal on the predicted 1 sigma (:class:`SigmaLimits`)."""
    d = SigmaLimits()
    p.add_argument("--max-sigma-mm", type=positive_float, default=d.max_mm,
                   help="refuse a result whose predicted 1 sigma (its covariance, worst axis) exceeds this, mm "
                   f"(default {d.max_mm:g}: the 5 mm spread limit through a 6-sample mean)")  # fmt: skip
    p.add_argument("--max-sigma-deg", type=positive_float, default=d.max_deg,
                   help=f"the same for rotation, deg (default {d.max_deg:g})")


def sigma_limits(args) -> SigmaLimits:
    return SigmaLimits(max_mm=args.max_sigma_mm, max_deg=args.max_sigma_deg)


def nominal_T_flange_board(board: Board, offset_m: float) -> NDArray[np.float64]:
    """The board's planned mounting ``T_flange_board`` (4, 4): its centre on the flange axis ``offset_m`` in front of
    the flange face, its printed side (-z) looking out along the flange z (board z = -flange z)."""
    R_fb = np.diag([1.0, -1.0, -1.0])
    centre = board.object_points().mean(axis=0)
    return make_T(R_fb, -R_fb @ centre + [0.0, 0.0, offset_m])


def camera_from_here(T_base_flange: NDArray[np.float64], T_flange_board: NDArray[np.float64], board: Board,
                     standoff_m: float) -> NDArray[np.float64]:  # fmt: skip
    """The camera pose ``T_base_cam`` (4, 4) of a board held facing it, centred, ``standoff_m`` away: on the line
    out of the printed side (the board's -z) through the board centre, looking at it."""
    if not (np.isfinite(standoff_m) and standoff_m > 0):
        raise OperatorError(f"--camera-standoff-m must be > 0 m, got {standoff_m}")
    T_bb = T_base_flange @ T_flange_board
    c = T_bb[:3, :3] @ board.object_points().mean(axis=0) + T_bb[:3, 3]
    return look_at(c - standoff_m * T_bb[:3, 2], c)


def holding_pose(model, T_base_cam, T_flange_board, board: Board, distance_m: float, q_near) -> NDArray[np.float64]:
    """Joints (6,) rad holding the board facing the camera ``T_base_cam``, centred on its axis ``distance_m`` away
    (no tilt, no roll): where an operator jogs the arm before the run, so that the planned moves stay short (from a
    tool-down pose the first would turn wrist 2 by half a turn). Raises ``UnreachableError`` / ``ValueError``."""
    T_bb = plan_board_poses(T_base_cam, board.object_points().mean(axis=0), 1, np.random.default_rng(0),
                            distance_m=(distance_m, distance_m), max_tilt_deg=0.0, max_roll_deg=0.0)[0]  # fmt: skip
    return model.ik(T_bb @ np.linalg.inv(T_flange_board), "flange", q_near=q_near)


class LeftCamera:
    """The left camera of a :class:`robots.camera.StereoCamera` as a fixed :class:`robots.camera.Camera`."""

    def __init__(self, pair: StereoCamera) -> None:
        self.pair = pair

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.pair.left_intrinsics

    def grab(self) -> Frame:
        return self.pair.grab().left

    def close(self) -> None:
        self.pair.close()


def plan_targets(arm, T_base_cam, T_flange_board, board: Board, n: int, seed: int, distance_m, max_step_deg: float):
    """Joint targets carrying the board through ``n`` poses in front of ``T_base_cam``, each reachable, in the joint
    limits and the workspace, and capped by :func:`calib.capture.limit_joint_moves`; with the reasons of the
    skipped ones. ``arm``: a driver with ``model``, ``limits``, ``workspace``, ``tool_frame``."""
    T_bb = plan_board_poses(T_base_cam, board.object_points().mean(axis=0), n, np.random.default_rng(seed),
                            distance_m=tuple(distance_m))  # fmt: skip

    def ok(q) -> bool:
        try:
            arm.limits.check_position(q, "q")
            arm.workspace.check(arm.model.fk(q, arm.tool_frame)[:3, 3], "tool")
        except ValueError:
            return False
        return True

    q0 = arm.joint_positions()
    targets = plan_joint_targets(arm.model, T_bb @ np.linalg.inv(T_flange_board), q0, check=ok)
    notes: dict[int, str] = {}
    todo = limit_joint_moves(targets, q0, arm.limits, max_joint_step_rad=np.radians(max_step_deg),
                             why=notes.__setitem__)  # fmt: skip
    for k, q in targets:
        if q is None:
            notes.setdefault(k, "unreachable, or outside the joint limits or the workspace")
    return q0, todo, notes


def record_eye_to_hand(driver, camera: Camera, board: Board, intrinsics: CameraIntrinsics, targets, session: Session,
                       n_wanted: int, settle_s: float):  # fmt: skip
    """Visit ``targets`` with the board on the flange; record ``T_base_flange`` and ``T_cam_board`` (the board in the
    fixed camera) into ``session`` as taken (:func:`calib.capture.capture`). Returns its :class:`CaptureStats`."""
    stats = capture(driver, {"fixed": camera}, measure_board_pose(board, intrinsics, "fixed"), targets, session,
                    n_wanted=n_wanted, settle_s=settle_s, progress=sys.stderr.isatty())  # fmt: skip
    print(f"recorded {stats.recorded} samples; unreachable {len(stats.unreachable)}, "
          f"board not found {len(stats.not_detected)}")  # fmt: skip
    return stats


def solve_and_write(session: Session, out: Path, *, method: str = "refined", use_corners: bool = True,
                    child: str = "fixed_camera", name: str = "eye_to_hand", truth=None, publish: Path | None = None,
                    extra: dict | None = None, sigma: SigmaLimits | None = None):  # fmt: skip
    """Solve the eye-to-hand session (refused when scattered, or when its predicted 1 sigma exceeds ``sigma``:
    :func:`calib.registration.check_sigma`, nothing written), print it, write ``<name>.yaml`` and its plot into
    ``out`` and copy the YAML to ``publish`` when given. Returns the result."""
    res = solve_eye_to_hand_session(session, method, use_corners=use_corners)
    check_sigma(f"eye-to-hand calibration (T_base_{child})", res.covariance, sigma or SigmaLimits(), res,
                "the fixed camera's intrinsics, that the board is rigid on the flange and the board size used")
    info = {"session": str(session.directory), "robot": session.meta.get("robot", "?"), **(extra or {})}
    if truth is not None:
        info["error_vs_truth_mm"] = round(pose_error(res.T_base_cam, truth)[0] * 1000, 4)
    files = write_eye_to_hand_outputs(res, out, child=child, name=name, extra=info)
    t, q = translation_quat_xyzw(res.T_base_cam)
    tb, _ = translation_quat_xyzw(res.T_flange_board)
    print(f"\nT_base_link_{child} ({res.method}{', from ' + res.init_method if res.init_method else ''}):")
    print(f"  translation (m)       {t[0]:+.5f} {t[1]:+.5f} {t[2]:+.5f}")
    print(f"  quaternion (x y z w)  {q[0]:+.6f} {q[1]:+.6f} {q[2]:+.6f} {q[3]:+.6f}")
    print(f"  board on the flange   {1e3 * tb[0]:+.1f} {1e3 * tb[1]:+.1f} {1e3 * tb[2]:+.1f} mm (T_flange_board)")
    print(f"  residual RMS          {res.rms_rot_deg:.4f} deg, {res.rms_trans_mm:.3f} mm", end="")
    print(f", reprojection {res.rms_px:.3f} px" if np.isfinite(res.rms_px) else "")
    print(f"  samples used          {len(res.used)}; rejected as outliers: {list(res.rejected) or 'none'}")
    if res.covariance is not None:
        print(f"  predicted             {res.covariance.format()}")
    if res.noise is not None:
        print(f"  {res.noise.format()}")
    if res.model is not None:
        print(f"  {res.model.format()}")
    if truth is not None:
        e_t, e_r = pose_error(res.T_base_cam, truth)
        print(f"  error vs simulator truth: {e_t * 1000:.3f} mm, {np.degrees(e_r):.4f} deg")
    print(f"\nwrote {files['yaml']} and {files['plot']}")
    if publish is not None and publish.resolve() != Path(files["yaml"]).resolve():
        publish.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(files["yaml"], publish)
        print(f"wrote {publish}")
    return res


def _sim_fixed_camera(args, driver, T_flange_board) -> Callable[..., Camera]:
    """``--camera sim``: the simulated cell's stereo left camera, drawing the board where ``driver``'s flange holds
    it (the simulator; imported for sim cameras only)."""

    def make(intrinsics=None, **kw):
        from robots.sim.driven_camera import DrivenSimStereoCamera

        pair = DrivenSimStereoCamera(driver, seed=args.seed, water=args.water, left_intrinsics=intrinsics,
                                     T_flange_board=T_flange_board, **kw)  # fmt: skip
        return LeftCamera(pair)

    return make


def _sim_truth(args) -> NDArray[np.float64]:
    from robots.sim.cell import make_lab_cell  # the simulator's truth, for the error only

    return make_lab_cell(args.seed, args.water).truth.T_base_stereo


def _intrinsics(args) -> CameraIntrinsics | None:
    """--intrinsics, else DIR/stereo/left.yaml of --calibration-dir, else None (only the sim camera has its own)."""
    if args.intrinsics is not None:
        return load_camera_info(args.intrinsics)
    if args.calibration_dir is not None:
        left = args.calibration_dir / "stereo" / "left.yaml"
        if left.is_file():
            return load_camera_info(left)
        if args.camera != SIM:
            raise OperatorError(f"--calibration-dir {args.calibration_dir} has no stereo/left.yaml: give --intrinsics "
                                "(the fixed camera's camera_info YAML, from calibrate_camera.py)")  # fmt: skip
    if args.camera != SIM:
        raise OperatorError("the fixed camera needs --intrinsics (its camera_info YAML, from calibrate_camera.py) or "
                            "--calibration-dir holding stereo/left.yaml")  # fmt: skip
    return None


def _camera_guess(args, arm, T_flange_board, board) -> NDArray[np.float64]:
    if args.camera_guess_here:
        return camera_from_here(arm.flange_pose(), T_flange_board, board, args.camera_standoff_m)
    if args.camera_guess is not None:
        aim = args.camera_aim if args.camera_aim is not None else NOMINAL_AIM
        return look_at(args.camera_guess, aim)
    if args.camera == SIM:
        return look_at(NOMINAL_EYE, NOMINAL_AIM)
    raise OperatorError("planning needs the camera's rough pose: --camera-guess X Y Z (base_link, m) with "
                        "--camera-aim X Y Z, or --camera-guess-here")  # fmt: skip


def _publish_path(args) -> Path | None:
    return None if args.calibration_dir is None else args.calibration_dir / "eye_to_hand.yaml"


# ------------------------------------------------------------------------------------------------ the runs
def _run(args, out: Path) -> int:
    """Plan from where the arm stands, show the plan (and on the real arm confirm it), record, solve, write."""
    if args.poses < 3:
        raise OperatorError(f"--poses {args.poses}: eye-to-hand needs at least 3 poses (15 or more is better)")
    lo, hi = args.distance_m
    if not 0 < lo <= hi:
        raise OperatorError(f"--distance-m {lo} {hi}: need 0 < MIN <= MAX (m)")
    if args.camera is None:
        args.camera = SIM if args.robot == "sim" else None
    if args.camera is None:
        raise OperatorError("no camera: give --camera (the fixed camera: a device index, a path or URL, module:Class, "
                            "or sim)")  # fmt: skip
    if args.robot == "sim" and args.camera != SIM:
        raise OperatorError("--robot sim carries the board in the simulated cell: only --camera sim can see it")
    folder = OutputFolder(out)
    folder.check_writable()
    intr = _intrinsics(args)
    board = parse_board(args.board, args.square_m)
    T_fb = nominal_T_flange_board(board, args.board_offset_m)
    settings = robot_settings(args)
    if args.robot == "ur":
        arm = connect_ur(args.robot_ip, settings)
        driver = ScaledDriver(arm, settings.speed_scale, settings.accel_scale)
    else:
        from robots.sim.cell import make_lab_cell  # the simulated cell: --robot sim

        cell = make_lab_cell(args.seed, args.water)
        if cell.board is not None and cell.board.board != board:
            print(f"note: the simulated cell's board is {cell.board.board}; using it")
            board = cell.board.board
            T_fb = nominal_T_flange_board(board, args.board_offset_m)
        arm = driver = cell.arm
    try:
        T_base_cam_guess = _camera_guess(args, arm, T_fb, board)
        if args.robot == "sim":  # the operator's jog: hold the board towards the camera
            arm.move_joints(holding_pose(arm.model, T_base_cam_guess, T_fb, board, float(np.mean(args.distance_m)),
                                         arm.joint_positions()))  # fmt: skip
        q0, todo, notes = plan_targets(arm, T_base_cam_guess, T_fb, board, 3 * args.poses, args.seed,
                                       args.distance_m, args.max_joint_step_deg)  # fmt: skip
        if not review_plan(arm.model, q0, todo, frame=arm.tool_frame, notes=notes, dry_run=args.dry_run, yes=args.yes,
                           question="carry the board through up to {n} poses?", min_poses=3, ask=args.robot == "ur",
                           too_few="only {n} planned poses are reachable within the caps; jog the arm to hold the "
                           "board towards the camera first, check --camera-guess, --distance-m and the board's "
                           "mounting, or raise --max-joint-step-deg"):  # fmt: skip
            return 0
        camera = open_cli_camera(args, intr, _sim_fixed_camera(args, arm, T_fb))
        intr = camera.intrinsics
        with folder:
            session = Session.create(out / "session", "eye_to_hand", {
                "robot": args.robot, "robot_ip": args.robot_ip, "robot_model": settings.robot_model,
                "camera": str(args.camera), "board": board_to_dict(board), "intrinsics": intrinsics_to_dict(intr),
                "plan_seed": args.seed, "cell_seed": args.seed, "setup": "eye-to-hand", "water": args.water,
                "T_flange_board_nominal": T_fb,
            })  # fmt: skip
            settle = settings.settle_s if args.robot == "ur" else 0.0  # the simulated arm is still when it reports
            record_eye_to_hand(driver, camera, board, intr, todo, session, args.poses, settle)
            camera.close()
            truth = _sim_truth(args) if args.camera == SIM else None
            solve_and_write(session, out, method=args.method, use_corners=not args.no_corners, child=args.child_frame,
                            truth=truth, publish=_publish_path(args), sigma=sigma_limits(args))  # fmt: skip
    finally:
        if args.robot == "ur":
            arm.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return run_operator(lambda: _main(args))


def _main(args) -> int:
    if args.solve_only:
        d = args.solve_only if (args.solve_only / "session.json").is_file() else args.solve_only / "session"
        session = Session.open(d, "eye_to_hand")
        out = args.out or args.solve_only
        OutputFolder(out).check_writable()
        truth = None
        if session.meta.get("camera") == SIM:
            args.seed, args.water = int(session.meta.get("cell_seed", 0)), session.meta.get("water", "air")
            truth = _sim_truth(args)
        solve_and_write(session, out, method=args.method, use_corners=not args.no_corners, child=args.child_frame,
                        truth=truth, publish=_publish_path(args), sigma=sigma_limits(args))  # fmt: skip
        return 0
    return _run(args, args.out or Path("runs") / f"eye-to-hand-{dt.datetime.now():%Y%m%d-%H%M%S}")


if __name__ == "__main__":
    sys.exit(main())
