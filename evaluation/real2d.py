"""Real 2D annotations without 3D truth: LSP's 2000 people and the COCO persons of ``test_coco.json``.

What can be known without truth: the share answered, the reprojection RMS, whether the estimated covering-set
ratios are plausible for the population (Mahalanobis distance to the cadre family's ratio distribution, against a
chi-square quantile), whether the joint limits are respected, and the reconstruction drawn over the one photo we
have (COCO 785, the skier).

Approximations (documented in the report): LSP's "neck" is used as ``sp`` and "head top" as ``vx``; where the
annotations have no waist, ``wt`` is placed on the pelvis-to-``sp`` line at the population's LT/(LT+UT) fraction
(straight spine); COCO has no ``sp`` or ``at``: the shoulders' and ears' midpoints are used
(``keypoints.landmarks_from_coco``).  The simulated user marks a segment parallel
when its projected length is within cos(threshold) of the longest-looking limb's scale.
"""

from __future__ import annotations

import json
import math

import numpy as np

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.camera import ScaledOrthographic
from anthropose_addon.estimator.fileio import atomic_write_text
from anthropose_addon.estimator.keypoints import LSP_JOINT_SITES, add_midpoint_sites, landmarks_from_coco

from . import metrics as M
from .config import resolve
from .store import finite_json

__all__ = ["load_people", "run_person", "write_report"]
LIMB_SEGMENTS = ("LUA", "RUA", "LLA", "RLA", "LUL", "RUL", "LLL", "RLL")
_PEOPLE = {}


def _derive(lm: dict, mean_mm) -> list[str]:
    m = dict(zip(sk.SEGMENT_NAMES, mean_mm))
    derived = add_midpoint_sites(lm)  # the keypoint mapping's sp between the shoulders
    if "wt" not in lm and "lh" in lm and "rh" in lm and "sp" in lm:
        pv = (np.asarray(lm["lh"]) + np.asarray(lm["rh"])) / 2
        f = m["LT"] / (m["LT"] + m["UT"])
        lm["wt"] = (pv + f * (np.asarray(lm["sp"]) - pv)).tolist()
        derived.append("wt")
    return derived


def _parallel(lm: dict, mean_mm, threshold_deg: float) -> list[str]:
    m = dict(zip(sk.SEGMENT_NAMES, mean_mm))
    h = {}
    for s in sk.SEGMENTS:
        a, b = sk.segment_sites(s.id)
        if a in lm and b in lm and a != b:
            h[s.id] = float(np.linalg.norm(np.asarray(lm[b]) - np.asarray(lm[a]))) / m[s.id]
    limbs = [h[s] for s in LIMB_SEGMENTS if s in h]
    if not limbs:
        return []
    scale = max(limbs)
    c = math.cos(math.radians(threshold_deg))
    return [s for s in h if s in LIMB_SEGMENTS + ("UT", "LC", "RC") and h[s] >= c * scale]


def load_people(cfg) -> list[dict]:
    key = json.dumps(cfg["real2d"], sort_keys=True) + cfg["data_dir"]
    if key in _PEOPLE:
        return _PEOPLE[key]
    from anthropose_addon.estimator import anthropometry
    from scipy.io import loadmat
    rc = cfg["real2d"]
    data = resolve(cfg["data_dir"]) / "annotations2d"
    mean = anthropometry.load_population(cfg["population"]).mean
    people = []
    if "lsp" in rc["datasets"] and rc["lsp_limit"] > 0:
        J = loadmat(str(data / "lsp" / "joints.mat"))["joints"]  # 3 x 14 x 2000; flag 1 = occluded
        for k in range(min(rc["lsp_limit"], J.shape[2])):
            lm = {LSP_JOINT_SITES[j]: [float(J[0, j, k]), float(J[1, j, k])] for j in range(14) if J[2, j, k] == 0}
            people.append({"dataset": "lsp", "id": f"im{k + 1:04d}", "landmarks": lm, "image": None})
    if "coco" in rc["datasets"]:
        d = json.loads((data / "coco" / "test_coco.json").read_text())
        imgs = {im["id"]: im for im in d["images"]}
        for a in d["annotations"]:
            if a.get("num_keypoints", 0) < 5:
                continue
            lm = landmarks_from_coco(a["keypoints"])  # the estimator's one COCO mapping (at, sp from midpoints)
            im = imgs[a["image_id"]]
            people.append({"dataset": "coco", "id": f"{a['image_id']}/{a['id']}", "image_id": a["image_id"],
                           "file": im["file_name"], "landmarks": lm, "image": [im["width"], im["height"]]})
    for p in people:
        p["derived"] = _derive(p["landmarks"], mean) if rc["derive_sites"] else []
        p["parallel"] = _parallel(p["landmarks"], mean, rc["threshold_deg"])
    _PEOPLE[key] = people
    return people


