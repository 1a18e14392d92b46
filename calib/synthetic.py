"""Synthetic eye-in-hand data with known truth, a rehearsal of a real arm's session (systematic kinematic error, a
published camera matrix a few px off), the paper's Table IV trials, and solver timing (harness).

Everything takes an explicit ``np.random.default_rng`` and returns frozen dataclasses. Poses ``T_a_b`` (4, 4)
map points in b to a; lengths in metres, pixels ``(u, v)``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from calib.board import Checkerboard, board_pose
from calib.capture import plan_view_poses
from calib.handeye import METHODS, HandEyeResult, calibrate_hand_eye, tsai_lenz
from robots.camera import CameraIntrinsics
from robots.frames import inv_T, make_T, pose_error, translation_quat_xyzw
from robots.kinematics import ArmModel, UnreachableError
from robots.paper import PAPER_TABLE_IV_STD_MM
from robots.ur_models import T_BASELINK_DHBASE, DHParameters, dh_fk, ur_model

__all__ = [
    "DEFAULT_BOARD",
    "SYNTHETIC_T_FLANGE_CAM",
    "RealArmOptions",
    "SyntheticHandEye",
    "TrialStats",
    "default_intrinsics",
    "errors_vs_truth",
    "project_board",
    "run_trials",
    "summarize_trials",
    "synthetic_eye_in_hand",
    "synthetic_real_arm",
    "synthetic_trial_solver",
    "time_methods",
]

# The synthetic data's true camera mounting (a few cm off the flange, rotated 90 deg about its axis) and board.
SYNTHETIC_T_FLANGE_CAM = make_T(
    Rotation.from_euler("xyz", [1.5, -2.0, 90.0], degrees=True).as_matrix(), [0.04, -0.03, 0.06]
)
DEFAULT_BOARD = Checkerboard(9, 6, 0.03)  # 9x6 inner corners, 30 mm squares


def default_intrinsics() -> CameraIntrinsics:
    """A 640x480 camera with f = 600 px (56 deg horizontal field of view) and no distortion."""
    f = 600.0
    return CameraIntrinsics(np.array([[f, 0.0, 319.5], [0.0, f, 239.5], [0.0, 0.0, 1.0]]), 640, 480)


def project_board(
    intr: CameraIntrinsics, T_cam_board: ArrayLike, P_board: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Pixels (N, 2) of board points ``P_board`` (N, 3) m through the full camera model (``cv2.projectPoints``),
    and which (N,) lie in front of the camera and inside the image."""
    T = np.asarray(T_cam_board, dtype=np.float64)
    P = np.asarray(P_board, dtype=np.float64)
    rv = cv2.Rodrigues(T[:3, :3])[0]
    uv, _ = cv2.projectPoints(P, rv, T[:3, 3].copy(), intr.K, intr.dist)
    uv = uv.reshape(-1, 2)
    z = P @ T[:3, :3].T[:, 2] + T[2, 3]
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] <= intr.width - 1) & (uv[:, 1] <= intr.height - 1)
    return uv, inside


@dataclass(frozen=True)
class SyntheticHandEye:
    """A synthetic eye-in-hand data set with its ground truth (all m / rad).

    ``T_base_flange`` (N, 4, 4) as the robot reports it (with repeatability noise), ``T_base_flange_true`` the
    actual flange poses, ``T_cam_board`` (N, 4, 4) from PnP on the noisy ``corners`` (N, M, 2) px of the board
    points ``object_points`` (M, 3); the truth ``T_flange_cam`` and ``T_base_board`` (4, 4); ``joints`` (N, 6) rad
    the joint angles the arm reported with its poses, where the session had an arm (:func:`synthetic_real_arm`).
    """

    T_base_flange: NDArray[np.float64]
    T_base_flange_true: NDArray[np.float64]
    T_cam_board: NDArray[np.float64]
    corners: NDArray[np.float64]
    object_points: NDArray[np.float64]
    intrinsics: CameraIntrinsics
    T_flange_cam: NDArray[np.float64]
    T_base_board: NDArray[np.float64]
    joints: NDArray[np.float64] | None = None


