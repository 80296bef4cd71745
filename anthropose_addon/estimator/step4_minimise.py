"""Step 4 of Algorithm 2 (§4.3): the constrained minimisation over lengths and angles, and the ranking.

Every Step-3 candidate is refined by :func:`refine` (the :class:`.objective.Objective` minimised by
:func:`.lm.levenberg_marquardt`, all candidates as one batch), fitted once more to the clicks
(:func:`_fit_and_polish`), turned into :class:`Hypothesis` objects (:func:`describe`), joined by a second
Step 3 at the refined scale (:func:`rebranch`) and ranked (:attr:`Hypothesis.rank_key`, :func:`distinct`); the
first is offered with its hands, feet and head reflected in depth (:func:`end_alternatives`).
:func:`warm_solve` re-solves from a previous hypothesis (a dragged landmark, a flipped segment).

The paper used BFGS; the problem is a sum of squares, for which Gauss-Newton/LM converges far faster.
The departures from the paper and their measured reasons are in ``docs/solver.md``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from . import skeleton as sk
from .errors import AnthroposeError
from .kinematics import KINEMATICS as KIN
from .layout import FIRST_OF_TYPE, LAYOUT
from .objective import Objective
from .priors import load_pose_prior
from .problem import Problem, pose
from .step3_initial_poses import CHAIN_DOFS, Edge, limb_options, make_edges, start_vector

__all__ = ["Hypothesis", "refine", "terminal_signs", "describe", "distinct", "mbr_first", "rebranch", "warm_solve",
           "warm_vector", "flip_edges", "pose_naturalness", "end_alternatives", "with_alternatives", "finish"]

#: The rank key's weights (:attr:`Hypothesis.rank_key`), fitted by grid search on captured hypotheses
#: (render_configs/bench.toml, 100 cases x 4 groups; the MBR temperature with them), checked by 2-fold
#: cross-validation over the bench's clips and on the tuning bench's other clips (render_configs/bench-tuning.toml):
#: docs/solver.md ("the ranking").  The Step-3 plausibility score then had no weight left: 0.
RANK_SCORE_WEIGHT = 0.0
#: Rank-key units (px^2) per unit of ``naturalness``, twice the pose prior's negative log-density (2 before: Step 3's
#: POSE_PRIOR_WEIGHT, which still weighs the limb options).
RANK_PRIOR_WEIGHT = 16.0
#: Rank-key units per stature of depth extent, the sum of |dz| over the segments whose two ends are clicked: the
#: least depth the clicks allow (Taylor's minimum scale) as a ranking term, so depth invented to absorb a length
#: mismatch costs the hypothesis that invents it.
RANK_DEPTH_WEIGHT = 1000.0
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
#: Pull of a drag's re-solve back to the depths its sites start at (:class:`.objective.AnchorBlock`): a site
#: moved 1 px in depth costs 0.3^2 px^2.  Bench (render_configs/bench.toml), first 40 cases: a re-solve of
#: unchanged clicks moved a site by more than 1 % of stature in 20 of 40 without it, in 1 with it (none by 3 %);
#: a wrist dragged 9 px lands 0.4 px from its click, as without it.  0.1-0.2 let 6-18 of 40 move; holding the
#: image coordinates too kept the wrist 1.4 px short: docs/solver.md ("a drag stays where it starts").  The
#: LM's usual gain tolerance then serves: a 1 % tolerance, which kept the old drag from creeping along the
#: valley, stopped a 9 px drag 7 px short of its click on a synthetic photo (seed 11).
DRAG_ANCHOR = 0.3
#: Iterations of a drag's live update (``estimate(..., warm_start=h, warm_iter=LIVE_ITER)`` per mouse move, each
#: from the last pose; the release re-solves with the full budget).  make bench, 3 px drag: benchmarks/README.md.
LIVE_ITER = 4
#: Least depth on the segments marked parallel (Step 4).
PARALLEL_WEIGHT = 1.0
#: Scale of the robust loss on the clicks, as a fraction of the person's height in pixels.
ROBUST_FRACTION = 0.015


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
    depth_extent: float = 0.0    # sum of |dz| over the segments whose two ends are clicked, statures

    @property
    def rank_key(self):
        # The reprojection error, not the whole cost: the proportion prior would otherwise rank a
        # hypothesis by how average its lengths are rather than by how well its depth choices fit.
        fit = self.cost if RANK_BY_COST else self.n_obs * self.rms_px ** 2
        return (fit + RANK_SCORE_WEIGHT * self.plausibility + RANK_PRIOR_WEIGHT * self.naturalness
                + RANK_DEPTH_WEIGHT * self.depth_extent)

    @property
    def scale(self):
        return float(math.exp(self.x[LAYOUT.log_scale]))

    @property
    def translation(self):
        return self.x[LAYOUT.translation].copy()

    @property
    def angles(self):
        return self.x[LAYOUT.theta].copy()

    def depth_sign(self, seg: str, min_deg=1.0) -> int:
        """+1 if the segment's distal end is nearer the camera, -1 if farther, 0 within min_deg of the image."""
        k = sk.segment_index(seg)
        d = self.sites[KIN.distal[k]] - self.sites[KIN.proximal[k]]
        n = float(np.linalg.norm(d))
        if n == 0 or abs(d[2]) < math.sin(math.radians(min_deg)) * n:
            return 0
        return 1 if d[2] > 0 else -1


