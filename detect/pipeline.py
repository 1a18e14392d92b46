"""The single-image pipeline (Oleari et al., MARIS): pre-processing, ROI_area / ROI_color, ROI_shape, sub-pixel
silhouette lines and the mono cylinder pose (Eq. (1)-(2)).

``detect(image_bgr, config)`` works on a (H, W, 3) uint8 BGR frame of any size. Internally it processes a copy
resized to ``config.work_width`` pixels wide (320 by default: the ROI and shape stages need no more, and it
keeps the whole pipeline within a few milliseconds), then refines the two silhouette lines on the
full-resolution image with sub-pixel edge localisation, so the mono pose does not lose accuracy to the
reduced resolution. Every output is in full-resolution pixels: ``(u, v)`` = (col, row), lines ``(a, b, c)``
with ``a u + b v + c = 0``, ``a^2 + b^2 = 1``, oriented so the target lies on their positive side.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from detect.enhance import EnhanceOptions, check_bgr, enhance
from detect.mono import MonoPose, mono_pose
from detect.roi import RoiOptions, ShapeOptions, quantize_hue, roi_area, roi_color, roi_shape

__all__ = ["DetectConfig", "Detection", "detect", "draw_detection", "refine_line"]


@dataclass(frozen=True)
class DetectConfig:
    """Pipeline settings; the defaults work on underwater and in-air frames.

    enhance, roi, shape: stage options. work_width: processing width in pixels (None = full resolution).
    compute_roi: also compute ROI_area and ROI_color (the paper's Table I; not needed for the decision).
    refine: sub-pixel refinement of the lines on the full-resolution image.
    refine_halfwidth: search half-width (full-res pixels) across each line; refine_samples: points per line.
    min_support, max_rms_px, min_edge_contrast, max_line_angle_deg: silhouette checks after refinement (share
        of profiles with an edge, edge-point spread in px, median edge gradient in grey levels per px, angle
        between the two lines); failing them turns the detection into "absent".
    radius: m, known cylinder radius; with ``K`` (3, 3) full-resolution intrinsics it enables the mono pose.
    """

    enhance: EnhanceOptions = EnhanceOptions()
    roi: RoiOptions = RoiOptions()
    shape: ShapeOptions = ShapeOptions()
    work_width: int | None = 320
    compute_roi: bool = True
    refine: bool = True
    refine_halfwidth: float = 4.0
    refine_samples: int = 40
    min_support: float = 0.6
    max_rms_px: float = 1.5
    min_edge_contrast: float = 8.0
    max_line_angle_deg: float = 8.0
    radius: float | None = None
    K: NDArray[np.float64] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.work_width is not None and self.work_width < 32:
            raise ValueError(f"work_width must be >= 32 px or None, got {self.work_width}")
        if (self.radius is None) != (self.K is None):
            raise ValueError("the mono pose needs both radius (m) and K (3, 3); give both or neither")
        if self.K is not None:
            K = np.asarray(self.K, dtype=np.float64)
            if K.shape != (3, 3):
                raise ValueError(f"K must be (3, 3), got {K.shape}")
            object.__setattr__(self, "K", K)


@dataclass(frozen=True)
class Detection:
    """Result of :func:`detect` (full-resolution pixels unless said otherwise).

    present: the shape-based decision. mask: (H, W) bool target region or None. lines: (2, 3) silhouette
    lines or None. bbox: (x, y, w, h) of the mask or None. mono: MonoPose (camera frame, m) or None.
    timings_ms: per stage ("enhance", "roi", "shape", "refine", "mono", "total").
    roi_area, roi_color: (h, w) bool ROI masks at the working resolution ``work_size`` (None unless
    ``compute_roi``); shares of the image are resolution-independent (Table I).
    segments: (2, 4) Hough segments (x1, y1, x2, y2) behind the lines; score: the winner's rectangle score;
    quality: the silhouette checks of the refined lines (see ``DetectConfig``).
    """

    present: bool
    mask: NDArray[np.bool_] | None
    lines: NDArray[np.float64] | None
    bbox: tuple[int, int, int, int] | None
    mono: MonoPose | None
    timings_ms: dict[str, float]
    roi_area: NDArray[np.bool_] | None = field(default=None, repr=False)
    roi_color: NDArray[np.bool_] | None = field(default=None, repr=False)
    work_size: tuple[int, int] = (0, 0)
    segments: NDArray[np.float64] | None = None
    score: float = 0.0
    quality: dict[str, float] = field(default_factory=dict)


def _to_full_line(line: NDArray, s: float) -> NDArray[np.float64]:
    """Working-resolution line -> full resolution. Pixel centres map as ``u_w + 0.5 = s (u + 0.5)``."""
    a, b, c = line
    off = 0.5 * s - 0.5
    full = np.array([a * s, b * s, a * off + b * off + c])
    return full / np.hypot(full[0], full[1])


def refine_line(
    image: NDArray[np.uint8],
    line: NDArray[np.float64],
    span: tuple[NDArray, NDArray],
    halfwidth: float = 4.0,
    samples: int = 40,
) -> LineFit:
    """Sub-pixel refinement of one silhouette line on a (H, W) or (H, W, 3) uint8 image.

    line: normalised (3,) line oriented with the target on its positive side; span: two (2,) pixels on the
    line bounding the part to use. Along ``samples`` points the intensity profile across the line (step
    0.25 px, +-halfwidth) is read by bilinear interpolation; the edge is the extremum of its derivative (the
    norm over colour channels),
    located to sub-pixel by a parabola; a Huber line fit through the edge points gives the new line
    (same orientation). Returns a :class:`LineFit`; with too few edges its line is the input line and its
    support is below 0.25.
    """
    n = line[:2]
    p0, p1 = (np.asarray(p, dtype=np.float64) for p in span)
    # Stay away from the caps, whose silhouette is not on the line.
    t = np.linspace(0.1, 0.9, samples)
    base = p0[None, :] + t[:, None] * (p1 - p0)[None, :]
    base = base - (base @ n + line[2])[:, None] * n[None, :]  # project onto the line
    offsets = np.arange(-halfwidth, halfwidth + 1e-9, 0.25)
    grid = base[:, None, :] + offsets[None, :, None] * n[None, None, :]
    mapx = grid[..., 0].astype(np.float32)
    mapy = grid[..., 1].astype(np.float32)
    prof = cv2.remap(image, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    prof = cv2.GaussianBlur(prof, (5, 1), 0)
    if prof.ndim == 2:
        prof = prof[:, :, None]
    # Distance of each sample to the object's own colour just inside the line (offsets >= 2 px): the
    # silhouette is where it rises, going outwards. This ignores strong texture edges of the background
    # (whose colours are all far from the object's) that a plain gradient maximum would latch onto.
    inner = prof[:, offsets >= min(2.0, halfwidth / 2), :].mean(axis=1, keepdims=True)
    dist = np.sqrt(np.sum((prof - inner) ** 2, axis=2))
    deriv = -np.diff(dist, axis=1)  # > 0 where the distance drops going inwards
    inside = (grid[..., 0] >= 0) & (grid[..., 0] <= image.shape[1] - 1) & (grid[..., 1] >= 0)
    inside &= grid[..., 1] <= image.shape[0] - 1
    valid_rows = inside.all(axis=1)
    k = np.argmax(deriv, axis=1)
    pts = []
    peaks = []
    for i in np.flatnonzero(valid_rows):
        j = int(k[i])
        if j == 0 or j == deriv.shape[1] - 1 or deriv[i, j] < 2.0:
            continue
        ym, y0, yp = deriv[i, j - 1], deriv[i, j], deriv[i, j + 1]
        den = ym - 2 * y0 + yp
        frac = 0.5 * (ym - yp) / den if den < 0 else 0.0
        off = offsets[0] + 0.25 * (j + 0.5 + frac)  # diff sits between samples j and j+1
        pts.append(base[i] + off * n)
        peaks.append(y0 * 4.0)  # grey levels per pixel
    if len(pts) < max(5, samples // 4):
        return LineFit(line, len(pts) / samples, np.inf, 0.0)
    pts = np.array(pts, dtype=np.float32)
    vx, vy, px, py = cv2.fitLine(pts, cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
    new_n = np.array([-vy, vx], dtype=np.float64)
    new_n /= np.linalg.norm(new_n)
    if new_n @ n < 0:
        new_n = -new_n
    new = np.array([new_n[0], new_n[1], -(new_n @ np.array([px, py], dtype=np.float64))])
    res = pts.astype(np.float64) @ new[:2] + new[2]
    rms = float(np.sqrt(np.mean(np.minimum(res * res, 9.0))))  # residuals capped at 3 px: robust spread
    return LineFit(new, len(pts) / samples, rms, float(np.median(peaks)))


@dataclass(frozen=True)
class LineFit:
    """A refined silhouette line: line (3,) normalised; support: share of profiles with an edge; rms_px:
    spread of the edge points about the line (px, residuals capped at 3 px); contrast: median edge
    gradient (grey levels per px)."""

    line: NDArray[np.float64]
    support: float
    rms_px: float
    contrast: float


def _line_quality(fits: list[LineFit], lines: NDArray[np.float64]) -> dict[str, float]:
    cos = abs(float(lines[0, :2] @ lines[1, :2]))
    return {
        "support": min(f.support for f in fits),
        "rms_px": max(f.rms_px for f in fits),
        "contrast": min(f.contrast for f in fits),
        "angle_deg": float(np.degrees(np.arccos(min(cos, 1.0)))),
    }


def _accept(q: dict[str, float], cfg: DetectConfig) -> bool:
    """Silhouette checks on the full-resolution edges: a real cylinder's two lines are sharp, straight, well
    supported and nearly parallel (perspective makes them converge by a few degrees at most)."""
    return (
        q["support"] >= cfg.min_support
        and q["rms_px"] <= cfg.max_rms_px
        and q["contrast"] >= cfg.min_edge_contrast
        and q["angle_deg"] <= cfg.max_line_angle_deg
    )


def _full_mask(
    mask_w: NDArray[np.bool_], s: float, size: tuple[int, int], lines: NDArray[np.float64] | None
) -> NDArray[np.bool_]:
    """Working-resolution region -> full-resolution (H, W) bool mask, upsampling only its bounding box and,
    with ``lines``, clipping it to the band between the refined silhouette lines (one pixel of slack)."""
    W, H = size
    out = np.zeros((H, W), bool)
    x, y, bw, bh = cv2.boundingRect(mask_w.view(np.uint8))
    if bw == 0:
        return out
    x0, y0 = max(x - 1, 0), max(y - 1, 0)
    x1, y1 = min(x + bw + 1, mask_w.shape[1]), min(y + bh + 1, mask_w.shape[0])
    # Full-resolution pixel range covered by the working pixels x0..x1-1 (centres: u_w + 0.5 = s (u + 0.5)).
    u0, v0 = int(np.floor(x0 / s)), int(np.floor(y0 / s))
    u1, v1 = min(int(np.ceil(x1 / s)), W), min(int(np.ceil(y1 / s)), H)
    crop = mask_w[y0:y1, x0:x1].view(np.uint8) * np.uint8(255)
    if s == 1.0:
        up = crop > 127
    else:
        # Map full-res pixel centres of the box into the crop and sample bilinearly.
        uu = ((np.arange(u0, u1) + 0.5) * s - 0.5 - x0).astype(np.float32)
        vv = ((np.arange(v0, v1) + 0.5) * s - 0.5 - y0).astype(np.float32)
        mx, my = np.meshgrid(uu, vv)
        up = cv2.remap(crop, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 127
    if lines is not None:
        vg, ug = np.mgrid[v0:v1, u0:u1]
        for ln in lines:
            up &= ln[0] * ug + ln[1] * vg + ln[2] >= -1.0
    out[v0 : v0 + up.shape[0], u0 : u0 + up.shape[1]] = up
    return out


def detect(image_bgr: NDArray[np.uint8], config: DetectConfig | None = None) -> Detection:
    """Detect a cylindrical target in one (H, W, 3) uint8 BGR frame; module doc for conventions.

    Raises ``ValueError`` for an empty, non-uint8, grayscale or non-finite image.
    """
    t_start = time.perf_counter()
    image_bgr = check_bgr(image_bgr)
    cfg = config or DetectConfig()
    H, W = image_bgr.shape[:2]
    timings: dict[str, float] = {}

    t = time.perf_counter()
    if cfg.work_width is not None and cfg.work_width < W:
        s = cfg.work_width / W
        work = cv2.resize(image_bgr, (cfg.work_width, max(int(round(H * s)), 8)), interpolation=cv2.INTER_AREA)
        s = work.shape[1] / W
    else:
        s, work = 1.0, image_bgr
    enhanced = enhance(work, cfg.enhance)
    timings["enhance"] = (time.perf_counter() - t) * 1e3

    t = time.perf_counter()
    area = color = None
    if cfg.compute_roi:
        area = roi_area(quantize_hue(enhanced, cfg.roi.hue_levels), cfg.roi.hue_levels, cfg.roi.max_fraction)
        color = roi_color(enhanced, cfg.roi.target_colors_bgr, cfg.roi.color_threshold)
    timings["roi"] = (time.perf_counter() - t) * 1e3

    t = time.perf_counter()
    shape = roi_shape(enhanced, cfg.shape)
    timings["shape"] = (time.perf_counter() - t) * 1e3

    t = time.perf_counter()
    mask = lines = bbox = segments = None
    quality: dict[str, float] = {}
    if shape.present and shape.best is not None and shape.best.lines is not None:
        best = shape.best
        lines = np.stack([_to_full_line(ln, s) for ln in best.lines])
        segments = best.segments
        if cfg.refine:
            (cu, cv_), (length, _), ang = best.rect
            dvec = np.array([np.cos(np.radians(ang)), np.sin(np.radians(ang))])
            c_full = (np.array([cu, cv_]) + 0.5) / s - 0.5
            half = 0.5 * length / s * dvec
            span = (c_full - half, c_full + half)
            fits = [refine_line(image_bgr, ln, span, cfg.refine_halfwidth, cfg.refine_samples) for ln in lines]
            lines = np.stack([f.line for f in fits])
            quality = _line_quality(fits, lines)
            if not _accept(quality, cfg):
                lines = segments = None
        if lines is not None:
            mask = _full_mask(shape.mask, s, (W, H), lines if cfg.refine else None)
        if mask is not None and mask.any():
            x, y, bw, bh = cv2.boundingRect(mask.view(np.uint8))
            bbox = (int(x), int(y), int(bw), int(bh))
    timings["refine"] = (time.perf_counter() - t) * 1e3

    t = time.perf_counter()
    pose = None
    if lines is not None and cfg.radius is not None and cfg.K is not None:
        (cu, cv_), _, _ = shape.best.rect
        interior = (np.array([cu, cv_]) + 0.5) / s - 0.5
        try:
            pose = mono_pose(lines, cfg.K, cfg.radius, interior_uv=interior)
        except ValueError:
            pose = None  # degenerate geometry for this frame: report the detection without a pose
    timings["mono"] = (time.perf_counter() - t) * 1e3
    timings["total"] = (time.perf_counter() - t_start) * 1e3
    return Detection(
        present=bool(lines is not None),
        mask=mask,
        lines=lines,
        bbox=bbox,
        mono=pose,
        timings_ms=timings,
        roi_area=area,
        roi_color=color,
        work_size=(work.shape[1], work.shape[0]),
        segments=None if segments is None else (segments + 0.5) / s - 0.5,
        score=float(shape.best.score) if shape.best is not None else 0.0,
        quality=quality,
    )


def draw_detection(image_bgr: NDArray[np.uint8], det: Detection, *, label: str | None = None) -> NDArray[np.uint8]:
    """Overlay a :class:`Detection` on a copy of a (H, W, 3) uint8 BGR image: mask tint, the two lines,
    bounding box, and a text line (present/absent, distance when a mono pose exists)."""
    out = check_bgr(image_bgr).copy()
    H, W = out.shape[:2]
    if det.mask is not None and det.mask.shape == (H, W):
        tint = out.copy()
        tint[det.mask] = (0, 255, 0)
        out = cv2.addWeighted(out, 0.6, tint, 0.4, 0)
    if det.lines is not None:
        for ln in det.lines:
            _draw_line(out, ln, (0, 0, 255))
    if det.bbox is not None:
        x, y, w, h = det.bbox
        cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), (255, 255, 0), 1)
    text = label or ("present" if det.present else "absent")
    if det.mono is not None:
        text += f"  d={det.mono.distance * 1e3:.0f} mm"
    cv2.putText(out, text, (5, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (5, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _draw_line(img: NDArray[np.uint8], line: ArrayLike, color: tuple[int, int, int]) -> None:
    a, b, c = np.asarray(line, dtype=np.float64)
    H, W = img.shape[:2]
    pts = []
    for u in (0.0, W - 1.0):
        if abs(b) > 1e-9:
            pts.append((u, -(a * u + c) / b))
    for v in (0.0, H - 1.0):
        if abs(a) > 1e-9:
            pts.append((-(b * v + c) / a, v))
    pts = [p for p in pts if -1 <= p[0] <= W and -1 <= p[1] <= H]
    if len(pts) >= 2:
        p, q = pts[0], pts[-1]
        cv2.line(img, (int(round(p[0])), int(round(p[1]))), (int(round(q[0])), int(round(q[1]))), color, 1, cv2.LINE_AA)
