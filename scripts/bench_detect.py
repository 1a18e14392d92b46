#!/usr/bin/env python
"""Benchmark the mono-camera pipeline per stage (640x480 frames, or real photos of any size): paper-faithful variant
vs ours, side by side.

Paper-faithful: pre-processing at full resolution with an exact 15 px median, ROI_shape with per-pixel
cv2.kmeans on (hue, gradient), the paper's features and no cluster merging. Ours: the default DetectOptions
(256 px working resolution, median on a half-size copy, histogram K-means on background-residual features,
sub-pixel lines at full resolution); "Hough pair only": ours with the paper's line pair and one pass. All
include the mono pose. Frames: the first --frames of a dataset directory, or, without one, frames rendered by
the simulator (turbid lake water, orange and gray pipes at 2.2 m from a rocking support), or real photos
(--images: files or folders, no pose).

Timing is round-robin (each round runs every frame through every variant), about --n runs per variant, half
timed by the thread's CPU time (the stages' own cost, whatever else the machine runs) and half by the wall
clock; every stage gets its median and p99 over all runs, with ratios against the variants ours replaces
(the paper-faithful pipeline, ours with the Table I masks computed as the default did before) and against
the paper's figures (i7-3770: 74.82 ms for the whole mono processing, 149.6 ms for the shape segmentation).
--against CHECKOUT times that checkout's ours side by side with this one's in the same run (a worker process with
the checkout first on its path loads the same frames and takes its turn frame by frame, who goes first
alternating): before / after per stage, median and p99, under the same load. --profile prints, instead, the CPU
time per function (each without the profiled functions it calls) and calls per frame for the frames around the
median and the slowest 5 % -- what makes the tail. --save writes the figures as JSON;
--baseline reads such a file from an earlier run and adds a before / after column (not interleaved). Run on one
core (OpenCV threads set to 1, as the target says). Exit code 0 when ours takes <= 10 ms median and <= 20 ms
p99 of CPU time.

With --accuracy DATASET it scores, instead of timing, the literal paper-faithful variant, the corrected one
(:func:`paper_fixed_options`) and ours on a table2 dataset: on the frames the correction was chosen on
(--tune-frames, default 0:160 of table2 seed 0) and on the frames it did not see (the rest), with the verdict
on why the literal variant fails there.

Examples:
  python scripts/bench_detect.py                        # 8 rendered frames, 25 rounds
  python scripts/bench_detect.py --dataset data/table2  # frames from a dataset
  python scripts/bench_detect.py --accuracy data/table2 # the paper's variants' Table II figures and the verdict
  python scripts/bench_detect.py --dataset data/table2 --frames 80 --baseline before.json
  git archive <commit> | tar -x -C /tmp/before     # a checkout of the code before a change, then:
  python scripts/bench_detect.py --dataset data/table2 --frames 150 --n 450 --against /tmp/before
  python scripts/bench_detect.py --dataset data/table2 --frames 200 --n 600 --profile  # where the tail's time goes
  python scripts/bench_detect.py --images ../shared/data/tabb-rwhec-dataset1/images --frames 88 --n 264 --profile
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from detect import pipeline
from detect.enhance import EnhanceOptions
from detect.evaluation.detection import evaluate_dataset, load_dataset, rocking_sequence
from detect.pipeline import DetectOptions, detect
from detect.roi import (
    ClusterOptions,
    ColorFeature,
    FeatureOptions,
    KMeans,
    LinePairOptions,
    LineSource,
    RectangleOptions,
    ShapeOptions,
)
from detect.roi import _shape as roi_shape_module
from detect.silhouette import SilhouetteChecks
from robots.paper import PAPER_MS

# Measurements behind the defaults, from the commit history (on the simulator of their day; not re-measured by
# this script). Printed after the timings.
TUNING_RECORD = (
    "body extent (detect.body_extent): table2 mean mask IoU 0.640 -> 0.708 (seed 0), 0.615 -> 0.690 (seed 1);"
    " rocking sequence at 1.5 m, turbid lake 1491 +- 205 -> 1554 +- 28 mm (median error 13.0 -> 3.3 %), air"
    " 1477 +- 48 -> 1492 +- 12 mm (0.66 % both); table2 mono median error 21.5 -> 18.6 % (14.8 % before lines"
    " moved inwards only over floor-like colours, which the lab-cell wrist views needed)",
    "line pair: the Hough pair alone finds 46 % of table2's gray pipes and none of four close-up lab-cell wrist"
    " views; contour sides measured only when no Hough pair passes: ~10 % of the frame time",
    "region extent with line_gap_fraction 0.08: table2 gray recall +10 points, but 2 of the 46 EUVP photos"
    " detected (removed)",
    "CHROMA_SHAPE pass: ~4 % more table2 gray pipes (F 96.9 -> 97.8 % seed 0, 96.9 -> 98.4 % seed 1), EUVP"
    " still 0/46; max_contrast_cv 0.8: simulated pipes at most 0.72, EUVP straight patches 0.88-0.93",
    "max_clutter 0.45: pipes on the simulated seabeds at most 0.39",
    "CLOSE_UP_SHAPE as the first pass: its region takes in the pipe's shadow, mono distance off by ~20 %",
    "downscale: one INTER_AREA resize ~0.9 ms (640 -> 256 px); a two-step resize ~0.5 ms but in-air mask IoU"
    " 0.85 -> 0.79",
    "body evidence (detect.evidence; candidates of every pass judged by the body between their lines, ranked by"
    " shape score x strength, search ended at the first strength >= 0.5): table2 (965) F 97.8 -> 98.0 %, 1-FPR"
    " 98.6 -> 99.5 %, IoU 0.715 -> 0.717, mono median error 17.6 -> 17.5 %; table2-hard (300) F 86.5 -> 87.1 %,"
    " 1-FPR 22.1 -> 42.6 %, IoU 0.235 -> 0.311, detections on the pipe (IoU > 0.3) 72 -> 95 of 232;"
    " real-pipes-dev on-target 3/8 -> 6/8 (tuning split 2/6 -> 5/6); paired CPU time on 40 table2 frames 1.04x"
    " (median) the shape ranking alone; confident_strength 0.7 / 0.9: 105 / 113 on the pipe in table2-hard at"
    " 1.30x / 1.46x the mean time",
    "passes sharing their work (the CHROMA_SHAPE pass reuses the first pass's residual, DetectOptions.share_passes;"
    " roi_shape clusters only when a salient region can hold a candidate): detections identical on all 965 table2"
    " + 300 table2-hard frames; ROI_shape passes clustered per table2 frame 1.59 -> 1.23 (candidates judged 0.82"
    " either way); the same gate in the pipeline, by its own connected components with stats (0.5 ms), cost more"
    " than the K-means it saved. Ending the search at the first pass with an accepted, not confident, candidate"
    " (not kept): 0.01 (table2) / 0.12 (table2-hard) fewer passes per frame, IoU 0.7240 -> 0.7231 and"
    " 0.3287 -> 0.3195, F unchanged; k = 4 clusters: table2 IoU 0.7250, CPU 0.996x (not kept); working width 192"
    " with the pixel knobs scaled: CPU 0.80x, table2 F 97.95 -> 97.46, table2-hard F 87.78 -> 86.90 (not kept)",
    "exact cuts of issue 20 (roi_shape labelling by BBDT, np.median's per-call overhead gone, profiles and masks"
    " without full grids): detections identical on all 965 table2 + 300 table2-hard frames and on real-pipes-dev;"
    " not kept: the lab of enhance_lab without the BGR round trip (0.5 ms; table2 IoU 0.7254 -> 0.7204,"
    " table2-hard F 87.09 -> 85.27), a budget of 2 / 3 / 4 candidates judged per frame (table2-hard F 73.1 /"
    " 81.2 / 83.4), refinement on 24 / 36 samples (table2 IoU 0.7208 / 0.7234, table2-hard F 86.98 / 85.71)",
    "real photos (wave C2; Tabb's 88 office views 640x480, EUVP 256x256, real-pipes-dev, Middlebury): the cost is"
    " the search, not the image size -- a scene without a pipe runs all 3 passes, ~30 regions tested per pass, ~12"
    " contour sides, the unions and ~5 candidates judged (table2's median frame: 1.1 passes, 3 regions); ROI_shape's"
    " windows too sparse for a region skip their labelling (exact; Tabb 169 -> 78 labellings per frame, CPU 1.05x);"
    " not kept: the contour sides of the 6 largest skipped regions per pass only (4 fewer of Tabb's 25 detections,"
    " but a table2-hard detection moved)",
    "'floor' colour feature (residual across the floor's colour line; removed): first-pass table2 mask IoU"
    " 0.71 vs 0.64, no better mono distance, in-air algae floor IoU 0.85 -> 0.54, two EUVP false positives",
    "issue 20, wave 9: the clutter ring by one distance transform (r^2 + r/2) instead of a (2r + 1) elliptic"
    " dilation (1.97 -> 0.39 ms a call on stereo-air lefts, 0.27 -> 0.15 on table2-hard; 2 of 440 detections moved"
    " by under a pixel's worth, Table II identical on table2, table2-hard seeds 0 and 1 and real-pipes-dev); the"
    " unions built pass by pass and their contour sides only while they can rank, BBDT labelling (exact); not"
    " kept: contour sides largest first until 3 passed (CPU 0.99x on table2-hard: the budget rarely binds), one"
    " sort for both contour sides (exact, no faster: the cost is spread over ~100 small numpy calls and the Huber"
    " fits)",
    "issue 20, wave 9, not kept: a Huber line fit of our own for cv2.fitLine(DIST_HUBER) (IRLS from the"
    " total-least-squares start, 3 steps, c 1.345 px, both contour sides / every silhouette line in one stack):"
    " no faster (numpy's per-call overhead: 77 vs 88 us a pair of sides under load, contour_sides 0.98x on 664"
    " recorded calls, whole frame 0.99x table2 / 1.01x table2-hard / 0.97x stereo-air lefts) and it moved"
    " detections (OpenCV's fit is the best of 20 random starts by the L1 distance, ~0.2 deg from the Huber optimum"
    " at the median): in both places real-pipes-dev 7/8 -> 6/8 on target, table2-hard on-target F 68.1 -> 67.5,"
    " 1-FPR 63.2 -> 60.3; in contour_sides only table2-hard 1-FPR 63.2 -> 61.8, hard8-s1 F 85.9 -> 85.8",
)


def paper_options() -> DetectOptions:
    """The paper-faithful variant: full resolution, exact median, per-pixel K-means on (hue, gradient)."""
    return DetectOptions(
        enhance=EnhanceOptions(median_downscale=1),
        shape=ShapeOptions(
            features=FeatureOptions(color=ColorFeature.HUE, grad_bins=64, grad_weight=1.0, min_chroma=0),
            clustering=ClusterOptions(method=KMeans.PIXELS, k=3, merge_colour=0.0),
            lines=LinePairOptions(source=LineSource.HOUGH),
            rectangle=RectangleOptions(max_aspect=12.0, max_clutter=1.0),
        ),
        fallback_shapes=(),
        unions=None,
        checks=SilhouetteChecks(min_width_px=0.0),
        work_width=None,
        compute_roi=False,
    )


def paper_fixed_options() -> DetectOptions:
    """The paper-faithful variant with the two faults of its configuration corrected (issue 15, item 5).

    The paper's: the pre-processing, per-pixel K-means on (hue, gradient), no cluster merging, the Hough segment
    pair, the rectangle test, one pass. Fixes: the 256 px working width (the pixel thresholds of the regions,
    lines and rectangle test are tuned at it; the literal variant applies them at 640 px), the gradient at 0.1
    of the hue's weight (at 1.0 it swamps the hue and the clusters follow edges, not colours) and k = 4
    clusters (the paper's 3 merge the pipe with the seabed's darker blotches). Chosen on: table2 seed 0 frames
    0-159, the largest F of 8 variants (working width 640 / 256, gradient weight 1.0 / 0.3 / 0.1 / 0, k 3 / 4,
    minimum chroma 0 / 20); ``--accuracy`` reports it on the frames it did not see.
    """
    p = paper_options()
    feat = replace(p.shape.features, grad_weight=0.1)
    shape = replace(p.shape, features=feat, clustering=replace(p.shape.clustering, k=4))
    return replace(p, work_width=256, shape=shape)


def paper_accuracy(dataset: Path, tune: slice) -> int:
    """Print Table II figures of the literal and the corrected paper variant and of ours on the ``tune`` frames
    of ``dataset`` and on the rest, and the verdict on the literal variant. Returns the exit code (0)."""
    records = load_dataset(dataset)
    splits = {"tuning frames": records[tune], "frames not seen": records[: tune.start] + records[tune.stop :]}
    variants = {
        "paper-faithful (literal)": paper_options(),
        "paper-faithful, corrected": paper_fixed_options(),
        "ours": DetectOptions(compute_roi=False),
    }
    print(f"Table II figures on {dataset} (tuning frames {tune.start}:{tune.stop}, the rest not seen)\n")
    print("| variant | frames | orange found | gray found | false alarms | F % | 1-FPR % | mask IoU |")
    print("|---|---|---|---|---|---|---|---|")
    found: dict[tuple[str, str], dict[str, dict[str, int]]] = {}
    for split, recs in splits.items():
        if not recs:
            continue
        for name, cfg in variants.items():
            rep = evaluate_dataset(recs, cfg, table1=False, progress=False)
            c, m = rep.counts, rep.metrics["total"]
            found[name, split] = c
            o, g, t = c["orange"], c["gray"], c["total"]
            print(
                f"| {name} | {split} ({len(recs)}) | {o['TP']}/{o['TP'] + o['FN']} | {g['TP']}/{g['TP'] + g['FN']} |"
                f" {t['FP']}/{t['FP'] + t['TN']} | {m['F']:.1f} | {m['1-FPR']:.1f} | {rep.iou_mean:.3f} |"
            )
    seen = found.get(("paper-faithful, corrected", "frames not seen"))
    if seen is not None:
        o, g = seen["orange"], seen["gray"]
        print(
            "\nverdict: the variant's configuration is at fault for the orange pipes (corrected, it finds"
            f" {o['TP']} of {o['TP'] + o['FN']} on frames it did not see), the dataset for the gray ones"
            f" ({g['TP']} of {g['TP'] + g['FN']}): in the simulated turbid lake a gray pipe has no hue contrast to"
            " the water, and the paper's hue feature cannot see it; ours clusters lightness and chroma residuals."
        )
    return 0


def hough_only_options() -> DetectOptions:
    """Ours with the paper's Hough segment pair only and one ROI_shape pass (the default before the contour
    sides, the clutter ring and the fallback pass were added)."""
    return DetectOptions(
        shape=ShapeOptions(
            lines=LinePairOptions(source=LineSource.HOUGH), rectangle=RectangleOptions(max_aspect=12.0, max_clutter=1.0)
        ),
        fallback_shapes=(),
        checks=SilhouetteChecks(min_width_px=0.0),
        compute_roi=False,
    )


def before_options() -> DetectOptions:
    """Ours as before the passes shared their work (``share_passes=False``): every ROI_shape pass computes its
    own residual and clusters whatever its salient pixels hold (the same detections)."""
    return DetectOptions(compute_roi=False, share_passes=False)


def _counting() -> dict[str, int]:
    """Count the ROI_shape passes that cluster (K-means run) and the candidates judged by :func:`detect` (wraps
    the module functions for this process)."""
    counts = {"passes": 0, "judged": 0}
    cluster, judge = roi_shape_module.cluster, pipeline.judge_candidate

    def counted_cluster(*a, **k):  # noqa: ANN002, ANN003, ANN202
        counts["passes"] += 1
        return cluster(*a, **k)

    def counted_judge(*a, **k):  # noqa: ANN002, ANN003, ANN202
        counts["judged"] += 1
        return judge(*a, **k)

    roi_shape_module.cluster, pipeline.judge_candidate = counted_cluster, counted_judge
    return counts


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def image_files(paths: list[Path]) -> list[Path]:
    """The image files among ``paths`` (a file as it is; a folder's images, its subfolders' too, sorted)."""
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            out += sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
        else:
            out.append(p)
    return out


def _frames(args: argparse.Namespace) -> list[tuple[np.ndarray, np.ndarray | None, float | None]]:
    """The frames to time: ``(BGR image, K, radius)``; photos (``--images``) have no K and no radius (no pose)."""
    if args.images:
        out = []
        for f in image_files(args.images)[: args.frames]:
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"--images: {f} is not an image OpenCV can read; give image files or folders")
            out.append((img, None, None))
        return out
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


def _sizes(frames: list[tuple[np.ndarray, np.ndarray | None, float | None]]) -> str:
    """The frames' sizes, W x H: the one size, or how many sizes, the range of pixel counts and their median."""
    shapes = sorted({f[0].shape[1::-1] for f in frames}, key=lambda wh: wh[0] * wh[1])
    if len(shapes) == 1:
        return "{}x{}".format(*shapes[0])
    mp = np.median([f[0].shape[0] * f[0].shape[1] for f in frames]) / 1e6
    return "{} sizes, {}x{} to {}x{} (median {:.2f} Mpx)".format(len(shapes), *shapes[0], *shapes[-1], mp)


