"""Generic file I/O: atomic writes, durable JSON-lines appends, numpy-to-plain conversion, pose YAML
(translation + quaternion x y z w) and OpenCV ``FileStorage`` (YAML/XML) reading.

Pose files (hand-eye, registration) look like::

    # T_<parent>_<child>: maps points in <child> to <parent>; translation in metres, quaternion x y z w
    parent_frame: tool0
    child_frame: camera
    translation: {x: 0.01, y: -0.02, z: 0.05}
    rotation: {x: 0.0, y: 0.0, z: 0.7071, w: 0.7071}
    ...extra keys (method, residuals, date)...

The translation and rotation follow ROS ``geometry_msgs/Transform``, with the quaternion order spelled out
(easy_handeye2's own ``.calib`` layout is written by :func:`calib.outputs.write_easy_handeye2_calib`).

Every YAML we write is also OpenCV ``FileStorage`` YAML (:func:`dump_yaml`): block sequences indented under their
key, leaf lists in flow style, no line folding, so ``cv2.FileStorage`` and :func:`read_filestorage` read it.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import json
import math
import os
import re
import secrets
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from robots.camera import CameraIntrinsics
from robots.frames import T_from_translation_quat_xyzw, translation_quat_xyzw

__all__ = [
    "PoseFile",
    "append_line",
    "atomic_save_figure",
    "atomic_write_bytes",
    "atomic_write_png",
    "atomic_write_text",
    "dump_yaml",
    "intrinsics_from_dict",
    "intrinsics_to_dict",
    "load_pose_yaml",
    "load_yaml",
    "pose_from_dict",
    "pose_to_dict",
    "read_filestorage",
    "read_json_lines",
    "save_pose_yaml",
    "to_plain",
]


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same directory, fsync, ``os.replace``).

    The temp file is ``.NAME.<pid>.<random>.tmp``, created with mode 0666 less the process umask (a calibration
    file or picture is for the whole lab to read; the umask is never touched, so no other thread's file is
    created world-writable). A temp file left by a writer that was killed (its pid no longer runs) is removed at
    the next atomic write into that folder.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.parent / f".{p.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies, as for open()
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _remove_stale_temps(p.parent)
    return p


_TEMP = re.compile(r"^\..+\.(\d+)\.[0-9a-f]{8}\.tmp$")


def _remove_stale_temps(folder: Path) -> None:
    """Delete the atomic-write temp files in ``folder`` whose writer process is gone (killed mid-write)."""
    try:
        entries = [e.name for e in os.scandir(folder) if e.name.startswith(".") and e.name.endswith(".tmp")]
    except OSError:
        return
    for name in entries:
        m = _TEMP.match(name)
        if m is None or _pid_alive(int(m.group(1))):
            continue
        with contextlib.suppress(OSError):
            (folder / name).unlink()


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True  # ours: another thread may be writing it now
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # exists, owned by someone else
    return True


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def append_line(path: str | os.PathLike, line: str) -> None:
    """Append one line (a JSON-lines record) to ``path`` and make it durable (flush + fsync) before returning,
    so a recording session that crashes afterwards loses nothing it reported as taken.

    A torn last line (no final newline: a writer died while writing it, see :func:`read_json_lines`) is cut
    off first, so the new line starts on a line of its own; nothing else of the file is changed.
    """
    data = (line if line.endswith("\n") else line + "\n").encode("utf-8")
    with open(path, "a+b") as f:
        end = f.seek(0, os.SEEK_END)
        if end:
            keep = _whole_lines_size(f, end)
            if keep != end:
                f.truncate(keep)
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _whole_lines_size(f: Any, end: int) -> int:
    """Bytes of the binary file ``f`` (size ``end``) up to and including its last newline."""
    pos = end
    while pos > 0:
        start = max(0, pos - 4096)
        f.seek(start)
        chunk = f.read(pos - start)
        k = chunk.rfind(b"\n")
        if k >= 0:
            return start + k + 1
        pos = start
    return 0


def read_json_lines(
    path: str | os.PathLike, *, what: str = "record", warn_torn: bool = True
) -> tuple[list[Any], int]:
    """The records of a JSON-lines file and the size (bytes) of its whole lines; the file is not modified.

    Only the last line can be a crash artefact: when it has no final newline (the writer died while writing
    it) it is skipped, with a :class:`RuntimeWarning` unless ``warn_torn`` is False (a writer about to cut it
    re-reading a file its opener already warned about), and left on disk (:func:`append_line` cuts it before
    it appends). A malformed line anywhere else (not JSON, blank, not an object) is damage, not a crash.

    Raises
    ------
    ValueError
        Naming the file and the line (1-based) that is not a JSON object (``what`` names a record in the message).
    """
    p = Path(path)
    data = p.read_bytes()
    records: list[Any] = []
    good = 0
    lines = data.splitlines(keepends=True)
    for i, raw in enumerate(lines, start=1):
        if not raw.endswith(b"\n"):  # only the last line can lack its newline
            if warn_torn:
                warnings.warn(
                    f"{p}: line {i} is incomplete (the writer stopped while writing it); that {what} is ignored",
                    RuntimeWarning,
                    stacklevel=2,
                )
            break
        try:
            rec = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValueError(f"{p}: line {i} is not a JSON {what} ({e.msg if hasattr(e, 'msg') else e}); the file "
                             "is damaged: restore it from a copy or remove that line by hand") from None  # fmt: skip
        if not isinstance(rec, dict):
            raise ValueError(f"{p}: line {i} is not a JSON object but {type(rec).__name__}; the file is damaged: "
                             "restore it from a copy or remove that line by hand")  # fmt: skip
        records.append(rec)
        good += len(raw)
    return records, good


def atomic_save_figure(fig: Any, path: str | os.PathLike, dpi: int = 110) -> Path:
    """Render a matplotlib figure to PNG in memory and write it atomically (the figure is left open)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return atomic_write_bytes(path, buf.getvalue())


