"""Δθ: the angle between the cylinder's projected axis and the image ``y`` axis (paper Table V).

Oleari et al. (MARIS) measure how well the eye-in-hand viewpoint is aligned with the cylinder by
Δθ, the angle in the wrist image between the projected cylinder axis and the image's vertical axis
(2.09° ± 1.71° over 15 real trials). We measure it from the two contour lines ``l_1, l_2`` found by the
mono detector (``detect.pipeline.detect``: ``Detection.lines``, (2, 3) homogeneous ``a u + b v + c = 0``).

The projected axis ``l_0`` is derived from the two contours through their interpretation planes
(paper Eq. 1): ``n_i = K^T l_i`` normalized, both oriented so the image normals ``(a_i, b_i)`` agree;
the plane through the camera centre and the axis is the bisector of the two tangent planes, so
``n_0 ∝ n_1 + n_2`` and ``l_0 = K^{-T} n_0``. Without ``K`` the image bisector of the lines is used,
which differs from the true projected axis only by perspective (tenths of a degree near the centre).

Camera axes are OpenCV's (x right, y down, z forward); pixels ``(u, v)`` = (column, row).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from detect.geometry import axis_line_from_silhouettes, check_lines, projected_axis_line
from detect.pipeline import Detection, DetectOptions, detect
from robots.check import as_bgr

__all__ = [
    "NotDetectedError",
    "axis_angle_from_lines",
    "delta_theta",
    "delta_theta_from_lines",
    "fold_angle_deg",
    "true_delta_theta",
]


class NotDetectedError(ValueError):
    """The detector did not find the cylinder in the image; nothing can be measured."""


def axis_angle_from_lines(lines: ArrayLike, K: ArrayLike | None = None) -> float:
    """Signed angle (rad) in (-π/2, π/2] from the image ``+y`` axis to the projected axis.

    Positive when the axis leans towards ``+u`` as ``v`` grows (clockwise on screen). Turning the
    camera about its optical axis by ``-angle`` (``R_base_cam @ Rz(-angle)``) makes the axis vertical.
    """
    a, b, _ = axis_line_from_silhouettes(_contour_pair(lines), K)
    du, dv = b, -a  # direction of the line a u + b v + c = 0
    if dv < 0.0 or (dv == 0.0 and du < 0.0):  # an axis has no sign: take the downward-pointing one
        du, dv = -du, -dv
    return float(np.arctan2(du, dv))


# A cylinder's two contours converge only by perspective (the detector accepts 8 deg, ``SilhouetteChecks``); far
# wider, or one line twice, and they are not the two sides of one cylinder: there is no axis to measure.
_MAX_CONTOUR_ANGLE_DEG = 30.0
_MIN_CONTOUR_GAP_PX = 0.5


def _contour_pair(lines: ArrayLike) -> NDArray[np.float64]:
    """The two contour lines (2, 3), checked to be two sides of one cylinder (distinct, nearly parallel)."""
    L = check_lines(lines, "lines")
    cos = abs(float(L[0, :2] @ L[1, :2]))
    angle = float(np.degrees(np.arccos(min(cos, 1.0))))
    if angle > _MAX_CONTOUR_ANGLE_DEG:
        raise ValueError(
            f"lines: the two contours are {angle:.1f} deg apart (at most {_MAX_CONTOUR_ANGLE_DEG:g} for the two sides "
            "of one cylinder): not a cylinder's silhouette"
        )
    if angle < 1e-6:
        sign = 1.0 if L[0, :2] @ L[1, :2] >= 0 else -1.0
        if abs(L[0, 2] - sign * L[1, 2]) < _MIN_CONTOUR_GAP_PX:
            raise ValueError("lines: the two contours coincide: no cylinder width, no axis to measure")
    return L


def fold_angle_deg(angle_rad: float) -> float:
    """Fold an angle between two undirected lines to [0°, 90°]."""
    a = abs(float(np.rad2deg(angle_rad))) % 180.0
    return min(a, 180.0 - a)


def delta_theta_from_lines(lines: ArrayLike, K: ArrayLike | None = None) -> float:
    """Δθ (degrees, in [0, 90]) between the projected axis (from the contours (2, 3)) and the image y axis.

    Raises ``ValueError`` (naming ``lines``) when the two lines are not two sides of one cylinder: coincident,
    or more than 30 deg apart; and for a malformed ``K``.
    """
    return fold_angle_deg(axis_angle_from_lines(lines, K))


def delta_theta(
    image_bgr: NDArray[np.uint8],
    *,
    K: ArrayLike | None = None,
    options: DetectOptions | None = None,
    detect_fn: Callable[..., Detection] | None = None,
) -> float:
    """Δθ (degrees, [0, 90]) measured on an eye-in-hand image (H, W, 3) uint8 BGR, paper Table V.

    Runs the mono detector (``detect.pipeline.detect`` unless ``detect_fn`` is given; it is called as
    ``detect_fn(image, options)``, or ``detect_fn(image)`` without options, and returns a ``Detection`` or
    anything with ``present`` and ``lines`` (2, 3)) and measures the projected axis from its contour lines,
    exactly with ``K`` (3, 3) or by the image bisector without it.

    Raises
    ------
    ValueError
        The image is not (H, W, 3) uint8.
    NotDetectedError
        The detector reports no cylinder (or no contour lines).
    """
    img = as_bgr(np.asarray(image_bgr), "the eye-in-hand image")
    fn = detect if detect_fn is None else detect_fn
    det = fn(img, options) if options is not None else fn(img)
    if not det.present or det.lines is None:
        raise NotDetectedError("the mono detector found no cylinder in the eye-in-hand image: no Δθ to measure")
    return delta_theta_from_lines(det.lines, K)


def true_delta_theta(
    K: ArrayLike, T_cam_base: ArrayLike, axis_point_base: ArrayLike, axis_dir_base: ArrayLike
) -> float:
    """Δθ (degrees) of the true axis (base frame, m) seen from a camera with pose ``T_cam_base`` (4, 4)."""
    T = np.asarray(T_cam_base, dtype=np.float64)
    p = T[:3, :3] @ np.asarray(axis_point_base, dtype=np.float64) + T[:3, 3]
    d = T[:3, :3] @ np.asarray(axis_dir_base, dtype=np.float64)
    a, b, _ = projected_axis_line(p, d, K)
    return fold_angle_deg(np.arctan2(b, -a))  # direction (du, dv) = (b, -a) against +y
