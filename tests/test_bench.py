"""The real-data bench: its config, the anchors' known properties, the 3D-site metrics, and (with ../shared)
the truth's mapping from the BVH skeletons and a tiny run."""

import numpy as np
import pytest

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.camera import ScaledOrthographic
from anthropose_addon.estimator.keypoints import LSP_JOINT_SITES
from evaluation import anchors as A
from evaluation import metrics as M
from evaluation import samplers as S
from evaluation.config import REPO, ConfigError, load_config, validate


def _truth_and_clicks(noise=0.0, seed=3, sites=None):
    """A stick-model pose (camera frame, stature units) and its clicks: the truth of a synthetic trial."""
    from evaluation.trial import Context, make_trial
    cfg = validate({"trials": 4, "seed": seed, "observation": {"noise_px": noise}})
    t = make_trial(cfg, 0, Context(cfg))
    T = {n: t["sites"][sk.site_index(n)] for n in M.MPJPE_SITES}
    names = sites or [n for n in S.clickable_sites() if n in T]
    return T, names, t["camera"]


# --- config -------------------------------------------------------------------------------------------------------
def test_bench_config_validates_and_names_bad_keys():
    cfg = load_config(REPO / "render_configs" / "bench.toml", check_data=False)  # a fresh clone has no data
    assert cfg["mode"] == "bench" and cfg["render"]["images"] == 0
    from evaluation.bench import groups
    assert set(groups(cfg)) == {("lsp", False), ("full", False), ("lsp", True), ("full", True)}
    assert cfg["trials"] % 4 == 0
    assert {"paper", "flat", "taylor_true_signs"} <= set(cfg["estimator"]["methods"])
    with pytest.raises(ConfigError, match=r"bench\.click_sets"):
        validate({"mode": "bench", "trials": 4, "bench": {"click_sets": ["coco"]}})
    with pytest.raises(ConfigError, match="multiple"):
        validate({"mode": "bench", "trials": 5})
    with pytest.raises(ConfigError, match="anchors need a 3D truth"):
        validate({"mode": "real2d", "data_dir": str(REPO), "estimator": {"methods": ["flat"]}})


def test_bench_reads_the_split_file_bench_side():
    from evaluation.bench import SPLIT_FILE, bench_clips
    import tomllib
    split = tomllib.loads(SPLIT_FILE.read_text())
    got = bench_clips()
    assert got["cmu_bvh_3dsmax"] == split["bench"]["cmu_bvh_3dsmax"]
    assert got["cmu_diverse"] == split["bench"]["cmu_diverse"]
    for fam, clips in got.items():  # never a clip the priors may see
        assert not set(clips) & set(split["prior"].get(fam, []))


def test_the_tuning_bench_reads_the_prior_side_only():
    from evaluation.bench import SPLIT_FILE, bench_clips
    import tomllib
    split = tomllib.loads(SPLIT_FILE.read_text())
    tuning = bench_clips(side="prior")
    assert tuning["cmu_bvh_3dsmax"] == split["prior"]["cmu_bvh_3dsmax"]
    for fam, clips in tuning.items():  # never a held-out clip
        assert not set(clips) & set(split["bench"].get(fam, []))
    cfg = load_config(REPO / "render_configs" / "bench-tuning.toml", check_data=False)
    assert cfg["bench"]["split"] == "prior"
    assert load_config(REPO / "render_configs" / "bench.toml", check_data=False)["bench"]["split"] == "bench"
    with pytest.raises(ConfigError, match="split"):
        validate({"mode": "bench", "trials": 4, "bench": {"split": "train"}}, check_data=False)


# --- anchors ------------------------------------------------------------------------------------------------------
def test_flat_anchor_has_zero_depth_and_reprojects_onto_the_clicks():
    T, names, cam = _truth_and_clicks()
    uv = ScaledOrthographic.from_dict(cam).project(np.array([T[n] for n in names]))
    est = A.flat(dict(zip(names, uv.tolist())))
    h = est["hypotheses"][0]
    P = np.array([h["sites"][n] for n in names])
    assert np.all(P[:, 2] == 0.0)
    back = ScaledOrthographic.from_dict(h["camera"]).project(P)
    assert np.allclose(back, uv)
    assert M.depth_spread(P) == 0.0


