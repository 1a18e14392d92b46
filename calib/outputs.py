"""The files a calibration leaves behind: ``handeye.yaml`` with its residual plot, the eye-to-hand ``T_base_cam``
(``eye_to_hand.yaml`` by default) with its residual plot, and ``registration.yaml``; and for a ROS 2 system an
easy_handeye2 ``.calib`` file and a launch file that publishes the calibration as static transforms.

Poses are written by :func:`robots.io.save_pose_yaml` (parent and child frame names, translation m,
quaternion x y z w) with the solver's figures of merit beside them; every YAML here is also OpenCV
``FileStorage`` YAML (:func:`robots.io.dump_yaml`).

The ROS files: easy_handeye2 keeps a calibration in ``~/.ros2/easy_handeye2/calibrations/<name>.calib``, YAML of its
``HandeyeCalibration`` message: ``parameters`` (``name``, ``calibration_type`` ``eye_in_hand`` | ``eye_on_base``,
``robot_base_frame``, ``robot_effector_frame``, ``tracking_base_frame``: the camera, ``tracking_marker_frame``: the
board) and ``transform`` (``translation`` m, ``rotation`` quaternion x y z w) from the effector (eye-in-hand) or the
robot base (eye-on-base) to the camera. The launch file starts one tf2_ros ``static_transform_publisher`` per
transform with its named flags (``--x --y --z --qx --qy --qz --qw --frame-id --child-frame-id``; ROS 2 Humble and
later).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from calib.handeye import EyeToHandResult, HandEyeResult
from calib.registration import RegistrationResult
from robots.frames import as_T, translation_quat_xyzw
from robots.io import atomic_save_figure, atomic_write_text, dump_yaml, pose_to_dict, save_pose_yaml
from robots.ros_names import check_camera_name, check_frame_id

__all__ = [
    "STATIC_TF_FLAGS",
    "plot_handeye_residuals",
    "static_tf_arguments",
    "write_easy_handeye2_calib",
    "write_static_tf_launch",
    "write_eye_to_hand_outputs",
    "write_handeye_outputs",
    "write_registration_outputs",
    "write_ros_exports",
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
    """The session's noise (1 sigma per axis), the result's 1 sigma per axis (parent frame), whether the
    refinement's model holds (``model_holds``, and ``model_reason`` in one line when it does not) and, for method
    "auto", the held-out scores: plain numbers (mm and deg assume metres; None when not estimated)."""

    def num(x: float, nd: int) -> float | None:
        return round(float(x), nd) if np.isfinite(x) else None

    out: dict[str, Any] = {}
    if result.noise is not None:
        n = result.noise
        out |= {"noise_robot_mm": num(n.robot_trans_mm, 4), "noise_robot_deg": num(n.robot_rot_deg, 5),
                "noise_board_mm": num(n.camera_trans_mm, 4), "noise_board_deg": num(n.camera_rot_deg, 5),
                "noise_pixel_px": num(n.pixel_px, 4)}  # fmt: skip
        if n.robot_model == "joint":  # the robot's noise as joint noise through each view's Jacobian
            out |= {"noise_robot_model": "joint", "noise_robot_joint_deg": num(n.robot_joint_deg, 5)}
    if result.covariance is not None:
        c = result.covariance
        out |= {"sigma_trans_mm": [num(x, 4) for x in c.sigma_trans_mm],
                "sigma_rot_deg": [num(x, 5) for x in c.sigma_rot_deg]}  # fmt: skip
    if result.loo is not None:
        out |= {"loo_folds": result.loo.folds, "loo_metric": result.loo.metric,
                "loo_scores": {s.method: num(s.score, 6) for s in result.loo.scores},
                "loo_margin_over_best_closed_form": num(result.loo.margin, 4)}  # fmt: skip
    if result.model is not None:
        out["model_holds"] = bool(result.model.holds)
        if not result.model.holds:
            out["model_reason"] = result.model.reason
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
    """``registration.yaml`` (``T_base_link_stereo``, translation m, quaternion x y z w, spread, 1 sigma per axis) in
    ``out_dir``, plus the ``extra`` fields; returns name -> path (``yaml``)."""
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
        **({} if r.covariance is None else {"sigma_trans_mm": [round(float(x), 4) for x in r.covariance.sigma_trans_mm],
                                            "sigma_rot_deg": [round(float(x), 5) for x in r.covariance.sigma_rot_deg]}),
        **(extra or {}),
    )
    return {"yaml": y}


CALIBRATION_TYPES = ("eye_in_hand", "eye_on_base")
"""easy_handeye2's calibration types."""

STATIC_TF_FLAGS = ("--x", "--y", "--z", "--qx", "--qy", "--qz", "--qw", "--frame-id", "--child-frame-id")
"""The tf2_ros ``static_transform_publisher`` flags we pass (translation m, quaternion x y z w, parent, child)."""


