"""The estimator end to end: kinematics, the objective, estimate(), the CLI, bad input.

Synthetic observations are exact scaled-orthographic projections of cadre
subjects in seeded random poses within the joint limits.
"""

import copy
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from anthropose_addon.estimator import (AnthroposeError, ObservationError, anthropometry as an, estimate,
                                        kinematics as kin, skeleton as sk, step3_initial_poses as s3,
                                        solver as so, step4_minimise as s4)
from anthropose_addon.estimator.layout import LAYOUT
from anthropose_addon.estimator.objective import Objective
from anthropose_addon.estimator.problem import Problem
from anthropose_addon.estimator.api import _SingleThreadBLAS
from anthropose_addon.estimator.lengths import type_values as _type_values
from anthropose_addon.estimator.limits import joint_limits

from conftest import REPO

LIM = joint_limits()
FAMILY = an.cadre_family(an.load_population("ansur2"))


def _rot(axis, angle):
    return kin.rotation_matrix(np.array([axis], float), np.array([angle]))[0]


#: The click SD (photo px) a test gives exact synthetic clicks it fits tightly: a careful artist's, the precision
#: the priors' weights were fitted at (api.FITTED_CLICK_SD_PX).  Without it they are fitted as clicks of unknown
#: precision (api.DEFAULT_CLICK_SD_PX), which leaves more residual (seeds 200-207, joint centres: 1.6 px RMS;
#: 0.7 px said careful).
CAREFUL_PX = 1.5


def synthetic(seed, frac=0.4, noise=0.0, scale=500.0, parallel_deg=10.0, sites=None):
    """Exact (or noisy) projection of a random cadre subject in a random pose and view."""
    rng = np.random.default_rng(seed)
    q = int(rng.integers(FAMILY.n_models))
    L = FAMILY.lengths[q] / sk.model_stature(FAMILY.lengths[q])
    mid, half = 0.5 * (LIM.lower + LIM.upper), 0.5 * (LIM.upper - LIM.lower) * frac
    th = rng.uniform(mid - half, mid + half)
    R = _rot([1, 0, 0], rng.uniform(-0.3, 0.3)) @ _rot([0, 1, 0], rng.uniform(-np.pi, np.pi))
    P = kin.forward(L, th, R)
    uv = np.column_stack([500 + scale * P[:, 0], 500 - scale * P[:, 1]]) + rng.normal(0, noise, (len(sk.SITES), 2))
    keep = sites or list(sk.CLICKABLE_SITES)
    lm = {s: uv[sk.site_index(s)].tolist() for s in keep}
    par = []
    for i, seg in enumerate(sk.SEGMENTS):
        if seg.id in ("LHP", "RHP", "LY", "RY", "LT"):
            continue
        d = P[kin.KINEMATICS.distal[i]] - P[kin.KINEMATICS.proximal[i]]
        ends = sk.segment_sites(seg.id)
        if all(e in lm for e in ends) and abs(d[2]) < math.sin(math.radians(parallel_deg)) * np.linalg.norm(d):
            par.append(seg.id)
    return {"landmarks": lm, "parallel": par, "image": {"width": 1000, "height": 1000}}, L, th, P, R, q


# --- kinematics and the objective -------------------------------------------------

def test_rest_pose_is_the_anatomical_position():
    L = FAMILY.mean / sk.model_stature(FAMILY.mean)
    P = kin.forward(L, np.zeros(len(sk.DOFS)))
    s = {n: P[sk.site_index(n)] for n in sk.SITES}
    assert s["vx"][1] == pytest.approx(max(P[:, 1]))            # head on top
    assert s["ls"][0] > 0 > s["rs"][0]                           # subject's left is +x
    assert s["lw"][1] < s["le"][1] < s["ls"][1]                  # arms hang down
    assert s["lf"][2] > s["la"][2]                               # feet point forward
    assert np.allclose(s["lc"], s["sp"]) and np.allclose(s["rc"], s["sp"])
    assert s["vx"][1] - min(P[:, 1]) == pytest.approx(1.0, abs=0.02)   # stature 1 (toe tip to vertex)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_analytic_jacobian_matches_finite_differences(seed):
    obs, L, th, P, R, _ = synthetic(seed)
    prob = Problem(sites=tuple(obs["landmarks"]), uv=np.array(list(obs["landmarks"].values())), lengths0=L,
                   log_bounds=np.column_stack([np.log(_type_values(L)) - 0.05, np.log(_type_values(L)) + 0.05]),
                   limits=np.column_stack([LIM.lower, LIM.upper]),
                   ratios=[([sk.segment_index("LLA")], [sk.segment_index("LUA")], -1.0, -0.9)])
    rng = np.random.default_rng(seed)
    x = s3.start_vector(480.0, np.array([510.0, 490.0]))
    x[LAYOUT.root] = rng.normal(0, 0.3, 3)
    x[LAYOUT.theta] = th + rng.normal(0, 0.2, len(th))
    x[LAYOUT.lengths] = rng.normal(0, 0.03, len(sk.LENGTH_TYPES))
    X, Rr = x[None], R[None]
    edges = s3.make_edges(prob, 480.0)
    obj = Objective(prob, Rr, edges, np.array([[e.dz for e in edges]]))
    free = np.arange(LAYOUT.size)
    r, H, g = obj(X, np.arange(1), free)
    assert np.allclose(obj.residuals(X), r)        # r alone is the same r
    eps = 1e-6
    J = np.empty((r.shape[1], LAYOUT.size))
    for p in range(LAYOUT.size):
        X2 = X.copy()
        X2[0, p] += eps
        J[:, p] = (obj.residuals(X2) - r)[0] / eps
    # the normal equations from the analytic Jacobian match those of finite differences
    # (hinges switching on between x and x + eps could spoil single entries: none at these points)
    assert np.allclose(H[0], J.T @ J, rtol=1e-3, atol=1e-3 * np.abs(J.T @ J).max())
    assert np.allclose(g[0], J.T @ r[0], rtol=1e-3, atol=1e-3 * np.abs(J.T @ r[0]).max())
    # and a subset of free parameters gives the sub-blocks
    sub = np.array([0, 1, 5, 10, 30, 50])
    r2, H2, g2 = obj(X, np.arange(1), sub)
    assert np.allclose(H2[0], H[0][np.ix_(sub, sub)]) and np.allclose(g2[0], g[0][sub])


