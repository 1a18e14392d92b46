#!/usr/bin/env python
"""Stereo-to-base registration on the simulated cell: what its error against the truth comes from, seeds side by side.

The paper's route (the floor board seen at once by the eye-in-hand camera and the fixed pair) through the cell's own
capture code, with the hand-eye and the wrist intrinsics at the truth so that only the pair's part shows. The pair is
calibrated (its intrinsics too) from N views of a board carried by the gripper, three ways: k3 free and the board near
the rig's axis (+-0.14 x its distance: the cell's plan before), k3 fixed near the axis, and k3 fixed with the board
over the whole picture, out to 0.85 m or 1.05 m from the rig (the floor board lies ~1.3 m away); the defaults now are
k3 fixed, near the axis (``calib.sim_cell.STEREO_INTRINSICS_OPTIONS``, ``STEREO_OFF_AXIS``). The AX = ZB result of
the same views is a row too. Then the
registration from 6 robot poses with the floor board left where it lies (1 placement) or moved between samples (3
placements, 2 poses each). Rows: variants; columns: seeds, then the mean and the worst; each cell "mm/deg". A second
table: the error at the pipe's placements (``workspace_error_mm``), what the approach's first viewpoint inherits.

    python scripts/bench_registration.py [--seeds 0 1 2 3 4 5] [--views 12 24] [--placements 1 3]

``--chain``: instead, the simulated cell's own calibration chain as the demo runs it
(``calib.sim_cell.calibrate_sim_cell`` on the trials' lab cell, ``default_rng([seed, 1])``: estimated wrist
intrinsics and hand-eye), its paper route and the AX = ZB route of the same stereo views side by side, seeds as
columns, then the mean and the worst.
"""

from __future__ import annotations

import argparse
import sys
import time

import cv2
import numpy as np

from approach.trials import TrialsOptions
from calib.camera import CalibrationOptions
from calib.handeye import SpreadLimits
from calib.registration import RegistrationOptions, SigmaLimits
from calib.sim_cell import (
    STEREO_DISTANCE_M,
    STEREO_INTRINSICS_OPTIONS,
    STEREO_OFF_AXIS,
    calibrate_sim_cell,
    floor_board_placements,
    run_registration_sim,
    run_stereo_calibration_sim,
)
from robots.camera import project_points
from robots.frames import inv_T, transform_points
from robots.sim.cell import CYLINDER_REGION, make_lab_cell

DIAGNOSE = RegistrationOptions(spread=SpreadLimits(refuse=False), sigma=SigmaLimits(refuse=False))  # never refuse
PAIR_PLANS = {  # intrinsics options, off-axis fractions, distances (m)
    "k3 free, near the axis": (CalibrationOptions(), STEREO_OFF_AXIS, STEREO_DISTANCE_M),
    "k3 fixed, near the axis": (STEREO_INTRINSICS_OPTIONS, STEREO_OFF_AXIS, STEREO_DISTANCE_M),
    "k3 fixed, whole picture": (STEREO_INTRINSICS_OPTIONS, (0.3, 0.25), STEREO_DISTANCE_M),
    "k3 fixed, whole picture, to 1.05 m": (STEREO_INTRINSICS_OPTIONS, (0.3, 0.25), (0.6, 1.05)),
}


def workspace_error_mm(cell, stereo, T_base_stereo) -> float:
    """RMS error (mm) of points where the pipe lies (the cell's placement region, 3 cm above the floor: a 5x5 grid),
    projected by the TRUE pair, triangulated through the estimated ``stereo`` and taken to base_link by the estimated
    ``T_base_stereo``: the error the approach's first viewpoint inherits (the paper route's registration through the
    floor board absorbs part of the pair's depth error there, AX = ZB does not)."""
    tr = cell.truth
    xs = np.linspace(*CYLINDER_REGION["x"], 5)
    ys = np.linspace(*CYLINDER_REGION["y"], 5)
    P_base = np.array([[x, y, 0.03] for x in xs for y in ys])
    P_left = transform_points(inv_T(tr.T_base_stereo), P_base)
    uv_l = project_points(cell.stereo.left_intrinsics, P_left)
    uv_r = project_points(cell.stereo.right_intrinsics, transform_points(tr.T_right_left, P_left))
    nl = cv2.undistortPoints(uv_l.reshape(-1, 1, 2), stereo.left.K, stereo.left.dist).reshape(-1, 2)
    nr = cv2.undistortPoints(uv_r.reshape(-1, 1, 2), stereo.right.K, stereo.right.dist).reshape(-1, 2)
    X = cv2.triangulatePoints(np.eye(3, 4), stereo.T_right_left[:3], nl.T, nr.T)
    P_est = transform_points(T_base_stereo, (X[:3] / X[3]).T)
    return float(1e3 * np.sqrt(np.mean(np.sum((P_est - P_base) ** 2, axis=1))))


