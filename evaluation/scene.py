"""The Blender side of a trial: the subject built with the add-on's own rig code (``anthropose_addon.blender.rig``),
an orthographic camera matching the trial's scaled orthographic projection, landmarks projected through it with
``world_to_camera_view`` (checked against the numpy projection), a Workbench/Cycles render and the composites.

Only imported when a trial gets images; everything here runs in the main process (bpy is not fork-safe).
"""

from __future__ import annotations

import time

import numpy as np

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.camera import ScaledOrthographic

from . import samplers as S
from .drawing import draw_trial_figure
from .trial import (Context, make_trial, run_methods, score_estimate, synthetic_anchor, trial_row,
                    truth_hypothesis)

__all__ = ["render_trials", "render_panels", "build_scene", "reset_scene"]

#: Largest accepted disagreement between the Blender and numpy projections (px) before a trial is flagged.
PROJECTION_TOLERANCE_PX = 0.05


def reset_scene():
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def build_scene(hyp: dict, stature_m: float, width: int, height: int, body_mesh=True, name="Subject"):
    """Armature + body mesh + camera for a hypothesis (truth or estimate); returns (rig, camera, scene)."""
    import bpy
    from anthropose_addon.blender import rig as R
    scene = bpy.context.scene
    rig = R.build_rig(name, hyp["lengths"], stature_m, collection=scene.collection)
    R.pose_rig(rig, hyp, stature_m)
    if body_mesh:
        R.add_body_mesh(rig, collection=scene.collection)
    cam = R.camera_for_estimate(hyp, width, height, stature_m, rig=rig, scene=scene, collection=scene.collection)
    scene.camera = cam
    bpy.context.view_layer.update()
    return rig, cam, scene


def _setup_render(scene, rc: dict):
    scene.render.engine = rc["engine"]
    scene.render.resolution_percentage = max(1, int(round(100 * rc["scale"])))
    scene.render.image_settings.file_format = "PNG"
    scene.render.film_transparent = False
    if rc["engine"] == "CYCLES":
        scene.cycles.samples = rc["samples"]
        scene.cycles.device = "CPU"
    else:
        try:
            scene.display.shading.light = "STUDIO"
            scene.display.shading.color_type = "SINGLE"
            scene.display.render_aa = "FXAA"
        except (AttributeError, TypeError):
            pass
    if scene.world is None:
        import bpy
        scene.world = bpy.data.worlds.new("World")
    scene.world.color = (0.9, 0.9, 0.92)


def render_trials(cfg: dict, ids, out, record):
    """Render, estimate and score the trials ``ids``; each finished row goes to ``record``."""
    import bpy
    from anthropose_addon.blender import rig as R
    ctx = Context(cfg)
    W, H = cfg["camera"]["image"]
    rc = cfg["render"]
    for i in ids:
        t0 = time.perf_counter()
        t = make_trial(cfg, i, ctx)
        hyp = truth_hypothesis(t, ctx)
        stature_m = t["stature_mm"] / 1000.0
        scene = reset_scene()
        rig, cam, scene = build_scene(hyp, stature_m, W, H, body_mesh=rc["body_mesh"], name="Truth")
        world = R.rig_site_positions(rig)
        names = list(t["uv_true"])
        uv_bpy = R.project_to_pixels([world[n] for n in names], cam, scene)
        uv_np = np.array([t["uv_true"][n] for n in names])
        max_diff = float(np.abs(uv_bpy - uv_np).max())
        # the observation: Blender's projection plus the trial's noise
        obs = t["observation"]
        clicks = {}
        for k, n in enumerate(names):
            if n in obs["landmarks"]:
                noise = np.asarray(obs["landmarks"][n]) - uv_np[k]
                clicks[n] = (uv_bpy[k] + noise).tolist()
        obs["landmarks"] = clicks
        t["uv_true"] = {n: uv_bpy[k].tolist() for k, n in enumerate(names)}
        _setup_render(scene, rc)
        img_in = out / "images" / f"trial_{i:04d}_render.png"
        scene.render.filepath = str(img_in)
        bpy.ops.render.render(write_still=True)
        render_s = time.perf_counter() - t0
        res = run_methods(cfg, obs, score=lambda est: score_estimate(est, t, ctx),
                          anchor=lambda m, o: synthetic_anchor(m, o, t, cfg["population"]))
        images = {"render": f"images/{img_in.name}"}
        import matplotlib.image as mpimg
        image = mpimg.imread(str(img_in))
        for m, r in res.items():
            h, est_uv = _top_hypothesis_image(r)
            fig = out / "images" / f"trial_{i:04d}_{m}.png"
            draw_trial_figure(fig, image, clicks, obs["parallel"], est_uv=est_uv, truth_sites=hyp["sites"],
                              est_sites=h["sites"] if h else None, image_scale=rc["scale"],
                              title=f"trial {i} - {m}" + ("" if r["ok"] else f" - FAILED: {r['error'][:60]}"))
            images[m] = f"images/{fig.name}"
        row = trial_row(t, res, extra={"rendered": True, "images": images, "bpy_projection_max_px": max_diff,
                                       "bpy_projection_ok": max_diff <= PROJECTION_TOLERANCE_PX,
                                       "render_s": render_s})
        record(row)


