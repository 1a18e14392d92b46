"""Sub-pixel silhouette lines on the full-resolution image and the checks they must pass (ours; the paper takes
the Hough lines as they are).

A line ``(a, b, c)`` is normalised (``a^2 + b^2 = 1``, :func:`detect.geometry.normalize_line`) and oriented with
the target on its positive side; pixels ``(u, v)`` = (col, row).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from detect._reductions import median, norms
from detect._reductions import norm as _norm
from detect.geometry import check_lines

__all__ = [
    "LineFit",
    "RefineOptions",
    "SilhouetteChecks",
    "passes_checks",
    "refine_line",
    "refine_lines",
    "refine_silhouette",
    "silhouette_quality",
    "straight_edges",
    "straighten_silhouette",
]


@dataclass(frozen=True)
class RefineOptions:
    """Options of :func:`refine_silhouette` (tuned on: table2 seed 0, the rocking sequences and the drawn
    sub-pixel pipes of tests/test_detect_pipeline.py).

    Attributes
    ----------
    search_px : float
        Full-resolution px, half-width of the first (wide) pass across each line: the working-resolution lines
        may be pixels off.
    halfwidth_px : float
        Full-resolution px, half-width of the second (narrow) pass.
    samples : int
        Profiles per line, averaged in ``groups`` consecutive runs (noise and marine snow average out).
    groups : int
        Runs; each gives one edge point.
    max_shift_px : float
        Working-resolution px a refined line may move from the segmented region's edge before it is redone
        with the narrow window only (it latched onto another edge: seabed texture).
    """

    search_px: float = 12.0
    halfwidth_px: float = 4.0
    samples: int = 48
    groups: int = 12
    max_shift_px: float = 6.0


@dataclass(frozen=True)
class SilhouetteChecks:
    """Thresholds of :func:`passes_checks` on the refined lines: a real cylinder's two lines are sharp,
    straight, well supported and nearly parallel (tuned on: table2 seed 0 and the 46 EUVP photos).

    Attributes
    ----------
    min_support : float
        Share of the profile runs with an edge.
    max_rms_px : float
        px, spread of the edge points about their line.
    min_edge_contrast : float
        Median colour step across the edge (BGR distance).
    max_line_angle_deg : float
        Angle between the two lines (perspective makes a cylinder's sides converge by a few degrees at most).
    min_width_px : float
        Full-resolution px between the lines: the mono distance ``d = r / sin(half-angle)`` (Eq. 2) loses ~10 %
        per 0.5 px of edge error at 10 px, and the straight-sided patches of real reef photos that pass the
        shape test are 5-9 px wide.
    max_contrast_cv : float
        Largest robust relative spread of the colour step along either line (:class:`LineFit`): an object's
        silhouette keeps its contrast along its length; the straight boundary of a colour patch on a turtle's
        shell or a ray's fin does not.
    """

    min_support: float = 0.6
    max_rms_px: float = 3.0
    min_edge_contrast: float = 2.0
    max_line_angle_deg: float = 8.0
    min_width_px: float = 10.0
    max_contrast_cv: float = 0.8


@dataclass(frozen=True)
class LineFit:
    """A refined silhouette line.

    Attributes
    ----------
    line : (3,) float64
        Normalised, same orientation as the input line.
    support : float
        Share of the profile runs with an edge.
    rms_px : float
        px, spread of the edge points about the line.
    contrast : float
        Median colour step across the edge (BGR distance, 0..441).
    contrast_cv : float
        Its robust relative spread along the line (1.4826 MAD / median).
    """

    line: NDArray[np.float64]
    support: float
    rms_px: float
    contrast: float
    contrast_cv: float = float("inf")


def refine_line(
    image: NDArray[np.uint8],
    line: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    halfwidth_px: float,
    samples: int = RefineOptions.samples,
    groups: int = RefineOptions.groups,
) -> LineFit:
    """:func:`refine_lines` for one (3,) line."""
    return refine_lines(image, np.asarray(line, dtype=np.float64)[None, :], span, halfwidth_px, samples, groups)[0]


def refine_lines(
    image: NDArray[np.uint8],
    lines: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    halfwidth_px: float,
    samples: int = RefineOptions.samples,
    groups: int = RefineOptions.groups,
) -> list[LineFit]:
    """Sub-pixel refinement of silhouette lines on a (H, W) or (H, W, 3) uint8 image.

    Colour profiles across each line (step 0.25 px, +-``halfwidth_px``) are read by bilinear interpolation at
    ``samples`` points along the central 80 % of ``span`` (the caps' silhouette is not on the line) and
    averaged in ``groups`` consecutive runs. In each run the distance of the colour to the object's own
    colour (2-4 px inside the line) rises from ~0 inside to the background's level outside; the edge is its
    steepest rise (parabolic sub-sample peak), which stays on the true edge when forward scatter blurs it
    symmetrically and ignores texture edges of the background (whose colours are all far from the object's).
    A Huber line fit through the edge points gives the new line (same orientation). One profile read serves
    all the lines; each line's result is the same as on its own.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8
    lines : (L, 3) float64
        Normalised lines, the target on their positive side.
    span : two (2,) pixels
        On the target's axis, bounding its length.
    halfwidth_px : float
        px, profile half-width.
    samples, groups : int
        Profiles per line and runs they are averaged in.

    Returns
    -------
    list of L LineFit
        A line with fewer than 3 edges keeps its input line, with ``rms_px`` inf.
    """
    lines = np.asarray(lines, dtype=np.float64).reshape(-1, 3)
    L = len(lines)
    offsets, base, N, mean, cnt, okg, m = _run_profiles(image, lines, span, halfwidth_px, samples, groups)
    G = groups
    n_off = len(offsets)
    inner_sel = (offsets >= 2.0) & (offsets <= 4.0)  # the object's own colour, just inside the edge
    inner = mean[:, :, inner_sel].mean(axis=2)  # (L, G, C)
    dist = norms(mean - inner[:, :, None, :])  # (L, G, O)
    deriv = -np.diff(dist, axis=2)  # > 0 where the distance drops going inwards
    j = np.argmax(deriv, axis=2)  # (L, G)
    li, gi = np.arange(L)[:, None], np.arange(G)[None, :]  # index (L, G) by broadcasting, as a meshgrid would
    valid = (cnt >= max(2, m // 2)) & (j > 0) & (j < n_off - 2) & (deriv[li, gi, j] > 0)
    jc = np.clip(j, 1, n_off - 3)
    frac = _parabolic_peak(deriv[li, gi, jc - 1], deriv[li, gi, jc], deriv[li, gi, jc + 1])
    off = offsets[0] + 0.25 * (jc + 0.5 + frac)  # deriv[j] sits between samples j and j + 1
    centres = _run_centres(base, okg, cnt)
    P = centres + off[..., None] * N[:, None, :]  # (L, G, 2)
    csum = np.cumsum(dist, axis=2)
    upto = np.maximum(jc - 2, 1)
    steps = csum[li, gi, upto - 1] / upto  # mean distance outside the edge: the colour step
    fits = []
    for k in range(L):
        v = valid[k]
        support = float(v.sum()) / G
        if v.sum() < 3:
            fits.append(LineFit(lines[k].copy(), support, np.inf, 0.0))
        else:
            fits.append(_fit_points(P[k][v], N[k], support, steps[k][v]))
    return fits


# Half-width of the two windows whose mean colours are compared across an edge: 8 samples of 0.25 px = 2 px (ours;
# tuned on: the lab-cell wrist views in air and under water, table2 seed 0). Wider smooths over the fine
# texture of seabed and pipe; narrower follows the noise.
_STEP_HALF = 8


def _step_response(mean: NDArray[np.float32]) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
    """The colour step across each boundary of averaged profiles ``mean`` (L, G, O, C): the distance between
    the mean colours of the ``_STEP_HALF`` samples on either side, (L, G, X), and the boundaries' positions
    (X,) in samples (boundary ``x`` lies between samples ``x - 1`` and ``x``, position ``x - 0.5``).

    The step of a symmetric blurred edge peaks at its centre, whatever the blur and whichever side is darker,
    so neither the object's nor the background's colour needs to be known first.
    """
    k = _STEP_HALF
    cs = np.concatenate([np.zeros_like(mean[:, :, :1]), np.cumsum(mean, axis=2, dtype=np.float64)], axis=2)
    x = np.arange(k, mean.shape[2] - k + 1)
    inner = (cs[:, :, x + k] - cs[:, :, x]) / k
    outer = (cs[:, :, x] - cs[:, :, x - k]) / k
    return norms(inner - outer).astype(np.float32), x - 0.5


def _straightest_edge(step: NDArray[np.float32], ok: NDArray[np.bool_], max_drift: float) -> NDArray[np.int64]:
    """The boundary index (L, G) per run of the straight path through the runs of largest summed ``step``
    (L, G, X), drifting at most ``max_drift`` samples from the first run to the last; runs not ``ok`` do not
    count.

    A silhouette is one straight edge over the whole visible length; a seabed or texture edge is strong in a
    few runs only, so the sum over all runs along a straight path picks the silhouette even when the input line
    is pixels off it and leans.
    """
    L, G, X = step.shape
    g = np.arange(G) - 0.5 * (G - 1)
    lim = int(min(max_drift, X // 2))
    drift = np.arange(-lim, lim + 1, 4)  # samples (1 px steps) between the first and the last run
    shift = np.rint(drift[:, None] * g[None, :] / max(G - 1, 1)).astype(int)  # (D, G)
    pad = int(np.abs(shift).max(initial=0))
    padded = np.zeros((L, G, X + 2 * pad), dtype=np.float32)
    padded[:, :, pad : pad + X] = step * ok[..., None]
    idx = pad + np.arange(X)[None, None, :] + shift[:, :, None]  # (D, G, X)
    total = padded[:, np.arange(G)[None, :, None], idx].sum(axis=2)  # (L, D, X)
    flat = np.argmax(total.reshape(L, -1), axis=1)
    di, xi = np.unravel_index(flat, total.shape[1:])
    return np.clip(xi[:, None] + shift[di], 0, X - 1)


def _parabolic_peak(ym: NDArray, y0: NDArray, yp: NDArray) -> NDArray[np.float64]:
    """Sub-sample offset, in samples, of the vertex of the parabola through (-1, ym), (0, y0), (1, yp); 0 where
    it does not open downwards (no peak)."""
    den = ym - 2 * y0 + yp
    return np.where(den < 0, 0.5 * (ym - yp) / np.where(den < 0, den, -1.0), 0.0)


def _run_centres(base: NDArray, okg: NDArray, cnt: NDArray) -> NDArray[np.float64]:
    """(L, G, 2) px, the mean of each run's sample points on the picture: ``base`` (L, >= G m, 2), ``okg``
    (L, G, m) float32 (1 on the picture), ``cnt`` (L, G) its sums."""
    L, G, m = okg.shape
    return (base[:, : G * m].reshape(L, G, m, 2) * okg[..., None]).sum(axis=2) / np.maximum(cnt, 1)[..., None]


def straight_edges(
    image: NDArray[np.uint8],
    lines: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    halfwidth_px: float,
    samples: int = RefineOptions.samples,
    groups: int = RefineOptions.groups,
    min_gain: float = 1.0,
    reference: NDArray[np.int64] | None = None,
) -> tuple[list[LineFit], NDArray[np.float64], NDArray[np.float64]]:
    """Each line moved to the strongest straight colour step within ``halfwidth_px`` of it, that step's strength
    and the strength of the step along the line itself.

    The profiles are read as in :func:`refine_lines`; in each run the colour step across every boundary is the
    distance between the mean colours of the 2 px on either side (it peaks at the centre of a symmetric blurred
    edge, whichever side is darker, and needs neither the object's nor the background's colour). The straight
    path through the runs of largest summed step (leaning up to 2.5 deg off the input) is the silhouette: a
    seabed or texture edge is strong in a few runs only. Each run then keeps its own strongest step within 2 px
    of that path (sub-sample parabolic peak; none on the window's border: a fish, a weed), and a Huber line is
    fitted through them as in :func:`refine_lines`.

    Parameters
    ----------
    image, lines, span, halfwidth_px, samples, groups
        As :func:`refine_lines`.
    min_gain : float
        A path is of use only when its summed step exceeds ``min_gain`` times the step along the line
        ``reference[k]`` (default: the line itself); a line whose runs' largest steps sum to no more is left as it
        is (its fit is its input line with ``rms_px`` inf, ``path_step`` its ``line_step``) without the search.
    reference : (L,) int, optional

    Returns
    -------
    fits : list of L LineFit
        ``contrast`` is the median step (BGR distance of the 2 px means); a line with fewer than 3 edges keeps
        its input line, with ``rms_px`` inf.
    path_step, line_step : (L,) float64
        The step summed over the runs along the straight path found, and along the input line (within 0.5 px of
        it); the path's is the larger.
    """
    lines = np.asarray(lines, dtype=np.float64).reshape(-1, 3)
    L = len(lines)
    offsets, base, N, mean, cnt, okg, m = _run_profiles(image, lines, span, halfwidth_px, samples, groups)
    G = groups
    t = np.linspace(0.1, 0.9, samples)
    p0, p1 = (np.asarray(p, dtype=np.float64) for p in span)
    step, xb = _step_response(mean)  # (L, G, X) colour step at the boundaries xb (X,) between samples
    okr = cnt >= max(2, m // 2)
    # The runs' centres lie (t[-m] - t[0]) |span| apart along the line: the straight path may lean by the input
    # line's angular error, 2.5 deg at most (the working-resolution lines are a few tenths of a degree off).
    extent = (t[(G - 1) * m] - t[0]) * float(np.linalg.norm(p1 - p0))
    X = step.shape[2]
    x0 = int(np.argmin(np.abs(offsets[0] + 0.25 * xb)))  # the boundary on the input line
    on_line = step[:, :, np.clip(x0 + np.arange(-2, 3), 0, X - 1)].max(axis=2)  # (L, G) within 0.5 px of it
    total_line = (on_line * okr).sum(axis=1)
    # No straight path sums more than the runs' largest steps: lines that cannot gain enough stay.
    ref = np.arange(L) if reference is None else np.asarray(reference)
    search = (step.max(axis=2) * okr).sum(axis=1) > min_gain * total_line[ref]
    total_path = total_line.copy()
    fits = [LineFit(ln.copy(), 0.0, np.inf, 0.0) for ln in lines]
    if not search.any():
        return fits, total_path.astype(np.float64), total_line.astype(np.float64)
    sel = np.flatnonzero(search)
    path = _straightest_edge(step[sel], okr[sel], 4.0 * extent * np.tan(np.radians(2.5)))
    li, gi = sel[:, None], np.arange(G)[None, :]  # index (L', G) by broadcasting, as a meshgrid would
    # Each run's own strongest step within +-2 px of the straight edge, then a parabolic sub-sample peak; a run
    # whose strongest step there lies on the window's border has no edge of its own (a fish, a weed).
    win = np.arange(-8, 9)
    cand = np.clip(path[..., None] + win, 0, X - 1)  # (L', G, 17)
    jw = np.argmax(np.take_along_axis(step[sel], cand, axis=2), axis=2)
    j = np.take_along_axis(cand, jw[..., None], axis=2)[..., 0]
    jc = np.clip(j, 1, X - 2)
    y0 = step[li, gi, jc]
    frac = _parabolic_peak(step[li, gi, jc - 1], y0, step[li, gi, jc + 1])
    off = offsets[0] + 0.25 * (xb[jc] + frac)
    valid = okr[sel] & (jw > 0) & (jw < len(win) - 1) & (j == jc) & (y0 > 0)
    centres = _run_centres(base[sel], okg[sel], cnt[sel])
    P = centres + off[..., None] * N[sel, None, :]  # (L', G, 2)
    total_path[sel] = (step[li, gi, path] * okr[sel]).sum(axis=1)
    for i, k in enumerate(sel):
        v = valid[i]
        support = float(v.sum()) / G
        if v.sum() >= 3:  # y0: the colour step across the edge (BGR distance of the 2 px either side)
            fits[k] = _fit_points(P[i][v], N[k], support, y0[i][v])
    return fits, total_path.astype(np.float64), np.minimum(total_line, total_path).astype(np.float64)


def _run_profiles(
    image: NDArray[np.uint8],
    lines: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    halfwidth_px: float,
    samples: int,
    groups: int,
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, int]:
    """The colour profiles across the lines (L, 3) (:func:`refine_lines`), averaged in ``groups`` runs:
    ``(offsets (O,) px, base points (L, S, 2), normals (L, 2), run means (L, G, O, C), samples per run (L, G),
    in-image mask per profile (L, G, m) float32, m profiles per run)``."""
    L = len(lines)
    N = lines[:, :2]  # (L, 2) normals
    p0, p1 = (np.asarray(p, dtype=np.float64) for p in span)
    t = np.linspace(0.1, 0.9, samples)
    base = p0[None, :] + t[:, None] * (p1 - p0)[None, :]
    base = np.stack([base - (base @ ln[:2] + ln[2])[:, None] * ln[None, :2] for ln in lines])  # (L, S, 2) on each line
    offsets = np.arange(-halfwidth_px, halfwidth_px + 1e-9, 0.25)
    # The sample grid base + offset * normal (L, S, O), one coordinate at a time (the same sums as one 4-D grid).
    gu = base[:, :, None, 0] + offsets[None, None, :] * N[:, None, None, 0]
    gv = base[:, :, None, 1] + offsets[None, None, :] * N[:, None, None, 1]
    H, W = image.shape[:2]
    ok = ((gu >= 0) & (gu <= W - 1) & (gv >= 0) & (gv <= H - 1)).all(axis=2)
    n_off = len(offsets)
    prof = cv2.remap(
        image,
        gu.reshape(L * samples, n_off).astype(np.float32),
        gv.reshape(L * samples, n_off).astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    ).astype(np.float32)
    C = 1 if prof.ndim == 2 else prof.shape[2]
    prof = prof.reshape(L, samples, n_off, C)
    m = samples // groups
    G = groups
    okg = ok[:, : G * m].reshape(L, G, m).astype(np.float32)
    cnt = okg.sum(axis=2)  # (L, G)
    runs = prof[:, : G * m].reshape(L, G, m, n_off, C)
    if not okg.all():  # profiles off the image do not count (when all count, x 1.0 changes nothing)
        runs = runs * okg[..., None, None]
    mean = runs.sum(axis=2) / np.maximum(cnt, 1)[..., None, None]  # (L, G, O, C)
    return offsets, base, N, mean, cnt, okg, m


def _fit_points(P: NDArray[np.float64], n: NDArray[np.float64], support: float, steps: NDArray) -> LineFit:
    """The LineFit of edge points P (G, 2) with colour steps (G,); the line's normal keeps the side of ``n``."""
    # Huber line fit: a group that locked onto a stone or a snow flake must not tilt the line.
    vx, vy, px, py = cv2.fitLine(P.astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
    c = np.array([px, py], dtype=np.float64)
    new_n = np.array([-vy, vx], dtype=np.float64)
    new_n /= _norm(new_n)
    if new_n @ n < 0:
        new_n = -new_n
    new = np.array([new_n[0], new_n[1], -(new_n @ c)])
    res = P @ new[:2] + new[2]
    med = float(median(steps))
    # Spread of the colour step along the line: an object's silhouette keeps its contrast, the boundary of
    # a texture patch or of a shading gradient does not.
    cv = float(1.4826 * median(np.abs(steps - med)) / max(med, 1e-9))
    return LineFit(new, support, float(np.sqrt(np.mean(res * res))), med, cv)


def refine_silhouette(
    image: NDArray[np.uint8],
    lines: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    work_scale: float,
    options: RefineOptions | None = None,
) -> list[LineFit]:
    """Both silhouette lines of a candidate: a wide pass, then a narrow one around its result.

    A line that moved more than ``max_shift_px`` (working resolution) from its input latched onto another edge
    (seabed texture) and is redone with the narrow window only.

    Parameters
    ----------
    image : (H, W, 3) uint8
        Full resolution.
    lines : (2, 3) float64
        The candidate's lines in full-resolution pixels, the target on their positive side.
    span : two (2,) pixels
        The ends of the candidate's rectangle on its axis.
    work_scale : float
        Working-resolution width / full-resolution width.

    Returns
    -------
    list of 2 LineFit

    Raises
    ------
    ValueError
        ``lines`` not two finite image lines.
    """
    check_lines(lines)
    opt = options or RefineOptions()
    args = (opt.samples, opt.groups)
    p0, p1 = (np.asarray(p, dtype=np.float64) for p in span)
    centre_h = np.array([*(0.5 * (p0 + p1)), 1.0])
    wide = refine_lines(image, lines, span, opt.search_px, *args)
    fits = refine_lines(image, np.stack([f.line for f in wide]), span, opt.halfwidth_px, *args)
    for k, ln in enumerate(lines):
        if abs(fits[k].line @ centre_h - ln @ centre_h) > opt.max_shift_px / work_scale:
            fits[k] = refine_line(image, ln, span, opt.halfwidth_px, *args)
    return fits


def straighten_silhouette(
    image: NDArray[np.uint8],
    lines: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    search_px: float = RefineOptions.search_px,
    min_gain: float = 1.5,
    samples: int = 24,
    groups: int = RefineOptions.groups,
) -> NDArray[np.float64] | None:
    """The refined lines (2, 3) of a detection, each moved inwards to the strongest straight colour step within
    ``search_px`` of it (:func:`straight_edges`) when that step, summed over the visible length, is ``min_gain``
    times the one along the line; None when no line moves.

    :func:`refine_lines` places an edge where the colour leaves the object's colour measured 2-4 px inside the
    line; when the working-resolution line lay outside the body, that colour was the background's and the line
    stays on the background's texture (in the lab cell's wrist views 5-16 px out, leaning up to 1.7 deg). A
    moved line then follows the straight edge while it gets any stronger (it may lean off the first window).

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8
    lines : (2, 3) float64
        Normalised refined lines, the target on their positive side.
    span : two (2,) pixels
        On the target's axis, bounding its length.
    search_px : float
        px, half-width of the search.
    min_gain : float
        Tuned on: the lab-cell wrist views with a shaded side, whose lines outside the body gain 2.0-4.0 and
        lines on the edge 1.0-1.1.
    samples, groups : int
        As :func:`refine_lines` (two profiles per run suffice here: the straight path averages over all runs).

    Raises
    ------
    ValueError
        ``lines`` not two finite image lines.
    """
    lines = check_lines(lines)
    args = (samples, groups)
    centre_h = np.array([*(0.5 * (np.asarray(span[0], dtype=np.float64) + np.asarray(span[1], dtype=np.float64))), 1.0])
    out = np.array(lines, dtype=np.float64)
    moved = np.zeros(2, bool)
    for _ in range(3):
        gain_min = 1.01 if moved.any() else min_gain  # once moved, a line follows any stronger path
        straight, path_step, line_step = straight_edges(image, out, span, search_px, *args, gain_min)
        gain = np.where(line_step > 0, path_step / np.maximum(line_step, 1e-9), np.where(path_step > 0, np.inf, 1.0))
        new = np.stack([st.line for st in straight])
        ok = np.array([np.isfinite(st.rms_px) for st in straight])
        # Inwards only (towards the target): a line outside the body lies on the background; beyond a shaded limb
        # the stronger edge is the cast shadow's, not the body's.
        ok &= new @ centre_h < lines @ centre_h
        take = ok & np.where(moved, gain > 1.01, gain >= min_gain)
        if not take.any():
            break
        out[take] = new[take]
        moved |= take
    return out if moved.any() else None


def silhouette_quality(fits: list[LineFit], centre_uv: NDArray[np.float64]) -> dict[str, float]:
    """The values :func:`passes_checks` tests, from the two refined lines of a candidate.

    Returns ``{"support": min, "rms_px": max, "contrast": min, "contrast_cv": max, "angle_deg": between the
    lines, "width_px": sum of the distances of ``centre_uv`` (2,) to the lines}``.
    """
    lines = np.stack([f.line for f in fits])
    cos = abs(float(lines[0, :2] @ lines[1, :2]))
    centre_h = np.array([*centre_uv, 1.0])
    return {
        "support": min(f.support for f in fits),
        "rms_px": max(f.rms_px for f in fits),
        "contrast": min(f.contrast for f in fits),
        "contrast_cv": max(f.contrast_cv for f in fits),
        "angle_deg": float(np.degrees(np.arccos(min(cos, 1.0)))),
        "width_px": float(sum(abs(ln @ centre_h) for ln in lines)),
    }


def passes_checks(quality: dict[str, float], checks: SilhouetteChecks | None = None) -> bool:
    """Whether the :func:`silhouette_quality` values pass every :class:`SilhouetteChecks` threshold."""
    c = checks or SilhouetteChecks()
    return (
        quality["support"] >= c.min_support
        and quality["rms_px"] <= c.max_rms_px
        and quality["contrast"] >= c.min_edge_contrast
        and quality["angle_deg"] <= c.max_line_angle_deg
        and quality["width_px"] >= c.min_width_px
        and quality["contrast_cv"] <= c.max_contrast_cv
    )
