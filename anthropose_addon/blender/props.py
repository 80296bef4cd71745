"""Property groups: everything the artist sets lives in the .blend.

Attached in :func:`register` (Rigify style): ``Scene.anthropose`` holds the
photo, the landmarks (pixels in the photo, origin top-left, y down), the
parallel marks and forced depths per segment, the stature, the estimate (its
JSON, as the estimator returned it) and the chosen hypothesis.
"""

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

from ..estimator import skeleton
from ..estimator.anthropometry import DEFAULT_POPULATION, POPULATION_LABELS

#: The clickable sites (:data:`skeleton.CLICKABLE_SITES`) in the order Place Landmarks asks for them:
#: head down, then each limb from the body outward.
GUIDED_ORDER = ("vx", "ly", "ry", "at", "sp", "wt",
                "ls", "le", "lw", "lhd", "rs", "re", "rw", "rhd",
                "lh", "lk", "la", "lf", "rh", "rk", "ra", "rf")
assert sorted(GUIDED_ORDER) == sorted(skeleton.CLICKABLE_SITES), "GUIDED_ORDER must order the clickable sites"
#: The Population menu: the estimator's populations with their labels.
POPULATIONS = tuple((name, label, desc) for name, (label, desc) in POPULATION_LABELS.items())


def _on_stature(self, context):
    from . import state
    try:
        state.reapply(context, self)
    except Exception:  # never raise from a property update; the next estimate re-applies it
        pass


def _on_hypothesis(self, context):
    from . import state
    try:
        state.reapply(context, self)
    except Exception:
        pass


class AnthroposeLandmark(bpy.types.PropertyGroup):
    site: StringProperty(name="Site")
    x: FloatProperty(name="X", description="Pixels from the photo's left edge")
    y: FloatProperty(name="Y", description="Pixels from the photo's top edge")
    placed: BoolProperty(name="Placed", default=False)


class AnthroposeSegment(bpy.types.PropertyGroup):
    segment: StringProperty(name="Segment")
    parallel: BoolProperty(name="Parallel", description="Lies nearly parallel to the image plane", default=False)
    depth: StringProperty(name="Forced depth", default="",
                          description='"toward"/"away": the distal end forced nearer/farther than the proximal; '
                                      '"" lets the estimate decide')


class AnthroposeHypothesis(bpy.types.PropertyGroup):
    rank: IntProperty(name="Rank")
    cost: FloatProperty(name="Cost")
    rms_px: FloatProperty(name="RMS (px)")
    summary: StringProperty(name="Differs by", description="What this hypothesis does differently from the best")


def _armature_only(self, obj):
    return obj.type == "ARMATURE"


def _preset_items():
    from . import bone_maps
    items = [("AUTO", "Auto-detect", "Pick the preset that finds the most bones")]
    items += [(k, m.name, m.description) for k, m in bone_maps.load_presets().items()]
    items.append(("CUSTOM", "Loaded Map", "The bone map loaded with Load Map"))
    return tuple(items)


PRESET_ITEMS = _preset_items()


class AnthroposeRetarget(bpy.types.PropertyGroup):
    """Apply to Rig: the artist's own armature and how to pose it (see ``retarget.py``)."""
    target: PointerProperty(name="Target", type=bpy.types.Object, poll=_armature_only,
                            description="Your character's armature, to pose like the estimate")
    preset: EnumProperty(name="Preset", items=PRESET_ITEMS, default="AUTO",
                         description="Which bone of your rig is which")
    match_proportions: BoolProperty(name="Match Proportions", default=False,
                                    description="Scale the mapped bones (pose-bone scale) to the estimate's "
                                                "lengths at the set stature; off: keep your rig's proportions")
    keyframe: BoolProperty(name="Insert Keyframe", default=False,
                           description="Key the posed bones on the current frame")
    placement: EnumProperty(name="Placement", default="KEEP",
                            items=(("KEEP", "Keep in Place", "Only rotate: the object and the hips stay put"),
                                   ("ESTIMATE", "Move Hips to Estimate",
                                    "Move the hips bone onto the estimate's pelvis (lines up with the photo)")))
    custom_map: StringProperty(name="Loaded map", description="The bone map loaded from a file (JSON)")
    custom_map_name: StringProperty(name="Loaded map name")
    report: StringProperty(name="Last run", description="What the last Apply to Rig did")
    unmapped: StringProperty(name="Unmapped bones", description="JSON list: bones the last run left alone")


