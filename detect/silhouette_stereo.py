"""Cylinder axis and radius from its contour lines in two or more calibrated views (silhouette stereo).

Each contour line ``l`` of view ``k`` back-projects to an interpretation plane through that camera's centre
(paper Eq. 1, :func:`detect.geometry.interpretation_planes`) tangent to the cylinder. In the reference frame the
plane is ``n . X + d = 0`` with ``n = R_k^T K_k^T l / |K_k^T l|`` and ``d = -n . C_k`` (``C_k`` the camera
centre); the lines being oriented with the target on their positive side, points inside have ``n . X + d > 0``.
A cylinder (axis point ``p``, unit direction ``a``, radius ``r``) is tangent to every such plane:

* ``n_i . a = 0`` -- the axis direction is the null vector of the stacked normals (smallest singular vector);
* ``n_i . p + d_i = r`` -- with the direction fixed, ``p`` (anchored by ``a . p = a . p_anchor``) and ``r``
  follow by linear least squares.

That closed form is then refined by Gauss-Newton on the pixel residuals of each measured line against the
predicted contour (:func:`detect.geometry.silhouette_lines`): per line, the offset at its observed middle and
its slope over its observed length, whitened by their covariance: from the line fit (``sigma_px`` edge-point
spread over ``n_points`` points: offset ``sigma / sqrt(n)``, slope ``sigma sqrt(12 / n) / length``) plus a
systematic edge offset ``bias_px`` shared by the same side of the cylinder in every view.
The covariance is the inverse of the Gauss-Newton information matrix in a local chart of the cylinder
(:func:`axis_chart`): rotations of the direction about ``e1, e2`` (rad), shifts of the axis across itself along
``e1, e2`` (m) and the radius (m), with ``e1, e2`` orthonormal and perpendicular to the axis.

No texture is needed: only the two contour lines per view. With one view and a known radius (``radius_prior``)
this is the mono pose of Eq. (1)-(2) with its covariance.

Degenerate geometry is reported, not guessed: when the axis lies (nearly) in the epipolar plane of two views
(its projection runs along the epipolar lines: in a horizontal rectified pair, a horizontal pipe), the two
views' tangent planes (nearly) coincide and depth along the baseline is unobserved; ``degenerate`` is set and,
without a radius prior to fall back on, the covariance says how little is known (or ``axis`` is None when the
information matrix is singular). A view without both contour lines cannot be given (it is the caller's to
leave out).

Frames: a reference frame of the caller's choice (the rectified left camera for a stereo pair, ``base_link``
for wrist views); each view gives ``T_cam_ref`` (4, 4) mapping reference points into its optical frame and its
pinhole ``K`` (undistorted pixels). Metres, radians; conventions in the README.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from detect.geometry import CylinderAxis, check_lines, interpretation_planes
from robots.check import check_K
from robots.frames import as_T

__all__ = [
    "OutlierLineOptions",
    "SilhouetteStereo",
    "SilhouetteStereoOptions",
    "SilhouetteView",
    "axis_chart",
    "chart_basis",
    "contour_lines_in_view",
    "epipolar_angle",
    "silhouette_stereo",
    "without_outlier_line",
]


@dataclass(frozen=True)
class SilhouetteStereoOptions:
    """Settings of :func:`silhouette_stereo`.

    min_epipolar_angle_deg: below this angle between the axis and the epipolar plane through it (deg) the pair's
        depth comes from the apparent width alone: ``degenerate``. The depth error grows as ``1 / sin`` of this
        angle; at 10 deg it is 6x the error across the pipe (set from that growth, not tuned).
    min_sigma_px: floor of the edge-point spread (px): a line fit of a few edge points can claim less than the
        renderer's and the edge search's sub-pixel resolution (set, not tuned).
    edge_bias_px: 1 sigma of a line's systematic offset (px), added in quadrature to the offset the line fit
        predicts: the fit's own spread misses where the edge detector puts the edge of a blurred, shaded,
        anti-aliased silhouette, the same way on the same side in every view; tuned on: the lab cell (detected vs
        true contour lines of 8 pairs: one side ~0.1 px, the other ~0.9 px inside, RMS 0.6 px).
    edge_tilt_px: 1 sigma of a line's systematic tilt (px: the difference of its offsets at its two ends), added
        in quadrature to the slope the line fit predicts: where the edge detector puts the edge moves along the
        line (the shading, the blur, the background change from one end of the pipe to the other), which the
        fit's own spread does not see; independent per line. It widens the covariance only (the estimate's under
        the fit's weights): the fit's weights and its chi^2 (the lines' agreement, judged against their own
        spread) are those without it. Tuned on: the simulated cell in air and water, seed 0, 60 pairs per
        condition (about the smallest tilt that puts the fused axis within its predicted 2 sigma on 95 % of the
        pairs).
    max_iterations, tolerance: Gauss-Newton stops after this many steps or when the step's chart norm is below
        ``tolerance`` (rad / m).
    max_cond: an information matrix with a larger condition number is singular: no estimate.
    """

    min_epipolar_angle_deg: float = 10.0  # deg
    min_sigma_px: float = 0.15  # px
    edge_bias_px: float = 0.6  # px
    edge_tilt_px: float = 0.3  # px
    max_iterations: int = 15
    tolerance: float = 1e-7  # rad / m
    max_cond: float = 1e14


@dataclass(frozen=True)
class SilhouetteView:
    """One calibrated view's contour lines.

    Attributes
    ----------
    lines : (2, 3) float64
        The two contour lines ``(a, b, c)`` in this view's undistorted pixels, oriented with the target on the
        positive side (``detect.pipeline.Detection.lines``).
    K : (3, 3) float64
        Pinhole intrinsics of those pixels.
    T_cam_ref : (4, 4) float64
        Maps reference-frame points into this camera's optical frame.
    ends : (2, 2, 2) float64
        Per line, the two pixels ``(u, v)`` bounding its observed extent (projected onto the line).
    sigma_px : (2,) float64
        Per line, the spread of its edge points about it (px, 1 sigma).
    n_points : (2,) float64
        Per line, the number of independent edge points it was fitted to.
    bias_px : float
        1 sigma of each line's systematic offset (px), independent of ``n_points``.
    """

    lines: NDArray[np.float64]
    K: NDArray[np.float64]
    T_cam_ref: NDArray[np.float64]
    ends: NDArray[np.float64]
    sigma_px: NDArray[np.float64]
    n_points: NDArray[np.float64]
    bias_px: float = 0.0
    _K_inv: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "lines", check_lines(self.lines))
        object.__setattr__(self, "K", check_K(self.K))
        object.__setattr__(self, "_K_inv", np.linalg.inv(self.K))
        object.__setattr__(self, "T_cam_ref", as_T(self.T_cam_ref, "T_cam_ref"))
        ends = np.asarray(self.ends, dtype=np.float64)
        if ends.shape != (2, 2, 2) or not np.all(np.isfinite(ends)):
            raise ValueError(f"ends must be (2, 2, 2) finite pixels (line, end, (u, v)), got shape {ends.shape}")
        # Project the ends onto their lines: only their position along the line matters.
        ends = (
            ends
            - (np.einsum("lej,lj->le", ends, self.lines[:, :2]) + self.lines[:, None, 2])[..., None]
            * (self.lines[:, None, :2])
        )
        if np.any(np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1) < 1.0):
            raise ValueError("each line's ends must be at least 1 px apart along it (its observed extent)")
        object.__setattr__(self, "ends", ends)
        for name in ("sigma_px", "n_points"):
            v = np.broadcast_to(np.asarray(getattr(self, name), dtype=np.float64), (2,)).copy()
            if not np.all(np.isfinite(v) & (v > 0)):
                raise ValueError(f"{name} must be two positive finite numbers, got {v}")
            object.__setattr__(self, name, v)

    def with_spread(self, sigma_px: ArrayLike, bias_px: float | None = None) -> SilhouetteView:
        """This view with other edge spreads (``sigma_px`` (2,), px, positive; ``bias_px`` px, None: as it is),
        its lines, camera and extents as they are (already checked: no second check of the geometry, which costs
        more than the fit that asks for it).

        Raises
        ------
        ValueError
            ``sigma_px`` not two positive finite numbers, or ``bias_px`` negative.
        """
        sig = np.broadcast_to(np.asarray(sigma_px, dtype=np.float64), (2,)).copy()
        if not np.all(np.isfinite(sig) & (sig > 0)):
            raise ValueError(f"sigma_px must be two positive finite numbers, got {sig}")
        bias = self.bias_px if bias_px is None else float(bias_px)
        if not bias >= 0:
            raise ValueError(f"bias_px must be >= 0 px, got {bias_px!r}")
        out = object.__new__(SilhouetteView)
        for f in fields(self):
            object.__setattr__(out, f.name, getattr(self, f.name))
        object.__setattr__(out, "sigma_px", sig)
        object.__setattr__(out, "bias_px", bias)
        return out

    @property
    def K_inv(self) -> NDArray[np.float64]:
        """``K^-1`` (3, 3)."""
        return self._K_inv

    @property
    def sigma_offset(self) -> NDArray[np.float64]:
        """Per line (2,), px: 1 sigma of its offset at the middle of its extent, ``sqrt(sigma^2 / n + bias^2)``."""
        return np.sqrt(self.sigma_px**2 / self.n_points + self.bias_px**2)

    @property
    def sigma_across(self) -> NDArray[np.float64]:
        """Per line (2,), px: 1 sigma of the difference of its offsets at its two ends (slope x length),
        ``sigma sqrt(12 / n)``: a least-squares line through ``n`` points spread evenly over its extent."""
        return self.sigma_px * np.sqrt(12.0 / self.n_points)

    @property
    def centre(self) -> NDArray[np.float64]:
        """The camera centre (3,) in the reference frame, m."""
        R, t = self.T_cam_ref[:3, :3], self.T_cam_ref[:3, 3]
        return -R.T @ t


@dataclass(frozen=True)
class SilhouetteStereo:
    """Result of :func:`silhouette_stereo`.

    Attributes
    ----------
    axis : CylinderAxis or None
        The refined cylinder in the reference frame (``point``: the axis point nearest the first view's ray
        through the middle of its contours); None when the geometry determines nothing.
    covariance : (5, 5) float64 or None
        In the chart of :func:`axis_chart` at ``axis``: rad, rad, m, m, m; scaled up by ``chi2 / dof`` when
        the residuals exceed their standard deviations.
    sigma_angle : float
        rad, 1 sigma of the axis direction (larger principal value).
    sigma_offset : float
        m, 1 sigma of the axis position across the axis (larger principal value).
    sigma_radius : float
        m.
    chi2, dof : float, int
        Sum of the squared whitened residuals and its degrees of freedom.
    epipolar_angle_deg : float
        Angle between the axis and the epipolar plane of the first two views through it (nan with one view).
    degenerate : bool
        The axis is within ``min_epipolar_angle_deg`` of that plane (or one view only): depth from width.
    message : str
    closed_form : CylinderAxis or None
        The linear solution the refinement started from.
    """

    axis: CylinderAxis | None
    covariance: NDArray[np.float64] | None
    sigma_angle: float
    sigma_offset: float
    sigma_radius: float
    chi2: float
    dof: int
    epipolar_angle_deg: float
    degenerate: bool
    message: str
    closed_form: CylinderAxis | None = field(default=None, repr=False)


def chart_basis(direction: ArrayLike) -> NDArray[np.float64]:
    """Two unit vectors (2, 3) perpendicular to ``direction`` (3,) and to each other, ``e2 = a x e1``; the same
    for ``a`` and ``-a`` up to the sign of ``e2`` (``e1`` is built from the coordinate axis least aligned with
    ``a``)."""
    a = np.asarray(direction, dtype=np.float64)
    a = a / np.linalg.norm(a)
    h = np.zeros(3)
    h[int(np.argmin(np.abs(a)))] = 1.0
    e1 = _cross(a, h)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, _cross(a, e1)])


def axis_chart(
    axis: CylinderAxis, x: ArrayLike, basis: NDArray[np.float64] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """The cylinder at chart coordinates ``x`` (5,) around ``axis``: ``(point (3,), direction (3,), radius)``.

    ``direction = normalize(a + x0 e1 + x1 e2)``, ``point = p + x2 e1 + x3 e2``, ``radius = r + x4``, with
    ``(e1, e2) = basis`` (default :func:`chart_basis` of ``a``). Small ``x0, x1`` are rotations (rad).
    """
    E = chart_basis(axis.direction) if basis is None else basis
    x = np.asarray(x, dtype=np.float64)
    d = axis.direction + x[0] * E[0] + x[1] * E[1]
    return axis.point + x[2] * E[0] + x[3] * E[1], d / np.linalg.norm(d), float(axis.radius + x[4])


def epipolar_angle(axis_point: ArrayLike, axis_dir: ArrayLike, centre_a: ArrayLike, centre_b: ArrayLike) -> float:
    """Angle (rad, [0, pi/2]) between the axis direction and the epipolar plane through the axis point and the
    two camera centres (all (3,), one frame). 0 when the axis lies in it or runs along the baseline."""
    p, a = np.asarray(axis_point, float), np.asarray(axis_dir, float)
    ca, cb = np.asarray(centre_a, float), np.asarray(centre_b, float)
    m = np.cross(cb - ca, p - ca)
    nm = float(np.linalg.norm(m))
    if nm < 1e-12:
        return 0.0
    return float(np.arcsin(min(1.0, abs(float(m @ a)) / (nm * float(np.linalg.norm(a))))))


def contour_lines_in_view(
    axis_point: NDArray[np.float64], axis_dir: NDArray[np.float64], radius: float, K: NDArray, T_cam_ref: NDArray
) -> NDArray[np.float64] | None:
    """The two contour lines (2, 3) of the cylinder (reference frame) in a view, oriented with the cylinder on
    their positive side, ``a^2 + b^2 = 1``; None when the camera centre is inside it or behind it.

    The same tangent-plane construction as :func:`detect.geometry.silhouette_lines` (its analytic inverse),
    without the argument checks: this runs in the refinement's inner loop.
    """
    R, t = T_cam_ref[:3, :3], T_cam_ref[:3, 3]
    p, a = R @ axis_point + t, R @ axis_dir
    q = p - (p @ a) * a
    d = float(np.linalg.norm(q))
    if not d > radius:
        return None
    e1 = q / d
    e2 = np.cross(a, e1)
    s = radius / d
    c = math.sqrt(1.0 - s * s)
    n = np.stack([s * e1 + c * e2, s * e1 - c * e2])
    lines = n @ np.linalg.inv(K)  # rows l = K^-T n
    return lines / np.hypot(lines[:, 0], lines[:, 1])[:, None]


def _cross(u: NDArray, v: NDArray) -> NDArray[np.float64]:
    """``u x v`` for (3,) vectors; np.cross costs ~30 us of argument handling per call in the inner loop."""
    return np.array([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


def _planes(view: SilhouetteView) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The view's two tangent planes in the reference frame: unit normals (2, 3) and offsets (2,)."""
    n_cam = interpretation_planes(view.lines, view.K)  # Eq. (1): n = K^T l, oriented with the line
    n = n_cam @ view.T_cam_ref[:3, :3]  # rows R^T n_cam
    return n, -(n @ view.centre)


