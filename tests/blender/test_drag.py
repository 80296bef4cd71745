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
def estimated(empty_scene, addon, tmp_path):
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


def test_drag_rig_follows_landmark(estimated, addon, monkeypatch, capsys):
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
        assert err < FOLLOW_PX, f"move {k}: forearm.L's tail is {err:.1f} px from the dragged landmark"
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

    # the operator's result is the API's: the same warm re-solves, one per move
    h = hyp0
    for obs in observations:
        h = estimate(obs, warm_start=h, max_hypotheses=8)["hypotheses"][0]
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
