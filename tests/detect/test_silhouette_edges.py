"""detect.silhouette and detect.body_extent on drawn pipes with exact edges: a line pixels outside the body moves to
the silhouette, and a pair of lines that holds only the lit half of a shaded pipe is joined to its shaded half."""

from __future__ import annotations

import math

import cv2
import numpy as np
from drawn_band import band_coverage

from detect.body_extent import BodyExtentOptions, body_extent_lines
from detect.silhouette import RefineOptions, refine_lines, refine_silhouette, straight_edges, straighten_silhouette

ORANGE = np.array([20.0, 105.0, 235.0])  # BGR albedo of the pipe
SAND = np.array([90.0, 150.0, 170.0])


def _textured_floor(rng: np.random.Generator, H: int, W: int) -> np.ndarray:
    """(H, W, 3) float64: sand with a blotchy texture (edges of its own everywhere) and pixel noise."""
    tex = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 2.5) * 40
    return SAND + tex[..., None] + rng.normal(0, 3, (H, W, 3))


def _tilted_pipe(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """(image (480, 640, 3) uint8, true lines (2, 3) target on their positive side, span) of a flat orange band
    44 px wide at 0.4 rad, drawn with 4x4 supersampled coverage (the edge where an antialiased one would be)."""
    H, W = 480, 640
    c, ang, length, width = np.array([330.0, 250.0]), 0.4, 360.0, 44.0
    d = np.array([math.cos(ang), math.sin(ang)])
    cover, truth = band_coverage((W, H), c, ang, length, width)
    img = _textured_floor(rng, H, W) * (1 - cover[..., None]) + ORANGE * cover[..., None]
    return np.clip(img, 0, 255).astype(np.uint8), truth, (c - 0.45 * length * d, c + 0.45 * length * d)


def _offset_and_angle(line: np.ndarray, truth: np.ndarray, at: np.ndarray) -> tuple[float, float]:
    """(px of ``line`` from ``truth`` at pixel ``at``, positive inside; deg between them)."""
    x = np.array([*at, 1.0])
    return float(truth @ x - line @ x), math.degrees(math.acos(min(1.0, float(line[:2] @ truth[:2]))))


def test_a_line_outside_the_body_moves_to_the_silhouette() -> None:
    img, truth, span = _tilted_pipe(np.random.default_rng(5))
    c = 0.5 * (span[0] + span[1])
    # Line 0 as a working-resolution line can be: 7 px out on the sand and leaning 0.5 deg; line 1 on the edge.
    rot = math.radians(0.5)
    n = np.array([[math.cos(rot), -math.sin(rot)], [math.sin(rot), math.cos(rot)]]) @ truth[0, :2]
    bad = np.array([n[0], n[1], 0.0])
    foot = c - (truth[0] @ [*c, 1.0]) * truth[0, :2]  # the centre's foot on the true line
    bad[2] = -(bad[:2] @ (foot - 7.0 * truth[0, :2]))  # 7 px outside it
    lines = np.stack([bad, truth[1]])
    # The paper-side refinement measures the colour from 2-4 px inside the line, here the sand's: it stays off
    # the edge, and the straight step beside it is far stronger than the one along it.
    first = refine_lines(img, lines, span, RefineOptions.search_px)
    assert abs(_offset_and_angle(first[0].line, truth[0], c)[0]) > 2.0
    _, path_step, line_step = straight_edges(img, np.stack([bad, truth[1]]), span, RefineOptions.search_px)
    gain = path_step / line_step
    assert gain[0] >= BodyExtentOptions.min_edge_gain > gain[1]  # the line on the edge: nothing stronger beside it
    refined = np.stack([f.line for f in refine_silhouette(img, lines, span, work_scale=0.4)])
    out = straighten_silhouette(img, refined, span)
    assert out is not None
    for ln, t in zip(out, truth, strict=True):
        off, ang = _offset_and_angle(ln, t, c)
        assert abs(off) < 0.3  # a sharp drawn edge on textured sand: a third of a pixel
        assert ang < 0.15  # 0.15 deg of lean moves the Δθ bisector by 0.075 deg
    assert straighten_silhouette(img, out, span) is None  # on the edges, nothing moves


def _shaded_pipe(rng: np.random.Generator) -> tuple[np.ndarray, float, float, float]:
    """(image (480, 640, 3) uint8, u of the shaded limb, of the terminator, of the lit limb) of a vertical
    Lambertian cylinder of radius 40 px lit from the right and from behind its tangent plane: lit over its right
    quarter only (terminator at u_c + R/2), ambient-only on the rest, beside its cast shadow (60 px, ambient
    only) on textured sand. Columns supersampled 4x."""
    H, W, R, uc = 480, 640, 40.0, 330.0
    ambient, diffuse, el = 0.35, 0.65, math.radians(30.0)
    img = _textured_floor(rng, H, W)
    u = np.arange(W)[:, None] + (np.arange(4) + 0.5) / 4 - 0.5  # (W, 4) sub-columns
    x = (u - uc) / R
    on = np.abs(x) <= 1.0
    alpha = np.arcsin(np.clip(x, -1.0, 1.0))
    shade = ambient + diffuse * np.maximum(0.0, np.sin(alpha - el))  # n . l with l 30 deg behind the tangent
    shadow = ((u - uc) < -R) & ((u - uc) >= -R - 60.0)
    floor_gain = np.where(shadow, ambient / (ambient + diffuse * 0.8), 1.0)
    pipe_col = (ORANGE[None, None, :] * shade[..., None] * on[..., None]).mean(axis=1)  # (W, 3)
    cover = on.mean(axis=1)
    floor_g = floor_gain.mean(axis=1)
    img = img * floor_g[None, :, None] * (1 - cover[None, :, None]) + pipe_col[None, :, :]
    img += rng.normal(0, 2, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), uc - R, uc + R * math.sin(el), uc + R


def test_lines_on_the_lit_half_are_joined_to_the_shaded_half() -> None:
    img, shaded_limb, terminator, lit_limb = _shaded_pipe(np.random.default_rng(7))
    # The segmentation took the lit quarter: one line on the lit limb, one on the terminator (both vertical).
    lines = np.array([[-1.0, 0.0, lit_limb], [1.0, 0.0, -terminator]])
    span = (np.array([0.5 * (lit_limb + terminator), 40.0]), np.array([0.5 * (lit_limb + terminator), 440.0]))
    out = body_extent_lines(img, lines, span)
    assert out is not None
    u_of = [-(ln[1] * 240.0 + ln[2]) / ln[0] for ln in out]
    assert abs(u_of[0] - lit_limb) < 0.5  # the lit limb stays where it was
    assert abs(u_of[1] - shaded_limb) < 1.0  # 60 px out, across the shaded half to its limb: within a pixel
    assert abs(out[1, 1] / out[1, 0]) < math.tan(math.radians(0.3))  # and still vertical
