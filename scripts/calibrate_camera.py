#!/usr/bin/env python
"""Camera intrinsics (mono) or a stereo pair, from image files, live capture or the arm; writes ROS camera_info YAML.

Mono: per-view reprojection errors are printed and outlier views (> 3x the median, at least 1 px) are dropped
and the calibration repeated. Stereo: both cameras are calibrated alone, then stereoCalibrate with fixed
intrinsics gives T_right_left (points in the left camera -> right camera); left.yaml / right.yaml carry the
rectification R and P (ROS stereo convention), extrinsics.yaml the extrinsics T_right_left (parent right, child
left; translation m, quaternion x y z w).

Where it writes: with --calibration-dir DIR, the calibration folder every bench script shares (mono: DIR/wrist.yaml;
stereo: DIR/stereo/left.yaml, right.yaml, extrinsics.yaml; layout in approach/calibration.py and the README);
otherwise --out (mono: camera.yaml; stereo: left.yaml, right.yaml, extrinsics.yaml).

Examples
--------
  python scripts/calibrate_camera.py --images 'shots/*.png' --board 9x6 --square-m 0.025
  python scripts/calibrate_camera.py --left 'left*.jpg' --right 'right*.jpg' --board 9x6 --square-m 1
  python scripts/calibrate_camera.py --image-list stereo_calib.xml        # OpenCV FileStorage image list
  python scripts/calibrate_camera.py                                       # simulated eye-in-hand camera
  python scripts/calibrate_camera.py --target stereo                       # simulated stereo pair
  python scripts/calibrate_camera.py --camera 0 --frames 20 --interval-s 1.5   # live, a real camera
  python scripts/calibrate_camera.py --calibration-dir cal/ --seed 3          # simulated -> cal/wrist.yaml
  python scripts/calibrate_camera.py --robot ur --robot-ip 192.168.1.10 --robot-model ur5e --camera 0 \\
      --board-center-here --calibration-dir cal/ --dry-run                     # the wrist camera on the arm
  python scripts/calibrate_camera.py --robot ur --robot-ip 127.0.0.2 --robot-model ur5 --camera sim --seed 3 \\
      --board-center X Y Z --calibration-dir cal/ --yes      # against tests/fake_ur/server.py --host 127.0.0.2

On the arm (--robot ur, the eye-in-hand camera): the arm carries the wrist camera over the board lying flat on the
floor (--board-center X Y Z in base_link, or --board-center-here from the current TCP) through planned views, and the
intrinsics are calibrated from them. The views are planned before the intrinsics are known, through a nominal
pinhole: the camera's picture size (--width/--height, else asked of the opened camera) with a horizontal field of
view --hfov-deg (default 60 deg, a wide-ish guess for a lab's wrist camera), or --intrinsics-guess YAML (a datasheet
or an earlier calibration). calib.capture.plan_visible_views plans 3 x --views view directions tilted up to 45 deg
from the board normal (the simulated cell's intrinsics plan: tilt is what separates the focal length from the
distance), each at the nearest distance in 0.28-0.6 m whose predicted board outline lies 50 px inside the picture.
If many views lose the board (a longer lens than guessed), give a narrower --hfov-deg: the views move back. The plan
is printed (poses in mm and deg, the largest joint change of each move) and confirmed before the first move (--yes
skips the prompt; --dry-run stops after the plan), moves over --max-joint-step-deg are re-planned or skipped, and
every pose is checked against the joint limits and the workspace box. Each view (image PNG + one JSON line) is
recorded in OUT/session as it is taken (--out, default runs/camera-<date>); the result goes to DIR/wrist.yaml with
--calibration-dir, else OUT/camera.yaml.

Exit code 0 when calibrated, 2 on an operator error (one line on stderr saying what to do: no camera, a missing
image, an unwritable --out, an impossible number); an --out folder this run created is not left behind empty.
"""

from __future__ import annotations

import argparse
import datetime as dt
import glob
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from approach.calibration import CalibrationDir, save_stereo_extrinsics
from calib.board import board_to_dict, parse_board
from calib.camera import (
    CalibrationOptions,
    calibrate_camera,
    calibrate_camera_from_images,
    calibrate_stereo_from_images,
    load_camera_info,
    save_camera_info,
    save_stereo_camera_info,
)
from calib.capture import (
    ViewPlanOptions,
    board_outline,
    capture,
    limit_joint_moves,
    measure_corners,
    plan_visible_views,
    within_reach,
)
from calib.session import Session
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
    open_cli_camera,
    review_plan,
    robot_settings,
    run_operator,
)
from robots.frames import make_T
from robots.io import intrinsics_to_dict, read_filestorage

