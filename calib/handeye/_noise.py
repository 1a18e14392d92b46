"""Noise from the session itself and the covariance of the hand-eye transform.

Convention: ``A`` = the robot poses (``T_base_flange`` (N, 4, 4), inverted for eye-to-hand), ``B`` =
``T_cam_board`` (N, 4, 4), ``X`` the hand-eye transform, ``Y`` the fixed board, ``A_i X B_i = Y``; ``L`` the
data scale (median camera-board distance, input length unit). Perturbations are 6-vectors
``(rotation vector rad, translation / L)``.

Noise model (one sample i). The robot reports ``T_base_flange_i exp(d_i)`` instead of the true flange pose,
``d_i`` in the flange frame with rotation ``N(0, s_rr^2 I)`` and translation ``N(0, s_rt^2 I)``; the camera
measures ``exp(e_i) T_cam_board_i`` with ``e_i`` (camera frame) either ``N(0, s_px^2 C_i)`` where ``C_i`` is the
PnP cofactor ``(J_i^T J_i)^-1`` of the board's corners (with corners: ``s_px`` is the pixel noise, estimated from
each view's own PnP residuals), or, without corners, a rotation ``N(0, s_cr^2 I)`` about a pivot and a
translation of the board's origin ``N(0, s_ca^2)`` along each camera axis a. The pivot is chosen per session by
the restricted likelihood: the board's origin (PnP's error from noisy corners: the board turns about itself,
which the image pins down, and slides mostly along the optical axis) or the camera centre (a camera matrix a few
px off turns every view's rays so). The two differ by the board's lever arm: about the camera centre the origin
moves by the angle times the distance, 1 mm per 0.05 deg at 1.2 m; with the camera centre alone the eye-to-hand
covariance held 78-88 % of its 95 % intervals on 12 poses.
When the joints of each view are known (``joint_jacobians``), the robot's error may instead be joint noise:
``d_i = J_i dq_i``, ``dq_i ~ N(0, s_q^2 I)``, ``J_i`` the arm's Jacobian at view i in the flange frame, plus an
isotropic translation (what the joints do not explain); its covariance ``s_q^2 J_i J_i^T + s_rt^2 I`` is strongly
anisotropic (the wrist's lever arms) and differs from view to view, which one Cartesian covariance for every view
cannot describe (the refinement would weight the views wrongly, far from the Cramer-Rao bound). Which of the two
models holds is chosen like the board-pose models, by Schwarz's rule on the restricted likelihood (both have two
robot components).
The residual ``r_i`` (6,) of :func:`pose_residuals` (predicted minus measured board pose,
translation / L, rotation) is linearised in the unknowns' perturbations (``X``, ``Y``: 12) and in the noises,
``r_i = J_i dp + G_i d_i + H_i e_i``, so ``Cov(r_i) = sum_k s_k^2 Q_ki`` with one cofactor block ``Q_ki`` per
variance component.

The variance components are estimated by restricted maximum likelihood on the stacked residuals (iterative
MINQUE / Foerstner's variance-component estimation: ``sum_l tr(P Q_k P Q_l) s_l^2 = v^T Q_k v``,
``P = W - W J (J^T W J)^-1 J^T W``, ``v = P l``), which accounts for the 12 fitted parameters. Robust: a
sample whose Mahalanobis distance under the plain estimate exceeds ``sqrt(chi2_6(huber_quantile))`` gets its
covariance inflated (by d^2 / threshold, which caps its weighted distance) and REML runs again, so one bad
view does not inflate the noise of all.
The covariance of ``X`` is then
``(J^T W J)^-1`` (the weighted least-squares estimator's, the "refined" method's), rotated into ``X``'s parent
frame (flange for eye-in-hand, base for eye-to-hand), and widened for the variance components' own uncertainty:
each parameter's variance is ``sum_k s_k^2 D_kj`` (``D_k = N^-1 J^T W Q_k W J N^-1``), an estimate with
Satterthwaite's ``nu_j = 2 (sum_k s_k^2 D_kj)^2 / (d_j^T Cov(s^2) d_j)`` degrees of freedom (``Cov(s^2) = 2 S^-1``,
``S`` the REML system's ``tr(P Q_k P Q_l)``), so its 1.96-sigma interval is Student's: the sigma is scaled by
``t_{0.975, nu_j} / z_{0.975}``. Two components the data cannot tell apart (the robot's and the board's rotation
eye-to-hand on a few poses) enter through their covariance, so the widening is the ambiguity they leave in X.

References
----------
W. Foerstner, "Ein Verfahren zur Schaetzung von Varianz- und Kovarianzkomponenten", AVN 1979 (iterative VCE).
K.-R. Koch, "Parameter Estimation and Hypothesis Testing in Linear Models", Springer 1999, ch. 3.6 (MINQUE, REML).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import nnls
from scipy.spatial.transform import Rotation
from scipy.stats import chi2, norm
from scipy.stats import t as student_t

from robots.frames import inv_T, make_T

_H = 1e-6  # perturbation step of the numerical Jacobians (rad, and fractions of L)
_ROBOT_COMPONENTS = {
    "cartesian": ("robot rotation", "robot translation"),
    "joint": ("robot joints", "robot translation"),
}

ROBOT_MODELS = tuple(_ROBOT_COMPONENTS)
"""The robot's pose-error models (:func:`estimate_noise` ``robot_model``): "cartesian", a rotation and a translation
of the flange, each isotropic and the same at every view; "joint", the error of isotropic joint noise through each
view's arm Jacobian, ``J_i diag(s_q^2) J_i^T``, plus an isotropic translation (what joint angles do not explain:
link lengths, temperature, the base's mounting)."""


def _components(robot_model: str, n_rot: int, corners: bool) -> tuple[str, ...]:
    """The variance components' names in their order."""
    board = () if corners else ("board rotation",) * n_rot + ("board translation",) * 3
    return (*_ROBOT_COMPONENTS[robot_model], *board)