def test_taylor_tree_over_the_lsp_clicks():
    edges = A.taylor_tree(LSP_JOINT_SITES)
    assert len(edges) == len(LSP_JOINT_SITES) - 1
    parent = {b: a for a, b in edges}
    assert parent["lh"] == "sp" and parent["rh"] == "sp" and parent["vx"] == "sp"
    assert parent["la"] == "lk" and parent["lk"] == "lh" and parent["lw"] == "le" and parent["ls"] == "sp"
    assert "sp" not in parent


def test_taylor_with_true_signs_and_lengths_reproduces_the_truth():
    """Exact clicks, the truth's lengths and signs, one long edge in the image plane (so Taylor's minimum
    scale is the true scale): the reconstruction is the truth up to a translation."""
    T, names, cam = _truth_and_clicks(sites=list(LSP_JOINT_SITES))
    T = dict(T)
    T["le"] = T["le"].copy()
    T["le"][2] = T["ls"][2]  # the left upper arm parallel to the image plane
    uv = ScaledOrthographic.from_dict(cam).project(np.array([T[n] for n in names]))
    clicks = dict(zip(names, uv.tolist()))
    est = A.taylor(clicks, lambda a, b: float(np.linalg.norm(T[b] - T[a])),
                   lambda a, b: 1 if T[b][2] >= T[a][2] else -1)
    h = est["hypotheses"][0]
    X = np.array([h["sites"][n] for n in names])
    Y = np.array([T[n] for n in names])
    assert np.allclose(X - X.mean(0), Y - Y.mean(0), atol=1e-9)
    assert np.isclose(h["camera"]["scale"], cam["scale"])
    # with the population-mean lengths instead, the same signs give a different (worse) body
    est2 = A.taylor(clicks, lambda a, b: A.population_edge_length("ansur2", a, b),
                    lambda a, b: 1 if T[b][2] >= T[a][2] else -1)
    X2 = np.array([est2["hypotheses"][0]["sites"][n] for n in names])
    assert M.pa_mpjpe(X2, Y) > 1e-3


def test_taylor_signs_are_the_ones_given():
    T, names, cam = _truth_and_clicks(sites=list(LSP_JOINT_SITES), seed=5)
    uv = ScaledOrthographic.from_dict(cam).project(np.array([T[n] for n in names]))
    est = A.taylor(dict(zip(names, uv.tolist())), lambda a, b: float(np.linalg.norm(T[b] - T[a])),
                   lambda a, b: 1 if T[b][2] >= T[a][2] else -1)
    hs = est["hypotheses"][0]["sites"]
    segs = M.clicked_segments(names)
    want = {g: v for g, v in M.depth_signs(T, segs, M.SIGN_TOLERANCE_DEG).items() if v}
    got = M.depth_signs(hs, list(want))
    # the edge that sets Taylor's minimum scale lies in the image plane (dz = 0); every other keeps its sign
    flat = [g for g in want if got[g] == 0]
    assert len(flat) <= 1
    assert all(got[g] == want[g] for g in want if g not in flat)


# --- metrics ------------------------------------------------------------------------------------------------------
def test_segment_direction_sign_and_spread_metrics():
    T, names, _ = _truth_and_clicks()
    segs = M.clicked_segments(names)
    assert "LUA" in segs and "LT" not in segs and "LHP" not in segs  # pv is never clicked
    assert all(v < 1e-6 for v in M.seg_dir_deg(T, T, segs).values())
    flat = {n: np.array([p[0], p[1], 0.0]) for n, p in T.items()}
    err = M.seg_dir_deg(flat, T, segs)
    for g in segs:  # flattening a segment errs by exactly its angle out of the image plane
        a, b = M.segment_ends(g)
        d = T[b] - T[a]
        assert np.isclose(err[g], np.degrees(np.arcsin(abs(d[2]) / np.linalg.norm(d))), atol=1e-6)
    mirror = {n: p * np.array([1, 1, -1]) for n, p in T.items()}
    s_true, s_mir = M.depth_signs(T, segs, 10.0), M.depth_signs(mirror, segs, 10.0)
    assert all(s_mir[g] == -s_true[g] for g in segs)
    assert np.isclose(M.depth_spread(np.array(list(mirror.values()))), M.depth_spread(np.array(list(T.values()))))
    r = M.limb_ratios(T)
    assert set(r) == {name for name, _, _ in M.LIMB_RATIOS}
    assert M.limb_ratio_pct(r, r) == 0.0


