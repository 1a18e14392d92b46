"""Real hand-eye sets of the repository's test data, loaded as our frames: Tabb's Dataset 1 and the ETH-ASL
robot-arm pose streams (harness: for tests and benches, not for the library).

Convention: ``T_bf`` = ``T_base_flange`` (N, 4, 4), ``T_cb`` = ``T_cam_board`` (N, 4, 4). Each set's SOURCE.md (in
``tests/data/<set>``) says where it comes from and what its files hold.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from calib.board import BoardNotFoundError, Checkerboard, board_pose, detect_board
from robots.camera import CameraIntrinsics
from robots.frames import T_from_translation_quat_xyzw, inv_T, make_T, pose_error

__all__ = ["DATA", "SHARED_DATA", "TabbCorners", "load_ethz", "load_tabb", "load_tabb_corners", "orthonormal"]

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"  # ../shared/data beside the checkout


def orthonormal(R):
    """The nearest rotation (3, 3) to ``R`` (files print rotations to a few decimals)."""
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def load_tabb():
    """T_base_flange (88, 4, 4) mm, T_cam_board (88, 4, 4) mm, reference T_flange_cam and T_base_board (mm).

    robot_cali.txt holds B_i = base -> hand (T_flange_base), printed to 6 decimals, so it is re-orthonormalised;
    Tabb's model is A_i X = Z B_i with A_i = T_cam_board, X = T_board_base, Z = T_cam_tool (SOURCE.md).
    """
    d = DATA / "tabb-rwhec-dataset1"
    tok = (d / "robot_cali.txt").read_text().split()
    n = int(tok[0])
    B = np.array(tok[1 : 1 + 16 * n], dtype=float).reshape(n, 4, 4)
    T_flange_base = np.array([make_T(orthonormal(b[:3, :3]), b[:3, 3]) for b in B])
    T_cb = []
    for line in (d / "cali.txt").read_text().splitlines()[1:]:
        if line.strip():
            v = np.array(line.split()[1:], dtype=float)
            T_cb.append(make_T(orthonormal(v[9:18].reshape(3, 3)), v[18:21]))
    ref = (d / "rwhe_AA_RPI_transformations.txt").read_text().split()
    X = np.array(ref[1:17], dtype=float).reshape(4, 4)
    Z = np.array(ref[19:35], dtype=float).reshape(4, 4)
    X = make_T(orthonormal(X[:3, :3]), X[:3, 3])
    Z = make_T(orthonormal(Z[:3, :3]), Z[:3, 3])
    return inv_T(T_flange_base), np.array(T_cb), inv_T(Z), inv_T(X)


def load_ethz(n: int = 40):
    """Hand poses SLERP-ed to ``n`` evenly spread camera timestamps; camera rows are T_board_cam (m)."""
    d = DATA / "ethz-asl-handeye-robot-arm"
    h = np.loadtxt(d / "robot_arm_complete_bag_color_and_ir_base_link_sr300_hinge.csv", delimiter=",")
    c = np.loadtxt(d / "robot_arm_complete_bag_color_and_ir_target_ir.csv", delimiter=",")
    h = h[np.argsort(h[:, 0])]
    h = h[np.unique(h[:, 0], return_index=True)[1]]
    c = c[(c[:, 0] > h[0, 0]) & (c[:, 0] < h[-1, 0])]
    c = c[np.linspace(0, len(c) - 1, n).round().astype(int)]
    R = Slerp(h[:, 0], Rotation.from_quat(h[:, 4:8]))(c[:, 0]).as_matrix()
    t = np.column_stack([np.interp(c[:, 0], h[:, 0], h[:, k]) for k in (1, 2, 3)])
    T_bf = np.array([make_T(Ri, ti) for Ri, ti in zip(R, t, strict=True)])
    T_board_cam = np.array([T_from_translation_quat_xyzw(r[1:4], r[4:8] / np.linalg.norm(r[4:8])) for r in c])
    return T_bf, T_board_cam


@dataclass(frozen=True)
class TabbCorners:
    """Tabb's Dataset 1 with corners (mm): ``T_bf`` (N, 4, 4), ``T_cb`` (N, 4, 4) by our PnP on ``corners`` (N arrays
    (48, 2) px, as detected) of ``object_points`` (48, 3) mm with Tabb's published camera ``intrinsics``; ``views``
    (N,) the image indices kept (the board found), and Tabb's reference ``X_ref`` (T_flange_cam), ``Y_ref``."""

    T_bf: NDArray[np.float64]
    T_cb: NDArray[np.float64]
    corners: list[NDArray[np.float64]]
    object_points: NDArray[np.float64]
    intrinsics: CameraIntrinsics
    views: NDArray[np.int64]
    X_ref: NDArray[np.float64]
    Y_ref: NDArray[np.float64]


def load_tabb_corners(root: Path | None = None) -> TabbCorners:
    """Tabb's 88 images (``root``: default ``../shared/data/tabb-rwhec-dataset1``) with their chessboard corners
    (8 x 6 inner, 28.5 mm), the camera matrix and distortion Tabb published (cali.txt, not re-estimated) and the
    robot poses of :func:`load_tabb`. The board's 8 x 6 corners repeat under a half turn, so of the two orders the
    one whose PnP pose lies nearer Tabb's own extrinsics for that image is kept. Raises ``FileNotFoundError`` when
    the images are absent."""
    d = (root or SHARED_DATA / "tabb-rwhec-dataset1") / "images"
    if not d.is_dir():
        raise FileNotFoundError(f"Tabb's images are not at {d}; see ../shared/data/README.md")
    T_bf, T_cb_tabb, X_ref, Y_ref = load_tabb()
    line = (DATA / "tabb-rwhec-dataset1" / "cali.txt").read_text().splitlines()[1].split()[1:]
    v = np.array(line, dtype=float)
    intr = CameraIntrinsics(v[:9].reshape(3, 3), 640, 480, v[21:26])
    board = Checkerboard(8, 6, 28.5)  # mm, as the robot poses
    keep, T_cb, corners = [], [], []
    for k in range(len(T_bf)):
        img = cv2.imread(str(d / f"image{k:02d}.png"))
        if img is None:
            raise FileNotFoundError(f"{d / f'image{k:02d}.png'} is missing or unreadable")
        try:
            det = detect_board(img, board)
        except BoardNotFoundError:
            continue
        c = det.corners
        flipped = c[::-1].copy()  # the half turn: corner i <-> 47 - i
        T = board_pose(intr, c, det.object_points)
        T_f = board_pose(intr, flipped, det.object_points)
        if pose_error(T_f, T_cb_tabb[k])[1] < pose_error(T, T_cb_tabb[k])[1]:
            c, T = flipped, T_f
        keep.append(k)
        T_cb.append(T)
        corners.append(c)
    idx = np.array(keep, dtype=np.int64)
    return TabbCorners(T_bf[idx], np.array(T_cb), corners, board.object_points(), intr, idx, X_ref, Y_ref)
