"""The eye-in-hand viewpoint aligned with the cylinder axis (Oleari et al., MARIS, Sec. IV-C).

The fixed stereo camera sees the cylinder along its viewing ray ``s_z`` (base frame). The arm then
brings the eye-in-hand camera to a viewpoint whose optical axis ``v_z`` is that ray made orthogonal to
the cylinder axis ``ĉ_z`` and whose image ``y`` axis is the cylinder axis, so that the cylinder appears
vertical in the wrist image (the paper's Δθ = 0):

    v_z = (s_z - (s_z · ĉ_z) ĉ_z) / ||s_z - (s_z · ĉ_z) ĉ_z||,   v_y = ±ĉ_z,   v_x = v_y × v_z

``R_base_view = [v_x v_y v_z]`` (columns) is right-handed; camera axes follow OpenCV (x right, y down,
z forward). Frames and units follow README "Conventions": base frame, metres, radians.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.check import check_positive, check_unit, check_vec3
from robots.frames import make_T

__all__ = ["DEFAULT_MIN_ANGLE_RAD", "nearest_axis_point", "viewpoint_axes", "viewpoint_pose"]

# Below this angle between the viewing ray and the axis the orthogonalized ray is dominated by the
# noise of the axis estimate (a 1° axis error would swing v_z by ~30° at 2°): refuse rather than guess.
DEFAULT_MIN_ANGLE_RAD = float(np.deg2rad(2.0))


def viewpoint_axes(
    s_z: ArrayLike,
    c_z: ArrayLike,
    R_ref: ArrayLike | None = None,
    *,
    min_angle_rad: float = DEFAULT_MIN_ANGLE_RAD,
) -> NDArray[np.float64]:
    """Rotation ``R_base_view`` (3, 3) of the viewpoint, columns ``v_x, v_y, v_z`` (paper Sec. IV-C).

    Parameters
    ----------
    s_z : (3,) base frame, any length
        Viewing direction of the stereo camera towards the cylinder.
    c_z : (3,) base frame, any length
        Cylinder axis direction (its sign is free: an axis has none).
    R_ref : (3, 3), optional
        A reference orientation, normally the eye-in-hand camera's current ``R_base_cam``. Of the two
        rotations allowed by ``v_y = ±ĉ_z`` the one closer to ``R_ref`` (larger ``trace(R_ref^T R)``)
        is returned, so the wrist never turns half a revolution for nothing. Without it ``v_y = ĉ_z``.
    min_angle_rad : float
        Smallest accepted angle between ``s_z`` and the axis line.

    Raises
    ------
    ValueError
        Zero, non-finite or wrongly shaped inputs, or ``s_z`` within ``min_angle_rad`` of parallel to the axis.
    """
    s = check_unit(s_z, "s_z")
    c = check_unit(c_z, "c_z")
    if not (np.isfinite(min_angle_rad) and 0.0 <= min_angle_rad < np.pi / 2):
        raise ValueError(f"min_angle_rad must be an angle in [0, pi/2) rad, got {min_angle_rad!r}")
    perp = s - (s @ c) * c  # orthogonalize the ray against the axis
    sin_angle = float(np.linalg.norm(perp))
    if sin_angle < np.sin(min_angle_rad):
        raise ValueError(
            f"viewing direction s_z is {np.rad2deg(np.arcsin(min(sin_angle, 1.0))):.2f} deg from the cylinder axis "
            f"(minimum {np.rad2deg(min_angle_rad):.2f} deg): looking along the axis leaves no defined viewpoint; "
            "view the cylinder from its side"
        )
    v_z = perp / sin_angle
    v_y = c
    v_x = np.cross(v_y, v_z)
    if R_ref is not None:
        Rr = np.asarray(R_ref, dtype=np.float64)
        if Rr.shape != (3, 3) or not np.all(np.isfinite(Rr)):
            raise ValueError(f"expected a finite reference rotation R_ref of shape (3, 3), got {Rr.shape}")
        # Flipping v_y flips v_x (v_z is fixed), changing trace(R_ref^T R) by -2 (v_x·r_x + v_y·r_y).
        if v_x @ Rr[:, 0] + v_y @ Rr[:, 1] < 0.0:
            v_x, v_y = -v_x, -v_y
    return np.column_stack([v_x, v_y, v_z])


def nearest_axis_point(
    axis_point: ArrayLike, axis_dir: ArrayLike, ray_origin: ArrayLike, ray_dir: ArrayLike
) -> NDArray[np.float64]:
    """Point (3,) of the axis line nearest the ray line (closest points of two lines), base frame, m.

    With ``w = a0 - o`` and unit directions ``c`` (axis), ``s`` (ray), the axis parameter is
    ``t = ((c·s)(s·w) - (c·w)) / (1 - (c·s)^2)``. Parallel lines raise ``ValueError``.
    """
    a0 = check_vec3(axis_point, "axis_point")
    o = check_vec3(ray_origin, "ray_origin")
    c = check_unit(axis_dir, "axis_dir")
    s = check_unit(ray_dir, "ray_dir")
    cs = float(c @ s)
    den = 1.0 - cs * cs
    if den < 1e-12:
        raise ValueError("the stereo ray is parallel to the cylinder axis: no nearest point")
    w = a0 - o
    t = (cs * float(s @ w) - float(c @ w)) / den
    return a0 + t * c


def viewpoint_pose(
    axis_point: ArrayLike,
    axis_dir: ArrayLike,
    s_z: ArrayLike,
    standoff: float,
    *,
    ray_origin: ArrayLike | None = None,
    R_ref: ArrayLike | None = None,
    min_angle_rad: float = DEFAULT_MIN_ANGLE_RAD,
) -> NDArray[np.float64]:
    """Camera pose ``T_base_view`` (4, 4) at ``standoff`` m from the axis, looking at it along ``v_z``.

    The camera looks at the axis point nearest the stereo ray: with ``ray_origin`` (the stereo camera
    centre, base frame) that is :func:`nearest_axis_point`; without it the ray is taken to pass through
    ``axis_point`` (e.g. the centre of the fitted inliers), which is then the target. The camera centre
    is ``target - standoff * v_z``; since ``v_z ⟂ ĉ_z`` that is exactly ``standoff`` from the axis line.

    Parameters
    ----------
    axis_point, axis_dir : (3,) base frame, m
        The cylinder axis (point on it, direction).
    s_z : (3,) base frame
        The stereo camera's viewing ray towards the cylinder.
    standoff : float, m
        Distance between the eye-in-hand camera centre and the cylinder axis, > 0.
    """
    standoff = check_positive(standoff, "standoff", "m")
    R = viewpoint_axes(check_unit(s_z, "s_z"), check_unit(axis_dir, "axis_dir"), R_ref, min_angle_rad=min_angle_rad)
    a0 = check_vec3(axis_point, "axis_point")
    target = a0 if ray_origin is None else nearest_axis_point(a0, axis_dir, ray_origin, s_z)
    return make_T(R, target - standoff * R[:, 2])
