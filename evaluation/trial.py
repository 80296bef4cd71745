"""One synthetic trial: generate (subject, pose, camera, clicks), estimate with every method, score.

Pure numpy (+ the estimator); safe to run in worker processes.  ``make_trial`` is deterministic in
``(config seed, trial index)``.
"""

from __future__ import annotations

import math
import time
import traceback
from pathlib import Path

import numpy as np

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.camera import ScaledOrthographic

from . import metrics as M
from . import samplers as S
from .config import expand_sites, resolve

__all__ = ["Context", "sweep_factors", "trial_config", "make_trial", "truth_hypothesis", "score_estimate", "run_methods", "run_trial"]


class Context:
    """Per-process state: population, cadre family, ratios, limits, mocap clips (built once, lazily)."""

    def __init__(self, cfg: dict):
        from anthropose_addon.estimator import anthropometry, kinematics, limits
        self.cfg = cfg
        self.kin = kinematics
        self.population = anthropometry.load_population(cfg["population"])
        self.family = anthropometry.cadre_family(self.population)
        self.cover = tuple(anthropometry.covering_set(self.family).names)
        table = anthropometry.ratio_table(self.family)
        self.ratios28 = tuple(table.names)
        self.ratio_mean = table.values.mean(axis=0)
        self.ratio_cov = np.cov(table.values.T, bias=True)
        self.limits = limits.joint_limits()          # what the generators sample within (anatomical)
        self.fit_limits = limits.fitting_limits()    # what the estimator fits within
        self._mocap = None
        self._bench = None
        self._ratio_ref = None
        self._variants = {cfg["population"]: self}

    def variant(self, population: str) -> "Context":
        """The context of the same config for another population (a sweep's trials), built once."""
        if population not in self._variants:
            import copy
            c = copy.deepcopy(self.cfg)
            c["population"] = population
            ctx = Context(c)
            ctx._mocap = self._mocap
            self._variants[population] = ctx
        return self._variants[population]

    def ratio_reference(self, quantile: float = 0.99):
        """Population distribution of the covering-set ratios (:class:`metrics.RatioReference`), built once."""
        if self._ratio_ref is None or self._ratio_ref.quantile != quantile:
            self._ratio_ref = M.RatioReference(self.cover, self.population, quantile)
        return self._ratio_ref

    @property
    def bench(self):
        """The real-data bench's clips (:class:`evaluation.bench.BenchLibrary`), read once per process."""
        if self._bench is None:
            from .bench import BenchLibrary
            self._bench = BenchLibrary(self.cfg)
        return self._bench

    @property
    def mocap(self):
        if self._mocap is None:
            from .bvh import MocapLibrary
            data = resolve(self.cfg["data_dir"])
            pc = self.cfg["poses"]
            clips = pc["clips"]
            if pc["split"]:
                import tomllib
                from .bench import SPLIT_FILE
                side = tomllib.loads(SPLIT_FILE.read_text())[pc["split"]]
                clips = [c for d in pc["mocap_dirs"] for c in side.get(Path(d).name, [])]
            self._mocap = MocapLibrary([data / d for d in pc["mocap_dirs"]], self.limits, self.kin.forward, clips)
        return self._mocap


def sweep_factors(cfg) -> list[tuple[str, list]]:
    """The sweep's factors with their levels, in the order trials cycle through them (the first fastest)."""
    sw = cfg.get("sweep") or {}
    out = [(k, list(sw[k])) for k in ("population", "noise_px") if sw.get(k)]
    if sw.get("click_sets"):
        out.append(("click_set", list(sw["click_sets"])))
    if sw.get("parallel_threshold_deg"):
        out.append(("parallel_threshold_deg", list(sw["parallel_threshold_deg"])))
    return out


def trial_config(cfg: dict, i: int) -> tuple[dict, dict]:
    """The config trial ``i`` runs under and its sweep levels: trial i takes the mixed-radix digits of i over the
    factors of :func:`sweep_factors`, so every run of prod(levels) consecutive trials is one full factorial."""
    factors = sweep_factors(cfg)
    if not factors:
        return cfg, {}
    import copy
    c = copy.deepcopy(cfg)
    levels, rest = {}, i
    for name, values in factors:
        v = values[rest % len(values)]
        rest //= len(values)
        levels[name] = v
        if name == "population":
            c["population"] = v
        elif name == "noise_px":
            c["observation"]["noise_px"] = v
        elif name == "click_set":
            c["observation"]["sites"] = expand_sites(cfg["sweep"]["click_sets"][v])
        elif name == "parallel_threshold_deg":
            c["parallel"]["threshold_deg"] = v
    return c, levels


