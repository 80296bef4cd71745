"""Apply to Rig in real Blender, from the built zip: the artist's own armatures (Rigify metarig and
generated rig, Mixamo-, VRM-named, a CMU BVH import) posed from a real estimate.

The oracle is the Anthropose rig the same estimate built: every mapped bone of the target must point,
in the world, where the Anthropose rig's bone for its segment points (within 2 degrees)."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from fake_estimate import fake_hypothesis, project  # noqa: E402
from helpers import CLICKED, H, W  # noqa: E402
from helpers import operator_error as _error  # noqa: E402
from helpers import sub as _sub  # noqa: E402

pytestmark = pytest.mark.blender

TOL_DEG = 2.0

# A humanoid in the world (metres, Z up, facing -Y, its left +X), T-pose: VRM name -> (head, tail, parent)
HUMANOID = {
    "hips": ((0, 0, 1.0), (0, 0, 1.1), None),
    "spine": ((0, 0, 1.1), (0, 0.01, 1.25), "hips"),
    "chest": ((0, 0.01, 1.25), (0, 0.01, 1.38), "spine"),
    "upperChest": ((0, 0.01, 1.38), (0, 0, 1.48), "chest"),
    "neck": ((0, 0, 1.48), (0, -0.01, 1.58), "upperChest"),
    "head": ((0, -0.01, 1.58), (0, -0.01, 1.8), "neck"),
    "leftShoulder": ((0.03, 0, 1.45), (0.17, 0.01, 1.45), "upperChest"),
    "leftUpperArm": ((0.17, 0.01, 1.45), (0.45, 0.02, 1.45), "leftShoulder"),
    "leftLowerArm": ((0.45, 0.02, 1.45), (0.70, 0.0, 1.45), "leftUpperArm"),
    "leftHand": ((0.70, 0.0, 1.45), (0.80, 0.0, 1.45), "leftLowerArm"),
    "leftUpperLeg": ((0.09, 0, 0.98), (0.09, -0.01, 0.53), "hips"),
    "leftLowerLeg": ((0.09, -0.01, 0.53), (0.09, 0.01, 0.1), "leftUpperLeg"),
    "leftFoot": ((0.09, 0.01, 0.1), (0.09, -0.12, 0.03), "leftLowerLeg"),
    "leftToes": ((0.09, -0.12, 0.03), (0.09, -0.18, 0.03), "leftFoot"),
}
for _k, (_h, _t, _p) in list(HUMANOID.items()):
    if _k.startswith("left"):
        HUMANOID["right" + _k[4:]] = ((-_h[0], _h[1], _h[2]), (-_t[0], _t[1], _t[2]),
                                      ("right" + _p[4:]) if _p.startswith("left") else _p)


def build_armature(name, bones, a_pose=False, to_local=None, seed=0):
    """An armature with ``bones`` = {bone name: VRM name}, random rolls; ``to_local`` maps world -> armature."""
    import bpy
    from mathutils import Matrix, Vector
    rng = np.random.default_rng(seed)
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    inv = {v: k for k, v in bones.items()}
    down = Matrix.Rotation(math.radians(40), 3, "Y")
    for vrm, (h, t, _) in HUMANOID.items():
        h, t = Vector(h), Vector(t)
        if a_pose and ("Arm" in vrm or "Hand" in vrm):  # arms 40 degrees down about each shoulder
            sh = Vector(HUMANOID["leftUpperArm" if vrm.startswith("left") else "rightUpperArm"][0])
            rot = down if vrm.startswith("left") else down.transposed()
            h, t = sh + rot @ (h - sh), sh + rot @ (t - sh)
        eb = arm.edit_bones.new(inv[vrm])
        eb.head, eb.tail = (to_local(h), to_local(t)) if to_local else (h, t)
        eb.roll = float(rng.uniform(-math.pi, math.pi))
    for vrm, (_, _, p) in HUMANOID.items():
        if p is not None:
            arm.edit_bones[inv[vrm]].parent = arm.edit_bones[inv[p]]
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def mixamo_armature():
    """Named like a Mixamo FBX import: Y-up armature in centimetres, object rotated 90 degrees and scaled 0.01."""
    from mathutils import Vector
    names = {"Hips": "hips", "Spine": "spine", "Spine1": "chest", "Spine2": "upperChest", "Neck": "neck",
             "Head": "head"}
    for side, s in (("Left", "left"), ("Right", "right")):
        names.update({f"{side}Shoulder": f"{s}Shoulder", f"{side}Arm": f"{s}UpperArm",
                      f"{side}ForeArm": f"{s}LowerArm", f"{side}Hand": f"{s}Hand", f"{side}UpLeg": f"{s}UpperLeg",
                      f"{side}Leg": f"{s}LowerLeg", f"{side}Foot": f"{s}Foot", f"{side}ToeBase": f"{s}Toes"})
    names = {f"mixamorig:{k}": v for k, v in names.items()}
    obj = build_armature("Mixamo Character", names, to_local=lambda p: Vector((p.x, p.z, -p.y)) * 100.0, seed=1)
    obj.rotation_euler = (math.pi / 2, 0, 0)
    obj.scale = (0.01, 0.01, 0.01)
    obj.location = (2.0, 0.5, 0.0)
    return obj


def vrm_armature():
    """VRoid-exporter names (J_Bip_*), an A-pose, turned 30 degrees and moved."""
    names = {"J_Bip_C_Hips": "hips", "J_Bip_C_Spine": "spine", "J_Bip_C_Chest": "chest",
             "J_Bip_C_UpperChest": "upperChest", "J_Bip_C_Neck": "neck", "J_Bip_C_Head": "head"}
    for side, s in (("L", "left"), ("R", "right")):
        names.update({f"J_Bip_{side}_Shoulder": f"{s}Shoulder", f"J_Bip_{side}_UpperArm": f"{s}UpperArm",
                      f"J_Bip_{side}_LowerArm": f"{s}LowerArm", f"J_Bip_{side}_Hand": f"{s}Hand",
                      f"J_Bip_{side}_UpperLeg": f"{s}UpperLeg", f"J_Bip_{side}_LowerLeg": f"{s}LowerLeg",
                      f"J_Bip_{side}_Foot": f"{s}Foot", f"J_Bip_{side}_ToeBase": f"{s}Toes"})
    obj = build_armature("VRM Avatar", names, a_pose=True, seed=2)
    obj.rotation_euler = (0, 0, math.radians(30))
    obj.location = (-1.5, 1.0, 0.2)
    obj.scale = (1.2, 1.2, 1.2)
    return obj


def synthetic_observation():
    h = fake_hypothesis(scale=380.0, translation=(330.0, 250.0))
    lms = {s: list(project(h, s)) for s in CLICKED}
    return {"format": "anthropose.observation/1", "image": {"width": W, "height": H},
            "landmarks": lms, "parallel": ["RUA", "LUL"]}


@pytest.fixture
def estimated(empty_scene, addon, tmp_path):
    """A scene with a real estimate: the skier's COCO keypoints when ../shared is there, else a
    synthetic observation (the one the add-on tests use)."""
    import bpy
    from pathlib import Path
    shared = Path(__file__).resolve().parents[3] / "shared" / "data"  # ../shared next to the clone
    if (shared / "annotations2d/coco/test_coco.json").is_file():
        from anthropose_addon.estimator.formats import landmarks_from_coco
        coco = json.loads((shared / "annotations2d/coco/test_coco.json").read_text())
        ann = next(a for a in coco["annotations"] if a["image_id"] == 785)
        obs = {"format": "anthropose.observation/1", "landmarks": landmarks_from_coco(ann["keypoints"]),
               "image": {"width": 640, "height": 425}}
    else:
        obs = synthetic_observation()
    lj = tmp_path / "obs.json"
    lj.write_text(json.dumps(obs))
    assert bpy.ops.anthropose.import_landmarks(filepath=str(lj)) == {"FINISHED"}
    assert bpy.ops.anthropose.estimate() == {"FINISHED"}
    return bpy.context.scene.anthropose


def enable_rigify():
    import addon_utils
    import bpy
    if "rigify" not in bpy.context.preferences.addons:
        addon_utils.enable("rigify", default_set=True)


def rest_snapshot(obj):
    return {b.name: (np.array(b.matrix_local), b.length) for b in obj.data.bones}


def assert_rest_unchanged(obj, snap):
    now = rest_snapshot(obj)
    assert now.keys() == snap.keys()
    for k, (M, L) in snap.items():
        assert np.allclose(now[k][0], M, atol=1e-6) and math.isclose(now[k][1], L, rel_tol=1e-6), k


def pose_snapshot(obj):
    return {pb.name: np.array(pb.matrix_basis) for pb in obj.pose.bones}


def seg_bone(rig, seg):
    """The Anthropose rig's bone of segment ``seg``: by its ``anthropose_segment`` property, else its name."""
    b = next((b for b in rig.data.bones if b.get("anthropose_segment") == seg), None)
    return b.name if b is not None else seg


