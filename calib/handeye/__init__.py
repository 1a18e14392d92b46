"""Hand-eye calibration: ``AX = XB`` closed forms, a robust refinement, and a motion-quality report.

Frames and names (README, "Conventions"; ``T_a_b`` maps points in b to a):

* eye-in-hand: ``T_base_flange`` (N, 4, 4) from the robot, ``T_cam_board`` (N, 4, 4) from the camera (board
  pose, e.g. ``solvePnP``); unknowns ``T_flange_cam`` (the hand-eye transform) and ``T_base_board``
  (the fixed board). Each sample satisfies ``T_base_flange[i] @ T_flange_cam @ T_cam_board[i] = T_base_board``.
* eye-to-hand (fixed camera, board in the gripper): unknowns ``T_base_cam`` and ``T_flange_board``, with
  ``inv(T_base_flange[i]) @ T_base_cam @ T_cam_board[i] = T_flange_board``.

OpenCV's names translate once: ``R/t_gripper2base`` = our ``T_base_flange``, ``R/t_target2cam`` = ``T_cam_board``,
``R/t_cam2gripper`` = ``T_flange_cam``.

Both set-ups are the same problem ``A_i X B_i = Y``. From two samples i, j the motion pair
``A_ij = inv(A_j) A_i`` (flange i -> flange j) and ``B_ij = B_j inv(B_i)`` (camera i -> camera j) satisfy
``A_ij X = X B_ij`` (Tsai & Lenz 1989, Eq. (6), (7)); every closed form here uses all pairs i < j, as OpenCV does.

Lengths: any unit, as long as robot and camera use the same one; every solver here gives the same
answer (scaled) in m or mm, because translations are divided by a data scale (the median camera-board
distance) before the closed forms and the refinement. Reports are in mm and degrees assuming metres.

Modules (private, re-exported here): ``_closed_form`` (our Tsai-Lenz and the unit-normalised closed forms),
``_opencv`` (OpenCV's Park, Horaud, Andreff, Daniilidis), ``_motion`` (motion pairs, the motion-quality report
and its checks), ``_refine`` (robust refinement over board poses, bundle adjustment over corners),
``_noise`` (the session's robot, board-pose and pixel noise by robust variance-component estimation, and the
covariance of the hand-eye transform), ``_loo`` (held-out scoring of the methods, the "auto" choice),
``_consensus`` (the closed forms' consensus, which overrules a refinement that departs from it unproven),
``_model_check`` (whether the refinement's model holds on the data: a flag with a one-line reason),
``_predict`` (a view's information, the covariance a view not yet taken would leave), ``_result`` (results, per-sample
residuals), ``_spread`` (when a result is too scattered or too uncertain to use:
:class:`SpreadLimits`, :class:`UnusableCalibrationError`, :class:`SigmaLimits`, :class:`UncertainCalibrationError`,
shared with :mod:`calib.registration`),
``_calibrate`` (the entry points).

References
----------
R. Y. Tsai, R. K. Lenz, "A new technique for fully autonomous and efficient 3D robotics hand/eye
calibration", IEEE Trans. Robotics and Automation 5(3):345-358, 1989.
F. Park, B. Martin, "Robot sensor calibration: solving AX = XB on the Euclidean group", IEEE TRA 10(5), 1994.
K. Strobl, G. Hirzinger, "Optimal hand-eye calibration", IROS 2006 (why a metric-free closed form is only an
initialisation: the refinement here minimises the measurement errors themselves, board poses or corner pixels,
with the robot's reported poses corrected under a repeatability prior).
Oleari et al., MARIS (the paper this project follows), Table IV: repeatability of the hand-eye calibration.
"""

from calib.handeye._calibrate import (
    METHODS,
    calibrate_eye_to_hand,
    calibrate_hand_eye,
    compare_methods,
    session_refinement,
    session_uncertainty,
)
from calib.handeye._closed_form import CLOSED_FORM_METHODS, tsai_lenz
from calib.handeye._loo import LooOptions, LooReport, LooScore
from calib.handeye._model_check import ModelCheck, ModelCheckOptions
from calib.handeye._motion import MotionCheckOptions, MotionQuality, check_motions, motion_pairs, motion_quality
from calib.handeye._noise import (
    Covariance,
    NoiseEstimate,
    NoiseOptions,
    covariance_of_X,
    covariances_of_X,
    error_bound,
)
from calib.handeye._predict import joint_view_covariances, predict_covariance, view_information
from calib.handeye._refine import RefineOptions
from calib.handeye._result import EyeToHandResult, HandEyeResult
from calib.handeye._spread import (
    SigmaLimits,
    SpreadLimits,
    UncertainCalibrationError,
    UnusableCalibrationError,
    check_sigma,
    check_spread,
)

__all__ = [
    "CLOSED_FORM_METHODS",
    "METHODS",
    "Covariance",
    "EyeToHandResult",
    "HandEyeResult",
    "LooOptions",
    "LooReport",
    "LooScore",
    "ModelCheck",
    "ModelCheckOptions",
    "MotionCheckOptions",
    "MotionQuality",
    "NoiseEstimate",
    "NoiseOptions",
    "RefineOptions",
    "SigmaLimits",
    "SpreadLimits",
    "UncertainCalibrationError",
    "UnusableCalibrationError",
    "calibrate_eye_to_hand",
    "calibrate_hand_eye",
    "check_sigma",
    "check_spread",
    "check_motions",
    "compare_methods",
    "covariance_of_X",
    "covariances_of_X",
    "error_bound",
    "joint_view_covariances",
    "motion_pairs",
    "motion_quality",
    "predict_covariance",
    "session_refinement",
    "session_uncertainty",
    "tsai_lenz",
    "view_information",
]
