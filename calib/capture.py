"""Calibration capture on a robot: where to look from, and the one loop that takes the samples.

:func:`plan_view_poses` spreads camera poses around a board (eye-in-hand), :func:`plan_visible_views` turns such
directions into a short-move tour of joint targets whose predicted view holds the whole board (the real arm),
:func:`plan_board_poses` board poses in
front of a fixed camera (eye-to-hand: the board on the flange), :func:`plan_joint_targets` turns flange targets into
joint targets, :func:`tour_joint_targets` orders them in short moves and :func:`limit_joint_moves` caps how far each
move and the whole plan turn a joint (:func:`plan_short_moves`: both). :func:`capture`
visits them: move -> settle -> grab -> find the board -> record, appending each
sample to a :class:`calib.session.Session` as it is taken (so a crash loses nothing). What "find the board"
records is a *measure* (images by name -> sample fields, raising :class:`calib.board.BoardNotFoundError` when
the board is not seen): :func:`measure_board_pose` (hand-eye: eye-in-hand, or eye-to-hand with the fixed camera's
image; the sample then holds ``T_base_flange`` and the board on the flange in the fixed camera, ``T_cam_board``,
which :func:`calib.session.solve_eye_to_hand_session` solves), :func:`measure_corners` (intrinsics),
:func:`measure_stereo_corners` (stereo calibration), :func:`measure_registration` (stereo-to-base registration).

The loop takes a :class:`robots.driver.RobotDriver` and :class:`robots.camera.Camera` /
:class:`robots.camera.StereoCamera`, so the same code runs on the real arm and on the simulated cell.
Poses ``T_a_b`` (4, 4) map points in b to a; lengths in metres, angles in radians unless named ``_deg``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm

from calib.board import Board, BoardNotFoundError, board_pose, detect_board
from calib.camera import StereoCalibration
from calib.registration import stereo_board_pose
from calib.session import Session
from robots.camera import Camera, CameraIntrinsics, StereoCamera, project_points
from robots.driver import JointLimits, LimitError, RobotDriver, WorkspaceLimits
from robots.frames import inv_T, look_at
from robots.kinematics import ArmModel, IKOptions, UnreachableError

__all__ = [
    "CaptureStats",
    "JointTargets",
    "ViewPlan",
    "ViewPlanOptions",
    "Measure",
    "board_outline",
    "capture",
    "limit_joint_moves",
    "measure_board_pose",
    "measure_corners",
    "measure_registration",
    "measure_stereo_corners",
    "plan_board_poses",
    "plan_joint_targets",
    "plan_short_moves",
    "plan_view_poses",
    "plan_visible_views",
    "predicted_in_image",
    "tour_joint_targets",
    "within_reach",
]

JointTargets = Sequence[tuple[int, NDArray[np.float64] | None]]
"""(plan index, joint target (6,) rad or None when unreachable), in the order to visit."""

Measure = Callable[[Mapping[str, NDArray[np.uint8]]], dict[str, Any]]
"""Images by name -> the sample's fields; raises :class:`calib.board.BoardNotFoundError` when the board is not seen."""


# ------------------------------------------------------------------------------------------ planning
def plan_view_poses(
    T_base_board: ArrayLike,
    board_center: ArrayLike,
    n: int,
    rng: np.random.Generator,
    *,
    distance_m: tuple[float, float] = (0.3, 0.5),
    max_tilt_deg: float = 35.0,
    max_roll_deg: float = 40.0,
) -> NDArray[np.float64]:
    """``n`` camera poses ``T_base_cam`` (n, 4, 4) looking at the board from a spread of directions.

    ``board_center`` (3,) m is in the board frame. Directions are spread over a cap of half-angle
    ``max_tilt_deg`` around the board normal on its printed side (a golden-angle spiral, jittered by ``rng``),
    distances uniform in ``distance_m``, and rolls about the optical axis uniform in ±``max_roll_deg``: both
    tilts and rolls, so the motion axes are well spread.
    """
    T_bb = np.asarray(T_base_board, dtype=np.float64)
    c_base = T_bb[:3, :3] @ np.asarray(board_center, dtype=np.float64) + T_bb[:3, 3]
    normal = -T_bb[:3, 2]  # the board's z points into the board; the camera sits on the -z side
    a = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    out = np.empty((n, 4, 4))
    golden = np.pi * (3.0 - np.sqrt(5.0))
    for k in range(n):
        frac = (k + 0.5 + rng.uniform(-0.3, 0.3)) / n
        tilt = np.radians(max_tilt_deg) * np.sqrt(np.clip(frac, 0.0, 1.0))
        az = k * golden + rng.uniform(-0.2, 0.2)
        d = np.cos(tilt) * normal + np.sin(tilt) * (np.cos(az) * a + np.sin(az) * b)
        dist = rng.uniform(*distance_m)
        roll = np.radians(rng.uniform(-max_roll_deg, max_roll_deg))
        # image "up" along the board's -y keeps the view upright relative to the board before the roll
        out[k] = look_at(c_base + dist * d, c_base, up=-T_bb[:3, 1], roll=roll)
    return out


