"""Population statistics (data/anthropometry.json), loading, initial lengths (§4.2)."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from anthropose_addon.estimator import anthropometry as A
from anthropose_addon.estimator import lengths as LN
from anthropose_addon.estimator import skeleton as S
from anthropose_addon.estimator.errors import ObservationError, PopulationError

REPO = Path(__file__).resolve().parents[1]
JSON = REPO / "anthropose_addon" / "estimator" / "data" / "anthropometry.json"


def _derive_module():
    spec = importlib.util.spec_from_file_location("derive_anthropometry", REPO / "tools" / "derive_anthropometry.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def family():
    return A.cadre_family(A.load_population("ansur2"))


# --- the committed statistics --------------------------------------------------

@pytest.mark.shared
def test_json_matches_rederivation(shared_dir):
    data = shared_dir / "anthropometry"
    if not (data / "ansur2").is_dir():
        pytest.skip("ANSUR data not present under ../shared")
    fresh = _derive_module().derive(data)
    committed = json.loads(JSON.read_text(encoding="utf-8"))
    assert json.loads(json.dumps(fresh)) == committed, "re-run tools/derive_anthropometry.py"


@pytest.mark.shared
def test_derived_lengths_positive_and_chain(shared_dir):
    D = _derive_module()
    data = shared_dir / "anthropometry"
    if not (data / "ansur2").is_dir():
        pytest.skip("ANSUR data not present under ../shared")
    c = D.read_ansur2(data / "ansur2" / "ANSUR_II_FEMALE_Public.csv")
    X = D.segment_lengths(c, 0.6)
    keep = D.screen(X)
    assert np.all(X[keep] > 0)
    assert keep.sum() >= 0.99 * len(keep)
    # the vertical chain is stature up to the foot approximation (LF sin(pitch) vs malleolus height)
    d = S.model_stature(X[keep]) - c["stature"][keep]
    i = S.segment_index
    expect = X[keep, i("LF")] * math.sin(math.radians(S.FOOT_PITCH_DEG)) - c["lateralmalleolusheight"][keep]
    np.testing.assert_allclose(d, expect, atol=1e-9)
    # hand-checked formulas for one subject
    j = int(np.flatnonzero(keep)[0])
    assert X[j, i("HD")] == c["tragiontopofhead"][j]
    assert X[j, i("LC")] == c["biacromialbreadth"][j] / 2
    assert X[j, i("LHD")] == c["palmlength"][j]
    assert X[j, i("LF")] == pytest.approx(math.hypot(0.75 * c["footlength"][j], c["lateralmalleolusheight"][j]))
    assert X[j, i("LY")] == pytest.approx(math.sqrt(
        (c["interpupillarybreadth"][j] / 20) ** 2
        + (c["tragiontopofhead"][j] - c["sittingheight"][j] + c["eyeheightsitting"][j]) ** 2
        + S.EYE_OFFSET_MM[2] ** 2))
    for left, right in S.SYMMETRIC_PAIRS:
        assert np.array_equal(X[:, i(left)], X[:, i(right)])


@pytest.mark.shared
def test_joint_centre_transform_is_per_subject_before_the_covariance(shared_dir):
    """Each subject's bony lengths are moved to joint centres, then mean and covariance are taken."""
    D = _derive_module()
    data = shared_dir / "anthropometry"
    if not (data / "ansur2").is_dir():
        pytest.skip("ANSUR data not present under ../shared")
    c = D.read_ansur2(data / "ansur2" / "ANSUR_II_MALE_Public.csv")
    k = D.hip_factor(data)["male"]["k"]
    off = D.joint_centre_offsets(c, "male")
    X = D.segment_lengths(c, k, off)
    B = D.segment_lengths(c, k)
    i = S.segment_index
    j = 17
    size = c["stature"][j] / c["stature"].mean()
    assert X[j, i("LUA")] == pytest.approx(c["acromionradialelength"][j] - off["LUA"] * size)
    assert X[j, i("LLA")] == pytest.approx(c["radialestylionlength"][j] - off["LLA"] * size)
    assert X[j, i("LHD")] == pytest.approx(c["palmlength"][j] - off["LHD"] * size)
    untouched = [s for s in S.SEGMENT_NAMES if s[1:] not in ("UA", "LA", "HD") or s == "HD"]
    np.testing.assert_array_equal(X[:, [i(s) for s in untouched]], B[:, [i(s) for s in untouched]])
    # the offsets reproduce de Leva's joint-centre proportions at the mean stature
    h = c["stature"].mean()
    for seg in ("LUA", "LLA", "LHD"):
        assert X[:, i(seg)].mean() == pytest.approx(D.DE_LEVA["male"][seg] / D.DE_LEVA["male"]["stature"] * h)
    # the committed covariance is that of the transformed subjects, not of the bony ones
    keep = D.screen(X)
    pop = A.load_population("ansur2-male")
    cov_x = np.cov(X[keep], rowvar=False)
    cov_b = np.cov(B[keep], rowvar=False)
    np.testing.assert_allclose(pop.cov, cov_x, atol=1e-3)
    a = i("LUA")
    assert abs(cov_x[a, a] - cov_b[a, a]) > 10.0    # mm^2: the stature-scaled offset changes the spread


