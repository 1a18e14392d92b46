#!/usr/bin/env python
"""Hand-eye solvers side by side: time (ms) and accuracy for 20 and 80 poses, next to OpenCV's Tsai.

Data: synthetic eye-in-hand sets (calib.synthetic.synthetic_eye_in_hand: views of a 9x6 board planned like the
bench script's, corner noise 0.2 px, robot repeatability 0.1 mm). "ours-tsai-raw" is calib.handeye.tsai_lenz
alone; the method rows go through calibrate_hand_eye (motion check off, so they time the solver plus the
data-scale normalisation); "refined+corners" is the bundle adjustment over corner pixels. Times are CPU ms
(this thread), the median of --repeats runs; errors are the mean over --sets data sets against the known truth.

  python scripts/bench_handeye.py                 # 20 and 80 poses, 3 data sets each
  python scripts/bench_handeye.py --poses 20 40 80 --sets 5
  python scripts/bench_handeye.py --real          # held-out scores of every method on the real sets
  python scripts/bench_handeye.py --cpu           # CPU ms of each method, one thread, median of --repeats
  python scripts/bench_handeye.py --rehearse --sets 10   # the independent real set, rehearsed in simulation

--rehearse: issue 16's independent set in simulation (calib.synthetic.synthetic_real_arm): 8 views by a UR5e whose
DH table is off (joint offsets 0.02 deg, lengths 0.4 mm: a systematic error of ~1 mm, not white noise), a published
camera matrix a few px off (3 px per entry, not re-estimated), corners at 0.3 px. Every method and "auto" with and
without corners against the truth and against the closed forms' consensus (the mean of Park, Horaud, Daniilidis);
medians over --sets sessions, and how often each lands within 0.1 deg / 1 mm of the consensus.

--real: Tabb's Dataset 1 (88 views, mm) and the ETH-ASL arm (40 views, m) from tests/data, no corners (board poses
only); every method's held-out prediction error (k-fold, calib.handeye "auto") and the method "auto" returns,
with the noise the session shows and the 1-sigma of T_flange_cam; then Tabb's set again with its corners (our
detector on its 88 images in ../shared/data, Tabb's published camera matrix, skipped when the images are absent),
the nearest real analogue of issue 16's independent set, with every method against Tabb's reference and the closed
forms' consensus. The OpenCV stereo sample has no robot poses and is not a hand-eye set.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from calib.handeye import CLOSED_FORM_METHODS, METHODS, calibrate_hand_eye
from calib.real_sets import load_ethz, load_tabb, load_tabb_corners
from calib.synthetic import RealArmOptions, errors_vs_truth, synthetic_eye_in_hand, synthetic_real_arm, time_methods
from robots.frames import average_T, inv_T, pose_error


def real_sets() -> int:
    """Every method's held-out figures on the real sets, and the one "auto" chooses."""
    T_bf, T_cb, _, _ = load_tabb()
    T_bf_e, T_board_cam = load_ethz()
    sets = {
        "Tabb dataset 1 (mm: figures read 1000x)": (T_bf, T_cb, {}),
        "ETH-ASL arm (m)": (T_bf_e, inv_T(T_board_cam), {}),
    }
    try:
        tc = load_tabb_corners()
    except FileNotFoundError as e:
        print(f"Tabb with corners skipped: {e}\n")
    else:
        extra = {"corners": tc.corners, "object_points": tc.object_points, "intrinsics": tc.intrinsics}
        sets["Tabb dataset 1, its corners, published camera (mm: read 1000x)"] = (tc.T_bf, tc.T_cb, extra)
    for name, (A, B, extra) in sets.items():
        t0 = time.process_time()
        r = calibrate_hand_eye(A, B, **extra)
        print(f"## {name}: {len(A)} views, auto {time.process_time() - t0:.1f} s CPU\n")
        print(r.loo.format())
        print(r.noise.format())
        print(f"T_flange_cam {r.covariance.format()}\n")
        if name.startswith("Tabb"):
            _, _, X_ref, _ = load_tabb()
            cons = average_T(np.array([r.T_flange_cam for r in (
                calibrate_hand_eye(A, B, m, motion=None) for m in ("park", "horaud", "daniilidis")
            )]))  # fmt: skip
            print("| method | vs Tabb's reference mm | deg | vs the consensus mm | deg |\n|---|---|---|---|---|")
            for m in (*CLOSED_FORM_METHODS, "refined", "refined-poses", "auto"):
                rm = r if m == "auto" else calibrate_hand_eye(A, B, m, motion=None, **extra)
                et, er = pose_error(rm.T_flange_cam, X_ref)
                ct, cr = pose_error(rm.T_flange_cam, cons)
                print(f"| {m} | {et:.2f} | {np.degrees(er):.3f} | {ct:.2f} | {np.degrees(cr):.3f} |")
            print()
    return 0


