"""Mono and stereo camera calibration, rectification, ROS ``camera_info`` YAML and OpenCV file reading.

Conventions (README, "Conventions"): camera axes x right, y down, z forward; pixels ``(u, v)`` =
(column, row); lengths in metres (or whatever unit the board's square is given in: intrinsics are
unit-free, extrinsics come out in the board's unit). ``T_right_left`` maps points in the LEFT camera frame
to the RIGHT camera frame (OpenCV ``stereoCalibrate``'s ``R, T``: ``x_r = R x_l + T``); the stereo frame
is the left camera.

The models are Zhang's (2000) pinhole + Brown-Conrady distortion as implemented by OpenCV's
``calibrateCamera`` / ``stereoCalibrate``; this module adds per-view error reporting, outlier-view
rejection and the file formats.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from calib.board import Board, BoardNotFoundError, BoardOptions, board_pose, detect_board
from robots.camera import CameraIntrinsics
from robots.frames import inv_T, make_T
from robots.io import atomic_write_text, dump_yaml, read_filestorage
from robots.ros_names import check_camera_name

__all__ = [
    "CalibrationOptions",
    "CameraCalibration",
    "CameraInfo",
    "Rectification",
    "StereoCalibration",
    "StereoCalibrationResult",
    "calibrate_camera",
    "calibrate_camera_from_images",
    "calibrate_stereo",
    "calibrate_stereo_from_images",
    "load_camera_info",
    "load_intrinsics_filestorage",
    "load_stereo_camera_info",
    "read_camera_info",
    "rectify_stereo",
    "save_camera_info",
    "save_stereo_camera_info",
]


# --------------------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class StereoCalibration:
    """A calibrated stereo pair. ``T_right_left`` (4, 4) maps left-camera points to the right camera frame."""

    left: CameraIntrinsics
    right: CameraIntrinsics
    T_right_left: NDArray[np.float64]
    rms: float = float("nan")

    @property
    def baseline(self) -> float:
        """Distance between the optical centres (the board's unit, normally m)."""
        return float(np.linalg.norm(self.T_right_left[:3, 3]))


@dataclass(frozen=True)
class Rectification:
    """``cv2.stereoRectify`` output plus the remap tables.

    ``R1``/``R2`` (3, 3) rotate the left/right camera frames into the rectified frames; ``P1``/``P2`` (3, 4) are
    the rectified projections (``P2[0, 3] = -f B``); ``Q`` (4, 4) maps ``(u, v, disparity, 1)`` to 3-D in the
    rectified left frame; ``size`` is ``(width, height)``; ``maps = ((map1x, map1y), (map2x, map2y))``
    float32 tables for ``cv2.remap``.
    """

    R1: NDArray[np.float64]
    R2: NDArray[np.float64]
    P1: NDArray[np.float64]
    P2: NDArray[np.float64]
    Q: NDArray[np.float64]
    size: tuple[int, int]
    maps: tuple[tuple[NDArray[np.float32], NDArray[np.float32]], tuple[NDArray[np.float32], NDArray[np.float32]]]
    roi_left: tuple[int, int, int, int] = (0, 0, 0, 0)
    roi_right: tuple[int, int, int, int] = (0, 0, 0, 0)

    def remap(self, left: NDArray, right: NDArray) -> tuple[NDArray, NDArray]:
        """Rectify a raw image pair (same size as the calibration)."""
        (l1, l2), (r1, r2) = self.maps
        return (
            cv2.remap(left, l1, l2, cv2.INTER_LINEAR),
            cv2.remap(right, r1, r2, cv2.INTER_LINEAR),
        )


@dataclass(frozen=True)
class CalibrationOptions:
    """Tunables of :func:`calibrate_camera`.

    Views whose RMS reprojection error exceeds ``max(reject_factor * median, reject_min_px)`` are dropped and
    the calibration repeated (at most ``max_rejection_rounds`` times, never below ``min_views``).
    ``flags`` are OpenCV's ``calibrateCamera`` flags (0 = 5 distortion terms, principal point free).
    """

    flags: int = 0
    reject_outliers: bool = True
    reject_factor: float = 3.0
    reject_min_px: float = 1.0
    max_rejection_rounds: int = 3
    min_views: int = 4
    criteria: tuple[int, int, float] = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@dataclass(frozen=True)
class CameraCalibration:
    """Result of :func:`calibrate_camera`.

    ``rms`` px over the kept views; ``per_view_rms`` (V,) px for every input view (rejected ones included, from
    the final intrinsics with a per-view PnP); ``T_cam_board`` (V, 4, 4) board poses (NaN where PnP failed);
    ``used`` / ``rejected``: indices into the input views.
    """

    intrinsics: CameraIntrinsics
    rms: float
    per_view_rms: NDArray[np.float64]
    T_cam_board: NDArray[np.float64]
    used: tuple[int, ...]
    rejected: tuple[int, ...]
    std_intrinsics: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class StereoCalibrationResult:
    """Result of :func:`calibrate_stereo`: the calibration, per-view RMS (V, 2) px (left, right) and views used."""

    stereo: StereoCalibration
    per_view_rms: NDArray[np.float64]
    used: tuple[int, ...]
    left: CameraCalibration | None = None
    right: CameraCalibration | None = None


# ----------------------------------------------------------------------------------------- mono calibration
def _check_views(
    image_points: Sequence[ArrayLike], object_points: Sequence[ArrayLike]
) -> tuple[list[NDArray[np.float32]], list[NDArray[np.float32]]]:
    if len(image_points) != len(object_points):
        raise ValueError(f"got {len(image_points)} image-point views but {len(object_points)} object-point views")
    ips, ops = [], []
    for k, (ip, op) in enumerate(zip(image_points, object_points, strict=True)):
        ip = np.asarray(ip, dtype=np.float64).reshape(-1, 2)
        op = np.asarray(op, dtype=np.float64).reshape(-1, 3)
        if len(ip) != len(op):
            raise ValueError(f"view {k}: {len(ip)} image points but {len(op)} object points")
        if len(ip) < 6:
            raise ValueError(f"view {k}: only {len(ip)} points; a view needs at least 6 board corners")
        ips.append(ip.astype(np.float32).reshape(-1, 1, 2))
        ops.append(op.astype(np.float32).reshape(-1, 1, 3))
    return ips, ops


def _view_rms(
    ip: NDArray, op: NDArray, K: NDArray, dist: NDArray, rvec: NDArray | None = None, tvec: NDArray | None = None
) -> tuple[float, NDArray[np.float64]]:
    """RMS reprojection error (px) of one view and its pose T_cam_board; PnP when no pose is given."""
    if rvec is None or tvec is None:
        try:
            T = board_pose(CameraIntrinsics(K, 1, 1, dist), ip.reshape(-1, 2), op.reshape(-1, 3))
        except (ValueError, cv2.error):
            return float("nan"), np.full((4, 4), np.nan)
        rvec, tvec = cv2.Rodrigues(T[:3, :3])[0], T[:3, 3].reshape(3, 1)
    proj, _ = cv2.projectPoints(op, rvec, tvec, K, dist)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - ip.reshape(-1, 2)) ** 2, axis=1))))
    return err, make_T(cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0], np.asarray(tvec).reshape(3))


