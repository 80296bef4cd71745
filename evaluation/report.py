"""``results.json``, ``report.md`` and ``report.html`` for a run: medians with bootstrap 95 % intervals, breakdowns
by view, clicks, occlusion, population and sweep factor, the worst / median / best trial as Fig. 6-style panels,
the paper's Tables 5-6 beside ours for the ``paper`` setting, and ECDF plots.

The report is generic over the metrics a row carries: every numeric entry of a method's ``top1`` / ``best``
block is summarised, with a readable label when :data:`METRIC_LABELS` knows it and its key otherwise.
"""

from __future__ import annotations

import base64
import html
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.fileio import atomic_write_text

from . import bench_report
from . import metrics as M
from .config import REPO
from .store import finite_json

__all__ = ["write_all", "package_version", "version_text", "median_ci", "pick_trials", "product_method",
           "metric_keys", "headline_metric", "breakdowns", "PAPER_TABLE5_PE", "PAPER_TABLE6_PE"]

FORMAT = "anthropose.evaluation/1"

#: Labels of the metrics the report knows; any other numeric metric is shown under its key.
METRIC_LABELS = {
    "seg_dir_deg": "segment direction error (deg)",
    "pa_mpjpe_pct": "PA-MPJPE (% stature)", "pa_mpjpe_mm": "PA-MPJPE (mm)",
    "ratio_pe": "ratio PE, covering set (%)", "ratio_pe_all28": "ratio PE, all 28 (%)",
    "angle_pe": "angle PE (Table 6, %)", "angle_error_deg": "angle error (deg)",
    "rms_px": "reprojection RMS (px)", "rms_true_px": "RMS to the true projections (px)",
    "rms_px_reported": "reprojection RMS reported by the estimator (px)",
    "truth_signs_in_k": "true depth signs among the hypotheses (share)", "best_rank": "rank of the best hypothesis",
    "depth_spread_ratio": "depth spread ratio", "limb_ratio_pct": "limb ratio error (%)",
}
#: Display order: the headline candidates first, then the rest of the known ones, then unknown keys sorted.
_ORDER = list(METRIC_LABELS)
#: Keys that are bookkeeping, not accuracy.
_NOT_METRICS = {"index_pa_mpjpe"}

#: The paper's Table 5 (synthetic experiment, one image): PE % of the five covering-set ratios.
PAPER_TABLE5_PE = {"LC/(UT+LT)": 0.5494, "LLA/LUA": 3.1743, "LHP/LUA": 0.2281, "LF/LUL": 3.0952,
                   "LF/LLL": 1.8767}
#: The paper's Table 6 (synthetic experiment, one image): PE % per joint.
PAPER_TABLE6_PE = {"at": 0.00, "sp": 1.37, "la": 3.09, "lc": 1.87, "le": 1.12, "lh": 1.60, "lk": 0.00,
                   "ls": 1.09, "lw": 1.86, "ra": 0.72, "rc": 0.82, "re": 0.49, "rh": 0.15, "rk": 1.46,
                   "rs": 0.97, "rw": 0.98, "wt": 0.00}

BOOTSTRAP_SEED = 20011
BOOTSTRAP_RESAMPLES = 1000


#: The parts of the repository whose edits change a report's figures.
CODE_PATHS = ("anthropose_addon", "evaluation")


def package_version() -> dict:
    v = {"anthropose": tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]}
    try:
        v["git"] = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                                  text=True, timeout=5).stdout.strip()
        # a figure measured on edited code is not the commit's: say so (the code that makes the figures only)
        changed = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no", "--",
                                  *CODE_PATHS], capture_output=True, text=True, timeout=5).stdout.strip()
        if v["git"] and changed:
            v["git_dirty"] = True
    except (OSError, subprocess.SubprocessError):
        pass
    if "bpy" in sys.modules:
        v["blender"] = sys.modules["bpy"].app.version_string
    v["numpy"] = np.__version__
    return v


def version_text(v: dict) -> str:
    """``anthropose 0.1.0 (git 20fe0f7), Blender 5.0.1, numpy 1.26.4``; ``(git 20fe0f7 with uncommitted changes)``
    when the code that makes the figures was edited since that commit."""
    dirty = " with uncommitted changes" if v.get("git_dirty") else ""
    s = f"anthropose {v.get('anthropose', '?')}" + (f" (git {v['git']}{dirty})" if v.get("git") else "")
    extra = [f"{name} {v[k]}" for k, name in (("blender", "Blender"), ("numpy", "numpy")) if v.get(k)]
    return ", ".join([s] + extra)


def _fmt(x, nd=2):
    return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"


def _mp(d):
    return f"{_fmt(d.get('median'))} / {_fmt(d.get('p90'))}" if d else "n/a"


