"""Sidebar panels (3D viewport, tab "Anthropose"), the hypotheses list and preferences."""

from __future__ import annotations

import bpy
from bpy.props import IntProperty

from ..estimator import skeleton
from . import props, state

CATEGORY = "Anthropose"
_ratio_cache = {"key": None, "value": None}


class ANTHROPOSE_UL_hypotheses(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        split = row.split(factor=0.3, align=True)
        split.label(text=f"#{item.rank}  {item.rms_px:.1f} px", icon="ARMATURE_DATA")
        split.label(text=item.summary or "")


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY


def _shown_hypothesis(layout, s):
    """The hypothesis on the rig, or None with a hint in ``layout`` that there is no estimate yet."""
    hyp = state.current_hypothesis(s)
    if hyp is None:
        layout.label(text="Estimate first")
    return hyp


class _ChildPanel(_Panel):
    """A sub-panel of the main Anthropose panel, closed until the artist opens it."""
    bl_parent_id = "ANTHROPOSE_PT_main"
    bl_options = {"DEFAULT_CLOSED"}


class ANTHROPOSE_PT_main(_Panel, bpy.types.Panel):
    bl_idname = "ANTHROPOSE_PT_main"
    bl_label = "Anthropose"

    def draw(self, context):
        layout = self.layout
        s = context.scene.anthropose
        col = layout.column(align=True)
        col.operator("anthropose.load_photo", icon="IMAGE_DATA")
        if s.image is not None:
            col.label(text=f"{s.image.name} ({s.image.size[0]}x{s.image.size[1]})")
            col.prop(s, "focal_35mm")
        else:
            col.label(text="No photo: load one to start", icon="INFO")
        col = layout.column(align=True)
        col.operator("anthropose.place_landmarks", icon="MOUSE_LMB")
        n = sum(1 for lm in s.landmarks if lm.placed)
        col.label(text=f"{n} of {len(props.GUIDED_ORDER)} sites placed")
        ui = props.ui_state(context)
        if ui is not None and (ui.drag_status or ui.last_drag):
            col.label(text=ui.drag_status or f"Last drag: {ui.last_drag}", icon="INFO")
        row = col.row(align=True)
        row.operator("anthropose.import_landmarks", text="Import", icon="IMPORT")
        row.operator("anthropose.export_landmarks", text="Export", icon="EXPORT")
        row.operator("anthropose.clear_landmarks", text="", icon="X")
        row = layout.row(align=True)
        row.prop(s, "show_overlay")
        row.prop(s, "show_labels")
        col = layout.column(align=True)
        col.prop(s, "stature")
        col.prop(s, "click_sd_px")
        col.prop(s, "population", text="")
        row = col.row()
        row.scale_y = 1.4
        row.enabled = not s.running
        row.operator("anthropose.estimate", text="Estimating..." if s.running else "Estimate", icon="PLAY")
        if s.rig is not None:
            col.label(text=f"Armature: {s.rig.name}", icon="OUTLINER_OB_ARMATURE")


class ANTHROPOSE_PT_parallel(_ChildPanel, bpy.types.Panel):
    bl_idname = "ANTHROPOSE_PT_parallel"
    bl_label = "Parallel to the Image"

    def draw(self, context):
        s = context.scene.anthropose
        grid = self.layout.grid_flow(columns=3, align=True)
        for sg in s.segments:
            grid.prop(sg, "parallel", text=skeleton.segment_label(sg.segment), toggle=True)


class ANTHROPOSE_PT_hypotheses(_Panel, bpy.types.Panel):
    bl_idname = "ANTHROPOSE_PT_hypotheses"
    bl_label = "Hypotheses"
    bl_parent_id = "ANTHROPOSE_PT_main"

    def draw(self, context):
        s = context.scene.anthropose
        layout = self.layout
        if not len(s.hypotheses):
            layout.label(text="Estimate to see the ranked solutions")
            return
        layout.template_list("ANTHROPOSE_UL_hypotheses", "", s, "hypotheses", s, "hypothesis_index", rows=3)
        if 0 <= s.hypothesis_index < len(s.hypotheses):  # the list's column is narrow: the whole sentence here
            item = s.hypotheses[s.hypothesis_index]
            layout.label(text=f"#{item.rank}: {item.summary}" if item.summary else f"#{item.rank}")
        far = state.farthest_click(state.current_hypothesis(s))
        if far is not None:   # which click to check or drag, if any
            site, px, look = far
            if look:
                layout.label(text=f"{site} ({skeleton.SITE_DESCRIPTIONS.get(site, site)}) is {px:.0f} px from the "
                             "rig: check or drag it", icon="ERROR")
            else:
                layout.label(text=f"Every click within {px:.1f} px of the rig", icon="CHECKMARK")
        layout.operator("anthropose.export_result", icon="EXPORT")


class ANTHROPOSE_PT_flip(_Panel, bpy.types.Panel):
    bl_idname = "ANTHROPOSE_PT_flip"
    bl_label = "Flip Toward / Away"
    bl_parent_id = "ANTHROPOSE_PT_main"

    def draw(self, context):
        s = context.scene.anthropose
        layout = self.layout
        hyp = _shown_hypothesis(layout, s)
        if hyp is None:
            return
        depth = hyp.get("depth", {})
        col = layout.column(align=True)
        for seg in skeleton.SEGMENTS:
            d = depth.get(seg.id)
            if d is None:
                continue
            sg = props.segment(s, seg.id)
            row = col.row(align=True)
            row.label(text=skeleton.segment_label(seg.id))
            icon = {"toward": "TRIA_DOWN", "away": "TRIA_UP"}.get(d, "REMOVE")
            op = row.operator("anthropose.flip_segment", text=d or "in plane", icon=icon)
            op.segment = seg.id
            if sg is not None and sg.depth:
                op2 = row.operator("anthropose.clear_depth", text="", icon="UNLOCKED")
                op2.segment = seg.id


class ANTHROPOSE_PT_ratios(_ChildPanel, bpy.types.Panel):
    bl_idname = "ANTHROPOSE_PT_ratios"
    bl_label = "Proportions"

    def draw(self, context):
        s = context.scene.anthropose
        layout = self.layout
        hyp = _shown_hypothesis(layout, s)
        if hyp is None:
            return
        grid = layout.grid_flow(columns=2, align=True)
        for k, v in hyp.get("ratios", {}).items():
            grid.label(text=k)
            grid.label(text=f"{float(v):.3f}")
        col = layout.column(align=True)
        col.label(text=f"Lengths at {s.stature:.2f} m stature:")
        grid = layout.grid_flow(columns=2, align=True)
        for seg in skeleton.SEGMENT_NAMES:
            if seg in hyp.get("lengths", {}):
                grid.label(text=skeleton.segment_label(seg))
                grid.label(text=f"{float(hyp['lengths'][seg]) * s.stature * 100:.1f} cm")


class AnthroposePreferences(bpy.types.AddonPreferences):
    # the extension's package (bl_ext.<repo>.anthropose), this module is <package>.blender.panels
    bl_idname = __package__.rpartition(".")[0]
    max_hypotheses: IntProperty(name="Hypotheses to keep", default=8, min=1, max=32)
    dot_size: IntProperty(name="Landmark dot size", default=8, min=2, max=30)

    def draw(self, context):
        col = self.layout.column()
        col.prop(self, "max_hypotheses")
        col.prop(self, "dot_size")


CLASSES = (ANTHROPOSE_UL_hypotheses, ANTHROPOSE_PT_main, ANTHROPOSE_PT_parallel, ANTHROPOSE_PT_hypotheses,
           ANTHROPOSE_PT_flip, ANTHROPOSE_PT_ratios, AnthroposePreferences)
