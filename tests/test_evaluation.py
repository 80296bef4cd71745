"""Harness tests without Blender: metrics, samplers, config validation, BVH parsing (pure numpy)."""

import math
import textwrap

import numpy as np
import pytest

from anthropose_addon.estimator import anthropometry, keypoints, kinematics, limits, skeleton as sk
from anthropose_addon.estimator.camera import ScaledOrthographic
from evaluation import metrics as M
from evaluation import samplers as S
from evaluation.config import ConfigError, expand_sites, load_config, validate


# --- metrics -------------------------------------------------------------------------------------------------------
def test_table6_la_row_is_3_09():
    assert M.joint_angle_pe((13.60, -16.50, -65.00), (12.97, -15.37, -63.40)) == pytest.approx(3.09, abs=0.005)


def test_angle_pe_zero_and_wrap():
    assert M.joint_angle_pe((0, 0, 0), (0, 0, 0)) == 0.0
    assert math.isnan(M.joint_angle_pe((1, 0, 0), (0, 0, 0)))
    assert M.joint_angle_pe((179.0,), (-179.0,)) == pytest.approx(100 * 2 / 179)
    assert M.angle_abs_error_deg({"le": [350.0]}, {"le": [10.0]})["le"] == pytest.approx([20.0])


def test_ratio_pe_and_values():
    assert M.ratio_pe(0.6517, 0.6553) == pytest.approx(0.5494, abs=1e-3)  # Table 5, LC/(UT+LT)
    L = {s: 1.0 for s in sk.SEGMENT_NAMES} | {"LC": 3.0, "UT": 2.0, "LT": 4.0}
    assert M.ratio_value("LC/(UT+LT)", L) == pytest.approx(0.5)
    assert M.ratio_value("LC/UT", L) == pytest.approx(1.5)


def test_table3_names_match_anthropometry():
    fam = anthropometry.cadre_family(anthropometry.load_population("ansur2"))
    assert M.table3_ratio_names(fam.mean) == list(anthropometry.ratio_table(fam).names)


def test_pa_mpjpe_similarity_invariant():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(20, 3))
    th = 0.7
    R = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1]])
    assert M.pa_mpjpe(2.5 * X @ R.T + [1, 2, 3], X) == pytest.approx(0.0, abs=1e-9)
    Y = X.copy()
    Y[0] += [3.0, 0, 0]
    assert M.pa_mpjpe(X, Y) > 0
    assert M.reprojection_rms([[0, 0], [3, 4]], [[0, 0], [0, 0]]) == pytest.approx(math.sqrt(12.5))


def test_summarize_ignores_missing():
    s = M.summarize([1.0, None, 3.0, float("nan"), 2.0])
    assert s["median"] == 2.0 and s["n"] == 3
    assert M.summarize([])["median"] is None


# --- samplers -----------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pop():
    return anthropometry.load_population("ansur2")


def test_sampled_subjects_inside_hyperellipsoid(pop):
    rng = np.random.default_rng(1)
    for i in range(50):
        s = S.sample_subject("sampled", rng, i, pop, max_mahalanobis=2.0)
        assert s["mahalanobis"] <= 2.0 + 1e-9
        assert S.mahalanobis(s["lengths_mm"], pop.mean, pop.cov) == pytest.approx(s["mahalanobis"])


def test_cadre_subjects_cycle(pop):
    fam = anthropometry.cadre_family(pop)
    s = S.sample_subject("cadre", np.random.default_rng(0), 144, pop, fam)
    assert s["index"] == 1 and np.allclose(s["lengths_mm"], fam.lengths[1])


def test_uniform_poses_inside_limits_and_free_of_self_intersection(pop):
    lim = limits.joint_limits()
    L = pop.mean / sk.model_stature(pop.mean)
    rng = np.random.default_rng(2)
    for _ in range(20):
        p = S.sample_pose("uniform", rng, L, lim, kinematics.forward)
        assert np.all(p["angles"] >= lim.lower - 1e-12) and np.all(p["angles"] <= lim.upper + 1e-12)
        assert not S.self_intersects(kinematics.forward(L, p["angles"]))
    assert not S.self_intersects(kinematics.forward(L, np.zeros(41)))  # the rest pose is fine
    p = S.sample_pose("table6", rng, L, lim, kinematics.forward)
    assert np.all(p["angles"] >= lim.lower) and np.all(p["angles"] <= lim.upper)


