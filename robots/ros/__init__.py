"""ROS 2 interchange without ROS: message conversion (tf, CameraInfo, Image, JointState), rosbag2/MCAP bags, a
small tf buffer, and (from :mod:`robots.ros_names`) the naming rules of ROS tools. Needs the optional ``rosbags``
package (``pip install seagrasp[ros]``).

Conventions as everywhere (README, "Conventions"): a ``TransformStamped`` from ``a`` to ``b`` is our ``T_a_b``;
quaternions x y z w; stamps are integer nanoseconds.
"""

from robots.ros._bag import BagMessage, BagWriter, bag_topics, is_bag, read_bag
from robots.ros._messages import (
    T_from_transform,
    camera_info_msg,
    image_from_msg,
    image_msg,
    intrinsics_from_camera_info,
    joint_positions,
    joint_state_msg,
    stamp_ns,
    string_msg,
    tf_message,
    time_msg,
    transform_msg,
    typestore,
)
from robots.ros._tf import TfBuffer
from robots.ros_names import UR_JOINT_NAMES, RosNames, check_camera_name, check_frame_id, optical_frame

__all__ = [
    "UR_JOINT_NAMES",
    "BagMessage",
    "BagWriter",
    "RosNames",
    "T_from_transform",
    "TfBuffer",
    "bag_topics",
    "camera_info_msg",
    "check_camera_name",
    "check_frame_id",
    "image_from_msg",
    "image_msg",
    "intrinsics_from_camera_info",
    "is_bag",
    "joint_positions",
    "joint_state_msg",
    "optical_frame",
    "read_bag",
    "stamp_ns",
    "string_msg",
    "tf_message",
    "time_msg",
    "transform_msg",
    "typestore",
]
