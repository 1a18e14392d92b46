#!/usr/bin/env python
"""Are the hand-eye error bars honest? Noise recovery and 95 % coverage over simulated sessions.

For each noise level (corner noise px, robot translation mm, robot rotation deg) it simulates --sessions
eye-in-hand sessions (calib.synthetic.synthetic_eye_in_hand, --poses views each), calibrates them with
calib.handeye.calibrate_hand_eye and reports: the noise the session says it has (median over sessions, next to
the truth), the true error of T_flange_cam (RMS norm, mm / deg), the predicted 1-sigma error (median RMS norm
of the covariance) and the coverage: the fraction of per-axis errors (3 translation + 3 rotation axes, flange
frame) inside the 95 % interval (1.96 sigma); the target is 90-98 %. "chi2" is the fraction of sessions whose
6-dof error lies inside the 95 % ellipsoid.

  python scripts/bench_handeye_coverage.py                       # 4 noise levels x 60 sessions, corners
  python scripts/bench_handeye_coverage.py --sessions 100 --no-corners --method refined
  python scripts/bench_handeye_coverage.py --method auto --sessions 30 --level 0.2 1.0 0.01   # one level
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from scipy.stats import chi2
from tqdm import tqdm

from calib.handeye import calibrate_hand_eye
from calib.synthetic import synthetic_eye_in_hand

LEVELS = ((0.2, 0.1, 0.002), (0.2, 1.0, 0.01), (0.5, 0.5, 0.02), (1.0, 2.0, 0.05))  # px, mm, deg


def run_level(
    px: float, mm: float, deg: float, sessions: int, poses: int, method: str, corners: bool, seed: int
) -> dict[str, float]:
    inside, inside6, est, err, pred = [], [], [], [], []
    for s in tqdm(range(sessions), disable=not sys.stderr.isatty(), desc=f"{px} px, {mm} mm", leave=False):
        d = synthetic_eye_in_hand(
            poses,
            np.random.default_rng([seed, s, int(px * 100), int(mm * 100)]),
            corner_noise_px=px,
            robot_noise_m=mm / 1000.0,
            robot_noise_rad=np.radians(deg),
        )
        extra = {"corners": d.corners, "object_points": d.object_points, "intrinsics": d.intrinsics} if corners else {}
        r = calibrate_hand_eye(d.T_base_flange, d.T_cam_board, method, motion=None, **extra)
        c = r.covariance
        e = c.error_of(r.T_flange_cam, d.T_flange_cam)
        inside.append(np.abs(e) <= 1.96 * np.sqrt(np.diag(c.cov)))
        inside6.append(float(e @ np.linalg.solve(c.cov, e)) <= chi2.ppf(0.95, 6))
        est.append([r.noise.robot_trans_mm, r.noise.robot_rot_deg, r.noise.pixel_px])
        err.append([1000.0 * np.linalg.norm(e[3:]), np.degrees(np.linalg.norm(e[:3]))])
        pred.append([c.trans_mm, c.rot_deg])
    est_m, err_a, pred_m = np.median(est, axis=0), np.sqrt(np.mean(np.square(err), axis=0)), np.median(pred, axis=0)
    return {
        "coverage": float(np.mean(inside)),
        "chi2": float(np.mean(inside6)),
        "robot_mm": float(est_m[0]),
        "robot_deg": float(est_m[1]),
        "px": float(est_m[2]),
        "err_mm": float(err_a[0]),
        "err_deg": float(err_a[1]),
        "pred_mm": float(pred_m[0]),
        "pred_deg": float(pred_m[1]),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sessions", type=int, default=60, help="simulated sessions per noise level (default 60)")
    p.add_argument("--poses", type=int, default=20, help="views per session (default 20)")
    p.add_argument("--method", default="refined-poses", help="hand-eye method (default refined-poses)")
    p.add_argument("--no-corners", action="store_true", help="calibrate from board poses only")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--level", type=float, nargs=3, action="append", metavar=("PX", "MM", "DEG"),
                   help="a noise level (corner px, robot mm, robot deg) instead of the four default ones; repeatable")
    args = p.parse_args(argv)
    corners = not args.no_corners
    print(
        f"hand-eye coverage: {args.sessions} sessions per level, {args.poses} poses, method {args.method}, "
        f"{'corners' if corners else 'board poses only'}\n"
    )
    print(
        "| corner px | robot mm | robot deg | est. px | est. robot mm | est. robot deg | true err mm | pred 1s mm "
        "| true err deg | pred 1s deg | 95 % coverage (per axis) | 95 % ellipsoid | s/session |"
    )
    print("|---" * 13 + "|")
    total, n_total = 0.0, 0
    for px, mm, deg in args.level or LEVELS:
        t0 = time.perf_counter()
        r = run_level(px, mm, deg, args.sessions, args.poses, args.method, corners, args.seed)
        dt = (time.perf_counter() - t0) / args.sessions
        total += r["coverage"] * args.sessions
        n_total += args.sessions
        print(
            f"| {px} | {mm} | {deg} | {r['px']:.3f} | {r['robot_mm']:.3f} | {r['robot_deg']:.4f} | {r['err_mm']:.3f} "
            f"| {r['pred_mm']:.3f} | {r['err_deg']:.4f} | {r['pred_deg']:.4f} | {100 * r['coverage']:.1f} % "
            f"| {100 * r['chi2']:.1f} % | {dt:.2f} |",
            flush=True,
        )
    print(f"\nall {n_total} sessions: per-axis coverage {100 * total / n_total:.1f} % (target 90-98 %)")
    print("true err: RMS over sessions of the error norm; pred 1s: median over sessions of sqrt(trace(cov))")
    return 0


if __name__ == "__main__":
    sys.exit(main())
