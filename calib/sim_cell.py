"""Calibration runs on the simulated lab cell (harness): hand-eye, eye-in-hand intrinsics, stereo pair,
registration, the whole chain (:func:`calibrate_sim_cell`, which ``approach.demo`` calls) and the paper's
Table IV on the cell.

Each run goes through the real robot's code: :func:`calib.capture.capture` drives the arm
(``robots.sim.SimArm``, a :class:`robots.driver.RobotDriver`) and grabs the cell's cameras; only the
planning uses the cell's NOMINAL geometry (``robots.sim.cell``), and the simulator's hidden truth is read
only to report the errors. Everything takes an explicit ``np.random.default_rng``. Lengths in metres.
"""

from __future__ import annotations

import functools
import os
import tempfile
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calib.board import board_pose, board_to_dict
from calib.camera import (
    CalibrationOptions,
    CameraCalibration,
    StereoCalibration,
    calibrate_camera,
    calibrate_stereo,
    save_camera_info,
    save_stereo_camera_info,
)
from calib.capture import (
    CaptureStats,
    JointTargets,
    ViewPlanOptions,
    board_outline,
    capture,
    measure_board_pose,
    measure_corners,
    measure_registration,
    measure_stereo_corners,
    plan_joint_targets,
    plan_short_moves,
    plan_visible_views,
    predicted_in_image,
    within_reach,
)
from calib.handeye import (
    Covariance,
    HandEyeResult,
    MotionQuality,
    RefineOptions,
    SpreadLimits,
    calibrate_hand_eye,
    motion_quality,
)
from calib.next_view import NextViewOptions, choose_views
from calib.outputs import write_handeye_outputs, write_registration_outputs
from calib.registration import (
    AXZBResult,
    RegistrationOptions,
    RegistrationResult,
    register_stereo,
    register_stereo_axzb,
    stereo_board_pose,
)
from calib.session import Session, handeye_inputs_from_session, solve_handeye_session
from calib.synthetic import TrialStats, errors_vs_truth, run_trials
from robots.camera import CameraIntrinsics
from robots.frames import inv_T, look_at, make_T, pose_error
from robots.io import intrinsics_from_dict, intrinsics_to_dict, pose_to_dict, save_pose_yaml
from robots.kinematics import IKOptions, UnreachableError
from robots.parallel import BatchOptions, batch_map
from robots.sim.cell import NOMINAL_STEREO_AIM, NOMINAL_STEREO_EYE, NOMINAL_T_FLANGE_CAM, LabCell, make_lab_cell
from robots.sim.scene import BoardPlacement

__all__ = [
    "CameraCalibrationRun",
    "HandEyeRun",
    "RegistrationRun",
    "HANDEYE_VIEW_PLAN",
    "HANDEYE_VIEWS",
    "HandEyeViewPlan",
    "SPIRAL_VIEW_PLAN",
    "SimCellCalibration",
    "SimCellErrors",
    "StereoCalibrationRun",
    "calibrate_sim_cell",
    "floor_board_placements",
    "handeye_trial_sim",
    "new_handeye_session",
    "record_handeye_sim",
    "run_camera_calibration_sim",
    "run_handeye_sim",
    "run_handeye_trials_sim",
    "run_registration_sim",
    "run_stereo_calibration_sim",
    "sim_handeye_targets",
    "sim_stereo_targets",
    "StereoViewPlan",
    "REGISTRATION_ROUTE",
    "STEREO_VIEWS",
]


MAX_JOINT_STEP_RAD = ViewPlanOptions().max_joint_step_rad
"""The largest joint change of one planned move on the cell, rad: the real arm's planned views' cap (the bench
scripts' ``--max-joint-step-deg`` default), so the simulated captures move as the real ones may."""


NOMINAL_CAMERA = CameraIntrinsics(np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]]), 640, 480)
"""What a lab knows of each of the cell's cameras before calibrating it (the datasheet: 640x480 at f ~ 600 px), for
planning."""

STEREO_DISTANCE_M = (0.6, 0.85)
"""How far in front of the rig the carried board goes, m (along its nominal axis)."""

STEREO_OFF_AXIS = (0.14, 0.14)
"""How far off the rig's axis the carried board's centre goes, as fractions of its distance (image x, image y): about
+-0.1 m. Tuned on: the lab cell, seeds 0-5 (``scripts/bench_registration.py``): spreading the board over the whole
picture ((0.3, 0.25)) made the floor-board registration worse (mean 8.4 mm from 12 views, 2.7 mm from 24, against
2.4 mm) and the ``AX = ZB`` one too (1.0 mm against 0.46 mm)."""

STEREO_MAX_ROLL_DEG = 90.0
"""How far the carried board is rolled about the line to the rig, +-deg (uniform). Tuned on: the demo's lab cell,
seeds 0-5, 12 views (``scripts/bench_registration.py --chain``): rolled anywhere (+-180 deg), the capped short-move
tour kept only 10-31 of the 48 planned views (seed 1: 10, so 10 views instead of 12) and ``AX = ZB`` was 0.84 / 1.91 mm
(mean / worst) from the truth; +-90 deg keeps 19-30 and gives 0.61 / 1.43 mm."""

STEREO_VIEWS = 16
"""How many views of the carried board calibrate the pair (and give the ``AX = ZB`` registration) in
:func:`calibrate_sim_cell`, the demo and the trials. Tuned on: the demo's lab cell, seeds 0-5, with
:data:`STEREO_MAX_ROLL_DEG` (``AX = ZB`` vs truth, mean / worst): 12 views 0.61 / 1.43 mm, 16 views 0.52 / 1.19 mm."""

REGISTRATION_ROUTES = ("axzb", "paper")
"""The routes :func:`calibrate_sim_cell` registers the pair by (its step 5)."""

REGISTRATION_ROUTE = "axzb"
"""The route :func:`calibrate_sim_cell` takes by default. Tuned on: the lab cell as the demo builds it, seeds 0-5
(``scripts/bench_registration.py --chain``)."""

