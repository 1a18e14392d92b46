"""Evaluation of the single-image pipeline against ground truth: the paper's Tables I-III (Oleari et al., MARIS).

A dataset is a directory with ``frames.jsonl`` (one JSON object per frame, as written by
``scripts/make_dataset.py``): ``image`` and ``mask`` (paths relative to the directory), ``intrinsics.K``
(3x3), and ``target`` with ``present``, ``kind`` (``"orange"``/``"gray"``/null) and, when present,
``cylinder_cam`` (``axis_point_m`` (3,), ``axis_dir`` (3,), ``radius_m``) in the camera frame (metres).

* Table I: mean share of the image covered by ROI_color and ROI_area, on the raw and on the pre-processed
  frame, and their ratio (paper: 9.32% / 33.18% / 3.72 raw, 9.07% / 11.98% / 1.31 pre-processed).
* Table II: TP, TN, FP, FN, precision, recall, accuracy, 1-FPR and F-measure per target colour and in total
  (paper total: precision 91.0%, recall 97.4%, accuracy 91.3%, 1-FPR 76.6%, F 94.1%), plus the mask IoU.
* Table II on target (ours): the same counts with the real dev set's on-target rule (:mod:`detect.evaluation.real`)
  applied to the truth mask: a detection on a frame with a target counts only when its mask centroid lies within
  the true axis segment's halfwidth + 3 % of the image diagonal and its axis within 20 deg of it
  (:func:`truth_axes`); a detection elsewhere (a plank beside the pipe) is a false alarm and the pipe a miss. The
  paper's scoring (the plain rows) counts it as a hit.
* Table III: mono camera-axis distance, mean and std over a sequence, and its error against the truth
  (paper: 1441 +- 169 mm over 302 frames, no ground truth).

The "known target colour" of ROI_color is calibrated from the data, as an operator would pick it from a
labelled frame: the mean colour of the true-mask pixels of the first ``calibration_frames`` frames of each
kind (raw and pre-processed separately). "Close" means within ``min(RoiOptions.color_threshold, dE / 2)``,
dE the CIELAB distance of that colour to the mean colour of the other pixels of the same frames: a pixel
nearer the target's colour than the midpoint to the water's. A fixed threshold is meaningless where the
water veils the target: on the simulated turbid lake a gray pipe is dE ~3 from the water raw (~10
pre-processed), and a 12-unit threshold then selects half the image. Distances are camera centre to axis
(the closest axis point).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from detect.enhance import enhance
from detect.evaluation.real import AxisLabel, ImageLabel, OnTargetOptions, score_image
from detect.pipeline import Detection, DetectOptions, detect, downscale, draw_detection
from detect.roi import quantize_hue, roi_area, roi_color
from robots.camera import CameraIntrinsics
from robots.frames import T_from_translation_rotvec, inv_T, make_T
from robots.io import atomic_save_figure
from robots.paper import PAPER_TABLE1, PAPER_TABLE2, PAPER_TABLE3
from robots.parallel import BatchOptions, batch_map
from robots.sim.render import render
from robots.sim.scene import Cylinder, Floor, Scene, Stone
from robots.sim.water import apply_water

__all__ = [
    "DetectionReport",
    "build_report",
    "FrameRecord",
    "FrameResult",
    "evaluate_dataset",
    "evaluate_frame",
    "load_dataset",
    "on_target",
    "rocking_sequence",
    "save_worst_grid",
    "truth_axes",
]


@dataclass(frozen=True)
class FrameRecord:
    """One labelled frame. image/mask: paths, or in-memory (H, W, 3) uint8 / (H, W) bool arrays; K: (3, 3);
    kind: "orange", "gray" or None (no target);
    axis_point, axis_dir: (3,) camera frame (m) or None; radius: m or None; index: frame number."""

    index: int
    image: Path | NDArray[np.uint8]
    mask: Path | NDArray[np.bool_] | None
    K: NDArray[np.float64]
    kind: str | None
    axis_point: NDArray[np.float64] | None = None
    axis_dir: NDArray[np.float64] | None = None
    radius: float | None = None
    time_s: float = math.nan

    @property
    def present(self) -> bool:
        return self.kind is not None

    @property
    def distance(self) -> float:
        """True camera-axis distance (m), nan without a target."""
        if self.axis_point is None or self.axis_dir is None:
            return math.nan
        a = self.axis_dir / np.linalg.norm(self.axis_dir)
        return float(np.linalg.norm(self.axis_point - (self.axis_point @ a) * a))


@dataclass(frozen=True)
class FrameResult:
    """Per-frame outcome. iou: mask IoU (nan unless both present); distance, distance_true: m (nan if none);
    roi_*: shares of the image (0..1) of ROI_area / ROI_color, raw and pre-processed (nan if not computed);
    on_target: on a frame with a target and a truth mask, whether the detection lies on it (module doc; False when
    nothing was detected), else None."""

    index: int
    kind: str | None
    present: bool
    detected: bool
    iou: float
    distance: float
    distance_true: float
    score: float
    timings_ms: dict[str, float]
    roi_area_raw: float = math.nan
    roi_color_raw: float = math.nan
    roi_area_pre: float = math.nan
    roi_color_pre: float = math.nan
    on_target: bool | None = None

    @property
    def outcome(self) -> str:
        return ("T" if self.detected == self.present else "F") + ("P" if self.detected else "N")


@dataclass(frozen=True)
class DetectionReport:
    """Result of :func:`evaluate_dataset`: the per-frame results and the three tables as markdown and CSV.

    counts: {"orange"/"gray"/"total": {"TP", "TN", "FP", "FN"}}; metrics: {row: {"precision", "recall",
    "accuracy", "1-FPR", "F"}} in %; iou_mean, iou_median: over true positives. counts_on_target,
    metrics_on_target: the same rows scored on target (module doc; TP: detections on the pipe, FP: the negatives'
    false alarms plus detections off the pipe, FN: frames with a target and no detection on it), empty when a
    detected frame with a target has no truth mask.
    """

    frames: tuple[FrameResult, ...]
    table1_md: str
    table2_md: str
    table3_md: str
    table1_csv: str
    table2_csv: str
    table3_csv: str
    counts: dict[str, dict[str, int]]
    metrics: dict[str, dict[str, float]]
    iou_mean: float
    iou_median: float
    timings_median_ms: dict[str, float] = field(default_factory=dict)
    counts_on_target: dict[str, dict[str, int]] = field(default_factory=dict)
    metrics_on_target: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def markdown(self) -> str:
        return "\n\n".join([self.table1_md, self.table2_md, self.table3_md])


# ------------------------------------------------------------------------------------------------- loading


def load_dataset(dataset_dir: str | os.PathLike[str]) -> list[FrameRecord]:
    """Read ``frames.jsonl`` of a dataset directory (module doc) into :class:`FrameRecord` s, sorted by index.

    Raises ``ValueError`` when the directory has no ``frames.jsonl`` or a line lacks a field.
    """
    root = Path(dataset_dir)
    path = root / "frames.jsonl"
    if not path.is_file():
        raise ValueError(
            f"{root} has no frames.jsonl: write a dataset with `python scripts/make_dataset.py table2 --out {root}`"
        )
    out: list[FrameRecord] = []
    for n, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            tgt = rec.get("target", {}) or {}
            present = bool(tgt.get("present", False))
            cyl = tgt.get("cylinder_cam") if present else None
            out.append(
                FrameRecord(
                    index=int(rec.get("index", n)),
                    image=root / rec["image"],
                    mask=(root / rec["mask"]) if rec.get("mask") else None,
                    K=np.asarray(rec["intrinsics"]["K"], dtype=np.float64),
                    kind=(tgt.get("kind") or "target") if present else None,
                    axis_point=None if cyl is None else np.asarray(cyl["axis_point_m"], dtype=np.float64),
                    axis_dir=None if cyl is None else np.asarray(cyl["axis_dir"], dtype=np.float64),
                    radius=None if cyl is None else float(cyl["radius_m"]),
                    time_s=float(rec.get("time_s", math.nan)),
                )
            )
        except (KeyError, TypeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}:{n + 1}: malformed frame record ({exc!r})") from exc
    return sorted(out, key=lambda r: r.index)


def truth_axes(mask: NDArray[np.bool_], join_px: int = 3, min_pixels: int = 20) -> tuple[AxisLabel, ...]:
    """The axis segments of the targets in a truth mask, as the real dev set labels them by hand: per piece of
    the (H, W) bool mask (pieces closer than ``join_px`` px joined: a thin occluder does not split a pipe), its
    principal axis through the pixels' mean, from the smallest to the largest projection of a pixel on it, and a
    halfwidth of pixel count / (2 x that length) px. Pieces of fewer than ``min_pixels`` pixels are left out."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W) bool, got shape {mask.shape}")
    k = 2 * join_px + 1
    n, comp = cv2.connectedComponents(cv2.dilate(mask.view(np.uint8), np.ones((k, k), np.uint8)))
    out = []
    for i in range(1, n):
        vs, us = np.nonzero(mask & (comp == i))
        if len(us) < min_pixels:
            continue
        P = np.stack([us, vs], 1).astype(np.float64)
        c = P.mean(axis=0)
        d = np.linalg.eigh((P - c).T @ (P - c))[1][:, -1]  # the direction of largest spread
        t = (P - c) @ d
        length = max(float(t.max() - t.min()), 1.0)
        a, b = c + t.min() * d, c + t.max() * d
        out.append(AxisLabel((float(a[0]), float(a[1])), (float(b[0]), float(b[1])), len(us) / (2.0 * length)))
    return tuple(out)


