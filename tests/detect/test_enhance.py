"""detect.enhance: the contrast mask and CLAHE on CIELAB L, input validation, and behaviour on real water."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from detect.enhance import EnhanceOptions, check_bgr, contrast_mask, enhance, image_statistics
from detect.pipeline import DetectOptions, detect
from detect.silhouette import SilhouetteChecks


def _noise_image(seed: int = 0, shape: tuple[int, int] = (120, 160)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), 4) * 40 + 120
    img = np.dstack([base * 0.6, base, base * 0.8]) + rng.normal(0, 3, (*shape, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def test_contrast_mask_is_the_papers_formula() -> None:
    L = _noise_image()[:, :, 1]
    out = contrast_mask(L, ksize=15, gain=1.5)
    ref = np.clip(np.rint(1.5 * L.astype(float) - 0.5 * cv2.medianBlur(L, 15).astype(float)), 0, 255)
    # addWeighted rounds once; the reference rounds once: at most one grey level apart.
    assert np.max(np.abs(out.astype(int) - ref.astype(int))) <= 1


def test_downscaled_median_approximates_the_exact_one() -> None:
    L = _noise_image(1)[:, :, 1]
    exact = contrast_mask(L, 15, 1.5, downscale=1).astype(int)
    fast = contrast_mask(L, 15, 1.5, downscale=2).astype(int)
    # The low-pass differs slightly; the mask subtracts half of it: a few grey levels on smooth content.
    assert np.mean(np.abs(exact - fast)) < 3.0


def test_enhance_changes_lightness_only_and_switches_work() -> None:
    img = _noise_image(2)
    off = enhance(img, EnhanceOptions(contrast_mask=False, clahe=False))
    assert np.array_equal(off, img)
    out = enhance(img)
    lab_in = cv2.cvtColor(img, cv2.COLOR_BGR2LAB).astype(int)
    lab_out = cv2.cvtColor(out, cv2.COLOR_BGR2LAB).astype(int)
    # Chroma survives the L-only edit up to the BGR round trip's rounding and gamut clipping.
    assert np.median(np.abs(lab_in[..., 1:] - lab_out[..., 1:])) <= 2
    assert image_statistics(out).local_contrast > 1.5 * image_statistics(img).local_contrast


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.zeros((0, 0, 3), np.uint8), "empty"),
        (np.full((20, 20, 3), np.nan, np.float32), "NaN"),
        (np.zeros((20, 20), np.uint8), "grayscale"),
        (np.zeros((20, 20, 1), np.uint8), "grayscale"),
        (np.zeros((20, 20, 3), np.float64), "uint8"),
        (np.zeros((20, 20, 4), np.uint8), "BGRA"),
        (np.zeros((4, 4, 3), np.uint8), "too small"),
        ([[1, 2, 3]], "numpy array"),
    ],
)
def test_bad_input_raises_value_error_with_a_message(bad: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        check_bgr(bad)
    with pytest.raises(ValueError, match=match):
        detect(bad)  # type: ignore[arg-type]


def test_options_are_validated() -> None:
    with pytest.raises(ValueError, match="odd"):
        EnhanceOptions(median_ksize=4)
    with pytest.raises(ValueError, match="gain"):
        EnhanceOptions(gain=0.5)
    with pytest.raises(ValueError, match="CLAHE"):
        EnhanceOptions(clahe_clip=0.0)


EUVP = Path(__file__).resolve().parents[1] / "data" / "underwater" / "euvp-samples-funiegan"


def _euvp_pairs(root: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    pairs = []
    for f in sorted((root / "A").glob("*.jpg")):
        pairs.append((cv2.imread(str(f)), cv2.imread(str(root / "GTr_A" / f.name))))
    return pairs


def _check_preprocessing_on_real_water(pairs: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """Pre-processing on real underwater photos (raw, enhanced reference); no pipe in them."""
    to_good = []
    for raw, good in pairs:
        s_raw, s_enh, s_good = image_statistics(raw), image_statistics(enhance(raw)), image_statistics(good)
        # Scattering lowered local contrast: pre-processing at least doubles it (2.3-3.4x on all 23 photos) ...
        assert s_enh.local_contrast > 2.0 * s_raw.local_contrast
        # Global contrast is kept or raised (0.96-1.68x on all 23: on two high-contrast photos CLAHE trades a
        # little of it for local detail).
        assert s_enh.rms_contrast >= 0.95 * s_raw.rms_contrast
        to_good.append(s_enh.local_contrast / s_good.local_contrast)
        # ... and usually reaches the enhanced reference's level (0.63-2.0x on all 23, median 1.2; A/20, a dark
        # close-up of a turtle, stays at 0.63).
        assert to_good[-1] > 0.6
        # It edits lightness only: the colour cast is not "corrected"; it moves by the BGR round trip's clipping
        # of out-of-gamut colours alone (0.1-2.1 units of 14-38 on all 23 photos, at most 6 %).
        assert abs(s_enh.colour_cast - s_raw.colour_cast) < 0.07 * s_raw.colour_cast
        # CLAHE's clip limit keeps clipping negligible.
        assert s_enh.saturated_fraction < 0.01
        assert not detect(raw).present
    assert float(np.median(to_good)) > 1.0


def test_real_underwater_photos_gain_local_contrast_keep_colour_and_have_no_target() -> None:
    pairs = _euvp_pairs(EUVP)
    assert len(pairs) == 7
    _check_preprocessing_on_real_water(pairs)


@pytest.mark.realdata
def test_preprocessing_on_all_23_euvp_pairs(shared_data: Path) -> None:
    root = shared_data / "underwater" / "euvp-samples-funiegan"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    pairs = _euvp_pairs(root)
    assert len(pairs) == 23
    _check_preprocessing_on_real_water(pairs)


def test_edge_contrast_spread_check_keeps_straight_colour_patches_of_real_photos_out() -> None:
    # A turtle's flipper edge (A/20) and a ray's fin against coral (GTr_A/1): straight-sided colour patches
    # that the chroma pass segments and every other silhouette check accepts; their colour step varies along
    # the edge (spread 0.88-0.93) where a pipe's stays even (<= 0.72 on the simulated table2 frames).
    unchecked = replace(DetectOptions(verifier=None), checks=SilhouetteChecks(max_contrast_cv=math.inf))
    for name in ("A/20.jpg", "GTr_A/1.jpg"):
        image = cv2.imread(str(EUVP / name))
        assert detect(image, unchecked).present
        det = detect(image)
        assert not det.present


@pytest.mark.realdata
def test_detector_says_absent_on_all_23_euvp_photos(shared_data: Path) -> None:
    root = shared_data / "underwater" / "euvp-samples-funiegan"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    images = [cv2.imread(str(f)) for d in ("A", "GTr_A") for f in sorted((root / d).glob("*.jpg"))]
    assert len(images) == 46
    present = [i for i, img in enumerate(images) if detect(img).present]
    assert present == []
