"""The real-photo scoring (detect.evaluation.real): geometry and scoring on synthetic labels and detections, the
label files' checks, and (realdata) the figures the real-pipes-dev README states for today's detector."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from detect.evaluation.detection import FrameResult, build_report, on_target, truth_axes
from detect.evaluation.real import (
    AxisLabel,
    ImageLabel,
    RealReport,
    angle_diff_deg,
    detection_axis_deg,
    evaluate_dir,
    evaluate_negatives,
    false_alarm_table,
    load_labels,
    negative_images,
    point_segment_distance,
    save_contact_sheet,
    save_false_alarm_sheet,
    score_image,
    split_of,
    split_report,
    write_report,
)
from detect.pipeline import Detection, DetectOptions

ROOT = Path(__file__).resolve().parents[2]

W, H = 400, 300  # px, synthetic image; diagonal 500 px, so 3 % of it is 15 px


def _line_through(p, angle_deg: float) -> np.ndarray:
    """Normalised (a, b, c) of the line through p (u, v) at angle_deg (from x, v down)."""
    d = np.array([math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))])
    n = np.array([-d[1], d[0]])
    return np.array([n[0], n[1], -float(n @ np.asarray(p, float))])


def _det(centroid, angle_deg: float, *, half=5, flip_second=False) -> Detection:
    """A present detection: a (2 half + 1)^2 px square mask centred on ``centroid``, two lines at ``angle_deg``."""
    mask = np.zeros((H, W), bool)
    u, v = centroid
    mask[v - half : v + half + 1, u - half : u + half + 1] = True
    lines = np.stack([_line_through(centroid, angle_deg), _line_through(centroid, angle_deg)])
    if flip_second:
        lines[1] *= -1.0  # the same line, the opposite orientation: the axis must not change
    return Detection(True, mask, lines, None, None, {}, score=1.0)


ABSENT = Detection(False, None, None, None, None, {})
HORIZONTAL = ImageLabel("pos.png", True, (AxisLabel((100.0, 150.0), (300.0, 150.0), 10.0),))


def test_split_holds_out_every_third_positive_and_negative_by_name():
    labels = [ImageLabel(f"p{i}.png", True, HORIZONTAL.axes) for i in (3, 1, 5, 2, 4, 6, 7)]
    labels += [ImageLabel(f"n{i}.png", False) for i in (2, 1, 3)]
    which = split_of(labels)
    assert sorted(f for f, s in which.items() if s == "held-out") == ["n3.png", "p3.png", "p6.png"]
    assert split_of(list(reversed(labels))) == which  # by name, not by order
    with pytest.raises(ValueError, match="split"):
        split_report(labels, RealReport(()), "dev")


# ------------------------------------------------------------------------------------------------ geometry
def test_point_segment_distance_inside_and_beyond_the_ends():
    a, b = (0.0, 0.0), (10.0, 0.0)
    assert point_segment_distance((5, 3), a, b) == pytest.approx(3.0)
    assert point_segment_distance((13, 4), a, b) == pytest.approx(5.0)  # beyond b: distance to the end (3-4-5)
    assert point_segment_distance((-3, -4), a, b) == pytest.approx(5.0)


@pytest.mark.parametrize(("a", "b", "want"), [(179.0, 1.0, 2.0), (0.0, 90.0, 90.0), (10.0, 190.0, 0.0),
                                               (170.0, 5.0, 15.0), (45.0, 44.0, 1.0)])  # fmt: skip
def test_angle_diff_wraps_at_180(a, b, want):
    assert angle_diff_deg(a, b) == pytest.approx(want)
    assert angle_diff_deg(b, a) == pytest.approx(want)


def test_detection_axis_is_the_mean_direction_and_ignores_line_signs():
    lines = np.stack([_line_through((0, 0), 179.0), _line_through((0, 10), 1.0)])
    assert angle_diff_deg(detection_axis_deg(lines), 0.0) == pytest.approx(0.0, abs=1e-9)  # not 90
    lines[0] *= -1.0
    assert angle_diff_deg(detection_axis_deg(lines), 0.0) == pytest.approx(0.0, abs=1e-9)
    assert detection_axis_deg(np.stack([_line_through((0, 0), 30.0)] * 2)) == pytest.approx(30.0)
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        detection_axis_deg(np.zeros((3, 3)))


# ------------------------------------------------------------------------------------------------ scoring
def test_on_target_centroid_distance_to_the_segment():
    # Tolerance 10 + 15 px. 24 px above the axis: on target; 26 px: off; beyond the segment's end counts the end.
    s = score_image(HORIZONTAL, _det((200, 126), 0.0), (W, H))
    assert s.on_target and s.centroid_px == pytest.approx(24.0) and s.outcome == "on-target"
    s = score_image(HORIZONTAL, _det((200, 124), 0.0), (W, H))
    assert not s.on_target and s.centroid_px == pytest.approx(26.0) and s.outcome == "off-target"
    s = score_image(HORIZONTAL, _det((320, 150), 0.0), (W, H))
    assert s.on_target and s.centroid_px == pytest.approx(20.0)


def test_on_target_angle_tolerance_wraps_at_180():
    s = score_image(HORIZONTAL, _det((200, 150), 170.0), (W, H))
    assert s.on_target and s.angle_err_deg == pytest.approx(10.0)
    s = score_image(HORIZONTAL, _det((200, 150), 160.5), (W, H))
    assert s.on_target and s.angle_err_deg == pytest.approx(19.5)
    s = score_image(HORIZONTAL, _det((200, 150), 159.0), (W, H))
    assert not s.on_target and s.angle_err_deg == pytest.approx(21.0)
    s = score_image(HORIZONTAL, _det((200, 150), 21.0, flip_second=True), (W, H))
    assert not s.on_target and s.angle_err_deg == pytest.approx(21.0)


def test_the_matching_axis_wins_over_a_nearer_one():
    lab = ImageLabel("two.png", True, (AxisLabel((100.0, 150.0), (300.0, 150.0), 10.0),
                                       AxisLabel((200.0, 50.0), (200.0, 250.0), 10.0)))  # fmt: skip
    s = score_image(lab, _det((205, 150), 90.0), (W, H))  # on both centroid-wise; only the vertical one by angle
    assert s.on_target and s.angle_err_deg == pytest.approx(0.0) and s.centroid_px == pytest.approx(5.0)


def test_a_detection_off_the_pipe_counts_as_a_false_alarm_and_a_miss():
    neg = ImageLabel("neg.png", False)
    scores = (
        score_image(HORIZONTAL, _det((200, 150), 0.0), (W, H)),  # on target
        score_image(HORIZONTAL, _det((200, 60), 0.0), (W, H)),  # off the pipe
        score_image(HORIZONTAL, ABSENT, (W, H)),  # miss
        score_image(neg, _det((50, 50), 0.0), (W, H)),  # false alarm
        score_image(neg, ABSENT, (W, H)),  # correct empty
    )
    assert [s.outcome for s in scores] == ["on-target", "off-target", "miss", "false alarm", "correct empty"]
    t = RealReport(scores).totals()
    assert (t["positives"], t["negatives"]) == (3, 2)
    assert t["plain_detected"] == 2 and t["plain_recall"] == pytest.approx(2 / 3)
    assert t["plain_precision"] == pytest.approx(2 / 3)  # 2 on positives, 1 on a negative
    assert t["on_target"] == 1 and t["on_target_recall"] == pytest.approx(1 / 3)  # the off-target one is a miss
    assert t["false_alarms_on_target"] == 2  # ... and a false alarm
    assert t["on_target_precision"] == pytest.approx(1 / 3)
    assert t["false_alarms_negatives"] == 1
    assert t["angle_err_median_deg"] == pytest.approx(0.0)


def test_a_negative_has_no_on_target_value():
    s = score_image(ImageLabel("neg.png", False), ABSENT, (W, H))
    assert s.on_target is None and math.isnan(s.centroid_px) and math.isnan(s.angle_err_deg)


# ------------------------------------------------------------------------------------------------ label files
def _write_dir(root: Path, labels: str, axes: str) -> Path:
    (root / "images").mkdir(parents=True)
    img = np.full((H, W, 3), 90, np.uint8)
    cv2.line(img, (100, 150), (300, 150), (0, 128, 255), 20)
    for name in ("pos.png", "neg.png"):
        cv2.imwrite(str(root / "images" / name), img if name == "pos.png" else np.full((H, W, 3), 90, np.uint8))
    (root / "labels.csv").write_text(labels)
    (root / "axes.csv").write_text(axes)
    return root


GOOD_LABELS = "notes,present,file\nx,1,pos.png\n,0,neg.png\n"  # columns in any order, extra columns ignored
GOOD_AXES = "file,axis,x1,y1,x2,y2,angle_deg,halfwidth_px\npos.png,0,100,150,300,150,0.0,10\n"


def test_load_labels_reads_columns_by_name(tmp_path):
    labels = load_labels(_write_dir(tmp_path, GOOD_LABELS, GOOD_AXES))
    assert [(x.file, x.present, len(x.axes)) for x in labels] == [("pos.png", True, 1), ("neg.png", False, 0)]
    assert labels[0].axes[0].angle_deg == pytest.approx(0.0)


@pytest.mark.parametrize(("labels", "axes", "match"), [
    ("file,label\npos.png,1\n", GOOD_AXES, "missing column.*present"),
    ("file,present\npos.png,yes\n", GOOD_AXES, "0 or 1"),
    ("file,present\npos.png,1\npos.png,1\n", GOOD_AXES, "labelled twice"),
    ("file,present\nnone.png,1\n", GOOD_AXES, "not found"),
    (GOOD_LABELS, "file,x1,y1,x2,y2\npos.png,1,2,3,4\n", "missing column.*halfwidth_px"),
    (GOOD_LABELS, "file,x1,y1,x2,y2,halfwidth_px\npos.png,1,2,3,x,5\n", "'y2' is not a number"),
    (GOOD_LABELS, "file,x1,y1,x2,y2,halfwidth_px\nneg.png,1,2,30,4,5\n", "present=0 but has an axis"),
    (GOOD_LABELS, "file,x1,y1,x2,y2,halfwidth_px\nother.png,1,2,30,4,5\n", "not in labels.csv"),
    (GOOD_LABELS, "file,x1,y1,x2,y2,halfwidth_px\n", "no axis row"),
    (GOOD_LABELS, "file,x1,y1,x2,y2,halfwidth_px\npos.png,1,2,1,2,5\n", "zero length"),
    (GOOD_LABELS, "file,x1,y1,x2,y2,halfwidth_px\npos.png,1,2,30,4,0\n", "halfwidth_px must be > 0"),
    (GOOD_LABELS, "file,x1,y1,x2,y2,angle_deg,halfwidth_px\npos.png,0,0,100,0,90,5\n", "disagrees"),
])  # fmt: skip
def test_load_labels_refuses_a_malformed_directory(tmp_path, labels, axes, match):
    root = _write_dir(tmp_path, labels, axes)
    with pytest.raises((ValueError, FileNotFoundError), match=match):
        load_labels(root)


def test_the_script_refuses_a_malformed_directory_with_one_line(tmp_path):
    root = _write_dir(tmp_path / "d", "file,label\npos.png,1\n", GOOD_AXES)
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "eval_real.py"), str(root), "--out",
                        str(tmp_path / "out")], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})  # fmt: skip
    err = r.stderr.strip()
    assert r.returncode == 2, r.stderr
    assert err.startswith("error:") and "present" in err and "\n" not in err
    assert not (tmp_path / "out").exists()  # nothing written, the folder not left behind


def test_evaluate_and_write_a_synthetic_directory(tmp_path):
    root = _write_dir(tmp_path / "d", GOOD_LABELS, GOOD_AXES)
    labels, dets, report = evaluate_dir(root)
    assert len(dets) == len(report.scores) == 2
    paths = write_report(tmp_path / "out", "synthetic", report)
    sheet = save_contact_sheet(tmp_path / "out" / "sheet.png", root, labels, dets, report)
    assert [p.name for p in paths] == ["table.md", "table.csv"]
    assert paths[1].read_text().splitlines()[0].startswith("file,label,detected,on_target,angle_err_deg")
    assert cv2.imread(str(sheet)) is not None


def test_the_tuning_split_never_reads_the_held_out_images(tmp_path):
    # Negatives n0, n1, n2: n2 (sorted index 2) is held out. Its file is not an image: only reading it fails.
    root = _write_dir(tmp_path / "d", GOOD_LABELS + ",0,n0.png\n,0,n1.png\n,0,n2.png\n", GOOD_AXES)
    for name in ("n0.png", "n1.png"):
        cv2.imwrite(str(root / "images" / name), np.full((H, W, 3), 90, np.uint8))
    (root / "images" / "n2.png").write_bytes(b"not an image")
    labels, dets, report = evaluate_dir(root, split="tune")
    assert sorted(lab.file for lab in labels) == ["n0.png", "n1.png", "neg.png", "pos.png"]
    assert len(dets) == len(report.scores) == 4
    with pytest.raises(ValueError, match="n2.png"):
        evaluate_dir(root)  # "all" reads it
    with pytest.raises(ValueError, match="split"):
        evaluate_dir(root, split="dev")


def test_a_folder_of_negatives_is_scored_image_by_image(tmp_path):
    folder = tmp_path / "neg"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), np.full((H, W, 3), 90, np.uint8))
    cv2.imwrite(str(folder / "b.jpg"), np.full((H, W, 3), 120, np.uint8))
    (folder / "notes.txt").write_text("not an image")
    found = evaluate_negatives(folder)
    assert [name for name, _ in found] == ["a.png", "b.jpg"]
    assert not any(det.present for _, det in found)  # flat grey: nothing to detect
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no images"):
        negative_images(tmp_path / "empty")
    # The false alarms' table (what let them through) and sheet: only the detections, each with its values.
    alarm = replace(_det((200, 150), 0.0), quality={"p": 0.42, "across": 0.61})
    table = false_alarm_table([("a.png", ABSENT), ("b.jpg", alarm)])
    assert "a.png" not in table and "| b.jpg | 0.42 |" in table and "0.61" in table
    assert save_false_alarm_sheet(tmp_path / "fa.png", [(folder / "a.png", ABSENT)]) is None
    sheet = save_false_alarm_sheet(tmp_path / "fa.png", [(folder / "a.png", ABSENT), (folder / "b.jpg", alarm)])
    h, w = cv2.imread(str(sheet)).shape[:2]
    assert w == 4 * 400 + 3 * 6 and h > 300  # a row of four 400 x 300 tiles (one drawn), 6 px apart; its caption


# ------------------------------------------------------------------------------------------------ real data
@pytest.mark.realdata
def test_real_pipes_dev_reproduces_the_readme(shared_data, tmp_path):
    """real-pipes-dev with the default detector (body evidence, detect.evidence, and the learned verifier,
    detect.verifier): on-target 7 of 8 (the README's 3 of 8 was the detector before both), none off the pipe (the
    verifier vetoes the grey toy beside the lying can; the can itself gets no ROI_shape region), 1 false alarm
    on the 11 negatives (2 with the verifier or the flat-patch refusal, detect.flat_patch, alone: together they
    refuse the diver's body and the candidate after it). Per split (detect.evaluation.real): tuning 5 of 6,
    nothing off the pipe and no false alarm on its 8 negatives; held-out (measured once, after every choice) 2 of
    2 (uw_pos_08 from a union of touching clusters, detect.roi.cluster_unions) and 1 false alarm on its 3
    negatives. A detector change that moves these figures must update this test (and say so)."""
    root = shared_data / "real-pipes-dev"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    labels, dets, report = evaluate_dir(root)
    t = report.totals()
    assert (t["positives"], t["negatives"]) == (8, 11)
    assert t["on_target"] == 7
    assert t["off_target"] == 0
    assert t["false_alarms_negatives"] == 1
    assert t["plain_detected"] == 7
    errs = report.angle_errors_deg
    assert len(errs) == 7 and all(e <= 20.0 for e in errs)
    assert np.median(errs) <= 3.0  # hand-drawn labels are +-3 deg
    tune, held = (split_report(labels, report, s).totals() for s in ("tune", "held-out"))
    assert (tune["positives"], tune["negatives"], held["positives"], held["negatives"]) == (6, 8, 2, 3)
    assert (tune["on_target"], tune["off_target"], tune["false_alarms_negatives"]) == (5, 0, 0)
    assert (held["on_target"], held["off_target"], held["false_alarms_negatives"]) == (2, 0, 1)
    sheet = save_contact_sheet(tmp_path / "sheet.png", root, labels, dets, report)
    assert cv2.imread(str(sheet)).shape[1] > 1000  # four tiles a row


@pytest.mark.realdata
@pytest.mark.slow
def test_real_pipes_dev_with_the_hand_rule_alone(shared_data):
    """Without the verifier (DetectOptions(verifier=None)): on-target 7 of 8 and one detection off the pipe (the
    grey toy beside the lying can, tuning split), the same 2 false alarms on the negatives (held-out)."""
    root = shared_data / "real-pipes-dev"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    labels, _, hand = evaluate_dir(root, DetectOptions(verifier=None))
    h = hand.totals()
    assert (h["on_target"], h["off_target"], h["false_alarms_negatives"]) == (7, 1, 2)
    ht, hh = (split_report(labels, hand, s).totals() for s in ("tune", "held-out"))
    assert (ht["on_target"], ht["off_target"], ht["false_alarms_negatives"]) == (5, 1, 0)
    assert (hh["on_target"], hh["off_target"], hh["false_alarms_negatives"]) == (2, 0, 2)


# ------------------------------------------------------------------------ the simulator scored on target
def _band_mask(centre, angle_deg: float, length: float, width: float) -> np.ndarray:
    """(H, W) bool: a length x width px band centred on ``centre`` along ``angle_deg``."""
    box = cv2.boxPoints(((float(centre[0]), float(centre[1])), (length, width), angle_deg))
    mask = np.zeros((H, W), np.uint8)
    cv2.fillPoly(mask, [np.round(box).astype(np.int32)], 1)
    return mask.astype(bool)


def test_truth_axes_are_the_pieces_principal_axes():
    mask = _band_mask((150, 120), 30.0, 200, 20) | _band_mask((330, 240), 90.0, 80, 10)
    mask[10:13, 10:13] = True  # 9 px: below min_pixels, no target
    axes = sorted(truth_axes(mask), key=lambda a: a.p1[0] + a.p2[0])
    assert len(axes) == 2
    long, short = axes
    assert angle_diff_deg(long.angle_deg, 30.0) < 1.0 and angle_diff_deg(short.angle_deg, 90.0) < 1.0
    # Length and halfwidth to a pixel or two (the band's rasterised ends and sides).
    assert math.dist(long.p1, long.p2) == pytest.approx(200, abs=3) and long.halfwidth_px == pytest.approx(10, abs=1)
    assert math.dist(short.p1, short.p2) == pytest.approx(80, abs=3) and short.halfwidth_px == pytest.approx(5, abs=1)
    # A thin occluder across the pipe (2 px) leaves it one target; a wide gap splits it.
    cut = _band_mask((150, 120), 30.0, 200, 20) & ~_band_mask((150, 120), 120.0, 60, 2)
    assert len(truth_axes(cut)) == 1
    assert len(truth_axes(_band_mask((150, 120), 30.0, 200, 20) & ~_band_mask((150, 120), 120.0, 60, 20))) == 2
    with pytest.raises(ValueError, match="mask"):
        truth_axes(np.zeros((3, 4, 2), bool))


def test_on_target_against_a_truth_mask():
    mask = _band_mask((200, 150), 0.0, 200, 20)  # halfwidth 10 px + 15 px (3 % of the diagonal)
    assert on_target(_det((200, 150), 5.0), mask)
    assert on_target(_det((200, 126), 0.0), mask)  # 24 px off the axis
    assert not on_target(_det((200, 120), 0.0), mask)  # 30 px: the plank beside the pipe
    assert not on_target(_det((200, 150), 30.0), mask)  # across the pipe
    assert not on_target(ABSENT, mask) and not on_target(_det((200, 150), 0.0), np.zeros((H, W), bool))


def test_the_report_scores_off_target_detections_as_a_false_alarm_and_a_miss():
    def frame(i, kind, detected, on):
        return FrameResult(i, kind, kind is not None, detected, math.nan, math.nan, math.nan, 1.0, {}, on_target=on)

    frames = [frame(0, "orange", True, True), frame(1, "orange", True, False), frame(2, "gray", False, False),
              frame(3, None, True, None), frame(4, None, False, None)]  # fmt: skip
    rep = build_report(frames)
    assert rep.counts["total"] == {"TP": 2, "FN": 1, "TN": 1, "FP": 1}  # the paper's scoring: 1 is a hit
    assert rep.counts_on_target["total"] == {"TP": 1, "FN": 2, "TN": 1, "FP": 2}  # on target: 1 is both
    assert rep.counts_on_target["orange"] == {"TP": 1, "FN": 1, "TN": 1, "FP": 2}
    m = rep.metrics_on_target["total"]
    assert m["F"] == pytest.approx(100 * 2 / (2 + 2 + 2))
    assert m["1-FPR"] == rep.metrics["total"]["1-FPR"] == pytest.approx(50.0)  # the negatives' own rate
    assert m["accuracy"] == pytest.approx(100 * 2 / 5)  # frames 0 and 4 are right
    assert "total on target" in rep.table2_md
    # Without truth masks a detected positive cannot be scored on target: no such rows.
    assert build_report([frame(0, "orange", True, None)]).counts_on_target == {}
