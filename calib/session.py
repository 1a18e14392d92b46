"""Recording sessions: a directory that grows one sample at a time, so a crash loses nothing.

Layout::

    DIR/session.json     what was recorded (kind, board, camera, robot, options), written atomically
    DIR/samples.jsonl    one JSON object per sample, appended as taken (flush + fsync)
    DIR/images/NNNN_<name>.png   the images of sample NNNN, written (atomically) before its JSON line
    DIR/session.lock     held (``fcntl.flock``) by the one process recording into the session

A sample whose JSON line is incomplete (the process died while writing it: only the last line can be) is
ignored on reading, with a warning, and cut off by the next append, so ``--resume`` continues from the last
whole sample; reading never modifies the files. Any other malformed line, and a sample index duplicated or out
of order, is damage: reading raises ``ValueError`` naming the file and the line. ``--resume`` continues with the
settings recorded in ``session.json`` (:meth:`Session.resume_settings`).

Arrays in samples are stored as nested lists; :func:`as_array` turns them back. Sessions recorded before the
frame names settled (``T_base_tool``, ``T_cam_target``, ``T_tool_cam``) are read with today's names
(``T_base_flange``, ``T_cam_board``, ``T_flange_cam``): :data:`LEGACY_KEYS`, applied once, on reading.

Readers for the solvers: :func:`handeye_inputs_from_session` and :func:`solve_handeye_session` (an eye-in-hand
session: per sample ``T_base_flange``, ``corners``, ``ids``, ``T_cam_board``), :func:`solve_eye_to_hand_session`
(an eye-to-hand session, the same fields: the board on the flange, ``T_cam_board`` in the fixed camera),
:func:`solve_registration_session` (a registration session: per sample ``T_base_flange``, ``T_cam_board``,
``T_stereo_board``; ``T_flange_cam`` in the metadata). The board and the camera's intrinsics are in the metadata
(``board``, ``intrinsics``).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import os
import weakref
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TypedDict

import cv2
import numpy as np
from numpy.typing import NDArray

from calib.board import board_from_dict
from calib.handeye import (
    Covariance,
    EyeToHandResult,
    HandEyeResult,
    MotionCheckOptions,
    RefineOptions,
    SpreadLimits,
    calibrate_eye_to_hand,
    calibrate_hand_eye,
)
from calib.registration import RegistrationOptions, RegistrationResult, register_stereo
from robots.camera import CameraIntrinsics
from robots.io import (
    append_line,
    atomic_write_png,
    atomic_write_text,
    intrinsics_from_dict,
    read_json_lines,
    to_plain,
)

__all__ = [
    "LEGACY_KEYS",
    "HandEyeInputs",
    "Session",
    "as_array",
    "handeye_inputs_from_session",
    "solve_eye_to_hand_session",
    "solve_handeye_session",
    "solve_registration_session",
]

_META = "session.json"
_SAMPLES = "samples.jsonl"
_LOCK = "session.lock"
_IMAGES = "images"

# Old key -> today's, for samples and metadata recorded by earlier versions.
LEGACY_KEYS = {"T_base_tool": "T_base_flange", "T_cam_target": "T_cam_board", "T_tool_cam": "T_flange_cam"}


def _current_keys(record: dict[str, Any]) -> dict[str, Any]:
    """``record`` with its legacy top-level keys (:data:`LEGACY_KEYS`) renamed."""
    return {LEGACY_KEYS.get(k, k): v for k, v in record.items()}


def _json(x: Any) -> Any:
    return to_plain(x, nonfinite_to_none=True)


def as_array(x: Any, shape: tuple[int, ...] | None = None) -> NDArray[np.float64]:
    """A stored list back to a float64 array (optionally reshaped)."""
    a = np.asarray(x, dtype=np.float64)
    return a.reshape(shape) if shape is not None else a


class _SessionLock:
    """An exclusive ``fcntl.flock`` on ``DIR/session.lock``, held while this object lives (or until ``release``).

    ``flock`` conflicts between two open descriptions even in one process, so the sessions of one process
    share one lock per directory (:data:`_HELD`): a process that reopens its own session to continue it
    (``--resume`` in a test, a retry loop) is not locked out by itself; another process is.
    """

    def __init__(self, directory: Path) -> None:
        self._fd: int | None = None
        path = directory / _LOCK
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            holder = path.read_text(encoding="utf-8", errors="replace").strip() or "?"
            raise ValueError(
                f"{directory} is being recorded by another process (pid {holder} holds {path}); wait for it to "
                "finish, or stop it, before resuming this session"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the description releases the flock
            self._fd = None

    def __del__(self) -> None:
        self.release()


# directory (resolved) -> the lock this process holds on it; an entry disappears with its last session.
_HELD: weakref.WeakValueDictionary[str, _SessionLock] = weakref.WeakValueDictionary()


def _acquire(directory: Path) -> _SessionLock:
    key = str(directory.resolve())
    lock = _HELD.get(key)
    if lock is None or lock._fd is None:
        lock = _SessionLock(directory)
        _HELD[key] = lock
    return lock


def _check_indices(path: Path, samples: list[dict[str, Any]]) -> None:
    """Each line holds the sample whose ``index`` is its position; a duplicated or missing one is damage."""
    seen: dict[int, int] = {}
    for line, s in enumerate(samples, start=1):
        k = s.get("index")
        if not isinstance(k, int) or isinstance(k, bool):
            raise ValueError(f"{path}: line {line} has no integer sample index; the file is damaged")
        if k in seen:
            raise ValueError(
                f"{path}: sample index {k} appears twice (lines {seen[k]} and {line}); the session was recorded "
                "by two processes at once or edited: keep one of the two lines by hand before solving"
            )
        seen[k] = line
        if k != line - 1:
            raise ValueError(f"{path}: line {line} holds sample index {k}, expected {line - 1}; the file is damaged")


class Session:
    """An append-only recording directory (see the module docstring).

    ``Session.create(dir, kind, meta)`` starts a new one (the directory must be empty or absent);
    ``Session.open(dir)`` opens an existing one to read it, or to append more samples (``--resume``).

    Opening only reads: the files are never modified by a reader (``--solve-only``). A process that records
    (``create``, ``open(..., record=True)`` or the first :meth:`append`) holds an exclusive lock on
    ``DIR/session.lock`` until :meth:`close` (or the end of the process), so a second recorder of the same
    session is refused instead of interleaving its samples and overwriting the images.
    """

    def __init__(self, directory: Path, meta: dict[str, Any], samples: list[dict[str, Any]]) -> None:
        self.directory = directory
        self.meta = meta
        self._samples = samples
        self._lock: _SessionLock | None = None

    # ------------------------------------------------------------------------------------- opening
    @classmethod
    def create(cls, directory: str | os.PathLike, kind: str, meta: Mapping[str, Any] | None = None) -> Session:
        d = Path(directory)
        if d.exists() and any(d.iterdir()):
            raise ValueError(
                f"{d} is not empty: choose another output folder (--out), or continue the session with --resume "
                "where the script has it (calibrate_handeye.py)"
            )
        (d / _IMAGES).mkdir(parents=True, exist_ok=True)
        lock = _acquire(d)
        doc = {
            "kind": kind,
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "format": "seagrasp calibration session v1: samples.jsonl (one JSON object per line) + images/*.png",
            **_json(dict(meta or {})),
        }
        atomic_write_text(d / _META, json.dumps(doc, indent=2) + "\n")
        (d / _SAMPLES).touch()
        s = cls(d, doc, [])
        s._lock = lock
        return s

    @classmethod
    def open(cls, directory: str | os.PathLike, kind: str | None = None, *, record: bool = False) -> Session:
        """Read the session in ``directory`` (of ``kind`` when given); with ``record`` also take its lock now.

        A torn last line of ``samples.jsonl`` (a crash while writing it) is skipped with a warning and stays on
        disk until the next :meth:`append` cuts it; nothing is written by opening.

        Raises
        ------
        ValueError
            Not a session, another kind, a malformed line other than the last (naming the file and line), a
            sample index duplicated or out of order, or (``record``) another process recording into it.
        """
        d = Path(directory)
        if not (d / _META).is_file():
            raise ValueError(f"{d} is not a recording session (no {_META}); record one first")
        try:
            meta = _current_keys(json.loads((d / _META).read_text(encoding="utf-8")))
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError) as e:
            raise ValueError(f"{d / _META} is damaged (not a JSON object: {e}); restore it from a copy") from None
        if kind is not None and meta.get("kind") != kind:
            raise ValueError(f"{d} holds a {meta.get('kind')!r} session, not {kind!r}")
        s = cls(d, meta, [])
        if record:
            s._lock = _acquire(d)
        s._samples = cls._read_samples(d / _SAMPLES)
        return s

    @staticmethod
    def _read_samples(path: Path, warn_torn: bool = True) -> list[dict[str, Any]]:
        if not path.is_file():
            return []
        records, _ = read_json_lines(path, what="sample", warn_torn=warn_torn)
        samples = [_current_keys(r) for r in records]
        _check_indices(path, samples)
        return samples

    def close(self) -> None:
        """Stop recording: release this session's hold on the lock (the process's last one frees it)."""
        self._lock = None

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------------- writing
    def append(self, sample: Mapping[str, Any], images: Mapping[str, NDArray] | None = None) -> int:
        """Write ``images`` (name -> (H, W[, 3]) uint8 BGR) as PNGs, then append ``sample`` as one JSON line
        (flushed and fsynced). Returns the sample's index.

        The first append takes the session's lock and re-reads ``samples.jsonl``, so samples another process
        appended since this one opened it are never overwritten. Raises ``ValueError`` when another process
        records into the session.
        """
        if self._lock is None:
            self._lock = _acquire(self.directory)
            # a torn tail was reported when the session was opened, and append_line cuts it below
            self._samples = self._read_samples(self.directory / _SAMPLES, warn_torn=False)
        idx = len(self._samples)
        rec = {"index": idx, "time": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")}
        files = {}
        for name, img in (images or {}).items():
            rel = f"{_IMAGES}/{idx:04d}_{name}.png"
            atomic_write_png(self.directory / rel, img)
            files[name] = rel
        rec.update(_json(dict(sample)))
        rec["index"] = idx  # the position is the index, whatever ``sample`` holds
        if files:
            rec["images"] = files
        line = json.dumps(rec, separators=(",", ":")) + "\n"
        append_line(self.directory / _SAMPLES, line)  # cuts a torn last line first
        self._samples.append(json.loads(line))
        return idx

    def update_meta(self, **fields: Any) -> None:
        self.meta.update(_json(fields))
        atomic_write_text(self.directory / _META, json.dumps(self.meta, indent=2) + "\n")

    def resume_settings(
        self, given: Mapping[str, Any], defaults: Mapping[str, Any], *, may_change: tuple[str, ...] = ()
    ) -> dict[str, Any]:
        """The settings to continue this session with: the recorded value of each key of ``given``.

        ``given`` holds the command line's values (key = the metadata name, flag ``--key`` with ``_`` as
        ``-``), ``defaults`` the parser's defaults. A setting left at its default takes the recorded value; one
        the session did not record (an older session) keeps the given value; a given value that differs from
        both raises, except for the keys of ``may_change`` (e.g. the pose count: asking for more poses extends
        the session), which take the given value and, when this process records, are written to the metadata.

        Raises
        ------
        ValueError
            A flag contradicts the recorded setting (the message names both; drop the flag to continue).
        """
        out: dict[str, Any] = {}
        for key, value in given.items():
            if key not in self.meta:
                out[key] = value
                continue
            recorded = self.meta[key]
            if key in may_change and value != recorded and value != defaults.get(key):
                out[key] = value
                if self._lock is not None:
                    self.update_meta(**{key: value})
                continue
            if value != recorded and value != defaults.get(key):
                flag = "--" + key.replace("_", "-")
                raise ValueError(
                    f"{flag} {value} contradicts the session {self.directory}, recorded with {key} {recorded!r}; "
                    f"drop {flag} to continue with the recorded setting, or record a new session"
                )
            out[key] = recorded
        return out

    # ------------------------------------------------------------------------------------- reading
    @property
    def samples(self) -> list[dict[str, Any]]:
        return list(self._samples)

    def __len__(self) -> int:
        return len(self._samples)

    def image(self, sample: Mapping[str, Any], name: str) -> NDArray[np.uint8]:
        rel = (sample.get("images") or {}).get(name)
        if rel is None:
            raise ValueError(f"sample {sample.get('index')} has no image {name!r}")
        img = cv2.imread(str(self.directory / rel), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"cannot read {self.directory / rel} (sample {sample.get('index')}, image {name!r})")
        return img


# ------------------------------------------------------------------------------------- solver inputs
_DEFAULT_MOTION = MotionCheckOptions()  # frozen: a safe default argument


class HandEyeInputs(TypedDict):
    """What :func:`handeye_inputs_from_session` returns: ``T_base_flange`` and ``T_cam_board`` (N, 4, 4), the
    corners (N arrays (M_i, 2) px) with their board points (N arrays (M_i, 3) m), the session's intrinsics and
    the session index of each sample."""

    T_base_flange: NDArray[np.float64]
    T_cam_board: NDArray[np.float64]
    corners: list[NDArray[np.float64]]
    object_points: list[NDArray[np.float64]]
    intrinsics: CameraIntrinsics
    sample_index: list[int]


@contextlib.contextmanager
def _sample_fields(session: Session, sample: Mapping[str, Any]) -> Iterator[None]:
    """Turn a missing or malformed field of ``sample`` into a ``ValueError`` naming the file and the sample."""
    try:
        yield
    except (KeyError, TypeError, ValueError, IndexError) as e:
        what = f"no field {e}" if isinstance(e, KeyError) else str(e)
        raise ValueError(
            f"{session.directory / _SAMPLES}: sample {sample.get('index')} is damaged ({what}); remove its line "
            "by hand or record the session again"
        ) from None


def handeye_inputs_from_session(session: Session) -> HandEyeInputs:
    """Arrays for :func:`calib.handeye.calibrate_hand_eye` (eye-in-hand) or
    :func:`calib.handeye.calibrate_eye_to_hand` from a recorded session (detected samples only; board and
    intrinsics from its metadata). Raises ``ValueError`` when no sample saw the board."""
    meta = session.meta
    for key in ("board", "intrinsics"):
        if key not in meta:
            raise ValueError(f"{session.directory / _META} has no {key!r}: not a hand-eye session, or damaged")
    board = board_from_dict(meta["board"])
    intr = intrinsics_from_dict(meta["intrinsics"])
    P = board.object_points()
    T_base_flange: list[NDArray[np.float64]] = []
    T_cam_board: list[NDArray[np.float64]] = []
    corners: list[NDArray[np.float64]] = []
    objs: list[NDArray[np.float64]] = []
    idx: list[int] = []
    for s in session.samples:
        if not s.get("detected"):
            continue
        with _sample_fields(session, s):
            T_base_flange.append(as_array(s["T_base_flange"], (4, 4)))
            T_cam_board.append(as_array(s["T_cam_board"], (4, 4)))
            corners.append(as_array(s["corners"], (-1, 2)))
            objs.append(P[np.asarray(s["ids"], dtype=int)])
            if len(corners[-1]) != len(objs[-1]):
                raise ValueError(f"{len(corners[-1])} corners for {len(objs[-1])} ids")
            idx.append(int(s["index"]))
    if not T_base_flange:
        raise ValueError("the session has no sample with the board detected; record more poses")
    return {
        "T_base_flange": np.array(T_base_flange),
        "T_cam_board": np.array(T_cam_board),
        "corners": corners,
        "object_points": objs,
        "intrinsics": intr,
        "sample_index": idx,
    }


def _solver_inputs(session: Session, use_corners: bool) -> tuple[tuple[NDArray, NDArray], dict[str, Any]]:
    """The session read once, as the hand-eye solvers take it: ``(T_base_flange, T_cam_board)`` and the corner
    keyword arguments (all None without corners)."""
    data = handeye_inputs_from_session(session)
    keys = ("corners", "object_points", "intrinsics")
    return (data["T_base_flange"], data["T_cam_board"]), {k: data[k] if use_corners else None for k in keys}


def solve_handeye_session(
    session: Session,
    method: str = "refined",
    *,
    use_corners: bool = True,
    motion: MotionCheckOptions | None = _DEFAULT_MOTION,
    refine: RefineOptions | None = None,
    arm: Any = None,
) -> HandEyeResult:
    """:func:`calib.handeye.calibrate_hand_eye` on a recorded eye-in-hand session (with its corners unless
    ``use_corners`` is False). The motion checks run first and raise ``ValueError`` on a degenerate set. ``arm``
    (:class:`robots.kinematics.ArmModel`): with it, the samples' recorded joints ``q`` go to the solver
    (``joints``: each view weighted by the arm's Jacobian there)."""
    poses, corners = _solver_inputs(session, use_corners)
    joints = None if arm is None else np.array([s["q"] for s in session.samples if s.get("detected")], dtype=float)
    return calibrate_hand_eye(
        *poses, method, **corners, motion=motion, refine=refine or RefineOptions(), joints=joints, arm=arm
    )


_DEFAULT_SPREAD = SpreadLimits()


def solve_eye_to_hand_session(
    session: Session,
    method: str = "refined",
    *,
    use_corners: bool = True,
    motion: MotionCheckOptions | None = _DEFAULT_MOTION,
    refine: RefineOptions | None = None,
    spread: SpreadLimits = _DEFAULT_SPREAD,
) -> EyeToHandResult:
    """:func:`calib.handeye.calibrate_eye_to_hand` on a recorded eye-to-hand session (a fixed camera, the board on
    the flange; with its corners unless ``use_corners`` is False): ``T_base_cam`` and ``T_flange_board``.

    Raises
    ------
    calib.handeye.UnusableCalibrationError
        (a ``ValueError``) The residuals' spread exceeds ``spread`` (unless ``spread.refuse`` is False).
    ValueError
        No sample saw the board, or a degenerate motion set (the motion checks run first).
    """
    poses, corners = _solver_inputs(session, use_corners)
    return calibrate_eye_to_hand(
        *poses,
        method,
        **corners,
        motion=motion,
        refine=refine or RefineOptions(),
        spread=spread,
    )


def solve_registration_session(
    session: Session, options: RegistrationOptions | None = None, *, hand_eye_covariance: Covariance | None = None
) -> RegistrationResult:
    """:func:`calib.registration.register_stereo` on a recorded registration session (``T_flange_cam`` in its
    metadata), with ``options`` (default :class:`calib.registration.RegistrationOptions`) and ``T_flange_cam``'s
    ``hand_eye_covariance`` (added to the result's).

    Raises
    ------
    calib.handeye.UnusableCalibrationError
        (a ``ValueError``) The samples' spread exceeds ``options.spread`` (unless its ``refuse`` is False).
    ValueError
        No sample saw the board in all three cameras.
    """
    ok = [s for s in session.samples if s.get("detected")]
    if not ok:
        raise ValueError("the session has no sample where all three cameras saw the board")
    if "T_flange_cam" not in session.meta:
        raise ValueError(f"{session.directory / _META} has no T_flange_cam: not a registration session, or damaged")
    fields: dict[str, list[NDArray[np.float64]]] = {"T_base_flange": [], "T_cam_board": [], "T_stereo_board": []}
    for s in ok:
        with _sample_fields(session, s):
            for key, out in fields.items():
                out.append(as_array(s[key], (4, 4)))
    return register_stereo(
        np.array(fields["T_base_flange"]),
        as_array(session.meta["T_flange_cam"], (4, 4)),
        np.array(fields["T_cam_board"]),
        np.array(fields["T_stereo_board"]),
        options,
        hand_eye_covariance=hand_eye_covariance,
    )
