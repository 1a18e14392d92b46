"""Importable logic of the bench calibration scripts: pose planning, synthetic data, trials, and the
simulated-cell runs that ``scripts/demo.py`` calls.

Everything takes an explicit ``np.random.default_rng`` and returns frozen dataclasses. Lengths in metres.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calib.board import Board, Checkerboard
from calib.handeye import METHODS, HandEyeOptions, HandEyeResult, calibrate_hand_eye, tsai_lenz
from robots.camera import CameraIntrinsics
from robots.frames import inv_T, make_T, pose_error, translation_quat_xyzw

__all__ = [
    "SyntheticHandEye",
    "TrialStats",
    "look_at",
    "plan_view_poses",
    "project_board",
    "run_trials",
    "summarize_trials",
    "synthetic_eye_in_hand",
    "time_methods",
]

# Oleari et al. (MARIS), Table IV: standard deviation of the hand-eye translation over repeated calibrations.
PAPER_TABLE_IV_STD_MM = (0.22, 1.61, 3.44)


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0), roll: float = 0.0) -> NDArray:
    """``T_base_cam`` (4, 4) of a camera at ``eye`` (3,) m whose optical axis (z) points at ``target`` (3,),
    with image ``-y`` towards ``up`` and then rolled by ``roll`` rad about the optical axis."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z /= n
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking along `up`: any perpendicular will do
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z]) @ Rotation.from_rotvec([0.0, 0.0, roll]).as_matrix()
    return make_T(R, eye)


def plan_view_poses(
    T_base_board: ArrayLike,
    board_center: ArrayLike,
    n: int,
    rng: np.random.Generator,
    *,
    distance_m: tuple[float, float] = (0.3, 0.5),
    max_tilt_deg: float = 35.0,
    max_roll_deg: float = 40.0,
) -> NDArray[np.float64]:
    """``n`` camera poses ``T_base_cam`` (n, 4, 4) looking at the board from a spread of directions.

    Directions are spread over a cap of half-angle ``max_tilt_deg`` around the board normal on its printed
    side (a golden-angle spiral, jittered by ``rng``), distances uniform in ``distance_m``, and rolls about the
    optical axis uniform in ±``max_roll_deg``: both tilts and rolls so the motion axes are well spread.
    """
    Tb = np.asarray(T_base_board, dtype=np.float64)
    c_base = Tb[:3, :3] @ np.asarray(board_center, dtype=np.float64) + Tb[:3, 3]
    normal = -Tb[:3, 2]  # the board's z points into the board; the camera sits on the -z side
    a = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    out = np.empty((n, 4, 4))
    golden = np.pi * (3.0 - np.sqrt(5.0))
    for k in range(n):
        frac = (k + 0.5 + rng.uniform(-0.3, 0.3)) / n
        tilt = np.radians(max_tilt_deg) * np.sqrt(np.clip(frac, 0.0, 1.0))
        az = k * golden + rng.uniform(-0.2, 0.2)
        d = np.cos(tilt) * normal + np.sin(tilt) * (np.cos(az) * a + np.sin(az) * b)
        dist = rng.uniform(*distance_m)
        roll = np.radians(rng.uniform(-max_roll_deg, max_roll_deg))
        # image "up" along the board's -y keeps the view upright relative to the board before the roll
        out[k] = look_at(c_base + dist * d, c_base, up=-Tb[:3, 1], roll=roll)
    return out


