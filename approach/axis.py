"""The cylinder axis during the approach: refined from wrist views, the views turned about it, the grasp on it.

Each wrist view measures the interpretation plane of the projected axis precisely (paper Eq. 1 applied to
the axis, :func:`detect.geometry.axis_plane`) but not the depth along it. :func:`refine_with_axis_plane`
moves the estimate into one such plane; two planes seen from views turned about the axis meet in the axis
(:func:`triangulate_axis`, re-exported from its home :func:`detect.geometry.intersect_axis_planes`);
:func:`refine_with_mono` takes the mono pose instead (paper Eq. 2).
:func:`turn_towards_down` turns a viewing direction about the axis (the refinement and fallback views);
:func:`grasp_pose` is the gripper's pose on the axis.

Base frame (URDF ``base_link``), metres, radians. Axes are :class:`detect.geometry.CylinderAxis`; a plane is
``(n, C)``: unit normal (3,) and a point (3,) on it (the camera centre).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from approach.viewpoint import viewpoint_axes
from detect.geometry import CylinderAxis, axis_plane
from detect.geometry import intersect_axis_planes as triangulate_axis
from robots.frames import make_T

__all__ = [
    "AxisPlane",
    "grasp_pose",
    "refine_with_axis_plane",
    "refine_with_mono",
    "triangulate_axis",
    "turn_towards_down",
]

AxisPlane = tuple[NDArray[np.float64], NDArray[np.float64]]  # (unit normal (3,), point (3,) m), base frame

# Below this angle between the axis and the vertical a cylinder counts as standing (grasp_pose "top").
_STANDING_AXIS_DEG = 20.0


def grasp_pose(
    cylinder_base: CylinderAxis,
    view_dir: ArrayLike,
    R_ref: ArrayLike | None,
    approach: str = "top",
    offset_m: float = 0.0,
) -> NDArray[np.float64]:
    """TCP pose ``T_base_tcp`` (4, 4) that grasps the cylinder (base frame) at its ``point``.

    The TCP's ``z`` (approach) is ``-z_base`` ("top") or ``view_dir`` (3,) ("view") made orthogonal to the
    axis, its ``y`` is the axis (sign nearest ``R_ref`` (3, 3)), ``x = y × z`` the fingers' closing direction:
    :func:`approach.viewpoint.viewpoint_axes` applied to the approach direction. An axis within 20° of
    vertical falls back to ``view_dir`` for "top". ``offset_m``: the TCP beyond the axis along ``z``.
    """
    c = cylinder_base.direction
    a = np.array([0.0, 0.0, -1.0]) if approach == "top" else np.asarray(view_dir, dtype=np.float64)
    if approach == "top" and abs(c[2]) > np.cos(np.deg2rad(_STANDING_AXIS_DEG)):
        a = np.asarray(view_dir, dtype=np.float64)  # standing cylinder: come from the side it was seen from
    R = viewpoint_axes(a, c, R_ref)
    return make_T(R, cylinder_base.point + offset_m * R[:, 2])


def turn_towards_down(s_z: ArrayLike, axis_dir: ArrayLike, angle: float, *, clamp: bool) -> NDArray[np.float64]:
    """The viewing direction ``s_z`` (3,) made orthogonal to the axis and turned about it by ``angle`` rad
    towards looking straight down (base ``-z``); with ``clamp`` it stops at straight down. Negative angles
    turn away from it. A vertical axis (every view horizontal) or a zero angle only orthogonalizes.
    Base frame, unit result (3,)."""
    c = np.asarray(axis_dir, dtype=np.float64)
    c = c / np.linalg.norm(c)
    s = np.asarray(s_z, dtype=np.float64)
    s = s - (s @ c) * c
    s /= np.linalg.norm(s)
    down = np.array([0.0, 0.0, -1.0]) - (-c[2]) * c
    if np.linalg.norm(down) < 1e-6 or angle == 0.0:
        return s
    down /= np.linalg.norm(down)
    to_down = float(np.arctan2(np.cross(s, down) @ c, s @ down))  # signed angle from s to down about c
    step = np.sign(to_down) * angle if to_down != 0.0 else angle
    if clamp and abs(step) > abs(to_down):
        step = to_down
    return Rotation.from_rotvec(step * c).apply(s)


def refine_with_axis_plane(
    cylinder_base: CylinderAxis, lines: ArrayLike, K: ArrayLike, T_base_cam: ArrayLike
) -> CylinderAxis:
    """Move an axis estimate (base frame) into the interpretation plane of the axis seen by the wrist camera.

    The two contour lines (2, 3) give the projected axis ``l_0`` and its plane through the camera centre,
    ``n_0 = K^T l_0`` (paper Eq. 1 applied to the axis; :func:`detect.geometry.axis_plane`). The estimate's
    point is projected orthogonally onto the plane and its direction made parallel to it; the rest (depth,
    tilt within the plane, radius) stays the estimate's.

    Raises
    ------
    ValueError
        The estimated axis is perpendicular to the observed plane (the estimates disagree).
    """
    n, C = axis_plane(lines, K, T_base_cam)
    p = cylinder_base.point - ((cylinder_base.point - C) @ n) * n
    d = cylinder_base.direction - (cylinder_base.direction @ n) * n
    if np.linalg.norm(d) < 1e-6:
        raise ValueError("the estimated axis is perpendicular to the observed axis plane: estimates disagree")
    return replace(cylinder_base, point=p, direction=d / np.linalg.norm(d))


def refine_with_mono(cylinder_base: CylinderAxis, mono_base: CylinderAxis) -> CylinderAxis:
    """Replace the axis by the wrist camera's mono pose (paper Eq. 2, base frame), keeping the estimate's
    point along the axis (the mono point is merely the axis point nearest the camera)."""
    c = mono_base.direction
    w = cylinder_base.point - mono_base.point
    return replace(cylinder_base, point=mono_base.point + (w @ c) * c, direction=c)
