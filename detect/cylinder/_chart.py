"""The 5-parameter chart of a cylinder used by PSO, DE and the least-squares refinement.

The 7 model parameters ``(c_p, c_d, r)`` are redundant (``c_p`` slides along the axis, ``c_d`` has a length and
a sign). The chart ``(theta, phi, s, t, rho)`` is well conditioned instead: the axis by two angles in a
reference frame whose equator holds the expected axis (no pole near the answer), the axis point by its two
coordinates ``(s, t)`` on the plane through ``centre`` orthogonal to the axis, and ``rho`` the radius (or its
log for a global search).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


def _frame_with_first(axis: NDArray) -> NDArray:
    """Orthonormal (3, 3) frame, columns (e1, e2, e3), with e1 = axis: the pole e3 is orthogonal to it."""
    e1 = axis / np.linalg.norm(axis)
    helper = np.eye(3)[int(np.argmin(np.abs(e1)))]
    e2 = np.cross(e1, helper)
    e2 /= np.linalg.norm(e2)
    return np.column_stack([e1, e2, np.cross(e1, e2)])


@dataclass(frozen=True)
class _Chart:
    """(theta, phi, s, t, rho) <-> (axis_point, axis_dir, r); theta=pi/2, phi=0 is the reference axis R0[:, 0].

    ``rho = log r`` when ``log_radius`` (global search: small and large radii get equal search volume), else r.
    """

    R0: NDArray
    centre: NDArray
    log_radius: bool = False

    def to_model(self, X: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        th, ph, s, t, rho = X.T
        st, ct, sp, cp = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
        d = np.column_stack([st * cp, st * sp, ct]) @ self.R0.T
        e_th = np.column_stack([ct * cp, ct * sp, -st]) @ self.R0.T
        e_ph = np.column_stack([-sp, cp, np.zeros_like(sp)]) @ self.R0.T
        a = self.centre + s[:, None] * e_th + t[:, None] * e_ph
        return a, d, (np.exp(rho) if self.log_radius else rho)

    def from_model(self, a: NDArray, d: NDArray, r: float) -> NDArray:
        """The chart coordinates (5,) of one model; see :meth:`from_models`."""
        return self.from_models(np.asarray(a, float)[None], np.asarray(d, float)[None], np.array([float(r)]))[0]

    def from_models(self, a: NDArray, d: NDArray, r: NDArray) -> NDArray:
        """The chart coordinates (K, 5) of K models: axis points a (K, 3), directions d (K, 3) (any length and
        sign: the direction is taken into the chart's hemisphere), radii r (K,) m."""
        dl = (d / np.linalg.norm(d, axis=1, keepdims=True)) @ self.R0
        dl = np.where(dl[:, :1] < 0, -dl, dl)
        th = np.arccos(np.clip(dl[:, 2], -1.0, 1.0))
        ph = np.arctan2(dl[:, 1], dl[:, 0])
        st, ct, sp, cp = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
        e_th = np.column_stack([ct * cp, ct * sp, -st]) @ self.R0.T
        e_ph = np.column_stack([-sp, cp, np.zeros_like(sp)]) @ self.R0.T
        v = a - self.centre
        rho = np.log(np.maximum(r, 1e-9)) if self.log_radius else np.asarray(r, dtype=np.float64)
        return np.column_stack([th, ph, np.sum(v * e_th, axis=1), np.sum(v * e_ph, axis=1), rho])
