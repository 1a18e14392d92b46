"""Underwater image formation applied to an in-air rendering, with the ground-truth depth.

The direct signal and the backscatter get separate per-channel coefficients, as in the revised model of
Akkaynak & Treibitz ("A revised underwater image formation model", CVPR 2018; written as in Sea-thru,
CVPR 2019, Eq. (2)):

    I_c = J_c exp(-b_D,c z) + B_inf,c (1 - exp(-b_B,c z))          # Eq. (2)

with ``z`` the RANGE along the line of sight (m; computed from the depth map and ``K``), ``J`` the
in-air picture (what :func:`robots.sim.render.render` returns, scaled to 0..1), ``b_D`` the direct-signal
attenuation, ``b_B`` the backscatter coefficient and ``B_inf`` the veiling light, all per channel in BGR
order. On top, in this order: uneven artificial lighting (a Gaussian spot multiplying ``J``), forward
scatter (a Gaussian blur of the direct signal whose sigma grows linearly with range), marine snow
(bright particles in front of the scene), vignetting (``cos^4``-like radial fall-off), sensor noise
(read noise plus signal-dependent shot noise, in 0..255 counts) and JPEG compression.

``PRESETS`` holds ``air`` (the identity: the picture comes back unchanged), ``clear`` (open ocean, blue),
``coastal`` (green-blue) and ``turbid-lake`` (the paper's lake data at 1.8-3 m: greenish, low contrast,
blue and red both attenuated). Every field of :class:`WaterModel` can be set (``dataclasses.replace``).
The random parts (snow, noise) draw only from the ``rng`` passed in.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.special
from numpy.typing import ArrayLike, NDArray

__all__ = ["PRESETS", "WaterModel", "apply_water", "depth_to_range", "get_water"]

_F32 = np.float32


def _triple(v: ArrayLike, name: str, lo: float = 0.0, hi: float = np.inf) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape == (1,):
        a = np.repeat(a, 3)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a < lo) or np.any(a > hi):
        raise ValueError(f"{name} must be 3 values (B, G, R) in [{lo}, {hi}], got {v!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class WaterModel:
    """Parameters of the underwater image formation (channels in BGR order).

    b_D, b_B: direct-signal attenuation and backscatter coefficients, 1/m. B_inf: veiling light, 0..1.
    forward_scatter: forward-scatter blur sigma per metre of range, px/m (``max_blur_px`` caps it).
    marine_snow: particles per megapixel; snow_brightness: their peak added intensity, 0..1.
    light_strength: depth of the artificial-light spot (0 = even light, 1 = dark outside the spot);
    light_center: spot centre as a fraction of (width, height); light_sigma: spot radius as a fraction of
    the image diagonal. exposure: gain on ``J``. vignetting: 0 = none, 1 = full ``cos^4`` fall-off.
    read_noise: sigma in counts (0..255); shot_noise: variance per count of signal. jpeg_quality:
    None = no compression, else 1..100.
    """

    name: str = "custom"
    b_D: tuple[float, float, float] = (0.0, 0.0, 0.0)
    b_B: tuple[float, float, float] = (0.0, 0.0, 0.0)
    B_inf: tuple[float, float, float] = (0.0, 0.0, 0.0)
    forward_scatter: float = 0.0
    max_blur_px: float = 6.0
    marine_snow: float = 0.0
    snow_brightness: float = 0.35
    light_strength: float = 0.0
    light_center: tuple[float, float] = (0.5, 0.45)
    light_sigma: float = 0.45
    exposure: float = 1.0
    vignetting: float = 0.0
    read_noise: float = 0.0
    shot_noise: float = 0.0
    jpeg_quality: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "b_D", _triple(self.b_D, "b_D"))
        object.__setattr__(self, "b_B", _triple(self.b_B, "b_B"))
        object.__setattr__(self, "B_inf", _triple(self.B_inf, "B_inf", 0.0, 1.0))
        for k in ("forward_scatter", "max_blur_px", "marine_snow", "snow_brightness", "read_noise", "shot_noise"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be a finite number >= 0, got {v}")
        if not (0.0 <= self.light_strength <= 1.0 and 0.0 <= self.vignetting <= 1.0):
            raise ValueError("light_strength and vignetting must be in [0, 1]")
        if not (self.exposure > 0 and self.light_sigma > 0):
            raise ValueError("exposure and light_sigma must be > 0")
        if self.jpeg_quality is not None and not (1 <= int(self.jpeg_quality) <= 100):
            raise ValueError(f"jpeg_quality must be None or in 1..100, got {self.jpeg_quality}")

    @property
    def is_identity(self) -> bool:
        """True when applying the model changes nothing (the ``air`` preset)."""
        return (
            not any(self.b_D)
            and not any(self.b_B)
            and self.forward_scatter == 0
            and self.marine_snow == 0
            and self.light_strength == 0
            and self.exposure == 1.0
            and self.vignetting == 0
            and self.read_noise == 0
            and self.shot_noise == 0
            and self.jpeg_quality is None
        )


PRESETS: dict[str, WaterModel] = {
    "air": WaterModel(name="air"),
    # Open ocean (Jerlov type I-II): red is absorbed within metres, blue travels far.
    "clear": WaterModel(
        name="clear",
        b_D=(0.06, 0.09, 0.45),
        b_B=(0.05, 0.07, 0.30),
        B_inf=(0.55, 0.40, 0.06),
        forward_scatter=0.3,
        marine_snow=40.0,
        vignetting=0.2,
        read_noise=1.0,
        shot_noise=0.05,
        jpeg_quality=92,
    ),
    # Coastal water (Jerlov 3C-5C): green-blue, more particles.
    "coastal": WaterModel(
        name="coastal",
        b_D=(0.30, 0.20, 0.60),
        b_B=(0.28, 0.22, 0.45),
        B_inf=(0.42, 0.45, 0.14),
        forward_scatter=0.8,
        marine_snow=150.0,
        light_strength=0.2,
        vignetting=0.3,
        read_noise=2.0,
        shot_noise=0.1,
        jpeg_quality=90,
    ),
    # The paper's lake at 1.8-3 m: dissolved organic matter absorbs blue, water absorbs red, green is left;
    # strong backscatter gives the low-contrast greenish veil.
    "turbid-lake": WaterModel(
        name="turbid-lake",
        b_D=(0.85, 0.42, 0.65),
        b_B=(0.70, 0.45, 0.60),
        B_inf=(0.22, 0.40, 0.30),
        forward_scatter=1.5,
        marine_snow=300.0,
        light_strength=0.3,
        exposure=1.1,
        vignetting=0.35,
        read_noise=3.0,
        shot_noise=0.2,
        jpeg_quality=85,
    ),
}


def get_water(water: str | WaterModel | None) -> WaterModel:
    """A :class:`WaterModel` from a preset name (or the model itself; None = air)."""
    if water is None:
        return PRESETS["air"]
    if isinstance(water, WaterModel):
        return water
    if water not in PRESETS:
        raise ValueError(f"unknown water preset {water!r}; use one of {sorted(PRESETS)} or a WaterModel")
    return PRESETS[water]


def depth_to_range(depth: NDArray, K: NDArray | None) -> NDArray[np.float32]:
    """Range along each pixel's ray (H, W) m from the depth (H, W) m along the camera z.

    ``range = z * sqrt(x^2 + y^2 + 1)`` with ``x = (u - cx) / fx``, ``y = (v - cy) / fy`` (skew ignored);
    ``K=None``: range = depth.
    """
    z = np.asarray(depth, dtype=_F32)
    if K is None:
        return z
    K = np.asarray(K, dtype=np.float64)
    H, W = z.shape
    y = ((np.arange(H) - K[1, 2]) / K[1, 1]).astype(_F32)[:, None]
    x = ((np.arange(W) - K[0, 2]) / K[0, 0]).astype(_F32)[None, :]
    return z * np.sqrt(x * x + y * y + _F32(1.0))


@functools.cache
def _normal_table() -> NDArray[np.float32]:
    """The 65536 quantiles of the standard normal at ``(k + 1/2) / 65536``."""
    return scipy.special.ndtri((np.arange(65536) + 0.5) / 65536).astype(_F32)


def _gaussian(rng: np.random.Generator, shape: tuple[int, ...]) -> NDArray[np.float32]:
    """Standard normal samples (``shape``) by inverse-CDF table lookup of uniform 16-bit integers.

    Cheaper than ``rng.standard_normal`` for a whole frame (one table lookup per sample); the samples are
    quantised to 65536 levels and truncated at |z| = 4.3, which sensor noise does not notice.
    """
    return _normal_table().take(rng.integers(0, 65536, shape, dtype=np.uint16))


def _transmission(b: NDArray[np.float32], r3: NDArray[np.float32]) -> NDArray[np.float32]:
    """``exp(-b r)`` (H, W, 3) of the attenuation coefficients ``b`` (3,) 1/m over the ranges ``r3`` (H, W, 1) m.

    A channel with ``b = 0`` (no medium: a model in air with only a sensor's noise) transmits fully at every range,
    ``inf`` (nothing hit) included, where ``b r`` would be ``0 * inf`` = NaN. Exponents are clamped at -80: e^-80
    is 0 for every purpose, and float32 denormals are slow.
    """
    br = np.multiply(b, r3, out=np.zeros(np.broadcast_shapes(b.shape, r3.shape), _F32), where=b > 0)
    return np.exp(-np.minimum(br, _F32(80.0)))


def _light_pattern(model: WaterModel, H: int, W: int) -> NDArray[np.float32]:
    """Gain (H, W) of the artificial light: ``1 - s + s * spot``, a Gaussian spot of strength ``s``."""
    cy, cx = model.light_center[1] * (H - 1), model.light_center[0] * (W - 1)
    s = model.light_sigma * float(np.hypot(H, W))
    y = ((np.arange(H, dtype=_F32) - _F32(cy)) ** 2)[:, None]
    x = ((np.arange(W, dtype=_F32) - _F32(cx)) ** 2)[None, :]
    spot = np.exp(-(x + y) / _F32(2 * s * s))
    return _F32(1.0 - model.light_strength) + _F32(model.light_strength) * spot


def _vignette(model: WaterModel, H: int, W: int, f: float) -> NDArray[np.float32]:
    """Gain (H, W) of the vignetting: ``1 - v + v cos^4(ray angle)`` for focal length ``f`` px."""
    y = ((np.arange(H, dtype=_F32) - _F32((H - 1) / 2)) ** 2)[:, None]
    x = ((np.arange(W, dtype=_F32) - _F32((W - 1) / 2)) ** 2)[None, :]
    cos4 = (_F32(1.0) + (x + y) / _F32(f * f)) ** -2  # cos^4 of the ray angle
    return _F32(1.0 - model.vignetting) + _F32(model.vignetting) * cos4


def _forward_scatter(D: NDArray[np.float32], sigma: NDArray[np.float32], max_sigma: float) -> NDArray[np.float32]:
    """Blur with a per-pixel Gaussian sigma (px): interpolate linearly between 4 uniformly blurred copies."""
    top = float(min(max_sigma, float(sigma.max())))
    if top < 0.3:  # below a third of a pixel the blur is invisible
        return D
    steps = np.linspace(0.0, top, 4)
    step = _F32(steps[1])
    out = np.zeros_like(D)
    for s in steps:
        cur = D if s == 0 else cv2.GaussianBlur(D, (0, 0), float(s))
        w = np.maximum(_F32(0.0), _F32(1.0) - np.abs(sigma - _F32(s)) / step)
        out += cur * w[..., None]
    return out


def _marine_snow(model: WaterModel, rng: np.random.Generator, H: int, W: int) -> NDArray[np.float32]:
    """Added intensity (H, W), 0..1, of Poisson-many soft bright discs (anti-aliased at 1/4 px)."""
    n = int(rng.poisson(model.marine_snow * H * W / 1e6))
    layer = np.zeros((H, W), _F32)
    if n == 0:
        return layer
    us = rng.uniform(0, W, n)
    vs = rng.uniform(0, H, n)
    rs = rng.gamma(1.5, 0.8, n) + 0.5
    bs = rng.uniform(0.3, 1.0, n) * model.snow_brightness
    for u, v, r, b in zip(us, vs, rs, bs, strict=True):
        cv2.circle(layer, (int(u * 4), int(v * 4)), int(r * 4), float(b), -1, cv2.LINE_AA, 2)
    return cv2.GaussianBlur(layer, (0, 0), 0.7)


def apply_water(
    image: NDArray[np.uint8],
    depth: NDArray,
    model: WaterModel | str,
    rng: np.random.Generator,
    *,
    K: NDArray | None = None,
) -> NDArray[np.uint8]:
    """Turn an in-air picture (H, W, 3) uint8 BGR with its depth (H, W) m (inf = no surface) into an underwater one.

    ``K`` (3, 3) converts depth to range along the ray (without it the depth is used as the range). The
    ``air`` model returns an unchanged copy. See the module docstring for the model (Eq. (2)) and its order.
    The random parts draw from ``rng`` only. Returns (H, W, 3) uint8 BGR.

    Raises
    ------
    ValueError
        An image that is not (H, W, 3) uint8, a depth of another size, or an unknown preset name.
    """
    m = get_water(model)
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected a (H, W, 3) uint8 BGR image, got {img.shape} {img.dtype}")
    z = np.asarray(depth)
    if z.shape != img.shape[:2]:
        raise ValueError(f"depth shape {z.shape} does not match the image {img.shape[:2]}")
    if m.is_identity:
        return img.copy()
    H, W = z.shape
    rng_ = depth_to_range(z, K)
    rng_ = np.where(np.isnan(rng_), np.inf, rng_).astype(_F32)
    J = img.astype(_F32) / _F32(255.0)
    if m.light_strength > 0 or m.exposure != 1.0:
        J *= (_light_pattern(m, H, W) * _F32(m.exposure))[..., None]
    bD = np.asarray(m.b_D, _F32)
    bB = np.asarray(m.b_B, _F32)
    Binf = np.asarray(m.B_inf, _F32)
    r3 = rng_[..., None]
    D = J * _transmission(bD, r3)  # Eq. (2), direct signal
    if m.forward_scatter > 0:
        sigma = np.minimum(_F32(m.forward_scatter) * rng_, _F32(m.max_blur_px))
        D = _forward_scatter(D, sigma, m.max_blur_px)
    B = Binf * (_F32(1.0) - _transmission(bB, r3))  # Eq. (2), backscatter
    img_w = D + B
    if m.marine_snow > 0:
        snow = _marine_snow(m, rng, H, W)
        tint = _F32(0.6) + _F32(0.4) * Binf / max(float(Binf.max()), 1e-6)
        img_w = img_w + snow[..., None] * tint
    if m.vignetting > 0:
        f = float(K[0, 0]) if K is not None else float(max(H, W))
        img_w *= _vignette(m, H, W, f)[..., None]
    counts = img_w * _F32(255.0)
    if m.read_noise > 0 or m.shot_noise > 0:
        var = _F32(m.read_noise**2) + _F32(m.shot_noise) * np.maximum(counts, 0)
        counts = counts + np.sqrt(var) * _gaussian(rng, counts.shape)
    out = np.clip(counts + 0.5, 0, 255).astype(np.uint8)
    if m.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(m.jpeg_quality)])
        if not ok:  # pragma: no cover - OpenCV always encodes uint8 BGR
            raise RuntimeError("JPEG encoding failed")
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out
