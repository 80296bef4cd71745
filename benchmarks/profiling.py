"""cProfile of one cold all-sites estimate: top functions by own time, and the phases of Algorithm 2."""

from __future__ import annotations

import cProfile
import pstats
import time

from anthropose_addon.estimator import estimate

from . import _inputs

PHASES = (
    ("api.py", "_build_problem", "step 2: initial lengths + problem"),
    ("step3_initial_poses.py", "initial_poses", "step 3: initial poses (all lanes)"),
    ("step4_minimise.py", "refine", "step 4: refinement of candidates"),
    ("step4_minimise.py", "describe", "hypotheses -> arrays"),
    ("api.py", "_hypothesis_dict", "hypotheses -> JSON dicts"),
    ("lm.py", "levenberg_marquardt", "  all LM loops (steps 3+4)"),
    ("objective.py", "_evaluate", "  residuals + Jacobian (all blocks)"),
    ("objective.py", "_site_jacobian", "  sites' Jacobian over the free pose parameters"),
    ("kinematics.py", "evaluate_batch", "  forward kinematics"),
    ("kinematics.py", "log_length_columns", "  length Jacobian (its angle columns are in _site_jacobian)"),
)


def run(trial_index=0, repeats=2) -> dict:
    obs = _inputs.all_sites_observations()[trial_index]
    estimate(obs)   # warm caches (population statistics, limits)
    wall = []
    prof = cProfile.Profile()
    for _ in range(repeats):
        t0 = time.perf_counter()
        prof.enable()
        estimate(obs)
        prof.disable()
        wall.append(time.perf_counter() - t0)
    st = pstats.Stats(prof)
    total = st.total_tt
    rows = []
    for (file, line, name), (cc, nc, tt, ct, _) in st.stats.items():
        rows.append({"function": f"{file.rsplit('/', 1)[-1]}:{line}({name})" if line else name,
                     "file": file, "name": name, "ncalls": nc, "tottime_s": tt / repeats, "cumtime_s": ct / repeats,
                     "tottime_pct": 100 * tt / total, "cumtime_pct": 100 * ct / total})
    top = sorted(rows, key=lambda r: -r["tottime_s"])[:15]
    phases = []
    for fname, func, label in PHASES:
        m = [r for r in rows if r["file"].endswith(fname) and r["name"] == func]
        if m:
            phases.append({"phase": label, "function": func, "ncalls": m[0]["ncalls"] // repeats,
                           "cumtime_s": m[0]["cumtime_s"], "cumtime_pct": m[0]["cumtime_pct"]})
    return {"profiled_s_per_estimate": total / repeats, "wall_s_under_profiler": wall,
            "top_tottime": top, "phases": phases}


def lane_trace(obs, **opts) -> dict:
    """Batch size of every objective evaluation during one estimate (a wrapper on
    ``Objective._evaluate``, the solver is untouched)."""
    from anthropose_addon.estimator.objective import Objective
    orig = Objective._evaluate
    calls = []

    def wrapped(self, X, *a, **k):
        t0 = time.perf_counter()
        out = orig(self, X, *a, **k)
        calls.append((X.shape[0], self.size, time.perf_counter() - t0))
        return out

    Objective._evaluate = wrapped
    try:
        t0 = time.perf_counter()
        est = estimate(obs, **opts)
        wall = time.perf_counter() - t0
    finally:
        Objective._evaluate = orig
    lanes = sum(c[0] for c in calls)
    return {"wall_ms": 1000 * wall, "residual_calls": len(calls), "lane_evaluations": lanes,
            "residual_ms": 1000 * sum(c[2] for c in calls),
            "residual_ms_per_call": 1000 * sum(c[2] for c in calls) / max(1, len(calls)),
            "rows_max": max((c[1] for c in calls), default=0),
            "best_cost": est["hypotheses"][0]["cost"], "best_rms_px": est["hypotheses"][0]["rms_px"]}


def what_if_max_iter(values=(60, 30, 15)) -> list[dict]:
    """Cold estimates with fewer LM iterations in step 3 and step 4 (both set through the public ``max_iter``
    option and ``initial_poses``'s keyword; a temporary wrapper, not an edit of the solver)."""
    import functools
    from anthropose_addon.estimator import solver as so
    obs_all = _inputs.all_sites_observations()
    base = None
    out = []
    orig = so.initial_poses
    for mi in values:
        so.initial_poses = functools.partial(orig, max_iter=mi)
        try:
            rows = []
            for o in obs_all:
                t0 = time.perf_counter()
                e = estimate(o, max_iter=mi)
                rows.append((time.perf_counter() - t0, e["hypotheses"][0]["cost"], e["hypotheses"][0]["rms_px"]))
        finally:
            so.initial_poses = orig
        import statistics
        rec = {"max_iter": mi, "median_ms": 1000 * statistics.median(r[0] for r in rows),
               "best_rms_px": [round(r[2], 3) for r in rows], "best_cost": [round(r[1], 3) for r in rows]}
        out.append(rec)
    return out