STEREO_INTRINSICS_OPTIONS = CalibrationOptions(flags=cv2.CALIB_FIX_K3)
"""How the pair's intrinsics are calibrated from the carried board: k3 fixed (at 0), as for the wrist camera. Tuned
on: the lab cell, seeds 0-5 (``scripts/bench_registration.py``, 12 views): the carried board covers the middle of the
pictures, and a k3 fitted there (-2.3 on seed 0) bends the periphery where the floor board is seen; fixing it took the
floor-board registration from 3.7 mm mean / 6.4 mm worst to 2.4 / 4.1 mm."""


def _floor_board(cell: LabCell) -> BoardPlacement:
    """The cell's floor board (placement and definition); a clear error when the cell was built without one."""
    bp = cell.board
    if bp is None:
        raise ValueError("the cell has no calibration board on the floor; build it with with_board=True")
    return bp


# ------------------------------------------------------------------------------------------ hand-eye
@dataclass(frozen=True)
class HandEyeViewPlan:
    """How the cell plans a hand-eye capture (:func:`sim_handeye_targets`).

    ``max_tilt_deg`` / ``max_roll_deg``: view directions within this cone around the board normal, rolls about the
    optical axis within +-this; ``margin_px``: free picture border around the predicted board (through the nominal
    mounting); ``directions``: view directions planned per view wanted (some are out of reach); ``choose``: the
    views wanted are the ones :func:`calib.next_view.choose_views` predicts best for ``plan_robot_mm`` /
    ``plan_robot_deg`` / ``plan_px`` of noise (1 sigma per axis), the others follow as spares in the order it ranks
    them; False keeps the spiral's order. ``plan_joint_deg``: plan for that robot noise per joint instead, through
    each view's Jacobian (``choose_views``' joint model; None: the Cartesian noise above).

    ``ik_seeds``: IK seeds per direction and distance (:class:`calib.capture.ViewPlanOptions`); 1, from the arm's home
    alone, keeps every view in the home's arm configuration, so the short-move tour does not break on views that
    random seeds put in another one.

    Tuned on: the lab cell, cells 0-19, the covariance predicted at 0.2 px and 1 mm / 0.02 deg of robot noise
    (``scripts/bench_next_view.py --cell-plan``, ``--plan-curve`` and ``--rendered`` measure the plan). At 1 mm
    the translation of ``T_flange_cam`` along the optical axis is seen only through tilts (its information per view
    ~ sin^2 of the tilt from the mean view direction) and across it only through rolls, so the views must be wide;
    the cell's UR5 reaches about half of the directions at these tilts, and the views chosen from a larger pool are
    better, hence more directions than views. The margin covers the cells' nominal mounting errors (up to 4.8 deg):
    at 30 px one cell's board left the picture in two thirds of its views.
    """

    max_tilt_deg: float = 60.0  # deg; tuned on: the lab cell (see above)
    max_roll_deg: float = 90.0  # deg; the 90 deg joint-step cap keeps wrist moves between +-90 deg rolls in two moves
    margin_px: float = 50.0  # px; covers the nominal mounting error (to ~5 deg at f = 600 px); tuned on: the lab cell
    directions: int = 6  # view directions per view wanted; tuned on: the lab cell (a richer pool to choose from)
    choose: bool = True
    plan_robot_mm: float = 1.0  # mm per axis: a real arm's absolute error (issue 16)
    plan_robot_deg: float = 0.02  # deg per axis; tuned on: nothing (a real arm's order of magnitude)
    plan_px: float = 0.2  # px per axis (issue 16's level)
    plan_joint_deg: float | None = None  # deg per joint; None: plan for the Cartesian noise
    ik_seeds: int = 1  # IK seeds per view direction and distance: from the arm's home only (one arm configuration)


HANDEYE_VIEW_PLAN = HandEyeViewPlan()
"""The cell's hand-eye capture plan (:func:`calibrate_sim_cell`, :func:`run_handeye_sim`, the demo and the trials)."""

HANDEYE_VIEWS = 80
"""How many views the cell's hand-eye session takes in :func:`calibrate_sim_cell` (the demo's stage). At 1 mm of robot
noise per axis (issue 16's level) the refinement is at the Cramer-Rao bound of its views
(``scripts/bench_next_view.py --bound``), and that bound has a floor no plan beats: each view's robot translation
error reaches ``T_flange_cam``'s translation through an orthogonal ``R_A``, so with ``N`` views its covariance is at
least ``(1 mm)^2 / N`` per axis, and P(error <= 0.5 mm) at most ``P(chi2_3 <= N / 4)``: 98.1 % at 40 views, 99.8 %
at 60, 99.98 % at 80. The cell's reachable views spread less than that floor assumes (the optical axis only by
tilts to 60 deg), so the count that makes a miss rare is about twice the floor's. Tuned on: the lab cell, cells
0-19, rendered capture with 1 mm / 0.02 deg / 0.2 px added, 10 draws per session (``--rendered``, ``--plan-curve``;
the figures are in the bench's output)."""

SPIRAL_VIEW_PLAN = HandEyeViewPlan(
    max_tilt_deg=35.0, max_roll_deg=40.0, margin_px=50.0, directions=3, choose=False, ik_seeds=IKOptions().n_seeds
)
"""The spiral's first reachable views, tilts to 35 deg and rolls to 40 deg: the hand-eye plan before
:data:`HANDEYE_VIEW_PLAN`, still the plan of the paper route's registration views."""


