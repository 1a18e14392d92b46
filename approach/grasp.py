"""The approach-and-grasp sequence of the lab scenario as an explicit state machine (Oleari et al., MARIS).

The fixed stereo camera finds the cylinder; its pose goes to the robot base through the stereo-to-base
registration ``T_base_stereo``; the arm brings the eye-in-hand camera to the viewpoint aligned with the
cylinder axis (:mod:`approach.viewpoint`); the wrist camera confirms and refines the pose with the mono
detector (paper Eq. 1-2) and measures Δθ (:mod:`approach.alignment`, paper Table V); the gripper goes to a
pre-grasp pose aligned with the axis, moves in on a straight line, closes, lifts, and checks the grasp.

States (:class:`State`), in order::

    DETECT_STEREO -> LOCATE -> VIEWPOINT -> IK -> PLAN -> MOVE -> OBSERVE -> REFINE
        (REFINE loops back to VIEWPOINT ``refine_iterations`` times with the refined axis)
    -> PREGRASP -> APPROACH -> GRASP -> LIFT -> VERIFY -> DONE

Every state is logged with its wall-clock duration. Any failure — cylinder not detected, IK unreachable, a
limit (joint, velocity, acceleration, workspace box, minimum tool height), a driver fault (protective stop,
disconnect, latched fault), a missed grasp — ends the run in ``FAILED`` with the arm stopped and a message
naming the state and the cause; :meth:`GraspSequence.run` never raises for them.

The sequence talks only to the :class:`robots.driver.RobotDriver` / :class:`robots.camera.Camera`
interfaces and to two pluggable perception functions, so the same code runs on the simulated cell (with the
real detectors or with ground-truth stubs for debugging) and on a UR arm. It never reads simulator truth;
the optional ``before_close`` hook is where a simulator decides what lies between the fingers.

Frames: ``base`` (URDF ``base_link``), ``flange`` (``tool0``), ``cam`` (eye-in-hand, OpenCV axes),
``stereo`` (left stereo camera), ``tcp`` (gripper centre point: ``z`` approach, fingers closing along
``x``, the grasped cylinder's axis along ``y``). Metres, radians; degrees only in Δθ.
"""

from __future__ import annotations

import enum
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from approach.alignment import NotDetectedError, delta_theta_from_lines
from approach.trajectory import (
    CartesianOptions,
    JointTrajectory,
    TrajectoryOptions,
    cartesian_line,
    plan_joint_segment,
    stream_trajectory,
)
from approach.viewpoint import viewpoint_axes, viewpoint_pose
from robots.camera import CameraIntrinsics
from robots.driver import LimitError, RobotDriver, RobotError, WorkspaceLimits
from robots.frames import as_T, inv_T, make_T, transform_points

__all__ = [
    "CellCalibration",
    "CylinderEstimate",
    "GraspMissedError",
    "GraspOptions",
    "GraspResult",
    "GraspSequence",
    "State",
    "StateRecord",
    "ViewRecord",
    "WristObservation",
    "detector_wrist_perception",
    "grasp_pose",
]

log = logging.getLogger(__name__)


class GraspMissedError(RobotError):
    """The gripper closed on nothing, or lost the object while lifting."""


class State(enum.Enum):
    DETECT_STEREO = "detect_stereo"
    LOCATE = "locate"
    VIEWPOINT = "viewpoint"
    IK = "ik"
    PLAN = "plan"
    MOVE = "move"
    OBSERVE = "observe"
    REFINE = "refine"
    PREGRASP = "pregrasp"
    APPROACH = "approach"
    GRASP = "grasp"
    LIFT = "lift"
    VERIFY = "verify"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class CylinderEstimate:
    """A cylinder axis in ``frame``: ``axis_point`` (3,) m (its centre when known), ``axis_dir`` (3,) unit,
    ``radius`` m, and the estimator's ``score`` (fitness, inlier fraction; NaN when not applicable)."""

    axis_point: NDArray[np.float64]
    axis_dir: NDArray[np.float64]
    radius: float
    frame: str
    score: float = float("nan")

    def __post_init__(self) -> None:
        p = np.asarray(self.axis_point, dtype=np.float64).reshape(-1)
        d = np.asarray(self.axis_dir, dtype=np.float64).reshape(-1)
        if p.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(d))):
            raise ValueError(f"cylinder estimate needs finite (3,) axis_point and axis_dir, got {p} and {d}")
        n = float(np.linalg.norm(d))
        if n < 1e-12:
            raise ValueError("cylinder estimate has a zero axis direction")
        object.__setattr__(self, "axis_point", p)
        object.__setattr__(self, "axis_dir", d / n)

    def transformed(self, T_new_frame: ArrayLike, new_frame: str) -> CylinderEstimate:
        """The same cylinder in ``new_frame``, given ``T_new_frame`` (4, 4) mapping ``frame`` points to it."""
        T = as_T(T_new_frame)
        return replace(
            self,
            axis_point=transform_points(T, self.axis_point),
            axis_dir=T[:3, :3] @ self.axis_dir,
            frame=new_frame,
        )


