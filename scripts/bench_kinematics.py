#!/usr/bin/env python
"""Time the UR5 kinematics: µs per FK, Jacobian and IK solve (median of N calls), against the targets.

Variants side by side: the ArmModel wrapper vs raw Pinocchio calls (the wrapper's overhead), and IK
warm-started near the answer (the servo/approach case) vs from the home configuration (a cold query).

    python scripts/bench_kinematics.py            # 1000 calls each
    python scripts/bench_kinematics.py -n 200     # quicker

Exit code 0 when FK < 20 µs and warm IK < 1 ms (medians), 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from robots.kinematics import ArmModel, UnreachableError

FK_TARGET_US = 20.0
IK_TARGET_US = 1000.0


@dataclass(frozen=True)
class Timing:
    name: str
    median_us: float
    p90_us: float
    target_us: float | None
    note: str = ""


def time_calls(fn: Callable[[int], object], n: int) -> tuple[float, float]:
    """Median and 90th percentile (µs) of ``fn(i)`` for i in range(n), each call timed on its own."""
    dts = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        dts[i] = time.perf_counter() - t0
    return float(np.median(dts) * 1e6), float(np.percentile(dts, 90) * 1e6)


def run(n: int = 1000, seed: int = 0) -> list[Timing]:
    arm = ArmModel.ur5()
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-np.pi, np.pi, (n, 6))
    Ts = [arm.fk(q) for q in Q]
    Q_near = np.clip(Q + rng.normal(0.0, 0.05, Q.shape), arm.limits.lower, arm.limits.upper)
    fid = arm.frame_id("tool0")
    model, data = arm.model, arm.data

    def raw_fk(i: int) -> None:
        pin.forwardKinematics(model, data, Q[i])
        pin.updateFramePlacement(model, data, fid).homogeneous  # noqa: B018  (the conversion is part of the cost)

    failures = {"warm": 0, "cold": 0}

    def ik(kind: str, q_near: np.ndarray | None) -> Callable[[int], None]:
        def f(i: int) -> None:
            try:
                arm.ik(Ts[i], q_near=None if q_near is None else q_near[i], rng=rng)
            except UnreachableError:
                failures[kind] += 1

        return f

    rows = []
    m, p = time_calls(lambda i: arm.fk(Q[i]), n)
    rows.append(Timing("FK ArmModel.fk", m, p, FK_TARGET_US))
    m, p = time_calls(raw_fk, n)
    rows.append(Timing("FK raw pinocchio", m, p, None, "wrapper overhead reference"))
    m, p = time_calls(lambda i: arm.jacobian(Q[i]), n)
    rows.append(Timing("Jacobian ArmModel.jacobian", m, p, None))
    m, p = time_calls(lambda i: pin.computeFrameJacobian(model, data, Q[i], fid, pin.LOCAL_WORLD_ALIGNED), n)
    rows.append(Timing("Jacobian raw pinocchio", m, p, None))
    m, p = time_calls(ik("warm", Q_near), n)
    rows.append(Timing("IK warm (q_near = truth + 0.05 rad)", m, p, IK_TARGET_US, f"{failures['warm']}/{n} failed"))
    m, p = time_calls(ik("cold", None), n)
    rows.append(Timing("IK cold (seed: home)", m, p, None, f"{failures['cold']}/{n} failed"))
    return rows


def format_table(rows: Sequence[Timing]) -> str:
    fk = rows[0].median_us
    lines = [
        "| operation | median µs | p90 µs | target µs | median / target | x FK | note |",
        "| --- | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for r in rows:
        tgt = f"{r.target_us:.0f}" if r.target_us else "-"
        ratio = f"{r.median_us / r.target_us:.2f}" if r.target_us else "-"
        lines.append(
            f"| {r.name} | {r.median_us:.1f} | {r.p90_us:.1f} | {tgt} | {ratio} | {r.median_us / fk:.1f} | {r.note} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-n", type=int, default=1000, help="calls per operation (default 1000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random configurations")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error("-n must be >= 1")
    rows = run(args.n, args.seed)
    print(f"UR5 kinematics, {args.n} random configurations, times in µs per call")
    print(format_table(rows))
    ok = rows[0].median_us < FK_TARGET_US and rows[4].median_us < IK_TARGET_US
    print("targets met" if ok else "TARGETS MISSED", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
