"""Glue between the scene's settings, the estimator and the rig.

Functions here raise :class:`UserError` (a message for a Blender report:
what is wrong and how to fix it) and never leave the artist's data half
changed: nothing here deletes landmarks, marks or the photo.
"""

from __future__ import annotations

import functools
import json
import math
import os

import numpy as np

from ..estimator import fileio, formats, keypoints, skeleton
from ..estimator.errors import AnthroposeError
from . import props

RIG_NAME = "Anthropose Rig"


class UserError(Exception):
    """A problem the artist can fix; the message says what and how."""


# --- observation ----------------------------------------------------------------
# The one parser is the estimator's (formats.parse_observation): this side only maps
# settings <-> formats.Observation and turns its errors into UserError.

#: Largest landmarks file imported (an observation is about 1 kB).
MAX_IMPORT_BYTES = 4_000_000


def observation_from_settings(settings, with_depth=True) -> dict:
    """The scene's landmarks, marks and forced depths as ``anthropose.observation/1`` JSON."""
    lms = {lm.site: np.array([float(lm.x), float(lm.y)]) for lm in settings.landmarks if lm.placed}
    depth = {sg.segment: (1 if sg.depth == "toward" else -1)
             for sg in settings.segments if sg.depth in ("toward", "away")} if with_depth else {}
    image = ((settings.image_width, settings.image_height)
             if settings.image_width > 0 and settings.image_height > 0 else None)
    focal = focal_px(settings.focal_35mm, image) if image and settings.focal_35mm > 0 else None
    obs = formats.Observation(landmarks=lms, parallel=tuple(sg.segment for sg in settings.segments if sg.parallel),
                              population=settings.population, image=image, depth=depth, focal_px=focal,
                              click_sd_px=settings.click_sd_px if settings.click_sd_px > 0 else None)
    return formats.observation_to_dict(obs)


#: The diagonal (mm) of a 36 x 24 mm frame: a 35 mm-equivalent focal length is relative to it.
FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)


def focal_px(focal_35mm: float, image) -> float:
    """Pixels of a 35 mm-equivalent focal length on a photo of ``image`` = (width, height) pixels."""
    return float(focal_35mm) / FRAME_DIAGONAL_MM * math.hypot(*image)


def focal_35mm(focal_px_: float, image) -> float:
    """The inverse of :func:`focal_px`."""
    return float(focal_px_) * FRAME_DIAGONAL_MM / math.hypot(*image)


#: Import Landmarks' formats: (identifier, label, description); AUTO tells them apart by their keys.
IMPORT_FORMATS = (
    ("AUTO", "Detect", "Tell the format from the file's contents"),
    ("ANTHROPOSE", "Anthropose", "anthropose.observation/1 (Export Landmarks, the CLI, the harness)"),
    ("COCO", "COCO keypoints", "COCO person keypoints (17); of a file with several images, the photo's own"),
    ("OPENPOSE", "OpenPose", "OpenPose JSON: people[].pose_keypoints_2d, BODY_25 or COCO-18"),
    ("MEDIAPIPE", "MediaPipe", "MediaPipe Pose's 33 landmarks, normalised (with the image size) or pixels"),
)

_FORMAT_LABEL = {f[0]: f[1] for f in IMPORT_FORMATS}


