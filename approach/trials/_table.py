"""The paper's Table V analogue and the trials' pictures (Δθ histogram, a wrist view with Δθ, joint history)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from approach.grasp import GraspResult
from approach.trials._records import TrialsReport, mean_std
from detect.geometry import axis_line_from_silhouettes
from robots.driver import JointLimits
from robots.io import atomic_save_figure, atomic_write_png
from robots.paper import PAPER_TABLE_V
from robots.sim.arm import JointHistory

__all__ = ["draw_delta_theta", "table_v_markdown", "write_plots"]


def table_v_markdown(report: TrialsReport) -> str:
    """The paper's Table V analogue (markdown): Δθ mean ± std ours vs the paper, and every stage's error."""
    s = report.stage_errors
    pm = lambda ms, f=2: f"{ms[0]:.{f}f} ± {ms[1]:.{f}f}"  # noqa: E731
    rows = [
        "| quantity | ours | paper (Table V) |",
        "| --- | --- | --- |",
        f"| Δθ at the stereo-guided viewpoint (deg, measured) "
        f"| {report.first_mean_deg:.2f} ± {report.first_std_deg:.2f} "
        f"| {PAPER_TABLE_V[0]:.2f} ± {PAPER_TABLE_V[1]:.2f} |",
        f"| Δθ after eye-in-hand refinement (deg, measured) | {report.mean_deg:.2f} ± {report.std_deg:.2f} | — |",
        f"| grasp success | {report.successes}/{report.n} | 15/15 |",
        f"| wrist views per trial | {pm(mean_std([t.errors.get('wrist_views', np.nan) for t in report.trials]), 1)} "
        "| — |",
    ]
    if s is not None:
        rows += [
            f"| Δθ truth at the first / final view (deg) | {pm(s.true_delta_theta_first_deg)} / "
            f"{pm(s.true_delta_theta_final_deg)} | — |",
            f"| stereo axis error (deg) | {pm(s.stereo_axis_deg)} | — |",
            f"| stereo centre off the true axis (mm) | {pm(s.stereo_offset_mm, 1)} | — |",
            f"| stereo radius error (mm) | {pm(s.stereo_radius_mm, 1)} | — |",
            f"| hand-eye error (mm, deg) | {s.handeye_mm:.2f}, {s.handeye_deg:.3f} | — |",
            f"| registration error (mm, deg) | {s.registration_mm:.2f}, {s.registration_deg:.3f} | — |",
            f"| axis in base after registration (deg, mm) | {pm(s.base_axis_deg)}, {pm(s.base_offset_mm, 1)} | — |",
            f"| axis after eye-in-hand refinement (deg, mm) | {pm(s.refined_axis_deg)}, {pm(s.refined_offset_mm, 1)} "
            "| — |",
        ]
    rows.append(
        f"\n{report.n} trials, perception: {report.perception}, calibration: {report.calibration_source}; "
        f"{report.trials_seconds:.1f} s for the trials, {report.seconds:.1f} s in all; joint history within every "
        f"limit: {report.joint_limits_ok}."
    )
    return "\n".join(rows)


def write_plots(
    out: Path, report: TrialsReport, results: Sequence[GraspResult], history: JointHistory, limits: JointLimits
) -> dict[str, str]:
    """Write ``delta_theta_hist.png``, ``eye_in_hand_delta_theta.png`` and ``joint_trajectories.png`` into
    ``out``; returns their paths by name. ``history``: the arm's joint history over the run (sim time, s),
    ``limits``: its joint limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files: dict[str, str] = {}
    # Δθ histogram
    fig, ax = plt.subplots(figsize=(6, 3.5))
    bins = np.linspace(0.0, max(4.0, max(report.delta_theta_first_deg + report.delta_theta_deg, default=1.0)), 25)
    ax.hist(report.delta_theta_first_deg, bins=bins, alpha=0.6, label="stereo-guided viewpoint")
    ax.hist(report.delta_theta_deg, bins=bins, alpha=0.6, label="after eye-in-hand refinement")
    ax.axvline(PAPER_TABLE_V[0], color="k", ls="--", label=f"paper mean {PAPER_TABLE_V[0]}°")
    ax.set_xlabel("Δθ (deg)")
    ax.set_ylabel("trials")
    ax.set_title(
        f"Δθ over {report.n} trials: stereo-guided {report.first_mean_deg:.2f} ± {report.first_std_deg:.2f}°, "
        f"refined {report.mean_deg:.2f} ± {report.std_deg:.2f}°",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out / "delta_theta_hist.png"
    atomic_save_figure(fig, p)
    plt.close(fig)
    files["delta_theta_histogram"] = str(p)

    # an eye-in-hand frame with Δθ drawn
    for res in results:
        if res.views and res.views[-1].observation.lines is not None:
            v = res.views[-1]
            img = draw_delta_theta(v.image, v.observation.lines, v.delta_theta_deg)
            files["eye_in_hand_delta_theta"] = str(atomic_write_png(out / "eye_in_hand_delta_theta.png", img))
            break

    # joint trajectories against their limits
    h, lim = history, limits
    step = max(1, h.t.shape[0] // 4000)
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for j in range(h.q.shape[1]):
        axes[0].plot(h.t[::step], h.q[::step, j], lw=0.8, label=f"q{j}")
        axes[1].plot(h.t[::step], h.qd[::step, j], lw=0.8)
    axes[0].set_ylabel("q (rad)")
    vmax = float(np.max(lim.velocity))
    axes[1].axhline(vmax, color="r", ls="--", lw=0.8, label="velocity limit")
    axes[1].axhline(-vmax, color="r", ls="--", lw=0.8)
    axes[1].set_ylabel("q̇ (rad/s)")
    axes[1].set_xlabel("sim time (s)")
    margin = float(np.min(np.minimum(lim.upper - h.q.max(axis=0), h.q.min(axis=0) - lim.lower)))
    peak = float(np.max(np.abs(h.qd) / lim.velocity))
    axes[0].set_title(
        f"joint history: closest approach to a position limit {margin:.2f} rad; "
        f"peak |q̇| {100 * peak:.0f}% of its limit",
        fontsize=9,
    )
    axes[0].legend(ncol=6, fontsize=7)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    p = out / "joint_trajectories.png"
    atomic_save_figure(fig, p)
    plt.close(fig)
    files["joint_trajectories"] = str(p)
    return files


def draw_delta_theta(
    image: NDArray[np.uint8], lines: ArrayLike, delta_theta_deg: float, K: ArrayLike | None = None
) -> NDArray[np.uint8]:
    """The wrist image (H, W, 3) with the contour lines (green), the projected axis (red), the image y axis
    through the axis' centre (white) and the Δθ value."""
    img = np.ascontiguousarray(np.asarray(image).copy())
    H, W = img.shape[:2]

    def draw(ln: NDArray, colour: tuple[int, int, int], th: int) -> None:
        a, b, c = ln
        if abs(a) > abs(b):
            p1, p2 = (-(b * 0 + c) / a, 0.0), (-(b * (H - 1) + c) / a, H - 1.0)
        else:
            p1, p2 = (0.0, -c / b), (W - 1.0, -(a * (W - 1) + c) / b)
        cv2.line(
            img, (int(round(p1[0])), int(round(p1[1]))), (int(round(p2[0])), int(round(p2[1]))), colour, th, cv2.LINE_AA
        )

    L = np.asarray(lines, dtype=np.float64)
    for ln in L:
        draw(ln, (0, 220, 0), 1)
    l0 = axis_line_from_silhouettes(L, K)
    draw(l0, (0, 0, 255), 2)
    a, b, c = l0
    u_mid = -(b * (H / 2) + c) / a if abs(a) > 1e-9 else W / 2
    cv2.line(img, (int(round(u_mid)), 0), (int(round(u_mid)), H - 1), (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(
        img,
        f"dtheta = {delta_theta_deg:.2f} deg",
        (10, 28),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.8,
        (255, 255, 255),
        2,
        cv2.LINE_AA,
    )
    return img
