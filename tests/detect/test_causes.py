"""Where a dataset's F is lost, by cause (detect.evaluation.causes), on drawn frames whose truth is known."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from drawn_band import band_coverage

from detect.evaluation.causes import SimLabeller, cause_table, frame_cause, refused_by
from detect.evaluation.detection import FrameRecord, on_target
from detect.pipeline import DetectOptions, candidate_detection, detect_candidates, downscale
from detect.silhouette import SilhouetteChecks
from robots.sim.dataset import _table2_plan
from robots.sim.dataset._table2_hard import hard_frame

W, H = 640, 480
K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])


def _band(centre: tuple[float, float], angle_deg: float) -> np.ndarray:
    """(H, W) coverage of a 380 x 44 px band."""
    return band_coverage((W, H), np.array(centre), math.radians(angle_deg), 380.0, 44.0)[0]


def _frame(cover: np.ndarray) -> np.ndarray:
    """An orange band on a plain green-grey background with sensor noise (BGR uint8)."""
    rng = np.random.default_rng(0)
    c = cover[..., None]
    img = np.array([90.0, 120.0, 110.0]) * (1 - c) + np.array([60.0, 140.0, 220.0]) * c
    return np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def drawn() -> tuple[np.ndarray, np.ndarray]:
    """The frame and its true band (bool mask)."""
    cover = _band((300.0, 260.0), 25.0)
    return _frame(cover), cover > 0.5


def test_each_cause_is_named_against_the_truth(drawn: tuple[np.ndarray, np.ndarray]) -> None:
    image, band = drawn
    rec = FrameRecord(0, image, band, K, "orange")
    assert frame_cause(rec).cause == "found"
    # The truth says the pipe lies elsewhere, across the band where nothing is drawn: the detection is off it,
    # and no candidate of the exhaustive search covers the true pipe.
    elsewhere = _band((320.0, 240.0), 115.0) > 0.5
    off = frame_cause(FrameRecord(1, image, elsewhere & ~band, K, "orange"), labeller=lambda r, m: "band")
    assert (off.cause, off.detected, off.on_target, off.lies_on) == ("no pipe candidate", True, False, "band")
    # Checks no candidate can pass: the pipe's candidates are judged and refused, by the check that failed.
    strict = DetectOptions(checks=SilhouetteChecks(min_support=1.01))
    refused = frame_cause(rec, strict)
    assert (refused.cause, refused.refused_by, refused.detected) == ("pipe refused", "support", False)
    cands = detect_candidates(image)
    assert refused_by(cands[0], DetectOptions()) == ""  # the band is accepted
    # The detection the candidate would make: its region clipped to the band between its lines, on the pipe.
    s = downscale(image, DetectOptions().work_width).shape[1] / W
    det = candidate_detection(cands[0], s, (W, H))
    assert det.present and det.mask.shape == (H, W) and on_target(det, band)
    # The whole band, and beyond it only the pixel of slack beside each line (~2 px x 380 px of 16700 px).
    assert (band & ~det.mask).sum() < 0.02 * band.sum() and (det.mask & ~band).sum() < 0.08 * band.sum()
    # A frame without a pipe: quiet when plain, fires on the band when it holds one.
    assert frame_cause(FrameRecord(2, _frame(np.zeros((H, W))), None, K, None)).cause == "quiet"
    fires = frame_cause(FrameRecord(3, image, None, K, None), labeller=lambda r, m: f"{int(m.sum() > 5000)}")
    assert (fires.cause, fires.lies_on) == ("fires", "1")  # the labeller saw the detection's mask
    table = cause_table([frame_cause(rec), off, refused, fires])
    assert "| pipe | no pipe candidate | detection on band | 1 |" in table
    assert "| pipe | pipe refused | support; nothing detected | 1 |" in table
    assert "1 of 3 pipes found, 1 detections off the pipe, 1 of 1 negatives fire" in table


def test_a_confident_candidate_the_verifier_doubts_does_not_end_the_search(
    drawn: tuple[np.ndarray, np.ndarray],
) -> None:
    image, _ = drawn
    # The band is confident (strength 0.5) with p 0.92: with stop_p at 1 it does not end the search, every
    # ROI_shape pass runs and then the cluster unions' pass (nothing ended the search); with stop_p None it ends
    # the search where it is judged, first.
    opt = DetectOptions()
    every = detect_candidates(image, replace(opt, stop_p=1.0), exhaustive=False)
    first = detect_candidates(image, replace(opt, stop_p=None), exhaustive=False)
    assert len(first) == 1 and len({c.pass_index for c in every}) == len(opt.fallback_shapes) + 2
    with pytest.raises(ValueError, match="stop_p"):
        DetectOptions(stop_p=1.5)


@pytest.mark.slow
def test_the_simulator_labeller_names_the_object_under_a_mask() -> None:
    i = next(k for k, kind in enumerate(_table2_plan(300, 0)) if kind != "none")
    h = hard_frame(i, _table2_plan(300, 0)[i], 0)
    rec = FrameRecord(i, h.image, h.mask, K, _table2_plan(300, 0)[i])
    pipe = SimLabeller(0)(rec, h.mask)
    assert pipe == h.render.labels[h.render.object_id[h.mask][0]].split(":")[0]
    assert pipe not in ("floor", "plank", "rail", "rope", "fin", "rov_bar", "fish", "weed", "")
    floor = np.zeros_like(h.mask)
    floor[h.render.object_id == 1] = True
    assert SimLabeller(0)(rec, floor) == "floor"
