"""Leave-one-out scoring of hand-eye methods on the session itself, and the choice of the winner.

Convention: ``A`` = the robot poses (``T_base_flange`` (N, 4, 4), inverted for eye-to-hand), ``B`` =
``T_cam_board`` (N, 4, 4), ``X`` the hand-eye transform, ``Y`` the fixed board, ``A_i X B_i = Y``.

Each method is fitted without the views of a fold and predicts their board poses
``inv(X) inv(A_k) Y``; the prediction error of the held-out views is a method's score. With corners the score
is the RMS distance (px) of the held-out corners from their prediction (through the camera's distortion), which
is what the calibration is for: it ranks methods by how well they predict what the camera will see. Without
corners it is the RMS over held-out views of ``sqrt(|translation error|^2 / L^2 + |rotation error, rad|^2)`` of
their board poses, ``L`` the median camera-board distance, so the score is unit-free. The worst ``trim``
fraction of the held-out views is left out of each score: a view that no method predicts (a bad PnP, a robot
that had not settled) says nothing about the methods and would only drown their differences.
Up to ``max_folds`` views this is leave-one-out; with
more, views are dealt round-robin into ``max_folds`` folds (k-fold cross-validation), which bounds the cost.

With corners a closed form wins over the best refinement only when it predicts the held-out views better by more
than ``model_z`` standard errors of the paired per-view difference. At a millimetre of robot noise every method's
held-out error is mostly that view's own robot error (the same for all), the methods' scores differ by less than
their scatter, and the lowest score is a draw; the refinement is the maximum likelihood under the noise the session
shows, and its covariance describes its error, which a closed form's (a lower bound) does not.

The other way round, a refinement does not depart from an agreeing consensus of the metric-free closed forms unless
it predicts the held-out views significantly better (:mod:`calib.handeye._consensus`): on a real arm its model can
fail without its residuals showing it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from robots.camera import CameraIntrinsics
from robots.frames import inv_T

Solver = Callable[[str, NDArray[np.int64]], tuple[NDArray[np.float64], NDArray[np.float64]]]
"""(method, training sample indices) -> (X, Y) fitted on those samples; raises ``ValueError`` on failure."""


@dataclass(frozen=True)
class LooOptions:
    """Tunables of the leave-one-out choice (method "auto").

    ``max_folds``: leave-one-out up to this many views, round-robin k-fold beyond; ``candidates``: the methods
    scored (None: every closed form, "refined" and, with corners, "refined-poses"); ``model_warning``: a
    refinement whose score is this factor worse than the best closed form's is reported as a model that does not
    hold on the data; ``trim``: the fraction of worst-predicted views left out of each score; ``model_z``: with
    corners, the paired standard errors by which a closed form must beat the best refinement to be chosen.
    """

    max_folds: int = 5  # folds; bounds the cost at 5 fits per method (5-fold: the usual bias-variance choice)
    candidates: tuple[str, ...] | None = None
    model_warning: float = 1.1  # score ratio; 10 % worse than a closed form is beyond fold-to-fold scatter
    trim: float = 0.1  # fraction of held-out views left out of each score; tuned on: the synthetic outlier sets
    # standard errors of the paired per-view difference by which a closed form must beat the best refinement to win
    # (with corners; module docstring); 2: a one-sided 98 % test; 0: the lower mean over the views both scores count
    model_z: float = 2.0
    # The closed forms' consensus (calib.handeye._consensus): these metric-free solvers agree on a real arm when the
    # data are good (the independent set: within 0.06 deg / 0.6 mm of the vendor's result); paper: Park &
    # Martin 1994, Horaud & Dornaika 1995, Daniilidis 1999 solve the same least-squares problem three ways
    consensus_methods: tuple[str, ...] = ("park", "horaud", "daniilidis")
    consensus_deg: float = 0.1  # deg; each member within this of the consensus (the target tolerance)
    # fraction of the data scale L (median camera-board distance): 1 mm at 0.4 m, the target tolerance
    consensus_rel: float = 2.5e-3


@dataclass(frozen=True)
class LooScore:
    """One method's held-out prediction errors: ``trans_mm`` and ``rot_deg`` RMS over the held-out views of the
    board-pose error (mm assuming metres), ``px`` RMS of the held-out corners (NaN without corners), ``score``
    the ranking figure (module docstring; inf when the method failed on some fold, ``failed`` says why)."""

    method: str
    trans_mm: float
    rot_deg: float
    px: float
    score: float
    failed: str = ""
    # (N,) each held-out view's squared error in the score's unit (px^2 or unit-free), NaN where the score leaves the
    # view out (trimmed) or the method failed: for paired comparisons of two methods
    per_view: NDArray[np.float64] | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class LooReport:
    """Every candidate's :class:`LooScore`, the ``winner`` (lowest score, but for a ``draw``: with corners, the
    closed form that scored lower than the best refinement within the held-out scatter, which then wins; or the
    closed form near the closed forms' ``consensus`` that overruled a refinement, which says why), the best
    closed form and ``margin`` = its score / the winner's (1.0 when the best closed form won, below 1 for a draw or
    a consensus member that predicts a little worse than the best closed form), the
    number of ``folds``, the ``metric`` ("corner px" or "board pose") and ``warnings`` (e.g. a refinement whose
    model does not hold on this data)."""

    scores: tuple[LooScore, ...]
    winner: str
    best_closed_form: str
    margin: float
    folds: int
    n_samples: int
    metric: str
    warnings: tuple[str, ...] = ()
    draw: str = ""  # the closed form that scored lower than the winner within the held-out scatter, if one did
    consensus: str = ""  # why the closed forms' consensus overruled the held-out winner, if it did

    def score_of(self, method: str) -> LooScore:
        for s in self.scores:
            if s.method == method:
                return s
        raise KeyError(method)

    def format(self) -> str:
        kind = "leave-one-out" if self.folds == self.n_samples else f"{self.folds}-fold"
        lines = [f"held-out prediction ({kind} cross-validation, ranked by {self.metric}):"]
        lines.append("  method            board mm   board deg   corners px   score")
        for s in sorted(self.scores, key=lambda s: s.score):
            px = "-" if not np.isfinite(s.px) else f"{s.px:.3f}"
            mark = "  <- chosen" if s.method == self.winner else ""
            if s.failed:
                lines.append(f"  {s.method:16s}  failed: {s.failed}")
                continue
            lines.append(f"  {s.method:16s}  {s.trans_mm:8.3f}   {s.rot_deg:9.4f}   {px:>10s}   {s.score:.5g}{mark}")
        lines.append(
            f"  {self.winner} wins; the best closed form ({self.best_closed_form}) scores {self.margin:.3f}x the winner"
        )
        if self.draw:
            lines.append(
                f"  {self.draw} scored lower within the held-out scatter: a draw, kept {self.winner} (whose covariance "
                "describes its error)"
            )
        if self.consensus:
            lines.append(f"  {self.consensus}")
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def significantly_better(a: LooScore, b: LooScore, z: float) -> bool:
    """Whether ``a`` predicts the held-out views better than ``b`` by more than ``z`` standard errors of the paired
    per-view difference (each view's own robot error cancels in the pair; the views both scores count)."""
    if a.per_view is None or b.per_view is None:
        return a.score < b.score
    d = b.per_view - a.per_view
    d = d[np.isfinite(d)]
    if len(d) < 2:
        return a.score < b.score
    return bool(np.mean(d) > z * np.std(d, ddof=1) / np.sqrt(len(d)))


def folds_of(n: int, max_folds: int) -> list[NDArray[np.int64]]:
    """Held-out index sets: one view each up to ``max_folds`` views, else views dealt round-robin."""
    k = n if n <= max_folds else max_folds
    return [np.arange(f, n, k) for f in range(k)]


def _corner_rms(
    T_pred: NDArray[np.float64], corners: NDArray[np.float64], objects: NDArray[np.float64], intr: CameraIntrinsics
) -> tuple[float, int]:
    """Sum of squared corner distances (px^2) and count of a predicted board pose ``T_pred`` (4, 4)."""
    rv = cv2.Rodrigues(T_pred[:3, :3])[0]
    proj, _ = cv2.projectPoints(objects, rv, T_pred[:3, 3].copy(), intr.K, intr.dist)
    return float(np.sum((proj.reshape(-1, 2) - corners) ** 2)), len(corners)


def leave_one_out(
    A: NDArray[np.float64],
    B: NDArray[np.float64],
    solve: Solver,
    methods: Sequence[str],
    closed_forms: Sequence[str],
    L: float,
    *,
    corner_data: tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]] | None = None,
    intrinsics: CameraIntrinsics | None = None,
    options: LooOptions | None = None,
    progress: Callable[[str], None] | None = None,
) -> LooReport:
    """Score ``methods`` by held-out prediction (module docstring) with ``solve`` and choose the winner.

    ``closed_forms``: which of ``methods`` are closed forms (for the margin); ``L``: the data scale (input length
    unit). ``progress(method)`` is called as each method starts. Raises ``ValueError`` when every method fails.
    """
    opt = options or LooOptions()
    n = len(A)
    folds = folds_of(n, opt.max_folds)
    with_corners = corner_data is not None and intrinsics is not None
    n_trim = int(np.floor(opt.trim * n))
    scores: list[LooScore] = []
    views: dict[str, NDArray[np.float64]] = {}  # per held-out view error of each method scored
    for m in methods:
        if progress is not None:
            progress(m)
        dt2, dr2, px2, npx = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)  # per held-out view
        failed = ""
        for held in folds:
            train = np.setdiff1d(np.arange(n), held)
            try:
                X, Y = solve(m, train)
            except ValueError as e:
                failed = str(e).split(";")[0]
                break
            P = inv_T(X) @ inv_T(A[held]) @ Y  # predicted T_cam_board of the held-out views
            dt2[held] = np.sum((P[:, :3, 3] - B[held, :3, 3]) ** 2, axis=1)
            E = P[:, :3, :3] @ np.swapaxes(B[held, :3, :3], 1, 2)
            dr2[held] = Rotation.from_matrix(E).magnitude() ** 2
            if with_corners:
                for k, Tk in zip(held, P, strict=True):
                    px2[k], npx[k] = _corner_rms(Tk, corner_data[0][k], corner_data[1][k], intrinsics)
        if failed:
            scores.append(LooScore(m, np.nan, np.nan, np.nan, np.inf, failed))
            continue
        per_view = px2 / np.maximum(npx, 1) if with_corners else dt2 / L**2 + dr2
        keep = np.argsort(per_view)[: n - n_trim]  # the views no method predicts are left out (module docstring)
        views[m] = np.where(np.isin(np.arange(n), keep), per_view, np.nan)  # the views its score counts
        t_rms, r_rms = np.sqrt(np.mean(dt2[keep])), np.sqrt(np.mean(dr2[keep]))
        px = float(np.sqrt(np.sum(px2[keep]) / np.sum(npx[keep]))) if with_corners else float("nan")
        score = px if with_corners else float(np.sqrt(np.mean(per_view[keep])))
        scores.append(LooScore(m, 1000.0 * float(t_rms), float(np.degrees(r_rms)), px, score, "", views[m]))
    ok = [s for s in scores if np.isfinite(s.score)]
    if not ok:
        raise ValueError(
            "no hand-eye method could be scored on these poses: "
            + " | ".join(f"{s.method}: {s.failed}" for s in scores)
        )
    win = min(ok, key=lambda s: s.score)
    cf = [s for s in ok if s.method in closed_forms]
    best_cf = min(cf, key=lambda s: s.score) if cf else win
    draw = ""
    refined = [s for s in ok if s.method not in closed_forms]
    if with_corners and win.method in closed_forms and refined:
        best_r = min(refined, key=lambda s: s.score)
        if not significantly_better(win, best_r, opt.model_z):
            draw, win = win.method, best_r
    warnings = []
    for s in ok:
        if s.method not in closed_forms and cf and s.score > opt.model_warning * best_cf.score:
            warnings.append(
                f"{s.method} predicts held-out views worse than {best_cf.method} "
                f"({s.score:.4g} vs {best_cf.score:.4g}): "
                "its model (noise as estimated, rigid board, exact intrinsics, synchronised samples) does not hold "
                "on this data"
            )
    margin = float(best_cf.score / win.score) if win.score > 0 else 1.0
    return LooReport(
        tuple(scores),
        win.method,
        best_cf.method,
        margin,
        len(folds),
        n,
        "corner px" if with_corners else "board pose",
        tuple(warnings),
        draw,
    )
