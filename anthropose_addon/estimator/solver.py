"""Steps 3 and 4 of Algorithm 2: initial poses and the constrained minimisation.

Camera (§3.3)
    Scaled orthographic projection of camera-frame points (x right, y up,
    z toward the camera): pixel ``u = tx + s x``, ``v = ty - s y``.  The
    global rotation ``R0`` takes body-frame vectors to the camera frame.

Parameters
    One vector per hypothesis, ``x = [log s, tx, ty, r1, r2, r3, θ (41), u (13)]``:
    the scale, the pixel of the waist, three rotations about the axes of a
    reference rotation ``R_ref`` (so ``R0 = R_ref Rx(r1) Ry(r2) Rz(r3)`` stays
    far from gimbal lock), the joint angles of :data:`skeleton.DOFS` and one
    log-length offset per :data:`skeleton.LENGTH_TYPES` entry
    (``L = L_init * exp(u)``): left and right share a length, so the
    symmetry constraints of §4.3 hold exactly (ε = 0).

Objective (§4.3)
    Under orthography the paper's point-to-line distance between a model
    site and the ray through its click is the image distance divided by the
    scale, so we minimise the reprojection error in pixels, sum over the
    clicked sites of ``|π(m_i) - m_i^p|^2``, subject to

    * the joint limits (bounds on θ);
    * each length within ``length_sigmas`` standard deviations of its
      initial value (the paper's ``l_j - σ_j <= l_j <= l_j + σ_j``);
    * each covering-set ratio within ``ratio_sigmas`` standard deviations of
      its initial value (a hinge penalty, zero inside the band);
    * a gauge residual ``mean(u) = 0``: image size fixes only ``s * L``,
      so one global length scale is free and we pin it.

    All residuals are zero at the true pose and lengths (up to that gauge)
    when the true lengths are inside the bounds, so exact observations of a
    subject make the truth a zero-cost point.

Initial poses (§4.4)
    For each pair of clicked sites on one rigid body (e.g. the ends of a
    segment), the depth difference is ``±sqrt(D^2 - (d/s)^2)``, D the 3D
    distance, d the image distance: the two intersections of the ray with
    the sphere of §4.4.  The body is a tree, so the sign choices of
    different limbs are independent given the torso: we enumerate the
    torso's choices (seeded by a Kabsch fit of the rest torso), and for each
    limb all 2^k choices of its own k segments, all at once in one batch
    ("lanes"), fit each lane to its depth targets within the joint limits
    (infeasible choices keep a large residual: this is the pruning), score
    every limb option separately, and combine the best options of each limb
    into whole-body candidates.  The work grows as torso seeds x 2^k for the
    longest limb, not as 2^n for all n segments.

The least-squares solver is a batched, bounded Levenberg-Marquardt written
for this problem (all hypotheses are refined together as one numpy batch),
with the analytic Jacobian of :mod:`.kinematics`.  scipy's
``least_squares`` would solve one hypothesis per call with a Python loop
around it; the batch is several times faster here.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from . import skeleton as sk
from .kinematics import KINEMATICS as KIN, cross, rotation_matrix
from .priors import PosePrior, load_pose_prior

__all__ = ["Problem", "Hypothesis", "solve", "N_PARAMS"]

N_DOF = len(sk.DOFS)
N_TYPES = len(sk.LENGTH_TYPES)
I_LOGS, I_TX, I_TY = 0, 1, 2
I_ROOT = slice(3, 6)
I_THETA = slice(6, 6 + N_DOF)
I_U = slice(6 + N_DOF, 6 + N_DOF + N_TYPES)
N_PARAMS = 6 + N_DOF + N_TYPES

_SITE = {s: i for i, s in enumerate(sk.SITES)}
_DOF = {d: i for i, d in enumerate(sk.DOF_IDS)}
_EYE3 = np.eye(3)

# Rigid bodies (sites that keep their mutual distances whatever the pose) and
# the limb ("chain") each belongs to.  0 = torso (root, waist), 1 = neck and
# head, 2/3 = left/right arm with the clavicle, 4/5 = left/right leg.
BODIES: tuple[tuple[str, tuple[str, ...], int], ...] = (
    ("LT", ("wt", "lh", "rh"), 0), ("UT", ("wt", "sp"), 0),
    ("NK", ("sp", "at"), 1), ("HD", ("at", "vx", "ly", "ry"), 1),
    ("LC", ("sp", "ls"), 0), ("LUA", ("ls", "le"), 2), ("LLA", ("le", "lw"), 2), ("LHD", ("lw", "lhd"), 2),
    ("RC", ("sp", "rs"), 0), ("RUA", ("rs", "re"), 3), ("RLA", ("re", "rw"), 3), ("RHD", ("rw", "rhd"), 3),
    ("LUL", ("lh", "lk"), 4), ("LLL", ("lk", "la"), 4), ("LF", ("la", "lf"), 4),
    ("RUL", ("rh", "rk"), 5), ("RLL", ("rk", "ra"), 5), ("RF", ("ra", "rf"), 5),
)
N_CHAINS = 6
# model_stature() as a linear form of the 22 lengths, and the first segment of every length type
STATURE_COEF = np.array([sk.model_stature(np.eye(len(sk.SEGMENTS))[i]) for i in range(len(sk.SEGMENTS))])
FIRST_OF_TYPE = np.array([sk.segment_index(segs[0]) for _, segs in sk.LENGTH_TYPES])
#: Weight of the Step-3 plausibility score when ranking refined hypotheses.
RANK_SCORE_WEIGHT = 0.25
#: Weight (px^2 per squared standard deviation) of the pose prior when ranking: it only orders
#: hypotheses that fit about equally well, it never pulls a fitted pose.
POSE_PRIOR_WEIGHT = 2.0
#: Pixels per standard deviation of the pose prior inside Step 4 (a weak pull; see refine()).
POSE_PRIOR_FIT = 0.5
RANK_BY_COST = True
#: Least depth (Step 4): pixels of residual per pixel of depth between clicked sites of one body.
FLAT_WEIGHT = 0.1
#: Candidates of the second Step 3 at the refined scale and lengths (0: none).
REBRANCH_CANDIDATES = 8
#: Whether the second Step 3 also branches the hands and the head.  Off: on the bench (full clicks, 80 cases x 2)
#: it raised the true sign pattern among the K from 25/20 to 32/24 %, but its 8 candidates then went to hand and
#: head signs and lost a limb's better branch on a MediaPipe observation (top-1 16 px RMS instead of 7.3 px).
REBRANCH_MINOR = False
#: Iterations of the final fit to the clicks, least depth off, each hypothesis held to its depth signs (0: none).
POLISH_ITER = 15
#: With segments marked parallel, the final fit frees the scale as well as the lengths (the marks measure it):
#: bench, LSP clicks with marks, 100 cases: the ratio of two marked segments 4.9 -> 3.9 % off, top-1 3D
#: 3.2 -> 3.4 %.  Without marks it holds least depth's scale (freeing it there: top-1 3.7 -> 4.1 %).
POLISH_FREE_SCALE = True
#: Least depth on the segments marked parallel (Step 4).
PARALLEL_WEIGHT = 1.0
#: Scale of the robust loss on the clicks, as a fraction of the person's height in pixels.
ROBUST_FRACTION = 0.015
MINOR_BODIES = ("LHD", "RHD", "HD")
CHAIN_JOINTS = (("wt", "lc", "rc"), ("sp", "at"), ("ls", "le", "lw"), ("rs", "re", "rw"),
                ("lh", "lk", "la"), ("rh", "rk", "ra"))
# The chain a clicked site's image residual belongs to (the body it ends).
SITE_CHAIN = {"wt": 0, "lh": 0, "rh": 0, "sp": 0, "at": 1, "vx": 1, "ly": 1, "ry": 1,
              "ls": 0, "le": 2, "lw": 2, "lhd": 2, "rs": 0, "re": 3, "rw": 3, "rhd": 3,
              "lk": 4, "la": 4, "lf": 4, "rk": 5, "ra": 5, "rf": 5}
# Length types of the torso (UT, LT, clavicle, hip) that phase A may adjust.
TORSO_TYPES = np.array([t in ("UT", "LT", "C", "HP") for t, _ in sk.LENGTH_TYPES])
# Sites of the torso treated as one rigid body when seeding the global rotation.
TORSO_SEED_SITES = ("wt", "lh", "rh", "sp", "ls", "rs")

# Starting angles that keep hinge joints off their singular straight position.
_START = {"le.flexion": 0.35, "re.flexion": 0.35, "lk.flexion": 0.25, "rk.flexion": 0.25}


def _chain_dof_mask():
    m = np.zeros((N_CHAINS, N_DOF), dtype=bool)
    for c, joints in enumerate(CHAIN_JOINTS):
        for j in joints:
            for d in sk.joint(j).dofs:
                m[c, _DOF[d.id]] = True
    return m


CHAIN_DOFS = _chain_dof_mask()


@dataclass
class Edge:
    """Two clicked sites on one rigid body: their depth difference is ±dz."""

    i: int
    j: int
    chain: int
    body: str
    dz: float          # magnitude of the depth difference (model units)
    branch: bool       # True when both signs are worth trying
    forced: int = 0    # +1/-1 when the user forced this segment's depth
    parallel: bool = False   # the segment the pair spans is marked parallel to the image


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

    def __post_init__(self):
        self.obs = np.array([_SITE[s] for s in self.sites], dtype=int)
        self.uv = np.asarray(self.uv, dtype=float)
        self.site_chain = np.array([SITE_CHAIN[s] for s in self.sites], dtype=int)
        first = [KIN.type_of_segment.tolist().index(t) for t in range(N_TYPES)]
        self.log_type0 = np.log(np.asarray(self.lengths0, dtype=float)[first])
        self.forced_pairs = []
        for seg, sign in self.forced.items():
            sg = sk.segment(seg)
            self.forced_pairs.append((_SITE[sg.proximal], _SITE[sg.distal], int(sign)))


# ---------------------------------------------------------------------------
# Residuals and Jacobian, batched over hypotheses ("lanes")
# ---------------------------------------------------------------------------

def _root_rotation(R_ref, r):
    """R0 = R_ref Rx(r1) Ry(r2) Rz(r3) and the three world axes, batched."""
    B = r.shape[0]
    Rx = rotation_matrix(np.broadcast_to([1.0, 0, 0], (B, 3)), r[:, 0])
    Ry = rotation_matrix(np.broadcast_to([0, 1.0, 0], (B, 3)), r[:, 1])
    Rz = rotation_matrix(np.broadcast_to([0, 0, 1.0], (B, 3)), r[:, 2])
    A1 = R_ref
    A2 = A1 @ Rx
    A3 = A2 @ Ry
    axes = np.stack([A1[:, :, 0], A2[:, :, 1], A3[:, :, 2]], axis=1)  # (B, 3, 3)
    return A3 @ Rz, axes


def _pose(prob: Problem, X, R_ref):
    """Lengths, sites, frames and global rotation for a batch of parameter vectors."""
    u = X[:, I_U]
    L = prob.lengths0[None, :] * np.exp(u[:, KIN.type_of_segment])
    R0, _ = _root_rotation(R_ref, X[:, I_ROOT])
    P, R = KIN.evaluate_batch(L, X[:, I_THETA], R0, jacobian=False)
    return L, P, R, R0, None


def _site_jacobian(L, P, R, root_axes, axes, pivots, q, S):
    """d(sites S)/d(pose parameters q), shape (B, len(q), len(S), 3).

    ``q`` indexes [root rotation (3), angles (41), log-lengths (13)] (the parameter vector past
    log s, tx, ty).  Only the requested parameters and sites are computed.
    """
    B = P.shape[0]
    G = np.zeros((B, len(q), len(S), 3))
    qr = np.flatnonzero(q < 3)
    if qr.size:
        G[:, qr] = cross(root_axes[:, q[qr], None, :], P[:, None, S])
    qa = np.flatnonzero((q >= 3) & (q < 3 + N_DOF))
    if qa.size:
        G[:, qa] = KIN.angle_jacobian(P, axes, pivots, dofs=q[qa] - 3, sites=S)
    ql = np.flatnonzero(q >= 3 + N_DOF)
    if ql.size:
        G[:, ql] = KIN.log_length_jacobian(L, R, types=q[ql] - 3 - N_DOF, sites=S)
    return G


def residuals(prob: Problem, X, R_ref, edges=(), targets=None, site_mask=None, prior=None, signs=None,
              free=None, flat=None):
    """Residuals of the objective, and with ``free`` the Gauss-Newton normal equations.

    Residual blocks, all in pixels and always in this order: image (2 per
    clicked site, or those in ``site_mask``), depth targets (one per edge,
    Step 3 only), forced depth signs (hinge), joint limits (hinge), length
    bounds (hinge), an optional prior ``(weights (41,), centre (41,))`` on
    the angles, the gauge, covering ratios (hinge), with ``signs = (i, j,
    sign (B, K))`` hinges that keep the depth order of site pairs (a
    hypothesis stays in its own depth-sign basin while it is refined), the
    population prior on proportions.

    Parameters
    ----------
    free : ndarray of int, optional
        Indices of the parameters being solved for.

    Returns
    -------
    r : ndarray, shape (B, m)
    H, g : ndarray, shape (B, p, p) and (B, p)
        Only with ``free`` (p = len(free)): ``J^T J`` and ``J^T r`` over the
        free parameters.  The many rows that touch one parameter each
        (limits, bounds, priors) go straight onto the diagonal.
    """
    B = X.shape[0]
    jac = free is not None
    s = np.exp(X[:, I_LOGS])
    u = X[:, I_U]
    L = prob.lengths0[None, :] * np.exp(u[:, KIN.type_of_segment])
    R0, root_axes = _root_rotation(R_ref, X[:, I_ROOT])
    if jac:
        P, R, axes, pivots = KIN.evaluate_batch(L, X[:, I_THETA], R0)
    else:
        P, R = KIN.evaluate_batch(L, X[:, I_THETA], R0, jacobian=False)
    o = prob.obs if site_mask is None else prob.obs[site_mask]
    uv = prob.uv if site_mask is None else prob.uv[site_mask]
    rs = []
    dense_r, dense_J = [], []           # rows with several parameters: (B, k) and (B, k, p)
    if jac:
        free = np.asarray(free)
        nf = free.size
        col = -np.ones(N_PARAMS, dtype=int)
        col[free] = np.arange(nf)
        hdiag = np.zeros((B, nf))
        gdiag = np.zeros((B, nf))
        pose_cols = np.flatnonzero(free >= 3)
        q = free[pose_cols] - 3
        pair_sites = [e.i for e in edges] + [e.j for e in edges] + [x for pr in prob.forced_pairs for x in pr[:2]]
        if signs is not None:
            pair_sites += list(signs[0]) + list(signs[1])
        S = np.unique(np.concatenate([o, np.asarray(pair_sites, dtype=int)]))
        where = {site: k for k, site in enumerate(S)}
        G = _site_jacobian(L, P, R, root_axes, axes, pivots, q, S)          # (B, |q|, |S|, 3)

        def pose_J(sites, comp):
            return np.moveaxis(G[:, :, [where[x] for x in sites], comp], 1, 2)   # (B, k, |q|)

    n = len(o)
    r_img = np.empty((B, n, 2))
    r_img[:, :, 0] = X[:, None, I_TX] + s[:, None] * P[:, o, 0] - uv[None, :, 0]
    r_img[:, :, 1] = X[:, None, I_TY] - s[:, None] * P[:, o, 1] - uv[None, :, 1]
    wr = wg = None
    if prob.robust_px > 0:
        # Cauchy loss per site, c^2 log(1 + e^2/c^2): a mis-clicked site pulls with a bounded force.
        # The value rows carry sqrt(rho(z)/z) (their squares sum to the robust cost); the gradient rows
        # sqrt(rho'(z)) (the IRLS Gauss-Newton model: g = rho' J^T r exactly, H without the 2nd-order term).
        c2 = prob.robust_px ** 2
        z = np.einsum("bnk,bnk->bn", r_img, r_img) / c2
        wg = 1.0 / np.sqrt(1.0 + z)
        wr = np.sqrt(np.log1p(z) / np.maximum(z, 1e-12))
        wr = np.where(z < 1e-8, 1.0, wr)
    rs.append((r_img if wr is None else r_img * wr[..., None]).reshape(B, -1))
    if jac:
        J = np.zeros((B, n, 2, nf))
        if col[I_LOGS] >= 0:
            J[:, :, 0, col[I_LOGS]] = s[:, None] * P[:, o, 0]
            J[:, :, 1, col[I_LOGS]] = -s[:, None] * P[:, o, 1]
        if col[I_TX] >= 0:
            J[:, :, 0, col[I_TX]] = 1.0
        if col[I_TY] >= 0:
            J[:, :, 1, col[I_TY]] = 1.0
        J[:, :, 0, pose_cols] = s[:, None, None] * pose_J(o, 0)
        J[:, :, 1, pose_cols] = -s[:, None, None] * pose_J(o, 1)
        if wg is not None:
            J *= wg[:, :, None, None]
            dense_r.append((r_img * wg[..., None]).reshape(B, -1))
        else:
            dense_r.append(rs[-1])
        dense_J.append(J.reshape(B, 2 * n, nf))

    def depth_rows(ii, jj, r, scale):
        """Jacobian of rows ``r = scale * s * (z_j - z_i) + const`` (scale (B, k))."""
        J = np.zeros((B, len(ii), nf))
        if col[I_LOGS] >= 0:
            J[:, :, col[I_LOGS]] = r
        J[:, :, pose_cols] = (scale * s[:, None])[:, :, None] * (pose_J(jj, 2) - pose_J(ii, 2))
        dense_r.append(r)
        dense_J.append(J)

    if len(edges):
        ii = np.array([e.i for e in edges])
        jj = np.array([e.j for e in edges])
        w = prob.depth_weight
        r = w * s[:, None] * (P[:, jj, 2] - P[:, ii, 2] - targets)
        rs.append(r)
        if jac:
            depth_rows(ii, jj, r, np.full((B, len(ii)), w))
    if prob.forced_pairs:
        ii = np.array([x[0] for x in prob.forced_pairs])
        jj = np.array([x[1] for x in prob.forced_pairs])
        sg = np.array([x[2] for x in prob.forced_pairs], dtype=float)
        w = prob.forced_weight
        val = sg[None] * (P[:, jj, 2] - P[:, ii, 2])
        active = val < 0
        r = np.where(active, w * s[:, None] * val, 0.0)
        rs.append(r)
        if jac:
            depth_rows(ii, jj, r, active * w * sg[None])
    # joint limits (hinge): zero inside [lower, upper]
    th = X[:, I_THETA]
    viol = th - np.clip(th, prob.limits[:, 0], prob.limits[:, 1])
    rs.append(prob.limit_weight * viol)
    diag = [(slice(6, 6 + N_DOF), prob.limit_weight * (viol != 0), rs[-1])]
    # length bounds (hinge) on log L of every length type
    logL = prob.log_type0[None, :] + u
    viol = logL - np.clip(logL, prob.log_bounds[:, 0], prob.log_bounds[:, 1])
    rs.append(prob.length_weight * viol)
    diag.append((I_U, prob.length_weight * (viol != 0), rs[-1]))
    if prior is not None and isinstance(prior[0], PosePrior):
        # the learned pose prior (max-component Gaussian mixture): rows fit * L_k^T (theta - mu_k)
        pp, fit = prior
        r_p, J_p, _ = pp.residuals(th)
        rs.append(fit * r_p)
        if jac:
            if pp.diagonal:
                diag.append((slice(6, 6 + N_DOF), fit * np.einsum("bii->bi", J_p), rs[-1]))
            else:
                Jd_ = np.zeros((B, N_DOF, nf))
                ct = col[I_THETA]
                m_ = ct >= 0
                Jd_[:, :, ct[m_]] = fit * J_p[:, :, m_]
                dense_r.append(rs[-1])
                dense_J.append(Jd_)
    elif prior is not None:
        pw, pc = prior
        rs.append(pw[None] * (th - pc[None]))
        diag.append((slice(6, 6 + N_DOF), np.broadcast_to(pw, (B, N_DOF)), rs[-1]))
    # gauge: mean log-length offset is zero
    rs.append(prob.gauge_weight * u.mean(axis=1, keepdims=True))
    if jac:
        J = np.zeros((B, 1, nf))
        cu = col[I_U]
        J[:, 0, cu[cu >= 0]] = prob.gauge_weight / N_TYPES
        dense_r.append(rs[-1])
        dense_J.append(J)
    if prob.ratios:
        K = len(prob.ratios)
        r = np.zeros((B, K))
        Ju = np.zeros((B, K, N_TYPES))
        for k, (num, den, lo, hi) in enumerate(prob.ratios):
            Ln = L[:, num].sum(axis=1)
            Ld = L[:, den].sum(axis=1)
            lr = np.log(Ln) - np.log(Ld)
            v = np.where(lr > hi, lr - hi, np.where(lr < lo, lr - lo, 0.0))
            r[:, k] = prob.ratio_weight * v
            if jac:
                # d lr / d u_t = sum_{seg in num of type t} L_seg / Ln - (same for den)
                dn = (L[:, num] / Ln[:, None]) @ KIN.type_matrix[:, num].T
                dd = (L[:, den] / Ld[:, None]) @ KIN.type_matrix[:, den].T
                Ju[:, k] = prob.ratio_weight * (v != 0)[:, None] * (dn - dd)
        rs.append(r)
        if jac:
            _u_rows(dense_r, dense_J, r, Ju, col, nf)
    if signs is not None:
        ii, jj, sg = signs
        w = prob.forced_weight
        val = sg * (P[:, jj, 2] - P[:, ii, 2])
        active = val < 0
        r = np.where(active, w * s[:, None] * val, 0.0)
        rs.append(r)
        if jac:
            depth_rows(ii, jj, r, active * w * sg)
    if flat is not None:
        # least depth: the depth extent of each rigid pair in pixels, weighted (Taylor's minimum scale, soft)
        ii, jj, w = flat
        r = w[None] * s[:, None] * (P[:, jj, 2] - P[:, ii, 2])
        rs.append(r)
        if jac:
            depth_rows(ii, jj, r, np.broadcast_to(w[None], (B, len(ii))))
    if prob.proportion_weight > 0 and prob.proportion_whiten is not None:
        # Mahalanobis prior of the population on log(L_type / stature)
        c = STATURE_COEF[None, :] * L                                   # (B, 22)
        S_ = c.sum(axis=1)
        rel = np.log(L[:, FIRST_OF_TYPE]) - np.log(S_)[:, None]
        W = prob.proportion_whiten
        w = prob.proportion_weight
        rs.append(w * (rel - prob.proportion_mean[None]) @ W.T)
        if jac:
            drel = np.eye(N_TYPES)[None] - ((c @ KIN.type_matrix.T) / S_[:, None])[:, None, :]   # (B, 13, 13)
            _u_rows(dense_r, dense_J, rs[-1], w * np.einsum("ij,bjk->bik", W, drel), col, nf)
    r_all = np.concatenate(rs, axis=1)
    if not jac:
        return r_all
    for sl, d, r in diag:
        c_ = col[sl]
        m = c_ >= 0
        if m.any():
            hdiag[:, c_[m]] += d[:, m] ** 2
            gdiag[:, c_[m]] += d[:, m] * r[:, m]
    Jd = np.concatenate(dense_J, axis=1)
    rd = np.concatenate(dense_r, axis=1)
    Jt = Jd.transpose(0, 2, 1)
    H = np.matmul(Jt, Jd)
    H[:, np.arange(nf), np.arange(nf)] += hdiag
    g = np.matmul(Jt, rd[..., None])[..., 0] + gdiag
    return r_all, H, g


def _u_rows(dense_r, dense_J, r, Ju, col, nf):
    """Rows that depend on the log-lengths only: (B, k) residuals, (B, k, 13) Jacobian."""
    B, k = r.shape
    J = np.zeros((B, k, nf))
    cu = col[I_U]
    m = cu >= 0
    J[:, :, cu[m]] = Ju[:, :, m]
    dense_r.append(r)
    dense_J.append(J)


def levenberg_marquardt(fun, X, free, max_iter=40, tol=1e-4, max_rot_step=0.5):
    """Levenberg-Marquardt on a batch of independent least-squares problems.

    Inequality constraints (joint limits, length bounds, ratio bands) enter
    ``fun`` as hinge residuals that are zero inside the feasible set, so the
    iteration itself is unconstrained; this avoids the stalls of projected
    steps that strand a joint on its limit in the wrong basin.

    Parameters
    ----------
    fun : callable
        ``fun(X, lanes, free)`` for the rows ``lanes`` of the batch (X has
        those rows): with ``free=None`` the residuals r (b, m); with the free
        parameter indices ``(r, H, g)``, the normal equations (see
        :func:`residuals`).  Trial steps ask for r only.
    X : ndarray, shape (B, p)
        Starting points (a modified copy is returned).
    free : ndarray of bool, shape (p,)
        Parameters that may change.
    max_rot_step : float
        Largest change of a rotation parameter in one step, radians.

    Returns
    -------
    X : ndarray, shape (B, p)
    cost : ndarray, shape (B,)
        Sum of squared residuals at X.
    """
    X = np.array(X, dtype=float)
    B, p = X.shape
    fi = np.flatnonzero(free)
    rot = np.isin(fi, np.arange(3, 6 + N_DOF))          # rotation parameters among the free ones
    r, H, g = fun(X, np.arange(B), fi)
    cost = np.einsum("bm,bm->b", r, r)
    lam = np.full(B, 1e-3)
    active = np.ones(B, dtype=bool)
    eye = np.eye(fi.size)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        Ha, ga = H[idx], g[idx]
        d = np.einsum("bpp->bp", Ha)
        # Marquardt scaling, floored so that weakly observed parameters are still damped.
        d = np.maximum(d, 1e-6 * d.max(axis=1, keepdims=True) + 1e-12)
        A = Ha + (lam[idx, None] * d)[:, :, None] * eye[None]
        step = -np.linalg.solve(A, ga[..., None])[..., 0]
        # Rotations change by at most max_rot_step per step: the model is far from linear beyond.
        if rot.any():
            big = np.abs(step[:, rot]).max(axis=1)
            step *= np.minimum(1.0, max_rot_step / np.maximum(big, 1e-300))[:, None]
        Xt = X[idx].copy()
        Xt[:, fi] += step
        rt = fun(Xt, idx, None)
        ct = np.einsum("bm,bm->b", rt, rt)
        ok = ct < cost[idx]
        acc = idx[ok]
        gain = cost[acc] - ct[ok]
        if acc.size:
            X[acc] = Xt[ok]
            r_acc, H[acc], g[acc] = fun(X[acc], acc, fi)
            cost[acc] = np.einsum("bm,bm->b", r_acc, r_acc)
        lam[acc] = np.maximum(lam[acc] * 0.3, 1e-9)
        lam[idx[~ok]] *= 8.0
        done = np.zeros(B, dtype=bool)
        small_step = np.abs(step[ok]).max(axis=1) < 1e-7
        # Costs are squared pixels: a gain below a thousandth of a pixel squared changes nothing visible.
        done[acc] = (gain <= tol * cost[acc] + 1e-3) | small_step
        done[idx[~ok]] = lam[idx[~ok]] > 1e10
        active &= ~done
    return X, cost


# ---------------------------------------------------------------------------
# Step 3: initial pose candidates
# ---------------------------------------------------------------------------

def _unproject(prob: Problem, s, t):
    """Camera-frame (x, y) of the clicks for scale s and waist pixel t."""
    return np.column_stack([(prob.uv[:, 0] - t[0]) / s, -(prob.uv[:, 1] - t[1]) / s])


def _kabsch(A, B):
    """Rotation R minimising |R A_i - B_i| over centred point sets (rows)."""
    a = A - A.mean(0)
    b = B - B.mean(0)
    U, _, Vt = np.linalg.svd(b.T @ a)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    return R, float(np.sum((a @ R.T - b) ** 2))


def _yaw(deg):
    return rotation_matrix(np.array([[0, 1.0, 0]]), np.array([math.radians(deg)]))[0]


def torso_hypotheses(prob: Problem, s, t, edges):
    """Global-rotation seeds and torso depth targets, one per sign choice (§4.4 on the torso).

    Every sign combination of the torso's branching edges gives 3D torso
    points (image x, y and the accumulated depths); a Kabsch fit of the rest
    torso to them seeds the global rotation.  Without three usable torso
    points, eight yaws are tried for each combination instead.
    """
    rest = sk.rest_sites(prob.lengths0)
    xy = _unproject(prob, s, t)
    idx = {n: k for k, n in enumerate(prob.sites)}
    torso = [k for k, e in enumerate(edges) if e.chain == 0]
    branching = [k for k in torso if edges[k].branch]
    names = [n for n in TORSO_SEED_SITES if n in idx]
    seeds, targets = [], []
    for signs in itertools.product((1.0, -1.0), repeat=len(branching)):
        tg = np.zeros(len(edges))
        for k, e in enumerate(edges):
            if e.forced:
                tg[k] = e.forced * e.dz
        for sg, k in zip(signs, branching):
            tg[k] = sg * edges[k].dz
        # depths by walking the torso edges from the first clicked site
        z = {}
        if names:
            z[names[0]] = 0.0
            for _ in range(len(torso)):
                for k in torso:
                    a, b = sk.SITES[edges[k].i], sk.SITES[edges[k].j]
                    if a in z and b not in z:
                        z[b] = z[a] + tg[k]
                    elif b in z and a not in z:
                        z[a] = z[b] - tg[k]
        pts = [n for n in names if n in z]
        Rs = []
        if len(pts) >= 3:
            A = np.array([rest[_SITE[n]] for n in pts])
            Q = np.array([[*xy[idx[n]], z[n]] for n in pts])
            if np.linalg.matrix_rank(Q[:, :2] - Q[:, :2].mean(0), tol=1e-3) >= 2:
                Rs = [_kabsch(A, Q)[0]]
        if not Rs:
            Rs = [_yaw(a) for a in (0, 180, 90, -90, 45, -45, 135, -135)]
        for R in Rs:
            seeds.append(R)
            targets.append(tg)
    return seeds, np.array(targets)


def make_edges(prob: Problem, s, branch_ratio=0.08, branch_minor=False):
    """Depth-difference edges between clicked sites of each rigid body."""
    rest = sk.rest_sites(prob.lengths0)
    clicked = {n: prob.uv[k] for k, n in enumerate(prob.sites)}
    edges = []
    for body, members, chain in BODIES:
        m = [n for n in members if n in clicked]
        for a, b in zip(m, m[1:]):
            D = float(np.linalg.norm(rest[_SITE[b]] - rest[_SITE[a]]))
            d = float(np.linalg.norm(clicked[b] - clicked[a])) / s
            dz = math.sqrt(max(D * D - d * d, 0.0))
            sg = sk.segment(body)
            is_segment = (sg.proximal, sg.distal) in ((a, b), ("lc", b), ("rc", b))
            parallel = is_segment and body in prob.parallel   # the mark is about the segment only
            forced = prob.forced.get(body, 0) if is_segment else 0
            # Hands and eyes are short and rarely decide a pose: they follow their limb's fit
            # instead of doubling the number of options.
            minor = body in MINOR_BODIES and not branch_minor
            edges.append(Edge(_SITE[a], _SITE[b], chain, body, 0.0 if parallel else dz,
                              branch=(not parallel and not minor and forced == 0 and dz > branch_ratio * D),
                              forced=forced, parallel=parallel))
    return edges


#: Segments long enough to measure the scale on (a few pixels of click noise on a hand or an eye
#: would move a ratio by several percent).
SCALE_SEGMENTS = ("UT", "LC", "RC", "LUA", "RUA", "LLA", "RLA", "LUL", "RUL", "LLL", "RLL", "NK", "LF", "RF")


def initial_scale(prob: Problem, parallel_segments):
    """Scale s (pixels per model unit) before the minimisation.

    From the long segments marked parallel (Proposition 3.1: their image
    length is s L): sum of image lengths over sum of model lengths, which
    weighs each by its length.  Never far below the smallest scale at which
    every long clicked segment fits (Taylor 2000), or most depth solutions
    would be imaginary.
    Returns ``(s, s_min)``.
    """
    clicked = {n: prob.uv[k] for k, n in enumerate(prob.sites)}
    rest = sk.rest_sites(prob.lengths0)
    fit_scales, h_par, L_par = [], 0.0, 0.0
    for seg in SCALE_SEGMENTS:
        sg = sk.segment(seg)
        a = "sp" if sg.proximal in ("lc", "rc") else sg.proximal
        b = sg.distal
        if a not in clicked or b not in clicked:
            continue
        D = float(np.linalg.norm(rest[_SITE[b]] - rest[_SITE[a]]))
        h = float(np.linalg.norm(clicked[b] - clicked[a]))
        fit_scales.append(h / D)
        if seg in parallel_segments:
            h_par += h
            L_par += D
    if not fit_scales:   # no long segment clicked: any rigid pair will do
        for body, members, _ in BODIES:
            m = [n for n in members if n in clicked]
            for a, b in zip(m, m[1:]):
                D = float(np.linalg.norm(rest[_SITE[b]] - rest[_SITE[a]]))
                if D > 0:
                    fit_scales.append(float(np.linalg.norm(clicked[b] - clicked[a])) / D)
    # The initial lengths are only estimates (a few % per segment), so the bound is taken from the
    # second-largest ratio with 8 % slack rather than from the single largest.
    fit_scales.sort()
    s_min = 0.92 * (fit_scales[-2] if len(fit_scales) > 1 else fit_scales[-1]) if fit_scales else 1.0
    if L_par > 0:
        return max(h_par / L_par, s_min), s_min
    return s_min, s_min


def initial_translation(prob: Problem):
    clicked = {n: prob.uv[k] for k, n in enumerate(prob.sites)}
    if "wt" in clicked:
        return clicked["wt"].copy()
    if "lh" in clicked and "rh" in clicked:
        return 0.5 * (clicked["lh"] + clicked["rh"])
    return prob.uv.mean(axis=0)


def start_vector(s, t):
    x = np.zeros(N_PARAMS)
    x[I_LOGS] = math.log(s)
    x[I_TX], x[I_TY] = t
    for d, v in _START.items():
        x[6 + _DOF[d]] = v
    return x


@dataclass
class Candidates:
    X: np.ndarray          # (M, N_PARAMS)
    R_ref: np.ndarray      # (M, 3, 3)
    score: np.ndarray      # (M,) initial-pose stage cost
    lanes: dict = None     # the initial-pose batch, for diagnostics


def initial_poses(prob: Problem, s, t, max_candidates=12, max_seeds=3, max_iter=30, torso_prior=1.0,
                  free_torso_lengths=True):
    """Step 3 (§4.4): whole-body starting poses, best first.

    Phase A fits the torso (global rotation, waist) to the torso's clicks
    and depth targets, once per seed.  Phase B fixes the torso and fits
    every limb under every sign choice of its segments: lane b of a seed
    gives limb c its option ``b mod 2^k_c``, and because the limbs do not
    interact once the torso is fixed, one batch of max_c 2^k_c lanes per
    seed scores all options of all limbs.  Candidates combine, per seed,
    the best-scoring options of each limb.
    """
    # Depth targets: the torso's, the limbs' branching segments, and the ones whose depth is known
    # (marked parallel: zero; forced by the user).  A short segment with an unknown sign gets none.
    edges = [e for e in make_edges(prob, s) if e.branch or e.forced or e.dz == 0.0]
    E, F = len(edges), len(prob.forced_pairs)
    n = len(prob.obs)
    seeds, base_targets = torso_hypotheses(prob, s, t, edges)
    # Step 3 judges depth choices by the clicks, the limits and the initial lengths alone; the
    # population prior on proportions belongs to Step 4.
    prob = dataclasses.replace(prob, proportion_weight=0.0)
    S = len(seeds)
    # --- phase A: the torso, one lane per seed
    root_edges = [k for k, e in enumerate(edges) if e.chain == 0]
    RA = np.array(seeds)
    XA = np.tile(start_vector(s, t), (S, 1))
    freeA = np.zeros(N_PARAMS, dtype=bool)
    freeA[[I_TX, I_TY]] = True
    freeA[I_ROOT] = True
    freeA[I_THETA] = CHAIN_DOFS[0]
    if free_torso_lengths:
        # The initial lengths can be several % off; let the torso's own lengths and the scale adjust
        # (within the bounds and the population prior) so its fit judges the depth choices, not them.
        freeA[I_LOGS] = True
        freeA[I_U] = TORSO_TYPES
    maskA = prob.site_chain == 0
    pw = np.where(CHAIN_DOFS[0], torso_prior, 0.0)
    edgesA = [edges[k] for k in root_edges]
    tA = base_targets[:, root_edges]

    def funA(X, lanes, free):
        return residuals(prob, X, RA[lanes], edgesA, tA[lanes], site_mask=maskA, prior=(pw, np.zeros(N_DOF)),
                         free=free)

    XA, costA = levenberg_marquardt(funA, XA, freeA, max_iter=max_iter)
    # Keep the torso fits that explain the torso (a few; a mirrored torso can fit as well).
    order = np.argsort(costA)
    PA = _pose(prob, XA, RA)[1]
    keep = []
    for k in order:
        if costA[k] > 4.0 * costA[order[0]] + 50.0 or len(keep) >= max_seeds:
            break
        if all(np.abs(PA[k] - PA[m]).max() > 0.01 for m in keep):   # distinct torso poses only
            keep.append(k)
    XA, costA, RA, base_targets = XA[keep], costA[keep], RA[keep], base_targets[keep]
    S = len(keep)
    cand = limb_options(prob, edges, XA, RA, base_targets, max_candidates=max_candidates, max_iter=max_iter)
    cand.lanes.update(XA=XA, costA=costA)
    return cand


def limb_options(prob: Problem, edges, XA, RA, base_targets, max_candidates=12, max_iter=30, per_limb=3):
    """Phase B of Step 3: with each torso fixed, every limb under every sign choice of its segments.

    Lane b of a torso gives limb c its option ``b mod 2^k_c`` (k_c <= 3 deepest branching segments), so
    one batch of ``max_c 2^k_c`` lanes per torso scores every option of every limb at once (the limbs do
    not interact once the torso is fixed).  Whole-body candidates combine, per torso, the ``per_limb``
    best options of each limb, best total first.

    Parameters
    ----------
    edges : list of Edge
        Depth edges (with their magnitudes dz at the scale of ``XA``).
    XA : ndarray, shape (S, N_PARAMS)
        Fitted torsos (their limbs are refitted).
    RA : ndarray, shape (S, 3, 3)
    base_targets : ndarray, shape (S, len(edges))
        Signed depth targets of the edges that do not branch.
    """
    n = len(prob.obs)
    E, F = len(edges), len(prob.forced_pairs)
    S = XA.shape[0]
    # At most three branching segments per limb (8 options), the deepest ones; others keep no target.
    branch = [sorted([k for k, e in enumerate(edges) if e.chain == c and e.branch],
                     key=lambda k: -edges[k].dz)[:3] for c in range(N_CHAINS)]
    n_opt = [1] + [2 ** len(branch[c]) for c in range(1, N_CHAINS)]
    C = max(n_opt)
    B = S * C
    RB = np.repeat(RA, C, axis=0)
    XB = np.repeat(XA, C, axis=0)
    targets = np.repeat(base_targets, C, axis=0)
    lane_option = np.zeros((B, N_CHAINS), dtype=int)
    for c in range(1, N_CHAINS):
        opts = (np.arange(B) % C) % n_opt[c]
        lane_option[:, c] = opts
        for bit, k in enumerate(branch[c]):
            targets[:, k] = np.where((opts >> bit) & 1, -1.0, 1.0) * edges[k].dz
    freeB = np.zeros(N_PARAMS, dtype=bool)
    freeB[I_THETA] = CHAIN_DOFS[1:].any(axis=0)

    def funB(X, lanes, free):
        return residuals(prob, X, RB[lanes], edges, targets[lanes], free=free)

    XB, _ = levenberg_marquardt(funB, XB, freeB, max_iter=max_iter)
    r = funB(XB, np.arange(B), None)
    r_img = r[:, :2 * n].reshape(B, n, 2)
    r_edge = r[:, 2 * n:2 * n + E]
    r_lim = r[:, 2 * n + E + F:2 * n + E + F + N_DOF]
    chain_cost = np.zeros((B, N_CHAINS))
    for c in range(N_CHAINS):
        chain_cost[:, c] = (r_img[:, prob.site_chain == c] ** 2).sum(axis=(1, 2))
        ks = [k for k, e in enumerate(edges) if e.chain == c]
        if ks:
            chain_cost[:, c] += (r_edge[:, ks] ** 2).sum(axis=1)
        chain_cost[:, c] += (r_lim[:, CHAIN_DOFS[c]] ** 2).sum(axis=1)
    # which options of a limb go forward also weighs how natural they are (pose prior, ranking only)
    for c in range(1, N_CHAINS):
        chain_cost[:, c] += POSE_PRIOR_WEIGHT * 2.0 * _chain_prior(c).nll(XB[:, I_THETA][:, CHAIN_DOFS[c]])
    # --- combine the best options of every limb, per seed
    cands = []
    for si in range(S):
        lanes = np.arange(si * C, (si + 1) * C)
        per_chain = []
        for c in range(1, N_CHAINS):
            opts = []
            for o in range(n_opt[c]):
                ls = lanes[lane_option[lanes, c] == o]
                b = ls[np.argmin(chain_cost[ls, c])]
                opts.append((chain_cost[b, c], b, o))
            opts.sort()
            per_chain.append(opts[:per_limb])
        for combo in itertools.product(*per_chain):
            total = chain_cost[si * C, 0] + sum(o[0] for o in combo)
            cands.append((total, si, combo))
    cands.sort(key=lambda c: c[0])
    cands = cands[:max_candidates]
    Xc = np.empty((len(cands), N_PARAMS))
    Rc = np.empty((len(cands), 3, 3))
    score = np.empty(len(cands))
    for m, (total, si, combo) in enumerate(cands):
        x = XA[si].copy()
        for c, (_, b, _) in enumerate(combo, start=1):
            x[I_THETA][CHAIN_DOFS[c]] = XB[b, I_THETA][CHAIN_DOFS[c]]
        Xc[m] = x
        Rc[m] = RA[si]
        score[m] = total
    return Candidates(Xc, Rc, score, lanes=dict(X=XB, R_ref=RB, targets=targets, edges=edges,
                                                chain_cost=chain_cost, lane_option=lane_option))

# ---------------------------------------------------------------------------
# Step 4: the constrained minimisation
# ---------------------------------------------------------------------------

@dataclass
class Hypothesis:
    """One solution: parameters, derived geometry and its cost."""

    x: np.ndarray
    R_ref: np.ndarray
    cost: float
    lengths: np.ndarray = None   # (22,) model units before normalisation
    sites: np.ndarray = None     # (25, 3) camera frame, model units
    frames: np.ndarray = None    # (22, 3, 3)
    root: np.ndarray = None      # (3, 3)
    rms_px: float = 0.0
    plausibility: float = 0.0    # Step-3 score of its depth choices (lower: more plausible)

    n_obs: int = 0
    naturalness: float = 0.0     # squared distance of the angles from real movement (pose prior)

    @property
    def rank_key(self):
        # The reprojection error, not the whole cost: the proportion prior would otherwise rank a
        # hypothesis by how average its lengths are rather than by how well its depth choices fit.
        fit = self.cost if RANK_BY_COST else self.n_obs * self.rms_px ** 2
        return fit + RANK_SCORE_WEIGHT * self.plausibility + POSE_PRIOR_WEIGHT * self.naturalness

    @property
    def scale(self):
        return float(math.exp(self.x[I_LOGS]))

    @property
    def translation(self):
        return self.x[[I_TX, I_TY]].copy()

    @property
    def angles(self):
        return self.x[I_THETA].copy()


def refine(prob: Problem, X, R_ref, free_lengths=True, free_scale=True, max_iter=60, keep_signs=None,
           least_depth=True):
    """Step 4 (§4.3): minimise the reprojection error subject to the constraints.

    ``keep_signs`` (a list of :class:`Edge`) holds each hypothesis to the depth
    order it starts with on those site pairs (a hinge, zero at the truth).
    """
    free = np.ones(N_PARAMS, dtype=bool)
    free[I_LOGS] = free_scale
    free[I_U] = free_lengths
    signs = None
    if keep_signs:
        ii = np.array([e.i for e in keep_signs])
        jj = np.array([e.j for e in keep_signs])
        P = _pose(prob, X, R_ref)[1]
        sg = np.sign(P[:, jj, 2] - P[:, ii, 2])
        signs = (ii, jj, sg)

    # A weak pull toward the angles of real movement: it settles what no click observes (wrist
    # pronation, the foot's roll, a straight limb's twist) at natural values instead of zero.
    prior = None if prob.pose_prior_fit <= 0 else (load_pose_prior(), prob.pose_prior_fit)

    # Least depth on every clicked rigid pair, and (stronger) none on the segments marked parallel: the
    # marks measure lengths (Proposition 3.1) only if Step 4 keeps those segments in the image plane.
    fe = [e for e in make_edges(prob, 1.0) if (least_depth and prob.flat_weight > 0) or e.parallel]
    w = np.array([prob.parallel_weight if e.parallel else prob.flat_weight for e in fe])
    flat = (np.array([e.i for e in fe], dtype=int), np.array([e.j for e in fe], dtype=int), w) if fe else None

    def fun(Z, lanes, free):
        return residuals(prob, Z, R_ref[lanes], signs=None if signs is None else (ii, jj, sg[lanes]), free=free,
                         prior=prior, flat=flat)

    return levenberg_marquardt(fun, X, free, max_iter=max_iter)


def describe(prob: Problem, X, R_ref, cost, score=None):
    """Turn refined parameter vectors into :class:`Hypothesis` objects."""
    L, P, R, R0, _ = _pose(prob, X, R_ref)
    s = np.exp(X[:, I_LOGS])
    out = []
    for b in range(X.shape[0]):
        pred = np.column_stack([X[b, I_TX] + s[b] * P[b, prob.obs, 0], X[b, I_TY] - s[b] * P[b, prob.obs, 1]])
        rms = float(np.sqrt(np.mean(np.sum((pred - prob.uv) ** 2, axis=1))))
        out.append(Hypothesis(X[b].copy(), R_ref[b].copy(), float(cost[b]), L[b].copy(), P[b].copy(),
                              R[b].copy(), R0[b].copy(), rms, 0.0 if score is None else float(score[b]),
                              len(prob.obs), pose_naturalness(X[b, I_THETA])))
    return out


@functools.lru_cache(maxsize=None)
def _chain_prior(c):
    """The learned pose prior's marginal over one chain's DOFs (scores a limb option alone)."""
    return load_pose_prior().marginal(np.flatnonzero(CHAIN_DOFS[c]))


def pose_naturalness(theta):
    """Twice the learned pose prior's negative log-density of the angles (nats; on the scale of a sum
    of squared standard deviations, like the other rank terms)."""
    return 2.0 * float(load_pose_prior().nll(np.asarray(theta, float)))


def distinct(hyps, max_hypotheses):
    """Best first, dropping near-duplicates (same pose within 1 % of stature).

    Exact or nearly exact clicks let many depth choices fit equally well
    after Step 4, so the order also weighs how well each hypothesis' depth
    choices fitted the joint limits and the known lengths in Step 3.
    """
    hyps = sorted(hyps, key=lambda h: h.rank_key)
    kept = []
    for h in hyps:
        dup = False
        for k in kept:
            if np.max(np.abs(h.sites - k.sites)) < 0.01 * sk.model_stature(k.lengths):
                dup = True
                break
        if not dup:
            kept.append(h)
        if len(kept) >= max_hypotheses:
            break
    return kept


def solve(prob: Problem, s0, max_hypotheses=8, max_candidates=12, optimise=True, free_lengths=True,
          max_iter=60):
    """Steps 3-4 for one problem.  Returns hypotheses, best first."""
    t0 = initial_translation(prob)
    cand = initial_poses(prob, s0, t0, max_candidates=max(max_candidates, max_hypotheses))
    if optimise:
        keep = [e for e in cand.lanes["edges"] if e.branch]
        X, cost = _fit_and_polish(prob, cand.X, cand.R_ref, keep, free_lengths, max_iter)
    else:
        X, cost = _within_limits(prob, cand.X, cand.R_ref)
    hyps = describe(prob, X, cand.R_ref, cost, cand.score)
    if optimise and REBRANCH_CANDIDATES:
        hyps += rebranch(prob, min(hyps, key=lambda h: h.rank_key), REBRANCH_CANDIDATES, max_iter=max_iter,
                         free_lengths=free_lengths)
    return distinct(hyps, max_hypotheses)


def _fit_and_polish(prob: Problem, X, R_ref, keep, free_lengths, max_iter):
    X, cost = refine(prob, X, R_ref, free_lengths=free_lengths, max_iter=max_iter, keep_signs=keep)
    if POLISH_ITER and prob.flat_weight > 0:
        # the scale is freed only where marked segments measure it (Proposition 3.1); without marks least
        # depth's scale is the better guess
        free_scale = POLISH_FREE_SCALE and bool(prob.parallel)
        X, cost = refine(prob, X, R_ref, free_lengths=True, free_scale=free_scale, max_iter=POLISH_ITER,
                         keep_signs=keep, least_depth=False)
    return _within_limits(prob, X, R_ref)


def rebranch(prob: Problem, h: "Hypothesis", max_candidates, max_iter=40, free_lengths=True):
    """Step 3 again at the refined scale and lengths (§4.4's two depth solutions per segment).

    At the initial (minimum feasible) scale many foreshortened segments have ``dz`` near 0 and are never
    branched; after Step 4 the scale and lengths are the fitted ones, so the depth magnitudes and which
    segments are ambiguous are known far better.  The torso of ``h`` is kept; every limb is refitted under
    every sign choice of its segments (:func:`limb_options`), the best combinations refined.
    """
    prob2 = dataclasses.replace(prob, lengths0=h.lengths)
    x = h.x.copy()
    x[I_U] = 0.0
    # at the refined scale the hands and the head are worth branching too (their depth is known well enough)
    edges = [e for e in make_edges(prob2, h.scale, branch_minor=REBRANCH_MINOR) if e.branch or e.forced or e.dz == 0.0]
    if not any(e.branch and e.chain > 0 for e in edges):
        return []
    P = _pose(prob2, x[None], h.R_ref[None])[1][0]
    base = np.array([[e.forced * e.dz if e.forced else P[e.j, 2] - P[e.i, 2] for e in edges]])
    cand = limb_options(prob2, edges, x[None], h.R_ref[None], base, max_candidates=max_candidates,
                        max_iter=max_iter)
    keep = [e for e in edges if e.branch]
    X, cost = _fit_and_polish(prob2, cand.X, cand.R_ref, keep, free_lengths, max_iter)
    return describe(prob2, X, cand.R_ref, cost, cand.score)


def _within_limits(prob: Problem, X, R_ref):
    """Clip the angles onto the joint limits (the hinges allow a fraction of a degree past them)
    and return the parameters with their cost."""
    X = X.copy()
    X[:, I_THETA] = np.clip(X[:, I_THETA], prob.limits[:, 0], prob.limits[:, 1])
    r = residuals(prob, X, R_ref)
    return X, np.einsum("bm,bm->b", r, r)


def warm_solve(prob: Problem, x, R_ref, free_lengths=True, max_iter=30, flip_chain_edges=None):
    """Re-solve from a previous hypothesis (a dragged landmark, flipped segments).

    ``flip_chain_edges``: ``(edges, targets, chain)`` or a list of them (``api._flip_edges``): each chain is
    re-fitted to its depth targets first, the others held where they are.
    """
    X = np.asarray(x, dtype=float)[None, :]
    R = np.asarray(R_ref, dtype=float)[None]
    if isinstance(flip_chain_edges, tuple):
        flip_chain_edges = [flip_chain_edges]
    for edges, targets, chain in flip_chain_edges or ():
        # Re-fit the flipped segment's limb to its new depth targets, from where it is and from the
        # neutral start (the mirrored pose is often far from the current one), and keep the better.
        free = np.zeros(N_PARAMS, dtype=bool)
        free[I_THETA] = CHAIN_DOFS[chain]
        X2 = np.repeat(X, 2, axis=0)
        X2[1, I_THETA][CHAIN_DOFS[chain]] = start_vector(1.0, (0.0, 0.0))[I_THETA][CHAIN_DOFS[chain]]
        R2 = np.repeat(R, 2, axis=0)

        def fun(Z, lanes, free, edges=edges, targets=targets):
            return residuals(prob, Z, R2[lanes], edges, np.repeat(targets[None, :], len(lanes), axis=0), free=free)

        X2, c2 = levenberg_marquardt(fun, X2, free, max_iter=max_iter)
        X = X2[[int(np.argmin(c2))]]
    # Each clicked pair held to the depth sign it has (a drag does not flip a limb; the flip is done above).
    keep = [e for e in make_edges(prob, float(np.exp(X[0, I_LOGS]))) if e.branch]
    if flip_chain_edges:  # a limb moved far: Step 4 as the cold solve runs it
        X, cost = _fit_and_polish(prob, X, R, keep, free_lengths, max_iter)
    else:
        # A dragged point moves the fit a little: only the cold solve's final fit (least depth off), so that
        # re-solving an unchanged observation stays where the cold solve ended instead of drifting.
        polish = prob.flat_weight > 0
        X, cost = refine(prob, X, R, free_lengths=free_lengths, max_iter=max_iter, keep_signs=keep,
                         free_scale=POLISH_FREE_SCALE and bool(prob.parallel) if polish else True,
                         least_depth=not polish)
        X, cost = _within_limits(prob, X, R)
    return describe(prob, X, R, cost)[0]
