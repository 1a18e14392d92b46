"""Replaying recorded trials offline: the wrist perception re-run on the recorded images, Δθ recomputed."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from approach.alignment import delta_theta_from_lines
from approach.perception import WristPerception, detector_wrist_perception
from approach.recording import TRIALS_JSONL
from approach.trials._records import mean_std
from detect.pipeline import DetectOptions
from robots.parallel import BatchOptions, batch_map

__all__ = ["ReplayReport", "replay_trials"]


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
    with open(path, encoding="utf-8") as f:
        rows = [json.loads(line) for line in f if line.strip()]
    for row in rows:
        if not row["views"]:
            continue
        v = row["views"][view]
        K = np.asarray(row["K_wrist"], dtype=np.float64)
        radius = (row.get("cylinder_base_stereo") or {}).get("radius")
        if radius is None:  # no stereo estimate: the grasp's prior (a real run) or the simulator's truth
            radius = row["radius_m"] if "radius_m" in row else row["truth"]["radius"]
        old.append(float(v["delta_theta_deg"]))
        jobs.append((d / v["image"], K, float(radius)))
    task = partial(_replay_view, detect_options=detect_options, perception=perception, use_K=use_K)
    opt = replace(batch or BatchOptions(workers=1), desc="replay")
    seen = list(batch_map(task, jobs, opt, label=lambda _i, job: f"recorded image {job[0]}"))
    new = [float("nan") if x is None else x for x in seen]
    missing = sum(x is None for x in seen)
    mean, std = mean_std(new)
    return ReplayReport(tuple(new), tuple(old), mean, std, missing, len(new), time.perf_counter() - t0)


def _replay_view(
    job: tuple[Path, np.ndarray, float],
    *,
    detect_options: DetectOptions | None,
    perception: WristPerception | None,
    use_K: bool,
) -> float | None:
    """Δθ (deg) of one recorded wrist image ``(path, K (3, 3), radius m)``, None when nothing is detected."""
    image_path, K, radius = job
    fn = perception or detector_wrist_perception(detect_options)
    obs = fn(cv2.imread(str(image_path), cv2.IMREAD_COLOR), K, radius)
    if not obs.present or obs.lines is None:
        return None
    return delta_theta_from_lines(obs.lines, K if use_K else None)
