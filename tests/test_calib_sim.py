"""The bench calibrations on the simulated lab cell, checked against the simulator's hidden truth, and the
scripts' record / crash / resume / solve-only cycle."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib.bench import (
    record_handeye_sim,
    run_handeye_sim,
    run_registration_sim,
    run_stereo_calibration_sim,
    solve_handeye_session,
)
from calib.io import load_pose_yaml
from calib.session import Session
from robots.frames import pose_error

make_lab_cell = pytest.importorskip("robots.sim.cell").make_lab_cell


def test_handeye_on_the_cell_meets_the_target(tmp_path):
    cell = make_lab_cell(seed=1)
    run = run_handeye_sim(cell, 12, rng=np.random.default_rng(5), out_dir=tmp_path)
    assert run.capture.recorded == 12
    assert run.error_mm < 0.5 and run.error_deg < 0.05  # the target (rendered corners, 0.1 mm robot)
    doc = load_pose_yaml(run.files["yaml"])
    assert doc["parent_frame"] == "tool0" and doc["child_frame"] == "camera" and doc["method"] == "refined"
    assert pose_error(doc.T, cell.truth.T_flange_cam)[0] < 0.5e-3
    assert run.files["plot"].stat().st_size > 1000
    # offline re-solve of the recorded session gives the same answer
    again = solve_handeye_session(Session.open(run.session_dir, "handeye"))
    assert pose_error(again.T_tool_cam, run.result.T_tool_cam)[0] < 1e-9


def test_crash_and_resume_gives_the_same_samples(tmp_path):
    """Record 4 samples, tear the log as a crash would, resume to 6: same plan entries as one run of 6."""
    cell = make_lab_cell(seed=2)
    s = Session.create(tmp_path / "a", "handeye", {"plan_seed": 9})
    record_handeye_sim(cell, s, 4, plan_seed=9)
    with open(tmp_path / "a" / "samples.jsonl", "a") as f:
        f.write('{"index": 99, "broken')
    cell2 = make_lab_cell(seed=2)
    resumed = Session.open(tmp_path / "a")
    record_handeye_sim(cell2, resumed, 6, plan_seed=9)
    ref = Session.create(tmp_path / "b", "handeye")
    record_handeye_sim(make_lab_cell(seed=2), ref, 6, plan_seed=9)
    got = [x["plan_index"] for x in Session.open(tmp_path / "a").samples if x["detected"]]
    want = [x["plan_index"] for x in ref.samples if x["detected"]]
    assert got == want and len(got) == 6


def test_stereo_calibration_and_registration_on_the_cell():
    cell = make_lab_cell(seed=0)
    sr = run_stereo_calibration_sim(cell, 8, np.random.default_rng(2))
    assert sr.stereo.rms < 0.3  # px: rendered corners
    assert sr.baseline_error_mm < 0.5 and sr.rotation_error_deg < 0.1
    assert sr.axzb_error_mm < 3.0 and sr.axzb_error_deg < 0.2  # AX = ZB from the same 8 views
    rr = run_registration_sim(cell, cell.truth.T_flange_cam, sr.stereo, 4, np.random.default_rng(3))
    # the floor board is ~1.3 m from the rig and seen obliquely: a few mm, a tenth of a degree
    assert rr.error_mm < 5.0 and rr.error_deg < 0.2
    assert np.all(rr.result.std_mm < 1.0)


def test_calibrate_handeye_script_cycle(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "calibrate_handeye", Path(__file__).resolve().parents[1] / "scripts" / "calibrate_handeye.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--out", str(tmp_path), "--poses", "8", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "motion quality" in out and "error vs simulator truth" in out
    meta = json.loads((tmp_path / "session" / "session.json").read_text())
    assert meta["cell_seed"] == 3
    assert mod.main(["--resume", str(tmp_path), "--poses", "10"]) == 0
    assert sum(1 for x in Session.open(tmp_path / "session").samples if x["detected"]) == 10
    assert mod.main(["--solve-only", str(tmp_path), "--method", "park", "--out", str(tmp_path / "park")]) == 0
    assert load_pose_yaml(tmp_path / "park" / "handeye.yaml")["method"] == "park"
