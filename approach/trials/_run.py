"""Repeated approach-and-grasp trials on the simulated cell: run, score against the truth, record."""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial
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
from calib.sim_cell import STEREO_VIEWS
from detect.geometry import CylinderAxis
from detect.pipeline import DetectOptions
from detect.stereo_pipeline import StereoOptions
from robots.driver import JointLimits
from robots.frames import inv_T, pose_error
from robots.io import atomic_write_text
from robots.parallel import BatchOptions, batch_map
from robots.sim.arm import JointHistory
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
    n_stereo_views: int = STEREO_VIEWS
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


CellFactory = Callable[[int], LabCell]  # seed -> the simulated cell of that seed (deterministic)


def run_trials(
    cell: LabCell | CellFactory | None = None,
    n: int = 15,
    calibration: CellCalibration | None = None,
    seed: int = 0,
    out_dir: str | os.PathLike | None = None,
    options: TrialsOptions | None = None,
    *,
    progress: bool = False,
    batch: BatchOptions | None = None,
) -> TrialsReport:
    """Run ``n`` approach-and-grasp trials with randomized cylinder placements; record, score and plot them.

    Parameters
    ----------
    cell : a ``robots.sim.cell.LabCell``, a factory ``seed -> LabCell``, or None (``make_lab_cell`` with the
        options' water, pipe size and supersampling). Build your own with ``supersample=True`` and a pipe that
        fits the 85 mm gripper (``radius=0.03``) for the detectors' sake.
        With a factory (or None) every trial is an item of its own: it runs on a fresh cell of ``seed`` from
        the home joints (where the calibration left the arm), with its own generator
        ``np.random.default_rng([seed, 11, trial])``, so any number of workers gives the same trials. With a
        cell object the trials run one after the other on it, sharing one generator (``[seed, 11]``) and the
        cell's state, in this process only.
    calibration : estimated calibration; None calibrates the cell first (:func:`calibrate_cell`) and writes the
        files into ``out_dir/calibration``.
    seed : seeds the cell (when built here), the placements and the perception.
    out_dir : where recordings (``trials.jsonl``, ``trial_XX/*.png``) and plots go; None writes nothing.
    progress : a progress bar over the trials.
    batch : where the trials run (:func:`robots.parallel.batch_map`; default: in this process); needs a cell
        factory (or None) for more than one worker, and the factory must pickle (``functools.partial`` of a
        module-level function). Trials are recorded here, in trial order, as they come back.

    Returns
    -------
    TrialsReport with Δθ (measured at the final and at the first view), success count, stage errors, files.

    Raises
    ------
    ValueError
        ``batch`` with more than one worker (or Ray) and a cell object instead of a factory.
    """
    opt = options or TrialsOptions()
    bopt = replace(batch or BatchOptions(workers=1), progress=None if progress else False, desc="trials")
    t_start = time.perf_counter()
    factory: CellFactory | None = None
    if cell is None:
        factory = partial(
            make_lab_cell, water=opt.water, radius=opt.radius_m, length=opt.length_m, supersample=opt.supersample
        )
    elif callable(cell) and not hasattr(cell, "arm"):
        factory = cell
    if factory is None and bopt.backend != "inline":
        raise ValueError(
            "run_trials on workers needs a cell factory (seed -> LabCell, e.g. functools.partial(make_lab_cell, "
            "...)) or cell=None, not a cell object: every worker builds its own cell"
        )
    lab: LabCell = factory(seed) if factory is not None else cell  # type: ignore[assignment]
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    cal_report = None
    if calibration is None:
        calibration, cal_report = calibrate_cell(
            lab,
            np.random.default_rng([seed, 7]),
            n_handeye_views=opt.n_handeye_views,
            n_stereo_views=opt.n_stereo_views,
            out_dir=None if out is None else out / "calibration",
        )
    arm = lab.arm
    q_home = arm.joint_positions()
    jsonl = None
    if out is not None and opt.record:
        for old in out.glob("trial_[0-9][0-9]"):  # a new run: no stale images from an earlier one
            shutil.rmtree(old)
        jsonl = out / TRIALS_JSONL
        jsonl.write_text("")
    truth = lab.truth
    he_mm, he_rad = pose_error(calibration.T_flange_cam, truth.T_flange_cam)
    rg_mm, rg_rad = pose_error(calibration.T_base_stereo, truth.T_base_stereo)

    if factory is None:  # one cell, its state carried from trial to trial
        rng = np.random.default_rng([seed, 11])
        make_seq = sim_sequence_factory(lab, calibration, opt, rng)
        runs = (_trial(lab, make_seq, calibration, rng, q_home, i) for i in range(n))
        runs = tqdm(runs, total=n, desc="trials", unit="trial", disable=None) if progress else runs
    else:
        spec = _TrialSpec(factory, seed, calibration, opt, q_home)
        runs = batch_map(partial(_trial_item, spec), range(n), bopt, label=lambda _k, i: f"trial {i}")

    trials: list[TrialRecord] = []
    results: list[GraspResult] = []
    segments: list[JointHistory] = [arm.history]
    t_trials = time.perf_counter()
    for run in runs:
        trials.append(run.record)
        results.append(run.result)
        if factory is not None:
            segments.append(run.history)
        if jsonl is not None:
            _record_trial(out, run.record.index, run.result, run.record, run.cylinder, calibration,
                          truth.T_flange_cam, run.radius_m)  # fmt: skip
    history = arm.history if factory is None else _concatenate(segments, arm.dt)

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
        _history_within_limits(history, arm.limits),
        time.perf_counter() - t_trials,
    )
    if out is not None:
        files.update(write_plots(out, report, results, history, arm.limits))
        if jsonl is not None:
            files["trials_jsonl"] = str(jsonl)
    table = table_v_markdown(report)
    report = replace(report, files=files, table_markdown=table, seconds=time.perf_counter() - t_start)
    if out is not None:
        files["table_v"] = str(atomic_write_text(out / "table_v.md", table + "\n"))
    return report


