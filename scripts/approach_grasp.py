#!/usr/bin/env python
"""One approach-and-grasp run: stereo detection -> viewpoint -> eye-in-hand confirmation -> grasp -> lift.

On the simulated lab cell by default (it is calibrated first with the calib package unless calibration files
are given); on a UR arm with ``--robot ur --robot-ip ...`` and real cameras (calibration files required).

Examples::

    python scripts/approach_grasp.py                       # simulated cell, estimated calibration
    python scripts/approach_grasp.py --perception truth    # debugging: perception from the simulator's truth
    python scripts/approach_grasp.py --handeye out/handeye.yaml --registration out/registration.yaml \\
        --wrist-camera-info out/wrist.yaml --stereo-dir out/stereo
    python scripts/approach_grasp.py --robot ur --robot-ip 192.168.1.10 --robot-model ur5e --gripper tool-io \\
        --camera 0 --stereo-left 1 --stereo-right 2 --handeye ... --registration ... --wrist-camera-info ... \\
        --stereo-dir ... --speed-scale 0.3 --workspace-min -0.8 -0.8 0.0 --workspace-max 0.8 0.8 1.0
    python scripts/approach_grasp.py --robot ur --robot-ip 127.0.0.2 --robot-model ur5 --gripper tool-io \
        --camera sim --seed 3 --calibration-dir cal/ --out run/ --yes   # against tests/fake_ur/server.py

--calibration-dir DIR reads the calibration folder every bench script shares (DIR/handeye.yaml,
DIR/registration.yaml, DIR/wrist.yaml, DIR/stereo/; layout in approach/calibration.py and the README). Cameras:
--camera SPEC (eye-in-hand) and --stereo-left/--stereo-right, --stereo-side-by-side or --stereo-camera (device index,
path or URL, module:Class); sim renders the simulated cell (--seed) from the pose the robot reports (with --camera sim
and no stereo flag, the pair is the cell's too).

--out DIR records the run as the simulated trials are recorded (approach/recording.py: DIR/trials.jsonl and
DIR/trial_00/*.png: images, joint trajectories, estimates, Δθ, states, faults), so
``replay_trials.py --replay DIR`` replays it offline; on the simulator it also holds the calibration.

What success means on the real arm: the gripper closed and, after the lift, still reports an object (its
object-detect input, --gripper-object-pin) at a width near the pipe's diameter. The fake controller of tests/fake_ur
has no physics: its tool-I/O gripper reports an object whenever it is closed, so against it success says only that
the whole sequence ran; tests/test_chain.py checks the grasp pose against the simulated pipe separately.

Before the first move the plan is printed: on the real arm the settings (model, speed, TCP, workspace) and where the
tool is, then what can be known before the first wrist image, from the stereo pair's picture (nothing moves): the
stereo estimate in base_link, the stereo-guided viewpoint's joint target with the largest joint change of the move
(deg) and the workspace check of its whole trajectory, and the pre-grasp, approach and lift planned on the stereo
estimate, each checked the same way; then what only the wrist images decide (the refinement views, the search views,
the final grasp). On the real arm it must be confirmed at the terminal (--yes skips the prompt); --dry-run stops
after it (on the simulator too; exit code 0 when every move passes its checks, 1 when not). A plan that fails its
checks is not run. The run starts from the stereo estimate shown. Every planned trajectory is checked against the
workspace before it streams.

Prints every state with its duration (ms), Δθ (deg) at each wrist view and, on the simulator, the errors
against the truth. Exit code 0 when the cylinder was grasped and lifted, 1 when the run failed safely, 2 on
bad arguments or setup errors.
"""

from __future__ import annotations

import argparse
import functools
import logging
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from approach.calibration import CellCalibration, load_calibration, load_calibration_dir
from approach.grasp import GraspOptions, GraspPreview, GraspResult, GraspSequence
from approach.perception import detector_stereo_perception, detector_wrist_perception
from approach.recording import record_run
from approach.trajectory import TrajectoryOptions
from robots.camera import close_camera
from robots.cli import (
    OperatorError,
    OperatorParser,
    OutputFolder,
    PlannedMove,
    add_camera_arguments,
    add_gripper_arguments,
    add_plan_arguments,
    add_robot_arguments,
    add_stereo_camera_arguments,
    confirm,
    connect_ur,
    format_plan,
    format_settings,
    open_cli_camera,
    open_cli_stereo,
    robot_settings,
    run_operator,
)


