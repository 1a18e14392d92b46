#!/usr/bin/env python
"""Move the simulated UR5 through a few poses and print where it went (joint angles in deg, flange in mm/deg).

A smoke run of the foundation: Pinocchio FK/IK (robots.kinematics) and the 500 Hz simulated arm
(robots.sim.arm) with Ruckig-planned joint moves, one Cartesian goal reached through IK, and a short
servo stream. Runs faster than real time unless --realtime.

    python scripts/sim_tour.py
    python scripts/sim_tour.py --speed 0.5 --realtime

Exit code 0 when every pose was reached (within 1e-6 m / 1e-5 rad of its goal), 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from robots.cli import OperatorParser
from robots.frames import make_T, pose_error
from robots.kinematics import HOME_Q, ArmModel
from robots.sim.arm import SimArm

# Goals in joint space (deg, easier to read than rad) plus one Cartesian goal solved by IK.
JOINT_GOALS_DEG: dict[str, tuple[float, ...]] = {
    "home": tuple(np.degrees(HOME_Q)),
    "left, lowered": (60.0, -100.0, 110.0, -100.0, -90.0, 30.0),
    "right, reaching": (-45.0, -60.0, 70.0, -100.0, -90.0, -45.0),
}
# Flange 0.45 m ahead, 0.10 m left, 0.25 m up, pointing straight down (flange z = -base z).
CARTESIAN_GOAL = make_T(Rotation.from_euler("xyz", [180.0, 0.0, 90.0], degrees=True).as_matrix(), [0.45, 0.10, 0.25])


@dataclass(frozen=True)
class TourStop:
    name: str
    q: NDArray[np.float64]  # (6,) rad, reported by the arm on arrival
    T_base_flange: NDArray[np.float64]  # (4, 4)
    t_arrival: float  # s, sim clock
    error_m: float  # flange position error vs the goal
    error_rad: float  # flange rotation error vs the goal


def run_tour(speed: float = 1.05, acceleration: float = 1.4, realtime: bool = False) -> list[TourStop]:
    """Visit the tour's goals on a fresh SimArm; return what the arm reported at each stop."""
    model = ArmModel.ur5()
    arm = SimArm(model, realtime=realtime)
    goals: list[tuple[str, NDArray[np.float64]]] = [(n, np.radians(q)) for n, q in JOINT_GOALS_DEG.items()]
    goals.insert(2, ("IK: 450 mm ahead, flange down", model.ik(CARTESIAN_GOAL, q_near=HOME_Q)))
    goals.append(("home again", HOME_Q.copy()))
    stops = []
    for name, q_goal in goals:
        arm.move_joints(q_goal, speed=speed, acceleration=acceleration)
        T = arm.flange_pose()
        dp, dr = pose_error(T, model.fk(q_goal))
        stops.append(TourStop(name, arm.joint_positions(), T, arm.time, dp, dr))
    # A 0.5 s servo stream at 500 Hz: wrist 3 turns at 0.5 rad/s.
    q = arm.joint_positions()
    for _ in range(250):
        q = q + np.array([0, 0, 0, 0, 0, 0.5 * arm.dt])
        arm.servo_joints(q, arm.dt)
    arm.stop()
    T = arm.flange_pose()
    dp, dr = pose_error(T, model.fk(q))
    stops.append(TourStop("servo: wrist 3 +14.3 deg", arm.joint_positions(), T, arm.time, dp, dr))
    return stops


def format_stops(stops: Sequence[TourStop]) -> str:
    lines = [
        "| stop | t s | joints deg (base .. wrist 3) | flange xyz mm | flange rpy deg (xyz) | err mm | err deg |",
        "| --- | ---: | --- | --- | --- | ---: | ---: |",
    ]
    for s in stops:
        qd = " ".join(f"{v:7.1f}" for v in np.degrees(s.q))
        xyz = " ".join(f"{v:7.1f}" for v in s.T_base_flange[:3, 3] * 1e3)
        rpy = " ".join(f"{v:6.1f}" for v in Rotation.from_matrix(s.T_base_flange[:3, :3]).as_euler("xyz", degrees=True))
        lines.append(
            f"| {s.name} | {s.t_arrival:.3f} | {qd} | {xyz} | {rpy} | {s.error_m * 1e3:.1e} | "
            f"{np.degrees(s.error_rad):.1e} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speed", type=float, default=1.05, help="joint speed cap, rad/s (default 1.05, UR default)")
    ap.add_argument("--acceleration", type=float, default=1.4, help="joint acceleration cap, rad/s^2 (default 1.4)")
    ap.add_argument("--realtime", action="store_true", help="pace the simulated 500 Hz clock to the wall clock")
    args = ap.parse_args(argv)
    stops = run_tour(args.speed, args.acceleration, args.realtime)
    print("Simulated UR5 tour (base_link frame; flange = tool0; sim clock 500 Hz)")
    print(format_stops(stops))
    ok = all(s.error_m <= 1e-6 and s.error_rad <= 1e-5 for s in stops)
    print("all poses reached" if ok else "SOME POSES NOT REACHED", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
