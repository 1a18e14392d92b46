"""Global search of the 5-parameter chart by particle swarm (PSO) and differential evolution (DE).

The paper compares RANSAC with PSO and DE on Eq. (5). Both search the chart of :mod:`detect.cylinder._chart`
(the radius as ``log r``: small and large radii get equal search volume) for the minimum of a truncated
quadratic (MSAC, Torr and Zisserman 2000) of Eq. (5)'s distances on a subsample of the points:

    cost = mean_i min(d_i / (scale * threshold), 1)^2 + 0.01 mean_i min(d_i / coarse, 1)^2
           + guide * mean_i min((n_i . c_d)^2 / sin^2(15 deg), 1)

in stages of decreasing ``scale`` (a wide first stage gives the search a basin to find; the last, 1, is the
true criterion) and decreasing ``guide`` (a cylinder's normals are orthogonal to its axis whatever its
position and radius, so the guide steers the direction early; the last stage, 0, is pure Eq. (5)). The
coarse term ranks models far from any cylinder, where every truncated cost is exactly 1.

Where the time goes: the objective is evaluated once per particle (member) and generation on one fixed
subsample, in one pass over it (Eq. 5's distances feed both truncations); with normals the swarm (population)
starts on the cylinders of 2-point minimal samples, which is what lets a small swarm and few generations find
the basin that a uniform start needs ~30x the distances to find (``PSOOptions``). The least-squares refinement
on all points follows (``_local``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detect.cylinder._chart import _Chart, _frame_with_first
from detect.cylinder._local import LocalConsensusOptions
from detect.cylinder._model import _batch_distances, _dot3
from detect.cylinder._ransac import _two_point_models

__all__ = ["DEOptions", "PSOOptions"]

# The normal guide saturates for normals more than this far from orthogonal to the axis.
_GUIDE_SIN2 = math.sin(math.radians(15.0)) ** 2
# Minimal samples with normals closer than this give no axis: RansacOptions.min_normal_angle_deg's default.
_SAMPLE_SIN_MIN = math.sin(math.radians(5.0))


@dataclass(frozen=True)
class PSOOptions:
    """Particle swarm (Kennedy and Eberhart 1995) on the chart, ring (lbest) or global-best topology.

    ``search_scales`` and ``normal_guide`` define the graduated objective (one entry per stage, the
    generations split evenly between stages); ``local_consensus`` as :class:`RansacOptions`. With normals, the
    swarm starts on ``sample_fraction`` of its particles on cylinders of 2-point minimal samples (RANSAC's
    hypotheses, drawn but not scored: the swarm scores them), the rest uniform over the chart.

    Defaults: tuned on: stereo-air (90 targets, success rate at least RANSAC's) and the PCL mug (10 seeds, PCL's
    inlier count), for CPU time: 32 particles x 256 points x 45 generations with every particle on a sample
    succeed as often as 96 x 1024 x 150 from a uniform start, at a thirtieth of the point distances.
    """

    n_particles: int = 32  # tuned on: stereo-air and the PCL mug (success rate, CPU time)
    topology: str = "ring"  # "ring" (lbest, Kennedy and Mendes 2002) or "global"; tuned on: stereo-air
    max_generations: int = 45  # over all stages; tuned on: stereo-air and the PCL mug (30-90)
    inertia: tuple[float, float] = (0.9, 0.4)  # linearly decreasing per stage (Shi and Eberhart 1998)
    c_personal: float = 1.49  # Clerc's constriction constants (Eberhart and Shi 2000)
    c_global: float = 1.49  # as c_personal
    max_velocity_fraction: float = 0.2  # of each parameter's range per generation; tuned on: stereo-air
    patience: int = 10  # generations without improvement before stopping (last stage); tuned on: stereo-air
    subsample: int = 256  # points in the objective (fixed per fit); tuned on: stereo-air (256, 512, 1024)
    init_fraction: float = 0.25  # of the particles seeded around ``init`` when one is given; tuned on: stereo-air
    sample_fraction: float = 1.0  # of the particles started on 2-point samples; tuned on: stereo-air (0, 0.5, 1)
    search_scales: tuple[float, ...] = (4.0, 2.0, 1.0)  # truncation, x distance_threshold; tuned on: stereo-air
    normal_guide: tuple[float, ...] = (1.0, 0.3, 0.0)  # weight of the normal guide; tuned on: stereo-air
    local_consensus: LocalConsensusOptions | None = None  # None: off; tuned on: stereo-air (no accuracy gain)

    def __post_init__(self) -> None:
        if self.topology not in ("ring", "global"):
            raise ValueError(f"topology must be 'ring' or 'global', got {self.topology!r}")
        _check_stages(self)


@dataclass(frozen=True)
class DEOptions:
    """Differential evolution (DE/best/1/bin, scipy's default strategy) on the chart, through the stages of the
    graduated objective.

    The population has ``popsize * 5`` members (5 parameters); each stage starts from the last one's
    population. ``sample_fraction`` and ``local_consensus`` as :class:`PSOOptions`. Defaults: tuned on: as
    :class:`PSOOptions` (40 members x 256 points x 30 generations).
    """

    popsize: int = 8  # members per parameter; tuned on: stereo-air and the PCL mug (success rate, CPU time)
    max_generations: int = 30  # over all stages; tuned on: stereo-air and the PCL mug (30, 45, 60)
    tol: float = 1e-4  # scipy's relative convergence tolerance; tuned on: stereo-air
    mutation: tuple[float, float] = (0.5, 1.0)  # dithering range; scipy's default
    recombination: float = 0.7  # crossover probability; scipy's default
    sample_fraction: float = 1.0  # as PSOOptions.sample_fraction
    subsample: int = 256  # as PSOOptions.subsample
    search_scales: tuple[float, ...] = (4.0, 2.0, 1.0)  # as PSOOptions.search_scales
    normal_guide: tuple[float, ...] = (1.0, 0.3, 0.0)  # as PSOOptions.normal_guide
    local_consensus: LocalConsensusOptions | None = None  # None: off; tuned on: stereo-air (no accuracy gain)

    def __post_init__(self) -> None:
        _check_stages(self)


def _check_stages(opt: PSOOptions | DEOptions) -> None:
    """ValueError unless the stages match and ``sample_fraction`` is a fraction."""
    if len(opt.search_scales) != len(opt.normal_guide):
        raise ValueError("search_scales and normal_guide must have one entry per stage")
    if not 0.0 <= opt.sample_fraction <= 1.0:
        raise ValueError(f"sample_fraction must be in [0, 1], got {opt.sample_fraction!r}")


def _msac_cost(P, PP, Nrm, NP, a, d, r, w, thr, coarse: float | None = None) -> NDArray:
    """Truncated quadratic (MSAC) cost of B models, mean over points, in [0, 1]; smooth enough for PSO/DE.

    With ``coarse`` (m), 1 % of a second truncated quadratic at that wide scale is added: far from any cylinder
    every MSAC cost is exactly 1 (flat, and DE would declare convergence at once); the wide term still ranks them.
    """
    dists = _batch_distances(P, PP, Nrm, NP, a, d, r, w)
    one = dists.dtype.type(1.0)
    return _truncated_mean(dists, one / thr) + (0.0 if coarse is None else 0.01 * _truncated_mean(dists, one / coarse))


def _truncated_mean(x: NDArray, inv_scale) -> NDArray:
    """``mean_i min(x_i * inv_scale, 1)^2`` over the last axis of x (B, M) >= 0 -> (B,)."""
    u = x * inv_scale
    np.minimum(u, 1, out=u)
    u *= u
    return u.sum(axis=1) / u.shape[1]


def _bounds(P: NDArray, r_lo: float, r_hi: float) -> NDArray:
    reach = math.sqrt(float(np.max(np.einsum("ij,ij->i", P, P))))  # P is centred: the axis crosses the cloud's ball
    # log r: a radius below a millimetre is not a graspable cylinder (and log 0 is undefined).
    rho = [math.log(max(r_lo, 1e-3, r_hi * 1e-3)), math.log(r_hi)]
    return np.array([[0.0, math.pi], [-math.pi / 2, math.pi / 2], [-reach, reach], [-reach, reach], rho])


def _pso(cost, bounds, x0, samples, rng, opt: PSOOptions):
    lo, hi = bounds[:, 0], bounds[:, 1]
    span = hi - lo
    k = opt.n_particles
    X = lo + rng.random((k, 5)) * span
    ns = min(len(samples), k)
    X[k - ns :] = samples[:ns]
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
    ar = np.arange(k)
    ring = ((ar - 1) % k, (ar + 1) % k)  # left and right neighbours on the ring
    ring3 = np.stack([ring[0], ar, ring[1]])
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
                nb = np.stack([pf[ring[0]], pf, pf[ring[1]]])
                guide_x = pbest[ring3[np.argmin(nb, axis=0), ar]]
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


def _de(cost, bounds, x0, samples, rng, opt: DEOptions):
    """DE/best/1/bin (Storn and Price 1997), scipy's default strategy, vectorized over the population: mutant
    ``x_best + F (x_r1 - x_r2)`` with F drawn from ``opt.mutation`` per generation (dithering), binomial crossover
    (``opt.recombination``, at least one parameter from the mutant), greedy selection. A stage ends after its share
    of the generations or when the costs converge (std <= tol |mean|, scipy's test); the next, sharper stage starts
    from this population."""
    lo, hi = bounds[:, 0], bounds[:, 1]
    span = hi - lo
    size = opt.popsize * 5
    X = lo + rng.random((size, 5)) * span
    ns = min(len(samples), size - 1)
    if ns:
        X[size - ns :] = samples[:ns]
    if x0 is not None:
        X[0] = x0
    ar = np.arange(size)
    per_stage = max(1, opt.max_generations // len(opt.search_scales))
    gen = evals = 0
    for scale, guide in zip(opt.search_scales, opt.normal_guide, strict=True):
        f = cost(X, scale, guide)
        evals += size
        for _ in range(per_stage):
            gen += 1
            # r1 != i and r2 not in {i, r1}, drawn without a loop: skip the excluded indices upward.
            r1 = rng.integers(0, size - 1, size)
            r1 += r1 >= ar
            r2 = rng.integers(0, size - 2, size)
            low, high = np.minimum(ar, r1), np.maximum(ar, r1)
            r2 += r2 >= low
            r2 += r2 >= high
            F = rng.uniform(*opt.mutation)
            V = X[int(np.argmin(f))] + F * (X[r1] - X[r2])
            cross = rng.random((size, 5)) < opt.recombination
            cross[ar, rng.integers(0, 5, size)] = True
            trial = np.where(cross, V, X)
            out = (trial < lo) | (trial > hi)  # as scipy: a parameter out of bounds is drawn again inside them
            trial = np.where(out, lo + rng.random((size, 5)) * span, trial)
            fu = cost(trial, scale, guide)
            evals += size
            better = fu <= f
            X[better], f[better] = trial[better], fu[better]
            if np.std(f) <= opt.tol * abs(float(np.mean(f))):
                break
    return X[int(np.argmin(f))], gen, evals


def _reference_axis(P: NDArray, Nrm: NDArray | None) -> NDArray:
    """A plausible axis to centre the chart on: normals of a cylinder are orthogonal to its axis, so the least
    eigenvector of their scatter; without normals, the cloud's principal direction."""
    if Nrm is not None:
        _, vec = np.linalg.eigh(Nrm.T @ Nrm)
        return vec[:, 0]
    _, vec = np.linalg.eigh(P.T @ P)
    return vec[:, 2]


def _global_search(P, Nrm, P32, PP, N32, NP, thr, w, r_lo, r_hi, init_model, rng, opt: PSOOptions | DEOptions):
    """PSO or DE (by the type of ``opt``) on the chart around the reference axis (``init_model``'s axis if given).

    P (M, 3) float64 centred points, Nrm (M, 3) unit normals or None; P32/N32 (3, M) float32 with PP = |p|^2 and
    NP = n . p; init_model ``(axis_point, axis_dir, radius)`` in the centred frame or None. Returns the model
    ``(axis_point, axis_dir, radius)``, the generations run and the point-distance evaluations.
    """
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
    widest = max(thr, 0.5 * r_hi)
    coarse = max(float(bounds[2, 1]) / 2, 10 * thr)

    def cost(X: NDArray, scale: float = 1.0, guide: float = 0.0) -> NDArray:
        a, d, r = chart.to_model(X)
        c = _msac_cost(Ps, PPs, Ns, NPs, a, d, r, w, min(scale * thr, widest), coarse)
        if guide > 0 and Ns is not None:
            c = c + guide * _truncated_mean(np.abs(_dot3(Ns, d)), np.float32(1.0 / math.sqrt(_GUIDE_SIN2)))
        return c

    x0 = None
    if init_model is not None:
        x0 = np.clip(chart.from_model(*init_model), bounds[:, 0], bounds[:, 1])
    samples = np.zeros((0, 5))
    size = opt.n_particles if isinstance(opt, PSOOptions) else opt.popsize * 5
    n_samples = int(round(opt.sample_fraction * size))
    if n_samples and Nrm is not None:
        # Minimal samples of the subsample: 2 points with normals fix a cylinder (_ransac); drawn, not scored.
        Q, Nq = P[sub], Nrm[sub]
        a, d, r = _two_point_models(Q, Nq, rng.integers(0, m, 4 * n_samples), rng.integers(0, m, 4 * n_samples),
                                    _SAMPLE_SIN_MIN, r_lo, r_hi, thr, w)  # fmt: skip
        if len(r):
            X = chart.from_models(a[:n_samples], d[:n_samples], r[:n_samples])
            samples = np.clip(X, bounds[:, 0], bounds[:, 1])
    if isinstance(opt, PSOOptions):
        xb, iterations, n_eval = _pso(cost, bounds, x0, samples, rng, opt)
    else:
        xb, iterations, n_eval = _de(cost, bounds, x0, samples, rng, opt)
    a, d, r = chart.to_model(np.asarray(xb)[None])
    return (a[0], d[0], float(r[0])), iterations, n_eval * m
