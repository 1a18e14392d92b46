"""A Universal Robots driver over ``ur_rtde`` that cannot hang, crash or move blindly.

``ur_rtde`` (SDU Robotics) is the only link to the real arm, and it has failure modes a caller cannot
survive in-process (measured with ur_rtde 1.6.5): its constructors block for 90 s and more holding the
GIL when a peer accepts the connection and never answers; after a dropped link its control interface
reconnects by itself in a background thread and can segfault racing ``servoJ``; ``isConnected()`` stays
True on a frozen stream; a protective stop makes ``moveJ`` return False instead of raising. So:

1. **Preflight** (:func:`probe_controller`): a TCP connect to ``host``:30004 with a 1 s timeout and a
   minimal RTDE "request protocol version" package, whose answer must arrive within 1 s, tell "nothing
   there" (refused / unreachable) from "something silent there" before ur_rtde is ever constructed.
   The dashboard server (29999) must greet within the same timeout. Both failures raise
   :class:`~robots.driver.RobotConnectionError` with a message naming the cause, in < 3 s.
2. **Isolation**: ur_rtde lives in a child process, a fresh ``python -c`` interpreter started with
   ``subprocess`` (so it never re-runs the caller's script, as ``multiprocessing``'s spawn would), fed small
   pickled requests through a socket pair. The parent waits on each answer with a timeout and kills the child
   when it hangs or dies (a segfault shows up as exit code -11); the caller's process stays responsive.
3. **Health from data, not from flags**: a sampler thread in the child copies the robot state into a shared
   memory page every millisecond, with the robot's RTDE ``timestamp`` and since when it has not advanced.
   The parent reads it without a round trip, also while a request is pending. No advance for
   ``stale_cycles`` robot cycles -> :class:`~robots.driver.StaleDataError`; ``isConnected()`` is never used.
   A sampler that stops publishing (a hung child) or a dead child -> :class:`~robots.driver.RobotConnectionError`.
4. **Latching**: a stale stream, a dropped link, a dead child, a stopped control script, a protective or
   emergency stop all *latch* a fault: streaming stops, the child is stopped (servoStop/stopJ if it still
   answers) and killed, so ur_rtde's reconnect thread dies with it, and every later command raises
   :class:`~robots.driver.FaultLatchedError` until :meth:`URDriver.rearm` (which reconnects afresh and
   refuses while the robot still reports a safety stop).
5. **Robot-side watchdog**: ``setWatchdog(watchdog_hz)`` makes the controller stop the control script when
   no RTDE input arrives for ``1 / watchdog_hz`` s; the child kicks it while idle, so a killed or hung child
   stops the robot within 100 ms (default 10 Hz).
6. **Every command is checked before it is sent** (never clamped): no NaN, shapes, joint position limits,
   speed/acceleration limits, per-cycle servo step ``|q - q_prev| <= v_max * dt``, and the tool frame inside
   the workspace box and above the minimum height through our own FK (:class:`robots.kinematics.ArmModel`),
   sampled along the joint-space line a ``moveJ`` follows.
7. **Frames at this edge only**: the controller reports the TCP as ``[x, y, z, rx, ry, rz]`` (m, rotation
   vector) in its own base frame, the URDF's ``base``, which is ``base_link`` (our ``base``) turned 180 deg
   about z (``base_link-base_fixed_joint``, rpy 0 0 -pi). :func:`T_base_flange_from_ur_pose` converts it
   once; on connect the driver checks that the robot's TCP pose matches our FK of its joint angles
   (wrong robot type or a TCP offset would otherwise silently invalidate the workspace checks).

RTDE is asked only for ``timestamp, actual_q, actual_qd, actual_TCP_pose, safety_status_bits,
robot_status_bits`` (ur_rtde's control interface sets up its own register recipe).

Gripper: :class:`ToolIOGripper` drives a gripper wired to the tool connector (one tool digital output closes
it, one tool digital input reports an object), through ur_rtde's ``RTDEIOInterface``; any other
:class:`~robots.driver.Gripper` can be passed in; without one, :class:`NullGripper` raises a clear error.

References: Universal Robots, "Real-Time Data Exchange (RTDE) Guide" (package format, safety status
bits); ur_rtde 1.6 documentation (RTDEControlInterface, setWatchdog, servoJ parameters and the
real-time-priority advice for 500 Hz loops).
"""

from __future__ import annotations

import contextlib
import json
import math
import mmap
import multiprocessing.connection as mpc
import os
import socket
import struct
import subprocess
import sys
import tempfile
import time
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.driver import (
    FaultLatchedError,
    Gripper,
    JointLimits,
    LimitError,
    RobotConnectionError,
    RobotError,
    SafetyStatus,
    SafetyStopError,
    StaleDataError,
    WorkspaceLimits,
)

if TYPE_CHECKING:
    from robots.kinematics import ArmModel

__all__ = [
    "DASHBOARD_PORT",
    "RTDE_PORT",
    "T_BASE_URBASE",
    "NullGripper",
    "ToolIOGripper",
    "URDriver",
    "UROptions",
    "T_base_flange_from_ur_pose",
    "probe_controller",
    "ur_pose_from_T_base_flange",
]

RTDE_PORT = 30004
DASHBOARD_PORT = 29999

# T_base_link_base of the UR URDFs (joint "base_link-base_fixed_joint", rpy 0 0 -pi): the controller's
# base frame is our base_link turned by pi about z. Rz(-pi) == Rz(pi).
T_BASE_URBASE: NDArray[np.float64] = np.diag([-1.0, -1.0, 1.0, 1.0])
T_BASE_URBASE.setflags(write=False)

# RTDE safety_status_bits (RTDE guide): which bits mean the arm is held by a safety function.
_PROTECTIVE_BITS = (1 << 2) | (1 << 4) | (1 << 8) | (1 << 9) | (1 << 10)  # protective, safeguard, violation, fault
_EMERGENCY_BITS = (1 << 5) | (1 << 6) | (1 << 7)  # system / robot / any emergency stop
_PROGRAM_RUNNING_BIT = 1 << 1  # robot_status_bits bit 1

# The variables the driver reads; RTDE streams nothing else to the receive interface.
RTDE_VARIABLES = (
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_TCP_pose",
    "safety_status_bits",
    "robot_status_bits",
)
TOOL_IO_VARIABLES = ("actual_digital_input_bits", "actual_digital_output_bits")  # only with a ToolIOGripper


