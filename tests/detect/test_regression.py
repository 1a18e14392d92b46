"""Regression of the mono detector on whole, fixed sets that nobody picked: dataset-level figures and rates.

The sets, rendered here once per module with the simulator (every frame reproducible from its seed):

* ``table2``: the first 96 frames of the 965-frame ``table2`` dataset of seed 2 (:mod:`robots.sim.dataset`,
  the files ``scripts/make_dataset.py`` writes for that seed): 30 gray pipes, 45 orange, 21 frames without a
  target, turbid lake, 1.8-3 m. The detector was tuned on seed 0 and measured on seed 1, never on seed 2.
* ``wrist``: 16 lab-cell wrist views, seeds ``range(16)``, a gray pipe on even seeds and an orange one on odd
  ones: the wrist camera at ~0.45 m from a 3 cm pipe, a few degrees and centimetres off the approach viewpoint.
* ``stereo_left``: 8 lab-cell stereo-left views, seeds ``range(8)``, gray / orange alternating, a 5 cm pipe at
  ~1.3 m, in air.

Every threshold sits beside the figure measured on its set when it was set ("measured m; t asserted"): the
detector is deterministic on a fixed set, so the margin is room for harmless change, not sampling noise. A
detector that finds nothing fails every test here. The mechanism tests state rates over the sets ("of the
frames where X finds nothing, Y finds at least ..."); the drawn scenes with exact truth are in test_recall.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from detect.pipeline import CHROMA_SHAPE, Detection, DetectOptions, detect
from detect.roi import LineSource, ShapeOptions

TABLE2_SEED = 2  # held out: not seed 0 (tuning) nor seed 1 (the held-out figures quoted in the commits)
TABLE2_FRAMES = 96
WRIST_SEEDS = range(16)
STEREO_SEEDS = range(8)

DEFAULT = DetectOptions(compute_roi=False)
REGIONS = replace(DEFAULT, body_extent=None)  # the accepted region's refined lines, not moved to the body
LIGHTNESS_PASS = replace(REGIONS, fallback_shapes=())  # the first ROI_shape pass alone
CHROMA_PASS = replace(REGIONS, shape=CHROMA_SHAPE, fallback_shapes=())  # the chroma pass alone


def _hough_lines(s: ShapeOptions) -> ShapeOptions:
    return replace(s, lines=replace(s.lines, source=LineSource.HOUGH))


# Ours with every pass's line pair from the paper's Hough segments only: no contour sides.
HOUGH_LINES = replace(  # the cluster unions also fall back on contour sides: off, for Hough pairs alone
    DEFAULT,
    shape=_hough_lines(DEFAULT.shape),
    fallback_shapes=tuple(map(_hough_lines, DEFAULT.fallback_shapes)),
    unions=None,
)


@dataclass(frozen=True)
class View:
    """One frame with its truth: image (H, W, 3) uint8 BGR, mask (H, W) bool, kind "gray"/"orange"/None;
    table2 only: lines (2, 3) the true silhouette lines, K (3, 3), radius m, distance m (camera-axis)."""

    image: NDArray[np.uint8]
    mask: NDArray[np.bool_]
    kind: str | None
    lines: NDArray[np.float64] | None = None
    K: NDArray[np.float64] | None = None
    radius: float | None = None
    distance: float = math.nan


def _iou(a: NDArray[np.bool_] | None, b: NDArray[np.bool_]) -> float:
    """Mask IoU; 0 for a missing mask (a miss counts as no overlap)."""
    if a is None:
        return 0.0
    return float(np.count_nonzero(a & b) / max(np.count_nonzero(a | b), 1))


def _line_errors(found: NDArray, true: NDArray, mask: NDArray[np.bool_]) -> tuple[float, float]:
    """(offset px, angle deg), the worse of the two silhouette lines: each true line's point nearest the mask's
    centroid against the found line nearest that point (its distance, the angle between the lines)."""
    vs, us = np.nonzero(mask)
    c = np.array([us.mean(), vs.mean()])
    off = ang = 0.0
    for t in true:
        t = t / np.linalg.norm(t[:2])
        foot = np.r_[c - (t[:2] @ c + t[2]) * t[:2], 1.0]
        ln = min(found, key=lambda ln: abs(ln @ foot))
        off = max(off, abs(float(ln @ foot)))
        ang = max(ang, math.degrees(math.acos(min(1.0, abs(float(ln[:2] @ t[:2]))))))
    return off, ang


def _max_line_offset(found: NDArray, true: NDArray, mask: NDArray[np.bool_]) -> float:
    """Largest distance (px) from a true silhouette line's points on the mask to the nearer found line."""
    vs, us = np.nonzero(mask)
    worst = 0.0
    for t in true:
        near = np.abs(us * t[0] + vs * t[1] + t[2]) < 1.0
        P = np.stack([us[near], vs[near], np.ones(np.count_nonzero(near))], axis=1)
        worst = max(worst, float(min(np.abs(P @ ln).max() for ln in found)))
    return worst


