"""The two perceptions the grasp sequence calls, as protocols, and their implementations with the detectors.

- a **stereo perception** turns a :class:`robots.camera.StereoFrame` into the cylinder's axis in the stereo
  (left camera) frame, a :class:`StereoEstimate`, or raises :class:`approach.alignment.NotDetectedError`;
- a **wrist perception** turns an undistorted eye-in-hand image, its ``K`` and the cylinder radius into a
  :class:`WristObservation`: the two contour lines and the mono pose (paper Eq. 1-2).

:func:`detector_stereo_perception` and :func:`detector_wrist_perception` implement them with the project's
detectors (``detect.stereo_pipeline.detect_stereo``, ``detect.pipeline.detect``). A simulator can plug in
other implementations (its truth, for debugging); the sequence never knows which it got.

Frames: ``stereo`` (left stereo camera), ``cam`` (eye-in-hand camera), OpenCV axes; metres; image lines
``(a, b, c)`` with ``a u + b v + c = 0`` (README "Conventions").
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from approach.alignment import NotDetectedError
from calib.camera import StereoCalibration, rectify_stereo
from detect.cylinder import CylinderCriterion
from detect.geometry import CylinderAxis
from detect.pipeline import Detection, DetectOptions, detect
from detect.stereo_pipeline import CloudOptions, StereoOptions, detect_stereo
from robots.camera import StereoFrame

__all__ = [
    "StereoEstimate",
    "StereoPerception",
    "WristObservation",
    "WristPerception",
    "detector_stereo_perception",
    "detector_wrist_perception",
]


@dataclass(frozen=True)
class StereoEstimate:
    """The stereo perception's cylinder: ``axis`` (stereo frame), the cloud fit's ``fitness`` (inlier fraction;
    nan when the estimator has none), the predicted 1-sigma errors (``sigma_angle`` rad, ``sigma_offset_m``
    across the axis; nan when unknown) and ``source``: what it came from (e.g. ``"cloud+silhouette"``)."""

    axis: CylinderAxis
    fitness: float = float("nan")
    sigma_angle: float = float("nan")
    sigma_offset_m: float = float("nan")
    source: str = ""


@dataclass(frozen=True)
class WristObservation:
    """What the eye-in-hand perception saw.

    present: the cylinder was found. lines: (2, 3) contour lines, px (None when not present). mono: the mono
    pose's axis (paper Eq. 2, camera frame ``"cam"``) or None. detection: the detector's full result, if any.
    """

    present: bool
    lines: NDArray[np.float64] | None = None
    mono: CylinderAxis | None = None
    detection: Detection | None = field(default=None, repr=False)


class StereoPerception(Protocol):
    """``(frame) -> StereoEstimate`` in the stereo frame; raises ``NotDetectedError`` when nothing is found."""

    def __call__(self, frame: StereoFrame, /) -> StereoEstimate: ...


class WristPerception(Protocol):
    """``(image (H, W, 3) uint8 BGR undistorted, K (3, 3) px, radius m) -> WristObservation``."""

    def __call__(self, image: NDArray[np.uint8], K: NDArray[np.float64], radius: float, /) -> WristObservation: ...


def detector_wrist_perception(options: DetectOptions | None = None) -> WristPerception:
    """Wrist perception with the mono detector ``detect.pipeline.detect`` (``Detection.lines``, ``.mono``).

    ``options``: the detector's settings; their ``radius`` and ``K`` are replaced on every call by the
    perception's arguments.
    """
    base = options if options is not None else DetectOptions()

    def perceive(image: NDArray[np.uint8], K: NDArray[np.float64], radius: float) -> WristObservation:
        det = detect(image, replace(base, radius=float(radius), K=np.asarray(K, dtype=np.float64)))
        if not det.present or det.lines is None:
            return WristObservation(present=False, detection=det)
        mono = None
        if det.mono is not None:
            mono = CylinderAxis(det.mono.axis_point, det.mono.axis_dir, float(radius), "cam")
        return WristObservation(present=True, lines=np.asarray(det.lines), mono=mono, detection=det)

    return perceive


def detector_stereo_perception(
    stereo_calibration: StereoCalibration,
    *,
    options: StereoOptions | None = None,
    radius: float | None = None,
    detect_options: DetectOptions | None = None,
    fallback_normal_weights: tuple[float, ...] = (0.03,),
) -> StereoPerception:
    """Stereo perception with the project's stereo path (paper Sec. IV-A), ``detect.stereo_pipeline.detect_stereo``.

    Rectification from the ESTIMATED pair calibration, mono ROI and contours on the left image, contours on the
    right, ROI-limited block matching and cloud, RANSAC cylinder fit, silhouette stereo, and their fusion by
    covariance (``StereoDetection.fused``); the cylinder comes back in the stereo (left camera) frame, near the
    middle of its visible part. The fused estimate is used when it is reliable (its predicted errors meet the
    Fig. 7 criteria); otherwise, as before the fusion existed, a reliable cloud fit.

    Parameters
    ----------
    stereo_calibration : StereoCalibration
        The pair's estimated calibration.
    options : StereoOptions, optional
        The stereo path's settings. Default: a disparity range for 0.8-1.8 m and a 15 mm inlier threshold
        (tuned on: the lab cell's placements at 1.0-1.4 m, 0.1 m baseline).
    radius : float, optional
        The known radius (m): bounds the fit and enables the mono cross-check.
    detect_options : DetectOptions, optional
        The mono stage's settings.
    fallback_normal_weights : tuple of float
        When the fit is unreliable it is repeated with these angular weights of the Eq. 5 score (noisy stereo
        normals can starve it of inliers; a smaller weight finds the pipe, less accurately, and the wrist
        camera refines it). Tuned on: the lab cell's placements.

    Returns
    -------
    StereoPerception
        Raises :class:`NotDetectedError` with the pipeline's messages when neither the fusion nor a fit is
        reliable. Each call seeds the fit with the options' seed plus the call count.
    """
    rect = rectify_stereo(stereo_calibration)
    cfg = options or StereoOptions(
        cloud=CloudOptions(depth_range=(0.8, 1.8)),
        criterion=CylinderCriterion(distance_threshold=0.015, radius_range=(0.01, 0.25)),
    )
    if radius is not None:
        cfg = replace(cfg, radius=float(radius))
    if detect_options is not None:
        cfg = replace(cfg, detect=detect_options)
    calls = [0]

    def perceive(frame: StereoFrame) -> StereoEstimate:
        calls[0] += 1
        msgs = []
        fallback = None
        for w in (cfg.criterion.normal_weight, *fallback_normal_weights):
            run_cfg = replace(cfg, seed=(cfg.seed or 0) + calls[0], criterion=replace(cfg.criterion, normal_weight=w))
            det = detect_stereo(frame.left.image, frame.right.image, rect, run_cfg)
            fitness = float(det.fit.fitness) if det.fit is not None else float("nan")
            if det.fused is not None and det.fused.reliable:
                f = det.fused
                return StereoEstimate(f.axis, fitness, f.sigma_angle, f.sigma_offset, "+".join(f.used))
            if fallback is None and det.present and det.T_stereo_cylinder is not None and det.fit is not None:
                T = det.T_stereo_cylinder
                fallback = StereoEstimate(CylinderAxis(T[:3, 3], T[:3, 2], float(det.fit.radius), "stereo"), fitness,
                                          source="cloud (fusion unreliable)")  # fmt: skip
            msgs.append(f"normal weight {w}: {det.message}")
            if det.fit is None and det.fused is None:  # the mono stage found nothing: another fit will not help
                break
        if fallback is None:
            raise NotDetectedError(f"stereo: no reliable cylinder ({'; '.join(msgs)})")
        return fallback

    return perceive
