#!/usr/bin/env python
"""Benchmark the batch jobs on 1 and 2 workers and on a local Ray cluster: wall and CPU time, ratios, same output.

Three jobs, each per item independent (robots.parallel.batch_map):
  detection  evaluate_dataset over N table2 frames (the first --pool frames of a dataset written here, cycled
             up to N: detection is per frame, so a frame read twice costs what two frames cost)
  dataset    write_dataset of N table2 frames (render, water, JPEG/PNG encode; written here in frame order)
  trials     run_trials of N approach-and-grasp trials with truth perception and the truth as the calibration
             (the chain without the detectors and without calibrating: arm, planner, renders, contact)

Variants: "1 worker" (in this process, library threads pinned to 1), "1 worker, 2 threads" (OpenCV/BLAS on two
threads: what threads alone buy), "2 workers" (two spawned processes), "2 workers, start here" (the default,
which runs items in this process until a worker is ready), "ray" (a local Ray cluster of 2 CPUs).
The Ray cluster and the worker pool start once (their start-up is printed on its own line) and every variant
runs each job once untimed first (imports, render caches), so the rows are the steady state of a long run.
Columns: wall s, CPU s (this process and its worker processes, read from /proc; n/a for Ray, whose workers
are the raylet's children), time to the first result (detection only; its frame function is evaluate_dataset's own),
speed-up = wall of "1 worker" / wall, items/s, "idle bound" = processes x CPU of "1 worker" / CPU (the speed-up
an otherwise idle machine would give if every process had a core: what the engine's own overhead allows), and
"same": the output equals the 1-worker output (report tables, dataset bytes, trial records without their
wall-clock fields). The 1-minute load average is printed
with every row: the machine may be shared, and the figures mean little when the load exceeds the cores.

Before the detection rows, a machine ceiling: the same frames detected by one process alone and by two
independent processes side by side, without the engine; 2 x alone / side by side is the most any 2-worker
run can reach on this machine now (another tenant's load, shared cores).

Examples:
  python scripts/bench_batch.py                               # detection 1..1000 frames, dataset 10/40, trials 4
  python scripts/bench_batch.py --frames 1 10 100 1000 10000  # detection up to 10^4 frames
  python scripts/bench_batch.py --jobs detection --no-ray
Exit code 0 when "2 workers" reaches --target (default 1.8x) on the largest detection run and every output is
the same, 1 otherwise.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing
import os
import resource
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

from approach.trials import TrialsOptions, run_trials, truth_calibration
from detect.evaluation.detection import build_report, evaluate_frame, load_dataset
from detect.pipeline import DetectOptions
from robots.parallel import BatchOptions, batch_map, default_workers, library_threads
from robots.sim.cell import make_lab_cell
from robots.sim.dataset import write_dataset


@dataclass(frozen=True)
class Row:
    job: str
    items: int
    variant: str
    wall_s: float
    cpu_s: float | None
    first_s: float
    same: bool
    load: float


def _cpu() -> float:
    """CPU s of this process, its reaped children and its live children (the worker pool, from /proc)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    live = 0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            f = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # the process ended meanwhile
            continue
        if int(f[1]) == os.getpid():  # fields after the name: state, ppid, ..., utime (12), stime (13)
            live += int(f[11]) + int(f[12])
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime + live / os.sysconf("SC_CLK_TCK")


def _timed(run: Callable[[Callable[[], None]], object]) -> tuple[object, float, float, float]:
    """Run ``run(first)`` (it calls ``first()`` on its first result); wall s, CPU s, time to the first result s."""
    t0, c0 = time.perf_counter(), _cpu()
    first: list[float] = []

    def mark() -> None:
        if not first:
            first.append(time.perf_counter() - t0)

    out = run(mark)
    return out, time.perf_counter() - t0, _cpu() - c0, first[0] if first else float("nan")


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def _detection(records: list, batch: BatchOptions, first: Callable[[], None]) -> str:
    """evaluate_dataset's per-frame stream (its own frame function), timed to the first result; the report."""
    task = partial(evaluate_frame, cfg=replace(DetectOptions(), compute_roi=False), table1=False, colours={},
                   thresholds={})  # fmt: skip
    results = []
    for r in batch_map(task, records, batch):
        first()
        results.append(r)
    rep = build_report(results)
    return rep.table2_csv + rep.table3_csv + f"{rep.iou_mean:.12g}"


