"""Underwater image formation: statistics move as the model says; air is the identity."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robots.sim.water import PRESETS, WaterModel, apply_water, depth_to_range

H, W = 60, 80
K = np.array([[100.0, 0.0, 39.5], [0.0, 100.0, 29.5], [0.0, 0.0, 1.0]])


def _patches() -> np.ndarray:
    """Left half white, right half black, as BGR uint8."""
    img = np.zeros((H, W, 3), np.uint8)
    img[:, : W // 2] = 230
    img[:, W // 2 :] = 20
    return img


def _bare(model: WaterModel) -> WaterModel:
    """Only Eq. (2): no blur, snow, light, vignetting, noise or JPEG."""
    return WaterModel(name="bare", b_D=model.b_D, b_B=model.b_B, B_inf=model.B_inf)


def test_air_is_the_identity() -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = rng.uniform(0.2, 5.0, (H, W)).astype(np.float32)
    depth[0, :5] = np.inf
    out = apply_water(img, depth, "air", np.random.default_rng(1), K=K)
    np.testing.assert_array_equal(out, img)
    assert out is not img and PRESETS["air"].is_identity


def test_no_medium_with_a_sensor_passes_pixels_that_see_nothing() -> None:
    """A model in air with only a sensor's effects (b = 0, exposure, as the trials' lab preset): a pixel whose ray hits
    nothing (range inf) keeps its picture like any other; 0 * inf made it NaN, then an arbitrary count."""
    img = _patches()
    depth = np.full((H, W), 1.0, np.float32)
    depth[:10] = np.inf
    with np.errstate(all="raise"):
        out = apply_water(img, depth, WaterModel(name="sensor", exposure=0.5), np.random.default_rng(0), K=K)
    np.testing.assert_array_equal(out[:10], out[10:20])  # the same picture at range 1 m and at inf
    assert out[0, 0, 0] == 115 and out[0, -1, 0] == 10  # 230 and 20 at half exposure


@pytest.mark.parametrize("name", ["clear", "coastal", "turbid-lake"])
def test_equation_2_per_channel(name: str) -> None:
    m = _bare(PRESETS[name])
    img = _patches()
    for z in (0.5, 1.0, 2.0, 3.0):
        out = apply_water(img, np.full((H, W), z, np.float32), m, np.random.default_rng(0)).astype(float)
        for c in range(3):
            J = img[0, 0, c] / 255.0
            expect = 255 * (J * np.exp(-m.b_D[c] * z) + m.B_inf[c] * (1 - np.exp(-m.b_B[c] * z)))  # Eq. (2)
            assert abs(out[0, 0, c] - expect) <= 1.0  # rounding to counts


def test_red_attenuates_first_and_contrast_falls_with_range() -> None:
    img = _patches()
    for name in ("clear", "coastal"):
        m = _bare(PRESETS[name])
        contrast = []
        for z in (0.5, 2.0, 4.0):
            out = apply_water(img, np.full((H, W), z, np.float32), m, np.random.default_rng(0)).astype(float)
            contrast.append(out[:, : W // 2].mean(axis=(0, 1)) - out[:, W // 2 :].mean(axis=(0, 1)))
        c = np.array(contrast)  # (ranges, BGR)
        assert (np.diff(c, axis=0) < 0).all()  # every channel loses contrast with range
        kept = c[-1] / c[0]
        assert kept[2] < kept[1] and kept[2] < kept[0]  # red goes first
        # The white-minus-black contrast falls exactly as exp(-b_D dz): backscatter is additive, it cancels.
        np.testing.assert_allclose(kept, np.exp(-np.array(m.b_D) * 3.5), rtol=0.05)


def test_turbid_lake_has_lower_contrast_and_a_green_veil() -> None:
    img = _patches()
    depth = np.full((H, W), 2.5, np.float32)  # the paper's lake range 1.8-3 m
    out = {}
    for name in ("clear", "turbid-lake"):
        o = apply_water(img, depth, _bare(PRESETS[name]), np.random.default_rng(0)).astype(float)
        out[name] = o[:, : W // 2].mean(axis=(0, 1)) - o[:, W // 2 :].mean(axis=(0, 1))
    assert (out["turbid-lake"] < out["clear"]).all()
    # Far away only the veiling light is left: green dominates in the lake, blue in clear water.
    far = np.full((H, W), np.inf, np.float32)
    lake = apply_water(img, far, _bare(PRESETS["turbid-lake"]), np.random.default_rng(0))[0, 0]
    clear = apply_water(img, far, _bare(PRESETS["clear"]), np.random.default_rng(0))[0, 0]
    np.testing.assert_allclose(lake, np.array(PRESETS["turbid-lake"].B_inf) * 255, atol=1.0)
    assert lake.argmax() == 1 and clear.argmax() == 0


def test_forward_scatter_blurs_more_with_range() -> None:
    m = replace(_bare(PRESETS["coastal"]), forward_scatter=1.5)
    img = _patches()

    def edge_sharpness(z: float) -> float:
        o = apply_water(img, np.full((H, W), z, np.float32), m, np.random.default_rng(0)).astype(float)
        g = np.abs(np.diff(o[:, :, 1], axis=1))
        return float(g.max() / max(o[:, 5, 1].mean() - o[:, -5, 1].mean(), 1e-6))  # step height normalised

    s = [edge_sharpness(z) for z in (0.2, 1.5, 3.0)]
    assert s[0] > s[1] > s[2]


def test_full_presets_are_seeded_and_noisy() -> None:
    rng_img = np.random.default_rng(3)
    img = rng_img.integers(60, 200, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), 2.0, np.float32)
    m = PRESETS["turbid-lake"]
    a = apply_water(img, depth, m, np.random.default_rng(5), K=K)
    b = apply_water(img, depth, m, np.random.default_rng(5), K=K)
    c = apply_water(img, depth, m, np.random.default_rng(6), K=K)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c.astype(int)).mean() > 0.5  # noise and snow differ between seeds
    # Vignetting and the light spot darken the corners relative to the centre on a uniform scene.
    flat = apply_water(
        np.full((H, W, 3), 150, np.uint8), depth, replace(m, marine_snow=0.0), np.random.default_rng(0), K=K
    )
    assert flat[:5, :5].mean() < flat[25:35, 35:45].mean()


def test_range_from_depth() -> None:
    r = depth_to_range(np.ones((H, W), np.float32), K)
    assert r[30, 40] == pytest.approx(np.sqrt(1 + (0.5 / 100) ** 2 + (0.5 / 100) ** 2), rel=1e-6)
    assert r[0, 0] > r[30, 40]
    np.testing.assert_array_equal(depth_to_range(np.ones((2, 2)), None), np.ones((2, 2)))


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="b_D"):
        WaterModel(b_D=(-0.1, 0.0, 0.0))
    with pytest.raises(ValueError, match="B_inf"):
        WaterModel(B_inf=(2.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="jpeg_quality"):
        WaterModel(jpeg_quality=0)
    with pytest.raises(ValueError, match="preset"):
        apply_water(_patches(), np.ones((H, W)), "swamp", np.random.default_rng(0))
    with pytest.raises(ValueError, match="depth shape"):
        apply_water(_patches(), np.ones((H, W + 1)), "clear", np.random.default_rng(0))
    with pytest.raises(ValueError, match="uint8"):
        apply_water(_patches().astype(float), np.ones((H, W)), "clear", np.random.default_rng(0))
