"""Hand-eye results and their per-sample residuals.

Convention: ``A`` = the robot poses (``T_base_flange`` (N, 4, 4), inverted for eye-to-hand), ``B`` =
``T_cam_board`` (N, 4, 4), ``X`` the hand-eye transform and ``Y`` the fixed board (``T_base_board``;
``T_flange_board`` for eye-to-hand), with ``A_i X B_i = Y`` for every sample i.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calib.handeye._loo import LooReport
from calib.handeye._model_check import ModelCheck
from calib.handeye._motion import MotionQuality
from calib.handeye._noise import Covariance, NoiseEstimate
from robots.frames import inv_T


def sample_residuals(
    X: NDArray[np.float64], Y: NDArray[np.float64], A: NDArray[np.float64], B: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-sample error of ``A_i X B_i = Y``: rotation (N,) rad and translation (N,) (input unit) of
    ``inv(Y) A_i X B_i``."""
    E = inv_T(Y) @ A @ X @ B
    return Rotation.from_matrix(E[:, :3, :3]).magnitude(), np.linalg.norm(E[:, :3, 3], axis=1)


@dataclass(frozen=True)
class Solution:
    """What the solver found for ``A_i X B_i = Y``, before it is named for the set-up."""

    X: NDArray[np.float64]  # (4, 4)
    Y: NDArray[np.float64]  # (4, 4)
    method: str
    init_method: str
    rot_deg: NDArray[np.float64]  # (N,) deg
    trans_mm: NDArray[np.float64]  # (N,) mm, assuming metres
    reproj_px: NDArray[np.float64]  # (N,) px, NaN without corners
    rejected: tuple[int, ...]
    quality: MotionQuality | None
    noise: NoiseEstimate | None = None
    covariance: Covariance | None = None
    loo: LooReport | None = None
    model: ModelCheck | None = None


class _SampleResiduals:
    """RMS of the per-sample residuals over the samples kept (the ones not in ``rejected``)."""

    residual_rot_deg: NDArray[np.float64]
    residual_trans_mm: NDArray[np.float64]
    residual_px: NDArray[np.float64]
    rejected: tuple[int, ...]

    @property
    def used(self) -> tuple[int, ...]:
        return tuple(i for i in range(len(self.residual_rot_deg)) if i not in self.rejected)

    @property
    def rms_rot_deg(self) -> float:
        return float(np.sqrt(np.mean(self.residual_rot_deg[list(self.used)] ** 2)))

    @property
    def rms_trans_mm(self) -> float:
        return float(np.sqrt(np.mean(self.residual_trans_mm[list(self.used)] ** 2)))

    @property
    def rms_px(self) -> float:
        r = self.residual_px[list(self.used)]
        return float(np.sqrt(np.mean(r**2))) if np.all(np.isfinite(r)) else float("nan")


@dataclass(frozen=True)
class HandEyeResult(_SampleResiduals):
    """Eye-in-hand calibration.

    ``T_flange_cam`` (4, 4) and ``T_base_board`` (4, 4), in the input's length unit; per-sample residuals
    ``residual_rot_deg`` (N,) and ``residual_trans_mm`` (N,) (the board origin predicted from sample i vs
    ``T_base_board``, assuming metres), ``residual_px`` (N,) RMS corner reprojection per sample (NaN when
    no corners were given); ``rejected``: indices of samples dropped as outliers; ``method``, and for
    "refined" the closed form it started from (``init_method``); ``noise``: the robot, board-pose and pixel
    noise estimated from the session (:class:`calib.handeye.NoiseEstimate`); ``covariance`` of
    ``T_flange_cam`` in the flange frame (:class:`calib.handeye.Covariance`: 1 sigma per axis, mm and deg);
    ``loo``: with method "auto", every candidate's held-out score and which won
    (:class:`calib.handeye.LooReport`); ``model``: whether the refinement's model holds on this data, with a
    one-line reason when it does not (:class:`calib.handeye.ModelCheck`).
    """

    T_flange_cam: NDArray[np.float64]
    T_base_board: NDArray[np.float64]
    method: str
    residual_rot_deg: NDArray[np.float64]
    residual_trans_mm: NDArray[np.float64]
    residual_px: NDArray[np.float64]
    rejected: tuple[int, ...]
    quality: MotionQuality | None
    init_method: str = ""
    noise: NoiseEstimate | None = None
    covariance: Covariance | None = None
    loo: LooReport | None = None
    model: ModelCheck | None = None


@dataclass(frozen=True)
class EyeToHandResult(_SampleResiduals):
    """Eye-to-hand calibration: ``T_base_cam`` (4, 4) of the fixed camera and ``T_flange_board`` (4, 4) of the
    board in the gripper; residuals, ``noise``, ``covariance`` (of ``T_base_cam``, in the base frame), ``loo`` and
    ``model`` as in :class:`HandEyeResult` (the board origin in the flange frame)."""

    T_base_cam: NDArray[np.float64]
    T_flange_board: NDArray[np.float64]
    method: str
    residual_rot_deg: NDArray[np.float64]
    residual_trans_mm: NDArray[np.float64]
    residual_px: NDArray[np.float64]
    rejected: tuple[int, ...]
    quality: MotionQuality | None
    init_method: str = ""
    noise: NoiseEstimate | None = None
    covariance: Covariance | None = None
    loo: LooReport | None = None
    model: ModelCheck | None = None
