#!/usr/bin/env python
"""Train the detector's learned candidate verifier (detect/verifier.py) and cross-validate it against the
hand-made ranking (detect/evidence.py: accepts, shape score x body strength).

Every candidate detect.pipeline.detect can judge (detect.pipeline.detect_candidates: all ROI_shape passes,
every ranked region, the skipped contour sides) is collected with its features and a label, "on the pipe or not";
the detection a candidate would make is detect.pipeline.candidate_detection's (its region clipped to the band
between its refined lines), read by one on-target rule everywhere:

- simulated datasets (scripts/make_dataset.py table2, table2-hard): detect.evaluation.detection.on_target
  against the truth mask;
- a real-pipes-dev-style directory: its TUNING split only (detect/evaluation/real.py, split_of; the held-out
  split is never read): the README's on-target test (score_image);
- folders of real photographs with no pipe (--negatives): every candidate is off the pipe. A folder that also
  shows cylinders which are not pipes (the Tabb office: a fire extinguisher, a wastebasket, a paper roll, a
  stand pole) labels its candidates on them "off" too, which teaches the verifier that a cylinder is no pipe;
  --not-negative JSON (scripts/tabb_office_cylinders.json) leaves the candidates in its boxes out instead;
- --rocking N: N frames of each in-memory rocking sequence (the pipe in air and clear water, and the scene without
  it; table2 is turbid water only): labelled as the simulated datasets;
- clean pipes, which turbid water never shows (without them the verifier learns that a strong, clean edge is
  furniture, not a pipe, and refuses clean drawn pipes): --drawn N clean drawn pipes in air (drawn_pipe), --wrist N
  eye-in-hand views of the lab cell in air and clear water (wrist_view), --stereo DIR the left images of a
  simulated stereo dataset (stereo-air: one or two pipes in air); labelled as the simulated datasets, per
  connected piece of the truth mask.

How the verifier is used (detect.pipeline): a candidate the hand rule accepts is refused when its p is below the
verifier's threshold; the hand rule's ranking stays, and its early end (a confident body) needs p >= stop_p too.
--rank adds a table of other rank values (RANK_KEYS: p, score x strength x p, ...) by stopping rule, decided with
the out-of-fold p (issue 15: does the verifier rank better than the hand rule?).

Then, by grouped K-fold cross-validation (the folds split images, never an image's candidates; each source spread
over the folds), a logistic regression is fitted on the training folds (each source's candidates weigh the same
in total) and both rankings decide each held-out-fold image the way the pipeline does (passes in order, a
confident candidate ends the search); a second table leaves one source out at a time (its images decided by a
verifier fitted on the other sources: how it does on a kind of picture it never saw). --l2 and --threshold were
chosen on this cross-validation together with table2's and table2-hard's F (a higher threshold removes
detections off the pipe on positive frames, which the paper's plain scoring counts as hits); --keep-signs keeps
the weights' signs physical (detect.verifier.SIGNS). The table gives per source: images, on-target detections,
detections off the pipe (on a positive, or any on a negative), misses, and the on-target F (positives) or
false-alarm rate (negative-only sources). The verifier is written to --out only when it makes fewer errors than
the hand ranking in the K-fold table (the mean over the sources of their error rates, an off-target detection
counting as a false alarm and a miss as in real-pipes-dev's README); --force writes it anyway. It is then fitted
on everything. The weights file's "trained_on" and "cv" say what the package's weights were fitted on and the
cross-validation they won; the figures of each choice are in the commit messages.

Examples:
  python scripts/train_verifier.py --sim data/table2 --sim data/table2-hard \\
      --real ../shared/data/real-pipes-dev --negatives ../shared/data/underwater/euvp-samples-funiegan/A \\
      --cache results/verifier/candidates.npz
  python scripts/train_verifier.py --cache results/verifier/candidates.npz      # reuse the collected candidates
  python scripts/train_verifier.py --cache a.npz --cache b.npz                  # two collections merged

Exit code 0 when the verifier won (and was written), 1 when the hand ranking won, 2 on bad input.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from approach.viewpoint import viewpoint_pose
from detect.evaluation.detection import load_dataset, on_target, rocking_sequence
from detect.evaluation.real import ImageLabel, load_labels, negative_images, score_image, split_of
from detect.pipeline import Candidate, Detection, DetectOptions, candidate_detection, detect_candidates
from detect.verifier import FEATURES, SIGNS, WEIGHTS_PATH, Verifier, fit_logistic, save_verifier
from robots.cli import OperatorParser, run_operator
from robots.frames import make_T
from robots.io import atomic_write_bytes
from robots.sim.cell import make_lab_cell
from robots.sim.render import render
from robots.sim.water import apply_water, get_water

# Per candidate, the columns of the cache besides the features: group (image id), source id, pass, order,
# skipped, hand accepted, hand rank value, confident by hand, label (on the pipe), image positive.
_META = ("group", "source", "pass", "order", "skipped", "hand_ok", "hand_value", "hand_sure", "label", "positive")


@dataclass
class Collected:
    """Candidates of many images: features (N, F), meta (N, len(_META)), source names, image count per source
    and positives per source (images with no candidate are counted too)."""

    X: NDArray[np.float64]
    meta: NDArray[np.float64]
    sources: list[str]
    images: dict[int, list[tuple[int, bool]]]  # source -> [(group, positive)]


def _as_detection(c: Candidate, size: tuple[int, int]) -> Detection:
    """The detection a candidate of an image of ``size`` (W, H) px would make
    (:func:`detect.pipeline.candidate_detection`, at the default working width the candidates are judged at)."""
    width = DetectOptions().work_width
    s = 1.0 if width is None or width >= size[0] else width / size[0]  # as detect.pipeline.downscale
    return candidate_detection(c, s, size)


def _sim_labeller(mask: NDArray[np.bool_] | None) -> Callable[[Candidate], bool]:
    """On the pipe: :func:`detect.evaluation.detection.on_target` of the candidate's detection (the real dev set's
    rule against the truth mask's pieces; one definition for the simulator, the real photographs and training)."""
    if mask is None or not mask.any():
        return lambda c: False
    size = (mask.shape[1], mask.shape[0])
    return lambda c: on_target(_as_detection(c, size), mask)


