"""The fit's driver, :func:`fit_cylinder`, and its result, :class:`CylinderFit`.

One interface for the three estimators of Oleari et al. (MARIS), Sec. "Stereo pose estimation": the input
checks, the centring of the cloud, the float32 scoring layout, the global search (RANSAC, PSO or DE), the
local stage (refinement, optional local consensus) and the reported inliers by PCL's criterion in float64.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from detect.cylinder._chart import _frame_with_first
from detect.cylinder._evidence import SurfaceEvidence, surface_evidence
from detect.cylinder._global import DEOptions, PSOOptions, _global_search
from detect.cylinder._local import _polish
from detect.cylinder._model import CylinderCriterion, _batch_distances, _check_model, _inlier_indices
from detect.cylinder._ransac import RansacOptions, _ransac
from detect.geometry import CylinderAxis
from detect.stereo import estimate_normals_knn
from robots.frames import make_T

__all__ = ["CylinderFit", "cylinder_pose", "fit_cylinder"]

METHODS = ("ransac", "pso", "de")
_OPTIONS = {"ransac": RansacOptions, "pso": PSOOptions, "de": DEOptions}


@dataclass(frozen=True)
class CylinderFit:
    """A fitted cylinder and the fit's statistics.

    Attributes
    ----------
    axis : CylinderAxis or None
        In the frame of the input points. ``point`` is the foot of the inliers' centroid on the axis (the
        middle of the part seen), ``direction`` is signed so that its largest-magnitude component is
        positive. None when no model was found (``message`` says why).
    inliers : (K,) int64
        Indices into the input points, by ``criterion`` (Eq. 5 below the threshold, PCL's test).
    fitness : float
        ``K / n_points``.
    reliable : bool
        True only when the points hold this cylinder: enough inliers (``criterion.min_fitness``,
        ``min_inliers``), the radius inside ``criterion.radius_range``, the cylinder explaining the inliers
        clearly better than a plane or a sphere, and the inliers covering the surface as a cylinder's would
        (angular span around the axis, length along it): ``evidence`` and ``detect.cylinder._evidence``.
    message : str
        "ok", or why the fit is unreliable ("no cylinder: ..." when another shape explains the points).
    evidence : SurfaceEvidence or None
        The model comparison and coverage behind ``reliable``; None without a model.
    method : str
        "ransac", "pso" or "de".
    criterion : CylinderCriterion
        As given (its ``normal_weight`` is reported even when there were no normals and ``d = d_E``).
    n_points : int
        The finite input points (with finite, non-zero normals when normals were given).
    extent : (float, float)
        m: the (min, max) inlier coordinate along the axis from ``axis.point``.
    iterations : int
        Hypotheses (RANSAC) or generations (PSO, DE).
    evaluations : int
        Point-to-model distances computed by the search.
    subsampled : int
        Points the search and refinement used when a large cloud without normals was subsampled (0: all);
        the inliers, fitness and extent are always over all finite points.
    seconds : float
        Wall time of the whole fit.
    timings_ms : dict
        Wall time per stage: "search", "refine", "consensus" (those that ran).
    """

    axis: CylinderAxis | None
    inliers: NDArray[np.int64]
    fitness: float
    reliable: bool
    message: str
    method: str
    criterion: CylinderCriterion
    n_points: int
    extent: tuple[float, float] = (0.0, 0.0)
    iterations: int = 0
    evaluations: int = 0
    evidence: SurfaceEvidence | None = None
    subsampled: int = 0
    seconds: float = 0.0
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.size)

    @property
    def axis_point(self) -> NDArray[np.float64]:
        """``axis.point`` (3,) m; NaN without a model."""
        return self.axis.point if self.axis is not None else np.full(3, np.nan)

    @property
    def axis_dir(self) -> NDArray[np.float64]:
        """``axis.direction`` (3,) unit; NaN without a model."""
        return self.axis.direction if self.axis is not None else np.full(3, np.nan)

    @property
    def radius(self) -> float:
        """``axis.radius`` m; NaN without a model."""
        return self.axis.radius if self.axis is not None else float("nan")


def _prepare(points: ArrayLike, normals: ArrayLike | None) -> tuple[NDArray, NDArray | None, NDArray]:
    """The finite points (M, 3), their unit normals (M, 3) or None, and their indices (M,) into the input."""
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(
            f"points must have shape (N, 3), got {P.shape}; reshape an organized cloud with .reshape(-1, 3)"
        )
    valid = np.isfinite(P[:, 0]) & np.isfinite(P[:, 1]) & np.isfinite(P[:, 2])
    Nrm = nn = None
    if normals is not None:
        Nrm = np.asarray(normals, dtype=np.float64)
        if Nrm.shape != P.shape:
            raise ValueError(f"normals must have the shape of points {P.shape}, got {Nrm.shape}")
        nn = np.sqrt(np.einsum("ij,ij->i", Nrm, Nrm))
        valid &= np.isfinite(nn) & (nn > 1e-9)
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        raise ValueError("the cloud has no finite points (all NaN/inf): nothing to fit")
    if idx.size < 2 or (Nrm is None and idx.size < 5):
        need = 2 if Nrm is not None else 5
        raise ValueError(f"need at least {need} finite points for a cylinder, got {idx.size}")
    if idx.size < len(P):  # a copy only when some rows are dropped
        P = P[idx]
        if Nrm is not None:
            Nrm, nn = Nrm[idx], nn[idx]
    if Nrm is not None:
        Nrm = Nrm / nn[:, None]
    return P, Nrm, idx


def _radius_bounds(radius_range: tuple[float, float] | None, P: NDArray) -> tuple[float, float]:
    """(min, max) radius searched, m; checked by :class:`CylinderCriterion`."""
    if radius_range is None:
        # A cylinder wider than the cloud is not observable from it: bound r by half the cloud's size.
        span = float(np.linalg.norm(np.percentile(P, 99, axis=0) - np.percentile(P, 1, axis=0)))
        return 0.0, max(span / 2.0, 1e-6)
    lo, hi = (float(v) for v in radius_range)
    return lo, hi


def _init_model(init, centre: NDArray) -> tuple[NDArray, NDArray, float] | None:
    """``init`` as ``(axis_point - centre, unit axis_dir, radius)``, or None."""
    if init is None:
        return None
    if isinstance(init, CylinderFit):
        if init.axis is None:
            raise ValueError(f"init is a fit without a model ({init.message})")
        a, d, r = init.axis.point, init.axis.direction, init.axis.radius
    elif isinstance(init, CylinderAxis):
        a, d, r = init.point, init.direction, init.radius
    else:
        a, d = _check_model(init[0], init[1])
        r = float(init[2])
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"init needs a known positive radius (m), got {r}")
    return a - centre, d, float(r)


def fit_cylinder(
    points: ArrayLike,
    normals: ArrayLike | None = None,
    method: str = "ransac",
    criterion: CylinderCriterion | None = None,
    options: RansacOptions | PSOOptions | DEOptions | None = None,
    *,
    seed: int | np.random.Generator | None = None,
    init: tuple[ArrayLike, ArrayLike, float] | CylinderAxis | CylinderFit | None = None,
    frame: str = "cloud",
    max_points: int | None = 5_000,
) -> CylinderFit:
    """Fit a cylinder to a point cloud by RANSAC, particle swarm (PSO) or differential evolution (DE).

    Every method ends with the least-squares refinement of the Eq. (3) residuals on the inliers and, when its
    options ask for it, the local consensus (:class:`LocalConsensusOptions`); the reported inliers use PCL's
    criterion ``d < distance_threshold`` (Eq. 5) in float64 on all finite points.

    Parameters
    ----------
    points : (N, 3) float, m
        In ``frame``; NaN rows (unmatched stereo pixels) are ignored.
    normals : (N, 3) float or None
        Normals (any length and sign). Without normals the distance is ``d_E`` (Eq. 3) alone and RANSAC
        estimates normals by k-NN PCA only to draw its hypotheses.
    method : {"ransac", "pso", "de"}
        2-point minimal samples with normals (batched, adaptive termination), or a global search of the
        5-parameter chart minimizing a truncated quadratic of Eq. (5), started (with normals) on the cylinders
        of 2-point minimal samples.
    criterion : CylinderCriterion or None
        The inlier test, the radii searched and the reliability thresholds; None: its defaults.
    options : RansacOptions, PSOOptions or DEOptions, or None
        Matching ``method``; None: its defaults.
    seed : int, Generator or None
        All randomness comes from ``np.random.default_rng(seed)``.
    init : (axis_point (3,), axis_dir (3,), radius), CylinderAxis, CylinderFit or None
        An initial model in ``frame`` (the mono pose, a previous fit): PSO seeds part of its swarm around
        it, DE puts it in its population, RANSAC ignores it.
    frame : str
        The frame of ``points``, given to the result's :class:`CylinderAxis`.
    max_points : int or None
        Without normals, a larger cloud is fitted on this many points drawn at random (the k-NN normals of the
        hypotheses and the search cost grow with the cloud, the accuracy hardly); the reported inliers are over
        all points. None: all points. Default: tuned on: ``make_synthetic_cloud`` clouds of 20k and 200k
        points with 2 mm noise (6 seeds: 5000 gave the smallest worst radius and axis errors of 2000, 5000 and
        10000; the k-NN normals of a denser sample are noisier); with normals the cloud is used as given.

    Returns
    -------
    CylinderFit
        With ``reliable=False`` and a message when nothing usable was found.

    Raises
    ------
    ValueError
        Bad shapes, too few finite points, an unknown method, options of another method, an ``init``
        without a positive radius, or ``max_points`` below 100.
    """
    t0 = time.perf_counter()
    if max_points is not None and (not isinstance(max_points, int | np.integer) or max_points < 100):
        raise ValueError(f"max_points must be an integer >= 100 or None, got {max_points!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    crit = criterion if criterion is not None else CylinderCriterion()
    opt = options if options is not None else _OPTIONS[method]()
    if not isinstance(opt, _OPTIONS[method]):
        raise ValueError(f"options for method {method!r} must be {_OPTIONS[method].__name__}, got {type(opt).__name__}")
    thr = crit.distance_threshold
    rng = np.random.default_rng(seed)
    P_all, Nrm, idx = _prepare(points, normals)
    r_lo, r_hi = _radius_bounds(crit.radius_range, P_all)
    w = crit.normal_weight if Nrm is not None else 0.0
    centre = P_all.mean(axis=0)
    P_full = P_all - centre  # centred coordinates keep |v|^2 - proj^2 well conditioned
    P = P_full
    subsampled = 0
    if Nrm is None and max_points is not None and len(P_full) > max_points:
        P = P_full[np.sort(rng.choice(len(P_full), int(max_points), replace=False))]
        subsampled = len(P)
    # Scoring runs in float32 (half the memory traffic); refinement and the result stay float64.
    P32 = np.ascontiguousarray(P.T, dtype=np.float32)  # (3, M): rows of contiguous coordinates
    PP = np.sum(P32 * P32, axis=0)
    N32 = None if Nrm is None else np.ascontiguousarray(Nrm.T, dtype=np.float32)
    NP = None if N32 is None else np.sum(N32 * P32, axis=0)
    init_model = _init_model(init, centre)

    if isinstance(opt, RansacOptions):
        Nsample = Nrm
        if Nsample is None:  # only to draw hypotheses; scoring stays d_E
            Nsample = estimate_normals_knn(P, k=opt.knn_for_normals)
            Nsample = np.where(np.isfinite(Nsample), Nsample, np.array([1.0, 0.0, 0.0]))
        model, iterations, evals = _ransac(P, P32, Nsample, N32, PP, NP, thr, w, r_lo, r_hi, rng, opt)
    else:
        model, iterations, evals = _global_search(P, Nrm, P32, PP, N32, NP, thr, w, r_lo, r_hi, init_model, rng, opt)
    timings = {"search": 1e3 * (time.perf_counter() - t0)}

    def no_model(message: str) -> CylinderFit:
        return CylinderFit(
            axis=None, inliers=np.array([], dtype=np.int64), fitness=0.0, reliable=False, message=message,
            method=method, criterion=crit, n_points=len(P_full), iterations=int(iterations), evaluations=int(evals),
            seconds=time.perf_counter() - t0, timings_ms=timings,
        )  # fmt: skip

    if model is None:
        return no_model("no valid hypothesis (normals parallel or radius out of range)")

    def score32(mdl):  # float32 (3, M) layout, for the local stage (a few borderline points may differ)
        dd = mdl[1] / np.linalg.norm(mdl[1])
        return np.flatnonzero(
            _batch_distances(P32, PP, N32, NP, mdl[0][None], dd[None], np.array([mdl[2]]), w)[0] < thr
        )

    model, local_timings = _polish(P, Nrm, model, score32, thr, w, rng, r_lo, r_hi, opt.local_consensus)
    timings.update(local_timings)
    if not (np.all(np.isfinite(model[0])) and np.all(np.isfinite(model[1])) and model[2] > 0):
        return no_model(f"degenerate model (radius {model[2]} m)")
    P = P_full  # inliers, extent and evidence over every finite point
    inl = _inlier_indices(P, Nrm, model[0], model[1], model[2], w, thr)  # float64, PCL's criterion exactly
    point, direction, extent = _canonical_axis(model, P[inl])
    n = len(P)
    fitness = inl.size / n
    evidence = surface_evidence(P[inl], point, direction, float(model[2]))
    message = _verdict(crit, inl.size, n, float(model[2]), r_lo, r_hi, evidence, Nrm is not None)
    reliable = message == "ok"
    return CylinderFit(
        axis=CylinderAxis(point + centre, direction, float(model[2]), frame),
        inliers=idx[inl].astype(np.int64),
        fitness=float(fitness),
        reliable=bool(reliable),
        message=message,
        method=method,
        criterion=crit,
        n_points=n,
        extent=extent,
        iterations=int(iterations),
        evaluations=int(evals),
        evidence=evidence,
        subsampled=subsampled,
        seconds=time.perf_counter() - t0,
        timings_ms=timings,
    )


def _verdict(
    crit: CylinderCriterion, k: int, n: int, r: float, r_lo: float, r_hi: float, ev: SurfaceEvidence, normals: bool
) -> str:
    """ "ok" when the fit is reliable, else why not (the first failed test); ``normals``: the fit used them."""
    fitness = k / n
    if fitness < crit.min_fitness or k < crit.min_inliers:
        return (
            f"unreliable: {k} inliers = {fitness:.1%} of {n} finite points (need >= {crit.min_fitness:.0%} "
            f"and >= {crit.min_inliers}); the cloud may hold no cylinder"
        )
    if crit.radius_range is not None and not r_lo <= r <= r_hi:
        return f"unreliable: radius {r:.4f} m outside radius_range ({r_lo:g}, {r_hi:g}) m"
    if ev.residual_ratio > crit.max_residual_ratio:
        other = "plane" if ev.rms_plane <= ev.rms_sphere else "sphere"
        best = min(ev.rms_plane, ev.rms_sphere)
        return (
            f"unreliable: no cylinder: a {other} explains the inliers as well (RMS {1e3 * best:.2f} mm against the "
            f"cylinder's {1e3 * ev.rms_cylinder:.2f} mm; need the cylinder's <= {crit.max_residual_ratio:g}x)"
        )
    if not normals and r <= crit.distance_threshold:  # with normals, d_N keeps points off the axis
        return (
            f"unreliable: no cylinder: radius {1e3 * r:.2f} mm is within the inlier threshold "
            f"({1e3 * crit.distance_threshold:.2f} mm) and there are no normals: the band of inliers holds the "
            "axis, so a blob or a rod fits as well as a pipe's surface"
        )
    if r < crit.min_radius_over_rms * ev.rms_cylinder:
        return (
            f"unreliable: no cylinder: radius {1e3 * r:.2f} mm is within the noise of the points (RMS "
            f"{1e3 * ev.rms_cylinder:.2f} mm; need the radius >= {crit.min_radius_over_rms:g}x): a line, not a pipe"
        )
    if ev.coverage_deg < crit.min_coverage_deg:
        return (
            f"unreliable: no cylinder: the inliers span {ev.coverage_deg:.0f} deg around the axis (need >= "
            f"{crit.min_coverage_deg:g} deg): a strip, not the side of a cylinder"
        )
    if ev.extent_radii < crit.min_extent_radii:
        return (
            f"unreliable: no cylinder: the inliers extend {ev.extent_radii:.2f} radii along the axis (need >= "
            f"{crit.min_extent_radii:g}): a ring, not a pipe"
        )
    return "ok"


def _canonical_axis(model, P_inliers: NDArray) -> tuple[NDArray, NDArray, tuple[float, float]]:
    """The axis point nearest the inliers' centroid, the unit direction with its largest component positive,
    and the inliers' (min, max) coordinate along it (m); P_inliers (K, 3) in the model's (centred) frame."""
    a, d, _ = model
    d = d / np.linalg.norm(d)
    if d[int(np.argmax(np.abs(d)))] < 0:
        d = -d
    extent = (0.0, 0.0)
    if len(P_inliers):
        t = (P_inliers - a) @ d
        a = a + float(np.mean(t)) * d
        t = t - np.mean(t)
        extent = (float(t.min()), float(t.max()))
    return a, d, extent


def cylinder_pose(fit: CylinderFit | CylinderAxis) -> NDArray[np.float64]:
    """``T_cloud_cylinder`` (4, 4) of a fit's axis (or of an axis): origin at ``axis.point``, z along
    ``axis.direction``, x and y completing a right-handed frame (the rotation about the axis is arbitrary for a
    cylinder).

    Raises
    ------
    ValueError
        The fit has no model.
    """
    axis = fit if isinstance(fit, CylinderAxis) else fit.axis
    if axis is None:
        raise ValueError(f"the fit has no model ({fit.message}); there is no pose to return")
    R = _frame_with_first(axis.direction)  # columns e1 = axis, e2, e3
    return make_T(np.column_stack([R[:, 1], R[:, 2], R[:, 0]]), axis.point)
