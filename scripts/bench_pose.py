#!/usr/bin/env python
"""Benchmark the stereo pose: where a frame's time goes, the three estimators side by side, and how they scale.

Tables, each a median over ``--repeat`` runs of process CPU time (ms) and wall time (ms), OpenCV and BLAS on one
thread (``OPENBLAS_NUM_THREADS=1`` is set before numpy loads), so CPU time is this job's own work:

1. **cloud path** per stage on stereo-air pairs, with the target's true mask as the ROI (the mono ROI is the
   mono stage's: ``bench_detect.py``): rectify, block matching on the ROI, reprojection, organized normals, the
   mask and subsample, the RANSAC fit; their sum against one camera frame (33 ms). Next to it the variants the
   ROI path replaces (block matching and reprojection of the whole frame, k-NN PCA normals).
2. **estimators** on every target's cloud (the paper's Fig. 7 on truth ROIs): success (axis <= 5 deg, point
   <= 20 mm, radius <= 5 mm), CPU per fit, point distances per fit, each against RANSAC; and the budgets the
   defaults replace (PSO/DE from a uniform start with 96 particles / 100 members, 1024 points, 150
   generations) on the first ``--legacy-targets`` targets.
3. **the PCL mug** (PCL's cylinder tutorial, ``tests/data/pcl-mug``): normals and each estimator (with the local
   consensus, PCL's criterion) over ``--seeds`` seeds: inliers against PCL 1.13's, the axis against PCL's, CPU.
   PCL's own times are typed in: no PCL binding installs with pip here (``pcl-py``, ``pclpy`` and
   ``python-pcl`` have no wheels), so they are the figures of PCL 1.13 (Debian's build, one thread) measured
   by a C++ program on this machine's kind in an earlier session (``tests/data/pcl-mug/SOURCE.md``).
4. **scaling over points**, 10^3 to 10^6 (synthetic cylinders with normals, 1 mm noise): CPU per fit and
   per point, and the organized normals over image sizes.
5. **whole frames** (``detect_stereo``: mono ROI, cloud fit, and with the silhouettes and fusion), and the
   matcher's accuracy on Middlebury.
6. **stages**: ``detect_stereo`` per stage (this thread's CPU clock, ``StereoOptions.clock``), median and p90,
   on the stereo-air pairs and on as many pairs of the simulated cell in clear, coastal and turbid-lake water
   and of the lab cell's own pair, the defaults against a variant (``--against``: the band search, the moved
   left contours, the fit on every pair, the RANSAC stopped early, no fit for trusted silhouettes), interleaved,
   with the fused success of each, how many it marked reliable and its reliable-but-wrong count.

Frames: the first ``--frames`` pairs of a stereo-air dataset (``--dataset``), else a few rendered into a temporary
folder by the simulator. ``--only`` runs some tables (e.g. ``--only cloud`` to compare two checkouts' stages).

Examples:
  python scripts/bench_pose.py
  python scripts/bench_pose.py --dataset data/stereo-air --frames 60 --repeat 5
  python scripts/bench_pose.py --dataset data/stereo-air --only cloud estimators
  python scripts/bench_pose.py --dataset data/stereo-air --frames 20 --only stages
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: one thread, so CPU time is this job's work

import argparse
import math
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from approach.trials import LAB_AIR
from detect.cylinder import (
    CylinderCriterion,
    DEOptions,
    LocalConsensusOptions,
    PSOOptions,
    RansacOptions,
    fit_cylinder,
)
from detect.enhance import enhance
from detect.epipolar_search import BandSearchOptions
from detect.evaluation.pose import (
    CellPairs,
    _assign_components,
    axis_errors,
    make_synthetic_cloud,
    samples_from_dataset,
    score_full_path,
)
from detect.pcd import read_pcd
from detect.stereo import (
    MatcherOptions,
    compute_disparity,
    estimate_normals_knn,
    evaluate_disparity,
    organized_normals,
    reproject_roi,
)
from detect.stereo_pipeline import CloudOptions, StereoOptions, detect_stereo, matcher_for_depth_range

REPO = Path(__file__).resolve().parents[1]
MUG = REPO / "tests" / "data" / "pcl-mug"
FRAME_MS = 1000.0 / 30.0  # one camera frame at 30 fps
# PCL 1.13 on the mug (typed in, see the docstring): k=50 k-NN normals of the whole cloud, integral-image normals
# (AVERAGE_3D_GRADIENT) of the organized 640x480 cloud, and the cylinder RANSAC with its inliers and axis.
PCL = {"normals_knn_ms": 760.0, "normals_integral_ms": 42.0, "cylinder_ms": 55.0, "inliers": 11479}
PCL_AXIS = np.array([0.02290129, -0.8367437, -0.5471157])
TABLES = ("cloud", "estimators", "mug", "scaling", "frames", "middlebury", "stages")


def _legacy() -> dict:
    """The budgets the defaults replace: uniform starts, 3x the swarm (2.5x the population), 4x the points, 3x
    the generations."""
    return {
        "pso": PSOOptions(n_particles=96, subsample=1024, max_generations=150, patience=25, sample_fraction=0.0),
        "de": DEOptions(popsize=20, subsample=1024, max_generations=150, sample_fraction=0.0),
    }


def _measure(repeat: int, fn, *args, **kwargs):
    """(median CPU ms, median wall ms, the last result) of ``fn(*args, **kwargs)`` over ``repeat`` runs."""
    cpu, wall, out = [], [], None
    for _ in range(repeat):
        t0, w0 = time.process_time(), time.perf_counter()
        out = fn(*args, **kwargs)
        cpu.append(1e3 * (time.process_time() - t0))
        wall.append(1e3 * (time.perf_counter() - w0))
    return float(np.median(cpu)), float(np.median(wall)), out


def _table(title: str, header: list[str], rows: list[list[str]]) -> None:
    print()
    print(title)
    print()
    print("| " + " | ".join(header) + " |")
    print("| " + " | ".join("---" for _ in header) + " |")
    for r in rows:
        print("| " + " | ".join(r) + " |")


def _targets(ds: Path, frames: int):
    """Per target of the first ``frames`` pairs: (rectified L, R, rectification, true rectified mask, truth)."""
    for s in samples_from_dataset(ds, frames):
        rect = s.rectification
        L, R = rect.remap(s.left, s.right)
        for comp, j in _assign_components(s, 1500):
            m = cv2.remap(comp.astype(np.uint8) * 255, *rect.maps[0], cv2.INTER_NEAREST) > 127
            yield s, L, R, rect, m, s.cylinders[j]


def _roi(mask: np.ndarray, margin: int) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    h, w = mask.shape
    x0, y0 = max(int(xs.min()) - margin, 0), max(int(ys.min()) - margin, 0)
    return x0, y0, min(int(xs.max()) + margin, w - 1) - x0 + 1, min(int(ys.max()) + margin, h - 1) - y0 + 1


def _select(cloud, N, mask, roi, opt, rng):
    """The fit's points and normals as ``roi_cloud`` and ``detect_stereo`` pick them: valid, inside the eroded mask,
    at most ``max_points`` drawn at random."""
    keep = cloud.valid() & np.all(np.isfinite(N), axis=-1)
    x, y, w, h = roi
    k = 2 * opt.mask_erode + 1
    keep &= cv2.erode(mask[y : y + h, x : x + w].astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    P, Nk = cloud.points[keep], N[keep]
    if len(P) > opt.max_points:
        sel = rng.choice(len(P), opt.max_points, replace=False)
        P, Nk = P[sel], Nk[sel]
    return P, Nk


def _cloud_table(ds: Path, frames: int, repeat: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, object]]:
    """Table 1; returns every target's fit input (points, normals, truth) for table 2."""
    cfg = StereoOptions()
    co = cfg.cloud
    names = ("rectify", "bm", "reproject", "normals", "select", "fit")
    st: dict[str, list[tuple[float, float]]] = {k: [] for k in names + ("bm_full", "rep_full", "knn")}
    inputs, px = [], []
    seen = set()
    for n_target, (s, L, R, rect, mask, truth) in enumerate(_targets(ds, frames), start=1):
        first = s.name not in seen  # stage times on the first target of each pair (the path fits one target)
        seen.add(s.name)
        roi = _roi(mask, co.roi_margin)
        matcher = matcher_for_depth_range(rect.P2, co.depth_range, co.block_size, co.matcher)
        rng = np.random.default_rng([seed, n_target])
        if not first:
            disp = compute_disparity(L, R, matcher, roi)
            cloud = reproject_roi(disp, rect.Q, R1=rect.R1, max_depth=co.depth_range[1] * 1.5)
            N = organized_normals(cloud.points, step=co.normal_step, smoothing=co.normal_smoothing)
            P, Nk = _select(cloud, N, mask, roi, co, rng)
            inputs.append((P, Nk, truth))
            continue
        c, w, (L, R) = _measure(repeat, rect.remap, s.left, s.right)
        st["rectify"].append((c, w))
        c, w, disp = _measure(repeat, compute_disparity, L, R, matcher, roi)
        st["bm"].append((c, w))
        c, w, cloud = _measure(repeat, reproject_roi, disp, rect.Q, R1=rect.R1, max_depth=co.depth_range[1] * 1.5)
        st["reproject"].append((c, w))
        c, w, N = _measure(repeat, organized_normals, cloud.points, step=co.normal_step, smoothing=co.normal_smoothing)
        st["normals"].append((c, w))
        c, w, (P, Nk) = _measure(repeat, _select, cloud, N, mask, roi, co, np.random.default_rng([seed, n_target]))
        st["select"].append((c, w))
        inputs.append((P, Nk, truth))
        px.append(roi[2] * roi[3])
        c, w, _ = _measure(repeat, _fit_fresh, P, Nk, cfg.criterion, [seed, n_target])
        st["fit"].append((c, w))
        full_disp = compute_disparity(L, R, matcher)
        st["bm_full"].append(_measure(repeat, compute_disparity, L, R, matcher)[:2])
        st["rep_full"].append(_measure(repeat, reproject_roi, full_disp, rect.Q, R1=rect.R1)[:2])
        st["knn"].append(_measure(1, estimate_normals_knn, P, k=20)[:2])
    med = {k: tuple(float(np.median(col)) for col in zip(*vs, strict=True)) for k, vs in st.items() if vs}
    total_cpu = sum(med[k][0] for k in names)
    total_wall = sum(med[k][1] for k in names)
    rows = [[k, f"{med[k][0]:.2f}", f"{med[k][1]:.2f}", f"{100 * med[k][0] / total_cpu:.0f}"] for k in names]
    rows.append(["**cloud path**", f"**{total_cpu:.1f}**", f"{total_wall:.1f}",
                 f"{total_cpu / FRAME_MS:.2f} camera frames (target <= 1)"])  # fmt: skip
    _table(
        f"1. Cloud path per stage, ms (median over {len(px)} stereo-air pairs x {repeat} runs; ROI median "
        f"{np.median(px):.0f} px, fit on {np.median([len(i[0]) for i in inputs]):.0f} points)",
        ["stage", "CPU ms", "wall ms", "% of CPU"],
        rows,
    )
    rows = []
    for stage, a, b, name_a, name_b in (
        ("block matching", "bm", "bm_full", "target ROI", "whole 640x480 frame"),
        ("reprojection", "reproject", "rep_full", "target ROI", "whole frame"),
        ("normals", "normals", "knn", "organized (ours)", "k-NN PCA k=20 on the fit's points"),
    ):
        rows.append([stage, name_a, f"{med[a][0]:.2f}", name_b, f"{med[b][0]:.2f}", f"{med[b][0] / med[a][0]:.1f}"])
    _table("   The variants the ROI path replaces, CPU ms", ["stage", "ours", "ms", "variant", "ms", "variant / ours"],
           rows)  # fmt: skip
    return inputs


