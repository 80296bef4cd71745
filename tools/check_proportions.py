#!/usr/bin/env python3
"""Check the model's joint-centre proportions against real people: CMU skeletons and LSP annotators' clicks.

Two references, neither used to derive the statistics:

1. **CMU skeletons.**
The 29 BVH files in ``../shared/data/mocap/cmu_bvh_3dsmax`` hold 27 CMU subjects' calibrated skeletons
(joint centres fitted by the capture system; ../shared/data/PROVENANCE-mocap-2d.md).  For every subject we
take the limb lengths from the BVH offsets (left and right averaged; a subject with several clips is
averaged over them) and compare their ratios with the same ratios over the ANSUR II subjects, computed
per subject with the joint-centre lengths of ``tools/derive_anthropometry.py`` and, for comparison, with
the earlier bony-landmark lengths (acromion-radiale, ...).

Only limb lengths and limb ratios are used: the BVH torso lacks the thorax bone (PROVENANCE caveat), so
no torso or stature ratio is taken from it; the upper arm is normalised by the leg (thigh + shank)
instead of stature.  The BVH forearm lacks the ASF wrist bone (``lhand`` sits at offset 0 from
``LeftWrist``, the way ``lowerneck`` sits at offset 0 where the thorax was dropped): elbow -> "LeftWrist" is
the radius alone, 0.63 upper arms.  The forearm is the radius plus the restored wrist bone,
``evaluation.bench.WRIST_OVER_RADIUS`` of it (the bench restores it the same way).

2. **LSP / LSP-extended annotations** (``../shared/data/annotations2d``): 12 000 people whose joints were
clicked by annotators, i.e. the sites *as people click them*.  Only 2D lengths exist, so for every person
with the three joints of a ratio visible we take the ratio of the *projected* lengths and report the median
over people.  Foreshortening makes each projected ratio noisy; the median equals the true ratio only when
both segments are foreshortened alike, so this is an indication, not a measurement (the sports poses of LSP
foreshorten the forearm more often than the upper arm, which biases LLA/LUA low).

Usage::

    .venv/bin/python tools/check_proportions.py            # writes evaluation/data/real_proportions.json
    .venv/bin/python tools/check_proportions.py --check    # compares with the committed JSON
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from anthropose_addon.estimator.keypoints import LSP_JOINT_SITES  # noqa: E402
from evaluation.bench import WRIST_OVER_RADIUS  # noqa: E402
from evaluation.bvh import read_bvh  # noqa: E402

DEFAULT_SHARED = REPO.parent / "shared" / "data"
DEFAULT_OUT = REPO / "evaluation" / "data" / "real_proportions.json"
FORMAT = "anthropose-real-proportions/1"

#: Length name -> (left BVH joint, right BVH joint): the length is the joint's offset from its parent.
BVH_LENGTHS = {
    "LUA": ("LeftElbow", "RightElbow"),        # shoulder joint -> elbow
    "LLA": ("LeftWrist", "RightWrist"),        # elbow -> end of radius; x (1 + WRIST_OVER_RADIUS) below
    "LUL": ("LeftKnee", "RightKnee"),          # hip joint -> knee
    "LLL": ("LeftAnkle", "RightAnkle"),        # knee -> ankle
    "LC": ("LeftShoulder", "RightShoulder"),   # collar -> shoulder joint (the clavicle bone itself)
}

#: Ratios checked: numerator, denominator (a tuple is a sum).  ``comparable`` False = BVH caveat.
RATIOS = (
    ("LLA/LUA", "LLA", "LUA", True),
    ("LLL/LUL", "LLL", "LUL", True),
    ("LUL/LUA", "LUL", "LUA", True),
    ("LUA/(LUL+LLL)", "LUA", ("LUL", "LLL"), True),
    ("LC/LUA", "LC", "LUA", True),
)

#: The three limb ratios of issue 9's proportion metric (forearm/upper arm, shank/thigh, thigh/upper arm).
ISSUE_RATIOS = ("LLA/LUA", "LLL/LUL", "LUL/LUA")


#: Length name -> (proximal, distal) site, left side; the right side is mirrored.
SITE_LENGTHS = {"LUA": ("ls", "le"), "LLA": ("le", "lw"), "LUL": ("lh", "lk"), "LLL": ("lk", "la")}

#: Ratios taken from 2D annotations (the ones whose segments are all clicked in LSP).
ANNOTATION_RATIOS = ("LLA/LUA", "LLL/LUL", "LUL/LUA")


def _derive_module():
    spec = importlib.util.spec_from_file_location("derive_anthropometry", REPO / "tools" / "derive_anthropometry.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def cmu_lengths(mocap_dir: Path) -> dict[str, dict[str, float]]:
    """Per CMU subject (the number before ``_`` in the file name): limb lengths in BVH units."""
    per: dict[str, list[dict[str, float]]] = {}
    files = sorted(Path(mocap_dir).glob("*.bvh"))
    if not files:
        raise FileNotFoundError(f"no .bvh files in {mocap_dir}")
    for f in files:
        b = read_bvh(f)
        off = {j.name: np.asarray(j.offset, float) for j in b.joints}
        d = {k: float(np.mean([np.linalg.norm(off[l]), np.linalg.norm(off[r])])) for k, (l, r) in BVH_LENGTHS.items()}
        d["LLA"] *= 1.0 + WRIST_OVER_RADIUS  # the dropped wrist bone
        per.setdefault(f.name.split("_")[0], []).append(d)
    return {s: {k: float(np.mean([d[k] for d in v])) for k in BVH_LENGTHS} for s, v in sorted(per.items())}


def annotation_ratios(annot_dir: Path) -> dict[str, dict]:
    """Median (and quartiles) over people of the projected-length ratios in LSP and LSP-extended.

    A person-side counts for a ratio when the joints of both its segments are visible and both projected
    lengths exceed 5 px.  Left and right sides are pooled.
    """
    from scipy.io import loadmat
    sets = {}
    lsp = loadmat(str(Path(annot_dir) / "lsp" / "joints.mat"))["joints"]          # 3 x 14 x 2000, flag 1 = occluded
    sets["lsp"] = (np.transpose(lsp, (2, 1, 0))[:, :, :2], np.transpose(lsp, (2, 1, 0))[:, :, 2] == 0)
    ext = loadmat(str(Path(annot_dir) / "lspet" / "joints.mat"))["joints"]        # 14 x 3 x 10000, flag 1 = visible
    sets["lspet"] = (np.transpose(ext, (2, 0, 1))[:, :, :2], np.transpose(ext, (2, 0, 1))[:, :, 2] == 1)
    col = {s: i for i, s in enumerate(LSP_JOINT_SITES)}
    out = {}
    for name, (P, vis) in sets.items():
        per = {}
        for side in ("l", "r"):
            L, ok = {}, {}
            for seg, (a, b) in SITE_LENGTHS.items():
                a, b = side + a[1:], side + b[1:]
                L[seg] = np.linalg.norm(P[:, col[a]] - P[:, col[b]], axis=1)
                ok[seg] = vis[:, col[a]] & vis[:, col[b]] & (L[seg] > 5.0)
            for r in ANNOTATION_RATIOS:
                num, den = r.split("/")
                m = ok[num] & ok[den]
                per.setdefault(r, []).append(L[num][m] / L[den][m])
        out[name] = {"neck_above_shoulders": _neck_above_shoulders(P, vis, col)}
        for r, v in per.items():
            v = np.concatenate(v)
            q1, med, q3 = np.percentile(v, [25, 50, 75])
            out[name][r] = {"n": int(v.size), "median": round(float(med), 4),
                            "q1": round(float(q1), 4), "q3": round(float(q3), 4)}
    return out


def _neck_above_shoulders(P: np.ndarray, vis: np.ndarray, col: dict) -> dict:
    """How far above the line of the two shoulder clicks the "neck" (``sp``) is clicked, per shoulder width.

    People standing upright (shoulder-to-hip midline within ~18 deg of the image vertical) and seen roughly
    from the front (shoulder width > 0.6 x that midline), all five points visible.  The stick model puts
    the shoulder joint centres level with ``sp`` at rest (lateral clavicle rest direction).
    """
    ls, rs, lh, rh, sp = (col[k] for k in ("ls", "rs", "lh", "rh", "sp"))
    ok = vis[:, ls] & vis[:, rs] & vis[:, lh] & vis[:, rh] & vis[:, sp]
    sm = (P[:, ls] + P[:, rs]) / 2
    down = (P[:, lh] + P[:, rh]) / 2 - sm
    trunk = np.linalg.norm(down, axis=1)
    width = np.linalg.norm(P[:, ls] - P[:, rs], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        down = down / trunk[:, None]
        m = ok & (trunk > 10) & (width > 10) & (down[:, 1] > 0.95) & (width > 0.6 * trunk)   # image y is down
        d = np.einsum("ij,ij->i", sm - P[:, sp], down)[m] / width[m]
    q1, med, q3 = np.percentile(d, [25, 50, 75])
    return {"n": int(d.size), "median_per_shoulder_width": round(float(med), 4),
            "q1": round(float(q1), 4), "q3": round(float(q3), 4)}


def _ratio(L: dict, num, den) -> np.ndarray:
    def get(x):
        return sum(np.asarray(L[k], float) for k in x) if isinstance(x, tuple) else np.asarray(L[x], float)
    return get(num) / get(den)


def ansur_lengths(anthro_dir: Path) -> dict[str, dict[str, dict[str, np.ndarray]]]:
    """ANSUR II per-subject lengths {model: {population: {segment: (n,)}}}, screened like the derivation."""
    d = _derive_module()
    from anthropose_addon.estimator import skeleton
    hip = d.hip_factor(anthro_dir)
    out = {"joint_centre": {}, "landmark": {}}
    parts = {}
    for sex, fname in (("male", "ANSUR_II_MALE_Public.csv"), ("female", "ANSUR_II_FEMALE_Public.csv")):
        c = d.read_ansur2(anthro_dir / "ansur2" / fname)
        X = d.segment_lengths(c, hip[sex]["k"], d.joint_centre_offsets(c, sex))
        keep = d.screen(X)
        parts[sex] = (X[keep], d.segment_lengths(c, hip[sex]["k"])[keep])
    idx = {s: i for i, s in enumerate(skeleton.SEGMENT_NAMES)}
    for pop, sexes in (("ansur2-male", ("male",)), ("ansur2", ("male", "female"))):
        for m, j in (("joint_centre", 0), ("landmark", 1)):
            X = np.vstack([parts[s][j] for s in sexes])
            out[m][pop] = {k: X[:, idx[k]] for k in BVH_LENGTHS}
    return out


def _stats(x) -> dict:
    x = np.asarray(x, float)
    return {"mean": round(float(x.mean()), 4), "sd": round(float(x.std(ddof=1)), 4)}


def check(shared: Path | str = DEFAULT_SHARED) -> dict:
    """The whole comparison document (see the module docstring)."""
    shared = Path(shared)
    cmu = cmu_lengths(shared / "mocap" / "cmu_bvh_3dsmax")
    ansur = ansur_lengths(shared / "anthropometry")
    cmu_cols = {k: np.array([v[k] for v in cmu.values()]) for k in BVH_LENGTHS}
    ratios = {}
    for name, num, den, comparable in RATIOS:
        r_cmu = _ratio(cmu_cols, num, den)
        row = {"comparable": comparable, "cmu": _stats(r_cmu)}
        for model, pops in ansur.items():
            for pop, L in pops.items():
                r = _ratio(L, num, den)
                st = _stats(r)
                # The population-mean predictor on real people: every CMU subject gets the model's mean ratio.
                st["cmu_mean_abs_rel_error"] = round(float(np.mean(np.abs(st["mean"] - r_cmu) / r_cmu)), 4)
                st["cmu_mean_z"] = round(float((r_cmu.mean() - st["mean"]) / st["sd"]), 3)
                row[f"{model}:{pop}"] = st
        ratios[name] = row
    annot = annotation_ratios(shared / "annotations2d")
    for name, per in annot.items():
        for r, st in per.items():
            if r in ratios:
                ratios[r][f"annotations2d:{name}"] = st
    summary = {}
    for key in next(iter(ratios.values())):
        if ":" in key and not key.startswith("annotations2d"):
            summary[key] = {
                "issue_ratios_error": round(float(np.mean([ratios[n][key]["cmu_mean_abs_rel_error"]
                                                           for n in ISSUE_RATIOS])), 4),
                "comparable_leg_arm_ratios_error": round(float(np.mean(
                    [ratios[n][key]["cmu_mean_abs_rel_error"] for n in ("LLL/LUL", "LUL/LUA")])), 4),
            }
            # distance of the model's mean ratio from the annotators' median, relative, per data set
            for name in annot:
                summary[key][f"{name}_median_rel_diff"] = {
                    r: round(float(ratios[r][key]["mean"] / annot[name][r]["median"] - 1), 4)
                    for r in ANNOTATION_RATIOS}
    return {
        "format": FORMAT,
        "generator": "tools/check_proportions.py",
        "cmu_subjects": list(cmu),
        "n_cmu_subjects": len(cmu),
        "note": "annotations2d:<set>: median (quartiles) over LSP / LSP-extended people of the ratio of clicked, "
                "projected lengths (foreshortened: an indication, not a measurement). CMU: each subject's own calibrated skeleton (BVH offsets, L/R averaged, clips of one subject "
                "averaged). ANSUR: per-subject ratios of the joint-centre model (anthropometry.json) and of the "
                "earlier bony-landmark model. cmu_mean_abs_rel_error: mean |model mean ratio - subject ratio| / "
                "subject ratio over the CMU subjects (the population-mean predictor). LLA: the BVH radius plus "
                "the dropped ASF wrist bone (WRIST_OVER_RADIUS of it). No torso ratio: the BVH lacks the thorax.",
        "ratios": ratios,
        "annotations2d": {k: {"neck_above_shoulders": v["neck_above_shoulders"]} for k, v in annot.items()},
        "summary": summary,
    }


def _table(doc: dict) -> str:
    cols = [k for k in next(iter(doc["ratios"].values())) if ":" in k and not k.startswith("annotations2d")]
    lines = ["| ratio | CMU (n = %d) | " % doc["n_cmu_subjects"] + " | ".join(cols) + " |",
             "|---|---|" + "---|" * len(cols)]
    for name, row in doc["ratios"].items():
        flag = "" if row["comparable"] else " (BVH caveat)"
        cells = [f"{row[c]['mean']:.3f} ({row[c]['sd']:.3f}), err {100 * row[c]['cmu_mean_abs_rel_error']:.1f} %"
                 for c in cols]
        lines.append(f"| {name}{flag} | {row['cmu']['mean']:.3f} ({row['cmu']['sd']:.3f}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("shared", nargs="?", default=str(DEFAULT_SHARED), help="the ../shared/data folder")
    ap.add_argument("-o", "--out", default=str(DEFAULT_OUT))
    ap.add_argument("--check", action="store_true", help="compare with the committed JSON, do not write")
    a = ap.parse_args(argv)
    doc = check(a.shared)
    print(_table(doc))
    for name, v in doc["annotations2d"].items():
        n = v["neck_above_shoulders"]
        print(f"{name}: 'neck' clicked {n['median_per_shoulder_width']:.3f} [{n['q1']:.3f}, {n['q3']:.3f}] shoulder "
              f"widths above the shoulder line (upright, frontal; n = {n['n']})")
    for r in ANNOTATION_RATIOS:
        print(f"{r}: annotators' projected median " + ", ".join(
            f"{k.split(':')[1]} {v['median']:.3f} [{v['q1']:.3f}, {v['q3']:.3f}] (n = {v['n']})"
            for k, v in doc["ratios"][r].items() if k.startswith("annotations2d")))
    for k, v in doc["summary"].items():
        print(f"{k}: CMU issue ratios error {100 * v['issue_ratios_error']:.1f} %, "
              f"LLL/LUL + LUL/LUA error {100 * v['comparable_leg_arm_ratios_error']:.1f} %; vs LSP median "
              + ", ".join(f"{r} {100 * d:+.1f} %" for r, d in v["lsp_median_rel_diff"].items())
              + "; vs LSPET " + ", ".join(f"{r} {100 * d:+.1f} %" for r, d in v["lspet_median_rel_diff"].items()))
    text = json.dumps(doc, indent=1) + "\n"
    if a.check:
        same = json.loads(Path(a.out).read_text(encoding="utf-8")) == json.loads(text)
        print("up to date" if same else "DIFFERS: re-run without --check")
        return 0 if same else 1
    Path(a.out).write_text(text, encoding="utf-8")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
