"""Armature, pose, camera and stand-in body mesh for an Anthropose estimate.

Pure functions on ``bpy`` data (no operators to register, no UI): the add-on's
operators and the evaluation harness both use them.

Axes
----
Body frame (``skeleton.py``): x = the subject's left, y = up, z = forward.
Blender: a character faces -Y (towards a front camera), Z is up, its left is
+X.  Camera frame of the estimate: x right, y up, z toward the camera; our
scene camera looks along +Y.  Both map into Blender by the same matrix::

    A = [[1, 0, 0],      Blender (X, Y, Z) = (x, -z, y)
         [0, 0, -1],
         [0, 1, 0]]

Bones
-----
One bone per segment of ``skeleton.SEGMENTS``, from the proximal site (head)
to the distal site (tail) in the anatomical rest pose.  Bone names follow
Blender's left/right convention so X-Mirror, Paste Pose Flipped and
``bpy.utils.flip_name`` work: ``BONE_NAMES[seg]`` is the segment's bone-name
stem (``skeleton.PART_NAMES``, Rigify's names where one fits) plus ``.L`` /
``.R`` for a sided segment (``LUA`` -> ``upper_arm.L``, ``LC`` ->
``shoulder.L``, ``LT`` -> ``hips``).  Each bone carries its segment id as the
custom property ``bone["anthropose_segment"]``; ``SEGMENT_OF_BONE`` is the
inverse map.  docs/skeleton.md tabulates it.

The rig stands on the ground: in the rest pose and in every pose, the lowest
foot end (ankle or toe tip, the Z of the image's up axis) is at Z = 0
(:func:`ground_offset`); the camera follows the same offset.
A bone's local Y runs along the segment (Blender requires it); the roll is
chosen so the bone's local axes are body axes mapped by ``A``:

=====================  ==============  ==============  ===============
rest direction         bone X          bone Y          bone Z
=====================  ==============  ==============  ===============
up (UT, NK, HD)        x (left)        y (up)          z (forward)
down (limbs, LT)       x (left)        -y (down)       -z (backward)
+x (LC, LHP)           -y (down)       x               z (forward)
-x (RC, RHP)           y (up)          -x              z (forward)
oblique (LF/RF, eyes)  x (left)        rest direction  x cross dir
=====================  ==============  ==============  ===============

``bone_rest_axes(seg)`` returns this 3x3 matrix ``Q`` (columns = bone X, Y,
Z in the body frame).  The bone's rest matrix in armature space is ``A @ Q``.

Pose
----
``frames[seg]`` of a hypothesis is the segment frame in the camera frame, so
the posed bone matrix in armature space is ``(A @ frames[seg] @ A.T) @ A @ Q``
with its head at ``A @ (sites[proximal] + (0, g, 0)) * stature``, ``g`` the
ground offset.  Local bone transforms
(``matrix_basis``) are computed from the parent's intended pose matrix, so no
depsgraph update is needed in between.

Joint limits as Limit Rotation constraints
------------------------------------------
A joint's rotation ``R_j = R(a1, t1) @ R(a2, t2) @ R(a3, t3)`` (intrinsic, in
the parent frame; at rest parent and child frames coincide).  In the child
bone's local space it is ``Q.T @ R_j @ Q``: DOF axis ``a`` becomes the local
axis ``Q.T @ a``.  Where that is a signed coordinate axis (every joint except
the ankles) the mapping is exact: a local axis ``-X`` with limits
``[lo, hi]`` becomes ``min_x = -hi, max_x = -lo``.  Blender's Euler order
``'ABC'`` means the matrix ``R_C @ R_B @ R_A`` (extrinsic A, B, C = intrinsic
C, B, A), so our intrinsic order (b1, b2, b3) is the Blender order string
``b3 b2 b1``; axes a joint does not have are locked at zero and go last.
The pose bones get that rotation mode too, so the artist's rotation channels
are the joint's DOFs.  **Approximation:** the foot's rest direction is
pitched 20 degrees down, so the ankle's vertical and antero-posterior axes
are 20 degrees off the foot bone's Z/Y; the ankle constraint uses the nearest
bone axes (dorsiflexion, about x, stays exact).  The constraints get a
small tolerance (``LIMIT_TOLERANCE_DEG``) because the solver's limits are a
soft penalty.
"""

