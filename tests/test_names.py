"""Segment names: one definition in the skeleton, Blender's .L/.R bone names derived from it, the doc current."""

import re
from pathlib import Path

from anthropose_addon.blender import rig
from anthropose_addon.estimator import skeleton as sk

DOC = Path(__file__).resolve().parents[1] / "docs" / "skeleton.md"


def test_sides_agree_with_the_table1_names():
    for s in sk.SEGMENTS:
        side = sk.segment_side(s.id)
        assert (side or "").capitalize() == (s.name.split()[0] if s.name.split()[0] in ("Left", "Right") else "")
        assert sk.segment_label(s.id).startswith({"left": "L ", "right": "R ", None: ""}[side])


def test_bone_names_follow_blenders_side_convention():
    names = rig.BONE_NAMES
    assert len(set(names.values())) == len(sk.SEGMENTS)
    assert names["LUA"] == "upper_arm.L" and names["RLA"] == "forearm.R" and names["LC"] == "shoulder.L"
    assert names["LUL"] == "thigh.L" and names["LLL"] == "shin.L" and names["LF"] == "foot.L"
    for s in sk.SEGMENT_NAMES:
        twin = names[sk.mirror_name(s)]
        suffix = {"left": ".L", "right": ".R", None: ""}[sk.segment_side(s)]
        assert names[s].endswith(suffix) and ("." in names[s]) == bool(suffix)
        if suffix:
            assert twin == names[s][:-1] + {"L": "R", "R": "L"}[names[s][-1]]
        assert rig.SEGMENT_OF_BONE[names[s]] == s


def test_docs_name_table_is_current():
    text = DOC.read_text()
    table = text.split("<!-- names-table:start -->", 1)[1].split("<!-- names-table:end -->", 1)[0]
    rows = [r.split("|") for r in table.strip().splitlines()[2:]]
    got = {r[1].strip().strip("`"): (r[2].strip().strip("`"), r[3].strip()) for r in rows}
    assert got == {s: (rig.BONE_NAMES[s], sk.segment_label(s)) for s in sk.SEGMENT_NAMES}


def test_left_right_warning_names_the_segments():
    from anthropose_addon.estimator import anthropometry as an
    from anthropose_addon.estimator.lengths import initial_lengths
    fam = an.cadre_family(an.load_population("ansur2"))
    for seg, part in (("LLA", "forearm"), ("LLL", "shank"), ("LUA", "upper arm")):
        res = initial_lengths({seg: 100.0, sk.mirror_name(seg): 150.0, "LUL": 200.0}, fam)
        w = [x for x in res.warnings if "projected lengths differ" in x]
        assert w and w[0].startswith(f"left and right {part} ({seg} and {sk.mirror_name(seg)})"), res.warnings
