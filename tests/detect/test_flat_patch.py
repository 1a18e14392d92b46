"""flat_patch on drawn bands with known truth: a plank (flat, darker sand colour) is a patch; a shaded cylinder of
the same colours and a flat orange pipe on sand are not; an occluder over part of the length does not change
the verdict; the pipeline refuses a plank alone on sand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detect.flat_patch import FlatPatchOptions, flat_patch
from detect.pipeline import DetectOptions, detect

SAND = np.array([120.0, 160.0, 180.0])  # BGR
SIZE, CENTRE, ANGLE, LENGTH, WIDTH = (320, 240), np.array([160.0, 120.0]), 0.4, 180.0, 24.0


def _band(profile, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """(image, true lines, span) of a band whose colour at fraction x in 0..1 across is ``profile(x)`` (BGR)."""
    W, H = SIZE
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    d, n = np.array([math.cos(ANGLE), math.sin(ANGLE)]), np.array([-math.sin(ANGLE), math.cos(ANGLE)])
    s, t = (uu - CENTRE[0]) * n[0] + (vv - CENTRE[1]) * n[1], (uu - CENTRE[0]) * d[0] + (vv - CENTRE[1]) * d[1]
    # Area coverage of a pixel by the band, to first order in its distance to each edge (antialiased edges).
    cover = np.clip(0.5 * WIDTH + 0.5 - np.abs(s), 0, 1) * np.clip(0.5 * LENGTH + 0.5 - np.abs(t), 0, 1)
    lines = np.array([[n[0], n[1], -(n @ CENTRE) + WIDTH / 2], [-n[0], -n[1], n @ CENTRE + WIDTH / 2]])
    x = np.clip(s / WIDTH + 0.5, 0.0, 1.0)
    body = profile(x)
    img = SAND * (1 - cover[..., None]) + body * cover[..., None]
    img = np.clip(img + rng.normal(0.0, 2.0, img.shape), 0, 255).astype(np.uint8)  # sensor noise, 2 levels
    span = (CENTRE - 0.5 * LENGTH * d, CENTRE + 0.5 * LENGTH * d)
    return img, lines, span


def _plank(x: np.ndarray) -> np.ndarray:
    return np.broadcast_to(0.65 * SAND, (*x.shape, 3))  # wood of the sand's hue, darker, flat on top


def _cylinder(x: np.ndarray) -> np.ndarray:
    # Lambertian under light from one side: the lightness follows the cosine of the normal's angle to it.
    shade = 0.35 + 0.6 * np.clip(np.cos(np.pi * (x - 0.5) - 0.6), 0.0, 1.0)
    return 0.65 * SAND * (shade / 0.65)[..., None] * 0.8


def _orange(x: np.ndarray) -> np.ndarray:
    return np.broadcast_to(np.array([20.0, 105.0, 235.0]), (*x.shape, 3))


def test_a_plank_is_a_flat_patch_a_shaded_or_coloured_pipe_is_not() -> None:
    rng = np.random.default_rng(0)
    plank = flat_patch(*_band(_plank, rng))
    cyl = flat_patch(*_band(_cylinder, rng))
    orange = flat_patch(*_band(_orange, rng))
    opt = FlatPatchOptions()
    assert plank.is_patch and plank.flatness < 0.5 * opt.max_flatness  # noise only across its top
    assert plank.chroma_share < opt.min_chroma_share  # the step is lightness: the sand's hue, darker
    assert not cyl.is_patch and cyl.flatness > 2 * opt.max_flatness  # shading across: a curved surface
    assert not orange.is_patch and orange.flatness < opt.max_flatness  # flat (drawn) ...
    assert orange.chroma_share > opt.min_chroma_share  # ... but not of the seabed's colour


def test_an_occluder_over_part_of_the_length_does_not_change_the_verdict() -> None:
    img, lines, span = _band(_cylinder, np.random.default_rng(1))
    # A flat grey fish over a quarter of the length: the median profile across ignores it.
    d = np.array([math.cos(ANGLE), math.sin(ANGLE)])
    c = (CENTRE + 0.2 * LENGTH * d).astype(int)
    img[c[1] - 15 : c[1] + 15, c[0] - 22 : c[0] + 22] = (150, 150, 140)
    assert not flat_patch(img, lines, span).is_patch
    img, lines, span = _band(_plank, np.random.default_rng(1))
    img[c[1] - 15 : c[1] + 15, c[0] - 22 : c[0] + 22] = (150, 150, 140)
    assert flat_patch(img, lines, span).is_patch


def test_degenerate_input() -> None:
    img, lines, span = _band(_plank, np.random.default_rng(2))
    assert not flat_patch(img, lines, (span[0], span[0])).is_patch  # no length: no verdict
    with pytest.raises(ValueError, match="not an image line"):
        flat_patch(img, np.zeros((2, 3)), span)


def test_the_pipeline_refuses_a_plank_and_keeps_a_flat_orange_pipe() -> None:
    rng = np.random.default_rng(3)
    plank, _, _ = _band(_plank, rng)
    assert detect(plank, DetectOptions(flat_patch=None)).present  # the body evidence alone takes it
    assert not detect(plank).present
    orange, _, _ = _band(_orange, rng)
    assert detect(orange).present


def test_a_flat_grey_pipe_on_a_lighter_floor_is_refused_by_design() -> None:
    """The cue's limit, stated: a textureless grey pipe under diffuse light on a floor of the same hue differs only
    in lightness and is flat across, as a plank is; the default refuses it, ``flat_patch=None`` finds it."""
    def grey(x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(0.6 * SAND.mean() * np.ones(3), (*x.shape, 3))

    grey, _, _ = _band(grey, np.random.default_rng(4))
    assert detect(grey, DetectOptions(flat_patch=None)).present
    assert not detect(grey).present