def seg_dir(rig, seg):
    """World direction of a map segment on the Anthropose rig ("-LT": LT reversed)."""
    return world_dir(rig, seg_bone(rig, seg.lstrip("-"))) * (-1 if seg.startswith("-") else 1)


def world_dir(obj, bone):
    pb = obj.pose.bones[bone]
    return np.array(obj.matrix_world.to_3x3() @ (pb.tail - pb.head))


def direction_errors(addon, target, settings, preset=None):
    """Degrees between each mapped target bone and the Anthropose rig's bone of its segment (world)."""
    import bpy
    bm = _sub(addon, "blender.bone_maps")
    ui = _sub(addon, "blender.retarget_ui")
    bpy.context.view_layer.update()
    match, _ = ui.resolve_map(bpy.context, target, preset or settings.retarget.preset)
    out = {}
    for k, b in match.bones.items():
        seg = match.map.bones[k][1]
        if seg is None:
            continue
        ref = seg_dir(settings.rig, seg)
        d = world_dir(target, b)
        out[b] = math.degrees(math.acos(np.clip(d @ ref / np.linalg.norm(d) / np.linalg.norm(ref), -1, 1)))
    assert len(out) >= len(bm.REQUIRED) - 0  # every required bone was posed and checked
    return out


def apply_and_check(addon, settings, target, preset="AUTO", **kw):
    import bpy
    snap = rest_snapshot(target)
    r = bpy.ops.anthropose.apply_to_rig(target=target.name, preset=preset, **kw)
    assert r == {"FINISHED"}
    assert_rest_unchanged(target, snap)
    err = direction_errors(addon, target, settings, preset)
    assert max(err.values()) < TOL_DEG, err
    return err


