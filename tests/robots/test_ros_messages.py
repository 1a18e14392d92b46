"""robots.ros: message round trips, the bag writer read back by rosbags and by the mcap reader, the tf buffer
against composed poses, and the ROS naming rules."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags", reason="the ros extra (pip install seagrasp[ros]) is not installed")

from robots.camera import CameraIntrinsics  # noqa: E402
from robots.frames import T_from_translation_rotvec, inv_T, pose_error  # noqa: E402
from robots.ros import (  # noqa: E402
    UR_JOINT_NAMES,
    BagWriter,
    RosNames,
    T_from_transform,
    TfBuffer,
    bag_topics,
    camera_info_msg,
    check_camera_name,
    image_from_msg,
    image_msg,
    intrinsics_from_camera_info,
    joint_positions,
    joint_state_msg,
    optical_frame,
    read_bag,
    string_msg,
    tf_message,
    transform_msg,
)


def _random_T(rng):
    return T_from_translation_rotvec(rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3))


def test_messages_round_trip():
    rng = np.random.default_rng(0)
    T = _random_T(rng)
    np.testing.assert_allclose(T_from_transform(transform_msg(T, "base_link", "tool0", 5)), T, atol=1e-15)
    K = np.array([[601.5, 0.0, 319.2], [0.0, 600.7, 241.1], [0.0, 0.0, 1.0]])
    intr = CameraIntrinsics(K, 640, 480, np.array([0.11, -0.23, 1e-3, -2e-3, 0.05]))
    back = intrinsics_from_camera_info(camera_info_msg(intr, "wrist_optical_frame", 7))
    np.testing.assert_array_equal(back.K, K)  # float64 fields: bit for bit
    np.testing.assert_array_equal(back.dist, intr.dist)
    assert (back.width, back.height) == (640, 480)
    img = rng.integers(0, 256, (30, 41, 3), dtype=np.uint8)
    np.testing.assert_array_equal(image_from_msg(image_msg(img, "f", 0)), img)
    np.testing.assert_array_equal(image_from_msg(image_msg(img[:, :, 0], "f", 0)), img[:, :, 0])
    # a driver's rgb8 picture arrives as BGR
    rgb = image_msg(img, "f", 0)
    rgb.encoding, rgb.data = "rgb8", img[:, :, ::-1].reshape(-1).copy()
    np.testing.assert_array_equal(image_from_msg(rgb), img)
    # a compressed picture (image_transport's png format) decodes losslessly
    from robots.ros import typestore

    ok, png = cv2.imencode(".png", img)
    compressed = typestore().types["sensor_msgs/msg/CompressedImage"](
        header=image_msg(img, "f", 0).header, format="bgr8; png compressed bgr8", data=png.ravel()
    )
    np.testing.assert_array_equal(image_from_msg(compressed), img)
    # joint order by name, whatever order (and tf_prefix) the driver uses
    q = rng.uniform(-3, 3, 6)
    shuffled = joint_state_msg([f"ur_{n}" for n in UR_JOINT_NAMES[::-1]], q[::-1], 0)
    np.testing.assert_array_equal(joint_positions(shuffled, UR_JOINT_NAMES), q)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="uncalibrated"):
        m = camera_info_msg(CameraIntrinsics(np.eye(3), 10, 10, np.zeros(5)), "f", 0)
        m.k[:] = 0
        intrinsics_from_camera_info(m)
    with pytest.raises(ValueError, match="no joint 'shoulder_pan_joint'"):
        joint_positions(joint_state_msg(["a"], [0.0], 0), UR_JOINT_NAMES)
    with pytest.raises(ValueError, match="stereo_left"):
        check_camera_name("stereo/left")
    assert optical_frame("wrist") == "wrist_optical_frame" == optical_frame("wrist_optical_frame")
    with pytest.raises(ValueError, match="absolute"):
        RosNames(joint_states="joint_states")


def test_bag_read_back_by_rosbags_and_mcap(tmp_path):
    """A bag we write: rosbag2 metadata plus one MCAP file that the mcap reader reads on its own, with the ROS 2
    schemas and every message."""
    from mcap.reader import make_reader

    rng = np.random.default_rng(1)
    T = _random_T(rng)
    img = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    with BagWriter(tmp_path / "b") as w:
        w.write("/tf_static", tf_message([transform_msg(T, "tool0", "wrist_optical_frame", 0)]), 0)
        for k in range(3):
            w.write("/wrist/image_raw", image_msg(img, "wrist_optical_frame", 10 + k), 10 + k)
        w.write("/seagrasp/records", string_msg('{"a": 1}'), 20)
    assert bag_topics(tmp_path / "b")["/wrist/image_raw"] == ("sensor_msgs/msg/Image", 3)
    msgs = list(read_bag(tmp_path / "b"))
    assert [m.stamp for m in msgs] == [0, 10, 11, 12, 20]
    np.testing.assert_array_equal(image_from_msg(msgs[2].msg), img)
    (mcap_file,) = (tmp_path / "b").glob("*.mcap")
    with open(mcap_file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        seen = [(ch.topic, msg.log_time) for _, ch, msg in reader.iter_messages()]
    assert {"tf2_msgs/msg/TFMessage", "sensor_msgs/msg/Image", "std_msgs/msg/String"} <= schemas
    assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
    assert seen == [("/tf_static", 0), *[("/wrist/image_raw", 10 + k) for k in range(3)], ("/seagrasp/records", 20)]
    with pytest.raises(ValueError, match="exists"):
        BagWriter(tmp_path / "b")


def test_tf_buffer_chains_static_and_dynamic_edges():
    """T_base_tool0 through a robot_state_publisher-like chain: static base_link -> base, dynamic base -> link1 ->
    tool0; the nearest sample within the tolerance, refused beyond it."""
    rng = np.random.default_rng(2)
    T_bl_b, T_l_t = _random_T(rng), _random_T(rng)
    T_b_l = [_random_T(rng) for _ in range(3)]
    tf = TfBuffer()
    tf.add(tf_message([transform_msg(T_bl_b, "base_link", "base", 0)]), static=True)
    for k, T in enumerate(T_b_l):
        t = k * 1_000_000_000
        tf.add(tf_message([transform_msg(T, "base", "link1", t), transform_msg(T_l_t, "link1", "tool0", t)]), False)
    got = tf.lookup("base_link", "tool0", 1_010_000_000)
    assert pose_error(got, T_bl_b @ T_b_l[1] @ T_l_t)[0] < 1e-12
    # the inverse direction and a lookup between two leaves
    assert pose_error(tf.lookup("tool0", "base_link", 2_000_000_000), inv_T(T_bl_b @ T_b_l[2] @ T_l_t))[0] < 1e-12
    with pytest.raises(ValueError, match="within 0.050 s"):
        tf.lookup("base_link", "tool0", 1_500_000_000)
    with pytest.raises(ValueError, match="not in the bag"):
        tf.lookup("base_link", "camera", 0)