def _least_depth(prob: Problem, least_depth):
    """Site pairs and weights of the least-depth rows, or None.

    Least depth on every clicked rigid pair, and (stronger) none on the segments marked parallel: the
    marks measure lengths (Proposition 3.1) only if Step 4 keeps those segments in the image plane.
    """
    fe = [e for e in make_edges(prob, 1.0) if (least_depth and prob.flat_weight > 0) or e.parallel]
    if not fe:
        return None
    w = np.array([prob.parallel_weight if e.parallel else prob.flat_weight for e in fe])
    return np.array([e.i for e in fe], dtype=int), np.array([e.j for e in fe], dtype=int), w


def refine(prob: Problem, X, R_ref, free_lengths=True, free_scale=True, max_iter=60, keep_signs=None,
           least_depth=True, tol=1e-4, anchor=None):
    """Step 4 (§4.3): minimise the reprojection error subject to the constraints.

    Parameters
    ----------
    X : ndarray, shape (B, size)
    R_ref : ndarray, shape (B, 3, 3)
    keep_signs : list of Edge, optional
        Holds each hypothesis to the depth order it starts with on those site pairs (a hinge, zero at
        the truth).
    least_depth : bool
        Least depth on every clicked rigid pair (the parallel marks are held regardless).
    tol : float
        The LM's gain tolerance (:func:`.lm.levenberg_marquardt`).
    anchor : (ndarray (25,), ndarray (25,)), optional
        Depths of the sites (model units, camera frame) that every lane is held near, and each site's weight
        (pixels per unit; :func:`drag_anchor`).

    Returns
    -------
    LMResult
    """
    free = np.ones(LAYOUT.size, dtype=bool)
    free[LAYOUT.log_scale] = free_scale
    free[LAYOUT.lengths] = free_lengths
    signs = None
    if keep_signs:
        ii = np.array([e.i for e in keep_signs])
        jj = np.array([e.j for e in keep_signs])
        P = pose(prob, X, R_ref)[1]
        signs = (ii, jj, np.sign(P[:, jj, 2] - P[:, ii, 2]))
    # A weak pull toward the angles of real movement: it settles what no click observes (wrist
    # pronation, the foot's roll, a straight limb's twist) at natural values instead of zero.
    prior = None if prob.pose_prior_fit <= 0 else (load_pose_prior(), prob.pose_prior_fit)
    held = None if anchor is None else (np.broadcast_to(anchor[0], (len(X), len(anchor[0]))), anchor[1])
    obj = Objective(prob, R_ref, pose_prior=prior, signs=signs, flat=_least_depth(prob, least_depth), anchor=held)
    return obj.minimise(X, free, max_iter=max_iter, tol=tol)


def describe(prob: Problem, X, R_ref, cost, score=None):
    """Turn refined parameter vectors ``X`` (B, size) into :class:`Hypothesis` objects."""
    L, P, R, R0 = pose(prob, X, R_ref)
    s = LAYOUT.scale(X)
    ends = _clicked_segment_ends(prob)
    extent = (np.abs(P[:, ends[1], 2] - P[:, ends[0], 2]).sum(axis=1)
              / np.array([sk.model_stature(l) for l in L]))
    natural = pose_naturalness(X[:, LAYOUT.theta])
    out = []
    for b in range(X.shape[0]):
        pred = prob.camera(s[b], X[b, LAYOUT.translation]).project(P[b, prob.obs])
        rms = float(np.sqrt(np.mean(np.sum((pred - prob.uv) ** 2, axis=1))))
        out.append(Hypothesis(X[b].copy(), R_ref[b].copy(), float(cost[b]), L[b].copy(), P[b].copy(),
                              R[b].copy(), R0[b].copy(), rms, 0.0 if score is None else float(score[b]),
                              len(prob.obs), float(natural[b]), float(extent[b])))
    return out


