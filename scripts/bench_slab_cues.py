#!/usr/bin/env python
"""Which measure of a candidate's body tells a pipe from a two-edged slab (a plank, a desk edge, a baseboard)?

Every candidate the detector judges (detect.pipeline.detect_candidates, default options) on a table2-hard dataset
is labelled "pipe" (detect.evaluation.detection.on_target of detect.pipeline.candidate_detection) or by the object
under most of its mask (detect.evaluation.causes.SimLabeller: "plank", "rail", ...). For each cue the script
prints the ROC area of pipes against planks and against everything off the pipe, over all candidates and over
those the hand-made rule accepts (detect.evidence.accepts with the flat-patch and edge-pair refusals: the ones a
verifier or a new refusal would have to judge), and what the cue adds to the verifier's own features
(detect.verifier.FEATURES): the grouped 5-fold cross-validated ROC area of a logistic fit
(detect.verifier.fit_logistic, penalty 10 as scripts/train_verifier.py) on the hand-accepted candidates, without
and with it. A cue that separates on its own but adds nothing there is already in the features.

Cues (CIELAB of the bilinear BGR, the median over 24 cross-sections of a profile sampled every 0.05 body widths
from -0.6 to 1.6 widths, 0 and 1 being the two lines; "step" the weaker side's colour step of that profile):

- shade_slope: detect.shading.shading_slope / step (the steepest lightness change inside the body);
- across: range of the lightness inside (0.15-0.85 widths) / step (as BodyEvidence.across: the shading);
- linear_residual: RMS residual of a straight line fitted to the lightness inside / step (a slab's face is flat or
  a linear ramp, a cylinder's curved);
- cylinder_gain: that residual minus the residual of ``c0 + c1 t + c2 sqrt(1 - t^2)`` (t: -1..1 across; a
  Lambertian cylinder under a distant light), / step;
- extreme_inside: the largest departure of the inside from the chord joining its ends, / step, 0 when it lies at
  an end (a cylinder's extreme lies inside the body, a ramp's at a side);
- edge_width_ratio: the narrower / the wider of the two edges' blur widths (step / steepest gradient, px) (a slab's
  far edge is often a soft shadow);
- edge_balance: the weaker / stronger line's step (detect.edge_pair; on the candidates it was measured on).

--real DIR adds a real-pipes-dev-style directory's tuning split (never its held-out split) and --negatives FOLDER
photographs with no pipe: for each, the cues of the detection the default detector makes (the candidate it picks),
one row per photograph, so the real slabs and the real pipes can be read side by side.

Example:
  python scripts/bench_slab_cues.py /work/data15/table2-hard --frames 300 \\
      --real ../shared/data/real-pipes-dev --negatives ../shared/data/tabb-rwhec-dataset1/images

Exit code 0 after the tables, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from detect.evaluation.causes import SimLabeller
from detect.evaluation.detection import _read, load_dataset, on_target
from detect.evaluation.real import load_labels, negative_images, score_image, split_of
from detect.geometry import cross_sections, lab_at
from detect.pipeline import Candidate, DetectOptions, _accepted, candidate_detection, detect_candidates, downscale
from detect.shading import shading_slope
from detect.verifier import fit_logistic
from robots.cli import OperatorParser, run_operator

F = np.round(np.arange(-0.6, 1.6001, 0.05), 6)  # samples across, shares of the width from the line at 0
CUES = ("shade_slope", "across", "linear_residual", "cylinder_gain", "extreme_inside", "edge_width_ratio",
        "edge_balance")  # fmt: skip


def cues(image: NDArray[np.uint8], c: Candidate) -> dict[str, float]:
    """The cues of the module doc for one judged candidate (nan when its band has no cross-sections)."""
    nan = dict.fromkeys(CUES, float("nan"))
    sec = cross_sections(c.lines, c.span, 24)
    if sec is None:
        return nan
    base, n, cross = sec
    o0, o1 = cross.min(axis=0), cross.max(axis=0)
    offs = o0[:, None] + F[None, :] * (o1 - o0)[:, None]
    prof = np.median(lab_at(image, base[:, None, :] + offs[..., None] * n[None, None, :]), axis=0)  # (45, 3)
    inner = (F >= 0.15) & (F <= 0.85)
    body = prof[(F >= 0.12) & (F <= 0.88)].mean(axis=0)
    steps = [np.linalg.norm(body - prof[F <= -0.3].mean(axis=0)), np.linalg.norm(body - prof[F >= 1.3].mean(axis=0))]
    step = max(min(steps), 1e-3)
    L = prof[inner, 0]
    t = (F[inner] - 0.5) / 0.5
    lin = np.stack([np.ones_like(t), t], 1)
    cyl = np.hstack([lin, np.sqrt(np.clip(1 - t**2, 0, 1))[:, None]])
    r_lin = np.sqrt(np.mean((L - lin @ np.linalg.lstsq(lin, L, rcond=None)[0]) ** 2))
    r_cyl = np.sqrt(np.mean((L - cyl @ np.linalg.lstsq(cyl, L, rcond=None)[0]) ** 2))
    chord = L[0] + (L[-1] - L[0]) * (t - t[0]) / (t[-1] - t[0])
    k = int(np.argmax(np.abs(L - chord)))
    widths = []
    dx = 0.05 * float(np.median(o1 - o0))  # px between samples
    grad = np.linalg.norm(np.diff(prof, axis=0), axis=1) / max(dx, 1e-6)
    mid = 0.5 * (F[1:] + F[:-1])
    for at in (0.0, 1.0):
        a, b = np.abs(F - (at - 0.325)) <= 0.075, np.abs(F - (at + 0.325)) <= 0.075  # beyond and within
        jump = np.linalg.norm(prof[a].mean(axis=0) - prof[b].mean(axis=0))
        widths.append(jump / max(grad[np.abs(mid - at) < 0.25].max(), 1e-6))
    return {
        "shade_slope": shading_slope(image, c.lines, c.span) / step,
        "across": float(np.ptp(L)) / step,
        "linear_residual": r_lin / step,
        "cylinder_gain": (r_lin - r_cyl) / step,
        "extreme_inside": float(abs(L[k] - chord[k])) / step if 1 <= k <= len(L) - 2 else 0.0,
        "edge_width_ratio": min(widths) / max(max(widths), 1e-6),
        "edge_balance": c.quality.get("edge_balance", float("nan")),
    }


def roc_area(pos: NDArray, neg: NDArray) -> float:
    """P(a positive's value > a negative's), ties half (the Mann-Whitney statistic); nan without both."""
    pos, neg = pos[np.isfinite(pos)], neg[np.isfinite(neg)]
    if not len(pos) or not len(neg):
        return float("nan")
    ranks = np.argsort(np.argsort(np.concatenate([pos, neg]), kind="stable"), kind="stable") + 1.0
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def cv_roc_area(X: NDArray, y: NDArray, groups: NDArray, folds: int = 5, seed: int = 0) -> float:
    """ROC area of the held-out logits of a logistic fit, 5 folds grouped by image."""
    rng = np.random.default_rng(seed)
    ug = np.unique(groups)
    rng.shuffle(ug)
    fold = dict(zip(ug.tolist(), (np.arange(len(ug)) % folds).tolist(), strict=True))
    fo = np.array([fold[g] for g in groups.tolist()])
    z = np.zeros(len(y))
    for k in range(folds):
        tr, te = fo != k, fo == k
        if not (np.any(y[tr] == 1) and np.any(y[tr] == 0)) or not te.any():
            continue
        mean, scale, w, b = fit_logistic(X[tr], y[tr], l2=10.0)
        z[te] = ((X[te] - mean) / scale) @ w + b
    return roc_area(z[y == 1], z[y == 0])


def _sim(root: Path, frames: int | None, opt: DetectOptions) -> list[dict]:
    recs = load_dataset(root)[:frames]
    seed = int(json.loads((root / "dataset.json").read_text()).get("seed", 0))
    labeller = SimLabeller(seed)
    out = []
    for rec in tqdm(recs, desc=root.name, unit="frame", file=sys.stderr):
        image, mask = _read(rec)
        H, W = image.shape[:2]
        s = downscale(image, opt.work_width).shape[1] / W
        lies_on = labeller.frame(rec)
        for c in detect_candidates(image, opt):
            det = candidate_detection(c, s, (W, H))
            on = bool(rec.present and mask is not None and on_target(det, mask))
            out.append({"group": rec.index, "on": on, "lies": "pipe" if on else lies_on(det.mask),
                        "hand": c.hand_accepted, "features": c.features, **cues(image, c)})  # fmt: skip
    return out


def _picked(image: NDArray[np.uint8], opt: DetectOptions) -> tuple[Candidate | None, float]:
    """The candidate :func:`detect.pipeline.detect` picks (the accepted one of the largest rank value of its own
    search) and the image's working scale."""
    s = downscale(image, opt.work_width).shape[1] / image.shape[1]
    pool = [(c.region.score * c.evidence.strength, c) for c in detect_candidates(image, opt, exhaustive=False)
            if _accepted(c, opt)[0]]  # fmt: skip
    return (max(pool, key=lambda t: t[0])[1] if pool else None), s


