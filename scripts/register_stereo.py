#!/usr/bin/env python
"""Stereo-to-base registration at the bench: find T_base_link_stereo (the fixed stereo pair's left camera).

Route "paper" (default): the board lying in the cell is seen at once by the eye-in-hand camera and the stereo
pair from several robot poses; each gives T_base_stereo = T_base_flange T_flange_cam T_cam_board inv(T_stereo_board)
and the estimates are averaged on SE(3), with their spread printed. Every sample (three images + one JSON
line) is appended to the session directory as it is taken; --solve-only DIR re-solves a recorded session.
Route "axzb": the board is carried by the gripper in front of the stereo pair (AX = ZB, OpenCV's
calibrateRobotWorldHandEye); on the simulated cell this runs with the stereo calibration views. On the real arm
(--robot ur --route axzb) it is the eye-to-hand run of scripts/calibrate_eye_to_hand.py on the pair's left camera:
the board on the flange (--board-offset-m), poses planned around --stereo-guess/--stereo-aim or --stereo-guess-here
(jog the arm to hold the board towards the pair first), --views samples (default 15), T_base_stereo and the board's
mounting solved together, a scattered result refused; needs only --stereo. It writes registration.yaml (with
T_flange_board) and registration_residuals.png.

Inputs: --handeye handeye.yaml (from scripts/calibrate_handeye.py) and --stereo DIR with left.yaml/right.yaml
(from scripts/calibrate_camera.py --stereo). On the simulated cell, missing inputs are produced first (a
20-pose hand-eye calibration and a stereo calibration with a carried board). Output: registration.yaml
(translation m, quaternion x y z w, spread, predicted 1 sigma per axis). A result whose samples scatter beyond
5 mm / 0.5 deg RMS, or whose predicted 1 sigma (the samples' scatter over their number, Student-t widened, plus the
hand-eye result's own sigma from handeye.yaml, on the worst axis) exceeds --max-sigma-mm / --max-sigma-deg (default
2 mm / 0.2 deg; route axzb: the eye-to-hand result's), is refused (exit code 2, nothing written).

With --calibration-dir DIR (the calibration folder every bench script shares; layout in approach/calibration.py and
the README) the inputs default to DIR/wrist.yaml, DIR/stereo/ and DIR/handeye.yaml, and registration.yaml is also
written to DIR/registration.yaml. Cameras: --camera SPEC for the eye-in-hand camera and --stereo-left/--stereo-right,
--stereo-side-by-side or --stereo-camera for the pair (device index, path or URL, module:Class); sim renders the
simulated cell (--seed) from the pose the robot reports (with --camera sim and no stereo flag, the pair is the
cell's too), so --robot ur runs against the fake controller of tests/fake_ur.

Examples
--------
  python scripts/register_stereo.py                       # simulated cell -> runs/registration-<date>/
  python scripts/register_stereo.py --route axzb
  python scripts/register_stereo.py --solve-only runs/registration-20261213-150000
  python scripts/register_stereo.py --robot ur --robot-ip 192.168.1.10 --camera 0 --intrinsics cam.yaml \\
      --stereo-left 1 --stereo-right 2 --stereo stereo/ --handeye handeye.yaml --board-center 0.45 0.45 0 --dry-run
  python scripts/register_stereo.py --robot ur --robot-ip 127.0.0.2 --robot-model ur5 --camera sim --seed 3 \
      --calibration-dir cal/ --board-center 0.45 0.45 0 --yes      # against tests/fake_ur/server.py

On the real arm (--robot ur, either route) the plan is printed first and must be confirmed at the terminal before the
first move (--yes skips the prompt; --dry-run stops after the plan); see scripts/calibrate_handeye.py. Exit code 0
when registered, 2 on an operator error (one line on stderr saying what to do; nothing is left in --out).
"""

from __future__ import annotations

import argparse
import datetime as dt
import shutil
import sys
from pathlib import Path

import numpy as np