def calibrate_camera(
    image_points: Sequence[ArrayLike],
    object_points: Sequence[ArrayLike],
    image_size: tuple[int, int],
    options: CalibrationOptions | None = None,
) -> CameraCalibration:
    """Intrinsic calibration (Zhang 2000, OpenCV ``calibrateCamera``) with outlier-view rejection.

    ``image_points``: V arrays (N_v, 2) px; ``object_points``: V arrays (N_v, 3) in the board frame (m);
    ``image_size`` = (width, height) px. Raises ``ValueError`` with fewer than ``min_views`` views.
    """
    opts = options or CalibrationOptions()
    ips, ops = _check_views(image_points, object_points)
    w, h = int(image_size[0]), int(image_size[1])
    if len(ips) < max(3, opts.min_views):
        raise ValueError(
            f"{len(ips)} views given; intrinsic calibration needs at least {max(3, opts.min_views)} views of the "
            "board at different tilts (±30-45°) covering the whole image"
        )
    used = list(range(len(ips)))
    rejected: list[int] = []
    for round_ in range(opts.max_rejection_rounds + 1):
        rms, K, dist, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
            [ops[i] for i in used], [ips[i] for i in used], (w, h), None, None, flags=opts.flags, criteria=opts.criteria
        )
        per_view = per_view.reshape(-1)
        if not opts.reject_outliers or round_ == opts.max_rejection_rounds:
            break
        thresh = max(opts.reject_factor * float(np.median(per_view)), opts.reject_min_px)
        bad = [used[k] for k in np.flatnonzero(per_view > thresh)]
        if not bad or len(used) - len(bad) < opts.min_views:
            break
        rejected.extend(bad)
        used = [i for i in used if i not in bad]
    dist = np.asarray(dist, dtype=np.float64).reshape(-1)
    intr = CameraIntrinsics(np.asarray(K, dtype=np.float64), w, h, dist)
    per_view_all = np.full(len(ips), np.nan)
    T_all = np.full((len(ips), 4, 4), np.nan)
    for k, i in enumerate(used):
        per_view_all[i], T_all[i] = _view_rms(ips[i], ops[i], intr.K, dist, rvecs[k], tvecs[k])
    for i in rejected:
        per_view_all[i], T_all[i] = _view_rms(ips[i], ops[i], intr.K, dist)
    return CameraCalibration(
        intr, float(rms), per_view_all, T_all, tuple(used), tuple(sorted(rejected)), np.asarray(std_in).reshape(-1)
    )