def sim_handeye_targets(
    cell: LabCell,
    n: int,
    rng: np.random.Generator,
    *,
    distance_m: tuple[float, float] = (0.3, 0.6),
    max_tilt_deg: float | None = None,
    plan: HandEyeViewPlan = HANDEYE_VIEW_PLAN,
    skip: Collection[int] = (),
    lead: int | None = None,
    max_joint_step_rad: float = MAX_JOINT_STEP_RAD,
) -> JointTargets:
    """Joint targets for a calibration on the cell: camera views of the floor board from ``plan.directions x n``
    directions (more than needed, since some are out of reach), each at the nearest distance in ``distance_m`` whose
    predicted picture holds the whole board ``plan.margin_px`` inside (:func:`calib.capture.plan_visible_views`, the
    real arm's planner, through the NOMINAL camera mounting and a nominal 640x480 camera at f = 600 px: what a user
    would know), IK-ed in the arm's configuration. With ``plan.choose`` the reachable views (IK-ed from the arm's
    home, so that a resumed session ranks the same ones) are ranked by :func:`calib.next_view.choose_views` (the best
    ``n`` first); else they keep the spiral's order (IK-ed from the arm's current joints).
    ``max_tilt_deg`` overrides ``plan.max_tilt_deg``.

    Plan indices in ``skip`` (a resumed session's) are left out; the rest are visited in short moves
    (:func:`calib.capture.plan_short_moves`: the first ``lead`` (default ``n``) reachable views of the plan first,
    every move under ``max_joint_step_rad``, no joint more than a revolution from where it started)."""
    bp = _floor_board(cell)
    c = bp.board.object_points().mean(axis=0)
    arm = cell.arm
    q0 = arm.joint_positions()
    tilt = plan.max_tilt_deg if max_tilt_deg is None else max_tilt_deg
    # A ranking changes with the set it ranks: IK from the arm's home, not from where the arm stands, so that a
    # resumed session ranks the same views (the spiral's order does not depend on which directions are found)
    views = plan_visible_views(
        arm.model,
        arm.model.home if plan.choose else q0,
        bp.T_base_board @ make_T(np.eye(3), c),  # the board frame at its centre
        board_outline(bp.board) - [c[0], c[1], 0.0],
        NOMINAL_CAMERA,
        NOMINAL_T_FLANGE_CAM,
        plan.directions * n,
        rng,
        ViewPlanOptions(distance_m=distance_m, max_tilt_deg=tilt, max_roll_deg=plan.max_roll_deg,
                        margin_px=plan.margin_px, max_joint_step_rad=np.inf, ik_seeds=plan.ik_seeds),
        check=_reachable(cell),
    )  # fmt: skip
    found = dict(views.targets)
    order = list(range(views.directions))  # the spiral's order: its spread
    if plan.choose and found:
        ks = sorted(found)
        T_bf = np.array([arm.model.fk(found[k], "flange") for k in ks])
        P = bp.board.object_points()
        joint = {} if plan.plan_joint_deg is None else {
            "candidate_joints": np.array([found[k] for k in ks]), "arm": arm.model,
            "joint_sigma_rad": np.radians(plan.plan_joint_deg),
        }  # fmt: skip
        ranked = choose_views(
            T_bf, len(ks), NOMINAL_T_FLANGE_CAM, bp.T_base_board, P, NOMINAL_CAMERA,
            robot_sigma_m=plan.plan_robot_mm / 1000.0, robot_sigma_rad=np.radians(plan.plan_robot_deg),
            pixel_sigma_px=plan.plan_px, options=NextViewOptions(margin_px=0.0), **joint,
        )  # fmt: skip
        order = [ks[i] for i in ranked] + [k for k in order if k not in found]
    todo = [(k, found.get(k)) for k in order if k not in skip]
    lead = n if lead is None else lead
    return plan_short_moves(todo, q0, arm.limits, max_joint_step_rad=max_joint_step_rad, lead=lead)


def _reachable(cell: LabCell) -> Callable[[NDArray[np.float64]], bool]:
    """``q -> bool``: within the cell arm's joint limits, its tool inside its workspace box."""
    arm = cell.arm
    return within_reach(arm.model, arm.limits, arm.workspace, arm.tool_frame)


def new_handeye_session(
    directory: str | os.PathLike,
    cell: LabCell,
    meta: dict[str, Any] | None = None,
    intrinsics: CameraIntrinsics | None = None,
) -> Session:
    """A fresh eye-in-hand session for the cell: its board and the intrinsics the board poses are measured with in
    the metadata — ``intrinsics`` (e.g. what ``calibrate_camera`` estimated, as a lab has), else the camera's own."""
    return Session.create(
        directory,
        "handeye",
        {
            "board": board_to_dict(_floor_board(cell).board),
            "intrinsics": intrinsics_to_dict(intrinsics or cell.eye_in_hand.intrinsics),
            "setup": "eye-in-hand",
            **(meta or {}),
        },
    )


def record_handeye_sim(
    cell: LabCell,
    session: Session,
    n_poses: int,
    plan_seed: int,
    *,
    robot_noise_rad: float = 1.1e-4,
    progress: bool = False,
    plan: HandEyeViewPlan = HANDEYE_VIEW_PLAN,
) -> CaptureStats:
    """Record (or, for a reopened session, continue) an eye-in-hand session on the cell until ``n_poses``
    samples have the board.

    The plan is regenerated from ``plan_seed`` (deterministic), plan entries already in the session are skipped
    and the arm first returns to the session's last recorded joints, so a resumed session ends with the same poses
    an uninterrupted one would have. Board poses are
    measured with the intrinsics recorded in the session's metadata (:func:`new_handeye_session`).
    ``robot_noise_rad`` (rad per joint, the arm's tracking noise on the reported joints) models the robot's
    repeatability: 1.1e-4 rad gives ~0.1 mm RMS at the flange near the home pose. ``plan``: how the views are
    planned (:func:`sim_handeye_targets`).
    """
    board = _floor_board(cell).board
    arm = cell.arm
    done = {int(s["plan_index"]) for s in session.samples if "plan_index" in s}
    n_done = sum(1 for s in session.samples if s.get("detected"))
    last = [s["q"] for s in session.samples if "q" in s]
    if last:
        # back where the session left off, so that the short-move tour goes on as it would have: from elsewhere (a
        # restarted cell stands at home) a view of the plan may be out of one move's reach and another taken instead
        arm.move_joints(np.asarray(last[-1], dtype=np.float64))
    todo = sim_handeye_targets(
        cell, n_poses, np.random.default_rng(plan_seed), plan=plan, skip=done, lead=max(0, n_poses - n_done)
    )
    intr = intrinsics_from_dict(session.meta["intrinsics"]) if "intrinsics" in session.meta else None
    measure = measure_board_pose(board, intr or cell.eye_in_hand.intrinsics)
    if robot_noise_rad > 0:
        arm.inject_fault("tracking_noise", sigma=robot_noise_rad)
    try:
        return capture(arm, {"camera": cell.eye_in_hand}, measure, todo, session, n_wanted=n_poses, progress=progress)
    finally:
        if robot_noise_rad > 0:
            arm.clear_faults()


@dataclass(frozen=True)
class HandEyeRun:
    """A hand-eye calibration on the simulated cell: the result, the capture statistics, the files written,
    the session directory, and the error against the simulator's hidden truth (mm, deg)."""

    result: HandEyeResult
    capture: CaptureStats
    files: dict[str, Path]
    session_dir: Path
    error_mm: float
    error_deg: float