def _anchor_ray(view: SilhouetteView) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The ray (centre, unit direction), reference frame, through the middle of the view's observed contours."""
    mid = view.ends.mean(axis=(0, 1))
    ray = np.linalg.solve(view.K, np.array([mid[0], mid[1], 1.0])) @ view.T_cam_ref[:3, :3]
    return view.centre, ray / np.linalg.norm(ray)


def _nearest_on_axis(p: NDArray, a: NDArray, c: NDArray, u: NDArray) -> NDArray[np.float64]:
    """The point of the axis ``p + s a`` nearest the ray ``c + t u`` (or the foot of ``c`` when parallel)."""
    w = p - c
    b = float(a @ u)
    den = 1.0 - b * b
    s = -float(w @ a) if den < 1e-12 else (b * float(w @ u) - float(w @ a)) / den
    return p + s * a


def _closed_form(
    views: Sequence[SilhouetteView], radius_prior: tuple[float, float] | None
) -> tuple[NDArray, NDArray, float] | None:
    """Direction from the normals' null vector, then point and radius by linear least squares."""
    planes = [_planes(v) for v in views]
    N = np.vstack([n for n, _ in planes])
    d = np.concatenate([dd for _, dd in planes])
    if len(views) == 1:
        a = np.cross(N[0], N[1])  # Eq. (2): c_d = n1 x n2
        if np.linalg.norm(a) < 1e-12:
            return None
        a /= np.linalg.norm(a)
    else:
        a = np.linalg.svd(N)[2][-1]  # n_i . a = 0 for every tangent plane
    c, u = _anchor_ray(views[0])
    rows = [np.column_stack([N, -np.ones(len(N))]), np.array([[*a, 0.0]])]
    rhs = [-d, [a @ c]]
    if radius_prior is not None:
        r0, sr = radius_prior
        # Weighted like a plane row with 1 mm of error per sigma of the prior: enough to fix the radius when the
        # planes cannot (one view, or two coincident ones), negligible otherwise.
        w = 1e-3 / sr
        rows.append(np.array([[0.0, 0.0, 0.0, w]]))
        rhs.append([w * r0])
    A, b = np.vstack(rows), np.concatenate(rhs)
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[-1] < 1e-9 * sv[0]:
        return None
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    p, r = x[:3], float(x[3])
    if not r > 0:
        return None
    return _nearest_on_axis(p, a, c, u), a, r