def _detect_all(
    images: Sequence[NDArray], board: Board, detect_options: BoardOptions | None
) -> tuple[list[int], list[NDArray], list[NDArray]]:
    idx, ips, ops = [], [], []
    for k, img in enumerate(images):
        try:
            d = detect_board(img, board, detect_options)
        except BoardNotFoundError:
            continue
        idx.append(k)
        ips.append(d.corners)
        ops.append(d.object_points)
    return idx, ips, ops


def calibrate_camera_from_images(
    images: Sequence[NDArray],
    board: Board,
    options: CalibrationOptions | None = None,
    detect_options: BoardOptions | None = None,
) -> tuple[CameraCalibration, list[int]]:
    """Detect ``board`` in every image and calibrate; returns the calibration and the indices of images used
    (``result.used`` indexes into that list)."""
    if not images:
        raise ValueError("no images given")
    h, w = np.asarray(images[0]).shape[:2]
    idx, ips, ops = _detect_all(images, board, detect_options)
    if len(idx) < 3:
        raise ValueError(f"board found in only {len(idx)} of {len(images)} images; need at least 3 (better 10-20)")
    return calibrate_camera(ips, ops, (w, h), options), idx


# --------------------------------------------------------------------------------------- stereo calibration
def calibrate_stereo(
    left_points: Sequence[ArrayLike],
    right_points: Sequence[ArrayLike],
    object_points: Sequence[ArrayLike],
    image_size: tuple[int, int],
    left: CameraIntrinsics | None = None,
    right: CameraIntrinsics | None = None,
    *,
    fix_intrinsics: bool = True,
    options: CalibrationOptions | None = None,
) -> StereoCalibrationResult:
    """Stereo extrinsics (OpenCV ``stereoCalibrate``): ``T_right_left`` and the joint RMS (px).

    Views are (N_v, 2) px in each camera for the same board corners (N_v, 3). Without given intrinsics each
    camera is first calibrated alone (:func:`calibrate_camera`, outlier views rejected in either camera are
    dropped for both). ``fix_intrinsics`` keeps them fixed, as OpenCV's ``stereo_calib`` sample does after
    mono calibration.
    """
    opts = options or CalibrationOptions()
    ipl, ops = _check_views(left_points, object_points)
    ipr, _ = _check_views(right_points, object_points)
    cal_l = cal_r = None
    used = list(range(len(ops)))
    if left is None or right is None:
        cal_l = calibrate_camera(ipl, ops, image_size, opts)
        cal_r = calibrate_camera(ipr, ops, image_size, opts)
        left, right = cal_l.intrinsics, cal_r.intrinsics
        used = [i for i in used if i in cal_l.used and i in cal_r.used]
    if len(used) < 1:
        raise ValueError("no view is usable in both cameras")
    flags = cv2.CALIB_FIX_INTRINSIC if fix_intrinsics else cv2.CALIB_USE_INTRINSIC_GUESS
    rms, K1, d1, K2, d2, R, T, _, _, _, _, per_view = cv2.stereoCalibrateExtended(
        [ops[i] for i in used],
        [ipl[i] for i in used],
        [ipr[i] for i in used],
        left.K.copy(),
        left.dist.copy(),
        right.K.copy(),
        right.dist.copy(),
        (int(image_size[0]), int(image_size[1])),
        np.eye(3),
        np.zeros(3),
        flags=flags,
        criteria=opts.criteria,
    )
    w, h = int(image_size[0]), int(image_size[1])
    st = StereoCalibration(
        CameraIntrinsics(K1, w, h, np.asarray(d1).reshape(-1)),
        CameraIntrinsics(K2, w, h, np.asarray(d2).reshape(-1)),
        make_T(R, np.asarray(T).reshape(3)),
        float(rms),
    )
    return StereoCalibrationResult(st, np.asarray(per_view, dtype=np.float64).reshape(-1, 2), tuple(used), cal_l, cal_r)


