"""Evaluation of cylinder pose estimation (the paper's Fig. 7 analogue): synthetic clouds, error metrics, reports.

Success criteria (Oleari et al., MARIS, Sec. "Experimental results", made explicit): axis within 5 deg, axis point
within 2 cm (distance of the fitted axis point from the true axis line, i.e. measured perpendicular to the axis,
since a cylinder's axis point can slide along it), radius within 5 mm.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm

from calib.camera import StereoCalibration, rectify_stereo
from detect.cylinder import CylinderFit, fit_cylinder
from detect.geometry import CylinderAxis
from detect.pipeline import Detection, DetectOptions, detect
from detect.silhouette_stereo import contour_lines_in_view
from detect.stereo_pipeline import StereoDetection, StereoOptions, detect_stereo, roi_cloud
from robots.io import atomic_save_figure, atomic_write_text, pose_from_dict
from robots.parallel import BatchOptions, batch_map
from robots.sim.cell import LabCell, make_lab_cell
from robots.sim.dataset import read_dataset
from robots.sim.water import WaterModel

__all__ = [
    "CellPairs",
    "FitRecord",
    "PoseErrors",
    "StereoEvalReport",
    "StereoSample",
    "SuccessCriteria",
    "SyntheticCloud",
    "FULL_PATH_METHODS",
    "axis_errors",
    "cell_sample",
    "contour_error_px",
    "diagnose_pair",
    "evaluate_full_path",
    "evaluate_stereo",
    "failure_table",
    "NON_CYLINDERS",
    "make_non_cylinder_cloud",
    "make_synthetic_cloud",
    "plot_cloud_with_cylinder",
    "samples_from_cell",
    "samples_from_dataset",
    "score_full_path",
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
    axis point to the true axis line, ``radius`` m absolute. A missing fit has ``(pi/2, inf, inf)``."""

    angle: float
    offset: float
    radius: float

    def success(self, criteria: SuccessCriteria | None = None) -> bool:
        c = criteria or SuccessCriteria()
        return bool(self.angle <= c.max_angle and self.offset <= c.max_offset and self.radius <= c.max_radius_error)


def axis_errors(fit: CylinderAxis | None, truth: CylinderAxis) -> PoseErrors:
    """Errors of a fitted axis against the true one, both in one frame (m): the angle by
    :meth:`CylinderAxis.angle_to`, the offset of the fitted axis point from the true axis line by
    :meth:`CylinderAxis.distance_to`, and the radius difference. ``fit`` None (no model) or with an unknown
    radius: the worst errors ``(pi/2, inf, inf)``.
    """
    if fit is None or not np.isfinite(fit.radius):
        return PoseErrors(math.pi / 2, math.inf, math.inf)
    return PoseErrors(fit.angle_to(truth), truth.distance_to(fit.point), abs(fit.radius - truth.radius))


@dataclass(frozen=True)
class SyntheticCloud:
    """A cloud (N, 3) m with normals (N, 3), the true cylinder (frame "camera") and which points are on it."""

    points: NDArray[np.float64]
    normals: NDArray[np.float64]
    truth: CylinderAxis
    on_cylinder: NDArray[np.bool_]

    @property
    def axis_point(self) -> NDArray[np.float64]:
        return self.truth.point

    @property
    def axis_dir(self) -> NDArray[np.float64]:
        return self.truth.direction

    @property
    def radius(self) -> float:
        return self.truth.radius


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
    return SyntheticCloud(P, N, CylinderAxis(centre, axis, radius, "camera"), on)


NON_CYLINDERS = ("plane", "sphere", "noise", "line", "tiny")


def make_non_cylinder_cloud(rng: np.random.Generator, shape: str, n: int = 1500) -> NDArray[np.float64]:
    """(m, 3) points, m of the order of ``n``, of a shape no cylinder fit should call reliable: "plane" (0.6 m
    square, 1 mm thick), "sphere" (the lower half of a 0.15 m sphere's surface), "noise" (uniform in a 0.6 m cube),
    "line" (a 0.6 m segment, 0.1 mm noise) or "tiny" (40 points in a 1 mm blob); metres.

    Raises
    ------
    ValueError
        ``shape`` not one of :data:`NON_CYLINDERS`.
    """
    if shape == "plane":
        return np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), rng.normal(0, 0.001, n)])
    if shape == "sphere":
        v = rng.normal(size=(n, 3))
        P = 0.15 * v / np.linalg.norm(v, axis=1, keepdims=True)
        return P[P[:, 2] < 0]
    if shape == "noise":
        return rng.uniform(-0.3, 0.3, (n, 3))
    if shape == "line":
        return np.outer(rng.uniform(-0.3, 0.3, n), [1.0, 0.5, 0.2]) + rng.normal(0, 1e-4, (n, 3))
    if shape == "tiny":
        return rng.normal(0, 1e-3, (40, 3))
    raise ValueError(f"shape must be one of {', '.join(NON_CYLINDERS)}, not {shape!r}")


# ------------------------------------------------------------------------------------------------ stereo samples
@dataclass(frozen=True)
class StereoSample:
    """One raw stereo pair with truth: images (H, W, 3) BGR, the rectification (``calib.camera.Rectification``),
    the left target mask (H, W) bool, the left depth (H, W) m (inf = nothing) and the true cylinders, frame
    "stereo" (the left camera)."""

    name: str
    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    rectification: object
    K_left: NDArray[np.float64]
    dist_left: NDArray[np.float64]
    mask: NDArray[np.bool_]
    depth: NDArray[np.float32]
    cylinders: tuple[CylinderAxis, ...]


