"""Apply to Rig: the operators (pose, save/load a bone map) and the panel section.

The posing is ``retarget.py``; which bone is which is ``bone_maps.py``.
"""

from __future__ import annotations

import json
import os

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..estimator import fileio
from ..estimator.errors import AnthroposeError
from . import bone_maps, props, state
from .operators import write_json
from .panels import _ChildPanel
from .state import UserError

SHOW_UNMAPPED = 12  # the panel lists this many unmapped bones, then "... and N more"


def _settings(context):
    return props.ensure(context.scene.anthropose)


def _target(context, name: str):
    """The armature to pose: ``name``, else the panel's target, else the active object."""
    rs = _settings(context).retarget
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise UserError(f"no object named '{name}': give the name of your character's armature")
    else:
        obj = rs.target or context.active_object
        if obj is None:
            raise UserError("no target armature: pick one in the Pose Your Own Rig panel (or pass target=)")
    if obj.type != "ARMATURE":
        raise UserError(f"'{obj.name}' is a {obj.type.lower()}, not an armature: pick your character's armature")
    return obj


def _segment_props(obj, prop):
    out = {}
    if not prop:
        return out
    for b in obj.data.bones:
        v = b.get(prop)
        if v is None:
            pb = obj.pose.bones.get(b.name)
            v = pb.get(prop) if pb is not None else None
        if isinstance(v, str):
            out[b.name] = v
    return out


def resolve_map(context, obj, preset_id: str):
    """``(Match, how it was chosen)`` for ``obj``; UserError when no map fits."""
    names = [b.name for b in obj.data.bones]
    try:
        if preset_id == "AUTO":
            props_all = {}
            for prop in {m.segment_property for m in bone_maps.load_presets().values()} - {None}:
                props_all.update(_segment_props(obj, prop))
            match, ranking = bone_maps.detect(names, props_all)
            scores = ", ".join(f"{k} {n}" for k, n in sorted(ranking, key=lambda r: -r[1])[:3])
            how = f"auto-detected {match.map.name} (bones found: {scores})"
        else:
            if preset_id == "CUSTOM":
                text = _settings(context).retarget.custom_map
                if not text:
                    raise UserError("preset is 'Loaded Map' but no map is loaded: use Load Map first")
                bm = bone_maps.parse_map(text, "the loaded bone map")
            else:
                bm = bone_maps.preset(preset_id)
            match = bone_maps.resolve(bm, names, _segment_props(obj, bm.segment_property))
            how = f"preset {bm.name}"
    except bone_maps.BoneMapError as e:
        raise UserError(str(e)) from None
    if match.missing_required:
        want = "; ".join(f"{k}: {' or '.join(repr(n) for n in match.map.bones[k][0])}"
                         for k in match.missing_required[:6])
        raise UserError(f"'{obj.name}' has no bone for the required {', '.join(match.missing_required)} "
                        f"({how}; looked for {want}). Pick the preset of your rig, or Load Map with a map "
                        f"that names them")
    return match, how


