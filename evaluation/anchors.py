"""Reference answers scored beside the estimator's methods ("anchors"), computed in the harness.

* ``flat``: the clicks unprojected at z = 0 (no depth at all), aligned like any estimate.  An estimate worse than
  this has invented depth that hurts.
* ``taylor_true_signs``: Taylor 2000 (CVIU 80:349) with the truth's depth signs: known lengths (the estimator's
  population-mean model, stature-normalised), the minimum feasible scale ``s = max_e |d_e| / L_e`` over the
  edges at least :data:`SCALE_MIN_LENGTH` long (every such depth real, one edge in the image plane), and for each edge of a tree over the clicked sites the
  depth difference ``dz = sign * sqrt(L^2 - (|d| / s)^2)`` with the truth's sign.  This is computed here and not
  with the estimator's ``method="taylor"`` (which fits its joint-angle model to the depth targets within the joint
  limits at its own initial scale): the anchor must not move when the solver changes, and the true-lengths variant
  needs lengths the estimator cannot take.
* ``taylor_true_signs_lengths``: the same with the truth's own edge lengths (3D distances between the clicked
  sites in that frame): what the clicks alone give once lengths and signs are known; the rest is noise and the
  minimum-scale assumption.

Each anchor returns an ``anthropose.estimate/1``-shaped dict with one hypothesis whose ``sites`` hold the
clicked sites only (camera frame; pixels / scale) and whose ``camera`` reprojects them through
:class:`anthropose_addon.estimator.camera.ScaledOrthographic`.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from anthropose_addon.estimator import skeleton as sk
from anthropose_addon.estimator.camera import ScaledOrthographic

from . import samplers as S

__all__ = ["ANCHORS", "site_tree", "taylor_tree", "flat", "taylor", "population_edge_length",
           "population_limb_ratios"]

ANCHORS = ("flat", "taylor_true_signs", "taylor_true_signs_lengths")

#: Edges shorter than this (stature units) do not set Taylor's scale.
SCALE_MIN_LENGTH = 0.1

#: Preferred tree roots, in order: the most central clicked site.
_ROOTS = ("sp", "wt", "lh", "rh")


def site_tree() -> dict[str, set[str]]:
    """The skeleton as an undirected tree over its sites, lc/rc folded into sp (22 segments, 23 sites)."""
    adj: dict[str, set[str]] = {}
    for s in sk.SEGMENTS:
        a, b = sk.segment_sites(s.id)
        adj.setdefault(a, set()).add(b)
        adj.setdefault(b, set()).add(a)
    return adj


def taylor_tree(clicked) -> list[tuple[str, str]]:
    """Edges (parent, child) of a tree over the clicked sites: each clicked site hangs from the nearest clicked
    site on its skeleton path to the root (e.g. with the LSP clicks, the hips hang from the sternal notch)."""
    clicked = set(clicked)
    root = next((r for r in _ROOTS if r in clicked), None) or sorted(clicked)[0]
    adj = site_tree()
    edges, stack, seen = [], [(root, root)], {root}
    while stack:  # depth-first walk of the skeleton; ``anc`` = nearest clicked ancestor
        node, anc = stack.pop()
        for nb in sorted(adj.get(node, ())):
            if nb in seen:
                continue
            seen.add(nb)
            if nb in clicked:
                edges.append((anc, nb))
                stack.append((nb, nb))
            else:
                stack.append((nb, anc))
    return edges


@lru_cache(maxsize=None)
def _population_rest(population: str) -> np.ndarray:
    from anthropose_addon.estimator import anthropometry
    L = np.asarray(anthropometry.load_population(population).mean, float)
    return sk.rest_sites(L / sk.model_stature(L))


def population_edge_length(population: str, a: str, b: str) -> float:
    """Distance between sites ``a`` and ``b`` in the population-mean model at rest (stature units)."""
    P = _population_rest(population)
    return float(np.linalg.norm(P[sk.site_index(b)] - P[sk.site_index(a)]))


def population_limb_ratios(population: str) -> dict:
    """The limb ratios (:data:`metrics.LIMB_RATIOS`) of the population-mean model: the "everyone is the mean"
    predictor."""
    from .metrics import limb_ratios
    P = _population_rest(population)
    return limb_ratios({n: P[k] for k, n in enumerate(sk.SITES)})


def _estimate(sites: dict, scale: float, method: str) -> dict:
    hyp = {"rank": 0, "cost": 0.0, "rms_px": None, "sites": {n: [float(v) for v in p] for n, p in sites.items()},
           "lengths": {}, "angles": {}, "camera": {"scale": float(scale), "translation": [0.0, 0.0]}}
    return {"format": "anthropose.estimate/1", "method": method, "warnings": [], "hypotheses": [hyp]}


#: Pixels as stature units (y up): the flat anchor's camera.
_UNIT_CAMERA = ScaledOrthographic(1.0, (0.0, 0.0))


def flat(landmarks: dict) -> dict:
    """The clicks at z = 0 (unit scale: sites in pixels, y up)."""
    uv = np.array(list(landmarks.values()), float)
    P = _UNIT_CAMERA.unproject(uv, 0.0)
    return _estimate(dict(zip(landmarks, P)), 1.0, "flat")


def taylor(landmarks: dict, length, sign, method: str = "taylor") -> dict:
    """Taylor 2000 on the tree :func:`taylor_tree` of the clicked sites.

    Parameters
    ----------
    landmarks : dict site -> (2,) pixels
    length : callable (a, b) -> float
        The assumed 3D length of edge a-b (stature units).
    sign : callable (a, b) -> +1 / -1
        The depth sign of edge a-b: +1 if ``b`` is nearer the camera than ``a``.
    """
    edges = taylor_tree(landmarks)
    if not edges:
        raise ValueError("Taylor needs at least two clicked sites")
    uv = {n: np.asarray(p, float) for n, p in landmarks.items()}
    L = {e: float(length(*e)) for e in edges}
    d = {e: float(np.linalg.norm(uv[e[1]] - uv[e[0]])) for e in edges}
    # the minimum scale at which every long edge is feasible (a short edge, a hand or a foot, would let a pixel
    # of click noise raise the scale by several %; it gets dz = 0 when it does not fit)
    long = [e for e in edges if L[e] >= SCALE_MIN_LENGTH] or [e for e in edges if L[e] > 0]
    s = max(d[e] / L[e] for e in long)
    cam = ScaledOrthographic(s, (0.0, 0.0))
    xy = {n: cam.unproject(p, 0.0) for n, p in uv.items()}
    root = edges[0][0]
    xy[root][2] = 0.0
    for a, b in edges:  # parents come first (depth-first order)
        dz = math.sqrt(max(L[(a, b)] ** 2 - (d[(a, b)] / s) ** 2, 0.0))
        xy[b][2] = xy[a][2] + (1.0 if sign(a, b) >= 0 else -1.0) * dz
    return _estimate(xy, s, method)
