"""The extension in real (headless) Blender: install from the built zip,
the artist's workflow through the scriptable operators, bad input, the modal
placement with synthetic events, panels, overlay, save/reload, uninstall."""

from __future__ import annotations

import json
import math
import sys
import types

import numpy as np
import pytest

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from fake_estimate import LENGTHS, fake_hypothesis, project, sk  # noqa: E402
from helpers import CLICKED, H, W, sub  # noqa: E402
from helpers import operator_error as _error  # noqa: E402

pytestmark = pytest.mark.blender


def synthetic_observation():
    h = fake_hypothesis(scale=380.0, translation=(330.0, 250.0))
    lms = {s: list(project(h, s)) for s in CLICKED}
    return h, {"format": "anthropose.observation/1", "image": {"width": W, "height": H},
               "landmarks": lms, "parallel": ["RUA", "LUL"]}


def write_png(path, w=W, h=H):
    import bpy
    img = bpy.data.images.new("gen", w, h)
    px = np.zeros((h, w, 4), np.float32)
    px[..., :3] = np.linspace(0.2, 0.8, w)[None, :, None]
    px[..., 3] = 1
    img.pixels.foreach_set(px.ravel())
    img.filepath_raw = str(path)
    img.file_format = "PNG"
    img.save()
    bpy.data.images.remove(img)


def projected_errors(addon, settings, scene):
    """Pixel distance from each placed landmark to its bone end seen through the scene camera."""
    import bpy
    rig = sub(addon, "blender.rig")
    bpy.context.view_layer.update()
    pos = rig.rig_site_positions(settings.rig)
    lms = {lm.site: (lm.x, lm.y) for lm in settings.landmarks if lm.placed}
    names = sorted(lms)
    px = rig.project_to_pixels([pos[s] for s in names], scene.camera, scene)
    return {s: float(np.hypot(*(px[i] - lms[s]))) for i, s in enumerate(names)}


# --- rig maths (fake estimate: exact) --------------------------------------------
def test_rig_pose_and_camera_exact(empty_scene, addon):
    import bpy
    from mathutils import Matrix
    rig = sub(addon, "blender.rig")
    h = fake_hypothesis()
    obj = rig.build_rig("R", LENGTHS, 1.8)
    assert len(obj.data.bones) == len(sk.SEGMENTS)
    for seg in sk.SEGMENTS:
        b = obj.data.bones[rig.BONE_NAMES[seg.id]]
        assert b[rig.SEGMENT_PROP] == seg.id
        assert np.allclose(np.array(b.matrix_local)[:3, :3], rig.A @ rig.bone_rest_axes(seg.id), atol=1e-5)
        assert (b.parent[rig.SEGMENT_PROP] if b.parent else None) == seg.parent
    assert obj.data.bones["upper_arm.L"].use_connect and not obj.data.bones["spine"].use_connect
    assert obj.pose.bones["upper_arm.L"].constraints.get(rig.LIMIT_CONSTRAINT) is not None
    # Blender's own mirror naming pairs every left bone with its right twin, and midline bones with themselves
    for seg in sk.SEGMENTS:
        twin = rig.BONE_NAMES[sk.mirror_name(seg.id)]
        assert bpy.utils.flip_name(rig.BONE_NAMES[seg.id]) == twin and twin in obj.data.bones, seg.id
    # the rest pose stands on the ground: lowest foot end at z = 0
    foot_z = [v for n in ("foot.L", "foot.R") for v in (obj.data.bones[n].head_local.z, obj.data.bones[n].tail_local.z)]
    assert abs(min(foot_z)) < 1e-6
    # DOF -> Euler mapping is exact away from the ankles
    from fake_estimate import rot
    rng = np.random.default_rng(1)
    for seg in sk.SEGMENTS:
        m = rig.joint_euler_mapping(seg.id)
        if m is None or seg.id in ("LF", "RF"):
            continue
        order, dofs = m
        th = rng.uniform(-0.6, 0.6, len(dofs))
        Rj = np.eye(3)
        for d, t in zip(sk.joint(seg.joint).dofs, th):
            Rj = Rj @ rot(d.axis, t)
        Q = rig.bone_rest_axes(seg.id)
        e = Matrix((Q.T @ Rj @ Q).tolist()).to_euler(order)
        assert np.allclose([e[k] * s for _, k, s, _ in dofs], th, atol=1e-9), seg.id
    rig.pose_rig(obj, h, 1.8)
    cam = rig.camera_for_estimate(h, W, H, 1.8, scene=empty_scene)
    empty_scene.camera = cam
    bpy.context.view_layer.update()
    pos = rig.rig_site_positions(obj)
    px = rig.project_to_pixels([pos[s] for s in sk.SITES], cam, empty_scene)
    want = np.array([project(h, s) for s in sk.SITES])
    assert np.abs(px - want).max() < 0.01
    assert abs(min(pos[n][2] for n in ("la", "ra", "lf", "rf"))) < 1e-6  # posed, too, on the ground
    body = rig.add_body_mesh(obj)
    assert body.parent is obj and len(body.vertex_groups) > 10