def test_joint_centre_lengths_against_the_landmark_model():
    """Upper arm ~5 cm shorter (GH centre below the acromion), forearm a few mm longer, the rest unchanged."""
    i = S.segment_index
    doc = json.loads(JSON.read_text(encoding="utf-8"))
    for name in ("ansur2-male", "ansur2-female"):
        p = A.load_population(name)
        old = p.landmark_mean
        assert 45 < old[i("LUA")] - p.mean[i("LUA")] < 60, name
        assert -10 < old[i("LLA")] - p.mean[i("LLA")] < 0, name
        assert 20 < old[i("LHD")] - p.mean[i("LHD")] < 40, name
        same = [s for s in S.SEGMENT_NAMES if s[1:] not in ("UA", "LA", "HD") or s == "HD"]
        np.testing.assert_allclose(p.mean[[i(s) for s in same]], old[[i(s) for s in same]])
        # de Leva's SJC-EJC and EJC-WJC over stature, at this population's mean stature
        dl = doc["constants"]["de_leva_1996"][name.split("-")[1]]
        for seg in ("LUA", "LLA"):
            assert p.mean[i(seg)] / p.stature_mean == pytest.approx(dl[seg] / dl["stature"], rel=0.01), (name, seg)
    # the independent check: Dempster's 2 in (50.8 mm) GH drop is within 5 mm of the calibrated upper-arm offset
    for sex, off in doc["constants"]["joint_centre_offsets_mm"].items():
        assert abs(off["LUA"] - doc["constants"]["dempster_gh_below_acromion_mm"]) < 5, sex


def test_definition_sd():
    i = S.segment_index
    for name in A.POPULATIONS:
        p = A.load_population(name)
        d = A.definition_sd(p)
        assert d.shape == (22,) and np.all(np.isfinite(d))
        assert np.all(d[[i(s) for s in S.SEGMENT_NAMES]] > 0)
        for left, right in S.SYMMETRIC_PAIRS:
            assert d[i(left)] == d[i(right)]
        # a definition uncertainty, smaller than the population spread of every limb
        for seg in ("LUA", "LLA", "LUL", "LLL"):
            assert d[i(seg)] < p.sd[i(seg)], (name, seg)
    # the hip-joint centre end carries the published residual (Harrington 2007: 12.3 mm 3D -> 7 mm per axis)
    assert A.definition_sd(A.load_population())[i("LHP")] == pytest.approx(7.0)
    hand_built = A.Population("ansur2", 1, S.SEGMENT_NAMES, np.ones(22), np.eye(22))
    with pytest.raises(PopulationError, match="no definition SD"):
        A.definition_sd(hand_built)


def test_json_summary_is_consistent():
    doc = json.loads(JSON.read_text(encoding="utf-8"))
    assert doc["segments"] == list(S.SEGMENT_NAMES)
    assert set(doc["populations"]) == set(A.POPULATIONS)
    for name, p in doc["populations"].items():
        mean, cov = np.array(p["mean"]), np.array(p["cov"])
        assert mean.shape == (22,) and cov.shape == (22, 22)
        assert np.all(np.array(p["min"]) > 0), name
        np.testing.assert_allclose(cov, cov.T)
        np.testing.assert_allclose(np.sqrt(np.diag(cov)), p["sd"], atol=1e-3)
        assert np.linalg.eigvalsh(cov).min() > -1e-6
        # chain of segments adds up to stature (mean discrepancy from the foot approximation only)
        assert abs(p["chain_minus_stature_mean"]) < 10
        assert abs(S.model_stature(mean) - p["stature_mean"]) < 10
        assert p["n_dropped"] < 0.01 * p["n_raw"]
    m, f, both = (doc["populations"][k] for k in ("ansur2-male", "ansur2-female", "ansur2"))
    assert both["n"] == m["n"] + f["n"]
    pooled = (m["n"] * np.array(m["mean"]) + f["n"] * np.array(f["mean"])) / both["n"]
    np.testing.assert_allclose(both["mean"], pooled, atol=1e-3)
    assert m["stature_mean"] > f["stature_mean"]