def _fit_fresh(P, N, criterion, seed):
    """The RANSAC fit of the stereo path, with a generator made from ``seed`` at each call (repeats are equal)."""
    return fit_cylinder(P, N, "ransac", criterion, seed=np.random.default_rng(seed))


def _fit_stats(inputs, method: str, options, seed: int):
    crit = StereoOptions().criterion
    ok, cpu, evals = 0, [], []
    for k, (P, N, truth) in enumerate(inputs, start=1):
        if len(P) < 30:
            continue
        c, _, fit = _measure(1, fit_cylinder, P, N, method, crit, options, seed=np.random.default_rng([seed, k]))
        ok += axis_errors(fit.axis, truth).success()
        cpu.append(c)
        evals.append(fit.evaluations)
    return ok, len(cpu), cpu, evals


def _estimators_table(inputs, legacy_targets: int, seed: int) -> None:
    res = {m: _fit_stats(inputs, m, None, seed) for m in ("ransac", "pso", "de")}
    base = float(np.median(res["ransac"][2]))
    rows = []
    for m, (ok, n, cpu, ev) in res.items():
        rows.append([m.upper(), "defaults", f"{ok}/{n} = {100 * ok / max(n, 1):.1f} %", f"{np.median(cpu):.1f}",
                     f"{np.percentile(cpu, 90):.1f}", f"{np.median(ev) / 1e6:.2f}",
                     f"{np.median(cpu) / base:.2f}"])  # fmt: skip
    sub = inputs[:legacy_targets]
    if sub:
        ref = _fit_stats(sub, "ransac", None, seed)
        for m, opt in _legacy().items():
            ok, n, cpu, ev = _fit_stats(sub, m, opt, seed)
            rows.append([m.upper(), f"replaced budget, first {len(sub)} targets (RANSAC there {ref[0]}/{ref[1]})",
                         f"{ok}/{n} = {100 * ok / max(n, 1):.1f} %", f"{np.median(cpu):.1f}",
                         f"{np.percentile(cpu, 90):.1f}", f"{np.median(ev) / 1e6:.2f}",
                         f"{np.median(cpu) / np.median(ref[2]):.2f}"])  # fmt: skip
    _table(
        f"2. Estimators on the stereo-air targets' clouds (truth ROI, {len(inputs)} targets; targets: PSO/DE <= 50 ms "
        "at >= RANSAC's success)",
        ["method", "options", "success", "CPU ms median", "p90", "M distances", "CPU / RANSAC"],
        rows,
    )