INTRINSICS_VIEWS = ViewPlanOptions(distance_m=(0.28, 0.6), max_tilt_deg=45.0)
"""The arm's views for an intrinsic calibration: tilted up to 45 deg from the board normal, 0.28-0.6 m away: the
simulated cell's intrinsics plan (calib.sim_cell.run_camera_calibration_sim), whose tilts separate the focal length
from the distance. Tuned on: the lab cell (seed 3) through the fake UR controller."""


def _parser() -> argparse.ArgumentParser:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--images", help="glob of mono calibration images")
    p.add_argument("--left", help="glob of left images (stereo; sorted names pair up with --right)")
    p.add_argument("--right", help="glob of right images (stereo)")
    p.add_argument("--image-list", type=Path, help="OpenCV FileStorage image list (alternating left/right)")
    p.add_argument("--board", default="9x6", help="board: COLSxROWS inner corners, or charuco:SXxSY (default 9x6)")
    p.add_argument("--square-m", type=float, default=0.03, help="square side in metres (default 0.03)")
    p.add_argument("--robot", choices=["sim", "ur"], default="sim",
                   help="when no images are given: the simulated cell (default) or a UR arm carrying the wrist camera "
                   "over the floor board (--robot-ip, --camera, --board-center or --board-center-here)")  # fmt: skip
    p.add_argument("--robot-ip", help="UR controller address (with --robot ur)")
    p.add_argument("--target", choices=["eye-in-hand", "stereo"], default="eye-in-hand", help="simulated camera")
    p.add_argument("--views", type=int, default=15, help="views to capture, simulated or on the arm (default 15)")
    add_board_center_arguments(p)
    p.add_argument("--hfov-deg", type=float, default=60.0,
                   help="with --robot ur: the camera's horizontal field of view, deg, for planning the views before "
                   "the intrinsics are known (default 60, a wide-ish guess; narrower moves the views back)")
    p.add_argument("--intrinsics-guess", type=Path, metavar="YAML",
                   help="with --robot ur: plan with these intrinsics (ROS camera_info YAML) instead of --hfov-deg")
    p.add_argument(
        "--nominal-cam", type=float, nargs=3, default=[0.0, -0.06, 0.035], metavar=("X", "Y", "Z"),
        help="with --robot ur: rough camera position on the flange, m, used only to aim the views (default 0 -0.06 "
        "0.035)",
    )
    p.add_argument("--frames", type=int, default=20, help="live capture: frames to take (default 20)")
    p.add_argument("--interval-s", type=float, default=1.0, help="live capture: seconds between frames")
    p.add_argument("--name", default="camera", help="camera_name in the YAML (default camera)")
    p.add_argument("--no-reject", action="store_true", help="keep every view (no outlier rejection)")
    p.add_argument("--out", type=Path, help="output directory (default runs/camera-<date>)")
    p.add_argument("--calibration-dir", type=Path, metavar="DIR",
                   help="write into the shared calibration folder instead (DIR/wrist.yaml, DIR/stereo/*.yaml); "
                   "with --robot ur the recorded views still go to --out")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="simulated cell seed")
    add_camera_arguments(p, default=None, help_extra=" (live capture; without it: images or the simulated cell)")
    add_robot_arguments(p)
    add_plan_arguments(p, dry_run_help="with --robot ur: connect, plan, print the planned poses (mm, deg) and the "
                       "largest joint change of each move (deg), and exit without moving (the camera is opened only "
                       "to learn its picture size, when neither --intrinsics-guess nor --width/--height give it)")
    return p


def _read(paths: list[str]) -> list[np.ndarray]:
    imgs = []
    for p in paths:
        im = cv2.imread(p)
        if im is None:
            raise ValueError(f"cannot read image {p}")
        imgs.append(im)
    return imgs


def _print_mono(cal, names: list[str]) -> None:
    K = cal.intrinsics.K
    print(
        f"RMS {cal.rms:.4f} px over {len(cal.used)} views; fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} "
        f"cx {K[0, 2]:.2f} cy {K[1, 2]:.2f} px; dist {np.round(cal.intrinsics.dist, 5).tolist()}"
    )
    for i, e in enumerate(cal.per_view_rms):
        flag = "  REJECTED (outlier)" if i in cal.rejected else ""
        print(f"  {names[i] if i < len(names) else i}: {e:.3f} px{flag}")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return run_operator(lambda: _main(args))


