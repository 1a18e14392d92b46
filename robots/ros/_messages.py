"""Conversions between our arrays and ROS 2 messages (``rosbags`` message classes, no ROS installation).

Poses: a ``geometry_msgs/TransformStamped`` with ``header.frame_id`` = parent a and ``child_frame_id`` = b holds
``T_a_b`` (it maps points in b to a, as tf2 does); translation m, quaternion x y z w. Images: ``bgr8`` and ``mono8``
written; ``bgr8``, ``rgb8``, ``bgra8``, ``rgba8``, ``mono8``, ``mono16`` and ``sensor_msgs/CompressedImage`` read
(to BGR or mono uint8/uint16 arrays, OpenCV's order). ``CameraInfo``: ``k`` is K row-major, ``d`` OpenCV's
``(k1, k2, p1, p2, k3[, ...])`` (``plumb_bob`` for 5 or fewer, ``rational_polynomial`` for 8), ``r`` and ``p``
the rectification and projection (mono: I and [K | 0]). Stamps are integer nanoseconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from robots.camera import CameraIntrinsics
from robots.frames import T_from_translation_quat_xyzw, as_T, translation_quat_xyzw

__all__ = [
    "T_from_transform",
    "camera_info_msg",
    "image_from_msg",
    "image_msg",
    "intrinsics_from_camera_info",
    "joint_positions",
    "joint_state_msg",
    "stamp_ns",
    "string_msg",
    "tf_message",
    "time_msg",
    "transform_msg",
    "typestore",
]


@cache
def typestore() -> Typestore:
    """The message definitions we write with (ROS 2 Humble's; the types we use are the same in later releases)."""
    return get_typestore(Stores.ROS2_HUMBLE)


def _t(name: str) -> Any:
    return typestore().types[name]


def time_msg(stamp: int) -> Any:
    """``builtin_interfaces/Time`` of ``stamp`` ns (>= 0)."""
    if stamp < 0:
        raise ValueError(f"stamp {stamp} ns: ROS time cannot be negative")
    return _t("builtin_interfaces/msg/Time")(sec=int(stamp // 1_000_000_000), nanosec=int(stamp % 1_000_000_000))


def stamp_ns(header: Any) -> int:
    """A ``std_msgs/Header``'s stamp in ns."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _header(frame_id: str, stamp: int) -> Any:
    return _t("std_msgs/msg/Header")(stamp=time_msg(stamp), frame_id=frame_id)


def transform_msg(T_parent_child: ArrayLike, parent: str, child: str, stamp: int) -> Any:
    """``geometry_msgs/TransformStamped`` holding ``T_parent_child`` (4, 4): parent = ``header.frame_id``."""
    t, q = translation_quat_xyzw(as_T(T_parent_child, "T_parent_child"))
    return _t("geometry_msgs/msg/TransformStamped")(
        header=_header(parent, stamp),
        child_frame_id=child,
        transform=_t("geometry_msgs/msg/Transform")(
            translation=_t("geometry_msgs/msg/Vector3")(x=float(t[0]), y=float(t[1]), z=float(t[2])),
            rotation=_t("geometry_msgs/msg/Quaternion")(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        ),
    )


def tf_message(transforms: Sequence[Any]) -> Any:
    """``tf2_msgs/TFMessage`` of ``TransformStamped`` messages (what ``/tf`` and ``/tf_static`` carry)."""
    return _t("tf2_msgs/msg/TFMessage")(transforms=list(transforms))


def T_from_transform(msg: Any) -> NDArray[np.float64]:
    """``T`` (4, 4) of a ``geometry_msgs/Transform`` (or the ``TransformStamped`` holding one)."""
    tr = getattr(msg, "transform", msg)
    v, q = tr.translation, tr.rotation
    return T_from_translation_quat_xyzw([v.x, v.y, v.z], [q.x, q.y, q.z, q.w])


def camera_info_msg(
    intr: CameraIntrinsics,
    frame_id: str,
    stamp: int,
    R: ArrayLike | None = None,
    P: ArrayLike | None = None,
) -> Any:
    """``sensor_msgs/CameraInfo`` of ``intr`` (mono: ``r`` = I, ``p`` = [K | 0]; a stereo camera: its ``R``, ``P``)."""
    d = np.asarray(intr.dist, dtype=np.float64).ravel()
    model = "plumb_bob" if d.size <= 5 else "rational_polynomial"
    if d.size < 5:
        d = np.r_[d, np.zeros(5 - d.size)]
    R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    P = np.column_stack([intr.K, np.zeros(3)]) if P is None else np.asarray(P, dtype=np.float64)
    if R.shape != (3, 3) or P.shape != (3, 4):
        raise ValueError(f"R must be (3, 3) and P (3, 4), got {R.shape} and {P.shape}")
    roi = _t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return _t("sensor_msgs/msg/CameraInfo")(
        header=_header(frame_id, stamp), height=int(intr.height), width=int(intr.width), distortion_model=model,
        d=d.copy(), k=np.asarray(intr.K, dtype=np.float64).ravel().copy(), r=R.ravel().copy(), p=P.ravel().copy(),
        binning_x=0, binning_y=0, roi=roi,
    )  # fmt: skip


def intrinsics_from_camera_info(msg: Any) -> CameraIntrinsics:
    """:class:`~robots.camera.CameraIntrinsics` of a ``sensor_msgs/CameraInfo``; ``ValueError`` for an uncalibrated
    one (``k`` all zero) or a distortion model OpenCV does not share (``equidistant`` fisheye)."""
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not np.any(K):
        raise ValueError(f"camera_info of {msg.header.frame_id!r} is uncalibrated (k is all zero); calibrate it first")
    if msg.distortion_model not in ("plumb_bob", "rational_polynomial", ""):
        raise ValueError(f"camera_info of {msg.header.frame_id!r}: distortion model {msg.distortion_model!r} is "
                         "not OpenCV's pinhole model (plumb_bob or rational_polynomial)")  # fmt: skip
    return CameraIntrinsics(K, int(msg.width), int(msg.height), np.asarray(msg.d, dtype=np.float64).copy())


_CHANNELS = {"bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono8": 1, "8UC1": 1, "8UC3": 3, "mono16": 1, "16UC1": 1}


def image_msg(image: NDArray, frame_id: str, stamp: int) -> Any:
    """``sensor_msgs/Image`` of a (H, W, 3) uint8 BGR (``bgr8``) or (H, W) uint8 (``mono8``) picture."""
    a = np.ascontiguousarray(image)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise ValueError(f"image: need (H, W, 3) or (H, W) uint8, got {a.shape} {a.dtype}")
    enc = "bgr8" if a.ndim == 3 else "mono8"
    h, w = a.shape[:2]
    return _t("sensor_msgs/msg/Image")(
        header=_header(frame_id, stamp), height=h, width=w, encoding=enc, is_bigendian=0,
        step=w * (3 if a.ndim == 3 else 1), data=a.reshape(-1).copy(),
    )  # fmt: skip


def image_from_msg(msg: Any) -> NDArray:
    """The picture of a ``sensor_msgs/Image`` or ``CompressedImage``: (H, W, 3) uint8 BGR, or (H, W) mono (uint8,
    or uint16 for ``mono16``). ``ValueError`` for another encoding (Bayer, YUV, float depth)."""
    if msg.__msgtype__.endswith("CompressedImage"):
        img = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"cannot decode a {msg.format!r} CompressedImage")
        return img
    enc = msg.encoding
    if enc not in _CHANNELS:
        raise ValueError(f"image encoding {enc!r} not supported (bgr8, rgb8, bgra8, rgba8, mono8, mono16)")
    ch = _CHANNELS[enc]
    dtype = np.dtype(np.uint16) if enc in ("mono16", "16UC1") else np.dtype(np.uint8)
    dtype = dtype.newbyteorder(">" if msg.is_bigendian else "<")
    row = np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)[:, : msg.width * ch * dtype.itemsize]
    a = row.copy().view(dtype).reshape(msg.height, msg.width, ch).astype(dtype.newbyteorder("="))
    if ch == 1:
        return a[:, :, 0]
    if enc in ("rgb8", "rgba8"):
        a = a[:, :, [2, 1, 0]]
    return np.ascontiguousarray(a[:, :, :3])


def joint_state_msg(names: Sequence[str], q: ArrayLike, stamp: int, qd: ArrayLike | None = None) -> Any:
    """``sensor_msgs/JointState`` of positions ``q`` (rad) named ``names`` (velocities ``qd`` rad/s optional)."""
    q = np.asarray(q, dtype=np.float64).ravel()
    if len(names) != q.size:
        raise ValueError(f"q: {q.size} positions for {len(names)} joint names")
    v = np.zeros(0) if qd is None else np.asarray(qd, dtype=np.float64).ravel()
    return _t("sensor_msgs/msg/JointState")(
        header=_header("", stamp), name=list(names), position=q.copy(), velocity=v.copy(), effort=np.zeros(0)
    )


def joint_positions(msg: Any, names: Sequence[str]) -> NDArray[np.float64]:
    """Positions (rad) of ``names``, in that order, from a ``sensor_msgs/JointState`` (which may list the joints in
    any order, with more joints, e.g. a gripper's, and a ``tf_prefix``); ``ValueError`` naming a missing joint."""
    have = {n.split("/")[-1]: i for i, n in enumerate(msg.name)}
    out = np.empty(len(names))
    for k, n in enumerate(names):
        i = have.get(n, have.get(n.split("/")[-1]))
        if i is None:
            for full, j in have.items():  # ur_robot_driver's tf_prefix: "<prefix>shoulder_pan_joint"
                if full.endswith(n):
                    i = j
                    break
        if i is None:
            raise ValueError(f"joint_states has no joint {n!r} (it has {list(msg.name)}); pass the joint names")
        out[k] = msg.position[i]
    return out


def string_msg(text: str) -> Any:
    """``std_msgs/String`` (our JSON records)."""
    return _t("std_msgs/msg/String")(data=text)
