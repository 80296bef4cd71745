"""The estimator's parts on their own: the parameter layout, the objective's blocks, the batched LM and the
skeleton tables the steps derive."""

import dataclasses

import numpy as np
import pytest

from anthropose_addon.estimator import kinematics as kin, skeleton as sk, step3_initial_poses as s3
from anthropose_addon.estimator.layout import LAYOUT
from anthropose_addon.estimator.lm import GAIN, MAX_ITER, SMALL_STEP, levenberg_marquardt
from anthropose_addon.estimator.limits import joint_limits
from anthropose_addon.estimator.objective import Objective
from anthropose_addon.estimator.priors import load_pose_prior
from anthropose_addon.estimator.problem import Problem

LIM = joint_limits()


# --- the parameter layout ---------------------------------------------------------

def test_layout_slots_cover_the_vector_once():
    parts = ["log_scale", "translation", "root", "theta", "lengths"]
    count = sum(LAYOUT.mask(p).astype(int) for p in parts)
    assert LAYOUT.size == 6 + len(sk.DOFS) + len(sk.LENGTH_TYPES) == 60
    assert np.all(count == 1)
    assert np.array_equal(LAYOUT.rotations, LAYOUT.mask("root", "theta"))
    assert LAYOUT.mask("translation").nonzero()[0].tolist() == [LAYOUT.tx, LAYOUT.ty]
    x = LAYOUT.vector(480.0, (10.0, -3.0), theta=np.full(LAYOUT.n_dof, 0.2))
    assert LAYOUT.scale(x[None])[0] == pytest.approx(480.0)
    assert x[LAYOUT.translation].tolist() == [10.0, -3.0]
    assert np.all(x[LAYOUT.theta] == 0.2) and np.all(x[LAYOUT.lengths] == 0) and np.all(x[LAYOUT.root] == 0)


# --- the objective's blocks ---------------------------------------------------------

def _problem(rng, **kw):
    pop_L = np.linspace(0.05, 0.3, 22)
    L = pop_L / sk.model_stature(pop_L)
    th = np.clip(rng.normal(0, 0.4, LAYOUT.n_dof), LIM.lower, LIM.upper)
    R = kin.rotation_matrix(np.array([[0, 1.0, 0]]), np.array([0.4]))[0]
    P = kin.forward(L, th, R)
    sites = ("wt", "lh", "rh", "sp", "ls", "rs", "le", "re", "lw", "rw", "lk", "rk", "la", "ra", "at", "vx")
    uv = np.array([[500 + 480 * P[sk.site_index(s), 0], 500 - 480 * P[sk.site_index(s), 1]] for s in sites])
    uv += rng.normal(0, 2.0, uv.shape)
    lt = np.log(L[[sk.segment_index(segs[0]) for _, segs in sk.LENGTH_TYPES]])
    W = rng.normal(0, 3.0, (12, LAYOUT.n_types))
    prob = Problem(sites=sites, uv=uv, lengths0=L, log_bounds=np.column_stack([lt - 0.02, lt + 0.02]),
                   limits=np.column_stack([LIM.lower, LIM.upper]),
                   ratios=[([sk.segment_index("LLA")], [sk.segment_index("LUA")], 0.5, 0.6)],
                   forced={"LLA": 1, "RUL": -1}, parallel=("LUA",), proportion_mean=np.zeros(LAYOUT.n_types),
                   proportion_whiten=W, proportion_weight=1.0, flat_weight=0.1, parallel_weight=1.0, **kw)
    return prob, th, R


def _objectives(prob, R, rng):
    """Two objectives that between them hold every block (the learned and the quadratic angle prior exclude
    each other)."""
    edges = s3.make_edges(prob, 480.0)
    targets = np.array([[(-1) ** k * e.dz for k, e in enumerate(edges)]])
    ii = np.array([e.i for e in edges])
    jj = np.array([e.j for e in edges])
    signs = (ii, jj, rng.choice([-1.0, 1.0], (1, len(edges))))
    flat = (ii, jj, np.full(len(edges), 0.1))
    a = Objective(prob, R[None], edges, targets, pose_prior=(load_pose_prior(), 0.5), signs=signs, flat=flat)
    b = Objective(prob, R[None], angle_prior=(np.full(LAYOUT.n_dof, 2.0), np.full(LAYOUT.n_dof, 0.1)))
    return a, b


def _start(prob, th, rng):
    x = LAYOUT.vector(470.0, (505.0, 498.0), theta=th + rng.normal(0, 0.1, len(th)),
                      lengths=rng.normal(0, 0.04, LAYOUT.n_types))
    x[LAYOUT.theta][:3] = LIM.upper[:3] + 0.05          # some limits violated (their hinge active)
    x[LAYOUT.root] = rng.normal(0, 0.2, 3)
    return x[None]


