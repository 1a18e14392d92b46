"""The learned candidate verifier (detect.verifier): the logistic fit against a known model, the model's checks,
the package's weights, and the pipeline's search with and without it (detect.pipeline.detect_candidates)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from drawn_band import band_coverage

from detect.pipeline import DetectOptions, detect, detect_candidates
from detect.verifier import FEATURES, Verifier, candidate_features, fit_logistic, load_verifier, save_verifier
from scripts.train_verifier import Collected, _negative_labeller, _sim_labeller, decide, load_regions, verifier_accept


def _drawn_pipe(seed: int = 3) -> np.ndarray:
    """640x480 BGR: a shaded orange pipe (cosine shading across, 48 px wide, 12 deg) on a blotchy seabed."""
    rng = np.random.default_rng(seed)
    H, W = 480, 640
    bg = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 6) * 25
    img = np.array([90.0, 140.0, 150.0]) + bg[..., None] + rng.normal(0, 2, (H, W, 3))
    ang = np.radians(12.0)
    d, n = np.array([np.cos(ang), np.sin(ang)]), np.array([-np.sin(ang), np.cos(ang)])
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    P = np.stack([uu - 320.0, vv - 240.0], axis=-1)
    x = (P @ n) / 24.0  # -1..1 across the body
    inside = (np.abs(P @ d) <= 220.0) & (np.abs(x) <= 1.0)
    shade = 0.45 + 0.55 * np.sqrt(np.clip(1 - x**2, 0, 1)) * (0.75 + 0.25 * x)
    body = np.array([30.0, 110.0, 230.0])[None, None, :] * shade[..., None]
    img = np.where(inside[..., None], body, img)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_fit_logistic_recovers_a_known_model():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(4000, 3)) * [1.0, 2.0, 0.5] + [0.0, 1.0, -1.0]
    w_true, b_true = np.array([1.5, -0.5, 2.0]), 0.3  # on the raw features
    p = 1 / (1 + np.exp(-(X @ w_true + b_true)))
    y = (rng.random(len(p)) < p).astype(float)
    mean, scale, w, b = fit_logistic(X, y, l2=0.0)
    # Back to raw features: w_raw = w / scale, b_raw = b - w_raw . mean. 4000 samples: ~0.1 standard error.
    w_raw = w / scale
    assert np.allclose(w_raw, w_true, atol=0.2)
    assert b - w_raw @ mean == pytest.approx(b_true, abs=0.2)


def test_fit_logistic_penalty_shrinks_and_refuses_one_class():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(200, 2))
    y = (X[:, 0] > 0).astype(float)  # separable: unpenalised weights grow without bound
    _, _, w_small, _ = fit_logistic(X, y, l2=100.0)
    _, _, w_big, _ = fit_logistic(X, y, l2=0.1)
    assert abs(w_small[0]) < abs(w_big[0])
    with pytest.raises(ValueError, match="both classes"):
        fit_logistic(X, np.ones(200))
    with pytest.raises(ValueError, match=r"\(N, F\)"):
        fit_logistic(X, y[:10])


def _verifier(**kw) -> Verifier:
    n = len(FEATURES)
    args = dict(mean=np.zeros(n), scale=np.ones(n), weights=np.zeros(n), bias=0.0)
    return Verifier(**(args | kw))


def test_verifier_checks_its_arrays_and_levels():
    with pytest.raises(ValueError, match="weights"):
        _verifier(weights=np.zeros(3))
    with pytest.raises(ValueError, match="scale"):
        _verifier(scale=np.zeros(len(FEATURES)))
    with pytest.raises(ValueError, match="FEATURES"):
        _verifier(features=("a",) * len(FEATURES))
    with pytest.raises(ValueError, match="probability"):
        _verifier(threshold=1.5)
    assert _verifier().probability(np.zeros(len(FEATURES)))[0] == pytest.approx(0.5)


def test_the_training_replay_stops_as_the_pipeline_and_ranks_by_the_key():
    """One image, one pass: a strong body off the pipe (hand value 0.9, confident by strength, p 0.5) judged before
    the pipe (hand value 0.6, p 0.95). With stop_p 0.8 the search goes on past the first (its p is short of it),
    the hand rank value picks it and p picks the pipe; without stop_p the first ends the search."""
    # _META: group, source, pass, order, skipped, hand ok, hand value, hand sure, label, positive
    meta = np.array([[0, 0, 0, k, 0, 1, value, 1, label, 1] for k, (value, label) in
                     enumerate(((0.9, 0), (0.6, 1)))], dtype=np.float64)  # fmt: skip
    X = np.zeros((2, len(FEATURES)))
    X[:, FEATURES.index("strength")] = (1.0, 0.7)
    c = Collected(X, meta, ["s"], {0: [(0, True)]})
    v = Verifier(np.zeros(len(FEATURES)), np.ones(len(FEATURES)), np.zeros(len(FEATURES)), 0.0, 0.15, "test")
    p = np.array([0.5, 0.95])
    assert decide(meta, verifier_accept(c, v, 0.8, "hand: score x strength", p)) == {0: 0}
    assert decide(meta, verifier_accept(c, v, 0.8, "p", p)) == {0: 1}
    assert decide(meta, verifier_accept(c, v, 0.8, "strength x p", p)) == {0: 1}  # 0.5 vs 0.665
    assert decide(meta, verifier_accept(c, v, None, "p", p)) == {0: 0}
    # the threshold vetoes: with p 0.1 the first is refused and the pipe is the only accepted one
    assert decide(meta, verifier_accept(c, v, 0.8, "hand: score x strength", np.array([0.1, 0.95]))) == {0: 1}


def test_regions_that_are_no_negatives_leave_their_candidates_out(tmp_path):
    """The office's cylinder boxes load (every box ordered, in the 640 x 480 frame); a candidate whose axis
    midpoint lies in a box is left out (None), one outside it stays a negative (False); a malformed file is
    refused."""
    folder, boxes = load_regions(Path(__file__).parents[2] / "scripts" / "tabb_office_cylinders.json")
    assert folder == "tabb-rwhec-dataset1/images" and len(boxes) == 39
    allb = np.vstack(list(boxes.values()))
    assert len(allb) == 98 and (allb[:, 2] > allb[:, 0]).all() and (allb[:, 3] > allb[:, 1]).all()
    assert allb[:, :2].min() >= -12 and allb[:, 2].max() <= 640 + 12 and allb[:, 3].max() <= 480 + 12
    label = _negative_labeller(np.array([[100.0, 50.0, 140.0, 300.0]]))
    assert label(SimpleNamespace(span=(np.array([120.0, 60.0]), np.array([120.0, 280.0])))) is None
    assert label(SimpleNamespace(span=(np.array([200.0, 60.0]), np.array([200.0, 280.0])))) is False
    assert _negative_labeller(None)(SimpleNamespace(span=(np.zeros(2), np.ones(2)))) is False
    bad = tmp_path / "bad.json"
    bad.write_text('{"folder": "x", "regions": {"a.png": [{"what": "roll", "box_px": [10, 0, 5, 4]}]}}')
    with pytest.raises(ValueError, match="box_px"):
        load_regions(bad)


def test_save_and_load_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    n = len(FEATURES)
    v = _verifier(mean=rng.normal(size=n), scale=rng.random(n) + 0.5, weights=rng.normal(size=n), bias=-0.7,
                  threshold=0.4, trained_on="test")  # fmt: skip
    save_verifier(tmp_path / "w.json", v, {"cv": ["a table"]})
    back = load_verifier(tmp_path / "w.json")
    X = rng.normal(size=(5, n))
    assert np.allclose(back.probability(X), v.probability(X))
    assert (back.threshold, back.trained_on) == (0.4, "test")


def test_the_package_weights_load_and_say_what_they_were_trained_on():
    v = load_verifier()
    assert "table2" in v.trained_on and "real-pipes-dev (tune)" in v.trained_on
    assert "held-out" not in v.trained_on
    # Clean pipes in air and clear water, and real pictures of furniture (the verifier once refused clean pipes).
    assert "drawn clean pipes" in v.trained_on and "wrist views" in v.trained_on and "tabb" in v.trained_on
    assert load_verifier() is v  # one object per file
    assert DetectOptions().verifier is v  # the package's verifier is the default (detect.pipeline.DetectOptions)


def test_candidates_carry_features_and_the_search_judges_a_prefix_of_them():
    img = _drawn_pipe()
    cands = detect_candidates(img)
    assert cands and all(c.features.shape == (len(FEATURES),) for c in cands)
    c = cands[0]
    x = candidate_features(c.quality, c.region.score, float(np.linalg.norm(c.span[1] - c.span[0])), img.shape[1],
                           c.pass_index, c.skipped)  # fmt: skip
    assert np.array_equal(x, c.features)
    hand = detect(img, DetectOptions(verifier=None))
    learned = detect(img)
    # A clean drawn pipe: both take it (the verifier may veto one of its candidates, another of the same pipe
    # wins), its p is reported.
    assert hand.present and learned.present and "p" not in hand.quality
    assert learned.quality["p"] >= load_verifier().threshold
    inter = np.count_nonzero(hand.mask & learned.mask)
    assert inter / np.count_nonzero(hand.mask | learned.mask) > 0.9
    with pytest.raises(ValueError, match="evidence"):
        detect_candidates(img, DetectOptions(evidence=None))
    # scripts/train_verifier.py labels a candidate "on the pipe" by detect.evaluation.detection.on_target of the
    # detection it would make; the drawn pipe's truth mask is the band |x| <= 1 over its length.
    H, W = img.shape[:2]
    ang = np.radians(12.0)
    d, n = np.array([np.cos(ang), np.sin(ang)]), np.array([-np.sin(ang), np.cos(ang)])
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    P = np.stack([uu - 320.0, vv - 240.0], axis=-1)
    label = _sim_labeller((np.abs(P @ d) <= 220.0) & (np.abs(P @ n) <= 24.0))
    on = [c for c in cands if c.hand_accepted]
    assert on and all(label(c) for c in on)  # the accepted candidates of a clean pipe lie on it
    # The same candidate moved ~3 widths off the pipe, its region (whole working pixels) and its lines alike (the
    # detection is the region clipped to the band between the lines: detect.pipeline.candidate_detection).
    s = 256 / W  # the default working width's scale
    k = np.round(60.0 * n)  # working px
    move = k / s  # full-resolution px
    x0, y0, bw, bh = on[0].region.bbox
    region = replace(on[0].region, bbox=(x0 + int(k[0]), y0 + int(k[1]), bw, bh))
    shifted = np.array([[a, b, c - (a * move[0] + b * move[1])] for a, b, c in on[0].lines])
    moved = replace(on[0], region=region, lines=shifted, span=tuple(p + move for p in on[0].span))
    assert not label(moved)
    assert label(replace(moved, region=on[0].region, lines=on[0].lines, span=on[0].span))  # unmoved: on it
    assert not _sim_labeller(np.zeros((H, W), bool))(on[0])  # a frame with no pipe has no candidate on it


def test_a_verifier_that_refuses_everything_leaves_the_frame_empty():
    # The same weights with the bias pushed to -50: every p is ~0, below any threshold: a veto on every candidate.
    v = load_verifier()
    never = Verifier(v.mean, v.scale, v.weights, -50.0, v.threshold, "test: refuses all")
    det = detect(_drawn_pipe(), DetectOptions(verifier=never))
    assert not det.present and det.mask is None


@pytest.mark.parametrize(
    ("body_bgr", "floor_bgr", "angle_deg", "width_px"),
    [
        ((20, 105, 235), (95, 140, 150), 30.0, 16.0),  # the silhouette-stereo test's colours
        ((150, 150, 150), (235, 235, 230), 20.0, 40.0),
        ((240, 240, 240), (60, 60, 60), 80.0, 20.0),
    ],
)
def test_the_default_verifier_takes_clean_pipes_in_air(body_bgr, floor_bgr, angle_deg, width_px):
    """Flat, textureless pipes on a plain floor in clear air (an orange one on a sand-coloured floor, a grey one
    on a white table, a white one on a dark floor): the verifier takes each on its truth. The verifier trained
    without clean pipes refused the first (p 0.011; 0.006 for the silhouette-stereo test's pipe). The flat-patch
    refusal is off here: it refuses, by design, a flat body that differs from its floor only in lightness (the
    grey band on the white table; see test_flat_patch)."""
    cover, _ = band_coverage((640, 480), np.array([330.0, 250.0]), np.radians(angle_deg), 300.0, width_px)
    rng = np.random.default_rng(5)
    img = np.array(floor_bgr, float) * (1 - cover[..., None]) + np.array(body_bgr, float) * cover[..., None]
    img = np.clip(img + rng.normal(0, 1.0, img.shape), 0, 255).astype(np.uint8)
    det = detect(img, DetectOptions(flat_patch=None))
    truth = cover > 0.5
    assert det.present, det.quality
    assert det.quality["p"] >= load_verifier().threshold
    assert np.count_nonzero(det.mask & truth) / np.count_nonzero(det.mask | truth) > 0.7  # 0.82-0.9 measured

