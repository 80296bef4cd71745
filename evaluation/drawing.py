"""Matplotlib drawing of stick figures, clicked landmarks and trial composites (no bpy)."""

from __future__ import annotations

import numpy as np

from anthropose_addon.estimator import skeleton as sk

GREEN, BLUE = "#22c55e", "#3b82f6"
__all__ = ["landmark_colors", "draw_sticks_2d", "draw_trial_figure", "novel_view"]


def landmark_colors(landmarks, parallel) -> dict[str, str]:
    """Green for the end sites of parallel-marked segments, blue for the rest (the paper's figures)."""
    green = set()
    for seg in parallel:
        green.update(sk.segment_sites(seg))
    return {n: (GREEN if n in green else BLUE) for n in landmarks}


def draw_sticks_2d(ax, uv: dict, color="#f97316", lw=2.0, alpha=1.0, label=None):
    """Segments between the 2D points of ``uv`` (site -> (x, y)), skipping zero-length ones."""
    first = True
    for s in sk.SEGMENTS:
        a, b = s.proximal, s.distal
        if a in uv and b in uv:
            p, q = np.asarray(uv[a]), np.asarray(uv[b])
            if np.allclose(p, q):
                continue
            ax.plot([p[0], q[0]], [p[1], q[1]], "-", color=color, lw=lw, alpha=alpha,
                    label=label if first else None, solid_capstyle="round")
            first = False


def novel_view(sites: dict, yaw_deg=90.0, pitch_deg=10.0) -> dict:
    """Rotate camera-frame sites (y up) about the vertical by ``yaw`` then tilt; returns site -> (x, y) for a
    y-up plot (matplotlib's default axes), head at the top."""
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    R = Rx @ Ry
    out = {}
    for n, v in sites.items():
        q = R @ np.asarray(v, float)
        out[n] = (q[0], q[1])
    return out


def _scatter_landmarks(ax, landmarks, parallel, size=22):
    col = landmark_colors(landmarks, parallel)
    for n, (x, y) in landmarks.items():
        ax.scatter([x], [y], s=size, c=col[n], edgecolors="white", linewidths=0.6, zorder=5)


def draw_trial_figure(path, image, landmarks, parallel, est_uv=None, truth_sites=None, est_sites=None,
                      title="", image_scale=1.0, width=None, height=None, crop=None, dpi=80):
    """Three panels: (a) input with clicked landmarks, (b) reconstruction overlaid, (c) novel view, truth vs estimate.

    ``image``: an (h, w[, c]) array (the render or a photo) or None; landmark and ``est_uv`` coordinates are in the
    observation's pixels and are scaled by ``image_scale`` onto the image.  ``crop``: (x0, x1, y0, y1) in image
    pixels to zoom panels (a) and (b) on the person.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .metrics import procrustes_align

    fig, axes = plt.subplots(1, 3, figsize=(12, 4.4))
    sc = image_scale
    lm = {n: (x * sc, y * sc) for n, (x, y) in landmarks.items()}
    for ax in axes[:2]:
        if image is not None:
            ax.imshow(image)
        else:
            ax.set_xlim(0, (width or 640) * sc)
            ax.set_ylim((height or 480) * sc, 0)
            ax.set_aspect("equal")
        if crop is not None:
            ax.set_xlim(crop[0] * sc, crop[1] * sc)
            ax.set_ylim(crop[3] * sc, crop[2] * sc)
        ax.set_xticks([]), ax.set_yticks([])
    _scatter_landmarks(axes[0], lm, parallel)
    axes[0].set_title("(a) input and clicked landmarks", fontsize=9)
    if est_uv is not None:
        draw_sticks_2d(axes[1], {n: (x * sc, y * sc) for n, (x, y) in est_uv.items()}, color="#f97316", lw=2)
    _scatter_landmarks(axes[1], lm, parallel, size=10)
    axes[1].set_title("(b) reconstruction overlaid", fontsize=9)
    ax = axes[2]
    if truth_sites is not None:
        draw_sticks_2d(ax, novel_view(truth_sites), color="#6b7280", lw=3, alpha=0.7, label="truth")
    if est_sites is not None:
        names = [n for n in est_sites if truth_sites is None or n in truth_sites]
        E = np.array([est_sites[n] for n in names], float)
        if truth_sites is not None:
            E = procrustes_align(E, np.array([truth_sites[n] for n in names], float))
        draw_sticks_2d(ax, novel_view(dict(zip(names, E))), color="#f97316", lw=2, label="estimate")
    ax.set_aspect("equal")
    ax.set_xticks([]), ax.set_yticks([])
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("(c) novel view (side), aligned" if truth_sites is not None else "(c) novel view (side)", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