def _hit(det: Detection, view: View) -> bool:
    """Found, on the pipe: present with mask IoU over 0.5."""
    return det.present and _iou(det.mask, view.mask) > 0.5


def _table2_view(i: int, kind: str, seed: int) -> View:
    from robots.sim.dataset import _table2_frame

    rec, files = _table2_frame(i, kind, seed)
    image = cv2.imdecode(np.frombuffer(files[rec["image"]], np.uint8), cv2.IMREAD_COLOR)
    mask = cv2.imdecode(np.frombuffer(files[rec["mask"]], np.uint8), cv2.IMREAD_GRAYSCALE) > 0
    target = rec["target"]
    if not target["present"]:
        return View(image, mask, None)
    cyl = target["cylinder_cam"]
    p, a = np.array(cyl["axis_point_m"]), np.array(cyl["axis_dir"])
    return View(
        image,
        mask,
        target["kind"],
        np.array(target["image_lines"]),
        np.array(rec["intrinsics"]["K"]),
        cyl["radius_m"],
        float(np.linalg.norm(p - (p @ a) * a / (a @ a))),
    )


def _wrist_view(seed: int) -> View:
    """The wrist camera at ~0.45 m from a 3 cm pipe, looking at it along the stereo ray, a few degrees and
    centimetres off (as the approach trials see it), in the lab-air preset."""
    from approach.trials import LAB_AIR
    from approach.viewpoint import viewpoint_pose
    from robots.frames import T_from_translation_rotvec
    from robots.sim.cell import make_lab_cell
    from robots.sim.render import render
    from robots.sim.water import apply_water

    kind = ("gray", "orange")[seed % 2]
    rng = np.random.default_rng(seed)
    cell = make_lab_cell(seed, water=LAB_AIR, target=kind, supersample=True, radius=0.03)
    cyl = cell.randomize_cylinder(rng, kind=kind)
    T = viewpoint_pose(cyl.axis_point, cyl.axis_dir, cyl.axis_point - cell.truth.T_base_stereo[:3, 3], 0.45)
    T = T @ T_from_translation_rotvec(rng.normal(0, 0.02, 3), rng.normal(0, math.radians(4), 3))
    intr = cell.eye_in_hand.intrinsics
    r = render(cell.scene, intr, T, supersample=True)
    return View(apply_water(r.image, r.depth, LAB_AIR, rng, K=intr.K), r.target_mask, kind)


def _stereo_left_view(seed: int) -> View:
    """The lab cell's stereo-left camera (~1.3 m) on a 5 cm pipe, 0.4-0.6 m long, in the lab-air preset."""
    from approach.trials import LAB_AIR
    from robots.sim.cell import make_lab_cell
    from robots.sim.render import render
    from robots.sim.water import apply_water

    kind = ("gray", "orange")[seed % 2]
    rng = np.random.default_rng(seed)
    cell = make_lab_cell(seed, water=LAB_AIR, target=kind, supersample=True, radius=0.05)
    cell.randomize_cylinder(rng, kind=kind, length_range=(0.4, 0.6))
    intr = cell.stereo.left_intrinsics
    r = render(cell.scene, intr, cell.truth.T_base_stereo, supersample=True)
    return View(apply_water(r.image, r.depth, LAB_AIR, rng, K=intr.K), r.target_mask, kind)


