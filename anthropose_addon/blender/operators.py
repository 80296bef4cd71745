"""Operators.  Every failure the artist can cause ends in a report saying
what is wrong and how to fix it (``state.UserError``), never a traceback;
nothing already placed is lost on error."""

from __future__ import annotations

import os
import threading
import time

import bpy
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..estimator import fileio, skeleton
from ..estimator.errors import AnthroposeError
from . import drag, overlay, photo_file, props, state
from .state import UserError

def _set_placing_site(context, site):
    """The site Place Landmarks asks for next, on the WindowManager's transient UI state (the overlay reads it)."""
    ui = props.ui_state(context)
    if ui is not None:
        ui.placing_site = site or ""


def _settings(context):
    return props.ensure(context.scene.anthropose)


def _prefs(context):
    prefs = getattr(context, "preferences", None)  # None: a context a script or test made
    addon = prefs.addons.get(__package__.rpartition(".")[0]) if prefs is not None else None
    return addon.preferences if addon is not None else None


def _max_hypotheses(context):
    p = _prefs(context)
    return int(p.max_hypotheses) if p is not None else 8


def _report_notes(op, notes):
    for n in notes:
        op.report({"WARNING"}, n)


class ANTHROPOSE_OT_load_photo(bpy.types.Operator, ImportHelper):
    """Load a reference photo: an orthographic camera looks at it, render size matches it"""
    bl_idname = "anthropose.load_photo"
    bl_label = "Load Photo"
    bl_options = {"REGISTER", "UNDO"}
    filter_glob: StringProperty(default="*.png;*.jpg;*.jpeg;*.tif;*.tiff;*.bmp;*.webp;*.exr", options={"HIDDEN"})

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        if not self.filepath or not os.path.isfile(path):
            self.report({"ERROR"}, f"Photo not found: '{self.filepath}'. Pick an existing image file")
            return {"CANCELLED"}
        hs = photo_file.header_size(path)
        msg = state.photo_too_large(*hs) if hs else None
        if msg:  # refused before Blender decodes the pixels
            self.report({"ERROR"}, f"Photo not loaded: {msg}")
            return {"CANCELLED"}
        existed = {im.name for im in bpy.data.images}
        try:
            img = bpy.data.images.load(path, check_existing=True)
        except RuntimeError as e:
            self.report({"ERROR"}, f"Cannot read '{os.path.basename(path)}' as an image ({e}). "
                                   f"Use a PNG, JPEG, TIFF or EXR file")
            return {"CANCELLED"}
        if img.size[0] == 0 or img.size[1] == 0:
            if img.users == 0:
                bpy.data.images.remove(img)
            self.report({"ERROR"}, f"'{os.path.basename(path)}' is not an image Blender can read. "
                                   f"Use a PNG, JPEG, TIFF or EXR file")
            return {"CANCELLED"}
        msg = state.photo_too_large(int(img.size[0]), int(img.size[1]))
        if msg:  # a format without a header we read: refused right after the load, and freed
            if img.name not in existed:
                bpy.data.images.remove(img)
            self.report({"ERROR"}, f"Photo not loaded: {msg}")
            return {"CANCELLED"}
        settings = _settings(context)
        state.setup_photo_camera(context, settings, img)
        state.view_through_camera(context)
        # a new photo's focal length: its own EXIF's, else unknown (the last photo's does not apply)
        f35 = photo_file.focal_35mm(path)
        settings.focal_35mm = f35 or 0.0
        lens = f"; focal length {f35:g} mm (35 mm equivalent, from its EXIF)" if f35 else ""
        self.report({"INFO"}, f"Photo {img.size[0]}x{img.size[1]} loaded{lens}; now Place Landmarks")
        return {"FINISHED"}