def noise_for(cfg, i) -> float:
    n = cfg["observation"]["noise_px"]
    return float(n[i % len(n)]) if isinstance(n, list) else float(n)


def make_trial(cfg: dict, i: int, ctx: Context) -> dict:
    """Everything about trial ``i`` that the estimator must not see (truth) plus the observation it gets."""
    cfg, factors = trial_config(cfg, i)
    ctx = ctx.variant(cfg["population"])
    rng = np.random.default_rng([cfg["seed"], i])
    sc, pc, cc, oc = cfg["subjects"], cfg["poses"], cfg["camera"], cfg["observation"]
    max_m = sc["max_mahalanobis"]
    subj = S.sample_subject(sc["kind"], rng, i, ctx.population, ctx.family, max_mahalanobis=max_m)
    L_mm = subj["lengths_mm"]
    stature_mm = float(sk.model_stature(L_mm))
    if sc["stature_mm"] > 0:
        L_mm = L_mm * sc["stature_mm"] / stature_mm
        stature_mm = float(sc["stature_mm"])
    L = L_mm / stature_mm
    pose = S.sample_pose(pc["kind"], rng, L, ctx.limits, ctx.kin.forward, range_scale=pc["range_scale"],
                         self_intersection=pc["self_intersection"], max_attempts=pc["max_attempts"],
                         jitter_deg=pc["jitter_deg"], mocap=ctx.mocap if pc["kind"] == "mocap" else None)
    az = rng.uniform(*cc["azimuth_deg"]); el = rng.uniform(*cc["elevation_deg"]); ro = rng.uniform(*cc["roll_deg"])
    root = S.camera_rotation(az, el, ro) @ pose["root"]
    P = ctx.kin.forward(L, pose["angles"], root)
    s, tx, ty = S.fit_camera(P, cc["image"], cc["margin_px"])
    uv = ScaledOrthographic(s, (tx, ty)).project(P)
    sites = S.clickable_sites(expand_sites(oc["sites"]))
    uv_true = {n: uv[sk.site_index(n)].tolist() for n in sites}
    noise = noise_for(cfg, i)
    body_hidden = S.self_occluded_sites(P, L, sites) if oc["self_occlusion"] else ()
    clicks, hidden = S.simulate_clicks(uv_true, rng, noise, oc["occlusion"], tuple(oc["never_occlude"]), body_hidden)
    par = S.parallel_segments(P, clicks, cfg["parallel"]["threshold_deg"], cfg["parallel"]["segments"])
    obs = {"format": "anthropose.observation/1", "image": {"width": cc["image"][0], "height": cc["image"][1]},
           "landmarks": clicks, "parallel": par, "population": cfg["population"], **S.said_click_sd(oc, noise)}
    return {"index": i, "noise_px": noise, "subject": subj, "lengths_mm": L_mm, "lengths": L,
            "stature_mm": stature_mm, "angles": pose["angles"], "root": root, "sites": P,
            "camera": {"scale": s, "translation": [tx, ty], "rotation": root.tolist(),
                       "azimuth_deg": az, "elevation_deg": el, "roll_deg": ro},
            "uv_true": uv_true, "hidden": hidden, "pose_info": pose["info"], "observation": obs,
            "population": cfg["population"], "factors": factors}


def truth_hypothesis(t: dict, ctx: Context) -> dict:
    """The truth in the estimate's hypothesis format (what ``rig.pose_rig`` takes)."""
    F = ctx.kin.segment_frames(t["lengths"], t["angles"], t["root"])
    return {"rank": 0, "cost": 0.0, "rms_px": 0.0,
            "sites": {n: t["sites"][k].tolist() for k, n in enumerate(sk.SITES)},
            "lengths": dict(zip(sk.SEGMENT_NAMES, map(float, t["lengths"]))),
            "angles": S.angles_to_dict(t["angles"]),
            "frames": {seg: F[k].tolist() for k, seg in enumerate(sk.SEGMENT_NAMES)},
            "camera": {"scale": t["camera"]["scale"], "translation": t["camera"]["translation"],
                       "rotation": t["camera"]["rotation"]}}


def _site_array(sites: dict) -> np.ndarray:
    return np.array([sites[n] for n in M.MPJPE_SITES], float)


