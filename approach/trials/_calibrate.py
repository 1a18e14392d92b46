"""Calibrating the simulated cell as a lab would (never with its truth), for the trials."""

from __future__ import annotations

import os

import numpy as np

from approach.calibration import CellCalibration
from approach.trials._records import CalibrationReport
from calib.sim_cell import STEREO_VIEWS, calibrate_sim_cell
from robots.sim.cell import LabCell

__all__ = ["calibrate_cell"]


def calibrate_cell(
    cell: LabCell,
    rng: np.random.Generator | int | None = 0,
    *,
    n_handeye_views: int = 15,
    n_stereo_views: int = STEREO_VIEWS,
    out_dir: str | os.PathLike | None = None,
) -> tuple[CellCalibration, CalibrationReport]:
    """Calibrate the simulated cell as a lab would (never with its truth): :func:`calib.sim_cell.calibrate_sim_cell`
    (hand-eye session, eye-in-hand intrinsics, refined hand-eye, stereo pair, the paper's registration through
    the floor board), as the :class:`approach.calibration.CellCalibration` the grasp sequence takes and a
    :class:`CalibrationReport` of its errors against the truth. With ``out_dir`` the files listed there are
    written (``handeye.yaml``, ``registration.yaml``, ``wrist.yaml``, ``stereo/*.yaml``), readable
    with :func:`approach.calibration.load_calibration`.
    """
    r = calibrate_sim_cell(cell, rng, n_handeye_views=n_handeye_views, n_stereo_views=n_stereo_views, out_dir=out_dir)
    source = (
        f"estimated on the simulated cell ({len(r.refined.used)} hand-eye views, {r.stereo_run.n_views} stereo views)"
    )
    cal = CellCalibration(r.T_flange_cam, r.T_base_stereo, r.wrist.intrinsics, r.stereo, source=source)
    e = r.errors
    report = CalibrationReport(
        e.handeye_mm,
        e.handeye_deg,
        e.registration_mm,
        e.registration_deg,
        float(r.wrist.rms),
        float(r.stereo.rms),
        r.seconds,
        {k: str(v) for k, v in r.files.items()},
    )
    return cal, report
