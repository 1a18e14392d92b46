"""Repeated approach-and-grasp trials on the simulated cell: run, score against the truth, record."""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from approach.alignment import true_delta_theta
from approach.calibration import CellCalibration
from approach.grasp import GraspOptions, GraspResult, GraspSequence
from approach.perception import detector_stereo_perception, detector_wrist_perception
from approach.recording import TRIALS_JSONL, record_run
from approach.trials._calibrate import calibrate_cell
from approach.trials._records import StageErrors, TrialRecord, TrialsReport, mean_std
from approach.trials._table import table_v_markdown, write_plots
from approach.trials._truth import (
    LAB_AIR,
    TruthNoise,
    sim_contact_model,
    truth_stereo_perception,
    truth_wrist_perception,
)
from detect.geometry import CylinderAxis
from detect.pipeline import DetectOptions
from detect.stereo_pipeline import StereoOptions
from robots.frames import inv_T, pose_error
from robots.io import atomic_write_text
from robots.sim.arm import SimArm
from robots.sim.cell import LabCell, make_lab_cell
from robots.sim.scene import Cylinder
from robots.sim.water import WaterModel

__all__ = ["TrialsOptions", "run_trials", "sim_sequence_factory"]


@dataclass(frozen=True)
class TrialsOptions:
    """Settings of :func:`run_trials`.

    perception: "detectors" (detect.pipeline mono detector and the stereo pipeline) or "truth" (stubs built
        from the simulator's truth plus :class:`TruthNoise`, for debugging the chain without the detectors).
    water: water model of the cell (default: :data:`LAB_AIR`). radius_m / length_m: the target pipe
        (its diameter must fit the 85 mm gripper). known_radius: give the mono stage the nominal radius.
    record: write images and JSON lines. n_handeye_views / n_stereo_views: views for calibrating the cell.
    detect_options / stereo_options: the detectors' settings (None: the perception's defaults).
    supersample: render the cell with 2x2 rays per pixel (when the cell is built here), as a real sensor
        integrates over each pixel; without it the pipe's millimetre texture aliases at 1.2 m, differently in
        the two stereo images, and the stereo fit loses placements.
    """

    perception: str = "detectors"
    water: WaterModel | str = LAB_AIR
    radius_m: float = 0.03
    length_m: float = 0.5
    known_radius: bool = True
    grasp: GraspOptions = GraspOptions()
    truth_noise: TruthNoise = TruthNoise()
    record: bool = True
    n_handeye_views: int = 15
    n_stereo_views: int = 12
    detect_options: DetectOptions | None = None
    stereo_options: StereoOptions | None = None
    supersample: bool = True

    def __post_init__(self) -> None:
        if self.perception not in ("detectors", "truth"):
            raise ValueError(f"perception must be 'detectors' or 'truth', got {self.perception!r}")


def _axis_errors(est: CylinderAxis | None, truth: CylinderAxis) -> tuple[float, float]:
    """Angle (deg) between the axes and distance (mm) of the estimate's point from the true axis line."""
    if est is None:
        return float("nan"), float("nan")
    return float(np.rad2deg(est.angle_to(truth))), 1e3 * truth.distance_to(est.point)


def sim_sequence_factory(
    cell: LabCell,
    calibration: CellCalibration,
    options: TrialsOptions | None = None,
    rng: np.random.Generator | None = None,
) -> Callable[[], GraspSequence]:
    """A factory of :class:`GraspSequence` runs on the simulated ``cell`` with the options' perception
    ("detectors" or "truth" stubs), the known radius when asked, and the simulator's contact model."""
    opt = options or TrialsOptions()
    g = rng if rng is not None else np.random.default_rng(0)
    gopt = opt.grasp
    if opt.known_radius:
        gopt = replace(gopt, radius_m=cell.cylinder.radius if cell.cylinder is not None else opt.radius_m)
    if opt.perception == "truth":
        stereo_fn = truth_stereo_perception(cell, g, opt.truth_noise)
        wrist_fn = truth_wrist_perception(cell, g, opt.truth_noise)
    else:
        if calibration.stereo is None:
            raise ValueError("the detectors' stereo perception needs calibration.stereo (the pair's calibration)")
        stereo_fn = detector_stereo_perception(
            calibration.stereo,
            options=opt.stereo_options,
            radius=gopt.radius_m if opt.known_radius else None,
            detect_options=opt.detect_options,
        )
        wrist_fn = detector_wrist_perception(opt.detect_options)
    contact = sim_contact_model(cell, gopt.T_flange_tcp)
    arm = cell.arm

    def make() -> GraspSequence:
        return GraspSequence(
            arm, arm.model, cell.eye_in_hand, cell.stereo, calibration, stereo_fn, wrist_fn, gopt, before_close=contact
        )

    return make


