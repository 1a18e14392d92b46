#!/usr/bin/env python
"""Next-best views against random views: how many poses until T_flange_cam is within the target of the truth.

Simulated eye-in-hand geometry (calib.synthetic's board, camera and hand-eye truth; no arm model, so every
candidate counts as reachable): --candidates camera poses around the board (calib.capture.plan_view_poses, tilts
to 40 deg, rolls to 60 deg, 0.3-0.6 m), each measured when taken with corner noise --px and robot noise
--robot-mm / --robot-deg. Both strategies start from the same --start random views. "next-best" adds the view
calib.next_view.propose_next_view picks, "random" adds random views. Each is stopped two ways: "predicted"
when calib.next_view says the targets are met (bounds at --confidence, default 95 %, at least 8 views),
"oracle" at the first pose count whose TRUE error is within --target-mm / --target-deg (what no real session can
know: it measures the ordering alone). The table gives, per seed, the poses used and the true error at the stop.
Capped at --max-poses.

--plan N [N ...]: whole capture plans of N views chosen before the session instead, each measured and calibrated
("refined-poses" on the corners) and compared with the truth over --seeds sessions: "spiral" is
calib.capture.plan_view_poses' own set of N views (what calib.synthetic uses; tilts to --max-tilt-deg, rolls to
--max-roll-deg), "random" N of the --candidates views, "chosen" the N that calib.next_view.choose_views picks from
them (planned for the noise simulated). The table gives the median and 90th percentile of the true error and the
share of sessions within the target.

  python scripts/bench_next_view.py                    # 10 seeds, robot 0.5 mm / 0.01 deg, 0.2 px
  python scripts/bench_next_view.py --robot-mm 1.0 --seeds 5
  python scripts/bench_next_view.py --plan 15 20 25 30 --seeds 20 --robot-mm 1.0 --robot-deg 0.02 --max-roll-deg 180

--cell: the same on the simulated lab cell's own reachable views (calib.sim_cell.sim_handeye_targets: its planner,
IK, limits and joint-step cap, tilts to 60 deg and rolls to 90 deg), measured synthetically (the cell's true
mounting and camera, --px, --robot-mm / --robot-deg): next-best and random views (each move under
--max-joint-step-deg), the cell's chosen plan in its order of visit and the spiral plan it replaced (tilts to 35
deg, rolls to 40 deg); stopped by prediction at --confidence and at 50 %, and by the truth.
--cell-plan N [N ...]: the first N views of the cell's plans (spiral, wide in the spiral's order, chosen),
calibrated with --method. --rendered N: the cell's capture as it runs (rendered, detected), before and after,
solved as recorded and with the noise added to the recorded session.

--cell also takes random views of the lab cone (calib.capture's default real-arm views: tilts to 35 deg, rolls to
40 deg); --cell-candidates TILT/ROLL/DIRECTIONS replaces the cell plan's candidate views.
--rendered N [N ...] --rendered-plans (spiral, chosen, TILT/ROLL/DIRECTIONS) --draws K: K noise draws per recorded
session. --bound N: is the refinement at the Cramer-Rao bound? N views of the cell's plan measured --sessions times
with fresh noise (the refinement's own noise model: translation per axis, rotation at the flange), the measured
mean squared error against the inverse Fisher information (calib.handeye.view_information) at the true noise.
--cell-bound N [N ...] --variants TILT/ROLL/DIRECTIONS ...: that bound for the cell's plans, and the share within
the target it predicts (no sessions). --joint-noise-deg S: the robot's report off in joint space instead (the FK of
joints with S deg of noise each); a method name ending "+joints" (--bound-methods, --grow-method) is given the
reported joints and the arm model (the joint model of the robot's noise, calib.handeye.calibrate_hand_eye joints=);
with --cell its next-best prediction then prices each view at its joints (calib.handeye.predict_covariance joints=),
--cartesian-prediction with the Cartesian noise instead (the old prediction); --strategies: only these of --cell.
--floor K [K ...]: the Cramer-Rao floor of the best K views the arm reaches, under the Cartesian noise and the joint
noise of --floor-joint-deg, and how many views the bound itself needs for the target. --plan-curve N [N ...]: the cell's
plan ranked from one pool of --floor-pool wide views under each planning model (Cartesian, each --floor-joint-deg),
the bound of its first N views under each true noise, and the floor of N views at any spread (P(chi2_3 <= N t^2 /
s^2) for a target t and s per axis of robot translation noise). --rendered also gives each session's coverage, the
bound of its own views and, with --misses, every draw that missed; --keep DIR records the sessions once.

  python scripts/bench_next_view.py --cell --seeds 20 --max-poses 20 --robot-mm 1.0 --robot-deg 0.02
  python scripts/bench_next_view.py --cell-plan 20 --seeds 12 --robot-mm 1.0 --robot-deg 0.02
  python scripts/bench_next_view.py --rendered 20 30 40 --rendered-plans chosen --draws 20 --seeds 6 --robot-mm 1.0 \
      --robot-deg 0.02
  python scripts/bench_next_view.py --rendered 80 --rendered-plans chosen --draws 10 --seeds 20 --robot-mm 1.0 \
      --robot-deg 0.02 --misses --keep /tmp/sessions
  python scripts/bench_next_view.py --plan-curve 10 15 20 30 40 50 60 70 80 --floor-pool 100 --floor-joint-deg 0.1 \
      --seeds 10 --robot-mm 1.0 --robot-deg 0.02
  python scripts/bench_next_view.py --bound 20 --seeds 4 --sessions 100 --robot-mm 1.0 --robot-deg 0.02
  python scripts/bench_next_view.py --bound 20 --seeds 4 --sessions 100 --joint-noise-deg 0.057 \
      --bound-methods refined-poses refined refined-poses+joints refined+joints
  python scripts/bench_next_view.py --floor 6 8 10 12 14 16 18 20 --seeds 6 --robot-mm 1.0 --robot-deg 0.02
  python scripts/bench_next_view.py --cell --seeds 10 --max-poses 20 --joint-noise-deg 0.1 \
      --grow-method refined-poses+joints --strategies next-best [--cartesian-prediction]
  python scripts/bench_next_view.py --cell-bound 20 30 --seeds 6 --robot-mm 1.0 --robot-deg 0.02 --variants 60/90/4 \
      60/180/4 70/90/5 70/180/6
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2
from tqdm import tqdm

from calib.board import board_pose
from calib.capture import plan_view_poses, predicted_in_image
from calib.handeye import (
    Covariance,
    calibrate_hand_eye,
    covariance_of_X,
    joint_view_covariances,
    view_information,
)
from calib.next_view import NextViewOptions, choose_views, propose_next_view
from calib.session import Session, handeye_inputs_from_session
from calib.sim_cell import (
    HANDEYE_VIEW_PLAN,
    NOMINAL_CAMERA,
    SPIRAL_VIEW_PLAN,
    run_handeye_sim,
    sim_handeye_targets,
)
from calib.synthetic import DEFAULT_BOARD, SYNTHETIC_T_FLANGE_CAM, default_intrinsics, project_board
from robots.frames import inv_T, make_T, pose_error
from robots.sim.cell import NOMINAL_T_FLANGE_CAM, make_lab_cell


class SimulatedCell:
    """Views of the synthetic board, measured as they are taken (noisy corners, PnP, noisy robot report)."""

    def __init__(
        self,
        rng: np.random.Generator,
        n_candidates: int,
        px: float,
        robot_m: float,
        robot_rad: float,
        max_tilt_deg: float = 40.0,
        max_roll_deg: float = 60.0,
    ):
        self.rng, self.px, self.robot_m, self.robot_rad = rng, px, robot_m, robot_rad
        self.X = SYNTHETIC_T_FLANGE_CAM
        self.Y = make_T(np.diag([1.0, -1.0, -1.0]), [0.45, 0.1, 0.02])
        self.intr = default_intrinsics()
        self.P = DEFAULT_BOARD.object_points()
        T_base_cam = plan_view_poses(
            self.Y, self.P.mean(axis=0), n_candidates, rng, distance_m=(0.3, 0.6), max_tilt_deg=max_tilt_deg,
            max_roll_deg=max_roll_deg,
        )  # fmt: skip
        T_bf = T_base_cam @ inv_T(self.X)
        ok = [predicted_in_image(self.intr, inv_T(T) @ self.Y, self.P, 20.0) for T in T_base_cam]
        self.candidates = T_bf[np.flatnonzero(ok)]  # the flange poses whose view holds the whole board

    def measure(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Take candidate k: (reported T_base_flange, T_cam_board by PnP, corners)."""
        T_true = self.candidates[k]
        uv, _ = project_board(self.intr, inv_T(T_true @ self.X) @ self.Y, self.P)
        corners = uv + self.rng.normal(0.0, self.px, uv.shape)
        T_rep = T_true.copy()
        T_rep[:3, :3] = T_true[:3, :3] @ Rotation.from_rotvec(self.rng.normal(0.0, self.robot_rad, 3)).as_matrix()
        T_rep[:3, 3] += self.rng.normal(0.0, self.robot_m, 3)
        return T_rep, board_pose(self.intr, corners, self.P), corners


