#!/usr/bin/env python
"""Evaluate the mono-camera detector on a labelled dataset: the paper's Tables I-III (Oleari et al., MARIS).

Runs detect.pipeline.detect over every frame of a dataset written by scripts/make_dataset.py (or any folder
with the same frames.jsonl), prints Tables I (ROI share), II (detection) and III (mono distance) as markdown
and CSV next to the paper's figures (Table II twice: the paper's plain scoring, where a detection anywhere on a
frame with a pipe is a hit, and on target, where it must lie on the true pipe: centroid within the true axis's
halfwidth + 3 % of the diagonal, axis within 20 deg, the rule of the real dev set's README), writes them to --out
with a PNG grid of the worst false positives and false negatives, and (unless --no-sequence) renders the Table III
rocking sequence at --sequence-range-m.

Examples:
  python scripts/make_dataset.py table2 --out data/table2
  python scripts/eval_detection.py data/table2 --out results/detection
  python scripts/eval_detection.py data/table2 --frames 100 --no-table1
  python scripts/eval_detection.py data/table2 --workers 1          # in this process
  python scripts/eval_detection.py data/table2 --ray auto           # on this machine's Ray cluster
  python scripts/eval_detection.py data/table2-hard --causes --no-table1 --no-sequence

--causes adds the table of where F is lost, by cause (detect.evaluation.causes: no candidate on the pipe, the
pipe's candidate refused and by which check, lost to a distractor ranked above it or judged after the search
ended; on a table2-hard dataset also what a detection off the pipe lies on, by rendering the frame again).

The frames run on --workers processes (default: every core) or on a Ray cluster (--ray ADDRESS); the tables are
the same bytes whichever runs them (the timing line aside).

Exit code: 0 when the targets are met (F >= 97%, 1-FPR >= 90%, mean mask IoU >= 0.7), 1 when not, 2 on bad input.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

from detect.evaluation.causes import SimLabeller, cause_table, frame_cause
from detect.evaluation.detection import (
    evaluate_dataset,
    load_dataset,
    rocking_sequence,
    save_worst_grid,
)
from detect.pipeline import DetectOptions
from robots.cli import OperatorParser, non_negative_int, positive_int
from robots.io import atomic_write_text
from robots.parallel import add_batch_arguments, batch_map, batch_options


def main(argv: list[str] | None = None) -> int:
    ap = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path, help="dataset directory with frames.jsonl (scripts/make_dataset.py)")
    ap.add_argument("--out", type=Path, default=Path("results/detection"), help="where tables and the grid go")
    ap.add_argument("--frames", type=positive_int, default=None, help="evaluate only the first N frames")
    ap.add_argument("--no-table1", action="store_true", help="skip the ROI_area/ROI_color shares (faster)")
    ap.add_argument("--no-sequence", action="store_true", help="skip the rendered Table III rocking sequence")
    ap.add_argument("--sequence-frames", type=positive_int, default=60, help="frames of the rocking sequence (5 Hz)")
    ap.add_argument("--sequence-range-m", type=float, default=1.5, help="camera-axis distance of the sequence, m")
    ap.add_argument("--sequence-water", default="air", help="water preset of the sequence (air, clear, turbid-lake)")
    ap.add_argument("--grid", type=non_negative_int, default=6, help="tiles per kind (FP, FN) in the worst-case grid")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--causes", action="store_true", help="also the table of where F is lost, by cause")
    add_batch_arguments(ap)
    args = ap.parse_args(argv)

    try:
        batch = batch_options(args, "detect", progress=False if args.no_progress else None)
        records = load_dataset(args.dataset)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.frames is not None:
        records = records[: args.frames]
    cfg = DetectOptions()
    report = evaluate_dataset(records, cfg, table1=not args.no_table1, progress=not args.no_progress, batch=batch)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"# Detection on {args.dataset} ({len(records)} frames)\n")
    print(report.markdown)
    print("\nCSV:\n")
    for name, text in (("table1", report.table1_csv), ("table2", report.table2_csv), ("table3", report.table3_csv)):
        print(text)
        atomic_write_text(args.out / f"{name}.csv", text)
    timing = ", ".join(f"{k} {v:.2f}" for k, v in report.timings_median_ms.items())
    print(f"median ms per stage (640x480, this machine): {timing}")
    md = report.markdown
    if not args.no_sequence:
        seq = rocking_sequence(args.sequence_frames, range_m=args.sequence_range_m, water=args.sequence_water)
        seq_report = evaluate_dataset(seq, cfg, table1=False, progress=not args.no_progress, batch=batch)
        title = (
            f"Table III (rendered rocking sequence, {args.sequence_frames} frames at "
            f"{args.sequence_range_m * 1e3:.0f} mm, water {args.sequence_water})"
        )
        seq_md = seq_report.table3_md.replace("Table III: mono distance camera-axis", title)
        print("\n" + seq_md + "\n")
        print(seq_report.table3_csv)
        atomic_write_text(args.out / "table3_sequence.csv", seq_report.table3_csv)
        md += "\n\n" + seq_md
    atomic_write_text(args.out / "tables.md", md + "\n")
    if args.causes:
        cause_md = _causes(args.dataset, records, cfg, batch)
        print("\n" + cause_md + "\n")
        md += "\n\n" + cause_md
    n = save_worst_grid(records, report, args.out / "worst_cases.png", cfg, n=args.grid)
    print(f"wrote {args.out / 'tables.md'}, CSVs and {args.out / 'worst_cases.png'} ({n} tiles)")
    tot = report.metrics["total"]
    ok = tot["F"] >= 97.0 and tot["1-FPR"] >= 90.0 and report.iou_mean >= 0.7
    print(
        f"targets (F >= 97 %, 1-FPR >= 90 %, IoU >= 0.7): F {tot['F']:.1f} %, 1-FPR {tot['1-FPR']:.1f} %, "
        f"IoU {report.iou_mean:.3f} -> {'met' if ok else 'NOT met'}"
    )
    on = report.metrics_on_target.get("total")
    if on is not None:
        print(f"on target: F {on['F']:.1f} %, precision {on['precision']:.1f} %, recall {on['recall']:.1f} %")
    return 0 if ok else 1


def _causes(dataset: Path, records: list, cfg: DetectOptions, batch: object) -> str:
    """The cause table (markdown) of ``records``; what detections lie on when the dataset is a table2-hard one."""
    try:
        meta = json.loads((dataset / "dataset.json").read_text())
    except (OSError, json.JSONDecodeError):
        meta = {}
    labeller = SimLabeller(int(meta["seed"])) if meta.get("preset") == "table2-hard" else None
    fn = functools.partial(frame_cause, options=cfg, labeller=labeller)
    causes = list(batch_map(fn, records, batch, label=lambda i, rec: f"frame {rec.index}"))
    return f"Where F is lost, by cause ({len(causes)} frames)\n\n" + cause_table(causes)


if __name__ == "__main__":
    sys.exit(main())
