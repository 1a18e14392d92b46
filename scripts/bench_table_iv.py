#!/usr/bin/env python
"""The paper's Table IV trials on the simulated cell, in this process and on worker processes, side by side.

``calib.sim_cell.run_handeye_trials_sim`` (``--trials`` calibrations of the same cell from ``--poses`` freshly planned
poses each) with ``robots.parallel.BatchOptions(workers=W)`` for each W of ``--workers``, interleaved over
``--repeats``: wall time and CPU time (this process and its workers), the speed-up over 1 worker, and whether the
statistics (every trial's translation and quaternion of T_flange_cam) are bit-identical to the 1-worker run.

    python scripts/bench_table_iv.py                      # 4 trials x 10 poses, workers 1 and 2, 2 repeats
    python scripts/bench_table_iv.py --trials 8 --poses 20 --workers 1 2 --repeats 1
"""

from __future__ import annotations

import argparse
import resource
import sys
import time

import numpy as np

from calib.sim_cell import run_handeye_trials_sim
from robots.parallel import BatchOptions, shutdown_pools


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished children (the workers, after the pool shuts down)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=4, help="calibrations per run (default 4)")
    p.add_argument("--poses", type=int, default=10, help="poses per calibration (default 10)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts (default 1 2)")
    p.add_argument("--repeats", type=int, default=2, help="interleaved repeats (default 2)")
    p.add_argument("--seed", type=int, default=0, help="cell seed (default 0)")
    args = p.parse_args(argv)
    wall: dict[int, list[float]] = {w: [] for w in args.workers}
    cpu: dict[int, list[float]] = {w: [] for w in args.workers}
    same: dict[int, bool] = dict.fromkeys(args.workers, True)
    ref = None
    for rep in range(args.repeats):
        for w in args.workers:
            c0, t0 = _cpu_s(), time.perf_counter()
            stats = run_handeye_trials_sim(args.trials, args.poses, seed=args.seed,
                                           batch=BatchOptions(workers=w, progress=False, start_here=False))  # fmt: skip
            shutdown_pools()  # workers' CPU counts once they end; a fresh pool per run, start-up included
            wall[w].append(time.perf_counter() - t0)
            cpu[w].append(_cpu_s() - c0)
            got = np.concatenate([stats.translations, stats.quaternions], axis=1)
            ref = got if ref is None else ref
            same[w] &= bool(np.array_equal(got, ref))
            print(f"repeat {rep}, {w} worker(s): {wall[w][-1]:.1f} s wall", file=sys.stderr, flush=True)
    base = float(np.median(wall[args.workers[0]]))
    print(f"Table IV trials on the simulated cell: {args.trials} trials x {args.poses} poses, median of {args.repeats}")
    print("| workers | wall s | CPU s (all processes) | speed-up (wall) | statistics identical to the first row |")
    print("|---|---|---|---|---|")
    for w in args.workers:
        m = float(np.median(wall[w]))
        print(f"| {w} | {m:.1f} | {float(np.median(cpu[w])):.1f} | {base / m:.2f}x | {'yes' if same[w] else 'NO'} |")
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
