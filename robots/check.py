"""Checks at the public boundary: each returns the checked value in its canonical form or raises.

One home for the validators every package needs (as kornia's ``core/check.py``): camera matrices, 3-vectors,
unit vectors, positive lengths, images. Each raises ``ValueError`` whose message names the argument, the
expected shape or range, and what was given. Rigid transforms are checked by :func:`robots.frames.as_T`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["as_bgr", "as_gray", "check_K", "check_positive", "check_unit", "check_vec3"]

# Below this norm a vector has no direction to normalise.
_MIN_NORM = 1e-12


def check_K(K: ArrayLike, name: str = "K") -> NDArray[np.float64]:
    """Return ``K`` as a float64 (3, 3) pinhole camera matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.

    Raises
    ------
    ValueError
        Wrong shape, NaN or inf, ``fx <= 0`` or ``fy <= 0``, or a last row other than ``[0, 0, 1]``.
    """
    try:
        A = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a (3, 3) camera matrix of numbers, got {K!r}") from None
    if A.shape != (3, 3):
        raise ValueError(f"expected intrinsics {name} of shape (3, 3), got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise ValueError(f"intrinsics {name} contain NaN or inf: {A.tolist()!r}")
    if A[0, 0] <= 0 or A[1, 1] <= 0 or abs(A[2, 2] - 1.0) > 1e-9 or np.any(A[2, :2] != 0):
        raise ValueError(
            f"{name} must be an upper-triangular pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
            f"with fx, fy > 0 (pixels), got {A.tolist()!r}"
        )
    return A


def check_vec3(v: ArrayLike, name: str) -> NDArray[np.float64]:
    """Return ``v`` as a finite float64 (3,) vector, or raise ``ValueError`` naming ``name``."""
    a = np.asarray(v, dtype=np.float64)
    if a.size != 3 or a.ndim > 2 or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 3-vector of shape (3,), got {np.asarray(v).tolist()!r}")
    return a.reshape(3)


def check_unit(v: ArrayLike, name: str) -> NDArray[np.float64]:
    """Return the finite, non-zero 3-vector ``v`` scaled to unit length, or raise ``ValueError``."""
    a = check_vec3(v, name)
    n = float(np.linalg.norm(a))
    if n < _MIN_NORM:
        raise ValueError(f"{name} must be a non-zero 3-vector (a direction), got {a.tolist()!r}")
    return a / n


def check_positive(x: float, name: str, unit: str = "m") -> float:
    """Return ``x`` as a float when it is finite and > 0, else raise ``ValueError`` naming ``name`` and its unit."""
    try:
        f = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number ({unit}), got {x!r}") from None
    if not (math.isfinite(f) and f > 0.0):
        raise ValueError(f"{name} must be a positive finite number ({unit}), got {x!r}")
    return f


def as_bgr(image: object, name: str = "image", *, min_px: int = 1) -> NDArray[np.uint8]:
    """Return ``image`` when it is a non-empty (H, W, 3) uint8 BGR array at least ``min_px`` on each side.

    Raises
    ------
    ValueError
        Saying what is wrong and how to fix it (never lets OpenCV fail deep inside): not an array, empty, NaN,
        grayscale, another channel count (BGRA: drop alpha), another dtype, or too small.
    """
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy array (H, W, 3) uint8 BGR, got {type(image).__name__}")
    if image.size == 0:
        raise ValueError(f"{name} is empty (shape {image.shape}): did the camera or imread fail?")
    if image.dtype.kind == "f" and not np.all(np.isfinite(image)):
        raise ValueError(f"{name} contains NaN or inf values: expected a finite (H, W, 3) uint8 BGR image")
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        raise ValueError(
            f"{name} is grayscale (shape {image.shape}): colour is needed for hue; pass a (H, W, 3) BGR image"
        )
    if image.ndim != 3 or image.shape[2] != 3:
        hint = " (BGRA? drop alpha with image[..., :3])" if image.ndim == 3 and image.shape[2] == 4 else ""
        raise ValueError(f"{name} must have shape (H, W, 3) BGR, got {image.shape}{hint}")
    if image.dtype != np.uint8:
        raise ValueError(
            f"{name} must be uint8 (0-255), got {image.dtype}; convert e.g. with "
            "np.clip(img * 255, 0, 255).astype(np.uint8) for [0, 1] floats"
        )
    if image.shape[0] < min_px or image.shape[1] < min_px:
        raise ValueError(f"{name} is too small ({image.shape[1]}x{image.shape[0]} px): need at least {min_px}x{min_px}")
    return image


def as_gray(image: ArrayLike, name: str = "image") -> NDArray[np.uint8]:
    """Return ``image`` as a (H, W) uint8 grey image: (H, W, 3) BGR is converted, (H, W, 1) squeezed.

    Raises
    ------
    ValueError
        Any other shape, an empty image, or a dtype other than uint8 (scale and convert it first).
    """
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY) if a.dtype == np.uint8 else a
    elif a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"expected {name} as a (H, W) grey or (H, W, 3) BGR image, got shape {np.shape(image)}")
    if a.dtype != np.uint8:
        raise ValueError(f"expected {name} as uint8, got {a.dtype}: scale it to 0..255 and convert first")
    return a
