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

The wrist views: (1) the paper's stereo-guided viewpoint (Δθ there is the paper's measure); (2) one turned
25° about the axis, so that the two interpretation planes of the projected axis triangulate it
(:func:`approach.axis.triangulate_axis`); (3) one aligned with the triangulated axis (Δθ there is ours after
refinement). Each detection is gated by geometry (parallel silhouettes, width consistent with the known radius,
:mod:`approach.contours`); a silhouette on a shadow's edge is repaired from the other one
(:func:`approach.contours.repair_contours`); a first view that sees nothing is retried from views turned
about the axis; unreachable viewpoints fall back to turned/closer ones. Every such deviation is listed in
:attr:`GraspResult.notes`.

Every state is logged with its wall-clock duration. Any failure — cylinder not detected, IK unreachable, a
limit (joint, velocity, acceleration, workspace box, minimum tool height), a driver fault (protective stop,
disconnect, latched fault), a missed grasp — ends the run in ``FAILED`` with the arm stopped and a message
naming the state and the cause; :meth:`GraspSequence.run` never raises for them.

The sequence talks only to the :class:`robots.driver.RobotDriver` / :class:`robots.camera.Camera`
interfaces and to two pluggable perception functions (:mod:`approach.perception`), so the same code runs on the
simulated cell (with the real detectors or with ground-truth stubs for debugging) and on a UR arm. It never reads
simulator truth; the optional ``before_close`` hook is where a simulator decides what lies between the fingers.