def _match(pred: NDArray, meas: NDArray) -> NDArray[np.int64]:
    """Index of the predicted line matching each measured line (by the direction of their oriented normals)."""
    s = meas[:, :2] @ pred[:, :2].T
    return np.array([0, 1]) if s[0, 0] + s[1, 1] >= s[0, 1] + s[1, 0] else np.array([1, 0])


def _whitener(
    views: Sequence[SilhouetteView],
    order: list[NDArray[np.int64]],
    radius_prior: tuple[float, float] | None,
    tilt_px: float = 0.0,
) -> NDArray[np.float64]:
    """``L^-1`` (M, M) with ``L L^T`` the covariance of the raw residuals (:func:`_residuals`' order).

    Offsets: ``sigma^2 / n + bias^2``; the bias is shared by the lines of the same side of the cylinder in every
    view (the same shading and the same background meet there: the edge detector errs the same way), so the
    views' disparity is not blurred by it. Slopes (difference of the offsets at the two ends): ``12 sigma^2 / n +
    tilt_px^2``.
    """
    M = 4 * len(views) + (radius_prior is not None)
    C = np.zeros((M, M))
    for k, v in enumerate(views):
        for j in range(2):
            C[4 * k + 2 * j, 4 * k + 2 * j] = v.sigma_offset[j] ** 2
            C[4 * k + 2 * j + 1, 4 * k + 2 * j + 1] = v.sigma_across[j] ** 2 + tilt_px**2
            for k2 in range(k):
                j2 = int(np.flatnonzero(order[k2] == order[k][j])[0])
                c = v.bias_px * views[k2].bias_px
                C[4 * k + 2 * j, 4 * k2 + 2 * j2] = C[4 * k2 + 2 * j2, 4 * k + 2 * j] = c
    if radius_prior is not None:
        C[-1, -1] = radius_prior[1] ** 2
    return np.linalg.inv(np.linalg.cholesky(C))


