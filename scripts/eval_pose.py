#!/usr/bin/env python
"""Evaluate cylinder pose estimation from stereo (the paper's Fig. 7 analogue): RANSAC vs PSO vs DE.

For every stereo pair of a simulator ``stereo-air`` dataset (and optionally of the simulated lab cell under
water) each visible target is cut out (by the true mask, or by the mono detector with ``--roi mono``), turned into
an ROI-limited cloud with normals and fitted by each method. A fit succeeds when its axis is within 5 deg, its axis
point within 2 cm of the true axis line and its radius within 5 mm. Prints the table (success rate, error medians
and 95th percentiles, time per fit) and writes ``pose_eval.md``, ``pose_eval.csv``, ``pose_eval_boxplot.png`` and
``pose_eval_cloud.png`` (the paper's Fig. 4 analogue) into ``--out`` (one sub-folder per condition).

With ``--full-path`` it instead scores every estimate of the whole stereo path
(``detect.stereo_pipeline.detect_stereo``: mono ROI and contours, right contours, ROI cloud fit, mono pose,
silhouette stereo, their fusion) under each condition: the cell in air, clear, coastal and turbid-lake water
(pipes of radius 4-10 cm), and the lab cell's own pair (3 cm pipes at 1.2-1.4 m, lab lighting, supersampled)
rectified with an ESTIMATED stereo calibration (a board carried by the gripper). ``--independent-seed`` repeats
every condition on other cells and placements (not tuned on), reported separately. Every pair is made from its
own seeds (placement and water noise, ``detect.evaluation.pose.CellPairs``), so ``--workers N`` (default: the
machine's cores) and ``--ray ADDRESS`` render and score the pairs in parallel with the same records as
``--workers 1`` (only the times differ). Its times are CPU ms of the thread that ran the pair
(``StereoOptions.clock``), so a loaded machine does not inflate them. Each condition's report ends with its
failure table (``detect.evaluation.pose.failure_table``): every pair whose fused estimate failed or was not
trusted, the estimate to blame (the left ROI off the pipe, the right contours, degenerate silhouettes, the
fusion's choice) with each view's contour error against the truth (px) and every estimate's errors.

Exit code 0 when every method meets its target success rate (RANSAC 95 %, PSO and DE 90 %; with
``--full-path``: the fusion 98 % in air, 90 % in clear and coastal water and on the lab pair), 1 otherwise
(``--no-check``: 0 whenever the evaluation ran), 2 on bad arguments.

Examples:
  python scripts/eval_pose.py                                  # renders a 60-pair stereo-air set into --out
  python scripts/eval_pose.py data/stereo-air --max-frames 20  # an existing dataset, first 20 pairs
  python scripts/eval_pose.py --underwater coastal --underwater-frames 20
  python scripts/eval_pose.py --full-path --full-path-frames 20 --independent-seed 5
  python scripts/eval_pose.py --full-path --workers 2 --ray auto          # on this machine's Ray cluster
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

from approach.trials import LAB_AIR  # noqa: E402
from calib.sim_cell import run_stereo_calibration_sim  # noqa: E402
from detect.cylinder import CylinderCriterion  # noqa: E402
from detect.enhance import EnhanceOptions  # noqa: E402
from detect.evaluation.pose import CellPairs, evaluate_full_path, evaluate_stereo, samples_from_cell  # noqa: E402
from detect.stereo import MatcherOptions  # noqa: E402
from detect.stereo_pairing import PairingOptions  # noqa: E402
from detect.stereo_pipeline import CloudOptions, StereoOptions  # noqa: E402
from robots.cli import OperatorParser, positive_int  # noqa: E402
from robots.parallel import add_batch_arguments, batch_options  # noqa: E402
from robots.sim.cell import make_lab_cell  # noqa: E402

TARGETS = {"ransac": 95.0, "pso": 90.0, "de": 90.0}
# The fusion's success targets of the full path (issue 19); turbid water is reported only.
FULL_PATH_TARGETS = {"air": 98.0, "clear": 90.0, "coastal": 90.0, "lab-pair": 90.0}


def _full_path(args) -> bool:
    """Score the whole stereo path under every condition (and an independent set); True when targets are met."""
    batch = batch_options(args, "pairs")
    ok = True
    seeds = [("tuning", args.seed)] + ([("independent", args.independent_seed)] if args.independent_seed is not None
                                       else [])  # fmt: skip
    for label, seed in seeds:
        for water in [c.strip() for c in args.conditions.split(",") if c.strip()]:
            if water == "lab-pair":
                # The calibration moves the arm of its own cell; the pairs come from fresh cells of the same seed.
                cal_cell = make_lab_cell(seed, water=LAB_AIR, radius=0.03, length=0.5, supersample=True)
                run = run_stereo_calibration_sim(cal_cell, 12, np.random.default_rng([seed, 7]))
                print(
                    f"{label} lab pair: estimated calibration, baseline error {run.baseline_error_mm:.2f} mm, "
                    f"rotation error {run.rotation_error_deg:.3f} deg ({run.n_views} views)",
                    file=sys.stderr,
                )
                samples = CellPairs(args.full_path_frames, seed, LAB_AIR, (0.03, 0.03), (0.5, 0.5), supersample=True,
                                    with_board=True, cell_radius=0.03, cell_length=0.5, calibration=run.stereo)
                cfg = StereoOptions(
                    cloud=CloudOptions(depth_range=(0.8, 1.8)),
                    criterion=CylinderCriterion(distance_threshold=0.015, radius_range=(0.01, 0.25)),
                )
            else:
                samples = CellPairs(args.full_path_frames, seed, water)
                cfg = StereoOptions(cloud=CloudOptions(block_size=args.underwater_block))
            if args.matcher == "sgbm":  # OpenCV's Middlebury settings (bench_pose: bad-2 4.6 % on Cones)
                sgbm = MatcherOptions("sgbm", block_size=5, P1=200, P2=800)
                cfg = replace(cfg, cloud=replace(cfg.cloud, matcher=sgbm))
            if args.enhance:
                cfg = replace(cfg, cloud=replace(cfg.cloud, enhance=EnhanceOptions()))
            if args.moved_right:
                cfg = replace(cfg, detect_right=False)
            if args.fit_always:
                cfg = replace(cfg, lazy_fit=False)
            if args.pairing != "fallback":
                pairing = {"off": None, "always": PairingOptions(fallback=False),
                           "unreliable": PairingOptions(two_view_fallback=True)}[args.pairing]  # fmt: skip
                cfg = replace(cfg, pairing=pairing)
            cfg = replace(cfg, clock=time.thread_time)  # the stage times: each pair's own CPU, whatever the load
            tag = (
                f"{label}-{water}"
                + (f"-{args.matcher}" if args.matcher != "bm" else "")
                + ("-enh" if args.enhance else "")
                + ("-moved" if args.moved_right else "")
                + ("-fit-always" if args.fit_always else "")
                + (f"-pairing-{args.pairing}" if args.pairing != "fallback" else "")
            )
            rep = evaluate_full_path(samples, cfg, args.out / f"full-{tag}", known_radius=True, batch=batch,
                                     title=f"{label} set (seed {seed}), {water}: full stereo path")  # fmt: skip
            print(rep.markdown)
            got = rep.summary["fused"]["success_pct"]
            target = FULL_PATH_TARGETS.get(water)
            if target is not None:
                met = got >= target
                ok &= met or label != "tuning"
                print(f"{label} {water} fused: success {got:.1f} % (target {target:.0f} %) {'ok' if met else 'MISSED'}")
            else:
                print(f"{label} {water} fused: success {got:.1f} % (reported)")
            print()
    return ok


def main(argv: list[str] | None = None) -> int:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", nargs="?", type=Path, help="stereo-air dataset dir (default: render one into --out)")
    p.add_argument("--out", type=Path, default=Path("pose_eval_out"), help="output folder (default: %(default)s)")
    p.add_argument("--methods", default="ransac,pso,de", help="comma-separated: ransac, pso, de (default: all)")
    p.add_argument("--max-frames", type=positive_int, default=None, help="use only the first N pairs")
    p.add_argument("--frames", type=positive_int, default=60, help="pairs to render without a dataset (default: 60)")
    p.add_argument(
        "--roi",
        choices=("truth", "mono"),
        default="truth",
        help="target region: the true mask (3-D stage alone) or the mono detector (whole stereo path)",
    )
    p.add_argument(
        "--underwater",
        default=None,
        metavar="WATER",
        help="also evaluate the simulated cell under this water preset (clear, coastal, turbid-lake)",
    )
    p.add_argument("--underwater-frames", type=positive_int, default=20, help="pairs for --underwater (default: 20)")
    p.add_argument(
        "--underwater-block",
        type=int,
        default=15,
        help="BM block size under water, px (default: 15; blur and low texture need larger blocks than air's 9)",
    )
    p.add_argument("--threshold-m", type=float, default=0.01, help="inlier threshold of Eq. 5 (default: 0.01)")
    p.add_argument("--normal-weight", type=float, default=0.1, help="weight of the angle term (default: 0.1)")
    p.add_argument("--radius-min-m", type=float, default=0.01, help="smallest radius searched (default: 0.01)")
    p.add_argument("--radius-max-m", type=float, default=0.25, help="largest radius searched (default: 0.25)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fits and of a rendered dataset")
    p.add_argument("--no-check", action="store_true", help="exit 0 even when a success target is missed")
    p.add_argument("--full-path", action="store_true", help="score the whole stereo path per condition (see above)")
    p.add_argument("--full-path-frames", type=positive_int, default=20, help="pairs per condition (default: 20)")
    p.add_argument("--independent-seed", type=int, default=None, help="also score cells of this seed, separately")
    p.add_argument("--matcher", choices=("bm", "sgbm"), default="bm", help="--full-path cloud matcher (default bm)")
    p.add_argument("--enhance", action="store_true", help="--full-path: match the pre-processed (enhanced) pair")
    p.add_argument(
        "--moved-right",
        action="store_true",
        help="--full-path: right contours moved from the left and refined, no second mono stage",
    )
    p.add_argument(
        "--fit-always",
        action="store_true",
        help="--full-path: the cloud fit on every pair (the paper's path), also when both views' silhouettes with "
        "the cloud's depth are reliable (by default the fit is then skipped: StereoOptions.lazy_fit)",
    )
    p.add_argument(
        "--pairing",
        choices=("fallback", "unreliable", "always", "off"),
        default="fallback",
        help="--full-path: the target chosen by both views (detect.stereo_pairing) when the mono stage's path gives "
        "no estimate, a one-view one or one the cloud contradicts (default), on every unreliable one, on every "
        "pair, or never",
    )
    p.add_argument(
        "--conditions",
        default="air,clear,coastal,turbid-lake,lab-pair",
        help="--full-path conditions, comma-separated (default: all)",
    )
    add_batch_arguments(p)
    args = p.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        p.error(f"--workers {args.workers}: need 1 or more")
    if args.full_path:
        if args.full_path_frames < 1:
            p.error("--full-path-frames must be >= 1")
        return 0 if _full_path(args) or args.no_check else 1

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in TARGETS]
    if bad or not methods:
        p.error(f"unknown method(s) {bad}; choose from {sorted(TARGETS)}")
    if not 0 < args.radius_min_m < args.radius_max_m:
        p.error("need 0 < --radius-min-m < --radius-max-m")
    cfg = StereoOptions(
        criterion=CylinderCriterion(
            distance_threshold=args.threshold_m,
            normal_weight=args.normal_weight,
            radius_range=(args.radius_min_m, args.radius_max_m),
        )
    )
    dataset = args.dataset
    if dataset is None:
        from robots.sim.dataset import write_dataset

        dataset = args.out / "stereo-air"
        print(f"rendering {args.frames} stereo-air pairs into {dataset} (resumable) ...", file=sys.stderr)
        write_dataset(dataset, "stereo-air", frames=args.frames, seed=args.seed)
    elif not dataset.is_dir():
        p.error(f"{dataset} is not a directory")

    ok = True
    runs = [("stereo-air", dataset, cfg)]
    if args.underwater:
        uw_cfg = replace(cfg, cloud=replace(cfg.cloud, block_size=args.underwater_block))
        runs.append(
            (
                f"underwater-{args.underwater}",
                samples_from_cell(args.underwater_frames, args.seed, args.underwater),
                uw_cfg,
            )
        )
    for name, frames, run_cfg in runs:
        try:
            rep = evaluate_stereo(
                frames,
                methods,
                args.out / name,
                roi_source=args.roi,
                max_frames=args.max_frames,
                options=run_cfg,
                seed=args.seed,
                title=f"{name}: cylinder pose from stereo, ROI {args.roi}",
            )
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(rep.markdown)
        for f in rep.figures:
            print(f"wrote {f}")
        for m, s in rep.summary.items():
            met = s["success_pct"] >= TARGETS[m]
            ok &= met or name != "stereo-air"  # the targets are set for stereo-air
            print(
                f"{name} {m}: success {s['success_pct']:.1f} % (target {TARGETS[m]:.0f} %) {'ok' if met else 'MISSED'}"
            )
        if "ransac" in rep.summary:
            base = rep.summary["ransac"]["ms_median"]
            for m in ("pso", "de"):
                if m in rep.summary:
                    print(
                        f"{name} {m} / ransac time per fit: {rep.summary[m]['ms_median'] / base:.1f}x (target >= 10x)"
                    )
        print()
    return 0 if ok or args.no_check else 1


if __name__ == "__main__":
    sys.exit(main())
