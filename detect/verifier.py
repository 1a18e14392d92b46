"""A small learned verifier of detection candidates: logistic regression on what the pipeline already measures
(ours; the paper ranks regions by their shape alone).

Each refined candidate of :func:`detect.pipeline.detect` carries its silhouette checks
(:func:`detect.silhouette.silhouette_quality`), its body evidence (:func:`detect.evidence.body_evidence`), its
ROI_shape score and the pass that found it. :func:`candidate_features` turns them into the fixed vector
:data:`FEATURES` (scale-free: widths and lengths as shares of the image width, contrasts as logarithms), and
:class:`Verifier` maps it to the probability that the candidate lies on a pipe,

    p = 1 / (1 + exp(-(w . (x - mean) / scale + b)))

The weights are fitted by ``scripts/train_verifier.py`` (L2-regularised logistic regression, Newton's method,
the signs of :data:`SIGNS` kept; :func:`fit_logistic`) and stored in ``detect/verifier_weights.json`` with what
they were trained on (:func:`load_verifier`; the file's ``trained_on`` says which data, its ``cv`` the
cross-validation it won).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robots.io import atomic_write_text

__all__ = [
    "FEATURES",
    "SIGNS",
    "WEIGHTS_PATH",
    "Verifier",
    "candidate_features",
    "fit_logistic",
    "load_verifier",
    "save_verifier",
]

FEATURES = (
    "support",  # min line support, 0..1
    "rms_px",  # max line fit residual, px
    "log_contrast",  # log(1 + min edge contrast)
    "contrast_cv",  # max edge-contrast spread
    "angle_deg",  # between the two lines
    "width",  # body width / image width
    "length",  # span length / image width
    "strength",  # BodyEvidence.strength, 0..1
    "log_step",  # log(1 + weaker colour step), CIELAB units
    "body_support",  # share of supporting runs
    "one_sided",  # weaker / stronger step
    "texture_ratio",  # texture / step (capped at 3)
    "across_ratio",  # shading across / step (capped at 3)
    "log_score",  # log(1 + ROI_shape score)
    "pass_1",  # found by the second ROI_shape pass (CLOSE_UP_SHAPE)
    "pass_2",  # found by the third (CHROMA_SHAPE)
    "skipped_side",  # from the contour sides a pass skipped
)
"""Names of the entries of :func:`candidate_features`, in order."""

WEIGHTS_PATH = Path(__file__).with_name("verifier_weights.json")
"""The package's verifier weights (``scripts/train_verifier.py`` writes them)."""


def candidate_features(
    quality: dict[str, float], score: float, length_px: float, image_width_px: int, pass_index: int, skipped: bool
) -> NDArray[np.float64]:
    """The (len(FEATURES),) float64 vector of one refined candidate.

    Parameters
    ----------
    quality : dict
        Its silhouette checks and body evidence values (``Detection.quality`` keys: "support", "rms_px",
        "contrast", "contrast_cv", "angle_deg", "width_px", "strength", "body_step", "body_support",
        "one_sided", "texture", "across").
    score : float
        Its ROI_shape rectangle score.
    length_px, image_width_px : float, int
        Full-resolution px: the candidate's span along its axis, the image width.
    pass_index : int
        0, 1 or 2: the ROI_shape pass (more than 2 counts as 2).
    skipped : bool
        Measured on the contour sides its pass skipped.
    """
    q = quality
    W = float(image_width_px)
    step = max(q["body_step"], 1e-3)
    return np.array([
        q["support"],
        min(q["rms_px"], 10.0),
        math.log1p(max(q["contrast"], 0.0)),
        min(q["contrast_cv"], 3.0),
        min(q["angle_deg"], 45.0),
        q["width_px"] / W,
        length_px / W,
        q["strength"],
        math.log1p(q["body_step"]),
        q["body_support"],
        q["one_sided"],
        min(q["texture"] / step, 3.0),
        min(q["across"] / step, 3.0),
        math.log1p(max(score, 0.0)),
        float(pass_index == 1),
        float(pass_index >= 2),
        float(skipped),
    ], dtype=np.float64)  # fmt: skip


