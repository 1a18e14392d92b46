"""Cylinder pose from one image: the two silhouette lines, the intrinsics and the known radius.

Implements Oleari et al. (MARIS), Eq. (1)-(2). Camera frame: x right, y down, z forward (OpenCV), metres.
Image lines are homogeneous ``(a, b, c)`` with ``a u + b v + c = 0`` for pixels ``(u, v)`` = (col, row).

Geometry
--------
Let the camera centre be the origin, the (infinite) cylinder have axis direction ``a`` (unit), radius ``r``,
and let ``q`` be the point of the axis closest to the camera, at distance ``d = |q|``. Each silhouette line
``l_i`` back-projects to a plane through the camera centre with normal ``n_i = K^T l_i`` (Eq. 1). Both planes
are tangent to the cylinder, so they contain the direction ``a`` and lie at distance ``r`` from the axis.
Writing ``e1 = q / d`` and ``e2 = a x e1`` (an orthonormal basis of the plane perpendicular to ``a``), and
``s = r / d``, the two unit normals, oriented towards the cylinder, are

    n1 = s e1 + sqrt(1 - s^2) e2,      n2 = s e1 - sqrt(1 - s^2) e2.

Hence:

* ``c_d = n1 x n2 = -2 s sqrt(1 - s^2) a``: the cross product gives the axis direction (Eq. 2);
* ``n1 . n2 = 2 s^2 - 1``, so ``|n1 . n2| = |cos 2 theta|`` with ``sin theta = s``: the paper's
  ``d = r / sin(acos|n1 . n2| / 2)`` (Eq. 1) holds whenever ``2 theta <= 90 deg``, i.e. ``d >= sqrt(2) r``;
* the two tangent planes are mirror images of each other about the plane spanned by the axis and the
  camera centre (normal ``e2``). That plane, the back-projection of the projected axis ``l0``, is one of
  the two bisector planes of the tangent planes, both of which contain ``c_d``: their normals are
  ``n1 - n2 = 2 sqrt(1 - s^2) e2`` and ``n1 + n2 = 2 s e1``. With oriented normals ``n0`` is the
  normalised ``n1 - n2``; without orientation (the sign of a homogeneous line is arbitrary) it is the
  bisector normal of the larger norm, because ``sqrt(1 - s^2) > s`` exactly when ``d > sqrt(2) r`` -- the
  same validity range as the paper's formula;
* ``c_d x n0`` is then parallel to ``e1``, and ``c_p = d (c_d x n0)`` (Eq. 2) with the sign chosen so
  that ``c_p,z > 0`` is the axis point closest to the camera.

When the caller knows a pixel inside the silhouette (``interior_uv``) the lines are oriented so that it
lies on their positive side; then ``d = r / sqrt((1 + n1 . n2) / 2)`` (the same quantity as Eq. (1)) is
valid for every ``d > r`` and ``n0`` needs no disambiguation.

References
----------
Oleari et al. (MARIS project), "Object detection and pose estimation for underwater manipulation",
Sec. on mono-camera pose, Eq. (1)-(2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["MonoPose", "mono_pose", "normalize_line", "tangent_lines"]

# A pair of tangent planes closer than this (|sin| of their angle) cannot give a distance.
_MIN_PLANE_SIN = 1e-9
# The closest axis point must be at least this far in front of the image plane (as a cosine) to fix a sign.
_MIN_FORWARD_COS = 1e-6


@dataclass(frozen=True)
class MonoPose:
    """Cylinder axis from one image, in the camera frame.

    axis_point: (3,) m, the axis point closest to the camera centre (``c_p``), with ``z > 0``.
    axis_dir: (3,) unit axis direction (``c_d``); its sign is arbitrary (a cylinder has no head), fixed
        here so that its largest-magnitude component is positive, for reproducibility.
    distance: m, camera centre to axis (``d = |c_p|``).
    """

    axis_point: NDArray[np.float64]
    axis_dir: NDArray[np.float64]
    distance: float


def normalize_line(line: ArrayLike) -> NDArray[np.float64]:
    """Scale a homogeneous image line ``(a, b, c)`` so that ``a^2 + b^2 = 1`` (then ``l . (u, v, 1)`` is the
    signed distance in pixels). Raises ``ValueError`` for a non-finite line or the line at infinity."""
    line = np.asarray(line, dtype=np.float64).reshape(-1)
    if line.shape != (3,) or not np.all(np.isfinite(line)):
        raise ValueError(f"expected a finite homogeneous line (a, b, c), got {line!r}")
    norm = float(np.hypot(line[0], line[1]))
    if norm < 1e-12 * max(1.0, abs(line[2])):
        raise ValueError(f"line {line!r} is the line at infinity (a = b = 0): not an image line")
    return line / norm


def _check_K(K: ArrayLike) -> NDArray[np.float64]:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"expected finite intrinsics K of shape (3, 3), got shape {K.shape}")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1.0) > 1e-9 or np.any(K[2, :2] != 0):
        raise ValueError("K must be an upper-triangular pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    return K


def mono_pose(
    lines: ArrayLike,
    K: ArrayLike,
    radius: float,
    *,
    interior_uv: ArrayLike | None = None,
) -> MonoPose:
    """Cylinder axis and distance from its two silhouette lines (Eq. (1)-(2); geometry in the module doc).

    Parameters
    ----------
    lines: (2, 3) homogeneous image lines ``(a, b, c)``, ``a u + b v + c = 0``, pixels of the image K belongs to.
    K: (3, 3) camera intrinsics (undistorted image).
    radius: m, known cylinder radius ``r``.
    interior_uv: optional (2,) pixel inside the silhouette; orients the lines, extending validity to ``d > r``.

    Raises
    ------
    ValueError: lines not (2, 3) or non-finite, identical/parallel planes (no distance), lines meeting at the
        principal point (the axis runs along a ray through the camera centre: no sign for ``c_p``), or
        ``interior_uv`` not strictly between the lines.
    """
    L = np.asarray(lines, dtype=np.float64)
    if L.shape != (2, 3):
        raise ValueError(f"expected lines of shape (2, 3) (two homogeneous lines a u + b v + c = 0), got {L.shape}")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive finite length in metres, got {radius!r}")
    K = _check_K(K)
    L = np.stack([normalize_line(L[0]), normalize_line(L[1])])
    if interior_uv is not None:
        x = np.array([*np.asarray(interior_uv, dtype=np.float64).reshape(2), 1.0])
        side = L @ x
        if np.any(np.abs(side) < 1e-9):
            raise ValueError(f"interior_uv {x[:2]} lies on a silhouette line; give a pixel strictly inside")
        L = L * np.sign(side)[:, None]
    n = L @ K  # Eq. (1): n_i = K^T l_i (rows), since l K = (K^T l)^T
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n1, n2 = n
    c_d = np.cross(n1, n2)  # Eq. (2)
    sin_planes = float(np.linalg.norm(c_d))
    if sin_planes < _MIN_PLANE_SIN:
        raise ValueError(
            "the two lines back-project to the same (parallel) plane: they are one line, "
            "so the cylinder's apparent width is zero and its distance is undefined"
        )
    c_d /= sin_planes
    cos12 = float(np.clip(n1 @ n2, -1.0, 1.0))
    if interior_uv is not None:
        if cos12 <= -1.0 + 1e-15:
            raise ValueError("the oriented lines enclose no angle: the cylinder subtends nothing")
        d = radius / np.sqrt((1.0 + cos12) / 2.0)  # Eq. (1), oriented form: sin(acos|n1.n2|/2) = cos(angle/2)
        n0 = n1 - n2
    else:
        d = radius / np.sin(np.arccos(abs(cos12)) / 2.0)  # Eq. (1)
        plus, minus = n1 + n2, n1 - n2
        n0 = minus if np.linalg.norm(minus) >= np.linalg.norm(plus) else plus
    n0 /= np.linalg.norm(n0)
    direction = np.cross(c_d, n0)  # Eq. (2): c_p = d (c_d x n0)
    direction /= np.linalg.norm(direction)
    if abs(direction[2]) < _MIN_FORWARD_COS:
        raise ValueError(
            "the lines meet at the principal point: the axis lies along a ray through the camera centre, "
            "so the side of the camera it is on (sign of c_p) is undefined; view the cylinder from the side"
        )
    if direction[2] < 0:
        direction = -direction
    if c_d[np.argmax(np.abs(c_d))] < 0:
        c_d = -c_d
    return MonoPose(axis_point=d * direction, axis_dir=c_d, distance=float(d))


def tangent_lines(axis_point: ArrayLike, axis_dir: ArrayLike, radius: float, K: ArrayLike) -> NDArray[np.float64]:
    """The two image lines tangent to an infinite cylinder seen from the camera centre (the exact inverse of
    :func:`mono_pose`, used as analytic ground truth).

    axis_point: (3,) m any point of the axis, camera frame; axis_dir: (3,) direction; radius: m; K: (3, 3).
    Returns (2, 3) normalised lines, each oriented so the cylinder's silhouette is on its positive side.
    Raises ``ValueError`` when the camera centre is inside the cylinder.
    """
    K = _check_K(K)
    a = np.asarray(axis_dir, dtype=np.float64)
    a = a / np.linalg.norm(a)
    p = np.asarray(axis_point, dtype=np.float64)
    q = p - (p @ a) * a  # closest axis point to the camera centre
    d = float(np.linalg.norm(q))
    if d <= radius:
        raise ValueError(f"camera centre is inside the cylinder (distance {d:.4g} m <= radius {radius:.4g} m)")
    e1 = q / d
    e2 = np.cross(a, e1)
    s = radius / d
    c = np.sqrt(1.0 - s * s)
    normals = np.stack([s * e1 + c * e2, s * e1 - c * e2])  # tangent-plane normals, towards the cylinder
    lines = np.linalg.solve(K.T, normals.T).T  # l = K^-T n
    return lines / np.hypot(lines[:, 0], lines[:, 1])[:, None]