@dataclass(frozen=True)
class WristObservation:
    """What the eye-in-hand perception saw: contour ``lines`` (2, 3) px and the mono pose (camera frame)."""

    present: bool
    lines: NDArray[np.float64] | None = None
    mono: CylinderEstimate | None = None
    detection: Any = field(default=None, repr=False)


@dataclass(frozen=True)
class CellCalibration:
    """What the sequence needs to know about the cell, all ESTIMATED (never the simulator's truth).

    ``T_flange_cam`` (4, 4): hand-eye calibration. ``T_base_stereo`` (4, 4): stereo-to-base registration.
    ``wrist``: eye-in-hand intrinsics (K, distortion; images are undistorted with them before detection).
    ``stereo``: the stereo pair's calibration (``calib.camera.StereoCalibration``) for the stereo perception.
    ``source``: where these came from (file paths, "estimated on the simulated cell", "truth").
    """

    T_flange_cam: NDArray[np.float64]
    T_base_stereo: NDArray[np.float64]
    wrist: CameraIntrinsics
    stereo: Any = None
    source: str = "estimated"

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_flange_cam", as_T(self.T_flange_cam, "T_flange_cam"))
        object.__setattr__(self, "T_base_stereo", as_T(self.T_base_stereo, "T_base_stereo"))
        if not isinstance(self.wrist, CameraIntrinsics):
            raise ValueError(
                f"wrist must be CameraIntrinsics (K, width, height, dist), got {type(self.wrist).__name__}"
            )

    @property
    def K_wrist(self) -> NDArray[np.float64]:
        return self.wrist.K


def _default_tcp() -> NDArray[np.float64]:
    return make_T(np.eye(3), [0.0, 0.0, 0.15])


@dataclass(frozen=True)
class GraspOptions:
    """Tunables of the sequence (metres, radians unless the name says otherwise).

    standoff_m: eye-in-hand camera centre to cylinder axis at the viewpoint.
    refine_iterations: wrist views after the first one, each re-aimed with the refined axis (0: the paper's
        single stereo-guided viewpoint).
    max_delta_theta_deg: a final Δθ above this fails the run (the wrist camera does not see an aligned axis).
    radius_m: known cylinder radius for the mono pose (the paper's assumption); None: the stereo estimate.
    approach: "top" (gripper comes down, perpendicular to the axis: for cylinders on the floor) or "view"
        (along the viewpoint's optical axis).
    pregrasp_m: TCP distance from the axis at the pre-grasp pose, along the approach direction.
    grasp_offset_m: TCP beyond the axis along the approach (positive: deeper) at the grasp.
    lift_m: lift height (base +z) after closing.
    min_width_fraction: a held object must keep the fingers at least this fraction of its diameter apart.
    T_flange_tcp: (4, 4) gripper TCP on the flange (z approach, fingers closing along x).
    trajectory / cartesian: limits scaling for joint moves, and the straight-line options.
    workspace: box and minimum height for the flange, the TCP and the camera, checked before moving.
    """

    standoff_m: float = 0.35
    refine_iterations: int = 1
    max_delta_theta_deg: float = 10.0
    radius_m: float | None = None
    approach: str = "top"
    pregrasp_m: float = 0.10
    grasp_offset_m: float = 0.0
    lift_m: float = 0.10
    min_width_fraction: float = 0.5
    T_flange_tcp: NDArray[np.float64] = field(default_factory=_default_tcp)
    trajectory: TrajectoryOptions = TrajectoryOptions(velocity_scaling=0.5, acceleration_scaling=0.25)
    cartesian: CartesianOptions = CartesianOptions()
    workspace: WorkspaceLimits = field(default_factory=WorkspaceLimits)

    def __post_init__(self) -> None:
        if not self.standoff_m > 0 or not self.pregrasp_m > 0 or self.lift_m < 0:
            raise ValueError("standoff_m and pregrasp_m must be > 0 m and lift_m >= 0 m")
        if self.approach not in ("top", "view"):
            raise ValueError(f"approach must be 'top' or 'view', got {self.approach!r}")
        if self.refine_iterations < 0:
            raise ValueError(f"refine_iterations must be >= 0, got {self.refine_iterations}")
        object.__setattr__(self, "T_flange_tcp", as_T(self.T_flange_tcp, "T_flange_tcp"))