def project_board(
    intr: CameraIntrinsics, T_cam_board: ArrayLike, P_board: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Pixels (N, 2) of board points (N, 3) through the full camera model, and which lie in front and inside."""
    T = np.asarray(T_cam_board, dtype=np.float64)
    P = np.asarray(P_board, dtype=np.float64)
    rv = cv2.Rodrigues(T[:3, :3])[0]
    uv, _ = cv2.projectPoints(P, rv, T[:3, 3].copy(), intr.K, intr.dist)
    uv = uv.reshape(-1, 2)
    z = P @ T[:3, :3].T[:, 2] + T[2, 3]
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] <= intr.width - 1) & (uv[:, 1] <= intr.height - 1)
    return uv, inside


def pnp(intr: CameraIntrinsics, corners: ArrayLike, P_board: ArrayLike) -> NDArray[np.float64]:
    """``T_cam_board`` (4, 4) from corners (N, 2) px and board points (N, 3) (iterative PnP, OpenCV)."""
    ok, rv, tv = cv2.solvePnP(
        np.asarray(P_board, dtype=np.float64), np.asarray(corners, dtype=np.float64), intr.K, intr.dist
    )
    if not ok:
        raise ValueError("solvePnP failed on the detected corners")
    return make_T(cv2.Rodrigues(rv)[0], tv.reshape(3))


@dataclass(frozen=True)
class SyntheticHandEye:
    """A synthetic eye-in-hand data set with its ground truth (all m / rad).

    ``T_base_tool`` (N, 4, 4) as the robot reports it (with repeatability noise), ``T_base_tool_true`` the
    actual flange poses, ``T_cam_target`` (N, 4, 4) from PnP on the noisy ``corners`` (N, M, 2) px.
    """

    T_base_tool: NDArray[np.float64]
    T_base_tool_true: NDArray[np.float64]
    T_cam_target: NDArray[np.float64]
    corners: NDArray[np.float64]
    object_points: NDArray[np.float64]
    intrinsics: CameraIntrinsics
    T_tool_cam: NDArray[np.float64]
    T_base_target: NDArray[np.float64]


DEFAULT_T_TOOL_CAM = make_T(
    Rotation.from_euler("xyz", [1.5, -2.0, 90.0], degrees=True).as_matrix(), [0.04, -0.03, 0.06]
)
DEFAULT_BOARD = Checkerboard(9, 6, 0.03)  # the simulated cell's board


def default_intrinsics() -> CameraIntrinsics:
    """A 640x480 camera with f = 600 px (56 deg horizontal field of view), no distortion, like the cell's."""
    f = 600.0
    return CameraIntrinsics(np.array([[f, 0.0, 319.5], [0.0, f, 239.5], [0.0, 0.0, 1.0]]), 640, 480)


def synthetic_eye_in_hand(
    n_poses: int,
    rng: np.random.Generator,
    *,
    corner_noise_px: float = 0.2,
    robot_noise_m: float = 1e-4,
    robot_noise_rad: float = 2e-5,
    T_tool_cam: ArrayLike | None = None,
    board: Checkerboard | None = None,
    intrinsics: CameraIntrinsics | None = None,
    T_base_target: ArrayLike | None = None,
) -> SyntheticHandEye:
    """Simulate an eye-in-hand calibration: camera views of a board planned by :func:`plan_view_poses`,
    corners projected with ``cv2.projectPoints`` plus Gaussian noise (``corner_noise_px`` per axis), board
    poses by PnP, robot poses reported with repeatability noise (``robot_noise_m`` per axis, rad)."""
    X = DEFAULT_T_TOOL_CAM if T_tool_cam is None else np.asarray(T_tool_cam, dtype=np.float64)
    board = board or DEFAULT_BOARD
    intr = intrinsics or default_intrinsics()
    if T_base_target is None:
        # board flat on the table in front of the robot, printed face up (board z points down)
        T_base_target = make_T(np.diag([1.0, -1.0, -1.0]), [0.45, 0.1, 0.02])
    Y = np.asarray(T_base_target, dtype=np.float64)
    P = board.object_points()
    center = P.mean(axis=0)
    T_base_cam = plan_view_poses(Y, center, n_poses, rng)
    Tg_true = T_base_cam @ inv_T(X)
    corners = np.empty((n_poses, len(P), 2))
    Tc = np.empty((n_poses, 4, 4))
    for k in range(n_poses):
        uv, _ = project_board(intr, inv_T(T_base_cam[k]) @ Y, P)
        corners[k] = uv + rng.normal(0.0, corner_noise_px, uv.shape)
        Tc[k] = pnp(intr, corners[k], P)
    dR = Rotation.from_rotvec(rng.normal(0.0, robot_noise_rad, (n_poses, 3))).as_matrix()
    Tg = Tg_true.copy()
    Tg[:, :3, :3] = Tg_true[:, :3, :3] @ dR
    Tg[:, :3, 3] += rng.normal(0.0, robot_noise_m, (n_poses, 3))
    return SyntheticHandEye(Tg, Tg_true, Tc, corners, P, intr, X, Y)


# ---------------------------------------------------------------------------------------------- trials
@dataclass(frozen=True)
class TrialStats:
    """Repeated calibrations: per trial translation (T, 3) m and quaternion (T, 4) x y z w of ``T_tool_cam``,
    errors against the truth (T,) m and rad."""

    translations: NDArray[np.float64]
    quaternions: NDArray[np.float64]
    trans_err: NDArray[np.float64]
    rot_err: NDArray[np.float64]
    method: str
    n_poses: int

    @property
    def mean_mm(self) -> NDArray[np.float64]:
        return self.translations.mean(axis=0) * 1000.0

    @property
    def std_mm(self) -> NDArray[np.float64]:
        return self.translations.std(axis=0, ddof=1) * 1000.0

    @property
    def q_mean_e3(self) -> NDArray[np.float64]:
        return self.quaternions[:, :3].mean(axis=0) * 1000.0

    @property
    def q_std_e3(self) -> NDArray[np.float64]:
        return self.quaternions[:, :3].std(axis=0, ddof=1) * 1000.0


def run_trials(
    n_trials: int,
    solve: Callable[[int, np.random.Generator], tuple[NDArray[np.float64], NDArray[np.float64]]],
    rng: np.random.Generator,
    *,
    method: str,
    n_poses: int,
    progress: bool = False,
) -> TrialStats:
    """Repeat ``solve(trial, rng) -> (T_tool_cam_estimate, T_tool_cam_true)`` and gather the statistics."""
    from tqdm import tqdm

    ts, qs, et, er = [], [], [], []
    q_ref = None
    for k in tqdm(range(n_trials), desc="trials", disable=not progress, file=None):
        T, T_true = solve(k, rng)
        t, q = translation_quat_xyzw(T)
        if q_ref is None:
            q_ref = q
        if q @ q_ref < 0:  # one hemisphere so the statistics of q are meaningful
            q = -q
        e_t, e_r = pose_error(T, T_true)
        ts.append(t)
        qs.append(q)
        et.append(e_t)
        er.append(e_r)
    return TrialStats(np.array(ts), np.array(qs), np.array(et), np.array(er), method, n_poses)


def synthetic_trial_solver(
    n_poses: int, method: str = "refined", *, use_corners: bool = True, **kwargs: float
) -> Callable[[int, np.random.Generator], tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """A ``solve`` for :func:`run_trials` on :func:`synthetic_eye_in_hand` data."""

    def solve(_: int, rng: np.random.Generator) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        d = synthetic_eye_in_hand(n_poses, rng, **kwargs)
        extra = {"corners": d.corners, "object_points": d.object_points, "intrinsics": d.intrinsics}
        r = calibrate_hand_eye(d.T_base_tool, d.T_cam_target, method, **(extra if use_corners else {}))
        return r.T_tool_cam, d.T_tool_cam

    return solve


def summarize_trials(stats: TrialStats, paper_std_mm: Sequence[float] = PAPER_TABLE_IV_STD_MM) -> str:
    """The Table IV analogue as markdown: mean and std of x, y, z (mm) and qx, qy, qz (x1e3), and the error
    against ground truth, next to the paper's standard deviations."""
    m, s = stats.mean_mm, stats.std_mm
    qm, qsd = stats.q_mean_e3, stats.q_std_e3
    n = len(stats.translations)
    lines = [
        f"Table IV analogue: {n} calibrations x {stats.n_poses} poses, method {stats.method}",
        "",
        "| | x (mm) | y (mm) | z (mm) | qx (x1e3) | qy (x1e3) | qz (x1e3) |",
        "|---|---|---|---|---|---|---|",
        f"| mean | {m[0]:.2f} | {m[1]:.2f} | {m[2]:.2f} | {qm[0]:.3f} | {qm[1]:.3f} | {qm[2]:.3f} |",
        f"| std (ours) | {s[0]:.3f} | {s[1]:.3f} | {s[2]:.3f} | {qsd[0]:.4f} | {qsd[1]:.4f} | {qsd[2]:.4f} |",
        f"| std (paper) | {paper_std_mm[0]:.2f} | {paper_std_mm[1]:.2f} | {paper_std_mm[2]:.2f} | | | |",
        f"| std ratio ours/paper | {s[0] / paper_std_mm[0]:.2f} | {s[1] / paper_std_mm[1]:.2f} | "
        f"{s[2] / paper_std_mm[2]:.2f} | | | |",
        "",
        f"error vs ground truth: translation mean {stats.trans_err.mean() * 1000:.3f} mm, "
        f"max {stats.trans_err.max() * 1000:.3f} mm; rotation mean {np.degrees(stats.rot_err.mean()):.4f} deg, "
        f"max {np.degrees(stats.rot_err.max()):.4f} deg",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------- timing
def time_methods(
    data: SyntheticHandEye, methods: Sequence[str] = METHODS, repeats: int = 3, with_corners: bool = True
) -> dict[str, float]:
    """Best-of-``repeats`` wall time (ms) per method on ``data``, plus "opencv-tsai" and "ours-tsai-raw"."""
    out: dict[str, float] = {}
    quiet = HandEyeOptions(check=False)

    def best(fn: Callable[[], object]) -> float:
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return min(ts) * 1000.0

    Tg, Tc = data.T_base_tool, data.T_cam_target
    out["opencv-tsai"] = best(
        lambda: cv2.calibrateHandEye(
            Tg[:, :3, :3].copy(),
            Tg[:, :3, 3].copy(),
            Tc[:, :3, :3].copy(),
            Tc[:, :3, 3].copy(),
            method=cv2.CALIB_HAND_EYE_TSAI,
        )
    )
    out["ours-tsai-raw"] = best(lambda: tsai_lenz(Tg, Tc))
    extra = {"corners": data.corners, "object_points": data.object_points, "intrinsics": data.intrinsics}
    for m in methods:
        out[m] = best(lambda m=m: calibrate_hand_eye(Tg, Tc, m, options=quiet))
        if m == "refined" and with_corners:
            out["refined+corners"] = best(lambda: calibrate_hand_eye(Tg, Tc, "refined", options=quiet, **extra))
    return out


def errors_vs_truth(result: HandEyeResult, truth: ArrayLike) -> tuple[float, float]:
    """(mm, deg) error of ``result.T_tool_cam`` against ``truth``."""
    e_t, e_r = pose_error(result.T_tool_cam, truth)
    return e_t * 1000.0, float(np.degrees(e_r))


__all__ += ["DEFAULT_BOARD", "DEFAULT_T_TOOL_CAM", "default_intrinsics", "errors_vs_truth", "pnp"]
_ = Board