def read_observation(path, source: str | None = None, photo_size=None, fmt: str = "AUTO", person: int = -1,
                     image_name: str | None = None) -> tuple[formats.Observation, str]:
    """Read and validate a landmarks file of any :data:`IMPORT_FORMATS` in full; UserError if it cannot be used.

    A keypoint file (COCO, OpenPose, MediaPipe) becomes an observation dict through ``estimator.keypoints``
    (``person`` -1 takes the most complete person; ``image_name`` picks a COCO file's image), and every file
    then goes through the one parser, ``formats.parse_observation``.  ``photo_size`` = (width, height) of the
    loaded photo: it scales normalised MediaPipe landmarks, and landmarks far outside it, or a file made for
    a photo of another size, become warnings in the returned observation.

    Returns
    -------
    obs : formats.Observation
    note : str
        Which person of a keypoint file was taken (empty for an Anthropose file).
    """
    source = source or os.path.basename(str(path))
    try:
        data = fileio.read_json(path, max_bytes=MAX_IMPORT_BYTES)
    except AnthroposeError as e:
        hint = (f"; export landmarks from Anthropose or the CLI to see the expected "
                f"'{formats.OBSERVATION_FORMAT}' format" if "not valid JSON" in str(e) else "")
        raise UserError(f"{e}{hint}") from None
    if fmt == "AUTO":
        try:
            fmt = keypoints.detect_format(data).upper()
        except AnthroposeError:
            fmt = "ANTHROPOSE"  # the parser below names what is wrong with it as an observation
    note = ""
    if fmt == "ANTHROPOSE":
        if isinstance(data, list) and len(data) == 1:
            data = data[0]
        if not isinstance(data, dict):
            raise UserError(f"{source} holds a JSON {type(data).__name__}, not an observation object "
                            f"('{formats.OBSERVATION_FORMAT}' with a 'landmarks' mapping)")
    else:
        try:
            data, note = keypoints.observation_from_keypoints(data, fmt.lower(), None if person < 0 else person,
                                                              image_name=image_name, image_size=photo_size)
        except AnthroposeError as e:
            raise UserError(f"{source} read as {_FORMAT_LABEL[fmt]}: {e}") from None
    try:
        obs = formats.parse_observation(data)
    except AnthroposeError as e:
        what = f" read as {_FORMAT_LABEL[fmt]}" if fmt != "ANTHROPOSE" else ""
        raise UserError(f"{source}{what}: {e}") from None
    if photo_size is not None:
        w, h = photo_size
        if obs.image is not None and tuple(obs.image) != (w, h):
            obs.warnings.append(f"the landmarks were clicked on a {obs.image[0]}x{obs.image[1]} image but the photo "
                                f"is {w}x{h}: check that they belong to this photo")
        obs.warnings.extend(formats.landmarks_outside(obs.landmarks, (w, h)))
    return obs, note


def apply_observation(settings, obs: formats.Observation):
    """Replace landmarks, marks, forced depths and population by a validated observation's.

    Only assignments of checked values: nothing here can fail half way.
    """
    props.ensure(settings)
    for lm in settings.landmarks:
        v = obs.landmarks.get(lm.site)
        lm.placed = v is not None
        if v is not None:
            lm.x, lm.y = float(v[0]), float(v[1])
    par = set(obs.parallel)
    for sg in settings.segments:
        sg.parallel = sg.segment in par
        d = obs.depth.get(sg.segment, 0)
        sg.depth = "toward" if d > 0 else "away" if d < 0 else ""
    settings.population = obs.population
    if obs.image is not None and settings.image is None:
        settings.image_width, settings.image_height = obs.image
    if obs.focal_px is not None and obs.image is not None:
        settings.focal_35mm = focal_35mm(obs.focal_px, obs.image)
    if obs.click_sd_px is not None:
        settings.click_sd_px = obs.click_sd_px


def image_size(settings):
    """Photo size in pixels: the loaded image, else the imported observation's, else the landmarks' extent."""
    img = settings.image
    if img is not None and img.size[0] > 0:
        return int(img.size[0]), int(img.size[1])
    if settings.image_width > 0 and settings.image_height > 0:
        return settings.image_width, settings.image_height
    xs = [lm.x for lm in settings.landmarks if lm.placed] or [100.0]
    ys = [lm.y for lm in settings.landmarks if lm.placed] or [100.0]
    return int(max(xs) * 1.2) + 1, int(max(ys) * 1.2) + 1


