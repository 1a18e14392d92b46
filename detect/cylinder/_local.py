"""The local stage after every global search: least-squares refinement and, optionally, local consensus.

The refinement (Levenberg-Marquardt on the signed Eq. (3) residuals of the inliers, what PCL's
``optimizeModelCoefficients`` minimizes) always runs. The local consensus maximization is the LO-RANSAC
variant (Chum, Matas and Kittler, "Locally optimized RANSAC", DAGM 2003): around the refined model, search for
the model with the most Eq. (5) inliers and the exact best radius for it. It raises the inlier count on PCL's
own criterion, not the geometric accuracy, at about the cost of the fit again; it is opt-in through
:class:`LocalConsensusOptions` on the method's options.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from detect.cylinder._chart import _Chart, _frame_with_first
from detect.cylinder._model import _batch_parts

__all__ = ["LocalConsensusOptions"]


@dataclass(frozen=True)
class LocalConsensusOptions:
    """Tunables of the local consensus maximization (LO-RANSAC) after the refinement.

    Each round perturbs the best axis ``n_axes`` times (tilt and shift shrinking as ``1 / round``), tries a
    grid of 9 radii for each, and keeps the model with most Eq. (5) inliers on a subsample of the points
    that can be inliers. Defaults: tuned on: the PCL mug (inlier count against PCL 1.13's).
    """

    rounds: int = 2  # perturbation rounds
    n_axes: int = 32  # perturbed axes per round (the first is the unperturbed one)
    max_points: int = 4000  # points of the band around the surface scored per candidate
    max_tilt_deg: float = 1.0  # deg: furthest the axis may tilt from the least-squares axis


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

    QQ = np.einsum("ij,ij->i", Q, Q)[:, None]

    def residuals(X):  # (K, 5) -> (M, K); |q - a|^2 and (q - a) . d expanded into (M, 3) x (3, K) products
        a, d, r = chart.to_model(X)
        proj = Q @ d.T - np.sum(a * d, axis=1)
        v2 = QQ - 2.0 * (Q @ a.T) + np.sum(a * a, axis=1)
        return np.sqrt(np.maximum(v2 - proj * proj, 0.0)) - r  # Eq. (3), signed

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


def _local_consensus(P, Nrm, model, thr, w, rng, r_lo, r_hi, opt: LocalConsensusOptions):
    """Local consensus maximization (LO-RANSAC style): perturb the refined axis by <= ``opt.max_tilt_deg`` and a
    tenth of the threshold, try radii on a grid, keep the model with most Eq. (5) inliers. The radius does not
    enter ``d_N`` (Eq. 4), so each perturbed axis costs one distance pass and the radius grid is a cheap
    broadcast. P (M, 3) centred, Nrm (M, 3) unit or None; returns ``(axis_point, axis_dir, radius)``."""
    rounds, n_axes, max_points, max_tilt_deg = opt.rounds, opt.n_axes, opt.max_points, opt.max_tilt_deg
    a0, d0, r0 = model
    d0 = d0 / np.linalg.norm(d0)
    v0 = P - a0
    proj0 = v0 @ d0
    dist0 = np.sqrt(np.maximum(np.einsum("ij,ij->i", v0, v0) - proj0 * proj0, 0.0))  # to the axis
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
    dist = np.sqrt(np.einsum("ij,ij->i", rp, rp))
    if Nrm is None:
        h = np.full_like(dist, thr / (1.0 - w))
    else:
        cos = np.minimum(np.abs(np.einsum("ij,ij->i", rp, Nrm)) / np.maximum(dist, 1e-12), 1.0)
        h = (thr - w * np.arccos(cos)) / (1.0 - w)
    ok = h > 0
    if not np.any(ok):
        return None
    # Closes (-1) first, then opens (+1), sorted stably by position: at a tie a close comes before an open (the
    # test is strict), as a sort by (position, kind) would put them, at half its CPU.
    ends = np.concatenate([dist[ok] + h[ok], dist[ok] - h[ok]])
    kind = np.concatenate([-np.ones(ok.sum()), np.ones(ok.sum())])
    order = np.argsort(ends, kind="stable")
    depth = np.cumsum(kind[order])
    k = int(np.argmax(depth))
    return 0.5 * (ends[order][k] + ends[order][min(k + 1, len(order) - 1)])


def _polish(P, Nrm, model, score32, thr, w, rng, r_lo, r_hi, consensus: LocalConsensusOptions | None):
    """The local stage: the refinement (two passes at most, stopping when the axis moves < 1e-4 rad), then the
    local consensus when ``consensus`` is given and it finds more inliers.

    P (M, 3) centred points, Nrm (M, 3) unit normals or None, ``model`` = ``(axis_point, axis_dir, radius)``;
    ``score32(model)`` gives the inlier indices by Eq. (5) in float32. Returns the model and the stage
    timings (ms) of "refine" and "consensus" (those that ran).
    """
    timings: dict[str, float] = {}
    inl = score32(model)
    if inl.size > 5:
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
    if consensus is not None and inl.size > 5:
        t1 = time.perf_counter()
        cand = _local_consensus(P, Nrm, model, thr, w, rng, r_lo, r_hi, consensus)
        if score32(cand).size > inl.size:
            model = cand
        timings["consensus"] = 1e3 * (time.perf_counter() - t1)
    return model, timings