def samples_from_dataset(path: str | os.PathLike, max_frames: int | None = None) -> Iterator[StereoSample]:
    """The frames of a simulator ``stereo-air`` dataset (``robots.sim.dataset``) as :class:`StereoSample`."""

    ds = read_dataset(path)
    if ds.meta.get("preset") != "stereo-air":
        raise ValueError(f"{path} holds a {ds.meta.get('preset')!r} dataset; evaluate_stereo needs 'stereo-air'")
    left, right = ds.intrinsics(key="left"), ds.intrinsics(key="right")
    rect = rectify_stereo(StereoCalibration(left, right, pose_from_dict(ds.meta["T_right_left"])))
    n = len(ds) if max_frames is None else min(len(ds), max_frames)
    for i in range(n):
        rec = ds.frames[i]
        cyls = tuple(
            CylinderAxis(c["axis_point_m"], c["axis_dir"], c["radius_m"], "stereo") for c in rec["cylinders_stereo"]
        )
        yield StereoSample(f"{i:06d}", ds.image(i, "left"), ds.image(i, "right"), rect, left.K, left.dist,
                           ds.mask(i), ds.depth(i), cyls)  # fmt: skip


@dataclass(frozen=True)
class CellPairs:
    """``n`` stereo pairs of a simulated lab cell (``robots.sim.cell.make_lab_cell(seed, water, ...)``), pair ``i``
    made from its own seeds only: the cylinder re-placed at random by ``np.random.default_rng([seed, 77, i])``
    (radius in ``radius_range``, length in ``length_range``, m) in a cell built afresh, and the water noise drawn
    by ``np.random.default_rng([seed, 78, i])``. A pair is therefore the same whichever process renders it and
    whatever was rendered before (:func:`evaluate_full_path` on workers). Iterating yields :func:`cell_sample`
    of ``0 .. n - 1``.

    ``calibration``: the pair's ESTIMATED calibration (e.g. ``calib.sim_cell.run_stereo_calibration_sim`` on
    another cell of the same arguments), which then rectifies the pairs; None: the simulator's true one.
    ``cell_radius``, ``cell_length`` (m), ``with_board``, ``supersample``: the cell as built (``make_lab_cell``);
    ``cell_radius`` None: its default.
    """

    n: int
    seed: int = 0
    water: str | WaterModel = "coastal"
    radius_range: tuple[float, float] = (0.04, 0.1)
    length_range: tuple[float, float] = (0.3, 0.6)
    supersample: bool = False
    with_board: bool = False
    cell_radius: float | None = None
    cell_length: float | None = None
    calibration: StereoCalibration | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return self.n

    def __iter__(self) -> Iterator[StereoSample]:
        return (cell_sample(self, i) for i in range(self.n))


def cell_sample(spec: CellPairs, index: int) -> StereoSample:
    """Pair ``index`` of ``spec`` (:class:`CellPairs`), with the simulator's truth."""
    kw = {} if spec.cell_radius is None else {"radius": spec.cell_radius}
    if spec.cell_length is not None:
        kw["length"] = spec.cell_length
    cell = make_lab_cell(spec.seed, water=spec.water, with_board=spec.with_board, supersample=spec.supersample, **kw)
    cam = cell.stereo
    calibration = spec.calibration
    if calibration is None:
        calibration = StereoCalibration(cam.left_intrinsics, cam.right_intrinsics, cell.truth.T_right_left)
    cell.randomize_cylinder(np.random.default_rng([spec.seed, 77, index]), radius_range=spec.radius_range,
                            length_range=spec.length_range)  # fmt: skip
    frame = cam.grab(rng=np.random.default_rng([spec.seed, 78, index]))
    return _sample_of(cell, frame, rectify_stereo(calibration), index)


def _sample_of(cell: LabCell, frame, rect, index: int) -> StereoSample:
    cam = cell.stereo
    truth = cam.truth
    c = cell.truth.cylinder.in_frame(np.linalg.inv(truth.T_base_stereo), "stereo")
    name = cam.water if isinstance(cam.water, str) else cam.water.name
    return StereoSample(f"{name}-{index:04d}", frame.left.image, frame.right.image, rect, cam.left_intrinsics.K,
                        cam.left_intrinsics.dist, truth.left.target_mask, truth.left.depth,
                        (CylinderAxis(c.axis_point, c.axis_dir, c.radius, "stereo"),))  # fmt: skip