def test_the_rig_holds_a_toe_the_estimator_reaches(empty_scene, addon):
    """The estimator fits the ankle within limits.fitting_limits (20 deg more dorsiflexion than anatomy: a toe
    placed by convention, docs/joint-limits.md): both feet posed at 35 deg land where the estimate put the
    toes, and the ankle's Limit Rotation spans the same 40 deg, not the anatomical 20."""
    import bpy
    from fake_estimate import POSE_DEG
    rig = sub(addon, "blender.rig")
    h = fake_hypothesis(pose_deg={**POSE_DEG, "la.dorsiflexion": 35.0, "ra.dorsiflexion": 35.0})
    obj = rig.build_rig("R", LENGTHS, 1.8)
    rig.pose_rig(obj, h, 1.8)
    cam = rig.camera_for_estimate(h, W, H, 1.8, scene=empty_scene)
    empty_scene.camera = cam
    bpy.context.view_layer.update()
    pos = rig.rig_site_positions(obj)
    toes = ("lf", "rf")
    px = rig.project_to_pixels([pos[s] for s in toes], cam, empty_scene)
    assert np.abs(px - np.array([project(h, s) for s in toes])).max() < 0.05
    # the ankle's Limit Rotation (muted: its Euler mapping is approximate) spans the fitting range, so an
    # artist who turns it on keeps the estimate's foot
    tol = math.radians(rig.LIMIT_TOLERANCE_DEG)
    for seg in ("LF", "RF"):
        c = [c for c in obj.pose.bones[rig.BONE_NAMES[seg]].constraints if c.name.startswith(rig.LIMIT_CONSTRAINT)][0]
        order, dofs = rig.joint_euler_mapping(seg)
        di, k, sign, _ = [d for d in dofs if sk.DOF_IDS[d[0]].endswith("dorsiflexion")][0]
        ax = "xyz"[k]
        lo, hi = getattr(c, f"min_{ax}"), getattr(c, f"max_{ax}")
        reach = (hi if sign > 0 else -lo) - tol
        assert math.degrees(reach) == pytest.approx(40.0, abs=1e-4), seg


def test_a_photo_with_its_focal_length_gets_a_perspective_camera(empty_scene, addon):
    """The hypothesis of a photo whose focal length was given: a perspective camera (lens on a 36 mm sensor)
    through which every bone end lands on the estimate's pinhole projection, the rig scaled or not."""
    import bpy
    rig = sub(addon, "blender.rig")
    camera = sub(addon, "estimator.camera")
    h = fake_hypothesis(scale=380.0, translation=(300.0, 260.0))
    f = 1.6 * 380.0                                    # 1.6 statures away: strong perspective
    h["camera"].update(focal_px=f, principal=[W / 2.0, H / 2.0])
    want = camera.ScaledOrthographic.from_dict(h["camera"]).project(np.array([h["sites"][s] for s in sk.SITES]))
    ortho = np.array([project(h, s) for s in sk.SITES])
    assert np.abs(want - ortho).max() > 5.0           # the perspective is visible
    for scale in (1.0, 2.5):
        obj = rig.build_rig(f"R{scale}", LENGTHS, 1.8)
        obj.scale = (scale, scale, scale)
        bpy.context.view_layer.update()
        rig.pose_rig(obj, h, 1.8)
        cam = rig.camera_for_estimate(h, W, H, 1.8, rig=obj, scene=empty_scene)
        assert cam.data.type == "PERSP" and cam.data.lens == pytest.approx(f * 36.0 / max(W, H))
        empty_scene.camera = cam
        bpy.context.view_layer.update()
        pos = rig.rig_site_positions(obj)
        px = rig.project_to_pixels([pos[s] for s in sk.SITES], cam, empty_scene)
        assert np.abs(px - want).max() < 0.01, scale
    # an orthographic hypothesis refits the same camera back to orthographic
    cam = rig.camera_for_estimate(fake_hypothesis(scale=380.0), W, H, 1.8, camera=cam, scene=empty_scene)
    assert cam.data.type == "ORTHO" and cam.data.shift_x == 0.0


def _photo_with_landmarks(tmp_path, obs):
    """Load Photo (a blank PNG) and Import Landmarks (``obs`` as JSON), as the artist does: the scene's settings."""
    import bpy
    png, lj = tmp_path / "photo.png", tmp_path / "obs.json"
    write_png(png)
    lj.write_text(json.dumps(obs))
    assert bpy.ops.anthropose.load_photo(filepath=str(png)) == {"FINISHED"}
    assert bpy.ops.anthropose.import_landmarks(filepath=str(lj)) == {"FINISHED"}
    return bpy.context.scene.anthropose