def synthetic_eye_in_hand(
    n_poses: int,
    rng: np.random.Generator,
    *,
    corner_noise_px: float = 0.2,
    robot_noise_m: float = 1e-4,
    robot_noise_rad: float = 2e-5,
    T_flange_cam: ArrayLike | None = None,
    board: Checkerboard | None = None,
    intrinsics: CameraIntrinsics | None = None,
    T_base_board: ArrayLike | None = None,
) -> SyntheticHandEye:
    """Simulate an eye-in-hand calibration: camera views of a board planned by
    :func:`calib.capture.plan_view_poses`, corners projected with ``cv2.projectPoints`` plus Gaussian noise
    (``corner_noise_px`` per axis), board poses by PnP, robot poses reported with repeatability noise
    (``robot_noise_m`` per axis, ``robot_noise_rad`` per rotation-vector axis). Defaults:
    :data:`SYNTHETIC_T_FLANGE_CAM`, :data:`DEFAULT_BOARD`, :func:`default_intrinsics`, the board flat on the
    table in front of the robot."""
    X = SYNTHETIC_T_FLANGE_CAM if T_flange_cam is None else np.asarray(T_flange_cam, dtype=np.float64)
    board = board or DEFAULT_BOARD
    intr = intrinsics or default_intrinsics()
    if T_base_board is None:
        # board flat on the table in front of the robot, printed face up (board z points down)
        T_base_board = make_T(np.diag([1.0, -1.0, -1.0]), [0.45, 0.1, 0.02])
    Y = np.asarray(T_base_board, dtype=np.float64)
    P = board.object_points()
    center = P.mean(axis=0)
    T_base_cam = plan_view_poses(Y, center, n_poses, rng)
    T_base_flange_true = T_base_cam @ inv_T(X)
    corners = np.empty((n_poses, len(P), 2))
    T_cam_board = np.empty((n_poses, 4, 4))
    for k in range(n_poses):
        uv, _ = project_board(intr, inv_T(T_base_cam[k]) @ Y, P)
        corners[k] = uv + rng.normal(0.0, corner_noise_px, uv.shape)
        T_cam_board[k] = board_pose(intr, corners[k], P)
    dR = Rotation.from_rotvec(rng.normal(0.0, robot_noise_rad, (n_poses, 3))).as_matrix()
    T_base_flange = T_base_flange_true.copy()
    T_base_flange[:, :3, :3] = T_base_flange_true[:, :3, :3] @ dR
    T_base_flange[:, :3, 3] += rng.normal(0.0, robot_noise_m, (n_poses, 3))
    return SyntheticHandEye(T_base_flange, T_base_flange_true, T_cam_board, corners, P, intr, X, Y)


@dataclass(frozen=True)
class RealArmOptions:
    """How :func:`synthetic_real_arm` departs from an ideal session, each knob with its unit.

    The arm (a UR of ``robot_model``) reports its flange through the nominal DH table while it really moves
    through a table with joint offsets drawn with ``joint_offset_deg`` per joint and link lengths and offsets
    (``a``, ``d``) drawn with ``link_mm``: a systematic, pose-dependent error of the order of a real arm's absolute
    accuracy, not white noise. The camera is modelled by a published matrix: the true focal lengths and principal
    point moved by ``intrinsics_px`` (each drawn with that sigma), never re-estimated. Corners carry
    ``corner_noise_px`` per axis; the reported poses carry ``repeat_m`` / ``repeat_rad`` of white repeatability on
    top. ``joint_noise_deg``: white noise per joint and view in the joints the arm reports (its encoders' and
    servo's error), whose nominal FK is the reported pose: a per-view error ``J_i dq``, anisotropic and different at
    every view (0 leaves the joints exact).
    """

    robot_model: str = "ur5e"
    joint_offset_deg: float = 0.02  # deg per joint; with link_mm: ~1 mm / 0.05-0.1 deg absolute (the arm)
    link_mm: float = 0.4  # mm per a and d entry
    intrinsics_px: float = 3.0  # px per fx, fy, cx, cy ("a few px off" the true matrix)
    corner_noise_px: float = 0.3  # px per axis (0.2-0.5 px: a real chessboard detector)
    repeat_m: float = 2e-5  # m per axis (a UR's repeatability is 0.03-0.1 mm)
    repeat_rad: float = 1e-5  # rad per rotation-vector axis
    max_tilt_deg: float = 50.0  # deg: the views' spread (calib.capture.plan_view_poses); a lab's wide set
    max_roll_deg: float = 90.0  # deg
    joint_noise_deg: float = 0.0  # deg per joint; 0.057 (1e-3 rad) is a real arm's size