def samples_from_cell(
    n: int,
    seed: int = 0,
    water: str | WaterModel = "coastal",
    *,
    calibration: StereoCalibration | None = None,
    cell: LabCell | None = None,
    radius_range: tuple[float, float] = (0.04, 0.1),
    length_range: tuple[float, float] = (0.3, 0.6),
    supersample: bool = False,
) -> Iterator[StereoSample]:
    """``n`` stereo pairs of the simulated lab cell under ``water``, the cylinder re-placed at random for each
    (radius in ``radius_range``, length in ``length_range``, m); truth from the simulator.

    ``cell`` None: the pairs of :class:`CellPairs` (each from its own seeds, a cell built from ``seed``,
    ``water`` and ``supersample``). ``cell`` given: that cell (its water and supersampling as built), the
    placements drawn one after the other from ``np.random.default_rng([seed, 77])`` and the noise from its
    camera's generator (pair ``i`` depends on the pairs before it). ``calibration``: the pair's ESTIMATED
    calibration, which then rectifies the pairs; None: the simulator's true one.
    """
    if cell is None:
        yield from CellPairs(n, seed, water, radius_range, length_range, supersample, calibration=calibration)
        return
    cam = cell.stereo
    if calibration is None:
        calibration = StereoCalibration(cam.left_intrinsics, cam.right_intrinsics, cell.truth.T_right_left)
    rect = rectify_stereo(calibration)
    rng = np.random.default_rng([seed, 77])
    for i in range(n):
        cell.randomize_cylinder(rng, radius_range=radius_range, length_range=length_range)
        yield _sample_of(cell, cam.grab(), rect, i)


def _assign_components(
    sample: StereoSample, min_pixels: int, max_surface_err: float = 0.01
) -> list[tuple[NDArray[np.bool_], int]]:
    """Per true cylinder, the pixels of the target mask whose true 3-D point (from the true depth) lies on that
    cylinder's lateral surface (within ``max_surface_err`` m), largest connected part, if >= ``min_pixels``.
    This separates cylinders that touch in the image and leaves out their flat end caps."""
    v, u = np.nonzero(sample.mask & np.isfinite(sample.depth))
    if u.size == 0:
        return []
    z = sample.depth[v, u].astype(np.float64)
    uv = np.column_stack([u, v]).astype(np.float64)[:, None, :]
    xy = cv2.undistortPoints(uv, sample.K_left, sample.dist_left).reshape(-1, 2)
    P = np.column_stack([xy * z[:, None], z])
    out = []
    for j, c in enumerate(sample.cylinders):
        on = np.abs(np.linalg.norm(np.cross(c.direction, P - c.point), axis=1) - c.radius) < max_surface_err
        m = np.zeros(sample.mask.shape, np.uint8)
        m[v[on], u[on]] = 1
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n < 2:
            continue
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[k, cv2.CC_STAT_AREA] >= min_pixels:
            out.append((lab == k, j))
    return out


# ------------------------------------------------------------------------------------------------ evaluation
@dataclass(frozen=True)
class FitRecord:
    """One fit of one target by one method: errors vs truth, time (ms), cloud size and the fit's own verdict."""

    sample: str
    target: int
    method: str
    angle_deg: float
    offset_mm: float
    radius_mm: float
    ms: float
    n_points: int
    fitness: float
    reliable: bool
    success: bool
    sigma_angle_deg: float = math.nan  # the estimate's own 1-sigma predictions (nan: none)
    sigma_offset_mm: float = math.nan
    sigma_radius_mm: float = math.nan
    cause: str = ""  # the full path's fused record, failed or unreliable: which estimate failed (diagnose_pair)
    detail: str = ""  # and what the diagnosis saw: each view's contour error (px), the path taken


@dataclass(frozen=True)
class StereoEvalReport:
    """What :func:`evaluate_stereo` measured: per-fit records, per-method summary rows, a markdown table, the
    stage timings (ms, medians) and the figures written (paths)."""

    records: tuple[FitRecord, ...]
    summary: dict[str, dict[str, float]]
    markdown: str
    stage_ms: dict[str, float]
    figures: tuple[Path, ...] = ()
    n_samples: int = 0
    n_targets: int = 0
    missed: int = 0