class ANTHROPOSE_OT_import_landmarks(bpy.types.Operator, ImportHelper):
    """Import landmarks from an Anthropose observation, COCO, OpenPose or MediaPipe-style keypoint file"""
    bl_idname = "anthropose.import_landmarks"
    bl_label = "Import Landmarks"
    bl_options = {"REGISTER", "UNDO"}
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    format: EnumProperty(name="Format", items=state.IMPORT_FORMATS, default="AUTO")
    person: IntProperty(name="Person", default=-1, min=-1,
                        description="Which person of a file with several (0 = the first); -1: the most complete")

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        settings = _settings(context)
        img = settings.image
        photo = tuple(int(v) for v in img.size) if img is not None and img.size[0] > 0 else None
        try:  # the whole file is read and validated before anything in the scene changes
            if not self.filepath or not os.path.isfile(path):
                raise UserError(f"cannot read '{self.filepath}' (no such file); pick an existing landmarks .json file")
            obs, note = state.read_observation(path, os.path.basename(path), photo_size=photo, fmt=self.format,
                                               person=self.person,
                                               image_name=os.path.basename(img.filepath) if img is not None else None)
        except UserError as e:
            self.report({"ERROR"}, f"Landmarks not imported: {e}")
            return {"CANCELLED"}
        state.apply_observation(settings, obs)
        for w in obs.warnings[:5]:
            self.report({"WARNING"}, w)
        n = sum(lm.placed for lm in settings.landmarks)
        self.report({"INFO"}, f"Imported {n} landmarks" + (f": {note}" if note else ""))
        return {"FINISHED"}


def write_json(op, data):
    """Write ``data`` as strict JSON to the operator's file path atomically (a symlink there is replaced, not followed);
    a report instead of a traceback when it cannot."""
    path = bpy.path.abspath(op.filepath)
    try:
        fileio.check_writable(path)
        fileio.atomic_write_text(path, fileio.dumps_strict(data, indent=1) + "\n")
    except AnthroposeError as e:
        op.report({"ERROR"}, f"Cannot write '{op.filepath}': {e}")
        return {"CANCELLED"}
    except OSError as e:
        op.report({"ERROR"}, f"Cannot write '{op.filepath}' ({e.strerror or e}); choose another folder")
        return {"CANCELLED"}
    return {"FINISHED"}


class ANTHROPOSE_OT_export_landmarks(bpy.types.Operator, ExportHelper):
    """Export the landmarks and marks as an observation file (anthropose.observation/1)"""
    bl_idname = "anthropose.export_landmarks"
    bl_label = "Export Landmarks"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def execute(self, context):
        return write_json(self, state.observation_from_settings(_settings(context)))


class ANTHROPOSE_OT_export_result(bpy.types.Operator, ExportHelper):
    """Export the estimate (all hypotheses) as anthropose.estimate/1 JSON"""
    bl_idname = "anthropose.export_result"
    bl_label = "Export Result"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def execute(self, context):
        est = state.load_estimate(_settings(context))
        if est is None:
            self.report({"ERROR"}, "No estimate to export: run Estimate first")
            return {"CANCELLED"}
        est = dict(est)
        est["selected"] = int(context.scene.anthropose.hypothesis_index)
        return write_json(self, est)


class ANTHROPOSE_OT_clear_landmarks(bpy.types.Operator):
    """Remove all placed landmarks and marks (undo brings them back)"""
    bl_idname = "anthropose.clear_landmarks"
    bl_label = "Clear Landmarks"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        s = _settings(context)
        for lm in s.landmarks:
            lm.placed = False
        for sg in s.segments:
            sg.parallel = False
            sg.depth = ""
        s.active_site = 0
        return {"FINISHED"}


def _segment_settings(context, segment):
    """The per-segment settings of ``segment``; UserError naming the valid ids when it is unknown."""
    sg = props.segment(_settings(context), segment)
    if sg is None:
        raise UserError(f"unknown segment '{segment}' (one of {', '.join(skeleton.SEGMENT_NAMES)})")
    return sg


class _SegmentEdit:
    """An operator that changes the settings of its ``segment`` (:meth:`apply`); an unknown id is reported."""

    def execute(self, context):
        try:
            sg = _segment_settings(context, self.segment)
        except UserError as e:
            self.report({"ERROR"}, f"{self.bl_label} failed: {e}")
            return {"CANCELLED"}
        self.apply(sg)
        return {"FINISHED"}


