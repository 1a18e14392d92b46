"""Simulated cameras: an eye-in-hand camera on the arm's flange and a stereo pair fixed in the cell.

:class:`SimEyeInHandCamera` implements :class:`robots.camera.Camera` (``intrinsics``, ``grab() -> Frame``);
:class:`SimStereoCamera` implements :class:`robots.camera.StereoCamera` (``left_intrinsics``,
``right_intrinsics``, ``grab() -> StereoFrame``) and, through its left camera's ``intrinsics``, the
attributes of :class:`~robots.camera.Camera` too. Both render the current
:class:`~robots.sim.scene.Scene` with :func:`robots.sim.render.render`, then apply the water model.
Their mounting poses are hidden ground truth: an algorithm under test gets pictures and intrinsics only;
the poses (and the last render's depth, ids, masks, exact board corners) are read through the explicit
``truth`` property, by tests and evaluation scripts.

Time: the eye-in-hand camera takes the arm's sim clock (``pose_source.time``) when it has one. The
stereo pair has its own clock (``1 / fps`` per grab, or a ``clock()`` callable); its mounting may move
with time (``T_base_stereo`` given as a callable of ``t``, e.g. a floating support rocking), and with
``unsync_dt != 0`` the right picture is taken ``unsync_dt`` seconds after the left one, at the rig pose
of that moment, which is the paper's cause of failed stereo matches.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.camera import CameraIntrinsics, Frame, StereoFrame
from robots.driver import RobotDriver
from robots.frames import as_T, inv_T
from robots.sim.arm import SimArm
from robots.sim.gripper_view import FingerGeometry, finger_boxes
from robots.sim.render import Render, RenderOptions, render
from robots.sim.scene import Scene
from robots.sim.water import WaterModel, apply_water, get_water

__all__ = [
    "EyeInHandTruth",
    "SimEyeInHandCamera",
    "SimStereoCamera",
    "StereoTruth",
]

PoseFn = Callable[[float], NDArray[np.float64]]  # t (s) -> T_base_x (4, 4)
# Where the eye-in-hand camera reads the TRUE flange pose: the simulated arm (its truth and clock), a driver
# (its reported pose; its ``time`` when it has one), or a callable returning ``T_base_flange`` (4, 4).
FlangeSource = SimArm | RobotDriver | Callable[[], NDArray[np.float64]]


@dataclass(frozen=True)
class EyeInHandTruth:
    """Hidden truth of the eye-in-hand camera: mounting, pose and render of the last ``grab()`` (None before).

    Poses (4, 4) in the arm's base frame; ``timestamp`` s on the camera's clock.
    """

    T_flange_cam: NDArray[np.float64]
    T_base_flange: NDArray[np.float64] | None
    T_base_cam: NDArray[np.float64] | None
    render: Render | None
    timestamp: float | None
    water: WaterModel


@dataclass(frozen=True)
class StereoTruth:
    """Hidden truth of the stereo pair at the last ``grab()`` (poses None before the first grab).

    ``T_base_stereo`` is the LEFT camera's pose at the left exposure, ``T_base_right`` the right camera's
    pose at the right exposure (they differ from a rigid pair by the rig motion during ``unsync_dt``).
    """

    T_right_left: NDArray[np.float64]
    T_base_stereo: NDArray[np.float64] | None
    T_base_right: NDArray[np.float64] | None
    left: Render | None
    right: Render | None
    unsync_dt: float
    water: WaterModel


def _pose_fn(pose: ArrayLike | PoseFn, name: str) -> PoseFn:
    """``pose`` as a function of time: a callable as it is, a fixed (4, 4) pose (checked) as a constant."""
    if callable(pose):
        return pose  # type: ignore[return-value]
    T = as_T(pose, name).copy()
    return lambda t: T


class SimEyeInHandCamera:
    """A camera rigidly mounted on the flange at the hidden ``T_flange_cam`` (4, 4); a :class:`robots.camera.Camera`.

    Parameters
    ----------
    pose_source : SimArm, RobotDriver or callable
        Gives the flange pose at each grab: a :class:`~robots.sim.arm.SimArm` (its ``true_pose("flange")``
        and ``time`` are used), any object with ``flange_pose()`` (and optionally ``time``, s), or a
        callable ``f() -> T_base_flange``. Without a ``time`` the camera's clock ticks ``1 / fps`` per grab.
    scene, intrinsics : what is rendered, and how.
    T_flange_cam : (4, 4)
        The hidden mounting.
    water : preset name or :class:`~robots.sim.water.WaterModel`.
    seed : seeds the water model's noise (``np.random.default_rng(seed)``).
    supersample, render_options : passed to :func:`~robots.sim.render.render`.
    fps : grabs per second of the internal clock, Hz.
    fingers : :class:`~robots.sim.gripper_view.FingerGeometry`, optional
        Render the gripper's fingers hanging from the flange (they appear at the picture's bottom edge and
        in the truth's ids as ``finger:k``, after the scene's own distractors). None (default): not drawn.

    Raises
    ------
    ValueError
        A ``pose_source`` of none of those kinds, or a ``T_flange_cam`` that is not a rigid transform.
    """

    def __init__(
        self,
        pose_source: FlangeSource,
        scene: Scene,
        intrinsics: CameraIntrinsics,
        T_flange_cam: ArrayLike,
        *,
        water: str | WaterModel = "air",
        seed: int | None = None,
        supersample: bool = False,
        render_options: RenderOptions | None = None,
        fps: float = 30.0,
        fingers: FingerGeometry | None = None,
    ) -> None:
        if not (isinstance(pose_source, SimArm) or hasattr(pose_source, "flange_pose") or callable(pose_source)):
            raise ValueError("pose_source must be a SimArm, an object with flange_pose(), or a callable returning T")
        self._src = pose_source
        self.scene = scene
        self._intr = intrinsics
        self._T_flange_cam = as_T(T_flange_cam, "T_flange_cam").copy()
        self.water = get_water(water)
        self._rng = np.random.default_rng(seed)
        self._opts = render_options or RenderOptions(supersample=supersample)
        self._period = 1.0 / fps
        self._count = 0
        self._last: tuple[NDArray, NDArray, Render, float] | None = None
        self.fingers = fingers

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The camera's intrinsics (not hidden: a calibration would find them)."""
        return self._intr

    def _flange_and_time(self) -> tuple[NDArray[np.float64], float]:
        src = self._src
        if isinstance(src, SimArm):
            T = src.true_pose("flange")
        elif hasattr(src, "flange_pose"):
            T = src.flange_pose()
        else:
            T = src()
        t = float(src.time) if hasattr(src, "time") else self._count * self._period
        return as_T(T, "T_base_flange"), t

    def grab(self) -> Frame:
        """Render the scene from the current flange pose (water applied) and return the picture."""
        T_base_flange, t = self._flange_and_time()
        T_base_cam = T_base_flange @ self._T_flange_cam
        scene = self.scene
        if self.fingers is not None:
            scene = scene.with_distractors(*scene.distractors, *finger_boxes(T_base_flange, self.fingers))
        r = render(scene, self._intr, T_base_cam, options=self._opts)
        image = apply_water(r.image, r.depth, self.water, self._rng, K=self._intr.K)
        self._count += 1
        self._last = (T_base_flange, T_base_cam, r, t)
        return Frame(image, t)

    @property
    def truth(self) -> EyeInHandTruth:
        """Hidden ground truth (for tests and evaluation only)."""
        if self._last is None:
            return EyeInHandTruth(self._T_flange_cam.copy(), None, None, None, None, self.water)
        Tf, Tc, r, t = self._last
        return EyeInHandTruth(self._T_flange_cam.copy(), Tf.copy(), Tc.copy(), r, t, self.water)