def run_handeye_sim(
    cell: LabCell,
    n_poses: int = 20,
    method: str = "refined",
    rng: np.random.Generator | None = None,
    out_dir: str | os.PathLike | None = None,
    *,
    robot_noise_rad: float = 1.1e-4,
    progress: bool = False,
    refine: RefineOptions | None = None,
    intrinsics: CameraIntrinsics | None = None,
    plan: HandEyeViewPlan = HANDEYE_VIEW_PLAN,
) -> HandEyeRun:
    """Record and solve an eye-in-hand calibration on the simulated cell (``robots.sim.cell.make_lab_cell``).

    The arm visits planned views of the floor board; every sample goes to a session in ``out_dir``/session
    (a temporary directory when None) as it is taken. Board poses are measured with ``intrinsics`` (an estimate, as
    a lab has; None: the camera's own, ``cell.eye_in_hand.intrinsics``). Writes handeye.yaml and the residual plot
    into ``out_dir``; the error against the hidden ``cell.truth.T_flange_cam`` is part of the result. The motion
    checks run first (and raise on a degenerate set); ``refine``: as in :func:`calib.handeye.calibrate_hand_eye`;
    ``plan``: the view plan (:func:`sim_handeye_targets`).
    """
    rng = rng or np.random.default_rng(0)
    d = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="handeye-"))
    plan_seed = int(rng.integers(0, 2**31))
    session = new_handeye_session(
        d / "session", cell, {"robot": "sim", "plan_seed": plan_seed, "n_poses": n_poses}, intrinsics
    )
    stats = record_handeye_sim(
        cell, session, n_poses, plan_seed, robot_noise_rad=robot_noise_rad, progress=progress, plan=plan
    )
    res = solve_handeye_session(session, method, refine=refine)
    e_mm, e_deg = errors_vs_truth(res, cell.truth.T_flange_cam)
    files = write_handeye_outputs(res, d, extra={"robot": "sim", "error_vs_truth_mm": round(e_mm, 4)})
    return HandEyeRun(res, stats, files, session.directory, e_mm, e_deg)


# -------------------------------------------------------------------------------------------- stereo
@dataclass(frozen=True)
class StereoCalibrationRun:
    """Stereo calibration on the cell with a board carried by the gripper; the same views give the ``AX = ZB``
    registration. ``error_*``: against the hidden truth (baseline mm, rotation deg; registration mm, deg)."""

    stereo: StereoCalibration
    axzb: AXZBResult
    T_flange_board: NDArray[np.float64]
    n_views: int
    baseline_error_mm: float
    rotation_error_deg: float
    axzb_error_mm: float
    axzb_error_deg: float


@dataclass(frozen=True)
class StereoViewPlan:
    """The cell's stereo-calibration plan: the board's mounting on the flange ``T_flange_board`` (4, 4), the joints
    ``q_hold`` (6,) rad the arm is jogged to first (the board facing the rig on its nominal axis) and the joint
    ``targets`` from there (short moves, :func:`calib.capture.plan_short_moves`)."""

    T_flange_board: NDArray[np.float64]
    q_hold: NDArray[np.float64]
    targets: JointTargets


def sim_stereo_targets(
    cell: LabCell,
    n_views: int,
    rng: np.random.Generator,
    *,
    distance_m: tuple[float, float] = STEREO_DISTANCE_M,
    off_axis: tuple[float, float] = STEREO_OFF_AXIS,
    max_roll_deg: float = STEREO_MAX_ROLL_DEG,
    max_joint_step_rad: float = MAX_JOINT_STEP_RAD,
) -> StereoViewPlan:
    """Plan :func:`run_stereo_calibration_sim`'s views: ``4 n_views`` board poses in front of the rig (aimed with its
    NOMINAL pose and a nominal 640x480 camera at f = 600 px): ``distance_m`` along its axis, off it by up to
    ``off_axis`` (image x, image y) times that distance, rolled anywhere, tilted ~14 deg RMS, kept when the whole
    board (outer squares) is predicted 20 px inside the picture; IK-ed from the holding pose, in short moves with the
    first ``n_views`` reachable ones first. Raises ``ValueError`` when the arm cannot hold the board facing the rig."""
    board = _floor_board(cell).board
    c = board.object_points().mean(axis=0)
    outline = board_outline(board)
    R_fb = np.diag([1.0, -1.0, -1.0])  # board z = -flange z: the printed face looks out along the flange z
    T_flange_board = make_T(R_fb, -R_fb @ c + [0.0, 0.0, 0.01])
    arm = cell.arm
    T_base_rig = look_at(NOMINAL_STEREO_EYE, NOMINAL_STEREO_AIM)
    axis = T_base_rig[:3, 2]
    # The operator's jog (as before a real eye-to-hand run): the board held facing the rig on its nominal axis, so
    # that the planned moves stay short (from the cell's tool-down start, a wrist turns 130-160 deg).
    T_hold = look_at(NOMINAL_STEREO_EYE + 0.725 * axis, NOMINAL_STEREO_EYE) @ make_T(R_fb, -R_fb @ c)
    try:
        q_hold = arm.model.ik(T_hold @ inv_T(T_flange_board), "flange", q_near=arm.joint_positions())
    except UnreachableError as e:
        raise ValueError(f"the arm cannot hold the board facing the stereo pair: {e}") from None
    poses: list[NDArray[np.float64]] = []
    for _ in range(40 * n_views):
        if len(poses) == 4 * n_views:
            break
        d = rng.uniform(*distance_m)
        ox, oy = rng.uniform(-1.0, 1.0, 2) * np.asarray(off_axis) * d
        centre = NOMINAL_STEREO_EYE + d * axis + ox * T_base_rig[:3, 0] + oy * T_base_rig[:3, 1]
        # a frame at the board centre with z towards the rig, rolled, then tilted about its x/y axes
        T = look_at(centre, NOMINAL_STEREO_EYE, roll=np.radians(rng.uniform(-max_roll_deg, max_roll_deg)))
        tilt = rng.normal(0.0, np.radians(14.0), 3) * [1.0, 1.0, 0.0]
        T = T @ make_T(Rotation.from_rotvec(tilt).as_matrix(), np.zeros(3))
        T_base_board = T @ make_T(R_fb, np.zeros(3)) @ make_T(np.eye(3), -c)  # board z away from the rig
        if predicted_in_image(NOMINAL_CAMERA, inv_T(T_base_rig) @ T_base_board, outline, 20.0):
            poses.append(T_base_board @ inv_T(T_flange_board))
    T_base_flange = np.array(poses).reshape(-1, 4, 4)
    ik = plan_joint_targets(arm.model, T_base_flange, q_hold, check=_reachable(cell), chain_seeds=False)
    plan = plan_short_moves(ik, q_hold, arm.limits, max_joint_step_rad=max_joint_step_rad, lead=n_views)
    return StereoViewPlan(T_flange_board, q_hold, plan)