class ANTHROPOSE_OT_toggle_parallel(_SegmentEdit, bpy.types.Operator):
    """Mark or unmark a segment as lying parallel to the image plane"""
    bl_idname = "anthropose.toggle_parallel"
    bl_label = "Toggle Parallel"
    bl_options = {"REGISTER", "UNDO"}
    segment: StringProperty(name="Segment")

    def apply(self, sg):
        sg.parallel = not sg.parallel


# --- estimate ------------------------------------------------------------------------
def _finish_estimate(op, context, est, success_msg):
    settings = _settings(context)
    previous = (settings.estimate_json, settings.hypothesis_index)
    settings.running = True  # no reapply from the index update below
    try:
        state.store_estimate(settings, est)
        settings.hypothesis_index = 0
    finally:
        settings.running = False
    try:
        obj, notes = state.apply_hypothesis(context, settings)
    except (UserError, ValueError, KeyError) as e:
        settings.running = True
        settings.estimate_json, settings.hypothesis_index = previous
        settings.running = False
        op.report({"ERROR"}, f"The estimate could not be applied to the rig: {e}")
        return {"CANCELLED"}
    _report_notes(op, notes)
    for w in est.get("warnings", [])[:5]:
        op.report({"WARNING"}, f"Estimator: {w}")
    h = est["hypotheses"][0]
    n = len(est["hypotheses"])
    op.report({"INFO"}, f"{success_msg}: {n} hypothes{'is' if n == 1 else 'es'}, best RMS "
                        f"{float(h.get('rms_px', 0)):.1f} px; armature '{obj.name}' is active")
    return {"FINISHED"}


def _same_pose(a, b, tol=0.01):
    """Two hypotheses with every site within ``tol`` (stature units) of each other (the solver's duplicates)."""
    try:
        return max(abs(x - y) for s in a["sites"] for x, y in zip(a["sites"][s], b["sites"][s])) < tol
    except (KeyError, TypeError, ValueError):
        return False


class _EstimateBase:
    _thread = None
    _timer = None

    def observation(self, context):
        return state.observation_from_settings(_settings(context))

    def prepare(self, context):
        """Raise UserError when not ready; return the observation."""
        settings = _settings(context)
        state.check_ready(settings)
        return self.observation(context)

    def success_message(self):
        return "Estimated"

    def warm_start(self):
        """The hypothesis to re-solve from (after prepare()), or None to search from scratch."""
        return None

    def execute(self, context):
        try:
            obs = self.prepare(context)
            est = state.run_estimator(obs, _max_hypotheses(context), warm_start=self.warm_start())
        except UserError as e:
            self.report({"ERROR"}, f"{self.bl_label} failed: {e}")
            return {"CANCELLED"}
        return _finish_estimate(self, context, self.combine(context, est), self.success_message())

    def combine(self, context, est):
        """The estimate to store (after a flip: with the earlier alternatives that still hold)."""
        return est

    def invoke(self, context, event):
        if context.window is None:
            return self.execute(context)
        try:
            obs = self.prepare(context)
        except UserError as e:
            self.report({"ERROR"}, f"{self.bl_label} failed: {e}")
            return {"CANCELLED"}
        self._result = {}
        n = _max_hypotheses(context)
        warm = self.warm_start()

        def work():
            try:
                self._result["estimate"] = state.run_estimator(obs, n, warm_start=warm)
            except UserError as e:
                self._result["error"] = str(e)
            except Exception as e:  # an estimator bug: still a report, not a traceback
                self._result["error"] = f"internal estimator error ({type(e).__name__}: {e}); please report it"
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=work, daemon=True)
        self._thread.start()
        _settings(context).running = True
        self._timer = context.window_manager.event_timer_add(0.1, window=context.window)
        context.window_manager.modal_handler_add(self)
        context.window_manager.progress_begin(0, 100)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        dt = time.monotonic() - self._t0
        context.window_manager.progress_update(min(99, int(dt * 10)))
        if context.area:
            context.area.header_text_set(f"Anthropose: estimating... {dt:.1f} s")
        if self._thread.is_alive():
            return {"RUNNING_MODAL"}
        context.window_manager.event_timer_remove(self._timer)
        context.window_manager.progress_end()
        if context.area:
            context.area.header_text_set(None)
        _settings(context).running = False
        if "error" in self._result:
            self.report({"ERROR"}, f"{self.bl_label} failed: {self._result['error']}")
            return {"CANCELLED"}
        est = self.combine(context, self._result["estimate"])
        return _finish_estimate(self, context, est, self.success_message())