def plot_cloud_with_cylinder(
    points: NDArray,
    fit: CylinderFit,
    path: str | os.PathLike,
    *,
    title: str = "",
    max_points: int = 4000,
    seed: int = 0,
) -> Path:
    """The paper's Fig. 4 analogue: the ROI cloud (inliers coloured) with the fitted cylinder drawn as a wireframe."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    rng = np.random.default_rng(seed)
    P = np.asarray(points, float)
    inl = np.zeros(len(P), bool)
    inl[fit.inliers[fit.inliers < len(P)]] = True
    # Show the cylinder's neighbourhood only: stray stereo points metres away would shrink it to a dot.
    d = fit.axis_dir / np.linalg.norm(fit.axis_dir)
    t_ax = (P - fit.axis_point) @ d
    radial = np.linalg.norm(np.cross(d, P - fit.axis_point), axis=1)
    near = (radial < 3 * fit.radius) & (t_ax > fit.extent[0] - 2 * fit.radius) & (t_ax < fit.extent[1] + 2 * fit.radius)
    idx = np.flatnonzero(near)
    sel = rng.choice(idx, min(max_points, idx.size), replace=False)
    fig = plt.figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(projection="3d")
    out_sel, in_sel = sel[~inl[sel]], sel[inl[sel]]
    ax.scatter(*P[out_sel].T, s=1, c="0.55", alpha=0.5, label=f"other points ({100 * (1 - fit.fitness):.0f} %)")
    ax.scatter(*P[in_sel].T, s=2, c="tab:orange", label=f"inliers ({100 * fit.fitness:.0f} %)")
    e1 = np.cross(d, [1.0, 0, 0] if abs(d[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    t = np.linspace(fit.extent[0], fit.extent[1], 12)
    ph = np.linspace(0, 2 * np.pi, 36)
    T, PH = np.meshgrid(t, ph)
    S = (fit.axis_point[:, None, None] + d[:, None, None] * T
         + fit.radius * (np.cos(PH) * e1[:, None, None] + np.sin(PH) * e2[:, None, None]))  # fmt: skip
    ax.plot_wireframe(S[0], S[1], S[2], color="tab:blue", linewidth=0.4, alpha=0.6)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.view_init(elev=-60, azim=-75)  # roughly the camera's view: x right, y down, z away
    ax.set_title(title or f"{fit.method}: r = {1000 * fit.radius:.1f} mm, fitness {fit.fitness:.2f}")
    ax.legend(loc="upper left", markerscale=6)
    with contextlib.suppress(AttributeError, ValueError):  # equal axes where matplotlib supports it
        ax.set_box_aspect(np.ptp(np.vstack([P[sel], S.reshape(3, -1).T]), axis=0))
    atomic_save_figure(fig, path)
    plt.close(fig)
    return path


def _summary(records: list[FitRecord], methods: Iterable[str]) -> dict[str, dict[str, float]]:
    out = {}
    for m in methods:
        rs = [r for r in records if r.method == m]
        if not rs:
            continue
        # Success over every target; error and time distributions over the fits that ran (a target the mono
        # stage missed has no fit, and would only put inf/nan into them).
        ran = [r for r in rs if np.isfinite(r.ms)]
        a = np.array([[r.angle_deg, r.offset_mm, r.radius_mm, r.ms, r.n_points, r.reliable] for r in ran])
        a = a if ran else np.full((1, 6), np.nan)  # no fit ran: no distribution (its misses' inf made inf - inf)
        out[m] = {
            "targets": len(rs),
            "fits": len([r for r in rs if np.isfinite(r.ms)]),
            "success_pct": 100.0 * float(np.mean([r.success for r in rs])),
            "angle_deg_median": float(np.median(a[:, 0])),
            "angle_deg_p95": float(np.percentile(a[:, 0], 95)),
            "offset_mm_median": float(np.median(a[:, 1])),
            "offset_mm_p95": float(np.percentile(a[:, 1], 95)),
            "radius_mm_median": float(np.median(a[:, 2])),
            "radius_mm_p95": float(np.percentile(a[:, 2], 95)),
            "ms_median": float(np.median(a[:, 3])),
            "ms_p95": float(np.percentile(a[:, 3], 95)),
            "points_median": float(np.median(a[:, 4])),
            "reliable_pct": 100.0 * float(np.mean(a[:, 5])),
        }
    return out


def _markdown(summary: dict[str, dict[str, float]], title: str) -> str:
    head = ("| method | targets / fits | success % | axis err deg (median / p95) | axis point mm (median / p95) | "
            "radius mm (median / p95) | ms per fit (median / p95) | points | x RANSAC time |")  # fmt: skip
    lines = [f"**{title}**", "", head, "| " + " | ".join(["---"] * 9) + " |"]
    base = summary.get("ransac", {}).get("ms_median")
    for m, s in summary.items():
        ratio = f"{s['ms_median'] / base:.1f}" if base else "-"
        cells = [
            m,
            f"{s['targets']:.0f} / {s['fits']:.0f}",
            f"{s['success_pct']:.1f}",
            f"{s['angle_deg_median']:.2f} / {s['angle_deg_p95']:.2f}",
            f"{s['offset_mm_median']:.1f} / {s['offset_mm_p95']:.1f}",
            f"{s['radius_mm_median']:.1f} / {s['radius_mm_p95']:.1f}",
            f"{s['ms_median']:.1f} / {s['ms_p95']:.1f}",
            f"{s['points_median']:.0f}",
            ratio,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _boxplot(records: list[FitRecord], methods: list[str], path: Path, title: str, criteria) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(13, 3.6))
    cols = [("angle_deg", "axis error [deg]", math.degrees(criteria.max_angle)),
            ("offset_mm", "axis point error [mm]", 1000 * criteria.max_offset),
            ("radius_mm", "radius error [mm]", 1000 * criteria.max_radius_error),
            ("ms", "time per fit [ms]", None)]  # fmt: skip
    for ax, (key, label, limit) in zip(axes, cols, strict=True):
        data = [[getattr(r, key) for r in records if r.method == m and np.isfinite(r.ms)] or [0.0] for m in methods]
        ax.boxplot(data, tick_labels=methods, showfliers=True)
        if limit is not None:
            ax.axhline(limit, color="tab:red", linestyle="--", linewidth=0.8, label="success limit")
            ax.legend(fontsize=7)
        if key == "ms":
            ax.set_yscale("log")
        ax.set_ylabel(label)
    fig.suptitle(title)
    fig.tight_layout()
    atomic_save_figure(fig, path)
    plt.close(fig)
    return path


def evaluate_stereo(
    frames: str | os.PathLike | Iterable[StereoSample],
    methods: Iterable[str] = ("ransac", "pso", "de"),
    out_dir: str | os.PathLike | None = None,
    *,
    roi_source: str = "truth",
    max_frames: int | None = None,
    options: StereoOptions | None = None,
    criteria: SuccessCriteria | None = None,
    min_pixels: int = 1500,
    seed: int = 0,
    title: str | None = None,
    progress: bool = True,
) -> StereoEvalReport:
    """Fig. 7 analogue: fit every visible target of every stereo pair with each method and score it vs truth.

    frames: a ``stereo-air`` dataset directory or an iterable of :class:`StereoSample`. roi_source: ``"truth"`` (the
    true target mask per cylinder: evaluates the 3-D stage alone) or ``"mono"`` (the mono detector's ROI and mask,
    i.e. the full stereo path; a missed detection counts as a failure of every method). options: a
    :class:`detect.stereo_pipeline.StereoOptions` (cloud and fit settings; its ``method`` and ``fit`` are not
    used: each method runs with its default options). Writes
    ``pose_eval.md``, ``pose_eval.csv``, ``pose_eval_boxplot.png`` and ``pose_eval_cloud.png`` into ``out_dir``.
    """
    methods = list(methods)
    if roi_source not in ("truth", "mono"):
        raise ValueError(f"roi_source must be 'truth' or 'mono', got {roi_source!r}")
    crit = criteria or SuccessCriteria()
    opt = options or StereoOptions()
    samples = samples_from_dataset(frames, max_frames) if isinstance(frames, (str, os.PathLike)) else frames
    records: list[FitRecord] = []
    stage: dict[str, list[float]] = {"bm": [], "reproject": [], "normals": []}
    best_fig = None
    n_samples = n_targets = missed = 0
    bar = tqdm(
        samples, desc="stereo eval", unit="pair", file=sys.stderr, disable=not (progress and sys.stderr.isatty())
    )
    for sample in bar:
        n_samples += 1
        rect = sample.rectification
        L, R = rect.remap(sample.left, sample.right)
        targets = _assign_components(sample, min_pixels)
        rois: list[tuple[NDArray[np.bool_] | None, int]] = []
        if roi_source == "truth":
            for comp, j in targets:
                m = cv2.remap(comp.astype(np.uint8) * 255, *rect.maps[0], cv2.INTER_NEAREST) > 127
                rois.append((m, j))
        else:
            det = detect(L, opt.detect if opt.detect is not None else DetectOptions())
            for comp, j in targets:
                m_true = cv2.remap(comp.astype(np.uint8) * 255, *rect.maps[0], cv2.INTER_NEAREST) > 127
                hit = det.present and det.mask is not None and np.count_nonzero(det.mask & m_true) > 0.3 * m_true.sum()
                rois.append((det.mask if hit else None, j))
        for mask, j in rois:
            n_targets += 1
            truth = sample.cylinders[j]
            if mask is None:
                missed += 1
                for m in methods:
                    records.append(
                        FitRecord(sample.name, j, m, 90.0, math.inf, math.inf, math.nan, 0, 0.0, False, False)
                    )
                continue
            ys, xs = np.nonzero(mask)
            h, w = mask.shape
            mg = opt.cloud.roi_margin
            x0, y0 = max(int(xs.min()) - mg, 0), max(int(ys.min()) - mg, 0)
            roi = (x0, y0, min(int(xs.max()) + mg, w - 1) - x0 + 1, min(int(ys.max()) + mg, h - 1) - y0 + 1)
            P, N, cloud, t = roi_cloud(L, R, rect, roi, opt.cloud, mask)
            for k in stage:
                stage[k].append(t[k])
            rng = np.random.default_rng([seed, n_targets])
            if len(P) > opt.cloud.max_points:
                sel = rng.choice(len(P), opt.cloud.max_points, replace=False)
                P, N = P[sel], N[sel]
            for m in methods:
                if len(P) < 30:
                    records.append(FitRecord(sample.name, j, m, 90.0, math.inf, math.inf, math.nan, len(P), 0.0,
                                             False, False))  # fmt: skip
                    continue
                t0 = time.perf_counter()
                fit = fit_cylinder(P, N, m, opt.criterion, seed=rng, frame="stereo")
                ms = 1e3 * (time.perf_counter() - t0)
                e = axis_errors(fit.axis, truth)
                ok = e.success(crit)
                records.append(FitRecord(sample.name, j, m, math.degrees(e.angle), 1000 * e.offset, 1000 * e.radius,
                                         ms, len(P), fit.fitness, fit.reliable, ok))  # fmt: skip
                if m == methods[0] and ok and (best_fig is None or len(P) > best_fig[0]):
                    best_fig = (len(P), P, fit, sample.name)
    summary = _summary(records, methods)
    ttl = title or f"Cylinder pose from stereo ({n_samples} pairs, {n_targets} targets, ROI: {roi_source})"
    md = _markdown(summary, ttl)
    stage_ms = {k: float(np.median(v)) for k, v in stage.items() if v}
    if stage_ms:
        md += "\nStage medians (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in stage_ms.items()) + "\n"
    if missed:
        md += f"\nMono stage missed {missed} of {n_targets} targets (counted as failures).\n"
    figures: list[Path] = []
    if out_dir is not None:
        out = _write_tables(out_dir, md, records)
        if records:
            figures.append(_boxplot(records, methods, out / "pose_eval_boxplot.png", ttl, crit))
        if best_fig is not None:
            _, P, fit, name = best_fig
            label = f"pair {name}: {fit.method}, r = {1000 * fit.radius:.1f} mm"
            figures.append(plot_cloud_with_cylinder(P, fit, out / "pose_eval_cloud.png", title=label))
    return StereoEvalReport(tuple(records), summary, md, stage_ms, tuple(figures), n_samples, n_targets, missed)


def _write_tables(out_dir: str | Path, md: str, records: list[FitRecord]) -> Path:
    """Write ``pose_eval.md`` and ``pose_eval.csv`` (one row per fit record) into ``out_dir`` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "pose_eval.md", md)
    buf = io.StringIO()
    wr = csv.writer(buf)
    wr.writerow(list(FitRecord.__dataclass_fields__))
    for r in records:
        wr.writerow([getattr(r, k) for k in FitRecord.__dataclass_fields__])
    atomic_write_text(out / "pose_eval.csv", buf.getvalue())
    return out


