#!/usr/bin/env python
"""Time the simulated cell's renderer: ms per 640x480 frame, in air and underwater, variants side by side.

Variants: the stereo camera's view of the lab cell (pinhole; with lens distortion; 2x2 supersampled;
without shadows), the eye-in-hand camera 0.35 m above the target, and full underwater frames (render +
water model, presets clear / coastal / turbid-lake), plus the water model alone. They are timed
round-robin (one frame of each per round, ``-n`` rounds, after one warm-up: textures are generated once
per process and cached), so a change of machine load hits all alike. Each row gives the median and the
best (minimum): on a shared machine the best is the least disturbed figure (as ``timeit`` advises), and
the ratio column and the target check use it. The 1-minute load average is printed too.

    python scripts/bench_render.py          # 10 frames per variant
    python scripts/bench_render.py -n 30

Exit code 0 when the in-air pinhole frame takes < 100 ms (best of n), 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from robots.camera import CameraIntrinsics
from robots.kinematics import HOME_Q
from robots.sim.cell import make_lab_cell
from robots.sim.render import RenderOptions, render
from robots.sim.water import PRESETS, apply_water

TARGET_MS = 100.0


@dataclass(frozen=True)
class Timing:
    name: str
    median_ms: float
    best_ms: float


def _time_round_robin(fns: list[Callable[[], object]], n: int) -> list[tuple[float, float]]:
    """Median and best (ms) of each function over ``n`` rounds; one call of every function per round.

    Interleaving makes a change of machine load hit all variants alike, so their ratios stay meaningful.
    """
    for fn in fns:
        fn()  # warm-up: texture generation and distortion maps are cached per process
    dts = np.empty((n, len(fns)))
    for i in range(n):
        for j, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            dts[i, j] = time.perf_counter() - t0
    return [(float(np.median(dts[:, j]) * 1e3), float(dts[:, j].min() * 1e3)) for j in range(len(fns))]


def run(n: int = 10, seed: int = 0) -> list[Timing]:
    cell = make_lab_cell(seed)
    scene = cell.scene
    T_stereo = cell.stereo.pose_at(0.0)
    distorted = cell.stereo.left_intrinsics
    pinhole = CameraIntrinsics(distorted.K, distorted.width, distorted.height)
    q = cell.arm.model.ik(cell.view_pose(cell.cylinder.axis_point, 0.35), q_near=HOME_Q)
    T_eih = cell.arm.model.fk(q) @ cell.truth.T_flange_cam
    eih = CameraIntrinsics(cell.eye_in_hand.intrinsics.K, 640, 480)
    no_shadow = type(scene)(**{**scene.__dict__, "shadows": False})
    rng = np.random.default_rng(seed)
    base = render(scene, pinhole, T_stereo)

    variants: list[tuple[str, Callable[[], object]]] = [
        ("air, pinhole (stereo view)", lambda: render(scene, pinhole, T_stereo)),
        ("air, lens distortion", lambda: render(scene, distorted, T_stereo)),
        ("air, 2x2 supersampling", lambda: render(scene, pinhole, T_stereo, options=RenderOptions(supersample=True))),
        ("air, no shadows", lambda: render(no_shadow, pinhole, T_stereo)),
        ("air, eye-in-hand at 0.35 m", lambda: render(scene, eih, T_eih)),
    ]
    for name in ("clear", "coastal", "turbid-lake"):
        m = PRESETS[name]

        def full(m=m) -> object:
            r = render(scene, pinhole, T_stereo)
            return apply_water(r.image, r.depth, m, rng, K=pinhole.K)

        variants.append((f"underwater {name} (render + water)", full))
    variants.append(
        (
            "water model alone (turbid-lake)",
            lambda: apply_water(base.image, base.depth, "turbid-lake", rng, K=pinhole.K),
        )
    )
    times = _time_round_robin([fn for _, fn in variants], n)
    return [Timing(name, med, best) for (name, _), (med, best) in zip(variants, times, strict=True)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-n", type=int, default=10, help="frames per variant (default 10)")
    p.add_argument("--seed", type=int, default=0, help="lab cell seed (default 0)")
    args = p.parse_args(argv)
    if args.n < 1:
        p.error("-n must be >= 1")
    rows = run(args.n, args.seed)
    ref = rows[0].best_ms
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"640x480 frames, median of {args.n} (load average {load:.1f} on {os.cpu_count()} CPUs)\n")
    print(f"| {'variant':<40} | {'median ms':>9} | {'best ms':>7} | {'ratio':>5} |")
    print(f"|{'-' * 42}|{'-' * 11}|{'-' * 9}|{'-' * 7}|")
    for r in rows:
        print(f"| {r.name:<40} | {r.median_ms:9.1f} | {r.best_ms:7.1f} | {r.best_ms / ref:5.2f} |")
    ok = ref < TARGET_MS
    print(f"\nin-air pinhole frame: best {ref:.1f} ms (target < {TARGET_MS:.0f} ms): {'OK' if ok else 'TOO SLOW'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