# --- the rigs ----------------------------------------------------------------------------
def test_mixamo(estimated, addon):
    t = mixamo_armature()
    apply_and_check(addon, estimated, t)
    assert "Mixamo" in estimated.retarget.report, estimated.retarget.report
    # applying twice changes nothing (no twist accumulates)
    before = pose_snapshot(t)
    import bpy
    assert bpy.ops.anthropose.apply_to_rig(target=t.name, preset="mixamo") == {"FINISHED"}
    after = pose_snapshot(t)
    assert all(np.allclose(before[k], after[k], atol=1e-5) for k in before)


def test_vrm_match_proportions_and_placement(estimated, addon):
    import bpy
    t = vrm_armature()
    apply_and_check(addon, estimated, t, match_proportions=True, placement="ESTIMATE")
    assert "VRM" in estimated.retarget.report
    hyp = json.loads(estimated.estimate_json)["hypotheses"][0]
    bpy.context.view_layer.update()
    # match proportions: the arm and leg bones have the estimate's lengths at the set stature (world metres)
    for bone, seg in (("J_Bip_L_UpperArm", "LUA"), ("J_Bip_R_LowerLeg", "RLL"), ("J_Bip_L_LowerArm", "LLA")):
        got = np.linalg.norm(world_dir(t, bone))
        assert math.isclose(got, hyp["lengths"][seg] * estimated.stature, rel_tol=1e-3), bone
    # placement ESTIMATE: the upper legs' heads are centred on the Anthropose rig's pelvis centre (LT's tail)
    pv = np.array(estimated.rig.matrix_world @ estimated.rig.pose.bones[seg_bone(estimated.rig, "LT")].tail)
    mid = sum(np.array(t.matrix_world @ t.pose.bones[f"J_Bip_{x}_UpperLeg"].head) for x in "LR") / 2
    assert np.linalg.norm(mid - pv) < 1e-4
    # the hips face the way the person faces: the line between the upper legs' heads is the estimate's
    # right -> left hip line (both taken perpendicular to the hips bone)
    def perp(v, axis):
        axis = axis / np.linalg.norm(axis)
        v = v - axis * (v @ axis)
        return v / np.linalg.norm(v)
    up = world_dir(t, "J_Bip_C_Hips")
    head = lambda o, b: np.array(o.matrix_world @ o.pose.bones[b].head)  # noqa: E731
    mine = perp(head(t, "J_Bip_L_UpperLeg") - head(t, "J_Bip_R_UpperLeg"), up)
    er = estimated.rig
    want = perp(head(er, seg_bone(er, "LUL")) - head(er, seg_bone(er, "RUL")), up)
    assert math.degrees(math.acos(np.clip(mine @ want, -1, 1))) < TOL_DEG
    # the unmapped bones are listed, the rest of the object untouched
    assert json.loads(estimated.retarget.unmapped) == []
    assert np.allclose(np.array(t.location), (-1.5, 1.0, 0.2))