def _residuals(
    x: NDArray,
    base: CylinderAxis,
    E: NDArray,
    views: Sequence[SilhouetteView],
    order: list[NDArray[np.int64]],
    radius_prior: tuple[float, float] | None,
    W: NDArray[np.float64],
) -> NDArray[np.float64] | None:
    """Whitened residuals ``W r`` at chart coordinates ``x`` (5,): per line, its offset (px) at its middle from
    the predicted contour and the difference of its offsets at its two ends (px, the slope over its length); the
    radius from the prior. None when the cylinder does not project. One row of :func:`_residuals_many`."""
    out = _residuals_many(np.asarray(x, dtype=np.float64)[None, :], base, E, views, order, radius_prior, W)
    return None if out is None else out[0]


def _residuals_many(
    X: NDArray,
    base: CylinderAxis,
    E: NDArray,
    views: Sequence[SilhouetteView],
    order: list[NDArray[np.int64]],
    radius_prior: tuple[float, float] | None,
    W: NDArray[np.float64],
) -> NDArray[np.float64] | None:
    """Whitened residuals at each row of ``X`` (m, 5) at once (the chart of :func:`axis_chart`; the contours as
    :func:`contour_lines_in_view` predicts them): (m, M), None when any row's cylinder does not project (a camera
    inside it, or the radius not positive)."""
    d = base.direction + X[:, :1] * E[0] + X[:, 1:2] * E[1]
    a = d / np.sqrt(np.einsum("mi,mi->m", d, d))[:, None]  # (m, 3)
    p = base.point + X[:, 2:3] * E[0] + X[:, 3:4] * E[1]
    r = base.radius + X[:, 4]
    if not (r > 0).all():
        return None
    out = np.empty((len(X), 4 * len(views) + (radius_prior is not None)))
    for k, (v, o) in enumerate(zip(views, order, strict=True)):
        R, t = v.T_cam_ref[:3, :3], v.T_cam_ref[:3, 3]
        pc, ac = p @ R.T + t, a @ R.T
        q = pc - np.einsum("mi,mi->m", pc, ac)[:, None] * ac
        dist = np.sqrt(np.einsum("mi,mi->m", q, q))
        if not (dist > r).all():
            return None
        e1 = q / dist[:, None]
        # ac x e1, written out (np.cross costs ~30 us of argument handling a call)
        e2 = np.column_stack([ac[:, 1] * e1[:, 2] - ac[:, 2] * e1[:, 1], ac[:, 2] * e1[:, 0] - ac[:, 0] * e1[:, 2],
                              ac[:, 0] * e1[:, 1] - ac[:, 1] * e1[:, 0]])  # fmt: skip
        sn = (r / dist)[:, None]
        cs = np.sqrt(1.0 - sn * sn)
        lines = np.stack([sn * e1 + cs * e2, sn * e1 - cs * e2], axis=1) @ v.K_inv  # (m, 2, 3)
        lines = lines / np.hypot(lines[..., 0], lines[..., 1])[..., None]
        pred = lines[:, o]
        sv = np.einsum("mlj,lej->mle", pred[..., :2], v.ends) + pred[..., 2][..., None]  # (m, 2 lines, 2 ends)
        out[:, 4 * k : 4 * k + 4 : 2] = 0.5 * (sv[..., 0] + sv[..., 1])
        out[:, 4 * k + 1 : 4 * k + 4 : 2] = sv[..., 1] - sv[..., 0]
    if radius_prior is not None:
        out[:, -1] = r - radius_prior[0]
    return out @ W.T