class _Dest:
    """Where the files go: the calibration folder's layout, or --out's flat names."""

    def __init__(self, out: Path, cal_dir: Path | None) -> None:
        self.cal = CalibrationDir(cal_dir) if cal_dir is not None else None
        self.root = cal_dir if cal_dir is not None else out

    @property
    def mono(self) -> Path:
        return self.cal.wrist if self.cal is not None else self.root / "camera.yaml"

    @property
    def stereo(self) -> Path:
        return self.cal.stereo if self.cal is not None else self.root


def _write_stereo(dest: _Dest, st, name: str) -> None:
    pl, pr = save_stereo_camera_info(dest.stereo, st, name)
    y = save_stereo_extrinsics(dest.stereo / "extrinsics.yaml", st, rms_px=st.rms)
    print(f"wrote {pl}, {pr}, {y}")


def _main(args: argparse.Namespace) -> int:
    opts = CalibrationOptions(reject_outliers=not args.no_reject)
    for flag, v in (("--views", args.views), ("--frames", args.frames)):
        if v < 1:
            raise OperatorError(f"{flag} {v}: need at least 1")
    if args.robot == "ur":
        return _ur(args, opts)
    if args.out is not None and args.calibration_dir is not None:
        raise OperatorError("give --out or --calibration-dir, not both")
    out = args.calibration_dir or args.out or Path("runs") / f"camera-{dt.datetime.now():%Y%m%d-%H%M%S}"
    dest = _Dest(out, args.calibration_dir)
    if not (np.isfinite(args.interval_s) and args.interval_s >= 0):
        raise OperatorError(f"--interval-s {args.interval_s}: need a number of seconds >= 0")
    folder = OutputFolder(out)
    folder.check_writable()
    with folder:
        board = parse_board(args.board, args.square_m)
        left_paths = right_paths = None
        if args.image_list:
            names = read_filestorage(args.image_list).get("imagelist")
            if not isinstance(names, list) or len(names) < 2:
                raise ValueError(f"{args.image_list}: no 'imagelist' sequence of file names")
            base = args.image_list.parent
            left_paths = [str(base / n) for n in names[0::2]]
            right_paths = [str(base / n) for n in names[1::2]]
        elif args.left or args.right:
            if not (args.left and args.right):
                raise ValueError("stereo needs both --left and --right")
            left_paths, right_paths = sorted(glob.glob(args.left)), sorted(glob.glob(args.right))
        if left_paths is not None:
            res, idx = calibrate_stereo_from_images(_read(left_paths), _read(right_paths), board, opts)
            st = res.stereo
            print(f"stereo: {len(res.used)} pairs, RMS {st.rms:.4f} px, baseline {st.baseline:.5f} (board units)")
            t = st.T_right_left[:3, 3]
            print(f"  T_right_left translation {np.round(t, 5).tolist()}")
            _write_stereo(dest, st, args.name)
            return 0
        if args.images:
            paths = sorted(glob.glob(args.images))
            if not paths:
                raise ValueError(f"no image matches {args.images!r}")
            cal, idx = calibrate_camera_from_images(_read(paths), board, opts)
            _print_mono(cal, [Path(paths[i]).name for i in idx])
            print(f"wrote {save_camera_info(dest.mono, cal.intrinsics, args.name)}")
            return 0
        if args.camera is not None:
            cam = open_cli_camera(args, None)  # no robot here: "sim" is refused with a message
            imgs = []
            for _ in range(args.frames):
                imgs.append(cam.grab().image)
                time.sleep(args.interval_s)
            cal, idx = calibrate_camera_from_images(imgs, board, opts)
            _print_mono(cal, [f"frame {i}" for i in idx])
            print(f"wrote {save_camera_info(dest.mono, cal.intrinsics, args.name)}")
            return 0

        from calib.sim_cell import run_camera_calibration_sim, run_stereo_calibration_sim  # the simulated cell
        from robots.sim.cell import make_lab_cell

        cell = make_lab_cell(seed=args.seed)
        rng = np.random.default_rng(args.seed + 3)
        if args.target == "stereo":
            sr = run_stereo_calibration_sim(cell, args.views, rng, calibrate_intrinsics=True)
            st = sr.stereo
            print(f"simulated stereo pair: {sr.n_views} views of a board carried by the gripper, RMS {st.rms:.4f} px")
            print(
                f"  baseline {st.baseline * 1000:.3f} mm; error vs truth {sr.baseline_error_mm:.3f} mm, "
                f"{sr.rotation_error_deg:.4f} deg"
            )
            _write_stereo(dest, st, "stereo")
            return 0
        run = run_camera_calibration_sim(cell, args.views, rng)
        _print_mono(run.calibration, [f"view {i}" for i in range(run.n_views)])
        print(
            f"error vs simulator truth: focal {run.focal_error_pct:.3f} %, principal point "
            f"{run.principal_point_error_px:.3f} px"
        )
        print(f"wrote {save_camera_info(dest.mono, run.calibration.intrinsics, 'eye_in_hand')}")
        return 0


