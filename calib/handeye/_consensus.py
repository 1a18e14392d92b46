"""The closed forms' consensus, and when it overrules a refinement that departs from it.

Convention: ``A`` = the robot poses (``T_base_flange`` (N, 4, 4), inverted for eye-to-hand), ``B`` =
``T_cam_board`` (N, 4, 4), ``X`` the hand-eye transform, ``Y`` the fixed board, ``A_i X B_i = Y``; ``L`` the
data scale (median camera-board distance, input length unit).

Park, Horaud and Daniilidis solve ``A_ij X = X B_ij`` in three different ways with no noise model at all. When
they agree, their answer is what the motions say; a refinement that lands away from them does so through its
model (independent per-view robot noise of the size estimated, exact intrinsics, a rigid board). On a real arm that
model can fail without its residuals showing it: a systematic kinematic error or a published camera matrix a few
pixels off is absorbed by the per-view robot corrections and the camera, and the refinement moves by more than its
own covariance admits. So "auto" lets a refinement depart from an agreeing consensus only when it predicts the
held-out views significantly better than every member (``LooOptions.model_z`` paired standard errors); otherwise
it returns the closed form near the consensus that predicts best, and the report says why. The same holds for a
closed form that won outright but lies away from the others (Tsai-Lenz solves the rotation first, on its own).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calib.handeye._loo import LooOptions, LooReport, significantly_better
from robots.frames import average_T, pose_error


@dataclass(frozen=True)
class Consensus:
    """The closed forms' consensus ``X`` (4, 4) (their SE(3) mean), whether every member lies within the
    tolerance of it (``agree``), and each member's distance from it (``spread``: method -> (length unit, rad))."""

    X: NDArray[np.float64]
    agree: bool
    spread: dict[str, tuple[float, float]]


def consensus_of(solutions: Mapping[str, NDArray[np.float64]], L: float, options: LooOptions) -> Consensus | None:
    """The consensus of the ``options.consensus_methods`` among ``solutions`` (method -> X (4, 4)); None when fewer
    than two of them were solved. Members agree when each lies within ``consensus_deg`` and ``consensus_rel * L``
    of the mean."""
    Xs = {m: solutions[m] for m in options.consensus_methods if m in solutions}
    if len(Xs) < 2:
        return None
    Xc = average_T(np.array(list(Xs.values())))
    spread = {m: pose_error(X, Xc) for m, X in Xs.items()}
    agree = all(_within(t, r, L, options) for t, r in spread.values())
    return Consensus(Xc, agree, spread)


def _within(trans: float, rot_rad: float, L: float, options: LooOptions) -> bool:
    return trans <= options.consensus_rel * L and np.degrees(rot_rad) <= options.consensus_deg


def overrule(
    report: LooReport,
    X_winner: NDArray[np.float64],
    solutions: Mapping[str, NDArray[np.float64]],
    L: float,
    options: LooOptions,
) -> tuple[str, str]:
    """The method to return instead of the held-out winner (full-session solution ``X_winner``: a refinement, or a
    closed form such as Tsai-Lenz that won outright), and the reason, or ``("", "")`` when the winner stands.
    ``solutions``: the closed forms' full-session ``X``.

    The winner stands unless the consensus members agree, the winner lies outside their tolerance, and it is not
    significantly better (``options.model_z``) than each member that was scored. Otherwise the closed form that
    predicts the held-out views best among those within the tolerance of the consensus is returned."""
    cons = consensus_of(solutions, L, options)
    if cons is None or not cons.agree:
        return "", ""
    t, r = pose_error(X_winner, cons.X)
    if _within(t, r, L, options):
        return "", ""
    win = report.score_of(report.winner)
    members = [s for s in report.scores if s.method in cons.spread and np.isfinite(s.score)]
    if not members or all(significantly_better(win, s, options.model_z) for s in members):
        return "", ""
    near = [
        s
        for s in report.scores
        if s.method in solutions
        and np.isfinite(s.score)
        and _within(*pose_error(solutions[s.method], cons.X), L, options)
    ]
    best = min(near, key=lambda s: s.score)  # the members are near
    worst_t = max(v[0] for v in cons.spread.values()) / L
    worst_r = np.degrees(max(v[1] for v in cons.spread.values()))
    reason = (
        f"the closed forms {', '.join(cons.spread)} agree (each within {worst_t:.2g} L / {worst_r:.3f} deg of their "
        f"mean); {report.winner} lies {t / L:.2g} L / {np.degrees(r):.3f} deg from it and does not predict the "
        f"held-out views significantly better ({options.model_z:g} paired standard errors)"
        + (": its model does not hold on this data" if report.winner not in solutions else "")
        + f"; returned {best.method} (L = the median camera-board distance, {L:.4g})"
    )
    return best.method, reason