def run_stereo_calibration_sim(
    cell: LabCell,
    n_views: int = 12,
    rng: np.random.Generator | None = None,
    *,
    calibrate_intrinsics: bool = False,
    intrinsics_options: CalibrationOptions | None = None,
    stereo: StereoCalibration | None = None,
    distance_m: tuple[float, float] = STEREO_DISTANCE_M,
    off_axis: tuple[float, float] = STEREO_OFF_AXIS,
    max_roll_deg: float = STEREO_MAX_ROLL_DEG,
    max_joint_step_rad: float = MAX_JOINT_STEP_RAD,
    axzb_spread: SpreadLimits | None = None,
    progress: bool = False,
) -> StereoCalibrationRun:
    """Calibrate the cell's stereo pair from views of a board held by the gripper, then solve ``AX = ZB``.

    The board (the cell's, mounted on the flange face, printed side out) is moved through ``n_views`` poses
    in front of the rig (:func:`sim_stereo_targets`, ``distance_m``, ``off_axis``), tilted up to ~25 deg; both cameras'
    intrinsics are taken as known (the renderer's) unless ``calibrate_intrinsics`` (then with ``intrinsics_options``,
    default :data:`STEREO_INTRINSICS_OPTIONS`); with ``stereo`` (an earlier
    calibration, e.g. a calibration folder's) the pair is not recalibrated and ``AX = ZB`` measures the board
    through it (the run's ``stereo`` is that one). The poses are visited in short moves
    (:func:`calib.capture.plan_short_moves`: every move under ``max_joint_step_rad``, no joint more than a revolution
    from where it started) from a holding pose the arm is first jogged to (the board facing the rig on its nominal
    axis, as an operator jogs the real arm before an eye-to-hand run). The scene and the arm's joints are restored
    afterwards (the jog back). ``axzb_spread``: the ``AX = ZB`` refusal limits (default
    :func:`calib.registration.register_stereo_axzb`'s).
    Raises ``ValueError`` when the pair saw the board in fewer than 4 poses, or the ``AX = ZB`` samples scatter
    beyond ``axzb_spread``.
    """
    rng = rng or np.random.default_rng(0)
    board = _floor_board(cell).board
    P = board.object_points()
    arm = cell.arm
    scene0 = cell.scene
    stereo_cam = cell.stereo
    q_start = arm.joint_positions()
    stereo_plan = sim_stereo_targets(
        cell, n_views, rng, distance_m=distance_m, off_axis=off_axis, max_roll_deg=max_roll_deg,
        max_joint_step_rad=max_joint_step_rad,
    )  # fmt: skip
    T_flange_board, plan = stereo_plan.T_flange_board, stereo_plan.targets

    def carry_board() -> None:  # the board moves with the flange
        cell.scene = replace(scene0, boards=(BoardPlacement(board, arm.true_pose("flange") @ T_flange_board),))

    try:
        arm.move_joints(stereo_plan.q_hold)  # the operator's jog
        stats = capture(
            arm,
            {},
            measure_stereo_corners(board),
            plan,
            stereo=stereo_cam,
            n_wanted=n_views,
            after_move=carry_board,
            progress=progress,
        )
    finally:
        cell.scene = scene0
        arm.move_joints(q_start)  # the jog back
    samples = stats.samples
    if len(samples) < 4:
        raise ValueError(f"the stereo pair saw the carried board in only {len(samples)} poses; need >= 4")
    ipl = [s["corners_left"] for s in samples]
    ipr = [s["corners_right"] for s in samples]
    ops = [P] * len(samples)
    size = stereo_cam.left_intrinsics.size
    if stereo is not None:
        st = stereo
    elif calibrate_intrinsics:
        st = calibrate_stereo(ipl, ipr, ops, size, options=intrinsics_options or STEREO_INTRINSICS_OPTIONS).stereo
    else:
        st = calibrate_stereo(ipl, ipr, ops, size, stereo_cam.left_intrinsics, stereo_cam.right_intrinsics).stereo
    T_stereo_board = [stereo_board_pose(st, cl, cr, P)[0] for cl, cr in zip(ipl, ipr, strict=True)]
    spread = {} if axzb_spread is None else {"spread": axzb_spread}
    axzb = register_stereo_axzb(np.array([s["T_base_flange"] for s in samples]), np.array(T_stereo_board), **spread)
    truth = cell.truth
    e_b = abs(st.baseline - float(np.linalg.norm(truth.T_right_left[:3, 3]))) * 1000.0
    e_r = float(np.degrees(pose_error(st.T_right_left, truth.T_right_left)[1]))
    e_t, e_a = pose_error(axzb.T_base_stereo, truth.T_base_stereo)
    return StereoCalibrationRun(st, axzb, T_flange_board, len(samples), e_b, e_r, e_t * 1000.0, float(np.degrees(e_a)))


# -------------------------------------------------------------------------------------- registration
@dataclass(frozen=True)
class RegistrationRun:
    """The paper's registration on the cell: result, files written, error against the hidden truth (mm, deg)."""

    result: RegistrationResult
    files: dict[str, Path]
    error_mm: float
    error_deg: float