def _top_hypothesis_image(result: dict):
    """A method's top hypothesis and its sites projected through its own camera (pixels); (None, None) without one."""
    est = result.get("_estimate")
    h = est["hypotheses"][0] if est and est.get("hypotheses") else None
    if h is None:
        return None, None
    cam = ScaledOrthographic.from_dict(h["camera"])
    return h, {n: tuple(cam.project(np.asarray(v))) for n, v in h["sites"].items()}


def render_panels(cfg: dict, picks: list[dict], out) -> list[dict]:
    """Fig. 6-style panels for chosen trials (``report.pick_trials`` entries): the truth rendered through the
    trial's camera with the clicks, the estimate overlaid, and a side view against the truth.

    The estimate is recomputed from the trial's own (numpy) observation, so it is the one the trial's row scored.
    Without Blender the panels are drawn on a blank canvas.  Returns the picks with an ``image`` path added.
    """
    import copy

    from .report import label
    ctx = Context(cfg)
    W, H = cfg["camera"]["image"]
    rc = cfg["render"]
    done = []
    for p in picks:
        i, m = p["trial"], p["method"]
        t = make_trial(cfg, i, ctx)
        one = copy.deepcopy(cfg)
        one["estimator"]["methods"] = [m]
        r = run_methods(one, t["observation"])[m]
        hyp = truth_hypothesis(t, ctx)
        image = None
        img_in = out / "images" / f"panel_{p['label']}_trial_{i:04d}_render.png"
        try:
            import bpy
            scene = reset_scene()
            _, _, scene = build_scene(hyp, t["stature_mm"] / 1000.0, W, H, body_mesh=rc["body_mesh"], name="Truth")
            _setup_render(scene, rc)
            scene.render.filepath = str(img_in)
            bpy.ops.render.render(write_still=True)
            import matplotlib.image as mpimg
            image = mpimg.imread(str(img_in))
        except ImportError:
            pass
        h, est_uv = _top_hypothesis_image(r)
        fig = out / "images" / f"panel_{p['label']}_trial_{i:04d}_{m}.png"
        draw_trial_figure(fig, image, t["observation"]["landmarks"], t["observation"]["parallel"], est_uv=est_uv,
                          truth_sites=hyp["sites"], est_sites=h["sites"] if h else None,
                          image_scale=rc["scale"] if image is not None else 1.0, width=W, height=H,
                          title=f"{p['label']} trial {i} ({m} method): top-1 {label(p['metric'])} {p['value']:.2f}")
        done.append(dict(p, image=f"images/{fig.name}"))
    return done