def calibrate_stereo_from_images(
    left_images: Sequence[NDArray],
    right_images: Sequence[NDArray],
    board: Board,
    options: CalibrationOptions | None = None,
    detect_options: BoardOptions | None = None,
) -> tuple[StereoCalibrationResult, list[int]]:
    """Detect the board in every pair (kept only where both images show all of it) and calibrate the pair.

    Returns the result and the indices of the pairs used for the mono calibrations (``result.used``
    indexes into that list). ChArUco views are matched by corner id.
    """
    if len(left_images) != len(right_images):
        raise ValueError(f"{len(left_images)} left images but {len(right_images)} right images")
    if not left_images:
        raise ValueError("no images given")
    h, w = np.asarray(left_images[0]).shape[:2]
    idx, ipl, ipr, ops = [], [], [], []
    for k, (li, ri) in enumerate(zip(left_images, right_images, strict=True)):
        try:
            dl = detect_board(li, board, detect_options)
            dr = detect_board(ri, board, detect_options)
        except BoardNotFoundError:
            continue
        common, il, ir = np.intersect1d(dl.ids, dr.ids, return_indices=True)
        if len(common) < 6:
            continue
        idx.append(k)
        ipl.append(dl.corners[il])
        ipr.append(dr.corners[ir])
        ops.append(dl.object_points[il])
    if len(idx) < 3:
        raise ValueError(f"board found in both images of only {len(idx)} pairs; need at least 3 (better 10-20)")
    return calibrate_stereo(ipl, ipr, ops, (w, h), options=options), idx


def rectify_stereo(stereo: StereoCalibration, alpha: float = 0.0) -> Rectification:
    """Bouguet rectification (OpenCV ``stereoRectify``, zero disparity at infinity) and remap tables.

    ``alpha`` 0 crops to valid pixels only, 1 keeps every source pixel (black borders).
    """
    L, Rr = stereo.left, stereo.right
    if L.size != Rr.size:
        raise ValueError(f"left and right image sizes differ ({L.size} vs {Rr.size}); rectification needs one size")
    T = np.asarray(stereo.T_right_left, dtype=np.float64)
    R, t = T[:3, :3].copy(), T[:3, 3].reshape(3, 1).copy()
    R1, R2, P1, P2, Q, roi1, roi2 = cv2.stereoRectify(
        L.K, L.dist, Rr.K, Rr.dist, L.size, R, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha
    )
    m1 = cv2.initUndistortRectifyMap(L.K, L.dist, R1, P1, L.size, cv2.CV_32FC1)
    m2 = cv2.initUndistortRectifyMap(Rr.K, Rr.dist, R2, P2, Rr.size, cv2.CV_32FC1)
    return Rectification(R1, R2, P1, P2, Q, L.size, (m1, m2), tuple(int(x) for x in roi1), tuple(int(x) for x in roi2))


