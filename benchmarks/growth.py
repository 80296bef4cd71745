"""Growth study: solve time and candidate poses vs the number of clicked rigid-body edges ("segments").

Sites are added one at a time in :data:`_inputs.GROWTH_ORDER` (each adds one edge between two clicked sites of
one rigid body).  For each subset: the edges, the branching ones (both depth signs worth trying), 2^branching
sign combinations an exhaustive search would visit, the lanes the solver actually evaluates
(``step3_initial_poses.initial_poses``: phase A one lane per torso seed, phase B torso seeds x max_limb 2^k), the candidates
handed to the refinement, and the wall time of ``initial_poses`` and of a whole cold ``estimate``.
"""

from __future__ import annotations

import statistics
import time

from anthropose_addon.estimator import api, estimate, step3_initial_poses as s3
from anthropose_addon.estimator.formats import parse_observation

from . import _inputs


def _problem(obs):
    o = api._check_options({})
    parsed = parse_observation(obs)
    prob, *_ = api._build_problem(parsed, o, [])
    s0, _ = s3.initial_scale(prob, parsed.parallel)
    return prob, s0, s3.initial_translation(prob)


def run(trial_index=0, reps=None) -> list[dict]:
    reps = reps or (1 if _inputs.QUICK else 3)
    t = _inputs.trial(trial_index)
    rows = []
    for k in range(3, len(_inputs.GROWTH_ORDER) + 1):
        sites = _inputs.GROWTH_ORDER[:k]
        obs = _inputs.subset_observation(t, sites)
        prob, s0, t0 = _problem(obs)
        edges = s3.make_edges(prob, s0)
        used = [e for e in edges if e.branch or e.forced or e.dz == 0.0]
        n_branch = sum(e.branch for e in edges)
        with api._SingleThreadBLAS():
            seeds, _ = s3.torso_hypotheses(prob, s0, t0, used)
            ip_times = []
            for _ in range(reps):
                c0 = time.perf_counter()
                cand = s3.initial_poses(prob, s0, t0)
                ip_times.append(time.perf_counter() - c0)
        est_times = []
        for _ in range(reps):
            c0 = time.perf_counter()
            estimate(obs)
            est_times.append(time.perf_counter() - c0)
        lanes_b = int(cand.lanes["X"].shape[0])
        rows.append({
            "n_sites": k, "added": sites[-1], "n_edges": len(edges), "n_branching": n_branch,
            "sign_combinations": 2 ** n_branch, "lanes_phase_a": len(seeds), "lanes_phase_b": lanes_b,
            "lanes_total": len(seeds) + lanes_b, "torso_seeds_kept": int(len(cand.lanes["XA"])),
            "candidates": int(len(cand.X)),
            "initial_poses_ms": 1000 * statistics.median(ip_times),
            "estimate_ms": 1000 * statistics.median(est_times),
        })
    return rows


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = [r["n_edges"] for r in rows]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4))
    a1.semilogy(n, [r["sign_combinations"] for r in rows], "o--", label="2^branching (exhaustive)")
    a1.semilogy(n, [r["lanes_total"] for r in rows], "s-", label="lanes evaluated")
    a1.semilogy(n, [r["candidates"] for r in rows], "^-", label="candidates refined")
    a1.set_xlabel("clicked rigid-body edges")
    a1.set_ylabel("count (log)")
    a1.legend(fontsize=7)
    a1.grid(alpha=0.3)
    a2.plot(n, [r["estimate_ms"] for r in rows], "o-", label="cold estimate")
    a2.plot(n, [r["initial_poses_ms"] for r in rows], "s-", label="initial_poses (step 3)")
    a2.set_xlabel("clicked rigid-body edges")
    a2.set_ylabel("ms (median)")
    a2.legend(fontsize=7)
    a2.grid(alpha=0.3)
    fig.suptitle("Anthropose: cost vs clicked segments", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
