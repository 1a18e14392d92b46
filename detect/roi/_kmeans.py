"""The two K-means of ROI_shape -- on the feature histogram (ours) and per pixel with ``cv2.kmeans`` (paper) --
and the merge of clusters of one colour."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from detect._reductions import norm as _norm
from detect.roi._features import Features


class KMeans(enum.Enum):
    """How ROI_shape clusters the features.

    HISTOGRAM: ours, :func:`kmeans_histogram` (the same minimiser on the feature histogram; cost independent of
    the image size). PIXELS: the paper's, :func:`kmeans_pixels` (``cv2.kmeans`` on every pixel).
    """

    HISTOGRAM = "histogram"
    PIXELS = "pixels"


@dataclass(frozen=True)
class ClusterOptions:
    """Options of the K-means and of the cluster merge (distances in feature units, see :class:`Features`).

    Defaults: ours, tuned on: table2 seed 0 and the 46 EUVP photos; the paper's variant is
    ``method=KMeans.PIXELS, k=3, merge_colour=0`` (``scripts/bench_detect.py``).

    Attributes
    ----------
    method : KMeans
    k : int
        Clusters, 2..16.
    max_iter : int
        Lloyd iterations.
    tol : float
        Feature units: stop when no centre moves more (a residual level is 0.5 units wide).
    seed : int
        Seed of the k-means++ initialisation.
    merge_colour : float
        Feature units: the union of clusters whose colour centres chain within it is tested too (0: off, as the
        paper).
    """

    method: KMeans = KMeans.HISTOGRAM
    k: int = 5
    max_iter: int = 20
    tol: float = 0.5
    seed: int = 0
    merge_colour: float = 20.0

    def __post_init__(self) -> None:
        if not 2 <= self.k <= 16:
            raise ValueError(f"k must be in 2..16, got {self.k}")


def cluster(feat: Features, options: ClusterOptions | None = None) -> tuple[NDArray[np.int32], NDArray]:
    """K-means by ``options.method``: :func:`kmeans_histogram` or :func:`kmeans_pixels`."""
    opt = options or ClusterOptions()
    return (kmeans_histogram if opt.method is KMeans.HISTOGRAM else kmeans_pixels)(feat, opt)


def _codes(F: NDArray[np.uint8], levels: tuple[int, ...]) -> NDArray[np.int32]:
    """The histogram bin of each feature vector, ``F`` (..., D) uint8 -> (...) int32 (row-major over ``levels``)."""
    code = F[..., 0].astype(np.int32)
    for d in range(1, len(levels)):
        code *= levels[d]
        code += F[..., d]
    return code


def kmeans_histogram(feat: Features, options: ClusterOptions | None = None) -> tuple[NDArray[np.int32], NDArray]:
    """K-means on the feature histogram, labels mapped back by table lookup (ours).

    The features are quantized, so Lloyd's algorithm on the occupied bins with the bin counts as weights
    minimises the same pixel-weighted within-cluster sum of squares as per-pixel K-means over them. Seeding:
    the most common bin, then k-means++ from ``np.random.default_rng(options.seed)``; circular features
    (hue) wrap, their centres are circular means.

    Parameters
    ----------
    feat : Features
        Only ``feat.salient`` pixels are clustered when it is set.
    options : ClusterOptions
        ``k``, ``max_iter``, ``tol``, ``seed``.

    Returns
    -------
    labels : (H, W) int32
        Cluster per pixel, -1 for pixels not clustered.
    centres : (k', D) float64
        Feature units; ``k' = min(k, occupied bins)``.
    """
    opt = options or ClusterOptions()
    shape = feat.F.shape[:2]
    rows = feat.F.reshape(-1, feat.F.shape[2])
    # Only the clustered pixels' bins are needed (a tenth of the frame or less when ``salient`` is set).
    picked = None if feat.salient is None else np.flatnonzero(feat.salient)
    sel = _codes(rows if picked is None else rows[picked], feat.levels)
    total_bins = int(np.prod(feat.levels))
    counts = np.bincount(sel, minlength=total_bins)
    if not counts.any():
        return np.full(shape, -1, np.int32), np.zeros((1, len(feat.levels)))
    occupied = np.flatnonzero(counts)
    weights = counts[occupied].astype(np.float64)
    X = np.stack(np.unravel_index(occupied, feat.levels), axis=1).astype(np.float64) * np.asarray(feat.scale)
    spec = zip(feat.levels, feat.scale, feat.circular, strict=True)
    period = np.array([lv * sc if c else np.inf for lv, sc, c in spec])
    circ = np.isfinite(period)
    D = X.shape[1]

    def sqdist(c: NDArray) -> NDArray:
        """Squared distances (N, m) from every bin to each of the m centres ``c`` (m, D), summed over the
        features in order (one (N, m) plane at a time: no (N, m, D) temporary)."""
        out = np.zeros((len(X), len(c)))
        for dim in range(D):
            diff = X[:, dim, None] - c[None, :, dim]
            if circ[dim]:
                diff = np.abs(diff, out=diff)
                diff = np.minimum(diff, period[dim] - diff, out=diff)
            out += np.multiply(diff, diff, out=diff)
        return out

    k = min(opt.k, len(occupied))
    rng = np.random.default_rng(opt.seed)
    centres = np.empty((k, D))
    centres[0] = X[np.argmax(weights)]  # start at the most common feature (the background)
    d2 = sqdist(centres[:1])[:, 0]
    for j in range(1, k):  # k-means++ seeding, pixel-weighted
        p = weights * d2
        tot = p.sum()
        if tot > 0:
            # The weighted draw by the inverse CDF of one uniform number (what rng.choice(p=...) does, without
            # its argument checks, a third of this function's time).
            cdf = np.cumsum(p / tot)
            cdf /= cdf[-1]
            idx = int(cdf.searchsorted(rng.random(), side="right"))
        else:
            idx = j % len(X)
        centres[j] = X[idx]
        d2 = np.minimum(d2, sqdist(centres[j : j + 1])[:, 0])
    assign = np.full(len(X), -1, np.int64)
    for _ in range(opt.max_iter):
        new = np.argmin(sqdist(centres), axis=1)
        if np.array_equal(new, assign):
            break
        assign = new
        previous = centres.copy()
        mass = np.bincount(assign, weights=weights, minlength=k)
        ok = mass > 0
        for dim in range(D):
            if circ[dim]:
                # Circular mean for hue: average unit vectors (the wrap at 180 must not pull centres to 90).
                ang = X[:, dim] * (2 * np.pi / period[dim])
                sn = np.bincount(assign, weights=weights * np.sin(ang), minlength=k)
                cs = np.bincount(assign, weights=weights * np.cos(ang), minlength=k)
                centres[ok, dim] = (np.arctan2(sn[ok], cs[ok]) % (2 * np.pi)) * period[dim] / (2 * np.pi)
            else:
                sums = np.bincount(assign, weights=weights * X[:, dim], minlength=k)
                centres[ok, dim] = sums[ok] / mass[ok]
        if np.max(np.abs(centres - previous)) < opt.tol:
            assign = np.argmin(sqdist(centres), axis=1)
            break
    lut = np.zeros(total_bins, np.int32)
    lut[occupied] = assign
    if feat.salient is None:
        return lut[sel].reshape(shape), centres
    labels = np.full(shape, -1, np.int32)
    labels.ravel()[picked] = lut[sel]  # only the salient pixels were clustered
    return labels, centres


def kmeans_pixels(feat: Features, options: ClusterOptions | None = None) -> tuple[NDArray[np.int32], NDArray]:
    """The paper's K-means: ``cv2.kmeans`` on every pixel's feature vector.

    Features as (N, D) float32 in feature units, Euclidean (hue treated as linear, as a generic K-means does),
    k-means++ seeding. ``cv2.kmeans`` draws its seeds from OpenCV's global RNG, reseeded here with
    ``options.seed`` for reproducible results (nothing else of ours uses that RNG).

    Returns
    -------
    labels : (H, W) int32
        Cluster per pixel, -1 for pixels not clustered (``feat.salient``).
    centres : (k, D) float64
        Feature units.
    """
    opt = options or ClusterOptions()
    H, W, D = feat.F.shape
    X = (feat.F.reshape(-1, D).astype(np.float32)) * np.asarray(feat.scale, np.float32)
    cv2.setRNGSeed(opt.seed)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, opt.max_iter, 0.1)
    if feat.salient is None:
        _, labels, centres = cv2.kmeans(X, opt.k, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
        return labels.reshape(H, W).astype(np.int32), centres.astype(np.float64)
    keep = feat.salient.ravel()
    out = np.full(H * W, -1, np.int32)
    if keep.sum() < opt.k:
        return out.reshape(H, W), np.zeros((1, D))
    _, lab, centres = cv2.kmeans(X[keep], opt.k, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
    out[keep] = lab.ravel()
    return out.reshape(H, W), centres.astype(np.float64)


def cluster_groups(centres: NDArray[np.float64], merge: float, circular: bool) -> list[list[int]]:
    """The clusters to test as regions: each cluster, then each set of clusters whose colour centres chain.

    Shading splits a cylinder into several gradient (or lightness) levels of one colour, which K-means
    separates; their union is the object.

    Parameters
    ----------
    centres : (k, C) float64
        Colour part of the cluster centres, feature units.
    merge : float
        Feature units; two clusters chain when their centres are within it (0: no merge).
    circular : bool
        Whether the first colour feature wraps at 180 (hue).

    Returns
    -------
    list of lists of cluster indices: ``[[0], ..., [k - 1]]`` then the merged sets of more than one.
    """
    k = len(centres)
    groups = [[c] for c in range(k)]
    if merge <= 0 or k < 2:
        return groups
    parent = list(range(k))

    def find(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(k):
        for j in range(i + 1, k):
            diff = np.abs(centres[i] - centres[j])
            if circular:
                diff = np.minimum(diff % 180.0, 180.0 - diff % 180.0)
            if float(_norm(diff)) <= merge:
                parent[find(i)] = find(j)
    merged: dict[int, list[int]] = {}
    for i in range(k):
        merged.setdefault(find(i), []).append(i)
    groups += [m for m in merged.values() if len(m) > 1]
    return groups
