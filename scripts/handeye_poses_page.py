#!/usr/bin/env python
"""Write docs/handeye-poses.md: how many poses a hand-eye calibration needs, from the simulator.

Simulated eye-in-hand sessions (the board, camera and hand-eye truth of calib.synthetic; views from
calib.capture.plan_view_poses at 0.3-0.6 m, measured with corner and robot noise, scripts/bench_next_view.py's
SimulatedCell) calibrated with calib.handeye "refined-poses" on the corners. Each cell of the tables is the median
over
--sessions sessions of the true error of T_flange_cam (mm / deg) and, beside it, the median predicted 1-sigma
(the result's covariance, RMS norm). Three tables: error vs number of poses at three robot noise levels; vs the
angular range of the views (the largest tilt from the board normal; rolls up to 1.5 x that); vs the corner noise.
A fourth, the floor at 1 mm: the Cramer-Rao bound of the best views of three angular ranges (no sessions: the
bound of calib.next_view.choose_views' picks, which the refinement reaches).

  python scripts/handeye_poses_page.py                 # 8 sessions per cell -> docs/handeye-poses.md
  python scripts/handeye_poses_page.py --sessions 20 --out /tmp/poses.md
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from bench_next_view import SimulatedCell  # noqa: E402 - beside this script
from tqdm import tqdm

from calib.capture import plan_view_poses, predicted_in_image
from calib.handeye import calibrate_hand_eye, covariance_of_X, view_information
from calib.next_view import choose_views
from calib.synthetic import DEFAULT_BOARD, SYNTHETIC_T_FLANGE_CAM, default_intrinsics
from robots.frames import inv_T, make_T, pose_error
from robots.io import atomic_write_text

POSES = (6, 8, 10, 15, 20, 30)
ROBOT = ((0.1, 0.002), (0.5, 0.01), (1.0, 0.02))  # mm, deg per axis
TILTS = (10.0, 20.0, 30.0, 40.0)  # deg
PIXELS = (0.1, 0.2, 0.5, 1.0)  # px per axis
FLOOR_POSES = (8, 10, 12, 15, 20, 30, 40)
FLOOR_RANGES = ((35.0, 40.0), (60.0, 90.0), (70.0, 180.0))  # deg: largest tilt, largest roll


def cell(n: int, px: float, mm: float, deg: float, tilt: float, sessions: int, seed: int) -> tuple[float, ...]:
    """Median true error (mm, deg) and median predicted 1 sigma (mm, deg) over ``sessions`` sessions of n views."""
    rows = []
    for s in range(sessions):
        rng = np.random.default_rng([seed, s, n, int(1000 * px), int(1000 * mm), int(tilt)])
        # twice the views planned, the first n that hold the whole board taken
        c = SimulatedCell(rng, 2 * n, px, mm / 1000.0, np.radians(deg), max_tilt_deg=tilt, max_roll_deg=1.5 * tilt)
        if len(c.candidates) < n:
            continue
        views = [c.measure(k) for k in rng.permutation(len(c.candidates))[:n]]
        r = calibrate_hand_eye(
            np.array([v[0] for v in views]), np.array([v[1] for v in views]), "refined-poses",
            corners=[v[2] for v in views], object_points=c.P, intrinsics=c.intr, motion=None,
        )  # fmt: skip
        e = pose_error(r.T_flange_cam, c.X)
        rows.append((1000.0 * e[0], np.degrees(e[1]), r.covariance.trans_mm, r.covariance.rot_deg))
    return tuple(np.median(rows, axis=0)) if rows else (np.nan,) * 4


def floor(ranges: tuple[float, float], poses: tuple[int, ...], seed: int) -> list[tuple[float, float, float]]:
    """The Cramer-Rao bound at robot 1 mm / 0.02 deg per axis and 0.2 px of the best views a plan can take: per pose
    count in ``poses``, (median error mm, probability within 0.5 mm and 0.05 deg, 95 % bound mm) of the zero-mean
    Gaussian error the views chosen by :func:`calib.next_view.choose_views` among 400 candidates (tilts and rolls
    to ``ranges``, 0.3-0.6 m, every one showing the board) leave; the noise-weighted refinement reaches it
    (tests/calib/test_next_view.py)."""
    X, K, P = SYNTHETIC_T_FLANGE_CAM, default_intrinsics(), DEFAULT_BOARD.object_points()
    Y = make_T(np.diag([1.0, -1.0, -1.0]), [0.45, 0.1, 0.02])
    rng = np.random.default_rng([seed, int(ranges[0]), int(ranges[1])])
    T = plan_view_poses(Y, P.mean(axis=0), 400, rng, max_tilt_deg=ranges[0], max_roll_deg=ranges[1])
    C = np.array([T_bc @ inv_T(X) for T_bc in T if predicted_in_image(K, inv_T(T_bc) @ Y, P, 20.0)])
    noise = (1e-3, np.radians(0.02), 0.2)
    idx = choose_views(C, max(poses), X, Y, P, K, robot_sigma_m=noise[0], robot_sigma_rad=noise[1],
                       pixel_sigma_px=noise[2])  # fmt: skip
    info = view_information(X, Y, C[idx], P, K, *noise, 1.0)
    out = []
    for n in poses:
        cov = covariance_of_X(X, np.linalg.inv(info[:n].sum(axis=0))[:6, :6], 1.0)
        e = rng.multivariate_normal(np.zeros(6), cov.cov, 20_000)
        et, er = 1000.0 * np.linalg.norm(e[:, 3:], axis=1), np.degrees(np.linalg.norm(e[:, :3], axis=1))
        out.append((float(np.median(et)), float(np.mean((et <= 0.5) & (er <= 0.05))), cov.bounds(0.95)[0]))
    return out


def fmt(v: tuple[float, ...]) -> str:
    return f"{v[0]:.2f} mm / {v[1]:.3f} deg (1σ {v[2]:.2f} / {v[3]:.3f})"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sessions", type=int, default=8, help="simulated sessions per table cell (default 8)")
    p.add_argument("--out", type=Path, default=Path("docs") / "handeye-poses.md", help="markdown file to write")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    jobs = len(POSES) * len(ROBOT) + len(TILTS) + len(PIXELS)
    bar = tqdm(total=jobs, disable=not sys.stderr.isatty(), desc="table cells")
    L = ["# How many poses for a hand-eye calibration?", ""]
    L += [
        "Generated by `scripts/handeye_poses_page.py` from the simulator (do not edit by hand). Eye-in-hand, a 9x6 "
        "board of 30 mm squares at 0.3-0.6 m, 640x480 at f = 600 px, `calib.handeye` method `refined-poses` on the "
        f"corners. Each cell: the median over {args.sessions} simulated sessions of the true error of "
        "`T_flange_cam` (translation mm / rotation deg) and, in brackets, the median 1σ the result itself "
        "reports (RMS norm of its covariance). Robot noise is per axis (translation mm, rotation deg); views tilt "
        "up to 35 deg from the board normal and roll up to 52 deg unless a table varies it.",
        "",
        "## Error vs number of poses (corner noise 0.2 px)",
        "",
        "| poses | " + " | ".join(f"robot {mm} mm / {deg} deg" for mm, deg in ROBOT) + " |",
        "|---" * (len(ROBOT) + 1) + "|",
    ]
    for n in POSES:
        cells = []
        for mm, deg in ROBOT:
            cells.append(fmt(cell(n, 0.2, mm, deg, 35.0, args.sessions, args.seed)))
            bar.update()
        L.append(f"| {n} | " + " | ".join(cells) + " |")
    L += ["", "## Error vs angular range (15 poses, 0.2 px, robot 0.5 mm / 0.01 deg)", "",
          "| largest tilt | error (1σ) |", "|---|---|"]  # fmt: skip
    for tilt in TILTS:
        L.append(f"| {tilt:.0f} deg | {fmt(cell(15, 0.2, 0.5, 0.01, tilt, args.sessions, args.seed))} |")
        bar.update()
    L += ["", "## Error vs corner noise (15 poses, robot 0.1 mm / 0.002 deg)", "", "| corner noise | error (1σ) |",
          "|---|---|"]  # fmt: skip
    for px in PIXELS:
        L.append(f"| {px} px | {fmt(cell(15, px, 0.1, 0.002, 35.0, args.sessions, args.seed))} |")
        bar.update()
    bar.close()
    L += ["", "## The floor at 1 mm: the best views a plan can take (robot 1 mm / 0.02 deg, 0.2 px)", "",
          "The Cramer-Rao bound of the views `calib.next_view.choose_views` picks among 400 candidates of each angular "
          "range (no arm: every view counts as reachable), which the noise-weighted refinement reaches "
          "(`scripts/bench_next_view.py --bound`): the median translation error, the chance of being within 0.5 mm "
          "and 0.05 deg, and the 95 % bound. No choice of views does better at this noise.", "",
          "| poses | " + " | ".join(f"tilts to {t:.0f} deg, rolls to {r:.0f} deg" for t, r in FLOOR_RANGES) + " |",
          "|---" * (len(FLOOR_RANGES) + 1) + "|"]  # fmt: skip
    floors = [floor(r, FLOOR_POSES, args.seed) for r in FLOOR_RANGES]
    for i, n in enumerate(FLOOR_POSES):
        L.append(f"| {n} | " + " | ".join(f"{f[i][0]:.2f} mm, {100 * f[i][1]:.0f} % within, 95 %: {f[i][2]:.2f} mm"
                                          for f in floors) + " |")  # fmt: skip
    L += [
        "",
        "## Reading it",
        "",
        "- The robot's own pose error sets the floor: the translation error falls as 1/sqrt(poses) from the robot "
        "noise down, so a 1 mm arm needs several times the poses of a 0.1 mm one for the same accuracy.",
        "- Views that tilt little leave the rotation about the optical axis and the translation along it poorly "
        "determined; tilts of 30 deg and more about different axes are worth more than extra poses.",
        "- At a millimetre of robot noise the translation of `T_flange_cam` is seen only through the rotations between "
        "views: along the optical axis only through tilts (the information per view grows as the squared sine of the "
        "tilt from the mean view direction), across it only through rolls about the optical axis. So the views must "
        "tilt to the edge of what still shows the board, in every direction, and roll far. The simulated cell plans "
        "that way (`calib.sim_cell.HANDEYE_VIEW_PLAN`: tilts to 60 deg, rolls to 90 deg, its reachable views ranked "
        "by `calib.next_view.choose_views` from six directions planned per view wanted) and takes 80 of them "
        "(`calib.sim_cell.HANDEYE_VIEWS`: within 0.5 mm / 0.05 deg in 96.5 % of 200 noise draws on 20 rendered "
        "sessions, every session's first draw within; 82.5 % with its former 40 views). No plan makes it certain: "
        "each view's robot error reaches the translation of `T_flange_cam` through an orthogonal rotation, so with N "
        "views at 1 mm per axis its covariance is at least (1 mm)^2 / N per axis and P(within 0.5 mm) at most "
        "P(chi2_3 <= N / 4): 52 % at 10 views, 83 % at 20, 98.1 % at 40, even with the board's pose known and the "
        "views spread over every rotation (`scripts/bench_next_view.py --rendered`, the floor column). "
        "A real arm plans narrower views: "
        "`scripts/calibrate_handeye.py` tilts to 50 deg and rolls to 40 deg (`calib.capture.ViewPlanOptions`; "
        "`scripts/bench_capture_plan.py` finds 90 deg rolls break the joint-step tour and 60 deg tilts stretch a "
        "UR5's elbow near its singularity), and `--choose-views` ranks the views it plans the same way. "
        "`scripts/bench_next_view.py --cell`, `--cell-plan` and "
        "`--rendered` measure what it buys at 1 mm / 0.02 deg against the spiral of 35 deg tilts and 40 deg rolls.",
        "- At 1 mm of robot noise the estimator is at its Cramer-Rao bound (`scripts/bench_next_view.py --bound`: "
        "its mean squared error within 5 % of the bound's on the simulated cell), so no weighting does better: only "
        "more views, or wider ones, help. The floor table says how much: with the best views 10 poses leave a median "
        "error of about 0.5 mm (within 0.5 mm / 0.05 deg in about half of the sessions), 30 poses about 0.3 mm "
        "(90 %); the views of a narrow cone (35 deg tilts, 40 deg rolls) need 30 poses for that median.",
        "- `--target-mm/--target-deg` mean: within that of the truth with probability `--confidence` (default 95 %), "
        "as predicted from the covariance; at 1 mm of robot noise a 95 % bound of 0.5 mm takes far more poses than a "
        "median error of 0.5 mm (`--confidence 0.5`).",
        "- The result's own 1σ (in brackets) tracks the true error: use it (in `handeye.yaml`, `sigma_trans_mm` and "
        "`sigma_rot_deg`) and `scripts/calibrate_handeye.py --target-mm/--target-deg` to stop when it is enough.",
        "",
        f"Generated in {time.perf_counter() - t0:.0f} s.",
    ]
    atomic_write_text(args.out, "\n".join(L) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