from approach.calibration import CalibrationDir
from calib.board import board_to_dict, parse_board
from calib.camera import load_camera_info, load_stereo_camera_info, save_stereo_camera_info
from calib.capture import (
    capture,
    measure_registration,
    plan_joint_targets,
    plan_short_moves,
    plan_view_poses,
    within_reach,
)
from calib.handeye import Covariance
from calib.outputs import write_registration_outputs
from calib.registration import RegistrationOptions
from calib.session import Session, solve_registration_session
from robots.cli import (
    OperatorError,
    OperatorParser,
    OutputFolder,
    ScaledDriver,
    add_board_center_arguments,
    add_camera_arguments,
    add_plan_arguments,
    add_robot_arguments,
    add_stereo_camera_arguments,
    board_center_from_tcp,
    connect_ur,
    open_cli_camera,
    open_cli_stereo,
    review_plan,
    robot_settings,
    run_operator,
)
from robots.frames import inv_T, look_at, make_T, pose_error, translation_quat_xyzw
from robots.io import intrinsics_to_dict, load_pose_yaml, save_pose_yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the eye-to-hand run of the sibling script
from calibrate_eye_to_hand import (  # noqa: E402
    NOMINAL_AIM,
    NOMINAL_EYE,
    LeftCamera,
    add_sigma_arguments,
    camera_from_here,
    nominal_T_flange_board,
    plan_targets,
    record_eye_to_hand,
    sigma_limits,
    solve_and_write,
)


def _parser() -> argparse.ArgumentParser:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", choices=["sim", "ur"], default="sim", help="simulated cell (default) or a UR arm")
    p.add_argument("--robot-ip", help="UR controller address (with --robot ur)")
    p.add_argument("--intrinsics", type=Path, help="eye-in-hand camera_info YAML (with --robot ur)")
    p.add_argument("--calibration-dir", type=Path, metavar="DIR",
                   help="the shared calibration folder: reads wrist.yaml, stereo/, handeye.yaml; writes "
                   "registration.yaml")  # fmt: skip
    p.add_argument("--board", default="9x6", help="board: COLSxROWS inner corners (default 9x6)")
    p.add_argument("--square-m", type=float, default=0.03, help="board square side, m (default 0.03)")
    add_board_center_arguments(p)
    p.add_argument("--handeye", type=Path, help="handeye.yaml (T_tool0_camera)")
    p.add_argument("--stereo", type=Path, help="directory with the stereo pair's left.yaml and right.yaml")
    p.add_argument("--route", choices=["paper", "axzb"], default="paper", help="registration route (default paper)")
    add_sigma_arguments(p)
    p.add_argument("--views", type=int, default=None,
                   help="robot poses to observe the board from (default 6; route axzb on the real arm: 15)")
    g = p.add_argument_group("route axzb on the real arm (the board on the flange, seen by the stereo pair's left "
                             "camera; as scripts/calibrate_eye_to_hand.py)")  # fmt: skip
    g.add_argument("--stereo-guess", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="rough position of the left stereo camera in base_link, m, for planning (default with "
                   "--camera sim: the cell's nominal)")  # fmt: skip
    g.add_argument("--stereo-aim", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help=f"a point on its optical axis in base_link, m (default {' '.join(map(str, NOMINAL_AIM))})")
    g.add_argument("--stereo-guess-here", action="store_true",
                   help="take the rough pose from the arm as it stands, holding the board facing the left camera, "
                   "centred, --stereo-standoff-m away")  # fmt: skip
    g.add_argument("--stereo-standoff-m", type=float, default=0.7, help="with --stereo-guess-here, m (default 0.7)")
    g.add_argument("--board-offset-m", type=float, default=0.01,
                   help="the board's face in front of the flange face along its z, m, for planning (default 0.01)")
    p.add_argument("--out", type=Path, help="output directory (default runs/registration-<date>)")
    p.add_argument("--solve-only", type=Path, metavar="DIR", help="re-solve the session recorded in DIR")
    p.add_argument("--seed", type=int, default=0, help="simulated cell seed (default 0)")
    p.add_argument("--water", default="air", help="simulated water preset (default air)")
    add_camera_arguments(p, help_extra=" (with --robot ur)")
    add_stereo_camera_arguments(p, aliases=("--left-camera", "--right-camera"))
    add_robot_arguments(p)
    add_plan_arguments(p)
    return p


