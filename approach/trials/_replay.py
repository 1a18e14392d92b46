"""Replaying recorded trials offline: the wrist perception re-run on the recorded images, Δθ recomputed."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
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
) -> ReplayReport:
    """Re-run the wrist perception on a recorded run's images (``trials.jsonl``) and recompute Δθ.

    ``detect_options``: other ``detect.pipeline.DetectOptions`` settings; ``use_K=False`` measures Δθ with the
    image bisector instead of the calibrated interpretation planes; ``view``: which wrist view (-1: final,
    0: the stereo-guided one); ``perception``: any other wrist perception function.
    """
    t0 = time.perf_counter()
    d = Path(run_dir)
    path = d / TRIALS_JSONL
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: record a run first (scripts/replay_trials.py --out {d})")
    fn = perception or detector_wrist_perception(detect_options)
    new, old, missing = [], [], 0
    rows = read_trial_records(path)
    for row in rows:
        if not row.get("views"):
            continue
        try:
            v = row["views"][view]
        except IndexError:
            raise ValueError(f"view must index the wrist views of trial {row.get('trial')} "
                             f"({len(row['views'])} views), got {view}") from None  # fmt: skip
        img = cv2.imread(str(d / v["image"]), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{d / v['image']}: the wrist image of trial {row.get('trial')} is missing or not an "
                             f"image; restore it, or remove that trial's line from {path}")  # fmt: skip
        K = np.asarray(row["K_wrist"], dtype=np.float64)
        radius = (row.get("cylinder_base_stereo") or {}).get("radius")
        if radius is None:  # no stereo estimate: the grasp's prior (a real run) or the simulator's truth
            radius = row["radius_m"] if "radius_m" in row else row["truth"]["radius"]
        old.append(float(v["delta_theta_deg"]))
        obs = fn(img, K, float(radius))
        if not obs.present or obs.lines is None:
            missing += 1
            new.append(float("nan"))
            continue
        new.append(delta_theta_from_lines(obs.lines, K if use_K else None))
    mean, std = mean_std(new)
    return ReplayReport(tuple(new), tuple(old), mean, std, missing, len(new), time.perf_counter() - t0)