def test_every_block_jacobian_matches_finite_differences():
    rng = np.random.default_rng(7)
    prob, th, R = _problem(rng)
    X = _start(prob, th, rng)
    seen = set()
    for obj in _objectives(prob, R, rng):
        blocks = obj.jacobians(X)
        eps = 1e-6
        for name, (r, J) in blocks.items():
            sl = obj.offsets[name]
            assert np.allclose(obj.residuals(X)[:, sl], r)
            Jfd = np.empty((r.shape[1], LAYOUT.size))
            for p in range(LAYOUT.size):
                d = np.zeros_like(X)
                d[0, p] = eps
                Jfd[:, p] = (obj.residuals(X + d)[0, sl] - obj.residuals(X - d)[0, sl]) / (2 * eps)
            scale = max(1.0, np.abs(Jfd).max())
            assert np.allclose(J[0], Jfd, atol=1e-4 * scale, rtol=1e-4), name
            if np.abs(r).max() > 0:          # a hinge is checked only where it is active
                seen.add(name)
        # the normal equations are J^T J and J^T r of the blocks stacked, diagonal rows included
        Jall = np.concatenate([J for _, J in blocks.values()], axis=1)[0]
        r_all, H, g = obj.normal_equations(X, None, np.arange(LAYOUT.size))
        assert np.allclose(H[0], Jall.T @ Jall) and np.allclose(g[0], Jall.T @ r_all[0])
    assert seen >= {"image", "gauge", "depth", "forced", "limits", "length_bounds", "pose_prior", "angle_prior", "ratios",
                    "signs", "least_depth", "proportions"}


def test_the_pinhole_image_block_matches_finite_differences():
    """With a focal length (a near camera: 1.5 statures at this scale) the image rows see depth."""
    for principal in (None, np.array([420.0, 560.0])):   # the axis through the waist, or off it
        rng = np.random.default_rng(8)
        prob, th, R = _problem(rng, focal_px=1.5 * 480.0, principal=principal)
        X = _start(prob, th, rng)
        obj = Objective(prob, R[None])
        r, J = obj.jacobians(X)["image"]
        eps = 1e-6
        Jfd = np.stack([(obj.residuals(X + eps * np.eye(LAYOUT.size)[p])[0, obj.offsets["image"]]
                         - obj.residuals(X - eps * np.eye(LAYOUT.size)[p])[0, obj.offsets["image"]]) / (2 * eps)
                        for p in range(LAYOUT.size)], axis=1)
        assert np.allclose(J[0], Jfd, atol=1e-4 * max(1.0, np.abs(Jfd).max()), rtol=1e-4), principal
    # the same pose seen orthographically projects differently: depth moves the sites
    ortho = Objective(dataclasses.replace(prob, focal_px=np.inf), R[None])
    sl = obj.offsets["image"]
    assert np.abs(ortho.residuals(X)[0, sl] - obj.residuals(X)[0, sl]).max() > 1.0


def test_robust_image_gradient_is_exact():
    """With the Cauchy loss, g of the normal equations is half the gradient of the cost (IRLS)."""
    rng = np.random.default_rng(3)
    prob, th, R = _problem(rng, robust_px=4.0)
    prob.uv[2] += 40.0                                   # one mis-click, far into the loss's tail
    X = _start(prob, th, rng)
    obj = Objective(prob, R[None])
    _, _, g = obj.normal_equations(X, None, np.arange(LAYOUT.size))
    cost = lambda Z: float((obj.residuals(Z) ** 2).sum())   # noqa: E731
    eps = 1e-6
    fd = np.array([(cost(X + eps * np.eye(LAYOUT.size)[p]) - cost(X - eps * np.eye(LAYOUT.size)[p])) / (2 * eps)
                   for p in range(LAYOUT.size)])
    assert np.allclose(g[0], 0.5 * fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max())


# --- the batched Levenberg-Marquardt -----------------------------------------------

class Rosenbrock:
    """Lane b: r = (x0 - a_b, 10 (x1 - x0^2)), minimum at (a_b, a_b^2); counts its calls."""

    def __init__(self, a):
        self.a, self.calls = np.asarray(a, float), 0

    def __call__(self, X, lanes, free):
        self.calls += 1
        r = np.stack([X[:, 0] - self.a[lanes], 10 * (X[:, 1] - X[:, 0] ** 2)], axis=1)
        if free is None:
            return r
        J = np.zeros((len(lanes), 2, 2))
        J[:, 0, 0] = 1.0
        J[:, 1, 0] = -20 * X[:, 0]
        J[:, 1, 1] = 10.0
        J = J[:, :, free]
        Jt = J.transpose(0, 2, 1)
        return r, Jt @ J, (Jt @ r[..., None])[..., 0]


