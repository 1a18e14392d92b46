"""What the bench scripts share on a real arm: operator errors, the robot flags, the UR driver built from them, and the
plan preview and confirmation before the first move.

- **Operator errors** (:func:`run_operator`): a wrong flag, a missing file, an unwritable ``--out``, no camera, no robot
  at the address, a refused model, a safety stop: one line on stderr that says what to do, exit code 2, no traceback.
  The typed errors caught are :data:`OPERATOR_ERRORS`; anything else is a bug and keeps its traceback.
  :class:`OperatorParser` makes argparse's own errors one line too.
- **Output folders** (:class:`OutputFolder`): checked writable before anything runs, created by the first write, and
  removed again on failure when this run created it and left nothing in it.
- **Robot flags** (:func:`add_robot_arguments`, :func:`add_gripper_arguments`, :func:`add_plan_arguments`) read into a
  validated :class:`RobotSettings`; :func:`connect_ur` builds the :class:`robots.ur.URDriver` they describe and
  :class:`ScaledDriver` makes its joint moves run at the chosen fraction of the arm's limits.
- **Camera flags** (:func:`add_camera_arguments`, :func:`add_stereo_camera_arguments`): ``--camera SPEC`` (a device
  index, a path or URL, ``module:Class``, or ``sim``), ``--width --height --fourcc``, and the stereo pair as
  ``--stereo-left/--stereo-right``, ``--stereo-side-by-side SPEC`` or ``--stereo-camera SPEC``; :func:`open_cli_camera`
  and :func:`open_cli_stereo` open them. ``sim`` is the simulator's: the library never imports it, so the caller (a
  script, the harness) passes the factory that builds it.
- **Plan preview** (:func:`preview_moves`, :func:`format_plan`, :func:`confirm`): the planned poses (mm, deg) and the
  largest joint change of each move, shown and confirmed before the first move (``--yes`` skips the prompt,
  ``--dry-run`` stops after the preview).

Frames: poses are ``base_link`` (README, "Conventions"). The UR pendant's Base feature is the controller's base, which
is ``base_link`` turned by 180 deg about z: it shows x and y negated (and the rotation vector's x and y too).
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn, TextIO

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.camera import (
    Camera,
    CameraError,
    CameraIntrinsics,
    StereoCamera,
    StereoPair,
    open_camera,
    open_stereo_camera,
)
from robots.driver import (
    Gripper,
    JointLimits,
    LimitError,
    RobotConnectionError,
    RobotDriver,
    RobotError,
    SafetyStatus,
    SafetyStopError,
    StaleDataError,
    WorkspaceLimits,
)
from robots.frames import inv_T, make_T, pose_from_T_rotvec
from robots.kinematics import ArmModel
from robots.ur import RobotiqGripper, RobotiqOptions, RobotModelError, ToolIOGripper, URDriver, UROptions
from robots.ur_models import UR_MODELS

__all__ = [
    "OPERATOR_ERRORS",
    "OperatorError",
    "OperatorParser",
    "OutputFolder",
    "PlannedMove",
    "RobotSettings",
    "ScaledDriver",
    "add_camera_arguments",
    "add_gripper_arguments",
    "add_plan_arguments",
    "add_robot_arguments",
    "add_stereo_camera_arguments",
    "arm_model",
    "board_center_from_tcp",
    "confirm",
    "connect_ur",
    "format_plan",
    "format_settings",
    "make_gripper",
    "open_cli_camera",
    "open_cli_stereo",
    "operator_message",
    "preview_moves",
    "robot_settings",
    "run_operator",
]

ROBOTIQ_MODEL_NAMES = ("2f-85", "2f-140", "hand-e")
"""The names :meth:`robots.ur.RobotiqOptions.for_model` knows (``--gripper-model``)."""

JOINT_LABELS = ("base", "shoulder", "elbow", "wrist 1", "wrist 2", "wrist 3")


# ------------------------------------------------------------------------------------------------ operator errors
class OperatorError(Exception):
    """A problem the operator fixes (a flag, a file, a cable, a prompt answered no); the message says how."""


OPERATOR_ERRORS: tuple[type[BaseException], ...] = (OperatorError, ValueError, OSError, RobotError, CameraError)
"""The errors :func:`run_operator` turns into one line and exit code 2."""


def _hint(e: BaseException) -> str:
    if isinstance(e, RobotModelError):
        return "give the --robot-model the controller reports"
    if isinstance(e, StaleDataError):
        return "check the network and the PC's load, or raise --stale-ms"
    if isinstance(e, RobotConnectionError):
        return "check --robot-ip, the network cable, and that the robot is on and in remote control"
    if isinstance(e, SafetyStopError):
        return "clear the stop on the pendant and check the cell"
    if isinstance(e, LimitError):
        return "nothing moved for this command; check --workspace-min/--workspace-max, --tcp and the plan (--dry-run)"
    if isinstance(e, CameraError):
        return "check --camera (device index or path) and that no other program holds the camera"
    if isinstance(e, FileNotFoundError):
        return "check the path"
    if isinstance(e, PermissionError):
        return "choose another --out or fix its permissions"
    return ""


def operator_message(e: BaseException) -> str:
    """``error: <what happened>; <what to do>`` on one line (newlines in the message are folded)."""
    text = " ".join(str(e).split()) or type(e).__name__
    if isinstance(e, OSError) and e.filename is not None and str(e.filename) not in text:
        text = f"{e.filename}: {text}"
    hint = _hint(e)
    return f"error: {text}" + (f"; {hint}" if hint and hint not in text else "")


def run_operator(main: Callable[[], int], *, stderr: TextIO | None = None) -> int:
    """Run ``main()`` and return its exit code; an operator error (:data:`OPERATOR_ERRORS`) prints
    :func:`operator_message` on stderr and returns 2, Ctrl-C returns 130. Other exceptions propagate (bugs)."""
    err = stderr if stderr is not None else sys.stderr
    try:
        return main()
    except KeyboardInterrupt:
        print("interrupted", file=err)
        return 130
    except OPERATOR_ERRORS as e:
        print(operator_message(e), file=err)
        return 2


class OperatorParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are one line (``prog: error: ...; see --help``), exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())}; see --help\n")


# ------------------------------------------------------------------------------------------------ output folders
class OutputFolder:
    """An output folder: checked before the run, created by the first write, removed on failure when left empty.

    Parameters
    ----------
    path : Path
        The folder (``--out``).
    flag : str
        The flag that named it, for the messages.
    """

    def __init__(self, path: str | os.PathLike, flag: str = "--out") -> None:
        self.path = Path(path)
        self.flag = flag
        self.existed = self.path.exists()

    def check_writable(self) -> Path:
        """Return the path if it (or its first existing parent) is a writable folder, else :class:`OperatorError`.
        Creates nothing."""
        p = self.path
        while not p.exists():
            p = p.parent
        if not p.is_dir():
            raise OperatorError(f"{self.flag} {self.path}: {p} is a file, not a folder; choose another {self.flag}")
        if not os.access(p, os.W_OK | os.X_OK):
            raise OperatorError(f"{self.flag} {self.path}: {p} is not writable; choose another {self.flag}")
        return self.path

    def discard_if_empty(self, ignore: Sequence[str] = ("session.json", "session.lock")) -> bool:
        """Remove the folder if this run created it and it holds no file but those named in ``ignore`` (a session's
        header without samples is not a result). Return whether it was removed."""
        if self.existed or not self.path.is_dir():
            return False
        if any(f.is_file() and f.name not in ignore for f in self.path.rglob("*")):
            return False
        shutil.rmtree(self.path, ignore_errors=True)
        return True

    def __enter__(self) -> OutputFolder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if exc_type is not None:
            self.discard_if_empty()


# ------------------------------------------------------------------------------------------------ robot flags
def _fraction(s: str) -> float:
    v = float(s)
    if not (math.isfinite(v) and 0.0 < v <= 1.0):
        raise argparse.ArgumentTypeError(f"{s} is not in (0, 1] (a fraction of the arm's joint limits)")
    return v


def _positive(s: str) -> float:
    v = float(s)
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"{s} is not a positive number")
    return v


def _non_negative(s: str) -> float:
    v = float(s)
    if not (math.isfinite(v) and v >= 0.0):
        raise argparse.ArgumentTypeError(f"{s} is not a number >= 0")
    return v


def _finite(s: str) -> float:
    v = float(s)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{s} is not a finite number")
    return v


def add_robot_arguments(
    p: argparse.ArgumentParser,
    *,
    speed_scale: float = 1 / 3,
    accel_scale: float = 0.035,
    settle_s: float | None = 0.5,
    speed_aliases: Sequence[str] = (),
) -> None:
    """The flags of every ``--robot ur`` path: model, timing, kinematic calibration, motion scaling, TCP, workspace,
    settle time. Defaults of the scaling and the settle time are the script's (the help prints them); the default
    scaling, 1/3 and 0.035, is ur_rtde's ``moveJ`` default on a UR5 (1.05 rad/s, 1.4 rad/s^2). ``settle_s=None``:
    no ``--settle-s`` (a script that does not wait after its moves)."""
    g = p.add_argument_group("real robot (with --robot ur)")
    g.add_argument("--robot-model", choices=tuple(UR_MODELS),
                   help="the arm; checked against what the controller reports (default: no check, the "
                   "example-robot-data UR5 kinematics)")  # fmt: skip
    g.add_argument("--calibration-file", type=Path,
                   help="the controller's factory kinematic calibration: a delta file (delta_theta, delta_a, delta_d, "
                   "delta_alpha) or ROS ur_calibration's YAML; needs --robot-model")  # fmt: skip
    g.add_argument("--stale-ms", type=_positive, default=None,
                   help=f"the robot's data may stand still this long (ms) before the run stops; more than one RTDE "
                   f"period (8 ms CB3, 2 ms e-Series); default {1e3 * UROptions().stale_s:.0f}")  # fmt: skip
    g.add_argument("--watchdog-hz", type=_positive, default=None,
                   help=f"the robot-side RTDE watchdog: the controller stops the program when this PC sends nothing "
                   f"for 1/Hz s (default {UROptions().watchdog_hz:g} Hz); lower it only on a loaded PC")  # fmt: skip
    g.add_argument("--rt-priority", type=int, default=None,
                   help="real-time priority of ur_rtde's receive threads (1..99; 0 = ur_rtde's default, -1 = leave "
                   "the scheduling alone)")  # fmt: skip
    g.add_argument("--speed-scale", *speed_aliases, dest="speed_scale", type=_fraction, default=speed_scale,
                   help=f"joint speed as a fraction of the arm's joint speed limits, in (0, 1] (default "
                   f"{speed_scale:.3g})")  # fmt: skip
    g.add_argument("--accel-scale", type=_fraction, default=accel_scale,
                   help=f"joint acceleration as a fraction of the arm's acceleration limits (40 rad/s^2), in (0, 1] "
                   f"(default {accel_scale:.3g})")  # fmt: skip
    g.add_argument("--tcp", type=_finite, nargs=3, metavar=("X", "Y", "Z"),
                   help="tool centre point on the flange (tool0 frame), m; the workspace is checked there")  # fmt: skip
    g.add_argument("--workspace-min", type=_finite, nargs=3, metavar=("X", "Y", "Z"),
                   help=f"workspace box, lower corner, base_link m (default {WorkspaceLimits().lower.tolist()})")
    g.add_argument("--workspace-max", type=_finite, nargs=3, metavar=("X", "Y", "Z"),
                   help=f"workspace box, upper corner, base_link m (default {WorkspaceLimits().upper.tolist()})")
    g.add_argument("--min-tool-z", type=_finite, default=None,
                   help=f"minimum height of the tool (TCP) above base_link, m (default {WorkspaceLimits().min_tool_z})")
    if settle_s is not None:
        g.add_argument("--settle-s", type=_non_negative, default=settle_s,
                       help=f"wait after each move before grabbing, s (default {settle_s})")  # fmt: skip


def _count(s: str) -> int:
    v = int(s)
    if not 0 <= v <= 255:
        raise argparse.ArgumentTypeError(f"{s} is not a Robotiq device count in 0..255")
    return v


def add_gripper_arguments(p: argparse.ArgumentParser) -> None:
    """``--gripper none|tool-io|robotiq``; for tool-io ``--gripper-close-pin``, ``--gripper-object-pin`` (the tool
    connector's digital I/O); for robotiq ``--gripper-model``, ``--gripper-speed``, ``--gripper-force`` (device counts
    0..255, the URCap socket on the controller's port 63352)."""
    g = p.add_argument_group("gripper (with --robot ur)")
    g.add_argument("--gripper", choices=("none", "tool-io", "robotiq"), default="none",
                   help="how the gripper is driven: tool-io = the tool connector's digital I/O "
                   "(robots.ur.ToolIOGripper); robotiq = a Robotiq gripper through its URCap's socket on the "
                   "controller (robots.ur.RobotiqGripper); none = no gripper")  # fmt: skip
    g.add_argument("--gripper-model", choices=ROBOTIQ_MODEL_NAMES, default="2f-85",
                   help="with --gripper robotiq: the gripper model, which sets its stroke (default 2f-85)")
    g.add_argument("--gripper-speed", type=_count, default=RobotiqOptions().speed,
                   help=f"with --gripper robotiq: finger speed, device count 0..255 over the model's speed range "
                   f"(2F-85: 20..150 mm/s; default {RobotiqOptions().speed})")  # fmt: skip
    g.add_argument("--gripper-force", type=_count, default=RobotiqOptions().force,
                   help=f"with --gripper robotiq: grip force, device count 0..255 over the model's force range "
                   f"(2F-85: 20..235 N; default {RobotiqOptions().force})")  # fmt: skip
    g.add_argument("--gripper-close-pin", type=int, choices=(0, 1), default=0,
                   help="tool digital output that closes the gripper (default 0)")
    g.add_argument("--gripper-object-pin", type=int, choices=(0, 1), default=0,
                   help="tool digital input that is set while an object is held (default 0)")


def add_plan_arguments(
    p: argparse.ArgumentParser, *, max_joint_step_deg: float = 90.0, dry_run_help: str | None = None
) -> None:
    """``--dry-run`` (``dry_run_help``: the script's own help for it), ``--yes``, ``--max-joint-step-deg``."""
    g = p.add_argument_group("plan and confirmation (with --robot ur)")
    g.add_argument("--dry-run", action="store_true",
                   help=dry_run_help or "connect, plan, print the planned poses (mm, deg) and the largest joint change "
                   "of each move (deg), and exit without moving (cameras are not opened)")  # fmt: skip
    g.add_argument("--yes", action="store_true",
                   help="move without asking (the plan is still printed); without it the plan must be confirmed at "
                   "the terminal, and a non-interactive run refuses")  # fmt: skip
    g.add_argument("--max-joint-step-deg", type=_positive, default=max_joint_step_deg,
                   help=f"refuse a planned move that turns any joint by more than this, deg (default "
                   f"{max_joint_step_deg:g}); no joint may turn more than one revolution over the plan")  # fmt: skip


@dataclass(frozen=True)
class RobotSettings:
    """What the robot flags say, checked. Lengths m, times s, scales fractions of the arm's limits.

    ``T_flange_tcp`` and ``workspace`` are None when not given (the script keeps its own default); ``gripper`` is
    ``"none"``, ``"tool-io"`` with its two pins, or ``"robotiq"`` with its model and speed and force counts.
    """

    robot_model: str | None = None
    calibration_file: Path | None = None
    stale_s: float | None = None  # s
    watchdog_hz: float | None = None  # Hz
    rt_priority: int | None = None
    speed_scale: float = 1 / 3  # of the joint speed limits
    accel_scale: float = 0.035  # of the joint acceleration limits
    T_flange_tcp: NDArray[np.float64] | None = None  # (4, 4), m
    workspace_lower: tuple[float, float, float] | None = None  # base_link, m
    workspace_upper: tuple[float, float, float] | None = None  # base_link, m
    min_tool_z: float | None = None  # m
    settle_s: float = 0.5
    gripper: str = "none"
    gripper_close_pin: int = 0
    gripper_object_pin: int = 0
    gripper_model: str = "2f-85"  # a key of robots.ur's ROBOTIQ_MODELS
    gripper_speed: int = RobotiqOptions().speed  # SPE device count, 0..255
    gripper_force: int = RobotiqOptions().force  # FOR device count, 0..255

    def workspace(self, default: WorkspaceLimits | None = None) -> WorkspaceLimits:
        """The box of the flags, each part not given taken from ``default`` (:class:`WorkspaceLimits` when None)."""
        d = default if default is not None else WorkspaceLimits()
        lo = np.array(self.workspace_lower, dtype=np.float64) if self.workspace_lower is not None else d.lower
        hi = np.array(self.workspace_upper, dtype=np.float64) if self.workspace_upper is not None else d.upper
        z = self.min_tool_z if self.min_tool_z is not None else d.min_tool_z
        if np.any(lo >= hi):
            raise OperatorError(f"the workspace box is empty: --workspace-min {lo.tolist()} must be below "
                                f"--workspace-max {hi.tolist()} on every axis (m, base_link)")  # fmt: skip
        if not lo[2] <= z < hi[2]:
            raise OperatorError(f"--min-tool-z {z} m must lie inside the workspace box's z range "
                                f"[{lo[2]}, {hi[2]}) m")  # fmt: skip
        return WorkspaceLimits(lower=lo, upper=hi, min_tool_z=float(z))


def robot_settings(args: argparse.Namespace) -> RobotSettings:
    """:class:`RobotSettings` from the flags of :func:`add_robot_arguments` (and :func:`add_gripper_arguments`, when
    added); :class:`OperatorError` for combinations argparse cannot check."""
    if args.calibration_file is not None and args.robot_model is None:
        raise OperatorError("--calibration-file needs --robot-model (the nominal table the deltas apply to)")
    if args.rt_priority is not None and not -1 <= args.rt_priority <= 99:
        raise OperatorError(f"--rt-priority {args.rt_priority}: use 1..99, 0 (ur_rtde's default) or -1")
    T_tcp = None
    if args.tcp is not None:
        if float(np.linalg.norm(args.tcp)) > 1.0:
            raise OperatorError(f"--tcp {args.tcp}: a tool centre point more than 1 m from the flange (m, not mm?)")
        T_tcp = make_T(np.eye(3), args.tcp)
    return RobotSettings(
        robot_model=args.robot_model,
        calibration_file=args.calibration_file,
        stale_s=None if args.stale_ms is None else args.stale_ms / 1e3,
        watchdog_hz=args.watchdog_hz,
        rt_priority=args.rt_priority,
        speed_scale=args.speed_scale,
        accel_scale=args.accel_scale,
        T_flange_tcp=T_tcp,
        workspace_lower=None if args.workspace_min is None else tuple(args.workspace_min),
        workspace_upper=None if args.workspace_max is None else tuple(args.workspace_max),
        min_tool_z=args.min_tool_z,
        settle_s=getattr(args, "settle_s", 0.0),
        gripper=getattr(args, "gripper", "none"),
        gripper_close_pin=getattr(args, "gripper_close_pin", 0),
        gripper_object_pin=getattr(args, "gripper_object_pin", 0),
        gripper_model=getattr(args, "gripper_model", "2f-85"),
        gripper_speed=getattr(args, "gripper_speed", RobotiqOptions().speed),
        gripper_force=getattr(args, "gripper_force", RobotiqOptions().force),
    )


def arm_model(s: RobotSettings, T_flange_tcp: ArrayLike | None = None) -> ArmModel:
    """The arm of the settings (``ArmModel.for_robot`` with the calibration file, else the example-robot-data UR5),
    with a ``tcp`` frame at ``T_flange_tcp`` (the flags' ``--tcp`` wins) when there is one."""
    model = ArmModel.for_robot(s.robot_model, s.calibration_file) if s.robot_model else ArmModel.ur5()
    tcp = s.T_flange_tcp if s.T_flange_tcp is not None else T_flange_tcp
    if tcp is not None:
        model.add_frame("tcp", model.flange_frame, np.asarray(tcp, dtype=np.float64))
    return model


def make_gripper(host: str, s: RobotSettings) -> Gripper | None:
    """The gripper of the settings on the controller at ``host``: :class:`robots.ur.ToolIOGripper` on its two pins,
    :class:`robots.ur.RobotiqGripper` (``RobotiqOptions.for_model(model, speed=..., force=...)``; nothing is
    connected until its first command), or None for ``"none"``.

    Raises
    ------
    ValueError
        An unknown gripper kind or Robotiq model, a count outside 0..255.
    """
    if s.gripper == "none":
        return None
    if s.gripper == "tool-io":
        return ToolIOGripper(close_output=s.gripper_close_pin, object_input=s.gripper_object_pin)
    if s.gripper == "robotiq":
        opts = RobotiqOptions.for_model(s.gripper_model, speed=s.gripper_speed, force=s.gripper_force)
        return RobotiqGripper(host, opts)
    raise ValueError(f"unknown gripper {s.gripper!r}: use none, tool-io or robotiq")


def connect_ur(
    host: str | None,
    s: RobotSettings,
    *,
    workspace: WorkspaceLimits | None = None,
    T_flange_tcp: ArrayLike | None = None,
    need_gripper: bool = False,
) -> URDriver:
    """Connect to the UR controller at ``host`` as the settings say; ``workspace`` and ``T_flange_tcp`` are the
    script's defaults for what the flags leave out. The workspace is checked at the ``tcp`` frame when there is one.

    Raises
    ------
    OperatorError
        Without a host, or without a gripper when ``need_gripper``.
    robots.driver.RobotConnectionError, RobotModelError, ValueError, FileNotFoundError
        From the model, the calibration file and the driver's connect.
    """
    if not host:
        raise OperatorError("--robot ur needs --robot-ip (the controller's address)")
    gripper = make_gripper(host, s)
    if gripper is None and need_gripper:
        raise OperatorError("this run opens and closes a gripper: say how it is driven with --gripper tool-io "
                            "(and --gripper-close-pin / --gripper-object-pin) or --gripper robotiq (and "
                            "--gripper-model)")  # fmt: skip
    ws = s.workspace(workspace)
    model = arm_model(s, T_flange_tcp)
    opts = UROptions(
        **({} if s.stale_s is None else {"stale_s": s.stale_s}),
        **({} if s.watchdog_hz is None else {"watchdog_hz": s.watchdog_hz}),
        **({} if s.rt_priority is None else {"rt_priority": s.rt_priority}),
    )
    tool = "tcp" if "tcp" in model.frame_names else model.flange_frame
    return URDriver(host, model=model, robot_model=s.robot_model, workspace=ws, tool_frame=tool, gripper=gripper,
                    options=opts)  # fmt: skip


class ScaledDriver:
    """A :class:`~robots.driver.RobotDriver` whose ``move_joints`` runs at fractions of the arm's limits.

    ``move_joints(q)`` without a speed uses ``speed_scale * min(limits.velocity)`` rad/s and ``accel_scale *
    min(limits.acceleration)`` rad/s^2 (the driver's check is against the smallest joint limit); everything else is
    the wrapped driver's.
    """

    def __init__(self, driver: RobotDriver, speed_scale: float, accel_scale: float) -> None:
        for name, v in (("speed_scale", speed_scale), ("accel_scale", accel_scale)):
            if not (math.isfinite(v) and 0.0 < v <= 1.0):
                raise ValueError(f"{name} must be in (0, 1], got {v}")
        self.driver = driver
        lim = driver.limits
        self.speed = float(speed_scale * np.min(lim.velocity))  # rad/s
        self.acceleration = float(accel_scale * np.min(lim.acceleration))  # rad/s^2

    @property
    def limits(self) -> JointLimits:
        return self.driver.limits

    @property
    def gripper(self) -> Gripper:
        return self.driver.gripper

    def connect(self) -> None:
        self.driver.connect()

    def close(self) -> None:
        self.driver.close()

    def joint_positions(self) -> NDArray[np.float64]:
        return self.driver.joint_positions()

    def joint_velocities(self) -> NDArray[np.float64]:
        return self.driver.joint_velocities()

    def flange_pose(self) -> NDArray[np.float64]:
        return self.driver.flange_pose()

    def move_joints(
        self, q: NDArray[np.float64], speed: float | None = None, acceleration: float | None = None
    ) -> None:
        self.driver.move_joints(q, self.speed if speed is None else speed,
                                self.acceleration if acceleration is None else acceleration)  # fmt: skip

    def servo_joints(self, q: NDArray[np.float64], dt: float = 0.002) -> None:
        self.driver.servo_joints(q, dt)

    def stop(self) -> None:
        self.driver.stop()

    def safety_status(self) -> SafetyStatus:
        return self.driver.safety_status()

    def rearm(self) -> None:
        self.driver.rearm()


def format_settings(driver: URDriver, s: RobotSettings) -> str:
    """The motion settings a run will use, in their units, and where the tool is now (shown before a run)."""
    m, ws = driver.model, driver.workspace
    q = driver.joint_positions()
    T_base_tool = m.fk(q, driver.tool_frame)
    tcp_mm = 1e3 * (inv_T(m.fk(q, m.flange_frame)) @ T_base_tool)[:3, 3]
    calib = f", kinematic calibration {s.calibration_file}" if s.calibration_file else ""
    return "\n".join([
        f"robot at {driver.host}: model {driver.robot_model or 'not checked (example-robot-data UR5)'}{calib}",
        f"  speed {s.speed_scale:.3g} and acceleration {s.accel_scale:.3g} of the joint limits",
        f"  {driver.tool_frame} on the flange at {np.round(tcp_mm, 1).tolist()} mm",
        f"  workspace (base_link) {np.round(1e3 * ws.lower).tolist()} .. {np.round(1e3 * ws.upper).tolist()} mm, "
        f"{driver.tool_frame} at least {1e3 * ws.min_tool_z:.0f} mm high",
        f"  {driver.tool_frame} now at {np.round(1e3 * T_base_tool[:3, 3], 1).tolist()} mm (base_link)",
    ])  # fmt: skip


def add_board_center_arguments(p: argparse.ArgumentParser) -> None:
    """``--board-center X Y Z``, ``--board-center-here`` and ``--board-standoff-m``: where the floor board lies
    for the arm scripts (read by :func:`board_center_from_tcp` for ``--board-center-here``)."""
    p.add_argument(
        "--board-center", type=float, nargs=3, metavar=("X", "Y", "Z"),
        help="board centre in base_link, m (with --robot ur; the board lies flat, face up). The pendant's Base view "
        "shows x and y negated: enter -X, -Y, Z of what it shows",
    )  # fmt: skip
    p.add_argument(
        "--board-center-here", action="store_true",
        help="with --robot ur: take the board centre from the current TCP (or flange): point the tool's z axis at "
        "the board centre from --board-standoff-m away (straight down: the centre is that far below the TCP)",
    )  # fmt: skip
    p.add_argument("--board-standoff-m", type=float, default=0.0,
                   help="with --board-center-here: TCP to board centre along the TCP's z axis, m (default 0: a "
                   "pointer tip touching the centre)")  # fmt: skip


def board_center_from_tcp(T_base_tcp: ArrayLike, standoff_m: float) -> NDArray[np.float64]:
    """The board centre (3,) in ``base_link``, m: ``standoff_m`` along the TCP's z axis from the TCP.

    Jog the tool so that it points at the board centre (its z axis, out of the flange, through the centre) from
    ``standoff_m`` away; with the tool pointing straight down that is the centre ``standoff_m`` below the TCP. With a
    pointer tip touching the centre, ``standoff_m = 0``.
    """
    T = np.asarray(T_base_tcp, dtype=np.float64)
    if not (math.isfinite(standoff_m) and standoff_m >= 0):
        raise OperatorError(f"--board-standoff-m must be >= 0 m, got {standoff_m}")
    return T[:3, 3] + standoff_m * T[:3, 2]


# ------------------------------------------------------------------------------------------------ camera flags
SIM = "sim"
"""The camera spec of the simulated cell (resolved by the caller's factory, never by the library)."""


def add_camera_arguments(p: argparse.ArgumentParser, *, default: str | None = "0", help_extra: str = "") -> None:
    """``--camera SPEC`` and ``--width``, ``--height`` (px), ``--fourcc`` (four characters, e.g. MJPG)."""
    g = p.add_argument_group("camera")
    g.add_argument("--camera", default=default,
                   help="the (eye-in-hand) camera: a device index (0 = /dev/video0), a path or URL, module:Class (a "
                   "lab's own driver, see robots.camera.open_camera) or sim (the simulated cell rendered from the "
                   f"pose the robot reports){help_extra}" + (f"; default {default}" if default else ""))  # fmt: skip
    g.add_argument("--width", type=int, default=None, help="ask the camera for this picture width, px (checked)")
    g.add_argument("--height", type=int, default=None, help="ask the camera for this picture height, px (checked)")
    g.add_argument("--fourcc", default=None, help="ask the camera for this pixel format, four characters (e.g. MJPG)")


def add_stereo_camera_arguments(p: argparse.ArgumentParser, *, left: str | None = None, right: str | None = None,
                                aliases: Sequence[str] = ()) -> None:  # fmt: skip
    """The stereo pair: ``--stereo-left/--stereo-right SPEC`` (two cameras), ``--stereo-side-by-side SPEC`` (one
    picture, two halves) or ``--stereo-camera SPEC`` (``module:Class`` of a stereo driver, or ``sim``, the simulated
    cell's fixed pair). ``aliases``: older names of the left and right flags."""
    g = p.add_argument_group("stereo pair")
    la, ra = ((aliases[0],), (aliases[1],)) if aliases else ((), ())
    g.add_argument("--stereo-left", *la, dest="stereo_left", default=left,
                   help="left stereo camera: device index, path or URL, module:Class" + (f" (default {left})" if left
                   else ""))  # fmt: skip
    g.add_argument("--stereo-right", *ra, dest="stereo_right", default=right,
                   help="right stereo camera, as --stereo-left" + (f" (default {right})" if right else ""))
    g.add_argument("--stereo-side-by-side", metavar="SPEC", default=None,
                   help="one device giving both pictures side by side (left half, right half)")
    g.add_argument("--stereo-camera", metavar="SPEC", default=None,
                   help="a stereo driver class (module:Class, a robots.camera.StereoCamera) or sim (the simulated "
                   "cell's fixed pair)")  # fmt: skip


def _size_args(args: argparse.Namespace) -> dict[str, object]:
    for flag in ("width", "height"):
        v = getattr(args, flag, None)
        if v is not None and v < 1:
            raise OperatorError(f"--{flag} {v}: need a positive number of pixels")
    return {"width": getattr(args, "width", None), "height": getattr(args, "height", None),
            "fourcc": getattr(args, "fourcc", None)}  # fmt: skip


def open_cli_camera(
    args: argparse.Namespace,
    intrinsics: CameraIntrinsics | None,
    sim: Callable[..., Camera] | None = None,
    *,
    spec: str | None = None,
) -> Camera:
    """The camera of ``--camera`` (or ``spec``) with ``--width --height --fourcc``, reporting ``intrinsics``.

    ``sim(intrinsics=..., width=..., height=..., fourcc=...)`` builds the ``sim`` camera (the caller's: the
    simulator is the harness's); without it ``sim`` is refused.

    Raises
    ------
    OperatorError
        ``sim`` without a factory; a size that is not positive.
    robots.camera.CameraError
        From opening the device or the class.
    """
    s = spec if spec is not None else args.camera
    size = _size_args(args)
    if s is None:
        raise OperatorError("no camera: give --camera (a device index, a path or URL, module:Class, or sim)")
    if str(s).strip() == SIM:
        if sim is None:
            raise OperatorError("--camera sim renders the simulated cell; this run has no simulated cell to render")
        return sim(intrinsics=intrinsics, **size)
    return open_camera(str(s), intrinsics, **size)


def open_cli_stereo(
    args: argparse.Namespace,
    left_intrinsics: CameraIntrinsics | None,
    right_intrinsics: CameraIntrinsics | None,
    sim: Callable[..., StereoCamera] | None = None,
) -> StereoCamera:
    """The stereo pair of :func:`add_stereo_camera_arguments`' flags, reporting the given intrinsics.

    ``--stereo-side-by-side`` or ``--stereo-camera`` win over ``--stereo-left/--stereo-right`` (which may be a
    script's defaults). ``sim`` builds the simulated pair (``--stereo-camera sim``, or ``sim`` as ``--stereo-left``)
    with ``left_intrinsics=..., right_intrinsics=..., width=..., height=..., fourcc=...``.

    Raises
    ------
    OperatorError
        No stereo flag, both --stereo-side-by-side and --stereo-camera, one of left/right only, ``sim`` without a
        factory.
    robots.camera.CameraError
        From opening the devices.
    """
    size = _size_args(args)
    sbs, cls = args.stereo_side_by_side, args.stereo_camera
    left, right = args.stereo_left, args.stereo_right
    if left is not None and str(left).strip() == SIM and right in (None, SIM):
        cls, left, right = SIM, None, None
    ways = [w for w, v in (("--stereo-side-by-side", sbs), ("--stereo-camera", cls)) if v is not None]
    if len(ways) > 1:
        raise OperatorError(f"give the stereo pair one way, not {' and '.join(ways)}")
    if cls is not None and str(cls).strip() == SIM:
        if sim is None:
            raise OperatorError("--stereo-camera sim renders the simulated cell; this run has none to render")
        return sim(left_intrinsics=left_intrinsics, right_intrinsics=right_intrinsics, **size)
    if sbs is not None or cls is not None:
        return open_stereo_camera(str(sbs if sbs is not None else cls), left_intrinsics, right_intrinsics, **size)
    if left is None or right is None:
        raise OperatorError("the stereo pair needs --stereo-left and --stereo-right (or --stereo-side-by-side, "
                            "--stereo-camera)")  # fmt: skip
    cam_left = open_camera(str(left), left_intrinsics, **size)
    return StereoPair(cam_left, open_camera(str(right), right_intrinsics, **size))


# ------------------------------------------------------------------------------------------------ plan preview
@dataclass(frozen=True)
class PlannedMove:
    """One planned move: its plan index, joint target (6,) rad (None: skipped, ``note`` says why), the pose it reaches
    ``T_base_frame`` (4, 4), and its largest joint change from the previous target (rad) and which joint that is;
    ``label`` names it instead of the index, ``note`` of a planned move is printed after it."""

    index: int
    q: NDArray[np.float64] | None
    T_base_frame: NDArray[np.float64] | None
    max_step_rad: float
    joint: int
    note: str = ""
    label: str = ""  # printed instead of the plan index (e.g. "wrist view 1"), with ``note`` after the move


def preview_moves(
    model: ArmModel,
    q_start: ArrayLike,
    targets: Sequence[tuple[int, NDArray[np.float64] | None]],
    frame: str | None = None,
    notes: Mapping[int, str] | None = None,
) -> list[PlannedMove]:
    """The moves of ``targets`` (plan index, q or None) from ``q_start`` (6,) rad, in order, with the pose of
    ``frame`` (default the ``tcp`` frame when the model has one, else the flange) and each move's largest joint
    change from the previous reached target; ``notes`` explain skipped targets."""
    fr = frame or ("tcp" if "tcp" in model.frame_names else model.flange_frame)
    q_prev = np.asarray(q_start, dtype=np.float64)
    out = []
    for k, q in targets:
        if q is None:
            out.append(PlannedMove(k, None, None, math.nan, -1, (notes or {}).get(k, "unreachable")))
            continue
        dq = np.abs(np.asarray(q, dtype=np.float64) - q_prev)
        j = int(np.argmax(dq))
        out.append(PlannedMove(k, np.asarray(q, dtype=np.float64), model.fk(q, fr), float(dq[j]), j))
        q_prev = np.asarray(q, dtype=np.float64)
    return out


def format_plan(moves: Sequence[PlannedMove], frame: str = "tcp") -> str:
    """One line per move: position (mm) and rotation vector (deg) in ``base_link``, the largest joint change (deg)."""
    lines = [f"planned moves ({frame} in base_link: x y z mm, rotation vector rx ry rz deg; the pendant's Base view "
             "shows x, y, rx, ry negated):"]  # fmt: skip
    n_ok = 0
    for m in moves:
        name = f"  {m.label}:" if m.label else f"  {m.index:3d}:"
        if m.q is None or m.T_base_frame is None:
            lines.append(f"{name} skipped ({m.note})")
            continue
        n_ok += 1
        p = pose_from_T_rotvec(m.T_base_frame)
        xyz, rv = 1e3 * p[:3], np.degrees(p[3:])
        where = "\n    " if m.label else " "
        lines.append(f"{name}{where}{xyz[0]:+8.1f} {xyz[1]:+8.1f} {xyz[2]:+8.1f} mm  {rv[0]:+7.1f} {rv[1]:+7.1f} "
                     f"{rv[2]:+7.1f} deg  largest joint change {math.degrees(m.max_step_rad):6.1f} deg "
                     f"({JOINT_LABELS[m.joint]})" + (f"; {m.note}" if m.note else ""))  # fmt: skip
    steps = [m.max_step_rad for m in moves if m.q is not None]
    worst = f"; largest joint change {math.degrees(max(steps)):.1f} deg" if steps else ""
    lines.append(f"{n_ok} moves planned, {len(moves) - n_ok} skipped{worst}")
    return "\n".join(lines)


def confirm(question: str, *, yes: bool, stdin: TextIO | None = None, stdout: TextIO | None = None) -> None:
    """Ask ``question`` (y/N) at the terminal before the arm moves; return when confirmed.

    Raises
    ------
    OperatorError
        When stdin is not a terminal and ``yes`` is False (nobody can answer), or when the answer is not yes.
    """
    if yes:
        return
    inp = stdin if stdin is not None else sys.stdin
    out = stdout if stdout is not None else sys.stdout
    if inp is None or not inp.isatty():
        raise OperatorError("refusing to move the arm without confirmation: stdin is not a terminal; check the plan "
                            "with --dry-run, then run with --yes")  # fmt: skip
    out.write(f"{question} [y/N] ")
    out.flush()
    answer = inp.readline().strip().lower()
    if answer not in ("y", "yes"):
        raise OperatorError("not confirmed at the prompt: nothing moved")


def review_plan(
    model: ArmModel,
    q0: ArrayLike,
    targets: Sequence[tuple[int, NDArray[np.float64] | None]],
    *,
    frame: str,
    notes: dict[int, str] | None = None,
    dry_run: bool,
    yes: bool,
    question: str,
    min_poses: int = 1,
    too_few: str,
    ask: bool = True,
) -> bool:
    """Show the plan before the arm moves: print it (:func:`preview_moves`, :func:`format_plan` in ``frame``), stop
    for a dry run, refuse too few reachable poses, then :func:`confirm` (``ask`` False: a simulated arm, no question).

    ``too_few`` is the refusal message; ``{n}`` in it is replaced by the number of reachable poses and ``question``'s
    ``{n}`` likewise. Returns False after a dry run (nothing moved; the caller exits 0), True when the arm may move.

    Raises
    ------
    OperatorError
        Fewer than ``min_poses`` reachable poses, or no confirmation.
    """
    print(format_plan(preview_moves(model, q0, targets, notes=notes), frame))
    if dry_run:
        print("dry run: nothing moved")
        return False
    n = sum(q is not None for _, q in targets)
    if n < min_poses:
        raise OperatorError(too_few.format(n=n))
    if ask:
        confirm(question.format(n=n), yes=yes)
    return True


# ------------------------------------------------------------------------------------------------ argument types
def _count_at_least(s: str, lo: int) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not an integer") from None
    if v < lo:
        raise argparse.ArgumentTypeError(f"{s} is not a count >= {lo}")
    return v


def positive_int(s: str) -> int:
    """argparse ``type``: an integer >= 1 (a count of frames, poses, trials); refused at parse time with exit 2."""
    return _count_at_least(s, 1)


def non_negative_int(s: str) -> int:
    """argparse ``type``: an integer >= 0 (0 meaning "none", e.g. ``--trials 0``)."""
    return _count_at_least(s, 0)


def positive_float(s: str) -> float:
    """argparse ``type``: a finite number > 0 (a length in metres, a time in seconds: the flag names the unit)."""
    return _positive(s)