def plan_board_poses(
    T_base_cam: ArrayLike,
    board_center: ArrayLike,
    n: int,
    rng: np.random.Generator,
    *,
    distance_m: tuple[float, float] = (0.5, 0.8),
    max_tilt_deg: float = 30.0,
    max_roll_deg: float = 40.0,
) -> NDArray[np.float64]:
    """``n`` board poses ``T_base_board`` (n, 4, 4) in front of a fixed camera ``T_base_cam`` (4, 4), for
    eye-to-hand with the board on the flange (flange targets: ``T_base_board @ inv(T_flange_board)``).

    The same spread as :func:`plan_view_poses` seen from the board: ``T_board_cam`` planned around a board at
    the origin, then ``T_base_board = T_base_cam @ inv(T_board_cam)``; so the board centre (``board_center``
    (3,) m, board frame) is on the optical axis at ``distance_m``, its printed side (-z) towards the camera,
    tilted up to ``max_tilt_deg`` and rolled up to ±``max_roll_deg``. Defaults: a 9x6 board of 30 mm squares
    fills a third to half of a 640 px wide image at f = 600 px.
    """
    T_board_cam = plan_view_poses(
        np.eye(4), board_center, n, rng, distance_m=distance_m, max_tilt_deg=max_tilt_deg, max_roll_deg=max_roll_deg
    )
    return np.asarray(T_base_cam, dtype=np.float64) @ inv_T(T_board_cam)


def plan_joint_targets(
    model: ArmModel,
    T_base_flange_targets: NDArray[np.float64],
    q_start: ArrayLike,
    *,
    check: Callable[[NDArray[np.float64]], bool] | None = None,
    chain_seeds: bool = True,
) -> list[tuple[int, NDArray[np.float64] | None]]:
    """IK for each flange target (n, 4, 4): each seeded with the previous solution (``chain_seeds``: short moves in
    plan order), or every one with ``q_start`` (6,) rad (``chain_seeds=False``: all in ``q_start``'s arm
    configuration, for :func:`tour_joint_targets` to order).

    Returns (plan index, q (6,) rad or None when unreachable or refused by ``check``) for every target.
    """
    out: list[tuple[int, NDArray[np.float64] | None]] = []
    q0 = np.asarray(q_start, dtype=np.float64)
    q_prev = q0
    for k, T in enumerate(T_base_flange_targets):
        try:
            q = model.ik(T, "flange", q_near=q_prev)
        except (UnreachableError, ValueError):
            out.append((k, None))
            continue
        if check is not None and not check(q):
            out.append((k, None))
            continue
        out.append((k, q))
        q_prev = q if chain_seeds else q0
    return out


def within_reach(
    model: ArmModel, limits: JointLimits, workspace: WorkspaceLimits, tool_frame: str | None = None
) -> Callable[[NDArray[np.float64]], bool]:
    """``q -> bool`` for :func:`plan_joint_targets`' ``check``: ``q`` (6,) rad within the joint position ``limits``
    and ``tool_frame`` (default the flange) inside the ``workspace`` box (:meth:`robots.driver.WorkspaceLimits.check`,
    the driver's own test, so a kept target is one the driver accepts)."""
    frame = tool_frame or model.flange_frame

    def ok(q: NDArray[np.float64]) -> bool:
        try:
            limits.check_position(q, "q")
            workspace.check(model.fk(q, frame)[:3, 3], "tool")
        except ValueError:
            return False
        return True

    return ok