def _jacobian(fm, x: NDArray, f0: NDArray, steps: NDArray) -> NDArray[np.float64] | None:
    """Forward differences (the residuals are smooth; 1e-6 steps keep the truncation error far below noise),
    the five displaced residual vectors from one call of ``fm`` (:func:`_residuals_many`)."""
    F = fm(x + np.diag(steps))
    if F is None:
        return None
    return ((F - f0) / steps[:, None]).T


def _failed(message: str, epi: float = math.nan, degenerate: bool = False, closed=None) -> SilhouetteStereo:
    return SilhouetteStereo(None, None, math.inf, math.inf, math.inf, math.nan, 0, epi, degenerate, message, closed)


def silhouette_stereo(
    views: Sequence[SilhouetteView],
    options: SilhouetteStereoOptions | None = None,
    *,
    radius_prior: tuple[float, float] | None = None,
    frame: str = "ref",
) -> SilhouetteStereo:
    """Cylinder axis, radius and covariance from the contour lines of calibrated views (module docstring).

    Parameters
    ----------
    views : sequence of SilhouetteView
        At least one; two views determine the radius, one needs ``radius_prior``.
    options : SilhouetteStereoOptions or None
    radius_prior : (radius m, sigma m) or None
        A known radius and its 1-sigma uncertainty, as one more residual.
    frame : str
        Name of the reference frame, carried by the result's axes.

    Returns
    -------
    SilhouetteStereo
        ``axis`` None with a message when the planes determine nothing (parallel planes, the camera inside the
        cylinder, a singular information matrix); ``degenerate`` reports the axis near the epipolar plane.

    Raises
    ------
    ValueError
        No views, or one view without ``radius_prior``, or a prior that is not two positive numbers.
    """
    opt = options or SilhouetteStereoOptions()
    views = list(views)
    if not views:
        raise ValueError("views is empty: give at least one SilhouetteView")
    if radius_prior is not None:
        r0, sr = (float(v) for v in radius_prior)
        if not (np.isfinite(r0) and np.isfinite(sr) and r0 > 0 and sr > 0):
            raise ValueError(f"radius_prior must be (radius m, sigma m), both positive, got {radius_prior!r}")
        radius_prior = (r0, sr)
    elif len(views) == 1:
        raise ValueError("one view gives the radius only with radius_prior (its width is distance x radius)")
    floor, bias = opt.min_sigma_px, opt.edge_bias_px
    views = [
        v if np.all(v.sigma_px >= floor) and v.bias_px >= bias else v.with_spread(np.maximum(v.sigma_px, floor),
                                                                                  max(v.bias_px, bias))
        for v in views
    ]  # fmt: skip
    cf = _closed_form(views, radius_prior)
    if cf is None:
        # Rank-deficient planes: the views' tangent planes coincide (the axis along the baseline).
        return _failed(
            "the tangent planes determine no cylinder (coincident planes: axis along the baseline?)",
            degenerate=len(views) >= 2,
        )
    closed = CylinderAxis(cf[0], cf[1], cf[2], frame)
    epi = math.nan
    if len(views) >= 2:
        epi = math.degrees(epipolar_angle(cf[0], cf[1], views[0].centre, views[1].centre))
    degenerate = len(views) < 2 or epi < opt.min_epipolar_angle_deg
    base = closed
    E = chart_basis(base.direction)
    order = []
    for v in views:
        pred = contour_lines_in_view(base.point, base.direction, base.radius, v.K, v.T_cam_ref)
        if pred is None:
            return _failed("a camera centre lies inside the closed-form cylinder", epi, degenerate, closed)
        order.append(_match(pred, v.lines))

    W = _whitener(views, order, radius_prior)

    def f(x: NDArray) -> NDArray | None:
        return _residuals(x, base, E, views, order, radius_prior, W)

    def fm(X: NDArray) -> NDArray | None:
        return _residuals_many(X, base, E, views, order, radius_prior, W)

    x = np.zeros(5)
    r = f(x)
    if r is None:
        return _failed("the closed-form cylinder does not project into every view", epi, degenerate, closed)
    steps = np.full(5, 1e-6)  # rad / m: forward differences, far above rounding of px-scale residuals
    # Levenberg-Marquardt on the 5 chart coordinates; the Jacobian is recomputed only after an accepted step.
    lam = 1e-6
    J = _jacobian(fm, x, r, steps)
    for _ in range(opt.max_iterations):
        if J is None:
            break
        H, g = J.T @ J, J.T @ r
        try:
            dx = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-30), g)
        except np.linalg.LinAlgError:
            break
        r_new = f(x + dx)
        if r_new is not None and r_new @ r_new <= r @ r:
            gain = r @ r - r_new @ r_new
            x, r = x + dx, r_new
            lam = max(lam / 10, 1e-9)
            if np.linalg.norm(dx) < opt.tolerance or gain < 1e-10 * max(1.0, r @ r):
                break
            J = _jacobian(fm, x, r, steps)
        else:
            lam *= 10
            if lam > 1e3:
                break
    p, a, rad = axis_chart(base, x, E)
    axis = CylinderAxis(_nearest_on_axis(p, a, *_anchor_ray(views[0])), a, rad, frame)
    if len(views) >= 2:  # the refined axis decides the geometry
        epi = math.degrees(epipolar_angle(axis.point, axis.direction, views[0].centre, views[1].centre))
        degenerate = epi < opt.min_epipolar_angle_deg
    # Covariance in the chart of the refined axis (its own basis), from a fresh Jacobian there.
    E2 = chart_basis(axis.direction)
    order2 = []
    for v in views:
        pred = contour_lines_in_view(axis.point, axis.direction, axis.radius, v.K, v.T_cam_ref)
        order2.append(_match(pred, v.lines) if pred is not None else np.array([0, 1]))
    W2 = _whitener(views, order2, radius_prior)
    r2 = _residuals(np.zeros(5), axis, E2, views, order2, radius_prior, W2)
    J2 = None if r2 is None else _jacobian(lambda Z: _residuals_many(Z, axis, E2, views, order2, radius_prior, W2),
                                           np.zeros(5), r2, steps)  # fmt: skip
    if r2 is None or J2 is None:
        return _failed("the refined cylinder does not project into every view", epi, degenerate, closed)
    H = J2.T @ J2
    chi2 = float(r2 @ r2)
    dof = len(r2) - 5
    sv = np.linalg.svd(H, compute_uv=False)
    if sv[-1] <= 0 or sv[0] / sv[-1] > opt.max_cond:
        return _failed("the views do not determine the cylinder (singular information: axis along the baseline?)",
                       epi, True, closed)  # fmt: skip
    cov = np.linalg.inv(H)
    if opt.edge_tilt_px > 0:
        # The tilt is an error the fit does not weigh (its weights and chi^2 judge the lines against their own
        # spread): the estimate's covariance under it, H^-1 J^T (W C_tilt W^T) J H^-1 in the whitened residuals.
        M = W2 @ np.linalg.inv(_whitener(views, order2, radius_prior, opt.edge_tilt_px))
        G = cov @ J2.T @ M
        cov = G @ G.T
    if dof > 0 and chi2 > dof:
        cov *= chi2 / dof
    cov = 0.5 * (cov + cov.T)
    s_ang = math.sqrt(float(np.linalg.eigvalsh(cov[:2, :2])[-1]))
    s_off = math.sqrt(float(np.linalg.eigvalsh(cov[2:4, 2:4])[-1]))
    s_rad = math.sqrt(float(cov[4, 4]))
    msg = f"silhouette stereo: {len(views)} views, chi2 {chi2:.1f} / {dof} dof"
    if degenerate:
        msg += (
            f"; degenerate: the axis is {epi:.1f} deg from the epipolar plane (depth from the width only)"
            if len(views) >= 2
            else "; one view: depth from the width and the radius prior"
        )
    return SilhouetteStereo(axis, cov, s_ang, s_off, s_rad, chi2, dof, epi, degenerate, msg, closed)