def test_a_photo_from_a_few_metres_with_its_focal_length(empty_scene, addon, tmp_path):
    """The artist's path for a near photo: landmarks of a pinhole camera 1.6 statures away, the focal length
    typed in (or imported with the landmarks), Estimate: the scene camera becomes that perspective camera and
    the rig's bone ends land on the clicks through it."""
    import bpy
    camera, state = sub(addon, "estimator.camera"), sub(addon, "blender.state")
    h = fake_hypothesis(scale=380.0, translation=(330.0, 250.0))
    f = 1.6 * 380.0
    cam = camera.ScaledOrthographic(380.0, (330.0, 250.0), f, (W / 2.0, H / 2.0))
    P = np.array([h["sites"][x] for x in sk.SITES])
    uv = cam.project(P)
    obs = {"format": "anthropose.observation/1", "image": {"width": W, "height": H, "focal_px": f},
           "landmarks": {x: uv[sk.SITES.index(x)].tolist() for x in CLICKED}, "parallel": []}
    s = _photo_with_landmarks(tmp_path, obs)
    assert s.focal_35mm == pytest.approx(state.focal_35mm(f, (W, H)), rel=1e-5) and s.focal_35mm > 0
    assert state.observation_from_settings(s)["image"]["focal_px"] == pytest.approx(f, rel=1e-5)
    assert bpy.ops.anthropose.estimate() == {"FINISHED"}
    assert s.camera.data.type == "PERSP"
    assert json.loads(s.estimate_json)["hypotheses"][0]["camera"]["focal_px"] == pytest.approx(f, rel=1e-5)
    err = projected_errors(addon, s, bpy.context.scene)
    assert np.median(list(err.values())) < 3.0 and max(err.values()) < 8.0, err
    # focal length 0 (unknown): the next estimate is orthographic again
    s.focal_35mm = 0.0
    assert "focal_px" not in state.observation_from_settings(s)["image"]
    assert bpy.ops.anthropose.estimate() == {"FINISHED"} and s.camera.data.type == "ORTHO"


def test_click_precision_reaches_the_estimate_as_the_api_gets_it(empty_scene, addon, tmp_path):
    """Click Precision: an imported observation's click_sd_px fills it, Estimate passes it on (the estimate says
    the SD it assumed) and gives what the estimator's API gives for the same observation; 0 is the default."""
    import bpy
    state, estimator = sub(addon, "blender.state"), sub(addon, "estimator")
    h = fake_hypothesis(scale=380.0, translation=(330.0, 250.0))
    obs = {"format": "anthropose.observation/1", "image": {"width": W, "height": H},
           "landmarks": {x: list(project(h, x)) for x in CLICKED}, "parallel": [], "click_sd_px": 4.0}
    s = _photo_with_landmarks(tmp_path, obs)
    assert s.click_sd_px == pytest.approx(4.0)
    sent = state.observation_from_settings(s)
    assert sent["click_sd_px"] == pytest.approx(4.0)
    assert bpy.ops.anthropose.estimate() == {"FINISHED"}
    est = json.loads(s.estimate_json)
    assert est["click_sd_px"] == pytest.approx(4.0)
    api = estimator.estimate(sent)
    for a, b in zip(est["hypotheses"], api["hypotheses"]):
        assert np.allclose([a["sites"][x] for x in sk.SITES], [b["sites"][x] for x in sk.SITES], atol=1e-9)
    s.click_sd_px = 0.0
    assert "click_sd_px" not in state.observation_from_settings(s)
    assert bpy.ops.anthropose.estimate() == {"FINISHED"}
    assert json.loads(s.estimate_json)["click_sd_px"] == pytest.approx(estimator.api.DEFAULT_CLICK_SD_PX, rel=0.2)


def test_load_photo_reads_the_focal_length_from_exif(empty_scene, addon, tmp_path):
    """A JPEG whose EXIF records FocalLengthIn35mmFilm: Load Photo fills the Focal Length; a photo without
    one resets it to 0 (unknown), so one photo's lens is never applied to another."""
    import bpy
    from jpeg_exif import exif_segment
    img = bpy.data.images.new("gen", W, H)
    img.filepath_raw = str(tmp_path / "plain.jpg")
    img.file_format = "JPEG"
    img.save()
    bpy.data.images.remove(img)
    data = (tmp_path / "plain.jpg").read_bytes()
    (tmp_path / "phone.jpg").write_bytes(data[:2] + exif_segment(26) + data[2:])
    assert bpy.ops.anthropose.load_photo(filepath=str(tmp_path / "phone.jpg")) == {"FINISHED"}
    s = bpy.context.scene.anthropose
    assert s.focal_35mm == 26.0 and s.image.size[0] == W
    assert bpy.ops.anthropose.load_photo(filepath=str(tmp_path / "plain.jpg")) == {"FINISHED"}
    assert s.focal_35mm == 0.0