@dataclass(frozen=True)
class UROptions:
    """Tunables of :class:`URDriver`. Times in seconds, frequencies in Hz.

    probe_timeout_s: TCP connect and first-answer timeout of the preflight, per port.
    start_timeout_s: the child process must construct the ur_rtde interfaces (script upload) within this.
    call_timeout_s: a request to the child must be answered within this.
    sampler_timeout_s: the child's state sampler (1 kHz) must have published within this, else it is hung.
    rtde_frequency_hz: RTDE output rate (500 on e-Series, 125 on CB3).
    stale_cycles: the robot timestamp may stand still for this many RTDE cycles before the data is stale
        (3 = 6 ms at 500 Hz, for a real controller and a machine following ur_rtde's real-time advice; raise it
        on a loaded machine without real-time priority, where scheduling alone can delay samples that long).
    watchdog_hz: robot-side RTDE watchdog (``setWatchdog``); 0 disables it (not recommended).
    rt_priority: real-time priority of ur_rtde's receive threads (passed to both interfaces; 0 = ur_rtde's default,
        which takes the maximum on a real-time kernel, < 0 = leave the scheduling alone).
    servo_lookahead_s, servo_gain: passed to ``servoJ`` (ur_rtde ranges 0.03..0.2 s, 100..2000).
    stop_deceleration: rad/s^2 of ``stopJ`` on stop/close.
    move_poll_s: period of the health/arrival checks during a blocking ``move_joints``.
    move_timeout_margin_s: a move may take this much longer than its trapezoidal profile before it is stopped.
    goal_tolerance_rad: a move has arrived when every joint is this close to the target ...
    rest_velocity: ... and slower than this (rad/s).
    path_samples: points of the joint-space line checked against the workspace before a move.
    model_check_tol_m, model_check_tol_rad: robot TCP pose vs our FK at connect; a larger gap is refused.
    """

    probe_timeout_s: float = 1.0
    start_timeout_s: float = 10.0
    call_timeout_s: float = 1.0
    sampler_timeout_s: float = 0.25
    rtde_frequency_hz: float = 500.0
    stale_cycles: int = 3
    watchdog_hz: float = 10.0
    rt_priority: int = 0
    servo_lookahead_s: float = 0.1
    servo_gain: float = 300.0
    stop_deceleration: float = 2.0
    move_poll_s: float = 0.004
    move_timeout_margin_s: float = 2.0
    goal_tolerance_rad: float = 1e-3
    rest_velocity: float = 1e-2
    path_samples: int = 50
    model_check_tol_m: float = 5e-3
    model_check_tol_rad: float = 1e-2

    def __post_init__(self) -> None:
        for name in ("probe_timeout_s", "start_timeout_s", "call_timeout_s", "rtde_frequency_hz", "move_poll_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"UROptions.{name} must be a positive number, got {v!r}")
        if self.stale_cycles < 1:
            raise ValueError(f"UROptions.stale_cycles must be >= 1, got {self.stale_cycles}")
        if not (0.03 <= self.servo_lookahead_s <= 0.2 and 100 <= self.servo_gain <= 2000):
            raise ValueError("servo_lookahead_s must be in [0.03, 0.2] s and servo_gain in [100, 2000] (ur_rtde)")


# --------------------------------------------------------------------------------------------- frames


def T_base_flange_from_ur_pose(pose: ArrayLike) -> NDArray[np.float64]:
    """``T_base_flange`` (4, 4) in ``base_link`` from a controller TCP pose ``[x, y, z, rx, ry, rz]`` (m, rad).

    The controller's pose is ``T_urbase_tcp`` (translation + rotation vector) in URDF ``base``; with no TCP
    offset the TCP is the flange ``tool0``. ``T_base_flange = T_base_urbase @ T_urbase_tcp``.
    """
    from robots.frames import T_from_pose_rotvec

    return T_BASE_URBASE @ T_from_pose_rotvec(pose)


def ur_pose_from_T_base_flange(T_base_flange: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`T_base_flange_from_ur_pose`: ``[x, y, z, rx, ry, rz]`` in the controller's base."""
    from robots.frames import as_T, pose_from_T_rotvec

    return pose_from_T_rotvec(T_BASE_URBASE @ as_T(T_base_flange, "T_base_flange"))  # T_BASE_URBASE is its own inverse


# --------------------------------------------------------------------------------------------- preflight


def _check_host(host: object) -> str:
    if not isinstance(host, str) or not host.strip():
        raise ValueError(f"host must be the robot's IP address or name as a non-empty string, got {host!r}")
    return host.strip()


def probe_controller(host: str, timeout_s: float = 1.0) -> None:
    """Raise :class:`RobotConnectionError` unless a UR controller answers at ``host`` (RTDE and dashboard).

    RTDE (30004): TCP connect within ``timeout_s``, then a "request protocol version" package (header
    ``uint16 size, uint8 'V'``, payload ``uint16 2``) must be answered by a 'V' package within ``timeout_s``.
    Dashboard (29999): the greeting line must arrive within ``timeout_s``. Worst case ~4 x ``timeout_s``
    when everything connects and nothing answers; 1 x when nothing listens.
    """
    host = _check_host(host)
    where = f"{host}:{RTDE_PORT}"
    try:
        sock = socket.create_connection((host, RTDE_PORT), timeout=timeout_s)
    except ConnectionRefusedError:
        raise RobotConnectionError(
            f"nothing listens at {where} (connection refused): is the controller on, booted, and the IP right?"
        ) from None
    except TimeoutError:
        raise RobotConnectionError(
            f"no TCP answer from {where} within {timeout_s:.1f} s: host down, unreachable, or firewalled"
        ) from None
    except OSError as exc:
        raise RobotConnectionError(f"cannot reach {where}: {exc}") from None
    with sock:
        sock.settimeout(timeout_s)
        try:
            sock.sendall(struct.pack(">HBH", 5, ord("V"), 2))  # RTDE_REQUEST_PROTOCOL_VERSION, version 2
            head = _recv_exact(sock, 3)
        except TimeoutError:
            raise RobotConnectionError(
                f"a peer at {where} accepted the connection but did not answer an RTDE protocol-version "
                f"request within {timeout_s:.1f} s (silent peer: not a UR controller, or its RTDE server hung)"
            ) from None
        except (OSError, ConnectionError) as exc:
            raise RobotConnectionError(
                f"the peer at {where} closed the connection during the RTDE handshake: {exc}"
            ) from None
        size, kind = struct.unpack(">HB", head)
        if kind != ord("V") or size < 4:
            raise RobotConnectionError(f"the peer at {where} does not speak RTDE (answered package type {kind})")
    where = f"{host}:{DASHBOARD_PORT}"
    try:
        with socket.create_connection((host, DASHBOARD_PORT), timeout=timeout_s) as dash:
            dash.settimeout(timeout_s)
            greeting = dash.recv(256)
    except ConnectionRefusedError:
        raise RobotConnectionError(f"RTDE answers but nothing listens at {where} (dashboard server)") from None
    except TimeoutError:
        raise RobotConnectionError(
            f"the dashboard server at {where} did not greet within {timeout_s:.1f} s (silent peer)"
        ) from None
    except OSError as exc:
        raise RobotConnectionError(f"cannot reach the dashboard server at {where}: {exc}") from None
    if not greeting.startswith(b"Connected"):
        raise RobotConnectionError(f"unexpected dashboard greeting at {where}: {greeting[:60]!r}")


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("connection closed by the peer")
        buf += chunk
    return buf


# --------------------------------------------------------------------------------------------- child process


# Layout of the state the child publishes in shared memory (float64 slots), guarded by a sequence counter.
_SEQ, _SAMPLED, _TS, _TS_SINCE = 0, 1, 2, 3
_Q, _QD, _POSE = slice(4, 10), slice(10, 16), slice(16, 22)
_SBITS, _RBITS, _DIN, _DOUT = 22, 23, 24, 25
_N_SLOTS = 26
_TOOL_BIT0 = 16  # tool digital inputs/outputs are bits 16-17 of actual_digital_input/output_bits


def _child_entry() -> None:
    """``python -c`` entry point of the child: argv = connection fd, state file, host, JSON config."""
    fd, path, host, cfg = int(sys.argv[1]), sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
    with open(path, "r+b") as f:
        mm = mmap.mmap(f.fileno(), 8 * _N_SLOTS)
    shared = np.ndarray((_N_SLOTS,), dtype=np.float64, buffer=mm)
    _child_main(mpc.Connection(fd), shared, host, cfg)


def _child_main(conn: Any, shared: Any, host: str, cfg: dict[str, Any]) -> None:
    """Body of the ur_rtde process: construct the interfaces, then serve requests until told or orphaned.

    A sampler thread copies the receive interface's state into ``shared`` every millisecond (seqlock:
    the counter is odd while a write is in progress), with the monotonic time of the sample and of the
    last change of the robot timestamp, so the parent judges staleness without a round trip, even while
    this process is blocked inside a ur_rtde call. Requests are tuples ``(name, *args)``; every answer is
    ``("ok", result)`` or ``("error", text)``.
    """
    import threading

    import rtde_control
    import rtde_receive

    parent = os.getppid()
    frequency, watchdog_hz, prio = cfg["frequency"], cfg["watchdog_hz"], cfg["rt_priority"]
    io = None
    try:
        r = rtde_receive.RTDEReceiveInterface(host, frequency, list(cfg["variables"]), False, False, prio)
        c = rtde_control.RTDEControlInterface(
            host, frequency, rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT, 50002, prio
        )
        if cfg["tool_io"]:
            import rtde_io

            io = rtde_io.RTDEIOInterface(host)
        c.setTcp([0.0] * 6)  # the TCP is the flange: poses from the robot are T_urbase_tool0
        if watchdog_hz > 0:  # last: from here on this process must kick it every 1 / watchdog_hz s
            c.setWatchdog(watchdog_hz)
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises RobotConnectionError
        conn.send(("error", f"ur_rtde could not connect: {type(exc).__name__}: {exc}"))
        return

    done = threading.Event()

    def sample_forever() -> None:
        last_ts, since = math.nan, time.monotonic()
        while not done.is_set():
            ts = r.getTimestamp()
            q, qd, pose = r.getActualQ(), r.getActualQd(), r.getActualTCPPose()
            sbits, rbits = r.getSafetyStatusBits(), r.getRobotStatus()
            din, dout = (r.getActualDigitalInputBits(), r.getActualDigitalOutputBits()) if io else (0, 0)
            now = time.monotonic()
            if ts != last_ts:
                last_ts, since = ts, now
            shared[_SEQ] += 1  # odd: write in progress
            shared[_SAMPLED], shared[_TS], shared[_TS_SINCE] = now, ts, since
            shared[_Q], shared[_QD], shared[_POSE] = q, qd, pose
            shared[_SBITS], shared[_RBITS] = float(sbits), float(rbits)
            shared[_DIN], shared[_DOUT] = float(din), float(dout)  # exact: the tool bits are below 2^53
            shared[_SEQ] += 1
            time.sleep(0.001)

    sampler = threading.Thread(target=sample_forever, name="rtde-sampler", daemon=True)
    sampler.start()
    last_input = time.monotonic()
    kick_period = 1.0 / (3.0 * watchdog_hz) if watchdog_hz > 0 else math.inf
    servoing = False

    def shutdown() -> None:
        # servoStop/stopJ on exit, then end the control script; the sockets close with this process.
        done.set()
        with contextlib.suppress(Exception):
            if servoing:
                c.servoStop()
            c.stopJ(2.0)
            c.stopScript()

    conn.send(("ok", None))
    while True:
        try:
            ready = conn.poll(kick_period if math.isfinite(kick_period) else 0.1)
        except (EOFError, OSError):
            ready, parent = False, -1
        if os.getppid() != parent:  # orphaned: stop the arm and leave
            shutdown()
            return
        if time.monotonic() - last_input > kick_period:
            c.kickWatchdog()  # proves to the controller that this process is alive
            last_input = time.monotonic()
        if not ready:
            continue
        try:
            req = conn.recv()
        except (EOFError, OSError):
            shutdown()
            return
        name, args = req[0], req[1:]
        try:
            result: Any = None
            if name == "servoj":
                q, dt, lookahead, gain = args
                result = bool(c.servoJ(list(q), 0.0, 0.0, dt, lookahead, gain))
                servoing = True
            elif name == "speedj":
                qd, a = args
                result = bool(c.speedJ(list(qd), a, 0.0))  # runs until speedStop; the parent times it
            elif name == "speed_stop":
                (dec,) = args
                result = bool(c.speedStop(dec))
            elif name == "tool_out":
                index, value = args
                if io is None:
                    raise ValueError("no RTDE IO interface (the driver was built without a tool-I/O gripper)")
                result = bool(io.setToolDigitalOut(index, value))
            elif name == "movej":
                q, v, a = args
                result = bool(c.moveJ(list(q), v, a, True))  # async: the parent watches the state meanwhile
            elif name == "stop":
                (dec,) = args
                # Both return at once (servoStop kills the servo thread, stopJ runs asynchronously), so this
                # loop keeps kicking the watchdog while the arm decelerates; the parent polls for rest.
                if servoing:
                    c.servoStop(dec)
                    servoing = False
                result = bool(c.stopJ(dec, True))
            elif name == "close":
                shutdown()
                conn.send(("ok", None))
                return
            else:
                raise ValueError(f"unknown request {name!r}")
            if name != "tool_out":  # every control command writes input_int_register_0: a watchdog kick
                last_input = time.monotonic()
            conn.send(("ok", result))
        except Exception as exc:  # noqa: BLE001 - the parent turns it into a typed error
            conn.send(("error", f"{name}: {type(exc).__name__}: {exc}"))


class _Child:
    """Parent-side handle on the ur_rtde process: start, read its shared state, request with timeout, kill.

    ``health`` is called every 2 ms while an answer is awaited; it raises (after killing the child through
    the driver's latch) when the shared state shows a fault, so a blocked request cannot hide one.
    """

    def __init__(self, host: str, options: UROptions, tool_io: bool = False) -> None:
        # The state page: a small file in /dev/shm (RAM) mapped by both processes, unlinked once both have it.
        fd, path = tempfile.mkstemp(prefix="ur_rtde-state-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
        try:
            os.ftruncate(fd, 8 * _N_SLOTS)
            self._mm = mmap.mmap(fd, 8 * _N_SLOTS)
        finally:
            os.close(fd)
        self.shared = np.ndarray((_N_SLOTS,), dtype=np.float64, buffer=self._mm)
        ours, theirs = socket.socketpair()
        self.conn = mpc.Connection(os.dup(ours.fileno()))
        ours.close()
        cfg = {
            "frequency": options.rtde_frequency_hz,
            "watchdog_hz": options.watchdog_hz,
            "rt_priority": options.rt_priority,
            "variables": list(RTDE_VARIABLES + (TOOL_IO_VARIABLES if tool_io else ())),
            "tool_io": tool_io,
        }
        env = dict(os.environ)  # the child imports robots.ur from wherever this process found it
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", "from robots.ur import _child_entry; _child_entry()",
                 str(theirs.fileno()), path, host, json.dumps(cfg)],
                pass_fds=(theirs.fileno(),), env=env, stdin=subprocess.DEVNULL,
            )  # fmt: skip
        finally:
            theirs.close()
        self.host = host
        self._finalizer = weakref.finalize(self, _end_process, self.proc, self.conn)
        try:
            self._answer(options.start_timeout_s, "connect", None)
        except RobotError:
            self.kill()
            raise
        finally:
            with contextlib.suppress(OSError):
                os.unlink(path)  # both sides have it mapped (or the child is gone)

    def read(self, timeout_s: float) -> tuple[float, float, float, list[float], int, int] | None:
        """(sampled_at, timestamp, ts_since, values[24], safety_bits, status_bits); None before the first sample
        or when no consistent copy could be taken within ``timeout_s`` (a writer stuck mid-write)."""
        deadline = time.monotonic() + timeout_s
        while True:
            seq = float(self.shared[_SEQ])
            vals = self.shared.copy()
            if seq == vals[_SEQ] and int(seq) % 2 == 0:
                if seq == 0:
                    return None
                return vals[_SAMPLED], vals[_TS], vals[_TS_SINCE], vals, int(vals[_SBITS]), int(vals[_RBITS])
            if time.monotonic() > deadline:
                return None
            time.sleep(1e-4)  # the writer was preempted mid-write (it shares its GIL with ur_rtde calls)

    def request(self, timeout_s: float, health: Any, *req: Any) -> Any:
        try:
            self.conn.send(req)
        except (OSError, ValueError):
            raise self._died(req[0]) from None
        return self._answer(timeout_s, req[0], health)

    def _died(self, what: str) -> RobotConnectionError:
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=0.5)  # it closed the pipe: let it finish dying to read its exit code
        code = self.proc.returncode
        self.kill()
        how = f"signal {-code}" + (" (segfault)" if code == -11 else "") if code and code < 0 else f"code {code}"
        return RobotConnectionError(f"the ur_rtde process for {self.host} died during {what!r} (exit {how})")

    def _answer(self, timeout_s: float, what: str, health: Any) -> Any:
        deadline = time.monotonic() + timeout_s
        msg = None
        ready = False
        try:
            while not ready and time.monotonic() < deadline:
                ready = self.conn.poll(0.002)
                if not ready and health is not None:
                    health()
            msg = self.conn.recv() if ready else None
        except (EOFError, OSError):
            msg, ready = None, True
        if msg is None:
            if ready:
                raise self._died(what)
            self.kill()
            raise RobotConnectionError(
                f"the ur_rtde process for {self.host} did not answer {what!r} within {timeout_s:.2f} s (hung); "
                "it was killed"
            )
        if msg[0] == "error":
            raise RobotConnectionError(f"ur_rtde at {self.host}: {msg[1]}")
        return msg[1]

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self, timeout_s: float) -> None:
        with contextlib.suppress(RobotError):
            if self.alive():
                self.request(timeout_s, None, "close")
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=0.2)
        self.kill()  # ur_rtde's disconnect() only sleeps; the kernel closes the sockets of a dead process

    def kill(self) -> None:
        """Kill now (a fault: the child may be hung or racing a reconnect). Garbage collection and interpreter
        exit instead run the graceful path: "close" (servoStop, stopJ, stopScript), then kill."""
        if self._finalizer.alive:
            self._finalizer.detach()
            _end_process(self.proc, self.conn, graceful=False)