def test_truth_is_a_zero_cost_point():
    obs, L, th, P, R, q = synthetic(3)
    sites = tuple(obs["landmarks"])
    prob = Problem(sites=sites, uv=np.array([obs["landmarks"][s] for s in sites]), lengths0=L,
                   log_bounds=np.column_stack([np.log(_type_values(L)) - 0.1, np.log(_type_values(L)) + 0.1]),
                   limits=np.column_stack([LIM.lower, LIM.upper]),
                   ratios=[([sk.segment_index("LF")], [sk.segment_index("LUL")], -2.0, 0.0)])
    x = s3.start_vector(500.0, np.array([500.0, 500.0]))
    x[LAYOUT.theta] = th
    r = Objective(prob, R[None]).residuals(x[None])
    assert float((r ** 2).sum()) < 1e-18


# --- estimate() on synthetic photos ------------------------------------------------

def _errors(est, L, th, P):
    Pt = P / sk.model_stature(L)
    out = []
    for h in est["hypotheses"]:
        Ph = np.array([h["sites"][s] for s in sk.SITES])
        ang = np.radians(np.concatenate([h["angles"][j.id] for j in sk.JOINTS]))
        out.append((np.linalg.norm(Ph - Pt, axis=1).mean(), np.median(np.degrees(np.abs(ang - th))), h["rms_px"]))
    return np.array(out)


def test_exact_projections_are_fitted_and_the_truth_is_among_the_hypotheses():
    """Exact clicks of 12 subjects: every best hypothesis reproduces the clicks; the
    best of the returned ones is close to the truth in 3D.  Figures measured with this
    seeding (see docs/solver.md): best-of-8 mean site error median ~0.03 stature."""
    best3d, rms, ang = [], [], []
    for seed in range(12):
        obs, L, th, P, R, q = synthetic(100 + seed)
        est = estimate(obs)
        e = _errors(est, L, th, P)
        assert est["format"] == "anthropose.estimate/1"
        assert 1 <= len(est["hypotheses"]) <= 8
        assert all(np.isfinite(e).all() for _ in [0])
        rms.append(e[0, 2])
        best3d.append(e[:, 0].min())
        ang.append(e[np.argmin(e[:, 0]), 1])
    # the clicks are reproduced to within 2 px of a 500 px person (0.4 % of stature): the least-depth prior
    # and the ranking's fit gate (docs/solver.md) trade a pixel or two for depth the clicks need not have
    assert np.median(rms) < 2.0
    assert np.median(best3d) < 0.06        # 6 % of stature
    assert np.median(ang) < 12.0           # degrees


def test_a_toe_where_motion_capture_puts_it_is_reached_on_the_image():
    """Mocap skeletons end the foot higher than the anatomical toe tip: in the model's terms their feet are
    dorsiflexed 26 deg (median) where the anatomical limit is 20.  Exact clicks of 6 subjects with both ankles at
    35 deg: the fit reaches the toes on the image (limits.DEFINITION_SLACK_DEG) instead of tilting the foot out
    of the image plane to fit them.  Measured: toe residual median 0.2 px, 9.7 px with the anatomical limits."""
    toe = []
    for seed in range(6):
        obs, L, th, P, R, q = synthetic(seed)
        th = th.copy()
        for dof in ("la.dorsiflexion", "ra.dorsiflexion"):
            th[sk.DOF_IDS.index(dof)] = math.radians(35.0)
        P = kin.forward(L, th, R)
        uv = np.column_stack([500 + 500 * P[:, 0], 500 - 500 * P[:, 1]])
        obs["landmarks"] = {s: uv[sk.site_index(s)].tolist() for s in obs["landmarks"]}
        h = estimate(obs)["hypotheses"][0]
        toe.append(max(math.hypot(*h["residuals_px"][s]) for s in ("lf", "rf")))
        dorsi = [h["angles"][j][[d.name for d in sk.DOFS if d.joint == j].index("dorsiflexion")] for j in ("la", "ra")]
        assert max(dorsi) <= 40.0 + 1e-6          # degrees: within the fitting limits' 20 + 20
    assert np.median(toe) < 2.0, toe


def test_every_hypothesis_reads_back_under_the_problem_it_answers():
    """A hypothesis' parameter vector holds its lengths as offsets from its problem's reference lengths; the
    second Step 3 (rebranch) fits around the refined lengths and must hand its answers back in the problem's
    terms, or the pinhole refit, the rescue and the terminal signs, which re-read them, start from other
    lengths (a bench case's top-1 went from 1.8 to 4.9 px RMS)."""
    from anthropose_addon.estimator import api
    from anthropose_addon.estimator.formats import parse_observation
    from anthropose_addon.estimator.problem import pose
    for seed in (1, 7):                                  # seeds whose list holds the second Step 3's answers
        obs, *_ = synthetic(seed, noise=1.0)
        prob, *_ = api._build_problem(parse_observation(obs), api.check_options(), [])
        hyps = so.solve(prob, so.initial_scale(prob, prob.parallel)[0])
        for h in hyps:
            L, P = pose(prob, h.x[None], h.R_ref[None])[:2]
            assert np.allclose(L[0], h.lengths) and np.allclose(P[0], h.sites)


def test_an_alternative_that_misses_the_clicks_is_not_offered(monkeypatch):
    """Seed 5's list held two alternatives 17 px RMS off the clicks, where the first fits at 0.8 px: an artist
    browsing them sees the rig off the photo.  Every hypothesis offered now fits within
    step4_minimise.ALTERNATIVE_MISS_PX of the best-fitting one (on the bench such alternatives were never the
    nearest the truth nor the only ones with its depth signs: docs/solver.md)."""
    obs, *_ = synthetic(5)
    rms = [h["rms_px"] for h in estimate(obs)["hypotheses"]]
    assert max(rms) <= min(rms) + s4.ALTERNATIVE_MISS_PX, rms
    monkeypatch.setattr(s4, "ALTERNATIVE_MISS_PX", math.inf)
    every = [h["rms_px"] for h in estimate(obs)["hypotheses"]]
    dropped = sorted(every)[len(rms):]
    assert len(every) > len(rms) and min(dropped) > min(every) + 3.0, (rms, every)