def _mug_table(repeat: int, seeds: int) -> None:
    cloud = read_pcd(MUG / "table_scene_mug_stereo_textured.pcd").xyz()
    n_org = _measure(repeat, organized_normals, cloud)[0]
    dump = np.loadtxt(MUG / "mug_cylinder_stage_input_full.xyzn")
    Pm, Nm = dump[:, :3], dump[:, 3:]
    n_knn = _measure(1, estimate_normals_knn, Pm, k=50)[0]
    _table(
        "3. PCL's mug: normals, CPU ms (PCL's typed in, see the docstring)",
        ["normals", "ours", "ms", "PCL 1.13", "ms", "PCL / ours"],
        [
            ["organized 640x480", "organized (box mean + differences)", f"{n_org:.1f}", "integral image",
             f"{PCL['normals_integral_ms']:.0f}", f"{PCL['normals_integral_ms'] / n_org:.1f}"],
            [f"k-NN k=50, {len(Pm)} points", "scipy cKDTree + PCA", f"{n_knn:.0f}", "KdTree k=50 (whole cloud)",
             f"{PCL['normals_knn_ms']:.0f}", "-"],
        ],
    )  # fmt: skip
    crit = CylinderCriterion(distance_threshold=0.05, normal_weight=0.1, radius_range=(0.0, 0.1))  # PCL's tutorial
    lc = LocalConsensusOptions()
    opts = {"ransac": RansacOptions(local_consensus=lc), "pso": PSOOptions(local_consensus=lc),
            "de": DEOptions(local_consensus=lc)}  # fmt: skip
    rows = []
    for m, opt in opts.items():
        cpu, inl, ang = [], [], []
        for s in range(seeds):
            c, _, fit = _measure(1, fit_cylinder, Pm, Nm, m, crit, opt, seed=s)
            cpu.append(c)
            inl.append(fit.n_inliers)
            ang.append(math.degrees(math.acos(min(1.0, abs(float(fit.axis_dir @ PCL_AXIS))))) if fit.axis else 90.0)
        at_pcl = sum(i >= PCL["inliers"] for i in inl)
        rows.append([m.upper() + " + consensus", f"{min(inl)} / {np.median(inl):.0f}", f"{at_pcl}/{seeds}",
                     f"{max(ang):.2f}", f"{np.median(cpu):.1f}", f"{max(cpu):.1f}",
                     f"{PCL['cylinder_ms'] / np.median(cpu):.2f}"])  # fmt: skip
    rows.append(["PCL 1.13 RANSAC (typed in)", f"{PCL['inliers']}", "-", "0", f"{PCL['cylinder_ms']:.0f}", "-", "1"])
    _table(
        f"   Cylinder on the mug ({len(Pm)} points, threshold 0.05, normal weight 0.1), seeds 0-{seeds - 1}; target: "
        "RANSAC >= 2x PCL's speed at >= PCL's inliers",
        ["method", "inliers min / median", "seeds >= PCL's", "axis vs PCL's, max deg", "CPU ms median", "max",
         "PCL ms / ours"],
        rows,
    )  # fmt: skip