def test_rigify_metarig(estimated, addon):
    import bpy
    enable_rigify()
    bpy.ops.object.mode_set(mode="OBJECT") if bpy.context.object and bpy.context.object.mode != "OBJECT" else None
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.object
    meta.location = (1.0, 0.0, 0.0)
    apply_and_check(addon, estimated, meta)
    assert "Rigify (metarig)" in estimated.retarget.report
    unmapped = json.loads(estimated.retarget.unmapped)
    assert "pelvis.L" in unmapped and "upper_arm.L" not in unmapped


def test_target_in_edit_mode(estimated, addon):
    """A target left in Edit Mode is posed from its real rest pose (Pose Mode), not stale edit data."""
    import bpy
    t = vrm_armature()
    bpy.context.view_layer.objects.active = t
    bpy.ops.object.mode_set(mode="EDIT")
    apply_and_check(addon, estimated, t)
    assert t.mode == "POSE"


def test_rigify_generated_fk(estimated, addon):
    import bpy
    enable_rigify()
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    rig = bpy.data.objects["rig"]
    assert rig.pose.bones["upper_arm_parent.L"]["IK_FK"] == 0.0  # generated in IK
    apply_and_check(addon, estimated, rig)
    rep = estimated.retarget.report
    assert "Rigify (generated rig)" in rep and "to FK" in rep, rep
    for b in ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L", "thigh_parent.R"):
        assert rig.pose.bones[b]["IK_FK"] == 1.0
    check_rigify_deform(estimated, rig)
    # match proportions: the deforming limb bones take the estimate's lengths at the set stature
    assert bpy.ops.anthropose.apply_to_rig(target=rig.name, match_proportions=True) == {"FINISHED"}
    bpy.context.view_layer.update()
    hyp = json.loads(estimated.estimate_json)["hypotheses"][0]
    for defs, seg in ((("DEF-upper_arm.L", "DEF-upper_arm.L.001"), "LUA"),
                      (("DEF-shin.R", "DEF-shin.R.001"), "RLL"), (("DEF-thigh.L", "DEF-thigh.L.001"), "LUL"),
                      (("DEF-forearm.R", "DEF-forearm.R.001"), "RLA")):
        got = sum(np.linalg.norm(world_dir(rig, d)) for d in defs)
        assert math.isclose(got, hyp["lengths"][seg] * estimated.stature, rel_tol=0.01), seg


