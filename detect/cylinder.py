"""Cylinder model, point-to-cylinder distances and three estimators: RANSAC, PSO and DE.

Implements the cylinder fitting of Oleari et al., "object detection and pose estimation for
underwater manipulation" (MARIS), Sec. "Stereo pose estimation", Eqs. (3)-(5), with these
deliberate differences from the paper:

* Eq. (3) as printed has a typo; the point-to-axis distance is
  ``||c_d x (c_p - p_i)|| / ||c_d|| - r`` and we use its absolute value as the distance ``d_E``.
* Eq. (4): the angle between the point normal and the cylinder's radial direction is folded to
  ``[0, pi/2]`` (normals from a point cloud have no reliable sign).
* Eq. (5) weights: the paper writes ``d = w d_E + (1 - w) d_N``. Our ``normal_weight`` is the weight of
  the *angular* term, ``d = (1 - normal_weight) d_E + normal_weight d_N``, i.e. PCL's
  ``setNormalDistanceWeight`` and the paper's ``w = 1 - normal_weight``. Units mix metres and radians,
  exactly as in PCL's ``SampleConsensusModelCylinder`` (whose inlier test we reproduce:
  ``|w d_N + (1 - w) d_E| < threshold``).

The model has 7 parameters: a point on the axis ``c_p`` (3,), the axis direction ``c_d`` (3,) and the
radius ``r``. The optimizers (PSO, DE, the least-squares refinement) use a well-conditioned 5-parameter
chart instead: the axis by two angles ``(theta, phi)`` in a reference frame whose equator holds the
expected axis (no pole near the answer), the axis point by its two coordinates ``(s, t)`` on the plane
through the cloud centroid orthogonal to the axis, and ``r``.

Points and normals are ``(N, 3)`` float64 in one frame (metres), e.g. ``P_stereo``; see the README's
"Conventions" section.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import differential_evolution

__all__ = [
    "CylinderFit",
    "DEOptions",
    "PSOOptions",
    "RansacOptions",
    "cylinder_distances",
    "cylinder_pose",
    "euclidean_distance",
    "fit_cylinder",
    "inlier_mask",
    "normal_angle",
]

METHODS = ("ransac", "pso", "de")


@dataclass(frozen=True)
class RansacOptions:
    """Tunables of the 2-point RANSAC (see :func:`fit_cylinder`)."""

    max_iterations: int = 10000  # hypotheses at most (the PCL tutorial's setMaxIterations)
    batch_size: int = 128  # hypotheses drawn and scored together (one vectorized pass)
    probability: float = 0.999  # adaptive termination: P(at least one all-inlier sample)
    score_subsample: int = 1024  # points used to score the candidate batches
    top_k: int = 4  # best subsample candidates re-scored on the full cloud
    min_normal_angle_deg: float = 5.0  # pairs with near-parallel normals give no axis
    knn_for_normals: int = 20  # used only when no normals are given


@dataclass(frozen=True)
class PSOOptions:
    """Global-best particle swarm (Kennedy & Eberhart 1995) with constriction-like constants."""

    n_particles: int = 96  # 64 -> 96: stereo-air success 93 -> 98 % (90 targets)
    topology: str = "ring"  # "ring" (local best) or "global"
    max_generations: int = 150
    inertia: tuple[float, float] = (0.9, 0.4)  # linearly decreasing: explore first, then converge
    c_personal: float = 1.49
    c_global: float = 1.49
    max_velocity_fraction: float = 0.2  # of each parameter's range, per generation
    patience: int = 25  # generations without improvement of the best before stopping (last stage)
    subsample: int = 1024  # points used in the objective
    init_fraction: float = 0.25  # of particles seeded around ``init`` when one is given
    # Graduated objective: truncation at scale * threshold, the scales in turn (generations split evenly).
    # A wide first stage gives the swarm a basin to find; the last (1.0) is the true criterion.
    search_scales: tuple[float, ...] = (4.0, 2.0, 1.0)
    # Per stage, weight of the normal guide mean(min((n . c_d)^2 / sin^2(15 deg), 1)): a cylinder's normals are
    # orthogonal to its axis whatever its position and radius, so this steers the direction early; the last
    # stage (0) is the pure Eq. (5) objective.
    normal_guide: tuple[float, ...] = (1.0, 0.3, 0.0)


@dataclass(frozen=True)
class DEOptions:
    """``scipy.optimize.differential_evolution`` settings (population = popsize * 5 members)."""

    popsize: int = 20  # 15 -> 20: stereo-air success 94 -> 97 % (90 targets)
    max_generations: int = 150
    tol: float = 1e-4
    mutation: tuple[float, float] = (0.5, 1.0)
    recombination: float = 0.7
    subsample: int = 1024
    search_scales: tuple[float, ...] = (4.0, 2.0, 1.0)  # as PSOOptions.search_scales, one DE run per scale
    normal_guide: tuple[float, ...] = (1.0, 0.3, 0.0)  # as PSOOptions.normal_guide


@dataclass(frozen=True)
class CylinderFit:
    """A fitted cylinder in the frame of the input points.

    ``axis_point`` is the point of the axis nearest the inliers' centroid (m); ``axis_dir`` is unit, its sign
    chosen so that its largest-magnitude component is positive; ``inliers`` are indices into the input
    points; ``fitness`` is ``len(inliers) / n_points`` with ``n_points`` the finite input points;
    ``extent`` is the (min, max) inlier coordinate along the axis from ``axis_point`` (m). ``reliable`` is
    False when the fit should not be used, and ``message`` says why.
    """

    axis_point: NDArray[np.float64]
    axis_dir: NDArray[np.float64]
    radius: float
    inliers: NDArray[np.int64]
    fitness: float
    iterations: int
    seconds: float
    method: str
    reliable: bool
    message: str
    n_points: int
    distance_threshold: float
    normal_weight: float
    extent: tuple[float, float] = (0.0, 0.0)
    evaluations: int = 0
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.size)


# --------------------------------------------------------------------------------------------------
# Distances, Eqs. (3)-(5)
# --------------------------------------------------------------------------------------------------


def _check_model(axis_point: ArrayLike, axis_dir: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    c_p = np.asarray(axis_point, dtype=np.float64).reshape(-1)
    c_d = np.asarray(axis_dir, dtype=np.float64).reshape(-1)
    if c_p.shape != (3,) or c_d.shape != (3,):
        raise ValueError(f"axis_point and axis_dir must have shape (3,), got {c_p.shape} and {c_d.shape}")
    n = np.linalg.norm(c_d)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError("axis_dir must be a finite non-zero vector")
    return c_p, c_d / n


def _parts64(P: NDArray, Nrm: NDArray | None, c_p: NDArray, c_d: NDArray, rows: NDArray | None = None):
    """float64 distance to the axis (N,) and, for ``rows`` (default all), Eq. (4) angles; c_d unit."""
    v = P - c_p
    proj = v @ c_d
    dist = np.sqrt(np.maximum(np.einsum("ij,ij->i", v, v) - proj * proj, 0.0))
    if Nrm is None:
        return dist, None
    if rows is None:
        rows = slice(None)
    n_v = np.einsum("ij,ij->i", Nrm[rows], v[rows])
    n_d = Nrm[rows] @ c_d
    nn = np.sqrt(np.einsum("ij,ij->i", Nrm[rows], Nrm[rows]))
    cos = np.abs(n_v - proj[rows] * n_d) / np.maximum(dist[rows] * nn, 1e-300)  # |n . r_perp| / (|r_perp| |n|)
    return dist, np.arccos(np.minimum(cos, 1.0))  # Eq. (4), folded to [0, pi/2] by the abs


def euclidean_distance(
    points: ArrayLike, axis_point: ArrayLike, axis_dir: ArrayLike, radius: float
) -> NDArray[np.float64]:
    """Eq. (3) (typo corrected): ``d_E = | ||c_d x (c_p - p_i)|| / ||c_d|| - r |`` for points (N, 3) -> (N,) m."""
    P = np.asarray(points, dtype=np.float64)
    c_p, c_d = _check_model(axis_point, axis_dir)
    dist, _ = _parts64(P, None, c_p, c_d)
    return np.abs(dist - radius)  # Eq. (3)


def normal_angle(points: ArrayLike, normals: ArrayLike, axis_point: ArrayLike, axis_dir: ArrayLike) -> NDArray:
    """Eq. (4): angle (rad, folded to [0, pi/2]) between each normal and the radial direction at its point."""
    P = np.asarray(points, dtype=np.float64)
    Nrm = np.asarray(normals, dtype=np.float64)
    c_p, c_d = _check_model(axis_point, axis_dir)
    return _parts64(P, Nrm, c_p, c_d)[1]


def cylinder_distances(
    points: ArrayLike,
    normals: ArrayLike | None,
    axis_point: ArrayLike,
    axis_dir: ArrayLike,
    radius: float,
    normal_weight: float = 0.1,
) -> NDArray[np.float64]:
    """Eq. (5): ``d = (1 - normal_weight) d_E + normal_weight d_N`` (PCL's criterion); ``d_E`` alone without normals.

    ``normal_weight`` = PCL's ``normal_distance_weight`` = ``1 - w`` of the paper's Eq. (5).
    """
    P = np.asarray(points, dtype=np.float64)
    c_p, c_d = _check_model(axis_point, axis_dir)
    Nrm = None if normals is None else np.asarray(normals, dtype=np.float64)
    dist, ang = _parts64(P, Nrm, c_p, c_d)
    d_E = np.abs(dist - radius)  # Eq. (3)
    if ang is None:
        return d_E
    return np.abs((1.0 - normal_weight) * d_E + normal_weight * ang)  # Eq. (5)


def _inliers64(P: NDArray, Nrm: NDArray | None, c_p, c_d, r: float, w: float, thr: float) -> NDArray[np.int64]:
    """Indices with Eq. (5) d < thr; angles only where the Euclidean part alone passes (PCL's early exit).
    Same arithmetic as :func:`cylinder_distances`, so both select identical sets."""
    c_d = c_d / np.linalg.norm(c_d)
    dist, _ = _parts64(P, None, c_p, c_d)
    d_E = np.abs(dist - r)
    cand = np.flatnonzero((1.0 - w) * d_E < thr)
    if Nrm is None:
        return cand[d_E[cand] < thr]
    _, ang = _parts64(P, Nrm, c_p, c_d, rows=cand)
    return cand[np.abs((1.0 - w) * d_E[cand] + w * ang) < thr]


def inlier_mask(
    points: ArrayLike,
    normals: ArrayLike | None,
    axis_point: ArrayLike,
    axis_dir: ArrayLike,
    radius: float,
    distance_threshold: float,
    normal_weight: float = 0.1,
) -> NDArray[np.bool_]:
    """Points whose Eq. (5) distance is below ``distance_threshold`` (PCL's ``selectWithinDistance``)."""
    d = cylinder_distances(points, normals, axis_point, axis_dir, radius, normal_weight)
    return d < distance_threshold


def _dot3(Xt: NDArray, Y: NDArray) -> NDArray:
    """(3, M) x (B, 3) -> (B, M) dot products by broadcasting along contiguous rows of length M. With an inner size
    of 3, BLAS matmul (and its threads on a shared machine) costs more than it saves (11 ms vs 4 ms, 24k x 24)."""
    return Y[:, 0:1] * Xt[0] + Y[:, 1:2] * Xt[1] + Y[:, 2:3] * Xt[2]


def _batch_parts(
    Pt: NDArray, PP: NDArray, Nt: NDArray | None, NP: NDArray | None, a: NDArray, d: NDArray
) -> tuple[NDArray, NDArray | None]:
    """Distances to B axes and Eq. (4) angles: Pt (3, M) centred points, a/d (B, 3) axis points / unit dirs
    -> dist (B, M), angle (B, M) or None. PP = |p|^2 and NP = n.p per point, so no (B, M, 3) array is formed.
    Computed in the dtype of ``Pt`` (float32 for scoring: on centred clouds of < 1 m the error is < 1e-7 m)."""
    dt = Pt.dtype
    a, d = a.astype(dt), d.astype(dt)
    proj = _dot3(Pt, d) - np.sum(a * d, axis=1)[:, None]
    v2 = PP - 2 * _dot3(Pt, a) + np.sum(a * a, axis=1)[:, None]
    dist = np.sqrt(np.maximum(v2 - proj * proj, 0))
    if Nt is None:
        return dist, None
    n_perp = (NP - _dot3(Nt, a)) - proj * _dot3(Nt, d)  # n . r_perp
    cos = np.minimum(np.abs(n_perp) / np.maximum(dist, dt.type(1e-12)), 1)
    return dist, np.arccos(cos)  # Eq. (4), folded by the abs


def _batch_distances(
    Pt: NDArray, PP: NDArray, Nt: NDArray | None, NP: NDArray | None, a: NDArray, d: NDArray, r: NDArray, w: float
) -> NDArray:
    """Eq. (5) for B models at once -> (B, M); see :func:`_batch_parts` for the inputs, r (B,) radii."""
    dist, ang = _batch_parts(Pt, PP, Nt, NP, a, d)
    d_E = np.abs(dist - r.astype(dist.dtype)[:, None])  # Eq. (3)
    if ang is None:
        return d_E
    return (1 - w) * d_E + dist.dtype.type(w) * ang  # Eq. (5)


# --------------------------------------------------------------------------------------------------
# The 5-parameter chart used by PSO, DE and the refinement
# --------------------------------------------------------------------------------------------------


def _frame_with_first(axis: NDArray) -> NDArray:
    """Orthonormal (3, 3) frame, columns (e1, e2, e3), with e1 = axis: the pole e3 is orthogonal to it."""
    e1 = axis / np.linalg.norm(axis)
    helper = np.eye(3)[int(np.argmin(np.abs(e1)))]
    e2 = np.cross(e1, helper)
    e2 /= np.linalg.norm(e2)
    return np.column_stack([e1, e2, np.cross(e1, e2)])


@dataclass(frozen=True)
class _Chart:
    """(theta, phi, s, t, rho) <-> (axis_point, axis_dir, r); theta=pi/2, phi=0 is the reference axis R0[:, 0].

    ``rho = log r`` when ``log_radius`` (global search: small and large radii get equal search volume), else r.
    """

    R0: NDArray
    centre: NDArray
    log_radius: bool = False

    def to_model(self, X: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        th, ph, s, t, rho = X.T
        st, ct, sp, cp = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
        d = np.column_stack([st * cp, st * sp, ct]) @ self.R0.T
        e_th = np.column_stack([ct * cp, ct * sp, -st]) @ self.R0.T
        e_ph = np.column_stack([-sp, cp, np.zeros_like(sp)]) @ self.R0.T
        a = self.centre + s[:, None] * e_th + t[:, None] * e_ph
        return a, d, (np.exp(rho) if self.log_radius else rho)

    def from_model(self, a: NDArray, d: NDArray, r: float) -> NDArray:
        dl = self.R0.T @ (d / np.linalg.norm(d))
        if dl[0] < 0:
            dl = -dl
        th = math.acos(float(np.clip(dl[2], -1.0, 1.0)))
        ph = math.atan2(dl[1], dl[0])
        st, ct, sp, cp = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
        e_th = self.R0 @ np.array([ct * cp, ct * sp, -st])
        e_ph = self.R0 @ np.array([-sp, cp, 0.0])
        rho = math.log(max(r, 1e-9)) if self.log_radius else r
        return np.array([th, ph, float((a - self.centre) @ e_th), float((a - self.centre) @ e_ph), rho])


# --------------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------------


def _prepare(points: ArrayLike, normals: ArrayLike | None) -> tuple[NDArray, NDArray | None, NDArray]:
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(
            f"points must have shape (N, 3), got {P.shape}; reshape an organized cloud with .reshape(-1, 3)"
        )
    valid = np.all(np.isfinite(P), axis=1)
    Nrm = None
    if normals is not None:
        Nrm = np.asarray(normals, dtype=np.float64)
        if Nrm.shape != P.shape:
            raise ValueError(f"normals must have the shape of points {P.shape}, got {Nrm.shape}")
        nn = np.linalg.norm(Nrm, axis=1)
        valid &= np.isfinite(nn) & (nn > 1e-9)
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        raise ValueError("the cloud has no finite points (all NaN/inf): nothing to fit")
    if idx.size < 2 or (Nrm is None and idx.size < 5):
        need = 2 if Nrm is not None else 5
        raise ValueError(f"need at least {need} finite points for a cylinder, got {idx.size}")
    P = P[idx]
    if Nrm is not None:
        Nrm = Nrm[idx] / np.linalg.norm(Nrm[idx], axis=1, keepdims=True)
    return P, Nrm, idx


def _radius_bounds(radius_range: tuple[float, float] | None, P: NDArray) -> tuple[float, float]:
    if radius_range is None:
        # A cylinder wider than the cloud is not observable from it: bound r by half the cloud's size.
        span = float(np.linalg.norm(np.percentile(P, 99, axis=0) - np.percentile(P, 1, axis=0)))
        return 0.0, max(span / 2.0, 1e-6)
    lo, hi = (float(v) for v in radius_range)
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo < 0 or hi <= lo:
        raise ValueError(f"radius_range must be (min, max) with 0 <= min < max (metres), got {radius_range}")
    return lo, hi


# --------------------------------------------------------------------------------------------------
# Estimators
# --------------------------------------------------------------------------------------------------


def _count_full(Pt, PP, Nt, NP, a, d, r, w, thr) -> NDArray:
    """Inlier counts of B models on all points (3, M), in chunks to bound memory."""
    counts = np.zeros(len(r), dtype=np.int64)
    for s in range(0, Pt.shape[1], 16384):
        sl = slice(s, s + 16384)
        dists = _batch_distances(
            Pt[:, sl], PP[sl], None if Nt is None else Nt[:, sl], None if NP is None else NP[sl], a, d, r, w
        )
        counts += np.count_nonzero(dists < thr, axis=1)
    return counts


def _ransac(P, Pt, Nsample, Nt, PP, NP, thr, w, r_lo, r_hi, rng, opt: RansacOptions):
    """2-point RANSAC: hypotheses from (point, normal) pairs of P (M, 3) with ``Nsample``; scoring on the float32
    transposed cloud ``Pt`` (3, M) with normals ``Nt`` (None: d_E only)."""
    n = len(P)
    m = min(opt.score_subsample, n)
    sub = np.sort(rng.choice(n, m, replace=False)) if m < n else np.arange(n)
    Ps, PPs = np.ascontiguousarray(Pt[:, sub]), PP[sub]
    Ns = None if Nt is None else np.ascontiguousarray(Nt[:, sub])
    NPs = None if NP is None else NP[sub]
    sin_min = math.sin(math.radians(opt.min_normal_angle_deg))
    cand_x: list[NDArray] = []
    cand_score: list[NDArray] = []
    needed = opt.max_iterations
    it = 0
    best_sub = 0
    while it < min(needed, opt.max_iterations):
        B = min(opt.batch_size, opt.max_iterations - it)
        it += B
        i = rng.integers(0, n, B)
        j = rng.integers(0, n, B)
        p1, p2, n1, n2 = P[i], P[j], Nsample[i], Nsample[j]
        axis = np.cross(n1, n2)  # both normal lines cross the axis at right angles
        sn = np.linalg.norm(axis, axis=1)
        ok = sn > sin_min
        axis = axis[ok] / sn[ok, None]
        p1, p2, n1, n2 = p1[ok], p2[ok], n1[ok], n2[ok]
        # Closest points of the normal lines p1 + u n1 and p2 + v n2 (their common perpendicular is the axis).
        w0 = p1 - p2
        b = np.sum(n1 * n2, axis=1)
        dd, e = np.sum(n1 * w0, axis=1), np.sum(n2 * w0, axis=1)
        den = np.maximum(1.0 - b * b, 1e-12)
        u = (b * e - dd) / den
        v = (e - b * dd) / den
        c = 0.5 * ((p1 + u[:, None] * n1) + (p2 + v[:, None] * n2))
        r1 = np.linalg.norm(np.cross(axis, p1 - c), axis=1)
        r2 = np.linalg.norm(np.cross(axis, p2 - c), axis=1)
        r = 0.5 * (r1 + r2)
        ok = (r >= r_lo) & (r <= r_hi) & (np.abs(r1 - r2) < thr / max(1.0 - w, 1e-6))
        if not np.any(ok):
            continue
        a, d, r = c[ok], axis[ok], r[ok]
        scores = np.count_nonzero(_batch_distances(Ps, PPs, Ns, NPs, a, d, r, w) < thr, axis=1)
        k = min(opt.top_k, len(scores))
        top = np.argpartition(-scores, k - 1)[:k]
        cand_x.append(np.column_stack([a[top], d[top], r[top]]))
        cand_score.append(scores[top])
        best_sub = max(best_sub, int(scores.max()))
        eps = best_sub / m
        if eps >= 1.0:
            needed = it
        elif eps > 0:
            needed = int(math.ceil(math.log(1 - opt.probability) / math.log(1 - eps * eps)))  # adaptive
    if not cand_x:
        return None, it, 0
    X = np.concatenate(cand_x)
    S = np.concatenate(cand_score)
    top = np.argsort(-S)[: opt.top_k]
    X = X[top]
    full = _count_full(Pt, PP, Nt, NP, X[:, :3], X[:, 3:6], X[:, 6], w, thr)
    bi = int(np.argmax(full))
    return (X[bi, :3], X[bi, 3:6], float(X[bi, 6])), it, it * m + len(top) * n


def _msac_cost(P, PP, Nrm, NP, a, d, r, w, thr, coarse: float | None = None) -> NDArray:
    """Truncated quadratic (MSAC) cost of B models, mean over points, in [0, 1]; smooth enough for PSO/DE.

    With ``coarse`` (m), 1 % of a second truncated quadratic at that wide scale is added: far from any cylinder
    every MSAC cost is exactly 1 (flat, and DE would declare convergence at once); the wide term still ranks them.
    """
    dists = _batch_distances(P, PP, Nrm, NP, a, d, r, w)
    cost = np.mean(np.minimum(dists / thr, 1.0) ** 2, axis=1)
    if coarse is not None:
        cost = cost + 0.01 * np.mean(np.minimum(dists / coarse, 1.0) ** 2, axis=1)
    return cost


def _bounds(P: NDArray, r_lo: float, r_hi: float) -> NDArray:
    reach = float(np.max(np.linalg.norm(P, axis=1)))  # P is centred: the axis crosses the cloud's ball
    # log r: a radius below a millimetre is not a graspable cylinder (and log 0 is undefined).
    rho = [math.log(max(r_lo, 1e-3, r_hi * 1e-3)), math.log(r_hi)]
    return np.array([[0.0, math.pi], [-math.pi / 2, math.pi / 2], [-reach, reach], [-reach, reach], rho])


def _pso(cost, bounds, x0, rng, opt: PSOOptions):
    lo, hi = bounds[:, 0], bounds[:, 1]
    span = hi - lo
    k = opt.n_particles
    X = lo + rng.random((k, 5)) * span
    if x0 is not None:
        n0 = max(1, int(opt.init_fraction * k))
        X[:n0] = np.clip(x0 + rng.normal(0.0, 0.02, (n0, 5)) * span, lo, hi)
        X[0] = x0
    vmax = opt.max_velocity_fraction * span
    V = rng.uniform(-1, 1, (k, 5)) * vmax
    scales = opt.search_scales
    per_stage = max(1, opt.max_generations // len(scales))
    pbest = X.copy()
    gen = evals = 0
    for stage, (scale, guide) in enumerate(zip(scales, opt.normal_guide, strict=True)):
        if stage > 0:
            # New stage: the swarm has contracted on the last objective. Re-launch it (fresh velocities, half the
            # particles re-scattered in position and radius, keeping their direction) so it can explore again.
            V = rng.uniform(-1, 1, (k, 5)) * vmax
            half = rng.random(k) < 0.5
            X[half, 2:] = lo[2:] + rng.random((int(half.sum()), 3)) * span[2:]
        # The objective changed: re-score the personal bests (and the swarm) under it.
        f = cost(X, scale, guide)
        pf = cost(pbest, scale, guide)
        evals += 2 * k
        better = f < pf
        pbest[better], pf[better] = X[better], f[better]
        g = int(np.argmin(pf))
        gbest, gf = pbest[g].copy(), float(pf[g])
        stall = 0
        for i in range(per_stage):
            gen += 1
            frac = (i + 1) / per_stage
            inertia = opt.inertia[0] + (opt.inertia[1] - opt.inertia[0]) * frac
            r1, r2 = rng.random((k, 5)), rng.random((k, 5))
            if opt.topology == "ring":
                # lbest PSO: each particle follows the best of itself and its ring neighbours, which keeps
                # several basins alive far longer than one global best (Kennedy & Mendes 2002).
                nb = np.stack([np.roll(pf, 1), pf, np.roll(pf, -1)])
                pick = (np.argmin(nb, axis=0) - 1 + np.arange(k)) % k
                guide_x = pbest[pick]
            else:
                guide_x = gbest
            V = inertia * V + opt.c_personal * r1 * (pbest - X) + opt.c_global * r2 * (guide_x - X)
            V = np.clip(V, -vmax, vmax)
            X = np.clip(X + V, lo, hi)
            f = cost(X, scale, guide)
            evals += k
            better = f < pf
            pbest[better], pf[better] = X[better], f[better]
            g = int(np.argmin(pf))
            if pf[g] < gf - 1e-4 * gf:
                gbest, gf, stall = pbest[g].copy(), float(pf[g]), 0
            else:
                stall += 1
                if stall >= opt.patience and stage == len(scales) - 1:
                    break
    return gbest, gen, evals


def _de(cost, bounds, x0, rng, opt: DEOptions):
    init: str | NDArray = "latinhypercube"
    nit = nfev = 0
    per_stage = max(1, opt.max_generations // len(opt.search_scales))
    x = x0
    for scale, guide in zip(opt.search_scales, opt.normal_guide, strict=True):
        res = differential_evolution(
            lambda Xt, s=scale, g=guide: cost(np.atleast_2d(Xt.T), s, g),
            bounds=[tuple(b) for b in bounds],
            popsize=opt.popsize,
            maxiter=per_stage,
            tol=opt.tol,
            mutation=opt.mutation,
            recombination=opt.recombination,
            rng=rng,
            x0=x if isinstance(init, str) else None,
            polish=False,  # the objective is piecewise; our least-squares refinement polishes instead
            vectorized=True,
            updating="deferred",
            init=init,
        )
        init, x = res.population, res.x  # the next, sharper stage starts from this population
        nit, nfev = nit + int(res.nit), nfev + int(res.nfev)
    return x, nit, nfev


def _refine(P, model, inl, rng, max_points: int = 1000):
    """Least-squares refinement on the inliers of the signed Eq. (3) residuals ``dist_i - r`` (what PCL's
    ``optimizeModelCoefficients`` minimizes), in the 5-parameter chart around the current axis.

    The angular term is left out on purpose: smoothed normals (k = 50 on the mug) bias the axis by degrees,
    while the Euclidean residuals pin it; the count with normals can then be raised by :func:`_local_consensus`.
    """
    a0, d0, r0 = model
    if inl.size > max_points:
        inl = rng.choice(inl, max_points, replace=False)
    Q = P[inl]
    chart = _Chart(_frame_with_first(d0), np.zeros(3))
    x0 = chart.from_model(a0, d0, r0)

    # Levenberg-Marquardt with the 5 forward differences evaluated as one vectorized batch (scipy's
    # least_squares spends more in per-call overhead than in maths at this size).
    h = np.array([1e-6, 1e-6, 1e-7, 1e-7, 1e-7])
    steps = np.vstack([np.zeros(5), np.diag(h)])

    def residuals(X):  # (K, 5) -> (M, K)
        a, d, r = chart.to_model(X)
        v = Q[:, None, :] - a[None]
        proj = np.einsum("mkj,kj->mk", v, d)
        return np.sqrt(np.maximum(np.einsum("mkj,mkj->mk", v, v) - proj * proj, 0.0)) - r  # Eq. (3), signed

    x, lam = x0, 1e-3
    R = residuals(np.vstack([x, x + steps[1:]]))
    cost = float(R[:, 0] @ R[:, 0])
    for _ in range(12):
        J = (R[:, 1:] - R[:, :1]) / h
        JtJ, g = J.T @ J, J.T @ R[:, 0]
        delta = np.linalg.solve(JtJ + lam * np.diag(np.diag(JtJ) + 1e-12), -g)
        x_new = x + delta
        R_new = residuals(np.vstack([x_new, x_new + steps[1:]]))
        cost_new = float(R_new[:, 0] @ R_new[:, 0])
        if cost_new < cost:
            converged = cost - cost_new < 1e-10 * max(cost, 1e-30)
            x, R, cost, lam = x_new, R_new, cost_new, lam * 0.3
            if converged:
                break
        else:
            lam *= 10.0
            if lam > 1e8:
                break
    a, d, r = chart.to_model(x[None])
    return a[0], d[0], float(abs(r[0]))


def _local_consensus(
    P,
    Nrm,
    model,
    thr,
    w,
    rng,
    r_lo,
    r_hi,
    rounds: int = 2,
    n_axes: int = 32,
    max_points: int = 4000,
    max_tilt_deg: float = 1.0,
):
    """Local consensus maximization (LO-RANSAC style): perturb the refined axis by <= ``max_tilt_deg`` and a tenth
    of the threshold, try radii on a grid, keep the model with most Eq. (5) inliers. The radius does not enter
    ``d_N`` (Eq. 4), so each perturbed axis costs one distance pass and the radius grid is a cheap broadcast."""
    a0, d0, r0 = model
    d0 = d0 / np.linalg.norm(d0)
    dist0 = np.linalg.norm(np.cross(d0, P - a0), axis=1)
    band = np.flatnonzero(np.abs(dist0 - r0) < thr / max(1.0 - w, 1e-6) + 0.5 * thr)  # only these can be inliers
    near = band
    if near.size > max_points:  # the candidates are compared on one subsample, so its noise mostly cancels
        near = rng.choice(near, max_points, replace=False)
    Q = np.ascontiguousarray(P[near].T, dtype=np.float32)
    Nq = None if Nrm is None else np.ascontiguousarray(Nrm[near].T, dtype=np.float32)
    QQ = np.sum(Q * Q, axis=0)
    NQ = None if Nq is None else np.sum(Nq * Q, axis=0)
    best = (a0, d0, r0)
    best_count = -1
    step = 0.1 * thr
    frame0 = _frame_with_first(d0)
    max_tilt = math.radians(max_tilt_deg)
    for rnd in range(rounds):
        a_c, d_c, r_c = best
        frame = _frame_with_first(d_c)
        tilt = rng.normal(0.0, 0.5 * max_tilt / (rnd + 1), (n_axes, 2))
        shift = rng.normal(0.0, step / (rnd + 1), (n_axes, 2))
        tilt[0], shift[0] = 0.0, 0.0
        D = d_c + tilt @ frame[:, 1:].T
        D /= np.linalg.norm(D, axis=1, keepdims=True)
        # Stay within max_tilt of the least-squares axis: Eq. (3) fixes the geometry, consensus only breaks ties.
        off = D @ frame0[:, 1:]
        norm_off = np.linalg.norm(off, axis=1, keepdims=True)
        off = np.where(norm_off > math.sin(max_tilt), off * math.sin(max_tilt) / np.maximum(norm_off, 1e-12), off)
        D = (
            np.sign(D @ d0)[:, None] * np.sqrt(np.maximum(1 - np.sum(off**2, axis=1), 0))[:, None] * d0
            + off @ frame0[:, 1:].T
        )
        A = a_c + shift @ frame[:, 1:].T
        radii = np.clip(r_c + step / (rnd + 1) * np.linspace(-2, 2, 9), r_lo, r_hi)
        dist, ang = _batch_parts(Q, QQ, Nq, NQ, A, D)  # (K, M)
        # Eq. (5) < thr  <=>  |dist - r| < h with h = (thr - w d_N) / (1 - w): one h per point and axis.
        h = np.float32(thr / (1.0 - w)) if ang is None else (np.float32(thr) - np.float32(w) * ang) / np.float32(1 - w)
        counts = np.stack([np.count_nonzero(np.abs(dist - np.float32(r)) < h, axis=1) for r in radii], axis=1)
        i, j = np.unravel_index(int(np.argmax(counts)), counts.shape)
        if counts[i, j] > best_count:
            best, best_count = (A[i], D[i], float(radii[j])), int(counts[i, j])
    a, d, _ = best
    r = _best_radius(P[band], None if Nrm is None else Nrm[band], a, d, thr, w)
    return (a, d, float(np.clip(r, r_lo, r_hi))) if r is not None else best


def _best_radius(P, Nrm, a, d, thr, w) -> float | None:
    """The radius with most Eq. (5) inliers for a fixed axis, exactly: each point is an inlier for r in
    ``[dist_i - h_i, dist_i + h_i]`` with ``h_i = (thr - w d_N,i) / (1 - w)``, so the best r is the deepest point of
    an interval overlap, found by one sort of the interval ends."""
    v = P - a
    rp = v - (v @ d)[:, None] * d
    dist = np.linalg.norm(rp, axis=1)
    if Nrm is None:
        h = np.full_like(dist, thr / (1.0 - w))
    else:
        cos = np.minimum(np.abs(np.sum(rp * Nrm, axis=1)) / np.maximum(dist, 1e-12), 1.0)
        h = (thr - w * np.arccos(cos)) / (1.0 - w)
    ok = h > 0
    if not np.any(ok):
        return None
    ends = np.concatenate([dist[ok] - h[ok], dist[ok] + h[ok]])
    kind = np.concatenate([np.ones(ok.sum()), -np.ones(ok.sum())])
    order = np.lexsort((kind, ends))  # at a tie, close (-1) before open (+1): the test is strict
    depth = np.cumsum(kind[order])
    k = int(np.argmax(depth))
    return 0.5 * (ends[order][k] + ends[order][min(k + 1, len(order) - 1)])


def fit_cylinder(
    points: ArrayLike,
    normals: ArrayLike | None = None,
    method: str = "ransac",
    *,
    distance_threshold: float = 0.01,
    normal_weight: float = 0.1,
    radius_range: tuple[float, float] | None = None,
    seed: int | np.random.Generator | None = None,
    init: tuple[ArrayLike, ArrayLike, float] | CylinderFit | None = None,
    options: RansacOptions | PSOOptions | DEOptions | None = None,
    refine: bool = True,
    local_consensus: bool = False,
    min_fitness: float = 0.1,
    min_inliers: int = 30,
) -> CylinderFit:
    """Fit a cylinder to a point cloud by RANSAC, particle swarm (PSO) or differential evolution (DE).

    Parameters
    ----------
    points : (N, 3) float, metres, any frame; NaN rows (unmatched stereo pixels) are ignored.
    normals : (N, 3) or None. Unit normals (any sign). Without normals the distance is ``d_E`` (Eq. 3) alone and
        RANSAC estimates normals by k-NN PCA only to draw its hypotheses.
    method : ``"ransac"`` (2-point minimal samples with normals, batched, adaptive termination), ``"pso"`` or
        ``"de"`` (global search of the 5-parameter chart minimizing a truncated quadratic of Eq. 5).
    distance_threshold : inlier threshold on Eq. (5)'s ``d`` (mixed m / rad units, as PCL).
    normal_weight : weight of the angular term: ``d = (1 - normal_weight) d_E + normal_weight d_N``. This is PCL's
        ``normal_distance_weight``; the paper's Eq. (5) writes ``w d_E + (1 - w) d_N``, so ``w = 1 - normal_weight``.
    radius_range : (min, max) radius in metres; default ``(0, half the cloud's size)``.
    seed : seed or Generator; all randomness comes from ``np.random.default_rng(seed)``.
    init : an initial model ``(axis_point, axis_dir, radius)`` or a previous fit (e.g. the mono pose or RANSAC):
        PSO seeds part of its swarm around it, DE puts it in its population, RANSAC ignores it.
    options : :class:`RansacOptions`, :class:`PSOOptions` or :class:`DEOptions` matching ``method``.
    refine : least-squares refinement (Levenberg-Marquardt) of the Eq. (3) residuals on the inliers, twice.
    local_consensus : after the refinement, search within 1 deg / a tenth of the threshold for the model with the
        most inliers by Eq. (5) (LO-RANSAC style) and the exact best radius. It raises the *count* (the PCL mug:
        median 11460 -> 11560 inliers, PCL 11479) but not the geometric accuracy (stereo-air: same success, offset
        median 1.6 -> 1.9 mm) and doubles the cost, so it is off by default; use it to compete on PCL's criterion.
    min_fitness, min_inliers : below these the fit is returned with ``reliable=False`` and a message.

    Returns
    -------
    CylinderFit. Inliers/fitness use PCL's criterion ``d < distance_threshold`` on all finite points.

    Raises
    ------
    ValueError on bad shapes, too few finite points, an impossible radius range or an unknown method.
    """
    t0 = time.perf_counter()
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if not (distance_threshold > 0 and np.isfinite(distance_threshold)):
        raise ValueError(f"distance_threshold must be > 0, got {distance_threshold}")
    if not 0.0 <= normal_weight < 1.0:
        raise ValueError(f"normal_weight must be in [0, 1), got {normal_weight}")
    defaults = {"ransac": RansacOptions, "pso": PSOOptions, "de": DEOptions}
    opt = options if options is not None else defaults[method]()
    if not isinstance(opt, defaults[method]):
        raise ValueError(f"options for method {method!r} must be {defaults[method].__name__}, got {type(opt).__name__}")
    rng = np.random.default_rng(seed)
    P_all, Nrm_in, idx = _prepare(points, normals)
    r_lo, r_hi = _radius_bounds(radius_range, P_all)
    timings: dict[str, float] = {}
    w = normal_weight if Nrm_in is not None else 0.0
    centre = P_all.mean(axis=0)
    P = P_all - centre  # centred coordinates keep |v|^2 - proj^2 well conditioned
    Nrm = Nrm_in
    # Scoring runs in float32 (half the memory traffic); refinement and the result stay float64.
    P32 = np.ascontiguousarray(P.T, dtype=np.float32)  # (3, M): rows of contiguous coordinates
    PP = np.sum(P32 * P32, axis=0)
    N32 = None if Nrm is None else np.ascontiguousarray(Nrm.T, dtype=np.float32)
    NP = None if N32 is None else np.sum(N32 * P32, axis=0)
    init_model = None
    if init is not None:
        if isinstance(init, CylinderFit):
            init_model = (init.axis_point - centre, init.axis_dir, float(init.radius))
        else:
            ia, idir = _check_model(init[0], init[1])
            init_model = (ia - centre, idir, float(init[2]))

    evals = 0
    if method == "ransac":
        Nsample = Nrm
        if Nsample is None:
            from detect.stereo import estimate_normals_knn  # only to draw hypotheses; scoring stays d_E

            Nsample = estimate_normals_knn(P, k=opt.knn_for_normals)
            Nsample = np.where(np.isfinite(Nsample), Nsample, np.array([1.0, 0.0, 0.0]))
        # RANSAC's hypotheses need normals, scoring uses them only if the caller gave them.
        model, iterations, evals = _ransac(P, P32, Nsample, N32, PP, NP, distance_threshold, w, r_lo, r_hi, rng, opt)
    else:
        ref = init_model[1] if init_model is not None else _reference_axis(P, Nrm)
        chart = _Chart(_frame_with_first(ref), np.zeros(3), log_radius=True)
        bounds = _bounds(P, r_lo, r_hi)
        m = min(opt.subsample, len(P))
        sub = rng.choice(len(P), m, replace=False) if m < len(P) else np.arange(len(P))
        Ps, PPs = np.ascontiguousarray(P32[:, sub]), PP[sub]
        Ns = None if N32 is None else np.ascontiguousarray(N32[:, sub])
        NPs = None if NP is None else NP[sub]

        # A truncation wider than about the radius counts the cylinder's inside as inliers and flattens the
        # objective, so the graduated stages never go beyond r_max / 2 (and never below the threshold).
        widest = max(distance_threshold, 0.5 * r_hi)
        coarse = max(float(bounds[2, 1]) / 2, 10 * distance_threshold)

        sin2 = math.sin(math.radians(15.0)) ** 2

        def cost(X: NDArray, scale: float = 1.0, guide: float = 0.0) -> NDArray:
            a, d, r = chart.to_model(X)
            c = _msac_cost(Ps, PPs, Ns, NPs, a, d, r, w, min(scale * distance_threshold, widest), coarse)
            if guide > 0 and Ns is not None:
                c = c + guide * np.mean(np.minimum(_dot3(Ns, d.astype(np.float32)) ** 2 / sin2, 1.0), axis=1)
            return c

        x0 = None
        if init_model is not None:
            x0 = np.clip(chart.from_model(*init_model), bounds[:, 0], bounds[:, 1])
        if method == "pso":
            xb, iterations, n_eval = _pso(cost, bounds, x0, rng, opt)
        else:
            xb, iterations, n_eval = _de(cost, bounds, x0, rng, opt)
        evals = n_eval * m
        a, d, r = chart.to_model(np.asarray(xb)[None])
        model = (a[0], d[0], float(r[0]))
    timings["search"] = 1e3 * (time.perf_counter() - t0)

    if model is None:
        return _result(
            None,
            np.array([], dtype=np.int64),
            P,
            idx,
            centre,
            iterations,
            t0,
            method,
            distance_threshold,
            normal_weight,
            "no valid hypothesis (normals parallel or radius out of range)",
            min_fitness,
            min_inliers,
            evals,
            timings,
        )

    def score(mdl):  # float64, PCL's criterion exactly: the inliers reported
        return _inliers64(P, Nrm, mdl[0], mdl[1], mdl[2], w, distance_threshold)

    def score32(mdl):  # float32 (3, M) layout, for the intermediate steps (a few borderline points may differ)
        dd = mdl[1] / np.linalg.norm(mdl[1])
        return np.flatnonzero(
            _batch_distances(P32, PP, N32, NP, mdl[0][None], dd[None], np.array([mdl[2]]), w)[0] < distance_threshold
        )

    if refine:
        inl = score32(model)
    if refine and inl.size > 5:
        t1 = time.perf_counter()
        for _ in range(2):
            cand = _refine(P, model, inl, rng)
            if not (r_lo <= cand[2] <= r_hi):
                break
            moved = np.linalg.norm(np.cross(cand[1] / np.linalg.norm(cand[1]), model[1] / np.linalg.norm(model[1])))
            model, inl = cand, score32(cand)
            if moved < 1e-4:
                break
        timings["refine"] = 1e3 * (time.perf_counter() - t1)
    if refine and local_consensus and inl.size > 5:
        t1 = time.perf_counter()
        cand = _local_consensus(P, Nrm, model, distance_threshold, w, rng, r_lo, r_hi)
        if score32(cand).size > inl.size:
            model = cand
        timings["consensus"] = 1e3 * (time.perf_counter() - t1)
    inl = score(model)
    return _result(
        model,
        inl,
        P,
        idx,
        centre,
        iterations,
        t0,
        method,
        distance_threshold,
        normal_weight,
        "",
        min_fitness,
        min_inliers,
        evals,
        timings,
    )


def _reference_axis(P: NDArray, Nrm: NDArray | None) -> NDArray:
    """A plausible axis to centre the chart on: normals of a cylinder are orthogonal to its axis, so the least
    eigenvector of their scatter; without normals, the cloud's principal direction."""
    if Nrm is not None:
        _, vec = np.linalg.eigh(Nrm.T @ Nrm)
        return vec[:, 0]
    _, vec = np.linalg.eigh(P.T @ P)
    return vec[:, 2]


def _result(
    model, inl, P, idx, centre, iterations, t0, method, thr, nw, message, min_fitness, min_inliers, evals, timings
) -> CylinderFit:
    n = len(P)
    if model is None:
        return CylinderFit(
            np.full(3, np.nan),
            np.full(3, np.nan),
            float("nan"),
            inl,
            0.0,
            iterations,
            time.perf_counter() - t0,
            method,
            False,
            message,
            n,
            thr,
            nw,
            (0.0, 0.0),
            evals,
            timings,
        )
    a, d, r = model
    d = d / np.linalg.norm(d)
    if d[int(np.argmax(np.abs(d)))] < 0:
        d = -d
    extent = (0.0, 0.0)
    if inl.size:
        # Canonical axis point: the foot of the inliers' centroid on the axis (the middle of the part seen).
        t = (P[inl] - a) @ d
        a = a + float(np.mean(t)) * d
        t = t - np.mean(t)
        extent = (float(t.min()), float(t.max()))
    fitness = inl.size / n
    reliable = fitness >= min_fitness and inl.size >= min_inliers
    if not reliable and not message:
        message = (
            f"unreliable: {inl.size} inliers = {fitness:.1%} of {n} finite points (need >= {min_fitness:.0%} "
            f"and >= {min_inliers}); the cloud may hold no cylinder"
        )
    return CylinderFit(
        a + centre,
        d,
        float(r),
        idx[inl].astype(np.int64),
        float(fitness),
        int(iterations),
        time.perf_counter() - t0,
        method,
        bool(reliable),
        message or "ok",
        n,
        thr,
        nw,
        extent,
        int(evals),
        timings,
    )


def cylinder_pose(fit: CylinderFit) -> NDArray[np.float64]:
    """``T_cloud_cylinder`` (4, 4): origin at ``fit.axis_point``, z along ``fit.axis_dir``, x, y completing a
    right-handed frame (the rotation about the axis is arbitrary for a cylinder)."""
    from robots.frames import make_T

    if not np.all(np.isfinite(fit.axis_dir)):
        raise ValueError(f"the fit has no model ({fit.message}); there is no pose to return")
    R = _frame_with_first(fit.axis_dir)  # columns e1 = axis, e2, e3
    return make_T(np.column_stack([R[:, 1], R[:, 2], R[:, 0]]), fit.axis_point)
