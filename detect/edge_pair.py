"""Whether both lines of a candidate are edges of a body: a body has two silhouettes, the boundary
of one surface beside a parallel texture line has one (ours; the paper has no such test).

A cylinder is bounded by two silhouettes: across each of them the image steps from the body to what lies beyond,
even on the shaded side (there the step is weak, but it is a step). The edge of a flat surface -- a door's edge
beside the grain of its wood, a wall's corner beside a faint shadow line -- gives the line search one real edge
and, parallel to it, a line where nothing steps: the "body" between them is one side of a single step.
:func:`edge_pair` measures, per cross-section, the colour step across each line (the mean CIELAB just inside
against just outside it), takes each line's median over the sections (a fish or a weed over part of the length
does not move a median) and compares the weaker line's with the stronger's.

A soft single step is the other face of the same thing: a shadow line or a light band on a wall gives two
parallel lines a few pixels apart with a ramp between them. Its "body" is not a body: its lightness lies between
the two outsides' (a staircase, where a pipe is lighter or darker than both), its colour lies near the segment
joining them in CIELAB (:attr:`EdgePair.between` small: ``(|b - o0| + |b - o1| - |o0 - o1|) / (|b - o0| + |b -
o1|)``, 0 on the segment, 1 when both outsides match) and neither line steps much. A pipe beside its shadow is a
staircase too, but with a strong step on its lit side, which is why the soft test needs all three.

Cross-sections are read as :func:`detect.evidence.body_evidence` reads them (bilinear BGR, CIELAB). Pixels
``(u, v)`` = (col, row); lines ``(a, b, c)`` normalised, the target on their positive side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detect._reductions import median
from detect.geometry import check_lines, cross_sections, lab_at

__all__ = ["EdgePair", "EdgePairOptions", "edge_pair"]


@dataclass(frozen=True)
class EdgePairOptions:
    """Options of :func:`edge_pair` (tuned on: the Tabb office photos' flat edges and the on-target candidates of
    table2 seed 0 and table2-hard seed 0; scripts/eval_real.py --negatives).

    Attributes
    ----------
    sections : int
        Cross-sections over the central 80 % of the span.
    near, far : float
        Shares of the body width: each line's inside is read from ``near`` to ``far`` widths inside it, its
        outside from ``near`` to ``far`` widths beyond it (6 samples each; the blurred edge itself left out).
    min_balance : float
        Weaker line's median step / the stronger line's below which the weaker line is no edge and the band is
        one step (the office's door edge beside its wood grain 0.04; the smallest of 1680 candidates on a
        simulated pipe 0.075, a pipe's shaded side against its own shadow; real pipes of the tuning split 0.22).
    max_between : float
        :attr:`EdgePair.between` below which a staircase body is one soft step (the office's wall band 0.02,
        desk-side shadow 0.15, chair 0.23; its stand pole, a staircase between a white wall and a grey cabinet,
        0.00 but with steps of 70-200 units).
    max_soft_step : float
        CIELAB units: a staircase whose stronger line steps less than this is soft (the three office edges 7-13;
        at 15 table2-hard seed 0 loses 1 of its 144 pipes found, at 20 it loses 4).
    """

    sections: int = 24
    near: float = 0.05
    far: float = 0.3
    min_balance: float = 0.06
    max_between: float = 0.3
    max_soft_step: float = 15.0


@dataclass(frozen=True)
class EdgePair:
    """The verdict of :func:`edge_pair`.

    Attributes
    ----------
    weak_step, strong_step : float
        CIELAB units (8-bit L, a, b): the two lines' median colour steps across them, weaker first.
    balance : float
        0..1, ``weak_step / strong_step`` (0 when neither line steps).
    between : float
        0..1, how far the body's colour lies off the CIELAB segment joining the two outsides' (module doc).
    staircase : bool
        The body's lightness lies between the two outsides' (not lighter or darker than both).
    one_step : bool
        ``balance < min_balance`` (one line is no edge), or a soft staircase (``staircase``, ``between <
        max_between`` and ``strong_step < max_soft_step``): not a pipe.
    """

    weak_step: float
    strong_step: float
    balance: float
    one_step: bool
    between: float = 1.0
    staircase: bool = False


def edge_pair(
    image_bgr: NDArray[np.uint8],
    lines: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    options: EdgePairOptions | None = None,
) -> EdgePair:
    """The colour step across each of two lines along their visible length, and whether one of them is no edge.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8
        Full resolution.
    lines : (2, 3) float64
        Normalised, the target on their positive side.
    span : two (2,) pixels
        On the axis, bounding the target's length.
    options : EdgePairOptions

    Returns
    -------
    EdgePair
        Never one step when the lines are parallel to the sections or the span is shorter than a pixel.

    Raises
    ------
    ValueError
        ``lines`` not two finite image lines, or ``near``/``far`` not 0 <= near < far.
    """
    lines = check_lines(lines)
    opt = options or EdgePairOptions()
    if not 0.0 <= opt.near < opt.far:
        raise ValueError(f"EdgePairOptions needs 0 <= near < far (shares of the width), got {opt.near}, {opt.far}")
    sections = cross_sections(lines, span, opt.sections)
    if sections is None:
        return EdgePair(0.0, 0.0, 1.0, False)
    base, n, cross = sections  # (S, 2), (2,), (2, S)
    o0, o1 = cross.min(axis=0), cross.max(axis=0)
    f, wide, body = np.linspace(opt.near, opt.far, 6), np.linspace(0.25, 0.6, 8), np.linspace(0.15, 0.85, 15)
    # Offsets along n, as shares of the width from the line at o0 or o1: inside and outside of the line at o0,
    # then of the line at o1 (6 samples each), the two wide outsides past the edges' blur (8 each), the body (15).
    share = np.concatenate([f, -f, -f, f, -wide, wide, body])
    at_o1 = np.zeros(len(share), bool)
    at_o1[12:24] = at_o1[32:40] = True
    offs = np.where(at_o1, o1[:, None], o0[:, None]) + share * (o1 - o0)[:, None]  # (S, 55)
    lab = lab_at(image_bgr, base[:, None, :] + offs[..., None] * n[None, None, :])  # (S, 55, 3)
    means = lab[:, :24].reshape(len(base), 4, 6, 3).mean(axis=2)  # (S, 4 windows, 3)
    across = np.linalg.norm(means[:, 0::2] - means[:, 1::2], axis=2)  # (S, 2): the step across each line
    # One median over the sections: of each line's step, and of each sample of the outsides and the body.
    steps = median(np.concatenate([across, lab[:, 24:].reshape(len(base), -1)], axis=1), axis=0)
    weak, strong = float(min(steps[:2])), float(max(steps[:2]))
    balance = weak / strong if strong > 1e-6 else 0.0
    prof = steps[2:].reshape(31, 3)  # the outsides' and the body's samples across, (31, 3)
    out0, out1, b = prof[:8].mean(axis=0), prof[8:16].mean(axis=0), prof[16:].mean(axis=0)
    d0, d1 = float(np.linalg.norm(b - out0)), float(np.linalg.norm(b - out1))
    between = (d0 + d1 - float(np.linalg.norm(out0 - out1))) / max(d0 + d1, 1e-6)
    staircase = bool((b[0] - out0[0]) * (b[0] - out1[0]) < 0)
    soft = staircase and between < opt.max_between and strong < opt.max_soft_step
    return EdgePair(weak, strong, balance, balance < opt.min_balance or soft, between, staircase)