@dataclass(frozen=True)
class NoiseOptions:
    """Tunables of :func:`estimate_noise`.

    ``huber_quantile``: chi-square (6 dof) quantile beyond which a sample is down-weighted (1.0: plain REML);
    ``max_iter`` / ``tol``: REML iterations (both stages together; the second starts by half-way at the latest)
    and relative change at which a stage stops;
    ``floor``: the smallest
    standard deviation a component may take (fraction of L for lengths, rad for angles), because a component
    the data cannot see would otherwise collapse to zero and make the weights singular; ``ceiling``: the largest
    (same units), because two components the data cannot tell apart (the robot's and the board poses' rotation,
    eye-to-hand on a few samples) can otherwise trade places without bound, one growing past any meaning until the
    weights are singular. A component at the ceiling is reported (:attr:`NoiseEstimate.at_bound`): the model does
    not hold on the data.
    """

    huber_quantile: float = 0.99  # chi-square quantile, 6 dof; tuned on: the synthetic eye-in-hand sets
    max_iter: int = 30  # REML iterations; tuned on: the synthetic eye-in-hand sets (converges in 5-15)
    tol: float = 1e-3  # relative change of every variance (0.05 % of a sigma); tuned on: the synthetic sets
    floor: float = 1e-7  # fraction of L / rad; far below any real noise (0.04 um at 0.4 m)
    ceiling: float = 0.1  # fraction of L / rad; far above any real noise (40 mm at 0.4 m, 5.7 deg)


@dataclass(frozen=True)
class NoiseEstimate:
    """The noise the session shows (1 sigma per axis).

    ``robot_trans`` (input length unit) and ``robot_rot_rad``: the robot's reported-pose error (without corners
    ``robot_trans`` includes the board-pose translation noise: the two look alike); ``pixel_px``: the corner
    noise (NaN without corners); ``camera_trans`` / ``camera_rot_rad``: the board-pose error, the median over
    views of the PnP covariance's per-axis RMS with corners, ``camera_rot_rad`` estimated directly without
    (``camera_trans`` NaN);
    ``weights`` (N,): the robust weight of each sample (1 = full, smaller = partly discounted);
    ``redundancy``: degrees of freedom left (6 N - 12); ``iterations`` of the REML; ``at_bound``: the components
    that ended at :attr:`NoiseOptions.ceiling` ("robot rotation", "robot joints", "robot translation", "board
    rotation", "board translation"), empty when none did; ``robot_model``: the robot's error model chosen
    (:data:`ROBOT_MODELS`); ``robot_joint_rad``: with "joint", the joint noise (1 sigma per joint), NaN otherwise;
    ``robot_rot_rad`` and ``robot_trans`` are then the flange's per-axis RMS that it gives over the session's views
    (the translation with the Cartesian part), and ``robot_free_trans`` (input length unit, 1 sigma per axis) the
    isotropic translation beyond the joints' (NaN with "cartesian"): with the joints' noise it gives each view's
    covariance (:func:`robot_covariances`), also of views not taken (:func:`calib.handeye.predict_covariance`).
    """

    robot_trans: float
    robot_rot_rad: float
    pixel_px: float
    camera_trans: float
    camera_rot_rad: float
    weights: NDArray[np.float64]
    redundancy: int
    iterations: int
    at_bound: tuple[str, ...] = ()
    robot_model: str = "cartesian"
    robot_joint_rad: float = float("nan")
    robot_free_trans: float = float("nan")

    @property
    def robot_joint_deg(self) -> float:
        return float(np.degrees(self.robot_joint_rad))

    @property
    def robot_trans_mm(self) -> float:
        return 1000.0 * self.robot_trans  # assuming metres, as every report here

    @property
    def robot_rot_deg(self) -> float:
        return float(np.degrees(self.robot_rot_rad))

    @property
    def camera_trans_mm(self) -> float:
        return 1000.0 * self.camera_trans

    @property
    def camera_rot_deg(self) -> float:
        return float(np.degrees(self.camera_rot_rad))

    def format(self) -> str:
        px = "-" if not np.isfinite(self.pixel_px) else f"{self.pixel_px:.3f} px"
        cam_t = "-" if not np.isfinite(self.camera_trans) else f"{self.camera_trans_mm:.3f} mm"
        joints = f" ({self.robot_joint_deg:.4f} deg per joint)" if self.robot_model == "joint" else ""
        return (
            f"noise from the data (1 sigma per axis): robot {self.robot_trans_mm:.3f} mm / "
            f"{self.robot_rot_deg:.4f} deg{joints}, board pose {cam_t} / "
            f"{self.camera_rot_deg:.4f} deg, corners {px}; "
            f"{int(np.sum(self.weights < 0.999))} of {len(self.weights)} samples down-weighted"
        )