def _observation(cfg, p) -> dict:
    obs = {"format": "anthropose.observation/1", "landmarks": p["landmarks"], "parallel": p["parallel"],
           "population": cfg["population"]}
    if p["image"]:
        obs["image"] = {"width": p["image"][0], "height": p["image"][1]}
    return obs


def score_real(est: dict, p: dict, ctx, keep_sites=False) -> dict:
    from .samplers import angles_from_dict
    h = est["hypotheses"][0]
    lm = p["landmarks"]
    uv = ScaledOrthographic.from_dict(h["camera"]).project(np.array([h["sites"][n] for n in lm]))
    rms = M.reprojection_rms(uv, np.array(list(lm.values())))
    idx = [ctx.ratios28.index(n) for n in ctx.cover]
    r = np.array([M.ratio_value(n, h["lengths"]) for n in ctx.cover])
    ref = ctx.ratio_reference(ctx.cfg["real2d"]["plausible_quantile"])
    d_pop = ref.distance(r)
    # for comparison only: the distance to the cadre family's ratio spread (not a population distribution)
    mu, C = ctx.ratio_mean[idx], ctx.ratio_cov[np.ix_(idx, idx)]
    d_cadre = float(math.sqrt(max(0.0, (r - mu) @ np.linalg.pinv(C) @ (r - mu))))
    a = angles_from_dict(h["angles"])
    tol = math.radians(0.5)
    lim = ctx.fit_limits
    inside = (a >= lim.lower - tol) & (a <= lim.upper + tol)
    out = {"rms_px": rms, "rms_px_reported": h.get("rms_px"), "mahalanobis": d_pop, "mahalanobis_cadre": d_cadre,
           "plausible": bool(d_pop * d_pop <= ref.threshold_d2), "limits_share": float(inside.mean()),
           "limits_all": bool(inside.all()), "violations": [sk.DOF_IDS[k] for k in np.flatnonzero(~inside)],
           "violation_deg": {sk.DOF_IDS[k]: round(float(np.degrees(max(lim.lower[k] - a[k],
                                                                        a[k] - lim.upper[k]))), 2)
                             for k in np.flatnonzero(~inside)},
           "ratios": dict(zip(ctx.cover, r.tolist())), "n_hypotheses": len(est["hypotheses"])}
    if keep_sites:
        out["sites"] = h["sites"]
        out["camera"] = h["camera"]
    return out


def run_person(cfg, i, ctx) -> dict:
    from .trial import run_methods
    p = load_people(cfg)[i]
    keep = p["dataset"] == "coco"
    res = run_methods(cfg, _observation(cfg, p), score=lambda est: {"top1": score_real(est, p, ctx, keep)})
    return {"trial": i, "dataset": p["dataset"], "id": p["id"], "n_landmarks": len(p["landmarks"]),
            "derived": p["derived"], "parallel": p["parallel"],
            "methods": {m: {k: v for k, v in r.items() if not k.startswith("_")} for m, r in res.items()}}


def summarize(rows, methods) -> dict:
    out = {}
    for ds in sorted({r.get("dataset") for r in rows if r.get("dataset")}) + ["all"]:
        rr = [r for r in rows if ds == "all" or r.get("dataset") == ds]
        out[ds] = {}
        for m in methods:
            rs = [r["methods"][m] for r in rr if m in r.get("methods", {})]
            ok = [x for x in rs if x.get("ok")]
            reasons = {}
            for x in rs:
                if not x.get("ok"):
                    k = (x.get("error") or "unknown")[:160]
                    reasons[k] = reasons.get(k, 0) + 1
            t = [x["top1"] for x in ok]
            out[ds][m] = {"people": len(rs), "answered": len(ok), "answered_share": len(ok) / len(rs) if rs else None,
                          "failures": reasons, "rms_px": M.summarize([x["rms_px"] for x in t]),
                          "mahalanobis": M.summarize([x["mahalanobis"] for x in t]),
                          "mahalanobis_cadre": M.summarize([x.get("mahalanobis_cadre") for x in t]),
                          "plausible_share": float(np.mean([x["plausible"] for x in t])) if t else None,
                          "limits_respected_share": float(np.mean([x["limits_all"] for x in t])) if t else None,
                          "dof_within_limits_share": float(np.mean([x["limits_share"] for x in t])) if t else None,
                          "solve_ms": M.summarize([x["solve_ms"] for x in ok])}
    return out