@dataclass(frozen=True)
class OutlierLineOptions:
    """Settings of :func:`without_outlier_line`.

    min_chi2_per_dof: the full fit's chi^2 per degree of freedom from which one line is suspected (a true
        four-line pair stays near 1; a cast shadow's edge taken for one contour gives 6-12); tuned on: the
        cell in coastal water, seed 0.
    max_chi2_per_dof: the fit without the suspect must reproject onto the other lines this well (chi^2 over
        the remaining degrees of freedom); set: ~1.4 sigma per residual.
    min_ratio: and this many times better than without any other line (else the four lines do not say which
        one is wrong: two views of two lines leave 2 degrees of freedom once one line goes); tuned on: the
        cell in coastal water, seed 0 (the shadow edge 40x, an ambiguous pair 3.5x).
    min_cloud_gain, cloud_inlier_m: in :func:`detect.stereo_pipeline.detect_stereo`, when no single line is to
        blame, one side's two lines (a cast shadow's edge seen by both views) are refused when the cylinder
        without them holds this many times the cloud points (within ``cloud_inlier_m``, m) of the four-line
        fit's; tuned on: the cell in coastal water, seed 0 (the shadow side 1.6x, an ambiguous pair 1.1x);
        the cloud-fit threshold of the cell (stereo-air).
    """

    min_chi2_per_dof: float = 4.0
    max_chi2_per_dof: float = 2.0
    min_ratio: float = 10.0
    min_cloud_gain: float = 1.3
    cloud_inlier_m: float = 0.01