def run_trials(
    cell: LabCell | Callable[[int], LabCell] | None = None,
    n: int = 15,
    calibration: CellCalibration | None = None,
    seed: int = 0,
    out_dir: str | os.PathLike | None = None,
    options: TrialsOptions | None = None,
    *,
    progress: bool = False,
) -> TrialsReport:
    """Run ``n`` approach-and-grasp trials with randomized cylinder placements; record, score and plot them.

    Parameters
    ----------
    cell : a ``robots.sim.cell.LabCell``, a factory ``seed -> LabCell``, or None (``make_lab_cell`` with the
        options' water, pipe size and supersampling). Build your own with ``supersample=True`` and a pipe that
        fits the 85 mm gripper (``radius=0.03``) for the detectors' sake.
    calibration : estimated calibration; None calibrates the cell first (:func:`calibrate_cell`) and writes the
        files into ``out_dir/calibration``.
    seed : seeds the cell (when built here), the placements and the perception.
    out_dir : where recordings (``trials.jsonl``, ``trial_XX/*.png``) and plots go; None writes nothing.

    Returns
    -------
    TrialsReport with Δθ (measured at the final and at the first view), success count, stage errors, files.
    """
    opt = options or TrialsOptions()
    t_start = time.perf_counter()
    if cell is None:
        cell = make_lab_cell(
            seed, water=opt.water, radius=opt.radius_m, length=opt.length_m, supersample=opt.supersample
        )
    elif callable(cell) and not hasattr(cell, "arm"):
        cell = cell(seed)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    cal_report = None
    if calibration is None:
        calibration, cal_report = calibrate_cell(
            cell,
            np.random.default_rng([seed, 7]),
            n_handeye_views=opt.n_handeye_views,
            n_stereo_views=opt.n_stereo_views,
            out_dir=None if out is None else out / "calibration",
        )
    rng = np.random.default_rng([seed, 11])
    make_seq = sim_sequence_factory(cell, calibration, opt, rng)
    arm = cell.arm
    q_home = arm.joint_positions()
    jsonl = None
    if out is not None and opt.record:
        for old in out.glob("trial_[0-9][0-9]"):  # a new run: no stale images from an earlier one
            shutil.rmtree(old)
        jsonl = out / TRIALS_JSONL
        jsonl.write_text("")
    truth = cell.truth
    he_mm, he_rad = pose_error(calibration.T_flange_cam, truth.T_flange_cam)
    rg_mm, rg_rad = pose_error(calibration.T_base_stereo, truth.T_base_stereo)

    trials: list[TrialRecord] = []
    results: list[GraspResult] = []
    t_trials = time.perf_counter()
    it = range(n)
    if progress:
        it = tqdm(it, desc="trials", unit="trial", disable=None)
    for i in it:
        cyl = cell.randomize_cylinder(rng)
        if np.max(np.abs(arm.joint_positions() - q_home)) > 1e-9:
            arm.move_joints(q_home)
        arm.gripper.set_object_width(None)
        arm.gripper.open()
        t_sim0, t0 = arm.time, time.perf_counter()
        seq = make_seq()
        res = seq.run()
        results.append(res)
        true_dth = tuple(
            true_delta_theta(
                calibration.K_wrist,
                inv_T(arm.model.fk(v.q, "tool0") @ truth.T_flange_cam),
                cyl.axis_point,
                cyl.axis_dir,
            )
            for v in res.views
        )
        c_st = cell.truth.cylinder_in_stereo
        truth_stereo = CylinderAxis(c_st.axis_point, c_st.axis_dir, c_st.radius, "stereo")
        truth_base = CylinderAxis(cyl.axis_point, cyl.axis_dir, cyl.radius, "base")
        stereo_est = None if res.stereo_estimate is None else res.stereo_estimate.axis
        errs: dict[str, float] = {}
        errs["stereo_axis_deg"], errs["stereo_offset_mm"] = _axis_errors(stereo_est, truth_stereo)
        errs["stereo_radius_mm"] = 1e3 * (stereo_est.radius - cyl.radius) if stereo_est is not None else float("nan")
        errs["base_axis_deg"], errs["base_offset_mm"] = _axis_errors(res.cylinder_stereo, truth_base)
        errs["refined_axis_deg"], errs["refined_offset_mm"] = _axis_errors(res.cylinder_refined, truth_base)
        errs["wrist_views"] = float(len(res.views))
        rec = TrialRecord(
            i,
            res.success,
            res.message,
            res.delta_theta_deg,
            true_dth,
            errs,
            time.perf_counter() - t0,
            arm.time - t_sim0,
        )
        trials.append(rec)
        if jsonl is not None:
            _record_trial(out, i, res, rec, cyl, calibration, truth.T_flange_cam, seq.opt.radius_m)
        if not res.success and arm.safety_status().value != "normal":
            arm.rearm() if arm.safety_status().value != "disconnected" else arm.connect()
        # lift done (or failed): open the gripper, let the pipe go, go home for the next placement
        try:
            arm.gripper.open()
            arm.gripper.set_object_width(None)
            arm.move_joints(q_home)
        except Exception:  # noqa: BLE001 - a failed trial may have left the arm somewhere odd; next trial re-homes
            pass

    final = tuple(t.delta_theta_deg[-1] for t in trials if t.delta_theta_deg)
    first = tuple(t.delta_theta_deg[0] for t in trials if t.delta_theta_deg)
    mean, std = mean_std(final)
    fmean, fstd = mean_std(first)
    col = lambda k: [t.errors[k] for t in trials]  # noqa: E731
    stage = StageErrors(
        mean_std(col("stereo_axis_deg")),
        mean_std(col("stereo_offset_mm")),
        mean_std(col("stereo_radius_mm")),
        mean_std(col("base_axis_deg")),
        mean_std(col("base_offset_mm")),
        mean_std(col("refined_axis_deg")),
        mean_std(col("refined_offset_mm")),
        1e3 * he_mm,
        float(np.rad2deg(he_rad)),
        1e3 * rg_mm,
        float(np.rad2deg(rg_rad)),
        mean_std([t.true_delta_theta_deg[0] for t in trials if t.true_delta_theta_deg]),
        mean_std([t.true_delta_theta_deg[-1] for t in trials if t.true_delta_theta_deg]),
    )
    successes = sum(t.success for t in trials)
    files: dict[str, str] = dict(cal_report.files) if cal_report is not None else {}
    report = TrialsReport(
        tuple(trials),
        final,
        first,
        mean,
        std,
        fmean,
        fstd,
        successes,
        n,
        stage,
        cal_report,
        calibration.source,
        opt.perception,
        time.perf_counter() - t_start,
        files,
        "",
        _history_within_limits(arm),
        time.perf_counter() - t_trials,
    )
    if out is not None:
        files.update(write_plots(out, report, results, arm))
        if jsonl is not None:
            files["trials_jsonl"] = str(jsonl)
    table = table_v_markdown(report)
    report = replace(report, files=files, table_markdown=table, seconds=time.perf_counter() - t_start)
    if out is not None:
        files["table_v"] = str(atomic_write_text(out / "table_v.md", table + "\n"))
    return report


