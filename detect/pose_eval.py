"""Evaluation of cylinder pose estimation (the paper's Fig. 7 analogue): synthetic clouds, error metrics, reports.

Success criteria (Oleari et al., MARIS, Sec. "Experimental results", made explicit): axis within 5 deg, axis point
within 2 cm (distance of the fitted axis point from the true axis line, i.e. measured perpendicular to the axis,
since a cylinder's axis point can slide along it), radius within 5 mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "PoseErrors",
    "SuccessCriteria",
    "SyntheticCloud",
    "axis_errors",
    "make_synthetic_cloud",
]


@dataclass(frozen=True)
class SuccessCriteria:
    """Thresholds of a successful fit: axis angle (rad), axis offset (m), radius error (m)."""

    max_angle: float = math.radians(5.0)
    max_offset: float = 0.02
    max_radius_error: float = 0.005


@dataclass(frozen=True)
class PoseErrors:
    """Errors of a fitted cylinder vs truth: ``angle`` rad between axes (sign-free), ``offset`` m from the fitted
    axis point to the true axis line, ``radius`` m absolute."""

    angle: float
    offset: float
    radius: float

    def success(self, criteria: SuccessCriteria | None = None) -> bool:
        c = criteria or SuccessCriteria()
        return bool(self.angle <= c.max_angle and self.offset <= c.max_offset and self.radius <= c.max_radius_error)


def axis_errors(
    axis_point: ArrayLike, axis_dir: ArrayLike, radius: float, true_point: ArrayLike, true_dir: ArrayLike,
    true_radius: float,
) -> PoseErrors:  # fmt: skip
    """Errors of a fit against the true cylinder (all in one frame, metres)."""
    a, d = np.asarray(axis_point, float), np.asarray(axis_dir, float)
    ta, td = np.asarray(true_point, float), np.asarray(true_dir, float)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(d)) and np.isfinite(radius)):
        return PoseErrors(math.pi / 2, math.inf, math.inf)
    d, td = d / np.linalg.norm(d), td / np.linalg.norm(td)
    angle = math.acos(min(1.0, abs(float(d @ td))))
    offset = float(np.linalg.norm(np.cross(td, a - ta)))
    return PoseErrors(angle, offset, abs(float(radius) - float(true_radius)))


@dataclass(frozen=True)
class SyntheticCloud:
    """A cloud (N, 3) m with normals (N, 3), the true cylinder and which points are on it."""

    points: NDArray[np.float64]
    normals: NDArray[np.float64]
    axis_point: NDArray[np.float64]
    axis_dir: NDArray[np.float64]
    radius: float
    on_cylinder: NDArray[np.bool_]


def make_synthetic_cloud(
    rng: np.random.Generator,
    *,
    n_cylinder: int = 4000,
    n_plane: int = 2000,
    n_clutter: int = 200,
    radius: float = 0.04,
    length: float = 0.25,
    noise: float = 0.001,
    normal_noise_deg: float = 3.0,
    visible_arc_deg: float = 180.0,
    axis_dir: ArrayLike | None = None,
    distance: float = 0.8,
) -> SyntheticCloud:
    """Camera-frame cloud of a cylinder seen from the origin (only the visible arc, as a stereo rig sees it), a
    plane (floor) beside it and uniform clutter; Gaussian noise ``noise`` m on points, ``normal_noise_deg`` on
    normals. The cylinder centre is at ``distance`` m along +z; its axis is random unless given."""
    if axis_dir is None:
        v = rng.normal(size=3)
        v[2] *= 0.3  # mostly across the view, as on a floor seen from above at an angle
        axis = v / np.linalg.norm(v)
    else:
        axis = np.asarray(axis_dir, float) / np.linalg.norm(axis_dir)
    centre = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), distance])
    e1 = np.cross(axis, [0.0, 0.0, 1.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(axis, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    # Visible arc: centred on the direction from the axis toward the camera.
    to_cam = -centre - (-centre @ axis) * axis
    phi0 = math.atan2(float(to_cam @ e2), float(to_cam @ e1))
    half = math.radians(visible_arc_deg) / 2
    phi = phi0 + rng.uniform(-half, half, n_cylinder)
    t = rng.uniform(-length / 2, length / 2, n_cylinder)
    radial = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    Pc = centre + t[:, None] * axis + radius * radial
    Nc = radial.copy()
    # Floor plane under the cylinder: normal roughly toward the camera, touching the cylinder.
    pn = -(to_cam / np.linalg.norm(to_cam))
    fb1 = axis
    fb2 = np.cross(pn, fb1)
    uv = rng.uniform(-0.3, 0.3, (n_plane, 2))
    Pp = centre + radius * pn + uv[:, :1] * fb1 + uv[:, 1:] * fb2
    Np = np.tile(-pn, (n_plane, 1))
    Pq = centre + rng.uniform(-0.3, 0.3, (n_clutter, 3))
    Nq = rng.normal(size=(n_clutter, 3))
    P = np.vstack([Pc, Pp, Pq])
    N = np.vstack([Nc, Np, Nq])
    P = P + rng.normal(0.0, noise, P.shape)
    N = N + rng.normal(0.0, math.radians(normal_noise_deg), N.shape)
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    on = np.zeros(len(P), dtype=bool)
    on[:n_cylinder] = True
    return SyntheticCloud(P, N, centre, axis, radius, on)
