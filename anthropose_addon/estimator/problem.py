"""What Steps 3 and 4 know about one observation (:class:`Problem`), and the model posed by a parameter vector.

The problem is Step 1's clicks plus Step 2's initial lengths, bounds and ratio bands (built by
``api._build_problem``); :func:`pose` evaluates the stick model (§3.2) for a batch of parameter vectors
laid out as :data:`.layout.LAYOUT`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field

import numpy as np

from . import skeleton as sk
from .camera import ScaledOrthographic
from .kinematics import KINEMATICS as KIN, axis_rotations
from .layout import FIRST_OF_TYPE, LAYOUT

__all__ = ["Problem", "pose", "root_rotation"]

_SITE = {s: i for i, s in enumerate(sk.SITES)}


@dataclass
class Problem:
    """Everything the minimisation needs about one observation.

    Parameters
    ----------
    sites : sequence of str
        Clicked sites.
    uv : ndarray, shape (n, 2)
        Their pixel positions.
    lengths0 : ndarray, shape (22,)
        Initial segment lengths (stature units).
    log_bounds : ndarray, shape (13, 2)
        Absolute bounds on the log length of each length type.
    limits : ndarray, shape (41, 2)
        Joint-angle bounds, radians.
    ratios : list of (num_segments, den_segments, lo, hi)
        Covering-set ratio bands on log(num / den).
    forced : dict[str, int]
        Segment id -> +1 (distal toward the camera) / -1 (away).
    parallel : tuple of str
        Segments marked parallel to the image plane.
    """

    sites: tuple[str, ...]
    uv: np.ndarray
    lengths0: np.ndarray
    log_bounds: np.ndarray
    limits: np.ndarray
    ratios: list = field(default_factory=list)
    forced: dict = field(default_factory=dict)
    parallel: tuple = ()
    ratio_weight: float = 100.0
    gauge_weight: float = 100.0
    depth_weight: float = 1.0
    forced_weight: float = 30.0
    limit_weight: float = 200.0
    #: Population prior on proportions: mean (13,) and whitening matrix (13, 13) of
    #: log(L_type / stature); weight in pixels per standard deviation (0: off).
    proportion_mean: np.ndarray = None
    proportion_whiten: np.ndarray = None
    proportion_weight: float = 0.0
    #: Pixels per standard deviation of the pose prior's pull in Step 4 (0: off).
    pose_prior_fit: float = 0.0
    length_weight: float = 200.0
    #: Pixels of residual per pixel of depth between clicked sites of one rigid body (0: off).
    flat_weight: float = 0.0
    #: The same for segments marked parallel (they stay in the image plane within a few degrees).
    parallel_weight: float = 0.0
    #: Scale (pixels) of the Cauchy loss on the clicks (0: plain least squares).
    robust_px: float = 0.0
    #: Per clicked site, the weight of its reprojection rows (None: all 1; see
    #: :func:`.objective.definition_weights`).
    site_weight: np.ndarray = None
    #: The photo's focal length in pixels when the observation gives it (the pinhole camera of
    #: :class:`.camera.ScaledOrthographic`); inf: scaled orthographic, the paper's camera.
    focal_px: float = math.inf
    #: The pinhole camera's principal point, pixels (the photo's centre; None: through the body's origin).
    principal: np.ndarray = None

    def rescaled(self, k: float) -> "Problem":
        """The same problem on a photo ``k`` times the size: clicks, focal length and principal point times ``k``.

        The 3D answer does not change (the camera's scale and translation scale by ``k``); the solver's
        pixel-unit weights then act at the resolution they were fitted at (``api.REFERENCE_HEIGHT_PX``).
        """
        return dataclasses.replace(self, uv=self.uv * k, focal_px=self.focal_px * k,
                                   principal=None if self.principal is None else np.asarray(self.principal) * k,
                                   robust_px=self.robust_px * k)

    def subset(self, keep) -> "Problem":
        """The same problem with only the clicks ``keep`` (indices into :attr:`sites`)."""
        keep = list(keep)
        return dataclasses.replace(self, sites=tuple(self.sites[k] for k in keep), uv=self.uv[keep],
                                   site_weight=None if self.site_weight is None else np.asarray(self.site_weight)[keep])

    def camera(self, s, t):
        """The camera of scale(s) ``s`` and translation(s) ``t`` (the pinhole one with a focal length)."""
        return ScaledOrthographic(s, t, self.focal_px, self.principal)

    def __post_init__(self):
        self.obs = np.array([_SITE[s] for s in self.sites], dtype=int)
        self.uv = np.asarray(self.uv, dtype=float)
        self.site_chain = np.array([sk.site_chain(s) for s in self.sites], dtype=int)
        self.log_type0 = np.log(np.asarray(self.lengths0, dtype=float)[FIRST_OF_TYPE])
        self.forced_pairs = []
        for seg, sign in self.forced.items():
            sg = sk.segment(seg)
            self.forced_pairs.append((_SITE[sg.proximal], _SITE[sg.distal], int(sign)))

    @functools.cached_property
    def rest0(self) -> np.ndarray:
        """The rest pose's sites (25, 3) at the initial lengths, read-only (Step 3 reads it per depth edge)."""
        P = sk.rest_sites(self.lengths0)
        P.setflags(write=False)
        return P

    @functools.cached_property
    def clicked_pairs(self) -> tuple:
        """Consecutive clicked sites ``(body, a, b, D, d)`` of every rigid body (:data:`.skeleton.RIGID_BODIES`
        order): D their distance in the rest pose at the initial lengths, d on the image (pixels).  Step 3's
        depth edges (§4.4) and initial scale read them; a drag's re-solve makes the edges three times."""
        clicked = {n: self.uv[k] for k, n in enumerate(self.sites)}
        rest, out = self.rest0, []
        for body in sk.RIGID_BODIES:
            m = [n for n in body.sites if n in clicked]
            for a, b in zip(m, m[1:]):
                out.append((body, a, b, float(np.linalg.norm(rest[_SITE[b]] - rest[_SITE[a]])),
                            float(np.linalg.norm(clicked[b] - clicked[a]))))
        return tuple(out)

    def lengths(self, X) -> np.ndarray:
        """Segment lengths (B, 22) of parameter vectors ``X`` (B, size): ``L = L_init exp(u_type)``."""
        return self.lengths0[None, :] * np.exp(X[:, LAYOUT.lengths][:, KIN.type_of_segment])


_XYZ = np.arange(3)


def root_rotation(R_ref, r):
    """Global rotation ``R0 = R_ref Rx(r1) Ry(r2) Rz(r3)`` and its three rotation axes in the camera frame.

    Parameters
    ----------
    R_ref : ndarray, shape (B, 3, 3)
    r : ndarray, shape (B, 3)

    Returns
    -------
    R0 : ndarray, shape (B, 3, 3)
    axes : ndarray, shape (B, 3, 3)
        Row k is the world axis of rotation ``r_k`` (for ``d(R0 p)/d r_k = axis_k x R0 p``).
    """
    Rx, Ry, Rz = np.moveaxis(axis_rotations(_XYZ, r), 1, 0)          # three (B, 3, 3)
    A1 = R_ref
    A2 = A1 @ Rx
    A3 = A2 @ Ry
    axes = np.stack([A1[:, :, 0], A2[:, :, 1], A3[:, :, 2]], axis=1)  # (B, 3, 3)
    return A3 @ Rz, axes


def pose(prob: Problem, X, R_ref):
    """The posed model of parameter vectors ``X`` (B, size) about reference rotations ``R_ref`` (B, 3, 3).

    Returns
    -------
    L : ndarray, shape (B, 22)
        Segment lengths.
    P : ndarray, shape (B, 25, 3)
        Sites, camera frame, model units.
    R : ndarray, shape (B, 22, 3, 3)
        Segment frames.
    R0 : ndarray, shape (B, 3, 3)
        Global rotation.
    """
    L = prob.lengths(X)
    R0, _ = root_rotation(R_ref, X[:, LAYOUT.root])
    P, R = KIN.evaluate_batch(L, X[:, LAYOUT.theta], R0, jacobian=False)
    return L, P, R, R0
