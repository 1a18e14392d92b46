"""detect.shading on drawn bodies with known shading: a lit cylinder's lightness turns steeply somewhere across
it, a slab's flat face and a slab under a linear falloff of the light do not."""

from __future__ import annotations

import numpy as np
import pytest

from detect.shading import ShadingOptions, shading_slope

W, H = 320, 240
V0, V1 = 100.0, 140.0  # rows of the drawn body's two edges (horizontal, 40 px wide)
LINES = np.array([[0.0, 1.0, -V0], [0.0, -1.0, V1]])  # the body (V0 < v < V1) on both lines' positive side
SPAN = (np.array([20.0, 120.0]), np.array([300.0, 120.0]))
FLOOR, BODY = 150.0, 80.0  # grey levels: a dark body on a light floor, a step of ~30 CIELAB L units


def _scene(shade: np.ndarray, seed: int, noise: float = 2.0) -> np.ndarray:
    """(H, W, 3) uint8: the floor, and between V0 and V1 a grey body of lightness BODY x shade (one value per row
    of the body, (H,)), with sensor noise of ``noise`` grey levels."""
    rng = np.random.default_rng(seed)
    img = np.full((H, W), FLOOR)
    inside = (np.arange(H) > V0) & (np.arange(H) < V1)
    img[inside] = (BODY * shade[inside])[:, None]
    img = np.repeat(img[:, :, None], 3, axis=2) + rng.normal(0.0, noise, (H, W, 3))
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _x() -> np.ndarray:
    """(H,) -1 .. 1 across the body, 0 on its axis."""
    return np.clip((np.arange(H) - 0.5 * (V0 + V1)) / (0.5 * (V1 - V0)), -1.0, 1.0)


def test_a_lit_cylinder_turns_steeply_and_slabs_do_not():
    x = _x()
    # Lambertian cylinder, light 35 deg off the viewing direction: l . n with n = (x, sqrt(1 - x^2)), plus ambient.
    cylinder = 0.4 + 0.9 * np.clip(np.sin(0.6) * x + np.cos(0.6) * np.sqrt(1.0 - x**2), 0.0, None)
    flat = np.ones(H)
    ramp = 1.0 + 0.25 * x  # the light's falloff across a plank: a quarter of the body's level from side to side
    slopes = {name: shading_slope(_scene(shade, seed), LINES, SPAN) for seed, (name, shade) in
              enumerate((("cylinder", cylinder), ("flat", flat), ("ramp", ramp)))}  # fmt: skip
    # Sampled every 0.05 widths (8-bit L, whole units): the cylinder's profile falls steeply towards its shaded
    # limb (~10 units a step), the ramp's steps are its even slope (~3), the flat face's the noise's (~1).
    assert slopes["cylinder"] > 2.5 * slopes["ramp"]
    assert slopes["cylinder"] > 5.0 * slopes["flat"]
    assert slopes["flat"] <= 1.5


def test_an_occluded_stretch_does_not_move_the_median_profile():
    """A fish over a third of the length (a bright blob across the body) leaves the flat body's slope flat."""
    img = _scene(np.ones(H), 3)
    img[90:150, 60:150] = 220
    assert shading_slope(img, LINES, SPAN) < 2.0


def test_degenerate_input():
    img = _scene(np.ones(H), 4)
    assert shading_slope(img, LINES, (SPAN[0], SPAN[0])) == 0.0  # no length, nothing read
    with pytest.raises(ValueError):
        shading_slope(img, np.zeros((2, 3)), SPAN)
    with pytest.raises(ValueError, match="spacing"):
        ShadingOptions(spacing=0.0)
    with pytest.raises(ValueError, match="inside"):
        ShadingOptions(inside=0.5)