class ANTHROPOSE_OT_apply_to_rig(bpy.types.Operator):
    """Pose your own armature like the estimate: each mapped bone along its segment, in FK"""
    bl_idname = "anthropose.apply_to_rig"
    bl_label = "Apply to Rig"
    bl_options = {"REGISTER", "UNDO"}
    target: StringProperty(name="Target", description="Armature object name (empty: the panel's target)")
    preset: EnumProperty(name="Preset", items=props.PRESET_ITEMS, default="AUTO")
    match_proportions: BoolProperty(name="Match Proportions", default=False,
                                    description="Scale the mapped bones to the estimate's lengths (pose scale)")
    keyframe: BoolProperty(name="Insert Keyframe", default=False, description="Key the pose on the current frame")
    placement: EnumProperty(name="Placement", default="KEEP",
                            items=(("KEEP", "Keep in Place", "Only rotate: the object and the hips stay put"),
                                   ("ESTIMATE", "Move Hips to Estimate", "Move the hips onto the estimate's pelvis")))

    def execute(self, context):
        from . import retarget
        settings = _settings(context)
        try:
            hyp = state.current_hypothesis(settings)
            if hyp is None:
                raise UserError("no estimate yet: run Estimate first (Import or Place Landmarks, then Estimate)")
            obj = _target(context, self.target)
            match, how = resolve_map(context, obj, self.preset)
        except UserError as e:
            self.report({"ERROR"}, f"{self.bl_label} failed: {e}")
            return {"CANCELLED"}
        if obj.mode == "EDIT":  # the rest matrices are stale in Edit Mode
            vl = context.view_layer
            prev = vl.objects.active
            vl.objects.active = obj
            bpy.ops.object.mode_set(mode="POSE")
            vl.objects.active = prev
        est_rig = settings.rig if state.rig_usable(context, settings.rig) else None
        saved = {pb.name: pb.matrix_basis.copy() for pb in obj.pose.bones}
        saved_fk = {(b, p): obj.pose.bones[b][p] for b, p, _ in match.map.fk_switch
                    if b in obj.pose.bones and p in obj.pose.bones[b].keys()}
        try:
            res = retarget.pose_target(context, obj, match, hyp, settings.stature, est_rig=est_rig,
                                       match_proportions=self.match_proportions, placement=self.placement)
        except (ValueError, ZeroDivisionError, KeyError) as e:  # e.g. a bone scaled to zero: put it all back
            for name, M in saved.items():
                obj.pose.bones[name].matrix_basis = M
            for (b, p), v in saved_fk.items():
                obj.pose.bones[b][p] = v
            self.report({"ERROR"}, f"{self.bl_label} failed on '{obj.name}' ({type(e).__name__}: {e}); its pose "
                                   f"is unchanged. A bone scaled to zero or a degenerate bone can cause this")
            return {"CANCELLED"}
        if self.keyframe:
            props_fk = [p for b, p, _ in match.map.fk_switch if b in res["fk"]]
            retarget.keyframe(obj, res["posed"], res["fk"], props_fk, context.scene.frame_current)
        ad = obj.animation_data
        if not self.keyframe and ad is not None and (ad.action is not None or len(ad.drivers)):
            self.report({"WARNING"}, f"'{obj.name}' is animated: its animation will override this pose on the "
                                     f"next frame change; use Insert Keyframe to keep it")
        bad = {b: e for b, e in res["errors_deg"].items() if e > retarget.MAX_ERROR_DEG}
        if bad:
            worst = ", ".join(f"{b} {e:.0f}°" for b, e in sorted(bad.items(), key=lambda x: -x[1])[:5])
            self.report({"WARNING"}, f"{len(bad)} bone(s) do not follow their pose (constraints or drivers hold "
                                     f"them): {worst}")
        fk = (f"; switched {', '.join(res['fk'])} to FK" if res["fk"] else "")
        key = f"; keyed frame {context.scene.frame_current}" if self.keyframe else ""
        unmapped = match.unmapped
        msg = (f"Posed {len(res['posed'])} bones of '{obj.name}' ({how}){fk}{key}; "
               f"{len(unmapped)} other bone(s) left alone")
        rs = settings.retarget
        rs.report = msg
        rs.unmapped = json.dumps(unmapped)
        if rs.target is None:
            rs.target = obj
        self.report({"INFO"}, msg)
        return {"FINISHED"}


class ANTHROPOSE_OT_save_bone_map(bpy.types.Operator, ExportHelper):
    """Save the bone map (as found on the target, or the chosen preset) as anthropose.bone_map/1 JSON"""
    bl_idname = "anthropose.save_bone_map"
    bl_label = "Save Map"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    target: StringProperty(name="Target", description="Armature object name (empty: the panel's target)")
    preset: EnumProperty(name="Preset", items=props.PRESET_ITEMS, default="AUTO")

    def execute(self, context):
        try:
            obj = _target(context, self.target)
            match, _ = resolve_map(context, obj, self.preset)
        except UserError as e:
            self.report({"ERROR"}, f"{self.bl_label} failed: {e}")
            return {"CANCELLED"}
        data = bone_maps.map_to_json(match, name=f"{obj.name} ({match.map.name})")
        if write_json(self, data) != {"FINISHED"}:  # atomic, strict JSON; it reported why
            return {"CANCELLED"}
        self.report({"INFO"}, f"Saved the map of '{obj.name}' ({len(match.bones)} bones)")
        return {"FINISHED"}