from __future__ import annotations

import math

import numpy as np

from ..estimator import skeleton
from ..estimator.camera import ScaledOrthographic

__all__ = [
    "A", "BONE_NAMES", "SEGMENT_OF_BONE", "SEGMENT_PROP", "ground_offset", "RIG_MARKER", "LIMIT_CONSTRAINT", "LIMIT_TOLERANCE_DEG", "bone_rest_axes", "joint_euler_mapping",
    "lengths_array", "build_rig", "update_rig", "pose_rig", "camera_for_estimate", "camera_params",
    "add_body_mesh", "rig_site_positions", "project_to_pixels",
]

A = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
RIG_MARKER = "anthropose_rig"
LIMIT_CONSTRAINT = "Anthropose Limit"
LIMIT_TOLERANCE_DEG = 2.0
MIN_BONE_M = 1e-4  # Blender deletes zero-length bones when leaving edit mode
_AXES = "XYZ"
_SEG = {s.id: s for s in skeleton.SEGMENTS}
_JOINT_OF_CHILD = {j.child: j for j in skeleton.JOINTS}
_SUFFIX = {"left": ".L", "right": ".R", None: ""}
#: Segment id -> bone name (``'LUA'`` -> ``'upper_arm.L'``), derived from ``skeleton.PART_NAMES``.
BONE_NAMES: dict[str, str] = {s: skeleton.segment_part(s)[1] + _SUFFIX[skeleton.segment_side(s)]
                              for s in skeleton.SEGMENT_NAMES}
#: Bone name -> segment id.
SEGMENT_OF_BONE: dict[str, str] = {b: s for s, b in BONE_NAMES.items()}
#: The custom property on each bone holding its segment id.
SEGMENT_PROP = "anthropose_segment"
#: Sites at the ends of the feet: the lowest of them stands on the ground.
_FOOT_SITES = tuple(x for s in skeleton.SEGMENTS if skeleton.segment_part(s.id)[0] == "foot"
                    for x in (s.proximal, s.distal))


# --- pure geometry ------------------------------------------------------------
def bone_rest_axes(seg_id: str) -> np.ndarray:
    """Columns: the bone's local X, Y, Z in the body frame (see the module doc)."""
    d = np.asarray(skeleton.REST_DIRECTION[seg_id], float)
    d = d / np.linalg.norm(d)
    x, z = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    if abs(d[0]) > 0.9:  # clavicles, hips: Z forward
        bz = z - d * (z @ d)
        bz /= np.linalg.norm(bz)
        bx = np.cross(d, bz)
    else:  # vertical and oblique segments: X to the subject's left
        bx = x - d * (x @ d)
        bx /= np.linalg.norm(bx)
        bz = np.cross(bx, d)
    return np.column_stack([bx, d, bz])


def joint_euler_mapping(seg_id: str):
    """How a segment's joint DOFs map onto its bone's local Euler axes.

    Returns ``(euler_order, [(dof_index, local_axis 0..2, sign, exact), ...])``
    or ``None`` for segments without a joint.  ``dof_index`` indexes
    ``skeleton.DOFS``; the Euler angle about ``local_axis`` equals
    ``sign * dof_angle`` (exactly when ``exact``).
    """
    j = _JOINT_OF_CHILD.get(seg_id)
    if j is None:
        return None
    Q = bone_rest_axes(seg_id)
    out, used = [], []
    for d in j.dofs:
        local = Q.T @ np.asarray(d.axis, float)
        k = int(np.argmax(np.abs(local)))
        if k in used:
            return None
        used.append(k)
        out.append((skeleton.DOF_IDS.index(d.id), k, float(np.sign(local[k])), bool(abs(abs(local[k]) - 1) < 1e-9)))
    order = [_AXES[k] for k in reversed(used)] + [_AXES[k] for k in range(3) if k not in used]
    return "".join(order), out


def lengths_array(lengths: dict) -> np.ndarray:
    """Segment lengths dict (stature units) -> array in ``skeleton.SEGMENTS`` order."""
    missing = [s for s in skeleton.SEGMENT_NAMES if s not in lengths]
    if missing:
        raise ValueError(f"segment lengths missing for {', '.join(missing)}")
    return np.array([float(lengths[s]) for s in skeleton.SEGMENT_NAMES])


