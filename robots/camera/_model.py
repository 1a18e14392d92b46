"""The camera model (pinhole intrinsics, projection) and the interface every camera implements.

Camera axes: x right, y down, z forward (OpenCV). Pixels are ``(u, v)`` = (column, row); image
arrays are indexed ``[row, col]``. Distortion follows OpenCV's ``(k1, k2, p1, p2[, k3])``
(README, "Conventions").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.check import check_K

__all__ = [
    "Camera",
    "CameraError",
    "CameraIntrinsics",
    "Frame",
    "StereoCamera",
    "StereoFrame",
    "close_camera",
    "project_points",
]


_DIST_SIZES = (0, 4, 5, 8, 12, 14)  # OpenCV's distortion models (0: none)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics: ``K`` (3, 3), distortion (5,) in OpenCV order, image size in pixels.

    Raises ``ValueError`` naming the field: ``K`` not a finite pinhole matrix with ``fx, fy > 0``
    (:func:`robots.check.check_K`), a size that is not a positive integer, or a distortion vector of another
    length than OpenCV's 4, 5, 8, 12 or 14 (or with NaN).
    """

    K: NDArray[np.float64]
    width: int
    height: int
    dist: NDArray[np.float64] = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", check_K(self.K, "K"))
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"{name} must be a positive image size in pixels, got {v!r}")
            object.__setattr__(self, name, int(v))
        dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if dist.size not in _DIST_SIZES or not np.all(np.isfinite(dist)):
            raise ValueError(
                f"dist must be 4, 5, 8, 12 or 14 finite OpenCV distortion coefficients (k1, k2, p1, p2[, k3, ...]), "
                f"got {dist.size}: {dist.tolist()!r}"
            )
        object.__setattr__(self, "dist", dist)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)``, the order OpenCV's functions take."""
        return (self.width, self.height)


def project_points(intrinsics: CameraIntrinsics, P_cam: ArrayLike) -> NDArray[np.float64]:
    """Project points ``P_cam`` (N, 3) in the camera frame (m) to pixels ``(u, v)`` (N, 2).

    Pinhole model plus OpenCV's distortion (``cv2.projectPoints``), so the pixels agree with what
    ``cv2.undistortPoints`` and the calibration functions assume. Points must be in front (z > 0).
    """
    P = np.asarray(P_cam, dtype=np.float64).reshape(-1, 3)
    if P.size and np.any(P[:, 2] <= 0):
        raise ValueError("project_points: every point must be in front of the camera (z > 0 in the camera frame)")
    if P.shape[0] == 0:
        return np.zeros((0, 2))
    uv, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), intrinsics.K, intrinsics.dist)
    return uv.reshape(-1, 2)


@dataclass(frozen=True)
class Frame:
    """One picture: ``image`` (H, W, 3) uint8 BGR and its capture ``timestamp`` (s, see :class:`Camera`)."""

    image: NDArray[np.uint8]
    timestamp: float


@dataclass(frozen=True)
class StereoFrame:
    """A stereo pair: ``left`` and ``right`` frames; ``timestamp`` is the left exposure (s).

    ``right.timestamp`` may differ from ``left.timestamp`` when the pair is not hardware-synchronized.
    """

    left: Frame
    right: Frame
    timestamp: float


class CameraError(RuntimeError):
    """A camera that cannot be opened, does not deliver what was asked, or stopped delivering pictures."""


@runtime_checkable
class Camera(Protocol):
    """What every camera gives: its intrinsics and fresh pictures.

    Contract
    --------
    ``intrinsics``
        The :class:`CameraIntrinsics` of the pictures ``grab`` returns (from a calibration; a camera
        never changes its image size behind the caller's back).
    ``grab() -> Frame``
        A picture CAPTURED AFTER THE CALL STARTED, never one buffered earlier: a caller that stops the
        arm, waits for it to settle and then calls ``grab()`` gets a picture of the settled arm (the
        settle time is the caller's business; see ``calib.capture.capture``). ``Frame.timestamp`` is the
        capture time in seconds on ``time.monotonic()``'s clock for real cameras (and for the
        simulator's driven cameras, ``robots.sim.driven_camera``); the simulated cell's own cameras use
        the simulator's clock (``SimArm.time``), which stands in for it. Raises :class:`CameraError`
        when no picture comes.
    ``close()`` (when the camera holds a device)
        Releases it; safe to call twice. Cameras that hold nothing (the simulator's) need not have it:
        call :func:`close_camera`, which closes any camera.
    """

    @property
    def intrinsics(self) -> CameraIntrinsics: ...

    def grab(self) -> Frame:
        """Take one picture captured after this call started; raise :class:`CameraError` when none comes."""
        ...


@runtime_checkable
class StereoCamera(Protocol):
    """What every stereo camera gives: the intrinsics of both cameras and synchronized-as-possible pairs.

    The contract of :class:`Camera` holds for each half: both pictures are captured after ``grab()``
    started, each ``Frame.timestamp`` is its capture time (the same for a hardware-synchronized or a
    side-by-side device), and ``close()`` is there when the pair holds a device. The pair's extrinsics
    (``T_right_left``) come from a stereo calibration, not from the camera.
    """

    @property
    def left_intrinsics(self) -> CameraIntrinsics: ...

    @property
    def right_intrinsics(self) -> CameraIntrinsics: ...

    def grab(self) -> StereoFrame:
        """Take one pair captured after this call started; raise :class:`CameraError` when none comes."""
        ...


def close_camera(camera: object) -> None:
    """Close ``camera`` (a :class:`Camera` or :class:`StereoCamera`) if it has a ``close()``; else do nothing."""
    close = getattr(camera, "close", None)
    if callable(close):
        close()