# ------------------------------------------------------------------------------------------- the full path
FULL_PATH_METHODS = ("cloud", "mono", "silhouette", "fused")


def _coverage(records: list[FitRecord]) -> str:
    """How often each method's predicted 2 sigma covers its actual error (95 % when the sigmas are honest)."""
    out = []
    for m in ("silhouette", "fused"):
        rs = [r for r in records if r.method == m and np.isfinite(r.sigma_offset_mm)]
        if not rs:
            continue
        cov = [np.mean([getattr(r, k) <= 2 * getattr(r, f"sigma_{k}") for r in rs]) for k in
               ("angle_deg", "offset_mm", "radius_mm")]  # fmt: skip
        out.append(f"{m} {100 * cov[0]:.0f} / {100 * cov[1]:.0f} / {100 * cov[2]:.0f} % of {len(rs)}")
    if not out:
        return ""
    return "\nActual error within the predicted 2 sigma (axis / point / radius): " + "; ".join(out) + ".\n"


def _errors_cell(r: FitRecord | None) -> str:
    """"axis deg / point mm / radius mm" of a record (" ok" when it meets the criteria); "-" without an estimate."""
    if r is None or not np.isfinite(r.offset_mm):
        return "-"
    return f"{r.angle_deg:.1f} / {r.offset_mm:.0f} / {r.radius_mm:.1f}" + (" ok" if r.success else "")


