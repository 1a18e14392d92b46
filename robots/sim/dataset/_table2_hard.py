"""The ``table2-hard`` preset: ``table2``'s frames with the clutter that fools detectors on real footage.

Same split, camera, water and record format as ``table2`` (:mod:`._table2`; ``scripts/eval_detection.py``
reads it unchanged), 300 frames by default, each frame drawn from its own stream, with randomised per frame:

* straight-edged distractors on the floor: ropes (thin long cylinders), planks (long boxes), rails (long
  metal bars), fins (flat dark boxes);
* occluders of the pipe: fish (small textured ellipsoids swimming between the camera and the pipe) and
  weeds (thin green strands standing up beside it);
* a fouled pipe surface: weed-covered (green) or encrusted (pale) patches (:attr:`Cylinder.fouling`);
* an ROV frame part: a dark bar close to the camera across one image edge;
* stronger vignetting, black letterbox bars and a burnt-in logo/timestamp (:mod:`robots.sim.post`).

The target mask is the visible target (occluders, the ROV bar and the letterbox bars cut it). Each record
adds ``"hard"``: the distractors (``label`` as in the render's labels, visible ``pixels``), the fouling, the
vignetting, the letterbox widths (px) and the overlay text.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from robots.frames import T_from_translation_rotvec, make_T
from robots.sim.dataset._records import Files, Record, jpg, png
from robots.sim.dataset._stones import floor_distance, strew_stones
from robots.sim.dataset._table2 import (
    _FRAME_PERIOD_S,
    _MIN_MASK_PX,
    _WATER,
    TABLE2_INTRINSICS,
    Table2Frames,
    _jitter_water,
    table2_camera_pose,
    table2_record,
)
from robots.sim.post import Letterbox, TextOverlay, burn_in_text, letterbox, letterbox_region
from robots.sim.render import Render, render
from robots.sim.scene import Box, Cylinder, Distractor, Floor, Scene, Stone
from robots.sim.water import PRESETS as WATER_PRESETS
from robots.sim.water import apply_water

__all__ = ["HardFrame", "Table2HardFrames", "hard_frame"]

CODE = 4  # this preset's stream in every frame's generator, np.random.default_rng([seed, index, CODE])

_CLEARANCE_M = 0.06  # floor distractors keep this far from the pipe's surface (they may cross its ends)
_WEED_BGR = (60.0, 115.0, 75.0)
_CRUST_BGR = (170.0, 180.0, 185.0)


def _yaw_R(yaw: float) -> np.ndarray:
    return T_from_translation_rotvec(np.zeros(3), [0.0, 0.0, yaw])[:3, :3]


def _floor_distractors(g: np.random.Generator, aim: np.ndarray, avoid: list[Cylinder]) -> list[Distractor]:
    """1-4 ropes, planks, rails or fins lying on the floor within 1 m of ``aim``, clear of the pipes."""
    out: list[Distractor] = []
    for _ in range(int(g.integers(1, 5))):
        kind = ("rope", "plank", "rail", "fin")[int(g.integers(0, 4))]
        for _try in range(30):
            xy = aim[:2] + g.uniform(-1.0, 1.0, 2)
            if all(floor_distance(xy, c) > c.radius + _CLEARANCE_M + 0.1 for c in avoid):
                break
        yaw = float(g.uniform(-math.pi, math.pi))
        if kind == "rope":
            r = float(g.uniform(0.006, 0.015))
            colour = [(60.0, 190.0, 220.0), (170.0, 180.0, 180.0), (40.0, 90.0, 200.0), (80.0, 80.0, 70.0)]
            out.append(
                Cylinder(
                    np.array([xy[0], xy[1], r]),
                    np.array([math.cos(yaw), math.sin(yaw), 0.0]),
                    r,
                    float(g.uniform(0.8, 2.0)),
                    colour[int(g.integers(0, 4))],
                    "rope",
                    is_target=False,
                    seed=int(g.integers(0, 4)),
                )
            )
        elif kind == "plank":
            size = (float(g.uniform(0.8, 1.6)), float(g.uniform(0.08, 0.2)), float(g.uniform(0.02, 0.04)))
            shade = float(g.uniform(0.6, 1.1))
            colour = (60.0 * shade, 105.0 * shade, 140.0 * shade)
            out.append(Box(make_T(_yaw_R(yaw), [xy[0], xy[1], 0.5 * size[2]]), size, colour, label="plank"))
        elif kind == "rail":
            size = (float(g.uniform(1.5, 2.5)), float(g.uniform(0.03, 0.05)), float(g.uniform(0.03, 0.05)))
            shade = float(g.uniform(70, 150))
            out.append(Box(make_T(_yaw_R(yaw), [xy[0], xy[1], 0.5 * size[2]]), size, (shade,) * 3, label="rail"))
        else:
            size = (float(g.uniform(0.25, 0.35)), float(g.uniform(0.15, 0.2)), 0.012)
            R = _yaw_R(yaw) @ T_from_translation_rotvec(np.zeros(3), [g.uniform(-0.4, 0.4), 0, 0])[:3, :3]
            colour = [(25.0, 25.0, 30.0), (30.0, 190.0, 230.0), (160.0, 90.0, 30.0)][int(g.integers(0, 3))]
            out.append(Box(make_T(R, [xy[0], xy[1], 0.08]), size, colour, label="fin"))
    return out


def _weeds(g: np.random.Generator, c: Cylinder) -> list[Distractor]:
    """0-5 thin green strands standing beside the pipe ``c`` (within 15 cm of its surface), tilted <= 30 deg."""
    out: list[Distractor] = []
    a = c.axis_dir
    side = np.array([-a[1], a[0], 0.0])
    for _ in range(int(g.integers(0, 6))):
        s = float(g.uniform(-0.5, 0.5)) * c.length
        off = (c.radius + float(g.uniform(0.01, 0.15))) * float(g.choice([-1.0, 1.0]))
        L = float(g.uniform(0.2, 0.5))
        tilt = T_from_translation_rotvec(np.zeros(3), g.uniform(-0.5, 0.5, 3) * [1, 1, 0])[:3, :3]
        d = tilt @ np.array([0.0, 0.0, 1.0])
        base = c.axis_point + s * a + off * side
        base[2] = 0.0
        green = (float(g.uniform(40, 80)), float(g.uniform(100, 150)), float(g.uniform(60, 100)))
        out.append(Cylinder(base + 0.5 * L * d, d, float(g.uniform(0.003, 0.006)), L, green, "weed", is_target=False))
    return out


def _camera_parts(g: np.random.Generator, c: Cylinder | None, T_base_cam: np.ndarray) -> list[Distractor]:
    """Parts near the camera: 0-3 fish between it and the pipe; with p = 0.35 a dark ROV bar across an edge."""
    out: list[Distractor] = []
    eye = T_base_cam[:3, 3]
    if c is not None:
        for _ in range(int(g.integers(0, 4))):
            p = c.axis_point + float(g.uniform(-0.45, 0.45)) * c.length * c.axis_dir
            p = p + float(g.uniform(0.1, 0.4)) * (eye - p)
            radii = (float(g.uniform(0.06, 0.12)), float(g.uniform(0.02, 0.035)), float(g.uniform(0.025, 0.05)))
            R = T_from_translation_rotvec(np.zeros(3), g.uniform(-math.pi, math.pi, 3) * [0.2, 0.2, 1.0])[:3, :3]
            shade = float(g.uniform(80, 200))
            colour = (shade, shade * 1.02, shade * float(g.uniform(0.85, 1.0)))
            out.append(Stone(make_T(R, p), radii, colour, seed=int(g.integers(0, 4)), label="fish"))
    if g.uniform() < 0.35:
        z = float(g.uniform(0.35, 0.7))  # camera depth of the bar, m
        thick = float(g.uniform(0.03, 0.07))
        f, W, H = TABLE2_INTRINSICS.K[0, 0], TABLE2_INTRINSICS.width, TABLE2_INTRINSICS.height
        edge = int(g.integers(0, 4))  # 0 bottom, 1 top, 2 left, 3 right
        reach = float(g.uniform(0.05, 0.15))  # fraction of the image the bar covers from its edge
        if edge < 2:
            span = 2.0 * z * W / f  # long axis along the camera x: wider than the view
            v = (1 - reach) * H if edge == 0 else reach * H
            y = (v - TABLE2_INTRINSICS.K[1, 2]) * z / f + (0.5 if edge == 0 else -0.5) * thick
            centre, size = [0.0, y, z], (span, thick, thick)
        else:
            span = 2.0 * z * H / f
            u = reach * W if edge == 2 else (1 - reach) * W
            x = (u - TABLE2_INTRINSICS.K[0, 2]) * z / f + (-0.5 if edge == 2 else 0.5) * thick
            centre, size = [x, 0.0, z], (thick, span, thick)
        shade = float(g.uniform(20, 50))
        T_cam_bar = make_T(np.eye(3), centre)
        out.append(Box(T_base_cam @ T_cam_bar, size, (shade, shade, shade * 1.1), label="rov_bar"))
    return out


def _post(g: np.random.Generator, i: int) -> tuple[Letterbox | None, TextOverlay | None]:
    """With p = 0.3 letterbox (or pillarbox) bars; with p = 0.4 a burnt-in logo or timestamp."""
    bars = None
    if g.uniform() < 0.3:
        if g.uniform() < 0.6:
            w = int(g.integers(16, 60))
            bars = Letterbox(top_px=w, bottom_px=w, level=int(g.integers(0, 12)))
        else:
            w = int(g.integers(30, 90))
            bars = Letterbox(left_px=w, right_px=w, level=int(g.integers(0, 12)))
    text = None
    if g.uniform() < 0.4:
        s = 1000 + 2 * i
        words = [
            f"2026-06-{1 + i % 28:02d} {s // 3600 % 24:02d}:{s // 60 % 60:02d}:{s % 60:02d}",
            "ROV-2 CAM1",
            "MARIS",
        ]
        t = words[int(g.integers(0, 3))]
        u = int(g.integers(8, 330))
        v = int(g.choice([int(g.integers(24, 60)), int(g.integers(440, 472))]))
        col = [(255, 255, 255), (0, 255, 255), (230, 230, 230)][int(g.integers(0, 3))]
        text = TextOverlay(t, (u, v), float(g.uniform(0.5, 1.0)), int(g.integers(1, 3)), col)
    return bars, text


class HardFrame:
    """One ``table2-hard`` frame before encoding: the scene, the render, the final picture and mask, the record."""

    def __init__(self, scene: Scene, r: Render, image: np.ndarray, mask: np.ndarray, rec: Record) -> None:
        self.scene, self.render, self.image, self.mask, self.record = scene, r, image, mask, rec


def hard_frame(i: int, kind: str, seed: int) -> HardFrame:
    """Frame ``i`` (of kind ``"gray"``, ``"orange"`` or ``"none"``) of the ``table2-hard`` dataset of ``seed``."""
    g = np.random.default_rng([seed, i, CODE])
    t = _FRAME_PERIOD_S * i
    water_base = WATER_PRESETS[_WATER]
    water = _jitter_water(water_base, g)
    water = replace(water, vignetting=float(g.uniform(0.35, 0.9)))
    quality = int(water_base.jpeg_quality or 85)
    floor = Floor(
        texture="seabed",
        seed=i % 4,
        color_bgr=(float(g.uniform(85, 110)), float(g.uniform(130, 160)), float(g.uniform(140, 170))),
    )
    cyls: list[Cylinder] = []
    fouling, fouling_kind = 0.0, None
    if kind != "none":
        if g.uniform() < 0.5:
            fouling_kind = "weed" if g.uniform() < 0.5 else "encrusted"
            fouling = float(g.uniform(0.2, 0.7))
        cyls.append(
            Cylinder.on_floor(
                float(g.uniform(-0.3, 0.3)),
                float(g.uniform(-0.3, 0.3)),
                float(g.uniform(-math.pi, math.pi)),
                kind=kind,
                radius=float(g.uniform(0.05, 0.1)),
                length=float(g.uniform(0.5, 1.0)),
                seed=int(g.integers(0, 4)),
                fouling=fouling,
                fouling_bgr=_WEED_BGR if fouling_kind != "encrusted" else _CRUST_BGR,
            )
        )
    aim = cyls[0].axis_point if cyls else np.array([g.uniform(-0.3, 0.3), g.uniform(-0.3, 0.3), 0.0])
    fixed: list[Distractor] = [*strew_stones(g, int(g.integers(0, 4)), aim, 1.2, cyls)]
    fixed += _floor_distractors(g, aim, cyls)
    if cyls:
        fixed += _weeds(g, cyls[0])
    for _attempt in range(20):
        T_base_cam = table2_camera_pose(g, aim, t)
        parts = _camera_parts(g, cyls[0] if cyls else None, T_base_cam)
        scene = Scene(floor=floor, cylinders=tuple(cyls), distractors=(*fixed, *parts), background_bgr=(60, 90, 80))
        r = render(scene, TABLE2_INTRINSICS, T_base_cam)
        if kind == "none" or r.target_mask.sum() >= _MIN_MASK_PX:
            break
    image = apply_water(r.image, r.depth, water, g, K=TABLE2_INTRINSICS.K)
    bars, text = _post(g, i)
    mask = r.target_mask.copy()
    if bars is not None:
        image = letterbox(image, bars)
        mask &= ~letterbox_region(mask.shape, bars)
    if text is not None:
        image = burn_in_text(image, text)
    counts = np.bincount(r.object_id.ravel(), minlength=len(r.labels))
    first = scene.distractor_id(0)
    hard: Record = {
        "distractors": [
            {"label": r.labels[first + k], "pixels": int(counts[first + k])} for k in range(len(scene.distractors))
        ],
        "fouling": fouling,
        "fouling_kind": fouling_kind,
        "vignetting": water.vignetting,
        "letterbox_px": None if bars is None else [bars.top_px, bars.bottom_px, bars.left_px, bars.right_px],
        "overlay": None if text is None else text.text,
    }
    rec = {**table2_record(i, t, kind, cyls, T_base_cam, water, quality, int(mask.sum())), "hard": hard}
    return HardFrame(scene, r, image, mask, rec)


class Table2HardFrames(Table2Frames):
    """The ``table2-hard`` preset's frames for ``n`` frames and ``seed`` (plan, header and kinds as ``table2``'s)."""

    def frame(self, i: int) -> tuple[Record, Files]:
        """Record and files of frame ``i``."""
        h = hard_frame(i, self._plan[i], self.seed)
        files = {
            h.record["image"]: jpg(h.image, h.record["jpeg_quality"]),
            h.record["mask"]: png(h.mask.astype(np.uint8) * 255),
        }
        return h.record, files