def atomic_write_png(path: str | os.PathLike, image: NDArray) -> Path:
    """Encode ``image`` (H, W[, 3]) uint8 BGR as PNG and write it atomically."""
    ok, buf = cv2.imencode(".png", np.asarray(image))
    if not ok:
        raise ValueError(f"could not encode an image of shape {np.shape(image)} as PNG")
    return atomic_write_bytes(path, buf.tobytes())


def to_plain(x: Any, *, nonfinite_to_none: bool = False) -> Any:
    """numpy scalars and arrays (also inside mappings, lists and tuples) to plain Python values.

    ``yaml.safe_dump`` and ``json.dumps`` accept the result. JSON has no NaN or infinity: with
    ``nonfinite_to_none`` they become ``None`` (``null``); YAML writes them as ``.nan`` / ``.inf``.
    Mapping keys become strings.
    """
    if isinstance(x, Mapping):
        return {str(k): to_plain(v, nonfinite_to_none=nonfinite_to_none) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [to_plain(v, nonfinite_to_none=nonfinite_to_none) for v in x]
    if isinstance(x, np.ndarray):
        return to_plain(x.tolist(), nonfinite_to_none=nonfinite_to_none)
    if isinstance(x, np.generic):
        x = x.item()
    if nonfinite_to_none and isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def pose_to_dict(T: ArrayLike) -> dict[str, list[float]]:
    """A pose (4, 4) as the JSON record ``{"translation_m": [x, y, z], "quat_xyzw": [x, y, z, w]}``.

    The compact form of sessions, trial records and datasets (JSON lines); files a lab reads by hand or
    with ROS tools use the pose YAML of :func:`save_pose_yaml`.
    """
    t, q = translation_quat_xyzw(T)
    return {"translation_m": [float(x) for x in t], "quat_xyzw": [float(x) for x in q]}


def pose_from_dict(d: Mapping[str, Any]) -> NDArray[np.float64]:
    """``T`` (4, 4) from a record written by :func:`pose_to_dict`; ``ValueError`` names a missing key."""
    try:
        return T_from_translation_quat_xyzw(d["translation_m"], d["quat_xyzw"])
    except (KeyError, TypeError) as e:
        raise ValueError(f"not a pose record (needs translation_m [x, y, z] and quat_xyzw [x, y, z, w]): {e}") from None


def intrinsics_to_dict(intr: CameraIntrinsics) -> dict[str, Any]:
    """Camera intrinsics as a JSON record: ``K`` (3x3 nested list, px), ``dist`` (OpenCV order), ``width``,
    ``height`` (px)."""
    return {
        "K": intr.K.tolist(),
        "dist": [float(x) for x in intr.dist],
        "width": int(intr.width),
        "height": int(intr.height),
    }


def intrinsics_from_dict(d: Mapping[str, Any]) -> CameraIntrinsics:
    """:class:`~robots.camera.CameraIntrinsics` from a record written by :func:`intrinsics_to_dict`."""
    try:
        return CameraIntrinsics(
            np.array(d["K"], dtype=np.float64), int(d["width"]), int(d["height"]), np.array(d["dist"], dtype=np.float64)
        )
    except (KeyError, TypeError) as e:
        raise ValueError(f"not an intrinsics record (needs K, dist, width, height): {e}") from None


def load_yaml(path: str | os.PathLike) -> Any:
    """The document of the YAML file ``path`` (``yaml.safe_load``: plain types only, no tags that build objects).

    Raises
    ------
    ValueError
        Naming the file: it cannot be read, is not valid YAML, or uses a tag (``!!python/...``) safe loading refuses.
    """
    p = Path(path)
    try:
        with open(p, encoding="utf-8") as f:
            return yaml.safe_load(f)
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{p}: cannot read it ({e})") from None
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        at = f" at line {where.line + 1}, column {where.column + 1}" if where is not None else ""
        raise ValueError(
            f"{p}: not valid YAML{at} ({getattr(e, 'problem', None) or e}); fix or re-create the file"
        ) from None


class PoseFile(dict):
    """What :func:`load_pose_yaml` returns: the file's keys plus ``T`` (4, 4)."""

    @property
    def T(self) -> NDArray[np.float64]:
        return self["T"]


def save_pose_yaml(
    path: str | os.PathLike,
    T_parent_child: ArrayLike,
    parent_frame: str,
    child_frame: str,
    **extra: Any,
) -> Path:
    """Write ``T_parent_child`` as translation (m) + quaternion (x y z w) YAML, atomically; ``extra`` keys follow."""
    t, q = translation_quat_xyzw(T_parent_child)
    doc: dict[str, Any] = {
        "parent_frame": parent_frame,
        "child_frame": child_frame,
        "translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
        "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
    }
    extra.setdefault("date", _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))
    doc.update(to_plain(extra))
    header = (
        f"# T_{parent_frame}_{child_frame}: maps points in '{child_frame}' to '{parent_frame}'.\n"
        "# translation in metres; rotation is a unit quaternion ordered x y z w.\n"
    )
    return atomic_write_text(path, header + dump_yaml(doc))


