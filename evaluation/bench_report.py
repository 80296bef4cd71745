"""The real-data metrics' tables (any config with a 3D truth; per click-set/marks group on the bench).

Kept apart from :mod:`evaluation.report` so that the report's layout can change without touching these.
"""

from __future__ import annotations

import numpy as np

from anthropose_addon.estimator import skeleton as sk

from . import metrics as M

__all__ = ["summaries", "tables", "HEADLINE"]

#: The column headers of the headline table and what they are.
HEADLINE = ("method", "answered", "PA-MPJPE clicked % top-1 med / p90", "best-of-K med / p90",
            "PA-MPJPE all sites % top-1", "truth signs in K", "truth signs top-1", "best is rank 1",
            "depth spread ratio med / p90", "limb-ratio % med (pop. mean)", "limb-ratio % marked med",
            "seg_dir_deg med / p90",
            "worse than flat")


def _split(rows, key):
    out = {}
    for r in rows:
        if r.get(key) is not None:
            out.setdefault(str(r[key]), []).append(r)
    return out


def summaries(rows, methods) -> dict:
    """``{"all": summary, "by_group": {group: summary}, "by_source": {...}}`` (:func:`runner.summarize_rows`)."""
    from .runner import summarize_rows
    out = {"all": summarize_rows(rows, methods)}
    for key, name in (("group", "by_group"), ("source", "by_source")):
        parts = _split(rows, key)
        if parts:
            out[name] = {g: summarize_rows(rs, methods) for g, rs in sorted(parts.items())}
    return out


def _f(x, nd=2):
    return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def _mp(d):
    return f"{_f(d.get('median'))} / {_f(d.get('p90'))}" if d and d.get("n") else "n/a"


def _pct(x):
    return "n/a" if x is None else f"{100 * x:.0f} %"


def _headline_rows(summary) -> list[list]:
    out = []
    for m, s in summary.items():
        lr = s["top1"].get("limb_ratio_pct", {})
        lr_txt = "n/a" if not lr.get("n") else f"{_f(lr['median'])} ({_f(s['limb_ratio_pct_popmean'].get('median'))})"
        one = (s.get("n_hypotheses") or {}).get("p90") == 1   # a single answer (the anchors): no ranking
        out.append([m, f"{s['answered']}/{s['trials']}", _mp(s["top1"]["pa_mpjpe_clicked_pct"]),
                    "-" if one else _mp(s["best_of_k"]["pa_mpjpe_clicked_pct"]), _mp(s["top1"]["pa_mpjpe_pct"]),
                    _pct(s.get("truth_signs_in_k_share")), _pct(s.get("truth_signs_top1_share")),
                    "-" if one else _pct(s.get("best_rank_first_share")), _mp(s["top1"]["depth_spread_ratio"]), lr_txt,
                    _f(s["top1"].get("limb_ratio_marked_pct", {}).get("median")),
                    _mp(s["top1"]["seg_dir_deg"]), _pct(s.get("worse_than_flat_share"))])
    return out


NOTE = ("PA-MPJPE clicked = mean 3D error over the clicked sites after the best similarity alignment, % of stature "
        "(every method and anchor outputs those; with the LSP clicks these are the 14 LSP sites); all sites = over "
        "every site the truth supplies (n/a for the anchors, which place the clicked sites only); best-of-K = the "
        "lowest over the returned hypotheses. truth signs in K / top-1 = the share of cases whose true depth-sign "
        f"pattern, over the clicked segments the truth holds more than {M.SIGN_TOLERANCE_DEG:.0f} deg out of the "
        "image plane, is that of one of the K hypotheses / of the first. best is rank 1 = the share of cases whose "
        "lowest-error hypothesis is ranked first. depth spread ratio = std(z)/std(xy) of the estimate's clicked "
        "sites over the truth's. limb-ratio % = mean error of forearm/upper arm, shank/thigh, thigh/upper arm "
        "(left and right lengths averaged) against the truth's joint-centre lengths, on real skeletons only (a "
        "subject's own, or the one a dummy's pose is re-posed onto); in brackets the population-mean model's on "
        "the same cases; marked = the one-side ratios (e.g. LLA/LUA) whose two segments are both marked parallel. seg_dir_deg = mean angle between the "
        "estimated and true directions of the segments whose two ends are clicked (camera frame). worse than flat "
        "= the share of cases whose top-1 PA-MPJPE clicked exceeds the flat z = 0 answer's.")


def tables(res, rows) -> list[tuple[str, list, list, str]]:
    """(title, header, rows, note) for the real-data metrics; empty without a 3D truth."""
    bs = res.get("real_metrics")
    if not bs:
        return []
    out = []
    methods = list(bs["all"])
    parts = bs.get("by_group") or {"all trials": bs["all"]}
    for k, (g, summ) in enumerate(parts.items()):
        out.append((f"Real-data metrics, {g} ({len([r for r in rows if r.get('group', g) == g])} trials)",
                    list(HEADLINE), _headline_rows(summ), NOTE if k == len(parts) - 1 else ""))
    if "by_group" in bs:
        out.append(("Real-data metrics, all groups pooled", list(HEADLINE), _headline_rows(bs["all"]), ""))
    for src, summ in (bs.get("by_source") or {}).items():
        out.append((f"Real-data metrics by source: {src} (all groups)", list(HEADLINE), _headline_rows(summ), ""))
    # best-rank distribution
    K = max([int(k) for s in bs["all"].values() for k in s["best_rank_counts"]] or [1])
    trs = [[m] + [s["best_rank_counts"].get(str(k), 0) for k in range(1, K + 1)] +
           [_mp(s.get("rms_error_spearman") or {})] for m, s in bs["all"].items()]
    out.append(("Rank of the lowest-error hypothesis (cases), all groups",
                ["method"] + [str(k) for k in range(1, K + 1)] + ["Spearman(rms px, 3D error) med / p90"], trs,
                "Spearman: within each case, the rank correlation between the hypotheses' reprojection error and "
                "their PA-MPJPE over the clicked sites (positive = the better fit is the better body)."))
    # per site (paper-style per-joint table on the truth's sites) and per segment
    ok = lambda m: [r["methods"][m]["top1"] for r in rows if r["methods"].get(m, {}).get("ok")]
    sites = [s for s in sk.SITES if any(s in t.get("site_err_pct", {}) for m in methods for t in ok(m))]
    trs = [[s] + [_mp(M.summarize([t.get("site_err_pct", {}).get(s) for t in ok(m)])) for m in methods]
           for s in sites]
    out.append(("Per-site 3D error after alignment (top-1, clicked sites, % of stature), median / p90",
                ["site"] + methods, trs, ""))
    segs = [g for g in sk.SEGMENT_NAMES if any(g in t.get("seg_dir_each", {}) for m in methods for t in ok(m))]
    trs = [[g] + [_mp(M.summarize([t.get("seg_dir_each", {}).get(g) for t in ok(m)])) for m in methods]
           for g in segs]
    out.append(("Per-segment direction error (top-1, deg), median / p90", ["segment"] + methods, trs, ""))
    return out
