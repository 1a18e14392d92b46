"""approach.ros_trials: a recorded run out to a bag and back is the same recording (records byte for byte, pictures
pixel for pixel), replays to the same Δθ, and replay_trials --replay takes the bag itself."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="the ros extra (pip install seagrasp[ros]) is not installed")

import cv2  # noqa: E402

from approach.recording import TRIALS_JSONL  # noqa: E402
from approach.ros_trials import export_trials_bag, import_trials_bag  # noqa: E402
from approach.trials import LAB_AIR, TrialsOptions, replay_trials, run_trials  # noqa: E402
from approach.trials._truth import truth_calibration  # noqa: E402
from robots.ros import BagWriter, bag_topics, read_bag, string_msg  # noqa: E402
from robots.sim.cell import make_lab_cell  # noqa: E402


def _replay_script():
    spec = importlib.util.spec_from_file_location(
        "replay_trials_script", Path(__file__).resolve().parents[2] / "scripts" / "replay_trials.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_trials_bag_round_trip_and_replay(tmp_path, capsys):
    cell = make_lab_cell(3, water=LAB_AIR, radius=0.03, supersample=False)
    cal = truth_calibration(cell)
    run_trials(cell, 1, cal, seed=5, out_dir=tmp_path / "run", options=TrialsOptions(perception="truth"))
    n = export_trials_bag(tmp_path / "run", tmp_path / "bag", T_flange_cam=cal.T_flange_cam,
                          T_base_stereo=cal.T_base_stereo, stereo=cal.stereo)  # fmt: skip
    row = json.loads((tmp_path / "run" / "trials.jsonl").read_text())
    topics = bag_topics(tmp_path / "bag")
    assert n == sum(c for _, c in topics.values())
    assert topics["/wrist/image_raw"][1] == len(row["views"]) == topics["/seagrasp/detections"][1]
    assert topics["/joint_states"][1] == sum(len(tr["t"]) for tr in row["trajectories"])
    assert topics["/stereo/left/camera_info"][1] == 1 and topics["/tf_static"][1] == 1
    # each wrist view stamped where the arm reached its joints: the joint state just before it holds the view's q
    states = [(m.stamp, m.msg) for m in read_bag(tmp_path / "bag", ["/joint_states"])]
    for m, v in zip(read_bag(tmp_path / "bag", ["/wrist/image_raw"]), row["views"], strict=True):
        before = [s for t, s in states if t <= m.stamp][-1]
        np.testing.assert_allclose(before.position, v["q"], atol=1e-9)
    import_trials_bag(tmp_path / "bag", tmp_path / "back")
    assert (tmp_path / "back" / "trials.jsonl").read_bytes() == (tmp_path / "run" / "trials.jsonl").read_bytes()
    for rel in [*row["files"].values(), *(v["image"] for v in row["views"])]:
        a = cv2.imread(str(tmp_path / "run" / rel), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(cv2.imread(str(tmp_path / "back" / rel), cv2.IMREAD_UNCHANGED), a)
    rep = replay_trials(tmp_path / "run")
    assert replay_trials(tmp_path / "back").delta_theta_deg == rep.delta_theta_deg
    # the script replays the bag itself, to the same Δθ
    assert _replay_script().main(["--replay", str(tmp_path / "bag")]) == 0
    assert f"| 0 | {rep.recorded_deg[0]:.3f} | {rep.delta_theta_deg[0]:.3f} |" in capsys.readouterr().out
    with pytest.raises(ValueError, match="not empty"):
        import_trials_bag(tmp_path / "bag", tmp_path / "back")


def test_replay_script_refuses_a_bag_without_runs(tmp_path, capsys):
    """A bag without trial records (a calibration session's): one line on stderr, exit code 2."""
    with BagWriter(tmp_path / "bag") as w:
        w.write("/seagrasp/records", string_msg('{"kind": "handeye"}'), 0)
    assert _replay_script().main(["--replay", str(tmp_path / "bag")]) == 2
    assert "no trial records" in capsys.readouterr().err
    assert not (tmp_path / TRIALS_JSONL).exists()
