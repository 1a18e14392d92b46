"""``np.median`` bit for bit, without its per-call overhead.

The detector takes dozens of medians of small arrays per frame (profiles of a few hundred samples, a handful of
runs); ``np.median`` spends ~30 us per call on dispatch, copies and checks that these do not need. Same order
statistics (one ``partition``), the same mean of the two middle ones in the array's own dtype, and NaN
propagated as numpy does (a NaN anywhere: NaN).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["median"]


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