def _real_labeller(label: ImageLabel, size: tuple[int, int]) -> Callable[[Candidate], bool]:
    """On the pipe: the README's on-target test (:func:`detect.evaluation.real.score_image`) of the candidate's
    detection."""
    return lambda c: bool(label.present and score_image(label, _as_detection(c, size), size).on_target)


def _rows(cands: Sequence[Candidate], labeller, group: int, source: int, positive: bool, opt: DetectOptions):
    """The rows of one image's candidates; a candidate ``labeller`` labels None is left out."""
    rows_x, rows_m = [], []
    for c in cands:
        label = labeller(c)
        if label is None:
            continue
        rows_x.append(c.features)
        sure = c.evidence.strength >= opt.rank.confident_strength
        value = c.region.score * c.evidence.strength
        rows_m.append([group, source, c.pass_index, c.order, c.skipped, c.hand_accepted, value, sure,
                       label, positive])  # fmt: skip
    return rows_x, rows_m


def load_regions(path: Path) -> tuple[str, dict[str, NDArray[np.float64]]]:
    """A --not-negative file (JSON: "folder", the negatives folder it reads, as the path's tail; "regions": per
    image file name a list of {"what", "box_px": [u0, v0, u1, v1]} in full-resolution px): the folder and per
    image its boxes as a (n, 4) array."""
    d = json.loads(Path(path).read_text())
    if not isinstance(d, dict) or "folder" not in d or not isinstance(d.get("regions"), dict):
        raise ValueError(f"{path}: needs a \"folder\" and a \"regions\" object (image -> [{{what, box_px}}])")
    boxes = {}
    for name, items in d["regions"].items():
        b = np.array([it["box_px"] for it in items], dtype=np.float64).reshape(-1, 4)
        if (b[:, 2] < b[:, 0]).any() or (b[:, 3] < b[:, 1]).any():
            raise ValueError(f"{path}: {name}: a box_px is not [u0, v0, u1, v1] with u0 <= u1, v0 <= v1")
        boxes[name] = b
    return str(d["folder"]), boxes


def _negative_labeller(boxes: NDArray[np.float64] | None) -> Callable[[Candidate], bool | None]:
    """Off the pipe, or None (left out) for a candidate whose axis midpoint lies in one of ``boxes`` (a region
    that is no pipe but no negative either: a cylinder of another kind)."""
    if boxes is None or not len(boxes):
        return lambda c: False

    def label(c: Candidate) -> bool | None:
        u, v = 0.5 * (c.span[0] + c.span[1])
        inside = (boxes[:, 0] <= u) & (u <= boxes[:, 2]) & (boxes[:, 1] <= v) & (v <= boxes[:, 3])
        return None if inside.any() else False

    return label


def _pair(view: tuple[NDArray[np.uint8], NDArray[np.bool_]]) -> tuple[NDArray[np.uint8], Callable]:
    return view[0], _sim_labeller(view[1])