def rehearse(args) -> int:
    """Every method and "auto" on rehearsals of the independent real set, against the truth and the consensus."""
    opt = RealArmOptions()  # its defaults: the arm (0.3 px corners, not --corner-noise-px)
    rows: dict[str, list[tuple[float, float, float, float]]] = {}
    chose: dict[str, list[str]] = {"auto": [], "auto+corners": []}
    abs_err = []
    for k in range(args.sets):
        d, err = synthetic_real_arm(8, np.random.default_rng([args.seed, k]), opt)
        abs_err.append(err)
        extra = {"corners": list(d.corners), "object_points": d.object_points, "intrinsics": d.intrinsics}
        res = {m: calibrate_hand_eye(d.T_base_flange, d.T_cam_board, m, motion=None) for m in METHODS}
        for m in ("refined", "auto"):
            res[m + "+corners"] = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, m, motion=None, **extra)
        cons = average_T(np.array([res[m].T_flange_cam for m in ("park", "horaud", "daniilidis")]))
        for m, r in res.items():
            et, er = errors_vs_truth(r, d.T_flange_cam)
            ct, cr = pose_error(r.T_flange_cam, cons)
            rows.setdefault(m, []).append((et, er, 1000.0 * ct, float(np.degrees(cr))))
        cells = []
        for m in ("auto", "auto+corners"):
            chose[m].append(res[m].method + ("*" if res[m].loo.consensus else ""))
            et, er, ct, cr = rows[m][-1]
            rt, rr = rows["refined+corners" if m == "auto+corners" else "refined"][-1][:2]
            cells.append(
                f"{m} {chose[m][-1]}: truth {et:.2f} mm {er:.3f} deg (refined {rt:.2f} / {rr:.3f}), "
                f"consensus {ct:.2f} mm {cr:.3f} deg"
            )
        print(f"session {k}: " + "; ".join(cells), flush=True)
    e = np.concatenate(abs_err)
    print(
        f"\n{args.sets} rehearsals, 8 views: the arm's absolute pose error {1000 * np.median(e[:, 0]):.2f} mm / "
        f"{np.degrees(np.median(e[:, 1])):.3f} deg (median over views)\n"
    )
    print("| method | vs truth mm | vs truth deg | vs consensus mm | vs consensus deg | within 0.1 deg / 1 mm |")
    print("|---|---|---|---|---|---|")
    for m, v in rows.items():
        a = np.array(v)
        within = np.mean((a[:, 2] <= 1.0) & (a[:, 3] <= 0.1))
        med = np.median(a, axis=0)
        print(f"| {m} | {med[0]:.2f} | {med[1]:.3f} | {med[2]:.2f} | {med[3]:.3f} | {100 * within:.0f} % |")
    print("\nmedians over sessions; * = the consensus overruled the held-out winner (calib.handeye._consensus)")
    for m, c in chose.items():
        print(f"{m} chose: " + ", ".join(c))
    return 0


