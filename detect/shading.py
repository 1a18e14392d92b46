"""How steeply the lightness turns across the body between two lines: a lit cylinder's surface turns from the
light, a slab's face does not (ours; the paper has no such measure).

Across a Lambertian cylinder under a distant light the lightness follows ``a + b (l . n)`` with the surface normal
``n`` turning through 180 deg from one silhouette to the other, so somewhere inside the body (towards the
terminator) the lightness changes by a good share of the body's contrast within a twentieth of its width. The
top of a plank, a desk edge or a baseboard faces one way: across it the lightness is flat, or a gentle ramp of
the light's falloff, and its steepest change is the noise's. :func:`shading_slope` reads the median lightness
profile across the body (a fish or a weed over part of the length does not move a median) and returns its
steepest step between neighbouring samples; divided by the body's weaker colour step
(:attr:`detect.evidence.BodyEvidence.step`) it is scale-free. A flat-lit or drawn pipe is flat too, so it can
never be a refusal on its own. ``scripts/bench_slab_cues.py`` measures it against the detector's own features
(it is not part of :func:`detect.pipeline.detect`: as a verifier feature it did not change the decisions).

Cross-sections are read as :func:`detect.evidence.body_evidence` reads them (bilinear BGR, CIELAB). Pixels
``(u, v)`` = (col, row); lines ``(a, b, c)`` normalised, the target on their positive side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detect._reductions import median
from detect.geometry import check_lines, cross_sections, lab_across

__all__ = ["ShadingOptions", "shading_slope"]


@dataclass(frozen=True)
class ShadingOptions:
    """Options of :func:`shading_slope` (tuned on: the hand-accepted candidates of table2-hard seed 0, pipes
    against the rest).

    Attributes
    ----------
    sections : int
        Cross-sections over the central 80 % of the span.
    inside : float
        Share of the body width left out beside each line (the blurred edge and a line a pixel or two off).
    spacing : float
        Share of the body width between neighbouring samples across.
    """

    sections: int = 24
    inside: float = 0.15
    spacing: float = 0.05

    def __post_init__(self) -> None:
        if not 0.0 <= self.inside < 0.5:
            raise ValueError(f"ShadingOptions.inside must be a share of the width in [0, 0.5), got {self.inside}")
        if not 0.0 < self.spacing <= 1.0 - 2 * self.inside:
            raise ValueError(f"ShadingOptions.spacing must be in (0, 1 - 2 inside], got {self.spacing}")
        if self.sections < 1:
            raise ValueError(f"ShadingOptions.sections must be >= 1, got {self.sections}")


def shading_slope(
    image_bgr: NDArray[np.uint8],
    lines: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    options: ShadingOptions | None = None,
) -> float:
    """The steepest lightness step across the body between two lines, CIELAB L units (8-bit) per ``spacing``
    widths: ``max_k |L_(k+1) - L_k|`` of the median over the sections of the lightness at ``inside, inside +
    spacing, ..., 1 - inside`` widths from one line to the other.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8
        Full resolution.
    lines : (2, 3) float64
        Normalised, the target on their positive side.
    span : two (2,) pixels
        On the axis, bounding the target's length.
    options : ShadingOptions

    Returns
    -------
    float
        0 when the lines run along the sections or the span is shorter than a pixel (no body to read).

    Raises
    ------
    ValueError
        ``lines`` not two finite image lines.
    """
    lines = check_lines(lines)
    opt = options or ShadingOptions()
    sections = cross_sections(lines, span, opt.sections)
    if sections is None:
        return 0.0
    count = int(np.floor((1.0 - 2 * opt.inside) / opt.spacing + 1e-9)) + 1
    f = opt.inside + opt.spacing * np.arange(count)
    profile = median(lab_across(image_bgr, sections, f)[..., 0], axis=0)  # (k,) lightness
    return float(np.abs(np.diff(profile)).max()) if count > 1 else 0.0