class ANTHROPOSE_OT_load_bone_map(bpy.types.Operator, ImportHelper):
    """Load a bone map (anthropose.bone_map/1 JSON): Apply to Rig then uses it (preset Loaded Map)"""
    bl_idname = "anthropose.load_bone_map"
    bl_label = "Load Map"
    bl_options = {"REGISTER", "UNDO"}
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        try:
            try:  # the import size limit and JSON checks of every file Anthropose reads
                data = fileio.read_json(path, max_bytes=state.MAX_IMPORT_BYTES)
            except AnthroposeError as e:
                raise UserError(f"{e}; pick a bone map .json") from None
            try:
                bm = bone_maps.parse_map(data, os.path.basename(path))
            except bone_maps.BoneMapError as e:
                raise UserError(str(e)) from None
        except UserError as e:
            self.report({"ERROR"}, f"Map not loaded: {e}")
            return {"CANCELLED"}
        text = json.dumps(data)  # valid: parse_map accepted it
        rs = _settings(context).retarget
        rs.custom_map = text
        rs.custom_map_name = bm.name
        rs.preset = "CUSTOM"
        self.report({"INFO"}, f"Loaded bone map '{bm.name}' ({len(bm.bones)} bones)")
        return {"FINISHED"}


class ANTHROPOSE_PT_retarget(_ChildPanel, bpy.types.Panel):
    bl_idname = "ANTHROPOSE_PT_retarget"
    bl_label = "Pose Your Own Rig"

    def draw(self, context):
        s = context.scene.anthropose
        rs = s.retarget
        layout = self.layout
        col = layout.column()
        col.prop(rs, "target", icon="OUTLINER_OB_ARMATURE")
        col.prop(rs, "preset")
        if rs.preset == "CUSTOM":
            col.label(text=f"Map: {rs.custom_map_name or 'none loaded'}", icon="FILE")
        row = col.row(align=True)
        row.operator("anthropose.load_bone_map", icon="IMPORT")
        op = row.operator("anthropose.save_bone_map", icon="EXPORT")
        op.preset = rs.preset
        op.target = rs.target.name if rs.target else ""
        col.prop(rs, "placement")
        col.prop(rs, "match_proportions")
        col.prop(rs, "keyframe")
        row = col.row()
        row.scale_y = 1.3
        row.enabled = bool(s.estimate_json) and rs.target is not None
        op = row.operator("anthropose.apply_to_rig", icon="ARMATURE_DATA")
        op.target = rs.target.name if rs.target else ""
        op.preset = rs.preset
        op.match_proportions = rs.match_proportions
        op.keyframe = rs.keyframe
        op.placement = rs.placement
        if not s.estimate_json:
            col.label(text="Estimate first", icon="INFO")
        if rs.report:
            box = layout.box()
            box.label(text=rs.report[:80], icon="CHECKMARK")
            try:
                unmapped = json.loads(rs.unmapped or "[]")
            except ValueError:
                unmapped = []
            if unmapped:
                box.label(text=f"Left alone ({len(unmapped)}):")
                sub = box.column(align=True)
                for n in unmapped[:SHOW_UNMAPPED]:
                    sub.label(text=n)
                if len(unmapped) > SHOW_UNMAPPED:
                    sub.label(text=f"... and {len(unmapped) - SHOW_UNMAPPED} more")


CLASSES = (ANTHROPOSE_OT_apply_to_rig, ANTHROPOSE_OT_save_bone_map, ANTHROPOSE_OT_load_bone_map,
           ANTHROPOSE_PT_retarget)