def error_bound(cov: ArrayLike, confidence: float) -> float | NDArray[np.float64]:
    """The radius (the unit of ``cov``'s square root) that a zero-mean Gaussian error with covariance ``cov``
    (3, 3) stays within with probability ``confidence`` in (0, 1); a stack (..., 3, 3) gives an array (...) of radii.

    ``|e|^2 = sum_i l_i z_i^2`` over the eigenvalues ``l_i`` of ``cov`` is approximated by a scaled chi-square
    ``g chi2_h`` with the same mean and variance (Box 1954, Theorem 3.1: ``g = sum l^2 / sum l``,
    ``h = (sum l)^2 / sum l^2``), exact for an isotropic error (``h`` = 3) and for one dominant axis (``h`` = 1).
    The RMS norm times ``sqrt(chi2_3(p) / 3)`` (1.62 at 95 %) would be a 95 % bound only for an isotropic error; a
    weak axis, the usual shape of a hand-eye translation, makes it an 89 % one.

    Raises ``ValueError`` for a ``confidence`` outside (0, 1).

    References
    ----------
    G. E. P. Box, "Some theorems on quadratic forms applied in the study of analysis of variance problems, I",
    Ann. Math. Statist. 25(2):290-302, 1954.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    c = np.asarray(cov, dtype=np.float64)
    lam = np.clip(np.linalg.eigvalsh(c.reshape(-1, 3, 3)), 0.0, None)
    s1, s2 = lam.sum(axis=1), (lam**2).sum(axis=1)
    r = np.zeros(len(lam))
    ok = s1 > 0.0
    # one chi2.ppf call for the whole stack: scipy's per-call overhead is most of a single bound's cost
    r[ok] = np.sqrt(s2[ok] / s1[ok] * chi2.ppf(confidence, s1[ok] ** 2 / s2[ok]))
    return float(r[0]) if c.ndim == 2 else r.reshape(c.shape[:-2])


@dataclass(frozen=True)
class Covariance:
    """Covariance of the hand-eye transform ``X`` (``T_flange_cam``; ``T_base_cam`` for eye-to-hand).

    ``cov`` (6, 6): ``(rotation rad, translation in the input length unit)`` of the left perturbation
    ``X_est = exp(e) X_true``, both in ``X``'s parent frame (flange; base for eye-to-hand): ``e_rot`` is the
    rotation vector of ``R_est R_true^T``, ``e_trans = t_est - t_true``.
    """

    cov: NDArray[np.float64]

    @property
    def sigma_rot_deg(self) -> NDArray[np.float64]:
        """(3,) deg, 1 sigma about the parent frame's x, y, z."""
        return np.degrees(np.sqrt(np.diag(self.cov)[:3]))

    @property
    def sigma_trans_mm(self) -> NDArray[np.float64]:
        """(3,) mm along the parent frame's x, y, z (assuming metres)."""
        return 1000.0 * np.sqrt(np.diag(self.cov)[3:])

    @property
    def rot_deg(self) -> float:
        """RMS norm of the rotation error, deg: sqrt of the trace of its covariance."""
        return float(np.degrees(np.sqrt(np.trace(self.cov[:3, :3]))))

    @property
    def trans_mm(self) -> float:
        """RMS norm of the translation error, mm (assuming metres)."""
        return float(1000.0 * np.sqrt(np.trace(self.cov[3:, 3:])))

    def bounds(self, confidence: float) -> tuple[float, float]:
        """(mm, deg): the translation and rotation error norms stay within these, each with probability
        ``confidence`` (:func:`error_bound`; lengths assumed in metres)."""
        return (
            float(1000.0 * error_bound(self.cov[3:, 3:], confidence)),
            float(np.degrees(error_bound(self.cov[:3, :3], confidence))),
        )

    def error_of(self, X_est: NDArray[np.float64], X_true: NDArray[np.float64]) -> NDArray[np.float64]:
        """The error 6-vector ``(rot rad, trans)`` of ``X_est`` against ``X_true`` in this covariance's terms."""
        e_rot = Rotation.from_matrix(X_est[:3, :3] @ X_true[:3, :3].T).as_rotvec()
        return np.concatenate([e_rot, X_est[:3, 3] - X_true[:3, 3]])

    def format(self) -> str:
        s_r, s_t = self.sigma_rot_deg, self.sigma_trans_mm
        return (
            f"1 sigma: translation x {s_t[0]:.3f} y {s_t[1]:.3f} z {s_t[2]:.3f} mm, "
            f"rotation x {s_r[0]:.4f} y {s_r[1]:.4f} z {s_r[2]:.4f} deg"
        )


def exp_T(p: NDArray[np.float64], L: float) -> NDArray[np.float64]:
    """``T(p)`` (4, 4) of a perturbation ``p`` (6,) = (rotation vector rad, translation / L)."""
    return make_T(Rotation.from_rotvec(p[:3]).as_matrix(), p[3:6] * L)


def pose_residuals(
    X: NDArray[np.float64], Y: NDArray[np.float64], A: NDArray[np.float64], B: NDArray[np.float64], L: float
) -> NDArray[np.float64]:
    """(..., 6): predicted minus measured board pose in the camera, ``(translation / L, rotation vector)``,
    predicted ``inv(X) inv(A_i) Y``, rotation of ``R_pred R_meas^T``. The four may be stacks that broadcast
    (``A``, ``B`` (N, 4, 4) and ``X``, ``Y`` (4, 4) for one session)."""
    P = inv_T(X) @ inv_T(A) @ Y
    dt = (P[..., :3, 3] - B[..., :3, 3]) / L
    R = P[..., :3, :3] @ np.swapaxes(B[..., :3, :3], -1, -2)
    dr = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))
    return np.concatenate([dt, dr], axis=-1)


@dataclass(frozen=True)
class Linearised:
    """Per-sample Jacobians of :func:`pose_residuals` (each (N, 6, 6)): in ``X`` and ``Y`` (right perturbations),
    in the robot's pose error ``d_i`` (flange frame) and in the camera's ``e_i`` (left, camera frame); ``Ho`` in the
    camera's error written as a rotation about the board's origin and that origin's shift (both camera axes):
    ``e_left = (w, v + t_i x w / L)``, ``t_i`` the board's position in the camera."""

    r: NDArray[np.float64]  # (N, 6)
    JX: NDArray[np.float64]
    JY: NDArray[np.float64]
    G: NDArray[np.float64]
    H: NDArray[np.float64]
    Ho: NDArray[np.float64] | None = None  # in the board pose's error about its own origin (module docstring)