def truth_sites(t: dict) -> dict:
    """The truth's 3D sites (camera frame, stature units): a real skeleton's (``truth_sites``) or the stick
    model's :data:`metrics.MPJPE_SITES`."""
    if "truth_sites" in t:
        return t["truth_sites"]
    return {n: t["sites"][sk.site_index(n)] for n in M.MPJPE_SITES}


def _pa(h_sites: dict, T: dict, names) -> tuple[float | None, dict]:
    """PA-MPJPE (% stature) over ``names`` and each site's error after that alignment (None if one is missing)."""
    if len(names) < 3 or any(n not in h_sites for n in names):
        return None, {}
    X = np.array([h_sites[n] for n in names], float)
    Y = np.array([T[n] for n in names], float)
    e = np.linalg.norm(M.procrustes_align(X, Y) - Y, axis=1)
    return 100.0 * float(e.mean()), {n: 100.0 * float(v) for n, v in zip(names, e)}


def score_hypothesis(h: dict, t: dict, ctx: Context, true_angles: dict, true_ratios: dict) -> dict:
    """Metrics of one hypothesis against the truth of trial ``t``.

    PA-MPJPE: ``pa_mpjpe_pct`` over every site of the truth (the stick model's :data:`metrics.MPJPE_SITES`, or
    every site the real skeleton supplies; None for a hypothesis without them all, e.g. an anchor) and
    ``pa_mpjpe_clicked_pct`` over the clicked sites (every method outputs those).  The 3D-site metrics of
    :mod:`evaluation.metrics` (segment directions, depth signs and spread, limb ratios) are on the clicked sites
    and segments.
    """
    out = {}
    L = h.get("lengths") or {}
    ratios = {}
    for name in ctx.cover + ctx.ratios28:
        try:
            ratios[name] = M.ratio_value(name, L)
        except (KeyError, ZeroDivisionError):
            ratios[name] = None
    pe = {n: (M.ratio_pe(ratios[n], true_ratios[n]) if ratios[n] is not None and n in true_ratios else None)
          for n in ratios}
    cov_pe = [pe[n] for n in ctx.cover if pe[n] is not None]
    all_pe = [pe[n] for n in ctx.ratios28 if pe[n] is not None]
    out["ratio_pe"] = float(np.mean(cov_pe)) if cov_pe else None
    out["ratio_pe_all28"] = float(np.mean(all_pe)) if all_pe else None
    out["ratio_pe_each"] = pe
    out["ratios"] = {n: ratios[n] for n in ctx.cover}
    ang = h.get("angles") or {}
    jpe = M.angle_pe(ang, true_angles)
    aerr = M.angle_abs_error_deg(ang, true_angles)
    big = [jpe[j] for j in jpe if np.linalg.norm(true_angles[j]) >= 1.0 and np.isfinite(jpe[j])]
    out["angle_pe"] = float(np.mean(big)) if big else None
    flat = [e for j in aerr for e in aerr[j]]
    out["angle_error_deg"] = float(np.mean(flat)) if flat else None
    out["joint_pe"] = jpe
    out["joint_err_deg"] = {j: float(np.mean(v)) for j, v in aerr.items()}
    T = truth_sites(t)
    hs = h.get("sites") or {}
    clicks = t["observation"]["landmarks"]
    clicked = [n for n in T if n in clicks]
    pa, _ = _pa(hs, T, list(T))
    out["pa_mpjpe_pct"] = pa
    out["pa_mpjpe_mm"] = None if pa is None else pa / 100.0 * t["stature_mm"]
    out["pa_mpjpe_clicked_pct"], out["site_err_pct"] = _pa(hs, T, clicked)
    segs = [g for g in M.clicked_segments(clicked) if all(e in hs for e in M.segment_ends(g))]
    each = M.seg_dir_deg(hs, T, segs)
    out["seg_dir_each"] = each
    out["seg_dir_deg"] = float(np.mean(list(each.values()))) if each else None
    true_sg = {g: v for g, v in M.depth_signs(T, segs, M.SIGN_TOLERANCE_DEG).items() if v != 0}
    est_sg = M.depth_signs(hs, list(true_sg))
    out["sign_segments"] = len(true_sg)
    out["signs_match"] = bool(all(est_sg[g] == v for g, v in true_sg.items()))
    out["signs_wrong"] = [g for g, v in true_sg.items() if est_sg[g] != v]
    if len(clicked) >= 3 and all(n in hs for n in clicked):
        d_est = M.depth_spread([hs[n] for n in clicked])
        d_true = M.depth_spread([T[n] for n in clicked])
        out["depth_spread_ratio"] = float(d_est / d_true) if d_true > 0 else None
    else:
        out["depth_spread_ratio"] = None
    out["limb_ratios"] = M.limb_ratios(hs)
    out["limb_ratio_pct"] = M.limb_ratio_pct(out["limb_ratios"], _true_limb_ratios(t))
    out["limb_ratio_marked_pct"] = (M.limb_ratio_marked_pct(hs, T, t["observation"]["parallel"])
                                    if t.get("own_skeleton", True) else None)
    try:
        uv = ScaledOrthographic.from_dict(h["camera"]).project(np.array([h["sites"][n] for n in clicks]))
        out["rms_px"] = M.reprojection_rms(uv, np.array(list(clicks.values())))
        out["rms_true_px"] = M.reprojection_rms(uv, np.array([t["uv_true"][n] for n in clicks]))
    except (KeyError, TypeError, ValueError):
        out["rms_px"] = out["rms_true_px"] = None
    out["rms_px_reported"] = h.get("rms_px")
    return out