def cpu_times(args) -> int:
    """CPU time (ms, this process, median of --repeats) of every method with and without corners, --poses[0]
    views; each call with the noise estimate and the covariance it returns (what a caller gets)."""
    n = args.poses[0]
    d = synthetic_eye_in_hand(
        n, np.random.default_rng([args.seed, n]), corner_noise_px=args.corner_noise_px,
        robot_noise_m=args.robot_noise_mm / 1000.0,
    )  # fmt: skip
    extra = {"corners": d.corners, "object_points": d.object_points, "intrinsics": d.intrinsics}
    print(f"CPU ms per call, {n} poses, corner noise {args.corner_noise_px} px, robot {args.robot_noise_mm} mm\n")
    print("| method | board poses only | with corners |")
    print("|---|---|---|")
    for m in METHODS:
        cells = []
        for kw in ({}, extra):
            ts = []
            for _ in range(args.repeats):
                t0 = time.process_time()
                calibrate_hand_eye(d.T_base_flange, d.T_cam_board, m, motion=None, **kw)
                ts.append(time.process_time() - t0)
            cells.append(f"{1000.0 * np.median(ts):.1f}")
        print(f"| {m} | " + " | ".join(cells) + " |", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--poses", type=int, nargs="+", default=[20, 80], help="pose counts to compare (default 20 80)")
    p.add_argument("--sets", type=int, default=3, help="data sets per pose count for the errors (default 3)")
    p.add_argument("--repeats", type=int, default=3, help="timing repeats, median taken (default 3)")
    p.add_argument("--corner-noise-px", type=float, default=0.2, help="corner noise, px per axis (default 0.2)")
    p.add_argument("--robot-noise-mm", type=float, default=0.1, help="robot repeatability, mm per axis (default 0.1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--real", action="store_true", help="held-out scores of every method on the real sets instead")
    p.add_argument("--cpu", action="store_true", help="CPU ms of every method (set OMP_NUM_THREADS=1) instead")
    p.add_argument("--rehearse", action="store_true", help="the independent real set rehearsed in simulation")
    args = p.parse_args(argv)
    if args.rehearse:
        return rehearse(args)
    if args.real:
        return real_sets()
    if args.cpu:
        return cpu_times(args)

    rows: dict[str, dict[int, tuple[float, float, float]]] = {}
    for n in args.poses:
        errs: dict[str, list[tuple[float, float]]] = {}
        times: dict[str, float] = {}
        for k in range(args.sets):
            d = synthetic_eye_in_hand(
                n,
                np.random.default_rng([args.seed, n, k]),
                corner_noise_px=args.corner_noise_px,
                robot_noise_m=args.robot_noise_mm / 1000.0,
            )
            if k == 0:
                times = time_methods(d, METHODS, repeats=args.repeats)
            extra = {"corners": d.corners, "object_points": d.object_points, "intrinsics": d.intrinsics}
            for m in METHODS:
                errs.setdefault(m, []).append(
                    errors_vs_truth(calibrate_hand_eye(d.T_base_flange, d.T_cam_board, m, motion=None), d.T_flange_cam)
                )
            errs.setdefault("refined+corners", []).append(
                errors_vs_truth(
                    calibrate_hand_eye(d.T_base_flange, d.T_cam_board, "refined", motion=None, **extra),
                    d.T_flange_cam,
                )
            )
        for name, ms in times.items():
            e = np.mean(errs[name], axis=0) if name in errs else (np.nan, np.nan)
            rows.setdefault(name, {})[n] = (ms, float(e[0]), float(e[1]))

    ref = "opencv-tsai"
    head = " | ".join(f"{n} poses: ms | x OpenCV Tsai | err mm | err deg" for n in args.poses)
    print(
        f"hand-eye solvers, corner noise {args.corner_noise_px} px, robot {args.robot_noise_mm} mm, "
        f"{args.sets} data sets per size\n"
    )
    print(f"| method | {head} |")
    print("|---|" + "---|---|---|---|" * len(args.poses))
    for name, by_n in rows.items():
        cells = []
        for n in args.poses:
            ms, em, ed = by_n[n]
            ratio = ms / rows[ref][n][0]
            cells.append(
                f"{ms:.2f} | {ratio:.2f} | "
                + ("-" if np.isnan(em) else f"{em:.3f}")
                + " | "
                + ("-" if np.isnan(ed) else f"{ed:.4f}")
            )
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\nours-tsai-raw equals opencv-tsai to 1e-6 (tests/test_calib_handeye.py); '-' = not an estimate of its own")
    return 0


if __name__ == "__main__":
    sys.exit(main())