Frames: ``base`` (URDF ``base_link``), ``flange`` (``tool0``), ``cam`` (eye-in-hand, OpenCV axes),
``stereo`` (left stereo camera), ``tcp`` (gripper centre point: ``z`` approach, fingers closing along
``x``, the grasped cylinder's axis along ``y``). Metres, radians; degrees only in Δθ.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from approach.alignment import NotDetectedError, delta_theta_from_lines
from approach.axis import grasp_pose, refine_with_axis_plane, refine_with_mono, triangulate_axis, turn_towards_down
from approach.calibration import CellCalibration
from approach.contours import contour_angle_deg, contour_distance, repair_contours
from approach.grasp_types import (
    GraspMissedError,
    GraspOptions,
    GraspResult,
    RunState,
    State,
    StateRecord,
    ViewRecord,
)
from approach.perception import StereoEstimate, StereoPerception, WristObservation, WristPerception
from approach.trajectory import JointTrajectory, cartesian_line, plan_joint_segment, stream_trajectory
from approach.viewpoint import viewpoint_pose
from detect.geometry import CylinderAxis, axis_plane
from robots.camera import Camera, CameraError, StereoCamera, StereoFrame
from robots.driver import LimitError, RobotDriver
from robots.frames import inv_T, transform_points
from robots.kinematics import ArmModel, UnreachableError

__all__ = [
    "GraspMissedError",
    "GraspOptions",
    "GraspPreview",
    "GraspResult",
    "GraspSequence",
    "PreviewMove",
    "RunState",
    "State",
    "StateRecord",
    "ViewRecord",
]

logger = logging.getLogger(__name__)


@dataclass
class _RunLog:
    """What happened in a run, kept even when a step fails: the stereo frame, notes, wrist images without
    a detection, the trajectories sent, the states' records. Steps append; nothing reads it back."""

    stereo_frame: StereoFrame | None = None
    notes: list[str] = field(default_factory=list)
    missed: list[NDArray[np.uint8]] = field(default_factory=list)
    trajectories: list[JointTrajectory] = field(default_factory=list)
    records: list[StateRecord] = field(default_factory=list)


class _FailedAfterUpdate(Exception):
    """A step's check failed after it updated the estimate: the run ends with the update (``run``) kept."""

    def __init__(self, error: Exception, run: RunState) -> None:
        super().__init__(str(error))
        self.error = error
        self.run = run


Step = Callable[[RunState, _RunLog], tuple[State, RunState]]


@dataclass(frozen=True)
class PreviewMove:
    """One move of :meth:`GraspSequence.preview`: what it is (``label``), its joint target ``q`` (6,) rad, the
    largest joint change from the move's start (rad) and which joint (0-based), the planned duration (s), and
    ``check``: "" when the whole planned trajectory passed the workspace check, else the refusal."""

    label: str
    q: NDArray[np.float64]
    max_step_rad: float
    joint: int
    duration_s: float
    check: str = ""


@dataclass(frozen=True)
class GraspPreview:
    """What a run can know before the first wrist image (:meth:`GraspSequence.preview`; nothing moves).

    ``stereo_frame`` and ``stereo`` (the stereo estimate, stereo frame) when the pair was grabbed and saw the
    pipe; ``cylinder`` that estimate in the base frame; ``q_start`` (6,) rad where the arm stands; ``moves`` in order
    (the first wrist viewpoint, then the pre-grasp, approach and lift planned on the stereo estimate);
    ``after_first_image``: what only the wrist images decide; ``failure``: why planning stopped ("" when it did
    not). ``ok``: every planned move passed its checks and nothing failed."""

    q_start: NDArray[np.float64]
    stereo_frame: StereoFrame | None
    stereo: StereoEstimate | None
    cylinder: CylinderAxis | None
    moves: tuple[PreviewMove, ...]
    after_first_image: tuple[str, ...]
    failure: str = ""

    @property
    def ok(self) -> bool:
        return not self.failure and all(not m.check for m in self.moves)


class GraspSequence:
    """The approach-and-grasp state machine over a driver, two cameras and two perception functions.

    The driver, model, cameras, calibration, perceptions and options are the sequence's fixed parts; what a
    run estimates travels between the steps as a :class:`RunState` (see :meth:`run`).

    Parameters
    ----------
    driver : RobotDriver
    model : ArmModel
        FK/IK of the flange (``model.flange_frame``, URDF ``tool0``).
    wrist_camera : Camera
        The eye-in-hand camera.
    stereo_camera : StereoCamera
        The fixed stereo pair; its frame goes to ``stereo_perception``.
    calibration : CellCalibration
        Estimated hand-eye, registration, wrist intrinsics.
    stereo_perception : StereoPerception
        ``(stereo_frame) -> StereoEstimate`` in the stereo frame; raises ``NotDetectedError``.
    wrist_perception : WristPerception
        ``(image, K, radius) -> WristObservation``.
    options : GraspOptions, optional
    before_close : callable, optional
        Run just before the gripper closes (a simulator's contact model).
    """

    def __init__(
        self,
        driver: RobotDriver,
        model: ArmModel,
        wrist_camera: Camera,
        stereo_camera: StereoCamera,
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
        self.flange = model.flange_frame
        self._maps: tuple[NDArray[np.float32], NDArray[np.float32], tuple[int, ...]] | None = None  # undistortion
        # Points checked against the workspace (flange frame): flange origin, TCP, camera centre.
        self._check_points_flange = np.stack([np.zeros(3), self.opt.T_flange_tcp[:3, 3], self.cal.T_flange_cam[:3, 3]])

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

    def _execute(self, traj: JointTrajectory, log: _RunLog, *, checked: bool = False) -> None:
        if not checked:
            self._check_workspace(traj)
        log.trajectories.append(traj)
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
    def _detect_stereo(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        log.stereo_frame = self.stereo_camera.grab()
        est = self.stereo_perception(log.stereo_frame)
        if est is None:
            raise NotDetectedError("the stereo camera did not find the cylinder")
        return State.LOCATE, replace(run, stereo=est)

    def _locate(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        assert run.stereo is not None
        T_bs = self.cal.T_base_stereo
        cyl = run.stereo.axis.transformed(T_bs, "base")  # T_base_cylinder = T_base_stereo T_stereo_cylinder
        radius = float(self.opt.radius_m if self.opt.radius_m is not None else run.stereo.axis.radius)
        return State.VIEWPOINT, replace(
            run,
            cylinder_stereo=cyl,
            cylinder=cyl,
            radius=radius,
            # s_z: the stereo camera's viewing ray to the cylinder (from its centre to the axis point), base frame.
            s_z=cyl.point - T_bs[:3, 3],
            views_left=1 + self.opt.refine_iterations,
        )

    def _viewpoint(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        assert run.cylinder is not None and run.s_z is not None
        R_ref = self._T_base_cam(self._q())[:3, :3]
        p, c = run.cylinder.point, run.cylinder.direction
        if not run.views:
            # The paper's viewpoint first; then, should the arm not reach it, turned about the axis towards
            # looking down (still aligned: any v_z ⟂ c keeps v_y ∥ c) and closer.
            t0, s0 = run.search_turn_deg, run.search_scale * self.opt.standoff_m
            turns = [(t0, s0)] + [(t0 + t, f * s0) for t in self.opt.fallback_turns_deg for f in (1.0, 0.85)]
            clamp = t0 >= 0.0
        elif len(run.planes) < 2 and not run.refine_missed:
            # A refinement view turned about the axis by a fixed angle: two interpretation planes that meet at
            # that angle triangulate the axis (depth included), which one view cannot.
            turns = [(self.opt.refine_turn_deg, self.opt.standoff_m), (-self.opt.refine_turn_deg, self.opt.standoff_m)]
            clamp = False
        else:
            # The axis is triangulated (or a turned view missed): align with it, the optical axis in the last
            # accepted interpretation plane, so that the axis projects onto the image's y axis.
            turns = [(0.0, self.opt.standoff_m), (self.opt.refine_turn_deg, self.opt.standoff_m)]
            clamp = False
        candidates = []
        for turn, standoff in turns:
            s_z = turn_towards_down(run.s_z, c, np.deg2rad(turn), clamp=clamp)
            candidates.append(viewpoint_pose(p, c, s_z, standoff, R_ref=R_ref))
        return State.IK, replace(run, view_candidates=tuple(candidates))

    def _ik(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        last: Exception | None = None
        for k, T_view in enumerate(run.view_candidates):
            try:
                q_goal = self.model.ik(T_view @ inv_T(self.cal.T_flange_cam), frame=self.flange, q_near=self._q())
            except UnreachableError as e:
                last = e
                continue
            if k:
                log.notes.append(
                    f"view {len(run.views) + 1}: candidate {k + 1} of {len(run.view_candidates)} reached"
                )
            return State.PLAN, replace(run, q_goal=q_goal)
        assert last is not None
        raise last

    def _plan(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        assert run.q_goal is not None
        plan = plan_joint_segment(self._q(), run.q_goal, self.driver.limits, self.opt.trajectory)
        self._check_workspace(plan)
        return State.MOVE, replace(run, plan=plan)

    def _move(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        assert run.plan is not None
        self._execute(run.plan, log, checked=True)
        return State.OBSERVE, run

    def _check_contours(
        self, run: RunState, log: _RunLog, obs: WristObservation, image: NDArray[np.uint8], q: NDArray[np.float64]
    ) -> WristObservation:
        """Gate a detection by geometry; when it fails, try to keep its one trustworthy silhouette.

        At an aligned viewpoint (v_z ⟂ axis) both silhouettes are parallel (:func:`contour_angle_deg`), and
        their apparent width must match the known radius at the estimated distance (paper Eq. 1 read
        backwards, :func:`contour_distance`). A silhouette found on a shadow's edge breaks the width test;
        :func:`repair_contours` then keeps the line whose inner side looks like the pipe and rebuilds the other
        from the radius. Non-parallel lines are rejected (returned with ``present=False``).
        """
        assert obs.lines is not None
        n = len(run.views) + 1
        T_bc = self._T_base_cam(q)
        cyl = run.cylinder
        D = float("nan")
        if cyl is not None:
            w = cyl.point - T_bc[:3, 3]
            D = float(np.linalg.norm(w - (w @ cyl.direction) * cyl.direction))
        spread = contour_angle_deg(obs.lines)
        problem = ""
        if spread > self.opt.max_contour_angle_deg:
            # Which of two crossing lines is the silhouette cannot be told from colour (a tilted line may run
            # inside the pipe): rejected.
            log.notes.append(f"view {n}: contour lines {spread:.1f} deg apart, rejected")
            return replace(obs, present=False)
        if np.isfinite(D) and np.isfinite(run.radius):
            d = contour_distance(obs.lines, self.cal.K_wrist, run.radius)
            if abs(d - D) > self.opt.max_width_error * D:
                problem = f"contours imply {d:.3f} m to the axis, estimate {D:.3f} m"
        if not problem:
            return obs
        fixed = None
        if self.opt.repair_contours and np.isfinite(D) and np.isfinite(run.radius) and cyl is not None:
            d_cam = inv_T(T_bc)[:3, :3] @ cyl.direction
            fixed = repair_contours(image, obs.lines, self.cal.K_wrist, run.radius, D, d_cam)
        if fixed is None:
            log.notes.append(f"view {n}: {problem}, rejected")
            return replace(obs, present=False)
        log.notes.append(f"view {n}: {problem}; kept silhouette {fixed[1] + 1}, the other rebuilt from the radius")
        return replace(obs, lines=fixed[0], mono=None)

    def _observe(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        q = self._q()
        frame = self.wrist_camera.grab()
        image = self.undistort(np.asarray(frame.image))
        obs = self.wrist_perception(image, self.cal.K_wrist, run.radius)
        if obs.present and obs.lines is not None:
            obs = self._check_contours(run, log, obs, image, q)
        if not obs.present or obs.lines is None:
            log.missed.append(np.asarray(image))
            if not run.views and run.search_left:
                # Not seen from the stereo-guided viewpoint: look again from one turned about the axis.
                (turn, scale), rest = run.search_left[0], run.search_left[1:]
                log.notes.append(
                    f"view 1 not detected; looking again turned {turn:+.0f} deg about the axis "
                    f"from {scale * self.opt.standoff_m:.2f} m"
                )
                return State.VIEWPOINT, replace(run, search_left=rest, search_turn_deg=turn, search_scale=scale)
            if run.views and self.opt.tolerate_refine_miss:
                # The cylinder was confirmed at an earlier view: go on with that estimate, and say so.
                assert run.cylinder is not None
                views_left = run.views_left - 1
                if views_left > 0:
                    # Next, align within the last accepted view's interpretation plane (Δθ -> 0 there).
                    log.notes.append(f"refinement view missed; aligning in view {len(run.views)}'s axis plane")
                    s_z = run.cylinder.point - run.views[-1].T_base_cam[:3, 3]
                    return State.VIEWPOINT, replace(run, views_left=views_left, refine_missed=True, s_z=s_z)
                log.notes.append(f"last refinement view missed; kept the estimate of {len(run.views)} view(s)")
                return State.PREGRASP, replace(run, views_left=views_left)
            raise NotDetectedError("the eye-in-hand camera does not see the cylinder at the viewpoint")
        dth = delta_theta_from_lines(obs.lines, self.cal.K_wrist)
        view = ViewRecord(q, self._T_base_cam(q), np.asarray(image), obs, dth)
        logger.info("view %d: Δθ = %.3f deg", len(run.views) + 1, dth)
        return State.REFINE, replace(run, views=(*run.views, view))

    def _refine(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        assert run.cylinder is not None
        view = run.views[-1]
        obs = view.observation
        cyl, planes = run.cylinder, run.planes
        if self.opt.refine == "mono" and obs.mono is not None:
            cyl = refine_with_mono(cyl, obs.mono.transformed(view.T_base_cam, "base"))
        elif obs.lines is not None:
            planes = (*planes, axis_plane(obs.lines, self.cal.K_wrist, view.T_base_cam))
            if len(planes) >= 2:
                cyl = triangulate_axis(cyl, planes[-2], planes[-1])
            else:
                cyl = refine_with_axis_plane(cyl, obs.lines, self.cal.K_wrist, view.T_base_cam)
        run = replace(run, cylinder=cyl, planes=planes, views_left=run.views_left - 1)
        if run.views_left > 0:
            # The next view looks at the refined axis point from where this camera is, turned about the axis.
            return State.VIEWPOINT, replace(run, s_z=cyl.point - view.T_base_cam[:3, 3])
        if view.delta_theta_deg > self.opt.max_delta_theta_deg:
            raise _FailedAfterUpdate(
                LimitError(
                    f"Δθ = {view.delta_theta_deg:.2f} deg at the final viewpoint exceeds "
                    f"{self.opt.max_delta_theta_deg:.1f} deg: the pose estimate is not trusted for a grasp"
                ),
                run,
            )
        return State.PREGRASP, run

    def _pregrasp_plan(
        self, cylinder: CylinderAxis, view_dir: NDArray[np.float64], q0: NDArray[np.float64]
    ) -> tuple[JointTrajectory, NDArray[np.float64]]:
        """The joint move from ``q0`` to the pre-grasp pose of ``cylinder`` (base) and the flange pose at the grasp."""
        T_bf0 = self.model.fk(q0, self.flange)
        R_ref = (T_bf0 @ self.opt.T_flange_tcp)[:3, :3]
        T_grasp = grasp_pose(cylinder, view_dir, R_ref, self.opt.approach, self.opt.grasp_offset_m)
        T_pre = T_grasp.copy()
        T_pre[:3, 3] -= self.opt.pregrasp_m * T_grasp[:3, 2]
        inv_tcp = inv_T(self.opt.T_flange_tcp)
        q_pre = self.model.ik(T_pre @ inv_tcp, frame=self.flange, q_near=q0)
        return plan_joint_segment(q0, q_pre, self.driver.limits, self.opt.trajectory), T_grasp @ inv_tcp

    def _approach_plan(self, q0: NDArray[np.float64], T_base_grasp_flange: NDArray[np.float64]) -> JointTrajectory:
        """The straight line from ``q0`` (the pre-grasp) to the grasp."""
        return cartesian_line(self.model, q0, T_base_grasp_flange, self.driver.limits, self.opt.trajectory,
                              self.opt.cartesian, frame=self.flange)  # fmt: skip

    def _lift_plan(self, q0: NDArray[np.float64]) -> JointTrajectory:
        """The straight line ``lift_m`` up (base +z) from ``q0``."""
        T = self.model.fk(q0, self.flange)
        T[2, 3] += self.opt.lift_m
        return cartesian_line(self.model, q0, T, self.driver.limits, self.opt.trajectory, self.opt.cartesian,
                              frame=self.flange)  # fmt: skip

    def _pregrasp(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        assert run.cylinder is not None
        view_dir = run.views[-1].T_base_cam[:3, 2] if run.views else run.s_z
        assert view_dir is not None
        traj, T_base_grasp_flange = self._pregrasp_plan(run.cylinder, view_dir, self._q())
        self.driver.gripper.open()
        self._execute(traj, log)
        return State.APPROACH, replace(run, T_base_grasp_flange=T_base_grasp_flange)

    def _approach(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        assert run.T_base_grasp_flange is not None
        self._execute(self._approach_plan(self._q(), run.T_base_grasp_flange), log)
        return State.GRASP, run

    def _grasp(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        if self.before_close is not None:
            self.before_close()
        if not self.driver.gripper.close():
            raise GraspMissedError(
                f"the gripper closed on nothing (width {self.driver.gripper.width() * 1e3:.1f} mm): "
                "the cylinder was not between the fingers"
            )
        return State.LIFT, run

    def _lift(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        self._execute(self._lift_plan(self._q()), log)
        return State.VERIFY, run

    def _verify(self, run: RunState, log: _RunLog) -> tuple[State, RunState]:
        g = self.driver.gripper
        width = float(g.width())
        if not g.grasp_detected() or width < self.opt.min_width_fraction * 2.0 * run.radius:
            raise GraspMissedError(
                f"no object held after lifting (grasp detected: {g.grasp_detected()}, width {width * 1e3:.1f} mm, "
                f"expected about {2e3 * run.radius:.1f} mm)"
            )
        return State.DONE, run

    # ------------------------------------------------------------------------------------- preview
    def _preview_move(self, label: str, q0: NDArray[np.float64], traj: JointTrajectory) -> PreviewMove:
        dq = np.abs(traj.q[-1] - q0)
        j = int(np.argmax(dq))
        check = ""
        try:
            self._check_workspace(traj)
        except LimitError as e:
            check = str(e)
        return PreviewMove(label, traj.q[-1].copy(), float(dq[j]), j, traj.duration, check)

    def preview(self) -> GraspPreview:
        """Plan what can be known before the first wrist image, without moving the arm.

        Grabs the stereo pair and runs the stereo perception (DETECT_STEREO, LOCATE), builds the first viewpoint
        and its IK (VIEWPOINT, IK: the fallbacks too) and plans the joint move there (PLAN), exactly as :meth:`run`
        would from where the arm stands; then, as if the first wrist view confirmed the stereo estimate, the
        pre-grasp move (from that viewpoint), the straight approach and the lift. Every trajectory goes through the
        workspace check the run applies before streaming. The refinement views, the search views and the final
        grasp come from the wrist images (``after_first_image`` says which). Never raises for an expected failure
        (``failure`` holds it); the gripper is not touched.
        """
        opt = self.opt
        q0 = self._q()
        run = RunState(search_left=tuple(opt.search_views))
        log = _RunLog()
        later = []
        if opt.refine_iterations > 0:
            later.append(f"wrist views 2..{1 + opt.refine_iterations}: turned {opt.refine_turn_deg:g} deg about the "
                         "axis, then aligned with it, as the first wrist image places the axis")  # fmt: skip
        later += [
            f"if the first wrist view does not see the pipe: up to {len(opt.search_views)} search views turned about "
            "the axis (" + ", ".join(f"{t:+g} deg at {f:g}x" for t, f in opt.search_views) + ")",
            "the grasp itself: pre-grasp, approach and lift are re-planned from the axis the wrist views refine "
            f"(shown here on the stereo estimate), and Δθ (a final Δθ above {opt.max_delta_theta_deg:g} deg stops "
            "the run)",
        ]
        moves: list[PreviewMove] = []

        def result(failure: str = "") -> GraspPreview:
            return GraspPreview(q0, log.stereo_frame, run.stereo, run.cylinder, tuple(moves), tuple(later), failure)

        try:
            _, run = self._detect_stereo(run, log)
        except (NotDetectedError, CameraError, ValueError) as e:
            later.insert(0, "the stereo estimate and everything planned on it: the first viewpoint, its joint "
                         "targets, the workspace check of the moves")  # fmt: skip
            return result(f"{State.DETECT_STEREO.value}: {type(e).__name__}: {e}")
        _, run = self._locate(run, log)
        _, run = self._viewpoint(run, log)
        try:
            _, run = self._ik(run, log)
        except UnreachableError as e:
            return result(f"{State.IK.value}: no candidate viewpoint is reachable: {e}")
        assert run.q_goal is not None
        traj = plan_joint_segment(q0, run.q_goal, self.driver.limits, opt.trajectory)
        moves.append(self._preview_move("wrist view 1 (stereo-guided viewpoint)", q0, traj))
        q_view = traj.q[-1]
        assert run.cylinder is not None
        try:
            traj, T_grasp_flange = self._pregrasp_plan(run.cylinder, self._T_base_cam(q_view)[:3, 2], q_view)
            moves.append(self._preview_move("pre-grasp (on the stereo estimate)", q_view, traj))
            q = traj.q[-1]
            traj = self._approach_plan(q, T_grasp_flange)
            moves.append(self._preview_move("approach to the grasp (straight line)", q, traj))
            q = traj.q[-1]
            traj = self._lift_plan(q)
            moves.append(self._preview_move(f"lift {1e3 * opt.lift_m:.0f} mm", q, traj))
        except (UnreachableError, LimitError, ValueError) as e:
            return result(f"the grasp on the stereo estimate: {type(e).__name__}: {e}")
        return result()

    # ------------------------------------------------------------------------------------- loop
    def run(self, preview: GraspPreview | None = None) -> GraspResult:
        """Run the sequence once from the arm's current state; never raises for an expected failure.

        Each state's step takes the :class:`RunState` so far and returns the next state and the updated
        record; a failure keeps the last record (and the log of what was seen and sent), stops the arm and
        ends the run in ``FAILED``. Interrupts (``KeyboardInterrupt``) stop the arm and propagate.

        ``preview``: a :meth:`preview` the operator confirmed, with a stereo estimate: the run starts from its stereo
        frame and estimate (DETECT_STEREO is not repeated), so the first move is the one shown, provided the arm
        has not moved since (``ValueError`` otherwise).
        """
        steps: dict[State, Step] = {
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
        run = RunState(search_left=tuple(self.opt.search_views))
        log = _RunLog()
        t_run = time.perf_counter()
        state = State.DETECT_STEREO
        if preview is not None and preview.stereo is not None:
            if np.max(np.abs(self._q() - preview.q_start)) > 1e-3:
                raise ValueError("the arm moved since the preview: preview again before running")
            log.stereo_frame = preview.stereo_frame
            run = replace(run, stereo=preview.stereo)
            log.records.append(StateRecord(state.value, 0.0, 0.0, True, "from the confirmed preview"))
            state = State.LOCATE
        while state is not State.DONE:
            t0 = time.perf_counter()
            try:
                nxt, run = steps[state](run, log)
            except BaseException as e:  # every failure ends with a stopped arm; interrupts still propagate
                if isinstance(e, _FailedAfterUpdate):
                    run, e = e.run, e.error
                dt = time.perf_counter() - t0
                msg = f"{state.value}: {type(e).__name__}: {e}"
                log.records.append(StateRecord(state.value, t0 - t_run, dt, False, str(e)))
                logger.warning("grasp sequence failed in %s", msg)
                self._stop()
                if not isinstance(e, Exception):
                    raise
                return self._result(run, log, False, msg, state.value, type(e).__name__)
            log.records.append(StateRecord(state.value, t0 - t_run, time.perf_counter() - t0, True))
            logger.info("state %s done in %.1f ms", state.value, 1e3 * (time.perf_counter() - t0))
            state = nxt
        dths = ", ".join(f"{v.delta_theta_deg:.2f}" for v in run.views)
        notes = f" ({'; '.join(log.notes)})" if log.notes else ""
        return self._result(run, log, True, f"grasped and lifted; Δθ per view [{dths}] deg{notes}", None, None)

    def _stop(self) -> None:
        try:
            self.driver.stop()
        except Exception as e:  # a disconnected arm cannot be stopped from here; its controller halted it
            logger.warning("stop after failure raised %s: %s", type(e).__name__, e)

    @staticmethod
    def _result(
        run: RunState, log: _RunLog, ok: bool, msg: str, failed: str | None, err: str | None
    ) -> GraspResult:
        return GraspResult(
            success=ok,
            message=msg,
            failed_state=failed,
            error=err,
            records=tuple(log.records),
            cylinder_stereo=run.cylinder_stereo,
            cylinder_refined=run.cylinder if run.views else None,
            views=run.views,
            trajectories=tuple(log.trajectories),
            stereo_frame=log.stereo_frame,
            stereo_estimate=run.stereo,
            notes=tuple(log.notes),
            missed_images=tuple(log.missed),
        )
