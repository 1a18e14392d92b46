"""Real hand-eye sets of the repository's test data, loaded as our frames: Tabb's Dataset 1 and the ETH-ASL
robot-arm pose streams (harness: for tests and benches, not for the library).

Convention: ``T_bf`` = ``T_base_flange`` (N, 4, 4), ``T_cb`` = ``T_cam_board`` (N, 4, 4). Each set's SOURCE.md (in
``tests/data/<set>``) says where it comes from and what its files hold.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from robots.frames import T_from_translation_quat_xyzw, inv_T, make_T

__all__ = ["DATA", "load_ethz", "load_tabb", "orthonormal"]

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"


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
