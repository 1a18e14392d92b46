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
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "NotDetectedError",
    "axis_angle_from_lines",
    "axis_line_from_contours",
    "delta_theta",
    "delta_theta_from_lines",
    "fold_angle_deg",
    "project_axis_line",
    "project_cylinder_contours",
    "true_delta_theta",
]


class NotDetectedError(ValueError):
    """The detector did not find the cylinder in the image; nothing can be measured."""


def _check_K(K: ArrayLike) -> NDArray[np.float64]:
    A = np.asarray(K, dtype=np.float64)
    if A.shape != (3, 3) or not np.all(np.isfinite(A)) or abs(np.linalg.det(A)) < 1e-12:
        raise ValueError(f"expected an invertible camera matrix K of shape (3, 3), got shape {A.shape}")
    return A


def _check_lines(lines: ArrayLike) -> NDArray[np.float64]:
    L = np.asarray(lines, dtype=np.float64)
    if L.shape != (2, 3):
        raise ValueError(f"expected two homogeneous image lines of shape (2, 3) (a, b, c), got {L.shape}")
    if not np.all(np.isfinite(L)):
        raise ValueError("contour lines contain NaN or inf")
    ab = np.linalg.norm(L[:, :2], axis=1)
    if np.any(ab < 1e-12):
        raise ValueError("a contour line has a = b = 0 (the line at infinity): not an image line")
    return L / ab[:, None]  # (a, b) unit: (b, -a) is then the unit direction


def axis_line_from_contours(lines: ArrayLike, K: ArrayLike | None = None) -> NDArray[np.float64]:
    """Projected axis ``l_0`` (3,) from the two contour lines (2, 3), with ``(a, b)`` of unit norm.

    With ``K``: ``l_0 = K^{-T} (n_1 + n_2)``, ``n_i = K^T l_i / ||K^T l_i||`` (paper Eq. 1, the bisecting
    interpretation plane). Without: the image bisector ``l_1 + l_2`` of the (a, b)-normalized lines.
    Coincident or opposite-orientation-degenerate lines raise ``ValueError``.
    """
    L = _check_lines(lines)
    if L[0, :2] @ L[1, :2] < 0.0:  # orient both normals the same way, so the strip between them is "inside"
        L[1] = -L[1]
    if K is None:
        l0 = L[0] + L[1]
    else:
        Km = _check_K(K)
        n = L @ Km  # rows n_i = K^T l_i  (Eq. 1)
        n /= np.linalg.norm(n, axis=1)[:, None]
        if np.linalg.norm(np.cross(n[0], n[1])) < 1e-12:
            raise ValueError("the two contour lines coincide: no cylinder width to bisect")
        l0 = np.linalg.solve(Km.T, n[0] + n[1])  # l_0 = K^{-T} n_0
    ab = float(np.linalg.norm(l0[:2]))
    if ab < 1e-12:
        raise ValueError("the projected axis is the line at infinity (contours of opposite orientation)")
    return l0 / ab


def axis_angle_from_lines(lines: ArrayLike, K: ArrayLike | None = None) -> float:
    """Signed angle (rad) in (-π/2, π/2] from the image ``+y`` axis to the projected axis.

    Positive when the axis leans towards ``+u`` as ``v`` grows (clockwise on screen). Turning the
    camera about its optical axis by ``-angle`` (``R_base_cam @ Rz(-angle)``) makes the axis vertical.
    """
    a, b, _ = axis_line_from_contours(lines, K)
    du, dv = b, -a  # direction of the line a u + b v + c = 0
    if dv < 0.0 or (dv == 0.0 and du < 0.0):  # an axis has no sign: take the downward-pointing one
        du, dv = -du, -dv
    return float(np.arctan2(du, dv))


def fold_angle_deg(angle_rad: float) -> float:
    """Fold an angle between two undirected lines to [0°, 90°]."""
    a = abs(float(np.rad2deg(angle_rad))) % 180.0
    return min(a, 180.0 - a)


def delta_theta_from_lines(lines: ArrayLike, K: ArrayLike | None = None) -> float:
    """Δθ (degrees, in [0, 90]) between the projected axis (from the contours (2, 3)) and the image y axis."""
    return fold_angle_deg(axis_angle_from_lines(lines, K))


