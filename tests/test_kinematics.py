"""The vectorised forward kinematics against the plain tree walk, and its Jacobians against finite differences."""

import numpy as np
import pytest

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.kinematics import KINEMATICS as KIN, axis_rotations, rotation_matrix


def _batch(seed, B=5):
    rng = np.random.default_rng(seed)
    L = rng.uniform(0.03, 0.3, (B, len(sk.SEGMENTS)))
    th = rng.uniform(-1.2, 1.2, (B, len(sk.DOFS)))
    ax = rng.normal(size=(B, 3))
    R0 = rotation_matrix(ax / np.linalg.norm(ax, axis=1, keepdims=True), rng.uniform(-3, 3, B))
    return L, th, R0


def test_axis_rotations_equal_rodrigues_about_the_coordinate_axes():
    ang = np.linspace(-3, 3, 7)
    for a in range(3):
        e = np.zeros((7, 3))
        e[:, a] = 1.0
        np.testing.assert_allclose(axis_rotations(np.full(7, a), ang[None])[0], rotation_matrix(e, ang), atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1])
def test_batched_forward_kinematics_equals_the_tree_walk(seed):
    L, th, R0 = _batch(seed)
    P, R, axes, pivots = KIN.evaluate_batch(L, th, R0)
    for b in range(len(L)):
        Pb, Rb, ab, cb = KIN.evaluate(L[b], th[b], R0[b], jacobian=True)
        np.testing.assert_allclose(P[b], Pb, atol=1e-12)
        np.testing.assert_allclose(R[b], Rb, atol=1e-12)
        np.testing.assert_allclose(axes[b], ab, atol=1e-12)
        np.testing.assert_allclose(pivots[b], cb, atol=1e-12)


def test_site_jacobians_match_finite_differences():
    L, th, R0 = _batch(2, B=2)
    P, R, axes, pivots = KIN.evaluate_batch(L, th, R0)
    Ja = KIN.angle_jacobian(P, axes, pivots)                   # (B, 41, 25, 3)
    Jl = KIN.log_length_jacobian(L, R)                         # (B, 13, 25, 3)
    eps = 1e-7
    for k in range(len(sk.DOFS)):
        th2 = th.copy()
        th2[:, k] += eps
        num = (KIN.evaluate_batch(L, th2, R0, jacobian=False)[0] - P) / eps
        np.testing.assert_allclose(Ja[:, k], num, atol=1e-5)
    for t in range(len(sk.LENGTH_TYPES)):
        L2 = L * np.exp(eps * KIN.type_matrix[t])[None]
        num = (KIN.evaluate_batch(L2, th, R0, jacobian=False)[0] - P) / eps
        np.testing.assert_allclose(Jl[:, t], num, atol=1e-5)
    sub_t, sub_s = np.array([1, 4, 9]), np.array([0, 7, 19, 24])
    np.testing.assert_allclose(KIN.log_length_jacobian(L, R, sub_t, sub_s), Jl[:, sub_t][:, :, sub_s])