# px: a line's edge spread that gives it no weight (its residuals whitened by this are ~0).
_NO_WEIGHT_PX = 1e4


def without_outlier_line(
    views: Sequence[SilhouetteView],
    full: SilhouetteStereo,
    options: SilhouetteStereoOptions | None = None,
    outlier: OutlierLineOptions | None = None,
    *,
    radius_prior: tuple[float, float] | None = None,
    frame: str = "ref",
) -> tuple[SilhouetteStereo, tuple[int, int] | None]:
    """The silhouette stereo of ``views`` without the one line that the others contradict, when exactly one does.

    A cast shadow's edge or a shading terminator taken for a contour in one view is a line of the surface
    (or of the seabed), not a tangent plane: the other three planes agree on a cylinder of the known radius
    that this line misses. Each line in turn is given no weight (``sigma_px`` of 1e4 px) and the rest fitted;
    the line is refused when the full fit's chi^2 per dof is at least ``outlier.min_chi2_per_dof``, the fit
    without it reprojects within ``outlier.max_chi2_per_dof`` (chi^2 over ``dof - 2``) and at least
    ``outlier.min_ratio`` times better than the fit without any other line.

    Parameters
    ----------
    views : sequence of SilhouetteView
        Two or more views (as given to :func:`silhouette_stereo` for ``full``).
    full : SilhouetteStereo
        Their fit with all lines.
    options, radius_prior, frame
        As for :func:`silhouette_stereo`.

    Returns
    -------
    (SilhouetteStereo, (view index, line index) or None)
        The fit without the refused line (its ``dof`` still counts the line's two residuals; its ``chi2``
        is that of the others), or ``full`` and None when no line is singled out.
    """
    out = outlier or OutlierLineOptions()
    views = list(views)
    if len(views) < 2 or full.axis is None or full.dof <= 2 or full.chi2 / full.dof < out.min_chi2_per_dof:
        return full, None
    tries = []
    for k, v in enumerate(views):
        for j in range(2):
            sig = v.sigma_px.copy()
            sig[j] = _NO_WEIGHT_PX
            vs = list(views)
            vs[k] = v.with_spread(sig)
            res = silhouette_stereo(vs, options, radius_prior=radius_prior, frame=frame)
            if res.axis is not None:
                tries.append((res.chi2 / (res.dof - 2), (k, j), res))
    if len(tries) < 2:
        return full, None
    tries.sort(key=lambda t: t[0])
    best, second = tries[0], tries[1]
    if best[0] > out.max_chi2_per_dof or best[0] * out.min_ratio > second[0]:
        return full, None
    res = best[2]
    k, j = best[1]
    msg = res.message + f"; line {j} of view {k} refused (chi2/dof {full.chi2 / full.dof:.1f} -> {best[0]:.2f})"
    return replace(res, message=msg), best[1]
