"""Camera models and the camera interface shared by simulated and real cameras.

Camera axes: x right, y down, z forward (OpenCV). Pixels are ``(u, v)`` = (column, row); image
arrays are indexed ``[row, col]``. Distortion follows OpenCV's ``(k1, k2, p1, p2[, k3])``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["CameraIntrinsics"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics: ``K`` (3, 3), distortion (5,) in OpenCV order, image size in pixels."""

    K: NDArray[np.float64]
    width: int
    height: int
    dist: NDArray[np.float64] = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"expected K of shape (3, 3), got {K.shape}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", np.asarray(self.dist, dtype=np.float64).reshape(-1))

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)``, the order OpenCV's functions take."""
        return (self.width, self.height)
