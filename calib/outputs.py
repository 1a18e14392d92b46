"""The files a calibration leaves behind: ``handeye.yaml`` with its residual plot, the eye-to-hand ``T_base_cam``
(``eye_to_hand.yaml`` by default) with its residual plot, and ``registration.yaml``.

Poses are written by :func:`robots.io.save_pose_yaml` (parent and child frame names, translation m,
quaternion x y z w) with the solver's figures of merit beside them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from calib.handeye import EyeToHandResult, HandEyeResult
from calib.registration import RegistrationResult
from robots.io import atomic_save_figure, pose_to_dict, save_pose_yaml

__all__ = [
    "plot_handeye_residuals",
    "write_eye_to_hand_outputs",
    "write_handeye_outputs",
    "write_registration_outputs",
]


def plot_handeye_residuals(
    result: HandEyeResult | EyeToHandResult, path: str | os.PathLike, title: str = "hand-eye residuals"
) -> Path:
    """Bar plot of the per-sample residuals (deg, mm, px when corners were used) of an eye-in-hand or eye-to-hand
    result; rejected samples in red. Written atomically as PNG; returns the path."""
    n = len(result.residual_rot_deg)
    colors = ["tab:red" if i in result.rejected else "tab:blue" for i in range(n)]
    rows = 3 if np.all(np.isfinite(result.residual_px)) else 2
    fig = Figure(figsize=(8, 2.2 * rows))
    axes = fig.subplots(rows, 1, sharex=True)
    axes[0].bar(range(n), result.residual_rot_deg, color=colors)
    axes[0].set_ylabel("rotation (deg)")
    axes[1].bar(range(n), result.residual_trans_mm, color=colors)
    axes[1].set_ylabel("board origin (mm)")
    if rows == 3:
        axes[2].bar(range(n), result.residual_px, color=colors)
        axes[2].set_ylabel("reprojection RMS (px)")
    axes[-1].set_xlabel("sample (red: rejected as outlier)")
    axes[0].set_title(f"{title}: method {result.method}")
    fig.tight_layout()
    return atomic_save_figure(fig, path, dpi=100)


def write_handeye_outputs(
    result: HandEyeResult,
    out_dir: str | os.PathLike,
    *,
    parent: str = "tool0",
    child: str = "camera",
    extra: dict[str, Any] | None = None,
) -> dict[str, Path]:
    """``handeye.yaml`` (``T_parent_child`` = ``result.T_flange_cam``, translation m, quaternion x y z w, method,
    residuals) and ``handeye_residuals.png`` in ``out_dir``, plus the ``extra`` fields; returns name -> path
    (``yaml``, ``plot``)."""
    d = Path(out_dir)
    info = {**_residual_fields(result), **(extra or {})}
    y = save_pose_yaml(d / "handeye.yaml", result.T_flange_cam, parent, child, **info)
    png = plot_handeye_residuals(result, d / "handeye_residuals.png")
    return {"yaml": y, "plot": png}


def _residual_fields(result: HandEyeResult | EyeToHandResult) -> dict[str, Any]:
    return {
        "method": result.method,
        "init_method": result.init_method,
        "n_samples": len(result.residual_rot_deg),
        "rejected_samples": list(result.rejected),
        "residual_rms_deg": round(result.rms_rot_deg, 6),
        "residual_rms_mm": round(result.rms_trans_mm, 4),
        "reprojection_rms_px": None if not np.isfinite(result.rms_px) else round(result.rms_px, 4),
        "residuals_deg": [round(float(x), 5) for x in result.residual_rot_deg],
        "residuals_mm": [round(float(x), 4) for x in result.residual_trans_mm],
        **_uncertainty_fields(result),
    }


def _uncertainty_fields(result: HandEyeResult | EyeToHandResult) -> dict[str, Any]:
    """The session's noise (1 sigma per axis), the result's 1 sigma per axis (parent frame) and, for method "auto",
    the held-out scores: plain numbers (mm and deg assume metres; None when not estimated)."""

    def num(x: float, nd: int) -> float | None:
        return round(float(x), nd) if np.isfinite(x) else None

    out: dict[str, Any] = {}
    if result.noise is not None:
        n = result.noise
        out |= {"noise_robot_mm": num(n.robot_trans_mm, 4), "noise_robot_deg": num(n.robot_rot_deg, 5),
                "noise_board_mm": num(n.camera_trans_mm, 4), "noise_board_deg": num(n.camera_rot_deg, 5),
                "noise_pixel_px": num(n.pixel_px, 4)}  # fmt: skip
    if result.covariance is not None:
        c = result.covariance
        out |= {"sigma_trans_mm": [num(x, 4) for x in c.sigma_trans_mm],
                "sigma_rot_deg": [num(x, 5) for x in c.sigma_rot_deg]}  # fmt: skip
    if result.loo is not None:
        out |= {"loo_folds": result.loo.folds, "loo_metric": result.loo.metric,
                "loo_scores": {s.method: num(s.score, 6) for s in result.loo.scores},
                "loo_margin_over_best_closed_form": num(result.loo.margin, 4)}  # fmt: skip
    return out


def write_eye_to_hand_outputs(
    result: EyeToHandResult,
    out_dir: str | os.PathLike,
    *,
    child: str,
    parent: str = "base_link",
    name: str = "eye_to_hand",
    extra: dict[str, Any] | None = None,
) -> dict[str, Path]:
    """``<name>.yaml`` (``T_parent_child`` = ``result.T_base_cam``: ``child`` names the fixed camera's optical
    frame; translation m, quaternion x y z w, method, residuals, and ``T_flange_board`` beside them as
    :func:`robots.io.pose_to_dict`) and
    ``<name>_residuals.png`` in ``out_dir``, plus the ``extra`` fields; returns name -> path (``yaml``, ``plot``)."""
    d = Path(out_dir)
    info = {**_residual_fields(result), "T_flange_board": pose_to_dict(result.T_flange_board), **(extra or {})}
    y = save_pose_yaml(d / f"{name}.yaml", result.T_base_cam, parent, child, **info)
    png = plot_handeye_residuals(result, d / f"{name}_residuals.png", title="eye-to-hand residuals")
    return {"yaml": y, "plot": png}


def write_registration_outputs(
    result: RegistrationResult, out_dir: str | os.PathLike, extra: dict[str, Any] | None = None
) -> dict[str, Path]:
    """``registration.yaml`` (``T_base_link_stereo``, translation m, quaternion x y z w, spread) in ``out_dir``,
    plus the ``extra`` fields; returns name -> path (``yaml``)."""
    r = result
    y = save_pose_yaml(
        Path(out_dir) / "registration.yaml",
        r.T_base_stereo,
        "base_link",
        "stereo",
        method="board seen by both cameras: T_base_flange T_flange_cam T_cam_board inv(T_stereo_board), SE(3) mean",
        n_samples=len(r.samples),
        rejected_samples=list(r.rejected),
        spread_std_mm=[round(float(x), 4) for x in r.std_mm],
        spread_rms_mm=round(r.spread_mm, 4),
        spread_rms_deg=round(float(r.std_deg), 5),
        **(extra or {}),
    )
    return {"yaml": y}