def _parser() -> argparse.ArgumentParser:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", choices=("sim", "ur"), default="sim", help="simulated cell (default) or a UR arm")
    p.add_argument("--robot-ip", help="IP address of the UR controller (with --robot ur)")
    p.add_argument("--calibration-dir", type=Path, metavar="DIR",
                   help="the shared calibration folder (handeye.yaml, registration.yaml, wrist.yaml, stereo/)")
    p.add_argument("--handeye", type=Path, help="handeye.yaml (T_tool0_camera) from scripts/calibrate_handeye.py")
    p.add_argument("--registration", type=Path, help="registration YAML (T_base_link_stereo) from register_stereo.py")
    p.add_argument("--wrist-camera-info", type=Path, help="eye-in-hand camera_info YAML (intrinsics)")
    p.add_argument("--stereo-dir", type=Path, help="folder with left.yaml, right.yaml, extrinsics.yaml (stereo pair)")
    p.add_argument("--perception", choices=("detectors", "truth"), default="detectors",
                   help="simulator only: 'truth' builds perception from the hidden truth, for debugging")  # fmt: skip
    p.add_argument(
        "--radius-m", type=float, default=0.03, help="cylinder radius (m): the sim's pipe and the mono prior"
    )
    p.add_argument("--standoff-m", type=float, default=0.45, help="eye-in-hand camera to axis distance (m)")
    p.add_argument("--refine-views", type=int, default=2, help="eye-in-hand refinement views after the first")
    p.add_argument(
        "--water", default="lab-air", help="simulator water preset: lab-air, air, clear, coastal, turbid-lake"
    )
    p.add_argument("--no-supersample", action="store_true", help="render without 2x2 anti-aliasing (faster)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (cell, placement, noise)")
    p.add_argument("--out", type=Path, default=None,
                   help="record the run here (trials.jsonl, trial_00/*.png; replay_trials.py --replay reads it)")
    p.add_argument("-v", "--verbose", action="store_true", help="log every state as it runs")
    # --speed-scale and --accel-scale apply to the simulated arm too; --velocity-scaling is the old name
    add_camera_arguments(p, help_extra=" (with --robot ur)")
    add_stereo_camera_arguments(p, left="1", right="2")
    add_robot_arguments(p, speed_scale=0.5, accel_scale=0.25, settle_s=None, speed_aliases=("--velocity-scaling",))
    add_gripper_arguments(p)
    add_plan_arguments(p, dry_run_help="print what can be planned before the first wrist image (from one picture "
                       "of the stereo pair: the viewpoint's joint target and largest joint change, the grasp on the "
                       "stereo estimate, each workspace-checked) and what only the wrist images decide, then exit "
                       "without moving (the cameras are opened; on the simulator too)")  # fmt: skip
    return p


def _calibration_from_args(args: argparse.Namespace) -> CellCalibration | None:
    given = [args.handeye, args.registration, args.wrist_camera_info]
    if args.calibration_dir is not None:
        if any(x is not None for x in [*given, args.stereo_dir]):
            raise OperatorError("give --calibration-dir or the single files (--handeye, ...), not both")
        return load_calibration_dir(args.calibration_dir)
    if all(x is None for x in given):
        return None
    if any(x is None for x in given):
        raise OperatorError("give --handeye, --registration and --wrist-camera-info together (and --stereo-dir)")
    return load_calibration(args.handeye, args.registration, args.wrist_camera_info, args.stereo_dir)


def _print_result(res: GraspResult) -> None:
    print(f"{'state':<14} {'ms':>9}  result")
    for r in res.records:
        print(f"{r.state:<14} {1e3 * r.seconds:9.1f}  {'ok' if r.ok else 'FAILED: ' + r.message}")
    for k, v in enumerate(res.views):
        print(f"wrist view {k + 1}: Δθ = {v.delta_theta_deg:.3f} deg (measured from the contour lines)")


def _print_preview(p: GraspPreview, model, T_flange_tcp: np.ndarray) -> None:
    """The moves known before the first wrist image (TCP in base_link, mm and deg; largest joint change, deg; the
    workspace check of each whole trajectory), then what only the images decide."""
    if p.cylinder is not None:
        c = p.cylinder
        print(f"stereo estimate (base_link): axis point {np.round(1e3 * c.point, 1).tolist()} mm, direction "
              f"{np.round(c.direction, 3).tolist()}")  # fmt: skip
    moves = [
        PlannedMove(k, m.q, model.fk(m.q, model.flange_frame) @ T_flange_tcp, m.max_step_rad, m.joint,
                    f"{m.duration_s:.1f} s, " + ("workspace ok" if not m.check else f"REFUSED: {m.check}"),
                    m.label)  # fmt: skip
        for k, m in enumerate(p.moves)
    ]
    if moves:
        print(format_plan(moves, "tcp"))
    if p.failure:
        print(f"planning stopped: {p.failure}")
    print("known only after the first image" + (" (the stereo pair's)" if p.stereo is None else " of the wrist camera")
          + ":")
    for line in p.after_first_image:
        print(f"  - {line}")