def _site(sites: dict, name: str):
    if name in sites:
        return np.asarray(sites[name], float)
    return np.asarray(sites[skeleton.COINCIDENT_SITES[name]], float)


def _orthonormal(R) -> np.ndarray:
    U, _, Vt = np.linalg.svd(np.asarray(R, float))
    M = U @ Vt
    if np.linalg.det(M) < 0:
        U[:, -1] *= -1
        M = U @ Vt
    return M


def ground_offset(sites) -> float:
    """Height (stature units, along the image's up axis y) that puts the lowest foot end on the ground.

    ``sites``: site name -> (x, y, z) (a hypothesis' ``sites``), or an array of shape (25, 3) in
    ``skeleton.SITES`` order.
    """
    if isinstance(sites, dict):
        ys = [_site(sites, n)[1] for n in _FOOT_SITES]
    else:
        P = np.asarray(sites, float)
        ys = [P[skeleton.site_index(n), 1] for n in _FOOT_SITES]
    return -float(min(ys))


#: Sensor width (mm) of the perspective camera: the lens is then the 35 mm-equivalent focal length.
SENSOR_MM = 36.0


def camera_params(hypothesis: dict, width: int, height: int, stature_m: float) -> dict:
    """The camera (in armature space) reproducing the estimate's projection.

    The estimate's :class:`~..estimator.camera.ScaledOrthographic` (x, y camera frame, stature
    units) with Blender world ``X = x*stature, Z = (y + g)*stature``, ``g`` the
    :func:`ground_offset` of the hypothesis' sites.  The camera looks along +Y.  Orthographic
    (``type`` ``"ORTHO"``): ``ortho_scale`` spans the larger image side.  With the photo's focal length
    (the hypothesis' ``camera.focal_px``): the pinhole camera, ``f / s`` statures in front of the waist,
    its axis through the photo's centre, ``lens`` in mm on a :data:`SENSOR_MM` sensor fitted to the larger
    side.
    """
    cam = ScaledOrthographic.from_dict(hypothesis["camera"])
    # the camera-frame point seen at the image centre is where the Blender camera sits (x, z)
    x, y = cam.unproject([width / 2.0, height / 2.0])
    g = ground_offset(hypothesis["sites"])
    cx = float(x) * stature_m
    cz = (float(y) + g) * stature_m
    out = {"type": "ORTHO", "location": (cx, -10.0 * stature_m, cz), "rotation_euler": (math.pi / 2, 0.0, 0.0),
           "clip_end": 40.0 * stature_m, "resolution": (int(width), int(height))}
    if cam.perspective:
        # the axis through the principal point c: the camera-frame point (c - t) / s (y flipped) at depth 0
        c = np.asarray(cam.principal if cam.principal is not None else cam.translation, float)
        ax = (c - cam.translation) / float(cam.scale) * np.array([1.0, -1.0])
        out.update(type="PERSP", lens=cam.focal_px * SENSOR_MM / max(width, height),
                   location=(float(ax[0]) * stature_m, -cam.focal_px / float(cam.scale) * stature_m,
                             (float(ax[1]) + g) * stature_m),
                   shift=((c[0] - width / 2.0) / max(width, height), (height / 2.0 - c[1]) / max(width, height)))
    else:
        out["ortho_scale"] = max(width, height) * stature_m / float(cam.scale)
    return out