class SimStereoCamera:
    """A stereo pair: LEFT camera at the hidden ``T_base_stereo``, right at ``T_base_stereo @ inv(T_right_left)``.

    A :class:`robots.camera.StereoCamera`; ``intrinsics`` is the left camera's.

    Parameters
    ----------
    scene : what is rendered.
    left, right : the two cameras' intrinsics.
    T_base_stereo : (4, 4) or callable ``t -> T_base_stereo``
        The left camera's pose, fixed or moving with time (a floating support).
    T_right_left : (4, 4)
        Maps left-camera points to the right camera (for a rig with the right camera 0.1 m to the right:
        translation ``(-0.1, 0, 0)``).
    water : preset name or :class:`~robots.sim.water.WaterModel`.
    unsync_dt : float, s
        The right exposure lags the left one by this much (0 = synchronized).
    clock : callable, optional
        Time (s) of the next left exposure; default an internal clock at ``fps`` (Hz).
    seed : seeds the water model's noise.
    supersample, render_options : passed to :func:`~robots.sim.render.render`.

    Raises
    ------
    ValueError
        A non-finite ``unsync_dt``, ``fps <= 0``, or a pose that is not a rigid transform.
    """

    def __init__(
        self,
        scene: Scene,
        left: CameraIntrinsics,
        right: CameraIntrinsics,
        T_base_stereo: ArrayLike | PoseFn,
        T_right_left: ArrayLike,
        *,
        water: str | WaterModel = "air",
        unsync_dt: float = 0.0,
        clock: Callable[[], float] | None = None,
        fps: float = 10.0,
        seed: int | None = None,
        supersample: bool = False,
        render_options: RenderOptions | None = None,
    ) -> None:
        if not np.isfinite(unsync_dt):
            raise ValueError(f"unsync_dt must be finite (s), got {unsync_dt}")
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.scene = scene
        self._left, self._right = left, right
        self._pose = _pose_fn(T_base_stereo, "T_base_stereo")
        self._T_right_left = as_T(T_right_left, "T_right_left").copy()
        self.water = get_water(water)
        self.unsync_dt = float(unsync_dt)
        self._clock = clock
        self._period = 1.0 / fps
        self._count = 0
        self._rng = np.random.default_rng(seed)
        self._opts = render_options or RenderOptions(supersample=supersample)
        self._last: tuple[NDArray, NDArray, Render, Render] | None = None

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The left camera's intrinsics (the :class:`~robots.camera.Camera` attribute)."""
        return self._left

    @property
    def left_intrinsics(self) -> CameraIntrinsics:
        """The left camera's intrinsics."""
        return self._left

    @property
    def right_intrinsics(self) -> CameraIntrinsics:
        """The right camera's intrinsics."""
        return self._right

    def grab(self, rng: np.random.Generator | None = None) -> StereoFrame:
        """Render left at ``t`` and right at ``t + unsync_dt`` (each at the rig pose of its moment).

        ``rng``: draws this frame's water noise (one seed per frame makes a frame independent of the frames
        before it); None: the camera's own seeded generator."""
        t = float(self._clock()) if self._clock is not None else self._count * self._period
        self._count += 1
        T_left = as_T(self._pose(t), "T_base_stereo(t)")
        T_left_r = as_T(self._pose(t + self.unsync_dt), "T_base_stereo(t + dt)") if self.unsync_dt else T_left
        T_right = T_left_r @ inv_T(self._T_right_left)
        rl = render(self.scene, self._left, T_left, options=self._opts)
        rr = render(self.scene, self._right, T_right, options=self._opts)
        g = self._rng if rng is None else rng
        il = apply_water(rl.image, rl.depth, self.water, g, K=self._left.K)
        ir = apply_water(rr.image, rr.depth, self.water, g, K=self._right.K)
        self._last = (T_left, T_right, rl, rr)
        return StereoFrame(Frame(il, t), Frame(ir, t + self.unsync_dt), t)

    def pose_at(self, t: float) -> NDArray[np.float64]:
        """Hidden truth: the left camera's pose ``T_base_stereo`` at time ``t``."""
        return as_T(self._pose(t), "T_base_stereo(t)").copy()

    @property
    def truth(self) -> StereoTruth:
        """Hidden ground truth (for tests and evaluation only)."""
        if self._last is None:
            return StereoTruth(self._T_right_left.copy(), None, None, None, None, self.unsync_dt, self.water)
        Tl, Tr, rl, rr = self._last
        return StereoTruth(self._T_right_left.copy(), Tl.copy(), Tr.copy(), rl, rr, self.unsync_dt, self.water)
