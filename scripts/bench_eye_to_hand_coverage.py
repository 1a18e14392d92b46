#!/usr/bin/env python
"""Are the fixed camera's error bars honest? 95 % coverage of ``T_base_cam``'s covariance, eye-to-hand and AX = ZB.

Each session: a board on the flange (``T_flange_board``) shown to a fixed camera 1.2 m away from --poses random
flange poses (rotations of 0.4 rad per axis about a mean pose, 8 cm of translation), the reported flange poses
carrying --robot-mm / --robot-deg of noise per axis (flange frame) and the measured board poses (camera frame)
--board-mm / --board-deg per axis (the stereo rig's board pose: a millimetre along the axes at 1.2 m). Solved by
``calib.handeye.calibrate_eye_to_hand`` ("refined", its covariance) and by ``calib.registration.register_stereo_axzb``
(OpenCV's Shah AX = ZB refined by the eye-to-hand noise-weighted steps, its default, and Shah's own with
``refine=False``, its covariance from ``calib.handeye.session_uncertainty``). Reported per noise level and
solver: the true error (RMS norm over sessions, mm / deg), the predicted 1 sigma (median RMS norm), the fraction of
per-axis errors (3 rotation + 3 translation, base frame) inside the 95 % interval (target 90-98 %), and the
fraction of sessions inside the 95 % ellipsoid (chi2, 6 dof).

    python scripts/bench_eye_to_hand_coverage.py                  # 3 levels x 200 sessions, 12 poses
    python scripts/bench_eye_to_hand_coverage.py --sessions 100 --poses 6 20
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from calib.handeye import SpreadLimits, calibrate_eye_to_hand
from calib.registration import register_stereo_axzb
from robots.frames import inv_T, make_T

T_BASE_CAM = make_T(Rotation.from_euler("xyz", [-120.0, 0.0, 90.0], degrees=True).as_matrix(), [1.6, 0.0, 0.9])
T_FLANGE_BOARD = make_T(np.diag([1.0, -1.0, -1.0]), [-0.12, 0.075, 0.01])
LEVELS = ((0.1, 0.01, 0.5, 0.05), (1.0, 0.02, 1.0, 0.1), (0.1, 0.005, 2.0, 0.2))  # robot mm, deg; board mm, deg


def _session(rng, n, robot_mm, robot_deg, board_mm, board_deg):
    R = Rotation.from_rotvec(rng.normal(0.0, 0.4, (n, 3))).as_matrix()
    T_bf = np.array([make_T(Ri, [0.5, 0.0, 0.5] + rng.normal(0.0, 0.08, 3)) for Ri in R])
    T_cb = inv_T(T_BASE_CAM) @ T_bf @ T_FLANGE_BOARD
    dR = Rotation.from_rotvec(rng.normal(0.0, np.radians(robot_deg), (n, 3))).as_matrix()
    T_rep = T_bf.copy()
    T_rep[:, :3, :3] = T_bf[:, :3, :3] @ dR
    T_rep[:, :3, 3] += np.einsum("nij,nj->ni", T_bf[:, :3, :3], rng.normal(0.0, robot_mm / 1e3, (n, 3)))  # flange frame
    eR = Rotation.from_rotvec(rng.normal(0.0, np.radians(board_deg), (n, 3))).as_matrix()
    T_meas = T_cb.copy()
    T_meas[:, :3, :3] = eR @ T_cb[:, :3, :3]
    T_meas[:, :3, 3] += rng.normal(0.0, board_mm / 1e3, (n, 3))
    return T_rep, T_meas


def _figures(errs, covs):
    e = np.array(errs)  # (S, 6): rot rad, trans m
    sig = np.array([np.sqrt(np.diag(c.cov)) for c in covs])
    d2 = [float(x @ np.linalg.solve(c.cov, x)) for x, c in zip(e, covs, strict=True)]
    true_mm = 1000 * np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1)))
    true_deg = np.degrees(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1))))
    return (true_mm, true_deg,
            np.median([c.trans_mm for c in covs]), np.median([c.rot_deg for c in covs]),
            100 * np.mean(np.abs(e) <= 1.96 * sig), 100 * np.mean(np.array(d2) <= chi2.ppf(0.95, 6)))  # fmt: skip


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sessions", type=int, default=200)
    p.add_argument("--poses", type=int, nargs="+", default=[12])
    args = p.parse_args()
    print("poses  robot mm/deg  board mm/deg  solver        true mm / deg     1 sigma mm / deg   axes in 95 %  "
          "sessions in 95 %  s/session")  # fmt: skip
    free = SpreadLimits(refuse=False)
    for n in args.poses:
        for level in LEVELS:
            rng = np.random.default_rng([n, *[int(1e3 * v) for v in level]])
            out = {"eye-to-hand": ([], []), "AX=ZB refined": ([], []), "AX=ZB shah": ([], [])}
            t = {k: 0.0 for k in out}
            for _ in range(args.sessions):
                T_bf, T_cb = _session(rng, n, *level)
                t0 = time.process_time()
                r = calibrate_eye_to_hand(T_bf, T_cb, "refined", motion=None, spread=free)
                t["eye-to-hand"] += time.process_time() - t0
                out["eye-to-hand"][0].append(r.covariance.error_of(r.T_base_cam, T_BASE_CAM))
                out["eye-to-hand"][1].append(r.covariance)
                t0 = time.process_time()
                a = register_stereo_axzb(T_bf, T_cb, spread=free)
                t["AX=ZB refined"] += time.process_time() - t0
                out["AX=ZB refined"][0].append(a.covariance.error_of(a.T_base_stereo, T_BASE_CAM))
                out["AX=ZB refined"][1].append(a.covariance)
                t0 = time.process_time()
                a = register_stereo_axzb(T_bf, T_cb, spread=free, refine=False)
                t["AX=ZB shah"] += time.process_time() - t0
                out["AX=ZB shah"][0].append(a.covariance.error_of(a.T_base_stereo, T_BASE_CAM))
                out["AX=ZB shah"][1].append(a.covariance)
            for k, (errs, covs) in out.items():
                f = _figures(errs, covs)
                print(f"{n:5d}  {level[0]:4.1f} / {level[1]:5.3f}  {level[2]:4.1f} / {level[3]:4.2f}  {k:13s}  "
                      f"{f[0]:7.3f} / {f[1]:.4f}   {f[2]:7.3f} / {f[3]:.4f}   {f[4]:10.1f}  {f[5]:15.1f}  "
                      f"{t[k] / args.sessions:8.3f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
