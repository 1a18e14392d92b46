"""Where the detector loses a labelled dataset's F, frame by frame, by cause.

A frame with a pipe is *found* when the detection lies on it (:func:`detect.evaluation.detection.on_target`);
otherwise the candidates of the exhaustive search (:func:`detect.pipeline.detect_candidates`) say why not:

- ``no pipe candidate``: no judged candidate lies on the pipe (the region sources never proposed it);
- ``pipe refused``: candidates on the pipe were judged and none accepted (``refused_by``: the first check the
  most probable of them fails);
- ``lost: ranked below``: an accepted candidate on the pipe was judged by the search :func:`detect.pipeline.detect`
  runs, and a distractor ranked above it;
- ``lost: not reached``: an accepted candidate on the pipe exists, but the search ended (a confident candidate)
  before judging it.

A frame without a pipe is ``quiet`` or ``fires``. With a ``labeller`` (for the simulator's ``table2-hard``:
:class:`SimLabeller`, which renders the frame again and takes the object under most of the detection's mask),
a detection off the pipe or on a negative also says what it lies on (``plank``, ``rail``, ``rope``, ``fin``,
``rov_bar``, ``fish``, ``weed``, ``stone``, ``floor`` ...).
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detect.evaluation.detection import FrameRecord, _read, on_target
from detect.evidence import refusal
from detect.pipeline import (
    Candidate,
    DetectOptions,
    _accepted,
    candidate_detection,
    detect,
    detect_candidates,
    downscale,
)
from robots.sim.dataset._table2_hard import hard_frame

__all__ = ["CAUSES", "FrameCause", "cause_table", "frame_cause", "refused_by", "SimLabeller"]

CAUSES = ("found", "no pipe candidate", "pipe refused", "lost: ranked below", "lost: not reached", "quiet", "fires")

Labeller = Callable[[FrameRecord, NDArray[np.bool_]], str]


@dataclass(frozen=True)
class FrameCause:
    """One frame's outcome: ``cause`` one of :data:`CAUSES`; ``refused_by`` the check of a ``pipe refused``;
    ``lies_on`` what a detection off the pipe (or on a negative) lies on ("" when unknown or on the pipe)."""

    index: int
    present: bool
    detected: bool
    on_target: bool
    cause: str
    refused_by: str = ""
    lies_on: str = ""


def refused_by(c: Candidate, opt: DetectOptions) -> str:
    """The first check a judged candidate fails ("" when accepted): the hand-made acceptance's
    (:func:`detect.evidence.refusal`), then the refusal that took it after that (``Candidate.refused``), then the
    verifier."""
    first = refusal(c.quality, c.evidence, opt.checks, opt.rank)
    if first:
        return first
    if not c.hand_accepted:
        return c.refused
    return "" if _accepted(c, opt)[0] else "verifier"


def frame_cause(rec: FrameRecord, options: DetectOptions | None = None, labeller: Labeller | None = None) -> FrameCause:
    """The outcome of one labelled frame and its cause (module doc). Needs ``options`` with ``evidence`` and
    ``refine`` (the body-evidence search)."""
    opt = options or DetectOptions()
    image, mask = _read(rec)
    H, W = image.shape[:2]
    det = detect(image, opt)
    lies = ""
    if not rec.present or mask is None:
        if det.present and labeller is not None:
            lies = labeller(rec, det.mask)
        return FrameCause(rec.index, False, det.present, False, "fires" if det.present else "quiet", "", lies)
    on = on_target(det, mask)
    if on:
        return FrameCause(rec.index, True, True, True, "found")
    if det.present and labeller is not None:
        lies = labeller(rec, det.mask)
    s = downscale(image, opt.work_width).shape[1] / W

    def pipe(cands: Sequence[Candidate]) -> list[Candidate]:
        return [c for c in cands if on_target(candidate_detection(c, s, (W, H)), mask)]

    every = pipe(detect_candidates(image, opt))
    accepted = [c for c in every if _accepted(c, opt)[0]]
    if not every:
        return FrameCause(rec.index, True, det.present, False, "no pipe candidate", "", lies)
    if not accepted:
        best = max(every, key=lambda c: c.quality.get("p", 0.0))
        return FrameCause(rec.index, True, det.present, False, "pipe refused", refused_by(best, opt), lies)
    reached = [c for c in pipe(detect_candidates(image, opt, exhaustive=False)) if _accepted(c, opt)[0]]
    cause = "lost: ranked below" if reached else "lost: not reached"
    return FrameCause(rec.index, True, det.present, False, cause, "", lies)


@dataclass(frozen=True)
class SimLabeller:
    """For a ``table2-hard`` dataset of ``seed``: the frame rendered again, and the label kind of the object under
    most of a (H, W) bool mask (``"plank"`` of ``"plank:0"``). A value (it pickles: the frames run in workers)."""

    seed: int

    def __call__(self, rec: FrameRecord, mask: NDArray[np.bool_]) -> str:
        return self.frame(rec)(mask)

    def frame(self, rec: FrameRecord) -> Callable[[NDArray[np.bool_]], str]:
        """The labeller of one frame, rendered once: (H, W) bool mask -> the label kind under most of it."""
        r = hard_frame(rec.index, rec.kind or "none", self.seed).render

        def lies_on(mask: NDArray[np.bool_]) -> str:
            ids = r.object_id[np.asarray(mask, bool)]
            return str(r.labels[int(np.bincount(ids.ravel()).argmax())]).split(":")[0] if ids.size else ""

        return lies_on


def cause_table(causes: Sequence[FrameCause]) -> str:
    """Markdown: per cause (with the check or what the detection lies on) the frame count, frames with a pipe
    first, then the negatives."""
    rows = collections.Counter()
    for c in causes:
        what = c.refused_by or ""
        if c.lies_on and not c.on_target:
            what = f"{what}; detection on {c.lies_on}" if what else f"detection on {c.lies_on}"
        elif c.present and not c.detected and c.cause != "found":
            what = f"{what}; nothing detected" if what else "nothing detected"
        rows[(not c.present, CAUSES.index(c.cause), c.cause, what)] += 1
    lines = ["| frames | cause | detail | count |", "|---|---|---|---|"]
    for (neg, _, cause, what), n in sorted(rows.items(), key=lambda t: (t[0][0], t[0][1], -t[1], t[0][3])):
        lines.append(f"| {'no pipe' if neg else 'pipe'} | {cause} | {what} | {n} |")
    pos = [c for c in causes if c.present]
    neg = [c for c in causes if not c.present]
    lines.append(
        f"\n{sum(c.on_target for c in pos)} of {len(pos)} pipes found, "
        f"{sum(c.detected and not c.on_target for c in pos)} detections off the pipe, "
        f"{sum(c.detected for c in neg)} of {len(neg)} negatives fire"
    )
    return "\n".join(lines)