ROCKING = tuple((water, kind, range_m) for water in ("air", "clear") for kind in ("orange", "gray", None)
                for range_m in (1.0, 2.0))  # fmt: skip
"""The (water, kind, range m) of the in-memory rocking sequences (:func:`rocking_sequence`): the pipe in air and
clear water, near and far, and the same scene without it; table2 is turbid water only."""


def drawn_pipe(seed: int) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """A clean pipe drawn in clear air, 640x480 BGR and its (H, W) bool mask: a band of random colour, angle,
    width (16-90 px) and length (4-12 widths), 4x4 supersampled edges, flat or shaded across (a cylinder lit from
    one side), on a smooth background of another colour: the clean, textureless pipes the turbid-water renders
    never show (the detector tests draw such pipes: tests/detect/drawn_band.py, the silhouette-stereo test)."""
    rng = np.random.default_rng(seed)
    H, W = 480, 640
    ang = rng.uniform(0, np.pi)
    width = rng.uniform(16, 90)
    length = min(rng.uniform(4, 12) * width, 560.0)
    c = np.array([rng.uniform(0.35, 0.65) * W, rng.uniform(0.35, 0.65) * H])
    d, n = np.array([np.cos(ang), np.sin(ang)]), np.array([-np.sin(ang), np.cos(ang)])
    sub = (np.arange(4) + 0.5) / 4 - 0.5
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    cover = np.zeros((H, W))
    across = np.zeros((H, W))
    for dy in sub:
        for dx in sub:
            P = np.stack([uu + dx - c[0], vv + dy - c[1]], axis=-1)
            x = P @ n / (width / 2)
            cover += ((np.abs(P @ d) <= length / 2) & (np.abs(x) <= 1)) / 16
            across += np.clip(x, -1, 1) / 16
    bg_col = rng.uniform(40, 220, 3)
    body_col = rng.uniform(20, 240, 3)
    while np.linalg.norm(body_col - bg_col) < 60:  # a visible pipe
        body_col = rng.uniform(20, 240, 3)
    bg = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), rng.uniform(4, 12))
    img = bg_col + bg[..., None] * rng.uniform(0, 30)
    shade = np.ones((H, W))
    if rng.random() < 0.5:  # shaded across the body, lit from one side
        x = across * rng.choice([-1, 1])
        shade = 0.45 + 0.55 * np.sqrt(np.clip(1 - x**2, 0, 1)) * (0.75 + 0.25 * x)
    img = img * (1 - cover[..., None]) + body_col * shade[..., None] * cover[..., None]
    img = img + rng.normal(0, rng.uniform(0.5, 3), img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), cover > 0.5