def test_lm_converges_on_a_batch_and_says_so():
    a = np.array([1.0, -0.5, 2.0])
    fun = Rosenbrock(a)
    res = levenberg_marquardt(fun, np.tile([-1.2, 1.0], (3, 1)), np.ones(2, bool), max_iter=200, tol=1e-12)
    assert np.allclose(res.x[:, 0], a, atol=1e-2) and np.allclose(res.x[:, 1], a ** 2, atol=5e-2)
    assert np.all(res.converged) and res.success
    assert np.all(np.isin(res.status, [GAIN, SMALL_STEP]))
    assert np.all((res.iterations > 1) & (res.iterations < 200))
    assert res.nfev == fun.calls
    assert np.allclose(res.cost, (fun(res.x, np.arange(3), None) ** 2).sum(axis=1))


def test_lm_reports_the_iteration_limit():
    fun = Rosenbrock([1.0, 1.0])
    X0 = np.array([[-1.2, 1.0], [1.001, 1.0]])        # lane 1 starts next to its minimum
    res = levenberg_marquardt(fun, X0, np.ones(2, bool), max_iter=2)
    assert not res.converged[0] and res.status[0] == MAX_ITER and res.iterations[0] == 2
    assert res.converged[1] and res.iterations[1] == 1   # it stopped, and was counted, at its first step
    assert "iteration limit reached: 1 of 2 lanes" in res.message
    assert not res.success
    assert np.all(X0 == [[-1.2, 1.0], [1.001, 1.0]])   # the start is not modified


def test_lm_limits_the_step_of_the_parameters_it_is_told_to():
    fun = Rosenbrock([5.0])
    res = levenberg_marquardt(fun, np.array([[0.0, 0.0]]), np.ones(2, bool), max_iter=1,
                              step_limited=np.array([True, False]), max_step=0.1)
    assert abs(res.x[0, 0]) <= 0.1 + 1e-12
    free = np.array([True, False])                      # a fixed parameter never moves
    res = levenberg_marquardt(Rosenbrock([5.0]), np.array([[0.0, 0.3]]), free, max_iter=20)
    assert res.x[0, 1] == 0.3 and res.x[0, 0] != 0.0


# --- skeleton tables the steps derive ----------------------------------------------

def test_rigid_bodies_are_rigid_and_cover_the_clickable_sites():
    rng = np.random.default_rng(0)
    L = np.linspace(0.05, 0.3, 22)
    poses = [kin.forward(L, rng.uniform(LIM.lower, LIM.upper)) for _ in range(3)]
    for body in sk.RIGID_BODIES:
        idx = [sk.site_index(s) for s in body.sites]
        d = [np.linalg.norm(P[idx][:, None] - P[idx][None], axis=-1) for P in poses]
        assert np.allclose(d[0], d[1]) and np.allclose(d[0], d[2]), body.id
        assert all(sk.site_chain(s) in (body.chain, s3.TORSO) for s in body.sites[1:]), body.id
    covered = {s for b in sk.RIGID_BODIES for s in b.sites}
    assert covered == set(sk.SITES) - {"pv", "lc", "rc"}
    # a chain's DOFs move only its own sites (limbs do not interact once the torso is placed, §4.4)
    for c in range(1, s3.N_CHAINS):
        moved = kin.KINEMATICS.dof_moved[s3.CHAIN_DOFS[c]].any(axis=0)
        assert {sk.site_chain(sk.SITES[k]) for k in np.flatnonzero(moved)} == {c}


def test_mbr_first_prefers_the_pose_the_near_ties_agree_on():
    from types import SimpleNamespace
    from anthropose_addon.estimator import step4_minimise as s4
    st = sk.model_stature(np.full(len(sk.SEGMENT_NAMES), 100.0))
    base = sk.rest_sites(np.full(len(sk.SEGMENT_NAMES), 100.0))
    def hyp(key, dz):
        P = np.array(base, float)
        P[sk.site_index("lw"), 2] += dz * st
        return SimpleNamespace(rank_key=key, sites=P, lengths=np.full(len(sk.SEGMENT_NAMES), 100.0))
    # the best key is an outlier (wrist 30 % of stature in front); two nearly as good agree on a flat wrist,
    # and of the two the better key is chosen
    hyps = [hyp(10.0, 0.3), hyp(12.0, 0.0), hyp(13.0, 0.0)]
    assert s4.mbr_first(hyps) == 1
    # a clear winner stays first: the others weigh nothing at a gap of 20 temperatures
    far = [hyp(10.0, 0.3), hyp(10.0 + 20 * s4.MBR_TEMPERATURE, 0.0), hyp(10.0 + 21 * s4.MBR_TEMPERATURE, 0.01)]
    assert s4.mbr_first(far) == 0
    # only the clicked sites count: with the wrist unclicked the three are one pose, the best key wins
    clicked = [sk.site_index(s) for s in ("ls", "rs", "lh", "rh")]
    assert s4.mbr_first(hyps, clicked) == 0


