"""The rig follows a dragged landmark (Place Landmarks driven with fake events), and a flip re-solves warm
keeping every earlier flip; the operators' results are the API's (``estimate(..., warm_start=...)``)."""

from __future__ import annotations

import json
import statistics
import types

import numpy as np
import pytest

from test_addon import H, W, FakeEvent, _driver, sub, synthetic_observation, write_png

pytestmark = pytest.mark.blender

DRAGGED = "lw"                   # the left wrist: the tail of forearm.L, the head of hand.L
ARM = ("ls", "le", "lw", "lhd")  # the dragged limb: the sites allowed to move with it
MOVES = ((4.0, 3.0), (8.0, 5.0), (11.0, 9.0), (14.0, 12.0))  # photo pixels from where lw was clicked
FOLLOW_PX = 3.0                  # the bone end is this close to the dragged landmark after every move
# ... while the mouse moves, each live update a few LM iterations from the last pose (3.6 px at the 18 px move on
# a SkylakeX OpenBLAS kernel, under 3 elsewhere); on release the full re-solve is held to FOLLOW_PX
LIVE_FOLLOW_PX = 4.0
STILL_PX = 3.0                   # every site off the dragged limb moves less than this


class CameraView:
    """A region_data looking through the scene camera, as a viewport in camera view does (the camera moves
    with every re-pose; the photo, the camera's background, stays put in the region)."""

    view_perspective = "CAMERA"

    def __init__(self, scene):
        self.scene = scene

    @property
    def perspective_matrix(self):
        import bpy
        cam = self.scene.camera
        dg = bpy.context.evaluated_depsgraph_get()
        return cam.calc_matrix_camera(dg, x=W, y=H) @ cam.matrix_world.inverted()


def camera_context():
    import bpy
    c = bpy.context
    return types.SimpleNamespace(scene=c.scene, view_layer=c.view_layer, preferences=c.preferences,
                                 window_manager=c.window_manager, area=None, workspace=None, window=None,
                                 region=types.SimpleNamespace(width=W, height=H), region_data=CameraView(c.scene))


@pytest.fixture
def ext(addon, extension_zip):
    """The add-on's module, installed again if an earlier test (test_addon's uninstall test) left it removed."""
    import bpy
    from conftest import PKG, install
    mod = addon if PKG in bpy.context.preferences.addons else install(extension_zip)
    bpy.ops.wm.read_homefile(use_empty=True)
    return mod


@pytest.fixture
def estimated(ext, tmp_path):
    """A photo, the synthetic person's 22 landmarks, an estimate on the rig."""
    import bpy
    write_png(tmp_path / "p.png")
    assert bpy.ops.anthropose.load_photo(filepath=str(tmp_path / "p.png")) == {"FINISHED"}
    _, obs = synthetic_observation()
    (tmp_path / "o.json").write_text(json.dumps(obs))
    assert bpy.ops.anthropose.import_landmarks(filepath=str(tmp_path / "o.json")) == {"FINISHED"}
    assert bpy.ops.anthropose.estimate() == {"FINISHED"}
    return bpy.context.scene.anthropose


def projected_sites(addon, settings):
    """Every site of the rig (bone heads and tails) in photo pixels through the scene camera."""
    import bpy
    rig = sub(addon, "blender.rig")
    bpy.context.view_layer.update()
    pos = rig.rig_site_positions(settings.rig)
    names = sorted(pos)
    px = rig.project_to_pixels([pos[s] for s in names], bpy.context.scene.camera, bpy.context.scene)
    return dict(zip(names, px))


def placement(addon):
    d = _driver(sub(addon, "blender.operators").ANTHROPOSE_OT_place_landmarks)
    ctx = camera_context()
    d.start(ctx)
    return d, ctx


def event(kind, value, uv):
    return FakeEvent(kind, value, uv[0], H - uv[1])  # photo pixels (y down) -> region (y up)


def rig_pose(obj):
    return {pb.name: np.array(pb.matrix_basis) for pb in obj.pose.bones}


def rig_sites(addon, obj):
    """World positions of the rig's sites (a pose; the bones' rest lengths may differ)."""
    import bpy
    bpy.context.view_layer.update()
    return {k: np.array(v) for k, v in sub(addon, "blender.rig").rig_site_positions(obj).items()}


def same_sites(a, b, tol=1e-5):
    return max(float(np.linalg.norm(a[k] - b[k])) for k in a) < tol


