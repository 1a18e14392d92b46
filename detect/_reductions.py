"""``np.median`` and ``np.linalg.norm`` of small arrays bit for bit, without their per-call overhead.

The detector takes dozens of medians and hundreds of vector lengths of small arrays per frame (profiles of a few
hundred samples, 2- and 3-vectors); ``np.median`` spends ~30 us per call and ``np.linalg.norm`` a few us on
dispatch, copies and checks these do not need. :func:`median`: the same order statistics (one ``partition``),
the same mean of the two middle ones in the array's own dtype, NaN propagated as numpy does (a NaN anywhere:
NaN). :func:`norm`: numpy's own steps for a vector (``sqrt(x.dot(x))``). :func:`norms`: the lengths of many
colours, ``np.linalg.norm(x, axis=-1)`` without numpy's reduction over a 3-long axis.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["median", "norm", "norms"]


def median(x: NDArray[np.floating], axis: int | None = None) -> np.floating | NDArray[np.floating]:
    """``np.median(x, axis=axis)`` of a non-empty float array, the same value and dtype.

    Parameters
    ----------
    x : float array
        Not changed (partitioned in a copy).
    axis : int or None
        None: over every element (a scalar); an axis: along it (the other axes kept).

    Raises
    ------
    ValueError
        ``x`` empty along the axis, or not floating (``np.median``'s integer results are float64; use it).
    """
    x = np.asarray(x)
    if x.dtype not in (np.float32, np.float64):
        raise ValueError(f"median: x must be float32 or float64 (numpy's median for the rest), got {x.dtype}")
    part = x.ravel().copy() if axis is None else np.array(x, copy=True)
    ax = 0 if axis is None else axis % x.ndim
    n = part.shape[ax]
    if n == 0:
        raise ValueError("median: x is empty along the axis")
    half = n // 2
    kth = (half, n - 1) if n % 2 else (half - 1, half, n - 1)  # n - 1: the largest last, NaN if there is one
    part.partition(kth, axis=ax)
    if axis is None:
        if np.isnan(part[-1]):
            return part[-1]
        return part[half] if n % 2 else (part[half - 1] + part[half]) / part.dtype.type(2)
    pick = [slice(None)] * part.ndim
    pick[ax] = half
    mid = part[tuple(pick)]
    if not n % 2:
        pick[ax] = half - 1
        mid = (part[tuple(pick)] + mid) / part.dtype.type(2)
    pick[ax] = n - 1
    last = part[tuple(pick)]
    return np.where(np.isnan(last), last, mid)


def norm(x: NDArray[np.float64]) -> np.float64:
    """``np.linalg.norm(x)`` of a 1-D float64 array (its code path for a vector: ``sqrt(x.dot(x))``)."""
    return np.sqrt(x.dot(x))


def norms(x: NDArray[np.floating]) -> NDArray[np.floating]:
    """``np.linalg.norm(x, axis=-1)`` (= ``np.sqrt(np.sum(x ** 2, axis=-1))``) of a float array whose last axis is
    1 to 4 long (colours), bit for bit: numpy's steps -- the squares, added in order along that axis (numpy
    reduces so short an axis one element after another; from 8 on its pairwise sum regroups them), the square
    root -- as whole-array additions, without the reduction (~5x faster on profiles of a few thousand colours).

    Raises
    ------
    ValueError
        The last axis is not 1 to 4 long.
    """
    if x.ndim < 1 or not 1 <= x.shape[-1] <= 4:
        raise ValueError(f"norms: x must have a last axis of length 1 to 4, got shape {x.shape}")
    s = x * x
    acc = s[..., 0].copy()
    for k in range(1, x.shape[-1]):
        acc += s[..., k]
    return np.sqrt(acc)
