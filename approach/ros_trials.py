"""Recorded approach-and-grasp runs (:mod:`approach.recording`) to and from rosbag2 (MCAP).

**Out** (:func:`export_trials_bag`): a recording folder (``trials.jsonl`` + ``trial_NN/*.png``) becomes a bag on
one timeline: run k starts 1 s after run k-1 ended; its stereo pair at the start (``/stereo/left|right/image_raw``),
then every joint trajectory (``/joint_states`` at the recorded sampling, ur_robot_driver's joint names), each wrist
view (``/wrist/image_raw`` with ``/wrist/camera_info``: ``K_wrist`` and no distortion, since the recorded views are
undistorted) when the arm reached the view's joints, with that view's detection as JSON (``/seagrasp/detections``:
trial, view, the contour lines, Δθ, ``T_base_cam_est``), and at its end the run's whole record as JSON
(``/seagrasp/records``, with ``bag_images``: picture path -> [topic, stamp ns]). ``/tf_static`` holds the cell's
calibration when given (``base_link`` -> ``stereo_left_optical_frame``, ``tool0`` -> ``wrist_optical_frame``).

**In** (:func:`import_trials_bag`): such a bag back into a recording folder, the same records (byte for byte) and
the same pixels, so ``replay_trials --replay`` replays it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike
from tqdm import tqdm

from approach.recording import TRIALS_JSONL
from calib.camera import StereoCalibration, rectify_stereo
from robots.camera import CameraIntrinsics
from robots.io import append_line, atomic_write_png
from robots.ros import (
    BagWriter,
    RosNames,
    camera_info_msg,
    image_from_msg,
    image_msg,
    joint_state_msg,
    read_bag,
    string_msg,
    tf_message,
    transform_msg,
)

__all__ = ["export_trials_bag", "import_trials_bag"]

_NS = 1_000_000_000
_DEFAULT_NAMES = RosNames()
_START_NS = 1_700_000_000 * _NS  # the bag's clock: a fixed epoch, runs carry no wall-clock time of their own


def _read_rows(run_dir: Path) -> list[dict[str, Any]]:
    path = run_dir / TRIALS_JSONL
    if not path.is_file():
        raise ValueError(f"{run_dir}: no {TRIALS_JSONL}; give a recording folder (--out of replay_trials.py or "
                         "approach_grasp.py)")  # fmt: skip
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def _camera_of(name: str) -> str:
    if name.startswith("stereo_left"):
        return "left"
    if name.startswith("stereo_right"):
        return "right"
    return "wrist"


def export_trials_bag(
    run_dir: str | os.PathLike,
    bag: str | os.PathLike,
    names: RosNames = _DEFAULT_NAMES,
    *,
    T_flange_cam: ArrayLike | None = None,
    T_base_stereo: ArrayLike | None = None,
    stereo: StereoCalibration | None = None,
    progress: bool = False,
) -> int:
    """Write the recording folder ``run_dir`` as a new rosbag2 (MCAP) directory ``bag`` (module docstring);
    returns the number of messages. ``stereo``: the pair's calibration for its ``camera_info`` (rectified R, P);
    ``progress``: a progress bar over the runs."""
    d = Path(run_dir)
    rows = _read_rows(d)
    stereo_info = None
    if stereo is not None:
        rect = rectify_stereo(stereo)
        stereo_info = {"left": (stereo.left, rect.R1, rect.P1), "right": (stereo.right, rect.R2, rect.P2)}
    t = _START_NS
    with BagWriter(bag) as w:
        static = []
        if T_flange_cam is not None:
            static.append(transform_msg(T_flange_cam, names.flange_frame, names.wrist_frame, t))
        if T_base_stereo is not None:
            static.append(transform_msg(T_base_stereo, names.base_frame, names.stereo_frame("left"), t))
        if static:
            w.write(names.tf_static, tf_message(static), t)
        for row in tqdm(rows, desc="runs", disable=not progress):
            t += _NS
            placed: dict[str, list[Any]] = {}

            def put(rel: str, stamp: int, K: np.ndarray | None = None, row: dict = row, placed: dict = placed) -> None:
                img = cv2.imread(str(d / rel), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise ValueError(f"{d / rel}: missing or unreadable picture of trial {row['trial']}")
                cam = _camera_of(Path(rel).stem)
                topic, frame = names.image_topic(cam), names.frame_of(cam)
                w.write(topic, image_msg(img, frame, stamp), stamp)
                if K is not None:
                    h, wd = img.shape[:2]
                    w.write(names.camera_info_topic(cam),
                            camera_info_msg(CameraIntrinsics(K, wd, h, np.zeros(5)), frame, stamp), stamp)  # fmt: skip
                elif stereo_info is not None and cam in stereo_info:
                    i, R, P = stereo_info[cam]
                    w.write(names.camera_info_topic(cam), camera_info_msg(i, frame, stamp, R, P), stamp)
                placed[rel] = [topic, stamp]

            for name, rel in (row.get("files") or {}).items():
                if name.startswith("stereo_"):
                    put(rel, t)
            K = np.asarray(row["K_wrist"], dtype=np.float64)
            views = list(row.get("views") or [])
            ends: list[tuple[int, np.ndarray]] = []
            for tr in row.get("trajectories") or []:
                ts, qs = np.asarray(tr["t"], dtype=np.float64), np.asarray(tr["q"], dtype=np.float64)
                for tk, qk in zip(ts, qs, strict=True):
                    stamp = t + int(round(tk * _NS))
                    w.write(names.joint_states, joint_state_msg(names.joint_names, qk, stamp), stamp)
                t += int(round(float(tr["duration_s"]) * _NS)) + 1_000_000
                ends.append((t, np.asarray(tr["q_end"], dtype=np.float64)))
            for k, v in enumerate(views):
                q = np.asarray(v["q"], dtype=np.float64)
                # the view was taken where the arm stopped at its joints; a view no trajectory ends at: after them
                at = [s for s, qe in ends if np.max(np.abs(qe - q)) < 1e-6]
                stamp = (at[0] if at else t) + 1_000_000 * (k + 1)
                put(v["image"], stamp, K)
                det = {"trial": row["trial"], "view": k, "image": v["image"]}
                det.update({key: v.get(key) for key in ("lines", "delta_theta_deg", "T_base_cam_est")})
                w.write(names.detections, string_msg(json.dumps(det)), stamp)
            for rel in (row.get("files") or {}).values():
                if rel not in placed:
                    put(rel, t + 500_000_000)
            t += _NS
            w.write(names.records, string_msg(json.dumps({**row, "bag_images": placed})), t)
        return w.count


def import_trials_bag(bag: str | os.PathLike, out_dir: str | os.PathLike, names: RosNames = _DEFAULT_NAMES) -> Path:
    """Rebuild the recording folder of a bag written by :func:`export_trials_bag` in the new or empty ``out_dir``
    (``trials.jsonl`` and the pictures); returns the JSON-lines path. ``ValueError`` for a bag without our
    records (a bag recorded elsewhere holds no trial records: record runs with ``approach_grasp.py --out``)."""
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out} is not empty; give a new folder")
    images: dict[tuple[str, int], Any] = {}
    rows: list[dict[str, Any]] = []
    topics = [names.records, names.image_topic("wrist"), names.image_topic("left"), names.image_topic("right")]
    for m in read_bag(bag, topics):
        if m.topic == names.records:
            rows.append(json.loads(m.msg.data))
        else:
            images[(m.topic, m.stamp)] = m.msg
    rows = [r for r in rows if "trial" in r and "bag_images" in r]
    if not rows:
        raise ValueError(f"{bag}: no trial records on {names.records}; it was not written by export_ros.py trials")
    out.mkdir(parents=True, exist_ok=True)
    jsonl = out / TRIALS_JSONL
    for row in rows:
        for rel, (topic, stamp) in row.pop("bag_images").items():
            msg = images.get((topic, int(stamp)))
            if msg is None:
                raise ValueError(f"{bag}: picture {rel} of trial {row['trial']} missing ({topic} at {stamp} ns)")
            atomic_write_png(out / rel, image_from_msg(msg))
        append_line(jsonl, json.dumps(row))
    return jsonl