def _print_outcome(res: GraspResult) -> None:
    print(("SUCCESS: " if res.success else "FAILED (arm stopped): ") + res.message)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    return run_operator(lambda: _main(args))


def _main(args: argparse.Namespace) -> int:
    gopt = GraspOptions(
        standoff_m=args.standoff_m,
        refine_iterations=args.refine_views,
        radius_m=args.radius_m,
        trajectory=TrajectoryOptions(velocity_scaling=args.speed_scale, acceleration_scaling=args.accel_scale),
    )
    if args.out is not None:
        OutputFolder(args.out).check_writable()
    cal = _calibration_from_args(args)
    if args.robot == "ur":
        return _run_ur(args, cal, gopt)
    if args.out is None:
        return _run_sim(args, cal, gopt)
    with OutputFolder(args.out):
        return _run_sim(args, cal, gopt)


def _run_sim(args: argparse.Namespace, cal: CellCalibration | None, gopt: GraspOptions) -> int:
    """The simulated cell (harness: imported here so that the real path never loads the simulator)."""
    from approach.alignment import true_delta_theta
    from approach.trials import LAB_AIR, TrialsOptions, calibrate_cell, sim_sequence_factory
    from detect.geometry import CylinderAxis
    from robots.frames import inv_T, pose_error
    from robots.sim.cell import make_lab_cell

    water = LAB_AIR if args.water == "lab-air" else args.water
    cell = make_lab_cell(args.seed, water=water, radius=args.radius_m, supersample=not args.no_supersample)
    if cal is None:
        print("calibrating the simulated cell (hand-eye, stereo pair, registration) ...", file=sys.stderr)
        cal, rep = calibrate_cell(cell, args.seed, out_dir=None if args.out is None else args.out / "calibration")
        print(f"calibration: hand-eye {rep.handeye_mm:.2f} mm / {rep.handeye_deg:.3f} deg, registration "
              f"{rep.registration_mm:.2f} mm / {rep.registration_deg:.3f} deg ({rep.seconds:.1f} s)")  # fmt: skip
    opts = TrialsOptions(perception=args.perception, water=water, radius_m=args.radius_m, grasp=gopt)
    truth_cyl = cell.truth.cylinder
    seq = sim_sequence_factory(cell, cal, opts, np.random.default_rng(args.seed))()
    if args.dry_run:
        preview = seq.preview()
        _print_preview(preview, cell.arm.model, gopt.T_flange_tcp)
        print("dry run: nothing moved")
        return 0 if preview.ok else 1
    res = seq.run()
    if args.out is not None:
        record_run(args.out, 0, res, cal.K_wrist, opts.grasp.radius_m, extra={"robot": "sim", "seed": args.seed})
    _print_result(res)
    if truth_cyl is not None:
        tr = cell.truth
        for k, v in enumerate(res.views):
            T_cam_true = cell.arm.model.fk(v.q, "tool0") @ tr.T_flange_cam
            dth = true_delta_theta(cal.K_wrist, inv_T(T_cam_true), truth_cyl.axis_point, truth_cyl.axis_dir)
            print(f"wrist view {k + 1}: Δθ truth = {dth:.3f} deg")
        he = pose_error(cal.T_flange_cam, tr.T_flange_cam)
        rg = pose_error(cal.T_base_stereo, tr.T_base_stereo)
        print(f"hand-eye error {1e3 * he[0]:.2f} mm / {np.rad2deg(he[1]):.3f} deg; "
              f"registration error {1e3 * rg[0]:.2f} mm / {np.rad2deg(rg[1]):.3f} deg")  # fmt: skip
        truth = CylinderAxis(truth_cyl.axis_point, truth_cyl.axis_dir, truth_cyl.radius, "base")
        for name, est in (("stereo", res.cylinder_stereo), ("refined", res.cylinder_refined)):
            if est is not None:
                ang, off = np.rad2deg(est.angle_to(truth)), truth.distance_to(est.point)
                print(f"{name} axis in base: {ang:.3f} deg, {1e3 * off:.1f} mm off the true axis")
    _print_outcome(res)
    h = cell.arm.history
    lim = cell.arm.limits
    ok_limits = bool(np.all(h.q >= lim.lower) and np.all(h.q <= lim.upper) and np.all(np.abs(h.qd) <= lim.velocity))
    print(f"joint history: {h.t.shape[0]} cycles at 500 Hz, within every limit: {ok_limits}")
    return 0 if res.success else 1