@dataclass(frozen=True)
class _TrialSpec:
    """What a worker needs to run any trial of a run: the cell factory and seed, the estimated calibration, the
    options and the home joints (rad) every trial starts from."""

    factory: CellFactory
    seed: int
    calibration: CellCalibration
    options: TrialsOptions
    q_home: NDArray[np.float64]


@dataclass(frozen=True)
class _TrialRun:
    """One trial as it comes back from a worker: its record and result, the placed cylinder (base frame), the
    pipe radius the sequence assumed (m) and the arm's joint history of the trial (on the trial's own cell)."""

    record: TrialRecord
    result: GraspResult
    cylinder: Cylinder
    radius_m: float
    history: JointHistory | None


def _trial_item(spec: _TrialSpec, i: int) -> _TrialRun:
    """Trial ``i`` on a fresh cell of the spec's seed with the trial's own generator (a batch item)."""
    cell = spec.factory(spec.seed)
    rng = np.random.default_rng([spec.seed, 11, i])
    make_seq = sim_sequence_factory(cell, spec.calibration, spec.options, rng)
    run = _trial(cell, make_seq, spec.calibration, rng, spec.q_home, i)
    return replace(run, history=cell.arm.history)


def _trial(
    cell: LabCell,
    make_seq: Callable[[], GraspSequence],
    calibration: CellCalibration,
    rng: np.random.Generator,
    q_home: NDArray[np.float64],
    i: int,
) -> _TrialRun:
    """Place the cylinder (from ``rng``), run trial ``i`` from ``q_home``, score it against the truth, re-home."""
    arm = cell.arm
    truth = cell.truth
    cyl = cell.randomize_cylinder(rng)
    if np.max(np.abs(arm.joint_positions() - q_home)) > 1e-9:
        arm.move_joints(q_home)
    arm.gripper.set_object_width(None)
    arm.gripper.open()
    t_sim0, t0 = arm.time, time.perf_counter()
    seq = make_seq()
    res = seq.run()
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
    if not res.success and arm.safety_status().value != "normal":
        arm.rearm() if arm.safety_status().value != "disconnected" else arm.connect()
    # lift done (or failed): open the gripper, let the pipe go, go home for the next placement
    try:
        arm.gripper.open()
        arm.gripper.set_object_width(None)
        arm.move_joints(q_home)
    except Exception:  # noqa: BLE001 - a failed trial may have left the arm somewhere odd; next trial re-homes
        pass
    return _TrialRun(rec, res, cyl, seq.opt.radius_m, None)


def _concatenate(segments: list[JointHistory], dt: float) -> JointHistory:
    """One joint history of consecutive segments (each on its own clock), each shifted to start one control
    cycle ``dt`` (s) after the previous one ends: the calibration, then the trials in order."""
    ts, t_end = [], -dt
    for h in segments:
        if h.t.size:
            ts.append(h.t - h.t[0] + t_end + dt)
            t_end = float(ts[-1][-1])
    kept = [h for h in segments if h.t.size]
    if not kept:
        return segments[0]
    return JointHistory(np.concatenate(ts), np.concatenate([h.q for h in kept]), np.concatenate([h.qd for h in kept]))


def _history_within_limits(h: JointHistory, lim: JointLimits) -> bool:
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