def _clicked_segment_ends(prob: Problem):
    """Proximal and distal site indices of the segments whose two (distinct) end sites are clicked."""
    obs = set(int(i) for i in prob.obs)
    k = [i for i in range(len(sk.SEGMENTS)) if KIN.proximal[i] != KIN.distal[i]
         and int(KIN.proximal[i]) in obs and int(KIN.distal[i]) in obs]
    return KIN.proximal[k], KIN.distal[k]


def pose_naturalness(theta):
    """Twice the learned pose prior's negative log-density of the angles (nats; on the scale of a sum
    of squared standard deviations, like the other rank terms): a float for one pose (41,), an array for
    poses (n, 41), scored in one call."""
    return 2.0 * load_pose_prior().nll(np.asarray(theta, float))


def distinct(hyps, max_hypotheses, sites=None):
    """Best first, dropping near-duplicates (same pose within 1 % of stature); the first by :func:`mbr_first`.

    Exact or nearly exact clicks let many depth choices fit equally well after Step 4, so the order
    also weighs how well each hypothesis' depth choices fitted the joint limits and the known lengths
    in Step 3.  ``sites``: the clicked sites' indices, for :func:`mbr_first` (None: every site).
    """
    hyps = sorted(hyps, key=lambda h: h.rank_key)
    if MBR_POOL > 1 and len(hyps) > 1:
        # the first lands on the clicks: within FIT_GATE_PX of the best-fitting hypothesis
        fit = min(h.rms_px for h in hyps) + FIT_GATE_PX
        pool = [k for k, h in enumerate(hyps) if h.rms_px <= fit][:MBR_POOL]
        first = pool[mbr_first([hyps[k] for k in pool], sites)]
        hyps = [hyps[first]] + hyps[:first] + hyps[first + 1:]
    return _first_distinct(hyps, max_hypotheses)


def _first_distinct(hyps, max_hypotheses):
    """The first ``max_hypotheses`` of ``hyps`` in their order, each dropped that has the pose of one kept before
    it (every site within 1 % of stature)."""
    kept = []
    for h in hyps:
        if not any(np.max(np.abs(h.sites - k.sites)) < 0.01 * sk.model_stature(k.lengths) for k in kept):
            kept.append(h)
        if len(kept) >= max_hypotheses:
            break
    return kept


#: The first hypothesis is the minimum-Bayes-risk choice among this many best by rank key (1: the best key).
MBR_POOL = 12
#: ... among those whose reprojection RMS is within this many pixels of the best-fitting hypothesis.  With the
#: fitted rank key alone a pose the prior liked could come first 40 px off exact synthetic clicks; on the bench
#: (captured hypotheses re-chosen offline) the gate at 2 px changed top-1 by -0.1..+0.1 points.
FIT_GATE_PX = 2.0
#: Rank-key units per e-fold of a hypothesis' weight in that choice, fitted with the rank key's weights (above;
#: it was 30 with the hand-set key, 2 x the prior and a quarter of the Step-3 score).
MBR_TEMPERATURE = 200.0


def mbr_first(hyps, sites=None) -> int:
    """Index of the minimum-Bayes-risk hypothesis of ``hyps`` (sorted best first by rank key).

    The rank key is a cost, i.e. a negative log posterior up to scale; the choice minimises the expected
    distance to the others, ``sum_j w_j D(h, h_j)``, ``w_j = exp(-(key_j - key_0) / MBR_TEMPERATURE)`` and ``D``
    the mean distance of the clicked sites in statures, each pose centred.  When the best keys are close, the
    pose they agree on wins over an outlier that fits a little better: the ranking's near-ties were its
    failures on real people (the top-1 flipped between distant poses under a pixel of change).
    """
    idx = slice(None) if sites is None else np.asarray(sites, dtype=int)
    keys = np.array([h.rank_key for h in hyps])
    Z = np.stack([h.sites[idx] / sk.model_stature(h.lengths) for h in hyps])
    Z -= Z.mean(axis=1, keepdims=True)
    D = np.linalg.norm(Z[:, None] - Z[None], axis=-1).mean(axis=-1)
    w = np.exp(-(keys - keys.min()) / MBR_TEMPERATURE)
    return int(np.argmin(D @ w))


