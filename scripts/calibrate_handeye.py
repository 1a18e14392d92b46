#!/usr/bin/env python
"""Eye-in-hand calibration at the bench: find T_tool0_camera (the camera on the flange).

The arm visits a diverse set of poses around the board (or the joint configurations of --poses-file),
grabs an image at each, detects the board, and appends every sample (image PNG + one JSON line) to the
session directory AS IT IS TAKEN, so a crash loses nothing (--resume DIR continues it). Before solving it
prints the motion-quality report (rotation-axis spread, angle range, condition number, direction check);
degenerate or inverted sets stop with a message saying what to add. Outputs in the output directory:
handeye.yaml (parent/child frames, translation m, quaternion x y z w, method, residuals, date) and
handeye_residuals.png. With --calibration-dir DIR (the calibration folder every bench script shares; layout in
approach/calibration.py and the README) the camera's intrinsics are read from DIR/wrist.yaml (calibrate_camera's
output) unless --intrinsics is given, and handeye.yaml is also written to DIR/handeye.yaml.

Cameras (--camera): a device index, a path or URL, module:Class (a lab's own driver), or sim: the simulated cell
(--seed) rendered from the flange pose the robot REPORTS, so --robot ur runs end to end against the fake controller
of tests/fake_ur (the board centre is then the cell's; give it with --board-center).

Examples
--------
  python scripts/calibrate_handeye.py                      # simulated cell, 20 poses -> runs/handeye-<date>/
  python scripts/calibrate_handeye.py --solve-only runs/handeye-20261213-150000 --method park
  python scripts/calibrate_handeye.py --trials 20          # the paper's Table IV on the simulated cell
  python scripts/calibrate_handeye.py --robot ur --robot-ip 192.168.1.10 --robot-model ur5e --camera 0 \\
      --intrinsics camera.yaml --board-center 0.45 0.45 0.0 --square-m 0.03 --dry-run
  python scripts/calibrate_handeye.py --robot ur --robot-ip 127.0.0.2 --robot-model ur5 --camera sim --seed 3 \
      --calibration-dir cal/ --board-center X Y Z --yes     # against tests/fake_ur/server.py --host 127.0.0.2

On the real arm (--robot ur) the views are planned to see the whole board: 3 x --poses view directions around the
board normal, each at the nearest distance whose predicted board outline (outer squares, through the intrinsics
and the rough --nominal-cam mounting) lies 50 px inside the image, IK-ed from the current joints (one arm
configuration, no wrist flips) and visited as a nearest-neighbour tour (calib.capture.plan_visible_views); the
directions dropped are counted by cause. --choose-views keeps, of those, the --poses views predicted to calibrate
best (calib.next_view.choose_views: largest spread of rotations, planned for --plan-robot-mm of robot noise),
visited in the tour's order; --max-tilt-deg / --max-roll-deg widen the directions it chooses from. The plan is
printed first (poses in mm and deg, the largest joint change
of each move) and must be confirmed at the terminal before the first move (--yes skips the prompt; --dry-run
stops after the plan). A planned move that turns a joint by more than --max-joint-step-deg, or leaves a joint
more than one turn from where it started, is re-planned by whole turns or skipped. Exit code 0 when solved, 1
when the motion set is not good enough, 2 on an operator error (one line on stderr saying what to do; nothing
is left in --out).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shutil
import sys
from pathlib import Path

import numpy as np

from approach.calibration import CalibrationDir
from calib.board import board_from_dict, board_to_dict, parse_board
from calib.camera import load_camera_info
from calib.capture import ViewPlanOptions, capture, limit_joint_moves, measure_board_pose, plan_visible_views
from calib.handeye import METHODS, calibrate_hand_eye, motion_quality
from calib.next_view import NextViewOptions, choose_views, propose_next_view
from calib.outputs import write_handeye_outputs
from calib.session import Session, handeye_inputs_from_session, solve_handeye_session
from robots.camera import CameraIntrinsics
from robots.cli import (
    OperatorError,
    OperatorParser,
    OutputFolder,
    ScaledDriver,
    add_board_center_arguments,
    add_camera_arguments,
    add_plan_arguments,
    add_robot_arguments,
    board_center_from_tcp,
    connect_ur,
    non_negative_int,
    open_cli_camera,
    positive_int,
    review_plan,
    robot_settings,
    run_operator,
)
from robots.frames import make_T, pose_error, translation_quat_xyzw
from robots.io import intrinsics_to_dict
from robots.kinematics import ArmModel
from robots.parallel import add_batch_arguments, batch_options


def _parser() -> argparse.ArgumentParser:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", choices=["sim", "ur"], default="sim", help="simulated cell (default) or a UR arm")
    p.add_argument("--robot-ip", help="UR controller address (with --robot ur)")
    p.add_argument("--intrinsics", type=Path,
                   help="ROS camera_info YAML of the camera (with --robot ur; default DIR/wrist.yaml of "
                   "--calibration-dir)")  # fmt: skip
    p.add_argument("--calibration-dir", type=Path, metavar="DIR",
                   help="the shared calibration folder: reads DIR/wrist.yaml, writes DIR/handeye.yaml")
    p.add_argument("--board", default="9x6", help="board: COLSxROWS inner corners, or charuco:SXxSY (default 9x6)")
    p.add_argument("--square-m", type=float, default=0.03, help="board square side in metres (default 0.03)")
    p.add_argument("--poses", type=positive_int, default=20, help="number of samples to record (default 20)")
    p.add_argument("--poses-file", type=Path, help="JSON list of joint configurations [rad] to visit instead")
    add_board_center_arguments(p)
    p.add_argument(
        "--nominal-cam",
        type=float,
        nargs=3,
        default=[0.0, -0.06, 0.035],
        metavar=("X", "Y", "Z"),
        help="rough camera position on the flange, m, used only to aim the views (default 0 -0.06 0.035)",
    )
    p.add_argument("--method", default="auto", choices=(*METHODS, "refined-poses"),
                   help="auto (default: every method scored on held-out views of the session, the best kept), tsai, "
                   "park, horaud, andreff, daniilidis, refined or refined-poses (no bundle adjustment)")  # fmt: skip
    p.add_argument("--no-corners", action="store_true", help="refine over board poses only, not corner pixels")
    p.add_argument("--joints", action="store_true",
                   help="weight each view by the arm's Jacobian at its recorded joints (the robot's noise as joint "
                        "noise, chosen against the Cartesian model by the data)")
    p.add_argument("--target-mm", type=float,
                   help="with --robot ur: after --nbv-start views take, one at a time, the planned view that most "
                   "reduces the predicted uncertainty, until the translation error of T_tool0_camera is predicted "
                   "within this (mm) of the truth with probability --confidence, and its rotation within "
                   "--target-deg (or --poses samples); the solved result reports the same bounds")
    p.add_argument("--target-deg", type=float, help="rotation target (deg) of the next-best-view mode")
    p.add_argument("--confidence", type=float, default=NextViewOptions().confidence,
                   help="probability of the targets' bounds (default 0.95: 'within 0.5 mm, 95 %% sure'; 0.5: the "
                   "median error)")
    p.add_argument("--choose-views", action="store_true",
                   help="with --robot ur: record the --poses planned views predicted to calibrate best "
                   "(calib.next_view.choose_views) instead of the tour's first --poses")
    p.add_argument("--plan-robot-mm", type=float, default=1.0,
                   help="robot noise (mm per axis) --choose-views plans for (default 1.0: a real arm's absolute error)")
    p.add_argument("--max-tilt-deg", type=float, default=ViewPlanOptions().max_tilt_deg,
                   help=f"largest view tilt from the board normal, deg (default {ViewPlanOptions().max_tilt_deg:g})")
    p.add_argument("--max-roll-deg", type=float, default=ViewPlanOptions().max_roll_deg,
                   help=f"largest roll about the optical axis, deg (default {ViewPlanOptions().max_roll_deg:g})")
    p.add_argument("--nbv-start", type=int, default=6, help="views of the tour before next-best views (default 6)")
    p.add_argument("--out", type=Path, help="output directory (default runs/handeye-<date>)")
    p.add_argument("--resume", type=Path, metavar="DIR", help="continue recording the session in DIR")
    p.add_argument("--solve-only", type=Path, metavar="DIR", help="re-solve the session recorded in DIR")
    p.add_argument("--trials", type=non_negative_int, default=0, help="simulated calibrations to repeat (Table IV)")
    add_batch_arguments(p)  # --workers / --ray for --trials
    p.add_argument("--seed", type=int, default=0, help="simulated cell and pose-plan seed (default 0)")
    p.add_argument("--water", default="air", help="simulated water preset: air, clear, coastal, turbid-lake")
    p.add_argument("--parent-frame", default="tool0", help="parent frame name in handeye.yaml (default tool0)")
    p.add_argument("--child-frame", default="camera", help="child frame name in handeye.yaml (default camera)")
    add_camera_arguments(p, help_extra=" (with --robot ur)")
    add_robot_arguments(p)
    add_plan_arguments(p)
    return p


def _print_result(res, truth=None) -> None:
    t, q = translation_quat_xyzw(res.T_flange_cam)
    print(f"\nT_tool0_camera ({res.method}{', from ' + res.init_method if res.init_method else ''}):")
    print(f"  translation (m)       {t[0]:+.5f} {t[1]:+.5f} {t[2]:+.5f}")
    print(f"  quaternion (x y z w)  {q[0]:+.6f} {q[1]:+.6f} {q[2]:+.6f} {q[3]:+.6f}")
    print(f"  residual RMS          {res.rms_rot_deg:.4f} deg, {res.rms_trans_mm:.3f} mm", end="")
    print(f", reprojection {res.rms_px:.3f} px" if np.isfinite(res.rms_px) else "")
    print(f"  samples used          {len(res.used)}; rejected as outliers: {list(res.rejected) or 'none'}")
    if res.covariance is not None:
        print(f"  uncertainty           {res.covariance.format()} (tool0 frame)")
    if res.noise is not None:
        print(f"  {res.noise.format()}")
    if res.loo is not None:
        print(res.loo.format())
    if res.model is not None:
        print(f"  {res.model.format()}")
    if truth is not None:
        e_t, e_r = pose_error(res.T_flange_cam, truth)
        print(f"  error vs simulator truth: {e_t * 1000:.3f} mm, {np.degrees(e_r):.4f} deg")


def _detected_joints(session) -> np.ndarray:
    """(N, 6) rad the recorded joints of the detected samples (the order of calib.session's solver inputs)."""
    return np.array([s["q"] for s in session.samples if s.get("detected")], dtype=float)


def _arm_of(session, args):
    """With --joints, the model of the session's arm (the simulated cell's, or the UR model it names), else None."""
    if not args.joints:
        return None
    meta = session.meta
    if meta.get("robot") == "sim":
        from robots.sim.cell import make_lab_cell  # the simulated cell only

        return make_lab_cell(seed=int(meta.get("cell_seed", 0))).arm.model
    if meta.get("robot") == "ur" and meta.get("robot_model"):
        return ArmModel.for_robot(str(meta["robot_model"]))
    raise OperatorError(f"--joints: the session's robot {meta.get('robot', '?')!r} has no arm model here")


def _solve_and_write(session, args, out: Path, truth=None) -> int:
    data = handeye_inputs_from_session(session)
    q = motion_quality(data["T_base_flange"], data["T_cam_board"])
    print(q.format())
    if not q.ok:
        print(
            "\ncalibration NOT solved: fix the motion set (see ERROR above) and --resume to add poses", file=sys.stderr
        )
        return 1
    arm_model = _arm_of(session, args)
    res = solve_handeye_session(session, args.method, use_corners=not args.no_corners, arm=arm_model)
    extra = {"session": str(session.directory), "robot": session.meta.get("robot", "?")}
    if truth is not None:
        extra["error_vs_truth_mm"] = round(pose_error(res.T_flange_cam, truth)[0] * 1000, 4)
    files = write_handeye_outputs(res, out, parent=args.parent_frame, child=args.child_frame, extra=extra)
    _print_result(res, truth)
    if (args.target_mm is not None or args.target_deg is not None) and np.isfinite(res.rms_px):
        opts = NextViewOptions(
            target_mm=args.target_mm if args.target_mm is not None else np.inf,
            target_deg=args.target_deg if args.target_deg is not None else np.inf,
            confidence=args.confidence,
        )
        d = handeye_inputs_from_session(session)
        P = board_from_dict(session.meta["board"]).object_points()
        kw = {} if arm_model is None else {"joints": _detected_joints(session), "arm": arm_model}
        prop = propose_next_view(res, d["T_base_flange"], d["T_cam_board"], np.empty((0, 4, 4)), P, d["intrinsics"],
                                 opts, **kw)  # fmt: skip
        print(f"  target: {prop.format(opts)}")
    print(f"\nwrote {files['yaml']} and {files['plot']}")
    if args.calibration_dir is not None:
        dest = CalibrationDir(args.calibration_dir).handeye
        if dest.resolve() != Path(files["yaml"]).resolve():
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(files["yaml"], dest)
            print(f"wrote {dest}")
    return 0


def _trials(args) -> int:
    from calib.sim_cell import run_handeye_trials_sim  # the simulated cell only
    from calib.synthetic import summarize_trials

    if args.robot != "sim":
        print("--trials runs on the simulated cell only", file=sys.stderr)
        return 2
    print(f"{args.trials} simulated calibrations x {args.poses} poses (cell seed {args.seed}, water {args.water}) ...")
    stats = run_handeye_trials_sim(
        args.trials, args.poses, seed=args.seed, method=args.method, water=args.water,
        batch=batch_options(args, "trials"),
    )  # fmt: skip
    print(summarize_trials(stats))
    return 0


def _ur(args, out: Path) -> int:
    """The real arm: plan from where it stands, show the plan, confirm, then record and solve."""
    settings = robot_settings(args)
    folder = OutputFolder(out)
    if not args.resume:
        folder.check_writable()
    intr = load_camera_info(_intrinsics_path(args))
    board = _board(args)
    session = Session.open(_session_dir(args.resume), "handeye", record=True) if args.resume else None
    if session is not None:
        defaults = vars(_parser().parse_args([]))
        vars(args).update(session.resume_settings({"poses": args.poses}, defaults, may_change=("poses",)))
    if args.poses_file:
        qs = json.loads(args.poses_file.read_text())
        targets = [(k, np.asarray(q, dtype=np.float64)) for k, q in enumerate(qs)]
    elif args.board_center is None and not args.board_center_here:
        raise OperatorError("--robot ur needs --board-center X Y Z (base_link, m), --board-center-here or --poses-file")
    arm = connect_ur(args.robot_ip, settings)
    try:
        q0 = arm.joint_positions()
        if not args.poses_file:
            if args.board_center_here:
                center = board_center_from_tcp(arm.model.fk(q0, arm.tool_frame), args.board_standoff_m)
                print(f"board centre from the {arm.tool_frame}: {np.round(1e3 * center, 1).tolist()} mm in base_link")
            else:
                center = np.asarray(args.board_center, dtype=np.float64)
            T_base_board = make_T(np.diag([1.0, -1.0, -1.0]), center)  # board flat, face up
            seed = session.meta.get("plan_seed", args.seed) if session is not None else args.seed
            plan = plan_visible_views(
                arm.model, q0, T_base_board, _board_outline(board), intr, make_T(np.eye(3), args.nominal_cam),
                3 * args.poses, np.random.default_rng(seed),
                ViewPlanOptions(max_joint_step_rad=np.radians(args.max_joint_step_deg), max_tilt_deg=args.max_tilt_deg,
                                max_roll_deg=args.max_roll_deg),
                check=_reachable(arm),
            )  # fmt: skip
            targets = list(plan.targets)
            print(f"{plan.directions} view directions: {len(targets)} planned; dropped {len(plan.not_in_image)} (the "
                  f"board would not fit in the image), {len(plan.unreachable)} (out of reach), {len(plan.over_cap)} "
                  f"(over --max-joint-step-deg from every other view)")  # fmt: skip
            if args.choose_views:
                targets = _chosen(arm, targets, T_base_board, board, intr, args)
        done = {int(s["plan_index"]) for s in session.samples if "plan_index" in s} if session is not None else set()
        notes: dict[int, str] = {}
        todo = limit_joint_moves(
            [(k, q) for k, q in targets if k not in done],
            q0,
            arm.limits,
            max_joint_step_rad=np.radians(args.max_joint_step_deg),
            why=notes.__setitem__,
        )
        if not review_plan(arm.model, q0, todo, frame=arm.tool_frame, notes=notes, dry_run=args.dry_run, yes=args.yes,
                           question="move the arm through up to {n} poses?",
                           too_few="no planned pose is reachable within the caps; move the arm closer to the board or "
                           "raise --max-joint-step-deg"):  # fmt: skip
            return 0
        camera = open_cli_camera(args, intr, _sim_camera(args, arm))
        with folder:
            if session is None:
                session = Session.create(out / "session", "handeye", {
                    "robot": "ur", "robot_ip": args.robot_ip, "robot_model": settings.robot_model,
                    "camera": str(args.camera), "board": board_to_dict(board), "intrinsics": intrinsics_to_dict(intr),
                    "plan_seed": args.seed, "setup": "eye-in-hand", "poses": args.poses,
                })  # fmt: skip
            driver = ScaledDriver(arm, settings.speed_scale, settings.accel_scale)
            if args.target_mm is not None or args.target_deg is not None:
                _capture_next_best(arm, driver, camera, board, intr, todo, session, settings, args)
            else:
                stats = capture(driver, {"camera": camera}, measure_board_pose(board, intr), todo, session,
                                n_wanted=args.poses, settle_s=settings.settle_s, progress=True)  # fmt: skip
                print(
                    f"recorded {stats.recorded} samples; unreachable {len(stats.unreachable)}, "
                    f"board not found {len(stats.not_detected)}"
                )
    finally:
        arm.close()
    return _solve_and_write(session, args, out)


def _chosen(arm, targets, T_base_board, board, intr, args) -> list:
    """The --poses of the planned ``targets`` (plan index, q) that calib.next_view.choose_views predicts best, in
    the tour's order; all of them when there are no more than --poses or too few show the whole board."""
    if len(targets) <= args.poses:
        return targets
    T_bf = np.array([arm.model.fk(q, "flange") for _, q in targets])
    P = board.object_points()
    P = P - np.array([*P.mean(axis=0)[:2], 0.0])  # the plan's board frame is the board's centre
    try:
        pick = choose_views(T_bf, args.poses, make_T(np.eye(3), args.nominal_cam), T_base_board, P, intr,
                            robot_sigma_m=args.plan_robot_mm / 1000.0)  # fmt: skip
    except ValueError as e:
        print(f"--choose-views: {e}; keeping the tour")
        return targets
    keep = set(pick.tolist())
    print(f"--choose-views: {len(keep)} of the {len(targets)} planned views, by predicted accuracy")
    return [t for j, t in enumerate(targets) if j in keep]


def _capture_next_best(arm, driver, camera, board, intr, todo, session, settings, args) -> None:
    """Record --nbv-start views of the tour, then, one at a time, the planned view (reachable, within the joint
    limits and the step cap from where the arm stands, board predicted in the image) that most reduces the
    predicted uncertainty of T_tool0_camera (calib.next_view), until the prediction meets --target-mm /
    --target-deg (bounds at --confidence, at least 8 views) or --poses samples are recorded."""
    opts = NextViewOptions(
        target_mm=args.target_mm if args.target_mm is not None else np.inf,
        target_deg=args.target_deg if args.target_deg is not None else np.inf,
        confidence=args.confidence,
    )
    measure = measure_board_pose(board, intr)
    left = [(k, q) for k, q in todo if q is not None]
    start = min(args.nbv_start, args.poses)
    stats = capture(driver, {"camera": camera}, measure, left, session, n_wanted=start, settle_s=settings.settle_s,
                    progress=True)  # fmt: skip
    visited = {int(s["plan_index"]) for s in session.samples if "plan_index" in s}
    left = [(k, q) for k, q in left if k not in visited]
    step = np.radians(args.max_joint_step_deg)
    P = board.object_points()
    while left and sum(1 for s in session.samples if s.get("detected")) < args.poses:
        data = handeye_inputs_from_session(session)
        A, B = data["T_base_flange"], data["T_cam_board"]
        q_now = arm.joint_positions()
        near = [(k, q) for k, q in left if np.max(np.abs(q - q_now)) <= step]
        if not near:
            print("next-best view: no planned view left within --max-joint-step-deg of the arm; stopping")
            return
        # with --joints the solve and the prediction use the joint model of the robot's noise (the candidates' joints
        # are the plan's IK)
        kw = {"joints": _detected_joints(session), "arm": arm.model} if args.joints else {}
        try:
            res = calibrate_hand_eye(A, B, "refined", corners=data["corners"], object_points=data["object_points"],
                                     intrinsics=intr, motion=None, **kw)  # fmt: skip
            cands = np.array([arm.model.fk(q, "flange") for _, q in near])
            qc = {"candidate_joints": np.array([q for _, q in near])} if args.joints else {}
            prop = propose_next_view(res, A, B, cands, P, intr, opts, **kw, **qc)
        except ValueError as e:  # too few views for a solution yet: keep to the tour
            print(f"next-best view: {str(e).split(';')[0]}; taking the next view of the tour")
            prop = None
        if prop is not None:
            print(f"next-best view after {len(A)} views: {prop.format(opts)}")
            if prop.reached or prop.index < 0:
                return
        k, q = near[prop.index if prop is not None else 0]
        left = [(j, qj) for j, qj in left if j != k]
        capture(driver, {"camera": camera}, measure, [(k, q)], session, settle_s=settings.settle_s)
    print(f"recorded {stats.recorded} tour samples, then next-best views up to {len(session)} samples")


def _board_outline(board) -> np.ndarray:
    """The board's outer squares' corners (4, 3) m in the frame of its centre: what must be in the picture."""
    P = board.object_points()
    lo, hi = P.min(axis=0) - board.square, P.max(axis=0) + board.square
    c = P.mean(axis=0)
    return np.array([[x, y, 0.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]) - np.array([c[0], c[1], 0.0])


def _reachable(arm):
    """``q -> bool``: within the joint limits and the tool inside the driver's workspace box."""

    def ok(q: np.ndarray) -> bool:
        try:
            arm.limits.check_position(q, "q")
            arm.workspace.check(arm.model.fk(q, arm.tool_frame)[:3, 3], "tool")
        except ValueError:
            return False
        return True

    return ok


def _sim_intrinsics(args) -> tuple[Path, CameraIntrinsics] | None:
    """The simulated path's estimated intrinsics: --intrinsics, else DIR/wrist.yaml when it exists, else None."""
    if args.intrinsics is not None:
        return args.intrinsics, load_camera_info(args.intrinsics)
    if args.calibration_dir is not None and (Path(args.calibration_dir) / "wrist.yaml").is_file():
        path = Path(args.calibration_dir) / "wrist.yaml"
        return path, load_camera_info(path)
    return None


def _intrinsics_path(args) -> Path:
    """--intrinsics, else DIR/wrist.yaml of --calibration-dir."""
    if args.intrinsics is not None:
        return args.intrinsics
    if args.calibration_dir is not None:
        wrist = CalibrationDir(args.calibration_dir).wrist
        if wrist.is_file():
            return wrist
        raise OperatorError(f"--calibration-dir {args.calibration_dir} has no wrist.yaml: run calibrate_camera.py "
                            f"--calibration-dir {args.calibration_dir} first, or give --intrinsics")  # fmt: skip
    raise OperatorError("--robot ur needs --intrinsics (the camera's camera_info YAML, from calibrate_camera.py) or "
                        "--calibration-dir holding wrist.yaml")  # fmt: skip


def _sim_camera(args, driver):
    """The ``sim`` camera: the simulated cell of --seed rendered from the pose ``driver`` reports (harness)."""

    def make(**kw):
        from robots.sim.driven_camera import DrivenSimCamera  # the simulator, for --camera sim only

        return DrivenSimCamera(driver, seed=args.seed, water=args.water, **kw)

    return make


def _board(args):
    return parse_board(args.board, args.square_m)


def _session_dir(d: Path) -> Path:
    """Accept the output directory (holding session/) or the session directory itself."""
    return d if (d / "session.json").is_file() else d / "session"


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return run_operator(lambda: _main(args))


def _main(args) -> int:
    if not 0.0 < args.confidence < 1.0:
        raise ValueError(f"--confidence must be a probability in (0, 1), e.g. 0.95; got {args.confidence}")
    if args.trials:
        return _trials(args)
    if args.solve_only:
        session = Session.open(_session_dir(args.solve_only), "handeye")
        truth = None
        if session.meta.get("robot") == "sim":
            from robots.sim.cell import make_lab_cell  # the simulator's truth, for the error only

            truth = make_lab_cell(seed=int(session.meta.get("cell_seed", 0))).truth.T_flange_cam
        out = args.out or args.solve_only
        OutputFolder(out).check_writable()
        return _solve_and_write(session, args, out, truth)

    out = args.resume or args.out or Path("runs") / f"handeye-{dt.datetime.now():%Y%m%d-%H%M%S}"
    if args.robot == "ur":
        return _ur(args, out)
    from calib.sim_cell import new_handeye_session, record_handeye_sim
    from robots.sim.cell import make_lab_cell

    folder = OutputFolder(out)
    folder.check_writable()
    with folder:
        if args.resume:
            session = Session.open(_session_dir(args.resume), "handeye", record=True)
            given, defaults = {"water": args.water, "poses": args.poses}, vars(_parser().parse_args([]))
            vars(args).update(session.resume_settings(given, defaults, may_change=("poses",)))
            seed, plan_seed = int(session.meta["cell_seed"]), int(session.meta["plan_seed"])
            print(f"resuming {session.directory}: {len(session)} samples recorded")
        else:
            seed, plan_seed = args.seed, args.seed + 1
        cell = make_lab_cell(seed=seed, water=args.water)
        if cell.board is None or cell.board.board != _board(args):
            print(f"note: the simulated cell's board is {cell.board.board if cell.board else None}; using it")
        if not args.resume:
            meta = {"robot": "sim", "cell_seed": seed, "plan_seed": plan_seed, "water": args.water, "poses": args.poses}
            # The estimated intrinsics when there are some (--intrinsics, or calibrate_camera's DIR/wrist.yaml), as
            # a lab has; else the simulated camera's own.
            estimated = _sim_intrinsics(args)
            if estimated is not None:
                print(f"board poses measured with the intrinsics of {estimated[0]}")
            session = new_handeye_session(out / "session", cell, meta, None if estimated is None else estimated[1])
        stats = record_handeye_sim(cell, session, args.poses, plan_seed, progress=sys.stderr.isatty())
        print(
            f"session {session.directory}: {len(session)} samples ({stats.recorded} with the board); "
            f"{len(stats.unreachable)} planned poses unreachable, {len(stats.not_detected)} without the board"
        )
        return _solve_and_write(session, args, out, cell.truth.T_flange_cam)


if __name__ == "__main__":
    sys.exit(main())