def test_self_intersection_detects_crossed_legs(pop):
    L = pop.mean / sk.model_stature(pop.mean)
    P = kinematics.forward(L, np.zeros(41))
    Q = P.copy()
    Q[sk.site_index("lk")] = P[sk.site_index("rk")]  # left thigh swung onto the right one
    assert ("LUL", "RUL") in S.self_intersects(Q)


def test_segment_distance_against_brute_force():
    rng = np.random.default_rng(3)
    A, B, C, D = (rng.normal(size=(30, 3)) for _ in range(4))
    d = S._seg_seg_distance(A, B, C, D)
    t = np.linspace(0, 1, 201)
    for k in range(30):
        p = A[k] + t[:, None] * (B[k] - A[k])
        q = C[k] + t[:, None] * (D[k] - C[k])
        brute = np.min(np.linalg.norm(p[:, None] - q[None], axis=2))
        assert d[k] <= brute + 1e-9 and d[k] >= brute - 0.02


def test_camera_fit_fills_image_and_projection_convention(pop):
    L = pop.mean / sk.model_stature(pop.mean)
    P = kinematics.forward(L, np.zeros(41), S.camera_rotation(30, 10, 5))
    s, tx, ty = S.fit_camera(P, (640, 480), 32)
    uv = ScaledOrthographic(s, (tx, ty)).project(P)
    assert uv[:, 0].min() >= 32 - 1e-6 and uv[:, 0].max() <= 608 + 1e-6
    assert uv[:, 1].min() == pytest.approx(32, abs=1e-6) and uv[:, 1].max() == pytest.approx(448, abs=1e-6)
    assert uv[sk.site_index("vx"), 1] < uv[sk.site_index("la"), 1]  # head above the feet (y down)
    assert np.allclose(uv[sk.site_index("wt")], (tx, ty))


def test_parallel_marks_and_clicks():
    P = np.zeros((len(sk.SITES), 3))
    P[sk.site_index("le")] = (0, -1, 0.05)   # LUA nearly in the image plane
    P[sk.site_index("lw")] = (0, -1, 1.05)   # LLA along the optical axis
    clicked = {"ls": 0, "le": 0, "lw": 0}
    assert S.parallel_segments(P, clicked, 15.0) == ["LUA"]
    rng = np.random.default_rng(0)
    clicks, hidden = S.simulate_clicks({"wt": (0, 0), "ls": (1, 1)}, rng, 0.0, 0.9, ("wt",))
    assert "wt" in clicks and (("ls" in clicks) != ("ls" in hidden))
    clicks, _ = S.simulate_clicks({"wt": (5.0, 5.0)}, rng, 0.0, 0.0)
    assert clicks["wt"] == [5.0, 5.0]