def _scaling_table(repeat: int, seed: int) -> None:
    crit = CylinderCriterion(distance_threshold=0.005, radius_range=(0.01, 0.1))
    rows = []
    for n in (1_000, 10_000, 100_000, 1_000_000):
        c = make_synthetic_cloud(np.random.default_rng(seed), n_cylinder=n // 2, n_plane=n * 2 // 5,
                                 n_clutter=n - n // 2 - n * 2 // 5)  # fmt: skip
        row = [f"{n:,}"]
        base = None
        for m in ("ransac", "pso", "de"):
            reps = repeat if n < 1_000_000 else 1
            cpu, _, fit = _measure(reps, fit_cylinder, c.points, c.normals, m, crit, seed=seed)
            e = axis_errors(fit.axis, c.truth)
            base = base or cpu
            row += [f"{cpu:.1f}", f"{1e6 * cpu / n:.0f}" if m == "ransac" else f"{cpu / base:.2f}",
                    f"{math.degrees(e.angle):.2f}"]  # fmt: skip
        rows.append(row)
    _table(
        "4. Scaling over points: synthetic cylinder (half the points) + floor + clutter, with normals, 1 mm noise; CPU",
        ["points", "RANSAC ms", "ns / point", "axis deg", "PSO ms", "/ RANSAC", "axis deg", "DE ms", "/ RANSAC",
         "axis deg"],
        rows,
    )  # fmt: skip
    rng = np.random.default_rng(seed)
    rows = []
    for side in (32, 100, 316, 1000):
        xs = np.linspace(-0.5, 0.5, side)
        P = np.dstack([*np.meshgrid(xs, xs), np.ones((side, side))]) + rng.normal(0, 1e-3, (side, side, 3))
        cpu = _measure(repeat, organized_normals, P)[0]
        rows.append([f"{side}x{side} = {side * side:,}", f"{cpu:.2f}", f"{1e6 * cpu / side**2:.0f}"])
    _table("   Organized normals over image sizes (a noisy plane), CPU", ["pixels", "ms", "ns / pixel"], rows)


def _whole_frame(ds: Path, frames: int, repeat: int) -> None:
    """CPU ms of one whole stereo frame (raw pair in, mono ROI, cloud fit) without and with the silhouettes and
    the fusion, and the fused frame's stage medians (wall ms of the single-threaded stages)."""
    paper, fused, moved, stages = [], [], [], {}
    for s in samples_from_dataset(ds, frames):
        r = s.cylinders[0].radius  # a known radius, as the grasp has (the moved right contours need it)
        off = StereoOptions(silhouette=None, radius=r)
        on = StereoOptions(radius=r)
        paper.append(_measure(repeat, detect_stereo, s.left, s.right, s.rectification, off)[0])
        fused.append(_measure(repeat, detect_stereo, s.left, s.right, s.rectification, on)[0])
        moved.append(_measure(repeat, detect_stereo, s.left, s.right, s.rectification,
                              StereoOptions(radius=r, detect_right=False))[0])  # fmt: skip
        for k, v in detect_stereo(s.left, s.right, s.rectification, off).timings_ms.items():
            stages.setdefault(k, []).append(v)
    a, b, c = float(np.median(paper)), float(np.median(fused)), float(np.median(moved))
    _table(
        f"5. Whole stereo frame, CPU ms (median over {len(paper)} stereo-air pairs x {repeat} runs)",
        ["frame", "variant A", "ms", "variant B", "ms", "B / A"],
        [
            ["detect_stereo, mono ROI", "cloud fit (paper)", f"{a:.1f}", "+ right contours (mono stage), silhouettes, "
             "fusion", f"{b:.1f}", f"{b / a:.2f}"],
            ["detect_stereo, mono ROI", "cloud fit (paper)", f"{a:.1f}", "+ right contours moved from the left, "
             "silhouettes, fusion", f"{c:.1f}", f"{c / a:.2f}"],
        ],
    )  # fmt: skip
    print()
    print("Paper frame, stage medians (wall ms): " + ", ".join(f"{k} {np.median(v):.1f}" for k, v in stages.items()))
    print(f"One camera frame is {FRAME_MS:.1f} ms: the paper frame takes {a / FRAME_MS:.1f} frames on one core, the "
          f"fused frame {b / FRAME_MS:.1f} ({c / FRAME_MS:.1f} with the moved right contours).")  # fmt: skip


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
    rows = []
    for name, opt, enh in variants:
        Lc, Rc, MLc, MRc = (enhance(x) for x in (L, R, ML, MR)) if enh else (L, R, ML, MR)
        d = compute_disparity(Lc, Rc, opt).disparity
        sc = evaluate_disparity(d, gt, nonocc, min_x=64)
        ms = _measure(repeat, compute_disparity, Lc, Rc, opt)[0]
        md = compute_disparity(MLc, MRc, opt).disparity
        ok = np.isfinite(md) & np.isfinite(mgt)
        ok[:, :64] = False
        z, zg = f * B / (md[ok] + doffs), f * B / (mgt[ok] + doffs)
        err = np.abs(z - zg)
        rows.append([name, f"{sc.bad1:.1f}", f"{sc.bad2:.1f}", f"{sc.density:.1f}", f"{ms:.1f}",
                     f"{1000 * np.median(err):.1f}", f"{100 * np.median(err / zg):.2f}"])  # fmt: skip
    _table(
        "6. Middlebury: Cones non-occluded (x >= 64, unmatched counted bad) and Motorcycle depth",
        ["matcher", "Cones bad-1 %", "bad-2 %", "density %", "CPU ms", "Motorcycle median abs depth err mm",
         "median rel %"],
        rows,
    )  # fmt: skip


# The stages of ``StereoDetection.timings_ms`` in the table's order; the pair search (``detect.stereo_pairing``)
# and the path it re-runs are summed into one column.
STAGES = ("rectify", "mono", "band_search", "mono_right", "silhouette", "bm", "reproject", "normals", "select",
          "subsample", "fit", "fusion")  # fmt: skip
# Rows of table 6: the stages, the pair search, the frame, what no stage claims, and the frame without its two mono
# stages (what the stereo path adds to the mono detector's own work, detect/pipeline.py).
ROWS = (*STAGES, "pair search", "no stage", "total", "total - mono stages", "total, no pair search")


def _stage_conditions(frames: int, ds: Path, seed: int):
    """(condition, samples, StereoOptions) of the per-stage table: ``ds``'s stereo-air pairs and the simulated
    cell's pairs in clear and coastal water and the lab cell's own pair (its true calibration: the time does
    not depend on the calibration's error), with ``eval_pose.py --full-path``'s settings."""
    lab = StereoOptions(cloud=CloudOptions(depth_range=(0.8, 1.8)),
                        criterion=CylinderCriterion(distance_threshold=0.015, radius_range=(0.01, 0.25)))  # fmt: skip
    water = StereoOptions(cloud=CloudOptions(block_size=15))
    return [
        ("stereo-air", list(samples_from_dataset(ds, frames)), StereoOptions()),
        ("clear", list(CellPairs(frames, seed, "clear")), water),
        ("coastal", list(CellPairs(frames, seed, "coastal")), water),
        ("turbid-lake", list(CellPairs(frames, seed, "turbid-lake")), water),
        ("lab pair", list(CellPairs(frames, seed, LAB_AIR, (0.03, 0.03), (0.5, 0.5), supersample=True,
                                    with_board=True, cell_radius=0.03, cell_length=0.5)), lab),
    ]  # fmt: skip


# The variants table 6 puts beside the defaults (--against): the StereoOptions fields each sets.
AGAINST = {
    "band": ("the band search (StereoOptions.band_search, built and off)", {"band_search": BandSearchOptions()}),
    "moved": ("the left contours moved to the right view (detect_right False)", {"detect_right": False}),
    "fit-always": ("the cloud fit on every pair (lazy_fit False)", {"lazy_fit": False}),
    "give-up": ("the RANSAC's search stopped below min_fitness (give_up_fit, built and off)", {"give_up_fit": True}),
    "trusted": ("no fit for trusted silhouettes (lazy_fit_trusted, built and off)", {"lazy_fit_trusted": True}),
}


def _stage_table(ds: Path, frames: int, seed: int, against: str = "band") -> None:
    """Per-stage CPU ms (median / p90 over the pairs where the stage ran, this thread's clock) of
    ``detect_stereo`` with the defaults (the right view's mono stage on every pair) against a variant
    (:data:`AGAINST`), interleaved pair by pair, with the fused estimate's success (Fig. 7, as
    ``eval_pose.py --full-path`` scores it), how many it marked reliable and how many of those were wrong, of each
    on the same pairs."""
    what, fields = AGAINST[against]
    before, after = {}, fields
    rows = []
    for name, samples, cfg in _stage_conditions(frames, ds, seed):
        got = {"before": {}, "after": {}}
        ok = {"before": 0, "after": 0}
        wrong = {"before": 0, "after": 0}
        reliable = {"before": 0, "after": 0}
        for s in samples:
            for v, extra in (("before", before), ("after", after)):
                # The pair scored as eval_pose --full-path scores it (the target the mono stage picks, its radius
                # given); the times are detect_stereo's own stages.
                recs, t = score_full_path(s, replace(cfg, clock=time.thread_time, **extra))
                pair = sum(x for k, x in t.items() if k.startswith("paired_") and k != "paired_total")
                pair += t.get("candidates", 0.0) + t.get("pairing", 0.0)
                rest = t["total"] - t.get("mono", 0.0) - t.get("mono_right", 0.0)
                # The first run's time in no stage (the pair search's second run, paired_total, counts whole).
                none = t["total"] - sum(t.get(k, 0.0) for k in (*STAGES, "candidates", "pairing", "paired_total"))
                for k in ROWS:
                    x = {"pair search": pair, "no stage": none, "total - mono stages": rest,
                         "total, no pair search": t["total"] if pair == 0 else None}.get(k, t.get(k))  # fmt: skip
                    if x:
                        got[v].setdefault(k, []).append(x)
                ok[v] += any(r.method == "fused" and r.success for r in recs)
                wrong[v] += any(r.method == "fused" and r.reliable and not r.success for r in recs)
                reliable[v] += any(r.method == "fused" and r.reliable for r in recs)
        for k in ROWS:
            cells = []
            for v in ("before", "after"):
                x = got[v].get(k, [])
                cells.append(f"{np.median(x):.1f} / {np.percentile(x, 90):.1f} ({len(x)})" if x else "-")
            ratio = "-"
            if got["before"].get(k) and got["after"].get(k) and k.startswith("total"):
                ratio = f"{np.median(got['after'][k]) / np.median(got['before'][k]):.2f}"
            rows.append([name, k, *cells, ratio])
        rows.append([name, "fused success", f"{ok['before']} / {len(samples)}", f"{ok['after']} / {len(samples)}", ""])
        rows.append([name, "marked reliable", str(reliable["before"]), str(reliable["after"]), ""])
        rows.append([name, "reliable but wrong", str(wrong["before"]), str(wrong["after"]), ""])
    _table(
        f"6. detect_stereo per stage, CPU ms median / p90 (pairs where it ran), {frames} pairs per condition, known "
        f"radius; before: the defaults; after: {what}",
        ["condition", "stage", "before", "after", "after / before"],
        rows,
    )
    print(f"One camera frame is {FRAME_MS:.1f} ms.")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, default=None, help="stereo-air dataset dir (default: render 3 pairs)")
    p.add_argument("--frames", type=int, default=3, help="pairs to use (default: %(default)s)")
    p.add_argument("--repeat", type=int, default=3, help="runs per measurement, median reported (default: 3)")
    p.add_argument("--seeds", type=int, default=10, help="seeds of each fit on the mug (default: %(default)s)")
    p.add_argument("--legacy-targets", type=int, default=5,
                   help="targets fitted with the replaced PSO/DE budgets, ~1 s each (default: 5)")  # fmt: skip
    p.add_argument("--only", nargs="+", choices=TABLES, default=list(TABLES), help="tables to run (default: all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--against", choices=tuple(AGAINST), default="band",
                   help="table 6: the variant beside the defaults (default: %(default)s)")  # fmt: skip
    args = p.parse_args(argv)
    if args.frames < 1 or args.repeat < 1 or args.seeds < 1 or args.legacy_targets < 0:
        p.error("--frames, --repeat and --seeds must be >= 1, --legacy-targets >= 0")
    cv2.setNumThreads(1)
    tmp = None
    ds = args.dataset
    if ds is None:
        from robots.sim.dataset import write_dataset

        tmp = tempfile.TemporaryDirectory(prefix="bench_pose_")
        ds = Path(tmp.name)
        print(f"rendering {args.frames} stereo-air pairs ...", file=sys.stderr)
        write_dataset(ds, "stereo-air", frames=args.frames, seed=args.seed, progress=False)
    print(f"Stereo pose benchmark: {ds} ({args.frames} pairs), medians of {args.repeat} runs, one thread")
    if "cloud" in args.only or "estimators" in args.only:
        inputs = _cloud_table(ds, args.frames, args.repeat, args.seed)
        if "estimators" in args.only:
            _estimators_table(inputs, args.legacy_targets, args.seed)
    if "mug" in args.only:
        _mug_table(args.repeat, args.seeds)
    if "scaling" in args.only:
        _scaling_table(args.repeat, args.seed)
    if "frames" in args.only:
        _whole_frame(ds, args.frames, args.repeat)
    if "middlebury" in args.only:
        _middlebury(args.repeat)
    if "stages" in args.only:
        _stage_table(ds, args.frames, args.seed, args.against)
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