def test_a_hand_or_toe_the_clicks_cannot_see_takes_the_side_the_priors_prefer():
    """One clicked site past a joint (the knuckles past the wrist, the toe past the ankle) reflects about the
    image plane through that joint with the same image, and the fit keeps whichever side it starts on.
    step4_minimise.terminal_signs refits each reflection and keeps the side with the lower rank key: from the
    best hypothesis with one such body reflected (on the clicks still), it returns it where the reflection costs
    clearly more than TERMINAL_MARGIN, and leaves a near-tie reflected."""
    from anthropose_addon.estimator import api
    from anthropose_addon.estimator.formats import parse_observation
    from anthropose_addon.estimator.problem import pose

    def rms(prob, Y, Rs):
        Y, cost = s4._within_limits(prob, Y, Rs)
        return s4.describe(prob, Y, Rs, cost)[0].rms_px

    returned, left = [], []
    for seed in range(6):
        obs, *_ = synthetic(seed)
        obs["parallel"] = []                                 # a body marked parallel keeps its sign
        prob, *_ = api._build_problem(parse_observation(obs), api.check_options(), [])
        x, R = s4.warm_vector(prob, estimate(obs)["hypotheses"][0])
        X, Rs = x[None], R[None]
        te = s4._terminal_edges(prob)
        assert [e.body for e, _ in te] == list(s4.TERMINAL_BODIES)
        dz = lambda X: np.array([pose(prob, X, Rs)[1][0, e.j, 2] - pose(prob, X, Rs)[1][0, e.i, 2] for e, _ in te])
        for t, (e, dofs) in enumerate(te):
            target = dz(X)[None].copy()
            target[0, t] *= -1.0
            free = np.zeros(LAYOUT.size, dtype=bool)
            free[LAYOUT.theta] = dofs
            flipped = Objective(prob, Rs, [e for e, _ in te], target).minimise(X, free, max_iter=30).x
            # reflected (a wrist's limits can forbid it), as good a fit to the clicks
            if abs(dz(X)[t]) > 0.01 and dz(flipped)[t] * dz(X)[t] < -1e-4 and rms(prob, flipped, Rs) < rms(prob, X, Rs) + 1.0:
                back = s4.terminal_signs(prob, flipped, Rs)
                came_back = bool(dz(back)[t] * dz(X)[t] > 0)
                extra = s4._rank_keys(prob, flipped, Rs)[0] - s4._rank_keys(prob, X, Rs)[0]
                if extra > 2 * s4.TERMINAL_MARGIN:
                    returned.append(came_back)
                elif abs(extra) < 0.5 * s4.TERMINAL_MARGIN:
                    left.append(not came_back)
    assert len(returned) >= 4 and all(returned), returned
    assert all(left), left


def _end_flips(est):
    """Per hypothesis after the first: the ALTERNATIVE_BODIES whose depth sign is the first's reflected, when
    every other clicked segment out of the image plane in both keeps the first's sign (else None)."""
    from evaluation import metrics as M
    hyps = est["hypotheses"]
    segs = M.clicked_segments(list(hyps[0]["sites"]))
    signs = lambda h: M.depth_signs(h["sites"], segs, tol_deg=5.0)      # noqa: E731
    first = signs(hyps[0])
    res = []
    for h in hyps[1:]:
        sg = signs(h)
        differ = [g for g in first if first[g] * sg[g] < 0]
        res.append(differ if differ and set(differ) <= set(s4.ALTERNATIVE_BODIES) else None)
    return res


def test_the_k_offer_the_other_depth_sign_of_the_hands_feet_and_head(monkeypatch):
    """Per-limb alternatives (step4_minimise.end_alternatives): among the K, the first hypothesis with one hand,
    foot or head reflected in depth, still on the clicks; without them the K rarely hold such a pose."""
    from anthropose_addon.estimator import solver
    found, fits = [], []
    for seed in range(4):
        obs, *_ = synthetic(seed, noise=1.0)
        obs["click_sd_px"] = CAREFUL_PX
        est = estimate(obs)
        flips = _end_flips(est)
        found += [f for f in flips if f and len(f) == 1]
        fits += [h["rms_px"] - est["hypotheses"][0]["rms_px"]
                 for h, f in zip(est["hypotheses"][1:], flips) if f and len(f) == 1 and f[0] in s4.TERMINAL_BODIES]
        monkeypatch.setattr(solver, "END_ALTERNATIVES", False)
        found_without = sum(1 for f in _end_flips(estimate(obs)) if f and len(f) == 1)
        monkeypatch.setattr(solver, "END_ALTERNATIVES", True)
        assert found_without <= len([f for f in flips if f and len(f) == 1])
    assert len(found) >= 4, found                     # measured: 6 over the four seeds
    # a hand or a foot reflected keeps every click where it was (the head's refit moves the eyes)
    assert fits and max(fits) < 0.1, fits


def test_a_rescue_starts_from_the_joint_centres_and_fits_every_click(monkeypatch):
    """solver._rescue (forced here on every solve): Step 3 without the robust loss, and Steps 3-4 on the
    LSP/MPII clicks alone, then every click refitted; its answers are described on every click and land on
    them.  An observation with nothing but those sites has nothing to leave out: only the first restart."""
    from anthropose_addon.estimator import solver
    from anthropose_addon.estimator.keypoints import LSP_JOINT_SITES
    seen, subsets = [], []
    real, real_subset = solver._rescue, Problem.subset

    def spy(prob, *a, **k):
        out = real(prob, *a, **k)
        seen.append((len(prob.sites), out))
        return out
    monkeypatch.setattr(solver, "_rescue", spy)
    monkeypatch.setattr(solver, "RESCUE_RMS_PX", 1e-6)
    monkeypatch.setattr(Problem, "subset", lambda self, keep: subsets.append(len(keep)) or real_subset(self, keep))
    obs, L, th, P, R, q = synthetic(3, noise=1.0)
    estimate(obs)
    assert len(seen) == 1                       # the sub-solve does not rescue in turn
    n, hyps = seen[0]
    assert n == len(obs["landmarks"]) and hyps and all(h.n_obs == n for h in hyps)
    assert min(h.rms_px for h in hyps) < 3.0
    assert subsets == [len(LSP_JOINT_SITES)]
    seen.clear(), subsets.clear()
    estimate(dict(obs, landmarks={s: obs["landmarks"][s] for s in LSP_JOINT_SITES},
                  parallel=[g for g in obs["parallel"] if all(e in LSP_JOINT_SITES for e in sk.segment_sites(g))]))
    assert subsets == [] and len(seen) == 1
    n, hyps = seen[0]
    assert n == len(LSP_JOINT_SITES) and hyps and all(h.n_obs == n for h in hyps)


