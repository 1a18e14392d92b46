"""The hand-eye entry points: eye-in-hand (``T_flange_cam``), eye-to-hand (``T_base_cam``), several methods at once.

Convention: ``A`` = the robot poses (``T_base_flange`` (N, 4, 4), inverted for eye-to-hand), ``B`` =
``T_cam_board`` (N, 4, 4), ``X`` the hand-eye transform, ``Y`` the fixed board, ``A_i X B_i = Y``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from calib.handeye._closed_form import CLOSED_FORM_METHODS, closed_form, data_scale
from calib.handeye._consensus import overrule
from calib.handeye._loo import LooOptions, LooReport, leave_one_out
from calib.handeye._model_check import ModelCheck, ModelCheckOptions, check_model, trimmed_rms
from calib.handeye._motion import MotionCheckOptions, MotionQuality, check_motions, check_pair, motion_quality
from calib.handeye._noise import (
    Covariance,
    NoiseEstimate,
    NoiseFit,
    NoiseOptions,
    covariance_of_X,
    estimate_noise,
    exp_T,
    joint_jacobians,
    linearise,
    pixel_sigma,
    pnp_cofactors,
    pose_residuals,
    robot_covariances,
)
from calib.handeye._refine import (
    RefineOptions,
    prior_floor,
    refine_corners,
    refine_pose,
    reprojection_rms,
    undistort_to_pixels,
)
from calib.handeye._result import EyeToHandResult, HandEyeResult, Solution, sample_residuals
from calib.handeye._spread import SpreadLimits, check_spread
from robots.camera import CameraIntrinsics
from robots.frames import as_T, average_T, inv_T, pose_error

if TYPE_CHECKING:
    from robots.kinematics import ArmModel

METHODS = (*CLOSED_FORM_METHODS, "refined", "auto")
"""Every method name of :func:`calibrate_hand_eye`: the closed forms, "refined" and "auto" (the held-out winner);
"refined-poses" ("refined" without its bundle adjustment over the corner pixels) is accepted too."""

_REFINED = ("refined", "refined-poses")

_DEFAULT_MOTION = MotionCheckOptions()  # frozen: a safe default argument
_DEFAULT_REFINE = RefineOptions()
_DEFAULT_SPREAD = SpreadLimits()
_DEFAULT_LOO = LooOptions()
_DEFAULT_CHECK = ModelCheckOptions()
_DEFAULT_NOISE = NoiseOptions()

_CornerData = tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]

# the largest gap between a view's reported flange pose and the arm model's FK of its joints: far above a real arm's
# absolute error (~1 mm / 0.1 deg), far below a wrong flange frame, base frame or joint order (centimetres, degrees)
_JOINTS_MAX_MM, _JOINTS_MAX_DEG = 10.0, 1.0


def arm_jacobians(
    joints: ArrayLike | None, arm: ArmModel | None, T_base_flange: NDArray[np.float64], L: float
) -> NDArray[np.float64] | None:
    """(N, 6, nq) each view's flange error per joint (:func:`calib.handeye._noise.joint_jacobians`) from the
    recorded ``joints`` (N, nq) rad through ``arm`` at its flange frame; None without joints. Raises ``ValueError``
    when only one of the two is given, for a wrong shape, or when the arm's FK of the joints misses the reported
    flange poses (a wrong arm model, base or flange frame)."""
    if joints is None and arm is None:
        return None
    if joints is None or arm is None:
        raise ValueError("joints and arm go together: the recorded joint angles (N, nq) rad and the arm's model")
    q = np.asarray(joints, dtype=np.float64)
    if q.shape != (len(T_base_flange), arm.nq):
        raise ValueError(f"joints must be ({len(T_base_flange)}, {arm.nq}) rad, one row per pose; got {q.shape}")
    T_fk = np.array([arm.fk(qi, "flange") for qi in q])
    err = np.array([pose_error(a, b) for a, b in zip(T_fk, T_base_flange, strict=True)])
    worst = int(np.argmax(err[:, 0] / (_JOINTS_MAX_MM / 1000.0) + np.degrees(err[:, 1]) / _JOINTS_MAX_DEG))
    if 1000.0 * err[worst, 0] > _JOINTS_MAX_MM or np.degrees(err[worst, 1]) > _JOINTS_MAX_DEG:
        raise ValueError(
            f"joints: the arm's FK of pose {worst}'s joints is {1000.0 * err[worst, 0]:.1f} mm / "
            f"{np.degrees(err[worst, 1]):.2f} deg from its T_base_flange; check the arm model, its base and flange "
            "frames and the joints' order (poses in metres)"
        )
    return joint_jacobians(T_fk, np.array([arm.jacobian(qi, "flange") for qi in q]), L)


def joint_prior_covariances(
    theta: NDArray[np.float64], Jq: NDArray[np.float64], refine: RefineOptions, L: float
) -> NDArray[np.float64]:
    """(n, 6, 6) each view's robot covariance under the joint model (:func:`calib.handeye._noise.robot_covariances`
    of the components ``theta`` and the flange errors per joint ``Jq`` (n, 6, nq)) plus the bundle adjustment's
    floor (:func:`calib.handeye._refine.prior_floor`) on every axis: the weights the refinement gives the robot
    poses, and so the ones a prediction of it must use."""
    floor_t, floor_r = prior_floor(refine, L)
    return robot_covariances(theta, "joint", len(Jq), Jq) + np.diag([floor_r**2] * 3 + [(floor_t / L) ** 2] * 3)


def _as_corner_lists(
    corners: Sequence[ArrayLike] | None,
    object_points: Sequence[ArrayLike] | ArrayLike | None,
    intrinsics: CameraIntrinsics | None,
    n: int,
) -> _CornerData | None:
    if corners is None:
        return None
    if intrinsics is None or object_points is None:
        raise ValueError("corner refinement needs corners, object_points and the camera intrinsics together")
    if len(corners) != n:
        raise ValueError(f"got corners for {len(corners)} samples but {n} poses")
    op = object_points
    shared = isinstance(op, np.ndarray) and op.ndim == 2
    cs, ps = [], []
    for k in range(n):
        c = np.asarray(corners[k], dtype=np.float64).reshape(-1, 2)
        p = np.asarray(op if shared else op[k], dtype=np.float64).reshape(-1, 3)
        if len(c) != len(p):
            raise ValueError(f"sample {k}: {len(c)} corners but {len(p)} object points")
        cs.append(c)
        ps.append(p)
    return cs, ps


def _quality(
    A: NDArray[np.float64], B: NDArray[np.float64], motion: MotionCheckOptions | None, setup: str
) -> MotionQuality | None:
    """The motion report (None when ``motion`` is None), raising on a failed check if ``motion`` says so."""
    if motion is None:
        return None
    quality = motion_quality(A, B, motion, setup=setup)
    if motion.raise_on_error:
        check_motions(quality)
    return quality


class _Session:
    """One data set ``A_i X B_i = Y`` with what the solvers need beside it (corners, intrinsics, the data scale,
    the PnP cofactors and the pixel noise); ``robot_inverted``: ``A`` is ``inv(T_base_flange)`` (eye-to-hand);
    ``Jq`` (N, 6, nq): each view's flange error per joint (the joint model of the robot's noise), None without."""

    def __init__(
        self,
        A: NDArray[np.float64],
        B: NDArray[np.float64],
        corner_data: _CornerData | None,
        intrinsics: CameraIntrinsics | None,
        robot_inverted: bool,
        joints: ArrayLike | None = None,
        arm: ArmModel | None = None,
    ) -> None:
        self.A, self.B, self.corner_data, self.intrinsics = A, B, corner_data, intrinsics
        self.robot_inverted = robot_inverted
        self.L = data_scale(B)
        self.Jq = arm_jacobians(joints, arm, inv_T(A) if robot_inverted else A, self.L)
        self.cof: NDArray[np.float64] | None = None
        self.pixel_px = float("nan")
        if corner_data is not None and intrinsics is not None:
            uv = [undistort_to_pixels(c, intrinsics) for c in corner_data[0]]
            self.cof = pnp_cofactors(B, corner_data[1], intrinsics.K, self.L)
            self.pixel_px = pixel_sigma(B, uv, corner_data[1], intrinsics.K)
        self.theta: NDArray[np.float64] | None = None  # the session's variance components, once known
        self.pivot: str | None = None  # without corners: the board-pose noise model of the last estimate
        self.robot_model: str | None = None  # the robot's error model of the last estimate

    def noise_fit(self, X: NDArray, Y: NDArray, idx: NDArray[np.int64], fixed: NDArray | None = None) -> NoiseFit:
        """Robust REML noise and the (X, Y) covariance at X, Y over samples ``idx`` (``fixed``: known components).
        Without corners every estimate picks the board-pose noise model (:func:`estimate_noise`), with the joints
        the robot's; weighting with ``fixed`` components uses the models of the last estimate (the one they came
        from)."""
        lin = linearise(X, Y, self.A[idx], self.B[idx], self.L, robot_inverted=self.robot_inverted)
        cof = None if self.cof is None else self.cof[idx]
        f = estimate_noise(
            lin, self.L, camera_cofactors=cof, pixel_px=self.pixel_px, fixed=fixed,
            pivot=None if cof is not None or fixed is None else self.pivot,
            joint_jacobians=None if self.Jq is None else self.Jq[idx],
            robot_model=None if fixed is None or self.Jq is None else self.robot_model,
        )  # fmt: skip
        if fixed is None:
            self.robot_model = f.robot_model
            if cof is None:
                self.pivot = f.pivot
        return f

    def robot_prior(self, idx: NDArray[np.int64], f_theta: NDArray, noise: NoiseEstimate, refine: RefineOptions):
        """The bundle adjustment's robot prior over samples ``idx`` from the noise estimate (components
        ``f_theta``): (translation, rotation rad) for the Cartesian model, or None and each view's (n, 6, 6)
        covariance (p units) for the joint model; a zero estimate is floored (it would make the robot exact)."""
        if self.robot_model != "joint":
            floor_t, floor_r = prior_floor(refine, self.L)
            return (max(noise.robot_trans, floor_t), max(noise.robot_rot_rad, floor_r)), None
        return None, joint_prior_covariances(f_theta, self.Jq[idx], refine, self.L)

    def fit(
        self, method: str, idx: NDArray[np.int64], refine: RefineOptions, start: _Fitted | None = None
    ) -> _Fitted:
        """``method`` on samples ``idx``: a closed form, "refined-poses" (over the board poses: weighted by the
        estimated noise with corners, robust per-axis spread without) or "refined" (with corners, then the bundle
        adjustment under the estimated robot noise).
        ``start``: a refined solution to start the noise-weighted steps from instead of the closed-form search
        and the robust pose refinement (the held-out folds start from the full session's: the weighted optimum
        does not depend on the start, and it saves most of the cost)."""
        A, B, L = self.A[idx], self.B[idx], self.L
        if method not in _REFINED:
            X = closed_form(method, A, B)
            return _Fitted(X, average_T(A @ X @ B), "", ())
        if start is not None:  # its outliers stay out (the weighted steps would find them again)
            rej = tuple(int(k) for k in np.flatnonzero(np.isin(idx, start.rejected)))
            return self._polish(method, idx, refine, start.X, start.Y, start.init, rej)
        best, best_cost, init = None, np.inf, ""
        for m in refine.init_methods:
            try:
                Xm = closed_form(m, A, B)
            except ValueError:
                continue
            rr, tt = sample_residuals(Xm, average_T(A @ Xm @ B), A, B)
            cost = float(np.median(tt / L + rr))  # unit-free: translation in data scales, rotation in rad
            if cost < best_cost:
                best, best_cost, init = Xm, cost, m
        if best is None:
            raise ValueError("no closed-form hand-eye solver succeeded on these poses; check the motions")
        if self.cof is not None:
            # With corners the board poses' covariances are known (PnP), so the noise-weighted steps are the
            # refinement, robust by their capped-distance weights; refine_pose's per-axis spread ignores the
            # robot's noise and drops good samples when it is large (up to half of them at 1 mm).
            return self._polish(method, idx, refine, best, average_T(A @ best @ B), init, ())
        # Without corners refine_pose (robust, per-component spread) is the start and the noise-weighted steps the
        # refinement, as with corners: its outlier test ignores the residuals' correlations and rejected about one
        # healthy sample in twelve eye-to-hand; a sample is rejected only when the weighted steps find it a blunder.
        X, Y, _ = refine_pose(best, average_T(A @ best @ B), A, B, L, refine)
        return self._polish(method, idx, refine, X, Y, init, ())

    def _polish(
        self, method: str, idx: NDArray[np.int64], refine: RefineOptions, X: NDArray, Y: NDArray, init: str, rej
    ) -> _Fitted:
        A, L = self.A[idx], self.L
        kept = np.setdiff1d(np.arange(len(idx)), rej)
        # maximum likelihood under the session's own noise: Gauss-Newton steps re-weighted by the REML estimate
        noise, estimated = None, None
        theta = self.theta
        for it in range(8):
            # the noise is estimated at the start and again after two steps (a poor start mis-prices it), then held
            f = self.noise_fit(X, Y, idx[kept], None if self.theta is None and it in (0, 2) else theta)
            X, Y, noise = X @ exp_T(f.dp[:6], L), Y @ exp_T(f.dp[6:], L), f.noise
            if self.theta is None and it in (0, 2):
                estimated = f.noise  # the last REML estimate (later steps hold its components)
            theta = f.theta
            if np.max(np.abs(f.dp)) < 1e-9:
                break
        if self.cof is None and estimated is not None and len(rej) < len(idx) // 4:
            # a blunder: its distance under the estimated noise beyond chi2_6(outlier_quantile) (its capped weight
            # below c2(huber) / c2(outlier)); the worst is dropped and the steps re-run from where they ended (one at
            # a time: with a blunder in, the noise is estimated with it, and its neighbours can look bad too)
            w_min = chi2.ppf(_DEFAULT_NOISE.huber_quantile, 6) / chi2.ppf(refine.outlier_quantile, 6)
            worst = int(np.argmin(estimated.weights))
            if estimated.weights[worst] < w_min and len(kept) > 3:
                return self._polish(method, idx, refine, X, Y, init, (*rej, int(kept[worst])))
        reproj = None
        if method == "refined" and self.corner_data is not None:
            cs = [self.corner_data[0][k] for k in idx]
            ps = [self.corner_data[1][k] for k in idx]
            prior, prior_cov = None, None
            if refine.noise_from_data and noise is not None:
                prior, prior_cov = self.robot_prior(idx, theta, noise, refine)
            X, Y, rej, reproj = refine_corners(
                X, Y, A, cs, ps, self.intrinsics, L, refine, prior, self.pixel_px, robot_cov=prior_cov
            )
        return _Fitted(X, Y, init, tuple(int(idx[k]) for k in rej), reproj, estimated, theta if estimated else None)


@dataclass(frozen=True)
class _Fitted:
    X: NDArray[np.float64]
    Y: NDArray[np.float64]
    init: str
    rejected: tuple[int, ...]
    reproj: NDArray[np.float64] | None = None
    noise: NoiseEstimate | None = None  # the REML estimate of the noise-weighted steps, when they ran
    theta: NDArray[np.float64] | None = None  # its variance components


def _solve(
    A: NDArray[np.float64],
    B: NDArray[np.float64],
    method: str,
    refine: RefineOptions,
    corner_data: _CornerData | None,
    intrinsics: CameraIntrinsics | None,
    quality: MotionQuality | None,
    *,
    robot_inverted: bool = False,
    loo: LooOptions = _DEFAULT_LOO,
    check: ModelCheckOptions = _DEFAULT_CHECK,
    joints: ArrayLike | None = None,
    arm: ArmModel | None = None,
) -> Solution:
    """Solve ``A_i X B_i = Y`` (A_i plays ``T_base_flange``, B_i ``T_cam_board``), with the noise estimated from
    the data, the covariance of ``X`` and, for "auto", the held-out scores of every candidate."""
    ses = _Session(A, B, corner_data, intrinsics, robot_inverted, joints, arm)
    n = len(A)
    report = None
    if method == "auto":
        # The noise is the session's: estimated once on every sample (the pose-level fit: cheap, no bundle
        # adjustment), then the folds are weighted with it; that fit also starts the refined folds.
        full = ses.fit("refined-poses", np.arange(n), refine)
        ses.theta = ses.noise_fit(full.X, full.Y, np.setdiff1d(np.arange(n), full.rejected)).theta
        cands = loo.candidates or (
            *CLOSED_FORM_METHODS, "refined", *(("refined-poses",) if corner_data is not None else ())
        )
        report = leave_one_out(
            A, B, lambda m, idx: _xy(ses.fit(m, idx, refine, full)), cands, CLOSED_FORM_METHODS, ses.L,
            corner_data=corner_data, intrinsics=intrinsics, options=loo,
        )  # fmt: skip
        method = report.winner
        fitted = full if method == "refined-poses" or (method == "refined" and corner_data is None) else None
        solved = {}
        for m in CLOSED_FORM_METHODS:
            try:
                solved[m] = closed_form(m, A, B)
            except ValueError:
                continue
        if method in solved or method not in CLOSED_FORM_METHODS:
            if method not in CLOSED_FORM_METHODS:
                fitted = fitted or ses.fit(method, np.arange(n), refine)
            X_win = solved[method] if method in CLOSED_FORM_METHODS else fitted.X
            chosen, why = overrule(report, X_win, solved, ses.L, loo)
            if chosen:
                margin = report.score_of(report.best_closed_form).score / report.score_of(chosen).score
                report = replace(report, winner=chosen, consensus=why, margin=float(margin))
                method, fitted = chosen, None
    else:
        fitted = None
    if fitted is None:
        fitted = ses.fit(method, np.arange(n), refine)
    X, Y = fitted.X, fitted.Y
    reproj = fitted.reproj if fitted.reproj is not None else np.full(n, np.nan)
    if corner_data is not None and fitted.reproj is None:
        reproj = reprojection_rms(X, Y, A, corner_data, intrinsics)
    kept = np.setdiff1d(np.arange(n), fitted.rejected)
    f = ses.noise_fit(X, Y, kept, fitted.theta)  # the refinement's own noise estimate when it made one
    noise = fitted.noise if fitted.noise is not None else f.noise
    model = _model_check(ses, X, Y, reproj, noise, method, report, loo, check)
    if report is not None and not model.holds and report.draw and method not in CLOSED_FORM_METHODS:
        # The draw went to the refinement because its covariance describes its error; with its model broken it
        # does not, so the closed form that predicted the held-out views better is returned.
        why = f"the refinement's model does not hold, so the draw goes to {report.draw}"
        margin = report.score_of(report.best_closed_form).score / report.score_of(report.draw).score
        report = replace(report, winner=report.draw, draw="", warnings=(*report.warnings, why), margin=float(margin))
        return _solve_fixed(ses, report.winner, refine, quality, report, model)
    return _solution(ses, fitted, method, quality, noise, f, report, model, reproj)


def _solution(
    ses: _Session, fitted: _Fitted, method: str, quality: MotionQuality | None, noise: NoiseEstimate, f: NoiseFit,
    report: LooReport | None, model: ModelCheck, reproj: NDArray[np.float64],
) -> Solution:  # fmt: skip
    X, Y = fitted.X, fitted.Y
    cov = covariance_of_X(X, f.cov_p[:6, :6], ses.L)
    rot, trans = sample_residuals(X, Y, ses.A, ses.B)
    return Solution(
        X, Y, method, fitted.init, np.degrees(rot), trans * 1000.0, reproj, fitted.rejected, quality,
        noise, cov, report, model,
    )  # fmt: skip


def _solve_fixed(
    ses: _Session, method: str, refine: RefineOptions, quality: MotionQuality | None, report: LooReport,
    model: ModelCheck,
) -> Solution:  # fmt: skip
    """The solution of ``method`` on every sample, with the held-out ``report`` and ``model`` verdict already made."""
    n = len(ses.A)
    fitted = ses.fit(method, np.arange(n), refine)
    reproj = np.full(n, np.nan)
    if ses.corner_data is not None:
        reproj = reprojection_rms(fitted.X, fitted.Y, ses.A, ses.corner_data, ses.intrinsics)
    f = ses.noise_fit(fitted.X, fitted.Y, np.setdiff1d(np.arange(n), fitted.rejected), fitted.theta)
    return _solution(ses, fitted, method, quality, f.noise, f, report, model, reproj)


def _model_check(
    ses: _Session, X: NDArray, Y: NDArray, reproj: NDArray, noise: NoiseEstimate, method: str,
    report: LooReport | None, loo: LooOptions, check: ModelCheckOptions,
) -> ModelCheck:  # fmt: skip
    """:func:`check_model` of a solution: its own residual in the held-out metric, trimmed as the scores are."""
    with_corners = ses.corner_data is not None
    per_view = reproj**2 if with_corners else np.sum(pose_residuals(X, Y, ses.A, ses.B, ses.L) ** 2, axis=1)
    fit = trimmed_rms(per_view, loo.trim)
    return check_model(noise, method, report, fit, with_corners=with_corners, options=check)


def _xy(f: _Fitted) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    return f.X, f.Y


def _check_method(method: str) -> None:
    if method not in (*METHODS, "refined-poses"):
        raise ValueError(f"unknown hand-eye method {method!r}; choose one of {', '.join(METHODS)}")


def _hand_eye_result(s: Solution) -> HandEyeResult:
    return HandEyeResult(
        s.X, s.Y, s.method, s.rot_deg, s.trans_mm, s.reproj_px, s.rejected, s.quality, s.init_method,
        s.noise, s.covariance, s.loo, s.model,
    )  # fmt: skip


def calibrate_hand_eye(
    T_base_flange: ArrayLike,
    T_cam_board: ArrayLike,
    method: str = "auto",
    *,
    corners: Sequence[ArrayLike] | None = None,
    object_points: Sequence[ArrayLike] | ArrayLike | None = None,
    intrinsics: CameraIntrinsics | None = None,
    motion: MotionCheckOptions | None = _DEFAULT_MOTION,
    refine: RefineOptions = _DEFAULT_REFINE,
    loo: LooOptions = _DEFAULT_LOO,
    check: ModelCheckOptions = _DEFAULT_CHECK,
    joints: ArrayLike | None = None,
    arm: ArmModel | None = None,
) -> HandEyeResult:
    """Eye-in-hand calibration: ``T_flange_cam`` and ``T_base_board`` from N samples of
    ``T_base_flange[i] @ T_flange_cam @ T_cam_board[i] = T_base_board``.

    Parameters
    ----------
    T_base_flange : (N, 4, 4)
        Flange poses reported by the robot.
    T_cam_board : (N, 4, 4)
        Board poses in the camera (solvePnP), same length unit.
    method : str
        "auto" (default): every candidate of ``loo`` (the closed forms, "refined", and with corners
        "refined-poses") scored by held-out prediction on this session (:class:`LooOptions`), the winner
        returned (``result.method``) with every score and the margin in ``result.loo``; with corners a closed form
        that beats the best refinement only within the held-out scatter is a draw (``result.loo.draw``) and the
        refinement is returned, whose covariance describes its error (:class:`LooOptions` ``model_z``); a
        refinement that lands outside the tolerance of an agreeing Park-Horaud-Daniilidis consensus without
        predicting the held-out views significantly better is overruled: the closed form near the consensus that
        predicts best is returned and ``result.loo.consensus`` says why (:mod:`calib.handeye._consensus`). "tsai" (ours,
        :func:`tsai_lenz`), "park", "horaud", "andreff", "daniilidis" (OpenCV), or "refined": the closed form
        of ``refine.init_methods`` with the smallest median residual, refined over the board poses: with
        ``corners`` by maximum likelihood under the noise estimated from the session (Gauss-Newton steps weighted
        by each board pose's PnP covariance and the estimated robot noise; robust: capped-distance weights),
        without by robust nonlinear least squares (residuals in units of their robust spread, outlier samples
        rejected in ``result.rejected`` and the problem re-solved without them); then, with ``corners``, by a
        bundle adjustment over the corner reprojection errors that also estimates small corrections of the
        reported robot poses under the estimated robot noise. "refined-poses": "refined" without the bundle
        adjustment. Every result carries the session's noise
        (``result.noise``) and the covariance of ``T_flange_cam`` (``result.covariance``); it is the
        noise-weighted least-squares estimator's, so for a closed form it is a lower bound.
    corners : N arrays (M_i, 2) px, optional
        Detected corners; needs ``object_points`` ((M, 3) shared or N arrays (M_i, 3), board frame) and the
        camera ``intrinsics`` with them.
    motion : MotionCheckOptions or None
        The motion checks (:func:`motion_quality`, default thresholds), run first; None skips them and the report
        (``result.quality`` is then None), e.g. to time the solvers alone.
    refine : RefineOptions
        Tunables of "refined" (default :class:`RefineOptions`).
    loo : LooOptions
        Folds and candidates of "auto".
    check : ModelCheckOptions
        The bounds of ``result.model``, the verdict whether the refinement's model holds on this data
        (:mod:`calib.handeye._model_check`); with "auto" a refinement whose model does not hold loses a draw to
        the closed form that predicted the held-out views better.
    joints : (N, nq) rad, optional
        The joint angles the robot reported with each pose; with ``arm`` (its model,
        :class:`robots.kinematics.ArmModel`, whose FK of the joints gives ``T_base_flange``) the robot's noise may
        be joint noise through each view's arm Jacobian, ``Sigma_i = s_q^2 J_i J_i^T`` plus a translation
        (:data:`calib.handeye._noise.ROBOT_MODELS`), strongly anisotropic and different at every view; the
        session's estimate chooses between it and the Cartesian model by Schwarz's rule
        (``result.noise.robot_model``) and the refinement, its bundle adjustment and the covariance weight each
        view with its own.

    Raises
    ------
    ValueError
        Malformed or unpaired poses, an unknown method, a failed solver, or a degenerate motion set (unless
        ``motion`` is None or ``motion.raise_on_error`` is False); ``joints`` without ``arm`` or the other way round,
        or joints whose FK misses the poses by more than 10 mm / 1 deg.
    """
    _check_method(method)
    T_bf, T_cb = check_pair(T_base_flange, T_cam_board)
    cd = _as_corner_lists(corners, object_points, intrinsics, len(T_bf))
    q = _quality(T_bf, T_cb, motion, "eye-in-hand")
    s = _solve(T_bf, T_cb, method, refine, cd, intrinsics, q, loo=loo, check=check, joints=joints, arm=arm)
    return _hand_eye_result(s)


def calibrate_eye_to_hand(
    T_base_flange: ArrayLike,
    T_cam_board: ArrayLike,
    method: str = "refined",
    *,
    corners: Sequence[ArrayLike] | None = None,
    object_points: Sequence[ArrayLike] | ArrayLike | None = None,
    intrinsics: CameraIntrinsics | None = None,
    motion: MotionCheckOptions | None = _DEFAULT_MOTION,
    refine: RefineOptions = _DEFAULT_REFINE,
    spread: SpreadLimits = _DEFAULT_SPREAD,
    loo: LooOptions = _DEFAULT_LOO,
    check: ModelCheckOptions = _DEFAULT_CHECK,
    joints: ArrayLike | None = None,
    arm: ArmModel | None = None,
) -> EyeToHandResult:
    """Eye-to-hand calibration: a fixed camera watches a board carried by the flange.

    Same inputs as :func:`calibrate_hand_eye` (``joints`` and ``arm`` too); returns ``T_base_cam`` and
    ``T_flange_board`` (4, 4). Solved as
    ``inv(T_base_flange[i]) T_base_cam T_cam_board[i] = T_flange_board`` (the eye-in-hand problem with the
    robot poses inverted, as OpenCV's documentation recommends for this set-up). ``spread``: the result is
    refused when the RMS over the kept samples of ``residual_trans_mm`` or ``residual_rot_deg``
    (``rms_trans_mm``, ``rms_rot_deg``) exceeds it (poses in metres).

    Raises
    ------
    UnusableCalibrationError
        (a ``ValueError``) The residuals' spread exceeds ``spread`` (unless ``spread.refuse`` is False); it
        carries the figures and the result.
    ValueError
        As :func:`calibrate_hand_eye`.
    """
    _check_method(method)
    T_bf, T_cb = check_pair(T_base_flange, T_cam_board)
    cd = _as_corner_lists(corners, object_points, intrinsics, len(T_bf))
    T_flange_base = inv_T(T_bf)
    q = _quality(T_flange_base, T_cb, motion, "eye-to-hand")
    s = _solve(
        T_flange_base, T_cb, method, refine, cd, intrinsics, q, robot_inverted=True, loo=loo, check=check,
        joints=joints, arm=arm,
    )  # fmt: skip
    r = EyeToHandResult(
        s.X, s.Y, s.method, s.rot_deg, s.trans_mm, s.reproj_px, s.rejected, s.quality, s.init_method,
        s.noise, s.covariance, s.loo, s.model,
    )  # fmt: skip
    check_spread(
        "eye-to-hand calibration (T_base_cam)",
        r.rms_trans_mm,
        r.rms_rot_deg,
        len(r.used),
        spread,
        r,
        "the fixed camera's intrinsics, that the board is rigid on the flange and the board size used",
    )
    return r


def session_uncertainty(
    T_hand_eye: ArrayLike,
    T_fixed: ArrayLike,
    T_base_flange: ArrayLike,
    T_cam_board: ArrayLike,
    *,
    setup: str = "eye-in-hand",
) -> tuple[NoiseEstimate, Covariance]:
    """The noise a session of board poses shows at a solution found elsewhere, and that solution's covariance.

    ``T_hand_eye`` / ``T_fixed`` (4, 4): ``T_flange_cam`` / ``T_base_board`` for ``setup`` "eye-in-hand",
    ``T_base_cam`` / ``T_flange_board`` for "eye-to-hand" (OpenCV's AX = ZB registration is this problem with the
    stereo rig as the camera); ``T_base_flange``, ``T_cam_board`` (N, 4, 4) as :func:`calibrate_hand_eye` takes
    them. Returns the robust REML noise of the pose-level model (:class:`calib.handeye.NoiseEstimate`, the board-pose
    noise estimated with the robot's) and the covariance of ``T_hand_eye`` in its parent frame
    (:class:`calib.handeye.Covariance`): the noise-weighted least-squares estimator's, what "refined" reports, so for
    another solver's solution a lower bound. Raises ``ValueError`` for unpaired poses or an unknown ``setup``.
    """
    if setup not in ("eye-in-hand", "eye-to-hand"):
        raise ValueError(f"setup must be 'eye-in-hand' or 'eye-to-hand', got {setup!r}")
    T_bf, T_cb = check_pair(T_base_flange, T_cam_board)
    inverted = setup == "eye-to-hand"
    X, Y = as_T(T_hand_eye, "T_hand_eye"), as_T(T_fixed, "T_fixed")
    ses = _Session(inv_T(T_bf) if inverted else T_bf, T_cb, None, None, inverted)
    f = ses.noise_fit(X, Y, np.arange(len(T_bf)))
    return f.noise, covariance_of_X(X, f.cov_p[:6, :6], ses.L)


def session_refinement(
    T_hand_eye: ArrayLike,
    T_fixed: ArrayLike,
    T_base_flange: ArrayLike,
    T_cam_board: ArrayLike,
    *,
    setup: str = "eye-in-hand",
    refine: RefineOptions = _DEFAULT_REFINE,
) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[int, ...], NoiseEstimate, Covariance]:
    """The "refined-poses" refinement (noise-weighted steps under the session's own REML noise, blunders dropped)
    started from a solution found elsewhere, e.g. OpenCV's AX = ZB.

    Arguments as :func:`session_uncertainty`. Returns the refined ``T_hand_eye`` and ``T_fixed`` (4, 4), the indices
    of the samples dropped as blunders, the session's noise and the refined ``T_hand_eye``'s covariance (its
    parent frame), which describes this estimator (for the unrefined start it is only a lower bound). Raises
    ``ValueError`` for unpaired poses or an unknown ``setup``.
    """
    if setup not in ("eye-in-hand", "eye-to-hand"):
        raise ValueError(f"setup must be 'eye-in-hand' or 'eye-to-hand', got {setup!r}")
    T_bf, T_cb = check_pair(T_base_flange, T_cam_board)
    inverted = setup == "eye-to-hand"
    ses = _Session(inv_T(T_bf) if inverted else T_bf, T_cb, None, None, inverted)
    n = len(T_bf)
    X0, Y0 = as_T(T_hand_eye, "T_hand_eye"), as_T(T_fixed, "T_fixed")
    fitted = ses._polish("refined-poses", np.arange(n), refine, X0, Y0, "", ())
    f = ses.noise_fit(fitted.X, fitted.Y, np.setdiff1d(np.arange(n), fitted.rejected), fitted.theta)
    noise = fitted.noise if fitted.noise is not None else f.noise
    return fitted.X, fitted.Y, fitted.rejected, noise, covariance_of_X(fitted.X, f.cov_p[:6, :6], ses.L)


def compare_methods(
    T_base_flange: ArrayLike,
    T_cam_board: ArrayLike,
    methods: Sequence[str] = METHODS,
    *,
    corners: Sequence[ArrayLike] | None = None,
    object_points: Sequence[ArrayLike] | ArrayLike | None = None,
    intrinsics: CameraIntrinsics | None = None,
    motion: MotionCheckOptions | None = _DEFAULT_MOTION,
    refine: RefineOptions = _DEFAULT_REFINE,
    loo: LooOptions = _DEFAULT_LOO,
) -> dict[str, HandEyeResult]:
    """Several methods on the same eye-in-hand data; name -> :class:`HandEyeResult`. The motion check runs
    once and every result carries its report. Raises as :func:`calibrate_hand_eye`."""
    for m in methods:
        _check_method(m)
    T_bf, T_cb = check_pair(T_base_flange, T_cam_board)
    cd = _as_corner_lists(corners, object_points, intrinsics, len(T_bf))
    q = _quality(T_bf, T_cb, motion, "eye-in-hand")
    out = {}
    for m in methods:
        out[m] = _hand_eye_result(_solve(T_bf, T_cb, m, refine, cd, intrinsics, q, loo=loo))
    return out
