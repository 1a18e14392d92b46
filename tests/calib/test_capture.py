"""calib.capture's view planning for a real arm: every planned view sees the whole board, moves stay short.

A 9x6 board of 30 mm squares lies face up at (0.45, 0.45, 0) m in front of a UR5 at its home joints; the camera
is 640x480 at f = 600 px on the nominal mounting of the lab cell (6 cm off the flange axis, 3.5 cm forward).
"""

from __future__ import annotations

import numpy as np
import pytest
from script_module import load_script

from calib.board import Checkerboard
from calib.capture import ViewPlan, ViewPlanOptions, limit_joint_moves, plan_visible_views, predicted_in_image
from robots.camera import CameraIntrinsics
from robots.frames import T_from_translation_rotvec, inv_T, make_T
from robots.kinematics import HOME_Q, ArmModel

INTR = CameraIntrinsics(np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]]), 640, 480, np.zeros(5))
T_FLANGE_CAM = make_T(np.eye(3), [0.0, -0.06, 0.035])
T_BASE_BOARD = make_T(np.diag([1.0, -1.0, -1.0]), [0.45, 0.45, 0.0])  # face up, its origin at the board centre


def _outline(board: Checkerboard) -> np.ndarray:
    """The outer squares' corners (4, 3) m about the board centre (what the picture must hold)."""
    P = board.object_points()
    lo, hi = P.min(axis=0) - board.square, P.max(axis=0) + board.square
    c = P.mean(axis=0)
    return np.array([[x, y, 0.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]) - np.array([c[0], c[1], 0.0])


OUTLINE = _outline(Checkerboard(9, 6, 0.03))


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.ur5()


@pytest.fixture(scope="module")
def plan(arm: ArmModel) -> ViewPlan:
    return plan_visible_views(arm, HOME_Q, T_BASE_BOARD, OUTLINE, INTR, T_FLANGE_CAM, 24, np.random.default_rng(3))


def _T_cam_board(arm: ArmModel, q: np.ndarray, T_flange_cam: np.ndarray) -> np.ndarray:
    return inv_T(arm.fk(q, "flange") @ T_flange_cam) @ T_BASE_BOARD


def test_predicted_in_image_smoke_and_degenerate() -> None:
    T_front = make_T(np.eye(3), [0.0, 0.0, 0.6])  # the board 0.6 m straight ahead, facing the camera
    assert predicted_in_image(INTR, T_front, OUTLINE, 50.0)
    assert not predicted_in_image(INTR, make_T(np.eye(3), [0.0, 0.0, 0.25]), OUTLINE, 0.0)  # too close: overflows
    assert not predicted_in_image(INTR, make_T(np.eye(3), [0.0, 0.0, -0.6]), OUTLINE, 0.0)  # behind the camera
    assert not predicted_in_image(INTR, make_T(np.eye(3), [0.3, 0.0, 0.6]), OUTLINE, 0.0)  # off to the side


def test_every_planned_view_sees_the_whole_board_with_the_margin(arm: ArmModel, plan: ViewPlan) -> None:
    margin = ViewPlanOptions().margin_px
    # a third survive at the least (the rest: out of the UR5's reach at 50 deg tilts, or over the tour's cap): the
    # real arm plans 3 directions per view wanted
    assert len(plan.targets) >= plan.directions // 3
    for _, q in plan.targets:
        assert predicted_in_image(INTR, _T_cam_board(arm, q, T_FLANGE_CAM), OUTLINE, margin)


def test_the_margin_covers_a_mounting_error(arm: ArmModel, plan: ViewPlan) -> None:
    # a true mounting 5 mm and 3 deg off the nominal one, the size of the lab cell's error, still sees the board
    dT = T_from_translation_rotvec(np.array([0.003, -0.003, 0.003]), np.radians([1.7, -1.7, 1.7]))
    for _, q in plan.targets:
        assert predicted_in_image(INTR, _T_cam_board(arm, q, T_FLANGE_CAM @ dT), OUTLINE, 0.0)


def test_tour_moves_stay_under_the_cap_and_in_one_arm_configuration(plan: ViewPlan) -> None:
    cap = ViewPlanOptions().max_joint_step_rad
    q_prev = HOME_Q
    for _, q in plan.targets:
        assert np.max(np.abs(q - q_prev)) <= cap
        assert np.sign(q[4]) == np.sign(HOME_Q[4])  # wrist 2 keeps its sign: no wrist flip
        q_prev = q


def test_plan_accounts_for_every_direction(plan: ViewPlan) -> None:
    idx = [k for k, _ in plan.targets] + [*plan.not_in_image, *plan.unreachable, *plan.over_cap]
    assert sorted(idx) == list(range(plan.directions))


def test_a_board_that_never_fits_plans_nothing(arm: ArmModel) -> None:
    huge = 10.0 * OUTLINE  # 3 m x 2 m: no distance in the grid fits it
    p = plan_visible_views(arm, HOME_Q, T_BASE_BOARD, huge, INTR, T_FLANGE_CAM, 6, np.random.default_rng(0))
    assert p.targets == () and len(p.not_in_image) == 6


# ------------------------------------------------------------------------------- the cap on every capture plan


def _moves(q_start: np.ndarray, targets) -> tuple[np.ndarray, float]:
    """The largest joint change of each move (deg) visiting ``targets`` in order from ``q_start``, and the furthest
    any joint gets from where it started (deg)."""
    q = np.array([q_start] + [q for _, q in targets if q is not None])
    return np.degrees(np.abs(np.diff(q, axis=0)).max(axis=1)), float(np.degrees(np.abs(q - q[0]).max()))


def _capture_plans():
    """Every capture plan the project makes, as (name, q_start, targets, views wanted), on the simulated cell
    (seed 3, the chain test's; seed 0 passes too: the largest moves 61-89 deg) and on a UR5 at its home joints:
    the cell's hand-eye, intrinsics and stereo calibrations, the real arm's hand-eye views, eye-to-hand
    (calibrate_eye_to_hand.py) and the paper route's registration (register_stereo.py --robot ur)."""
    from calib.sim_cell import SPIRAL_VIEW_PLAN, sim_handeye_targets, sim_stereo_targets

    make_lab_cell = pytest.importorskip("robots.sim.cell").make_lab_cell
    e2h, reg = load_script("calibrate_eye_to_hand"), load_script("register_stereo")
    cap = np.radians(90.0)
    plans = []
    for seed in (3,):
        cell = make_lab_cell(seed)
        q0 = cell.arm.joint_positions()
        plans.append((f"cell {seed} hand-eye", q0, sim_handeye_targets(cell, 20, np.random.default_rng(seed)), 20))
        t = sim_handeye_targets(cell, 15, np.random.default_rng(seed + 3), distance_m=(0.28, 0.6), max_tilt_deg=45.0,
                                plan=SPIRAL_VIEW_PLAN)  # fmt: skip
        plans.append((f"cell {seed} intrinsics", q0, t, 15))
        sp = sim_stereo_targets(cell, 12, np.random.default_rng(seed))
        plans.append((f"cell {seed} stereo", sp.q_hold, sp.targets, 12))
        centre = cell.board.T_base_board @ np.r_[cell.board.board.object_points().mean(axis=0), 1.0]
        plans.append((f"cell {seed} registration (UR path)", q0,
                      reg.plan_registration_views(cell.arm, q0, centre[:3], 6, seed, cap), 6))  # fmt: skip
        board = cell.board.board
        T_fb = e2h.nominal_T_flange_board(board, 0.01)
        T_guess = e2h.look_at(e2h.NOMINAL_EYE, e2h.NOMINAL_AIM)
        cell.arm.move_joints(e2h.holding_pose(cell.arm.model, T_guess, T_fb, board, 0.65, q0))  # the operator's jog
        q_hold, todo, _ = e2h.plan_targets(cell.arm, T_guess, T_fb, board, 45, seed, (0.5, 0.8), 90.0)
        plans.append((f"cell {seed} eye-to-hand", q_hold, todo, 15))
    arm = ArmModel.ur5()
    real = plan_visible_views(arm, HOME_Q, T_BASE_BOARD, OUTLINE, INTR, T_FLANGE_CAM, 30, np.random.default_rng(3))
    plans.append(("UR5 hand-eye views", HOME_Q, limit_joint_moves(real.targets, HOME_Q, arm.limits,
                                                                  max_joint_step_rad=cap), 10))  # fmt: skip
    return plans


@pytest.mark.slow
def test_every_move_of_every_capture_plan_stays_under_the_joint_cap() -> None:
    """The per-move cap of the real arm's planned views (90 deg, ``--max-joint-step-deg``) and no joint more than one
    revolution from where the plan starts, in every capture plan, the simulator's own included (its stereo
    calibration once turned wrist 3 by 7.26 rad in one move); and the cap leaves each plan the views it wants."""
    worst = {}
    for name, q0, targets, wanted in _capture_plans():
        steps, turn = _moves(q0, targets)
        worst[name] = float(steps.max())
        assert steps.max() <= 90.0 + 1e-9, f"{name}: a move turns a joint {steps.max():.1f} deg"
        assert turn <= 360.0 + 1e-9, f"{name}: a joint ends {turn:.1f} deg from where it started"
        assert len(steps) >= wanted, f"{name}: only {len(steps)} of {wanted} views within the cap"
    print({k: round(v, 1) for k, v in worst.items()})
