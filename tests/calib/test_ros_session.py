"""calib.ros_session: a simulated hand-eye session out to a rosbag2/MCAP bag and back solves to the same result;
a bag recorded the ROS way (a camera streaming while the arm moves and stands, joint states at 125 Hz, no tf to
the flange) becomes one sample per standing pose with the recorded flange poses."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="the ros extra (pip install seagrasp[ros]) is not installed")

from calib.board import board_from_dict  # noqa: E402
from calib.ros_session import BagImportOptions, export_session_bag, import_handeye_bag  # noqa: E402
from calib.session import Session, handeye_inputs_from_session, solve_handeye_session  # noqa: E402
from calib.sim_cell import new_handeye_session, record_handeye_sim  # noqa: E402
from robots.io import intrinsics_from_dict  # noqa: E402
from robots.ros import (  # noqa: E402
    BagWriter,
    RosNames,
    bag_topics,
    camera_info_msg,
    image_msg,
    joint_state_msg,
    string_msg,
)
from robots.sim.cell import make_lab_cell  # noqa: E402


@pytest.fixture(scope="module")
def sim_session(tmp_path_factory):
    cell = make_lab_cell(seed=0, water="air")
    s = new_handeye_session(tmp_path_factory.mktemp("he") / "session", cell, {"robot": "sim", "cell_seed": 0})
    record_handeye_sim(cell, s, 8, 1)
    return cell, s


def test_session_bag_session_solves_the_same(sim_session, tmp_path):
    cell, s = sim_session
    n = export_session_bag(s, tmp_path / "bag", T_flange_cam=cell.truth.T_flange_cam)
    topics = bag_topics(tmp_path / "bag")
    assert topics["/wrist/image_raw"][1] == len(s) == topics["/tf"][1] == topics["/joint_states"][1]
    assert topics["/tf_static"] == ("tf2_msgs/msg/TFMessage", 1) and n == sum(c for _, c in topics.values())
    back, stats = import_handeye_bag(tmp_path / "bag", tmp_path / "back")
    assert (stats.samples, stats.moving, stats.repeated, stats.pose_source) == (len(s), 0, 0, "tf")
    a, b = handeye_inputs_from_session(s), handeye_inputs_from_session(Session.open(tmp_path / "back"))
    # the same pictures (lossless) -> the same corners and board poses; the flange poses are the recorded matrices
    # (the sample records on /seagrasp/detections), which agree with tf's quaternions to an ulp
    assert a["sample_index"] == b["sample_index"]
    for x, y in zip(a["corners"], b["corners"], strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a["T_cam_board"], b["T_cam_board"])
    np.testing.assert_array_equal(a["T_base_flange"], b["T_base_flange"])
    np.testing.assert_array_equal(b["intrinsics"].K, a["intrinsics"].K)  # through camera_info: bit for bit
    np.testing.assert_array_equal(b["intrinsics"].dist, a["intrinsics"].dist)
    for method in ("tsai", "park", "refined", "auto"):
        np.testing.assert_allclose(solve_handeye_session(back, method).T_flange_cam,
                                   solve_handeye_session(s, method).T_flange_cam, atol=1e-9)  # fmt: skip


def test_session_bag_without_sample_records_takes_the_flange_from_tf(sim_session, tmp_path):
    """A bag of another tool has no sample records: the flange poses come from tf, within an ulp of the matrices,
    and the closed forms solve to the same result to 1e-9."""
    cell, s = sim_session
    names = RosNames(detections="/other/detections")
    export_session_bag(s, tmp_path / "bag", T_flange_cam=cell.truth.T_flange_cam, names=names)
    back, stats = import_handeye_bag(tmp_path / "bag", tmp_path / "back")
    a, b = handeye_inputs_from_session(s), handeye_inputs_from_session(back)
    assert stats.samples == len(s)
    np.testing.assert_allclose(a["T_base_flange"], b["T_base_flange"], atol=1e-15)
    assert any(not np.array_equal(x, y) for x, y in zip(a["T_base_flange"], b["T_base_flange"], strict=True))
    for method in ("tsai", "park"):
        np.testing.assert_allclose(solve_handeye_session(back, method).T_flange_cam,
                                   solve_handeye_session(s, method).T_flange_cam, atol=1e-9)  # fmt: skip


def test_ros_style_recording_one_sample_per_standing_pose(sim_session, tmp_path):
    """Joint states at 125 Hz with velocities (as ur_robot_driver publishes them), a camera at 10 Hz streaming
    while the arm moves between the poses and stands at each for 0.5 s; no /tf: flange poses by FK of the joints."""
    cell, s = sim_session
    names = RosNames(wrist="eye")
    intr = intrinsics_from_dict(s.meta["intrinsics"])
    rows = [x for x in s.samples if x.get("detected")]
    t, ns = 1_000_000_000, 1_000_000_000
    with BagWriter(tmp_path / "bag") as w:
        q_prev = np.asarray(rows[0]["q"])
        for r in rows:
            q = np.asarray(r["q"])
            img = s.image(r, "camera")
            for k in range(125):  # 1 s moving from q_prev to q, a picture every 0.1 s (blurred in life: skipped)
                a = k / 125
                qd = (q - q_prev) / 1.0
                stamp = t + k * 8_000_000
                js = joint_state_msg(names.joint_names, q_prev + a * (q - q_prev), stamp, qd)
                w.write("/joint_states", js, stamp)
                if k % 12 == 6 and np.any(qd):
                    w.write("/eye/image_raw", image_msg(img, names.wrist_frame, stamp), stamp)
            t += ns
            for k in range(63):  # 0.5 s standing, 6 pictures of the same pose
                stamp = t + k * 8_000_000
                w.write("/joint_states", joint_state_msg(names.joint_names, q, stamp, np.zeros(6)), stamp)
                if k % 12 == 0:
                    w.write("/eye/image_raw", image_msg(img, names.wrist_frame, stamp), stamp)
                    w.write("/eye/camera_info", camera_info_msg(intr, names.wrist_frame, stamp), stamp)
            t += ns // 2
            q_prev = q
        w.write("/unrelated", string_msg("x"), t)
    board = board_from_dict(s.meta["board"])
    with pytest.raises(ValueError, match="no flange pose"):
        import_handeye_bag(tmp_path / "bag", tmp_path / "none", board, names)
    back, st = import_handeye_bag(tmp_path / "bag", tmp_path / "back", board, names, model=cell.arm.model,
                                  options=BagImportOptions())  # fmt: skip
    assert st.pose_source == "joint_states" and st.samples == len(rows) == st.detected
    assert st.moving == 10 * (len(rows) - 1) and st.repeated == 5 * len(rows)
    for x, y in zip(rows, back.samples, strict=True):
        np.testing.assert_allclose(y["T_base_flange"], x["T_base_flange"], atol=1e-12)  # FK of the same joints
        np.testing.assert_allclose(y["T_cam_board"], x["T_cam_board"], atol=1e-12)
    np.testing.assert_allclose(solve_handeye_session(back, "tsai").T_flange_cam,
                               solve_handeye_session(s, "tsai").T_flange_cam, atol=1e-9)  # fmt: skip
