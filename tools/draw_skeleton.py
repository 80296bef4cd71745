"""Draw the stick model in its rest pose and regenerate the site and DOF tables of docs/skeleton.md.

Usage::

    .venv/bin/python tools/draw_skeleton.py            # writes docs/img/skeleton.png, updates docs/skeleton.md
    .venv/bin/python tools/draw_skeleton.py --no-doc   # the PNG only

Segment lengths are the ``mean`` of population ``ansur2`` in
``anthropose_addon/estimator/data/anthropometry.json`` (the stats engineer's
file); if that file is absent a plausible hard-coded adult set is used.
Positions come from :func:`skeleton.site_positions` (rest pose, body frame:
x = subject's left, y = up, z = forward, origin at the waist ``wt``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import FancyArrowPatch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from anthropose_addon.estimator import limits, skeleton as sk  # noqa: E402

ANTHRO = REPO / "anthropose_addon" / "estimator" / "data" / "anthropometry.json"
PNG = REPO / "docs" / "img" / "skeleton.png"
DOC = REPO / "docs" / "skeleton.md"
START, END = "<!-- dof-table:start (tools/draw_skeleton.py) -->", "<!-- dof-table:end -->"
SITE_START, SITE_END = "<!-- site-table:start (tools/draw_skeleton.py) -->", "<!-- site-table:end -->"

# Fallback only (mm): roughly ANSUR II means of both sexes.
FALLBACK_MM = {
    "LT": 150, "LHP": 83, "RHP": 83, "UT": 370, "NK": 180, "HD": 130, "LY": 88, "RY": 88,
    "LC": 200, "RC": 200, "LUA": 276, "RUA": 276, "LLA": 264, "RLA": 264, "LHD": 83, "RHD": 83,
    "LUL": 400, "RUL": 400, "LLL": 414, "RLL": 414, "LF": 209, "RF": 209,
}


def mean_lengths() -> tuple[np.ndarray, str]:
    """Segment lengths (mm) in skeleton.SEGMENTS order and a description of where they came from."""
    if ANTHRO.exists():
        d = json.loads(ANTHRO.read_text())
        pops = d["populations"]
        pop = "ansur2" if "ansur2" in pops else next(iter(pops))
        by = dict(zip(d["segments"], pops[pop]["mean"]))
        return np.array([float(by[s]) for s in sk.SEGMENT_NAMES]), f"mean lengths of population '{pop}' (anthropometry.json)"
    return np.array([FALLBACK_MM[s] for s in sk.SEGMENT_NAMES], float), "hard-coded plausible adult lengths"


def _arc(ax, centre, radius, a0, a1, color, label, text_offset=(0, 0)):
    """A curved arrow from angle a0 to a1 (degrees, plot coordinates) around centre."""
    c = np.asarray(centre, float)
    p0 = c + radius * np.array([math.cos(math.radians(a0)), math.sin(math.radians(a0))])
    p1 = c + radius * np.array([math.cos(math.radians(a1)), math.sin(math.radians(a1))])
    rad = 0.45 if a1 > a0 else -0.45
    ax.add_patch(FancyArrowPatch(p0, p1, connectionstyle=f"arc3,rad={rad}", arrowstyle="-|>",
                                 mutation_scale=12, lw=1.6, color=color, zorder=5))
    mid = c + (radius + 45) * np.array([math.cos(math.radians((a0 + a1) / 2)), math.sin(math.radians((a0 + a1) / 2))])
    ax.text(mid[0] + text_offset[0], mid[1] + text_offset[1], label, color=color, fontsize=7.5,
            ha="center", va="center", fontweight="bold", zorder=6,
            bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))


def _site_label_text(name: str, h: int) -> str:
    if name == "sp":
        return "sp (= lc, rc)"
    if name == "lh" and h == 2:
        return "lh (pv behind)"
    return name


# label offsets (points) per view, to keep text off the sticks
FRONT_OFF = {
    "vx": (6, 2), "at": (8, -2), "ly": (6, 5), "ry": (-6, 5), "sp": (8, 6),
    "ls": (6, 6), "rs": (-6, 6), "le": (6, 0), "re": (-6, 0), "lw": (6, 0), "rw": (-6, 0),
    "lhd": (6, -4), "rhd": (-6, -4), "wt": (8, 2), "pv": (8, -6), "lh": (6, 2), "rh": (-6, 2),
    "lk": (6, 0), "rk": (-6, 0), "la": (6, 2), "ra": (-6, 2), "lf": (6, -6), "rf": (-6, -6),
}
SIDE_OFF = {
    "vx": (6, 2), "at": (-8, 0), "ly": (6, 4), "sp": (-10, 4), "ls": (8, 4),
    "le": (8, 0), "lw": (8, 0), "lhd": (8, -4), "wt": (-8, 4), "lh": (-8, 0),
    "lk": (8, 0), "la": (-8, 0), "lf": (6, -6),
}
# segment label offsets (points); segments missing here are not labelled in that view
FRONT_SEG = {
    "HD": (5, 0), "NK": (5, 0), "UT": (-5, 40), "LT": (5, -10), "LY": (4, 9), "RY": (-4, 9),
    "LC": (25, 7), "RC": (-25, 7), "LHP": (0, 8), "RHP": (0, 8),
    "LUA": (5, 0), "LLA": (5, 0), "LHD": (5, 0), "LUL": (5, -45), "LLL": (5, 0), "LF": (5, 0),
    "RUA": (-5, 0), "RLA": (-5, 0), "RHD": (-5, 0), "RUL": (-5, -45), "RLL": (-5, 0), "RF": (-5, 0),
}
SIDE_SEG = {
    "HD": (5, 0), "NK": (5, 0), "UT": (-5, 20), "LT": (-5, 0), "LY": (0, 8),
    "LUA": (5, -30), "LLA": (5, 10), "LHD": (5, 15), "LUL": (-5, -20), "LLL": (5, 0), "LF": (0, -9),
}


def draw(out: Path = PNG) -> Path:
    L, where = mean_lengths()
    P = sk.rest_sites(L)
    ix = sk.site_index
    floor = P[ix("lf"), 1]

    fig, (axf, axs) = plt.subplots(1, 2, figsize=(13, 11), gridspec_kw=dict(width_ratios=[1.15, 1]))
    views = (
        (axf, 0, "Front view (subject facing you: subject's left on your right)", "x  (subject's left) [mm]", FRONT_OFF, FRONT_SEG),
        (axs, 2, "Side view (from the subject's right; forward to the right)", "z  (forward) [mm]", SIDE_OFF, SIDE_SEG),
    )
    colors = {"L": "tab:blue", "R": "tab:red"}
    for ax, h, title, xlabel, off, seg_off in views:
        for seg in sk.SEGMENTS:
            a, b = P[ix(seg.proximal)], P[ix(seg.distal)]
            side = seg.id[0] if seg.id[0] in "LR" and seg.id != "LT" else None
            col = colors.get(side, "0.2")
            if h == 2 and side == "R":
                continue  # the right side hides behind the left in the side view
            ax.plot([a[h], b[h]], [a[1], b[1]], "-", color=col, lw=2.4, solid_capstyle="round", zorder=2)
            if seg.id not in seg_off:
                continue  # zero length in this projection (LC, LHP seen from the side)
            m = (a + b) / 2
            dx, dy = seg_off[seg.id]
            ax.annotate(seg.id, (m[h], m[1]), xytext=(dx, dy), textcoords="offset points", fontsize=7,
                        color=col, style="italic", va="center", zorder=4,
                        ha="center" if dx == 0 else ("left" if dx > 0 else "right"))
        shown = [s for s in sk.SITES if s not in sk.COINCIDENT_SITES and not (h == 2 and (s[0] == "r" or s == "pv"))]
        for s in shown:
            p = P[ix(s)]
            ax.plot(p[h], p[1], "o", ms=4, color="black", zorder=3)
            dx, dy = off.get(s, (6, 0))
            ax.annotate(_site_label_text(s, h), (p[h], p[1]), xytext=(dx, dy), textcoords="offset points",
                        fontsize=8, ha="left" if dx >= 0 else "right", va="center", zorder=4)
        ax.axhline(floor, color="0.6", lw=0.8, ls="--")
        ax.text(ax.get_xlim()[0] if False else (-420 if h == 0 else -330), floor - 25, "floor (toe tips)", fontsize=7, color="0.4")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("y  (up) [mm]")
        ax.set_aspect("equal")
        ax.grid(True, lw=0.3, alpha=0.5)

    # body-frame axes at wt
    o = P[ix("wt")]
    for ax, h, hname, out_sym in ((axf, 0, "x (left)", "z (forward) out of page  \u2299"),
                                  (axs, 2, "z (forward)", "x (left) into page  \u2297")):
        ax.annotate("", (o[h] + 150, o[1]), (o[h], o[1]), arrowprops=dict(arrowstyle="-|>", color="green", lw=2), zorder=6)
        ax.annotate("", (o[h], o[1] + 150), (o[h], o[1]), arrowprops=dict(arrowstyle="-|>", color="green", lw=2), zorder=6)
        ax.text(o[h] + 155, o[1] - 5, hname, color="green", fontsize=8, va="center", fontweight="bold")
        ax.text(o[h] + 6, o[1] + 160, "y (up)", color="green", fontsize=8, fontweight="bold")
        ax.text(o[h] + 20, o[1] - 45, out_sym, color="green", fontsize=7.5)

    # sign conventions (positive direction of a few DOFs)
    ls_, lk_, le_, lh_, la_ = (P[ix(s)] for s in ("ls", "lk", "le", "lh", "la"))
    # side view: plot angle measured from +z (right) counter-clockwise; "down" = -90
    _arc(axs, (ls_[2], ls_[1]), 200, -90, -50, "purple", "+ls.flexion", (45, -10))
    _arc(axs, (le_[2], le_[1]), 120, -90, -45, "darkorange", "+le.flexion", (50, -10))
    _arc(axs, (lh_[2], lh_[1]), 120, -90, -40, "purple", "+lh.flexion", (30, 0))
    _arc(axs, (lk_[2], lk_[1]), 110, -90, -140, "darkorange", "+lk.flexion", (-30, 0))
    foot_ang = math.degrees(math.atan2(-math.sin(math.radians(sk.FOOT_PITCH_DEG)), math.cos(math.radians(sk.FOOT_PITCH_DEG))))
    _arc(axs, (la_[2], la_[1]), 150, foot_ang, foot_ang + 35, "teal", "+la.dorsiflexion", (10, 25))
    _arc(axs, (o[2], o[1]), 300, 90, 65, "brown", "+wt.flexion", (95, -15))
    # front view: abduction of the left arm and left hip (outward = toward +x)
    rs_, rh_ = P[ix("rs")], P[ix("rh")]
    _arc(axf, (ls_[0], ls_[1]), 120, -90, -45, "purple", "+ls.abduction", (40, -5))
    _arc(axf, (rs_[0], rs_[1]), 120, -90, -135, "purple", "+rs.abduction", (-40, -5))
    _arc(axf, (lh_[0], lh_[1]), 150, -90, -60, "purple", "+lh.abduction", (45, 0))
    _arc(axf, (rh_[0], rh_[1]), 150, -90, -120, "purple", "+rh.abduction", (-45, 0))
    _arc(axf, (o[0], o[1]), 300, 90, 65, "brown", "+wt.lateral (bend left)", (70, -10))

    axf.set_xlim(-560, 560)
    axs.set_xlim(-430, 470)
    for ax in (axf, axs):
        ax.set_ylim(floor - 60, P[ix("vx"), 1] + 80)
    fig.suptitle("Anthropose stick model (Barron & Kakadiaris 2001, Tables 1-2): rest pose = anatomical position\n"
                 f"{where}; sites in black, segments in italics (blue = left, red = right); "
                 "coloured arcs: direction of a positive angle", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def dof_table() -> str:
    """Markdown table of every DOF: axis, sign, Euler position and limits."""
    lim = limits.joint_limits()
    names = {"X": (1, 0, 0), "Y": (0, 1, 0), "Z": (0, 0, 1)}

    def axis_name(a):
        for n, v in names.items():
            if tuple(a) == v:
                return "+" + n.lower()
            if tuple(-c for c in v) == tuple(a):
                return "\u2212" + n.lower()
        return str(a)

    rows = ["| DOF | joint (parent \u2192 child) | Euler position | axis (parent frame) | positive angle | negative angle | limits [deg] |",
            "|---|---|---|---|---|---|---|"]
    for j in sk.JOINTS:
        n = len(j.dofs)
        for k, d in enumerate(j.dofs):
            pos = "only" if n == 1 else ("outermost (1st)" if k == 0 else ("innermost (last)" if k == n - 1 else "middle"))
            r = lim.by_dof[d.id]
            rows.append(f"| `{d.id}` | {j.name} ({j.parent} \u2192 {j.child}) | {pos} | {axis_name(d.axis)} | "
                        f"{d.motion} | {d.negative} | {r.min_deg:g} \u2026 {r.max_deg:g} |")
    return "\n".join(rows)


def site_table() -> str:
    """Markdown table of every site: short name and definition (``skeleton.SITE_DEFINITIONS``), left sites only."""
    rows = ["| site | name | where it is clicked / defined |", "|---|---|---|"]
    for s in sk.SITES:
        if s[0] == "r" and "l" + s[1:] in sk.SITES:
            continue
        rows.append(f"| `{s}` | {sk.SITE_DESCRIPTIONS[s]} | {sk.SITE_DEFINITIONS[s]} |")
    return "\n".join(rows)


def _replace_between(text: str, start: str, end: str, body: str, path: Path) -> str:
    if start not in text or end not in text:
        raise SystemExit(f"{path} lacks the markers {start} / {end}")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{start}\n{body}\n{end}{tail}"


def update_doc(path: Path = DOC) -> None:
    text = path.read_text()
    text = _replace_between(text, SITE_START, SITE_END, site_table(), path)
    text = _replace_between(text, START, END, dof_table(), path)
    path.write_text(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=PNG)
    ap.add_argument("--no-doc", action="store_true", help="do not update docs/skeleton.md")
    args = ap.parse_args(argv)
    print(draw(args.out))
    if not args.no_doc and DOC.exists():
        update_doc()
        print(DOC)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
