"""Horn's closed-form absolute orientation (scanflow.horn): exact recovery, weights, the batched form."""

import numpy as np
import pytest

from scanflow import se3
from scanflow.horn import horn, horn_batch, quaternion_matrix


def _random_pose(rng, angle=None):
    angle = rng.uniform(0, np.pi) if angle is None else angle
    return se3.from_axis_angle(rng.normal(size=3), angle, rng.normal(size=3) * 5)


@pytest.mark.parametrize("angle", [None, None, None, 1e-9, np.pi, np.pi - 1e-7])
def test_recovers_known_transform_noise_free(angle):
    rng = np.random.default_rng(7)
    T = _random_pose(rng, angle)
    P = rng.uniform(-10, 10, size=(50, 3))
    Q = se3.transform_points(T, P)
    E = horn(P, Q)
    assert np.abs(E - T).max() < 1e-9
    assert se3.is_rigid(E, tol=1e-12)
    # three points (a triangle) already fix the pose
    assert np.abs(horn(P[:3], Q[:3]) - T).max() < 1e-9


def test_weights_select_the_points_that_count():
    rng = np.random.default_rng(8)
    T = _random_pose(rng)
    P = rng.uniform(-5, 5, size=(30, 3))
    Q = se3.transform_points(T, P)
    Q[:5] += rng.normal(size=(5, 3))  # five gross outliers...
    w = np.ones(30)
    w[:5] = 0.0  # ...weighted out
    assert np.abs(horn(P, Q, w) - T).max() < 1e-9
    assert np.abs(horn(P, Q) - T).max() > 1e-2  # unweighted, they pull the pose away
    # integer weights equal repeating the points
    w2 = rng.integers(1, 4, size=30)
    np.testing.assert_allclose(horn(P, Q, w2), horn(np.repeat(P, w2, 0), np.repeat(Q, w2, 0)), atol=1e-12)


def test_least_squares_with_noise_beats_perturbed_poses():
    rng = np.random.default_rng(9)
    T = _random_pose(rng)
    P = rng.uniform(-5, 5, size=(200, 3))
    Q = se3.transform_points(T, P) + rng.normal(scale=0.01, size=(200, 3))
    E = horn(P, Q)

    def cost(X):
        return np.sum((se3.transform_points(X, P) - Q) ** 2)

    for k in range(20):
        D = se3.from_axis_angle(rng.normal(size=3), 1e-4, rng.normal(size=3) * 1e-4)
        assert cost(E) <= cost(D @ E)
    t_err, r_err = se3.pose_error(E, T)
    assert t_err < 0.005 and np.degrees(r_err) < 0.05


def test_batched_equals_single():
    rng = np.random.default_rng(10)
    B, n = 64, 7
    P = rng.uniform(-5, 5, size=(B, n, 3))
    T = np.stack([_random_pose(rng) for _ in range(B)])
    Q = np.einsum("bij,bnj->bni", T[:, :3, :3], P) + T[:, None, :3, 3] + rng.normal(scale=0.05, size=(B, n, 3))
    w = rng.uniform(0.1, 2, size=(B, n))
    batched = horn_batch(P, Q)
    batched_w = horn_batch(P, Q, w)
    for b in range(B):
        np.testing.assert_allclose(batched[b], horn(P[b], Q[b]), atol=1e-12)
        np.testing.assert_allclose(batched_w[b], horn(P[b], Q[b], w[b]), atol=1e-12)
    # one weight vector shared by all sets
    np.testing.assert_allclose(horn_batch(P, Q, w[0])[3], horn(P[3], Q[3], w[0]), atol=1e-12)


def test_quaternion_matrix_is_a_rotation():
    q = np.random.default_rng(11).normal(size=(100, 4))
    R = quaternion_matrix(q)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_bad_input_is_refused():
    P = np.zeros((2, 3))
    with pytest.raises(ValueError, match="at least 3"):
        horn(P, P)
    with pytest.raises(ValueError, match="same shape"):
        horn(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="sum to zero"):
        horn(np.eye(3), np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="non-negative"):
        horn(np.eye(3), np.eye(3), [1, -1, 1])
