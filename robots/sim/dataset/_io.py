"""Write a dataset (seeded, resumable, every file atomic) and read it back.

The writer asks a preset's frame source (:class:`_FrameSource`) for the preset's header fields, its side
files and each frame; it appends one JSON line per frame to ``frames.jsonl`` (flushed and fsynced) after
that frame's pictures are on disk, so an interrupted run resumes at the first frame without a complete
line.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from robots.camera import CameraIntrinsics
from robots.io import atomic_write_bytes, atomic_write_text, intrinsics_from_dict, pose_from_dict
from robots.parallel import BatchOptions, batch_map
from robots.sim.dataset._handeye import HandeyeFrames
from robots.sim.dataset._records import Files, Record, dumps
from robots.sim.dataset._stereo import StereoAirFrames
from robots.sim.dataset._table2 import Table2Frames
from robots.sim.dataset._table2_hard import Table2HardFrames

__all__ = ["DATASET_PRESETS", "FORMAT_VERSION", "Dataset", "DatasetSummary", "read_dataset", "write_dataset"]

FORMAT_VERSION = 1
DATASET_PRESETS = {"table2": 965, "table2-hard": 300, "stereo-air": 60, "handeye": 25}  # preset -> default frame count


class _FrameSource(Protocol):
    """What the writer needs of a preset (``Table2Frames``, ``Table2HardFrames``, ...)."""

    header: Record  # the preset's own fields of dataset.json (always "counts")

    def prepare(self, root: Path) -> None:
        """Write the preset's files other than the frames (a calibration) into ``root``."""
        ...

    def frame(self, i: int) -> tuple[Record, Files]:
        """The record of frame ``i`` and its files (path relative to the root -> bytes)."""
        ...


def _frame_source(preset: str, n: int, seed: int) -> _FrameSource:
    if preset == "table2":
        return Table2Frames(n, seed)
    if preset == "table2-hard":
        return Table2HardFrames(n, seed)
    if preset == "stereo-air":
        return StereoAirFrames(n, seed)
    return HandeyeFrames(n, seed)


@functools.lru_cache(maxsize=2)
def _worker_source(preset: str, n: int, seed: int) -> _FrameSource:
    """The frame source of a worker process, built once per process (the handeye preset builds a whole cell)."""
    return _frame_source(preset, n, seed)


def _frame_task(spec: tuple[str, int, int], i: int) -> tuple[Record, Files]:
    """Frame ``i`` of the dataset ``spec`` = (preset, frames, seed): what a batch worker computes."""
    return _worker_source(*spec).frame(i)


@dataclass(frozen=True)
class DatasetSummary:
    """What :func:`write_dataset` did: where, which preset, how many frames (written now / in total).

    ``counts``: frames per kind (table2, table2-hard: gray / orange / none; stereo-air: pairs; handeye: views);
    ``seconds``: wall time of this call.
    """

    path: Path
    preset: str
    frames: int
    written: int
    counts: dict[str, int]
    seconds: float


def _existing_lines(path: Path) -> int:
    """Complete lines of a frames.jsonl (a torn last line from a crash is cut off)."""
    if not path.exists():
        return 0
    data = path.read_bytes()
    keep = data[: data.rfind(b"\n") + 1]
    if len(keep) != len(data):
        with open(path, "r+b") as f:
            f.truncate(len(keep))
    return keep.count(b"\n")