def tour_joint_targets(
    targets: JointTargets,
    q_start: ArrayLike,
    *,
    max_joint_step_rad: float,
    lead: int | None = None,
) -> list[tuple[int, NDArray[np.float64] | None]]:
    """The order of visit with short moves: a nearest-neighbour tour from ``q_start`` (6,) rad, each step to the
    remaining target whose largest single joint change is smallest.

    The plan decides WHICH views come first, the tour only their order: while any of the first ``lead`` reachable
    targets in plan order (all when None) is left within ``max_joint_step_rad``, the tour goes to the nearest of
    those; then on through the others. So a capture that stops after ``lead`` samples gets the views the plan
    would have given, in a short-move order. The tour ends when every remaining target is more than
    ``max_joint_step_rad`` away; those follow as None, and so do the unreachable (None) ones, with their plan
    indices. Joint values are compared as given (IK seeded near ``q_start`` returns the nearest equivalents; see
    :func:`limit_joint_moves` for the whole-turn unwinding and the final check).
    """
    q_prev = np.asarray(q_start, dtype=np.float64)
    reach = [(k, np.asarray(q, dtype=np.float64)) for k, q in targets if q is not None]
    n_lead = len(reach) if lead is None else max(0, int(lead))
    left = dict(reach)
    first = {k for k, _ in reach[:n_lead]}
    out: list[tuple[int, NDArray[np.float64] | None]] = []
    while left:
        step = {k: float(np.max(np.abs(q - q_prev))) for k, q in left.items()}
        near = [k for k in left if step[k] <= max_joint_step_rad]
        if not near:
            break
        pool = [k for k in near if k in first] or near
        k = min(pool, key=step.__getitem__)
        q_prev = left.pop(k)
        out.append((k, q_prev))
    out += [(k, None) for k in left]
    out += [(k, None) for k, q in targets if q is None]
    return out


def limit_joint_moves(
    targets: JointTargets,
    q_start: ArrayLike,
    limits: JointLimits,
    *,
    max_joint_step_rad: float,
    max_turn_rad: float = 2 * np.pi,
    why: Callable[[int, str], None] | None = None,
) -> list[tuple[int, NDArray[np.float64] | None]]:
    """Joint targets whose moves stay short: each target first re-planned to its nearest equivalent, then capped.

    A revolute joint at ``q_j + 2 pi m`` puts the arm in the same pose, so each target's joints are moved by whole
    turns, within ``limits``, to the value nearest the previous kept target (``q_start`` (6,) rad for the first).
    A target is then dropped (None; ``why(plan index, reason)`` is told) when a joint would still change by more than
    ``max_joint_step_rad`` in its move, or end more than ``max_turn_rad`` (default one revolution) from ``q_start``
    (no cable wind-up). Dropped targets do not become the "previous" one. Returns (plan index, q or None) in order.
    """
    q_prev = np.asarray(q_start, dtype=np.float64)
    q0 = q_prev.copy()
    lo, hi = np.asarray(limits.lower, dtype=np.float64), np.asarray(limits.upper, dtype=np.float64)
    turns = np.arange(-2, 3) * 2 * np.pi  # candidate whole-turn offsets (a UR joint spans at most two turns)
    out: list[tuple[int, NDArray[np.float64] | None]] = []
    for k, q in targets:
        if q is None:
            out.append((k, None))
            continue
        cand = np.asarray(q, dtype=np.float64)[:, None] + turns[None, :]  # (6, 5)
        ok = (cand >= lo[:, None]) & (cand <= hi[:, None])
        cost = np.where(ok, np.abs(cand - q_prev[:, None]), np.inf)
        q_new = np.asarray(q, dtype=np.float64).copy()
        has = np.isfinite(cost).any(axis=1)
        q_new[has] = cand[has, np.argmin(cost[has], axis=1)]
        step, turn = np.abs(q_new - q_prev), np.abs(q_new - q0)
        reason = ""
        if np.max(step) > max_joint_step_rad:
            j = int(np.argmax(step))
            cap = np.degrees(max_joint_step_rad)
            reason = f"joint {j + 1} would turn {np.degrees(step[j]):.1f} deg in one move > {cap:.1f} deg"
        elif np.max(turn) > max_turn_rad:
            j = int(np.argmax(turn))
            reason = (f"joint {j + 1} would end {np.degrees(turn[j]):.1f} deg from where it started "
                      f"> {np.degrees(max_turn_rad):.1f} deg")  # fmt: skip
        if reason:
            if why is not None:
                why(k, reason)
            out.append((k, None))
            continue
        out.append((k, q_new))
        q_prev = q_new
    return out