def write_report(cfg, rows, out, elapsed_s) -> dict:
    import html as H
    from .drawing import draw_trial_figure
    from .report import _fmt, _html_table, _md_table, _mp, package_version
    methods = cfg["estimator"]["methods"]
    summ = summarize(rows, methods)
    from .trial import Context
    ref = Context(cfg).ratio_reference(cfg["real2d"]["plausible_quantile"])
    res = {"format": "anthropose.evaluation/1", "config": cfg, "package_version": package_version(),
           "elapsed_s": elapsed_s, "summary": summ["all"], "summary_by_dataset": summ,
           "plausibility_reference": ref.describe(), "trials": rows}
    atomic_write_text(out / "results.json", json.dumps(finite_json(res), indent=1, allow_nan=False))
    hdr = ["dataset", "method", "answered", "rms px med / p90", "Mahalanobis (population) med / p90",
           "plausible", "(cadre-spread Mahalanobis med / p90)",
           "all limits respected", "DOFs within limits", "solve ms med / p90"]
    trs = [[ds, m, f"{s['answered']}/{s['people']}", _mp(s["rms_px"]), _mp(s["mahalanobis"]),
            _fmt(s["plausible_share"]), _mp(s["mahalanobis_cadre"]), _fmt(s["limits_respected_share"]), _fmt(s["dof_within_limits_share"], 3),
            _mp(s["solve_ms"])] for ds, d in summ.items() for m, s in d.items()]
    # the skier
    images = []
    photo_id = cfg["real2d"]["photo_image_id"]
    people = load_people(cfg)
    for r in rows:
        p = people[r["trial"]]
        if p["dataset"] != "coco" or p.get("image_id") != photo_id:
            continue
        import matplotlib.image as mpimg
        path = resolve(cfg["data_dir"]) / "annotations2d" / "coco" / "images" / p["file"]
        img = mpimg.imread(str(path)) if path.exists() else None
        for m in methods:
            x = r["methods"][m]
            est_uv = est_sites = None
            if x.get("ok") and "sites" in x["top1"]:
                cam = ScaledOrthographic.from_dict(x["top1"]["camera"])
                est_sites = x["top1"]["sites"]
                est_uv = {n: tuple(cam.project(np.asarray(v))) for n, v in est_sites.items()}
            f = out / "images" / f"coco_{photo_id}_{r['id'].split('/')[1]}_{m}.png"
            pts = np.array(list(p["landmarks"].values()) + (list(est_uv.values()) if est_uv else []), float)
            lo, hi = pts.min(0), pts.max(0)
            pad = 0.25 * max(hi - lo)
            crop = (max(0.0, lo[0] - pad), min(p["image"][0], hi[0] + pad),
                    max(0.0, lo[1] - pad), min(p["image"][1], hi[1] + pad))
            draw_trial_figure(f, img, p["landmarks"], p["parallel"], est_uv=est_uv, est_sites=est_sites, crop=crop,
                              dpi=110,
                              title=f"COCO {r['id']} - {m}" + ("" if x.get("ok") else f" - FAILED: {x['error'][:60]}"),
                              width=p["image"][0], height=p["image"][1])
            images.append((m, f"images/{f.name}"))
    q = cfg["real2d"]["plausible_quantile"]
    note = ("No 3D truth. Plausible = squared Mahalanobis distance of the top hypothesis's 7 covering-set ratios "
            f"({', '.join(ref.names)}) to the {cfg['population']} population's ratio distribution (mean and "
            f"covariance of the ratios of {ref.n_draws // 2} draws from the population Gaussian of the 22 lengths) "
            f"at most chi2_7.ppf({q}) = {ref.threshold_d2:.2f}; on independent draws this threshold admits "
            f"{100 * ref.coverage:.1f} % of genuine population members (the ratios are not exactly Gaussian).  The "
            "cadre-spread distance (to the 143 cadre models' ratio covariance, which is not a population "
            "distribution: the models lie on a radius-3.75 shell of 7 components) is shown for comparison only.  "
            "Limits respected = every DOF within the joint limits the estimator fits within (the anatomical "
            "table with the toe's convention slack, limits.fitting_limits) +0.5 deg.  "
            "Derived sites: wt on the pelvis-sp line at the population LT/(LT+UT) fraction; COCO sp = shoulder "
            "midpoint; LSP neck = sp, head top = vx.  Parallel marks: limbs whose projected length is within "
            f"cos({cfg['real2d']['threshold_deg']} deg) of the best-looking limb's scale.")
    md = [f"# Evaluation report: {cfg['name']} (real 2D annotations)", "", note, "", _md_table(hdr, trs), ""]
    hb = [f"<h1>Evaluation report: {H.escape(cfg['name'])}</h1><p>{H.escape(note)}</p>", _html_table(hdr, trs)]
    for m, p in images:
        md += [f"![skier {m}]({p})", ""]
        hb.append(f'<p>{H.escape(m)}<br><img src="{p}"></p>')
    atomic_write_text(out / "report.md", "\n".join(md))
    atomic_write_text(out / "report.html", "<!doctype html><html><head><meta charset='utf-8'><style>body{font-family:"
                                     "sans-serif}td,th{border:1px solid #ccc;padding:2px 6px}table{border-collapse:"
                                     "collapse}</style></head><body>" + "".join(hb) + "</body></html>")
    return res
