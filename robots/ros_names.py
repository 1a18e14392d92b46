"""ROS names: the topics and frames a UR lab uses, and the rules ROS tools apply to camera and frame names.

Plain Python (no ``rosbags``), so the calibration outputs check their names without the ``ros`` extra;
:mod:`robots.ros` re-exports it.

Defaults follow REP 103 (x forward, y left, z up; camera optical frames x right, y down, z forward, named
``*_optical_frame``), REP 105 and the names ur_robot_driver publishes (``/joint_states`` with
``shoulder_pan_joint`` ... ``wrist_3_joint``, frames ``base_link`` and ``tool0``). ``camera_info_manager`` accepts
a camera name of letters, digits and ``_`` only.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = [
    "UR_JOINT_NAMES",
    "RosNames",
    "check_camera_name",
    "check_frame_id",
    "optical_frame",
]

UR_JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
"""ur_robot_driver's joint names, in the order of our (6,) joint vectors."""

_CAMERA_NAME = re.compile(r"^[A-Za-z0-9_]+$")
# tf2 frame ids: no leading slash (tf2 refuses it), one path-like token of ROS name characters.
_FRAME_ID = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")


def check_camera_name(name: str) -> str:
    """``name`` when ``camera_info_manager`` accepts it as a camera name (letters, digits, ``_``, not empty);
    else ``ValueError`` saying so (``stereo/left`` -> use ``stereo_left``)."""
    if not isinstance(name, str) or not _CAMERA_NAME.match(name):
        suggestion = re.sub(r"[^A-Za-z0-9_]", "_", str(name)) or "camera"
        raise ValueError(f"camera name {name!r}: camera_info_manager accepts letters, digits and '_' only; "
                         f"use {suggestion!r}")  # fmt: skip
    return name


def check_frame_id(frame: str, what: str = "frame") -> str:
    """``frame`` when tf2 accepts it (ROS name characters, no leading ``/``); else ``ValueError`` naming ``what``."""
    if not isinstance(frame, str) or not _FRAME_ID.match(frame):
        raise ValueError(f"{what} {frame!r}: not a tf2 frame id (letters, digits, '_' and inner '/', no leading '/')")
    return frame


def optical_frame(camera: str) -> str:
    """The optical frame of ``camera`` by REP 103's suffix: ``wrist`` -> ``wrist_optical_frame`` (kept when it has
    the suffix already)."""
    check_frame_id(camera, "camera frame")
    return camera if camera.endswith("_optical_frame") else f"{camera}_optical_frame"


@dataclass(frozen=True)
class RosNames:
    """Topic and frame names of a bag (defaults: ur_robot_driver and REP 103/105).

    ``wrist`` and ``stereo`` are camera namespaces: images on ``/<cam>/image_raw``, intrinsics on
    ``/<cam>/camera_info`` (the stereo pair ``/<stereo>/left/...`` and ``/<stereo>/right/...``), frames
    ``<cam>_optical_frame`` (stereo: ``<stereo>_left_optical_frame`` is the stereo frame, as in our ``stereo`` =
    left camera). ``detections`` carries our JSON records (``std_msgs/String``).
    """

    base_frame: str = "base_link"
    flange_frame: str = "tool0"
    board_frame: str = "board"
    wrist: str = "wrist"
    stereo: str = "stereo"
    joint_states: str = "/joint_states"
    tf: str = "/tf"
    tf_static: str = "/tf_static"
    detections: str = "/seagrasp/detections"
    records: str = "/seagrasp/records"
    joint_names: tuple[str, ...] = UR_JOINT_NAMES

    def __post_init__(self) -> None:
        for what in ("base_frame", "flange_frame", "board_frame"):
            check_frame_id(getattr(self, what), what)
        for what in ("wrist", "stereo"):
            check_camera_name(getattr(self, what))
        for what in ("joint_states", "tf", "tf_static", "detections", "records"):
            topic = getattr(self, what)
            if not topic.startswith("/"):
                raise ValueError(f"{what} topic {topic!r}: give an absolute topic name (starting with '/')")
        if len(self.joint_names) != 6:
            raise ValueError(f"joint_names: need the arm's 6 joint names, got {len(self.joint_names)}")

    @property
    def wrist_frame(self) -> str:
        """The eye-in-hand camera's optical frame (``wrist_optical_frame``)."""
        return optical_frame(self.wrist)

    def stereo_frame(self, side: str = "left") -> str:
        """The optical frame of one camera of the pair (``stereo_left_optical_frame`` is our ``stereo``)."""
        return optical_frame(f"{self.stereo}_{side}")

    def image_topic(self, camera: str) -> str:
        """``/<camera>/image_raw``; ``camera`` is ``wrist``, ``left`` or ``right``."""
        return f"/{self._ns(camera)}/image_raw"

    def camera_info_topic(self, camera: str) -> str:
        """``/<camera>/camera_info``; ``camera`` is ``wrist``, ``left`` or ``right``."""
        return f"/{self._ns(camera)}/camera_info"

    def frame_of(self, camera: str) -> str:
        """The optical frame of ``wrist``, ``left`` or ``right``."""
        return self.wrist_frame if camera == "wrist" else self.stereo_frame(camera)

    def _ns(self, camera: str) -> str:
        if camera == "wrist":
            return self.wrist
        if camera in ("left", "right"):
            return f"{self.stereo}/{camera}"
        raise ValueError(f"camera {camera!r}: wrist, left or right")