class ANTHROPOSE_OT_estimate(_EstimateBase, bpy.types.Operator):
    """Estimate proportions and pose from the landmarks; create or update the armature and fit the camera"""
    bl_idname = "anthropose.estimate"
    bl_label = "Estimate"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and not context.scene.anthropose.running


class ANTHROPOSE_OT_flip_segment(_EstimateBase, bpy.types.Operator):
    """Flip the segment toward/away from the camera and re-solve from the shown pose with that choice forced
    (every segment flipped before stays as it was forced)"""
    bl_idname = "anthropose.flip_segment"
    bl_label = "Flip Segment"
    bl_options = {"REGISTER", "UNDO"}
    segment: StringProperty(name="Segment")

    def prepare(self, context):
        settings = _settings(context)
        sg = _segment_settings(context, self.segment)
        hyp = state.current_hypothesis(settings)
        if hyp is None:
            raise UserError("no estimate yet: run Estimate first, then flip")
        state.check_ready(settings)
        now = hyp.get("depth", {}).get(self.segment, "") or sg.depth
        self._new_depth = "away" if now == "toward" else "toward"
        obs = state.observation_from_settings(settings)
        obs.setdefault("depth", {})[self.segment] = self._new_depth
        self._warm = hyp
        self._forced = {g: ("toward" if v > 0 else "away") if isinstance(v, (int, float)) else v
                        for g, v in obs["depth"].items()}
        self._earlier = list((state.load_estimate(settings) or {}).get("hypotheses", []))
        return obs

    def warm_start(self):
        return getattr(self, "_warm", None)

    def combine(self, context, est):
        """The warm re-solve returns the one flipped pose; the clicks are unchanged, so the earlier hypotheses
        that already lie as every forced segment is forced stay in the list after it (best first)."""
        forced, hyps = getattr(self, "_forced", {}), list(est["hypotheses"])
        n = _max_hypotheses(context)
        for h in getattr(self, "_earlier", []):
            if len(hyps) >= n:
                break
            if all(h.get("depth", {}).get(g) == d for g, d in forced.items()) and not any(
                    _same_pose(h, k) for k in hyps):
                hyps.append(h)
        est = dict(est, hypotheses=[dict(h, rank=i) for i, h in enumerate(hyps)])
        return est

    def success_message(self):
        return f"{self.segment} flipped {self._new_depth} the camera"

    def execute(self, context):
        r = super().execute(context)
        if r == {"FINISHED"}:
            props.segment(_settings(context), self.segment).depth = self._new_depth
        return r

    def modal(self, context, event):
        r = super().modal(context, event)
        if r == {"FINISHED"}:
            props.segment(_settings(context), self.segment).depth = self._new_depth
        return r


class ANTHROPOSE_OT_clear_depth(_SegmentEdit, bpy.types.Operator):
    """Stop forcing the depth of a segment (takes effect at the next estimate)"""
    bl_idname = "anthropose.clear_depth"
    bl_label = "Free Depth"
    bl_options = {"REGISTER", "UNDO"}
    segment: StringProperty(name="Segment")

    def apply(self, sg):
        sg.depth = ""


