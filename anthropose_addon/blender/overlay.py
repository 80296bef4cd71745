"""The landmark overlay: a pure geometry builder and its GPU drawing.

:func:`build_geometry` is plain Python (testable without a GPU): photo pixels
(origin top-left, y down) -> region pixels (origin bottom-left, y up) through
the camera frame's rectangle in the region.  Dots are green for sites of
segments marked parallel to the image plane, blue for the others (as in the
paper's figures); the next site to place gets a ring, and the click the rig
misses most (when the Hypotheses panel names it) a red ring with a line to
where the rig puts it.
"""

from __future__ import annotations

from ..estimator import skeleton

GREEN = (0.1, 0.9, 0.2, 1.0)
BLUE = (0.2, 0.5, 1.0, 1.0)
LINE = (1.0, 1.0, 1.0, 0.7)
LINE_PARALLEL = (0.1, 0.9, 0.2, 0.9)
ACTIVE = (1.0, 0.8, 0.1, 1.0)
FAR = (1.0, 0.25, 0.2, 1.0)
DOT_SIZE = 8.0

_handle = None


def photo_to_region(u, v, rect, size):
    """Photo pixel (u, v) -> region (x, y); ``rect`` = (x0, y0, x1, y1) of the camera frame, ``size`` = (W, H)."""
    x0, y0, x1, y1 = rect
    W, H = size
    return x0 + u / W * (x1 - x0), y1 - v / H * (y1 - y0)


def region_to_photo(x, y, rect, size):
    x0, y0, x1, y1 = rect
    W, H = size
    return (x - x0) / (x1 - x0) * W, (y1 - y) / (y1 - y0) * H


def _site_key(s):
    return skeleton.canonical_site(s)


def build_geometry(landmarks: dict, parallel, rect, size, active_site: str | None = None,
                   labels: bool = True, far=None) -> dict:
    """Everything to draw, in region pixels.

    ``landmarks``: site -> (u, v) photo pixels (placed sites only);
    ``parallel``: segment ids marked parallel; ``far``: ``(site, (du, dv))``, a click the rig misses and the
    rig's projection minus the click in photo pixels (a hypothesis's ``residuals_px``), or None.  Returns
    ``{"points": [(x, y)], "point_colors": [rgba], "lines": [(x, y), ...] (pairs), "line_colors":
    [rgba per vertex], "labels": [(x, y, text)], "active": (x, y) or None, "far": (x, y) or None}``; the far
    click's line to the rig is among the lines.
    """
    parallel = set(parallel)
    green_sites = set()
    for seg in skeleton.SEGMENTS:
        if seg.id in parallel:
            green_sites.update({_site_key(seg.proximal), _site_key(seg.distal)})
    reg = {s: photo_to_region(u, v, rect, size) for s, (u, v) in landmarks.items()}
    points, colors, lab = [], [], []
    for s, p in reg.items():
        points.append(p)
        colors.append(GREEN if s in green_sites else BLUE)
        if labels:
            lab.append((p[0] + 6, p[1] + 6, s))
    lines, lcolors = [], []
    for seg in skeleton.SEGMENTS:
        a, b = _site_key(seg.proximal), _site_key(seg.distal)
        if seg.id in ("LHP", "RHP"):  # pv is never clicked: draw the pelvis between the hips
            continue
        if a in reg and b in reg and a != b:
            c = LINE_PARALLEL if seg.id in parallel else LINE
            lines += [reg[a], reg[b]]
            lcolors += [c, c]
    if "lh" in reg and "rh" in reg:
        lines += [reg["lh"], reg["rh"]]
        lcolors += [LINE, LINE]
    active = None
    if active_site is not None:
        u_v = landmarks.get(active_site)
        active = reg.get(active_site) if u_v is not None else None
    far_at = None
    far_key = _site_key(far[0]) if far is not None else None
    if far_key in landmarks:
        (u, v), (du, dv) = landmarks[far_key], far[1]
        far_at = reg[far_key]
        lines += [far_at, photo_to_region(u + du, v + dv, rect, size)]
        lcolors += [FAR, FAR]
    return {"points": points, "point_colors": colors, "lines": lines, "line_colors": lcolors,
            "labels": lab, "active": active, "far": far_at}


def nearest_segment(landmarks: dict, u, v):
    """The segment (both ends placed) nearest the photo pixel (u, v), and its distance in pixels."""
    best, bd = None, float("inf")
    for seg in skeleton.SEGMENTS:
        a, b = _site_key(seg.proximal), _site_key(seg.distal)
        if a not in landmarks or b not in landmarks or a == b:
            continue
        (ax, ay), (bx, by) = landmarks[a], landmarks[b]
        dx, dy = bx - ax, by - ay
        t = max(0.0, min(1.0, ((u - ax) * dx + (v - ay) * dy) / max(dx * dx + dy * dy, 1e-12)))
        d = ((ax + t * dx - u) ** 2 + (ay + t * dy - v) ** 2) ** 0.5
        if d < bd:
            best, bd = seg.id, d
    return best, bd