def _run_ur(args: argparse.Namespace, cal: CellCalibration | None, gopt: GraspOptions) -> int:
    """A UR arm with real cameras: library modules only (no simulator)."""
    settings = robot_settings(args)
    if settings.gripper == "none":
        raise OperatorError("the grasp opens and closes a gripper; say how it is driven with --gripper tool-io "
                            "(--gripper-close-pin, --gripper-object-pin: the tool digital output that closes it and "
                            "the input that reports a held object)")  # fmt: skip
    if cal is None or cal.stereo is None:
        raise OperatorError("a real cell needs --calibration-dir (or --handeye, --registration, --wrist-camera-info "
                            "and --stereo-dir)")  # fmt: skip
    # The flags' TCP and workspace replace the sequence's defaults, so the driver and the sequence check the same box.
    gopt = replace(gopt, workspace=settings.workspace(gopt.workspace))
    if settings.T_flange_tcp is not None:
        gopt = replace(gopt, T_flange_tcp=settings.T_flange_tcp)
    # The driver checks the workspace at the gripper TCP (the lowest point, what GraspSequence checks too).
    driver = connect_ur(args.robot_ip, settings, workspace=gopt.workspace, T_flange_tcp=gopt.T_flange_tcp,
                        need_gripper=True)  # fmt: skip
    try:
        print(format_settings(driver, settings))
        wrist = open_cli_camera(args, cal.wrist, _sim_camera(args, driver))
        if args.camera == "sim" and args.stereo_side_by_side is None and args.stereo_camera is None:
            args.stereo_camera = "sim"  # the simulated cell's pair beside its eye-in-hand camera
        pair = open_cli_stereo(args, cal.stereo.left, cal.stereo.right, _sim_stereo(args, driver))
        seq = GraspSequence(
            driver,
            driver.model,
            wrist,
            pair,
            cal,
            detector_stereo_perception(cal.stereo, radius=gopt.radius_m),
            detector_wrist_perception(),
            gopt,
        )
        try:
            # The plan from the stereo pair's picture (nothing moves), shown before the first move.
            preview = seq.preview()
            _print_preview(preview, driver.model, gopt.T_flange_tcp)
            if args.dry_run:
                print("dry run: nothing moved")
                return 0 if preview.ok else 1
            if not preview.ok:
                print("FAILED (nothing moved): the plan does not pass its checks; see above")
                return 1
            confirm("run the approach and grasp: the first move as shown, then the wrist views?", yes=args.yes)
            res = seq.run(preview=preview)
        finally:
            close_camera(wrist)
            close_camera(pair)
        if args.out is not None:
            jsonl = record_run(args.out, 0, res, cal.K_wrist, gopt.radius_m, extra={
                "robot": "ur", "robot_ip": args.robot_ip, "robot_model": settings.robot_model,
                "calibration": cal.source, "q_end": driver.joint_positions(),
                "safety_status": driver.safety_status().value,
            })  # fmt: skip
            print(f"recorded the run in {jsonl} (replay: scripts/replay_trials.py --replay {args.out})")
    finally:
        driver.close()
    _print_result(res)
    _print_outcome(res)
    return 0 if res.success else 1


def _sim_camera(args: argparse.Namespace, driver):
    """``--camera sim``: the simulated cell of --seed seen from the pose ``driver`` reports (harness)."""

    def make(**kw):
        from robots.sim.driven_camera import DrivenSimCamera  # the simulator, for sim cameras only

        return DrivenSimCamera(driver, cell=_sim_cell(args), **kw)

    return make


def _sim_stereo(args: argparse.Namespace, driver):
    """``--stereo-camera sim``: the simulated cell's fixed stereo pair (harness)."""

    def make(**kw):
        from robots.sim.driven_camera import DrivenSimStereoCamera  # the simulator, for sim cameras only

        return DrivenSimStereoCamera(driver, cell=_sim_cell(args), **kw)

    return make


def _sim_cell(args: argparse.Namespace):
    """The simulated cell the wrist camera and the pair share (the pipe, the water, supersampled), made once."""
    return _make_cell(args.seed, args.water, args.radius_m, not args.no_supersample)


@functools.cache
def _make_cell(seed: int, water: str, radius_m: float, supersample: bool):
    from approach.trials import LAB_AIR  # the simulator, for sim cameras only
    from robots.sim.cell import make_lab_cell

    return make_lab_cell(seed, water=LAB_AIR if water == "lab-air" else water, radius=radius_m, supersample=supersample)


if __name__ == "__main__":
    sys.exit(main())