STAGES = ("enhance", "roi", "shape", "refine", "mono", "total")

# The functions --profile times (module, name as the caller looks it up); each one's time excludes the others'.
PROFILED = (
    ("detect.pipeline", ("downscale", "enhance", "shape_features", "roi_shape", "measure_skipped_sides",
                         "cluster_unions", "valid_area_full", "judge_candidate", "refine_silhouette", "body_evidence",
                         "flat_patch", "body_extent_lines", "_full_mask", "band_mask")),
    ("detect.roi._shape", ("cluster", "rectangle_test", "clutter_checked", "join_fragments", "_components",
                           "outer_contour")),
    ("detect.roi._rectangle", ("hough_pair", "contour_sides")),
    ("detect.body_extent", ("straighten_silhouette",)),
)  # fmt: skip


def profile(frames: list[tuple[np.ndarray, np.ndarray, float]], rounds: int) -> int:
    """--profile: this thread's CPU time per function (:data:`PROFILED`, each without the time of the profiled
    functions it calls; "detect (rest)" the remainder of :func:`detect`) and calls per frame, for the frames
    around the median (40-60 % of the frames by their median total) and the slowest 5 % (95-100 %), over
    ``rounds`` runs of every frame. Tells what makes the tail: passes, candidates, contour sides, unions."""
    acc: dict[str, list[float]] = {}
    stack: list[float] = []
    saved = []

    def timed(label: str, f):  # noqa: ANN001, ANN202
        def g(*a, **k):  # noqa: ANN002, ANN003, ANN202
            t0 = time.thread_time()
            stack.append(0.0)
            try:
                return f(*a, **k)
            finally:
                dt = time.thread_time() - t0
                inner = stack.pop()
                cell = acc.setdefault(label, [0.0, 0])
                cell[0] += dt - inner
                cell[1] += 1
                if stack:
                    stack[-1] += dt

        return g

    for mod_name, names in PROFILED + (("detect.pipeline", ("detect",)),):
        mod = importlib.import_module(mod_name)
        for name in (n for n in names if hasattr(mod, n)):  # an older checkout may lack one (PYTHONPATH=it)
            saved.append((mod, name, getattr(mod, name)))
            setattr(mod, name, timed("detect (rest)" if name == "detect" else name, getattr(mod, name)))
    per: list[list[dict[str, list[float]]]] = [[] for _ in frames]
    bar = tqdm(total=rounds * len(frames), desc="profile", unit="frame", disable=not sys.stderr.isatty())
    try:
        for _ in range(rounds):
            for f, (img, K, rad) in enumerate(frames):
                acc.clear()
                pipeline.detect(img, DetectOptions(K=K, radius=rad, clock=time.thread_time))
                per[f].append({k: list(v) for k, v in acc.items()})
                bar.update(1)
    finally:
        bar.close()
        for mod, name, fn in saved:
            setattr(mod, name, fn)
    labels = sorted({k for runs in per for run in runs for k in run})
    total = np.array([np.median([sum(v[0] for v in run.values()) for run in runs]) for runs in per]) * 1e3
    order = np.argsort(total, kind="stable")
    n = len(order)
    groups = {"median frames (40-60 %)": order[int(0.4 * n) : max(int(0.6 * n), int(0.4 * n) + 1)],
              "tail frames (95-100 %)": order[min(int(0.95 * n), n - 1) :]}  # fmt: skip

    def cell(k: str, sel: np.ndarray) -> tuple[float, float]:
        ms = [np.median([run.get(k, [0.0, 0])[0] for run in per[i]]) * 1e3 for i in sel]
        calls = [np.median([run.get(k, [0.0, 0])[1] for run in per[i]]) for i in sel]
        return float(np.mean(ms)), float(np.mean(calls))

    rows = sorted(labels, key=lambda k: -cell(k, groups["tail frames (95-100 %)"])[0])
    print(f"CPU ms per frame by function (each without the profiled functions it calls), {n} frames"
          f" ({_sizes(frames)}) x {rounds} rounds, load average {os.getloadavg()[0]:.2f}; mean over each group of"
          " the frames' medians\n")  # fmt: skip
    print("| function | " + " | ".join(f"{g}: ms (calls)" for g in groups) + " |")
    print("|---" * (len(groups) + 1) + "|")
    for k in rows:
        print(f"| {k} | " + " | ".join("{:.2f} ({:.1f})".format(*cell(k, sel)) for sel in groups.values()) + " |")
    print("| **total** | " + " | ".join(f"**{total[sel].mean():.2f}**" for sel in groups.values()) + " |")
    print(f"\nper-frame total, median {np.median(total):.2f} ms, p95 {np.percentile(total, 95):.2f}, p99"
          f" {np.percentile(total, 99):.2f}")  # fmt: skip
    return 0