def write_dataset(
    out: str | os.PathLike,
    preset: str = "table2",
    *,
    frames: int | None = None,
    seed: int = 0,
    progress: bool = True,
    batch: BatchOptions | None = None,
) -> DatasetSummary:
    """Write (or resume) a dataset of ``preset`` into the directory ``out``.

    Parameters
    ----------
    out : path
        The dataset directory (created). One holding the same preset, seed and frame count is resumed.
    preset : str
        ``"table2"``, ``"table2-hard"``, ``"stereo-air"`` or ``"handeye"`` (see :mod:`robots.sim.dataset`).
    frames : int, optional
        Number of frames; default the preset's size (:data:`DATASET_PRESETS`; table2: 965).
    seed : int
        Every frame draws from ``np.random.default_rng([seed, index, preset code])``: the same seed gives
        the same bytes, whether written at once or resumed.
    progress : bool
        A progress bar on stderr (when it is a terminal).
    batch : BatchOptions, optional
        Where the frames are rendered (:func:`robots.parallel.batch_map`; default: in this process). This
        process writes them in frame order, so the files are the same bytes with any number of workers.

    Returns
    -------
    DatasetSummary

    Raises
    ------
    ValueError
        An unknown preset, ``frames < 1``, or ``out`` holding a different dataset.
    """
    if preset not in DATASET_PRESETS:
        raise ValueError(f"unknown dataset preset {preset!r}; use one of {sorted(DATASET_PRESETS)}")
    n = DATASET_PRESETS[preset] if frames is None else int(frames)
    if n < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    source = _frame_source(preset, n, seed)
    header: Record = {
        "format_version": FORMAT_VERSION,
        "generator": "seagrasp robots.sim.dataset",
        "preset": preset,
        "frames": n,
        "seed": seed,
        "conventions": "T_a_b maps points in b to a; metres, radians; quaternions x y z w; pixels (u, v)",
        **source.header,
    }
    hpath = root / "dataset.json"
    if hpath.exists():
        old = json.loads(hpath.read_text(encoding="utf-8"))
        same = all(old.get(k) == header[k] for k in ("preset", "frames", "seed", "format_version"))
        if not same:
            raise ValueError(
                f"{root} already holds a different dataset ({old.get('preset')}, {old.get('frames')} frames, "
                f"seed {old.get('seed')}); choose another --out or delete it"
            )
    else:
        atomic_write_text(hpath, dumps({**header, "complete": False}) + "\n")
    fpath = root / "frames.jsonl"
    start = _existing_lines(fpath)
    t0 = time.perf_counter()
    source.prepare(root)
    opt = replace(batch or BatchOptions(workers=1), progress=None if progress else False, desc=f"{preset} frames")
    todo = range(start, n)
    if opt.backend == "inline":
        frames_out = batch_map(source.frame, todo, opt, label=lambda _k, i: f"{preset} frame {i}")
    else:
        task = functools.partial(_frame_task, (preset, n, seed))
        frames_out = batch_map(task, todo, opt, label=lambda _k, i: f"{preset} frame {i}")
    with open(fpath, "a", encoding="utf-8") as f, contextlib.closing(frames_out):
        for rec, files in frames_out:
            for rel, data in files.items():
                atomic_write_bytes(root / rel, data)
            f.write(dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())
    atomic_write_text(hpath, dumps({**header, "complete": True}) + "\n")
    return DatasetSummary(root, preset, n, n - start, dict(header["counts"]), time.perf_counter() - t0)


@dataclass(frozen=True)
class Dataset:
    """A dataset read back: ``root``, the ``meta`` of dataset.json and the ``frames`` records (JSON objects)."""

    root: Path
    meta: Record
    frames: tuple[Record, ...]

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[Record]:
        return iter(self.frames)

    def path(self, i: int, key: str = "image") -> Path:
        """Path of the file ``key`` (``image``, ``mask``, ``left``, ...) of frame ``i``."""
        return self.root / self.frames[i][key]

    def image(self, i: int, key: str = "image") -> NDArray[np.uint8]:
        """Picture ``key`` (``image``, ``left``, ``right``) of frame ``i``, (H, W, 3) uint8 BGR."""
        img = cv2.imread(str(self.path(i, key)), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"cannot read {self.path(i, key)} (frame {i}, {key!r})")
        return img

    def mask(self, i: int, key: str = "mask") -> NDArray[np.bool_]:
        """Target mask (H, W) bool of frame ``i``; ``ValueError`` when the file cannot be read."""
        m = cv2.imread(str(self.path(i, key)), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise ValueError(f"cannot read {self.path(i, key)}")
        return m > 127

    def depth(self, i: int, key: str = "depth") -> NDArray[np.float32]:
        """Depth (H, W) m along the camera z, ``inf`` where nothing was hit (stored in mm)."""
        d = cv2.imread(str(self.path(i, key)), cv2.IMREAD_UNCHANGED)
        if d is None:
            raise ValueError(f"cannot read {self.path(i, key)}")
        out = d.astype(np.float32) / 1000.0
        out[d == 0] = np.inf
        return out

    def intrinsics(self, i: int | None = None, key: str = "intrinsics") -> CameraIntrinsics:
        """Intrinsics of frame ``i`` (table2), or of the dataset (``key`` = ``left``/``right``/``intrinsics``)."""
        if i is not None and key in self.frames[i]:
            return intrinsics_from_dict(self.frames[i][key])
        return intrinsics_from_dict(self.meta[key])

    def pose(self, i: int, key: str) -> NDArray[np.float64]:
        """The pose ``key`` (``T_base_cam``, ``T_base_stereo``, ``T_base_flange``) of frame ``i``, (4, 4)."""
        return pose_from_dict(self.frames[i][key])


def read_dataset(path: str | os.PathLike) -> Dataset:
    """Read a dataset directory written by :func:`write_dataset` (``ValueError`` when it is not one)."""
    root = Path(path)
    hpath, fpath = root / "dataset.json", root / "frames.jsonl"
    if not hpath.exists() or not fpath.exists():
        raise ValueError(f"{root} is not a seagrasp dataset (needs dataset.json and frames.jsonl)")
    meta = json.loads(hpath.read_text(encoding="utf-8"))
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{root}: dataset format {meta.get('format_version')} (this reader: {FORMAT_VERSION})")
    frames = tuple(json.loads(line) for line in fpath.read_text(encoding="utf-8").splitlines() if line.strip())
    return Dataset(root, meta, frames)