def _end_process(proc: subprocess.Popen, conn: Any, graceful: bool = True) -> None:
    """Ask the child to stop the arm and its script (when it still answers), then kill it. Runs at most once."""
    with contextlib.suppress(Exception):
        if graceful and proc.poll() is None:
            conn.send(("close",))
            conn.poll(1.0)
    with contextlib.suppress(Exception):
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=2.0)
    with contextlib.suppress(Exception):
        conn.close()


# --------------------------------------------------------------------------------------------- driver


@dataclass(frozen=True)
class _State:
    timestamp: float  # s, robot clock
    q: NDArray[np.float64]  # (6,) rad
    qd: NDArray[np.float64]  # (6,) rad/s
    tcp_pose: NDArray[np.float64]  # (6,) controller base, m / rotation vector
    safety_bits: int
    status_bits: int
    age_s: float  # how long the robot timestamp had not advanced when the child last sampled it (s, wall clock)
    sample_age_s: float  # how old the child's last sample is (s); large = the ur_rtde process is stuck
    digital_in: int = 0  # actual_digital_input_bits (tool inputs: bits 16-17); only with a ToolIOGripper
    digital_out: int = 0  # actual_digital_output_bits


class NullGripper:
    """Placeholder gripper of a :class:`URDriver` built without one: every call raises a clear error."""

    def _fail(self) -> None:
        raise RobotError(
            "URDriver has no gripper: ur_rtde drives the arm only. Pass gripper=<a robots.driver.Gripper> "
            "(e.g. one on the tool digital outputs or the gripper's own interface) to URDriver(...)"
        )

    def open(self) -> None:
        self._fail()

    def close(self) -> bool:
        self._fail()
        return False

    def width(self) -> float:
        self._fail()
        return math.nan

    def grasp_detected(self) -> bool:
        self._fail()
        return False