def linearise(
    X: NDArray[np.float64],
    Y: NDArray[np.float64],
    A: NDArray[np.float64],
    B: NDArray[np.float64],
    L: float,
    *,
    robot_inverted: bool = False,
) -> Linearised:
    """Central-difference Jacobians of :func:`pose_residuals` at ``X``, ``Y`` (each sample's residual depends only
    on its own robot and camera pose, so those Jacobians are per-sample blocks). ``robot_inverted``: ``A`` is
    ``inv(T_base_flange)`` (eye-to-hand), so the robot error enters as ``exp(-d) A``."""
    # every perturbed residual in one stacked evaluation: variant 0 is the point itself, then for each of the
    # four Jacobians its 6 positive and 6 negative steps, (1 + 4 * 12, N, 6) residuals
    steps = np.concatenate([_H * np.eye(6), -_H * np.eye(6)])
    E = np.stack([exp_T(e, L) for e in steps])  # (12, 4, 4): E[k] = exp(+h e_k), E[6 + k] = exp(-h e_k)
    Einv = np.concatenate([E[6:], E[:6]])  # exp(-p) for each step p
    X12, Y12 = np.broadcast_to(X, (12, 4, 4)), np.broadcast_to(Y, (12, 4, 4))
    A12, B12 = np.broadcast_to(A, (12, *A.shape)), np.broadcast_to(B, (12, *B.shape))
    Xs = np.concatenate([X[None], X @ E, X12, X12, X12])[:, None]
    Ys = np.concatenate([Y[None], Y12, Y @ E, Y12, Y12])[:, None]
    Ar = (Einv[:, None] @ A[None]) if robot_inverted else (A[None] @ E[:, None])
    As = np.concatenate([A[None], A12, A12, Ar, A12])
    Bs = np.concatenate([B[None], B12, B12, B12, E[:, None] @ B[None]])
    r = pose_residuals(Xs, Ys, As, Bs, L)  # (49, N, 6)
    steps_r = r[1:].reshape(4, 2, 6, len(A), 6)  # [Jacobian, sign, step, sample, residual]
    d = (steps_r[:, 0] - steps_r[:, 1]) / (2 * _H)
    JX, JY, G, H = (np.moveaxis(d[j], 0, -1) for j in range(4))  # (N, 6, 6): [sample, residual, step]
    M = np.tile(np.eye(6), (len(B), 1, 1))  # d e_left / d (w, v): the lever arm of the board's origin
    t = B[:, :3, 3] / L
    M[:, 3, 1], M[:, 3, 2], M[:, 4, 2] = -t[:, 2], t[:, 1], -t[:, 0]  # M[3:, :3] = [t]x
    M[:, 4, 0], M[:, 5, 0], M[:, 5, 1] = t[:, 2], -t[:, 1], t[:, 0]
    return Linearised(r[0], JX, JY, G, H, H @ M)


def pnp_cofactors(
    B: NDArray[np.float64], objects: list[NDArray[np.float64]], K: NDArray[np.float64], L: float
) -> NDArray[np.float64]:
    """(N, 6, 6) PnP cofactors ``(J_i^T J_i)^-1`` of the left camera-frame perturbation ``e`` of each board pose
    (``P_cam' = P_cam + w x P_cam + v L``), pinhole ``K`` (distortion left out of the Jacobian: it changes it by
    the distortion's few per cent); times ``s_px^2`` they are the board poses' covariances."""
    out = np.empty((len(B), 6, 6))
    fx, fy = K[0, 0], K[1, 1]
    for i, (T, P) in enumerate(zip(B, objects, strict=True)):
        Pc = P @ T[:3, :3].T + T[:3, 3]
        x, y, z = Pc[:, 0], Pc[:, 1], Pc[:, 2]
        dpi = np.zeros((len(P), 2, 3))  # d(u, v) / d P_cam
        dpi[:, 0, 0] = fx / z
        dpi[:, 0, 2] = -fx * x / z**2
        dpi[:, 1, 1] = fy / z
        dpi[:, 1, 2] = -fy * y / z**2
        dP = np.zeros((len(P), 3, 6))
        dP[:, :, :3] = -np.stack(
            [
                np.stack([np.zeros_like(x), -z, y], axis=1),
                np.stack([z, np.zeros_like(x), -x], axis=1),
                np.stack([-y, x, np.zeros_like(x)], axis=1),
            ],
            axis=1,
        )  # d(w x P) / dw = -[P]_x
        dP[:, :, 3:] = np.eye(3) * L
        J = np.einsum("nij,njk->nik", dpi, dP).reshape(-1, 6)
        out[i] = np.linalg.inv(J.T @ J)
    return out


def pixel_sigma(
    B: NDArray[np.float64],
    corners: list[NDArray[np.float64]],
    objects: list[NDArray[np.float64]],
    K: NDArray[np.float64],
) -> float:
    """Corner noise (px, 1 sigma per axis) from each view's own board-pose fit: the robust (median-based) RMS of
    the reprojection residuals of the undistorted ``corners`` through ``B``, corrected for the 6 pose
    parameters per view (``2 M / (2 M - 6)``)."""
    res, m, p = [], 0, 0
    for T, uv, P in zip(B, corners, objects, strict=True):
        Pc = P @ T[:3, :3].T + T[:3, 3]
        proj = np.column_stack([K[0, 0] * Pc[:, 0] / Pc[:, 2] + K[0, 2], K[1, 1] * Pc[:, 1] / Pc[:, 2] + K[1, 2]])
        res.append((proj - uv).ravel())
        m += 2 * len(P)
        p += 6
    r = np.concatenate(res)
    s2 = float(np.median(r**2)) / chi2.ppf(0.5, 1)  # the median of chi2_1 is 0.455: robust to stray corners
    return float(np.sqrt(s2 * m / max(m - p, 1)))


@dataclass(frozen=True)
class NoiseFit:
    """What :func:`estimate_noise` found: the noise, the (12, 12) covariance of the (X, Y) perturbations (widened
    for the variance components' own uncertainty: 1.96 of its sigmas is a 95 % Student interval), the weighted
    least-squares step from the linearisation point, the variance components (p units) and the degrees of freedom
    of each parameter's variance."""

    noise: NoiseEstimate
    cov_p: NDArray[np.float64]  # (12, 12) of (X, Y) perturbations, widened to Student intervals (module docstring)
    dp: NDArray[np.float64]  # (12,) the weighted least-squares step from the point of linearisation
    theta: NDArray[np.float64]  # the variance components (robot rot or joints, robot trans, [board]) in p units
    dof: NDArray[np.float64] | None = None  # (12,) Satterthwaite degrees of freedom of cov_p's diagonal
    pivot: str = ""  # without corners: the board-pose noise model, one of NOISE_MODELS (estimate_noise)
    robot_model: str = "cartesian"  # the robot's error model, one of ROBOT_MODELS (estimate_noise)


