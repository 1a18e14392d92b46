"""The main job: the whole lab scenario on the simulated cell, with a report.

    python scripts/demo.py [--seed 0] [--out seagrasp-demo] [--quick] [--workers N]

Runs camera calibration, hand-eye calibration and stereo-to-base registration, underwater mono detection
(Tables I-III), stereo pose estimation with RANSAC / PSO / DE (Fig. 7) and approach-and-grasp trials
with Δθ (Table V), all on the simulated cell, and writes report.md, report.html, the pictures and every
calibration file into --out. The per-frame work (rendering the datasets, detecting their frames) runs on
--workers processes (default: every core) or a Ray cluster (--ray); the report's figures are the same on any.
Exit code 0 when every stage succeeded, 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from approach.demo import DemoOptions, format_summary, run_demo
from robots.cli import OperatorParser, operator_message
from robots.parallel import add_batch_arguments, batch_options


def main(argv: list[str] | None = None) -> int:
    ap = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="seed of the simulated cell and of every random choice")
    ap.add_argument("--out", type=Path, default=Path("seagrasp-demo"), help="output folder (default: %(default)s)")
    ap.add_argument("--quick", action="store_true", help="small stages: a smoke run in under a minute")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_batch_arguments(ap)
    a = ap.parse_args(argv)
    try:
        batch = batch_options(a, "frames", progress=False if a.no_progress else None)
    except ValueError as e:  # --workers 0
        print(operator_message(e), file=sys.stderr)
        return 2
    result = run_demo(DemoOptions(seed=a.seed, out_dir=a.out, quick=a.quick, progress=not a.no_progress, batch=batch))
    print(format_summary(result))
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
