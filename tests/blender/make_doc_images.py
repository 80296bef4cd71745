"""Render a picture for the README: the skier photo with the fitted rig
(stand-in body mesh + bones) over it, through the add-on's operators.

    .venv/bin/python tests/blender/make_doc_images.py   # needs ../shared
Writes build/addon-skier.png (not committed: the photo is CC BY 2.0 and its author must be credited
before publishing it).  Runs the add-on from the repo (no install).
"""

import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
DATA = REPO.parent / "shared/data/annotations2d/coco"


def main():
    import bpy
    import anthropose_addon
    from anthropose_addon.blender import rig
    anthropose_addon.register()
    bpy.ops.wm.read_homefile(use_empty=True)
    coco = json.loads((DATA / "test_coco.json").read_text())
    from anthropose_addon.estimator.formats import landmarks_from_coco
    lms = landmarks_from_coco(next(a for a in coco["annotations"] if a["image_id"] == 785)["keypoints"])
    obs_path = REPO / "build/skier_observation.json"
    obs_path.parent.mkdir(exist_ok=True)
    obs_path.write_text(json.dumps({"landmarks": lms, "image": {"width": 640, "height": 425}}))
    bpy.ops.anthropose.load_photo(filepath=str(DATA / "images/000000000785.jpg"))
    bpy.ops.anthropose.import_landmarks(filepath=str(obs_path))
    bpy.ops.anthropose.estimate()
    s = bpy.context.scene.anthropose
    body = rig.add_body_mesh(s.rig)
    mat = bpy.data.materials.new("body")
    mat.diffuse_color = (0.9, 0.55, 0.3, 1.0)
    body.data.materials.append(mat)
    sc = bpy.context.scene
    sc.render.engine = "BLENDER_WORKBENCH"
    sc.display.shading.light = "STUDIO"
    sc.display.shading.color_type = "MATERIAL"
    sc.render.film_transparent = True
    sc.render.resolution_percentage = 100
    out = REPO / "build/skier_render.png"
    sc.render.filepath = str(out)
    bpy.ops.render.render(write_still=True)
    fig = bpy.data.images.load(str(out))
    photo = s.image
    w, h = photo.size
    P = np.array(photo.pixels[:], np.float32).reshape(h, w, 4)
    F = np.array(fig.pixels[:], np.float32).reshape(h, w, 4)
    a = F[..., 3:4] * 0.75
    C = P.copy()
    C[..., :3] = P[..., :3] * (1 - a) + F[..., :3] * a
    # landmarks (blue) and the rig's projected sites (white) as small squares
    bpy.context.view_layer.update()
    pos = rig.rig_site_positions(s.rig)
    proj = rig.project_to_pixels([pos[k] for k in lms], sc.camera, sc)
    for (u, v), col in [(p, (0.2, 0.5, 1.0)) for p in lms.values()] + [(p, (1, 1, 1)) for p in proj]:
        x, y = int(round(u)), int(round(h - v))
        C[max(y - 2, 0):y + 3, max(x - 2, 0):x + 3, :3] = col
    img = bpy.data.images.new("composite", w, h)
    img.pixels.foreach_set(C.ravel())
    (REPO / "docs/img").mkdir(parents=True, exist_ok=True)
    img.filepath_raw = str(REPO / "build/addon-skier.png")
    img.file_format = "PNG"
    img.save()
    print("wrote build/addon-skier.png; best RMS", json.loads(s.estimate_json)["hypotheses"][0]["rms_px"])


if __name__ == "__main__":
    main()
