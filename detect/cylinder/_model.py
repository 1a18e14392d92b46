"""The cylinder model and its point distances, Eqs. (3)-(5), and the inlier criterion shared by all fits.

Oleari et al. (MARIS), Sec. "Stereo pose estimation". The model has 7 parameters: a point on the axis ``c_p``
(3,) m, the axis direction ``c_d`` (3,) and the radius ``r`` m. Where we knowingly differ from the paper:

* Eq. (3) as printed has a typo; the point-to-axis distance is ``||c_d x (c_p - p_i)|| / ||c_d|| - r`` and we
  use its absolute value as the distance ``d_E``.
* Eq. (4): the angle between the point normal and the cylinder's radial direction is folded to ``[0, pi/2]``
  (normals from a point cloud have no reliable sign).
* Eq. (5) weights: the paper writes ``d = w d_E + (1 - w) d_N``. Our ``normal_weight`` is the weight of the
  *angular* term, ``d = (1 - normal_weight) d_E + normal_weight d_N``, i.e. PCL's ``setNormalDistanceWeight``
  and the paper's ``w = 1 - normal_weight``. Units mix metres and radians, exactly as in PCL's
  ``SampleConsensusModelCylinder``, whose inlier test ``|w d_N + (1 - w) d_E| < threshold`` we reproduce.

The public functions take points and normals ``(N, 3)`` float64 in one frame (metres). The private batched
forms score ``B`` models on ``M`` points at once in a transposed ``(3, M)`` layout without forming a
``(B, M, 3)`` array; they run in the dtype of the points (float32 for scoring).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "CylinderCriterion",
    "cylinder_distances",
    "euclidean_distance",
    "inlier_mask",
    "normal_angle",
]


@dataclass(frozen=True)
class CylinderCriterion:
    """What makes a point an inlier of a cylinder, the radii searched and when a fit counts as found.

    Shared by every method of :func:`detect.cylinder.fit_cylinder`.

    Attributes
    ----------
    distance_threshold : float
        Inlier threshold on Eq. (5)'s ``d`` (mixed m / rad, as PCL's). Default: tuned on: stereo-air
        (9 px block-matching clouds at 0.5-2.5 m); PCL's tutorial uses 0.05 on its mug.
    normal_weight : float
        Weight of the angular term, in [0, 1): ``d = (1 - normal_weight) d_E + normal_weight d_N``. PCL's
        ``normal_distance_weight``, the paper's ``1 - w`` in Eq. (5). Default: PCL's tutorial (0.1).
    radius_range : (float, float) or None
        (min, max) radius searched, m; None: ``(0, half the cloud's size)`` (a wider cylinder is not
        observable from the cloud).
    min_fitness : float
        Inlier fraction below which the fit is returned with ``reliable=False``. Default: tuned on: stereo-air
        and the no-cylinder tests (a plane, uniform noise).
    min_inliers : int
        Inlier count below which the fit is unreliable. Default: tuned on: the same.
    max_residual_ratio : float
        The cylinder's RMS distance over its inliers must be at most this fraction of the least-squares plane's
        and sphere's over the same points (``detect.cylinder._evidence``), else the fit is unreliable: a plane or
        a sphere explains the points as well. Default: tuned on: stereo-air (successful fits <= 0.38), the lab
        cell's approach trials (a 30 mm pipe at 1.2-1.6 m: 0.50-0.86, one good fit 1.18), clean planes (4.3) and
        spheres (> 10). Planes as noisy as the threshold reach 0.8-1.25 too: ``min_coverage_deg`` tells those
        apart, so this test is a guard against clean planes and spheres, with room for the noise of the RMS.
    min_coverage_deg : float
        deg, the inliers' angular span around the axis below which the fit is unreliable (a strip of a plane).
        Default: tuned on: stereo-air (successful fits >= 90 deg; a stereo view sees at most 180), the lab
        cell's trials (>= 100), planes with 0.5-5 mm noise at 5 and 10 mm thresholds (20-60).
    min_radius_over_rms : float
        The radius must be this many times the inliers' RMS distance to the cylinder: a cross-section within the
        noise is not measured (a noisy line fits any thin cylinder). Default: tuned on: the lab cell's trials
        (>= 5), stereo-air (>= 20), the PCL mug (35) and noisy lines (< 2). Without normals a radius at or
        below ``distance_threshold`` is never reliable either: the inlier band then holds the axis, and a blob
        fits (with normals the angular term keeps such points out: PCL's mug, r 39 mm at 0.05).
    min_extent_radii : float
        The inliers' length along the axis, in radii, below which the fit is unreliable (a belt of a sphere).
        Default: tuned on: the PCL mug (2.6 radii) and a sphere (0.8).

    Raises
    ------
    ValueError
        A threshold that is not finite and positive, a weight outside [0, 1), or a radius range that is not
        ``0 <= min < max`` (m).
    """

    distance_threshold: float = 0.01  # Eq. (5) units (m / rad)
    normal_weight: float = 0.1  # dimensionless
    radius_range: tuple[float, float] | None = None  # m
    min_fitness: float = 0.1  # fraction of the finite points
    min_inliers: int = 30  # points
    max_residual_ratio: float = 1.25  # dimensionless
    min_coverage_deg: float = 75.0  # deg
    min_radius_over_rms: float = 3.0  # dimensionless
    min_extent_radii: float = 1.0  # radii

    def __post_init__(self) -> None:
        if not (self.distance_threshold > 0 and np.isfinite(self.distance_threshold)):
            raise ValueError(f"distance_threshold must be > 0, got {self.distance_threshold}")
        if not (isinstance(self.normal_weight, int | float) and 0.0 <= self.normal_weight < 1.0):
            raise ValueError(f"normal_weight must be in [0, 1), got {self.normal_weight}")
        for name in (
            "min_fitness",
            "max_residual_ratio",
            "min_coverage_deg",
            "min_radius_over_rms",
            "min_extent_radii",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not isinstance(self.min_inliers, int | np.integer) or self.min_inliers < 0:
            raise ValueError(f"min_inliers must be an integer >= 0, got {self.min_inliers!r}")
        if self.radius_range is not None:
            try:
                lo, hi = (float(v) for v in self.radius_range)
            except (TypeError, ValueError):
                raise ValueError(f"radius_range must be (min, max) in metres, got {self.radius_range!r}") from None
            if not (np.isfinite(lo) and np.isfinite(hi)) or lo < 0 or hi <= lo:
                raise ValueError(
                    f"radius_range must be (min, max) with 0 <= min < max (metres), got {self.radius_range}"
                )


def _check_model(axis_point: ArrayLike, axis_dir: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The axis point (3,) and the unit axis direction (3,) as float64, or ValueError."""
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
        Nr, vr, pr, dr = Nrm, v, proj, dist
    else:  # np.take gathers rows at a quarter of the CPU of fancy indexing
        Nr, vr, pr, dr = np.take(Nrm, rows, axis=0), np.take(v, rows, axis=0), proj[rows], dist[rows]
    n_v = np.einsum("ij,ij->i", Nr, vr)
    n_d = Nr @ c_d
    nn = np.sqrt(np.einsum("ij,ij->i", Nr, Nr))
    cos = np.abs(n_v - pr * n_d) / np.maximum(dr * nn, 1e-300)  # |n . r_perp| / (|r_perp| |n|)
    return dist, np.arccos(np.minimum(cos, 1.0))  # Eq. (4), folded to [0, pi/2] by the abs


def euclidean_distance(
    points: ArrayLike, axis_point: ArrayLike, axis_dir: ArrayLike, radius: float
) -> NDArray[np.float64]:
    """Eq. (3), typo corrected: ``d_E = | ||c_d x (c_p - p_i)|| / ||c_d|| - r |``.

    Parameters
    ----------
    points : (N, 3) float, m
    axis_point, axis_dir : (3,) float
        ``c_p`` (m) and ``c_d`` (any non-zero length).
    radius : float, m

    Returns
    -------
    (N,) float64, m: the distance of each point from the cylinder's surface.
    """
    P = np.asarray(points, dtype=np.float64)
    c_p, c_d = _check_model(axis_point, axis_dir)
    dist, _ = _parts64(P, None, c_p, c_d)
    return np.abs(dist - radius)  # Eq. (3)


def normal_angle(points: ArrayLike, normals: ArrayLike, axis_point: ArrayLike, axis_dir: ArrayLike) -> NDArray:
    """Eq. (4): the angle between each normal and the cylinder's radial direction at its point.

    Parameters
    ----------
    points, normals : (N, 3) float
        Points (m) and their normals (any length and sign).
    axis_point, axis_dir : (3,) float

    Returns
    -------
    (N,) float64, rad, folded to ``[0, pi/2]``.
    """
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
    """Eq. (5), PCL's criterion: ``d = |(1 - normal_weight) d_E + normal_weight d_N|``; ``d_E`` alone without normals.

    Parameters
    ----------
    points : (N, 3) float, m
    normals : (N, 3) float or None
    axis_point, axis_dir : (3,) float
    radius : float, m
    normal_weight : float
        PCL's ``normal_distance_weight`` = ``1 - w`` of the paper's Eq. (5); default PCL's tutorial.

    Returns
    -------
    (N,) float64 in Eq. (5)'s mixed units (m / rad).
    """
    P = np.asarray(points, dtype=np.float64)
    c_p, c_d = _check_model(axis_point, axis_dir)
    Nrm = None if normals is None else np.asarray(normals, dtype=np.float64)
    dist, ang = _parts64(P, Nrm, c_p, c_d)
    d_E = np.abs(dist - radius)  # Eq. (3)
    if ang is None:
        return d_E
    return np.abs((1.0 - normal_weight) * d_E + normal_weight * ang)  # Eq. (5)


def _inlier_indices(P: NDArray, Nrm: NDArray | None, c_p, c_d, r: float, w: float, thr: float) -> NDArray[np.int64]:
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
    """Points whose Eq. (5) distance is below ``distance_threshold`` (PCL's ``selectWithinDistance``): (N,) bool.

    The arguments are those of :func:`cylinder_distances`; ``distance_threshold`` in Eq. (5)'s units.
    """
    d = cylinder_distances(points, normals, axis_point, axis_dir, radius, normal_weight)
    return d < distance_threshold


def _dot3(Xt: NDArray, Y: NDArray) -> NDArray:
    """(3, M) x (B, 3) -> (B, M) dot products, one matrix product in the dtype of ``Xt``. (Broadcasting the three
    rows instead costs 5-12x the CPU of the product at B x M = 32 x 256 to 128 x 1024, one BLAS thread or two.)"""
    return Y.astype(Xt.dtype, copy=False) @ Xt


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
    return dist, _arccos_fast(cos)  # Eq. (4), folded by the abs


def _arccos_fast(x: NDArray) -> NDArray:
    """arccos on [0, 1] within 6.7e-5 rad (Abramowitz and Stegun 4.4.45), a quarter of ``np.arccos``'s CPU in
    float32: the batched scoring's Eq. (4). At the normal weights used (<= 0.5) the error in Eq. (5) is < 4e-5
    of its m / rad units, far inside every threshold; the reported inliers use the exact angle."""
    t = x.dtype.type
    p = t(-0.0187293) * x
    p += t(0.0742610)
    p *= x
    p += t(-0.2121144)
    p *= x
    p += t(1.5707288)
    p *= np.sqrt(t(1) - x)
    return p


def _batch_distances(
    Pt: NDArray, PP: NDArray, Nt: NDArray | None, NP: NDArray | None, a: NDArray, d: NDArray, r: NDArray, w: float
) -> NDArray:
    """Eq. (5) for B models at once -> (B, M); see :func:`_batch_parts` for the inputs, r (B,) radii."""
    dist, ang = _batch_parts(Pt, PP, Nt, NP, a, d)
    d_E = np.abs(dist - r.astype(dist.dtype)[:, None])  # Eq. (3)
    if ang is None:
        return d_E
    return (1 - w) * d_E + dist.dtype.type(w) * ang  # Eq. (5)


def _count_full(Pt, PP, Nt, NP, a, d, r, w, thr) -> NDArray:
    """Inlier counts (B,) of B models on all points (3, M), in chunks to bound memory."""
    counts = np.zeros(len(r), dtype=np.int64)
    for s in range(0, Pt.shape[1], 16384):
        sl = slice(s, s + 16384)
        dists = _batch_distances(
            Pt[:, sl], PP[sl], None if Nt is None else Nt[:, sl], None if NP is None else NP[sl], a, d, r, w
        )
        counts += np.count_nonzero(dists < thr, axis=1)
    return counts
