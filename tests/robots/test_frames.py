"""robots.frames: round trips and composition against scipy's Rotation, shape and validity errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from robots.frames import (
    T_from_pose_rotvec,
    T_from_translation_quat_xyzw,
    T_from_translation_rotvec,
    as_T,
    as_Ts,
    average_T,
    compose,
    inv_T,
    look_at,
    make_T,
    pose_error,
    pose_from_T_rotvec,
    rotation_angle,
    transform_points,
    translation_quat_xyzw,
)

# Rounding of a handful of float64 products: 1e-12 leaves 4 orders of margin over eps * |t|.
ATOL = 1e-12

seeds = st.integers(min_value=0, max_value=2**32 - 1)


def random_T(rng: np.random.Generator) -> np.ndarray:
    return make_T(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-2.0, 2.0, 3))


@settings(deadline=None, max_examples=50)
@given(seeds)
def test_quaternion_round_trip_and_scipy_order(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T = random_T(rng)
    t, q = translation_quat_xyzw(T)
    assert q[3] >= 0  # canonical sign
    # Same rotation as scipy's x y z w quaternion (up to the sign of q).
    q_scipy = Rotation.from_matrix(T[:3, :3]).as_quat()
    assert np.allclose(q, q_scipy, atol=ATOL) or np.allclose(q, -q_scipy, atol=ATOL)
    np.testing.assert_allclose(T_from_translation_quat_xyzw(t, q), T, atol=ATOL)


@settings(deadline=None, max_examples=50)
@given(seeds)
def test_rotvec_round_trip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T = random_T(rng)
    pose = pose_from_T_rotvec(T)
    np.testing.assert_allclose(pose[3:], Rotation.from_matrix(T[:3, :3]).as_rotvec(), atol=ATOL)
    np.testing.assert_allclose(T_from_pose_rotvec(pose), T, atol=1e-10)  # rotvec -> matrix near pi loses ~digits
    np.testing.assert_allclose(T_from_translation_rotvec(pose[:3], pose[3:]), T, atol=1e-10)


@settings(deadline=None, max_examples=50)
@given(seeds)
def test_compose_inverse_and_points_against_scipy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T_a_b, T_b_c = random_T(rng), random_T(rng)
    T_a_c = compose(T_a_b, T_b_c)
    P_c = rng.normal(size=(7, 3))
    # Independent: apply scipy rotations and translations step by step, c -> b -> a.
    R_ab, R_bc = Rotation.from_matrix(T_a_b[:3, :3]), Rotation.from_matrix(T_b_c[:3, :3])
    P_a = R_ab.apply(R_bc.apply(P_c) + T_b_c[:3, 3]) + T_a_b[:3, 3]
    np.testing.assert_allclose(transform_points(T_a_c, P_c), P_a, atol=1e-11)
    np.testing.assert_allclose(compose(T_a_c, inv_T(T_a_c)), np.eye(4), atol=ATOL)
    np.testing.assert_allclose(inv_T(T_a_c), np.linalg.inv(T_a_c), atol=1e-11)
    # Stack inverse equals per-element inverse.
    stack = np.stack([T_a_b, T_b_c])
    np.testing.assert_allclose(inv_T(stack), [inv_T(T_a_b), inv_T(T_b_c)], atol=ATOL)
    # Single point (3,) keeps its shape.
    assert transform_points(T_a_c, P_c[0]).shape == (3,)


def test_pose_error_and_rotation_angle() -> None:
    T = make_T(Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix(), [1.0, 2.0, 3.0])
    T2 = make_T(Rotation.from_rotvec([0.0, 0.0, 0.3 + 0.01]).as_matrix(), [1.0, 2.0, 3.002])
    dp, dr = pose_error(T2, T)
    assert dp == pytest.approx(0.002, abs=1e-12)
    assert dr == pytest.approx(0.01, abs=1e-12)
    assert rotation_angle(Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()) == pytest.approx(np.pi, abs=1e-9)
    assert rotation_angle(np.eye(3)) == 0.0


def test_average_T_recovers_the_mean() -> None:
    rng = np.random.default_rng(5)
    T0 = random_T(rng)
    # Symmetric perturbations +-d average back to T0 exactly (chordal mean of a symmetric set).
    d = [make_T(Rotation.from_rotvec(v).as_matrix(), v * 0.1) for v in rng.normal(0, 0.05, (4, 3))]
    Ts = [T0 @ D for D in d] + [T0 @ inv_T(D) for D in d]
    dp, dr = pose_error(average_T(np.stack(Ts)), T0)
    assert dr < 1e-3 and dp < 1e-3  # second order in the 0.05 rad perturbations (~0.05^2 / 2)


@pytest.mark.parametrize("shape", [(3, 3), (4,), (4, 4, 1), (16,)])
def test_shape_errors_name_the_expected_shape(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=r"expected \(4, 4\)"):
        as_T(np.zeros(shape), "T_base_cam")
    with pytest.raises(ValueError, match=r"expected \(4, 4\)"):
        transform_points(np.zeros(shape), np.zeros(3))


def test_invalid_transforms_are_refused_with_reasons() -> None:
    bad_row = np.eye(4)
    bad_row[3, 0] = 1.0
    with pytest.raises(ValueError, match=r"last row"):
        as_T(bad_row)
    with pytest.raises(ValueError, match="proper rotation"):
        as_T(np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    with pytest.raises(ValueError, match="proper rotation"):
        as_T(np.diag([2.0, 1.0, 1.0, 1.0]))  # a scale, e.g. mm vs m mixed up
    with pytest.raises(ValueError, match="NaN"):
        as_T(np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
        as_Ts(np.eye(4))
    with pytest.raises(ValueError, match="x y z w"):
        T_from_translation_quat_xyzw([0, 0, 0], [0, 0, 0, 2.0])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        transform_points(np.eye(4), np.zeros((5, 2)))
    with pytest.raises(ValueError, match=r"\(6,\)"):
        T_from_pose_rotvec(np.zeros(7))
    with pytest.raises(ValueError, match="at least one"):
        compose()


def test_helpers_refuse_nan_and_non_rigid_naming_the_argument() -> None:
    """Issue 17: inv_T, transform_points, make_T and look_at passed NaN and non-rigid matrices through."""
    scaled = np.diag([2.0, 1.0, 1.0, 1.0])
    nan = np.eye(4)
    nan[0, 3] = np.nan
    for T in (scaled, nan, np.diag([1.0, 1.0, -1.0, 1.0])):
        with pytest.raises(ValueError, match="T"):
            inv_T(T)
        with pytest.raises(ValueError, match="T_a_b"):
            transform_points(T, np.zeros((2, 3)))
        with pytest.raises(ValueError, match="T"):
            inv_T(np.stack([np.eye(4), T]))
    with pytest.raises(ValueError, match="R"):
        make_T(np.diag([2.0, 1.0, 1.0]), np.zeros(3))
    with pytest.raises(ValueError, match="t must be"):
        make_T(np.eye(3), [0.0, np.inf, 0.0])
    with pytest.raises(ValueError, match="eye"):
        look_at([np.nan, 0, 0], [0, 0, 1])
    with pytest.raises(ValueError, match="roll"):
        look_at([1, 0, 0], [0, 0, 0], roll=np.nan)
    with pytest.raises(ValueError, match="R_b"):
        rotation_angle(np.eye(3), np.ones((3, 3)))
    P = transform_points(np.eye(4), np.array([[np.nan, 0, 0], [1, 2, 3]]))  # unmatched stereo pixels stay NaN
    assert np.isnan(P[0]).all() and np.array_equal(P[1], [1, 2, 3])


def test_look_at_points_the_optical_axis_and_keeps_image_up():
    from robots.frames import look_at

    T = look_at([1.0, 0.0, 1.0], [0.0, 0.0, 0.0], roll=0.0)
    z = T[:3, 2]
    np.testing.assert_allclose(z, np.array([-1.0, 0.0, -1.0]) / np.sqrt(2), atol=1e-12)
    assert T[:3, 1] @ np.array([0.0, 0.0, 1.0]) < 0  # image y (down) points away from world up
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    rolled = look_at([1.0, 0.0, 1.0], [0.0, 0.0, 0.0], roll=np.pi / 2)
    np.testing.assert_allclose(rolled[:3, 2], z, atol=1e-12)  # roll turns about the optical axis only
    np.testing.assert_allclose(rolled[:3, 0], T[:3, 1], atol=1e-12)
    with pytest.raises(ValueError, match="parallel"):
        look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="coincide"):
        look_at([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
