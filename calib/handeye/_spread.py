"""When a calibration is too scattered to use: the spread limits and the error that refuses the result.

A result that places a camera in the robot's base frame (eye-to-hand ``T_base_cam``, the stereo-to-base
registration ``T_base_stereo``) is only as good as the agreement of its samples. The spread judged here is the
RMS over the samples KEPT (outliers already dropped) of each sample's translation (mm) and rotation (deg)
error: its deviation from the mean (registration) or its residual (eye-to-hand, ``AX = ZB``). The RMS, not a
percentile, because it is the figure each result already reports, and because a high percentile of a handful of
samples (4-6 registration views) is just their maximum.

The second refusal judges what the result predicts of itself instead: the largest per-axis 1 sigma of its
covariance (:class:`SigmaLimits`, :class:`UncertainCalibrationError`, :func:`check_sigma`), for the same results
(the registration's route 1, eye-to-hand, AX = ZB).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from calib.handeye._noise import Covariance

_POSES = "take more or other poses (the whole board in view, from several directions)"


@dataclass(frozen=True)
class SpreadLimits:
    """The largest spread of a usable result (RMS over the kept samples; see the module docstring).

    ``refuse=False`` returns a result beyond the limits anyway (for diagnosis) instead of raising
    :class:`UnusableCalibrationError`; it decides only whether to refuse, the solution is the same. The limits
    assume the poses are in metres (the reports' mm and deg are computed that way).
    """

    max_mm: float = 5.0  # mm, RMS translation spread; issue default (issue 14, item 7)
    max_deg: float = 0.5  # deg, RMS rotation spread; issue default (issue 14, item 7)
    refuse: bool = True


class UnusableCalibrationError(ValueError):
    """A calibration result whose spread exceeds its :class:`SpreadLimits`.

    Attributes: ``what`` (which calibration), ``spread_mm`` and ``spread_deg`` (RMS over the ``n_samples`` kept
    samples), ``limits``, and the refused ``result`` itself (for diagnosis; do not use it to move the arm).
    """

    def __init__(
        self,
        what: str,
        spread_mm: float,
        spread_deg: float,
        n_samples: int,
        limits: SpreadLimits,
        result: Any,
        check: str = "",
    ) -> None:
        self.what = what
        self.spread_mm = spread_mm
        self.spread_deg = spread_deg
        self.n_samples = n_samples
        self.limits = limits
        self.result = result
        super().__init__(
            f"{what} refused: its {n_samples} samples disagree by {spread_mm:.2f} mm / {spread_deg:.3f} deg RMS "
            f"(limit {limits.max_mm:g} mm / {limits.max_deg:g} deg); {_POSES}"
            + (f", and check {check}" if check else "")
        )


def check_spread(
    what: str,
    spread_mm: float,
    spread_deg: float,
    n_samples: int,
    limits: SpreadLimits,
    result: Any,
    check: str = "",
) -> None:
    """Raise :class:`UnusableCalibrationError` when ``spread_mm`` or ``spread_deg`` exceeds ``limits`` (and
    ``limits.refuse``); a NaN spread counts as exceeding. ``check``: what else the operator should check
    (appended to the advice to take more or other poses)."""
    if not limits.refuse:
        return
    if not (spread_mm <= limits.max_mm and spread_deg <= limits.max_deg):
        raise UnusableCalibrationError(what, spread_mm, spread_deg, n_samples, limits, result, check)


@dataclass(frozen=True)
class SigmaLimits:
    """The largest predicted error of a usable camera-in-base result (registration ``T_base_stereo``, eye-to-hand
    ``T_base_cam``): the largest per-axis 1 sigma of its covariance (:class:`calib.handeye.Covariance`, base
    frame), translation mm (poses in metres) and rotation deg.

    Defaults ours: the spread limits (:class:`calib.handeye.SpreadLimits`, 5 mm / 0.5 deg RMS) carried through the
    mean of the paper route's default 6 samples (5 / sqrt(6) = 2.0 mm, 0.5 / sqrt(6) = 0.2 deg): a result whose
    samples just pass the spread test also passes this one, and one that a few samples or a poor hand-eye result
    leave less certain does not. ``refuse=False`` returns it anyway (for diagnosis).
    """

    max_mm: float = 2.0  # mm, largest per-axis 1 sigma; ours (see above)
    max_deg: float = 0.2  # deg, largest per-axis 1 sigma; ours (see above)
    refuse: bool = True


class UncertainCalibrationError(ValueError):
    """A camera-in-base result whose predicted 1 sigma exceeds its :class:`SigmaLimits`.

    Attributes: ``what`` (which calibration), ``sigma_mm`` and ``sigma_deg`` (the largest per-axis 1 sigma),
    ``limits``, and the refused ``result`` itself (for diagnosis; do not use it to move the arm).
    """

    def __init__(
        self, what: str, sigma_mm: float, sigma_deg: float, limits: SigmaLimits, result: Any, check: str = ""
    ) -> None:
        self.what = what
        self.sigma_mm = sigma_mm
        self.sigma_deg = sigma_deg
        self.limits = limits
        self.result = result
        super().__init__(
            f"{what} refused: its predicted 1 sigma is {sigma_mm:.2f} mm / {sigma_deg:.3f} deg on its worst axis "
            f"(limit {limits.max_mm:g} mm / {limits.max_deg:g} deg; --max-sigma-mm, --max-sigma-deg set it); take "
            "more or other poses" + (f", and check {check}" if check else "")
        )


def check_sigma(what: str, covariance: Covariance | None, limits: SigmaLimits, result: Any, check: str = "") -> None:
    """Raise :class:`UncertainCalibrationError` when the largest per-axis 1 sigma of ``covariance`` (translation
    mm, rotation deg) exceeds ``limits`` (and ``limits.refuse``); a NaN sigma counts as exceeding. ``covariance``
    None (fewer than 2 samples: nothing to predict it from) is not judged. ``check``: what else the operator should
    check."""
    if not limits.refuse or covariance is None:
        return
    s_mm = float(np.max(covariance.sigma_trans_mm))
    s_deg = float(np.max(covariance.sigma_rot_deg))
    if not (s_mm <= limits.max_mm and s_deg <= limits.max_deg):
        raise UncertainCalibrationError(what, s_mm, s_deg, limits, result, check)