def _true_limb_ratios(t: dict):
    """The truth's limb ratios from its joint centres; None when its proportions are not a person's."""
    if not t.get("own_skeleton", True):
        return None
    return M.limb_ratios(truth_sites(t))


SCALARS = ("ratio_pe", "ratio_pe_all28", "angle_pe", "angle_error_deg", "pa_mpjpe_pct", "pa_mpjpe_mm", "rms_px",
           "pa_mpjpe_clicked_pct", "seg_dir_deg", "limb_ratio_pct", "limb_ratio_marked_pct")


def score_estimate(est: dict, t: dict, ctx: Context) -> dict:
    """Top-1 and best-of-K metrics (best-of-K: each metric's minimum over the returned hypotheses).

    Per estimate: ``best_rank`` (1-based rank of the hypothesis with the lowest ``pa_mpjpe_clicked_pct``),
    ``truth_signs_in_k`` (the truth's depth-sign pattern over the clicked segments held at least
    :data:`metrics.SIGN_TOLERANCE_DEG` out of the image plane is that of one of the K hypotheses) and
    ``limb_ratio_pct_popmean`` (the population-mean model's limb-ratio error on this truth).
    """
    ctx = ctx.variant(t.get("population", ctx.cfg["population"]))  # a sweep's trial; a bench case: the config's
    true_angles = S.angles_to_dict(t["angles"]) if "angles" in t else {}
    true_ratios = {n: M.ratio_value(n, t["lengths"]) for n in ctx.cover + ctx.ratios28} if "lengths" in t else {}
    hyps = est.get("hypotheses") or []
    if not hyps:
        raise RuntimeError("the estimate has no hypotheses")
    scored = [score_hypothesis(h, t, ctx, true_angles, true_ratios) for h in hyps]
    best = {}
    for k in SCALARS:
        vals = [s[k] for s in scored if s[k] is not None]
        best[k] = min(vals) if vals else None
    best["index_pa_mpjpe"] = int(np.nanargmin([s["pa_mpjpe_pct"] if s["pa_mpjpe_pct"] is not None else np.nan
                                              for s in scored])) if any(s["pa_mpjpe_pct"] is not None for s in scored) else None
    clicked_err = [s["pa_mpjpe_clicked_pct"] for s in scored]
    best_rank = (1 + int(np.nanargmin([np.nan if e is None else e for e in clicked_err]))
                 if any(e is not None for e in clicked_err) else None)
    # does the fit to the clicks order the hypotheses like their 3D error? (Spearman within the case)
    pairs = [(s["rms_px"], s["pa_mpjpe_clicked_pct"]) for s in scored
             if s["rms_px"] is not None and s["pa_mpjpe_clicked_pct"] is not None]
    rank_corr = None
    if len(pairs) >= 3 and len({p[0] for p in pairs}) > 1 and len({p[1] for p in pairs}) > 1:
        from scipy.stats import spearmanr
        rank_corr = float(spearmanr(*zip(*pairs)).statistic)
    scored[0]["angles_deg"] = hyps[0].get("angles")
    from .anchors import population_limb_ratios
    return {"top1": scored[0], "best": best, "n_hypotheses": len(hyps),
            "best_rank": best_rank, "rms_error_spearman": rank_corr, "truth_signs_in_k": any(s["signs_match"] for s in scored),
            "truth_signs_top1": scored[0]["signs_match"], "sign_segments": scored[0]["sign_segments"],
            "limb_ratio_pct_popmean": M.limb_ratio_pct(population_limb_ratios(ctx.cfg["population"]),
                                                       _true_limb_ratios(t)),
            "truth_ratios": {n: true_ratios[n] for n in ctx.cover if n in true_ratios}}