@pytest.fixture(scope="module")
def table2() -> list[View]:
    from robots.sim.dataset import _table2_plan

    plan = _table2_plan(965, TABLE2_SEED)
    return [_table2_view(i, plan[i], TABLE2_SEED) for i in range(TABLE2_FRAMES)]


@pytest.fixture(scope="module")
def table2_found(table2: list[View]) -> list[Detection]:
    """The default detector on each table2 frame, with the frame's K and radius where there is a target."""
    return [detect(v.image, DEFAULT if v.kind is None else replace(DEFAULT, K=v.K, radius=v.radius)) for v in table2]


@pytest.fixture(scope="module")
def wrist() -> list[View]:
    return [_wrist_view(s) for s in WRIST_SEEDS]


@pytest.fixture(scope="module")
def wrist_found(wrist: list[View]) -> list[Detection]:
    return [detect(v.image, DEFAULT) for v in wrist]


def test_table2_recall_and_false_positive_rate(table2: list[View], table2_found: list[Detection]) -> None:
    for kind, floor in (("gray", 0.9), ("orange", 0.95)):
        found = [d.present for v, d in zip(table2, table2_found, strict=True) if v.kind == kind]
        # Measured: gray 30/30, orange 45/45.
        assert np.mean(found) >= floor, f"{kind} recall {np.mean(found):.3f} ({len(found)} frames)"
    empty = [d.present for v, d in zip(table2, table2_found, strict=True) if v.kind is None]
    assert len(empty) == 21
    assert sum(empty) <= 1  # measured 0 of the 21 frames without a target


def test_table2_masks_lines_and_mono_distance(table2: list[View], table2_found: list[Detection]) -> None:
    pairs = [(v, d) for v, d in zip(table2, table2_found, strict=True) if v.kind is not None and d.present]
    assert len(pairs) >= 70  # of 75 targets; measured 75
    iou = [_iou(d.mask, v.mask) for v, d in pairs]
    errors = np.array([_line_errors(d.lines, v.lines, v.mask) for v, d in pairs])
    dist_err = [abs(d.mono.distance - v.distance) / v.distance for v, d in pairs]
    # Mean mask IoU of the detections: measured 0.697 (the Table II target is 0.7).
    assert np.mean(iou) > 0.65
    # Line offset at the pipe's middle and angle to the true silhouette line, the worse line of each frame:
    # medians measured 6.8 px and 0.91 deg (1.8-3 m in turbid water, 640 x 480).
    assert np.median(errors[:, 0]) < 9.0
    assert np.median(errors[:, 1]) < 1.5
    # Mono distance (Eq. 1-2) from those lines, against the true camera-axis distance: median relative error
    # measured 0.184 (a line a few pixels off on a pipe 20-70 px wide moves the distance by that share).
    assert np.median(dist_err) < 0.23


def test_chroma_pass_covers_gray_pipes_the_lightness_pass_splits(table2: list[View]) -> None:
    # Shading splits a gray pipe's lightness residual into a lit and a shadowed strip; the chroma residual is
    # uniform across the body. Each pass alone, on the set's 30 gray pipes.
    gray = [v for v in table2 if v.kind == "gray"]
    lightness = [_iou(detect(v.image, LIGHTNESS_PASS).mask, v.mask) for v in gray]
    chroma = [_iou(detect(v.image, CHROMA_PASS).mask, v.mask) for v in gray]
    split = [i for i, x in enumerate(lightness) if x < 0.5]  # nothing found, or a part of the body
    assert len(split) >= 10  # measured 23 of 30: the lightness pass alone rarely finds a whole gray pipe
    better = np.mean([chroma[i] > lightness[i] for i in split])
    assert better >= 0.6  # of those, the chroma pass covers more of the pipe: measured 0.74 (17 of 23)
    # Mean IoU over the 30 (a miss counts 0): measured 0.458 (chroma) vs 0.370 (lightness).
    assert np.mean(chroma) > np.mean(lightness) + 0.04


