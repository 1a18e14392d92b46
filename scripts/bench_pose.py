#!/usr/bin/env python
"""Benchmark the stereo pose stages side by side, in milliseconds, with ratios.

Rows: block matching on the full rectified frame vs only the target's ROI (the paper saved 15 % per frame);
reprojection full vs ROI; normals from the organized ROI cloud vs k-NN PCA on the same points; on PCL's mug cloud
our organized normals vs PCL 1.13's k=50 normals (760 ms) and our RANSAC vs PCL's cylinder stage (55 ms); and the
three estimators on the stereo-air target clouds (20k points) and on the mug (23843 points), PSO and DE relative to
RANSAC (the paper's ordering; target >= 10x); and the whole stereo frame (``detect_stereo`` with the mono ROI) as
the paper runs it (cloud fit only) vs with the right contours, silhouette stereo and the fusion, with the
fused frame's stage medians (issue 16's budget: one camera frame, 33 ms). Medians of process CPU time over
``--repeat`` runs; OpenCV and BLAS on one thread (``OPENBLAS_NUM_THREADS=1`` is set before numpy loads).

Frames: the first ``--frames`` pairs of a stereo-air dataset (``--dataset``), else a few rendered into a temporary
folder by the simulator.

Examples:
  python scripts/bench_pose.py
  python scripts/bench_pose.py --dataset data/stereo-air --frames 5 --repeat 5
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: one thread, so CPU time is this job's work

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from detect.cylinder import (
    CylinderCriterion,
    DEOptions,
    LocalConsensusOptions,
    PSOOptions,
    RansacOptions,
    fit_cylinder,
)
from detect.enhance import enhance
from detect.evaluation.pose import _assign_components, samples_from_dataset
from detect.pcd import read_pcd
from detect.stereo import (
    MatcherOptions,
    compute_disparity,
    estimate_normals_knn,
    evaluate_disparity,
    organized_normals,
    reproject_roi,
)
from detect.stereo_pipeline import StereoOptions, detect_stereo, matcher_for_depth_range, roi_cloud

REPO = Path(__file__).resolve().parents[1]
MUG = REPO / "tests" / "data" / "pcl-mug"
PCL_MS = {"normals": 760.0, "cylinder": 55.0}


def _median_ms(repeat: int, fn, *args, **kwargs) -> float:
    """Median process CPU time (ms) of ``fn(*args, **kwargs)`` over ``repeat`` runs. CPU time, not wall time: on a
    shared machine the wall clock mostly measures the other jobs (OpenCV and BLAS run on one thread here)."""
    ts = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn(*args, **kwargs)
        ts.append(1e3 * (time.process_time() - t0))
    return float(np.median(ts))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, default=None, help="stereo-air dataset dir (default: render 3 pairs)")
    p.add_argument("--frames", type=int, default=3, help="pairs to use (default: %(default)s)")
    p.add_argument("--repeat", type=int, default=3, help="runs per measurement, median reported (default: 3)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.frames < 1 or args.repeat < 1:
        p.error("--frames and --repeat must be >= 1")
    cv2.setNumThreads(1)
    tmp = None
    ds = args.dataset
    if ds is None:
        from robots.sim.dataset import write_dataset

        tmp = tempfile.TemporaryDirectory(prefix="bench_pose_")
        ds = Path(tmp.name)
        print(f"rendering {args.frames} stereo-air pairs ...", file=sys.stderr)
        write_dataset(ds, "stereo-air", frames=args.frames, seed=args.seed, progress=False)

    cfg = StereoOptions()
    rows: dict[str, list[float]] = {k: [] for k in ("bm_full", "bm_roi", "rep_full", "rep_roi", "n_org", "n_knn")}
    fits: dict[str, list[float]] = {"ransac": [], "pso": [], "de": []}
    npts = []
    for s in samples_from_dataset(ds, args.frames):
        rect = s.rectification
        L, R = rect.remap(s.left, s.right)
        opt = matcher_for_depth_range(rect.P2, cfg.cloud.depth_range, cfg.cloud.block_size)
        for comp, _j in _assign_components(s, 1500)[:1]:
            m = cv2.remap(comp.astype(np.uint8) * 255, *rect.maps[0], cv2.INTER_NEAREST) > 127
            ys, xs = np.nonzero(m)
            roi = (int(xs.min()) - 16, int(ys.min()) - 16, int(np.ptp(xs)) + 33, int(np.ptp(ys)) + 33)
            full = compute_disparity(L, R, opt)
            part = compute_disparity(L, R, opt, roi)
            rep = args.repeat
            rows["bm_full"].append(_median_ms(rep, compute_disparity, L, R, opt))
            rows["bm_roi"].append(_median_ms(rep, compute_disparity, L, R, opt, roi))
            rows["rep_full"].append(_median_ms(rep, reproject_roi, full, rect.Q, R1=rect.R1))
            rows["rep_roi"].append(_median_ms(rep, reproject_roi, part, rect.Q, R1=rect.R1))
            cloud = reproject_roi(part, rect.Q, R1=rect.R1)
            rows["n_org"].append(_median_ms(rep, organized_normals, cloud.points, step=3, smoothing=4))
            P, N, _, _ = roi_cloud(L, R, rect, roi, cfg.cloud, m)
            rng = np.random.default_rng(args.seed)
            if len(P) > cfg.cloud.max_points:
                sel = rng.choice(len(P), cfg.cloud.max_points, replace=False)
                P, N = P[sel], N[sel]
            npts.append(len(P))
            rows["n_knn"].append(_median_ms(1, estimate_normals_knn, P, k=20))
            crit = CylinderCriterion(distance_threshold=0.01, radius_range=(0.01, 0.25))
            for meth in fits:
                n_rep = rep if meth == "ransac" else 1
                fits[meth].append(_median_ms(n_rep, fit_cylinder, P, N, meth, crit, seed=args.seed))

    med = {k: float(np.median(v)) for k, v in rows.items() if v}
    fmed = {k: float(np.median(v)) for k, v in fits.items() if v}
    # PCL's mug cloud.
    cloud = read_pcd(MUG / "table_scene_mug_stereo_textured.pcd").xyz()
    mug_org = _median_ms(args.repeat, organized_normals, cloud)
    dump = np.loadtxt(MUG / "mug_cylinder_stage_input_full.xyzn")
    Pm, Nm = dump[:, :3], dump[:, 3:]
    # PCL's tutorial criterion on its mug, with the local consensus (what competes on PCL's inlier count).
    mug_crit = CylinderCriterion(distance_threshold=0.05, normal_weight=0.1, radius_range=(0.0, 0.1))
    consensus = LocalConsensusOptions()
    mug_opts = {"ransac": RansacOptions(local_consensus=consensus), "pso": PSOOptions(local_consensus=consensus),
                "de": DEOptions(local_consensus=consensus)}  # fmt: skip
    mug = {
        m: _median_ms(
            args.repeat if m == "ransac" else 1, fit_cylinder, Pm, Nm, m, mug_crit, mug_opts[m], seed=args.seed
        )
        for m in fits
    }

    print(
        f"Stereo pose stages, CPU ms (median of {args.repeat}; {len(npts)} targets, "
        f"median {np.median(npts):.0f} points)"
    )
    print()
    print("| stage | variant A | ms | variant B | ms | B / A |")
    print("| --- | --- | --- | --- | --- | --- |")

    def row(stage, a, ta, b, tb):
        print(f"| {stage} | {a} | {ta:.1f} | {b} | {tb:.1f} | {tb / ta:.2f} |")

    row("block matching (BM, 9 px)", "full frame 640x480", med["bm_full"], "target ROI", med["bm_roi"])
    row("reprojection", "full frame", med["rep_full"], "target ROI", med["rep_roi"])
    row("normals (ROI cloud)", "organized (ours)", med["n_org"], "k-NN PCA k=20", med["n_knn"])
    row("normals, PCL mug 640x480", "organized (ours)", mug_org, "PCL 1.13 k=50 (reported)", PCL_MS["normals"])
    row(
        "cylinder fit, mug 23843 pts",
        "RANSAC + consensus",
        mug["ransac"],
        "PCL 1.13 RANSAC (reported)",
        PCL_MS["cylinder"],
    )
    for m in ("pso", "de"):
        row(f"cylinder fit, stereo-air {np.median(npts):.0f} pts", "RANSAC", fmed["ransac"], m.upper(), fmed[m])
        row("cylinder fit, mug 23843 pts (+ consensus)", "RANSAC", mug["ransac"], m.upper(), mug[m])
    saving = 100 * (1 - med["bm_roi"] / med["bm_full"])
    print()
    print(f"ROI block matching saves {saving:.0f} % of the full-frame time (the paper: 15 %).")
    _whole_frame(ds, args.frames, args.repeat)
    _middlebury(args.repeat)
    if tmp is not None:
        tmp.cleanup()
    return 0


def _whole_frame(ds: Path, frames: int, repeat: int) -> None:
    """CPU ms of one whole stereo frame (raw pair in, mono ROI, cloud fit) without and with the silhouettes and
    the fusion, and the fused frame's stage medians (wall ms of the single-threaded stages)."""
    paper, fused, moved, stages = [], [], [], {}
    for s in samples_from_dataset(ds, frames):
        r = s.cylinders[0].radius  # a known radius, as the grasp has (the moved right contours need it)
        off = StereoOptions(silhouette=None, radius=r)
        on = StereoOptions(radius=r)
        paper.append(_median_ms(repeat, detect_stereo, s.left, s.right, s.rectification, off))
        fused.append(_median_ms(repeat, detect_stereo, s.left, s.right, s.rectification, on))
        moved.append(_median_ms(repeat, detect_stereo, s.left, s.right, s.rectification,
                                StereoOptions(radius=r, detect_right=False)))  # fmt: skip
        for k, v in detect_stereo(s.left, s.right, s.rectification, on).timings_ms.items():
            stages.setdefault(k, []).append(v)
    a, b, c = float(np.median(paper)), float(np.median(fused)), float(np.median(moved))
    print()
    print(f"Whole stereo frame, CPU ms (median over {len(paper)} stereo-air pairs x {repeat} runs)")
    print()
    print("| frame | variant A | ms | variant B | ms | B / A |")
    print("| --- | --- | --- | --- | --- | --- |")
    print(f"| detect_stereo, mono ROI | cloud fit (paper) | {a:.1f} | + right contours (mono stage), silhouettes, "
          f"fusion | {b:.1f} | {b / a:.2f} |")  # fmt: skip
    print(f"| detect_stereo, mono ROI | cloud fit (paper) | {a:.1f} | + right contours moved from the left, "
          f"silhouettes, fusion | {c:.1f} | {c / a:.2f} |")  # fmt: skip
    print()
    print("Fused frame, stage medians (ms): " + ", ".join(f"{k} {np.median(v):.1f}" for k, v in stages.items()))
    print(f"One camera frame is 33 ms: the fused frame takes {b / 33.3:.1f} frames on one core "
          f"({c / 33.3:.1f} with the moved right contours).")  # fmt: skip