def test_load_population_and_sigma():
    for name in A.POPULATIONS:
        p = A.load_population(name)
        assert p.name == name and p.segments == S.SEGMENT_NAMES and p.n > 1000
        assert p.mean.shape == (22,) and p.cov.shape == (22, 22)
        sig = A.length_sigma(p)
        np.testing.assert_allclose(sig ** 2, np.diag(p.cov))
        np.testing.assert_allclose(sig, p.sd)
        assert np.all(sig > 0)
    assert A.load_population().name == A.DEFAULT_POPULATION == "ansur2"
    # the left/right duplication: covariance rank = 13 length types
    assert np.linalg.matrix_rank(A.load_population().cov, tol=1e-6) == len(S.LENGTH_TYPES)


@pytest.mark.parametrize("bad", ["ansur3", "ANSUR2", "", None, 3])
def test_unknown_population(bad):
    with pytest.raises(PopulationError) as e:
        A.load_population(bad)
    for name in A.POPULATIONS:
        assert repr(name) in str(e.value)


def test_loads_through_importlib_resources():
    from importlib import resources
    text = (resources.files("anthropose_addon.estimator") / "data" / "anthropometry.json").read_text()
    assert json.loads(text)["format"] == "anthropose-anthropometry/1"


# --- initial lengths (§4.2) ------------------------------------------------------

def _projected(lengths, segs, scale=0.37):
    i = S.segment_index
    out = {}
    for s in segs:
        out[s] = scale * (lengths[i("UT")] + lengths[i("LT")]) if s == "UT+LT" else scale * lengths[i(s)]
    return out


SUBSETS = [
    ("UT+LT", "LC", "LUA", "LLA", "LHP", "LUL", "LLL", "LF"),
    ("LUA", "LLA", "LUL", "LLL"),
    ("RUA", "RLA", "RUL"),                 # right side stands for the left type
    ("UT", "LT", "LC", "LF"),              # UT + LT from both parts
    ("LHP", "LUL", "LLL", "LF", "HD"),     # HD is ignored with a warning
]


@pytest.mark.parametrize("q", [0, 1, 6, 14, 15, 40, 77, 142])
@pytest.mark.parametrize("segs", SUBSETS)
def test_q_star_recovers_exact_model(family, q, segs):
    res = LN.initial_lengths(_projected(family.lengths[q], segs), family)
    assert res.model_index == q
    np.testing.assert_allclose(res.lengths, family.lengths[q])
    assert res.distance < 1e-12
    np.testing.assert_allclose(res.observed, res.model_ratios, rtol=1e-12)
    assert not res.fallback
    assert res.model_kind == family.kinds[q]


def test_q_star_minimises_the_paper_form(family):
    rng = np.random.default_rng(7)
    segs = ("UT+LT", "LUA", "LLA", "LUL", "LLL")
    h = {k: v * rng.uniform(0.95, 1.05) for k, v in _projected(family.lengths[30], segs).items()}
    res = LN.initial_lengths(h, family, ridge=0.0)
    T = A.ratio_table(family)
    ks = [T.names.index(n) for n in res.ratio_names]
    assert len(ks) == 10
    R = T.values[:, ks]
    O = np.cov(R, rowvar=False, ddof=0)
    Vinv = np.linalg.inv(O)
    d = np.array([(R[q] - res.observed) @ Vinv @ (R[q] - res.observed) for q in range(family.n_models)])
    assert res.model_index == int(np.argmin(d))
    assert res.distance == pytest.approx(d.min(), rel=1e-6)
    # s_k oriented like r_k: smaller-mean segment over larger-mean one
    assert res.ratio_names[0] == "LUA/(UT+LT)"
    assert res.observed[0] == pytest.approx(h["LUA"] / h["UT+LT"])