@dataclass(frozen=True)
class StateRecord:
    """One state's log entry: wall-clock start (s since the run began) and duration, outcome, message."""

    state: str
    t_start: float
    seconds: float
    ok: bool
    message: str = ""


@dataclass(frozen=True)
class ViewRecord:
    """One eye-in-hand view: joints (6,), estimated ``T_base_cam`` (4, 4), the image, what was seen, Δθ (deg)."""

    q: NDArray[np.float64]
    T_base_cam: NDArray[np.float64]
    image: NDArray[np.uint8] = field(repr=False)
    observation: WristObservation
    delta_theta_deg: float


@dataclass(frozen=True)
class GraspResult:
    """Outcome of one run. ``delta_theta_deg``: Δθ measured at each wrist view (first: the stereo-guided
    viewpoint, the paper's measure; last: after refinement). ``failed_state``/``error`` name a failure."""

    success: bool
    message: str
    failed_state: str | None
    error: str | None
    records: tuple[StateRecord, ...]
    cylinder_stereo: CylinderEstimate | None  # base frame
    cylinder_refined: CylinderEstimate | None  # base frame
    views: tuple[ViewRecord, ...]
    trajectories: tuple[JointTrajectory, ...]
    stereo_frame: Any = field(default=None, repr=False)
    stereo_estimate: CylinderEstimate | None = None  # stereo frame, as the perception returned it

    @property
    def delta_theta_deg(self) -> tuple[float, ...]:
        return tuple(v.delta_theta_deg for v in self.views)

    @property
    def seconds(self) -> float:
        return float(sum(r.seconds for r in self.records))


StereoPerception = Callable[[Any], CylinderEstimate]
WristPerception = Callable[[NDArray[np.uint8], NDArray[np.float64], float], WristObservation]


def detector_wrist_perception(config: Any | None = None) -> WristPerception:
    """Wrist perception with the mono detector ``detect.pipeline.detect`` (Detection.lines, Detection.mono).

    ``config``: a ``detect.pipeline.DetectConfig`` whose ``radius``/``K`` are replaced per call.
    """
    from detect.pipeline import DetectConfig, detect

    base = config if config is not None else DetectConfig()

    def perceive(image: NDArray[np.uint8], K: NDArray[np.float64], radius: float) -> WristObservation:
        det = detect(image, replace(base, radius=float(radius), K=np.asarray(K, dtype=np.float64)))
        if not det.present or det.lines is None:
            return WristObservation(present=False, detection=det)
        mono = None
        if det.mono is not None:
            mono = CylinderEstimate(det.mono.axis_point, det.mono.axis_dir, float(radius), "cam")
        return WristObservation(present=True, lines=np.asarray(det.lines), mono=mono, detection=det)

    return perceive


def grasp_pose(
    cylinder_base: CylinderEstimate,
    view_dir: ArrayLike,
    R_ref: ArrayLike | None,
    approach: str = "top",
    offset_m: float = 0.0,
) -> NDArray[np.float64]:
    """TCP pose ``T_base_tcp`` (4, 4) that grasps the cylinder (base frame) at its ``axis_point``.

    The TCP's ``z`` (approach) is ``-z_base`` ("top") or ``view_dir`` ("view") made orthogonal to the axis,
    its ``y`` is the axis (sign nearest ``R_ref``), ``x = y × z`` the fingers' closing direction; i.e.
    :func:`approach.viewpoint.viewpoint_axes` applied to the approach direction. A (nearly) vertical
    axis falls back to the view direction for "top".
    """
    c = cylinder_base.axis_dir
    a = np.array([0.0, 0.0, -1.0]) if approach == "top" else np.asarray(view_dir, dtype=np.float64)
    if approach == "top" and abs(c[2]) > np.cos(np.deg2rad(20.0)):
        a = np.asarray(view_dir, dtype=np.float64)  # standing cylinder: come from the side it was seen from
    R = viewpoint_axes(a, c, R_ref)
    return make_T(R, cylinder_base.axis_point + offset_m * R[:, 2])


