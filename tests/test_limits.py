"""Joint limits table (data/joint_limits.csv) and its loader."""

import csv
import math

import numpy as np
import pytest

from anthropose_addon.estimator import limits, skeleton
from anthropose_addon.estimator.errors import AnthroposeError

N = len(skeleton.DOF_IDS)


@pytest.fixture(scope="module")
def lim():
    return limits.joint_limits()


@pytest.fixture(scope="module")
def raw_rows():
    with open(limits.DEFAULT_PATH, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_every_dof_once_in_skeleton_order(raw_rows, lim):
    assert [r["dof_id"] for r in raw_rows] == list(skeleton.DOF_IDS)
    assert N == 41
    assert lim.dof_ids == skeleton.DOF_IDS
    assert lim.lower.shape == lim.upper.shape == (N,)
    assert set(lim.by_dof) == set(skeleton.DOF_IDS)


def test_every_row_cites_both_ends(raw_rows):
    for r in raw_rows:
        assert r["source_min"].strip() and r["source_max"].strip(), r["dof_id"]
        assert r["notes"].strip(), r["dof_id"]


def test_motion_names_match_skeleton(raw_rows):
    for r, d in zip(raw_rows, skeleton.DOFS):
        assert (r["joint"], r["dof"]) == (d.joint, d.name)
        assert (r["motion_positive"], r["motion_negative"]) == (d.motion, d.negative), d.id


def test_units_and_rest_pose(lim):
    np.testing.assert_allclose(lim.lower, np.radians(lim.lower_deg))
    np.testing.assert_allclose(lim.upper, np.radians(lim.upper_deg))
    assert np.all(lim.lower < lim.upper)
    assert limits.within_limits(np.zeros(N))
    assert lim.by_dof["ls.flexion"].upper == pytest.approx(math.radians(lim.by_dof["ls.flexion"].max_deg))


def test_left_right_identical(lim):
    for i, dof_id in enumerate(lim.dof_ids):
        joint, name = dof_id.split(".")
        if joint[0] == "l" and len(joint) == 2:
            j = lim.dof_ids.index("r" + joint[1] + "." + name)
            assert (lim.lower_deg[i], lim.upper_deg[i]) == (lim.lower_deg[j], lim.upper_deg[j]), dof_id
            assert lim.sources[dof_id] == lim.sources[lim.dof_ids[j]]


@pytest.mark.parametrize("side", ["l", "r"])
def test_signs_are_anatomical(lim, side):
    g = {k: (v.min_deg, v.max_deg) for k, v in lim.by_dof.items()}
    knee, elbow = g[f"{side}k.flexion"], g[f"{side}e.flexion"]
    assert knee[1] > 100 and -15 < knee[0] < 0      # flexion big, hyperextension small
    assert elbow[1] > 120 and -15 < elbow[0] < 0
    hip = g[f"{side}h.flexion"]
    assert hip[1] > 100 and hip[1] > -hip[0]         # flexion >> extension
    sh = g[f"{side}s.flexion"]
    assert sh[1] > 150 and -90 < sh[0] < -30
    assert g[f"{side}s.abduction"][1] > 150 > -g[f"{side}s.abduction"][0]
    assert g[f"{side}h.abduction"][1] >= 30
    ankle = g[f"{side}a.dorsiflexion"]
    assert -ankle[0] > ankle[1]                      # plantar flexion exceeds dorsiflexion
    assert g[f"{side}a.inversion"][1] > -g[f"{side}a.inversion"][0]
    wrist = g[f"{side}w.flexion"]
    assert wrist[1] >= 60 and wrist[0] <= -60
    assert g[f"{side}w.deviation"][1] < -g[f"{side}w.deviation"][0]   # ulnar > radial
    assert g[f"{side}c.elevation"][1] > -g[f"{side}c.elevation"][0]
    assert g[f"{side}w.pronation"][1] > 120          # zero is full supination (palms forward)
    assert g["wt.flexion"][1] > -g["wt.flexion"][0]


def test_within_and_clip(lim):
    a = np.zeros(N)
    k = lim.dof_ids.index("lk.flexion")
    a[k] = math.radians(170)
    assert not limits.within_limits(a)
    assert limits.within_limits(a, tol=math.radians(31))
    assert lim.violations(a) == ["lk.flexion"]
    c = limits.clip_to_limits(a)
    assert c[k] == pytest.approx(lim.upper[k]) and limits.within_limits(c)
    batch = np.stack([np.zeros(N), a])
    assert limits.within_limits(batch).tolist() == [True, False]
    assert limits.clip_to_limits(batch).shape == (2, N)
    nan = np.zeros(N)
    nan[0] = np.nan
    assert not limits.within_limits(nan)
    with pytest.raises(AnthroposeError, match="shape"):
        limits.within_limits(np.zeros(5))


def test_cached(lim):
    assert limits.joint_limits() is lim
    assert limits.joint_limits(limits.DEFAULT_PATH) is lim


def test_the_fit_widens_only_the_dofs_that_aim_a_convention_site(lim):
    """The toe tip is placed by convention (a shoe tip, or a mocap skeleton's forefoot markers), so the ankle's
    dorsiflexion gets the slack the prior-side clips need; every other DOF keeps the anatomical table."""
    fit = limits.fitting_limits()
    assert fit is limits.fitting_limits() and fit.dof_ids == lim.dof_ids
    assert set(limits.DEFINITION_SLACK_DEG) == {"la.dorsiflexion", "ra.dorsiflexion"}
    for k, dof in enumerate(lim.dof_ids):
        below, above = limits.DEFINITION_SLACK_DEG.get(dof, (0.0, 0.0))
        assert fit.lower_deg[k] == pytest.approx(lim.lower_deg[k] - below)
        assert fit.upper_deg[k] == pytest.approx(lim.upper_deg[k] + above)
        assert fit.upper[k] == pytest.approx(math.radians(fit.upper_deg[k]))
    k = lim.dof_ids.index("la.dorsiflexion")
    assert fit.upper_deg[k] == 40.0 and lim.upper_deg[k] == 20.0
    assert fit.sources == lim.sources          # the citations are the anatomical table's
    assert not fit.upper.flags.writeable
    a = np.zeros(N)
    a[k] = math.radians(35.0)
    assert fit.within(a) and not lim.within(a)


def _write(tmp_path, name, rows, header=limits.COLUMNS):
    p = tmp_path / name
    with open(p, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([r[c] for c in limits.COLUMNS])
    return p


@pytest.mark.parametrize("case, match", [
    ("missing", "no row for rk.flexion"),
    ("duplicate", "ls.flexion appears more than once"),
    ("unknown", "'ls.twist' is not a DOF"),
    ("inverted", r"ls.flexion\): min_deg 180 is not below max_deg -60"),
    ("no_rest", r"lk.flexion\): \[5, 140\] excludes 0"),
    ("nan", r"le.flexion\): max_deg 'nan' is not finite"),
    ("text", r"le.flexion\): min_deg 'abc' is not a number"),
    ("no_source", r"la.inversion\): source_max is empty"),
    ("joint_mismatch", "do not match the id"),
])
def test_corrupted_copies_raise(tmp_path, raw_rows, case, match):
    rows = [dict(r) for r in raw_rows]
    by = {r["dof_id"]: r for r in rows}
    if case == "missing":
        rows = [r for r in rows if r["dof_id"] != "rk.flexion"]
    elif case == "duplicate":
        rows.append(dict(by["ls.flexion"]))
    elif case == "unknown":
        by["ls.flexion"]["dof_id"] = "ls.twist"
    elif case == "inverted":
        r = by["ls.flexion"]
        r["min_deg"], r["max_deg"] = r["max_deg"], r["min_deg"]
    elif case == "no_rest":
        by["lk.flexion"]["min_deg"] = "5"
    elif case == "nan":
        by["le.flexion"]["max_deg"] = "nan"
    elif case == "text":
        by["le.flexion"]["min_deg"] = "abc"
    elif case == "no_source":
        by["la.inversion"]["source_max"] = " "
    elif case == "joint_mismatch":
        by["ls.flexion"]["joint"] = "rs"
    p = _write(tmp_path, f"{case}.csv", rows)
    with pytest.raises(AnthroposeError, match=match) as e:
        limits.joint_limits(p)
    assert str(p.resolve()) in str(e.value) or str(p) in str(e.value)


def test_bad_header_and_missing_file(tmp_path, raw_rows):
    p = _write(tmp_path, "hdr.csv", raw_rows, header=("id",) + limits.COLUMNS[1:])
    with pytest.raises(AnthroposeError, match="columns are"):
        limits.joint_limits(p)
    with pytest.raises(AnthroposeError, match="cannot be read"):
        limits.joint_limits(tmp_path / "absent.csv")


def test_valid_copy_loads_from_other_path(tmp_path, raw_rows, lim):
    p = _write(tmp_path, "copy.csv", list(reversed(raw_rows)))  # order is restored
    other = limits.joint_limits(p)
    assert other is not lim
    np.testing.assert_array_equal(other.lower, lim.lower)


def _rot(axis, angle):
    x, y, z = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


@pytest.mark.parametrize("dof_id, segment, component, sign", [
    ("lk.flexion", "LLL", 2, -1), ("rk.flexion", "RLL", 2, -1),     # shank swings back
    ("le.flexion", "LLA", 2, +1), ("ls.flexion", "LUA", 2, +1),     # forearm / arm forward
    ("lh.flexion", "LUL", 2, +1), ("rh.flexion", "RUL", 2, +1),     # thigh forward
    ("ls.abduction", "LUA", 0, +1), ("rs.abduction", "RUA", 0, -1), # arm away from midline
    ("lh.abduction", "LUL", 0, +1), ("rh.abduction", "RUL", 0, -1),
    ("lc.elevation", "LC", 1, +1), ("rc.elevation", "RC", 1, +1),   # clavicle up
    ("la.dorsiflexion", "LF", 1, +1),                               # toes up
    ("wt.flexion", "UT", 2, +1), ("at.flexion", "HD", 2, +1),       # bend / nod forward
])
def test_positive_limit_moves_the_named_way(lim, dof_id, segment, component, sign):
    """The CSV's max is the named motion: rotating the rest direction by it moves the segment that way."""
    d = next(d for d in skeleton.DOFS if d.id == dof_id)
    rest = skeleton.REST_DIRECTION[segment]
    moved = _rot(d.axis, min(lim.by_dof[dof_id].upper, math.radians(60))) @ rest
    assert sign * (moved[component] - rest[component]) > 0.1