def wrist_view(seed: int) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """One eye-in-hand view of the lab cell (:func:`robots.sim.cell.make_lab_cell`) on the approach viewpoint at
    0.3-0.6 m from a 3 cm pipe, turned up to 45 deg about the optical axis, one distant light 25-60 deg above the
    floor; air or clear water, orange or gray by seed: (image, truth mask)."""
    rng = np.random.default_rng(seed)
    water = ("air", "clear")[seed % 2]
    kind = ("orange", "gray")[(seed // 2) % 2]
    cell = make_lab_cell(seed, water=water, target=kind, radius=0.03, distortion=False, with_board=False)
    cyl = cell.randomize_cylinder(rng, kind=kind)
    side = np.cross([0.0, 0.0, 1.0], cyl.axis_dir)
    side /= np.linalg.norm(side)
    el = math.radians(rng.uniform(25, 60))
    cell.scene = replace(cell.scene, light_dir=math.cos(el) * side + math.sin(el) * np.array([0.0, 0.0, 1.0]))
    T_base_cam = viewpoint_pose(cyl.axis_point, cyl.axis_dir, cyl.axis_point - cell.truth.T_base_stereo[:3, 3],
                                rng.uniform(0.3, 0.6))  # fmt: skip
    a = math.radians(rng.uniform(-45, 45))
    Rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    T_base_cam = T_base_cam @ make_T(Rz, np.zeros(3))
    intr = cell.eye_in_hand.intrinsics
    r = render(cell.scene, intr, T_base_cam)
    return apply_water(r.image, r.depth, get_water(water), rng, K=intr.K), r.target_mask


def _stereo_items(root: Path, frames: int | None) -> list[Callable[[], tuple[NDArray, Callable, bool]]]:
    """The left images of a stereo dataset of robots.sim.dataset (frames.jsonl with "left" and "mask")."""
    recs = [json.loads(line) for line in (root / "frames.jsonl").read_text().splitlines() if line.strip()][:frames]

    def item(rec: dict) -> tuple[NDArray, Callable, bool]:
        img = cv2.imread(str(root / rec["left"]), cv2.IMREAD_COLOR)
        mask = cv2.imread(str(root / rec["mask"]), cv2.IMREAD_GRAYSCALE) > 127 if rec.get("mask") else None
        present = mask is not None and bool(mask.any())
        return img, _sim_labeller(mask), present

    return [lambda r=r: item(r) for r in recs]


def collect(
    sims: Sequence[Path],
    real: Path | None,
    negatives: Sequence[Path],
    frames: int | None,
    rocking: int = 0,
    *,
    stereo: Sequence[Path] = (),
    drawn: int = 0,
    wrist: int = 0,
    not_negative: Sequence[tuple[str, dict[str, NDArray[np.float64]]]] = (),
) -> Collected:
    """Run :func:`detect.pipeline.detect_candidates` (default options, hand rule) over every source; ``rocking``
    frames of each :data:`ROCKING` sequence first, then ``drawn`` :func:`drawn_pipe` s, ``wrist``
    :func:`wrist_view` s and the left images of the ``stereo`` datasets (the first ``frames``). ``not_negative``:
    (folder tail, per image boxes) of :func:`load_regions`: in a negatives folder whose path ends with that tail,
    the candidates in a box are left out (neither pipe nor negative)."""
    opt = DetectOptions(verifier=None)
    X: list = []
    M: list = []
    sources: list[str] = []
    images: dict[int, list[tuple[int, bool]]] = {}
    group = 0

    def add(name: str, items: list[tuple[Callable[[], tuple[NDArray, Callable, bool]]]]) -> None:
        nonlocal group
        sid = len(sources)
        sources.append(name)
        images[sid] = []
        for load in tqdm(items, desc=name, unit="image", file=sys.stderr):
            img, labeller, positive = load()
            x, m = _rows(detect_candidates(img, opt), labeller, group, sid, positive, opt)
            X.extend(x)
            M.extend(m)
            images[sid].append((group, positive))
            group += 1

    if rocking:
        items = []
        for k, (water, kind, range_m) in enumerate(ROCKING):

            def rock_item(water=water, kind=kind, range_m=range_m, seed=k):
                recs = rocking_sequence(rocking, range_m=range_m, kind=kind, water=water, seed=seed)
                return [(r.image, _sim_labeller(r.mask if kind else None), r.present) for r in recs]

            items.append(rock_item)
        flat: list = []
        for make in tqdm(items, desc="rendering rocking sequences", unit="sequence", file=sys.stderr):
            flat += make()
        add("rocking air/clear", [lambda it=it: it for it in flat])
    if drawn:
        add("drawn clean pipes", [lambda k=k: (*_pair(drawn_pipe(k)), True) for k in range(drawn)])
    if wrist:
        add("wrist views air/clear", [lambda k=k: (*_pair(wrist_view(k)), True) for k in range(wrist)])
    for root in stereo:
        add(f"{root.name} (left)", _stereo_items(root, frames))
    for root in sims:
        recs = load_dataset(root)[:frames]

        def sim_item(rec=None):
            img = cv2.imread(str(rec.image), cv2.IMREAD_COLOR)
            mask = None
            if rec.present and rec.mask is not None:
                mask = cv2.imread(str(rec.mask), cv2.IMREAD_GRAYSCALE) > 127
            return img, _sim_labeller(mask), rec.present

        add(root.name, [lambda r=r: sim_item(r) for r in recs])
    if real is not None:
        labels = load_labels(real)
        which = split_of(labels)
        tune = [lab for lab in labels if which[lab.file] == "tune"]  # the held-out split is never read

        def real_item(lab=None):
            img = cv2.imread(str(real / "images" / lab.file), cv2.IMREAD_COLOR)
            return img, _real_labeller(lab, (img.shape[1], img.shape[0])), lab.present

        add(f"{real.name} (tune)", [lambda lab=lab: real_item(lab) for lab in tune])
    for folder in negatives:
        files = negative_images(folder)
        regions: dict[str, NDArray[np.float64]] = {}
        for tail, boxes in not_negative:
            if folder.resolve().as_posix().endswith(tail.rstrip("/")):
                regions |= boxes

        def neg_item(path=None, regions=regions):
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"{path}: OpenCV cannot read this image")
            return img, _negative_labeller(regions.get(path.name)), False

        add(f"negatives {folder.parent.name}/{folder.name}", [lambda p=p: neg_item(p) for p in files])
    Xa = np.array(X, dtype=np.float64).reshape(-1, len(FEATURES))
    return Collected(Xa, np.array(M, dtype=np.float64).reshape(-1, len(_META)), sources, images)


def save_cache(path: Path, c: Collected) -> None:
    buf = io.BytesIO()
    img = np.array([(s, g, p) for s, lst in c.images.items() for g, p in lst], dtype=np.int64).reshape(-1, 3)
    np.savez_compressed(buf, X=c.X, meta=c.meta, sources=np.array(c.sources), images=img,
                        features=np.array(FEATURES))  # fmt: skip
    atomic_write_bytes(path, buf.getvalue())


def merge(parts: Sequence[Collected]) -> Collected:
    """One collection of several (groups and sources renumbered)."""
    X, M, sources, images = [], [], [], {}
    g0 = 0
    for c in parts:
        meta = c.meta.copy()
        meta[:, 0] += g0
        meta[:, 1] += len(sources)
        for sid, lst in c.images.items():
            images[sid + len(sources)] = [(g + g0, pos) for g, pos in lst]
        X.append(c.X)
        M.append(meta)
        g0 += sum(len(v) for v in c.images.values())
        sources += c.sources
    return Collected(np.vstack(X), np.vstack(M), sources, images)


def load_cache(path: Path) -> Collected:
    d = np.load(path)
    stored = [str(f) for f in d["features"]]
    missing = [f for f in FEATURES if f not in stored]
    if missing:
        raise ValueError(f"{path}: collected without the feature(s) {', '.join(missing)}: collect again")
    cols = [stored.index(f) for f in FEATURES]  # a cache of more features serves a model of fewer
    images: dict[int, list[tuple[int, bool]]] = {}
    for s, g, p in d["images"]:
        images.setdefault(int(s), []).append((int(g), bool(p)))
    return Collected(d["X"][:, cols], d["meta"][:, : len(_META)], [str(s) for s in d["sources"]], images)


# ---------------------------------------------------------------------------------------------- deciding
def decide(meta: NDArray, accept: Callable[[NDArray], tuple[NDArray, NDArray, NDArray]]) -> dict[int, int | None]:
    """Per image (group), the row index of the candidate the pipeline's search picks (detect.pipeline._search:
    passes in order, a pass's ranked regions then -- when none was accepted -- its skipped sides, a confident one
    ends the search; the largest rank value wins) under ``accept`` (rows -> accepted, value, confident), or None."""
    return replay(meta, *accept(np.arange(len(meta))))[0]


def replay(meta: NDArray, ok: NDArray, value: NDArray, sure: NDArray) -> tuple[dict[int, int | None], int]:
    """The search of :func:`decide` on per-row ``ok`` (accepted), ``value`` (rank value) and ``sure`` (ends the
    search): per image the row it picks (or None), and how many candidates it judged over all images."""
    out: dict[int, int | None] = {}
    judged = 0
    order = np.lexsort((meta[:, 3], meta[:, 4], meta[:, 2], meta[:, 0]))  # group, pass, skipped, order
    for rows in np.split(order, np.flatnonzero(np.diff(meta[order, 0])) + 1):
        if not len(rows):
            continue
        best, best_v, stop = None, -np.inf, False
        for p in np.unique(meta[rows, 2]):
            in_pass = rows[meta[rows, 2] == p]
            found = False
            for skipped in (0.0, 1.0):
                if skipped and found:
                    break
                for r in in_pass[meta[in_pass, 4] == skipped]:
                    judged += 1
                    if ok[r]:
                        found = True
                        if value[r] > best_v:
                            best, best_v = int(r), value[r]
                        if sure[r]:
                            stop = True
                            break
                if stop:
                    break
            if stop:
                break
        out[int(meta[rows[0], 0])] = best
    return out, judged


def tally(c: Collected, picks: dict[int, int | None], groups: set[int] | None = None) -> dict[str, dict[str, int]]:
    """Per source: images, positives, on (detections on the pipe), off (detections off it: on a positive or on
    a negative), miss (positives without a detection on the pipe)."""
    out = {}
    for sid, lst in c.images.items():
        t = {"images": 0, "positives": 0, "on": 0, "off": 0, "miss": 0}
        for g, pos in lst:
            if groups is not None and g not in groups:
                continue
            r = picks.get(g)
            t["images"] += 1
            t["positives"] += pos
            on = r is not None and bool(c.meta[r, 8])
            t["on"] += on
            t["off"] += r is not None and not on
            t["miss"] += pos and not on
        out[c.sources[sid]] = t
    return out


def error_rate(t: dict[str, int]) -> float:
    """Errors per image of one source: (off + miss) / images."""
    return (t["off"] + t["miss"]) / max(t["images"], 1)


def objective(tallies: dict[str, dict[str, int]]) -> float:
    """The mean over sources of their error rates (each source weighs the same, whatever its size)."""
    return float(np.mean([error_rate(t) for t in tallies.values()]))


def hand_accept(c: Collected):
    m = c.meta
    return lambda rows: (m[rows, 5] > 0, m[rows, 6], m[rows, 7] > 0)


# Rank values of an accepted candidate from (hand rank value = shape score x body strength, body strength, p): the
# hand rule's (detect.pipeline._accepted) and the verifier's alternatives that the --rank table compares.
RANK_KEYS: dict[str, Callable[[NDArray, NDArray, NDArray], NDArray]] = {
    "hand: score x strength": lambda v, s, p: v,
    "p": lambda v, s, p: p,
    "score x strength x p": lambda v, s, p: v * p,
    "strength x p": lambda v, s, p: s * p,
    "p >= 0.5 first, then hand": lambda v, s, p: (p >= 0.5) * (1.0 + v.max(initial=0.0)) + v,
}


def verifier_accept(
    c: Collected, v: Verifier, stop_p: float | None = DetectOptions().stop_p, rank: str = "hand: score x strength",
    p: NDArray | None = None,
):
    """The pipeline's rule with the verifier (detect.pipeline._accepted and _search): the hand rule's acceptance
    and p at or above the threshold; confident by the hand rule and, with ``stop_p``, p at or above it too; the
    rank value of :data:`RANK_KEYS` ``rank`` (the pipeline's: the hand rule's). ``p``: the candidates' p (default:
    ``v``'s)."""
    m = c.meta
    p = v.probability(c.X) if p is None else p
    value = RANK_KEYS[rank](m[:, 6], c.X[:, FEATURES.index("strength")], p)
    sure = (m[:, 7] > 0) & (stop_p is None or p >= stop_p)
    return lambda rows: ((m[rows, 5] > 0) & (p[rows] >= v.threshold), value[rows], sure[rows])


def _weights(c: Collected, rows: NDArray) -> NDArray:
    """Each source's candidates weigh the same in total."""
    src = c.meta[rows, 1].astype(int)
    counts = np.bincount(src, minlength=len(c.sources)).astype(float)
    w = 1.0 / np.maximum(counts[src], 1.0)
    return w * len(rows) / w.sum()


def fit(c: Collected, rows: NDArray, l2: float, threshold: float, trained_on: str, signs: bool = False) -> Verifier:
    """The verifier fitted on ``rows`` (each source's candidates weigh the same in total; with ``signs`` the signs
    of detect.verifier.SIGNS are kept)."""
    sg = [SIGNS.get(f, 0) if signs else 0 for f in FEATURES]
    mean, scale, w, b = fit_logistic(c.X[rows], c.meta[rows, 8], l2=l2, sample_weight=_weights(c, rows), signs=sg)
    return Verifier(mean, scale, w, b, threshold, trained_on)


def cross_validate(
    c: Collected, folds: int, l2: float, threshold: float, signs: bool = False, seed: int = 0, by_source: bool = False
):
    """Grouped K-fold: per fold, fit on the others and decide the fold's images; returns the picks of both
    rankings over all images and the per-fold verifiers. ``by_source``: one fold per source (leave one source
    out: how the verifier does on a kind of picture it never saw), and each candidate's out-of-fold p."""
    rng = np.random.default_rng(seed)
    fold_of: dict[int, int] = {}
    for sid, lst in c.images.items():  # stratified by source: each source spread over the folds
        gs = [g for g, _ in lst]
        rng.shuffle(gs)
        for k, g in enumerate(gs):
            fold_of[g] = sid if by_source else k % folds
    folds = len(c.images) if by_source else folds
    groups_all = c.meta[:, 0].astype(int)
    picks_v: dict[int, int | None] = {}
    vs = []
    p_out = np.full(len(c.X), np.nan)
    for k in range(folds):
        train_groups = {g for g, f in fold_of.items() if f != k}
        rows = np.nonzero(np.isin(groups_all, list(train_groups)))[0]
        if not rows.size:
            continue
        v = fit(c, rows, l2, threshold, "cv fold", signs)
        vs.append(v)
        test = {g for g, f in fold_of.items() if f == k}
        held = np.isin(groups_all, list(test))
        p_out[held] = v.probability(c.X[held])
        picks = decide(c.meta, verifier_accept(c, v))
        picks_v |= {g: r for g, r in picks.items() if g in test}
    picks_h = decide(c.meta, hand_accept(c))
    return picks_h, picks_v, vs, p_out


def rank_table(c: Collected, p: NDArray, threshold: float, stop_ps: Sequence[float | None]) -> str:
    """Which rank value picks the pipe among the accepted candidates: per :data:`RANK_KEYS` key and stopping
    rule (``stop_ps``, None: the strength alone ends the search, as ``DetectOptions.stop_p`` None), the pipeline's
    decision with the verifier (threshold ``threshold``) of out-of-fold probabilities ``p`` (from
    :func:`cross_validate`: no image is decided by a verifier fitted on it); on / off / miss summed over the
    sources with positives, off on the negative-only sources, the mean error rate over the sources, and the
    candidates judged per image (the CPU the stopping rule costs; the rank value costs none)."""
    v = Verifier(np.zeros(len(FEATURES)), np.ones(len(FEATURES)), np.zeros(len(FEATURES)), 0.0, threshold, "oof")
    pos = [i for i, lst in c.images.items() if any(pp for _, pp in lst)]
    rows = ["| rank value | stop_p | positives: on / off / miss | negatives: off | mean error rate over sources | "
            "judged per image |", "|---|---|---|---|---|---|"]  # fmt: skip
    n_images = sum(len(v) for v in c.images.values())
    for sp in stop_ps:
        sure = (c.meta[:, 7] > 0) & (sp is None or p >= sp)
        judged = replay(c.meta, (c.meta[:, 5] > 0) & (p >= threshold), np.zeros(len(p)), sure)[1]
        for key in RANK_KEYS:
            t = tally(c, decide(c.meta, verifier_accept(c, v, sp, key, p)))
            on, off, miss = (sum(t[c.sources[i]][k] for i in pos) for k in ("on", "off", "miss"))
            neg_off = sum(t[n]["off"] for i, n in enumerate(c.sources) if i not in pos)
            rows.append(f"| {key} | {sp} | {on} / {off} / {miss} | {neg_off} | {100 * objective(t):.2f} % | "
                        f"{judged / max(n_images, 1):.2f} |")  # fmt: skip
    return "\n".join(rows) + "\n"


def cv_table(c: Collected, picks_h, picks_v) -> tuple[str, float, float]:
    th, tv = tally(c, picks_h), tally(c, picks_v)

    def f_on(t):
        tp, fp, fn = t["on"], t["off"], t["miss"]
        return 100 * 2 * tp / max(2 * tp + fp + fn, 1)

    rows = ["| source | images (+) | hand: on / off / miss | verifier: on / off / miss | hand F on-target % or FA % "
            "| verifier |", "|---|---|---|---|---|---|"]  # fmt: skip
    for name in c.sources:
        a, b = th[name], tv[name]
        if a["positives"]:
            fa, fb = f"F {f_on(a):.1f}", f"F {f_on(b):.1f}"
        else:
            fa, fb = f"FA {100 * a['off'] / a['images']:.1f}", f"FA {100 * b['off'] / b['images']:.1f}"
        rows.append(f"| {name} | {a['images']} ({a['positives']}) | {a['on']} / {a['off']} / {a['miss']} | "
                    f"{b['on']} / {b['off']} / {b['miss']} | {fa} | {fb} |")  # fmt: skip
    oh, ov = objective(th), objective(tv)
    rows.append(f"| mean error rate over sources | | | | {100 * oh:.2f} % | {100 * ov:.2f} % |")
    return "\n".join(rows) + "\n", oh, ov


def _parser() -> argparse.ArgumentParser:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim", type=Path, action="append", default=[], help="simulated dataset dir (repeatable)")
    p.add_argument("--real", type=Path, default=None, help="real-pipes-dev-style dir (its tuning split is used)")
    p.add_argument("--negatives", type=Path, action="append", default=[],
                   help="folder of real photographs with no pipe (repeatable)")  # fmt: skip
    p.add_argument("--not-negative", type=Path, action="append", default=[],
                   help="JSON of regions in a --negatives folder that are no pipe but no negative either (load_regions;"
                        " e.g. scripts/tabb_office_cylinders.json): their candidates are left out (repeatable)")
    p.add_argument("--frames", type=int, default=None, help="first N frames of each simulated dataset")
    p.add_argument("--rocking", type=int, default=0,
                   help="also N frames of each in-memory rocking sequence in air and clear water (ROCKING)")
    p.add_argument("--stereo", type=Path, action="append", default=[],
                   help="simulated stereo dataset dir (robots.sim.dataset, e.g. stereo-air): its left images")
    p.add_argument("--drawn", type=int, default=0, help="also N clean drawn pipes in air (drawn_pipe)")
    p.add_argument("--wrist", type=int, default=0, help="also N eye-in-hand views of the lab cell (wrist_view)")
    p.add_argument("--cache", type=Path, action="append", default=[],
                   help="NPZ of collected candidates: written when sources are given (one --cache), else read "
                        "(repeatable: the collections are merged)")
    p.add_argument("--folds", type=int, default=5, help="cross-validation folds (grouped by image)")
    p.add_argument("--l2", type=float, default=10.0,
                   help="L2 penalty on the standardised weights (default 10, tuned on: this script's CV of table2, "
                        "table2-hard, the real tuning split and the real negatives; 1 and 100 were tried)")
    p.add_argument("--threshold", type=float, default=0.15,
                   help="p below which a hand-accepted candidate is refused (default 0.15, tuned on: this script's "
                        "cross-validation, the lowest error rate that keeps table2's and table2-hard's F; module doc)")
    p.add_argument("--keep-signs", action="store_true",
                   help="keep the signs of detect.verifier.SIGNS (tried: it lost the cross-validation to the "
                        "free fit, default)")
    p.add_argument("--out", type=Path, default=WEIGHTS_PATH, help="where the weights go (default: the package's)")
    p.add_argument("--force", action="store_true", help="write the weights even when the hand ranking wins")
    p.add_argument("--rank", action="store_true",
                   help="also the table of rank values among the accepted candidates (RANK_KEYS) by stopping rule")
    return p


def _main(args: argparse.Namespace) -> int:
    given = bool(args.sim or args.real or args.negatives or args.rocking or args.stereo or args.drawn or args.wrist)
    if not given and (not args.cache or not all(p.is_file() for p in args.cache)):
        raise ValueError("give --sim, --real or --negatives sources, or existing --cache files")
    if given and len(args.cache) > 1:
        raise ValueError("collecting writes one --cache; give one")
    for d in [*args.sim, *args.stereo, *args.negatives, *([args.real] if args.real else [])]:
        if not d.is_dir():
            raise FileNotFoundError(f"{d}: not a directory")
    if given:
        c = collect(args.sim, args.real, args.negatives, args.frames, args.rocking, stereo=args.stereo,
                    drawn=args.drawn, wrist=args.wrist, not_negative=[load_regions(p) for p in args.not_negative])
        if args.cache:
            save_cache(args.cache[0], c)
    else:
        c = merge([load_cache(p) for p in args.cache])
    print(f"{len(c.X)} candidates of {sum(len(v) for v in c.images.values())} images, "
          f"{int(c.meta[:, 8].sum())} on the pipe")  # fmt: skip
    picks_h, picks_v, _, p_out = cross_validate(c, args.folds, args.l2, args.threshold, args.keep_signs)
    table, oh, ov = cv_table(c, picks_h, picks_v)
    print(f"## {args.folds}-fold cross-validation, grouped by image (l2 {args.l2:g}, threshold {args.threshold:g})"
          f"\n\n{table}")  # fmt: skip
    if args.rank:
        print(f"## rank values among the accepted candidates ({args.folds}-fold p, out of fold)\n\n"
              f"{rank_table(c, p_out, args.threshold, (DetectOptions().stop_p, 0.9, None))}")  # fmt: skip
    picks_h, picks_s, _, _ = cross_validate(c, args.folds, args.l2, args.threshold, args.keep_signs, by_source=True)
    source_table, _, ov_source = cv_table(c, picks_h, picks_s)
    print(f"## leave one source out (each source decided by a verifier fitted on the others)\n\n{source_table}")
    won = ov < oh
    if not (won or args.force):
        print("the hand ranking wins: weights not written")
        return 1
    trained_on = ", ".join(f"{n} ({len(c.images[i])} images)" for i, n in enumerate(c.sources))
    v = fit(c, np.arange(len(c.X)), args.l2, args.threshold, f"{len(c.X)} candidates of: {trained_on}",
            args.keep_signs)
    picks = decide(c.meta, verifier_accept(c, v))
    fit_table, _, _ = cv_table(c, picks_h, picks)
    print(f"## fitted on everything (in-sample)\n\n{fit_table}")
    save_verifier(args.out, v, {"cv": table.splitlines(), "cv_by_source": source_table.splitlines(), "l2": args.l2,
                                "folds": args.folds})  # fmt: skip
    print(f"wrote {args.out}")
    return 0 if won else 1


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return run_operator(lambda: _main(args))


if __name__ == "__main__":
    raise SystemExit(main())