#: Bodies with one clicked site past their joint: reflecting that site's depth about the joint leaves every click
#: where it is, so only the priors can tell the two signs apart (:func:`terminal_signs`).
TERMINAL_BODIES = ("LHD", "RHD", "LF", "RF")
#: A terminal body within this many degrees of the image plane keeps its sign (a flip would change little).
TERMINAL_MIN_DEG = 5.0
#: A flip must lower the rank key by this much (a quarter of a nat of the pose prior): near-ties are left as they
#: are, a flip that changes nothing the prior can tell only moves the polish elsewhere.
TERMINAL_MARGIN = 8.0
#: Iterations of the terminal flips' refit (only the joints that move the terminal bodies are free).
TERMINAL_ITER = 8


def _terminal_edges(prob: Problem, bodies=TERMINAL_BODIES):
    """``(Edge, dof mask)`` of each of ``bodies`` whose two ends are clicked, neither forced nor marked
    parallel by the artist; the mask frees the DOFs of the joint that moves it."""
    clicked = set(prob.sites)
    out = []
    for body in bodies:
        a, b = sk.segment_sites(body)
        if a not in clicked or b not in clicked or body in prob.forced or body in prob.parallel:
            continue
        dofs = np.array([d.joint == sk.segment(body).joint for d in sk.DOFS])
        out.append((Edge(sk.site_index(a), sk.site_index(b), sk.site_chain(b), body, 0.0, branch=False), dofs))
    return out


def _reflected(prob: Problem, X, R_ref, te):
    """Every (lane, body of ``te``) more than :data:`TERMINAL_MIN_DEG` out of the image plane, refitted to the
    body's reflected depth, every other body of ``te`` held at its present depth (the joints of ``te`` alone free).

    Returns
    -------
    XV : ndarray, shape (V, size)
        The refitted variants, lane by lane.
    lanes, flips : ndarray of int, shape (V,)
        The lane of ``X`` and the index into ``te`` of the body each variant reflects.
    dz : ndarray, shape (B, len(te))
        Each body's depth difference (distal - proximal) in each lane before.
    """
    P = pose(prob, X, R_ref)[1]
    dz = np.stack([P[:, e.j, 2] - P[:, e.i, 2] for e, _ in te], axis=1)                        # (B, T)
    seg = np.stack([np.linalg.norm(P[:, e.j] - P[:, e.i], axis=1) for e, _ in te], axis=1)
    # one variant lane per (body, lane) out of the image plane, body by body
    flips, lanes = np.nonzero((np.abs(dz) > math.sin(math.radians(TERMINAL_MIN_DEG)) * seg).T)
    if not len(lanes):
        return X[:0], lanes, flips, dz
    # every variant keeps each body's present depth, but the one it flips
    targets = dz[lanes]
    targets[np.arange(len(lanes)), flips] *= -1.0
    free = np.zeros(LAYOUT.size, dtype=bool)
    free[LAYOUT.theta] = np.any([m for _, m in te], axis=0)
    prior = None if prob.pose_prior_fit <= 0 else (load_pose_prior(), prob.pose_prior_fit)
    XV = Objective(prob, R_ref[lanes], [e for e, _ in te], targets, pose_prior=prior).minimise(
        X[lanes], free, max_iter=TERMINAL_ITER).x
    return XV, lanes, flips, dz