def on_target(det: Detection, mask: NDArray[np.bool_], options: OnTargetOptions | None = None) -> bool:
    """Whether a detection lies on a target of the truth mask (H, W) bool: the real dev set's rule
    (:func:`detect.evaluation.real.score_image`) against :func:`truth_axes`; False when nothing was detected or
    the mask holds no target."""
    axes = truth_axes(mask)
    if not det.present or not axes:
        return False
    H, W = mask.shape
    return bool(score_image(ImageLabel("", True, axes), det, (W, H), options).on_target)


def _read(rec: FrameRecord) -> tuple[NDArray[np.uint8], NDArray[np.bool_] | None]:
    if isinstance(rec.image, np.ndarray):
        return rec.image, (None if rec.mask is None else np.asarray(rec.mask, dtype=bool))
    img = cv2.imread(str(rec.image), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"cannot read image {rec.image}")
    mask = None
    if rec.mask is not None:
        m = cv2.imread(str(rec.mask), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise ValueError(f"cannot read mask {rec.mask}")
        mask = m > 127
    return img, mask


# ---------------------------------------------------------------------------------------------- evaluation


def _work(image: NDArray[np.uint8], cfg: DetectOptions) -> NDArray[np.uint8]:
    return downscale(image, cfg.work_width)  # the pipeline's working image


def _calibration_means(
    records: Sequence[FrameRecord], cfg: DetectOptions, n: int
) -> dict[str, tuple[NDArray[np.float64], ...]]:
    """Per kind, over its first ``n`` frames: mean BGR of the true-mask pixels raw, pre-processed, then of the
    other pixels (the background) raw, pre-processed; each (3,)."""
    sums: dict[str, list[list[NDArray]]] = {}
    for rec in records:
        if rec.kind is None or rec.mask is None or len(sums.get(rec.kind, [[]])[0]) >= n:
            continue
        img, mask = _read(rec)
        work = _work(img, cfg)
        m = cv2.resize(mask.view(np.uint8), (work.shape[1], work.shape[0]), interpolation=cv2.INTER_NEAREST) > 0
        if not m.any() or m.all():
            continue
        pre = enhance(work, cfg.enhance)
        acc = sums.setdefault(rec.kind, [[], [], [], []])
        for i, x in enumerate((work[m], pre[m], work[~m], pre[~m])):
            acc[i].append(x.mean(axis=0))
    return {k: tuple(np.mean(a, axis=0) for a in v) for k, v in sums.items()}


def _delta_e(bgr1: NDArray, bgr2: NDArray) -> float:
    """CIELAB distance (OpenCV 8-bit scale, as :func:`detect.roi.roi_color`) between two (3,) BGR colours."""
    px = np.clip(np.rint(np.stack([bgr1, bgr2])), 0, 255).astype(np.uint8).reshape(2, 1, 3)
    lab = cv2.cvtColor(px, cv2.COLOR_BGR2LAB).reshape(2, 3).astype(np.float64)
    return float(np.linalg.norm(lab[0] - lab[1]))


def _table1_note(
    results: Sequence[FrameResult], means: dict[str, tuple[NDArray, ...]], thresholds: dict[str, tuple[float, float]]
) -> str:
    """Per-kind Table I shares, how far each calibrated target colour lies from the mean background colour
    (dE) and the ROI_color thresholds used (raw, pre-processed)."""
    rows = []
    for kind in sorted(means):
        t_raw, t_pre, b_raw, b_pre = means[kind]
        rs = [r for r in results if r.kind == kind and np.isfinite(r.roi_color_raw)]
        if not rs:
            continue
        shares = [100 * float(np.mean([getattr(r, a) for r in rs])) for a in ("roi_color_raw", "roi_area_raw")]
        shares += [100 * float(np.mean([getattr(r, a) for r in rs])) for a in ("roi_color_pre", "roi_area_pre")]
        rows.append(
            [kind, len(rs)]
            + [_f(x, 2) for x in shares]
            + [_f(_delta_e(t_raw, b_raw)), _f(_delta_e(t_pre, b_pre))]
            + [_f(x) for x in thresholds[kind]]
        )
    head = ["target", "frames", "color % raw", "area % raw", "color % pre", "area % pre"]
    head += ["target-background dE raw", "dE pre", "threshold raw", "threshold pre"]
    return (
        "Table I per target colour (dE: CIELAB distance of the calibrated target colour to the mean background)\n\n"
        + _md(head, rows)
    )


def evaluate_dataset(
    dataset: str | os.PathLike[str] | Sequence[FrameRecord],
    config: DetectOptions | None = None,
    *,
    table1: bool = True,
    calibration_frames: int = 20,
    progress: bool | None = None,
    max_frames: int | None = None,
    batch: BatchOptions | None = None,
) -> DetectionReport:
    """Run :func:`detect.pipeline.detect` over a dataset (a directory or loaded records) and build Tables I-III.

    config: pipeline settings (radius and K are taken per frame from the records for the mono pose).
    table1: also compute ROI_area / ROI_color shares raw and pre-processed (about 2 ms per frame more).
    progress: tqdm bar on stderr (default: when stderr is a TTY). batch: where the frames run
    (:func:`robots.parallel.batch_map`; default in this process); the report is the same with any workers.
    Returns a :class:`DetectionReport`.
    """
    records = load_dataset(dataset) if isinstance(dataset, str | os.PathLike) else list(dataset)
    if max_frames is not None:
        records = records[:max_frames]
    if not records:
        raise ValueError("the dataset has no frames")
    cfg = config or DetectOptions()
    cfg = replace(cfg, compute_roi=False)
    means = _calibration_means(records, cfg, calibration_frames) if table1 else {}
    thresholds = _colour_thresholds(means, cfg.roi.color_threshold)
    colours = {k: (v[0], v[1]) for k, v in means.items()}
    task = partial(evaluate_frame, cfg=cfg, table1=table1, colours=colours, thresholds=thresholds)
    opt = replace(batch or BatchOptions(workers=1), progress=progress, desc="detect")
    results = list(batch_map(task, records, opt, label=lambda _i, rec: f"frame {rec.index}"))
    report = build_report(results)
    if means:
        note = _table1_note(results, means, thresholds)
        report = replace(report, table1_md=report.table1_md + "\n\n" + note)
    return report


def evaluate_frame(
    rec: FrameRecord,
    *,
    cfg: DetectOptions,
    table1: bool,
    colours: dict[str, tuple[NDArray, NDArray]],
    thresholds: dict[str, tuple[float, float]],
) -> FrameResult:
    """One frame of :func:`evaluate_dataset`: detect, score against the record's truth (a batch item).

    cfg: the pipeline settings (K and radius are the record's); table1: also the ROI shares, with the
    calibrated target ``colours`` (raw, pre-processed BGR per kind) and their ``thresholds``.
    """
    img, mask = _read(rec)
    fcfg = replace(cfg, K=rec.K, radius=rec.radius) if rec.radius is not None else replace(cfg, K=None, radius=None)
    det = detect(img, fcfg)
    iou = math.nan
    if det.present and mask is not None and rec.present:
        union = np.count_nonzero(det.mask | mask)
        iou = float(np.count_nonzero(det.mask & mask) / union) if union else 0.0
    on = on_target(det, mask) if rec.present and mask is not None else None
    rois = {}
    if table1 and rec.kind in colours:
        rois = _roi_shares(img, cfg, colours[rec.kind], thresholds[rec.kind])
    return FrameResult(
        index=rec.index,
        kind=rec.kind,
        present=rec.present,
        detected=det.present,
        iou=iou,
        distance=det.mono.distance if det.mono is not None else math.nan,
        distance_true=rec.distance,
        score=det.score,
        timings_ms=dict(det.timings_ms),
        **rois,
        on_target=on,
    )


def _colour_thresholds(means: dict[str, tuple[NDArray, ...]], limit: float) -> dict[str, tuple[float, float]]:
    """Per kind, the (raw, pre-processed) ROI_color threshold: half the target-background CIELAB distance,
    at most ``limit`` (module doc)."""
    return {
        k: (min(limit, 0.5 * _delta_e(v[0], v[2])), min(limit, 0.5 * _delta_e(v[1], v[3]))) for k, v in means.items()
    }


def _roi_shares(
    image: NDArray[np.uint8], cfg: DetectOptions, colour: tuple[NDArray, NDArray], threshold: tuple[float, float]
) -> dict[str, float]:
    work = _work(image, cfg)
    pre = enhance(work, cfg.enhance)
    out = {}
    for name, img, c, th in (("raw", work, colour[0], threshold[0]), ("pre", pre, colour[1], threshold[1])):
        levels = quantize_hue(img, cfg.roi.hue_levels)
        area = roi_area(levels, cfg.roi.hue_levels, cfg.roi.max_fraction, cfg.roi.min_pixels)
        col = roi_color(img, np.clip(np.rint(c), 0, 255).astype(np.uint8), th)
        out[f"roi_area_{name}"] = float(area.mean())
        out[f"roi_color_{name}"] = float(col.mean())
    return out


def _rates(c: dict[str, int]) -> dict[str, float]:
    tp, tn, fp, fn = c["TP"], c["TN"], c["FP"], c["FN"]

    def pct(a: float, b: float) -> float:
        return 100.0 * a / b if b else math.nan

    p, r = pct(tp, tp + fp), pct(tp, tp + fn)
    f = 2 * p * r / (p + r) if (p + r) > 0 else math.nan
    return {"precision": p, "recall": r, "accuracy": pct(tp + tn, tp + tn + fp + fn), "1-FPR": pct(tn, tn + fp), "F": f}


def _md(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(x) for x in row) + " |" for row in rows]
    return "\n".join(lines)