def _inputs(args) -> None:
    """Fill --intrinsics, --stereo, --handeye from --calibration-dir where they are not given."""
    if args.calibration_dir is None:
        return
    d = CalibrationDir(args.calibration_dir)
    if args.intrinsics is None and d.wrist.is_file():
        args.intrinsics = d.wrist
    if args.stereo is None and d.has_stereo():
        args.stereo = d.stereo
    if args.handeye is None and d.handeye.is_file():
        args.handeye = d.handeye


def _publish(args, files) -> None:
    """Copy registration.yaml into --calibration-dir."""
    if args.calibration_dir is None:
        return
    dest = CalibrationDir(args.calibration_dir).registration
    if dest.resolve() != Path(files["yaml"]).resolve():
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(files["yaml"], dest)
        print(f"wrote {dest}")


def _options(args) -> RegistrationOptions:
    """The registration's refusal: the default spread limits, --max-sigma-mm / --max-sigma-deg."""
    return RegistrationOptions(sigma=sigma_limits(args))


def _handeye_covariance(doc) -> Covariance | None:
    """``T_flange_cam``'s covariance from a handeye.yaml (its per-axis ``sigma_trans_mm``, ``sigma_rot_deg``: the
    file keeps no correlations, so diagonal), or from a session's metadata; None when it has none."""
    if doc.get("sigma_trans_mm") is None or doc.get("sigma_rot_deg") is None:
        return None
    s = np.concatenate([np.radians(np.asarray(doc["sigma_rot_deg"], dtype=float)),
                        1e-3 * np.asarray(doc["sigma_trans_mm"], dtype=float)])  # fmt: skip
    if s.shape != (6,) or not np.all(np.isfinite(s)):
        return None
    return Covariance(np.diag(s**2))


def _report(res, truth=None) -> None:
    t, q = translation_quat_xyzw(res.T_base_stereo)
    print("\nT_base_link_stereo:")
    print(f"  translation (m)       {t[0]:+.5f} {t[1]:+.5f} {t[2]:+.5f}")
    print(f"  quaternion (x y z w)  {q[0]:+.6f} {q[1]:+.6f} {q[2]:+.6f} {q[3]:+.6f}")
    if hasattr(res, "std_mm"):
        s = res.std_mm
        print(
            f"  spread over {len(res.used)} samples: std {s[0]:.3f} / {s[1]:.3f} / {s[2]:.3f} mm, {res.std_deg:.4f} deg"
        )
        print(f"  rejected samples      {list(res.rejected) or 'none'}")
        if res.covariance is not None:
            print(f"  predicted             {res.covariance.format()}")
    else:
        print(f"  residuals (median)    {np.median(res.residual_mm):.3f} mm, {np.median(res.residual_deg):.4f} deg")
        if res.covariance is not None:
            print(f"  predicted             {res.covariance.format()}")
        if res.noise is not None:
            print(f"  {res.noise.format()}")
    if truth is not None:
        e_t, e_r = pose_error(res.T_base_stereo, truth)
        print(f"  error vs simulator truth: {e_t * 1000:.3f} mm, {np.degrees(e_r):.4f} deg")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return run_operator(lambda: _main(args))


def _main(args) -> int:
    _inputs(args)
    if args.solve_only:
        d = args.solve_only if (args.solve_only / "session.json").is_file() else args.solve_only / "session"
        session = Session.open(d, "registration")
        res = solve_registration_session(session, _options(args),
                                         hand_eye_covariance=_handeye_covariance(session.meta))  # fmt: skip
        out = args.out or args.solve_only
        OutputFolder(out).check_writable()
        files = write_registration_outputs(res, out, {"session": str(session.directory)})
        _report(res)
        print(f"\nwrote {files['yaml']}")
        _publish(args, files)
        return 0

    out = args.out or Path("runs") / f"registration-{dt.datetime.now():%Y%m%d-%H%M%S}"
    if args.robot == "ur":
        return _ur(args, out)
    folder = OutputFolder(out)
    folder.check_writable()
    with folder:
        return _sim(args, out)


