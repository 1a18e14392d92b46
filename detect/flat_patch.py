"""A flat patch of the surroundings' own colour between two lines: a plank, a shadow, a band of wet sand, not a
pipe (ours; the paper has no such test).

A lit cylinder's surface turns from the light, so its lightness varies across it (Lambertian: ~ cos of the
angle between the surface normal and the light); the top of a plank or a patch of darker sand faces the light
as the floor beside it does, so across it the lightness is flat and the step to the surroundings is mostly
lightness (the same material family, darker or lighter). A pipe under diffuse light, or drawn, is flat too, but
its colour differs from the seabed's (an orange or painted pipe): :func:`flat_patch` refuses only a body that
is flat *and* differs mainly in lightness.

Cross-sections are read as :func:`detect.evidence.body_evidence` reads them (bilinear BGR, CIELAB), each from
``outside`` widths beyond one line to as far beyond the other; the median over the sections of each sample
across is the body's profile (a fish or a weed over part of the length does not move a median).

Pixels ``(u, v)`` = (col, row); lines ``(a, b, c)`` normalised, the target on their positive side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detect._reductions import median
from detect.geometry import check_lines, cross_sections, lab_across

__all__ = ["FlatPatch", "FlatPatchOptions", "flat_patch"]


@dataclass(frozen=True)
class FlatPatchOptions:
    """Options of :func:`flat_patch` (tuned on: table2-hard seed 0, checked on table2 seed 0, the drawn pipes of
    the tests and the tuning split of real-pipes-dev).

    Attributes
    ----------
    sections : int
        Cross-sections over the central 80 % of the span.
    samples : int
        Samples across each section, from ``-outside`` to ``1 + outside`` widths (0, 1: the two lines).
    inside : float
        The inside is the samples from ``inside`` to ``1 - inside`` widths (the blurred edges left out).
    outside : float
        Widths beyond each line read as its outside; its farther half is the outside's colour (past the edge's
        blur and a line that is a pixel or two off).
    max_flatness : float
        Range of the inside's lightness profile / the weaker CIELAB step to the outside below which the body
        is flat (planks 0.25 median, rendered pipes 0.86; tuned on: table2-hard seed 0).
    min_chroma_share : float
        Share of that weaker step in the chromatic plane (a, b) at or above which a flat body still differs in
        colour from its surroundings and is kept (planks 0.5 median, the drawn orange pipe of the tests 0.96).
    """

    sections: int = 24
    samples: int = 21
    inside: float = 0.12
    outside: float = 0.3
    max_flatness: float = 0.3
    min_chroma_share: float = 0.6


@dataclass(frozen=True)
class FlatPatch:
    """The verdict of :func:`flat_patch`.

    Attributes
    ----------
    flatness : float
        Range of the median lightness profile inside / the weaker CIELAB step (CIELAB units of 8-bit L, a, b).
    chroma_share : float
        0..1, the weaker side's step in (a, b) / that side's whole CIELAB step.
    is_patch : bool
        ``flatness < max_flatness and chroma_share < min_chroma_share``: not a pipe.
    """

    flatness: float
    chroma_share: float
    is_patch: bool


def flat_patch(
    image_bgr: NDArray[np.uint8],
    lines: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    options: FlatPatchOptions | None = None,
) -> FlatPatch:
    """Whether the body between two lines is a flat patch of its surroundings' colour (module doc).

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8
        Full resolution.
    lines : (2, 3) float64
        Normalised, the target on their positive side.
    span : two (2,) pixels
        On the axis, bounding the target's length.
    options : FlatPatchOptions

    Returns
    -------
    FlatPatch
        Not a patch when the lines are parallel to the sections or the span is shorter than a pixel.

    Raises
    ------
    ValueError
        ``lines`` not two finite image lines.
    """
    lines = check_lines(lines)
    opt = options or FlatPatchOptions()
    sections = cross_sections(lines, span, opt.sections)
    if sections is None:
        return FlatPatch(0.0, 0.0, False)
    f = np.linspace(-opt.outside, 1.0 + opt.outside, opt.samples)
    profile = median(lab_across(image_bgr, sections, f), axis=0)  # (k, 3)
    inner = profile[(f >= opt.inside) & (f <= 1.0 - opt.inside)]
    beyond = [profile[f <= -0.5 * opt.outside].mean(axis=0), profile[f >= 1.0 + 0.5 * opt.outside].mean(axis=0)]
    body = inner.mean(axis=0)
    steps = [float(np.linalg.norm(body - o)) for o in beyond]
    weak = int(np.argmin(steps))
    step = max(steps[weak], 1e-6)
    flatness = float(inner[:, 0].max() - inner[:, 0].min()) / step
    chroma = float(np.linalg.norm(body[1:] - beyond[weak][1:])) / step
    return FlatPatch(flatness, chroma, flatness < opt.max_flatness and chroma < opt.min_chroma_share)
