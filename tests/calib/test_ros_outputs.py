"""Files other tools read: every YAML we write parses with cv2.FileStorage and with our read_filestorage (the same
content as PyYAML reads), the easy_handeye2 .calib file fills its HandeyeCalibration message field for field, and
the launch file passes tf2_ros' documented static_transform_publisher flags that give back the pose."""

from __future__ import annotations

import ast
import sys
import types

import cv2
import numpy as np
import pytest
import yaml

from approach.calibration import save_stereo_extrinsics
from calib.camera import StereoCalibration, read_camera_info, save_camera_info, save_stereo_camera_info
from calib.handeye import calibrate_eye_to_hand, calibrate_hand_eye
from calib.outputs import (
    write_eye_to_hand_outputs,
    write_handeye_outputs,
    write_registration_outputs,
    write_ros_exports,
)
from calib.registration import register_stereo
from calib.synthetic import synthetic_eye_in_hand
from robots.frames import T_from_translation_quat_xyzw, T_from_translation_rotvec, inv_T, pose_error
from robots.io import read_filestorage
from robots.ros_names import check_camera_name

# tf2_ros static_transform_publisher's named flags (ROS 2 Humble and later, its --help and documentation).
TF2_FLAGS = {"--x", "--y", "--z", "--qx", "--qy", "--qz", "--qw", "--roll", "--pitch", "--yaw", "--frame-id",
             "--child-frame-id"}  # fmt: skip


def _same(fs_value, py_value) -> bool:
    """FileStorage's reading equals PyYAML's: matrices as arrays (camera_info {rows, cols, data}), True as 1."""
    if isinstance(fs_value, np.ndarray):
        data = py_value["data"] if isinstance(py_value, dict) else py_value
        return np.array_equal(fs_value.ravel(), np.asarray(data, dtype=np.float64).ravel())
    if isinstance(py_value, dict):
        return isinstance(fs_value, dict) and fs_value.keys() == py_value.keys() and all(
            _same(fs_value[k], py_value[k]) for k in py_value
        )
    if isinstance(py_value, list):
        return len(fs_value) == len(py_value) and all(_same(a, b) for a, b in zip(fs_value, py_value, strict=True))
    if isinstance(py_value, float) and np.isnan(py_value):
        return np.isnan(fs_value)
    return fs_value == py_value


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """Every kind of YAML the calibration writes, from solvers run on synthetic data."""
    d = tmp_path_factory.mktemp("files")
    data = synthetic_eye_in_hand(12, np.random.default_rng(0))
    he = calibrate_hand_eye(data.T_base_flange, data.T_cam_board, "tsai")
    files = {"handeye": write_handeye_outputs(he, d, extra={"session": "x", "robot": "sim"})["yaml"]}
    # eye-to-hand: the same equations with the flange poses inverted (inv(F) T_base_board = T_flange_cam C)
    e2h = calibrate_eye_to_hand(np.array([inv_T(F) for F in data.T_base_flange]), data.T_cam_board, "tsai")
    files["eye_to_hand"] = write_eye_to_hand_outputs(e2h, d, child="fixed_camera_optical_frame")["yaml"]
    T_base_stereo = T_from_translation_rotvec([1.2, 0.1, 0.8], [2.0, 0.3, -0.4])
    T_stereo_board = np.array([inv_T(T_base_stereo) @ F @ he.T_flange_cam @ C
                               for F, C in zip(data.T_base_flange, data.T_cam_board, strict=True)])  # fmt: skip
    reg = register_stereo(data.T_base_flange, he.T_flange_cam, data.T_cam_board, T_stereo_board)
    files["registration"] = write_registration_outputs(reg, d, extra={"session": "x"})["yaml"]
    files["camera"] = save_camera_info(d / "wrist.yaml", data.intrinsics, "wrist")
    pair = StereoCalibration(data.intrinsics, data.intrinsics, T_from_translation_rotvec([-0.1, 0, 0], [0, 0.01, 0]))
    files["stereo_left"], files["stereo_right"] = save_stereo_camera_info(d / "stereo", pair)
    files["stereo_extrinsics"] = save_stereo_extrinsics(d / "stereo" / "extrinsics.yaml", pair, rms_px=0.1)
    ros = write_ros_exports(d / "ros", T_flange_cam=he.T_flange_cam, T_base_stereo=reg.T_base_stereo)
    files["calib_eye_in_hand"], files["calib_eye_on_base"] = ros["eye_in_hand"], ros["eye_on_base"]
    return files, he, reg, ros


@pytest.mark.parametrize("kind", ["handeye", "eye_to_hand", "registration", "camera", "stereo_left", "stereo_right",
                                  "stereo_extrinsics", "calib_eye_in_hand", "calib_eye_on_base"])  # fmt: skip
def test_every_yaml_we_write_reads_in_filestorage(written, kind):
    path = written[0][kind]
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)  # raises on what it cannot parse
    assert fs.isOpened()
    fs.release()
    py = yaml.safe_load(path.read_text())
    ours = read_filestorage(path)
    assert ours.keys() == py.keys() and all(_same(ours[k], py[k]) for k in py), kind