def terminal_signs(prob: Problem, X, R_ref):
    """Each lane with the depth signs of its terminal bodies (a hand past its wrist, a toe past its ankle) that
    its rank key prefers.

    The clicks fix a terminal body's image but not whether it points toward or away from the camera; the fit
    keeps whichever side it started on.  Each body out of the image plane is refitted to its reflected depth
    (its joint alone is free), and each lane takes every flip that lowers its :attr:`Hypothesis.rank_key`
    (the pose prior decides, the clicks and the limits permitting).  The bodies hang from different joints,
    so the flips combine; the combination is kept only if it is the best of them.
    """
    te = _terminal_edges(prob)
    if not te or not len(X):
        return X
    XV, lanes, flips, _ = _reflected(prob, X, R_ref, te)
    if not len(lanes):
        return X
    keyV = _rank_keys(prob, XV, R_ref[lanes])
    key0 = _rank_keys(prob, X, R_ref)
    X = X.copy()
    for b in range(len(X)):
        better = [m for m in np.flatnonzero(lanes == b) if keyV[m] < key0[b] - TERMINAL_MARGIN]
        if not better:
            continue
        best = min(better, key=lambda m: keyV[m])
        both = X[b].copy()
        for m in better:
            dofs = te[flips[m]][1]
            both[LAYOUT.theta][dofs] = XV[m, LAYOUT.theta][dofs]
        X[b] = XV[best]
        if len(better) > 1 and _rank_keys(prob, both[None], R_ref[[b]])[0] < keyV[best]:
            X[b] = both
    return X


#: Bodies whose other depth sign :func:`end_alternatives` offers with the first hypothesis: the terminal bodies
#: and the head (its top past the head pivot; the eyes, when clicked, weigh on its refit).
ALTERNATIVE_BODIES = TERMINAL_BODIES + ("HD",)
#: A hand's or a foot's reflection fitting the clicks worse than this (RMS, reference pixels) than the hypothesis
#: it reflects is not offered: a joint limit held it short of its click.
ALTERNATIVE_FIT_PX = 0.25


def end_alternatives(prob: Problem, h: Hypothesis):
    """Per-limb alternatives of ``h``: ``h`` with one of its :data:`ALTERNATIVE_BODIES` reflected in depth.

    Which way a hand, a foot or the head points in depth is the least observed choice of a pose (every click
    stays where it is), and the fit and :func:`terminal_signs` keep one sign each.  The K returned should differ
    where the photo is ambiguous, so the other sign of each is offered: each body more than
    :data:`TERMINAL_MIN_DEG` out of the image plane refitted to its reflected depth, its joint alone free.  They
    compete for the K with the other hypotheses by :attr:`Hypothesis.rank_key` (:func:`with_alternatives`).
    Pairs of reflections were tried as well (the three best singles two at a time): no more true sign patterns
    among the K, a little further from the truth at best of K (docs/solver.md, "the K offer the other sign").

    Returns
    -------
    list of Hypothesis
        One per reflection that took (the limits and the clicks may hold a body on its side).
    """
    te = _terminal_edges(prob, ALTERNATIVE_BODIES)
    if not te:
        return []
    R = h.R_ref[None]
    X, lanes, flips, dz = _reflected(prob, h.x[None], R, te)
    if not len(lanes):
        return []
    X, cost = _within_limits(prob, X, R[lanes])
    out = describe(prob, X, R[lanes], cost)
    # a hand or a foot reflected leaves every click where it was, unless a joint limit holds it short (it
    # would show the other sign pixels off the click): dropped then.  The head's refit moves the eyes.
    return [a for a, f in zip(out, flips) if a.depth_sign(te[f][0].body) == -np.sign(dz[0, f])
            and (te[f][0].body not in TERMINAL_BODIES or a.rms_px <= h.rms_px + ALTERNATIVE_FIT_PX)]


def with_alternatives(hyps, alternatives, max_hypotheses):
    """``hyps[0]`` first, then the best by rank key of the other hypotheses and the alternatives, near-duplicates
    dropped (as :func:`distinct`)."""
    if not hyps:
        return hyps
    return _first_distinct(hyps[:1] + sorted(hyps[1:] + list(alternatives), key=lambda h: h.rank_key),
                           max_hypotheses)


#: An alternative further than this (RMS, reference pixels) from the clicks than the best-fitting hypothesis is
#: not offered (:func:`fitting`): the artist would see it off the photo.  On the bench such alternatives were
#: never the nearest the truth, nor the only ones with its depth-sign pattern.
ALTERNATIVE_MISS_PX = 3.0


def fitting(hyps):
    """``hyps`` (best first) without the alternatives that miss the clicks by more than
    :data:`ALTERNATIVE_MISS_PX` beyond the best-fitting of them; the first always stays (the ranking chose it
    among those within :data:`FIT_GATE_PX` of the best fit then)."""
    if len(hyps) < 2:
        return hyps
    worst = min(h.rms_px for h in hyps) + ALTERNATIVE_MISS_PX
    return hyps[:1] + [h for h in hyps[1:] if h.rms_px <= worst]


