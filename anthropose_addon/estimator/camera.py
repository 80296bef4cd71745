"""The scaled orthographic camera of §3.3, and the similarity alignment of two point sets.

One definition, used by the solver, the add-on's camera and the evaluation harness.

Convention
    Camera-frame points (x right, y up, z toward the camera, stature units)
    project onto pixels (u right, v down, origin top-left) as

    .. math::  u = t_x + s\\,x, \\qquad v = t_y - s\\,y

    (Proposition 3.1 of the paper: a segment parallel to the image plane has
    image length ``s L``).  Depth ``z`` is invisible to the camera.

    Beyond the paper, when the photo's focal length ``f`` (pixels) is known, the
    same class is the pinhole camera this one approximates, its optical axis
    through the principal point ``c`` (the photo's centre): a site ``z`` nearer
    than the body's origin is magnified by ``m = 1 / (1 - s z / f)`` about ``c``,

    .. math::  u = c_x + (t_x - c_x + s\\,x)\\,m, \\qquad v = c_y + (t_y - c_y - s\\,y)\\,m

    (``s = f / Z_0`` for an origin ``Z_0`` from the camera along its axis; ``f = inf``
    is the scaled orthographic camera; ``c = t`` puts the axis through the origin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ScaledOrthographic", "kabsch", "similarity_align", "SimilarityTransform"]


@dataclass(frozen=True)
class ScaledOrthographic:
    """Scaled orthographic projection ``u = tx + s x, v = ty - s y``.

    Parameters
    ----------
    scale : float or ndarray, shape (B,)
        Pixels per model unit ``s`` (one per camera of a batch).
    translation : array_like, shape (2,) or (B, 2)
        Pixel ``(tx, ty)`` of the camera-frame origin.
    focal_px : float, optional
        The photo's focal length in pixels, when known: the pinhole camera (perspective magnification
        ``m = 1 / (1 - s z / f)``).  Default ``inf``: scaled orthographic.
    principal : array_like, shape (2,), optional
        The pinhole camera's principal point, pixels (the photo's centre); None: ``translation`` (the axis
        through the camera-frame origin).  Unused orthographically.
    """

    scale: np.ndarray
    translation: np.ndarray
    focal_px: float = math.inf
    principal: np.ndarray = None

    def __post_init__(self):
        object.__setattr__(self, "scale", np.asarray(self.scale, float))
        object.__setattr__(self, "translation", np.asarray(self.translation, float))
        if self.principal is not None:
            object.__setattr__(self, "principal", np.asarray(self.principal, float))

    @classmethod
    def from_dict(cls, camera: dict) -> "ScaledOrthographic":
        """The camera of an ``anthropose.estimate/1`` hypothesis (its ``"camera"``: scale, translation, and
        ``focal_px`` and ``principal`` when the observation gave a focal length)."""
        return cls(float(camera["scale"]), camera["translation"], float(camera.get("focal_px") or math.inf),
                   camera.get("principal"))

    def _offset(self, ndim):
        """``t - c`` shaped like :meth:`_st`'s translation (zero without a principal point)."""
        _, t = self._st(ndim)
        return np.zeros_like(t) if self.principal is None else t - self.principal

    @property
    def perspective(self) -> bool:
        return math.isfinite(self.focal_px)

    def magnification(self, P):
        """``m = 1 / (1 - s z / f)`` per point (..., n) of ``P`` (..., n, 3); 1 for the orthographic camera."""
        P = np.asarray(P, float)
        if not self.perspective:
            return np.ones(P.shape[:-1])
        s, _ = self._st(P.ndim)
        return 1.0 / (1.0 - s * P[..., 2] / self.focal_px)

    def _image_plane(self, P):
        """:meth:`_st`'s ``s`` and ``t`` for ``P`` (..., n, 3), and ``q = s (x, -y)``, its orthographic image offset."""
        s, t = self._st(P.ndim)
        return s, t, s[..., None] * (P[..., :2] * np.array([1.0, -1.0]))

    def _st(self, ndim):
        """Scale and translation shaped to broadcast against points of ``ndim`` dimensions (..., n, k)."""
        s = self.scale.reshape(self.scale.shape + (1,) * (ndim - 1 - self.scale.ndim))
        t = self.translation.reshape(self.translation.shape[:-1] + (1,) * (ndim - self.translation.ndim) + (2,))
        return s, t

    def project(self, P):
        """Pixels of camera-frame points.

        Parameters
        ----------
        P : ndarray, shape (..., n, 3) or (..., n, 2)
            Points; a batch camera (scale of shape (B,)) takes ``P`` of shape (B, n, 3).

        Returns
        -------
        uv : ndarray, shape (..., n, 2)
        """
        P = np.asarray(P, float)
        _, t, q = self._image_plane(P)
        if not self.perspective:
            return t + q
        d = self._offset(P.ndim)                     # t - c
        return t - d + (d + q) * self.magnification(P)[..., None]

    def unproject(self, uv, z=None):
        """Camera-frame points that project onto ``uv``: (x, y), or (x, y, z) when depths ``z`` are given.

        Parameters
        ----------
        uv : ndarray, shape (..., n, 2)
        z : ndarray, shape (..., n), optional

        Returns
        -------
        P : ndarray, shape (..., n, 2) or (..., n, 3)
        """
        uv = np.asarray(uv, float)
        s, t = self._st(uv.ndim)
        zz = np.zeros(uv.shape[:-1]) if z is None else np.broadcast_to(np.asarray(z, float), uv.shape[:-1])
        if self.perspective:   # (u - c) / m = t - c + s x  (with z = 0 when no depth is given)
            d = self._offset(uv.ndim)
            uv = (uv - t + d) * (1.0 - s * zz / self.focal_px)[..., None] + t - d
        xy = (uv - t) / s[..., None] * np.array([1.0, -1.0])
        if z is None:
            return xy
        return np.concatenate([xy, zz[..., None]], axis=-1)

    def scale_jacobian(self, P):
        """d uv / d log s at ``P`` (..., n, 3): ``s m (x, -y) + (t - c + s (x, -y)) m^2 s z / f``
        (``s (x, -y)`` orthographic)."""
        P = np.asarray(P, float)
        s, _, q = self._image_plane(P)
        if not self.perspective:
            return q
        m = self.magnification(P)[..., None]
        a = (s * P[..., 2] / self.focal_px)[..., None]
        return q * m + (self._offset(P.ndim) + q) * m * m * a

    def translation_jacobian(self, P):
        """d u / d tx (= d v / d ty) at ``P`` (..., n, 3): ``m`` about a fixed principal point, else 1."""
        if self.principal is None:
            return np.ones(np.shape(P)[:-1])
        return self.magnification(P)

    def point_jacobian(self, P):
        """d uv / d P at ``P`` (..., n, 3), shape (..., n, 2, 3): ``s m`` on x, ``-s m`` on y, and the depth
        column ``(t - c + s (x, -y)) m^2 s / f`` (0 orthographic)."""
        P = np.asarray(P, float)
        s, _ = self._st(P.ndim)
        m = self.magnification(P)
        J = np.zeros(P.shape[:-1] + (2, 3))
        J[..., 0, 0] = s * m
        J[..., 1, 1] = -s * m
        if self.perspective:
            q = self._image_plane(P)[2]
            J[..., :, 2] = (self._offset(P.ndim) + q) * (m * m * s / self.focal_px)[..., None]
        return J

    @classmethod
    def fit(cls, P, uv, weights=None):
        """Least-squares scale and translation mapping points ``P`` (n, 3) onto pixels ``uv`` (n, 2).

        The model is linear in ``(s, tx, ty)``: centred, ``s = sum(p . q) / sum(p . p)`` with
        ``q = (u - ū, -(v - v̄))``; ``s`` is floored at a tiny positive value for degenerate input.
        """
        P = np.asarray(P, float)[:, :2] * np.array([1.0, -1.0])
        uv = np.asarray(uv, float)
        w = np.ones(len(P)) if weights is None else np.asarray(weights, float)
        w = w / w.sum()
        pm, qm = w @ P, w @ uv
        p0, q0 = P - pm, uv - qm
        den = float(w @ (p0 * p0).sum(axis=1))
        s = max(float(w @ (p0 * q0).sum(axis=1)) / den, 1e-12) if den > 0 else 1.0
        return cls(s, qm - s * pm)