def delta_theta(
    image_bgr: NDArray[np.uint8],
    *,
    K: ArrayLike | None = None,
    config: Any | None = None,
    detect_fn: Callable[..., Any] | None = None,
) -> float:
    """Δθ (degrees, [0, 90]) measured on an eye-in-hand image (H, W, 3) uint8 BGR, paper Table V.

    Runs the mono detector (``detect.pipeline.detect`` unless ``detect_fn`` is given; it must return an
    object with ``present`` and ``lines`` (2, 3)) and measures the projected axis from its contour
    lines, exactly with ``K`` (3, 3) or by the image bisector without it.

    Raises
    ------
    NotDetectedError
        The detector reports no cylinder (or no contour lines).
    """
    img = np.asarray(image_bgr)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or img.size == 0:
        raise ValueError(f"expected a (H, W, 3) uint8 BGR image, got shape {img.shape} dtype {img.dtype}")
    if detect_fn is None:
        from detect.pipeline import detect as detect_fn  # late: the detector is optional for line-only use
    det = detect_fn(img, config) if config is not None else detect_fn(img)
    if not getattr(det, "present", False) or getattr(det, "lines", None) is None:
        raise NotDetectedError("the mono detector found no cylinder in the eye-in-hand image: no Δθ to measure")
    return delta_theta_from_lines(det.lines, K)


def project_axis_line(K: ArrayLike, axis_point_cam: ArrayLike, axis_dir_cam: ArrayLike) -> NDArray[np.float64]:
    """Image line (3,) of the cylinder axis: ``l_0 = K^{-T} (p × d)`` for the axis ``p + t d`` in camera frame (m)."""
    Km = _check_K(K)
    n0 = np.cross(np.asarray(axis_point_cam, dtype=np.float64), np.asarray(axis_dir_cam, dtype=np.float64))
    if np.linalg.norm(n0) < 1e-12:
        raise ValueError("the axis passes through the camera centre: it projects to a point")
    l0 = np.linalg.solve(Km.T, n0)
    return l0 / np.linalg.norm(l0[:2])


def project_cylinder_contours(
    K: ArrayLike, axis_point_cam: ArrayLike, axis_dir_cam: ArrayLike, radius: float
) -> NDArray[np.float64]:
    """The two contour (silhouette) lines (2, 3) of an infinite cylinder seen by a pinhole camera.

    The tangent planes through the camera centre contain the axis direction ``d`` and lie at distance
    ``r`` from the axis: with ``p_⊥`` the foot of the perpendicular from the centre to the axis,
    ``D = ||p_⊥||``, ``e_1 = p_⊥ / D``, ``e_2 = d × e_1``, their normals are
    ``n_± = (r/D) e_1 ± sqrt(1 - (r/D)^2) e_2`` and the lines ``l_± = K^{-T} n_±`` (inverse of paper Eq. 1-2:
    the mono pose of these lines is ``d = D``). Camera frame, metres.
    """
    Km = _check_K(K)
    p = np.asarray(axis_point_cam, dtype=np.float64).reshape(3)
    d = np.asarray(axis_dir_cam, dtype=np.float64).reshape(3)
    d = d / np.linalg.norm(d)
    p_perp = p - (p @ d) * d
    D = float(np.linalg.norm(p_perp))
    if not radius > 0.0 or radius >= D:
        raise ValueError(f"the camera centre must be outside the cylinder (distance {D:.4f} m, radius {radius} m)")
    e1 = p_perp / D
    e2 = np.cross(d, e1)
    s = radius / D
    c = np.sqrt(1.0 - s * s)
    n = np.stack([s * e1 + c * e2, s * e1 - c * e2])
    L = np.linalg.solve(Km.T, n.T).T
    return L / np.linalg.norm(L[:, :2], axis=1)[:, None]


def true_delta_theta(
    K: ArrayLike, T_cam_base: ArrayLike, axis_point_base: ArrayLike, axis_dir_base: ArrayLike
) -> float:
    """Δθ (degrees) of the true axis (base frame, m) seen from a camera with pose ``T_cam_base`` (4, 4)."""
    T = np.asarray(T_cam_base, dtype=np.float64)
    p = T[:3, :3] @ np.asarray(axis_point_base, dtype=np.float64) + T[:3, 3]
    d = T[:3, :3] @ np.asarray(axis_dir_base, dtype=np.float64)
    a, b, _ = project_axis_line(K, p, d)
    return fold_angle_deg(np.arctan2(b, -a))  # direction (du, dv) = (b, -a) against +y
