"""The objective of §4.3 as named residual blocks, batched over hypotheses ("lanes").

Under orthography the paper's point-to-line distance between a model site and the ray through its
click is the image distance divided by the scale, so the objective is the reprojection error in
pixels, ``sum_i |π(m_i) - m_i^p|^2`` (:class:`ImageBlock`, the camera of §3.3), subject to the
constraints of §4.3 as hinge residuals that are zero inside the feasible set: the joint limits
(:class:`LimitsBlock`), each length within ``length_sigmas`` standard deviations of its initial value
(:class:`LengthBoundsBlock`, the paper's ``l_j - σ_j <= l_j <= l_j + σ_j``) and each covering-set
ratio within its band (:class:`RatioBlock`).  A gauge (:class:`GaugeBlock`, ``mean(u) = 0``) pins the
one global length scale the image cannot see (it fixes only ``s L``).  Step 3 adds depth targets
(:class:`DepthTargetBlock`, §4.4); the rest are departures from the paper (``docs/solver.md``).

All residuals are zero at the true pose and lengths (up to the gauge) when the true lengths are
inside the bounds and the priors are off, so exact observations make the truth a zero-cost point.

Each block gives its value rows and, for the normal equations, its Jacobian over the free parameters:
dense rows ``(B, k, p)``, or diagonal rows (one parameter each: limits, bounds, diagonal priors) that go
straight onto the diagonal of ``J^T J``.  :class:`Objective` stacks the blocks in a fixed order and knows
each block's rows by name (:attr:`Objective.offsets`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kinematics import KINEMATICS as KIN, cross
from .layout import FIRST_OF_TYPE, LAYOUT
from .lm import LMResult, levenberg_marquardt
from .problem import Problem, root_rotation
from . import skeleton as sk

__all__ = ["Objective", "Rows", "STATURE_COEF"]

N_DOF, N_TYPES = LAYOUT.n_dof, LAYOUT.n_types
_FLIP_Y = np.array([1.0, -1.0])[:, None]            # (2, 1): image v grows down while camera y grows up
#: model_stature() as a linear form of the 22 lengths.
STATURE_COEF = np.array([sk.model_stature(np.eye(len(sk.SEGMENTS))[i]) for i in range(len(sk.SEGMENTS))])


@dataclass
class Rows:
    """One block's rows for a batch.

    ``r`` (B, k) are the value rows (their squares sum to the block's cost).  For the normal equations
    either ``J`` (B, k', p) over the free parameters, or ``diag = (slice of the parameter vector, d (B, k'))``
    for rows that each touch the one parameter they are named after.  ``r_normal`` (B, k') are the rows the
    Gauss-Newton model pairs with ``J`` or ``diag`` (the IRLS rows of a robust loss; default ``r``, k' = k); rows
    of ``r`` past the first k' have a zero Jacobian.
    """

    r: np.ndarray
    J: np.ndarray = None
    diag: tuple = None
    r_normal: np.ndarray = None


class JacobianPlan:
    """Index tables of one set of free parameters and sites, computed once per minimisation rather than
    at every objective call: the columns of the free parameters, which of them are root rotations, angles
    and log-lengths, the sites' positions and the angles' downstream-site mask."""

    def __init__(self, free, sites):
        free = np.asarray(free)
        self.nf = free.size
        self.col = -np.ones(LAYOUT.size, dtype=int)      # column of each parameter among the free ones
        self.col[free] = np.arange(self.nf)
        self.pose_cols = np.flatnonzero(free >= LAYOUT.pose_start)
        q = free[self.pose_cols] - LAYOUT.pose_start
        self.q = q
        self.S = np.unique(np.asarray(sites, dtype=int))
        self.pos = np.full(len(sk.SITES), -1)
        self.pos[self.S] = np.arange(self.S.size)
        self.qr = np.flatnonzero(q < 3)
        self.qa = np.flatnonzero((q >= 3) & (q < 3 + N_DOF))
        self.ql = np.flatnonzero(q >= 3 + N_DOF)
        self.q_root, self.q_dof, self.q_type = q[self.qr], q[self.qa] - 3, q[self.ql] - 3 - N_DOF
        # the (site, free angle) pairs where the angle moves the site (an eighth of them): only those are computed,
        # into the flat (|S| 3 |q|) layout of the sites' Jacobian
        ps, pa = np.nonzero(KIN.dof_moved[np.ix_(self.q_dof, self.S)].T)
        self.pair_site, self.pair_dof = self.S[ps], self.q_dof[pa]
        q = self.qa[pa]
        self.pair_flat = ((ps[:, None] * 3 + np.arange(3)[None, :]) * self.q.size + q[:, None]).ravel()
        # d(site)/d(log L_type): one product of the segment vectors with this 0/1 table
        self.length_table = KIN.length_table(self.q_type, self.S)


class Evaluation:
    """The model at a batch of parameter vectors, shared by every block of one objective call.

    With a :class:`JacobianPlan` (the free parameters and the sites the blocks ask about) it also holds
    the sites' Jacobian over the free pose parameters.
    """

    def __init__(self, prob: Problem, X, R_ref, lanes, plan=None):
        self.X, self.lanes, self.B = X, lanes, X.shape[0]
        self.s = LAYOUT.scale(X)
        self.u = X[:, LAYOUT.lengths]
        self.L = prob.lengths(X)
        self.theta = X[:, LAYOUT.theta]
        R0, root_axes = root_rotation(R_ref, X[:, LAYOUT.root])
        self.jac = plan is not None
        if not self.jac:
            self.P, self.R = KIN.evaluate_batch(self.L, self.theta, R0, jacobian=False)
            return
        self.P, self.R, axes, pivots = KIN.evaluate_batch(self.L, self.theta, R0)
        self.nf, self.col, self.pose_cols, self._pos = plan.nf, plan.col, plan.pose_cols, plan.pos
        self._G = self._site_jacobian(root_axes, axes, pivots, plan)

    def _site_jacobian(self, root_axes, axes, pivots, plan):
        """d(sites)/d(free pose parameters), shape (B, |S|, 3, |q|) for the plan's sites S (site-major, so that a
        block's rows are a plain slice of it).

        The pose parameters are [root rotation (3), angles (41), log-lengths (13)] (the parameter vector
        past the camera); only the free ones and the sites some block reads are computed: a rotation about
        world axis ``w`` through pivot ``c`` moves site ``p`` by ``w x (p - c)``, a log-length by the segment
        vectors on the site's chain (:class:`.kinematics.Kinematics`).
        """
        S = plan.S
        G = np.zeros((self.B, S.size, 3, plan.q.size))
        if not S.size:      # no site: a torso fit of clicks that are all on the limbs
            return G
        if plan.qr.size:
            G[..., plan.qr] = _cross_columns(root_axes[:, None, plan.q_root], self.P[:, S, None, :])
        if plan.pair_flat.size:
            k = plan.pair_dof
            w = cross(axes[:, k], self.P[:, plan.pair_site] - pivots[:, k])       # (B, pairs, 3)
            G.reshape(self.B, -1)[:, plan.pair_flat] = w.reshape(self.B, -1)
        if plan.ql.size:
            G[..., plan.ql] = KIN.log_length_columns(KIN.segment_vectors(self.L, self.R), plan.length_table, S.size)
        return G

    def pose_jacobian(self, sites, comp):
        """d(coordinate ``comp`` of ``sites``)/d(free pose parameters), shape (B, len(sites), |free pose|)."""
        return self._G[:, self._pos[sites], comp]

    def pose_jacobian_xyz(self, sites):
        """d(x, y, z of ``sites``)/d(free pose parameters), shape (B, len(sites), 3, |free pose|)."""
        return self._G[:, self._pos[sites]]

    def pose_jacobian_xy(self, sites):
        """d(x, y of ``sites``)/d(free pose parameters), shape (B, len(sites), 2, |free pose|)."""
        return self._G[:, self._pos[sites], :2]

    def length_rows(self, Ju):
        """Dense Jacobian (B, k, p) of rows that depend on the log-lengths only, from ``Ju`` (B, k, 13)."""
        J = np.zeros((self.B, Ju.shape[1], self.nf))
        cu = self.col[LAYOUT.lengths]
        m = cu >= 0
        J[:, :, cu[m]] = Ju[:, :, m]
        return J


def _cross_columns(w, d):
    """``w x d`` for broadcast 3-vectors ``w``, ``d`` (..., q, 3), laid out as (..., 3, q)."""
    shape = np.broadcast_shapes(w.shape, d.shape)
    out = np.empty(shape[:-2] + (3, shape[-2]))
    w0, w1, w2 = w[..., 0], w[..., 1], w[..., 2]
    d0, d1, d2 = d[..., 0], d[..., 1], d[..., 2]
    out[..., 0, :] = w1 * d2 - w2 * d1
    out[..., 1, :] = w2 * d0 - w0 * d2
    out[..., 2, :] = w0 * d1 - w1 * d0
    return out


# ---------------------------------------------------------------------------
# The blocks
# ---------------------------------------------------------------------------

def definition_weights(sites, click_sd: float) -> np.ndarray:
    """Per site, ``1 / sqrt(1 + (d / click_sd)^2)``: ``d`` its definition SD (:data:`.skeleton.SITE_DEFINITION_SD`,
    statures) against a click's, ``click_sd`` (statures); 1 for a joint centre.

    A site whose place varies between annotators and skeletons (the neck base, the waist) then pulls on the
    body as the uncertainty of its definition allows, not as hard as a joint centre.  Measured on the bench:
    docs/solver.md ("each click weighed by how well its site is defined").
    """
    d = np.array([sk.SITE_DEFINITION_SD.get(s, 0.0) for s in sites], float)
    return 1.0 / np.sqrt(1.0 + (d / click_sd) ** 2)


class ImageBlock:
    """Reprojection error of the clicked sites (§4.3 under §3.3's camera), 2 rows per site, pixels.

    With ``robust_px`` > 0 a Cauchy loss per site, ``c^2 log(1 + e^2/c^2)``: a mis-clicked site pulls with
    a bounded force.  The value rows carry ``sqrt(rho(z)/z)`` (their squares sum to the robust cost); the
    normal rows ``sqrt(rho'(z))`` (the IRLS Gauss-Newton model: ``g = rho' J^T r`` exactly, ``H`` without
    the loss's second-order term).
    """

    name = "image"

    def __init__(self, prob: Problem, site_mask=None):
        self.obs = prob.obs if site_mask is None else prob.obs[site_mask]
        self.uv = prob.uv if site_mask is None else prob.uv[site_mask]
        self.robust_px = prob.robust_px
        w = None if prob.site_weight is None else np.asarray(prob.site_weight, float)
        self.weight = w if w is None or site_mask is None else w[site_mask]
        self.size = 2 * len(self.obs)
        self.sites = self.obs
        self.camera = prob.camera

    def rows(self, ev: Evaluation) -> Rows:
        o, B = self.obs, ev.B
        cam = self.camera(ev.s, ev.X[:, LAYOUT.translation])
        r_img = cam.project(ev.P[:, o]) - self.uv[None]                 # (B, n, 2)
        if self.weight is not None:
            r_img = r_img * self.weight[None, :, None]
        wr = wg = None
        if self.robust_px > 0:
            c2 = self.robust_px ** 2
            z = np.einsum("bnk,bnk->bn", r_img, r_img) / c2
            wg = 1.0 / np.sqrt(1.0 + z)
            wr = np.where(z < 1e-8, 1.0, np.sqrt(np.log1p(z) / np.maximum(z, 1e-12)))
        r = (r_img if wr is None else r_img * wr[..., None]).reshape(B, -1)
        if not ev.jac:
            return Rows(r)
        # the camera's free columns come first in the free parameters, then the pose's (ev.pose_cols)
        c = ev.col
        Jc = np.zeros((B, len(o), 2, ev.nf - ev.pose_cols.size))
        if c[LAYOUT.log_scale] >= 0:
            Jc[:, :, :, c[LAYOUT.log_scale]] = cam.scale_jacobian(ev.P[:, o])
        dt = cam.translation_jacobian(ev.P[:, o]) if cam.perspective else 1.0
        if c[LAYOUT.tx] >= 0:
            Jc[:, :, 0, c[LAYOUT.tx]] = dt
        if c[LAYOUT.ty] >= 0:
            Jc[:, :, 1, c[LAYOUT.ty]] = dt
        if cam.perspective:   # d(u, v) = (d uv / d P) dP, depth included
            Jp = np.einsum("bnkc,bncq->bnkq", cam.point_jacobian(ev.P[:, o]), ev.pose_jacobian_xyz(o))
        else:                 # the camera is linear: d(u, v) = s (dx, -dy)
            Jp = (ev.s[:, None, None, None] * _FLIP_Y) * ev.pose_jacobian_xy(o)
        J = np.concatenate([Jc, Jp], axis=3)
        f = self.weight[None, :] if self.weight is not None else None     # per-site factor of the rows
        if wg is not None:
            f = wg if f is None else f * wg
        if f is not None:
            J *= f[:, :, None, None]
        if wg is None:
            return Rows(r, J.reshape(B, self.size, ev.nf))
        return Rows(r, J.reshape(B, self.size, ev.nf), r_normal=(r_img * wg[..., None]).reshape(B, -1))


class _PairDepthBlock:
    """Rows ``scale * s * (z_j - z_i) + const`` on pairs of sites (i, j): depth in pixels."""

    def __init__(self, name, ii, jj):
        self.name, self.ii, self.jj = name, np.asarray(ii, dtype=int), np.asarray(jj, dtype=int)
        self.size = len(self.ii)
        self.sites = np.concatenate([self.ii, self.jj])

    def depth(self, ev):
        return ev.P[:, self.jj, 2] - ev.P[:, self.ii, 2]

    def rows(self, ev: Evaluation) -> Rows:
        r, scale = self.values(ev)
        if not ev.jac:
            return Rows(r)
        J = np.zeros((ev.B, self.size, ev.nf))
        if ev.col[LAYOUT.log_scale] >= 0:
            J[:, :, ev.col[LAYOUT.log_scale]] = r
        dz = ev.pose_jacobian(self.jj, 2) - ev.pose_jacobian(self.ii, 2)
        J[:, :, ev.pose_cols] = (scale * ev.s[:, None])[:, :, None] * dz
        return Rows(r, J)


class DepthTargetBlock(_PairDepthBlock):
    """Step 3 (§4.4): each depth edge's depth difference at its signed target ``±dz`` (per lane)."""

    def __init__(self, prob: Problem, edges, targets):
        super().__init__("depth", [e.i for e in edges], [e.j for e in edges])
        self.weight, self.targets = prob.depth_weight, targets          # targets (B, E)

    def values(self, ev):
        w = self.weight
        r = w * ev.s[:, None] * (self.depth(ev) - self.targets[ev.lanes])
        return r, np.full((ev.B, self.size), w)


#: A segment whose depth the artist forced ends at least this far (statures) out of the image plane, its
#: distal end toward or away from the camera as asked: a hinge at 0 let least depth lay a flipped forearm flat
#: (within 1 degree of the image), which shows the artist nothing.  0.01 is 4 degrees on a forearm.
FORCED_MARGIN = 0.01


#: A depth-order hinge this close to its wall (statures; 0.04 px at a 400 px person) is on it.
ON_HINGE = 1e-4


class DepthOrderBlock(_PairDepthBlock):
    """Hinges that keep a pair's depth order: zero while ``sign (z_j - z_i) >= 0``.

    ``"forced"``: the segments whose depth the user forced; ``"signs"``: the depth order a hypothesis
    started with (it stays in its own depth-sign basin while refined; ``sign`` per lane, (B, K)).
    """

    def __init__(self, name, ii, jj, sign, weight, per_lane, margin=0.0):
        super().__init__(name, ii, jj)
        self.sign, self.weight, self.per_lane, self.margin = sign, weight, per_lane, margin

    def values(self, ev):
        sg = self.sign[ev.lanes] if self.per_lane else self.sign[None]
        w = self.weight
        val = sg * self.depth(ev) - self.margin
        # on the hinge counts as active for the Jacobian, as _on_or_past does for the limits: least depth leaves
        # pairs on it, and a zero row let the Gauss-Newton step walk through (a warm drag's four live steps were
        # all rejected, the wrist stayed where it was)
        return np.where(val <= 0, w * ev.s[:, None] * val, 0.0), (val <= ON_HINGE) * w * sg


class LeastDepthBlock(_PairDepthBlock):
    """Least depth (beyond the paper): the depth extent of rigid pairs in pixels, weighted per pair
    (Taylor's minimum scale made soft; the segments marked parallel held in the image plane)."""

    def __init__(self, ii, jj, weights):
        super().__init__("least_depth", ii, jj)
        self.weights = weights

    def values(self, ev):
        r = self.weights[None] * ev.s[:, None] * self.depth(ev)
        return r, np.broadcast_to(self.weights[None], (ev.B, self.size))


def _on_or_past(x, lo, hi):
    """A hinge's Jacobian mask: on its bound counts as active.  A value clipped onto a bound (the angles after
    each solve) otherwise has a zero row, the Gauss-Newton step walks through the wall, and LM rejects steps
    until the damping is large (six rejections in a row on a warm drag)."""
    return (x <= lo) | (x >= hi)


class LimitsBlock:
    """Joint limits (§4.3, constraint class 1): a hinge per angle, zero inside [lower, upper]."""

    name = "limits"
    sites = ()

    def __init__(self, prob: Problem):
        self.limits, self.weight, self.size = prob.limits, prob.limit_weight, N_DOF

    def rows(self, ev):
        th = ev.theta
        viol = th - np.clip(th, self.limits[:, 0], self.limits[:, 1])
        return Rows(self.weight * viol, diag=(LAYOUT.theta, self.weight * _on_or_past(th, self.limits[:, 0],
                                                                                      self.limits[:, 1])))


class LengthBoundsBlock:
    """Length bounds (§4.3, ``l_j - σ_j <= l_j <= l_j + σ_j``): a hinge on the log length of each type."""

    name = "length_bounds"
    sites = ()

    def __init__(self, prob: Problem):
        self.log_type0, self.bounds, self.weight, self.size = prob.log_type0, prob.log_bounds, prob.length_weight, N_TYPES

    def rows(self, ev):
        logL = self.log_type0[None, :] + ev.u
        viol = logL - np.clip(logL, self.bounds[:, 0], self.bounds[:, 1])
        return Rows(self.weight * viol, diag=(LAYOUT.lengths, self.weight * _on_or_past(logL, self.bounds[:, 0],
                                                                                         self.bounds[:, 1])))


class PosePriorBlock:
    """The learned pose prior's pull (beyond the paper): rows ``fit * L_k^T (θ - μ_k)`` of the mixture's
    most likely component (:meth:`.priors.PosePrior.residuals`); diagonal rows when the covariances are."""

    name = "pose_prior"
    sites = ()

    def __init__(self, prior, fit):
        self.prior, self.fit, self.size = prior, fit, N_DOF + 1
        self.c_min = float(prior.const.min())

    def rows(self, ev):
        r_p, J_p, const = self.prior.residuals(ev.theta)
        r_p = self.fit * r_p
        # the last row, fit sqrt(2 (c_k - c_min)), makes the squares sum to fit^2 2 (nll_k - c_min), continuous
        # where the best component changes (without it the cost jumps there and LM rejects the steps across);
        # its Jacobian is zero, so the Gauss-Newton model pairs only the first N_DOF rows (r_normal)
        r = np.concatenate([r_p, self.fit * np.sqrt(2.0 * (const - self.c_min))[:, None]], axis=1)
        if not ev.jac:
            return Rows(r)
        if self.prior.diagonal:
            return Rows(r, diag=(LAYOUT.theta, self.fit * np.einsum("bii->bi", J_p)), r_normal=r_p)
        J = np.zeros((ev.B, N_DOF, ev.nf))
        ct = ev.col[LAYOUT.theta]
        m = ct >= 0
        J[:, :, ct[m]] = self.fit * J_p[:, :, m]
        return Rows(r, J, r_normal=r_p)


class AnglePriorBlock:
    """A quadratic pull ``w (θ - c)`` of the angles (Step 3's torso tie-breaker), diagonal."""

    name = "angle_prior"
    sites = ()

    def __init__(self, weights, centre):
        self.weights, self.centre, self.size = weights, centre, N_DOF

    def rows(self, ev):
        r = self.weights[None] * (ev.theta - self.centre[None])
        return Rows(r, diag=(LAYOUT.theta, np.broadcast_to(self.weights, (ev.B, N_DOF))))


class AnchorBlock:
    """A drag's re-solve held near the depths it starts from (beyond the paper): rows ``w (z(x) - z0)``, every
    site's change of depth weighted per site (pixels of cost per model unit).

    The cold answer lies in a flat valley of lengths against depth; without this pull a re-solve of clicks the
    artist barely moved walked along it and the rig jumped.  Only depth is held: in the image the clicks hold
    the sites, and a pull there too kept a dragged wrist from its click (docs/solver.md, "a drag stays where
    it starts").
    """

    name = "anchor"

    def __init__(self, z0, w):
        self.z0, self.w = z0, w
        self.sites = np.arange(len(sk.SITES))
        self.size = len(sk.SITES)

    def rows(self, ev):
        r = self.w * (ev.P[:, :, 2] - self.z0[ev.lanes])
        if not ev.jac:
            return Rows(r)
        J = np.zeros((ev.B, self.size, ev.nf))
        J[:, :, ev.pose_cols] = self.w[:, None] * ev.pose_jacobian(self.sites, 2)
        return Rows(r, J)


class GaugeBlock:
    """The gauge ``mean(u) = 0``: the image fixes only ``s L``, so one global length scale is pinned."""

    name = "gauge"
    sites = ()
    size = 1

    def __init__(self, prob: Problem):
        self.weight = prob.gauge_weight

    def rows(self, ev):
        r = self.weight * ev.u.mean(axis=1, keepdims=True)
        if not ev.jac:
            return Rows(r)
        return Rows(r, ev.length_rows(np.full((ev.B, 1, N_TYPES), self.weight / N_TYPES)))


class RatioBlock:
    """Covering-set ratios (§3.5, §4.3 constraint class 3): a hinge on each ``log(num / den)`` band."""

    name = "ratios"
    sites = ()

    def __init__(self, prob: Problem):
        self.weight, self.size = prob.ratio_weight, len(prob.ratios)
        n_seg = len(sk.SEGMENTS)
        # numerator and denominator of every ratio as 0/1 rows over the segments: one product for all
        self.num = np.zeros((self.size, n_seg))
        self.den = np.zeros((self.size, n_seg))
        for k, (num, den, _, _) in enumerate(prob.ratios):
            self.num[k, num] = 1.0
            self.den[k, den] = 1.0
        self.lo = np.array([r[2] for r in prob.ratios], dtype=float)
        self.hi = np.array([r[3] for r in prob.ratios], dtype=float)

    def rows(self, ev):
        L = ev.L
        Ln, Ld = L @ self.num.T, L @ self.den.T                         # (B, K)
        lr = np.log(Ln) - np.log(Ld)
        v = lr - np.clip(lr, self.lo, self.hi)
        r = self.weight * v
        if not ev.jac:
            return Rows(r)
        # d lr / d u_t = sum_{seg in num of type t} L_seg / Ln - (same for den)
        T = KIN.type_matrix.T                                           # (22, 13)
        dn = ((L[:, None, :] * self.num[None]) / Ln[..., None]) @ T
        dd = ((L[:, None, :] * self.den[None]) / Ld[..., None]) @ T
        Ju = (self.weight * _on_or_past(lr, self.lo, self.hi))[..., None] * (dn - dd)
        return Rows(r, ev.length_rows(Ju))


class ProportionBlock:
    """Population prior on proportions (beyond the paper): Mahalanobis rows of ``log(L_type / stature)``."""

    name = "proportions"
    sites = ()

    def __init__(self, prob: Problem):
        self.mean, self.W, self.weight = prob.proportion_mean, prob.proportion_whiten, prob.proportion_weight
        self.size = self.W.shape[0]

    def rows(self, ev):
        L = ev.L
        c = STATURE_COEF[None, :] * L                                   # (B, 22)
        S = c.sum(axis=1)
        rel = np.log(L[:, FIRST_OF_TYPE]) - np.log(S)[:, None]
        w = self.weight
        r = w * (rel - self.mean[None]) @ self.W.T
        if not ev.jac:
            return Rows(r)
        drel = np.eye(N_TYPES)[None] - ((c @ KIN.type_matrix.T) / S[:, None])[:, None, :]   # (B, 13, 13)
        return Rows(r, ev.length_rows(w * np.einsum("ij,bjk->bik", self.W, drel)))


# ---------------------------------------------------------------------------
# The objective
# ---------------------------------------------------------------------------

class Objective:
    """The sum of squares of named residual blocks, batched over lanes; all rows in pixels.

    Blocks, always in this order (those not asked for are absent): ``image``, ``depth`` (Step 3's
    targets), ``forced``, ``limits``, ``length_bounds``, ``pose_prior`` or ``angle_prior``, ``gauge``,
    ``ratios``, ``signs``, ``least_depth``, ``proportions``, ``anchor``.

    Parameters
    ----------
    prob : Problem
    R_ref : ndarray, shape (B, 3, 3)
        Reference rotation of each lane.
    edges, targets : list of Edge, ndarray (B, len(edges)), optional
        Step 3's depth edges and their signed targets per lane.
    site_mask : ndarray of bool, shape (n,), optional
        Clicked sites whose image rows are used (default all).
    pose_prior : (PosePrior, float), optional
        The learned prior and its pull in pixels per standard deviation.
    angle_prior : (ndarray (41,), ndarray (41,)), optional
        Weights and centre of a quadratic pull of the angles.
    signs : (ndarray (K,) of int, ndarray (K,) of int, ndarray (B, K)), optional
        Site pairs ``(i, j)`` and the depth sign each lane keeps on them.
    flat : (ndarray (k,) of int, ndarray (k,) of int, ndarray (k,)), optional
        Site pairs and weights of least depth.
    anchor : (ndarray (B, 25), ndarray (25,)), optional
        The depths each lane's sites start at and each site's weight of the pull back to them (a drag's re-solve).

    Calling ``objective(X, lanes, free)`` is the protocol of :func:`.lm.levenberg_marquardt`.
    """

    def __init__(self, prob: Problem, R_ref, edges=(), targets=None, site_mask=None, pose_prior=None,
                 angle_prior=None, signs=None, flat=None, anchor=None):
        self.prob, self.R_ref = prob, R_ref
        b = [ImageBlock(prob, site_mask)]
        if len(edges):
            b.append(DepthTargetBlock(prob, edges, targets))
        if prob.forced_pairs:
            fp = prob.forced_pairs
            b.append(DepthOrderBlock("forced", [x[0] for x in fp], [x[1] for x in fp],
                                     np.array([x[2] for x in fp], dtype=float), prob.forced_weight, per_lane=False,
                                     margin=FORCED_MARGIN))
        b += [LimitsBlock(prob), LengthBoundsBlock(prob)]
        if pose_prior is not None:
            b.append(PosePriorBlock(*pose_prior))
        elif angle_prior is not None:
            b.append(AnglePriorBlock(*angle_prior))
        b.append(GaugeBlock(prob))
        if prob.ratios:
            b.append(RatioBlock(prob))
        if signs is not None:
            b.append(DepthOrderBlock("signs", signs[0], signs[1], signs[2], prob.forced_weight, per_lane=True))
        if flat is not None:
            b.append(LeastDepthBlock(*flat))
        if prob.proportion_weight > 0 and prob.proportion_whiten is not None:
            b.append(ProportionBlock(prob))
        if anchor is not None:
            b.append(AnchorBlock(*anchor))
        self.blocks = b
        self.offsets, k = {}, 0
        for blk in b:
            self.offsets[blk.name] = slice(k, k + blk.size)
            k += blk.size
        self.size = k
        self._sites = np.concatenate([np.asarray(blk.sites, dtype=int) for blk in b])
        self._plan_key = self._plan_value = None

    def block(self, r, name):
        """The rows (B, k) of block ``name`` in stacked residuals ``r`` (B, size)."""
        return r[:, self.offsets[name]]

    def _plan(self, free):
        key = np.asarray(free).tobytes()
        if self._plan_key != key:
            self._plan_key, self._plan_value = key, JacobianPlan(free, self._sites)
        return self._plan_value

    def _evaluate(self, X, lanes, free):
        lanes = np.arange(X.shape[0]) if lanes is None else lanes
        ev = Evaluation(self.prob, X, self.R_ref[lanes], lanes, None if free is None else self._plan(free))
        return ev, [blk.rows(ev) for blk in self.blocks]

    def residuals(self, X, lanes=None):
        """Stacked value rows, shape (B, size), for parameter vectors ``X`` (B, size) of lanes ``lanes``."""
        _, rows = self._evaluate(X, lanes, None)
        return np.concatenate([rw.r for rw in rows], axis=1)

    def normal_equations(self, X, lanes, free):
        """Residuals and the Gauss-Newton normal equations over the free parameters.

        Returns
        -------
        r : ndarray, shape (B, size)
        H, g : ndarray, shape (B, p, p) and (B, p)
            ``J^T J`` and ``J^T r`` (p = len(free)).  The rows that touch one parameter each (limits,
            bounds, diagonal priors) go straight onto the diagonal.
        """
        ev, rows = self._evaluate(X, lanes, free)
        nf = ev.nf
        hdiag = np.zeros((ev.B, nf))
        gdiag = np.zeros((ev.B, nf))
        dense_r, dense_J = [], []
        for rw in rows:
            if rw.diag is None:
                dense_r.append(rw.r if rw.r_normal is None else rw.r_normal)
                dense_J.append(rw.J)
                continue
            sl, d = rw.diag
            c = ev.col[sl]
            m = c >= 0
            if m.any():
                rn = rw.r if rw.r_normal is None else rw.r_normal
                hdiag[:, c[m]] += d[:, m] ** 2
                gdiag[:, c[m]] += d[:, m] * rn[:, m]
        Jd = np.concatenate(dense_J, axis=1)
        rd = np.concatenate(dense_r, axis=1)
        Jt = Jd.transpose(0, 2, 1)
        H = np.matmul(Jt, Jd)
        H[:, np.arange(nf), np.arange(nf)] += hdiag
        g = np.matmul(Jt, rd[..., None])[..., 0] + gdiag
        return np.concatenate([rw.r for rw in rows], axis=1), H, g

    def jacobians(self, X, lanes=None):
        """Every block's value rows and its Jacobian over the whole parameter vector (for checks).

        Returns
        -------
        dict
            name -> ``(r (B, k), J (B, k, size))``; a diagonal block's ``J`` is spread onto its parameters.
        """
        ev, rows = self._evaluate(X, lanes, np.arange(LAYOUT.size))
        out = {}
        for blk, rw in zip(self.blocks, rows):
            # rows past the Gauss-Newton ones (r_normal) have a zero Jacobian
            J = np.zeros((ev.B, blk.size, LAYOUT.size))
            if rw.diag is not None:
                sl, d = rw.diag
                idx = np.arange(LAYOUT.size)[sl]
                J[:, np.arange(idx.size), idx] = d
            else:
                J[:, :rw.J.shape[1]] = rw.J
            out[blk.name] = (rw.r, J)
        return out

    def __call__(self, X, lanes, free):
        return self.residuals(X, lanes) if free is None else self.normal_equations(X, lanes, free)

    def minimise(self, X, free, max_iter=40, tol=1e-4) -> LMResult:
        """:func:`.lm.levenberg_marquardt` from ``X`` (B, size) over the ``free`` mask (size,); every
        rotation (root and angles) changes by at most 0.5 rad per step."""
        return levenberg_marquardt(self, X, free, max_iter=max_iter, tol=tol, step_limited=LAYOUT.rotations)
