"""The paper's image geometry of a cylinder, and the one type for a cylinder's axis.

One home for: :class:`CylinderAxis` (point, direction, radius, frame), used by the mono pose, the stereo fit,
the grasp and the simulator's truth; the silhouette (contour) lines of a cylinder seen by a pinhole camera;
the projected axis; the interpretation planes of image lines (Eq. 1); and the mono pose from the two
silhouette lines (Oleari et al., MARIS, Eq. (1)-(2)). Camera frame: x right, y down, z forward (OpenCV),
metres. Image lines are homogeneous ``(a, b, c)`` with ``a u + b v + c = 0`` for pixels ``(u, v)`` = (col, row).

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

from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.check import check_K, check_unit, check_vec3
from robots.frames import as_T

__all__ = [
    "CylinderAxis",
    "MonoPose",
    "axis_line_from_silhouettes",
    "axis_plane",
    "check_lines",
    "cross_sections",
    "lab_across",
    "lab_at",
    "interpretation_planes",
    "intersect_axis_planes",
    "mono_pose",
    "normalize_line",
    "projected_axis_line",
    "silhouette_lines",
    "transform_axis",
]

# A pair of tangent planes closer than this (|sin| of their angle) cannot give a distance.
_MIN_PLANE_SIN = 1e-9
# The closest axis point must be at least this far in front of the image plane (as a cosine) to fix a sign.
_MIN_FORWARD_COS = 1e-6


@dataclass(frozen=True)
class CylinderAxis:
    """A cylinder's axis and radius in a named frame.

    Attributes
    ----------
    point : (3,) float64, m
        A point of the axis: the cylinder's centre when it is known (a fit's inlier centroid, the
        simulator's truth), else the axis point the estimator gives (the mono pose: nearest the camera).
    direction : (3,) float64
        Unit axis direction (normalised on construction). A cylinder has no head: the sign carries no meaning.
    radius : float, m
        ``nan`` when the estimator does not know it.
    frame : str
        The frame ``point`` and ``direction`` are expressed in (``"base_link"``, ``"stereo"``, a camera).

    Raises
    ------
    ValueError
        A non-finite or non-(3,) point or direction, a zero direction, or a radius that is not positive
        (``nan`` is allowed: unknown).
    """

    point: NDArray[np.float64]
    direction: NDArray[np.float64]
    radius: float
    frame: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", check_vec3(self.point, "axis point"))
        object.__setattr__(self, "direction", check_unit(self.direction, "axis direction"))
        r = float(self.radius)
        if not (np.isnan(r) or (np.isfinite(r) and r > 0.0)):
            raise ValueError(f"cylinder radius must be positive (m) or nan (unknown), got {self.radius!r}")
        object.__setattr__(self, "radius", r)

    def transformed(self, T_new_frame: ArrayLike, new_frame: str) -> CylinderAxis:
        """The same axis in ``new_frame``, given ``T_new_frame`` (4, 4) mapping points of ``frame`` to it."""
        T = as_T(T_new_frame, f"T_{new_frame}_{self.frame}")
        point, direction = transform_axis(T[:3, :3], T[:3, 3], self.point, self.direction)
        return replace(self, point=point, direction=direction, frame=new_frame)

    def angle_to(self, other: CylinderAxis) -> float:
        """Angle (rad, in [0, pi/2]) between this axis and ``other`` (sign-free: an axis has no head)."""
        return float(np.arccos(min(1.0, abs(float(self.direction @ other.direction)))))

    def distance_to(self, p: ArrayLike) -> float:
        """Distance (m) of the point ``p`` (3,) from this axis line, both in ``frame``."""
        w = check_vec3(p, "p") - self.point
        return float(np.linalg.norm(np.cross(self.direction, w)))

    def foot_of(self, p: ArrayLike) -> NDArray[np.float64]:
        """The axis point (3,) nearest to ``p`` (3,), both in ``frame``, m."""
        q = check_vec3(p, "p")
        return self.point + ((q - self.point) @ self.direction) * self.direction


def transform_axis(
    R: NDArray[np.float64], t: NDArray[np.float64], point: NDArray[np.float64], direction: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """An axis ``(point (3,) m, direction (3,))`` moved by the rotation ``R`` (3, 3) and translation ``t`` (3,) m
    of a rigid transform: ``(R p + t, R a)``, the direction as rotated (unit when ``a`` is, up to rounding).

    The one home of :meth:`CylinderAxis.transformed`'s arithmetic, on bare arrays and unchecked, for callers that
    move an axis many times (a covariance's finite differences, :func:`detect.fusion.transform_estimate`);
    :meth:`CylinderAxis.transformed` checks the transform and normalises the direction.
    """
    return point @ R.T + t, R @ direction


@dataclass(frozen=True)
class MonoPose:
    """Cylinder axis from one image, in the camera frame.

    axis: the :class:`CylinderAxis`; its ``point`` is the axis point closest to the camera centre
        (``c_p``), with ``z > 0``; its ``direction`` is ``c_d``, signed so that its largest-magnitude
        component is positive, for reproducibility; its ``radius`` is the known radius the pose used.
    distance: m, camera centre to axis (``d = |c_p|``).
    """

    axis: CylinderAxis
    distance: float

    @property
    def axis_point(self) -> NDArray[np.float64]:
        """(3,) m, ``c_p``: the axis point closest to the camera centre."""
        return self.axis.point

    @property
    def axis_dir(self) -> NDArray[np.float64]:
        """(3,) unit, ``c_d``."""
        return self.axis.direction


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


def mono_pose(
    lines: ArrayLike,
    K: ArrayLike,
    radius: float,
    *,
    interior_uv: ArrayLike | None = None,
    frame: str = "camera",
) -> MonoPose:
    """Cylinder axis and distance from its two silhouette lines (Eq. (1)-(2); geometry in the module doc).

    Parameters
    ----------
    lines: (2, 3) homogeneous image lines ``(a, b, c)``, ``a u + b v + c = 0``, pixels of the image K belongs to.
    K: (3, 3) camera intrinsics (undistorted image).
    radius: m, known cylinder radius ``r``.
    interior_uv: optional (2,) pixel inside the silhouette; orients the lines, extending validity to ``d > r``.
    frame: name of the camera's optical frame, carried by the result's axis.

    Raises
    ------
    ValueError: lines not (2, 3) or non-finite, identical/parallel planes (no distance), lines meeting at the
        principal point (the axis runs along a ray through the camera centre: no sign for ``c_p``), or
        ``interior_uv`` not strictly between the lines.
    """
    L = check_lines(lines)
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive finite length in metres, got {radius!r}")
    K = check_K(K)
    if interior_uv is not None:
        x = np.array([*np.asarray(interior_uv, dtype=np.float64).reshape(2), 1.0])
        side = L @ x
        if np.any(np.abs(side) < 1e-9):
            raise ValueError(f"interior_uv {x[:2]} lies on a silhouette line; give a pixel strictly inside")
        L = L * np.sign(side)[:, None]
    n1, n2 = interpretation_planes(L, K)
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
    return MonoPose(CylinderAxis(d * direction, c_d, radius, frame), distance=float(d))


def check_lines(lines: ArrayLike, name: str = "lines") -> NDArray[np.float64]:
    """Return two finite image lines (2, 3), each scaled so that ``a^2 + b^2 = 1``.

    Raises ``ValueError`` for another shape, NaN or inf, or the line at infinity (``a = b = 0``).
    """
    L = np.asarray(lines, dtype=np.float64)
    if L.shape != (2, 3):
        raise ValueError(
            f"expected {name} of shape (2, 3) (two homogeneous lines a u + b v + c = 0), got {L.shape}"
        )
    return np.stack([normalize_line(L[0]), normalize_line(L[1])])


def lab_at(image_bgr: NDArray[np.uint8], pts: NDArray[np.float64]) -> NDArray[np.float32]:
    """CIELAB (OpenCV's 8-bit scale, as float32) of ``image_bgr`` at the sub-pixel points ``pts`` (R, C, 2) px
    (u, v), e.g. samples along :func:`cross_sections`: bilinear, the border replicated for points off the
    picture. Shape (R, C, 3)."""
    bgr = cv2.remap(image_bgr, pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB).astype(np.float32)


def cross_sections(
    lines: NDArray[np.float64], span: tuple[ArrayLike, ArrayLike], count: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
    """Cross-sections of the band between two lines: ``count`` points ``base`` evenly over the central 80 % of
    ``span`` (from 0.1 to 0.9 of the way), the unit normal ``n`` of the span (``d`` turned +90 deg) and, for each
    section, the offsets along ``n`` where it meets each line.

    Parameters
    ----------
    lines : (2, 3) float64
        Normalised lines ``a u + b v + c = 0`` (:func:`check_lines`), px.
    span : ((2,), (2,))
        The band's visible extent along its axis, px.
    count : int
        Sections.

    Returns
    -------
    (base (count, 2), n (2,), cross (2, count)) or None
        px; ``cross[i, k]``: the signed offset along ``n`` from ``base[k]`` to line i. None when the span is
        under 1 px or a line runs along the sections (no band between).
    """
    p0, p1 = (np.asarray(p, dtype=np.float64) for p in span)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    if length < 1.0:
        return None
    d = axis / length
    n = np.array([-d[1], d[0]])
    base = p0[None, :] + np.linspace(0.1, 0.9, count)[:, None] * axis[None, :]
    cross = []
    for ln in lines:
        den = float(ln[:2] @ n)
        if abs(den) < 1e-6:
            return None
        cross.append(-(base @ ln[:2] + ln[2]) / den)  # signed distance along n to where the section meets the line
    return base, n, np.stack(cross)



def lab_across(
    image_bgr: NDArray[np.uint8],
    sections: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    shares: NDArray[np.float64],
) -> NDArray[np.float32]:
    """CIELAB (:func:`lab_at`) across the band of :func:`cross_sections`' ``sections`` at ``shares`` (k,) of its
    width, measured from the line nearer ``-n`` (0) to the other (1); shares outside [0, 1] lie beyond the lines.
    Shape (S, k, 3): one row per section."""
    base, n, cross = sections  # (S, 2), (2,), (2, S)
    o0, o1 = cross.min(axis=0), cross.max(axis=0)
    offs = o0[:, None] + shares[None, :] * (o1 - o0)[:, None]  # (S, k) along n
    return lab_at(image_bgr, base[:, None, :] + offs[..., None] * n[None, None, :])

def interpretation_planes(lines: ArrayLike, K: ArrayLike) -> NDArray[np.float64]:
    """Unit normals (N, 3) of the planes through the camera centre that image as ``lines`` (N, 3), Eq. (1).

    ``n_i = K^T l_i / ||K^T l_i||``: a point ``P`` (camera frame) lies on the plane of ``l_i`` exactly when its
    pixel lies on ``l_i``. The sign follows the line's: pixels on the line's positive side are points with
    ``n_i . P > 0``.
    """
    L = np.asarray(lines, dtype=np.float64).reshape(-1, 3)
    n = L @ check_K(K)  # rows n_i = K^T l_i, since l K = (K^T l)^T
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    if not np.all(np.isfinite(n)) or np.any(norm < 1e-12):
        raise ValueError("an image line has no interpretation plane (non-finite, or the line at infinity)")
    return n / norm


def silhouette_lines(
    axis_point: ArrayLike, axis_dir: ArrayLike, radius: float, K: ArrayLike
) -> NDArray[np.float64]:
    """The two silhouette (contour) lines (2, 3) of an infinite cylinder seen by a pinhole camera.

    The exact inverse of :func:`mono_pose`, used by the renderer and as analytic ground truth. The tangent
    planes through the camera centre contain the axis direction ``a`` and lie at distance ``r`` from the axis:
    with ``q`` the axis point nearest the centre, ``d = |q|``, ``e1 = q / d``, ``e2 = a x e1`` and ``s = r / d``,
    their normals are ``n = s e1 +- sqrt(1 - s^2) e2`` and the lines ``l = K^-T n``.

    Parameters
    ----------
    axis_point : (3,) m, any point of the axis, camera frame.
    axis_dir : (3,) axis direction (any length).
    radius : m.
    K : (3, 3) pinhole intrinsics (no distortion).

    Returns
    -------
    (2, 3) lines with ``a^2 + b^2 = 1``, each oriented so that the silhouette (and the projected axis) is on
    its positive side.

    Raises
    ------
    ValueError
        The camera centre is inside the cylinder, or a bad shape, value or ``K``.
    """
    K = check_K(K)
    a = check_unit(axis_dir, "axis_dir")
    p = check_vec3(axis_point, "axis_point")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive finite length in metres, got {radius!r}")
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


def projected_axis_line(axis_point: ArrayLike, axis_dir: ArrayLike, K: ArrayLike) -> NDArray[np.float64]:
    """Image line (3,) of the axis ``p + t a`` (camera frame, m): ``l_0 = K^-T (p x a)``, ``a^2 + b^2 = 1``.

    Raises ``ValueError`` when the axis passes through the camera centre (it projects to a point).
    """
    Km = check_K(K)
    n0 = np.cross(check_vec3(axis_point, "axis_point"), check_vec3(axis_dir, "axis_dir"))
    if np.linalg.norm(n0) < 1e-12:
        raise ValueError("the axis passes through the camera centre: it projects to a point")
    l0 = np.linalg.solve(Km.T, n0)
    return l0 / np.linalg.norm(l0[:2])


def axis_line_from_silhouettes(lines: ArrayLike, K: ArrayLike | None = None) -> NDArray[np.float64]:
    """Projected axis ``l_0`` (3,), ``a^2 + b^2 = 1``, from the two silhouette lines (2, 3).

    With ``K``: the plane through the camera centre and the axis bisects the two tangent planes, so
    ``l_0 = K^-T (n_1 + n_2)`` with ``n_i`` the interpretation-plane normals (Eq. 1), both lines oriented so
    that their image normals ``(a_i, b_i)`` agree. Without ``K``: the image bisector ``l_1 + l_2``, which
    differs from the projected axis only by perspective.

    Raises ``ValueError`` for coincident lines or lines of opposite orientation whose bisector is at infinity.
    """
    L = check_lines(lines)
    if L[0, :2] @ L[1, :2] < 0.0:  # orient both normals the same way, so the strip between them is "inside"
        L[1] = -L[1]
    if K is None:
        l0 = L[0] + L[1]
    else:
        Km = check_K(K)
        n = interpretation_planes(L, Km)
        if np.linalg.norm(np.cross(n[0], n[1])) < 1e-12:
            raise ValueError("the two contour lines coincide: no cylinder width to bisect")
        l0 = np.linalg.solve(Km.T, n[0] + n[1])  # l_0 = K^-T n_0
    ab = float(np.linalg.norm(l0[:2]))
    if ab < 1e-12:
        raise ValueError("the projected axis is the line at infinity (contours of opposite orientation)")
    return l0 / ab


def axis_plane(
    lines: ArrayLike, K: ArrayLike, T_base_cam: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The interpretation plane of the projected axis in the base frame: unit normal (3,) and a point (3,) m.

    ``n_0 = R_base_cam K^T l_0`` (Eq. 1 applied to ``l_0`` from :func:`axis_line_from_silhouettes`); the
    point is the camera centre. One image measures this plane precisely; depth along it, it does not.
    """
    T = as_T(T_base_cam, "T_base_cam")
    l0 = axis_line_from_silhouettes(lines, K)
    n = T[:3, :3] @ interpretation_planes(l0, K)[0]
    return n / np.linalg.norm(n), T[:3, 3].copy()


def intersect_axis_planes(
    prior: CylinderAxis,
    plane_a: tuple[NDArray[np.float64], NDArray[np.float64]],
    plane_b: tuple[NDArray[np.float64], NDArray[np.float64]],
    *,
    min_angle_rad: float = float(np.deg2rad(5.0)),
) -> CylinderAxis:
    """The axis as the intersection of two axis interpretation planes ``(n, C)`` (:func:`axis_plane`), one frame.

    Direction ``n_a x n_b`` (signed like the prior's); point: the one on both planes nearest the prior's
    point, ``p = p_0 - N^T (N N^T)^{-1} (N p_0 - b)`` with ``N = [n_a; n_b]``, ``b_i = n_i . C_i``. Planes
    closer than ``min_angle_rad`` are ill-conditioned: the prior is then only projected onto ``plane_b``.
    The radius and frame are the prior's. (Two views' four tangent planes, which also give the radius and a
    covariance, are :func:`detect.silhouette_stereo.silhouette_stereo`.)
    """
    (na, Ca), (nb, Cb) = plane_a, plane_b
    d = np.cross(na, nb)
    if np.linalg.norm(d) < np.sin(min_angle_rad):
        p = prior.point - ((prior.point - Cb) @ nb) * nb
        dd = prior.direction - (prior.direction @ nb) * nb
        return replace(prior, point=p, direction=dd / np.linalg.norm(dd))
    d /= np.linalg.norm(d)
    if d @ prior.direction < 0:
        d = -d
    N = np.stack([na, nb])
    b = np.array([na @ Ca, nb @ Cb])
    p0 = prior.point
    p = p0 - N.T @ np.linalg.solve(N @ N.T, N @ p0 - b)
    return replace(prior, point=p, direction=d)