def write_easy_handeye2_calib(
    path: str | os.PathLike,
    T_parent_camera: ArrayLike,
    *,
    name: str,
    calibration_type: str = "eye_in_hand",
    robot_base_frame: str = "base_link",
    robot_effector_frame: str = "tool0",
    tracking_base_frame: str = "wrist_optical_frame",
    tracking_marker_frame: str = "board",
) -> Path:
    """An easy_handeye2 ``.calib`` file (module docstring) holding ``T_parent_camera`` (4, 4): ``T_tool0_cam`` for
    ``eye_in_hand``, ``T_base_cam`` for ``eye_on_base``. ``name`` is the calibration's name (letters, digits,
    ``_``: easy_handeye2 makes it the file and namespace name). Written atomically; ``ValueError`` for a bad
    name, frame or type."""
    check_camera_name(name)
    if calibration_type not in CALIBRATION_TYPES:
        raise ValueError(f"calibration_type {calibration_type!r}: {' or '.join(CALIBRATION_TYPES)}")
    frames = {"robot_base_frame": robot_base_frame, "robot_effector_frame": robot_effector_frame,
              "tracking_base_frame": tracking_base_frame, "tracking_marker_frame": tracking_marker_frame}  # fmt: skip
    for what, f in frames.items():
        check_frame_id(f, what)
    t, q = translation_quat_xyzw(as_T(T_parent_camera, "T_parent_camera"))
    doc = {
        "parameters": {"name": name, "calibration_type": calibration_type, **frames},
        "transform": {
            "translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
            "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
        },
    }
    return atomic_write_text(path, dump_yaml(doc, flow_leaves=False))  # block style, as easy_handeye2 writes it


def static_tf_arguments(T_parent_child: ArrayLike, parent: str, child: str) -> list[str]:
    """The ``static_transform_publisher`` arguments publishing ``T_parent_child`` (4, 4): translation m and
    quaternion x y z w (``repr`` of the floats: exact), then ``--frame-id parent --child-frame-id child``."""
    check_frame_id(parent, "parent frame")
    check_frame_id(child, "child frame")
    t, q = translation_quat_xyzw(as_T(T_parent_child, "T_parent_child"))
    values = [repr(float(v)) for v in (*t, *q)] + [parent, child]
    return [x for flag, v in zip(STATIC_TF_FLAGS, values, strict=True) for x in (flag, v)]


def write_static_tf_launch(
    path: str | os.PathLike, transforms: Sequence[tuple[ArrayLike, str, str]], *, source: str = "seagrasp"
) -> Path:
    """A ROS 2 Python launch file (``ros2 launch <path>``) with one tf2_ros ``static_transform_publisher`` per
    ``(T_parent_child, parent, child)``; ``source`` is said in its docstring. Written atomically."""
    if not transforms:
        raise ValueError("transforms: give at least one (T_parent_child, parent, child)")
    nodes = []
    for T, parent, child in transforms:
        args = static_tf_arguments(T, parent, child)
        node_name = f"static_tf_{parent}_to_{child}".replace("/", "_")
        pairs = ",\n".join(f"                {args[i]!r}, {args[i + 1]!r}" for i in range(0, len(args), 2))
        nodes.append(
            "        Node(\n"
            "            package='tf2_ros',\n"
            "            executable='static_transform_publisher',\n"
            f"            name={node_name!r},\n"
            "            arguments=[\n"
            f"{pairs},\n"
            "            ],\n"
            "        ),"
        )
    text = (
        f'"""Static transforms of the cell calibrated by {source}: ros2 launch <this file>.\n\n'
        "Each transform maps points in the child frame to the parent frame (translation m, quaternion x y z w).\n"
        '"""\n\n'
        "from launch import LaunchDescription\n"
        "from launch_ros.actions import Node\n\n\n"
        "def generate_launch_description():\n"
        "    return LaunchDescription([\n" + "\n".join(nodes) + "\n    ])\n"
    )
    return atomic_write_text(path, text)


def write_ros_exports(
    out_dir: str | os.PathLike,
    *,
    T_flange_cam: ArrayLike | None = None,
    T_base_stereo: ArrayLike | None = None,
    name: str = "seagrasp",
    base_frame: str = "base_link",
    flange_frame: str = "tool0",
    wrist_frame: str = "wrist_optical_frame",
    stereo_frame: str = "stereo_left_optical_frame",
    board_frame: str = "board",
) -> dict[str, Path]:
    """The ROS files of a cell's calibration in ``out_dir``: ``<name>_eye_in_hand.calib`` (from ``T_flange_cam``),
    ``<name>_stereo_eye_on_base.calib`` (from ``T_base_stereo``) and ``<name>_static_tf.launch.py`` publishing
    both (``flange_frame`` -> ``wrist_frame``, ``base_frame`` -> ``stereo_frame``). Returns name -> path
    (``eye_in_hand``, ``eye_on_base``, ``launch``) for what was given."""
    d = Path(out_dir)
    out: dict[str, Path] = {}
    tfs: list[tuple[ArrayLike, str, str]] = []
    if T_flange_cam is not None:
        out["eye_in_hand"] = write_easy_handeye2_calib(
            d / f"{name}_eye_in_hand.calib", T_flange_cam, name=f"{name}_eye_in_hand", calibration_type="eye_in_hand",
            robot_base_frame=base_frame, robot_effector_frame=flange_frame, tracking_base_frame=wrist_frame,
            tracking_marker_frame=board_frame,
        )  # fmt: skip
        tfs.append((T_flange_cam, flange_frame, wrist_frame))
    if T_base_stereo is not None:
        out["eye_on_base"] = write_easy_handeye2_calib(
            d / f"{name}_stereo_eye_on_base.calib", T_base_stereo, name=f"{name}_stereo_eye_on_base",
            calibration_type="eye_on_base", robot_base_frame=base_frame, robot_effector_frame=flange_frame,
            tracking_base_frame=stereo_frame, tracking_marker_frame=board_frame,
        )  # fmt: skip
        tfs.append((T_base_stereo, base_frame, stereo_frame))
    if not tfs:
        raise ValueError("give T_flange_cam and/or T_base_stereo (a hand-eye or registration result)")
    out["launch"] = write_static_tf_launch(d / f"{name}_static_tf.launch.py", tfs, source=name)
    return out