# --- config -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("raw, key", [
    ({"trails": 3}, "trails"),
    ({"camera": {"azimuth": [0, 1]}}, "camera.azimuth"),
    ({"trials": "ten"}, "trials"),
    ({"trials": 0}, "trials"),
    ({"camera": {"elevation_deg": [30, -30]}}, "camera.elevation_deg"),
    ({"camera": {"roll_deg": [0, 500]}}, "camera.roll_deg"),
    ({"observation": {"noise_px": -1.0}}, "observation.noise_px"),
    ({"observation": {"sites": ["pv"]}}, "observation.sites"),
    ({"estimator": {"methods": ["magic"]}}, "estimator.methods"),
    ({"subjects": {"kind": "giants"}}, "subjects.kind"),
    ({"render": {"images": True}}, "render.images"),
    ({"camera": "front"}, "camera"),
    ({"trials": 2, "render": {"images": 5}}, "render.images"),
])
def test_config_errors_name_the_key(raw, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        validate(raw)


def test_shipped_configs_validate():
    from evaluation.config import REPO
    names = {p.stem for p in (REPO / "render_configs").glob("*.toml")}
    assert {"default", "quick", "paper", "noise-sweep", "mocap", "real2d"} <= names
    for n in names:  # the configs alone: a fresh clone has no ../shared (the data check is below)
        cfg = load_config(REPO / "render_configs" / f"{n}.toml", check_data=False)
        assert cfg["name"] == n


def test_shipped_configs_find_their_data(shared_dir):
    from evaluation.config import REPO
    for p in (REPO / "render_configs").glob("*.toml"):
        load_config(p)


@pytest.mark.parametrize("name, needs", [("mocap", "cmu_bvh_3dsmax"), ("real2d", "joints.mat"),
                                         ("bench", "cmu_diverse")])
def test_config_without_its_data_says_what_to_fetch(tmp_path, name, needs):
    import tomllib
    from evaluation.config import REPO
    raw = tomllib.loads((REPO / "render_configs" / f"{name}.toml").read_text()) | {"data_dir": str(tmp_path)}
    with pytest.raises(ConfigError, match="render_configs/README.md") as e:
        validate(raw, name)
    assert needs in str(e.value) and str(tmp_path) in str(e.value)
    validate(raw, name, check_data=False)


def test_bad_toml_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("trials = [")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(p)


# --- BVH ----------------------------------------------------------------------------------------------------------
BVH = textwrap.dedent("""\
    HIERARCHY
    ROOT Hips
    {
      OFFSET 0 0 0
      CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
      JOINT Knee
      {
        OFFSET 0 -2 0
        CHANNELS 3 Zrotation Yrotation Xrotation
        End Site
        {
          OFFSET 0 -3 0
        }
      }
    }
    MOTION
    Frames: 2
    Frame Time: 0.01
    1 2 3 0 0 0 0 0 0
    0 0 0 90 0 0 0 0 90
    """)


def test_bvh_parser_and_forward_kinematics(tmp_path):
    from evaluation.bvh import global_positions, read_bvh
    f = tmp_path / "t.bvh"
    f.write_text(BVH)
    b = read_bvh(f)
    assert [j.name for j in b.joints] == ["Hips", "Knee", "Knee_end"]
    P = global_positions(b)
    assert np.allclose(P[0], [[1, 2, 3], [1, 0, 3], [1, -3, 3]])
    # frame 1: hips rotated 90 deg about Z: the knee offset (0,-2,0) -> (2,0,0); knee X 90 deg: (0,-3,0) -> (0,0,-3)
    assert np.allclose(P[1, 1], [2, 0, 0])
    assert np.allclose(P[1, 2], [2, 0, 0] + np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]) @ [0, 0, -3])


def test_mocap_retarget_on_real_clip(shared_dir):
    from evaluation.bvh import bone_directions, read_bvh, retarget
    b = read_bvh(shared_dir / "mocap" / "cmu_bvh_3dsmax" / "02_02.bvh")
    segs, D = bone_directions(b, [0])
    pop = anthropometry.load_population("ansur2")
    L = pop.mean / sk.model_stature(pop.mean)
    lim = limits.joint_limits()
    a, R, rms = retarget(segs, D[0], L, lim, kinematics.forward)
    assert np.all(a >= lim.lower - 1e-9) and np.all(a <= lim.upper + 1e-9)
    assert rms < 15.0


# --- failures ------------------------------------------------------------------------------------------------------
def test_failed_estimate_is_recorded_not_dropped(tmp_path, monkeypatch):
    from evaluation import trial
    from evaluation.config import validate
    from evaluation.runner import summarize_rows

    def broken(obs, **kw):
        raise RuntimeError("solver exploded")
    monkeypatch.setattr(trial, "estimate_function", lambda: broken)
    cfg = validate({"trials": 2, "estimator": {"methods": ["paper"]}})
    ctx = trial.Context(cfg)
    rows = [trial.run_trial(cfg, i, ctx) for i in range(2)]
    s = summarize_rows(rows, ["paper"])["paper"]
    assert s["failed"] == 2 and s["answered"] == 0
    assert "RuntimeError: solver exploded" in s["failures"]


def test_plausibility_reference_is_the_population_not_the_cadre():
    """real2d's plausibility test: population draws pass at about the stated coverage; the cadre spread would not."""
    pop = anthropometry.load_population("ansur2")
    fam = anthropometry.cadre_family(pop)
    cover = anthropometry.covering_set(fam).names
    ref = M.RatioReference(cover, pop, 0.99, n=4000)
    assert 0.93 <= ref.coverage <= 1.0
    assert ref.plausible([M.ratio_value(n, pop.mean) for n in cover])
    L = np.array([M.ratio_values(n, fam.lengths) for n in cover]).T
    assert np.allclose(L[5], [M.ratio_value(n, fam.lengths[5]) for n in cover])
    # every cadre model lies inside the population's 95 % hyperellipsoid (7 components): all plausible at 0.99
    assert all(ref.plausible(r) for r in L)