def test_drag_rig_follows_landmark(estimated, ext, monkeypatch, capsys):
    addon = ext
    import bpy
    ops_mod = sub(addon, "blender.operators")
    api = sub(addon, "blender.state")
    estimate = __import__(f"{addon.__name__}.estimator.api", fromlist=["estimate"]).estimate
    pushes = []
    real_push = ops_mod.push_undo
    monkeypatch.setattr(ops_mod, "push_undo", lambda msg: (pushes.append(msg), real_push(msg)))
    s = estimated
    lm = sub(addon, "blender.props").landmark(s, DRAGGED)
    start = np.array([lm.x, lm.y])
    before = projected_sites(addon, s)
    hyp0 = api.current_hypothesis(s)
    n_objects = len(bpy.data.objects)
    bpy.ops.ed.undo_push(message="estimated")
    pose0 = rig_pose(s.rig)

    d, ctx = placement(addon)
    assert d.modal(ctx, event("LEFTMOUSE", "PRESS", start + 0.5)) == {"RUNNING_MODAL"}
    assert d._live is not None, "an estimate is on the rig: the drag follows it"
    observations = []
    for k, mv in enumerate(MOVES):
        xy = start + mv
        assert d.modal(ctx, event("MOUSEMOVE", "NOTHING", xy)) == {"RUNNING_MODAL"}
        assert np.allclose([lm.x, lm.y], xy, atol=0.6)
        assert d._live.refused is None, d._live.refused
        observations.append(api.observation_from_settings(s))
        now = projected_sites(addon, s)
        err = float(np.hypot(*(now[DRAGGED] - [lm.x, lm.y])))
        assert err < LIVE_FOLLOW_PX, f"move {k}: forearm.L's tail is {err:.1f} px from the dragged landmark"
        still = {x: float(np.hypot(*(now[x] - before[x]))) for x in now if x not in ARM and x != "pv"}
        assert max(still.values()) < STILL_PX, f"move {k}: sites off the arm moved {still}"
        assert pushes == [], "no undo step while the mouse moves"
    live = d._live
    assert len(live.update_ms) == len(MOVES)
    assert d.modal(ctx, event("LEFTMOUSE", "RELEASE", start + MOVES[-1])) == {"RUNNING_MODAL"}
    assert d._live is None and pushes == [f"Move Landmark {DRAGGED}"], pushes  # one undo step, on release
    assert not [r for r in d.reports if r[0] == {"ERROR"}], d.reports
    assert len(bpy.data.objects) == n_objects, "the drag re-poses the existing rig: nothing new"
    after = projected_sites(addon, s)
    assert float(np.hypot(*(after[DRAGGED] - [lm.x, lm.y]))) < FOLLOW_PX

    # the operator's result is the API's: the same warm re-solves, a few iterations per move, then the full
    # re-solve on release
    live_iter = sub(addon, "blender.drag").LIVE_ITER
    h = hyp0
    for obs in observations:
        h = estimate(obs, warm_start=h, max_hypotheses=8, warm_iter=live_iter, anchor=hyp0)["hypotheses"][0]
    h = estimate(observations[-1], warm_start=h, max_hypotheses=8, anchor=hyp0)["hypotheses"][0]
    shown = api.current_hypothesis(s)
    for key in ("sites", "frames", "lengths"):
        assert np.allclose(np.array(list(shown[key].values())), np.array(list(h[key].values())), atol=1e-9), key
    rig = sub(addon, "blender.rig")
    twin = rig.build_rig("API twin", h["lengths"], s.stature, collection=bpy.context.scene.collection)
    rig.pose_rig(twin, h, s.stature)
    bpy.context.view_layer.update()
    ours, theirs = rig.rig_site_positions(s.rig), rig.rig_site_positions(twin)
    assert max(float(np.linalg.norm(np.subtract(ours[x], theirs[x]))) for x in ours) < 1e-5
    bpy.data.objects.remove(twin)

    with capsys.disabled():
        print(f"\nBlender drag: {len(live.update_ms)} mouse moves, estimate + re-pose median "
              f"{statistics.median(live.update_ms):.1f} ms ({', '.join(f'{t:.0f}' for t in live.update_ms)} ms)")

    # one undo step brings back the landmark and the pose from before the drag
    if not bpy.ops.ed.undo.poll():
        pytest.skip("undo cannot be driven in this headless bpy module (ed.undo does not poll)")
    assert bpy.ops.ed.undo() == {"FINISHED"}
    s = bpy.context.scene.anthropose
    lm = sub(addon, "blender.props").landmark(s, DRAGGED)
    assert np.allclose([lm.x, lm.y], start, atol=1e-4)
    pose = rig_pose(s.rig)
    assert all(np.allclose(pose0[b], pose[b], atol=1e-6) for b in pose0)


