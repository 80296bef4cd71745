"""Step 3 of Algorithm 2 (§4.4): initial pose estimates, without enumerating 2^n depth choices.

For each pair of clicked sites on one rigid body (e.g. the ends of a segment), the depth difference is
``±sqrt(D^2 - (d/s)^2)``, D the 3D distance, d the image distance: the two intersections of the ray
with the sphere of §4.4 (:func:`make_edges`).  The body is a tree (§3.2), so the sign choices of
different limbs are independent given the torso: we enumerate the torso's choices, seeded by a Kabsch
fit of the rest torso (:func:`torso_hypotheses`), fit each torso (phase A of :func:`initial_poses`),
and for each limb all 2^k choices of its own k segments, all at once in one batch ("lanes"); each lane
is fitted to its depth targets within the joint limits (an infeasible choice keeps a large residual:
this is §4.4's pruning), every limb option is scored separately, and the best options of each limb
are combined into whole-body candidates (:func:`limb_options`).  The work grows as torso seeds x 2^k
for the longest limb, not as 2^n for all n segments.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from . import skeleton as sk
from .camera import ScaledOrthographic, kabsch
from .kinematics import rotation_matrix
from .layout import LAYOUT
from .objective import Objective
from .priors import load_pose_prior
from .problem import Problem, pose

__all__ = ["Edge", "Candidates", "make_edges", "initial_scale", "initial_translation", "start_vector",
           "torso_hypotheses", "initial_poses", "limb_options", "CHAIN_DOFS", "N_CHAINS", "STEP3_ITER"]

#: LM iterations of each Step-3 fit (torsos, limb lanes).  Fewer were tried for speed: 15 here, 8 in the
#: polish and 20 in Step 4 kept the real-motion bench within noise (400 trials: top-1 paired median change
#: -0.02..+0.02 points in all four groups) but exact synthetic clicks of uniform poses then fitted to 3.0 px
#: median instead of 0.6 and their best-of-K rose from 4.2 to 6.9 % of stature
#: (tests/test_estimator.py::test_exact_projections...), so the budgets stay.
STEP3_ITER = 30

_SITE = {s: i for i, s in enumerate(sk.SITES)}
_DOF = {d: i for i, d in enumerate(sk.DOF_IDS)}
N_CHAINS = len(sk.CHAINS)
TORSO = sk.CHAINS.index("torso")

#: Weight (px^2 per squared standard deviation) of the pose prior when ranking: it only orders
#: hypotheses that fit about equally well, it never pulls a fitted pose.  Step 3 weighs a limb option's
#: naturalness with it too.
POSE_PRIOR_WEIGHT = 2.0
#: Bodies whose depth signs Step 3 does not branch: hands and eyes are short and rarely decide a pose,
#: so they follow their limb's fit instead of doubling the number of options.
MINOR_BODIES = ("LHD", "RHD", "HD")
#: Segments long enough to measure the scale on (a few pixels of click noise on a hand or an eye
#: would move a ratio by several percent).
SCALE_SEGMENTS = ("UT", "LC", "RC", "LUA", "RUA", "LLA", "RLA", "LUL", "RUL", "LLL", "RLL", "NK", "LF", "RF")
# Starting angles that keep hinge joints off their singular straight position.
_START = {"le.flexion": 0.35, "re.flexion": 0.35, "lk.flexion": 0.25, "rk.flexion": 0.25}

#: CHAIN_DOFS[c, k]: DOF k belongs to a joint of chain c (:func:`.skeleton.joint_chain`).
CHAIN_DOFS = np.array([[sk.joint_chain(d.joint) == c for d in sk.DOFS] for c in range(N_CHAINS)])
#: Length types of the torso chain (phase A may adjust them).
TORSO_TYPES = np.array([any(sk.segment(seg).chain == "torso" for seg in segs) for _, segs in sk.LENGTH_TYPES])
#: Sites of the torso's rigid bodies, treated as one rigid body when seeding the global rotation.
TORSO_SEED_SITES = tuple(dict.fromkeys(x for b in sk.RIGID_BODIES if b.chain == TORSO for x in b.sites))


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
class Candidates:
    X: np.ndarray          # (M, size) parameter vectors
    R_ref: np.ndarray      # (M, 3, 3)
    score: np.ndarray      # (M,) initial-pose stage cost
    lanes: dict = None     # the initial-pose batch, for diagnostics


def make_edges(prob: Problem, s, branch_ratio=0.08, branch_minor=False):
    """Depth edges between consecutive clicked sites of each rigid body (§4.4's two solutions per segment).

    Parameters
    ----------
    s : float
        Scale (pixels per model unit): ``dz = sqrt(D^2 - (d/s)^2)``.
    branch_ratio : float
        A pair branches (both signs tried) when ``dz > branch_ratio D``.
    branch_minor : bool
        Branch the :data:`MINOR_BODIES` too.

    Returns
    -------
    list of Edge
        In the order of :data:`.skeleton.RIGID_BODIES`.
    """
    edges = []
    for body, a, b, D, d in prob.clicked_pairs:
        d = d / s
        dz = math.sqrt(max(D * D - d * d, 0.0))
        is_segment = sk.segment_sites(body.id) == (a, b)
        parallel = is_segment and body.id in prob.parallel   # the mark is about the segment only
        forced = prob.forced.get(body.id, 0) if is_segment else 0
        minor = body.id in MINOR_BODIES and not branch_minor
        edges.append(Edge(_SITE[a], _SITE[b], body.chain, body.id, 0.0 if parallel else dz,
                          branch=(not parallel and not minor and forced == 0 and dz > branch_ratio * D),
                          forced=forced, parallel=parallel))
    return edges


def initial_scale(prob: Problem, parallel_segments):
    """Scale s (pixels per model unit) before the minimisation.

    From the long segments marked parallel (Proposition 3.1: their image length is s L): sum of image
    lengths over sum of model lengths, which weighs each by its length.  Never far below the smallest
    scale at which every long clicked segment fits (Taylor 2000), or most depth solutions would be
    imaginary.

    Returns
    -------
    s, s_min : float
    """
    clicked = {n: prob.uv[k] for k, n in enumerate(prob.sites)}
    rest = prob.rest0
    fit_scales, h_par, L_par = [], 0.0, 0.0
    for seg in SCALE_SEGMENTS:
        a, b = sk.segment_sites(seg)
        if a not in clicked or b not in clicked:
            continue
        D = float(np.linalg.norm(rest[_SITE[b]] - rest[_SITE[a]]))
        h = float(np.linalg.norm(clicked[b] - clicked[a]))
        fit_scales.append(h / D)
        if seg in parallel_segments:
            h_par += h
            L_par += D
    if not fit_scales:   # no long segment clicked: any rigid pair will do
        fit_scales = [d / D for _, a, b, D, d in prob.clicked_pairs if D > 0]
    # The initial lengths are only estimates (a few % per segment), so the bound is taken from the
    # second-largest ratio with 8 % slack rather than from the single largest.
    fit_scales.sort()
    s_min = 0.92 * (fit_scales[-2] if len(fit_scales) > 1 else fit_scales[-1]) if fit_scales else 1.0
    if L_par > 0:
        return max(h_par / L_par, s_min), s_min
    return s_min, s_min


def initial_translation(prob: Problem):
    """Pixel of the waist: clicked, else midway between the hips, else the clicks' centroid, shape (2,)."""
    clicked = {n: prob.uv[k] for k, n in enumerate(prob.sites)}
    if "wt" in clicked:
        return clicked["wt"].copy()
    if "lh" in clicked and "rh" in clicked:
        return 0.5 * (clicked["lh"] + clicked["rh"])
    return prob.uv.mean(axis=0)


def start_vector(s, t):
    """The parameter vector Step 3 starts every lane from: scale ``s``, translation ``t``, rest pose
    with the elbows and knees slightly bent (hinges off their singular straight position)."""
    theta = np.zeros(LAYOUT.n_dof)
    for d, v in _START.items():
        theta[_DOF[d]] = v
    return LAYOUT.vector(s, t, theta=theta)


def _yaw(deg):
    return rotation_matrix(np.array([[0, 1.0, 0]]), np.array([math.radians(deg)]))[0]


def _torso_depths(edges, torso, tg, first):
    """Depths of the torso's sites by walking its edges (targets ``tg``) from site ``first`` (depth 0)."""
    z = {first: 0.0}
    for _ in range(len(torso)):
        for k in torso:
            a, b = sk.SITES[edges[k].i], sk.SITES[edges[k].j]
            if a in z and b not in z:
                z[b] = z[a] + tg[k]
            elif b in z and a not in z:
                z[a] = z[b] - tg[k]
    return z


def torso_hypotheses(prob: Problem, s, t, edges):
    """Global-rotation seeds and torso depth targets, one per sign choice (§4.4 on the torso).

    Every sign combination of the torso's branching edges gives 3D torso points (image x, y and the
    accumulated depths); a Kabsch fit of the rest torso to them seeds the global rotation.  Without
    three usable torso points, eight yaws are tried for each combination instead.

    Returns
    -------
    seeds : list of ndarray (3, 3)
    targets : ndarray, shape (len(seeds), len(edges))
        Signed depth targets (the forced edges' and the torso's; zero elsewhere).
    """
    rest = prob.rest0
    xy = ScaledOrthographic(s, t).unproject(prob.uv)
    idx = {n: k for k, n in enumerate(prob.sites)}
    torso = [k for k, e in enumerate(edges) if e.chain == TORSO]
    branching = [k for k in torso if edges[k].branch]
    names = [n for n in TORSO_SEED_SITES if n in idx]
    seeds, targets = [], []
    for signs in itertools.product((1.0, -1.0), repeat=len(branching)):
        tg = np.array([e.forced * e.dz if e.forced else 0.0 for e in edges])
        for sg, k in zip(signs, branching):
            tg[k] = sg * edges[k].dz
        z = _torso_depths(edges, torso, tg, names[0]) if names else {}
        pts = [n for n in names if n in z]
        Rs = []
        if len(pts) >= 3:
            A = np.array([rest[_SITE[n]] for n in pts])
            Q = np.array([[*xy[idx[n]], z[n]] for n in pts])
            if np.linalg.matrix_rank(Q[:, :2] - Q[:, :2].mean(0), tol=1e-3) >= 2:
                Rs = [kabsch(A, Q)[0]]
        if not Rs:
            Rs = [_yaw(a) for a in (0, 180, 90, -90, 45, -45, 135, -135)]
        for R in Rs:
            seeds.append(R)
            targets.append(tg)
    return seeds, np.array(targets)


def initial_poses(prob: Problem, s, t, max_candidates=12, max_seeds=3, max_iter=STEP3_ITER, torso_prior=1.0,
                  free_torso_lengths=True):
    """Step 3 (§4.4): whole-body starting poses, best first.

    Phase A fits the torso (global rotation, waist) to the torso's clicks and depth targets, once per
    seed (:func:`fit_torsos`).  Phase B fixes the torso and fits every limb under every sign choice of
    its segments (:func:`limb_options`).

    Parameters
    ----------
    s : float
        Initial scale (:func:`initial_scale`).
    t : ndarray, shape (2,)
        Initial translation (:func:`initial_translation`).

    Returns
    -------
    Candidates
    """
    # Depth targets: the torso's, the limbs' branching segments, and the ones whose depth is known
    # (marked parallel: zero; forced by the user).  A short segment with an unknown sign gets none.
    edges = [e for e in make_edges(prob, s) if e.branch or e.forced or e.dz == 0.0]
    seeds, base_targets = torso_hypotheses(prob, s, t, edges)
    # Step 3 judges depth choices by the clicks, the limits and the initial lengths alone; the
    # population prior on proportions belongs to Step 4.
    prob = dataclasses.replace(prob, proportion_weight=0.0)
    RA = np.array(seeds)
    XA, costA = fit_torsos(prob, s, t, edges, RA, base_targets, max_iter, torso_prior, free_torso_lengths)
    keep = _distinct_torsos(prob, XA, costA, RA, max_seeds)
    XA, costA, RA, base_targets = XA[keep], costA[keep], RA[keep], base_targets[keep]
    cand = limb_options(prob, edges, XA, RA, base_targets, max_candidates=max_candidates, max_iter=max_iter)
    cand.lanes.update(XA=XA, costA=costA)
    return cand


def fit_torsos(prob: Problem, s, t, edges, RA, base_targets, max_iter=STEP3_ITER, torso_prior=1.0,
               free_torso_lengths=True):
    """Phase A of Step 3: the torso of every seed fitted to the torso's clicks and depth targets.

    Free: the translation, the global rotation and the torso chain's angles (and, with
    ``free_torso_lengths``, the scale and the torso's length types).

    Returns
    -------
    XA : ndarray, shape (S, size)
    costA : ndarray, shape (S,)
    """
    S = len(RA)
    root_edges = [k for k, e in enumerate(edges) if e.chain == TORSO]
    XA = np.tile(start_vector(s, t), (S, 1))
    freeA = LAYOUT.mask("translation", "root")
    freeA[LAYOUT.theta] = CHAIN_DOFS[TORSO]
    if free_torso_lengths:
        # The initial lengths can be several % off; let the torso's own lengths and the scale adjust
        # (within the bounds and the population prior) so its fit judges the depth choices, not them.
        freeA[LAYOUT.log_scale] = True
        freeA[LAYOUT.lengths] = TORSO_TYPES
    # a weak pull of the waist and clavicles toward neutral: it only breaks ties between seeds
    pw = np.where(CHAIN_DOFS[TORSO], torso_prior, 0.0)
    objA = Objective(prob, RA, [edges[k] for k in root_edges], base_targets[:, root_edges],
                     site_mask=prob.site_chain == TORSO, angle_prior=(pw, np.zeros(LAYOUT.n_dof)))
    res = objA.minimise(XA, freeA, max_iter=max_iter)
    return res.x, res.cost


def _distinct_torsos(prob: Problem, XA, costA, RA, max_seeds):
    """Indices of the torso fits that explain the torso (a few; a mirrored torso can fit as well)."""
    order = np.argsort(costA)
    PA = pose(prob, XA, RA)[1]
    keep = []
    for k in order:
        if costA[k] > 4.0 * costA[order[0]] + 50.0 or len(keep) >= max_seeds:
            break
        if all(np.abs(PA[k] - PA[m]).max() > 0.01 for m in keep):   # distinct torso poses only
            keep.append(k)
    return keep


def _limb_lanes(edges, base_targets, S):
    """Lane layout of phase B: lane b of a torso gives limb c its option ``b mod 2^k_c``.

    At most three branching segments per limb (8 options), the deepest ones; others keep no target.

    Returns
    -------
    n_opt : list of int
        Options of each chain (the torso's is 1).
    lane_option : ndarray of int, shape (S C, N_CHAINS)
    targets : ndarray, shape (S C, len(edges))
    """
    branch = [sorted([k for k, e in enumerate(edges) if e.chain == c and e.branch],
                     key=lambda k: -edges[k].dz)[:3] for c in range(N_CHAINS)]
    n_opt = [1] + [2 ** len(branch[c]) for c in range(1, N_CHAINS)]
    C = max(n_opt)
    B = S * C
    targets = np.repeat(base_targets, C, axis=0)
    lane_option = np.zeros((B, N_CHAINS), dtype=int)
    for c in range(1, N_CHAINS):
        opts = (np.arange(B) % C) % n_opt[c]
        lane_option[:, c] = opts
        for bit, k in enumerate(branch[c]):
            targets[:, k] = np.where((opts >> bit) & 1, -1.0, 1.0) * edges[k].dz
    return n_opt, lane_option, targets


def _chain_costs(prob: Problem, objB: Objective, XB, edges):
    """Each lane's cost per chain (B, N_CHAINS): its sites' image rows, its depth rows, its joints' limit
    rows and (limbs only) twice the pose prior's weight times the limb's negative log-density."""
    r = objB.residuals(XB)
    B = XB.shape[0]
    r_img = objB.block(r, "image").reshape(B, len(prob.obs), 2)
    r_edge = objB.block(r, "depth") if edges else None
    r_lim = objB.block(r, "limits")
    chain_cost = np.zeros((B, N_CHAINS))
    for c in range(N_CHAINS):
        chain_cost[:, c] = (r_img[:, prob.site_chain == c] ** 2).sum(axis=(1, 2))
        ks = [k for k, e in enumerate(edges) if e.chain == c]
        if ks:
            chain_cost[:, c] += (r_edge[:, ks] ** 2).sum(axis=1)
        chain_cost[:, c] += (r_lim[:, CHAIN_DOFS[c]] ** 2).sum(axis=1)
    # which options of a limb go forward also weighs how natural they are (pose prior, ranking only)
    for c in range(1, N_CHAINS):
        chain_cost[:, c] += POSE_PRIOR_WEIGHT * 2.0 * _chain_prior(c).nll(XB[:, LAYOUT.theta][:, CHAIN_DOFS[c]])
    return chain_cost


def limb_options(prob: Problem, edges, XA, RA, base_targets, max_candidates=12, max_iter=STEP3_ITER, per_limb=3):
    """Phase B of Step 3: with each torso fixed, every limb under every sign choice of its segments.

    Lane b of a torso gives limb c its option ``b mod 2^k_c`` (k_c <= 3 deepest branching segments), so
    one batch of ``max_c 2^k_c`` lanes per torso scores every option of every limb at once (the limbs do
    not interact once the torso is fixed).  Whole-body candidates combine, per torso, the ``per_limb``
    best options of each limb, best total first.

    Parameters
    ----------
    edges : list of Edge
        Depth edges (with their magnitudes dz at the scale of ``XA``).
    XA : ndarray, shape (S, size)
        Fitted torsos (their limbs are refitted).
    RA : ndarray, shape (S, 3, 3)
    base_targets : ndarray, shape (S, len(edges))
        Signed depth targets of the edges that do not branch.

    Returns
    -------
    Candidates
    """
    S = XA.shape[0]
    n_opt, lane_option, targets = _limb_lanes(edges, base_targets, S)
    C = max(n_opt)
    RB = np.repeat(RA, C, axis=0)
    XB = np.repeat(XA, C, axis=0)
    freeB = np.zeros(LAYOUT.size, dtype=bool)
    freeB[LAYOUT.theta] = CHAIN_DOFS[1:].any(axis=0)
    objB = Objective(prob, RB, edges, targets)
    XB = objB.minimise(XB, freeB, max_iter=max_iter).x
    chain_cost = _chain_costs(prob, objB, XB, edges)
    cands = _combine_options(chain_cost, lane_option, n_opt, S, C, per_limb)[:max_candidates]
    Xc = np.empty((len(cands), LAYOUT.size))
    Rc = np.empty((len(cands), 3, 3))
    score = np.empty(len(cands))
    for m, (total, si, combo) in enumerate(cands):
        x = XA[si].copy()
        for c, (_, b, _) in enumerate(combo, start=1):
            x[LAYOUT.theta][CHAIN_DOFS[c]] = XB[b, LAYOUT.theta][CHAIN_DOFS[c]]
        Xc[m] = x
        Rc[m] = RA[si]
        score[m] = total
    return Candidates(Xc, Rc, score, lanes=dict(X=XB, R_ref=RB, targets=targets, edges=edges,
                                                chain_cost=chain_cost, lane_option=lane_option))


def _combine_options(chain_cost, lane_option, n_opt, S, C, per_limb):
    """Whole-body combinations ``(total, torso, ((cost, lane, option) per limb))`` of the ``per_limb`` best
    options of every limb, per torso, best total first."""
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
    return cands


@functools.lru_cache(maxsize=None)
def _chain_prior(c):
    """The learned pose prior's marginal over one chain's DOFs (scores a limb option alone)."""
    return load_pose_prior().marginal(np.flatnonzero(CHAIN_DOFS[c]))