def floor_board_placements(cell: LabCell, n: int, *, shift_m: float = 0.1, yaw_deg: float = 25.0) -> list[NDArray]:
    """``n`` poses ``T_base_board`` (4, 4) of the cell's floor board, face up on the floor: its own first, then moved
    in turn ``shift_m`` along +-x, +-y of the board and turned +-``yaw_deg`` about its normal (about its centre), as
    an operator moves the board between registration samples."""
    bp = _floor_board(cell)
    c = bp.board.object_points().mean(axis=0)
    moves = [(0.0, 0.0, 0.0), (1, 1, 1), (-1, -1, -1), (1, -1, -1), (-1, 1, 1), (0, 1, 1), (0, -1, -1), (1, 0, 1)]
    out = []
    for k in range(n):
        dx, dy, dyaw = moves[k % len(moves)]
        R = Rotation.from_euler("z", dyaw * yaw_deg, degrees=True).as_matrix()
        # turn about the board centre, then shift in the board's plane
        T_move = make_T(R, c - R @ c + shift_m * np.array([dx, dy, 0.0]))
        out.append(bp.T_base_board @ T_move)
    return out


def run_registration_sim(
    cell: LabCell,
    T_flange_cam: ArrayLike,
    stereo: StereoCalibration,
    n_views: int = 6,
    rng: np.random.Generator | None = None,
    out_dir: str | os.PathLike | None = None,
    *,
    intrinsics: CameraIntrinsics | None = None,
    board_placements: Sequence[ArrayLike] = (),
    options: RegistrationOptions | None = None,
    hand_eye_covariance: Covariance | None = None,
    session_dir: str | os.PathLike | None = None,
    progress: bool = False,
) -> RegistrationRun:
    """``T_base_stereo`` by the paper's route: the floor board seen by the eye-in-hand camera (from
    ``n_views`` robot poses) and by the stereo pair (``stereo``: a :class:`calib.camera.StereoCalibration`),
    using the hand-eye result ``T_flange_cam``. ``intrinsics``: the eye-in-hand camera's (estimated) intrinsics
    for its board poses (None: the camera's own). ``board_placements``: poses ``T_base_board`` (4, 4) the floor
    board is moved to in turn (:func:`floor_board_placements`), ``n_views`` split among them, so the pair sees it in
    several poses (its error on one board pose is common to every sample of that pose); empty: the board stays. The
    scene is restored afterwards. ``options``, ``hand_eye_covariance`` (``T_flange_cam``'s):
    :func:`calib.registration.register_stereo`'s. With ``out_dir``:
    records a session (``session_dir``, default out_dir/session) and writes ``registration.yaml``. Raises
    ``ValueError`` when no pose saw the board in all three cameras."""
    rng = rng or np.random.default_rng(0)
    bp = _floor_board(cell)
    board = bp.board
    intr = intrinsics if intrinsics is not None else cell.eye_in_hand.intrinsics
    session: Session | None = None
    if out_dir is not None:
        session = Session.create(
            Path(session_dir if session_dir is not None else Path(out_dir) / "session"),
            "registration",
            {
                "robot": "sim",
                "board": board_to_dict(board),
                "intrinsics": intrinsics_to_dict(intr),
                "T_flange_cam": np.asarray(T_flange_cam),
                "stereo_left": intrinsics_to_dict(stereo.left),
                "stereo_right": intrinsics_to_dict(stereo.right),
                "T_right_left": np.asarray(stereo.T_right_left),
            },
        )
    placements = [np.asarray(T, dtype=np.float64) for T in board_placements] or [bp.T_base_board]
    scene0 = cell.scene
    samples: list[dict[str, Any]] = []
    try:
        for k, T_base_board in enumerate(placements):
            cell.scene = replace(scene0, boards=(replace(bp, T_base_board=T_base_board), *scene0.boards[1:]))
            n_k = (n_views * (k + 1)) // len(placements) - (n_views * k) // len(placements)
            targets = sim_handeye_targets(cell, n_k, rng, plan=SPIRAL_VIEW_PLAN)
            stats = capture(
                cell.arm,
                {"eye_in_hand": cell.eye_in_hand},
                measure_registration(board, intr, stereo),
                targets,
                session,
                stereo=cell.stereo,
                n_wanted=(len(samples) if session is not None else 0) + n_k,  # capture counts the session's
                progress=progress,
            )
            samples += stats.samples
    finally:
        cell.scene = scene0
    if not samples:
        raise ValueError("the board was never seen by both the eye-in-hand camera and the stereo pair")
    res = register_stereo(
        np.array([s["T_base_flange"] for s in samples]),
        T_flange_cam,
        np.array([s["T_cam_board"] for s in samples]),
        np.array([s["T_stereo_board"] for s in samples]),
        options,
        hand_eye_covariance=hand_eye_covariance,
    )
    e_t, e_r = pose_error(res.T_base_stereo, cell.truth.T_base_stereo)
    files: dict[str, Path] = {}
    if out_dir is not None:
        files = write_registration_outputs(res, out_dir, {"robot": "sim", "error_vs_truth_mm": round(e_t * 1000, 4)})
    return RegistrationRun(res, files, e_t * 1000.0, float(np.degrees(e_r)))


# --------------------------------------------------------------------------------------- intrinsics
@dataclass(frozen=True)
class CameraCalibrationRun:
    """Eye-in-hand intrinsics calibrated on the cell, with errors against the hidden truth
    (focal length %, principal point px)."""

    calibration: CameraCalibration
    n_views: int
    focal_error_pct: float
    principal_point_error_px: float


def run_camera_calibration_sim(
    cell: LabCell, n_views: int = 15, rng: np.random.Generator | None = None, *, progress: bool = False
) -> CameraCalibrationRun:
    """Calibrate the eye-in-hand camera's intrinsics from ``n_views`` views of the floor board (tilts up to
    45 deg)."""
    rng = rng or np.random.default_rng(0)
    board = _floor_board(cell).board
    P = board.object_points()
    targets = sim_handeye_targets(cell, n_views, rng, distance_m=(0.28, 0.6), max_tilt_deg=45.0, plan=SPIRAL_VIEW_PLAN)
    stats = capture(
        cell.arm, {"camera": cell.eye_in_hand}, measure_corners(board), targets, n_wanted=n_views, progress=progress
    )
    ips = [s["corners"] for s in stats.samples]
    ops = [P[s["ids"]] for s in stats.samples]
    intr_true = cell.eye_in_hand.intrinsics
    cal = calibrate_camera(ips, ops, intr_true.size)
    K, Kt = cal.intrinsics.K, intr_true.K
    f_err = 100.0 * float(abs(K[0, 0] - Kt[0, 0]) / Kt[0, 0])
    c_err = float(np.hypot(K[0, 2] - Kt[0, 2], K[1, 2] - Kt[1, 2]))
    return CameraCalibrationRun(cal, len(ips), f_err, c_err)