# --- the workflow -------------------------------------------------------------------
def test_workflow_save_reload(empty_scene, addon, tmp_path):
    import bpy
    _, obs = synthetic_observation()
    png, lj = tmp_path / "photo.png", tmp_path / "obs.json"
    write_png(png)
    lj.write_text(json.dumps(obs))
    assert bpy.ops.anthropose.load_photo(filepath=str(png)) == {"FINISHED"}
    s = bpy.context.scene.anthropose
    assert s.camera.data.type == "ORTHO" and s.camera.data.background_images[0].image == s.image
    assert (bpy.context.scene.render.resolution_x, bpy.context.scene.render.resolution_y) == (W, H)
    assert bpy.ops.anthropose.import_landmarks(filepath=str(lj)) == {"FINISHED"}
    assert sum(lm.placed for lm in s.landmarks) == len(CLICKED)
    s.stature = 1.62
    assert bpy.ops.anthropose.estimate() == {"FINISHED"}
    rigobj = s.rig
    assert bpy.context.view_layer.objects.active == rigobj and rigobj.type == "ARMATURE"
    assert len(s.hypotheses) >= 2
    err = projected_errors(addon, s, bpy.context.scene)
    assert np.median(list(err.values())) < 3.0 and max(err.values()) < 8.0, err
    # the rig's height is the chosen stature
    est = json.loads(s.estimate_json)
    h0 = est["hypotheses"][0]
    assert math.isclose(rigobj.data.bones["thigh.L"].length, h0["lengths"]["LUL"] * 1.62, rel_tol=1e-4)
    # select and flip
    assert bpy.ops.anthropose.select_hypothesis(index=1) == {"FINISHED"}
    assert s.hypothesis_index == 1
    # the flip is relative to the hypothesis on the rig (the selected one, index 1)
    seg_props = next(sg for sg in s.segments if sg.segment == "LLA")
    before = est["hypotheses"][1]["depth"]["LLA"] or seg_props.depth
    wanted = "away" if before == "toward" else "toward"
    assert bpy.ops.anthropose.flip_segment(segment="LLA") == {"FINISHED"}
    flipped = json.loads(s.estimate_json)
    after = flipped["hypotheses"][0]["depth"]["LLA"]
    # either the flip held, or the estimate says why it could not (joint limits)
    assert after == wanted or any(w.startswith("LLA could not be turned") for w in flipped["warnings"])
    assert s.rig == rigobj and s.hypothesis_index == 0  # same object kept
    out = tmp_path / "result.json"
    assert bpy.ops.anthropose.export_result(filepath=str(out)) == {"FINISHED"}
    assert json.loads(out.read_text())["format"] == "anthropose.estimate/1"
    # the flip re-solved warm from the shown pose; Estimate searches all alternatives again, the flip forced
    assert bpy.ops.anthropose.estimate() == {"FINISHED"} and len(s.hypotheses) >= 2
    assert bpy.ops.anthropose.select_hypothesis(index=1) == {"FINISHED"}
    snapshot = ({lm.site: (lm.placed, round(lm.x, 3), round(lm.y, 3)) for lm in s.landmarks},
                sorted(sg.segment for sg in s.segments if sg.parallel),
                {sg.segment: sg.depth for sg in s.segments if sg.depth}, s.hypothesis_index, s.estimate_json)
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    s = bpy.context.scene.anthropose
    again = ({lm.site: (lm.placed, round(lm.x, 3), round(lm.y, 3)) for lm in s.landmarks},
             sorted(sg.segment for sg in s.segments if sg.parallel),
             {sg.segment: sg.depth for sg in s.segments if sg.depth}, s.hypothesis_index, s.estimate_json)
    assert again == snapshot and snapshot[2] == {"LLA": after}
    assert math.isclose(s.stature, 1.62, rel_tol=1e-6)
    assert s.rig is not None and s.rig.name in bpy.context.scene.objects and s.image is not None
    err = projected_errors(addon, s, bpy.context.scene)
    assert np.median(list(err.values())) < 4.0


def _scene_state(s):
    """Everything of the add-on's that a save and reload must keep."""
    rig = s.rig
    return ({lm.site: (lm.placed, round(lm.x, 3), round(lm.y, 3)) for lm in s.landmarks},
            sorted(sg.segment for sg in s.segments if sg.parallel), s.hypothesis_index, s.estimate_json,
            round(s.stature, 6), s.image.name if s.image else None, rig.name if rig else None,
            sorted((b.name, b.get("anthropose_segment"), tuple(round(v, 5) for v in b.head_local))
                   for b in rig.data.bones) if rig else None,
            sorted((pb.name, tuple(round(v, 5) for v in pb.matrix_basis.col[3]),
                    tuple(round(v, 5) for v in pb.rotation_quaternion if pb.rotation_mode == "QUATERNION"),
                    tuple(round(v, 5) for v in pb.rotation_euler)) for pb in rig.pose.bones) if rig else None)


def test_skier_photo(empty_scene, addon, shared_dir, tmp_path):
    """The real COCO photo through load photo -> import COCO keypoints -> estimate -> save -> reload."""
    import bpy
    img = shared_dir / "annotations2d/coco/images/000000000785.jpg"
    coco = shared_dir / "annotations2d/coco/test_coco.json"
    assert bpy.ops.anthropose.load_photo(filepath=str(img)) == {"FINISHED"}
    # the COCO file holds 14 people on 4 images: the loaded photo's one person is taken
    assert bpy.ops.anthropose.import_landmarks(filepath=str(coco), format="COCO") == {"FINISHED"}
    s = bpy.context.scene.anthropose
    kp = next(a for a in json.loads(coco.read_text())["annotations"] if a["image_id"] == 785)["keypoints"]
    kp = np.asarray(kp, float).reshape(17, 3)
    placed = {lm.site: (lm.x, lm.y) for lm in s.landmarks if lm.placed}
    assert len(placed) == 16 and np.allclose(placed["lw"], kp[9, :2]) and np.allclose(placed["ra"], kp[16, :2])
    assert bpy.ops.anthropose.estimate() == {"FINISHED"}
    err = projected_errors(addon, s, bpy.context.scene)
    rms = float(np.sqrt(np.mean(np.square(list(err.values())))))
    assert rms < 5.0, err  # the bones' projected ends on the keypoints
    print(f"\nskier, bpy {bpy.app.version_string}: bone ends {rms:.2f} px RMS from the COCO keypoints")
    before = _scene_state(s)
    blend = tmp_path / "skier.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    s = bpy.context.scene.anthropose
    assert _scene_state(s) == before
    err2 = projected_errors(addon, s, bpy.context.scene)
    assert set(err2) == set(err) and all(abs(err2[k] - err[k]) < 1e-3 for k in err)


