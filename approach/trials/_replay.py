"""Replaying recorded trials offline: the wrist perception re-run on the recorded images, Δθ recomputed."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from approach.alignment import delta_theta_from_lines
from approach.perception import WristPerception, detector_wrist_perception
from approach.recording import TRIALS_JSONL
from approach.trials._records import mean_std
from detect.pipeline import DetectOptions
from robots.io import read_json_lines
from robots.parallel import BatchOptions, batch_map

__all__ = ["ReplayReport", "read_trial_records", "replay_trials"]


@dataclass(frozen=True)
class ReplayReport:
    """Δθ recomputed offline from recorded wrist images (final view of each trial) vs what was recorded."""

    delta_theta_deg: tuple[float, ...]
    recorded_deg: tuple[float, ...]
    mean_deg: float
    std_deg: float
    not_detected: int
    n: int
    seconds: float


def read_trial_records(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The trial records of a recording's ``trials.jsonl``, read only (:func:`robots.io.read_json_lines`: a torn
    last line is skipped with a warning).

    Raises
    ------
    ValueError
        A malformed line other than the last (file and line named), or a trial recorded twice (its index named).
    """
    rows, _ = read_json_lines(path, what="trial record")
    seen: dict[Any, int] = {}
    for line, row in enumerate(rows, start=1):
        k = row.get("trial")
        if k in seen:
            raise ValueError(f"{path}: trial {k} is recorded twice (lines {seen[k]} and {line}); keep one by hand")
        seen[k] = line
    return rows


def replay_trials(
    run_dir: str | os.PathLike,
    *,
    detect_options: DetectOptions | None = None,
    use_K: bool = True,
    view: int = -1,
    perception: WristPerception | None = None,
    batch: BatchOptions | None = None,
) -> ReplayReport:
    """Re-run the wrist perception on a recorded run's images (``trials.jsonl``) and recompute Δθ.

    ``detect_options``: other ``detect.pipeline.DetectOptions`` settings; ``use_K=False`` measures Δθ with the
    image bisector instead of the calibrated interpretation planes; ``view``: which wrist view (-1: final,
    0: the stereo-guided one); ``perception``: any other wrist perception function (it must pickle to run on
    workers). ``batch``: where the images are perceived (:func:`robots.parallel.batch_map`; default here).
    """
    t0 = time.perf_counter()
    d = Path(run_dir)
    path = d / TRIALS_JSONL
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: record a run first (scripts/replay_trials.py --out {d})")
    old, jobs = [], []
    rows = read_trial_records(path)
    for row in rows:
        if not row.get("views"):
            continue
        try:
            v = row["views"][view]
        except IndexError:
            raise ValueError(f"view must index the wrist views of trial {row.get('trial')} "
                             f"({len(row['views'])} views), got {view}") from None  # fmt: skip
        K = np.asarray(row["K_wrist"], dtype=np.float64)
        radius = (row.get("cylinder_base_stereo") or {}).get("radius")
        if radius is None:  # no stereo estimate: the grasp's prior (a real run) or the simulator's truth
            radius = row["radius_m"] if "radius_m" in row else row["truth"]["radius"]
        old.append(float(v["delta_theta_deg"]))
        jobs.append((d / v["image"], K, float(radius), row.get("trial")))
    task = partial(_replay_view, detect_options=detect_options, perception=perception, use_K=use_K, jsonl=path)
    opt = replace(batch or BatchOptions(workers=1), desc="replay")
    seen = list(batch_map(task, jobs, opt, label=lambda _i, job: f"trial {job[3]}"))
    new = [float("nan") if x is None else x for x in seen]
    missing = sum(x is None for x in seen)
    mean, std = mean_std(new)
    return ReplayReport(tuple(new), tuple(old), mean, std, missing, len(new), time.perf_counter() - t0)


def _replay_view(
    job: tuple[Path, np.ndarray, float, Any],
    *,
    detect_options: DetectOptions | None,
    perception: WristPerception | None,
    use_K: bool,
    jsonl: Path,
) -> float | None:
    """Δθ (deg) of one recorded wrist image ``(path, K (3, 3), radius m, trial)``, None when nothing is detected;
    ``ValueError`` when the image is missing or unreadable (``jsonl``: the recording's trials.jsonl)."""
    image_path, K, radius, trial = job
    img = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{image_path}: the wrist image of trial {trial} is missing or not an "
                         f"image; restore it, or remove that trial's line from {jsonl}")  # fmt: skip
    fn = perception or detector_wrist_perception(detect_options)
    obs = fn(img, K, radius)
    if not obs.present or obs.lines is None:
        return None
    return delta_theta_from_lines(obs.lines, K if use_K else None)
