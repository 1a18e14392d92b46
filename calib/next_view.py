"""Next-best view for an eye-in-hand calibration: which candidate pose most reduces the predicted uncertainty.

Convention: ``T_base_flange`` (N, 4, 4) and ``T_cam_board`` (N, 4, 4) of the views taken, ``candidates`` (M, 4, 4)
flange poses the arm can reach within its limits (the caller plans them, e.g. with
:func:`calib.capture.plan_visible_views` and FK); lengths in metres.

Each candidate is kept only when the board outline, predicted through the current ``T_flange_cam`` and
``T_base_board``, lies ``margin_px`` inside the image (:func:`calib.capture.predicted_in_image`). Its value is the
covariance of ``T_flange_cam`` predicted with it added (:func:`calib.handeye.predict_covariance`), scored as
``max(trans_mm / target_mm, rot_deg / target_deg)`` of the predicted RMS error norms (the sqrt of each block's
trace) times ``sqrt(chi2_3(confidence) / 3)`` (a 95 % bound of a 3-D error norm): the pose that brings the worse of
the two nearest its target. The calibration is done when the current prediction meets both targets with at least
``min_poses`` views.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from calib.capture import predicted_in_image
from calib.handeye import Covariance, HandEyeResult, predict_covariance
from robots.camera import CameraIntrinsics
from robots.frames import as_Ts, inv_T

__all__ = ["NextViewOptions", "ViewProposal", "propose_next_view"]


@dataclass(frozen=True)
class NextViewOptions:
    """Targets and visibility margin of :func:`propose_next_view`.

    ``target_mm`` / ``target_deg``: the error norms of ``T_flange_cam`` to stay under with probability
    ``confidence`` (predicted: the RMS norm times ``sqrt(chi2_3(confidence) / 3)``, 1.62 at 95 %);
    ``margin_px``: free image border around the predicted board outline; ``min_poses``: never done with fewer.
    """

    target_mm: float = 0.5  # mm, issue 16's target
    target_deg: float = 0.05  # deg, issue 16's target
    margin_px: float = 20.0  # px; tuned on: the synthetic eye-in-hand sets (640x480, the nominal mounting known)
    confidence: float = 0.95  # the error norm stays under the target with this probability (chi2, 3 dof)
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
        o = options or NextViewOptions()
        head = (
            f"predicted now {self.now.trans_mm:.3f} mm / {self.now.rot_deg:.4f} deg "
            f"(target {o.target_mm} mm / {o.target_deg} deg)"
        )
        if self.reached:
            return head + ": reached"
        if self.after is None:
            return head + ": no visible candidate left"
        return head + f"; next view #{self.index}: {self.after.trans_mm:.3f} mm / {self.after.rot_deg:.4f} deg"


def _score(c: Covariance, o: NextViewOptions) -> float:
    """The predicted error bound over its target, the worse of translation and rotation (done at <= 1)."""
    k = float(np.sqrt(chi2.ppf(o.confidence, 3) / 3.0))
    return k * max(c.trans_mm / o.target_mm, c.rot_deg / o.target_deg)


def propose_next_view(
    result: HandEyeResult,
    T_base_flange: ArrayLike,
    T_cam_board: ArrayLike,
    candidates: ArrayLike,
    object_points: ArrayLike,
    intrinsics: CameraIntrinsics,
    options: NextViewOptions | None = None,
) -> ViewProposal:
    """The candidate flange pose (M, 4, 4) whose view most reduces the predicted uncertainty (module docstring).

    ``result`` is a corner-based :func:`calib.handeye.calibrate_hand_eye` result on ``T_base_flange`` /
    ``T_cam_board``; ``object_points`` (K, 3) m the board's corners: all must be predicted ``margin_px`` inside
    the image, and they are what the view's information is computed from.
    Raises ``ValueError`` as :func:`calib.handeye.predict_covariance`.
    """
    o = options or NextViewOptions()
    C = as_Ts(candidates, "candidates") if len(np.asarray(candidates)) else np.empty((0, 4, 4))
    P = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    T_cam_board_pred = inv_T(result.T_flange_cam) @ inv_T(C) @ result.T_base_board
    visible: NDArray[np.int64] = np.array(
        [k for k in range(len(C)) if predicted_in_image(intrinsics, T_cam_board_pred[k], P, o.margin_px)], dtype=int
    )
    now, after = predict_covariance(result, T_base_flange, T_cam_board, C[visible], P, intrinsics)
    reached = _score(now, o) <= 1.0 and len(result.used) >= o.min_poses
    if not len(visible):
        return ViewProposal(-1, now, None, reached, 0)
    best = int(np.argmin([_score(c, o) for c in after]))
    return ViewProposal(int(visible[best]), now, after[best], reached, len(visible))
