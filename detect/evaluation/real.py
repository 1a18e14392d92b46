"""Harness: the mono detector scored on labelled real photographs (a ``real-pipes-dev``-style directory).

Layout of ``DIR`` (its ``README.md`` defines the scorings; any directory in the same layout is scored alike):

- ``images/``: the photographs.
- ``labels.csv``: one row per image; columns (by header name) ``file`` and ``present`` (1 or 0); others ignored.
- ``axes.csv``: one row per labelled pipe; columns ``file``, ``x1``, ``y1``, ``x2``, ``y2`` (the hand-drawn
  axis segment, full-resolution pixels) and ``halfwidth_px`` (its rough apparent half-width); ``angle_deg``,
  when there, must agree with the segment to :data:`ANGLE_COLUMN_TOL_DEG`. Every positive has at least one
  row, no negative has any.

Two scorings (the README's, verbatim in effect):

- **plain**: a detection on a positive image is a true positive wherever it is; one on a negative is a false
  alarm.
- **on-target**: a detection on a positive counts only if it lies on a labelled pipe: the centroid of its mask
  lies within ``halfwidth_px + 3 %`` of the image diagonal of a labelled axis *segment*, and its axis (the mean
  direction of its two silhouette lines) is within 20 deg of that segment's. A detection elsewhere on a
  positive is a false alarm and the pipe a miss (it counts twice).

Angles are degrees from the image x axis with v pointing down, in [0, 180) (``atan2(dv, du) mod 180``);
differences wrap at 180 deg. Pixels are ``(u, v)`` = (col, row).

Tuning and held-out splits (:func:`split_of`), fixed by file name before any tuning: the positives and the
negatives each sorted by file name, every third one starting with the third (sorted index 2, 5, 8, ...) is
**held out**, the rest is the **tuning** split. On ``real-pipes-dev`` that holds out ``uw_pos_02``, ``uw_pos_08``,
``air_neg_05``, ``uw_neg_03`` and ``uw_neg_07`` (2 of the 8 positives, 3 of the 11 negatives); detector
defaults may be chosen on the tuning split only, and the held-out figures are reported separately.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from detect.pipeline import Detection, DetectOptions, detect, draw_detection
from robots.io import atomic_write_png, atomic_write_text

__all__ = [
    "ANGLE_COLUMN_TOL_DEG",
    "AxisLabel",
    "ImageLabel",
    "ImageScore",
    "OnTargetOptions",
    "RealReport",
    "angle_diff_deg",
    "detection_axis_deg",
    "SPLITS",
    "evaluate_dir",
    "evaluate_negatives",
    "false_alarm_table",
    "negative_images",
    "load_labels",
    "mask_centroid",
    "point_segment_distance",
    "save_contact_sheet",
    "save_false_alarm_sheet",
    "score_image",
    "split_of",
    "split_report",
    "summarize",
    "write_report",
]

ANGLE_COLUMN_TOL_DEG = 2.0
"""deg, how far an ``angle_deg`` column may disagree with its segment (the labels are rounded to 0.1 deg)."""


@dataclass(frozen=True)
class OnTargetOptions:
    """The on-target test of the dataset README (its values: "paper" does not apply; they are the README's)."""

    diag_fraction: float = 0.03  # of the image diagonal, added to the segment's halfwidth_px (README)
    max_angle_deg: float = 20.0  # deg, detection axis vs segment (README)


@dataclass(frozen=True)
class AxisLabel:
    """One hand-drawn pipe axis: segment ends ``p1``, ``p2`` (2,) px (u, v), ``halfwidth_px`` px."""

    p1: tuple[float, float]
    p2: tuple[float, float]
    halfwidth_px: float

    @property
    def angle_deg(self) -> float:
        """deg in [0, 180), from the image x axis, v down."""
        return float(math.degrees(math.atan2(self.p2[1] - self.p1[1], self.p2[0] - self.p1[0])) % 180.0)


@dataclass(frozen=True)
class ImageLabel:
    """One image's label: its file name (in ``images/``), whether a pipe is present, its axes (empty if not)."""

    file: str
    present: bool
    axes: tuple[AxisLabel, ...] = ()


@dataclass(frozen=True)
class ImageScore:
    """One image scored. Distances px, angles deg; nan where they do not apply.

    ``on_target`` is None on a negative; ``centroid_px`` and ``angle_err_deg`` refer to the matched axis (the
    nearest one when none matches); ``outcome`` is one of "on-target", "off-target" (positive, detection off the
    pipe: a false alarm and a miss), "miss", "false alarm" (negative), "correct empty".
    """

    file: str
    present: bool
    detected: bool
    on_target: bool | None
    angle_err_deg: float
    centroid_px: float
    score: float
    width: int
    height: int

    @property
    def outcome(self) -> str:
        if self.present:
            return "on-target" if self.on_target else ("off-target" if self.detected else "miss")
        return "false alarm" if self.detected else "correct empty"


# ------------------------------------------------------------------------------------------------ labels
def _need(row: dict[str, str], col: str, where: str) -> str:
    v = row.get(col)
    if v is None or not v.strip():
        raise ValueError(f"{where}: empty '{col}'")
    return v.strip()


def _number(row: dict[str, str], col: str, where: str) -> float:
    text = _need(row, col, where)
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{where}: '{col}' is not a number: {text!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{where}: '{col}' is not finite: {text!r}")
    return v


def _rows(path: Path, columns: Sequence[str]) -> list[tuple[str, dict[str, str]]]:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (the directory needs images/, labels.csv and axes.csv)")
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        header = [h.strip() for h in reader.fieldnames or []]
        missing = [c for c in columns if c not in header]
        if missing:
            raise ValueError(f"{path}: missing column(s) {', '.join(missing)} (header: {', '.join(header) or 'none'})")
        reader.fieldnames = header
        rows = []
        for row in reader:
            if any((v or "").strip() for v in row.values()):  # blank lines are not rows
                rows.append((f"{path.name} line {reader.line_num}", row))
        return rows


def load_labels(root: str | os.PathLike[str]) -> list[ImageLabel]:
    """The labels of a directory (module doc for the layout), in ``labels.csv`` order.

    Raises
    ------
    FileNotFoundError
        ``labels.csv``, ``axes.csv`` or a labelled image missing.
    ValueError
        A missing column, an empty or unparsable cell, ``present`` not 0/1, a file labelled twice, an axis row for
        an unlabelled file or a negative, a positive without an axis, a zero-length segment, a halfwidth <= 0, or
        an ``angle_deg`` that disagrees with its segment.
    """
    root = Path(root)
    present: dict[str, bool] = {}
    for where, row in _rows(root / "labels.csv", ("file", "present")):
        name, flag = _need(row, "file", where), _need(row, "present", where)
        if flag not in ("0", "1"):
            raise ValueError(f"{where}: 'present' must be 0 or 1, got {flag!r}")
        if name in present:
            raise ValueError(f"{where}: {name} is labelled twice")
        if not (root / "images" / name).is_file():
            raise FileNotFoundError(f"{where}: image {root / 'images' / name} not found")
        present[name] = flag == "1"
    axes: dict[str, list[AxisLabel]] = {}
    for where, row in _rows(root / "axes.csv", ("file", "x1", "y1", "x2", "y2", "halfwidth_px")):
        name = _need(row, "file", where)
        if name not in present:
            raise ValueError(f"{where}: {name} is not in labels.csv")
        if not present[name]:
            raise ValueError(f"{where}: {name} is labelled present=0 but has an axis")
        x1, y1, x2, y2 = (_number(row, c, where) for c in ("x1", "y1", "x2", "y2"))
        hw = _number(row, "halfwidth_px", where)
        if hw <= 0:
            raise ValueError(f"{where}: halfwidth_px must be > 0, got {hw}")
        if math.hypot(x2 - x1, y2 - y1) < 1.0:
            raise ValueError(f"{where}: the axis segment has zero length")
        ax = AxisLabel((x1, y1), (x2, y2), hw)
        if (row.get("angle_deg") or "").strip():
            stated = _number(row, "angle_deg", where)
            if angle_diff_deg(stated, ax.angle_deg) > ANGLE_COLUMN_TOL_DEG:
                raise ValueError(f"{where}: angle_deg {stated} disagrees with its segment ({ax.angle_deg:.1f} deg)")
        axes.setdefault(name, []).append(ax)
    for name, pos in present.items():
        if pos and name not in axes:
            raise ValueError(f"axes.csv: positive {name} has no axis row (the on-target scoring needs one)")
    return [ImageLabel(name, pos, tuple(axes.get(name, ()))) for name, pos in present.items()]


SPLITS = ("all", "tune", "held-out")
"""The splits :func:`split_report` knows: every image, the tuning split, the held-out split."""


def split_of(labels: Sequence[ImageLabel]) -> dict[str, str]:
    """``{file: "tune" | "held-out"}`` (module doc): within the positives and within the negatives, sorted by file
    name, sorted index 2, 5, 8, ... is held out. Depends on the file names and the present flags only."""
    out: dict[str, str] = {}
    for present in (True, False):
        names = sorted(lab.file for lab in labels if lab.present == present)
        for i, name in enumerate(names):
            out[name] = "held-out" if i % 3 == 2 else "tune"
    return out


# ------------------------------------------------------------------------------------------------ geometry
def point_segment_distance(p: ArrayLike, a: ArrayLike, b: ArrayLike) -> float:
    """px, Euclidean distance from point ``p`` (2,) to the segment ``a``-``b`` (2,) (its nearer end beyond them)."""
    p, a, b = (np.asarray(x, dtype=np.float64) for x in (p, a, b))
    d = b - a
    t = float(np.clip(np.dot(p - a, d) / max(float(np.dot(d, d)), 1e-300), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * d)))


def angle_diff_deg(a: float, b: float) -> float:
    """deg in [0, 90]: the difference of two undirected orientations (deg), wrapping at 180."""
    d = abs(a - b) % 180.0
    return float(min(d, 180.0 - d))


def detection_axis_deg(lines: ArrayLike) -> float:
    """deg in [0, 180): the detection's axis, the mean direction of its two silhouette lines (2, 3) ``a u + b v + c
    = 0``. Each line's direction is ``(-b, a)``; the mean is taken on doubled angles, so a line's sign and the
    wrap at 180 deg do not matter (two lines at 179 and 1 deg average to 0)."""
    L = np.asarray(lines, dtype=np.float64)
    if L.shape != (2, 3):
        raise ValueError(f"lines must be (2, 3), got {L.shape}")
    th = np.arctan2(L[:, 0], -L[:, 1])  # direction (-b, a)
    mean2 = math.atan2(float(np.sin(2 * th).sum()), float(np.cos(2 * th).sum()))
    return float(math.degrees(0.5 * mean2) % 180.0)


def mask_centroid(mask: NDArray[np.bool_]) -> tuple[float, float]:
    """px (u, v), the mean pixel of an (H, W) bool mask; ValueError when it is empty."""
    vs, us = np.nonzero(mask)
    if len(us) == 0:
        raise ValueError("empty mask has no centroid")
    return float(us.mean()), float(vs.mean())


# ------------------------------------------------------------------------------------------------ scoring
@dataclass(frozen=True)
class _Summary:
    detected: bool
    centroid: tuple[float, float] | None
    axis_deg: float
    score: float


def summarize(det: Detection) -> _Summary:
    """What the scoring needs of a :class:`Detection`: present, mask centroid (px), axis (deg), score. A detection
    that is present without a mask or lines is scored as detected and never on target."""
    if not det.present:
        return _Summary(False, None, math.nan, det.score)
    c = mask_centroid(det.mask) if det.mask is not None and det.mask.any() else None
    ang = detection_axis_deg(det.lines) if det.lines is not None else math.nan
    return _Summary(True, c, ang, det.score)


def score_image(
    label: ImageLabel, det: Detection, size: tuple[int, int], options: OnTargetOptions | None = None
) -> ImageScore:
    """Score one detection against one image's label; ``size`` = (W, H) px of the photo (module doc)."""
    opt = options or OnTargetOptions()
    W, H = size
    s = summarize(det)
    on: bool | None = None
    dist = err = math.nan
    if label.present:
        on = False
        if s.detected and s.centroid is not None:
            tol_extra = opt.diag_fraction * math.hypot(W, H)
            best: tuple[bool, float, float] | None = None
            for ax in label.axes:
                d = point_segment_distance(s.centroid, ax.p1, ax.p2)
                e = angle_diff_deg(s.axis_deg, ax.angle_deg) if math.isfinite(s.axis_deg) else math.nan
                ok = d <= ax.halfwidth_px + tol_extra and e <= opt.max_angle_deg
                # A matching axis wins over a non-matching one, then the nearer centroid.
                if best is None or (ok, -d) > (best[0], -best[1]):
                    best = (ok, d, e)
            assert best is not None  # a positive has at least one axis (load_labels)
            on, dist, err = best
    return ImageScore(label.file, label.present, s.detected, on, err, dist, s.score, W, H)


@dataclass(frozen=True)
class RealReport:
    """The scores of a directory and their totals (counts, and fractions in [0, 1]; nan when undefined)."""

    scores: tuple[ImageScore, ...]

    @property
    def positives(self) -> int:
        return sum(s.present for s in self.scores)

    @property
    def negatives(self) -> int:
        return sum(not s.present for s in self.scores)

    @property
    def plain_tp(self) -> int:
        return sum(s.present and s.detected for s in self.scores)

    @property
    def on_target(self) -> int:
        return sum(bool(s.on_target) for s in self.scores)

    @property
    def off_target(self) -> int:
        """Detections on a positive that miss the pipe (each also a miss)."""
        return sum(s.present and s.detected and not s.on_target for s in self.scores)

    @property
    def negative_false_alarms(self) -> int:
        return sum(not s.present and s.detected for s in self.scores)

    @property
    def angle_errors_deg(self) -> list[float]:
        return [s.angle_err_deg for s in self.scores if s.on_target]

    def totals(self) -> dict[str, float]:
        """Plain and on-target recall and precision, false alarms, median axis error (deg)."""

        def frac(n: int, d: int) -> float:
            return n / d if d else math.nan

        P, fa_neg = self.positives, self.negative_false_alarms
        errs = self.angle_errors_deg
        return {
            "positives": P,
            "negatives": self.negatives,
            "plain_detected": self.plain_tp,
            "plain_recall": frac(self.plain_tp, P),
            "plain_precision": frac(self.plain_tp, self.plain_tp + fa_neg),
            "on_target": self.on_target,
            "off_target": self.off_target,
            "on_target_recall": frac(self.on_target, P),
            "on_target_precision": frac(self.on_target, self.on_target + self.off_target + fa_neg),
            "false_alarms_negatives": fa_neg,
            "false_alarms_on_target": self.off_target + fa_neg,
            "angle_err_median_deg": float(np.median(errs)) if errs else math.nan,
        }


def split_report(labels: Sequence[ImageLabel], report: RealReport, split: str) -> RealReport:
    """The scores of one split (:data:`SPLITS`; "all" returns ``report``) of ``labels`` (the labels behind
    ``report``, same files)."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    if split == "all":
        return report
    which = split_of(labels)
    return RealReport(tuple(s for s in report.scores if which[s.file] == split))


def evaluate_dir(
    root: str | os.PathLike[str],
    options: DetectOptions | None = None,
    *,
    on_target: OnTargetOptions | None = None,
    progress: Callable[[str], None] | None = None,
    split: str = "all",
) -> tuple[list[ImageLabel], list[Detection], RealReport]:
    """Run :func:`detect.pipeline.detect` on every labelled image of ``root`` in ``split`` (:data:`SPLITS`; the
    other images are not even read: tuning runs ``"tune"`` and never sees the held-out ones) and score it (module
    doc).

    Returns the labels of the split, the detections (same order) and the report. Raises as :func:`load_labels`,
    and ValueError for an unknown split or an image OpenCV cannot read."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    root = Path(root)
    labels = load_labels(root)
    if split != "all":
        which = split_of(labels)
        labels = [lab for lab in labels if which[lab.file] == split]
    dets, scores = [], []
    for lab in labels:
        if progress is not None:
            progress(lab.file)
        img = _imread(root / "images" / lab.file)
        det = detect(img, options)
        dets.append(det)
        scores.append(score_image(lab, det, (img.shape[1], img.shape[0]), on_target))
    return labels, dets, RealReport(tuple(scores))


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
"""File endings :func:`negative_images` reads."""


def negative_images(folder: str | os.PathLike[str]) -> list[Path]:
    """The photographs of a folder of pictures with no pipe, sorted by name (files ending in
    :data:`IMAGE_SUFFIXES`, links followed); FileNotFoundError when it is not a directory or holds none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: not a directory")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise FileNotFoundError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def evaluate_negatives(
    folder: str | os.PathLike[str],
    options: DetectOptions | None = None,
    *,
    progress: Callable[[str], None] | None = None,
) -> list[tuple[str, Detection]]:
    """Run :func:`detect.pipeline.detect` on every photograph of a folder with no pipe
    (:func:`negative_images`); every detection is a false alarm. Returns ``(file name, detection)`` pairs."""
    out = []
    for path in negative_images(folder):
        if progress is not None:
            progress(path.name)
        out.append((path.name, detect(_imread(path), options)))
    return out


def _imread(path: Path) -> NDArray[np.uint8]:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: OpenCV cannot read this image")
    return img


# ------------------------------------------------------------------------------------------------ output
TABLE_COLUMNS = ("file", "label", "detected", "on_target", "angle_err_deg", "centroid_px", "score", "outcome")


def _cells(s: ImageScore) -> list[str]:
    def num(x: float, fmt: str) -> str:
        return format(x, fmt) if math.isfinite(x) else ""

    on = "" if s.on_target is None else str(int(s.on_target))
    return [s.file, str(int(s.present)), str(int(s.detected)), on, num(s.angle_err_deg, ".1f"),
            num(s.centroid_px, ".0f"), num(s.score, ".3f") if s.detected else "", s.outcome]  # fmt: skip


def table_csv(report: RealReport) -> str:
    """One row per image (:data:`TABLE_COLUMNS`; angle error deg, centroid distance px, empty when n/a)."""
    lines = [",".join(TABLE_COLUMNS)]
    for s in report.scores:
        lines.append(",".join(f'"{c}"' if "," in c else c for c in _cells(s)))
    return "\n".join(lines) + "\n"


def table_markdown(report: RealReport) -> str:
    """The per-image table and the totals as markdown."""
    head = ["file", "label", "detected", "on-target", "angle error deg", "centroid distance px", "score", "outcome"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    rows += ["| " + " | ".join(c or "-" for c in _cells(s)) + " |" for s in report.scores]
    return "\n".join(rows) + "\n\n" + totals_markdown(report)


def totals_markdown(report: RealReport) -> str:
    t = report.totals()

    def pct(x: float) -> str:
        return f"{100 * x:.1f} %" if math.isfinite(x) else "n/a"

    P, N = t["positives"], t["negatives"]
    med = t["angle_err_median_deg"]
    return "\n".join([
        f"- on-target: {t['on_target']} of {P} pipes found (recall {pct(t['on_target_recall'])}), "
        f"{t['off_target']} detections off the pipe, precision {pct(t['on_target_precision'])} "
        f"({t['false_alarms_on_target']} false alarms: {t['off_target']} off-target + "
        f"{t['false_alarms_negatives']} on negatives)",
        f"- plain: {t['plain_detected']} of {P} positives detected (recall {pct(t['plain_recall'])}), "
        f"precision {pct(t['plain_precision'])}",
        f"- false alarms on the {N} negatives: {t['false_alarms_negatives']}",
        f"- axis error of on-target detections: median {med:.1f} deg" if math.isfinite(med)
        else "- axis error of on-target detections: n/a (none on target)",
    ]) + "\n"  # fmt: skip


_AXIS_BGR = (255, 0, 255)  # magenta: the labelled axis (draw_detection uses green, red, cyan)


def _scaled_detection(det: Detection, s: float, size: tuple[int, int]) -> Detection:
    """A copy of ``det`` for an image resized by ``s`` to ``size`` (W, H): mask, lines, bbox (for drawing only)."""
    mask = None
    if det.mask is not None:
        mask = cv2.resize(det.mask.view(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    lines = None
    if det.lines is not None:
        lines = det.lines.copy()
        lines[:, 2] *= s  # a u + b v + c = 0 with (u, v) -> s (u, v)
    bbox = None if det.bbox is None else tuple(int(round(x * s)) for x in det.bbox)
    return replace(det, mask=mask, lines=lines, bbox=bbox, mono=None)


def _tile(
    img: NDArray[np.uint8], lab: ImageLabel, det: Detection, sc: ImageScore, box: tuple[int, int]
) -> NDArray[np.uint8]:
    """One captioned tile: the photo scaled to fit ``box`` (w, h) px, overlays, a caption strip below."""
    H, W = img.shape[:2]
    width = box[0]
    s = min(box[0] / W, box[1] / H)
    size = (max(int(round(W * s)), 1), max(int(round(H * s)), 1))
    small = cv2.resize(img, size, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    over = draw_detection(small, _scaled_detection(det, s, size), label=sc.outcome)
    for ax in lab.axes:
        p = tuple(int(round(x * s)) for x in ax.p1)
        q = tuple(int(round(x * s)) for x in ax.p2)
        cv2.line(over, p, q, _AXIS_BGR, 2, cv2.LINE_AA)
    if det.present and det.mask is not None and det.mask.any():
        cu, cv_ = mask_centroid(det.mask)
        cv2.drawMarker(over, (int(round(cu * s)), int(round(cv_ * s))), (0, 255, 255), cv2.MARKER_CROSS, 12, 2)
    caption = [f"{lab.file[:46]} ({W}x{H})"]
    if sc.detected and sc.present:
        caption.append(f"dist {sc.centroid_px:.0f} px, angle err {sc.angle_err_deg:.1f} deg, score {sc.score:.2f}")
    elif sc.detected:
        caption.append(f"score {sc.score:.2f}")
    strip = np.full((18 * len(caption) + 6, width, 3), 255, np.uint8)
    for i, text in enumerate(caption):
        cv2.putText(strip, text, (4, 16 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    over = np.pad(over, ((0, box[1] - size[1]), (0, width - size[0]), (0, 0)), constant_values=255)
    return np.vstack([over, strip])


def save_contact_sheet(
    path: str | os.PathLike[str],
    root: str | os.PathLike[str],
    labels: Sequence[ImageLabel],
    dets: Sequence[Detection],
    report: RealReport,
    *,
    tile_px: tuple[int, int] = (400, 300),
    cols: int = 4,
) -> Path:
    """PNG (atomic) of every image with its detection (:func:`detect.pipeline.draw_detection`: mask green, lines
    red, box cyan; the mask centroid a yellow cross) and its labelled axes (magenta), captioned; each photo scaled
    to fit ``tile_px`` (w, h) px, ``cols`` tiles a row."""
    tile_width = tile_px[0]
    tiles = [_tile(_imread(Path(root) / "images" / lab.file), lab, det, sc, tile_px)
             for lab, det, sc in zip(labels, dets, report.scores, strict=True)]  # fmt: skip
    if not tiles:
        raise ValueError("no images to draw")
    return atomic_write_png(path, _sheet(tiles, tile_width, cols))


FALSE_ALARM_COLUMNS = ("p", "strength", "body_step", "one_sided", "across", "texture", "edge_balance", "contrast",
                       "contrast_cv", "angle_deg", "width_px")  # fmt: skip
"""The ``Detection.quality`` values :func:`false_alarm_table` lists: what let a false alarm through (the verifier's
p, body evidence, the edge-pair balance, silhouette checks)."""


def false_alarm_table(found: Sequence[tuple[str, Detection]]) -> str:
    """Markdown table of the detections among ``(name, detection)`` pairs of photographs with no pipe, one row
    each with its :data:`FALSE_ALARM_COLUMNS` (blank where a detection lacks one)."""
    rows = ["| image | " + " | ".join(FALSE_ALARM_COLUMNS) + " |", "|---" * (len(FALSE_ALARM_COLUMNS) + 1) + "|"]
    for name, det in found:
        if det.present:
            cells = [format(det.quality[k], ".2f") if k in det.quality else "" for k in FALSE_ALARM_COLUMNS]
            rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def save_false_alarm_sheet(
    path: str | os.PathLike[str],
    found: Sequence[tuple[Path, Detection]],
    *,
    tile_px: tuple[int, int] = (400, 300),
    cols: int = 4,
) -> Path | None:
    """PNG (atomic) of the false alarms among ``(image path, detection)`` pairs of photographs with no pipe, drawn
    as :func:`save_contact_sheet` draws them; None (nothing written) when there is none."""
    alarms = [(f, d) for f, d in found if d.present]
    if not alarms:
        return None
    tiles = []
    for f, det in alarms:
        img = _imread(Path(f))
        lab = ImageLabel(Path(f).name, False)
        tiles.append(_tile(img, lab, det, score_image(lab, det, (img.shape[1], img.shape[0])), tile_px))
    return atomic_write_png(path, _sheet(tiles, tile_px[0], cols))


def _sheet(tiles: Sequence[NDArray[np.uint8]], tile_width: int, cols: int) -> NDArray[np.uint8]:
    """Tiles in rows of ``cols``, padded white."""
    cell_h = max(t.shape[0] for t in tiles)
    pad = 6
    rows = []
    for i in range(0, len(tiles), cols):
        row = [np.pad(t, ((0, cell_h - t.shape[0]), (0, 0), (0, 0)), constant_values=255) for t in tiles[i : i + cols]]
        row += [np.full((cell_h, tile_width, 3), 255, np.uint8)] * (cols - len(row))
        sep = np.full((cell_h, pad, 3), 255, np.uint8)
        rows.append(np.hstack([x for t in row for x in (t, sep)][:-1]))
        rows.append(np.full((pad, rows[-1].shape[1], 3), 255, np.uint8))
    return np.vstack(rows[:-1])


def write_report(out: str | os.PathLike[str], title: str, report: RealReport) -> list[Path]:
    """``table.md`` (title, per-image table, totals) and ``table.csv`` in ``out`` (atomic); returns the paths."""
    out = Path(out)
    return [
        atomic_write_text(out / "table.md", f"# {title}\n\n" + table_markdown(report)),
        atomic_write_text(out / "table.csv", table_csv(report)),
    ]