class ToolIOGripper:
    """A gripper wired to the UR tool connector: one tool digital output closes it, one tool input says "held".

    For grippers with an I/O interface (pneumatic, or electric ones in I/O mode with an "object detected"
    output). The output is set through ur_rtde's ``RTDEIOInterface`` in the driver's child process and read back,
    with the input, from RTDE (``actual_digital_output_bits`` / ``actual_digital_input_bits``, tool bits 16-17).

    There is no width sensor: :meth:`width` is ``open_width`` when open, ``closed_width`` when closed on nothing,
    and NaN while holding an object (its width is unknown). ``settle_s`` is how long a stroke takes.
    Pass it to :class:`URDriver` (``gripper=ToolIOGripper(...)``); it is unusable on its own.
    """

    def __init__(
        self,
        close_output: int = 0,
        object_input: int = 0,
        *,
        open_width: float = 0.085,
        closed_width: float = 0.0,
        settle_s: float = 0.3,
    ) -> None:
        for name, v in (("close_output", close_output), ("object_input", object_input)):
            if v not in (0, 1):
                raise ValueError(f"{name} must be tool digital I/O 0 or 1 (the UR tool connector has two), got {v!r}")
        if not (math.isfinite(open_width) and open_width > 0 and 0 <= closed_width < open_width):
            raise ValueError(f"need 0 <= closed_width < open_width (m), got {closed_width}, {open_width}")
        if not (math.isfinite(settle_s) and settle_s >= 0):
            raise ValueError(f"settle_s must be >= 0 s, got {settle_s}")
        self.close_output = int(close_output)
        self.object_input = int(object_input)
        self.open_width = float(open_width)
        self.closed_width = float(closed_width)
        self.settle_s = float(settle_s)
        self._driver: weakref.ReferenceType[URDriver] | None = None

    def _bind(self, driver: URDriver) -> None:
        self._driver = weakref.ref(driver)

    def _arm(self) -> URDriver:
        d = self._driver() if self._driver is not None else None
        if d is None:
            raise RobotError("this ToolIOGripper is not attached to a URDriver: pass it as URDriver(gripper=...)")
        return d

    def _set(self, closed: bool) -> None:
        d = self._arm()
        d._call(d.options.call_timeout_s, "tool_out", self.close_output, closed)
        d._wait(self.settle_s)
        if self._closed() != closed:
            raise RobotError(
                f"tool output {self.close_output} reads back {'open' if closed else 'closed'} after "
                f"{self.settle_s:.2f} s: the gripper did not follow the command"
            )

    def _closed(self) -> bool:
        return bool(self._arm()._poll().digital_out >> (_TOOL_BIT0 + self.close_output) & 1)

    def open(self) -> None:
        self._set(False)

    def close(self) -> bool:
        self._set(True)
        return self.grasp_detected()

    def width(self) -> float:
        if not self._closed():
            return self.open_width
        return math.nan if self.grasp_detected() else self.closed_width

    def grasp_detected(self) -> bool:
        st = self._arm()._poll()
        closed = st.digital_out >> (_TOOL_BIT0 + self.close_output) & 1
        return bool(closed and st.digital_in >> (_TOOL_BIT0 + self.object_input) & 1)