def test_camera_names_are_valid_for_camera_info_manager(written, tmp_path):
    for kind in ("camera", "stereo_left", "stereo_right"):
        check_camera_name(yaml.safe_load(written[0][kind].read_text())["camera_name"])
    intr = read_camera_info(written[0]["camera"]).intrinsics
    with pytest.raises(ValueError, match="stereo_left"):  # the name camera_info_manager would refuse
        save_camera_info(tmp_path / "x.yaml", intr, "stereo/left")
    assert not (tmp_path / "x.yaml").exists()


def _easy_handeye2_message_types():
    """easy_handeye2_msgs' HandeyeCalibration (parameters + geometry_msgs/Transform), from its .msg fields."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    params = "\n".join(f"string {f}" for f in ("name", "calibration_type", "robot_base_frame", "robot_effector_frame",
                                               "tracking_base_frame", "tracking_marker_frame"))  # fmt: skip
    store.register(get_types_from_msg(params, "easy_handeye2_msgs/msg/HandeyeCalibrationParameters"))
    store.register(get_types_from_msg("easy_handeye2_msgs/HandeyeCalibrationParameters parameters\n"
                                      "geometry_msgs/Transform transform", "easy_handeye2_msgs/msg/HandeyeCalibration"))
    return store


def _fill(store, msgtype: str, value):
    """A message from a YAML mapping, strictly (as rosidl_runtime_py.set_message_fields: every key a field of the
    message; here also every field given)."""
    cls = store.types[msgtype]
    fields = dict(store.fielddefs[msgtype][1])
    assert set(value) == set(fields), f"{msgtype}: keys {sorted(value)} vs fields {sorted(fields)}"
    kwargs = {}
    for name, (kind, sub) in fields.items():
        kwargs[name] = _fill(store, sub, value[name]) if kind.name == "NAME" else value[name]
    return cls(**kwargs)


def test_easy_handeye2_calib_fills_its_message(written):
    pytest.importorskip("rosbags", reason="the ros extra (pip install seagrasp[ros]) is not installed")
    _, he, reg, ros = written
    store = _easy_handeye2_message_types()
    cases = (("eye_in_hand", he.T_flange_cam, "eye_in_hand", "wrist_optical_frame"),
             ("eye_on_base", reg.T_base_stereo, "eye_on_base", "stereo_left_optical_frame"))  # fmt: skip
    for key, T, kind, camera in cases:
        doc = yaml.full_load(ros[key].read_text())  # as easy_handeye2's load_calibration reads it
        msg = _fill(store, "easy_handeye2_msgs/msg/HandeyeCalibration", doc)
        p, tr = msg.parameters, msg.transform
        assert (p.calibration_type, p.tracking_base_frame, p.robot_base_frame) == (kind, camera, "base_link")
        assert p.robot_effector_frame == "tool0" and p.name == ros[key].stem
        back = T_from_translation_quat_xyzw([tr.translation.x, tr.translation.y, tr.translation.z],
                                            [tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w])  # fmt: skip
        np.testing.assert_allclose(back, T, atol=1e-12)


def test_static_tf_launch_file(written, monkeypatch):
    """ast: one tf2_ros static_transform_publisher Node per transform with documented flags only, each once;
    executed with stand-ins for launch / launch_ros: the arguments give back T_tool0_cam and T_base_stereo."""
    _, he, reg, ros = written
    source = ros["launch"].read_text()
    tree = ast.parse(source)
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    nodes = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "Node"]
    assert len(nodes) == 2
    for call in nodes:
        kw = {k.arg: ast.literal_eval(k.value) for k in call.keywords}
        assert (kw["package"], kw["executable"]) == ("tf2_ros", "static_transform_publisher")
        flags = kw["arguments"][0::2]
        assert set(flags) <= TF2_FLAGS and len(set(flags)) == len(flags) == 9
    made = []
    launch, launch_ros, actions = (types.ModuleType(n) for n in ("launch", "launch_ros", "launch_ros.actions"))
    launch.LaunchDescription = list
    actions.Node = lambda **kw: made.append(kw) or kw
    launch_ros.actions = actions
    for name, mod in (("launch", launch), ("launch_ros", launch_ros), ("launch_ros.actions", actions)):
        monkeypatch.setitem(sys.modules, name, mod)
    scope: dict = {}
    exec(compile(source, str(ros["launch"]), "exec"), scope)
    assert len(scope["generate_launch_description"]()) == 2
    got = {}
    for kw in made:
        a = dict(zip(kw["arguments"][0::2], kw["arguments"][1::2], strict=True))
        t = [float(a[f"--{c}"]) for c in "xyz"]
        q = [float(a[f"--q{c}"]) for c in "xyzw"]
        got[(a["--frame-id"], a["--child-frame-id"])] = T_from_translation_quat_xyzw(t, q)
    assert pose_error(got[("tool0", "wrist_optical_frame")], he.T_flange_cam)[0] < 1e-12
    assert pose_error(got[("base_link", "stereo_left_optical_frame")], reg.T_base_stereo)[0] < 1e-12