def test_self_occlusion_back_facing_trial_against_its_geometry():
    """Seen from behind, the body hides what lies behind the torso, and nothing in front of it."""
    from evaluation import samplers as S
    from evaluation import trial
    from evaluation.config import validate
    from anthropose_addon.blender.rig import _BODY_RADII
    view = {"elevation_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]}
    back = validate({"trials": 1, "poses": {"kind": "rest"}, "camera": {"azimuth_deg": [180.0, 180.0], **view},
                     "observation": {"self_occlusion": True, "noise_px": 0.0}})
    ctx = trial.Context(back)
    t = trial.make_trial(back, 0, ctx)
    P, L = t["sites"], t["lengths"]
    # the trial itself: the eyes face away, behind the head; hidden sites are not clicked
    assert {"ly", "ry"} <= set(t["hidden"])
    assert not set(t["hidden"]) & set(t["observation"]["landmarks"])
    front = validate({**{k: back[k] for k in ("trials",)}, "poses": {"kind": "rest"},
                      "camera": {"azimuth_deg": [0.0, 0.0], **view}, "observation": {"self_occlusion": True}})
    assert not {"ly", "ry", "wt", "sp", "vx"} & set(trial.make_trial(front, 0, trial.Context(front))["hidden"])
    # its geometry: the camera looks along -z; put the left hand tip on the line of sight through the middle of
    # the upper torso, one hand-radius beyond the torso's surface behind it, then the same distance in front of it
    k = sk.segment_index("UT")
    mid = 0.5 * (P[sk.site_index("wt")] + P[sk.site_index("sp")])
    r_torso = max(_BODY_RADII["UT"]) * L[k]
    toward = np.array([0.0, 0.0, 1.0])
    assert t["camera"]["rotation"][2][2] < -0.99  # the body's forward axis points away from the camera
    for sign, hidden in ((-1.0, True), (1.0, False)):
        Q = P.copy()
        Q[sk.site_index("lhd")] = mid + sign * (r_torso + 0.05) * toward
        assert (S.self_occluded_sites(Q, L, ["lhd"]) == ["lhd"]) is hidden, (sign, hidden)
    # without the option nothing is hidden by the body
    plain = validate({"trials": 1, "poses": {"kind": "rest"}, "camera": {"azimuth_deg": [180.0, 180.0], **view}})
    assert trial.make_trial(plain, 0, trial.Context(plain))["hidden"] == []


_TIMING = {"solve_ms", "wall_ms", "render_s", "elapsed_s"}


def _without_timing(x):
    if isinstance(x, dict):
        return {k: _without_timing(v) for k, v in x.items() if k not in _TIMING}
    if isinstance(x, list):
        return [_without_timing(v) for v in x]
    return x


def test_dask_engine_gives_the_local_results(tmp_path):
    """The quick config on a 2-worker LocalCluster: the same trial ids and metrics as the local pool."""
    pytest.importorskip("distributed", reason="dask.distributed is not installed (pip install -r requirements.txt)")
    import json
    from evaluation.config import REPO
    from evaluation.runner import run
    cfg = load_config(REPO / "render_configs" / "quick.toml")
    cfg["render"]["images"] = 0
    cfg["render"]["panels"] = False
    cfg["resume"] = False
    out = {}
    for engine in ("local", "dask"):
        run(cfg, out=tmp_path / engine, workers=2, quiet=True, engine=engine)
        out[engine] = json.loads((tmp_path / engine / "results.json").read_text())
    a, b = out["local"]["trials"], out["dask"]["trials"]
    assert [r["trial"] for r in a] == [r["trial"] for r in b] == list(range(cfg["trials"]))
    assert all(r["methods"]["paper"]["ok"] for r in b)
    assert _without_timing(a) == _without_timing(b)
    assert _without_timing(out["local"]["summary_ci"]) == _without_timing(out["dask"]["summary_ci"])
    # one line per trial: the writer never counts a trial twice
    lines = (tmp_path / "dask" / "trials.jsonl").read_text().splitlines()
    assert sorted(json.loads(x)["trial"] for x in lines) == list(range(cfg["trials"]))


def test_sweep_config_cycles_factors_and_reports_one_table_per_factor(tmp_path):
    """render_configs/sweep.toml, shrunk to 2 levels per factor and 16 trials: each trial runs under its own
    levels, and the report has one table per factor."""
    import json
    from evaluation import trial
    from evaluation.config import REPO
    from evaluation.runner import run
    cfg = load_config(REPO / "render_configs" / "sweep.toml")
    assert [f for f, _ in trial.sweep_factors(cfg)] == ["population", "noise_px", "click_set",
                                                         "parallel_threshold_deg"]
    assert np.prod([len(v) for _, v in trial.sweep_factors(cfg)]) >= 72
    sw = cfg["sweep"]
    sw["noise_px"] = sw["noise_px"][:2]
    sw["click_sets"] = {k: sw["click_sets"][k] for k in ("all", "coco")}
    sw["parallel_threshold_deg"] = [0.0, 30.0]
    cfg.update(trials=16, resume=False)
    cfg["render"]["panels"] = False
    cfg["estimator"].update(methods=["paper"], max_hypotheses=2)
    c5, lv5 = trial.trial_config(cfg, 5)  # digits of 5 over (2, 2, 2, 2): 1, 0, 1, 0
    assert lv5 == {"population": "ansur2-male", "noise_px": 0.5, "click_set": "coco", "parallel_threshold_deg": 0.0}
    assert c5["observation"]["sites"] == ["wt", *keypoints.format_sites("coco")] and c5["population"] == "ansur2-male"
    res = run(cfg, out=tmp_path, workers=1, quiet=True)
    rows = res["trials"]
    assert all(r["methods"]["paper"]["ok"] for r in rows)
    t5 = next(r for r in rows if r["trial"] == 5)
    assert t5["factors"] == lv5 and t5["population"] == "ansur2-male" and t5["parallel"] == []
    assert set(json.loads(json.dumps(t5))["factors"]) == set(lv5)
    coco = set(expand_sites(sw["click_sets"]["coco"]))
    assert t5["n_landmarks"] + len(t5["hidden"]) == len(coco)
    b = res["breakdowns"]
    for factor, levels in (("population", {"ansur2-female", "ansur2-male"}), ("click noise sigma (px)", {"0.5", "1"}),
                           ("click set", {"all", "coco"}), ("parallel-mark threshold (deg)", {"0", "30"})):
        assert {t["level"] for t in b[factor]} == levels, factor
        assert sum(t["trials"] for t in b[factor]) == 16
    page = (tmp_path / "report.md").read_text()
    assert "By click set" in page and "By population" in page
    assert "its SD given" not in page          # the sweep does not tell the estimator its noise


def test_median_intervals_are_reproducible_and_the_exact_form_matches_the_resampled_one():
    from evaluation import report as R
    v = np.random.default_rng(3).gamma(2.0, 2.0, 2001)
    a, b = R.median_ci(v), R.median_ci(v)
    assert a == b and a["lo"] < a["median"] < a["hi"] and a["n"] == 2001
    lo, hi = R._exact_median_interval(v, 0.95)
    width = a["hi"] - a["lo"]
    assert abs(lo - a["lo"]) < 0.15 * width and abs(hi - a["hi"]) < 0.15 * width
    assert R.median_ci([1.0, None, float("nan")])["lo"] is None


def test_dask_engine_retries_a_trial_whose_worker_died(tmp_path):
    """A worker process that dies mid-trial: the trial is re-run on a fresh worker and recorded once."""
    pytest.importorskip("distributed", reason="dask.distributed is not installed (pip install -r requirements.txt)")
    import cloudpickle

    import dask_helpers
    from evaluation.dask_engine import DaskRun
    cloudpickle.register_pickle_by_value(dask_helpers)  # the workers need not find tests/ on their path
    cfg = validate({"trials": 4})
    cfg["_marker_dir"] = str(tmp_path)
    got = []
    run = DaskRun(cfg, range(4), got.append, workers=2, quiet=True, fn=dask_helpers.die_once)
    try:
        run.wait()
    finally:
        run.close()
    assert (tmp_path / "died-1").exists()  # the worker really died on trial 1
    assert sorted(r["trial"] for r in got) == [0, 1, 2, 3]
    assert all("methods" in r and "generation_error" not in r for r in got), got


def test_paper_config_report_puts_tables_5_and_6_beside_ours(tmp_path):
    from evaluation import report as R
    from evaluation.config import REPO
    from evaluation.runner import run
    cfg = load_config(REPO / "render_configs" / "paper.toml")
    cfg.update(trials=2, resume=False)
    cfg["render"].update(images=0, panels=False)
    cfg["estimator"].update(methods=["paper"], max_hypotheses=2)
    res = run(cfg, out=tmp_path, workers=1, quiet=True)
    md = (tmp_path / "report.md").read_text()
    assert "Table 5 beside ours" in md and "Table 6 beside ours" in md
    t0 = res["trials"][0]["methods"]["paper"]["top1"]
    for name, pe in R.PAPER_TABLE5_PE.items():
        assert f"| {name} | {pe:.2f} | {t0['ratio_pe_each'][name]:.2f} |" in md, name
    assert f"| la | {R.PAPER_TABLE6_PE['la']:.2f} | {t0['joint_pe']['la']:.2f} |" in md
    html = (tmp_path / "report.html").read_text()
    assert "<code>poses.kind = &quot;table6&quot;</code>" in html


def test_a_report_of_edited_code_says_so(tmp_path, monkeypatch):
    """The version line names the commit, and says when the code that makes the figures was edited since."""
    import shutil
    import subprocess
    from evaluation import report
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    (tmp_path / "evaluation").mkdir()
    (tmp_path / "pyproject.toml").write_text('[project]\nversion = "9.9"\n')
    (tmp_path / "evaluation" / "x.py").write_text("a = 1\n")
    (tmp_path / "notes.md").write_text("x\n")
    git = ["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t"]
    for args in (["init", "-q"], ["add", "-A"], ["commit", "-qm", "x"]):
        subprocess.run(git + args, check=True, capture_output=True)
    monkeypatch.setattr(report, "REPO", tmp_path)
    clean = report.package_version()
    assert clean["git"] and "git_dirty" not in clean
    assert report.version_text(clean).startswith(f"anthropose 9.9 (git {clean['git']}), ")   # Blender if imported
    (tmp_path / "notes.md").write_text("edited docs do not change a figure\n")
    assert "git_dirty" not in report.package_version()
    (tmp_path / "evaluation" / "x.py").write_text("a = 2\n")
    dirty = report.package_version()
    assert dirty["git_dirty"] is True
    assert f"(git {dirty['git']} with uncommitted changes)" in report.version_text(dirty)


def test_a_synthetic_trial_says_its_click_noise_when_told_to():
    """``[observation] give_click_sd``: the observation carries the noise's SD as ``click_sd_px`` (make eval's clicks
    are 1 px off and say so); without it, or without noise, it says nothing and the estimator fits clicks of
    unknown precision."""
    from evaluation import trial
    from evaluation.config import REPO
    base = {"trials": 1, "poses": {"kind": "rest"}}
    said = validate({**base, "observation": {"noise_px": 1.0, "give_click_sd": True}})
    assert trial.make_trial(said, 0, trial.Context(said))["observation"]["click_sd_px"] == 1.0
    for obs in ({"noise_px": 1.0}, {"noise_px": 0.0, "give_click_sd": True}):
        cfg = validate({**base, "observation": obs})
        assert "click_sd_px" not in trial.make_trial(cfg, 0, trial.Context(cfg))["observation"]
    assert load_config(REPO / "render_configs" / "default.toml", check_data=False)["observation"]["give_click_sd"]


def test_make_evals_report_says_the_estimator_was_told_the_noise(tmp_path):
    """The figures depend on it (docs/solver.md, "how precise the clicks are"): the report's head says so."""
    from evaluation.config import REPO
    from evaluation.runner import run
    cfg = load_config(REPO / "render_configs" / "default.toml")
    cfg.update(trials=2, resume=False)
    cfg["render"].update(images=0, panels=False)
    cfg["estimator"].update(methods=["paper"], max_hypotheses=2)
    run(cfg, out=tmp_path, workers=1, quiet=True)
    assert "noise 1.0 px (its SD given in the observation)," in (tmp_path / "report.md").read_text()
