#!/usr/bin/env python
"""How wide may the real arm's hand-eye views be? calib.capture.plan_visible_views on UR models, side by side.

The real-arm path (``calibrate_handeye.py --robot ur``) plans 3 x --poses view directions around the board
(tilts within --max-tilt-deg of the board normal, rolls within +-max-roll-deg) with
:func:`calib.capture.plan_visible_views`: the arm's own kinematics and joint limits, the driver's default workspace
box, IK from the arm's home (where the fake controller of the tests starts), the rough --nominal-cam mounting
(0, -0.06, 0.035 m, no rotation) and a 50 px margin. This bench plans the same way for each UR model and each
(tilt, roll) and measures, over --seeds plans:

* ``views``: directions planned of the 3 x --poses, and the share of the planned views whose board is fully
  visible through the TRUE mounting and camera (the simulated cell's, a few mm and degrees off the nominal);
* ``limit``: the smallest joint-limit margin over the planned views, deg; ``wrist`` / ``elbow``: the smallest
  ``|sin q5|`` / ``|sin q3|`` (UR wrist and elbow singularities at 0), ``smin``: the smallest singular value of the
  flange Jacobian (linear rows m/rad, angular rad/rad);
* ``bound``: the 95 % error bound of T_flange_cam (mm / deg, :meth:`calib.handeye.Covariance.bounds`) predicted for the
  --poses views the script records (the tour's first, and those calib.next_view.choose_views picks with
  --choose-views) at --robot-mm / --robot-deg / --px of noise.

  python scripts/bench_capture_plan.py                        # ur5, ur5e, ur10e; 5 seeds
  python scripts/bench_capture_plan.py --models ur5e --seeds 10 --plans 35/40 60/90
"""

from __future__ import annotations

import argparse

import numpy as np

from calib.capture import ViewPlanOptions, board_outline, plan_visible_views, predicted_in_image, within_reach
from calib.handeye import covariance_of_X, view_information
from calib.next_view import NextViewOptions, choose_views
from robots.driver import WorkspaceLimits
from robots.frames import inv_T, make_T
from robots.kinematics import ArmModel
from robots.sim.cell import make_lab_cell

NOMINAL_CAM = make_T(np.eye(3), [0.0, -0.06, 0.035])  # calibrate_handeye.py's --nominal-cam default


def _plan_figures(model, T_base_board, P_outline, P, intr, X_true, plan_opt, n, seed, noise):
    arm = ArmModel.for_robot(model)
    check = within_reach(arm, arm.limits, WorkspaceLimits(), arm.flange_frame)
    plan = plan_visible_views(arm, arm.home, T_base_board, P_outline, intr, NOMINAL_CAM, 3 * n,
                              np.random.default_rng(seed), plan_opt, check=check)  # fmt: skip
    qs = np.array([q for _, q in plan.targets])
    if len(qs) < n:
        return None
    T_bf = np.array([arm.fk(q, "flange") for q in qs])
    seen = np.mean([predicted_in_image(intr, inv_T(X_true) @ inv_T(T) @ T_base_board, P_outline, 0.0) for T in T_bf])
    margin = np.degrees(np.min(np.minimum(qs - arm.limits.lower, arm.limits.upper - qs)))
    smin = min(np.linalg.svd(arm.jacobian(q, "tool0"), compute_uv=False)[-1] for q in qs)
    mm, deg, rot = noise

    def bound(idx):
        info = view_information(X_true, T_base_board, T_bf[idx], P, intr, mm / 1e3, np.radians(deg), rot, 1.0)
        return covariance_of_X(X_true, np.linalg.inv(info.sum(axis=0))[:6, :6], 1.0).bounds(0.95)

    chosen = choose_views(T_bf, n, NOMINAL_CAM, T_base_board, P, intr, robot_sigma_m=mm / 1e3,
                          robot_sigma_rad=np.radians(deg), pixel_sigma_px=rot, options=NextViewOptions(margin_px=0.0))
    return (len(qs), seen, margin, np.min(np.abs(np.sin(qs[:, 4]))), np.min(np.abs(np.sin(qs[:, 2]))), smin,
            *bound(np.arange(n)), *bound(chosen))  # fmt: skip


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--models", nargs="+", default=["ur5", "ur5e", "ur10e"])
    p.add_argument("--plans", nargs="+", default=["35/40", "45/60", "50/90", "60/90"], help="TILT/ROLL, deg")
    p.add_argument("--poses", type=int, default=20, help="views recorded (the script's --poses)")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--robot-mm", type=float, default=1.0)
    p.add_argument("--robot-deg", type=float, default=0.02)
    p.add_argument("--px", type=float, default=0.2)
    args = p.parse_args()
    cell = make_lab_cell(seed=3)  # the board, camera and true mounting of the tests' --camera sim runs
    bp = cell.board
    c = bp.board.object_points().mean(axis=0)
    T_base_board = bp.T_base_board @ make_T(np.eye(3), c)  # the board frame at its centre
    P_outline = board_outline(bp.board) - [c[0], c[1], 0.0]
    P = bp.board.object_points() - [c[0], c[1], 0.0]
    intr, X_true = cell.eye_in_hand.intrinsics, cell.truth.T_flange_cam
    print(f"board centre {np.round(T_base_board[:3, 3], 3).tolist()} m in base_link; {args.poses} poses of "
          f"{3 * args.poses} directions; noise {args.robot_mm} mm / {args.robot_deg} deg / {args.px} px; "
          f"medians (min for limit / wrist / elbow / smin) over {args.seeds} seeds")  # fmt: skip
    print("model  tilt/roll  views  seen %  limit deg  wrist  elbow  smin   tour bound mm / deg   chosen mm / deg")
    for model in args.models:
        for pl in args.plans:
            tilt, roll = (float(v) for v in pl.split("/"))
            opt = ViewPlanOptions(max_tilt_deg=tilt, max_roll_deg=roll)
            rows = [_plan_figures(model, T_base_board, P_outline, P, intr, X_true, opt, args.poses, s,
                                  (args.robot_mm, args.robot_deg, args.px)) for s in range(args.seeds)]  # fmt: skip
            ok = np.array([r for r in rows if r is not None])
            if len(ok) == 0:
                print(f"{model:6s} {pl:>9s}  fewer than {args.poses} views in every seed")
                continue
            med, low = np.median(ok, axis=0), np.min(ok, axis=0)
            print(f"{model:6s} {pl:>9s}  {med[0]:5.0f}  {100 * np.min(ok[:, 1]):6.0f}  {low[2]:9.0f}  {low[3]:5.2f}  "
                  f"{low[4]:5.2f}  {low[5]:5.3f}   {med[6]:6.3f} / {med[7]:.4f}      {med[8]:6.3f} / {med[9]:.4f}"
                  + ("" if len(ok) == len(rows) else f"  ({len(rows) - len(ok)} seeds short)"))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
