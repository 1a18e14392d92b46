"""Handle on a fake UR controller process (see ``server.py``), for the test fixtures."""

from __future__ import annotations

import fcntl
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SERVER = Path(__file__).with_name("server.py")


class FakeUR:
    """Start ``server.py`` on ``host`` as a child process; ``control()`` sends it one fault/query command.

    ``mode`` (``"cb3"``/``"eseries"``), ``model`` and ``jitter_ms`` are the server's ``--mode``, ``--model``,
    ``--jitter-ms``; None/0 keep the original fake (``--mode original``). The server ends when its stdin closes
    (``close()``, or this process ending however it ends); ``lifetime`` (s) is only a backstop, given to the server
    as at least ``MIN_LIFETIME_S``: on a loaded machine (the suite on both cores beside other runs) a test takes
    2-3 times as long, and a fake that left mid-test failed the test, not the code under test."""

    MIN_LIFETIME_S = 600.0

    def __init__(
        self,
        host: str,
        *,
        lifetime: float = 60.0,
        silent: bool = False,
        pose_error_m: float = 0.0,
        mode: str | None = None,
        model: str | None = None,
        jitter_ms: float = 0.0,
    ) -> None:
        args = [sys.executable, str(SERVER), "--host", host, "--lifetime", str(max(lifetime, self.MIN_LIFETIME_S))]
        args += ["--pose-error-m", str(pose_error_m), "--jitter-ms", str(jitter_ms)]
        args += ["--mode", mode or "original"]  # the server's own default is cb3
        args += ["--model", model] if model else []
        if silent:
            args.append("--silent")
        self.host = host
        self.proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        line = self.proc.stdout.readline()  # the server prints {"ready": true} once its ports listen
        if not line:
            raise RuntimeError(f"fake UR controller on {host} did not start (exit code {self.proc.poll()})")

    def control(self, cmd: str, **kw) -> dict:
        self.proc.stdin.write(json.dumps({"cmd": cmd, **kw}) + "\n")
        self.proc.stdin.flush()
        reply = json.loads(self.proc.stdout.readline())
        if not reply.get("ok"):
            raise RuntimeError(f"fake UR controller refused {cmd!r}: {reply}")
        return reply

    def state(self) -> dict:
        return self.control("state")

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()  # the server exits when its stdin closes
                self.proc.wait(timeout=2.0)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(timeout=2.0)

    def __enter__(self) -> FakeUR:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def wait_until(pred, timeout: float, period: float = 0.01) -> bool:
    """Poll ``pred()`` until it is true or ``timeout`` s passed; return its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(period)
    return bool(pred())


# The fake's listening ports (server.py): ur_rtde and the Robotiq URCap fix them, so each fake needs an address of
# its own. A reservation is a lock on a file named after the address, held until this process ends: other test
# processes (pytest-xdist workers, other checkouts' runs) skip it, and this process never reuses an address whose
# ports may still be in TIME_WAIT from an earlier fake.
_PORTS = (30004, 29999, 30003, 63352)
_LOCKS = Path(tempfile.gettempdir()) / "seagrasp-fake-ur"
_held: list[int] = []  # this process's reservations (file descriptors of the held locks)


def _ports_free(host: str) -> bool:
    """True when every port of the fake binds on ``host`` now (nothing listening there, nothing in TIME_WAIT)."""
    for port in _PORTS:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                return False
    return True


def next_host() -> str:
    """A loopback address (127.P.0.N) reserved for one fake controller of this process until it ends: no other
    process that reserves addresses here gets it, and its ports were free when it was reserved, so tests with a
    fake run in parallel (pytest-xdist) and beside other test runs on the machine. The search starts at an address
    derived from the process id (few collisions to step over)."""
    _LOCKS.mkdir(exist_ok=True)
    start = os.getpid() % 200
    for k in range(200 * 240):
        host = f"127.{20 + (start + k // 240) % 200}.0.{10 + k % 240}"
        fd = os.open(_LOCKS / host, os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:  # another process holds it, or this one did before
            os.close(fd)
            continue
        _held.append(fd)  # held even when the ports are busy: skipped by everyone from now on
        if _ports_free(host):
            return host
    raise RuntimeError(f"no free loopback address for a fake UR controller (locks in {_LOCKS})")
