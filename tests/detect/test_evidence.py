"""detect.evidence on drawn scenes with known truth: a shaded cylinder stands out as a body, the boundary of a
colour patch, a flat stripe, a textured stripe and a band at a letterbox bar do not; valid_area finds the bars."""

from __future__ import annotations

import numpy as np
import pytest

from detect.evidence import (
    REFUSALS,
    BodyEvidence,
    EvidenceOptions,
    RankOptions,
    accepts,
    body_evidence,
    refusal,
    valid_area,
)
from detect.silhouette import SilhouetteChecks

W, H = 320, 240
V0, V1 = 100.0, 140.0  # rows of the drawn body's two silhouettes (horizontal, 40 px wide)
LINES = np.array([[0.0, 1.0, -V0], [0.0, -1.0, V1]])  # the body (V0 < v < V1) on both lines' positive side
SPAN = (np.array([20.0, 120.0]), np.array([300.0, 120.0]))


def _floor(rng: np.random.Generator, level: float = 90.0) -> np.ndarray:
    """A (H, W, 3) float greenish floor with sensor noise (sigma 2 grey levels)."""
    img = np.empty((H, W, 3))
    img[:] = (level * 0.8, level, level * 0.7)
    return img + rng.normal(0.0, 2.0, img.shape)


def _u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _cylinder(rng: np.random.Generator) -> np.ndarray:
    """An orange cylinder lit from above: lightness falls as the cosine of the surface normal's angle."""
    img = _floor(rng)
    v = np.arange(H)[:, None]
    inside = (v > V0) & (v < V1)
    x = np.clip((v - 0.5 * (V0 + V1)) / (0.5 * (V1 - V0)), -1, 1)  # -1 .. 1 across the body
    shade = 0.35 + 0.65 * np.clip(np.cos(np.arcsin(x) + 0.6), 0, 1)  # light from above-left
    body = np.array([40.0, 110.0, 220.0])[None, None, :] * shade[:, :, None]
    return _u8(np.where(inside[:, :, None], body + rng.normal(0.0, 2.0, (H, W, 3)), img))


def test_a_shaded_cylinder_is_a_body():
    ev = body_evidence(_cylinder(np.random.default_rng(0)), LINES, SPAN)
    assert not ev.on_border
    assert ev.support == 1.0  # every run: both sides step away from the body
    assert ev.one_sided > 0.5  # it stands out on both sides
    assert ev.strength >= RankOptions().body_strength


def test_the_boundary_of_a_colour_patch_is_not_a_body():
    """Lines on one colour step: the band between them has the colour of one side (a plank beside its
    neighbour, a sand band): the weaker side's step is noise."""
    rng = np.random.default_rng(1)
    img = _floor(rng)
    img[: int(V1)] += 40.0  # one step at V1; V0 lies inside the uniform brighter half
    ev = body_evidence(_u8(img), LINES, SPAN)
    assert ev.one_sided < 0.2
    assert ev.strength < RankOptions().min_strength


def test_a_flat_stripe_has_no_shading_across():
    """A uniformly coloured stripe (a painted rail, a plank seen flat) stands out on both sides but does not
    turn from the light: the shading factor keeps it below a cylinder."""
    rng = np.random.default_rng(2)
    img = _floor(rng)
    img[int(V0) + 1 : int(V1)] = (40.0, 110.0, 220.0)
    img += rng.normal(0.0, 2.0, img.shape)
    flat = body_evidence(_u8(img), LINES, SPAN)
    cyl = body_evidence(_cylinder(np.random.default_rng(2)), LINES, SPAN)
    assert flat.one_sided > 0.5 and flat.support == 1.0  # a body's contrast ...
    assert flat.across < 0.2 * flat.step  # ... without shading (noise only)
    assert flat.strength <= EvidenceOptions().flat_factor < cyl.strength  # ranks below, is not refused


def test_a_textured_stripe_is_no_body():
    """Burnt-in text or wood grain: the inside varies more than it steps from its surroundings."""
    rng = np.random.default_rng(3)
    img = _cylinder(rng).astype(float)
    band = slice(int(V0) + 1, int(V1))
    img[band] += rng.choice([-80.0, 80.0], size=(int(V1) - int(V0) - 1, W, 1))
    ev = body_evidence(_u8(img), LINES, SPAN)
    assert ev.texture > EvidenceOptions().max_texture * ev.step
    assert ev.strength == 0.0


