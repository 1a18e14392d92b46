"""Calibration sessions to and from rosbag2 (MCAP): what a ROS 2 lab records, solved here, and what we record,
played back there.

**Out** (:func:`export_session_bag`): a session directory (:mod:`calib.session`) becomes a bag with, per sample at
its recording time, the images (``/wrist/image_raw``; a registration session's pair on ``/stereo/left|right/...``)
with their ``camera_info``, ``/joint_states`` (ur_robot_driver's names, zero velocity: the arm stood still), the
flange pose on ``/tf`` (``base_link`` -> ``tool0``) and the sample's fields as JSON (``std_msgs/String`` on
``/seagrasp/detections``); the session's metadata (``session.json``) as JSON on ``/seagrasp/records``;
``/tf_static`` with the calibration when known (``tool0`` -> ``wrist_optical_frame`` = ``T_flange_cam``,
``base_link`` -> ``stereo_left_optical_frame`` = ``T_base_stereo``).

**In** (:func:`import_handeye_bag`): a bag with the eye-in-hand camera's images, its ``camera_info`` and the
flange pose on ``/tf`` (any chain ``base_link`` -> ... -> ``tool0``, as robot_state_publisher writes it) or
``/joint_states`` (through the arm's kinematics) becomes an eye-in-hand session that
:func:`calib.session.solve_handeye_session` (``calibrate_handeye --solve-only``) solves. One sample per standing
pose: an image is taken when the arm stands still at it (joint speed, or else the flange speed from tf, below a
bound, where the bag can tell) and has moved since the last sample taken; the board is found as the bench does
(:func:`calib.capture.measure_board_pose`).

Frames and topics: :class:`robots.ros.RosNames`. Stamps: ns since the epoch; the session's ``stamp`` field in s.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from tqdm import tqdm

from calib.board import Board, BoardNotFoundError, board_from_dict, board_to_dict
from calib.capture import measure_board_pose
from calib.session import Session, as_array
from robots.camera import CameraIntrinsics
from robots.frames import pose_error
from robots.io import intrinsics_from_dict, intrinsics_to_dict, to_plain
from robots.kinematics import ArmModel
from robots.ros import (
    BagWriter,
    RosNames,
    TfBuffer,
    camera_info_msg,
    image_from_msg,
    image_msg,
    intrinsics_from_camera_info,
    joint_positions,
    joint_state_msg,
    read_bag,
    stamp_ns,
    string_msg,
    tf_message,
    transform_msg,
)

__all__ = ["BagImportOptions", "BagImportStats", "export_session_bag", "flange_camera_from_tf", "import_handeye_bag"]

_NS = 1_000_000_000
_DEFAULT_NAMES = RosNames()
# Session image names -> the camera they come from.
_CAMERA_OF_IMAGE = {"camera": "wrist", "eye_in_hand": "wrist", "left": "left", "right": "right"}


def _iso_ns(text: str | None) -> int | None:
    if not text:
        return None
    try:
        t = _dt.datetime.fromisoformat(text)
    except ValueError:
        return None
    if t.tzinfo is None:
        t = t.replace(tzinfo=_dt.UTC)
    return int(round(t.timestamp() * 1e6)) * 1000


def _sample_stamps(session: Session) -> list[int]:
    """Each sample's recording time (ns, from its ``time`` field), made strictly increasing by 1 ms where clocks tie;
    samples without a time follow the previous one by 1 s."""
    t_prev = _iso_ns(session.meta.get("created")) or 1_700_000_000 * _NS
    out = []
    for s in session.samples:
        t = _iso_ns(s.get("time"))
        t = t_prev + _NS if t is None else max(t, t_prev + 1_000_000)
        out.append(t)
        t_prev = t
    return out


def export_session_bag(
    session: Session,
    bag: str | os.PathLike,
    names: RosNames = _DEFAULT_NAMES,
    *,
    T_flange_cam: ArrayLike | None = None,
    T_base_stereo: ArrayLike | None = None,
    stereo_info: Mapping[str, Any] | None = None,
    progress: bool = False,
) -> int:
    """Write ``session`` as a new rosbag2 (MCAP) directory ``bag`` (module docstring: the topics); returns the
    number of messages.

    ``T_flange_cam`` / ``T_base_stereo`` (4, 4): the calibration to put on ``/tf_static`` (a registration
    session's ``T_flange_cam`` is taken from its metadata). ``stereo_info``: ``left`` / ``right`` -> ``(intrinsics,
    R, P)`` for the pair's ``camera_info`` (a session's metadata holds only the eye-in-hand intrinsics);
    ``progress``: a progress bar over the samples.
    """
    meta = session.meta
    intr = intrinsics_from_dict(meta["intrinsics"]) if "intrinsics" in meta else None
    stamps = _sample_stamps(session)
    t0 = (stamps[0] if stamps else _iso_ns(meta.get("created")) or 0) - 1_000_000
    if T_flange_cam is None and "T_flange_cam" in meta:
        T_flange_cam = as_array(meta["T_flange_cam"], (4, 4))
    with BagWriter(bag) as w:
        static = []
        if T_flange_cam is not None:
            static.append(transform_msg(T_flange_cam, names.flange_frame, names.wrist_frame, t0))
        if T_base_stereo is not None:
            static.append(transform_msg(T_base_stereo, names.base_frame, names.stereo_frame("left"), t0))
        if static:
            w.write(names.tf_static, tf_message(static), t0)
        w.write(names.records, string_msg(json.dumps(to_plain(meta, nonfinite_to_none=True))), t0)
        for s, t in tqdm(list(zip(session.samples, stamps, strict=True)), desc="samples", disable=not progress):
            for name in s.get("images") or {}:
                cam = _CAMERA_OF_IMAGE.get(name)
                if cam is None:
                    raise ValueError(f"sample {s['index']}: image {name!r} has no camera topic (camera, eye_in_hand, "
                                     "left, right)")  # fmt: skip
                frame = names.frame_of(cam)
                w.write(names.image_topic(cam), image_msg(session.image(s, name), frame, t), t)
                if cam == "wrist" and intr is not None:
                    w.write(names.camera_info_topic(cam), camera_info_msg(intr, frame, t), t)
                elif stereo_info is not None and cam in stereo_info:
                    i, R, P = stereo_info[cam]
                    w.write(names.camera_info_topic(cam), camera_info_msg(i, frame, t, R, P), t)
            if s.get("q") is not None:
                q = as_array(s["q"], (6,))
                w.write(names.joint_states, joint_state_msg(names.joint_names, q, t, np.zeros(6)), t)
            if s.get("T_base_flange") is not None:
                T = as_array(s["T_base_flange"], (4, 4))
                w.write(names.tf, tf_message([transform_msg(T, names.base_frame, names.flange_frame, t)]), t)
            fields = {k: v for k, v in s.items() if k != "images"}
            w.write(names.detections, string_msg(json.dumps(fields)), t)
        return w.count


@dataclass(frozen=True)
class BagImportOptions:
    """How images of a ROS recording become samples.

    Not tuned on data: the bounds say "the arm stood still" and "this is a new pose" for a UR arm held for a
    calibration picture.

    Attributes
    ----------
    max_joint_speed_rad_s : float
        Largest joint speed (rad/s) at an image's time for it to count as taken standing still (from the joint
        states' velocities, else from neighbouring joint states within ``speed_window_s``).
    max_flange_speed_m_s, max_flange_speed_deg_s : float
        Without joint states: largest flange speed (m/s, deg/s) between the tf poses ``speed_window_s / 2`` before
        and after the image (0.005 m/s and 0.57 deg/s are what 0.01 rad/s of the joints gives at 0.5 m reach).
        Not checked when the bag cannot tell (no joint states, no tf samples around the image).
    speed_window_s : float
        The time (s) over which the speed is estimated when the joint states carry no velocity.
    min_motion_m, min_motion_deg : float
        An image becomes a new sample only when the flange moved more than ``min_motion_m`` (m) or turned more than
        ``min_motion_deg`` (deg) since the last sample taken.
    max_pose_age_s : float
        The flange pose (tf or joint states) must be within this time (s) of the image.
    """

    max_joint_speed_rad_s: float = 0.01
    max_flange_speed_m_s: float = 0.005
    max_flange_speed_deg_s: float = 0.57
    speed_window_s: float = 0.25
    min_motion_m: float = 0.002
    min_motion_deg: float = 0.5
    max_pose_age_s: float = 0.05

    def __post_init__(self) -> None:
        for k in ("max_joint_speed_rad_s", "max_flange_speed_m_s", "max_flange_speed_deg_s", "speed_window_s",
                  "min_motion_m", "min_motion_deg", "max_pose_age_s"):  # fmt: skip
            if not getattr(self, k) >= 0:
                raise ValueError(f"BagImportOptions.{k}: need a value >= 0, got {getattr(self, k)}")


_DEFAULT_IMPORT = BagImportOptions()


@dataclass(frozen=True)
class BagImportStats:
    """What an import did: images seen, samples written (with and without the board), images skipped because the
    arm was moving, because it had not moved since the last sample, or for want of a flange pose; where the flange
    pose came from (``tf`` or ``joint_states``)."""

    images: int
    samples: int
    detected: int
    moving: int
    repeated: int
    no_pose: int
    pose_source: str


def _speed(t: int, stamps: list[int], states: list[Any], names: RosNames, window: int) -> float | None:
    """Largest joint speed (rad/s) at ``t``: the nearest state's velocities, else a finite difference of the states
    within ``window`` ns; None when the bag cannot tell."""
    if not stamps:
        return None
    k = int(np.clip(np.searchsorted(stamps, t), 0, len(stamps) - 1))
    k = min((i for i in (k - 1, k) if 0 <= i < len(stamps)), key=lambda i: abs(stamps[i] - t))
    msg = states[k]
    if len(msg.velocity) == len(msg.position) and len(msg.velocity) > 0 and abs(stamps[k] - t) <= window:
        return float(np.max(np.abs(msg.velocity)))
    near = [i for i in (k - 1, k + 1) if 0 <= i < len(stamps) and abs(stamps[i] - stamps[k]) <= window]
    if not near:
        return None
    j = near[0]
    dq = joint_positions(states[j], names.joint_names) - joint_positions(msg, names.joint_names)
    return float(np.max(np.abs(dq)) / (abs(stamps[j] - stamps[k]) * 1e-9))


def _flange_moving(tf: TfBuffer, names: RosNames, t: int, window: int, age: int, options: BagImportOptions) -> bool:
    """True when the flange's tf poses half a ``window`` (ns) before and after ``t`` show it moving faster than
    ``options`` allow; False when they do not, or when tf has no sample there to tell."""
    try:
        a = tf.lookup(names.base_frame, names.flange_frame, t - window // 2, age)
        b = tf.lookup(names.base_frame, names.flange_frame, t + window // 2, age)
    except ValueError:
        return False
    e_t, e_r = pose_error(a, b)
    dt = window * 1e-9
    return e_t / dt > options.max_flange_speed_m_s or np.degrees(e_r) / dt > options.max_flange_speed_deg_s


def import_handeye_bag(
    bag: str | os.PathLike,
    directory: str | os.PathLike,
    board: Board | None = None,
    names: RosNames = _DEFAULT_NAMES,
    *,
    intrinsics: CameraIntrinsics | None = None,
    model: ArmModel | None = None,
    options: BagImportOptions = _DEFAULT_IMPORT,
    meta: Mapping[str, Any] | None = None,
    progress: bool = False,
) -> tuple[Session, BagImportStats]:
    """An eye-in-hand session in the new ``directory`` from a ROS 2 recording ``bag`` (module docstring).

    ``board``: the calibration board (default: the one a bag written by :func:`export_session_bag` names);
    ``intrinsics``: the camera's (default: the bag's ``camera_info`` on ``names.camera_info_topic("wrist")``);
    ``model``: the arm's kinematics, used when the bag has ``/joint_states`` but no ``tf`` from
    ``names.base_frame`` to ``names.flange_frame``. ``meta``: more metadata for the session; ``progress``: a
    progress bar over the images.

    Raises
    ------
    ValueError
        No images on the wrist topic, no board or intrinsics to be found, no flange pose (neither tf nor joint
        states with a ``model``), or ``directory`` not empty.
    """
    img_topic, info_topic = names.image_topic("wrist"), names.camera_info_topic("wrist")
    tf = TfBuffer()
    images: list[tuple[int, Any]] = []
    js_t: list[int] = []
    js: list[Any] = []
    recorded_meta: dict[str, Any] | None = None
    info = None
    # A bag export_session_bag wrote carries each sample's own record on the detections topic; its flange pose
    # (the matrix as recorded) is preferred over tf's quaternion, which rounds it by an ulp, so a session comes
    # back bit for bit and solves to the same result.
    recorded_flange: dict[int, np.ndarray] = {}
    wanted = [img_topic, info_topic, names.joint_states, names.tf, names.tf_static, names.records, names.detections]
    for m in read_bag(bag, [*wanted, img_topic.replace("image_raw", "image_raw/compressed")]):
        if m.topic == names.tf or m.topic == names.tf_static:
            tf.add(m.msg, static=m.topic == names.tf_static)
        elif m.topic == names.joint_states:
            js_t.append(stamp_ns(m.msg.header) or m.stamp)
            js.append(m.msg)
        elif m.topic == info_topic:
            info = info or m.msg
        elif m.topic == names.records and recorded_meta is None:
            recorded_meta = json.loads(m.msg.data)
        elif m.topic == names.detections:
            T = _recorded_flange(m.msg.data)
            if T is not None:
                recorded_flange[m.stamp] = T
        elif m.topic.startswith(img_topic):
            images.append((stamp_ns(m.msg.header) or m.stamp, m.msg))
    if not images:
        raise ValueError(f"{bag}: no images on {img_topic} (topics: pass the camera namespace, e.g. --wrist-camera)")
    if board is None:
        if recorded_meta is None or "board" not in recorded_meta:
            raise ValueError(f"{bag}: says nothing about the board; give it (--board COLSxROWS --square-m S)")
        board = board_from_dict(recorded_meta["board"])
    if intrinsics is None:
        if info is None:
            raise ValueError(f"{bag}: no camera_info on {info_topic}; give the intrinsics (--intrinsics camera.yaml)")
        intrinsics = intrinsics_from_camera_info(info)
    order = np.argsort(js_t, kind="stable")
    js_t, js = [js_t[i] for i in order], [js[i] for i in order]
    use_tf = names.base_frame in tf.frames and names.flange_frame in tf.frames
    if not use_tf and (not js or model is None):
        raise ValueError(f"{bag}: no flange pose: neither tf {names.base_frame} -> {names.flange_frame} nor "
                         "joint_states with the arm's model (--robot-model)")  # fmt: skip
    age, window = int(options.max_pose_age_s * _NS), int(options.speed_window_s * _NS)
    measure = measure_board_pose(board, intrinsics)
    session = Session.create(directory, "handeye", {
        "robot": "ros-bag", "bag": str(Path(bag).resolve()), "board": board_to_dict(board),
        "intrinsics": intrinsics_to_dict(intrinsics), "setup": "eye-in-hand",
        "pose_source": "tf" if use_tf else "joint_states", "ros_names": to_plain(vars(names)), **(meta or {}),
    })  # fmt: skip
    moving = repeated = no_pose = detected = 0
    last: np.ndarray | None = None
    for t, msg in tqdm(sorted(images, key=lambda x: x[0]), desc="images", disable=not progress):
        speed = _speed(t, js_t, js, names, window)
        if speed is not None and speed > options.max_joint_speed_rad_s:
            moving += 1
            continue
        if speed is None and use_tf and _flange_moving(tf, names, t, window, age, options):
            moving += 1
            continue
        q = None
        if js:
            k = int(np.argmin(np.abs(np.asarray(js_t) - t)))
            if abs(js_t[k] - t) <= age:
                q = joint_positions(js[k], names.joint_names)
        try:
            if use_tf:
                T_base_flange = tf.lookup(names.base_frame, names.flange_frame, t, age)
                T_rec = recorded_flange.get(t)
                if T_rec is not None and max(pose_error(T_rec, T_base_flange)) <= 1e-9:
                    T_base_flange = T_rec
            elif q is not None and model is not None:
                T_base_flange = model.fk(q, names.flange_frame if names.flange_frame in model.frame_names else "tool0")
            else:
                no_pose += 1
                continue
        except ValueError:
            no_pose += 1
            continue
        if last is not None:
            e_t, e_r = pose_error(T_base_flange, last)
            if e_t <= options.min_motion_m and np.degrees(e_r) <= options.min_motion_deg:
                repeated += 1
                continue
        img = image_from_msg(msg)
        rec: dict[str, Any] = {"q": q, "T_base_flange": T_base_flange, "stamp": t * 1e-9, "bag_stamp_ns": t}
        try:
            rec.update(detected=True, **measure({"camera": img}))
            detected += 1
        except BoardNotFoundError as e:
            rec.update(detected=False, reason=str(e))
        session.append(rec, {"camera": img})
        last = T_base_flange
    stats = BagImportStats(len(images), len(session), detected, moving, repeated, no_pose, session.meta["pose_source"])
    return session, stats


def _recorded_flange(text: str) -> np.ndarray | None:
    """The (4, 4) flange pose of a sample record written by :func:`export_session_bag`, or None when the message
    is not such a record (another tool's detections, a trial's)."""
    try:
        rec = json.loads(text)
        T = np.asarray(rec["T_base_flange"], dtype=np.float64)
    except (ValueError, TypeError, KeyError):
        return None
    return T if T.shape == (4, 4) and np.all(np.isfinite(T)) else None


def flange_camera_from_tf(bag: str | os.PathLike, names: RosNames = _DEFAULT_NAMES) -> np.ndarray | None:
    """``T_flange_cam`` (4, 4) when the bag's ``/tf_static`` holds ``tool0`` -> wrist optical frame, else None."""
    tf = TfBuffer()
    for m in read_bag(bag, [names.tf_static]):
        tf.add(m.msg, static=True)
    try:
        return tf.lookup(names.flange_frame, names.wrist_frame, 0)
    except ValueError:
        return None

