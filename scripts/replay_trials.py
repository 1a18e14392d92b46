#!/usr/bin/env python
"""Repeated approach-and-grasp trials on the simulated cell: the paper's Table V analogue (Δθ), recorded and
replayable offline.

Runs N trials (default 15) with randomized cylinder placements on the simulated lab cell, with calibrations
ESTIMATED on the cell first (hand-eye, stereo pair, registration; or read from the files you give), records
every trial into --out (stereo pair and wrist images as PNG, one JSON line per trial in trials.jsonl, appended
as each trial ends), prints Δθ (mean ± std, degrees) next to the paper's 2.09 ± 1.71 deg together with the error
of every stage against the simulator's truth, and writes a Δθ histogram, an eye-in-hand frame with Δθ drawn
and the joint trajectories against their limits (PNG).

With --replay DIR it re-runs the wrist perception on the images recorded in DIR with other settings and
recomputes Δθ offline (no simulator, no arm); DIR is a --out of this script or of approach_grasp.py (a real run
on the arm is recorded the same way). --calibration-dir DIR is the calibration folder every bench script shares
(layout in approach/calibration.py and the README).

Examples::

    python scripts/replay_trials.py                        # 15 trials, ./seagrasp-trials
    python scripts/replay_trials.py -n 5 --perception truth --out /tmp/t
    python scripts/replay_trials.py --replay /tmp/t --view first --bisector
    python scripts/replay_trials.py --replay /tmp/t --workers 1     # in this process (default: every core)
    python scripts/replay_trials.py -n 40 --ray auto                # trials on this machine's Ray cluster

Exit code: 0 when every trial grasped its cylinder (replay: when every image was detected), 1 otherwise,
2 on an operator error (one line on stderr saying what to do: a missing folder, an unwritable --out, an impossible
number); an --out folder this run created is not left behind empty.
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

from robots.cli import OperatorError, OperatorParser, OutputFolder, run_operator
from robots.parallel import BatchOptions, add_batch_arguments, batch_options


def _parser() -> argparse.ArgumentParser:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-n", "--trials", type=int, default=15, help="number of trials (default 15, as in the paper)")
    p.add_argument("--no-supersample", action="store_true", help="render without 2x2 anti-aliasing (faster)")
    p.add_argument("--seed", type=int, default=0, help="seed of the cell, the placements and the noise")
    p.add_argument(
        "--out", type=Path, default=Path("seagrasp-trials"), help="recording folder (default ./seagrasp-trials)"
    )
    p.add_argument("--perception", choices=("detectors", "truth"), default="detectors",
                   help="'truth' builds perception from the simulator's truth plus noise (debugging)")  # fmt: skip
    p.add_argument(
        "--water", default="lab-air", help="water preset: lab-air (default), air, clear, coastal, turbid-lake"
    )
    p.add_argument("--radius-m", type=float, default=0.03, help="pipe radius (m); its diameter must fit 85 mm")
    p.add_argument("--standoff-m", type=float, default=0.45, help="eye-in-hand camera to axis distance (m)")
    p.add_argument("--refine-views", type=int, default=2, help="eye-in-hand refinement views after the first")
    p.add_argument("--calibration-dir", type=Path, default=None,
                   help="holds handeye.yaml, registration.yaml, wrist.yaml, stereo/ (default: calibrate)")  # fmt: skip
    p.add_argument("--no-record", action="store_true", help="do not write images and JSON lines")
    p.add_argument("--replay", type=Path, default=None,
                   help="replay a recorded folder (or a bag of export_ros.py trials) offline instead of running")
    p.add_argument("--view", choices=("first", "final"), default="final", help="replay: which wrist view")
    p.add_argument("--bisector", action="store_true", help="replay: Δθ from the image bisector, without K")
    p.add_argument("--work-width", type=int, default=None, help="replay: detector processing width (px)")
    add_batch_arguments(p)
    return p


def _replay(args: argparse.Namespace, batch: BatchOptions) -> int:
    if (args.replay / "metadata.yaml").is_file():  # a rosbag2 bag (export_ros.py trials): unpack it, then replay
        import tempfile

        from approach.ros_trials import import_trials_bag

        with tempfile.TemporaryDirectory() as tmp:
            import_trials_bag(args.replay, Path(tmp) / "run")
            return _replay_dir(args, Path(tmp) / "run", batch)
    return _replay_dir(args, args.replay, batch)


def _replay_dir(args: argparse.Namespace, run_dir: Path, batch: BatchOptions) -> int:
    from dataclasses import replace

    from approach.trials import replay_trials
    from detect.pipeline import DetectOptions
    from robots.paper import PAPER_TABLE_V

    detect_options = None
    if args.work_width is not None:
        detect_options = replace(DetectOptions(), work_width=args.work_width)
    rep = replay_trials(
        run_dir,
        detect_options=detect_options,
        use_K=not args.bisector,
        view=0 if args.view == "first" else -1,
        batch=batch,
    )
    print("| trial | recorded Δθ (deg) | replayed Δθ (deg) |\n| --- | --- | --- |")
    for k, (a, b) in enumerate(zip(rep.recorded_deg, rep.delta_theta_deg, strict=True)):
        print(f"| {k} | {a:.3f} | {b:.3f} |")
    print(f"\nreplayed Δθ ({args.view} view, {'bisector' if args.bisector else 'calibrated K'}): "
          f"{rep.mean_deg:.2f} ± {rep.std_deg:.2f} deg over {rep.n - rep.not_detected}/{rep.n} detected; "
          f"paper {PAPER_TABLE_V[0]:.2f} ± {PAPER_TABLE_V[1]:.2f} deg; {rep.seconds:.1f} s")  # fmt: skip
    return 0 if rep.not_detected == 0 else 1


def _batch(args: argparse.Namespace, desc: str) -> BatchOptions:
    try:
        return batch_options(args, desc)
    except ValueError as e:
        raise OperatorError(str(e)) from e


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return run_operator(lambda: _main(args))


def _main(args: argparse.Namespace) -> int:
    if args.replay is not None:
        if not args.replay.is_dir():
            raise OperatorError(f"--replay {args.replay}: no such folder (a --out of an earlier run)")
        return _replay(args, _batch(args, "replay"))
    if args.trials < 1:
        raise OperatorError(f"--trials {args.trials}: need at least 1")
    batch = _batch(args, "trials")
    for flag, v in (("--radius-m", args.radius_m), ("--standoff-m", args.standoff_m)):
        if not v > 0:
            raise OperatorError(f"{flag} {v}: need a positive length in metres")
    if args.refine_views < 0:
        raise OperatorError(f"--refine-views {args.refine_views}: need 0 or more")
    folder = OutputFolder(args.out)
    if not args.no_record:
        folder.check_writable()
    with folder:
        return _run(args, batch)


def _run(args: argparse.Namespace, batch: BatchOptions) -> int:
    from approach.calibration import load_calibration_dir
    from approach.grasp import GraspOptions
    from approach.trials import LAB_AIR, TrialsOptions, run_trials
    from robots.sim.cell import make_lab_cell

    water = LAB_AIR if args.water == "lab-air" else args.water
    cal = None
    if args.calibration_dir is not None:
        d = args.calibration_dir
        if not d.is_dir():
            raise OperatorError(f"--calibration-dir {d}: no such folder")
        cal = load_calibration_dir(d)
    opts = TrialsOptions(
        perception=args.perception,
        water=water,
        radius_m=args.radius_m,
        record=not args.no_record,
        grasp=GraspOptions(standoff_m=args.standoff_m, refine_iterations=args.refine_views),
    )
    # a factory, not a cell: every trial runs on a fresh cell of the seed, so any --workers gives the same trials
    cell = partial(make_lab_cell, water=water, radius=args.radius_m, supersample=not args.no_supersample)
    if cal is None:
        print("calibrating the simulated cell first (hand-eye, stereo pair, registration) ...", file=sys.stderr)
    rep = run_trials(cell, args.trials, cal, args.seed, args.out, opts, progress=True, batch=batch)
    if rep.calibration is not None:
        c = rep.calibration
        print(f"calibration ({c.seconds:.1f} s): hand-eye {c.handeye_mm:.2f} mm / {c.handeye_deg:.3f} deg, "
              f"registration {c.registration_mm:.2f} mm / {c.registration_deg:.3f} deg from the truth\n")  # fmt: skip
    print(rep.table_markdown)
    for t in rep.trials:
        if not t.success:
            print(f"trial {t.index}: {t.message}")
    print("\nfiles:")
    for k, v in rep.files.items():
        print(f"  {k}: {v}")
    return 0 if rep.successes == rep.n else 1


if __name__ == "__main__":
    sys.exit(main())