def plan_short_moves(
    targets: JointTargets,
    q_start: ArrayLike,
    limits: JointLimits,
    *,
    max_joint_step_rad: float,
    max_turn_rad: float = 2 * np.pi,
    lead: int | None = None,
    why: Callable[[int, str], None] | None = None,
) -> list[tuple[int, NDArray[np.float64] | None]]:
    """Joint targets (plan index, q (6,) rad or None) in a short-move order that every move keeps under the caps:
    :func:`tour_joint_targets` (the first ``lead`` reachable views first) then :func:`limit_joint_moves` (whole-turn
    unwinding, ``max_joint_step_rad`` per move, ``max_turn_rad`` from ``q_start`` (6,) rad over the plan).
    ``why(plan index, reason)`` is told why each reachable target was dropped."""
    toured = tour_joint_targets(targets, q_start, max_joint_step_rad=max_joint_step_rad, lead=lead)
    if why is not None:
        reachable = {k for k, q in targets if q is not None}
        for k, q in toured:
            if q is None and k in reachable:
                why(k, f"no move to it from the other views stays under {np.degrees(max_joint_step_rad):.1f} deg")
    return limit_joint_moves(toured, q_start, limits, max_joint_step_rad=max_joint_step_rad,
                             max_turn_rad=max_turn_rad, why=why)  # fmt: skip


def predicted_in_image(
    intrinsics: CameraIntrinsics, T_cam_board: ArrayLike, P_board: ArrayLike, margin_px: float
) -> bool:
    """Whether every point ``P_board`` (N, 3) m (board frame), seen through ``T_cam_board`` (4, 4), lies in front
    of the camera and projects (:func:`robots.camera.project_points`) at least ``margin_px`` inside the image."""
    T = np.asarray(T_cam_board, dtype=np.float64)
    P_cam = np.asarray(P_board, dtype=np.float64).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
    if np.any(P_cam[:, 2] <= 1e-3):
        return False
    uv = project_points(intrinsics, P_cam)
    size = np.array([intrinsics.width, intrinsics.height], dtype=np.float64)
    return bool(np.all((uv >= margin_px) & (uv <= size - 1.0 - margin_px)))


@dataclass(frozen=True)
class ViewPlanOptions:
    """Knobs of :func:`plan_visible_views` (eye-in-hand views of a board on a real arm).

    Defaults tuned on: the lab cell (seed 3, 9x6 board of 30 mm squares, 640x480 at f = 600 px) driven through the
    fake UR5 controller, with the rough ``--nominal-cam`` mounting (a few mm and ~4 deg off the truth). The view
    spread (``max_tilt_deg``, ``max_roll_deg``) is the widest that ``scripts/bench_capture_plan.py`` finds safe on
    the UR5, UR5e and UR10e from their home joints: every seed plans the views wanted within the joint limits and the
    joint-step cap of the tour, every planned view sees the whole board through the true mounting, and the views keep
    the distance from the elbow and wrist singularities of the narrower 35 / 40 deg plan. Wider rolls break the tour
    (the last wrist joint then jumps more than the cap between views); wider tilts stretch the UR5's elbow towards its
    singularity. The bench prints the figures behind these limits and the predicted 95 % bound they buy.
    """

    distance_m: tuple[float, float] = (0.3, 0.6)  # camera to board centre, m: the nearest that fits is taken
    distance_step_m: float = 0.02  # m, the distance grid searched per view direction
    max_tilt_deg: float = 50.0  # deg, view directions within this cone around the board normal; tuned on: see above
    max_roll_deg: float = 40.0  # deg, rolls about the optical axis within +-this; tuned on: see above
    margin_px: float = 50.0  # px kept free around the predicted board outline (covers the nominal mounting error)
    max_joint_step_rad: float = np.pi / 2  # rad, the largest joint change of one move in the tour
    # IK seeds per view and distance (robots.kinematics.IKOptions.n_seeds: q_start first, then random ones, which land
    # in other arm configurations); an unreachable view costs them all at every distance of the grid
    ik_seeds: int = IKOptions().n_seeds