def _sim(args, out: Path) -> int:
    """The simulated cell: missing inputs (stereo calibration, hand-eye) are produced first."""
    from calib.sim_cell import run_handeye_sim, run_registration_sim, run_stereo_calibration_sim
    from robots.sim.cell import make_lab_cell

    cell = make_lab_cell(seed=args.seed, water=args.water)
    rng = np.random.default_rng(args.seed + 7)
    # The estimates a lab has (--intrinsics, --stereo, --handeye, or the calibration folder's), never the renderer's.
    if args.intrinsics:
        intr = load_camera_info(args.intrinsics)
        print(f"eye-in-hand board poses measured with the intrinsics of {args.intrinsics}")
    else:
        intr = None
        print("no --intrinsics: the eye-in-hand board poses use the simulated camera's true intrinsics (give "
              "--intrinsics or --calibration-dir for estimated ones)")  # fmt: skip
    if args.stereo:
        stereo = load_stereo_camera_info(args.stereo)
        axzb = None
    else:
        print("no --stereo given: calibrating the simulated stereo pair (intrinsics too) with a board carried by the "
              "gripper ...")  # fmt: skip
        sr = run_stereo_calibration_sim(cell, 12, rng, calibrate_intrinsics=True)
        stereo, axzb = sr.stereo, sr.axzb
        save_stereo_camera_info(out / "stereo", stereo)
        print(
            f"  {sr.n_views} views, RMS {stereo.rms:.3f} px, baseline {stereo.baseline * 1000:.2f} mm "
            f"(error vs truth {sr.baseline_error_mm:.3f} mm, {sr.rotation_error_deg:.4f} deg); "
            f"wrote {out / 'stereo'}"
        )
    if args.route == "axzb":
        if axzb is None:  # the board carried in front of the pair, measured through the given calibration
            axzb = run_stereo_calibration_sim(cell, 12, rng, stereo=stereo).axzb
        y = save_pose_yaml(
            out / "registration.yaml",
            axzb.T_base_stereo,
            "base_link",
            "stereo",
            method=f"AX=ZB ({axzb.method}), board carried by the gripper",
        )
        _report(axzb, cell.truth.T_base_stereo)
        print(f"\nwrote {y}")
        _publish(args, {"yaml": y})
        return 0
    if args.handeye:
        doc = load_pose_yaml(args.handeye)
        T_flange_cam, he_cov = doc.T, _handeye_covariance(doc)
    else:
        print("no --handeye given: running a 20-pose hand-eye calibration on the simulated cell first ...")
        he = run_handeye_sim(cell, 20, rng=rng, out_dir=out / "handeye", intrinsics=intr)
        T_flange_cam, he_cov = he.result.T_flange_cam, he.result.covariance
        print(f"  hand-eye error vs truth {he.error_mm:.3f} mm, {he.error_deg:.4f} deg; wrote {he.files['yaml']}")
    run = run_registration_sim(cell, T_flange_cam, stereo, args.views or 6, rng, out, intrinsics=intr,
                               options=_options(args), hand_eye_covariance=he_cov)  # fmt: skip
    _report(run.result, cell.truth.T_base_stereo)
    print(f"\nwrote {run.files['yaml']} (session in {out / 'session'})")
    _publish(args, run.files)
    return 0


NOMINAL_T_FLANGE_CAM = make_T(np.eye(3), [0.0, -0.06, 0.035])
"""The planning's eye-in-hand mounting (4, 4): a camera ~6 cm off the flange axis, 3.5 cm forward (the lab cell's
nominal one); the views' margin absorbs a few cm of difference."""


def plan_registration_views(arm, q0, board_center, n: int, seed: int, max_joint_step_rad: float, *, why=None):
    """Joint targets (plan index, q (6,) rad or None) for the paper route: ``3 n`` eye-in-hand views of the flat,
    face-up board centred at ``board_center`` (3,) m (base_link) from 0.3-0.4 m (:func:`calib.capture.plan_view_poses`),
    IK-ed from ``q0`` (6,) rad in its arm configuration, within the driver's joint limits and workspace, and
    visited in short moves (:func:`calib.capture.plan_short_moves`: the plan's first ``n`` reachable views first,
    every move under ``max_joint_step_rad``, no joint more than a revolution from ``q0``). ``arm``: a driver with
    ``model``, ``limits``, ``workspace`` and ``tool_frame``; ``why(plan index, reason)`` hears the dropped ones."""
    T_base_board = make_T(np.diag([1.0, -1.0, -1.0]), np.asarray(board_center, dtype=np.float64))
    T_cam = plan_view_poses(T_base_board, np.zeros(3), 3 * n, np.random.default_rng(seed), distance_m=(0.3, 0.4))
    ok = within_reach(arm.model, arm.limits, arm.workspace, arm.tool_frame)
    ik = plan_joint_targets(arm.model, T_cam @ inv_T(NOMINAL_T_FLANGE_CAM), q0, check=ok, chain_seeds=False)
    return plan_short_moves(ik, q0, arm.limits, max_joint_step_rad=max_joint_step_rad, lead=n, why=why)


