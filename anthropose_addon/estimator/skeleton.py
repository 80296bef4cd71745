"""The stick model (SM) of Barron & Kakadiaris 2001, §3.2, Tables 1 and 2.

This module is the one definition of the skeleton: every other part of
Anthropose (statistics, solver, Blender rig, evaluation harness) reads its
sites, segments, joints and degrees of freedom from here.

Conventions
-----------
Body frame (the subject's coordinate system, origin at the waist joint ``wt``):
    x points to the subject's **left**, y **up**, z **forward** (anterior).
    It is right-handed (left x up = forward).

Camera frame (used by the estimate):
    x right, y up, z toward the camera.  A subject who faces the camera with
    the identity global rotation therefore has its left side on the image's
    right, as in a photo of a person facing you.

Rest pose (all joint angles zero):
    the anatomical position: standing upright, arms hanging at the sides with
    the palms forward, feet pointing forward.  Every segment frame is then
    aligned with the body frame, and each segment points along its fixed rest
    direction ``REST_DIRECTION`` (a unit vector in that frame).  Joint limits
    from the clinical literature are measured from this posture, so the
    angles are zero where the goniometer reads zero.

Joint rotations:
    a joint rotates its child segment relative to its parent segment's frame.
    With the DOFs of a joint listed in order ``(d1, d2, d3)``,
    ``R_joint = R(a1, θ1) @ R(a2, θ2) @ R(a3, θ3)`` (intrinsic rotations; the
    order follows Table 2 read left to right) and the child frame is
    ``R_child = R_parent @ R_joint``.  Each DOF's axis ``a`` is a body axis
    with a sign chosen so that a **positive angle is the named anatomical
    motion on both sides** (flexion, abduction, external rotation, ...): the
    right side's axes are the left side's mirrored through the sagittal plane,
    which is what Table 2's ``R-x``/``R-z`` entries express.

Table 2's axes and ours:
    the paper's local frames put z along each segment (its ``Tz`` is the
    length DOF), y medio-lateral (knee and elbow flexion are ``R-y``/``Ry``)
    and x antero-posterior.  We keep Table 2's DOF counts and orders and map
    paper (x, y, z) to (antero-posterior, medio-lateral, long axis).  Table 2
    prints ``Tz*Ry*Rz*x`` for ``sp``; Table 6 gives ``sp`` three angles, so we
    read it as ``Tz*Ry*Rz*Rx``, the same order as ``wt``.  For the ankle
    (``Tx*Rz*Rx*Ry``) the foot's long axis is horizontal; we use the parent
    (shank) frame's axes: axial (vertical), antero-posterior, medio-lateral.

Sites:
    the 23 landmarks of §3.2 plus two points that end segments but are not
    landmarks in the paper: ``vx`` (vertex, the top of the head, where ``HD``
    ends; LSP and COCO-style annotations call it "head top") and ``pv`` (the
    pelvis centre, where ``LT`` ends and both ``LHP``/``RHP`` start).  ``lc``
    and ``rc`` (the sterno-clavicular joints) sit at ``sp``.

    Every site is defined as a person clicking a photo places it
    (:data:`SITE_DEFINITIONS`, the one table of definitions): the limb sites
    are joint *centres* (glenohumeral, elbow, wrist, hip, knee, ankle), as
    COCO/MPII annotators click them, not the bony landmarks anthropometric
    surveys measure between; the length statistics are derived for these
    definitions (docs/anthropometry.md).  The clavicle segment ``LC`` runs
    from the sternal notch to the shoulder joint centre, whose ~5 cm drop
    below the notch is not represented (its rest direction stays lateral).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "PAPER_SITES", "SITES", "SITE_DESCRIPTIONS", "SITE_DEFINITIONS", "SITE_DEFINITION_SD", "SITE_CONVENTION_SD", "SEGMENTS", "SEGMENT_NAMES", "JOINTS", "DOFS",
    "SYMMETRIC_PAIRS", "LENGTH_TYPES", "Segment", "Joint", "Dof", "CHAINS", "RIGID_BODIES", "RigidBody",
    "site_chain", "joint_chain", "segment_sites",
    "site_index", "segment_index", "segment_of_site", "REST_DIRECTION",
    "rest_sites", "model_stature", "mirror_name", "PART_NAMES", "segment_side", "segment_part", "segment_label",
]

#: The 23 landmarks of §3.2: 17 joints (Table 2) and 6 other landmarks.
PAPER_SITES: tuple[str, ...] = (
    "wt", "sp", "at", "lc", "rc", "ls", "rs", "le", "re", "lw", "rw",
    "lh", "rh", "lk", "rk", "la", "ra", "ly", "ry", "lhd", "rhd", "lf", "rf",
)

#: Every point of the model: the paper's 23 sites, then ``vx`` and ``pv``.
SITES: tuple[str, ...] = PAPER_SITES + ("vx", "pv")

#: Short name of each site (shown while clicking, e.g. the Blender status bar).
SITE_DESCRIPTIONS: dict[str, str] = {
    "wt": "waist (navel level, midline; the root)",
    "sp": "sternal notch (base of the neck, midline)",
    "at": "head pivot (ear level, midline)",
    "lc": "left sterno-clavicular joint (at sp)",
    "rc": "right sterno-clavicular joint (at sp)",
    "ls": "left shoulder joint centre", "rs": "right shoulder joint centre",
    "le": "left elbow joint centre", "re": "right elbow joint centre",
    "lw": "left wrist joint centre", "rw": "right wrist joint centre",
    "lh": "left hip joint centre", "rh": "right hip joint centre",
    "lk": "left knee joint centre", "rk": "right knee joint centre",
    "la": "left ankle joint centre", "ra": "right ankle joint centre",
    "ly": "left eye (pupil)", "ry": "right eye (pupil)",
    "lhd": "left middle-finger knuckle", "rhd": "right middle-finger knuckle",
    "lf": "tip of the left foot", "rf": "tip of the right foot",
    "vx": "top of the head (vertex)",
    "pv": "pelvis centre (between the hip joints; not clicked)",
}

#: How each site is defined: where a person clicking a photo (and a COCO/MPII/LSP
#: annotator) places it, and the anatomical point the length statistics use
#: (tools/derive_anthropometry.py, docs/anthropometry.md).  Limb sites are
#: joint *centres*, not the bony landmarks anthropometric surveys measure
#: between (acromion, radiale, stylion, ...).  Left sites are given; a right
#: site is its mirror image.
SITE_DEFINITIONS: dict[str, str] = {
    "wt": "Waist: on the midline at navel (omphalion) level, midway between front and back; the middle of "
          "the waist between the outlines of the ribs and the hips. Survey point: waist height at omphalion.",
    "sp": "Sternal notch (suprasternale): the top of the breastbone between the inner ends of the collarbones, "
          "where the neck meets the chest on the midline (LSP 'neck', MPII 'thorax').",
    "at": "Head pivot: on the midline at the level of the tragion (the flap in front of the ear canal), i.e. "
          "between the ears (COCO 'ear' is the tragion on each side).",
    "lc": "Sterno-clavicular joint: coincides with sp in this model.",
    "ls": "Shoulder joint centre (glenohumeral): the centre of the ball of the upper arm bone, about 5 cm "
          "below the bony top of the shoulder (acromion) and under its outer edge; the middle of the "
          "shoulder's rounded outline, not its top (COCO/MPII 'shoulder').",
    "le": "Elbow joint centre: midway between the two bony knobs either side of the elbow (humeral "
          "epicondyles), on the hinge axis; the middle of the elbow (COCO/MPII 'elbow').",
    "lw": "Wrist joint centre: midway between the bony bumps either side of the wrist (radial and ulnar "
          "styloids); the middle of the wrist (COCO/MPII 'wrist').",
    "lh": "Hip joint centre: the centre of the ball of the thigh bone (femoral head), level with the top of "
          "the greater trochanter (a few cm above the crotch) and about 8 cm from the midline; inside the "
          "hip outline, not on the iliac crest or the outer hip (COCO/MPII 'hip').",
    "lk": "Knee joint centre: midway between the femoral epicondyles; from the front, about the middle of "
          "the kneecap (COCO/MPII 'knee').",
    "la": "Ankle joint centre: at the level of the ankle-bone bumps (malleoli), midway between inner and "
          "outer (COCO/MPII 'ankle').",
    "ly": "Eye: the pupil (COCO 'eye').",
    "lhd": "Hand: the knuckle of the middle finger (centre of the 3rd metacarpo-phalangeal joint), at the "
           "base of the middle finger on the back of the hand.",
    "lf": "Toe tip: the front end of the foot (tip of the longest toe, or of the shoe).",
    "vx": "Head top: the highest point of the skull along the head's own axis, on the hair outline "
          "(LSP/MPII 'head top').",
    "pv": "Pelvis centre: midway between the two hip joint centres; derived, never clicked.",
}
#: How far, 1 SD in statures, the place of a site varies between the people and the skeletons that define it,
#: beyond a click's own error; unlisted sites (joint centres, which annotators agree on; the eyes): 0.
#: The objective weighs each click by it (:func:`.objective.definition_weights`).
#:
#: * ``sp``, the neck base: LSP annotators click it 0.22 shoulder widths above the line of the shoulder joint
#:   centres, LSP-extended ones 0.11 (docs/anthropometry.md §8), the CMU skeletons put it 0.21 below (a shoulder
#:   width is ~0.2 statures).
#:
#: The waist, the head pivot, the knuckles and the toe tips are vague too, and weighing them down helped the bench
#: with every site clicked (docs/solver.md), but the warm re-solves then lost their footing: with the waist and
#: head pivot a 5 px wrist drag changed the clavicle's length by 6 % (the rig jumped on release); with the knuckles
#: and toes a warm flip of both forearms left one in the image plane (since objective.FORCED_MARGIN it does not,
#: but on the bench they then gained nothing).  Left at 0 until the warm re-solve holds the lengths the artist did
#: not touch.
SITE_DEFINITION_SD: dict[str, float] = {"sp": 0.045}
#: A site placed by convention, 1 SD in statures along its segment: where a click of it lands varies this much
#: between the conventions people and skeletons follow, so a clicked one widens its segment's length prior
#: (:func:`.lengths.proportion_prior`); unclicked, it adds nothing (docs/anthropometry.md §1b).
#:
#: * ``lf``/``rf``, the toe tip: the model's is the anatomical one, 0.122 statures from the ankle (a shoe tip on
#:   the floor; a click on the shoe's tip lies further on); motion-capture skeletons end the foot at their
#:   forefoot markers: on the prior side of the split the calibrated CMU skeletons a median 0.107 statures from
#:   the ankle (0.084-0.125 per clip), the retargeted dummy 0.086.  0.010 statures (17 mm at the ANSUR mean
#:   stature) puts the calibrated skeletons' toe within 1.5 SDs; 0.017 (the dummy's within two) gave the same
#:   bench figures and cost the synthetic eval more (docs/solver.md).  Their feet also point higher:
#:   :data:`.limits.DEFINITION_SLACK_DEG`.
SITE_CONVENTION_SD: dict[str, float] = {"lf": 0.010, "rf": 0.010}

for _s in SITES:
    if _s not in SITE_DEFINITIONS and _s[0] == "r":
        SITE_DEFINITIONS[_s] = SITE_DEFINITIONS["l" + _s[1:]].replace("Left", "Right")
del _s


@dataclass(frozen=True)
class Segment:
    """One segment of Table 1: a rigid stick from ``proximal`` to ``distal``.

    ``joint`` is the Table 2 joint that rotates this segment relative to
    ``parent`` (None for segments rigidly attached to their parent, and for
    the root segment ``LT``).  ``chain`` is the limb it belongs to
    (:data:`CHAINS`): once the torso is placed, the limbs' poses do not
    interact (the tree of §3.2), which is what Step 3 (§4.4) relies on.
    """

    id: str
    name: str
    proximal: str
    distal: str
    parent: str | None
    joint: str | None
    chain: str


#: The limbs ("chains") of the tree, torso first: every segment belongs to one (:attr:`Segment.chain`).
CHAINS: tuple[str, ...] = ("torso", "head", "left arm", "right arm", "left leg", "right leg")


# Topological order: every parent precedes its children.
SEGMENTS: tuple[Segment, ...] = (
    Segment("LT", "Lower torso", "wt", "pv", None, None, "torso"),
    Segment("LHP", "Left hip", "pv", "lh", "LT", None, "torso"),
    Segment("RHP", "Right hip", "pv", "rh", "LT", None, "torso"),
    Segment("UT", "Upper torso", "wt", "sp", "LT", "wt", "torso"),
    Segment("NK", "Neck", "sp", "at", "UT", "sp", "head"),
    Segment("HD", "Head", "at", "vx", "NK", "at", "head"),
    Segment("LY", "Left eye", "at", "ly", "HD", None, "head"),
    Segment("RY", "Right eye", "at", "ry", "HD", None, "head"),
    Segment("LC", "Left clavicle", "lc", "ls", "UT", "lc", "torso"),
    Segment("RC", "Right clavicle", "rc", "rs", "UT", "rc", "torso"),
    Segment("LUA", "Left upper arm", "ls", "le", "LC", "ls", "left arm"),
    Segment("RUA", "Right upper arm", "rs", "re", "RC", "rs", "right arm"),
    Segment("LLA", "Left lower arm", "le", "lw", "LUA", "le", "left arm"),
    Segment("RLA", "Right lower arm", "re", "rw", "RUA", "re", "right arm"),
    Segment("LHD", "Left hand", "lw", "lhd", "LLA", "lw", "left arm"),
    Segment("RHD", "Right hand", "rw", "rhd", "RLA", "rw", "right arm"),
    Segment("LUL", "Left upper leg", "lh", "lk", "LHP", "lh", "left leg"),
    Segment("RUL", "Right upper leg", "rh", "rk", "RHP", "rh", "right leg"),
    Segment("LLL", "Left lower leg", "lk", "la", "LUL", "lk", "left leg"),
    Segment("RLL", "Right lower leg", "rk", "ra", "RUL", "rk", "right leg"),
    Segment("LF", "Left foot", "la", "lf", "LLL", "la", "left leg"),
    Segment("RF", "Right foot", "ra", "rf", "RLL", "ra", "right leg"),
)
SEGMENT_NAMES: tuple[str, ...] = tuple(s.id for s in SEGMENTS)

#: What each segment is called: per length type (:data:`LENGTH_TYPES`) a short readable name (the panel's,
#: warnings') and the stem of its Blender bone name (Rigify's where one fits).  Everything else is derived:
#: :func:`segment_side`, :func:`segment_label` ("L forearm") and the rig's bone names (``forearm.L``,
#: ``anthropose_addon.blender.rig.BONE_NAMES``).  docs/skeleton.md tabulates the result.
PART_NAMES: dict[str, tuple[str, str]] = {
    "HD": ("head", "head"), "NK": ("neck", "neck"), "UT": ("upper torso", "spine"), "LT": ("lower torso", "hips"),
    "Y": ("eye", "eye"), "C": ("clavicle", "shoulder"), "UA": ("upper arm", "upper_arm"),
    "LA": ("forearm", "forearm"), "HND": ("hand", "hand"), "HP": ("hip", "pelvis"),
    "UL": ("thigh", "thigh"), "LL": ("shank", "shin"), "F": ("foot", "foot"),
}

#: Sites that coincide with another site by construction: ``lc``/``rc`` sit at ``sp``.
COINCIDENT_SITES: dict[str, str] = {"lc": "sp", "rc": "sp"}
#: Sites no one can click: the pelvis centre is the hips' midpoint, derived.
DERIVED_SITES: tuple[str, ...] = ("pv",)
#: Sites an observation may name: all but the derived ones (``lc``/``rc`` are accepted and become ``sp``).
OBSERVABLE_SITES: tuple[str, ...] = tuple(s for s in SITES if s not in DERIVED_SITES)
#: The distinct sites a user can click (the paper's 23 with lc/rc given as sp, plus the vertex: 22), in
#: :data:`SITES` order.  The one list of "which sites can be clicked".
CLICKABLE_SITES: tuple[str, ...] = tuple(s for s in OBSERVABLE_SITES if s not in COINCIDENT_SITES)


def canonical_site(site: str) -> str:
    """The clickable site standing for ``site``: ``sp`` for ``lc``/``rc``, else ``site`` itself."""
    return COINCIDENT_SITES.get(site, site)


def segment_sites(segment_id: str) -> tuple[str, str]:
    """The (proximal, distal) sites of a segment as they are clicked (:func:`canonical_site` of each).

    Their pixels measure the segment's image; ``pv`` (the hips' midpoint) is not clicked itself.
    """
    s = segment(segment_id)
    return canonical_site(s.proximal), canonical_site(s.distal)


__all__ += ["COINCIDENT_SITES", "DERIVED_SITES", "OBSERVABLE_SITES", "CLICKABLE_SITES", "canonical_site",
            "segment_sites"]

#: Left/right segment pairs whose length ratio is held near 1 (§4.3).
SYMMETRIC_PAIRS: tuple[tuple[str, str], ...] = (
    ("LY", "RY"), ("LC", "RC"), ("LUA", "RUA"), ("LLA", "RLA"), ("LHD", "RHD"),
    ("LHP", "RHP"), ("LUL", "RUL"), ("LLL", "RLL"), ("LF", "RF"),
)

#: The 13 distinct length types when left and right are symmetric, in the
#: order used by the solver's length parameters.  Each maps to its segments.
LENGTH_TYPES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("HD", ("HD",)), ("NK", ("NK",)), ("UT", ("UT",)), ("LT", ("LT",)),
    ("Y", ("LY", "RY")), ("C", ("LC", "RC")), ("UA", ("LUA", "RUA")),
    ("LA", ("LLA", "RLA")), ("HND", ("LHD", "RHD")), ("HP", ("LHP", "RHP")),
    ("UL", ("LUL", "RUL")), ("LL", ("LLL", "RLL")), ("F", ("LF", "RF")),
)

# --- rest directions ------------------------------------------------------
# Foot: ankle centre to the toe tip.  The toe tip is on the floor and the
# ankle centre above it (ANSUR II lateral malleolus height, mean 73 mm men /
# 63 mm women) and ~0.75 foot lengths ahead of it, so the foot points
# forward and ~20 degrees down in the anatomical position.
FOOT_PITCH_DEG = 20.0
# Eye: from the head pivot (tragion level) to the pupil.  ANSUR II: pupils
# 32 mm lateral (interpupillary breadth / 2) and 17 mm above tragion; the
# forward offset is not measured by either survey: ~80 mm (tragion to the
# corneal plane is ~0.4 head lengths; head length 197 mm men).
EYE_OFFSET_MM = (32.0, 17.0, 80.0)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


_fp = math.radians(FOOT_PITCH_DEG)
REST_DIRECTION: dict[str, np.ndarray] = {
    "LT": _unit((0, -1, 0)),
    "LHP": _unit((1, 0, 0)), "RHP": _unit((-1, 0, 0)),
    "UT": _unit((0, 1, 0)), "NK": _unit((0, 1, 0)), "HD": _unit((0, 1, 0)),
    "LY": _unit(EYE_OFFSET_MM),
    "RY": _unit((-EYE_OFFSET_MM[0], EYE_OFFSET_MM[1], EYE_OFFSET_MM[2])),
    "LC": _unit((1, 0, 0)), "RC": _unit((-1, 0, 0)),
    "LUA": _unit((0, -1, 0)), "RUA": _unit((0, -1, 0)),
    "LLA": _unit((0, -1, 0)), "RLA": _unit((0, -1, 0)),
    "LHD": _unit((0, -1, 0)), "RHD": _unit((0, -1, 0)),
    "LUL": _unit((0, -1, 0)), "RUL": _unit((0, -1, 0)),
    "LLL": _unit((0, -1, 0)), "RLL": _unit((0, -1, 0)),
    "LF": _unit((0, -math.sin(_fp), math.cos(_fp))),
    "RF": _unit((0, -math.sin(_fp), math.cos(_fp))),
}


# --- joints and DOFs --------------------------------------------------------
@dataclass(frozen=True)
class Dof:
    """One rotational degree of freedom.

    ``axis`` is a unit body axis (in the parent segment's frame) with the
    sign that makes a positive angle the ``motion`` named; ``negative`` names
    the motion of a negative angle.  Limits are read from
    ``data/joint_limits.csv`` (see :mod:`.limits`).
    """

    joint: str
    name: str
    axis: tuple[float, float, float]
    motion: str
    negative: str

    @property
    def id(self) -> str:
        return f"{self.joint}.{self.name}"


@dataclass(frozen=True)
class Joint:
    """One joint of Table 2: ``parent`` segment (From), ``child`` (To)."""

    id: str
    name: str
    parent: str
    child: str
    priority: int
    dofs: tuple[Dof, ...]


X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def _neg(a):
    return tuple(-c for c in a)


def _spine(joint):
    # Table 2 wt/sp: Ry*Rz*Rx -> flexion (ML), axial rotation, lateral bend (AP).
    return (
        Dof(joint, "flexion", X, "flexion (bend forward)", "extension (bend backward)"),
        Dof(joint, "rotation", Y, "axial rotation to the left", "axial rotation to the right"),
        Dof(joint, "lateral", _neg(Z), "lateral bend to the left", "lateral bend to the right"),
    )


def _side(side):
    """Joints of one side; ``side`` is +1 for left, -1 for right."""
    p = side[0]
    s = 1.0 if p == "l" else -1.0
    ap = (0.0, 0.0, s)        # abduction / elevation / radial deviation axis
    ax = (0.0, s, 0.0)        # external rotation axis (long axis at rest)
    up = p.upper()
    return (
        # Table 2 lc: Rx*Ry -> elevation (AP axis), protraction (vertical axis).
        Joint(f"{p}c", f"{side} clavicle", "UT", f"{up}C", 3, (
            Dof(f"{p}c", "elevation", ap, "elevation", "depression"),
            Dof(f"{p}c", "protraction", _neg(ax), "protraction (forward)", "retraction (backward)"),
        )),
        # Table 2 ls: Rz*Rx*Ry -> axial rotation, abduction, flexion.
        Joint(f"{p}s", f"{side} shoulder", f"{up}C", f"{up}UA", 4, (
            Dof(f"{p}s", "rotation", ax, "external rotation", "internal rotation"),
            Dof(f"{p}s", "abduction", ap, "abduction", "adduction"),
            Dof(f"{p}s", "flexion", _neg(X), "flexion (forward elevation)", "extension"),
        )),
        # Table 2 le: Ry -> flexion.
        Joint(f"{p}e", f"{side} elbow", f"{up}UA", f"{up}LA", 5, (
            Dof(f"{p}e", "flexion", _neg(X), "flexion", "hyperextension"),
        )),
        # Table 2 lw: Ry*Rx*Rz -> flexion, deviation, forearm rotation.
        Joint(f"{p}w", f"{side} wrist", f"{up}LA", f"{up}HD", 6, (
            Dof(f"{p}w", "flexion", _neg(X), "palmar flexion", "dorsiflexion (extension)"),
            Dof(f"{p}w", "deviation", ap, "radial deviation", "ulnar deviation"),
            Dof(f"{p}w", "pronation", _neg(ax), "pronation", "supination"),
        )),
        # Table 2 lh: Rz*Rx*Ry -> axial rotation, abduction, flexion.
        Joint(f"{p}h", f"{side} hip", "LT", f"{up}UL", 2, (
            Dof(f"{p}h", "rotation", ax, "external rotation", "internal rotation"),
            Dof(f"{p}h", "abduction", ap, "abduction", "adduction"),
            Dof(f"{p}h", "flexion", _neg(X), "flexion", "extension"),
        )),
        # Table 2 lk: R-y -> flexion.
        Joint(f"{p}k", f"{side} knee", f"{up}UL", f"{up}LL", 3, (
            Dof(f"{p}k", "flexion", X, "flexion", "hyperextension"),
        )),
        # Table 2 la: Rz*Rx*Ry -> rotation (vertical), inversion (AP), dorsiflexion (ML).
        Joint(f"{p}a", f"{side} ankle", f"{up}LL", f"{up}F", 4, (
            Dof(f"{p}a", "rotation", ax, "abduction (toes out)", "adduction (toes in)"),
            Dof(f"{p}a", "inversion", _neg(ap), "inversion", "eversion"),
            Dof(f"{p}a", "dorsiflexion", _neg(X), "dorsiflexion", "plantar flexion"),
        )),
    )


JOINTS: tuple[Joint, ...] = (
    Joint("wt", "waist", "LT", "UT", 1, _spine("wt")),
    Joint("sp", "solar plexus", "UT", "NK", 2, _spine("sp")),
    # Table 2 at: Rz*Ry*Rx -> axial rotation, flexion, lateral bend.
    Joint("at", "atlanto-occipital", "NK", "HD", 3, (
        Dof("at", "rotation", Y, "rotation to the left", "rotation to the right"),
        Dof("at", "flexion", X, "flexion (nod forward)", "extension (head back)"),
        Dof("at", "lateral", _neg(Z), "lateral bend to the left", "lateral bend to the right"),
    )),
) + _side("left") + _side("right")

JOINT_IDS: tuple[str, ...] = tuple(j.id for j in JOINTS)
DOFS: tuple[Dof, ...] = tuple(d for j in JOINTS for d in j.dofs)
DOF_IDS: tuple[str, ...] = tuple(d.id for d in DOFS)

_SITE_INDEX = {s: i for i, s in enumerate(SITES)}
_SEGMENT_INDEX = {s.id: i for i, s in enumerate(SEGMENTS)}
_JOINT_BY_ID = {j.id: j for j in JOINTS}
_SEGMENT_BY_ID = {s.id: s for s in SEGMENTS}


def site_index(site: str) -> int:
    """Index of ``site`` in :data:`SITES`; raises ``KeyError`` if unknown."""
    return _SITE_INDEX[site]


def segment_index(segment: str) -> int:
    """Index of ``segment`` in :data:`SEGMENTS`; raises ``KeyError`` if unknown."""
    return _SEGMENT_INDEX[segment]


def segment(segment_id: str) -> Segment:
    return _SEGMENT_BY_ID[segment_id]


def joint(joint_id: str) -> Joint:
    return _JOINT_BY_ID[joint_id]


def segment_of_site(site: str) -> Segment | None:
    """The segment whose distal end is ``site`` (None for the root ``wt`` and for ``lc``/``rc``)."""
    for s in SEGMENTS:
        if s.distal == site:
            return s
    return None


_TYPE_OF_SEGMENT = {seg: t for t, segs in LENGTH_TYPES for seg in segs}


def segment_side(segment_id: str) -> str | None:
    """``'left'``, ``'right'`` or None (the midline segments), from the segment's pair in :data:`LENGTH_TYPES`."""
    segs = dict(LENGTH_TYPES)[_TYPE_OF_SEGMENT[segment_id]]
    if len(segs) == 1:
        return None
    return ("left", "right")[segs.index(segment_id)]


def segment_part(segment_id: str) -> tuple[str, str]:
    """``(readable name, bone-name stem)`` of a segment, side omitted (:data:`PART_NAMES`)."""
    return PART_NAMES[_TYPE_OF_SEGMENT[segment_id]]


def segment_label(segment_id: str) -> str:
    """Short readable name: ``'L forearm'``, ``'R shank'``, ``'head'``."""
    side = segment_side(segment_id)
    label = segment_part(segment_id)[0]
    return f"{side[0].upper()} {label}" if side else label


def mirror_name(name: str) -> str:
    """Left <-> right for a site, segment or joint id (``'LUA'`` -> ``'RUA'``, ``'lw'`` -> ``'rw'``)."""
    swap = {"l": "r", "r": "l", "L": "R", "R": "L"}
    if name in ("LT",):  # lower torso, not "left T"
        return name
    if name and name[0] in swap and (name in _SITE_INDEX or name in _SEGMENT_INDEX or name in _JOINT_BY_ID):
        return swap[name[0]] + name[1:]
    return name


@dataclass(frozen=True)
class RigidBody:
    """Sites that keep their mutual distances whatever the pose: a jointed segment's ends and the ends
    of the segments rigidly attached to it (``joint`` None), coincident sites mapped to their twin."""

    id: str                  # the jointed (or root) segment
    sites: tuple[str, ...]   # proximal first, in segment order; never ``pv`` (not clickable)
    chain: int               # index in :data:`CHAINS`


def _rigid_bodies() -> tuple[RigidBody, ...]:
    """Depth-first over the tree of bodies (a body, then each child body and its subtree, children in
    :data:`SEGMENTS` order): the order the solver's depth edges and residual rows have always had."""
    rigid_parent = {s.id: (s.parent if s.joint is None and s.parent is not None else s.id) for s in SEGMENTS}
    for s in SEGMENTS:   # a rigid child of a rigid child belongs to the same body (parents come first)
        rigid_parent[s.id] = rigid_parent[rigid_parent[s.id]]
    members: dict[str, list[str]] = {}
    for s in SEGMENTS:
        m = members.setdefault(rigid_parent[s.id], [])
        for site in segment_sites(s.id):
            if site not in m and site != "pv":
                m.append(site)
    children: dict[str | None, list[str]] = {}
    for s in SEGMENTS:
        if rigid_parent[s.id] == s.id:
            children.setdefault(None if s.parent is None else rigid_parent[s.parent], []).append(s.id)
    out: list[RigidBody] = []

    def visit(body):
        out.append(RigidBody(body, tuple(members[body]), CHAINS.index(_SEGMENT_BY_ID[body].chain)))
        for c in children.get(body, ()):
            visit(c)

    for root in children[None]:
        visit(root)
    return tuple(out)


#: The rigid bodies of the model, depth-first from the lower torso (:class:`RigidBody`).
RIGID_BODIES: tuple[RigidBody, ...] = _rigid_bodies()


def site_chain(site: str) -> int:
    """Index in :data:`CHAINS` of the limb a site ends: the chain of the segment whose distal end it is
    (the root ``wt`` and the sites coincident with ``sp`` are the torso's)."""
    seg = segment_of_site(canonical_site(site))
    return CHAINS.index(seg.chain if seg is not None else SEGMENTS[0].chain)


def joint_chain(joint_id: str) -> int:
    """Index in :data:`CHAINS` of the limb a joint moves (its child segment's)."""
    return CHAINS.index(_SEGMENT_BY_ID[_JOINT_BY_ID[joint_id].child].chain)


def site_positions(lengths, rotations=None) -> np.ndarray:
    """Positions of all :data:`SITES` for segment ``lengths``, shape (25, 3).

    Parameters
    ----------
    lengths : array_like, shape (22,)
        Segment lengths in :data:`SEGMENTS` order.
    rotations : dict[str, ndarray (3, 3)], optional
        Global rotation of each segment frame (body frame -> output frame).
        Identity for all segments (the rest pose) when omitted.

    Returns
    -------
    ndarray, shape (25, 3)
        Site positions with the waist ``wt`` at the origin.
    """
    L = np.asarray(lengths, dtype=float)
    P = np.zeros((len(SITES), 3))
    for i, seg in enumerate(SEGMENTS):
        R = np.eye(3) if rotations is None else rotations[seg.id]
        P[_SITE_INDEX[seg.distal]] = P[_SITE_INDEX[seg.proximal]] + R @ (L[i] * REST_DIRECTION[seg.id])
        if seg.id == "UT":
            P[_SITE_INDEX["lc"]] = P[_SITE_INDEX["rc"]] = P[_SITE_INDEX["sp"]]
    return P


def rest_sites(lengths) -> np.ndarray:
    """Site positions in the rest (anatomical) pose, body frame, shape (25, 3)."""
    return site_positions(lengths)


def model_stature(lengths) -> float | np.ndarray:
    """Standing height of the stick model in the rest pose: floor to vertex.

    The floor is the level of the toe tips; stature = ankle height (foot
    length x sin of the foot pitch) + lower leg + upper leg + lower torso +
    upper torso + neck + head, which is how the ANSUR II chain of segments
    adds up to measured stature.  Accepts shape (22,) or (n, 22).
    """
    L = np.asarray(lengths, dtype=float)
    i = _SEGMENT_INDEX
    return (L[..., i["LF"]] * math.sin(_fp) + L[..., i["LLL"]] + L[..., i["LUL"]]
            + L[..., i["LT"]] + L[..., i["UT"]] + L[..., i["NK"]] + L[..., i["HD"]])
