"""Lists and rules written once (issue 14): each derived one equals what it replaced."""

import json

import numpy as np
import pytest

from anthropose_addon.estimator import anthropometry, formats, keypoints, skeleton as sk
from anthropose_addon.estimator.camera import ScaledOrthographic, kabsch
from evaluation import anchors, config, metrics
from evaluation.bench import AXIS_SITES, SITE_MAPS
from evaluation.bvh import MAPPINGS, _kabsch


def test_clickable_sites_are_the_sites_but_pv_and_the_clavicles():
    # what samplers.clickable_sites, bench.click_sets("full"), config and the tests each wrote by hand
    assert sk.CLICKABLE_SITES == tuple(s for s in sk.SITES if s not in ("pv", "lc", "rc"))
    assert len(sk.CLICKABLE_SITES) == 22 and formats.CLICKABLE_SITES is sk.CLICKABLE_SITES
    # what the parser accepts (lc/rc fold into sp) and names in its error
    assert sk.OBSERVABLE_SITES == tuple(s for s in sk.SITES if s != "pv")
    with pytest.raises(formats.ObservationError, match=", ".join(sk.OBSERVABLE_SITES)):
        formats.parse_observation({"landmarks": {"knee": [1, 2]}})


def test_segment_sites_is_the_lc_rc_rule():
    for seg in sk.SEGMENTS:
        old = ("sp" if seg.proximal in ("lc", "rc") else seg.proximal, seg.distal)
        assert sk.segment_sites(seg.id) == old
        if seg.id not in ("LT", "LHP", "RHP"):   # measured through the hips' midpoint instead
            assert formats.parallel_ends(seg.id) == old


def test_populations_are_listed_once():
    assert anthropometry.POPULATIONS == ("ansur2", "ansur2-male", "ansur2-female")
    assert formats.POPULATION_NAMES is anthropometry.POPULATIONS is config.POPULATIONS
    doc = json.loads((config.REPO / "anthropose_addon/estimator/data/anthropometry.json").read_text())
    assert set(doc["populations"]) == set(anthropometry.POPULATIONS)
    assert set(anthropometry.POPULATION_LABELS) == set(anthropometry.POPULATIONS)


def test_harness_methods_and_anchors_are_the_estimators():
    assert set(config.METHODS) == {"paper", "taylor", "unconstrained"}
    assert config.ANCHORS is anchors.ANCHORS


def test_coco_click_set_is_the_keypoint_mapping():
    coco = keypoints.format_sites("coco")
    assert set(coco) == {s for s in keypoints.COCO_KEYPOINT_SITES if s} | {"at", "sp"}
    assert config.expand_sites(["wt", "@coco"]) == ["wt", *coco]
    # a person read from COCO keypoints supplies exactly those sites
    kp = np.column_stack([np.arange(17) * 10.0 + 5, np.arange(17) * 7.0 + 3, np.full(17, 2)])
    assert set(keypoints.landmarks_from_coco(kp)) == set(coco)
    with pytest.raises(ValueError, match="unknown keypoint format"):
        keypoints.format_sites("openpose")


def test_bvh_bone_pairs_agree_with_the_bench_joint_centres():
    # bvh.MAPPINGS (bone directions for retargeting) and bench.SITE_MAPS (joint centres as truth) answer
    # different questions and differ on purpose at the torso, clavicles, head and feet; on the limbs they
    # must name the same joints, and a site the bench places along a bone (AXIS_SITES) uses that bone's axis.
    limbs = [s for s in sk.SEGMENT_NAMES if sk.segment_part(s)[0] in ("upper arm", "forearm", "thigh", "shank", "hand")]
    for bone_family, site_family in (("cmu_3dsmax", "cmu_bvh_3dsmax"), ("cmu_reallusion", "cmu_diverse")):
        placed = AXIS_SITES.get(site_family, {})
        for seg in limbs:
            a, b = sk.segment_sites(seg)
            if b in placed:
                assert placed[b][0] == a and MAPPINGS[bone_family][seg] == placed[b][1], seg
                continue
            assert MAPPINGS[bone_family][seg] == (SITE_MAPS[site_family][a], SITE_MAPS[site_family][b]), seg


def _old_procrustes(X, Y):
    mx, my = X.mean(0), Y.mean(0)
    X0, Y0 = X - mx, Y - my
    U, S, Vt = np.linalg.svd(X0.T @ Y0)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return (S * np.diag(D)).sum() / (X0 ** 2).sum() * X0 @ (U @ D @ Vt) + my


def test_harness_alignment_and_projection_are_the_camera_modules():
    rng = np.random.default_rng(4)
    X, Y = rng.normal(size=(12, 3)), rng.normal(size=(12, 3))
    np.testing.assert_allclose(metrics.procrustes_align(X, Y), _old_procrustes(X, Y), rtol=1e-12, atol=1e-12)
    A = rng.normal(size=(2, 3))
    np.testing.assert_array_equal(_kabsch(A[::-1], A), kabsch(A[::-1], A, centre=False)[0])
    P = rng.normal(size=(5, 3))
    uv = ScaledOrthographic(300.0, (320.0, 240.0)).project(P)
    np.testing.assert_array_equal(uv, np.stack([320.0 + 300.0 * P[:, 0], 240.0 - 300.0 * P[:, 1]], axis=-1))
    cam = ScaledOrthographic.from_dict({"scale": 300.0, "translation": [320.0, 240.0], "rotation": np.eye(3).tolist()})
    np.testing.assert_array_equal(cam.project(P), uv)


def test_real2d_derives_sp_by_the_keypoint_rule():
    from evaluation.real2d import _derive
    lm = {"ls": [10.0, 20.0], "rs": [30.0, 24.0], "lh": [12.0, 60.0], "rh": [28.0, 60.0]}
    want = keypoints.landmarks_from_coco(np.array([[0, 0, 0]] * 5 + [[10, 20, 2], [30, 24, 2]] + [[0, 0, 0]] * 10))
    derived = _derive(lm, anthropometry.load_population("ansur2").mean)
    assert derived == ["sp", "wt"] and lm["sp"] == want["sp"] == [20.0, 22.0]