@dataclass(frozen=True, eq=False)
class Verifier:
    """A fitted logistic verifier (module doc for the model); compared by identity (its arrays have no single
    truth value), and :func:`load_verifier` returns one object per file.

    Attributes
    ----------
    mean, scale : (F,) float64
        Standardisation of the features (:data:`FEATURES` order).
    weights : (F,) float64
        On the standardised features.
    bias : float
    threshold : float
        p below which a candidate the hand-made rule accepts is refused (the package's: 0.15, tuned on the
        training script's cross-validation).
    trained_on : str
        What the weights were fitted on.
    features : tuple of str
        The feature names the weights belong to (must equal :data:`FEATURES`).
    """

    mean: NDArray[np.float64] = field(repr=False)
    scale: NDArray[np.float64] = field(repr=False)
    weights: NDArray[np.float64] = field(repr=False)
    bias: float = 0.0
    threshold: float = 0.5
    trained_on: str = ""
    features: tuple[str, ...] = FEATURES

    def __post_init__(self) -> None:
        n = len(FEATURES)
        for name in ("mean", "scale", "weights"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"Verifier.{name} must be ({n},) finite floats, got shape {v.shape}")
            object.__setattr__(self, name, v)
        if np.any(self.scale <= 0):
            raise ValueError("Verifier.scale must be > 0 (standard deviations of the training features)")
        if tuple(self.features) != FEATURES:
            raise ValueError("Verifier.features differ from FEATURES: retrain it (scripts/train_verifier.py)")
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(f"threshold must be a probability in (0, 1), got {self.threshold}")

    def logit(self, X: ArrayLike) -> NDArray[np.float64]:
        """(N,) logits of an (N, F) or (F,) feature array."""
        Z = (np.atleast_2d(np.asarray(X, dtype=np.float64)) - self.mean) / self.scale
        return Z @ self.weights + self.bias

    def probability(self, X: ArrayLike) -> NDArray[np.float64]:
        """(N,) p of an (N, F) or (F,) feature array (the candidate lies on a pipe)."""
        return 1.0 / (1.0 + np.exp(-np.clip(self.logit(X), -50.0, 50.0)))


SIGNS = {"support": 1, "rms_px": -1, "log_contrast": 1, "contrast_cv": -1, "angle_deg": -1, "length": 1,
         "strength": 1, "log_step": 1, "body_support": 1, "one_sided": 1, "texture_ratio": -1}  # fmt: skip
"""The sign each feature's weight may take when the fit keeps signs (+1: never lowers p as it grows, -1: never
raises it). Fitted freely on turbid-water pipes and clear-air furniture alone, the model learns that a strong
edge means no pipe and refuses clean pipes; the package's training data therefore hold clean pipes in air and
clear water too (``scripts/train_verifier.py``). With these signs kept the fit lost the cross-validation
(``--keep-signs``), so the package's weights are the free fit."""


