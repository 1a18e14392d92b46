"""The target's extent across its two silhouette lines from the floor-line residual (ours), and the band mask
between two lines.

Image formation (Akkaynak-Treibitz; in air the veil is 0): a pixel is ``V + s A`` with the veil ``V`` and the
albedo-times-transmission ``A`` of the surface, and its illumination ``s``. Beside the target, lit floor,
textured floor and the target's cast shadow all lie on the floor's colour line ``V + s A_floor``; the target
does not, on its lit and on its shadowed side alike. A pipe's shadowed half beside its own floor shadow is
segmented as one dark band, its lit half alone as another: the residual off the floor line shows where the
body really ends.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from detect._reductions import median, norms
from detect.geometry import check_lines
from detect.silhouette import RefineOptions, straighten_silhouette

__all__ = ["BodyExtentOptions", "band_mask", "body_extent_lines"]


@dataclass(frozen=True)
class BodyExtentOptions:
    """Options of :func:`body_extent_lines` (tuned on: table2 seed 0, the rocking sequences and the lab-cell
    wrist views with a shaded side).

    Attributes
    ----------
    level : float
        Share of the way from the floor's residual to the body's maximum under which a cut between a line and
        the body's end is floor-like (0.6 of it: a cast shadow may be cut off, a pipe's own shadowed side not).
    extent_level : float
        Share of the way from the floor's residual to the body's maximum above which a sample is still body
        (lower values reach further into a shaded side but also into the turbid table2 frames' surroundings).
    edge_level : float
        Share of the step from the floor's residual to the body's residual just inside an end where the edge
        lies (0.5: the middle of a step blurred symmetrically by the optics or forward scatter).
    min_move : float
        Line widths: a line whose end lies further from it than this moves there (closer, the sub-pixel edge is
        kept).
    min_peak_sigmas : float
        Robust sigmas of the floor's residual the body's maximum must exceed, else the profile is unclear.
    min_extent, max_extent : float
        Line widths: the smallest and largest body extent (the lines may hold a pipe and its cast shadow, or
        only a fifth of the body: its lit half).
    shaded_ratio : float
        The samples beyond one line are the pipe's shaded half when they lie nearer the body's colour line than
        this share of their distance to the floor line of the other side (0.5: clearly nearer; tuned on: the
        lab-cell wrist views with a shaded side, in air and under water).
    straight_search_px : float
        Full-resolution px: after the body's extent, a line moves to the strongest straight colour step
        within this distance (:func:`detect.silhouette.straighten_silhouette`; the refinement's wide window) ...
    min_edge_gain : float or None
        ... when that step, summed over the visible length, is this many times the one along the line (tuned on:
        the lab-cell wrist views with a shaded side, whose lines outside the body gain 2.0-4.0 and lines on the
        edge 1.0-1.1); None: the lines are not moved to a straight edge.
    """

    level: float = 0.35
    extent_level: float = 0.35
    edge_level: float = 0.5
    min_move: float = 0.05
    min_peak_sigmas: float = 12.0
    min_extent: float = 0.3
    max_extent: float = 6.0
    shaded_ratio: float = 0.5
    straight_search_px: float = RefineOptions.search_px
    min_edge_gain: float | None = 1.5


def body_extent_lines(
    image: NDArray[np.uint8],
    lines: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    options: BodyExtentOptions | None = None,
) -> NDArray[np.float64] | None:
    """The target's two silhouette lines moved to its body's extent across them, measured off the floor line.

    Colour profiles across the lines (1
    px steps, the band and 1.5 widths beyond each line, 24 positions along the central 80 % of ``span``) are taken
    relative to the floor colour F (median beyond 0.6 widths outside); e is the distance to the line through F along
    the floor samples' first principal axis, median along the axis. From the inner maximum, the body extends while e
    exceeds ``extent_level`` of the way from the floor's median e to that maximum; when it runs off the profile, the
    profile is taken again ``max_extent - 1`` widths beyond each line. Each end is then placed on the step between
    body and floor, not on the strongest gradient (a shaded body's is at its terminator): ``edge_level`` of the way
    from the floor's e up to the body's e 2-4 px inside the end. A line more than ``min_move`` widths from its end
    is moved there, through that end measured in four runs along the axis (perspective makes a pipe's sides
    converge). Inwards only over floor-like colours (median e of the cut under 0.6 ``level`` of the range: a cast
    shadow, not the pipe's own shadowed side, which in the lab cell's wrist views sits at 0.28-0.30 of it). When the
    colours beyond one line lie on the body's own colour line rather than the floor's (the lines hold only the lit
    half, the shaded half continues there), the profile reaches ``max_extent - 1`` widths out on that side and the
    body extends while a colour is nearer the body's colour line than the floor's. Last, a line the body's extent
    left where it was and that lies beside a much stronger straight edge moves onto it
    (:func:`detect.silhouette.straighten_silhouette`, ``min_edge_gain``).

    Parameters
    ----------
    image : (H, W, 3) uint8
        BGR, full resolution.
    lines : (2, 3) float64
        Normalised lines, the target on their positive side.
    span : two (2,) pixels
        On the target's axis, bounding its length.
    options : BodyExtentOptions

    Returns
    -------
    (2, 3) float64 or None
        The lines, or None when nothing moves (with an unclear profile -- maximum under ``min_peak_sigmas``
        robust sigmas of the floor, or an extent outside ``min_extent``-``max_extent`` line widths -- only the
        straight-edge move is made).

    Raises
    ------
    ValueError
        ``lines`` not two finite image lines.
    """
    check_lines(lines)
    opt = options or BodyExtentOptions()
    body = _body_extent(image, lines, span, opt)
    if opt.min_edge_gain is None:
        return body
    # After the body's extent, and only the lines it left where they were: before it, a line on a terminator
    # would move onto the shading's steepest part inside; after it, a line it moved to a shaded limb would move
    # on to the stronger edge of the cast shadow beside it.
    out = np.array(lines if body is None else body, dtype=np.float64)
    kept = np.ones(2, bool) if body is None else np.all(np.abs(body - lines) < 1e-9, axis=1)
    straight = None
    if kept.any():
        straight = straighten_silhouette(image, out, span, opt.straight_search_px, opt.min_edge_gain)
    if straight is None or not np.any(kept & np.any(straight != out, axis=1)):
        return body
    out[kept] = straight[kept]
    return out


def _body_extent(
    image: NDArray[np.uint8], lines: NDArray[np.float64], span: tuple[NDArray, NDArray], opt: BodyExtentOptions
) -> NDArray[np.float64] | None:
    """:func:`body_extent_lines` after the straight edges: the lines moved to the body's extent, or None."""
    min_move = opt.min_move
    p0, p1 = (np.asarray(p, dtype=np.float64) for p in span)
    c = 0.5 * (p0 + p1)
    n0 = lines[0, :2] if lines[0] @ [*c, 1.0] >= 0 else -lines[0, :2]  # into the target from line 0
    d = np.array([n0[1], -n0[0]])
    half = 0.4 * abs(float((p1 - p0) @ d))
    w0, w1 = abs(float(lines[0] @ [*c, 1.0])), abs(float(lines[1] @ [*c, 1.0]))
    width = w0 + w1
    if width < 2.0:
        return None
    base = c[None, :] + np.linspace(-half, half, 24)[:, None] * d[None, :]
    # The profile reaches 1.5 widths beyond each line, the floor beyond 0.6; when the body runs off it (the lines
    # hold only a lit half), once more (max_extent - 1) widths out, the floor in the outer 0.9 widths.
    for reach in (1.5 * width, max(1.5 * width, (opt.max_extent - 1.0) * width)):
        offs = np.arange(-w0 - reach, w1 + reach + 0.5, 1.0)
        outer = (offs < -w0 - reach + 0.9 * width) | (offs > w1 + reach - 0.9 * width)
        prof = _profiles(image, base, n0, offs)
        e_all, e_floor, sigma = _floor_residual(prof, outer)
        e = median(e_all, axis=0)
        inside = np.flatnonzero((offs > -w0) & (offs < w1))
        k0 = int(inside[np.argmax(e[inside])])
        if e[k0] < e_floor + opt.min_peak_sigmas * sigma:
            return None
        lvl = e_floor + opt.extent_level * (e[k0] - e_floor)

        ends = _end(e, offs, k0, lvl, e_floor, opt.edge_level, -1), _end(e, offs, k0, lvl, e_floor, opt.edge_level, 1)
        if None not in ends:
            break
    else:
        return None
    a, b = ends
    if not opt.min_extent * width <= b - a <= opt.max_extent * width:
        return None
    walk_all = None
    shaded = _shaded_side(prof[::2], offs, a, b, outer, opt.shaded_ratio)  # every other position: colours only
    if shaded and reach < (opt.max_extent - 1.0) * width:
        # The lines hold only the lit half: beyond the terminator the pipe's shaded half lies on the body's own
        # colour line, not the floor's. Its floor is further out on that side (the cast shadow, the floor beyond);
        # the body there is where a colour is nearer the body's colour line than the floor's.
        body = _colour_line(prof[:, (offs >= a + 0.15 * (b - a)) & (offs <= b - 0.15 * (b - a))])
        far = (opt.max_extent - 1.0) * width
        lo, hi = (far, reach) if shaded < 0 else (reach, far)
        offs = np.arange(-w0 - lo, w1 + hi + 0.5, 1.0)
        outer = (offs < -w0 - lo + 0.9 * width) | (offs > w1 + hi - 0.9 * width)
        prof = _profiles(image, base, n0, offs)
        e_all, e_floor, sigma = _floor_residual(prof, outer)
        e = median(e_all, axis=0)
        inside = np.flatnonzero((offs > -w0) & (offs < w1))
        k0 = int(inside[np.argmax(e[inside])])
        lvl = e_floor + opt.extent_level * (e[k0] - e_floor)
        e_body = _line_distance(prof, *body)
        walk_all = e_all / np.maximum(e_all + e_body, 1e-9)  # (S, O): 1 on the body's colour line, 0 on the floor's
        walk = median(walk_all, axis=0)
        ends = (
            _end(e, offs, k0, lvl, e_floor, opt.edge_level, -1, walk if shaded < 0 else None),
            _end(e, offs, k0, lvl, e_floor, opt.edge_level, 1, walk if shaded > 0 else None),
        )
        if None in ends:
            return None
        a, b = ends
        if not opt.min_extent * width <= b - a <= opt.max_extent * width:
            return None
    moved = [abs(a + w0) > min_move * width, abs(b - w1) > min_move * width]
    # A line moves inwards only over floor-like colours (a cast shadow, the background): a pipe's own shadowed
    # side is darker, so less far off the floor line, than its lit side, but not floor-like.
    cut_level = e_floor + 0.6 * opt.level * (e[k0] - e_floor)
    for k, (new_end, old_end) in enumerate(((a, -w0), (b, w1))):
        inwards = (new_end > old_end) if k == 0 else (new_end < old_end)
        if moved[k] and inwards:
            cut = (offs >= min(new_end, old_end)) & (offs <= max(new_end, old_end))
            moved[k] = bool(np.any(cut)) and float(median(e[cut])) <= cut_level
    if not any(moved):
        return None
    out = np.array(lines, dtype=np.float64)
    # A moved end is measured in four runs along the axis and a line fitted through them: perspective makes a
    # pipe's sides converge, so the old line's direction is not kept.
    along = np.linspace(-half, half, 24)
    runs = np.array_split(np.arange(24), 4)
    for k, (mv, step) in enumerate(zip(moved, (-1, 1), strict=True)):
        if not mv:
            continue
        ends_k = [
            _end(median(e_all[g], axis=0), offs, k0, lvl, e_floor, opt.edge_level, step,
                 None if walk_all is None or step != shaded else median(walk_all[g], axis=0))
            for g in runs
        ]  # fmt: skip
        if None in ends_k:
            return None
        pts = np.array([c + along[g].mean() * d + ek * n0 for g, ek in zip(runs, ends_k, strict=True)])
        vx, vy, px, py = cv2.fitLine(pts.astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
        nk = np.array([-vy, vx], dtype=np.float64) / np.hypot(vx, vy)
        if nk @ out[k, :2] < 0:
            nk = -nk
        out[k] = [nk[0], nk[1], -(nk @ [px, py])]
    return out


def _end(
    e: NDArray[np.float64],
    offs: NDArray,
    k0: int,
    lvl: float,
    e_floor: float,
    edge_level: float,
    step: int,
    walk: NDArray[np.float64] | None = None,
) -> float | None:
    """The body's end on the residual profile e (O,) at ``offs`` (O,) px, from sample k0 in direction ``step``:
    ``edge_level`` of the way from the floor's residual up to the body's 2-4 samples inside its last sample
    above ``lvl`` (or, with ``walk`` (O,), its last sample with ``walk`` above 0.5) -- the step between body and
    floor, not the strongest gradient: a shaded body's is at its terminator; None when the body runs off the
    profile."""
    j = _run_end(e if walk is None else walk, k0, step, lvl if walk is None else 0.5)
    if j is None:
        return None
    lo, hi = min(k0, j), max(k0, j)
    ins = [min(max(j - step * k, lo), hi) for k in (2, 3, 4)]
    edge = e_floor + edge_level * (float(median(e[ins])) - e_floor)
    i = _run_end(e, ins[0], step, edge)
    # With walk: no crossing up to the walk's end (j + step, inside the profile) -> the end is the walk's.
    if walk is not None and (i is None or (i - j) * step >= 1):
        return float(offs[j] + 0.5 * (offs[j + step] - offs[j]))
    if i is None:
        return None
    t = (e[i] - edge) / (e[i] - e[i + step]) if e[i] > edge else 0.0
    return float(offs[i] + t * (offs[i + step] - offs[i]))


def _run_end(x: NDArray[np.float64], k: int, step: int, level: float) -> int | None:
    """The last index of the run of samples of ``x`` (O,) above ``level`` from ``k`` in direction ``step`` (``k``
    itself when the next one is not above), or None when the run reaches the end of ``x``."""
    ahead = x[k + 1 :] if step > 0 else x[:k][::-1]
    stop = np.flatnonzero(~(ahead > level))
    return None if not len(stop) else k + step * int(stop[0])


def _profiles(image: NDArray[np.uint8], base: NDArray[np.float64], n0: NDArray[np.float64], offs: NDArray) -> NDArray:
    """Colour profiles (S, O, 3) float64 at ``base`` (S, 2) + ``offs`` (O,) ``n0`` (bilinear)."""
    gu = (base[:, None, 0] + offs[None, :] * n0[0]).astype(np.float32)  # one coordinate at a time: the same sums
    gv = (base[:, None, 1] + offs[None, :] * n0[1]).astype(np.float32)
    return cv2.remap(image, gu, gv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)


def _colour_line(samples: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The colour line of ``samples`` (..., 3): their median colour and first principal axis (unit)."""
    X = samples.reshape(-1, 3)
    F = median(X, axis=0)
    D = X - F
    return F, np.linalg.eigh(D.T @ D / max(len(D), 1))[1][:, 2]


def _line_distance(prof: NDArray[np.float64], F: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance (...) of the colours ``prof`` (..., 3) to the colour line through F along u."""
    r = prof - F
    return norms(r - (r @ u)[..., None] * u)


def _colour_distance(prof: NDArray[np.float64], F: NDArray[np.float64], w: NDArray, V: NDArray) -> NDArray[np.float64]:
    """Distance (...) of the colours ``prof`` (..., 3) to reference colours of mean F, covariance eigenvalues w
    and eigenvectors V (ascending): to their colour line when they spread along one (a floor's texture and
    shading), else to their mean (a uniform patch has no line)."""
    if w[2] > 4.0 * max(w[1], 1e-9):  # one axis of twice the spread of any other: a line
        return _line_distance(prof, F, V[:, 2])
    return norms(prof - F)


def _moments(samples: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray, NDArray]:
    """Mean (3,), covariance eigenvalues (3,) and eigenvectors (3, 3) of colours ``samples`` (..., 3)."""
    X = samples.reshape(-1, 3)
    F = X.mean(axis=0)
    D = X - F
    w, V = np.linalg.eigh(D.T @ D / max(len(D), 1))
    return F, w, V


def _shaded_side(prof: NDArray[np.float64], offs: NDArray, a: float, b: float, outer: NDArray, ratio: float) -> int:
    """-1 or +1 when the outer samples of that side of the profile (S, O, 3) lie on the body's colour line (the
    samples in ``[a, b]``) rather than on the other side's floor colours -- the lines hold a lit half and the
    pipe's shaded half continues there --, 0 otherwise. On the body's line means nearer it than ``ratio`` times
    both the distance to the other side's floor colours (:func:`_colour_distance`) and the other side's distance
    to the body's line."""
    core = (offs >= a + 0.15 * (b - a)) & (offs <= b - 0.15 * (b - a))  # clear of the colours mixed at the ends
    lo, hi = outer & (offs < a), outer & (offs > b)
    if not core.any() or not lo.any() or not hi.any():
        return 0
    Fb, _, Vb = _moments(prof[:, core])
    side = [prof[:, lo], prof[:, hi]]
    d_body = [float(median(_line_distance(x, Fb, Vb[:, 2]))) for x in side]
    near = []
    for k in range(2):
        d_floor = float(median(_colour_distance(side[k], *_moments(side[1 - k]))))
        near.append(d_body[k] < ratio * min(d_floor, d_body[1 - k]))
    if near[0] == near[1]:
        return 0
    return -1 if near[0] else 1


def _floor_residual(prof: NDArray[np.float64], outer: NDArray) -> tuple[NDArray[np.float64], float, float]:
    """Distance e (S, O) of the colour profiles ``prof`` (S, O, 3) off the floor's colour line (median colour F of
    the ``outer`` samples, their first principal axis), its floor median and robust sigma."""
    e_all = _line_distance(prof, *_colour_line(prof[:, outer]))  # (S, O) off the floor line
    e = median(e_all, axis=0)
    e_floor = float(median(e[outer]))
    sigma = max(1.4826 * float(median(np.abs(e[outer] - e_floor))), 0.3)
    return e_all, e_floor, sigma


def band_mask(lines: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """The band between two lines over the extent of ``mask`` along them.

    Parameters
    ----------
    lines : (2, 3) float64
        Normalised lines, the target on their positive side (1 px of slack outside each).
    mask : (H, W) bool
        Not empty; its extent along the direction of ``lines[0]`` bounds the band.

    Returns
    -------
    (H, W) bool, computed in the box of the band's four corners only.
    """
    bx, by, bw, bh = cv2.boundingRect(mask.view(np.uint8))
    vs, us = np.nonzero(mask[by : by + bh, bx : bx + bw])
    d = np.array([lines[0, 1], -lines[0, 0]])
    along = (us + bx) * d[0] + (vs + by) * d[1]
    a0, a1 = float(along.min()), float(along.max())
    corners = []
    for ln in lines:  # where each line meets the two axial limits (d . p = a)
        M = np.array([ln[:2], d])
        for a in (a0, a1):
            corners.append(np.linalg.solve(M, [-ln[2], a]))
    C = np.array(corners)
    H, W = mask.shape
    u0, v0 = (max(int(np.floor(v)) - 2, 0) for v in C.min(axis=0))
    u1, v1 = (int(np.ceil(v)) + 3 for v in C.max(axis=0))
    u1, v1 = min(u1, W), min(v1, H)
    out = np.zeros((H, W), bool)
    if u1 <= u0 or v1 <= v0:
        return out
    vg, ug = np.arange(v0, v1)[:, None], np.arange(u0, u1)[None, :]  # broadcast: the same sums as a grid
    axial = ug * d[0] + vg * d[1]
    band = (axial >= a0) & (axial <= a1)
    for ln in lines:
        band &= ln[0] * ug + ln[1] * vg + ln[2] >= -1.0
    out[v0:v1, u0:u1] = band
    return out