def synthetic_real_arm(
    n_poses: int,
    rng: np.random.Generator,
    options: RealArmOptions | None = None,
    *,
    T_flange_cam: ArrayLike | None = None,
    board: Checkerboard | None = None,
) -> tuple[SyntheticHandEye, NDArray[np.float64]]:
    """A rehearsal of a real eye-in-hand session (issue 16's independent set): ``n_poses`` views of a board by a
    UR whose kinematics are off (:class:`RealArmOptions`), seen through a camera whose published matrix is off.

    The views are planned as :func:`synthetic_eye_in_hand`'s, the joint angles by the nominal model's IK (views it
    cannot reach are planned again), the true flange poses by the perturbed DH table at those angles. Returns the
    session (``T_base_flange`` as reported, ``T_base_flange_true`` as it was, ``T_cam_board`` by PnP with the
    published matrix, ``intrinsics`` the published matrix, ``corners`` from the true camera, ``joints`` as reported:
    ``T_base_flange`` is their nominal FK before the repeatability) and the absolute pose error per view (n, 2):
    translation m and rotation rad of the reported flange against the true one.
    """
    opt = options or RealArmOptions()
    X = SYNTHETIC_T_FLANGE_CAM if T_flange_cam is None else np.asarray(T_flange_cam, dtype=np.float64)
    board = board or DEFAULT_BOARD
    spec = ur_model(opt.robot_model)
    arm = ArmModel.for_robot(opt.robot_model)
    dh = spec.dh
    true_dh = dh.plus(
        DHParameters(
            np.radians(rng.normal(0.0, opt.joint_offset_deg, 6)),
            np.where(dh.a != 0.0, rng.normal(0.0, opt.link_mm * 1e-3, 6), 0.0),
            rng.normal(0.0, opt.link_mm * 1e-3, 6),
            np.zeros(6),
        )
    )
    true_intr = default_intrinsics()
    K_pub = true_intr.K.copy()
    K_pub[[0, 1, 0, 1], [0, 1, 2, 2]] += rng.normal(0.0, opt.intrinsics_px, 4)
    published = CameraIntrinsics(K_pub, true_intr.width, true_intr.height)
    Y = make_T(np.diag([1.0, -1.0, -1.0]), [0.45, 0.1, 0.02])  # flat on the table in front of the robot
    P = board.object_points()
    T_bf, T_bf_true, T_cb, corners, joints = [], [], [], [], []
    q_near = arm.home
    while len(T_bf) < n_poses:
        for T_base_cam in plan_view_poses(
            Y, P.mean(axis=0), n_poses, rng, max_tilt_deg=opt.max_tilt_deg, max_roll_deg=opt.max_roll_deg
        ):
            if len(T_bf) == n_poses:
                break
            try:
                q = arm.ik(T_base_cam @ inv_T(X), q_near=q_near, rng=rng)
            except UnreachableError:
                continue  # plan another
            T_true = T_BASELINK_DHBASE @ dh_fk(true_dh, q)
            uv, inside = project_board(true_intr, inv_T(T_true @ X) @ Y, P)
            if not inside.all():
                continue
            c = uv + rng.normal(0.0, opt.corner_noise_px, uv.shape)
            q_rep = q + rng.normal(0.0, np.radians(opt.joint_noise_deg), 6) if opt.joint_noise_deg else q
            T_rep = T_BASELINK_DHBASE @ dh_fk(dh, q_rep)
            T_rep[:3, :3] = T_rep[:3, :3] @ Rotation.from_rotvec(rng.normal(0.0, opt.repeat_rad, 3)).as_matrix()
            T_rep[:3, 3] += rng.normal(0.0, opt.repeat_m, 3)
            T_bf.append(T_rep)
            T_bf_true.append(T_true)
            corners.append(c)
            T_cb.append(board_pose(published, c, P))
            joints.append(q_rep)
            q_near = q
    T_bf_a, T_true_a = np.array(T_bf), np.array(T_bf_true)
    err = np.array([pose_error(a, b) for a, b in zip(T_bf_a, T_true_a, strict=True)])
    data = SyntheticHandEye(
        T_bf_a, T_true_a, np.array(T_cb), np.array(corners), P, published, X, Y, np.array(joints)
    )  # fmt: skip
    return data, err