def test_synthetic_trials_get_the_new_metrics_and_anchors():
    from evaluation.trial import Context, run_trial
    cfg = validate({"trials": 2, "estimator": {"methods": ["taylor", "flat", "taylor_true_signs_lengths"]}})
    ctx = Context(cfg)
    row = run_trial(cfg, 0, ctx)
    for m in ("taylor", "flat", "taylor_true_signs_lengths"):
        r = row["methods"][m]
        assert r["ok"], r.get("error")
        for k in ("pa_mpjpe_clicked_pct", "seg_dir_deg", "depth_spread_ratio", "limb_ratio_pct"):
            assert r["top1"][k] is not None and np.isfinite(r["top1"][k]), (m, k)
        assert r["best_rank"] >= 1 and isinstance(r["truth_signs_in_k"], bool)
    assert row["methods"]["flat"]["top1"]["depth_spread_ratio"] == 0.0
    assert row["methods"]["flat"]["top1"]["pa_mpjpe_pct"] is None  # it places the clicked sites only
    assert row["methods"]["taylor"]["top1"]["pa_mpjpe_pct"] is not None


# --- with the real data -------------------------------------------------------------------------------------------
def test_thorax_and_wrist_fixups_and_lsp_mapping_on_a_frame(shared_dir):
    from evaluation.bench import (AXIS_SITES, SITE_MAPS, UNIT_M, WRIST_OVER_RADIUS, Clip, click_sets, thorax_fixed,
                                  wrist_fixed)
    from evaluation.bvh import global_positions, read_bvh
    f = shared_dir / "mocap" / "cmu_bvh_3dsmax" / "55_04.bvh"
    b = read_bvh(f)
    P = global_positions(b, [0, 200])
    Q = thorax_fixed(b, P)
    ix = b.index
    upperback = P[:, ix("Chest2")] - P[:, ix("Chest")]
    assert np.allclose(P[:, ix("lowerneck")], P[:, ix("Chest2")])          # the BVH: neck base at Chest2
    assert np.allclose(Q[:, ix("lowerneck")] - Q[:, ix("Chest2")], upperback)  # restored: one upperback higher
    assert np.isclose(np.linalg.norm(upperback[0]), 2.307, atol=0.01)      # subject 55's ASF upperback/thorax
    for j in ("LeftShoulder", "RightWrist", "Head_end"):
        assert np.allclose(Q[:, ix(j)] - P[:, ix(j)], upperback)
    for j in ("Hips", "Chest", "Chest2", "LeftKnee", "RightToe_end"):
        assert np.allclose(Q[:, ix(j)], P[:, ix(j)])
    # the wrist: the BVH hand hangs at the end of the radius (offset 0); restored, the wrist and the whole hand
    # move on along the forearm by the dropped wrist bone, and nothing above the wrist moves
    assert np.allclose(P[:, ix("lhand")], P[:, ix("LeftWrist")])
    W = wrist_fixed(b, Q)
    for side in ("Left", "Right"):
        radius = Q[:, ix(side + "Wrist")] - Q[:, ix(side + "Elbow")]
        assert np.allclose(np.linalg.norm(radius, axis=-1), np.linalg.norm(b.joints[ix(side + "Wrist")].offset))
        fingers = side[0] + "Fingers"
        for j in (side + "Wrist", fingers, fingers + "_end"):
            assert np.allclose(W[:, ix(j)] - Q[:, ix(j)], WRIST_OVER_RADIUS * radius)
        for j in (side + "Elbow", side + "Shoulder", "Head"):
            assert np.allclose(W[:, ix(j)], Q[:, ix(j)])
    clip = Clip("cmu_bvh_3dsmax", f, 200 * b.frame_time)
    assert list(clip.frames[:2]) == [0, 200]
    lsp = click_sets("lsp", clip.site_names)
    assert lsp == list(LSP_JOINT_SITES)
    placed = AXIS_SITES["cmu_bvh_3dsmax"]
    assert set(clip.site_names) == set(SITE_MAPS["cmu_bvh_3dsmax"]) | set(placed)
    for k, site in enumerate(clip.site_names):
        if site in placed:
            continue
        j = SITE_MAPS["cmu_bvh_3dsmax"][site]
        assert np.allclose(clip.sites[:2, k], W[:, ix(j)] * UNIT_M["cmu_bvh_3dsmax"])
    S_ = dict(zip(clip.site_names, clip.sites[0]))
    # not mirrored: (left hip - right hip) x up points where the feet point (x left, y up, z forward)
    fwd = np.cross(S_["lh"] - S_["rh"], S_["sp"] - 0.5 * (S_["lh"] + S_["rh"]))
    assert fwd @ (S_["lf"] - S_["la"]) > 0
    assert 1.4 < clip.stature_m < 2.0
    # the neck base sits near shoulder height, no longer a thorax below it
    assert abs(S_["sp"][1] - 0.5 * (S_["ls"][1] + S_["rs"][1])) < 0.06
    # forearm / upper arm as a joint-centre forearm (0.63 before the wrist was restored)
    fa = np.linalg.norm(S_["lw"] - S_["le"]) / np.linalg.norm(S_["le"] - S_["ls"])
    assert np.isclose(fa, (1 + WRIST_OVER_RADIUS) * 3.3324 / 5.7071, rtol=1e-3)  # subject 55's ASF lradius, lhumerus
    # axis-placed sites: on their bone's axis, at the population's length
    Wm = W[0] * UNIT_M["cmu_bvh_3dsmax"]
    for site, (start, (a, c)) in placed.items():
        v, axis = S_[site] - S_[start], Wm[ix(c)] - Wm[ix(a)]
        assert np.isclose(v @ axis, np.linalg.norm(v) * np.linalg.norm(axis))
        assert np.isclose(np.linalg.norm(v) / clip.stature_m, A.population_edge_length("ansur2", start, site))