class Checkout:
    """Ours as another checkout has it (``--against``): a worker process with that checkout first on its path
    loads the same frames and times one detection per request, so its runs interleave with this process's frame
    by frame (the same load on both; CPU time is each process's own thread)."""

    def __init__(self, path: Path, args: argparse.Namespace) -> None:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--serve", "--frames", str(args.frames),
               "--threads", str(args.threads)]  # fmt: skip
        if args.dataset is not None:
            cmd += ["--dataset", str(args.dataset.resolve())]
        cmd += ["--images", *(str(p.resolve()) for p in args.images)] if args.images else []
        env = dict(os.environ, PYTHONPATH=str(path.resolve()))
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)

    def __call__(self, frame: int, clock: str) -> tuple[dict[str, float], bool]:
        self.proc.stdin.write(f"{frame} {clock}\n")
        self.proc.stdin.flush()
        reply = json.loads(self.proc.stdout.readline())
        return reply["timings"], reply["present"]

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def _serve(args: argparse.Namespace) -> int:
    """The worker of :class:`Checkout`: one line ``FRAME CLOCK`` in, one JSON line of stage timings out."""
    frames = _frames(args)
    for line in sys.stdin:
        f, clock = line.split()
        img, K, rad = frames[int(f)]
        det = detect(img, DetectOptions(K=K, radius=rad, clock=CLOCKS[clock]))
        print(json.dumps({"timings": det.timings_ms, "present": det.present}), flush=True)
    return 0
