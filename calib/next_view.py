"""Next-best view for an eye-in-hand calibration: which candidate pose most reduces the predicted uncertainty.

Convention: ``T_base_flange`` (N, 4, 4) and ``T_cam_board`` (N, 4, 4) of the views taken, ``candidates`` (M, 4, 4)
flange poses the arm can reach within its limits (the caller plans them, e.g. with
:func:`calib.capture.plan_visible_views` and FK); lengths in metres.

Each candidate is kept only when the board outline, predicted through the current ``T_flange_cam`` and
``T_base_board``, lies ``margin_px`` inside the image (:func:`calib.capture.predicted_in_image`). Its value is the
covariance of ``T_flange_cam`` predicted with it added (:func:`calib.handeye.predict_covariance`), scored as
``max(bound_mm / target_mm, bound_deg / target_deg)``: each bound is the radius the 3-D error (translation, rotation)
stays within with probability ``confidence`` under that covariance (:meth:`calib.handeye.Covariance.bounds`), so a
target means what a user reads in it: "within 0.5 mm of the truth, 95 % sure". The calibration is done when the
current prediction meets both targets with at least ``min_poses`` views.

Before any view is taken, :func:`choose_views` plans a whole set the same way (a greedy optimal design): from the
nominal mounting and board pose and the noise one expects, it adds one candidate at a time, each the one that
brings the predicted error nearest its target. What it buys is spread where the hand-eye translation needs it:
with the robot's translation noise dominant, each axis of ``T_flange_cam``'s translation is seen only through
rotations about the other two (``t_Y = R_i t_X + ...``: the information on ``t_X`` is
``sum_i (R_i - R_mean)^T (R_i - R_mean) / s^2``), so a set needs large rolls about the optical axis and tilts at
the edge of the visible cap, in every direction; random views from the same candidates fill the cap's middle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib.capture import predicted_in_image
from calib.handeye import (
    Covariance,
    HandEyeResult,
    covariances_of_X,
    error_bound,
    joint_view_covariances,
    predict_covariance,
    view_information,
)
from robots.camera import CameraIntrinsics
from robots.frames import as_Ts, inv_T

if TYPE_CHECKING:
    from robots.kinematics import ArmModel

__all__ = ["NextViewOptions", "ViewProposal", "choose_views", "propose_next_view"]


@dataclass(frozen=True)
class NextViewOptions:
    """Targets and visibility margin of :func:`propose_next_view`.

    ``target_mm`` / ``target_deg``: the error norms of ``T_flange_cam`` (translation, rotation) to stay under,
    each with probability ``confidence`` as predicted from the covariance (:meth:`calib.handeye.Covariance.bounds`;
    0.5: the median error); ``margin_px``: free image border around the predicted board outline; ``min_poses``:
    never done with fewer.
    """

    target_mm: float = 0.5  # mm, issue 16's target
    target_deg: float = 0.05  # deg, issue 16's target
    margin_px: float = 20.0  # px; tuned on: the synthetic eye-in-hand sets (640x480, the nominal mounting known)
    confidence: float = 0.95  # the error norm stays under the target with this probability (of a Gaussian error)
    # views below which the noise estimate itself is too uncertain to stop on (8 views: 36 residual dof);
    # tuned on: scripts/bench_next_view.py (4-6 views stopped early with errors 5-10x the target)
    min_poses: int = 8


@dataclass(frozen=True)
class ViewProposal:
    """``index`` of the best candidate (-1 when none is visible), the covariance ``now`` and ``after`` adding it
    (None when none), ``reached``: ``now`` already meets the targets, ``visible``: how many candidates qualified."""

    index: int
    now: Covariance
    after: Covariance | None
    reached: bool
    visible: int

    def format(self, options: NextViewOptions | None = None) -> str:
        """One line: the predicted error bounds now and after the proposed view, at ``options.confidence``."""
        o = options or NextViewOptions()
        p = f"{100 * o.confidence:g} %"
        mm, deg = self.now.bounds(o.confidence)
        head = f"predicted {p} bound now {mm:.3f} mm / {deg:.4f} deg (target {o.target_mm} mm / {o.target_deg} deg)"
        if self.reached:
            return head + ": reached"
        if self.after is None:
            return head + ": no visible candidate left"
        mm, deg = self.after.bounds(o.confidence)
        return head + f"; next view #{self.index}: {mm:.3f} mm / {deg:.4f} deg"


def _scores(cov: NDArray[np.float64], o: NextViewOptions) -> NDArray[np.float64]:
    """(F,) the predicted error bound over its target, the worse of translation and rotation (done at <= 1), of
    covariances ``cov`` (F, 6, 6) of ``T_flange_cam`` (:class:`calib.handeye.Covariance`'s terms, metres)."""
    mm = 1000.0 * error_bound(cov[:, 3:, 3:], o.confidence)
    deg = np.degrees(error_bound(cov[:, :3, :3], o.confidence))
    return np.maximum(mm / o.target_mm, deg / o.target_deg)


def _score(c: Covariance, o: NextViewOptions) -> float:
    return float(_scores(c.cov[None], o)[0])


def propose_next_view(
    result: HandEyeResult,
    T_base_flange: ArrayLike,
    T_cam_board: ArrayLike,
    candidates: ArrayLike,
    object_points: ArrayLike,
    intrinsics: CameraIntrinsics,
    options: NextViewOptions | None = None,
    *,
    joints: ArrayLike | None = None,
    candidate_joints: ArrayLike | None = None,
    arm: ArmModel | None = None,
) -> ViewProposal:
    """The candidate flange pose (M, 4, 4) whose view most reduces the predicted uncertainty (module docstring).

    ``result`` is a corner-based :func:`calib.handeye.calibrate_hand_eye` result on ``T_base_flange`` /
    ``T_cam_board``; ``object_points`` (K, 3) m the board's corners: all must be predicted ``margin_px`` inside
    the image, and they are what the view's information is computed from. ``joints`` (N, nq) rad,
    ``candidate_joints`` (M, nq) rad (the candidates' IK) and ``arm``: with a result solved with the joints whose
    noise is the joint model, each view is priced under its own joints' covariance
    (:func:`calib.handeye.predict_covariance`).
    Raises ``ValueError`` as :func:`calib.handeye.predict_covariance`.
    """
    o = options or NextViewOptions()
    C = as_Ts(candidates, "candidates") if len(np.asarray(candidates)) else np.empty((0, 4, 4))
    P = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    T_cam_board_pred = inv_T(result.T_flange_cam) @ inv_T(C) @ result.T_base_board
    visible: NDArray[np.int64] = np.array(
        [k for k in range(len(C)) if predicted_in_image(intrinsics, T_cam_board_pred[k], P, o.margin_px)], dtype=int
    )
    qc = None if candidate_joints is None else np.asarray(candidate_joints, dtype=np.float64)[visible]
    now, after = predict_covariance(
        result, T_base_flange, T_cam_board, C[visible], P, intrinsics, joints=joints, candidate_joints=qc, arm=arm
    )
    reached = _score(now, o) <= 1.0 and len(result.used) >= o.min_poses
    if not len(visible):
        return ViewProposal(-1, now, None, reached, 0)
    best = int(np.argmin(_scores(np.array([c.cov for c in after]), o)))
    return ViewProposal(int(visible[best]), now, after[best], reached, len(visible))


def _visible(
    candidates: NDArray[np.float64], X: NDArray, Y: NDArray, P: NDArray, intrinsics: CameraIntrinsics, margin_px: float
) -> NDArray[np.int64]:
    T_cam_board = inv_T(X) @ inv_T(candidates) @ Y
    return np.array(
        [k for k in range(len(candidates)) if predicted_in_image(intrinsics, T_cam_board[k], P, margin_px)], dtype=int
    )


def choose_views(
    candidates: ArrayLike,
    n: int,
    T_flange_cam: ArrayLike,
    T_base_board: ArrayLike,
    object_points: ArrayLike,
    intrinsics: CameraIntrinsics,
    *,
    robot_sigma_m: float = 1e-3,
    robot_sigma_rad: float = np.radians(0.02),
    pixel_sigma_px: float = 0.2,
    options: NextViewOptions | None = None,
    candidate_joints: ArrayLike | None = None,
    arm: ArmModel | None = None,
    joint_sigma_rad: float = np.radians(0.1),
) -> NDArray[np.int64]:
    """Indices (n,) into ``candidates`` (M, 4, 4) flange poses (reachable, within limits: the caller's) of a
    hand-eye capture plan chosen before any view is taken (module docstring), in the order chosen.

    ``T_flange_cam`` / ``T_base_board`` (4, 4): the nominal mounting and board pose (a few mm and degrees off
    change the plan little: it depends on the geometry); ``object_points`` (K, 3) m the board's corners, all of
    which a candidate must show ``options.margin_px`` inside the image; ``robot_sigma_m`` / ``robot_sigma_rad`` /
    ``pixel_sigma_px``: the noise to plan for, 1 sigma per axis (defaults: a real arm's millimetre, issue 16).
    With ``arm`` (its model) and ``candidate_joints`` (M, nq) rad (the candidates' IK) the robot's noise is planned
    in joint space instead: ``joint_sigma_rad`` per joint through each view's Jacobian
    (:func:`calib.handeye.joint_view_covariances`; 0.1 deg is about 1 mm per axis at the cell's UR5 flange), with
    ``robot_sigma_m`` / ``robot_sigma_rad`` unused, as the refinement weights the views when it is given the
    joints. Each step adds the candidate whose predicted covariance scores best (:func:`propose_next_view`'s score).

    Raises
    ------
    ValueError
        ``n`` < 1, fewer than ``n`` candidates show the whole board, or the joints as
        :func:`calib.handeye.joint_view_covariances` (one of ``arm`` / ``candidate_joints`` alone, a wrong shape,
        FK that misses the candidates).
    """
    o = options or NextViewOptions()
    if n < 1:
        raise ValueError(f"n must be at least 1 view, got {n}")
    X = np.asarray(T_flange_cam, dtype=np.float64)
    Y = np.asarray(T_base_board, dtype=np.float64)
    C = as_Ts(candidates, "candidates")
    P = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    vis = _visible(C, X, Y, P, intrinsics, o.margin_px)
    if len(vis) < n:
        raise ValueError(
            f"only {len(vis)} of {len(C)} candidates show the whole board, {n} views asked for; plan more candidates "
            "or a wider spread"
        )
    L = 1.0  # metres: the perturbation units of the information below
    robot_cov = None
    if arm is not None or candidate_joints is not None:
        q = None if candidate_joints is None else np.asarray(candidate_joints, dtype=np.float64)[vis]
        robot_cov = joint_view_covariances(C[vis], q, arm, joint_sigma_rad, 0.0, L)
    info = view_information(
        X, Y, C[vis], P, intrinsics, robot_sigma_m, robot_sigma_rad, pixel_sigma_px, L, robot_cov=robot_cov
    )
    # a weak prior (1 rad, 1 data scale) keeps the first few steps, whose information is rank-deficient, finite
    total = np.eye(12)
    free = np.ones(len(vis), dtype=bool)
    chosen = []
    for _ in range(n):
        cov = np.linalg.inv(total + info[free])[:, :6, :6]  # (F, 6, 6) in perturbation units
        k = int(np.flatnonzero(free)[int(np.argmin(_scores(covariances_of_X(X, cov, L), o)))])
        chosen.append(int(vis[k]))
        total = total + info[k]
        free[k] = False
    return np.array(chosen, dtype=int)
