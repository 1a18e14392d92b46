#!/usr/bin/env python
"""Real data through the ROS path: Tabb's Dataset 1 (88 real images of an 8x6 board from a camera on a Denso arm,
with the robot poses) recorded into a rosbag2/MCAP bag the way a ROS 2 lab records it, imported as a session by
calib.ros_session.import_handeye_bag, solved, and compared with the same images solved without the bag and with
Tabb's published reference (rwhe_AA_RPI: hand -> camera).

The bag: at each of the 88 stops the arm stands for 0.4 s; /tf carries base_link -> tool0 at 50 Hz from Tabb's
robot pose (mm -> m); the camera publishes /wrist/image_raw and /wrist/camera_info (Tabb's intrinsics, from
OpenCV's cali.txt) at 5 Hz, so every stop has two pictures of one pose; between the stops the arm moves for 1 s
(tf interpolated, one picture while moving, which the import must skip). Data: ../shared/data/tabb-rwhec-dataset1
(--data); the bag goes to --out (default a temporary folder, removed after).

Prints a table: samples taken and skipped, then per method T_tool0_camera through the bag against the direct
solve (should be equal) and against Tabb's reference (mm, deg).

Exit code 0 when the bag path equals the direct path (1e-9 m / 1e-9 rad for the closed forms), 1 otherwise,
2 when the data is missing.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from calib.board import Checkerboard, board_to_dict
from calib.capture import measure_board_pose
from calib.ros_session import import_handeye_bag
from calib.session import Session, solve_handeye_session
from robots.camera import CameraIntrinsics
from robots.cli import OperatorError, OperatorParser, run_operator
from robots.frames import inv_T, make_T, pose_error
from robots.io import intrinsics_to_dict
from robots.ros import (
    BagWriter,
    RosNames,
    camera_info_msg,
    image_msg,
    tf_message,
    transform_msg,
)

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "tabb-rwhec-dataset1"
MS = 1_000_000


def _orthonormal(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def load_tabb(d: Path):
    """Images (sorted), T_base_flange (N, 4, 4) m, intrinsics, reference T_flange_cam (m)."""
    tok = (d / "robot_cali.txt").read_text().split()
    n = int(tok[0])
    B = np.array(tok[1 : 1 + 16 * n], dtype=float).reshape(n, 4, 4)  # base -> hand: T_flange_base, mm
    T_base_flange = np.array([inv_T(make_T(_orthonormal(b[:3, :3]), b[:3, 3] / 1000)) for b in B])
    v = np.array((d / "opencv_extra_testdata" / "cali.txt").read_text().splitlines()[1].split()[1:], dtype=float)
    intr = CameraIntrinsics(v[:9].reshape(3, 3), 640, 480, v[21:26])
    ref = (d / "opencv_extra_testdata" / "rwhe_AA_RPI_transformations.txt").read_text().split()
    Z = np.array(ref[19:35], dtype=float).reshape(4, 4)  # hand -> camera: T_cam_flange, mm
    T_flange_cam = inv_T(make_T(_orthonormal(Z[:3, :3]), Z[:3, 3] / 1000))
    images = sorted((d / "images").glob("image*.png"))
    if len(images) != n:
        raise OperatorError(f"{d}: {len(images)} images for {n} robot poses")
    return images, T_base_flange, intr, T_flange_cam


def write_lab_bag(bag: Path, images, T_base_flange, intr, names: RosNames) -> int:
    """The recording a ROS 2 lab would make of this calibration (module docstring)."""
    t = 1_700_000_000_000 * MS
    with BagWriter(bag) as w:
        for k, (path, T) in enumerate(zip(images, T_base_flange, strict=True)):
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if k > 0:  # 1 s of motion from the last stop: tf at 50 Hz, one picture at 0.5 s
                T0 = T_base_flange[k - 1]
                slerp = Slerp([0.0, 1.0], Rotation.from_matrix([T0[:3, :3], T[:3, :3]]))
                for j in range(50):
                    a = j / 50
                    Tj = make_T(slerp(a).as_matrix(), (1 - a) * T0[:3, 3] + a * T[:3, 3])
                    s = t + j * 20 * MS
                    w.write(names.tf, tf_message([transform_msg(Tj, names.base_frame, names.flange_frame, s)]), s)
                    if j == 25:
                        w.write(names.image_topic("wrist"), image_msg(img, names.wrist_frame, s), s)
                t += 1000 * MS
            for j in range(20):  # 0.4 s standing: tf at 50 Hz, pictures at 5 Hz (two of this pose)
                s = t + j * 20 * MS
                w.write(names.tf, tf_message([transform_msg(T, names.base_frame, names.flange_frame, s)]), s)
                if j % 10 == 7:
                    w.write(names.image_topic("wrist"), image_msg(img, names.wrist_frame, s), s)
                    w.write(names.camera_info_topic("wrist"), camera_info_msg(intr, names.wrist_frame, s), s)
            t += 400 * MS
        return w.count


def direct_session(directory: Path, images, T_base_flange, intr, board) -> Session:
    """The same images and poses as a session, without the bag."""
    s = Session.create(directory, "handeye", {"board": board_to_dict(board), "intrinsics": intrinsics_to_dict(intr)})
    measure = measure_board_pose(board, intr)
    for path, T in zip(images, T_base_flange, strict=True):
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        rec = {"T_base_flange": T}
        try:
            rec.update(detected=True, **measure({"camera": img}))
        except ValueError as e:
            rec.update(detected=False, reason=str(e))
        s.append(rec, {"camera": img})
    return s


def main(argv: list[str] | None = None) -> int:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, help=f"Tabb's Dataset 1 (default {DEFAULT_DATA})")
    p.add_argument("--out", type=Path, default=None, help="keep the bag and the sessions here (a new folder)")
    args = p.parse_args(argv)
    return run_operator(lambda: _main(args))


def _main(args: argparse.Namespace) -> int:
    if not (args.data / "robot_cali.txt").is_file():
        raise OperatorError(f"--data {args.data}: not Tabb's Dataset 1 (no robot_cali.txt); see its SOURCE.md")
    images, T_bf, intr, T_ref = load_tabb(args.data)
    board = Checkerboard(8, 6, 0.0285)
    names = RosNames()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        t0 = time.perf_counter()
        n = write_lab_bag(out / "tabb.bag", images, T_bf, intr, names)
        t1 = time.perf_counter()
        bag_mb = sum(f.stat().st_size for f in (out / "tabb.bag").iterdir()) / 1e6
        print(f"bag: {n} messages, {bag_mb:.0f} MB, written in {t1 - t0:.1f} s")
        s_bag, st = import_handeye_bag(out / "tabb.bag", out / "from_bag", board, names,
                                       progress=sys.stderr.isatty())  # fmt: skip
        t2 = time.perf_counter()
        print(f"import: {st.images} pictures -> {st.samples} samples ({st.detected} with the board), skipped "
              f"{st.moving} while moving, {st.repeated} repeated, {st.no_pose} without a pose; {t2 - t1:.1f} s")
        s_direct = direct_session(out / "direct", images, T_bf, intr, board)
        print(f"direct: {len(s_direct)} samples ({sum(1 for x in s_direct.samples if x['detected'])} with the board)\n")
        print("| method | bag vs direct (m, rad) | bag vs Tabb's reference (mm, deg) | direct vs reference (mm, deg) |")
        print("| --- | --- | --- | --- |")
        ok = True
        for method in ("tsai", "park", "refined"):
            a = solve_handeye_session(s_bag, method, motion=None).T_flange_cam
            b = solve_handeye_session(s_direct, method, motion=None).T_flange_cam
            e_t, e_r = pose_error(a, b)
            r_t, r_r = pose_error(a, T_ref)
            d_t, d_r = pose_error(b, T_ref)
            print(f"| {method} | {e_t:.1e}, {e_r:.1e} | {1e3 * r_t:.2f}, {np.degrees(r_r):.3f} | "
                  f"{1e3 * d_t:.2f}, {np.degrees(d_r):.3f} |")
            if method != "refined":
                ok &= e_t < 1e-9 and e_r < 1e-9
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