def _rank_keys(prob: Problem, X, R_ref):
    """:attr:`Hypothesis.rank_key` of each lane, its angles clipped onto the limits."""
    X, cost = _within_limits(prob, X, R_ref)
    return np.array([h.rank_key for h in describe(prob, X, R_ref, cost)])


def _fit_and_polish(prob: Problem, X, R_ref, keep, free_lengths, max_iter):
    """:func:`refine`, the terminal bodies' signs (:func:`terminal_signs`), then the final fit to the clicks
    (least depth off, signs kept), angles clipped."""
    X = terminal_signs(prob, refine(prob, X, R_ref, free_lengths=free_lengths, max_iter=max_iter, keep_signs=keep).x,
                       R_ref)
    if POLISH_ITER and prob.flat_weight > 0:
        X = _polish(prob, X, R_ref, keep, POLISH_ITER)
    return _within_limits(prob, X, R_ref)


def _polish(prob: Problem, X, R_ref, keep, max_iter):
    """The final fit to the clicks: least depth off, every pair of ``keep`` held to its depth sign."""
    # the scale is freed only where marked segments measure it (Proposition 3.1); without marks least
    # depth's scale is the better guess
    return refine(prob, X, R_ref, free_lengths=True, free_scale=POLISH_FREE_SCALE and bool(prob.parallel),
                  max_iter=max_iter, keep_signs=keep, least_depth=False).x


#: Iterations of the first hypothesis' own final fit (:func:`finish`); 0: none.
FINISH_ITER = 60


def finish(prob: Problem, h: Hypothesis, max_iter=None):
    """``h`` fitted on to convergence: the polish (:func:`_polish`) again on this lane alone, which is what a warm
    re-solve of unchanged clicks runs.

    The polish runs every lane for :data:`POLISH_ITER` iterations (speed); the first hypothesis often stopped
    there with its cost still falling (a median 22 % lower 30 iterations on, bench), and moved when the artist
    re-solved it (a drag of nothing turned bench case 6's head by 6.9 % of stature).  Fitted on, the bench's
    top-1 with LSP's sites went 3.27 -> 3.06 % (docs/solver.md, "fitted on to convergence").  Kept when its cost
    is lower.
    """
    max_iter = FINISH_ITER if max_iter is None else max_iter
    if not max_iter or prob.flat_weight <= 0:
        return h
    R = h.R_ref[None]
    X = _polish(prob, h.x[None], R, [e for e in make_edges(prob, h.scale) if e.branch], max_iter)
    X, cost = _within_limits(prob, X, R)
    return describe(prob, X, R, cost, [h.plausibility])[0] if cost[0] <= h.cost else h


def rebranch(prob: Problem, h: Hypothesis, max_candidates, max_iter=40, free_lengths=True):
    """Step 3 again at the refined scale and lengths (§4.4's two depth solutions per segment).

    At the initial (minimum feasible) scale many foreshortened segments have ``dz`` near 0 and are never
    branched; after Step 4 the scale and lengths are the fitted ones, so the depth magnitudes and which
    segments are ambiguous are known far better.  The torso of ``h`` is kept; every limb is refitted under
    every sign choice of its segments (:func:`.step3_initial_poses.limb_options`), the best combinations
    refined.
    """
    prob2 = dataclasses.replace(prob, lengths0=h.lengths)
    x = h.x.copy()
    x[LAYOUT.lengths] = 0.0
    # at the refined scale the hands and the head are worth branching too (their depth is known well enough)
    edges = [e for e in make_edges(prob2, h.scale, branch_minor=REBRANCH_MINOR) if e.branch or e.forced or e.dz == 0.0]
    if not any(e.branch and e.chain > 0 for e in edges):
        return []
    P = pose(prob2, x[None], h.R_ref[None])[1][0]
    base = np.array([[e.forced * e.dz if e.forced else P[e.j, 2] - P[e.i, 2] for e in edges]])
    cand = limb_options(prob2, edges, x[None], h.R_ref[None], base, max_candidates=max_candidates)
    keep = [e for e in edges if e.branch]
    X, cost = _fit_and_polish(prob2, cand.X, cand.R_ref, keep, free_lengths, max_iter)
    # the lengths back as offsets from prob's reference, as every hypothesis of prob holds them (the pinhole
    # refit, the rescue and the terminal signs re-read them; h.lengths / prob.lengths0 is constant per type)
    X[:, LAYOUT.lengths] += np.log(h.lengths[FIRST_OF_TYPE] / prob.lengths0[FIRST_OF_TYPE])
    return describe(prob, X, cand.R_ref, cost, cand.score)