def _history_within_limits(arm: SimArm) -> bool:
    h, lim = arm.history, arm.limits
    return bool(
        np.all(h.q >= lim.lower) and np.all(h.q <= lim.upper) and np.all(np.abs(h.qd) <= lim.velocity * (1 + 1e-9))
    )


def _record_trial(
    out: Path,
    i: int,
    res: GraspResult,
    rec: TrialRecord,
    cyl: Cylinder,
    cal: CellCalibration,
    T_fc_true: NDArray[np.float64],
    radius_m: float,
) -> None:
    """Record the trial (:func:`approach.recording.record_run`) with the simulator's truth beside it."""
    truth = {
        "axis_point": cyl.axis_point.tolist(),
        "axis_dir": cyl.axis_dir.tolist(),
        "radius": cyl.radius,
        "length": cyl.length,
        "T_flange_cam": np.asarray(T_fc_true).tolist(),
    }
    extra = {
        "true_delta_theta_deg": list(rec.true_delta_theta_deg),
        "errors": rec.errors,
        "truth": truth,
        "seconds": rec.seconds,
        "sim_seconds": rec.sim_seconds,
    }
    view_extra = [{"true_delta_theta_deg": d} for d in rec.true_delta_theta_deg]
    record_run(out, i, res, cal.K_wrist, radius_m, extra=extra, view_extra=view_extra)