def estimate_noise(
    lin: Linearised,
    L: float,
    *,
    camera_cofactors: NDArray[np.float64] | None = None,
    pixel_px: float = float("nan"),
    options: NoiseOptions | None = None,
    fixed: NDArray[np.float64] | None = None,
    pivot: str | None = None,
    joint_jacobians: NDArray[np.float64] | None = None,
    robot_model: str | None = None,
) -> NoiseFit:
    """Variance components of the session (module docstring) by robust REML at the linearisation ``lin``.

    ``camera_cofactors`` (N, 6, 6) and ``pixel_px``: the PnP cofactors and the pixel noise (with corners; the
    camera term is then fixed at ``pixel_px^2 C_i``); None estimates a board-pose noise instead, of model
    ``pivot`` (:data:`NOISE_MODELS`: its rotation about the board's origin or the camera centre, isotropic or per
    camera axis); None (only without ``fixed``) fits each and keeps the best by Schwarz's rule on the restricted
    likelihood (:attr:`NoiseFit.pivot`: a board pose from its corners turns about the board, mostly about its
    in-plane axes; one through a camera matrix a few px off about the camera).
    ``joint_jacobians`` (N, 6, nq): each view's flange error per joint angle (rows: rotation vector rad,
    translation / L, in the flange frame; :func:`joint_jacobians`), when the joints are known; the robot's error
    model ``robot_model`` (:data:`ROBOT_MODELS`) is then chosen by the same rule unless given ("cartesian" without
    the Jacobians).
    ``fixed``: variance components of an earlier estimate (``NoiseFit.theta``, with its ``pivot`` and
    ``robot_model``) to weight with instead of estimating them (the folds of the held-out scoring reuse the
    session's); each sample's robust weight is then set once from its distance under them. Returns the noise, the
    (12, 12) covariance of the ``(X, Y)`` perturbations and the weighted least-squares step.

    Raises ``ValueError`` for an unknown ``pivot`` or ``robot_model``, "joint" without ``joint_jacobians``, or
    ``fixed`` without the models it was estimated with.
    """
    if robot_model is not None and robot_model not in ROBOT_MODELS:
        raise ValueError(f"robot_model must be one of {', '.join(ROBOT_MODELS)}, got {robot_model!r}")
    if robot_model == "joint" and joint_jacobians is None:
        raise ValueError("estimate_noise: robot_model 'joint' needs the joint_jacobians of the views")
    if joint_jacobians is None:
        robots: tuple[str, ...] = ("cartesian",)
    elif robot_model is not None:
        robots = (robot_model,)
    elif fixed is not None:
        raise ValueError("estimate_noise: fixed components need the robot_model they were estimated with")
    else:
        robots = ROBOT_MODELS
    if camera_cofactors is not None:
        boards = [(lin.H, 1, "")]
    elif pivot is not None:
        if pivot not in NOISE_MODELS:
            raise ValueError(f"pivot must be one of {', '.join(NOISE_MODELS)}, got {pivot!r}")
        boards = [(*_board_model(lin, pivot), pivot)]
    elif fixed is not None:
        raise ValueError("estimate_noise: fixed components need the pivot they were estimated with")
    else:
        boards = [(*_board_model(lin, name), name) for name in NOISE_MODELS]
    # Schwarz's rule between the models (the restricted log-likelihood less half the number of components times the
    # log of the number of residuals; Akaike's smaller penalty took the per-axis models on isotropic noise 1 in 4
    # eye-to-hand sessions, at 85.8 vs 87.5 % coverage on 12 poses): a fit with a component at its ceiling is a
    # model that does not hold, so one that holds goes first
    fits = []
    for rm in robots:
        Jq = joint_jacobians if rm == "joint" else None
        for Hb, n_rot, name in boards:
            f, loglik = _estimate(lin, L, Hb, n_rot, camera_cofactors, pixel_px, options, fixed, rm, Jq)
            fits.append((not f.noise.at_bound, loglik - 0.5 * len(f.theta) * np.log(lin.r.size), name, rm, f))
    _, _, name, rm, f = max(fits, key=lambda x: x[:2])
    return replace(f, pivot=name, robot_model=rm)


def joint_jacobians(
    T_base_flange: NDArray[np.float64], J_base: NDArray[np.float64], L: float
) -> NDArray[np.float64]:
    """(N, 6, nq) the flange's right-perturbation error per joint angle in :func:`estimate_noise`'s units (rows:
    rotation vector rad, translation / L, flange frame) from the arm's frame Jacobians ``J_base`` (N, 6, nq), rows
    [linear; angular] at the flange origin with base-frame axes (:meth:`robots.kinematics.ArmModel.jacobian`):
    ``T_base_flange exp(d)`` with ``d = (R^T w, R^T v / L) dq``."""
    Rt = np.swapaxes(T_base_flange[:, :3, :3], 1, 2)
    return np.concatenate([Rt @ J_base[:, 3:], Rt @ J_base[:, :3] / L], axis=1)