def _middlebury(repeat: int) -> None:
    """Matcher accuracy on Middlebury (../shared/data): bad-1/bad-2 % on Cones (non-occluded, unmatched = bad) and
    the metric depth error on Motorcycle (Z = f B / (d + doffs)), next to OpenCV's reference numbers."""
    base = REPO.parent / "shared" / "data" / "middlebury"
    if not base.is_dir():
        print(f"\n(Middlebury not found at {base}: accuracy table skipped)")
        return
    cones = base / "cones-2003-q"
    L, R = cv2.imread(str(cones / "left.png")), cv2.imread(str(cones / "right.png"))
    gt = cv2.imread(str(cones / "disp_left_gt.tif"), cv2.IMREAD_UNCHANGED)
    nonocc = cv2.imread(str(cones / "nonocc_mask.png"))[..., 0] > 0
    moto = base / "motorcycle-2014-q"
    ML, MR = cv2.imread(str(moto / "left.png")), cv2.imread(str(moto / "right.png"))
    mgt = np.load(moto / "disp_gt.npz")["arr_0"]
    f, B, doffs = 994.978, 0.193001, 31.086  # px, m, px (SOURCE.md)
    sgbm = MatcherOptions("sgbm", block_size=5, P1=200, P2=800)
    variants = [
        ("BM 15 px, no pad (OpenCV ref 16.0 / 15.4)", MatcherOptions(pad_left=False), False),
        ("BM 15 px, left pad (ours)", MatcherOptions(), False),
        ("BM 9 px, left pad (stereo path)", MatcherOptions(block_size=9), False),
        ("SGBM 5 px P1 200 P2 800 (OpenCV ref 5.5 / 4.6)", sgbm, False),
        ("BM 9 px on the enhanced pair (contrast mask + CLAHE)", MatcherOptions(block_size=9), True),
        ("SGBM 5 px on the enhanced pair", sgbm, True),
    ]
    print()
    print("Middlebury: Cones non-occluded (x >= 64, unmatched counted bad) and Motorcycle depth")
    print()
    print("| matcher | Cones bad-1 % | bad-2 % | density % | ms | Motorcycle median abs depth err mm | median rel % |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name, opt, enh in variants:
        Lc, Rc, MLc, MRc = (enhance(x) for x in (L, R, ML, MR)) if enh else (L, R, ML, MR)
        d = compute_disparity(Lc, Rc, opt).disparity
        sc = evaluate_disparity(d, gt, nonocc, min_x=64)
        ms = _median_ms(repeat, compute_disparity, Lc, Rc, opt)
        md = compute_disparity(MLc, MRc, opt).disparity
        ok = np.isfinite(md) & np.isfinite(mgt)
        ok[:, :64] = False
        z, zg = f * B / (md[ok] + doffs), f * B / (mgt[ok] + doffs)
        err = np.abs(z - zg)
        print(
            f"| {name} | {sc.bad1:.1f} | {sc.bad2:.1f} | {sc.density:.1f} | {ms:.1f} | "
            f"{1000 * np.median(err):.1f} | {100 * np.median(err / zg):.2f} |"
        )


if __name__ == "__main__":
    sys.exit(main())
