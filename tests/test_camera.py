"""The camera module: scaled orthographic projection and similarity alignment."""

import numpy as np
from hypothesis import given, settings, strategies as st

from anthropose_addon.estimator.camera import ScaledOrthographic, kabsch, similarity_align
from anthropose_addon.estimator.kinematics import rotation_matrix


def _rot(rng):
    axis = rng.normal(size=(1, 3))
    return rotation_matrix(axis / np.linalg.norm(axis), np.array([rng.uniform(-np.pi, np.pi)]))[0]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_project_unproject_round_trip_and_convention(seed):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(7, 3))
    cam = ScaledOrthographic(rng.uniform(1, 900), rng.uniform(-500, 500, 2))
    uv = cam.project(P)
    # u = tx + s x, v = ty - s y (image v grows downward while camera y grows upward)
    np.testing.assert_allclose(uv[:, 0], cam.translation[0] + cam.scale * P[:, 0])
    np.testing.assert_allclose(uv[:, 1], cam.translation[1] - cam.scale * P[:, 1])
    np.testing.assert_allclose(cam.unproject(uv, P[:, 2]), P, atol=1e-9)
    fit = ScaledOrthographic.fit(P, uv)
    np.testing.assert_allclose(fit.scale, cam.scale, rtol=1e-9)
    np.testing.assert_allclose(fit.translation, cam.translation, atol=1e-7)


def test_batched_camera_projects_each_lane_with_its_own_scale():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(4, 5, 3))
    s, t = rng.uniform(1, 10, 4), rng.normal(size=(4, 2))
    uv = ScaledOrthographic(s, t).project(P)
    for b in range(4):
        np.testing.assert_allclose(uv[b], ScaledOrthographic(s[b], t[b]).project(P[b]))
    eps = 1e-6
    num = (ScaledOrthographic(s * np.exp(eps), t).project(P) - uv) / eps
    np.testing.assert_allclose(ScaledOrthographic(s, t).scale_jacobian(P), num, rtol=1e-4, atol=1e-4)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_the_pinhole_camera_is_a_true_pinhole_and_its_jacobians_are_exact(seed):
    """With a focal length: the pixels are those of a pinhole at distance f / s from the origin, its axis
    through the principal point; round trip at known depth; every Jacobian against finite differences."""
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(6, 3)) * 0.3
    s, f = rng.uniform(100, 900), rng.uniform(1.5, 6.0)
    f *= s                                                  # 1.5 to 6 units away
    t, c = rng.uniform(0, 800, 2), rng.uniform(0, 800, 2)
    cam = ScaledOrthographic(s, t, f, c)
    uv = cam.project(P)
    Z0 = f / s
    X0 = (t - c) / s * np.array([1.0, -1.0])               # the origin's offset from the axis
    pin = c + f * (P[:, :2] + X0) / (Z0 - P[:, 2:]) * np.array([1.0, -1.0])
    np.testing.assert_allclose(uv, pin, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(cam.unproject(uv, P[:, 2]), P, atol=1e-9)
    eps = 1e-6
    fd = lambda c2: (c2.project(P) - uv) / eps
    np.testing.assert_allclose(cam.scale_jacobian(P), fd(ScaledOrthographic(s * np.exp(eps), t, f, c)), rtol=1e-4,
                               atol=1e-4)
    np.testing.assert_allclose(cam.translation_jacobian(P), fd(ScaledOrthographic(s, t + [eps, 0], f, c))[:, 0],
                               rtol=1e-4, atol=1e-5)
    Jp = np.stack([(cam.project(P + eps * np.eye(3)[k]) - uv) / eps for k in range(3)], axis=-1)
    np.testing.assert_allclose(cam.point_jacobian(P), Jp, rtol=1e-4, atol=1e-3)
    # far away it is the scaled orthographic camera
    far = ScaledOrthographic(s, t, 1e9 * s, c).project(P)
    np.testing.assert_allclose(far, ScaledOrthographic(s, t).project(P), atol=1e-5)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_kabsch_and_similarity_recover_a_known_transform(seed):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(9, 3))
    R = _rot(rng)
    scale, t = rng.uniform(0.2, 5), rng.normal(size=3)
    Y = scale * X @ R.T + t
    T = similarity_align(X, Y)
    np.testing.assert_allclose(T.rotation, R, atol=1e-8)
    np.testing.assert_allclose(T.scale, scale, rtol=1e-8)
    np.testing.assert_allclose(T(X), Y, atol=1e-8)
    R2, res = kabsch(X, X @ R.T + t)
    np.testing.assert_allclose(R2, R, atol=1e-8)
    assert res < 1e-16 * 9 + 1e-12


def test_kabsch_never_returns_a_reflection():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(8, 3))
    mirrored = X * np.array([1.0, 1.0, -1.0])
    R, res = kabsch(X, mirrored)
    assert np.linalg.det(R) > 0 and res > 1e-3