def check_ready(settings) -> formats.Observation:
    """The scene's observation as the estimator parses it; UserError with the parser's message if it is refused.

    The estimator's own parser and minimum (``formats.parse_observation``, ``formats.MIN_SITES``) decide, so
    the add-on refuses exactly what an estimate would, with the same words; only the count gets an artist's
    hint (where to place more).
    """
    n = sum(1 for lm in settings.landmarks if lm.placed)
    if n < formats.MIN_SITES:
        raise UserError(f"only {n} landmark(s) placed; place at least {formats.MIN_SITES} (Place Landmarks, or "
                        f"Import Landmarks) - more sites give a better estimate")
    try:
        return formats.parse_observation(observation_from_settings(settings))
    except AnthroposeError as e:
        raise UserError(str(e)) from None


# --- estimator ------------------------------------------------------------------
def run_estimator(observation: dict, max_hypotheses: int = 8, warm_start: dict | None = None,
                  warm_iter: int | None = None, anchor: dict | None = None) -> dict:
    """Call the embedded estimator; AnthroposeError -> UserError.  ``warm_start``: the hypothesis on the
    rig, to re-solve from it (a dragged landmark, a flip) instead of searching from scratch; ``warm_iter``:
    that re-solve's iterations (None: the estimator's default); ``anchor``: the pose a drag started from,
    which its re-solves stay near (None: the warm start)."""
    extra = {} if warm_iter is None else {"warm_iter": int(warm_iter)}
    if anchor is not None:
        extra["anchor"] = anchor
    try:
        from ..estimator.api import estimate
    except ImportError as e:
        raise UserError(f"the estimator is not available in this build ({e}); reinstall the extension") from None
    try:
        return estimate(observation, max_hypotheses=max_hypotheses, warm_start=warm_start, **extra)
    except AnthroposeError as e:
        raise UserError(str(e)) from None
    except Exception as e:  # an estimator bug: a report for the artist, never a traceback
        raise UserError(f"internal estimator error ({type(e).__name__}: {e}); please report it") from None


def load_estimate(settings) -> dict | None:
    if not settings.estimate_json:
        return None
    try:
        return json.loads(settings.estimate_json)
    except ValueError:
        return None


def current_hypothesis(settings):
    """The shown hypothesis (the index clamped to the list), or None.  Parsed once per estimate and index, not on
    every redraw: the dict is shared, for reading only."""
    return _hypothesis(settings.estimate_json, settings.hypothesis_index) if settings.estimate_json else None


@functools.lru_cache(maxsize=8)
def _hypothesis(estimate_json: str, index: int):
    try:
        hyps = json.loads(estimate_json)["hypotheses"]
        return hyps[min(max(index, 0), len(hyps) - 1)] if hyps else None
    except (ValueError, KeyError, TypeError, IndexError):
        return None


#: A click farther than this (photo pixels) from the rig, and than twice the pose's RMS, is worth a second look.
FAR_CLICK_PX = 4.0


def farthest_click(hyp) -> tuple[str, float, bool] | None:
    """``(site, pixels, worth a look)`` of the click the hypothesis fits worst (from its ``residuals_px``), or
    None when the hypothesis has none (an estimate made before they were written)."""
    res = hyp.get("residuals_px") if isinstance(hyp, dict) else None
    if not isinstance(res, dict) or not res:
        return None
    try:
        px = {site: math.hypot(float(d[0]), float(d[1])) for site, d in res.items()}
    except (TypeError, ValueError, IndexError):
        return None
    site = max(px, key=px.get)
    rms = float(hyp.get("rms_px", 0.0) or 0.0)
    return site, px[site], px[site] > max(FAR_CLICK_PX, 2.0 * rms)


def far_click(settings):
    """``(site, (du, dv))`` of the click the shown hypothesis misses enough to name (:func:`farthest_click`),
    for the overlay, or None."""
    hyp = current_hypothesis(settings)
    far = farthest_click(hyp) if hyp is not None else None
    if far is None or not far[2]:
        return None
    du, dv = hyp["residuals_px"][far[0]]
    return far[0], (float(du), float(dv))


