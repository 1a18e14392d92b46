"""2-point RANSAC for a cylinder with normals, batched hypotheses and adaptive termination.

Two points with normals fix a cylinder: both normal lines cross the axis at right angles, so the axis
direction is ``n_1 x n_2``, the axis passes through the midpoint of the common perpendicular of the normal
lines, and the radius is the mean distance of the two points from it (the minimal sample of PCL's
``SampleConsensusModelCylinder``). Hypotheses are drawn in batches and scored on a subsample by Eq. (5);
the best few are re-scored on every point. The number of hypotheses adapts to the best inlier fraction
``eps`` found so far: ``log(1 - p) / log(1 - eps^2)`` (Fischler and Bolles 1981).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detect.cylinder._local import LocalConsensusOptions
from detect.cylinder._model import _batch_distances, _count_full

__all__ = ["RansacOptions"]


@dataclass(frozen=True)
class RansacOptions:
    """Tunables of the 2-point RANSAC of :func:`detect.cylinder.fit_cylinder`.

    ``local_consensus``: None (the default) or the LO-RANSAC stage after the refinement, see
    :class:`LocalConsensusOptions`. ``give_up_below``: an inlier fraction (e.g. the criterion's ``min_fitness``,
    below which a fit is unreliable anyway); the search stops once a model holding it would have been drawn with
    ``probability`` (``log(1 - p) / log(1 - f^2)`` hypotheses) and none scores it on the subsample. None: search
    up to the adaptive count or ``max_iterations``.
    """

    max_iterations: int = 10000  # hypotheses at most; PCL's tutorial (setMaxIterations)
    batch_size: int = 128  # hypotheses drawn and scored together; tuned on: the PCL mug and stereo-air (time)
    probability: float = 0.999  # P(at least one all-inlier sample) for the adaptive stop; tuned on: the PCL mug
    score_subsample: int = 1024  # points scoring the hypotheses; tuned on: the PCL mug and stereo-air
    top_k: int = 4  # best subsample candidates re-scored on all points; tuned on: the PCL mug
    min_normal_angle_deg: float = 5.0  # deg: pairs with near-parallel normals give no axis; tuned on: stereo-air
    knn_for_normals: int = 20  # neighbours of the k-NN PCA normals, only when no normals are given; PCL's tutorial 50
    local_consensus: LocalConsensusOptions | None = None  # None: off; tuned on: stereo-air (no accuracy gain)
    give_up_below: float | None = None  # inlier fraction; None: off


def _two_point_models(P, Nrm, i, j, sin_min: float, r_lo: float, r_hi: float, thr: float, w: float):
    """The cylinders of the pairs ``(i[k], j[k])`` of points P (M, 3) with unit normals Nrm (M, 3): axis points
    (K, 3), unit directions (K, 3) and radii (K,) of the pairs that give one (normals at least ``asin(sin_min)``
    apart, radius in ``[r_lo, r_hi]`` m, both points within the Eq. (5) threshold of it)."""
    p1, p2, n1, n2 = P[i], P[j], Nrm[i], Nrm[j]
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
    return c[ok], axis[ok], r[ok]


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
    give_up, least = opt.max_iterations + 1, 0  # hypotheses, and the subsample score that must appear by then
    if opt.give_up_below is not None and 0.0 < opt.give_up_below < 1.0:
        give_up = int(math.ceil(math.log(1 - opt.probability) / math.log(1 - opt.give_up_below**2)))
        least = opt.give_up_below * m
    it = 0
    best_sub = 0
    while it < min(needed, opt.max_iterations) and not (it >= give_up and best_sub < least):
        B = min(opt.batch_size, opt.max_iterations - it)
        it += B
        a, d, r = _two_point_models(P, Nsample, rng.integers(0, n, B), rng.integers(0, n, B), sin_min, r_lo, r_hi,
                                    thr, w)  # fmt: skip
        if len(r) == 0:
            continue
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
