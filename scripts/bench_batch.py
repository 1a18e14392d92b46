#!/usr/bin/env python
"""Benchmark the batch jobs on 1 and 2 workers and on a local Ray cluster: wall and CPU time, ratios, same output.

Three jobs, each per item independent (robots.parallel.batch_map):
  detection  evaluate_dataset over N table2 frames (the first --pool frames of a dataset written here, cycled
             up to N: detection is per frame, so a frame read twice costs what two frames cost)
  dataset    write_dataset of N table2 frames (render, water, JPEG/PNG encode; written here in frame order)
  trials     run_trials of N approach-and-grasp trials with truth perception and the truth as the calibration
             (the chain without the detectors and without calibrating: arm, planner, renders, contact)

Variants: "1 worker" (in this process, library threads pinned to 1), "1 worker, 2 threads" (OpenCV/BLAS on two
threads: what threads alone buy), "2 workers" (two worker processes forked from the fork server, the default
start method), "2 workers, spawn" (two spawned interpreters), "2 workers, start here" (the default, which runs
items in this process until a worker is ready), "ray" (a local Ray cluster of 2 CPUs).
The Ray cluster and the worker pools start once (their start-up is printed on its own line) and every variant
runs each job once untimed first (imports, render caches), so the rows are the steady state of a long run.

Every row is CPU accounting of this process and its live descendants, read from /proc (n/a for Ray, whose
workers are the raylet's children), so that a run can be judged on a loaded machine: wall s; CPU s of this
process ("parent") and of each worker; "wait s", the time the busy processes were ready to run but another
process had the core (/proc/PID/schedstat: the machine's load, not ours; CPU-weighted mean over the processes);
"quiet s" = wall - wait, what the run would take with the cores to itself; speed-up = wall of "1 worker" /
wall, and "quiet x" the same on quiet s; items/s; time to the first result (detection only; its frame function
is evaluate_dataset's own); and "same": the output equals the 1-worker output (report tables, dataset bytes,
trial records without their wall-clock fields). The 1-minute load average is printed with every row.

Cold runs (--cold N): what a user's `eval_detection --workers W` pays, start-up included: a fresh interpreter
per variant imports, starts its workers (fork server or spawn) and detects N frames; the same accounting, with
the fork server's CPU (its imports, once) and each worker's CPU, which under spawn includes its own imports.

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
import subprocess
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
    parent_s: float | None  # CPU s of this process (None: not measured, Ray)
    workers_s: tuple[float, ...]  # CPU s of each worker process (and the fork server, cold runs)
    wait_s: float  # CPU-weighted mean run-queue wait of the busy processes (s)
    first_s: float
    same: bool
    load: float

    @property
    def cpu_s(self) -> float | None:
        return None if self.parent_s is None else self.parent_s + sum(self.workers_s)

    @property
    def quiet_s(self) -> float:
        return self.wall_s - self.wait_s


def _tree() -> dict[int, tuple[int, float, float, float]]:
    """This process and its live descendants, from /proc: pid -> (parent pid, CPU s, run-queue wait s, CPU s of
    its children that have ended and were reaped: pool workers terminated before they served, forked workers)."""
    procs: dict[int, tuple[int, float, float, float]] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            f = stat.read_text().rsplit(")", 1)[1].split()  # after the name: state, ppid, ..., utime (12), stime (13)
            wait_ns = int((stat.parent / "schedstat").read_text().split()[1])
        except (OSError, IndexError, ValueError):  # the process ended meanwhile
            continue
        cpu, reaped = (int(f[11]) + int(f[12])) / tick, (int(f[13]) + int(f[14])) / tick
        procs[int(stat.parent.name)] = (int(f[1]), cpu, wait_ns * 1e-9, reaped)
    mine, grew = {os.getpid()}, True
    while grew:
        more = {pid for pid, (ppid, *_) in procs.items() if ppid in mine} - mine
        grew, mine = bool(more), mine | more
    return {pid: procs[pid] for pid in mine if pid in procs}


def _accounting(before: dict, after: dict, me: int) -> tuple[float, tuple[float, ...], float]:
    """CPU s of process ``me``, of each other process (live, or ended and reaped by one of these), and the
    CPU-weighted mean run-queue wait s of the live ones, between two :func:`_tree` snapshots (processes in both,
    or started between them)."""
    zero = (0, 0.0, 0.0, 0.0)
    rows = {pid: (cpu - before.get(pid, zero)[1], wait - before.get(pid, zero)[2])
            for pid, (_, cpu, wait, _) in after.items()}  # fmt: skip
    reaped = [r - before.get(pid, zero)[3] for pid, (*_, r) in after.items()]
    parent = rows[me][0]
    others = [c for pid, (c, _) in rows.items() if pid != me] + reaped
    others = tuple(sorted((c for c in others if c > 0.05), reverse=True))
    busy = {pid: (c, w) for pid, (c, w) in rows.items() if c > 0.05}
    total = sum(c for c, _ in busy.values())
    wait = sum(c * w for c, w in busy.values()) / total if total > 0 else 0.0
    return parent, others, wait


def _snapshot() -> dict[int, tuple[int, float, float]]:
    """:func:`_tree`, with this process's CPU from getrusage (finer than /proc's clock ticks)."""
    procs = _tree()
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    ppid, _, wait, _ = procs.get(os.getpid(), (0, 0.0, 0.0, 0.0))
    procs[os.getpid()] = (ppid, own.ru_utime + own.ru_stime, wait, kids.ru_utime + kids.ru_stime)
    return procs


def _timed(run: Callable[[Callable[[], None]], object]) -> tuple[object, float, tuple, float]:
    """Run ``run(first)`` (it calls ``first()`` on its first result): its output, wall s, the CPU accounting
    (:func:`_accounting`) and the time to the first result s."""
    before = _snapshot()
    t0 = time.perf_counter()
    first: list[float] = []

    def mark() -> None:
        if not first:
            first.append(time.perf_counter() - t0)

    out = run(mark)
    wall = time.perf_counter() - t0
    return out, wall, _accounting(before, _snapshot(), os.getpid()), first[0] if first else float("nan")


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
    ap.add_argument("--cold", type=int, default=300, help="frames of the cold runs (a fresh interpreter each; 0: skip)")
    ap.add_argument("--cold-child", nargs=4, metavar=("POOL", "N", "WORKERS", "METHOD"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.cold_child:
        return _cold_child(*args.cold_child)
    variants: dict[str, BatchOptions] = {
        "1 worker": BatchOptions(workers=1, progress=False),
        "1 worker, 2 threads": BatchOptions(workers=1, threads_per_worker=2, progress=False),
        "2 workers": BatchOptions(workers=2, start_here=False, progress=False),
        "2 workers, spawn": BatchOptions(workers=2, start_here=False, start_method="spawn", progress=False),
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

    for name in ("2 workers", "2 workers, spawn"):
        t0 = time.perf_counter()
        list(batch_map(abs, range(2), variants[name]))
        print(f"{name} started in {time.perf_counter() - t0:.1f} s (they serve every later run; load "
              f"{os.getloadavg()[0]:.2f})")  # fmt: skip
    warm: set[str] = set()

    def bench(job: str, n: int, run: Callable[[BatchOptions, Callable[[], None]], str]) -> None:
        if job not in warm:  # untimed: module imports, texture caches and the like in every process
            for opt in variants.values():
                run(opt, lambda: None)
            warm.add(job)
        ref = None
        for name, opt in variants.items():
            load = os.getloadavg()[0]
            out, wall, (parent, workers, wait), first = _timed(lambda mark, opt=opt: run(opt, mark))
            ref = out if ref is None else ref
            if name == "ray":  # its workers are not ours to read
                parent, workers, wait = None, (), 0.0
            rows.append(Row(job, n, name, wall, parent, workers, wait, first, out == ref, load))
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
    if pool and args.cold:
        print(f"\ncold runs: a fresh interpreter per variant, {args.cold} frames, start-up included")
        print(_HEAD)
        ref = None
        cold = (("1 worker", 1, "forkserver"), ("2 workers", 2, "forkserver"), ("2 workers, spawn", 2, "spawn"))
        for name, workers, method in cold * 2:  # interleaved, twice
            rows.append(_cold(src, args.cold, name, workers, method))
            ref = rows[-1].same if ref is None else ref
            rows[-1] = replace(rows[-1], same=rows[-1].same == ref)
            _print_row(rows[-1], [r for r in rows if r.job == "cold detection"][-3:])
        print()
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
    "| job | items | variant | wall s | CPU s | parent CPU s | workers CPU s | wait s | quiet s | speed-up | quiet x "
    "| items/s | first result s | same | load 1 min |\n"
    "|---|---:|---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---|---:|"
)


def _print_row(r: Row, rows: list[Row]) -> None:
    base = next(x for x in reversed(rows) if x.job == r.job and x.items == r.items and x.variant == "1 worker")
    first = "n/a" if r.first_s != r.first_s else f"{r.first_s:.2f}"
    if r.parent_s is None:
        cpu = parent = workers = wait = quiet = qx = "n/a"
    else:
        cpu, parent, wait, quiet = (f"{v:.2f}" for v in (r.cpu_s, r.parent_s, r.wait_s, r.quiet_s))
        workers = " + ".join(f"{w:.2f}" for w in r.workers_s) or "-"
        qx = f"{base.quiet_s / r.quiet_s:.2f}x"
    print(
        f"| {r.job} | {r.items} | {r.variant} | {r.wall_s:.2f} | {cpu} | {parent} | {workers} | {wait} | {quiet} | "
        f"{base.wall_s / r.wall_s:.2f}x | {qx} | {r.items / r.wall_s:.1f} | {first} | {'yes' if r.same else 'NO'} | "
        f"{r.load:.2f} |",
        flush=True,
    )


def _cold_child(pool: str, n: str, workers: str, method: str) -> int:
    """One cold run in this fresh interpreter (``--cold-child``): detect ``n`` frames of ``pool`` on ``workers``
    processes started by ``method``, the way eval_detection does; print the digest of the report and this
    process tree's CPU accounting (JSON) while the workers and the fork server still live."""
    records = load_dataset(pool)
    records = [replace(records[k % len(records)], index=k) for k in range(int(n))]
    opt = BatchOptions(workers=int(workers), start_method=method, progress=False)
    digest = hashlib.sha256(_detection(records, opt, lambda: None).encode()).hexdigest()
    procs = _snapshot()
    print(json.dumps({"digest": digest, "me": os.getpid(), "procs": {str(k): v for k, v in procs.items()}}))
    return 0


def _cold(pool: Path, n: int, name: str, workers: int, method: str) -> Row:
    """A cold run (a fresh interpreter: imports, worker start-up and ``n`` frames) and its accounting; ``same``
    holds the report's digest until the caller compares it."""
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, __file__, "--cold-child", str(pool), str(n), str(workers), method],
                       capture_output=True, text=True, check=True)  # fmt: skip
    wall = time.perf_counter() - t0
    out = json.loads(p.stdout.strip().splitlines()[-1])
    parent, others, wait = _accounting({}, {int(k): tuple(v) for k, v in out["procs"].items()}, out["me"])
    return Row("cold detection", n, name, wall, parent, others, wait, float("nan"), out["digest"], load)


if __name__ == "__main__":
    sys.exit(main())