class GraspSequence:
    """The approach-and-grasp state machine over a driver, two cameras and two perception functions.

    Parameters
    ----------
    driver : RobotDriver
    model : robots.kinematics.ArmModel (FK/IK of the flange ``tool0``)
    wrist_camera, stereo_camera : Camera-like (``grab()``); the stereo camera's frame goes to ``stereo_perception``
    calibration : CellCalibration (estimated hand-eye, registration, wrist intrinsics)
    stereo_perception : (stereo_frame) -> CylinderEstimate in the stereo frame; raises NotDetectedError
    wrist_perception : (image, K, radius) -> WristObservation
    before_close : optional hook run just before the gripper closes (a simulator's contact model)
    """

    def __init__(
        self,
        driver: RobotDriver,
        model: Any,
        wrist_camera: Any,
        stereo_camera: Any,
        calibration: CellCalibration,
        stereo_perception: StereoPerception,
        wrist_perception: WristPerception,
        options: GraspOptions | None = None,
        *,
        before_close: Callable[[], None] | None = None,
    ) -> None:
        self.driver = driver
        self.model = model
        self.wrist_camera = wrist_camera
        self.stereo_camera = stereo_camera
        self.cal = calibration
        self.stereo_perception = stereo_perception
        self.wrist_perception = wrist_perception
        self.opt = options or GraspOptions()
        self.before_close = before_close
        self.flange = getattr(model, "flange_frame", "tool0")
        self._maps: tuple[Any, Any, tuple[int, ...]] | None = None
        # Points checked against the workspace (flange frame): flange origin, TCP, camera centre.
        self._check_points_flange = np.stack([np.zeros(3), self.opt.T_flange_tcp[:3, 3], self.cal.T_flange_cam[:3, 3]])
        self._reset()

    def _reset(self) -> None:
        self.records: list[StateRecord] = []
        self.views: list[ViewRecord] = []
        self.trajs: list[JointTrajectory] = []
        self.stereo_frame: Any = None
        self.est_stereo: CylinderEstimate | None = None
        self.cyl_stereo: CylinderEstimate | None = None
        self.cyl: CylinderEstimate | None = None
        self.s_z: NDArray[np.float64] | None = None
        self.T_base_view: NDArray[np.float64] | None = None
        self.q_goal: NDArray[np.float64] | None = None
        self.plan: JointTrajectory | None = None
        self.views_left = 0
        self.radius = float("nan")

    # ------------------------------------------------------------------------------------- driver
    def _q(self) -> NDArray[np.float64]:
        return np.asarray(self.driver.joint_positions(), dtype=np.float64)

    def _T_base_cam(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.model.fk(q, self.flange) @ self.cal.T_flange_cam

    def _check_workspace(self, traj: JointTrajectory, stride: int = 5) -> None:
        idx = np.unique(np.r_[np.arange(0, traj.n_samples, stride), traj.n_samples - 1])
        names = ("flange", "tcp", "camera")
        for k in idx:
            P = transform_points(self.model.fk(traj.q[k], self.flange), self._check_points_flange)
            for name, p in zip(names, P, strict=True):
                self.opt.workspace.check(p, f"{name} at t = {traj.t[k]:.2f} s of the planned motion")

    def _execute(self, traj: JointTrajectory, *, checked: bool = False) -> None:
        if not checked:
            self._check_workspace(traj)
        self.trajs.append(traj)
        stream_trajectory(self.driver, traj)

    def undistort(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The wrist image with the calibrated lens distortion removed (same ``K``), so lines stay straight."""
        w = self.cal.wrist
        if not np.any(w.dist):
            return image
        if self._maps is None or self._maps[2] != image.shape[:2]:
            m1, m2 = cv2.initUndistortRectifyMap(w.K, w.dist, None, w.K, (image.shape[1], image.shape[0]), cv2.CV_32FC1)
            self._maps = (m1, m2, image.shape[:2])
        return cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR)

    # ------------------------------------------------------------------------------------- states
    def _detect_stereo(self) -> State:
        self.stereo_frame = self.stereo_camera.grab()
        est = self.stereo_perception(self.stereo_frame)
        if est is None:
            raise NotDetectedError("the stereo camera did not find the cylinder")
        self.est_stereo = est
        return State.LOCATE

    def _locate(self) -> State:
        assert self.est_stereo is not None
        T_bs = self.cal.T_base_stereo
        self.cyl_stereo = self.est_stereo.transformed(T_bs, "base")  # T_base_cylinder = T_base_stereo T_stereo_cyl
        self.cyl = self.cyl_stereo
        self.radius = float(self.opt.radius_m if self.opt.radius_m is not None else self.est_stereo.radius)
        # s_z: the stereo camera's viewing ray to the cylinder (from its centre to the axis point), base frame.
        self.s_z = self.cyl_stereo.axis_point - T_bs[:3, 3]
        self.views_left = 1 + self.opt.refine_iterations
        return State.VIEWPOINT

    def _viewpoint(self) -> State:
        assert self.cyl is not None and self.s_z is not None
        R_ref = self._T_base_cam(self._q())[:3, :3]
        self.T_base_view = viewpoint_pose(
            self.cyl.axis_point, self.cyl.axis_dir, self.s_z, self.opt.standoff_m, R_ref=R_ref
        )
        return State.IK

    def _ik(self) -> State:
        assert self.T_base_view is not None
        T_base_flange = self.T_base_view @ inv_T(self.cal.T_flange_cam)
        self.q_goal = self.model.ik(T_base_flange, frame=self.flange, q_near=self._q())
        return State.PLAN

    def _plan(self) -> State:
        assert self.q_goal is not None
        q0 = self._q()
        self.plan = plan_joint_segment(q0, self.q_goal, self.driver.limits, self.opt.trajectory)
        self._check_workspace(self.plan)
        return State.MOVE

    def _move(self) -> State:
        assert self.plan is not None
        self._execute(self.plan, checked=True)
        return State.OBSERVE

    def _observe(self) -> State:
        q = self._q()
        frame = self.wrist_camera.grab()
        image = self.undistort(np.asarray(getattr(frame, "image", frame)))
        obs = self.wrist_perception(image, self.cal.K_wrist, self.radius)
        if not obs.present or obs.lines is None:
            raise NotDetectedError("the eye-in-hand camera does not see the cylinder at the viewpoint")
        dth = delta_theta_from_lines(obs.lines, self.cal.K_wrist)
        self.views.append(ViewRecord(q, self._T_base_cam(q), np.asarray(image), obs, dth))
        log.info("view %d: Δθ = %.3f deg", len(self.views), dth)
        return State.REFINE

    def _refine(self) -> State:
        assert self.cyl_stereo is not None
        view = self.views[-1]
        self.views_left -= 1
        if view.observation.mono is not None:
            mono_base = view.observation.mono.transformed(view.T_base_cam, "base")
            # Along the axis the wrist view says little (the mono point is the one nearest the camera):
            # keep the stereo estimate's centre, moved onto the refined axis line.
            c = mono_base.axis_dir
            w = self.cyl_stereo.axis_point - mono_base.axis_point
            centre = mono_base.axis_point + (w @ c) * c
            self.cyl = CylinderEstimate(centre, c, self.radius, "base", score=self.cyl_stereo.score)
        if self.views_left > 0:
            # Re-aim from where the camera is: its optical axis is the new viewing ray, so the arm moves little.
            self.s_z = view.T_base_cam[:3, 2].copy()
            return State.VIEWPOINT
        if view.delta_theta_deg > self.opt.max_delta_theta_deg:
            raise LimitError(
                f"Δθ = {view.delta_theta_deg:.2f} deg at the final viewpoint exceeds "
                f"{self.opt.max_delta_theta_deg:.1f} deg: the pose estimate is not trusted for a grasp"
            )
        return State.PREGRASP

    def _pregrasp(self) -> State:
        assert self.cyl is not None
        q0 = self._q()
        T_bf0 = self.model.fk(q0, self.flange)
        R_ref = (T_bf0 @ self.opt.T_flange_tcp)[:3, :3]
        view_dir = self.views[-1].T_base_cam[:3, 2] if self.views else self.s_z
        T_grasp = grasp_pose(self.cyl, view_dir, R_ref, self.opt.approach, self.opt.grasp_offset_m)
        T_pre = T_grasp.copy()
        T_pre[:3, 3] -= self.opt.pregrasp_m * T_grasp[:3, 2]
        inv_tcp = inv_T(self.opt.T_flange_tcp)
        self._T_grasp_flange = T_grasp @ inv_tcp
        q_pre = self.model.ik(T_pre @ inv_tcp, frame=self.flange, q_near=q0)
        traj = plan_joint_segment(q0, q_pre, self.driver.limits, self.opt.trajectory)
        self.driver.gripper.open()
        self._execute(traj)
        return State.APPROACH

    def _approach(self) -> State:
        traj = cartesian_line(
            self.model,
            self._q(),
            self._T_grasp_flange,
            self.driver.limits,
            self.opt.trajectory,
            self.opt.cartesian,
            frame=self.flange,
        )
        self._execute(traj)
        return State.GRASP

    def _grasp(self) -> State:
        if self.before_close is not None:
            self.before_close()
        if not self.driver.gripper.close():
            raise GraspMissedError(
                f"the gripper closed on nothing (width {self.driver.gripper.width() * 1e3:.1f} mm): "
                "the cylinder was not between the fingers"
            )
        return State.LIFT

    def _lift(self) -> State:
        q0 = self._q()
        T = self.model.fk(q0, self.flange)
        T[2, 3] += self.opt.lift_m
        traj = cartesian_line(
            self.model, q0, T, self.driver.limits, self.opt.trajectory, self.opt.cartesian, frame=self.flange
        )
        self._execute(traj)
        return State.VERIFY

    def _verify(self) -> State:
        g = self.driver.gripper
        width = float(g.width())
        if not g.grasp_detected() or width < self.opt.min_width_fraction * 2.0 * self.radius:
            raise GraspMissedError(
                f"no object held after lifting (grasp detected: {g.grasp_detected()}, width {width * 1e3:.1f} mm, "
                f"expected about {2e3 * self.radius:.1f} mm)"
            )
        return State.DONE

    # ------------------------------------------------------------------------------------- loop
    def run(self) -> GraspResult:
        """Run the sequence once from the arm's current state; never raises for an expected failure."""
        self._reset()
        handlers: dict[State, Callable[[], State]] = {
            State.DETECT_STEREO: self._detect_stereo,
            State.LOCATE: self._locate,
            State.VIEWPOINT: self._viewpoint,
            State.IK: self._ik,
            State.PLAN: self._plan,
            State.MOVE: self._move,
            State.OBSERVE: self._observe,
            State.REFINE: self._refine,
            State.PREGRASP: self._pregrasp,
            State.APPROACH: self._approach,
            State.GRASP: self._grasp,
            State.LIFT: self._lift,
            State.VERIFY: self._verify,
        }
        t_run = time.perf_counter()
        state = State.DETECT_STEREO
        while state is not State.DONE:
            t0 = time.perf_counter()
            try:
                nxt = handlers[state]()
            except BaseException as e:  # every failure ends with a stopped arm; interrupts still propagate
                dt = time.perf_counter() - t0
                msg = f"{state.value}: {type(e).__name__}: {e}"
                self.records.append(StateRecord(state.value, t0 - t_run, dt, False, str(e)))
                log.warning("grasp sequence failed in %s", msg)
                self._stop()
                if not isinstance(e, Exception):
                    raise
                return self._result(False, msg, state.value, type(e).__name__)
            self.records.append(StateRecord(state.value, t0 - t_run, time.perf_counter() - t0, True))
            log.info("state %s done in %.1f ms", state.value, 1e3 * (time.perf_counter() - t0))
            state = nxt
        dths = ", ".join(f"{d:.2f}" for d in self.delta_theta_deg)
        return self._result(True, f"grasped and lifted; Δθ per view [{dths}] deg", None, None)

    @property
    def delta_theta_deg(self) -> tuple[float, ...]:
        return tuple(v.delta_theta_deg for v in self.views)

    def _stop(self) -> None:
        try:
            self.driver.stop()
        except Exception as e:  # a disconnected arm cannot be stopped from here; its controller halted it
            log.warning("stop after failure raised %s: %s", type(e).__name__, e)

    def _result(self, ok: bool, msg: str, failed: str | None, err: str | None) -> GraspResult:
        return GraspResult(
            success=ok,
            message=msg,
            failed_state=failed,
            error=err,
            records=tuple(self.records),
            cylinder_stereo=self.cyl_stereo,
            cylinder_refined=self.cyl if self.views else None,
            views=tuple(self.views),
            trajectories=tuple(self.trajs),
            stereo_frame=self.stereo_frame,
            stereo_estimate=self.est_stereo,
        )