def _dataset(n: int, root: Path, batch: BatchOptions, first: Callable[[], None]) -> str:
    write_dataset(root, "table2", frames=n, seed=9, progress=False, batch=batch)
    return _digest(root)


def _ceiling_job(root: str, n: int, out: multiprocessing.Queue) -> None:
    """Detect ``n`` frames of the dataset ``root`` in a fresh process, no engine; put the wall time (s)."""
    pool = load_dataset(root)
    task = partial(evaluate_frame, cfg=replace(DetectOptions(), compute_roi=False), table1=False, colours={},
                   thresholds={})  # fmt: skip
    with library_threads(1):
        for r in pool[:5]:  # warm: caches, first-call allocations
            task(r)
        t0 = time.perf_counter()
        for k in range(n):
            task(pool[k % len(pool)])
        out.put(time.perf_counter() - t0)


def _ceiling(root: Path, n: int) -> tuple[float, float]:
    """Wall s of one process detecting ``n`` frames alone, then the mean of two such processes side by side."""
    ctx = multiprocessing.get_context("spawn")
    walls = []
    for k in (1, 2):
        q = ctx.Queue()
        procs = [ctx.Process(target=_ceiling_job, args=(str(root), n, q)) for _ in range(k)]
        for p in procs:
            p.start()
        walls.append(sum(q.get() for _ in procs) / k)
        for p in procs:
            p.join()
    return walls[0], walls[1]


def _strip(o: object) -> object:
    if isinstance(o, dict):
        return {k: _strip(v) for k, v in o.items() if k not in ("seconds", "t_start_s")}  # wall-clock fields
    if isinstance(o, list):
        return [_strip(v) for v in o]
    return o


