"""Steps 3 and 4 of Algorithm 2, in order: :func:`solve`.

Step 3 (§4.4, initial poses) is :mod:`.step3_initial_poses`; Step 4 (§4.3, the constrained
minimisation, the ranking and the warm re-solve) is :mod:`.step4_minimise`, over the objective of
:mod:`.objective` and the parameter vector of :mod:`.layout`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import step4_minimise as s4
from .keypoints import LSP_JOINT_SITES
from .layout import LAYOUT
from .problem import Problem
from .step3_initial_poses import initial_poses, initial_scale, initial_translation, make_edges
from .step4_minimise import Hypothesis, warm_solve

__all__ = ["Problem", "Hypothesis", "solve", "warm_solve", "initial_scale"]


#: A best answer further than this from the clicks (RMS, pixels at the reference resolution; 1.5 px of click
#: noise gives ~1.3) did not fit them: Steps 3-4 run again on the clicks of :data:`RESCUE_SITES` alone, and their
#: answers, refitted to every click, join the list (:func:`_rescue`).  A warm flip this far from the clicks searches
#: again from scratch (``api._solve``).  0: never.
RESCUE_RMS_PX = 4.0
#: The clicks a rescue starts from: the LSP/MPII set (the limbs' joint centres, the neck base and the head top),
#: which the real-data bench never saw the solver fail on (top-1 over 5 px RMS in 0 of 200 cases, against 13 of
#: 200 with every site clicked).
RESCUE_SITES = frozenset(LSP_JOINT_SITES)
#: Offer the first hypothesis with each of its hands, feet and head reflected in depth among the K
#: (:func:`.step4_minimise.end_alternatives`).  Those of the first three: no more true sign patterns among the
#: K on the bench, and further from the truth at best of K.
END_ALTERNATIVES = True


def solve(prob: Problem, s0, max_hypotheses=8, max_candidates=12, optimise=True, free_lengths=True,
          max_iter=60, rescue=True, prune=True):
    """Steps 3-4 for one problem: hypotheses, best first (:attr:`.step4_minimise.Hypothesis.rank_key`).

    Parameters
    ----------
    s0 : float
        Initial scale (:func:`.step3_initial_poses.initial_scale`).
    optimise : bool
        Run Step 4 (False: Taylor's baseline, the Step-3 candidates clipped onto the limits).
    rescue : bool
        When no hypothesis lands within :data:`RESCUE_RMS_PX` of the clicks, start again from the
        :data:`RESCUE_SITES` clicks (:func:`_rescue`; the rescue's own solve passes False).
    prune : bool
        Drop the alternatives that miss the clicks by far (:func:`.step4_minimise.fitting`; False where the
        hypotheses are refitted to other clicks or another camera).
    """
    if optimise and math.isfinite(prob.focal_px):
        hyps = _solve_pinhole(prob, s0, max_hypotheses, max_candidates, free_lengths, max_iter)
        return s4.fitting(hyps) if prune else hyps
    hyps = _steps_3_4(prob, s0, max(max_candidates, max_hypotheses), optimise, free_lengths, max_iter)
    if optimise and s4.REBRANCH_CANDIDATES:
        hyps += s4.rebranch(prob, min(hyps, key=lambda h: h.rank_key), s4.REBRANCH_CANDIDATES, max_iter=max_iter,
                            free_lengths=free_lengths)
    if optimise and rescue and RESCUE_RMS_PX and min(h.rms_px for h in hyps) > RESCUE_RMS_PX:
        hyps += _rescue(prob, s0, max_hypotheses, max_candidates, free_lengths, max_iter)
    hyps = s4.distinct(hyps, max_hypotheses, sites=prob.obs)
    if optimise and hyps:
        hyps[0] = s4.finish(prob, hyps[0])
    if optimise and END_ALTERNATIVES and hyps:
        hyps = s4.with_alternatives(hyps, s4.end_alternatives(prob, hyps[0]), max_hypotheses)
    return s4.fitting(hyps) if optimise and prune else hyps


def _steps_3_4(prob: Problem, s0, max_candidates, optimise, free_lengths, max_iter, step3_prob=None):
    """Step 3's candidates (solved on ``step3_prob``, default ``prob``), then Step 4 on ``prob`` (or, without
    ``optimise``, the candidates clipped onto the limits): hypotheses."""
    cand = initial_poses(step3_prob or prob, s0, initial_translation(prob), max_candidates=max_candidates)
    if optimise:
        keep = [e for e in cand.lanes["edges"] if e.branch]
        X, cost = s4._fit_and_polish(prob, cand.X, cand.R_ref, keep, free_lengths, max_iter)
    else:
        X, cost = s4._within_limits(prob, cand.X, cand.R_ref)
    return s4.describe(prob, X, cand.R_ref, cost, cand.score)


def _rescue(prob: Problem, s0, max_hypotheses, max_candidates, free_lengths, max_iter):
    """Two restarts for a fit that missed the clicks; their hypotheses join the list.

    - Step 3 without the robust loss, Step 4 with it (the first stage of graduated non-convexity). Step 3
      starts every limb at its neutral pose; a limb the clicks put far from it (knees tucked above the hips,
      arms overhead) has its clicks 100-200 px away at the start, where the Cauchy loss pulls with a force of
      c^2/e and the limits and the pose prior hold the limb down (a front-view bench case: both knees given
      up, 47 px RMS).  Not used for every solve: on the orthographic bench it changed the top-1 both ways
      (docs/solver.md, "the rescue's first restart").
    - Steps 3-4 on the :data:`RESCUE_SITES` clicks alone, each answer refitted to every click (Step 4). A short
      segment's click (a hand, a toe) that the initial lengths cannot reach can leave every Step-3 start in a
      basin where the robust loss gives up a joint instead (bench case 257: the ankles 85 px off, the toes on
      their clicks); the joint centres alone are fitted, and from there the rest of the clicks are.
    """
    n = max(max_candidates, max_hypotheses)
    out = _steps_3_4(prob, s0, n, True, free_lengths, max_iter, step3_prob=dataclasses.replace(prob, robust_px=0.0))
    keep = [k for k, s in enumerate(prob.sites) if s in RESCUE_SITES]
    if 3 <= len(keep) < len(prob.sites):
        sub = solve(prob.subset(keep), s0, max_hypotheses=max_hypotheses, max_candidates=max_candidates,
                    free_lengths=free_lengths, max_iter=max_iter, rescue=False, prune=False)
        out += _refit(prob, sub, free_lengths, max_iter)
    return out


def _refit(prob: Problem, hyps, free_lengths, max_iter):
    """Step 4 on ``prob`` from the hypotheses of another problem (the same person and lengths reference: fewer
    clicks, another camera), each held to its depth signs."""
    X = np.stack([h.x for h in hyps])
    R = np.stack([h.R_ref for h in hyps])
    keep = [e for e in make_edges(prob, float(LAYOUT.scale(X[:1])[0])) if e.branch]
    X, cost = s4._fit_and_polish(prob, X, R, keep, free_lengths, max_iter)
    return s4.describe(prob, X, R, cost)


#: Orthographic answers refitted under the pinhole camera, per hypothesis returned.
PINHOLE_POOL = 2


def _solve_pinhole(prob: Problem, s0, max_hypotheses, max_candidates, free_lengths, max_iter):
    """A photo with a known focal length: Steps 3-4 under the paper's scaled orthographic camera, then Step 4
    again under the pinhole camera from each hypothesis (beyond the paper).

    Step 3's closed-form depths are orthographic; solved cold under the pinhole camera, Step 4 could shrink
    the scale and lean the body toward the lens (bench at 1.7 statures: 35-55 px RMS on a few percent of the
    cases), while the refit from the orthographic answer lands on the clicks.
    """
    # twice as many orthographic answers as are returned: under the pinhole camera near-copies merge.  The
    # refit's first is not finished (s4.finish): on front views with every site clicked that cost 0.1 points
    # (docs/solver.md, "fitted on to convergence")
    hyps = solve(dataclasses.replace(prob, focal_px=math.inf), s0, max_hypotheses=PINHOLE_POOL * max_hypotheses,
                 max_candidates=max_candidates, free_lengths=free_lengths, max_iter=max_iter, prune=False)
    return s4.distinct(_refit(prob, hyps, free_lengths, max_iter), max_hypotheses, sites=prob.obs)
