#!/usr/bin/env python3
"""Write a reproducible simulated dataset (the same --seed gives the same bytes).

Presets:
  table2      965 underwater frames like the paper's Table II (304 gray target, 443 orange, 218 none),
              camera 1.8-3 m from the target, rocking like a floating support, turbid lake water.
  table2-hard table2's frames with the clutter that fools detectors on real footage, randomised per frame:
              ropes, planks, rails, fins, fish and weeds over the pipe, weed-covered or encrusted pipes,
              a dark ROV bar at an image edge, strong vignetting, letterbox bars, a burnt-in logo/timestamp.
  stereo-air  in-air stereo pairs of pipes on sand/gravel with stones, with calibration and depth truth.
  handeye     checkerboard views from reachable UR5 poses of the simulated lab cell, with robot poses.

Examples:
  python scripts/make_dataset.py table2 --out data/table2
  python scripts/make_dataset.py table2-hard --frames 300 --out /tmp/hard
  python scripts/make_dataset.py stereo-air --frames 20 --seed 3 --out /tmp/stereo
  python scripts/make_dataset.py table2 --workers 1 --out data/table2     # in this process
  python scripts/make_dataset.py table2 --ray auto --out data/table2      # on this machine's Ray cluster
An interrupted run is resumed by running the same command again. Frames are rendered on --workers processes
(default: every core) or on a Ray cluster (--ray ADDRESS) and written here in frame order: the same bytes
whichever renders them.
"""

from __future__ import annotations

import argparse
import sys

from robots.cli import OperatorParser
from robots.parallel import add_batch_arguments, batch_options
from robots.sim.dataset import DATASET_PRESETS, write_dataset


def main(argv: list[str] | None = None) -> int:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("preset", choices=sorted(DATASET_PRESETS), help="which dataset to write")
    p.add_argument("--out", required=True, help="output directory (created; resumed if it holds the same dataset)")
    p.add_argument("--frames", type=int, default=None, help="number of frames (default: the preset's size)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_batch_arguments(p)
    args = p.parse_args(argv)
    try:
        batch = batch_options(args, f"{args.preset} frames")
        s = write_dataset(
            args.out, args.preset, frames=args.frames, seed=args.seed, progress=not args.no_progress, batch=batch
        )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    counts = ", ".join(f"{k} {v}" for k, v in s.counts.items())
    rate = s.seconds / s.written if s.written else 0.0
    print(f"{s.preset}: {s.frames} frames in {s.path} ({counts})")
    print(f"wrote {s.written} frames now in {s.seconds:.1f} s ({rate:.2f} s/frame)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
