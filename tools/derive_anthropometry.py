#!/usr/bin/env python3
"""Derive the stick-model segment statistics from the raw ANSUR surveys.

Reads the public ANSUR II per-subject CSVs (men, women) and the ANSUR 1988
files (only to calibrate the hip segment), computes for every subject the
22 joint-to-joint segment lengths of the stick model (Barron & Kakadiaris
2001, Table 1; ids and order from ``anthropose_addon.estimator.skeleton``),
and writes the small summary ``anthropose_addon/estimator/data/anthropometry.json``:
per population (``ansur2-male``, ``ansur2-female``, ``ansur2`` pooled) the
number of subjects, the mean (22) and covariance (22 x 22) in mm, the mean
stature, and the formulas used.  The raw survey files are never copied.

Usage::

    .venv/bin/python tools/derive_anthropometry.py [DATA_DIR] [-o OUT.json] [--check]

``DATA_DIR`` defaults to ``../shared/data/anthropometry`` (relative to the
repository root).  ``--check`` compares a fresh derivation with the committed
JSON instead of writing it.  See docs/anthropometry.md for every formula.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from anthropose_addon.estimator import skeleton  # noqa: E402

DEFAULT_DATA = REPO.parent / "shared" / "data" / "anthropometry"
DEFAULT_OUT = REPO / "anthropose_addon" / "estimator" / "data" / "anthropometry.json"

FORMAT = "anthropose-anthropometry/1"

#: Horizontal distance from the ankle centre (lateral malleolus) to the toe
#: tip, as a fraction of heel-to-toe ``footlength``: the malleolus sits about a
#: quarter of the foot length in front of the heel.  With ANSUR II malleolus
#: heights this gives a mean foot pitch of 19.7 deg (men) / 18.7 deg (women),
#: consistent with ``skeleton.FOOT_PITCH_DEG`` = 20.
FOOT_FORWARD_FRACTION = 0.75

#: Bell, Pedersen & Brand (1990, J Biomech 23:617-621; 1989, Hum Mov Sci
#: 8:3-16): the hip-joint centre lies 14 % of the inter-ASIS width medial of
#: each ASIS, i.e. 0.36 x inter-ASIS width lateral of mid-pelvis.  (The
#: width-only form of Harrington et al. 2007, J Biomech 40:595-602, as used by
#: Sangeux et al. 2015, 0.33 PW + 7.3 mm, agrees within 1 mm at PW = 230 mm.)
HJC_LATERAL_FRACTION = 0.36

#: Outlier screen: a subject is dropped when any segment length is <= 0 or
#: further than this many robust SDs (1.4826 MAD) from the sex's median.
ROBUST_Z_MAX = 6.0

FORMULAS = {
    "HD": "tragiontopofhead (tragion = atlanto-occipital level -> vertex)",
    "NK": "stature - tragiontopofhead - suprasternaleheight (sternal notch -> tragion level; PROVENANCE option B)",
    "UT": "suprasternaleheight - waistheightomphalion (sternal notch -> omphalion-level waist joint)",
    "LT": "waistheightomphalion - trochanterionheight (waist -> hip-joint level = pelvis centre)",
    "LY": "sqrt(x^2 + y^2 + z^2): x = interpupillarybreadth/20 (0.1 mm units, halved); "
          "y = tragiontopofhead - (sittingheight - eyeheightsitting) (pupil above tragion); "
          "z = skeleton.EYE_OFFSET_MM[2] (forward, not measured)",
    "LC": "biacromialbreadth / 2 (sternal notch -> acromion; the shoulder site is the acromion, "
          "the glenohumeral offset is not modelled)",
    "LUA": "acromionradialelength (acromion -> radiale)",
    "LLA": "radialestylionlength (radiale -> stylion)",
    "LHD": "palmlength (wrist crease -> base of the middle finger)",
    "LHP": "k_sex * bicristalbreadth / 2 with k_sex = 2 * 0.36 * E88[BISPINOUS_BRTH] / E88[HIP_BRTH] "
           "* EII[hipbreadth] / EII[bicristalbreadth] (Bell et al. 1990 hip-joint centre, bridged "
           "from ANSUR 1988 to ANSUR II through hip breadth)",
    "LUL": "trochanterionheight - lateralfemoralepicondyleheight (hip-joint level -> knee)",
    "LLL": "lateralfemoralepicondyleheight - lateralmalleolusheight (knee -> ankle)",
    "LF": "sqrt((0.75 * footlength)^2 + lateralmalleolusheight^2) (ankle centre -> toe tip)",
}
for _l, _r in skeleton.SYMMETRIC_PAIRS:
    FORMULAS[_r] = f"= {_l} (ANSUR measures one side)"


# --- reading ---------------------------------------------------------------

def read_ansur2(path: Path) -> dict[str, np.ndarray]:
    """Columns of one ANSUR II CSV as float arrays (Latin-1, see PROVENANCE)."""
    with open(path, newline="", encoding="latin-1") as f:
        rd = csv.reader(f)
        header = [h.lower() for h in next(rd)]
        rows = [r for r in rd if r]
    out = {}
    for j, h in enumerate(header):
        col = [r[j] for r in rows]
        try:
            out[h] = np.array([float(v) for v in col])
        except ValueError:
            out[h] = np.array(col, dtype=object)
    return out


def read_ansur1988(path: Path, columns) -> dict[str, np.ndarray]:
    """Selected columns of one ANSUR 1988 file; ``-999`` becomes NaN."""
    with open(path, newline="", encoding="ascii") as f:
        rd = csv.reader(f, delimiter="\t")
        header = next(rd)
        rows = [r + [""] * (len(header) - len(r)) for r in rd if r]
    out = {}
    for c in columns:
        j = header.index(c)
        v = np.array([float(r[j]) for r in rows])
        v[v == -999] = np.nan
        out[c] = v
    return out


# --- derivation ------------------------------------------------------------

def hip_factor(data_dir: Path) -> dict:
    """Calibrate the hip factor k per sex (see ``FORMULAS['LHP']``)."""
    res = {}
    for sex, f88, f2 in (("male", "ansur_men.txt", "ANSUR_II_MALE_Public.csv"),
                         ("female", "ansur_women.txt", "ANSUR_II_FEMALE_Public.csv")):
        a = read_ansur1988(data_dir / "ansur1988" / f88, ["BISPINOUS_BRTH", "HIP_BRTH"])
        b = read_ansur2(data_dir / "ansur2" / f2)
        bisp, hb88 = a["BISPINOUS_BRTH"], a["HIP_BRTH"]
        ok = np.isfinite(bisp) & np.isfinite(hb88)
        hjc_spacing = 2 * HJC_LATERAL_FRACTION * bisp[ok]          # full hip-joint spacing, mm
        bisp_per_hip = bisp[ok].mean() / hb88[ok].mean()
        hip_per_bicristal = b["hipbreadth"].mean() / b["bicristalbreadth"].mean()
        k = 2 * HJC_LATERAL_FRACTION * bisp_per_hip * hip_per_bicristal
        res[sex] = {
            "k": k,
            "ansur1988_n": int(ok.sum()),
            "ansur1988_bispinous_mean": float(bisp[ok].mean()),
            "ansur1988_hipbreadth_mean": float(hb88[ok].mean()),
            "ansur1988_hjc_spacing_mean": float(hjc_spacing.mean()),
            "ansur1988_hjc_half_spacing_sd": float(hjc_spacing.std(ddof=1) / 2),
            "ansur1988_corr_bispinous_hipbreadth": float(np.corrcoef(bisp[ok], hb88[ok])[0, 1]),
            "ansur2_hipbreadth_mean": float(b["hipbreadth"].mean()),
            "ansur2_bicristal_mean": float(b["bicristalbreadth"].mean()),
            "ansur2_corr_bicristal_hipbreadth": float(np.corrcoef(b["bicristalbreadth"], b["hipbreadth"])[0, 1]),
        }
    return res


def segment_lengths(c: dict[str, np.ndarray], k_hip: float) -> np.ndarray:
    """Per-subject segment lengths (n, 22) in mm, :data:`skeleton.SEGMENTS` order."""
    L = {}
    L["HD"] = c["tragiontopofhead"]
    L["NK"] = c["stature"] - c["tragiontopofhead"] - c["suprasternaleheight"]
    L["UT"] = c["suprasternaleheight"] - c["waistheightomphalion"]
    L["LT"] = c["waistheightomphalion"] - c["trochanterionheight"]
    ex = c["interpupillarybreadth"] / 20.0
    ey = c["tragiontopofhead"] - (c["sittingheight"] - c["eyeheightsitting"])
    ez = skeleton.EYE_OFFSET_MM[2]
    L["LY"] = np.sqrt(ex ** 2 + ey ** 2 + ez ** 2)
    L["LC"] = c["biacromialbreadth"] / 2.0
    L["LUA"] = c["acromionradialelength"]
    L["LLA"] = c["radialestylionlength"]
    L["LHD"] = c["palmlength"]
    L["LHP"] = k_hip * c["bicristalbreadth"] / 2.0
    L["LUL"] = c["trochanterionheight"] - c["lateralfemoralepicondyleheight"]
    L["LLL"] = c["lateralfemoralepicondyleheight"] - c["lateralmalleolusheight"]
    L["LF"] = np.hypot(FOOT_FORWARD_FRACTION * c["footlength"], c["lateralmalleolusheight"])
    for left, right in skeleton.SYMMETRIC_PAIRS:
        L[right] = L[left]
    return np.column_stack([L[s] for s in skeleton.SEGMENT_NAMES])


def screen(X: np.ndarray) -> np.ndarray:
    """Boolean mask of plausible subjects: all lengths > 0 and within the robust band."""
    med = np.median(X, axis=0)
    mad = 1.4826 * np.median(np.abs(X - med), axis=0)
    z = np.abs(X - med) / mad
    return np.all(X > 0, axis=1) & np.all(z <= ROBUST_Z_MAX, axis=1)


def _summary(X: np.ndarray, stature: np.ndarray, n_raw: int) -> dict:
    d = skeleton.model_stature(X) - stature
    return {
        "n": int(X.shape[0]),
        "n_raw": int(n_raw),
        "n_dropped": int(n_raw - X.shape[0]),
        "mean": [round(float(v), 4) for v in X.mean(axis=0)],
        "sd": [round(float(v), 4) for v in X.std(axis=0, ddof=1)],
        "cov": [[round(float(v), 4) for v in row] for row in np.cov(X, rowvar=False, ddof=1)],
        "min": [round(float(v), 2) for v in X.min(axis=0)],
        "max": [round(float(v), 2) for v in X.max(axis=0)],
        "stature_mean": round(float(stature.mean()), 3),
        "stature_sd": round(float(stature.std(ddof=1)), 3),
        "chain_minus_stature_mean": round(float(d.mean()), 3),
        "chain_minus_stature_sd": round(float(d.std(ddof=1)), 3),
        "chain_minus_stature_max_abs": round(float(np.abs(d).max()), 3),
    }


def derive(data_dir: Path | str = DEFAULT_DATA) -> dict:
    """Compute the whole JSON document from the raw files in ``data_dir``."""
    data_dir = Path(data_dir)
    hip = hip_factor(data_dir)
    per_sex = {}
    for sex, fname in (("male", "ANSUR_II_MALE_Public.csv"), ("female", "ANSUR_II_FEMALE_Public.csv")):
        c = read_ansur2(data_dir / "ansur2" / fname)
        X = segment_lengths(c, hip[sex]["k"])
        keep = screen(X)
        per_sex[sex] = (X[keep], c["stature"][keep], X.shape[0])
    pops = {
        "ansur2-male": _summary(*per_sex["male"]),
        "ansur2-female": _summary(*per_sex["female"]),
        "ansur2": _summary(np.vstack([per_sex["male"][0], per_sex["female"][0]]),
                           np.concatenate([per_sex["male"][1], per_sex["female"][1]]),
                           per_sex["male"][2] + per_sex["female"][2]),
    }
    return {
        "format": FORMAT,
        "units": "mm",
        "source": "ANSUR II public release (Gordon et al. 2014, NATICK/TR-15/007), men 4082 and women "
                  "1986 subjects; ANSUR 1988 (Gordon et al. 1989, NATICK/TR-89/044) for the hip factor "
                  "only. See ../shared/data/anthropometry/PROVENANCE.md and docs/anthropometry.md.",
        "generator": "tools/derive_anthropometry.py",
        "segments": list(skeleton.SEGMENT_NAMES),
        "formulas": FORMULAS,
        "constants": {
            "foot_forward_fraction": FOOT_FORWARD_FRACTION,
            "eye_forward_mm": skeleton.EYE_OFFSET_MM[2],
            "hjc_lateral_fraction_of_inter_asis": HJC_LATERAL_FRACTION,
            "robust_z_max": ROBUST_Z_MAX,
            "hip_factor": {s: {k: (round(v, 6) if isinstance(v, float) else v) for k, v in d.items()}
                           for s, d in hip.items()},
        },
        "screening": f"a subject is dropped when any segment length is <= 0 or more than {ROBUST_Z_MAX} "
                     "robust SDs (1.4826 MAD) from the median of its sex; statistics use ddof=1",
        "populations": pops,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data_dir", nargs="?", default=str(DEFAULT_DATA))
    ap.add_argument("-o", "--out", default=str(DEFAULT_OUT))
    ap.add_argument("--check", action="store_true", help="compare with the existing JSON, do not write")
    a = ap.parse_args(argv)
    doc = derive(a.data_dir)
    text = json.dumps(doc, indent=1) + "\n"
    if a.check:
        old = Path(a.out).read_text(encoding="utf-8")
        same = json.loads(old) == json.loads(text)
        print("up to date" if same else "DIFFERS: re-run without --check")
        return 0 if same else 1
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(text, encoding="utf-8")
    for name, p in doc["populations"].items():
        print(f"{name}: n={p['n']} (dropped {p['n_dropped']}), stature {p['stature_mean']:.1f} mm, "
              f"chain - stature {p['chain_minus_stature_mean']:+.2f} (sd {p['chain_minus_stature_sd']:.2f}) mm")
    for s, d in doc["constants"]["hip_factor"].items():
        print(f"hip factor k[{s}] = {d['k']:.4f}")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