def test_the_first_hypothesis_lands_on_the_clicks():
    """The MBR choice is made among hypotheses within FIT_GATE_PX of the best fit: a pose the other
    hypotheses agree on, but 10 px off the clicks, is not returned first."""
    from types import SimpleNamespace
    from anthropose_addon.estimator import step4_minimise as s4
    L = np.full(len(sk.SEGMENT_NAMES), 100.0)
    st = sk.model_stature(L)
    base = sk.rest_sites(L)
    def hyp(key, dz, rms):
        P = np.array(base, float)
        P[sk.site_index("lw"), 2] += dz * st
        return SimpleNamespace(rank_key=key, sites=P, lengths=L, rms_px=rms)
    # the best key and its twin agree on a flat wrist, but both miss the clicks by 10 px; the outlier fits
    hyps = [hyp(10.0, 0.0, 10.0), hyp(11.0, 0.0, 10.0), hyp(12.0, 0.3, 0.5)]
    assert s4.distinct(hyps, 3)[0] is hyps[2]
    # within the gate the near-ties' agreement wins again
    for h in hyps[:2]:
        h.rms_px = 0.5 + s4.FIT_GATE_PX / 2
    assert s4.distinct(hyps, 3)[0] is hyps[0]


def test_definition_weights_ease_the_neck_only():
    from anthropose_addon.estimator.objective import definition_weights
    w = definition_weights(["sp", "ls", "lw", "vx"], 0.015)
    d = sk.SITE_DEFINITION_SD["sp"]
    assert np.isclose(w[0], 1 / np.sqrt(1 + (d / 0.015) ** 2)) and w[0] < 0.5
    assert np.all(w[1:] == 1.0)       # joint centres and the head top: as hard as a click
    assert np.all(definition_weights(list(sk.CLICKABLE_SITES), 0.015) <= 1.0)


def test_a_neck_clicked_off_the_model_yields_to_the_joints(monkeypatch):
    """The neck base clicked 3 % of stature above where the model puts it (where LSP annotators click it, above
    the shoulder line): with its definition SD the fit leaves more of that gap at the neck than when the neck
    counts as a joint centre, on 7 of 8 seeds and by a median 3.6 px (the joints' own gaps depend on each seed's
    local minimum: on seed 107 the eased fit lands in one that also fits the neck, 0.9 px against 1.5)."""
    from anthropose_addon.estimator import estimate
    from anthropose_addon.estimator.camera import ScaledOrthographic
    from test_estimator import synthetic

    def neck_gap(seed):
        obs, *_ = synthetic(seed, scale=500.0)
        obs["landmarks"]["sp"][1] -= 0.03 * 500.0           # image y points down: 15 px higher
        h = estimate(obs)["hypotheses"][0]
        uv = ScaledOrthographic.from_dict(h["camera"]).project(np.asarray(h["sites"]["sp"], float)[None])[0]
        return float(np.linalg.norm(uv - obs["landmarks"]["sp"]))

    seeds = range(101, 109)
    eased = [neck_gap(s) for s in seeds]
    monkeypatch.delitem(sk.SITE_DEFINITION_SD, "sp")
    hard = [neck_gap(s) for s in seeds]
    assert sum(e > h for e, h in zip(eased, hard)) >= 7
    assert np.median(np.subtract(eased, hard)) > 2.0   # pixels of the 15


def test_the_estimate_warns_of_a_forced_sign_it_could_not_hold_and_of_missed_clicks():
    """api._result_warnings: a forced segment the best pose does not hold is named with the side asked and the side
    it lies; a best pose far from its clicks says by how much and what to check; a good one says nothing."""
    from anthropose_addon.estimator import api
    from anthropose_addon.estimator.formats import parse_observation
    obs = parse_observation({"landmarks": {"ls": [0, 0], "le": [0, 40], "lw": [0, 80], "rs": [30, 0]},
                             "depth": {"LLA": "toward"}})
    good = {"depth": {"LLA": "toward"}, "rms_px": 1.0, "camera": {"scale": 400.0}}
    assert api._result_warnings(obs, good) == []
    bad = {"depth": {"LLA": "away"}, "rms_px": 12.5, "camera": {"scale": 400.0}}
    w = api._result_warnings(obs, bad)
    assert len(w) == 2
    assert w[0].startswith("LLA could not be turned toward the camera") and w[0].endswith("it lies away")
    assert "12.5 px RMS" in w[1] and "swapped left/right" in w[1]
    flat = {"depth": {}, "rms_px": 1.0, "camera": {"scale": 400.0}}
    assert api._result_warnings(obs, flat)[0].endswith("nearly parallel to the image")