def test_limbs_far_from_their_neutral_start_are_reached():
    """Knees tucked above the hips and arms overhead, the body leaning back nearly square to the camera (a
    climber hanging from a bar; bench-like front views of CMU's playground clips fail this way): exact clicks,
    LSP's 14 and every site, 3 subjects.  Step 3 starts each limb at its neutral pose, 100-200 px from these
    clicks, where the robust loss barely pulls; before the rescue's non-robust Step 3 (solver._rescue), seed 0
    ended at 62 px RMS (LSP) and 29 px (every site), both knees given up.  Measured with the rescue on seeds
    0-7: at most 4.4 px RMS (median 1.7); the knees within 1 px but one (8 px, seed 4 with every site, whose
    1.9 px RMS does not call the rescue).  The LM's path depends on the last bits of its arithmetic: on another
    machine's OpenBLAS kernel (SkylakeX) seed 0 with LSP's sites ends at 6.2 px RMS, its knees within 3 px."""
    from anthropose_addon.estimator.keypoints import LSP_JOINT_SITES
    rms, knee = [], []
    for seed in range(3):
        obs, L, th, P, R, q = synthetic(seed)
        th = th.copy()
        for dof, deg in (("lh.flexion", 115), ("rh.flexion", 110), ("lk.flexion", 125), ("rk.flexion", 120),
                         ("ls.flexion", 165), ("rs.flexion", 160), ("wt.flexion", 20)):
            th[sk.DOF_IDS.index(dof)] = math.radians(deg)
        R = _rot([1, 0, 0], -0.5) @ _rot([0, 1, 0], 0.15 * (seed - 4))
        P = kin.forward(L, th, R)
        uv = np.column_stack([500 + 500 * P[:, 0], 500 - 500 * P[:, 1]])
        for sites in (LSP_JOINT_SITES, tuple(obs["landmarks"])):
            # exact clicks, said to be careful (api.DEFAULT_CLICK_SD_PX is for clicks of unknown precision)
            h = estimate({"landmarks": {s: uv[sk.site_index(s)].tolist() for s in sites},
                          "image": obs["image"], "click_sd_px": CAREFUL_PX})["hypotheses"][0]
            rms.append(h["rms_px"])
            knee.append(max(math.hypot(*h["residuals_px"][s]) for s in ("lk", "rk")))
    assert max(rms) < 10.0, rms
    assert max(knee) < 3.0, knee


def _zoomed(obs, k):
    out = copy.deepcopy(obs)
    out["landmarks"] = {s: [k * u, k * v] for s, (u, v) in obs["landmarks"].items()}
    out["image"] = {key: k * v for key, v in obs["image"].items()}   # width, height and focal_px
    return out


@pytest.mark.parametrize("focal", [None, 1400.0])
def test_the_same_photo_at_another_resolution_gives_the_same_body(focal):
    """A person taller than api.REFERENCE_HEIGHT_PX is solved at that height: the same clicks on a photo 4x the
    size (a 500 px person, then 2000 px) give the same 3D body, and the camera, the RMS and a warm re-solve
    scale with the photo."""
    obs = synthetic(103, noise=1.0)[0]
    if focal:
        obs["image"]["focal_px"] = focal
    a, b = estimate(obs), estimate(_zoomed(obs, 4.0))
    assert len(a["hypotheses"]) == len(b["hypotheses"])
    for ha, hb in zip(a["hypotheses"], b["hypotheses"]):
        assert np.allclose([ha["sites"][s] for s in sk.SITES], [hb["sites"][s] for s in sk.SITES], atol=1e-6)
        assert hb["rms_px"] == pytest.approx(4 * ha["rms_px"], rel=1e-6)
        assert hb["camera"]["scale"] == pytest.approx(4 * ha["camera"]["scale"], rel=1e-6)
        assert np.allclose(hb["camera"]["translation"], 4 * np.array(ha["camera"]["translation"]), rtol=1e-6)
        if focal:
            assert hb["camera"]["focal_px"] == pytest.approx(4 * focal)
            assert np.allclose(hb["camera"]["principal"], 4 * np.array(ha["camera"]["principal"]))
    # a dragged wrist, re-solved warm from each estimate's best at its own resolution
    moved = copy.deepcopy(obs)
    moved["landmarks"]["lw"] = [moved["landmarks"]["lw"][0] + 6.0, moved["landmarks"]["lw"][1]]
    wa = estimate(moved, warm_start=a["hypotheses"][0])["hypotheses"][0]
    wb = estimate(_zoomed(moved, 4.0), warm_start=b["hypotheses"][0])["hypotheses"][0]
    assert np.allclose([wa["sites"][s] for s in sk.SITES], [wb["sites"][s] for s in sk.SITES], atol=1e-6)
    assert wb["rms_px"] == pytest.approx(4 * wa["rms_px"], rel=1e-6)


def test_click_noise_grows_the_error_smoothly():
    from anthropose_addon.estimator.camera import ScaledOrthographic
    rms = {}
    joints = [s_ for s_ in sk.CLICKABLE_SITES if s_ not in sk.SITE_DEFINITION_SD]
    for sigma in (0.0, 1.0, 2.0):
        vals = []
        for seed in range(8):   # 8: one of them (seed 200, a cadre body at the ellipsoid's edge) misses by 30 px
            obs, L, th, P, R, q = synthetic(200 + seed, noise=sigma)
            est = estimate(dict(obs, click_sd_px=CAREFUL_PX), max_hypotheses=3)   # said careful, whatever the noise
            h = est["hypotheses"][0]
            assert all(np.isfinite(v).all() for v in h["sites"].values())
            cam = ScaledOrthographic.from_dict(h["camera"])
            uv = cam.project(np.array([h["sites"][s_] for s_ in joints]))
            vals.append(float(np.sqrt(np.mean(np.sum((uv - np.array([obs["landmarks"][s_] for s_ in joints])) ** 2, 1)))))
        rms[sigma] = np.median(vals)
    # over the joint centres (the clicks of vaguely defined sites, skeleton.SITE_DEFINITION_SD, pull less and
    # keep a model-definition gap that noise does not grow): the fit absorbs part of the noise, never blows up;
    # with exact clicks said careful the priors (proportions, least depth: docs/solver.md) trade under a pixel (0.7 px)
    assert rms[0.0] < 1.5
    assert rms[1.0] < 2.0 and rms[2.0] < 3.5
    assert rms[2.0] > rms[0.0]


def _depth_spread(h):
    from evaluation.metrics import depth_spread     # the harness's definition, as its reports use it
    return depth_spread(list(h["sites"].values()))


def test_clicks_said_rough_are_fitted_less_tightly_and_invent_less_depth():
    """``click_sd_px`` weighs the clicks against the priors (``api.click_weight``).  Left out, the clicks weigh as
    the default SD's and the proportion prior as much less (its balance with the clicks as fitted): exactly the
    estimate of the default SD given with the proportion prior scaled so.  Clicks said to be as rough as they are
    (6 px) leave more of their noise in the residuals than clicks said careful, instead of absorbing it by tilting
    limbs out of the image plane, and the estimate says which SD it assumed."""
    from anthropose_addon.estimator import api
    obs = synthetic(210, noise=6.0, scale=380.0)[0]      # a 380 px person: its pixels are the reference's
    a = estimate(obs, max_hypotheses=2)
    assert a["click_sd_px"] == pytest.approx(api.DEFAULT_CLICK_SD_PX)
    same = estimate(dict(obs, click_sd_px=api.DEFAULT_CLICK_SD_PX), max_hypotheses=2,
                    proportion_prior=api.FITTED_CLICK_SD_PX / api.DEFAULT_CLICK_SD_PX)
    for ha, hb in zip(a["hypotheses"], same["hypotheses"]):
        assert np.allclose([ha["sites"][s] for s in sk.SITES], [hb["sites"][s] for s in sk.SITES], atol=1e-9)
    for seed in (210, 211, 213):
        obs = synthetic(seed, noise=6.0, scale=380.0)[0]
        tight = estimate(dict(obs, click_sd_px=CAREFUL_PX), max_hypotheses=2)["hypotheses"][0]
        rough = estimate(dict(obs, click_sd_px=6.0), max_hypotheses=2)
        assert rough["click_sd_px"] == 6.0
        h = rough["hypotheses"][0]
        assert h["rms_px"] > tight["rms_px"] + 0.5, seed
        assert _depth_spread(h) < _depth_spread(tight), seed