def test_drag_out_of_reach_keeps_last_good_pose(estimated, ext, monkeypatch):
    """A drag the rig cannot follow: the last good pose stays, a message says why, nothing is lost;
    Backspace brings the landmark, the estimate and the pose from before the drag back."""
    addon = ext
    import bpy
    api = sub(addon, "blender.state")
    s = estimated
    lm = sub(addon, "blender.props").landmark(s, DRAGGED)
    start = np.array([lm.x, lm.y])
    est0 = s.estimate_json
    pose0 = rig_sites(addon, s.rig)
    d, ctx = placement(addon)
    d.modal(ctx, event("LEFTMOUSE", "PRESS", start))
    d.modal(ctx, event("MOUSEMOVE", "NOTHING", start + (3.0, 2.0)))
    assert d._live.refused is None
    good, good_hyp = rig_sites(addon, s.rig), d._live.hyp
    far = start + (250.0, -150.0)   # far beyond the arm's reach
    d.modal(ctx, event("MOUSEMOVE", "NOTHING", far))
    assert d._live.refused and "cannot follow" in d._live.refused
    assert "cannot follow" in d.header                      # the status bar says so
    assert same_sites(good, rig_sites(addon, s.rig)), "the last good pose stays"
    # the estimator failing outright: the same, never a traceback
    monkeypatch.setattr(api, "run_estimator", lambda *a, **k: (_ for _ in ()).throw(api.UserError("boom")))
    d.modal(ctx, event("MOUSEMOVE", "NOTHING", far + 5.0))
    assert "boom" in d._live.refused
    monkeypatch.undo()
    d.modal(ctx, event("LEFTMOUSE", "RELEASE", far + 5.0))
    assert np.allclose([lm.x, lm.y], far + 5.0, atol=0.6), "the landmark goes where the artist put it"
    assert any(k == {"WARNING"} and "cannot follow" in m for k, m in d.reports), d.reports
    assert not [r for r in d.reports if r[0] == {"ERROR"}], d.reports
    assert api.current_hypothesis(s)["sites"] == good_hyp["sites"], "the last good re-solve is kept"
    # applied in full on release (the bones sized to it too; while dragging only posed): the same pose within 1 cm
    assert same_sites(good, rig_sites(addon, s.rig), tol=0.01)
    assert bpy.context.window_manager.anthropose_ui.last_drag.startswith(DRAGGED)
    d.modal(ctx, FakeEvent("BACK_SPACE"))
    assert np.allclose([lm.x, lm.y], start, atol=1e-4) and s.estimate_json == est0
    assert same_sites(pose0, rig_sites(addon, s.rig))
    assert d.modal(ctx, FakeEvent("RET")) == {"FINISHED"}


def test_drag_without_estimate_moves_landmark_only(ext, tmp_path):
    addon = ext
    import bpy
    write_png(tmp_path / "p.png")
    bpy.ops.anthropose.load_photo(filepath=str(tmp_path / "p.png"))
    _, obs = synthetic_observation()
    (tmp_path / "o.json").write_text(json.dumps(obs))
    bpy.ops.anthropose.import_landmarks(filepath=str(tmp_path / "o.json"))
    s = bpy.context.scene.anthropose
    lm = sub(addon, "blender.props").landmark(s, DRAGGED)
    start = np.array([lm.x, lm.y])
    d, ctx = placement(addon)
    d.modal(ctx, event("LEFTMOUSE", "PRESS", start))
    assert d._live is None
    d.modal(ctx, event("MOUSEMOVE", "NOTHING", start + 6.0))
    d.modal(ctx, event("LEFTMOUSE", "RELEASE", start + 6.0))
    assert np.allclose([lm.x, lm.y], start + 6.0, atol=0.6) and s.rig is None and not d.reports


