"""The on-target rule (detect.evaluation.detection.truth_axes, on_target) against the truth of a drawn pipe that runs
out of the frame: the truth axis is the visible piece's, and the detections the detector makes on the verifier's
drawn pipes (scripts/train_verifier.py drawn_pipe: a fifth of the length at one end, the lit part of the width)
lie on it, while a plank beside the pipe, a band across it and one past its visible end do not."""

from __future__ import annotations

import math
from functools import cache

import cv2
import numpy as np
import pytest
from drawn_band import band_coverage

from detect.evaluation.detection import on_target, truth_axes
from detect.evaluation.real import angle_diff_deg
from detect.pipeline import Detection

SIZE = (640, 480)  # px (W, H); diagonal 800 px, so 3 % of it is 24 px
ANGLE = math.radians(30.0)
D = np.array([math.cos(ANGLE), math.sin(ANGLE)])  # along the pipe
N = np.array([-math.sin(ANGLE), math.cos(ANGLE)])  # across it
CENTRE = np.array([480.0, 240.0])  # px; the 560 px pipe leaves the frame on the right (u = 640)
INNER_END = CENTRE - 280.0 * D  # (237.5, 100): the end inside the frame
WIDTH = 60.0  # px


@cache
def _truth() -> np.ndarray:
    """(H, W) bool: the drawn pipe's truth mask (4 x 4 supersampled coverage, half covered or more)."""
    return band_coverage(SIZE, CENTRE, ANGLE, 560.0, WIDTH)[0] > 0.5


def _detection(centre, length: float, width: float, angle: float = ANGLE) -> Detection:
    """A detection whose mask is the length x width px band centred on ``centre`` (u, v) along ``angle`` rad, its
    lines the band's sides."""
    c = np.asarray(centre, dtype=np.float64)
    d, n = np.array([math.cos(angle), math.sin(angle)]), np.array([-math.sin(angle), math.cos(angle)])
    corners = [c + sd * length / 2 * d + sn * width / 2 * n for sd, sn in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    mask = np.zeros((SIZE[1], SIZE[0]), np.uint8)
    cv2.fillPoly(mask, [np.round(np.array(corners)).astype(np.int32)], 1)
    lines = np.array([[n[0], n[1], -(n @ c) + width / 2], [-n[0], -n[1], n @ c + width / 2]])
    return Detection(True, mask > 0, lines, None, None, {})


def test_the_truth_axis_of_a_pipe_running_out_of_the_frame_is_its_visible_piece():
    (ax,) = truth_axes(_truth())
    assert angle_diff_deg(ax.angle_deg, 30.0) < 0.5
    ends = sorted([np.array(ax.p1), np.array(ax.p2)], key=lambda p: p[0])
    assert np.linalg.norm(ends[0] - INNER_END) < 2.0
    # The visible piece ends at the frame (u = 639.5 on the axis at v = 332); the slanted cut's corners reach
    # 30 tan 30 deg = 17 px further along the axis, so the end lies that far out, not at the drawn end (u = 722).
    assert 0.0 < float((ends[1] - np.array([639.5, 332.1])) @ D) < 20.0
    assert ax.halfwidth_px == pytest.approx(WIDTH / 2, rel=0.05)  # the slanted cut lengthens the segment


def test_detections_on_part_of_a_drawn_pipe_are_on_target_and_beside_it_not():
    truth = _truth()
    visible = 280.0 + (639.5 - CENTRE[0]) / D[0]  # px of the axis inside the frame
    # A fifth of the visible length at the inner end (drawn_pipe seed 47: the region of the pipe's end).
    assert on_target(_detection(INNER_END + 0.1 * visible * D, 0.2 * visible, WIDTH), truth)
    # The lit part of the width, lines at -17 and +9 px of the axis (seed 30: 55 % of the width).
    assert on_target(_detection(CENTRE - 4.0 * N, 300.0, 26.0), truth)
    # A plank beside the pipe: its centroid 30 + 24 + 6 px off the axis (halfwidth + 3 % of the diagonal is ~53).
    assert not on_target(_detection(CENTRE + 60.0 * N, 300.0, 30.0), truth)
    # On the pipe's axis beyond its visible inner end: the distance is to the segment, not to the line.
    assert not on_target(_detection(INNER_END - 90.0 * D, 60.0, WIDTH), truth)
    # Across the pipe at its centre, 25 deg off (the rule allows 20).
    assert not on_target(_detection(CENTRE, 200.0, WIDTH, ANGLE + math.radians(25.0)), truth)
    assert on_target(_detection(CENTRE, 200.0, WIDTH, ANGLE + math.radians(15.0)), truth)