def fit_logistic(
    X: ArrayLike,
    y: ArrayLike,
    *,
    l2: float = 1.0,
    sample_weight: ArrayLike | None = None,
    signs: ArrayLike | None = None,
    iterations: int = 50,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]:
    """L2-regularised logistic regression by Newton's method on standardised features, optionally with the sign
    of some weights fixed.

    Minimises ``sum_i s_i [log(1 + exp(z_i)) - y_i z_i] + l2 / 2 |w|^2`` with ``z_i = w . x~_i + b`` and
    ``x~ = (x - mean) / scale`` (the bias is not penalised). With ``signs``, an active set: the weight that most
    breaks its sign is set to 0 and the rest refitted, until none does.

    Parameters
    ----------
    X : (N, F) float
    y : (N,) 0/1
    l2 : float
        Penalty on the standardised weights (>= 0).
    sample_weight : (N,) float > 0 or None
    signs : (F,) of -1, 0, +1 or None
        +1: the weight must be >= 0, -1: <= 0, 0: free.
    iterations : int
        Newton steps at most (it stops when the step is below 1e-8).

    Returns
    -------
    mean, scale, weights : (F,) float64
    bias : float

    Raises
    ------
    ValueError
        Shapes that do not match, non-finite values, or ``y`` not holding both classes.
    """
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if X.ndim != 2 or y.shape != (X.shape[0],):
        raise ValueError(f"X must be (N, F) and y (N,), got {X.shape} and {y.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("X has non-finite features")
    if not (np.any(y == 1) and np.any(y == 0)) or not np.all((y == 0) | (y == 1)):
        raise ValueError("y must be 0/1 and hold both classes")
    s = np.ones(len(y)) if sample_weight is None else np.asarray(sample_weight, dtype=np.float64)
    mean = X.mean(axis=0)
    scale = X.std(axis=0)
    scale[scale < 1e-9] = 1.0  # a constant feature: its weight is penalised to 0
    F = X.shape[1]
    sg = np.zeros(F) if signs is None else np.asarray(signs, dtype=np.float64)
    if sg.shape != (F,):
        raise ValueError(f"signs must be ({F},), got {sg.shape}")
    Z = np.hstack([(X - mean) / scale, np.ones((len(y), 1))])
    free = np.ones(F + 1, bool)
    while True:
        theta = np.zeros(F + 1)
        theta[free] = _newton(Z[:, free], y, s, l2, iterations)
        bad = sg * theta[:F] < 0
        if not bad.any():
            return mean, scale, theta[:F], float(theta[F])
        free[int(np.argmax(np.where(bad, np.abs(theta[:F]), -1.0)))] = False


def _newton(Z: NDArray, y: NDArray, s: NDArray, l2: float, iterations: int) -> NDArray[np.float64]:
    """The weights (the last one the unpenalised bias) of the logistic fit of :func:`fit_logistic`."""
    reg = np.full(Z.shape[1], l2)
    reg[-1] = 0.0
    theta = np.zeros(Z.shape[1])
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-np.clip(Z @ theta, -50, 50)))
        grad = Z.T @ (s * (p - y)) + reg * theta
        H = (Z * (s * p * (1 - p))[:, None]).T @ Z + np.diag(reg + 1e-9)
        step = np.linalg.solve(H, grad)
        theta -= step
        if np.max(np.abs(step)) < 1e-8:
            break
    return theta


def save_verifier(path: str | os.PathLike[str], verifier: Verifier, extra: dict | None = None) -> str:
    """Write ``verifier`` (and ``extra`` entries, e.g. the cross-validation table) to ``path`` as JSON
    (atomic); returns the text."""
    doc = {
        "model": "logistic regression on standardised features (detect/verifier.py)",
        "features": list(FEATURES),
        "mean": verifier.mean.tolist(),
        "scale": verifier.scale.tolist(),
        "weights": verifier.weights.tolist(),
        "bias": verifier.bias,
        "threshold": verifier.threshold,
        "trained_on": verifier.trained_on,
        **(extra or {}),
    }
    text = json.dumps(doc, indent=1) + "\n"
    atomic_write_text(path, text)
    return text


@lru_cache(maxsize=4)
def _load(path: str) -> Verifier:
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    return Verifier(
        mean=np.array(doc["mean"]),
        scale=np.array(doc["scale"]),
        weights=np.array(doc["weights"]),
        bias=float(doc["bias"]),
        threshold=float(doc["threshold"]),
        trained_on=str(doc.get("trained_on", "")),
        features=tuple(doc["features"]),
    )


def load_verifier(path: str | os.PathLike[str] | None = None) -> Verifier:
    """The verifier stored at ``path`` (default :data:`WEIGHTS_PATH`, the package's), cached per path.

    Raises
    ------
    FileNotFoundError
        No such file.
    ValueError
        A file whose features differ from :data:`FEATURES` (retrain) or whose arrays are malformed.
    """
    return _load(str(Path(path) if path is not None else WEIGHTS_PATH))