def _within_limits(prob: Problem, X, R_ref):
    """Clip the angles onto the joint limits (the hinges allow a fraction of a degree past them)
    and return the parameters with their cost."""
    X = X.copy()
    X[:, LAYOUT.theta] = np.clip(X[:, LAYOUT.theta], prob.limits[:, 0], prob.limits[:, 1])
    r = Objective(prob, R_ref).residuals(X)
    return X, np.einsum("bm,bm->b", r, r)


def warm_solve(prob: Problem, x, R_ref, free_lengths=True, max_iter=30, flip_chain_edges=None, anchor=None,
               moved=()):
    """Re-solve from a previous hypothesis (a dragged landmark, flipped segments).

    Parameters
    ----------
    x : ndarray, shape (size,)
    R_ref : ndarray, shape (3, 3)
    anchor : (ndarray (size,), ndarray (3, 3)), optional
        A parameter vector and reference rotation whose sites a drag's re-solve stays near: the pose the drag
        started from, so that a drag in many moves ends where one re-solve of its last clicks would.  Default
        ``(x, R_ref)``.
    moved : sequence of str
        Sites whose clicks moved since the anchor's pose was solved: their limbs are not held.
    flip_chain_edges : (list of Edge, ndarray (k,), int) or a list of them, optional
        Chains to re-fit to new depth targets first (:func:`flip_edges`), the others held where they are.
    """
    X = np.asarray(x, dtype=float)[None, :]
    R = np.asarray(R_ref, dtype=float)[None]
    if isinstance(flip_chain_edges, tuple):
        flip_chain_edges = [flip_chain_edges]
    for edges, targets, chain in flip_chain_edges or ():
        # Re-fit the flipped segment's limb to its new depth targets, from where it is and from the
        # neutral start (the mirrored pose is often far from the current one), and keep the better.
        free = np.zeros(LAYOUT.size, dtype=bool)
        free[LAYOUT.theta] = CHAIN_DOFS[chain]
        X2 = np.repeat(X, 2, axis=0)
        X2[1, LAYOUT.theta][CHAIN_DOFS[chain]] = start_vector(1.0, (0.0, 0.0))[LAYOUT.theta][CHAIN_DOFS[chain]]
        obj = Objective(prob, np.repeat(R, 2, axis=0), edges, np.repeat(targets[None, :], 2, axis=0))
        res = obj.minimise(X2, free, max_iter=max_iter)
        X = res.x[[int(np.argmin(res.cost))]]
    # Each clicked pair held to the depth sign it has (a drag does not flip a limb; the flip is done above).
    keep = [e for e in make_edges(prob, float(LAYOUT.scale(X)[0])) if e.branch]
    if flip_chain_edges:  # a limb moved far: Step 4 as the cold solve runs it, the answer fitted on as its first
        X, cost = _fit_and_polish(prob, X, R, keep, free_lengths, max_iter)
        return finish(prob, describe(prob, X, R, cost)[0])
    else:
        # A dragged point moves the fit a little: only the cold solve's final fit (least depth off), so that
        # re-solving an unchanged observation stays where the cold solve ended instead of drifting.
        polish = prob.flat_weight > 0
        X = refine(prob, X, R, free_lengths=free_lengths, max_iter=max_iter, keep_signs=keep,
                   free_scale=POLISH_FREE_SCALE and bool(prob.parallel) if polish else True,
                   least_depth=not polish,
                   anchor=drag_anchor(prob, *((X[0], R[0]) if anchor is None else anchor), moved=moved)).x
        X, cost = _within_limits(prob, X, R)
    return describe(prob, X, R, cost)[0]


def drag_anchor(prob: Problem, x, R_ref, moved=()):
    """The depths a drag's re-solve holds (:class:`.objective.AnchorBlock`): those of the sites at ``x``, each
    weighed :data:`DRAG_ANCHOR` times the scale, but none on the chain of a ``moved`` site (the limb the artist
    drags: held, a fast 18 px drag of a foreshortened forearm lagged 4 px behind the mouse).

    Returns
    -------
    z0, w : ndarray, shape (25,)
    """
    P = pose(prob, x[None], R_ref[None])[1][0]
    free = {sk.site_chain(n) for n in moved}
    w = np.array([0.0 if sk.site_chain(n) in free else DRAG_ANCHOR * math.exp(x[LAYOUT.log_scale]) for n in sk.SITES])
    return P[:, 2], w