#: A segment whose direction moved less than this between two hypotheses is "the same" in their comparison.
SAME_DIRECTION_DEG = 15.0


def _direction(hyp: dict, seg: str):
    import numpy as np
    d = np.asarray(hyp["frames"][seg], float) @ np.asarray(skeleton.REST_DIRECTION[seg], float)
    return d / np.linalg.norm(d)


def hypothesis_differences(top: dict, hyp: dict, max_items: int = 3) -> str:
    """What ``hyp`` does differently from the ``top`` hypothesis, for the list: ``"R forearm toward ·
    L shank away"`` (segments whose far end flipped toward/away from the camera), else the segments that
    turned most (``"L forearm turned 40°"``); the biggest changes first, at most ``max_items``."""
    import numpy as np
    if hyp is top:
        return "best fit"
    changes = []  # (angle in degrees, text)
    for seg in skeleton.SEGMENT_NAMES:
        try:
            ang = math.degrees(math.acos(float(np.clip(_direction(top, seg) @ _direction(hyp, seg), -1, 1))))
        except (KeyError, TypeError, ValueError):
            ang = 0.0
        a, b = top.get("depth", {}).get(seg, ""), hyp.get("depth", {}).get(seg, "")
        if a != b:
            changes.append((ang, f"{skeleton.segment_label(seg)} {b or 'in plane'}", True))
        elif ang >= SAME_DIRECTION_DEG:
            changes.append((ang, f"{skeleton.segment_label(seg)} turned {ang:.0f}°", False))
    flips = [c for c in changes if c[2]]
    pick = sorted(flips or changes, key=lambda c: -c[0])
    if not pick:
        return f"same pose within {SAME_DIRECTION_DEG:.0f}°"
    text = " · ".join(c[1] for c in pick[:max_items])
    return text + (f" · +{len(pick) - max_items} more" if len(pick) > max_items else "")


def store_estimate(settings, est: dict):
    settings.estimate_json = json.dumps(est)
    settings.hypotheses.clear()
    hyps = est.get("hypotheses", [])
    for h in hyps:
        item = settings.hypotheses.add()
        item.rank = int(h.get("rank", len(settings.hypotheses) - 1))
        item.cost = float(h.get("cost", 0.0))
        item.rms_px = float(h.get("rms_px", 0.0))
        item.summary = hypothesis_differences(hyps[0], h)


# --- rig --------------------------------------------------------------------------
def rig_usable(context, obj) -> bool:
    return (obj is not None and obj.type == "ARMATURE" and obj.name in context.scene.objects)


def ensure_rig(context, settings, hyp, notes: list):
    """The settings' armature, updated; recreated (with a note) if the user deleted it."""
    from . import rig
    obj = settings.rig
    if obj is not None and not rig_usable(context, obj):
        notes.append(f"the Anthropose armature '{obj.name}' is no longer in the scene (deleted or not an "
                     f"armature): created a new one")
        obj = None
    elif obj is None and settings.estimate_json and settings.get("had_rig"):
        notes.append("the Anthropose armature was deleted: created a new one")
    if obj is None:
        obj = rig.build_rig(RIG_NAME, hyp["lengths"], settings.stature, collection=context.scene.collection)
    else:
        missing = [rig.BONE_NAMES[s] for s in skeleton.SEGMENT_NAMES
                   if rig.BONE_NAMES[s] not in obj.data.bones and s not in obj.data.bones]
        if missing:
            notes.append(f"bone(s) {', '.join(missing)} were renamed or deleted in '{obj.name}': recreated them "
                         f"(bones are matched by name)")
        rig.update_rig(obj, hyp["lengths"], settings.stature)
    settings.rig = obj
    settings["had_rig"] = True
    return obj