def check_rigify_deform(settings, rig):
    """What deforms the mesh follows: the DEF- bones (copying Rigify's tweak and ORG- bones) point
    along the segments, and none is stretched (the torso stays in one piece)."""
    import bpy
    bpy.context.view_layer.update()
    orgs = {"DEF-spine": "-LT", "DEF-spine.001": "UT", "DEF-spine.002": "UT", "DEF-spine.003": "UT",
            "DEF-spine.006": "HD"}
    for side in "LR":
        orgs.update({f"DEF-shoulder.{side}": f"{side}C", f"DEF-upper_arm.{side}": f"{side}UA",
                     f"DEF-upper_arm.{side}.001": f"{side}UA", f"DEF-forearm.{side}": f"{side}LA",
                     f"DEF-forearm.{side}.001": f"{side}LA", f"DEF-hand.{side}": f"{side}HD",
                     f"DEF-thigh.{side}": f"{side}UL", f"DEF-thigh.{side}.001": f"{side}UL",
                     f"DEF-shin.{side}": f"{side}LL", f"DEF-shin.{side}.001": f"{side}LL",
                     f"DEF-foot.{side}": f"{side}F"})
    for org, seg in orgs.items():
        ref = seg_dir(settings.rig, seg)
        d = world_dir(rig, org)
        ang = math.degrees(math.acos(np.clip(d @ ref / np.linalg.norm(d) / np.linalg.norm(ref), -1, 1)))
        assert ang < TOL_DEG, (org, ang)
    for b in rig.data.bones:
        if b.name.startswith("DEF-"):
            got = np.linalg.norm(world_dir(rig, b.name))
            assert math.isclose(got, b.length * rig.matrix_world.to_scale()[0], rel_tol=0.02), b.name


def test_cmu_bvh(estimated, addon, shared_dir):
    import bpy
    clip = shared_dir / "mocap/cmu_bvh_3dsmax/02_02.bvh"
    if not clip.is_file():
        pytest.skip(f"{clip} is not present")
    assert bpy.ops.import_anim.bvh(filepath=str(clip)) == {"FINISHED"}
    t = bpy.context.object
    assert t.animation_data is not None and t.animation_data.action is not None  # an animated skeleton
    frame = bpy.context.scene.frame_current
    apply_and_check(addon, estimated, t, keyframe=True)
    assert "CMU BVH" in estimated.retarget.report
    # keyed: the pose survives re-evaluating the animation on this frame
    bpy.context.scene.frame_set(frame + 5)
    bpy.context.scene.frame_set(frame)
    err = direction_errors(addon, t, estimated)
    assert max(err.values()) < TOL_DEG, err


def test_own_rig_by_custom_property(estimated, addon):
    """The own-rig preset finds bones by bone["anthropose_segment"], whatever they are called."""
    import bpy
    rig = _sub(addon, "blender.rig")
    hyp = json.loads(estimated.estimate_json)["hypotheses"][0]
    t = rig.build_rig("Renamed", hyp["lengths"], 1.5, collection=bpy.context.scene.collection)
    for b in list(t.data.bones):
        b["anthropose_segment"] = b.get("anthropose_segment", b.name)  # set by the rig builder after issue 10
        b.name = f"bone_{b['anthropose_segment'].lower()}"
    t.location = (0.0, 2.0, 0.0)
    apply_and_check(addon, estimated, t)
    assert "Anthropose rig" in estimated.retarget.report


# --- undo, save/reload, map files ------------------------------------------------------------
def test_save_reload_keeps_pose(estimated, addon, tmp_path):
    import bpy
    t = mixamo_armature()
    before = pose_snapshot(t)
    assert bpy.ops.anthropose.apply_to_rig(target=t.name) == {"FINISHED"}
    posed = pose_snapshot(t)
    assert any(not np.allclose(before[k], posed[k]) for k in before)
    blend = tmp_path / "posed.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    t = bpy.data.objects["Mixamo Character"]
    again = pose_snapshot(t)
    assert all(np.allclose(posed[k], again[k], atol=1e-6) for k in posed)
    s = bpy.context.scene.anthropose
    assert s.retarget.target == t and "Mixamo" in s.retarget.report
    err = direction_errors(addon, t, s)
    assert max(err.values()) < TOL_DEG, err