class ANTHROPOSE_OT_select_hypothesis(bpy.types.Operator):
    """Pose the armature as one of the ranked hypotheses"""
    bl_idname = "anthropose.select_hypothesis"
    bl_label = "Select Hypothesis"
    bl_options = {"REGISTER", "UNDO"}
    # no hard min: Blender would clamp -1 to 0 silently; execute() reports an index out of range
    index: IntProperty(name="Index", soft_min=0)

    def execute(self, context):
        settings = _settings(context)
        est = state.load_estimate(settings)
        if est is None or not est.get("hypotheses"):
            self.report({"ERROR"}, "No estimate yet: run Estimate first")
            return {"CANCELLED"}
        n = len(est["hypotheses"])
        if not 0 <= self.index < n:
            self.report({"ERROR"}, f"Hypothesis {self.index} does not exist: choose 0 to {n - 1}")
            return {"CANCELLED"}
        settings.running = True
        settings.hypothesis_index = self.index
        settings.running = False
        try:
            _, notes = state.apply_hypothesis(context, settings)
        except (UserError, ValueError, KeyError) as e:
            self.report({"ERROR"}, f"Cannot pose hypothesis {self.index}: {e}")
            return {"CANCELLED"}
        _report_notes(self, notes)
        return {"FINISHED"}


# --- modal landmark placement -----------------------------------------------------
HELP = ("click: place  drag: move (the rig follows)  S: skip  Backspace: undo  P: parallel (segment under mouse)  "
        "Enter/Esc: done")
PICK_RADIUS_PX = 10.0


def push_undo(message):
    """One step on Blender's undo stack (Place Landmarks pushes its own: one per drag, one for the clicks)."""
    try:
        if bpy.ops.ed.undo_push.poll():
            bpy.ops.ed.undo_push(message=message)
    except RuntimeError:  # no undo stack in this context: the change is kept all the same
        pass