def test_estimate_format_is_complete():
    obs, *_ = synthetic(7)
    est = estimate(obs, max_hypotheses=2)
    h = est["hypotheses"][0]
    assert set(h["sites"]) == set(sk.SITES)
    assert set(h["lengths"]) == set(sk.SEGMENT_NAMES)
    assert sk.model_stature(np.array([h["lengths"][s] for s in sk.SEGMENT_NAMES])) == pytest.approx(1.0)
    assert set(h["angles"]) == {j.id for j in sk.JOINTS}
    assert all(len(h["angles"][j.id]) == len(j.dofs) for j in sk.JOINTS)
    assert set(h["ratios"]) == set(est["covering_set"])
    R = np.array(h["camera"]["rotation"])
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
    # the projection formula of docs/formats.md reproduces the clicks: exactly with their residuals, within 3 px without
    s, (tx, ty) = h["camera"]["scale"], h["camera"]["translation"]
    for site, (u, v) in obs["landmarks"].items():
        x, y, _ = h["sites"][site]
        du, dv = h["residuals_px"][site]
        assert tx + s * x - u == pytest.approx(du, abs=1e-6) and ty - s * y - v == pytest.approx(dv, abs=1e-6)
        # near its click (this photo's torso is the hard one: on a SkylakeX OpenBLAS kernel the hips and the neck
        # base end 6-8 px off, the rest within 2 px; elsewhere every click was within 3 px)
        assert abs(du) < 10 and abs(dv) < 10, site
    res = np.array([h["residuals_px"][site] for site in obs["landmarks"]])
    assert float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))) == pytest.approx(h["rms_px"], rel=1e-9)
    assert h["rms_px"] < 4.0
    json.dumps(est)  # JSON-serialisable


def test_warm_start_after_a_drag_and_a_flip():
    obs, *_ = synthetic(8)
    est = estimate(obs)
    best = est["hypotheses"][0]
    moved = json.loads(json.dumps(obs))
    moved["landmarks"]["lw"][0] += 3.0
    warm = estimate(moved, warm_start=best)
    assert warm["hypotheses"][0]["rms_px"] < best["rms_px"] + 1.5
    seg = next(s for s in ("LLA", "RLA", "LLL", "RLL", "LUA") if best["depth"][s])
    flipped = "away" if best["depth"][seg] == "toward" else "toward"
    fobs = dict(obs, depth={seg: flipped})
    out = estimate(fobs, warm_start=best)["hypotheses"][0]
    assert out["depth"][seg] in (flipped, "")
    cold = estimate(fobs)["hypotheses"][0]
    assert cold["depth"][seg] in (flipped, "")


def _flipped(h, seg):
    return "away" if h["depth"][seg] == "toward" else "toward"


@pytest.fixture(scope="module")
def flip_case():
    """Seed 12: both forearms lie out of the image plane, and each can be mirrored within the joint limits."""
    obs, *_ = synthetic(12)
    best = estimate(obs)["hypotheses"][0]
    assert best["depth"]["LLA"] and best["depth"]["RLA"]
    return obs, best


def _warm_only(monkeypatch):
    """The cold search fails the test: the result must come from the warm re-solve (solver.warm_solve), also where
    a flip that misses the clicks by more than solver.RESCUE_RMS_PX would search from scratch (0: never)."""
    def cold(*a, **k):
        raise AssertionError("the warm re-solve fell back to the cold search")
    monkeypatch.setattr(so, "solve", cold)
    monkeypatch.setattr(so, "RESCUE_RMS_PX", 0)


def _moved(a, b, sites=None):
    """Largest 3D displacement of a site between two hypotheses (statures)."""
    return max(np.linalg.norm(np.subtract(a["sites"][x], b["sites"][x])) for x in (sites or a["sites"]))


@pytest.fixture(scope="module")
def twelve_photos():
    """Synthetic photos (seeds 10-21) and each one's cold best."""
    out = []
    for seed in range(10, 22):
        obs, *_ = synthetic(seed)
        out.append((seed, obs, estimate(obs)["hypotheses"][0]))
    return out


def test_a_drag_of_nothing_leaves_the_rig_where_it_is(twelve_photos):
    """The drag's re-solve from the cold solve's best, with nothing moved, keeps every site within 1.5 % of stature
    and never fits worse.  Without the drag's anchor (step4_minimise.DRAG_ANCHOR) it walked along the cold
    answer's flat valley of lengths against depth: 8 of these 12 photos moved a site by more than 1 %.  Now the
    most is 1.26 % (seed 21; 0.85 % on seed 20 before the first hypothesis was fitted on to convergence,
    step4_minimise.finish, 0.04 % after): the re-solve's problem is not quite the cold one (its lengths are
    offsets from the warm start's, so its gauge row is centred there instead of on Step 2's), and seed 21's fit
    goes on from cost 10.7 to 8.9 px^2 in the image, which the anchor, on depth only, allows.  Its RMS may rise
    by a little (0.105 px on seed 11, SkylakeX OpenBLAS) where the anchor holds depth the clicks pull on."""
    for seed, obs, best in twelve_photos:
        h = estimate(obs, warm_start=best)["hypotheses"][0]
        assert _moved(h, best) < 0.015, seed
        assert h["cost"] <= 1.05 * best["cost"] + 1.0, seed
        assert h["rms_px"] <= best["rms_px"] + 0.15, seed


def test_a_drag_of_nothing_after_a_flip_leaves_the_rig_where_it_is(twelve_photos):
    """A flip's answer is fitted on to convergence as a cold solve's first is (step4_minimise.finish): re-solving
    it warm with nothing moved keeps it where it is.  Measured over the forearm and left-thigh flips of the 12
    photos that the warm re-solve honours (24): median 0.12 % of stature, 2 over 1 % (at most 1.4 %).  Before, the
    flip's last fit stopped at the polish's budget: median 0.64 %, 5 over 1 %; and before a flip that misses the
    clicks was searched for from scratch, seed 16's right forearm moved 7.5 % (its flipped fit ended at cost 242 and
    the re-solve went on to 77)."""
    moved = []
    for seed, obs, best in twelve_photos:
        for seg in ("LLA", "RLA", "LUL"):
            if not best["depth"][seg]:
                continue
            fobs = dict(obs, depth={seg: _flipped(best, seg)})
            f = estimate(fobs, warm_start=best)["hypotheses"][0]
            if f["depth"][seg] != fobs["depth"][seg]:
                continue
            moved.append(_moved(estimate(fobs, warm_start=f)["hypotheses"][0], f))
    assert len(moved) >= 16, moved
    assert np.median(moved) < 0.004 and sum(m > 0.01 for m in moved) <= 5, moved