def _ur(args, out: Path) -> int:
    """The real arm, route paper: plan from where the arm stands, show the plan, confirm, record, solve."""
    if args.route == "axzb":
        return _ur_axzb(args, out)
    settings = robot_settings(args)
    folder = OutputFolder(out)
    folder.check_writable()
    need = {"--intrinsics": args.intrinsics, "--stereo": args.stereo, "--handeye": args.handeye}
    missing = [k for k, v in need.items() if v is None]
    if args.board_center is None and not args.board_center_here:
        missing.append("--board-center (or --board-center-here)")
    if missing:
        raise OperatorError(f"--robot ur needs {' '.join(missing)}")

    board = parse_board(args.board, args.square_m)
    intr = load_camera_info(args.intrinsics)
    stereo = load_stereo_camera_info(args.stereo)
    he_doc = load_pose_yaml(args.handeye)
    T_flange_cam, he_cov = he_doc.T, _handeye_covariance(he_doc)
    arm = connect_ur(args.robot_ip, settings)
    try:
        q0 = arm.joint_positions()
        if args.board_center_here:
            center = board_center_from_tcp(arm.model.fk(q0, arm.tool_frame), args.board_standoff_m)
            print(f"board centre from the {arm.tool_frame}: {np.round(1e3 * center, 1).tolist()} mm in base_link")
        else:
            center = np.asarray(args.board_center, dtype=np.float64)
        notes: dict[int, str] = {}
        cap = np.radians(args.max_joint_step_deg)
        targets = plan_registration_views(arm, q0, center, args.views or 6, args.seed, cap, why=notes.__setitem__)
        if not review_plan(arm.model, q0, targets, frame=arm.tool_frame, notes=notes, dry_run=args.dry_run,
                           yes=args.yes, question="move the arm through up to {n} poses?",
                           too_few="no planned pose is reachable within the caps; move the arm closer to the board or "
                           "raise --max-joint-step-deg"):  # fmt: skip
            return 0
        eih = open_cli_camera(args, intr, _sim_camera(args, arm))
        if args.camera == "sim" and not any((args.stereo_left, args.stereo_side_by_side, args.stereo_camera)):
            args.stereo_camera = "sim"  # the simulated cell's pair beside its eye-in-hand camera
        pair = open_cli_stereo(args, stereo.left, stereo.right, _sim_stereo(args, arm))
        with folder:
            session = Session.create(out / "session", "registration", {
                "robot": "ur", "robot_model": settings.robot_model, "board": board_to_dict(board),
                "intrinsics": intrinsics_to_dict(intr), "T_flange_cam": T_flange_cam,
                "T_right_left": stereo.T_right_left,
                **{k: he_doc[k] for k in ("sigma_trans_mm", "sigma_rot_deg") if he_doc.get(k) is not None},
            })  # fmt: skip
            capture(
                ScaledDriver(arm, settings.speed_scale, settings.accel_scale),
                {"eye_in_hand": eih},
                measure_registration(board, intr, stereo),
                targets,
                session,
                stereo=pair,
                n_wanted=args.views or 6,
                settle_s=settings.settle_s,
                progress=True,
            )
    finally:
        arm.close()
    res = solve_registration_session(session, _options(args), hand_eye_covariance=he_cov)
    files = write_registration_outputs(res, out, {"robot": "ur"})
    _report(res)
    print(f"\nwrote {files['yaml']}")
    _publish(args, files)
    return 0