def estimate_function():
    """``anthropose_addon.estimator.estimate`` (falls back to ``estimator.api.estimate`` until it is re-exported)."""
    from anthropose_addon import estimator
    fn = getattr(estimator, "estimate", None)
    if fn is None:
        from anthropose_addon.estimator import api
        fn = api.estimate
    return fn


def run_methods(cfg: dict, obs: dict, score=None, anchor=None) -> dict:
    """Run every configured method on ``obs``; failures are recorded with their reason, never dropped.

    ``anchor(method, obs)`` answers the anchors (:data:`evaluation.anchors.ANCHORS`), which may read the truth.
    """
    from .anchors import ANCHORS
    ec = cfg["estimator"]
    estimate = estimate_function()
    out = {}
    for m in ec["methods"]:
        t0 = time.perf_counter()
        try:
            if m in ANCHORS:
                if anchor is None:
                    raise RuntimeError(f"the anchor {m!r} needs the trial's truth")
                est = anchor(m, obs)
            else:
                est = estimate(obs, method=m, max_hypotheses=ec["max_hypotheses"], **ec["options"])
            wall = (time.perf_counter() - t0) * 1e3
            row = {"ok": True, "error": None, "solve_ms": float(est.get("solve_ms", wall)), "wall_ms": wall,
                   "warnings": list(est.get("warnings", [])), "cadre_model": est.get("cadre_model")}
            if score is not None:
                row.update(score(est))
            row["_estimate"] = est
        except Exception as e:  # noqa: BLE001 - a failure is data
            row = {"ok": False, "error": f"{type(e).__name__}: {e}", "solve_ms": (time.perf_counter() - t0) * 1e3,
                   "traceback": traceback.format_exc(limit=4)}
        out[m] = row
    return out


def trial_row(t: dict, results: dict, extra=None) -> dict:
    subj = t["subject"]
    row = {"trial": t["index"], "noise_px": t["noise_px"], "population": t["population"],
           "subject": {"kind": subj["kind"], "index": subj["index"], "mahalanobis": subj["mahalanobis"],
                       "stature_mm": t["stature_mm"]},
           "pose": t["pose_info"],
           "camera": {k: t["camera"][k] for k in ("scale", "azimuth_deg", "elevation_deg", "roll_deg")},
           "n_landmarks": len(t["observation"]["landmarks"]), "hidden": t["hidden"],
           "parallel": t["observation"]["parallel"], **({"factors": t["factors"]} if t["factors"] else {}),
           "truth": {"angles_deg": S.angles_to_dict(t["angles"])},
           "methods": {m: {k: v for k, v in r.items() if not k.startswith("_")} for m, r in results.items()}}
    if extra:
        row.update(extra)
    return row


def synthetic_anchor(method: str, obs: dict, t: dict, population: str) -> dict:
    """The anchors on a synthetic trial (its truth: the stick model's sites)."""
    from .bench import anchor_estimate
    return anchor_estimate(method, obs, {"truth_sites": truth_sites(t)}, population)


def run_trial(cfg: dict, i: int, ctx: Context, keep_estimates=False):
    """Generate, estimate and score trial ``i``; returns the JSON row (and the trial + estimates if asked)."""
    try:
        t = make_trial(cfg, i, ctx)
    except Exception as e:  # noqa: BLE001
        row = {"trial": i, "noise_px": noise_for(cfg, i), "generation_error": f"{type(e).__name__}: {e}",
               "methods": {m: {"ok": False, "error": f"trial generation failed: {e}"} for m in cfg["estimator"]["methods"]}}
        return (row, None, None) if keep_estimates else row
    res = run_methods(cfg, t["observation"], score=lambda est: score_estimate(est, t, ctx),
                      anchor=lambda m, obs: synthetic_anchor(m, obs, t, cfg["population"]))
    row = trial_row(t, res)
    if keep_estimates:
        return row, t, {m: r.get("_estimate") for m, r in res.items()}
    return row