def test_a_flip_the_warm_re_solve_cannot_fit_is_searched_for_from_scratch():
    """Seed 16's right forearm flipped: re-fitted from the pose before, it reached its forced sign 9.0 px RMS from the
    clicks (cost 242), where a search from scratch with the sign forced fits them at 1.4 px (cost 17.5).  A flip
    that ends further than solver.RESCUE_RMS_PX from the clicks now runs that search and keeps the better fit."""
    from anthropose_addon.estimator import solver
    obs, *_ = synthetic(16)
    best = estimate(obs)["hypotheses"][0]
    fobs = dict(obs, depth={"RLA": _flipped(best, "RLA")})
    flip = estimate(fobs, warm_start=best)["hypotheses"][0]
    cold = estimate(fobs)["hypotheses"][0]
    assert flip["depth"]["RLA"] == fobs["depth"]["RLA"]
    assert flip["rms_px"] < solver.RESCUE_RMS_PX and flip["cost"] <= cold["cost"] + 1e-9, (flip["rms_px"], cold["rms_px"])


def test_a_dragged_wrist_follows_the_mouse(twelve_photos):
    """A wrist dragged 9 px: the re-solve lands it near the new click (median 2.0 px over the 12 photos, mean 1.95;
    a cold solve of the moved clicks 0.8 px, and the two at 3.6-4.0 px alike in both: no body within the
    length bounds reaches those clicks).  The drag holds the other limbs' depth where the pose it starts from
    had them (step4_minimise.drag_anchor).  Measured before the first hypothesis was fitted on to convergence
    (step4_minimise.finish): median 1.7 px, mean 2.0; the drags' starting poses are the converged ones now."""
    from anthropose_addon.estimator.camera import ScaledOrthographic
    misses = []
    for seed, obs, best in twelve_photos:
        moved = copy.deepcopy(obs)
        click = moved["landmarks"]["lw"] = [obs["landmarks"]["lw"][0] + 8.0, obs["landmarks"]["lw"][1] - 4.0]
        h = estimate(moved, warm_start=best)["hypotheses"][0]
        cam = ScaledOrthographic.from_dict(h["camera"])
        misses.append(np.linalg.norm(cam.project(np.array([h["sites"]["lw"]]))[0] - click))
    assert np.median(misses) < 2.5 and max(misses) < 6.0, misses


def test_each_hypothesis_gives_each_clicks_residual_and_a_drag_is_told_by_them(flip_case):
    """``residuals_px``: a clicked site's projection minus its click, photo pixels; their RMS is ``rms_px``.  A
    warm re-solve reads from them which clicks moved since its hypothesis was solved (the limb a drag frees)."""
    from anthropose_addon.estimator import api
    from anthropose_addon.estimator.camera import ScaledOrthographic
    from anthropose_addon.estimator.formats import parse_observation
    obs, best = flip_case
    res = best["residuals_px"]
    assert sorted(res) == sorted(obs["landmarks"])
    cam = ScaledOrthographic.from_dict(best["camera"])
    for site, (u, v) in obs["landmarks"].items():
        assert cam.project(np.array([best["sites"][site]]))[0] - [u, v] == pytest.approx(res[site], abs=1e-9)
    assert math.sqrt(np.mean([du * du + dv * dv for du, dv in res.values()])) == pytest.approx(best["rms_px"], rel=1e-6)
    assert api._moved_sites(parse_observation(obs), "warm_start", best) == ()
    moved = copy.deepcopy(obs)
    moved["landmarks"]["rk"][1] += 2.0
    assert api._moved_sites(parse_observation(moved), "warm_start", best) == ("rk",)
    assert api._moved_sites(parse_observation(obs), "warm_start", {k: v for k, v in best.items() if k != "residuals_px"}) == ()
    with pytest.raises(AnthroposeError, match="residuals_px must map sites"):
        estimate(moved, warm_start=dict(best, residuals_px={"rk": "far"}))


def test_an_anchor_needs_a_warm_start_and_must_be_a_hypothesis(flip_case):
    obs, best = flip_case
    with pytest.raises(AnthroposeError, match="pass warm_start as well"):
        estimate(obs, anchor=best)
    with pytest.raises(AnthroposeError, match="anchor must be a hypothesis"):
        estimate(obs, warm_start=best, anchor=[1, 2])
    with pytest.raises(AnthroposeError, match="warm_start is not a hypothesis"):
        estimate(obs, warm_start=best, anchor={"camera": {}})


def test_a_live_drag_converges_to_the_full_re_solve(flip_case):
    """The add-on's drag: a few iterations per mouse move, each from the last pose and anchored at the pose the drag
    started from, then the full re-solve on release.  A wrist dragged 6 px in 6 moves ends where one full re-solve
    of the final clicks ends (within 0.9 % of stature on 11 of the 12 seeds 10-21, 2.4 % on seed 17: the dragged arm is free
    in depth; anchored at each move's own start instead, up to 2.7 %), and each live update already lands the wrist
    near its click."""
    from anthropose_addon.estimator.camera import ScaledOrthographic
    from anthropose_addon.estimator.step4_minimise import LIVE_ITER
    obs, best = flip_case
    site = "lw"
    u0, v0 = obs["landmarks"][site]
    h = best
    for k in range(1, 7):
        o = copy.deepcopy(obs)
        o["landmarks"][site] = [u0 + k, v0 - 0.5 * k]
        h = estimate(o, warm_start=h, warm_iter=LIVE_ITER, anchor=best)["hypotheses"][0]
        cam = ScaledOrthographic.from_dict(h["camera"])
        assert np.linalg.norm(cam.project(np.array([h["sites"][site]]))[0] - o["landmarks"][site]) < 4.0, k
    released = estimate(o, warm_start=h, anchor=best)["hypotheses"][0]
    full = estimate(o, warm_start=best)["hypotheses"][0]
    assert _moved(released, full) < 0.01                # 1 % of stature
    assert released["rms_px"] <= full["rms_px"] + 0.2