# ------------------------------------------------------------------------------------------------ files
@dataclass(frozen=True)
class CameraInfo:
    """A ROS ``sensor_msgs/CameraInfo`` YAML: intrinsics plus rectification ``R`` (3, 3) and projection ``P`` (3, 4)."""

    intrinsics: CameraIntrinsics
    name: str
    R: NDArray[np.float64]
    P: NDArray[np.float64]


def _mat(rows: int, cols: int, data: ArrayLike) -> dict[str, Any]:
    return {"rows": rows, "cols": cols, "data": [float(x) for x in np.asarray(data, dtype=np.float64).ravel()]}


def save_camera_info(
    path: str | os.PathLike,
    intr: CameraIntrinsics,
    name: str,
    R: ArrayLike | None = None,
    P: ArrayLike | None = None,
) -> Path:
    """Write ROS ``camera_info`` YAML (camera_calibration_parsers layout), atomically.

    Mono: ``R`` = I and ``P`` = [K | 0]. Stereo: pass the rectification ``R`` and ``P`` of this camera. ``name``:
    letters, digits and ``_`` (``camera_info_manager`` refuses others: ``ValueError``).
    """
    check_camera_name(name)
    K = intr.K
    dist = intr.dist
    model = "plumb_bob" if len(dist) <= 5 else "rational_polynomial"
    if len(dist) < 5:
        dist = np.concatenate([dist, np.zeros(5 - len(dist))])
    R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    P = np.column_stack([K, np.zeros(3)]) if P is None else np.asarray(P, dtype=np.float64)
    if R.shape != (3, 3) or P.shape != (3, 4):
        raise ValueError(f"expected R (3, 3) and P (3, 4), got {R.shape} and {P.shape}")
    doc = {
        "image_width": int(intr.width),
        "image_height": int(intr.height),
        "camera_name": str(name),
        "camera_matrix": _mat(3, 3, K),
        "distortion_model": model,
        "distortion_coefficients": _mat(1, len(dist), dist),
        "rectification_matrix": _mat(3, 3, R),
        "projection_matrix": _mat(3, 4, P),
    }
    return atomic_write_text(path, dump_yaml(doc))  # FileStorage-compatible YAML


def save_stereo_camera_info(
    directory: str | os.PathLike, stereo: StereoCalibration, name: str = "stereo", alpha: float = 0.0
) -> tuple[Path, Path]:
    """Write ``left.yaml`` and ``right.yaml`` camera_info files (with rectification ``R``/``P``) into ``directory``."""
    rect = rectify_stereo(stereo, alpha)
    d = Path(directory)
    return (
        save_camera_info(d / "left.yaml", stereo.left, f"{name}_left", rect.R1, rect.P1),
        save_camera_info(d / "right.yaml", stereo.right, f"{name}_right", rect.R2, rect.P2),
    )


def load_stereo_camera_info(directory: str | os.PathLike) -> StereoCalibration:
    """A :class:`StereoCalibration` from ``left.yaml`` and ``right.yaml`` ROS camera_info files (with R, P).

    The rectified frames differ by the baseline along x: ``p_rect2 = p_rect1 + (Tx, 0, 0)`` with
    ``Tx = P2[0, 3] / P2[0, 0]``, so ``T_right_left = [R2^T R1 | R2^T (Tx, 0, 0)]``.
    """
    d = Path(directory)
    li, ri = read_camera_info(d / "left.yaml"), read_camera_info(d / "right.yaml")
    if abs(ri.P[0, 3]) < 1e-12:
        raise ValueError(f"{d / 'right.yaml'}: projection matrix has no baseline (P[0, 3] = 0); not a stereo pair")
    tx = ri.P[0, 3] / ri.P[0, 0]
    R = ri.R.T @ li.R
    t = ri.R.T @ np.array([tx, 0.0, 0.0])
    U, _, Vt = np.linalg.svd(R)
    return StereoCalibration(li.intrinsics, ri.intrinsics, make_T(U @ Vt, t))


