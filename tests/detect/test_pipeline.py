"""detect.pipeline and detect.evaluation.detection on rendered frames with exact truth (robots.sim) and drawn pipes.

Recall, false positives and accuracy over whole rendered sets are in test_regression.py."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from drawn_band import band_coverage
from script_module import load_script

from detect.evaluation.detection import evaluate_dataset, load_dataset, rocking_sequence, save_worst_grid
from detect.geometry import silhouette_lines
from detect.pipeline import DetectOptions, detect, downscale, draw_detection


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.count_nonzero(a & b) / max(np.count_nonzero(a | b), 1))


def _line_errors(lines: np.ndarray, truth: np.ndarray, at: np.ndarray) -> list[tuple[float, float]]:
    """(offset px at pixel ``at``, angle deg) of each detected line against the matching true line."""
    out = []
    x = np.array([*at, 1.0])
    for ln in lines:
        k = int(np.argmax([ln[:2] @ t[:2] for t in truth]))
        ang = math.degrees(math.acos(min(1.0, float(ln[:2] @ truth[k][:2]))))
        out.append((float(ln @ x - truth[k] @ x), ang))
    return out


@pytest.fixture(scope="module")
def air_frames() -> list:
    return rocking_sequence(3, range_m=1.5, water="air")


def test_rendered_pipe_in_air_lines_mask_and_pose(air_frames: list) -> None:
    for rec in air_frames:
        det = detect(rec.image, DetectOptions(K=rec.K, radius=rec.radius))
        assert det.present
        assert _iou(det.mask, rec.mask) > 0.85  # the silhouette, up to the caps' blur: well above the 0.7 target
        truth = silhouette_lines(rec.axis_point, rec.axis_dir, rec.radius, rec.K)
        ys, xs = np.nonzero(rec.mask)
        for off, ang in _line_errors(det.lines, truth, np.array([xs.mean(), ys.mean()])):
            # Sub-pixel refinement on the full image: a pixel and a degree (the mono target needs ~1 px).
            assert abs(off) < 1.0
            assert ang < 1.0
        assert det.mono is not None
        assert abs(det.mono.distance - rec.distance) / rec.distance < 0.03  # the 3 % target at 1.5 m
        x, y, w, h = det.bbox
        assert det.mask[y : y + h, x : x + w].sum() == det.mask.sum()
        assert {"enhance", "roi", "shape", "refine", "mono", "total"} <= set(det.timings_ms)
    assert detect(air_frames[0].image).mono is None  # no radius/K configured: no pose


def test_drawn_pipe_lines_are_sub_pixel() -> None:
    rng = np.random.default_rng(5)
    H, W = 480, 640
    bg = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 5) * 20
    img = np.clip(np.array([90.0, 150.0, 170.0]) + bg[..., None] + rng.normal(0, 3, (H, W, 3)), 0, 255)
    c = np.array([330.0, 250.0])
    # Supersampled (4x4) coverage, so the edge is where a true antialiased edge would be.
    cover, truth = band_coverage((W, H), c, 0.4, 360.0, 44.0)
    img = img * (1 - cover[..., None]) + np.array([20.0, 105.0, 235.0]) * cover[..., None]
    img = np.clip(img, 0, 255).astype(np.uint8)
    det = detect(img)
    assert det.present
    for off, a in _line_errors(det.lines, truth, c):
        assert abs(off) < 0.5  # sharp synthetic edge: half a pixel
        assert a < 0.5


def test_config_and_overlay() -> None:
    with pytest.raises(ValueError, match="both"):
        DetectOptions(radius=0.05)
    with pytest.raises(ValueError, match="work_width"):
        DetectOptions(work_width=10)
    img = np.full((120, 160, 3), 90, np.uint8)
    det = detect(img, DetectOptions(compute_roi=True))
    assert not det.present and det.mask is None and det.lines is None and det.bbox is None
    assert det.roi_area is not None and det.roi_area.shape == (det.work_size[1], det.work_size[0])
    out = draw_detection(img, det)
    assert out.shape == img.shape and out is not img
    assert np.any(out != img)  # the label text


def test_evaluate_dataset_written_by_the_simulator(tmp_path: Path) -> None:
    from robots.sim.dataset import write_dataset

    write_dataset(tmp_path / "t2", "table2", frames=6, progress=False)
    records = load_dataset(tmp_path / "t2")
    assert len(records) == 6
    report = evaluate_dataset(records, progress=False)
    total = report.counts["total"]
    assert sum(total.values()) == 6
    assert sum(r.kind is not None for r in records) == total["TP"] + total["FN"]
    # The frame outcomes are the pipeline's own decisions against the records' truth.
    for rec, res in zip(records, report.frames, strict=True):
        assert res.present == rec.present
    correct = total["TP"] + total["TN"]
    assert correct >= 4  # a floor for 6 turbid frames; the 965-frame figures are in scripts/eval_detection.py
    # On target: every frame with a pipe is scored against its truth mask; a detection covering most of the pipe
    # lies on it; the paper's hits are at least the detections on the pipe.
    for res in report.frames:
        assert (res.on_target is not None) == res.present
        if res.present and res.detected and res.iou > 0.5:
            assert res.on_target
    on = report.counts_on_target["total"]
    assert on["TP"] <= total["TP"] and on["TP"] + on["FN"] == total["TP"] + total["FN"] and on["TN"] == total["TN"]
    for name in ("Table I", "Table II", "Table III", "paper"):
        assert name in report.markdown
    # Table I per colour: one row per target kind present, with the calibrated target-background separation.
    per_kind = report.table1_md.split("Table I per target colour")[1]
    for kind in {r.kind for r in records if r.kind is not None}:
        row = next(line for line in per_kind.splitlines() if line.startswith(f"| {kind} |"))
        cells = [float(x) for x in row.split("|")[7:11]]  # dE raw, dE pre, threshold raw, threshold pre
        assert cells[0] > 0.0  # the target is never exactly the background's colour
        # "Close to the target colour": nearer it than the midpoint to the background, at most the configured 12.
        for de, th in ((cells[0], cells[2]), (cells[1], cells[3])):
            assert th == pytest.approx(min(12.0, de / 2), abs=0.1)  # both printed to one decimal: <= 0.05 + 0.025 apart
    assert report.table2_csv.splitlines()[0].startswith("target,TP,TN,FP,FN")
    n = save_worst_grid(records, report, tmp_path / "grid.png")
    assert (tmp_path / "grid.png").stat().st_size > 1000 or n == 0
    with pytest.raises(ValueError, match="frames.jsonl"):
        load_dataset(tmp_path / "missing")


def test_eval_script_runs(tmp_path: Path) -> None:
    from robots.sim.dataset import write_dataset

    write_dataset(tmp_path / "t2", "table2", frames=3, progress=False)
    mod = load_script("eval_detection")
    rc = mod.main([str(tmp_path / "t2"), "--out", str(tmp_path / "out"), "--no-sequence", "--no-progress"])
    assert rc in (0, 1)  # 1 = targets not met on 3 frames; the run itself succeeded
    assert (tmp_path / "out" / "tables.md").is_file()
    assert mod.main([str(tmp_path / "nope"), "--no-progress"]) == 2


def test_downscale_is_area_averaging() -> None:
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    out = downscale(img, 256)
    assert out.shape == (192, 256, 3) and out.dtype == np.uint8
    # The working image the ROI_shape thresholds were tuned on: exactly OpenCV's pixel-area average.
    assert np.array_equal(out, cv2.resize(img, (256, 192), interpolation=cv2.INTER_AREA))
    assert downscale(img, None) is img and downscale(img, 640) is img
    assert downscale(img[:10, :40], 32).shape == (8, 32, 3)  # at least 8 px high