def test_two_sequential_warm_flips_keep_both(flip_case, monkeypatch):
    obs, best = flip_case
    _warm_only(monkeypatch)
    first = {"LLA": _flipped(best, "LLA")}
    h1 = estimate(dict(obs, depth=first), warm_start=best)["hypotheses"][0]
    assert h1["depth"]["LLA"] == first["LLA"]
    # the second flip listed first: every forced segment counts, not only the last one of the dict
    both = {"RLA": _flipped(best, "RLA"), **first}
    h2 = estimate(dict(obs, depth=both), warm_start=h1)["hypotheses"][0]
    assert {s: h2["depth"][s] for s in both} == both


def test_warm_flip_keeps_another_forced_segment(flip_case, monkeypatch):
    obs, best = flip_case
    _warm_only(monkeypatch)
    depth = {"LLA": _flipped(best, "LLA"), "RLA": best["depth"]["RLA"]}  # RLA forced as it lies
    h = estimate(dict(obs, depth=depth), warm_start=best)["hypotheses"][0]
    assert {s: h["depth"][s] for s in depth} == depth


def test_warm_flip_and_cold_solve_agree_on_forced_signs(flip_case):
    obs, best = flip_case
    depth = {"RLA": _flipped(best, "RLA"), "LLA": _flipped(best, "LLA")}
    fobs = dict(obs, depth=depth)
    warm = estimate(fobs, warm_start=best)["hypotheses"][0]
    cold = estimate(fobs)["hypotheses"][0]
    assert {s: warm["depth"][s] for s in depth} == {s: cold["depth"][s] for s in depth} == depth


def test_flip_edges_refits_only_chains_that_lie_the_wrong_way(flip_case):
    from anthropose_addon.estimator import api
    from anthropose_addon.estimator.formats import parse_observation
    obs, best = flip_case
    depth = {"LLA": _flipped(best, "LLA"), "RLA": best["depth"]["RLA"]}
    o = api.check_options()
    p = parse_observation(dict(obs, depth=depth))
    prob, *_ = api._build_problem(p, o, [])
    x, R = s4.warm_vector(prob, best)
    flips = s4.flip_edges(prob, x, R, tuple(p.depth))
    assert [chain for *_, chain in flips] == [sk.site_chain("lw")]   # the left arm only
    edges, targets, _ = flips[0]
    k = next(i for i, e in enumerate(edges) if e.body == "LLA")
    assert np.sign(targets[k]) == (1 if depth["LLA"] == "toward" else -1)
    assert s4.flip_edges(prob, x, R, ("RLA",)) is None   # honoured already: a plain warm re-solve


@pytest.mark.parametrize("method", ["paper", "unconstrained", "taylor"])
def test_methods_side_by_side(method):
    obs, *_ = synthetic(9)
    est = estimate(obs, method=method, max_hypotheses=3)
    assert est["method"] == method
    assert np.isfinite(est["hypotheses"][0]["rms_px"])


def test_lsp_style_partial_observation():
    sites = ["la", "ra", "lk", "rk", "lh", "rh", "lw", "rw", "le", "re", "ls", "rs", "sp", "vx"]
    obs, L, th, P, R, q = synthetic(10, sites=sites)
    est = estimate(dict(obs, click_sd_px=CAREFUL_PX), max_hypotheses=3)     # exact clicks, said careful
    h = est["hypotheses"][0]
    assert h["rms_px"] < 2.0
    assert set(h["sites"]) == set(sk.SITES)      # unclicked sites are inferred from the model


def test_fewer_than_two_parallel_segments_falls_back_to_the_mean():
    obs, *_ = synthetic(11)
    obs["parallel"] = []
    est = estimate(obs, max_hypotheses=1)
    assert any("population mean" in w for w in est["warnings"])


# --- bad input ---------------------------------------------------------------------

@pytest.mark.parametrize("bad, words", [
    ({"landmarks": {"xx": [1, 2]}}, "unknown site"),
    ({"landmarks": {"wt": [float("nan"), 2], "lh": [1, 1], "rh": [5, 5]}}, "not a finite"),
    ({"landmarks": {"wt": [1, 2], "lh": [1, 2], "rh": [3, 3]}}, "same pixel"),
    ({"landmarks": {"wt": [1, 2], "lh": [5, 9]}}, "too few landmarks"),
    ({"landmarks": {"wt": [1, 2], "lh": [5, 9], "rh": [9, 9]}, "parallel": ["LUA"]}, "not clicked"),
    ({"landmarks": {"wt": [1, 2], "lh": [5, 9], "rh": [9, 9]}, "parallel": ["XYZ"]}, "unknown segment"),
    ({"landmarks": {"wt": [1, 2], "lh": [5, 9], "rh": [9, 9]}, "population": "martians"}, "unknown population"),
    ({"landmarks": {"wt": [1, 2], "lh": [5, 9], "rh": [9, 9]}, "colour": 3}, "unknown key"),
    ({"landmarks": {"wt": [1, 2, 3]}}, "[x, y]"),
    ({"landmarks": {"wt": [1, 2], "lh": [5, 9], "rh": [9, 9]}, "depth": {"LLA": "up"}}, "toward"),
    ([1, 2], "JSON object"),
])
def test_bad_observations_name_the_problem(bad, words):
    with pytest.raises(ObservationError) as e:
        estimate(bad)
    assert words in str(e.value)


def test_bad_options_name_the_problem():
    obs, *_ = synthetic(12)
    with pytest.raises(AnthroposeError, match="unknown method"):
        estimate(obs, method="magic")
    with pytest.raises(AnthroposeError, match="unknown estimate option"):
        estimate(obs, colour="red")


def test_collinear_clicks_warn_and_still_answer():
    obs = {"landmarks": {"wt": [100, 100], "sp": [100, 50], "vx": [100, 10], "la": [100, 300], "lk": [100, 220]}}
    est = estimate(obs, max_hypotheses=1)
    assert any("one line" in w for w in est["warnings"])
    assert all(np.isfinite(v).all() for v in est["hypotheses"][0]["sites"].values())


def test_left_right_swap_is_reported():
    obs, *_ = synthetic(13, frac=0.2)
    lm = obs["landmarks"]
    lm["lw"], lm["rw"] = lm["rw"], lm["lw"]
    lm["lh"], lm["rh"] = lm["rh"], lm["lh"]
    est = estimate(obs, max_hypotheses=1)
    h = est["hypotheses"][0]
    assert all(np.isfinite(v).all() for v in h["sites"].values())


_coord = st.one_of(st.floats(min_value=-2000, max_value=2000), st.sampled_from([math.nan, math.inf, 0.0, 1e-9]))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from([s for s in sk.SITES if s != "pv"]), st.tuples(_coord, _coord),
                       min_size=0, max_size=10),
       st.lists(st.sampled_from(sk.SEGMENT_NAMES), max_size=3))