class LabCellViews:
    """The views the simulated lab cell's arm can reach (``calib.sim_cell.sim_handeye_targets``: its planner, IK and
    limits, the nominal mounting), measured synthetically as they are taken: the true flange pose of each joint
    target, corners projected through the cell's true mounting and camera with --px noise (PnP), the robot's report
    off by --robot-mm / --robot-deg. ``candidates`` (M, 4, 4) flange poses, ``q`` (M, 6) rad, in the plan's order
    of visit (``plan``'s ranking under the joint-step cap); views whose board leaves the true picture are dropped."""

    def __init__(self, seed: int, n: int, plan, args, rng: np.random.Generator):
        self.rng, self.px = rng, args.px
        self.robot_m, self.robot_rad = args.robot_mm / 1000.0, np.radians(args.robot_deg)
        cell = make_lab_cell(seed=seed)
        self.X, self.Y = cell.truth.T_flange_cam, cell.board.T_base_board
        self.intr = cell.eye_in_hand.intrinsics
        self.P = cell.board.board.object_points()
        targets = sim_handeye_targets(cell, n, np.random.default_rng([seed, 7]), plan=plan)
        q = np.array([q for _, q in targets if q is not None])
        T_bf = np.array([cell.arm.model.fk(qi, "flange") for qi in q])
        seen = [predicted_in_image(self.intr, inv_T(T @ self.X) @ self.Y, self.P, 2.0) for T in T_bf]
        self.q, self.candidates = q[seen], T_bf[seen]
        self.q0 = cell.arm.joint_positions()
        self.model = cell.arm.model
        self.joint_rad = np.radians(getattr(args, "joint_noise_deg", 0.0))

    def measure(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Take candidate k as SimulatedCell does, or, with --joint-noise-deg, the robot's report off in joint space:
        the flange at FK of the joints plus that noise (the sim arm's tracking noise, at a real arm's size). Also the
        joints reported (6,) rad: the noisy ones, or the true ones under the Cartesian noise."""
        if not self.joint_rad:
            return (*SimulatedCell.measure(self, k), self.q[k])
        T_true = self.candidates[k]
        uv, _ = project_board(self.intr, inv_T(T_true @ self.X) @ self.Y, self.P)
        corners = uv + self.rng.normal(0.0, self.px, uv.shape)
        q_rep = self.q[k] + self.rng.normal(0.0, self.joint_rad, 6)
        return self.model.fk(q_rep, "flange"), board_pose(self.intr, corners, self.P), corners, q_rep

    def robot_covariance(self, k: int) -> np.ndarray:
        """(6, 6) covariance of view k's reported-flange error as a right perturbation (rotation vector rad,
        translation m, flange frame): isotropic (--robot-mm, --robot-deg) or, with --joint-noise-deg, ``s^2 J J^T``
        of the body Jacobian J (central differences of FK)."""
        if not self.joint_rad:
            return np.diag([self.robot_rad**2] * 3 + [self.robot_m**2] * 3)
        T0, J = self.candidates[k], np.empty((6, 6))
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = 1e-6
            xi = []
            for T in (self.model.fk(self.q[k] + dq, "flange"), self.model.fk(self.q[k] - dq, "flange")):
                R = T0[:3, :3].T @ T[:3, :3]
                xi.append(np.concatenate([Rotation.from_matrix(R).as_rotvec(), T0[:3, :3].T @ (T[:3, 3] - T0[:3, 3])]))
            J[:, j] = (xi[0] - xi[1]) / 2e-6
        return self.joint_rad**2 * J @ J.T


def solve(cell, taken: list, data: dict, method: str = "refined-poses"):
    """``method`` on views ``taken``; a name ending "+joints" gives the method the joints reported and the cell's arm
    model (the joint model of the robot's noise; LabCellViews only)."""
    A = np.array([data[k][0] for k in taken])
    B = np.array([data[k][1] for k in taken])
    joints = method.endswith(JOINTS)
    r = calibrate_hand_eye(
        A, B, method.removesuffix(JOINTS), corners=[data[k][2] for k in taken], object_points=cell.P,
        intrinsics=cell.intr, motion=None, joints=np.array([data[k][3] for k in taken]) if joints else None,
        arm=cell.model if joints else None,
    )  # fmt: skip
    return r, A, B


JOINTS = "+joints"  # a method name's suffix: solve with the reported joints and the arm model


def _stop(seq: list[tuple], args, oracle: bool) -> tuple[int, float, float, bool]:
    """The first pose count that is done (by the oracle: true error within the targets; else predicted), its true
    errors and True; the last pose count and False when none is."""
    for n, em, ed, done in seq:
        if (em <= args.target_mm and ed <= args.target_deg) if oracle else done:
            return n, em, ed, True
    return (*seq[-1][:3], False)


def _cell(rng: np.random.Generator, n_candidates: int, args) -> SimulatedCell:
    return SimulatedCell(
        rng, n_candidates, args.px, args.robot_mm / 1000.0, np.radians(args.robot_deg), args.max_tilt_deg,
        args.max_roll_deg,
    )  # fmt: skip


def run_plans(n: int, seed: int, args) -> dict[str, tuple[float, float]]:
    """True error (mm, deg) of each whole plan of ``n`` views on one simulated session."""
    out = {}
    rng = np.random.default_rng([seed, n])
    spiral = _cell(rng, n, args)  # plan_view_poses' own n views (those that hold the whole board)
    cell = _cell(rng, args.candidates, args)
    plans = {
        "spiral": (spiral, list(range(len(spiral.candidates)))),
        "random": (cell, [int(k) for k in rng.permutation(len(cell.candidates))[:n]]),
        "chosen": (cell, [int(k) for k in choose_views(
            cell.candidates, n, cell.X, cell.Y, cell.P, cell.intr, robot_sigma_m=args.robot_mm / 1000.0,
            robot_sigma_rad=np.radians(args.robot_deg), pixel_sigma_px=args.px,
        )]),
    }  # fmt: skip
    for name, (c, taken) in plans.items():
        data = {k: c.measure(k) for k in taken}
        r, _, _ = solve(c, taken, data)
        e = pose_error(r.T_flange_cam, c.X)
        out[name] = (1000.0 * e[0], float(np.degrees(e[1])))
    return out


def plan_table(args) -> int:
    print(
        f"whole plans: corners {args.px} px, robot {args.robot_mm} mm / {args.robot_deg} deg, views tilted to "
        f"{args.max_tilt_deg} deg and rolled to {args.max_roll_deg} deg, {args.candidates} candidates, "
        f"{args.seeds} sessions per cell; target {args.target_mm} mm / {args.target_deg} deg\n"
    )
    print("| views | plan | err mm: median | p90 | err deg: median | p90 | within target |")
    print("|---|---|---|---|---|---|---|")
    for n in args.plan:
        res = [run_plans(n, s, args) for s in tqdm(range(args.seeds), disable=not sys.stderr.isatty(), desc=f"{n}")]
        for name in ("spiral", "random", "chosen"):
            e = np.array([r[name] for r in res])
            ok = np.mean((e[:, 0] <= args.target_mm) & (e[:, 1] <= args.target_deg))
            print(
                f"| {n} | {name} | {np.median(e[:, 0]):.3f} | {np.percentile(e[:, 0], 90):.3f} | "
                f"{np.median(e[:, 1]):.4f} | {np.percentile(e[:, 1], 90):.4f} | {100 * ok:.0f} % |",
                flush=True,
            )
    return 0


def run_seed(seed: int, args) -> dict[str, tuple[int, float, float]]:
    rng = np.random.default_rng(seed)
    cell = _cell(rng, args.candidates, args)
    order = [int(k) for k in rng.permutation(len(cell.candidates))]
    opts = NextViewOptions(target_mm=args.target_mm, target_deg=args.target_deg, confidence=args.confidence)
    data: dict = {}  # a view is measured once, whichever strategy takes it first

    def next_best(prop, within, rest, taken):
        return within[prop.index] if prop.index >= 0 else None

    def random(prop, within, rest, taken):
        return next(k for k in order if k in rest) if prop.index >= 0 else None

    nbv = [(n, em, ed, p.reached) for n, em, ed, p in _grow(cell, order[: args.start], next_best, data, args, opts)]
    rnd = [(n, em, ed, p.reached) for n, em, ed, p in _grow(cell, order[: args.start], random, data, args, opts)]
    return {
        "next-best, predicted stop": _stop(nbv, args, False),
        "next-best, oracle stop": _stop(nbv, args, True),
        "random, predicted stop": _stop(rnd, args, False),
        "random, oracle stop": _stop(rnd, args, True),
    }


def _cell_views(seed: int, n: int, name: str, args) -> LabCellViews:
    chosen = _plan_variant(args.cell_candidates) if getattr(args, "cell_candidates", None) else HANDEYE_VIEW_PLAN
    if getattr(args, "plan_joint_deg", None) is not None:
        chosen = replace(chosen, plan_joint_deg=args.plan_joint_deg or None)
    plan = {"spiral": SPIRAL_VIEW_PLAN, "wide": replace(chosen, choose=False), "chosen": chosen}
    return LabCellViews(seed, n, plan[name], args, np.random.default_rng([seed, n, 11]))


def cell_plan_table(args) -> int:
    """--cell-plan: the first N views of each cell plan (its order of visit), measured and calibrated (--method)."""
    print(
        f"the lab cell's plans (calib.sim_cell.sim_handeye_targets; measured synthetically): corners {args.px} px, "
        f"robot {args.robot_mm} mm / {args.robot_deg} deg, method {args.method}, {args.seeds} cells (seeds 0-"
        f"{args.seeds - 1}); target {args.target_mm} mm / {args.target_deg} deg\n"
        "spiral: tilts to 35 deg, rolls to 40 deg (the plan before); wide: tilts to "
        f"{HANDEYE_VIEW_PLAN.max_tilt_deg:g} deg, rolls to {HANDEYE_VIEW_PLAN.max_roll_deg:g} deg in the spiral's "
        "order; chosen: those ranked by calib.next_view.choose_views (the cell's plan now)\n"
    )
    print("| views | plan | err mm: median | p90 | err deg: median | p90 | within target | predicted 1 sigma mm |")
    print("|---|---|---|---|---|---|---|---|")
    for n in args.cell_plan:
        res: dict[str, list] = {k: [] for k in ("spiral", "wide", "chosen")}
        for seed in tqdm(range(args.first_seed, args.first_seed + args.seeds), disable=not sys.stderr.isatty()):
            for name in res:
                v = _cell_views(seed, n, name, args)
                taken = list(range(min(n, len(v.candidates))))
                data = {k: v.measure(k) for k in taken}
                r, _, _ = solve(v, taken, data, args.method)
                e = pose_error(r.T_flange_cam, v.X)
                res[name].append((1000.0 * e[0], float(np.degrees(e[1])), r.covariance.trans_mm, len(taken)))
        for name, rows in res.items():
            e = np.array(rows)
            ok = np.mean((e[:, 0] <= args.target_mm) & (e[:, 1] <= args.target_deg))
            short = "" if e[:, 3].min() == n else f" (only {e[:, 3].min():.0f} views in a cell)"
            print(
                f"| {n} | {name}{short} | {np.median(e[:, 0]):.3f} | {np.percentile(e[:, 0], 90):.3f} | "
                f"{np.median(e[:, 1]):.4f} | {np.percentile(e[:, 1], 90):.4f} | {100 * ok:.0f} % | "
                f"{np.median(e[:, 2]):.3f} |",
                flush=True,
            )
    return 0


def _grow(cell, first: list[int], pick, data: dict, args, opts: NextViewOptions, capped: bool = False) -> list[tuple]:
    """Views of ``cell`` (SimulatedCell or LabCellViews) added one at a time from ``first`` up to --max-poses:
    ``pick(proposal, within, rest, taken) -> candidate index, or None to stop``, where ``rest`` are the candidates
    not taken and ``within`` those the proposal ranks: all of ``rest``, or with ``capped`` (LabCellViews) those the
    arm reaches from the last view under the joint-step cap (--max-joint-step-deg). Per pose count: (n, true err mm,
    true err deg, the proposal at that count: its ``reached`` and ``now``)."""
    taken, out = list(first), []
    cap = np.radians(args.max_joint_step_deg)
    while True:
        for k in taken:
            if k not in data:
                data[k] = cell.measure(k)
        r, A, B = solve(cell, taken, data, getattr(args, "grow_method", "refined-poses"))
        e = pose_error(r.T_flange_cam, cell.X)
        rest = [k for k in range(len(cell.candidates)) if k not in taken]
        within = [k for k in rest if np.max(np.abs(cell.q[k] - cell.q[taken[-1]])) <= cap] if capped else rest
        kw = {}
        if getattr(args, "grow_method", "").endswith(JOINTS) and not getattr(args, "cartesian_prediction", False):
            # the joint model's prediction: each view's covariance at its joints (the candidates' are the plan's IK)
            q_taken = np.array([data[k][3] for k in taken])
            kw = {"joints": q_taken, "candidate_joints": cell.q[within], "arm": cell.model}
        prop = propose_next_view(r, A, B, cell.candidates[within], cell.P, cell.intr, opts, **kw)
        out.append((len(taken), 1000.0 * e[0], float(np.degrees(e[1])), prop))
        nxt = pick(prop, within, rest, taken) if rest and len(taken) < args.max_poses else None
        if nxt is None:
            return out
        taken.append(nxt)


def cell_seed(seed: int, args) -> dict[str, tuple[int, float, float]]:
    """--cell: next-best, random (the chosen plan's candidates, and the lab cone's: calib.capture's default real-arm
    views, tilts to 35 deg and rolls to 40 deg) and the two plans' orders on one cell, each stopped by prediction
    and by truth."""
    chosen = _cell_views(seed, args.max_poses, "chosen", args)
    spiral = _cell_views(seed, args.max_poses, "spiral", args)
    rng = np.random.default_rng([seed, 99])
    order = [int(k) for k in rng.permutation(len(chosen.candidates))]
    lab_order = [int(k) for k in rng.permutation(len(spiral.candidates))]
    opts = NextViewOptions(target_mm=args.target_mm, target_deg=args.target_deg, confidence=args.confidence)

    def prefix(prop, within, rest, taken):
        return len(taken)

    def random_of(order):
        def pick(prop, within, rest, taken):
            return next((k for k in order if k in within), next(k for k in order if k in rest))

        return pick

    def next_best(prop, within, rest, taken):
        return within[prop.index] if prop.index >= 0 else random_of(order)(prop, within, rest, taken)

    data: dict = {}  # one measurement per view of the chosen candidate set, whichever strategy takes it first
    lab: dict = {}  # the same of the lab cone's
    start = order[: args.start]
    runs = {
        "next-best": lambda: _grow(chosen, start, next_best, data, args, opts, capped=True),
        "random": lambda: _grow(chosen, start, random_of(order), data, args, opts, capped=True),
        "random (lab cone 35/40)": lambda: _grow(
            spiral, lab_order[: args.start], random_of(lab_order), lab, args, opts, capped=True
        ),
        "chosen plan": lambda: _grow(chosen, list(range(args.start)), prefix, data, args, opts, capped=True),
        "spiral plan": lambda: _grow(spiral, list(range(args.start)), prefix, lab, args, opts, capped=True),
    }
    seqs = {k: f() for k, f in runs.items() if not args.strategies or k in args.strategies}
    out = {}
    for name, seq in seqs.items():
        for c in (args.confidence, 0.5):
            done = [(n, em, ed, _reached(p.now, n, args, c)) for n, em, ed, p in seq]
            out[f"{name}, predicted stop ({100 * c:g} %)"] = _stop(done, args, False)
        out[f"{name}, oracle stop"] = _stop(seq, args, True)
    return out


def _reached(now, n: int, args, confidence: float) -> bool:
    """Whether the prediction ``now`` meets the targets at ``confidence`` with enough views (the stop rule)."""
    mm, deg = now.bounds(confidence)
    return mm <= args.target_mm and deg <= args.target_deg and n >= NextViewOptions().min_poses


def cell_table(args) -> int:
    robot = f"{args.robot_mm} mm / {args.robot_deg} deg"
    if args.joint_noise_deg:
        robot = f"{args.joint_noise_deg} deg per joint"
    print(
        f"sequential views on the lab cell: corners {args.px} px, robot {robot}, method {args.grow_method}, "
        f"target {args.target_mm} mm / {args.target_deg} deg (predicted stop: the {100 * args.confidence:g} % bounds, "
        f"at least {NextViewOptions().min_poses} views), {args.start} views to start, cap {args.max_poses}, moves "
        f"under {args.max_joint_step_deg:g} deg per joint for next-best and random; the chosen plan's candidates "
        f"{args.cell_candidates or 'of the cell plan'} (TILT/ROLL/DIRECTIONS), the lab cone's 35/40\n"
    )
    rows = []
    for seed in tqdm(range(args.first_seed, args.first_seed + args.seeds), disable=not sys.stderr.isatty()):
        rows.append(cell_seed(seed, args))
        print(f"seed {seed}: " + json.dumps({k: [int(v[0]), round(v[1], 4), round(v[2], 5), bool(v[3])]
                                             for k, v in rows[-1].items()}), flush=True)  # fmt: skip
    print("\n| strategy | stop | poses: median | max | never stopped | true error mm: median | within target |")
    print("|---|---|---|---|---|---|---|")
    for name in rows[0]:
        a = np.array([r[name] for r in rows])
        ok = np.mean((a[:, 1] <= args.target_mm) & (a[:, 2] <= args.target_deg))
        strategy, stop = name.split(", ")
        capped = 100 * np.mean(a[:, 3] == 0)
        print(f"| {strategy} | {stop} | {np.median(a[:, 0]):.0f} | {a[:, 0].max():.0f} | {capped:.0f} % | "
              f"{np.median(a[:, 1]):.3f} | {100 * ok:.0f} % |")  # fmt: skip
    return 0


def _recorded_session(name: str, plan, n: int, seed: int, args) -> tuple[dict, np.ndarray, float, int]:
    """The cell's rendered hand-eye session of ``n`` views under ``plan`` (calib.sim_cell.run_handeye_sim), kept
    under --keep (and read back from there when present): its solver inputs, its joints (N, 6) rad, the capture's
    CPU s (NaN when read back) and how many views were planned."""
    keep = Path(args.keep) / f"{name.replace('/', '-')}-{n}-{seed}" if args.keep else None
    if keep is not None and (keep / "session").is_dir():
        cpu = float("nan")
    else:
        t0 = time.process_time()
        with tempfile.TemporaryDirectory() as d:
            out = keep if keep is not None else Path(d)
            run_handeye_sim(make_lab_cell(seed=seed), n, rng=np.random.default_rng(seed), out_dir=out, plan=plan)
            cpu = time.process_time() - t0
            if keep is None:
                return (*_read_session(out / "session"), cpu)
    return (*_read_session(keep / "session"), cpu)


def _read_session(d: Path) -> tuple[dict, np.ndarray, int]:
    session = Session.open(d, "handeye")
    q = np.array([s["q"] for s in session.samples if s.get("detected")], dtype=np.float64)
    return handeye_inputs_from_session(session), q, len(session.samples)


def _camera_spread(A: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(3,) the views' rotation spread along the camera's x, y, z axes: the diagonal, in the camera frame, of
    ``I - R_mean^T R_mean`` (``R_mean`` the mean of the flange rotations ``R_A``). ``t_X`` along an axis is seen only
    through it: under ``s`` per axis of base-frame robot noise its variance is at least ``s^2 / (N spread)``
    (``t_Y = t_A + R_A t_X + ...``, ``t_Y`` unknown), and at least ``s^2 / N`` for any spread."""
    Rm = A[:, :3, :3].mean(axis=0)
    M = X[:3, :3].T @ (np.eye(3) - Rm.T @ Rm) @ X[:3, :3]
    return np.diag(M)


def _floor_within(n: int, args) -> float:
    """P(|t error| <= --target-mm) at the floor of n views: ``t_X``'s covariance is at least ``s^2 / n I`` under
    --robot-mm ``s`` per axis of robot translation noise (each view's noise reaches ``t_X`` through an orthogonal
    ``R_A``, even with the board pose known and the views' rotations spread over all of SO(3)), so no unbiased
    estimator beats a chi-square of 3 degrees of freedom scaled by it (Anderson's inequality)."""
    return float(chi2.cdf(n * (args.target_mm / args.robot_mm) ** 2, 3))


def rendered_table(args) -> int:
    """--rendered N [N ...]: the cell's hand-eye capture as it runs (calib.sim_cell.run_handeye_sim: the arm moved, the
    board rendered and detected, the cell's 0.1 mm robot) for each --rendered-plans plan; each session then solved
    again with --robot-mm / --robot-deg added to the recorded flange poses (or, with --joint-noise-deg, the flange at
    FK of the recorded joints plus that noise) and --px to the detected corners, --draws times (draw 0 as before:
    ``default_rng([seed, 5])``), by --rendered-method. Besides the error: the 95 % interval's coverage per axis, the
    Cramer-Rao bound of each session's own views at the noise added (P(within target) of its Gaussian), the floor
    of N views (:func:`_floor_within`) and, with --misses, every draw that missed the target and why."""
    noise = (f"{args.joint_noise_deg} deg per joint" if args.joint_noise_deg
             else f"{args.robot_mm} mm / {args.robot_deg} deg")  # fmt: skip
    print(
        f"the lab cell's rendered hand-eye capture, cells {args.first_seed}-{args.first_seed + args.seeds - 1}: error "
        f"of {args.rendered_method!r} as recorded (rendered corners, 0.1 mm robot), and with {args.px} px and {noise} "
        f"added ({args.draws} draws per session; median / p90 / max over the cells of draw 0, within target: over "
        "every draw); CRB: P(within target) of the Cramer-Rao bound of each session's views at the noise added "
        "(median / min over cells); floor: of N views at any spread\n"
    )
    print(
        "| plan | views | as recorded: mm median / max | deg median / max | noise added: mm median / p90 / max | "
        "deg median / p90 | cells within target (draw 0) | within target (all draws) | 95 % coverage per axis | "
        "CRB P(within) median / min | floor P(within) | CPU s per capture |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    named = {"spiral": SPIRAL_VIEW_PLAN, "chosen": HANDEYE_VIEW_PLAN}
    misses = []
    joint_rad = np.radians(args.joint_noise_deg)
    g = np.random.default_rng(0)
    for name in args.rendered_plans:
        plan = named[name] if name in named else _plan_variant(name)
        for n in args.rendered:
            rows, within, inside, crb_p = [], [], [], []
            for seed in tqdm(range(args.first_seed, args.first_seed + args.seeds), disable=not sys.stderr.isatty(),
                             desc=f"{name} {n}"):  # fmt: skip
                data, q, planned, cpu = _recorded_session(name, plan, n, seed, args)
                cell = make_lab_cell(seed=seed)
                truth, Y, model = cell.truth.T_flange_cam, cell.board.T_base_board, cell.arm.model
                A0 = np.array(data["T_base_flange"])
                intr, P = data["intrinsics"], data["object_points"]
                robot_cov = joint_view_covariances(A0, q, model, joint_rad, 0.0, 1.0) if joint_rad else None
                info = view_information(
                    truth, Y, A0, cell.board.board.object_points(), intr, args.robot_mm / 1000.0,
                    np.radians(args.robot_deg), args.px, 1.0, robot_cov=robot_cov,
                ).sum(axis=0)  # fmt: skip
                crb = covariance_of_X(truth, np.linalg.inv(info)[:6, :6], 1.0)
                crb_p.append(_gaussian_within(crb, args, g)[2])
                spread = _camera_spread(A0, truth)
                first = None
                for draw in range(args.draws):
                    rng = np.random.default_rng([seed, 5] if draw == 0 else [seed, 5, draw])
                    A = A0.copy()
                    if joint_rad:
                        A = np.array([model.fk(qi, "flange") for qi in q + rng.normal(0.0, joint_rad, q.shape)])
                    else:
                        dR = Rotation.from_rotvec(rng.normal(0.0, np.radians(args.robot_deg), (len(A), 3)))
                        A[:, :3, :3] = A[:, :3, :3] @ dR.as_matrix()
                        A[:, :3, 3] += rng.normal(0.0, args.robot_mm / 1000.0, (len(A), 3))
                    uv = [c + rng.normal(0.0, args.px, c.shape) for c in data["corners"]]
                    B = np.array([board_pose(intr, c, p) for c, p in zip(uv, P, strict=True)])
                    joints = args.rendered_method.endswith(JOINTS)
                    r = calibrate_hand_eye(A, B, args.rendered_method.removesuffix(JOINTS), corners=uv, object_points=P,
                                           intrinsics=intr, joints=q if joints else None,
                                           arm=model if joints else None)  # fmt: skip
                    e = r.covariance.error_of(r.T_flange_cam, truth)
                    sig = np.sqrt(np.diag(r.covariance.cov))
                    inside.append(np.abs(e) <= 1.96 * sig)
                    e_mm, e_deg = 1000.0 * float(np.linalg.norm(e[3:])), float(np.degrees(np.linalg.norm(e[:3])))
                    ok = e_mm <= args.target_mm and e_deg <= args.target_deg
                    within.append(ok)
                    if first is None:
                        first = e_mm, e_deg
                    if not ok:
                        Rc = truth[:3, :3].T  # the flange frame's errors in the camera's axes
                        sc = np.sqrt(np.diag(Rc @ r.covariance.cov[3:, 3:] @ Rc.T))
                        misses.append((name, n, seed, draw, len(A), planned, e_mm, e_deg, Rc @ e[3:] * 1000.0,
                                       sc * 1000.0, spread, crb_p[-1], r.covariance.bounds(0.95)))  # fmt: skip
                e_rec = pose_error(
                    calibrate_hand_eye(A0, np.array(data["T_cam_board"]), "refined", corners=data["corners"],
                                       object_points=P, intrinsics=intr).T_flange_cam, truth,
                )  # fmt: skip
                rows.append((1000.0 * e_rec[0], float(np.degrees(e_rec[1])), *first, cpu))
            a = np.array(rows)
            ok = int(np.sum((a[:, 2] <= args.target_mm) & (a[:, 3] <= args.target_deg)))
            print(
                f"| {name} | {n} | {_finite_median(a[:, 0]):.3f} / {np.nanmax(a[:, 0]):.3f} | "
                f"{_finite_median(a[:, 1]):.4f} / {np.nanmax(a[:, 1]):.4f} | {np.median(a[:, 2]):.3f} / "
                f"{np.percentile(a[:, 2], 90):.3f} / {a[:, 2].max():.3f} | {np.median(a[:, 3]):.4f} / "
                f"{np.percentile(a[:, 3], 90):.4f} | {ok} of {len(a)} | {100 * np.mean(within):.1f} % | "
                f"{100 * np.mean(inside):.1f} % | {100 * np.median(crb_p):.1f} / {100 * np.min(crb_p):.1f} % | "
                f"{100 * _floor_within(n, args):.1f} % | {_finite_median(a[:, 4]):.1f} |",
                flush=True,
            )
    if args.misses and misses:
        print("\nthe draws that missed (camera axes: x right, y down, z the optical axis):\n")
        print(
            "| plan | views (of planned) | cell | draw | err mm | err deg | t err along camera x, y, z mm | its "
            "predicted 1 sigma mm | spread along x, y, z | CRB P(within) | predicted 95 % bound mm / deg |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for name, _, seed, draw, k, planned, e_mm, e_deg, ec, sc, sp, p, bd in misses:
            print(f"| {name} | {k} ({planned}) | {seed} | {draw} | {e_mm:.3f} | {e_deg:.4f} | "
                  f"{', '.join(f'{x:+.3f}' for x in ec)} | {', '.join(f'{x:.3f}' for x in sc)} | "
                  f"{', '.join(f'{x:.2f}' for x in sp)} | {100 * p:.1f} % | {bd[0]:.3f} / {bd[1]:.4f} |")  # fmt: skip
    return 0


def _exp6(p: np.ndarray) -> np.ndarray:
    return make_T(Rotation.from_rotvec(p[:3]).as_matrix(), p[3:])


def corner_information(v: LabCellViews, taken: list[int]) -> np.ndarray:
    """(12, 12) Fisher information about the right perturbations of (T_flange_cam, T_base_board) (rotation vector
    rad, translation m) of the corners of views ``taken``, each view's pixels with --px white noise and its robot
    error with ``v.robot_covariance`` (central differences of the projected corners; the corner-level model, which
    calib.handeye.view_information reduces to the board poses)."""
    h, info = 1e-6, np.zeros((12, 12))
    for k in taken:
        A = v.candidates[k]

        def px(p: np.ndarray, A=A) -> np.ndarray:  # p: X (6), Y (6), robot (6) perturbations
            T_cam_board = inv_T(A @ _exp6(p[12:]) @ v.X @ _exp6(p[:6])) @ v.Y @ _exp6(p[6:12])
            return project_board(v.intr, T_cam_board, v.P)[0].ravel()

        J = np.column_stack([(px(h * e) - px(-h * e)) / (2 * h) for e in np.eye(18)])
        S = v.px**2 * np.eye(len(J)) + J[:, 12:] @ v.robot_covariance(k) @ J[:, 12:].T
        info += J[:, :12].T @ np.linalg.solve(S, J[:, :12])
    return info


def bound_table(args) -> int:
    """--bound N: the refinement's error over --sessions fresh noise draws of the same N views (the first N of the
    cell's chosen plan, measured as LabCellViews does: the refinement's own noise model) against the Cramer-Rao
    bound of that noise, per cell and pooled."""
    n = args.bound
    noise = (
        f"{args.robot_mm} mm per axis (base frame) / {args.robot_deg} deg per axis (flange frame)"
        if not args.joint_noise_deg
        else f"{args.joint_noise_deg} deg per joint (the report is FK of the noisy joints; bound: the corners' "
        "information under that noise, corner_information)"
    )
    print(
        f"Cramer-Rao bound vs the refinement: the first {n} views of the cell's plan, {args.sessions} noise draws "
        f"per cell (seeds {args.first_seed}-{args.first_seed + args.seeds - 1}); corners {args.px} px, robot "
        f"{noise}\nbound: the inverse of the views' Fisher information at the true noise, mounting and board "
        f"({'corner_information' if args.joint_noise_deg else 'calib.handeye.view_information'}); efficiency = "
        "bound's mean squared error / the estimator's (1: at the bound)\n"
    )
    print("| cell | method | RMS err mm: measured | bound | per axis x, y, z: measured / bound | RMS err deg: "
          "measured | bound | predicted RMS mm (median) | robot mm estimated (median) | joint model chosen | "
          "joint deg estimated (median) | 95 % coverage per axis |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    pooled: dict[str, list] = {}
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        v = _cell_views(seed, n, "chosen", args)
        taken = list(range(min(n, len(v.candidates))))
        if v.joint_rad:  # the bound of the joint-space noise, which the refinement does not model
            crb = covariance_of_X(v.X, np.linalg.inv(corner_information(v, taken))[:6, :6], 1.0)
        else:
            info = view_information(v.X, v.Y, v.candidates[taken], v.P, v.intr, v.robot_m, v.robot_rad, v.px, 1.0)
            crb = covariance_of_X(v.X, np.linalg.inv(info.sum(axis=0))[:6, :6], 1.0)
        errs: dict[str, list] = {m: [] for m in args.bound_methods}
        for _ in tqdm(range(args.sessions), disable=not sys.stderr.isatty(), desc=f"cell {seed}"):
            data = {k: v.measure(k) for k in taken}
            for m in args.bound_methods:
                r, _, _ = solve(v, taken, data, m)
                e = crb.error_of(r.T_flange_cam, v.X)
                inside = np.abs(e) <= 1.96 * np.sqrt(np.diag(r.covariance.cov))
                errs[m].append(
                    (e, r.covariance.trans_mm, r.noise.robot_trans_mm, r.noise.robot_model == "joint",
                     r.noise.robot_joint_deg, inside)
                )  # fmt: skip
        for m, rows in errs.items():
            e = np.array([row[0] for row in rows])
            ms = np.mean(e**2, axis=0)  # per axis: rot rad^2 (3), trans m^2 (3)
            d = np.diag(crb.cov)
            inside = np.array([row[5] for row in rows])
            pooled.setdefault(m, []).append((ms, d, inside))
            axes = ", ".join(f"{1000 * np.sqrt(ms[3 + a]):.3f} / {1000 * np.sqrt(d[3 + a]):.3f}" for a in range(3))
            print(
                f"| {seed} | {m} | {1000 * np.sqrt(ms[3:].sum()):.3f} | {crb.trans_mm:.3f} | {axes} | "
                f"{np.degrees(np.sqrt(ms[:3].sum())):.4f} | {crb.rot_deg:.4f} | "
                f"{np.median([row[1] for row in rows]):.3f} | {np.median([row[2] for row in rows]):.3f} | "
                f"{100 * np.mean([row[3] for row in rows]):.0f} % | {_finite_median([row[4] for row in rows]):.4f} | "
                f"{100 * np.mean(inside):.1f} % |",
                flush=True,
            )
    print()
    for m, rows in pooled.items():
        ms = np.sum([r[0] for r in rows], axis=0)
        d = np.sum([r[1] for r in rows], axis=0)
        print(f"{m}: efficiency (bound / measured mean squared error) translation {d[3:].sum() / ms[3:].sum():.2f} "
              f"(x {d[3] / ms[3]:.2f}, y {d[4] / ms[4]:.2f}, z {d[5] / ms[5]:.2f}), rotation "
              f"{d[:3].sum() / ms[:3].sum():.2f}; 95 % coverage per axis "
              f"{100 * np.mean(np.concatenate([r[2] for r in rows])):.1f} % (target 90-98 %)")  # fmt: skip
    return 0


def _finite_median(x) -> float:
    """The median of the finite values of ``x``; NaN when none is."""
    x = np.asarray(x, dtype=np.float64)
    return float(np.median(x[np.isfinite(x)])) if np.isfinite(x).any() else float("nan")


def _plan_variant(text: str):
    """``TILT/ROLL[/DIRECTIONS]`` (deg, deg, view directions per view wanted) -> a chosen HandEyeViewPlan."""
    f = [float(x) for x in text.split("/")]
    d = int(f[2]) if len(f) > 2 else HANDEYE_VIEW_PLAN.directions
    return replace(HANDEYE_VIEW_PLAN, max_tilt_deg=f[0], max_roll_deg=f[1], directions=d)


def _gaussian_within(cov, args, rng: np.random.Generator) -> tuple[float, float, float]:
    """Median and 90th percentile (mm) of the translation error norm of a zero-mean Gaussian ``cov`` (Covariance)
    and the probability that both norms are within --target-mm / --target-deg (20 000 draws)."""
    e = rng.multivariate_normal(np.zeros(6), cov.cov, 20_000)
    et, er = 1000.0 * np.linalg.norm(e[:, 3:], axis=1), np.degrees(np.linalg.norm(e[:, :3], axis=1))
    return (
        float(np.median(et)),
        float(np.percentile(et, 90)),
        float(np.mean((et <= args.target_mm) & (er <= args.target_deg))),
    )


def _floor_score(info: np.ndarray, args) -> tuple[float, Covariance]:
    """The greedy floor's score of a (12, 12) information (larger of the 95 % bounds over their targets) and the
    covariance of T_flange_cam it leaves (a ridge of 1e-9 of its largest diagonal entry keeps one or two views'
    singular information invertible; the bounds are rotation-invariant, so the covariance stays in the
    perturbations' frame)."""
    ridge = 1e-9 * max(float(np.max(np.diag(info))), 1.0)
    cov = covariance_of_X(np.eye(4), np.linalg.inv(info + ridge * np.eye(12))[:6, :6], 1.0)
    mm, deg = cov.bounds(0.95)
    return max(mm / args.target_mm, deg / args.target_deg), cov


def plan_curve_table(args) -> int:
    """--plan-curve N [N ...]: the cell's plan chosen from a pool of --floor-pool wide views (the wide plan's
    reachable ones, IK and limits) by calib.next_view.choose_views under each planning model (the Cartesian noise
    --robot-mm / --robot-deg, the joint noise of each --floor-joint-deg), its first N views' Cramer-Rao bound under
    each true noise (the same models) and P(within target) of that Gaussian: median and min over cells, then the
    smallest N of --plan-curve whose median P reaches 50 % and 90 %, and the floor of N views at any spread."""
    models = [("cartesian", 0.0)] + [(f"joint {j:g} deg", j) for j in args.floor_joint_deg]
    ns = sorted(args.plan_curve)
    print(
        f"the cell's plan from a pool of {args.floor_pool} wide {HANDEYE_VIEW_PLAN.max_tilt_deg:g}/"
        f"{HANDEYE_VIEW_PLAN.max_roll_deg:g} views ({args.floor_pool * HANDEYE_VIEW_PLAN.directions} directions), "
        f"cells {args.first_seed}-{args.first_seed + args.seeds - 1}, ranked by choose_views under each planning "
        f"model (nominal mounting and board); corners {args.px} px, Cartesian {args.robot_mm} mm / {args.robot_deg} "
        f"deg per axis; P(within {args.target_mm} mm / {args.target_deg} deg) of the first N views' Cramer-Rao bound "
        "under each true noise\n"
    )
    rng = np.random.default_rng(0)
    table: dict = {}
    for seed in tqdm(range(args.first_seed, args.first_seed + args.seeds), disable=not sys.stderr.isatty()):
        v = _cell_views(seed, args.floor_pool, "wide", args)
        cell = make_lab_cell(seed=seed)
        X0, Y0, P = NOMINAL_T_FLANGE_CAM, cell.board.T_base_board, v.P
        infos, orders = {}, {}
        for name, j in models:
            cov = joint_view_covariances(v.candidates, v.q, v.model, np.radians(j), 0.0, 1.0) if j else None
            infos[name] = view_information(v.X, v.Y, v.candidates, P, v.intr, v.robot_m, v.robot_rad, v.px, 1.0,
                                           robot_cov=cov)  # fmt: skip
            kw = {"candidate_joints": v.q, "arm": v.model, "joint_sigma_rad": np.radians(j)} if j else {}
            orders[name] = choose_views(
                v.candidates, len(v.candidates), X0, Y0, P, NOMINAL_CAMERA, robot_sigma_m=v.robot_m,
                robot_sigma_rad=v.robot_rad, pixel_sigma_px=v.px, options=NextViewOptions(margin_px=0.0), **kw,
            )  # fmt: skip
        for plan_name, order in orders.items():
            for true_name, info in infos.items():
                for n in ns:
                    if n <= len(order):
                        c = covariance_of_X(v.X, np.linalg.inv(info[order[:n]].sum(axis=0))[:6, :6], 1.0)
                        table.setdefault((plan_name, true_name, n), []).append(_gaussian_within(c, args, rng)[2])
    head = " | ".join(f"P at {n}" for n in ns)
    print(f"| true noise | planned for | {head} | median P >= 50 % from | >= 90 % |")
    print("|---|---|" + "---|" * len(ns) + "---|---|")
    for true_name, _ in models:
        for plan_name, _ in models:
            med = {n: np.median(table[(plan_name, true_name, n)]) for n in ns if (plan_name, true_name, n) in table}
            cells = " | ".join(
                f"{100 * med[n]:.1f} (min {100 * np.min(table[(plan_name, true_name, n)]):.1f})" if n in med else "-"
                for n in ns
            )
            need = [next((f"{n}" for n in ns if med.get(n, 0) >= p), f"> {max(ns)}") for p in (0.5, 0.9)]
            print(f"| {true_name} | {plan_name} | {cells} | {need[0]} | {need[1]} |", flush=True)
    floor = " | ".join(f"{100 * _floor_within(n, args):.1f}" for n in ns)
    print(f"| cartesian | floor: any spread, board known | {floor} | | |")
    return 0


def floor_table(args) -> int:
    """--floor K [K ...]: the Cramer-Rao floor of the best K views the cell's arm reaches (the wide plan's reachable
    views, IK and limits, no joint-step cap; --floor-pool of them), each noise model's views picked greedily for the
    smallest 95 % bounds over their targets under that model: the Cartesian one (--robot-mm / --robot-deg per axis)
    and the joint one (--floor-joint-deg per joint, the views' s^2 J J^T through corner_information). Per K and
    model: the bound's RMS and its Gaussian's median error and P(within target), median over cells, then how many
    views the bound itself needs for a median session (P >= 50 %) and a 90 % one."""
    ks = sorted(args.floor)
    models = [("cartesian", 0.0)] + [(f"joint {j:g} deg", j) for j in args.floor_joint_deg]
    print(
        f"the Cramer-Rao floor of the best K views the cell's arm reaches (--floor-pool {args.floor_pool} views of the "
        f"wide {HANDEYE_VIEW_PLAN.max_tilt_deg:g}/{HANDEYE_VIEW_PLAN.max_roll_deg:g} plan, IK and limits, no "
        f"joint-step cap), cells {args.first_seed}-{args.first_seed + args.seeds - 1}; corners {args.px} px; "
        f"Cartesian robot noise {args.robot_mm} mm / {args.robot_deg} deg per axis; joint noise per joint as named; "
        f"target {args.target_mm} mm / {args.target_deg} deg; views picked greedily for the smallest 95 % bounds over "
        "their targets under each model\n"
    )
    print("| noise | views | flange RMS mm per axis (median) | bound RMS mm: median over cells | max | error median "
          "mm | P(within target): median over cells | min | 95 % bound mm / deg (median) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    table: dict = {}
    flange: dict = {}
    for seed in tqdm(range(args.first_seed, args.first_seed + args.seeds), disable=not sys.stderr.isatty()):
        v = _cell_views(seed, args.floor_pool, "wide", args)
        for name, joint_deg in models:
            v.joint_rad = np.radians(joint_deg)
            if joint_deg:
                infos = np.array([corner_information(v, [k]) for k in range(len(v.candidates))])
                rc = np.array([v.robot_covariance(k) for k in range(len(v.candidates))])
                flange.setdefault(name, []).append(1000.0 * np.sqrt(np.mean(np.diagonal(rc, axis1=1, axis2=2)[:, 3:])))
            else:
                infos = view_information(v.X, v.Y, v.candidates, v.P, v.intr, v.robot_m, v.robot_rad, v.px, 1.0)
                flange.setdefault(name, []).append(args.robot_mm)
            taken, info = [], np.zeros((12, 12))
            for k in range(1, max(ks) + 1):
                left = [c for c in range(len(v.candidates)) if c not in taken]
                if not left:
                    break
                best = min(left, key=lambda c: _floor_score(info + infos[c], args)[0])
                taken.append(best)
                info = info + infos[best]
                if k in ks:
                    cov = _floor_score(info, args)[1]
                    table.setdefault((name, k), []).append(
                        (cov.trans_mm, *_gaussian_within(cov, args, rng), *cov.bounds(0.95))
                    )
    for name, _ in models:
        need = {0.5: [], 0.9: []}
        for k in ks:
            a = np.array(table.get((name, k), [[np.nan] * 6]))
            print(
                f"| {name} | {k} | {np.median(flange[name]):.2f} | {np.median(a[:, 0]):.3f} | {a[:, 0].max():.3f} | "
                f"{np.median(a[:, 1]):.3f} | {np.median(a[:, 3]):.2f} | {a[:, 3].min():.2f} | "
                f"{np.median(a[:, 4]):.3f} / {np.median(a[:, 5]):.4f} |",
                flush=True,
            )
        for p_min in need:
            reach = [k for k in ks if np.median(np.array(table[(name, k)])[:, 3]) >= p_min]
            need[p_min] = reach[0] if reach else None
        print(f"| {name} | needs: | P >= 50 % from {need[0.5] or f'> {max(ks)}'} views | P >= 90 % from "
              f"{need[0.9] or f'> {max(ks)}'} views (median over cells; of K in --floor) | | | | | |")  # fmt: skip
    return 0


def cell_bound_table(args) -> int:
    """--cell-bound N [N ...]: the Cramer-Rao bound of the first N views of the cell's plan (as visited, IK, limits,
    the joint-step cap) for each --variants plan, at the noise given; per cell, then the median over cells."""
    print(
        f"the Cramer-Rao bound of the cell's plans (the first N views as visited), cells {args.first_seed}-"
        f"{args.first_seed + args.seeds - 1}; corners {args.px} px, robot {args.robot_mm} mm / {args.robot_deg} deg; "
        f"target {args.target_mm} mm / {args.target_deg} deg. Plans TILT/ROLL/DIRECTIONS (deg, deg, directions per "
        "view wanted), chosen by calib.next_view.choose_views\n"
    )
    print("| plan | views | views reached (min) | bound RMS mm: median over cells | max | error median mm | p90 mm | "
          "P(within target): median over cells | min | 95 % bound mm (median) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    for text in args.variants:
        plan = _plan_variant(text)
        for n in args.cell_bound:
            rows = []
            for seed in tqdm(range(args.first_seed, args.first_seed + args.seeds), disable=not sys.stderr.isatty()):
                v = LabCellViews(seed, n, plan, args, np.random.default_rng([seed, n, 11]))
                k = min(n, len(v.candidates))
                info = view_information(v.X, v.Y, v.candidates[:k], v.P, v.intr, v.robot_m, v.robot_rad, v.px, 1.0)
                cov = covariance_of_X(v.X, np.linalg.inv(info.sum(axis=0))[:6, :6], 1.0)
                rows.append((k, cov.trans_mm, *_gaussian_within(cov, args, rng), cov.bounds(0.95)[0]))
            a = np.array(rows)
            print(
                f"| {text} | {n} | {a[:, 0].min():.0f} | {np.median(a[:, 1]):.3f} | {a[:, 1].max():.3f} | "
                f"{np.median(a[:, 2]):.3f} | {np.median(a[:, 3]):.3f} | {np.median(a[:, 4]):.2f} | "
                f"{a[:, 4].min():.2f} | {np.median(a[:, 5]):.3f} |",
                flush=True,
            )
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=10, help="simulated sessions (default 10)")
    p.add_argument("--first-seed", type=int, default=0, help="--cell / --cell-plan: the first cell seed (default 0)")
    p.add_argument("--candidates", type=int, default=150, help="candidate views per session (default 150)")
    p.add_argument("--start", type=int, default=4, help="random views both strategies start with (default 4)")
    p.add_argument("--max-poses", type=int, default=40, help="cap on the poses of either strategy (default 40)")
    p.add_argument("--px", type=float, default=0.2, help="corner noise, px per axis (default 0.2)")
    p.add_argument("--robot-mm", type=float, default=0.5, help="robot translation noise, mm per axis (default 0.5)")
    p.add_argument("--robot-deg", type=float, default=0.01, help="robot rotation noise, deg per axis (default 0.01)")
    p.add_argument("--target-mm", type=float, default=0.5, help="target error, mm (default 0.5)")
    p.add_argument("--target-deg", type=float, default=0.05, help="target error, deg (default 0.05)")
    p.add_argument("--max-tilt-deg", type=float, default=40.0, help="candidate views' largest tilt (default 40)")
    p.add_argument("--max-roll-deg", type=float, default=60.0, help="candidate views' largest roll (default 60)")
    p.add_argument("--plan", type=int, nargs="+", help="compare whole plans of these view counts instead")
    p.add_argument("--cell", action="store_true", help="sequential views on the lab cell's reachable views instead")
    p.add_argument("--cell-plan", type=int, nargs="+", help="the lab cell's plans of these view counts instead")
    p.add_argument("--rendered", type=int, nargs="+", help="the cell's rendered capture of these many views")
    p.add_argument(
        "--rendered-plans",
        nargs="+",
        default=["spiral", "chosen"],
        help="--rendered: spiral, chosen (the cell's plan) or TILT/ROLL[/DIRECTIONS] (default spiral chosen)",
    )
    p.add_argument("--draws", type=int, default=1, help="--rendered: noise draws per recorded session (default 1)")
    p.add_argument("--keep", help="--rendered: keep the recorded sessions in this folder and reuse them from there")
    p.add_argument("--misses", action="store_true", help="--rendered: list every draw that missed the target")
    p.add_argument(
        "--rendered-method",
        default="refined",
        help="--rendered: the calibration method (default refined; refined+joints: with the recorded joints)",
    )
    p.add_argument("--bound", type=int, help="the refinement against the Cramer-Rao bound on this many cell views")
    p.add_argument(
        "--cell-candidates",
        help="--cell / --cell-plan / --bound: the chosen plan's views TILT/ROLL[/DIRECTIONS] (default: the cell's)",
    )
    p.add_argument(
        "--plan-joint-deg",
        type=float,
        help="--cell / --cell-plan / --bound: the chosen plan planned for this joint noise, deg per joint (0: for the "
        "Cartesian noise; default: the cell plan's own)",
    )
    p.add_argument("--cell-bound", type=int, nargs="+", help="the bound of the cell's plans of these view counts")
    p.add_argument("--floor", type=int, nargs="+", help="the Cramer-Rao floor of the best K reachable views, these K")
    p.add_argument("--plan-curve", type=int, nargs="+", help="the bound of the cell's plan's first N views, these N")
    p.add_argument(
        "--floor-joint-deg",
        type=float,
        nargs="+",
        default=[0.057, 0.1],
        help="--floor: the joint-noise models, deg per joint (default 0.057, a real arm, and 0.1: ~1 mm per axis)",
    )
    p.add_argument("--floor-pool", type=int, default=60, help="--floor: reachable views planned per cell (default 60)")
    p.add_argument("--strategies", nargs="+", help="--cell: only these strategies (e.g. next-best random)")
    p.add_argument(
        "--cartesian-prediction",
        action="store_true",
        help="--cell with a +joints method: predict with the Cartesian noise (the old prediction) instead",
    )
    p.add_argument(
        "--grow-method",
        default="refined-poses",
        help="--cell: the method of each step (default refined-poses; refined-poses+joints: the joint model)",
    )
    p.add_argument(
        "--variants",
        nargs="+",
        default=["60/90/4"],
        help="--cell-bound: plans TILT/ROLL[/DIRECTIONS] (deg, deg, per view wanted; default 60/90/4)",
    )
    p.add_argument(
        "--joint-noise-deg",
        type=float,
        default=0.0,
        help="--bound: robot noise in joint space instead, deg per joint (default 0: Cartesian)",
    )
    p.add_argument("--sessions", type=int, default=100, help="--bound: noise draws per cell (default 100)")
    p.add_argument(
        "--bound-methods",
        nargs="+",
        default=["refined-poses", "refined"],
        help="--bound: the methods compared with the bound (default refined-poses refined)",
    )
    p.add_argument("--method", default="refined", help="--cell-plan's calibration method (default refined)")
    p.add_argument(
        "--confidence",
        type=float,
        default=NextViewOptions().confidence,
        help="probability of the predicted bounds the stop compares with the targets (default 0.95)",
    )
    p.add_argument(
        "--max-joint-step-deg",
        type=float,
        default=90.0,
        help="--cell: largest joint change of one move (default 90, the cell's cap)",
    )
    args = p.parse_args(argv)
    if args.plan:
        return plan_table(args)
    if args.cell_plan:
        return cell_plan_table(args)
    if args.rendered:
        return rendered_table(args)
    if args.bound:
        return bound_table(args)
    if args.cell_bound:
        return cell_bound_table(args)
    if args.floor:
        return floor_table(args)
    if args.plan_curve:
        return plan_curve_table(args)
    if args.cell:
        return cell_table(args)
    print(
        f"next-best vs random views: corners {args.px} px, robot {args.robot_mm} mm / {args.robot_deg} deg, target "
        f"{args.target_mm} mm / {args.target_deg} deg, {args.start} random views to start, cap {args.max_poses}\n"
    )
    names = ("next-best, predicted stop", "next-best, oracle stop", "random, predicted stop", "random, oracle stop")
    print("| seed | " + " | ".join(f"{n}: poses, err mm, err deg" for n in names) + " |")
    print("|---" * 5 + "|")
    rows = []
    for seed in tqdm(range(args.seeds), disable=not sys.stderr.isatty(), desc="seeds"):
        res = run_seed(seed, args)
        rows.append(res)
        cells = " | ".join(f"{res[n][0]}, {res[n][1]:.3f}, {res[n][2]:.4f}" for n in names)
        print(f"| {seed} | {cells} |", flush=True)
    print()
    for n in names:
        a = np.array([r[n] for r in rows])
        ok = np.mean((a[:, 1] <= args.target_mm) & (a[:, 2] <= args.target_deg))
        print(f"{n:26s}: median {np.median(a[:, 0]):4.0f} poses (max {a[:, 0].max():.0f}), within the target vs "
              f"truth in {100 * ok:3.0f} % of seeds")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
