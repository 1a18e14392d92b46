"""The main job: the whole lab scenario on the simulated cell, measured against the truth and the paper.

Stages (each a function returning a :class:`StageResult`; later stages use what earlier ones estimated,
never the simulator's truth, which is read only to score):

1. camera calibration of the eye-in-hand camera (Zhang, from its hand-eye views of the floor board) and of
   the stereo pair (a board carried by the gripper);
2. hand-eye calibration from 20 arm motions (Tsai-Lenz and the robust refinement) and stereo-to-base
   registration (``calib.sim_cell.REGISTRATION_ROUTE``: AX = ZB on the stereo calibration's views; the paper's
   route through the floor board seen by both cameras, Sec. IV, is the other);
3. mono-camera detection on a small underwater set of gray, orange and empty frames (Tables I–III);
4. stereo pose estimation by RANSAC, PSO and DE on in-air stereo pairs (Fig. 7);
5. approach-and-grasp trials with Δθ (Table V).

:func:`run_demo` runs them, writes ``report.md`` / ``report.html`` with the pictures and calibration files,
and returns a :class:`DemoResult` whose ``ok`` is False when any stage failed.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from approach.calibration import CellCalibration
from approach.report import Report
from approach.trials import TrialsOptions, run_trials
from calib.camera import StereoCalibration, rectify_stereo
from calib.sim_cell import HANDEYE_VIEWS, STEREO_VIEWS, SimCellCalibration, calibrate_sim_cell
from detect.evaluation.detection import FrameRecord, evaluate_dataset, rocking_sequence
from detect.evaluation.pose import StereoSample, evaluate_stereo
from detect.geometry import CylinderAxis
from detect.pipeline import Detection, DetectOptions, detect, draw_detection
from robots.io import atomic_write_png, atomic_write_text
from robots.paper import PAPER_TABLE2, PAPER_TABLE_V
from robots.parallel import BatchOptions, batch_map
from robots.sim.cell import LabCell, make_lab_cell
from robots.sim.dataset import write_dataset

__all__ = ["DemoOptions", "DemoResult", "StageResult", "run_demo"]



@dataclass(frozen=True)
class DemoOptions:
    """``quick`` shrinks every stage (for a smoke run under a minute); ``progress`` shows tqdm bars; ``batch``
    is where the per-frame work of stages 3 and 4 runs (:func:`robots.parallel.batch_map`: rendering the
    datasets, detecting their frames and the rocking sequences; None: in this process). The report's figures
    are the same with any workers: every frame carries its own seed. The calibration chain and the trials
    share the one cell and its generator, so they run in this process."""

    seed: int = 0
    out_dir: Path = Path("seagrasp-demo")
    quick: bool = False
    progress: bool = True
    batch: BatchOptions | None = None

    def n(self, full: int, quick: int) -> int:
        return quick if self.quick else full


@dataclass(frozen=True)
class StageResult:
    """One stage: ``rows`` are (quantity, ours, truth or target, paper) for the summary and the report."""

    name: str
    ok: bool
    seconds: float
    rows: tuple[tuple[str, str, str, str], ...] = ()
    message: str = ""
    images: tuple[tuple[str, str], ...] = ()  # (path relative to out_dir, caption)
    files: tuple[tuple[str, str], ...] = ()  # (path relative to out_dir, description)
    text: str = ""  # markdown tables or notes for the report


@dataclass(frozen=True)
class DemoResult:
    stages: tuple[StageResult, ...]
    out_dir: Path
    report_md: Path | None
    report_html: Path | None
    seconds: float

    @property
    def ok(self) -> bool:
        return all(s.ok for s in self.stages)


@dataclass
class _Context:
    """What the stages hand on to each other (mutable on purpose: it is the demo's working state)."""

    options: DemoOptions
    out: Path
    cell: LabCell | None = None
    cell_calibration: SimCellCalibration | None = None  # the whole chain, run in stage 1
    calibration: CellCalibration | None = None  # built from it: what the trials use
    stereo_calibration: StereoCalibration | None = None


def _rel(ctx: _Context, p: str | os.PathLike[str]) -> str:
    return str(Path(p).resolve().relative_to(ctx.out.resolve()))


def _mm(x: float) -> str:
    return f"{x * 1e3:.2f} mm"


def _deg(x_rad: float) -> str:
    return f"{math.degrees(x_rad):.3f}°"


# ----------------------------------------------------------------------------------- 1. camera calibration
def stage_cameras(ctx: _Context) -> StageResult:
    """The cell's calibration chain (``calib.sim_cell.calibrate_sim_cell``: hand-eye session, eye-in-hand intrinsics
    from its views of the floor board, refined hand-eye, stereo pair from a carried board, registration); this
    stage reports the cameras' part, stage 2 the hand-eye and the registration."""

    o = ctx.options
    topt = TrialsOptions()
    # The lab preset of the trials (in air with a real sensor's noise) and a pipe the 85 mm gripper can hold.
    ctx.cell = cell = make_lab_cell(
        o.seed, water=topt.water, radius=topt.radius_m, length=topt.length_m, supersample=topt.supersample
    )
    r = calibrate_sim_cell(
        cell,
        np.random.default_rng([o.seed, 1]),
        n_handeye_views=o.n(HANDEYE_VIEWS, 12),
        n_stereo_views=o.n(STEREO_VIEWS, 8),
        n_registration_views=o.n(6, 4),
        out_dir=ctx.out / "calibration",
        progress=o.progress,
    )
    ctx.cell_calibration = r  # stage 2 reports its hand-eye and registration
    ctx.stereo_calibration = r.stereo
    ctx.calibration = CellCalibration(
        r.T_flange_cam, r.T_base_stereo, r.wrist.intrinsics, r.stereo, source="estimated by the demo"
    )
    e = r.errors
    rows = (
        ("eye-in-hand views used", f"{len(r.wrist.used)} of {r.capture.recorded}", "", ""),
        ("eye-in-hand reprojection RMS", f"{r.wrist.rms:.3f} px", "corner noise only", ""),
        ("eye-in-hand focal length error", f"{e.wrist_focal_px:.2f} px", "0 px", ""),
        ("eye-in-hand principal point error", f"{e.wrist_principal_point_px:.2f} px", "0 px", ""),
        ("stereo reprojection RMS", f"{r.stereo.rms:.3f} px", "", ""),
        ("stereo baseline error", f"{e.stereo_baseline_mm:.2f} mm", "0 mm", ""),
        ("stereo relative rotation error", f"{e.stereo_rotation_deg:.3f}°", "0°", ""),
    )
    files = (
        (_rel(ctx, r.files["wrist_camera_info"]), "eye-in-hand intrinsics (ROS camera_info)"),
        (_rel(ctx, r.files["stereo_left"]), "stereo left camera (ROS camera_info with rectification R, P)"),
        (_rel(ctx, r.files["stereo_right"]), "stereo right camera (ROS camera_info with rectification R, P)"),
    )
    return StageResult("camera calibration", True, 0.0, rows, files=files)


# ------------------------------------------------------------------------- 2. hand-eye and registration
def stage_handeye(ctx: _Context) -> StageResult:
    """Tsai-Lenz and the refined hand-eye on the recorded motions (with the ESTIMATED intrinsics), then the
    stereo-to-base registration, as estimated in stage 1's calibration chain (its route:
    ``SimCellCalibration.registration_route``); errors against the hidden truth."""
    r = ctx.cell_calibration
    if r is None or ctx.calibration is None:
        raise RuntimeError("camera calibration (stage 1) did not finish")
    e, quality, refined = r.errors, r.motion_quality, r.refined
    rows = (
        ("motions used (rejected)", f"{len(refined.used)} ({len(refined.rejected)})", "", "15 poses"),
        (
            "motion rotation-axis spread",
            f"{quality.axis_spread:.2f} (angles {quality.angle_range_deg[0]:.0f}–{quality.angle_range_deg[1]:.0f}°)",
            "> 0.3: not about one axis",
            "",
        ),
        ("Tsai-Lenz error vs truth", f"{e.handeye_tsai_mm:.2f} mm, {e.handeye_tsai_deg:.3f}°", "0", ""),
        ("refined error vs truth", f"{e.handeye_mm:.2f} mm, {e.handeye_deg:.3f}°", "≤ 0.5 mm, 0.05°", ""),
        ("refined residual RMS", f"{refined.rms_trans_mm:.2f} mm, {refined.rms_rot_deg:.3f}°", "", ""),
        ("registration error vs truth", f"{e.registration_mm:.2f} mm, {e.registration_deg:.3f}°", "0", ""),
    )
    images = ((_rel(ctx, r.files["handeye_residuals"]), "hand-eye residuals per sample (refined)"),)
    files = (
        (_rel(ctx, r.files["handeye"]), "hand-eye calibration T_tool0_camera (translation m, quaternion x y z w)"),
        (_rel(ctx, r.files["registration"]), "stereo-to-base registration T_base_link_stereo"),
    )
    return StageResult(
        "hand-eye and registration", True, 0.0, rows, "timed in stage 1 (one calibration chain)", images, files
    )


# ------------------------------------------------------------------------------------ 3. mono detection
def stage_detection(ctx: _Context) -> StageResult:
    """Tables I-III on a small underwater set written by the simulator (gray, orange and empty frames), and a
    rocking sequence at 1.5 m for the mono distance (Table III)."""


    o = ctx.options
    ds_dir = ctx.out / "datasets" / "table2-small"
    write_dataset(ds_dir, "table2", frames=o.n(60, 18), seed=o.seed, progress=o.progress, batch=o.batch)
    rep = evaluate_dataset(ds_dir, progress=o.progress, batch=o.batch)
    tot = rep.metrics["total"]
    rows = [
        ("Table II F-measure", f"{tot['F']:.1f} %", "≥ 97 %", f"{PAPER_TABLE2['F']:.1f} %"),
        ("Table II 1-FPR", f"{tot['1-FPR']:.1f} %", "≥ 90 %", f"{PAPER_TABLE2['1-FPR']:.1f} %"),
        ("Table II precision / recall", f"{tot['precision']:.1f} / {tot['recall']:.1f} %", "", "91.0 / 97.4 %"),
        ("mask IoU (mean over true positives)", f"{rep.iou_mean:.2f}", "≥ 0.7", "not reported"),
    ]
    # Table III: a pipe 1.5 m away seen from a rocking support, in the paper's turbid lake and in air.
    overlay = []
    have_pose = {}
    for water in ("turbid-lake", "air"):
        seq = rocking_sequence(o.n(30, 10), range_m=1.5, water=water, seed=o.seed)
        dets = list(batch_map(_detect_record, seq, o.batch, label=lambda i, _r, w=water: f"{w} rocking frame {i}"))
        overlay += [draw_detection(r.image, x) for r, x in zip(seq[:1], dets[:1], strict=True)]
        d = np.array([x.mono.distance for x in dets if x.mono is not None])
        d_true = np.array([r.distance for r, x in zip(seq, dets, strict=True) if x.mono is not None])
        have_pose[water] = d.size > 0
        if not d.size:
            rows.append((f"Table III mono distance ({water})", "no mono pose", "", ""))
            continue
        err = np.abs(d - d_true) / d_true
        rows.append(
            (f"Table III mono distance ({water}, {d.size}/{len(seq)} frames)",
             f"{1e3 * d.mean():.0f} ± {1e3 * d.std():.0f} mm (error median {100 * np.median(err):.1f} %)",
             f"{1e3 * d_true.mean():.0f} mm, error < 3 %, std < 50 mm",
             "1441 ± 169 mm" if water != "air" else "")
        )  # fmt: skip
    overlay_png = atomic_write_png(ctx.out / "figures" / "detection_overlay.png", np.hstack(overlay))
    tables = atomic_write_text(ds_dir.parent / "detection_tables.md", rep.markdown + "\n")
    # The stage fails when detection is broken, not when it misses a paper-beating target (those are reported).
    ok = tot["F"] >= 80.0 and have_pose["air"]
    return StageResult(
        "mono detection",
        ok,
        0.0,
        tuple(rows),
        images=((_rel(ctx, overlay_png), "mono detections (contour lines, mask): turbid lake and air at 1.5 m"),),
        files=((_rel(ctx, tables), "Tables I-III of this run (markdown)"),),
        text=rep.markdown,
        message="" if ok else f"F-measure {tot['F']:.1f} % or no mono pose in air",
    )


def _detect_record(rec: FrameRecord) -> Detection:
    """The mono detector on one rendered frame with its intrinsics and radius (a batch item)."""
    return detect(rec.image, DetectOptions(K=rec.K, radius=rec.radius))


# ----------------------------------------------------------------------------------------- 4. stereo pose
def stage_stereo_pose(ctx: _Context) -> StageResult:
    """Fig. 7 analogue: RANSAC, PSO and DE on the simulator's in-air ``stereo-air`` pairs (pipes on sand and
    stones, the paper's Fig. 7 setting, rectified with the dataset's calibration files), scored on the true
    target mask so that the 3-D stage alone is compared, as in the paper; then the lab cell's own pair, with
    the ESTIMATED stereo calibration (stage 1) and the mono detector's ROI, through the full path."""

    o, cell = ctx.options, ctx.cell
    if ctx.stereo_calibration is None:
        raise RuntimeError("stereo calibration (stage 1) did not finish")
    ds_dir = ctx.out / "datasets" / "stereo-air"
    write_dataset(ds_dir, "stereo-air", frames=o.n(16, 4), seed=o.seed, progress=o.progress, batch=o.batch)
    out = ctx.out / "stereo_pose"
    rep = evaluate_stereo(ds_dir, out_dir=out, roi_source="truth", seed=o.seed, progress=o.progress)

    rect = rectify_stereo(ctx.stereo_calibration)
    cam = cell.stereo
    rng = np.random.default_rng([o.seed, 4])
    scene0 = cell.scene
    samples = []
    for i in range(o.n(8, 3)):
        cell.randomize_cylinder(rng)
        fr = cam.grab()
        tr = cam.truth
        c = cell.truth.cylinder.in_frame(np.linalg.inv(tr.T_base_stereo))
        samples.append(
            StereoSample(f"cell-{i:03d}", fr.left.image, fr.right.image, rect, ctx.stereo_calibration.left.K,
                         ctx.stereo_calibration.left.dist, tr.left.target_mask, tr.left.depth,
                         (CylinderAxis(c.axis_point, c.axis_dir, c.radius, "stereo"),))
        )  # fmt: skip
    cell.scene = scene0
    full = evaluate_stereo(samples, ("ransac",), roi_source="mono", seed=o.seed, progress=o.progress)
    rows = []
    for m in ("ransac", "pso", "de"):
        s = rep.summary.get(m, {})
        rows.append(
            (f"{m.upper()} success / ms per fit", f"{s.get('success_pct', math.nan):.0f} % / "
             f"{s.get('ms_median', math.nan):.1f} ms", "≥ 95 % RANSAC, ≥ 90 % PSO/DE", "similar, unsatisfactory")
        )  # fmt: skip
    s = rep.summary.get("ransac", {})
    rows.append(("RANSAC axis / point / radius error (median)", f"{s.get('angle_deg_median', math.nan):.2f}° / "
                 f"{s.get('offset_mm_median', math.nan):.1f} mm / {s.get('radius_mm_median', math.nan):.1f} mm",
                 "success: 5° / 20 mm / 5 mm", ""))  # fmt: skip
    sf = full.summary.get("ransac", {})
    rows.append(("lab cell pair, estimated calibration, mono ROI", f"{sf.get('success_pct', math.nan):.0f} % "
                 f"(radius median {sf.get('radius_mm_median', math.nan):.1f} mm)", "", ""))  # fmt: skip
    images = tuple((_rel(ctx, p), p.stem.replace("_", " ")) for p in rep.figures if str(p).endswith(".png"))
    ok = s.get("success_pct", 0.0) >= 75.0
    return StageResult("stereo pose", ok, 0.0, tuple(rows), images=images, text=rep.markdown + "\n\n" + full.markdown,
                       message="" if ok else "RANSAC: under 75 % success on the stereo-air targets")  # fmt: skip


# ------------------------------------------------------------------------------------------- 5. trials
def stage_trials(ctx: _Context) -> StageResult:
    """Table V analogue: approach-and-grasp trials with the ESTIMATED calibration of stages 1-2."""

    o = ctx.options
    if ctx.calibration is None:
        raise RuntimeError("hand-eye calibration and registration (stage 2) did not finish")
    n = o.n(15, 3)
    out = ctx.out / "trials"
    rep = run_trials(ctx.cell, n, ctx.calibration, seed=o.seed, out_dir=out, progress=o.progress)
    pm, ps = PAPER_TABLE_V
    rows = [
        ("Δθ at the stereo-guided viewpoint", f"{rep.first_mean_deg:.2f} ± {rep.first_std_deg:.2f}°", "",
         f"{pm:.2f} ± {ps:.2f}°"),
        ("Δθ after eye-in-hand refinement", f"{rep.mean_deg:.2f} ± {rep.std_deg:.2f}°", "≤ 1.0 ± 0.8°", "—"),
        ("grasp success", f"{rep.successes}/{rep.n}", f"{rep.n}/{rep.n}", "15/15"),
    ]  # fmt: skip
    captions = {
        "delta_theta_histogram": "Δθ histogram over the trials",
        "eye_in_hand_delta_theta": "an eye-in-hand frame with the measured Δθ",
        "joint_trajectories": "the arm's joint trajectories against their limits",
    }
    images = tuple((_rel(ctx, rep.files[k]), c) for k, c in captions.items() if k in rep.files)
    files = ((_rel(ctx, out / "trials.jsonl"), "recorded trials (JSON lines; replay with scripts/replay_trials.py)"),)
    ok = rep.successes == rep.n
    failed = [t.message for t in rep.trials if not t.success]
    return StageResult("approach-and-grasp trials", ok, 0.0, tuple(rows), images=images, files=files,
                       text=rep.table_markdown, message="; ".join(failed[:3]))  # fmt: skip


OUTPUT_FOLDERS = ("calibration", "datasets", "figures", "stereo_pose", "trials")

STAGES: tuple[tuple[str, Callable[[_Context], StageResult]], ...] = (
    ("camera calibration", stage_cameras),
    ("hand-eye and registration", stage_handeye),
    ("mono detection", stage_detection),
    ("stereo pose", stage_stereo_pose),
    ("approach-and-grasp trials", stage_trials),
)


def run_demo(options: DemoOptions | None = None) -> DemoResult:
    """Run every stage (a failed stage is reported and the others still run where they can), then write the
    report. Returns the stages' results; ``result.ok`` is False when any stage failed."""
    o = options or DemoOptions()
    out = Path(o.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # A new run replaces the previous run's outputs (only the folders the demo itself writes).
    for sub in OUTPUT_FOLDERS:
        shutil.rmtree(out / sub, ignore_errors=True)
    ctx = _Context(o, out)
    t0 = time.perf_counter()
    results: list[StageResult] = []
    for k, (name, fn) in enumerate(STAGES, 1):
        if o.progress:
            print(f"[{k}/{len(STAGES)}] {name} ...", file=sys.stderr, flush=True)
        ts = time.perf_counter()
        try:
            r = fn(ctx)
        except Exception as e:  # noqa: BLE001 - a failed stage is reported, not raised: the demo goes on
            tb = traceback.format_exc(limit=3)
            r = StageResult(name, False, 0.0, message=f"{type(e).__name__}: {e}", text=f"```\n{tb}\n```")
        results.append(StageResult(**{**r.__dict__, "seconds": time.perf_counter() - ts}))
    seconds = time.perf_counter() - t0
    md, page = _write_report(ctx, results, seconds)
    return DemoResult(tuple(results), out, md, page, seconds)


def _write_report(ctx: _Context, results: list[StageResult], seconds: float) -> tuple[Path, Path]:
    o = ctx.options
    r = Report("seagrasp demo: the lab scenario on the simulated cell")
    r.paragraph(
        f"Seed {o.seed}{', quick run' if o.quick else ''}; {seconds:.0f} s on this machine. Every estimate below is "
        "scored against the simulator's hidden ground truth; the paper's figures (Oleari et al., MARIS) are real "
        "lake and lab data, so they are context, not a target."
    )
    r.table(
        ["stage", "status", "seconds"],
        [[s.name, "ok" if s.ok else f"FAILED: {s.message}", f"{s.seconds:.1f}"] for s in results],
    )
    for s in results:
        r.heading(s.name)
        if s.rows:
            r.table(["quantity", "ours", "truth / target", "paper"], s.rows)
        if not s.ok:
            r.paragraph(f"Stage failed: {s.message}")
        if s.text:
            r.preformatted(s.text)
        for path, caption in s.images:
            r.image(path, caption)
        for path, description in s.files:
            r.file(path, description)
    return r.write(ctx.out)


def format_summary(result: DemoResult) -> str:
    """The one-screen summary printed at the end of the demo."""
    lines = [f"seagrasp demo — {result.seconds:.0f} s — report: {result.report_html}"]
    for s in result.stages:
        lines.append(
            f"\n{'ok  ' if s.ok else 'FAIL'} {s.name} ({s.seconds:.1f} s){': ' + s.message if s.message else ''}"
        )
        for q, ours, truth, paper in s.rows:
            extra = "".join(f"  [{lbl} {v}]" for lbl, v in (("target", truth), ("paper", paper)) if v)
            lines.append(f"     {q:<38} {ours}{extra}")
    lines.append("\nall stages succeeded" if result.ok else "\nSOME STAGES FAILED")
    return "\n".join(lines)