class ANTHROPOSE_OT_place_landmarks(bpy.types.Operator):
    """Click the person's landmarks on the photo in a guided order; drag one to move it (the rig follows)"""
    bl_idname = "anthropose.place_landmarks"
    bl_label = "Place Landmarks"
    # no "UNDO": the operator pushes its own steps (push_undo), so each drag is one step of its own
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return context.area is not None and context.area.type == "VIEW_3D"

    # The state is kept in plain attributes so tests can drive modal() with fake events.
    def start(self, context):
        settings = _settings(context)
        self._history = []   # (site, placed, x, y[, estimate before a drag]) before each change
        self._drag = None    # the landmark being dragged
        self._live = None    # drag.LiveDrag: the rig following it
        self._dirty = False  # changes since the last undo push
        order = list(props.GUIDED_ORDER)
        placed = {lm.site for lm in settings.landmarks if lm.placed}
        nxt = next((i for i, s in enumerate(order) if s not in placed), len(order))
        settings.active_site = nxt
        self._update_header(context)

    def invoke(self, context, event):
        if context.scene.camera is None or _settings(context).image is None:
            self.report({"ERROR"}, "Load a photo first (Load Photo): landmarks are placed on it")
            return {"CANCELLED"}
        if context.region_data is not None:
            context.region_data.view_perspective = "CAMERA"
        self.start(context)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _current(self, context):
        i = _settings(context).active_site
        return props.GUIDED_ORDER[i] if 0 <= i < len(props.GUIDED_ORDER) else None

    def _update_header(self, context, text=None):
        site = self._current(context)
        _set_placing_site(context, site)
        if text is not None:
            text = f"Anthropose: {text}"
        elif site is None:
            text = f"Anthropose: all sites done ({HELP})"
        else:
            text = f"Anthropose: place {site} - {skeleton.SITE_DESCRIPTIONS[site]}   ({HELP})"
        if getattr(context, "area", None) is not None:
            context.area.header_text_set(text)
            context.area.tag_redraw()
        ws = getattr(context, "workspace", None)
        if ws is not None:
            ws.status_text_set(text)
        self.header = text

    def _advance(self, context):
        settings = _settings(context)
        placed = {lm.site for lm in settings.landmarks if lm.placed}
        order = props.GUIDED_ORDER
        i = settings.active_site + 1
        while i < len(order) and order[i] in placed:
            i += 1
        settings.active_site = i

    def _photo_xy(self, context, event):
        rect = overlay.camera_frame_rect(context)
        if rect is None:
            return None
        return overlay.region_to_photo(event.mouse_region_x, event.mouse_region_y, rect,
                                       state.image_size(_settings(context)))

    def _pick(self, context, event):
        rect = overlay.camera_frame_rect(context)
        settings = _settings(context)
        size = state.image_size(settings)
        best, bd = None, PICK_RADIUS_PX
        for lm in settings.landmarks:
            if lm.placed:
                x, y = overlay.photo_to_region(lm.x, lm.y, rect, size)
                d = ((x - event.mouse_region_x) ** 2 + (y - event.mouse_region_y) ** 2) ** 0.5
                if d <= bd:
                    best, bd = lm, d
        return best

    # --- dragging -----------------------------------------------------------------
    def _begin_drag(self, context, lm):
        if self._dirty:  # the clicks so far: their own undo step, so undoing the drag keeps them
            push_undo("Place Landmarks")
            self._dirty = False
        self._history.append((lm.site, True, lm.x, lm.y))
        self._drag, self._drag_entry = lm, len(self._history) - 1
        self._live = drag.LiveDrag.begin(context, _settings(context), lm.site, _max_hypotheses(context))
        ui = props.ui_state(context)
        if ui is not None:
            ui.drag_site = lm.site
            ui.drag_status = self._live.status() if self._live is not None else ""

    def _follow(self, context):
        live = self._live
        if live is None:
            return
        if not live.follow(context, _settings(context)) and live.refused is None:
            return  # a move too small to re-solve
        self._update_header(context, live.status())
        ui = props.ui_state(context)
        if ui is not None:
            ui.drag_status = live.status()

    def _end_drag(self, context):
        settings = _settings(context)
        lm, live = self._drag, self._live
        self._drag = self._live = None
        k = self._drag_entry
        site, _, x0, y0 = self._history[k][:4]
        moved = (lm.x, lm.y) != (x0, y0)
        ui = props.ui_state(context)
        if live is not None and moved:
            est = live.finish(context, settings)
            if est is not None:
                # the rig's pose, the bones sized to it too; Backspace brings the estimate before the drag back
                what = "the rig kept its last good pose" if live.refused else "the rig followed"
                if _finish_estimate(self, context, est, f"{site} moved, {what}") == {"FINISHED"}:
                    self._history[k] = (site, True, x0, y0, live.previous)
            if live.refused:
                self.report({"WARNING"}, f"{live.refused[0].upper()}{live.refused[1:]}; Estimate searches again "
                                         f"from the new landmarks")
            if ui is not None:
                ui.last_drag = live.summary()
        if ui is not None:
            ui.drag_site = ui.drag_status = ""
        if moved:
            push_undo(f"Move Landmark {site}")
            self._dirty = False
        self._update_header(context)

    def _restore_estimate(self, context, previous):
        """Backspace over a drag the rig followed: the estimate (and pose) from before it."""
        settings = _settings(context)
        settings.running = True  # no reapply from the index update
        try:
            settings.estimate_json, index = previous
            est = state.load_estimate(settings)
            if est is not None:
                state.store_estimate(settings, est)
            settings.hypothesis_index = index
        finally:
            settings.running = False
        try:
            if state.current_hypothesis(settings) is not None and state.rig_usable(context, settings.rig):
                state.apply_hypothesis(context, settings)
        except (UserError, ValueError, KeyError) as e:
            self.report({"WARNING"}, f"The landmark is back but the rig could not be posed as before: {e}")

    def _finish(self, context, cancelled=False):
        if self._drag is not None:
            self._end_drag(context)
        if self._dirty:
            push_undo("Place Landmarks")
            self._dirty = False
        _set_placing_site(context, None)
        if getattr(context, "area", None) is not None:
            context.area.header_text_set(None)
            context.area.tag_redraw()
        ws = getattr(context, "workspace", None)
        if ws is not None:
            ws.status_text_set(None)
        return {"FINISHED"}

    def modal(self, context, event):
        settings = _settings(context)
        et, ev = event.type, event.value
        if et in {"RET", "NUMPAD_ENTER", "ESC", "RIGHTMOUSE"} and ev == "PRESS":
            return self._finish(context)
        if et in {"MIDDLEMOUSE", "WHEELUPMOUSE", "WHEELDOWNMOUSE", "TRACKPADPAN", "TRACKPADZOOM"}:
            return {"PASS_THROUGH"}
        if et == "MOUSEMOVE":
            if self._drag is not None:
                xy = self._photo_xy(context, event)
                if xy is not None:
                    self._drag.x, self._drag.y = xy
                    self._follow(context)
                    if getattr(context, "area", None) is not None:
                        context.area.tag_redraw()
                return {"RUNNING_MODAL"}
            return {"PASS_THROUGH"}
        if et == "LEFTMOUSE":
            if ev == "RELEASE":
                if self._drag is not None:
                    self._end_drag(context)
                return {"RUNNING_MODAL"}
            if ev != "PRESS":
                return {"RUNNING_MODAL"}
            xy = self._photo_xy(context, event)
            if xy is None:
                self.report({"WARNING"}, "Switch the view to the camera (Numpad 0) to place landmarks")
                return {"RUNNING_MODAL"}
            hit = self._pick(context, event)
            if hit is not None:
                self._begin_drag(context, hit)
                return {"RUNNING_MODAL"}
            site = self._current(context)
            if site is None:
                return {"RUNNING_MODAL"}
            lm = props.landmark(settings, site)
            self._history.append((site, lm.placed, lm.x, lm.y))
            lm.x, lm.y = xy
            lm.placed = True
            self._dirty = True
            self._advance(context)
            self._update_header(context)
            return {"RUNNING_MODAL"}
        if ev != "PRESS":
            return {"RUNNING_MODAL"} if et in {"S", "P", "BACK_SPACE", "Z"} else {"PASS_THROUGH"}
        if et == "S":  # skip a hidden site
            if self._current(context) is not None:
                self._history.append(("<skip>", settings.active_site, 0.0, 0.0))
                self._dirty = True
                self._advance(context)
                self._update_header(context)
            return {"RUNNING_MODAL"}
        if et == "BACK_SPACE" or (et == "Z" and event.ctrl):
            if self._drag is not None:  # mid-drag: end it first, so the rig and the history agree
                self._end_drag(context)
            if self._history:
                site, placed, x, y, *before = self._history.pop()
                self._dirty = True
                if site == "<skip>":
                    settings.active_site = placed
                elif site == "<parallel>":
                    sg = props.segment(settings, placed)
                    sg.parallel = not sg.parallel
                else:
                    lm = props.landmark(settings, site)
                    lm.placed, lm.x, lm.y = placed, x, y
                    if not placed:
                        settings.active_site = props.GUIDED_ORDER.index(site)
                    if before:
                        self._restore_estimate(context, before[0])
                self._update_header(context)
            return {"RUNNING_MODAL"}
        if et == "P":
            xy = self._photo_xy(context, event)
            lms = {lm.site: (lm.x, lm.y) for lm in settings.landmarks if lm.placed}
            seg, _ = overlay.nearest_segment(lms, *xy) if xy is not None else (None, 0)
            if seg is None:
                self.report({"WARNING"}, "Place both ends of a segment, then press P near it")
            else:
                sg = props.segment(settings, seg)
                sg.parallel = not sg.parallel
                self._history.append(("<parallel>", seg, 0.0, 0.0))
                self._dirty = True
                self.report({"INFO"}, f"{seg} {'marked' if sg.parallel else 'no longer marked'} parallel")
                if getattr(context, "area", None) is not None:
                    context.area.tag_redraw()
            return {"RUNNING_MODAL"}
        return {"PASS_THROUGH"}


CLASSES = (
    ANTHROPOSE_OT_load_photo, ANTHROPOSE_OT_import_landmarks, ANTHROPOSE_OT_export_landmarks,
    ANTHROPOSE_OT_export_result, ANTHROPOSE_OT_clear_landmarks, ANTHROPOSE_OT_toggle_parallel,
    ANTHROPOSE_OT_estimate, ANTHROPOSE_OT_flip_segment, ANTHROPOSE_OT_clear_depth,
    ANTHROPOSE_OT_select_hypothesis, ANTHROPOSE_OT_place_landmarks,
)