# --- bpy side --------------------------------------------------------------------
def camera_frame_rect(context):
    """The camera frame's rectangle in the region (x0, y0, x1, y1), or None when not in camera view."""
    from bpy_extras.view3d_utils import location_3d_to_region_2d
    region, rv3d, scene = context.region, context.region_data, context.scene
    cam = scene.camera
    if cam is None or rv3d is None or region is None:
        return None
    if getattr(rv3d, "view_perspective", "CAMERA") != "CAMERA":
        return None
    frame = [cam.matrix_world @ v for v in cam.data.view_frame(scene=scene)]
    pts = [location_3d_to_region_2d(region, rv3d, p) for p in frame]
    if any(p is None for p in pts):
        return None
    xs, ys = [p.x for p in pts], [p.y for p in pts]
    return min(xs), min(ys), max(xs), max(ys)


def settings_geometry(context, settings, active_site=None):
    from . import state
    rect = camera_frame_rect(context)
    if rect is None:
        return None
    lms = {lm.site: (lm.x, lm.y) for lm in settings.landmarks if lm.placed}
    par = [sg.segment for sg in settings.segments if sg.parallel]
    return build_geometry(lms, par, rect, state.image_size(settings), active_site, settings.show_labels,
                          far=state.far_click(settings))


def _point_shader(kind, dot_size):
    """A points shader that works on Blender 4.2 to 5.0.

    Newer Blenders have dedicated ``POINT_*_COLOR`` shaders with a ``size`` uniform (point size state
    is not honoured by every GPU backend); 4.2 has only ``FLAT_COLOR`` / ``UNIFORM_COLOR`` with
    ``gpu.state.point_size_set``.
    """
    import gpu
    try:
        sh = gpu.shader.from_builtin(f"POINT_{kind}_COLOR")
    except ValueError:
        sh = gpu.shader.from_builtin(f"{kind}_COLOR")
    else:
        try:
            sh.uniform_float("size", dot_size)
        except ValueError:
            pass
    gpu.state.point_size_set(dot_size)
    return sh


def draw_geometry(geom, dot_size=DOT_SIZE):
    """Draw a :func:`build_geometry` result with the gpu module (any bound framebuffer)."""
    import gpu
    from gpu_extras.batch import batch_for_shader
    gpu.state.blend_set("ALPHA")
    if geom["lines"]:
        sh = gpu.shader.from_builtin("POLYLINE_FLAT_COLOR")
        sh.uniform_float("viewportSize", gpu.state.viewport_get()[2:])
        sh.uniform_float("lineWidth", 2.0)
        batch_for_shader(sh, "LINES", {"pos": [(x, y, 0) for x, y in geom["lines"]],
                                       "color": geom["line_colors"]}).draw(sh)
    if geom["points"]:
        sh = _point_shader("FLAT", dot_size)
        batch_for_shader(sh, "POINTS", {"pos": [(x, y, 0) for x, y in geom["points"]],
                                        "color": geom["point_colors"]}).draw(sh)
        for key, color in (("far", FAR), ("active", ACTIVE)):
            if geom.get(key) is not None:
                sh = _point_shader("UNIFORM", dot_size * 1.8)
                sh.uniform_float("color", color)
                batch_for_shader(sh, "POINTS", {"pos": [(*geom[key], 0)]}).draw(sh)
    if geom["labels"]:
        import blf
        blf.size(0, 12)
        for x, y, text in geom["labels"]:
            blf.position(0, x, y, 0)
            blf.color(0, 1, 1, 1, 0.9)
            blf.draw(0, text)
    gpu.state.blend_set("NONE")
    gpu.state.point_size_set(1.0)


def _draw_callback():
    import bpy
    context = bpy.context
    scene = getattr(context, "scene", None)
    settings = getattr(scene, "anthropose", None) if scene else None
    if settings is None or not settings.show_overlay or not len(settings.landmarks):
        return
    try:
        from .props import ui_state
        ui = ui_state(context)
        geom = settings_geometry(context, settings, (ui.placing_site or None) if ui is not None else None)
        if geom is not None:
            draw_geometry(geom)
    except Exception:  # a draw callback must never raise into the viewport
        pass


def register():
    global _handle
    import bpy
    if _handle is None:
        _handle = bpy.types.SpaceView3D.draw_handler_add(_draw_callback, (), "WINDOW", "POST_PIXEL")


def unregister():
    global _handle
    import bpy
    if _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, "WINDOW")
        _handle = None