def test_import_keypoints_of_several_people(empty_scene, addon, tmp_path):
    """OpenPose and MediaPipe files through Import Landmarks: the most complete person by default, any by index,
    and a report saying how many people the file holds."""
    import bpy
    _, obs = synthetic_observation()
    lm = obs["landmarks"]
    names = ["Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip", "RHip",
             "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar", "LBigToe", "LSmallToe",
             "LHeel", "RBigToe", "RSmallToe", "RHeel"]
    site = {"Neck": "sp", "RShoulder": "rs", "RElbow": "re", "RWrist": "rw", "LShoulder": "ls", "LElbow": "le",
            "LWrist": "lw", "RHip": "rh", "RKnee": "rk", "RAnkle": "ra", "LHip": "lh", "LKnee": "lk",
            "LAnkle": "la", "REye": "ry", "LEye": "ly", "LBigToe": "lf", "RBigToe": "rf"}

    def person(keep):
        return {"pose_keypoints_2d": [v for n in names for v in
                                      ((*lm[site[n]], 0.9) if n in site and site[n] in keep else (0, 0, 0))]}
    few, most = {"sp", "ls", "rs", "le"}, set(site.values())
    p = tmp_path / "openpose.json"
    p.write_text(json.dumps({"version": 1.3, "people": [person(few), person(most), person(few)]}))
    s = bpy.context.scene.anthropose
    assert bpy.ops.anthropose.import_landmarks(filepath=str(p)) == {"FINISHED"}   # AUTO
    _, note = sub(addon, "blender.state").read_observation(p)  # what the report says
    assert "holds 3 people" in note and "took person 1" in note and "0..2" in note
    assert sum(lm_.placed for lm_ in s.landmarks) == len(most)
    assert bpy.ops.anthropose.import_landmarks(filepath=str(p), format="OPENPOSE", person=2) == {"FINISHED"}
    assert sum(lm_.placed for lm_ in s.landmarks) == len(few)
    msg = _error(bpy.ops.anthropose.import_landmarks, filepath=str(p), format="OPENPOSE", person=3)
    assert "holds 3 people" in msg and "Landmarks not imported" in msg
    assert sum(lm_.placed for lm_ in s.landmarks) == len(few)                       # nothing changed
    msg = _error(bpy.ops.anthropose.import_landmarks, filepath=str(p), format="MEDIAPIPE")
    assert "MediaPipe" in msg


# --- bad input -----------------------------------------------------------------------
def test_bad_input(empty_scene, addon, tmp_path):
    import bpy
    ops = bpy.ops.anthropose
    assert "not found" in _error(ops.load_photo, filepath=str(tmp_path / "nope.png"))
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"this is not an image")
    assert "image" in _error(ops.load_photo, filepath=str(junk))
    _, obs = synthetic_observation()
    good = tmp_path / "good.json"
    good.write_text(json.dumps(obs))
    assert ops.import_landmarks(filepath=str(good)) == {"FINISHED"}
    s = bpy.context.scene.anthropose
    placed = {lm.site: (lm.x, lm.y) for lm in s.landmarks if lm.placed}
    bad_files = {"notjson.json": "{oops", "list.json": "[1, 2]",
                 "estimate.json": json.dumps({"format": "anthropose.estimate/1", "hypotheses": []}),
                 "badsite.json": json.dumps({"landmarks": {"knee": [1, 2]}}),
                 "badxy.json": json.dumps({"landmarks": {"lk": [1]}})}
    for name, text in bad_files.items():
        p = tmp_path / name
        p.write_text(text)
        msg = _error(ops.import_landmarks, filepath=str(p))
        assert "Landmarks not imported" in msg, msg
        assert {lm.site: (lm.x, lm.y) for lm in s.landmarks if lm.placed} == placed  # nothing lost
    assert "cannot read" in _error(ops.import_landmarks, filepath=str(tmp_path / "missing.json"))
    assert "run Estimate first" in _error(ops.select_hypothesis, index=0)
    assert "run Estimate first" in _error(ops.flip_segment, segment="LLA")
    assert "run Estimate first" in _error(ops.export_result, filepath=str(tmp_path / "r.json"))
    # too few landmarks
    keep = {"ls", "lh"}
    for lm in s.landmarks:
        if lm.site not in keep:
            lm.placed = False
    msg = _error(ops.estimate)
    assert "landmark" in msg and "place" in msg.lower()
    assert sum(lm.placed for lm in s.landmarks) == 2
    # a renamed, then a deleted armature
    assert ops.import_landmarks(filepath=str(good)) == {"FINISHED"}
    assert ops.estimate() == {"FINISHED"}
    rigobj = s.rig
    rigobj.name = "My Hero"
    assert ops.select_hypothesis(index=1) == {"FINISHED"} and s.rig.name == "My Hero"
    bpy.data.objects.remove(rigobj)
    assert ops.select_hypothesis(index=0) == {"FINISHED"}
    assert s.rig is not None and s.rig.name in bpy.context.scene.objects
    assert "does not exist" in _error(ops.select_hypothesis, index=99)
    assert "unknown segment" in _error(ops.flip_segment, segment="XYZ")
    # the add-on refuses what the estimator's parser refuses, in the parser's words
    formats = sub(addon, "estimator.formats")
    state = sub(addon, "blender.state")
    for lm in s.landmarks:
        lm.placed = lm.placed and lm.site != "lw"
    for sg in s.segments:
        sg.parallel = sg.segment == "LLA"
    with pytest.raises(formats.ObservationError) as want:
        formats.parse_observation(state.observation_from_settings(s))
    assert "marked parallel" in str(want.value)
    assert str(want.value) in _error(ops.estimate)