def test_dummy_skeleton_sites(shared_dir):
    from evaluation.bench import Clip, click_sets
    clip = Clip("cmu_diverse", shared_dir / "mocap" / "cmu_diverse" / "01_01.bvh", 5.0)
    assert not clip.own_skeleton
    assert set(click_sets("full", clip.site_names)) >= set(LSP_JOINT_SITES) | {"ly", "ry", "at", "wt"}
    S_ = [dict(zip(clip.site_names, P)) for P in clip.sites]
    head = np.array([np.linalg.norm(s["vx"] - s["at"]) for s in S_])
    assert np.allclose(head, head[0]) and 0.10 < head[0] < 0.20  # metres: ear level to vertex
    up = np.mean([(s["vx"] - s["at"])[1] / head[0] for s in S_])
    assert up > 0.5  # the head top is above the head joint on average


def test_tiny_bench_run(shared_dir, tmp_path):
    from evaluation.runner import run
    cfg = load_config(REPO / "render_configs" / "bench.toml")
    cfg["trials"], cfg["data_dir"] = 4, str(shared_dir)
    cfg["estimator"]["methods"] = ["taylor", "flat", "taylor_true_signs", "taylor_true_signs_lengths"]
    res = run(cfg, out=tmp_path, workers=1, quiet=True)
    rows = res["trials"]
    assert len(rows) == 4 and len({r["case"] for r in rows}) == 1 and len({r["group"] for r in rows}) == 4
    lsp = next(r for r in rows if r["click_set"] == "lsp")
    assert lsp["n_landmarks"] == 14
    for r in rows:
        for m, v in r["methods"].items():
            assert v["ok"], v.get("error")
            assert v["top1"]["pa_mpjpe_clicked_pct"] is not None
    s = res["real_metrics"]["by_group"]["lsp/no marks"]
    assert s["flat"]["top1"]["depth_spread_ratio"]["median"] == 0.0
    assert s["taylor_true_signs"]["truth_signs_top1_share"] in (0.0, 1.0)
    md = (tmp_path / "report.md").read_text()
    assert "Real-data metrics, lsp/no marks" in md and "seg_dir_deg" in md and "worse than flat" in md
    assert "cmu_diverse's poses re-posed onto one cmu_bvh_3dsmax subject's skeleton per case" in md