def test_body_extent_moves_lines_off_the_shadow_onto_the_pipe(
    table2: list[View], table2_found: list[Detection]
) -> None:
    # The accepted region is often the pipe's shadowed half with its floor shadow; the floor-line residual profile
    # across it shows where the body ends, and the lines move there.
    targets = [(v, d) for v, d in zip(table2, table2_found, strict=True) if v.kind is not None]
    moved = []
    for v, after in targets:
        if after.present and after.quality["body_moved"] == 1.0:
            before = detect(v.image, REGIONS)
            assert before.present  # the body extent only moves the lines of an accepted region
            moved.append((v, before, after))
    assert len(moved) >= 0.4 * len(targets)  # measured 48 of 75
    gain = [_iou(a.mask, v.mask) - _iou(b.mask, v.mask) for v, b, a in moved]
    off_before = np.array([_max_line_offset(b.lines, v.lines, v.mask) for v, b, a in moved])
    off_after = np.array([_max_line_offset(a.lines, v.lines, v.mask) for v, b, a in moved])
    assert np.mean(np.array(gain) > 0) >= 0.7  # the mask IoU rises on 0.81 of them
    assert np.mean(gain) > 0.08  # mean IoU gain measured 0.131
    assert np.mean(off_after < off_before) >= 0.7  # the worse line's largest offset drops on 0.81 of them
    assert np.median(off_after) < 0.75 * np.median(off_before)  # medians 15.2 -> 8.9 px


def test_contour_sides_find_pipes_where_the_hough_pair_fails(
    table2: list[View], table2_found: list[Detection], wrist: list[View], wrist_found: list[Detection]
) -> None:
    # Close-up pipes and ragged region outlines break the paper's long Hough segments; the contour sides measure
    # the region's outline directly. Over the table2 targets and the wrist views: the frames the detector with
    # Hough-only line pairs finds nothing on, and how many of them ours hits (IoU > 0.5).
    views = [v for v in table2 if v.kind is not None] + wrist
    ours = [d for v, d in zip(table2, table2_found, strict=True) if v.kind is not None] + wrist_found
    missed = [i for i, v in enumerate(views) if not detect(v.image, HOUGH_LINES).present]
    assert len(missed) >= 5  # measured 11 of 91 (3 table2 targets, 8 of the 16 wrist views)
    assert np.mean([_hit(ours[i], views[i]) for i in missed]) >= 0.75  # measured 10 of 11


def test_wrist_views_found(wrist: list[View], wrist_found: list[Detection]) -> None:
    iou = np.array([_iou(d.mask, v.mask) for v, d in zip(wrist, wrist_found, strict=True)])
    # Measured: all 16 present and over 0.85, median 0.98 (view 12, a gray pipe, was on the wrong region, IoU
    # 0.08, before candidates were ranked by body evidence; detect.evidence).
    assert np.mean(iou > 0.8) >= 0.9
    assert np.median(iou) > 0.9


def test_fallback_passes_run_only_while_the_evidence_is_weak(wrist: list[View], wrist_found: list[Detection]) -> None:
    first = [detect(v.image, replace(DEFAULT, fallback_shapes=())) for v in wrist]
    for f, d in zip(first, wrist_found, strict=True):
        if f.present and f.quality["strength"] >= DEFAULT.rank.confident_strength:
            # the first pass found a confident body (detect.evidence.RankOptions): the fallbacks never ran
            assert d.present and np.array_equal(f.lines, d.lines) and np.array_equal(f.mask, d.mask)
    rescued = [_hit(d, v) for f, d, v in zip(first, wrist_found, wrist, strict=True) if not f.present]
    # A close-up pipe covers much of the first pass's 60 px background window: the first pass alone finds
    # nothing on 6 of the 16 views (measured), the fallback passes hit all 6.
    assert len(rescued) >= 3
    assert np.mean(rescued) >= 0.75


def test_stereo_left_views_found() -> None:
    views = [_stereo_left_view(s) for s in STEREO_SEEDS]
    iou = np.array([_iou(detect(v.image, DEFAULT).mask, v.mask) for v in views])
    # Measured: all 8 found, IoU 0.80-0.90, mean 0.88 (all 16 of seeds range(16) over 0.8 when this was written).
    assert np.mean(iou > 0.5) >= 7 / 8
    assert np.mean(iou) > 0.8