# --- modal placement with synthetic events ---------------------------------------------
class FakeEvent:
    def __init__(self, type, value="PRESS", x=0, y=0, ctrl=False):
        self.type, self.value, self.mouse_region_x, self.mouse_region_y, self.ctrl = type, value, x, y, ctrl


def _driver(op_cls):
    """The operator's methods on a plain class (a registered Operator cannot be instantiated)."""
    ns = {}
    for klass in reversed([k for k in op_cls.__mro__ if not k.__module__.startswith("bpy")]):
        ns.update({k: v for k, v in klass.__dict__.items() if callable(v) and not k.startswith("__")})
    ns["report"] = lambda self, kind, msg: self.reports.append((kind, msg))
    d = type("Driver", (), ns)()
    d.reports = []
    return d


def test_modal_placement(empty_scene, addon, tmp_path):
    import bpy
    png = tmp_path / "p.png"
    write_png(png)
    bpy.ops.anthropose.load_photo(filepath=str(png))
    scene = bpy.context.scene
    cam = scene.camera
    dg = bpy.context.evaluated_depsgraph_get()
    persp = cam.calc_matrix_camera(dg, x=W, y=H) @ cam.matrix_world.inverted()
    ui = bpy.context.window_manager.anthropose_ui
    ctx = types.SimpleNamespace(scene=scene, area=None, workspace=None, window_manager=bpy.context.window_manager,
                                region=types.SimpleNamespace(width=W, height=H),
                                region_data=types.SimpleNamespace(perspective_matrix=persp, view_perspective="CAMERA"))
    ops_mod = sub(addon, "blender.operators")
    d = _driver(ops_mod.ANTHROPOSE_OT_place_landmarks)
    d.start(ctx)
    s = scene.anthropose
    assert "vx" in d.header  # guided order: the next site's name in the header
    assert ui.placing_site == "vx"  # the overlay rings it (transient state on the WindowManager)

    def click(u, v):  # photo pixels -> region (y up)
        d.modal(ctx, FakeEvent("LEFTMOUSE", "PRESS", u, H - v))
        d.modal(ctx, FakeEvent("LEFTMOUSE", "RELEASE", u, H - v))

    click(300, 40)
    lm = sub(addon, "blender.props").landmark
    assert lm(s, "vx").placed and abs(lm(s, "vx").x - 300) < 0.6 and abs(lm(s, "vx").y - 40) < 0.6
    assert "ly" in d.header and ui.placing_site == "ly"
    d.modal(ctx, FakeEvent("S"))  # skip ly
    assert "ry" in d.header and not lm(s, "ly").placed
    click(290, 60)                # ry
    d.modal(ctx, FakeEvent("BACK_SPACE"))  # undo ry
    assert not lm(s, "ry").placed and "ry" in d.header
    click(292, 62)
    # drag vx
    d.modal(ctx, FakeEvent("LEFTMOUSE", "PRESS", 301, H - 41))
    d.modal(ctx, FakeEvent("MOUSEMOVE", "NOTHING", 310, H - 30))
    d.modal(ctx, FakeEvent("LEFTMOUSE", "RELEASE", 310, H - 30))
    assert abs(lm(s, "vx").x - 310) < 0.6 and abs(lm(s, "vx").y - 30) < 0.6
    assert "at" in d.header  # dragging did not consume the next site
    for site, (u, v) in (("at", (300, 80)), ("sp", (300, 120)), ("wt", (300, 220)), ("ls", (340, 125)),
                         ("le", (350, 180))):
        click(u, v)
    seg = sub(addon, "blender.props").segment
    d.modal(ctx, FakeEvent("P", "PRESS", 346, H - 150))  # near LUA
    assert seg(s, "LUA").parallel
    d.modal(ctx, FakeEvent("BACK_SPACE"))
    assert not seg(s, "LUA").parallel
    assert d.modal(ctx, FakeEvent("MIDDLEMOUSE")) == {"PASS_THROUGH"}
    assert d.modal(ctx, FakeEvent("RET")) == {"FINISHED"}
    assert sum(x.placed for x in s.landmarks) == 7
    assert ui.placing_site == ""  # nothing is being placed any more


# --- panels and overlay ------------------------------------------------------------------
class Recorder:
    def __init__(self, log):
        self.log = log

    def __getattr__(self, name):
        def call(*a, **k):
            self.log.append((name, a, k))
            if name in ("row", "column", "box", "grid_flow", "split", "column_flow"):
                return Recorder(self.log)
            return types.SimpleNamespace()
        return call

    def __setattr__(self, k, v):
        object.__setattr__(self, k, v)