# ---------------------------------------------------------------------------------------------- trials
@dataclass(frozen=True)
class TrialStats:
    """Repeated calibrations: per trial translation (T, 3) m and quaternion (T, 4) x y z w of ``T_flange_cam``
    (one hemisphere), errors against the truth (T,) m and rad; the ``method`` and poses per trial."""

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


TrialSolver = Callable[[int, np.random.Generator], tuple[NDArray[np.float64], NDArray[np.float64]]]
"""``solve(trial, rng) -> (T_flange_cam estimate, T_flange_cam truth)``, both (4, 4)."""


def run_trials(
    n_trials: int,
    solve: TrialSolver,
    rng: np.random.Generator,
    *,
    method: str,
    n_poses: int,
    progress: bool = False,
) -> TrialStats:
    """Repeat ``solve(trial, rng) -> (T_flange_cam_estimate, T_flange_cam_true)`` and gather the statistics."""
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
    n_poses: int,
    method: str = "refined",
    *,
    use_corners: bool = True,
    corner_noise_px: float = 0.2,
    robot_noise_m: float = 1e-4,
    robot_noise_rad: float = 2e-5,
) -> TrialSolver:
    """A ``solve`` for :func:`run_trials`: :func:`calib.handeye.calibrate_hand_eye` on fresh
    :func:`synthetic_eye_in_hand` data (with its corners unless ``use_corners`` is False)."""

    def solve(_: int, rng: np.random.Generator) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        d = synthetic_eye_in_hand(
            n_poses, rng, corner_noise_px=corner_noise_px, robot_noise_m=robot_noise_m, robot_noise_rad=robot_noise_rad
        )
        r = calibrate_hand_eye(
            d.T_base_flange,
            d.T_cam_board,
            method,
            corners=list(d.corners) if use_corners else None,
            object_points=d.object_points if use_corners else None,
            intrinsics=d.intrinsics if use_corners else None,
        )
        return r.T_flange_cam, d.T_flange_cam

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
    """Median over ``repeats`` of the CPU time (ms, this thread: ``time.thread_time``, not the wall clock, which
    other processes on a loaded machine inflate) per method on ``data`` (motion checks off: the solvers alone),
    plus "opencv-tsai" (``cv2.calibrateHandEye``), "ours-tsai-raw" (:func:`calib.handeye.tsai_lenz`) and, with
    ``with_corners``, "refined+corners"."""
    out: dict[str, float] = {}

    def best(fn: Callable[[], object]) -> float:
        ts = []
        for _ in range(repeats):
            t0 = time.thread_time()
            fn()
            ts.append(time.thread_time() - t0)
        return float(np.median(ts)) * 1000.0

    T_base_flange, T_cam_board = data.T_base_flange, data.T_cam_board
    out["opencv-tsai"] = best(
        lambda: cv2.calibrateHandEye(
            T_base_flange[:, :3, :3].copy(),
            T_base_flange[:, :3, 3].copy(),
            T_cam_board[:, :3, :3].copy(),
            T_cam_board[:, :3, 3].copy(),
            method=cv2.CALIB_HAND_EYE_TSAI,
        )
    )
    out["ours-tsai-raw"] = best(lambda: tsai_lenz(T_base_flange, T_cam_board, motion=None))
    corners, objs, intr = list(data.corners), data.object_points, data.intrinsics
    for m in methods:
        out[m] = best(lambda m=m: calibrate_hand_eye(T_base_flange, T_cam_board, m, motion=None))
        if m == "refined" and with_corners:
            out["refined+corners"] = best(
                lambda: calibrate_hand_eye(
                    T_base_flange,
                    T_cam_board,
                    "refined",
                    corners=corners,
                    object_points=objs,
                    intrinsics=intr,
                    motion=None,
                )
            )
    return out


def errors_vs_truth(result: HandEyeResult, truth: ArrayLike) -> tuple[float, float]:
    """(mm, deg) error of ``result.T_flange_cam`` against ``truth`` (4, 4)."""
    e_t, e_r = pose_error(result.T_flange_cam, truth)
    return e_t * 1000.0, float(np.degrees(e_r))
