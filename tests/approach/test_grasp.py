"""The approach-and-grasp state machine on SimArm: success with exact perception, and a safe stop on every
injected fault, an unreachable target, a missed grasp, a lost target and a workspace violation."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from approach.alignment import NotDetectedError
from approach.axis import triangulate_axis, turn_towards_down
from approach.calibration import CellCalibration
from approach.contours import contour_angle_deg, contour_distance, repair_contours
from approach.grasp import GraspOptions, GraspSequence, State
from approach.perception import StereoEstimate, WristObservation
from detect.geometry import CylinderAxis, axis_plane, mono_pose, silhouette_lines
from robots.camera import CameraIntrinsics, Frame
from robots.driver import SafetyStatus, WorkspaceLimits
from robots.frames import inv_T, look_at, make_T
from robots.kinematics import ArmModel
from robots.sim.arm import FAULT_KINDS, SimArm

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
T_FLANGE_CAM = make_T(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [0.0, -0.08, 0.03])
RADIUS = 0.03


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel.ur5()


def _cell(model, p=(0.5, 0.25, 0.03), d=(1.0, 0.3, 0.0), *, seen=True, holds=True, options=None, **arm_kw):
    """A minimal cell: SimArm, exact perception from the truth (the sim cell's ground-truth mode), a
    contact model that puts the cylinder between the fingers when the TCP is within 1 cm of its axis."""
    arm = SimArm(model, **arm_kw)
    p, d = np.asarray(p, float), np.asarray(d, float) / np.linalg.norm(d)
    T_base_stereo = look_at(np.array([-0.1, 0.9, 0.9]), p)
    cal = CellCalibration(T_FLANGE_CAM, T_base_stereo, CameraIntrinsics(K, 640, 480))
    opt = options or GraspOptions()

    def stereo_fn(frame):
        if not seen:
            raise NotDetectedError("stub stereo sees nothing")
        T = inv_T(T_base_stereo)
        return StereoEstimate(CylinderAxis(T[:3, :3] @ p + T[:3, 3], T[:3, :3] @ d, RADIUS, "stereo"))

    def wrist_fn(image, K_, radius):
        T_cam_base = inv_T(arm.true_pose() @ T_FLANGE_CAM)
        pc, dc = T_cam_base[:3, :3] @ p + T_cam_base[:3, 3], T_cam_base[:3, :3] @ d
        lines = silhouette_lines(pc, dc, RADIUS, K)
        m = mono_pose(lines, K, radius)
        return WristObservation(True, lines, CylinderAxis(m.axis_point, m.axis_dir, radius, "cam"))

    def referee():
        T = arm.true_pose() @ opt.T_flange_tcp
        w = p - T[:3, 3]
        inside = np.linalg.norm(w - (w @ d) * d) < 0.01 and holds
        arm.gripper.set_object_width(2 * RADIUS if inside else None)

    cam = SimpleNamespace(grab=lambda: Frame(np.zeros((480, 640, 3), np.uint8), 0.0))
    seq = GraspSequence(arm, model, cam, cam, cal, stereo_fn, wrist_fn, opt, before_close=referee)
    return arm, seq


def _assert_safe(arm: SimArm) -> None:
    h = arm.history
    lim = arm.limits
    assert np.all(h.q >= lim.lower) and np.all(h.q <= lim.upper)
    assert np.all(np.abs(h.qd) <= lim.velocity * (1 + 1e-9))
    if arm.safety_status() is SafetyStatus.DISCONNECTED:
        arm.connect()  # the simulated controller halted the arm when the link dropped; read it back
    assert np.all(arm.joint_velocities() == 0.0)  # the arm ends at rest


def test_grasp_succeeds_with_exact_perception(model):
    arm, seq = _cell(model)
    res = seq.run()
    assert res.success, res.message
    assert [r.state for r in res.records][-1] == State.VERIFY.value
    assert all(r.ok for r in res.records)
    # exact perception and calibration: Δθ is zero up to IK tolerance (1e-5 rad = 6e-4 deg)
    assert max(res.delta_theta_deg) < 1e-3
    assert arm.gripper.grasp_detected()
    assert arm.true_pose()[2, 3] > 0.1  # lifted
    _assert_safe(arm)


@pytest.mark.parametrize("kind", [k for k in FAULT_KINDS if k in ("disconnect", "protective_stop", "emergency_stop")])
@pytest.mark.parametrize("after", [5, 400, 1500])
def test_fault_ends_stopped_with_message(model, kind, after):
    arm, seq = _cell(model)
    arm.inject_fault(kind, after_cycles=after)
    res = seq.run()
    assert not res.success
    assert res.error in ("SafetyStopError", "RobotConnectionError")
    assert res.failed_state in {s.value for s in State}
    assert kind.split("_")[0] in res.message or "disconnect" in res.message
    assert arm.safety_status() is not SafetyStatus.NORMAL
    _assert_safe(arm)


@pytest.mark.parametrize("kind, params", [("latency", {"cycles": 3}), ("tracking_noise", {"sigma": 1e-4})])
def test_degrading_faults_end_safely(model, kind, params):
    arm, seq = _cell(model)
    arm.inject_fault(kind, after_cycles=10, **params)
    res = seq.run()
    # latency and 0.1 mrad of noise do not break the run (the perception stub is exact)
    assert res.success, res.message
    _assert_safe(arm)


def test_unreachable_target_never_moves(model):
    arm, seq = _cell(model, p=(1.6, 0.2, 0.03))  # beyond the UR5's 0.85 m reach
    q0 = arm.true_joint_positions()
    res = seq.run()
    assert not res.success and res.failed_state == State.IK.value and res.error == "UnreachableError"
    np.testing.assert_array_equal(arm.true_joint_positions(), q0)


def test_not_detected_and_missed_grasp(model):
    arm, seq = _cell(model, seen=False)
    res = seq.run()
    assert res.failed_state == State.DETECT_STEREO.value and res.error == "NotDetectedError"
    arm, seq = _cell(model, holds=False)
    res = seq.run()
    assert res.failed_state == State.GRASP.value and res.error == "GraspMissedError"
    assert "closed on nothing" in res.message
    _assert_safe(arm)


def test_minimum_tool_height_is_enforced_before_moving(model):
    ws = WorkspaceLimits(min_tool_z=0.05)  # the cylinder's axis lies at 3 cm: the TCP may not go there
    arm, seq = _cell(model, options=GraspOptions(workspace=ws))
    res = seq.run()
    assert res.failed_state in (State.PREGRASP.value, State.APPROACH.value) and res.error == "LimitError"
    assert "minimum tool height" in res.message
    _assert_safe(arm)
    tcp_z = [(model.fk(q) @ seq.opt.T_flange_tcp)[2, 3] for q in arm.history.q[::10]]
    assert min(tcp_z) > 0.05  # refused before moving: the TCP never went below the limit


def test_geometry_helpers_against_analytic_projections():
    rng = np.random.default_rng(7)
    p, d = np.array([0.5, 0.1, 0.03]), np.array([0.8, 0.6, 0.0])
    truth = CylinderAxis(p, d, RADIUS, "base")
    planes = []
    for k, eye in enumerate(([0.6, -0.2, 0.4], [0.3, 0.25, 0.35])):
        T_base_cam = look_at(np.array(eye), p + 0.02 * k * d)
        T_cam_base = inv_T(T_base_cam)
        lines = silhouette_lines(T_cam_base[:3, :3] @ p + T_cam_base[:3, 3], T_cam_base[:3, :3] @ d, RADIUS, K)
        dist = np.linalg.norm(np.cross(T_base_cam[:3, 3] - p, d / np.linalg.norm(d)))
        assert contour_distance(lines, K, RADIUS) == pytest.approx(dist, rel=1e-9)  # Eq. (1), exact
        planes.append(axis_plane(lines, K, T_base_cam))
    # two interpretation planes meet in the true axis, from any prior (float roundoff only)
    prior = CylinderAxis(p + rng.normal(0, 0.02, 3), d + rng.normal(0, 0.1, 3), RADIUS, "base")
    tri = triangulate_axis(prior, planes[0], planes[1])
    assert abs(abs(tri.direction @ truth.direction) - 1.0) < 1e-9
    assert truth.distance_to(tri.point) < 1e-9
    # nearly parallel silhouettes of an aligned view; a line moved off the silhouette is caught by both gates
    lines = silhouette_lines(np.array([0.0, 0.0, 0.45]), np.array([0.0, 1.0, 0.0]), RADIUS, K)
    assert contour_angle_deg(lines) < 1e-9
    shadowed = lines.copy()
    shadowed[1, 2] -= 10.0 * np.sign(shadowed[1, 0])  # 10 px outwards, as on a shadow's edge
    assert contour_distance(shadowed, K, RADIUS) < 0.94 * 0.45
    tilted = lines.copy()
    tilted[0, :2] = [np.cos(0.05), np.sin(0.05)]
    assert contour_angle_deg(tilted) > 2.0
    # turning about the axis keeps the view orthogonal to it and stops at straight down when clamped
    s = np.array([1.0, 0.0, -0.3])
    c = np.array([0.0, 1.0, 0.0])
    for ang in (0.1, 0.3, 1.5):
        out = turn_towards_down(s, c, ang, clamp=True)
        assert abs(out @ c) < 1e-12 and np.linalg.norm(out) == pytest.approx(1.0)
    np.testing.assert_allclose(turn_towards_down(s, c, 1.5, clamp=True), [0.0, 0.0, -1.0], atol=1e-12)


def test_first_view_miss_searches_and_bad_contours_are_rejected(model):
    arm, seq = _cell(model)
    exact = seq.wrist_perception
    calls = [0]

    def flaky(image, K_, radius):
        calls[0] += 1
        obs = exact(image, K_, radius)
        if calls[0] == 1:
            return WristObservation(False)  # the stereo-guided view misses
        if calls[0] == 2:
            bad = obs.lines.copy()
            bad[1, 2] -= 12.0 * np.sign(bad[1, 0])  # a silhouette on a shadow's edge
            return WristObservation(True, bad, obs.mono)
        return obs

    seq.wrist_perception = flaky
    res = seq.run()
    assert res.success, res.message
    assert any("looking again turned" in n for n in res.notes)
    assert any("rejected" in n for n in res.notes)
    assert len(res.missed_images) == 2
    _assert_safe(arm)


def test_repair_keeps_the_true_silhouette_on_a_rendered_view():
    import cv2

    from approach.viewpoint import viewpoint_pose
    from robots.sim.cell import make_lab_cell

    cell = make_lab_cell(4, radius=0.03)
    tr = cell.truth
    c = tr.cylinder
    T_view = viewpoint_pose(c.axis_point, c.axis_dir, [0.0, 0.3, -1.0], 0.45)
    q = cell.arm.model.ik(T_view @ inv_T(tr.T_flange_cam), q_near=cell.arm.joint_positions())
    cell.arm.move_joints(q)
    intr = cell.eye_in_hand.intrinsics
    image = cv2.undistort(cell.eye_in_hand.grab().image, intr.K, intr.dist)
    T_cam_base = inv_T(cell.truth.T_base_cam)
    p, d = T_cam_base[:3, :3] @ c.axis_point + T_cam_base[:3, 3], T_cam_base[:3, :3] @ c.axis_dir
    true_lines = silhouette_lines(p, d, c.radius, intr.K)
    D = float(np.linalg.norm(np.cross(p, d)))
    for bad in (0, 1):
        lines = true_lines.copy()
        centre_u = -(lines[:, 1] * 240 + lines[:, 2]) / lines[:, 0]
        outward = np.sign(centre_u[bad] - centre_u.mean())
        lines[bad, 2] -= 12.0 * outward * lines[bad, 0]  # the silhouette pushed 12 px outwards, onto the floor
        assert contour_distance(lines, intr.K, c.radius) < 0.9 * D  # the width test fails
        fixed, kept = repair_contours(image, lines, intr.K, c.radius, D, d)
        assert kept == 1 - bad
        # the rebuilt silhouette lies on the true one: 0.2 px at the image centre row (pinhole geometry, exact
        # distance and direction given here)
        u_fixed = -(fixed[bad, 1] * 240 + fixed[bad, 2]) / fixed[bad, 0]
        u_true = -(true_lines[bad, 1] * 240 + true_lines[bad, 2]) / true_lines[bad, 0]
        assert abs(u_fixed - u_true) < 0.2
    # a flat image gives no colour evidence: no repair
    assert repair_contours(np.zeros_like(image), lines, intr.K, c.radius, D, d) is None


def test_preview_plans_the_first_moves_without_moving_and_the_run_makes_them(model):
    """The dry run's preview: the stereo-guided viewpoint's joint target and largest joint change, and the grasp on the
    stereo estimate, each workspace-checked, with the arm still; the run it starts makes that first move."""
    arm, seq = _cell(model)
    q0 = arm.true_joint_positions()
    n_hist = arm.history.t.shape[0]
    p = seq.preview()
    assert p.ok, p.failure
    np.testing.assert_array_equal(arm.true_joint_positions(), q0)
    assert arm.history.t.shape[0] == n_hist  # not one cycle commanded
    assert [m.label.split()[0] for m in p.moves] == ["wrist", "pre-grasp", "approach", "lift"]
    first = p.moves[0]
    assert first.max_step_rad == pytest.approx(np.max(np.abs(first.q - q0))) and first.duration_s > 0
    assert any("wrist views 2..3" in s for s in p.after_first_image)
    res = seq.run(preview=p)
    assert res.success, res.message
    np.testing.assert_allclose(res.trajectories[0].q[-1], first.q, atol=1e-9)  # the move shown is the move made
    # exact perception: the grasp planned on the stereo estimate is where the run grasps (the refinement changes
    # nothing; the fingers may be turned half a revolution about the approach, the wrist camera elsewhere)
    T_run, T_pre = model.fk(res.trajectories[-2].q[-1]), model.fk(p.moves[2].q)
    assert np.linalg.norm(T_run[:3, 3] - T_pre[:3, 3]) < 1e-3  # 1 mm: IK tolerance
    assert abs(T_run[:3, 2] @ T_pre[:3, 2]) > np.cos(np.radians(0.1))  # the same approach direction
    with pytest.raises(ValueError, match="moved since the preview"):
        seq.run(preview=p)


def test_preview_reports_a_workspace_refusal_and_what_needs_the_images(model):
    ws = WorkspaceLimits(min_tool_z=0.05)  # the cylinder's axis lies at 3 cm: the grasp breaks the minimum height
    _, seq = _cell(model, options=GraspOptions(workspace=ws))
    p = seq.preview()
    assert not p.ok and not p.failure
    assert p.moves[0].check == "" and any("minimum tool height" in m.check for m in p.moves[1:])
    _, seq = _cell(model, seen=False)
    p = seq.preview()
    assert p.failure.startswith("detect_stereo") and p.moves == ()
    assert "the first viewpoint, its joint targets" in p.after_first_image[0]