def test_undo_restores_pose(estimated, addon):
    import bpy
    assert "UNDO" in bpy.types.ANTHROPOSE_OT_apply_to_rig.bl_options
    bpy.ops.ed.undo_push(message="estimated")
    t = mixamo_armature()
    bpy.ops.ed.undo_push(message="built the target")
    if not bpy.ops.ed.undo.poll():
        pytest.skip("undo cannot be driven in this headless bpy module (ed.undo does not poll)")
    # a pose of the artist's, its own undo step: undo after Apply to Rig must come back to it
    t.pose.bones["mixamorig:LeftArm"].rotation_mode = "XYZ"
    t.pose.bones["mixamorig:LeftArm"].rotation_euler = (0.3, 0.2, 0.1)
    bpy.ops.ed.undo_push(message="the artist's pose")
    before = pose_snapshot(t)
    # undo=True: push the operator's undo step as a click in the UI does (a script's call does not by default)
    assert bpy.ops.anthropose.apply_to_rig("EXEC_DEFAULT", True, target=t.name) == {"FINISHED"}
    posed = pose_snapshot(t)
    assert any(not np.allclose(before[k], posed[k]) for k in before)
    assert bpy.ops.ed.undo() == {"FINISHED"}
    t = bpy.data.objects["Mixamo Character"]  # undo reloads the data: fetch it again
    now = pose_snapshot(t)
    assert all(np.allclose(before[k], now[k], atol=1e-6) for k in before)
    assert bpy.ops.ed.redo() == {"FINISHED"}
    t = bpy.data.objects["Mixamo Character"]
    again = pose_snapshot(t)
    assert all(np.allclose(posed[k], again[k], atol=1e-6) for k in posed)


def test_save_load_map(estimated, addon, tmp_path):
    import bpy
    t = vrm_armature()
    path = tmp_path / "my_map.json"
    assert bpy.ops.anthropose.save_bone_map(filepath=str(path), target=t.name) == {"FINISHED"}
    data = json.loads(path.read_text())
    assert data["format"] == "anthropose.bone_map/1" and data["bones"]["leftUpperArm"] == "J_Bip_L_UpperArm"
    # a user's map, edited: rename the rig's bones and point the map at the new names
    for b in t.data.bones:
        b.name = b.name.replace("J_Bip_", "my_")
    data["bones"] = {k: v.replace("J_Bip_", "my_") for k, v in data["bones"].items()}
    path.write_text(json.dumps(data))
    assert bpy.ops.anthropose.load_bone_map(filepath=str(path)) == {"FINISHED"}
    assert estimated.retarget.preset == "CUSTOM"
    apply_and_check(addon, estimated, t, preset="CUSTOM")


# --- bad input -------------------------------------------------------------------------------
def test_bad_input(empty_scene, addon, tmp_path):
    import bpy
    ops = bpy.ops.anthropose
    t = mixamo_armature()
    snap = pose_snapshot(t)
    assert "no estimate yet" in _error(ops.apply_to_rig, target=t.name)
    # now with an estimate
    lj = tmp_path / "obs.json"
    lj.write_text(json.dumps(synthetic_observation()))
    assert ops.import_landmarks(filepath=str(lj)) == {"FINISHED"}
    assert ops.estimate() == {"FINISHED"}
    bpy.ops.mesh.primitive_cube_add()
    assert "not an armature" in _error(ops.apply_to_rig, target="Cube")
    assert "no object named" in _error(ops.apply_to_rig, target="Nobody")
    # a rig the chosen preset does not fit: the required bones are named
    msg = _error(ops.apply_to_rig, target=t.name, preset="vrm")
    assert "required" in msg and "hips" in msg, msg
    # a map file missing a required bone
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "anthropose.bone_map/1", "bones": {"hips": "mixamorig:Hips"}}))
    assert "required bone" in _error(ops.load_bone_map, filepath=str(bad))
    bad.write_text("{not json")
    assert "not valid JSON" in _error(ops.load_bone_map, filepath=str(bad))
    bad.write_text(" " * 4_000_001 + "{}")  # the import size limit, checked before reading
    assert "MB" in _error(ops.load_bone_map, filepath=str(bad))
    # saving onto a folder: an error report, nothing written
    assert "is a folder" in _error(ops.save_bone_map, filepath=str(tmp_path), target=t.name)
    assert "no map is loaded" in _error(ops.apply_to_rig, target=t.name, preset="CUSTOM")
    now = pose_snapshot(t)
    assert all(np.allclose(snap[k], now[k]) for k in snap)  # the target never changed