class _FileStorageDumper(yaml.SafeDumper):
    """PyYAML's safe dumper with sequences indented under their key (``cv2.FileStorage`` refuses the indentless
    ``key:\n- item`` PyYAML writes by default: "Incorrect indentation")."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        return super().increase_indent(flow, False)


def dump_yaml(doc: Mapping[str, Any], *, flow_leaves: bool = True) -> str:
    """``doc`` (plain types, see :func:`to_plain`) as YAML that both PyYAML and OpenCV ``FileStorage`` parse.

    Mappings in block style (with ``flow_leaves``, leaf lists and mappings in flow style: ``[1.0, 2.0]``,
    ``{x: 0.1, y: 0.2}``), sequences indented under their key, and strings never folded over lines (``FileStorage``
    cannot read a multi-line quoted scalar). Key order kept.
    """
    return yaml.dump(
        dict(doc), Dumper=_FileStorageDumper, sort_keys=False, default_flow_style=None if flow_leaves else False,
        width=float("inf"), allow_unicode=True,
    )  # fmt: skip


def load_pose_yaml(path: str | os.PathLike) -> PoseFile:
    """Read a file written by :func:`save_pose_yaml`; the result has all keys plus ``T`` (4, 4).

    Raises
    ------
    ValueError
        Naming the file: not YAML, no translation x y z / rotation x y z w, a value that is not a finite number,
        a quaternion far from unit norm, or a file cut inside its pose (it ends, without a final newline, on a
        line of the translation or rotation: the last number may have lost digits).
    """
    doc = load_yaml(path)
    try:
        tr, ro = doc["translation"], doc["rotation"]
        t = [float(tr["x"]), float(tr["y"]), float(tr["z"])]
        q = [float(ro["x"]), float(ro["y"]), float(ro["z"]), float(ro["w"])]
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: not a pose YAML (needs translation x y z and rotation x y z w): {e}") from None
    text = Path(path).read_text(encoding="utf-8")
    last = text.rstrip("\n").rsplit("\n", 1)[-1].strip()
    if not text.endswith("\n") and _POSE_LINE.match(last):
        raise ValueError(f"{path}: the file ends inside its pose ({last!r}, no final newline): it was cut while "
                         "being written or copied; write it again")  # fmt: skip
    try:
        T = T_from_translation_quat_xyzw(t, q)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    out = PoseFile(doc)
    out["T"] = T
    return out


# A line of the pose in a pose YAML: a translation/rotation key, or one of their x y z w entries.
_POSE_LINE = re.compile(r"^(translation|rotation)\b|^[xyzw]\s*:|.*\{[^}]*$")


def _node_value(node: cv2.FileNode) -> Any:
    if node.isNone():
        return None
    if node.isMap():
        names = node.keys()  # a FileNode is not iterable
        if {"rows", "cols", "dt", "data"} <= set(names):  # an !!opencv-matrix
            return np.asarray(node.mat(), dtype=np.float64)
        out = {k: _node_value(node.getNode(k)) for k in names}
        if {"rows", "cols", "data"} <= set(out) and isinstance(out["data"], list):
            # a ROS camera_info matrix ({rows, cols, data} without OpenCV's dt): node.mat() asserts on it
            try:
                return np.asarray(out["data"], dtype=np.float64).reshape(int(out["rows"]), int(out["cols"]))
            except (TypeError, ValueError):
                return out
        return out
    if node.isSeq():
        return [_node_value(node.at(i)) for i in range(node.size())]
    if node.isString():
        return node.string()
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return float(node.real())
    m = node.mat()
    return None if m is None else np.asarray(m, dtype=np.float64)


def read_filestorage(path: str | os.PathLike) -> dict[str, Any]:
    """Read an OpenCV ``FileStorage`` file (YAML ``%YAML:1.0`` or XML) into a dict.

    Matrices (``!!opencv-matrix`` / ``type_id="opencv-matrix"``) become float64 arrays, sequences lists,
    strings and numbers plain Python values.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such file")
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise ValueError(f"{p}: OpenCV cannot read it as FileStorage YAML/XML (does it start with %YAML:1.0?)")
        root = fs.root()
        names = root.keys()  # a FileNode is not iterable
        return {k: _node_value(root.getNode(k)) for k in names}
    finally:
        fs.release()