# ------------------------------------------------------------------------------------- the whole chain
@dataclass(frozen=True)
class SimCellErrors:
    """Errors of a :class:`SimCellCalibration` against the simulator's hidden truth: hand-eye (Tsai-Lenz and
    refined) and registration (mm, deg), stereo baseline (mm) and relative rotation (deg), eye-in-hand focal
    length and principal point (px)."""

    handeye_tsai_mm: float
    handeye_tsai_deg: float
    handeye_mm: float
    handeye_deg: float
    registration_mm: float
    registration_deg: float
    stereo_baseline_mm: float
    stereo_rotation_deg: float
    wrist_focal_px: float
    wrist_principal_point_px: float


@dataclass(frozen=True)
class SimCellCalibration:
    """Everything :func:`calibrate_sim_cell` estimated, with its errors against the truth and the files written.

    ``T_flange_cam`` (4, 4) is the refined hand-eye result (``refined.T_flange_cam``); ``wrist`` the eye-in-hand
    :class:`calib.camera.CameraCalibration`; ``stereo`` the pair's :class:`calib.camera.StereoCalibration`
    (``stereo_run`` has its capture); ``registration`` the registration by ``registration_route``: the
    :class:`calib.registration.AXZBResult` of the stereo calibration's views (``"axzb"``) or the paper route's
    :class:`calib.registration.RegistrationResult` (``"paper"``), both with ``T_base_stereo``. ``files``: name ->
    path (empty without ``out_dir``); ``session_dirs``: the recorded hand-eye session (and the paper route's
    registration session); ``seconds``: wall time.
    """

    T_flange_cam: NDArray[np.float64]
    tsai: HandEyeResult
    refined: HandEyeResult
    wrist: CameraCalibration
    stereo: StereoCalibration
    stereo_run: StereoCalibrationRun
    registration: RegistrationResult | AXZBResult
    capture: CaptureStats
    motion_quality: MotionQuality
    errors: SimCellErrors
    files: dict[str, Path]
    session_dirs: dict[str, Path]
    seconds: float
    registration_route: str

    @property
    def T_base_stereo(self) -> NDArray[np.float64]:
        return self.registration.T_base_stereo


def calibrate_sim_cell(
    cell: LabCell,
    rng: np.random.Generator | int | None = 0,
    *,
    n_handeye_views: int = HANDEYE_VIEWS,
    n_stereo_views: int = STEREO_VIEWS,
    n_registration_views: int = 6,
    registration_route: str = REGISTRATION_ROUTE,
    out_dir: str | os.PathLike | None = None,
    progress: bool = False,
    handeye_plan: HandEyeViewPlan = HANDEYE_VIEW_PLAN,
) -> SimCellCalibration:
    """Calibrate the simulated cell (``robots.sim.cell.make_lab_cell``) as a lab would, never with its truth.

    1. Hand-eye session (:func:`record_handeye_sim`): the arm views the floor board from ``n_handeye_views``
       poses planned with the NOMINAL camera mounting (``handeye_plan``, :func:`sim_handeye_targets`); each sample
       is appended to the session as taken.
    2. Eye-in-hand intrinsics (Zhang, ``calibrate_camera``, k3 fixed) from that session's corners; the board
       poses ``T_cam_board`` are recomputed with them (the session's used the nominal intrinsics).
    3. Hand-eye ``AX = XB``: Tsai-Lenz, then refined on the corners (``calib.handeye.calibrate_hand_eye``).
    4. Stereo pair with its intrinsics from a board carried by the gripper (:func:`run_stereo_calibration_sim`).
    5. Registration by ``registration_route`` (default :data:`REGISTRATION_ROUTE`): ``"axzb"``, ``AX = ZB`` on the
       stereo calibration's own views (the carried board, ``calib.registration.register_stereo_axzb``: no more
       moves); or ``"paper"`` (paper Sec. IV-B, :func:`run_registration_sim`): the floor board seen by both the
       wrist camera (from ``n_registration_views`` poses) and the pair,
       ``T_base_stereo = T_base_flange T_flange_cam T_cam_board T_stereo_board^-1``, averaged on SE(3), with the
       refined hand-eye covariance carried into its own.

    With ``out_dir``: ``handeye.yaml`` + ``handeye_residuals.png``, ``wrist.yaml`` (ROS camera_info),
    ``stereo/left.yaml``, ``stereo/right.yaml`` (camera_info with rectification), ``stereo/extrinsics.yaml``
    (``T_right_left``), ``registration.yaml`` (pose YAML, translation m, quaternion x y z w), and the sessions
    ``handeye_session/`` and (route ``"paper"``) ``registration_session/``. Without it the hand-eye session goes to
    a temporary directory that is removed. The arm is returned to its starting joints. Raises ``ValueError`` when
    the cell has no floor board, the wrist camera saw it in fewer than 4 views, or the route is unknown; the
    registration's refusals as its route's.
    """
    if registration_route not in REGISTRATION_ROUTES:
        raise ValueError(f"registration_route must be one of {REGISTRATION_ROUTES}, got {registration_route!r}")
    t0 = time.perf_counter()
    g = np.random.default_rng(rng)
    _floor_board(cell)  # fail before anything moves
    arm = cell.arm
    q_start = arm.joint_positions()
    tmp: tempfile.TemporaryDirectory[str] | None = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="sim-cell-calib-")
        d = Path(tmp.name)
    else:
        d = Path(out_dir)
    try:
        plan_seed = int(g.integers(0, 2**31))
        session = new_handeye_session(
            d / "handeye_session", cell, {"robot": "sim", "plan_seed": plan_seed, "n_poses": n_handeye_views}
        )
        stats = record_handeye_sim(cell, session, n_handeye_views, plan_seed, progress=progress, plan=handeye_plan)
        data = handeye_inputs_from_session(session)
        if len(data["corners"]) < 4:
            raise ValueError(
                f"the board was seen in only {len(data['corners'])} eye-in-hand views; need at least 4 "
                "(is the floor board within reach of the planned views?)"
            )
        # k3 stays fixed: a dozen views of one board cannot separate it from k1 and k2.
        size = cell.eye_in_hand.intrinsics.size
        wrist = calibrate_camera(
            data["corners"], data["object_points"], size, CalibrationOptions(flags=cv2.CALIB_FIX_K3)
        )
        intr = wrist.intrinsics
        T_base_flange = np.asarray(data["T_base_flange"])
        T_cam_board = np.stack(
            [board_pose(intr, c, p) for c, p in zip(data["corners"], data["object_points"], strict=True)]
        )
        quality = motion_quality(T_base_flange, T_cam_board)
        tsai = calibrate_hand_eye(T_base_flange, T_cam_board, "tsai")
        refined = calibrate_hand_eye(
            T_base_flange,
            T_cam_board,
            "refined",
            corners=data["corners"],
            object_points=data["object_points"],
            intrinsics=intr,
        )
        arm.move_joints(q_start)
        st = run_stereo_calibration_sim(cell, n_stereo_views, g, calibrate_intrinsics=True, progress=progress)
        stereo = st.stereo
        reg: RegistrationRun | None = None
        if registration_route == "paper":
            reg = run_registration_sim(
                cell,
                refined.T_flange_cam,
                stereo,
                n_registration_views,
                g,
                d if out_dir is not None else None,
                intrinsics=intr,
                hand_eye_covariance=refined.covariance,
                session_dir=d / "registration_session",
                progress=progress,
            )
    finally:
        arm.move_joints(q_start)
        if tmp is not None:
            tmp.cleanup()
    truth = cell.truth
    K, Kt = intr.K, cell.eye_in_hand.intrinsics.K
    e_tsai = errors_vs_truth(tsai, truth.T_flange_cam)
    e_ref = errors_vs_truth(refined, truth.T_flange_cam)
    registration: RegistrationResult | AXZBResult = st.axzb if reg is None else reg.result
    e_reg = (st.axzb_error_mm, st.axzb_error_deg) if reg is None else (reg.error_mm, reg.error_deg)
    errors = SimCellErrors(
        *e_tsai,
        *e_ref,
        *e_reg,
        st.baseline_error_mm,
        st.rotation_error_deg,
        float(abs(K[0, 0] - Kt[0, 0])),
        float(np.hypot(*(K[:2, 2] - Kt[:2, 2]))),
    )
    files: dict[str, Path] = {}
    sessions: dict[str, Path] = {}
    if out_dir is not None:
        he = write_handeye_outputs(refined, d, extra={"robot": "sim", "error_vs_truth_mm": round(e_ref[0], 4)})
        left, right = save_stereo_camera_info(d / "stereo", stereo)
        ext = save_pose_yaml(d / "stereo" / "extrinsics.yaml", stereo.T_right_left, "right", "left")
        files = {
            "handeye": he["yaml"],
            "handeye_residuals": he["plot"],
            "wrist_camera_info": save_camera_info(d / "wrist.yaml", intr, "wrist"),
            "stereo_left": left,
            "stereo_right": right,
            "stereo_extrinsics": ext,
            "registration": reg.files["yaml"] if reg is not None else _save_axzb(d, st.axzb, e_reg[0]),
        }
        sessions = {"handeye": session.directory}
        if reg is not None:
            sessions["registration"] = d / "registration_session"
    return SimCellCalibration(
        refined.T_flange_cam,
        tsai,
        refined,
        wrist,
        stereo,
        st,
        registration,
        stats,
        quality,
        errors,
        files,
        sessions,
        time.perf_counter() - t0,
        registration_route,
    )