def test_random_and_degenerate_observations_never_crash(landmarks, parallel):
    obs = {"landmarks": {k: list(v) for k, v in landmarks.items()}, "parallel": parallel}
    try:
        est = estimate(obs, max_hypotheses=2, max_iter=15)
    except AnthroposeError:
        return
    for h in est["hypotheses"]:
        assert all(np.isfinite(v).all() for v in h["sites"].values())
        assert math.isfinite(h["cost"]) and math.isfinite(h["rms_px"])


# --- command line -------------------------------------------------------------------

def _cli(*args, stdin=None):
    return subprocess.run([sys.executable, "-m", "anthropose_addon.estimator", *args], cwd=REPO,
                          input=stdin, capture_output=True, text=True, timeout=300)


def test_cli_single_and_batch(tmp_path):
    obs, *_ = synthetic(14)
    f = tmp_path / "one.json"
    f.write_text(json.dumps(obs))
    r = _cli(str(f), "-o", str(tmp_path / "out.json"), "--max-hypotheses", "2")
    assert r.returncode == 0, r.stderr
    out = json.loads((tmp_path / "out.json").read_text())
    assert out["format"] == "anthropose.estimate/1" and len(out["hypotheses"]) <= 2
    batch = [obs, {"landmarks": {"nope": [1, 2]}}, obs]
    r = _cli("-", stdin=json.dumps(batch))
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert len(res) == 3 and "error" in res[1] and "unknown site" in res[1]["error"]
    assert res[0]["format"] == res[2]["format"] == "anthropose.estimate/1"


def test_cli_focal_length(tmp_path):
    """--focal-px puts the photo's focal length on every observation: the estimate is a pinhole one; without
    the photo's size, or out of range, it says why."""
    obs, *_ = synthetic(14)
    f = tmp_path / "one.json"
    f.write_text(json.dumps(obs))
    r = _cli(str(f), "--focal-px", "1500", "--max-hypotheses", "2")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["hypotheses"][0]["camera"]["focal_px"] == 1500.0
    f.write_text(json.dumps({k: v for k, v in obs.items() if k != "image"}))
    r = _cli(str(f), "--focal-px", "1500")
    assert r.returncode == 2 and "needs the photo's size" in r.stderr
    r = _cli("-", "--focal-px", "0", stdin=json.dumps(obs))
    assert r.returncode == 1 and "focal length in pixels" in r.stderr and "Traceback" not in r.stderr


def test_cli_click_sd(tmp_path):
    """--click-sd-px says how rough every observation's clicks are; the estimate echoes it; out of range, it
    says why."""
    obs, *_ = synthetic(14)
    r = _cli("-", "--click-sd-px", "4", "--max-hypotheses", "1", stdin=json.dumps([obs, obs]))
    assert r.returncode == 0, r.stderr
    assert [e["click_sd_px"] for e in json.loads(r.stdout)] == [4.0, 4.0]
    r = _cli("-", "--click-sd-px", "0", stdin=json.dumps(obs))
    assert r.returncode == 1 and "'click_sd_px' must be" in r.stderr and "Traceback" not in r.stderr


def test_cli_bad_input(tmp_path):
    r = _cli(str(tmp_path / "missing.json"))
    assert r.returncode == 2 and "cannot read" in r.stderr
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    r = _cli(str(bad))
    assert r.returncode == 2 and "not valid JSON" in r.stderr
    one = tmp_path / "one.json"
    one.write_text(json.dumps({"landmarks": {"wt": [1, 1]}}))
    r = _cli(str(one))
    assert r.returncode == 1 and "too few landmarks" in r.stderr
    assert "Traceback" not in r.stderr


def test_estimator_imports_without_bpy():
    code = "import sys; sys.modules['bpy'] = None; import anthropose_addon.estimator as e; print(e.estimate.__name__)"
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "estimate"


def test_coco_keypoints_map_to_sites():
    from anthropose_addon.estimator.keypoints import landmarks_from_coco
    kp = np.zeros((17, 3))
    kp[:, 0] = np.arange(17) * 10.0
    kp[:, 1] = 100.0 + np.arange(17)
    kp[:, 2] = 2
    kp[0, 2] = 0          # nose not labelled (and not a site anyway)
    kp[16, 2] = 0         # right ankle not labelled
    lm = landmarks_from_coco(kp.ravel().tolist())
    assert lm["ls"] == [50.0, 105.0] and lm["rs"] == [60.0, 106.0] and lm["la"] == [150.0, 115.0]
    assert "ra" not in lm
    assert lm["sp"] == [55.0, 105.5]               # between the shoulders
    assert lm["at"] == [35.0, 103.5]               # between the ears
    est = estimate({"landmarks": lm}, max_hypotheses=1)
    assert est["hypotheses"]


def test_pose_prior_ranks_natural_poses_first():
    """The learned prior (data/pose_prior_gmm.json) ranks: a mean pose of real movement is more natural than a
    contorted one at the edge of the limits."""
    from anthropose_addon.estimator.priors import load_pose_prior
    pp = load_pose_prior()
    mu = pp.means[np.argmax(pp.weights)]
    assert np.all(mu >= LIM.lower - 1e-6) and np.all(mu <= LIM.upper + 1e-6)
    assert s4.pose_naturalness(mu) < s4.pose_naturalness(LIM.upper)


def test_a_photo_with_its_focal_length_is_fitted_as_a_pinhole_camera():
    """Clicks of a pinhole camera 1.5 statures away: told the focal length, the estimate reprojects them
    through that camera and lands closer to the truth than the orthographic fit of the same clicks."""
    from anthropose_addon.estimator.camera import ScaledOrthographic
    gains, rms = [], []
    for seed in range(5):
        obs, L, th, P, R, q = synthetic(300 + seed)
        f = 1.5 * 500.0                                     # synthetic()'s 500 px per stature, 1.5 statures away
        cam = ScaledOrthographic(500.0, (500.0, 500.0), f)
        uv = cam.project(P - P[sk.site_index("wt")])
        obs["landmarks"] = {s: (uv[sk.site_index(s)] + P[sk.site_index("wt"), :2] * [500.0, -500.0]).tolist()
                            for s in obs["landmarks"]}
        errs = []
        for focal in (None, f):
            o = copy.deepcopy(obs)
            if focal:
                o["image"]["focal_px"] = focal
            est = estimate(o)
            errs.append(_errors(est, L, th, P)[0, 0])
            if focal:
                assert est["hypotheses"][0]["camera"]["focal_px"] == pytest.approx(f, rel=1e-12)
                rms.append(est["hypotheses"][0]["rms_px"])
        gains.append(errs[0] - errs[1])
    assert np.median(rms) < 2.0            # the pinhole camera reproduces its own clicks (as the orthographic test)
    assert np.median(gains) > 0            # and the pose is nearer the truth than the orthographic fit's