def test_occlusion_lowers_support_not_contrast():
    """A fish over a third of the body: the runs there lose their evidence, the others keep their step."""
    rng = np.random.default_rng(4)
    img = _cylinder(rng)
    whole = body_evidence(img, LINES, SPAN)
    img[60:180, 120:200] = (90, 140, 150)  # the fish: one flat colour over the body and both outside strips
    part = body_evidence(img, LINES, SPAN)
    assert part.support == pytest.approx(8 / 12, abs=1 / 12)  # 4 of 12 runs (runs 4-7 of the 12) lost
    assert part.step == pytest.approx(whole.step, rel=0.15)


def test_letterbox_bars_are_found_and_their_edge_is_no_silhouette():
    rng = np.random.default_rng(5)
    img = _cylinder(rng)
    img[:30] = 0  # letterbox bars of 30 px, as a video frame carries them
    img[-30:] = 0
    assert valid_area(img) == (0, 30, W, H - 30)
    # A band between the bar's edge and a line 40 px below it: the bar's edge is the frame's cut.
    lines = np.array([[0.0, 1.0, -30.0], [0.0, -1.0, 70.0]])
    ev = body_evidence(img, lines, SPAN, valid_area(img))
    assert ev.on_border and ev.strength == 0.0
    assert not accepts(_good_quality(), ev, SilhouetteChecks(), RankOptions())


def test_valid_area_keeps_a_plain_picture_whole():
    """Featureless water above a body: its rows are as flat as a bar's, but no step ends them."""
    rng = np.random.default_rng(6)
    img = _floor(rng)
    img[:60] = 120.0  # 60 rows of noise-free, uniform water fading into the frame's top
    img[:60] -= np.linspace(0.0, 8.0, 60)[::-1, None, None]  # darker towards the edge, no step
    assert valid_area(_u8(img)) == (0, 0, W, H)
    assert valid_area(_cylinder(rng)) == (0, 0, W, H)


def _good_quality(**kw: float) -> dict[str, float]:
    q = {"support": 1.0, "rms_px": 1.0, "contrast": 10.0, "contrast_cv": 0.3, "angle_deg": 1.0, "width_px": 40.0}
    return q | kw


def test_a_soft_edged_body_is_accepted_on_its_evidence():
    """Edge contrast under SilhouetteChecks.min_edge_contrast (a soft edge) and lines converging by 9 deg: the
    edge test refuses, a strong body accepts; a weak body does not."""
    strong = BodyEvidence(13.0, 1.0, 0.6, False, 1.0)
    weak = BodyEvidence(5.0, 0.6, 0.6, False, 0.3)
    soft = _good_quality(contrast=1.7, angle_deg=9.0)
    checks, rank = SilhouetteChecks(), RankOptions()
    assert accepts(soft, strong, checks, rank)
    assert not accepts(soft, weak, checks, rank)
    assert not accepts(_good_quality(contrast_cv=0.9), strong, checks, rank)  # the spread check stays
    assert accepts(_good_quality(), weak, checks, rank)  # sharp edges and a body above min_strength
    assert not accepts(_good_quality(), BodyEvidence(5.0, 0.3, 0.2, False, 0.1), checks, rank)


def test_refusal_names_the_first_check_that_fails_in_the_acceptance_order():
    """Each check of the hand-made acceptance in turn, the earlier ones passing: refusal names it, accepts agrees."""
    checks, rank = SilhouetteChecks(), RankOptions()
    strong, weak = BodyEvidence(13.0, 1.0, 0.6, False, 1.0), BodyEvidence(13.0, 1.0, 0.6, False, 0.5)
    cases = [
        (_good_quality(), BodyEvidence(13.0, 1.0, 0.6, True, 1.0), "on the valid area's border"),
        (_good_quality(support=0.0), BodyEvidence(5.0, 0.3, 0.2, False, 0.1), "weak body"),  # before support
        (_good_quality(support=0.0, rms_px=99.0), strong, "support"),
        (_good_quality(rms_px=99.0, width_px=0.0), strong, "rms"),
        (_good_quality(width_px=0.0), strong, "width"),
        (_good_quality(contrast_cv=0.9, angle_deg=30.0), strong, "contrast spread"),  # both ways need it
        (_good_quality(angle_deg=10.5), strong, "line angle"),  # beyond the body's allowance (10 deg) too
        (_good_quality(contrast=1.0), weak, "edge contrast and body strength"),  # soft edges, too weak a body
        (_good_quality(contrast=1.0, angle_deg=9.0), strong, ""),  # the strong body waives both
    ]
    assert [c[2] for c in cases[:-1]] == list(REFUSALS)
    for q, ev, name in cases:
        assert refusal(q, ev, checks, rank) == name, name
        assert accepts(q, ev, checks, rank) == (name == "")