@dataclass(frozen=True)
class ViewPlan:
    """What :func:`plan_visible_views` planned: the joint ``targets`` to visit in order (plan index = index of the
    view direction, q (6,) rad), and the view directions dropped, by cause (view-direction indices)."""

    targets: tuple[tuple[int, NDArray[np.float64]], ...]
    directions: int
    not_in_image: tuple[int, ...]  # no distance in the grid puts the whole board inside the image
    unreachable: tuple[int, ...]  # the board fits, but IK (or ``check``) refused every such distance
    over_cap: tuple[int, ...]  # reachable, but no tour step to it stays under the joint-step cap


def plan_visible_views(
    model: ArmModel,
    q_start: ArrayLike,
    T_base_board: ArrayLike,
    P_board: ArrayLike,
    intrinsics: CameraIntrinsics,
    T_flange_cam: ArrayLike,
    n: int,
    rng: np.random.Generator,
    options: ViewPlanOptions | None = None,
    *,
    check: Callable[[NDArray[np.float64]], bool] | None = None,
) -> ViewPlan:
    """Eye-in-hand views that see the whole board, as joint targets in a short-move order.

    ``n`` view directions around the board normal (the spiral, tilts and rolls of :func:`plan_view_poses` about
    the board frame's origin, its centre). Along each direction the nearest distance of the grid
    ``options.distance_m`` whose predicted board outline ``P_board`` (N, 3) m (board frame: include the outer
    squares) lies ``margin_px`` inside the image (:func:`predicted_in_image`, through ``intrinsics`` and the
    nominal mounting ``T_flange_cam`` (4, 4)) and that IK reaches is kept. IK is seeded with ``q_start`` (6,) rad
    for every view, not with the previous solution, so all views stay in ``q_start``'s arm configuration
    (shoulder, elbow and wrist branch: no wrist flips). The views are then visited as a nearest-neighbour tour
    from ``q_start`` in the largest single joint change; the tour ends when the nearest remaining view is more
    than ``options.max_joint_step_rad`` away. ``check(q)`` may refuse a solution (limits, workspace).
    """
    opt = options if options is not None else ViewPlanOptions()
    q0 = np.asarray(q_start, dtype=np.float64)
    T_bb = np.asarray(T_base_board, dtype=np.float64)
    T_cam_flange = inv_T(np.asarray(T_flange_cam, dtype=np.float64))
    c_base = T_bb[:3, 3]
    ik = replace(IKOptions(), n_seeds=opt.ik_seeds)
    # unit-distance views; a view slides along its ray keeping its rotation (it still looks at the centre)
    T_unit = plan_view_poses(
        T_bb, np.zeros(3), n, rng, distance_m=(1.0, 1.0), max_tilt_deg=opt.max_tilt_deg, max_roll_deg=opt.max_roll_deg
    )
    d_lo, d_hi = opt.distance_m
    grid = np.arange(d_lo, d_hi + 0.5 * opt.distance_step_m, opt.distance_step_m)
    not_in_image: list[int] = []
    unreachable: list[int] = []
    found: dict[int, NDArray[np.float64]] = {}
    for k, T1 in enumerate(T_unit):
        ray = T1[:3, 3] - c_base
        fits = False
        for d in grid:
            T_base_cam = T1.copy()
            T_base_cam[:3, 3] = c_base + d * ray
            if not predicted_in_image(intrinsics, inv_T(T_base_cam) @ T_bb, P_board, opt.margin_px):
                continue
            fits = True
            try:
                q = model.ik(T_base_cam @ T_cam_flange, "flange", q_near=q0, options=ik)
            except (UnreachableError, ValueError):
                continue
            if check is None or check(q):
                found[k] = q
                break
        if k not in found:
            (unreachable if fits else not_in_image).append(k)
    toured = tour_joint_targets(list(found.items()), q0, max_joint_step_rad=opt.max_joint_step_rad)
    tour = tuple((k, q) for k, q in toured if q is not None)
    over_cap = tuple(sorted(k for k, q in toured if q is None))
    return ViewPlan(tour, n, tuple(not_in_image), tuple(unreachable), over_cap)


