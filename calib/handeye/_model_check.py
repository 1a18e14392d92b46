"""Whether the refinement's model holds on a session, said out loud: a flag with a one-line reason.

Convention: ``A`` = the robot poses (``T_base_flange`` (N, 4, 4), inverted for eye-to-hand), ``B`` =
``T_cam_board`` (N, 4, 4), ``X`` the hand-eye transform, ``Y`` the fixed board, ``A_i X B_i = Y``.

The refinement and the covariance assume independent per-view noise of the robot (its size estimated from the
session, :mod:`calib.handeye._noise`), exact intrinsics, a rigid board and synchronised samples. When that fails
(a systematic kinematic error, a published camera matrix a few pixels off, a stream of unsynchronised poses) the
residuals still fit, because the estimated noise grows to hold what the model lacks, so the result looks fine.
Three figures give it away, each against a bound a healthy session stays inside, and a fourth fact:

* a noise component at the ceiling of its estimate (:attr:`calib.handeye.NoiseEstimate.at_bound`);
* the robot's estimated rotation noise beyond what an arm's joints give (``robot_max_deg``; with the joint model,
  the joint noise itself beyond ``robot_joint_max_deg``): the per-view robot corrections have absorbed the camera's
  or the kinematics' systematic error;
* the pixel noise of the board poses' own fits beyond what a chessboard detector gives (``pixel_max_px``): the
  camera model (intrinsics, distortion) does not fit the corners;
* the held-out prediction (:mod:`calib.handeye._loo`, method "auto") much worse than the fit's own residual in
  the same metric (``heldout_ratio``): the fit holds what does not generalise to a view it did not see.

The consensus rule (:mod:`calib.handeye._consensus`: a refinement that departs from agreeing closed forms without
predicting better is overruled) is not one of them: on healthy 8-view sessions at 1 mm of robot noise it overrules
the refinement in about 1 of 5, where nothing is broken. Without corners the robot's rotation noise cannot be
told from the board poses', so only the held-out figure can speak: a session of board poses alone whose model
fails smoothly (a systematic kinematic error, unsynchronised samples) may pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calib.handeye._loo import LooReport
from calib.handeye._noise import NoiseEstimate


@dataclass(frozen=True)
class ModelCheckOptions:
    """Bounds of :func:`check_model`, each the edge of what a session whose model holds shows.

    ``robot_max_deg``: deg, 1 sigma per axis of the robot's estimated rotation noise (with corners; without them
    the robot's rotation cannot be told from the board poses' and is not checked); ``robot_joint_max_deg``: deg, 1
    sigma per joint, in its place when the session's noise is the joint model; ``pixel_max_px``: px, 1 sigma
    per axis of the corners' noise about each view's own board pose; ``heldout_ratio``: the held-out score over
    the fit's residual in the same metric (both trimmed alike).
    """

    # deg; tuned on: calib.synthetic sessions (estimates <= 0.024 deg at 0.01 deg true) vs the rehearsed real arm
    # (calib.synthetic.synthetic_real_arm, 0.09-0.42 deg estimated for ~0.04 deg of true systematic error)
    robot_max_deg: float = 0.05
    # deg per joint, with the joint model (NoiseEstimate.robot_model "joint"), whose flange rotation is 1.2-1.7x the
    # joint noise at the cell's views; tuned on: calib.synthetic.synthetic_real_arm at 0.057 deg of white joint noise
    # (8 views: 0.039-0.077 deg estimated; the rehearsed broken arm picks the Cartesian model at 0.06-0.42 deg)
    robot_joint_max_deg: float = 0.15
    pixel_max_px: float = 1.0  # px; a chessboard detector gives 0.05-0.5 px (cell renders 0.04, Tabb 0.10, 0.3 real)
    # ratio; tuned on: calib.synthetic sessions of 8 and 20 views (<= 1.6; leave-one-out alone predicts ~1.3 at 8)
    heldout_ratio: float = 2.5


@dataclass(frozen=True)
class ModelCheck:
    """The verdict: ``holds`` (False when any figure is beyond its bound), ``reason`` (one line; empty when it
    holds) and the figures: ``robot_rot_deg`` (NaN when not checked), ``pixel_px`` (NaN without corners),
    ``heldout_ratio`` (NaN without held-out scores)."""

    holds: bool
    reason: str
    robot_rot_deg: float
    pixel_px: float
    heldout_ratio: float

    def format(self) -> str:
        return "model: holds" if self.holds else f"model: DOES NOT HOLD: {self.reason}"


def trimmed_rms(per_view: NDArray[np.float64], trim: float) -> float:
    """RMS of per-view squared errors (N,) without their worst ``trim`` fraction (as the held-out scores count)."""
    v = np.sort(per_view[np.isfinite(per_view)])
    n_trim = int(np.floor(trim * len(v)))
    return float(np.sqrt(np.mean(v[: len(v) - n_trim]))) if len(v) > n_trim else float("nan")


def check_model(
    noise: NoiseEstimate | None,
    method: str,
    loo: LooReport | None,
    fit_score: float,
    *,
    with_corners: bool,
    options: ModelCheckOptions | None = None,
) -> ModelCheck:
    """The :class:`ModelCheck` of a result: its estimated ``noise``, its ``method``, the held-out report ``loo``
    (None: not scored) and ``fit_score``, the result's own residual in the held-out metric (corner px with
    corners, the unit-free board-pose figure without; :func:`trimmed_rms`)."""
    opt = options or ModelCheckOptions()
    why = []
    rot = float("nan")
    px = float("nan")
    if noise is not None:
        px = noise.pixel_px
        if noise.at_bound:
            why.append(
                f"the estimated {' and '.join(noise.at_bound)} noise sits at its bound (NoiseOptions.ceiling): the "
                "residuals hold more than any noise the model knows"
            )
        if with_corners:
            rot = noise.robot_rot_deg
            if noise.robot_model == "joint":
                if noise.robot_joint_deg > opt.robot_joint_max_deg:
                    why.append(
                        f"the robot's estimated joint noise {noise.robot_joint_deg:.3f} deg exceeds an arm's "
                        f"{opt.robot_joint_max_deg:g} deg (the per-view robot corrections absorb a systematic error "
                        "of the kinematics or the camera matrix)"
                    )
            elif rot > opt.robot_max_deg:
                why.append(
                    f"the robot's estimated rotation noise {rot:.3f} deg exceeds an arm's {opt.robot_max_deg:g} deg "
                    "(the per-view robot corrections absorb a systematic error of the kinematics or the camera matrix)"
                )
        if np.isfinite(px) and px > opt.pixel_max_px:
            why.append(
                f"the corners scatter {px:.2f} px about their own board poses, beyond a detector's "
                f"{opt.pixel_max_px:g} px (intrinsics or distortion off, a bent board)"
            )
    ratio = float("nan")
    if loo is not None:
        scored = [s for s in loo.scores if s.method == method and np.isfinite(s.score)]
        if scored and fit_score > 0:
            ratio = scored[0].score / fit_score
            if ratio > opt.heldout_ratio:
                why.append(
                    f"{method} predicts the held-out views {ratio:.1f}x worse than it fits them "
                    f"(beyond {opt.heldout_ratio:g}x)"
                )
    return ModelCheck(not why, "; ".join(why), rot, px, ratio)
