"""Estimator cases: cold solves (22 sites, LSP's 14), the three methods, warm re-solves (flip, 3 px drag).

Inputs cycle over a few seeded harness trials so that median and p90 reflect more than one pose.
"""

import copy

import numpy as np
import pytest

from anthropose_addon.estimator import estimate

from .conftest import Cycle, rounds


def _info(benchmark, **kw):
    benchmark.extra_info.update(kw)


def test_cold_all_sites(benchmark, inputs):
    obs = inputs.all_sites_observations()
    res = benchmark.pedantic(estimate, setup=Cycle(obs), rounds=rounds(10, 3), warmup_rounds=1)
    _info(benchmark, case="cold_all_sites", n_sites=len(obs[0]["landmarks"]), n_observations=len(obs),
          n_hypotheses=len(res["hypotheses"]))


def test_cold_lsp14(benchmark, inputs):
    obs = inputs.lsp_observations()
    res = benchmark.pedantic(estimate, setup=Cycle(obs), rounds=rounds(10, 3), warmup_rounds=1)
    _info(benchmark, case="cold_lsp14", n_sites=len(obs[0]["landmarks"]), n_observations=len(obs),
          n_hypotheses=len(res["hypotheses"]))


@pytest.mark.parametrize("method", ["paper", "taylor", "unconstrained"])
def test_method(benchmark, inputs, method):
    obs = inputs.all_sites_observations()

    def run(o):
        return estimate(o, method=method)

    benchmark.pedantic(run, setup=Cycle(obs), rounds=rounds(6, 2), warmup_rounds=0)
    _info(benchmark, case=f"method_{method}", method=method, n_sites=len(obs[0]["landmarks"]))


def _flip_inputs(cold_estimates):
    items = []
    for obs, est in cold_estimates:
        best = est["hypotheses"][0]
        cur = best["depth"]["LLA"]
        o = copy.deepcopy(obs)
        o["depth"] = {"LLA": "away" if cur == "toward" else "toward"}
        items.append((o, best))
    return items


def test_warm_flip(benchmark, cold_estimates):
    items = _flip_inputs(cold_estimates)

    def run(item):
        o, best = item
        return estimate(o, warm_start=best)

    benchmark.pedantic(run, setup=Cycle(items), rounds=rounds(20, 4), warmup_rounds=1)
    # did the flip take?  (not timed)
    took = [estimate(o, warm_start=b)["hypotheses"][0]["depth"]["LLA"] == o["depth"]["LLA"] for o, b in items]
    _info(benchmark, case="warm_flip", flipped=int(sum(took)), of=len(items))


def _drag_inputs(cold_estimates):
    rng = np.random.default_rng(6)
    items = []
    for obs, est in cold_estimates:
        o = copy.deepcopy(obs)
        site = "lw" if "lw" in o["landmarks"] else sorted(o["landmarks"])[0]
        ang = rng.uniform(0, 2 * np.pi)
        o["landmarks"][site] = [o["landmarks"][site][0] + 3.0 * np.cos(ang), o["landmarks"][site][1] + 3.0 * np.sin(ang)]
        items.append((o, est["hypotheses"][0]))
    return items


def test_warm_drag(benchmark, cold_estimates):
    items = _drag_inputs(cold_estimates)

    def run(item):
        o, best = item
        return estimate(o, warm_start=best)

    res = benchmark.pedantic(run, setup=Cycle(items), rounds=rounds(20, 4), warmup_rounds=1)
    _info(benchmark, case="warm_drag_3px", moved_site="lw", rms_px=res["hypotheses"][0]["rms_px"])


def test_warm_drag_live(benchmark, cold_estimates):
    """What the add-on solves per mouse move of a drag (anthropose_addon/blender/drag.py: LIVE_ITER iterations
    from the last pose; the release then re-solves in full, the case above)."""
    from anthropose_addon.estimator.step4_minimise import LIVE_ITER
    items = _drag_inputs(cold_estimates)

    def run(item):
        o, best = item
        return estimate(o, warm_start=best, warm_iter=LIVE_ITER)

    res = benchmark.pedantic(run, setup=Cycle(items), rounds=rounds(20, 4), warmup_rounds=1)
    full = [estimate(o, warm_start=b)["hypotheses"][0] for o, b in items]
    live = [estimate(o, warm_start=b, warm_iter=LIVE_ITER)["hypotheses"][0] for o, b in items]
    gap = max(max(float(np.linalg.norm(np.subtract(a["sites"][k], b["sites"][k]))) for k in a["sites"])
              for a, b in zip(live, full))
    _info(benchmark, case="warm_drag_live", moved_site="lw", iterations=LIVE_ITER,
          rms_px=res["hypotheses"][0]["rms_px"], max_site_gap_to_full_statures=round(gap, 4))