# ------------------------------------------------------------------------------------------ measures
def measure_corners(board: Board, image: str = "camera") -> Measure:
    """The board's ``corners`` (N, 2) px and their ``ids`` (N,) into ``board.object_points()`` in ``image``."""

    def measure(images: Mapping[str, NDArray[np.uint8]]) -> dict[str, Any]:
        d = detect_board(images[image], board)
        return {"corners": d.corners, "ids": d.ids}

    return measure


def board_outline(board: Board) -> NDArray[np.float64]:
    """The corners (4, 3) m, board frame, of the board's outer squares: what a picture must hold for the whole board."""
    P = board.object_points()
    lo, hi = P.min(axis=0) - board.square, P.max(axis=0) + board.square
    return np.array([[x, y, 0.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])


def _whole_board_pose(board: Board, intrinsics: CameraIntrinsics, corners: NDArray, object_points: NDArray):
    """``T_cam_board`` (4, 4) by PnP, refused (:class:`calib.board.BoardNotFoundError`) when the board's outer squares
    leave the picture: the checkerboard finder then snaps the edge row of corners towards the picture's edge (a 0.8 deg
    tilt error at 0.4 m on the lab cell, 20 mm at the stereo pair's 1.3 m), so a cut-off board is no measurement."""
    T = board_pose(intrinsics, corners, object_points)
    if not predicted_in_image(intrinsics, T, board_outline(board), 0.0):
        raise BoardNotFoundError("the board's outer squares leave the picture (cut off): its edge corners are biased")
    return T


def measure_board_pose(board: Board, intrinsics: CameraIntrinsics, image: str = "camera") -> Measure:
    """:func:`measure_corners` plus the board pose ``T_cam_board`` (4, 4) by PnP through ``intrinsics``, in the
    camera whose picture is ``image``: the eye-in-hand camera (the board fixed), or a fixed camera watching the
    board on the flange (eye-to-hand). A board whose outer squares leave the picture is not seen."""

    def measure(images: Mapping[str, NDArray[np.uint8]]) -> dict[str, Any]:
        d = detect_board(images[image], board)
        T_cam_board = _whole_board_pose(board, intrinsics, d.corners, d.object_points)
        return {"corners": d.corners, "ids": d.ids, "T_cam_board": T_cam_board}

    return measure


def measure_stereo_corners(board: Board) -> Measure:
    """The board's corners in both images of a pair: ``corners_left``, ``ids_left``, ``corners_right``,
    ``ids_right`` (images "left" and "right"); not seen unless both cameras see it."""

    def measure(images: Mapping[str, NDArray[np.uint8]]) -> dict[str, Any]:
        dl = detect_board(images["left"], board)
        dr = detect_board(images["right"], board)
        return {"corners_left": dl.corners, "ids_left": dl.ids, "corners_right": dr.corners, "ids_right": dr.ids}

    return measure


def measure_registration(board: Board, intrinsics: CameraIntrinsics, stereo: StereoCalibration) -> Measure:
    """The board in the eye-in-hand camera and the stereo pair at once (images "eye_in_hand", "left", "right"):
    ``T_cam_board`` (PnP through ``intrinsics``; not seen when the board's outer squares leave the wrist picture),
    ``T_stereo_board`` in the left camera (both views, through ``stereo``, on the corners both saw) and its
    reprojection RMS ``stereo_rms_px``."""

    def measure(images: Mapping[str, NDArray[np.uint8]]) -> dict[str, Any]:
        try:
            d = detect_board(images["eye_in_hand"], board)
            dl = detect_board(images["left"], board)
            dr = detect_board(images["right"], board)
            _, il, ir = np.intersect1d(dl.ids, dr.ids, return_indices=True)
            T_cam_board = _whole_board_pose(board, intrinsics, d.corners, d.object_points)
            T_stereo_board, rms = stereo_board_pose(stereo, dl.corners[il], dr.corners[ir], dl.object_points[il])
        except ValueError as e:  # too few common corners for a pose counts as not seen
            raise BoardNotFoundError(str(e)) from None
        return {"T_cam_board": T_cam_board, "T_stereo_board": T_stereo_board, "stereo_rms_px": rms}

    return measure


# ------------------------------------------------------------------------------------------ the loop
@dataclass(frozen=True)
class CaptureStats:
    """What a capture loop did: poses planned, those unreachable and those without the board (plan indices),
    the detected samples in the session (``recorded``, including earlier ones of a resumed session), and the
    detected samples of this run as recorded (``samples``: plain dicts, arrays as numpy)."""

    planned: int
    unreachable: tuple[int, ...]
    not_detected: tuple[int, ...]
    recorded: int
    samples: tuple[dict[str, Any], ...] = field(default=(), repr=False)


def capture(
    arm: RobotDriver,
    cameras: Mapping[str, Camera],
    measure: Measure,
    joint_targets: JointTargets,
    session: Session | None = None,
    *,
    stereo: StereoCamera | None = None,
    n_wanted: int | None = None,
    settle_s: float = 0.0,
    after_move: Callable[[], None] | None = None,
    progress: bool = False,
) -> CaptureStats:
    """Visit ``joint_targets``; at each: move, wait ``settle_s`` s, grab, find the board, record the sample.

    Each sample holds the plan index, the joint positions ``q`` (6,) rad and ``T_base_flange`` (4, 4) as
    REPORTED by the robot after the move, the first image's ``stamp`` (s), ``detected``, and the fields of
    ``measure`` (or the ``reason`` it was not seen). ``cameras``: name -> camera, grabbed in order, each image
    under its name; ``stereo``: a pair grabbed after them, images "left" and "right". Samples are appended to
    ``session`` (when given) as taken, with their images, the board-less ones too so the log is complete.
    ``after_move`` runs after each move, before the grab. Unreachable targets (None, or refused with
    :class:`robots.driver.LimitError`) are skipped. Stops once ``n_wanted`` samples (counting those already in
    ``session``) have the board.
    """
    unreachable: list[int] = []
    missed: list[int] = []
    taken: list[dict[str, Any]] = []
    got = sum(1 for s in session.samples if s.get("detected")) if session is not None else 0
    for k, q in tqdm(joint_targets, desc="poses", disable=not progress):
        if n_wanted is not None and got >= n_wanted:
            break
        if q is None:
            unreachable.append(k)
            continue
        try:
            arm.move_joints(q)
        except LimitError:
            unreachable.append(k)
            continue
        if settle_s > 0:
            time.sleep(settle_s)
        if after_move is not None:
            after_move()
        rec: dict[str, Any] = {"plan_index": k, "q": arm.joint_positions(), "T_base_flange": arm.flange_pose()}
        images: dict[str, NDArray[np.uint8]] = {}
        stamps: list[float] = []
        for name, camera in cameras.items():
            frame = camera.grab()
            images[name] = frame.image
            stamps.append(frame.timestamp)
        if stereo is not None:
            pair = stereo.grab()
            images["left"], images["right"] = pair.left.image, pair.right.image
            stamps.append(pair.timestamp)
        rec["stamp"] = stamps[0] if stamps else None
        try:
            rec.update(detected=True, **measure(images))
            got += 1
            taken.append(rec)
        except BoardNotFoundError as e:
            rec.update(detected=False, reason=str(e))
            missed.append(k)
        if session is not None:
            session.append(rec, images)
    return CaptureStats(len(joint_targets), tuple(unreachable), tuple(missed), got, tuple(taken))
