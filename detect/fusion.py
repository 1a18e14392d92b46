"""One cylinder from several estimates, weighted by their covariances, with an honest reliability.

Every estimate is a :class:`detect.geometry.CylinderAxis` with a (5, 5) covariance in the local chart of
:func:`detect.silhouette_stereo.axis_chart` (two rotations of the direction, rad; two shifts across the axis, m;
the radius, m). :func:`fuse_axes` re-expresses each in the chart of the most precise one (a point's slide along
the axis carries no information and is dropped), tests each against it by the Mahalanobis distance of their
difference, and averages the agreeing ones by information (the inverse covariances):
``x = (sum S_k^-1)^-1 sum S_k^-1 x_k``, covariance ``(sum S_k^-1)^-1``.

:func:`cloud_depth` measures what silhouettes are weakest at, their depth (with a baseline of a few degrees it
comes mostly from the apparent width), from the stereo cloud: the estimate's axis slid along the line of sight
until the cloud's points lie at its radius, combined with the estimate by their variances. When that slide
refutes the estimate, :func:`refuted_depth` decides which depth to keep by the cloud's own cylinder fit.

An estimate that disagrees with the reference beyond ``max_mahalanobis`` is left out and named in
``conflicts``: a cloud fit that disagrees with the silhouettes is flagged, never averaged in. One whose axis
is more than ``max_angle_rad`` from the reference's and whose direction is the vaguer agrees only by that
vagueness: it is left out too (its position and radius hold along its own direction). The result is
``reliable`` when its predicted 2-sigma errors meet :class:`FusionOptions`' limits (default: the paper's Fig. 7
success criteria), the reference estimate has no reason to be distrusted (``trusted``) and nothing conflicts
with it unexplained.

:func:`cloud_fit_covariance` gives a cylinder fit's covariance from its inliers: Gauss-Newton information of the
radial residuals, scaled by their spread and by the correlation of block-matching depths (one independent
measurement per matching block).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from detect.geometry import CylinderAxis, transform_axis
from detect.silhouette_stereo import axis_chart, chart_basis

__all__ = [
    "AxisEstimate",
    "FusedAxis",
    "FusionOptions",
    "chart_coordinates",
    "cloud_depth",
    "cloud_fit_covariance",
    "fuse_axes",
    "refuted_depth",
    "transform_estimate",
]


@dataclass(frozen=True)
class FusionOptions:
    """Settings of :func:`fuse_axes`.

    max_mahalanobis: squared Mahalanobis distance (5 dof) beyond which an estimate conflicts with the
        reference: chi^2(5) at 99.9 %.
    max_angle_rad, max_offset_m, max_radius_m: the fused estimate is reliable when 2 sigma of each is below
        these: the paper's Fig. 7 success criteria (5 deg, 2 cm, 5 mm).
    """

    max_mahalanobis: float = 20.5
    max_angle_rad: float = math.radians(5.0)
    max_offset_m: float = 0.02
    max_radius_m: float = 0.005


@dataclass(frozen=True)
class AxisEstimate:
    """One estimate to fuse: ``name`` ("cloud", "silhouette", "mono"), its axis, its (5, 5) chart covariance
    (:func:`detect.silhouette_stereo.axis_chart` at ``axis``) and whether its own checks passed (``trusted``:
    e.g. a reliable fit, silhouettes with a plausible chi^2)."""

    name: str
    axis: CylinderAxis
    covariance: NDArray[np.float64]
    trusted: bool = True

    def __post_init__(self) -> None:
        C = np.asarray(self.covariance, dtype=np.float64)
        if C.shape != (5, 5) or not np.all(np.isfinite(C)):
            raise ValueError(f"covariance of {self.name!r} must be a finite (5, 5) array, got shape {C.shape}")
        object.__setattr__(self, "covariance", 0.5 * (C + C.T))


@dataclass(frozen=True)
class FusedAxis:
    """Result of :func:`fuse_axes`.

    axis: the fused cylinder (frame of the inputs); covariance (5, 5) in its chart; sigma_angle (rad),
    sigma_offset (m), sigma_radius (m): 1 sigma (larger principal values); used: the estimates averaged;
    conflicts: name -> squared Mahalanobis distance of those left out; reliable; message; trusted: the
    reference estimate passed its own checks (False: no estimate did, e.g. silhouettes whose depth the cloud
    contradicts; the result may be of another object, not merely imprecise).
    """

    axis: CylinderAxis
    covariance: NDArray[np.float64] = field(repr=False)
    sigma_angle: float
    sigma_offset: float
    sigma_radius: float
    used: tuple[str, ...]
    conflicts: dict[str, float]
    reliable: bool
    message: str
    trusted: bool = True


def chart_coordinates(axis: CylinderAxis, ref: CylinderAxis, basis: NDArray | None = None) -> NDArray[np.float64]:
    """The chart coordinates (5,) of ``axis`` around ``ref`` (:func:`detect.silhouette_stereo.axis_chart`'s
    inverse): the direction (signed towards ``ref``'s) as ``a / (a . a_ref)`` on ``e1, e2``; the point where the
    axis crosses the plane through ``ref.point`` perpendicular to ``a_ref``, on ``e1, e2``; the radius difference.

    Raises ``ValueError`` when the axes are perpendicular (no crossing to compare).
    """
    E = chart_basis(ref.direction) if basis is None else basis
    return _coordinates(axis.point, axis.direction, axis.radius, ref, E)


def _coordinates(point: NDArray, direction: NDArray, radius: float, ref: CylinderAxis, E: NDArray) -> NDArray:
    """:func:`chart_coordinates` of the axis ``(point, direction (unit), radius)`` in the basis ``E`` of ``ref``."""
    a = direction if direction @ ref.direction >= 0 else -direction
    c = float(a @ ref.direction)
    if c < 1e-6:
        raise ValueError("the axes are perpendicular: their chart coordinates are undefined")
    t = float((ref.point - point) @ ref.direction) / c
    q = point + t * a - ref.point
    return np.array([a @ E[0] / c, a @ E[1] / c, q @ E[0], q @ E[1], radius - ref.radius])


def _transfer(est: AxisEstimate, ref: CylinderAxis, E: NDArray) -> tuple[NDArray, NDArray]:
    """The estimate's coordinates and covariance in the chart of ``ref`` (first-order, :func:`_chart_jacobian`;
    on bare arrays: this runs for every estimate of every fusion)."""
    ax = est.axis
    x0 = _coordinates(ax.point, ax.direction, ax.radius, ref, E)
    J = _chart_jacobian(ax, lambda p, a, r: _coordinates(p, a / np.linalg.norm(a), r, ref, E) - x0)
    return x0, J @ est.covariance @ J.T


def _chart_jacobian(axis: CylinderAxis, f, h: float = 1e-6) -> NDArray:
    """(5, 5) forward-difference Jacobian of ``f`` (point (3,), direction (3,), radius -> 5 chart coordinates,
    zero at ``axis``) with respect to ``axis``'s own chart coordinates; ``h`` in the chart's units (m, rad)."""
    E = chart_basis(axis.direction)
    J = np.empty((5, 5))
    for k in range(5):
        dz = np.zeros(5)
        dz[k] = h
        J[:, k] = f(*axis_chart(axis, dz, E)) / h
    return J


def _sigmas(C: NDArray) -> tuple[float, float, float]:
    return (
        math.sqrt(max(float(np.linalg.eigvalsh(C[:2, :2])[-1]), 0.0)),
        math.sqrt(max(float(np.linalg.eigvalsh(C[2:4, 2:4])[-1]), 0.0)),
        math.sqrt(max(float(C[4, 4]), 0.0)),
    )


def fuse_axes(estimates: Sequence[AxisEstimate], options: FusionOptions | None = None) -> FusedAxis:
    """Fuse cylinder estimates by their covariances (module docstring).

    The reference is the trusted estimate with the smallest covariance (by determinant), else the smallest
    overall. Estimates whose axis is perpendicular to the reference's conflict with it (distance inf); one
    more than ``options.max_angle_rad`` off the reference's axis with a larger direction sigma than the
    reference's is not averaged in (named in ``message``, not in ``conflicts``: it does not contradict the
    reference, it cannot refine it).

    Raises
    ------
    ValueError
        No estimates, or estimates in different frames.
    """
    opt = options or FusionOptions()
    ests = list(estimates)
    if not ests:
        raise ValueError("estimates is empty: nothing to fuse")
    frames = {e.axis.frame for e in ests}
    if len(frames) > 1:
        raise ValueError(f"estimates are in different frames {sorted(frames)}: express them in one frame")

    def size(e: AxisEstimate) -> float:
        return float(np.sum(np.log(np.maximum(np.linalg.eigvalsh(e.covariance), 1e-30))))

    pool = [e for e in ests if e.trusted] or ests
    ref_est = min(pool, key=size)
    ref = ref_est.axis
    E = chart_basis(ref.direction)
    used: list[tuple[str, NDArray, NDArray]] = []
    conflicts: dict[str, float] = {}
    vague: list[str] = []
    ref_sigma_angle = _sigmas(ref_est.covariance)[0]
    for e in ests:
        if e is ref_est:
            used.append((e.name, np.zeros(5), e.covariance))
            continue
        try:
            x, C = _transfer(e, ref, E)
        except ValueError:
            conflicts[e.name] = math.inf
            continue
        S = C + ref_est.covariance
        m2 = float(x @ np.linalg.solve(S, x))
        if not e.trusted:  # failed its own checks: reported when it also disagrees, never averaged in
            if m2 > opt.max_mahalanobis:
                conflicts[e.name] = m2
            continue
        if m2 > opt.max_mahalanobis:
            conflicts[e.name] = m2
            continue
        if e.axis.angle_to(ref) > opt.max_angle_rad and _sigmas(e.covariance)[0] > ref_sigma_angle:
            # Agreeing only by the vagueness of its direction: its position and radius hold along that direction,
            # not the reference's (silhouettes of another edge slid to the cloud's depth).
            vague.append(e.name)
            continue
        used.append((e.name, x, C))
    info = sum(np.linalg.inv(C) for _, _, C in used)
    cov = np.linalg.inv(info)
    x = cov @ sum(np.linalg.inv(C) @ xk for _, xk, C in used)
    p, a, r = axis_chart(ref, x, E)
    axis = CylinderAxis(p, a, r if r > 0 else ref.radius, ref.frame)
    # The fused covariance, expressed in the chart of the fused axis (it moved by x).
    _, cov_f = _transfer(AxisEstimate("fused", CylinderAxis(ref.point, ref.direction, ref.radius, ref.frame), cov),
                         axis, chart_basis(axis.direction))  # fmt: skip
    s_a, s_o, s_r = _sigmas(cov_f)
    precise = s_a * 2 <= opt.max_angle_rad and s_o * 2 <= opt.max_offset_m and s_r * 2 <= opt.max_radius_m
    reliable = bool(ref_est.trusted and precise)
    names = tuple(n for n, _, _ in used)
    msg = f"fused {'+'.join(names)} (2 sigma: {math.degrees(2 * s_a):.1f} deg, {200 * s_o:.1f} cm, {2e3 * s_r:.1f} mm)"
    if conflicts:
        msg += (
            "; left out, disagreeing with "
            + ref_est.name
            + ": "
            + ", ".join(f"{k} (Mahalanobis^2 {v:.0f})" for k, v in conflicts.items())
        )
    if vague:
        off = math.degrees(opt.max_angle_rad)
        msg += f"; left out, more than {off:.0f} deg off {ref_est.name}: " + ", ".join(vague)
    if not ref_est.trusted:
        msg += f"; {ref_est.name} failed its own checks"
    if not precise:
        msg += "; too uncertain for the Fig. 7 criteria"
    return FusedAxis(axis, cov_f, s_a, s_o, s_r, names, conflicts, reliable, msg, bool(ref_est.trusted))


def cloud_fit_covariance(
    points: ArrayLike,
    axis: CylinderAxis,
    inliers: ArrayLike,
    *,
    points_per_measurement: float = 1.0,
    min_sigma_m: float = 0.0,
    max_points: int = 2000,
) -> NDArray[np.float64] | None:
    """Chart covariance (5, 5) of a cylinder fitted to ``points[inliers]`` (N, 3) m.

    Radial residuals ``rho_i = |a x (x_i - p)| - r``; information ``J^T J / sigma^2`` with ``sigma`` their robust
    spread (1.4826 MAD, at least ``min_sigma_m``), divided by ``points_per_measurement`` (neighbouring stereo
    depths share one matching block: not independent). More than ``max_points`` inliers: computed on an even
    subsample and scaled by the count (time). None with fewer than 10 inliers or a singular information (an
    arc too short to fix the radius).
    """
    P = np.asarray(points, dtype=np.float64)[np.asarray(inliers)]
    if len(P) < 10:
        return None
    n_all = len(P)
    if n_all > max_points:  # the information is a sum over points: an even subsample, scaled, estimates it
        P = P[np.linspace(0, n_all - 1, max_points).astype(np.int64)]
    E = chart_basis(axis.direction)

    def rho(x: NDArray) -> NDArray:
        p, a, r = axis_chart(axis, x, E)
        return np.linalg.norm(np.cross(a, P - p), axis=1) - r

    r0 = rho(np.zeros(5))
    J = np.empty((len(P), 5))
    for k in range(5):
        dz = np.zeros(5)
        dz[k] = 1e-6
        J[:, k] = (rho(dz) - r0) / 1e-6
    med = float(np.median(r0))
    sigma = max(1.4826 * float(np.median(np.abs(r0 - med))), min_sigma_m, 1e-6)
    H = J.T @ J / sigma**2 * (n_all / len(P))
    sv = np.linalg.svd(H, compute_uv=False)
    if sv[-1] <= 0 or sv[0] / sv[-1] > 1e14:
        return None
    C = np.linalg.inv(H) * max(points_per_measurement, 1.0)
    # The residuals' median is the fit's radius bias seen from its own inliers: add it as a radius variance.
    C[4, 4] += med**2
    return 0.5 * (C + C.T)


def transform_estimate(est: AxisEstimate, T_new_old: ArrayLike, new_frame: str) -> AxisEstimate:
    """The estimate in another frame: its axis by :meth:`CylinderAxis.transformed`, its covariance carried into
    the chart of the new axis (the chart basis is built per frame, so a rotation mixes its coordinates)."""
    new_axis = est.axis.transformed(T_new_old, new_frame)
    T = np.asarray(T_new_old, dtype=np.float64)  # checked by transformed
    R, t = T[:3, :3], T[:3, 3]
    En = chart_basis(new_axis.direction)

    def moved(p, a, r):  # CylinderAxis(p, a, r).transformed(T) on bare arrays: its checks cost more than this
        pn, an = transform_axis(R, t, p, a / float(np.linalg.norm(a)))
        return _coordinates(pn, an / float(np.linalg.norm(an)), float(r), new_axis, En)

    J = _chart_jacobian(est.axis, moved)
    return AxisEstimate(est.name, new_axis, J @ est.covariance @ J.T, est.trusted)


def cloud_depth(
    estimate: AxisEstimate,
    points: ArrayLike,
    *,
    points_per_measurement: float = 1.0,
    depth_bias_m: float = 0.0,
    search_m: float = 0.1,
    step_m: float = 0.004,
    inlier_m: float = 0.01,
    min_inliers: int = 50,
    max_points: int = 2000,
    radius_prior: tuple[float, float] | None = None,
) -> tuple[AxisEstimate, float] | None:
    """The estimate's depth measured on the stereo cloud: its axis slid along the line of sight to the surface.

    With ``a`` the axis direction, ``p`` its point and ``v`` the unit vector perpendicular to ``a`` from the
    frame's origin (the camera centre) towards the axis, the slide ``t`` makes the points ``x_i`` lie at the
    estimate's radius ``r``: residuals ``rho_i(t) = |a x (x_i - p) - t (a x v)| - r``. ``t`` is found on a grid of
    ``step_m`` over ``+-search_m`` by the count of points within ``inlier_m`` (the cloud holds seabed and
    mismatched points), then by Gauss-Newton on those within ``inlier_m``. Its variance: the residuals' robust
    spread (1.4826 MAD) over their information, times ``points_per_measurement`` (neighbouring depths share a
    matching block), plus ``depth_bias_m^2`` (the matched surface's systematic depth error). The measurement
    ``t`` of the shift ``h x = t`` (``h`` the chart's shift along ``v``) updates the estimate's chart coordinates
    by their covariance ``C``: ``x = C h^T t / s``, ``C' = C - C h^T h C / s`` with ``s = h C h^T + var_t``.
    ``radius_prior`` ``(r0 m, sigma m)``: a known radius joins the update as a second measurement (the depth
    and the radius of silhouettes are correlated through the apparent width: a deeper axis widens the radius
    that fits the contours, which the known radius holds).

    Parameters
    ----------
    estimate : AxisEstimate
        In a camera frame (origin at the camera centre), e.g. silhouette stereo in the stereo frame.
    points : (N, 3) float64
        The cloud in the same frame, m.

    ``search_m`` (m): the silhouettes' depth errors on the cell under water reach 5 cm (0.1: twice that, set);
    ``step_m`` (m): under half ``inlier_m``, so the grid cannot step over the surface (set); ``inlier_m``
    (m): the cloud-fit threshold of the cell (tuned on: stereo-air); ``max_points``: an even subsample, the
    slide is one number (time).

    Returns
    -------
    (AxisEstimate, float) or None
        The updated estimate (name ``estimate.name + "+depth"``, trusted as ``estimate``) and the squared
        Mahalanobis distance ``t^2 / s`` of the measured slide (large: the cloud and the estimate disagree on
        the depth); None with fewer than ``min_inliers`` points at the best slide.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    ax = estimate.axis
    a, p, r = ax.direction, ax.point, float(ax.radius)
    q = p - (p @ a) * a
    if len(P) < min_inliers or float(np.linalg.norm(q)) <= r:
        return None
    v = q / np.linalg.norm(q)
    w = np.cross(a, v)
    if len(P) > max_points:  # an even subsample: the slide is one number
        P = P[np.linspace(0, len(P) - 1, max_points).astype(np.int64)]
    u = np.cross(a, P - p)
    uw, uu = u @ w, np.einsum("ij,ij->i", u, u)

    def dist(t: NDArray | float) -> NDArray:
        return np.sqrt(np.maximum(uu - 2.0 * np.multiply.outer(t, uw) + np.square(t)[..., None], 0.0))

    grid = np.arange(-search_m, search_m + 0.5 * step_m, step_m)
    counts = np.count_nonzero(np.abs(dist(grid) - r) < inlier_m, axis=1)
    k = int(np.argmax(counts))
    if counts[k] < min_inliers:
        return None
    t = float(grid[k])
    for _ in range(8):
        d = dist(t)
        rho = d - r
        keep = np.abs(rho) < inlier_m
        if np.count_nonzero(keep) < min_inliers:
            return None
        g = (t - uw[keep]) / np.maximum(d[keep], 1e-9)  # d rho / d t
        dt = -float(g @ rho[keep]) / max(float(g @ g), 1e-12)
        t += dt
        if abs(dt) < 1e-6:
            break
    rho = dist(t) - r
    keep = np.abs(rho) < inlier_m
    g = (t - uw[keep]) / np.maximum(dist(t)[keep], 1e-9)
    med = float(np.median(rho[keep]))
    sigma = max(1.4826 * float(np.median(np.abs(rho[keep] - med))), 1e-4)
    var_t = sigma**2 / max(float(g @ g), 1e-12) * max(points_per_measurement, 1.0) + depth_bias_m**2
    E = chart_basis(a)
    Hm = np.array([[0.0, 0.0, v @ E[0], v @ E[1], 0.0]])
    z, Rm = np.array([t]), np.array([var_t])
    if radius_prior is not None:
        Hm = np.vstack([Hm, [0.0, 0.0, 0.0, 0.0, 1.0]])
        z, Rm = np.array([t, float(radius_prior[0]) - r]), np.array([var_t, float(radius_prior[1]) ** 2])
    C = estimate.covariance
    S = Hm @ C @ Hm.T + np.diag(Rm)
    G = C @ Hm.T @ np.linalg.inv(S)  # the gain
    x = G @ z
    C_new = C - G @ Hm @ C
    s = float(S[0, 0])
    pn, an, rn = axis_chart(ax, x, E)
    moved = CylinderAxis(pn, an, rn, ax.frame)
    # The covariance in the chart of the moved axis (it moved by x).
    _, C_moved = _transfer(AxisEstimate("m", CylinderAxis(ax.point, ax.direction, ax.radius, ax.frame), C_new),
                           moved, chart_basis(moved.direction))  # fmt: skip
    return AxisEstimate(estimate.name + "+depth", moved, C_moved, estimate.trusted), t * t / s


def refuted_depth(
    estimate: AxisEstimate, slid: AxisEstimate, cloud: AxisEstimate | None, options: FusionOptions | None = None
) -> AxisEstimate:
    """The estimate to keep when the cloud's depth refutes ``estimate`` (:func:`cloud_depth` gave ``slid`` with a
    slide beyond its limit): ``slid`` when the cloud's own cylinder fit ``cloud`` agrees with it (squared
    Mahalanobis distance within ``options.max_mahalanobis``, as :func:`fuse_axes` tests agreement) and is
    precise enough to have disagreed (2 sigma of its direction and of its position across the axis within
    ``options.max_angle_rad`` and ``max_offset_m``; its radius is the known radius's to fix), else ``estimate``
    as it was; untrusted either way (an estimate the cloud refutes has not passed its checks).

    Two measurements of the cloud that tell the same cylinder -- its matched surface at the slide, and the
    cylinder fitted to its points -- say the silhouettes' depth is wrong (contours on another edge of the same
    pipe, a cast shadow's, give the direction but a wrong width); without the fit's word, or against it, the
    cloud's surface may be the seabed or mismatched blocks (turbid water), and the silhouettes keep their depth.
    Frames: ``slid`` and ``cloud`` in one frame (``ValueError`` otherwise, as :func:`fuse_axes`).
    """
    opt = options or FusionOptions()
    keep = replace(estimate, trusted=False)
    if cloud is None:
        return keep
    if cloud.axis.frame != slid.axis.frame:
        raise ValueError(f"cloud is in frame {cloud.axis.frame!r}, slid in {slid.axis.frame!r}: use one frame")
    s_a, s_o, _ = _sigmas(cloud.covariance)
    if 2 * s_a > opt.max_angle_rad or 2 * s_o > opt.max_offset_m:  # a fit this vague agrees with anything
        return keep
    E = chart_basis(cloud.axis.direction)
    try:
        x, C = _transfer(slid, cloud.axis, E)
    except ValueError:  # perpendicular axes: no agreement
        return keep
    m2 = float(x @ np.linalg.solve(C + cloud.covariance, x))
    return replace(slid, trusted=False) if m2 <= opt.max_mahalanobis else keep
