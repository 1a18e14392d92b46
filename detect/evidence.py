"""What a cylinder's body shows between its two silhouette lines, measured on the full-resolution image (ours;
the paper ranks regions by their shape alone).

A pipe is a body *between* two edges: across each silhouette its colour steps away from what lies beyond, on
both sides, and it does so along the whole visible length. The strongest pair of straight edges in a picture
often is not such a body: the boundary of a colour patch (a plank beside its neighbours, a sand band, the shadow
line of a bar) has the body's colour on one side; an ROV part or a letterbox bar at the image edge has no
outside at all. :func:`body_evidence` reads the colour (CIELAB) in a band just inside the lines and in two
strips just outside them, in runs along the axis, and reports per run the weaker side's colour step, so an
occluded stretch (a fish, weeds) lowers the share of supporting runs but not the contrast of the rest.

:func:`valid_area` finds the part of a frame that holds picture: rows and columns at the edges that are flat
(letterbox and pillarbox bars, black or any uniform colour) are outside, and a silhouette line lying along the
edge of the valid area is the frame's cut, never a pipe's side.

Pixels ``(u, v)`` = (col, row); lines ``(a, b, c)`` normalised, the target on their positive side.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from detect._reductions import median
from detect.geometry import check_lines, cross_sections, lab_at
from detect.silhouette import SilhouetteChecks

__all__ = [
    "REFUSALS",
    "BodyEvidence",
    "EvidenceOptions",
    "RankOptions",
    "accepts",
    "body_evidence",
    "refusal",
    "valid_area",
]


@dataclass(frozen=True)
class EvidenceOptions:
    """Options of :func:`body_evidence` (full-resolution pixels; tuned on: table2 seed 0, table2-hard and the
    tuning split of real-pipes-dev).

    Attributes
    ----------
    runs : int
        Stretches along the central 80 % of the axis, each measured on its own.
    samples_per_run : int
        Cross-sections per run, averaged.
    edge_gap : float
        Share of the body width left out on each side of a line (the blurred edge and a line that is a pixel
        or two off), at least 1.5 px.
    strip : float
        Width of each outside strip as a share of the body width, at least 3 px.
    min_run_step : float
        CIELAB units (8-bit L, a, b): a run supports a body when its weaker side steps by at least this much.
    border_margin_px : float
        A line whose visible length lies within this distance of the valid area's edge is the frame's cut.
    full_step : float
        CIELAB units of the weaker step at which the step's factor of :attr:`BodyEvidence.strength` reaches 1
        (a clearly visible body is not more of a pipe for being more contrasted).
    full_one_sided : float
        Weaker / stronger step ratio at which that factor reaches 1.
    full_across : float
        Shading across the body (the range of its mean lightness profile across) / the weaker step at which that
        factor reaches 1: a lit cylinder's surface turns from the light, a plank's, a band of sand's or a
        painted stripe's is flat.
    flat_factor : float
        The shading factor's floor: a flat body ranks below a shaded one but is not refused for it (under
        diffuse light, or drawn, a pipe is flat too).
    max_texture : float
        The inside's texture (lightness spread about its mean profile across) / the weaker step above which the
        band is no body (burnt-in text, wood grain, a patch of gravel).
    """

    runs: int = 12
    samples_per_run: int = 4
    edge_gap: float = 0.12
    strip: float = 0.4
    min_run_step: float = 4.0
    border_margin_px: float = 4.0
    full_step: float = 10.0
    full_one_sided: float = 0.5
    full_across: float = 1.0
    flat_factor: float = 0.5
    max_texture: float = 0.5


@dataclass(frozen=True)
class BodyEvidence:
    """The body between two lines (:func:`body_evidence`).

    Attributes
    ----------
    step : float
        CIELAB units, median over the supporting runs of the weaker side's colour step (0 when none).
    support : float
        Share of the runs whose weaker side steps by at least ``min_run_step`` (both sides differ from the
        body there).
    one_sided : float
        Median over runs of weaker step / stronger step, 0..1: near 0 for the boundary of a colour patch, near
        1 for a body that stands out on both sides.
    on_border : bool
        A line lies along the valid area's edge (or outside it).
    strength : float
        0..1, ``min(step / full_step, 1) * support * min(one_sided / full_one_sided, 1) * max(min(across /
        step / full_across, 1), flat_factor)``; 0 on the border or when ``texture / step`` exceeds ``max_texture``.
    texture : float
        CIELAB L units, median over runs of the inside's spread about the run's mean profile across.
    across : float
        CIELAB L units, median over runs of the range of the inside's mean profile across (shading).
    """

    step: float
    support: float
    one_sided: float
    on_border: bool
    strength: float = 0.0
    texture: float = 0.0
    across: float = 0.0


@dataclass(frozen=True)
class RankOptions:
    """How body evidence decides and ranks the candidates of :func:`detect.pipeline.detect` (tuned on: table2
    seed 0, table2-hard and the tuning split of real-pipes-dev).

    Attributes
    ----------
    min_strength : float
        A candidate whose :attr:`BodyEvidence.strength` is below it is no body, whatever its edges.
    body_strength : float
        At or above it a candidate is a body on its own evidence: the edge-contrast level check
        (``SilhouetteChecks.min_edge_contrast``) is waived -- a soft edge still bounds a body that stands out on
        both sides along its length. The spread check stays: waiving it too lets the straight stripes of a
        turtle's shell and a ray's back through (2 of the 46 EUVP photos, spread 0.88 and 0.93).
    body_max_angle_deg : float
        deg between the two lines allowed to such a body (a pipe in strong perspective converges).
    confident_strength : float
        A candidate that reaches it ends the search: the candidates after it in its pass are not refined and
        later passes are not run (they cost time). Tuned on: table2 and table2-hard (paired CPU times on the
        first 40 table2 frames, ratio to the shape ranking alone: 0.5 median 1.04 / mean 1.03, 0.7 1.06 / 1.30,
        0.9 1.10 / 1.46; table2-hard detections on the pipe of 232: 95, 105, 113; table2 F the same, the tuning
        split of real-pipes-dev the same).
    """

    min_strength: float = 0.25
    body_strength: float = 0.8
    body_max_angle_deg: float = 10.0
    confident_strength: float = 0.5


REFUSALS = (
    "on the valid area's border",
    "weak body",
    "support",
    "rms",
    "width",
    "contrast spread",
    "line angle",
    "edge contrast and body strength",
)
"""The names :func:`refusal` gives, in the order the acceptance reads them."""


def refusal(quality: dict[str, float], evidence: BodyEvidence, checks: SilhouetteChecks, rank: RankOptions) -> str:
    """The first check of the hand-made acceptance a refined candidate fails (one of :data:`REFUSALS`), or ""
    when it is a target: its silhouette checks (:func:`detect.silhouette.passes_checks` values ``quality``) and
    its body evidence together (:class:`RankOptions`). Never on the valid area's edge.

    The order: the valid area's border; a body strength under ``min_strength``; the structural checks (line
    support, fit residual, width); then the candidate is a target by its edges (contrast level, contrast spread,
    angle between the lines) or by its body (``body_strength`` waives the contrast level and allows
    ``body_max_angle_deg``). When neither holds, the check both ways share fails first: the spread, then the
    angle beyond either allowance, else the contrast level with too weak a body."""
    q, c = quality, checks
    if evidence.on_border:
        return REFUSALS[0]
    if evidence.strength < rank.min_strength:
        return REFUSALS[1]
    for name, ok in zip(
        REFUSALS[2:5],
        (q["support"] >= c.min_support, q["rms_px"] <= c.max_rms_px, q["width_px"] >= c.min_width_px),
        strict=True,
    ):
        if not ok:
            return name
    spread = q["contrast_cv"] <= c.max_contrast_cv
    edges = spread and q["contrast"] >= c.min_edge_contrast and q["angle_deg"] <= c.max_line_angle_deg
    body = spread and evidence.strength >= rank.body_strength and q["angle_deg"] <= rank.body_max_angle_deg
    if edges or body:
        return ""
    if not spread:
        return REFUSALS[5]
    if q["angle_deg"] > max(rank.body_max_angle_deg, c.max_line_angle_deg):
        return REFUSALS[6]
    return REFUSALS[7]


def accepts(quality: dict[str, float], evidence: BodyEvidence, checks: SilhouetteChecks, rank: RankOptions) -> bool:
    """Whether a refined candidate is a target by the hand-made acceptance: :func:`refusal` finds no check it
    fails."""
    return not refusal(quality, evidence, checks, rank)


def valid_area(
    image_bgr: NDArray[np.uint8], max_std: float = 2.0, min_step: float = 10.0, max_fraction: float = 0.25
) -> tuple[int, int, int, int]:
    """The box ``(u0, v0, u1, v1)`` (exclusive ends) of a frame without its flat edge bars.

    A run of rows (columns) at the top or bottom (left or right) edge is a bar when each has a grey-level
    standard deviation of at most ``max_std`` and a mean within ``2 max_std`` of the edge row's, and the picture
    beside it (two rows on, past JPEG ringing) steps away from the bar's mean by at least ``min_step``:
    letterbox and pillarbox bars of any uniform colour. Featureless water fades into the frame edge without
    such a step and is kept. At most ``max_fraction`` of each side is cut.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8
    max_std, min_step : float
        Grey levels (tuned on: table2-hard's letterbox bars: std 0 inside, <= 1.7 in the JPEG ringing at their
        edge, a step of 25-70 levels to the picture).
    max_fraction : float
        Share of the height (width) each side may lose.

    Returns
    -------
    (u0, v0, u1, v1) : ints, px
    """
    gray = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
    H, W = gray.shape

    def run(mean: NDArray, std: NDArray, limit: int) -> int:
        n = 0
        while n < limit and std[n] <= max_std and abs(mean[n] - mean[0]) <= 2 * max_std:
            n += 1
        beyond = min(n + 2, len(mean) - 1)
        return n if 0 < n < limit and abs(mean[beyond] - mean[:n].mean()) >= min_step else 0

    rm, rs, cm, cs = gray.mean(axis=1), gray.std(axis=1), gray.mean(axis=0), gray.std(axis=0)
    lim_v, lim_u = int(max_fraction * H), int(max_fraction * W)
    u0, v0 = run(cm, cs, lim_u), run(rm, rs, lim_v)
    return (u0, v0, W - run(cm[::-1], cs[::-1], lim_u), H - run(rm[::-1], rs[::-1], lim_v))


def body_evidence(
    image_bgr: NDArray[np.uint8],
    lines: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    area: tuple[int, int, int, int] | None = None,
    options: EvidenceOptions | None = None,
) -> BodyEvidence:
    """How much the band between two silhouette lines looks like a body standing out on both sides.

    Cross-sections perpendicular to the mean axis at ``runs x samples_per_run`` points along the central 80 %
    of ``span`` are read (bilinear, CIELAB of the bilinear BGR): an inside band from ``edge_gap`` of the width
    inside one line to as far inside the other, and a strip ``strip`` widths wide beyond each line (after the
    same gap). Per run the colour steps (Euclidean CIELAB distance) between the inside mean and each outside
    mean; the weaker one is that run's evidence. Samples outside the image or ``area`` leave their run
    unsupported.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8
        Full resolution.
    lines : (2, 3) float64
        Normalised, the target on their positive side.
    span : two (2,) pixels
        On the axis, bounding the target's length.
    area : (u0, v0, u1, v1) or None
        The valid area (:func:`valid_area`); None: the whole image.
    options : EvidenceOptions

    Returns
    -------
    BodyEvidence

    Raises
    ------
    ValueError
        ``lines`` not two finite image lines.
    """
    lines = check_lines(lines)
    opt = options or EvidenceOptions()
    H, W = image_bgr.shape[:2]
    u0, v0, u1, v1 = area if area is not None else (0, 0, W, H)
    sections = cross_sections(lines, span, opt.runs * opt.samples_per_run)
    if sections is None:
        return BodyEvidence(0.0, 0.0, 0.0, False)  # no length, or a line along the cross-sections: no body between
    base, n, cross = sections  # (S, 2), (2,), (2, S)
    o0, o1 = cross.min(axis=0), cross.max(axis=0)
    width = o1 - o0
    on_border = _on_border(lines, base, n, cross, (u0, v0, u1, v1), opt.border_margin_px)
    gap = np.maximum(opt.edge_gap * width, 1.5)
    strip = np.maximum(opt.strip * width, 3.0)
    k = 5  # samples across each of the three bands
    f = np.linspace(0.0, 1.0, k)
    inside = (o0 + gap)[:, None] + f[None, :] * np.maximum(width - 2 * gap, 0.0)[:, None]
    out0 = (o0 - gap)[:, None] - f[None, :] * strip[:, None]
    out1 = (o1 + gap)[:, None] + f[None, :] * strip[:, None]
    offs = np.concatenate([out0, inside, out1], axis=1)  # (S, 3k)
    pts = base[:, None, :] + offs[..., None] * n[None, None, :]  # (S, 3k, 2)
    ok = (pts[..., 0] >= u0) & (pts[..., 0] <= u1 - 1) & (pts[..., 1] >= v0) & (pts[..., 1] <= v1 - 1)
    lab = lab_at(image_bgr, pts)  # (S, 3k, 3)
    R, m = opt.runs, opt.samples_per_run
    lab = lab.reshape(R, m, 3 * k, 3)
    okr = ok.reshape(R, m, 3 * k).all(axis=(1, 2))  # a run with any sample off the picture has no evidence
    means = lab.reshape(R, m, 3, k, 3).mean(axis=(1, 3))  # (R, 3 bands, 3)
    s0 = np.linalg.norm(means[:, 1] - means[:, 0], axis=1)
    s1 = np.linalg.norm(means[:, 1] - means[:, 2], axis=1)
    weak, strong = np.minimum(s0, s1), np.maximum(s0, s1)
    good = okr & (weak >= opt.min_run_step)
    support = float(good.sum()) / R
    step = float(median(weak[good])) if good.any() else 0.0
    # Inside the body: its texture (the spread of the inside samples of a run about their run's mean profile
    # across, lightness) and how much its mean profile across varies (shading of a curved surface).
    inner = lab.reshape(R, m, 3, k, 3)[:, :, 1, :, 0]  # (R, m, k) lightness inside
    prof = inner.mean(axis=1)  # (R, k)
    texture = float(median(np.sqrt(((inner - prof[:, None, :]) ** 2).mean(axis=(1, 2)))))
    across = float(median(prof.max(axis=1) - prof.min(axis=1)))
    ratio = weak / np.maximum(strong, 1e-6)
    one_sided = float(median(ratio[okr])) if okr.any() else 0.0
    strength = 0.0
    if not on_border and step > 0 and texture <= opt.max_texture * step:
        strength = min(step / opt.full_step, 1.0) * support * min(one_sided / opt.full_one_sided, 1.0)
        strength *= max(min(across / (step * opt.full_across), 1.0), opt.flat_factor)
    return BodyEvidence(step, support, one_sided, on_border, float(strength), texture, across)


def _on_border(
    lines: NDArray[np.float64],
    base: NDArray[np.float64],
    n: NDArray[np.float64],
    cross: NDArray[np.float64],
    area: tuple[int, int, int, int],
    margin: float,
) -> bool:
    """Whether either line, over the visible length, lies within ``margin`` px of the valid area's edge (or
    beyond it) for most of its length."""
    u0, v0, u1, v1 = area
    for c in cross:
        P = base + c[:, None] * n[None, :]
        dist = np.minimum.reduce([P[:, 0] - u0, u1 - 1 - P[:, 0], P[:, 1] - v0, v1 - 1 - P[:, 1]])
        if np.mean(dist < margin) > 0.5:
            return True
    return False