class URDriver:
    """A UR arm through ur_rtde in a supervised child process (see the module docstring).

    Parameters
    ----------
    host : the controller's IP address (ur_rtde's ports are fixed: 30004 RTDE, 29999 dashboard, 30003 script).
    model : the arm model used for the workspace checks and the pose cross-check (default UR5).
    workspace : tool box and minimum height in ``base_link`` (default :class:`WorkspaceLimits`).
    tool_frame : model frame that must stay inside the workspace (e.g. a gripper ``tcp`` added to the model).
    gripper : the gripper, if any; default :class:`NullGripper`.
    options : :class:`UROptions`.
    connect : connect in the constructor (``connect()`` is then a no-op).

    Besides the :class:`~robots.driver.RobotDriver` methods: :meth:`speed_joints` (``speedJ``). Not thread-safe:
    drive it from one thread (the 500 Hz loop); the ur_rtde process serialises everything it is sent anyway.
    """

    def __init__(
        self,
        host: str,
        *,
        model: ArmModel | None = None,
        workspace: WorkspaceLimits | None = None,
        tool_frame: str = "tool0",
        gripper: Gripper | None = None,
        options: UROptions | None = None,
        connect: bool = True,
    ) -> None:
        self.host = _check_host(host)
        self.options = options if options is not None else UROptions()
        if connect:
            probe_controller(self.host, self.options.probe_timeout_s)  # fail fast, before loading the arm model
        from robots.kinematics import ArmModel  # Pinocchio: 0.4 s to import

        self.model = model if model is not None else ArmModel.ur5()
        if self.model.nq != 6:
            raise ValueError(f"URDriver drives 6-joint arms; the model has {self.model.nq} joints")
        self.model.frame_id(tool_frame)  # ValueError naming the known frames when unknown
        self.tool_frame = tool_frame
        self.workspace = workspace if workspace is not None else WorkspaceLimits()
        self._gripper: Gripper = gripper if gripper is not None else NullGripper()
        self._tool_io = isinstance(gripper, ToolIOGripper)
        if isinstance(gripper, ToolIOGripper):
            gripper._bind(self)
        self._child: _Child | None = None
        self._fault: tuple[SafetyStatus, str] | None = None
        self._state: _State | None = None
        self._servo_last: NDArray[np.float64] | None = None  # last servo set-point sent (rad)
        self._servo_deadline = 0.0
        if connect:
            self.connect()

    # ----------------------------------------------------------------------------- protocol properties
    @property
    def limits(self) -> JointLimits:
        return self.model.limits

    @property
    def gripper(self) -> Gripper:
        return self._gripper

    # ----------------------------------------------------------------------------- connection
    def connect(self) -> None:
        """Preflight, then start the ur_rtde process; a no-op when connected. Raises RobotConnectionError."""
        if self._child is not None and self._child.alive():
            return
        self._raise_if_latched()
        probe_controller(self.host, self.options.probe_timeout_s)
        child = _Child(self.host, self.options, tool_io=self._tool_io)
        self._child = child
        self._servo_last = None
        deadline = time.monotonic() + self.options.call_timeout_s
        while child.read(0.01) is None:  # the sampler publishes within a millisecond of the interfaces existing
            if time.monotonic() > deadline:
                raise self._latch(
                    SafetyStatus.DISCONNECTED,
                    f"no state from ur_rtde for {self.host} after connecting",
                    RobotConnectionError,
                )
            time.sleep(0.002)
        self._check_model(self._poll())

    def _check_model(self, st: _State) -> None:
        from robots.frames import pose_error

        T_robot = T_base_flange_from_ur_pose(st.tcp_pose)
        T_model = self.model.fk(st.q, self.model.flange_frame)
        dt, dr = pose_error(T_model, T_robot)
        if dt > self.options.model_check_tol_m or dr > self.options.model_check_tol_rad:
            self.close()
            raise RobotError(
                f"the robot's flange pose differs from our {self.model.source or 'arm'} model's FK by "
                f"{dt * 1000:.1f} mm / {math.degrees(dr):.2f} deg at q={np.round(st.q, 3).tolist()}: wrong arm "
                "type or URDF, or a TCP offset; refusing to drive it with workspace checks that would be wrong"
            )

    def close(self) -> None:
        """Stop streaming and any motion (servoStop, stopJ), stop the script, end the child. Safe to call twice."""
        child, self._child = self._child, None
        self._servo_last = None
        if child is not None:
            child.close(self.options.call_timeout_s + 2.0)

    def __enter__(self) -> URDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------------------- faults
    def _raise_if_latched(self) -> None:
        if self._fault is not None:
            status, why = self._fault
            raise FaultLatchedError(f"fault latched ({status.value}): {why}. Check the cell, then call rearm()")

    def _latch(self, status: SafetyStatus, why: str, exc_type: type[RobotError]) -> RobotError:
        """Record the fault, stop what can be stopped, kill the child; return the exception to raise."""
        if self._fault is None:
            self._fault = (status, why)
        child, self._child = self._child, None
        self._servo_last = None
        if child is not None:
            if child.alive() and status in (SafetyStatus.PROTECTIVE_STOP, SafetyStatus.EMERGENCY_STOP):
                with contextlib.suppress(RobotError):
                    child.request(self.options.call_timeout_s, None, "stop", self.options.stop_deceleration)
            child.kill()
        return exc_type(why)

    def rearm(self) -> None:
        """Clear a latched fault: reconnect from scratch and verify the robot is out of any safety stop."""
        fault, self._fault = self._fault, None
        self.close()
        try:
            self.connect()  # its first state check latches again if the robot is still stopped
        except SafetyStopError:
            assert self._fault is not None
            status = self._fault[0]
            why = (
                f"{self.host} is still in a safety stop ({status.value}): clear it on the teach pendant (or with "
                "the dashboard's 'unlock protective stop' after checking the cell), then rearm() again"
            )
            self._fault = (status, why)
            raise SafetyStopError(why) from None
        except RobotError:
            if self._fault is None:
                self._fault = fault
            raise

    def safety_status(self) -> SafetyStatus:
        if self._fault is not None:
            return self._fault[0]
        if self._child is None:
            return SafetyStatus.DISCONNECTED
        try:
            self._poll()
        except RobotError:
            return self._fault[0] if self._fault is not None else SafetyStatus.FAULT
        return SafetyStatus.NORMAL

    # ----------------------------------------------------------------------------- state
    def _call(self, timeout_s: float, *req: Any) -> Any:
        """Send a request to the child (connected, not latched); the state is checked while waiting."""
        self._raise_if_latched()
        if self._child is None:
            raise RobotConnectionError(f"not connected to {self.host}: call connect()")
        try:
            result = self._child.request(timeout_s, self._poll, *req)
        except RobotConnectionError as exc:
            if self._fault is not None:  # already latched by a health check during the wait
                raise
            raise self._latch(SafetyStatus.DISCONNECTED, str(exc), RobotConnectionError) from None
        self._poll()
        return result

    def _poll(self) -> _State:
        """The latest state from shared memory, checked (no round trip to the child)."""
        self._raise_if_latched()
        if self._child is None:
            raise RobotConnectionError(f"not connected to {self.host}: call connect()")
        raw = self._child.read(self.options.sampler_timeout_s)
        now = time.monotonic()
        if raw is None:
            raise self._latch(
                SafetyStatus.DISCONNECTED,
                f"the ur_rtde process for {self.host} left its shared state mid-write for "
                f"{self.options.sampler_timeout_s:.2f} s (hung); it was killed",
                RobotConnectionError,
            )
        sampled, ts, since, vals, sbits, rbits = raw
        st = _State(
            float(ts), np.array(vals[_Q]), np.array(vals[_QD]), np.array(vals[_POSE]), sbits, rbits,
            age_s=sampled - since, sample_age_s=now - sampled, digital_in=int(vals[_DIN]), digital_out=int(vals[_DOUT]),
        )  # fmt: skip
        self._check(st)
        return st

    def _check(self, st: _State) -> None:
        """Health of one sample: child alive, safety bits, script running, timestamp advancing. Latches and raises."""
        self._state = st
        assert self._child is not None
        dead = not self._child.alive()  # a waitpid(WNOHANG): notices a crashed child at the next read
        if dead or st.sample_age_s > self.options.sampler_timeout_s:
            raise self._latch(
                SafetyStatus.DISCONNECTED,
                f"the ur_rtde process for {self.host} "
                + (
                    f"died (exit code {self._child.proc.returncode})"
                    if dead
                    else f"stopped publishing state {st.sample_age_s * 1000:.0f} ms ago (hung)"
                )
                + "; it was killed",
                RobotConnectionError,
            )
        if st.safety_bits & _EMERGENCY_BITS:
            raise self._latch(
                SafetyStatus.EMERGENCY_STOP,
                f"{self.host} is emergency-stopped (safety_status_bits=0x{st.safety_bits:x})",
                SafetyStopError,
            )
        if st.safety_bits & _PROTECTIVE_BITS:
            raise self._latch(
                SafetyStatus.PROTECTIVE_STOP,
                f"{self.host} entered a protective stop (safety_status_bits=0x{st.safety_bits:x}); the arm halted",
                SafetyStopError,
            )
        if not st.status_bits & _PROGRAM_RUNNING_BIT:
            raise self._latch(
                SafetyStatus.FAULT,
                f"the ur_rtde control script stopped running on {self.host} (RTDE watchdog, a stop from the "
                "pendant/dashboard, or another client took over)",
                RobotConnectionError,
            )
        if st.age_s > self.options.stale_cycles / self.options.rtde_frequency_hz:
            self._on_stale(st)

    def _on_stale(self, st: _State) -> None:
        # Tell a dropped link (nothing listens any more) from a frozen stream, for the message and the status.
        try:
            with socket.create_connection((self.host, RTDE_PORT), timeout=0.2):
                gone = False
        except OSError:
            gone = True
        if gone:
            raise self._latch(
                SafetyStatus.DISCONNECTED,
                f"lost the connection to {self.host}: no RTDE data for {st.age_s * 1000:.0f} ms and nothing "
                f"listens at {self.host}:{RTDE_PORT} any more",
                RobotConnectionError,
            )
        raise self._latch(
            SafetyStatus.FAULT,
            f"stale RTDE data from {self.host}: the robot timestamp {st.timestamp:.3f} s has not advanced for "
            f"{st.age_s * 1000:.0f} ms (> {self.options.stale_cycles} cycles)",
            StaleDataError,
        )

    def joint_positions(self) -> NDArray[np.float64]:
        return self._poll().q.copy()

    def joint_velocities(self) -> NDArray[np.float64]:
        return self._poll().qd.copy()

    def flange_pose(self) -> NDArray[np.float64]:
        """``T_base_flange`` (4, 4) in ``base_link``, from the controller's own TCP pose (not our FK)."""
        return T_base_flange_from_ur_pose(self._poll().tcp_pose)

    # ----------------------------------------------------------------------------- command checks
    def _check_q(self, q: ArrayLike, what: str) -> NDArray[np.float64]:
        a = np.asarray(q, dtype=np.float64)
        if a.shape != (6,):
            raise ValueError(f"{what}: expected 6 joint angles (rad), shape (6,), got shape {a.shape}")
        self.limits.check_position(a, what)  # ValueError on NaN, LimitError outside the joint limits
        return a

    def _check_workspace(self, q: NDArray[np.float64], what: str) -> None:
        p = self.model.fk(q, self.tool_frame)[:3, 3]
        self.workspace.check(p, f"{self.tool_frame} at {what}")

    @staticmethod
    def _positive(x: float, name: str, unit: str) -> float:
        try:
            v = float(x)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number ({unit}), got {x!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive finite number ({unit}), got {x!r}")
        return v

    # ----------------------------------------------------------------------------- motion
    def move_joints(self, q: NDArray[np.float64], speed: float = 1.05, acceleration: float = 1.4) -> None:
        """Blocking joint move (``moveJ``) to ``q`` (6,) rad at ``speed`` rad/s, ``acceleration`` rad/s^2.

        Checked first: limits at the goal, speed/acceleration limits, and the tool frame inside the workspace
        at ``path_samples`` points of the joint-space line (``moveJ`` interpolates joints linearly). Then the
        move runs asynchronously on the robot while the state is checked every ``move_poll_s``: a protective
        stop raises :class:`SafetyStopError`, a frozen stream :class:`StaleDataError`, a lost link
        :class:`RobotConnectionError`; every one latches.
        """
        self._raise_if_latched()
        target = self._check_q(q, "move target q")
        v = self._positive(speed, "speed", "rad/s")
        a = self._positive(acceleration, "acceleration", "rad/s^2")
        if v > float(np.min(self.limits.velocity)):
            raise LimitError(f"speed {v:.3f} rad/s exceeds the joint velocity limit {np.min(self.limits.velocity):.3f}")
        if a > float(np.min(self.limits.acceleration)):
            raise LimitError(
                f"acceleration {a:.3f} rad/s^2 exceeds the joint limit {np.min(self.limits.acceleration):.3f}"
            )
        start = self._poll().q
        for s in np.linspace(0.0, 1.0, max(2, self.options.path_samples)):
            self._check_workspace(start + s * (target - start), f"{s:.0%} of the move")
        self._stop_streaming()
        ok = self._call(self.options.call_timeout_s, "movej", target.tolist(), v, a)
        if not ok:
            raise self._latch(
                SafetyStatus.FAULT, f"the controller at {self.host} refused moveJ (ur_rtde returned False)", RobotError
            )
        D = float(np.max(np.abs(target - start)))
        t_acc = min(v / a, math.sqrt(D / a))
        expected = 2 * t_acc + max(0.0, D - a * t_acc**2) / v
        deadline = time.monotonic() + expected + self.options.move_timeout_margin_s
        while True:
            st = self._poll()
            if (
                np.max(np.abs(st.q - target)) <= self.options.goal_tolerance_rad
                and np.max(np.abs(st.qd)) <= self.options.rest_velocity
            ):
                return
            if time.monotonic() > deadline:
                with contextlib.suppress(RobotError):
                    self.stop()
                raise RobotError(
                    f"move did not arrive within {expected + self.options.move_timeout_margin_s:.1f} s "
                    f"(expected {expected:.1f} s); stopped at q={np.round(st.q, 4).tolist()}"
                )
            time.sleep(self.options.move_poll_s)

    def servo_joints(self, q: NDArray[np.float64], dt: float = 0.002) -> None:
        """Stream one ``servoJ`` set-point ``q`` (6,) rad for the next ``dt`` s, then wait for the cycle.

        Checked first: joint limits, the step from the previous set-point (or the measured position when a
        stream starts) ``<= velocity limit * dt`` per joint, and the tool frame inside the workspace.
        The cycle is held by a deadline clock (``dt`` after the previous one), not by sleeping ``dt``.
        """
        self._raise_if_latched()
        dt = self._positive(dt, "dt", "s")
        if not 0.002 <= dt <= 0.1:
            raise ValueError(f"dt must be between 0.002 and 0.1 s (the servo period), got {dt}")
        target = self._check_q(q, "servo set-point q")
        prev = self._servo_last if self._servo_last is not None else self._poll().q
        step = np.abs(target - prev)
        bad = np.flatnonzero(step > self.limits.velocity * dt * (1 + 1e-9))
        if bad.size:
            j = int(bad[0])
            raise LimitError(
                f"servo step of joint {j} is {step[j]:.4f} rad in {dt * 1000:.1f} ms "
                f"({step[j] / dt:.2f} rad/s > limit {self.limits.velocity[j]:.2f} rad/s)"
            )
        self._check_workspace(target, "the servo set-point")
        now = time.perf_counter()
        if self._servo_last is None or now > self._servo_deadline + dt:
            self._servo_deadline = now  # a new stream, or we fell a whole cycle behind: restart the clock
        ok = self._call(
            self.options.call_timeout_s,
            "servoj",
            target.tolist(),
            dt,
            self.options.servo_lookahead_s,
            self.options.servo_gain,
        )
        if not ok:
            raise self._latch(SafetyStatus.FAULT, f"the controller at {self.host} refused servoJ", RobotError)
        self._servo_last = target
        self._servo_deadline += dt
        _sleep_until(self._servo_deadline)

    def speed_joints(self, qd: NDArray[np.float64], acceleration: float = 1.4, duration: float = 0.1) -> None:
        """Blocking joint-velocity motion (``speedJ``): ramp to ``qd`` (6,) rad/s at ``acceleration`` rad/s^2,
        hold it for ``duration`` s in total, then ``speedStop`` and wait for rest.

        Checked first: ``|qd| <= velocity limit``, acceleration limit, and the joint limits and workspace along
        the line the joints sweep, ``q + qd * (duration + |qd| / acceleration)`` (the stop ramp included).
        Health is checked every ``move_poll_s`` while it runs, as in :meth:`move_joints`.
        """
        self._raise_if_latched()
        v = np.asarray(qd, dtype=np.float64)
        if v.shape != (6,):
            raise ValueError(f"qd: expected 6 joint velocities (rad/s), shape (6,), got shape {v.shape}")
        self.limits.check_velocity(v, "qd")
        a = self._positive(acceleration, "acceleration", "rad/s^2")
        if a > float(np.min(self.limits.acceleration)):
            raise LimitError(
                f"acceleration {a:.3f} rad/s^2 exceeds the joint limit {np.min(self.limits.acceleration):.3f}"
            )
        T = self._positive(duration, "duration", "s")
        start = self._poll().q
        reach = v * (T + np.max(np.abs(v)) / a)  # worst case: full speed for the whole time plus the stop ramp
        self.limits.check_position(start + reach, "end of the speed motion")
        for s in np.linspace(0.0, 1.0, max(2, self.options.path_samples)):
            self._check_workspace(start + s * reach, f"{s:.0%} of the speed motion")
        self._stop_streaming()
        if not self._call(self.options.call_timeout_s, "speedj", v.tolist(), a):
            raise self._latch(SafetyStatus.FAULT, f"the controller at {self.host} refused speedJ", RobotError)
        end = time.monotonic() + T
        while time.monotonic() < end:
            self._poll()
            time.sleep(self.options.move_poll_s)
        self._call(self.options.call_timeout_s, "speed_stop", a)
        deadline = time.monotonic() + self.options.call_timeout_s + float(np.max(np.abs(v))) / a
        while float(np.max(np.abs(self._poll().qd))) > self.options.rest_velocity:
            if time.monotonic() > deadline:
                raise self._latch(SafetyStatus.FAULT, f"{self.host} did not come to rest after speedStop", RobotError)
            time.sleep(self.options.move_poll_s)

    def _wait(self, seconds: float) -> None:
        """Let ``seconds`` pass while checking the robot's health every ``move_poll_s``."""
        end = time.monotonic() + seconds
        while True:
            self._poll()
            if time.monotonic() >= end:
                return
            time.sleep(min(self.options.move_poll_s, max(0.0, end - time.monotonic())))

    def _stop_streaming(self) -> None:
        if self._servo_last is not None:
            self.stop()

    def stop(self) -> None:
        """End any servo stream (servoStop) and decelerate to rest (stopJ); blocks until stopped."""
        self._raise_if_latched()
        self._servo_last = None
        self._call(self.options.call_timeout_s, "stop", self.options.stop_deceleration)
        speed = (
            float(np.max(np.abs(self._state.qd))) if self._state is not None else float(np.max(self.limits.velocity))
        )
        deadline = time.monotonic() + self.options.call_timeout_s + speed / self.options.stop_deceleration
        while float(np.max(np.abs(self._poll().qd))) > self.options.rest_velocity:
            if time.monotonic() > deadline:
                raise self._latch(
                    SafetyStatus.FAULT,
                    f"{self.host} did not come to rest after stopJ within the expected time",
                    RobotError,
                )
            time.sleep(self.options.move_poll_s)


def _sleep_until(deadline: float) -> None:
    """Sleep to ``deadline`` (perf_counter s): coarse sleep, then a short spin for the last 0.3 ms."""
    while True:
        left = deadline - time.perf_counter()
        if left <= 0:
            return
        if left > 3e-4:
            time.sleep(left - 2e-4)