def test_panels_draw(empty_scene, addon, tmp_path):
    import bpy
    panels = sub(addon, "blender.panels")
    classes = [c for c in panels.CLASSES if issubclass(c, bpy.types.Panel)]

    def draw_all():
        log = []
        for c in classes:
            c.draw(types.SimpleNamespace(layout=Recorder(log)), bpy.context)
        return log
    log = draw_all()  # before anything: no errors, hints
    assert any(k == "operator" and a[0] == "anthropose.load_photo" for k, a, _ in log)
    _, obs = synthetic_observation()
    p = tmp_path / "o.json"
    p.write_text(json.dumps(obs))
    bpy.ops.anthropose.import_landmarks(filepath=str(p))
    bpy.ops.anthropose.estimate()
    log = draw_all()
    ops_used = [a[0] for k, a, _ in log if k == "operator"]
    assert "anthropose.flip_segment" in ops_used and "anthropose.export_result" in ops_used
    assert any(k == "template_list" for k, _, _ in log)
    est = json.loads(bpy.context.scene.anthropose.estimate_json)
    labels = {kw.get("text") for k, _, kw in log if k == "label"}
    assert set(est["hypotheses"][0]["ratios"]) <= labels
    # readable segment names: the Parallel grid, the flip rows, the lengths
    toggles = {kw.get("text") for k, a, kw in log if k == "prop" and len(a) > 1 and a[1] == "parallel"}
    assert {"L forearm", "R shank", "head", "L clavicle"} <= toggles and not toggles & set(sk.SEGMENT_NAMES)
    assert {"R thigh", "L upper arm"} <= labels
    # the hypothesis list says what each one does differently from the best
    s = bpy.context.scene.anthropose
    top = est["hypotheses"][0]
    assert s.hypotheses[0].summary == "best fit"
    for item, h in zip(list(s.hypotheses)[1:], est["hypotheses"][1:]):
        flipped = [f"{sk.segment_label(g)} {h['depth'][g] or 'in plane'}" for g in sk.SEGMENT_NAMES
                   if h["depth"].get(g, "") != top["depth"].get(g, "")]
        if flipped:
            assert any(f in item.summary for f in flipped), (item.summary, flipped)
        else:
            assert "turned" in item.summary or item.summary.startswith("same pose"), item.summary
    row = []
    panels.ANTHROPOSE_UL_hypotheses.draw_item(None, None, Recorder(row), None, s.hypotheses[1], None, None, None)
    assert s.hypotheses[1].summary in {kw.get("text") for k, _, kw in row if k == "label"}
    # the panel says how far the farthest click is from the rig (these clicks are exact: all close) ...
    far = max(math.hypot(*d) for d in top["residuals_px"].values())
    assert f"Every click within {far:.1f} px of the rig" in labels
    # ... and names a click the rig misses (the estimate of the hypothesis on the rig, one residual made large)
    state = sub(addon, "blender.state")
    est["hypotheses"][0]["residuals_px"]["lw"] = [30.0, -40.0]
    s.estimate_json, s.hypothesis_index = json.dumps(est), 0
    labels = {kw.get("text") for k, _, kw in draw_all() if k == "label"}
    assert f"lw ({sk.SITE_DESCRIPTIONS['lw']}) is 50 px from the rig: check or drag it" in labels
    assert state.farthest_click({"rms_px": 1.0}) is None          # an estimate from before residuals_px
    # the overlay rings that click and draws its line to where the rig puts it
    assert state.far_click(s) == ("lw", (30.0, -40.0))
    ov = sub(addon, "blender.overlay")
    lms = {lm.site: (lm.x, lm.y) for lm in s.landmarks if lm.placed}
    rect, size = (0, 0, W, H), (W, H)
    g = ov.build_geometry(lms, [], rect, size, far=state.far_click(s))
    assert g["far"] == ov.photo_to_region(*lms["lw"], rect, size)
    assert g["lines"][-2:] == [g["far"], ov.photo_to_region(lms["lw"][0] + 30, lms["lw"][1] - 40, rect, size)]
    assert g["line_colors"][-1] == ov.FAR
    est["hypotheses"][0]["residuals_px"]["lw"] = [0.5, 0.0]      # all close again: nothing to ring
    s.estimate_json = json.dumps(est)
    assert state.far_click(s) is None and ov.build_geometry(lms, [], rect, size, far=None)["far"] is None