def _planning_intrinsics(args, size: tuple[int, int] | None) -> CameraIntrinsics:
    """What the views are planned with: --intrinsics-guess, else a pinhole of --hfov-deg over ``size`` (w, h) px,
    principal point at the picture centre, no distortion: f = (w / 2) / tan(hfov / 2)."""
    if args.intrinsics_guess is not None:
        return load_camera_info(args.intrinsics_guess)
    if size is None:
        raise ValueError("size: the picture's (width, height) px are needed without --intrinsics-guess")
    w, h = size
    f = 0.5 * w / np.tan(0.5 * np.radians(args.hfov_deg))
    return CameraIntrinsics(np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]]), w, h)


def _ur(args, opts: CalibrationOptions) -> int:
    """The wrist camera on the real arm: plan views of the floor board from where the arm stands, show the plan,
    confirm, then record every view as it is taken and calibrate from them."""
    settings = robot_settings(args)
    out = args.out or Path("runs") / f"camera-{dt.datetime.now():%Y%m%d-%H%M%S}"
    wrist = CalibrationDir(args.calibration_dir).wrist if args.calibration_dir is not None else out / "camera.yaml"
    folder = OutputFolder(out)
    folder.check_writable()
    if args.calibration_dir is not None:
        OutputFolder(args.calibration_dir, "--calibration-dir").check_writable()
    if args.board_center is None and not args.board_center_here:
        raise OperatorError("--robot ur needs --board-center X Y Z (base_link, m) or --board-center-here")
    if not (np.isfinite(args.hfov_deg) and 10.0 <= args.hfov_deg <= 170.0):
        raise OperatorError(f"--hfov-deg {args.hfov_deg}: give the camera's horizontal field of view, 10..170 deg")
    board = parse_board(args.board, args.square_m)
    guess = _planning_intrinsics(args, None) if args.intrinsics_guess is not None else None
    if guess is None and (args.width is None) != (args.height is None):
        raise OperatorError("give both --width and --height (or neither: the camera is asked for its picture size)")
    arm = connect_ur(args.robot_ip, settings)
    camera = None
    try:
        q0 = arm.joint_positions()
        if args.board_center_here:
            center = board_center_from_tcp(arm.model.fk(q0, arm.tool_frame), args.board_standoff_m)
            print(f"board centre from the {arm.tool_frame}: {np.round(1e3 * center, 1).tolist()} mm in base_link")
        else:
            center = np.asarray(args.board_center, dtype=np.float64)
        if guess is None:
            if args.width is not None and args.dry_run:
                size = (args.width, args.height)
            else:  # the picture size is the camera's: open it now (it reports it; a real camera's K is nominal)
                camera = open_cli_camera(args, None, _sim_camera(args, arm))
                size = camera.intrinsics.size
            guess = _planning_intrinsics(args, size)
        K = guess.K
        print(f"planning with a nominal pinhole: {guess.width}x{guess.height} px, f {K[0, 0]:.1f} px "
              f"({np.degrees(2 * np.arctan(0.5 * guess.width / K[0, 0])):.1f} deg across), principal point "
              f"{K[0, 2]:.1f} {K[1, 2]:.1f} px")  # fmt: skip
        T_base_board = make_T(np.diag([1.0, -1.0, -1.0]), center)  # board flat, face up
        c = board.object_points().mean(axis=0)
        step = np.radians(args.max_joint_step_deg)
        plan = plan_visible_views(
            arm.model, q0, T_base_board, board_outline(board) - [c[0], c[1], 0.0], guess,
            make_T(np.eye(3), args.nominal_cam), 3 * args.views, np.random.default_rng(args.seed),
            ViewPlanOptions(**{**vars(INTRINSICS_VIEWS), "max_joint_step_rad": step}),
            check=within_reach(arm.model, arm.limits, arm.workspace, arm.tool_frame),
        )  # fmt: skip
        print(f"{plan.directions} view directions: {len(plan.targets)} planned; dropped {len(plan.not_in_image)} (the "
              f"board would not fit in the picture), {len(plan.unreachable)} (out of reach), {len(plan.over_cap)} "
              f"(over --max-joint-step-deg from every other view)")  # fmt: skip
        notes: dict[int, str] = {}
        todo = limit_joint_moves(list(plan.targets), q0, arm.limits, max_joint_step_rad=step, why=notes.__setitem__)
        min_views = max(3, opts.min_views)
        if not review_plan(arm.model, q0, todo, frame=arm.tool_frame, notes=notes, dry_run=args.dry_run, yes=args.yes,
                           question="move the arm through up to {n} views?", min_poses=min_views,
                           too_few=f"{{n}} planned views are reachable within the caps; an intrinsic calibration needs "
                           f"at least {min_views}: {_too_few_hint(plan)}"):  # fmt: skip
            return 0
        if camera is None:
            camera = open_cli_camera(args, None, _sim_camera(args, arm))
        if camera.intrinsics.size != guess.size:
            raise OperatorError(f"the camera gives {camera.intrinsics.width}x{camera.intrinsics.height} pictures; the "
                                f"plan is for {guess.width}x{guess.height}: fix --intrinsics-guess or --width/--height")
        with folder:
            session = Session.create(out / "session", "camera", {
                "robot": "ur", "robot_ip": args.robot_ip, "robot_model": settings.robot_model,
                "camera": str(args.camera), "board": board_to_dict(board), "planning_intrinsics":
                intrinsics_to_dict(guess), "plan_seed": args.seed, "setup": "eye-in-hand", "views": args.views,
            })  # fmt: skip
            stats = capture(
                ScaledDriver(arm, settings.speed_scale, settings.accel_scale), {"camera": camera},
                measure_corners(board), todo, session, n_wanted=args.views, settle_s=settings.settle_s, progress=True,
            )  # fmt: skip
            print(f"recorded {len(session)} views in {session.directory}: {stats.recorded} with the board; "
                  f"unreachable {len(stats.unreachable)}, board not found {len(stats.not_detected)}")  # fmt: skip
            if stats.recorded < min_views:
                raise OperatorError(f"the board was found in {stats.recorded} views; an intrinsic calibration needs at "
                                    f"least {min_views}: check --board-center and --hfov-deg (narrower moves the views "
                                    f"back), then run again")  # fmt: skip
            P = board.object_points()
            cal = calibrate_camera([s["corners"] for s in stats.samples], [P[s["ids"]] for s in stats.samples],
                                   guess.size, opts)  # fmt: skip
            _print_mono(cal, [f"view {s['plan_index']}" for s in stats.samples])
            wrist.parent.mkdir(parents=True, exist_ok=True)
            print(f"wrote {save_camera_info(wrist, cal.intrinsics, args.name)}")
    finally:
        if camera is not None and hasattr(camera, "close"):
            camera.close()
        arm.close()
    return 0


def _too_few_hint(plan) -> str:
    """What to change when too few views were planned, from why the view directions were dropped."""
    if len(plan.not_in_image) > plan.directions // 2:
        lo, hi = INTRINSICS_VIEWS.distance_m
        return (f"the board would not fit in the picture at {lo}-{hi} m in {len(plan.not_in_image)} of "
                f"{plan.directions} directions: check --hfov-deg (wider if the lens is wider) or --intrinsics-guess, "
                f"and --board / --square-m")  # fmt: skip
    return "move the arm over the board, check --board-center, or raise --max-joint-step-deg"


def _sim_camera(args, driver):
    """The ``sim`` camera: the simulated cell of --seed rendered from the pose ``driver`` reports (harness)."""

    def make(**kw):
        from robots.sim.driven_camera import DrivenSimCamera  # the simulator, for --camera sim only

        return DrivenSimCamera(driver, seed=args.seed, **kw)

    return make


if __name__ == "__main__":
    sys.exit(main())
