"""Δθ measured on rendered wrist views against the true projected axis (issue 15, item 6: ≤ 0.2° over 0.5-45°).

The lab cell's eye-in-hand camera at 0.45 m from a 3 cm orange pipe, on the approach viewpoint
(:func:`approach.viewpoint.viewpoint_pose`) turned about its optical axis by the set angle; one distant light
35° above the floor, square to the pipe, so the pipe's far side is in its own shade and beside its cast shadow.
No lens distortion: the truth (:func:`approach.alignment.true_delta_theta`) is the pinhole projection.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from approach.alignment import NotDetectedError, delta_theta, delta_theta_from_lines, true_delta_theta
from approach.viewpoint import viewpoint_pose
from robots.frames import inv_T, make_T
from robots.sim.cell import make_lab_cell
from robots.sim.render import cylinder_image_lines, render
from robots.sim.water import apply_water, get_water

ANGLES_DEG = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 45.0)
LIGHT_ELEVATION_DEG = 35.0
TARGET_DEG = 0.2  # issue 15's target


def _wrist_view(angle_deg: float, water: str, seed: int = 3) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """(image (H, W, 3) uint8 BGR, K (3, 3), true Δθ deg, the renderer's silhouette lines (2, 3)) of one shaded
    wrist view."""
    cell = make_lab_cell(seed, water=water, target="orange", supersample=True, radius=0.03, distortion=False)
    rng = np.random.default_rng(seed)
    cyl = cell.randomize_cylinder(rng, kind="orange")
    side = np.cross([0.0, 0.0, 1.0], cyl.axis_dir)
    side /= np.linalg.norm(side)
    el = math.radians(LIGHT_ELEVATION_DEG)
    cell.scene = replace(cell.scene, light_dir=math.cos(el) * side + math.sin(el) * np.array([0.0, 0.0, 1.0]))
    T_base_cam = viewpoint_pose(cyl.axis_point, cyl.axis_dir, cyl.axis_point - cell.truth.T_base_stereo[:3, 3], 0.45)
    Rz = np.array([[math.cos(math.radians(angle_deg)), -math.sin(math.radians(angle_deg)), 0.0],
                   [math.sin(math.radians(angle_deg)), math.cos(math.radians(angle_deg)), 0.0],
                   [0.0, 0.0, 1.0]])  # fmt: skip
    T_base_cam = T_base_cam @ make_T(Rz, np.zeros(3))
    intr = cell.eye_in_hand.intrinsics
    r = render(cell.scene, intr, T_base_cam, supersample=True)
    image = apply_water(r.image, r.depth, get_water(water), rng, K=intr.K)
    truth = true_delta_theta(intr.K, inv_T(T_base_cam), cyl.axis_point, cyl.axis_dir)
    return image, intr.K, truth, cylinder_image_lines(cyl, intr, T_base_cam)


def _max_error_deg(water: str) -> float:
    worst = 0.0
    for ang in ANGLES_DEG:
        image, K, truth, true_lines = _wrist_view(ang, water)
        # The angle itself is computed exactly: on the true silhouette lines Δθ is the truth (so an error is the
        # detected lines').
        assert delta_theta_from_lines(true_lines, K) == pytest.approx(truth, abs=1e-6)
        try:
            worst = max(worst, abs(delta_theta(image, K=K) - truth))
        except NotDetectedError:
            return math.inf
    return worst


# Measured max |Δθ error| over ANGLES_DEG (seed 3): air 0.073°, clear water 0.052°, coastal 0.116°; the Δθ of the
# renderer's own silhouette lines is exact to 1e-4° at every angle, so what is left comes from the lines. Clear
# water is measured, not tested (its views cost as much as a third case; coastal is the harder water).
@pytest.mark.slow
@pytest.mark.parametrize("water", ["air", "coastal"])
def test_delta_theta_error_on_shaded_wrist_views(water: str) -> None:
    assert _max_error_deg(water) <= TARGET_DEG