def failure_table(records: Iterable[FitRecord]) -> str:
    """Markdown: every pair whose fused estimate failed or was not trusted, with its cause
    (:func:`diagnose_pair`) and each estimate's errors (axis deg / point mm / radius mm), then the count per
    cause; "" when there is none."""
    by_pair: dict[str, dict[str, FitRecord]] = {}
    for r in records:
        by_pair.setdefault(r.sample, {})[r.method] = r
    rows, counts = [], {}
    for name, rs in by_pair.items():
        f = rs.get("fused")
        if f is None or not f.cause:
            continue
        counts[f.cause] = counts.get(f.cause, 0) + 1
        errs = [_errors_cell(rs.get(m)) for m in ("silhouette", "cloud", "mono", "fused")]
        rows.append(f"| {name} | {f.cause} | {' | '.join(errs)} | {'yes' if f.reliable else 'no'} | {f.detail} |")
    if not rows:
        return ""
    head = ["", "Failed or unreliable fused estimates (errors: axis deg / point mm / radius mm; ok: meets Fig. 7):",
            "", "| pair | cause | silhouette | cloud | mono | fused | reliable | detail |",
            "| " + " | ".join(["---"] * 8) + " |"]  # fmt: skip
    tally = "Causes: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1])) + "."
    return "\n".join(head + rows + ["", tally]) + "\n"


def _found_target(sample: StereoSample, det) -> int:
    """Index of the true cylinder whose visible surface the detection's mask (rectified left) covers most."""
    if det is None or det.mask is None:
        return 0
    rect = sample.rectification
    best, j_best = 0, 0
    for comp, j in _assign_components(sample, 50):
        m = cv2.remap(comp.astype(np.uint8) * 255, *rect.maps[0], cv2.INTER_NEAREST) > 127
        k = int(np.count_nonzero(m & det.mask))
        if k > best:
            best, j_best = k, j
    return j_best


def contour_error_px(det: Detection | None, truth: CylinderAxis, rectification, view: str = "left") -> float:
    """How far (px) a view's detected contour lines lie from the true cylinder's: the largest distance, at
    the two ends of each detected line's extent (its segments' end points projected onto it), from the true
    contour it matches (:func:`detect.silhouette_stereo.contour_lines_in_view` of ``truth``, frame "stereo",
    in the rectified ``view`` "left" or "right"). inf when the detection has no lines or the truth does not
    project (a camera inside it)."""
    if det is None or not det.present or det.lines is None:
        return math.inf
    R1 = np.asarray(rectification.R1, dtype=np.float64)
    P = np.asarray(rectification.P1 if view == "left" else rectification.P2, dtype=np.float64)
    T_cam_rect = np.eye(4)
    T_cam_rect[0, 3] = P[0, 3] / P[0, 0]  # 0 for the left view; the right rectified camera sits at +B on x
    true = contour_lines_in_view(R1 @ truth.point, R1 @ truth.direction, truth.radius, P[:3, :3], T_cam_rect)
    if true is None:
        return math.inf
    pts = det.extent_points()
    if pts is None:
        return math.inf
    worst = 0.0
    for ln in np.asarray(det.lines, dtype=np.float64):
        along = np.array([-ln[1], ln[0]])
        t = pts @ along
        ends = -ln[2] * ln[:2] + np.outer([t.min(), t.max()], along)
        j = int(np.argmax(true[:, :2] @ ln[:2]))  # the true contour whose oriented normal it shares
        worst = max(worst, float(np.max(np.abs(ends @ true[j, :2] + true[j, 2]))))
    return worst


