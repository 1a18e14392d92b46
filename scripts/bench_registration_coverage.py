#!/usr/bin/env python
"""Are the registration's error bars honest? 95 % coverage of ``T_base_stereo``'s covariance over simulated sessions.

Each session is the paper's route with known truth: the eye-in-hand camera views a board on the table from --poses
robot poses (``calib.synthetic.synthetic_eye_in_hand``: noisy corners, PnP, robot repeatability noise), a fixed
stereo pair 1.2 m away sees the same board at each pose (its corners projected into both cameras with the same
pixel noise, the pose by ``calib.registration.stereo_board_pose``), and the hand-eye transform used is the truth
perturbed by a draw from a stated hand-eye covariance (the one passed as ``hand_eye_covariance``, as
``HandEyeResult.covariance`` would be). ``calib.registration.register_stereo`` then gives ``T_base_stereo`` and its
covariance. Reported per noise level: the true error (RMS norm, mm / deg), the predicted 1 sigma (median RMS norm),
the fraction of per-axis errors (3 rotation + 3 translation axes, base frame) inside the 95 % interval (1.96 sigma;
target 90-98 %), the fraction of sessions inside the 95 % ellipsoid (chi2, 6 dof), and how many sessions the default
:class:`calib.registration.SigmaLimits` would refuse.

    python scripts/bench_registration_coverage.py                  # 4 levels x 100 sessions, 6 poses
    python scripts/bench_registration_coverage.py --sessions 200 --poses 4 10
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from calib.camera import StereoCalibration
from calib.handeye import Covariance, SpreadLimits
from calib.registration import RegistrationOptions, SigmaLimits, register_stereo, stereo_board_pose
from calib.synthetic import default_intrinsics, project_board, synthetic_eye_in_hand
from robots.frames import inv_T, look_at, make_T

LEVELS = (  # corner noise px, robot noise mm, robot noise deg, hand-eye 1 sigma mm, hand-eye 1 sigma deg
    (0.2, 0.1, 0.002, 0.1, 0.02),
    (0.5, 0.5, 0.01, 0.3, 0.05),
    (1.0, 1.0, 0.02, 0.5, 0.1),
    (2.0, 2.0, 0.05, 1.0, 0.2),
)
T_BASE_BOARD = make_T(np.diag([1.0, -1.0, -1.0]), [0.45, 0.1, 0.02])  # synthetic_eye_in_hand's default board
T_BASE_STEREO = look_at([1.35, 0.05, 0.8], [0.5, 0.15, 0.0])  # the lab cell's pair, aimed near the board
T_RIGHT_LEFT = make_T(np.eye(3), [-0.1, 0.0, 0.0])  # 0.1 m baseline
NO_REFUSAL = RegistrationOptions(spread=SpreadLimits(refuse=False), sigma=SigmaLimits(refuse=False))


def session(poses: int, level: tuple[float, ...], rng: np.random.Generator) -> tuple[float, ...]:
    """One simulated registration: (error (6,) in Covariance terms, covariance (6, 6)) as a flat tuple."""
    px, mm, deg, he_mm, he_deg = level
    d = synthetic_eye_in_hand(
        poses, rng, corner_noise_px=px, robot_noise_m=mm * 1e-3, robot_noise_rad=np.radians(deg),
        T_base_board=T_BASE_BOARD,
    )  # fmt: skip
    intr = default_intrinsics()
    stereo = StereoCalibration(intr, intr, T_RIGHT_LEFT)
    T_stereo_board_true = inv_T(T_BASE_STEREO) @ T_BASE_BOARD
    T_sb = []
    for _ in range(poses):  # the pair measures the board again at every robot pose: its pixel noise is new each time
        uv_l, _ = project_board(intr, T_stereo_board_true, d.object_points)
        uv_r, _ = project_board(intr, T_RIGHT_LEFT @ T_stereo_board_true, d.object_points)
        T_sb.append(
            stereo_board_pose(
                stereo, uv_l + rng.normal(0, px, uv_l.shape), uv_r + rng.normal(0, px, uv_r.shape), d.object_points
            )[0]  # fmt: skip
        )
    cov_he = Covariance(np.diag([np.radians(he_deg)] * 3 + [he_mm * 1e-3] * 3) ** 2)
    e_he = rng.multivariate_normal(np.zeros(6), cov_he.cov)
    X = d.T_flange_cam
    X_est = make_T(Rotation.from_rotvec(e_he[:3]).as_matrix() @ X[:3, :3], X[:3, 3] + e_he[3:])
    r = register_stereo(d.T_base_flange, X_est, d.T_cam_board, np.array(T_sb), NO_REFUSAL, hand_eye_covariance=cov_he)
    e = r.covariance.error_of(r.T_base_stereo, T_BASE_STEREO)
    return e, r.covariance


def run_level(level: tuple[float, ...], sessions: int, poses: int, seed: int) -> dict[str, float]:
    inside, inside6, err_mm, err_deg, pred_mm, pred_deg, refused = [], [], [], [], [], [], 0
    for s in range(sessions):
        e, c = session(poses, level, np.random.default_rng([seed, s, poses, int(100 * level[0])]))
        inside.append(np.abs(e) <= 1.96 * np.sqrt(np.diag(c.cov)))
        inside6.append(float(e @ np.linalg.solve(c.cov, e)) <= chi2.ppf(0.95, 6))
        err_mm.append(1e3 * np.linalg.norm(e[3:]))
        err_deg.append(np.degrees(np.linalg.norm(e[:3])))
        pred_mm.append(c.trans_mm)
        pred_deg.append(c.rot_deg)
        lim = SigmaLimits()
        refused += int(max(c.sigma_trans_mm) > lim.max_mm or max(c.sigma_rot_deg) > lim.max_deg)
    return {
        "err_mm": float(np.sqrt(np.mean(np.square(err_mm)))),
        "err_deg": float(np.sqrt(np.mean(np.square(err_deg)))),
        "pred_mm": float(np.median(pred_mm)),
        "pred_deg": float(np.median(pred_deg)),
        "coverage": float(np.mean(inside)),
        "chi2": float(np.mean(inside6)),
        "refused": refused,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sessions", type=int, default=100, help="simulated sessions per level (default 100)")
    p.add_argument("--poses", type=int, nargs="+", default=[6], help="robot poses per session (default 6)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    args = p.parse_args(argv)
    print(f"registration coverage: {args.sessions} sessions per row; 1 sigma from RegistrationResult.covariance")
    print(
        "| poses | px | robot mm / deg | hand-eye 1s mm / deg | true err mm | pred 1s mm | true err deg "
        "| pred 1s deg | 95 % coverage (per axis) | 95 % ellipsoid | refused (2 mm, 0.2 deg) | s/session |"
    )
    print("|" + "---|" * 12)
    total, n_total = 0.0, 0
    for poses in args.poses:
        for level in LEVELS:
            t0 = time.process_time()
            r = run_level(level, args.sessions, poses, args.seed)
            dt = (time.process_time() - t0) / args.sessions
            total += r["coverage"] * args.sessions
            n_total += args.sessions
            px, mm, deg, he_mm, he_deg = level
            print(
                f"| {poses} | {px} | {mm} / {deg} | {he_mm} / {he_deg} | {r['err_mm']:.3f} | {r['pred_mm']:.3f} "
                f"| {r['err_deg']:.4f} | {r['pred_deg']:.4f} | {100 * r['coverage']:.1f} % | {100 * r['chi2']:.1f} % "
                f"| {r['refused']} | {dt:.3f} |",
                flush=True,
            )
    print(f"\nall {n_total} sessions: per-axis coverage {100 * total / n_total:.1f} % (target 90-98 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