def _real_rows(items: list[tuple[str, Callable[[], tuple[NDArray, object]]]], opt: DetectOptions) -> list[str]:
    rows = []
    for name, load in tqdm(items, desc="real photographs", unit="image", file=sys.stderr):
        image, label = load()
        c, s = _picked(image, opt)
        if c is None:
            continue
        where = "no pipe labelled"
        if label is not None:
            det = candidate_detection(c, s, (image.shape[1], image.shape[0]))
            hit = score_image(label, det, (image.shape[1], image.shape[0])).on_target
            where = "on the pipe" if hit else ("off the pipe" if label.present else "false alarm")
        v = cues(image, c)
        rows.append(f"| {name} | {where} | {c.quality.get('p', float('nan')):.2f} | "
                    + " | ".join(f"{v[k]:.2f}" for k in CUES) + " |")  # fmt: skip
    return rows


def _main(args: argparse.Namespace) -> int:
    if not (args.dataset / "frames.jsonl").is_file():
        raise FileNotFoundError(f"{args.dataset}: no frames.jsonl (scripts/make_dataset.py table2-hard --out DIR)")
    opt = DetectOptions()
    rows = _sim(args.dataset, args.frames, opt)
    on = np.array([r["on"] for r in rows])
    hand = np.array([r["hand"] for r in rows])
    plank = ~on & np.array([r["lies"] == "plank" for r in rows])
    print(
        f"# Pipe against slab cues on {args.dataset} ({len(rows)} candidates: {on.sum()} on the pipe, "
        f"{plank.sum()} on planks; hand-accepted {hand.sum()}: {(hand & on).sum()} / {(hand & plank).sum()})\n"
    )
    print("| cue | pipe > plank, all | pipe > off, all | pipe > plank, accepted | pipe > off, accepted "
          "| median pipe / plank, accepted |\n|---|---|---|---|---|---|")  # fmt: skip
    for k in CUES:
        v = np.array([r[k] for r in rows], dtype=np.float64)
        print(f"| {k} | {roc_area(v[on], v[plank]):.3f} | {roc_area(v[on], v[~on]):.3f} | "
              f"{roc_area(v[hand & on], v[hand & plank]):.3f} | {roc_area(v[hand & on], v[hand & ~on]):.3f} | "
              f"{np.nanmedian(v[hand & on]):.2f} / {np.nanmedian(v[hand & plank]):.2f} |")  # fmt: skip
    X = np.array([r["features"] for r in rows])[hand]
    y = on[hand].astype(np.float64)
    g = np.array([r["group"] for r in rows])[hand]
    print(
        "\n## What each cue adds to the verifier's features (hand-accepted candidates, grouped 5-fold CV ROC "
        "area of a logistic fit, fold seeds 0 / 1 / 2)\n\n| features | seed 0 | seed 1 | seed 2 |\n|---|---|---|---|"
    )
    base = [cv_roc_area(X, y, g, seed=sd) for sd in range(3)]
    print("| FEATURES | " + " | ".join(f"{b:.4f}" for b in base) + " |")
    for k in CUES:
        extra = np.nan_to_num(np.minimum(np.array([r[k] for r in rows], dtype=np.float64)[hand], 3.0), nan=1.0)
        sc = [cv_roc_area(np.hstack([X, extra[:, None]]), y, g, seed=sd) for sd in range(3)]
        print(f"| + {k} | " + " | ".join(f"{v:.4f} ({v - b:+.4f})" for v, b in zip(sc, base, strict=True)) + " |")
    items: list[tuple[str, Callable]] = []
    if args.real is not None:
        labels = load_labels(args.real)
        which = split_of(labels)
        for lab in labels:
            if which[lab.file] == "tune":  # the held-out split is never read
                items.append((lab.file, lambda lab=lab: (cv2.imread(str(args.real / "images" / lab.file)), lab)))
    for folder in args.negatives:
        items += [(p.name, lambda p=p: (cv2.imread(str(p)), None)) for p in negative_images(folder)]
    if items:
        head = "| image | where | p | " + " | ".join(CUES) + " |\n" + "|---" * (len(CUES) + 3) + "|"
        print(f"\n## The detection the default detector makes on real photographs, its cues\n\n{head}")
        print("\n".join(_real_rows(items, opt)))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", type=Path, help="a table2-hard dataset (scripts/make_dataset.py table2-hard)")
    p.add_argument("--frames", type=int, default=None, help="first N frames (default all)")
    p.add_argument("--real", type=Path, default=None, help="real-pipes-dev-style dir (its tuning split only)")
    p.add_argument("--negatives", type=Path, action="append", default=[], help="folder of photos with no pipe")
    args = p.parse_args(argv)
    return run_operator(lambda: _main(args))


if __name__ == "__main__":
    raise SystemExit(main())
