"""Is the fitted cylinder the shape of the points? The model comparison behind ``CylinderFit.reliable``.

An inlier count says only that many points lie near the model. A plane lies near a cylinder of large radius
along a strip, a sphere along a belt, noise near any model: each gives a confident count. So the inliers must
also look like a cylinder's (:func:`surface_evidence`):

* **shape**: the cylinder's RMS distance over its inliers (Eq. 3, ``d_E``) is not above that of the
  least-squares plane and of the least-squares sphere of the same points (a cylinder fitted to a clean plane is
  a strip the plane fits far better, one fitted to a sphere a belt the sphere fits exactly; the allowance for
  the noise of the RMS is ``CylinderCriterion.max_residual_ratio``);
* **coverage**: the inliers spread around the axis (angular span of the occupied 10-degree sectors), as the
  visible side of a cylinder does, not a thin strip (this, not the RMS, tells a plane as noisy as the
  threshold from a pipe);
* **cross-section**: the radius is well above their RMS distance to the cylinder (a noisy line fits any thin
  cylinder);
* **extent**: they extend along the axis (in radii), as a pipe does, not a belt of a sphere.

Points are ``(K, 3)`` float64 in one frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from detect.cylinder._chart import _frame_with_first

__all__ = ["SurfaceEvidence", "surface_evidence"]

_SECTORS = 36  # 10-degree sectors around the axis
# A sector counts as covered when it holds this fraction of the points an even spread over the span would give
# it: stray inliers on the far side do not widen the coverage.
_SECTOR_SHARE = 0.1
_MAX_POINTS = 2000  # points the statistics use (the extent uses all)


@dataclass(frozen=True)
class SurfaceEvidence:
    """How well the inliers support a cylinder (see the module docstring).

    Attributes
    ----------
    rms_cylinder, rms_plane, rms_sphere : float
        m: RMS distance of the inliers to the fitted cylinder (``d_E``), to their least-squares plane and
        sphere (inf for fewer than 4 points or a degenerate sphere).
    coverage_deg : float
        Angular span around the axis of the covered sectors, degrees (360 at most; a stereo view sees <= 180).
    extent_radii : float
        Length of the inliers along the axis divided by the radius.
    """

    rms_cylinder: float
    rms_plane: float
    rms_sphere: float
    coverage_deg: float
    extent_radii: float

    @property
    def residual_ratio(self) -> float:
        """``rms_cylinder / min(rms_plane, rms_sphere)``: below 1 the cylinder explains the points better."""
        best = min(self.rms_plane, self.rms_sphere)
        return self.rms_cylinder / best if best > 0 else float("inf")


def _rms(x: NDArray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else float("inf")


def _plane_rms(Q: NDArray) -> float:
    """RMS distance to the total-least-squares plane: the root of the smallest eigenvalue of the covariance."""
    X = Q - Q.mean(axis=0)
    return float(np.sqrt(max(np.linalg.eigvalsh(X.T @ X / len(X))[0], 0.0)))


def _sphere_rms(Q: NDArray) -> float:
    """RMS distance to the algebraic least-squares sphere ``|p|^2 = 2 c.p + (R^2 - |c|^2)``."""
    if len(Q) < 4:
        return float("inf")
    q0 = Q.mean(axis=0)
    X = Q - q0  # centred: better conditioned
    A = np.column_stack([2.0 * X, np.ones(len(X))])
    try:  # normal equations: (4, 4), well conditioned on centred points
        sol = np.linalg.solve(A.T @ A, A.T @ np.sum(X * X, axis=1))
    except np.linalg.LinAlgError:
        return float("inf")
    c, k = sol[:3], sol[3]
    R2 = k + c @ c
    if not np.isfinite(R2) or R2 <= 0:
        return float("inf")
    return _rms(np.linalg.norm(X - c, axis=1) - np.sqrt(R2))


def surface_evidence(P_inliers: NDArray, axis_point: NDArray, axis_dir: NDArray, radius: float) -> SurfaceEvidence:
    """The evidence (:class:`SurfaceEvidence`) that the inliers ``(K, 3)`` lie on the cylinder
    ``(axis_point (3,), axis_dir (3,), radius m)`` rather than on a plane or a sphere."""
    Q_all = np.asarray(P_inliers, dtype=np.float64)
    if len(Q_all) < 3:
        return SurfaceEvidence(float("inf"), 0.0, 0.0, 0.0, 0.0)
    d = np.asarray(axis_dir, dtype=np.float64)
    ext = float(np.ptp(Q_all @ d)) / radius if radius > 0 else 0.0
    # Every ``step``-th point: RMS values and sector shares are statistics, a few thousand points settle them.
    Q = Q_all[:: max(1, len(Q_all) // _MAX_POINTS)]
    F = _frame_with_first(d)  # e1 = axis
    V = (Q - axis_point) @ F  # axial, and two radial coordinates
    rms_cyl = _rms(np.hypot(V[:, 1], V[:, 2]) - radius)  # Eq. (3), d_E
    theta = np.arctan2(V[:, 2], V[:, 1])
    counts = np.bincount(((theta + np.pi) / (2 * np.pi) * _SECTORS).astype(int) % _SECTORS, minlength=_SECTORS)
    occupied = counts > 0
    even = len(Q) / max(int(occupied.sum()), 1)
    covered = int(np.sum(counts >= _SECTOR_SHARE * even))
    return SurfaceEvidence(rms_cyl, _plane_rms(Q), _sphere_rms(Q), 360.0 * covered / _SECTORS, ext)