def kabsch(A, B, weights=None, centre=True):
    """Rotation ``R`` minimising ``sum_i w_i |R a_i - b_i|^2`` over the centred rows of ``A`` and ``B``.

    Parameters
    ----------
    A, B : ndarray, shape (n, 3)
        Corresponding points (rows); both are centred on their (weighted) means first.
    weights : ndarray, shape (n,), optional
    centre : bool
        False: the rows are directions (or already centred) and are used as they are; two
        directions then fix a rotation, which two centred points cannot.

    Returns
    -------
    R : ndarray, shape (3, 3)
        A proper rotation (det +1; Kabsch 1976 with the reflection fix).
    residual : float
        ``sum_i w_i |R a_i - b_i|^2`` at the optimum.
    """
    A, B = np.asarray(A, float), np.asarray(B, float)
    w = np.ones(len(A)) if weights is None else np.asarray(weights, float)
    a = A - (w @ A) / w.sum() if centre else A
    b = B - (w @ B) / w.sum() if centre else B
    U, _, Vt = np.linalg.svd((b * w[:, None]).T @ a)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    return R, float(w @ np.sum((a @ R.T - b) ** 2, axis=1))


@dataclass(frozen=True)
class SimilarityTransform:
    """``y = scale * R x + t`` (Umeyama 1991)."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def __call__(self, X):
        return self.scale * np.asarray(X, float) @ self.rotation.T + self.translation


def similarity_align(X, Y, with_scale=True) -> SimilarityTransform:
    """Best similarity transform (no reflection) taking the rows of ``X`` onto those of ``Y`` (n, 3).

    Umeyama 1991: ``R`` by :func:`kabsch`, ``scale = tr(S D) / |X - x̄|^2``.  Used to compare a
    reconstruction with the truth, where the absolute scale and orientation are unknowable.
    """
    X, Y = np.asarray(X, float), np.asarray(Y, float)
    mx, my = X.mean(0), Y.mean(0)
    X0, Y0 = X - mx, Y - my
    R, _ = kabsch(X0, Y0)
    nx = float((X0 ** 2).sum())
    scale = float(np.sum((X0 @ R.T) * Y0) / nx) if (with_scale and nx > 0) else 1.0
    return SimilarityTransform(scale, R, my - scale * mx @ R.T)