def project_to_pixels(points_world, camera_obj, scene) -> np.ndarray:
    """World points -> photo pixels (origin top-left, y down) through ``camera_obj``."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector
    W = scene.render.resolution_x * scene.render.resolution_percentage / 100.0
    H = scene.render.resolution_y * scene.render.resolution_percentage / 100.0
    out = []
    for p in points_world:
        c = world_to_camera_view(scene, camera_obj, Vector(p))
        out.append((c.x * W, (1.0 - c.y) * H))
    return np.array(out)


# --- bpy helpers --------------------------------------------------------------
def _edit_mode(obj):
    """Context manager-ish: put ``obj`` in edit mode; returns a restore function."""
    import bpy
    vl = bpy.context.view_layer
    prev_active = vl.objects.active
    prev_mode = bpy.context.mode
    if bpy.context.object is not None and bpy.context.object.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    hidden = obj.hide_get(), obj.hide_viewport
    obj.hide_set(False)
    obj.hide_viewport = False
    vl.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")

    def restore():
        bpy.ops.object.mode_set(mode="OBJECT")
        obj.hide_set(hidden[0])
        obj.hide_viewport = hidden[1]
        if prev_active is not None and prev_active.name in vl.objects:
            vl.objects.active = prev_active
        if prev_mode == "POSE" and vl.objects.active is obj:
            bpy.ops.object.mode_set(mode="POSE")
    return restore


def _write_rest(obj, lengths: dict, stature_m: float):
    from mathutils import Vector
    L = lengths_array(lengths) * float(stature_m)
    L = np.maximum(L, MIN_BONE_M)
    P = skeleton.rest_sites(L)
    P[:, 1] += ground_offset(P)
    idx = skeleton.site_index
    arm = obj.data
    restore = _edit_mode(obj)
    try:
        ebs = arm.edit_bones
        for seg in skeleton.SEGMENTS:
            name = BONE_NAMES[seg.id]
            eb = ebs.get(name) or ebs.get(seg.id) or ebs.new(name)  # seg.id: a rig built before the .L/.R names
            eb.name = name
            eb.use_connect = False
            eb.head = Vector(A @ P[idx(seg.proximal)])
            eb.tail = Vector(A @ P[idx(seg.distal)])
            eb.align_roll(Vector(A @ bone_rest_axes(seg.id)[:, 2]))
            eb.use_deform = True
        for seg in skeleton.SEGMENTS:
            eb = ebs[BONE_NAMES[seg.id]]
            if seg.parent is None:
                eb.parent = None
                continue
            parent = _SEG[seg.parent]
            eb.parent = ebs[BONE_NAMES[seg.parent]]
            a, b = parent.distal, seg.proximal
            eb.use_connect = (skeleton.COINCIDENT_SITES.get(a, a) == skeleton.COINCIDENT_SITES.get(b, b))
    finally:
        restore()
    for seg in skeleton.SEGMENTS:  # bone (not edit-bone) properties survive mode switches
        arm.bones[BONE_NAMES[seg.id]][SEGMENT_PROP] = seg.id


def _joint_limits():
    """``(lower, upper)`` radians aligned with ``skeleton.DOF_IDS`` (the limits the estimator fits within), or
    None if limits.py is absent."""
    try:
        from ..estimator import limits
    except ImportError:
        return None
    try:
        jl = limits.fitting_limits()
        return np.asarray(jl.lower, float), np.asarray(jl.upper, float)
    except Exception:  # limits data missing or malformed: the rig still works without constraints
        return None


def _setup_pose_bones(obj):
    lim = _joint_limits()
    tol = math.radians(LIMIT_TOLERANCE_DEG)
    for seg in skeleton.SEGMENTS:
        pb = obj.pose.bones[BONE_NAMES[seg.id]]
        mapping = joint_euler_mapping(seg.id)
        if seg.parent is None:
            pb.rotation_mode = "QUATERNION"
        elif mapping is None:
            pb.rotation_mode = "XYZ"
        else:
            pb.rotation_mode = mapping[0]
        for c in [c for c in pb.constraints if c.name.startswith(LIMIT_CONSTRAINT)]:
            pb.constraints.remove(c)
        if mapping is None or lim is None:
            continue
        order, dofs = mapping
        c = pb.constraints.new("LIMIT_ROTATION")
        c.name = LIMIT_CONSTRAINT
        c.owner_space = "LOCAL"
        c.euler_order = order
        c.use_limit_x = c.use_limit_y = c.use_limit_z = True
        c.min_x = c.max_x = c.min_y = c.max_y = c.min_z = c.max_z = 0.0
        for di, k, sign, _exact in dofs:
            lo, hi = lim[0][di] - tol, lim[1][di] + tol
            if sign < 0:
                lo, hi = -hi, -lo
            ax = _AXES[k].lower()
            setattr(c, f"min_{ax}", lo)
            setattr(c, f"max_{ax}", hi)
        if not all(exact for *_, exact in dofs):  # the ankles (module doc): present, muted
            c.name = LIMIT_CONSTRAINT + " (approx.)"
            c.mute = True


# --- public API -----------------------------------------------------------------
def build_rig(name: str, lengths: dict, stature_m: float, collection=None):
    """New armature object ``name`` with one bone per segment, in the rest pose.

    ``lengths``: segment id -> length in stature units (an estimate's
    ``hypothesis["lengths"]``); ``stature_m`` scales it to metres.  Linked to
    ``collection`` (default: the scene's active collection).  Joint limits
    become Limit Rotation constraints when ``estimator.limits`` is available.
    """
    import bpy
    arm = bpy.data.armatures.new(name)
    arm.display_type = "OCTAHEDRAL"
    obj = bpy.data.objects.new(name, arm)
    obj.show_in_front = True
    obj[RIG_MARKER] = 1
    (collection or bpy.context.collection).objects.link(obj)
    _write_rest(obj, lengths, stature_m)
    _setup_pose_bones(obj)
    return obj


def update_rig(obj, lengths: dict, stature_m: float):
    """Re-size an existing rig in place (re-estimate): the same object, its
    modifiers, children, custom properties and any bones the user added are
    kept; missing segment bones are recreated; our constraints refreshed."""
    _write_rest(obj, lengths, stature_m)
    _setup_pose_bones(obj)
    obj[RIG_MARKER] = 1
    return obj


def pose_rig(obj, hypothesis: dict, stature_m: float):
    """Pose ``obj``'s segment bones as ``hypothesis`` (estimate format).

    Sets each bone's ``matrix_basis`` so that its armature-space orientation is
    ``A @ frames[seg] @ A.T`` applied to its rest matrix and its head is at
    ``A @ (sites[proximal] + (0, g, 0)) * stature_m`` (``g`` =
    :func:`ground_offset`: the lowest foot end on the ground).  Bones not
    belonging to a segment are left alone.
    """
    from mathutils import Matrix
    frames, sites = hypothesis["frames"], hypothesis["sites"]
    lift = np.array([0.0, ground_offset(sites), 0.0])
    rest, posed = {}, {}
    for seg in skeleton.SEGMENTS:
        bone = obj.data.bones[BONE_NAMES[seg.id]]
        B = np.array(bone.matrix_local)
        R = A @ _orthonormal(frames[seg.id]) @ A.T
        Pm = np.eye(4)
        Pm[:3, :3] = R @ B[:3, :3]
        Pm[:3, 3] = A @ (_site(sites, seg.proximal) + lift) * float(stature_m)
        rest[seg.id], posed[seg.id] = B, Pm
        if seg.parent is None:
            basis = np.linalg.inv(B) @ Pm
        else:
            parent = seg.parent
            basis = np.linalg.inv(posed[parent] @ np.linalg.inv(rest[parent]) @ B) @ Pm
            if bone.use_connect:
                basis[:3, 3] = 0.0
        obj.pose.bones[bone.name].matrix_basis = Matrix(basis.tolist())
    return obj


def camera_for_estimate(hypothesis: dict, width: int, height: int, stature_m: float,
                        camera=None, rig=None, scene=None, collection=None):
    """The camera whose view reproduces the estimate's projection (orthographic, or the pinhole camera of a
    photo whose focal length the observation gave: :func:`camera_params`).

    Seen through it (at ``width`` x ``height`` pixels, which is set on
    ``scene.render`` when ``scene`` is given), every site of a rig posed with
    :func:`pose_rig` lands on the pixel ``(tx + s*x, ty - s*y)`` of the photo.
    ``camera``: an existing camera object to refit (created when None);
    ``rig``: the armature, whose object transform the camera follows (uniform
    scale assumed).  Returns the camera object.
    """
    import bpy
    from mathutils import Euler, Matrix, Vector
    p = camera_params(hypothesis, width, height, stature_m)
    if camera is None:
        cam_data = bpy.data.cameras.new("Anthropose Camera")
        camera = bpy.data.objects.new("Anthropose Camera", cam_data)
        (collection or bpy.context.collection).objects.link(camera)
    cd = camera.data
    cd.type = p["type"]
    cd.sensor_fit = "AUTO"
    cd.shift_x, cd.shift_y = p.get("shift", (0.0, 0.0))
    cd.clip_start = 0.01
    cd.clip_end = p["clip_end"]
    if p["type"] == "PERSP":
        cd.sensor_width = SENSOR_MM
        cd.lens = p["lens"]
    local = Matrix.Translation(Vector(p["location"])) @ Euler(p["rotation_euler"]).to_matrix().to_4x4()
    scale = 1.0
    if rig is not None:
        mw = rig.matrix_world
        scale = mw.to_scale()[0]
        camera.matrix_world = mw @ local
        # keep the camera unscaled: only location/rotation follow the rig
        loc, rot, _ = camera.matrix_world.decompose()
        camera.matrix_world = Matrix.LocRotScale(loc, rot, Vector((1, 1, 1)))
    else:
        camera.matrix_world = local
    if p["type"] == "ORTHO":
        cd.ortho_scale = p["ortho_scale"] * scale
    if scene is not None:
        scene.render.resolution_x, scene.render.resolution_y = p["resolution"]
        scene.render.resolution_percentage = 100
        scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    return camera


def rig_site_positions(obj) -> dict:
    """World positions of every site from the evaluated pose (call
    ``view_layer.update()`` first): heads at proximal sites, tails at distal."""
    mw = obj.matrix_world
    out = {}
    for seg in skeleton.SEGMENTS:
        pb = obj.pose.bones.get(BONE_NAMES[seg.id])
        if pb is None:
            continue
        out.setdefault(seg.proximal, tuple(mw @ pb.head))
        out[seg.distal] = tuple(mw @ pb.tail)
    for c, s in skeleton.COINCIDENT_SITES.items():
        if s in out:
            out[c] = out[s]
    return out


# Radii of the stand-in body, as fractions of the segment length (head, tail).
_BODY_RADII = {
    "LT": (0.55, 0.6), "UT": (0.55, 0.45), "NK": (0.3, 0.3), "HD": (0.45, 0.4),
    "LHP": (0.0, 0.0), "RHP": (0.0, 0.0), "LY": (0.0, 0.0), "RY": (0.0, 0.0),
    "LC": (0.22, 0.22), "RC": (0.22, 0.22), "LUA": (0.14, 0.12), "RUA": (0.14, 0.12),
    "LLA": (0.12, 0.09), "RLA": (0.12, 0.09), "LHD": (0.3, 0.25), "RHD": (0.3, 0.25),
    "LUL": (0.17, 0.12), "RUL": (0.17, 0.12), "LLL": (0.12, 0.08), "RLL": (0.12, 0.08),
    "LF": (0.2, 0.15), "RF": (0.2, 0.15),
}


def add_body_mesh(rig, name: str | None = None, collection=None):
    """A simple figure for renders: a tapered capsule per segment (torso and head
    fuller), each vertex weighted 1 to its bone, deformed by an Armature
    modifier and parented to the rig.  Returns the mesh object."""
    import bmesh
    import bpy
    from mathutils import Matrix, Vector
    name = name or f"{rig.name} Body"
    bm = bmesh.new()
    groups: list[tuple[str, list]] = []
    for seg in skeleton.SEGMENTS:
        bone = rig.data.bones.get(BONE_NAMES[seg.id])
        r0f, r1f = _BODY_RADII.get(seg.id, (0.1, 0.1))
        if bone is None or r0f <= 0:
            continue
        length = bone.length
        r0, r1 = r0f * length, r1f * length
        if seg.id == "HD":
            r0 = r1 = max(r0, r1)
        M = bone.matrix_local
        before = set(bm.verts)
        cone = bmesh.ops.create_cone(bm, cap_ends=True, cap_tris=False, segments=12, radius1=r0, radius2=r1,
                                     depth=length, matrix=M @ Matrix.Translation((0, length / 2, 0))
                                     @ Matrix.Rotation(-math.pi / 2, 4, "X"))
        verts = list(cone["verts"])
        for r, y in ((r0, 0.0), (r1, length)):
            sph = bmesh.ops.create_uvsphere(bm, u_segments=12, v_segments=6, radius=r,
                                            matrix=M @ Matrix.Translation((0, y, 0)))
            verts += list(sph["verts"])
        groups.append((bone.name, [v for v in verts if v not in before]))
    bm.verts.index_update()
    group_idx = [(g, [v.index for v in vs]) for g, vs in groups]
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    obj = bpy.data.objects.new(name, me)
    (collection or bpy.context.collection).objects.link(obj)
    for g, idxs in group_idx:
        vg = obj.vertex_groups.new(name=g)
        vg.add(idxs, 1.0, "REPLACE")
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    obj.parent = rig
    obj.matrix_parent_inverse.identity()  # mesh coordinates are armature space
    return obj