def diagnose_pair(
    det: StereoDetection,
    errors: dict[str, PoseErrors],
    truth: CylinderAxis,
    rectification,
    criteria: SuccessCriteria | None = None,
    max_contour_px: float = 3.0,
    off_pipe_px: float = 20.0,
) -> tuple[str, str]:
    """Why the full path's fused estimate of one pair failed or was not trusted: ``(cause, detail)``, ``("", "")``
    for a reliable success.

    ``errors``: :func:`axis_errors` of each of :data:`FULL_PATH_METHODS`. The first that applies: ``"no
    estimate"``; ``"no left contours"`` (the mono stage found nothing on the left; the right view's rescued
    it); ``"left ROI off the pipe"`` (the left mono detection's contours more than ``off_pipe_px`` from the
    true ones, :func:`contour_error_px`: another object, the cast shadow); ``"left contours off"`` (more than
    ``max_contour_px``: on the pipe, one side misplaced); ``"right contours missing or wrong"`` (more than
    ``max_contour_px``, and the silhouettes failed); ``"silhouette degenerate"``; for a success the fusion did
    not trust, ``"too uncertain"`` (its predicted errors beyond the criteria) or ``"failed its own checks"``
    (``FusedAxis.trusted`` False); ``"fusion's choice"`` (the silhouettes or the cloud fit met the criteria,
    the fused estimate did not); ``"silhouette and cloud off"``. When the target was chosen by both views (the
    pair search) the mono detections are not the estimate's and only the estimates' errors decide. A success
    the fusion did not trust is prefixed ``"unreliable: "``; a failure it trusted ``"reliable but wrong: "``.
    ``detail``: each view's contour error (px) or, for a pair the pair search chose, its four-line fit's chi^2
    per degree of freedom (with the radius prior); the path taken and the fusion's parts.
    """
    crit = criteria or SuccessCriteria()
    ok = {m: e.success(crit) for m, e in errors.items()}
    fused = det.fused
    if fused is not None and fused.reliable and ok["fused"]:
        return "", ""
    paired = det.paired
    left_px = contour_error_px(det.mono, truth, rectification, "left")
    right_px = contour_error_px(det.right, truth, rectification, "right")
    sil = det.silhouette
    if paired and sil is not None:
        # The mono detections are not the estimate's: the chosen pair's own fit says how well its lines agree.
        parts = [f"pair search, four-line chi2/dof {sil.chi2 / max(sil.dof, 1):.1f}"]
    else:
        parts = [f"L {left_px:.1f} px, R {right_px:.1f} px"] + (["paired"] if paired else [])
    if det.fit_skipped:
        parts.append("fit skipped")
    if fused is not None:
        parts.append("used " + "+".join(fused.used))
        if fused.conflicts:
            parts.append("refused " + "+".join(fused.conflicts))
    detail = "; ".join(parts)
    if fused is None:
        return "no estimate", detail
    if not paired and not np.isfinite(left_px):
        cause = "no left contours"
    elif not paired and left_px > off_pipe_px:
        cause = "left ROI off the pipe"
    elif not paired and left_px > max_contour_px:
        cause = "left contours off"
    elif not paired and right_px > max_contour_px and (sil is None or not ok["silhouette"]):
        cause = "right contours missing or wrong"
    elif sil is not None and sil.degenerate:
        cause = "silhouette degenerate"
    elif ok["fused"]:  # right, not trusted: why not
        cause = "too uncertain" if fused.trusted else "failed its own checks"
    elif ok["silhouette"] or ok["cloud"]:
        cause = "fusion's choice"
    else:
        cause = "silhouette and cloud off"
    if ok["fused"]:
        cause = "unreliable: " + cause
    elif fused.reliable:
        cause = "reliable but wrong: " + cause
    return cause, detail


def score_full_path(
    sample: StereoSample,
    options: StereoOptions | None = None,
    criteria: SuccessCriteria | None = None,
    known_radius: bool = True,
) -> tuple[list[FitRecord], dict[str, float]]:
    """One pair through :func:`detect.stereo_pipeline.detect_stereo`: a :class:`FitRecord` per method of
    :data:`FULL_PATH_METHODS` (see :func:`evaluate_full_path`) and the path's stage timings (ms)."""
    crit = criteria or SuccessCriteria()
    opt = options or StereoOptions()
    s = sample
    truth = s.cylinders[0]
    if len(s.cylinders) > 1 and known_radius:  # the radius of the target the mono stage will pick
        probe = detect(s.rectification.remap(s.left, s.right)[0], opt.detect or DetectOptions())
        truth = s.cylinders[_found_target(s, probe)]
    run = replace(opt, radius=truth.radius) if known_radius else opt
    det = detect_stereo(s.left, s.right, s.rectification, run)
    if len(s.cylinders) > 1 and not known_radius:  # score the target the mono stage picked
        truth = s.cylinders[_found_target(s, det.mono)]
    sil = det.silhouette
    one_view = sil is not None and not np.isfinite(sil.epipolar_angle_deg)
    t = det.timings_ms
    est = {
        "cloud": (det.fit.axis if det.fit is not None else None, det.fit is not None and det.fit.reliable,
                  t.get("fit", math.nan),
                  len(det.points) if det.points is not None else 0, det.fit.fitness if det.fit else 0.0),
        "mono": (det.mono_axis, det.mono_axis is not None, t.get("mono", math.nan), 0, math.nan),
        "silhouette": (sil.axis if sil is not None and not one_view else None,
                       sil is not None and not sil.degenerate, t.get("silhouette", math.nan), 0, math.nan),
        "fused": (det.fused.axis if det.fused else None, det.fused is not None and det.fused.reliable,
                  t.get("total", math.nan), 0, math.nan),
    }  # fmt: skip
    sig = {"silhouette": sil if sil is not None and not one_view else None, "fused": det.fused}
    errors = {m: axis_errors(v[0], truth) for m, v in est.items()}
    cause, detail = diagnose_pair(det, errors, truth, s.rectification, crit)
    records = []
    for m, (ax, rel, ms, npts, fitness) in est.items():
        e = errors[m]
        g = sig.get(m)
        sd = (math.nan,) * 3 if g is None or ax is None else (
            math.degrees(g.sigma_angle), 1000 * g.sigma_offset, 1000 * g.sigma_radius)  # fmt: skip
        why = (cause, detail) if m == "fused" else ("", "")
        records.append(FitRecord(s.name, 0, m, math.degrees(e.angle), 1000 * e.offset, 1000 * e.radius,
                                 ms if ax is not None else math.nan, npts, fitness, bool(rel),
                                 e.success(crit), *sd, *why))  # fmt: skip
    return records, dict(t)


