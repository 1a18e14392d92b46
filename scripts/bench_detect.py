#!/usr/bin/env python
"""Benchmark the mono-camera pipeline per stage at 640x480: paper-faithful variant vs ours, side by side.

Paper-faithful: pre-processing at full resolution with an exact 15 px median, ROI_shape with per-pixel
cv2.kmeans on (hue, gradient), the paper's features and no cluster merging. Ours: the default DetectConfig
(320 px working resolution, median on a half-size copy, histogram K-means on background-residual features).
Both include the mono pose. Frames: the first --frames of a dataset directory (cycled to --n), or, without
one, frames rendered by the simulator (turbid lake water, orange and gray pipes, 1.8-3 m).

The paper (i7-3770): 74.82 ms for the whole mono processing, 149.6 ms for the shape segmentation alone.
Run on one core (OpenCV threads set to 1, as the target says).

Examples:
  python scripts/bench_detect.py                        # 200 frames cycled from 8 rendered ones
  python scripts/bench_detect.py --dataset data/table2  # frames from a dataset
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from detect.enhance import EnhanceOptions
from detect.evaluate import load_dataset, rocking_sequence
from detect.pipeline import DetectConfig, detect
from detect.roi import ShapeOptions

PAPER_MS = {"total": 74.82, "shape": 149.6}


def paper_config() -> DetectConfig:
    """The paper-faithful variant: full resolution, exact median, per-pixel K-means on (hue, gradient)."""
    return DetectConfig(
        enhance=EnhanceOptions(median_downscale=1),
        shape=ShapeOptions(
            kmeans="pixels",
            color_feature="hue",
            k=3,
            feature_bins=64,
            grad_weight=1.0,
            merge_colour=0.0,
            min_chroma=0,
            lines="hough",
            max_aspect=12.0,
            max_clutter=1.0,
        ),
        fallback_shapes=(),
        min_width_px=0.0,
        work_width=None,
        compute_roi=False,
    )


def hough_only_config() -> DetectConfig:
    """Ours with the paper's Hough segment pair only and one ROI_shape pass (the default before the contour
    sides, the clutter ring and the fallback pass were added)."""
    return DetectConfig(
        shape=ShapeOptions(lines="hough", max_aspect=12.0, max_clutter=1.0),
        fallback_shapes=(),
        min_width_px=0.0,
        compute_roi=False,
    )


def _frames(args: argparse.Namespace) -> list[tuple[np.ndarray, np.ndarray, float]]:
    if args.dataset is not None:
        recs = [r for r in load_dataset(args.dataset)[: args.frames]]
        out = []
        for r in recs:
            img = cv2.imread(str(r.image), cv2.IMREAD_COLOR)
            out.append((img, r.K, r.radius or 0.06))
        return out
    seq = rocking_sequence(args.frames, range_m=2.2, water="turbid-lake", kind="orange")
    seq += rocking_sequence(args.frames, range_m=2.2, water="turbid-lake", kind="gray", seed=1)
    return [(r.image, r.K, r.radius) for r in seq[:: max(1, len(seq) // args.frames)]][: args.frames]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, default=None, help="dataset directory (default: render frames)")
    ap.add_argument("--frames", type=int, default=8, help="distinct frames to load or render")
    ap.add_argument("--n", type=int, default=200, help="timed runs per variant (median reported)")
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads (the target is one core)")
    args = ap.parse_args(argv)
    cv2.setNumThreads(args.threads)
    frames = _frames(args)
    if not frames:
        print("error: no frames", file=sys.stderr)
        return 2
    timer = "cpu" if args.threads == 1 else "wall"
    variants = {
        "paper-faithful": replace(paper_config(), timer=timer),
        "ours, Hough pair only": replace(hough_only_config(), timer=timer),
        "ours": DetectConfig(compute_roi=False, timer=timer),
    }
    stages = ("enhance", "shape", "refine", "mono", "total")
    med: dict[str, dict[str, float]] = {}
    found: dict[str, int] = {}
    for name, cfg in variants.items():
        n_runs = args.n if name != "paper-faithful" else max(20, args.n // 5)  # the paper variant is slow; fewer runs
        times: dict[str, list[float]] = {s: [] for s in stages}
        hits = 0
        for i in range(n_runs):
            img, K, r = frames[i % len(frames)]
            det = detect(img, replace(cfg, K=K, radius=r))
            for s in stages:
                times[s].append(det.timings_ms.get(s, 0.0))
            hits += det.present
        med[name] = {s: float(np.median(v)) for s, v in times.items()}
        found[name] = hits
        print(f"{name}: {n_runs} runs, detected in {hits}/{n_runs}", file=sys.stderr)
    h, w = frames[0][0].shape[:2]
    clock = "CPU time of the thread" if timer == "cpu" else "wall time"
    print(f"ms per stage ({clock}), median, {w}x{h}, {args.threads} OpenCV thread(s)\n")
    print(
        "| stage | paper-faithful ms | ours, Hough pair only ms | ours ms | ratio (paper-faithful / ours)"
        " | paper (i7-3770) ms |"
    )
    print("|---|---|---|---|---|---|")
    for s in stages:
        p, hh, o = med["paper-faithful"][s], med["ours, Hough pair only"][s], med["ours"][s]
        ratio = f"{p / o:.1f}x" if o > 0 else "n/a"
        paper = f"{PAPER_MS[s]:.2f}" if s in PAPER_MS else ""
        print(f"| {s} | {p:.2f} | {hh:.2f} | {o:.2f} | {ratio} | {paper} |")
    print("\n| variant | frames detected |\n|---|---|")
    for name, hits in found.items():
        print(f"| {name} | {hits}/{args.n if name != 'paper-faithful' else max(20, args.n // 5)} |")
    ok = med["ours"]["total"] <= 10.0
    print(
        f"\nours, whole mono pipeline: {med['ours']['total']:.2f} ms median (target <= 10 ms): "
        + ("met" if ok else "NOT met")
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