def robot_covariances(
    theta: NDArray[np.float64], robot_model: str, n: int, joint_jacobians: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """(n, 6, 6) each view's robot-pose covariance (p units: rotation rad, translation / L, flange frame) of the
    robot components ``theta[:2]`` of model ``robot_model`` (:data:`ROBOT_MODELS`): "cartesian" ``diag(s_r^2 I,
    s_t^2 I)``, "joint" ``s_q^2 J_i J_i^T + diag(0, s_t^2 I)`` with ``joint_jacobians`` ``J_i`` (N, 6, nq)."""
    S = np.zeros((n, 6, 6))
    S[:, 3:, 3:] = theta[1] * np.eye(3)
    if robot_model == "joint":
        if joint_jacobians is None:
            raise ValueError("robot_covariances: robot_model 'joint' needs joint_jacobians")
        S += theta[0] * np.einsum("nik,njk->nij", joint_jacobians, joint_jacobians)
    else:
        S[:, :3, :3] += theta[0] * np.eye(3)
    return S


NOISE_MODELS = ("board", "camera", "board, per axis", "camera, per axis")
"""The board-pose noise models without corners (:func:`estimate_noise` ``pivot``): the rotation's pivot (the
board's origin or the camera centre), isotropic or one component per camera axis (PnP's rotation error is mostly
about the board's in-plane axes)."""


def _board_model(lin: Linearised, name: str) -> tuple[NDArray[np.float64], int]:
    """The board-pose error Jacobian (N, 6, 6) and the number of rotation components (1 or 3) of model ``name``."""
    Hb = lin.Ho if name.startswith("board") and lin.Ho is not None else lin.H
    return Hb, 3 if name.endswith("per axis") else 1


def _estimate(
    lin: Linearised,
    L: float,
    Hb: NDArray[np.float64],
    n_rot: int,
    camera_cofactors: NDArray[np.float64] | None,
    pixel_px: float,
    options: NoiseOptions | None,
    fixed: NDArray[np.float64] | None,
    robot_model: str = "cartesian",
    Jq: NDArray[np.float64] | None = None,
) -> tuple[NoiseFit, float]:
    """:func:`estimate_noise` with the board-pose error's Jacobian ``Hb`` (N, 6, 6) of the model without corners and
    its ``n_rot`` rotation components (1 isotropic, 3 per camera axis), the robot's error model ``robot_model`` and
    with "joint" the views' joint Jacobians ``Jq`` (N, 6, nq); also the REML log-likelihood (up to a constant) at the
    estimate."""
    opt = options or NoiseOptions()
    n = len(lin.r)
    J = np.concatenate([lin.JX, lin.JY], axis=2)  # (N, 6, 12)
    if robot_model == "joint":  # the joints' error through each view's arm Jacobian: G J_q J_q^T G^T
        GJ = lin.G @ Jq
        Qs = [np.einsum("nik,njk->nij", GJ, GJ)]
    else:
        Qs = [np.einsum("nik,njk->nij", lin.G[:, :, :3], lin.G[:, :, :3])]  # robot rotation
    Qs.append(np.einsum("nik,njk->nij", lin.G[:, :, 3:], lin.G[:, :, 3:]))  # robot translation
    if camera_cofactors is None:
        # without corners the board-pose translation noise is isotropic like the robot's, so the two are one
        # component (reported as the robot's); the board-pose rotation is told from the robot's by its lever arm
        if n_rot == 1:
            Qs.append(np.einsum("nik,njk->nij", Hb[:, :, :3], Hb[:, :, :3]))
        else:  # PnP's rotation error is mostly about the board's in-plane axes: one component per camera axis
            Qs += [np.einsum("ni,nj->nij", Hb[:, :, a], Hb[:, :, a]) for a in range(3)]
        # PnP's translation error is mostly along the optical axis: one component per camera axis
        Qs += [np.einsum("ni,nj->nij", Hb[:, :, 3 + a], Hb[:, :, 3 + a]) for a in range(3)]
        Q_fixed = np.zeros((n, 6, 6))
    else:
        Q_fixed = pixel_px**2 * np.einsum("nik,nkl,njl->nij", lin.H, camera_cofactors, lin.H)
    m = len(Qs)
    # start: every component explains the residuals alone, a quarter each
    r2 = float(np.mean(lin.r**2))
    theta = np.full(m, max(r2 / m, opt.floor**2))
    w = np.ones(n)
    c2 = chi2.ppf(opt.huber_quantile, 6) if opt.huber_quantile < 1.0 else np.inf
    iterations = 0
    mm = np.matmul
    Jt = np.swapaxes(J, 1, 2)
    weighted = False
    if fixed is not None:
        theta = np.asarray(fixed, dtype=np.float64)
        if np.isfinite(c2):  # the robust weights once, from the distances under the known components
            S = np.tensordot(theta, Qs, axes=1) + Q_fixed
            Wb = np.linalg.inv(S)
            WJ = mm(Wb, J)
            Ninv = np.linalg.inv(np.sum(mm(Jt, WJ), axis=0))
            Wl = mm(Wb, -lin.r[:, :, None])[:, :, 0]
            v = Wl - mm(WJ, Ninv @ np.sum(mm(Jt, Wl[:, :, None]), axis=0))[:, :, 0]
            w = _capped_weights(S, Wb, v, w, c2)
    for iterations in range(1, 0 if fixed is not None else opt.max_iter + 1):  # noqa: B007 (the count is reported)
        Qw = [Q / w[:, None, None] for Q in Qs]  # a down-weighted sample's covariance is inflated by 1 / w
        Qf = Q_fixed / w[:, None, None]
        S = np.tensordot(theta, Qw, axes=1) + Qf
        Wb = np.linalg.inv(S)  # (N, 6, 6) block weights
        WJ = mm(Wb, J)  # (N, 6, 12)
        Ninv = np.linalg.inv(np.sum(mm(Jt, WJ), axis=0))
        Wl = mm(Wb, -lin.r[:, :, None])[:, :, 0]
        v = Wl - mm(WJ, Ninv @ np.sum(mm(Jt, Wl[:, :, None]), axis=0))[:, :, 0]  # P l, per sample
        T, _ = _trace_system(Wb, WJ, Ninv, np.stack([*Qw, Qf]))
        Smat = T[:m, :m]
        q = np.array([np.einsum("ni,nij,nj->", v, Q, v) for Q in Qw])
        if camera_cofactors is not None:
            q = q - T[:m, m]
        # Non-negative, and falling at most 10x per iteration: a component the data cannot see decays to its
        # floor over the iterations; dropped there at once it makes the weights singular and the iteration
        # then cycles between two wrong answers (seen at 1 mm robot noise, 0.01 deg of robot rotation).
        # Bounded above by the ceiling (module docstring of NoiseOptions), and below also by 1e-12 of the largest
        # component: the block weights stay invertible (that relative floor bites only past a 0.1 L or 0.1 rad sigma).
        lo = np.maximum(np.maximum(0.1 * theta, opt.floor**2), 1e-12 * min(float(np.max(theta)), opt.ceiling**2))
        new = np.minimum(np.maximum(nnls(Smat, q)[0], lo), opt.ceiling**2)
        converged = bool(np.all(np.abs(new - theta) <= opt.tol * np.maximum(theta, opt.floor**2)))
        theta = new
        if (converged or iterations == opt.max_iter // 2) and not weighted and np.isfinite(c2):
            # Robust in two stages: plain REML first, then each sample's weight from its Mahalanobis
            # distance under that estimate, held fixed while REML runs again (re-weighting on every iteration
            # can spiral: every sample down-weighted, the components shrinking with them).
            w = _capped_weights(S, Wb, v, w, c2)
            weighted = True
            if np.all(w == 1.0):
                break
        elif converged:
            break
    S = (np.tensordot(theta, Qs, axes=1) + Q_fixed) / w[:, None, None]
    Wb = np.linalg.inv(S)
    WJ = np.einsum("nij,njk->nik", Wb, J)
    Nm = np.einsum("nji,njk->ik", J, WJ)
    Ninv = np.linalg.inv(Nm)
    dp = Ninv @ np.einsum("nji,nj->i", WJ, -lin.r)
    v = np.einsum("nij,nj->ni", Wb, -lin.r) - np.einsum("nij,j->ni", WJ, dp)  # P l
    loglik = -0.5 * float(
        np.sum(np.linalg.slogdet(S)[1]) + np.linalg.slogdet(Nm)[1] + np.einsum("ni,ni->", -lin.r, v)
    )
    Qa = np.stack([*Qs, Q_fixed]) / w[None, :, None, None]
    dof, factor = _student_widening(theta, *_trace_system(Wb, WJ, Ninv, Qa), Ninv, opt.ceiling**2)
    cov_p = factor[:, None] * Ninv * factor[None, :]
    s = np.sqrt(theta)
    if camera_cofactors is None:
        rot, tr = theta[2 : 2 + n_rot], theta[2 + n_rot : 5 + n_rot]
        cam_r, cam_t = float(np.sqrt(np.mean(rot))), float(np.sqrt(np.mean(tr)) * L)
    else:
        d = np.diagonal(camera_cofactors, axis1=1, axis2=2)
        cam_r = float(pixel_px * np.median(np.sqrt(d[:, :3].mean(axis=1))))
        cam_t = float(pixel_px * L * np.median(np.sqrt(d[:, 3:].mean(axis=1))))
    # without corners the robot's translation noise and the board poses' look alike (both isotropic once summed
    # over the camera axes): which of the two REML gives it to is arbitrary, so robot_trans carries both (its doc)
    robot_t2 = theta[1] + (float(np.mean(theta[2 + n_rot : 5 + n_rot])) if camera_cofactors is None else 0.0)
    robot_r2, joint_rad, free_t = theta[0], float("nan"), float("nan")
    if robot_model == "joint":  # the flange's per-axis RMS over the views that the joint noise gives
        jj = np.einsum("nik,nik->ni", Jq, Jq)  # (N, 6) the diagonal of J_q J_q^T
        robot_r2, joint_rad, free_t = theta[0] * float(np.mean(jj[:, :3])), float(s[0]), float(s[1] * L)
        robot_t2 += theta[0] * float(np.mean(jj[:, 3:]))
    ceil2 = opt.ceiling**2
    names = _components(robot_model, n_rot, camera_cofactors is not None)
    noise = NoiseEstimate(
        robot_trans=float(np.sqrt(robot_t2) * L),
        robot_rot_rad=float(np.sqrt(robot_r2)),
        pixel_px=float(pixel_px),
        camera_trans=cam_t,
        camera_rot_rad=cam_r,
        weights=w,
        redundancy=6 * n - 12,
        iterations=iterations,
        at_bound=tuple(dict.fromkeys(c for c, t in zip(names, theta, strict=True) if t >= ceil2)),
        robot_model=robot_model,
        robot_joint_rad=joint_rad,
        robot_free_trans=free_t,
    )
    return NoiseFit(noise, cov_p, dp, theta, dof, robot_model=robot_model), loglik



def _capped_weights(
    S: NDArray[np.float64], Wb: NDArray[np.float64], v: NDArray[np.float64], w: NDArray[np.float64], c2: float
) -> NDArray[np.float64]:
    """(N,) robust sample weights from the REML residuals ``v = P l`` (N, 6) under the block covariances ``S`` (N, 6,
    6) (already divided by the weights ``w``) and their inverses ``Wb``: each sample's Mahalanobis distance, scaled
    by their median to a chi2_6 median, weighted ``c2 / d2`` beyond ``c2``."""
    rhat = np.matmul(S, v[:, :, None])[:, :, 0]
    d2 = np.einsum("ni,nij,nj->n", rhat, Wb, rhat) * w
    # distances relative to their median (a chi2_6 median, 5.35, when the model holds): one blunder
    # mis-scales the plain estimate, and unscaled distances would then flag every sample or none
    d2 = d2 * chi2.ppf(0.5, 6) / max(float(np.median(d2)), 1e-300)
    # weight c2 / d2 beyond c2: a sample's weighted distance is capped at c2, so a blunder adds no more to
    # the noise than a sample at the threshold (a Huber weight, sqrt(c2 / d2), would let it add sqrt(d2 c2))
    return np.where(d2 > c2, c2 / np.maximum(d2, 1e-300), 1.0)


def _trace_system(
    Wb: NDArray[np.float64], WJ: NDArray[np.float64], Ninv: NDArray[np.float64], Qa: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """REML's ``T_ab = tr(P Q_a P Q_b)`` (k, k) for block weights ``Wb`` (N, 6, 6), ``WJ = W J`` (N, 6, 12), ``Ninv``
    = ``(J^T W J)^-1`` (12, 12) and cofactors ``Qa`` (k, N, 6, 6); and ``N^-1 M_a`` (k, 12, 12), ``M_a = J^T W Q_a
    W J``, whose product with ``N^-1`` is component a's share of the parameters' covariance."""
    mm = np.matmul
    # tr(P Q_a P Q_b) with P = W - W J N^-1 J^T W and block-diagonal W, Q: every term is a sum over samples
    # with K = W J (W symmetric): J^T W Q_a W J = K^T Q_a K, and tr(N^-1 J^T W Q_a W Q_b W J) =
    # sum_n tr(K_n N^-1 K_n^T Q_a W_n Q_b)
    k = len(Qa)
    WQ = mm(Wb[None], Qa)  # W Q_a
    WQt = np.swapaxes(WQ, -1, -2).reshape(k, -1)
    KN = mm(mm(WJ, Ninv), np.swapaxes(WJ, 1, 2))  # (N, 6, 6) K N^-1 K^T
    NM = Ninv @ np.sum(mm(mm(np.swapaxes(WJ, 1, 2)[None], Qa), WJ[None]), axis=1)  # N^-1 M_a (k, 12, 12)
    # sum_n tr(U_n V_n) of two stacks is a dot product of U with V transposed: each term a (k, k) matmul
    T = (
        WQ.reshape(k, -1) @ WQt.T  # tr(W Q_a W Q_b)
        - 2.0 * mm(KN[None], Qa).reshape(k, -1) @ WQt.T
        + NM.reshape(k, -1) @ np.swapaxes(NM, -1, -2).reshape(k, -1).T
    )
    return T, NM


def _student_widening(
    theta: NDArray[np.float64], T: NDArray[np.float64], NM: NDArray[np.float64], Ninv: NDArray[np.float64],
    ceiling2: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-parameter Satterthwaite degrees of freedom (12,) of the variances in ``Ninv`` and the factors (12,)
    ``t_{0.975, nu} / z_{0.975}`` that make 1.96 of their sigmas a Student interval (module docstring).

    ``theta`` (m,) the estimated components, ``T`` and ``NM`` of :func:`_trace_system` (the last of its k rows the
    fixed, known part). Components at the ceiling or below 1e-6 of the largest (at the floor: nothing estimated)
    carry no uncertainty of their own; a singular system counts what it cannot determine as unknown (``pinv``)."""
    m = len(theta)
    share = np.diagonal(NM[:m] @ Ninv, axis1=1, axis2=2)  # (m, 12): D_k's diagonal, d var_j / d theta_k
    act = np.flatnonzero((theta > 1e-6 * np.max(theta)) & (theta < ceiling2))
    if len(act) == 0:
        return np.full(Ninv.shape[0], np.inf), np.ones(Ninv.shape[0])
    cov_theta = 2.0 * np.linalg.pinv(T[np.ix_(act, act)])
    d = share[act]  # (a, 12) d var_j / d theta_k
    var_of_var = np.einsum("aj,ab,bj->j", d, cov_theta, d)
    var = np.diag(Ninv)
    dof = 2.0 * var**2 / np.maximum(var_of_var, 1e-300)
    factor = student_t.ppf(0.975, np.maximum(dof, 1.0)) / norm.ppf(0.975)
    return dof, factor


def covariance_of_X(X: NDArray[np.float64], cov_pX: NDArray[np.float64], L: float) -> Covariance:
    """The (6, 6) covariance of the right perturbation ``X exp(p)`` (units of ``p``: rotation rad, translation / the
    data scale ``L``) as :class:`Covariance` in ``X``'s parent frame: rotation ``R_X p_rot``, translation
    ``L R_X p_trans``."""
    return Covariance(covariances_of_X(X, cov_pX, L))


def covariances_of_X(X: NDArray[np.float64], cov_pX: NDArray[np.float64], L: float) -> NDArray[np.float64]:
    """:func:`covariance_of_X` of a stack ``cov_pX`` (..., 6, 6) as bare arrays (..., 6, 6), metres and radians
    (:class:`Covariance`'s terms): for scoring many candidate covariances at once."""
    R = X[:3, :3]
    G = np.zeros((6, 6))
    G[:3, :3] = R
    G[3:, 3:] = L * R
    return G @ cov_pX @ G.T


def sample_information(
    lin: Linearised,
    theta: NDArray[np.float64],
    camera_cofactors: NDArray[np.float64],
    pixel_px: float,
    robot_cov: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """(N, 12, 12) Fisher information ``J_i^T Cov(r_i)^-1 J_i`` of each sample about the (X, Y) perturbations,
    for the corner model (robot components ``theta`` = (rotation, translation / L) variances, board poses
    ``pixel_px^2 C_i``); ``robot_cov`` (N, 6, 6): each view's robot covariance instead (p units, flange frame;
    :func:`robot_covariances`), ``theta`` then unused."""
    G, H = lin.G, lin.H
    if robot_cov is None:
        robot_cov = robot_covariances(theta, "cartesian", len(G))
    S = np.einsum("nik,nkl,njl->nij", G, robot_cov, G) + pixel_px**2 * np.einsum(
        "nik,nkl,njl->nij", H, camera_cofactors, H
    )
    J = np.concatenate([lin.JX, lin.JY], axis=2)
    return np.einsum("nki,nkl,nlj->nij", J, np.linalg.inv(S), J)
