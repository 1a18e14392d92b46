"""The full path's failure diagnosis: each view's contour error against the true contours, the cause named per
failed or unreliable pair, and the table of them."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from detect.evaluation.pose import (
    FitRecord,
    PoseErrors,
    contour_error_px,
    diagnose_pair,
    failure_table,
)
from detect.geometry import CylinderAxis
from detect.pipeline import Detection
from detect.silhouette_stereo import contour_lines_in_view
from detect.stereo_pipeline import StereoDetection

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
# A rectified pair: identity rotation, the right camera 0.1 m along +x (P2[0, 3] = -f B).
RECT = SimpleNamespace(R1=np.eye(3), P1=np.hstack([K, np.zeros((3, 1))]),
                       P2=np.hstack([K, np.array([[-60.0], [0.0], [0.0]])]))  # fmt: skip
TRUTH = CylinderAxis([0.02, 0.01, 1.2], [0.3, 1.0, 0.1], 0.04, "stereo")


def _detection(lines: np.ndarray) -> Detection:
    """A detection whose two lines span rows 100-380 (their segments)."""
    seg = []
    for a, b, c in lines:
        v0, v1 = 100.0, 380.0
        seg.append([-(b * v0 + c) / a, v0, -(b * v1 + c) / a, v1])
    return Detection(True, None, lines, (0, 0, 10, 10), None, {}, segments=np.array(seg))


def _true_lines(view: str) -> np.ndarray:
    T = np.eye(4)
    if view == "right":
        T[0, 3] = -0.1
    return contour_lines_in_view(TRUTH.point, TRUTH.direction, TRUTH.radius, K, T)


def test_contour_error_is_the_distance_from_the_true_contours():
    for view in ("left", "right"):
        true = _true_lines(view)
        assert contour_error_px(_detection(true), TRUTH, RECT, view) < 1e-6
        moved = true.copy()
        moved[1, 2] -= 4.0  # one contour 4 px off (the lines are normalised: c is the offset in px)
        assert abs(contour_error_px(_detection(moved), TRUTH, RECT, view) - 4.0) < 1e-6
    # The left view's contours are not the right view's: the disparity (f B / Z = 50 px) shows.
    assert contour_error_px(_detection(_true_lines("right")), TRUTH, RECT, "left") > 40.0
    assert math.isinf(contour_error_px(None, TRUTH, RECT, "left"))


def test_the_cause_names_the_failed_estimate():
    ok, bad = PoseErrors(0.01, 0.002, 0.0), PoseErrors(0.2, 0.1, 0.0)
    fused = SimpleNamespace(reliable=False, trusted=True, used=("silhouette",), conflicts={}, axis=TRUTH)
    sil = SimpleNamespace(degenerate=False)

    def det(left_lines, right_lines):
        return StereoDetection(False, "x", mono=_detection(left_lines), right=_detection(right_lines),
                               silhouette=sil, fused=fused)  # fmt: skip

    errs = {"cloud": bad, "mono": bad, "silhouette": bad, "fused": bad}
    shadow = _true_lines("left") + [0.0, 0.0, -30.0]  # both lines 30 px aside: another object's outline
    assert diagnose_pair(det(shadow, _true_lines("right")), errs, TRUTH, RECT)[0] == "left ROI off the pipe"
    one_side = _true_lines("left")
    one_side[0, 2] -= 6.0
    assert diagnose_pair(det(one_side, _true_lines("right")), errs, TRUTH, RECT)[0] == "left contours off"
    right_off = _true_lines("right")
    right_off[0, 2] -= 6.0
    assert diagnose_pair(det(_true_lines("left"), right_off), errs, TRUTH, RECT)[0] == (
        "right contours missing or wrong")  # fmt: skip
    both_fine = det(_true_lines("left"), _true_lines("right"))
    assert diagnose_pair(both_fine, {**errs, "silhouette": ok}, TRUTH, RECT)[0] == "fusion's choice"
    assert diagnose_pair(both_fine, {**errs, "fused": ok}, TRUTH, RECT)[0] == "unreliable: too uncertain"
    assert diagnose_pair(both_fine, errs, TRUTH, RECT)[0] == "silhouette and cloud off"
    trusted = StereoDetection(False, "x", mono=both_fine.mono, right=both_fine.right, silhouette=sil,
                              fused=SimpleNamespace(**{**vars(fused), "reliable": True}))  # fmt: skip
    assert diagnose_pair(trusted, errs, TRUTH, RECT)[0] == "reliable but wrong: silhouette and cloud off"
    assert diagnose_pair(trusted, {**errs, "fused": ok}, TRUTH, RECT) == ("", "")
    assert diagnose_pair(StereoDetection(False, "nothing"), errs, TRUTH, RECT)[0] == "no estimate"
    # Chosen by the pair search: the mono detections are not the estimate's; its four-line fit is reported.
    pair_sil = SimpleNamespace(degenerate=False, chi2=36.0, dof=8)
    paired = StereoDetection(False, "x", mono=None, silhouette=pair_sil, fused=fused, paired=True)
    cause, detail = diagnose_pair(paired, {**errs, "fused": ok}, TRUTH, RECT)
    assert cause == "unreliable: too uncertain"
    assert detail.startswith("pair search, four-line chi2/dof 4.5") and "inf" not in detail


def test_the_failure_table_lists_the_diagnosed_pairs():
    def rec(sample, method, success, cause=""):
        return FitRecord(sample, 0, method, 1.0, 3.0, 0.5, 10.0, 0, math.nan, False, success, cause=cause)

    records = [rec("a", "silhouette", True), rec("a", "fused", False, "fusion's choice"),
               rec("b", "fused", True), rec("c", "fused", False, "fusion's choice")]  # fmt: skip
    table = failure_table(records)
    assert "| a | fusion's choice | 1.0 / 3 / 0.5 ok |" in table and "| b |" not in table and "| c |" in table
    assert "Causes: fusion's choice 2." in table
    assert failure_table([rec("b", "fused", True)]) == ""
