#!/usr/bin/env python
"""Score the mono detector on labelled real photographs: plain and on-target, as the directory's README defines.

DIR holds images/, labels.csv (file, present) and axes.csv (file, x1, y1, x2, y2, halfwidth_px: the hand-drawn
axis segment of each pipe, full-resolution px); columns are read by header name (detect/evaluation/real.py for
the layout and the scorings). detect.pipeline.detect runs with its default options on every labelled image.

- plain: a detection on a positive counts wherever it is.
- on-target: its mask centroid within halfwidth_px + 3 % of the image diagonal of a labelled axis segment and its
  axis (mean direction of the two silhouette lines) within 20 deg of the segment's; a detection elsewhere on a
  positive is a false alarm and the pipe a miss.

Prints the per-image table (angle error deg, centroid distance px) and the totals, then the totals of the
tuning and the held-out split apart (fixed by file name: within the positives and within the negatives, sorted by
name, every third one starting with the third is held out; on real-pipes-dev uw_pos_02, uw_pos_08, air_neg_05,
uw_neg_03, uw_neg_07; detector defaults are chosen on the tuning split only); writes table.md, table.csv and
contact_sheet.png (each photo with its detection and its labelled axis in magenta) to --out.

--split tune runs the tuning split alone (the held-out images are not read: use it while choosing anything);
--negatives FOLDER (repeatable) also runs every photograph of a folder with no pipe and counts its false alarms:
a table per folder of what let each through (the verifier's p, body evidence, silhouette checks) and
false_alarms.png, each drawn over its photo.

Examples:
  python scripts/eval_real.py ../shared/data/real-pipes-dev
  python scripts/eval_real.py ../shared/data/real-pipes-dev --out results/real-dev
  python scripts/eval_real.py ../shared/data/real-pipes-dev --split tune \
      --negatives ../shared/data/underwater/euvp-samples-funiegan/A

Exit code 0 after a scoring (whatever the figures), 2 on a malformed directory (one line on stderr).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from detect.evaluation.real import (
    SPLITS,
    evaluate_dir,
    evaluate_negatives,
    false_alarm_table,
    save_contact_sheet,
    save_false_alarm_sheet,
    split_report,
    table_csv,
    table_markdown,
    totals_markdown,
    write_report,
)
from detect.pipeline import Detection
from robots.cli import OperatorParser, OutputFolder, run_operator


def _parser() -> argparse.ArgumentParser:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dir", type=Path, help="directory with images/, labels.csv and axes.csv")
    p.add_argument("--out", type=Path, default=None, help="output folder (default results/real/<DIR's name>)")
    p.add_argument("--no-sheet", action="store_true", help="skip the contact sheet")
    p.add_argument("--split", choices=SPLITS, default="all",
                   help="score only this split (default all; 'tune' never reads the held-out images)")
    p.add_argument("--negatives", type=Path, action="append", default=[],
                   help="folder of photographs with no pipe whose false alarms are counted (repeatable)")
    return p


def _main(args: argparse.Namespace) -> int:
    root: Path = args.dir
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: not a directory")
    out = OutputFolder(args.out or Path("results") / "real" / root.resolve().name)
    out.check_writable()
    with out:
        n = 0

        def tick(name: str) -> None:
            nonlocal n
            n += 1
            print(f"  [{n}] {name}", file=sys.stderr, flush=True)

        labels, dets, report = evaluate_dir(root, progress=tick, split=args.split)
        which = "" if args.split == "all" else f", {args.split} split"
        title = f"Detector on {root} ({len(labels)} images{which}, default DetectOptions)"
        print(f"# {title}\n\n{table_markdown(report)}\nCSV:\n\n{table_csv(report)}")
        for split in ("tune", "held-out") if args.split == "all" else ():
            part = split_report(labels, report, split)
            print(f"## {split} split ({len(part.scores)} images)\n\n{totals_markdown(part)}")
        if args.negatives:
            print("## folders with no pipe\n\n| folder | images | false alarms | rate % | files |\n" + "|---" * 5 + "|")
        alarms: list[tuple[Path, Detection]] = []
        tables = []
        for folder in args.negatives:
            found = evaluate_negatives(folder, progress=tick)
            fa = [name for name, det in found if det.present]
            print(f"| {folder} | {len(found)} | {len(fa)} | {100 * len(fa) / len(found):.1f} | {' '.join(fa)} |")
            alarms += [(folder / name, det) for name, det in found if det.present]
            if fa:
                tables.append(f"### {folder}\n\n{false_alarm_table(found)}")
        if tables:
            print("\n## what let the false alarms through (Detection.quality)\n\n" + "\n".join(tables))
        paths = write_report(out.path, title, report)
        if alarms and not args.no_sheet:
            paths.append(save_false_alarm_sheet(out.path / "false_alarms.png", alarms))
        if not args.no_sheet:
            paths.append(save_contact_sheet(out.path / "contact_sheet.png", root, labels, dets, report))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return run_operator(lambda: _main(args))


if __name__ == "__main__":
    raise SystemExit(main())