def apply_hypothesis(context, settings, notes: list | None = None):
    """Size, pose and frame the rig for the chosen hypothesis; the rig becomes active."""
    from . import rig
    notes = [] if notes is None else notes
    hyp = current_hypothesis(settings)
    if hyp is None:
        raise UserError("no estimate yet: run Estimate first")
    obj = ensure_rig(context, settings, hyp, notes)
    rig.pose_rig(obj, hyp, settings.stature)
    img = settings.image
    W, H = image_size(settings)
    cam = settings.camera if (settings.camera is not None and settings.camera.type == "CAMERA"
                              and settings.camera.name in context.scene.objects) else None
    had_photo = cam is not None
    cam = rig.camera_for_estimate(hyp, W, H, settings.stature, camera=cam, rig=obj, scene=context.scene,
                                  collection=context.scene.collection)
    if not had_photo and img is not None:
        attach_photo(cam, img)
    settings.camera = cam
    context.scene.camera = cam
    vl = context.view_layer
    for o in vl.objects:
        if o.select_get():
            o.select_set(False)
    obj.select_set(True)
    vl.objects.active = obj
    return obj, notes


def reapply(context, settings):
    if settings.running or current_hypothesis(settings) is None or not rig_usable(context, settings.rig):
        return
    apply_hypothesis(context, settings)


# --- photo / camera ------------------------------------------------------------
def attach_photo(cam, image):
    cd = cam.data  # the Anthropose camera: its first background image is the photo
    bg = cd.background_images[0] if len(cd.background_images) else cd.background_images.new()
    bg.image = image
    bg.source = "IMAGE"
    bg.frame_method = "STRETCH"
    bg.display_depth = "BACK"
    bg.alpha = 1.0
    cd.show_background_images = True


#: Largest photo Load Photo accepts: 64 megapixels and 16384 pixels a side.  Blender keeps a
#: loaded image as 4 floats a pixel for display: a 20000x20000 photo took 1.5 GB and 14 s.
MAX_PHOTO_SIDE = 16384
MAX_PHOTO_PIXELS = 64_000_000


def photo_too_large(w: int, h: int) -> str | None:
    """The message when a w x h photo is over the limits, else None."""
    if max(w, h) > MAX_PHOTO_SIDE or w * h > MAX_PHOTO_PIXELS:
        return (f"the photo is {w}x{h} pixels, more than Anthropose loads ({MAX_PHOTO_SIDE} pixels a side, "
                f"{MAX_PHOTO_PIXELS // 1_000_000} megapixels): scale it down (landmarks need no more than about "
                f"4000 pixels) and load it again")
    return None


def setup_photo_camera(context, settings, image):
    """Ortho camera looking along +Y with the photo as its background, resolution = photo."""
    import bpy
    from mathutils import Euler, Vector
    scene = context.scene
    cam = settings.camera
    if cam is None or cam.type != "CAMERA" or cam.name not in scene.objects:
        cd = bpy.data.cameras.new("Anthropose Camera")
        cam = bpy.data.objects.new("Anthropose Camera", cd)
        scene.collection.objects.link(cam)
    W, H = int(image.size[0]), int(image.size[1])
    cd = cam.data
    cd.type = "ORTHO"
    cd.sensor_fit = "AUTO"
    if not settings.estimate_json:  # before an estimate: frame a person of the chosen stature
        cd.ortho_scale = settings.stature * 1.3 * max(W, H) / H
        cam.location = Vector((0.0, -10.0 * settings.stature, 0.0))
        cam.rotation_euler = Euler((math.pi / 2, 0.0, 0.0))
        cd.clip_end = 40.0 * settings.stature
    attach_photo(cam, image)
    scene.render.resolution_x, scene.render.resolution_y = W, H
    scene.render.resolution_percentage = 100
    scene.camera = cam
    settings.camera = cam
    settings.image = image
    settings.image_width, settings.image_height = W, H
    return cam


def view_through_camera(context):
    screen = getattr(context, "screen", None)
    if screen is None:
        return
    for area in screen.areas:
        if area.type == "VIEW_3D":
            for space in area.spaces:
                if space.type == "VIEW_3D":
                    space.region_3d.view_perspective = "CAMERA"
            area.tag_redraw()