def chain(seeds: list[int]) -> int:
    """``--chain``: calibrate_sim_cell as the demo calls it, both routes from one run (the paper route's run also
    holds the AX = ZB result of its stereo views)."""
    topt = TrialsOptions()
    rows: dict[str, list[tuple[float, float]]] = {}
    pipe: dict[str, list[float]] = {}
    t0 = time.perf_counter()
    for seed in seeds:
        cell = make_lab_cell(seed, water=topt.water, radius=topt.radius_m, length=topt.length_m,
                             supersample=topt.supersample)  # fmt: skip
        r = calibrate_sim_cell(cell, np.random.default_rng([seed, 1]), registration_route="paper")
        st = r.stereo_run
        rows.setdefault("hand-eye (refined)", []).append((r.errors.handeye_mm, r.errors.handeye_deg))
        rows.setdefault("pair baseline, rotation", []).append((st.baseline_error_mm, st.rotation_error_deg))
        rows.setdefault("paper route (floor board)", []).append((r.errors.registration_mm, r.errors.registration_deg))
        rows.setdefault("AX=ZB (stereo views)", []).append((st.axzb_error_mm, st.axzb_error_deg))
        s = r.registration.covariance
        rows.setdefault("paper route: predicted 1 sigma, worst axis", []).append(
            (float(s.sigma_trans_mm.max()), float(s.sigma_rot_deg.max()))
        )
        pipe.setdefault("paper route (floor board)", []).append(workspace_error_mm(cell, st.stereo, r.T_base_stereo))
        pipe.setdefault("AX=ZB (stereo views)", []).append(workspace_error_mm(cell, st.stereo, st.axzb.T_base_stereo))
        print(f"seed {seed} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    _table(f"the cell's calibration chain (demo's lab cell, {st.n_views} stereo views): error vs truth, mm/deg",
           seeds, rows, pipe)  # fmt: skip
    return 0


def _table(title: str, seeds: list[int], rows: dict, pipe: dict) -> None:
    w = max(len(k) for k in [*rows, *pipe]) + 1
    print(title)
    print(f"{'variant':<{w}}" + "".join(f"{'seed ' + str(s):>13}" for s in seeds) + f"{'mean':>13}{'worst':>13}")
    for name, v in rows.items():
        a = np.array(v)
        cells = "".join(f"{m:7.2f}/{d:5.3f}" for m, d in a)
        print(f"{name:<{w}}{cells}{a[:, 0].mean():7.2f}/{a[:, 1].mean():5.3f}{a[:, 0].max():7.2f}/{a[:, 1].max():5.3f}")
    print("\nwhere the pipe lies: points triangulated by the estimated pair, through the registration, RMS mm vs truth")
    for name, v in pipe.items():
        a = np.array(v)
        print(f"{name:<{w}}" + "".join(f"{m:13.2f}" for m in a) + f"{a.mean():13.2f}{a.max():13.2f}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5], help="cell seeds (default 0-5)")
    p.add_argument("--views", type=int, nargs="+", default=[12, 24], help="stereo calibration views (default 12 24)")
    p.add_argument("--placements", type=int, nargs="+", default=[1, 3], help="board placements (default 1 3)")
    p.add_argument("--poses", type=int, default=6, help="registration robot poses in all (default 6)")
    p.add_argument("--plans", nargs="+", default=list(PAIR_PLANS), choices=list(PAIR_PLANS), metavar="PLAN",
                   help="pair calibration plans (default all: " + "; ".join(PAIR_PLANS) + ")")  # fmt: skip
    p.add_argument("--chain", action="store_true", help="the cell's own calibration chain, both routes (see above)")
    args = p.parse_args(argv)
    if args.chain:
        return chain(args.seeds)
    rows: dict[str, list[tuple[float, float]]] = {}
    pipe: dict[str, list[float]] = {}
    t0 = time.perf_counter()
    for seed in args.seeds:
        for plan in args.plans:
            opts, off_axis, dist = PAIR_PLANS[plan]
            for n in args.views:
                cell = make_lab_cell(seed)
                st = run_stereo_calibration_sim(cell, n, np.random.default_rng(seed + 3), calibrate_intrinsics=True,
                                                intrinsics_options=opts, off_axis=off_axis,
                                                distance_m=dist, axzb_spread=DIAGNOSE.spread)  # fmt: skip
                rows.setdefault(f"{plan}, {n} views: pair baseline, rot", []).append(
                    (st.baseline_error_mm, st.rotation_error_deg)
                )
                rows.setdefault(f"{plan}, {n} views: AX=ZB (same views)", []).append(
                    (st.axzb_error_mm, st.axzb_error_deg)
                )
                pipe.setdefault(f"{plan}, {n} views: AX=ZB", []).append(
                    workspace_error_mm(cell, st.stereo, st.axzb.T_base_stereo)
                )
                for k in args.placements:
                    places = floor_board_placements(cell, k) if k > 1 else []
                    r = run_registration_sim(cell, cell.truth.T_flange_cam, st.stereo, args.poses,
                                             np.random.default_rng(seed + 7), board_placements=places,
                                             options=DIAGNOSE)  # fmt: skip
                    rows.setdefault(f"{plan}, {n} views, {k} placement(s)", []).append((r.error_mm, r.error_deg))
                    pipe.setdefault(f"{plan}, {n} views, {k} placement(s)", []).append(
                        workspace_error_mm(cell, st.stereo, r.result.T_base_stereo)
                    )
            print(f"seed {seed}: {plan} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    _table("registration error vs truth, mm/deg (hand-eye and wrist intrinsics at the truth; 6 robot poses)",
           args.seeds, rows, pipe)  # fmt: skip
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