def _score_cell_pair(
    spec: CellPairs, options: StereoOptions, criteria: SuccessCriteria, known_radius: bool, index: int
) -> tuple[list[FitRecord], dict[str, float]]:
    """:func:`score_full_path` of pair ``index`` of ``spec``, rendered where it runs (a worker)."""
    return score_full_path(cell_sample(spec, index), options, criteria, known_radius)


def evaluate_full_path(
    samples: Iterable[StereoSample] | CellPairs,
    options: StereoOptions | None = None,
    out_dir: str | os.PathLike | None = None,
    *,
    criteria: SuccessCriteria | None = None,
    known_radius: bool = True,
    title: str = "full stereo path",
    progress: bool = True,
    batch: BatchOptions | None = None,
) -> StereoEvalReport:
    """Every estimate of :func:`detect.stereo_pipeline.detect_stereo` on raw pairs, scored vs truth (Fig. 7).

    The full path: rectification (the sample's, e.g. from an estimated calibration), the mono stage's ROI and
    contours on the left image, the right image's contours, the ROI cloud fit (``"cloud"``), the mono pose
    (``"mono"``), silhouette stereo (``"silhouette"``) and their fusion (``"fused"``). Each sample's first
    cylinder is the target (the lab cell has one); a method without an estimate fails. ``known_radius``: give
    the pipeline the true radius (as the grasp does). ``FitRecord.reliable`` is the method's own verdict (the
    fit's ``reliable``, the fusion's ``reliable``; silhouettes and mono: not degenerate), ``ms`` the whole
    path's time for ``"fused"`` and the stage's for the others. Writes ``pose_eval.md`` / ``.csv`` into
    ``out_dir``.

    ``batch``: with :class:`CellPairs` as ``samples``, where the pairs are rendered and scored
    (:func:`robots.parallel.batch_map`: worker processes or a Ray cluster, one task per pair); the records
    are the same as in this process's loop, only the times (``ms``, the stage medians) differ from run to
    run. None, or other samples: a loop in this process.
    """
    crit = criteria or SuccessCriteria()
    opt = options or StereoOptions()
    records: list[FitRecord] = []
    stage: dict[str, list[float]] = {}
    if batch is not None and isinstance(samples, CellPairs):
        fn = partial(_score_cell_pair, samples, opt, crit, known_radius)
        show = progress and sys.stderr.isatty()
        results = batch_map(fn, range(len(samples)), replace(batch, desc=title, progress=show),
                            label=lambda i, _: f"pair {i} of {title}")  # fmt: skip
    else:
        bar = tqdm(samples, desc=title, unit="pair", file=sys.stderr, disable=not (progress and sys.stderr.isatty()))
        results = (score_full_path(s, opt, crit, known_radius) for s in bar)
    n = 0
    for recs, timings in results:
        n += 1
        records += recs
        for k, v in timings.items():
            stage.setdefault(k, []).append(v)
    summary = _summary(records, FULL_PATH_METHODS)
    ttl = f"{title} ({n} pairs, radius {'known' if known_radius else 'unknown'})"
    md = _markdown(summary, ttl)
    fused = [r for r in records if r.method == "fused"]
    rel = [r for r in fused if r.reliable]
    unrel = [r for r in fused if not r.reliable]
    if fused:
        wrong = sum(not r.success for r in rel)
        md += (f"\nFused marked reliable: {len(rel)} of {len(fused)} ({wrong} reliable but wrong); success among "
               f"them {100 * np.mean([r.success for r in rel]) if rel else math.nan:.1f} %, among the rest "
               f"{100 * np.mean([r.success for r in unrel]) if unrel else math.nan:.1f} %.\n")  # fmt: skip
    md += _coverage(records)
    md += failure_table(records)
    stage_ms = {k: float(np.median(v)) for k, v in stage.items()}
    if stage_ms:
        md += "\nStage medians (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in stage_ms.items()) + "\n"
    if out_dir is not None:
        _write_tables(out_dir, md, records)
    return StereoEvalReport(tuple(records), summary, md, stage_ms, (), n, n, 0)