class AnthroposeSettings(bpy.types.PropertyGroup):
    image: PointerProperty(name="Photo", type=bpy.types.Image)
    image_width: IntProperty(name="Width", description="Photo width in pixels", default=0, min=0)
    image_height: IntProperty(name="Height", description="Photo height in pixels", default=0, min=0)
    focal_35mm: FloatProperty(name="Focal Length", default=0.0, min=0.0, max=5000.0, soft_max=300.0, precision=1,
                              description="The photo's focal length, 35 mm equivalent (its EXIF "
                                          "FocalLengthIn35mmFilm), in mm. 0: unknown, the photo is treated as seen "
                                          "from far (orthographic). Given, the estimate and the camera use a "
                                          "perspective camera: better for photos taken from a few metres")
    camera: PointerProperty(name="Camera", type=bpy.types.Object)
    rig: PointerProperty(name="Armature", type=bpy.types.Object)
    landmarks: CollectionProperty(type=AnthroposeLandmark)
    segments: CollectionProperty(type=AnthroposeSegment)
    active_site: IntProperty(name="Next site", default=0)
    stature: FloatProperty(name="Stature", default=1.75, min=0.3, max=3.0, unit="LENGTH",
                           description="Standing height of the rig (the photo fixes proportions only)",
                           update=_on_stature)
    population: EnumProperty(name="Population", items=POPULATIONS, default=DEFAULT_POPULATION)
    click_sd_px: FloatProperty(name="Click Precision", default=0.0, min=0.0, max=10000.0, soft_max=50.0, precision=1,
                               subtype="PIXEL",
                               description="How far your clicks may be off the joints, in the photo's pixels (a "
                                           "standard deviation). 0: not said (fitted as clicks of unknown "
                                           "precision, 3 px for a person 400 px tall). Give 1 px for clicks "
                                           "you placed exactly on the joints; raise it for rough clicks, "
                                           "imported annotations or detector keypoints, a small or blurry "
                                           "photo, joints hidden by clothes: the estimate then trusts the "
                                           "body's proportions and natural poses more, instead of tilting "
                                           "limbs to fit the clicks' errors")
    estimate_json: StringProperty(name="Estimate", description="The last estimate (anthropose.estimate/1)")
    hypotheses: CollectionProperty(type=AnthroposeHypothesis)
    hypothesis_index: IntProperty(name="Hypothesis", default=0, min=0, update=_on_hypothesis)
    running: BoolProperty(name="Estimating", default=False, options={"SKIP_SAVE"})
    show_overlay: BoolProperty(name="Show landmarks", default=True)
    show_labels: BoolProperty(name="Labels", default=True)
    retarget: PointerProperty(type=AnthroposeRetarget)


class AnthroposeUIState(bpy.types.PropertyGroup):
    """Transient UI state (``WindowManager.anthropose_ui``, Rigify style): not in the .blend, not undone."""
    placing_site: StringProperty(name="Placing site", description="The landmark Place Landmarks asks for next (the overlay rings it)")
    drag_site: StringProperty(name="Dragged site", description="The landmark being dragged in Place Landmarks")
    drag_status: StringProperty(name="Drag", description="Whether the rig follows the dragged landmark")
    last_drag: StringProperty(name="Last drag", description="How the rig followed the last dragged landmark")


CLASSES = (AnthroposeLandmark, AnthroposeSegment, AnthroposeHypothesis, AnthroposeRetarget, AnthroposeSettings,
           AnthroposeUIState)


def ensure(settings):
    """Create the landmark and segment entries once (never from draw())."""
    have = {lm.site for lm in settings.landmarks}
    for s in GUIDED_ORDER:
        if s not in have:
            settings.landmarks.add().site = s
    have = {sg.segment for sg in settings.segments}
    for s in skeleton.SEGMENT_NAMES:
        if s not in have:
            settings.segments.add().segment = s
    return settings


def landmark(settings, site):
    for lm in settings.landmarks:
        if lm.site == site:
            return lm
    return None


def segment(settings, seg):
    for sg in settings.segments:
        if sg.segment == seg:
            return sg
    return None


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.anthropose = PointerProperty(type=AnthroposeSettings)
    bpy.types.WindowManager.anthropose_ui = PointerProperty(type=AnthroposeUIState)


def ui_state(context):
    """The WindowManager's transient Anthropose UI state, or None (a context without a window manager)."""
    wm = getattr(context, "window_manager", None)
    return getattr(wm, "anthropose_ui", None)


def unregister():
    del bpy.types.WindowManager.anthropose_ui
    del bpy.types.Scene.anthropose
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