def _save_axzb(d: Path, axzb: AXZBResult, error_mm: float) -> Path:
    """``registration.yaml`` of the ``AX = ZB`` route (as ``scripts/register_stereo.py --route axzb`` writes it on the
    cell), with its residuals and the board's mounting found with it."""
    return save_pose_yaml(
        d / "registration.yaml",
        axzb.T_base_stereo,
        "base_link",
        "stereo",
        method=f"AX=ZB ({axzb.method}), board carried by the gripper (the stereo calibration's views)",
        residual_rms_mm=round(axzb.spread_mm, 4),
        residual_rms_deg=round(axzb.spread_deg, 5),
        T_flange_board=pose_to_dict(axzb.T_flange_board),
        robot="sim",
        error_vs_truth_mm=round(error_mm, 4),
    )


# ------------------------------------------------------------------------------------------ Table IV
def handeye_trial_sim(
    k: int, *, seed: int, n_poses: int, method: str, water: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Trial ``k`` of :func:`run_handeye_trials_sim`: ``(T_flange_cam estimate, truth)`` (4, 4) of a calibration of a
    fresh cell of ``seed`` from ``n_poses`` poses planned with ``default_rng([seed, k])``: a function of its
    arguments alone, so that it gives the same answer in any process."""
    cell = make_lab_cell(seed=seed, water=water)
    with tempfile.TemporaryDirectory(prefix="handeye-trial-") as d:
        run = run_handeye_sim(cell, n_poses, method, np.random.default_rng([seed, k]), d)
    return run.result.T_flange_cam, cell.truth.T_flange_cam


def run_handeye_trials_sim(
    n_trials: int,
    n_poses: int = 20,
    *,
    seed: int = 0,
    method: str = "refined",
    water: str = "air",
    progress: bool = False,
    batch: BatchOptions | None = None,
) -> TrialStats:
    """The paper's Table IV experiment on the simulated cell: ``n_trials`` independent calibrations of the same
    cell (same hidden mounting), each from ``n_poses`` freshly planned poses (:func:`handeye_trial_sim`).

    ``batch``: where the trials run (:func:`robots.parallel.batch_map`: worker processes or a Ray cluster; default
    in this process); each trial has its own seed, so the statistics are the same wherever they ran."""
    opts = batch or BatchOptions(workers=1, progress=progress, desc="trials")
    solve = functools.partial(handeye_trial_sim, seed=seed, n_poses=n_poses, method=method, water=water)
    results = list(batch_map(solve, range(n_trials), opts, label=lambda i, k: f"trial {k}"))
    return run_trials(n_trials, lambda k, _: results[k], np.random.default_rng(seed), method=method, n_poses=n_poses)