def test_synthetic_poses_from_the_split_and_the_dummy_skeleton(shared_dir):
    """poses.kind = "mocap" retargets real frames onto sampled subjects; poses.split takes the clips from the
    split file (here the bench side, which includes the CC dummy clips of cmu_diverse)."""
    from evaluation.trial import Context, make_trial
    with pytest.raises(ConfigError, match="not both"):
        validate({"poses": {"kind": "mocap", "split": "bench", "clips": ["07_10"]}, "data_dir": str(shared_dir)})
    cfg = validate({"trials": 2, "data_dir": str(shared_dir),
                    "poses": {"kind": "mocap", "mocap_dirs": ["mocap/cmu_diverse"], "split": "bench"}})
    ctx = Context(cfg)
    from evaluation.bench import bench_clips
    assert [f.stem for f in ctx.mocap.files] == bench_clips()["cmu_diverse"]
    t = make_trial(cfg, 0, ctx)
    assert t["pose_info"]["clip"].startswith("cmu_diverse/") and t["pose_info"]["fit_rms_deg"] < 15.0


def test_bench_without_the_data_says_what_is_missing(tmp_path):
    import tomllib
    from evaluation.cli import main
    raw = tomllib.loads((REPO / "render_configs" / "bench.toml").read_text()) | {"data_dir": str(tmp_path)}
    with pytest.raises(ConfigError, match="needs data that is not on this machine") as e:
        validate(raw, "bench")
    assert f"{tmp_path}/mocap/cmu_bvh_3dsmax" in str(e.value) and "render_configs/README.md" in str(e.value)
    validate(raw, "bench", check_data=False)  # the config itself is valid
    (tmp_path / "mocap" / "cmu_bvh_3dsmax").mkdir(parents=True)
    (tmp_path / "mocap" / "cmu_diverse").mkdir()
    with pytest.raises(ConfigError, match=r"cmu_bvh_3dsmax/\w+\.bvh: a bench clip"):  # each missing clip named
        validate(raw, "bench")
    toml = tmp_path / "b.toml"
    toml.write_text(f'data_dir = "{tmp_path}"\n' + (REPO / "render_configs" / "bench.toml").read_text())
    assert main(["check", str(toml)]) == 2  # a message naming the missing clips, no traceback
    assert main(["run", str(toml), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out" / "trials.jsonl").exists()


def test_the_pinhole_bench_config_and_its_errors():
    cfg = load_config(REPO / "render_configs" / "bench-pinhole.toml", check_data=False)
    assert cfg["camera"]["distance_statures"] == 1.7 and cfg["camera"]["give_focal"]
    with pytest.raises(ConfigError, match="at least 1"):
        validate({"mode": "bench", "trials": 4, "camera": {"distance_statures": 0.5}}, check_data=False)
    with pytest.raises(ConfigError, match="bench mode only"):
        validate({"trials": 4, "camera": {"distance_statures": 2.0}}, check_data=False)


def test_a_pinhole_bench_case_carries_perspective_and_its_focal(shared_dir):
    from evaluation.bench import make_case
    from evaluation.trial import Context
    cfg = load_config(REPO / "render_configs" / "bench-pinhole.toml")
    ortho = dict(cfg, camera=dict(cfg["camera"], distance_statures=0.0))
    t, o = make_case(cfg, 1, Context(cfg).bench), make_case(ortho, 1, Context(ortho).bench)
    assert t["observation"]["image"]["focal_px"] == pytest.approx(cfg["bench"]["person_px"] * 1.7)
    assert "focal_px" not in o["observation"]["image"]
    # the same truth, seen nearer: a site toward the camera lies farther from the centre in the image
    T, c = t["truth_sites"], np.asarray(t["camera"]["translation"])
    near = max(t["uv_true"], key=lambda s: T[s][2])
    assert T[near][2] > 0.05
    assert np.linalg.norm(np.asarray(t["uv_true"][near]) - c) > np.linalg.norm(np.asarray(o["uv_true"][near]) - c)


def test_the_zoomed_bench_is_the_bench_at_four_times_the_pixels(shared_dir):
    """render_configs/bench-zoom.toml is bench.toml's cases on a 4x photo (clicks, image and noise x4, the same
    marks), and the estimate gives a case there the body it gives the case at 2x (a person over
    api.REFERENCE_HEIGHT_PX is solved at that height; at 1x, under it, the bench's own pixels are used)."""
    from anthropose_addon.estimator import estimate
    from evaluation.bench import make_case
    from evaluation.trial import Context
    a = load_config(REPO / "render_configs" / "bench.toml")
    b = load_config(REPO / "render_configs" / "bench-zoom.toml")
    ta, tb = make_case(a, 5, Context(a).bench), make_case(b, 5, Context(b).bench)
    oa, ob = ta["observation"], tb["observation"]
    assert ob["image"] == {"width": 4 * oa["image"]["width"], "height": 4 * oa["image"]["height"]}
    assert oa["parallel"] == ob["parallel"]
    for s, (u, v) in oa["landmarks"].items():
        assert ob["landmarks"][s] == pytest.approx([4 * u, 4 * v], abs=1e-9)
    twice = dict(oa, landmarks={s: [2.0 * u, 2.0 * v] for s, (u, v) in oa["landmarks"].items()},
                 image={"width": 2 * oa["image"]["width"], "height": 2 * oa["image"]["height"]})
    ha, hb = estimate(twice, max_hypotheses=2)["hypotheses"][0], estimate(ob, max_hypotheses=2)["hypotheses"][0]
    assert np.allclose([ha["sites"][s] for s in sk.SITES], [hb["sites"][s] for s in sk.SITES], atol=1e-6)


def test_a_drag_of_nothing_leaves_a_bench_person_where_they_are(shared_dir):
    """Real motion (the bench's first 40 cases): re-solving the cold best's own clicks warm, as the add-on's drag
    does, moves a site by more than 1 % of stature in a few of them, none by 3 %.  Before the drag's anchor
    (step4_minimise.DRAG_ANCHOR), about half of them moved more (20 of 40).  With the dummy's poses re-posed onto
    the subjects' skeletons (bench.diverse_skeletons), fitted as clicks of unknown precision
    (api.DEFAULT_CLICK_SD_PX): 5 of 40 over 1 % and case 6 (clip 01_14 on subject 45's skeleton, LSP's sites,
    marks) at 6.9 %: its first hypothesis stopped at the polish's iteration cap at cost 13.1 and the re-solve went
    on down to 8.9, turning the head.  The first hypothesis is now fitted on to convergence
    (step4_minimise.finish): 3 of 40 over 1 %, at most 1.9 % (case 12), case 6 at 1.0 %, the median 0.16 %."""
    from anthropose_addon.estimator import estimate
    from evaluation.bench import make_case
    from evaluation.trial import Context
    cfg = load_config(REPO / "render_configs" / "bench.toml")
    ctx = Context(cfg)
    moved = []
    for i in range(40):
        obs = make_case(cfg, i, ctx.bench)["observation"]
        best = estimate(obs)["hypotheses"][0]
        h = estimate(obs, warm_start=best)["hypotheses"][0]
        moved.append(max(np.linalg.norm(np.subtract(h["sites"][s], best["sites"][s])) for s in sk.SITES))
    assert sum(m > 0.01 for m in moved) <= 6, moved
    assert max(moved) < 0.03 and np.median(moved) < 0.005, moved


def test_a_body_the_solver_missed_is_rescued_from_its_joint_centres(shared_dir, monkeypatch):
    """Bench case 257 (every site clicked, a back view of a long-shanked subject): every Step-3 start fell in a
    basin where the robust loss gave up the ankles (85 and 48 px off) while the toes and knuckles sat on their
    clicks, top-1 22 px RMS.  Solving the joint centres alone and refitting every click from there
    (solver._rescue) lands on them.  The clicks are said to be as careful as they are (the bench's 1.5 px): fitted
    as clicks of unknown precision (api.DEFAULT_CLICK_SD_PX) the first solve lands on them itself (1.8 px RMS)."""
    from anthropose_addon.estimator import estimate, solver
    from evaluation.bench import make_case
    from evaluation.trial import Context
    cfg = load_config(REPO / "render_configs" / "bench.toml")
    t = make_case(cfg, 257, Context(cfg).bench)
    assert t["group"] == "full/no marks"
    obs = dict(t["observation"], click_sd_px=1.5)
    rescued = estimate(obs)["hypotheses"][0]
    assert rescued["rms_px"] < solver.RESCUE_RMS_PX
    assert max(np.hypot(*rescued["residuals_px"][s]) for s in ("la", "ra")) < 5.0
    monkeypatch.setattr(solver, "RESCUE_RMS_PX", 0.0)
    missed = estimate(obs)["hypotheses"][0]
    assert missed["rms_px"] > 10.0


def test_a_dummy_frame_is_reposed_onto_a_real_skeleton(shared_dir):
    """The dummy's directions, a real subject's lengths; the view and the noise are those of the dummy's case."""
    from evaluation.bench import SITE_PARENT, BenchLibrary, bench_clips, make_case
    cfg = load_config(REPO / "render_configs" / "bench.toml")
    cfg["data_dir"] = str(shared_dir)
    lib = BenchLibrary(cfg)
    assert {d[0].name for d in lib.donors} == set(bench_clips()["cmu_bvh_3dsmax"])
    c = next(c for c in range(200) if not lib.case(c)[0].own_skeleton)
    clip, k = lib.case(c)
    t = make_case(cfg, 4 * c, lib)
    assert t["own_skeleton"] and t["skeleton"] in {d[0].name for d in lib.donors}
    donor, L, pelvis = next(d for d in lib.donors if d[0].name == t["skeleton"])
    T = {s: np.asarray(v) for s, v in t["truth_sites"].items()}
    D = dict(zip(clip.site_names, clip.sites[k]))
    for s in ("le", "lw", "lk", "la", "rk", "ra"):   # rigid bones: the donor's length, the dummy's direction
        p = SITE_PARENT[s]
        assert np.isclose(np.linalg.norm(T[s] - T[p]), L[s], rtol=1e-3)
        R = np.asarray(t["camera"]["rotation"])
        u, w = (T[s] - T[p]) / np.linalg.norm(T[s] - T[p]), R @ (D[s] - D[p]) / np.linalg.norm(D[s] - D[p])
        assert u @ w > 1 - 1e-9
    assert np.isclose(t["stature_mm"], 1000 * donor.stature_m)
    # the pelvis is the donor's rigid one: its hip width and waist-to-hip distances
    assert np.isclose(np.linalg.norm(T["lh"] - T["rh"]), np.linalg.norm(pelvis[0] - pelvis[1]))
    assert np.allclose([np.linalg.norm(T[s] - T["wt"]) for s in ("lh", "rh")], np.linalg.norm(pelvis, axis=1))
    # the same case on the dummy's own proportions: the same view and noise, other lengths, not scored
    cfg2 = {**cfg, "bench": {**cfg["bench"], "diverse_skeletons": "dummy"}}
    t2 = make_case(cfg2, 4 * c, BenchLibrary(cfg2))
    assert not t2["own_skeleton"] and t2["camera"]["rotation"] == t["camera"]["rotation"]
    noise = lambda t: np.array(t["observation"]["landmarks"]["lw"]) - np.array(t["uv_true"]["lw"])
    assert np.allclose(noise(t), noise(t2))
    assert not np.isclose(t2["stature_mm"], t["stature_mm"])