def test_left_right_mean_and_torso_rules(family):
    L = family.lengths[20]
    h = _projected(L, ("LUA", "RLA", "LUL"))
    h["RUA"] = h["LUA"] * 1.1
    res = LN.initial_lengths(h, family)
    assert res.used == ("LUA", "LLA", "LUL")
    k = res.ratio_names.index("LLA/LUA")
    assert res.observed[k] == pytest.approx(h["RLA"] / (1.05 * h["LUA"]))
    only_ut = LN.initial_lengths({"UT": 100.0, "LUA": 90.0, "LLA": 70.0}, family)
    assert "UT+LT" not in only_ut.used
    assert any("LT is not" in w for w in only_ut.warnings)
    both = LN.initial_lengths({"UT+LT": 150.0, "UT": 100.0, "LUA": 90.0}, family)
    assert both.used == ("UT+LT", "LUA")
    assert any("UT+LT length is used" in w for w in both.warnings)


@pytest.mark.parametrize("h", [{}, {"LUA": 100.0}, {"LUA": 100.0, "RUA": 101.0}, {"HD": 30.0, "NK": 40.0},
                               {"UT": 100.0, "LUA": 90.0}])
def test_fallback_to_mean(family, h):
    res = LN.initial_lengths(h, family)
    assert res.fallback
    assert LN.FALLBACK_WARNING in res.warnings
    assert LN.FALLBACK_WARNING == "fewer than two parallel segments: initial lengths are the population mean"
    np.testing.assert_allclose(res.lengths, family.population.mean)
    assert res.model_kind == "mean" and math.isnan(res.distance)


@pytest.mark.parametrize("h, words", [
    ({"LXX": 10.0, "LUA": 5.0}, ["unknown segment", "'LXX'", "LUA"]),
    ({"lua": 10.0, "LLA": 5.0}, ["unknown segment", "'lua'"]),
    ({"LUA": float("nan"), "LLA": 5.0}, ["LUA", "finite"]),
    ({"LUA": float("inf"), "LLA": 5.0}, ["LUA", "finite"]),
    ({"LUA": 0.0, "LLA": 5.0}, ["LUA", "positive", "unmark"]),
    ({"LUA": -3.0, "LLA": 5.0}, ["LUA", "positive"]),
    ({"LUA": "abc", "LLA": 5.0}, ["LUA", "not a number"]),
    ({"LUA": None, "LLA": 5.0}, ["LUA", "not a number"]),
])
def test_bad_observations(family, h, words):
    with pytest.raises(ObservationError) as e:
        LN.initial_lengths(h, family)
    for w in words:
        assert w in str(e.value)


def test_bad_arguments(family):
    with pytest.raises(ObservationError, match="mapping"):
        LN.initial_lengths([("LUA", 10.0)], family)
    with pytest.raises(ObservationError, match="CadreFamily"):
        LN.initial_lengths({"LUA": 10.0, "LLA": 8.0}, A.load_population())
    with pytest.raises(PopulationError, match="Population"):
        A.cadre_family({"mean": 1})
    with pytest.raises(PopulationError, match="coverage"):
        A.cadre_family(A.load_population(), coverage=1.5)
    with pytest.raises(PopulationError, match="unknown ratio"):
        A.ratio_stats(family, ["LUA/LXX"])


def test_site_definitions_written_once():
    """Every site has its click definition in skeleton.SITE_DEFINITIONS; docs/skeleton.md shows that table."""
    assert set(S.SITE_DEFINITIONS) == set(S.SITES) == set(S.SITE_DESCRIPTIONS)
    for s in S.SITES:
        assert S.SITE_DEFINITIONS[s] == S.SITE_DEFINITIONS[S.mirror_name(s)]
    for s in ("ls", "le", "lw", "lh", "lk", "la"):
        assert "joint centre" in S.SITE_DEFINITIONS[s] and "joint centre" in S.SITE_DESCRIPTIONS[s]
    spec = importlib.util.spec_from_file_location("draw_skeleton", REPO / "tools" / "draw_skeleton.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    doc = (REPO / "docs" / "skeleton.md").read_text(encoding="utf-8")
    assert f"{mod.SITE_START}\n{mod.site_table()}\n{mod.SITE_END}" in doc, "re-run tools/draw_skeleton.py"
