"""The model's joint-centre proportions against real people: CMU skeletons and LSP annotators' clicks.

Re-runs tools/check_proportions.py when ../shared holds the CMU BVH files, the LSP annotations and ANSUR II,
compares it with the committed evaluation/data/real_proportions.json, and checks the claims
docs/anthropometry.md makes of it.
"""

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
COMMITTED = REPO / "evaluation" / "data" / "real_proportions.json"


def _check_module():
    spec = importlib.util.spec_from_file_location("check_proportions", REPO / "tools" / "check_proportions.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def fresh(shared_dir):
    if not (shared_dir / "mocap" / "cmu_bvh_3dsmax").is_dir():
        pytest.skip("../shared/data/mocap/cmu_bvh_3dsmax (the CMU BVH skeletons) is not present")
    if not (shared_dir / "annotations2d" / "lspet" / "joints.mat").is_file():
        pytest.skip("../shared/data/annotations2d (the LSP / LSP-extended annotations) is not present")
    if not (shared_dir / "anthropometry" / "ansur2").is_dir():
        pytest.skip("../shared/data/anthropometry/ansur2 (ANSUR II) is not present")
    return _check_module().check(shared_dir)


@pytest.mark.shared
def test_matches_committed(fresh):
    committed = json.loads(COMMITTED.read_text(encoding="utf-8"))
    assert json.loads(json.dumps(fresh)) == committed, "re-run tools/check_proportions.py"
    assert fresh["n_cmu_subjects"] == 27


@pytest.mark.shared
def test_joint_centres_move_the_arm_toward_real_people(fresh):
    r = fresh["ratios"]
    for pop in ("ansur2-male", "ansur2"):
        jc, old = f"joint_centre:{pop}", f"landmark:{pop}"
        # upper arm against the leg: the bony model is ~3 CMU SDs off, the joint-centre model within one
        ua = r["LUA/(LUL+LLL)"]
        assert abs(ua[jc]["cmu_mean_z"]) < 1.0 < abs(ua[old]["cmu_mean_z"])
        assert ua[jc]["cmu_mean_abs_rel_error"] < 0.5 * ua[old]["cmu_mean_abs_rel_error"]
        assert r["LUL/LUA"][jc]["cmu_mean_abs_rel_error"] < r["LUL/LUA"][old]["cmu_mean_abs_rel_error"]
        # the leg ratio is untouched by the definitions (same landmarks)
        assert r["LLL/LUL"][jc] == r["LLL/LUL"][old]
    # the forearm, with the BVH's dropped wrist bone restored, is a joint-centre forearm: the joint-centre
    # model is within half a model SD of the CMU mean, the bony one (radiale-stylion) several SDs off
    fa = r["LLA/LUA"]
    assert fa["comparable"] is True
    for pop in ("ansur2-male", "ansur2"):
        assert abs(fa[f"joint_centre:{pop}"]["cmu_mean_z"]) < 0.5 < 2.0 < abs(fa[f"landmark:{pop}"]["cmu_mean_z"])


@pytest.mark.shared
def test_joint_centres_follow_the_annotators_clicks(fresh):
    """Against the median clicked (projected) ratios of LSP and LSP-extended the arm ratios move closer."""
    summ = fresh["summary"]
    for pop in ("ansur2-male", "ansur2"):
        for ds in ("lsp", "lspet"):
            jc = summ[f"joint_centre:{pop}"][f"{ds}_median_rel_diff"]
            old = summ[f"landmark:{pop}"][f"{ds}_median_rel_diff"]
            for r in ("LLA/LUA", "LUL/LUA"):
                assert abs(jc[r]) < 0.07 < abs(old[r]), (pop, ds, r)


@pytest.mark.shared
def test_annotators_click_the_shoulders_below_the_neck(fresh):
    """The shoulder joint centres sit ~5 cm below the sternal notch (0.12 shoulder widths); the annotators agree."""
    for ds in ("lsp", "lspet"):
        n = fresh["annotations2d"][ds]["neck_above_shoulders"]
        assert n["n"] > 500 and n["median_per_shoulder_width"] > 0.08, ds
