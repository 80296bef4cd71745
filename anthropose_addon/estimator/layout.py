"""The parameter vector of one hypothesis (§4.3's unknowns), and where each part of it lives.

``x = [log s, tx, ty, r1, r2, r3, θ (41), u (13)]``: the camera's scale and the pixel of the waist
(§3.3), three rotations about the axes of a reference rotation ``R_ref`` (so ``R0 = R_ref Rx(r1)
Ry(r2) Rz(r3)`` stays far from gimbal lock), the joint angles of :data:`skeleton.DOFS` and one
log-length offset per :data:`skeleton.LENGTH_TYPES` entry (``L = L_init * exp(u)``): left and right
share a length, so the symmetry constraints of §4.3 hold exactly (ε = 0).

Every part of the estimator reads the vector through :data:`LAYOUT`; nothing indexes it by number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import skeleton as sk

__all__ = ["ParameterLayout", "LAYOUT"]


@dataclass(frozen=True)
class ParameterLayout:
    """Named slots of the parameter vector.

    Parameters
    ----------
    n_dof : int
        Joint angles (41).
    n_types : int
        Length types (13).
    """

    n_dof: int
    n_types: int

    log_scale = 0
    tx = 1
    ty = 2
    translation = slice(1, 3)
    root = slice(3, 6)
    #: The slots past the camera (root rotation, angles, log-lengths): the kinematics' parameters.
    pose_start = 3

    @property
    def theta(self) -> slice:
        return slice(6, 6 + self.n_dof)

    @property
    def lengths(self) -> slice:
        """The log-length offsets ``u``."""
        return slice(6 + self.n_dof, 6 + self.n_dof + self.n_types)

    @property
    def size(self) -> int:
        return 6 + self.n_dof + self.n_types

    def mask(self, *parts) -> np.ndarray:
        """Boolean mask (size,) that is True on the named parts (attribute names: ``"theta"``, ``"root"``, ...)."""
        m = np.zeros(self.size, dtype=bool)
        for p in parts:
            m[getattr(self, p)] = True
        return m

    @property
    def rotations(self) -> np.ndarray:
        """Mask (size,) of the rotation parameters (root and joint angles): the LM limits their step."""
        return self.mask("root", "theta")

    def vector(self, scale, translation, theta=None, lengths=None) -> np.ndarray:
        """One parameter vector (size,): ``log scale``, the translation, the angles (default 0), the log-length
        offsets (default 0) and a zero root rotation (the reference rotation carries it)."""
        x = np.zeros(self.size)
        x[self.log_scale] = math.log(scale)
        x[self.tx], x[self.ty] = translation
        if theta is not None:
            x[self.theta] = theta
        if lengths is not None:
            x[self.lengths] = lengths
        return x

    def scale(self, X) -> np.ndarray:
        """Pixels per model unit ``s = exp(log s)``, shape (B,) for ``X`` (B, size)."""
        return np.exp(X[..., self.log_scale])


LAYOUT = ParameterLayout(len(sk.DOFS), len(sk.LENGTH_TYPES))

#: The first segment of every length type (the one whose length a type's value is read from).
FIRST_OF_TYPE = np.array([sk.segment_index(segs[0]) for _, segs in sk.LENGTH_TYPES])
