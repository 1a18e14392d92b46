"""edge_pair on drawn scenes with known truth: the edge of a flat surface beside a parallel line where nothing
steps is one step; a pipe whose shaded side steps weakly is two edges; an occluder over part of the length does
not change the verdict; bad options raise."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from detect.edge_pair import EdgePairOptions, edge_pair
from detect.evaluation.causes import refused_by
from detect.pipeline import DetectOptions, detect, detect_candidates
from detect.roi import UnionOptions

WALL, DOOR = np.array([200.0, 205.0, 210.0]), np.array([120.0, 170.0, 205.0])  # BGR: white wall, pale wood
SIZE, CENTRE, ANGLE, LENGTH, WIDTH = (320, 240), np.array([160.0, 120.0]), 1.3, 200.0, 30.0


def _scene(colour, rng: np.random.Generator, occluder: bool = False):
    """(image, lines, span): colour(s) BGR at signed distance s px across the axis (the lines at s = -WIDTH/2
    and +WIDTH/2, antialiased by a 1 px ramp), sensor noise of 2 levels, optionally a dark blob over 20 % of the
    length (a fish)."""
    W, H = SIZE
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    d, n = np.array([math.cos(ANGLE), math.sin(ANGLE)]), np.array([-math.sin(ANGLE), math.cos(ANGLE)])
    s = (uu - CENTRE[0]) * n[0] + (vv - CENTRE[1]) * n[1]
    t = (uu - CENTRE[0]) * d[0] + (vv - CENTRE[1]) * d[1]
    img = colour(s)
    if occluder:
        fish = ((t - 40.0) / 20.0) ** 2 + (s / 28.0) ** 2 <= 1.0
        img[fish] = (40.0, 60.0, 50.0)
    img = np.clip(img + rng.normal(0.0, 2.0, img.shape), 0, 255).astype(np.uint8)
    lines = np.array([[n[0], n[1], -(n @ CENTRE) + WIDTH / 2], [-n[0], -n[1], n @ CENTRE + WIDTH / 2]])
    span = (CENTRE - 0.5 * LENGTH * d, CENTRE + 0.5 * LENGTH * d)
    return img, lines, span


def _door_edge(s: np.ndarray) -> np.ndarray:
    """Wall up to the first line, then the door's face on and on: one step, the second line steps nowhere."""
    a = np.clip(s + WIDTH / 2 + 0.5, 0.0, 1.0)[..., None]
    return WALL * (1 - a) + DOOR * a


def _shaded_pipe(s: np.ndarray) -> np.ndarray:
    """A grey pipe on sand lit from the first line's side: ~60 levels lighter than the sand there, its shaded
    side 12 levels darker (a weak but real step)."""
    sand = np.array([110.0, 130.0, 140.0])
    x = np.clip(s / WIDTH + 0.5, 0.0, 1.0)
    body = sand + (72.0 * (1.0 - x) ** 2 - 12.0)[..., None]  # the light falls off towards the shaded limb
    a = (np.clip(s + WIDTH / 2 + 0.5, 0, 1) * np.clip(WIDTH / 2 + 0.5 - s, 0, 1))[..., None]
    return sand * (1 - a) + body * a


@pytest.mark.parametrize("occluder", [False, True])
def test_a_flat_surface_edge_beside_a_parallel_line_is_one_step(occluder):
    img, lines, span = _scene(_door_edge, np.random.default_rng(0), occluder)
    res = edge_pair(img, lines, span)
    # The real edge steps by the wall-door colour distance (~40 CIELAB units); the other line only by noise.
    assert res.strong_step > 30.0
    assert res.one_step and res.balance < 0.5 * EdgePairOptions().min_balance


@pytest.mark.parametrize("occluder", [False, True])
def test_a_pipe_with_a_weakly_stepping_shaded_side_is_two_edges(occluder):
    img, lines, span = _scene(_shaded_pipe, np.random.default_rng(1), occluder)
    res = edge_pair(img, lines, span)
    # Read 0.05-0.3 widths from each line: ~36 units on the lit side, ~9 on the shaded one (balance ~0.25, 4x the
    # threshold).
    assert not res.one_step
    assert res.balance > 3 * EdgePairOptions().min_balance
    assert res.weak_step > 5.0


def test_degenerate_spans_and_bad_options():
    img, lines, span = _scene(_door_edge, np.random.default_rng(2))
    assert not edge_pair(img, lines, (span[0], span[0])).one_step  # no length: no verdict
    with pytest.raises(ValueError, match="near < far"):
        edge_pair(img, lines, span, EdgePairOptions(near=0.3, far=0.1))
    with pytest.raises(ValueError):
        edge_pair(img, np.zeros((2, 3)), span)


@pytest.mark.realdata
def test_the_office_flat_edges_are_refused_and_its_cylinders_kept(shared_data):
    """The Tabb office photographs (no pipe; scripts/eval_real.py --negatives): the refusal turns the flat-edge
    false alarms of a door's edge beside its grain (one line no edge) and a wall band (a soft staircase) into
    empty frames (also a desk-side shadow and a chair's edge, not repeated here), and keeps the detection on the
    fire extinguisher, a cylinder it must not refuse (the other flat edges of the office are two-edged slabs it
    does not judge)."""
    root = shared_data / "tabb-rwhec-dataset1" / "images"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    # The unions of the first pass's clusters only, as when the cue was chosen: with every pass's clusters the
    # unions find, on image75, a green object by the floor that outranks the door edge with or without the cue.
    first_pass = DetectOptions(unions=UnionOptions(passes=1))
    for name in ("image75.png", "image22.png"):
        img = cv2.imread(str(root / name), cv2.IMREAD_COLOR)
        assert detect(img, replace(first_pass, edge_pair=None)).present, name  # a false alarm without the test
        assert not detect(img, first_pass).present, name
        # The candidate says which refusal took it, and the cause table reads it from there.
        refused = [c for c in detect_candidates(img, first_pass) if c.refused]
        assert refused and all(refused_by(c, first_pass) == "edge pair" for c in refused), name
    kept = detect(cv2.imread(str(root / "image02.png"), cv2.IMREAD_COLOR))
    assert kept.present and kept.quality["edge_balance"] > 3 * EdgePairOptions().min_balance