def _trials(n: int, root: Path, batch: BatchOptions, first: Callable[[], None]) -> str:
    factory = partial(make_lab_cell, radius=0.03)
    cal = truth_calibration(factory(0))
    run_trials(factory, n, cal, seed=2, out_dir=root, options=TrialsOptions(perception="truth"), batch=batch)
    rows = [_strip(json.loads(line)) for line in (root / "trials.jsonl").read_text().splitlines()]
    return json.dumps(rows, sort_keys=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", nargs="+", choices=("detection", "dataset", "trials"),
                    default=["detection", "dataset", "trials"], help="which jobs to time")  # fmt: skip
    ap.add_argument("--frames", type=int, nargs="+", default=[1, 10, 100, 1000], help="detection frame counts")
    ap.add_argument("--pool", type=int, default=60, help="distinct table2 frames the detection runs cycle through")
    ap.add_argument("--dataset-frames", type=int, nargs="+", default=[10, 40], help="dataset frame counts")
    ap.add_argument("--trials", type=int, nargs="+", default=[4], help="trial counts")
    ap.add_argument("--no-ray", action="store_true", help="skip the Ray variant")
    ap.add_argument("--ceiling", type=int, default=300,
                    help="frames of the machine-ceiling check (2 processes side by side vs 1; 0: skip)")  # fmt: skip
    ap.add_argument("--target", type=float, default=1.8, help="speed-up wanted on 2 workers (x)")
    args = ap.parse_args(argv)
    variants: dict[str, BatchOptions] = {
        "1 worker": BatchOptions(workers=1, progress=False),
        "1 worker, 2 threads": BatchOptions(workers=1, threads_per_worker=2, progress=False),
        "2 workers": BatchOptions(workers=2, start_here=False, progress=False),
        "2 workers, start here": BatchOptions(workers=2, progress=False),  # the default: items run here until
    }  # a worker is ready; the pool is warm in this bench, so this row differs from "2 workers" by noise only
    if not args.no_ray:
        try:
            import ray
        except ImportError:
            print("ray not installed (pip install 'seagrasp[ray]'): no Ray variant", file=sys.stderr)
        else:
            t0 = time.perf_counter()
            ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
            print(f"ray: local cluster of 2 CPUs started in {time.perf_counter() - t0:.1f} s "
                  f"(load {os.getloadavg()[0]:.2f})")  # fmt: skip
            variants["ray"] = BatchOptions(ray_address="auto", progress=False)
    print(f"machine: {default_workers()} cores; load averages at start {os.getloadavg()}")
    rows: list[Row] = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_"))

    t0 = time.perf_counter()
    list(batch_map(abs, range(2), variants["2 workers"]))
    print(f"2 workers started in {time.perf_counter() - t0:.1f} s (spawned interpreters importing this script's "
          f"modules; they serve every later run) (load {os.getloadavg()[0]:.2f})")  # fmt: skip
    warm: set[str] = set()

    def bench(job: str, n: int, run: Callable[[BatchOptions, Callable[[], None]], str]) -> None:
        if job not in warm:  # untimed: module imports, texture caches and the like in every process
            for opt in variants.values():
                run(opt, lambda: None)
            warm.add(job)
        ref = None
        for name, opt in variants.items():
            load = os.getloadavg()[0]
            out, wall, cpu, first = _timed(lambda mark, opt=opt: run(opt, mark))
            ref = out if ref is None else ref
            rows.append(Row(job, n, name, wall, None if name == "ray" else cpu, first, out == ref, load))
            _print_row(rows[-1], rows)

    pool: list = []
    if "detection" in args.jobs:
        src = tmp / "pool"
        write_dataset(src, "table2", frames=args.pool, seed=0, progress=False, batch=BatchOptions(progress=False))
        pool = load_dataset(src)
        if args.ceiling:
            one, two = _ceiling(src, args.ceiling)
            print(f"machine ceiling (no engine): {args.ceiling} frames in one process alone {one:.2f} s, in each "
                  f"of two side by side {two:.2f} s -> {2 * one / two:.2f}x at best on 2 workers (load "
                  f"{os.getloadavg()[0]:.2f})")  # fmt: skip
    print(_HEAD)
    if pool:
        for n in args.frames:
            records = [replace(pool[k % len(pool)], index=k) for k in range(n)]
            bench("detection", n, lambda opt, mark, records=records: _detection(records, opt, mark))
    if "dataset" in args.jobs:
        for n in args.dataset_frames:
            bench("dataset", n, lambda opt, mark, n=n: _dataset(n, Path(tempfile.mkdtemp(dir=tmp)), opt, mark))
    if "trials" in args.jobs:
        for n in args.trials:
            bench("trials", n, lambda opt, mark, n=n: _trials(n, Path(tempfile.mkdtemp(dir=tmp)), opt, mark))
    print(f"\nload averages at the end {os.getloadavg()}; scratch files in {tmp}")
    det = [r for r in rows if r.job == "detection"]
    ok = all(r.same for r in rows)
    if det:
        big = max(r.items for r in det)
        one = next(r for r in det if r.items == big and r.variant == "1 worker")
        two = next(r for r in det if r.items == big and r.variant == "2 workers")
        ratio = one.wall_s / two.wall_s
        ok = ok and ratio >= args.target
        print(f"2 workers on {big} detection frames: {ratio:.2f}x (target {args.target:.1f}x, load {two.load:.2f} on "
              f"{default_workers()} cores) -> {'met' if ratio >= args.target else 'NOT met'}")  # fmt: skip
    print(f"every output the same as on 1 worker: {all(r.same for r in rows)}")
    return 0 if ok else 1


_HEAD = (
    "| job | items | variant | wall s | CPU s | first result s | speed-up | items/s | idle bound | same | load 1 min |"
    "\n|---|---:|---|---:|---:|---:|---:|---:|---:|---|---:|"
)


def _print_row(r: Row, rows: list[Row]) -> None:
    base = next(x for x in rows if x.job == r.job and x.items == r.items and x.variant == "1 worker")
    cpu = "n/a" if r.cpu_s is None else f"{r.cpu_s:.2f}"
    first = "n/a" if r.first_s != r.first_s else f"{r.first_s:.2f}"
    procs = 2 if r.variant.startswith("2 workers") else 1
    bound = "n/a" if r.cpu_s is None or base.cpu_s is None else f"{procs * base.cpu_s / r.cpu_s:.2f}x"
    print(
        f"| {r.job} | {r.items} | {r.variant} | {r.wall_s:.2f} | {cpu} | {first} | {base.wall_s / r.wall_s:.2f}x | "
        f"{r.items / r.wall_s:.1f} | {bound} | {'yes' if r.same else 'NO'} | {r.load:.2f} |",
        flush=True,
    )


if __name__ == "__main__":
    sys.exit(main())