def read_camera_info(path: str | os.PathLike) -> CameraInfo:
    """Read a ROS ``camera_info`` YAML file (intrinsics, name, ``R``, ``P``)."""
    p = Path(path)
    try:
        with open(p, encoding="utf-8") as f:
            doc = yaml.safe_load(f)
        K = np.asarray(doc["camera_matrix"]["data"], dtype=np.float64).reshape(3, 3)
        dist = np.asarray(doc["distortion_coefficients"]["data"], dtype=np.float64).reshape(-1)
        w, h = int(doc["image_width"]), int(doc["image_height"])
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError) as e:
        raise ValueError(
            f"{p}: not a ROS camera_info YAML (needs image_width, image_height, camera_matrix, "
            f"distortion_coefficients): {e}"
        ) from None
    try:
        R_data = doc.get("rectification_matrix", {}).get("data", np.eye(3).ravel())
        R = np.asarray(R_data, dtype=np.float64).reshape(3, 3)
        P_default = np.column_stack([K, np.zeros(3)]).ravel()
        P = np.asarray(doc.get("projection_matrix", {}).get("data", P_default), dtype=np.float64).reshape(3, 4)
        return CameraInfo(CameraIntrinsics(K, w, h, dist), str(doc.get("camera_name", "")), R, P)
    except (AttributeError, TypeError, ValueError) as e:
        raise ValueError(f"{p}: not a usable camera_info: {e}") from None


def load_camera_info(path: str | os.PathLike) -> CameraIntrinsics:
    """The intrinsics of a ROS ``camera_info`` YAML file."""
    return read_camera_info(path).intrinsics


_K_KEYS = ("camera_matrix", "cameraMatrix", "K", "M", "M1", "intrinsic_matrix")
_D_KEYS = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "D1", "distortion")


def load_intrinsics_filestorage(
    path: str | os.PathLike, *, K_key: str | None = None, dist_key: str | None = None
) -> CameraIntrinsics:
    """Intrinsics from an OpenCV ``FileStorage`` YAML/XML (e.g. the output of OpenCV's calibration sample).

    Looks for the usual key names (``camera_matrix``/``K``/``M1``, ``distortion_coefficients``/``D``/``D1``)
    unless given, and ``image_width``/``image_height`` (or ``imageSize``/``image_size``).
    """
    doc = read_filestorage(path)

    def pick(keys: Sequence[str], given: str | None, what: str) -> NDArray:
        for k in (given,) if given else keys:
            v = doc.get(k)
            if isinstance(v, np.ndarray):
                return v
        raise ValueError(f"{path}: no {what} matrix (looked for {list((given,) if given else keys)}; has {list(doc)})")

    K = pick(_K_KEYS, K_key, "camera").reshape(3, 3)
    dist = pick(_D_KEYS, dist_key, "distortion").reshape(-1)
    if "image_width" in doc and "image_height" in doc:
        w, h = int(doc["image_width"]), int(doc["image_height"])
    else:
        size = doc.get("imageSize", doc.get("image_size"))
        if size is None:
            raise ValueError(f"{path}: no image size (image_width/image_height or imageSize)")
        w, h = (int(x) for x in np.asarray(size).ravel()[:2])
    return CameraIntrinsics(K, w, h, dist)


def stereo_from_opencv_extrinsics(
    left: CameraIntrinsics, right: CameraIntrinsics, R: ArrayLike, T: ArrayLike, rms: float = float("nan")
) -> StereoCalibration:
    """Build a :class:`StereoCalibration` from OpenCV's ``R, T`` (left -> right), e.g. read from extrinsics.yml."""
    return StereoCalibration(left, right, make_T(np.asarray(R).reshape(3, 3), np.asarray(T).reshape(3)), rms)


def T_left_right(stereo: StereoCalibration) -> NDArray[np.float64]:
    """Pose of the right camera in the left (stereo) frame."""
    return inv_T(stereo.T_right_left)