def test_panel_draws(estimated, addon):
    """The panel section draws with the last run's report and its unmapped bones."""
    import types

    import bpy
    from test_addon import Recorder
    enable_rigify()
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.object
    estimated.retarget.target = meta
    assert bpy.ops.anthropose.apply_to_rig() == {"FINISHED"}  # the panel's target
    unmapped = json.loads(estimated.retarget.unmapped)
    assert len(unmapped) > 20
    ui = _sub(addon, "blender.retarget_ui")
    log = []
    ui.ANTHROPOSE_PT_retarget.draw(types.SimpleNamespace(layout=Recorder(log)), bpy.context)
    assert any(k == "operator" and a[0] == "anthropose.apply_to_rig" for k, a, _ in log)
    labels = [kw.get("text") for k, _, kw in log if k == "label"]
    assert unmapped[0] in labels and any(t and t.startswith("... and") for t in labels)



def test_skier_flow_rigify(empty_scene, addon, shared_dir, tmp_path):
    """The artist's flow from the built zip: load the photo, import its COCO keypoints, estimate, then
    pose a generated Rigify character (FK, keyed) from it."""
    import bpy
    from anthropose_addon.estimator.formats import landmarks_from_coco
    img = shared_dir / "annotations2d/coco/images/000000000785.jpg"
    coco = json.loads((shared_dir / "annotations2d/coco/test_coco.json").read_text())
    ann = next(a for a in coco["annotations"] if a["image_id"] == 785)
    lj = tmp_path / "skier.json"
    lj.write_text(json.dumps({"format": "anthropose.observation/1", "landmarks": landmarks_from_coco(ann["keypoints"]),
                              "image": {"width": 640, "height": 425}}))
    ops = bpy.ops.anthropose
    assert ops.load_photo(filepath=str(img)) == {"FINISHED"}
    assert ops.import_landmarks(filepath=str(lj)) == {"FINISHED"}
    assert ops.estimate() == {"FINISHED"}
    s = bpy.context.scene.anthropose
    enable_rigify()
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    rig = bpy.data.objects["rig"]
    s.retarget.target = rig
    err = apply_and_check(addon, s, rig, keyframe=True, placement="ESTIMATE")
    assert len(err) >= 20
    check_rigify_deform(s, rig)
    # placed on the estimate: the thighs' midpoint on the Anthropose rig's pelvis centre
    pv = np.array(s.rig.matrix_world @ s.rig.pose.bones[seg_bone(s.rig, "LT")].tail)
    mid = sum(np.array(rig.matrix_world @ rig.pose.bones[f"DEF-thigh.{x}"].head) for x in "LR") / 2
    assert np.linalg.norm(mid - pv) < 1e-4
    assert rig.animation_data.action is not None
    fcurves = [fc.data_path for fc in _fcurves(rig)]
    assert 'pose.bones["upper_arm_fk.L"].rotation_quaternion' in fcurves or \
        'pose.bones["upper_arm_fk.L"].rotation_euler' in fcurves
    assert 'pose.bones["upper_arm_parent.L"]["IK_FK"]' in fcurves


def _fcurves(obj):
    """An action's F-curves in Blender 4.2-4.3 (action.fcurves) and 4.4+ (layered actions)."""
    act = obj.animation_data.action
    if hasattr(act, "layers") and len(act.layers):
        slot = obj.animation_data.action_slot
        return [fc for layer in act.layers for strip in layer.strips
                for fc in strip.channelbag(slot).fcurves]
    return list(act.fcurves)
