"""Repeated approach-and-grasp trials on the simulated cell, recorded, replayable, measured against the truth.

The paper's Table V (Oleari et al., MARIS) reports Δθ, the angle between the cylinder axis and the image
y axis seen by the eye-in-hand camera at the stereo-guided viewpoint: 2.09° ± 1.71° over 15 real trials.
:func:`run_trials` repeats the whole chain (stereo detection -> registration -> viewpoint -> eye-in-hand
confirmation -> grasp) on randomized cylinder placements with ESTIMATED calibrations, records every trial
(images, poses, detections, one JSON line each, appended as taken), and reports Δθ next to the paper's row
with the error of every stage against the simulator's hidden truth. :func:`replay_trials` re-runs the
wrist perception offline on the recorded images with other settings. Given a cell factory, every trial is an
independent item (a fresh cell of the seed, its own generator), so both run on any number of workers or a Ray
cluster (:mod:`robots.parallel`) with the same records.

This module is the simulator's side of the experiment: it reads the hidden truth, but only to score the
results and to model contact between the fingers and the cylinder; :class:`approach.grasp.GraspSequence`
itself never sees it. Metres and radians inside; degrees and millimetres in reports.
"""

from approach.trials._calibrate import calibrate_cell
from approach.trials._records import CalibrationReport, StageErrors, TrialRecord, TrialsReport, mean_std
from approach.trials._replay import ReplayReport, replay_trials
from approach.trials._run import TrialsOptions, run_trials, sim_sequence_factory
from approach.trials._table import draw_delta_theta, table_v_markdown, write_plots
from approach.trials._truth import (
    LAB_AIR,
    TruthNoise,
    sim_contact_model,
    truth_calibration,
    truth_stereo_perception,
    truth_wrist_perception,
)

__all__ = [
    "LAB_AIR",
    "CalibrationReport",
    "ReplayReport",
    "StageErrors",
    "TrialRecord",
    "TrialsOptions",
    "TrialsReport",
    "TruthNoise",
    "calibrate_cell",
    "draw_delta_theta",
    "mean_std",
    "replay_trials",
    "run_trials",
    "sim_contact_model",
    "sim_sequence_factory",
    "table_v_markdown",
    "truth_calibration",
    "truth_stereo_perception",
    "truth_wrist_perception",
    "write_plots",
]