def test_flip_keeps_previous_flip_and_matches_api(estimated, ext):
    addon = ext
    import bpy
    api = sub(addon, "blender.state")
    estimate = __import__(f"{addon.__name__}.estimator.api", fromlist=["estimate"]).estimate
    seg = sub(addon, "blender.props").segment
    s = estimated
    h0 = api.current_hypothesis(s)
    want = {g: "away" if h0["depth"][g] == "toward" else "toward" for g in ("LLA", "RLA")}
    assert all(h0["depth"][g] for g in want), "both forearms out of the image plane"
    assert bpy.ops.anthropose.flip_segment(segment="LLA") == {"FINISHED"}
    h1 = api.current_hypothesis(s)
    assert h1["depth"]["LLA"] == want["LLA"] and seg(s, "LLA").depth == want["LLA"]
    # the flipped pose first, then the earlier alternatives that lie as forced (the clicks did not change)
    hyps = json.loads(s.estimate_json)["hypotheses"]
    assert [h["rank"] for h in hyps] == list(range(len(hyps))) and len(hyps) == len(s.hypotheses)
    assert all(h["depth"]["LLA"] == want["LLA"] for h in hyps)
    # the API, called directly with the same input, gives the same pose
    obs1 = api.observation_from_settings(s)
    direct1 = estimate(obs1, warm_start=h0, max_hypotheses=8)["hypotheses"][0]
    assert np.allclose(np.array(list(h1["sites"].values())), np.array(list(direct1["sites"].values())), atol=1e-9)
    assert bpy.ops.anthropose.flip_segment(segment="RLA") == {"FINISHED"}
    h2 = api.current_hypothesis(s)
    assert {g: h2["depth"][g] for g in want} == want, "the second flip kept the first"
    assert {g: seg(s, g).depth for g in want} == want
    assert all(h["depth"][g] == want[g] for h in json.loads(s.estimate_json)["hypotheses"] for g in want)
    direct2 = estimate(api.observation_from_settings(s), warm_start=h1, max_hypotheses=8)["hypotheses"][0]
    assert np.allclose(np.array(list(h2["sites"].values())), np.array(list(direct2["sites"].values())), atol=1e-9)
    # and the rig shows it: the forearms' far ends on the forced sides of their elbows (Blender -Y: toward)
    bpy.context.view_layer.update()
    pos = sub(addon, "blender.rig").rig_site_positions(s.rig)
    for g, (e, w) in {"LLA": ("le", "lw"), "RLA": ("re", "rw")}.items():
        toward = pos[w][1] < pos[e][1]
        assert toward == (want[g] == "toward"), g


def test_a_flip_that_misses_the_clicks_searches_from_scratch(ext, tmp_path, monkeypatch):
    """Synthetic seed 16 (tests/test_estimator.py's generator; its 22 clicks in data/), its right forearm flipped.
    With the numpy of Python 3.11 the flip from the pose on the rig ends 9 px RMS from the clicks and the search
    from scratch with the sign forced fits them at 1.4 px (the numpy tier's test).  The fit's path depends on the
    last bits of the arithmetic (bpy 5.1's numpy: the warm flip ends 3.0 px off, under solver.RESCUE_RMS_PX), so
    here the threshold is 2 px, which every tier's warm flip misses: the operator must keep the cheaper of the
    warm answer and the search's, as the API does."""
    addon = ext
    import bpy
    from pathlib import Path
    state = sub(addon, "blender.state")
    solver = sub(addon, "estimator.solver")
    estimate = __import__(f"{addon.__name__}.estimator.api", fromlist=["estimate"]).estimate
    obs = json.loads((Path(__file__).parent / "data" / "flip_out_of_reach.json").read_text())
    write_png(tmp_path / "p.png", obs["image"]["width"], obs["image"]["height"])
    assert bpy.ops.anthropose.load_photo(filepath=str(tmp_path / "p.png")) == {"FINISHED"}
    (tmp_path / "o.json").write_text(json.dumps(obs))
    assert bpy.ops.anthropose.import_landmarks(filepath=str(tmp_path / "o.json")) == {"FINISHED"}
    assert bpy.ops.anthropose.estimate() == {"FINISHED"}
    s = bpy.context.scene.anthropose
    h0 = state.current_hypothesis(s)
    want = "away" if h0["depth"]["RLA"] == "toward" else "toward"
    forced = state.observation_from_settings(s)
    forced.setdefault("depth", {})["RLA"] = want
    monkeypatch.setattr(solver, "RESCUE_RMS_PX", 0)                      # the warm re-solve alone
    warm = estimate(forced, warm_start=h0, max_hypotheses=8)["hypotheses"][0]
    cold = estimate(forced, max_hypotheses=8)["hypotheses"][0]           # the search from scratch
    assert warm["depth"]["RLA"] == want and cold["depth"]["RLA"] == want
    monkeypatch.setattr(solver, "RESCUE_RMS_PX", 2.0)
    assert warm["rms_px"] > solver.RESCUE_RMS_PX, warm["rms_px"]
    assert bpy.ops.anthropose.flip_segment(segment="RLA") == {"FINISHED"}
    h1 = state.current_hypothesis(s)
    better = cold if cold["cost"] < warm["cost"] else warm
    sites = lambda h: np.array(list(h["sites"].values()))
    assert h1["depth"]["RLA"] == want and np.allclose(sites(h1), sites(better), atol=1e-9), (
        h1["rms_px"], warm["rms_px"], cold["rms_px"])
    direct = estimate(state.observation_from_settings(s), warm_start=h0, max_hypotheses=8)["hypotheses"][0]
    assert np.allclose(sites(h1), sites(direct), atol=1e-9)