def flip_edges(prob: Problem, x, R, seg_ids):
    """Depth targets that re-fit the limb of every forced segment the start pose does not honour.

    ``seg_ids``: the forced segments (one id or several; one not in ``prob.forced`` is flipped from how it
    lies).  On each chain holding one of them that lies the wrong way (or within 1 degree of the image),
    every clicked pair keeps its present depth sign but the forced segments, which get their forced sign
    (one already honoured too, so an earlier flip on the same limb stays).

    Returns
    -------
    list of (list of Edge, ndarray (k,), int) or None
        One ``(edges, targets, chain)`` per chain to re-fit; None when the start pose honours them all.
    """
    seg_ids = (seg_ids,) if isinstance(seg_ids, str) else tuple(seg_ids)
    if not seg_ids and not prob.forced:  # a drag: nothing to flip
        return None
    edges = make_edges(prob, math.exp(x[LAYOUT.log_scale]))
    P = pose(prob, x[None], R[None])[1][0]
    targets = np.zeros(len(edges))
    wrong = set()
    for k, e in enumerate(edges):
        cur = P[e.j, 2] - P[e.i, 2]
        targets[k] = math.copysign(e.dz, cur)
        # a forced segment's own pair (make_edges marks it), or any pair of a listed body not forced
        want = e.forced or (-np.sign(cur) or 1.0 if e.body in seg_ids and e.body not in prob.forced else 0)
        if not want:
            continue
        targets[k] = want * e.dz
        if e.body in seg_ids and cur * want <= math.sin(math.radians(1.0)) * np.linalg.norm(P[e.j] - P[e.i]):
            wrong.add(e.chain)
    out = []
    for chain in sorted(wrong):
        keep = [k for k, e in enumerate(edges) if e.chain == chain]
        out.append(([edges[k] for k in keep], targets[keep], chain))
    return out or None


def warm_vector(prob: Problem, hyp: dict):
    """Parameter vector (size,) and reference rotation (3, 3) of a hypothesis of an earlier estimate.

    Checked: shapes, finiteness, ranges (an :class:`.errors.AnthroposeError` names what is wrong).  The
    angles are clipped onto the limits and the lengths read as offsets from ``prob.lengths0``.
    """
    bad = "warm_start is not a hypothesis of an anthropose.estimate/1"
    try:
        cam = hyp["camera"]
        R = np.array(cam["rotation"], dtype=float)
        s = cam["scale"]
        t = np.array(cam["translation"], dtype=float)
        ang = [np.asarray(hyp["angles"][j.id], dtype=float) for j in sk.JOINTS]
        L = np.array([hyp["lengths"][s_] for s_ in sk.SEGMENT_NAMES], dtype=float)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise AnthroposeError(f"{bad}: {type(exc).__name__} {exc} (pass a hypothesis of an earlier estimate)") from None
    for j, a in zip(sk.JOINTS, ang):
        if a.shape != (len(j.dofs),):
            raise AnthroposeError(f"{bad}: angles of {j.id} must be {len(j.dofs)} numbers (degrees)")
    ang = np.radians(np.concatenate(ang))
    if isinstance(s, bool) or not isinstance(s, (int, float)):
        raise AnthroposeError(f"{bad}: camera scale must be a number")
    s = float(s)
    if R.shape != (3, 3) or t.shape != (2,):
        raise AnthroposeError(f"{bad}: camera rotation must be 3x3 and translation 2 numbers")
    if not all(np.all(np.isfinite(v)) for v in (R, t, ang, L)) or not (math.isfinite(s) and 0 < s < 1e12):
        raise AnthroposeError(f"{bad}: its camera, angles or lengths hold non-finite or non-positive numbers")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0:
        raise AnthroposeError(f"{bad}: camera rotation is not a rotation matrix")
    if np.any(np.abs(t) > 1e7) or not np.all(L > 0):
        raise AnthroposeError(f"{bad}: camera translation out of range or lengths not positive")
    x = LAYOUT.vector(s, t, theta=np.clip(ang, prob.limits[:, 0], prob.limits[:, 1]),
                      lengths=np.log(L[FIRST_OF_TYPE] / prob.lengths0[FIRST_OF_TYPE]))
    return x, R