def _ur_axzb(args, out: Path) -> int:
    """The real arm, route axzb: the board on the flange carried in front of the pair; eye-to-hand on its left camera
    (``T_base_cam`` = ``T_base_stereo``), written as registration.yaml."""
    settings = robot_settings(args)
    folder = OutputFolder(out)
    folder.check_writable()
    if args.stereo is None:
        raise OperatorError("--robot ur --route axzb needs --stereo (the pair's left.yaml and right.yaml) or "
                            "--calibration-dir holding stereo/")  # fmt: skip
    stereo = load_stereo_camera_info(args.stereo)
    board = parse_board(args.board, args.square_m)
    T_fb = nominal_T_flange_board(board, args.board_offset_m)
    n_views = args.views or 15  # AX = ZB wants more views than the paper route's 6
    sim = args.camera == "sim" or "sim" in (args.stereo_left, args.stereo_camera)
    arm = connect_ur(args.robot_ip, settings)
    try:
        if args.stereo_guess_here:
            T_guess = camera_from_here(arm.flange_pose(), T_fb, board, args.stereo_standoff_m)
        elif args.stereo_guess is not None:
            T_guess = look_at(args.stereo_guess, args.stereo_aim if args.stereo_aim is not None else NOMINAL_AIM)
        elif sim:
            T_guess = look_at(NOMINAL_EYE, NOMINAL_AIM)
        else:
            raise OperatorError("--route axzb plans around the pair's rough pose: give --stereo-guess X Y Z "
                                "(base_link, m) with --stereo-aim X Y Z, or --stereo-guess-here")  # fmt: skip
        q0, todo, notes = plan_targets(arm, T_guess, T_fb, board, 3 * n_views, args.seed, (0.6, 0.85),
                                       args.max_joint_step_deg)  # fmt: skip
        if not review_plan(arm.model, q0, todo, frame=arm.tool_frame, notes=notes, dry_run=args.dry_run, yes=args.yes,
                           question="carry the board through up to {n} poses?", min_poses=3,
                           too_few="only {n} planned poses are reachable within the caps; jog the arm to hold the "
                           "board towards the pair first, check --stereo-guess, or raise "
                           "--max-joint-step-deg"):  # fmt: skip
            return 0
        if args.camera == "sim" and not any((args.stereo_left, args.stereo_side_by_side, args.stereo_camera)):
            args.stereo_camera = "sim"  # the simulated cell's pair
        camera = LeftCamera(open_cli_stereo(args, stereo.left, stereo.right, _sim_stereo(args, arm, T_fb)))
        with folder:
            session = Session.create(out / "session", "eye_to_hand", {
                "robot": "ur", "robot_model": settings.robot_model, "camera": "sim" if sim else "stereo left",
                "board": board_to_dict(board), "intrinsics": intrinsics_to_dict(stereo.left), "setup": "eye-to-hand",
                "route": "axzb", "cell_seed": args.seed, "water": args.water, "T_flange_board_nominal": T_fb,
            })  # fmt: skip
            record_eye_to_hand(ScaledDriver(arm, settings.speed_scale, settings.accel_scale), camera, board,
                               stereo.left, todo, session, n_views, settings.settle_s)  # fmt: skip
            camera.close()
            truth = None
            if sim:
                from robots.sim.cell import make_lab_cell  # the simulator's truth, for the error only

                truth = make_lab_cell(args.seed, args.water).truth.T_base_stereo
            publish = CalibrationDir(args.calibration_dir).registration if args.calibration_dir else None
            solve_and_write(session, out, child="stereo", name="registration", truth=truth, publish=publish,
                            extra={"route": "axzb: the board on the flange seen by the left camera (eye-to-hand)"},
                            sigma=sigma_limits(args))  # fmt: skip
    finally:
        arm.close()
    return 0


def _sim_camera(args, driver):
    """``--camera sim``: the simulated cell of --seed seen from the pose ``driver`` reports (harness)."""

    def make(**kw):
        from robots.sim.driven_camera import DrivenSimCamera  # the simulator, for sim cameras only

        return DrivenSimCamera(driver, seed=args.seed, water=args.water, **kw)

    return make


def _sim_stereo(args, driver, T_flange_board=None):
    """``--stereo-camera sim``: the simulated cell's fixed stereo pair (harness); with ``T_flange_board`` it sees the
    cell's board where the reported flange carries it."""

    def make(**kw):
        from robots.sim.driven_camera import DrivenSimStereoCamera  # the simulator, for sim cameras only

        return DrivenSimStereoCamera(driver, seed=args.seed, water=args.water, T_flange_board=T_flange_board, **kw)

    return make


if __name__ == "__main__":
    sys.exit(main())