def _ok(rows, m):
    return [r for r in rows if r.get("methods", {}).get(m, {}).get("ok")]


def _finite(values) -> np.ndarray:
    return np.asarray([x for x in values if x is not None and not isinstance(x, bool) and np.isfinite(x)], float)


# --- statistics ----------------------------------------------------------------------------------------------------
def median_ci(values, confidence=0.95, seed=BOOTSTRAP_SEED, n_resamples=BOOTSTRAP_RESAMPLES) -> dict:
    """Median, its bootstrap interval (percentile method, fixed seed: the same rows give the same interval), p90, n.

    Returns ``{"median", "lo", "hi", "p90", "n"}``; ``lo``/``hi`` are None with fewer than 2 finite values.
    """
    from scipy.stats import bootstrap
    v = _finite(values)
    if v.size == 0:
        return {"median": None, "lo": None, "hi": None, "p90": None, "n": 0}
    out = {"median": float(np.median(v)), "lo": None, "hi": None, "p90": float(np.percentile(v, 90)),
           "n": int(v.size)}
    if v.size > EXACT_ABOVE and np.ptp(v) > 0:
        out["lo"], out["hi"] = _exact_median_interval(v, confidence)
    elif v.size >= 2 and np.ptp(v) > 0:
        r = bootstrap((v,), np.median, confidence_level=confidence, n_resamples=n_resamples, method="percentile",
                      random_state=np.random.default_rng(seed), vectorized=True, batch=max(1, 2_000_000 // v.size))
        out["lo"], out["hi"] = float(r.confidence_interval.low), float(r.confidence_interval.high)
    elif v.size >= 2:
        out["lo"] = out["hi"] = out["median"]
    return out


#: Above this many values the median's interval is the exact percentile bootstrap (:func:`_exact_median_interval`):
#: resampling 10^5 values 1000 times takes ~40 s a median on the test machine, and a sweep report has hundreds.
EXACT_ABOVE = 20000


def _exact_median_interval(v, confidence) -> tuple[float, float]:
    """The percentile bootstrap interval of the median with infinitely many resamples, from order statistics.

    A resample's median is at most the j-th smallest value x_(j) when at least m = n // 2 + 1 of its n draws are
    <= x_(j), each with probability j / n: P = binom.sf(m - 1, n, j / n) (the upper middle value stands for the
    median of an even n, a difference of one order statistic).  The interval runs between the x_(j) where that
    distribution crosses (1 -+ confidence) / 2.
    """
    from scipy.stats import binom
    x = np.sort(v)
    n = x.size
    cdf = binom.sf(n // 2, n, np.arange(1, n + 1) / n)
    a = (1.0 - confidence) / 2.0
    lo = int(np.searchsorted(cdf, a))
    hi = int(np.searchsorted(cdf, 1.0 - a))
    return float(x[min(lo, n - 1)]), float(x[min(hi, n - 1)])


def _ci(d, nd=2) -> str:
    if not d or d.get("median") is None:
        return "n/a"
    if d.get("lo") is None:
        return f"{_fmt(d['median'], nd)} (n={d['n']})"
    return f"{_fmt(d['median'], nd)} [{_fmt(d['lo'], nd)}, {_fmt(d['hi'], nd)}]"


def metric_keys(rows, methods, which="top1") -> list[str]:
    """The numeric metrics found in the rows' ``which`` blocks, known ones first in :data:`METRIC_LABELS` order."""
    found = set()
    for r in rows:
        for m in methods:
            x = r.get("methods", {}).get(m) or {}
            for k, v in (x.get(which) or {}).items():
                if k not in _NOT_METRICS and isinstance(v, (int, float)) and not isinstance(v, bool):
                    found.add(k)
    return [k for k in _ORDER if k in found] + sorted(found - set(_ORDER))


def headline_metric(keys) -> str:
    """The segment-direction error when the rows carry it, else PA-MPJPE."""
    return "seg_dir_deg" if "seg_dir_deg" in keys else "pa_mpjpe_pct"


def label(k: str) -> str:
    return METRIC_LABELS.get(k, k)


def product_method(methods) -> str:
    return "paper" if "paper" in methods else methods[0]


def _values(rows, m, key, which="top1"):
    return [(r["methods"][m].get(which) or {}).get(key) for r in _ok(rows, m)]


def summary_ci(rows, methods, keys_top, keys_best) -> dict:
    """Per method, per block (top1, best_of_k), per metric: :func:`median_ci`."""
    return {m: {"top1": {k: median_ci(_values(rows, m, k, "top1")) for k in keys_top},
                "best_of_k": {k: median_ci(_values(rows, m, k, "best")) for k in keys_best}} for m in methods}


# --- breakdowns ----------------------------------------------------------------------------------------------------
def _bin(x, width, unit=""):
    lo = width * np.floor(x / width)
    return float(lo), f"{lo:g} to {lo + width:g}{unit}"


def _occluded_share(r):
    n_hidden = len(r.get("hidden") or [])
    n = n_hidden + int(r.get("n_landmarks") or 0)
    return n_hidden / n if n else 0.0


def _occ_bin(r):
    f = 100 * _occluded_share(r)
    if f == 0:
        return 0.0, "none"
    for hi in (10, 20, 30, 50):
        if f <= hi:
            return float(hi), f"up to {hi} %"
    return 100.0, "over 50 %"


def _clicks_bin(r, distinct):
    n = int(r.get("n_landmarks") or 0)
    if distinct <= 8:
        return float(n), str(n)
    lo = 3 * (n // 3)
    return float(lo), f"{lo}-{lo + 2}"


SWEEP_FACTOR_LABELS = {"click_set": "click set", "parallel_threshold_deg": "parallel-mark threshold (deg)"}


def factor_levels(rows, cfg) -> dict[str, dict[int, tuple[float, str]]]:
    """Per factor: trial -> (sort key, level label).  Factors with a single level are dropped."""
    fac: dict[str, dict[int, tuple[float, str]]] = {}
    syn = [r for r in rows if "camera" in r]
    distinct = len({r.get("n_landmarks") for r in syn})
    for r in syn:
        i = r["trial"]
        fac.setdefault("view azimuth (deg)", {})[i] = _bin(r["camera"]["azimuth_deg"], 30.0)
        fac.setdefault("view elevation (deg)", {})[i] = _bin(r["camera"]["elevation_deg"], 10.0)
        fac.setdefault("clicked sites", {})[i] = _clicks_bin(r, distinct)
        fac.setdefault("occluded share of the sites", {})[i] = _occ_bin(r)
        pop = r.get("population", cfg.get("population"))
        fac.setdefault("population", {})[i] = (0.0, str(pop))
        if r.get("noise_px") is not None:
            fac.setdefault("click noise sigma (px)", {})[i] = (float(r["noise_px"]), f"{r['noise_px']:g}")
        for name, level in (r.get("factors") or {}).items():
            if name in ("population", "noise_px"):
                continue  # already a factor above
            num = isinstance(level, (int, float))
            fac.setdefault(SWEEP_FACTOR_LABELS.get(name, name), {})[i] = (
                float(level) if num else 0.0, f"{level:g}" if num else str(level))
    return {f: d for f, d in fac.items() if len({v[1] for v in d.values()}) > 1}


def breakdowns(rows, cfg, methods, keys) -> dict:
    """Per factor, per level: trials and, per method and metric, :func:`median_ci` of the top-1 values."""
    out = {}
    for factor, levels in factor_levels(rows, cfg).items():
        order = sorted({v for v in levels.values()}, key=lambda v: (v[0], v[1]))
        tab = []
        for _, lab in order:
            sub = [r for r in rows if levels.get(r["trial"], (None, None))[1] == lab]
            tab.append({"level": lab, "trials": len(sub),
                        "methods": {m: {k: median_ci(_values(sub, m, k)) for k in keys} for m in methods}})
        out[factor] = tab
    return out


# --- picks for the panels ------------------------------------------------------------------------------------------
def pick_trials(rows, method, key="pa_mpjpe_pct") -> list[dict]:
    """The worst, the median and the best trial by the top-1 ``key`` of ``method`` (answered trials only)."""
    vals = [(r["methods"][method]["top1"][key], r["trial"]) for r in _ok(rows, method)
            if r["methods"][method].get("top1", {}).get(key) is not None]
    if not vals:
        return []
    vals.sort()
    picks = [("worst", vals[-1]), ("median", vals[(len(vals) - 1) // 2]), ("best", vals[0])]
    seen, out = set(), []
    for lab, (v, i) in picks:
        if i not in seen:
            seen.add(i)
            out.append({"label": lab, "trial": int(i), "method": method, "metric": key, "value": float(v)})
    return out


# --- results -------------------------------------------------------------------------------------------------------
def per_joint(rows, m):
    out = {}
    for j in sk.JOINT_IDS:
        pe = [r["methods"][m]["top1"]["joint_pe"].get(j) for r in _ok(rows, m)]
        er = [r["methods"][m]["top1"]["joint_err_deg"].get(j) for r in _ok(rows, m)]
        out[j] = {"pe": median_ci(pe), "err_deg": median_ci(er)}
    return out


def per_ratio(rows, m, names):
    return {n: median_ci([r["methods"][m]["top1"]["ratio_pe_each"].get(n) for r in _ok(rows, m)]) for n in names}


def by_noise(rows, methods):
    from .runner import summarize_rows
    levels = sorted({r.get("noise_px") for r in rows if r.get("noise_px") is not None})
    return {str(lv): summarize_rows([r for r in rows if r.get("noise_px") == lv], methods) for lv in levels}


def write_all(cfg, rows, out: Path, elapsed_s: float, panels=None, single_file=False) -> dict:
    """Write ``results.json``, the plots, ``report.md`` and ``report.html`` into ``out``; returns the results.

    ``panels``: the rendered worst / median / best trials (``pick_trials`` entries with an ``image`` path).
    ``single_file``: embed every image in report.html (base64), so the one file can be mailed.
    """
    if cfg["mode"] == "real2d":
        from .real2d import write_report
        return write_report(cfg, rows, out, elapsed_s)
    from .runner import summarize_rows
    from .trial import Context
    methods = cfg["estimator"]["methods"]
    ctx = Context(cfg)
    keys_top, keys_best = metric_keys(rows, methods, "top1"), metric_keys(rows, methods, "best")
    head = headline_metric(keys_top)
    summary = summarize_rows(rows, methods)
    res = {"format": FORMAT, "config": cfg, "package_version": package_version(), "elapsed_s": elapsed_s,
           "covering_set": list(ctx.cover), "ratios28": list(ctx.ratios28),
           "headline_metric": head,
           "bootstrap": {"method": "percentile", "confidence": 0.95, "resamples": BOOTSTRAP_RESAMPLES,
                         "seed": BOOTSTRAP_SEED},
           "summary": summary, "summary_ci": summary_ci(rows, methods, keys_top, keys_best),
           "summary_by_noise": by_noise(rows, methods),
           "breakdowns": breakdowns(rows, cfg, methods, [k for k in (head, "ratio_pe") if k in keys_top]),
           "per_joint": {m: per_joint(rows, m) for m in methods},
           "per_ratio": {m: per_ratio(rows, m, list(ctx.cover) + [n for n in ctx.ratios28 if n not in ctx.cover])
                         for m in methods},
           "panels": panels or [],
           "projection_check": _projection_check(rows),
           "real_metrics": bench_report.summaries(rows, methods), "trials": rows}
    atomic_write_text(out / "results.json", json.dumps(finite_json(res), indent=1, allow_nan=False, default=_default))
    plots = make_plots(res, rows, out, keys_top)
    md, body = render_tables(res, rows, ctx, plots, out=out, single_file=single_file)
    atomic_write_text(out / "report.md", md)
    atomic_write_text(out / "report.html", body)
    return res


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o).__name__)


def _projection_check(rows):
    d = [r["bpy_projection_max_px"] for r in rows if "bpy_projection_max_px" in r]
    return {"rendered_trials": len(d), "max_px": max(d) if d else None,
            "all_ok": all(r.get("bpy_projection_ok") for r in rows if "bpy_projection_max_px" in r)}


# --- plots ---------------------------------------------------------------------------------------------------------
_STYLES = [("#1f77b4", "-"), ("#d62728", "--"), ("#2ca02c", "-."), ("#9467bd", ":"), ("#ff7f0e", "-"),
           ("#8c564b", "--")]


def make_plots(res, rows, out: Path, keys) -> dict:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    methods = list(res["summary"])
    plots = {}
    show = [k for k in (res["headline_metric"], "pa_mpjpe_pct", "ratio_pe", "angle_error_deg") if k in keys]
    show = list(dict.fromkeys(show))
    if show:
        fig, axes = plt.subplots(1, len(show), figsize=(4.4 * len(show), 3.8), squeeze=False)
        for ax, key in zip(axes[0], show):
            hi = 0.0
            for k, m in enumerate(methods):
                v = np.sort(_finite(_values(rows, m, key)))
                if v.size:
                    col, ls = _STYLES[k % len(_STYLES)]
                    ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", color=col, ls=ls, lw=1.8,
                            label=f"{m} (n={v.size})")
                    hi = max(hi, float(np.percentile(v, 98)))
            if hi > 0:
                ax.set_xlim(0, hi * 1.05)
            ax.set_ylim(0, 1.0)
            ax.grid(alpha=0.3)
            ax.set_xlabel(label(key))
            ax.set_ylabel("share of trials with error <= x")
            ax.legend(fontsize=8, loc="lower right", title="method", title_fontsize=8)
        fig.suptitle("Cumulative error distributions, top-ranked hypothesis (x axis cut at the 98th percentile)",
                     fontsize=10)
        fig.tight_layout()
        fig.savefig(out / "errors_ecdf.png", dpi=80)
        plt.close(fig)
        plots["Cumulative error distributions (ECDF)"] = "errors_ecdf.png"

    bn = res["summary_by_noise"]
    if len(bn) > 1:
        lv = sorted(bn, key=float)
        x = np.array([float(v) for v in lv])
        nk = [k for k in ("pa_mpjpe_pct", "ratio_pe", "angle_error_deg") if k in keys]
        fig, axes = plt.subplots(1, len(nk), figsize=(4.4 * len(nk), 3.8), squeeze=False)
        for ax, key in zip(axes[0], nk):
            for k, m in enumerate(methods):
                col, ls = _STYLES[k % len(_STYLES)]
                cis = [median_ci(_values([r for r in rows if r.get("noise_px") == float(v)], m, key)) for v in lv]
                med = np.array([np.nan if c["median"] is None else c["median"] for c in cis])
                lo = np.array([np.nan if c["lo"] is None else c["lo"] for c in cis])
                hi = np.array([np.nan if c["hi"] is None else c["hi"] for c in cis])
                ax.errorbar(x + 0.04 * k * max(1.0, x.max()) / 4, med, yerr=[med - lo, hi - med], color=col, ls=ls,
                            marker="o", ms=4, capsize=3, label=m)
            ax.set_xlabel("click noise sigma (px)")
            ax.set_ylabel(f"median {label(key)}")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, title="method (bars: 95 % CI)", title_fontsize=8)
        fig.suptitle("Error against click noise, top-ranked hypothesis", fontsize=10)
        fig.tight_layout()
        fig.savefig(out / "error_vs_noise.png", dpi=80)
        plt.close(fig)
        plots["Error against click noise"] = "error_vs_noise.png"

    fig, ax = plt.subplots(figsize=(13, 4.6))
    w = 0.8 / max(1, len(methods))
    xs = np.arange(len(sk.JOINT_IDS))
    for k, m in enumerate(methods):
        pj = res["per_joint"][m]
        v = np.array([np.nan if pj[j]["err_deg"]["median"] is None else pj[j]["err_deg"]["median"]
                      for j in sk.JOINT_IDS])
        lo = np.array([np.nan if pj[j]["err_deg"]["lo"] is None else pj[j]["err_deg"]["lo"] for j in sk.JOINT_IDS])
        hi = np.array([np.nan if pj[j]["err_deg"]["hi"] is None else pj[j]["err_deg"]["hi"] for j in sk.JOINT_IDS])
        ax.bar(xs + k * w, v, w, yerr=[v - lo, hi - v], capsize=2, color=_STYLES[k % len(_STYLES)][0], label=m,
               error_kw={"lw": 0.8})
    ax.set_xticks(xs + w * (len(methods) - 1) / 2, sk.JOINT_IDS)
    ax.set_xlabel("joint (key below)")
    ax.set_ylabel("median abs. angle error (deg)")
    ax.set_title("Angle error per joint, top-ranked hypothesis: median over trials, bars = 95 % bootstrap CI",
                 fontsize=10)
    ax.legend(fontsize=8, title="method", title_fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    key = "   ".join(f"{j.id} = {j.name}" for j in sk.JOINTS)
    import textwrap
    fig.text(0.01, 0.01, "\n".join(textwrap.wrap("Joints: " + key, 190)), fontsize=7.5, va="bottom")
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    fig.savefig(out / "per_joint.png", dpi=80)
    plt.close(fig)
    plots["Angle error per joint"] = "per_joint.png"
    return plots


# --- tables --------------------------------------------------------------------------------------------------------
def _md_table(header, rows):
    lines = ["| " + " | ".join(str(c) for c in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _html_table(header, rows):
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in header)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>"


def _inline_html(text: str) -> str:
    """Markdown inline code and bold to HTML (the report's prose is written once, for both outputs)."""
    t = html.escape(text)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", t)


def _tuple(v):
    return "(" + ", ".join(f"{x:.2f}°" for x in v) + ")" if v is not None else "n/a"


def _paper_tables(res, rows, ctx, methods):
    """Tables 5 and 6 of the paper beside ours (the ``table6`` pose setting)."""
    out = []
    first = next((r for r in rows if r["trial"] == 0), None)
    n = len(rows)
    cols = ["Barron & Kakadiaris 2001 (one image) PE %"]
    for m in methods:
        cols += [f"{m}: trial 0 PE %", f"{m}: median [95 % CI] PE % over {n} subjects"]

    def t0(m, f):
        x = first["methods"].get(m) if first else None
        return _fmt(f(x["top1"])) if x and x.get("ok") else "n/a"
    trs = [[name, f"{pe:.2f}"] + [c for m in methods for c in
                                  (t0(m, lambda t: t["ratio_pe_each"].get(name)), _ci(res["per_ratio"][m].get(name)))]
           for name, pe in PAPER_TABLE5_PE.items()]
    note5 = ("Paper: Table 5, one image of a synthetic figure made with Jack, PE = 100 |r_hat - r| / r of each "
             "ratio. Ours: the same PE of the same ratio, on our Table 6 pose seen from the front with 1 px clicks; "
             f"trial 0 is the ANSUR II population mean (the paper's single subject's counterpart), the median runs "
             f"over the run's {n} cadre models.")
    out.append(("Table 5 beside ours: accuracy of the length estimates", ["ratio"] + cols, trs, note5))
    trs6 = [[j, f"{pe:.2f}"] + [c for m in methods for c in
                               (t0(m, lambda t: t["joint_pe"].get(j)), _ci(res["per_joint"][m][j]["pe"]))]
            for j, pe in PAPER_TABLE6_PE.items()]
    note6 = ("Paper: Table 6, PE = 100 ||theta_hat - theta|| / ||theta|| over the joint's angle vector (degrees), "
             "0 where the true angles are 0. Ours: the same definition on the Table 6 pose clipped to our joint "
             "limits (`poses.kind = \"table6\"`); a joint whose true vector is near 0 gives a large or undefined "
             "PE for any small error, which the paper's 0.00 rows hide.")
    out.append(("Table 6 beside ours: accuracy of the pose estimates", ["joint"] + cols, trs6, note6))
    return out


def tables(res, rows, ctx) -> list[tuple[str, list, list, str]]:
    """(title, header, rows, note) for every table of the report."""
    out = []
    methods = list(res["summary"])
    head = res["headline_metric"]
    sci = res["summary_ci"]
    counts = [[m, f"{s['answered']}/{s['trials']}", s["failed"], _ci(median_ci(
        [r["methods"][m]["solve_ms"] for r in _ok(rows, m)]), 0), _fmt(s["n_hypotheses"].get("median"), 0)]
        for m, s in res["summary"].items()]
    out.append(("Trials answered and solve time", ["method", "answered", "failed", "solve ms, median [95 % CI]",
                                                    "hypotheses returned, median"], counts, ""))
    for which, title in (("top1", "Accuracy of the top-ranked hypothesis"),
                         ("best_of_k", "Accuracy of the best of the returned hypotheses (oracle, per metric)")):
        keys = list(next(iter(sci.values()))[which]) if sci else []
        trs = [[label(k) + (" (headline)" if k == head and which == "top1" else "")] +
               [_ci(sci[m][which][k]) for m in methods] + [" / ".join(_fmt(sci[m][which][k]["p90"]) for m in methods)]
               for k in keys]
        out.append((title, ["metric"] + [f"{m}: median [95 % CI]" for m in methods] +
                    ["p90 (" + " / ".join(methods) + ")"], trs, ""))
    fails = [[m, reason, n] for m in methods for reason, n in res["summary"][m]["failures"].items()]
    if fails:
        out.append(("Failures (counted above, never dropped)", ["method", "reason", "trials"], fails, ""))
    for factor, tab in res["breakdowns"].items():
        keys = [k for k in (head, "ratio_pe") if tab and k in tab[0]["methods"][methods[0]]]
        hdr = [factor, "trials"] + [f"{m}: {label(k)}" for k in keys for m in methods]
        trs = [[t["level"], t["trials"]] + [_ci(t["methods"][m][k]) for k in keys for m in methods] for t in tab]
        out.append((f"By {factor}: median [95 % CI], top-ranked hypothesis", hdr, trs, ""))
    if res["config"]["poses"]["kind"] == "table6":
        out += _paper_tables(res, rows, ctx, methods)
    else:
        m0 = methods[0]
        first = next((r for r in rows if r["methods"].get(m0, {}).get("ok")), None)
        if first is not None and "truth" in first:  # the stick model's truth (a real skeleton has no model angles)
            t1 = first["methods"][m0]
            cover = list(t1["truth_ratios"])  # the trial's own population's covering set (sweeps vary it)
            tr = [["Actual"] + [f"{t1['truth_ratios'][n]:.4f}" for n in cover],
                  ["Estimated"] + [_fmt(t1["top1"]["ratios"].get(n), 4) for n in cover],
                  ["PE %"] + [_fmt(t1["top1"]["ratio_pe_each"].get(n), 4) for n in cover]]
            out.append((f"Table 5 layout: accuracy of the length estimates, trial {first['trial']} ({m0})",
                        [""] + cover, tr, ""))
            ta = first["truth"]["angles_deg"]
            ea = t1["top1"].get("angles_deg") or {}
            rows6 = [[j, _tuple(ta.get(j)), _tuple(ea.get(j)), _fmt(t1["top1"]["joint_pe"].get(j))]
                     for j in sorted(ta)]
            out.append((f"Table 6 layout: accuracy of the pose estimates, trial {first['trial']} ({m0})",
                        ["Joint", "Actual", "Estimated", "PE %"], rows6, ""))
    m0 = methods[0]
    names = list(res["per_ratio"][m0])
    out.append(("Ratio PE per ratio (top-1), median [95 % CI] (%); covering set first",
                ["ratio"] + methods, [[n] + [_ci(res["per_ratio"][m][n]) for m in methods] for n in names], ""))
    out.append(("Pose accuracy per joint (top-1): Table 6 PE % and abs. error (deg), median [95 % CI]",
                ["joint"] + [f"{m} PE %" for m in methods] + [f"{m} deg" for m in methods],
                [[j] + [_ci(res["per_joint"][m][j]["pe"]) for m in methods] +
                 [_ci(res["per_joint"][m][j]["err_deg"]) for m in methods] for j in sk.JOINT_IDS], ""))
    real = bench_report.tables(res, rows)
    return real + out if res["config"]["mode"] == "bench" else out + real


def _image_src(p: str, out: Path | None, single_file: bool) -> str:
    if single_file and out is not None and (out / p).is_file():
        return "data:image/png;base64," + base64.b64encode((out / p).read_bytes()).decode("ascii")
    return p


def render_tables(res, rows, ctx, plots, out: Path | None = None, single_file=False):
    cfg = res["config"]
    s0 = res["summary"]
    head_metric = res["headline_metric"]
    oc = cfg["observation"]
    occl = (f"self-occlusion by the body{' plus' if oc['occlusion'] else ''}" if oc.get("self_occlusion") else "")
    occl += (f" {100 * oc['occlusion']:g} % at random" if oc["occlusion"] else ("" if occl else "none"))
    # whether the estimator was told the noise changes its figures (docs/solver.md, "how precise the clicks are")
    said = " (its SD given in the observation)" if oc.get("give_click_sd") else ""
    head = (f"Config `{cfg['name']}`: {len(rows)} trials, subjects `{cfg['subjects']['kind']}`, poses "
            f"`{cfg['poses']['kind']}`, noise {oc['noise_px']} px{said}, occlusion: {occl.strip()}, parallel threshold "
            f"{cfg['parallel']['threshold_deg']} deg, methods {', '.join(s0)}; {res['elapsed_s']:.0f} s; "
            f"version {version_text(res['package_version'])}.")
    if cfg["mode"] == "bench":
        cc = cfg["camera"]
        D = cc.get("distance_statures", 0.0)
        camera = ("scaled orthographic camera" if not D else
                  f"pinhole camera {D:g} statures away, its focal length "
                  f"{'given in the observation' if cc.get('give_focal') else 'not given'}")
        side = cfg["bench"].get("split", "bench")
        clips = "bench clips (held out from every prior)" if side == "bench" else "prior clips (the tuning side)"
        # a run recorded before the re-posing has no such key: its dummy frames kept the dummy's lengths
        dummy = ("" if "cmu_diverse" not in cfg["bench"]["sources"] else
                 "; cmu_diverse's poses re-posed onto one cmu_bvh_3dsmax subject's skeleton per case"
                 if cfg["bench"].get("diverse_skeletons", "dummy") == "subjects" else
                 "; cmu_diverse on the retargeted dummy's own proportions")
        head = (f"Config `{cfg['name']}` (real-data bench): {len(rows)} trials, truth = the joint centres of the "
                f"{clips} of {', '.join(cfg['bench']['sources'])} (evaluation/data/mocap_split.toml{dummy}), "
                f"{camera}, noise "
                f"{oc['noise_px']} px at {cfg['bench']['person_px']:.0f} px per stature{said}, elevation "
                f"{cc['elevation_deg']} deg, marks within {cfg['parallel']['threshold_deg']} deg, methods "
                f"{', '.join(s0)}; {res['elapsed_s']:.0f} s; version {version_text(res['package_version'])}.")
    pc = res["projection_check"]
    proj = (f"Blender vs numpy projection: {pc['rendered_trials']} rendered trials, max difference "
            f"{_fmt(pc['max_px'], 4)} px ({'ok' if pc['all_ok'] else 'MISMATCH'}).") if pc["rendered_trials"] else ""
    bs = res["bootstrap"]
    notes = (f"**Headline: {label(head_metric)}.** Every median carries a {int(100 * bs['confidence'])} % bootstrap "
             f"interval in brackets (`scipy.stats.bootstrap`, {bs['method']} method, {bs['resamples']} resamples, "
             f"seed {bs['seed']}): the spread of the median over resampled trial sets, so it narrows as trials grow.  "
             "Definitions: " + ("segment direction error = mean angle between estimated and true directions of "
                                "the segments whose two ends are clicked; " if head_metric == "seg_dir_deg" else "") +
             "ratio PE = 100 |r_hat - r| / r; angle PE (Table 6) per joint = "
             "100 ||theta_hat - theta|| / ||theta|| (the trial's value is the mean over joints whose true angle "
             "vector is at least 1 deg); angle error = mean absolute DOF error; PA-MPJPE = mean site error after a "
             "similarity alignment, in % of stature and in mm at the subject's size; best-of-K = each metric's "
             "minimum over the returned hypotheses.")
    sci = res["summary_ci"]
    lead = (f"**{label(head_metric)}, top-ranked hypothesis, median [95 % interval]:** " +
            "; ".join(f"{m} {_ci(sci[m]['top1'].get(head_metric))}" for m in sci) + ".")
    md = [f"# Evaluation report: {cfg['name']}", "", lead, "", head, "", proj, "", notes, ""]
    hb = [f"<h1>Evaluation report: {html.escape(cfg['name'])}</h1>", f"<p class='lead'>{_inline_html(lead)}</p>",
          f"<p>{_inline_html(head)}</p>",
          f"<p>{_inline_html(proj)}</p>", f"<p class='note'>{_inline_html(notes)}</p>"]

    def img(p, alt):
        return f'<img src="{_image_src(p, out, single_file)}" alt="{html.escape(alt)}">'
    panels = [p for p in res.get("panels") or [] if p.get("image")]
    if panels:
        m = panels[0]["method"]
        title = f"Worst, median and best trial ({m} method, by top-1 {label(panels[0]['metric'])})"
        cap = ("(a) the render with the clicks (green: segments marked parallel), (b) the estimate's stick figure "
               "over it, (c) a side view of the estimate (orange) aligned on the truth (grey).")
        md += [f"## {title}", "", cap, ""]
        hb += [f"<h2>{html.escape(title)}</h2>", f"<p>{html.escape(cap)}</p>"]
        for p in panels:
            t = f"{p['label']}: trial {p['trial']}, {label(p['metric'])} {p['value']:.2f}"
            md += [f"**{t}**", "", f"![{t}]({p['image']})", ""]
            hb.append(f"<figure>{img(p['image'], t)}<figcaption>{html.escape(t)}</figcaption></figure>")
    for title, header, trs, note in tables(res, rows, ctx):
        md += [f"## {title}", "", _md_table(header, trs), ""] + ([note, ""] if note else [])
        hb += [f"<h2>{html.escape(title)}</h2>", _html_table(header, trs)]
        if note:
            hb.append(f"<p class='note'>{_inline_html(note)}</p>")
    md += ["## Plots", ""]
    hb += ["<h2>Plots</h2>"]
    for k, p in plots.items():
        md += [f"![{k}]({p})", ""]
        hb.append(f"<figure>{img(p, k)}<figcaption>{html.escape(k)}</figcaption></figure>")
    imgs = [(r["trial"], m, p) for r in rows if r.get("images") for m, p in r["images"].items() if m != "render"]
    if imgs:
        md += ["## The first trials, rendered (Blender projection check)", ""]
        hb.append("<h2>The first trials, rendered (Blender projection check)</h2>")
        for t, m, p in imgs:
            md += [f"Trial {t}, {m}:", "", f"![trial {t} {m}]({p})", ""]
            hb.append(f"<figure>{img(p, f'trial {t} {m}')}<figcaption>Trial {t}, {html.escape(m)}</figcaption>"
                      "</figure>")
    style = ("<style>body{font-family:sans-serif;margin:2em;max-width:1400px;color:#222}table{border-collapse:"
             "collapse;font-size:12px;margin-bottom:0.6em}td,th{border:1px solid #ccc;padding:2px 6px;text-align:"
             "left}th{background:#f3f4f6}h2{font-size:1.1em;margin-top:1.6em}.note{font-size:12px;color:#444;"
             "max-width:1100px}code{background:#f3f4f6;padding:0 3px}figure{margin:0 0 1em 0}img{max-width:100%}"
             "figcaption{font-size:12px;color:#444}.lead{font-size:1.1em;background:#f0f7ff;padding:6px 10px;"
             "border-left:4px solid #1f77b4}</style>")
    body = f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(cfg['name'])}</title>{style}" \
           f"</head><body>{''.join(hb)}</body></html>"
    return "\n".join(md), body
