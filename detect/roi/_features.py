"""The per-pixel features ROI_shape clusters: a colour feature, optionally the quantized gradient magnitude."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from detect._reductions import median


class ColorFeature(enum.Enum):
    """The colour feature of ROI_shape.

    HUE: the paper's HSV hue (shifted, low-chroma pixels set to a neutral hue), 180 levels, circular.
    RESIDUAL: ours, CIELAB (a, b, L) minus the local background in robust z-scores, clustering only the salient
    pixels (see :func:`shape_features`).
    """

    HUE = "hue"
    RESIDUAL = "residual"


@dataclass(frozen=True)
class FeatureOptions:
    """Options of :func:`shape_features` (lengths in pixels of the image as processed).

    Defaults: ours, tuned on: table2 seed 0, the rocking sequences and the 46 EUVP photos; the paper's variant
    is ``color=ColorFeature.HUE, grad_weight=1.0`` (``scripts/bench_detect.py``).

    Attributes
    ----------
    color : ColorFeature
        The colour feature.
    grad_weight : float
        Span of the gradient feature relative to the colour's (hue: x 180 units, residual: x 2 ``residual_clip``
        units); 0 leaves the gradient out (shading inside a cylinder must weigh less than its colour step).
    grad_bins : int
        Gradient quantization levels.
    grad_max : float
        3x3 Sobel magnitude of V (0..~1400, grey levels) at which the gradient saturates.
    grad_blur_ksize : int
        px, box blur before Sobel (pre-processing sharpens sensor noise into edges); 0 or 1: none.
    hue_shift : int
        OpenCV hue units (2 deg) added mod 180 so the circular cut falls on magenta, absent underwater.
    min_chroma : int
        Grey levels: pixels whose chroma (max - min of B, G, R) is below it get ``neutral_hue`` (their hue is
        noise). HUE only.
    neutral_hue : int
        OpenCV hue given to low-chroma pixels. HUE only.
    color_bins : int
        Levels per residual coordinate. RESIDUAL only (as the rest).
    background_px : float
        Median window of the local background.
    min_residual_sigma : float
        CIELAB 8-bit units, floor of a channel's robust spread.
    residual_blur_px : float
        Gaussian sigma applied to the residual (sensor noise, JPEG blocks and snow are pixel-scale); 0: none.
    salient_sigma : float
        Robust sigmas: only pixels whose residual norm exceeds it are clustered (0: all).
    residual_clip : float
        Robust sigmas at which each residual is clipped.
    lightness_weight : float
        Weight of the lightness residual against the two chroma residuals (0: chroma only).
    """

    color: ColorFeature = ColorFeature.RESIDUAL
    grad_weight: float = 0.0
    grad_bins: int = 16
    grad_max: float = 600.0
    grad_blur_ksize: int = 3
    hue_shift: int = 30
    min_chroma: int = 20
    neutral_hue: int = 0
    color_bins: int = 32
    background_px: float = 60.0
    min_residual_sigma: float = 1.5
    residual_blur_px: float = 1.5
    salient_sigma: float = 3.0
    residual_clip: float = 8.0
    lightness_weight: float = 1.0


@dataclass(frozen=True)
class Features:
    """Quantized per-pixel features of ROI_shape.

    Attributes
    ----------
    F : (H, W, D) uint8
        Level of each feature.
    levels : (D,) int
        Number of levels per feature.
    scale : (D,) float
        Feature units per level (K-means distances are in feature units).
    circular : (D,) bool
        Whether a feature wraps (hue, period ``levels * scale``).
    colour_dims : int
        How many leading features are colour (the rest: gradient).
    salient : (H, W) bool or None
        The pixels to cluster (None: all).
    residual : (H, W, 3) float32 or None
        RESIDUAL: CIELAB minus the local background, blurred (before the z-scores), for another pass with the
        same background window and blur (:func:`shape_features` ``residual``).
    residual_of : (background_px, residual_blur_px) or None
        The options ``residual`` was computed with.
    """

    F: NDArray[np.uint8]
    levels: tuple[int, ...]
    scale: tuple[float, ...]
    circular: tuple[bool, ...]
    colour_dims: int
    salient: NDArray[np.bool_] | None = field(default=None, repr=False)
    residual: NDArray[np.float32] | None = field(default=None, repr=False)
    residual_of: tuple[float, float] | None = None


def shape_features(
    image_bgr: NDArray[np.uint8],
    options: FeatureOptions | None = None,
    lab: NDArray[np.uint8] | None = None,
    *,
    residual: Features | None = None,
) -> Features:
    """Per-pixel features of ROI_shape: the colour feature, then the quantized Sobel gradient magnitude of V.

    HUE (paper): shifted HSV hue 0..179, one unit per level, low-chroma pixels set to ``neutral_hue``.
    RESIDUAL (ours): CIELAB minus the local background, each channel in robust z-scores -- the background is a
    median over ``background_px`` (on a copy shrunk 4x) that follows the water veil, the range-dependent cast
    and uneven light, so what remains is what differs from its surroundings (a pipe's colour or lightness
    offset) while seabed texture is zero-mean noise; each channel is divided by its robust spread (1.4826 MAD,
    at least ``min_residual_sigma``) and clipped to +-``residual_clip``; pixels whose weighted residual norm
    exceeds ``salient_sigma`` are salient. Gradient: ``grad_bins`` levels saturating at ``grad_max``, spanning
    ``grad_weight`` times the colour's span; left out when ``grad_weight`` is 0.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8
        Normally pre-processed.
    options : FeatureOptions
    lab : (H, W, 3) uint8 or None
        The image in CIELAB if already computed (RESIDUAL only).
    residual : Features or None
        Features of the same image (RESIDUAL): when they were computed with this ``background_px`` and
        ``residual_blur_px``, their ``residual`` is used instead of computing it again (bit for bit the same
        result; a fallback pass that only re-weighs the residual costs its z-scores alone).

    Returns
    -------
    Features
        Colour features first (hue; or residual a, b, L), the gradient last.
    """
    opt = options or FeatureOptions()
    res = None
    if residual is not None and residual.residual_of == (opt.background_px, opt.residual_blur_px):
        res = residual.residual
        if res.shape[:2] != image_bgr.shape[:2]:
            raise ValueError(f"residual: features of a {res.shape[1]}x{res.shape[0]} image, not of this one")
    if opt.color is ColorFeature.RESIDUAL and opt.grad_weight <= 0:
        return _residual_features(image_bgr, None, opt, lab, res)  # no gradient feature: skip HSV and Sobel
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
    k = opt.grad_blur_ksize
    gray = cv2.blur(hsv[:, :, 2], (k, k)) if k > 1 else hsv[:, :, 2]
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    mag = cv2.magnitude(gx, gy)
    nb = opt.grad_bins
    grad = np.minimum(mag * ((nb - 1) / opt.grad_max), nb - 1).astype(np.uint8)
    if opt.color is ColorFeature.RESIDUAL:
        return _residual_features(image_bgr, grad, opt, lab, res)
    hue = hsv[:, :, 0].astype(np.int16)
    hue = ((hue + opt.hue_shift) % 180).astype(np.uint8)
    if opt.min_chroma > 0:
        # Chroma (max - min of B, G, R) = S V / 255: dark pixels have a noisy hue whatever their saturation.
        chroma = hsv[:, :, 1].astype(np.uint16) * hsv[:, :, 2] // 255
        hue[chroma < opt.min_chroma] = opt.neutral_hue
    F = np.dstack([hue, grad])
    return Features(F, (180, nb), (1.0, opt.grad_weight * 180.0 / (nb - 1)), (True, False), 1)


def _residual_features(
    image_bgr: NDArray[np.uint8],
    grad: NDArray[np.uint8] | None,
    opt: FeatureOptions,
    lab: NDArray[np.uint8] | None = None,
    res: NDArray[np.float32] | None = None,
) -> Features:
    """The RESIDUAL colour feature (:func:`shape_features`), with ``grad`` (H, W) uint8 appended if given;
    ``res`` the residual of an earlier call with the same background window and blur."""
    if res is None:
        res = _residual(image_bgr if lab is None else None, lab, opt)
    h, w = res.shape[:2]
    nc = opt.color_bins
    chans = []
    sal2 = np.zeros((h, w), np.float32)
    for c in range(3):
        sub = res[::4, ::4, c].ravel()  # a copy, worked on in place
        med = float(median(sub))
        np.subtract(sub, np.float32(med), out=sub)
        sigma = max(1.4826 * float(median(np.abs(sub, out=sub))), opt.min_residual_sigma)
        z = res[:, :, c] - med  # a contiguous float32 copy, then worked on in place
        z /= sigma
        weight = opt.lightness_weight**2 if c == 0 else 1.0
        if weight:
            sq = z * z
            if weight != 1.0:
                sq *= weight
            sal2 += sq
        z += opt.residual_clip
        z *= nc / (2 * opt.residual_clip)
        chans.append(np.clip(z, 0, nc - 1, out=z).astype(np.uint8))
    salient = sal2 > opt.salient_sigma**2 if opt.salient_sigma > 0 else None
    key = (opt.background_px, opt.residual_blur_px)
    q = 2 * opt.residual_clip / nc  # sigmas per level
    wl = opt.lightness_weight  # lightness relative to the two chroma residuals
    if opt.grad_weight > 0 and grad is not None:
        gs = opt.grad_weight * 2 * opt.residual_clip / (opt.grad_bins - 1)
        F = np.dstack([chans[1], chans[2], chans[0], grad])
        return Features(F, (nc, nc, nc, opt.grad_bins), (q, q, q * wl, gs), (False,) * 4, 3, salient, res, key)
    F = np.dstack([chans[1], chans[2], chans[0]])
    return Features(F, (nc, nc, nc), (q, q, q * wl), (False,) * 3, 3, salient, res, key)


def _residual(
    image_bgr: NDArray[np.uint8] | None, lab: NDArray[np.uint8] | None, opt: FeatureOptions
) -> NDArray[np.float32]:
    """CIELAB (``lab``, or converted from ``image_bgr``) minus its local background, blurred: (H, W, 3) float32."""
    if lab is None:
        lab = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2LAB)
    h, w = lab.shape[:2]
    small = cv2.resize(lab, (max(w // 4, 4), max(h // 4, 4)), interpolation=cv2.INTER_AREA)
    k = max(3, int(opt.background_px / 4) | 1)
    bg = cv2.resize(cv2.medianBlur(small, min(k, 255)), (w, h), interpolation=cv2.INTER_LINEAR)
    res = cv2.subtract(lab, bg, dtype=cv2.CV_32F)  # exact: integer differences
    if opt.residual_blur_px > 0:
        # Sensor noise, JPEG blocks and marine snow are pixel-scale; a pipe is tens of pixels wide.
        res = cv2.GaussianBlur(res, (0, 0), opt.residual_blur_px)
    return res