def test_overlay_geometry_and_gpu(addon):
    ov = sub(addon, "blender.overlay")
    lms = {"ls": (100, 100), "le": (100, 200), "lw": (120, 300), "sp": (150, 100), "lh": (110, 400),
           "rh": (190, 400)}
    g = ov.build_geometry(lms, {"LUA"}, (10, 20, 650, 500), (640, 480), active_site="le")
    pts = dict(zip(lms, g["points"]))
    assert pts["ls"] == (110.0, 400.0)  # y flipped into the region
    col = dict(zip(lms, g["point_colors"]))
    assert col["ls"] == ov.GREEN and col["le"] == ov.GREEN and col["lw"] == ov.BLUE
    assert len(g["lines"]) == 2 * 4  # LUA, LLA, LC (sp-ls), hips
    assert g["active"] == pts["le"] and {t for *_, t in g["labels"]} == set(lms)
    assert ov.nearest_segment(lms, 102, 150)[0] == "LUA"
    u, v = ov.region_to_photo(*ov.photo_to_region(33.0, 44.0, (10, 20, 650, 500), (640, 480)),
                              (10, 20, 650, 500), (640, 480))
    assert abs(u - 33) < 1e-9 and abs(v - 44) < 1e-9
    # GPU drawing offscreen (gpu becomes usable in background after one tiny Workbench render)
    import bpy
    import gpu
    from mathutils import Matrix
    bpy.ops.wm.read_homefile(use_empty=True)
    sc = bpy.context.scene
    cd = bpy.data.cameras.new("c")
    sc.camera = bpy.data.objects.new("c", cd)
    sc.collection.objects.link(sc.camera)
    sc.render.engine = "BLENDER_WORKBENCH"
    sc.render.resolution_x = sc.render.resolution_y = 8
    bpy.ops.render.render()
    g = ov.build_geometry({"ls": (32, 32), "lw": (10, 60)}, {"LUA"}, (0, 0, 64, 64), (64, 64), labels=False,
                          far=("lw", (4.0, 0.0)))
    off = gpu.types.GPUOffScreen(64, 64)
    with off.bind():
        fb = gpu.state.active_framebuffer_get()
        fb.clear(color=(0.0, 0.0, 0.0, 0.0))
        with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
            gpu.matrix.load_matrix(Matrix.Identity(4))
            gpu.matrix.load_projection_matrix(Matrix.Translation((-1, -1, 0)) @ Matrix.Diagonal((2 / 64, 2 / 64, 1, 1)))
            ov.draw_geometry(g)
        px = np.array(fb.read_color(30, 30, 4, 4, 4, 0, "FLOAT").to_list()).reshape(-1, 4)
        far = np.array(fb.read_color(8, 2, 4, 4, 4, 0, "FLOAT").to_list()).reshape(-1, 4)
    off.free()
    if bpy.app.version[:2] < (4, 5) and not px.any():
        pytest.skip(f"bpy {bpy.app.version_string}'s headless GPU context cannot draw offscreen (EGL_BAD_MATCH, "
                    "nothing drawn; 4.2-4.4): the overlay geometry is checked above, its drawing on bpy 4.5 and 5.x")
    assert (px[:, 1] > 0.5).any() and (px[:, 0] < 0.5).all()  # green dot
    assert (far[:, 0] > 0.8).any() and (far[:, 1] < 0.5).all()  # the far click's red ring


def test_estimate_modal_timer(empty_scene, addon, tmp_path):
    """The UI path: invoke starts a worker thread, TIMER events poll it, the UI stays responsive."""
    import time as _time
    import bpy
    _, obs = synthetic_observation()
    p = tmp_path / "o.json"
    p.write_text(json.dumps(obs))
    bpy.ops.anthropose.import_landmarks(filepath=str(p))
    wm_calls = []
    wm = types.SimpleNamespace(event_timer_add=lambda *a, **k: "timer",
                               event_timer_remove=lambda t: wm_calls.append("removed"),
                               modal_handler_add=lambda op: wm_calls.append("modal"),
                               progress_begin=lambda *a: None, progress_update=lambda *a: None,
                               progress_end=lambda: wm_calls.append("end"))
    ctx = types.SimpleNamespace(scene=bpy.context.scene, view_layer=bpy.context.view_layer, window=object(),
                                window_manager=wm, area=None, preferences=bpy.context.preferences)
    d = _driver(sub(addon, "blender.operators").ANTHROPOSE_OT_estimate)
    d.bl_label = "Estimate"
    assert d.invoke(ctx, None) == {"RUNNING_MODAL"}
    s = bpy.context.scene.anthropose
    assert s.running
    assert d.modal(ctx, FakeEvent("MOUSEMOVE", "NOTHING")) == {"PASS_THROUGH"}  # UI events go on
    t0 = _time.monotonic()
    r = {"RUNNING_MODAL"}
    while r == {"RUNNING_MODAL"} and _time.monotonic() - t0 < 60:
        _time.sleep(0.05)
        r = d.modal(ctx, FakeEvent("TIMER"))
    assert r == {"FINISHED"}, d.reports
    assert not s.running and s.rig is not None and wm_calls[-2:] == ["removed", "end"]
    assert bpy.context.view_layer.objects.active == s.rig


# --- install / uninstall -----------------------------------------------------------------
def test_uninstall_reinstall_twice(addon, extension_zip):
    import bpy
    from conftest import install, uninstall, PKG
    for _ in range(2):
        uninstall()
        assert not hasattr(bpy.types.Scene, "anthropose")
        assert not hasattr(bpy.types, "ANTHROPOSE_PT_main")
        assert "anthropose" not in dir(bpy.ops) or not hasattr(bpy.types, "ANTHROPOSE_OT_estimate")
        assert PKG not in bpy.context.preferences.addons
        mod = install(extension_zip)
        assert hasattr(bpy.types.Scene, "anthropose") and PKG in bpy.context.preferences.addons
        bpy.ops.wm.read_homefile(use_empty=True)
        assert bpy.ops.anthropose.clear_landmarks() == {"FINISHED"}
    uninstall()
    assert not hasattr(bpy.types.Scene, "anthropose")
    assert sub(mod, "blender.overlay")._handle is None

