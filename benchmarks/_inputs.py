"""Deterministic benchmark inputs, built with the evaluation harness's own samplers (``evaluation.trial.make_trial``).

Nothing here samples on its own: the observations are trials of ``render_configs/default.toml`` (fixed seed), with
occlusion (random and self-occlusion) off for the "all sites" cases so every clickable site is present.
"""

from __future__ import annotations

import copy
import os
from functools import lru_cache

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.keypoints import LSP_JOINT_SITES
from evaluation import samplers as S
from evaluation.config import REPO, load_config
from evaluation.trial import Context, make_trial

CONFIG = REPO / "render_configs" / "default.toml"
QUICK = os.environ.get("BENCH_QUICK", "") not in ("", "0")

#: LSP's 14 joints in our sites (the estimator's one list: "neck" is sp, "head top" the vertex vx).
LSP_SITES = LSP_JOINT_SITES

#: Order in which sites are added for the growth study: the torso first, then limbs and head, one site (one
#: rigid-body edge) at a time.
GROWTH_ORDER = ("wt", "lh", "rh", "sp", "ls", "rs", "le", "re", "lw", "rw", "lk", "rk", "la", "ra", "at", "vx",
                "lf", "rf", "lhd", "rhd", "ly", "ry")

N_OBS = 3 if QUICK else 5


@lru_cache(maxsize=None)
def _cfg_ctx(occlusion: float | None):
    cfg = load_config(CONFIG)
    if occlusion is not None:
        # "every site" means every site: neither random nor self-occlusion (the body hiding what it covers)
        cfg["observation"]["occlusion"] = occlusion
        cfg["observation"]["self_occlusion"] = occlusion > 0
    return cfg, Context(cfg)


def trial(i: int, occlusion: float | None = 0.0) -> dict:
    cfg, ctx = _cfg_ctx(occlusion)
    return make_trial(cfg, i, ctx)


def subset_observation(t: dict, sites) -> dict:
    """The trial's observation restricted to ``sites``, with the harness's parallel marks recomputed for them."""
    cfg, _ = _cfg_ctx(0.0)
    obs = copy.deepcopy(t["observation"])
    obs["landmarks"] = {s: obs["landmarks"][s] for s in sites if s in obs["landmarks"]}
    obs["parallel"] = S.parallel_segments(t["sites"], obs["landmarks"], cfg["parallel"]["threshold_deg"],
                                          cfg["parallel"]["segments"])
    return obs


@lru_cache(maxsize=None)
def _all_sites_obs():
    return tuple(trial(i)["observation"] for i in range(N_OBS))


def all_sites_observations() -> list[dict]:
    """N_OBS observations with every clickable site (the paper's 23 with lc/rc given as sp, plus vx: 22)."""
    return [copy.deepcopy(o) for o in _all_sites_obs()]


def lsp_observations() -> list[dict]:
    return [subset_observation(trial(i), LSP_SITES) for i in range(N_OBS)]


def batch_observations(n: int) -> list[dict]:
    """``n`` trials of the default config as the harness makes them (its occlusion and noise)."""
    return [trial(i, occlusion=None)["observation"] for i in range(n)]


def clickable():
    return S.clickable_sites(None)


def n_sites_all() -> int:
    return len(clickable())


__all__ = ["trial", "subset_observation", "all_sites_observations", "lsp_observations", "batch_observations",
           "LSP_SITES", "GROWTH_ORDER", "QUICK", "N_OBS", "REPO", "sk"]