CLOCKS = {"CPU": time.thread_time, "wall": time.perf_counter}


def _stats(runs: list[list[dict[str, float]]]) -> dict[str, tuple[float, float, float]]:
    """Per stage: the median and p99 over every run, and the "best" (median over frames of each frame's fastest
    run), ms."""
    flat = [x for fr in runs for x in fr]
    fastest = [min(fr, key=lambda x: x["total"]) for fr in runs if fr]
    return {
        st: (
            float(np.median([x[st] for x in flat])),
            float(np.percentile([x[st] for x in flat], 99)),
            float(np.median([x[st] for x in fastest])),
        )
        for st in STAGES
    }


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}x" if min(a, b) > 0.005 else "n/a"  # n/a: a stage one of them does not run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, default=None, help="dataset directory (default: render frames)")
    ap.add_argument("--images", type=Path, nargs="+", default=None, metavar="PATH",
                    help="real photos instead (files or folders, any size; no pose): the first --frames of them")
    ap.add_argument("--frames", type=int, default=8, help="distinct frames to load or render")
    ap.add_argument("--n", type=int, default=200, help="timed runs per variant (median reported)")
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads (the target is one core)")
    ap.add_argument("--accuracy", type=Path, default=None, help="table2 dataset: score the paper's variants instead")
    ap.add_argument("--tune-frames", default="0:160", help="START:STOP, the frames the correction was chosen on")
    ap.add_argument("--quick", action="store_true", help="time only ours against ours with the passes apart")
    ap.add_argument("--save", type=Path, default=None, help="write the figures to this JSON file")
    ap.add_argument("--against", type=Path, default=None,
                    help="another checkout's root: its ours timed side by side, frame by frame (before / after)")
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)  # the --against worker
    ap.add_argument("--profile", action="store_true",
                    help="CPU time per function for the median and the slowest 5%% of the frames (--n runs per frame)")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="a --save file of an earlier run (e.g. another checkout): before / after")  # fmt: skip
    args = ap.parse_args(argv)
    cv2.setNumThreads(args.threads)
    if args.accuracy is not None:
        try:
            a, b = (int(x) for x in args.tune_frames.split(":"))
        except ValueError:
            print(f"error: --tune-frames must be START:STOP, got {args.tune_frames!r}", file=sys.stderr)
            return 2
        return paper_accuracy(args.accuracy, slice(a, b))
    if args.serve:
        return _serve(args)
    if args.against is not None and not (args.against / "detect" / "pipeline.py").is_file():
        print(f"error: --against {args.against}: not a checkout (no detect/pipeline.py)", file=sys.stderr)
        return 2
    if args.images and args.dataset is not None:
        print("error: give --images or --dataset, not both", file=sys.stderr)
        return 2
    try:
        frames = _frames(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not frames:
        print("error: no frames", file=sys.stderr)
        return 2
    if args.profile:
        return profile(frames, max(1, args.n // len(frames)))
    base = json.loads(args.baseline.read_text()) if args.baseline else None
    variants = {
        "paper-faithful": paper_options(),
        "ours, Hough pair only": hough_only_options(),
        "ours, with Table I masks": DetectOptions(compute_roi=True),  # the default before compute_roi went off
        "ours, passes apart": before_options(),
        "ours": DetectOptions(compute_roi=False),
    }
    if args.quick:
        variants = {k: v for k, v in variants.items() if k in ("ours, passes apart", "ours")}
    if args.against is not None:
        variants = {"before (--against)": Checkout(args.against, args), "ours": variants["ours"]}
    rounds = max(2, args.n // len(frames))
    # Round-robin: every frame through every variant in each round, so a change of machine load hits all
    # alike; even rounds time the stages by this thread's CPU time, odd rounds by the wall clock. The
    # paper-faithful variant is slow and runs in two rounds of every ten only.
    runs = {c: {v: [[] for _ in frames] for v in variants} for c in CLOCKS}
    hits: dict[str, int] = dict.fromkeys(variants, 0)
    counts = _counting()
    work: dict[str, list[int]] = {v: [0, 0] for v in variants}  # passes clustered, candidates judged
    for r in range(rounds):
        clock = "CPU" if r % 2 == 0 else "wall"
        for f, (img, K, rad) in enumerate(frames):
            order = list(variants.items())
            for name, cfg in order if (r // 2 + f) % 2 == 0 else order[::-1]:  # who goes first alternates
                if name == "paper-faithful" and r % 10 > 1:
                    continue
                n0 = dict(counts)
                if isinstance(cfg, Checkout):
                    timings, present = cfg(f, clock)
                else:
                    det = detect(img, replace(cfg, K=K, radius=rad, clock=CLOCKS[clock]))
                    timings, present = det.timings_ms, det.present
                runs[clock][name][f].append({st: timings.get(st, 0.0) for st in STAGES})
                hits[name] += present
                work[name][0] += counts["passes"] - n0["passes"]
                work[name][1] += counts["judged"] - n0["judged"]
    for cfg in variants.values():
        if isinstance(cfg, Checkout):
            cfg.close()
    print(
        f"ms per stage, {_sizes(frames)}, {args.threads} OpenCV thread(s), {len(frames)} frames x {rounds} rounds"
        f" (half timed by the thread's CPU time, half by the wall clock), load average {os.getloadavg()[0]:.2f};"
        " median / p99 over every run. The paper (i7-3770) gives the whole mono processing and the shape"
        " segmentation alone.\n"
    )
    stats = {c: {v: _stats(runs[c][v]) for v in variants} for c in CLOCKS}
    names = list(variants)
    ref = {"paper-faithful": "paper-faithful", "with Table I": "ours, with Table I masks",
           "passes apart": "ours, passes apart", "before": "before (--against)"}  # fmt: skip
    ref = {k: v for k, v in ref.items() if v in variants}
    for c in CLOCKS:
        head = " | ".join(f"{v} median / p99" for v in names)
        cols = " | ".join(f"{k} / ours" for k in ref) + " | paper / ours"
        if base:
            cols += " | before / after (ours, median)"
        print(f"**{c} time**\n\n| stage | {head} | {cols} |")
        print("|---" * (len(names) + len(ref) + 2 + bool(base)) + "|")
        for st in STAGES:
            ours = stats[c]["ours"][st][0]
            cells = " | ".join(f"{stats[c][v][st][0]:.2f} / {stats[c][v][st][1]:.2f}" for v in names)
            paper = f"{PAPER_MS[st]:.2f} ms: {_ratio(PAPER_MS[st], ours)}" if st in PAPER_MS else ""
            ratios = " | ".join(_ratio(stats[c][v][st][0], ours) for v in ref.values())
            row = f"| {st} | {cells} | {ratios} | {paper} |"
            if base:
                before = base["stats"][c]["ours"][st][0]
                row += f" {before:.2f} -> {ours:.2f} ms: {_ratio(before, ours)} |"
            print(row)
        print()
    print("| variant | frames detected | ROI_shape passes clustered per frame | candidates judged per frame |")
    print("|---|---|---|---|")
    for name in names:
        n_runs = sum(len(fr) for c in CLOCKS for fr in runs[c][name])
        if isinstance(variants[name], Checkout):  # counted in this process only
            print(f"| {name} | {hits[name]}/{n_runs} | n/a | n/a |")
            continue
        print(f"| {name} | {hits[name]}/{n_runs} | {work[name][0] / n_runs:.2f} | {work[name][1] / n_runs:.2f} |")
    med, p99, best = stats["CPU"]["ours"]["total"]
    ok = med <= 10.0 and p99 <= 20.0
    print(
        f"\nours, whole mono pipeline, CPU: median {med:.2f} ms, p99 {p99:.2f} ms (targets <= 10 and <= 20 ms): "
        + ("met" if ok else "NOT met")
        + f"; each frame's fastest run, median over frames: {best:.2f} ms (the least disturbed figure)"
    )
    if args.save:
        record = {"frames": len(frames), "rounds": rounds, "load": os.getloadavg()[0], "stats": stats}
        args.save.write_text(json.dumps(record, indent=1) + "\n")
    print("\ntuning record (from the commit history, measured then; not re-measured here):")
    for line in TUNING_RECORD:
        print(f"- {line}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