def _csv(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def _f(x: float, nd: int = 1) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def build_report(results: Sequence[FrameResult]) -> DetectionReport:
    """Tables I-III from per-frame results (see the module doc for the paper's figures they sit beside)."""
    results = tuple(results)
    # Table I
    t1_rows = []
    for name, label in (("raw", "without pre-processing"), ("pre", "with pre-processing")):
        col = np.array([getattr(r, f"roi_color_{name}") for r in results], dtype=float)
        area = np.array([getattr(r, f"roi_area_{name}") for r in results], dtype=float)
        ok = np.isfinite(col) & np.isfinite(area)
        mc, ma = (100 * float(np.mean(col[ok])), 100 * float(np.mean(area[ok]))) if ok.any() else (math.nan,) * 2
        paper = PAPER_TABLE1[name]
        t1_rows.append(
            [label, _f(mc, 2), _f(ma, 2), _f(ma / mc if mc else math.nan, 2), int(ok.sum())]
            + [f"{paper[0]:.2f}", f"{paper[1]:.2f}", f"{paper[2]:.2f}"]
        )
    t1_head = ["", "ROI_color %", "ROI_area %", "area/color", "frames", "paper color %", "paper area %", "paper ratio"]
    # Table II
    kinds = sorted({r.kind for r in results if r.kind is not None})
    negatives = [r for r in results if not r.present]
    neg = {"TN": sum(not r.detected for r in negatives), "FP": sum(r.detected for r in negatives)}
    counts: dict[str, dict[str, int]] = {}
    for k in kinds:
        pos = [r for r in results if r.kind == k]
        counts[k] = {"TP": sum(r.detected for r in pos), "FN": sum(not r.detected for r in pos), **neg}
    counts["total"] = {
        "TP": sum(c["TP"] for k, c in counts.items() if k in kinds),
        "FN": sum(c["FN"] for k, c in counts.items() if k in kinds),
        **neg,
    }
    metrics = {k: _rates(c) for k, c in counts.items()}
    ious = np.array([r.iou for r in results if r.present and r.detected and np.isfinite(r.iou)])
    t2_head = ["target", "TP", "TN", "FP", "FN", "precision %", "recall %", "accuracy %", "1-FPR %", "F %", "mask IoU"]
    t2_rows = []
    for k, c in counts.items():
        m = metrics[k]
        sel = [r.iou for r in results if (k == "total" or r.kind == k) and r.detected and np.isfinite(r.iou)]
        t2_rows.append(
            [k, c["TP"], c["TN"], c["FP"], c["FN"]]
            + [_f(m[x]) for x in ("precision", "recall", "accuracy", "1-FPR", "F")]
            + [_f(float(np.mean(sel)) if sel else math.nan, 3)]
        )
    counts_on, metrics_on = _on_target_counts(results, kinds, neg)
    for k, c in counts_on.items():
        m = metrics_on[k]
        sel = [r.iou for r in results if (k == "total" or r.kind == k) and r.on_target and np.isfinite(r.iou)]
        t2_rows.append(
            [f"{k} on target", c["TP"], c["TN"], c["FP"], c["FN"]]
            + [_f(m[x]) for x in ("precision", "recall", "accuracy", "1-FPR", "F")]
            + [_f(float(np.mean(sel)) if sel else math.nan, 3)]
        )
    p = PAPER_TABLE2
    t2_rows.append(["paper total", "", "", "", "", p["precision"], p["recall"], p["accuracy"], p["1-FPR"], p["F"], ""])
    # Table III
    with_pose = [r for r in results if np.isfinite(r.distance)]
    d = np.array([r.distance for r in with_pose]) * 1e3
    dt = np.array([r.distance_true for r in with_pose]) * 1e3
    err = d - dt
    rel = 100 * np.abs(err) / dt if len(dt) else np.array([])
    t3_head = ["", "frames", "mean mm", "std mm", "truth mean mm", "error mean mm", "error std mm", "median |error| %"]
    t3_rows = [
        [
            "ours",
            len(with_pose),
            _f(float(d.mean()) if len(d) else math.nan, 0),
            _f(float(d.std()) if len(d) else math.nan, 0),
            _f(float(dt.mean()) if len(dt) else math.nan, 0),
            _f(float(err.mean()) if len(err) else math.nan, 0),
            _f(float(err.std()) if len(err) else math.nan, 0),
            _f(float(np.median(rel)) if len(rel) else math.nan, 2),
        ],
        ["paper", PAPER_TABLE3["frames"], PAPER_TABLE3["mean_mm"], PAPER_TABLE3["std_mm"], "n/a", "n/a", "n/a", "n/a"],
    ]
    stages = sorted({k for r in results for k in r.timings_ms})
    timings = {k: float(np.median([r.timings_ms.get(k, math.nan) for r in results])) for k in stages}
    return DetectionReport(
        frames=results,
        table1_md="Table I: ROI pixel share (mean over frames with a target)\n\n" + _md(t1_head, t1_rows),
        table2_md="Table II: detection (negatives are the frames without a target, shared by every row; \"on target\": "
        "a detection off the true pipe is a false alarm and a miss)\n\n"
        + _md(t2_head, t2_rows),
        table3_md="Table III: mono distance camera-axis\n\n" + _md(t3_head, t3_rows),
        table1_csv=_csv(t1_head, t1_rows),
        table2_csv=_csv(t2_head, t2_rows),
        table3_csv=_csv(t3_head, t3_rows),
        counts=counts,
        metrics=metrics,
        iou_mean=float(ious.mean()) if len(ious) else math.nan,
        iou_median=float(np.median(ious)) if len(ious) else math.nan,
        timings_median_ms=timings,
        counts_on_target=counts_on,
        metrics_on_target=metrics_on,
    )


def _on_target_counts(
    results: Sequence[FrameResult], kinds: Sequence[str], neg: dict[str, int]
) -> tuple[dict[str, dict[str, int]], dict[str, dict[str, float]]]:
    """Table II's counts and rates on target (module doc): empty when a detected frame with a target was not
    scored on target (no truth mask)."""
    if any(r.present and r.detected and r.on_target is None for r in results):
        return {}, {}
    counts: dict[str, dict[str, int]] = {}
    for k in (*kinds, "total"):
        pos = [r for r in results if r.present and (k == "total" or r.kind == k)]
        on = sum(bool(r.on_target) for r in pos)
        off = sum(r.detected and not r.on_target for r in pos)
        counts[k] = {"TP": on, "TN": neg["TN"], "FP": neg["FP"] + off, "FN": len(pos) - on}
    metrics = {k: _rates(c) for k, c in counts.items()}
    n_neg = neg["TN"] + neg["FP"]
    for k, m in metrics.items():
        # An off-target detection is both a false alarm and a miss: accuracy is per frame (on target or correctly
        # empty), and 1-FPR stays the negatives' (the off-target detections are not frames without a target).
        frames = n_neg + counts[k]["TP"] + counts[k]["FN"]
        m["accuracy"] = 100.0 * (counts[k]["TP"] + neg["TN"]) / frames if frames else math.nan
        m["1-FPR"] = 100.0 * neg["TN"] / n_neg if n_neg else math.nan
    return counts, metrics


# ------------------------------------------------------------------------------------------------- output


def save_worst_grid(
    records: Sequence[FrameRecord],
    report: DetectionReport,
    path: str | os.PathLike[str],
    config: DetectOptions | None = None,
    n: int = 6,
) -> int:
    """PNG grid of the worst false positives (highest score) and false negatives (largest missed target),
    each with the detection overlay and the true mask outline (yellow). Returns the number of tiles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = config or DetectOptions()
    by_index = {r.index: r for r in records}
    fps = sorted((r for r in report.frames if r.outcome == "FP"), key=lambda r: -r.score)[:n]
    fns = [r for r in report.frames if r.outcome == "FN"]
    bad_tp = sorted((r for r in report.frames if r.outcome == "TP" and r.iou < 0.5), key=lambda r: r.iou)
    areas = {}
    for r in fns:
        _, m = _read(by_index[r.index])
        areas[r.index] = int(m.sum()) if m is not None else 0
    fns = sorted(fns, key=lambda r: -areas[r.index])[:n]
    tiles = (
        [("FP", r) for r in fps]
        + [("FN", r) for r in fns]
        + [("TP, IoU<0.5", r) for r in bad_tp[: max(0, n - len(fns))]]
    )
    cols = 3
    rows = max(1, math.ceil(len(tiles) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (what, r) in zip(axes.ravel(), tiles, strict=False):
        rec = by_index[r.index]
        img, mask = _read(rec)
        fcfg = replace(cfg, K=rec.K, radius=rec.radius) if rec.radius is not None else replace(cfg, K=None, radius=None)
        over = draw_detection(img, detect(img, fcfg))
        if mask is not None and mask.any():
            contours, _ = cv2.findContours(mask.view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(over, contours, -1, (0, 255, 255), 1)
        ax.imshow(over[:, :, ::-1])
        ax.set_title(f"{what}: frame {r.index} ({r.kind or 'no target'})", fontsize=9)
    if not tiles:
        axes[0, 0].text(0.5, 0.5, "no false positives or negatives", ha="center", va="center")
    fig.tight_layout()
    try:
        atomic_save_figure(fig, path, dpi=90)
    finally:
        plt.close(fig)
    return len(tiles)


def rocking_sequence(
    n: int = 60,
    *,
    range_m: float = 1.5,
    kind: str | None = "orange",
    water: str = "turbid-lake",
    radius: float = 0.06,
    length: float = 0.8,
    seed: int = 0,
) -> list[FrameRecord]:
    """The Table III setting: one pipe on the seabed seen by a camera on a floating support, rocking in roll
    and pitch (4 and 3 deg, 5 s period, 5 Hz capture, as the simulator's ``table2`` preset) at ``range_m``
    from the axis; rendered in memory with the simulator (``robots.sim``) and ``water``. Returns records
    with in-memory images and exact truth. ``kind=None`` renders the same seabed and stones without the
    pipe (negatives). Three stones lie beside the pipe as distractors."""

    g = np.random.default_rng(seed)
    K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])

    intr = CameraIntrinsics(K, 640, 480)
    cyl = Cylinder.on_floor(0.0, 0.0, 0.3, kind=kind or "orange", radius=radius, length=length, seed=1)
    stones = tuple(
        Stone(make_T(np.eye(3), [x, y, 0.02]), (0.06, 0.04, 0.03), (90.0, 100.0, 110.0), seed=j)
        for j, (x, y) in enumerate([(0.35, 0.25), (-0.4, -0.2), (0.1, -0.45)])
    )
    floor = Floor(texture="seabed", seed=1, color_bgr=(95.0, 145.0, 155.0))
    scene = Scene(floor=floor, cylinders=(cyl,) if kind else (), distractors=stones)
    # Camera above the pipe's centre, 55 deg elevation, looking at it, at range_m from the axis.
    el = math.radians(55.0)
    side = np.cross([0.0, 0.0, 1.0], cyl.axis_dir)
    side /= np.linalg.norm(side)
    eye = cyl.axis_point + range_m * (math.cos(el) * side + math.sin(el) * np.array([0.0, 0.0, 1.0]))
    z = cyl.axis_point - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T0 = make_T(np.stack([x, np.cross(z, x), z], axis=1), eye)
    out = []
    w = 2 * math.pi / 5.0
    for i in range(n):
        t = 0.2 * i
        rock = [math.radians(4.0) * math.sin(w * t), math.radians(3.0) * math.sin(1.37 * w * t + 1.0), 0.0]
        T = T0 @ T_from_translation_rotvec(np.zeros(3), rock)
        r = render(scene, intr, T)
        img = apply_water(r.image, r.depth, water, g, K=K)
        T_cam_base = inv_T(T)
        p = T_cam_base[:3, :3] @ cyl.axis_point + T_cam_base[:3, 3]
        a = T_cam_base[:3, :3] @ cyl.axis_dir
        if kind is None:
            out.append(FrameRecord(i, img, r.target_mask, K, None, time_s=t))
        else:
            out.append(FrameRecord(i, img, r.target_mask, K, kind, p, a, radius, t))
    return out


def detections_for(records: Sequence[FrameRecord], config: DetectOptions | None = None) -> list[Detection]:
    """Detections of a few records (for demos and tests)."""
    cfg = config or DetectOptions()
    out = []
    for rec in records:
        img, _ = _read(rec)
        fcfg = replace(cfg, K=rec.K, radius=rec.radius) if rec.radius is not None else replace(cfg, K=None, radius=None)
        out.append(detect(img, fcfg))
    return out
