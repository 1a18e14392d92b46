"""The ``table2`` preset: underwater frames like the paper's Table II (Oleari et al.).

965 frames by default: 304 with a gray target, 443 with an orange one, 218 with none (scaled to any frame
count by largest remainder). The camera is 1.8-3 m from the target, looking down 35-75 deg, rocking like
a floating support, captured at 5 Hz; the water is ``turbid-lake`` with per-frame jitter of its coefficients.
Files per frame: ``images/NNNNNN.jpg`` (the water model's JPEG step is the file itself: quality in the
record) and ``masks/NNNNNN.png`` (target mask, 0/255). The ``base`` frame is the scene's world frame (z up,
the floor at z = 0).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from robots.camera import CameraIntrinsics
from robots.frames import T_from_translation_rotvec, inv_T, look_at
from robots.io import intrinsics_to_dict, pose_to_dict
from robots.sim.dataset._records import Files, Record, cylinder_to_json, jpg, png, water_to_json
from robots.sim.dataset._stones import strew_stones
from robots.sim.render import cylinder_image_lines, render
from robots.sim.scene import Cylinder, Floor, Scene
from robots.sim.water import PRESETS as WATER_PRESETS
from robots.sim.water import WaterModel, apply_water

__all__ = ["TABLE2_COUNTS", "TABLE2_INTRINSICS", "Table2Frames"]

TABLE2_COUNTS = {"gray": 304, "orange": 443, "none": 218}  # the paper's Table II, 965 frames
TABLE2_INTRINSICS = CameraIntrinsics(np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]]), 640, 480)
CODE = 1  # this preset's stream in every frame's generator, np.random.default_rng([seed, index, CODE])

_WATER = "turbid-lake"
_FRAME_PERIOD_S = 0.2  # 5 Hz capture
_MIN_MASK_PX = 400  # a target frame is redrawn until the target covers this many pixels (at most 20 draws)



def table2_camera_pose(g: np.random.Generator, aim: NDArray[np.float64], t: float) -> NDArray[np.float64]:
    """A Table II camera pose ``T_base_cam`` (4, 4): 1.8-3 m from ``aim`` (3,) m, 35-75 deg above the floor, any
    azimuth, looking near ``aim``; on a floating support that rocks slowly (a few degrees of roll and pitch at
    time ``t`` s) with a random roll of the mounting. Draws from ``g`` in a fixed order (datasets stay seeded)."""
    rng_m = float(g.uniform(1.8, 3.0))
    el = math.radians(g.uniform(35, 75))
    az = g.uniform(-math.pi, math.pi)
    eye = aim + rng_m * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    T_base_cam = look_at(eye, aim + np.r_[g.normal(0, 0.08, 2), 0.0])
    w = 2 * math.pi / 5.0
    rock = [math.radians(4.0) * math.sin(w * t), math.radians(3.0) * math.sin(1.37 * w * t + 1.0), 0.0]
    return (
        T_base_cam
        @ T_from_translation_rotvec(np.zeros(3), rock)
        @ T_from_translation_rotvec(np.zeros(3), [0.0, 0.0, math.radians(g.uniform(-10, 10))])
    )

def _split_counts(n: int) -> dict[str, int]:
    """Scale the Table II counts to ``n`` frames (largest remainder, so they sum to ``n``)."""
    total = sum(TABLE2_COUNTS.values())
    raw = {k: v * n / total for k, v in TABLE2_COUNTS.items()}
    out = {k: int(math.floor(v)) for k, v in raw.items()}
    for k in sorted(raw, key=lambda k: raw[k] - out[k], reverse=True)[: n - sum(out.values())]:
        out[k] += 1
    return out


def _table2_plan(n: int, seed: int) -> list[str]:
    """The kind (``"gray"``, ``"orange"``, ``"none"``) of each of ``n`` frames, shuffled by ``seed``."""
    counts = _split_counts(n)
    kinds = [k for k, c in counts.items() for _ in range(c)]
    np.random.default_rng([seed, 0, CODE]).shuffle(kinds)
    return kinds


def _jitter_water(base: WaterModel, g: np.random.Generator) -> WaterModel:
    """``base`` with log-normal jitter on its coefficients and a random light spot; no JPEG step."""

    def jit(v: tuple[float, float, float], s: float, hi: float = np.inf) -> tuple[float, float, float]:
        a = np.clip(np.asarray(v) * np.exp(g.normal(0, s, 3)), 0, hi)
        return (float(a[0]), float(a[1]), float(a[2]))

    return replace(
        base,
        b_D=jit(base.b_D, 0.12),
        b_B=jit(base.b_B, 0.12),
        B_inf=jit(base.B_inf, 0.08, 1.0),
        light_center=(float(g.uniform(0.35, 0.65)), float(g.uniform(0.3, 0.6))),
        jpeg_quality=None,  # the JPEG step is the file itself
    )


def table2_record(
    i: int,
    t: float,
    kind: str,
    cyls: list[Cylinder],
    T_base_cam: NDArray[np.float64],
    water: WaterModel,
    quality: int,
    mask_pixels: int,
) -> Record:
    """The ``frames.jsonl`` record of frame ``i`` at time ``t`` s: its files, the camera, the target (the first of
    ``cyls``, in base and camera frames, with its range, its ``mask_pixels`` and its image lines) and the water."""
    name = f"{i:06d}"
    target: Record = {"present": kind != "none", "kind": None if kind == "none" else kind}
    if cyls:
        c = cyls[0]
        c_cam = c.in_frame(inv_T(T_base_cam), "cam")
        target.update(
            cylinder_base=cylinder_to_json(c),
            cylinder_cam=cylinder_to_json(c_cam),
            range_m=float(np.linalg.norm(c_cam.axis_point)),
            mask_pixels=mask_pixels,
            image_lines=cylinder_image_lines(c, TABLE2_INTRINSICS, T_base_cam).tolist(),
        )
    return {
        "index": i,
        "time_s": t,
        "image": f"images/{name}.jpg",
        "mask": f"masks/{name}.png",
        "jpeg_quality": quality,
        "intrinsics": intrinsics_to_dict(TABLE2_INTRINSICS),
        "T_base_cam": pose_to_dict(T_base_cam),
        "target": target,
        "water": water_to_json(water),
    }


def _table2_frame(i: int, kind: str, seed: int) -> tuple[Record, Files]:
    """Frame ``i`` (of kind ``kind``) of the dataset of ``seed``: its record and its files."""
    g = np.random.default_rng([seed, i, CODE])
    t = _FRAME_PERIOD_S * i
    water_base = WATER_PRESETS[_WATER]
    water = _jitter_water(water_base, g)
    quality = int(water_base.jpeg_quality or 85)
    floor = Floor(
        texture="seabed",
        seed=i % 4,  # four seabeds, so the texture cache serves the whole run
        color_bgr=(float(g.uniform(85, 110)), float(g.uniform(130, 160)), float(g.uniform(140, 170))),
    )
    cyls: list[Cylinder] = []
    if kind != "none":
        cyls.append(
            Cylinder.on_floor(
                float(g.uniform(-0.3, 0.3)),
                float(g.uniform(-0.3, 0.3)),
                float(g.uniform(-math.pi, math.pi)),
                kind=kind,
                radius=float(g.uniform(0.05, 0.1)),
                length=float(g.uniform(0.5, 1.0)),
                seed=int(g.integers(0, 4)),
            )
        )
    aim = cyls[0].axis_point if cyls else np.array([g.uniform(-0.3, 0.3), g.uniform(-0.3, 0.3), 0.0])
    stones = strew_stones(g, int(g.integers(0, 5)), aim, 1.2, cyls)
    scene = Scene(floor=floor, cylinders=tuple(cyls), distractors=tuple(stones), background_bgr=(60, 90, 80))
    for _attempt in range(20):
        T_base_cam = table2_camera_pose(g, aim, t)
        r = render(scene, TABLE2_INTRINSICS, T_base_cam)
        if kind == "none" or r.target_mask.sum() >= _MIN_MASK_PX:
            break
    image = apply_water(r.image, r.depth, water, g, K=TABLE2_INTRINSICS.K)
    rec = table2_record(i, t, kind, cyls, T_base_cam, water, quality, int(r.target_mask.sum()))
    files = {rec["image"]: jpg(image, quality), rec["mask"]: png(r.target_mask.astype(np.uint8) * 255)}
    return rec, files


class Table2Frames:
    """The ``table2`` preset's frames for ``n`` frames and ``seed``: the kind of each frame is fixed up front."""

    def __init__(self, n: int, seed: int) -> None:
        self.seed = seed
        self._plan = _table2_plan(n, seed)
        self.header: Record = {"counts": _split_counts(n), "water": water_to_json(WATER_PRESETS[_WATER])}

    def prepare(self, root: Path) -> None:
        """Nothing to write besides the frames."""

    def frame(self, i: int) -> tuple[Record, Files]:
        """Record and files of frame ``i``."""
        return _table2_frame(i, self._plan[i], self.seed)
